# Drake's collision-free plan (KinematicTrajectoryOptimization) followed through the OCA-IK,
# the potential field where no plan is found, for `--include`: the planning the held-out
# suite found best (docs/planning.md), beside the default potential field (docs/design.md).
planning: trajopt-guided

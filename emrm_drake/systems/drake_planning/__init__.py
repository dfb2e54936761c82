"""Drake's own motion tools as the yardstick of the seed's planner + OCA-IK
(docs/planning.md): the same goal, arm model, obstacles and joint controllers, another
way to make the joint reference.

* `drake-diffik`: Drake's `DifferentialInverseKinematicsSystem` (a least-squares cost on
  the tip's spatial velocity, joint centring in the null space, Drake's joint-velocity
  limit and its `CollisionConstraint` against the obstacles) servoing the tip toward the
  goal pose, its velocity clamped to the seed planner's speeds;
* `drake-trajopt`: a collision-free joint path planned before the run, Drake's
  `InverseKinematics` for the goal configuration and `KinematicTrajectoryOptimization`
  (minimum time and path length, `MinimumDistanceLowerBoundConstraint` at samples along
  the path), followed by the controller, then the same Drake servo to finish and hold.

Both servo with the calibration the OCA-IK uses (`OcaIkParams.calibration`): the goal is
corrected by the filtered offset between the measured and the nominal tip pose, so the
comparison is of the motion layers, not of who knows the true arm.

* `trajopt-guided` (ours, on Drake's planner): the trajectory optimisation's plan
  (`plan_guide`) played by a `TrajectoryGuide` into the OCA-IK, which tracks its tip path
  and follows its joints in the null space, with the IR-sensor tasks and the calibration
  on as with the field (the case study falls back to the field where no plan is found).

* `ompl-guided` (ours, on OMPL's planner; the optional `ompl` extra): the same guide and
  fallback, the path from OMPL's RRT-Connect in joint space (`ompl_plan.plan_ompl_guide`).
  A sampling planner is not held at a local optimum of the straight start an optimiser
  begins from. A state is valid when the nominal arm keeps `trajectory_clearance` (8 mm;
  `guide_clearance`, 5 mm, where the goal IK or the plan fails at 8) from the obstacles
  and itself on Drake's `SceneGraphCollisionChecker` (the margin is for the true arm's
  model error); an edge when the straight joint segment is at every 2 mm of motion of
  any arm point, so what is checked is what the arm sweeps. RRT-Connect (two trees, one
  query, no cost to optimise: the guide wants a way round, not the best one) gets
  `ompl_time_budget` (5 s) an attempt, so a hard case costs a bounded wait, not a
  stalled sweep; OMPL's seed is the scenario's, so a run repeats and a sweep over seeds
  samples the planner too. The path
  is shortened (OMPL's shortcuts), re-checked every 0.5 mm, and timed rest to rest along
  each segment (a cubic with zero velocity at its knots stays on the straight line that
  was checked) at `guide_speed_fraction` of the joint speed limits and within
  `max_acceleration`, then slowed to the guide's tip speeds.

Each planner's info says why it fell back (`planning_failure`: "no-goal-configuration",
"no-plan", "plan-too-long" or None), into metrics.json.

`motion.DrakeMotion` is the `LeafSystem` of the first two; `collision.CollisionModel`,
`trajopt.solve_goal_configuration`, `trajopt.plan_trajectory` and `diffik.DiffIkServo`
are its numeric parts, callable without a diagram; `guide` holds the third, `ompl_plan`
the fourth; `params` the planning names and `DrakeMotionParams`.
"""

from emrm_drake.systems.drake_planning.guide import TrajectoryGuide, guide_can_plan, plan_guide
from emrm_drake.systems.drake_planning.motion import DrakeMotion, make_drake_motion
from emrm_drake.systems.drake_planning.params import PLANNINGS, DrakeMotionParams

__all__ = ["PLANNINGS", "DrakeMotionParams", "DrakeMotion", "make_drake_motion",
           "TrajectoryGuide", "guide_can_plan", "plan_guide"]

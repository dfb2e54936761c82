"""Drake's own motion tools, and OMPL's, as the yardstick of the dissertation's planner +
OCA-IK (docs/planning.md): the same goal, obstacles and joint controllers, another way to
make the joint reference. Each plans on the arm the scenario's `information` gives it
(the true arm under "sensed", the nominal under "nominal"; `case_study.planning_spec`),
and each margin a start does not keep is lowered to the start's clearance less 1 mm
(`params.start_margin`), since a constraint the start violates makes the program
infeasible.

* `drake-diffik`: Drake's `DifferentialInverseKinematicsSystem` (a least-squares cost on
  the tip's spatial velocity, joint centring toward the start in the null space, its
  `JointVelocityLimitConstraint`, which also keeps the joints inside their position
  limits, and its `CollisionConstraint`, 6 mm safety, 12 mm influence) servoing the tip
  along the potential field's reference (the same collision-free tool path the OCA-IK
  gets), its velocity clamped to the field's speeds;
* `drake-trajopt`: a collision-free joint path planned before the run, Drake's
  `InverseKinematics` for the goal configuration (multi-start) and
  `KinematicTrajectoryOptimization` (minimum time and path length,
  `MinimumDistanceLowerBoundConstraint` of 8 mm, the OCA-IK's surface of influence, at 25
  samples past the start; 10, 8, 12 and 16 control points tried in turn from the
  straight guess and the unconstrained solution), followed by the controller, then the
  same Drake servo finishes and holds. A plan that fails, or would end less than 1 s
  before the run does, is not executed: the arm holds its start.

Both servo with the calibration the OCA-IK uses (`OcaIkParams.calibration`): the goal is
corrected by the filtered offset between the measured and the model's tip pose.

* `trajopt-guided` (ours, on Drake's planner): the trajectory optimisation's plan
  (`plan_guide`) played by a `TrajectoryGuide` into the OCA-IK, which tracks its tip path
  and follows its joints in the null space, with the IR-sensor tasks and the calibration
  on as with the field (the case study falls back to the field where no plan is found,
  and counts the run as the method's failure).

* `ompl-guided` (ours, on OMPL's planner; the optional `ompl` extra): the same guide and
  fallback, the path from OMPL's RRT-Connect in joint space (`ompl_plan.plan_ompl_guide`).
  A sampling planner is not held at a local optimum of the straight start an optimiser
  begins from. A state is valid when the arm keeps `trajectory_clearance` (8 mm;
  `guide_clearance`, 5 mm, where the goal IK or the plan fails at 8) from the obstacles
  and itself on Drake's `SceneGraphCollisionChecker`; an edge when the straight joint
  segment is at every 2 mm of motion of any arm point, so what is checked is what the
  arm sweeps. RRT-Connect (two trees, one query, no cost to optimise: the guide wants a
  way round, not the best one) gets `ompl_time_budget` (5 s) an attempt, so a hard case
  costs a bounded wait; OMPL's seed is the scenario's, so a run repeats. The path is
  shortened (OMPL's shortcuts), re-checked every 0.5 mm, then made one cubic spline
  through its waypoints (checked again, refined toward the checked polyline where it
  cuts a corner) and timed by Drake's TOPP-RA within `guide_speed_fraction` of the joint
  speed limits, `max_acceleration` and the guide's tip speed; where no spline keeps the
  margin, rest to rest along each straight segment.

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

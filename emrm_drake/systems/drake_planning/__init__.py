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

`motion.DrakeMotion` is the `LeafSystem` of the first two; `collision.CollisionModel`,
`trajopt.solve_goal_configuration`, `trajopt.plan_trajectory` and `diffik.DiffIkServo`
are its numeric parts, callable without a diagram; `guide` holds the third;
`params` the planning names and `DrakeMotionParams`.
"""

from emrm_drake.systems.drake_planning.guide import TrajectoryGuide, guide_can_plan, plan_guide
from emrm_drake.systems.drake_planning.motion import DrakeMotion, make_drake_motion
from emrm_drake.systems.drake_planning.params import PLANNINGS, DrakeMotionParams

__all__ = ["PLANNINGS", "DrakeMotionParams", "DrakeMotion", "make_drake_motion",
           "TrajectoryGuide", "guide_can_plan", "plan_guide"]

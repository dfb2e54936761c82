"""The ways of planning a scenario may name (`planning:`), the duration bounds of a planned
trajectory, and `DrakeMotionParams`, the parameters of Drake's motion tools.
"""

from __future__ import annotations

from dataclasses import dataclass

from emrm_drake.systems.planner import MOTION_PERIOD

PLANNINGS = ("potential-field", "drake-diffik", "drake-trajopt", "trajopt-guided", "ompl-guided")
# s, the duration a planned trajectory may take (plan_trajectory's duration constraint)
MIN_PLAN_DURATION, MAX_PLAN_DURATION = 0.1, 30.0


@dataclass(frozen=True)
class DrakeMotionParams:
    period: float = MOTION_PERIOD  # s, the servo's rate (the OCA-IK's)
    max_speed: float = 0.04  # m/s, the tip (the seed planner's)
    max_angular_speed: float = 0.4  # rad/s
    gain: float = 0.1  # K_VX: the fraction of the pose error asked for in one period
    safety_distance: float = 0.006  # m, CollisionConstraint (a margin for the model error)
    influence_distance: float = 0.012  # m
    posture_gain: float = 1.0  # 1/s, JointCenteringCost toward the start posture
    offset_time: float = 0.05  # s, the calibration filter (the OCA-IK's)
    max_acceleration: float = 8.0  # per joint, as the OCA-IK's
    trajectory_clearance: float = 0.008  # m, along the planned path (nominal arm)
    trajectory_samples: int = 25
    speed_fraction: float = 0.5  # of each joint's velocity limit, along the planned path
    # `trajopt-guided` plans at trajectory_clearance and at guide_clearance (SNOPT stops
    # at local optima of the duration, and the two differ, at times by several times),
    # each at guide_speed_fraction (the OCA-IK, not the controller, follows it) or, where
    # SNOPT fails there, at speed_fraction, and keeps the plan that ends first once
    # slowed to the tip speeds below
    guide_clearance: float = 0.005  # m
    guide_speed_fraction: float = 0.8
    guide_hold: float = 1.0  # s: a plan must end this long before the run does
    # the guide plays a plan no faster than the tip moves this fast (m/s) and turns this
    # fast (rad/s): a plan at the joints' speed limits can carry the tool into an obstacle
    # faster than the OCA-IK's obstacle tasks answer; 2.5 times the field's speed limits
    guide_tip_speed: float = 0.1
    guide_angular_speed: float = 1.0
    # s: `ompl-guided` gives RRT-Connect this long for each attempt (at trajectory_clearance,
    # then at guide_clearance); a run plans before it starts, so this bounds its wait
    ompl_time_budget: float = 5.0

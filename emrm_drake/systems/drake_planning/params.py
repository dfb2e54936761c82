"""The ways of planning a scenario may name (`planning:`), the duration bounds of a planned
trajectory, the start margin, and `DrakeMotionParams`, the parameters of Drake's and
OMPL's planners.
"""

from __future__ import annotations

from dataclasses import dataclass

from emrm_drake.systems.planner import MOTION_PERIOD

PLANNINGS = ("potential-field", "drake-diffik", "drake-trajopt", "trajopt-guided", "ompl-guided")
# s, the duration a planned trajectory may take (plan_trajectory's duration constraint)
MIN_PLAN_DURATION, MAX_PLAN_DURATION = 0.1, 30.0
# m: a margin a method cannot hold at the start is lowered to the start's clearance less
# this (a constraint the start violates makes Drake's QP infeasible, and DiffIK then
# commands zero velocity), never below START_FLOOR
START_SLACK, START_FLOOR = 0.001, 0.0005


def start_margin(margin: float, start_clearance: float) -> float:
    """The clearance margin a method keeps when the start is closer than `margin` to an
    obstacle (on the model the method knows): the start's clearance less START_SLACK."""
    return float(max(min(margin, start_clearance - START_SLACK), START_FLOOR))


@dataclass(frozen=True)
class DrakeMotionParams:
    period: float = MOTION_PERIOD  # s, the servo's rate (the OCA-IK's)
    max_speed: float = 0.04  # m/s, the tip (the field planner's)
    max_angular_speed: float = 0.4  # rad/s
    gain: float = 0.1  # K_VX: the fraction of the pose error asked for in one period
    safety_distance: float = 0.006  # m, CollisionConstraint (a margin for the model error)
    influence_distance: float = 0.012  # m
    posture_gain: float = 1.0  # 1/s, JointCenteringCost toward the start posture
    offset_time: float = 0.05  # s, the calibration filter (the OCA-IK's)
    max_acceleration: float = 8.0  # per joint, as the OCA-IK's
    # m, along the planned path and at the goal: the OCA-IK's surface of influence, where
    # its obstacle tasks start (the field's own margin)
    trajectory_clearance: float = 0.008
    trajectory_samples: int = 25
    # B-spline control points of the optimised path, tried in turn until one solves: on
    # the development suite SNOPT fails at one count where it solves at another, and a
    # failing solve costs up to 15 s unless its major iterations are capped
    control_points: tuple = (10, 8, 12, 16)
    major_iterations: int = 300  # SNOPT's, each trajectory solve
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

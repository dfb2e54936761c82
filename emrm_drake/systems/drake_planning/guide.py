"""`trajopt-guided`: Drake's planned joint path played by a `TrajectoryGuide` into the
OCA-IK in the planner's place (`plan_guide` plans it, `guide_can_plan` says whether a run
leaves the time to).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.params import MIN_PLAN_DURATION, DrakeMotionParams
from emrm_drake.systems.drake_planning.trajopt import plan_trajectory, solve_goal_configuration

class TrajectoryGuide(LeafSystem):
    """Drake's planned joint path as the OCA-IK's reference (`planning: trajopt-guided`):
    the planner's ports (`desired_pose`, `desired_spatial_velocity` [omega; v],
    `desired_position`, `status` [0, distance to the goal]) from the nominal arm's tip
    along the path, and `posture` [q; v] of the path, which the OCA-IK's damping follows
    in its null space so the links take the way the plan found around the obstacles.
    Sampled once at construction (period h, the value for t + h at t), the path played
    `time_scale` (>= 1) times slower than planned; past its end: the goal itself (the
    path ends within the goal IK's 0.5 mm and 0.02 rad of it), at rest, posture the path's
    last point."""

    def __init__(self, model: CollisionModel, trajectory, goal: RigidTransform, period: float,
                 time_scale: float = 1.0):
        super().__init__()
        if not (np.isfinite(time_scale) and time_scale >= 1.0):
            raise ValueError(f"time_scale must be >= 1 (got {time_scale!r})")
        self.period = h = float(period)
        n, k = model.n, float(time_scale)
        start, end = trajectory.start_time(), trajectory.end_time()
        steps = int(np.ceil(k * (end - start) / h)) + 1
        times = np.minimum(start + np.arange(steps + 1) * h / k, end)  # plan time
        dq = trajectory.MakeDerivative()
        q = np.array([trajectory.value(t).ravel() for t in times])
        v = np.array([dq.value(t).ravel() for t in times]) / k
        v[-1] = 0.0
        poses, twists = [], []
        for qk, vk in zip(q, v):
            X, J = model.tip_pose_and_jacobian(qk)
            poses.append(X)
            twists.append(J @ vk)
        poses[-1], twists[-1] = goal, np.zeros(6)
        self._poses, self._twists, self._posture = poses, np.array(twists), np.hstack([q, v])
        self._goal = np.asarray(goal.translation(), float)
        self.DeclareAbstractOutputPort("desired_pose", lambda: Value(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("desired_spatial_velocity", 6,
                                     lambda c, o: o.SetFromVector(self._twists[self._k(c)]),
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("posture", 2 * n,
                                     lambda c, o: o.SetFromVector(self._posture[self._k(c)]),
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort(
            "desired_position", 3,
            lambda c, o: o.SetFromVector(self._poses[self._k(c)].translation()),
            prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("status", 2, self._calc_status,
                                     prerequisites_of_calc={self.time_ticket()})

    def _k(self, context) -> int:
        return min(int(round(context.get_time() / self.period)) + 1, len(self._poses) - 1)

    def _calc_pose(self, context, output):
        output.set_value(self._poses[self._k(context)])

    def _calc_status(self, context, output):
        p = self._poses[self._k(context)].translation()
        output.SetFromVector([0.0, float(np.linalg.norm(self._goal - p))])


PLAN_PORTS = ("desired_pose", "desired_spatial_velocity", "desired_position", "status")


class GuideOrField(LeafSystem):
    """The guided modes' declared answer to a new goal: the plan's ports (`plan_` +
    PLAN_PORTS, and `posture`) while the `goal_pose` input is the goal the plan was made
    for, the potential field's (`field_` + PLAN_PORTS) from the first period on which it
    is not, for the rest of the run (no replanning mid-run: Drake's and OMPL's planners
    take seconds). Following the field, `posture` is NaN, which the OCA-IK reads as none.
    Its state `following_plan` (1 or 0) is an output too."""

    def __init__(self, goal: RigidTransform, n: int, period: float):
        super().__init__()
        self.n = n
        self._goal = goal.GetAsMatrix4()
        self._goal_in = self.DeclareAbstractInputPort("goal_pose", Value(RigidTransform()))
        self._inputs = {}
        for source in ("plan", "field"):
            for name in PLAN_PORTS:
                port = (self.DeclareAbstractInputPort(f"{source}_{name}", Value(RigidTransform()))
                        if name == "desired_pose" else
                        self.DeclareVectorInputPort(f"{source}_{name}",
                                                    {"desired_spatial_velocity": 6,
                                                     "desired_position": 3, "status": 2}[name]))
                self._inputs[source, name] = port
        self._posture_in = self.DeclareVectorInputPort("plan_posture", 2 * n)
        self._following = self.DeclareDiscreteState(np.ones(1))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        ticket = {self.discrete_state_ticket(self._following), self.all_input_ports_ticket()}
        self.DeclareAbstractOutputPort(
            "desired_pose", lambda: Value(RigidTransform()),
            lambda c, o: o.set_value(self._source(c, "desired_pose").Eval(c)),
            prerequisites_of_calc=ticket)
        for name, size in (("desired_spatial_velocity", 6), ("desired_position", 3),
                           ("status", 2)):
            self.DeclareVectorOutputPort(
                name, size, lambda c, o, name=name: o.SetFromVector(
                    self._source(c, name).Eval(c)), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("posture", 2 * n, self._calc_posture,
                                     prerequisites_of_calc=ticket)
        self.DeclareStateOutputPort("following_plan", self._following)

    def _plan(self, context) -> bool:
        return bool(context.get_discrete_state(self._following).value()[0])

    def _source(self, context, name):
        return self._inputs["plan" if self._plan(context) else "field", name]

    def _calc_posture(self, context, output):
        output.SetFromVector(self._posture_in.Eval(context) if self._plan(context)
                             else np.full(2 * self.n, np.nan))

    def _update(self, context, discrete_state):
        same = np.array_equal(self._goal_in.Eval(context).GetAsMatrix4(), self._goal)
        discrete_state.set_value(self._following, [float(self._plan(context) and same)])


def tip_time_scale(model: CollisionModel, trajectory, max_speed: float,
                   max_angular_speed: float, samples: int = 200) -> float:
    """How many times slower to play `trajectory` so that the nominal tip moves no faster
    than max_speed and turns no faster than max_angular_speed (at least 1)."""
    dq = trajectory.MakeDerivative()
    peak = 1.0
    for t in np.linspace(trajectory.start_time(), trajectory.end_time(), samples):
        V = model.tip_pose_and_jacobian(trajectory.value(t).ravel())[1] @ dq.value(t).ravel()
        peak = max(peak, np.linalg.norm(V[3:]) / max_speed,
                   np.linalg.norm(V[:3]) / max_angular_speed)
    return float(peak)


def guide_can_plan(duration: float, params: DrakeMotionParams | None = None) -> bool:
    """Whether a plan could end `guide_hold` before a run of `duration` s ends."""
    return duration - (params or DrakeMotionParams()).guide_hold >= MIN_PLAN_DURATION


def plan_guide(spec, obstacles, goal: RigidTransform, q0, velocity_limits, period: float,
               duration: float = np.inf, params: DrakeMotionParams | None = None):
    """(TrajectoryGuide or None, info): Drake's goal IK and trajectory optimisation as in
    `drake-trajopt`, at two clearances and up to two speed fractions, each plan slowed to
    the guide's tip speeds (`DrakeMotionParams`, `tip_time_scale`); the plan that ends
    first, if it ends `guide_hold` before the run's `duration`. None when none does, and
    without planning when no plan could (the caller falls back to the field). info's
    "planning_failure" says why: "no-goal-configuration" (the goal IK failed at both
    clearances), "no-plan" (the optimisation did), "plan-too-long" (also when the run
    leaves no time for any plan), None on success."""
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    deadline = duration - p.guide_hold
    if not guide_can_plan(duration, p):
        return None, {"planning_time_s": 0.0, "planning_success": False,
                      "planned_duration_s": None, "planning_failure": "plan-too-long"}
    model = CollisionModel(spec, obstacles)
    best, best_end, any_goal = None, np.inf, False
    for clearance in (p.trajectory_clearance, p.guide_clearance):
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, clearance)
        if not ok_ik:
            continue
        any_goal = True
        for fraction in (p.guide_speed_fraction, p.speed_fraction):
            trajectory, ok = plan_trajectory(
                model, q0, q_goal, dataclasses.replace(p, trajectory_clearance=clearance,
                                                       speed_fraction=fraction),
                velocity_limits)
            if ok:
                break
        if not ok:
            continue
        scale = tip_time_scale(model, trajectory, p.guide_tip_speed, p.guide_angular_speed)
        end = scale * trajectory.end_time()
        if end < best_end:
            best, best_end = (trajectory, scale), end
    used = best is not None and best_end <= deadline
    guide = TrajectoryGuide(model, best[0], goal, period, best[1]) if used else None
    elapsed = time.perf_counter() - start
    failure = (None if used else "plan-too-long" if best is not None
               else "no-plan" if any_goal else "no-goal-configuration")
    return guide, {"planning_time_s": elapsed, "planning_success": bool(used),
                   "planned_duration_s": float(best_end) if best is not None else None,
                   "planning_failure": failure}

"""`DrakeMotion`, the joint reference of `drake-diffik` and `drake-trajopt` as a
`LeafSystem` with the OCA-IK's outputs, and `make_drake_motion`, which plans and builds it.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from emrm_drake.mechanics.lie import so3_exp
from emrm_drake.systems.oca_ik import held_desired_state, pose_error
from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.diffik import DiffIkServo
from emrm_drake.systems.drake_planning.params import DrakeMotionParams
from emrm_drake.systems.drake_planning.trajopt import plan_trajectory, solve_goal_configuration

def _offset_pose(X: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The pose X moved by the calibration offset [rotation vector; translation]."""
    out = X.copy()
    out[:3, :3] = so3_exp(offset[:3]) @ X[:3, :3]
    out[:3, 3] = X[:3, 3] + offset[3:]
    return out


class DrakeMotion(LeafSystem):
    """The joint reference from Drake's tools (module doc). Inputs `end_effector_pose`
    (measured RigidTransform) and `estimated_state`; outputs like the OCA-IK's:
    `desired_state`, `desired_acceleration`, the state port `desired_sample` ([q_d; v_d;
    t_k], for the C++ first-order hold), `desired_position` (where the reference puts the tip, after
    calibration), `clearance` (the nominal arm's smallest distance at q_d, one number) and
    `active_tasks` (1 while Drake's collision constraint sees an obstacle, else 0).

    With `trajectory` the reference follows it (shifted by its start time) until it
    ends, then the servo finishes and holds; without it, the servo runs from the start."""

    def __init__(self, model: CollisionModel, goal: RigidTransform, q0, velocity_limits,
                 params: DrakeMotionParams | None = None, trajectory=None,
                 planning_time: float = 0.0):
        super().__init__()
        self.params = p = params or DrakeMotionParams()
        self.model = model
        self.n = n = model.n
        self.goal = goal.GetAsMatrix4()
        self.posture = np.asarray(q0, float).copy()
        self.servo = DiffIkServo(model, p)
        self.trajectory = trajectory
        self.planning_time = float(planning_time)
        self.lower = model.plant.GetPositionLowerLimits()
        self.upper = model.plant.GetPositionUpperLimits()
        self._pose = self.DeclareAbstractInputPort("end_effector_pose", Value(RigidTransform()))
        self._state = self.DeclareVectorInputPort("estimated_state", 2 * n)
        # `sample` is [q_d; v_d; t_k], the OCA-IK's layout (`oca_ik.held_desired_state`)
        sizes = {"sample": 2 * n + 1, "a_d": n, "offset": 6, "desired_position": 3,
                 "clearance": 1, "active_tasks": 1}
        self._group = {k: self.DeclareDiscreteState(v) for k, v in sizes.items()}
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(p.period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._group["sample"]),
                                   self.time_ticket()})
        self.DeclareStateOutputPort("desired_acceleration", self._group["a_d"])
        self.DeclareStateOutputPort("desired_sample", self._group["sample"])
        for name in ("desired_position", "clearance", "active_tasks"):
            self.DeclareStateOutputPort(name, self._group[name])

    def _v(self, context, name):
        if name in ("q_d", "v_d"):
            sample = context.get_discrete_state(self._group["sample"]).value()
            return sample[:self.n] if name == "q_d" else sample[self.n:2 * self.n]
        return context.get_discrete_state(self._group[name]).value()

    def _set(self, discrete_state, q_d, v_d, t_k, **values):
        values["sample"] = np.concatenate([q_d, v_d, [t_k]])
        for name, value in values.items():
            discrete_state.get_mutable_vector(self._group[name]).SetFromVector(
                np.atleast_1d(np.asarray(value, float)))

    def _measured_offset(self, X_m, q_d) -> np.ndarray:
        return pose_error(X_m, self.model.tip_pose(q_d))

    def _initialize(self, context, discrete_state):
        q = np.clip(self._state.Eval(context)[:self.n], self.lower, self.upper)
        X_m = self._pose.Eval(context).GetAsMatrix4()
        self._set(discrete_state, q_d=q, v_d=np.zeros(self.n), a_d=np.zeros(self.n),
                  t_k=context.get_time(), offset=self._measured_offset(X_m, q),
                  desired_position=X_m[:3, 3], clearance=self.model.clearance(q),
                  active_tasks=0.0)

    def _update(self, context, discrete_state):
        p, h = self.params, self.params.period
        t = context.get_time()
        q_d, v_prev = self._v(context, "q_d").copy(), self._v(context, "v_d").copy()
        X_m = self._pose.Eval(context).GetAsMatrix4()
        alpha = h / (p.offset_time + h) if p.offset_time > 0 else 1.0
        offset = self._v(context, "offset") + alpha * (self._measured_offset(X_m, q_d)
                                                       - self._v(context, "offset"))
        traj = self.trajectory
        if traj is not None and t + h <= traj.end_time():
            q_next = traj.value(t + h).ravel()
            v = (q_next - q_d) / h
        else:
            # the pose the nominal arm must reach for the true tip to be at the goal
            X_target = self.goal.copy()
            X_target[:3, :3] = so3_exp(-offset[:3]) @ self.goal[:3, :3]
            X_target[:3, 3] = self.goal[:3, 3] - offset[3:]
            v = self.servo.velocity(q_d, RigidTransform(X_target), self.posture)
            dv = np.clip(v - v_prev, -p.max_acceleration * h, p.max_acceleration * h)
            v = v_prev + dv
            q_next = np.clip(q_d + v * h, self.lower, self.upper)
            v = (q_next - q_d) / h
        X_ref = _offset_pose(self.model.tip_pose(q_next), offset)
        clearance = self.model.clearance(q_next)
        self._set(discrete_state, q_d=q_next, v_d=v, a_d=(v - v_prev) / h, t_k=t,
                  offset=offset, desired_position=X_ref[:3, 3], clearance=clearance,
                  active_tasks=float(clearance < p.influence_distance))

    def _calc_desired_state(self, context, output):
        output.SetFromVector(held_desired_state(
            context.get_discrete_state(self._group["sample"]).value(), context.get_time(),
            self.params.period))


def make_drake_motion(planning: str, spec, obstacles, goal: RigidTransform, q0,
                      velocity_limits, params: DrakeMotionParams | None = None):
    """The `DrakeMotion` system of `planning` ("drake-diffik" or "drake-trajopt"), and
    what planning it cost: {"planning_time_s", "planning_success", "planned_duration_s",
    "planning_failure"} (None, or "no-goal-configuration" or "no-plan" for drake-trajopt,
    whose servo finishes whatever the plan's length)."""
    if planning not in ("drake-diffik", "drake-trajopt"):
        raise ValueError(f"planning must be drake-diffik or drake-trajopt (got {planning!r})")
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    model = CollisionModel(spec, obstacles)
    trajectory, success, failure = None, True, None
    if planning == "drake-trajopt":
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, p.trajectory_clearance)
        trajectory, ok_traj = plan_trajectory(model, q0, q_goal, p, velocity_limits)
        success = ok_ik and ok_traj
        failure = ("no-goal-configuration" if not ok_ik else "no-plan" if not ok_traj
                   else None)
    elapsed = time.perf_counter() - start
    system = DrakeMotion(model, goal, q0, velocity_limits, p, trajectory, elapsed)
    return system, {"planning_time_s": elapsed, "planning_success": bool(success),
                    "planned_duration_s": (float(trajectory.end_time()) if trajectory is not None
                                           else None),
                    "planning_failure": failure}

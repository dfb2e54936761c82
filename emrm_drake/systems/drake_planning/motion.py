"""`DrakeMotion`, the joint reference of `drake-diffik` and `drake-trajopt` as a
`LeafSystem` with the OCA-IK's outputs, and `make_drake_motion`, which plans and builds it.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from emrm_drake.systems.oca_ik import apply_offset, held_desired_state, pose_error
from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.diffik import DiffIkServo
from emrm_drake.systems.drake_planning.params import DrakeMotionParams, start_margin
from emrm_drake.systems.drake_planning.trajopt import plan_trajectory, solve_goal_configuration

class DrakeMotion(LeafSystem):
    """The joint reference from Drake's tools (module doc). Inputs `end_effector_pose`
    (measured RigidTransform) and `estimated_state`; outputs like the OCA-IK's:
    `desired_state`, `desired_acceleration`, the state port `desired_sample` ([q_d; v_d;
    t_k], for the C++ first-order hold), `desired_position` (where the reference puts the tip, after
    calibration), `clearance` (the nominal arm's smallest distance at q_d, one number) and
    `active_tasks` (1 while Drake's collision constraint sees an obstacle, else 0).

    `mode` says what the reference does: "servo", Drake's differential IK toward the pose
    on the `desired_pose` input (a planner's reference; the goal when the input is not
    connected); "trajectory", follow `trajectory` (shifted by its start time) until it
    ends, then the servo finishes and holds the goal; "hold", stay at the start (a plan
    that failed is not executed). The goal is read on the `goal_pose` input (`goal`, the
    one planned for, when it is not connected). A goal other than `goal` ends the plan
    and the hold for good: the servo takes the new goal (or the `desired_pose` input's
    reference), with Drake's collision constraint; there is no replanning mid-run."""

    MODES = ("servo", "trajectory", "hold")

    def __init__(self, model: CollisionModel, goal: RigidTransform, q0, velocity_limits,
                 params: DrakeMotionParams | None = None, trajectory=None,
                 planning_time: float = 0.0, mode: str | None = None):
        super().__init__()
        self.params = p = params or DrakeMotionParams()
        self.mode = mode or ("servo" if trajectory is None else "trajectory")
        if self.mode not in self.MODES or (self.mode == "trajectory") != (trajectory is not None):
            raise ValueError(f"mode must be one of {', '.join(self.MODES)}, 'trajectory' "
                             f"exactly when a trajectory is given (got {self.mode!r})")
        self.model = model
        self.n = n = model.n
        self.goal = goal.GetAsMatrix4()
        self.posture = np.asarray(q0, float).copy()
        self.safety_distance = start_margin(p.safety_distance, model.clearance(q0))
        self.servo = DiffIkServo(model, p, self.safety_distance)
        self.trajectory = trajectory
        self.planning_time = float(planning_time)
        self.lower = model.plant.GetPositionLowerLimits()
        self.upper = model.plant.GetPositionUpperLimits()
        self._pose = self.DeclareAbstractInputPort("end_effector_pose", Value(RigidTransform()))
        self._state = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._desired = self.DeclareAbstractInputPort("desired_pose", Value(RigidTransform()))
        self._goal = self.DeclareAbstractInputPort("goal_pose", Value(RigidTransform()))
        # `sample` is [q_d; v_d; t_k], the OCA-IK's layout (`oca_ik.held_desired_state`);
        # `retargeted` is 1 once the goal has left the one planned for
        sizes = {"sample": 2 * n + 1, "a_d": n, "offset": 6, "desired_position": 3,
                 "clearance": 1, "active_tasks": 1, "retargeted": 1}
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
                  active_tasks=0.0, retargeted=0.0)

    def _update(self, context, discrete_state):
        p, h = self.params, self.params.period
        t = context.get_time()
        q_d, v_prev = self._v(context, "q_d").copy(), self._v(context, "v_d").copy()
        X_m = self._pose.Eval(context).GetAsMatrix4()
        alpha = h / (p.offset_time + h) if p.offset_time > 0 else 1.0
        offset = self._v(context, "offset") + alpha * (self._measured_offset(X_m, q_d)
                                                       - self._v(context, "offset"))
        traj = self.trajectory
        goal = (self._goal.Eval(context).GetAsMatrix4() if self._goal.HasValue(context)
                else self.goal)
        retargeted = bool(self._v(context, "retargeted")[0]) or not np.array_equal(goal,
                                                                                   self.goal)
        if self.mode == "hold" and not retargeted:
            q_next, v = q_d, np.zeros(self.n)
        elif traj is not None and t + h <= traj.end_time() and not retargeted:
            q_next = traj.value(t + h).ravel()
            v = (q_next - q_d) / h
        else:
            servo = self.mode == "servo" or retargeted
            X_goal = (self._desired.Eval(context).GetAsMatrix4()
                      if servo and self._desired.HasValue(context) else goal)
            # the pose the model's arm must reach for the measured tip to be at X_goal
            X_target = apply_offset(X_goal, -offset)
            v = self.servo.velocity(q_d, RigidTransform(X_target), self.posture)
            dv = np.clip(v - v_prev, -p.max_acceleration * h, p.max_acceleration * h)
            v = v_prev + dv
            q_next = np.clip(q_d + v * h, self.lower, self.upper)
            v = (q_next - q_d) / h
        X_ref = apply_offset(self.model.tip_pose(q_next), offset)
        clearance = self.model.clearance(q_next)
        self._set(discrete_state, q_d=q_next, v_d=v, a_d=(v - v_prev) / h, t_k=t,
                  offset=offset, desired_position=X_ref[:3, 3], clearance=clearance,
                  active_tasks=float(clearance < p.influence_distance),
                  retargeted=float(retargeted))

    def _calc_desired_state(self, context, output):
        output.SetFromVector(held_desired_state(
            context.get_discrete_state(self._group["sample"]).value(), context.get_time(),
            self.params.period))


def make_drake_motion(planning: str, spec, obstacles, goal: RigidTransform, q0,
                      velocity_limits, params: DrakeMotionParams | None = None,
                      duration: float = np.inf):
    """The `DrakeMotion` system of `planning` ("drake-diffik", a servo on the caller's
    reference, or "drake-trajopt") on the arm `spec` (what the planner knows), and what
    planning cost: {"planning_time_s", "planning_success", "planned_duration_s",
    "planning_failure"}. A trajectory that failed, or would end less than `guide_hold`
    before the run's `duration`, is not executed: the motion holds the start, and
    `planning_failure` says why ("no-goal-configuration", "no-plan", "plan-too-long")."""
    if planning not in ("drake-diffik", "drake-trajopt"):
        raise ValueError(f"planning must be drake-diffik or drake-trajopt (got {planning!r})")
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    model = CollisionModel(spec, obstacles)
    trajectory, failure, mode = None, None, "servo"
    if planning == "drake-trajopt":
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, p.trajectory_clearance)
        if not ok_ik:
            failure = "no-goal-configuration"
        else:
            trajectory, ok_traj = plan_trajectory(model, q0, q_goal, p, velocity_limits)
            if not ok_traj:
                failure = "no-plan"
            elif trajectory.end_time() > duration - p.guide_hold:
                failure = "plan-too-long"
        mode = "hold" if failure else "trajectory"
    elapsed = time.perf_counter() - start
    system = DrakeMotion(model, goal, q0, velocity_limits, p,
                         trajectory if mode == "trajectory" else None, elapsed, mode)
    return system, {"planning_time_s": elapsed, "planning_success": failure is None,
                    "planned_duration_s": (float(trajectory.end_time()) if trajectory is not None
                                           else None),
                    "planning_failure": failure}

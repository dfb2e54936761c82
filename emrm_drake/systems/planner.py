"""Potential-field planner for the end-effector (dissertation ch. V, eq. 40-51).

`PotentialFieldPlanner` (a discrete Drake system, parameters `PlannerParams`) integrates a
reference pose for the end-effector under attractive, repulsive and tangential fields,
read as velocities (`field_velocity`, `PotentialField`); `plan_path` runs the field alone.
The fields, our readings of eq. 41-51 and the lag, replan and stall rules:
docs/case_study.md, "Potential-field planner (ch. V)".
"""

import functools
import math
import typing
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from emrm_drake.mechanics.lie import so3_exp, so3_log
from emrm_drake.runtime import jit
from emrm_drake.runtime.checks import Range, check_ranges, short
from emrm_drake.systems import field_core
from emrm_drake.systems.obstacles import Obstacle

# s: the motion layer's rate (the planner, the OCA-IK, Drake's servo and the guide's
# samples), the rate the case study logs their outputs at and samples its gain design
MOTION_PERIOD = 0.01

DEFAULT_GOAL_TOLERANCE = 0.004  # m: the dissertation's goal surface
MAX_TOOL_POINTS = 64  # the field's points on the tool: each costs every obstacle's SDF


REPULSIONS = ("khatib", "goal-aware")
TANGENT_RELEASES = ("half-space", "clear-path")


@dataclass
class PlannerParams:
    attractive_gain: float = 3.0  # xi, 1/s
    repulsive_speed: float = 0.08  # m/s at half the influence distance
    influence_distance: float = 0.015  # rho_0, m
    clearance_margin: float = 0.015  # m: the tool's half-width (the wrist knuckle's radius)
    tool_points: int = 5  # points on the tool segment, tip to wrist, the field acts on
    tangential_gain: float = 1.5  # |v_tan| / |v_rep|
    max_speed: float = 0.04  # m/s
    orientation_gain: float = 1.5  # 1/s
    max_angular_speed: float = 0.4  # rad/s
    max_lag: float = 0.015  # m
    replan_lag: float = 0.025  # m: farther than this behind, the reference restarts at the tool
    stall_speed: float = 2e-4  # m/s
    stall_time: float = 0.3  # s
    period: float = MOTION_PERIOD  # s
    # "goal-aware" (the default: the scenario suite reaches and holds more often with it,
    # docs/planning.md): Khatib's potential times sigma = rho_g^2 / (rho_g^2 +
    # goal_distance^2), rho_g the distance to the goal, which vanishes at the goal with
    # its gradient (after Ge and Cui 2000); "khatib": the dissertation's U = eta/2 (1/rho -
    # 1/rho_0)^2, whose equilibrium lies off a goal inside an obstacle's influence zone
    repulsion: str = "goal-aware"
    goal_distance: float = 0.015  # m: sigma's length scale (sigma = 1/2 there)
    # when an obstacle stops bending the path (its tangential term off until the tool
    # leaves its influence): "half-space", once the goal is no longer behind it (g . n >=
    # 0, our reading of the dissertation); "clear-path", also once the straight tool path to the
    # goal keeps the clearance margin from it. Near a goal beside an obstacle the
    # half-space rule can keep a tangent on and circle the reference around the goal
    # (the scenario suite writes "clear-path", docs/planning.md section 3)
    tangent_release: str = "half-space"

    # every number's range: each bounds what a period costs and keeps the field finite
    RANGES: typing.ClassVar[dict] = {
        "attractive_gain": Range(0.0, 1e3, "1/s"), "repulsive_speed": Range(0.0, 10.0, "m/s"),
        "influence_distance": Range(0.0, 1.0, "m", open_lo=True),
        "clearance_margin": Range(0.0, 0.1, "m"),
        "tool_points": Range(1, MAX_TOOL_POINTS, integer=True),
        "tangential_gain": Range(0.0, 100.0), "max_speed": Range(0.0, 1.0, "m/s", open_lo=True),
        "orientation_gain": Range(0.0, 1e3, "1/s"),
        "max_angular_speed": Range(0.0, 10.0, "rad/s"), "max_lag": Range(0.0, 1.0, "m"),
        "replan_lag": Range(0.0, 1.0, "m"), "stall_speed": Range(0.0, 1.0, "m/s"),
        "stall_time": Range(0.0, 600.0, "s"), "period": Range(1e-3, 0.1, "s"),
        "goal_distance": Range(0.0, 1.0, "m")}

    def validate(self, where: str = "planner") -> None:
        for name, allowed in (("repulsion", REPULSIONS), ("tangent_release", TANGENT_RELEASES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{where}.{name} must be one of {', '.join(allowed)} "
                                 f"(got {short(getattr(self, name))})")
        check_ranges(self, self.RANGES, where)

    @property
    def eta(self) -> float:
        return self.repulsive_speed * self.influence_distance ** 3 / 4.0


def _norm(v: np.ndarray) -> float:
    """|v| of one 3-vector, without np.linalg.norm's dispatch (a dozen per period)."""
    return math.sqrt(float(v @ v))


@functools.lru_cache(maxsize=16)
def _fractions(points: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, points)


def _saturate(v: np.ndarray, limit: float) -> np.ndarray:
    n = _norm(v)
    return v if n <= limit else v * (limit / n)


def _fallback_tangent(n: np.ndarray) -> np.ndarray:
    e = np.eye(3)[int(np.argmin(np.abs(n)))]
    t = np.cross(n, e)
    return t / _norm(t)


@dataclass
class FieldState:
    """What the planner integrates and remembers (one entry per obstacle where noted)."""

    p_ref: np.ndarray
    R_ref: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    tangents: np.ndarray  # (m, 3); zero rows: no tangent chosen yet
    passed: np.ndarray  # (m,) 0/1
    stall_timer: float = 0.0
    stalled: bool = False


def tool_distance(ob: Obstacle, p: np.ndarray, tool: np.ndarray | None, points: int):
    """Distance from `ob` to the end-effector's tool segment, from the tip p back along
    `tool` (the vector tip -> wrist), and its unit gradient with respect to p; with
    `tool` None, to the tip alone."""
    if tool is None or points < 2:
        d, n = ob.distance(p)
        return float(d), n
    pts = p + _fractions(points)[:, None] * tool
    d, n = ob.distance(pts)
    k = int(np.argmin(d))
    return float(d[k]), n[k]  # translating the tip moves every segment point alike


PATH_SAMPLES_MAX = 256  # bounds the clear-path test's cost on a long path


def _path_clear(ob: Obstacle, p, goal, tool, params) -> bool:
    """Whether the tool, moved straight from p to the goal, keeps `clearance_margin`
    from `ob`: the tool's points (as `tool_distance` takes them) at steps of at most half
    the margin along the path, so an obstacle cannot hide between two steps."""
    margin = params.clearance_margin
    steps = min(max(4, math.ceil(_norm(goal - p) / max(0.5 * margin, 1e-6))), PATH_SAMPLES_MAX)
    pts = p + _fractions(steps + 1)[1:, None] * (goal - p)
    if tool is not None and params.tool_points >= 2:
        pts = (pts[:, None, :] + _fractions(params.tool_points)[None, :, None] * tool).reshape(-1, 3)
    d, _ = ob.distance(pts)
    return float(np.min(d)) > margin


def field_velocity(p: np.ndarray, goal: np.ndarray, obstacles: list[Obstacle],
                   params: PlannerParams, state: FieldState | None = None,
                   tool: np.ndarray | None = None):
    """The field's velocity at `p` (before saturation) and its parts.

    With `state`, the per-obstacle tangent memory and passed flags are updated in place;
    without it the tangential term uses the goal projection afresh (no memory). With
    `tool` (tip -> wrist vector), distances are to the tool segment (docs/case_study.md,
    "Potential-field planner").
    """
    v_att = params.attractive_gain * (goal - p)
    v_rep = np.zeros(3)
    v_tan = np.zeros(3)
    rho0, eta = params.influence_distance, params.eta
    clearances = []
    for j, ob in enumerate(obstacles):
        d, n = tool_distance(ob, p, tool, params.tool_points)
        rho = max(d - params.clearance_margin, 1e-4)
        clearances.append(rho)
        if rho >= rho0:
            if state is not None:
                state.tangents[j] = 0.0
                state.passed[j] = 0
            continue
        rep = eta * (1.0 / rho - 1.0 / rho0) / rho ** 2 * n
        if params.repulsion == "goal-aware":
            # -grad(sigma U) = sigma (-grad U) - U grad(sigma): the first term still points
            # away from the obstacle (and scales the tangent below), the second toward the goal
            to_goal = goal - p
            rg2, s2 = float(to_goal @ to_goal), params.goal_distance ** 2
            sigma = rg2 / (rg2 + s2)
            U = 0.5 * eta * (1.0 / rho - 1.0 / rho0) ** 2
            rep = sigma * rep
            v_rep += rep + U * 2.0 * s2 / (rg2 + s2) ** 2 * to_goal
        else:
            v_rep += rep
        g = goal - p
        if float(g @ n) >= 0.0:  # the goal is not behind this obstacle: passed
            if state is not None:
                state.passed[j] = 1
            continue
        if state is not None and state.passed[j]:
            continue
        if params.tangent_release == "clear-path" and _path_clear(ob, p, goal, tool, params):
            if state is not None:
                state.passed[j] = 1
            continue
        prev = state.tangents[j] if state is not None else np.zeros(3)
        t = prev - (prev @ n) * n if prev @ prev > 0.0 else g - (g @ n) * n
        if _norm(t) < 1e-6 * max(_norm(g), 1e-9):
            t = _fallback_tangent(n)
        t = t / _norm(t)
        if state is not None:
            state.tangents[j] = t
        v_tan += params.tangential_gain * _norm(rep) * t
    return v_att + v_rep + v_tan, {"attractive": v_att, "repulsive": v_rep,
                                   "tangential": v_tan, "clearances": clearances}


def compiled_field_velocity(packed: field_core.PackedObstacles, p, goal,
                            params: PlannerParams, state: FieldState | None = None,
                            tool: np.ndarray | None = None):
    """`field_velocity`'s velocity and clearances (m,) by the compiled
    `field_core.field_velocity_core`, `state` updated alike."""
    m = len(packed.kind)
    return field_core.field_velocity_core(
        np.asarray(p, float), np.asarray(goal, float), packed.kind, packed.R, packed.c,
        packed.rotated, packed.params, np.zeros(3) if tool is None else tool,
        tool is not None, params.tool_points, params.attractive_gain,
        params.influence_distance, params.eta, params.clearance_margin,
        params.repulsion == "goal-aware", params.goal_distance,
        params.tangent_release == "clear-path", params.tangential_gain, PATH_SAMPLES_MAX,
        state is not None, np.zeros((m, 3)) if state is None else state.tangents,
        np.zeros(m) if state is None else state.passed)


class PotentialField:
    """The planner's numeric core: `step` advances the reference by one period."""

    def __init__(self, goal: RigidTransform, obstacles: list[Obstacle],
                 params: PlannerParams | None = None, tool_length: float = 0.0,
                 goal_tolerance: float = DEFAULT_GOAL_TOLERANCE):
        self.params = params or PlannerParams()
        self.tool_length = float(tool_length)
        self.params.validate()
        if not (math.isfinite(goal_tolerance) and goal_tolerance > 0):
            raise ValueError(f"goal_tolerance must be > 0 m (got {goal_tolerance!r})")
        self.goal_tolerance = float(goal_tolerance)
        self.set_goal(goal)
        self.obstacles = list(obstacles)
        # the compiled field (`runtime.jit`) where it is on and knows every shape
        self.packed = (field_core.PackedObstacles(self.obstacles)
                       if jit.enabled() and field_core.PackedObstacles.supports(self.obstacles)
                       else None)

    def set_goal(self, goal: RigidTransform) -> None:
        """Aim the field at `goal` (the planner system calls it with its `goal_pose`
        input every period)."""
        self.goal_p = np.asarray(goal.translation(), float).copy()
        self.goal_R = goal.rotation().matrix().copy()

    def initial_state(self, pose: RigidTransform) -> FieldState:
        m = len(self.obstacles)
        return FieldState(p_ref=np.asarray(pose.translation(), float).copy(),
                          R_ref=pose.rotation().matrix().copy(), v=np.zeros(3),
                          omega=np.zeros(3), tangents=np.zeros((m, 3)), passed=np.zeros(m))

    def step(self, state: FieldState, measured: RigidTransform | None = None) -> FieldState:
        P = self.params
        dt = P.period
        if measured is not None and P.max_lag > 0:
            p_meas = np.asarray(measured.translation(), float)
            if _norm(p_meas - state.p_ref) > P.replan_lag:
                # the arm is held back (e.g. a link against an obstacle): plan again from
                # where the tool is, so the field routes it from there (dissertation ch. V: re-plan
                # as the knowledge of the terrain changes)
                state.p_ref = p_meas.copy()
        tool = -self.tool_length * state.R_ref[:, 2] if self.tool_length > 0 else None
        if self.packed is not None:
            v, _ = compiled_field_velocity(self.packed, state.p_ref, self.goal_p, P, state, tool)
        else:
            v, _ = field_velocity(state.p_ref, self.goal_p, self.obstacles, P, state, tool)
        v = _saturate(v, P.max_speed)
        field_speed = float(_norm(v))  # a stall is the field's, not a wait for the arm
        if measured is not None and P.max_lag > 0:
            lag = _norm(p_meas - state.p_ref)
            v = v * min(max(2.0 - lag / P.max_lag, 0.0), 1.0)
        omega = _saturate(P.orientation_gain * so3_log(self.goal_R @ state.R_ref.T),
                          P.max_angular_speed)
        state.p_ref = state.p_ref + v * dt
        state.R_ref = RotationMatrix.ProjectToRotationMatrix(  # stay on SO(3)
            so3_exp(omega * dt) @ state.R_ref).matrix()
        state.v, state.omega = v, omega
        far = _norm(self.goal_p - state.p_ref) > self.goal_tolerance
        if far and field_speed < P.stall_speed:
            state.stall_timer += dt
        else:
            state.stall_timer = 0.0
        state.stalled = bool(far and state.stall_timer >= P.stall_time)
        return state


def plan_path(core: PotentialField, start: RigidTransform,
              duration: float) -> tuple[np.ndarray, list[FieldState]]:
    """Run the core alone for `duration` s (the arm assumed to follow perfectly): the
    reference path (k, 3) and the states, for tests, notebooks and plots."""
    s = core.initial_state(start)
    path, states = [s.p_ref.copy()], []
    for _ in range(int(round(duration / core.params.period))):
        measured = RigidTransform(RotationMatrix(s.R_ref), s.p_ref)
        s = core.step(s, measured)
        path.append(s.p_ref.copy())
        states.append(FieldState(**{k: np.copy(v) if isinstance(v, np.ndarray) else v
                                    for k, v in vars(s).items()}))
    return np.array(path), states


def step_params(core: PotentialField) -> np.ndarray:
    """`field_core.planner_step_core`'s numbers: `core`'s parameters, read at every
    period as `PotentialField.step` reads them."""
    P = core.params
    return np.array([P.max_lag, P.replan_lag, core.tool_length, P.tool_points,
                     P.attractive_gain, P.influence_distance, P.eta, P.clearance_margin,
                     P.repulsion == "goal-aware", P.goal_distance,
                     P.tangent_release == "clear-path", P.tangential_gain, PATH_SAMPLES_MAX,
                     P.max_speed, P.orientation_gain, P.max_angular_speed, P.period,
                     core.goal_tolerance, P.stall_speed, P.stall_time], float)


class PotentialFieldPlanner(LeafSystem):
    """Discrete planner (period `params.period`): `goal_pose` and `end_effector_pose`
    (RigidTransforms) in; `desired_pose` (RigidTransform), `desired_spatial_velocity`
    ([omega; v] of the tip, world frame), `desired_position` (the reference point) and
    `status` ([stalled, distance from the reference to the goal in m]) out.

    The goal is read every period. A new goal (any change of `goal_pose`) restarts the
    field at the measured tip pose with its memory cleared: the tangents and passed flags
    belong to the old goal's way round the obstacles (dissertation ch. V: re-plan as the task
    changes). Its discrete state: one group per output read by others, and the field's
    memory as named slices of one group (`_MEMORY`, the goal it aims at among them);
    every output but `desired_pose` is a state output port."""

    # state groups: the outputs' (`desired_position`; `spatial_velocity`, [omega; v];
    # `status`, [stalled, distance to goal]) and the field's `memory` (named slices of one
    # group: what only the planner reads, one read and one write per period)
    _MEMORY = (("rotation", 9), ("tangents", "3m"), ("passed", "m"), ("stall_timer", 1),
               ("goal", 12))

    def __init__(self, obstacles: list[Obstacle], params: PlannerParams | None = None,
                 tool_length: float = 0.0, goal_tolerance: float = DEFAULT_GOAL_TOLERANCE):
        super().__init__()
        self.core = PotentialField(RigidTransform(), obstacles, params, tool_length,
                                   goal_tolerance)
        m = len(self.core.obstacles)
        sizes = {"3m": 3 * m, "m": m}
        self._slices, start = {}, 0
        for name, size in self._MEMORY:
            size = sizes.get(size, size)
            self._slices[name] = slice(start, start + size)
            start += size
        self._goal_in = self.DeclareAbstractInputPort("goal_pose", Value(RigidTransform()))
        self._pose_in = self.DeclareAbstractInputPort("end_effector_pose",
                                                      Value(RigidTransform()))
        self._group = {name: self.DeclareDiscreteState(size) for name, size in (
            ("desired_position", 3), ("spatial_velocity", 6), ("status", 2),
            ("memory", start))}
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.core.params.period, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "desired_pose", lambda: Value(RigidTransform()), self._calc_pose,
            prerequisites_of_calc={self.discrete_state_ticket(self._group["desired_position"]),
                                   self.discrete_state_ticket(self._group["memory"])})
        self.DeclareStateOutputPort("desired_spatial_velocity", self._group["spatial_velocity"])
        self.DeclareStateOutputPort("desired_position", self._group["desired_position"])
        self.DeclareStateOutputPort("status", self._group["status"])

    def field_state(self, context) -> FieldState:
        """The core's state as held in `context`: views into a private copy of each state
        group (`step` writes only its tangent and passed entries)."""
        state = context.get_discrete_state()
        p, V, status, memory = (state.get_value(self._group[k]) for k in (
            "desired_position", "spatial_velocity", "status", "memory"))
        V, memory, sl = V.copy(), memory.copy(), self._slices  # one copy each, sliced
        return FieldState(p_ref=p.copy(), R_ref=memory[sl["rotation"]].reshape(3, 3),
                          v=V[3:], omega=V[:3], tangents=memory[sl["tangents"]].reshape(-1, 3),
                          passed=memory[sl["passed"]],
                          stall_timer=float(memory[sl["stall_timer"]][0]),
                          stalled=bool(status[0] > 0.5))

    def _goal_vector(self) -> np.ndarray:
        """The goal the core aims at, as the memory holds it: [p; R row by row]."""
        return np.concatenate([self.core.goal_p, self.core.goal_R.ravel()])

    def _store(self, s: FieldState, discrete_state, goal: np.ndarray) -> None:
        memory = np.concatenate([s.R_ref.ravel(), s.tangents.ravel(), s.passed,
                                 [s.stall_timer], goal])
        for name, value in (("desired_position", s.p_ref),
                            ("spatial_velocity", np.concatenate([s.omega, s.v])),
                            ("status", np.array([float(s.stalled), _norm(self.core.goal_p - s.p_ref)])),
                            ("memory", memory)):
            discrete_state.set_value(self._group[name], value)

    def set_field_state(self, context, s: FieldState) -> None:
        """Write `s` into `context` (tests and tools that start the planner mid-plan),
        aimed at the goal the core holds."""
        self._store(s, context.get_mutable_discrete_state(), self._goal_vector())

    def _read_goal(self, context) -> np.ndarray:
        self.core.set_goal(self._goal_in.Eval(context))
        return self._goal_vector()

    def _initialize(self, context, discrete_state):
        goal = self._read_goal(context)
        self._store(self.core.initial_state(self._pose_in.Eval(context)), discrete_state, goal)

    def _update(self, context, discrete_state):
        goal = self._read_goal(context)
        measured = self._pose_in.Eval(context)
        held = context.get_discrete_state(self._group["memory"]).value()[self._slices["goal"]]
        same_goal = np.array_equal(goal, held)
        if same_goal and self.core.packed is not None:  # one compiled call
            state = context.get_discrete_state()
            packed = self.core.packed
            groups = field_core.planner_step_core(
                state.get_value(self._group["desired_position"]),
                state.get_value(self._group["memory"]),
                np.asarray(measured.translation(), float), goal, packed.kind, packed.R,
                packed.c, packed.rotated, packed.params, step_params(self.core))
            for name, value in zip(("desired_position", "spatial_velocity", "status",
                                    "memory"), groups):
                discrete_state.set_value(self._group[name], value)
            return
        if same_goal:
            state = self.field_state(context)
        else:  # a new goal: plan again from where the tool is
            state = self.core.initial_state(measured)
        self._store(self.core.step(state, measured), discrete_state, goal)

    def _calc_pose(self, context, output):
        p = context.get_discrete_state(self._group["desired_position"]).value()
        memory = context.get_discrete_state(self._group["memory"]).value()
        R = memory[self._slices["rotation"]].reshape(3, 3)
        output.set_value(RigidTransform(RotationMatrix(R), p))

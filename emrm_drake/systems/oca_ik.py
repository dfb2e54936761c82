"""Obstacle-collision-avoidance inverse kinematics (dissertation ch. III, eq. 17-22 and 19).

`OcaIk` (a discrete Drake system, parameters `OcaIkParams`) turns the planner's desired
pose and velocity into desired joint states: weighted damped least squares over the 6-D
end-effector task and one task per link that an IR sensor sees (`solve_wdls`), minimised
exactly over the joint-rate box (`box_qp`). The law and the choices where the dissertation is
silent or wrong: docs/case_study.md, "OCA inverse kinematics (ch. III, eq. 17-22)".
"""

import math
import typing
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem
from scipy.linalg.lapack import dgesv as _dgesv

from emrm_drake.arm.plant import make_plant
from emrm_drake.arm.spec import as_chain
from emrm_drake.mechanics.kinematics import home_joint_frames, home_tip_pose, twists
from emrm_drake.mechanics.lie import so3_exp, so3_log
from emrm_drake.runtime.checks import Range, check_ranges, short
from emrm_drake.runtime.jit import enabled as jit_enabled
from emrm_drake.systems.ik_core import box_qp_core, ik_step_core
from emrm_drake.systems.planner import MOTION_PERIOD


CALIBRATIONS = ("desired", "measured")


@dataclass
class OcaIkParams:
    period: float = MOTION_PERIOD  # s
    position_gain: float = 10.0  # 1/s, task-space error feedback
    orientation_gain: float = 10.0  # 1/s
    rotation_weight: float = 0.05 ** 2  # m^2/rad^2: 1 rad of error weighs like 50 mm
    surface_of_influence: float = 0.008  # R_o, m (within the sensors' range)
    obstacle_weight: float = 20.0  # w_i at d <= R_o / 2 (position task weight is 1)
    obstacle_gain: float = 20.0  # k_z, 1/s
    damping: float = 0.01  # sqrt of W_v, m
    # 1/s: with a `posture` input [q_p; v_p] (a planned joint path), W_v damps qdot toward
    # the tip task's null-space part of v_p + posture_gain (q_p - q_d) instead of zero
    posture_gain: float = 5.0
    limit_margin: float = 1e-4  # m or rad, inside each joint range
    max_acceleration: float = 8.0  # rad/s^2 or m/s^2, every joint: bounds desired_acceleration
    offset_time: float = 0.05  # s, the calibration offset's low-pass time constant
    # The calibration offset is the measured tip pose minus the nominal tip pose at the
    # "desired" joints (the IK's own command: it absorbs the model error and the joint
    # controller's tracking error, a task-space integral action) or at the "measured"
    # joints (the model error alone: the tip then ends J e away, e the tracking error).
    calibration: str = "desired"

    # every number's range: the damping's floor keeps the WDLS matrix positive definite,
    # the limit margin's ceiling below half the shortest joint range (30 mm)
    RANGES: typing.ClassVar[dict] = {
        "period": Range(1e-3, 0.1, "s"), "position_gain": Range(0.0, 1e3, "1/s"),
        "orientation_gain": Range(0.0, 1e3, "1/s"), "rotation_weight": Range(0.0, 1e3, "m^2"),
        "surface_of_influence": Range(0.0, 1.0, "m", open_lo=True),
        "obstacle_weight": Range(0.0, 1e6), "obstacle_gain": Range(0.0, 1e3, "1/s"),
        "damping": Range(1e-6, 1.0, "m"), "posture_gain": Range(0.0, 1e3, "1/s"),
        "limit_margin": Range(0.0, 0.01, "m or rad"),
        "max_acceleration": Range(0.0, 1e3, "m/s^2 or rad/s^2", open_lo=True),
        "offset_time": Range(0.0, 60.0, "s")}

    def validate(self, where: str = "ik") -> None:
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"{where}.calibration must be one of {', '.join(CALIBRATIONS)} "
                             f"(got {short(self.calibration)})")
        check_ranges(self, self.RANGES, where)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def obstacle_weight(d, params: OcaIkParams):
    """w_i(d): 0 at d >= R_o, rising C1 to `obstacle_weight` at R_o / 2, then growing like
    (R_o / 2d)^2 toward contact: a barrier, so a soft task becomes nearly hard where it
    must (a constant weight lets a persistent end-effector error push a link into an
    obstacle)."""
    R = params.surface_of_influence
    d = np.asarray(d, float)
    barrier = np.maximum(1.0, (0.5 * R / np.maximum(d, 1e-4)) ** 2)
    return params.obstacle_weight * smoothstep((R - d) / (0.5 * R)) * barrier


def apply_offset(X: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The 4x4 pose X moved by a calibration offset [rotation vector; translation] (world
    frame), as `pose_error` measures one; -offset moves it back."""
    out = X.copy()
    out[:3, :3] = so3_exp(offset[:3]) @ X[:3, :3]
    out[:3, 3] = X[:3, 3] + offset[3:]
    return out


def pose_error(X_d: np.ndarray, X: np.ndarray) -> np.ndarray:
    """[rotation vector of R_d R'; p_d - p] for 4x4 poses, world frame."""
    return np.concatenate([so3_log(X_d[:3, :3] @ X[:3, :3].T), X_d[:3, 3] - X[:3, 3]])


def box_qp(A, b, lo, hi, active=None, max_iterations: int | None = None):
    """`box_qp_numpy`'s minimum, from the compiled core (`box_qp_core`) when compiled
    cores are on (`runtime.jit.enabled`), else from `box_qp_numpy` itself; the same
    arguments and result, to rounding (tested to 1e-12)."""
    if not jit_enabled():
        return box_qp_numpy(A, b, lo, hi, active, max_iterations)
    n = len(b)
    at = (np.zeros(n) if active is None else np.sign(np.asarray(active, dtype=float)))
    x, at, done = box_qp_core(np.ascontiguousarray(A, dtype=float),
                              np.ascontiguousarray(b, dtype=float),
                              np.ascontiguousarray(lo, dtype=float),
                              np.ascontiguousarray(hi, dtype=float), at,
                              box_qp_iterations(n) if max_iterations is None
                              else int(max_iterations))
    return (x, at) if done else _bvls(A, b, lo, hi)


def box_qp_iterations(n: int) -> int:
    """How many active-set moves the bounded solve makes before BVLS takes over."""
    return 50 + 10 * n


def box_qp_numpy(A, b, lo, hi, active=None, max_iterations: int | None = None):
    """(x, active): argmin 1/2 x' A x - b' x subject to lo <= x <= hi (A symmetric
    positive definite) and its active set (+1 at hi, -1 at lo, 0 free).

    An active-set method: start from `active` (the last IK period's: it rarely changes)
    or from the free optimum with every joint outside its bounds held at that bound;
    re-solve the free joints; hold the one most outside its bounds, or, once all are
    inside, release the held joint whose multiplier has the wrong sign (the cost falls
    by moving it off its bound). It stops at the KKT point, the exact minimum (tested
    against SciPy's BVLS from random starts), in one or two 7 x 7 solves in practice
    (at most 7 in the case study). Each iteration moves one bound, so the count grows
    with n, and without a ratio test finishing is not guaranteed in theory: after
    `max_iterations` (default 50 + 10 n) it hands the problem to SciPy's BVLS (exact,
    about 250 us) instead of returning an unfinished iterate."""
    n = len(b)
    if max_iterations is None:
        max_iterations = box_qp_iterations(n)
    if active is None or not np.asarray(active).any():
        x = _solve(A, b)
        above, below = x > hi, x < lo
        if not (above.any() or below.any()):  # most IK periods: no bound binds
            return x, np.zeros(n)
        at = above.astype(float) - below
    else:
        at = np.sign(np.asarray(active, dtype=float))
    for _ in range(max_iterations):
        free = at == 0
        x = np.where(at > 0, hi, lo)
        if free.any():
            held = ~free
            x[free] = _solve(A[np.ix_(free, free)], (b - A[:, held] @ x[held])[free])
            violation = np.where(free, np.maximum(x - hi, lo - x), 0.0)
            k = int(np.argmax(violation))
            if violation[k] > 1e-12:
                at[k] = 1.0 if x[k] > hi[k] else -1.0
                continue
        g = A @ x - b  # at hi optimal iff g <= 0; at lo iff g >= 0
        wrong = at * g  # > 0: held against the side the cost pulls away from
        k = int(np.argmax(wrong))
        if wrong[k] <= 1e-12:
            return np.minimum(np.maximum(x, lo), hi), at
        at[k] = 0.0
    return _bvls(A, b, lo, hi)


def _solve(A, b):
    """np.linalg.solve's LAPACK call (dgesv, the same LU and the same bits) without its
    wrapper, which costs three times the 7 x 7 solve itself."""
    x, info = _dgesv(A, b)[2:]
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return x


def _bvls(A, b, lo, hi):
    """`box_qp` by SciPy's bounded-variable least squares: with A = L L', the cost is
    1/2 |L' x - L^-1 b|^2 + const."""
    from scipy.optimize import lsq_linear

    x = np.array(lo, dtype=float)
    free = hi - lo > 1e-15  # a joint whose box is a point (lo = hi) is fixed: BVLS needs lo < hi
    if free.any():
        Af = A[np.ix_(free, free)]
        bf = b[free] - A[np.ix_(free, ~free)] @ x[~free]
        L = np.linalg.cholesky(Af)
        x[free] = lsq_linear(L.T, np.linalg.solve(L, bf), bounds=(lo[free], hi[free]),
                             method="bvls", tol=1e-12).x
    x = np.minimum(np.maximum(x, lo), hi)
    return x, np.where(x >= hi, 1.0, np.where(x <= lo, -1.0, 0.0))


@dataclass(frozen=True, kw_only=True)
class WdlsParams:
    """What eq. 19 holds fixed for one arm and one IK: the joint bounds, the end-effector
    task's weight, the damping and the period. Built once (`OcaIk` builds its own from the
    chain and `OcaIkParams`), read every period by `wdls_problem`; the arrays are
    read-only copies, so the per-period call checks nothing."""

    lower: np.ndarray  # joint positions the step must stay above, m or rad
    upper: np.ndarray  # ... and below
    vmax: np.ndarray  # joint rate bound, m/s or rad/s
    task_weight: np.ndarray  # W_x, the diagonal weight of the end-effector task's rows
    damping: float  # sqrt of W_v
    dt: float  # s, the step the rates are held for
    amax: float = math.inf  # joint acceleration bound (with v_prev), m/s^2 or rad/s^2

    def __post_init__(self):
        for name in ("lower", "upper", "vmax", "task_weight"):
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim != 1:
                raise ValueError(f"WdlsParams.{name} must be a vector (got shape {value.shape})")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        if not (self.lower.shape == self.upper.shape == self.vmax.shape):
            raise ValueError(f"WdlsParams: lower, upper and vmax must have one length (got "
                             f"{len(self.lower)}, {len(self.upper)}, {len(self.vmax)})")
        for name in ("damping", "dt", "amax"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"WdlsParams.dt must be > 0 s (got {self.dt!r})")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"WdlsParams.damping must be >= 0 (got {self.damping!r})")
        if not self.amax >= 0:
            raise ValueError(f"WdlsParams.amax must be >= 0 (got {self.amax!r})")


def wdls_problem(params: WdlsParams, q, Jx, xdot, obstacles=None, v_prev=None,
                 rest_rate=None):
    """Eq. 19 at joints q as the QP min 1/2 qdot' A qdot - b' qdot over lo <= qdot <= hi:
    (A, b, lo, hi). The step's tasks: the end-effector's rows Jx and rates xdot (weighted
    by `params.task_weight`) and `obstacles`, None or (Jz, wz, zdot): one row, weight and
    rate per obstacle task. The box bounds each joint's rate so its step of `params.dt`
    stays in [lower, upper], under vmax and, given v_prev, within amax dt of it. With
    `rest_rate` the damping term is damping^2 |qdot - rest_rate|^2 instead of damping^2
    |qdot|^2."""
    n = Jx.shape[1]
    Wx, damping, dt, vmax = params.task_weight, params.damping, params.dt, params.vmax
    A = Jx.T @ (Wx[:, None] * Jx)
    A.flat[::n + 1] += damping ** 2
    b = Jx.T @ (Wx * xdot)
    if rest_rate is not None:
        b += damping ** 2 * rest_rate
    if obstacles is not None:
        Jz, wz, zdot = obstacles
        if len(wz):
            A += Jz.T @ (wz[:, None] * Jz)
            b += Jz.T @ (wz * zdot)
    lo = np.maximum(-vmax, (params.lower - q) / dt)
    hi = np.minimum(vmax, (params.upper - q) / dt)
    amax = params.amax
    if v_prev is not None and np.isfinite(amax):
        lo = np.maximum(lo, np.minimum(v_prev - amax * dt, hi))
        hi = np.minimum(hi, np.maximum(v_prev + amax * dt, lo))
    return A, b, lo, hi


def solve_wdls(params: WdlsParams, q, Jx, xdot, obstacles=None, v_prev=None) -> np.ndarray:
    """Eq. 19 with joint position, velocity and acceleration limits: the weighted damped
    least squares as a box-constrained QP (`wdls_problem`, the same arguments), solved
    exactly (`box_qp`). Clamping the joints that leave their bounds and re-solving the
    rest, which we did first, is not the minimum: it kept a saturated joint moving where
    the end-effector task sent it even when the obstacle tasks wanted it back, and let a
    lagging end-effector cut into a rock (reach_right)."""
    return box_qp(*wdls_problem(params, q, Jx, xdot, obstacles, v_prev))[0]


_ORIGIN = np.zeros(3)
_EMPTY = np.zeros(0)


def _offset_gain(P: OcaIkParams) -> float:
    """The calibration offset's low-pass gain per period."""
    return P.period / (P.offset_time + P.period) if P.offset_time > 0 else 1.0


DEFAULT_SENSOR_RANGE = 0.010  # m: the IR sensors see this far


class OcaIk(LeafSystem):
    """Discrete OCA-IK. Inputs: `desired_pose` (RigidTransform), `desired_spatial_velocity`
    ([omega; v] of the tip), `end_effector_pose` (measured RigidTransform),
    `estimated_state` ([q; v] measured), `geometry_query` (the simulated SceneGraph's
    QueryObject) and, with `posture_input`, `posture` ([q; v] of a planned path; NaN: none,
    what `GuideOrField` sends once it follows the field). Outputs: `desired_state`,
    `desired_acceleration`, `clearance`
    (per arm body, the sensed distance, `sensor_range` when nothing is seen) and
    `active_tasks` (number of active obstacle tasks).

    It knows the nominal arm only: `arm_geometries` maps each collision GeometryId of the
    simulated arm to its body's name (`arm.plant.arm_collision_geometries`), which is all
    the IR sensors need to tell which link sees an obstacle. Its discrete state is one
    named group per quantity (`_GROUPS`); the outputs but `desired_state` are state ports.
    """

    def __init__(self, nominal_spec, arm_geometries: dict, params: OcaIkParams | None = None,
                 sensor_range: float = DEFAULT_SENSOR_RANGE, posture_input: bool = False):
        super().__init__()
        self.params = params or OcaIkParams()
        self.params.validate()
        if not (math.isfinite(sensor_range) and sensor_range > 0):
            raise ValueError(f"sensor_range must be > 0 m (got {sensor_range!r})")
        if self.params.surface_of_influence > sensor_range:
            raise ValueError(f"ik.surface_of_influence must be at most the sensor range "
                             f"{sensor_range:g} m (got {self.params.surface_of_influence:g})")
        self.sensor_range = float(sensor_range)
        self.spec = nominal_spec
        chain = as_chain(nominal_spec)
        self.n = n = chain.num_dof
        self.body_names = [b.name for b in chain.bodies]
        self._nominal = make_plant(nominal_spec)
        self._nominal_context = self._nominal.CreateDefaultContext()
        self._tip = self._nominal.GetFrameByName("ee_tip")
        self._world = self._nominal.world_frame()
        index = {name: i for i, name in enumerate(self.body_names)}
        unknown = sorted({b for b in arm_geometries.values() if b not in index})
        if unknown:
            raise ValueError(f"arm_geometries name bodies the nominal arm lacks: {unknown}")
        self._body_of_geometry = {gid: index[b] for gid, b in arm_geometries.items()}
        self._nb = nb = len(self.body_names)
        P = self.params
        self._task_gain = np.array([P.orientation_gain] * 3 + [P.position_gain] * 3)
        # eq. 19's fixed part, once: `step` reads it every period (so damping, period and
        # max_acceleration are read from `params` here, as the limits and gains are)
        self.wdls = WdlsParams(lower=chain.lower_limits + P.limit_margin,
                               upper=chain.upper_limits - P.limit_margin,
                               vmax=chain.velocity_limits,
                               task_weight=[P.rotation_weight] * 3 + [1.0] * 3,
                               damping=P.damping, dt=P.period, amax=P.max_acceleration)
        self.lower, self.upper = self.wdls.lower, self.wdls.upper
        # what the compiled step reads besides the period's inputs and `_scalars`: the
        # nominal arm's product of exponentials, the gains and the limits, packed once
        W = self.wdls
        self._core_arrays = (np.ascontiguousarray(twists(chain)),
                             np.ascontiguousarray(home_joint_frames(chain)),
                             np.ascontiguousarray(home_tip_pose(chain)),
                             np.array([self._task_gain, W.task_weight]),
                             np.array([W.lower, W.upper, W.vmax]))

        self._desired_pose = self.DeclareAbstractInputPort("desired_pose", Value(RigidTransform()))
        self._desired_velocity = self.DeclareVectorInputPort("desired_spatial_velocity", 6)
        self._measured_pose = self.DeclareAbstractInputPort("end_effector_pose",
                                                            Value(RigidTransform()))
        self._state_in = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._query = self.DeclareAbstractInputPort("geometry_query", Value(QueryObject()))
        self._posture = (self.DeclareVectorInputPort("posture", 2 * n) if posture_input
                         else None)
        # `sample`: [q_d; v_d; t_k] of the last update (what the first-order hold
        # interpolates); a_d; per-body sensed clearance; the number of active obstacle
        # tasks (each an output); and the IK's own `memory`: the calibration offset
        # [rotation vector; position] and the rate bounds' active set (box_qp's start),
        # named slices of one group. Few groups: each costs a Python round trip per update.
        sizes = {"sample": 2 * n + 1, "a_d": n, "clearance": nb, "active_tasks": 1,
                 "memory": 6 + n}
        self._memory = {"offset": slice(0, 6), "bounds_active": slice(6, 6 + n)}
        self._group = {name: self.DeclareDiscreteState(size) for name, size in sizes.items()}
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.params.period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._group["sample"]),
                                   self.time_ticket()})
        self.DeclareStateOutputPort("desired_acceleration", self._group["a_d"])
        self.DeclareStateOutputPort("clearance", self._group["clearance"])
        self.DeclareStateOutputPort("active_tasks", self._group["active_tasks"])
        self.DeclareStateOutputPort("desired_sample", self._group["sample"])

    def _store(self, discrete_state, q_d, v_d, t_k, offset, bounds_active, a_d, clearance,
               active_tasks) -> None:
        group = self._group
        discrete_state.set_value(group["sample"], np.concatenate([q_d, v_d, [t_k]]))
        discrete_state.set_value(group["a_d"], a_d)
        discrete_state.set_value(group["clearance"], clearance)
        discrete_state.set_value(group["active_tasks"], np.array([active_tasks]))
        discrete_state.set_value(group["memory"], np.concatenate([offset, bounds_active]))

    def _values(self, context) -> dict:
        """q_d, v_d, t_k, offset and bounds_active as held in `context` (views)."""
        state = context.get_discrete_state()
        sample, memory = (state.get_value(self._group[k]) for k in ("sample", "memory"))
        n = self.n
        return {"q_d": sample[:n], "v_d": sample[n:2 * n], "t_k": sample[2 * n],
                **{k: memory[sl] for k, sl in self._memory.items()}}

    # ----------------------------------------------------------------- kinematics
    def tip_pose_and_jacobian(self, q, jacobian: bool = True):
        """The nominal tip pose (4x4) and its [omega; v_tip] world Jacobian at q: what
        `kinematics.pose_and_jacobians` gives (tested equal), from the nominal plant's C++
        kinematics: what `step_numpy` uses (the compiled step has the product of
        exponentials inside it). Leaves the plant's context at q."""
        p, c, world = self._nominal, self._nominal_context, self._world
        p.SetPositions(c, q)
        X = p.CalcRelativeTransform(c, world, self._tip).GetAsMatrix4()
        if not jacobian:
            return X, None
        return X, p.CalcJacobianSpatialVelocity(c, JacobianWrtVariable.kV, self._tip,
                                                _ORIGIN, world, world)

    # ----------------------------------------------------------------- calibration
    def model_offset(self, X_m, q_m) -> np.ndarray:
        """Measured minus nominal tip pose at the measured q: [rotation vector; position]."""
        return pose_error(X_m, self.tip_pose_and_jacobian(q_m, jacobian=False)[0])

    def _initialize(self, context, discrete_state):
        q_m = self._state_in.Eval(context)[:self.n]
        q_d = np.clip(q_m, self.lower, self.upper)
        offset = self.model_offset(self._measured_pose.Eval(context).GetAsMatrix4(), q_m)
        self._store(discrete_state, q_d=q_d, v_d=np.zeros(self.n), a_d=np.zeros(self.n),
                    offset=offset, t_k=context.get_time(),
                    clearance=np.full(self._nb, self.sensor_range), active_tasks=0.0,
                    bounds_active=np.zeros(self.n))

    # ----------------------------------------------------------------- sensing
    def sense(self, query: QueryObject):
        """Per arm body: (distance, witness point in the body frame, unit normal from the
        obstacle to the body) of its closest sensed pair within `sensor_range`."""
        inspector = query.inspector()
        best = {}
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(self.sensor_range):
            ia = self._body_of_geometry.get(pair.id_A, -1)
            ib = self._body_of_geometry.get(pair.id_B, -1)
            for i, gid, p_G, sign in ((ia, pair.id_A, pair.p_ACa, 1.0),
                                      (ib, pair.id_B, pair.p_BCb, -1.0)):
                if i <= 0:  # world geometry, or the welded base (index 0) which cannot move
                    continue
                if i in best and best[i][0] <= pair.distance:
                    continue
                p_B = inspector.GetPoseInFrame(gid) @ p_G
                best[i] = (pair.distance, p_B, sign * np.asarray(pair.nhat_BA_W))
        return best

    # ----------------------------------------------------------------- update
    def _update(self, context, discrete_state):
        held = self._values(context)
        out = self.step(held["q_d"], held["v_d"], held["offset"],
                        self._desired_pose.Eval(context).GetAsMatrix4(),
                        self._desired_velocity.Eval(context),
                        self._state_in.Eval(context)[:self.n],
                        self._measured_pose.Eval(context).GetAsMatrix4(),
                        self.sense(self._query.Eval(context)), held["bounds_active"],
                        None if self._posture is None else self._posture.Eval(context))
        self._store(discrete_state, q_d=out["q_d"], v_d=out["v_d"], a_d=out["a_d"],
                    offset=out["offset"], t_k=context.get_time(), clearance=out["clearance"],
                    active_tasks=float(out["active"]), bounds_active=out["bounds_active"])

    def step(self, q_d, v_d, offset, X_d, V_d, q_m, X_m, sensed, bounds_active=None,
             posture=None) -> dict:
        """One period of eq. 19 (`step_numpy`'s arguments and result): compiled
        (`ik_core.ik_step_core`) when compiled cores are on, else `step_numpy` itself."""
        if not jit_enabled():
            return self.step_numpy(q_d, v_d, offset, X_d, V_d, q_m, X_m, sensed,
                                   bounds_active, posture)
        sensed_rows = np.array([(i, d, *p_B, *u) for i, (d, p_B, u) in sensed.items()],
                               float).reshape(len(sensed), 8)
        at = (np.zeros(self.n) if bounds_active is None
              else np.asarray(bounds_active, dtype=float))
        posture = _EMPTY if posture is None else np.asarray(posture, dtype=float)
        (q_next, qdot, a_d, offset, clearance, active, at, done, A, b, lo, hi, Jx, xdot, Jz,
         wz) = ik_step_core(np.asarray(q_d, float), np.asarray(v_d, float),
                            np.asarray(offset, float), np.asarray(X_d, float),
                            np.asarray(V_d, float), np.asarray(q_m, float),
                            np.asarray(X_m, float), sensed_rows, at, posture, *self._core_arrays,
                            self._scalars())
        if not done:
            qdot, at = _bvls(A, b, lo, hi)
            period = self.params.period
            q_next, a_d = q_d + qdot * period, (qdot - v_d) / period
        return {"q_d": q_next, "v_d": qdot, "a_d": a_d, "offset": offset,
                "clearance": clearance, "active": int(active), "bounds_active": at,
                "task_jacobian": Jx, "task_rate": xdot, "obstacle_jacobian": Jz,
                "obstacle_weight": wz}

    def _scalars(self) -> np.ndarray:
        """The compiled step's numbers, read from `params` at every period as the numpy
        step reads them (the obstacle task's, the posture gain, the calibration)."""
        P, W = self.params, self.wdls
        return np.array([self._nb, _offset_gain(P), P.calibration == "desired",
                         self.sensor_range, P.surface_of_influence, P.obstacle_weight,
                         P.obstacle_gain, P.posture_gain, W.damping, W.dt, W.amax,
                         box_qp_iterations(self.n), P.period], float)

    def step_numpy(self, q_d, v_d, offset, X_d, V_d, q_m, X_m, sensed, bounds_active=None,
                   posture=None) -> dict:
        """One period of eq. 19: the numeric core, callable without a diagram, on numpy
        and the nominal plant's kinematics (the compiled step's reference).

        X_d, X_m: desired and measured tip poses (4x4); V_d: desired [omega; v] of the tip;
        q_m: measured joints; sensed: `sense(query)`; bounds_active: the last period's
        active rate bounds (a warm start only: the solution does not depend on it).
        Returns the next q_d, v_d (= qdot), a_d, the filtered calibration offset, per-body
        clearances, the number of active obstacle tasks, the active rate bounds and, for
        checks, the task Jacobian rows and their rates.
        """
        P = self.params
        alpha = _offset_gain(P)
        X_nom, Jx = self.tip_pose_and_jacobian(q_d)
        measured = (pose_error(X_m, X_nom) if P.calibration == "desired"  # X_nom is at q_d
                    else self.model_offset(X_m, q_m))
        offset = offset + alpha * (measured - offset)
        e = pose_error(X_d, apply_offset(X_nom, offset))
        xdot = V_d + self._task_gain * e

        clearance = np.full(self._nb, self.sensor_range)
        Jz, wz, zdot = [], [], []
        if sensed:
            self._nominal.SetPositions(self._nominal_context, q_m)
        world = self._world
        for i, (d, p_B, u) in sensed.items():
            clearance[i] = min(d, self.sensor_range)
            w = float(obstacle_weight(d, P))
            if w <= 0:
                continue
            frame = self._nominal.GetBodyByName(self.body_names[i]).body_frame()
            Jv = self._nominal.CalcJacobianTranslationalVelocity(
                self._nominal_context, JacobianWrtVariable.kV, frame, p_B, world, world)
            Jz.append(-(u @ Jv))  # dZ/dq = -dd/dq
            wz.append(w)
            zdot.append(-P.obstacle_gain * (P.surface_of_influence - d))
        Jz = np.array(Jz).reshape(-1, self.n)
        rest = None
        if posture is not None and not np.isnan(posture[0]):  # NaN: none; projected on the tip task's null space: the tip is the task's
            rest = posture[self.n:] + P.posture_gain * (posture[:self.n] - q_d)
            rest = rest - np.linalg.pinv(Jx, rcond=1e-6) @ (Jx @ rest)
        obstacles = (Jz, np.array(wz), np.array(zdot)) if wz else None
        qdot, bounds_active = box_qp(*wdls_problem(self.wdls, q_d, Jx, xdot, obstacles, v_d,
                                                   rest), bounds_active)
        return {"q_d": q_d + qdot * P.period, "v_d": qdot, "a_d": (qdot - v_d) / P.period,
                "offset": offset, "clearance": clearance, "active": len(wz),
                "bounds_active": bounds_active,
                "task_jacobian": Jx, "task_rate": xdot, "obstacle_jacobian": Jz,
                "obstacle_weight": np.array(wz)}

    # ----------------------------------------------------------------- outputs
    def _calc_desired_state(self, context, output: BasicVector):
        output.SetFromVector(held_desired_state(
            context.get_discrete_state(self._group["sample"]).value(), context.get_time(),
            self.params.period))


def held_desired_state(sample, t: float, period: float) -> np.ndarray:
    """The first-order hold of a desired-joint sample [q_d; v_d; t_k] at time t: [q_d +
    v_d tau; v_d], tau = min(max(t - t_k - period, -period), 0). q_d is the value the IK
    commands for t_k + period, so the hold runs toward it at v_d."""
    n = (len(sample) - 1) // 2
    q_d, v_d = sample[:n], sample[n:2 * n]
    tau = min(max(t - sample[2 * n] - period, -period), 0.0)
    return np.concatenate([q_d + v_d * tau, v_d])


def add_desired_state_hold(builder, ik):
    """`held_desired_state` of `ik`'s `desired_sample` port evaluated in C++: a
    SymbolicVectorSystem (any system with that port, `n` and `params.period`: the OCA-IK,
    `drake_planning.DrakeMotion`). Returns its output port (identical values; no Python
    call at the rate the controller and the loggers read it)."""
    import pydrake.symbolic as sym
    from pydrake.systems.primitives import SymbolicVectorSystem

    n, h = ik.n, ik.params.period
    t = sym.Variable("t")
    q, v, t_k = sym.MakeVectorVariable(n, "q_d"), sym.MakeVectorVariable(n, "v_d"), sym.Variable("t_k")
    tau = sym.min(sym.max(t - t_k - h, -h), 0.0)
    hold = builder.AddNamedSystem(f"{ik.get_name()}_desired_state", SymbolicVectorSystem(
        time=t, input=np.concatenate([q, v, [t_k]]),
        output=[q[i] + v[i] * tau for i in range(n)] + [sym.Expression(v[i]) for i in range(n)]))
    builder.Connect(ik.GetOutputPort("desired_sample"), hold.get_input_port())
    return hold.get_output_port()

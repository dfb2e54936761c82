"""Joint-space tracking controllers of the seed's chapter VI, as discrete Drake systems.

Systems: `SlidingModeController`, `BoundaryLayerSmc`, `BelbicSmcController` (eq. 69) and
`make_computed_torque_controller`; numeric cores, testable without a diagram:
`sliding_surface`, `equivalent_control`, `switching_term`, `belbic_step`,
`lyapunov_gain_bound`, `computed_torque_gains`, `clamped_integral_step`. Laws and ports:
docs/controllers.md, "The systems"; readings of the seed where it is ambiguous or wrong,
numbered and cited below as "reading N": docs/controllers.md, "Readings of the seed".
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import Adder, Multiplexer, Saturation, ZeroOrderHold

DEFAULT_CONTROL_PERIOD = 1e-3  # s


# --------------------------------------------------------------------------- SMC cores


def _clip(x, lo, hi):
    """np.clip without its dispatch overhead (these run once per joint per control tick)."""
    return np.minimum(np.maximum(x, lo), hi)


class _NumpyOps:
    """The operations the laws below need, on numpy arrays of floats: the reference
    evaluation, which the Python systems and the tests use."""

    @staticmethod
    def asarray(x):
        return np.asarray(x, dtype=float)

    clip = staticmethod(_clip)
    maximum = staticmethod(np.maximum)
    sign = staticmethod(np.sign)
    where = staticmethod(np.where)
    greater = staticmethod(np.greater)
    less = staticmethod(np.less)
    greater_equal = staticmethod(np.greater_equal)
    less_equal = staticmethod(np.less_equal)
    logical_and = staticmethod(np.logical_and)
    logical_or = staticmethod(np.logical_or)


class _SymbolicOps:
    """The same operations on arrays of pydrake.symbolic Expressions: the laws written once
    are then compiled into SymbolicVectorSystems, which Drake evaluates in C++."""

    def __init__(self):
        import pydrake.symbolic as sym

        self.sym = sym

    def _zip(self, *args):
        arrays = np.broadcast_arrays(*[np.asarray(a, dtype=object) for a in args])
        return zip(*(a.ravel() for a in arrays)), arrays[0].shape

    def _map(self, fn, *args):
        items, shape = self._zip(*args)
        return np.array([fn(*x) for x in items], dtype=object).reshape(shape)

    def asarray(self, x):
        return np.asarray(x, dtype=object)

    def clip(self, x, lo, hi):
        return self._map(lambda a, b, c: self.sym.min(self.sym.max(a, b), c), x, lo, hi)

    def maximum(self, a, b):
        return self._map(lambda x, y: self.sym.max(x, y), a, b)

    def sign(self, x):
        ite = self.sym.if_then_else
        return self._map(lambda a: ite(a > 0.0, 1.0, ite(a < 0.0, -1.0, 0.0)), x)

    def where(self, cond, a, b):
        return self._map(lambda c, x, y: self.sym.if_then_else(c, x, y), cond, a, b)

    def greater(self, a, b):
        return self._map(lambda x, y: x > y, a, b)

    def less(self, a, b):
        return self._map(lambda x, y: x < y, a, b)

    def greater_equal(self, a, b):
        return self._map(lambda x, y: x >= y, a, b)

    def less_equal(self, a, b):
        return self._map(lambda x, y: x <= y, a, b)

    def logical_and(self, a, b):
        return self._map(lambda x, y: self.sym.logical_and(x, y), a, b)

    def logical_or(self, a, b):
        return self._map(lambda x, y: self.sym.logical_or(x, y), a, b)


NUMPY = _NumpyOps()


def sliding_surface(e, edot, slope):
    """s = edot + alpha e (eq. 55), e = q_d - q."""
    return np.asarray(edot) + np.asarray(slope) * np.asarray(e)


def equivalent_control(M0, f0, qdd_d, edot, slope):
    """u_n = f0 + M0 (qdd_d + alpha edot) (eq. 57); batches over leading axes."""
    a = np.asarray(qdd_d) + np.asarray(slope) * np.asarray(edot)
    return np.asarray(f0) + np.einsum("...ij,...j->...i", np.asarray(M0), a)


def switching_term(s, gain, boundary_layer=None, ops=NUMPY):
    """u_r = K_r sign(s) (eq. 58), or K_r sat(s / phi) with a boundary layer phi."""
    s = ops.asarray(s)
    if boundary_layer is None:
        return np.asarray(gain) * ops.sign(s)
    return np.asarray(gain) * ops.clip(s / np.asarray(boundary_layer), -1.0, 1.0)


def saturate(u, limit, ops=NUMPY):
    """Clip generalized forces at the effort limits (the same for every controller)."""
    limit = np.asarray(limit)
    return ops.clip(u, -limit, limit)


def lyapunov_gain_bound(M, slope, edot, qdd_d, qdd, f0, disturbance_bound, u_n, s):
    """The smallest k_m,i satisfying eq. 75 for each joint (eq. 76, case 2 corrected).

    k_i >= X_i - sign(s_i) u_n,i with
    X_i = m_ii (alpha |edot_i| + |qdd_d,i|) + |f0_i| + |D_i| + sum_{j != i} |m_ij| |qdd_j|.
    At s_i = 0 both cases must hold: k_i >= X_i + |u_n,i|. The bound treats the whole
    input u_i as the robust term, as the seed's derivation does, so it is conservative.
    """
    M = np.asarray(M, dtype=float)
    diag = np.diagonal(M, axis1=-2, axis2=-1)
    off = np.abs(M) - np.abs(diag)[..., None] * np.eye(M.shape[-1])
    coupling = np.einsum("...ij,...j->...i", off, np.abs(qdd))
    X = (diag * (np.asarray(slope) * np.abs(edot) + np.abs(qdd_d)) + np.abs(f0)
         + np.abs(disturbance_bound) + coupling)
    s = np.asarray(s, dtype=float)
    u_n = np.asarray(u_n, dtype=float)
    return np.where(s == 0.0, X + np.abs(u_n), X - np.sign(s) * u_n)


# --------------------------------------------------------------------------- BELBIC core


@dataclass
class BelbicGains:
    """Parameters of eq. 60-68, stated per tick at `reference_period` (docs/controllers.md,
    reading 5).

    Scalars or per-joint arrays. The seed gives no values. The defaults are reading 12
    (docs/controllers.md: the corrected BELBIC-SMC, the one that tracks);
    `BelbicGains.as_printed()` is eq. 65-68 as printed, kept so the negative result stays
    reproducible (docs/controllers.md).
    """

    # SI weight (eq. 65), > 0; under "surface" per unit of the controller's boundary layer
    # (SI = mu s / phi, dimensionless)
    mu: float = 1.0
    gamma: float = 1.0  # EC weight on SI (eq. 66-67)
    delta: float = 0.1  # EC weight on u_p (eq. 66), >= 0
    amygdala_rate: float = 0.05  # alpha of eq. 63
    orbitofrontal_rate: float = 0.1  # beta of eq. 64 ("faster than the amygdala")
    weight_bound: float = 1.5  # projection bound g_max of G_A
    # |G_OC| <= this. Below G_A(0) it keeps the net weight G_A - G_OC >= G_A(0) - bound > 0
    # (the amygdala never unlearns): inhibition that cannot invert the response
    orbitofrontal_bound: float = 0.5
    initial_amygdala_weight: float = 1.0
    reference_period: float = DEFAULT_CONTROL_PERIOD
    # "difference": SI = mu (s_r - s_{r-1}), eq. 65 as printed; "surface": SI = mu s / phi,
    # the sliding variable itself (docs/controllers.md, reading 12)
    sensory_input: str = "surface"
    # "si_mo": eq. 68 as printed, u_p = K_m int(SI x MO) dt, whose integrand (G_A - G_OC)
    # SI^2 never carries the sign of s; "mo": u_p = K_m int(MO) dt, the reading in which
    # the integral of MO = (G_A - G_OC) mu ds tracks (G_A - G_OC) mu (s - s_anchor): a
    # boundary layer anchored where s started or the integral last clipped
    # (docs/controllers.md, readings 9 and 10);
    # "none": u_p = K_m clip(MO, -1, 1), no integral (docs/controllers.md, reading 12)
    integrand: str = "none"
    # s_{-1} in SI_0 = mu (s_0 - s_{-1}), which the seed leaves undefined: "first" (s_{-1} =
    # s_0, so the first tick only primes) or "zero" (s_{-1} = 0, so the first SI carries
    # s_0 itself and, under "mo", the anchor starts at s = 0). Unused under "surface".
    initial_previous_s: str = "first"

    @classmethod
    def as_printed(cls, **changes) -> "BelbicGains":
        """Eq. 65-68 as printed (SI a difference of s, u_p = K_m int(SI x MO) dt, clipped),
        with the parameters of the single-link study (docs/controllers.md)."""
        printed = dict(weight_bound=100.0, orbitofrontal_bound=100.0,
                       initial_amygdala_weight=0.0, sensory_input="difference",
                       integrand="si_mo")
        return cls(**{**printed, **changes})

    def __post_init__(self):
        self.validate()

    def validate(self, where: str = "BelbicGains") -> None:
        """ValueError naming the field (`where.mu`) for a value outside its range."""
        checks = {"mu": (self.mu, 0.0, False), "gamma": (self.gamma, 0.0, True),
                  "delta": (self.delta, 0.0, True),
                  "amygdala_rate": (self.amygdala_rate, 0.0, True),
                  "orbitofrontal_rate": (self.orbitofrontal_rate, 0.0, True),
                  "weight_bound": (self.weight_bound, 0.0, False),
                  "orbitofrontal_bound": (self.orbitofrontal_bound, 0.0, False),
                  "initial_amygdala_weight": (self.initial_amygdala_weight, 0.0, True),
                  "reference_period": (self.reference_period, 0.0, False)}
        for name, (value, lo, closed) in checks.items():
            v = np.asarray(value, dtype=float)
            ok = np.all(np.isfinite(v)) and (np.all(v >= lo) if closed else np.all(v > lo))
            if not ok:
                raise ValueError(f"{where}.{name} must be {'>=' if closed else '>'} {lo:g} "
                                 f"(got {value!r})")
        if self.integrand not in ("si_mo", "mo", "none"):
            raise ValueError(f"{where}.integrand must be 'si_mo', 'mo' or 'none' "
                             f"(got {self.integrand!r})")
        if self.initial_previous_s not in ("first", "zero"):
            raise ValueError(f"{where}.initial_previous_s must be 'first' or 'zero' "
                             f"(got {self.initial_previous_s!r})")
        if self.sensory_input not in ("difference", "surface"):
            raise ValueError(f"{where}.sensory_input must be 'difference' or 'surface' "
                             f"(got {self.sensory_input!r})")
        if np.any(np.asarray(self.initial_amygdala_weight) > np.asarray(self.weight_bound)):
            raise ValueError(f"{where}.initial_amygdala_weight must be <= weight_bound")


class BelbicState(NamedTuple):
    """Per-joint learning state; `primed` is 0 until a previous s exists."""

    amygdala: np.ndarray  # G_A, >= 0
    orbitofrontal: np.ndarray  # G_OC
    integral: np.ndarray  # u_p / K_m in [-1, 1]: int SI x MO dt (or int MO dt, or clip(MO))
    s_prev: np.ndarray
    primed: np.ndarray  # 0.0 or 1.0

    def pack(self) -> np.ndarray:
        return np.concatenate(self)

    @classmethod
    def unpack(cls, x) -> "BelbicState":
        x = np.asarray(x, dtype=float)
        n = len(x) // 5
        return cls(x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n], x[4 * n:])

    @classmethod
    def unpack_symbolic(cls, x) -> "BelbicState":
        n = len(x) // 5
        return cls(*(np.asarray(x[k * n:(k + 1) * n], dtype=object) for k in range(5)))


def belbic_initial_state(num_joints: int, gains: BelbicGains = BelbicGains()) -> BelbicState:
    z = np.zeros(num_joints)
    ga = np.broadcast_to(np.asarray(gains.initial_amygdala_weight, dtype=float),
                         (num_joints,)).copy()
    primed = np.full(num_joints, 1.0 if gains.initial_previous_s == "zero" else 0.0)
    return BelbicState(ga, z.copy(), z.copy(), z.copy(), primed)


class BelbicOutput(NamedTuple):
    state: BelbicState
    u_p: np.ndarray  # K_m * integral, the term that replaces K_r sign(s)
    sensory_input: np.ndarray  # SI
    emotional_cue: np.ndarray  # EC
    model_output: np.ndarray  # MO


def belbic_step(state: BelbicState, s, gain, gains: BelbicGains, period: float,
                boundary_layer=1.0, ops=NUMPY) -> BelbicOutput:
    """One control tick of eq. 60-68 for every joint at once.

    SI = mu (s_r - s_{r-1}) (or mu s / phi under "surface", phi = `boundary_layer`);
    A = G_A SI; OC = G_OC SI; MO = A - OC; EC = gamma SI + delta u_p(previous tick);
    G_A += alpha max(0, SI (EC - A)); G_OC += beta SI (MO - EC); integral += SI MO dt
    (or MO dt), clipped to [-1, 1], or clip(MO, -1, 1) under "none"; u_p = K_m integral.
    MO uses the weights before this tick's update (Moren: respond, then learn).
    """
    s = ops.asarray(s)
    rate = period / gains.reference_period
    if gains.sensory_input == "surface":
        si = gains.mu * s / np.asarray(boundary_layer, dtype=float)
    else:  # a difference per reference period
        si = ops.where(ops.greater(state.primed, 0.0), gains.mu / rate * (s - state.s_prev),
                       0.0)
    a = state.amygdala * si
    oc = state.orbitofrontal * si
    mo = a - oc
    u_p_prev = np.asarray(gain) * state.integral
    ec = gains.gamma * si + gains.delta * u_p_prev
    g_max = np.asarray(gains.weight_bound, dtype=float)
    g_a = ops.clip(state.amygdala + gains.amygdala_rate * rate
                   * ops.maximum(0.0, si * (ec - a)), 0.0, g_max)
    oc_max = np.asarray(gains.orbitofrontal_bound, dtype=float)
    g_oc = ops.clip(state.orbitofrontal + gains.orbitofrontal_rate * rate * si * (mo - ec),
                    -oc_max, oc_max)
    if gains.integrand == "none":
        integral = ops.clip(mo, -1.0, 1.0)
    else:
        integrand = si * mo if gains.integrand == "si_mo" else mo
        integral = ops.clip(state.integral + integrand * period, -1.0, 1.0)
    new = BelbicState(g_a, g_oc, integral, s.copy(), ops.asarray(np.ones(len(s))))
    return BelbicOutput(new, np.asarray(gain) * integral, si, ec, mo)


# --------------------------------------------------------------------------- systems


def _check_period(period: float) -> float:
    if not (isinstance(period, (int, float)) and np.isfinite(period) and 0.0 < period <= 0.1):
        raise ValueError(f"control_period must be in (0, 0.1] s (got {period!r})")
    return float(period)


def _per_joint(name: str, value, n: int, positive: bool = True) -> np.ndarray:
    if np.ndim(value) != 0 and np.size(value) != n:
        raise ValueError(f"{name} must be a scalar or hold {n} values (got {np.size(value)})")
    v = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(v)) or (positive and not np.all(v > 0.0)):
        raise ValueError(f"{name} must be {'> 0' if positive else 'finite'} (got {value!r})")
    return v


def effort_limits_in_velocity_order(plant: MultibodyPlant) -> np.ndarray:
    """Each generalized force's limit; every velocity must have exactly one actuator."""
    B = plant.MakeActuationMatrix()
    if B.shape[0] != B.shape[1] or not np.allclose(np.abs(B).sum(axis=1), 1.0) \
            or not np.allclose(np.abs(B).sum(axis=0), 1.0):
        raise ValueError("the plant must have one actuator per velocity (a permutation "
                         f"actuation matrix); got {B.shape[1]} actuators for {B.shape[0]} "
                         "velocities")
    return np.abs(B) @ plant.GetEffortUpperLimits()


class _JointSpaceController(LeafSystem):
    """Shared ports, nominal model, zero-order-hold output and saturation."""

    def __init__(self, nominal_plant: MultibodyPlant, control_period: float):
        LeafSystem.__init__(self)
        if not nominal_plant.is_finalized():
            raise ValueError("nominal_plant must be finalized")
        if nominal_plant.num_positions() != nominal_plant.num_velocities():
            raise ValueError("joint-space controllers need num_positions == num_velocities")
        self._plant = nominal_plant
        self._plant_context = nominal_plant.CreateDefaultContext()
        self._forces = MultibodyForces(nominal_plant)
        self._period = _check_period(control_period)
        n = self._n = nominal_plant.num_velocities()
        self._limit = effort_limits_in_velocity_order(nominal_plant)
        self._x_in = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._xd_in = self.DeclareVectorInputPort("desired_state", 2 * n)
        self._ad_in = self.DeclareVectorInputPort("desired_acceleration", n)
        self._u_index = self.DeclareDiscreteState(n)
        self._robust_index = self.DeclareDiscreteState(n)
        self.DeclareStateOutputPort("generalized_force", self._u_index)
        self.DeclareStateOutputPort("robust_force", self._robust_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    @property
    def control_period(self) -> float:
        return self._period

    @property
    def effort_limits(self) -> np.ndarray:
        return self._limit.copy()

    def nominal_dynamics(self, q, v):
        """M0(q) and f0 = C0(q, v) v + g0(q) of the nominal plant (g0 = -tau_g)."""
        p, c = self._plant, self._plant_context
        p.SetPositions(c, q)
        p.SetVelocities(c, v)
        M0 = p.CalcMassMatrix(c)
        f0 = p.CalcBiasTerm(c) - p.CalcGravityGeneralizedForces(c)
        return M0, f0

    def equivalent_force(self, x, edot, qdd_d):
        """u_n of eq. 57, `equivalent_control(*nominal_dynamics(q, v), qdd_d, edot, slope)`,
        as one inverse-dynamics call on the nominal plant: M0 a + C0 v - tau_g at
        a = qdd_d + alpha edot (gravity enters as a force element; so would joint damping,
        which f0 leaves out, but our SDF has none). Once per control tick, so it skips
        forming M0."""
        p, c = self._plant, self._plant_context
        p.SetPositionsAndVelocities(c, x)
        p.CalcForceElementsContribution(c, self._forces)
        return p.CalcInverseDynamics(c, qdd_d + self._slope * edot, self._forces)

    def _update(self, context, discrete_state):
        n = self._n
        x = self._x_in.Eval(context)
        xd = self._xd_in.Eval(context)
        qdd_d = self._ad_in.Eval(context)
        error = xd - x
        e, edot = error[:n], error[n:]
        u_n = self.equivalent_force(x, edot, qdd_d)
        s = sliding_surface(e, edot, self._slope)
        robust = self._robust(context, discrete_state, s)
        discrete_state.get_mutable_vector(self._u_index).SetFromVector(
            saturate(u_n + robust, self._limit))
        discrete_state.get_mutable_vector(self._robust_index).SetFromVector(robust)
        return EventStatus.Succeeded()


class SlidingModeController(_JointSpaceController):
    """Conventional SMC, eq. 59: u = f0 + M0 (qdd_d + alpha edot) + K_r sign(s)."""

    def __init__(self, nominal_plant: MultibodyPlant, slope, switching_gain,
                 control_period: float = DEFAULT_CONTROL_PERIOD, boundary_layer=None):
        super().__init__(nominal_plant, control_period)
        n = self._n
        self._slope = _per_joint("slope", slope, n)
        self._gain = _per_joint("switching_gain", switching_gain, n)
        self._phi = None if boundary_layer is None else _per_joint("boundary_layer",
                                                                   boundary_layer, n)

    def _robust(self, context, discrete_state, s):
        return switching_term(s, self._gain, self._phi)


class BoundaryLayerSmc(SlidingModeController):
    """SMC with sat(s / phi) in place of sign(s): the standard chattering fix."""

    def __init__(self, nominal_plant: MultibodyPlant, slope, switching_gain, boundary_layer,
                 control_period: float = DEFAULT_CONTROL_PERIOD):
        super().__init__(nominal_plant, slope, switching_gain, control_period, boundary_layer)


class BelbicSmcController(_JointSpaceController):
    """BELBIC-SMC, eq. 69: u = f0 + M0 (qdd_d + alpha edot) + u_p, u_p from `belbic_step`.

    With the default (corrected, docs/controllers.md, reading 12) gains
    u_p = K_m clip((G_A - G_OC) mu s / phi):
    a boundary layer of width phi / ((G_A - G_OC) mu) that the emotional learning narrows
    while the error persists; `boundary_layer` (phi per joint) is then required. With
    `BelbicGains.as_printed()`, u_p = K_m int(SI x MO) dt and phi is not used.

    The learning state (weights, integral, previous s) is discrete state, updated once per
    control period in the same event that computes the held output.
    """

    def __init__(self, nominal_plant: MultibodyPlant, slope, gain,
                 gains: BelbicGains = BelbicGains(),
                 control_period: float = DEFAULT_CONTROL_PERIOD, boundary_layer=None):
        super().__init__(nominal_plant, control_period)
        n = self._n
        self._slope = _per_joint("slope", slope, n)
        self._gain = _per_joint("gain", gain, n)
        self._gains = gains
        if gains.sensory_input == "surface" and boundary_layer is None:
            raise ValueError("BELBIC-SMC with sensory_input 'surface' needs boundary_layer "
                             "(phi per joint, > 0)")
        self._phi = (1.0 if boundary_layer is None
                     else _per_joint("boundary_layer", boundary_layer, n))
        self._belbic_index = self.DeclareDiscreteState(belbic_initial_state(n, gains).pack())
        self.DeclareStateOutputPort("belbic_state", self._belbic_index)

    @property
    def belbic_gains(self) -> BelbicGains:
        return self._gains

    def _robust(self, context, discrete_state, s):
        state = BelbicState.unpack(context.get_discrete_state(self._belbic_index).value())
        out = belbic_step(state, s, self._gain, self._gains, self._period, self._phi)
        discrete_state.get_mutable_vector(self._belbic_index).SetFromVector(out.state.pack())
        return out.u_p


DEFAULT_COMPUTED_TORQUE_BANDWIDTH = 20.0  # rad/s (docs/controllers.md, reading 11)


def computed_torque_gains(control_period: float = DEFAULT_CONTROL_PERIOD,
                          bandwidth: float = DEFAULT_COMPUTED_TORQUE_BANDWIDTH):
    """(kp, ki, kd) with s^3 + kd s^2 + kp s + ki = (s + omega_n)^3.

    omega_n = min(bandwidth, 0.1 / control_period): the bandwidth is an actuator-authority
    choice (docs/controllers.md, reading 11; `saturation_free_bandwidth`), and
    omega_n h <= 0.1 keeps the sampled loop, with its one tick of hold delay, close to its
    continuous design.
    """
    h = _check_period(control_period)
    if not (isinstance(bandwidth, (int, float)) and np.isfinite(bandwidth) and bandwidth > 0):
        raise ValueError(f"bandwidth must be > 0 rad/s (got {bandwidth!r})")
    w = min(float(bandwidth), 0.1 / h)
    return 3.0 * w * w, w ** 3, 3.0 * w


def saturation_free_bandwidth(M0_diag, bias, error, limit, disturbance_bound=0.0):
    """Per joint, the largest omega_n whose triple-pole PID keeps u inside the effort limit
    at a step error `error` from rest: M0_jj 3 omega^2 |e_j| + |bias_j| + |D_j| <= limit_j.

    A step error from rest is where the PID's command peaks (kp e, before edot and the
    integral grow); |bias| (gravity) and |D| are the share of the limit already spent.
    Returns 0 where even the bias exceeds the limit.
    """
    room = (np.asarray(limit, float) - np.abs(bias) - np.abs(disturbance_bound))
    denom = 3.0 * np.asarray(M0_diag, float) * np.abs(np.asarray(error, float))
    with np.errstate(divide="ignore"):
        w2 = np.where(denom > 0, np.maximum(room, 0.0) / denom, np.inf)
    return np.sqrt(w2)


def clamped_integral_step(z, e, command, limit, period: float, ops=NUMPY):
    """One tick of the computed-torque integral with conditional-integration anti-windup.

    z += h e, except on a joint whose unsaturated command is at or beyond its effort limit
    with e pushing it further out (z enters the command as + M0 ki z, so e > 0 raises it):
    there the integral is frozen, so it cannot wind up while the actuator is saturated.
    """
    z, e, command = ops.asarray(z), ops.asarray(e), ops.asarray(command)
    limit = np.asarray(limit, dtype=float)
    outward = ops.logical_or(
        ops.logical_and(ops.greater_equal(command, limit), ops.greater(e, 0.0)),
        ops.logical_and(ops.less_equal(command, -limit), ops.less(e, 0.0)))
    return ops.where(outward, z, z + period * e)


class ClampedIntegral(LeafSystem):
    """The integral term of the computed-torque baseline, ki z, with anti-windup.

    Inputs `estimated_state`, `desired_state` and `command` (the inverse-dynamics output
    before saturation); output `integral_acceleration` = ki z, a zero-order hold of
    discrete state (no feedthrough, so feeding it back into the controller that produces
    `command` makes no algebraic loop).
    """

    def __init__(self, num_joints: int, ki, limit, control_period: float):
        LeafSystem.__init__(self)
        n = self._n = int(num_joints)
        self._ki = _per_joint("ki", ki, n, False)
        self._limit = _per_joint("limit", limit, n)
        self._period = _check_period(control_period)
        self._x_in = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._xd_in = self.DeclareVectorInputPort("desired_state", 2 * n)
        self._cmd_in = self.DeclareVectorInputPort("command", n)
        self._z_index = self.DeclareDiscreteState(n)
        # ki z kept as state too, so the output is a state port (no Python call per step)
        self._y_index = self.DeclareDiscreteState(n)
        self.DeclareStateOutputPort("integral_acceleration", self._y_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    def _update(self, context, discrete_state):
        n = self._n
        e = self._xd_in.Eval(context)[:n] - self._x_in.Eval(context)[:n]
        z = clamped_integral_step(context.get_discrete_state(self._z_index).value(), e,
                                  self._cmd_in.Eval(context), self._limit, self._period)
        discrete_state.get_mutable_vector(self._z_index).SetFromVector(z)
        discrete_state.get_mutable_vector(self._y_index).SetFromVector(self._ki * z)
        return EventStatus.Succeeded()


def make_computed_torque_controller(nominal_plant: MultibodyPlant, kp, ki, kd,
                                    control_period: float = DEFAULT_CONTROL_PERIOD,
                                    anti_windup: bool = True):
    """Drake's InverseDynamicsController on the nominal plant, held and saturated.

    u = M0 (qdd_d + kp e + kd edot + ki z) + f0, saturated. With `anti_windup` (default)
    Drake's controller gets ki = 0 and ki z enters through its reference acceleration, z
    from `ClampedIntegral`; this is the same law as Drake's own integral (which it replaces)
    as long as no joint saturates. `anti_windup=False` is Drake's integral unguarded.
    The zero-order hold samples at the same instants as the LeafSystem controllers, so all
    four controllers apply a torque computed from the state one control period earlier.
    """
    period = _check_period(control_period)
    n = nominal_plant.num_velocities()
    limit = effort_limits_in_velocity_order(nominal_plant)
    kp, ki, kd = (_per_joint(k, v, n, False) for k, v in (("kp", kp), ("ki", ki), ("kd", kd)))
    builder = DiagramBuilder()
    idc = builder.AddNamedSystem("inverse_dynamics", InverseDynamicsController(
        nominal_plant, kp, np.zeros(n) if anti_windup else ki, kd,
        has_reference_acceleration=True))
    hold = builder.AddNamedSystem("hold", ZeroOrderHold(period, n))
    sat = builder.AddNamedSystem("saturation", Saturation(-limit, limit))
    builder.Connect(idc.GetOutputPort("generalized_force"), hold.get_input_port())
    builder.Connect(hold.get_output_port(), sat.get_input_port())
    x_in = builder.ExportInput(idc.GetInputPort("estimated_state"), "estimated_state")
    xd_in = builder.ExportInput(idc.GetInputPort("desired_state"), "desired_state")
    if anti_windup:
        integral = builder.AddNamedSystem("integral", ClampedIntegral(n, ki, limit, period))
        add = builder.AddNamedSystem("reference_acceleration", Adder(2, n))
        builder.ConnectInput(x_in, integral.GetInputPort("estimated_state"))
        builder.ConnectInput(xd_in, integral.GetInputPort("desired_state"))
        builder.Connect(idc.GetOutputPort("generalized_force"), integral.GetInputPort("command"))
        builder.Connect(integral.GetOutputPort("integral_acceleration"), add.get_input_port(1))
        builder.Connect(add.get_output_port(), idc.GetInputPort("desired_acceleration"))
        builder.ExportInput(add.get_input_port(0), "desired_acceleration")
    else:
        builder.ExportInput(idc.GetInputPort("desired_acceleration"), "desired_acceleration")
    builder.ExportOutput(sat.get_output_port(), "generalized_force")
    diagram = builder.Build()
    diagram.set_name("computed_torque")
    return diagram


# --------------------------------------------------------------------------- C++ diagrams
#
# The same laws as the systems above, built from Drake's C++ blocks so that nothing runs in
# Python at the control rate: the error and the commanded acceleration from Adder and Gain,
# u_n from Drake's InverseDynamics on the nominal plant, the switching or BELBIC term and
# the saturation as a SymbolicVectorSystem compiled from the numeric cores above (written
# once, evaluated by Drake), then a ZeroOrderHold at the control period. The ports and the
# timing are the Python systems': the hold samples at t_k the law evaluated on the inputs
# at t_k, as their discrete update does.


def _error_and_inverse_dynamics(builder, nominal_plant, n: int, slope=None, kp=None,
                                kd=None, extra_inputs: int = 0):
    """Exports estimated_state, desired_state, desired_acceleration. From Adder and Gain:
    e = q_d - q, edot = v_d - v and, with `slope`, s = edot + slope e and the commanded
    acceleration qdd_d + slope edot; with kp and kd, qdd_d + kd edot + kp e (+ the
    adder's last `extra_inputs` inputs, the caller's). Drake's InverseDynamics on the
    nominal plant turns it into u_n. Returns (e, s or None, InverseDynamics, adder)."""
    from pydrake.systems.controllers import InverseDynamics
    from pydrake.systems.primitives import Demultiplexer, Gain, SharedPointerSystem

    def gain(name, k, port):
        g = builder.AddNamedSystem(name, Gain(np.asarray(k, float)))
        builder.Connect(port, g.get_input_port())
        return g.get_output_port()

    builder.AddNamedSystem("nominal_plant", SharedPointerSystem(nominal_plant))  # kept alive
    minus = builder.AddNamedSystem("minus_estimated_state", Gain(-1.0, 2 * n))
    error = builder.AddNamedSystem("error", Adder(2, 2 * n))
    builder.Connect(minus.get_output_port(), error.get_input_port(1))
    split = builder.AddNamedSystem("split_error", Demultiplexer([n, n]))
    builder.Connect(error.get_output_port(), split.get_input_port())
    e, edot = split.get_output_port(0), split.get_output_port(1)
    s = None
    if slope is not None:
        terms = [gain("slope_edot", slope, edot)]
        surface = builder.AddNamedSystem("sliding_surface", Adder(2, n))
        builder.Connect(edot, surface.get_input_port(0))
        builder.Connect(gain("slope_e", slope, e), surface.get_input_port(1))
        s = surface.get_output_port()
    else:
        terms = [gain("kd_edot", kd, edot), gain("kp_e", kp, e)]
    acceleration = builder.AddNamedSystem("commanded_acceleration",
                                          Adder(1 + len(terms) + extra_inputs, n))
    for k, port in enumerate(terms, start=1):
        builder.Connect(port, acceleration.get_input_port(k))
    inverse = builder.AddNamedSystem("inverse_dynamics", InverseDynamics(nominal_plant))
    builder.Connect(acceleration.get_output_port(), inverse.get_input_port_desired_acceleration())
    x_in = builder.ExportInput(minus.get_input_port(), "estimated_state")
    builder.ConnectInput(x_in, inverse.get_input_port_estimated_state())
    builder.ExportInput(error.get_input_port(0), "desired_state")
    builder.ExportInput(acceleration.get_input_port(0), "desired_acceleration")
    return e, s, inverse, acceleration


def _expression(x):
    import pydrake.symbolic as sym

    return x if isinstance(x, sym.Expression) else sym.Expression(x)


def _law_system(n: int, law, initial_state=None, period: float = 0.0,
                state_output: bool = True, robust_output: bool = True):
    """A SymbolicVectorSystem of `law(s, u_n, z) -> (u, robust, z_next)`: inputs [s; u_n],
    outputs u, with `robust_output` robust, and with `state_output` z (the state as it is,
    like a Python system's state port). Drake evaluates a port's every entry and shares
    no subexpression between them, so leave out what is not read. Discrete at `period`
    when it has a state.

    Drake starts a SymbolicVectorSystem's state at zero; the state's nonzero entries of
    `initial_state` are selected (no arithmetic) until a `started` entry is set by the
    first update."""
    import pydrake.symbolic as sym
    from pydrake.systems.primitives import SymbolicVectorSystem

    s = sym.MakeVectorVariable(n, "s")
    u_n = sym.MakeVectorVariable(n, "u_n")
    stored = z = np.array([], dtype=object)
    if initial_state is not None:
        z0 = np.asarray(initial_state, float)
        stored = sym.MakeVectorVariable(len(z0) + 1, "z")
        z = np.array([sym.if_then_else(stored[-1] > 0.5, stored[k], z0[k]) if z0[k] != 0.0
                      else stored[k] for k in range(len(z0))], dtype=object)
    with np.errstate(all="ignore"):  # numpy's float flags mean nothing on Expressions
        u, robust, z_next = law(s, u_n, z)
    dynamics = [] if initial_state is None else list(z_next) + [1.0]
    return SymbolicVectorSystem(
        state=stored, input=np.concatenate([s, u_n]),
        dynamics=[_expression(x) for x in dynamics],
        output=[_expression(x) for x in np.concatenate(
            [u] + ([robust] if robust_output else []) + ([z] if state_output else []))],
        time_period=period if initial_state is not None else 0.0)


def _add_law(builder, n, s, inverse, law, period, initial_state=None, state_port=None,
             robust_output: bool = True):
    """The law's system on [s; u_n], its holds and the exported outputs generalized_force,
    with `robust_output` robust_force, and, when named, `state_port` (the law's state)."""
    from pydrake.systems.primitives import Demultiplexer

    system = builder.AddNamedSystem("law", _law_system(
        n, law, initial_state, period, state_port is not None, robust_output))
    inputs = builder.AddNamedSystem("law_inputs", Multiplexer([n, n]))
    builder.Connect(s, inputs.get_input_port(0))
    builder.Connect(inverse.get_output_port_generalized_force(), inputs.get_input_port(1))
    builder.Connect(inputs.get_output_port(), system.get_input_port())
    sizes = ([n] + ([n] if robust_output else [])
             + ([len(initial_state)] if state_port is not None else []))
    outputs = builder.AddNamedSystem("law_outputs", Demultiplexer(sizes))
    builder.Connect(system.get_output_port(), outputs.get_input_port())
    hold = builder.AddNamedSystem("hold", ZeroOrderHold(period, n))
    builder.Connect(outputs.get_output_port(0), hold.get_input_port())
    builder.ExportOutput(hold.get_output_port(), "generalized_force")
    if robust_output:
        robust_hold = builder.AddNamedSystem("robust_hold", ZeroOrderHold(period, n))
        builder.Connect(outputs.get_output_port(1), robust_hold.get_input_port())
        builder.ExportOutput(robust_hold.get_output_port(), "robust_force")
    if state_port is not None:
        builder.ExportOutput(outputs.get_output_port(len(sizes) - 1), state_port)


def make_sliding_mode_controller(nominal_plant: MultibodyPlant, slope, switching_gain,
                                 control_period: float = DEFAULT_CONTROL_PERIOD,
                                 boundary_layer=None, robust_output: bool = True):
    """`SlidingModeController` (sign) or `BoundaryLayerSmc` (with `boundary_layer`) as a
    C++ diagram: the same ports and law (`robust_force` only with `robust_output`)."""
    period = _check_period(control_period)
    n = nominal_plant.num_velocities()
    slope = _per_joint("slope", slope, n)
    gain = _per_joint("switching_gain", switching_gain, n)
    phi = None if boundary_layer is None else _per_joint("boundary_layer", boundary_layer, n)
    limit = effort_limits_in_velocity_order(nominal_plant)
    ops = _SymbolicOps()

    def law(s, u_n, z):
        robust = switching_term(s, gain, phi, ops)
        return saturate(u_n + robust, limit, ops), robust, z

    builder = DiagramBuilder()
    _, s, inverse, _ = _error_and_inverse_dynamics(builder, nominal_plant, n, slope)
    _add_law(builder, n, s, inverse, law, period, robust_output=robust_output)
    diagram = builder.Build()
    diagram.set_name("smc" if phi is None else "smc-boundary")
    return diagram


def make_belbic_smc_controller(nominal_plant: MultibodyPlant, slope, gain,
                               gains: BelbicGains = BelbicGains(),
                               control_period: float = DEFAULT_CONTROL_PERIOD,
                               boundary_layer=None, state_output: bool = True,
                               robust_output: bool = True):
    """`BelbicSmcController` as a C++ diagram; the learning state (the Python system's
    layout) is the law system's discrete state, output as `belbic_state` unless
    `state_output` is False, and u_p as `robust_force` unless `robust_output` is False
    (then nothing evaluates them at every tick)."""
    period = _check_period(control_period)
    n = nominal_plant.num_velocities()
    slope = _per_joint("slope", slope, n)
    gain = _per_joint("gain", gain, n)
    if gains.sensory_input == "surface" and boundary_layer is None:
        raise ValueError("BELBIC-SMC with sensory_input 'surface' needs boundary_layer "
                         "(phi per joint, > 0)")
    phi = 1.0 if boundary_layer is None else _per_joint("boundary_layer", boundary_layer, n)
    limit = effort_limits_in_velocity_order(nominal_plant)
    ops = _SymbolicOps()

    # s_prev and primed are read by the "difference" sensory input alone: without the
    # state output the law's state leaves them out (each state entry costs Drake's
    # evaluator a variable per evaluation)
    kept = 3 * n if gains.sensory_input == "surface" and not state_output else 5 * n

    def law(s, u_n, z):
        z = np.concatenate([z, np.zeros(5 * n - kept)])
        out = belbic_step(BelbicState.unpack_symbolic(z), s, gain, gains, period, phi, ops)
        return (saturate(u_n + out.u_p, limit, ops), out.u_p,
                np.concatenate(out.state)[:kept])

    builder = DiagramBuilder()
    _, s, inverse, _ = _error_and_inverse_dynamics(builder, nominal_plant, n, slope)
    _add_law(builder, n, s, inverse, law, period, belbic_initial_state(n, gains).pack()[:kept],
             "belbic_state" if state_output else None, robust_output)
    diagram = builder.Build()
    diagram.set_name("belbic-smc")
    return diagram


def make_computed_torque_diagram(nominal_plant: MultibodyPlant, kp, ki, kd,
                                 control_period: float = DEFAULT_CONTROL_PERIOD,
                                 anti_windup: bool = True):
    """`make_computed_torque_controller` as C++ blocks: u = M0 (qdd_d + kp e + kd edot +
    ki z) + f0, held and saturated; z from `clamped_integral_step` (or, without
    `anti_windup`, z += h e unguarded) compiled into a discrete SymbolicVectorSystem (ki z
    is its output, from its state only: no algebraic loop). No continuous state: Drake's
    SymbolicVectorSystem aborts in a diagram integrated in continuous time, so the C++
    controllers never mix with one (the Python reference path may)."""
    import pydrake.symbolic as sym
    from pydrake.systems.primitives import SymbolicVectorSystem

    period = _check_period(control_period)
    n = nominal_plant.num_velocities()
    limit = effort_limits_in_velocity_order(nominal_plant)
    kp, ki, kd = (_per_joint(k, v, n, False) for k, v in (("kp", kp), ("ki", ki), ("kd", kd)))
    builder = DiagramBuilder()
    e, _, inverse, acceleration = _error_and_inverse_dynamics(
        builder, nominal_plant, n, kp=kp, kd=kd, extra_inputs=1)
    z = sym.MakeVectorVariable(n, "z")
    e_var, command = sym.MakeVectorVariable(n, "e"), sym.MakeVectorVariable(n, "command")
    with np.errstate(all="ignore"):  # numpy's float flags mean nothing on Expressions
        z_next = (clamped_integral_step(z, e_var, command, limit, period, _SymbolicOps())
                  if anti_windup else z + period * e_var)
        y = ki * z
    integral = builder.AddNamedSystem("integral", SymbolicVectorSystem(
        state=z, input=np.concatenate([e_var, command]),
        dynamics=[_expression(x) for x in z_next], output=[_expression(x) for x in y],
        time_period=period))
    inputs = builder.AddNamedSystem("integral_inputs", Multiplexer([n, n]))
    builder.Connect(e, inputs.get_input_port(0))
    builder.Connect(inverse.get_output_port_generalized_force(), inputs.get_input_port(1))
    builder.Connect(inputs.get_output_port(), integral.get_input_port())
    builder.Connect(integral.get_output_port(), acceleration.get_input_port(3))
    hold = builder.AddNamedSystem("hold", ZeroOrderHold(period, n))
    sat = builder.AddNamedSystem("saturation", Saturation(-limit, limit))
    builder.Connect(inverse.get_output_port_generalized_force(), hold.get_input_port())
    builder.Connect(hold.get_output_port(), sat.get_input_port())
    builder.ExportOutput(sat.get_output_port(), "generalized_force")
    diagram = builder.Build()
    diagram.set_name("computed-torque")
    return diagram

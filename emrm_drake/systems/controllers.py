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
from pydrake.systems.primitives import Adder, Saturation, ZeroOrderHold

DEFAULT_CONTROL_PERIOD = 1e-3  # s


# --------------------------------------------------------------------------- SMC cores


def _clip(x, lo, hi):
    """np.clip without its dispatch overhead (these run once per joint per control tick)."""
    return np.minimum(np.maximum(x, lo), hi)


def sliding_surface(e, edot, slope):
    """s = edot + alpha e (eq. 55), e = q_d - q."""
    return np.asarray(edot) + np.asarray(slope) * np.asarray(e)


def equivalent_control(M0, f0, qdd_d, edot, slope):
    """u_n = f0 + M0 (qdd_d + alpha edot) (eq. 57); batches over leading axes."""
    a = np.asarray(qdd_d) + np.asarray(slope) * np.asarray(edot)
    return np.asarray(f0) + np.einsum("...ij,...j->...i", np.asarray(M0), a)


def switching_term(s, gain, boundary_layer=None):
    """u_r = K_r sign(s) (eq. 58), or K_r sat(s / phi) with a boundary layer phi."""
    s = np.asarray(s, dtype=float)
    if boundary_layer is None:
        return np.asarray(gain) * np.sign(s)
    return np.asarray(gain) * _clip(s / np.asarray(boundary_layer), -1.0, 1.0)


def saturate(u, limit):
    """Clip generalized forces at the effort limits (the same for every controller)."""
    limit = np.asarray(limit)
    return _clip(u, -limit, limit)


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
                boundary_layer=1.0) -> BelbicOutput:
    """One control tick of eq. 60-68 for every joint at once.

    SI = mu (s_r - s_{r-1}) (or mu s / phi under "surface", phi = `boundary_layer`);
    A = G_A SI; OC = G_OC SI; MO = A - OC; EC = gamma SI + delta u_p(previous tick);
    G_A += alpha max(0, SI (EC - A)); G_OC += beta SI (MO - EC); integral += SI MO dt
    (or MO dt), clipped to [-1, 1], or clip(MO, -1, 1) under "none"; u_p = K_m integral.
    MO uses the weights before this tick's update (Moren: respond, then learn).
    """
    s = np.asarray(s, dtype=float)
    rate = period / gains.reference_period
    if gains.sensory_input == "surface":
        si = gains.mu * s / np.asarray(boundary_layer, dtype=float)
    else:  # a difference per reference period
        si = np.where(state.primed > 0.0, gains.mu / rate * (s - state.s_prev), 0.0)
    a = state.amygdala * si
    oc = state.orbitofrontal * si
    mo = a - oc
    u_p_prev = np.asarray(gain) * state.integral
    ec = gains.gamma * si + gains.delta * u_p_prev
    g_max = np.asarray(gains.weight_bound, dtype=float)
    g_a = _clip(state.amygdala + gains.amygdala_rate * rate * np.maximum(0.0, si * (ec - a)),
                0.0, g_max)
    oc_max = np.asarray(gains.orbitofrontal_bound, dtype=float)
    g_oc = _clip(state.orbitofrontal + gains.orbitofrontal_rate * rate * si * (mo - ec),
                 -oc_max, oc_max)
    if gains.integrand == "none":
        integral = _clip(mo, -1.0, 1.0)
    else:
        integrand = si * mo if gains.integrand == "si_mo" else mo
        integral = _clip(state.integral + integrand * period, -1.0, 1.0)
    new = BelbicState(g_a, g_oc, integral, s.copy(), np.ones_like(s))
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


def clamped_integral_step(z, e, command, limit, period: float):
    """One tick of the computed-torque integral with conditional-integration anti-windup.

    z += h e, except on a joint whose unsaturated command is at or beyond its effort limit
    with e pushing it further out (z enters the command as + M0 ki z, so e > 0 raises it):
    there the integral is frozen, so it cannot wind up while the actuator is saturated.
    """
    z, e = np.asarray(z, dtype=float), np.asarray(e, dtype=float)
    command, limit = np.asarray(command, dtype=float), np.asarray(limit, dtype=float)
    outward = ((command >= limit) & (e > 0.0)) | ((command <= -limit) & (e < 0.0))
    return np.where(outward, z, z + period * e)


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

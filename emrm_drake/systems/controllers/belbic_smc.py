"""BELBIC-SMC, eq. 69: u = sat(f0 + M0 (qdd_d + alpha edot) + u_p), u_p from the
brain-emotional-learning model of eq. 60-68 (`belbic_step`).

With the default (corrected, reading 12) gains u_p = K_m clip((G_A - G_OC) mu s / phi): a
boundary layer of width phi / ((G_A - G_OC) mu) that the emotional learning narrows while
the error persists; its layer starts as smc-boundary's. `BelbicGains.as_printed()` is
eq. 65-68 as printed (docs/controllers.md). The learning state is the compiled law's
discrete state, updated once per control period.
"""

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from emrm_drake.systems.controllers.blocks import (DEFAULT_CONTROL_PERIOD, NUMPY,
                                                   SwitchingGains, build_switching_diagram,
                                                   effort_limits_in_velocity_order,
                                                   saturate)
from emrm_drake.systems.controllers.registry import Controller, register
from emrm_drake.runtime.checks import Range

# every number's range (scalars, or per joint): bounded, so no product of them overflows
BELBIC_RANGES = {
    "mu": Range(0.0, 1e9, open_lo=True), "gamma": Range(0.0, 1e9), "delta": Range(0.0, 1e9),
    "amygdala_rate": Range(0.0, 1e6), "orbitofrontal_rate": Range(0.0, 1e6),
    "weight_bound": Range(0.0, 1e6, open_lo=True),
    "orbitofrontal_bound": Range(0.0, 1e6, open_lo=True),
    "initial_amygdala_weight": Range(0.0, 1e6), "reference_period": Range(5e-5, 0.1, "s")}


@dataclass
class BelbicGains:
    """Parameters of eq. 60-68, stated per tick at `reference_period` (docs/controllers.md,
    reading 5).

    Scalars or per-joint arrays. The dissertation gives no values. The defaults are reading 12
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
    # s_{-1} in SI_0 = mu (s_0 - s_{-1}), which the dissertation leaves undefined: "first" (s_{-1} =
    # s_0, so the first tick only primes) or "zero" (s_{-1} = 0, so the first SI carries
    # s_0 itself and, under "mo", the anchor starts at s = 0). Unused under "surface".
    initial_previous_s: str = "first"
    RANGES: ClassVar[dict] = BELBIC_RANGES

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
        for name, allowed in self.RANGES.items():
            value = getattr(self, name)
            if np.ndim(value):  # per joint
                allowed.check_list(f"{where}.{name}", np.asarray(value, float).ravel().tolist())
            else:
                allowed.check(f"{where}.{name}", value)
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


@register
class BelbicSmc(Controller):
    name = "belbic-smc"
    label = "BELBIC-SMC"
    color = "tab:blue"
    rank = 0
    Params = BelbicGains
    tunable = {"control.switching_gain": (0.1, 10.0), "control.belbic_smc.mu": (0.1, 10.0),
               "control.belbic_smc.amygdala_rate": (0.005, 0.5),
               "control.belbic_smc.orbitofrontal_rate": (0.01, 1.0)}
    # the dissertation's symbols (chapter VI)
    aliases = {"mu": "control.belbic_smc.mu", "alpha": "control.belbic_smc.amygdala_rate",
               "beta": "control.belbic_smc.orbitofrontal_rate",
               "gamma": "control.belbic_smc.gamma", "delta": "control.belbic_smc.delta"}
    renamed = {"control.belbic": "control.belbic_smc"}

    def design(self, inputs, params):
        return SwitchingGains(inputs.switching_gain, inputs.boundary_layer)

    def law(self, state: BelbicState, s, u_n, gains: SwitchingGains, params: BelbicGains,
            period: float, limit, ops=NUMPY):
        """(u, the BelbicOutput): one tick of the learning and the saturated force."""
        phi = 1.0 if gains.boundary_layer is None else gains.boundary_layer
        out = belbic_step(state, s, gains.switching_gain, params, period, phi, ops)
        return saturate(u_n + out.u_p, limit, ops), out

    def build(self, nominal_plant, gains, params, inputs, diagnostics=True):
        """The learning state (BelbicState's layout) is output as `belbic_state` and u_p as
        `robust_force` with `diagnostics` (without, nothing evaluates them per tick)."""
        from emrm_drake.systems.controllers.blocks import SymbolicOps

        n = nominal_plant.num_velocities()
        if params.sensory_input == "surface" and gains.boundary_layer is None:
            raise ValueError("BELBIC-SMC with sensory_input 'surface' needs boundary_layer "
                             "(phi per joint, > 0)")
        gains = SwitchingGains(*gains).checked(n, "gain")
        limit = effort_limits_in_velocity_order(nominal_plant)
        ops = SymbolicOps()
        # s_prev and primed are read by the "difference" sensory input alone: without the
        # state output the law's state leaves them out (each state entry costs Drake's
        # evaluator a variable per evaluation)
        kept = 3 * n if params.sensory_input == "surface" and not diagnostics else 5 * n

        def law(s, u_n, z):
            z = np.concatenate([z, np.zeros(5 * n - kept)])
            u, out = self.law(BelbicState.unpack_symbolic(z), s, u_n, gains, params,
                              inputs.period, limit, ops)
            return u, out.u_p, np.concatenate(out.state)[:kept]

        return build_switching_diagram(
            nominal_plant, inputs.slope, inputs.period, law,
            belbic_initial_state(n, params).pack()[:kept],
            "belbic_state" if diagnostics else None, diagnostics)

    def describe(self, gains, params) -> str:
        p = params
        si = ("SI = mu s / phi" if p.sensory_input == "surface"
              else "SI = mu (s_r - s_r-1), s_-1 = "
              + ("s_0" if p.initial_previous_s == "first" else "0"))
        u_p = {"si_mo": "u_p = K_m int(SI x MO) dt (eq. 68 as printed)",
               "mo": "u_p = K_m int(MO) dt", "none": "u_p = K_m clip(MO)"}[p.integrand]
        reading = ("as printed" if (p.sensory_input, p.integrand) == ("difference", "si_mo")
                   else "corrected, reading 12" if (p.sensory_input, p.integrand) == (
                       "surface", "none") else "mixed")
        return (f"{reading}: {si}, {u_p}; mu {_g(p.mu)}, gamma {_g(p.gamma)}, delta "
                f"{_g(p.delta)}, rates {_g(p.amygdala_rate)} / {_g(p.orbitofrontal_rate)}, "
                f"G_A(0) {_g(p.initial_amygdala_weight)}, bounds G_A <= "
                f"{_g(p.weight_bound)}, |G_OC| <= {_g(p.orbitofrontal_bound)}")


def _g(x) -> str:
    """A scalar or a per-joint list, compactly."""
    return "(" + ", ".join(f"{v:g}" for v in x) + ")" if np.ndim(x) else f"{x:g}"

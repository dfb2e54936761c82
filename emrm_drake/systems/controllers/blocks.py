"""What every controller plug-in is built from: the laws' shared numeric cores (written
once on an `ops` object, so numpy evaluates them in the tests and pydrake.symbolic compiles
them into Drake's C++ evaluator), the argument checks, and the C++ diagram blocks: the
tracking error, u_n from Drake's InverseDynamics on the nominal plant, a law compiled
into a SymbolicVectorSystem, the zero-order hold at the control period.

Readings of the dissertation where it is ambiguous or wrong, cited as "reading N":
docs/controllers.md, "Readings of the dissertation".
"""

from typing import NamedTuple

import numpy as np

from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.primitives import Multiplexer, ZeroOrderHold

from emrm_drake.runtime.checks import Range

DEFAULT_CONTROL_PERIOD = 1e-3  # s
BANDWIDTH = Range(0.0, 1e4, "rad/s", open_lo=True)  # a design bandwidth (capped at 0.1 / h)


def _clip(x, lo, hi):
    """np.clip without its dispatch overhead."""
    return np.minimum(np.maximum(x, lo), hi)


class NumpyOps:
    """The operations the laws need, on numpy arrays of floats: the laws' reference
    evaluation, which the tests compare the compiled diagrams with."""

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


class SymbolicOps:
    """The same operations on arrays of pydrake.symbolic Expressions: a law written once
    is compiled into a SymbolicVectorSystem, which Drake evaluates in C++."""

    def __init__(self):
        import pydrake.symbolic as sym

        self.sym = sym

    def _map(self, fn, *args):
        arrays = np.broadcast_arrays(*[np.asarray(a, dtype=object) for a in args])
        items = zip(*(a.ravel() for a in arrays))
        return np.array([fn(*x) for x in items], dtype=object).reshape(arrays[0].shape)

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


NUMPY = NumpyOps()


# --------------------------------------------------------------------------- shared cores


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
    input u_i as the robust term, as the dissertation's derivation does, so it is
    conservative.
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


def nominal_terms(plant: MultibodyPlant, q, v):
    """M0(q) and f0 = C0(q, v) v + g0(q) of the nominal plant (g0 = -tau_g): the terms of
    eq. 57, for evaluating a law in numpy beside its diagram."""
    c = plant.CreateDefaultContext()
    plant.SetPositions(c, q)
    plant.SetVelocities(c, v)
    return plant.CalcMassMatrix(c), plant.CalcBiasTerm(c) - plant.CalcGravityGeneralizedForces(c)


# --------------------------------------------------------------------------- argument checks


def check_period(period: float) -> float:
    if not (isinstance(period, (int, float)) and np.isfinite(period) and 0.0 < period <= 0.1):
        raise ValueError(f"control_period must be in (0, 0.1] s (got {period!r})")
    return float(period)


def per_joint(name: str, value, n: int, positive: bool = True) -> np.ndarray:
    """`value` (a scalar or n values) as n floats, checked finite (and > 0)."""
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


# --------------------------------------------------------------------------- C++ blocks
#
# Nothing of a controller runs in Python at the control rate: the error and the commanded
# acceleration come from Adder and Gain, u_n from Drake's InverseDynamics on the nominal
# plant, the switching or learning term and the saturation from a SymbolicVectorSystem
# compiled from the law, then a ZeroOrderHold at the control period samples at t_k the
# law evaluated on the inputs at t_k.


def add_gain(builder, name: str, k, port):
    """A Gain block named `name` on `port`; returns its output port."""
    from pydrake.systems.primitives import Gain

    g = builder.AddNamedSystem(name, Gain(np.asarray(k, float)))
    builder.Connect(port, g.get_input_port())
    return g.get_output_port()


def add_tracking_error(builder, n: int):
    """e = q_d - q and edot = v_d - v from Adder and Gain. Exports `estimated_state` and
    `desired_state`; returns (e, edot, the exported estimated_state's index)."""
    from pydrake.systems.primitives import Adder, Demultiplexer, Gain

    minus = builder.AddNamedSystem("minus_estimated_state", Gain(-1.0, 2 * n))
    error = builder.AddNamedSystem("error", Adder(2, 2 * n))
    builder.Connect(minus.get_output_port(), error.get_input_port(1))
    split = builder.AddNamedSystem("split_error", Demultiplexer([n, n]))
    builder.Connect(error.get_output_port(), split.get_input_port())
    x_in = builder.ExportInput(minus.get_input_port(), "estimated_state")
    builder.ExportInput(error.get_input_port(0), "desired_state")
    return split.get_output_port(0), split.get_output_port(1), x_in


def add_error_and_inverse_dynamics(builder, nominal_plant, n: int, slope=None, kp=None,
                                   kd=None, extra_inputs: int = 0):
    """Exports estimated_state, desired_state, desired_acceleration. With `slope`,
    s = edot + slope e and the commanded acceleration qdd_d + slope edot; with kp and kd,
    qdd_d + kd edot + kp e (+ the adder's last `extra_inputs` inputs, the caller's).
    Drake's InverseDynamics on the nominal plant turns it into u_n = M0 a + C0 v + g0.
    Returns (e, s or None, InverseDynamics, the acceleration adder)."""
    from pydrake.systems.controllers import InverseDynamics
    from pydrake.systems.primitives import Adder, SharedPointerSystem

    builder.AddNamedSystem("nominal_plant", SharedPointerSystem(nominal_plant))  # kept alive
    e, edot, x_in = add_tracking_error(builder, n)
    s = None
    if slope is not None:
        terms = [add_gain(builder, "slope_edot", slope, edot)]
        surface = builder.AddNamedSystem("sliding_surface", Adder(2, n))
        builder.Connect(edot, surface.get_input_port(0))
        builder.Connect(add_gain(builder, "slope_e", slope, e), surface.get_input_port(1))
        s = surface.get_output_port()
    else:
        terms = [add_gain(builder, "kd_edot", kd, edot), add_gain(builder, "kp_e", kp, e)]
    acceleration = builder.AddNamedSystem("commanded_acceleration",
                                          Adder(1 + len(terms) + extra_inputs, n))
    for k, port in enumerate(terms, start=1):
        builder.Connect(port, acceleration.get_input_port(k))
    inverse = builder.AddNamedSystem("inverse_dynamics", InverseDynamics(nominal_plant))
    builder.Connect(acceleration.get_output_port(), inverse.get_input_port_desired_acceleration())
    builder.ConnectInput(x_in, inverse.get_input_port_estimated_state())
    builder.ExportInput(acceleration.get_input_port(0), "desired_acceleration")
    return e, s, inverse, acceleration


def expression(x):
    import pydrake.symbolic as sym

    return x if isinstance(x, sym.Expression) else sym.Expression(x)


def law_system(n: int, law, initial_state=None, period: float = 0.0,
               state_output: bool = True, robust_output: bool = True):
    """A SymbolicVectorSystem of `law(s, u_n, z) -> (u, robust, z_next)`: inputs [s; u_n],
    outputs u, with `robust_output` robust, and with `state_output` z (the state as it is).
    Drake evaluates a port's every entry and shares no subexpression between them, so
    leave out what is not read. Discrete at `period` when it has a state.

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
        dynamics=[expression(x) for x in dynamics],
        output=[expression(x) for x in np.concatenate(
            [u] + ([robust] if robust_output else []) + ([z] if state_output else []))],
        time_period=period if initial_state is not None else 0.0)


def add_law(builder, n, s, inverse, law, period, initial_state=None, state_port=None,
            robust_output: bool = True):
    """The law's system on [s; u_n], its holds and the exported outputs generalized_force,
    with `robust_output` robust_force, and, when named, `state_port` (the law's state)."""
    from pydrake.systems.primitives import Demultiplexer

    system = builder.AddNamedSystem("law", law_system(
        n, law, initial_state, period, state_port is not None, robust_output))
    inputs = builder.AddNamedSystem("law_inputs", Multiplexer([n, n]))
    builder.Connect(s, inputs.get_input_port(0))
    builder.Connect(inverse.get_output_port_generalized_force(), inputs.get_input_port(1))
    builder.Connect(inputs.get_output_port(), system.get_input_port())
    sizes = ([n] + ([n] if robust_output else [])
             + ([len(initial_state)] if state_port is not None else []))
    outputs = builder.AddNamedSystem("law_outputs", Demultiplexer(sizes))
    builder.Connect(system.get_output_port(), outputs.get_input_port())
    add_held_output(builder, outputs.get_output_port(0), period, n)
    if robust_output:
        robust_hold = builder.AddNamedSystem("robust_hold", ZeroOrderHold(period, n))
        builder.Connect(outputs.get_output_port(1), robust_hold.get_input_port())
        builder.ExportOutput(robust_hold.get_output_port(), "robust_force")
    if state_port is not None:
        builder.ExportOutput(outputs.get_output_port(len(sizes) - 1), state_port)


# --------------------------------------------------------------------------- switching laws


class SwitchingGains(NamedTuple):
    """The switching controllers' gains per joint: K (N or N m) and, for a boundary
    layer, phi (m/s or rad/s)."""

    switching_gain: np.ndarray
    boundary_layer: np.ndarray | None = None

    def checked(self, n: int, gain_name: str = "switching_gain") -> "SwitchingGains":
        """n values each, finite and > 0 (ValueError naming the field)."""
        return SwitchingGains(per_joint(gain_name, self.switching_gain, n),
                              None if self.boundary_layer is None
                              else per_joint("boundary_layer", self.boundary_layer, n))


def add_held_output(builder, port, period: float, n: int, limit=None):
    """`generalized_force`: a ZeroOrderHold of `port` at the control period, then (with
    `limit`) a Saturation at the effort limits."""
    from pydrake.systems.primitives import Saturation

    hold = builder.AddNamedSystem("hold", ZeroOrderHold(period, n))
    builder.Connect(port, hold.get_input_port())
    out = hold.get_output_port()
    if limit is not None:
        sat = builder.AddNamedSystem("saturation", Saturation(-limit, limit))
        builder.Connect(out, sat.get_input_port())
        out = sat.get_output_port()
    builder.ExportOutput(out, "generalized_force")


def build_switching_diagram(nominal_plant: MultibodyPlant, slope, period: float, law,
                            initial_state=None, state_port=None, robust_output: bool = True):
    """u = law(s, u_n, z) on the sliding surface s = edot + slope e and eq. 57's u_n, as
    C++ blocks (`add_error_and_inverse_dynamics`, `add_law`)."""
    from pydrake.systems.framework import DiagramBuilder

    n = nominal_plant.num_velocities()
    builder = DiagramBuilder()
    _, s, inverse, _ = add_error_and_inverse_dynamics(builder, nominal_plant, n,
                                                      per_joint("slope", slope, n))
    add_law(builder, n, s, inverse, law, check_period(period), initial_state, state_port,
            robust_output)
    return builder.Build()

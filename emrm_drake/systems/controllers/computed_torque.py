"""Computed torque, the model-based yardstick: u = sat(M0 (qdd_d + kp e + kd edot + ki z)
+ f0), a triple pole at `bandwidth` (reading 11), z the tracking error's integral with
conditional-integration anti-windup (`clamped_integral_step`), discrete at the control
period like every controller here."""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from emrm_drake.systems.controllers.blocks import (BANDWIDTH, DEFAULT_CONTROL_PERIOD, NUMPY,
                                                   add_error_and_inverse_dynamics,
                                                   add_held_output,
                                                   check_period,
                                                   effort_limits_in_velocity_order,
                                                   expression, per_joint, saturate)
from emrm_drake.systems.controllers.registry import Controller, register
from emrm_drake.runtime.checks import check_ranges

DEFAULT_COMPUTED_TORQUE_BANDWIDTH = 20.0  # rad/s (docs/controllers.md, reading 11)


@dataclass
class ComputedTorqueParams:
    """The scenario block `control.computed_torque`."""

    bandwidth: float = DEFAULT_COMPUTED_TORQUE_BANDWIDTH  # rad/s, capped at 0.1 / period
    # freeze the integral on a saturated joint pushed further out; false: z += h e always
    anti_windup: bool = True

    RANGES: ClassVar[dict] = {"bandwidth": BANDWIDTH}

    def validate(self, where: str = "computed_torque") -> None:
        check_ranges(self, self.RANGES, where)


def computed_torque_gains(control_period: float = DEFAULT_CONTROL_PERIOD,
                          bandwidth: float = DEFAULT_COMPUTED_TORQUE_BANDWIDTH):
    """(kp, ki, kd) with s^3 + kd s^2 + kp s + ki = (s + omega_n)^3.

    omega_n = min(bandwidth, 0.1 / control_period): the bandwidth is an actuator-authority
    choice (docs/controllers.md, reading 11; `saturation_free_bandwidth`), and
    omega_n h <= 0.1 keeps the sampled loop, with its one tick of hold delay, close to its
    continuous design.
    """
    h = check_period(control_period)
    BANDWIDTH.check("bandwidth", bandwidth)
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
    """One tick of the integral with conditional-integration anti-windup.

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


@register
class ComputedTorque(Controller):
    name = "computed-torque"
    label = "computed torque"
    color = "tab:red"
    rank = 3
    Params = ComputedTorqueParams
    renamed = {"control.computed_torque_bandwidth": "control.computed_torque.bandwidth",
               "control.computed_torque_anti_windup": "control.computed_torque.anti_windup"}

    def design(self, inputs, params):
        return computed_torque_gains(inputs.period, params.bandwidth)

    def law(self, z, e, edot, qdd_d, M0, f0, gains, params, period, limit, ops=NUMPY):
        """(u, z_next) in numpy: the force on this tick and the integral's next value."""
        kp, ki, kd = gains
        command = M0 @ (qdd_d + kp * e + kd * edot + ki * z) + f0
        z_next = (clamped_integral_step(z, e, command, limit, period, ops)
                  if params.anti_windup else z + period * e)
        return saturate(command, limit, ops), z_next

    def build(self, nominal_plant, gains, params, inputs, diagnostics=True):
        """u from Drake's InverseDynamics on qdd_d + kp e + kd edot + ki z, held and
        saturated; z from `clamped_integral_step` (or, without anti-windup, z += h e)
        compiled into a discrete SymbolicVectorSystem (ki z is its output, from its state
        only: no algebraic loop)."""
        import pydrake.symbolic as sym
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import Multiplexer, SymbolicVectorSystem

        from emrm_drake.systems.controllers.blocks import SymbolicOps

        period = check_period(inputs.period)
        n = nominal_plant.num_velocities()
        limit = effort_limits_in_velocity_order(nominal_plant)
        kp, ki, kd = (per_joint(k, v, n, False) for k, v in zip(("kp", "ki", "kd"), gains))
        builder = DiagramBuilder()
        e, _, inverse, acceleration = add_error_and_inverse_dynamics(
            builder, nominal_plant, n, kp=kp, kd=kd, extra_inputs=1)
        z = sym.MakeVectorVariable(n, "z")
        e_var, command = sym.MakeVectorVariable(n, "e"), sym.MakeVectorVariable(n, "command")
        with np.errstate(all="ignore"):  # numpy's float flags mean nothing on Expressions
            z_next = (clamped_integral_step(z, e_var, command, limit, period, SymbolicOps())
                      if params.anti_windup else z + period * e_var)
            y = ki * z
        integral = builder.AddNamedSystem("integral", SymbolicVectorSystem(
            state=z, input=np.concatenate([e_var, command]),
            dynamics=[expression(x) for x in z_next], output=[expression(x) for x in y],
            time_period=period))
        inputs_mux = builder.AddNamedSystem("integral_inputs", Multiplexer([n, n]))
        builder.Connect(e, inputs_mux.get_input_port(0))
        builder.Connect(inverse.get_output_port_generalized_force(),
                        inputs_mux.get_input_port(1))
        builder.Connect(inputs_mux.get_output_port(), integral.get_input_port())
        builder.Connect(integral.get_output_port(), acceleration.get_input_port(3))
        add_held_output(builder, inverse.get_output_port_generalized_force(), period, n, limit)
        return builder.Build()

    def describe(self, gains, params) -> str:
        return (f"triple pole at {gains[2] / 3.0:g} rad/s (kp, ki, kd = "
                f"{', '.join(f'{x:.4g}' for x in gains)}), "
                f"{'with' if params.anti_windup else 'WITHOUT'} anti-windup")

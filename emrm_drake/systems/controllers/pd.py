"""PD plus gravity compensation on the nominal model, the standard industrial baseline:
u = sat(g0(q) + kp e + kd edot), no model of the inertia or the velocity terms beyond the
gains' scaling, no use of the reference acceleration."""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from emrm_drake.systems.controllers.blocks import (BANDWIDTH, add_gain, add_held_output,
                                                   add_tracking_error,
                                                   check_period,
                                                   effort_limits_in_velocity_order,
                                                   per_joint, saturate)
from emrm_drake.systems.controllers.registry import Controller, register
from emrm_drake.runtime.checks import Range, check_ranges


@dataclass
class PdParams:
    """The scenario block `control.pd`: per joint j, kp_j = M0_jj w^2 and
    kd_j = 2 zeta w M0_jj, M0_jj the nominal inertia at the start and
    w = min(bandwidth, 0.1 / control period)."""

    bandwidth: float = 20.0  # rad/s, as computed torque's triple pole
    damping_ratio: float = 1.0  # zeta: critically damped

    RANGES: ClassVar[dict] = {"bandwidth": BANDWIDTH,
                              "damping_ratio": Range(0.0, 100.0, open_lo=True)}

    def validate(self, where: str = "pd") -> None:
        check_ranges(self, self.RANGES, where)


@register
class PdGravity(Controller):
    name = "pd"
    label = "PD + gravity"
    color = "tab:purple"
    rank = 4
    Params = PdParams

    def design(self, inputs, params):
        """(kp, kd) per joint."""
        w = min(float(params.bandwidth), 0.1 / inputs.period)
        m = np.asarray(inputs.start_inertia, float)
        return m * w * w, 2.0 * params.damping_ratio * w * m

    def law(self, e, edot, g0, gains, limit):
        """u in numpy, g0 = -tau_g(q) of the nominal plant."""
        kp, kd = gains
        return saturate(g0 + kp * e + kd * edot, limit)

    def build(self, nominal_plant, gains, params, inputs, diagnostics=True):
        from pydrake.systems.controllers import InverseDynamics
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import Adder, PassThrough, SharedPointerSystem

        period = check_period(inputs.period)
        n = nominal_plant.num_velocities()
        kp, kd = (per_joint(k, v, n) for k, v in zip(("kp", "kd"), gains))
        limit = effort_limits_in_velocity_order(nominal_plant)
        builder = DiagramBuilder()
        builder.AddNamedSystem("nominal_plant", SharedPointerSystem(nominal_plant))
        e, edot, x_in = add_tracking_error(builder, n)
        gravity = builder.AddNamedSystem("gravity_compensation", InverseDynamics(
            nominal_plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation))
        builder.ConnectInput(x_in, gravity.get_input_port_estimated_state())
        total = builder.AddNamedSystem("pd_plus_gravity", Adder(3, n))
        builder.Connect(add_gain(builder, "kp_e", kp, e), total.get_input_port(0))
        builder.Connect(add_gain(builder, "kd_edot", kd, edot), total.get_input_port(1))
        builder.Connect(gravity.get_output_port_generalized_force(), total.get_input_port(2))
        add_held_output(builder, total.get_output_port(), period, n, limit)
        # the reference acceleration is not used by this law; the port is every controller's
        unused = builder.AddNamedSystem("unused_desired_acceleration", PassThrough(n))
        builder.ExportInput(unused.get_input_port(), "desired_acceleration")
        return builder.Build()

    def describe(self, gains, params) -> str:
        return (f"kp = M0_jj w^2, kd = 2 zeta w M0_jj at w = {params.bandwidth:g} rad/s "
                f"(capped at 0.1 / period), zeta = {params.damping_ratio:g}")

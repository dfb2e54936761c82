"""Conventional sliding-mode control, eq. 59: u = sat(f0 + M0 (qdd_d + alpha edot)
+ K_r sign(s)), the dissertation's baseline."""

from emrm_drake.systems.controllers.blocks import (NUMPY, SwitchingGains,
                                                   build_switching_diagram,
                                                   effort_limits_in_velocity_order,
                                                   saturate, switching_term)
from emrm_drake.systems.controllers.registry import Controller, register


@register
class SignSmc(Controller):
    name = "smc"
    label = "sign SMC"
    color = "tab:orange"
    rank = 1
    tunable = {"control.switching_gain": (0.1, 10.0)}
    boundary = False  # K sat(s / phi) instead of K sign(s)

    def design(self, inputs, params):
        return SwitchingGains(inputs.switching_gain,
                              inputs.boundary_layer if self.boundary else None)

    def law(self, s, u_n, gains: SwitchingGains, limit, ops=NUMPY):
        """(u, u_r): the saturated force and the switching term."""
        robust = switching_term(s, gains.switching_gain, gains.boundary_layer, ops)
        return saturate(u_n + robust, limit, ops), robust

    def build(self, nominal_plant, gains, params, inputs, diagnostics=True):
        from emrm_drake.systems.controllers.blocks import SymbolicOps

        gains = SwitchingGains(*gains).checked(nominal_plant.num_velocities())
        limit = effort_limits_in_velocity_order(nominal_plant)
        ops = SymbolicOps()

        def law(s, u_n, z):
            return (*self.law(s, u_n, gains, limit, ops), z)

        return build_switching_diagram(nominal_plant, inputs.slope, inputs.period, law,
                                       robust_output=diagnostics)

    def describe(self, gains, params) -> str:
        return "K_r sign(s), K_r from the switching design"

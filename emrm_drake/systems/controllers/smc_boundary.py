"""Sliding-mode control with a boundary layer: K_r sat(s / phi) in place of sign(s), the
standard chattering fix."""

from emrm_drake.systems.controllers.registry import register
from emrm_drake.systems.controllers.smc import SignSmc


@register
class BoundaryLayerSmc(SignSmc):
    name = "smc-boundary"
    label = "boundary-layer SMC"
    color = "tab:green"
    rank = 2
    tunable = {"control.switching_gain": (0.1, 10.0), "control.boundary_layer": (0.1, 10.0)}
    boundary = True

    def describe(self, gains, params) -> str:
        return "K_r sat(s / phi), K_r and phi from the switching design"

"""The controllers of every experiment and their one gain design.

The dissertation asks (eq. 58) for a switching gain above the lumped uncertainty: the external
disturbance plus what the model error makes of the nominal force. Per joint j,

    K_j = gain_margin * (D_j + uncertainty * F_j)

* D_j bounds the applied disturbance over the run, known before it: the scenario's
  declared `disturbance_bound`, or the profile's own bound (eq. 79 at rand = 1, which
  every seed's draws stay below; eq. 78 is deterministic), times `disturbance_scale`.
  The design never sees the realised draws, so the gains are the same for every seed.
* F_j bounds the nominal generalized force: along a known reference (`joint_sine`), the
  largest |M0 qdd_d + C0 v_d + g0| on it; for the planner's reference, which is not known
  before the run, the joint's effort limit (no command can exceed it).

D and F are sampled every 10 ms of the run. The boundary layer is phi_j =
boundary_layer_factor * h K_j / M0_jj at the start: twice the band one switching tick
moves s by, the narrowest the sampled loop (one tick of hold delay) holds. A scenario's
explicit `control.switching_gain` / `control.boundary_layer` replace the rule. These, D, F
and the start's nominal inertia are the `DesignInputs` every controller plug-in designs
its own gains from (computed torque: a triple pole; PD: a per-joint bandwidth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emrm_drake.experiments.scenario import Scenario, ScenarioError
from emrm_drake.systems.controllers import (ControllerError, DesignInputs, build_checked,
                                            effort_limits_in_velocity_order, get_controller)
from emrm_drake.systems.disturbances import disturbance_bound
from emrm_drake.systems.planner import MOTION_PERIOD

DESIGN_SAMPLE_PERIOD = MOTION_PERIOD  # s


@dataclass
class ControllerDesign:
    """Per joint (velocity order): what `make_controller` builds the controller from."""

    inputs: DesignInputs  # the a-priori bounds and the shared switching design
    gains: object  # the scenario's controller's own design (`Controller.design`)

    @property
    def switching_gain(self) -> np.ndarray:  # K_r = K_m (N or N m)
        return self.inputs.switching_gain

    @property
    def boundary_layer(self) -> np.ndarray:  # phi (m/s or rad/s)
        return self.inputs.boundary_layer

    @property
    def disturbance_bound(self) -> np.ndarray:  # D (N or N m)
        return self.inputs.disturbance_bound

    @property
    def nominal_force_bound(self) -> np.ndarray:  # F (N or N m)
        return self.inputs.nominal_force_bound


def design_times(scenario: Scenario) -> np.ndarray:
    """The control ticks of the run, one every `DESIGN_SAMPLE_PERIOD`."""
    h = scenario.control.period
    t = np.arange(int(round(scenario.duration / h)) + 1) * h
    return t[:: max(1, int(round(DESIGN_SAMPLE_PERIOD / h)))]


def _broadcast(values, n) -> np.ndarray:
    return np.broadcast_to(np.asarray(values, float), (n,)).copy()


def nominal_force_bound(scenario: Scenario, nominal_plant, t) -> np.ndarray:
    """F of the module doc: along the joint sine, or the effort limits."""
    if scenario.joint_sine is None:
        return effort_limits_in_velocity_order(nominal_plant)
    center, amplitude = scenario.joint_sine.center_and_amplitude(scenario.spec())
    q, v, a = scenario.joint_sine.values(t, center, amplitude)
    ctx = nominal_plant.CreateDefaultContext()
    force = np.empty_like(q)
    for k in range(t.size):
        nominal_plant.SetPositions(ctx, q[k])
        nominal_plant.SetVelocities(ctx, v[k])
        force[k] = (nominal_plant.CalcMassMatrix(ctx) @ a[k] + nominal_plant.CalcBiasTerm(ctx)
                    - nominal_plant.CalcGravityGeneralizedForces(ctx))
    return np.abs(force).max(axis=0)


def design_inputs(scenario: Scenario, nominal_plant) -> DesignInputs:
    """D, F, K, phi and M0_jj at the start of the module doc for `scenario`."""
    n = nominal_plant.num_velocities()
    c = scenario.control
    t = design_times(scenario)
    if scenario.disturbance_bound:
        D = _broadcast(scenario.disturbance_bound, n)
    else:
        D = scenario.disturbance_scale * disturbance_bound(scenario.disturbance, t, n)
    F = nominal_force_bound(scenario, nominal_plant, t)
    if c.switching_gain:
        K = _broadcast(c.switching_gain, n)
    else:
        K = c.gain_margin * np.maximum(D + scenario.uncertainty * F, 1e-9)
    ctx = nominal_plant.CreateDefaultContext()
    nominal_plant.SetPositions(ctx, scenario.q0())
    inertia = np.diag(nominal_plant.CalcMassMatrix(ctx)).copy()
    if c.boundary_layer:
        phi = _broadcast(c.boundary_layer, n)
    else:
        phi = c.boundary_layer_factor * c.period * K / inertia
    return DesignInputs(period=c.period, slope=scenario.sliding_slope, disturbance_bound=D,
                        nominal_force_bound=F, start_inertia=inertia, switching_gain=K,
                        boundary_layer=phi)


def controller_params(scenario: Scenario, name: str | None = None):
    """The scenario's parameter block of controller `name` (default: its own), or None."""
    plugin = get_controller(name or scenario.controller)
    return getattr(scenario.control, plugin.key()) if plugin.Params is not None else None


def design_controller(scenario: Scenario, nominal_plant) -> ControllerDesign:
    """The gains of the module doc for `scenario` on its nominal plant."""
    inputs = design_inputs(scenario, nominal_plant)
    plugin = get_controller(scenario.controller)
    return ControllerDesign(inputs, plugin.design(inputs, controller_params(scenario)))


def make_controller(scenario: Scenario, nominal_plant, design: ControllerDesign | None = None,
                    *, diagnostics: bool = True):
    """The scenario's controller (`scenario.controller`) on the nominal plant, with the
    design's gains: a Diagram with the ports `estimated_state`, `desired_state`,
    `desired_acceleration` and `generalized_force`, nothing in Python at the control rate.
    Without `diagnostics` no optional output (`robust_force`, `belbic_state`) is built."""
    design = design or design_controller(scenario, nominal_plant)
    try:
        plugin = get_controller(scenario.controller)
        return build_checked(plugin, nominal_plant, design.gains,
                             controller_params(scenario), design.inputs, diagnostics)
    except ControllerError as e:
        raise ScenarioError(str(e)) from None

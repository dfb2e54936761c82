"""The controllers of every experiment and their one gain design.

The seed asks (eq. 58) for a switching gain above the lumped uncertainty: the external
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
moves s by, the narrowest the sampled loop (one tick of hold delay) holds. Computed torque
is a triple pole at `computed_torque_bandwidth` (`computed_torque_gains`). A scenario's
explicit `control.switching_gain` / `control.boundary_layer` replace the rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emrm_drake.experiments.scenario import CONTROLLERS, Scenario, ScenarioError
from emrm_drake.systems.controllers import (BelbicSmcController, BoundaryLayerSmc,
                                            SlidingModeController, computed_torque_gains,
                                            effort_limits_in_velocity_order,
                                            make_belbic_smc_controller,
                                            make_computed_torque_controller,
                                            make_computed_torque_diagram,
                                            make_sliding_mode_controller)
from emrm_drake.systems.disturbances import disturbance_bound
from emrm_drake.systems.planner import MOTION_PERIOD

DESIGN_SAMPLE_PERIOD = MOTION_PERIOD  # s


@dataclass
class ControllerDesign:
    """Per joint (velocity order): what `make_controller` builds the controllers from."""

    switching_gain: np.ndarray  # K_r = K_m (N or N m)
    boundary_layer: np.ndarray  # phi (m/s or rad/s)
    disturbance_bound: np.ndarray  # D (N or N m)
    nominal_force_bound: np.ndarray  # F (N or N m)
    computed_torque_gains: tuple  # (kp, ki, kd)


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


def design_controller(scenario: Scenario, nominal_plant) -> ControllerDesign:
    """The gains of the module doc for `scenario` on its nominal plant."""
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
    if c.boundary_layer:
        phi = _broadcast(c.boundary_layer, n)
    else:
        ctx = nominal_plant.CreateDefaultContext()
        nominal_plant.SetPositions(ctx, scenario.q0())
        phi = c.boundary_layer_factor * c.period * K / np.diag(nominal_plant.CalcMassMatrix(ctx))
    return ControllerDesign(K, phi, D, F, computed_torque_gains(c.period,
                                                                c.computed_torque_bandwidth))


def make_controller(scenario: Scenario, nominal_plant, design: ControllerDesign | None = None,
                    *, reference: bool = False, diagnostics: bool = True):
    """The scenario's controller (`scenario.controller`) on the nominal plant, with the
    design's gains (K_r = K_m). Every controller has the ports `estimated_state`,
    `desired_state`, `desired_acceleration` and `generalized_force`.

    By default the C++ diagrams of systems/controllers.py (nothing in Python at the control
    rate); `reference=True` builds the Python systems the laws are tested on (the same
    numbers: tests/test_case_study.py pins runs of each against the other; without
    anti-windup the C++ integral is sampled where Drake's is continuous). Without
    `diagnostics` the C++ switching controllers have no `robust_force` port and BELBIC-SMC
    no `belbic_state` (neither evaluated per tick)."""
    design = design or design_controller(scenario, nominal_plant)
    c, name = scenario.control, scenario.controller
    K, phi, slope = design.switching_gain, design.boundary_layer, scenario.sliding_slope
    if name == "smc":
        return (SlidingModeController(nominal_plant, slope, K, c.period) if reference else
                make_sliding_mode_controller(nominal_plant, slope, K, c.period,
                                             robust_output=diagnostics))
    if name == "smc-boundary":
        return (BoundaryLayerSmc(nominal_plant, slope, K, phi, c.period) if reference else
                make_sliding_mode_controller(nominal_plant, slope, K, c.period, phi,
                                             robust_output=diagnostics))
    if name == "belbic-smc":  # its layer starts as smc-boundary's and learning narrows it
        if reference:
            return BelbicSmcController(nominal_plant, slope, K, c.belbic, c.period, phi)
        return make_belbic_smc_controller(nominal_plant, slope, K, c.belbic, c.period, phi,
                                          state_output=diagnostics,
                                          robust_output=diagnostics)
    if name == "computed-torque":
        build = make_computed_torque_controller if reference else make_computed_torque_diagram
        return build(nominal_plant, *design.computed_torque_gains, c.period,
                     anti_windup=c.computed_torque_anti_windup)
    raise ScenarioError(f"controller must be one of {', '.join(CONTROLLERS)} (got {name!r})")

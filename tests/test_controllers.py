"""The controllers' numeric cores (hand-computed cases) and each plug-in's compiled diagram
against a numpy evaluation of its law on random states and references."""

import dataclasses

import numpy as np
import pytest

from pydrake.systems.analysis import Simulator

from emrm_drake.arm.spec import ArmSpec
from emrm_drake.arm.plant import make_plant
from emrm_drake.systems.controllers import (DesignInputs, SwitchingGains, build_checked,
                                            effort_limits_in_velocity_order,
                                            equivalent_control, get_controller,
                                            lyapunov_gain_bound, nominal_terms, saturate,
                                            sliding_surface, switching_term)
from emrm_drake.systems.controllers.belbic_smc import (BelbicGains, BelbicState,
                                                       belbic_initial_state, belbic_step)
from emrm_drake.systems.controllers.computed_torque import (
    DEFAULT_COMPUTED_TORQUE_BANDWIDTH, ComputedTorqueParams, clamped_integral_step,
    computed_torque_gains, saturation_free_bandwidth)
from emrm_drake.systems.disturbances import (DisturbanceSource, disturbance_profile_values,
                                             disturbance_bound, held_rand, sample_index,
                                             dissertation_disturbance)

H = 1e-3


# --------------------------------------------------------------------------- SMC cores


def test_equivalent_control_hand_case():
    M0 = np.array([[2.0, 0.5], [0.5, 1.0]])
    u_n = equivalent_control(M0, [1.0, -1.0], [0.1, 0.2], [0.3, -0.4], 5.0)
    # a = qdd_d + 5 edot = [1.6, -1.8]; M0 a = [2.3, -1.0]
    np.testing.assert_allclose(u_n, [3.3, -2.0])
    np.testing.assert_allclose(sliding_surface([0.1, -0.2], [0.3, -0.4], 5.0), [0.8, -1.4])
    batch = equivalent_control(np.stack([M0, 2 * M0]), np.zeros((2, 2)), np.ones((2, 2)),
                               np.zeros((2, 2)), 5.0)
    np.testing.assert_allclose(batch, [[2.5, 1.5], [5.0, 3.0]])


def inputs_for(n, period=H, slope=5.0, gain=1.0, boundary_layer=0.1, inertia=1.0):
    """DesignInputs with the given per-joint values (the bounds unused by the laws)."""
    full = (lambda v: np.broadcast_to(np.asarray(v, float), (n,)).copy())
    return DesignInputs(period=period, slope=slope, disturbance_bound=np.zeros(n),
                        nominal_force_bound=np.zeros(n), start_inertia=full(inertia),
                        switching_gain=full(gain), boundary_layer=full(boundary_layer))


def build(name, plant, gains, params=None, inputs=None, diagnostics=True):
    plugin = get_controller(name)
    inputs = inputs or inputs_for(plant.num_velocities())
    if params is None and plugin.Params is not None:
        params = plugin.Params()
    return build_checked(plugin, plant, gains, params, inputs, diagnostics)


def random_states(rng, plant, count, near=None):
    """(x, x_d, qdd_d) triples within the joint ranges, velocities of order 1 /s; with
    `near`, q_d within about `near` of q (every other tick) or anywhere in range."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    n = plant.num_velocities()
    for k in range(count):
        q, q_d = rng.uniform(lo, hi, (2, n))
        v, v_d, a_d = rng.normal(size=(3, n))
        if near is not None and k % 2:
            q_d, v_d, a_d = q + near * rng.normal(size=n), v + near * rng.normal(size=n), a_d * near
        yield np.r_[q, v], np.r_[q_d, v_d], a_d


def test_smc_law_on_the_seven_dof_arm_is_eq59_on_the_nominal_model():
    """u_n inside the diagram is one inverse-dynamics call; with K sign(s) it must equal
    eq. 57 + 58 from M0 and f0 = C0 v + g0 (reflected inertia and gravity included)."""
    plant = make_plant(ArmSpec())
    gain = np.linspace(0.5, 2.0, 7)
    ctrl = build("smc", plant, SwitchingGains(gain), inputs=inputs_for(7, slope=7.0))
    limit = effort_limits_in_velocity_order(plant)
    for x, xd, ad in random_states(np.random.default_rng(3), plant, 5):
        M0, f0 = nominal_terms(plant, x[:7], x[7:])
        e, edot = xd[:7] - x[:7], xd[7:] - x[7:]
        want, _ = get_controller("smc").law(sliding_surface(e, edot, 7.0),
                                            equivalent_control(M0, f0, ad, edot, 7.0),
                                            SwitchingGains(gain), limit)
        _, ctx = _run(ctrl, x, xd, ad, 0.5 * H)
        np.testing.assert_allclose(ctrl.GetOutputPort("generalized_force").Eval(ctx), want,
                                   rtol=1e-9, atol=1e-9)


def test_switching_and_saturation():
    s = np.array([-2.0, 0.0, 0.05, 3.0])
    np.testing.assert_allclose(switching_term(s, 2.0), [-2, 0, 2, 2])
    np.testing.assert_allclose(switching_term(s, 2.0, 0.1), [-2, 0, 1, 2])
    np.testing.assert_allclose(saturate([-50.0, 1.0, 12.0], [40.0, 5.0, 10.0]), [-40, 1, 10])


def _sampled_sign_law_mean_error(slope, J=0.0094, K=8.33, d=4.8, h=1e-3, steps=4000):
    """One joint of inertia J under a constant disturbance torque d, held by u = K sign(s)
    sampled every h (Drake's discrete plant: semi-implicit Euler); the mean and the largest
    error over the second half."""
    q = v = 0.0
    errors = []
    for _ in range(steps):
        s = -v + slope * -q
        u = float(switching_term(np.array([s]), np.array([K]))[0])
        v += (u - d) / J * h
        q += v * h
        errors.append(-q)
    late = np.array(errors[steps // 2:])
    return late.mean(), np.abs(late).max()


@pytest.mark.parametrize("slope", [10.0, 160.0])
def test_the_sampled_sign_law_settles_d_h_over_J_slope_off(slope):
    """Why the suite's long arms get a steeper surface: at 1 kHz the switching law holds s
    one disturbance step off zero (s ~ -d h / J), so e settles d h / (J slope) off,
    whatever K > d. A 4-module arm's axial joint (J = 0.0094 kg m^2, K = 8.33 N m) under
    4.8 N m: 51 mrad at the dissertation's 10 /s, 3.2 mrad at 160 /s."""
    mean, largest = _sampled_sign_law_mean_error(slope)
    predicted = 4.8 * 1e-3 / (0.0094 * slope)
    assert mean == pytest.approx(predicted, rel=0.15)
    assert largest < 1.6 * predicted
    if slope == 10.0:
        assert mean > 0.04  # the dissertation's slope: a 1 m arm turns this into centimetres


def test_lyapunov_gain_bound_hand_case_and_eq75():
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    args = dict(M=M, slope=5.0, edot=np.array([0.1, -0.2]), qdd_d=np.array([1.0, -2.0]),
                qdd=np.array([0.5, -1.0]), f0=np.array([3.0, -1.0]),
                disturbance_bound=np.array([0.4, 0.2]), u_n=np.array([2.0, -3.0]))
    s = np.array([1.0, -1.0])
    k = lyapunov_gain_bound(s=s, **args)
    # X1 = 2 (0.5 + 1) + 3 + 0.4 + 0.5 * 1 = 6.9, s1 > 0: k1 = X1 - u_n1 = 4.9
    # X2 = 1 (1 + 2) + 1 + 0.2 + 0.5 * 0.5 = 4.45, s2 < 0: k2 = X2 + u_n2 = 1.45
    np.testing.assert_allclose(k, [4.9, 1.45])
    # Independent check against eq. 75 itself, with u_i = u_n,i + k_i sign(s_i).
    X = np.array([6.9, 4.45])
    m = np.diag(M)

    def eq75(gain):
        u = args["u_n"] + gain * np.sign(s)
        return -s * u / m + np.abs(s) * X / m

    np.testing.assert_allclose(eq75(k), 0.0, atol=1e-12)
    assert np.all(eq75(k + 0.01) < 0.0) and np.all(eq75(k - 0.01) > 0.0)
    # At s = 0 both cases must hold.
    np.testing.assert_allclose(lyapunov_gain_bound(s=np.zeros(2), **args), X + [2.0, 3.0])


# --------------------------------------------------------------------------- BELBIC core


GAINS = BelbicGains.as_printed(mu=2.0, gamma=1.0, delta=0.5, amygdala_rate=0.1,
                               orbitofrontal_rate=0.2,
                               weight_bound=100.0)


def test_belbic_one_step_by_hand():
    state = BelbicState(amygdala=np.array([0.5, 0.5]), orbitofrontal=np.array([0.2, 0.2]),
                        integral=np.array([0.1, 0.0]), s_prev=np.array([1.0, 0.0]),
                        primed=np.ones(2))
    out = belbic_step(state, np.array([1.4, -0.5]), 3.0, GAINS, H)
    # joint 1: SI = 0.8, A = 0.4, OC = 0.16, MO = 0.24, u_p(prev) = 0.3, EC = 0.95
    # joint 2: SI = -1, A = -0.5, OC = -0.2, MO = -0.3, u_p(prev) = 0, EC = -1
    np.testing.assert_allclose(out.sensory_input, [0.8, -1.0])
    np.testing.assert_allclose(out.model_output, [0.24, -0.3])
    np.testing.assert_allclose(out.emotional_cue, [0.95, -1.0])
    np.testing.assert_allclose(out.state.amygdala, [0.544, 0.55])  # 0.1 max(0, SI (EC - A))
    np.testing.assert_allclose(out.state.orbitofrontal, [0.0864, 0.06])  # 0.2 SI (MO - EC)
    np.testing.assert_allclose(out.state.integral, [0.100192, 3e-4])
    np.testing.assert_allclose(out.u_p, [0.300576, 9e-4])
    np.testing.assert_allclose(out.state.s_prev, [1.4, -0.5])


def test_belbic_first_tick_only_primes():
    state = belbic_initial_state(3, GAINS)
    out = belbic_step(state, np.array([5.0, -3.0, 1.0]), 2.0, GAINS, H)
    np.testing.assert_allclose(out.sensory_input, 0.0)
    np.testing.assert_allclose(out.state.amygdala, state.amygdala)
    np.testing.assert_allclose(out.state.integral, 0.0)
    np.testing.assert_allclose(out.state.primed, 1.0)
    np.testing.assert_allclose(BelbicState.unpack(out.state.pack()).s_prev, [5.0, -3.0, 1.0])


def test_belbic_weights_are_per_joint():
    rng = np.random.default_rng(1)
    a = b = belbic_initial_state(2, GAINS)._replace(primed=np.ones(2))
    for _ in range(200):
        s = rng.normal(size=2)
        a = belbic_step(a, s, 1.0, GAINS, H).state
        b = belbic_step(b, np.array([s[0], 0.0]), 1.0, GAINS, H).state
    np.testing.assert_array_equal(a.amygdala[0], b.amygdala[0])  # joint 2 cannot leak in
    np.testing.assert_array_equal(a.orbitofrontal[0], b.orbitofrontal[0])
    assert a.amygdala[1] != b.amygdala[1]


def test_orbitofrontal_learns_toward_ec_and_a_flipped_sign_would_not():
    gains = dataclasses.replace(GAINS, amygdala_rate=0.0, delta=0.0, gamma=1.0, mu=1.0)
    state = belbic_initial_state(1, gains)
    mismatch = []
    for k in range(300):  # s ramps, so SI is a constant 0.5 and EC = 0.5
        out = belbic_step(state, np.array([0.5 * k]), 1.0, gains, H)
        state = out.state
        if k:
            mismatch.append(abs(out.model_output[0] - out.emotional_cue[0]))
    assert np.all(np.diff(mismatch) < 0) and mismatch[-1] < 1e-3 * mismatch[0]
    # MO -> EC means G_A - G_OC -> gamma: with G_A = 0, G_OC -> -1.
    assert state.orbitofrontal[0] == pytest.approx(-1.0, abs=1e-3)


def test_amygdala_never_decreases_and_everything_stays_bounded_for_60_s():
    """Closed loop on a unit double integrator per joint, persistent disturbance."""
    gains = BelbicGains.as_printed()
    n, m, steps = 3, np.array([0.7, 0.05, 0.02]), 60_000
    rng = np.random.default_rng(7)
    q, v = np.zeros(n), np.zeros(n)
    state = belbic_initial_state(n, gains)
    gain = np.array([3.0, 1.5, 1.0])
    prev_ga = state.amygdala.copy()
    g_oc_extreme = 0.0
    for k in range(steps):
        t = k * H
        qd, vd, ad = np.sin(t) * np.ones(n), np.cos(t) * np.ones(n), -np.sin(t) * np.ones(n)
        e, edot = qd - q, vd - v
        s = sliding_surface(e, edot, 5.0)
        out = belbic_step(state, s, gain, gains, H)
        state = out.state
        assert np.all(state.amygdala >= prev_ga)
        prev_ga = state.amygdala
        g_oc_extreme = max(g_oc_extreme, np.abs(state.orbitofrontal).max())
        u = equivalent_control(np.diag(m), np.zeros(n), ad, edot, 5.0) + out.u_p
        d = 0.5 * np.sin(3 * t) + 0.2 + 0.05 * rng.normal(size=n)
        v = np.clip(v + H * (u - d) / m, -50, 50)  # a bounded plant: weights must not care
        q = q + H * v
    packed = state.pack()
    assert np.all(np.isfinite(packed))
    assert np.all(state.amygdala <= gains.weight_bound)
    assert g_oc_extreme <= gains.weight_bound
    assert np.all(np.abs(state.integral) <= 1.0)
    assert np.any(state.amygdala > 0.0)  # it learned something


def test_period_scaling_keeps_the_continuous_time_limit():
    """The same s(t) sampled at 1 ms and 0.5 ms gives (nearly) the same learning."""
    gains = BelbicGains.as_printed(mu=5.0, initial_amygdala_weight=0.5)
    finals = []
    for h in (1e-3, 5e-4):
        state = belbic_initial_state(1, gains)
        for k in range(int(round(2.0 / h)) + 1):
            state = belbic_step(state, np.array([3.0 * np.sin(2.0 * k * h)]), 2.0, gains, h).state
        finals.append(np.concatenate([state.amygdala, state.orbitofrontal, state.integral]))
    np.testing.assert_allclose(finals[0], finals[1], rtol=0.02, atol=1e-6)
    assert abs(finals[0][2]) > 1e-4  # the integral moved: the comparison is not 0 == 0


def test_integral_increment_has_the_sign_of_the_net_weight_not_of_s():
    """The structural reason the printed law cannot act as a reaching law (docs)."""
    state = BelbicState(np.array([0.8, 0.8]), np.array([0.3, 0.3]), np.zeros(2),
                        np.zeros(2), np.ones(2))
    out = belbic_step(state, np.array([0.4, -0.4]), 1.0, GAINS, H)  # s rising / falling
    assert np.all(out.state.integral > 0.0)
    np.testing.assert_allclose(out.state.integral[0], out.state.integral[1])


def test_integrand_readings_one_tick_by_hand():
    """The same tick as test_belbic_one_step_by_hand under eq. 68 as printed and under "mo"."""
    state = BelbicState(amygdala=np.array([0.5, 0.5]), orbitofrontal=np.array([0.2, 0.2]),
                        integral=np.array([0.1, 0.0]), s_prev=np.array([1.0, 0.0]),
                        primed=np.ones(2))
    s = np.array([1.4, -0.5])
    printed = belbic_step(state, s, 3.0, GAINS, H)
    mo = belbic_step(state, s, 3.0, dataclasses.replace(GAINS, integrand="mo"), H)
    # SI = (0.8, -1), MO = (0.24, -0.3): "si_mo" adds SI MO h, "mo" adds MO h
    np.testing.assert_allclose(printed.state.integral, [0.100192, 3e-4])
    np.testing.assert_allclose(mo.state.integral, [0.10024, -3e-4])
    np.testing.assert_allclose(mo.u_p, [0.30072, -9e-4])
    for a, b in zip(printed.state[:2], mo.state[:2]):  # learning does not see the integrand
        np.testing.assert_array_equal(a, b)
    # s_{-1} = 0: the very first tick already senses s_0 (SI = mu s_0)
    first = belbic_step(belbic_initial_state(2, dataclasses.replace(
        GAINS, integrand="mo", initial_previous_s="zero", initial_amygdala_weight=0.5)),
        s, 3.0, dataclasses.replace(GAINS, integrand="mo"), H)
    np.testing.assert_allclose(first.sensory_input, [2.8, -1.0])
    np.testing.assert_allclose(first.state.integral, [1.4e-3, -0.5e-3])  # G_A SI h


def _learn_then_sweep(integrand):
    """Learn on s = 0.5 sin(4 pi t) for 2 s, then move s 0 -> +0.5 -> -0.5 from a zero
    integral; return the learned weights and (s, u_p) of the sweep."""
    gains = BelbicGains.as_printed(mu=100.0, gamma=1.0, delta=0.0, amygdala_rate=0.05,
                        orbitofrontal_rate=0.1, integrand=integrand)
    state = belbic_initial_state(1, gains)
    for k in range(2000):
        state = belbic_step(state, np.array([0.5 * np.sin(4 * np.pi * k * H)]), 2.0, gains,
                            H).state
    learned = state
    state = state._replace(integral=np.zeros(1), s_prev=np.zeros(1))
    path = np.concatenate([np.linspace(0, 0.5, 201)[1:], np.linspace(0.5, -0.5, 401)[1:]])
    u_p = []
    for s in path:
        out = belbic_step(state, np.array([s]), 2.0, gains, H)
        state = out.state
        u_p.append(out.u_p[0])
    return learned, path, np.array(u_p)


def test_mo_follows_the_sign_of_s_after_learning_and_printed_eq68_does_not():
    learned_mo, s, u_mo = _learn_then_sweep("mo")
    learned_printed, _, u_printed = _learn_then_sweep("si_mo")
    for a, b in zip(learned_mo[:2], learned_printed[:2]):
        np.testing.assert_allclose(a, b)  # same learning (delta = 0): only the integrand differs
    net = learned_mo.amygdala - learned_mo.orbitofrontal
    assert net[0] == pytest.approx(1.0, abs=0.05)  # learned MO = EC = gamma SI
    far = np.abs(s) > 0.05
    assert np.all(np.sign(u_mo[far]) == np.sign(s[far]))
    # eq. 68 as printed: the integrand (G_A - G_OC) SI^2 >= 0, u_p never turns negative
    assert np.all(u_printed >= 0.0)
    assert np.all(u_printed[s < -0.05] > 0.0)  # the wrong sign on the whole negative half


def test_mo_integral_is_anchored_where_s_started_or_last_clipped():
    """With fixed weights the "mo" integral telescopes to G mu h_ref (s - s_anchor), clipped:
    a boundary layer that does not know where s = 0 is (docs/controllers.md)."""
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(scale=0.01, size=300)) + 0.2
    for start, anchor in (("first", path[0]), ("zero", 0.0)):
        gains = BelbicGains.as_printed(mu=2.0, amygdala_rate=0.0, orbitofrontal_rate=0.0,
                            integrand="mo", initial_previous_s=start)
        state = belbic_initial_state(1, gains)._replace(amygdala=np.array([0.8]),
                                                        orbitofrontal=np.array([0.3]))
        for s in path:
            state = belbic_step(state, np.array([s]), 1.0, gains, H).state
        c = 0.5 * 2.0 * 1e-3  # (G_A - G_OC) mu h_ref
        np.testing.assert_allclose(state.integral, c * (path[-1] - anchor), atol=1e-14)
    # up to c s = 1.5 (clipped at 1) and back to s = 0: the integral is 1 - 1.5 = -0.5
    gains = BelbicGains.as_printed(mu=1000.0, amygdala_rate=0.0, orbitofrontal_rate=0.0,
                        integrand="mo", initial_previous_s="zero", initial_amygdala_weight=1.0)
    state = belbic_initial_state(1, gains)
    for s in np.concatenate([np.linspace(0, 1.5, 151), np.linspace(1.5, 0, 151)]):
        state = belbic_step(state, np.array([s]), 1.0, gains, H).state
    np.testing.assert_allclose(state.integral, -0.5, atol=1e-12)


def test_belbic_gains_reject_bad_values():
    with pytest.raises(ValueError, match="BelbicGains.mu"):
        BelbicGains(mu=0.0)
    with pytest.raises(ValueError, match="BelbicGains.delta"):
        BelbicGains(delta=-1.0)
    with pytest.raises(ValueError, match="BelbicGains.integrand"):
        BelbicGains(integrand="si")
    with pytest.raises(ValueError, match="BelbicGains.initial_previous_s"):
        BelbicGains(initial_previous_s="last")


# --------------------------------------------------------------------------- systems


@pytest.fixture(scope="module")
def nominal():
    return make_plant(ArmSpec(modules=1, end_effector=None))


def _run(system, x, xd, ad, t):
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    system.GetInputPort("estimated_state").FixValue(ctx, x)
    system.GetInputPort("desired_state").FixValue(ctx, xd)
    system.GetInputPort("desired_acceleration").FixValue(ctx, ad)
    sim.AdvanceTo(t)
    return sim, ctx


X = np.array([0.01, 0.2, -0.1, 0.0, 0.3, -0.2])
XD = np.array([0.012, 0.25, -0.05, 0.01, 0.2, 0.1])
AD = np.array([0.1, -0.5, 0.3])


def test_smc_system_matches_the_core_and_holds(nominal):
    slope, gain = 5.0, np.array([4.0, 1.5, 1.0])
    ctrl = build("smc", nominal, SwitchingGains(gain), inputs=inputs_for(3, slope=slope))
    assert not ctrl.HasDirectFeedthrough(0, 0)
    sim, ctx = _run(ctrl, X, XD, AD, 0.5 * H)
    M0, f0 = nominal_terms(make_plant(ArmSpec(modules=1, end_effector=None)), X[:3], X[3:])
    e, edot = XD[:3] - X[:3], XD[3:] - X[3:]
    want = saturate(equivalent_control(M0, f0, AD, edot, slope)
                    + gain * np.sign(sliding_surface(e, edot, slope)), [40.0, 5.0, 10.0])
    np.testing.assert_allclose(ctrl.GetOutputPort("generalized_force").Eval(ctx), want,
                               rtol=1e-12)
    # Zero-order hold: a new input changes the output only at the next tick.
    ctrl.GetInputPort("estimated_state").FixValue(ctx, np.zeros(6))
    sim.AdvanceTo(0.9 * H)
    np.testing.assert_allclose(ctrl.GetOutputPort("generalized_force").Eval(ctx), want)
    sim.AdvanceTo(1.1 * H)
    assert not np.allclose(ctrl.GetOutputPort("generalized_force").Eval(ctx), want)


def test_boundary_layer_and_saturation(nominal):
    ctrl = build("smc-boundary", nominal, SwitchingGains(np.array([4.0, 1.5, 1.0]),
                                                         np.array([0.1, 0.1, 0.1])))
    _, ctx = _run(ctrl, X, XD, AD, 0.5 * H)
    s = sliding_surface(XD[:3] - X[:3], XD[3:] - X[3:], 5.0)
    np.testing.assert_allclose(ctrl.GetOutputPort("robust_force").Eval(ctx),
                               np.array([4.0, 1.5, 1.0]) * np.clip(s / 0.1, -1, 1))
    far = np.concatenate([[0.03, 3.0, 0.7], [0.0, 0.0, 0.0]])
    big = build("smc", nominal, SwitchingGains(np.full(3, 1000.0)))
    _, ctx = _run(big, np.zeros(6), far, np.zeros(3), 0.5 * H)
    np.testing.assert_allclose(big.GetOutputPort("generalized_force").Eval(ctx), [40, 5, 10])


def test_belbic_system_matches_repeated_core_steps(nominal):
    gains = BelbicGains.as_printed(mu=50.0, initial_amygdala_weight=0.5)
    period = 2e-3
    ctrl = build("belbic-smc", nominal, SwitchingGains(np.array([4.0, 1.5, 1.0])), gains,
                 inputs_for(3, period=period))
    sim = Simulator(ctrl)
    ctx = sim.get_mutable_context()
    ctrl.GetInputPort("desired_state").FixValue(ctx, XD)
    ctrl.GetInputPort("desired_acceleration").FixValue(ctx, AD)
    state = belbic_initial_state(3, gains)
    for k in range(5):  # a different measured state every tick
        x = X * (1.0 + 0.3 * k)
        ctrl.GetInputPort("estimated_state").FixValue(ctx, x)
        sim.AdvanceTo(k * period + 0.5 * period)
        s = sliding_surface(XD[:3] - x[:3], XD[3:] - x[3:], 5.0)
        out = belbic_step(state, s, np.array([4.0, 1.5, 1.0]), gains, period)
        state = out.state
    np.testing.assert_allclose(ctrl.GetOutputPort("belbic_state").Eval(ctx), state.pack(),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ctrl.GetOutputPort("robust_force").Eval(ctx), out.u_p,
                               rtol=1e-12, atol=1e-15)
    assert np.any(out.u_p != 0.0)


def test_computed_torque_gains_place_a_triple_pole():
    kp, ki, kd = computed_torque_gains(H)
    w = DEFAULT_COMPUTED_TORQUE_BANDWIDTH
    assert (kp, ki, kd) == pytest.approx((3 * w * w, w ** 3, 3 * w))
    np.testing.assert_allclose(np.roots([1.0, kd, kp, ki]), -w, rtol=1e-4)
    # the sampling cap omega_n h <= 0.1 wins over a larger requested bandwidth
    assert computed_torque_gains(H, 500.0) == pytest.approx((3e4, 1e6, 300.0))
    assert computed_torque_gains(1e-2, 20.0) == pytest.approx((300.0, 1e3, 30.0))
    with pytest.raises(ValueError, match="bandwidth"):
        computed_torque_gains(H, 0.0)


def test_saturation_free_bandwidth_hand_case():
    # room = 12 - 3 - 1 = 8; 3 M |e| = 3; omega^2 = 8 / 3. Joint 2: bias beyond the limit.
    w = saturation_free_bandwidth([2.0, 1.0], [-3.0, 6.0], [0.5, 0.1], [12.0, 5.0], [1.0, 0.0])
    np.testing.assert_allclose(w, [np.sqrt(8.0 / 3.0), 0.0])
    kp = computed_torque_gains(H, w[0])[0]
    assert 2.0 * kp * 0.5 + 3.0 + 1.0 == pytest.approx(12.0)  # exactly at the limit


def test_clamped_integral_step_freezes_only_outward():
    z = np.array([0.1, 0.1, 0.1, 0.1])
    e = np.array([0.5, -0.5, 0.5, -0.5])
    cmd = np.array([12.0, 12.0, -12.0, 3.0])  # limit 10: out high, out high, out low, inside
    np.testing.assert_allclose(clamped_integral_step(z, e, cmd, 10.0, 0.01),
                               [0.1, 0.095, 0.105, 0.095])


def _ct_run(ct, x, xd, ad, ticks):
    sim, ctx = _run(ct, x, xd, ad, (ticks - 0.5) * H)
    return ct.GetOutputPort("generalized_force").Eval(ctx), ctx


def test_computed_torque_matches_inverse_dynamics_with_its_integral(nominal):
    kp, ki, kd = computed_torque_gains(H)
    M0, f0 = nominal_terms(nominal, X[:3], X[3:])
    e, edot = XD[:3] - X[:3], XD[3:] - X[3:]
    for anti_windup in (True, False):
        ct = build("computed-torque", nominal, (kp, ki, kd),
                   ComputedTorqueParams(anti_windup=anti_windup))
        u, _ = _ct_run(ct, X, XD, AD, 1)  # first tick: no integral yet
        np.testing.assert_allclose(u, saturate(M0 @ (AD + kp * e + kd * edot) + f0,
                                               [40.0, 5.0, 10.0]), rtol=1e-6)
    # 20 ticks of a constant, unsaturating error: the integral is 19 h e before tick 20
    x = np.concatenate([XD[:3] - [1e-4, 1e-3, 1e-3], XD[3:]])
    e = XD[:3] - x[:3]
    M0, f0 = nominal_terms(nominal, x[:3], x[3:])
    ct = build("computed-torque", nominal, (kp, ki, kd))
    u, _ = _ct_run(ct, x, XD, AD, 20)
    want = M0 @ (AD + kp * e + ki * 19 * H * e) + f0
    assert np.all(np.abs(want) < [40.0, 5.0, 10.0])
    np.testing.assert_allclose(u, want, rtol=1e-9)


def test_computed_torque_integral_does_not_wind_up_while_saturated(nominal):
    kp, ki, kd = computed_torque_gains(H)
    far = np.concatenate([[0.03, 3.0, 1.2], np.zeros(3)])  # saturates every joint at once
    ct = build("computed-torque", nominal, (kp, ki, kd))
    u, ctx = _ct_run(ct, np.zeros(6), far, np.zeros(3), 50)
    np.testing.assert_allclose(u, [40.0, 5.0, 10.0])
    integral = ct.GetSubsystemByName("integral")
    z = integral.GetMyContextFromRoot(ctx).get_discrete_state(0).value()  # group 0: z
    np.testing.assert_array_equal(z, 0.0)
    # the unguarded integral (anti_windup false) has grown by 50 ticks of e meanwhile
    raw = build("computed-torque", nominal, (kp, ki, kd), ComputedTorqueParams(anti_windup=False))
    _, ctx = _ct_run(raw, np.zeros(6), far, np.zeros(3), 50)
    zr = raw.GetSubsystemByName("integral").GetMyContextFromRoot(ctx) \
        .get_discrete_state(0).value()
    np.testing.assert_allclose(zr, far[:3] * 50 * H, rtol=1e-12)


def test_controller_argument_errors(nominal):
    with pytest.raises(ValueError, match="control_period"):
        build("smc", nominal, SwitchingGains(np.ones(3)), inputs=inputs_for(3, period=0.0))
    with pytest.raises(ValueError, match="switching_gain"):
        build("smc", nominal, SwitchingGains(np.array([1.0, 2.0])))


# --------------------------------------------------------------------------- disturbances


def test_eq78_values_and_source_sign():
    np.testing.assert_allclose(dissertation_disturbance("eq78", np.pi / 2), [2.2, 1.1, 0.6])
    src = DisturbanceSource("eq78", 3)
    ctx = src.CreateDefaultContext()
    ctx.SetTime(np.pi / 2)
    np.testing.assert_allclose(src.get_output_port().Eval(ctx), [-2.2, -1.1, -0.6])


def test_eq79_rand_is_seeded_held_per_period_and_uniform():
    t = np.array([1.0, 1.0004, 1.0012])  # the first two in one 1 ms period
    a = disturbance_profile_values("eq79", t, 7, seed=3)
    b = disturbance_profile_values("eq79", t, 7, seed=3)
    np.testing.assert_array_equal(a, b)
    r = held_rand(3, [1000, 1000, 1001])
    np.testing.assert_array_equal(r[0], r[1])
    assert not np.allclose(r[0], r[2])
    many = held_rand(5, np.arange(2000))
    assert 0.0 <= many.min() and many.max() < 1.0 and abs(many.mean() - 0.5) < 0.02
    # joints 1 and 4 carry no rand: 2 t sin 5t + 0.01
    np.testing.assert_allclose(a[:, 0], 2 * t * np.sin(5 * t) + 0.01)
    np.testing.assert_allclose(a[:, 3], a[:, 0])
    np.testing.assert_allclose(a[0, 1], 1.0 * np.sin(1.0) * held_rand(3, 1000)[1])
    src = DisturbanceSource("eq79", 7, seed=3)
    ctx = src.CreateDefaultContext()
    ctx.SetTime(1.0004)
    np.testing.assert_allclose(src.get_output_port().Eval(ctx), -a[1])


def test_disturbance_profile_errors():
    with pytest.raises(ValueError, match="eq79 is for an EMRM of 3N or 3N . 1 joints"):
        DisturbanceSource("eq79", 5)
    with pytest.raises(ValueError, match="eq78 is the single link's"):
        DisturbanceSource("eq78", 7)
    with pytest.raises(ValueError, match="one of"):
        DisturbanceSource("eq80", 3)
    np.testing.assert_array_equal(disturbance_profile_values("none", [0.0, 1.0], 4),
                                  np.zeros((2, 4)))


@pytest.mark.parametrize("modules, end_effector", [(1, False), (1, True), (3, True), (10, False)])
def test_eq79_for_n_modules_repeats_module_two_and_ends_with_the_end_effector(modules,
                                                                             end_effector):
    """Module 1's rows, module 2's rows for every further module, the end-effector's last;
    the seven-joint arm's first joints see the same draws as any longer arm."""
    n = 3 * modules + end_effector
    t = np.array([0.3, 1.0004, 2.5])
    d = disturbance_profile_values("eq79", t, n, seed=3)
    seven = disturbance_profile_values("eq79", t, 7, seed=3)
    r = held_rand(3, sample_index(t, 1e-3), n)
    np.testing.assert_array_equal(r[:, :min(n, 7)], held_rand(3, sample_index(t, 1e-3))[:, :min(n, 7)])
    np.testing.assert_allclose(d[:, :3], seven[:, :3])  # module 1
    s5, s1 = t * np.sin(5 * t), t * np.sin(t)
    for m in range(1, modules):  # module 2's row: 2 t sin 5t, r t sin t, 0.5 r t sin 5t
        j = 3 * m
        np.testing.assert_allclose(d[:, j], 2 * s5 + 0.01)
        np.testing.assert_allclose(d[:, j + 1], r[:, j + 1] * s1 + 0.01)
        np.testing.assert_allclose(d[:, j + 2], 0.5 * r[:, j + 2] * s5 + 0.01)
    if end_effector:
        np.testing.assert_allclose(d[:, -1], 0.5 * r[:, -1] * s5 + 0.01)
    src = DisturbanceSource("eq79", n, seed=3)
    ctx = src.CreateDefaultContext()
    ctx.SetTime(t[1])
    np.testing.assert_allclose(src.get_output_port().Eval(ctx), -d[1], atol=1e-15)


def test_disturbance_bound_holds_every_seed_and_is_reached():
    """The gain design's bound (eq. 79 at rand = 1) is above every seed's draws and is the
    value an always-1 draw gives."""
    t = np.arange(0.0, 2.0, 1e-3)
    bound = disturbance_bound("eq79", t, 7)
    for seed in range(5):
        assert np.all(np.abs(disturbance_profile_values("eq79", t, 7, seed)).max(0)
                      <= bound + 1e-12)
    np.testing.assert_allclose(bound[1], np.abs(t * np.sin(t)).max())  # rand 1 on joint 2
    np.testing.assert_array_equal(disturbance_bound("none", t, 4), np.zeros(4))


def test_disturbance_source_matches_the_profile_values():
    """The source memoises rand per hold period; its output must equal the plain function
    at every step, across hold boundaries and back in time."""
    from emrm_drake.systems.disturbances import DisturbanceSource, disturbance_profile_values

    src = DisturbanceSource("eq79", 7, seed=4, hold_period=0.01)
    ctx = src.CreateDefaultContext()
    for t in (0.0, 0.003, 0.0099, 0.01, 0.5, 0.2, 1.234, 0.003):
        ctx.SetTime(t)
        np.testing.assert_allclose(src.get_output_port().Eval(ctx),
                                   -disturbance_profile_values("eq79", t, 7, 4, 0.01),
                                   rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- reading 12


def test_corrected_belbic_at_fixed_weights_is_a_boundary_layer_with_the_sign_of_s():
    """SI = mu s / phi, u_p = K clip((G_A - G_OC) SI): K sat(s / phi') with phi' = phi / G."""
    gains = BelbicGains(mu=2.0, amygdala_rate=0.0, orbitofrontal_rate=0.0,
                        initial_amygdala_weight=1.25)
    phi, gain = np.array([0.1, 0.5]), np.array([3.0, 1.0])
    state = belbic_initial_state(2, gains)
    for s in np.linspace(-1.0, 1.0, 41):
        out = belbic_step(state, np.array([s, s]), gain, gains, H, phi)
        np.testing.assert_allclose(out.u_p, gain * np.clip(2.0 * 1.25 * s / phi, -1, 1))
        assert np.all(np.sign(out.u_p) == np.sign(s))


def test_corrected_belbic_narrows_its_layer_while_the_error_persists_within_bounds():
    gains = BelbicGains()  # G_A(0) = 1, |G_OC| <= 0.5, G_A <= 1.5, delta 0.1
    phi, gain = np.array([0.2]), np.array([2.0])
    state = belbic_initial_state(1, gains)
    net = [1.0]
    for k in range(3000):
        s = np.array([0.05 if k < 2000 else 0.0])  # a persistent error, then none
        state = belbic_step(state, s, gain, gains, H, phi).state
        net.append(float(state.amygdala[0] - state.orbitofrontal[0]))
    net = np.array(net)
    # it stiffens, to the fixed point MO = EC: G SI = gamma SI + delta K G SI (unclipped),
    # G = gamma / (1 - delta K) = 1.25...
    assert np.all(net >= 1.0) and net[2000] == pytest.approx(1.0 / (1.0 - 0.1 * 2.0), rel=1e-3)
    np.testing.assert_array_equal(net[2001:], net[2000])  # ...and s = 0 teaches nothing
    assert net.max() <= gains.weight_bound + gains.orbitofrontal_bound + 1e-12
    # the amygdala never unlearns and the OFC is bounded: the net weight stays positive
    for s_value in (-0.3, 0.3, -0.01):
        state = belbic_initial_state(1, gains)
        for k in range(2000):
            state = belbic_step(state, np.array([s_value * np.cos(0.01 * k)]), gain, gains, H,
                                phi).state
            assert state.amygdala[0] - state.orbitofrontal[0] >= (
                gains.initial_amygdala_weight - gains.orbitofrontal_bound - 1e-12)


def _double_integrator_steady_error(robust, steps=20_000, slope=5.0):
    """Unit-mass joint tracking sin(t) under a 0.5 + 0.3 sin(3t) disturbance; RMS |e| over
    the last quarter."""
    q = v = 0.0
    errors = []
    for k in range(steps):
        t = k * H
        e, edot = np.sin(t) - q, np.cos(t) - v
        s = sliding_surface(e, edot, slope)
        u = -np.sin(t) + slope * edot + robust(np.array([s]))[0]
        v += H * (u - 0.5 - 0.3 * np.sin(3 * t))
        q += H * v
        errors.append(e)
    return float(np.sqrt(np.mean(np.square(errors[-steps // 4:]))))


def test_corrected_belbic_tracks_where_the_printed_reading_does_not():
    gain, phi = np.array([1.2]), np.array([2 * H * 1.2])  # phi = 2 h K / m, as the builders
    state = {"c": belbic_initial_state(1, BelbicGains()),
             "p": belbic_initial_state(1, BelbicGains.as_printed())}

    def belbic(key, gains):
        def robust(s):
            out = belbic_step(state[key], s, gain, gains, H, phi)
            state[key] = out.state
            return out.u_p
        return robust

    layer = _double_integrator_steady_error(lambda s: switching_term(s, gain, phi))
    corrected = _double_integrator_steady_error(belbic("c", BelbicGains()))
    printed = _double_integrator_steady_error(belbic("p", BelbicGains.as_printed()))
    assert corrected < 1e-3 and corrected <= layer  # learning narrows the layer
    assert printed > 20 * corrected


def test_corrected_belbic_controller_needs_the_boundary_layer():
    plant = make_plant(ArmSpec(modules=1, end_effector=None))
    with pytest.raises(ValueError, match="needs boundary_layer"):
        build("belbic-smc", plant, SwitchingGains(np.ones(3)), BelbicGains())
    with pytest.raises(ValueError, match="orbitofrontal_bound"):
        BelbicGains(orbitofrontal_bound=0.0)
    with pytest.raises(ValueError, match="sensory_input"):
        BelbicGains(sensory_input="level")


# --------------------------------------------------------------------------- laws, random


def _ticks(ctrl, plant, rng, count, period=H, near=None):
    """Drive `ctrl` with new random inputs every tick; yields (x, x_d, a_d, u)."""
    sim = Simulator(ctrl)
    ctx = sim.get_mutable_context()
    for k, (x, xd, ad) in enumerate(random_states(rng, plant, count, near)):
        for name, value in (("estimated_state", x), ("desired_state", xd),
                            ("desired_acceleration", ad)):
            ctrl.GetInputPort(name).FixValue(ctx, value)
        sim.AdvanceTo((k + 0.5) * period)
        yield x, xd, ad, ctrl.GetOutputPort("generalized_force").Eval(ctx)


def test_boundary_layer_law_on_random_states(nominal):
    rng = np.random.default_rng(7)
    gains = SwitchingGains(rng.uniform(0.5, 5.0, 3), rng.uniform(0.01, 1.0, 3))
    ctrl = build("smc-boundary", nominal, gains, inputs=inputs_for(3, slope=8.0))
    limit = effort_limits_in_velocity_order(nominal)
    for x, xd, ad, u in _ticks(ctrl, nominal, rng, 20):
        M0, f0 = nominal_terms(nominal, x[:3], x[3:])
        e, edot = xd[:3] - x[:3], xd[3:] - x[3:]
        want, _ = get_controller("smc-boundary").law(
            sliding_surface(e, edot, 8.0), equivalent_control(M0, f0, ad, edot, 8.0), gains,
            limit)
        np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("gains", [BelbicGains(), BelbicGains.as_printed(mu=30.0)],
                         ids=["corrected", "printed"])
def test_belbic_law_over_ticks_of_random_states(nominal, gains):
    rng = np.random.default_rng(11)
    switching = SwitchingGains(rng.uniform(0.5, 5.0, 3), rng.uniform(0.05, 1.0, 3))
    ctrl = build("belbic-smc", nominal, switching, gains, inputs_for(3, slope=6.0))
    plugin, limit = get_controller("belbic-smc"), effort_limits_in_velocity_order(nominal)
    state, learned = belbic_initial_state(3, gains), False
    for x, xd, ad, u in _ticks(ctrl, nominal, rng, 30):
        M0, f0 = nominal_terms(nominal, x[:3], x[3:])
        e, edot = xd[:3] - x[:3], xd[3:] - x[3:]
        want, out = plugin.law(state, sliding_surface(e, edot, 6.0),
                               equivalent_control(M0, f0, ad, edot, 6.0), switching, gains, H,
                               limit)
        learned |= not np.allclose(out.state.amygdala, state.amygdala)
        state = out.state
        np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)
    assert learned  # the weights moved: the state path was exercised


@pytest.mark.parametrize("anti_windup", [True, False])
def test_computed_torque_law_over_ticks_of_random_states(nominal, anti_windup):
    rng = np.random.default_rng(5)
    gains = computed_torque_gains(H, 30.0)
    params = ComputedTorqueParams(30.0, anti_windup)
    ctrl = build("computed-torque", nominal, gains, params)
    plugin, limit = get_controller("computed-torque"), effort_limits_in_velocity_order(nominal)
    z, saturated = np.zeros(3), 0
    for x, xd, ad, u in _ticks(ctrl, nominal, rng, 30, near=1e-3):
        M0, f0 = nominal_terms(nominal, x[:3], x[3:])
        want, z = plugin.law(z, xd[:3] - x[:3], xd[3:] - x[3:], ad, M0, f0, gains, params, H,
                             limit)
        saturated += int(np.any(np.abs(want) >= limit))
        np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)
    assert 0 < saturated < 30  # both sides of the anti-windup rule were met

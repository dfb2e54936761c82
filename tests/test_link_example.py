"""The single-link benchmark: wiring, shared conditions, outputs, CLI (short runs)."""

import json

import numpy as np
import pytest

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from emrm_drake.cli import main
from emrm_drake.experiments.link_example import (CONTROLLERS, LinkExampleConfig, LinkSetup,
                                     reference_parameters, reference_values, run_link_example,
                                     simulate_controller)
from emrm_drake.arm.plant import add_plant_and_scene_graph
from emrm_drake.systems.controllers import DEFAULT_COMPUTED_TORQUE_BANDWIDTH, BelbicGains
from emrm_drake.systems.disturbances import DisturbanceSource
from emrm_drake.arm.spec import ArmSpec

SHORT = LinkExampleConfig(duration=1.0)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("link")
    return out, run_link_example(out, SHORT)


def test_reference_reverses_at_the_seed_times():
    spec = ArmSpec(modules=1, end_effector=None)
    c, a = reference_parameters(spec, 2.5)
    chain = spec.chain()
    assert np.all(c - a >= chain.lower_limits) and np.all(c + a <= chain.upper_limits)
    _, v, _ = reference_values(np.array([1.25, 2.5, 3.75, 5.0, 6.25]), c, a, 2.5)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    _, v, _ = reference_values(np.linspace(0, 7.5, 751), c, a, 2.5)
    assert np.all(np.abs(v) <= chain.velocity_limits)


def test_outputs_written_and_complete(report):
    out, rep = report
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == set(CONTROLLERS)
    for m in data["controllers"].values():
        for key in ("rms_joint_error_rad", "max_joint_error_rad", "steady_rms_joint_error_rad",
                    "control_effort", "chattering_tv_per_s", "hf_power_fraction"):
            assert np.isfinite(m[key]) and len(m[f"{key}_per_joint"]) == 3
    assert "does not hold" in (out / "summary.md").read_text() or \
        "holds" in (out / "summary.md").read_text()
    for name in data["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))


def test_every_controller_sees_the_same_plant_reference_and_start(report):
    _, rep = report
    results = rep["results"]
    ref = results["smc"]
    for r in results.values():
        np.testing.assert_array_equal(r["q_d"], ref["q_d"])
        np.testing.assert_allclose(r["q"][0], ref["q"][0])
    c, a = reference_parameters(ArmSpec(modules=1, end_effector=None), 2.5)
    np.testing.assert_allclose(ref["q_d"], reference_values(ref["t"], c, a, 2.5)[0], atol=1e-12)
    assert rep["true_spec"] != rep["spec"]


def test_tracking_and_chattering_on_the_geared_link(report):
    """With the motors' reflected inertia every joint is within a switching law's reach."""
    _, rep = report
    m = rep["controllers"]
    amplitude = np.asarray(rep["reference_amplitude"])
    band = np.asarray(rep["quasi_sliding_band"])
    assert np.all(band < 0.2 * amplitude)  # K h / (M alpha): no longer hundreds of degrees
    for name in ("smc", "computed_torque"):  # last third of 1 s: within 5 % of A
        assert np.all(np.asarray(m[name]["steady_rms_joint_error_rad_per_joint"])
                      < 0.05 * amplitude), name
    # sign SMC chatters: most of its power is above the cutoff; the boundary layer's is not
    assert min(m["smc"]["hf_power_fraction_per_joint"]) > 0.5
    assert max(m["boundary_layer"]["hf_power_fraction_per_joint"]) < 0.05
    for name in CONTROLLERS:  # identical saturation for every controller
        u = rep["results"][name]["u"]
        assert np.all(np.abs(u) <= np.array([40.0, 5.0, 10.0]) + 1e-9)


def test_computed_torque_default_bandwidth_does_not_saturate_at_the_start(report):
    _, rep = report
    w = DEFAULT_COMPUTED_TORQUE_BANDWIDTH
    assert np.all(np.asarray(rep["computed_torque_saturation_free_bandwidth"]) > w)
    u = rep["results"]["computed_torque"]["u"]
    assert np.all(np.abs(u).max(axis=0) < np.array([40.0, 5.0, 10.0]))  # never at the limit


def test_anti_windup_prevents_the_100_rad_s_wind_up():
    """Drake's integral alone winds up on the 5 N m axial joint at 0.1 / h; ours does not."""
    peaks = {}
    for anti_windup in (False, True):
        setup = LinkSetup.create(LinkExampleConfig(duration=0.6, computed_torque_bandwidth=100.0,
                                                   computed_torque_anti_windup=anti_windup))
        r = simulate_controller("computed_torque", setup)
        peaks[anti_windup] = np.abs(r["q_d"] - r["q"]).max(axis=0)
        assert np.any(np.abs(r["u"]) >= np.array([40.0, 5.0, 10.0]) - 1e-9)  # both saturate
    assert peaks[False][1] > 1.0  # rad: the axial joint runs away
    assert np.all(peaks[True] <= setup.amplitude * (1 + 1e-6))  # never beyond the start error


def test_disturbance_pushes_against_the_controller():
    """Eq. 52: M qdd + ... + tau_d = u, so a positive T_d1 accelerates the slider down."""
    spec = ArmSpec(modules=1, end_effector=None)
    speeds = []
    for profile in ("none", "eq78"):
        b = DiagramBuilder()
        plant, _, _ = add_plant_and_scene_graph(b, spec)
        plant.Finalize()
        zero = b.AddSystem(ConstantVectorSource(np.zeros(3)))
        b.Connect(zero.get_output_port(), plant.get_actuation_input_port())
        d = b.AddSystem(DisturbanceSource(profile, 3))
        b.Connect(d.get_output_port(), plant.get_applied_generalized_force_input_port())
        diagram = b.Build()
        sim = Simulator(diagram)
        ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
        plant.SetPositions(ctx, [0.015, 0.0, 0.0])
        sim.AdvanceTo(0.01)
        speeds.append(plant.GetVelocities(ctx)[0])
    # the slider carries the moving bodies and the ball screw's reflected inertia
    mass = sum(b.mass for b in spec.chain().bodies[1:]) + spec.chain().reflected_inertias[0]
    # extra speed after 10 ms: about -(0.2 + 2 sin t) / m * t
    assert speeds[1] - speeds[0] == pytest.approx(-0.2 / mass * 0.01, rel=0.2)


def test_period_is_configurable():
    setup = LinkSetup.create(LinkExampleConfig(duration=0.05, control_period=2e-3,
                                               plant_time_step=1e-3))
    r = simulate_controller("smc", setup)
    np.testing.assert_allclose(np.diff(r["t"]), 2e-3)  # logged once per control period
    assert np.all(np.diff(r["u"][:, 0]) != 0.0)  # sign SMC switches every tick


def test_cli(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["link-example", "--out", str(out), "--duration", "0.2",
                 "--controllers", "smc,computed_torque", "--ct-bandwidth", "30",
                 "--belbic-integrand", "mo", "--belbic-initial-previous-s", "zero"]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == {"smc", "computed_torque"}
    assert data["computed_torque_gains_kp_ki_kd"] == pytest.approx([2700.0, 27000.0, 90.0])
    assert data["config"]["belbic"]["integrand"] == "mo"
    assert data["config"]["belbic"]["initial_previous_s"] == "zero"
    assert main(["link-example", "--out", str(out), "--belbic-integrand", "x"]) == 2
    assert main(["link-example", "--out", str(out), "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert main(["link-example", "--out", str(out), "--controllers", "pid"]) == 2


def test_the_same_builder_runs_the_seven_dof_arm_with_eq79():
    """The case study's configuration (eq. 79, slope 10) through the same code path."""
    config = LinkExampleConfig(duration=0.05, disturbance="eq79", slope=10.0,
                               uncertainty=0.05)
    setup = LinkSetup.create(config, spec=ArmSpec())
    assert setup.gains.shape == (7,) and np.all(setup.gains > 0)
    for name in CONTROLLERS:
        r = simulate_controller(name, setup)
        assert r["q"].shape == (51, 7) and np.all(np.isfinite(r["u"]))


def test_per_joint_belbic_parameters_reach_the_json(tmp_path):
    mu = np.array([1e4, 600.0, 600.0])
    config = LinkExampleConfig(duration=0.05, belbic=BelbicGains.as_printed(mu=mu, integrand="mo"))
    run_link_example(tmp_path, config, controllers=("belbic_smc",), figures=False)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["config"]["belbic"]["mu"] == mu.tolist()
    assert "mu (10000, 600, 600)" in (tmp_path / "summary.md").read_text()

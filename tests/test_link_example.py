"""The single-link benchmark: wiring, shared conditions, outputs, CLI (short runs)."""

import json

import numpy as np
import pytest

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from emrm_drake.arm.plant import add_plant_and_scene_graph
from emrm_drake.arm.spec import ArmSpec
from emrm_drake.cli import main
from emrm_drake.experiments.link_example import run_link_example, simulate_controller
from emrm_drake.experiments.scenario import JointSine, load_scenario, scenario_path
from emrm_drake.systems.controllers import controller_names
from emrm_drake.systems.controllers.belbic_smc import BelbicGains
from emrm_drake.systems.disturbances import DisturbanceSource

LINK = scenario_path("link_example")
SHORT = load_scenario(LINK, duration=1.0)
EFFORT = np.array([40.0, 5.0, 10.0])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("link")
    return out, run_link_example(out, SHORT)


def test_the_benchmark_is_the_seeds():
    s = load_scenario(LINK)
    assert (s.modules, s.end_effector, s.uncertainty, s.disturbance, s.sliding_slope,
            s.duration, s.joint_sine.period) == (1, False, 0.10, "eq78", 5.0, 7.5, 2.5)
    assert s.spec() == ArmSpec(modules=1, end_effector=None)


def test_reference_reverses_at_the_seed_times():
    spec = ArmSpec(modules=1, end_effector=None)
    ref = JointSine(2.5)
    c, a = ref.center_and_amplitude(spec)
    chain = spec.chain()
    assert np.all(c - a >= chain.lower_limits) and np.all(c + a <= chain.upper_limits)
    _, v, _ = ref.values(np.array([1.25, 2.5, 3.75, 5.0, 6.25]), c, a)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    _, v, _ = ref.values(np.linspace(0, 7.5, 751), c, a)
    assert np.all(np.abs(v) <= chain.velocity_limits)


def test_outputs_written_and_complete(report):
    out, rep = report
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == set(controller_names())
    for m in data["controllers"].values():
        for key in ("rms_joint_error", "max_joint_error", "steady_rms_joint_error"):
            assert len(m[f"{key}_per_joint"]) == 3
        for key in ("rms_error_extensions_m", "rms_error_revolutes_rad", "max_error_extensions_m",
                    "max_error_revolutes_rad", "steady_rms_error_extensions_m",
                    "steady_rms_error_revolutes_rad"):
            assert np.isfinite(m[key])
        for key in ("control_effort", "chattering_tv_per_s", "hf_power_fraction"):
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
    sine = SHORT.joint_sine
    c, a = sine.center_and_amplitude(ArmSpec(modules=1, end_effector=None))
    np.testing.assert_allclose(ref["q_d"], sine.values(ref["t"], c, a)[0], atol=1e-12)
    np.testing.assert_allclose(ref["q"][0], c, atol=1e-4)  # starts at rest at the centre
    assert rep["true_spec"] != rep["spec"]


def test_tracking_and_chattering_on_the_geared_link(report):
    """With the motors' reflected inertia every joint is within a switching law's reach."""
    _, rep = report
    m = rep["controllers"]
    amplitude = np.asarray(rep["reference_amplitude"])
    band = np.asarray(rep["quasi_sliding_band"])
    assert np.all(band < 0.2 * amplitude)  # K h / (M alpha): no longer hundreds of degrees
    for name in ("smc", "computed-torque"):  # last third of 1 s: within 5 % of A
        assert np.all(np.asarray(m[name]["steady_rms_joint_error_per_joint"])
                      < 0.05 * amplitude), name
    # sign SMC chatters: most of its power is above the cutoff; the boundary layer's is not
    assert min(m["smc"]["hf_power_fraction_per_joint"]) > 0.5
    assert max(m["smc-boundary"]["hf_power_fraction_per_joint"]) < 0.05
    for name in controller_names():  # identical saturation for every controller
        u = rep["results"][name]["tau"]
        assert np.all(np.abs(u) <= EFFORT + 1e-9)


def test_gains_come_from_bounds_known_before_the_run(report):
    """K = 1.5 (D + 0.1 F): D is eq. 78's peak |T_d| over the run (A sin t + c, rising over
    the 1 s run), F the nominal force along the reference; neither depends on the seed."""
    _, rep = report
    D = np.asarray(rep["disturbance_bound"])
    np.testing.assert_allclose(D, np.array([2.0, 1.0, 0.5]) * np.sin(1.0) + [0.2, 0.1, 0.1])
    K = 1.5 * (D + 0.1 * np.asarray(rep["nominal_force_bound"]))
    np.testing.assert_allclose(rep["switching_gain"], K)
    from emrm_drake.experiments.case_study import build_case_study

    other = build_case_study(load_scenario(LINK, duration=1.0, seed=7))
    np.testing.assert_array_equal(other.design.switching_gain, K)


def test_computed_torque_default_bandwidth_does_not_saturate_at_the_start(report):
    _, rep = report
    w = SHORT.control.computed_torque.bandwidth
    assert np.all(np.asarray(rep["computed_torque_saturation_free_bandwidth"]) > w)
    u = rep["results"]["computed-torque"]["tau"]
    assert np.all(np.abs(u).max(axis=0) < EFFORT)  # never at the limit


def test_anti_windup_prevents_the_100_rad_s_wind_up():
    """Drake's integral alone winds up on the 5 N m axial joint at 0.1 / h; ours does not."""
    peaks = {}
    for anti_windup in (False, True):
        s = load_scenario(LINK, duration=0.6, **{
            "control.computed_torque.bandwidth": 100.0,
            "control.computed_torque.anti_windup": anti_windup})
        case, _, r = simulate_controller(s, "computed-torque")
        peaks[anti_windup] = np.abs(r["q_d"] - r["q"]).max(axis=0)
        assert np.any(np.abs(r["tau"]) >= EFFORT - 1e-9)  # both saturate
    assert peaks[False][1] > 1.0  # rad: the axial joint runs away
    assert np.all(peaks[True] <= case.reference["amplitude"] * (1 + 1e-6))  # never beyond A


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
    s = load_scenario(LINK, duration=0.05, time_step=1e-3, **{"control.period": 2e-3})
    _, _, r = simulate_controller(s, "smc")
    np.testing.assert_allclose(np.diff(r["t"]), 2e-3)  # logged once per control period
    assert np.all(np.diff(r["tau"][:, 0]) != 0.0)  # sign SMC switches every tick


def test_cli(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["link-example", "--out", str(out), "--duration", "0.2",
                 "--controllers", "smc,computed-torque",
                 "--set", "control.computed_torque.bandwidth=30",
                 "--set", "control.belbic_smc.integrand=mo",
                 "--set", "control.belbic_smc.initial_previous_s=zero"]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == {"smc", "computed-torque"}
    assert "kp, ki, kd = 2700, 2.7e+04, 90" in data["designs"]["computed-torque"]
    assert data["scenario"]["control"]["belbic_smc"]["integrand"] == "mo"
    assert data["scenario"]["control"]["belbic_smc"]["initial_previous_s"] == "zero"
    assert main(["link-example", "--out", str(out), "--set",
                 "control.belbic_smc.integrand=x"]) == 2
    assert "control.belbic_smc.integrand must be" in capsys.readouterr().err
    assert main(["link-example", "--out", str(out), "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert main(["link-example", "--out", str(out), "--controllers", "pid"]) == 2
    assert main(["link-example", "case_study", "--out", str(out)]) == 2
    assert "joint_sine must be set" in capsys.readouterr().err
    assert main(["link-example", "--out", str(out), "--scenario", "case_study"]) == 2
    err = capsys.readouterr().err  # the old spelling still works, and says so
    assert "--scenario is deprecated, use the positional SCENARIO" in err
    assert "joint_sine must be set" in err


def test_the_printed_reading_from_the_cli_is_as_printed(tmp_path):
    out = tmp_path / "run"
    assert main(["link-example", "--out", str(out), "--duration", "0.05",
                 "--controllers", "belbic-smc", "--include", "belbic_as_printed"]) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert BelbicGains(**data["scenario"]["control"]["belbic_smc"]) == BelbicGains.as_printed()
    assert "as printed" in data["designs"]["belbic-smc"]


def test_the_same_builder_runs_the_seven_dof_arm_with_eq79():
    """The case study's configuration (eq. 79, slope 10) through the same code path."""
    s = load_scenario(LINK, duration=0.05, modules=2, end_effector=True, disturbance="eq79",
                      sliding_slope=10.0, uncertainty=0.05)
    for name in controller_names():
        case, _, r = simulate_controller(s, name)
        assert case.design.switching_gain.shape == (7,)
        assert np.all(case.design.switching_gain > 0)
        assert r["q"].shape == (51, 7) and np.all(np.isfinite(r["tau"]))


def test_per_joint_belbic_parameters_reach_the_json(tmp_path):
    mu = np.array([1e4, 600.0, 600.0])
    s = load_scenario(LINK, duration=0.05)
    s.control.belbic_smc = BelbicGains.as_printed(mu=mu, integrand="mo")
    run_link_example(tmp_path, s, controllers=("belbic-smc",), figures=False)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["scenario"]["control"]["belbic_smc"]["mu"] == mu.tolist()
    assert "mu (10000, 600, 600)" in (tmp_path / "summary.md").read_text()


def test_the_default_folder_is_not_simulates(tmp_path, monkeypatch):
    """`emrm simulate link_example` writes runs/link_example; the benchmark must not replace
    it."""
    monkeypatch.chdir(tmp_path)
    assert main(["link-example", "--duration", "0.05", "--controllers", "smc"]) == 0
    assert (tmp_path / "runs" / "link_example-link-example" / "metrics.json").exists()
    assert not (tmp_path / "runs" / "link_example").exists()

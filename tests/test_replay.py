import json
import os
import shutil
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from emrm_drake import ArmSpec
from emrm_drake.experiments.joint_sweep import (build_sweep_diagram, joint_sweep,
                                               run_joint_sweep_demo, sweep_scenario)
from emrm_drake.runtime.files import write_text
from emrm_drake.runtime.replay import embedded_commands, make_meshcat, record_replay

from conftest import listening_addresses


def test_two_meshcats_do_not_collide():
    a, b = make_meshcat(), make_meshcat()
    assert a.port() != b.port()
    assert a.web_url().startswith("http://127.0.0.1:")
    assert listening_addresses(a.port()) == {"127.0.0.1"}  # loopback only


def test_sweep_covers_every_range_within_velocity_limits():
    spec = ArmSpec()
    traj = joint_sweep(spec)
    chain = spec.chain()
    ts = np.linspace(traj.start_time(), traj.end_time(), 4001)
    q = np.array([traj.value(t).ravel() for t in ts])
    v = np.array([traj.EvalDerivative(t, 1).ravel() for t in ts])
    span = chain.upper_limits - chain.lower_limits
    assert np.all(q.max(0) - q.min(0) >= 0.97 * span)
    assert np.all(q <= chain.upper_limits) and np.all(q >= chain.lower_limits)
    assert np.all(np.abs(v) <= chain.velocity_limits * (1 + 1e-9))
    assert np.abs(v).max(0)[1] >= 0.99 * chain.velocity_limits[1]  # the pacing joint


def test_replay_is_self_contained_and_complete(tmp_path):
    spec = ArmSpec()
    out = tmp_path / "demo"
    replay = run_joint_sweep_demo(2, out)
    html = replay.read_text()
    assert replay == out / "replay.html"
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert "src=\"http" not in html  # no external scripts: works offline
    commands = embedded_commands(html)
    blob = b"".join(commands)
    for body in ArmSpec().chain().bodies:  # every body's geometry is inlined
        assert f"emrm/{body.name}".encode() in blob, body.name
    assert any(c.find(b"set_animation") >= 0 for c in commands)
    assert b"/paths/ee_tip_planned" in blob
    assert any(c.find(b"set_target") >= 0 for c in commands)  # the camera looks at the arm
    metrics = json.loads((out / "demo.json").read_text())
    assert all(metrics["reached_upper_limit"]) and all(metrics["reached_lower_limit"])
    assert max(metrics["max_abs_tracking_error"]) < 1e-3
    assert not list(out.glob("*.tmp"))


def test_failed_run_leaves_no_replay(tmp_path):
    spec = ArmSpec()
    meshcat = make_meshcat()
    diagram, visualizer, *_ = build_sweep_diagram(sweep_scenario(2), meshcat, joint_sweep(spec))
    simulator = Simulator(diagram)
    simulator.Initialize()

    def boom(t):
        raise RuntimeError("simulated failure")

    with pytest.raises(RuntimeError, match="simulated failure"):
        record_replay(simulator, visualizer, meshcat, 0.2, tmp_path / "replay.html",
                      on_chunk=boom)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    path = tmp_path / "x.json"
    write_text(path, "old")

    class Boom:
        def __str__(self):
            raise RuntimeError("no")

    with pytest.raises(RuntimeError):
        from emrm_drake.runtime.files import atomic_path
        with atomic_path(path) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("no")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


needs_chromium = pytest.mark.skipif(
    shutil.which("chromium") is None,
    reason="headless Chromium not installed (apt-get install chromium)")


@needs_chromium
def test_replay_renders_the_arm_in_chromium(tmp_path):
    from matplotlib.image import imread

    from emrm_drake.runtime.replay import screenshot

    replay = run_joint_sweep_demo(2, tmp_path / "sweep")
    png = screenshot(replay, tmp_path / "shot.png")
    rgb = imread(png)[..., :3]
    # The knuckles are orange (0.9, 0.5, 0.1) and the tubes light grey: both must show.
    orange = (rgb[..., 0] > 0.7) & (rgb[..., 1] > 0.3) & (rgb[..., 1] < 0.65) & (rgb[..., 2] < 0.3)
    assert orange.sum() > 30, "no knuckle pixels: the arm is not in view"


@needs_chromium
def test_the_case_study_replay_frames_the_paths_and_the_goal(tmp_path):
    """At load, the planned (green) and end-effector (red) paths and the goal span a good
    part of the 1280 x 800 frame; the page is titled; the world axes are hidden."""
    from matplotlib.image import imread

    from emrm_drake import load_scenario, run_scenario, scenario_path
    from emrm_drake.runtime.replay import screenshot

    out = tmp_path / "run"
    run_scenario(load_scenario(scenario_path("case_study"), duration=3.0), out, plots=False)
    html = (out / "replay.html").read_text()
    assert "<title>case_study: belbic-smc, seed 1</title>" in html
    rgb = imread(screenshot(out / "replay.html", tmp_path / "shot.png"))[..., :3]
    height, width = rgb.shape[:2]
    red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.25) & (rgb[..., 2] < 0.25)
    green = (rgb[..., 1] > 0.45) & (rgb[..., 0] < 0.3) & (rgb[..., 2] < 0.3)
    assert red.sum() > 300 and green.sum() > 200, (red.sum(), green.sum())
    ys, xs = np.nonzero(red | green)
    assert xs.max() - xs.min() > 0.2 * width and ys.max() - ys.min() > 0.2 * height
    blob = b"".join(embedded_commands(html))
    assert b"/goal/surface" in blob and b"/goal/marker" in blob and b"/Axes" in blob


def test_a_hung_browser_is_stopped_within_the_budget(tmp_path, monkeypatch):
    """The screenshot helper never hangs: a browser that does not finish is killed."""
    from emrm_drake.runtime import replay

    fake = tmp_path / "chromium"
    fake.write_text("#!/bin/sh\nsleep 30\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}:{os.environ['PATH']}")
    monkeypatch.setattr(replay, "SCREENSHOT_TIME_LIMIT", 1.0)
    start = time.monotonic()
    with pytest.raises(TimeoutError, match="more than 1 s"):
        replay.screenshot(tmp_path / "x.html", tmp_path / "x.png")
    assert time.monotonic() - start < 10


def test_a_recording_meshcat_logs_nothing_a_live_one_says_where(caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="drake"):
        make_meshcat()
        assert not [r for r in caplog.records if "Meshcat listening" in r.getMessage()]
        live = make_meshcat(quiet=False)
        assert any(live.web_url() in r.getMessage() for r in caplog.records)


def test_the_slider_readout_is_the_arm_s_kinematics_and_clearance():
    """Drive by hand: the readout at a configuration is the POE tip pose and the scaled
    Jacobian's measures, and the nearest-obstacle distance falls as the arm bends to it."""
    from emrm_drake import forward_kinematics, load_scenario, scenario_path
    from emrm_drake.analysis.manipulability import measures
    from emrm_drake.experiments.teleop import build_slider_diagram, readout_text

    s = load_scenario(scenario_path("case_study"))
    seen = []
    diagram, sliders, readout = build_slider_diagram(s, make_meshcat(), seen.append)
    context = diagram.CreateDefaultContext()
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    distances = []
    for bend in (0.0, 0.04, 0.08):
        q = np.array([0.0, 0.9, bend, 0.0, 0.0, 0.0, 0.0])  # bend module 1 toward the rock
        plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q)
        diagram.ForcedPublish(context)
        r = seen[-1]
        np.testing.assert_allclose(r["ee_position_m"], forward_kinematics(s.spec(), q)[:3, 3],
                                   atol=1e-12)
        assert r["yoshikawa"] == pytest.approx(float(measures(s.spec(), q)["yoshikawa"]))
        distances.append(r["nearest_obstacle_m"])
    assert seen[0]["yoshikawa"] == pytest.approx(0.0, abs=1e-12)  # straight: singular
    assert distances[0] > distances[1] > distances[2]
    assert "nearest obstacle" in readout_text(seen[-1])
    assert sliders.Run(diagram, timeout=0.1).shape == (7,)

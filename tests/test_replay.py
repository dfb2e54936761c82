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
def test_the_case_study_replay_frames_the_whole_arm_the_paths_and_the_goal(tmp_path):
    """At load, the camera has the whole arm in view, from its base at z = 0 to the tip,
    with the goal and the paths, clear of the caption at the top; the planned (green) and
    end-effector (red) paths span a good part of the 1280 x 800 frame; a readout shows the
    simulated time as the animation plays; the page is titled; the world axes are hidden."""
    import re

    from matplotlib.image import imread

    from emrm_drake import load_scenario, run_scenario, scenario_path
    from emrm_drake.experiments.case_study import REPLAY_CAPTION_SHARE, arm_extent
    from emrm_drake.runtime.replay import (CAMERA_FOV_DEG, rendered_dom, replay_camera,
                                           screenshot, view_extent)

    s = load_scenario(scenario_path("case_study"), duration=3.0)
    out = tmp_path / "run"
    run_scenario(s, out, plots=False)
    html = (out / "replay.html").read_text()
    assert "<title>case_study: belbic-smc, seed 1</title>" in html
    camera, target = replay_camera(html)
    log = np.load(out / "log.npz")
    half = np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    base = np.array([[x, y, 0.0] for x in (-0.025, 0.025) for y in (-0.025, 0.025)])
    for name, points in (("base", base), ("tip", log["ee_position"]),
                         ("goal", log["goal"][:1, 1:4]), ("arm", arm_extent(s.spec(), log["q"]))):
        view = view_extent(camera, target, points)
        assert np.all(view[:, 2] > 0), name  # in front of the camera
        assert np.all(np.abs(view[:, 0]) <= half), name  # within a square window, even
        assert np.all(view[:, 1] >= -half), name
        assert np.all(view[:, 1] <= half * (1 - 2 * REPLAY_CAPTION_SHARE)), name
    assert view_extent(camera, target, base)[:, 1].max() < -0.5 * half  # low in the view
    for wait_ms in (4000, 12000):  # a loaded machine may not have drawn the page in 4 s
        rgb = imread(screenshot(out / "replay.html", tmp_path / "shot.png",
                                wait_ms=wait_ms))[..., :3]
        height, width = rgb.shape[:2]
        red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.25) & (rgb[..., 2] < 0.25)
        green = (rgb[..., 1] > 0.45) & (rgb[..., 0] < 0.3) & (rgb[..., 2] < 0.3)
        if red.sum() > 300 and green.sum() > 200:
            break
    assert red.sum() > 300 and green.sum() > 200, (red.sum(), green.sum())
    ys, xs = np.nonzero(red | green)
    assert xs.max() - xs.min() > 0.2 * width and ys.max() - ys.min() > 0.2 * height
    blob = b"".join(embedded_commands(html))
    assert b"/goal/surface" in blob and b"/goal/marker" in blob and b"/Axes" in blob
    # 2 s of the page's (virtual) time after loading: the animation's clock has moved and
    # reads a time within the recording (how far Chromium's clock got is not pinned down)
    shown = re.findall(r'<div id="emrm-time"[^>]*>simulated time t = ([0-9.]+) s of '
                       r'([0-9.]+) s</div>', rendered_dom(out / "replay.html", virtual_ms=2000))
    assert len(shown) == 1, shown
    assert float(shown[0][1]) == pytest.approx(3.0, abs=0.02)  # the recording's length
    assert 0.0 < float(shown[0][0]) <= float(shown[0][1])


def test_frame_camera_fits_every_point_and_fills_the_window(rng):
    """Every point within the field of view less the margin and the top kept clear; the
    points touch the window's edge (no farther than needed) and are centred in it."""
    from emrm_drake.runtime.replay import CAMERA_FOV_DEG, frame_camera, view_extent

    class Camera:
        def SetCameraPose(self, camera, target):
            self.pose = (np.asarray(camera), np.asarray(target))

    half = np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    for elevation, clear, margin in ((35.0, 0.0, 1.15), (50.0, 0.15, 1.15), (65.0, 0.1, 1.3)):
        for _ in range(3):
            tall = np.column_stack([rng.normal(scale=0.03, size=(200, 2)),
                                    rng.uniform(0.0, 0.45, 200)])  # an arm
            action = rng.normal([0.03, 0.04, 0.42], 0.02, size=(100, 3))
            points = np.vstack([tall, action])
            meshcat = Camera()
            camera, target = frame_camera(meshcat, points, elevation_deg=elevation,
                                          margin=margin, clear_top=clear)
            assert all(np.array_equal(a, b) for a, b in zip(meshcat.pose, (camera, target)))
            v = view_extent(camera, target, points)
            low = np.array([-half, -half]) / margin
            high = np.array([half, half * (1 - 2 * clear)]) / margin
            assert np.all(v[:, 2] > 0)
            assert np.all(v[:, :2] >= low - 1e-9) and np.all(v[:, :2] <= high + 1e-9)
            assert np.abs(2 * (v[:, :2] - 0.5 * (low + high)) / (high - low)).max() > 0.999
            middle = 0.5 * (v[:, :2].min(axis=0) + v[:, :2].max(axis=0))
            np.testing.assert_allclose(middle, 0.5 * (low + high), atol=2e-3)
            elevation_seen = np.degrees(np.arcsin((camera - target)[2]
                                                  / np.linalg.norm(camera - target)))
            assert elevation_seen == pytest.approx(elevation)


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


def test_a_paused_replay_is_the_same_page_with_its_animation_stopped(tmp_path):
    import msgpack

    from emrm_drake.experiments.case_study import run_scenario
    from emrm_drake.experiments.scenario import load_scenario, scenario_path
    from emrm_drake.runtime.replay import embedded_commands, paused

    run_scenario(load_scenario(scenario_path("case_study"), duration=0.2), tmp_path / "run",
                 plots=False)
    page = (tmp_path / "run" / "replay.html").read_text()
    before = [msgpack.unpackb(c, raw=False, strict_map_key=False) for c in embedded_commands(page)]
    after = [msgpack.unpackb(c, raw=False, strict_map_key=False)
             for c in embedded_commands(paused(page))]
    animations = [k for k, m in enumerate(before) if m.get("type") == "set_animation"]
    assert len(animations) == 1 and before[animations[0]]["options"]["play"] is True
    assert after[animations[0]]["options"]["play"] is False
    assert [m for k, m in enumerate(after) if k not in animations] == \
        [m for k, m in enumerate(before) if k not in animations]  # nothing else changed

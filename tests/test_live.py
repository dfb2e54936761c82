"""`emrm live`, headless: the sliders and buttons driven through Meshcat's own API, the
pacing on an injected clock (no timing), the command line on loopback."""

import json
import os
import signal
import subprocess
import sys

import msgpack
import numpy as np
import pytest

from emrm_drake.experiments.live import SLIDERS, LiveSession, Pacer
from emrm_drake.experiments.scenario import load_scenario, scenario_path
from emrm_drake.runtime.replay import make_meshcat

NEW_GOAL = [0.0608, 0.0128, 0.4425, 0.19, 0.39, -0.44]  # the inspection tour's second


class FakeClock:
    """A wall clock that moves only when slept on, or by `cost` per reading."""

    def __init__(self, cost: float = 0.0):
        self.now, self.cost, self.slept = 0.0, cost, 0.0

    def __call__(self):
        self.now += self.cost
        return self.now

    def sleep(self, seconds):
        self.slept += seconds
        self.now += seconds


def click(meshcat, name):
    """A button click as the browser sends it (Meshcat's websocket message)."""
    meshcat._InjectWebsocketMessage(msgpack.packb({"type": "button", "name": name}))


def set_goal(meshcat, values):
    for (label, k, scale), v in zip(SLIDERS, values):
        meshcat.SetSliderValue(label, v * scale)


def advance_to(session, t):
    while session.context.get_time() < t - 1e-9:
        assert session.step()


@pytest.fixture
def session(tmp_path):
    clock = FakeClock()
    meshcat = make_meshcat()
    s = LiveSession(load_scenario(scenario_path("case_study")), meshcat, tmp_path / "live",
                    clock=clock, sleep=clock.sleep)
    s.clock_fake = clock
    return s


def test_the_sliders_start_at_the_goal_and_a_new_goal_is_reached_and_held(session, tmp_path):
    meshcat = session.meshcat
    assert meshcat.GetSliderValue("goal x [mm]") == 40.0
    assert meshcat.GetSliderValue("goal z [mm]") == 450.0
    assert meshcat.GetSliderValue("goal roll [deg]") == round(np.degrees(0.2))
    advance_to(session, 3.0)
    set_goal(meshcat, NEW_GOAL)
    advance_to(session, 7.0)
    errors = []
    while session.context.get_time() < 7.5 - 1e-9:
        session.step()
        errors.append(session.status()["tip_error_m"])
    assert max(errors) <= session.scenario.goal_tolerance  # held for the last 0.5 s
    goal = session.goals.GetOutputPort("goal_pose").Eval(
        session.goals.GetMyContextFromRoot(session.context))
    sliders = [meshcat.GetSliderValue(label) / 1e3 for label, _, _ in SLIDERS[:3]]
    np.testing.assert_allclose(goal.translation(), sliders)  # to the slider's 1 mm step
    np.testing.assert_allclose(sliders, NEW_GOAL[:3], atol=0.0005 + 1e-12)
    # Record writes the session so far; its metrics judge both goals
    click(meshcat, "Record")
    assert session.step()
    m = json.loads((tmp_path / "live" / "metrics.json").read_text())
    assert (tmp_path / "live" / "replay.html").is_file()
    assert [t["index"] for t in m["tasks"]] == [0, 1]
    assert m["tasks"][1]["started_s"] == pytest.approx(3.0, abs=0.06)
    assert m["tasks"][1]["final_position_error_m"] <= 0.004
    assert m["collision_steps"] == 0
    # the clock was kept: one simulated second per wall second
    assert session.clock_fake.now == pytest.approx(session.context.get_time(), abs=0.06)


def _refused_marker(meshcat):
    """Where the red refused-goal marker is drawn, None where it is hidden or absent."""
    import msgpack

    if not meshcat.HasPath("/goal_refused"):
        return None
    visible = msgpack.unpackb(meshcat._GetPackedProperty("/goal_refused", "visible"))
    if not visible["value"]:
        return None
    m = msgpack.unpackb(meshcat._GetPackedTransform("/goal_refused"))["matrix"]
    return list(np.frombuffer(m, dtype=np.float64)[12:15] if isinstance(m, bytes) else m[12:15])


def test_a_refused_goal_leaves_the_old_one_in_force(session):
    meshcat = session.meshcat
    advance_to(session, 0.5)
    before = session.goals.GetOutputPort("goal").Eval(
        session.goals.GetMyContextFromRoot(session.context)).copy()
    set_goal(meshcat, [0.016, 0.020, 0.426])  # inside the rock
    advance_to(session, 1.0)
    after = session.goals.GetOutputPort("goal").Eval(
        session.goals.GetMyContextFromRoot(session.context))
    np.testing.assert_array_equal(after, before)
    assert session.messages == ["goal (16, 20, 426) mm refused: it is inside obstacles.rock1"]
    assert session.status()["refused"] and "last goal refused" in session.readout()
    assert _refused_marker(meshcat) == pytest.approx([0.016, 0.020, 0.426])
    set_goal(meshcat, [0.05, 0.0, 0.0])  # below the base's top (the slider's lowest)
    advance_to(session, 1.2)
    assert "above the base's top" in session.messages[-1] and len(session.messages) == 2
    assert _refused_marker(meshcat) == pytest.approx([0.05, 0.0, 0.0])
    np.testing.assert_array_equal(session.goals.GetOutputPort("goal").Eval(
        session.goals.GetMyContextFromRoot(session.context)), before)
    set_goal(meshcat, [0.0, 0.0, 0.9])  # beyond the arm's reach
    advance_to(session, 1.5)
    assert "outside the arm's reach" in session.messages[-1]
    np.testing.assert_array_equal(session.goals.GetOutputPort("goal").Eval(
        session.goals.GetMyContextFromRoot(session.context)), before)


def test_reset_goes_back_to_the_start_and_stop_ends_the_loop(session):
    meshcat = session.meshcat
    set_goal(meshcat, NEW_GOAL)
    advance_to(session, 1.0)
    click(meshcat, "Reset")
    assert session.step()
    assert session.context.get_time() == pytest.approx(0.05)  # one chunk after the reset
    assert meshcat.GetSliderValue("goal x [mm]") == 40.0
    goal = session.goals.GetOutputPort("goal").Eval(session.goals.GetMyContextFromRoot(
        session.context))
    assert goal[0] == 0.0 and goal[1] == pytest.approx(0.04)
    click(meshcat, "Stop")
    assert not session.step()


def test_the_pacer_sleeps_to_real_time_and_slows_the_clock_when_it_cannot_keep_up():
    fast = FakeClock()
    pacer = Pacer(1.0, clock=fast, sleep=fast.sleep)
    for k in range(1, 41):
        pacer.wait(0.05 * k)
    # the first chunk anchors the pacing, unpaced
    assert fast.now == pytest.approx(1.95) and pacer.rate == 1.0 and pacer.note == ""
    # each chunk of 0.05 simulated seconds costs 0.1 s of wall time: half real time
    slow = FakeClock()
    pacer = Pacer(1.0, clock=slow, sleep=slow.sleep)
    for k in range(1, 200):
        slow.now += 0.1
        pacer.wait(0.05 * k)
    assert pacer.rate == pytest.approx(0.5, abs=0.02)
    assert pacer.note == f"cannot keep up: running at {pacer.rate:.2f}x real time"
    assert slow.slept < 1.0  # it does not sleep while behind
    # the machine speeds up again: the rate recovers to real time
    for k in range(200, 400):
        slow.now += 0.01
        pacer.wait(0.05 * k)
    assert pacer.rate == 1.0 and pacer.note == ""


def test_the_pacer_does_not_judge_the_first_chunk():
    """The first chunk may take seconds (the compiled cores built on an empty cache): no
    "cannot keep up", and real time from its end; a restart warms up again."""
    clock = FakeClock()
    pacer = Pacer(1.0, clock=clock, sleep=clock.sleep)
    clock.now += 11.0
    pacer.wait(0.05)
    for k in range(2, 41):
        pacer.wait(0.05 * k)
        assert pacer.note == "" and pacer.rate == 1.0
    assert clock.now == pytest.approx(11.0 + 1.95)
    pacer.restart(2.0)
    clock.now += 5.0
    pacer.wait(2.05)
    pacer.wait(2.10)
    assert pacer.note == "" and clock.now == pytest.approx(11.0 + 1.95 + 5.0 + 0.05)


def test_emrm_live_serves_on_loopback_and_stops_on_ctrl_c(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "emrm_drake", "live", "case_study", "--out",
                             str(tmp_path / "live")], stderr=subprocess.PIPE, text=True,
                            env=env, cwd=tmp_path,  # Ctrl-C works even where ours is ignored
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stderr.readline()
        assert "open http://127.0.0.1:" in line, line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "real time" in err  # the final readout line


@pytest.mark.parametrize("argv, message", [
    (["live", "nope"], "nope is neither a file nor a committed scenario"),
    (["live", "link_example"], "a joint_sine benchmark has no goal to command"),
    (["live", "case_study", "--port", "80"], "--port"),
])
def test_emrm_live_refuses_bad_arguments_in_one_line(argv, message, capsys):
    from emrm_drake.cli.main import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1

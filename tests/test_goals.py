"""The goal as an input: the closed loop's `goal_pose` port, the task sequencer and task
sequences in scenarios, their metrics, errors and replay."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from emrm_drake.experiments.case_study import (build_case_study, build_closed_loop,
                                               check_geometry, run_scenario, simulate)
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path
from emrm_drake.systems.goals import (HELD, TIMED_OUT, SequencedGoal, initial_sequence,
                                      sequence_step)

TOUR = scenario_path("inspection_tour")


def _pose(p, rpy=(0.0, 0.0, 0.0)):
    return RigidTransform(RollPitchYaw(*rpy), p).GetAsMatrix4()


# ------------------------------------------------------------------ the sequencer's core
def _tasks(timeout=None):
    return [SequencedGoal(RigidTransform([0.0, 0.0, 0.4]), 0.004, None, 0.1, timeout),
            SequencedGoal(RigidTransform([0.05, 0.0, 0.4]), 0.004, np.radians(5), 0.1, None)]


def test_a_task_is_held_for_its_hold_then_the_next_begins():
    tasks = _tasks()
    s = initial_sequence(2)
    inside, outside = _pose([0.001, 0.0, 0.4]), _pose([0.01, 0.0, 0.4])
    s = sequence_step(s, 0.00, outside, tasks)
    assert np.isnan(s[1]) and s[0] == 0
    for t in (0.01, 0.05, 0.10):  # inside from 0.01: 0.09 s held at 0.10
        s = sequence_step(s, t, inside, tasks)
        assert s[0] == 0
    s = sequence_step(s, 0.11, inside, tasks)  # 0.10 s held: the next task
    assert s[0] == 1 and s[2 + 2] == HELD and s[3] == pytest.approx(0.11)
    assert np.isnan(s[1])


def test_leaving_the_goal_restarts_the_hold_and_a_timeout_moves_on():
    tasks = _tasks(timeout=0.3)
    s = initial_sequence(2)
    inside, outside = _pose([0.001, 0.0, 0.4]), _pose([0.01, 0.0, 0.4])
    for k in range(29):  # in and out every period: never held
        s = sequence_step(s, 0.01 * k, inside if k % 2 else outside, tasks)
        assert s[0] == 0
    s = sequence_step(s, 0.30, outside, tasks)
    assert s[0] == 1 and s[2 + 2] == TIMED_OUT


def test_the_last_task_stays_and_its_orientation_counts():
    tasks = _tasks()
    s = initial_sequence(2)
    s[0], s[3] = 1, 0.0  # on the last task
    turned = _pose([0.05, 0.0, 0.4], (0.0, 0.0, np.radians(6)))
    s = sequence_step(s, 0.0, turned, tasks)
    assert np.isnan(s[1])  # position in, orientation 6 deg > 5 deg: outside
    level = _pose([0.05, 0.0, 0.4], (0.0, 0.0, np.radians(4)))
    for t in np.arange(0.0, 1.0, 0.01):
        s = sequence_step(s, t, level, tasks)
    assert s[0] == 1 and s[1] == 0.0 and s[2 + 2 + 1] == 0.0  # held, still current


# ------------------------------------------------------------------ the port
def test_the_closed_loop_exports_goal_pose_and_runs_on_a_fixed_goal():
    s = load_scenario(scenario_path("case_study"), duration=0.3)
    loop = build_closed_loop(s)
    assert loop.closed_loop.HasInputPort("goal_pose")
    assert loop.closed_loop.HasOutputPort("end_effector_pose")
    sim = Simulator(loop.closed_loop)
    goal = RigidTransform(RollPitchYaw(s.goal.rpy), s.goal.position)
    loop.closed_loop.GetInputPort("goal_pose").FixValue(sim.get_mutable_context(), goal)
    sim.AdvanceTo(0.3)
    q_fixed = loop.station.plant.GetPositions(
        loop.station.plant.GetMyContextFromRoot(sim.get_context()))
    _, arrays = simulate(build_case_study(s))  # the same goal from the task sequencer
    np.testing.assert_allclose(q_fixed, arrays["q"][-1], atol=1e-12)


def test_the_case_study_trajectory_is_pinned():
    # the trajectory of a 0.6 s case study as it was before the goal became an input
    s = load_scenario(scenario_path("case_study"), duration=0.6)
    m, a = simulate(build_case_study(s))
    pinned = {0.3: [7.593784025828063e-05, 0.12837573479198233, 0.014679516950844206,
                    6.613412654228224e-05, -0.07533515849517393, 0.08650583349698167,
                    -0.04929051847335392],
              0.6: [7.635266941924961e-05, 0.36190846991755304, 0.05388520282916511,
                    6.414723527787981e-05, -0.24981171094659269, 0.13664056005438452,
                    -0.06215221165920622]}
    for t, q in pinned.items():
        k = int(np.argmin(abs(a["t"] - t)))
        np.testing.assert_allclose(a["q"][k], q, rtol=0, atol=1e-12)
    assert m["final_position_error_m"] == pytest.approx(0.06529401972139791, abs=1e-12)
    assert m["min_obstacle_distance_m"] == pytest.approx(0.012485848803805943, abs=1e-12)


def test_a_single_goal_is_one_task_with_the_top_level_numbers():
    m = run_scenario(load_scenario(scenario_path("case_study"), duration=1.5), None,
                     replay=False)
    (task,) = m["tasks"]
    assert task["ended_by"] == "run end" and task["started_s"] == 0.0
    assert task["time_to_enter_s"] == m["time_to_goal_s"]
    assert task["final_position_error_m"] == m["final_position_error_m"]
    assert task["collision_steps"] == m["collision_steps"]
    assert task["reached"] == m["reach_and_hold"]
    assert m["tasks_given"] == 1 and m["tasks_reached"] == int(m["reach_and_hold"])


# ------------------------------------------------------------------ guided fallback
def test_a_guided_mode_follows_its_plan_until_the_goal_changes_then_the_field():
    from emrm_drake.systems.drake_planning.guide import PLAN_PORTS, GuideOrField

    n = 7
    planned = RigidTransform([0.04, 0.05, 0.45])
    switch = GuideOrField(planned, n, 0.01)
    context = switch.CreateDefaultContext()
    values = {"plan": (RigidTransform([0.01, 0.0, 0.4]), np.arange(6.0), [1.0, 2.0, 3.0],
                       [0.0, 0.1]),
              "field": (RigidTransform([0.02, 0.0, 0.4]), -np.arange(6.0), [4.0, 5.0, 6.0],
                        [1.0, 0.2])}
    for source, vals in values.items():
        for name, v in zip(PLAN_PORTS, vals):
            switch.GetInputPort(f"{source}_{name}").FixValue(context, v)
    switch.GetInputPort("plan_posture").FixValue(context, np.ones(2 * n))
    goal_in = switch.GetInputPort("goal_pose")
    goal_in.FixValue(context, planned)

    sim = Simulator(switch, context)

    def update():  # one period of the switch's own update
        sim.AdvanceTo(context.get_time() + 0.01)

    update()
    assert switch.GetOutputPort("desired_position").Eval(context).tolist() == [1.0, 2.0, 3.0]
    assert (switch.GetOutputPort("posture").Eval(context) == 1.0).all()
    goal_in.FixValue(context, RigidTransform([0.0, 0.06, 0.44]))
    update()
    assert switch.GetOutputPort("desired_position").Eval(context).tolist() == [4.0, 5.0, 6.0]
    assert np.isnan(switch.GetOutputPort("posture").Eval(context)).all()  # no posture
    goal_in.FixValue(context, planned)  # back to the planned goal: the plan is gone
    update()
    assert switch.GetOutputPort("following_plan").Eval(context)[0] == 0.0
    np.testing.assert_array_equal(switch.GetOutputPort("desired_spatial_velocity").Eval(context),
                                  -np.arange(6.0))


# ------------------------------------------------------------------ task sequences
TASKS = """
name: two_goals
modules: 2
seed: 1
tasks:
  - {position: [0.040, 0.050, 0.450], rpy: [0.2, 0.4, 0.25], hold: 0.3, timeout: 4.0}
  - {position: [0.0608, 0.0128, 0.4425], rpy: [0.19, 0.39, -0.44]}
obstacles:
  - {name: rock1, shape: sphere, radius: 0.008, position: [0.016, 0.020, 0.426]}
duration: 4.5
"""


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("tasks:\n", "goal: {position: [0.04, 0.05, 0.45]}\ntasks:\n"),
     "a scenario gives goal or tasks, not both"),
    (lambda t: t.split("tasks:")[0] + "tasks: []\nduration: 1.0\n",
     "tasks must be a list of 1 to 32 tasks (got [])"),
    (lambda t: t.replace("  - {position: [0.0608", "\n".join(
        ["  - {position: [0.0608, 0.0128, 0.4425]}"] * 32) + "\n  - {position: [0.0608"),
     "tasks must be a list of 1 to 32 tasks (got '34 tasks')"),
    (lambda t: t.replace("[0.0608, 0.0128, 0.4425]", "[0.016, 0.020, 0.426]"),
     "tasks[1].position is inside obstacles.rock1"),
    (lambda t: t.replace("timeout: 4.0", "timeout: -1.0"),
     "tasks[0].timeout must be a number in (0, 600] s"),
    (lambda t: t.replace("hold: 0.3", "hold: 0.3, speed: 2"), "tasks[0]"),
    (lambda t: t.replace("[0.0608, 0.0128, 0.4425]", "[0.0608, 0.0128, 0.01]"),
     "tasks[1].position must lie above the base's top"),
])
def test_bad_task_lists_are_refused_in_one_line_naming_the_task(edit, message):
    with pytest.raises(ScenarioError) as e:
        load_scenario(text=edit(TASKS))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_a_task_out_of_reach_is_refused_before_the_run():
    s = load_scenario(text=TASKS.replace("[0.0608, 0.0128, 0.4425]", "[0.0608, 0.0128, 0.8]"))
    with pytest.raises(ScenarioError, match=r"^tasks\[1\]\.position is outside the arm's reach"):
        check_geometry(build_case_study(s))


def test_a_task_sequence_runs_each_goal_in_turn_with_its_metrics(tmp_path):
    m = run_scenario(load_scenario(text=TASKS), tmp_path / "run", replay=True)
    first, second = m["tasks"]
    assert first["ended_by"] == "held" and first["reached"]
    assert second["started_s"] == pytest.approx(first["ended_s"] + 0.001, abs=0.011)
    assert first["held_s"] >= 0.3 - 0.011
    assert second["started_s"] < 4.0 and second["ended_by"] == "run end"
    for task in m["tasks"]:
        assert set(task) >= {"reached", "time_to_enter_s", "held_s", "final_position_error_m",
                             "final_orientation_error_rad", "collision_steps"}
    assert first["final_position_error_m"] <= 0.004
    assert m["tasks_given"] == 2 and m["tasks_reached"] == first["reached"] + second["reached"]
    assert m["reach_and_hold"] == (first["reached"] and second["reached"])
    # the replay draws both goals and moves the current-goal marker between them
    from emrm_drake.runtime.replay import embedded_commands

    blob = b"".join(embedded_commands((tmp_path / "run" / "replay.html").read_text()))
    for path in (b"/goals/0/surface", b"/goals/1/surface", b"/goals/current"):
        assert path in blob
    keys = _current_goal_keys((tmp_path / "run" / "replay.html").read_text())
    assert len(keys) == 2 and keys[0][0] == 0 and keys[1][0] > 0  # frames, at both starts
    np.testing.assert_allclose([k[1] for k in keys],
                               [t.position for t in load_scenario(text=TASKS).tasks])
    log = np.load(tmp_path / "run" / "log.npz")
    assert set(np.unique(log["goal_index"])) == {0, 1}


def _current_goal_keys(html: str) -> list:
    import msgpack

    from emrm_drake.experiments.case_study import CURRENT_GOAL
    from emrm_drake.runtime.replay import embedded_commands

    for command in embedded_commands(html):
        m = msgpack.unpackb(command, raw=False, strict_map_key=False)
        for a in m.get("animations", []) if m.get("type") == "set_animation" else []:
            if a["path"].endswith(CURRENT_GOAL):
                track = next(t for t in a["clip"]["tracks"] if t["name"] == ".position")
                return [(k["time"], k["value"]) for k in track["keys"]]
    return []


def test_the_replay_draws_every_goal_of_the_tour_and_marks_the_one_in_force(tmp_path):
    """Cut short in its first goal, the tour's replay still shows all four goals (the
    three not begun in grey), the halo on the first from the start."""
    from emrm_drake.runtime.replay import embedded_commands

    s = load_scenario(scenario_path("inspection_tour"), duration=0.3)
    run_scenario(s, tmp_path / "run", replay=True, plots=False)
    html = (tmp_path / "run" / "replay.html").read_text()
    blob = b"".join(embedded_commands(html))
    for k in range(len(s.tasks)):
        assert f"/goals/{k}/surface".encode() in blob
    assert f"/goals/{len(s.tasks)}/".encode() not in blob
    assert b"did not begin" in html.encode() and "the 3 the run did not begin" in html
    keys = _current_goal_keys(html)
    assert keys and keys[0][0] == 0
    np.testing.assert_allclose(keys[-1][1], s.tasks[0].position)


def test_every_controller_that_reaches_the_case_study_reaches_every_goal_of_the_tour():
    from emrm_drake.systems.controllers import controller_names

    tour = load_scenario(TOUR)
    assert len(tour.tasks) >= 4 and len(tour.obstacles) >= 3 and tour.modules in (2, 3)
    reaching = [c for c in controller_names() if run_scenario(
        load_scenario(scenario_path("case_study"), controller=c), None,
        replay=False)["reach_and_hold"]]
    assert "belbic-smc" in reaching
    for controller in reaching:
        m = run_scenario(dataclasses.replace(tour, controller=controller), None, replay=False)
        assert [t["reached"] for t in m["tasks"]] == [True] * len(tour.tasks), controller
        assert m["collision_steps"] == 0 and m["touch_steps"] == 0, controller
        assert m["reach_and_hold"], controller


def test_a_sweep_runs_a_task_sequence(tmp_path):
    from emrm_drake.batch.sweep.run import case_study_metrics, execute
    from emrm_drake.batch.sweep.table import ResultsTable

    result = execute(case_study_metrics, TOUR.read_text(), {"duration": 3.5})
    assert result["status"] == "ok", result["error"]
    m = result["metrics"]
    assert m["tasks_given"] == 4 and m["tasks"][0]["reached"] and not m["reach_and_hold"]
    assert m["tasks"][-1]["ended_by"] == "not begun"
    row = ResultsTable(tmp_path / "results.csv", []).append(("1",), result)  # its columns
    assert row["tasks_given"] == "4" and int(row["tasks_reached"]) == m["tasks_reached"] >= 1

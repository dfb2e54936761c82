"""The design study: task families as data, tasks that do not depend on the arm, the
summary's statistics and verdict, and a study run locally and through a separate Dask
scheduler and worker on 127.0.0.1 with the same results."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import dask_processes

from emrm_drake.batch import design_study as ds
from emrm_drake.batch.suite_report import wilson_interval
from emrm_drake.batch.sweep.grid import SweepError
from emrm_drake.experiments.case_study import actuation_metrics
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path
from emrm_drake.experiments.suite import scenario_yaml
from emrm_drake.experiments.task_family import (COLUMN_RADIUS, committed_families,
                                                draw_task, draw_tasks, load_family)

FAMILY = """name: tiny
approach: [0.0, 0.0, 0.22]
goal: {radius: [0.02, 0.03], height: [0.22, 0.23], tilt: [0.0, 0.1], heading: [0.0, 0.0],
       roll: [0.0, 0.0]}
obstacles: {count: [0, 0]}
hold: 0.2
"""


def test_every_committed_family_loads_and_draws_tasks_clear_of_every_start():
    assert {"open_reach", "cluttered", "through_opening"} <= set(committed_families())
    z = np.linspace(0.0, 2.6, 1301)
    axis = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    drawn = {}
    for name in committed_families():
        family = load_family(name)
        tasks = drawn[name] = draw_tasks(family, 4, 3)
        assert tasks[1:] == [draw_task(family, k, 3) for k in (1, 2, 3)]  # task by task
        for t in tasks:
            scenario = load_scenario(text=scenario_yaml(
                {"name": "t", "goal": t["goal"], "obstacles": t["obstacles"]}, ""))
            for ob in scenario.obstacles:  # every straight start, any module count
                assert ob.distance(axis)[0].min() - COLUMN_RADIUS >= 0.004 - 1e-9
                assert ob.distance(np.asarray(t["goal"]["position"]))[0] > 0.004
    assert all(5 <= len(t["obstacles"]) <= 10 for t in drawn["cluttered"])
    openings = draw_tasks(load_family("through_opening"), 12, 3)
    assert {t["opening"] for t in openings} == {"wall", "duct"}
    assert all(len(t["obstacles"]) == (4 if t["opening"] == "wall" else 5) for t in openings)


def test_a_task_is_the_same_for_every_design_and_its_seed_is_paired():
    family = load_family("cluttered")
    task = draw_task(family, 2, 7)
    a = ds.design_fields(family, task, 2, 7, ds.Design(2))
    b = ds.design_fields(family, task, 2, 7, ds.Design(5, (210, 240)))
    for key in ("goal", "obstacles", "seed", "controller", "sliding_slope", "lift_margin"):
        assert a[key] == b[key]
    assert a["modules"] == 2 and b["modules"] == 5 and b["link_length"] == [0.21, 0.24]
    assert "link_length" not in a  # the dissertation's link: the scenario's default arm
    assert b["duration"] > a["duration"]  # the long arm's tip starts higher, farther away


def test_every_built_in_shape_has_a_sized_form_and_a_family_may_list_it():
    """A family draws a shape through its class's sized form; a plug-in shape without one
    is refused by name, in one line."""
    from dataclasses import dataclass

    from emrm_drake.systems.obstacles import SHAPES, SphereObstacle, register_shape

    rng = np.random.default_rng(3)
    for name, cls in SHAPES.items():
        ob = cls.sized("o", 0.02, rng)
        ob.check("o")
        assert 0.02 - 1e-12 <= ob.bounding_radius() <= 0.02 * math.sqrt(3) + 1e-12, name
    assert SHAPES["capsule"].sized("c", 0.02, rng).bounding_radius() == pytest.approx(0.02)
    family = load_family(text="name: capsules\nobstacles: {count: [2, 2], shapes: [capsule]}")
    obstacles = draw_task(family, 0, 1)["obstacles"]
    assert len(obstacles) == 2 and {ob["shape"] for ob in obstacles} == {"capsule"}

    @register_shape("blob")
    @dataclass
    class Blob(SphereObstacle):  # a plug-in: its own shape, no sized form
        sized = None

    try:
        with pytest.raises(ScenarioError, match=r"^obstacles\.shapes must list one or more of "
                                                r"sphere, box, cylinder, capsule, each once"):
            load_family(text="name: blobs\nobstacles: {shapes: [blob]}")
    finally:
        del SHAPES["blob"]


@pytest.mark.parametrize("text, field", [
    ("goal: {radius: [0.3, 0.1]}", "goal.radius"),
    ("obstacles: {count: [0, 50]}", "obstacles.count"),
    ("obstacles: {shapes: [cube]}", "obstacles.shapes"),
    ("opening: {kinds: [door]}", "opening.kinds"),
    ("opening: {width: [0.01, 0.02]}", "opening.width[0]"),
    ("colour: red", "colour"),
    ("goal: {height: 0.3}", "goal.height"),
    ("name: '../x'", "name"),
])
def test_a_bad_family_is_one_line_naming_the_field(text, field):
    with pytest.raises(ScenarioError) as e:
        load_family(text=f"name: bad\n{text}" if not text.startswith("name") else text)
    message = str(e.value)
    assert field in message and "\n" not in message


def test_link_length_sets_the_links_and_the_stroke():
    s = load_scenario(scenario_path("case_study"), link_length=[0.15, 0.18])
    spec = s.spec()
    assert spec.module_specs[0].length == pytest.approx(0.15)
    assert spec.max_length == pytest.approx(2 * 0.18 + spec.end_effector.length)
    for bad in ([0.2], [0.2, 0.19], [0.02, 0.05], [0.2, 0.35]):
        with pytest.raises(ScenarioError, match="link_length"):
            load_scenario(scenario_path("case_study"), link_length=bad)


def test_actuation_metrics_on_an_analytic_case():
    t = np.linspace(0.0, 2.0, 2001)
    v = np.tile([0.5, -2.0], (len(t), 1))
    tau = np.tile([4.0, 1.0], (len(t), 1))  # tau . v = 2 - 2 = 0: no net power
    m = actuation_metrics(t, v, tau, [8.0, 2.0])
    assert m["energy_J"] == pytest.approx(0.0) and m["peak_torque_share"] == pytest.approx(0.5)
    tau[:, 1] = -1.0  # 4 W: 8 J over 2 s
    assert actuation_metrics(t, v, tau, [8.0, 2.0])["energy_J"] == pytest.approx(8.0)


def _rows(label, outcomes, energy=1.0):
    return [{"scenario": f"{label}_t{k:03d}", "status": "ok", "outcome": o,
             "reach_and_hold": "true" if o == "reach-and-hold" else "false",
             "energy_J": repr(energy * (k + 1)), "time_to_goal_s": "1.5",
             "min_obstacle_distance_m": "0.01", "peak_torque_share": "0.5",
             "wall_time_s": "2.0"} for k, o in enumerate(outcomes)]


def test_the_summary_counts_every_run_and_the_verdict_takes_the_fewest_modules_that_overlap():
    family = load_family(text=FAMILY)
    designs = [ds.Design(m) for m in (1, 2, 3, 4)]
    held = "reach-and-hold"
    rows = (_rows("m01_l180-210", [ds.OUT_OF_REACH] * 10)
            + _rows("m02_l180-210", [held] * 7 + ["timeout"] * 3, energy=2.0)
            + _rows("m03_l180-210", [held] * 9 + ["touch"], energy=3.0)
            + _rows("m04_l180-210", [held] * 10, energy=0.5))
    study = ds.summarize(rows, family, designs, 10, 0)
    r = {e["modules"]: e for e in study["results"]}
    assert [r[m]["successes"] for m in (1, 2, 3, 4)] == [0, 7, 9, 10]
    assert r[1]["runs"] == 10 and r[1]["min_clearance_mm"] is None  # nothing simulated
    assert r[2]["success_interval"] == pytest.approx(list(wilson_interval(7, 10)))
    assert r[2]["energy_J"] == pytest.approx(2.0 * np.median(np.arange(1, 8)))  # held only
    assert r[2]["outcomes"] == {"reach-and-hold": 7, "timeout": 3}
    assert r[3]["mass_kg"] > r[2]["mass_kg"] and r[3]["length_mm"] == pytest.approx(670.0)
    v = study["verdict"]
    assert v["best"] == "m04_l180-210"
    # 7/10's interval reaches 10/10's lower bound (69 %), 0/10's does not
    assert v["smallest_modules"] == 2 and v["least_energy"] == "m04_l180-210"
    assert v["resolved"] and v["overlapping"] == ["m02_l180-210", "m03_l180-210",
                                                  "m04_l180-210"]
    few = ds.summarize(_rows("m01_l180-210", ["timeout"] * 3)
                       + _rows("m02_l180-210", [held] + ["timeout"] * 2), family,
                       designs[:2], 3, 0)["verdict"]
    assert few["best"] == "m02_l180-210" and few["smallest_modules"] == 1
    assert not few["resolved"] and "not resolved" in few["text"]
    none = ds.summarize(_rows("m01_l180-210", ["timeout"] * 3), family, designs[:1], 3, 0)
    assert none["verdict"]["best"] is None


@pytest.mark.parametrize("text", ["0-2", "3-1", "1,1", "x", "11"])
def test_bad_module_lists_are_refused(text):
    with pytest.raises(SweepError, match="--modules"):
        ds.parse_modules(text)


@pytest.mark.parametrize("text", ["210-180", "10-40", "100-300", "a-b"])
def test_bad_strokes_are_refused(text):
    with pytest.raises(SweepError, match="--stroke"):
        ds.parse_stroke(text)


def _study(tmp_path, name, *extra):
    family = tmp_path / "tiny.yaml"
    family.write_text(FAMILY)
    out = tmp_path / name
    cmd = [sys.executable, "-m", "emrm_drake", "design-study", str(family), "--modules", "1",
           "--stroke", "50-60", "--stroke", "180-210", "--count", "2", "--seed", "4",
           "--out", str(out), *extra]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-1500:]
    return out, json.loads((out / "design_study.json").read_text()), result


def _comparable(study):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in study["results"]]


def test_a_study_runs_resumes_reports_and_gives_the_same_results_through_a_scheduler(tmp_path):
    out, local, result = _study(tmp_path, "local", "--workers", "1")
    short, normal = local["results"]
    assert short["stroke_mm"] == [50, 60] and short["outcomes"] == {ds.OUT_OF_REACH: 2}
    assert normal["runs"] == 2 and ds.OUT_OF_REACH not in normal["outcomes"]
    assert normal["energy_J"] is None or normal["energy_J"] > 0
    assert "verdict" in result.stdout
    files = sorted((out / "scenarios").glob("*.yaml"))  # every run, as emrm simulate takes it
    assert [f.stem for f in files] == ["m01_l180-210_t000", "m01_l180-210_t001",
                                       "m01_l50-60_t000", "m01_l50-60_t001"]
    assert load_scenario(files[0]).link_length == [] and \
        load_scenario(files[2]).link_length == [0.05, 0.06]
    # rerun: nothing left to run, the same study
    rows = (out / "results.csv").read_text().splitlines()
    _, again, result = _study(tmp_path, "local", "--workers", "1")
    assert _comparable(again) == _comparable(local)
    assert (out / "results.csv").read_text().splitlines() == rows  # nothing ran again
    report = subprocess.run([sys.executable, "-m", "emrm_drake", "design-study-report",
                             str(out), "--md", str(tmp_path / "t.md"), "--plot",
                             str(tmp_path / "f.png")], capture_output=True, text=True,
                            timeout=120)
    assert report.returncode == 0, report.stderr[-1000:]
    assert "| 1 | 50-60 | 2 |" in (tmp_path / "t.md").read_text()
    assert (tmp_path / "f.png").stat().st_size > 10_000
    # the same study on a real `dask scheduler` and `dask worker` on 127.0.0.1
    with dask_processes(20786 + os.getpid() % 1000, ["--nworkers", "1", "--nthreads", "1"],
                        settle_s=3) as (address, _):
        _, remote, _ = _study(tmp_path, "remote", "--scheduler", address)
    assert _comparable(remote) == _comparable(local)
    assert all(math.isfinite(r["mass_kg"]) for r in remote["results"])


def test_design_study_refuses_a_missing_family_in_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "emrm_drake", "design-study", "nosuch",
                             "--out", str(tmp_path / "o")], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "nosuch" in result.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("smallest, resolved, verdict", [
    (2, True, "holds within these conditions"), (3, True, "refuted"),
    (2, False, "not resolved"), (None, False, "not resolved")])
def test_the_reports_verdict_on_two_modules_reads_the_study(tmp_path, smallest, resolved,
                                                            verdict):
    from emrm_drake.cli import report

    results = [{"modules": m, "successes": k, "runs": 10} for m, k in ((1, 0), (2, 6), (3, 8))]
    (tmp_path / "design_study.json").write_text(json.dumps({
        "family": "open_reach", "count": 10, "results": results,
        "verdict": {"smallest_modules": smallest, "resolved": resolved, "text": "t"}}))
    (finding,) = report._design_study_findings(tmp_path)
    assert finding.verdict == verdict and "2: 6/10" in finding.evidence


def test_a_link_planted_where_the_study_writes_its_scenarios_is_refused(tmp_path):
    family = tmp_path / "tiny.yaml"
    family.write_text(FAMILY)
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / ".emrm-sweep.json").write_text('{"kind": "sweep"}\n')
    (out / "scenarios").symlink_to(elsewhere)
    with pytest.raises(SweepError, match="scenarios"):
        ds.run_design_study(family, [ds.Design(1)], 1, 0, out, None)
    assert list(elsewhere.iterdir()) == []


def test_a_family_that_leaves_no_room_is_refused_in_one_line():
    tight = load_family(text="name: tight\nobstacles: {count: [20, 20], size: [0.19, 0.2]}")
    with pytest.raises(ScenarioError) as e:
        draw_task(tight, 0, 0)
    assert "no task 0" in str(e.value) and "\n" not in str(e.value)


def test_a_study_is_bounded_before_any_task_is_drawn():
    family = load_family("open_reach")
    with pytest.raises(SweepError, match="at most 5000 runs"):
        ds.study_files(family, [ds.Design(m) for m in range(1, 11)], 600, 0)
    with pytest.raises(SweepError, match="--count"):
        ds.study_files(family, [ds.Design(1)], 0, 0)

"""emrm sweep: grid parsing, a real local Dask cluster of 2 worker processes over a tiny
grid of short case-study runs, resume after a hard kill, failures recorded, bad --vary
refused before any run; and the hyper-redundant arms (N = 3, 5) through the same stack."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from emrm_drake.batch import sweep
from emrm_drake.experiments.scenario import hyper_redundant_scenario
from emrm_drake.systems.controllers import controller_names
from emrm_drake.cli import main
from emrm_drake.batch.sweep import SweepError, make_grid, parse_seeds, parse_vary, run_sweep
from emrm_drake.batch.sweep.grid import canonical
from emrm_drake.batch.sweep.paired import paired_comparison, paired_markdown
from emrm_drake.batch.sweep.run import sweep_lock
from emrm_drake.batch.sweep.summary import group_stats, medians_markdown
from emrm_drake.batch.sweep.table import ResultsTable
from conftest import dask_processes

SHORT = "duration=0.2"


@pytest.fixture(scope="module")
def client():
    with sweep.dask_client(None, 2) as c:
        yield c


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------ parsing (no cluster)


def test_vary_parsing_types_aliases_and_canonical_values():
    grid = parse_vary(["controller=smc,belbic-smc", "K_m=3,4.5", "modules=2",
                       "goal.position=[0.04,0.05,0.45],[0,0,0.5]", "mu=1e-1"])
    assert list(grid) == ["controller", "control.switching_gain", "modules", "goal.position",
                          "control.belbic_smc.mu"]
    assert grid["control.switching_gain"] == [[3.0], [4.5]]  # a bare number: every joint
    assert grid["modules"] == [2] and isinstance(grid["modules"][0], int)
    assert grid["goal.position"] == [[0.04, 0.05, 0.45], [0.0, 0.0, 0.5]]
    assert canonical(0.1) == canonical(float("1e-1")) == "0.1"
    assert parse_seeds("1-3,7") == [1, 2, 3, 7]
    with pytest.raises(SweepError, match="given twice"):
        parse_vary(["uncertainty=0.05,5e-2"])


@pytest.mark.parametrize("vary, seeds, needle", [
    ("frobnicate=1,2", "1", "--vary frobnicate: unknown field 'frobnicate'"),
    ("control.belbic_smc.nu=1", "1", "unknown field 'nu' in control.belbic_smc"),
    ("modules=two", "1", "--vary modules: 'two' is not an integer"),
    ("modules=2.5", "1", "--vary modules: '2.5' is not an integer"),
    ("uncertainty=high", "1", "--vary uncertainty: 'high' is not a number"),
    ("uncertainty=0.05,0.9", "1", "uncertainty=0.9: uncertainty must be a number in [0, 0.5]"),
    ("controller=pid", "1", "controller=pid: controller must be one of"),
    ("seed=1,2", "1", "--vary seed: not a sweep field (use --seeds)"),
    ("control=1", "1", "--vary control: a group of fields"),
    ("goal.position=[1,2", "1", "is not a list of numbers"),
    ("controller=smc", "4-2", "--seeds: '4-2' is an empty range"),
])
def test_bad_vary_is_one_line_before_any_run(vary, seeds, needle, tmp_path, capsys,
                                             monkeypatch):
    def no_cluster(*a, **k):
        raise AssertionError("a cluster was started for a bad --vary")

    monkeypatch.setattr("emrm_drake.batch.sweep.run.dask_client", no_cluster)
    out = tmp_path / "sweep"
    rc = main(["sweep", "case_study", "--vary", vary, "--seeds", seeds, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


def test_partial_last_row_is_dropped_and_other_sweeps_refused(tmp_path):
    path = tmp_path / "results.csv"
    table = ResultsTable(path, ["controller"])
    table.append(("smc", "1"), {"status": "ok", "error": "", "metrics": {"iae": 0.5}})
    with open(path, "a") as f:
        f.write("smc,2,ok,,tr")  # a hard kill in the middle of a row
    again = ResultsTable(path, ["controller"])
    assert again.done() == {("smc", "1"): "ok"}
    assert path.read_text().endswith("\n") and len(rows_of(path)) == 1
    assert float(rows_of(path)[0]["iae"]) == 0.5
    with pytest.raises(SweepError, match=r"holds a sweep over \(controller\)"):
        ResultsTable(path, ["uncertainty"])


def test_a_table_from_an_older_metric_list_keeps_its_columns(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("controller,seed,status,error,iae\nsmc,1,ok,,0.5\n")
    table = ResultsTable(path, ["controller"])
    table.append(("smc", "2"), {"status": "ok", "error": "",
                                "metrics": {"iae": 0.25, "rms_error_revolutes_rad": 1.0}})
    lines = path.read_text().splitlines()
    assert lines[0] == "controller,seed,status,error,iae" and lines[2] == "smc,2,ok,,0.25"


def test_per_joint_metrics_split_into_one_unit_columns(tmp_path):
    """Extensions (m, N) and revolutes (rad, N m) never share a column: the run's errors
    per kind, totals of the control TV per kind from the run's per-joint metrics."""
    path = tmp_path / "results.csv"
    table = ResultsTable(path, ["controller"])
    table.append(("smc", "1"), {"status": "ok", "error": "", "metrics": {
        "rms_error_extensions_m": 0.003, "rms_error_revolutes_rad": math.sqrt(0.125),
        "steady_rms_error_extensions_m": None,
        "chattering_tv_per_s_per_joint": [5.0, 1.0, 2.0],
        "prismatic_joints": [True, False, False]}})
    row = rows_of(path)[0]
    assert float(row["rms_error_extensions_m"]) == pytest.approx(0.003)
    assert float(row["rms_error_revolutes_rad"]) == pytest.approx(math.sqrt((0.09 + 0.16) / 2))
    assert float(row["control_tv_extensions_n_per_s"]) == pytest.approx(5.0)
    assert float(row["control_tv_revolutes_nm_per_s"]) == pytest.approx(3.0)
    assert row["steady_rms_error_extensions_m"] == ""  # absent per-joint metric: empty
    md = medians_markdown(path, x="controller")
    assert "RMS error, revolutes [deg]" in md and "rad, m" not in md
    assert f"{math.degrees(math.sqrt(0.125)):.3g} [" in md


def _fake_sweep(d, controller, values):
    """A results.csv of one arm: seed -> final error (m)."""
    d.mkdir()
    table = ResultsTable(d / "results.csv", ["controller", "uncertainty"])
    for seed, v in values.items():
        table.append((controller, "0.05", str(seed)), {"status": "ok", "error": "",
                                                       "metrics": {"final_position_error_m": v}})


def test_a_paired_comparison_counts_ratios_and_tests_seed_by_seed(tmp_path, capsys):
    """Half of b on every seed: a lower on n/n, ratio 0.5, and the exact two-sided
    Wilcoxon p of n same-sign pairs, 2 / 2^n; the held-out filter keeps only its seeds."""
    c = paired_comparison([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert (c["a_lower"], c["a_higher"], c["median_ratio"]) == (3, 0, 0.5)
    assert c["p"] == pytest.approx(2 / 2 ** 3)
    assert math.isnan(paired_comparison([1.0, 2.0], [1.0, 2.0])["p"])
    b = {s: 0.002 * s for s in range(1, 11)}
    _fake_sweep(tmp_path / "base", "smc", b)
    _fake_sweep(tmp_path / "new", "smc", {s: 0.5 * v for s, v in b.items()})
    md = paired_markdown([tmp_path / "new", tmp_path / "base"])
    row = next(line for line in md.splitlines() if line.startswith("| new:smc | base:smc"))
    assert f"| 10 | 10/10, 0.5, {2 / 2 ** 10:.2g} |" in row
    assert main(["sweep-paired", str(tmp_path / "new"), str(tmp_path / "base"),
                 "--reference", "base:smc", "--seeds", "4-10"]) == 0
    assert "| 7 | 7/7, 0.5," in capsys.readouterr().out
    assert main(["sweep-paired", str(tmp_path / "new"), str(tmp_path / "base"),
                 "--arm", "new:smc"]) == 0  # one arm: no pair
    assert "| new:smc |" not in capsys.readouterr().out
    assert main(["sweep-paired", str(tmp_path / "new"), "--reference", "nope:smc"]) == 2
    assert "not an arm" in capsys.readouterr().err
    assert main(["sweep-paired", str(tmp_path / "missing")]) == 2


# ------------------------------------------------------------------ on the cluster


def test_tiny_grid_rows_failures_and_summary(client, tmp_path):
    grid = make_grid("case_study", ["controller=smc,computed-torque", SHORT,
                                    "goal.position=[0.04,0.05,0.45],[0,0,0.9]"], "1-2")
    report = run_sweep(grid, tmp_path, client, progress=False)
    assert (report.total, report.ran, report.skipped, report.failed) == (8, 8, 0, 4)
    rows = rows_of(tmp_path / "results.csv")
    assert list(rows[0])[:6] == ["controller", "duration", "goal.position", "seed", "status",
                                 "error"]
    keys = {(r["controller"], r["goal.position"], r["seed"]) for r in rows}
    assert len(rows) == len(keys) == 8
    for r in rows:
        if r["goal.position"] == "[0.0, 0.0, 0.9]":  # validates, but the run refuses it
            assert r["status"] == "error" and "outside the arm's reach" in r["error"]
            assert r["final_position_error_m"] == ""
        else:
            assert r["status"] == "ok" and r["error"] == ""
            assert float(r["sim_time_s"]) == pytest.approx(0.2)
            assert math.isfinite(float(r["final_position_error_m"]))
    ok = {(r["controller"], r["seed"]): r for r in rows if r["status"] == "ok"}
    # the seeds draw different arms (5 % uncertainty): different numbers
    assert ok["smc", "1"]["rms_error_revolutes_rad"] != ok["smc", "2"]["rms_error_revolutes_rad"]
    # a worker's row is the same run as one in this process (Drake is deterministic)
    from emrm_drake.experiments.scenario import load_scenario

    direct = sweep.case_study_metrics(load_scenario(text=grid.scenario_text, controller="smc",
                                                    duration=0.2, seed=2))
    assert float(ok["smc", "2"]["final_position_error_m"]) == direct["final_position_error_m"]
    assert len(list((tmp_path / "runs").glob("*.json"))) == 8
    # summary: per group mean and sample std over the successful seeds
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["groups"]) == 4
    g = next(g for g in summary["groups"] if g["group"]["controller"] == "smc"
             and g["group"]["goal.position"] == "[0.04, 0.05, 0.45]")
    x = [float(ok["smc", s]["final_position_error_m"]) for s in ("1", "2")]
    assert g["metrics"]["final_position_error_m"]["mean"] == pytest.approx(np.mean(x))
    assert g["metrics"]["final_position_error_m"]["std"] == pytest.approx(np.std(x, ddof=1))
    assert [g2["failed"] for g2 in summary["groups"]].count(2) == 2
    md = (tmp_path / "summary.md").read_text()
    assert "| smc | 0.2 | [0.0, 0.0, 0.9] | 2 | 2 |" in md


def failing_on_seed_2(scenario):
    """A run function: raises for seed 2, else reports a value that names its inputs."""
    if scenario.seed == 2:
        raise RuntimeError("seed 2 explodes\non two lines")
    return {"final_position_error_m": scenario.uncertainty * 10 + scenario.seed,
            "reached_goal": True}


def test_a_raising_run_is_recorded_and_the_sweep_goes_on(client, tmp_path):
    grid = make_grid("case_study", ["uncertainty=0.0,0.1"], "1-3")
    report = run_sweep(grid, tmp_path, client, run_fn=failing_on_seed_2, progress=False)
    assert (report.ran, report.failed) == (6, 2)
    rows = {(r["uncertainty"], r["seed"]): r for r in rows_of(tmp_path / "results.csv")}
    assert rows["0.1", "2"]["error"] == "RuntimeError: seed 2 explodes on two lines"
    assert float(rows["0.1", "3"]["final_position_error_m"]) == pytest.approx(4.0)
    assert rows["0.0", "1"]["reached_goal"] == "true"
    # medians over the successful seeds (1 and 3; 2 failed), in mm, with min and max
    table = medians_markdown(tmp_path / "results.csv", x="uncertainty")
    assert "| 0.1 | 2/3 | - | 2 | - | 3000.0 [2000.0, 4000.0] | - | - | - | - | - |" in table  # 1 + seed
    # a rerun skips everything, failed runs included; --retry-failed reruns only those
    again = run_sweep(grid, tmp_path, client, run_fn=failing_on_seed_2, progress=False)
    assert (again.ran, again.skipped) == (0, 6)
    retry = run_sweep(grid, tmp_path, client, run_fn=failing_on_seed_2, progress=False,
                      retry_failed=True)
    assert (retry.ran, retry.failed, retry.skipped) == (2, 2, 4)
    assert len(rows_of(tmp_path / "results.csv")) == 6
    # the same directory refuses a changed base scenario
    changed = make_grid("case_study", ["uncertainty=0.0,0.1"], "1-3")
    changed.scenario_text += "\n# edited\n"
    with pytest.raises(SweepError, match="base scenario changed"):
        run_sweep(changed, tmp_path, client, run_fn=failing_on_seed_2, progress=False)


def test_kill_and_rerun_resumes(client, tmp_path):
    vary = ["controller=smc,smc-boundary,computed-torque", "duration=0.4"]
    address = client.scheduler.address
    cmd = [sys.executable, "-m", "emrm_drake", "sweep", "case_study", "--seeds", "1-4",
           "--out", str(tmp_path), "--scheduler", address]
    for v in vary:
        cmd += ["--vary", v]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    csv_path = tmp_path / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 3:  # header + 2
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)  # a hard kill: no cleanup in the client at all
    proc.wait()
    before = {(r["controller"], r["seed"]) for r in rows_of(csv_path)}
    assert 2 <= len(before) < 12
    grid = make_grid("case_study", vary, "1-4")
    report = run_sweep(grid, tmp_path, client, progress=False)
    assert report.skipped == len(before) and report.ran == 12 - len(before)
    rows = rows_of(csv_path)
    keys = [(r["controller"], r["seed"]) for r in rows]
    assert len(keys) == len(set(keys)) == 12
    assert all(r["status"] == "ok" for r in rows)


# ------------------------------------------------------------------ hyper-redundant arms


@pytest.mark.parametrize("modules", [3, 5])
@pytest.mark.parametrize("controller", controller_names())
def test_planner_ik_and_controllers_work_for_more_modules(modules, controller):
    s = hyper_redundant_scenario(modules, duration=0.5, controller=controller)
    assert s.spec().num_dof == 3 * modules + 1
    m = sweep.case_study_metrics(s)
    start_error = math.dist((0.0, 0.0, s.spec().nominal_length), s.goal.position)
    assert start_error == pytest.approx(math.dist((0, 0, 0), (0.040, 0.050, 0.050)))
    assert m["final_position_error_m"] < start_error - 0.005  # moved >= 5 mm toward it
    assert m["collision_steps"] == m["touch_steps"] == 0
    assert m["max_reference_tracking_error_m"] < 0.010
    assert len(m["rms_joint_error_per_joint"]) == 3 * modules + 1


def test_scaled_effort_lifts_the_arm():
    s = hyper_redundant_scenario(10, duration=0.1)
    chain = s.spec().chain()
    weight = 9.81 * sum(b.mass for b in chain.bodies[1:])
    extension = [j.effort for j in chain.joints if j.kind == "prismatic"]
    assert extension == [pytest.approx(2.0 * weight)] * 10 and 2.0 * weight > 40.0
    assert hyper_redundant_scenario(2, duration=0.1).spec().extension_effort == 40.0


# ------------------------------------------------------------------ servers and crashes


def test_a_local_cluster_listens_on_loopback_only(client):
    from conftest import listening_addresses

    info = client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")
    ports = [int(info["address"].rsplit(":", 1)[1])]
    ports += [int(a.rsplit(":", 1)[1]) for a in info["workers"]]
    assert all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])
    dashboard = int(info["services"]["dashboard"])
    for port in ports + [dashboard]:
        assert listening_addresses(port) == {"127.0.0.1"}, port


def test_a_second_sweep_into_the_same_directory_is_refused(tmp_path):
    grid = make_grid("case_study", ["controller=smc"], "1")
    with sweep_lock(tmp_path):
        with pytest.raises(SweepError, match="another sweep is writing"):
            run_sweep(grid, tmp_path, None)
        result = subprocess.run([sys.executable, "-m", "emrm_drake", "sweep", "case_study",
                                 "--vary", "controller=smc", "--out", str(tmp_path)],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and "another sweep is writing" in result.stderr
        assert result.stderr.strip().count("\n") == 0


def test_duplicate_rows_count_once_and_are_removed(tmp_path):
    """A table written twice for one run (e.g. by two sweeps before the lock) is read and
    summarised with one row per run, and rewritten that way."""
    header = "controller,seed,status,error,final_position_error_m\n"
    (tmp_path / "results.csv").write_text(
        header + "smc,1,ok,,0.001\nsmc,1,ok,,0.001\nsmc,2,error,boom,\nsmc,2,ok,,0.003\n")
    table = ResultsTable(tmp_path / "results.csv", ["controller"])
    assert [(r["seed"], r["status"]) for r in table.rows] == [("1", "ok"), ("2", "ok")]
    assert len(rows_of(tmp_path / "results.csv")) == 2
    stats = group_stats(table.rows, ["controller"])
    assert stats[0]["runs"] == 2


def _slow_run(scenario):
    from emrm_drake.batch.sweep import case_study_metrics

    return case_study_metrics(scenario)


def test_a_run_past_its_time_limit_is_a_failed_row():
    grid = make_grid("case_study", [], "1", overrides={"duration": 5.0})
    result = sweep.execute(_slow_run, grid.scenario_text, grid.overrides(grid.runs()[0]),
                           time_limit_s=0.5)
    assert result["status"] == "error" and "RunTimeout" in result["error"]
    assert "wall-time limit of 0.5 s" in result["error"]


def test_a_killed_worker_loses_no_row_and_duplicates_none(tmp_path):
    """SIGKILL one worker process of a local cluster mid-sweep: Dask's nanny restarts it,
    its task runs again elsewhere, and every run is in the table once."""
    grid = make_grid("case_study", ["controller=smc,smc-boundary", SHORT], "1-3")
    with sweep.dask_client(None, 2) as c:
        pids = c.run(os.getpid)
        state = {"killed": False}

        def kill_one(row):
            if not state["killed"]:
                os.kill(next(iter(pids.values())), signal.SIGKILL)
                state["killed"] = True

        report = run_sweep(grid, tmp_path, c, on_result=kill_one)
    rows = rows_of(tmp_path / "results.csv")
    keys = [(r["controller"], r["duration"], r["seed"]) for r in rows]
    assert state["killed"] and len(keys) == len(set(keys)) == 6 == report.total
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) >= 5  # at most the killed worker's task may be recorded as lost


def test_a_sweep_through_a_separate_scheduler_and_workers(tmp_path):
    """The way a cluster user runs it: `dask scheduler` and `dask worker` as their own
    processes on 127.0.0.1, and `emrm sweep --scheduler`."""
    with dask_processes(18786 + os.getpid() % 1000,
                        ["--nworkers", "1", "--nthreads", "1"], settle_s=3) as (address, _):
        result = subprocess.run([sys.executable, "-m", "emrm_drake", "sweep", "case_study",
                                 "--vary", "controller=smc", "--duration", "0.1", "--seeds",
                                 "1-2", "--scheduler", address, "--out", str(tmp_path)],
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-1000:]
        rows = rows_of(tmp_path / "results.csv")
        assert sorted(r["seed"] for r in rows) == ["1", "2"]
        assert all(r["status"] == "ok" for r in rows)


def test_a_sweep_whose_cluster_lost_every_worker_stops_after_the_worker_timeout(tmp_path):
    """`dask scheduler` and one `dask worker --no-nanny` on 127.0.0.1; the worker is killed
    after the first row: the sweep stops after --worker-timeout with one line, exit 2, and
    keeps the rows done."""
    with dask_processes(19786 + os.getpid() % 1000,
                        ["--no-nanny", "--nthreads", "1"]) as (address, procs):
        sweep_cmd = subprocess.Popen(
            [sys.executable, "-m", "emrm_drake", "sweep", "case_study", "--vary",
             "controller=smc", "--duration", "0.1", "--seeds", "1-30", "--scheduler", address,
             "--worker-timeout", "2", "--out", str(tmp_path)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs.append(sweep_cmd)
        csv_path = tmp_path / "results.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and sweep_cmd.poll() is None:
            if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 2:
                break
            time.sleep(0.02)
        assert sweep_cmd.poll() is None, sweep_cmd.stderr.read()
        procs[1].kill()
        killed = time.monotonic()
        _, err = sweep_cmd.communicate(timeout=60)
        waited = time.monotonic() - killed
        lines = err.splitlines()
        assert sweep_cmd.returncode == 2, err[-2000:]
        assert all(line.startswith("sweep: ") for line in lines[:-1]), err[-2000:]  # progress
        assert lines[-1].startswith("emrm: error: no Dask worker for 2 s (--worker-timeout)")
        assert 2 <= waited < 20
        rows = rows_of(csv_path)
        assert 1 <= len(rows) < 30 and all(r["status"] == "ok" for r in rows)


def test_the_worker_timeout_is_bounded(tmp_path, capsys):
    code = main(["sweep", "case_study", "--worker-timeout", "0", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "--worker-timeout" in err

"""emrm tune: the objective, the search (on a synthetic run function with a known optimum,
in this process), its outputs (a gains snippet a scenario includes), a tiny real search
through a local Dask cluster, and one-line refusals."""

import csv
import functools
import json
import math

import pytest
from pydrake.common.yaml import yaml_load

from emrm_drake.batch import sweep, tuning
from emrm_drake.cli import main
from emrm_drake.experiments.scenario import load_scenario


def quadratic_bowl(k_ref, phi_ref, scenario):
    """Metrics with a known optimum: error is least at K = 2 K_ref(joint 0), chattering at
    phi = 0.5 phi_ref(joint 0) (the refs are bound with functools.partial)."""
    k, phi = scenario.control.switching_gain[0], scenario.control.boundary_layer[0]
    return {"rms_error_revolutes_rad": 1.0 + math.log10(k / (2.0 * k_ref)) ** 2,
            "rms_error_extensions_m": None,  # an arm of revolutes alone
            "chattering_tv_per_s": 2.0 + 3.0 * math.log10(phi / (0.5 * phi_ref)) ** 2,
            "final_position_error_m": 0.001 * scenario.seed}


def test_search_finds_a_known_optimum_and_writes_an_includable_snippet(tmp_path):
    problem = tuning.make_problem("case_study", "smc-boundary", "1-2", duration=0.5,
                                  chattering_weight=0.5)
    assert set(problem.params) == {"control.switching_gain", "control.boundary_layer"}
    k_ref = problem.references["control.switching_gain"]
    phi_ref = problem.references["control.boundary_layer"]
    assert len(k_ref) == len(phi_ref) == 7 and min(k_ref) > 0 and min(phi_ref) > 0
    problem.run_fn = functools.partial(quadratic_bowl, k_ref[0], phi_ref[0])
    result = tuning.tune(problem, tmp_path, None, generations=12, popsize=5, search_seed=3)
    base, best = result["baseline"], result["best"]
    # J(baseline) = 1 + w by construction; the best is never worse (baseline is DE's x0)
    assert base["objective"] == pytest.approx(1.5)
    assert best["objective"] <= base["objective"]
    kappa_k = best["variables"]["control.switching_gain"]
    kappa_phi = best["variables"]["control.boundary_layer"]
    assert kappa_k == pytest.approx(2.0, rel=0.1) and kappa_phi == pytest.approx(0.5, rel=0.1)
    # the objective by hand from the best row's means
    row = best["row"]
    assert set(result["scales"]["E0"]) == {"rms_error_revolutes_rad"}
    e0, c0 = result["scales"]["E0"]["rms_error_revolutes_rad"], result["scales"]["C0"]
    assert e0 == pytest.approx(1.0 + math.log10(0.5) ** 2)
    assert best["objective"] == pytest.approx(row["mean_rms_error_revolutes_rad"] / e0
                                              + 0.5 * row["mean_chattering_tv_per_s"] / c0)
    # history: one row per candidate, the same numbers as the JSON
    with open(tmp_path / "history.csv", newline="") as f:
        hist = list(csv.DictReader(f))
    assert len(hist) == result["evaluations"] == len(json.loads(
        (tmp_path / "history.json").read_text()))
    assert min(float(h["objective"]) for h in hist) == pytest.approx(best["objective"])
    # best_gains.yaml: scenario fields, the reference vectors times the multipliers
    snippet = yaml_load(data=(tmp_path / "best_gains.yaml").read_text())
    gains = snippet["control"]["switching_gain"]
    assert gains == pytest.approx([kappa_k * k for k in k_ref], rel=1e-5)
    grid = sweep.make_grid("case_study", ["controller=smc-boundary"], "1",
                           include=tmp_path / "best_gains.yaml")
    s = load_scenario(text=grid.scenario_text, **grid.overrides(grid.runs()[0]))
    assert s.control.switching_gain == pytest.approx(gains)
    assert s.control.boundary_layer == pytest.approx(snippet["control"]["boundary_layer"])
    tuned = load_scenario(tmp_path / "scenario_tuned.yaml")
    assert tuned.controller == "smc-boundary" and tuned.duration == 0.5
    assert tuned.control.switching_gain == pytest.approx(gains)
    assert (tmp_path / "history.png").stat().st_size > 0
    # the directory is a search's (its marker), which a later search may replace whole
    assert json.loads((tmp_path / ".emrm-tune.json").read_text())["kind"] == "tune"
    from emrm_drake.runtime.files import check_output_directory

    check_output_directory(tmp_path, "tune")


def test_tiny_real_search_on_a_local_cluster(tmp_path):
    problem = tuning.make_problem("case_study", "smc", "1-2", duration=0.2)
    with sweep.dask_client(None, 2) as client:
        result = tuning.tune(problem, tmp_path, client, generations=1, popsize=5)
    assert result["runs"] == 2 * result["evaluations"] and result["evaluations"] >= 6
    assert result["best"]["objective"] <= result["baseline"]["objective"]
    rows = json.loads((tmp_path / "history.json").read_text())
    assert all(r["failed_runs"] == 0 for r in rows)
    # the two halves of J are the normalised means (could be anything else if mis-wired)
    e0, c0 = result["scales"]["E0"], result["scales"]["C0"]
    assert set(e0) == {"rms_error_extensions_m", "rms_error_revolutes_rad"}
    for r in rows:
        error = (r["mean_rms_error_extensions_m"] / e0["rms_error_extensions_m"]
                 + r["mean_rms_error_revolutes_rad"] / e0["rms_error_revolutes_rad"]) / 2
        assert r["objective"] == pytest.approx(error + 0.5 * r["mean_chattering_tv_per_s"] / c0)
    # the gains matter: candidates differ in chattering
    assert len({round(r["mean_chattering_tv_per_s"], 6) for r in rows}) > 1


@pytest.mark.parametrize("args, needle", [
    (["--controller", "computed-torque"], "argument --controller: invalid choice"),
    (["--controller", "smc", "--param", "mu"], "--param 'mu': expected FIELD=LO:HI"),
    (["--controller", "smc", "--param", "mu=0.1"], "--param mu: '0.1' is not LO:HI"),
    (["--controller", "smc", "--param", "nope=1:2"], "unknown field 'nope'"),
    (["--controller", "smc", "--param", "K_m=2:1"], "--param K_m: need 0 < LO < HI"),
    (["--controller", "smc", "--param", "modules=1:2"], "is not a gain"),
    (["--controller", "smc", "--seeds", "x"], "--seeds: 'x' is not A-B"),
    (["--controller", "smc", "--param", "mu=0:1"], "need 0 < LO < HI"),
])
def test_bad_tune_arguments_are_one_line(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("emrm_drake.batch.sweep.run.dask_client",
                        lambda *a, **k: pytest.fail("cluster started"))
    rc = main(["tune", "case_study", *args, "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "t").exists()

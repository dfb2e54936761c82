"""Equal information for every way of planning (`information: sensed | nominal`), the
margins every method lowers to the start's clearance, and the plans that are not executed
(docs/planning.md, "Equal information")."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from emrm_drake import ArmSpec
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.systems.obstacles import SphereObstacle


def test_start_margin_is_the_margin_unless_the_start_is_closer():
    from emrm_drake.systems.drake_planning.params import START_FLOOR, START_SLACK, start_margin

    assert start_margin(0.008, 0.020) == 0.008
    assert start_margin(0.008, 0.005) == pytest.approx(0.005 - START_SLACK)
    assert start_margin(0.008, 0.0) == START_FLOOR  # in contact: the floor, not a negative


def test_the_model_geometry_gives_the_collision_checkers_distances_at_the_joints_fed():
    """The SceneGraph of `add_model_geometry`, posed by a state source, against Drake's
    SceneGraphCollisionChecker on the same arm: the same smallest distance, and another
    at another configuration (the pose follows the input)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from emrm_drake.systems.drake_planning.collision import CollisionModel
    from emrm_drake.systems.sensors import add_model_geometry

    spec = ArmSpec()
    rock = SphereObstacle(name="rock", radius=0.01, position=[0.05, 0.0, 0.30])
    checker = CollisionModel(spec, [rock])
    for q in (np.zeros(7), np.array([0.02, 0.3, 0.4, 0.01, -0.2, 0.3, 0.1])):
        builder = DiagramBuilder()
        source = builder.AddSystem(ConstantVectorSource(np.concatenate([q, np.zeros(7)])))
        port, geometries = add_model_geometry(builder, spec, [rock], source.get_output_port())
        builder.ExportOutput(port, "query")
        diagram = builder.Build()
        query = diagram.GetOutputPort("query").Eval(diagram.CreateDefaultContext())
        pairs = [p for p in query.ComputeSignedDistancePairwiseClosestPoints(0.2)
                 if (p.id_A in geometries) != (p.id_B in geometries)]  # arm to rock
        assert min(p.distance for p in pairs) == pytest.approx(checker.clearance(q, 0.2),
                                                               abs=1e-9)


def test_information_is_validated_in_one_line():
    with pytest.raises(ScenarioError, match=r"^information must be one of sensed, nominal"):
        load_scenario(scenario_path("case_study"), information="exact")


def test_under_nominal_the_ik_reads_the_nominal_arm_and_under_sensed_the_true_arm():
    """The same short run under both modes: the IK's sensed clearance differs (5 %
    perturbed lengths move the links), and under `nominal` it equals the nominal arm's
    distance at the measured joints, which the checker on the nominal arm gives."""
    from emrm_drake.experiments.case_study import build_case_study, simulate
    from emrm_drake.systems.drake_planning.collision import CollisionModel

    near = [{"name": "near", "shape": "sphere", "radius": 0.005,
             "position": [0.0, 0.0, 0.415]}]  # above the tip: the true arm is longer
    runs = {}
    for information in ("sensed", "nominal"):
        s = load_scenario(scenario_path("case_study"), information=information, duration=0.3,
                          obstacles=near)
        runs[information] = simulate(build_case_study(s))
    (m_s, a_s), (m_n, a_n) = runs["sensed"], runs["nominal"]
    assert m_s["information"] == "sensed" and m_n["information"] == "nominal"
    seen_s, seen_n = a_s["sensed_clearance"].min(axis=1), a_n["sensed_clearance"].min(axis=1)
    assert np.abs(seen_s - seen_n).max() > 1e-4
    nominal = CollisionModel(s.spec(), s.obstacles)
    k = len(a_n["t_diagnostic"]) // 2
    q = a_n["q"][np.searchsorted(a_n["t"], a_n["t_diagnostic"][k])]
    assert seen_n[k] == pytest.approx(min(nominal.clearance(q, 0.2), s.sensor_range), abs=2e-3)


def test_a_trajectory_that_would_end_too_late_is_not_executed_and_the_arm_holds():
    from emrm_drake.systems.drake_planning.motion import make_drake_motion

    spec = ArmSpec()
    rock = SphereObstacle(name="rock", radius=0.01, position=[0.05, 0.0, 0.30])
    goal = RigidTransform(forward_kinematics(spec, np.array([0.01, 2.5, 0.3, 0.01, 0.3, 0.3,
                                                             0.1])))
    v = spec.chain().velocity_limits
    motion, info = make_drake_motion("drake-trajopt", spec, [rock], goal, np.zeros(7), v,
                                     duration=1.0)
    assert info["planning_failure"] == "plan-too-long" and not info["planning_success"]
    assert motion.mode == "hold" and motion.trajectory is None
    motion, info = make_drake_motion("drake-trajopt", spec, [rock], goal, np.zeros(7), v,
                                     duration=30.0)
    assert info["planning_success"] and info["planning_failure"] is None
    assert motion.mode == "trajectory"


def test_drakes_motion_refuses_a_mode_without_its_trajectory():
    from emrm_drake.systems.drake_planning.collision import CollisionModel
    from emrm_drake.systems.drake_planning.motion import DrakeMotion

    model = CollisionModel(ArmSpec(), [])
    with pytest.raises(ValueError, match="mode must be one of servo, trajectory, hold"):
        DrakeMotion(model, RigidTransform(), np.zeros(7), np.ones(7), mode="trajectory")


def test_drakes_planners_plan_on_the_true_arm_when_sensed_and_the_nominal_when_not():
    from emrm_drake.arm.plant import uncertain_arm
    from emrm_drake.experiments.case_study import planning_spec

    s = load_scenario(scenario_path("case_study"))
    arm = uncertain_arm(s.spec(), s.uncertainty, s.seed)
    assert planning_spec(s, arm) is arm.true_spec
    assert planning_spec(load_scenario(scenario_path("case_study"), information="nominal"),
                         arm) is arm.nominal_spec


def test_a_sweep_over_a_suite_with_file_seeds_keeps_each_files_seed(tmp_path):
    from emrm_drake.batch.sweep.grid import SweepError, make_grid, parse_seeds

    for name, seed in (("a", 11), ("b", 12)):
        text = scenario_path("case_study").read_text().replace("seed: 1\n", f"seed: {seed}\n")
        assert f"seed: {seed}" in text
        (tmp_path / f"{name}.yaml").write_text(text)
    grid = make_grid(tmp_path, ["information=sensed,nominal"], "file")
    runs = grid.runs()
    assert len(runs) == 4 and {r.key()[-1] for r in runs} == {"file"}
    seeds = {r.values[0]: load_scenario(text=grid.text(r), **grid.overrides(r)).seed
             for r in runs}
    assert seeds == {"a": 11, "b": 12}
    with pytest.raises(SweepError, match="--seeds file is for emrm sweep"):
        parse_seeds("file")


def _two_mode_table(tmp_path):
    """A results.csv of a sweep over (scenario, planning, information) with file seeds."""
    from emrm_drake.batch.sweep.table import ResultsTable

    table = ResultsTable(tmp_path / "results.csv", ["scenario", "planning", "information"])
    runs = [("suite_m2_000", "potential-field", "sensed", "reach-and-hold"),
            ("suite_m2_001", "potential-field", "sensed", "reach-and-hold"),
            ("suite_m2_000", "potential-field", "nominal", "collision"),
            ("suite_m2_001", "potential-field", "nominal", "reach-and-hold"),
            ("suite_m2_000", "drake-diffik", "sensed", "trapped"),
            ("suite_m2_001", "drake-diffik", "sensed", "reach-and-hold"),
            ("suite_m2_000", "drake-diffik", "nominal", "reach-and-hold"),
            ("suite_m2_001", "drake-diffik", "nominal", "reach-and-hold")]
    for name, planning, information, outcome in runs:
        held = outcome == "reach-and-hold"
        table.append((name, planning, information, "file"), {"status": "ok", "error": "",
                     "metrics": {"outcome": outcome, "reach_and_hold": held,
                                 "reach_and_hold_position": held,
                                 "collision_steps": 3 if outcome == "collision" else 0,
                                 "touch_steps": 0}})
    return tmp_path


def test_suite_report_selects_one_information_mode_and_writes_its_rates(tmp_path, capsys):
    import json

    from emrm_drake.cli import main

    d = _two_mode_table(tmp_path / "sweep")
    out = tmp_path / "report"
    assert main(["suite-report", str(d), "--suite", "runs/test_suite", "--only",
                 "information=nominal", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| potential-field + OCA-IK (goal-aware) | 2 | 2 | 1/2 (50 %)" in printed
    assert "information=" not in printed.split("## ")[0]  # one mode: not in the names
    rates = json.loads((out / "rates.json").read_text())["rates"]
    assert rates["drake-diffik"]["2"]["held"] == 2
    assert rates["potential-field + OCA-IK (goal-aware)"]["2"]["collisions"] == 1
    md = (out / "suite_report.md").read_text()
    # a run that kept its file's seed is reproduced without --seed, the selected mode set
    assert ("`emrm simulate runs/test_suite/suite_m2_000.yaml --set planning=potential-field "
            "--set information=nominal`") in md
    assert (out / "planning_suite.png").stat().st_size > 0
    assert main(["suite-report", str(d), "--only", "information=exact"]) == 2
    assert "no run of these sweeps has information=exact" in capsys.readouterr().err
    assert main(["suite-report", str(d), "--only", "information"]) == 2
    assert "is not FIELD=VALUE" in capsys.readouterr().err


def _rates_file(d, field, diffik):
    import json

    d.mkdir(parents=True, exist_ok=True)
    cell = lambda held, lo, hi: {"runs": 60, "held": held, "held_position": held,
                                 "interval": [lo, hi], "collisions": 0, "touches": 0}
    rates = {}
    for mode in ("sensed", "nominal"):
        rates[f"potential-field + OCA-IK (goal-aware), information={mode}"] = {"2": cell(*field)}
        rates[f"drake-diffik, information={mode}"] = {"2": cell(*diffik)}
    (d / "rates.json").write_text(json.dumps({"rates": rates}))
    return d


@pytest.mark.parametrize("field, diffik, verdict", [
    ((57, 0.86, 0.98), (40, 0.54, 0.77), "holds"),
    ((50, 0.72, 0.91), (53, 0.77, 0.94), "holds within these conditions"),  # overlapping
    ((30, 0.38, 0.62), (57, 0.86, 0.98), "refuted"),  # Drake's interval above the field's
])
def test_the_reports_planning_verdict_reads_the_intervals(tmp_path, field, diffik, verdict):
    from emrm_drake.cli.report import _planning_findings

    (finding,) = _planning_findings(_rates_file(tmp_path / "r", field, diffik))
    assert finding.verdict == verdict and "sensed: potential-field + OCA-IK" in finding.evidence


def test_the_suite_command_gives_each_file_its_seed_and_the_pose_tolerance(tmp_path, capsys):
    from emrm_drake.cli import main
    from emrm_drake.experiments.suite import run_seed

    own, fixed = tmp_path / "own", tmp_path / "fixed"
    assert main(["suite", "--modules", "2", "--count", "1", "--seed", "3", "--out",
                 str(own)]) == 0
    assert "--seeds file" in capsys.readouterr().out
    s = load_scenario(own / "suite_m2_000.yaml")
    assert s.seed == run_seed(2, 0, 3) and s.goal.orientation_tolerance == 5.0
    assert main(["suite", "--modules", "2", "--count", "1", "--seed", "3", "--run-seed", "1",
                 "--orientation-tolerance", "0", "--out", str(fixed)]) == 0
    s = load_scenario(fixed / "suite_m2_000.yaml")
    assert s.seed == 1 and s.goal.orientation_tolerance is None

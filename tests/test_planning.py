"""Beyond the dissertation's planner: the generated suite, the reach-and-hold outcome, and Drake's
planners as the yardstick (docs/planning.md)."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.math import RigidTransform

from emrm_drake.arm.spec import ArmSpec
from emrm_drake.cli import main
from emrm_drake.experiments.scenario import load_scenario, scenario_path
from emrm_drake.mechanics.kinematics import forward_kinematics, pose_and_jacobians
from emrm_drake.systems.obstacles import SphereObstacle


@pytest.fixture(scope="module")
def suite():
    from emrm_drake.experiments.suite import suite_files

    return suite_files(modules=(2, 3), count=6, seed=7)


def test_the_same_seed_writes_the_same_suite_and_another_seed_another(suite):
    from emrm_drake.experiments.suite import suite_scenario

    assert sorted(suite) == [f"suite_m{m}_{k:03d}.yaml" for m in (2, 3) for k in range(6)]
    again = suite_scenario(3, 4, 7)
    assert load_scenario(text=suite["suite_m3_004.yaml"]).goal == load_scenario(
        text=f"name: x\ngoal: {again['goal']}\n").goal
    other = suite_scenario(3, 4, 8)
    assert other["goal"] != again["goal"]


def test_suite_scenarios_are_valid_reachable_and_clear(suite):
    """Each file loads and starts clear (the generator checks with Drake); its goal is
    reachable by an arm 5 % short at the goal orientation, 40 to 160 mm from the start
    tip, and clear of every obstacle by the tolerance ball and the tool's half-width."""
    from emrm_drake.experiments.case_study import goal_pose, goal_reach_shortfall
    from emrm_drake.experiments.suite import SUITE_SHAPES, SuiteParams, _short_arm
    from emrm_drake.systems.planner import PlannerParams

    p, shapes = SuiteParams(), set()
    for text in suite.values():
        s = load_scenario(text=text)
        start = forward_kinematics(s.spec(), s.q0())[:3, 3]
        goal = np.asarray(s.goal.position)
        assert p.min_distance - 1e-6 <= np.linalg.norm(goal - start) <= p.max_distance + 1e-6
        assert goal_reach_shortfall(_short_arm(s.spec(), 0.05), goal_pose(s)) <= -p.reach_margin
        assert 1 <= len(s.obstacles) <= 4
        for ob in s.obstacles:
            shapes.add(ob.shape)
            assert float(ob.distance(goal)[0]) >= (s.goal_tolerance
                                                   + PlannerParams().clearance_margin)
        assert s.disturbance == "eq79" and s.uncertainty == 0.05
        assert (s.sliding_slope, s.planner.tangent_release, s.ik.rotation_weight) == (
            p.sliding_slope, p.tangent_release, p.rotation_weight)
    assert shapes == set(SUITE_SHAPES)


# sha256 of suite_files(modules=(2, 3), count=4, seed=0, fixed_run_seed=1) without an
# orientation tolerance, as first written (the development suite): a change to the
# obstacle code, or a shape added, must leave every generated file as it was
SUITE_SHA256 = {
    "suite_m2_000.yaml": "2963e3cec50315faccaa628fa9b6a31965be85081d957860377ad43a3c78c7cb",
    "suite_m2_001.yaml": "5a146b6c9d8b77600c7544051ecf74329a20e1299f3f54a64844eea4525b7cf8",
    "suite_m2_002.yaml": "050bb428fc36734726bc5173c1b6927915929f3afd060eb93295c71ab39696ff",
    "suite_m2_003.yaml": "eb029d485f2a380d337d4c54566f685f3ca1c3ef14b65414db764a5d90a077b5",
    "suite_m3_000.yaml": "3e619fd1e02798450a921c62f39f102c5ab92b6fc5499b89a48fbb7fcf879288",
    "suite_m3_001.yaml": "51ff4d1b41e3902e7bb9f17b1ec05404e0bc8a76f37437b30cbe70093c1e3829",
    "suite_m3_002.yaml": "4f69ad131994330c801d656ef54bef4f21c3726bf8388c0cb7dbdbcec53eaaf2",
    "suite_m3_003.yaml": "df4c70a26dae65ee4f7ce5ab8025f02fdc753056cde87e0ada1d56726195d9d5",
}


def test_a_generated_suite_is_the_same_file_for_file():
    import hashlib

    from emrm_drake.experiments.suite import suite_files

    from emrm_drake.experiments.suite import SuiteParams

    files = suite_files(modules=(2, 3), count=4, seed=0, fixed_run_seed=1,
                        params=SuiteParams(orientation_tolerance=None))
    assert {n: hashlib.sha256(t.encode()).hexdigest() for n, t in files.items()} == SUITE_SHA256


def test_each_file_of_a_suite_draws_its_own_run_seed_and_the_same_again():
    from emrm_drake.experiments.suite import run_seed

    seeds = {(m, k): run_seed(m, k, 2027) for m in (2, 3, 4, 6) for k in range(60)}
    assert len(set(seeds.values())) == len(seeds)  # 240 files, 240 arms and disturbances
    assert seeds == {(m, k): run_seed(m, k, 2027) for m in (2, 3, 4, 6) for k in range(60)}
    assert run_seed(2, 0, 2027) != run_seed(2, 0, 0)


def test_a_suite_directory_sweeps_like_one_scenario(tmp_path, suite):
    from emrm_drake.batch.sweep import make_grid

    for name, text in list(suite.items())[:3]:
        (tmp_path / name).write_text(text)
    grid = make_grid(tmp_path, ["controller=smc,belbic-smc"], "1-2", overrides={"duration": 0.2})
    assert grid.fields == ["scenario", "controller"]
    runs = grid.runs()
    assert len(runs) == 3 * 2 * 2
    r = runs[0]
    assert load_scenario(text=grid.text(r), **grid.overrides(r)).name == r.values[0]
    assert "scenario" not in grid.overrides(r) and grid.overrides(r)["duration"] == 0.2


def test_the_suite_command_writes_files_that_load(tmp_path, capsys):
    from emrm_drake.cli import main

    out = tmp_path / "suite"
    assert main(["suite", "--modules", "2", "--count", "2", "--seed", "3", "--out", str(out)]) == 0
    files = sorted(p.name for p in out.glob("*.yaml"))
    assert files == ["suite_m2_000.yaml", "suite_m2_001.yaml"]
    for f in files:
        load_scenario(out / f)
    assert main(["suite", "--modules", "2,11", "--out", str(tmp_path / "x")]) == 2
    assert "1..10" in capsys.readouterr().err and not (tmp_path / "x").exists()


# ------------------------------------------------------------------ Drake's planners


@pytest.fixture(scope="module")
def model():
    from emrm_drake.systems.drake_planning.collision import CollisionModel

    rock = SphereObstacle(name="rock", radius=0.01, position=[0.05, 0.0, 0.30])
    return CollisionModel(ArmSpec(), [rock])


def test_collision_model_clearance_is_the_distance_to_the_rock(model):
    """Straight arm, 30 mm square links centred on z: a sphere of 10 mm radius at 50 mm
    from the axis, level with module 2's lower link, is 50 - 15 - 10 = 25 mm away."""
    assert model.clearance(np.zeros(model.n)) == pytest.approx(0.025, abs=1e-6)


@pytest.fixture(scope="module")
def plan(model):
    """Drake's goal configuration and trajectory for a pose behind the rock: (goal, q_goal,
    goal IK ok, trajectory, trajectory ok)."""
    from emrm_drake.systems.drake_planning.params import DrakeMotionParams
    from emrm_drake.systems.drake_planning.trajopt import plan_trajectory, solve_goal_configuration

    spec = ArmSpec()
    q_true = np.array([0.01, 2.5, 0.3, 0.01, 0.3, 0.3, 0.1])  # zeros is a poor seed here
    goal = RigidTransform(forward_kinematics(spec, q_true))
    q_goal, ok = solve_goal_configuration(model, goal, np.zeros(7), 0.004)
    traj, ok_traj = plan_trajectory(model, np.zeros(7), q_goal, DrakeMotionParams(),
                                    spec.chain().velocity_limits)
    return goal, q_goal, ok, traj, ok_traj


def test_goal_configuration_and_trajectory_are_collision_free_and_exact(model, plan):
    from emrm_drake.systems.drake_planning.params import DrakeMotionParams

    goal, q_goal, ok, traj, ok_traj = plan
    assert ok
    X = forward_kinematics(ArmSpec(), q_goal)
    assert np.abs(X[:3, 3] - goal.translation()).max() <= 5e-4 + 1e-9  # the box constraint
    assert model.clearance(q_goal) >= 0.004 - 1e-6
    p = DrakeMotionParams()
    assert ok_traj
    np.testing.assert_allclose(traj.value(traj.start_time()).ravel(), 0.0, atol=1e-6)
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel(), q_goal, atol=1e-6)
    samples = np.linspace(traj.start_time(), traj.end_time(), p.trajectory_samples)
    assert min(model.clearance(traj.value(t).ravel()) for t in samples) >= \
        p.trajectory_clearance - 1e-5


def test_drakes_servo_moves_toward_the_pose_and_keeps_its_safety_distance(model):
    """Rolled out on the nominal model: the tip closes on a reachable pose behind the rock
    and the arm's clearance never drops below the collision constraint's safety distance."""
    from emrm_drake.systems.drake_planning.diffik import DiffIkServo
    from emrm_drake.systems.drake_planning.params import DrakeMotionParams

    p = DrakeMotionParams()
    servo = DiffIkServo(model, p)
    q = np.zeros(model.n)
    target = RigidTransform(forward_kinematics(ArmSpec(), np.array(
        [0.0, 0.0, 0.4, 0.0, 0.0, 0.3, 0.0])))  # bent toward the rock (+x)
    start = np.linalg.norm(model.tip_pose(q)[:3, 3] - target.translation())
    clearances = []
    for _ in range(300):
        q = q + servo.velocity(q, target, np.zeros(model.n)) * p.period
        clearances.append(model.clearance(q))
    assert np.linalg.norm(model.tip_pose(q)[:3, 3] - target.translation()) < 0.5 * start
    assert min(clearances) >= p.safety_distance - 5e-4


@pytest.mark.parametrize("planning", ["drake-diffik", "drake-trajopt", "trajopt-guided"])
def test_a_closed_loop_runs_on_drakes_motion(planning):
    from emrm_drake.experiments.case_study import run_scenario

    s = load_scenario(scenario_path("reach_left"), planning=planning, duration=0.3)
    m = run_scenario(s, None, replay=False, plots=False)
    if planning == "trajopt-guided":  # no plan can end a second before a 0.3 s run: the field
        assert m["planning"] == planning and not m["planning_success"]
        assert m["planning_time_s"] == 0.0 and m["planning_failure"] == "plan-too-long"
    else:
        assert m["planning"] == planning and m["planning_time_s"] > 0
    # 0.3 s is shorter than the 0.5 s hold: on its way, or lost, never held
    assert m["min_obstacle_distance_m"] > 0 and m["outcome"] in (
        "timeout", "drift", "trapped", "no-plan")
    assert m["touch_steps"] == m["collision_steps"] == 0
    assert 0 < m["path_length_ratio"] < 10


def test_the_guide_plays_the_plans_tip_path_and_posture_one_period_ahead(model, plan):
    """What the OCA-IK reads at t is the plan at t + h: the nominal tip pose, its twist
    J qdot, and [q; qdot]; past the plan's end, the goal at rest."""
    from emrm_drake.systems.drake_planning.guide import TrajectoryGuide

    spec = ArmSpec()
    goal, q_goal, ok, traj, ok_traj = plan
    assert ok and ok_traj
    h = 0.01
    guide = TrajectoryGuide(model, traj, goal, h)
    context = guide.CreateDefaultContext()
    dq = traj.MakeDerivative()
    for t in (0.0, 0.37, h * (int(traj.end_time() / h) - 2)):  # the IK reads at k h
        context.SetTime(t)
        q, v = traj.value(t + h).ravel(), dq.value(t + h).ravel()
        X, J, _ = pose_and_jacobians(spec, q)
        pose = guide.GetOutputPort("desired_pose").Eval(context).GetAsMatrix4()
        np.testing.assert_allclose(pose, X, atol=1e-9)
        np.testing.assert_allclose(guide.GetOutputPort("desired_spatial_velocity").Eval(context),
                                   J @ v, atol=1e-9)
        np.testing.assert_allclose(guide.GetOutputPort("posture").Eval(context),
                                   np.concatenate([q, v]), atol=1e-12)
    context.SetTime(traj.end_time() + 1.0)
    np.testing.assert_allclose(guide.GetOutputPort("desired_pose").Eval(context).GetAsMatrix4(),
                               goal.GetAsMatrix4(), atol=0)
    assert not guide.GetOutputPort("desired_spatial_velocity").Eval(context).any()
    np.testing.assert_allclose(guide.GetOutputPort("posture").Eval(context)[:7], q_goal, atol=1e-6)


LOCAL_MINIMUM = """
name: suite_m3_006
modules: 3
lift_margin: 2.0
uncertainty: 0.05
seed: 1
goal: {position: [-0.088794, -0.007461, 0.595292], rpy: [0.508799, 0.354251, 0.200808]}
obstacles:
  - {name: obstacle1, shape: box, position: [-0.034571, -0.003405, 0.178528], size: [0.010328, 0.010488, 0.016541], rpy: [1.78652, -0.242352, -1.24324]}
  - {name: obstacle2, shape: box, position: [-0.029087, 0.003283, 0.583071], size: [0.015764, 0.017532, 0.015086], rpy: [-1.116661, 1.032207, 2.306881]}
  - {name: obstacle3, shape: box, position: [-0.040167, 0.047913, 0.552436], size: [0.016713, 0.018495, 0.012858], rpy: [-2.334834, 1.953994, -0.375255]}
disturbance: eq79
controller: belbic-smc
sliding_slope: 160.0
duration: 4.5
planner: {tangent_release: clear-path}
ik: {rotation_weight: 0.0001}
"""


def test_a_local_minimum_of_the_field_is_left_along_drakes_plan():
    """suite_m3_006: obstacle tasks hold the links of the field's arm and its tip never
    comes near the goal (the field's local minimum, docs/planning.md); tracking Drake's
    collision-free plan, slowed to the guide's tip speeds, through the same OCA-IK and
    controller, the arm reaches and holds, clear of every obstacle."""
    from emrm_drake.experiments.case_study import run_scenario

    base = load_scenario(text=LOCAL_MINIMUM)
    field = run_scenario(base, None, replay=False, plots=False)
    guided = run_scenario(dataclasses.replace(base, planning="trajopt-guided"), None,
                          replay=False, plots=False)
    assert field["final_position_error_m"] > 0.03 and not field["reached_goal"]
    assert guided["planning_success"] and guided["outcome"] == "reach-and-hold"
    assert guided["collision_steps"] == guided["touch_steps"] == 0
    assert guided["min_obstacle_distance_m"] > 0.003


def test_a_plan_is_played_no_faster_than_the_guides_tip_speeds(model, plan):
    from emrm_drake.systems.drake_planning.guide import tip_time_scale

    spec = ArmSpec()
    traj = plan[3]
    k = tip_time_scale(model, traj, 0.01, 0.1)
    assert k > 1  # the planned path is faster than that
    dq = traj.MakeDerivative()
    speeds = []
    for t in np.linspace(traj.start_time(), traj.end_time(), 400):
        q, v = traj.value(t).ravel(), dq.value(t).ravel() / k
        _, J, _ = pose_and_jacobians(spec, q)
        speeds.append((np.linalg.norm((J @ v)[3:]) / 0.01, np.linalg.norm((J @ v)[:3]) / 0.1))
    assert np.max(speeds) == pytest.approx(1.0, abs=0.02)  # at the limit, at its peak


def test_confined_duct_is_out_of_a_two_module_arms_reach():
    from emrm_drake.experiments.case_study import build_case_study, check_geometry
    from emrm_drake.experiments.scenario import ScenarioError

    s = load_scenario(scenario_path("confined_duct"))
    assert s.modules == 6 and len(s.obstacles) == 5
    check_geometry(build_case_study(s))  # starts clear of the duct
    short = dataclasses.replace(s, modules=2, lift_margin=0.0)
    with pytest.raises(ScenarioError, match="outside the arm's reach"):
        check_geometry(build_case_study(short))


@pytest.mark.parametrize("k, n, interval", [(0, 10, (0.0, 0.2775)), (10, 10, (0.7225, 1.0)),
                                             (5, 10, (0.2366, 0.7634)), (0, 0, (0.0, 1.0))])
def test_wilson_interval_has_the_known_values(k, n, interval):
    from emrm_drake.batch.suite_report import wilson_interval

    assert wilson_interval(k, n) == pytest.approx(interval, abs=1e-4)


def test_wilson_interval_narrows_with_the_runs_and_widens_with_z():
    from emrm_drake.batch.suite_report import share_cell, wilson_interval

    lo30, hi30 = wilson_interval(15, 30)
    lo10, hi10 = wilson_interval(5, 10)
    assert lo10 < lo30 < 0.5 < hi30 < hi10
    lo, hi = wilson_interval(5, 10, z=2.576)  # 99 %
    assert lo < lo10 and hi > hi10
    assert share_cell(27, 30) == "27/30 (90 %) [74-97 %]"


def _suite_table(tmp_path, runs):
    """A results.csv of one sweep over (scenario, planning); `runs`: (scenario, planning,
    metrics) with the reach-and-hold columns filled from the outcome."""
    from emrm_drake.batch.sweep.table import ResultsTable
    from emrm_drake.batch.suite_report import load_rows

    table = ResultsTable(tmp_path / "results.csv", ["scenario", "planning"])
    for name, planning, metrics in runs:
        held = metrics["outcome"] == "reach-and-hold"
        table.append((name, planning, "1"), {"status": "ok", "error": "", "metrics": {
            "reach_and_hold": held, "touch_steps": 0, "collision_steps": 0,
            "reach_and_hold_position": held or metrics["outcome"] == "orientation",
            "time_to_goal_s": 2.0, "final_position_error_m": 0.001,
            "min_obstacle_distance_m": 0.006, **metrics}})
    return load_rows([tmp_path])


def test_suite_report_counts_classes_and_gives_each_failure_its_command(tmp_path):
    from emrm_drake.batch.suite_report import failures_markdown, planning_table

    rows = _suite_table(tmp_path, [
        ("suite_m2_000", "drake-diffik", {"outcome": "reach-and-hold"}),
        ("suite_m2_001", "drake-diffik", {"outcome": "collision", "collision_steps": 4,
                                          "touch_steps": 2}),
        ("suite_m2_002", "drake-diffik", {"outcome": "touch", "touch_steps": 3}),
        ("suite_m2_003", "drake-diffik", {"outcome": "orientation"}),
        ("suite_m3_000", "drake-diffik", {"outcome": "drift"}),
        # a planned method whose planning failed: its failure, whatever the field then did
        ("suite_m3_001", "drake-diffik", {"outcome": "no-plan", "planning_failure": "no-plan"}),
    ])
    md = planning_table(rows)
    assert "| reach and hold (pose) | reach and hold (position) | touch-free / collision-free |" \
        in md
    assert ("| drake-diffik | 2 | 4 | 1/4 (25 %) [5-70 %] | 2/4 (50 %) [15-85 %] | 2/4 / 3/4 |"
            in md)
    assert "| collision 1, touch 1, orientation 1 |" in md
    assert "| drake-diffik | 3 | 2 | 0/2 (0 %) [0-66 %] | 0/2 (0 %) [0-66 %] | 2/2 / 2/2 |" in md
    assert "| no-plan 1, drift 1 |" in md
    fails = failures_markdown(rows, "runs/suite")
    assert "suite_m2_000" not in fails and "suite_m2_003" in fails and "suite_m3_001" in fails
    assert ("`emrm simulate runs/suite/suite_m2_001.yaml --seed 1 --set planning=drake-diffik`"
            in fails)
    assert "make them first with the `emrm suite` command" in fails  # no suite.json known


def test_the_failures_name_the_command_that_writes_the_suite(tmp_path):
    """The commands read the suite's files, which are generated: the report names the
    `emrm suite` that writes them, rebuilt from suite.json, and that command writes the
    same manifest again."""
    from emrm_drake.batch.suite_report import failures_markdown, suite_manifest
    from emrm_drake.experiments.suite import suite_command

    rows = _suite_table(tmp_path / "sweep", [
        ("suite_m2_001", "drake-diffik", {"outcome": "collision", "collision_steps": 4})])
    made = tmp_path / "made"
    assert main(["suite", "--modules", "2", "--count", "1", "--seed", "5", "--run-seed", "3",
                 "--orientation-tolerance", "0", "--out", str(made)]) == 0
    manifest = json.loads((made / "suite.json").read_text())
    command = suite_command(manifest, tmp_path / "again")
    assert command == (f"emrm suite --modules 2 --count 1 --seed 5 --run-seed 3 "
                       f"--orientation-tolerance 0 --out {tmp_path / 'again'}")
    assert main(command.split()[1:]) == 0
    assert json.loads((tmp_path / "again" / "suite.json").read_text()) == manifest
    fails = failures_markdown(rows, str(made), manifest=suite_manifest(made, [tmp_path]))
    assert f"`emrm suite --modules 2 --count 1 --seed 5 --run-seed 3 --orientation-tolerance " \
           f"0 --out {made}` writes them." in fails
    # kept beside committed results (the parent folder of the sweeps), the suite not there
    (tmp_path / "suite.json").write_text(json.dumps(manifest))
    assert suite_manifest(tmp_path / "missing", [tmp_path / "sweep"]) == manifest
    manifest["params"]["max_turn"] = 0.5  # not a command-line parameter
    assert suite_command(manifest, "x") is None


def test_suite_plot_draws_the_pose_rate_with_its_wilson_interval(tmp_path):
    from emrm_drake.batch.suite_report import planning_figure, wilson_interval

    rows = _suite_table(tmp_path, [
        ("suite_m2_000", "drake-diffik", {"outcome": "reach-and-hold"}),
        ("suite_m2_001", "drake-diffik", {"outcome": "collision", "collision_steps": 4}),
        ("suite_m3_000", "drake-diffik", {"outcome": "orientation"})])
    ax = planning_figure(rows).axes[0]
    assert [b.get_height() for b in ax.patches] == [50.0, 0.0]  # 2 and 3 modules
    assert [t.get_text() for t in ax.texts] == ["1x"]
    from matplotlib.container import BarContainer

    (bars,) = [c for c in ax.containers if isinstance(c, BarContainer)]
    segments = bars.errorbar.lines[2][0].get_segments()
    for seg, (k, n) in zip(segments, [(1, 2), (0, 1)]):
        lo, hi = wilson_interval(k, n)
        assert sorted(seg[:, 1]) == pytest.approx([100 * lo, 100 * hi])


def test_suite_report_gives_each_value_of_another_varied_field_its_row(tmp_path):
    from emrm_drake.batch.sweep.table import ResultsTable
    from emrm_drake.batch.suite_report import load_rows, planning_table

    table = ResultsTable(tmp_path / "results.csv", ["scenario", "sliding_slope"])
    for name, slope, outcome in [("suite_m4_000", "10.0", "drift"),
                                 ("suite_m4_000", "160.0", "reach-and-hold")]:
        table.append((name, slope, "1"), {"status": "ok", "error": "", "metrics": {
            "outcome": outcome, "collision_steps": 0}})
    md = planning_table(load_rows([tmp_path]))
    assert "| potential-field + OCA-IK (goal-aware), sliding_slope=10.0 | 4 | 1 | 0/1" in md
    assert "| potential-field + OCA-IK (goal-aware), sliding_slope=160.0 | 4 | 1 | 1/1" in md


def test_simulate_sets_fields_and_refuses_a_bad_one(tmp_path, capsys):
    from emrm_drake.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "case_study", "--duration", "0.05", "--no-replay",
                 "--set", "planner.repulsion=khatib", "--set", "ik.calibration=measured",
                 "--out", str(out)]) == 0
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["repulsion"] == "khatib"
    assert main(["simulate", "case_study", "--set", "planner.repulsion=nope",
                 "--out", str(tmp_path / "x")]) == 2
    assert "planner.repulsion must be one of" in capsys.readouterr().err
    assert main(["simulate", "case_study", "--set", "seed=2", "--out", str(tmp_path / "x")]) == 2
    assert "--seed" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_drake_log_level_is_scoped_and_restored():
    import logging

    from emrm_drake.runtime.drake_log import drake_log_level

    logger = logging.getLogger("drake")
    before = logger.level
    with drake_log_level(logging.ERROR):
        assert logger.level == logging.ERROR
        with drake_log_level(logging.WARNING):  # never louder than the enclosing scope
            assert logger.level == logging.ERROR
    assert logger.level == before
    with pytest.raises(RuntimeError), drake_log_level(logging.ERROR):
        raise RuntimeError
    assert logger.level == before


def test_drakes_servo_keeps_the_qp_solvers_output_and_its_failures_quiet(model, capfd,
                                                                         caplog):
    """OSQP's polish step printf's a line to the C stdout (not Drake's logger) on most
    solves from this start, and a QP that fails (the start inside the safety distance)
    logs a WARNING through Drake's logger: neither reaches the process's output, and the
    logger's level is back after the call."""
    import ctypes
    import logging

    from emrm_drake.systems.drake_planning.collision import CollisionModel
    from emrm_drake.systems.drake_planning.diffik import DiffIkServo
    from emrm_drake.systems.drake_planning.params import DrakeMotionParams

    servo = DiffIkServo(model, DrakeMotionParams())
    target = RigidTransform(forward_kinematics(ArmSpec(), np.zeros(7)))  # straight up
    touching = CollisionModel(ArmSpec(), [SphereObstacle(name="rock", radius=0.01,
                                                         position=[0.03, 0.0, 0.30])])
    stuck = DiffIkServo(touching, DrakeMotionParams())
    with caplog.at_level(logging.INFO, logger="drake"):
        for _ in range(3):
            assert np.abs(servo.velocity(np.full(7, 0.05), target, np.zeros(7))).max() > 0
        np.testing.assert_array_equal(stuck.velocity(np.zeros(7), target, np.zeros(7)), 0.0)
    ctypes.CDLL(None).fflush(None)  # C stdio buffers what it prints to a file
    out = capfd.readouterr().out
    assert "Polishing" not in out and out == ""
    assert not [r for r in caplog.records if r.name == "drake"]
    assert logging.getLogger("drake").level == logging.INFO


# ------------------------------------------------------------------ OMPL's planner


@pytest.fixture(scope="module")
def ompl_case():
    """A two-module arm bending toward q_goal, with a rock where the straight joint line
    puts its tip halfway: (model, q0, q_goal, OMPL's waypoints at 8 mm, their info)."""
    pytest.importorskip("ompl")
    from emrm_drake.systems.drake_planning.collision import CollisionModel
    from emrm_drake.systems.drake_planning.ompl_plan import plan_ompl_path

    q0, q_goal = np.zeros(7), np.array([0.01, 0.3, 0.6, 0.01, 0.0, 0.3, 0.0])
    halfway = forward_kinematics(ArmSpec(), 0.5 * (q0 + q_goal))[:3, 3]
    rock = SphereObstacle(name="rock", radius=0.01, position=[float(x) for x in halfway])
    model = CollisionModel(ArmSpec(), [rock])
    waypoints, info = plan_ompl_path(model, q0, q_goal, 0.008, 5.0, seed=0)
    return model, q0, q_goal, waypoints, info


def _along(waypoints, per_segment=400):
    """Points every 1/per_segment of each straight segment, both ends included."""
    s = np.linspace(0.0, 1.0, per_segment + 1)[:, None]
    return np.vstack([a + s * (b - a) for a, b in zip(waypoints[:-1], waypoints[1:])])


def test_ompls_path_keeps_the_clearance_where_the_straight_line_hits_the_rock(ompl_case):
    """Every point along the path's straight segments keeps the 8 mm margin on Drake's
    checker, within the bound of the re-check's step (RECHECK_STEP of motion between
    checked states: half of it from an obstacle, all of it from the arm itself); the
    straight line from q0 to q_goal runs the tip through the rock."""
    from emrm_drake.systems.drake_planning.ompl_plan import RECHECK_STEP

    model, q0, q_goal, waypoints, info = ompl_case
    assert waypoints is not None, info
    np.testing.assert_array_equal(waypoints[0], q0)
    np.testing.assert_array_equal(waypoints[-1], q_goal)
    lo, hi = model.plant.GetPositionLowerLimits(), model.plant.GetPositionUpperLimits()
    assert np.all(waypoints >= lo) and np.all(waypoints <= hi)
    assert min(model.clearance(q) for q in _along(waypoints)) >= 0.008 - RECHECK_STEP
    assert min(model.clearance(q) for q in _along([q0, q_goal])) < 0.0


def test_the_timed_path_stays_on_its_segments_at_rest_at_each_knot_within_the_limits(ompl_case):
    """Rest to rest along each segment: every sample lies on its segment, the velocity is
    zero at every knot and at most the fraction of the speed limits, the acceleration at
    most the bound, which a short segment reaches (stretched for it, not for speed)."""
    from emrm_drake.systems.drake_planning.ompl_plan import rest_to_rest_trajectory

    model, q0, q_goal, waypoints, _ = ompl_case
    waypoints = np.vstack([waypoints[:1], waypoints[:1] + 0.004, waypoints[1:]])  # a short one
    limits, fraction, a_max = ArmSpec().chain().velocity_limits, 0.8, 8.0
    traj = rest_to_rest_trajectory(waypoints, limits, fraction, a_max)
    dq, ddq = traj.MakeDerivative(), traj.MakeDerivative(2)
    breaks = np.array(traj.get_segment_times())
    assert len(breaks) == len(waypoints) and traj.start_time() == 0.0
    for i, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:])):
        np.testing.assert_allclose(traj.value(breaks[i]).ravel(), a, atol=1e-12)
        d = (b - a) / np.linalg.norm(b - a)
        for t in np.linspace(breaks[i], breaks[i + 1], 101):  # the midpoint: peak speed
            off = traj.value(t).ravel() - a
            np.testing.assert_allclose(off - (off @ d) * d, 0.0, atol=1e-9)
            assert -1e-9 <= off @ d <= np.linalg.norm(b - a) + 1e-9
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel(), waypoints[-1], atol=1e-12)
    for t in breaks:
        np.testing.assert_allclose(dq.value(t).ravel(), 0.0, atol=1e-12)
    times = np.linspace(traj.start_time(), traj.end_time(), 4001)
    v = np.abs(np.array([dq.value(t).ravel() for t in times]))
    assert np.all(v <= fraction * limits * (1 + 1e-9))
    assert v.max(axis=0).max() / (fraction * limits.max()) > 0.95  # at the limit somewhere
    a = np.abs(np.hstack([ddq.value(t) for t in breaks[:-1]]))  # the peaks: at the knots
    assert a.max() <= a_max * (1 + 1e-9) and a[:, 0].max() == pytest.approx(a_max)


def test_the_smooth_path_keeps_the_margin_and_toppra_keeps_every_limit(ompl_case):
    """OMPL's waypoints as one spline timed by TOPP-RA: from q0 at rest to q_goal at rest,
    the margin kept along it (within the re-check's step), joint speeds within the
    fraction of their limits and the tip within its speed (TOPP-RA's grid: 2 %), and
    shorter than stopping at every knot."""
    from emrm_drake.systems.drake_planning.ompl_plan import (RECHECK_STEP, ClearanceValidity,
                                                             rest_to_rest_trajectory,
                                                             smooth_trajectory)

    model, q0, q_goal, waypoints, _ = ompl_case
    limits, fraction, a_max, tip_speed = ArmSpec().chain().velocity_limits, 0.8, 8.0, 0.1
    traj = smooth_trajectory(model, waypoints, ClearanceValidity(model, 0.008), limits,
                             fraction, a_max, tip_speed)
    assert traj is not None
    dq = traj.MakeDerivative()
    np.testing.assert_allclose(traj.value(traj.start_time()).ravel(), q0, atol=1e-9)
    np.testing.assert_allclose(traj.value(traj.end_time()).ravel(), q_goal, atol=1e-9)
    for t in (traj.start_time(), traj.end_time()):
        np.testing.assert_allclose(dq.value(t).ravel(), 0.0, atol=1e-6)
    times = np.linspace(traj.start_time(), traj.end_time(), 1001)
    assert min(model.clearance(traj.value(t).ravel()) for t in times) >= 0.008 - RECHECK_STEP
    v = np.array([dq.value(t).ravel() for t in times])
    assert np.all(np.abs(v) <= fraction * limits * 1.02)
    tip = [np.linalg.norm((model.tip_pose_and_jacobian(traj.value(t).ravel())[1] @ vk)[3:])
           for t, vk in zip(times, v)]
    assert max(tip) <= tip_speed * 1.02
    stops = rest_to_rest_trajectory(waypoints, limits, fraction, a_max)
    assert traj.end_time() < stops.end_time()


def test_the_same_seed_plans_the_same_path_and_another_seed_another(ompl_case):
    from emrm_drake.systems.drake_planning.ompl_plan import plan_ompl_path

    model, q0, q_goal, waypoints, _ = ompl_case
    again, _ = plan_ompl_path(model, q0, q_goal, 0.008, 5.0, seed=0)
    np.testing.assert_array_equal(again, waypoints)
    other, _ = plan_ompl_path(model, q0, q_goal, 0.008, 5.0, seed=1)
    assert other.shape != waypoints.shape or np.abs(other - waypoints).max() > 1e-6


def test_a_closed_loop_follows_ompls_plan_clear_of_the_obstacles():
    """reach_left, whose straight joint line is blocked at 8 mm: RRT-Connect's plan ends a
    second before the 4 s run and the OCA-IK plays it without a collision."""
    pytest.importorskip("ompl")
    from emrm_drake.experiments.case_study import run_scenario

    s = load_scenario(scenario_path("reach_left"), planning="ompl-guided")
    m = run_scenario(s, None, replay=False, plots=False)
    assert m["planning"] == "ompl-guided" and m["planning_success"], m["planning_failure"]
    assert m["planning_failure"] is None and m["planned_duration_s"] <= s.duration - 1.0
    assert 0 < m["planning_time_s"] < 5.0
    assert m["collision_steps"] == 0 and m["min_obstacle_distance_m"] > 0.003


def test_ompl_guided_without_ompl_is_one_line_naming_the_package(monkeypatch, tmp_path,
                                                                  capsys):
    import sys

    from emrm_drake.cli import main
    from emrm_drake.experiments.case_study import build_case_study
    from emrm_drake.experiments.scenario import ScenarioError
    from emrm_drake.systems.drake_planning.collision import CollisionModel
    from emrm_drake.systems.drake_planning.ompl_plan import OmplMissing, plan_ompl_path

    monkeypatch.setitem(sys.modules, "ompl", None)  # `import ompl` raises ImportError
    with pytest.raises(OmplMissing, match=r"pip install 'emrm-drake\[ompl\]'"):
        plan_ompl_path(CollisionModel(ArmSpec(), []), np.zeros(7), np.zeros(7), 0.008, 1.0)
    short = load_scenario(scenario_path("reach_left"), planning="ompl-guided", duration=0.3)
    with pytest.raises(ScenarioError, match="needs the ompl package"):  # even with no time
        build_case_study(short)
    out = tmp_path / "run"
    assert main(["simulate", "reach_left", "--set", "planning=ompl-guided", "--no-replay",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ompl-guided needs the ompl package" in err
    assert "pip install 'emrm-drake[ompl]'" in err and not out.exists()

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from emrm_drake.experiments.case_study import build_case_study, run_scenario
from emrm_drake.systems.controllers import controller_names
from emrm_drake.experiments.scenario import (SCENARIOS_DIR, ScenarioError, load_scenario, scenario_path)

COMMITTED = sorted(SCENARIOS_DIR.glob("*.yaml"))
CASE = scenario_path("case_study")


@pytest.mark.parametrize("path", COMMITTED, ids=[p.stem for p in COMMITTED])
def test_committed_scenarios_load(path):
    s = load_scenario(path)
    assert s.name == path.stem
    assert len(s.obstacles) >= 1 or s.joint_sine is not None


def test_case_study_is_the_seeds():
    s = load_scenario(CASE)
    assert s.goal.position == pytest.approx([0.040, 0.050, 0.450])
    assert s.goal.rpy == pytest.approx([0.2, 0.4, 0.25])
    assert (s.uncertainty, s.sliding_slope, s.disturbance) == (0.05, 10.0, "eq79")
    assert np.all(s.q0() == 0)


@pytest.mark.parametrize("text, needle", [
    ("name: x\nfoo: 1\n", "unknown field 'foo'"),
    ("name: x\nmodules: two\n", "modules must be an integer (got 'two')"),
    ("name: x\nmodules: [2]\n", "modules must be an integer (got [2])"),
    ("name: x\nobstacles: [{name: r, shape: sphere, radius: big}]\n",
     "obstacles.r.radius must be a number (got 'big')"),
    ("name: x\nobstacles: [{name: r, shap: sphere}]\n", "unknown field 'obstacles.r.shap'"),
    ("name: x\nplanner: {max_speed: [1]}\n", "planner.max_speed must be a number"),
    ("name: x\ngoal: {position: 3}\n", "goal.position must be a list of numbers (got 3)"),
    ("name: x\nik: {surface_of_influence: 0.02}\n",
     "ik.surface_of_influence must be at most sensor_range = 0.01 m"),
    ("name: ../x\n", "name must be 1-64 characters"),
    ("name: x\nmodules: 3\ndisturbance: eq78\n", "disturbance: disturbance profile eq78 is"),
    ("name: x\nduration: 1.0e+9\n", "duration must be a number in (0, 600] s"),
    ("name: x\nmodules: 11\n", "modules must be an integer in 1..10"),
    ("name: x\nobstacles: [{name: r, shape: sphere, radius: -0.01}]\n",
     "obstacles.r.radius must be a number in [0.0001, 10] m"),
    ("name: x\nobstacles: [{name: b, shape: box, size: [0.1, 0.1]}]\n",
     "obstacles.b.size must hold 3 values"),
    ("name: x\ncontroller: pid\n", "controller must be one of belbic-smc"),
    ("name: x\ngoal: {position: [0, 0], rpy: [0, 0, 0]}\n", "goal.position must be a list of 3"),
    ("name: x\nstart_q: [0, 0]\n", "start_q must be a list of 7 joint values"),
    ("name: x\nstart_q: [0.05, 0, 0, 0, 0, 0, 0]\n", "start_q[0] must be within module1_extension"),
    ("name: x\nplanner: {max_speed: -1}\n", "planner.max_speed must be a number in (0, 1] m/s"),
    ("name: x\ncontrol: {switching_gain: [1, 2]}\n", "control.switching_gain must be empty"),
    ("name: x\ncontrol: {belbic_smc: {mu: 0}}\n", "control.belbic_smc.mu must be a number in (0, 1e+09]"),
    ("name: x\nik: {nope: 1}\n", "unknown field 'ik.nope'"),
    ("- a\n- b\n", "a scenario must be a YAML mapping"),
    ("name: x\ngoal: {orientation_tolerance: 0}\n",
     "goal.orientation_tolerance must be a number in (0, 180] deg (got 0.0)"),
    ("name: x\ngoal: {orientation_tolerance: 190}\n",
     "goal.orientation_tolerance must be a number in (0, 180] deg (got 190.0)"),
    ("name: x\ngoal: {orientation_tolerance: five}\n",
     "goal.orientation_tolerance must be a number (got 'five')"),
    ("name: x\ngoal: {hold: -0.1}\n", "goal.hold must be a number in [0, 60] s (got -0.1)"),
    ("name: x\ngoal: {hold: 61}\n", "goal.hold must be a number in [0, 60] s (got 61.0)"),
    ("name: x\ngoal: {hold: .inf}\n", "goal.hold must be a number in [0, 60] s (got inf)"),
])
def test_bad_scenarios_name_the_field(text, needle):
    with pytest.raises(ScenarioError) as e:
        load_scenario(text=text)
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_the_goal_tolerance_is_read_in_degrees_and_kept_in_radians():
    g = load_scenario(text="name: x\ngoal: {orientation_tolerance: 180, hold: 0}\n").goal
    assert (g.orientation_tolerance, g.hold) == (180.0, 0.0)
    assert g.orientation_tolerance_rad == pytest.approx(np.pi)
    g = load_scenario(CASE).goal
    assert (g.orientation_tolerance, g.orientation_tolerance_rad, g.hold) == (None, None, 0.5)


def test_nested_overrides():
    s = load_scenario(CASE, **{"control.switching_gain": [4.0], "planner.max_speed": 0.02,
                               "seed": 9})
    assert s.control.switching_gain == [4.0] and s.planner.max_speed == 0.02 and s.seed == 9


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "emrm_drake", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("yaml_text, needle", [
    ("name: far\ngoal: {position: [0.3, 0.3, 0.3], rpy: [0, 0, 0]}\n",
     "goal.position is outside the arm's reach: 519.6 mm from the base"),
    ("name: overlap\nobstacles: [{name: rock, shape: sphere, radius: 0.01, "
     "position: [0, 0, 0.3]}]\n", "obstacles.rock overlaps the arm at the start"),
])
def test_refused_scenarios_write_nothing(tmp_path, yaml_text, needle):
    path = tmp_path / "s.yaml"
    path.write_text(yaml_text)
    out = tmp_path / "out"
    result = _run_cli("simulate", str(path), "--out", str(out))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and needle in result.stderr
    assert not out.exists()


def test_controller_and_ik_see_only_the_nominal_arm():
    case = build_case_study(load_scenario(CASE, controller="smc"))
    nominal, true = case.station.arm.nominal_spec, case.station.arm.true_spec
    assert nominal != true
    name = "module2_tube"
    mass = {s: next(b.mass for b in s.chain().bodies if b.name == name) for s in (nominal, true)}
    assert mass[nominal] != pytest.approx(mass[true])
    sim_plant = case.station.plant
    assert sim_plant.GetBodyByName(name).default_mass() == pytest.approx(mass[true])
    assert not any(isinstance(v, type(sim_plant)) and v is sim_plant
                   for v in vars(case.ik).values())  # the IK never holds the true plant
    controller_plant = case.controller.GetSubsystemByName("nominal_plant").get()
    for model in (controller_plant, case.ik._nominal):
        assert model is not sim_plant
        assert model.GetBodyByName(name).default_mass() == pytest.approx(mass[nominal])


def test_short_run_writes_every_output(tmp_path):
    s = load_scenario(CASE, controller="smc", duration=0.3)
    m = run_scenario(s, tmp_path, replay=True)
    for name in ("metrics.json", "log.npz", "replay.html", "path.png", "errors.png",
                 "joint_errors.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("reached_goal", "final_position_error_m", "final_orientation_error_rad",
                "min_obstacle_distance_m", "touch_steps", "collision_steps",
                "reach_and_hold", "reach_and_hold_position", "time_to_goal_s",
                "time_to_pose_s", "held_time_s", "outcome", "rms_error_extensions_m",
                "rms_error_revolutes_rad", "max_error_extensions_m", "max_error_revolutes_rad",
                "steady_rms_error_extensions_m", "steady_rms_error_revolutes_rad",
                "rms_joint_error_per_joint", "joint_units", "control_effort",
                "chattering_tv_per_s", "hf_power_fraction", "sim_time_s", "wall_time_s",
                "real_time_factor"):
        assert key in saved, key
    assert saved["sim_time_s"] == pytest.approx(0.3, abs=2e-3)
    # no orientation tolerance: the pose criterion is the position's
    assert saved["reach_and_hold"] == saved["reach_and_hold_position"]
    assert saved["time_to_pose_s"] == saved["time_to_goal_s"]
    assert saved["pose_hold"] == saved["position_hold"]
    assert saved["goal_orientation_tolerance_rad"] is None and saved["goal_hold_s"] == 0.5
    log = np.load(tmp_path / "log.npz")
    assert log["q"].shape == (len(log["t"]), 7) and log["ee_pose"].shape[1:] == (4, 4)
    assert np.all(np.isfinite(log["tau"]))
    # the start is (0, 0, 400 mm) measured on the true (perturbed) arm: within 5 % length
    assert np.linalg.norm(log["ee_position"][0] - [0, 0, 0.4]) < 0.05 * 0.46
    html = (tmp_path / "replay.html").read_text()
    from emrm_drake.runtime.replay import embedded_commands
    blob = b"".join(embedded_commands(html))
    for path in (b"/goal/surface", b"/paths/reference", b"/paths/end_effector", b"obstacle_rock1"):
        assert path in blob, path
    assert m == saved


@pytest.mark.parametrize("name", ["case_study", "reach_left", "reach_right"])
def test_belbic_smc_reaches_the_goal_surface_without_collision(name):
    """Acceptance with the corrected BELBIC-SMC (reading 12, docs/controllers.md);
    reach_forward's goal lies in its rock's influence zone (docs/case_study.md)."""
    m = run_scenario(load_scenario(scenario_path(name), controller="belbic-smc"), None, replay=False,
            plots=False)
    assert m["reached_goal"], m["final_position_error_m"]
    assert m["collision_steps"] == 0 and m["touch_steps"] == 0
    assert m["min_obstacle_distance_m"] > 0.0
    assert m["final_position_error_m"] < 0.004


def test_compare_runs_every_controller_into_its_own_default_folder(tmp_path):
    result = subprocess.run([sys.executable, "-m", "emrm_drake", "compare", "case_study",
                             "--duration", "0.2", "--no-replay"], capture_output=True,
                            text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    last = result.stdout.strip().splitlines()[-1]  # the wall time and real-time factor
    assert re.fullmatch(r"5 runs: simulated 1\.0 s in \d+\.\d s of wall time, \d+\.\dx real "
                        r"time; the whole command took \d+\.\d s", last), last
    out = tmp_path / "runs" / "case_study-compare"  # not simulate's runs/case_study
    summary = (out / "summary.md").read_text()
    for c in controller_names():
        assert c in summary
        assert (out / c / "metrics.json").exists()
    data = json.loads((out / "compare.json").read_text())
    assert [r["controller"] for r in data["runs"]] == list(controller_names())
    assert len({r["seed"] for r in data["runs"]}) == 1
    result = subprocess.run([sys.executable, "-m", "emrm_drake", "simulate", "case_study",
                             "--duration", "0.05", "--no-replay"], capture_output=True,
                            text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "x real time; the whole command took" in result.stdout.splitlines()[-1]
    assert (tmp_path / "runs" / "case_study" / "metrics.json").exists()
    assert (out / "summary.md").exists()  # the comparison is still there


def test_goal_reach_shortfall_explains_the_seed_goal():
    """The dissertation's goal pose is out of the nominal arm's reach by 2.2 mm (module 1 is
    vertical, module 2 would need 212.2 mm); 5 % length errors move that either way."""
    from emrm_drake import ArmSpec
    from emrm_drake.experiments.case_study import goal_pose, goal_reach_shortfall
    from emrm_drake.arm.plant import uncertain_arm

    goal = goal_pose(load_scenario(CASE))
    assert goal_reach_shortfall(ArmSpec(), goal) == pytest.approx(0.00218, abs=5e-5)
    longer = ArmSpec(extension_range=(0.0, 0.035))
    assert goal_reach_shortfall(longer, goal) < 0
    values = [goal_reach_shortfall(uncertain_arm(ArmSpec(), 0.05, k).true_spec, goal)
              for k in range(1, 11)]
    assert min(values) < 0 < max(values)


def test_gains_are_the_same_for_every_seed():
    """The design sees eq. 79 at rand = 1, never the run's draws: K = 1.5 (D + 0.05 E)."""
    a = build_case_study(load_scenario(CASE, seed=1)).design
    b = build_case_study(load_scenario(CASE, seed=2)).design
    np.testing.assert_array_equal(a.switching_gain, b.switching_gain)
    np.testing.assert_array_equal(a.boundary_layer, b.boundary_layer)
    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    np.testing.assert_allclose(a.disturbance_bound[0], np.abs(2 * t * np.sin(5 * t) + 0.01).max())
    effort = np.array([40.0, 5.0, 10.0, 40.0, 5.0, 10.0, 2.0])
    np.testing.assert_allclose(a.switching_gain, 1.5 * (a.disturbance_bound + 0.05 * effort))
    from emrm_drake.systems.disturbances import disturbance_profile_values

    fine = np.arange(0.0, 4.0, 1e-3)
    for seed in (1, 2, 3):  # every realised draw stays below the bound (up to the 10 ms grid)
        realised = np.abs(disturbance_profile_values("eq79", fine, 7, seed)).max(axis=0)
        assert np.all(realised <= a.disturbance_bound * 1.001)


def test_the_committed_printed_belbic_fields_are_as_printed():
    from pydrake.common.yaml import yaml_load

    from emrm_drake.batch.sweep.grid import flatten_overrides
    from emrm_drake.systems.controllers.belbic_smc import BelbicGains

    path = SCENARIOS_DIR.parent / "belbic_as_printed.yaml"
    s = load_scenario(CASE, **flatten_overrides(yaml_load(data=path.read_text())))
    assert s.control.belbic_smc == BelbicGains.as_printed()
    assert load_scenario(CASE).control.belbic_smc == BelbicGains()


def test_the_loops_cpp_blocks_equal_the_python_systems_they_stand_for():
    """The disturbance table against the Python DisturbanceSource (exact at any time) and
    the C++ first-order hold of the IK's samples against the IK's own desired_state port,
    along a run (the controllers' laws: tests/test_controllers.py
    against numpy)."""
    from emrm_drake.experiments.station import make_station
    from emrm_drake.runtime.simulation import make_simulator

    s = load_scenario(CASE, duration=0.3)
    case = build_case_study(s)
    python = make_station(s, table=False).diagram
    python_ctx = python.CreateDefaultContext()
    sim = make_simulator(case.diagram, s.time_step)
    sim.Initialize()
    root = sim.get_mutable_context()
    for t in (0.0004, 0.012, 0.0123, 0.105, 0.1057, 0.299):  # on and between the ticks
        sim.AdvanceTo(t)
        held = case.controller.GetInputPort("desired_state").Eval(
            case.controller.GetMyContextFromRoot(root))
        own = case.ik.GetOutputPort("desired_state").Eval(case.ik.GetMyContextFromRoot(root))
        np.testing.assert_allclose(held, own, rtol=0, atol=1e-15)
        if abs(t / s.time_step - round(t / s.time_step)) > 1e-9:
            continue  # the table holds the plant steps' values
        python_ctx.SetTime(root.get_time())
        np.testing.assert_array_equal(
            case.station.diagram.GetOutputPort("disturbance").Eval(
                case.station.diagram.GetMyContextFromRoot(root)),
            python.GetOutputPort("disturbance").Eval(python_ctx))


@pytest.mark.parametrize("modules", [2, 4, 6])
def test_static_loads_are_drakes_gravity_forces_at_the_worst_pose(modules):
    """The loads `lift_margin` scales: the moving weight is what Drake's gravity puts on
    module 1's extension when straight up, and the bend torque is Drake's gravity torque
    on module 1's bend with the arm beyond it horizontal, fully extended."""
    from emrm_drake.arm.plant import make_plant
    from emrm_drake.arm.spec import ArmSpec
    from emrm_drake.experiments.scenario import static_loads

    arm = ArmSpec(modules=modules)
    weight, torque = static_loads(arm)
    plant = make_plant(arm)
    ctx = plant.CreateDefaultContext()
    q = np.zeros(plant.num_positions())
    names = [j.name for j in arm.chain().joints]
    for k, name in enumerate(names):
        if name.endswith("_extension"):
            q[k] = arm.extension_range[1]
    plant.SetPositions(ctx, q)
    assert abs(plant.CalcGravityGeneralizedForces(ctx)[names.index("module1_extension")]) \
        == pytest.approx(weight, rel=1e-9)
    q[names.index("module1_bend")] = np.pi / 2
    plant.SetPositions(ctx, q)
    assert abs(plant.CalcGravityGeneralizedForces(ctx)[names.index("module1_bend")]) \
        == pytest.approx(torque, rel=1e-9)
    s = load_scenario(scenario_path("case_study"), modules=modules, lift_margin=2.0,
                      disturbance="none").spec()
    assert s.bend_effort == max(ArmSpec().bend_effort, 2.0 * torque)
    assert s.extension_effort == max(ArmSpec().extension_effort, 2.0 * weight)


def test_ee_effort_sets_the_end_effector_limit_the_plant_and_controller_see():
    from emrm_drake import ArmSpec
    from emrm_drake.systems.controllers import effort_limits_in_velocity_order

    base = load_scenario(scenario_path("case_study"), disturbance="none")
    assert base.spec().ee_effort == ArmSpec().ee_effort
    s = load_scenario(scenario_path("case_study"), disturbance="none", ee_effort=6.0)
    plant = build_case_study(s).station.plant
    limits = effort_limits_in_velocity_order(plant)
    assert limits[-1] == 6.0
    assert np.array_equal(limits[:-1], effort_limits_in_velocity_order(
        build_case_study(base).station.plant)[:-1])


HELD = {"pose_hold": "held", "position_hold": "held", "touch_steps": 0, "collision_steps": 0,
        "goal_reach_shortfall_m": -0.01, "planner_stalled": False}


def test_outcome_classes_a_run_by_the_first_failure_that_applies():
    from emrm_drake.experiments.case_study import OUTCOMES, outcome

    ok = HELD
    assert outcome(ok) == outcome(ok, orientation=False) == "reach-and-hold"
    cases = {
        "collision": {**ok, "collision_steps": 3, "touch_steps": 5, "planning_failure": "no-plan",
                      "goal_reach_shortfall_m": 0.002},
        "touch": {**ok, "touch_steps": 1, "planning_failure": "no-plan"},
        "no-goal-configuration": {**ok, "planning_failure": "no-goal-configuration",
                                  "goal_reach_shortfall_m": 0.002},
        "no-plan": {**ok, "planning_failure": "no-plan"},
        "unreachable": {**ok, "pose_hold": "left", "goal_reach_shortfall_m": 0.002},
        "orientation": {**ok, "pose_hold": "never"},
        "drift": {**ok, "pose_hold": "left", "position_hold": "left"},
        "trapped": {**ok, "pose_hold": "never", "position_hold": "never",
                    "planner_stalled": True},
        "timeout": {**ok, "pose_hold": "never", "position_hold": "never"},
    }
    assert set(cases) == set(OUTCOMES[1:])
    for cls, m in cases.items():
        assert outcome(m) == cls, cls
    # a plan that came too long is a failure to plan, whatever the field did with the run
    assert outcome({**ok, "planning_failure": "plan-too-long"}) == "no-plan"
    assert outcome({**ok, "planning_failure": None}) == "reach-and-hold"
    # entered and stayed, too late to hold: still on its way, not drifting
    assert outcome({**ok, "pose_hold": "late", "position_hold": "late"}) == "timeout"
    # a stall after entering is a drift, not a trap
    assert outcome({**cases["drift"], "planner_stalled": True}) == "drift"
    # position only: the orientation's failure is a success, the others stay what they are
    assert outcome(cases["orientation"], orientation=False) == "reach-and-hold"
    assert outcome(cases["touch"], orientation=False) == "touch"
    assert outcome(cases["drift"], orientation=False) == "drift"


def test_a_hold_counts_only_when_it_lasts_to_the_end():
    """Inside only for the last 0.3 s of a 2 s run: held for a 0.2 s hold, not a 0.5 s one
    (entered and never left: still on its way, not drift)."""
    from emrm_drake.experiments.case_study import goal_hold

    t = np.arange(0.0, 2.0005, 0.001)
    late = t >= 1.7 - 1e-9
    h = goal_hold(t, late, 0.5)
    assert h["entered_s"] == pytest.approx(1.7) and h["fraction"] == 1.0
    assert h["held_s"] == pytest.approx(0.3) and h["state"] == "late"
    assert goal_hold(t, late, 0.2)["state"] == "held"
    # a short excursion inside the 5 % allowance, then in for the last 0.5 s: held
    back = (t >= 0.5) & ~((t > 1.0) & (t < 1.05))
    h = goal_hold(t, back, 0.5)
    assert h["held_s"] == pytest.approx(2.0 - 1.05, abs=1e-3) and h["state"] == "held"
    # ... but the hold is the last interval: out at 1.6-1.7 s leaves 0.3 s < 0.5 s
    h = goal_hold(t, (t >= 0.5) & ~((t > 1.6) & (t < 1.7)), 0.5)
    assert h["state"] == "left" and h["held_s"] == pytest.approx(0.3, abs=1e-3)
    # in, and out at the end: left, held for 0 s; never in: never
    h = goal_hold(t, (t >= 0.5) & (t < 1.9), 0.0)
    assert (h["state"], h["held_s"]) == ("left", 0.0)
    assert goal_hold(t, t < 0, 0.0) == {"entered_s": None, "fraction": 0.0, "held_s": 0.0,
                                        "state": "never"}
    # more than 5 % of the time out after entering: not held, however it ends
    assert goal_hold(t, (t >= 0.5) & ~((t > 0.6) & (t < 0.8)), 0.5)["state"] == "left"


def test_an_orientation_tolerance_judges_the_pose_and_leaves_the_position_alone():
    """The position held all along with a 10 deg orientation error: with a 5 deg tolerance
    the pose is not held ("orientation"), the position-only criterion is."""
    from emrm_drake.experiments.case_study import goal_hold, outcome

    t = np.arange(0.0, 2.0005, 0.001)
    pos_err, ang_err = np.full(t.shape, 0.002), np.full(t.shape, np.radians(10.0))
    near = pos_err <= 0.004
    m = {**HELD, "position_hold": goal_hold(t, near, 0.5)["state"]}
    for tolerance, pose in ((5.0, "never"), (15.0, "held")):
        m["pose_hold"] = goal_hold(t, near & (ang_err <= np.radians(tolerance)), 0.5)["state"]
        assert m["pose_hold"] == pose
        assert outcome(m) == ("orientation" if pose == "never" else "reach-and-hold")
        assert outcome(m, orientation=False) == "reach-and-hold"


def test_contact_is_a_touch_within_half_a_millimetre_and_a_collision_beyond():
    from emrm_drake.experiments.case_study import TOUCH_DEPTH, contact_steps

    assert TOUCH_DEPTH == 5e-4
    assert contact_steps([0.003, -0.0003]) == (1, 0)
    assert contact_steps([0.003, -0.0006]) == (0, 1)
    assert contact_steps([0.0, -0.0005, 1e-9, -0.0004999, -0.02]) == (2, 2)
    assert contact_steps([0.05, 0.001]) == (0, 0)


@pytest.mark.parametrize("depth, steps", [(0.0003, (1, 0)), (0.0006, (0, 1))])
def test_a_sphere_pressed_into_a_tube_is_a_touch_then_a_collision(depth, steps):
    """Drake's signed distance, as the metrics compute it after a run, is negative in
    penetration: a 5 mm sphere 0.3 mm into module 2's tube's +x face is a touch, 0.6 mm a
    collision."""
    from pydrake.systems.framework import DiagramBuilder

    from emrm_drake import ArmSpec
    from emrm_drake.arm.plant import add_plant_and_scene_graph
    from emrm_drake.experiments.case_study import contact_steps
    from emrm_drake.mechanics.kinematics import joint_frame_poses
    from emrm_drake.systems.obstacles import SphereObstacle, add_obstacles_to_plant
    from emrm_drake.systems.sensors import clearance_trace

    spec = ArmSpec()
    q = np.array([0.01, 0.6, 0.3, 0.02, -0.4, 0.35, 0.2])
    tube = dict(zip([b.name for b in spec.chain().bodies[1:]],
                    joint_frame_poses(spec, q)))["module2_tube"]
    centre = tube[:3, :3] @ np.array([0.015 - depth + 0.005, 0.0, 0.04]) + tube[:3, 3]
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, spec)
    ids = add_obstacles_to_plant(plant, [SphereObstacle(name="r", radius=0.005,
                                                        position=list(centre))])
    plant.Finalize()
    trace = clearance_trace(builder.Build(), plant, scene_graph, np.array([q]), ids, 0.05)
    assert trace[0] == pytest.approx(-depth, abs=1e-6)
    assert contact_steps(trace) == steps


def test_a_tolerance_tighter_than_the_final_angle_error_fails_on_the_orientation():
    """case_study holds its position with about 1.4 deg of orientation error at the end:
    a 1 deg tolerance fails the pose ("orientation"), not the position; 5 deg holds."""
    tight = run_scenario(load_scenario(CASE, **{"goal.orientation_tolerance": 1.0}), None,
                         replay=False, plots=False)
    assert np.degrees(tight["final_orientation_error_rad"]) > 1.0
    assert tight["outcome"] == "orientation" and not tight["reach_and_hold"]
    assert tight["reach_and_hold_position"] and tight["position_hold"] == "held"
    assert tight["held_time_s"] < tight["held_time_position_s"]
    loose = run_scenario(load_scenario(CASE, **{"goal.orientation_tolerance": 5.0}), None,
                         replay=False, plots=False)
    assert loose["reach_and_hold"] and loose["held_time_s"] >= 0.5
    assert loose["time_to_pose_s"] >= loose["time_to_goal_s"]
    assert loose["goal_orientation_tolerance_rad"] == pytest.approx(np.radians(5.0))


def test_a_released_diagram_is_freed():
    """pydrake keeps a diagram holding Python-derived systems alive after its last use;
    `release_diagram` lets it go (a sweep's worker would otherwise grow by a diagram per
    run), and the diagram still ran first."""
    import gc
    import weakref

    from emrm_drake.experiments.case_study import simulate
    from emrm_drake.runtime.simulation import release_diagram

    case = build_case_study(load_scenario(scenario_path("case_study"), duration=0.05))
    metrics, _ = simulate(case)
    assert metrics["sim_time_s"] == pytest.approx(0.05)
    diagram = weakref.ref(case.diagram)
    release_diagram(case.diagram)
    del case
    gc.collect()
    assert diagram() is None


def test_callback_timers_count_and_every_patch_comes_back():
    """`CallbackTimers` counts a patched method's calls and restores it; `patched_methods`
    restores what it patched when a later target fails (a bench's probe must not leave a
    class patched)."""
    from emrm_drake.runtime.timing import CallbackTimers, patched_methods

    class Probe:
        def a(self):
            return 1

        def b(self):
            return 2

    originals = (Probe.a, Probe.b)
    with CallbackTimers({"a": (Probe, "a")}) as timers:
        assert Probe.a is not originals[0]
        assert [Probe().a() for _ in range(3)] == [1, 1, 1]
    assert timers.calls["a"] == 3 and timers.seconds["a"] >= 0.0
    assert (Probe.a, Probe.b) == originals

    def make(target, original):
        if target[1] == "missing":
            raise AttributeError("no such method")
        return lambda self: -original(self)

    with pytest.raises(AttributeError):
        with patched_methods(((Probe, "a"), (Probe, "missing")), make):
            pass
    assert (Probe.a, Probe.b) == originals
    with patched_methods(((Probe, "b"),), make):
        assert Probe().b() == -2
    assert Probe.b is originals[1]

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

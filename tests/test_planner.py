import dataclasses
import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from emrm_drake.systems.obstacles import SphereObstacle
from emrm_drake.mechanics.lie import so3_exp, so3_log
from emrm_drake.systems.planner import (PlannerParams, PotentialField, PotentialFieldPlanner,
                                        field_velocity, plan_path)

START = RigidTransform([0.0, 0.0, 0.400])
GOAL = RigidTransform(RollPitchYaw(0.2, 0.4, 0.25), [0.040, 0.050, 0.450])


def _off_line(path, a, b):
    u = (b - a) / np.linalg.norm(b - a)
    rel = path - a
    return np.linalg.norm(rel - np.outer(rel @ u, u), axis=1)


def test_no_obstacle_goes_straight_to_the_goal():
    core = PotentialField(GOAL, [])
    path, states = plan_path(core, START, 6.0)
    assert np.linalg.norm(path[-1] - GOAL.translation()) < 1e-4
    assert _off_line(path, START.translation(), GOAL.translation()).max() < 1e-12
    speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / core.params.period
    assert speeds.max() <= core.params.max_speed * (1 + 1e-12)
    R_err = so3_log(GOAL.rotation().matrix() @ states[-1].R_ref.T)
    assert np.linalg.norm(R_err) < 1e-4
    assert not any(s.stalled for s in states)


def test_attractive_field_is_the_negative_gradient():
    # eq. 44-45: U = 1/2 xi d^2 -> -grad U = xi (p_g - p)
    params = PlannerParams()
    p = np.array([0.01, -0.02, 0.41])
    goal = GOAL.translation()
    U = lambda x: 0.5 * params.attractive_gain * np.sum((goal - x) ** 2)
    h = 1e-6
    grad = np.array([(U(p + h * e) - U(p - h * e)) / (2 * h) for e in np.eye(3)])
    v, parts = field_velocity(p, goal, [], params)
    np.testing.assert_allclose(parts["attractive"], -grad, atol=1e-9)


def test_repulsive_field_is_khatibs_gradient():
    params = PlannerParams(repulsion="khatib")
    ob = SphereObstacle(name="s", radius=0.01, position=[0.0, 0.0, 0.42])
    p = np.array([0.004, 0.003, 0.42 + 0.01 + params.clearance_margin + 0.006])
    eta, rho0 = params.eta, params.influence_distance

    def U(x):
        rho = ob.distance(x)[0] - params.clearance_margin
        return 0.5 * eta * (1 / rho - 1 / rho0) ** 2 if rho < rho0 else 0.0

    h = 1e-7
    grad = np.array([(U(p + h * e) - U(p - h * e)) / (2 * h) for e in np.eye(3)])
    _, parts = field_velocity(p, p + np.array([0.0, 0.0, 0.1]), [ob], params)  # goal away
    np.testing.assert_allclose(parts["repulsive"], -grad, rtol=1e-5)
    assert np.all(parts["tangential"] == 0)  # goal not behind the obstacle: passed


def test_goal_aware_repulsion_is_the_gradient_of_sigma_times_khatib():
    """-grad(sigma U), sigma = rho_g^2 / (rho_g^2 + s^2), by central differences; far
    from the goal it tends to Khatib's."""
    import dataclasses

    params = dataclasses.replace(PlannerParams(), repulsion="goal-aware")
    ob = SphereObstacle(name="s", radius=0.01, position=[0.0, 0.0, 0.42])
    p = np.array([0.004, 0.003, 0.42 + 0.01 + params.clearance_margin + 0.006])
    goal = p + np.array([0.002, -0.004, 0.012])  # near: sigma well below 1
    eta, rho0, s2 = params.eta, params.influence_distance, params.goal_distance ** 2

    def U(x):
        rho = ob.distance(x)[0] - params.clearance_margin
        rg2 = float((x - goal) @ (x - goal))
        return 0.5 * eta * (1 / rho - 1 / rho0) ** 2 * rg2 / (rg2 + s2) if rho < rho0 else 0.0

    h = 1e-7
    grad = np.array([(U(p + h * e) - U(p - h * e)) / (2 * h) for e in np.eye(3)])
    _, parts = field_velocity(p, goal, [ob], params)
    np.testing.assert_allclose(parts["repulsive"], -grad, rtol=1e-5)
    far = p + np.array([0.0, 0.0, 10.0])
    khatib = field_velocity(p, far, [ob], PlannerParams(repulsion="khatib"))[1]["repulsive"]
    np.testing.assert_allclose(field_velocity(p, far, [ob], params)[1]["repulsive"], khatib,
                               rtol=1e-5)


def test_a_goal_inside_an_influence_zone_khatib_stops_short_goal_aware_arrives():
    """Goal 5 mm beyond the clearance margin in front of a sphere (rho_0 = 15 mm), approached
    along the normal. Khatib's field stops where xi (p_g - p) balances the repulsion: on the
    line, at the root of xi (d_g - x) = eta (1/x - 1/rho_0) / x^2 (x = rho); the goal-aware
    field's only equilibrium is the goal (with or without the tangential term, which
    scales with the repulsion and so vanishes there too)."""
    import dataclasses

    from scipy.optimize import brentq

    base = PlannerParams(tangential_gain=0.0, repulsion="khatib")  # the plain field: on the line
    ob = SphereObstacle(name="s", radius=0.01, position=[0.0, 0.0, 0.5])
    top = 0.5 + 0.01 + base.clearance_margin  # rho = 0 here
    goal = RigidTransform([0.0, 0.0, top + 0.005])
    start = RigidTransform([0.0, 0.0, top + 0.060])
    eta, rho0, xi = base.eta, base.influence_distance, base.attractive_gain
    x_eq = brentq(lambda x: xi * (x - 0.005) - eta * (1 / x - 1 / rho0) / x ** 2, 0.005, rho0)
    path, _ = plan_path(PotentialField(goal, [ob], base), start, 12.0)
    assert path[-1][2] - top == pytest.approx(x_eq, abs=2e-5)
    assert np.linalg.norm(path[-1] - goal.translation()) > 1e-3  # short of the goal
    for tangential in (0.0, PlannerParams().tangential_gain):
        aware = dataclasses.replace(base, repulsion="goal-aware", tangential_gain=tangential)
        v, _ = field_velocity(goal.translation(), goal.translation(), [ob], aware)
        assert np.linalg.norm(v) == 0.0
        path, _ = plan_path(PotentialField(goal, [ob], aware), start, 12.0)
        assert np.linalg.norm(path[-1] - goal.translation()) < 1e-5


def test_sphere_on_the_line_is_cleared():
    a, b = START.translation(), GOAL.translation()
    mid = a + 0.5 * (b - a)
    ob = SphereObstacle(name="rock", radius=0.006, position=list(mid))
    core = PotentialField(GOAL, [ob])
    path, states = plan_path(core, START, 8.0)
    clearance = ob.distance(path)[0]
    P = core.params
    # the end-effector (its half-width is the clearance margin) never touches the rock
    assert clearance.min() > P.clearance_margin
    # it leaves the straight line only inside the influence zone
    outside = clearance - P.clearance_margin > P.influence_distance + 1e-9
    assert _off_line(path[outside & (np.arange(len(path)) < np.argmin(clearance))], a, b).max() < 1e-9
    assert np.linalg.norm(path[-1] - b) < core.goal_tolerance
    assert not any(s.stalled for s in states)
    # the tangent's sense never flips while it is active
    t = np.array([s.tangents[0] for s in states])
    active = np.linalg.norm(t, axis=1) > 0
    dots = np.sum(t[1:] * t[:-1], axis=1)[active[1:] & active[:-1]]
    assert active.sum() > 10 and dots.min() > 0.9


def test_trap_plain_field_stalls_and_tangential_escapes():
    # obstacle centred exactly on the line: attraction and repulsion are collinear, so the
    # plain field has an equilibrium in front of the obstacle (a local minimum)
    a, b = START.translation(), GOAL.translation()
    ob = SphereObstacle(name="trap", radius=0.008, position=list(a + 0.5 * (b - a)))
    plain = PotentialField(GOAL, [ob], PlannerParams(tangential_gain=0.0))
    path, states = plan_path(plain, START, 4.0)
    assert states[-1].stalled
    assert np.linalg.norm(path[-1] - b) > 0.02
    escaping = PotentialField(GOAL, [ob], PlannerParams())
    path, states = plan_path(escaping, START, 8.0)
    assert not any(s.stalled for s in states)
    assert np.linalg.norm(path[-1] - b) < escaping.goal_tolerance
    assert ob.distance(path)[0].min() > escaping.params.clearance_margin


def test_so3_exp_log_round_trip(rng):
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(w)
        np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def _planner_loop(goal):
    """The planner with its desired pose fed back as the measured pose (perfect
    tracking), its goal input fixed to `goal`: (simulator, planner, its context)."""
    builder = DiagramBuilder()
    planner = builder.AddSystem(PotentialFieldPlanner([]))
    builder.Connect(planner.GetOutputPort("desired_pose"), planner.GetInputPort("end_effector_pose"))
    sim = Simulator(builder.Build())
    pc = planner.GetMyMutableContextFromRoot(sim.get_mutable_context())
    planner.GetInputPort("goal_pose").FixValue(pc, goal)
    # initial pose: the planner reads its input at initialization; seed the state first
    planner.core.set_goal(goal)
    planner.set_field_state(pc, planner.core.initial_state(START))
    return sim, planner, pc


def test_planner_system_matches_its_core():
    sim, planner, pc = _planner_loop(GOAL)
    sim.AdvanceTo(1.0)
    X = planner.GetOutputPort("desired_pose").Eval(pc)
    path, _ = plan_path(PotentialField(GOAL, []), START, 1.0)
    np.testing.assert_allclose(X.translation(), path[-1], atol=1e-9)
    V = planner.GetOutputPort("desired_spatial_velocity").Eval(pc)
    assert np.linalg.norm(V[3:]) <= planner.core.params.max_speed + 1e-12


def test_planner_takes_a_new_goal_from_its_input_port():
    # mid-run, a new goal on the port: the field plans again from where the tool is
    sim, planner, pc = _planner_loop(GOAL)
    sim.AdvanceTo(1.0)
    X1 = RigidTransform(planner.GetOutputPort("desired_pose").Eval(pc))  # a copy: Eval gives a view
    goal2 = RigidTransform(RollPitchYaw(0.0, -0.2, 0.1), [-0.03, 0.02, 0.43])
    planner.GetInputPort("goal_pose").FixValue(pc, goal2)
    sim.AdvanceTo(2.0)
    X2 = planner.GetOutputPort("desired_pose").Eval(pc)
    path, _ = plan_path(PotentialField(goal2, []), X1, 1.0)
    np.testing.assert_allclose(X2.translation(), path[-1], atol=1e-9)
    assert np.linalg.norm(X2.translation() - X1.translation()) > 0.02  # it moved on
    status = planner.GetOutputPort("status").Eval(pc)
    assert status[1] == pytest.approx(np.linalg.norm(goal2.translation() - path[-1]), abs=1e-12)


def test_tool_segment_distance_sees_the_wrist():
    from emrm_drake.systems.planner import tool_distance

    ob = SphereObstacle(name="s", radius=0.005, position=[0.02, 0.0, 0.37])
    tip = np.array([0.0, 0.0, 0.40])
    tool = np.array([0.0, 0.0, -0.04])  # wrist 40 mm below the tip
    d_tip, _ = tool_distance(ob, tip, None, 5)
    d_tool, n = tool_distance(ob, tip, tool, 5)
    # the point 30 mm down the tool is level with the sphere: 20 mm - 5 mm away
    assert d_tool == pytest.approx(0.015, abs=1e-9)
    assert d_tip > d_tool + 0.01
    np.testing.assert_allclose(n, [-1.0, 0.0, 0.0], atol=1e-9)  # away from the obstacle
    h = 1e-7
    fd = (tool_distance(ob, tip + [h, 0, 0], tool, 5)[0]
          - tool_distance(ob, tip - [h, 0, 0], tool, 5)[0]) / (2 * h)
    assert fd == pytest.approx(n[0], abs=1e-6)


def test_reference_replans_from_a_held_back_tool():
    core = PotentialField(GOAL, [])
    state = core.initial_state(START)
    state.p_ref = START.translation() + np.array([0.0, 0.0, 0.03])  # 30 mm ahead
    held = RigidTransform(START.translation())
    state = core.step(state, held)
    # restarted at the tool, then one step of the field from there
    assert np.linalg.norm(state.p_ref - START.translation()) <= core.params.max_speed * core.params.period + 1e-12
    state.p_ref = START.translation() + np.array([0.0, 0.0, 0.02])  # 20 mm: only slowed
    before = state.p_ref.copy()
    state = core.step(state, held)
    P = core.params
    step = np.linalg.norm(state.p_ref - before)
    assert step == pytest.approx((2.0 - 0.02 / P.max_lag) * P.max_speed * P.period, rel=1e-6)


def test_clear_path_release_stops_the_reference_circling_a_goal_beside_an_obstacle():
    """A suite case (suite_m3_013: a 5 mm sphere centred 28 mm from the goal, the 40 mm tool):
    near the goal the goal still lies toward the sphere, so the half-space rule keeps
    its tangent on, and attraction plus tangent carry the reference around the goal and
    away from it (10 -> 20 mm over 5 s); the straight tool path to the goal keeps the
    margin, so the clear-path rule releases the sphere and the reference arrives."""
    import dataclasses

    ob = SphereObstacle(name="s", radius=0.005093,
                  position=[0.019864, 0.002134, 0.590067])
    goal = RigidTransform(RollPitchYaw(-0.165749, 0.187905, -0.472492),
                          [0.045223, -0.003869, 0.601577])
    start = RigidTransform([0.0, 0.0, 0.588859])  # the straight 3-module arm's tip
    half = PlannerParams()
    assert half.tangent_release == "half-space"  # the dissertation's reading stays the default
    clear = dataclasses.replace(half, tangent_release="clear-path")
    ends = {}
    for params in (half, clear):
        path, _ = plan_path(PotentialField(goal, [ob], params, tool_length=0.04), start, 8.0)
        ends[params.tangent_release] = np.linalg.norm(path - goal.translation(), axis=1)
    assert ends["clear-path"][-300:].max() < 1e-4
    assert ends["half-space"][-300:].min() > 0.01  # circled out, not arriving



def test_the_clear_path_test_sees_an_obstacle_between_far_samples():
    """A 5 mm sphere 7 mm off a 200 mm straight path, near its start, inside the 15 mm
    margin: four samples along the path would step over it; the test must not."""
    from emrm_drake.systems.planner import _path_clear

    ob = SphereObstacle(name="s", radius=0.005, position=[0.025, 0.012, 0.0])
    params = PlannerParams()
    p, goal = np.zeros(3), np.array([0.2, 0.0, 0.0])
    assert not _path_clear(ob, p, goal, None, params)
    assert _path_clear(ob, p, np.array([-0.2, 0.0, 0.0]), None, params)  # away from it
    for points in (0, 1):  # a tool of fewer than two points is the tip alone
        assert not _path_clear(ob, p, goal, np.array([0.0, 0.0, -0.04]),
                               dataclasses.replace(params, tool_points=points))


def test_the_motion_layers_share_one_period():
    from emrm_drake.experiments import case_study, control_design
    from emrm_drake.systems.drake_planning.params import DrakeMotionParams
    from emrm_drake.systems.oca_ik import OcaIkParams
    from emrm_drake.systems.planner import MOTION_PERIOD, PlannerParams

    assert (PlannerParams().period == OcaIkParams().period == DrakeMotionParams().period
            == case_study.DIAGNOSTIC_LOG_PERIOD == control_design.DESIGN_SAMPLE_PERIOD
            == MOTION_PERIOD == 0.01)

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from emrm_drake import ArmSpec
from emrm_drake.mechanics.kinematics import forward_kinematics, joint_frame_poses, tip_point_jacobian
from emrm_drake.systems.obstacles import SphereObstacle, add_obstacles_to_plant
from emrm_drake.arm.plant import add_plant_and_scene_graph, arm_collision_geometries
from emrm_drake.systems.oca_ik import (OcaIk, OcaIkParams, WdlsParams, box_qp,
                                      obstacle_weight, solve_wdls)

SPEC = ArmSpec()
CHAIN = SPEC.chain()
Q = np.array([0.01, 0.6, 0.3, 0.02, -0.4, 0.35, 0.2])  # away from the straight singularity
W = np.array([0.05 ** 2] * 3 + [1.0] * 3)


def _wdls(damping=1e-4, vmax=np.full(7, 10.0), **kw):
    return WdlsParams(lower=CHAIN.lower_limits, upper=CHAIN.upper_limits, vmax=vmax,
                      task_weight=W, damping=damping, dt=1e-3, **kw)


def _solve(xdot, q=Q, damping=1e-4):
    J = tip_point_jacobian(SPEC, q)
    return J, solve_wdls(_wdls(damping), q, J, xdot)


def test_wdls_tracks_a_feasible_task_velocity():
    xdot = np.array([0.05, -0.02, 0.03, 0.01, -0.02, 0.015])
    J, qdot = _solve(xdot)
    np.testing.assert_allclose(J @ qdot, xdot, atol=1e-4)


def test_wdls_is_damped_least_squares_without_limits():
    # eq. 19 with Wz = 0: qdot = (J' W J + Wv)^-1 J' W xdot
    xdot = np.array([0.1, 0.0, -0.05, 0.02, 0.01, -0.03])
    J, qdot = _solve(xdot, damping=0.01)
    W = np.diag([0.05 ** 2] * 3 + [1.0] * 3)
    expected = np.linalg.solve(J.T @ W @ J + 1e-4 * np.eye(7), J.T @ W @ xdot)
    np.testing.assert_allclose(qdot, expected, rtol=1e-10)


def test_wdls_respects_position_velocity_and_acceleration_limits():
    q = Q.copy()
    q[3] = CHAIN.upper_limits[3]  # module 2 fully extended
    J = tip_point_jacobian(SPEC, q)
    up = J[3:, 3] / np.linalg.norm(J[3:, 3])  # direction the extension would move the tip
    xdot = np.concatenate([np.zeros(3), 0.02 * up])
    vmax = CHAIN.velocity_limits
    params = _wdls(vmax=vmax)
    qdot = solve_wdls(params, q, J, xdot)
    assert qdot[3] <= 1e-12  # the saturated joint does not move past its limit
    np.testing.assert_allclose(J @ qdot, xdot, atol=2e-3)  # the others take over
    big = solve_wdls(params, q, J, 100 * xdot)
    assert np.all(np.abs(big) <= vmax + 1e-12)
    v_prev = np.zeros(7)
    slow = solve_wdls(_wdls(vmax=vmax, amax=8.0), q, J, 100 * xdot, v_prev=v_prev)
    assert np.all(np.abs(slow - v_prev) <= 8.0 * 1e-3 + 1e-12)


def test_box_qp_hand_case_is_the_optimum_not_the_clamped_point():
    """min 1/2 x'Ax - b'x on |x| <= 1 with A = [[1, .8], [.8, 1]], b = (2, 0): the free
    optimum (5.56, -4.44) leaves both bounds, but the constrained optimum holds only x_0
    (x_1 = -0.8; x_0's multiplier, b - A x = 1.64 > 0, pushes it against its bound).
    Clamping both and re-solving nothing gives (1, -1)."""
    A = np.array([[1.0, 0.8], [0.8, 1.0]])
    x, active = box_qp(A, np.array([2.0, 0.0]), -np.ones(2), np.ones(2))
    np.testing.assert_allclose(x, [1.0, -0.8], atol=1e-12)
    np.testing.assert_array_equal(active, [1.0, 0.0])


def test_box_qp_matches_scipy_bounded_least_squares():
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(11)
    for _ in range(100):
        M, r = rng.normal(size=(14, 7)), rng.normal(size=14)
        lo, hi = -rng.uniform(0.01, 1.0, 7), rng.uniform(0.01, 1.0, 7)
        expected = lsq_linear(M, r, bounds=(lo, hi), method="bvls", tol=1e-12).x
        x, active = box_qp(M.T @ M, M.T @ r, lo, hi)
        np.testing.assert_allclose(x, expected, atol=1e-9)
        # the IK warm-starts from the last period's active set: any start gives the minimum
        start = rng.integers(-1, 2, 7).astype(float)
        np.testing.assert_allclose(box_qp(M.T @ M, M.T @ r, lo, hi, start)[0], expected,
                                   atol=1e-9)
        # out of iterations, it hands over to BVLS rather than return an unfinished iterate
        np.testing.assert_allclose(box_qp(M.T @ M, M.T @ r, lo, hi, start, 0)[0], expected,
                                   atol=1e-9)


def test_box_qp_takes_a_joint_whose_box_is_a_point():
    """A joint at a position limit under the acceleration bound can have lo = hi (its rate
    is fixed); BVLS refuses such a box, so the hand-over fixes the joint and solves the
    rest: the same minimum as the active-set method and as BVLS on the free joints."""
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(5)
    M, r = rng.normal(size=(14, 7)), rng.normal(size=14)
    lo, hi = -rng.uniform(0.01, 1.0, 7), rng.uniform(0.01, 1.0, 7)
    lo[2] = hi[2] = 0.3
    x_as = box_qp(M.T @ M, M.T @ r, lo, hi)[0]
    x_bvls = box_qp(M.T @ M, M.T @ r, lo, hi, np.zeros(7), 0)[0]  # straight to BVLS
    keep = np.arange(7) != 2
    ref = lsq_linear(M[:, keep], r - M[:, 2] * 0.3, bounds=(lo[keep], hi[keep]),
                     method="bvls", tol=1e-12).x
    np.testing.assert_allclose(x_bvls[keep], ref, atol=1e-9)
    np.testing.assert_allclose(x_as, x_bvls, atol=1e-9)
    assert x_bvls[2] == 0.3


def test_obstacle_weight_ramps_in_smoothly_then_becomes_a_barrier():
    P = OcaIkParams()
    R = P.surface_of_influence
    d = np.linspace(R / 4, 1.5 * R, 3001)
    w = obstacle_weight(d, P)
    assert w[d >= R].max() == 0.0  # Table 1: inactive outside the SOI
    assert obstacle_weight(R / 2, P) == pytest.approx(P.obstacle_weight)
    assert obstacle_weight(R / 4, P) == pytest.approx(4 * P.obstacle_weight)  # (R/2d)^2
    assert np.all(np.diff(w) <= 1e-9)  # monotone: more weight closer in
    assert np.abs(np.diff(w)).max() < P.obstacle_weight * 0.02  # no step (C1 ramp)
    assert obstacle_weight(0.0, P) > 1e3 * P.obstacle_weight  # nearly hard at contact


def _ik_with_obstacle(obstacle):
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, SPEC)
    add_obstacles_to_plant(plant, [obstacle])
    plant.Finalize()
    ik = OcaIk(SPEC, arm_collision_geometries(plant))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), Q)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    return ik, query


def test_ik_tip_kinematics_match_the_poe_kinematics():
    """The IK reads its tip pose and Jacobian from the nominal plant (C++, once per
    period); they must be the POE kinematics of the dissertation (chapter III)."""
    from emrm_drake.mechanics.kinematics import pose_and_jacobians

    ik, _ = _ik_with_obstacle(SphereObstacle(name="far", radius=0.005,
                                       position=[0.3, 0.3, 0.0]))
    rng = np.random.default_rng(7)
    for q in rng.uniform(CHAIN.lower_limits, CHAIN.upper_limits, (10, 7)):
        X, J = ik.tip_pose_and_jacobian(q)
        X_poe, J_poe, _ = pose_and_jacobians(SPEC, q)
        np.testing.assert_allclose(X, X_poe, atol=1e-12)
        np.testing.assert_allclose(J, J_poe, atol=1e-12)


def _rock_beside_tube(gap):
    """An IK and the query of a 5 mm sphere `gap` off module 2's tube's +x face."""
    frames = dict(zip([b.name for b in CHAIN.bodies[1:]], joint_frame_poses(SPEC, Q)))
    tube = frames["module2_tube"]
    centre = tube[:3, :3] @ np.array([0.015 + gap + 0.005, 0.0, 0.04]) + tube[:3, 3]
    ik, query = _ik_with_obstacle(SphereObstacle(name="r", radius=0.005,
                                           position=list(centre)))
    return ik, query, tube


def test_sensed_distance_is_the_true_clearance_clipped_at_the_sensor_range():
    ik, query, tube = _rock_beside_tube(0.004)
    sensed = ik.sense(query)
    i = ik.body_names.index("module2_tube")
    assert i in sensed
    d, p_B, u = sensed[i]
    assert d == pytest.approx(0.004, abs=1e-6)
    np.testing.assert_allclose(u, -tube[:3, 0], atol=1e-6)  # from the obstacle to the tube
    far, q2, _ = _rock_beside_tube(0.024)
    assert far.sense(q2) == {}  # 24 mm away: beyond the 10 mm sensors


def test_active_obstacle_task_pushes_the_link_away():
    ik, query, tube = _rock_beside_tube(0.003)
    sensed = ik.sense(query)
    i = ik.body_names.index("module2_tube")
    X = forward_kinematics(SPEC, Q)
    # ask the tip to move toward the obstacle side
    V = np.concatenate([np.zeros(3), 0.03 * tube[:3, 0]])
    with_oca = ik.step(Q, np.zeros(7), np.zeros(6), X, V, Q, X, sensed)
    ik.params.obstacle_weight = 0.0
    without = ik.step(Q, np.zeros(7), np.zeros(6), X, V, Q, X, sensed)
    assert with_oca["active"] >= 1 and without["active"] == 0
    Jz = with_oca["obstacle_jacobian"][0]  # dZ/dq = -d(distance)/dq
    rate_with = -Jz @ with_oca["v_d"]
    rate_without = -Jz @ without["v_d"]
    assert rate_without < 0  # the plain IK drives the tube into the rock
    assert rate_with > rate_without + 1e-3  # OCA trades task for clearance
    assert with_oca["clearance"][i] == pytest.approx(0.003, abs=1e-6)


def test_clearance_trace_is_the_analytic_distance_per_logged_sample():
    """The metric's true clearance (computed after a run from the logged q): a 5 mm
    sphere 10 mm off module 2's tube's +x face is 10 mm away at Q; turning the 30 mm square
    tube by pi/4 about its own axis (rot2) brings an edge toward the sphere, 15 sqrt(2) -
    15 = 6.2 mm nearer; beyond `max_distance` the trace reports that."""
    from emrm_drake.systems.sensors import clearance_trace

    frames = dict(zip([b.name for b in CHAIN.bodies[1:]], joint_frame_poses(SPEC, Q)))
    tube = frames["module2_tube"]
    centre = tube[:3, :3] @ np.array([0.015 + 0.010 + 0.005, 0.0, 0.04]) + tube[:3, 3]
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, SPEC)
    ids = add_obstacles_to_plant(plant, [SphereObstacle(name="r", radius=0.005,
                                                  position=list(centre))])
    plant.Finalize()
    diagram = builder.Build()
    turned = Q.copy()
    turned[4] += np.pi / 4
    trace = clearance_trace(diagram, plant, scene_graph, np.array([Q, turned]), ids, 0.05)
    np.testing.assert_allclose(trace, [0.010, 0.010 - (np.sqrt(2) - 1) * 0.015], atol=1e-6)
    assert clearance_trace(diagram, plant, scene_graph, np.array([Q]), ids, 0.005)[0] == 0.005


def test_a_posture_steers_the_null_space_only():
    """On the 7-joint arm the 6-D task leaves one joint-rate direction free. Damped toward
    a rate r instead of zero, the solution of a feasible task moves along that direction
    toward r and still meets the task (the task rows are unchanged): with r itself a
    solution of the task, qdot = r; without it, the min-norm rate, which differs."""
    from emrm_drake.systems.oca_ik import wdls_problem

    J = tip_point_jacobian(SPEC, Q)
    null = np.linalg.svd(J)[2][-1]  # J null = 0
    base = np.array([0.1, -0.2, 0.05, 0.01, 0.3, -0.1, 0.2])
    r = base + 0.8 * null
    xdot = J @ r  # r meets the task exactly
    args = (_wdls(damping=1e-3), Q, J, xdot)
    free = box_qp(*wdls_problem(*args))[0]
    steered = box_qp(*wdls_problem(*args, rest_rate=r))[0]
    np.testing.assert_allclose(J @ free, xdot, atol=1e-3)
    np.testing.assert_allclose(steered, r, atol=1e-9)
    assert abs((free - r) @ null) > 0.5  # the min-norm rate is not the posture's


def test_the_ik_projects_a_posture_on_the_tip_tasks_null_space():
    """Through `OcaIk.step`, a posture that disagrees with the task (here at the suite's
    orientation weight, as small as the damping) changes the joint rates but not the
    tip's: the posture is projected on the tip task's null space first (no rate bound
    binding here: where one binds, the box couples the two)."""
    from emrm_drake.mechanics.kinematics import pose_and_jacobians

    params = OcaIkParams(rotation_weight=1e-4, max_acceleration=1e3)
    ik = OcaIk(SPEC, {}, params)
    X, J, _ = pose_and_jacobians(SPEC, Q)
    X_d = X.copy()
    X_d[:3, 3] += [0.002, -0.001, 0.001]  # a small step the task asks for
    posture = np.concatenate([Q + 0.05, np.full(7, 0.1)])  # far from what the task wants
    common = (Q, np.zeros(7), np.zeros(6), X_d, np.zeros(6), Q, X, {})
    free = ik.step(*common)["v_d"]
    steered = ik.step(*common, posture=posture)["v_d"]
    assert np.linalg.norm(steered - free) > 0.05  # the posture moves the joints
    np.testing.assert_allclose(J @ steered, J @ free, atol=1e-9)  # and not the tip


def test_wdls_params_are_checked_once_and_read_only():
    params = _wdls()
    assert not params.lower.flags.writeable and not params.task_weight.flags.writeable
    with pytest.raises(ValueError):
        params.vmax[0] = 1.0
    with pytest.raises(ValueError, match="dt must be > 0"):
        WdlsParams(lower=CHAIN.lower_limits, upper=CHAIN.upper_limits, vmax=np.ones(7),
                   task_weight=W, damping=0.0, dt=0.0)
    with pytest.raises(ValueError, match="one length"):
        _wdls(vmax=np.ones(6))
    with pytest.raises(TypeError):  # keyword-only: no long positional lists
        WdlsParams(CHAIN.lower_limits, CHAIN.upper_limits, np.ones(7), W, 0.0, 1e-3)
    ik = OcaIk(SPEC, {}, OcaIkParams(damping=0.02, max_acceleration=3.0, limit_margin=1e-3))
    assert (ik.wdls.damping, ik.wdls.dt, ik.wdls.amax) == (0.02, ik.params.period, 3.0)
    np.testing.assert_array_equal(ik.wdls.lower, CHAIN.lower_limits + 1e-3)
    np.testing.assert_array_equal(ik.wdls.upper, CHAIN.upper_limits - 1e-3)

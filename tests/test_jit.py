"""The compiled numeric cores (numba, the optional `fast` extra) against their numpy
references, and where the compiled code is cached."""

import os
import subprocess
import sys

import numpy as np
import pytest

from emrm_drake.runtime import jit
from emrm_drake.systems.oca_ik import _bvls, box_qp_core, box_qp_numpy

compiled = pytest.mark.skipif(not jit.COMPILED, reason="the compiled cores need numba "
                              "(the fast extra)")


def _problems(rng, count):
    """Random 7-joint box QPs: well posed, near singular, with tight boxes (most bounds
    active), a point box (lo = hi) and warm starts."""
    for k in range(count):
        n = 7
        M = rng.normal(size=(n + 3, n))
        if k % 4 == 1:  # near singular: two columns almost equal
            M[:, 3] = M[:, 2] + 1e-7 * rng.normal(size=n + 3)
        A = M.T @ M + (1e-9 if k % 4 == 1 else 1e-3) * np.eye(n)
        b = 3.0 * rng.normal(size=n)
        scale = 0.05 if k % 4 == 2 else 1.0  # tight: most joints on a bound
        lo, hi = -scale * rng.uniform(0.1, 1, n), scale * rng.uniform(0.1, 1, n)
        if k % 4 == 3:
            lo[2] = hi[2] = 0.3 * scale
        active = (np.sign(rng.normal(size=n)) * (rng.uniform(size=n) < 0.3)) if k % 2 else None
        yield A, b, lo, hi, active


@compiled
def test_the_compiled_box_qp_agrees_with_the_numpy_reference():
    rng = np.random.default_rng(7)
    tight = 0
    for A, b, lo, hi, active in _problems(rng, 400):
        at = np.zeros(7) if active is None else active.astype(float)
        x, at_c, done = box_qp_core(A, b, lo, hi, at, 120)
        if not done:  # the reference hands these to BVLS too
            x, at_c = _bvls(A, b, lo, hi)
        x_ref, at_ref = box_qp_numpy(A, b, lo, hi, active)
        scale = max(1.0, float(np.abs(x_ref).max()))
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-12 * scale)
        np.testing.assert_array_equal(at_c, at_ref)
        tight += int(np.count_nonzero(at_ref)) >= 4
    assert tight > 50  # the saturated cases were there


@compiled
def test_the_compiled_box_qp_stops_unfinished_after_its_iterations():
    rng = np.random.default_rng(3)
    A, b, lo, hi, _ = next(_problems(rng, 3))
    lo, hi = 0.01 * lo, 0.01 * hi  # every bound binds
    _, _, done = box_qp_core(A, b, lo, hi, np.zeros(7), 0)
    assert not done


@compiled
def test_the_box_qp_the_ik_calls_is_the_compiled_one_unless_told_not_to(monkeypatch):
    from emrm_drake.systems import oca_ik

    rng = np.random.default_rng(5)
    A, b, lo, hi, _ = next(_problems(rng, 1))
    calls = []
    monkeypatch.setattr(oca_ik, "box_qp_core", lambda *a: calls.append(1) or box_qp_core(*a))
    monkeypatch.setenv("EMRM_JIT", "0")
    oca_ik.box_qp(A, b, lo, hi)
    assert not calls
    monkeypatch.delenv("EMRM_JIT")  # the default: compiled where numba is
    x, _ = oca_ik.box_qp(A, b, lo, hi)
    assert calls
    np.testing.assert_allclose(x, box_qp_numpy(A, b, lo, hi)[0], atol=1e-12)


def test_the_cache_lives_in_the_users_cache_directory(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert jit.cache_dir() == tmp_path / "emrm_drake" / "numba"
    code = ("import os; from emrm_drake.runtime import jit; "
            "print(os.environ['NUMBA_CACHE_DIR'])")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], env={**env, "XDG_CACHE_HOME": str(tmp_path)},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == str(tmp_path / "emrm_drake" / "numba")


def test_without_numba_the_package_runs_on_the_numpy_path():
    code = ("import sys; sys.modules['numba'] = None\n"  # import numba fails
            "import numpy as np\n"
            "from emrm_drake.runtime import jit\n"
            "from emrm_drake.systems import oca_ik\n"
            "assert not jit.COMPILED and not jit.enabled()\n"
            "x, _ = oca_ik.box_qp(np.eye(2), np.array([2.0, 0.0]), -np.ones(2), np.ones(2))\n"
            "print(x.tolist())")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "EMRM_JIT": "1"},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[1.0, 0.0]"


# ----------------------------------------------------------------- the compiled field


def _random_obstacles(rng, count):
    """Every built-in shape, axis-aligned and rotated, a few cm about the origin."""
    from emrm_drake.systems.obstacles import SHAPES

    obs = []
    for k in range(count):
        cls = list(SHAPES.values())[k % 4]
        ob = cls.random(f"o{k}", rng)
        ob.position = rng.uniform(-0.03, 0.03, 3).tolist()
        if k % 3 == 0 and cls.oriented:
            ob.rpy = [0.0, 0.0, 0.0]  # axis-aligned: the unrotated path
        obs.append(ob)
    return obs


@compiled
def test_every_shapes_compiled_distance_agrees_with_its_numpy_one():
    from emrm_drake.systems.field_core import PackedObstacles, _distance

    rng = np.random.default_rng(11)
    obs = _random_obstacles(rng, 24)
    packed = PackedObstacles(obs)
    for j, ob in enumerate(obs):
        c = np.asarray(ob.position)
        points = c + rng.normal(scale=0.01, size=(60, 3))  # inside and outside
        points[0] = c  # the centre: a sphere's and a box's degenerate gradient
        if not packed.rotated[j]:  # on a cylinder's axis, exactly (rotated, the direction
            points[1] = c + [0.0, 0.0, 0.002]  # is the rounding's, in either version)
        d_ref, g_ref = ob.distance(points)
        for p, d, g in zip(points, d_ref, g_ref):
            out = _distance(packed.kind, packed.R, packed.c, packed.rotated, packed.params,
                            j, *p)
            np.testing.assert_allclose(out[0], d, rtol=0, atol=1e-12, err_msg=ob.shape)
            np.testing.assert_allclose(out[1:], g, rtol=0, atol=1e-12, err_msg=ob.shape)


@compiled
def test_the_compiled_field_agrees_with_the_numpy_field():
    """Random points inside the obstacles' influence, every repulsion and tangent
    release, with a tool and without, with memory (some tangents and passed flags set)
    and without: the velocity, the clearances and the memory to 1e-12."""
    import dataclasses

    from emrm_drake.systems.field_core import PackedObstacles
    from emrm_drake.systems.planner import (FieldState, PlannerParams,
                                            compiled_field_velocity, field_velocity)

    rng = np.random.default_rng(12)
    tangents_set = released = 0
    for k in range(300):
        obs = _random_obstacles(rng, 1 + k % 5)
        packed = PackedObstacles(obs)
        params = PlannerParams(repulsion=("khatib", "goal-aware")[k % 2],
                               tangent_release=("half-space", "clear-path")[(k // 2) % 2],
                               tool_points=(1, 5, 9)[k % 3], influence_distance=0.03)
        p = np.asarray(obs[0].position) + rng.normal(scale=0.02, size=3)
        goal = -p + rng.normal(scale=0.01, size=3)  # behind the obstacles, mostly
        tool = None if k % 4 == 3 else 0.02 * rng.normal(size=3)
        m = len(obs)
        memory = k % 3 != 0
        state = (FieldState(p, np.eye(3), np.zeros(3), np.zeros(3),
                            tangents=np.where(rng.uniform(size=(m, 1)) < 0.5,
                                              rng.normal(size=(m, 3)), 0.0),
                            passed=(rng.uniform(size=m) < 0.3).astype(float))
                 if memory else None)
        twin = dataclasses.replace(state, tangents=state.tangents.copy(),
                                   passed=state.passed.copy()) if memory else None
        v_ref, parts = field_velocity(p, goal, obs, params, state, tool)
        v, clearances = compiled_field_velocity(packed, p, goal, params, twin, tool)
        scale = max(1.0, float(np.abs(v_ref).max()))
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(clearances, parts["clearances"], rtol=0, atol=1e-12)
        if memory:
            np.testing.assert_allclose(twin.tangents, state.tangents, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(twin.passed, state.passed)
            tangents_set += int(np.abs(state.tangents).sum(axis=1).astype(bool).sum())
            released += int(state.passed.sum())
        tangents_set += int(np.linalg.norm(parts["tangential"]) > 0)
    assert tangents_set > 100 and released > 50  # the tangents and releases were exercised


@compiled
def test_the_planner_uses_the_compiled_field_unless_told_not_to_where_every_shape_has_it(
        monkeypatch):
    from dataclasses import dataclass

    from pydrake.math import RigidTransform

    from emrm_drake.systems.obstacles import SphereObstacle
    from emrm_drake.systems.planner import PotentialField, plan_path

    @dataclass
    class Plain(SphereObstacle):  # a plug-in's subclass that names no kernel of its own
        pass

    rng = np.random.default_rng(13)
    obs = _random_obstacles(rng, 4)
    start, goal = RigidTransform([0.06, 0.01, 0.0]), RigidTransform([-0.06, -0.01, 0.01])
    monkeypatch.setenv("EMRM_JIT", "0")
    assert PotentialField(goal, obs, tool_length=0.02).packed is None
    numpy_core = PotentialField(goal, obs, tool_length=0.02)
    monkeypatch.delenv("EMRM_JIT")
    core = PotentialField(goal, obs, tool_length=0.02)
    assert core.packed is not None
    assert PotentialField(goal, obs + [Plain("p", [0.0, 0.0, 0.1], radius=0.01)]).packed is None
    path, _ = plan_path(core, start, 1.0)
    path_ref, _ = plan_path(numpy_core, start, 1.0)
    assert np.abs(path_ref[-1] - path_ref[0]).max() > 0.03  # it went somewhere
    np.testing.assert_allclose(path, path_ref, rtol=0, atol=1e-9)


@compiled
@pytest.mark.skipif(not hasattr(__import__("signal"), "pthread_sigmask"),
                    reason="no signal masks here")
def test_a_core_compiles_with_sigint_held(monkeypatch):
    """numba swallows a KeyboardInterrupt raised in its compiler's callbacks (a Ctrl-C
    while a core compiles would be lost): the first call compiles with SIGINT blocked, and
    the mask is as before once it returns."""
    import signal

    from numba.core.dispatcher import Dispatcher
    masks = []
    original = Dispatcher._compile_for_args

    def spy(self, *args, **kws):
        masks.append(signal.pthread_sigmask(signal.SIG_BLOCK, set()))
        return original(self, *args, **kws)

    monkeypatch.setattr(Dispatcher, "_compile_for_args", spy)

    @jit.njit
    def twice(x):
        return 2.0 * x

    before = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    assert twice(1.5) == 3.0 and twice(2.0) == 4.0  # compiled once, for float64
    assert len(masks) == 1 and signal.SIGINT in masks[0]
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == before


# ----------------------------------------------------------------- the compiled IK step


def _read_only(a):
    """A copy the way Drake hands a state group out: not writeable (numba compiles such
    arrays as a signature of their own)."""
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _ik_cases(rng, ik, count):
    """Random IK periods: near the nominal tip pose and far from it, straight (the singular
    start) and bent, joints at and inside their bounds, 0-4 sensed links at distances
    inside and outside the surface of influence, with and without a posture (NaN: none)."""
    from emrm_drake.mechanics.kinematics import forward_kinematics
    from emrm_drake.mechanics.lie import so3_exp

    n, lower, upper = ik.n, ik.lower, ik.upper
    for k in range(count):
        q_d = rng.uniform(lower, upper)
        if k % 5 == 0:  # straight (the singular start), or on the lower bounds
            q_d[:] = np.clip(lower if k % 2 else 0.0 * lower, lower + 0.01, upper - 0.01)
        calm = k % 4 == 0  # at rest, on the goal, no model error: no bound binds
        q_m = (q_d + rng.normal(scale=0.0 if calm else 0.01, size=n)).clip(lower, upper)
        X_d = forward_kinematics(ik.spec, q_d + rng.normal(
            scale=1e-4 if calm else 0.05 if k % 2 else 0.5, size=n))
        X_m = forward_kinematics(ik.spec, q_m)
        X_m[:3, :3] = so3_exp(rng.normal(scale=0.0 if calm else 0.01, size=3)) @ X_m[:3, :3]
        sensed = {}
        for i in rng.choice(np.arange(1, ik._nb), size=k % 5, replace=False):
            u = rng.normal(size=3)
            sensed[int(i)] = (float(rng.uniform(1e-4, 0.011)), rng.normal(scale=0.02, size=3),
                              u / np.linalg.norm(u))
        posture = None
        if k % 3 == 1:
            posture = np.concatenate([rng.uniform(lower, upper), rng.normal(size=n)])
        elif k % 3 == 2:
            posture = np.full(2 * n, np.nan)
        yield (q_d, rng.normal(scale=0.0 if calm else 0.2, size=n),
               rng.normal(scale=0.0 if calm else 0.003, size=6), X_d,
               rng.normal(scale=0.0 if calm else 0.05, size=6), q_m, X_m, sensed,
               rng.integers(-1, 2, size=n).astype(float) if k % 2 else None, posture)


@compiled
@pytest.mark.parametrize("modules,calibration", [(2, "desired"), (2, "measured"),
                                                 (4, "desired")])
def test_the_compiled_ik_step_agrees_with_the_numpy_step(modules, calibration):
    """To 1e-12, the rates to 1e-12 or 1e-15 cond(A), whichever is larger: the two
    kinematics (the product of exponentials, Drake's plant) agree to rounding, and eq.
    19's solve scales a rounding difference by its condition number (up to 4e4 for the
    13-joint arm near its straight start, where the damping alone keeps it regular)."""
    from emrm_drake.arm.spec import ArmSpec
    from emrm_drake.systems.oca_ik import OcaIk, OcaIkParams, wdls_problem

    ik = OcaIk(ArmSpec(modules=modules), {}, OcaIkParams(calibration=calibration))
    rng = np.random.default_rng(modules)
    period = ik.params.period
    kinds = set()
    for k, args in enumerate(_ik_cases(rng, ik, 120)):
        if k % 2:  # as the diagram's state and inputs come: read-only
            args = tuple(_read_only(a) if isinstance(a, np.ndarray) else a for a in args)
        c, r = ik.step(*args), ik.step_numpy(*args)
        assert c["active"] == r["active"]
        kinds.add((r["active"] > 0, args[9] is not None, bool(np.any(r["bounds_active"]))))
        np.testing.assert_array_equal(c["bounds_active"], r["bounds_active"])
        np.testing.assert_array_equal(c["clearance"], r["clearance"])
        for key in ("q_d", "offset", "task_jacobian", "task_rate", "obstacle_jacobian",
                    "obstacle_weight"):
            np.testing.assert_allclose(c[key], r[key], rtol=0, atol=1e-12, err_msg=key)
        obstacles = ((r["obstacle_jacobian"], r["obstacle_weight"],
                      np.zeros(r["active"])) if r["active"] else None)
        A = wdls_problem(ik.wdls, args[0], r["task_jacobian"], r["task_rate"], obstacles,
                         args[1])[0]
        tol = max(1e-12, 1e-15 * np.linalg.cond(A))
        np.testing.assert_allclose(c["v_d"], r["v_d"], rtol=0, atol=tol)
        np.testing.assert_allclose(c["a_d"] * period, r["a_d"] * period, rtol=0, atol=tol)
    # every kind of period was met: obstacle tasks, a posture, bounds binding, and not
    assert {(True, True, True), (False, False, False), (True, False, True)} <= kinds, kinds


@compiled
def test_the_ik_step_is_the_compiled_one_unless_told_not_to(monkeypatch):
    from emrm_drake.arm.spec import ArmSpec
    from emrm_drake.systems import oca_ik

    ik = oca_ik.OcaIk(ArmSpec(), {})
    args = next(_ik_cases(np.random.default_rng(0), ik, 1))
    calls = []
    monkeypatch.setattr(oca_ik, "ik_step_core", lambda *a: calls.append(1) or
                        __import__("emrm_drake.systems.ik_core", fromlist=["x"]).ik_step_core(*a))
    monkeypatch.setenv("EMRM_JIT", "0")
    ik.step(*args)
    assert not calls
    monkeypatch.delenv("EMRM_JIT")
    ik.step(*args)
    assert calls


# ----------------------------------------------------------------- the compiled periods


@compiled
def test_the_compiled_so3_maps_agree_with_lie():
    """Random rotations, small ones (the log's first branch), and near pi (its symmetric
    branch), both signs of the axis."""
    from emrm_drake.mechanics import lie, lie_core

    rng = np.random.default_rng(21)
    for k in range(600):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = (rng.uniform(0, np.pi), rng.uniform(0, 1e-10),
                 np.pi - rng.uniform(0, 0.1))[k % 3]
        w = angle * axis
        np.testing.assert_allclose(lie_core.so3_exp(w), lie.so3_exp(w), rtol=0, atol=1e-15)
        R = lie.so3_exp(w)
        np.testing.assert_allclose(lie_core.so3_log(R), lie.so3_log(R), rtol=0, atol=1e-12)
        B = lie.so3_exp(rng.normal(size=3))
        np.testing.assert_allclose(lie_core.mul3(R, B), R @ B, rtol=0, atol=1e-15)


@compiled
@pytest.mark.parametrize("tool_length,repulsion", [(0.02, "goal-aware"), (0.0, "khatib")])
def test_the_compiled_planner_period_agrees_with_the_numpy_step(tool_length, repulsion):
    """The planner system's compiled update (`field_core.planner_step_core`) against
    `PotentialField.step` (with the compiled field, itself held to numpy above) on random
    states: the reference, its velocity, the status and the memory to 1e-12, the lag's
    replanning, the stall timer and the tangent memory exercised."""
    from pydrake.math import RigidTransform, RotationMatrix

    from emrm_drake.mechanics.lie import so3_exp
    from emrm_drake.systems import field_core
    from emrm_drake.systems.planner import (PlannerParams, PotentialFieldPlanner,
                                            step_params)

    rng = np.random.default_rng(22)
    seen = {"replanned": 0, "stalled": 0, "timer": 0, "tangent": 0}
    for k in range(200):
        obs = _random_obstacles(rng, 1 + k % 4)
        goal = RigidTransform(RotationMatrix(so3_exp(rng.normal(size=3))),
                              rng.normal(scale=0.05, size=3))
        params = PlannerParams(repulsion=repulsion, influence_distance=0.03,
                               stall_time=(0.3, 0.0, 0.4)[k % 3], stall_speed=0.05,
                               tangent_release=("half-space", "clear-path")[k % 2])
        planner = PotentialFieldPlanner(obs, params, tool_length=tool_length)
        core = planner.core
        core.set_goal(goal)
        m = len(obs)
        p = np.asarray(obs[0].position) + rng.normal(scale=0.02, size=3)
        R = so3_exp(rng.normal(size=3))
        state = core.initial_state(RigidTransform(RotationMatrix(R), p))
        state.tangents = np.where(rng.uniform(size=(m, 1)) < 0.5, rng.normal(size=(m, 3)), 0.0)
        state.passed = (rng.uniform(size=m) < 0.3).astype(float)
        state.stall_timer = float(rng.uniform(0, 0.5))
        lag = (0.0, 0.01, 0.03)[k % 3]  # under max_lag, between it and replan_lag, beyond
        d = rng.normal(size=3)
        measured = RigidTransform(RotationMatrix(R), p + lag * d / np.linalg.norm(d))
        goal_vector = planner._goal_vector()
        memory = np.concatenate([state.R_ref.ravel(), state.tangents.ravel(), state.passed,
                                 [state.stall_timer], goal_vector])
        timer = state.stall_timer
        out = field_core.planner_step_core(_read_only(state.p_ref), _read_only(memory),
                                           measured.translation(), goal_vector,
                                           core.packed.kind, core.packed.R, core.packed.c,
                                           core.packed.rotated, core.packed.params,
                                           step_params(core))
        ref = core.step(state, measured)
        ref_memory = np.concatenate([ref.R_ref.ravel(), ref.tangents.ravel(), ref.passed,
                                     [ref.stall_timer], goal_vector])
        np.testing.assert_allclose(out[0], ref.p_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out[1], np.concatenate([ref.omega, ref.v]), rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(out[2], [float(ref.stalled),
                                            np.linalg.norm(core.goal_p - ref.p_ref)],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(out[3], ref_memory, rtol=0, atol=1e-12)
        seen["replanned"] += lag > params.replan_lag
        seen["stalled"] += bool(ref.stalled) and params.stall_time > 0
        seen["timer"] += ref.stall_timer > timer  # a stall building up
        seen["tangent"] += int(np.abs(ref.tangents).sum() > 0)
    assert all(v > 5 for v in seen.values()), seen


@compiled
def test_an_unfinished_compiled_solve_hands_the_period_to_bvls(monkeypatch):
    """With no active-set move allowed, a period whose bounds bind leaves the compiled
    solve unfinished: BVLS (exact, to its tolerance) gives the numpy step's rates."""
    from emrm_drake.arm.spec import ArmSpec
    from emrm_drake.systems import oca_ik

    ik = oca_ik.OcaIk(ArmSpec(), {})
    scalars = ik._scalars
    monkeypatch.setattr(ik, "_scalars", lambda: np.r_[scalars()[:11], 0.0, scalars()[12:]])
    calls = []
    bvls = oca_ik._bvls
    monkeypatch.setattr(oca_ik, "_bvls", lambda *a: calls.append(1) or bvls(*a))
    fell_back = 0
    for args in _ik_cases(np.random.default_rng(5), ik, 40):
        before = len(calls)
        c = ik.step(*args)
        r = ik.step_numpy(*args)  # its own solve finishes: at most 120 moves
        if len(calls) > before:
            fell_back += 1
            np.testing.assert_allclose(c["v_d"], r["v_d"], rtol=0, atol=1e-8)
            np.testing.assert_allclose(c["q_d"], r["q_d"], rtol=0, atol=1e-10)
    assert fell_back >= 5


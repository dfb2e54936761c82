"""Benchmark: the compiled numeric cores (numba, the `fast` extra) against their numpy
references, per call, on the problems they meet.

    .venv/bin/python bench/cores.py [--calls 5000]

`box_qp` (the OCA-IK's bounded solve, eq. 19): 7-joint problems with free optima, with
tight boxes (most bounds active) and warm starts. The potential field's velocity
(`planner.field_velocity`, eq. 40-51, and `field_core`): the reference inside the
obstacles' influence, with the tool's 5 points and the clear-path release, among 1 and
among 10 obstacles of every shape. The OCA-IK's whole period (`OcaIk.step` against
`OcaIk.step_numpy`), 2 and 6 modules, with 0-4 sensed links. Prints each first call's cost
(compiling, or loading
numba's cache: runtime/jit.py says where), then microseconds per call of each path and
their ratio, measured in the same run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ["EMRM_JIT"] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from emrm_drake.arm.spec import ArmSpec  # noqa: E402
from emrm_drake.runtime import jit  # noqa: E402
from emrm_drake.systems.field_core import PackedObstacles  # noqa: E402
from emrm_drake.systems.obstacles import SHAPES  # noqa: E402
from emrm_drake.systems.oca_ik import OcaIk, box_qp, box_qp_numpy  # noqa: E402
from emrm_drake.systems.planner import (FieldState, PlannerParams,  # noqa: E402
                                        compiled_field_velocity, field_velocity)


def problems(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        M = rng.normal(size=(10, 7))
        scale = 0.05 if k % 2 else 1.0
        out.append((M.T @ M + 1e-3 * np.eye(7), 3.0 * rng.normal(size=7),
                    -scale * rng.uniform(0.1, 1, 7), scale * rng.uniform(0.1, 1, 7)))
    return out


def field_cases(count: int, obstacles: int, seed: int = 0):
    """(p, goal, obstacles, params, state, tool) with p inside the influence."""
    rng = np.random.default_rng(seed)
    params = PlannerParams(tangent_release="clear-path", influence_distance=0.03)
    out = []
    for k in range(count):
        obs = []
        for j in range(obstacles):
            ob = list(SHAPES.values())[j % len(SHAPES)].random(f"o{j}", rng)
            ob.position = rng.uniform(-0.04, 0.04, 3).tolist()
            obs.append(ob)
        p = np.asarray(obs[0].position) + rng.normal(scale=0.015, size=3)
        state = FieldState(p, np.eye(3), np.zeros(3), np.zeros(3),
                           np.zeros((obstacles, 3)), np.zeros(obstacles))
        out.append((p, -p, obs, params, state, 0.02 * rng.normal(size=3)))
    return out


def per_call(fn, cases, calls: int) -> float:
    start = time.perf_counter()
    for k in range(calls):
        fn(*cases[k % len(cases)])
    return (time.perf_counter() - start) / calls * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000)
    args = parser.parse_args()
    if not jit.COMPILED:
        print("numba is not installed (pip install 'emrm-drake[fast]'): nothing to compare")
        return 1
    cases = problems(64)
    start = time.perf_counter()
    box_qp(*cases[0])
    print(f"first compiled call (compile or load the cache in {jit.cache_dir()}): "
          f"{time.perf_counter() - start:.2f} s")
    numpy_us = per_call(box_qp_numpy, cases, args.calls)
    compiled_us = per_call(box_qp, cases, args.calls)
    print(f"box_qp, 7 joints: numpy {numpy_us:.1f} us, compiled {compiled_us:.1f} us per call, "
          f"{numpy_us / compiled_us:.1f}x faster ({os.cpu_count()} cores)")
    for count in (1, 10):
        cases = field_cases(64, count)
        packed = [PackedObstacles(c[2]) for c in cases]
        compiled = [(pk, p, goal, params, state, tool)
                    for pk, (p, goal, _, params, state, tool) in zip(packed, cases)]
        start = time.perf_counter()
        compiled_field_velocity(*compiled[0])
        first = time.perf_counter() - start
        numpy_us = per_call(field_velocity, cases, args.calls)
        compiled_us = per_call(compiled_field_velocity, compiled, args.calls)
        print(f"field_velocity, {count} obstacle(s): first compiled call {first:.2f} s; numpy "
              f"{numpy_us:.1f} us, compiled {compiled_us:.1f} us per call, "
              f"{numpy_us / compiled_us:.1f}x faster")
    for modules in (2, 6):
        ik = OcaIk(ArmSpec(modules=modules), {})
        cases = list(ik_cases(np.random.default_rng(modules), ik, 64))
        start = time.perf_counter()
        ik.step(*cases[0])
        first = time.perf_counter() - start
        numpy_us = numpy_path(lambda: per_call(ik.step_numpy, cases, args.calls))
        compiled_us = per_call(ik.step, cases, args.calls)
        print(f"OCA-IK period, {modules} modules ({ik.n} joints): first compiled call "
              f"{first:.2f} s; numpy {numpy_us:.1f} us, compiled {compiled_us:.1f} us per "
              f"call, {numpy_us / compiled_us:.1f}x faster")
    planner_us = planner_period(args.calls)
    print(f"planner period, 4 obstacles: numpy {planner_us[0]:.1f} us, compiled "
          f"{planner_us[1]:.1f} us per call, {planner_us[0] / planner_us[1]:.1f}x faster")
    return 0


def planner_period(calls: int) -> tuple[float, float]:
    """The planner's whole period, `PotentialField.step` on numpy (its state built and its
    memory packed as `PotentialFieldPlanner._update` does) against
    `field_core.planner_step_core`, among 4 obstacles with the tool."""
    from pydrake.math import RigidTransform

    from emrm_drake.systems import field_core
    from emrm_drake.systems.planner import PotentialFieldPlanner, step_params

    rng = np.random.default_rng(4)
    obs = []
    for j in range(4):
        ob = list(SHAPES.values())[j].random(f"o{j}", rng)
        ob.position = rng.uniform(-0.04, 0.04, 3).tolist()
        obs.append(ob)
    planner = PotentialFieldPlanner(obs, PlannerParams(influence_distance=0.03),
                                    tool_length=0.02)
    numpy_core = numpy_path(lambda: PotentialFieldPlanner(  # its field on numpy too
        obs, PlannerParams(influence_distance=0.03), tool_length=0.02).core)
    core, packed = planner.core, planner.core.packed
    for c in (core, numpy_core):
        c.set_goal(RigidTransform([-0.05, -0.02, 0.01]))
    start = RigidTransform(np.asarray(obs[0].position) + [0.0, 0.0, 0.02])
    state = core.initial_state(start)
    goal = planner._goal_vector()
    memory = np.concatenate([state.R_ref.ravel(), state.tangents.ravel(), state.passed,
                             [state.stall_timer], goal])
    p_meas = start.translation()

    def numpy_step():
        s = numpy_core.initial_state(start)
        numpy_core.step(s, start)
        np.concatenate([s.R_ref.ravel(), s.tangents.ravel(), s.passed, [s.stall_timer], goal])

    def compiled_step():
        field_core.planner_step_core(state.p_ref, memory, p_meas, goal, packed.kind,
                                     packed.R, packed.c, packed.rotated, packed.params,
                                     step_params(core))

    compiled_step()
    numpy_us = numpy_path(lambda: per_call(numpy_step, [()], calls))
    return numpy_us, per_call(compiled_step, [()], calls)


def numpy_path(measure):
    """`measure()` with the compiled cores off: the numpy step's own solve included."""
    os.environ["EMRM_JIT"] = "0"
    try:
        return measure()
    finally:
        os.environ["EMRM_JIT"] = "1"


def ik_cases(rng, ik, count):
    """IK periods near the nominal tip pose, the arm moving, 0-4 sensed links."""
    from emrm_drake.mechanics.kinematics import forward_kinematics

    n = ik.n
    for k in range(count):
        q_d = rng.uniform(ik.lower, ik.upper)
        q_m = (q_d + rng.normal(scale=0.01, size=n)).clip(ik.lower, ik.upper)
        sensed = {}
        for i in rng.choice(np.arange(1, ik._nb), size=k % 5, replace=False):
            u = rng.normal(size=3)
            sensed[int(i)] = (float(rng.uniform(1e-3, 0.01)), rng.normal(scale=0.02, size=3),
                              u / np.linalg.norm(u))
        yield (q_d, rng.normal(scale=0.02, size=n), np.zeros(6),
               forward_kinematics(ik.spec, q_d + rng.normal(scale=0.01, size=n)),
               rng.normal(scale=0.01, size=6), q_m, forward_kinematics(ik.spec, q_m), sensed,
               np.zeros(n), None)


if __name__ == "__main__":
    raise SystemExit(main())

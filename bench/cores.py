"""Benchmark: the compiled numeric cores (numba, the `fast` extra) against their numpy
references, per call, on the problems they meet.

    .venv/bin/python bench/cores.py [--calls 5000]

`box_qp` (the OCA-IK's bounded solve, eq. 19): 7-joint problems with free optima, with
tight boxes (most bounds active) and warm starts. Prints the first call's cost (compiling,
or loading numba's cache: runtime/jit.py says where), then microseconds per call of each
path and their ratio, measured in the same run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ["EMRM_JIT"] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from emrm_drake.runtime import jit  # noqa: E402
from emrm_drake.systems.oca_ik import box_qp, box_qp_numpy  # noqa: E402


def problems(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        M = rng.normal(size=(10, 7))
        scale = 0.05 if k % 2 else 1.0
        out.append((M.T @ M + 1e-3 * np.eye(7), 3.0 * rng.normal(size=7),
                    -scale * rng.uniform(0.1, 1, 7), scale * rng.uniform(0.1, 1, 7)))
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

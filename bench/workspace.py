"""Benchmark: workspace samples per second, vectorised numpy against a Drake context loop.

    .venv/bin/python bench/workspace.py [--samples 4000000] [--drake-samples 5000]
                                        [--repeats 5] [--out runs/bench/workspace]

For the EMRM (2 and 6 modules) and the JPL arm, one "sample" is: draw joint values in
the limits (uniform, a quarter of them at the bounds, as the workspace sampler draws) and
compute the `ee_tip` position. Columns, all in this run:
  * `position_path`: emrm_drake.analysis.tip_sampling (sample_with_bounds + tip_positions_T
    in float32, as the sampler runs),
    chunks of 2^16 samples: the path `emrm workspace` uses;
  * `full_workspace`: reachable_workspace() itself, with voxel marking and the 13
    symmetry transforms (what a user waits for);
  * `poe_4x4`: kinematics.forward_kinematics (4x4 products) on the same batch size;
  * `drake_loop`: per sample, plant.SetPositions + ee_tip CalcPoseInWorld on one context.
Goal: >= 1e6 samples/s per core on the position path and >= 50x the Drake loop.
numpy is pinned to one thread, so "per core" is what is measured. Best of --repeats
rounds; each round runs every column back to back.
Writes <out>.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from emrm_drake import ArmSpec, SerpentineSpec  # noqa: E402
from emrm_drake.analysis.tip_sampling import (sample_joints_T, sample_with_bounds,  # noqa: E402
                                              tip_positions_T)
from emrm_drake.analysis.workspace import reachable_workspace  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.mechanics.kinematics import forward_kinematics  # noqa: E402
from emrm_drake.arm.plant import make_plant, tip_frame  # noqa: E402

CHUNK = 1 << 16  # as reachable_workspace


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def position_path(chain, samples, rng):
    def run():
        done = 0
        while done < samples:
            m = min(CHUNK, samples - done)
            tip_positions_T(chain, sample_with_bounds(chain, rng, m))
            done += m
    return run


def poe_path(chain, samples, rng):
    def run():
        done = 0
        while done < samples:
            m = min(CHUNK // 8, samples - done)
            forward_kinematics(chain, sample_joints_T(chain, rng, m).T)
            done += m
    return run


def drake_loop(spec, samples, rng):
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    frame = tip_frame(plant)
    chain = spec.chain()

    def run():
        q = sample_joints_T(chain, rng, samples).T
        for qi in q:
            plant.SetPositions(ctx, qi)
            frame.CalcPoseInWorld(ctx).translation()
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4_000_000)
    ap.add_argument("--drake-samples", type=int, default=5_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("runs/bench/workspace"))
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    specs = {"emrm2": ArmSpec(), "emrm6": ArmSpec(modules=6), "jpl": SerpentineSpec()}
    rows = {}
    for name, spec in specs.items():
        chain = spec.chain()
        # columns -> (callable, samples per call); every round runs all of them back to
        # back, so a burst of load on a shared machine hits all columns alike
        columns = {
            "position_path": (position_path(chain, args.samples, rng), args.samples),
            "poe_4x4": (poe_path(chain, args.samples // 20, rng), args.samples // 20),
            "drake_loop": (drake_loop(spec, args.drake_samples, rng), args.drake_samples),
            "full_workspace": (lambda: reachable_workspace(spec, args.samples, 0.005),
                               args.samples),
        }
        best = {k: np.inf for k in columns}
        for _ in range(args.repeats):
            for k, (fn, _count) in columns.items():
                best[k] = min(best[k], timed(fn))
        r = {"dof": chain.num_dof}
        r.update({k: columns[k][1] / best[k] for k in columns})
        r["position_over_drake"] = r["position_path"] / r["drake_loop"]
        r["position_over_poe"] = r["position_path"] / r["poe_4x4"]
        r["goal_1e6_per_core"] = r["position_path"] >= 1e6
        r["goal_50x_drake"] = r["position_over_drake"] >= 50
        rows[name] = r
        print(f"{name:6s} ({r['dof']:2d} DOF): position path {r['position_path'] / 1e6:6.2f} M/s, "
              f"full workspace {r['full_workspace'] / 1e6:5.2f} M/s, 4x4 POE "
              f"{r['poe_4x4'] / 1e6:5.3f} M/s, Drake loop {r['drake_loop'] / 1e3:6.1f} k/s; "
              f"position / Drake = {r['position_over_drake']:6.0f}x, / POE = "
              f"{r['position_over_poe']:4.1f}x", flush=True)
    write_json(args.out.with_suffix(".json"), {
        "samples": args.samples, "drake_samples": args.drake_samples, "repeats": args.repeats,
        "machine": platform.processor() or platform.machine(), "numpy": np.__version__,
        "threads": "numpy pinned to one thread", "results": rows})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

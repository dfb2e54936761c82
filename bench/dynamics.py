"""Benchmark: emrm_drake.mechanics.dynamics (numpy) against Drake's C++ for N = 2..10 modules.

    .venv/bin/python bench/dynamics.py [--modules 2 10] [--repeats 15] [--out runs/bench/dynamics]

Per-call microseconds of
  * numpy recursive Newton-Euler `inverse_dynamics` (one state per call, and per state in
    a batch of 1000), vs Drake's SetPositionsAndVelocities + CalcForceElementsContribution +
    CalcInverseDynamics (the same tau, gravity included);
  * numpy global-matrix-form `mass_matrix` and `coriolis_matrix`, vs Drake's SetPositions
    + CalcMassMatrix and SetPositionsAndVelocities + CalcBiasTerm.
Every timing is the best of `--repeats` rounds of a loop over 50 random states; a round
runs every module count and function, numpy and Drake back to back, so that bursts of load
on a shared machine hit all columns alike. Ratios are numpy /
Drake from the same run. Growth with N: a least-squares line t = a + b N with its R^2,
the marginal cost per module over the lower and the upper half of the range (equal for
linear growth, rising for superlinear), and t(N_last) / t(N_first).

numpy's BLAS is pinned to one thread (Drake's dynamics are single-threaded, and threading
6n x 6n products on a shared two-core machine made them slower, not faster).
Writes <out>.json and <out>.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from pydrake.multibody.tree import MultibodyForces  # noqa: E402

from emrm_drake import ArmSpec  # noqa: E402
from emrm_drake.mechanics.dynamics import coriolis_matrix, inverse_dynamics, mass_matrix  # noqa: E402
from emrm_drake.runtime.files import save_figure, write_json  # noqa: E402
from emrm_drake.arm.spec import MAX_MODULES  # noqa: E402
from emrm_drake.arm.plant import make_plant  # noqa: E402

STATES = 50
BATCH = 1000


def best_us(fn, states, repeats):
    """Best over rounds of the mean per-call time (us) of fn over all states."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for s in states:
            fn(*s)
        best = min(best, (time.perf_counter() - t0) / len(states))
    return best * 1e6


def setup(modules, rng):
    """Timed callables for one module count: {name: (numpy, drake)}, plus the batch."""
    spec = ArmSpec(modules=modules)
    chain = spec.chain()
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    forces = MultibodyForces(plant)
    n = spec.num_dof
    q = rng.uniform(chain.lower_limits, chain.upper_limits, size=(STATES, n))
    v = rng.uniform(-1, 1, size=(STATES, n))
    a = rng.normal(size=(STATES, n))
    x = np.hstack([q, v])
    states = list(zip(q, v, a, x))

    def drake_id(q, v, a, x):
        plant.SetPositionsAndVelocities(ctx, x)
        plant.CalcForceElementsContribution(ctx, forces)
        return plant.CalcInverseDynamics(ctx, a, forces)

    def drake_M(q, v, a, x):
        plant.SetPositions(ctx, q)
        return plant.CalcMassMatrix(ctx)

    def drake_Cv(q, v, a, x):
        plant.SetPositionsAndVelocities(ctx, x)
        return plant.CalcBiasTerm(ctx)

    pairs = {
        "inverse_dynamics": (lambda q, v, a, x: inverse_dynamics(spec, q, v, a), drake_id),
        "mass_matrix": (lambda q, v, a, x: mass_matrix(spec, q), drake_M),
        "coriolis": (lambda q, v, a, x: coriolis_matrix(spec, q, v) @ v, drake_Cv),
    }
    # the same numbers, or the timing compares different work
    for s in states[:3]:
        for ours, theirs in pairs.values():
            assert np.allclose(ours(*s), theirs(*s), rtol=1e-8, atol=1e-12)
    qb = rng.uniform(chain.lower_limits, chain.upper_limits, size=(BATCH, n))
    vb, ab = rng.uniform(-1, 1, size=(2, BATCH, n))
    batch = lambda: inverse_dynamics(spec, qb, vb, ab)  # noqa: E731
    return {"modules": modules, "dof": n, "states": states, "pairs": pairs, "batch": batch}


def measure(cases, repeats, progress):
    """Rounds over every module count and function, numpy and Drake back to back, so
    that a burst of load on the machine hits all columns alike; keep the best round."""
    rows = [{"modules": c["modules"], "dof": c["dof"]} for c in cases]
    for _ in progress(range(repeats)):
        for c, row in zip(cases, rows):
            for name, (ours, theirs) in c["pairs"].items():
                for key, fn in ((f"{name}_numpy_us", ours), (f"{name}_drake_us", theirs)):
                    row[key] = min(row.get(key, np.inf), best_us(fn, c["states"], 1))
            key = "inverse_dynamics_batched_numpy_us"
            row[key] = min(row.get(key, np.inf), best_us(c["batch"], [()], 1) / BATCH)
    for row in rows:
        for name in ("inverse_dynamics", "mass_matrix", "coriolis"):
            row[f"{name}_ratio"] = row[f"{name}_numpy_us"] / row[f"{name}_drake_us"]
    return rows


def growth(ns, dofs, t):
    """Line fit t = a + b N with its R^2; the marginal cost per module over the lower and
    the upper half of the range (equal for linear growth); t(last)/t(first) beside the
    DOF ratio."""
    ns, t = np.asarray(ns, float), np.asarray(t, float)
    b, a = np.polyfit(ns, t, 1)
    r2 = 1.0 - np.sum((t - (a + b * ns)) ** 2) / np.sum((t - t.mean()) ** 2)
    mid = len(ns) // 2
    return {"intercept_us": a, "us_per_module": b, "r2_linear": r2,
            "marginal_lower_us": (t[mid] - t[0]) / (ns[mid] - ns[0]),
            "marginal_upper_us": (t[-1] - t[mid]) / (ns[-1] - ns[mid]),
            "growth_factor": t[-1] / t[0], "dof_ratio": dofs[-1] / dofs[0]}


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    N = [r["modules"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    series = [("inverse_dynamics_numpy_us", "numpy recursive Newton-Euler (eq. 35-37)", "C0", "-o"),
              ("inverse_dynamics_drake_us", "Drake CalcInverseDynamics", "C0", "--s"),
              ("mass_matrix_numpy_us", "numpy M = S'G'JGS (eq. 39)", "C1", "-o"),
              ("mass_matrix_drake_us", "Drake CalcMassMatrix", "C1", "--s"),
              ("coriolis_numpy_us", "numpy C(q, v) v, matrix form (eq. 39)", "C2", "-o"),
              ("coriolis_drake_us", "Drake CalcBiasTerm", "C2", "--s"),
              ("inverse_dynamics_batched_numpy_us", f"numpy recursive, batch of {BATCH}",
               "C3", "-^")]
    for key, label, color, style in series:
        ax.plot(N, [r[key] for r in rows], style, color=color, label=label)
    ax.set_xlabel("modules N (3N + 1 DOF)")
    ax.set_ylabel("time per state (us)")
    ax.set_yscale("log")
    ax.set_title("Dynamics cost per state vs number of modules")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    save_figure(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--modules", type=int, nargs=2, default=(2, MAX_MODULES),
                   metavar=("FIRST", "LAST"), help="range of module counts (1..10)")
    p.add_argument("--repeats", type=int, default=15, help="interleaved timing rounds (>= 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/bench/dynamics", help="output path without suffix")
    args = p.parse_args(argv)
    lo, hi = args.modules
    if not 1 <= lo < hi <= MAX_MODULES:
        p.error(f"--modules must satisfy 1 <= FIRST < LAST <= {MAX_MODULES} (got {lo} {hi})")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1 (got {args.repeats})")
    rng = np.random.default_rng(args.seed)
    cases = [setup(N, rng) for N in range(lo, hi + 1)]
    progress = lambda it: it  # noqa: E731
    if sys.stderr.isatty():
        from tqdm import tqdm

        progress = lambda it: tqdm(it, desc="timing rounds", file=sys.stderr)  # noqa: E731
    rows = measure(cases, args.repeats, progress)

    head = ("N", "DOF", "ID numpy", "ID Drake", "ratio", "ID batch", "M numpy", "M Drake",
            "ratio", "Cv numpy", "Cv Drake", "ratio")
    print("per-call microseconds (numpy / Drake measured in this run)")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [r["modules"], r["dof"]]
        for name in ("inverse_dynamics", "mass_matrix", "coriolis"):
            cells += [f"{r[name + '_numpy_us']:.0f}", f"{r[name + '_drake_us']:.1f}",
                      f"{r[name + '_ratio']:.1f}"]
            if name == "inverse_dynamics":
                cells.append(f"{r['inverse_dynamics_batched_numpy_us']:.1f}")
        print("| " + " | ".join(str(c) for c in cells) + " |")
    N = [r["modules"] for r in rows]
    dofs = [r["dof"] for r in rows]
    fits = {}
    mid = N[len(N) // 2]
    print(f"\ngrowth with N: line t = a + b N (us) and its R^2; marginal us per module "
          f"for N = {N[0]}..{mid} and {mid}..{N[-1]} (equal if linear); t(N={N[-1]}) / "
          f"t(N={N[0]}) (DOF ratio {dofs[-1] / dofs[0]:.2f})")
    for key in [k for k in rows[0] if k.endswith("_us")]:
        fits[key] = f = growth(N, dofs, [r[key] for r in rows])
        print(f"  {key:36s} a = {f['intercept_us']:6.1f}  b = {f['us_per_module']:6.2f}"
              f"  R^2 = {f['r2_linear']:.3f}  marginal {f['marginal_lower_us']:6.2f} -> "
              f"{f['marginal_upper_us']:6.2f}  growth x{f['growth_factor']:.2f}")
    out = Path(args.out)
    write_json(out.with_suffix(".json"), {
        "command": "bench/dynamics.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "states_per_round": STATES, "batch": BATCH, "repeats": args.repeats,
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "rows": rows, "growth": fits})
    plot(rows, out.with_suffix(".png"))
    print(f"\nwrote {out.with_suffix('.json')} and {out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

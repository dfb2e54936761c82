"""Benchmark: the hyper-redundant EMRM, N = 2..10 modules (7 to 31 DOF), cost against N.

    .venv/bin/python bench/scaling.py [--modules 2 10] [--repeats 5] [--out runs/bench/scaling]
                                      [--png docs/scaling.png]

Per N, the best of `--repeats` rounds of
  * model build: ArmSpec(modules=N) -> SDF -> a finalized Drake MultibodyPlant (`make_plant`);
  * FK and Jacobian: numpy POE `forward_kinematics` + `space_jacobian`, per configuration in
    a batch of 1000, and Drake's SetPositions + CalcRelativeTransform +
    CalcJacobianSpatialVelocity at ee_tip, per call;
  * dynamics: numpy `mass_matrix` + `inverse_dynamics` per configuration in a batch of 200,
    and Drake's CalcMassMatrix + CalcInverseDynamics per call (bench/dynamics.py has the
    detailed comparison);
  * one closed-loop simulated second: the case study carried over to N modules
    (`scenario.hyper_redundant_scenario`: the goal at the case study's offset from the
    straight start, the rock at 40 % of the path, no disturbance, extension effort
    max(40 N, 2 x the arm's weight)), BELBIC-SMC, the whole diagram (planner, OCA-IK,
    controller, discrete plant, the IK's IR-sensor queries); simulation wall time only, the build
    is timed separately (best of min(repeats, 3) runs of the same deterministic run);
  * the closed loop on either numeric path, numpy (`EMRM_JIT=0`, before the compiled cores)
    and compiled (`EMRM_JIT=1`, numba), interleaved in the same run: its real-time factor,
    and its wall time over that of the station alone driven open-loop by the torques the
    closed loop logged (bench/case_study.py's `replayed`: the plant's own cost on that
    trajectory), best of min(repeats, 3) each; and, for the last N, where its time goes
    (bench/case_study.py's callback timers: ms per simulated second in each Python
    callback, and the rest, Drake's C++).
Growth order: the least-squares slope p of log t against log n (n = 3N + 1 DOF), i.e.
t ~ n^p, and the ratio t(N_last) / t(N_first) measured in the same run.
Writes <out>.json and <out>.png (and --png, a copy for the docs).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces  # noqa: E402

from emrm_drake.mechanics.dynamics import inverse_dynamics, mass_matrix  # noqa: E402
from emrm_drake.runtime.files import save_figure, write_json  # noqa: E402
from emrm_drake.mechanics.kinematics import forward_kinematics, space_jacobian  # noqa: E402
from emrm_drake.arm.spec import MAX_MODULES, ArmSpec  # noqa: E402
from emrm_drake.arm.plant import make_plant, tip_frame  # noqa: E402
from emrm_drake.systems.controllers import DISSERTATION  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/case_study.py's helpers

FK_BATCH = 1000
DYN_BATCH = 200
CALLS = 100

COLUMNS = (  # key, label
    ("build_ms", "model build (SDF -> plant) [ms]"),
    ("fk_jac_numpy_us", "FK + Jacobian, numpy batch [us/config]"),
    ("fk_jac_drake_us", "FK + Jacobian, Drake [us/call]"),
    ("dyn_numpy_us", "M + inverse dynamics, numpy batch [us/config]"),
    ("dyn_drake_us", "M + inverse dynamics, Drake [us/call]"),
    ("closed_loop_s", "1 simulated s, closed loop [s]"),
)


def best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def random_states(spec, rng, count):
    chain = spec.chain()
    lo, hi = chain.lower_limits, chain.upper_limits
    q = rng.uniform(lo, hi, size=(count, len(lo)))
    v = rng.uniform(-1.0, 1.0, size=q.shape) * chain.velocity_limits
    a = rng.uniform(-1.0, 1.0, size=q.shape)
    return q, v, a


def measure_kernels(modules: int, repeats: int, rng) -> dict:
    row = {"modules": modules, "dof": 3 * modules + 1}
    row["build_ms"] = 1e3 * best_of(lambda: make_plant(ArmSpec(modules=modules)), repeats)
    spec = ArmSpec(modules=modules)
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    tip, world = tip_frame(plant), plant.world_frame()
    forces = MultibodyForces(plant)
    q, v, a = random_states(spec, rng, FK_BATCH)
    forward_kinematics(spec, q[:2])  # warm the cached POE model
    row["fk_jac_numpy_us"] = 1e6 / FK_BATCH * best_of(
        lambda: (forward_kinematics(spec, q), space_jacobian(spec, q)), repeats)

    def drake_fk_jac():
        for k in range(CALLS):
            plant.SetPositions(ctx, q[k])
            plant.CalcRelativeTransform(ctx, world, tip)
            plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, tip, np.zeros(3),
                                              world, world)

    row["fk_jac_drake_us"] = 1e6 / CALLS * best_of(drake_fk_jac, repeats)
    qd, vd, ad = q[:DYN_BATCH], v[:DYN_BATCH], a[:DYN_BATCH]
    row["dyn_numpy_us"] = 1e6 / DYN_BATCH * best_of(
        lambda: (mass_matrix(spec, qd), inverse_dynamics(spec, qd, vd, ad)), repeats)

    def drake_dyn():
        for k in range(CALLS):
            plant.SetPositionsAndVelocities(ctx, np.concatenate([q[k], v[k]]))
            plant.CalcMassMatrix(ctx)
            plant.CalcForceElementsContribution(ctx, forces)
            plant.CalcInverseDynamics(ctx, a[k], forces)

    row["dyn_drake_us"] = 1e6 / CALLS * best_of(drake_dyn, repeats)
    return row


def closed_loop(modules: int, controller: str, repeats: int = 1) -> dict:
    from emrm_drake.batch.sweep import case_study_metrics
    from emrm_drake.experiments.scenario import hyper_redundant_scenario

    s = hyper_redundant_scenario(modules, duration=1.0, controller=controller)
    best = None
    for _ in range(repeats):  # the same deterministic run: keep the fastest
        t0 = time.perf_counter()
        m = case_study_metrics(s)
        total = time.perf_counter() - t0
        if best is None or m["wall_time_s"] < best[0]["wall_time_s"]:
            best = (m, total)
    m, total = best
    return {"closed_loop_s": m["wall_time_s"],
            "closed_loop_build_and_metrics_s": total - m["wall_time_s"],
            "closed_loop_final_error_m": m["final_position_error_m"],
            "closed_loop_rms_error_extensions_m": m["rms_error_extensions_m"],
            "closed_loop_rms_error_revolutes_rad": m["rms_error_revolutes_rad"],
            "closed_loop_collision_steps": m["collision_steps"],
            "extension_effort_N": s.spec().extension_effort}


def numeric_paths(modules: int, controller: str, repeats: int) -> dict:
    """Per path (numpy, compiled): the closed loop's real-time factor and its wall time
    over the plant replaying its torques; and the compiled path's speed-up."""
    from emrm_drake.experiments.case_study import build_case_study, simulate
    from emrm_drake.experiments.scenario import hyper_redundant_scenario
    from emrm_drake.runtime import jit

    from case_study import replayed, timed  # bench/case_study.py

    s = hyper_redundant_scenario(modules, duration=1.0, controller=controller)
    paths = ("numpy", "compiled") if jit.COMPILED else ("numpy",)
    walls = {p: [] for p in paths}
    plant = {p: [] for p in paths}
    previous = os.environ.get(jit.ENABLE_ENV)
    try:
        torques = {}
        for path in paths:
            os.environ[jit.ENABLE_ENV] = "1" if path == "compiled" else "0"
            _, arrays = simulate(build_case_study(s))
            torques[path] = (arrays["t"], arrays["tau"])
        for _ in range(repeats):
            for path in paths:
                os.environ[jit.ENABLE_ENV] = "1" if path == "compiled" else "0"
                walls[path].append(timed(build_case_study(s).diagram, s, s.duration))
                plant[path].append(timed(replayed(s, *torques[path]), s, s.duration))
    finally:
        if previous is None:
            os.environ.pop(jit.ENABLE_ENV, None)
        else:
            os.environ[jit.ENABLE_ENV] = previous
    row = {}
    for path in paths:
        row[f"real_time_factor_{path}"] = s.duration / min(walls[path])
        row[f"over_plant_{path}"] = min(walls[path]) / min(plant[path])
    if "compiled" in paths:
        row["compiled_speedup"] = min(walls["numpy"]) / min(walls["compiled"])
    return row


def where_the_time_goes(modules: int, controller: str) -> dict:
    """ms per simulated second in each Python callback of one closed-loop run, and the
    rest (bench/case_study.py's CALLBACKS and timers)."""
    from emrm_drake.experiments.case_study import build_case_study
    from emrm_drake.experiments.scenario import hyper_redundant_scenario
    from emrm_drake.runtime.timing import CallbackTimers

    from case_study import CALLBACKS, timed  # bench/case_study.py

    s = hyper_redundant_scenario(modules, duration=1.0, controller=controller)
    with CallbackTimers(CALLBACKS) as timers:
        case = build_case_study(s)
        timers.reset()
        wall = timed(case.diagram, s, s.duration)
    per_s = {k: 1e3 * v / s.duration for k, v in timers.seconds.items() if timers.calls[k]}
    per_s["rest: Drake C++"] = 1e3 * wall / s.duration - sum(per_s.values())
    return per_s


def growth_order(dof, t) -> float:
    """p of t ~ n^p, least squares in log-log."""
    return float(np.polyfit(np.log(dof), np.log(t), 1)[0])


def plot(rows, fits, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array([r["modules"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for key, label in COLUMNS:
        ax = axes[1] if key == "closed_loop_s" else axes[0]
        t = np.array([r[key] for r in rows])
        ax.plot(n, t, "o-", label=f"{label}; ~ n^{fits[key]:.2f}")
    for ax, title in zip(axes, ("kernels", "closed loop (BELBIC-SMC)")):
        ax.set_xlabel("modules N (DOF n = 3N + 1)")
        ax.set_yscale("log")
        ax.set_title(title)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("time [ms or us, see legend]")
    axes[1].set_ylabel("wall time per simulated second [s]")
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--modules", type=int, nargs=2, default=(2, MAX_MODULES),
                   metavar=("FIRST", "LAST"))
    p.add_argument("--repeats", type=int, default=5, help="rounds per kernel (>= 1)")
    p.add_argument("--controller", default=DISSERTATION)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/bench/scaling", help="output path without suffix")
    p.add_argument("--png", type=Path, default=None, help="also copy the plot here")
    p.add_argument("--paths-at", default="2,3,4,6,8,10", metavar="N,N,...",
                   help="the module counts whose closed loop is timed on both numeric paths")
    args = p.parse_args(argv)
    try:
        paths_at = sorted({int(k) for k in args.paths_at.split(",")})
    except ValueError:
        p.error(f"--paths-at must be module counts separated by commas (got {args.paths_at!r})")
    if not all(1 <= k <= MAX_MODULES for k in paths_at):
        p.error(f"--paths-at: every module count must be in 1..{MAX_MODULES}")
    first, last = args.modules
    if not (1 <= first < last <= MAX_MODULES) or args.repeats < 1:
        p.error(f"--modules must satisfy 1 <= FIRST < LAST <= {MAX_MODULES}, --repeats >= 1")
    rng = np.random.default_rng(args.seed)
    measure_kernels(first, 1, rng)  # warm-up: imports, caches, first-call costs
    closed_loop(first, args.controller)
    rows = []
    for n in range(first, last + 1):
        row = measure_kernels(n, args.repeats, rng)
        row.update(closed_loop(n, args.controller, min(args.repeats, 3)))
        if n in paths_at:
            row.update(numeric_paths(n, args.controller, min(args.repeats, 3)))
        rows.append(row)
        print(f"N={n:2d} n={row['dof']:2d}  " + "  ".join(
            f"{k}={row[k]:.4g}" for k, _ in COLUMNS), file=sys.stderr)
    dof = np.array([r["dof"] for r in rows], float)
    fits = {k: growth_order(dof, [r[k] for r in rows]) for k, _ in COLUMNS}
    ratios = {k: rows[-1][k] / rows[0][k] for k, _ in COLUMNS}
    out = Path(args.out)
    write_json(out.with_suffix(".json"), {"rows": rows, "growth_order_vs_dof": fits,
                                          f"ratio_N{last}_over_N{first}": ratios,
                                          "controller": args.controller,
                                          "repeats": args.repeats})
    png = plot(rows, fits, out.with_suffix(".png"))
    if args.png is not None and args.png.resolve() != Path(png).resolve():
        args.png.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, args.png)
    print("| N | DOF | " + " | ".join(label for _, label in COLUMNS) + " | final error [mm] |")
    print("|---" * (len(COLUMNS) + 3) + "|")
    for r in rows:
        print(f"| {r['modules']} | {r['dof']} | " + " | ".join(f"{r[k]:.3g}" for k, _ in COLUMNS)
              + f" | {r['closed_loop_final_error_m'] * 1e3:.1f} |")
    print("| growth order p (t ~ n^p) | | " + " | ".join(f"{fits[k]:.2f}" for k, _ in COLUMNS)
          + " | |")
    print(f"| ratio N={last} / N={first} | | " + " | ".join(f"{ratios[k]:.1f}" for k, _ in COLUMNS)
          + " | |")
    timed_rows = [r for r in rows if "real_time_factor_numpy" in r]
    if timed_rows:
        compiled = "real_time_factor_compiled" in timed_rows[0]
        print(f"\nthe closed loop ({args.controller}) on each numeric path, best of "
              f"{min(args.repeats, 3)}, {os.cpu_count()} cores:")
        print("| N | DOF | real-time factor, numpy | ... compiled | x the plant replaying its "
              "torques, numpy | ... compiled | compiled speed-up |")
        print("|---|---|---|---|---|---|---|")
        for r in timed_rows:
            cells = [f"{r['real_time_factor_numpy']:.2f}",
                     f"{r['real_time_factor_compiled']:.2f}" if compiled else "-",
                     f"{r['over_plant_numpy']:.2f}",
                     f"{r['over_plant_compiled']:.2f}" if compiled else "-",
                     f"{r['compiled_speedup']:.2f}x" if compiled else "-"]
            print(f"| {r['modules']} | {r['dof']} | " + " | ".join(cells) + " |")
    costs = where_the_time_goes(last, args.controller)
    print(f"\nwhere the time goes at N={last} (one timed run, ms per simulated second): "
          + ", ".join(f"{k} {v:.0f}" for k, v in costs.items()))
    write_json(out.with_suffix(".json"), {"rows": rows, "growth_order_vs_dof": fits,
                                          f"ratio_N{last}_over_N{first}": ratios,
                                          "controller": args.controller,
                                          "repeats": args.repeats,
                                          f"where_the_time_goes_N{last}_ms_per_s": costs})
    print(f"results: {out.with_suffix('.json')}, plot: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

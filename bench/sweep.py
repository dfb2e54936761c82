"""Sweep throughput on 1 and on 2 local Dask workers: the same short runs, timed whole.

    .venv/bin/python bench/sweep.py [--runs 16] [--duration 0.5] [--rounds 3]
                                    [--out runs/bench/sweep]

The runs are `emrm sweep`'s (`batch.sweep.run_sweep` on a local cluster of
single-threaded worker processes on 127.0.0.1): the case study with sign SMC for
`duration` simulated seconds, seeds 1..runs, no files but the table. The cluster is
started (and its workers warmed by one throw-away run each) before the clock starts, so
the timings are of the sweep itself, best of `rounds` sweeps on the same cluster (a
sweep of 16 short runs takes a few seconds, so one hiccup of the shared machine would
otherwise set the result). Both clusters are up together and their sweeps interleaved (a
round sweeps once on each, the order alternating), so a drift of the machine's speed
between the 1-worker and the 2-worker sweeps cannot pass for a scaling loss. The price:
the idle cluster's scheduler (in the client process) and its worker and nanny processes
keep their heartbeats going on the same cores while the other cluster sweeps.

Reports runs per second, the parallel efficiency of 2 workers (throughput on 2 / (2 x
throughput on 1): 100 % is perfect scaling; the machine has os.cpu_count() cores and the
client process, which also runs the local clusters' schedulers, shares them: its CPU time
per sweep is printed), each worker's peak resident memory, and how much a worker's
resident memory grows per run (after a garbage collection): `pydrake` keeps every
Python-derived system (planner, IK, pose sensor) alive after its last use, and
`run_scenario` frees the rest of each finished diagram (`release_diagram`), so what
stays is those systems. Everything goes to OUT.json.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.batch.sweep import (case_study_metrics, dask_client, execute,  # noqa: E402
                                    make_grid, run_sweep)
from emrm_drake.cli.args import HelpFormatter, float_in_range, int_in_range  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _rss_mb() -> float:
    import gc

    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2.0 ** 20


def _warm(client, grid) -> dict:
    """One throw-away run on each worker; returns each worker's resident memory after."""
    warm = [client.submit(execute, case_study_metrics, grid.scenario_text,
                          grid.overrides(grid.runs()[0]), pure=False, workers=[w])
            for w in client.scheduler_info()["workers"]]
    client.gather(warm)
    return client.run(_rss_mb)


def _sweep(client, grid) -> tuple[float, float, object]:
    with tempfile.TemporaryDirectory() as out:  # a fresh table: every run runs
        start, cpu = time.perf_counter(), time.process_time()
        report = run_sweep(grid, out, client, progress=False)
        return time.perf_counter() - start, time.process_time() - cpu, report


def measure(grid, rounds: int, counts=(1, 2)) -> list[dict]:
    """Best of `rounds` sweeps on each worker count, the counts' sweeps interleaved (one
    round sweeps once on each cluster, all of them up at once, the order alternating), so
    a drift of the shared machine's speed hits every count alike; `failed` counts the
    failed runs of every sweep."""
    with contextlib.ExitStack() as stack:
        clients = {w: stack.enter_context(dask_client(None, w)) for w in counts}
        before = {w: _warm(c, grid) for w, c in clients.items()}
        best = {w: {"wall": float("inf"), "cpu": float("inf")} for w in counts}
        reports, failed = {}, dict.fromkeys(counts, 0)
        for k in range(rounds):
            for w in (counts if k % 2 == 0 else counts[::-1]):
                wall, cpu, reports[w] = _sweep(clients[w], grid)
                failed[w] += reports[w].failed  # a failed run is quicker: count every one
                best[w]["wall"], best[w]["cpu"] = (min(best[w]["wall"], wall),
                                                   min(best[w]["cpu"], cpu))
        rows = []
        for w, client in clients.items():
            memory, after, report = client.run(_peak_rss_mb), client.run(_rss_mb), reports[w]
            growth = sum(after[k] - before[w][k] for k in after) / (rounds * report.ran)
            rows.append({"workers": w, "runs": report.ran, "failed": failed[w],
                         "wall_s": best[w]["wall"], "runs_per_s": report.ran / best[w]["wall"],
                         "client_cpu_s": best[w]["cpu"],
                         "peak_rss_mb_per_worker": sorted(memory.values()),
                         "rss_growth_mb_per_run": growth})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--runs", type=int_in_range(2, 1000), default=16, help="runs per sweep")
    ap.add_argument("--duration", type=float_in_range(0.05, 60.0, "s"), default=0.5,
                    help="simulated s per run")
    ap.add_argument("--rounds", type=int_in_range(1, 100), default=3,
                    help="sweeps per worker count, the best timed")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/sweep"))
    args = ap.parse_args(argv)
    grid = make_grid("case_study", ["controller=smc"], f"1-{args.runs}",
                     overrides={"duration": args.duration})
    rows = measure(grid, args.rounds)
    one, two = rows
    efficiency = two["runs_per_s"] / (2.0 * one["runs_per_s"])
    print(f"{args.runs} runs of {args.duration:g} s (case study, sign SMC), best of "
          f"{args.rounds} sweeps, {os.cpu_count()} cores")
    print(f"{'workers':>8}{'wall [s]':>10}{'runs/s':>9}{'client CPU [s]':>16}"
          f"{'peak RSS per worker [MB]':>28}{'RSS growth per run [MB]':>26}")
    for r in rows:
        rss = ", ".join(f"{m:.0f}" for m in r["peak_rss_mb_per_worker"])
        print(f"{r['workers']:>8}{r['wall_s']:>10.2f}{r['runs_per_s']:>9.2f}"
              f"{r['client_cpu_s']:>16.2f}{rss:>28}{r['rss_growth_mb_per_run']:>26.1f}")
    print(f"parallel efficiency on 2 workers: {100 * efficiency:.0f} %")
    for r in rows:
        if r["failed"]:
            print(f"note: {r['failed']} runs failed on {r['workers']} worker(s) (a failed run "
                  f"ends early, so the timings are not of the whole sweep)")
    write_json(args.out.with_suffix(".json"), {"runs": args.runs, "duration_s": args.duration,
                                              "rounds": args.rounds,
                                              "cores": os.cpu_count(), "results": rows,
                                              "parallel_efficiency_2": efficiency})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

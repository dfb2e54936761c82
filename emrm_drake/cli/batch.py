"""`emrm sweep`, `emrm sweep-plot` and `emrm tune`: Monte-Carlo sweeps and gain search on
Dask (emrm_drake.batch.sweep, emrm_drake.batch.tuning). Dask is imported only when one of them runs."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from emrm_drake.batch.sweep.run import DEFAULT_RUN_TIME_LIMIT, DEFAULT_WORKER_TIMEOUT
from emrm_drake.cli.args import (SEED_ARG, UsageError, add_include_arg, check_out_dir,
                                 float_in_range, int_in_range)
from emrm_drake.experiments.scenario import MAX_DURATION


def _command_line() -> str:
    return "emrm " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _add_cluster_args(p) -> None:
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (tcp://host:port); default: a local "
                        "cluster of processes on this machine")
    p.add_argument("--workers", type=int_in_range(1, 1024), default=None, metavar="N",
                   help="worker processes of the local cluster, 1..1024 (default: one per "
                        "core)")
    p.add_argument("--host", default="127.0.0.1", metavar="ADDR",
                   help="address the local cluster's scheduler, workers and dashboard "
                        "listen on (default 127.0.0.1; any other exposes unauthenticated "
                        "servers to the network)")


def add_run_limit_args(p, what: str) -> None:
    """--run-time-limit and --worker-timeout of a command that runs on the sweep machinery
    (`what`: the sweep, the study)."""
    p.add_argument("--run-time-limit", type=float_in_range(1.0, 86400.0, "s"),
                   default=DEFAULT_RUN_TIME_LIMIT, metavar="S",
                   help="wall time after which a run stops and is recorded as failed, s "
                        f"(default {DEFAULT_RUN_TIME_LIMIT:g})")
    p.add_argument("--worker-timeout", type=float_in_range(1.0, 86400.0, "s"),
                   default=DEFAULT_WORKER_TIMEOUT, metavar="S",
                   help=f"how long the {what} waits on a cluster that has lost every worker "
                        f"before it stops (the rows done are kept), s (default "
                        f"{DEFAULT_WORKER_TIMEOUT:g})")


def _check_cluster_args(args) -> None:
    from emrm_drake.batch.sweep.grid import SweepError
    from emrm_drake.batch.sweep.run import check_scheduler_address

    if args.scheduler is not None and args.workers is not None:
        raise UsageError("--workers applies to the local cluster only; an existing cluster "
                         "(--scheduler) has its own workers")
    if args.scheduler is not None:
        try:
            check_scheduler_address(args.scheduler)
        except SweepError as e:
            raise UsageError(str(e)) from None


def _sweep(args) -> int:
    from emrm_drake.batch.sweep.grid import SweepError, make_grid
    from emrm_drake.batch.sweep.run import (check_sweep_directory, dask_client, pending_runs,
                                            run_sweep, sweep_lock)

    _check_cluster_args(args)
    try:
        if args.out is None:
            args.out = Path("runs") / f"sweep-{Path(str(args.scenario).rstrip('/')).stem}"
        out = check_sweep_directory(args.out)  # where it is written; args.out is printed
        grid = make_grid(args.scenario, args.vary or [], args.seeds, args.include,
                         {"duration": args.duration})
        total = len(grid.runs())
        options = dict(retry_failed=args.retry_failed, command=_command_line(),
                       time_limit_s=args.run_time_limit, lock=False,
                       worker_timeout_s=args.worker_timeout)
        with sweep_lock(out):  # before a cluster starts: a second writer is refused
            print(f"sweep: {total} runs ({total // len(grid.seeds)} combinations x "
                  f"{len(grid.seeds)} seeds) -> {args.out / 'results.csv'}", file=sys.stderr)
            if pending_runs(grid, out, args.retry_failed) == 0:  # no cluster to start
                report = run_sweep(grid, out, None, **options)
            else:
                with dask_client(args.scheduler, args.workers, args.host) as client:
                    report = run_sweep(grid, out, client, **options)
    except SweepError as e:
        raise UsageError(str(e)) from None
    print(f"{report.ran} runs done ({report.failed} failed), {report.skipped} already in "
          f"the table; results: {args.out / 'results.csv'}; summary: "
          f"{args.out / 'summary.md'}")
    return 0


def _sweep_plot(args) -> int:
    from emrm_drake.runtime.files import location, write_text
    from emrm_drake.batch.sweep.grid import SweepError
    from emrm_drake.batch.sweep.summary import box_plots, medians_markdown

    # inside emrm report the sweep is in the report's temporary: read and write there,
    # name the paths as given (runtime.files.location)
    csv_path = args.dir / "results.csv"
    if not location(csv_path).is_file():
        raise UsageError(f"{csv_path}: not found (run emrm sweep --out {args.dir} first)")
    png, md = args.png or args.dir / "box_plots.png", args.dir / "medians.md"
    try:
        table = medians_markdown(location(csv_path), x=args.x, hue=args.hue)
        box_plots(location(csv_path), location(png), x=args.x, hue=args.hue)
    except SweepError as e:
        raise UsageError(str(e)) from None
    write_text(location(md), f"# {args.dir}: medians over the seeds\n\n{table}")
    print(table)
    print(f"box plots: {png}; table: {md}")
    return 0


def _sweep_paired(args) -> int:
    from emrm_drake.batch.sweep.grid import SweepError, parse_seeds
    from emrm_drake.batch.sweep.paired import paired_markdown
    from emrm_drake.runtime.files import write_text

    try:
        seeds = parse_seeds(args.seeds) if args.seeds else None
    except SweepError as e:
        raise UsageError(str(e)) from None
    for d in args.dirs:
        if not (d / "results.csv").is_file():
            raise UsageError(f"{d / 'results.csv'}: not found (run emrm sweep --out {d} first)")
    try:
        table = paired_markdown(args.dirs, x=args.x, by=args.by or None,
                                reference=args.reference, seeds=seeds, only_arms=args.arm)
    except SweepError as e:
        raise UsageError(str(e)) from None
    print(table)
    if args.md is not None:
        print(f"table: {write_text(args.md, table + chr(10))}")
    return 0


def _tune(args) -> int:
    from emrm_drake.batch.sweep.grid import SweepError
    from emrm_drake.batch.sweep.run import dask_client
    from emrm_drake.batch.tuning import make_problem, tune

    _check_cluster_args(args)
    if args.out is None:
        args.out = Path("runs") / f"tune-{Path(args.scenario).stem}-{args.controller}"
    check_out_dir(args.out, "tune")  # before the search: its results are written at the end
    try:
        problem = make_problem(args.scenario, args.controller, args.seeds,
                               params=args.param or [], duration=args.duration,
                               chattering_weight=args.chattering_weight)
        with dask_client(args.scheduler, args.workers, args.host) as client:
            result = tune(problem, args.out, client, generations=args.generations,
                          popsize=args.popsize, search_seed=args.search_seed,
                          command=_command_line())
    except SweepError as e:
        raise UsageError(str(e)) from None
    b, best = result["baseline"], result["best"]
    print(f"objective: baseline {b['objective']:.4f} -> best {best['objective']:.4f} "
          f"after {result['evaluations']} candidates ({result['runs']} runs)")
    for name, value in best["variables"].items():
        kind = " x reference" if name in problem.references else ""
        print(f"  {name} = {value:.6g}{kind}")
    print(f"gains: {args.out / 'best_gains.yaml'}; history: {args.out / 'history.csv'}")
    return 0


def register(sub) -> None:
    from emrm_drake.systems.controllers import controllers

    p = sub.add_parser("sweep", help="a Monte-Carlo sweep of a scenario, or of a suite "
                                     "directory of scenarios, on Dask")
    p.add_argument("scenario", help="a scenario YAML file, a committed name (case_study), or "
                                    "a directory of scenario files (a suite: emrm suite)")
    p.add_argument("--vary", action="append", metavar="FIELD=V1,V2,...", default=None,
                   help="a scenario field (dotted: control.switching_gain; aliases K_m, mu, "
                        "alpha, beta, phi, slope) and its values; repeat for a product")
    p.add_argument("--seeds", default="1", metavar="A-B",
                   help="seeds, e.g. 1-30, or 'file': each scenario file's own (default 1)")
    p.add_argument("--duration", type=float_in_range(1e-3, MAX_DURATION, "s"), default=None,
                   help=f"simulated time per run, s, at most {MAX_DURATION:g} (default: the "
                        "scenario's)")
    add_run_limit_args(p, "sweep")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory, resumed when rerun (default runs/sweep-<scenario "
                        "or suite name>)")
    add_include_arg(p, "applied to every run")
    p.add_argument("--retry-failed", action="store_true",
                   help="rerun the runs recorded as failed instead of skipping them")
    _add_cluster_args(p)
    p.set_defaults(run=_sweep)

    p = sub.add_parser("sweep-plot", help="box plots and a table of medians of a sweep's "
                                          "results.csv (DIR/medians.md)")
    p.add_argument("dir", type=Path, help="the sweep's --out directory")
    p.add_argument("--x", default="controller",
                   help="varied field on the x axis (default controller)")
    p.add_argument("--hue", default=None,
                   help="varied field for side-by-side boxes (default: none)")
    p.add_argument("--png", type=Path, default=None, help="default DIR/box_plots.png")
    p.set_defaults(run=_sweep_plot)

    p = sub.add_parser("sweep-paired", help="seed-paired comparisons of the arms of one or "
                                            "more sweeps (counts, median ratios, Wilcoxon p)")
    p.add_argument("dirs", type=Path, nargs="+", help="sweep --out directories")
    p.add_argument("--x", default="controller",
                   help="varied field whose values are the arms (default controller)")
    p.add_argument("--by", default="uncertainty",
                   help="varied field compared within each value (default uncertainty; "
                        "'' for none)")
    p.add_argument("--reference", action="append", metavar="DIRNAME:VALUE",
                   help="compare every arm against this one only (repeatable; default: "
                        "every pair)")
    p.add_argument("--arm", action="append", metavar="DIRNAME:VALUE",
                   help="consider only this arm (repeatable; default: every arm)")
    p.add_argument("--seeds", default=None, metavar="A-B",
                   help="compare on these seeds only, e.g. held-out ones (default: every "
                        "seed both arms ran)")
    p.add_argument("--md", type=Path, default=None, metavar="FILE", help="also write the table to this file "
                                                         "(default: print only)")
    p.set_defaults(run=_sweep_paired)

    p = sub.add_parser("tune", help="search a controller's gains (differential evolution "
                                    "on Dask)")
    p.add_argument("scenario", help="a scenario YAML file, or a committed name: case_study")
    p.add_argument("--controller", choices=[n for n, c in controllers().items() if c.tunable],
                   required=True, help="the controller whose gains are searched (those "
                                       "with tunable gains)")
    p.add_argument("--seeds", default="1-3", metavar="A-B",
                   help="seeds every candidate is scored on (default 1-3)")
    p.add_argument("--param", action="append", metavar="FIELD=LO:HI",
                   help="search FIELD in [LO, HI] (log scale) instead of the default ranges")
    p.add_argument("--duration", type=float_in_range(1e-3, MAX_DURATION, "s"), default=None,
                   help=f"simulated time per run, s, at most {MAX_DURATION:g} (default: the "
                        "scenario's)")
    p.add_argument("--chattering-weight", type=float_in_range(0.0, 1e6), default=0.5,
                   metavar="W", help="weight of the chattering term of the objective "
                                     "(default 0.5)")
    p.add_argument("--generations", type=int_in_range(0, 1000), default=4,
                   help="generations of differential evolution")
    p.add_argument("--popsize", type=int_in_range(1, 100), default=2, metavar="P",
                   help="candidates per generation = P x the number of gains, at least 5 "
                        "(default 2)")
    p.add_argument("--search-seed", type=SEED_ARG, default=0, metavar="SEED",
                   help="seed of the search's own random choices")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory, replaced whole by the search's files (default "
                        "runs/tune-<scenario name>-<controller>)")
    _add_cluster_args(p)
    p.set_defaults(run=_tune)

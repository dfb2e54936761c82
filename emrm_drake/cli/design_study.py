"""`emrm design-study` and `emrm design-study-report`: the module count (and stroke) a
task family needs, by closed-loop simulation on Dask (emrm_drake.batch.design_study)."""

from __future__ import annotations

import sys
from pathlib import Path

from emrm_drake.cli.args import (UsageError, add_include_arg, add_seed_arg, check_out_file,
                                 include_overrides, int_in_range)
from emrm_drake.cli.batch import (_add_cluster_args, _check_cluster_args, _command_line,
                                  add_run_limit_args)


def _design_study(args) -> int:
    from emrm_drake.batch.design_study import (designs_of, parse_modules, parse_stroke,
                                               run_design_study)
    from emrm_drake.batch.sweep.grid import SweepError
    from emrm_drake.batch.sweep.run import check_sweep_directory, dask_client, sweep_lock
    from emrm_drake.experiments.scenario import ScenarioError
    from emrm_drake.experiments.task_family import family_path, load_family

    _check_cluster_args(args)
    try:
        family = load_family(args.family)
    except ScenarioError as e:
        raise UsageError(f"{args.family}: {e}") from None
    overrides = include_overrides(args.include)
    if args.out is None:
        args.out = Path("runs") / f"design-study-{family.name}"
    try:
        designs = designs_of(parse_modules(args.modules),
                             [parse_stroke(s) for s in args.stroke] if args.stroke else None)
        out = check_sweep_directory(args.out)
        total = len(designs) * args.count
        print(f"design study {family.name}: {len(designs)} designs x {args.count} tasks = "
              f"{total} runs -> {args.out / 'design_study.json'}", file=sys.stderr)
        options = dict(command=_command_line(), lock=False, time_limit_s=args.run_time_limit,
                       worker_timeout_s=args.worker_timeout)
        with sweep_lock(out):  # before a cluster starts: a second writer is refused
            study = run_design_study(
                family_path(args.family), designs, args.count, args.seed, out,
                lambda: dask_client(args.scheduler, args.workers, args.host),
                overrides=overrides, progress=None, **options)
    except (SweepError, ScenarioError) as e:
        raise UsageError(str(e)) from None
    for r in study["results"]:
        lo, hi = r["success_interval"]
        print(f"  {r['modules']} module(s), {r['stroke_mm'][0]}-{r['stroke_mm'][1]} mm: "
              f"{r['successes']}/{r['runs']} reach and hold [{100 * lo:.0f}-{100 * hi:.0f} %]")
    print(f"verdict: {study['verdict']['text']}")
    print(f"study: {args.out / 'design_study.json'}; table and figure: emrm "
          f"design-study-report {args.out}")
    return 0


def _design_study_report(args) -> int:
    from emrm_drake.batch.design_study import load_study, study_figure, study_markdown
    from emrm_drake.batch.sweep.grid import SweepError
    from emrm_drake.runtime.files import location, save_figure, write_text

    # inside emrm report the study is in the report's temporary: read and write there,
    # name the paths as given (runtime.files.location)
    if args.md is not None:
        check_out_file(location(args.md), "--md", (".md",))
    if args.plot is not None:
        check_out_file(location(args.plot), "--plot", (".png",))
    try:
        studies = [load_study(location(d)) for d in args.dirs]
    except SweepError as e:
        raise UsageError(str(e)) from None
    table = study_markdown(studies)
    print(table)
    if args.md is not None:
        write_text(location(args.md), table + chr(10))
        print(f"table: {args.md}")
    if args.plot is not None:
        save_figure(study_figure(studies), location(args.plot))
        print(f"figure: {args.plot}")
    return 0


def register(sub) -> None:
    from emrm_drake.batch.design_study import MAX_STUDY_COUNT
    from emrm_drake.experiments.task_family import committed_families

    p = sub.add_parser("design-study", help="how many modules (and what stroke) a family of "
                                            "tasks needs: the closed loop on the same tasks "
                                            "for every design, on Dask")
    p.add_argument("family", help="a task family YAML file, or a committed one: "
                                  + ", ".join(committed_families()))
    p.add_argument("--modules", default="1-6", metavar="A-B",
                   help="module counts, e.g. 1-6 or 2,3,6 (default 1-6)")
    p.add_argument("--stroke", action="append", metavar="LO-HI",
                   help="a module's shortest-longest length in mm (repeat for a grid; "
                        "default the dissertation's 180-210)")
    p.add_argument("--count", type=int_in_range(1, MAX_STUDY_COUNT), default=30, metavar="N",
                   help="tasks per design (default 30)")
    add_seed_arg(p, 0, "the tasks and their runs")
    add_include_arg(p, "applied to every run after the design's (without_disturbance: no "
                       "eq. 79)")
    add_run_limit_args(p, "study")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory, resumed when rerun (default "
                        "runs/design-study-<family>)")
    _add_cluster_args(p)
    p.set_defaults(run=_design_study)

    p = sub.add_parser("design-study-report", help="a table and a figure of one or more "
                                                   "design studies")
    p.add_argument("dirs", type=Path, nargs="+", metavar="DIR",
                   help="design-study --out directories")
    p.add_argument("--md", type=Path, default=None, metavar="FILE",
                   help="also write the table to this file (default: print only)")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE",
                   help="draw success and energy against module count (default: none)")
    p.set_defaults(run=_design_study_report)

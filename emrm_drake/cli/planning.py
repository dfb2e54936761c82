"""`emrm suite` (a generated scenario suite) and `emrm suite-report` (what sweeps over it
say, per way of planning and module count): docs/planning.md."""

from __future__ import annotations

import os
from pathlib import Path

from emrm_drake.arm.spec import MAX_MODULES
from emrm_drake.cli.args import (SEED_ARG, UsageError, add_out_arg, add_seed_arg,
                                 check_out_dir, check_out_file, float_in_range, int_in_range,
                                 writes_run_directory)
from emrm_drake.runtime.simulation import terminal_progress

PLOT_SUFFIXES = (".png", ".pdf", ".svg")  # the formats of suite-report --plot


def _module_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--modules must be integers in 1..{MAX_MODULES} separated by "
                         f"commas (got {text!r})") from None
    if not values or any(not 1 <= v <= MAX_MODULES for v in values) or len(set(values)) != len(values):
        raise UsageError(f"--modules must be distinct integers in 1..{MAX_MODULES} "
                         f"(got {text!r})")
    return values


@writes_run_directory
def _suite(args) -> int:
    from emrm_drake.experiments.suite import SuiteParams, suite_files, write_suite_files

    modules = _module_list(args.modules)
    params = SuiteParams(orientation_tolerance=args.orientation_tolerance or None)
    files = suite_files(modules, args.count, args.seed, params, progress=terminal_progress(),
                        fixed_run_seed=args.run_seed)
    write_suite_files(args.work, files, modules, args.count, args.seed, params,
                      fixed_run_seed=args.run_seed)
    print(f"{len(files)} scenarios ({', '.join(map(str, modules))} modules x {args.count}) "
          f"in {args.out}; run them with: emrm sweep {args.out} "
          f"--seeds {'file' if args.run_seed is None else '1-3'} --out DIR")
    return 0


def _parse_only(pairs) -> dict[str, str]:
    only = {}
    for pair in pairs or ():
        field, sep, value = pair.partition("=")
        if not sep or not field or not value:
            raise UsageError(f"--only: {pair[:80]!r} is not FIELD=VALUE")
        only[field] = value
    return only


def _suite_report(args) -> int:
    from emrm_drake.batch.suite_report import (failures_markdown, load_rows, planning_figure,
                                               planning_table, rates, select_rows,
                                               suite_manifest)
    from emrm_drake.runtime.files import run_directory, save_figure, write_json, write_text

    md = None if args.md is None else check_out_file(args.md, "--md", (".md",))
    plot = None if args.plot is None else check_out_file(args.plot, "--plot", PLOT_SUFFIXES)
    if md is not None and plot is not None and os.path.realpath(md) == os.path.realpath(plot):
        raise UsageError("--md and --plot must name different files")
    if args.out is not None:
        check_out_dir(args.out)
    only = _parse_only(args.only)
    for d in args.dirs:
        if not (Path(d) / "results.csv").is_file():
            raise UsageError(f"{d}/results.csv: not found (run emrm sweep SUITE --out {d} first)")
    try:
        rows = select_rows(load_rows(args.dirs), only)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not rows:
        raise UsageError("--only: no run of these sweeps has "
                         + ", ".join(f"{f}={v}" for f, v in only.items()))
    table = planning_table(rows)
    print(table)
    where = "".join(f" --only {f}={v}" for f, v in only.items())
    failures = failures_markdown(rows, args.suite, only, suite_manifest(args.suite, args.dirs))
    text = (f"# Scenario suite: reach and hold per way of planning and module count\n\n"
            f"From `emrm suite-report {' '.join(map(str, args.dirs))} --suite {args.suite}"
            f"{where}` (docs/planning.md).\n\n{table}\n\n## Every failure, its class and the "
            f"command that reproduces it\n\n{failures}\n")
    if md is not None:
        print(f"table and failures: {write_text(md, text)}")
    figure = planning_figure(rows) if plot is not None or args.out is not None else None
    if plot is not None:
        print(f"figure: {save_figure(figure, plot, dpi=110)}")
    if args.out is not None:
        with run_directory(args.out) as work:
            write_text(work / "suite_report.md", text)
            save_figure(figure, work / "planning_suite.png", dpi=110)
            write_json(work / "rates.json", {"dirs": [str(d) for d in args.dirs],
                                             "only": only, "rates": rates(rows)})
        print(f"table, figure and rates: {args.out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("suite", help="write a generated suite of seeded scenario files "
                                     "(goals from the forward kinematics, 1-4 obstacles)")
    p.add_argument("--modules", default="2,3,4,6", metavar="N,N,...",
                   help=f"module counts, each in 1..{MAX_MODULES} (default 2,3,4,6)")
    p.add_argument("--count", type=int_in_range(1, 1000), default=30, metavar="N",
                   help="scenarios per module count (default 30)")
    add_seed_arg(p, 0, "the suite's draws")
    p.add_argument("--run-seed", type=SEED_ARG, default=None, metavar="SEED",
                   help="one seed for every file's perturbed arm and disturbance "
                        "(default: each file its own, drawn from the suite's seed)")
    p.add_argument("--orientation-tolerance", type=float_in_range(0.0, 180.0), default=5.0,
                   metavar="DEG", help="the goal orientation tolerance every file gives, "
                                       "in degrees; 0: position only (default 5)")
    add_out_arg(p, "runs/suite")
    p.set_defaults(run=_suite)

    p = sub.add_parser("suite-report", help="reach-and-hold rates and failure classes of "
                                            "sweeps over a suite, per planning and module count")
    p.add_argument("dirs", nargs="+", help="sweep --out directories (over one suite)")
    p.add_argument("--suite", default="runs/suite", metavar="DIR",
                   help="the suite directory, for the failures' commands (default runs/suite)")
    p.add_argument("--md", default=None, metavar="FILE",
                   help="also write the table and every failure with its command here (a "
                        ".md file)")
    p.add_argument("--plot", default=None, metavar="FILE",
                   help="also draw the reach-and-hold shares as a bar chart here (.png, "
                        ".pdf or .svg; a file other than --md)")
    p.add_argument("--only", action="append", default=None, metavar="FIELD=VALUE",
                   help="only the runs whose varied FIELD is VALUE, e.g. information=sensed; "
                        "repeat for several")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="also write suite_report.md, planning_suite.png and rates.json "
                        "into DIR, replaced whole")
    p.set_defaults(run=_suite_report)

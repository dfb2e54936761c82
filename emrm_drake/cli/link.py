"""`emrm link-example`: the dissertation's single-link benchmark (ch. VI, eq. 77-78)."""

from __future__ import annotations

from pathlib import Path

from emrm_drake.runtime.simulation import terminal_progress
from emrm_drake.cli.args import (SEED_ARG, DeprecatedOption, UsageError, add_include_arg, add_set_arg,
                                 check_out_dir, float_in_range, include_overrides,
                                 set_overrides)
from emrm_drake.experiments.metrics import by_joint_kind, steady_error_text
from emrm_drake.systems.controllers import controller_names


def _run(args) -> int:
    from emrm_drake.experiments.link_example import run_link_example
    from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path

    if args.scenario_option is not None:  # the old spelling, --scenario S
        args.scenario = args.scenario_option
    controllers = tuple(args.controllers.split(",")) if args.controllers else controller_names()
    bad = [c for c in controllers if c not in controller_names()]
    if bad:
        raise UsageError(f"--controllers must be a comma list of "
                         f"{', '.join(controller_names())} (got {bad[0]!r})")
    overrides = include_overrides(args.include)
    if args.control_period is not None:
        h = args.control_period * 1e-3
        overrides.update({"control.period": h, "time_step": min(1e-3, h),
                          "disturbance_hold": h})
    overrides.update(set_overrides(args.set))
    try:
        scenario = load_scenario(scenario_path(args.scenario), duration=args.duration,
                                 seed=args.seed, disturbance_scale=args.disturbance_scale,
                                 **overrides)
        if scenario.joint_sine is None:
            raise ScenarioError("joint_sine must be set: the benchmark tracks a joint-space "
                                "reference (see models/scenarios/link_example.yaml)")
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None
    if args.out is None:  # not simulate's runs/<scenario name>
        args.out = Path("runs") / f"{scenario.name}-link-example"
    check_out_dir(args.out)
    report = run_link_example(args.out, scenario, controllers, progress=terminal_progress())
    for name, m in report["controllers"].items():
        tv = [by_joint_kind(m, "chattering_tv_per_s", "sum", p) for p in (True, False)]
        tv = ", ".join(f"{v:.4g} {u}" for v, u in zip(tv, ("N/s", "N m/s")) if v is not None)
        print(f"{name:16s} {steady_error_text(m)}; control TV {tv}; "
              f"wall {m['wall_time_s']:.2f} s")
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'summary.md'} and figures")
    return 0


def register(sub) -> None:
    p = sub.add_parser("link-example", help="the dissertation's single-link benchmark: "
                                            "every controller on one 3-DOF module")
    p.add_argument("scenario", nargs="?", default="link_example",
                   help="a joint_sine scenario (YAML or committed name; default link_example)")
    p.add_argument("--scenario", dest="scenario_option", action=DeprecatedOption,
                   new="the positional SCENARIO", default=None)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory, replaced whole by the run's files (default "
                        "runs/<scenario name>-link-example)")
    p.add_argument("--duration", type=float_in_range(0.05, 600.0, "s"), default=None,
                   help="simulated time, s (default: the scenario's, 7.5)")
    p.add_argument("--seed", type=SEED_ARG, default=None, metavar="SEED",
                   help="seed of the model uncertainty (default: the scenario's, 0)")
    p.add_argument("--control-period", type=float_in_range(0.05, 10.0, "ms"), default=None,
                   metavar="MS", help="control period in ms (default 1; the plant steps at "
                                      "min(1 ms, it), the disturbance is held as long)")
    p.add_argument("--disturbance-scale", type=float_in_range(0.0, 100.0), default=None,
                   help="multiplier on eq. 78 (default 1: as printed)")
    add_include_arg(p, "for every controller's run")
    add_set_arg(p, "control.computed_torque.bandwidth=50, after --include")
    p.add_argument("--controllers", default=None,
                   help=f"comma list (default: {','.join(controller_names())})")
    p.set_defaults(run=_run)

"""`emrm link-example`: the seed's single-link benchmark (ch. VI, eq. 77-78)."""

from __future__ import annotations

from pathlib import Path

from emrm_drake.runtime.simulation import terminal_progress
from emrm_drake.cli.args import SEED_ARG, UsageError, check_out_dir, float_in_range
from emrm_drake.experiments.metrics import by_joint_kind, steady_error_text


def _run(args) -> int:
    import dataclasses

    from emrm_drake.experiments.link_example import run_link_example
    from emrm_drake.experiments.scenario import (CONTROLLERS, ScenarioError, load_scenario,
                                                 scenario_path)
    from emrm_drake.systems.controllers import BelbicGains

    check_out_dir(args.out)
    controllers = tuple(args.controllers.split(",")) if args.controllers else CONTROLLERS
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad:
        raise UsageError(f"--controllers must be a comma list of {', '.join(CONTROLLERS)} "
                         f"(got {bad[0]!r})")
    overrides = {}
    if args.belbic_reading == "printed":
        default = dataclasses.asdict(BelbicGains())
        overrides.update({f"control.belbic.{k}": v for k, v in
                          dataclasses.asdict(BelbicGains.as_printed()).items() if v != default[k]})
    for flag, field in (("belbic_mu", "mu"), ("belbic_gamma", "gamma"),
                        ("belbic_delta", "delta"), ("belbic_amygdala_rate", "amygdala_rate"),
                        ("belbic_orbitofrontal_rate", "orbitofrontal_rate"),
                        ("belbic_initial_weight", "initial_amygdala_weight"),
                        ("belbic_integrand", "integrand"),
                        ("belbic_initial_previous_s", "initial_previous_s")):
        if getattr(args, flag) is not None:
            overrides[f"control.belbic.{field}"] = getattr(args, flag)
    if args.control_period is not None:
        h = args.control_period * 1e-3
        overrides.update({"control.period": h, "time_step": min(1e-3, h),
                          "disturbance_hold": h})
    if args.ct_bandwidth is not None:
        overrides["control.computed_torque_bandwidth"] = args.ct_bandwidth
    if args.ct_no_anti_windup:
        overrides["control.computed_torque_anti_windup"] = False
    try:
        scenario = load_scenario(scenario_path(args.scenario), duration=args.duration,
                                 seed=args.seed, disturbance_scale=args.disturbance_scale,
                                 **overrides)
        if scenario.joint_sine is None:
            raise ScenarioError("joint_sine must be set: the benchmark tracks a joint-space "
                                "reference (see models/scenarios/link_example.yaml)")
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None
    report = run_link_example(args.out, scenario, controllers, progress=terminal_progress())
    for name, m in report["controllers"].items():
        tv = [by_joint_kind(m, "chattering_tv_per_s", "sum", p) for p in (True, False)]
        tv = ", ".join(f"{v:.4g} {u}" for v, u in zip(tv, ("N/s", "N m/s")) if v is not None)
        print(f"{name:16s} {steady_error_text(m)}; control TV {tv}; "
              f"wall {m['wall_time_s']:.2f} s")
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'summary.md'} and figures")
    return 0


def register(sub) -> None:
    p = sub.add_parser("link-example", help="the seed's single-link benchmark: sign SMC, "
                                            "boundary layer, BELBIC-SMC, computed torque")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--scenario", default="link_example",
                   help="a joint_sine scenario (YAML or committed name; default link_example)")
    p.add_argument("--duration", type=float_in_range(0.05, 600.0, "s"), default=None,
                   help="simulated time, s (default: the scenario's, 7.5)")
    p.add_argument("--seed", type=SEED_ARG, default=None,
                   help="seed of the model uncertainty (default: the scenario's, 0)")
    p.add_argument("--control-period", type=float_in_range(0.05, 10.0, "ms"), default=None,
                   metavar="MS", help="control period in ms (default 1; the plant steps at "
                                      "min(1 ms, it), the disturbance is held as long)")
    p.add_argument("--disturbance-scale", type=float_in_range(0.0, 100.0), default=None,
                   help="multiplier on eq. 78 (default 1: as printed)")
    p.add_argument("--belbic-reading", choices=("corrected", "printed"), default="corrected",
                   help="BELBIC-SMC reading: corrected (SI = mu s / phi, u_p = K_m clip(MO); "
                        "default) or printed (eq. 65-68 as printed); the --belbic-* options "
                        "below change single parameters of it")
    p.add_argument("--belbic-mu", type=float_in_range(1e-9, 1e9), default=None,
                   help="BELBIC SI weight mu (default 1)")
    p.add_argument("--belbic-gamma", type=float_in_range(0.0, 1e9), default=None,
                   help="BELBIC EC weight on SI, gamma (default 1)")
    p.add_argument("--belbic-delta", type=float_in_range(0.0, 1e9), default=None,
                   help="BELBIC EC weight on u_p, delta (default 0.1)")
    p.add_argument("--belbic-amygdala-rate", type=float_in_range(0.0, 1e6), default=None,
                   help="BELBIC amygdala learning rate alpha, per 1 ms tick (default 0.05)")
    p.add_argument("--belbic-orbitofrontal-rate", type=float_in_range(0.0, 1e6), default=None,
                   help="BELBIC orbitofrontal learning rate beta, per 1 ms tick (default 0.1)")
    p.add_argument("--belbic-integrand", choices=("si_mo", "mo", "none"), default=None,
                   help="eq. 68 integrand: si_mo (as printed), mo, or none (u_p = K_m clip(MO), "
                        "the corrected reading's; default: the reading's)")
    p.add_argument("--belbic-initial-previous-s", choices=("first", "zero"), default=None,
                   help="s_-1 in the first SI: first (= s_0, default) or zero")
    p.add_argument("--ct-bandwidth", type=float_in_range(0.01, 1e4, "rad/s"), default=None,
                   help="computed-torque triple-pole bandwidth, rad/s (default 20; capped "
                        "at 0.1 / control period)")
    p.add_argument("--ct-no-anti-windup", action="store_true",
                   help="use Drake's integral unguarded (shows the wind-up)")
    p.add_argument("--belbic-initial-weight", type=float_in_range(0.0, 100.0), default=None,
                   help="BELBIC initial amygdala weight G_A(0) (default 1; printed: 0)")
    p.add_argument("--controllers", default=None,
                   help="comma list (default: belbic-smc,smc,smc-boundary,computed-torque)")
    p.set_defaults(run=_run)

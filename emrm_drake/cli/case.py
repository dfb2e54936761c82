"""`emrm simulate` and `emrm compare`: the case study from the command line."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path


from emrm_drake.runtime.simulation import terminal_progress
from emrm_drake.runtime.timing import real_time_line
from emrm_drake.cli.args import (SEED_ARG, UsageError, add_set_arg, check_out_dir,
                                 float_in_range, set_overrides)
from emrm_drake.experiments.metrics import by_joint_kind, steady_error_text
from emrm_drake.experiments.scenario import (MAX_DURATION, ScenarioError, load_scenario,
                                             scenario_path)
from emrm_drake.systems.controllers import controller_names

SUMMARY_KEYS = (  # (metric, label, format, scale to the label's unit)
    ("reached_goal", "reached the goal surface", "{}"),
    ("time_to_goal_s", "time to goal [s]", "{:.2f}"),
    ("in_goal_fraction_after_reaching", "time in goal after reaching [%]", "{:.0f}", 100.0),
    ("held_time_s", "held at the end [s]", "{:.2f}"),
    ("outcome", "outcome", "{}"),
    ("final_position_error_m", "final position error [mm]", "{:.2f}", 1e3),
    ("final_orientation_error_rad", "final orientation error [deg]", "{:.2f}", 57.29577951308232),
    ("min_obstacle_distance_m", "min obstacle distance [mm]", "{:.2f}", 1e3),
    ("touch_steps", "touch steps (< 0.5 mm deep)", "{}"),
    ("collision_steps", "collision steps (>= 0.5 mm deep)", "{}"),
    ("hf_power_fraction", "HF power fraction of u", "{:.1f} %", 100.0),
    ("real_time_factor", "real-time factor (simulated / wall time)", "{:.2f}"),
)
# a task sequence's top-level goal metrics are its last goal's
TOUR_LABELS = {"reached_goal": "reached the last goal's surface",
               "time_to_goal_s": "time to the last goal [s]",
               "in_goal_fraction_after_reaching": "time in the last goal after reaching [%]",
               "outcome": "outcome (every goal held)"}
# Metrics reported separately for the extensions (m, N) and the revolutes (rad, N m):
# (the metric per kind, or a per-joint metric and how its joints combine, label, its unit
# per kind and scale, format)
SPLIT_KEYS = (
    ({True: "rms_error_extensions_m", False: "rms_error_revolutes_rad"}, "RMS joint error",
     {True: ("mm", 1e3), False: ("deg", 57.29577951308232)}, "{:.2f}"),
    ({True: "steady_rms_error_extensions_m", False: "steady_rms_error_revolutes_rad"},
     "steady RMS joint error (last third)",
     {True: ("mm", 1e3), False: ("deg", 57.29577951308232)}, "{:.2f}"),
    (("chattering_tv_per_s", "sum"), "control TV", {True: ("N/s", 1.0), False: ("N m/s", 1.0)}, "{:.0f}"),
    (("control_effort", "sum"), "control effort", {True: ("N^2 s", 1.0), False: ("N^2 m^2 s", 1.0)}, "{:.2f}"),
)


def _load(args, **overrides):
    try:
        return load_scenario(scenario_path(args.scenario), **overrides)
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None


def _out_dir(args, scenario, suffix: str = "") -> Path:
    """--out, or runs/<scenario name><suffix> (each command its own default folder)."""
    out = args.out if args.out is not None else Path("runs") / f"{scenario.name}{suffix}"
    check_out_dir(out)
    return out


# why a guided run fell back to the field, by its "planning_failure"
FALLBACK_REASONS = {"no-goal-configuration": "no collision-free goal configuration was found",
                    "no-plan": "no collision-free plan was found",
                    "plan-too-long": "no plan ended a second before the run does"}


def _say_planning(scenario) -> None:
    """A line on stderr before a run that plans first (seconds of silence otherwise);
    `ompl-guided` without the ompl package fails here, before the line."""
    if scenario.joint_sine is not None or scenario.planning not in (
            "drake-trajopt", "trajopt-guided", "ompl-guided"):
        return
    from emrm_drake.systems.drake_planning.guide import guide_can_plan

    if scenario.planning == "ompl-guided":
        from emrm_drake.systems.drake_planning.ompl_plan import OmplMissing, import_ompl

        try:
            import_ompl()
        except OmplMissing as e:
            raise ScenarioError(str(e)) from None
        if guide_can_plan(scenario.duration):
            print("planning with OMPL's RRT-Connect (seconds) ...", file=sys.stderr)
    elif scenario.planning == "drake-trajopt" or guide_can_plan(scenario.duration):
        print("planning with Drake's trajectory optimisation (seconds, up to about half "
              "a minute) ...", file=sys.stderr)


def _simulate(args) -> int:
    from emrm_drake.experiments.case_study import run_scenario

    start = time.monotonic()
    flags = {"controller": args.controller, "duration": args.duration, "seed": args.seed}
    scenario = _load(args, **{**set_overrides(args.set),  # a given flag wins over --set
                              **{k: v for k, v in flags.items() if v is not None}})
    out = _out_dir(args, scenario)
    try:
        _say_planning(scenario)
        metrics = run_scenario(scenario, out, replay=not args.no_replay, progress=terminal_progress())
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None
    if scenario.joint_sine is not None:  # a joint-space reference: no goal to reach
        outcome = steady_error_text(metrics)
    else:
        outcome = (f"{'reached' if metrics['reached_goal'] else 'did NOT reach'} the goal "
                   f"surface; final error {metrics['final_position_error_m'] * 1e3:.2f} mm, "
                   f"{metrics['touch_steps']} touch and {metrics['collision_steps']} "
                   f"collision steps; {metrics['outcome']}")
    print(f"{scenario.name} with {scenario.controller}, seed {scenario.seed}: {outcome}")
    if scenario.tasks:  # a task sequence: how each goal went
        print(f"tasks: {metrics['tasks_reached']} of {metrics['tasks_given']} reached and held; "
              + "; ".join(f"{k}: {t['outcome']}" for k, t in enumerate(metrics["tasks"])))
    if scenario.planning in ("trajopt-guided", "ompl-guided") and not metrics.get(
            "planning_success", True):
        why = FALLBACK_REASONS.get(metrics.get("planning_failure"), "no plan was used")
        print(f"{why}: the potential field planned it")
    if not args.no_replay:
        print(f"replay: {out / 'replay.html'}")
    print(f"metrics: {out / 'metrics.json'}")
    print(real_time_line(metrics["sim_time_s"], metrics["wall_time_s"], time.monotonic() - start))
    return 0


def summary_table(rows: list[dict], timing: bool = True) -> str:
    """Markdown: a column per run, one unit per row (extensions and revolutes apart);
    `timing` False leaves out the real-time factor (a stored notebook's table must not
    change with the machine)."""
    head = "| metric | " + " | ".join(r["controller"] for r in rows) + " |"
    lines = [head, "|---" * (len(rows) + 1) + "|"]
    keys = SUMMARY_KEYS
    if any(len(r.get("tasks", ())) > 1 for r in rows):  # a task sequence: per task first
        lines.append("| tasks reached and held | " + " | ".join(
            f"{r['tasks_reached']} of {r['tasks_given']}" for r in rows) + " |")
        keys = [(k, TOUR_LABELS.get(k, label), *rest) for k, label, *rest in SUMMARY_KEYS]
    for key, label, fmt, *scale in keys:
        if key == "real_time_factor" and not timing:
            continue
        cells = []
        for r in rows:
            v = r.get(key)
            if v is None:
                cells.append("-")
            elif isinstance(v, bool) or not scale:
                cells.append(fmt.format(v))
            else:
                cells.append(fmt.format(v * scale[0]))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for key, label, units, fmt in SPLIT_KEYS:
        for prismatic, kind in ((True, "extensions"), (False, "revolutes")):
            unit, scale = units[prismatic]
            values = [r.get(key[prismatic]) if isinstance(key, dict)
                      else by_joint_kind(r, *key, prismatic) for r in rows]
            if all(v is None for v in values):
                continue
            cells = ["-" if v is None else fmt.format(v * scale) for v in values]
            lines.append(f"| {label}, {kind} [{unit}] | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _compare_command(args, out: Path) -> str:
    """The command that writes this comparison again: the options given, the final --out."""
    argv = ["compare", str(args.scenario)]
    argv += ["--duration", f"{args.duration:.12g}"] if args.duration is not None else []
    argv += ["--seed", str(args.seed)] if args.seed is not None else []
    argv += ["--no-replay"] if args.no_replay else []
    return "emrm " + shlex.join(argv + ["--out", str(out)])


def _compare(args) -> int:
    from emrm_drake.experiments.case_study import run_scenario
    from emrm_drake.runtime.files import run_directory, write_json, write_text

    start = time.monotonic()
    base = _load(args, duration=args.duration, seed=args.seed)
    out = _out_dir(args, base, "-compare")
    rows = []
    with run_directory(out) as work:  # every controller's run, then the table: one unit
        for controller in controller_names():
            scenario = _load(args, controller=controller, duration=args.duration,
                             seed=args.seed)
            print(f"running {controller} ...", file=sys.stderr)
            try:
                m = run_scenario(scenario, work / controller, replay=not args.no_replay,
                                 progress=terminal_progress())
            except ScenarioError as e:
                raise UsageError(f"{args.scenario}: {e}") from None
            rows.append(m)
        write_json(work / "compare.json", {"scenario": base.name, "seed": base.seed,
                                           "uncertainty": base.uncertainty,
                                           "disturbance": base.disturbance, "runs": rows})
        table = summary_table(rows)
        write_text(work / "summary.md",
                   f"# {base.name}: every controller on the same plant, disturbance and seed"
                   f"\n\nseed {base.seed}, uncertainty {base.uncertainty:g}, disturbance "
                   f"{base.disturbance}, duration {base.duration:g} s. Regenerate: "
                   f"`{_compare_command(args, out)}`\n\n{table}\n")
    print(table)
    print(f"summary: {out / 'summary.md'}")
    print(real_time_line(sum(r["sim_time_s"] for r in rows), sum(r["wall_time_s"] for r in rows),
                         time.monotonic() - start, len(rows)))
    return 0


def _warm(args) -> int:
    """Compile the numeric cores now, into numba's cache, by a short case study (the
    signatures a run calls them with), so that the first real run does not pay for it."""
    from emrm_drake.experiments.case_study import run_scenario
    from emrm_drake.runtime import jit

    if not jit.enabled():
        why = ("numba is not installed (pip install 'emrm-drake[fast]')" if not jit.COMPILED
               else f"{jit.ENABLE_ENV}=0")
        print(f"{why}: the numpy path runs, nothing to compile")
        return 0
    start = time.perf_counter()
    for name in ("case_study", "confined_duct"):  # round and box obstacles alike
        run_scenario(load_scenario(scenario_path(name), duration=0.02), None, replay=False,
                     progress=False, plots=False)
    print(f"numeric cores ready in {time.perf_counter() - start:.1f} s (numba's cache: "
          f"{jit.cache_dir()})")
    return 0


def _scenarios(args) -> int:
    from emrm_drake.experiments.scenario import committed_scenarios, scenario_bounds

    if args.bounds:
        print("| field | allowed |\n|---|---|")
        for name, allowed in scenario_bounds():
            print(f"| `{name}` | {allowed} |")
        return 0

    for name, path in committed_scenarios().items():
        s = load_scenario(path)
        print(f"{name:<16}{s.description}")
    print("run one: emrm simulate NAME [--controller C] [--out DIR]; a YAML file works too")
    return 0


def register(sub) -> None:
    p = sub.add_parser("warm", help="compile the numeric cores into numba's cache now "
                                    "(make test does), so that the first run does not wait")
    p.set_defaults(run=_warm)

    p = sub.add_parser("scenarios", help="list the committed scenarios")
    p.add_argument("--bounds", action="store_true",
                   help="print every scenario field's allowed range instead (Markdown)")
    p.set_defaults(run=_scenarios)

    for name, fn, help_text in (
            ("simulate", _simulate, "run a scenario (YAML, or a name in models/scenarios)"),
            ("compare", _compare, "run every controller on the same scenario and seed")):
        p = sub.add_parser(name, help=help_text)
        p.add_argument("scenario", help="a scenario YAML file, or the name of a committed one "
                                        "(`emrm scenarios` lists them)")
        if name == "simulate":
            p.add_argument("--controller", choices=controller_names(), default=None,
                           help="the controller (default: the scenario's)")
        p.add_argument("--duration", type=float_in_range(1e-3, MAX_DURATION, "s"),
                       default=None, help="simulated time, s (default: the scenario's)")
        p.add_argument("--seed", type=SEED_ARG, default=None, metavar="SEED",
                       help="seed of the model uncertainty and the disturbance draws "
                            "(default: the scenario's)")
        p.add_argument("--out", type=Path, default=None, metavar="DIR",
                       help="output directory, replaced whole by the run's files (default "
                            + ("runs/<scenario name>)" if name == "simulate"
                               else "runs/<scenario name>-compare)"))
        p.add_argument("--no-replay", action="store_true",
                       help="skip the Meshcat replay (replay.html)")
        if name == "simulate":
            add_set_arg(p, "planner.repulsion=goal-aware or planning=drake-diffik")
        p.set_defaults(run=fn)

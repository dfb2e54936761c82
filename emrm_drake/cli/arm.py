"""The model subcommands: `emrm info`, `emrm models`, `emrm joint-sweep` and `emrm demo`."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from emrm_drake.runtime.simulation import terminal_progress
from emrm_drake.runtime.timing import real_time_line
from emrm_drake.cli.args import MODULES_ARG, UsageError, add_out_arg, check_out_dir
from emrm_drake.arm.spec import ArmSpec, SerpentineSpec, as_chain
from emrm_drake.systems.controllers import DISSERTATION


def spec_from_args(model: str, modules: int | None):
    """The spec a `--model/--modules` pair names (JPL: `--modules` is its link count)."""
    if model == "jpl":
        return SerpentineSpec() if modules is None else SerpentineSpec(links=modules)
    return ArmSpec() if modules is None else ArmSpec(modules=modules)


def add_model_args(parser) -> None:
    parser.add_argument("--model", choices=("emrm", "jpl"), default="emrm",
                        help="the EMRM (default) or the JPL serpentine comparator")
    parser.add_argument("--modules", type=MODULES_ARG, default=None, metavar="N",
                        help="modules (EMRM) or links (JPL), 1..10; default: the "
                             "dissertation's 2 / 3")


def joint_table(spec) -> str:
    chain = as_chain(spec)
    rows = [("joint", "type", "axis", "lower", "upper", "velocity", "effort")]
    for j in chain.joints:
        axis = "xyz"[[abs(a) for a in j.axis].index(1.0)]
        if j.kind == "prismatic":
            rows.append((j.name, j.kind, axis, f"{j.lower * 1e3:.1f} mm", f"{j.upper * 1e3:.1f} mm",
                         f"{j.velocity:.3f} m/s", f"{j.effort:g} N"))
        else:
            rows.append((j.name, j.kind, axis, f"{math.degrees(j.lower):.1f} deg",
                         f"{math.degrees(j.upper):.1f} deg", f"{j.velocity:.3f} rad/s",
                         f"{j.effort:g} N m"))
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _info(args) -> int:
    spec = spec_from_args(args.model, args.modules)
    chain = as_chain(spec)
    print(f"model: {chain.name}  ({spec!r})" if args.verbose else f"model: {chain.name}")
    print(f"DOF: {chain.num_dof}")
    print(f"nominal length (q = 0, base to ee_tip): {spec.nominal_length * 1e3:.1f} mm")
    if isinstance(spec, ArmSpec):
        print(f"fully extended length: {spec.max_length * 1e3:.1f} mm")
    mass = sum(b.mass for b in chain.bodies[1:])
    print(f"moving mass: {mass:.3f} kg")
    print()
    print(joint_table(spec))
    return 0


def installed_package(path: Path) -> bool:
    """Whether `path` lies in an installed package (site-packages) or cannot be written:
    no command writes there."""
    parts = set(Path(path).resolve().parts)
    return bool(parts & {"site-packages", "dist-packages"}) or not os.access(path, os.W_OK)


def _models(args) -> int:
    from emrm_drake.arm.sdf import COMMITTED_MODELS, MODELS_DIR, spec_to_sdf, write_models

    if args.write:
        target = MODELS_DIR if args.out is None else args.out
        if args.out is None and installed_package(MODELS_DIR):
            instead = Path.cwd() / "models"
            raise UsageError(f"emrm models --write would write into the installed package at "
                             f"{MODELS_DIR}; nothing written: give --out DIR (--out models "
                             f"writes {instead}), or run it in a clone of the repository")
        if args.out is not None:
            check_out_dir(args.out)
            args.out.mkdir(parents=True, exist_ok=True)
        for path in write_models(target):
            print(f"wrote {path}")
        return 0
    stale = [name for name, spec in COMMITTED_MODELS.items()
             if not (MODELS_DIR / name).exists() or (MODELS_DIR / name).read_text() != spec_to_sdf(spec)]
    for name in COMMITTED_MODELS:
        print(f"models/{name}: {'STALE' if name in stale else 'up to date'}")
    if stale:
        print("run `emrm models --write` to regenerate", file=sys.stderr)
        return 1
    return 0


def _joint_sweep(args) -> int:
    from emrm_drake.experiments.joint_sweep import run_joint_sweep_demo

    check_out_dir(args.out)
    replay = run_joint_sweep_demo(args.modules, args.out, progress=terminal_progress())
    print(f"replay: {replay}")
    return 0


# The main job: the dissertation's case study with its own controller, BELBIC-SMC (the corrected
# reading 12 of docs/controllers.md; the printed one does not track).
DEMO_CONTROLLER = DISSERTATION


def _demo(args) -> int:
    from emrm_drake.experiments.case_study import run_scenario
    from emrm_drake.experiments.scenario import load_scenario, scenario_path

    start = time.monotonic()
    check_out_dir(args.out)
    scenario = load_scenario(scenario_path("case_study"), controller=DEMO_CONTROLLER)
    m = run_scenario(scenario, args.out, replay=True, progress=terminal_progress())
    verdict = (f"entered the {scenario.goal_tolerance * 1e3:g} mm goal surface at "
               f"{m['time_to_goal_s']:.2f} s" if m["reached_goal"] else "did NOT reach the goal")
    print(f"case study, {DEMO_CONTROLLER}, seed {scenario.seed}: {verdict}; final error "
          f"{m['final_position_error_m'] * 1e3:.2f} mm, {m['touch_steps']} touch and "
          f"{m['collision_steps']} collision steps")
    print("every controller: emrm compare case_study --out DIR")
    print(f"replay: {args.out / 'replay.html'}")
    print(real_time_line(m["sim_time_s"], m["wall_time_s"], time.monotonic() - start))
    return 0


def register(sub) -> None:
    p = sub.add_parser("info", help="print the joint table, DOF and nominal length")
    add_model_args(p)
    p.add_argument("--verbose", action="store_true", help="also print the full spec")
    p.set_defaults(run=_info)

    p = sub.add_parser("models", help="check (or --write) the committed SDF files in models/")
    p.add_argument("--write", action="store_true", help="regenerate models/*.sdf from the specs "
                                                        "(in a clone; installed, with --out)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="with --write: write the SDF files into DIR instead of the package's "
                        "models/")
    p.set_defaults(run=_models)

    p = sub.add_parser("joint-sweep", help="every joint through its range, recorded to a "
                                           "Meshcat replay")
    p.add_argument("--modules", type=MODULES_ARG, default=2, metavar="N",
                   help="modules of the arm")
    add_out_arg(p, "runs/joint_sweep")
    p.set_defaults(run=_joint_sweep)

    p = sub.add_parser("demo", help="the main job: the dissertation's case study, recorded to a "
                                    "Meshcat replay")
    add_out_arg(p, "runs/demo")
    p.set_defaults(run=_demo)

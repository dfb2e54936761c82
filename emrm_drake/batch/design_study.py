"""The dissertation's design question by simulation: how many modules (and what stroke) a
family of tasks needs (docs/design.md).

Every design (module count, link length) meets the same K tasks of a family
(`experiments.task_family`), each task with its own run seed for the perturbed arm and
the disturbance, paired across designs. Each run is the whole closed loop as the
generated suite runs it (`experiments.suite.SuiteParams`: BELBIC-SMC at a sliding slope of
160 /s, the potential field and the OCA-IK, 5 % uncertainty, eq. 79), with one a-priori
actuator rule for every arm: each effort at least `LIFT_MARGIN` x its largest static load.
The runs go through the sweep machinery (resumable, on Dask); `design_study.json` holds
per design the reach-and-hold share with its 95 % Wilson interval, the medians, mass and
length, and the verdict.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emrm_drake.batch.suite_report import wilson_interval
from emrm_drake.batch.sweep.grid import MAX_SUITE_FILES, SUITE_FIELD, Grid, SweepError

# the dissertation's link: 180 mm, extending 30 mm
DISSERTATION_STROKE_MM = (180, 210)
MAX_STUDY_COUNT = 1000  # tasks per design
MAX_DESIGNS = 60
# every arm's actuators hold at least this many times their largest static load: the
# generated suite's rule for long arms, here for every module count (a 1- or 2-module
# arm's constants already exceed it, so it changes none of them)
LIFT_MARGIN = 2.0
STUDY_FILE = "design_study.json"
SCENARIOS_DIR = "scenarios"  # DIR/scenarios/<design>_t<task>.yaml: every run's scenario
OUT_OF_REACH = "out-of-reach"  # a goal beyond the fully extended arm: not simulated


@dataclass(frozen=True)
class Design:
    modules: int
    stroke_mm: tuple[int, int] = DISSERTATION_STROKE_MM  # a module's length, shortest-longest

    @property
    def label(self) -> str:
        return f"m{self.modules:02d}_l{self.stroke_mm[0]}-{self.stroke_mm[1]}"

    def overrides(self) -> dict:
        lo, hi = self.stroke_mm
        if (lo, hi) == DISSERTATION_STROKE_MM:
            return {}
        return {"link_length": [lo / 1000.0, hi / 1000.0]}


def parse_modules(text: str) -> list[int]:
    """`1-6`, `2,3,6` or `4`: module counts in 1..MAX_MODULES, each once."""
    from emrm_drake.arm.spec import MAX_MODULES

    out = []
    for piece in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)(?:-(\d+))?\s*", piece)
        if not m:
            raise SweepError(f"--modules: {piece!r} is not A-B or A")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if not 1 <= a <= b <= MAX_MODULES:
            raise SweepError(f"--modules: {piece!r} must lie in 1..{MAX_MODULES} with A <= B")
        out += range(a, b + 1)
    if len(set(out)) != len(out):
        raise SweepError(f"--modules: {text!r} names a module count twice")
    return out


def parse_stroke(text: str) -> tuple[int, int]:
    """`LO-HI` in mm: a module's shortest and longest root-to-bend length."""
    m = re.fullmatch(r"\s*(\d+)-(\d+)\s*", str(text))
    if not m:
        raise SweepError(f"--stroke: {text!r} is not LO-HI in mm, e.g. 180-210")
    lo, hi = int(m.group(1)), int(m.group(2))
    if not (31 <= lo < hi <= 1000 and hi - lo <= 100):
        raise SweepError(f"--stroke {text}: needs 31 <= LO < HI <= 1000 mm and a stroke "
                         "HI - LO of at most 100 mm")
    return lo, hi


def designs_of(modules: list[int], strokes: list[tuple[int, int]] | None) -> list[Design]:
    designs = [Design(m, s) for m in modules for s in (strokes or [DISSERTATION_STROKE_MM])]
    if len(set(strokes or [])) != len(strokes or []):
        raise SweepError("--stroke: a stroke is given twice")
    if len(designs) > MAX_DESIGNS:
        raise SweepError(f"at most {MAX_DESIGNS} designs (module counts x strokes) in one "
                         f"study (got {len(designs)})")
    return designs


def design_fields(family, task: dict, index: int, seed: int, design: Design) -> dict:
    """The scenario fields of `task` (number `index`) for `design`."""
    from emrm_drake.experiments.suite import SuiteParams, run_duration
    from emrm_drake.experiments.task_family import task_seed
    from emrm_drake.mechanics.kinematics import forward_kinematics
    from emrm_drake.systems.controllers import DISSERTATION
    from emrm_drake.systems.goals import goal_transform

    p = SuiteParams()
    fields = {"name": f"{family.name}_{design.label}_{index:03d}",
              "description": f"Design study {family.name}: task {index} (seed {seed}) on "
                             f"{design.modules} module(s) of {design.stroke_mm[0]}-"
                             f"{design.stroke_mm[1]} mm",
              "modules": design.modules, "lift_margin": LIFT_MARGIN,
              **design.overrides(),
              "uncertainty": p.uncertainty, "seed": task_seed(index, seed),
              "goal": task["goal"], "obstacles": task["obstacles"],
              "disturbance": "eq79", "controller": DISSERTATION,
              "sliding_slope": p.sliding_slope, "duration": 1.0,
              "planner": {"tangent_release": p.tangent_release},
              "ik": {"rotation_weight": p.rotation_weight}}
    spec = _nominal_spec(design)
    start = forward_kinematics(spec, np.zeros(spec.num_dof))[:3, 3]
    goal = goal_transform(task["goal"]["position"], task["goal"]["rpy"]).GetAsMatrix4()
    fields["duration"] = run_duration(start, goal, family.hold)
    return fields


def study_files(family, designs: list[Design], count: int, seed: int,
                progress: bool = False) -> dict[str, str]:
    """{file stem: scenario YAML} of every (design, task): the study's suite."""
    from emrm_drake.experiments.suite import scenario_yaml
    from emrm_drake.experiments.task_family import draw_tasks
    from emrm_drake.runtime.simulation import Progress

    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_STUDY_COUNT:
        raise SweepError(f"--count must be an integer in 1..{MAX_STUDY_COUNT} (got {count})")
    if len(designs) * count > MAX_SUITE_FILES:
        raise SweepError(f"at most {MAX_SUITE_FILES} runs (designs x --count) in one study "
                         f"(got {len(designs)} x {count})")
    tasks = draw_tasks(family, count, seed)
    files = {}
    bar = Progress(len(designs) * count, progress, "design study", "scenarios")
    for d in designs:
        for k, task in enumerate(tasks):
            fields = design_fields(family, task, k, seed, d)
            files[f"{d.label}_t{k:03d}"] = scenario_yaml(
                fields, f"emrm design-study {family.name}: task {k}, seed {seed}, "
                        f"{d.modules} module(s), {d.stroke_mm[0]}-{d.stroke_mm[1]} mm")
            bar.update(bar.done + 1)
    bar.close()
    return files


def design_run_metrics(scenario) -> dict:
    """One run of a study: a goal beyond the fully extended arm is a failure without a
    simulation (`OUT_OF_REACH`); any other, the closed loop as a sweep runs it."""
    from emrm_drake.batch.sweep.run import case_study_metrics
    from emrm_drake.experiments.scenario import goal_refusal

    spec = scenario.spec()
    if goal_refusal(spec, scenario.obstacles, scenario.goal.position, reach=True) is not None:
        return {"outcome": OUT_OF_REACH, "reach_and_hold": False,
                "reach_and_hold_position": False, "reached_goal": False,
                "modules": scenario.modules}
    return case_study_metrics(scenario)


def study_grid(family_text: str, files: dict[str, str], overrides: dict | None = None) -> Grid:
    """The sweep grid of a study's files (each with its own seed), `overrides` (an
    --include's fields) applied to every run; the family's text heads the manifest, so a
    changed family is refused on resume."""
    text = f"# family\n{family_text}" + "".join(f"# {k}\n{v}" for k, v in files.items())
    grid = Grid(text, [SUITE_FIELD], [list(files)], [None], dict(overrides or {}), files)
    if overrides:
        grid.validate()
    return grid


def run_design_study(family_ref, designs: list[Design], count: int, seed: int, out, client,
                     *, overrides: dict | None = None, progress=None,
                     command: str | None = None, lock: bool = True, **sweep_options) -> dict:
    """Run (or resume) a study into `out` (a sweep directory) and write its
    design_study.json; returns that dict. `overrides` (scenario fields) apply to every
    run after the design's own. `client` is a Dask client, or a function returning a
    context manager that gives one (opened only when runs are left to do)."""
    from emrm_drake.batch.sweep.run import (check_sweep_directory, pending_runs, run_sweep,
                                            sweep_lock)
    from emrm_drake.batch.sweep.table import read_results
    from emrm_drake.experiments.scenario_file import read_scenario_text
    from emrm_drake.experiments.task_family import family_path, load_family
    from emrm_drake.runtime.files import write_json, write_text

    if lock:  # the directory is the study's (marked) before its scenarios are written
        with sweep_lock(out):
            return run_design_study(family_ref, designs, count, seed, out, client,
                                    overrides=overrides, progress=progress, command=command,
                                    lock=False, **sweep_options)
    family_text = read_scenario_text(family_path(family_ref))
    family = load_family(text=family_text)
    files = study_files(family, designs, count, seed, progress=bool(progress))
    grid = study_grid(family_text, files, overrides)
    scenarios = Path(out) / SCENARIOS_DIR
    if os.path.islink(scenarios) or (scenarios.exists() and not scenarios.is_dir()):
        raise SweepError(f"--out: {scenarios} is not a directory the study wrote (a link or "
                         "a file): remove it or choose another --out")
    check_sweep_directory(out)
    scenarios.mkdir(parents=True, exist_ok=True)
    for stem, text in files.items():  # each run as a file `emrm simulate` takes
        write_text(scenarios / f"{stem}.yaml", text)
    options = dict(run_fn=design_run_metrics, progress=progress, command=command, lock=False,
                   **sweep_options)
    if pending_runs(grid, out) == 0:  # nothing to run: no cluster needed
        run_sweep(grid, out, None, **options)
    elif callable(client):
        with client() as opened:
            run_sweep(grid, out, opened, **options)
    else:
        run_sweep(grid, out, client, **options)
    rows = [r for r in read_results(Path(out) / "results.csv")[1] if r.get(SUITE_FIELD) in files]
    study = summarize(rows, family, designs, count, seed)
    study["overrides"] = dict(overrides or {})
    study["command"] = command
    write_json(Path(out) / STUDY_FILE, study)
    return study


# ------------------------------------------------------------------ the summary


def _nominal_spec(design: Design):
    """The design's nominal arm, as its scenarios make it (`Scenario.spec`)."""
    from emrm_drake.experiments.scenario import Scenario

    return Scenario(modules=design.modules, lift_margin=LIFT_MARGIN,
                    link_length=design.overrides().get("link_length", [])).spec()


def _arm_size(design: Design) -> tuple[float, float]:
    """(moving mass kg, fully extended length mm) of the design's nominal arm."""
    spec = _nominal_spec(design)
    mass = sum(b.mass for b in spec.chain().bodies[1:])
    return float(mass), float(spec.max_length * 1e3)


def _number(row: dict, key: str) -> float | None:
    try:
        v = float(row.get(key) or "nan")
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def design_entry(design: Design, rows: list[dict]) -> dict:
    """One design's line of design_study.json from its rows of results.csv."""
    held = [r for r in rows if r.get("status") == "ok" and r.get("reach_and_hold") == "true"]
    ran = [r for r in rows if r.get("status") == "ok" and r.get("outcome") != OUT_OF_REACH]
    n, k = len(rows), len(held)
    lo, hi = wilson_interval(k, n)
    clearance = [_number(r, "min_obstacle_distance_m") for r in ran]
    mass, length = _arm_size(design)
    outcomes = Counter(r.get("outcome") if r.get("status") == "ok" else "error" for r in rows)
    return {
        "modules": design.modules, "stroke_mm": list(design.stroke_mm), "label": design.label,
        "runs": n, "successes": k, "success": k / n if n else None,
        "success_interval": [lo, hi],
        # what a design costs when it does the task: over the runs that held the goal
        "time_to_goal_s": _median(_number(r, "time_to_goal_s") for r in held),
        "energy_J": _median(_number(r, "energy_J") for r in held),
        "energy_all_runs_J": _median(_number(r, "energy_J") for r in ran),
        # over every run that was simulated (a goal out of reach is not)
        "min_clearance_mm": _median(None if c is None else 1e3 * c for c in clearance),
        "peak_torque_share": _median(_number(r, "peak_torque_share") for r in ran),
        "mass_kg": mass, "length_mm": length,
        "outcomes": dict(sorted(outcomes.items())),
        "wall_time_s": float(sum(_number(r, "wall_time_s") or 0.0 for r in rows)),
    }


def verdict(results: list[dict]) -> dict:
    """The best design (highest share; fewer modules first on a tie), the smallest module
    count whose interval overlaps the best's, and the least energy among those that do;
    `resolved` is False where an overlapping design held no goal (the tasks are too few,
    or every design fails, to tell them apart)."""
    done = [r for r in results if r["runs"]]
    if not done or not any(r["successes"] for r in done):
        return {"best": None, "smallest_modules": None, "least_energy": None,
                "overlapping": [], "resolved": False, "text": "no design held a goal"}
    best = max(done, key=lambda r: (r["success"], -r["modules"], -r["stroke_mm"][0]))
    near = [r for r in done if r["success_interval"][1] >= best["success_interval"][0]]
    smallest = min(r["modules"] for r in near)
    with_energy = [r for r in near if r["energy_J"] is not None]
    cheapest = min(with_energy, key=lambda r: r["energy_J"]) if with_energy else None
    text = (f"best {best['label']} ({100 * best['success']:.0f} %); {smallest} module(s) is "
            f"the fewest within its interval")
    if cheapest is not None:
        text += f"; least energy among those: {cheapest['label']}"
    # the best's interval reaching a design that never held: K does not separate them
    resolved = all(r["successes"] for r in near)
    if not resolved:
        text += (f"; not resolved at {best['runs']} tasks: the best's interval overlaps a "
                 "design that held none")
    return {"best": best["label"], "smallest_modules": smallest,
            "least_energy": cheapest["label"] if cheapest else None,
            "overlapping": [r["label"] for r in near], "resolved": resolved, "text": text}


def summarize(rows: list[dict], family, designs: list[Design], count: int, seed: int) -> dict:
    by_label = {d.label: [] for d in designs}
    for r in rows:
        label = r[SUITE_FIELD].rsplit("_t", 1)[0]
        if label in by_label:
            by_label[label].append(r)
    results = [design_entry(d, by_label[d.label]) for d in designs]
    return {"family": family.name, "description": family.description, "count": count,
            "seed": seed, "modules": sorted({d.modules for d in designs}),
            "strokes_mm": [list(st) for st in sorted({d.stroke_mm for d in designs})],
            "results": results, "verdict": verdict(results)}


def load_study(directory) -> dict:
    path = Path(directory) / STUDY_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: not found (run emrm design-study --out {directory} "
                         "first)") from None
    except (OSError, ValueError) as e:
        raise SweepError(f"{path}: not a design study ({e})") from None


# ------------------------------------------------------------------ table and figure


def _cell(value, scale=1.0, fmt="{:.1f}") -> str:
    return "-" if value is None else fmt.format(value * scale)


def study_markdown(studies: list[dict]) -> str:
    """Every design of every study: one table per family, and the verdicts. Energy is the
    median over the runs that held, then over every simulated run."""
    head = ["modules", "link mm", "runs", "reach and hold", "95 % interval",
            "time to goal s", "energy J", "energy J, every run", "min clearance mm",
            "peak torque / limit",
            "mass kg", "length mm", "wall s / run", "failures"]
    out = []
    for s in studies:
        given = ", ".join(f"{k}: {v}" for k, v in (s.get("overrides") or {}).items())
        name = f"{s['family']} ({given})" if given else s["family"]
        out += [f"### {name}: K = {s['count']} tasks per design (seed {s['seed']})", "",
                "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in s["results"]:
            lo, hi = r["success_interval"]
            fails = ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()
                              if k != "reach-and-hold") or "-"
            out.append("| " + " | ".join([
                str(r["modules"]), f"{r['stroke_mm'][0]}-{r['stroke_mm'][1]}", str(r["runs"]),
                f"{r['successes']} ({_cell(r['success'], 100, '{:.0f}')} %)",
                f"{100 * lo:.0f}-{100 * hi:.0f} %", _cell(r["time_to_goal_s"]),
                _cell(r["energy_J"], fmt="{:.2f}"),
                _cell(r.get("energy_all_runs_J"), fmt="{:.3g}"), _cell(r["min_clearance_mm"]),
                _cell(r["peak_torque_share"], fmt="{:.2f}"), f"{r['mass_kg']:.2f}",
                f"{r['length_mm']:.0f}",
                _cell(r["wall_time_s"] / r["runs"] if r["runs"] else None), fails]) + " |")
        wall = sum(r["wall_time_s"] for r in s["results"])
        runs = sum(r["runs"] for r in s["results"])
        extra = (f" Every run with {', '.join(f'{k}: {v}' for k, v in s['overrides'].items())}."
                 if s.get("overrides") else "")
        out += ["", f"Verdict: {s['verdict']['text']}. {runs} runs; their simulations took "
                    f"{wall:.0f} s of one worker's time in all (wall s / run: the "
                    f"simulation alone, without building the diagram).{extra}", ""]
    return "\n".join(out)


def study_figure(studies: list[dict]):
    """Reach-and-hold share with its interval, and the median energy, against the module
    count: one line per family (and stroke)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax, ae = fig.subplots(1, 2)
    for s in studies:
        strokes = sorted({tuple(r["stroke_mm"]) for r in s["results"]})
        for st in strokes:
            rs = sorted((r for r in s["results"] if tuple(r["stroke_mm"]) == st),
                        key=lambda r: r["modules"])
            label = s["family"] + ("" if len(strokes) == 1 else f", {st[0]}-{st[1]} mm")
            m = [r["modules"] for r in rs]
            p = np.array([100 * (r["success"] or 0.0) for r in rs])
            lo = np.array([100 * r["success_interval"][0] for r in rs])
            hi = np.array([100 * r["success_interval"][1] for r in rs])
            line, = ax.plot(m, p, "o-", label=label)
            ax.fill_between(m, lo, hi, color=line.get_color(), alpha=0.15)
            held = [np.nan if r["energy_J"] is None else r["energy_J"] for r in rs]
            every = [np.nan if r.get("energy_all_runs_J") is None else r["energy_all_runs_J"]
                     for r in rs]
            ae.plot(m, held, "o-", color=line.get_color(), label=f"{label}: runs that held")
            ae.plot(m, every, "x--", color=line.get_color(), alpha=0.7,
                    label=f"{label}: every simulated run")
    modules = [r["modules"] for s in studies for r in s["results"]]
    for a in (ax, ae):
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
        if modules:
            a.set_xlim(min(modules) - 0.5, max(modules) + 0.5)
        a.set_xlabel("modules")
        a.grid(alpha=0.3)
    ax.set_ylabel("reach and hold [% of tasks], 95 % Wilson band")
    ax.set_ylim(-2, 102)
    ae.set_ylabel("median energy, the integral of |tau . qdot| [J]")
    ae.set_yscale("log")
    ax.legend(fontsize=8)
    ae.legend(fontsize=7)
    fig.suptitle("How many modules a task family needs (closed loop, eq. 79, 5 % uncertainty)")
    return fig

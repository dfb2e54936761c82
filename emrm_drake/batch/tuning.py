"""Gain search for the case-study controllers (`emrm tune`): the dissertation's "future research".

`make_problem` sets up the objective J = E / E0 + w C / C0 (joint tracking error and
chattering, each relative to the scenario's own gains) on common seeds; `tune` minimises it
by scipy's differential evolution over the log10 of the gains (`DEFAULT_PARAMS`), each
generation fanned out through the same Dask client as `emrm sweep`. The objective, the
gains searched and the outputs: docs/sweeps.md, "Gain tuning: `emrm tune`".
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emrm_drake.runtime.files import (OutputError, check_output_directory, run_directory,
                                      save_figure, write_json, write_text)
from emrm_drake.systems.controllers import controllers
from emrm_drake.batch.sweep.grid import SweepError, parse_seeds, resolve_field
from emrm_drake.batch.sweep.run import case_study_metrics, execute, git_commit

# controller -> {field -> (lo, hi)}: the value's range, or the multiplier's for a per-joint
# list field; the controllers that declare tunable gains (`Controller.tunable`)
DEFAULT_PARAMS = {name: dict(c.tunable) for name, c in controllers().items() if c.tunable}
SCALED_FIELDS = ("control.switching_gain", "control.boundary_layer")
# the joint tracking error per kind of joint (one unit each); E / E0 is their mean ratio
ERROR_METRICS = ("rms_error_extensions_m", "rms_error_revolutes_rad")
CHATTER_METRIC = "chattering_tv_per_s"
FAILED_SCORE = 1e6


@dataclass
class Problem:
    scenario_text: str
    scenario_name: str
    controller: str
    seeds: list[int]
    params: dict[str, tuple[float, float]]  # dotted field -> (lo, hi), searched in log10
    base_overrides: dict
    baseline: dict[str, float]  # the search variables at the scenario's own gains
    references: dict[str, list[float]]  # per-joint reference vectors of SCALED_FIELDS
    chattering_weight: float = 0.5
    run_fn: object = case_study_metrics
    scales: dict = field(default_factory=dict)  # E0, C0 once the baseline ran
    history: list[dict] = field(default_factory=list)
    _cache: dict = field(default_factory=dict)

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [(math.log10(lo), math.log10(hi)) for lo, hi in self.params.values()]

    def variables(self, x) -> dict[str, float]:
        return {name: float(10.0 ** v) for name, v in zip(self.params, x)}

    def gains(self, variables: dict) -> dict:
        """Scenario fields of the search variables (a multiplier times its reference)."""
        return {name: [float(f"{v * r:.6g}") for r in self.references[name]]
                if name in self.references else float(f"{v:.6g}")
                for name, v in variables.items()}

    def overrides(self, variables: dict, seed: int) -> dict:
        return {**self.base_overrides, **self.gains(variables), "seed": seed}

    # -- evaluation -----------------------------------------------------------------

    def _score(self, variables: dict, results: list[dict], generation: int) -> dict:
        ok = [r for r in results if r["status"] == "ok"]
        failed = len(results) - len(ok)
        row = {"index": len(self.history), "generation": generation, **variables,
               "objective": FAILED_SCORE, "failed_runs": failed,
               "errors": sorted({r["error"] for r in results if r["status"] != "ok"})}
        if ok:
            for key in (*ERROR_METRICS, CHATTER_METRIC, "final_position_error_m",
                        "collision_steps"):
                vals = [r["metrics"].get(key) for r in ok]
                row[f"mean_{key}"] = float(np.mean([v for v in vals if v is not None])) \
                    if any(v is not None for v in vals) else None
        if not failed and self.scales:
            row["objective"] = objective_value(mean_errors(row), row[f"mean_{CHATTER_METRIC}"],
                                               self.scales, self.chattering_weight)
        return row

    def evaluate_batch(self, xs, client=None, generation: int = 0) -> list[float]:
        """J of every candidate in `xs`: candidates x seeds as one batch of tasks on
        `client` (or in this process without one); cached per candidate."""
        xs = [tuple(round(float(v), 12) for v in x) for x in xs]  # DE rescales x0
        fresh = [x for x in dict.fromkeys(xs) if x not in self._cache]
        jobs = [(x, s) for x in fresh for s in self.seeds]
        args = [(self.run_fn, self.scenario_text, self.overrides(self.variables(x), s))
                for x, s in jobs]
        if client is None:
            results = [execute(*a) for a in args]
        else:
            futures = [client.submit(execute, *a, pure=False) for a in args]
            results = []
            for fut in futures:
                try:
                    results.append(fut.result())
                except Exception as e:  # a worker that died
                    results.append({"status": "error", "error": f"{type(e).__name__}: {e}",
                                    "metrics": {}})
        by_x: dict[tuple, list[dict]] = {}
        for (x, _), r in zip(jobs, results):
            by_x.setdefault(x, []).append(r)
        for x in fresh:
            row = self._score(self.variables(x), by_x[x], generation)
            self._cache[x] = row
            self.history.append(row)
        return [self._cache[x]["objective"] for x in xs]

    def objective(self, x) -> float:
        """J of one candidate, in this process (what the batched path computes)."""
        return self.evaluate_batch([x])[0]


def mean_errors(row: dict) -> dict:
    """{error metric: its mean over the seeds} of a scored row, for the kinds of joint the
    arm has (a kind it has none of is None in every run)."""
    return {key: row[f"mean_{key}"] for key in ERROR_METRICS
            if row.get(f"mean_{key}") is not None}


def objective_value(mean_error: dict, mean_chatter: float, scales: dict,
                    chattering_weight: float) -> float:
    """J = E / E0 + w C / C0 (docs/sweeps.md, "Gain tuning"), E / E0 the mean over the
    kinds of joint of each kind's error over its own E0 (`scales["E0"]`, by metric)."""
    ratio = float(np.mean([mean_error[key] / scales["E0"][key] for key in scales["E0"]]))
    return float(ratio + chattering_weight * mean_chatter / scales["C0"])


def parse_params(texts: list[str], controller: str) -> dict[str, tuple[float, float]]:
    """DEFAULT_PARAMS[controller] updated by `FIELD=LO:HI` strings (positive floats)."""
    params = dict(DEFAULT_PARAMS[controller])
    if texts:
        params = {}
    for text in texts:
        name, sep, rng = text.partition("=")
        if not sep:
            raise SweepError(f"--param {text!r}: expected FIELD=LO:HI")
        path, tp = resolve_field(name.strip())
        if tp is not float and path not in SCALED_FIELDS:
            raise SweepError(f"--param {name}: {path} is not a gain (a number field, or "
                             f"one of {', '.join(SCALED_FIELDS)})")
        lo_text, sep, hi_text = rng.partition(":")
        try:
            lo, hi = float(lo_text), float(hi_text)
        except ValueError:
            raise SweepError(f"--param {name}: {rng!r} is not LO:HI with numbers") from None
        if not (sep and math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise SweepError(f"--param {name}: need 0 < LO < HI (got {rng!r})")
        params[path] = (lo, hi)
    return params


def make_problem(scenario, controller: str, seeds: str, *, params: list[str] = (),
                 duration: float | None = None, chattering_weight: float = 0.5,
                 run_fn=case_study_metrics) -> Problem:
    """The validated search problem (SweepError on any bad argument, before any run)."""
    from emrm_drake.experiments.scenario import (ScenarioError, load_scenario,
                                                 read_scenario_text, scenario_path)

    if controller not in DEFAULT_PARAMS:
        raise SweepError(f"--controller must be one of {', '.join(DEFAULT_PARAMS)} "
                         f"(got {controller!r}; computed torque has no scenario gains)")
    if not (math.isfinite(chattering_weight) and chattering_weight >= 0):
        raise SweepError(f"--chattering-weight must be a number >= 0 (got {chattering_weight})")
    path = scenario_path(scenario)
    try:
        text = read_scenario_text(path)  # bounded in size, UTF-8, a file
    except ScenarioError as e:
        raise SweepError(f"{scenario}: {e}") from None
    space = parse_params(list(params), controller)
    base = {"controller": controller}
    if duration is not None:
        base["duration"] = duration
    seed_list = parse_seeds(seeds)
    try:
        s = load_scenario(text=text, **base, seed=seed_list[0])
    except ScenarioError as e:
        raise SweepError(f"{path}: {e}") from None
    references = {name: reference_vector(s, name) for name in space if name in SCALED_FIELDS}
    baseline = {}
    for name in space:
        if name in references:
            baseline[name] = 1.0
        else:
            node = s
            for part in name.split("."):
                node = getattr(node, part)
            baseline[name] = float(node)
    problem = Problem(text, s.name, controller, seed_list, space, base, baseline, references,
                      chattering_weight, run_fn)
    try:  # both corners of the box must make valid scenarios
        for corner in zip(*space.values()):
            load_scenario(text=text, **problem.overrides(dict(zip(space, corner)), seed_list[0]))
    except ScenarioError as e:
        raise SweepError(f"--param box corner: {e}") from None
    return problem


def reference_vector(scenario, name: str) -> list[float]:
    """The per-joint values a multiplier of `name` scales: the scenario's list (broadcast
    to every joint), or the gain design's rule (control_design: the same for every seed)."""
    n = scenario.spec().num_dof
    leaf = name.split(".")[-1]
    given = getattr(scenario.control, leaf)
    if given:
        return [float(v) for v in np.broadcast_to(np.asarray(given, float), (n,))]
    from emrm_drake.arm.plant import make_plant
    from emrm_drake.experiments.control_design import design_controller

    design = design_controller(scenario, make_plant(scenario.spec()))
    return [float(v) for v in getattr(design, leaf)]


def _nested(flat: dict) -> dict:
    out: dict = {}
    for key, value in flat.items():
        *parts, leaf = key.split(".")
        node = out
        for p in parts:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _yaml_lines(data: dict, indent: int = 0) -> list[str]:
    lines = []
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(" " * indent + f"{key}:")
            lines += _yaml_lines(value, indent + 2)
        else:
            lines.append(" " * indent + f"{key}: {value!r}")
    return lines


def gains_snippet(gains: dict, header: str) -> str:
    """The best gains as YAML scenario fields (`emrm sweep --include`, or paste them)."""
    return "".join(f"# {h}\n" for h in header.splitlines()) + \
        "\n".join(_yaml_lines(_nested(gains))) + "\n"


def _history_csv(problem: Problem) -> str:
    cols = ["index", "generation", *problem.params, "objective", "failed_runs",
            *(f"mean_{key}" for key in ERROR_METRICS), f"mean_{CHATTER_METRIC}", "mean_final_position_error_m",
            "mean_collision_steps", "errors"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in problem.history:
        w.writerow({**row, "errors": "; ".join(row["errors"])})
    return buf.getvalue()


def _plot_history(problem: Problem, png: Path, baseline: float) -> None:
    from matplotlib.figure import Figure

    j = np.array([r["objective"] for r in problem.history])
    ok = j < FAILED_SCORE
    k = np.arange(len(j))
    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    ax.plot(k[ok], j[ok], ".", label="candidate")
    ax.plot(k, np.minimum.accumulate(np.where(ok, j, np.inf)), "-", label="best so far")
    ax.axhline(baseline, color="0.5", ls="--", label="scenario's gains")
    ax.set_xlabel("candidate (evaluation order)")
    ax.set_ylabel("objective J [-]")
    ax.set_yscale("log")
    ax.set_title(f"emrm tune: {problem.controller} on {problem.scenario_name}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, png)


def tune(problem: Problem, out, client=None, *, generations: int = 4, popsize: int = 2,
         search_seed: int = 0, command: str | None = None) -> dict:
    """Run the search; write best_gains.yaml, scenario_tuned.yaml, history.csv/json,
    tuning.json and history.png to `out`, a directory replaced whole (new, empty or an
    earlier search's, marked by .emrm-tune.json; checked before the search). Returns
    tuning.json's content."""
    from pydrake.common.yaml import yaml_dump, yaml_load
    from scipy.optimize import differential_evolution

    try:
        check_output_directory(out, "tune")
    except OutputError as e:
        raise SweepError(f"--out: {e}") from None
    start = time.perf_counter()
    x_base = [math.log10(problem.baseline[n]) for n in problem.params]
    problem.evaluate_batch([x_base], client, generation=0)  # the references E0, C0
    base_row = problem.history[-1]
    if base_row["failed_runs"]:
        raise SweepError(f"the scenario's own gains fail: {'; '.join(base_row['errors'])}")
    problem.scales = {"E0": mean_errors(base_row), "C0": base_row[f"mean_{CHATTER_METRIC}"]}
    if not (problem.scales["E0"] and all(e > 0 for e in problem.scales["E0"].values())
            and problem.scales["C0"] > 0):
        raise SweepError(f"the baseline's error or chattering is zero: {problem.scales}")
    base_row["objective"] = objective_value(problem.scales["E0"], problem.scales["C0"],
                                            problem.scales, problem.chattering_weight)
    inside = all(lo <= v <= hi for v, (lo, hi) in zip(x_base, problem.bounds))
    generation = [1]

    def batch(func, xs):  # scipy's map hook: one Dask batch per generation
        values = problem.evaluate_batch(list(xs), client, generation=generation[0])
        generation[0] += 1
        return values

    from emrm_drake.runtime.simulation import Progress, terminal_progress

    bar = Progress(generations + 1, terminal_progress(), "tune", "generations")

    def callback(intermediate_result):
        bar.update(bar.done + 1, f"best objective {intermediate_result.fun:.3f}")

    try:
        result = differential_evolution(
            problem.objective, problem.bounds, maxiter=generations, popsize=popsize,
            rng=np.random.default_rng(search_seed), polish=False, tol=0.0,
            updating="deferred", workers=batch, x0=x_base if inside else None,
            init="latinhypercube", callback=callback)
    finally:
        bar.close()
    scored = [r for r in problem.history if r["objective"] < FAILED_SCORE]
    best = min(scored, key=lambda r: r["objective"])
    best_variables = {n: best[n] for n in problem.params}
    best_gains = problem.gains(best_variables)
    summary = {
        "scenario": problem.scenario_name, "controller": problem.controller,
        "seeds": problem.seeds, "params": {k: list(v) for k, v in problem.params.items()},
        "base_overrides": problem.base_overrides,
        "objective": "J = mean_kinds(mean_seeds(rms_error_<kind>) / E0_<kind>) + w * "
                     "mean_seeds(chattering_tv_per_s) / C0, kind = extensions (m), revolutes "
                     "(rad); (E0, C0) of the scenario's gains",
        "chattering_weight": problem.chattering_weight, "scales": problem.scales,
        "reference_vectors": problem.references,
        "baseline": {"variables": problem.baseline, "gains": problem.gains(problem.baseline),
                     "objective": base_row["objective"], "row": base_row},
        "best": {"variables": best_variables, "gains": best_gains,
                 "objective": best["objective"], "row": best},
        "scipy_best_objective": float(result.fun), "generations": generations,
        "popsize": popsize, "search_seed": search_seed, "evaluations": len(problem.history),
        "runs": len(problem.history) * len(problem.seeds),
        "wall_time_s": time.perf_counter() - start, "command": command,
        "git_commit": git_commit(),
    }
    header = (f"emrm tune: {problem.controller} on {problem.scenario_name}, seeds "
              f"{problem.seeds[0]}-{problem.seeds[-1]}; J = {best['objective']:.4f} "
              f"(scenario's gains: {base_row['objective']:.4f}, w = "
              f"{problem.chattering_weight:g})\n"
              f"use: emrm sweep SCENARIO --include best_gains.yaml ..., or paste into a scenario")
    data = yaml_load(data=problem.scenario_text)
    merged = dict(data)
    for key, value in {**problem.base_overrides, **best_gains}.items():
        *parts, leaf = key.split(".")
        node = merged
        for p in parts:
            node[p] = dict(node.get(p, {}))
            node = node[p]
        node[leaf] = value
    merged["name"] = f"{data.get('name', problem.scenario_name)}_{problem.controller}_tuned"
    with run_directory(out, "tune") as work:  # every file or none
        write_text(work / "best_gains.yaml", gains_snippet(best_gains, header))
        write_text(work / "scenario_tuned.yaml", "".join(f"# {h}\n" for h in header.splitlines())
                   + yaml_dump(merged))
        write_text(work / "history.csv", _history_csv(problem))
        write_json(work / "history.json", problem.history)
        write_json(work / "tuning.json", summary)
        _plot_history(problem, work / "history.png", base_row["objective"])
    return json.loads(json.dumps(summary, default=float))

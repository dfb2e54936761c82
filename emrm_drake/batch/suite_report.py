"""What a sweep over a scenario suite says, per way of planning and per module count:
the reach-and-hold rate, collisions, time to goal, clearance, path length and planning
time, and every failure with its class and the command that reproduces it
(docs/planning.md)."""

from __future__ import annotations

import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from emrm_drake.batch.sweep.grid import SUITE_FIELD
from emrm_drake.batch.sweep.table import cell_number, read_results
from emrm_drake.systems.planner import PlannerParams

OUTCOMES = ("reach-and-hold", "collision", "unreachable", "drift", "stall", "out-of-time")


def _modules(row: dict) -> int | None:
    if row.get("modules"):
        return int(float(row["modules"]))
    m = re.search(r"_m(\d+)_", row.get(SUITE_FIELD, ""))
    return int(m.group(1)) if m else None


_NAMED = {SUITE_FIELD, "planning", "planner.repulsion"}  # in the method's name itself


def method(row: dict) -> str:
    """The row's way of making the joint reference, as the tables name it, and any other
    field the sweep varied (`--vary sliding_slope=10,160` gives one row per value)."""
    planning = row.get("planning") or "potential-field"
    if planning in ("trajopt-guided", "ompl-guided"):
        name = f"{planning} OCA-IK"
    elif planning != "potential-field":
        name = planning
    else:
        repulsion = (row.get("planner.repulsion") or row.get("repulsion")
                     or PlannerParams().repulsion)
        name = f"potential-field + OCA-IK ({repulsion})"
    extra = [f"{f}={row[f]}" for f in row.get("_fields", ()) if f not in _NAMED]
    return ", ".join([name] + extra)


def _natural(name: str) -> list:
    """Sort key with numbers in order: sliding_slope=40.0 before sliding_slope=160.0."""
    return [(0, float(part), "") if re.fullmatch(r"\d+(\.\d+)?", part) else (1, 0.0, part)
            for part in re.split(r"(\d+(?:\.\d+)?)", name)]


def load_rows(dirs) -> list[dict]:
    rows = []
    for d in dirs:
        fields, table = read_results(Path(d) / "results.csv")
        if SUITE_FIELD not in fields:
            raise ValueError(f"{d}: not a sweep over a suite directory (no {SUITE_FIELD!r} column)")
        for r in table:
            rows.append({**r, "_dir": str(d), "_fields": fields})
    return rows


def _median(values, scale=1.0, fmt="{:.1f}"):
    v = [x for x in values if x is not None]
    return fmt.format(float(np.median(v)) * scale) if v else "-"


def _median_max(values, scale=1.0):
    v = [x for x in values if x is not None]
    return f"{float(np.median(v)) * scale:.1f} / {max(v) * scale:.1f}" if v else "-"


def _groups(rows: list[dict]) -> dict:
    """{(method, module count): its rows}: what a table row and a bar each count over."""
    groups = defaultdict(list)
    for r in rows:
        groups[(method(r), _modules(r))].append(r)
    return groups


def planning_table(rows: list[dict]) -> str:
    """One row per (method, module count): counts over the runs that finished."""
    groups = _groups(rows)
    head = ["method", "modules", "runs", "reach and hold", "collision-free",
            "time to goal [s] median", "min clearance [mm] median",
            "path / straight median", "held: final angle error [deg] median / max",
            "planning [s] median", "failures by class"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for (name, modules), group in sorted(groups.items(),
                                         key=lambda kv: (_natural(kv[0][0]), kv[0][1] or 0)):
        ok = [r for r in group if r["status"] == "ok"]
        classes = Counter(r.get("outcome") or "?" for r in ok)
        held = classes.get("reach-and-hold", 0)
        free = sum(1 for r in ok if cell_number(r.get("collision_steps") or "") == 0)
        failures = ", ".join(f"{c} {classes[c]}" for c in OUTCOMES[1:] if classes.get(c))
        errors = len(group) - len(ok)
        if errors:
            failures = (failures + ", " if failures else "") + f"error {errors}"
        n = len(group)
        lines.append("| " + " | ".join([
            name, str(modules), str(n), f"{held}/{n} ({100 * held / n:.0f} %)",
            f"{free}/{n}",
            _median([cell_number(r.get("time_to_goal_s") or "") for r in ok], fmt="{:.2f}"),
            _median([cell_number(r.get("min_obstacle_distance_m") or "") for r in ok], 1e3),
            _median([cell_number(r.get("path_length_ratio") or "") for r in ok], fmt="{:.2f}"),
            _median_max([cell_number(r.get("final_orientation_error_rad") or "") for r in ok
                         if r.get("outcome") == "reach-and-hold"], 180.0 / np.pi),
            _median([cell_number(r.get("planning_time_s") or "") for r in ok], fmt="{:.2f}"),
            failures or "-"]) + " |")
    return "\n".join(lines)


def _rates(rows: list[dict]) -> dict:
    """{method: {modules: (reach-and-hold share, collision runs)}}; a run that errored
    counts as not held, as in `planning_table`."""
    rates = defaultdict(dict)
    for (name, modules), group in _groups(rows).items():
        ok = [r for r in group if r["status"] == "ok"]
        held = sum(1 for r in ok if r.get("outcome") == "reach-and-hold")
        hits = sum(1 for r in ok if (cell_number(r.get("collision_steps") or "") or 0) > 0)
        rates[name][modules] = (held / len(group), hits)
    return rates


def planning_figure(rows: list[dict]):
    """Reach-and-hold share per module count, one bar per method, the runs with a
    collision step written above each bar."""
    from matplotlib.figure import Figure

    rates = _rates(rows)
    names = sorted(rates, key=_natural)
    modules = sorted({m for r in rates.values() for m in r if m is not None})
    fig = Figure(figsize=(8.5, 4.2), constrained_layout=True)
    ax = fig.add_subplot()
    width = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        x = np.arange(len(modules)) + (k - (len(names) - 1) / 2) * width
        share = [100 * rates[name].get(m, (np.nan, 0))[0] for m in modules]
        bars = ax.bar(x, share, width, label=name)
        for bar, m in zip(bars, modules):
            hits = rates[name].get(m, (0, 0))[1]
            if hits:
                ax.annotate(f"{hits}x", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                            ha="center", va="bottom", fontsize=7, color="crimson")
    ax.set_xticks(np.arange(len(modules)), [f"{m} modules" for m in modules])
    ax.set_ylabel("reach and hold [% of runs]")
    ax.set_ylim(0, 110)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Scenario suite (n x above a bar: n runs with a collision step)", fontsize=10)
    fig.legend(fontsize=7, loc="outside lower center", ncols=2)
    return fig


def reproduce_command(row: dict, suite_dir: str) -> str:
    sets = [f"--set {f}={row[f]}" for f in row["_fields"] if f not in (SUITE_FIELD,)]
    return (f"emrm simulate {suite_dir}/{row[SUITE_FIELD]}.yaml --seed {row['seed']} "
            + " ".join(sets)).strip()


def failures_markdown(rows: list[dict], suite_dir: str) -> str:
    """Every run that did not reach and hold: its class, numbers and the command."""
    lines = ["| method | scenario | seed | class | final error [mm] | in goal after entering "
             "| min clearance [mm] | command |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (method(r), r[SUITE_FIELD], r["seed"])):
        if r["status"] == "ok" and r.get("outcome") == "reach-and-hold":
            continue
        final = cell_number(r.get("final_position_error_m") or "")
        frac = cell_number(r.get("in_goal_fraction_after_reaching") or "")
        clr = cell_number(r.get("min_obstacle_distance_m") or "")
        cls = r.get("outcome") if r["status"] == "ok" else f"error: {r['error'][:60]}"
        lines.append("| " + " | ".join([
            method(r), r[SUITE_FIELD], r["seed"], cls or "?",
            "-" if final is None else f"{final * 1e3:.1f}",
            "-" if frac is None else f"{100 * frac:.0f} %",
            "-" if clr is None else f"{clr * 1e3:.1f}",
            f"`{reproduce_command(r, suite_dir)}`"]) + " |")
    return "\n".join(lines)

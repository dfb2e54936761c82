"""What a sweep over a scenario suite says, per way of planning and per module count:
the reach-and-hold rates (pose and position only, with their 95 % Wilson intervals),
contact, time to goal, clearance, path length and planning time, and every failure with
its class and the command that reproduces it (docs/planning.md)."""

from __future__ import annotations

import json
import math
import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from emrm_drake.batch.sweep.grid import FILE_SEEDS, SUITE_FIELD
from emrm_drake.batch.sweep.table import cell_number, read_results
from emrm_drake.experiments.case_study import OUTCOMES
from emrm_drake.systems.planner import PlannerParams


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success share k / n (z = 1.96: 95 %). Unlike
    p +- z sqrt(p (1 - p) / n) it stays within [0, 1] and is not empty at k = 0 or k = n,
    which is where a suite of 30 runs often is. (0, 1) for n = 0: nothing is known."""
    if n <= 0:
        return 0.0, 1.0
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def share_cell(k: int, n: int) -> str:
    """`k/n (p %) [lo-hi %]`, the interval Wilson's at 95 %."""
    lo, hi = wilson_interval(k, n)
    p = f"{100 * k / n:.0f} %" if n else "- %"
    return f"{k}/{n} ({p}) [{100 * lo:.0f}-{100 * hi:.0f} %]"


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


def select_rows(rows: list[dict], only: dict[str, str]) -> list[dict]:
    """The rows whose varied `field` is `value` for every pair of `only` (a table of one
    information mode, say); the field then leaves the method's name, being one value."""
    out = []
    for r in rows:
        if all(r.get(f) == v for f, v in only.items()):
            out.append({**r, "_fields": [f for f in r["_fields"] if f not in only]})
    return out


def rates(rows: list[dict]) -> dict:
    """{method: {modules: {"runs", "held", "held_position", "interval", "collisions",
    "touches"}}}: the pose and position-only reach-and-hold counts, the pose share's 95 %
    Wilson interval and the runs with a collision or a touch step (what `emrm report`
    reads)."""
    out = defaultdict(dict)
    for (name, modules), group in _groups(rows).items():
        ok = [r for r in group if r["status"] == "ok"]
        held = sum(_held(r) for r in group)
        out[name][modules] = {
            "runs": len(group), "held": held,
            "held_position": sum(_held(r, orientation=False) for r in group),
            "interval": list(wilson_interval(held, len(group))),
            "collisions": sum(1 for r in ok if _steps(r, "collision_steps") > 0),
            "touches": sum(1 for r in ok if _steps(r, "touch_steps") > 0)}
    return dict(out)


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


def _held(row: dict, orientation: bool = True) -> bool:
    """Reached and held (docs/planning.md, section 2); the position-only criterion of a
    table written before it had its column is the one the run had then."""
    if row["status"] != "ok":
        return False
    if orientation:
        return row.get("outcome") == "reach-and-hold"
    value = row.get("reach_and_hold_position") or row.get("reach_and_hold")
    return value == "true"


def _steps(row: dict, name: str) -> float:
    return cell_number(row.get(name) or "") or 0


def planning_table(rows: list[dict]) -> str:
    """One row per (method, module count). The shares count over every run (one that
    errored is not held); the medians over the runs that finished."""
    groups = _groups(rows)
    head = ["method", "modules", "runs", "reach and hold (pose)", "reach and hold (position)",
            "touch-free / collision-free",
            "time to goal [s] median", "min clearance [mm] median",
            "path / straight median", "held: final angle error [deg] median / max",
            "planning [s] median", "failures by class"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for (name, modules), group in sorted(groups.items(),
                                         key=lambda kv: (_natural(kv[0][0]), kv[0][1] or 0)):
        ok = [r for r in group if r["status"] == "ok"]
        classes = Counter(r.get("outcome") or "?" for r in ok)
        held = sum(_held(r) for r in group)
        held_position = sum(_held(r, orientation=False) for r in group)
        no_touch = sum(1 for r in ok if not _steps(r, "touch_steps")
                       and not _steps(r, "collision_steps"))
        no_collision = sum(1 for r in ok if not _steps(r, "collision_steps"))
        # the classes in their order, then any this code does not know (an older table's)
        known = [c for c in OUTCOMES[1:] if classes.get(c)]
        other = sorted(c for c in classes if c not in OUTCOMES)
        failures = ", ".join(f"{c} {classes[c]}" for c in known + other)
        errors = len(group) - len(ok)
        if errors:
            failures = (failures + ", " if failures else "") + f"error {errors}"
        n = len(group)
        lines.append("| " + " | ".join([
            name, str(modules), str(n), share_cell(held, n), share_cell(held_position, n),
            f"{no_touch}/{n} / {no_collision}/{n}",
            _median([cell_number(r.get("time_to_goal_s") or "") for r in ok], fmt="{:.2f}"),
            _median([cell_number(r.get("min_obstacle_distance_m") or "") for r in ok], 1e3),
            _median([cell_number(r.get("path_length_ratio") or "") for r in ok], fmt="{:.2f}"),
            _median_max([cell_number(r.get("final_orientation_error_rad") or "") for r in ok
                         if r.get("outcome") == "reach-and-hold"], 180.0 / np.pi),
            _median([cell_number(r.get("planning_time_s") or "") for r in ok], fmt="{:.2f}"),
            failures or "-"]) + " |")
    return "\n".join(lines)


def planning_figure(rows: list[dict]):
    """Pose reach-and-hold share per module count, one bar per method with its 95 %
    Wilson interval as the error bar, the runs with a collision step written above."""
    from matplotlib.figure import Figure

    table = {name: {m: (c["held"] / c["runs"], c["interval"], c["collisions"])
                    for m, c in cells.items()} for name, cells in rates(rows).items()}
    names = sorted(table, key=_natural)
    modules = sorted({m for r in table.values() for m in r if m is not None})
    fig = Figure(figsize=(8.5, 4.2), constrained_layout=True)
    ax = fig.add_subplot()
    width = 0.8 / max(len(names), 1)
    missing = (np.nan, (np.nan, np.nan), 0)
    for k, name in enumerate(names):
        x = np.arange(len(modules)) + (k - (len(names) - 1) / 2) * width
        cells = [table[name].get(m, missing) for m in modules]
        share = np.array([100 * c[0] for c in cells])
        lo = np.array([100 * c[1][0] for c in cells])
        hi = np.array([100 * c[1][1] for c in cells])
        bars = ax.bar(x, share, width, label=name, yerr=[share - lo, hi - share], capsize=2,
                      error_kw={"elinewidth": 0.8, "ecolor": "0.25"})
        for bar, top, c in zip(bars, hi, cells):
            if c[2]:
                ax.annotate(f"{c[2]}x", (bar.get_x() + bar.get_width() / 2, top),
                            ha="center", va="bottom", fontsize=7, color="crimson")
    ax.set_xticks(np.arange(len(modules)), [f"{m} modules" for m in modules])
    ax.set_ylabel("reach and hold, pose [% of runs]")
    ax.set_ylim(0, 110)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Scenario suite (error bars: 95 % Wilson intervals; n x: n runs with a collision "
                 "step)", fontsize=10)
    fig.legend(fontsize=7, loc="outside lower center", ncols=2)
    return fig


def reproduce_command(row: dict, suite_dir: str, only: dict | None = None) -> str:
    """The `emrm simulate` of one run: the file, its seed (none where the run kept the
    file's own, `--seeds file`) and every varied field, those `only` selected included."""
    fields = {**{f: row[f] for f in row["_fields"] if f != SUITE_FIELD}, **(only or {})}
    seed = "" if row["seed"] == FILE_SEEDS else f" --seed {row['seed']}"
    sets = " ".join(f"--set {f}={v}" for f, v in fields.items())
    return f"emrm simulate {suite_dir}/{row[SUITE_FIELD]}.yaml{seed} {sets}".strip()


def suite_manifest(suite_dir, result_dirs) -> dict | None:
    """The `suite.json` of the suite the sweeps ran: the suite folder's own, else one kept
    beside the results or in their parent folder (the committed results keep theirs, as
    the suite itself is generated, not committed)."""
    for d in (suite_dir, *result_dirs, *(Path(d).parent for d in result_dirs)):
        path = Path(d) / "suite.json"
        if path.is_file():
            try:
                return json.loads(path.read_text())
            except (OSError, ValueError):
                return None
    return None


def failures_markdown(rows: list[dict], suite_dir: str, only: dict | None = None,
                      manifest: dict | None = None) -> str:
    """Every run that did not reach and hold the pose: its class, numbers and the command,
    after the `emrm suite` that writes the files the commands read (from `manifest`)."""
    from emrm_drake.experiments.suite import suite_command

    made_by = None if manifest is None else suite_command(manifest, suite_dir)
    intro = (f"The commands read the suite's files in `{suite_dir}`; "
             + (f"`{made_by}` writes them." if made_by else
                "make them first with the `emrm suite` command that made the suite."))
    lines = [intro, "",
             "| method | scenario | seed | class | final error [mm] | final angle error [deg] "
             "| in goal after entering | held [s] | min clearance [mm] | command |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (method(r), r[SUITE_FIELD], r["seed"])):
        if _held(r):
            continue
        final = cell_number(r.get("final_position_error_m") or "")
        angle = cell_number(r.get("final_orientation_error_rad") or "")
        frac = cell_number(r.get("in_goal_fraction_after_reaching") or "")
        held = cell_number(r.get("held_time_s") or "")
        clr = cell_number(r.get("min_obstacle_distance_m") or "")
        cls = r.get("outcome") if r["status"] == "ok" else f"error: {r['error'][:60]}"
        lines.append("| " + " | ".join([
            method(r), r[SUITE_FIELD], r["seed"], cls or "?",
            "-" if final is None else f"{final * 1e3:.1f}",
            "-" if angle is None else f"{math.degrees(angle):.1f}",
            "-" if frac is None else f"{100 * frac:.0f} %",
            "-" if held is None else f"{held:.2f}",
            "-" if clr is None else f"{clr * 1e3:.1f}",
            f"`{reproduce_command(r, suite_dir, only)}`"]) + " |")
    return "\n".join(lines)

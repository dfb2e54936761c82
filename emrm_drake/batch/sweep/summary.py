"""What a sweep says per group of varied values: `summary.md` and `summary.json` (means
and spreads over the seeds), the table of medians and the box plots (`emrm sweep-plot`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from emrm_drake.batch.sweep.grid import SweepError
from emrm_drake.batch.sweep.table import ResultsTable, cell_number, cell_sort_key, read_results
from emrm_drake.runtime.files import save_figure, shown, write_json, write_text
from emrm_drake.systems.controllers import controllers

DEG = 180.0 / math.pi
# (metric, label in summary.md, scale for the label's unit)
SUMMARY_METRICS = (
    ("reach_and_hold", "reach and hold", 1.0),
    ("reached_goal", "reached goal", 1.0),
    ("ends_in_goal", "ends in goal", 1.0),
    ("final_position_error_m", "final error [mm]", 1e3),
    ("final_orientation_error_rad", "final angle error [deg]", 180.0 / math.pi),
    ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
    ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
    ("steady_rms_error_extensions_m", "steady RMS error, extensions [mm]", 1e3),
    ("steady_rms_error_revolutes_rad", "steady RMS error, revolutes [deg]", DEG),
    ("control_tv_extensions_n_per_s", "control TV, extensions [N/s]", 1.0),
    ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0),
    ("hf_power_fraction", "HF power fraction", 1.0),
    ("touch_steps", "touch steps", 1.0),
    ("collision_steps", "collision steps", 1.0),
    ("wall_time_s", "wall time [s]", 1.0),
)
# fractions (of the runs, of the control's power): summary.md shows them as percentages
PERCENT_METRICS = ("reach_and_hold", "reached_goal", "ends_in_goal", "hf_power_fraction")


def group_stats(rows: list[dict], fields: list[str]) -> list[dict]:
    """Per group of varied values: runs, failures, mean and std of SUMMARY_METRICS."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[f] for f in fields), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple(cell_sort_key(v) for v in k)):
        members = groups[key]
        ok = [r for r in members if r["status"] == "ok"]
        stats = {}
        for name, _, _ in SUMMARY_METRICS:
            x = np.array([v for v in (cell_number(r.get(name) or "") for r in ok) if v is not None
                          and math.isfinite(v)])
            stats[name] = {"mean": float(x.mean()) if x.size else None,
                           "std": float(x.std(ddof=1)) if x.size > 1 else (0.0 if x.size else None),
                           "n": int(x.size)}
        out.append({"group": dict(zip(fields, key)), "runs": len(members),
                    "failed": len(members) - len(ok), "metrics": stats})
    return out


def summary_markdown(stats: list[dict], fields: list[str], title: str) -> str:
    head = [*fields, "runs", "failed"] + [label for _, label, _ in SUMMARY_METRICS]
    lines = [f"# {title}", "",
             "Mean +- sample standard deviation over the successful seeds of each group "
             "(results.csv holds every run).", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for g in stats:
        cells = [g["group"][f] for f in fields] + [str(g["runs"]), str(g["failed"])]
        for name, _, scale in SUMMARY_METRICS:
            m = g["metrics"][name]
            if m["mean"] is None:
                cells.append("-")
            elif name in PERCENT_METRICS:
                mean, std = (round(m[k] * 100, 1) for k in ("mean", "std"))  # 0.1 % apart
                cells.append(f"{mean:.3g} +- {std:.2g} %")
            else:
                cells.append(f"{m['mean'] * scale:.4g} +- {m['std'] * scale:.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, table: ResultsTable) -> Path:
    stats = group_stats(table.rows, table.fields)
    write_json(out / "summary.json", {"fields": table.fields, "groups": stats})
    return write_text(out / "summary.md", summary_markdown(
        stats, table.fields, f"Sweep over {', '.join(table.fields) or 'seeds'}"))


def _label(field, value) -> str:
    """A controller's label (`emrm sweep --vary controller=...`), else the value."""
    c = controllers().get(value) if field == "controller" else None
    return c.label if c is not None else str(value)


def box_plots(results_csv: str | Path, png: str | Path, *, x: str, hue: str | None = None,
              metrics=(("final_position_error_m", "final position error [mm]", 1e3),
                       ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
                       ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
                       ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0)),
              log_metrics=("rms_error_extensions_m", "rms_error_revolutes_rad",
                           "control_tv_revolutes_nm_per_s")) -> Path:
    """One panel per metric: a box per value of `x`, side by side per value of `hue`."""
    fields, rows = read_results(results_csv)
    ok = [r for r in rows if r["status"] == "ok"]
    for name in (x, hue):
        if name is not None and name not in fields:
            raise SweepError(f"box plots: {name!r} is not a varied field of {shown(results_csv)} "
                             f"({', '.join(fields)})")
    xs = sorted({r[x] for r in rows}, key=cell_sort_key)
    hues = sorted({r[hue] for r in rows}, key=cell_sort_key) if hue else [None]
    from matplotlib import rcParams
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(metrics), 3.8))
    axes = fig.subplots(1, len(metrics))
    axes = np.atleast_1d(axes)
    width = 0.8 / len(hues)
    cycle = rcParams["axes.prop_cycle"].by_key()["color"]

    def color(field, value, k):  # a controller's own colour, else the cycle's
        if field == "controller" and value in controllers():
            return controllers()[value].color
        return cycle[k % len(cycle)]

    for ax, (name, label, scale) in zip(axes, metrics):
        for h, hv in enumerate(hues):
            data, pos = [], []
            for i, xv in enumerate(xs):
                vals = [cell_number(r[name]) for r in ok if r[x] == xv and (hue is None or r[hue] == hv)]
                data.append([v * scale for v in vals if v is not None])
                pos.append(i + (h - (len(hues) - 1) / 2) * width)
            bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                            manage_ticks=False)
            for i, patch in enumerate(bp["boxes"]):
                patch.set_facecolor(color(hue, hv, h) if hue else color(x, xs[i], 0))
                patch.set_alpha(0.6)
            if hue:
                ax.plot([], [], "s", color=color(hue, hv, h),
                        label=f"{hue.split('.')[-1]} = {_label(hue, hv)}")
        ax.set_xticks(range(len(xs)), [_label(x, v) for v in xs], rotation=20)
        ax.set_xlabel(x)
        ax.set_ylabel(label)
        if name in log_metrics:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if hue:
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, png)


def medians_markdown(results_csv: str | Path, *, x: str, hue: str | None = None) -> str:
    """Per (x, hue) group: medians (with min and max) of final error, RMS joint error and
    chattering TV over the successful seeds, and counts of goal and contact outcomes."""
    fields, rows = read_results(results_csv)
    for name in (x, hue):
        if name is not None and name not in fields:
            raise SweepError(f"{name!r} is not a varied field of {shown(results_csv)} "
                             f"({', '.join(fields)})")
    keys = sorted({(r[x], r[hue] if hue else "") for r in rows},
                  key=lambda k: (cell_sort_key(k[0]), cell_sort_key(k[1])))
    head = [x] + ([hue] if hue else []) + [
        "runs ok", "reach and hold", "reached goal", "ends in goal",
        "final error [mm] median [min, max]",
        "RMS error, extensions [mm] median [min, max]",
        "RMS error, revolutes [deg] median [min, max]",
        "control TV, extensions [N/s] median [min, max]",
        "control TV, revolutes [N m/s] median [min, max]", "runs with contact"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]

    def spread(vals, scale, fmt):
        v = np.array(vals) * scale
        return (f"{fmt.format(np.median(v))} [{fmt.format(v.min())}, {fmt.format(v.max())}]"
                if v.size else "-")

    for kx, kh in keys:
        group = [r for r in rows if r[x] == kx and (not hue or r[hue] == kh)]
        ok = [r for r in group if r["status"] == "ok"]

        def col(name):
            return [v for v in (cell_number(r.get(name) or "") for r in ok) if v is not None]

        def count(name):  # "-" for a column this table does not have
            vals = col(name)
            return str(sum(1 for v in vals if v > 0)) if vals else "-"

        def contact():  # a touch or a collision step (an older table has collisions only)
            if not (col("touch_steps") or col("collision_steps")):
                return "-"
            return str(sum(1 for r in ok if any((cell_number(r.get(k) or "") or 0) > 0
                                                for k in ("touch_steps", "collision_steps"))))

        cells = [kx] + ([kh] if hue else []) + [
            f"{len(ok)}/{len(group)}", count("reach_and_hold"), count("reached_goal"),
            count("ends_in_goal"),
            spread(col("final_position_error_m"), 1e3, "{:.1f}"),
            spread(col("rms_error_extensions_m"), 1e3, "{:.3g}"),
            spread(col("rms_error_revolutes_rad"), DEG, "{:.3g}"),
            spread(col("control_tv_extensions_n_per_s"), 1.0, "{:.0f}"),
            spread(col("control_tv_revolutes_nm_per_s"), 1.0, "{:.0f}"),
            contact()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


"""Seed-paired comparisons of the arms of one or more sweeps (`emrm sweep-paired`):
per pair of arms, how often one is lower, the median ratio and the Wilcoxon p.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from emrm_drake.batch.sweep.grid import SweepError
from emrm_drake.batch.sweep.summary import DEG
from emrm_drake.batch.sweep.table import cell_number, cell_sort_key, read_results

# Metrics of a paired comparison: (column, label, scale to the label's unit)
PAIRED_METRICS = (
    ("final_position_error_m", "final error [mm]", 1e3),
    ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
    ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
    ("control_tv_extensions_n_per_s", "control TV, extensions [N/s]", 1.0),
    ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0),
)


def paired_comparison(a: list[float], b: list[float]) -> dict:
    """Seed-paired a against b: how often a is lower, the medians of the per-seed ratios
    a / b and differences a - b, and the two-sided Wilcoxon signed-rank p (scipy's
    defaults; nan when every difference is zero)."""
    from scipy.stats import wilcoxon

    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(b != 0, a / b, np.nan)
    p = float(wilcoxon(a, b).pvalue) if np.any(d != 0) else float("nan")
    return {"pairs": int(a.size), "a_lower": int(np.sum(d < 0)), "a_higher": int(np.sum(d > 0)),
            "median_ratio": float(np.nanmedian(ratio)) if np.any(np.isfinite(ratio)) else float("nan"),
            "median_difference": float(np.median(d)), "p": p}


def paired_markdown(dirs, *, x: str = "controller", by: str | None = "uncertainty",
                    reference: list[str] | None = None, seeds=None, only_arms=None,
                    metrics=PAIRED_METRICS) -> str:
    """Arms = (sweep directory, value of `x`); every pair of arms (or every arm against
    the `reference` labels) compared seed by seed within each value of `by`, on the seeds
    both ran successfully (and, given `seeds`, only those; given `only_arms`, only those
    arms). Labels are "DIRNAME:VALUE"."""
    only = None if seeds is None else {str(int(v)) for v in seeds}
    arms: dict[str, dict[tuple[str, str], dict]] = {}
    for d in dirs:
        d = Path(d)
        fields, rows = read_results(d / "results.csv")
        for name in (x, by):
            if name is not None and name not in fields:
                raise SweepError(f"{d}: {name!r} is not a varied field ({', '.join(fields)})")
        for r in rows:
            if r["status"] == "ok" and (only is None or r["seed"] in only):
                arms.setdefault(f"{d.name}:{r[x]}", {})[(r[by] if by else "", r["seed"])] = r
    for keep in only_arms or []:
        if keep not in arms:
            raise SweepError(f"--arm {keep}: not an arm (arms: {', '.join(arms)})")
    if only_arms:
        arms = {k: v for k, v in arms.items() if k in only_arms}
    labels = list(arms)
    for ref in reference or []:
        if ref not in arms:
            raise SweepError(f"--reference {ref}: not an arm (arms: {', '.join(labels)})")
    pairs = [(a, b) for i, a in enumerate(labels) for b in labels[i + 1:]
             if not reference or (b in reference and a not in reference)
             or (a in reference and b not in reference)]
    pairs = [(b, a) if reference and a in reference else (a, b) for a, b in pairs]
    levels = sorted({k[0] for arm in arms.values() for k in arm}, key=cell_sort_key)
    head = ["a", "b"] + ([by] if by else []) + ["seeds"] + [
        f"{label}: a lower, ratio a/b, p" for _, label, _ in metrics]
    lines = ["Seed-paired: 'a lower' counts the seeds on which a's value is below b's; "
             "ratio = median of the per-seed a/b; p = two-sided Wilcoxon signed-rank "
             "(scipy.stats.wilcoxon, default settings).", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for a, b in pairs:
        for level in levels:
            common = sorted({s for (lv, s) in arms[a] if lv == level}
                            & {s for (lv, s) in arms[b] if lv == level}, key=cell_sort_key)
            if not common:
                continue
            cells = [a, b] + ([level] if by else []) + [str(len(common))]
            for name, _, _ in metrics:
                va = [cell_number(arms[a][level, s].get(name) or "") for s in common]
                vb = [cell_number(arms[b][level, s].get(name) or "") for s in common]
                keep = [(u, v) for u, v in zip(va, vb) if u is not None and v is not None]
                if not keep:
                    cells.append("-")
                    continue
                c = paired_comparison(*zip(*keep))
                cells.append(f"{c['a_lower']}/{c['pairs']}, {c['median_ratio']:.3g}, "
                             f"{c['p']:.2g}")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


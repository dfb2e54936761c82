"""Tracking and chattering metrics: the one module every experiment uses.

All functions take uniformly sampled logs: t (N,) in s, q and q_d (N, n) in joint units
(rad for revolute, m for prismatic joints), u (N, n) in N m or N. Every metric is reported
per joint (`<key>_per_joint`, each entry in its joint's unit: `joint_units` names it).

The joint errors are reported as scalars per kind of joint only, so that each number has
one unit: `rms_error_extensions_m` and `rms_error_revolutes_rad` (the RMS over the joints
of that kind of their RMS errors), `max_error_extensions_m` and `max_error_revolutes_rad`,
`steady_rms_error_extensions_m` and `steady_rms_error_revolutes_rad`. A kind the arm has
no joint of gets None (null in metrics.json, an empty cell in a sweep's table). The other
totals (`iae`, `control_effort`, `chattering_tv_per_s`, `du_sign_changes_per_s`) add
joint-unit quantities, so they mix rad and m (N m and N) on arms with prismatic joints and
are for ranking only; `by_joint_kind` splits them.

Chattering is measured three ways, because each alone can be gamed:

* total variation of u per second, sum |u_k+1 - u_k| / duration;
* high-frequency power fraction of u: the share of the Welch PSD (mean removed) above
  `cutoff_hz`. Default cutoff: 10 x the reference frequency (a reference's own harmonics
  stay below it), and never above Nyquist / 5 (so the band above it is resolved);
* sign changes of du per second (how often u reverses direction).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import welch

# metrics with a total and a per-joint list (`<key>`, `<key>_per_joint`)
METRIC_KEYS = ("iae", "control_effort", "chattering_tv_per_s", "hf_power_fraction",
               "du_sign_changes_per_s")
# the joint errors: per-joint lists, and one scalar per kind of joint (module doc)
ERROR_KEYS = ("rms_joint_error", "max_joint_error", "steady_rms_joint_error")
# (scalar key, per-joint metric, how the joints combine, prismatic)
ERROR_KIND_KEYS = (
    ("rms_error_extensions_m", "rms_joint_error", "rms", True),
    ("rms_error_revolutes_rad", "rms_joint_error", "rms", False),
    ("max_error_extensions_m", "max_joint_error", "max", True),
    ("max_error_revolutes_rad", "max_joint_error", "max", False),
    ("steady_rms_error_extensions_m", "steady_rms_joint_error", "rms", True),
    ("steady_rms_error_revolutes_rad", "steady_rms_joint_error", "rms", False),
)


def by_joint_kind(row: dict, key: str, how: str, prismatic: bool) -> float | None:
    """A run's `key` over its extensions (prismatic) or its revolutes alone, so that one
    number has one unit: the RMS ("rms"), the max ("max") or the sum ("sum") of
    `key_per_joint`; None when the arm has no joint of that kind. `row` is a metrics dict
    with "prismatic_joints"."""
    values = [v for v, p in zip(row.get(f"{key}_per_joint", []),
                                row.get("prismatic_joints", [])) if p == prismatic]
    if not values:
        return None
    if how == "rms":
        return float(np.sqrt(np.mean(np.square(values))))
    return float(np.max(values)) if how == "max" else float(np.sum(values))


def steady_error_text(row: dict) -> str:
    """'steady RMS joint error 1.23 mm (extensions), 0.45 deg (revolutes)'."""
    parts = []
    for prismatic, unit, scale, kind in ((True, "mm", 1e3, "extensions"),
                                         (False, "deg", np.degrees(1.0), "revolutes")):
        v = row.get("steady_rms_error_extensions_m" if prismatic
                    else "steady_rms_error_revolutes_rad")
        if v is not None:
            parts.append(f"{v * scale:.3g} {unit} ({kind})")
    return "steady RMS joint error " + ", ".join(parts)


def _check_logs(t, q, q_d, u):
    t = np.asarray(t, dtype=float)
    q, q_d, u = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, q_d, u))
    if t.ndim != 1 or t.size < 8:
        raise ValueError(f"t must be 1-D with at least 8 samples (got shape {t.shape})")
    for name, a in (("q", q), ("q_d", q_d), ("u", u)):
        if a.shape[0] != t.size:
            raise ValueError(f"{name} must have one row per sample of t ({t.size}); "
                             f"got {a.shape[0]}")
    if q.shape != q_d.shape:
        raise ValueError(f"q and q_d must have the same shape (got {q.shape}, {q_d.shape})")
    dt = np.diff(t)
    if np.any(dt <= 0) or np.ptp(dt) > 1e-6 * dt.mean() + 1e-12:
        raise ValueError("t must be uniformly spaced and increasing")
    return t, q, q_d, u, float(dt.mean())


def default_cutoff_hz(reference_frequency_hz: float, sample_period: float) -> float:
    """10 x the reference frequency, capped at Nyquist / 5."""
    if not reference_frequency_hz > 0.0:
        raise ValueError(f"reference_frequency_hz must be > 0 (got {reference_frequency_hz})")
    return min(10.0 * reference_frequency_hz, 0.1 / sample_period)


def hf_power_fraction(u, sample_period: float, cutoff_hz: float):
    """Per-column share of Welch PSD power above cutoff_hz, and the pooled total."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    fs = 1.0 / sample_period
    if not 0.0 < cutoff_hz < fs / 2:
        raise ValueError(f"cutoff_hz must be in (0, {fs / 2:g}) Hz, below Nyquist "
                         f"(got {cutoff_hz})")
    nperseg = min(u.shape[0], max(256, int(round(8.0 * fs / cutoff_hz))))
    f, p = welch(u - u.mean(axis=0), fs=fs, nperseg=nperseg, axis=0, detrend=False)
    high = p[f > cutoff_hz].sum(axis=0)
    total = p.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_joint = np.where(total > 0.0, high / total, 0.0)
    pooled = float(high.sum() / total.sum()) if total.sum() > 0.0 else 0.0
    return per_joint, pooled


def tracking_metrics(t, q, q_d, u, reference_frequency_hz: float,
                     cutoff_hz: float | None = None, steady_fraction: float = 1.0 / 3.0, *,
                     prismatic) -> dict:
    """Every metric of the module, per joint (`<key>_per_joint`), in total (`<key>`) or, for
    the joint errors, per kind of joint (module doc). `prismatic` (n,): which joints are
    extensions (m), the others being revolutes (rad)."""
    t, q, q_d, u, h = _check_logs(t, q, q_d, u)
    prismatic = [bool(p) for p in prismatic]
    if len(prismatic) != q.shape[1]:
        raise ValueError(f"prismatic must name the kind of each of the {q.shape[1]} joints "
                         f"(got {len(prismatic)})")
    if not 0.0 < steady_fraction <= 1.0:
        raise ValueError(f"steady_fraction must be in (0, 1] (got {steady_fraction})")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(u))):
        raise ValueError("logs contain NaN or inf")
    cutoff = default_cutoff_hz(reference_frequency_hz, h) if cutoff_hz is None else cutoff_hz
    e = q_d - q
    duration = t[-1] - t[0] + h  # each sample stands for one period
    tail = e[int(round((1.0 - steady_fraction) * e.shape[0])):]
    du = np.diff(u, axis=0)
    sign_du = np.sign(du)
    flips = []
    for j in range(u.shape[1]):  # ignore exact zeros (held or saturated samples)
        nz = sign_du[:, j][sign_du[:, j] != 0.0]
        flips.append(np.count_nonzero(nz[1:] != nz[:-1]))
    hf_joint, hf_total = hf_power_fraction(u, h, cutoff)
    per = {
        "rms_joint_error": np.sqrt(np.mean(e ** 2, axis=0)),
        "max_joint_error": np.max(np.abs(e), axis=0),
        "steady_rms_joint_error": np.sqrt(np.mean(tail ** 2, axis=0)),
        "iae": np.sum(np.abs(e), axis=0) * h,
        "control_effort": np.sum(u ** 2, axis=0) * h,
        "chattering_tv_per_s": np.sum(np.abs(du), axis=0) / duration,
        "hf_power_fraction": hf_joint,
        "du_sign_changes_per_s": np.array(flips, dtype=float) / duration,
    }
    total = {
        "iae": float(per["iae"].sum()),
        "control_effort": float(per["control_effort"].sum()),
        "chattering_tv_per_s": float(per["chattering_tv_per_s"].sum()),
        "hf_power_fraction": hf_total,
        "du_sign_changes_per_s": float(per["du_sign_changes_per_s"].sum()),
    }
    out = {"prismatic_joints": prismatic,
           "joint_units": ["m" if p else "rad" for p in prismatic]}
    for key in ERROR_KEYS:
        out[f"{key}_per_joint"] = [float(x) for x in per[key]]
    for name, key, how, kind in ERROR_KIND_KEYS:
        out[name] = by_joint_kind(out, key, how, kind)
    for key in METRIC_KEYS:
        out[key] = total[key]
        out[f"{key}_per_joint"] = [float(x) for x in per[key]]
    out["duration_s"] = float(duration)
    out["sample_period_s"] = h
    out["hf_cutoff_hz"] = float(cutoff)
    out["steady_fraction"] = float(steady_fraction)
    return out

"""Velocity manipulability of the arm (dissertation eq. 24-30), vectorised over configurations.

Choices where the dissertation is silent or wrong
-----------------------------------------
- Jacobian: the tip-point Jacobian (rows [omega; v_tip], world frame, as Drake's
  CalcJacobianSpatialVelocity at `ee_tip`). The dissertation's eq. 15 spatial Jacobian measures v
  at the world origin, which makes the "translational ellipsoid" depend on where the base
  is bolted; the tip's velocity is what a task sees. Rank and rotational rows are the same.
- Scaling (eq. 24-25): J~ = J R with R = diag(maximum joint rates) from the spec, so the
  ellipsoid is the image of the unit ball of normalised joint rates, |theta~| <= 1.
- Ellipsoids (eq. 26-29): the translational ellipsoid is {J~_v u : |u| <= 1}, i.e. the
  tip velocities reachable with any angular velocity (the projection of the 6-D
  ellipsoid), with semi-axes = singular values of J~_v (3 x n) and principal axes = its
  left singular vectors; the rotational one likewise from J~_omega. Written as the
  dissertation writes eq. 28-29, v' (J~_v J~_v')^-1 v <= 1; `quadratic_form_diagonal` gives that
  form's diagonal in world axes (the dissertation prints diagonal forms, "approximate").
- Condition number: kappa = sigma_max / sigma_min of the full 6 x n J~ (>= 1; mixes m/s
  and rad/s, as the dissertation's does), and its inverse 1/kappa in (0, 1]. The dissertation's eq. 30
  prints 1.5e-5 for "sigma_1 / sigma_6", which cannot be a condition number (>= 1);
  `dissertation_eq30_candidates` evaluates the quantities it could be (docs/analysis.md).
- Yoshikawa's measure: w = sqrt(det(J~ J~')) = the product of the six singular values.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RollPitchYaw

from emrm_drake.arm.spec import as_chain
from emrm_drake.mechanics.kinematics import forward_kinematics, tip_point_jacobian
from emrm_drake.mechanics.lie import so3_log

# The case study's goal pose (dissertation ch. VII; models/scenarios/case_study.yaml holds the same,
# tests/test_manipulability.py checks), rpy read as Drake's RollPitchYaw.
GOAL_POSITION = (0.040, 0.050, 0.450)  # m
GOAL_RPY = (0.2, 0.4, 0.25)  # rad
# The dissertation's "given condition" of eq. 28-30 (printed as theta_max): pi/8, pi/8, pi/6, ...
# theta_1 and theta_4 are extensions, for which pi/8 (m) lies far outside the 0..30 mm
# stroke: they are read as 0 (the nominal length) and the sensitivity is reported.
DISSERTATION_CONDITION = (0.0, math.pi / 8, math.pi / 6, 0.0, math.pi / 8, math.pi / 6, math.pi / 8)


def rate_scaling(spec) -> np.ndarray:
    """R = diag(maximum joint rates) as a vector (eq. 24)."""
    return as_chain(spec).velocity_limits


def scaled_jacobian(spec, q) -> np.ndarray:
    """J~ = J R (..., 6, n), rows [omega (rad/s); v_tip (m/s)] per unit normalised rate."""
    return tip_point_jacobian(spec, q) * rate_scaling(spec)


def _svd(J):
    U, s, _ = np.linalg.svd(J, full_matrices=False)
    return U, s


def velocity_ellipsoids(spec, q) -> dict:
    """Translational (m/s) and rotational (rad/s) velocity ellipsoids at q (..., n).

    Returns semi-axis lengths (..., 3), descending, and principal axes (..., 3, 3) as
    columns, for "translational" and "rotational"; plus `quadratic_form_diagonal` of each.
    """
    Js = scaled_jacobian(spec, q)
    out = {}
    for name, rows in (("rotational", slice(0, 3)), ("translational", slice(3, 6))):
        J = Js[..., rows, :]
        U, s = _svd(J)
        A = J @ np.swapaxes(J, -1, -2)
        with np.errstate(divide="ignore", invalid="ignore"):
            diag = np.diagonal(np.linalg.pinv(A, hermitian=True), axis1=-2, axis2=-1)
        out[name] = {"semi_axes": s, "axes": U, "quadratic_form_diagonal": diag}
    return out


def measures(spec, q) -> dict:
    """Singular values of J~ (..., 6), kappa, 1/kappa and Yoshikawa's w, per configuration."""
    s = np.linalg.svd(scaled_jacobian(spec, q), compute_uv=False)
    smin, smax = s[..., -1], s[..., 0]
    with np.errstate(divide="ignore"):
        kappa = np.where(smin > 0, smax / smin, np.inf)
    return {"singular_values": s, "condition_number": kappa,
            "inverse_condition_number": smin / smax, "yoshikawa": np.prod(s, axis=-1)}


def dissertation_eq30_candidates(spec, q) -> dict:
    """Quantities the dissertation's 'condition number = 1.5e-5' could be, at one q.

    The dissertation's eq. 28 coefficients (1e-5 .. 1e-3) imply velocities in mm/s; with
    translational rows in mm/s and rotational rows in rad/s the candidates are 1/kappa and
    1/kappa of J~ J~' (= (sigma_6 / sigma_1)^2), and Yoshikawa's w, in both unit systems.
    """
    J = scaled_jacobian(spec, np.asarray(q, dtype=float))
    out = {}
    for units, scale in (("m", 1.0), ("mm", 1e3)):
        Ju = J.copy()
        Ju[3:] *= scale
        s = np.linalg.svd(Ju, compute_uv=False)
        out[f"inverse_condition_number_{units}"] = float(s[-1] / s[0])
        out[f"inverse_condition_number_JJt_{units}"] = float((s[-1] / s[0]) ** 2)
        out[f"condition_number_{units}"] = float(s[0] / s[-1])
        out[f"yoshikawa_{units}"] = float(np.prod(s))
    return out


# --------------------------------------------------------------------------- goal pose


def rpy_matrix(rpy) -> np.ndarray:
    """The rotation matrix of Drake's RollPitchYaw(r, p, y): Rz(y) Ry(p) Rx(r)."""
    return RollPitchYaw(*rpy).ToRotationMatrix().matrix()


def solve_pose(spec, position, rpy, q0=None, length_scale: float | None = None):
    """One inverse-kinematics solution inside the joint limits for a tip pose (bounded
    least squares on [position error / L; rotation vector error]); returns (q, residual)
    with residual = (position error m, rotation error rad). The arm is redundant: this is
    the solution nearest q0 that the solver finds, not the only one."""
    from scipy.optimize import least_squares

    chain = as_chain(spec)
    target_p = np.asarray(position, dtype=float)
    target_R = rpy_matrix(rpy)
    L = length_scale or float(np.linalg.norm(chain.tip_world))
    lo, hi = chain.lower_limits, chain.upper_limits
    q0 = np.clip(np.zeros(chain.num_dof) if q0 is None else np.asarray(q0, float), lo, hi)

    def residual(q):
        g = forward_kinematics(chain, q)
        return np.concatenate([(g[:3, 3] - target_p) / L, so3_log(target_R.T @ g[:3, :3])])

    sol = least_squares(residual, q0, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    g = forward_kinematics(chain, sol.x)
    return sol.x, (float(np.linalg.norm(g[:3, 3] - target_p)),
                   float(np.linalg.norm(so3_log(target_R.T @ g[:3, :3]))))


# --------------------------------------------------------------------------- maps


MAP_MEASURES = {
    "inverse_condition_number": ("1 / kappa of J~ (-)", lambda m, e: m["inverse_condition_number"]),
    "yoshikawa": ("Yoshikawa w = sqrt(det J~J~') (mixed m/s, rad/s)", lambda m, e: m["yoshikawa"]),
    "translational_min_semi_axis": ("smallest translational semi-axis (mm/s)",
                                    lambda m, e: e["translational"]["semi_axes"][..., -1] * 1e3),
    "rotational_min_semi_axis": ("smallest rotational semi-axis (rad/s)",
                                 lambda m, e: e["rotational"]["semi_axes"][..., -1]),
}


def workspace_map(spec, samples: int = 40_000, bins: int = 40, seed: int = 0,
                  chunk: int = 20_000) -> dict:
    """Best value of each measure over the configurations that put the tip in each (r, z)
    bin (r = distance from the z axis): for a redundant arm the best is what a planner can
    choose there. Returns the bin edges (m) and, per measure, a (bins, bins) array (NaN =
    no sample)."""
    from emrm_drake.analysis.tip_sampling import sample_joints_T, tip_positions_T

    chain = as_chain(spec)
    rng = np.random.default_rng(seed)
    tips, vals = [], {k: [] for k in MAP_MEASURES}
    done = 0
    while done < samples:
        m = min(chunk, samples - done)
        qT = sample_joints_T(chain, rng, m)
        q = qT.T
        tips.append(tip_positions_T(chain, qT).T)
        me, el = measures(chain, q), velocity_ellipsoids(chain, q)
        for k, (_, f) in MAP_MEASURES.items():
            vals[k].append(f(me, el))
        done += m
    p = np.concatenate(tips)
    r, z = np.hypot(p[:, 0], p[:, 1]), p[:, 2]
    r_edges = np.linspace(0.0, r.max() * 1.0001, bins + 1)
    z_edges = np.linspace(z.min(), z.max() * 1.0001 if z.max() > 0 else z.max() + 1e-6, bins + 1)
    ir = np.clip(np.searchsorted(r_edges, r, side="right") - 1, 0, bins - 1)
    iz = np.clip(np.searchsorted(z_edges, z, side="right") - 1, 0, bins - 1)
    flat = ir * bins + iz
    out = {"r_edges_m": r_edges, "z_edges_m": z_edges, "maps": {}, "samples": int(done)}
    for k in MAP_MEASURES:
        v = np.concatenate(vals[k])
        best = np.full(bins * bins, -np.inf)
        np.maximum.at(best, flat, v)
        best[~np.isfinite(best)] = np.nan
        out["maps"][k] = best.reshape(bins, bins)
        out.setdefault("overall", {})[k] = {"min": float(np.min(v)), "median": float(np.median(v)),
                                            "max": float(np.max(v))}
    return out


def plot_workspace_map(wmap, goal_tip=None, title=None):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.6 * len(MAP_MEASURES), 4.4))
    axs = fig.subplots(1, len(MAP_MEASURES))
    re, ze = wmap["r_edges_m"] * 1e3, wmap["z_edges_m"] * 1e3
    for ax, (k, (label, _)) in zip(axs, MAP_MEASURES.items()):
        im = ax.pcolormesh(re, ze, wmap["maps"][k].T, shading="flat", cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.85, label=label)
        if goal_tip is not None:
            ax.plot(np.hypot(goal_tip[0], goal_tip[1]) * 1e3, goal_tip[2] * 1e3, "r*", ms=12,
                    label="case-study goal")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_xlabel("r = sqrt(x^2 + y^2) (mm)")
        ax.set_ylabel("z (mm)")
        ax.set_title(k.replace("_", " "), fontsize=10)
    fig.suptitle(title or "Best manipulability over the configurations reaching each (r, z)")
    fig.tight_layout()
    return fig

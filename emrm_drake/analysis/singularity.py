"""Kinematic singularities (dissertation eq. 23, Table 2): rank(J) < 6, checked numerically.

`is_singular` tests sigma_6 / sigma_1 < `SINGULAR_TOL` on `normalized_jacobian` (the
tip-point Jacobian with its translational rows divided by the straight length);
`check_table2` evaluates the dissertation's Table 2 rows and `search` looks for singular
configurations. The tolerance and our reading of the OCR-damaged Table 2:
docs/analysis.md, "3. Singularities".
"""

from __future__ import annotations

import math

import numpy as np

from emrm_drake.mechanics.kinematics import tip_point_jacobian
from emrm_drake.arm.spec import ArmSpec, as_chain

SINGULAR_TOL = 1e-8
PI = math.pi

DISSERTATION_JOINT_ORDER = ("module1_extension", "module1_rotation", "module1_bend",
                    "module2_extension", "module2_rotation", "module2_bend",
                    "end_effector_rotation")


def normalized_jacobian(spec, q) -> np.ndarray:
    chain = as_chain(spec)
    L = float(np.linalg.norm(chain.tip_world))
    J = tip_point_jacobian(chain, q).copy()
    J[..., 3:, :] /= L
    return J


def singular_ratio(spec, q) -> np.ndarray:
    """sigma_6 / sigma_1 of the normalised Jacobian, (...)."""
    s = np.linalg.svd(normalized_jacobian(spec, q), compute_uv=False)
    return s[..., 5] / s[..., 0]


def is_singular(spec, q, tol: float = SINGULAR_TOL) -> np.ndarray:
    """rank(J) < 6 (eq. 23), with the tolerance of docs/analysis.md, section 3."""
    return singular_ratio(spec, q) < tol


# --------------------------------------------------------------------------- Table 2

# Conditions per joint index of the dissertation's Table 2 (1-based):
# ("eq", values) | ("eq_fn", name) | ("ne", values).
_Q4 = (PI / 4, -PI / 4, 3 * PI / 4, -3 * PI / 4)  # (2n +- 1) pi / 4
TABLE2 = {
    1: {2: ("eq", _Q4), 3: ("eq", (0.0,)), 6: ("eq", (PI / 2, -PI / 2))},
    2: {2: ("eq", _Q4), 3: ("eq", (0.0,)), 5: ("eq", (-PI / 4, 3 * PI / 4))},
    3: {2: ("eq", _Q4), 3: ("eq", (0.0,)), 5: ("ne", (PI / 2, -PI / 2)), 6: ("eq_fn", "row3")},
    4: {2: ("eq", _Q4), 3: ("eq", (PI,)), 5: ("eq", (PI,)), 6: ("eq", (PI,))},
    5: {2: ("eq", _Q4), 3: ("eq", (PI,)), 5: ("eq_fn", "row5_t5"), 6: ("eq_fn", "row5_t6")},
    6: {2: ("ne", (0.0, PI / 2, PI, -PI / 2)), 3: ("eq", (PI,)), 5: ("eq", (PI,))},
    7: {2: ("eq", (PI,)), 3: ("eq", (0.0,)), 5: ("eq", (PI,)), 6: ("eq_fn", "row7")},
    8: {2: ("eq", (PI,)), 3: ("eq", (PI,))},
    9: {2: ("eq", (0.0, PI)), 3: ("eq", (PI,)), 5: ("eq", (PI,))},
    10: {2: ("eq", (0.0, PI)), 3: ("ne", (0.0, PI / 2, PI, -PI / 2)), 5: ("eq", (PI,)),
         6: ("eq", (PI,))},
    11: {2: ("eq", (0.0,)), 3: ("eq", (PI / 2, -PI / 2)), 5: ("ne", (0.0, PI / 2, PI, -PI / 2)),
         6: ("ne", (0.0, PI))},
    12: {2: ("eq", (0.0,)), 3: ("eq", (PI / 2, -PI / 2)), 5: ("eq", (0.0, PI)),
         6: ("ne", (0.0, PI))},
}

TABLE2_TEXT = {
    1: "t2=(2n+-1)pi/4, t3=2n pi, t6=(2n+-1)pi/2",
    2: "t2=(2n+-1)pi/4, t3=2n pi, t5=(4n-1)pi/4",
    3: "t2=(2n+-1)pi/4, t3=2n pi, t5!=(2n-1)pi/2, t6=L6/(3B)",
    4: "t2=(2n+-1)pi/4, t3=(2n-1)pi, t5=(2n-1)pi, t6=(2n-1)pi",
    5: "t2=(2n+-1)pi/4, t3=(2n-1)pi, t5=atan[B/(A+B)], t6=acos[-2B L6/(A^2+AB+2B^2)]",
    6: "t2!=n pi/2, t3=(2n-1)pi, t5=(2n-1)pi",
    7: "t2=(2n-1)pi, t3=2n pi, t5=(2n-1)pi, t6=acos[L6/(c3A-c3-B)]",
    8: "t2=(2n-1)pi, t3=(2n-1)pi",
    9: "t2=n pi, t3=(2n-1)pi, t5=(2n-1)pi",
    10: "t2=n pi, t3!=n pi/2, t5=(2n-1)pi, t6=(2n-1)pi",
    11: "t2=2n pi, t3=(2n+1)pi/2, t5!=n pi/2, t6!=n pi",
    12: "t2=2n pi, t3=(2n-1)pi/2, t5=n pi, t6!=n pi",
}


def _lengths(spec: ArmSpec, q: np.ndarray):
    m1, m2 = spec.module_specs[0], spec.module_specs[1]
    A = m1.length + q[..., 0]
    B = m2.length + q[..., 3]
    L6 = spec.end_effector.length
    return A, B, L6


def _formula(name: str, spec, q) -> np.ndarray:
    A, B, L6 = _lengths(spec, q)
    with np.errstate(invalid="ignore", divide="ignore"):
        if name == "row3":
            return L6 / (3 * B)
        if name == "row5_t5":
            return np.arctan(B / (A + B))
        if name == "row5_t6":
            return np.arccos(-2 * B * L6 / (A * A + A * B + 2 * B * B))
        if name == "row7":
            return np.arccos(L6 / (np.cos(q[..., 2]) * (A - B)))
    raise KeyError(name)


def _check_dissertation_arm(spec):
    names = tuple(j.name for j in as_chain(spec).joints)
    if names != DISSERTATION_JOINT_ORDER:
        raise ValueError(f"Table 2 is written for the dissertation's 2-module 7-DOF arm, joints "
                         f"{DISSERTATION_JOINT_ORDER} (got {names})")


def sample_row(spec, row: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 7) configurations satisfying Table 2 row `row` (NaN where it has no real
    solution); free joints uniform inside their limits."""
    _check_dissertation_arm(spec)
    chain = as_chain(spec)
    q = rng.uniform(chain.lower_limits, chain.upper_limits, size=(count, 7))
    conds = TABLE2[row]
    for j, (kind, arg) in conds.items():  # fixed values first; formulas may use them
        if kind == "eq":
            q[:, j - 1] = rng.choice(np.asarray(arg), size=count)
    for j, (kind, arg) in conds.items():
        if kind == "eq_fn":
            q[:, j - 1] = _formula(arg, spec, q)
    return q


def within_limits(spec, q) -> np.ndarray:
    chain = as_chain(spec)
    return np.all((q >= chain.lower_limits - 1e-12) & (q <= chain.upper_limits + 1e-12), axis=-1)


def check_table2(spec=None, count: int = 200, seed: int = 0) -> list[dict]:
    """Each row of Table 2 evaluated on `count` sampled configurations."""
    spec = spec if spec is not None else ArmSpec()
    rng = np.random.default_rng(seed)
    rows = []
    for row in TABLE2:
        q = sample_row(spec, row, count, rng)
        real = np.all(np.isfinite(q), axis=1)
        entry = {"row": row, "condition": TABLE2_TEXT[row], "samples": int(count),
                 "real_solutions": int(real.sum())}
        if real.any():
            ratio = singular_ratio(spec, q[real])
            sing = ratio < SINGULAR_TOL
            inside = within_limits(spec, q[real])
            frac = float(sing.mean())
            entry.update({
                "singular_fraction": frac,
                "min_ratio": float(ratio.min()), "max_ratio": float(ratio.max()),
                "within_limits_fraction": float(inside.mean()),
                "verdict": ("singular" if frac == 1.0 else "not singular" if frac == 0.0
                            else "sometimes singular"),
            })
        else:
            entry.update({"singular_fraction": None, "min_ratio": None, "max_ratio": None,
                          "within_limits_fraction": None, "verdict": "no real configuration"})
        rows.append(entry)
    return rows


def _angle_close(a, b, tol):
    return abs((a - b + PI) % (2 * PI) - PI) < tol


def table2_matches(spec, q, tol: float = 1e-3) -> list[int]:
    """Rows of Table 2 whose equalities hold at q (angles mod 2 pi, within tol rad)."""
    q = np.asarray(q, dtype=float)
    out = []
    for row, conds in TABLE2.items():
        ok = True
        for j, (kind, arg) in conds.items():
            x = q[j - 1]
            if kind == "eq":
                ok &= any(_angle_close(x, v, tol) for v in arg)
            elif kind == "eq_fn":
                v = float(_formula(arg, spec, q))
                ok &= bool(np.isfinite(v) and _angle_close(x, v, tol))
            else:
                ok &= not any(_angle_close(x, v, tol) for v in arg)
        if ok:
            out.append(row)
    return out


# --------------------------------------------------------------------------- search


def search(spec=None, starts: int = 60, seed: int = 0, limits: bool = True,
           progress: bool = False) -> list[dict]:
    """Minimise sigma_6 / sigma_1 from random starts (bounded L-BFGS-B); returns the local
    minima found, singular or not, with the Table 2 rows that cover each.

    limits=True searches inside the joint limits (what the arm can reach); False lets the
    revolute joints range over a full turn (the dissertation's table is written that way)."""
    from scipy.optimize import minimize

    spec = spec if spec is not None else ArmSpec()
    chain = as_chain(spec)
    lo, hi = chain.lower_limits.copy(), chain.upper_limits.copy()
    if not limits:
        rev = np.array([j.kind == "revolute" for j in chain.joints])
        lo[rev], hi[rev] = -PI, PI
    rng = np.random.default_rng(seed)
    found = []

    def f(q):
        return math.log(max(float(singular_ratio(chain, q)), 1e-300))

    from emrm_drake.runtime.simulation import Progress

    bar = Progress(starts, progress,
                   f"sigma_min search ({'inside limits' if limits else 'full turn'})", "starts")
    for k in range(starts):
        bar.update(k)
        q0 = rng.uniform(lo, hi)
        res = minimize(f, q0, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                       options={"maxiter": 400, "ftol": 1e-15, "gtol": 1e-12})
        q = res.x
        ratio = float(singular_ratio(chain, q))
        entry = {"q": q.tolist(), "ratio": ratio, "singular": ratio < SINGULAR_TOL,
                 "within_limits": bool(within_limits(spec, q)), "family": classify(spec, q)}
        if len(q) == 7 and tuple(j.name for j in chain.joints) == DISSERTATION_JOINT_ORDER:
            entry["table2_rows"] = table2_matches(spec, q)
        found.append(entry)
    bar.close()
    return found


def classify(spec, q, tol: float = 1e-3) -> str:
    """Name the mechanism of a singular configuration of the dissertation's arm, from the geometry
    derived in docs/analysis.md: bend 1 straight (axes 1/4 and 2/5 coincide), bend 1 folded
    back (theta_3 = pi), or the wrist's axis 5 and 7 aligned (theta_6 = +-pi/2)."""
    chain = as_chain(spec)
    names = [j.name for j in chain.joints]
    if "module1_bend" not in names:
        return "other"
    b1 = q[names.index("module1_bend")]
    if _angle_close(b1, 0.0, tol):
        return "bend1 straight (theta_3 = 0)"
    if _angle_close(b1, PI, tol):
        return "bend1 folded (theta_3 = pi)"
    if "module2_bend" in names:
        b2 = q[names.index("module2_bend")]
        if _angle_close(abs(b2), PI / 2, tol):
            return "wrist aligned (theta_6 = +-pi/2)"
    return "other"


def summarize_search(found: list[dict]) -> list[dict]:
    groups = {}
    for e in found:
        if not e["singular"]:
            key = "not singular (local minimum)"
        else:
            key = e["family"]
        g = groups.setdefault(key, {"family": key, "count": 0, "covered_by_table2": 0,
                                    "min_ratio": math.inf, "example_q": e["q"],
                                    "within_limits": 0})
        g["count"] += 1
        g["covered_by_table2"] += int(bool(e.get("table2_rows")))
        g["within_limits"] += int(e["within_limits"])
        if e["ratio"] < g["min_ratio"]:
            g["min_ratio"], g["example_q"] = e["ratio"], e["q"]
    return list(groups.values())


def table_markdown(rows: list[dict], groups_in: list[dict], groups_out: list[dict]) -> str:
    lines = ["# Table 2 of the dissertation, checked numerically", "",
             f"Singular: sigma_6/sigma_1 of the length-normalised tip Jacobian < {SINGULAR_TOL:g}.",
             "The dissertation's theta_1..theta_7 = module1_extension, module1_rotation, module1_bend, "
             "module2_extension, module2_rotation, module2_bend, end_effector_rotation.", "",
             "| row | condition (as read) | verdict | singular samples | ratio range | "
             "within joint limits |", "|---|---|---|---|---|---|"]
    for r in rows:
        if r["singular_fraction"] is None:
            lines.append(f"| {r['row']} | {r['condition']} | {r['verdict']} | - | - | - |")
            continue
        lines.append(f"| {r['row']} | {r['condition']} | {r['verdict']} | "
                     f"{r['singular_fraction'] * 100:.0f} % | {r['min_ratio']:.1e} .. "
                     f"{r['max_ratio']:.1e} | {r['within_limits_fraction'] * 100:.0f} % |")
    for title, groups in (("inside the joint limits", groups_in),
                          ("revolute joints over a full turn", groups_out)):
        lines += ["", f"## Search (local minimisation of sigma_6/sigma_1), {title}", "",
                  "| family | minima | covered by a Table 2 row | within limits | smallest ratio |"
                  " example q |", "|---|---|---|---|---|---|"]
        for g in groups:
            q = ", ".join(f"{v:.3f}" for v in g["example_q"])
            lines.append(f"| {g['family']} | {g['count']} | {g['covered_by_table2']} | "
                         f"{g['within_limits']} | {g['min_ratio']:.1e} | {q} |")
    return "\n".join(lines) + "\n"

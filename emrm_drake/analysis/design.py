"""Module-count design optimisation (dissertation ch. II, eq. 2-5, Fig. 5-8).

Two objectives per arm of i modules plus the end-effector, the workspace volume W(i) (larger
is better) and the maximum static torque T(i) at Joint 3 (`max_joint3_torque`; smaller is
better), from the dissertation's closed forms (`dissertation_closed_forms`, i = 1..4) and
from the model (`model_objectives`, i = 1..6); `utilities`, `aggregate` (eq. 5) and
`decide` rank them.
The choices where the dissertation is silent: docs/analysis.md, "4. Module-count design".
"""

from __future__ import annotations

import math

import numpy as np

from emrm_drake.mechanics.kinematics import joint_frame_poses
from emrm_drake.arm.spec import GRAVITY, ArmSpec, as_chain

K1_DISSERTATION, K2_DISSERTATION = 0.65, 0.35
SWEEP_DEG = (0.0, 30.0)
JOINT3 = 2  # zero-based index of module1_bend
DEFAULT_SHAPE = 1.0


# ---------------------------------------------------------- the dissertation's forms


def dissertation_closed_forms(module=None, end_effector=None, stroke: float | None = None,
                      g: float = GRAVITY) -> dict:
    """W(i) (m^3) and T(i) (N m) for i = 1..4 from the dissertation's eq. 3 list, with the symbol
    reading of docs/analysis.md, section 4."""
    arm = ArmSpec()
    m = module or arm.module_specs[0]
    ee = end_effector or arm.end_effector
    stroke = arm.extension_range[1] - arm.extension_range[0] if stroke is None else stroke
    L0, L3w = m.length, stroke
    L1, L2, L3, M1, M2, M3 = (m.lower_length, m.upper_length, ee.length, m.lower_mass,
                              m.upper_mass + m.knuckle_mass, ee.mass)
    r2 = 2 - math.sqrt(2)
    k = g * (math.pi + math.sqrt(2))
    W = {1: 0.5 * math.pi * L3w * L3w * L0,
         2: 2.5 * math.pi * L3w * L3w * L0 - 0.66 * math.pi * L3w ** 3 * r2,
         3: 9.5 * math.pi * L3w * L3w * L0 - 3.5 * math.pi * L3w ** 3 * r2,
         4: 11.5 * math.pi * L3w * L3w * L0 - 19.5 * math.pi * L3w ** 3 * r2}
    T = {1: 0.125 * L3 * M3 * k,
         2: 0.5 * (L3 * M3 + (M1 + M2) * (0.5 * L1 + 0.5 * L2 + L3)) * k,
         3: 0.5 * (1.5 * L3 * M3 + (M1 + M2) * (2 * L1 + 2 * L2 + 3 * L3)) * k,
         4: 0.5 * (2 * L3 * M3 + (M1 + M2) * (4.5 * L1 + 4.5 * L2 + 6 * L3)) * k}
    return {"W_m3": W, "T_Nm": T,
            "symbols": {"L0": L0, "L3 (in W)": L3w, "L1": L1, "L2": L2, "L3 (in T)": L3,
                        "M1": M1, "M2": M2, "M3": M3}}


# --------------------------------------------------------------------------- torque


def gravity_torque(spec, q, joint: int = JOINT3, g: float = GRAVITY) -> np.ndarray:
    """Static torque (..,) the motor of `joint` must supply to hold q against gravity:
    axis . sum over the bodies beyond it of (c_b - p_joint) x (m_b g e_z) (= -tau_g of
    Drake's CalcGravityGeneralizedForces)."""
    chain = as_chain(spec)
    q = np.asarray(q, dtype=float)
    P = joint_frame_poses(chain, q)  # (..., n, 4, 4): pose of body k + 1
    R, p = P[..., :3, :3], P[..., :3, 3]
    com = np.stack([b.com for b in chain.bodies[1:]])  # (n, 3)
    mass = np.array([b.mass for b in chain.bodies[1:]])
    c = np.einsum("...kij,kj->...ki", R, com) + p  # body coms in world
    beyond = slice(joint, None)
    lever = c[..., beyond, :] - p[..., joint, None, :]
    weight = np.zeros(3)
    weight[2] = -g
    moment = np.cross(lever, mass[beyond, None] * weight).sum(axis=-2)
    axis = R[..., joint, :, :] @ np.asarray(chain.joints[joint].axis, dtype=float)
    return -np.einsum("...i,...i->...", axis, moment)


def sweep_box(spec, sweep_deg=SWEEP_DEG):
    chain = as_chain(spec)
    lo, hi = chain.lower_limits.copy(), chain.upper_limits.copy()
    rev = np.array([j.kind == "revolute" for j in chain.joints])
    lo[rev] = np.maximum(lo[rev], math.radians(sweep_deg[0]))
    hi[rev] = np.minimum(hi[rev], math.radians(sweep_deg[1]))
    return lo, hi


def max_joint3_torque(spec, samples: int = 20_000, refine: int = 4, seed: int = 0,
                      sweep_deg=SWEEP_DEG) -> tuple[float, np.ndarray]:
    """max |torque at Joint 3| over the sweep box; returns (torque N m, maximiser q)."""
    from scipy.optimize import minimize

    chain = as_chain(spec)
    lo, hi = sweep_box(chain, sweep_deg)
    rng = np.random.default_rng(seed)
    corners = rng.integers(0, 2, size=(samples // 4, chain.num_dof)).astype(float)
    cand = np.concatenate([rng.uniform(lo, hi, size=(samples, chain.num_dof)),
                           lo + (hi - lo) * corners,
                           lo + (hi - lo) * np.linspace(0, 1, 31)[:, None]])
    tau = np.abs(gravity_torque(chain, cand))
    best = np.argsort(tau)[::-1][:refine]
    top_q, top = cand[best[0]], float(tau[best[0]])
    for i in best:
        res = minimize(lambda x: -abs(float(gravity_torque(chain, x))), cand[i],
                       method="L-BFGS-B", bounds=list(zip(lo, hi)))
        if -res.fun > top:
            top, top_q = float(-res.fun), res.x
    return top, top_q


def drake_joint3_torque(spec, q) -> float:
    """|torque at Joint 3| from Drake's CalcGravityGeneralizedForces on make_plant(spec)."""
    from emrm_drake.arm.plant import make_plant

    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, np.asarray(q, dtype=float))
    return float(abs(plant.CalcGravityGeneralizedForces(ctx)[JOINT3]))


# --------------------------------------------------------------------------- decision


def non_dominated(W, T) -> list[int]:
    """Indices not dominated when maximising W and minimising T."""
    W, T = np.asarray(W, float), np.asarray(T, float)
    keep = []
    for i in range(len(W)):
        dominated = np.any((W >= W[i]) & (T <= T[i]) & ((W > W[i]) | (T < T[i])))
        if not dominated:
            keep.append(i)
    return keep


def _u(x, a: float):
    x = np.asarray(x, dtype=float)
    if abs(a) < 1e-12:
        return x
    return (1 - np.exp(-a * x)) / (1 - math.exp(-a))


def utilities(W, T, shape: float = DEFAULT_SHAPE):
    """(U1, U2) of docs/analysis.md, section 4: increasing in W, decreasing in T, 0..1 over
    the candidates."""
    W, T = np.asarray(W, float), np.asarray(T, float)
    x = (W - W.min()) / (W.max() - W.min()) if W.max() > W.min() else np.ones_like(W)
    y = (T.max() - T) / (T.max() - T.min()) if T.max() > T.min() else np.ones_like(T)
    return _u(x, shape), _u(y, shape)


def aggregate(W, T, K1: float = K1_DISSERTATION, shape: float = DEFAULT_SHAPE) -> np.ndarray:
    """AU = K1 U1 + (1 - K1) U2 (eq. 5)."""
    U1, U2 = utilities(W, T, shape)
    return K1 * U1 + (1 - K1) * U2


def argmax_curve(W, T, counts, shape: float = DEFAULT_SHAPE, K1s=None):
    """The chosen module count for each K1 in K1s (default 0..1 in steps of 0.01)."""
    K1s = np.linspace(0, 1, 101) if K1s is None else np.asarray(K1s)
    counts = np.asarray(counts)
    return K1s, np.array([counts[int(np.argmax(aggregate(W, T, k, shape)))] for k in K1s])


def switch_points(K1s, choice) -> list[dict]:
    """Where the argmax changes as K1 grows."""
    out = [{"from_K1": float(K1s[0]), "modules": int(choice[0])}]
    for k, c, prev in zip(K1s[1:], choice[1:], choice[:-1]):
        if c != prev:
            out.append({"from_K1": float(k), "modules": int(c)})
    return out


DESIGN_CELL_FRACTION = 1 / 500  # cross-section cell = this x the arm's fully extended length
DESIGN_TOLERANCE = 0.002


def model_objectives(counts=range(1, 7), samples: int = 64_000_000, seed: int = 0,
                     progress: bool = False) -> list[dict]:
    """W(i), the continuous volume of the tip set as a solid of revolution (cells of a
    fixed fraction of each arm's fully extended length, so every candidate is resolved
    alike; `solid_of_revolution`), and T(i) by `max_joint3_torque`. `samples` caps the
    doubling record; W_converged is its stopping rule."""
    from emrm_drake.analysis.solid_of_revolution import revolved_workspace

    rows = []
    for i in counts:
        spec = ArmSpec(modules=int(i))
        c = DESIGN_CELL_FRACTION * spec.max_length
        ws = revolved_workspace(spec, cell_size=c, tol=DESIGN_TOLERANCE, max_samples=samples,
                                seed=seed, progress=progress)
        T, q = max_joint3_torque(spec, seed=seed)
        rows.append({"modules": int(i), "dof": spec.num_dof, "W_m3": ws.volume_m3,
                     "W_uncertainty_m3": ws.volume_uncertainty_m3,
                     "W_converged": ws.converged, "W_last_doubling_change": ws.last_doubling_change,
                     "W_criterion": DESIGN_TOLERANCE, "cell_size_m": c, "samples": ws.samples,
                     "W_convergence": [{"samples": s, "volume_m3": v} for s, v in ws.convergence],
                     "T_Nm": T, "T_argmax_q": q.tolist()})
    return rows


def decide(W, T, counts, K1: float = K1_DISSERTATION, shape: float = DEFAULT_SHAPE) -> dict:
    counts = list(counts)
    U1, U2 = utilities(W, T, shape)
    AU = aggregate(W, T, K1, shape)
    K1s, choice = argmax_curve(W, T, counts, shape)
    return {"modules": counts, "U1": U1.tolist(), "U2": U2.tolist(), "AU": AU.tolist(),
            "argmax_modules": int(counts[int(np.argmax(AU))]), "K1": K1, "K2": 1 - K1,
            "utility_shape_a": shape,
            "non_dominated_modules": [counts[i] for i in non_dominated(W, T)],
            "argmax_vs_K1": switch_points(K1s, choice)}


def _argmax_counts(W, T, counts, K1, shape, W_req=None) -> int:
    W = np.asarray(W, float)
    if W_req is not None:  # a requirement: no utility for workspace beyond it
        W = np.minimum(W, W_req)
    return int(np.asarray(counts)[int(np.argmax(aggregate(W, T, K1, shape)))])


def _runs(xs, wins) -> list[list]:
    """Contiguous runs of True in `wins` over the sorted grid `xs`, as [first, last]."""
    out, start = [], None
    for x, w in zip(xs, wins):
        if w and start is None:
            start = x
        if not w and start is not None:
            out.append([start, prev])
            start = None
        prev = x
    if start is not None:
        out.append([start, prev])
    return out


def conditions_for(W, T, counts, target: int = 2, K1: float = K1_DISSERTATION,
                   shape: float = DEFAULT_SHAPE) -> dict:
    """What the dissertation would have to add for `target` modules to win eq. 5 (it prints no
    U1, U2 and no constraint g_j of eq. 3): the ranges of a workspace requirement W_req
    (U1 of min(W, W_req): volume beyond the requirement is worth nothing) and of a torque
    cap T_max (candidates with T > T_max infeasible, as a g_j of eq. 3) under which
    `target` is the argmax. Each is a list of [low, high] intervals (high None: no upper
    end, the target wins without the threshold too); an empty list where none exists.
    W_req is resolved on a 4001-point geometric grid between the smallest and largest W."""
    W, T, counts = np.asarray(W, float), np.asarray(T, float), list(counts)
    grid = np.unique(np.concatenate([np.geomspace(W.min() * (1 + 1e-9), W.max(), 4001), W]))
    wins = [_argmax_counts(W, T, counts, K1, shape, w) == target for w in grid]
    requirement = [[float(a), float(b)] for a, b in _runs(grid, wins)]
    if requirement and requirement[-1][1] >= W.max() and \
            _argmax_counts(W, T, counts, K1, shape) == target:
        requirement[-1][1] = None  # no requirement at all: the target wins as printed
    caps = np.unique(T)
    cap_wins = []
    for cap in caps:
        feasible = T <= cap
        c = [n for n, f in zip(counts, feasible) if f]
        cap_wins.append(target in c and
                        _argmax_counts(W[feasible], T[feasible], c, K1, shape) == target)
    torque = []
    for a, b in _runs(list(caps), cap_wins):  # a cap in [a, the next T above b)
        above = caps[caps > b]
        torque.append([float(a), float(above.min()) if above.size else None])
    return {"target_modules": target, "K1": K1, "utility_shape_a": shape,
            "workspace_requirement_m3": requirement, "torque_cap_Nm": torque}


def conditions_text(c: dict) -> str:
    """'a workspace requirement saturates U1 at 0.254-1.51 L or a torque cap ...'."""
    parts = [f"a workspace requirement saturates U1 at {lo * 1e3:.3g}"
             + (" L and above" if h is None else f"-{h * 1e3:.3g} L")
             for lo, h in c["workspace_requirement_m3"]]
    parts += [f"a torque cap in eq. 3 lies in [{lo:.3g}, " + ("inf" if h is None else f"{h:.3g}")
              + ") N m" for lo, h in c["torque_cap_Nm"]]
    return " or ".join(parts) if parts else "never"


def argmax_map(W, T, counts, shapes=(0.0, 0.5, 1.0, 2.0, 4.0), K1s=None) -> dict:
    out = {}
    for a in shapes:
        K1s_, choice = argmax_curve(W, T, counts, a, K1s)
        out[float(a)] = switch_points(K1s_, choice)
    return out


def plot_design(dissertation_rows: dict, model_rows: dict, title=None):
    """Fig. 6 (objective space), Fig. 8 (AU per module count) and the argmax against K1;
    module counts on integer ticks.

    dissertation_rows / model_rows: {"modules", "W_m3", "T_Nm", "decision"}."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 4.8))
    axs = fig.subplots(1, 3)
    forms = "the dissertation's closed forms"
    for rows, label, mk in ((dissertation_rows, forms, "s"), (model_rows, "model", "o")):
        W, T = np.asarray(rows["W_m3"]) * 1e3, np.asarray(rows["T_Nm"])
        axs[0].plot(T, W, mk + "-", label=label)
        for i, w, t in zip(rows["modules"], W, T):
            axs[0].annotate(str(i), (t, w), textcoords="offset points", xytext=(4, 4))
    axs[0].set_xlabel("max static torque at Joint 3, T (N m)")
    axs[0].set_ylabel("reachable workspace W (litre = 1e-3 m^3)")
    axs[0].set_yscale("log")
    axs[0].set_title("objective space (the dissertation's Fig. 6); labels = modules")
    axs[0].legend()
    width = 0.4
    counts = sorted({int(i) for rows in (dissertation_rows, model_rows)
                     for i in rows["decision"]["modules"]})
    for k, (rows, label) in enumerate(((dissertation_rows, forms), (model_rows, "model"))):
        d = rows["decision"]
        axs[1].bar(np.asarray(d["modules"]) + (k - 0.5) * width, d["AU"], width, label=label)
    axs[1].set_xticks(counts)
    axs[1].set_xlabel("modules i")
    axs[1].set_ylabel(f"AU(i) = {K1_DISSERTATION} U1 + {K2_DISSERTATION} U2 (-)")
    axs[1].set_title(f"aggregate utility (the dissertation's Fig. 8), "
                     f"a = {dissertation_rows['decision']['utility_shape_a']:g}")
    axs[1].set_ylim(0.0, 1.25 * max(max(rows["decision"]["AU"])
                                    for rows in (dissertation_rows, model_rows)))
    axs[1].legend(loc="upper left", fontsize=8)
    for rows, label, ls in ((dissertation_rows, "the dissertation's forms", "--"),
                            (model_rows, "model", "-")):
        for a in (0.0, 1.0, 4.0):
            K1s, choice = argmax_curve(rows["W_m3"], rows["T_Nm"], rows["modules"], a)
            axs[2].step(K1s, choice, ls, where="post", label=f"{label}, a = {a:g}")
    axs[2].axvline(K1_DISSERTATION, color="k", lw=0.8)
    axs[2].set_yticks(sorted({int(i) for rows in (dissertation_rows, model_rows)
                              for i in rows["modules"]}))
    axs[2].set_xlabel("K1 (weight of workspace), K2 = 1 - K1 (-)")
    axs[2].set_ylabel("argmax modules")
    axs[2].set_title("chosen module count against K1")
    axs[2].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig

"""The dissertation's Fig. 18: the tip set of one 3-DOF link with bending only, bending + axial
rotation, and all three sub-systems, each with the dimension of the set it sweeps
(docs/analysis.md, "1. Reachable workspace").
"""

from __future__ import annotations

import numpy as np

from emrm_drake.analysis.tip_sampling import sample_joints_T, tip_positions, tip_positions_T
from emrm_drake.analysis.workspace import reachable_workspace
from emrm_drake.arm.spec import ArmSpec, EndEffectorSpec, ModuleSpec, as_chain

LINK_STUDY_CASES = {
    "bending": ("module1_bend",),
    "bending+rotation": ("module1_rotation", "module1_bend"),
    "all three": ("module1_extension", "module1_rotation", "module1_bend"),
}


def position_rank(spec, free, rng: np.random.Generator, count: int = 64, tol: float = 1e-9) -> int:
    """Generic rank of d(tip)/d(free joints): the dimension of the set the tip sweeps
    (1 = a curve, 2 = a surface, 3 = a solid), by finite differences at random q."""
    chain = as_chain(spec)
    free = np.asarray(free, dtype=bool)
    q = sample_joints_T(chain, rng, count, free).T
    eps = 1e-6
    cols = []
    for i in np.flatnonzero(free):
        dq = np.zeros(chain.num_dof)
        dq[i] = eps
        cols.append((tip_positions(chain, q + dq) - tip_positions(chain, q - dq)) / (2 * eps))
    J = np.stack(cols, axis=-1)  # (count, 3, k)
    s = np.linalg.svd(J, compute_uv=False)
    return int(np.max(np.sum(s > tol * max(s.max(), 1e-300), axis=-1)))


def link_study_spec() -> ArmSpec:
    """One module carrying a rigid link of a module's length beyond its bend (the
    end-effector, its revolute held at 0): our module ends on its bending axis, so its own
    end does not move when it bends; the dissertation's Fig. 18 plots a point a link beyond it."""
    length = ModuleSpec().length
    return ArmSpec(modules=1, end_effector=EndEffectorSpec(length=length))


def link_study(spec=None, samples: int = 400_000, voxel_size: float = 0.005, seed: int = 0):
    """The dissertation's Fig. 18: one 3-DOF link's tip set with bending only, bending + axial
    rotation, and all three sub-systems (`link_study_spec`). Lower-dimensional sets (a
    curve, a surface) have zero volume: their voxel 'volume' is a thickened set and shrinks
    with the voxel size, which `dimension` makes explicit."""
    spec = spec if spec is not None else link_study_spec()
    chain = as_chain(spec)
    names = [j.name for j in chain.joints]
    rng = np.random.default_rng(seed)
    out = {}
    for case, joints in LINK_STUDY_CASES.items():
        missing = [j for j in joints if j not in names]
        if missing:
            raise ValueError(f"link_study needs the joints {missing} (got {names})")
        free = np.array([n in joints for n in names])
        r = reachable_workspace(chain, samples, voxel_size, seed, free=free, symmetry=False)
        pts = tip_positions_T(chain, sample_joints_T(chain, rng, 20_000, free)).T
        out[case] = {"result": r, "points": pts, "dimension": position_rank(chain, free, rng)}
    return out


def equal_scale_3d(ax, points, pad: float = 0.05) -> np.ndarray:
    """Limits about `points` (k, 3) and a box aspect of their ranges, so that a millimetre
    is as long on every axis: x and y symmetric about the z axis (the arm's), z from the
    points' lowest to highest; each range padded by `pad` of the largest. Returns the three
    ranges (the box aspect)."""
    p = np.asarray(points, float)
    half = float(np.abs(p[:, :2]).max())
    lo = np.array([-half, -half, p[:, 2].min()])
    hi = np.array([half, half, p[:, 2].max()])
    margin = pad * float(np.max(hi - lo)) + 1e-9
    lo, hi = lo - margin, hi + margin
    for setter, a, b in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lo, hi):
        setter(a, b)
    ax.set_box_aspect(tuple(hi - lo))
    return hi - lo


def plot_link_study(study):
    """The dissertation's Fig. 18: the tip set of one link per set of active sub-systems,
    each at equal scale on its three axes."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(14, 4.6))
    kinds = {0: "point", 1: "curve", 2: "surface", 3: "solid"}
    for k, (case, d) in enumerate(study.items(), start=1):
        ax = fig.add_subplot(1, 3, k, projection="3d")
        p = d["points"] * 1e3
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.3, alpha=0.3, c=p[:, 2], cmap="viridis")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        equal_scale_3d(ax, p)
        ax.view_init(elev=18, azim=-60)  # low: the flat sets' heights stay readable
        ax.zaxis.set_major_locator(MaxNLocator(nbins=3))
        r = d["result"]
        ax.set_title(f"{case}: a {kinds[d['dimension']]}\nvoxel volume "
                     f"{r.volume_m3 * 1e6:.0f} cm^3 at {r.voxel_size_m * 1e3:g} mm voxels",
                     fontsize=9)
    fig.suptitle("The dissertation's Fig. 18: tip set of one 3-DOF link by active "
                 "sub-systems (equal scale on x, y and z)")
    fig.subplots_adjust(left=0.01, right=0.95, bottom=0.02, top=0.86, wspace=0.28)
    return fig

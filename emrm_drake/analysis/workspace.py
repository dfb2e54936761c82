"""Reachable workspace by Monte-Carlo sampling of the joint ranges (dissertation ch. VII, Fig. 19-20;
Fig. 18's one-link study: `link_study`).

`reachable_workspace` draws joint values uniformly in their limits (`tip_sampling`),
marks the `ee_tip` positions in a voxel grid (`voxels`) and returns a `WorkspaceResult`:
the volume with its convergence record and resolution bounds, and the symmetry indices;
`jpl_same_link_length` and `jpl_same_total_length` are the serpentine arms it is compared
with. The method, the volume's two biases and the symmetry indices: docs/analysis.md,
"1. Reachable workspace".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emrm_drake.analysis.tip_sampling import (BOUNDS_FRACTION, reach_bound, sample_with_bounds,
                                              tip_positions_T)
from emrm_drake.analysis.voxels import (CONVERGED_REL_CHANGE, VoxelGrid, aitken_limit, coarsen,
                                        doubling_change, iou, samples_to_converge)
from emrm_drake.arm.spec import ArmSpec, SerpentineSpec, as_chain

ROTATION_STEP_DEG = 30
DEFAULT_CHUNK = 1 << 16  # 256 KB float32 rows stay in cache: ~1.5x faster than 2^18
SYMMETRY_MAX_N = 252  # symmetry grids (13 of them) at most 252^3 voxels: 16 MB each


def _exposed_faces(cube: np.ndarray) -> int:
    """Voxel faces between an occupied and an empty voxel (the grid's border is empty)."""
    c = np.pad(cube, 1)
    return int(sum(np.count_nonzero(np.diff(c, axis=a)) for a in range(3)))


@dataclass
class WorkspaceResult:
    name: str
    volume_m3: float
    voxel_size_m: float
    samples: int
    volume_coarse_m3: float
    boundary_layer_m3: float
    volume_extrapolated_m3: float
    volume_extrapolated_error_m3: float
    convergence: list  # [(samples, volume_m3)] after every doubling
    converged: bool
    criterion: float  # converged: the last doubling changed the volume by less
    bounds_fraction: float
    bbox_min_m: np.ndarray
    bbox_max_m: np.ndarray
    rotational_symmetry: float
    rotational_symmetry_by_angle: dict
    mirror_symmetry_xz: float
    mirror_symmetry_yz: float
    symmetry_noise_floor_iou: float
    symmetry_voxel_size_m: float
    symmetry_by_resolution: list  # `_symmetry_indices` at the symmetry voxel, 2x and 4x it
    grid: VoxelGrid = field(repr=False)
    occupancy: np.ndarray = field(repr=False)  # (n, n, n) bool

    @property
    def last_doubling_change(self) -> float:
        """The record's last relative change, per doubling (`doubling_change`)."""
        return doubling_change(self.convergence)

    def convergence_note(self) -> str:
        """'' when converged; otherwise what a reader must know before trusting a verdict."""
        if self.converged:
            return ""
        need = samples_to_converge(self.convergence, self.criterion)
        more = (f"about {need:,} samples would converge (extrapolated)" if need
                else "the record does not say how many samples would")
        return (f"NOT CONVERGED: the last doubling of {self.samples:,} samples changed the "
                f"volume by {self.last_doubling_change:.1%} (criterion < "
                f"{self.criterion:.1%}); the volume is a lower bound; {more}")

    def to_json(self) -> dict:
        return {
            "model": self.name,
            "volume_m3": self.volume_m3,
            "voxel_size_m": self.voxel_size_m,
            "samples": self.samples,
            "volume_coarse_m3": self.volume_coarse_m3,
            "coarse_voxel_size_m": 2 * self.voxel_size_m,
            "boundary_layer_m3": self.boundary_layer_m3,
            "volume_extrapolated_m3": self.volume_extrapolated_m3,
            "volume_extrapolated_error_m3": self.volume_extrapolated_error_m3,
            "bounds_fraction": self.bounds_fraction,
            "convergence": [{"samples": s, "volume_m3": v} for s, v in self.convergence],
            "converged": self.converged,
            "converged_criterion": f"last doubling of samples changed the volume by "
                                   f"< {self.criterion:.1%}",
            "last_doubling_change": self.last_doubling_change,
            "samples_to_converge_estimate": samples_to_converge(self.convergence,
                                                                self.criterion),
            "bbox_min_m": self.bbox_min_m.tolist(),
            "bbox_max_m": self.bbox_max_m.tolist(),
            "rotational_symmetry": self.rotational_symmetry,
            "rotational_symmetry_by_angle_deg": self.rotational_symmetry_by_angle,
            "mirror_symmetry_xz": self.mirror_symmetry_xz,
            "mirror_symmetry_yz": self.mirror_symmetry_yz,
            "symmetry_noise_floor_iou": self.symmetry_noise_floor_iou,
            "symmetry_voxel_size_m": self.symmetry_voxel_size_m,
            "symmetry_by_resolution": self.symmetry_by_resolution,
            "symmetry_verdicts": {k: symmetry_verdict(self.symmetry_by_resolution, k)
                                  for k in ("rotational", "mirror_xz", "mirror_yz")},
        }


SYMMETRY_LEVELS = 3  # the symmetry voxel, twice and four times its edge
RESOLVED_IOU = 0.98  # two half-samplings agree on this share of their union: resolved
ASYMMETRY_MIN = 0.01  # an index below 1 - this, at every resolved level, is an asymmetry


def _symmetry_indices(A, B, rotated: dict, voxel_size: float) -> dict:
    """s_T = IoU(A, T B) / IoU(A, B) (clipped to 1) for the rotations and both mirrors,
    A and B the two half-samplings' occupancies at this voxel edge."""
    floor = iou(A, B)

    def index_of(BT):
        return float(min(1.0, iou(A, BT) / floor)) if floor > 0 else float("nan")

    by_angle = {a: index_of(R) for a, R in rotated.items()}
    return {"voxel_size_m": voxel_size, "noise_floor_iou": floor,
            "rotational": float(np.mean(list(by_angle.values()))) if by_angle else float("nan"),
            "rotational_by_angle_deg": by_angle,
            "mirror_xz": index_of(B[:, ::-1, :]), "mirror_yz": index_of(B[::-1, :, :])}


def symmetry_verdict(by_resolution: list, key: str) -> dict:
    """'symmetric', 'asymmetric' or 'not resolved' for one index, from the levels at which
    the sampling is resolved (the halves' IoU >= RESOLVED_IOU): asymmetric when the index
    is below 1 by more than ASYMMETRY_MIN and by more than the noise gap 1 - IoU(A, B) at
    every resolved level, symmetric when within the gap at every one."""
    resolved = [s for s in by_resolution if s["noise_floor_iou"] >= RESOLVED_IOU]
    if not resolved:
        return {"verdict": "not resolved", "resolved_voxel_sizes_m": [],
                "reason": f"no voxel edge at which two half-samplings agree on "
                          f">= {RESOLVED_IOU:.0%} of their voxels"}
    gaps = [(1 - s[key], 1 - s["noise_floor_iou"]) for s in resolved]
    sizes = [s["voxel_size_m"] for s in resolved]
    if all(d > max(ASYMMETRY_MIN, g) for d, g in gaps):
        verdict = "asymmetric"
    elif all(d <= max(ASYMMETRY_MIN, g) for d, g in gaps):
        verdict = "symmetric"
    else:
        verdict = "not resolved"
    return {"verdict": verdict, "resolved_voxel_sizes_m": sizes,
            "departure": [d for d, _ in gaps], "noise_gap": [g for _, g in gaps]}


def _rotation_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                     [0.0, 0.0, 1.0]])


def reachable_workspace(spec, samples: int = 2_000_000, voxel_size: float = 0.005,
                        seed: int = 0, chunk: int = DEFAULT_CHUNK, free=None,
                        symmetry: bool = True, progress: bool = False,
                        bounds_fraction: float = BOUNDS_FRACTION,
                        tol: float | None = None) -> WorkspaceResult:
    """Monte-Carlo reachable workspace of `spec`'s `ee_tip` (docs/analysis.md, section 1).

    Joint values are uniform with a share `bounds_fraction` at the bounds
    (`sample_with_bounds`). With `tol`, `samples` is a cap and sampling stops at the first
    doubling that changes the volume by less than `tol` (the stopping rule; `converged`
    is that test, or the 1 % test on the last doubling without `tol`)."""
    chain = as_chain(spec)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1000:
        raise ValueError(f"samples must be an integer >= 1000 (got {samples!r})")
    if tol is not None and not (math.isfinite(tol) and 0 < tol < 1):
        raise ValueError(f"tol must be in (0, 1) (got {tol!r})")
    criterion = CONVERGED_REL_CHANGE if tol is None else tol
    chunk = int(min(chunk, max(samples // 8, 125)))  # >= 8 chunks: two halves, a record
    radius = reach_bound(chain) * 1.001
    grid = VoxelGrid.around(radius, voxel_size)
    sgrid = grid
    if grid.n > SYMMETRY_MAX_N:  # keep the 13 symmetry grids' memory bounded
        sgrid = VoxelGrid.around(radius, voxel_size * math.ceil(grid.n / SYMMETRY_MAX_N))
    rng = np.random.default_rng(seed)
    occ = grid.empty()
    halves = (sgrid.empty(), sgrid.empty()) if symmetry else None
    angles = list(range(ROTATION_STEP_DEG, 360, ROTATION_STEP_DEG))
    rotated = {a: sgrid.empty() for a in angles} if symmetry else {}
    rotations = {a: _rotation_z(a) for a in angles}
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    if tol is None:
        checkpoints = sorted({max(1, samples >> k) for k in range(0, 12)})
        checkpoints = [c for c in checkpoints if c >= chunk] or [samples]
    else:  # doublings from 2 chunks up to the cap
        checkpoints = [2 * chunk << k for k in range(40) if 2 * chunk << k < samples] + [samples]
    convergence = []
    done, index = 0, 0
    from emrm_drake.runtime.simulation import Progress

    bar = Progress(samples, progress, f"workspace {chain.name}", "samples")
    while done < samples:
        m = min(chunk, samples - done)
        p = tip_positions_T(chain, sample_with_bounds(chain, rng, m, free, bounds_fraction))
        lo = np.minimum(lo, p.min(axis=1))
        hi = np.maximum(hi, p.max(axis=1))
        idx = grid.flat_index(p)
        occ[idx] = True
        if symmetry:
            halves[index % 2][idx if sgrid is grid else sgrid.flat_index(p)] = True
            if index % 2 == 1:
                for a in angles:
                    sgrid.mark(rotated[a], rotations[a].astype(p.dtype) @ p)
        done += m
        index += 1
        while checkpoints and done >= checkpoints[0]:
            convergence.append((done, float(np.count_nonzero(occ)) * voxel_size ** 3))
            checkpoints.pop(0)
        bar.update(done)
        if tol is not None and len(convergence) >= 2 and convergence[-1][0] == done \
                and doubling_change(convergence) < tol:
            break
    bar.close()
    cube = grid.cube(occ)
    volume = float(np.count_nonzero(occ)) * voxel_size ** 3
    coarse = float(np.count_nonzero(coarsen(cube))) * (2 * voxel_size) ** 3
    boundary = 0.5 * voxel_size ** 3 * _exposed_faces(cube)
    record = [v for _, v in convergence]
    extrapolated = aitken_limit(record)
    # the extrapolation's error: its own correction (the limit is taken to lie within
    # one extrapolated increment of the estimate)
    extrapolated_error = abs(extrapolated - volume)  # nan without an extrapolation
    converged = bool(doubling_change(convergence) < criterion)  # False for nan
    rot_by_angle, rot, mxz, myz, floor = {}, float("nan"), float("nan"), float("nan"), float("nan")
    by_resolution = []
    if symmetry and index >= 2:
        A, B = sgrid.cube(halves[0]), sgrid.cube(halves[1])
        R = {a: sgrid.cube(rotated[a]) for a in angles}
        for level in range(SYMMETRY_LEVELS):
            by_resolution.append(_symmetry_indices(A, B, R, sgrid.voxel_size * 2 ** level))
            if level + 1 < SYMMETRY_LEVELS:
                A, B, R = coarsen(A), coarsen(B), {a: coarsen(c) for a, c in R.items()}
        s = by_resolution[0]
        floor, rot_by_angle = s["noise_floor_iou"], s["rotational_by_angle_deg"]
        rot, mxz, myz = s["rotational"], s["mirror_xz"], s["mirror_yz"]
    return WorkspaceResult(chain.name, volume, voxel_size, int(done), coarse, boundary,
                           extrapolated, extrapolated_error, convergence,
                           bool(converged), criterion, bounds_fraction, lo, hi, rot,
                           rot_by_angle, mxz, myz, floor, sgrid.voxel_size, by_resolution,
                           grid, cube)


def projection(result: WorkspaceResult, plane: str) -> tuple[np.ndarray, tuple]:
    """Depth image of the occupancy on `plane` ("xy", "xz" or "yz"): the occupied length (m)
    along the dropped axis, rows along the plane's second axis; and its extent (m)."""
    axes = {"xy": 2, "xz": 1, "yz": 0}
    if plane not in axes:
        raise ValueError(f"plane must be one of xy, xz, yz (got {plane!r})")
    depth = result.occupancy.sum(axis=axes[plane]) * result.voxel_size_m  # (first, second)
    h = result.grid.half
    return depth.T, (-h, h, -h, h)


def plot_projections(results, labels=None, title=None):
    """One row of x-y, x-z, y-z projections per result, on common axes limits (mm)."""
    from matplotlib.figure import Figure

    results = list(results)
    labels = labels or [r.name for r in results]
    lo = np.min([r.bbox_min_m for r in results], axis=0) * 1e3
    hi = np.max([r.bbox_max_m for r in results], axis=0) * 1e3
    pad = 0.05 * (hi - lo).max()
    names = {"xy": ("x", "y"), "xz": ("x", "z"), "yz": ("y", "z")}
    index = {"x": 0, "y": 1, "z": 2}
    fig = Figure(figsize=(13, 4.1 * len(results)))
    axs = fig.subplots(len(results), 3, squeeze=False)
    for row, (r, label) in enumerate(zip(results, labels)):
        for col, plane in enumerate(("xy", "xz", "yz")):
            ax = axs[row, col]
            img, ext = projection(r, plane)
            shown = np.ma.masked_equal(img * 1e3, 0.0)
            im = ax.imshow(shown, origin="lower", extent=[e * 1e3 for e in ext], cmap="viridis",
                           interpolation="nearest")
            a, b = names[plane]
            ax.set_xlim(lo[index[a]] - pad, hi[index[a]] + pad)
            ax.set_ylim(lo[index[b]] - pad, hi[index[b]] + pad)
            ax.set_aspect("equal")
            ax.set_xlabel(f"{a} (mm)")
            ax.set_ylabel(f"{b} (mm)")
            ax.set_title(f"{label}: {a}-{b}", fontsize=10)
            fig.colorbar(im, ax=ax, shrink=0.8, label="occupied depth (mm)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- JPL


def jpl_same_link_length() -> SerpentineSpec:
    """The dissertation's comparator: three serpentine links of the EMRM's nominal module length."""
    return SerpentineSpec(links=3)


def jpl_same_total_length(arm: ArmSpec | None = None, links: int = 3) -> SerpentineSpec:
    """A serpentine arm whose straight length equals the EMRM's *fully extended* length.

    Maximum, not nominal: the outer boundary of a workspace is set by the longest reach, so
    equal maximum reach is the comparison that does not credit or penalise either arm for
    its length alone (at equal nominal length the EMRM would out-reach the JPL by its
    extension stroke)."""
    arm = arm if arm is not None else ArmSpec()
    ee = SerpentineSpec().end_effector
    ee_len = ee.length if ee is not None else 0.0
    return SerpentineSpec(links=links, link_length=(arm.max_length - ee_len) / links)

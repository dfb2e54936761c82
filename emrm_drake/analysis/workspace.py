"""Reachable workspace by Monte-Carlo sampling of the joint ranges (seed ch. VII, Fig. 18-20).

`reachable_workspace` draws joint values uniformly in their limits, marks the `ee_tip`
positions (`tip_positions`, a position-only walk) in a voxel grid and returns a
`WorkspaceResult`: the volume with its convergence record and resolution bounds, and the
symmetry indices; `link_study` is Fig. 18's one-module study. The method, the volume's two
biases and the symmetry indices: docs/analysis.md, "1. Reachable workspace".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from emrm_drake.mechanics.kinematics import check_q
from emrm_drake.arm.spec import ArmSpec, EndEffectorSpec, ModuleSpec, SerpentineSpec, as_chain

ROTATION_STEP_DEG = 30
CONVERGED_REL_CHANGE = 0.01
MAX_EXTRAPOLATED_DOUBLINGS = 12  # beyond 4096x the record, an estimate is not one
DEFAULT_CHUNK = 1 << 16  # 256 KB float32 rows stay in cache: ~1.5x faster than 2^18
SYMMETRY_MAX_N = 252  # symmetry grids (13 of them) at most 252^3 voxels: 16 MB each
SAMPLE_DTYPE = np.float32  # sin/cos 10x faster than float64; 1e-7 m is far below a voxel
BOUNDS_FRACTION = 0.25  # the share of each joint's samples at one of its two bounds


# --------------------------------------------------------------------------- kinematics


@lru_cache(maxsize=64)
def _program(chain):
    """Per joint (tip to base): (kind, axis index, axis sign, origin); axes are the chain's
    unit coordinate axes (every EMRM / JPL joint); other axes take the Rodrigues path."""
    steps = []
    for j in chain.joints:
        axis = np.asarray(j.axis, dtype=float)
        k = int(np.argmax(np.abs(axis)))
        coordinate = abs(abs(axis[k]) - 1.0) < 1e-12 and np.count_nonzero(axis) == 1
        steps.append((j.kind, k if coordinate else -1, float(np.sign(axis[k])), axis,
                      np.asarray(j.origin, dtype=float)))
    return tuple(reversed(steps))


def _lin(c, a, s, b, plus: bool = False):
    """c a - s b (or c a + s b) where a or b may be the constant 0.0, whose term is
    skipped, or another float constant."""
    a0 = isinstance(a, float) and a == 0.0
    b0 = isinstance(b, float) and b == 0.0
    if a0 and b0:
        return 0.0
    if a0:
        return s * b if plus else -(s * b)
    if b0:
        return c * a
    return c * a + s * b if plus else c * a - s * b


def tip_positions_T(spec, qT: np.ndarray) -> np.ndarray:
    """`ee_tip` positions (3, N) for joint values stored joint-major, qT (n, N), computed in
    qT's precision (float32 in the workspace sampler: 10x faster sin/cos, positions good to
    about 1e-7 m; float64 otherwise).

    Walks from the tip to the base, p_parent = origin + Motion(q) p_child, one coordinate
    row at a time and skipping rows that are still the constant 0, so a revolute joint
    costs one sin, one cos and at most four multiplies and two adds per sample.
    """
    chain = as_chain(spec)
    qT = np.asarray(qT)
    if qT.dtype != np.float32:
        qT = qT.astype(float, copy=False)
    if qT.ndim != 2 or qT.shape[0] != chain.num_dof:
        raise ValueError(f"qT must have shape ({chain.num_dof}, N) for {chain.name} (got {qT.shape})")
    N = qT.shape[1]
    p = [float(v) for v in chain.tip_offset]  # each row: a float constant or an (N,) array
    for (kind, k, sign, axis, origin), q in zip(_program(chain), qT[::-1]):
        if kind == "prismatic":
            if k >= 0:
                p[k] = p[k] + q if sign > 0 else p[k] - q
            else:
                p = [p[m] + axis[m] * q for m in range(3)]
        elif k >= 0:
            i, j = (k + 1) % 3, (k + 2) % 3  # rotation in the (i, j) plane, right-handed
            s, c = np.sin(q), np.cos(q)
            if sign < 0:
                s = -s
            p[i], p[j] = _lin(c, p[i], s, p[j]), _lin(c, p[j], s, p[i], plus=True)
        else:  # Rodrigues: p c + (w x p) s + w (w . p)(1 - c)
            s, c = np.sin(q), np.cos(q)
            P = np.stack([np.broadcast_to(np.asarray(v, dtype=q.dtype), (N,)) for v in p])
            wxp = np.cross(axis, P, axisb=0).T
            P = P * c + wxp * s + axis[:, None].astype(q.dtype) * ((axis @ P) * (1.0 - c))
            p = list(P)
        for m in range(3):
            if origin[m] != 0.0:
                p[m] = p[m] + origin[m]
    dtype = qT.dtype
    out = np.empty((3, N), dtype=dtype)
    for m in range(3):
        out[m] = p[m]
    return out


def tip_positions(spec, q) -> np.ndarray:
    """`ee_tip` positions (..., 3) for q (..., n); equal to forward_kinematics(...)[..., :3, 3]."""
    chain = as_chain(spec)
    q = check_q(chain, q)
    flat = q.reshape(-1, chain.num_dof)
    return tip_positions_T(chain, flat.T).T.reshape(q.shape[:-1] + (3,))


def reach_bound(spec) -> float:
    """An upper bound of |ee_tip| over the joint ranges: the sum of all offsets plus the
    largest prismatic travel (each revolute preserves lengths)."""
    chain = as_chain(spec)
    total = sum(np.linalg.norm(j.origin) for j in chain.joints) + np.linalg.norm(chain.tip_offset)
    total += sum(max(abs(j.lower), abs(j.upper)) for j in chain.joints if j.kind == "prismatic")
    return float(total)


def sample_joints_T(chain, rng: np.random.Generator, count: int, free=None,
                    dtype=np.float64) -> np.ndarray:
    """Uniform joint values inside the limits, joint-major (n, count); joints with
    free[i] == False stay at 0 (or at the limit nearest 0)."""
    return sample_with_bounds(chain, rng, count, free, bounds_fraction=0.0, dtype=dtype)


def sample_with_bounds(chain, rng: np.random.Generator, count: int, free=None,
                       bounds_fraction: float = BOUNDS_FRACTION, dtype=SAMPLE_DTYPE) -> np.ndarray:
    """Joint values (n, count): each joint independently at its lower or its upper bound
    (the upper one to within a unit in the last place) with probability bounds_fraction / 2
    each, uniform in between otherwise. One uniform draw u per value, t = clip((u - f/2) / (1 - f), 0, 1):
    the two tails of u land on the bounds, the rest is uniform, at the cost of a clip."""
    if not 0.0 <= bounds_fraction < 1.0:
        raise ValueError(f"bounds_fraction must be in [0, 1) (got {bounds_fraction!r})")
    lo, hi = chain.lower_limits.astype(dtype), chain.upper_limits.astype(dtype)
    qT = rng.random((chain.num_dof, count), dtype=dtype)
    if bounds_fraction > 0:
        qT -= dtype(bounds_fraction / 2)
        qT *= dtype(1.0 / (1.0 - bounds_fraction))
        np.clip(qT, 0.0, 1.0, out=qT)
    qT *= (hi - lo)[:, None]
    qT += lo[:, None]
    np.minimum(qT, hi[:, None], out=qT)
    if free is not None:
        fixed = ~np.asarray(free, dtype=bool)
        qT[fixed] = np.clip(0.0, lo[fixed], hi[fixed])[:, None]
    return qT


# --------------------------------------------------------------------------- voxels


@dataclass(frozen=True)
class VoxelGrid:
    """A cube [-n h / 2, n h / 2]^3 of n^3 voxels (n even): 0 is a voxel boundary on every
    axis, so reflections are exact index flips."""

    voxel_size: float
    n: int

    @classmethod
    def around(cls, radius: float, voxel_size: float) -> "VoxelGrid":
        if not (math.isfinite(voxel_size) and voxel_size > 0):
            raise ValueError(f"voxel_size must be a positive length in m (got {voxel_size!r})")
        # a multiple of 8: 0 stays a voxel boundary after two coarsenings
        n = 8 * int(math.ceil((2 * math.ceil(radius / voxel_size) + 2) / 8))
        if n ** 3 > 400_000_000:
            raise ValueError(f"voxel_size {voxel_size:g} m gives {n}^3 voxels for a reach of "
                             f"{radius:.3f} m; use a voxel_size >= {2.2 * radius / 736:.4f} m")
        return cls(voxel_size, n)

    @property
    def half(self) -> float:
        return self.n * self.voxel_size / 2

    def empty(self) -> np.ndarray:
        return np.zeros(self.n ** 3, dtype=bool)

    def flat_index(self, p: np.ndarray) -> np.ndarray:
        """(3, N) positions -> flat voxel indices (x-major)."""
        ijk = np.floor((p.astype(float, copy=False) + self.half)
                       * (1.0 / self.voxel_size)).astype(np.int64)
        np.clip(ijk, 0, self.n - 1, out=ijk)
        return (ijk[0] * self.n + ijk[1]) * self.n + ijk[2]

    def mark(self, occ: np.ndarray, p: np.ndarray) -> None:
        occ[self.flat_index(p)] = True

    def cube(self, occ: np.ndarray) -> np.ndarray:
        return occ.reshape(self.n, self.n, self.n)


def coarsen(grid: np.ndarray) -> np.ndarray:
    """Occupancy at twice the cell edge, in any dimension (voxels, or a cross-section's
    cells): a coarse cell is occupied if any of its 2^d is; an odd last row is dropped."""
    halves = [n // 2 for n in grid.shape]
    trimmed = grid[tuple(slice(0, 2 * n) for n in halves)]
    pairs = [x for n in halves for x in (n, 2)]
    return trimmed.reshape(pairs).any(axis=tuple(range(1, 2 * grid.ndim, 2)))


def _exposed_faces(cube: np.ndarray) -> int:
    """Voxel faces between an occupied and an empty voxel (the grid's border is empty)."""
    c = np.pad(cube, 1)
    return int(sum(np.count_nonzero(np.diff(c, axis=a)) for a in range(3)))


def aitken_limit(values) -> float:
    """Limit of a sequence whose differences shrink geometrically (last three terms); the
    last value when the last difference is zero (nothing left to add); nan when they do
    not shrink (the record supports no extrapolation)."""
    if len(values) < 3:
        return float("nan")
    a, b, c = values[-3:]
    d1, d2 = b - a, c - b
    if d2 == 0 and d1 >= 0:  # the last doubling added nothing: the record has stopped
        return float(c)
    if d1 <= 0 or d2 <= 0 or d2 >= d1:
        return float("nan")
    return float(c + d2 * d2 / (d1 - d2))


def doubling_change(convergence) -> float:
    """|V(n) / V(m) - 1| / log2(n / m) for the record's last two entries: the relative
    change per doubling, so that a last step shorter than a doubling (a cap that is not a
    power of two times the first checkpoint) is not mistaken for a converged one; nan
    without two entries."""
    if len(convergence) < 2 or convergence[-2][1] <= 0:
        return float("nan")
    (m, a), (n, b) = convergence[-2], convergence[-1]
    return abs(b / a - 1) / math.log2(n / m)


def samples_to_converge(convergence, tol: float = CONVERGED_REL_CHANGE) -> int | None:
    """Samples at which a doubling would change the volume by less than `tol`, if the
    last two per-doubling changes keep shrinking by their ratio (the record's current
    size when it already has converged); None when they do not shrink, or shrink so
    slowly that more than MAX_EXTRAPOLATED_DOUBLINGS would be needed."""
    r1 = doubling_change(convergence)
    if not math.isfinite(r1):
        return None
    n = int(convergence[-1][0])
    if r1 < tol:
        return n
    r0 = doubling_change(convergence[:-1])
    if not math.isfinite(r0) or r0 <= 0 or r1 >= r0:
        return None
    doublings = math.ceil(math.log(tol / r1) / math.log(r1 / r0))
    if doublings > MAX_EXTRAPOLATED_DOUBLINGS:  # changes that barely shrink say nothing
        return None
    return n << max(doublings, 1)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


# --------------------------------------------------------------------------- workspace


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


# --------------------------------------------------------------------------- Fig. 18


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
    end does not move when it bends; the seed's Fig. 18 plots a point a link beyond it."""
    length = ModuleSpec().length
    return ArmSpec(modules=1, end_effector=EndEffectorSpec(length=length))


def link_study(spec=None, samples: int = 400_000, voxel_size: float = 0.005, seed: int = 0):
    """The seed's Fig. 18: one 3-DOF link's tip set with bending only, bending + axial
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


def plot_link_study(study):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14, 4.6))
    kinds = {0: "point", 1: "curve", 2: "surface", 3: "solid"}
    for k, (case, d) in enumerate(study.items(), start=1):
        ax = fig.add_subplot(1, 3, k, projection="3d")
        p = d["points"] * 1e3
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.3, alpha=0.3, c=p[:, 2], cmap="viridis")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        lim = np.abs(p[:, :2]).max() * 1.05 + 1
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        r = d["result"]
        ax.set_title(f"{case}: a {kinds[d['dimension']]}\nvoxel volume "
                     f"{r.volume_m3 * 1e6:.0f} cm^3 at {r.voxel_size_m * 1e3:g} mm voxels",
                     fontsize=9)
    fig.suptitle("Seed Fig. 18: tip set of one 3-DOF link by active sub-systems")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- JPL


def jpl_same_link_length() -> SerpentineSpec:
    """The seed's comparator: three serpentine links of the EMRM's nominal module length."""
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

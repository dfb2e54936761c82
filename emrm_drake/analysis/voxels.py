"""Voxel occupancy and the convergence of a volume estimate: `VoxelGrid` (a cube whose
reflections are index flips), `coarsen`, `iou`, and the record's extrapolated limit,
per-doubling change and samples to converge (docs/analysis.md, "1. Reachable workspace").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CONVERGED_REL_CHANGE = 0.01
MAX_EXTRAPOLATED_DOUBLINGS = 12  # beyond 4096x the record, an estimate is not one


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

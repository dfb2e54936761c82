"""The arm's tip positions and joint samples for the Monte-Carlo methods: the
position-only walk from the tip to the base (`tip_positions_T`, float32 in the
samplers), the reach bound, and uniform joint samples with a share at the bounds
(`sample_with_bounds`). The method: docs/analysis.md, "1. Reachable workspace".
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from emrm_drake.mechanics.kinematics import check_q
from emrm_drake.arm.spec import as_chain

SAMPLE_DTYPE = np.float32  # sin/cos 10x faster than float64; 1e-7 m is far below a voxel
BOUNDS_FRACTION = 0.25  # the share of each joint's samples at one of its two bounds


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

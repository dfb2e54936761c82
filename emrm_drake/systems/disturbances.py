"""External joint disturbances of the seed (eq. 78, eq. 79) as a Drake source system.

Conventions (see docs/controllers.md):

* Sign: the seed's eq. 52 puts tau_d on the left-hand side, M qdd + C qd + g + tau_d = u,
  so the force *applied* to the plant is -T_d(t). `DisturbanceSource`'s output
  `generalized_force` is that applied force; connect it to the plant's
  `applied_generalized_force` input. `seed_disturbance` returns T_d itself.
* Units: the seed gives numbers only; we read them in SI (N on prismatic joints, N m on
  revolute ones), in joint order (extension, rotation, bend, ...).
* rand(0, 1) in eq. 79 is drawn per sample: one uniform [0, 1) value per joint for every
  hold period (default 1 ms, the control period), held in between. A single draw per run
  would make eq. 79 a deterministic scaled sinusoid, not a random disturbance; holding per
  period makes the signal independent of the plant's step and of how often Drake evaluates
  the port. The draw for period k is a pure function of (seed, k)
  (`numpy.random.default_rng([seed, k])`), so the source has no hidden state: re-running,
  cloning a context or evaluating out of order gives the same numbers.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from pydrake.systems.framework import LeafSystem

PROFILES = {"none": None, "eq78": 3, "eq79": 7}  # profile -> joint count (None: any)


# T_d(t) = sum_j basis_j(t) A_j(rand) + c: eq. 78 on the basis (sin t), eq. 79 on
# (t sin 5t, t sin t). `seed_disturbance` and `DisturbanceSource` both evaluate this form.
def _basis(profile: str, t):
    if profile == "eq78":
        return (np.sin(t),)
    return (t * np.sin(5.0 * t), t * np.sin(t))


def _coefficients(profile: str, rand=None):
    """(A, c): A of shape rand.shape[:-1] + (basis, joints) (eq. 78: (1, 3)), c (joints,)."""
    if profile == "eq78":
        return np.array([[2.0, 1.0, 0.5]]), np.array([0.2, 0.1, 0.1])
    r = np.asarray(rand, dtype=float)
    one, zero = np.ones(r.shape[:-1]), np.zeros(r.shape[:-1])
    t_sin_5t = np.stack([2.0 * one, zero, r[..., 2], 2.0 * one, zero, 0.5 * r[..., 5],
                         0.5 * r[..., 6]], axis=-1)
    t_sin_t = np.stack([zero, r[..., 1], zero, zero, r[..., 4], zero, zero], axis=-1)
    return np.stack([t_sin_5t, t_sin_t], axis=-2), np.array([0.01, 0, 0.01, 0.01, 0.01,
                                                             0.01, 0.01])


def seed_disturbance(profile: str, t, rand=None) -> np.ndarray:
    """T_d(t) of the seed, shape t.shape + (joints,). `rand` (t.shape + (7,)) feeds eq. 79."""
    t = np.asarray(t, dtype=float)
    if profile == "eq79":
        if rand is None:
            raise ValueError("seed_disturbance: profile 'eq79' needs rand (shape (..., 7))")
        if np.shape(rand) != t.shape + (7,):
            raise ValueError(f"seed_disturbance: rand must have shape {t.shape + (7,)} "
                             f"(got {np.shape(rand)})")
    elif profile != "eq78":
        raise ValueError(f"disturbance profile must be one of eq78, eq79 (got {profile!r})")
    A, c = _coefficients(profile, rand)
    basis = np.stack(np.broadcast_arrays(*_basis(profile, t)), axis=-1)
    return np.einsum("...b,...bj->...j", basis, A) + c


RAND_BLOCK = 1024  # hold periods per cached block of draws


@functools.lru_cache(maxsize=256)
def _rand_block(seed: int, block: int) -> np.ndarray:
    start = block * RAND_BLOCK
    return np.array([np.random.default_rng([seed, k]).random(7)
                     for k in range(start, start + RAND_BLOCK)])


def held_rand(seed: int, sample) -> np.ndarray:
    """The 7 rand(0, 1) values of hold period `sample` (int or int array, >= 0). Draws are
    cached per block of periods: a run's gains (`switching_gains`) and its source share
    them."""
    k = np.asarray(sample, dtype=np.int64)
    if np.any(k < 0):
        raise ValueError("held_rand: sample must be >= 0 (t >= 0)")
    flat = k.ravel()
    out = np.empty((flat.size, 7))
    for block in np.unique(flat // RAND_BLOCK):
        sel = flat // RAND_BLOCK == block
        out[sel] = _rand_block(int(seed), int(block))[flat[sel] - block * RAND_BLOCK]
    return out.reshape(k.shape + (7,))


def sample_index(t, hold_period: float):
    """The hold period containing time t (robust to t = k h in floating point)."""
    return np.floor(np.asarray(t, dtype=float) / hold_period + 1e-9).astype(np.int64)


def disturbance_profile_values(profile: str, t, num_joints: int, seed: int = 0,
                               hold_period: float = 1e-3) -> np.ndarray:
    """T_d at times t exactly as `DisturbanceSource` produces it (for plots and tests)."""
    t = np.asarray(t, dtype=float)
    _check_profile(profile, num_joints)
    if profile == "none":
        return np.zeros(t.shape + (num_joints,))
    rand = held_rand(seed, sample_index(t, hold_period)) if profile == "eq79" else None
    return seed_disturbance(profile, t, rand)


def _check_profile(profile: str, num_joints: int) -> None:
    if profile not in PROFILES:
        raise ValueError(f"disturbance profile must be one of {', '.join(PROFILES)} "
                         f"(got {profile!r})")
    want = PROFILES[profile]
    if want is not None and want != num_joints:
        raise ValueError(f"disturbance profile {profile} is for {want} joints; the plant has "
                         f"{num_joints}")


class DisturbanceSource(LeafSystem):
    """Outputs `generalized_force` = -T_d(t) (module doc) for the plant's
    applied-generalized-force input."""

    def __init__(self, profile: str, num_joints: int, seed: int = 0,
                 hold_period: float = 1e-3, scale: float = 1.0):
        LeafSystem.__init__(self)
        _check_profile(profile, num_joints)
        if not (math.isfinite(hold_period) and hold_period > 0.0):
            raise ValueError(f"hold_period must be > 0 s (got {hold_period!r})")
        if not (math.isfinite(scale) and scale >= 0.0):
            raise ValueError(f"scale must be a number >= 0 (got {scale!r})")
        self._profile, self._n, self._seed = profile, num_joints, int(seed)
        self._hold, self._scale = float(hold_period), float(scale)
        self._memo = (None, None)  # (block, its coefficients A): a lookup per hold
        if profile != "none":
            self._A, c = _coefficients(profile, np.zeros(7))
            self._c = -self._scale * c
        self.DeclareVectorOutputPort("generalized_force", num_joints, self._calc)

    def _coefficients_at(self, t):
        if self._profile == "eq78":
            return self._A
        k = math.floor(t / self._hold + 1e-9)  # sample_index, as disturbance_profile_values
        if k < 0:
            raise ValueError(f"DisturbanceSource: time must be >= 0 s (got {t!r})")
        block, i = divmod(k, RAND_BLOCK)
        if self._memo[0] != block:
            self._memo = (block, _coefficients("eq79", _rand_block(self._seed, block))[0])
        return self._memo[1][i]

    def _calc(self, context, output):
        # Evaluated at every plant step: a scalar basis times cached coefficients.
        if self._profile == "none":
            output.SetFromVector(np.zeros(self._n))
            return
        t = context.get_time()
        A = self._coefficients_at(t)
        basis = _basis(self._profile, t)
        value = basis[0] * A[0] if len(basis) == 1 else basis[0] * A[0] + basis[1] * A[1]
        output.SetFromVector(self._c - self._scale * value)

"""External joint disturbances of the dissertation (eq. 78, eq. 79) as a Drake source system.

Conventions (see docs/controllers.md):

* Sign: the dissertation's eq. 52 puts tau_d on the left-hand side, M qdd + C qd + g + tau_d = u,
  so the force *applied* to the plant is -T_d(t). `DisturbanceSource`'s output
  `generalized_force` is that applied force; connect it to the plant's
  `applied_generalized_force` input. `dissertation_disturbance` returns T_d itself.
* Units: the dissertation gives numbers only; we read them in SI (N on prismatic joints, N m on
  revolute ones), in joint order (extension, rotation, bend, ...).
* rand(0, 1) in eq. 79 is drawn per sample: one uniform [0, 1) value per joint for every
  hold period (default 1 ms, the control period), held in between. A single draw per run
  would make eq. 79 a deterministic scaled sinusoid, not a random disturbance; holding per
  period makes the signal independent of the plant's step and of how often Drake evaluates
  the port. The draw for period k is a pure function of (seed, k)
  (`numpy.random.default_rng([seed, k])`), so the source has no hidden state: re-running,
  cloning a context or evaluating out of order gives the same numbers.
* N modules: eq. 79 is printed for the two-module arm; `eq79_rows` reads it for any module
  count (module 2's rows repeat for every further module), eq. 78 is the single link's.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from pydrake.systems.framework import LeafSystem

PROFILES = ("none", "eq78", "eq79")

# Eq. 79, one row per joint of the dissertation's 7-DOF arm (module 1: extension, rotation, bend;
# module 2: the same; the end-effector): the coefficient of t sin 5t, of t sin t, whether
# rand(0, 1) multiplies it, and the constant.
_EQ79_ROWS = np.array([
    # t sin 5t, t sin t, rand?, constant
    [2.0, 0.0, 0.0, 0.01],
    [0.0, 1.0, 1.0, 0.0],
    [1.0, 0.0, 1.0, 0.01],
    [2.0, 0.0, 0.0, 0.01],
    [0.0, 1.0, 1.0, 0.01],
    [0.5, 0.0, 1.0, 0.01],
    [0.5, 0.0, 1.0, 0.01],
])


def eq79_rows(num_joints: int) -> np.ndarray:
    """Which of eq. 79's seven rows drives each joint of an N-module arm.

    The dissertation prints eq. 79 for its two-module arm only. We read it for N modules as: module
    1's three rows for module 1, module 2's three rows for every further module, the
    end-effector's row last; an arm of 3N joints has no end-effector row. The dissertation's arm
    (7 joints) gets exactly eq. 79.
    """
    modules, ee = divmod(num_joints, 3)
    if ee not in (0, 1) or modules < 1:
        raise ValueError(f"disturbance profile eq79 is for an EMRM of 3N or 3N + 1 joints "
                         f"(got {num_joints})")
    rows = [0, 1, 2] + [3, 4, 5] * (modules - 1) + [6] * ee
    return np.array(rows)


# T_d(t) = sum_b basis_b(t) A_b(rand) + c: eq. 78 on the basis (sin t), eq. 79 on
# (t sin 5t, t sin t). `dissertation_disturbance` and `DisturbanceSource` both evaluate this form.
def _basis(profile: str, t):
    if profile == "eq78":
        return (np.sin(t),)
    return (t * np.sin(5.0 * t), t * np.sin(t))


def _coefficients(profile: str, rand=None):
    """(A, c): A of shape rand.shape[:-1] + (basis, joints) (eq. 78: (1, 3)), c (joints,).
    For eq. 79 the joint count is rand's last axis (`eq79_rows`)."""
    if profile == "eq78":
        return np.array([[2.0, 1.0, 0.5]]), np.array([0.2, 0.1, 0.1])
    r = np.asarray(rand, dtype=float)
    table = _EQ79_ROWS[eq79_rows(r.shape[-1])]
    scale = np.where(table[:, 2] > 0.0, r, 1.0)  # (..., joints)
    A = np.stack([table[:, 0] * scale, table[:, 1] * scale], axis=-2)
    return A, table[:, 3].copy()


def dissertation_disturbance(profile: str, t, rand=None) -> np.ndarray:
    """T_d(t) of the dissertation, shape t.shape + (joints,). `rand` (t.shape + (joints,)) feeds
    eq. 79; rand = 1 gives its bound over every seed (each joint has one term, whose
    coefficient is non-negative)."""
    t = np.asarray(t, dtype=float)
    if profile == "eq79":
        if rand is None:
            raise ValueError("dissertation_disturbance: profile 'eq79' needs rand (shape "
                             "(..., joints))")
        if np.shape(rand)[:-1] != t.shape:
            raise ValueError(f"dissertation_disturbance: rand must have shape {t.shape} + "
                             f"(joints,) (got {np.shape(rand)})")
    elif profile != "eq78":
        raise ValueError(f"disturbance profile must be one of eq78, eq79 (got {profile!r})")
    A, c = _coefficients(profile, rand)
    basis = np.stack(np.broadcast_arrays(*_basis(profile, t)), axis=-1)
    return np.einsum("...b,...bj->...j", basis, A) + c


RAND_BLOCK = 1024  # hold periods per cached block of draws


@functools.lru_cache(maxsize=256)
def _rand_block(seed: int, block: int, num_joints: int) -> np.ndarray:
    start = block * RAND_BLOCK
    return np.array([np.random.default_rng([seed, k]).random(num_joints)
                     for k in range(start, start + RAND_BLOCK)])


def held_rand(seed: int, sample, num_joints: int = 7) -> np.ndarray:
    """The rand(0, 1) values (one per joint) of hold period `sample` (int or int array,
    >= 0). Period k draws `default_rng([seed, k]).random(num_joints)`, so the first 7
    joints of any arm see the same numbers as the dissertation's 7-DOF arm. Cached per block."""
    k = np.asarray(sample, dtype=np.int64)
    if np.any(k < 0):
        raise ValueError("held_rand: sample must be >= 0 (t >= 0)")
    flat = k.ravel()
    out = np.empty((flat.size, num_joints))
    for block in np.unique(flat // RAND_BLOCK):
        sel = flat // RAND_BLOCK == block
        out[sel] = _rand_block(int(seed), int(block), int(num_joints))[flat[sel] - block * RAND_BLOCK]
    return out.reshape(k.shape + (num_joints,))


def sample_index(t, hold_period: float):
    """The hold period containing time t (robust to t = k h in floating point)."""
    return np.floor(np.asarray(t, dtype=float) / hold_period + 1e-9).astype(np.int64)


def disturbance_profile_values(profile: str, t, num_joints: int, seed: int = 0,
                               hold_period: float = 1e-3) -> np.ndarray:
    """T_d at times t exactly as `DisturbanceSource` produces it (for plots and tests)."""
    t = np.asarray(t, dtype=float)
    check_profile(profile, num_joints)
    if profile == "none":
        return np.zeros(t.shape + (num_joints,))
    rand = (held_rand(seed, sample_index(t, hold_period), num_joints) if profile == "eq79"
            else None)
    return dissertation_disturbance(profile, t, rand)


def disturbance_bound(profile: str, t, num_joints: int) -> np.ndarray:
    """max over the times t of |T_d| per joint, for every seed at once (eq. 79 at rand = 1):
    what a controller may be designed for before the run (it never sees the draws)."""
    t = np.asarray(t, dtype=float)
    check_profile(profile, num_joints)
    if profile == "none":
        return np.zeros(num_joints)
    rand = np.ones(t.shape + (num_joints,)) if profile == "eq79" else None
    return np.abs(dissertation_disturbance(profile, t, rand)).max(axis=0)


def check_profile(profile: str, num_joints: int) -> None:
    """ValueError unless `profile` can drive an arm of `num_joints` joints."""
    if profile not in PROFILES:
        raise ValueError(f"disturbance profile must be one of {', '.join(PROFILES)} "
                         f"(got {profile!r})")
    if profile == "eq78" and num_joints != 3:
        raise ValueError(f"disturbance profile eq78 is the single link's (3 joints); the "
                         f"plant has {num_joints}")
    if profile == "eq79":
        eq79_rows(num_joints)


class DisturbanceSource(LeafSystem):
    """Outputs `generalized_force` = -T_d(t) (module doc) for the plant's
    applied-generalized-force input. With `period`, T_d(t mod period): a profile that
    grows with t (eq. 79) repeats a run of that length instead of growing without bound
    (`emrm live`, whose sessions have no set length)."""

    def __init__(self, profile: str, num_joints: int, seed: int = 0,
                 hold_period: float = 1e-3, scale: float = 1.0, period: float | None = None):
        LeafSystem.__init__(self)
        check_profile(profile, num_joints)
        if period is not None and not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"period must be > 0 s (got {period!r})")
        self._period = period
        if not (math.isfinite(hold_period) and hold_period > 0.0):
            raise ValueError(f"hold_period must be > 0 s (got {hold_period!r})")
        if not (math.isfinite(scale) and scale >= 0.0):
            raise ValueError(f"scale must be a number >= 0 (got {scale!r})")
        self._profile, self._n, self._seed = profile, num_joints, int(seed)
        self._hold, self._scale = float(hold_period), float(scale)
        self._memo = (None, None)  # (block, its coefficients A): a lookup per hold
        if profile != "none":
            self._A, c = _coefficients(profile, np.zeros(num_joints))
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
            self._memo = (block, _coefficients(
                "eq79", _rand_block(self._seed, block, self._n))[0])
        return self._memo[1][i]

    def _calc(self, context, output):
        # Evaluated at every plant step: a scalar basis times cached coefficients.
        if self._profile == "none":
            output.SetFromVector(np.zeros(self._n))
            return
        t = context.get_time()
        if self._period is not None:
            t = math.fmod(t, self._period)
        A = self._coefficients_at(t)
        basis = _basis(self._profile, t)
        value = basis[0] * A[0] if len(basis) == 1 else basis[0] * A[0] + basis[1] * A[1]
        output.SetFromVector(self._c - self._scale * value)


MAX_TABLE_VALUES = 400_000  # joints x samples: about 5 min of the dissertation's arm at 1 ms


def applied_disturbance_table(profile: str, num_joints: int, times, seed: int = 0,
                              hold_period: float = 1e-3, scale: float = 1.0) -> np.ndarray:
    """-scale T_d at `times` (shape (len(times), joints)), computed exactly as
    `DisturbanceSource` computes each value (the same operations in the same order)."""
    t = np.asarray(times, dtype=float)
    check_profile(profile, num_joints)
    if profile == "none":
        return np.zeros((t.size, num_joints))
    A0, c = _coefficients(profile, np.zeros(num_joints))
    c_applied = -float(scale) * c
    if profile == "eq78":
        A = np.broadcast_to(A0, (t.size,) + A0.shape)
    else:
        A = _coefficients("eq79", held_rand(seed, sample_index(t, hold_period), num_joints))[0]
    basis = _basis(profile, t)
    value = (basis[0][:, None] * A[:, 0] if len(basis) == 1
             else basis[0][:, None] * A[:, 0] + basis[1][:, None] * A[:, 1])
    return c_applied - float(scale) * value


def disturbance_trajectory_source(profile: str, num_joints: int, time_step: float,
                                  duration: float, seed: int = 0, hold_period: float = 1e-3,
                                  scale: float = 1.0):
    """The run's applied disturbance as a C++ `TrajectorySource`: a zero-order hold of
    its values at the plant's steps k time_step, k = 0 .. duration / time_step + 1 (the
    discrete plant reads its input only there), identical to `DisturbanceSource` at those
    times. None when the table would exceed MAX_TABLE_VALUES (use DisturbanceSource)."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    steps = int(math.ceil(duration / time_step - 1e-9)) + 2
    if steps * num_joints > MAX_TABLE_VALUES:
        return None
    t = np.arange(steps) * time_step
    values = applied_disturbance_table(profile, num_joints, t, seed, hold_period, scale)
    return TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, values.T))

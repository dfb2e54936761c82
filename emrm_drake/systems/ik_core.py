"""The OCA-IK's period (`OcaIk.step`) as one compiled function, for the IK's 100 Hz update
(`runtime.jit`: numba where installed, unless `EMRM_JIT=0`; `OcaIk.step_numpy` stays the
reference, and the tests hold the two to 1e-12).

The numpy step asks the nominal plant for its kinematics (Drake's C++, a pybind11 call
each); here the nominal arm's product of exponentials (`mechanics.kinematics`, which
tests/test_kinematics.py holds to Drake's plant) runs inside the compiled code, with the
pose errors, eq. 19's matrices and the bounded solve (`box_qp_core`), so one period is
one call out of Python.
"""

from __future__ import annotations

import math

import numpy as np

from emrm_drake.mechanics.lie_core import mul3, so3_exp, so3_log
from emrm_drake.runtime.jit import njit


@njit
def box_qp_core(A, b, lo, hi, at, max_iterations):
    """`box_qp_numpy`'s active-set method in loops numba compiles: (x, active, done);
    done False after `max_iterations` (the caller hands the problem to BVLS)."""
    n = b.shape[0]
    at = at.copy()
    x = np.empty(n)
    if not np.any(at != 0.0):
        x = np.linalg.solve(A, b)
        clear = True
        for i in range(n):
            if x[i] > hi[i]:
                at[i], clear = 1.0, False
            elif x[i] < lo[i]:
                at[i], clear = -1.0, False
        if clear:
            return x, at, True
    for _ in range(max_iterations):
        free = np.flatnonzero(at == 0.0)
        held = np.flatnonzero(at != 0.0)
        for i in range(n):
            x[i] = hi[i] if at[i] > 0.0 else lo[i]
        if free.size:
            m = free.size
            Af = np.empty((m, m))
            rhs = b[free] - A[free][:, held] @ x[held] if held.size else b[free].copy()
            for r in range(m):
                for c in range(m):
                    Af[r, c] = A[free[r], free[c]]
            x[free] = np.linalg.solve(Af, rhs)
            k, worst = -1, 1e-12
            for r in range(m):
                i = free[r]
                v = max(x[i] - hi[i], lo[i] - x[i])
                if v > worst:
                    k, worst = i, v
            if k >= 0:
                at[k] = 1.0 if x[k] > hi[k] else -1.0
                continue
        g = A @ x - b  # at hi optimal iff g <= 0; at lo iff g >= 0
        k, worst = -1, 1e-12
        for i in range(n):
            v = at[i] * g[i]  # > 0: held against the side the cost pulls away from
            if v > worst:
                k, worst = i, v
        if k < 0:
            return np.minimum(np.maximum(x, lo), hi), at, True
        at[k] = 0.0
    return x, at, False


# ------------------------------------------------------------------------- SO(3), SE(3)
@njit
def _mul4(A, B):
    """A B for 4x4 homogeneous transforms (last row 0 0 0 1), in loops: small products
    pay more for a BLAS call than for the arithmetic."""
    C = np.zeros((4, 4))
    for i in range(3):
        for j in range(4):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
        C[i, 3] += A[i, 3]
    C[3, 3] = 1.0
    return C


@njit
def _rotate(X, v):
    """The rotation block of a 4x4 X applied to a 3-vector."""
    out = np.empty(3)
    for i in range(3):
        out[i] = X[i, 0] * v[0] + X[i, 1] * v[1] + X[i, 2] * v[2]
    return out


@njit
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit
def _pose_error(X_d, X):
    """`oca_ik.pose_error`: [rotation vector of R_d R'; p_d - p]."""
    out = np.empty(6)
    out[:3] = so3_log(mul3(X_d[:3, :3], X[:3, :3].T))
    for i in range(3):
        out[3 + i] = X_d[i, 3] - X[i, 3]
    return out


@njit
def _apply_offset(X, offset):
    """`oca_ik.apply_offset`."""
    out = X.copy()
    out[:3, :3] = mul3(so3_exp(offset[:3]), X[:3, :3])
    for i in range(3):
        out[i, 3] = X[i, 3] + offset[3 + i]
    return out


@njit
def _exp_unit_twist(xi, theta):
    """exp([xi] theta) for a unit revolute or prismatic twist: Rodrigues' rotation and
    Modern Robotics' Prop. 3.25 translation, (I theta + (1 - c) W + (theta - s) W^2) v."""
    E = np.eye(4)
    wx, wy, wz = xi[0], xi[1], xi[2]
    vx, vy, vz = xi[3], xi[4], xi[5]
    if wx == 0.0 and wy == 0.0 and wz == 0.0:
        E[0, 3], E[1, 3], E[2, 3] = vx * theta, vy * theta, vz * theta
        return E
    s, c = math.sin(theta), math.cos(theta)
    W = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
    W2 = mul3(W, W)
    v = (vx, vy, vz)
    for i in range(3):
        t = 0.0
        for j in range(3):
            E[i, j] = (1.0 if i == j else 0.0) + s * W[i, j] + (1.0 - c) * W2[i, j]
            t += ((theta if i == j else 0.0) + (1.0 - c) * W[i, j]
                  + (theta - s) * W2[i, j]) * v[j]
        E[i, 3] = t
    return E


@njit
def _products(twists, q):
    """P[i] = exp(xi_1 q_1) ... exp(xi_i q_i), P[0] the identity: (n + 1, 4, 4)."""
    n = q.shape[0]
    P = np.empty((n + 1, 4, 4))
    P[0] = np.eye(4)
    for i in range(n):
        P[i + 1] = _mul4(P[i], _exp_unit_twist(twists[i], q[i]))
    return P


@njit
def _space_columns(twists, P, count):
    """The first `count` columns of the space Jacobian [omega; v] at P: Ad(P[i]) xi_i."""
    J = np.zeros((6, twists.shape[0]))
    for i in range(count):
        w = _rotate(P[i], twists[i, :3])
        v = _rotate(P[i], twists[i, 3:]) + _cross(P[i, :3, 3], w)
        J[:3, i] = w
        J[3:, i] = v
    return J


@njit
def tip_pose_and_jacobian_core(twists, home_tip, q):
    """The nominal tip pose (4x4) and its [omega; v_tip] world Jacobian at q: what
    `OcaIk.tip_pose_and_jacobian` asks Drake for."""
    n = q.shape[0]
    P = _products(twists, q)
    X = _mul4(P[n], home_tip)
    J = _space_columns(twists, P, n)
    p = X[:3, 3]
    for i in range(n):
        J[3:, i] = J[3:, i] + _cross(J[:3, i], p)
    return X, J


# --------------------------------------------------------------------------- one period
@njit
def ik_step_core(q_d, v_d, offset, X_d, V_d, q_m, X_m, sensed, at, posture, twists,
                 home_frames, home_tip, gains, limits, scalars):
    """`OcaIk.step_numpy` over arrays, few of them (numba's dispatch costs per argument):
    `sensed` (k, 8), one row per sensed pair in the order sensed: the arm body's index, the
    distance, the witness point in the body frame, the unit normal from the obstacle to
    the body; `posture` of length 0 for none; `gains` (2, 6): the task gain and the task
    weight; `limits` (3, n): lower, upper, vmax; `scalars`: `OcaIk._scalars`, in its
    order.
    Returns (q_d, v_d, a_d, offset, clearance, active tasks, active set, done, A, b, lo,
    hi, Jx, xdot, Jz, wz); done False: the bounded solve did not finish (BVLS's turn)."""
    n_bodies, alpha, calibration_desired = int(scalars[0]), scalars[1], scalars[2] > 0.5
    sensor_range, influence, weight_max = scalars[3], scalars[4], scalars[5]
    obstacle_gain, posture_gain, damping = scalars[6], scalars[7], scalars[8]
    dt, amax, max_iterations = scalars[9], scalars[10], int(scalars[11])
    period = scalars[12]  # what q_d integrates over (dt: what the rate bounds are for)
    task_gain, task_weight = gains[0], gains[1]
    lower, upper, vmax = limits[0], limits[1], limits[2]
    n = q_d.shape[0]
    X_nom, Jx = tip_pose_and_jacobian_core(twists, home_tip, q_d)
    k = sensed.shape[0]
    P_m = _products(twists, q_m) if k or not calibration_desired else np.empty((0, 4, 4))
    if calibration_desired:
        measured = _pose_error(X_m, X_nom)
    else:
        measured = _pose_error(X_m, _mul4(P_m[n], home_tip))
    offset = offset + alpha * (measured - offset)
    xdot = V_d + task_gain * _pose_error(X_d, _apply_offset(X_nom, offset))

    clearance = np.full(n_bodies, sensor_range)
    Jz = np.zeros((k, n))
    wz = np.zeros(k)
    zdot = np.zeros(k)
    active = 0
    if k:
        Js = _space_columns(twists, P_m, n)
        for r in range(k):
            i, d = int(sensed[r, 0]), sensed[r, 1]
            clearance[i] = min(d, sensor_range)
            x = min(max((influence - d) / (0.5 * influence), 0.0), 1.0)
            barrier = max(1.0, (0.5 * influence / max(d, 1e-4)) ** 2)
            w = weight_max * (x * x * (3.0 - 2.0 * x)) * barrier
            if w <= 0:
                continue
            X_B = _mul4(P_m[i], home_frames[i - 1])  # joint i - 1 moves body i
            p_W = _rotate(X_B, sensed[r, 2:5]) + X_B[:3, 3]
            u = sensed[r, 5:8]
            for j in range(i):  # the joints below body i move it
                Jv = Js[3:, j] + _cross(Js[:3, j], p_W)
                Jz[active, j] = -(u[0] * Jv[0] + u[1] * Jv[1] + u[2] * Jv[2])
            wz[active] = w
            zdot[active] = -obstacle_gain * (influence - d)
            active += 1
    Jz, wz, zdot = Jz[:active], wz[:active], zdot[:active]

    A = np.zeros((n, n))  # Jx' W Jx + damping^2 I, in loops (small: no BLAS call)
    b = np.zeros(n)
    for i in range(n):
        for j in range(n):
            t = 0.0
            for r in range(6):
                t += Jx[r, i] * (task_weight[r] * Jx[r, j])
            A[i, j] = t
        A[i, i] += damping ** 2
        t = 0.0
        for r in range(6):
            t += Jx[r, i] * (task_weight[r] * xdot[r])
        b[i] = t
    if posture.shape[0] and not np.isnan(posture[0]):
        rest = posture[n:] + posture_gain * (posture[:n] - q_d)
        rest = rest - np.linalg.pinv(Jx, rcond=1e-6) @ (Jx @ rest)
        b += damping ** 2 * rest
    if active:
        for i in range(n):
            for j in range(n):
                t = 0.0
                for r in range(active):
                    t += Jz[r, i] * (wz[r] * Jz[r, j])
                A[i, j] += t
            t = 0.0
            for r in range(active):
                t += Jz[r, i] * (wz[r] * zdot[r])
            b[i] += t
    lo = np.maximum(-vmax, (lower - q_d) / dt)
    hi = np.minimum(vmax, (upper - q_d) / dt)
    if np.isfinite(amax):
        lo = np.maximum(lo, np.minimum(v_d - amax * dt, hi))
        hi = np.minimum(hi, np.maximum(v_d + amax * dt, lo))
    qdot, at, done = box_qp_core(A, b, lo, hi, np.sign(at), max_iterations)
    return (q_d + qdot * period, qdot, (qdot - v_d) / period, offset, clearance, active, at,
            done,
            A, b, lo, hi, Jx, xdot, Jz, wz)

"""The SO(3) operations of `mechanics.lie` that the compiled cores (the planner's period,
`systems.field_core`, and the OCA-IK's, `systems.ik_core`) call, compiled (`runtime.jit`),
term for term as `lie` computes them."""

from __future__ import annotations

import math

import numpy as np

from emrm_drake.runtime.jit import njit

_NEAR_PI = 3.0  # rad: as `mechanics.lie`


@njit
def so3_log(R):
    """`mechanics.lie.so3_log`, term for term."""
    c = min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(c)
    wx, wy, wz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    out = np.empty(3)
    if angle < 1e-9:
        out[0], out[1], out[2] = 0.5 * wx, 0.5 * wy, 0.5 * wz
        return out
    if angle > _NEAR_PI:  # the axis from the symmetric part
        S = 0.5 * (R + R.T)
        for i in range(3):
            S[i, i] -= c
        k = 0
        for i in range(1, 3):
            if S[i, i] > S[k, k]:
                k = i
        axis = S[:, k] / math.sqrt((1.0 - c) * S[k, k])
        if axis[0] * wx + axis[1] * wy + axis[2] * wz < 0.0:
            axis = -axis
        return math.atan2(0.5 * math.sqrt(wx * wx + wy * wy + wz * wz), c) * axis
    f = angle / (2.0 * math.sin(angle))
    out[0], out[1], out[2] = f * wx, f * wy, f * wz
    return out


@njit
def so3_exp(w):
    """`mechanics.lie.so3_exp`, term for term."""
    x, y, z = w[0], w[1], w[2]
    angle = math.sqrt(x * x + y * y + z * z)
    R = np.eye(3)
    if angle < 1e-12:
        return R
    x, y, z = x / angle, y / angle, z / angle
    s, v = math.sin(angle), 1.0 - math.cos(angle)
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - v * (y * y + z * z), v * x * y - s * z, v * x * z + s * y
    R[1, 0], R[1, 1], R[1, 2] = v * x * y + s * z, 1.0 - v * (x * x + z * z), v * y * z - s * x
    R[2, 0], R[2, 1], R[2, 2] = v * x * z - s * y, v * y * z + s * x, 1.0 - v * (x * x + y * y)
    return R


@njit
def mul3(A, B):
    """A B for 3x3 matrices, in loops: a BLAS call costs more than the arithmetic."""
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C

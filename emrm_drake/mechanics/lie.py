"""Lie-group operations on SO(3) and SE(3) that the kinematics, the dynamics, the
planner and the OCA-IK share: skew matrices, the exponential and log maps, twists and
adjoints, in Drake's and Modern Robotics' [omega; v] ordering."""

from __future__ import annotations

import math

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) with skew(w) @ x = w x x."""
    w = np.asarray(w)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


_NEAR_PI = 3.0  # rad: above it `so3_log` reads the axis from R's symmetric part


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (|angle| <= pi): the log map of SO(3). Plain float arithmetic:
    the planner and the IK call it every period on one matrix."""
    R00, R01, R02 = float(R[0, 0]), float(R[0, 1]), float(R[0, 2])
    R10, R11, R12 = float(R[1, 0]), float(R[1, 1]), float(R[1, 2])
    R20, R21, R22 = float(R[2, 0]), float(R[2, 1]), float(R[2, 2])
    c = min(max((R00 + R11 + R22 - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(c)
    wx, wy, wz = R21 - R12, R02 - R20, R10 - R01
    if angle < 1e-9:
        return np.array([0.5 * wx, 0.5 * wy, 0.5 * wz])
    if angle > _NEAR_PI:
        # The antisymmetric part (2 sin(angle) axis) vanishes at pi, and the acos angle and
        # angle / sin(angle) lose digits on the way (1e-4 rad at pi - 1e-6): the axis from
        # the symmetric part, (R + R')/2 - c I = (1 - c) axis axis', its sign from the
        # antisymmetric part, the angle from atan2(sin, cos).
        S = 0.5 * (np.asarray(R, float) + np.asarray(R, float).T)
        S.flat[::4] -= c
        k = int(np.argmax(S.flat[::4]))
        axis = S[:, k] / math.sqrt((1.0 - c) * S[k, k])
        if axis[0] * wx + axis[1] * wy + axis[2] * wz < 0.0:
            axis = -axis
        return math.atan2(0.5 * math.sqrt(wx * wx + wy * wy + wz * wz), c) * axis
    f = angle / (2.0 * math.sin(angle))
    return np.array([f * wx, f * wy, f * wz])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """exp([w]) for one rotation vector (Rodrigues, I + sin K + (1 - cos) K^2 with K the
    unit axis' skew matrix), in plain float arithmetic: called every planner and IK
    period."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = x / angle, y / angle, z / angle
    s, v = math.sin(angle), 1.0 - math.cos(angle)
    return np.array([[1.0 - v * (y * y + z * z), v * x * y - s * z, v * x * z + s * y],
                     [v * x * y + s * z, 1.0 - v * (x * x + z * z), v * y * z - s * x],
                     [v * x * z - s * y, v * y * z + s * x, 1.0 - v * (x * x + y * y)]])


def exp_twist(twist: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """exp([xi] theta) for a unit twist (|omega| = 1, or omega = 0 and |v| = 1).

    twist: (..., 6), theta: (...) -> (..., 4, 4). Rodrigues' formula for the rotation and
    the closed form of Modern Robotics Prop. 3.25 for the translation.
    """
    twist = np.asarray(twist, dtype=float)
    theta = np.asarray(theta, dtype=float)
    w, v = twist[..., :3], twist[..., 3:]
    shape = np.broadcast_shapes(w.shape[:-1], theta.shape)
    W = skew(w)
    W2 = W @ W
    s, c = np.sin(theta)[..., None, None], np.cos(theta)[..., None, None]
    t = theta[..., None, None]
    revolute = (np.linalg.norm(w, axis=-1) > 0.5)[..., None, None]
    eye = np.eye(3)
    R = np.where(revolute, eye + s * W + (1 - c) * W2, eye)
    G = np.where(revolute, eye * t + (1 - c) * W + (t - s) * W2, eye * t)
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = np.einsum("...ij,...j->...i", G, np.broadcast_to(v, shape + (3,)))
    out[..., 3, 3] = 1.0
    return out


def adjoint(T: np.ndarray) -> np.ndarray:
    """Ad_T (..., 6, 6) for [omega; v] ordering: [[R, 0], [p^ R, R]]."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = skew(p) @ R
    return out


def inverse_pose(T: np.ndarray) -> np.ndarray:
    R, p = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out

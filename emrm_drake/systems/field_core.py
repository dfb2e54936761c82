"""The planner's compiled code (`runtime.jit`: numba where installed, unless `EMRM_JIT=0`):
the potential field's velocity (`field_velocity_core`, whose reference is
`planner.field_velocity`) over packed obstacles, and the whole period on the planner's
state groups (`planner_step_core`, whose reference is `planner.PotentialField.step`). The
tests hold each to its reference to 1e-12.

An obstacle shape takes part when its class names a `kernel` (an index into `_local_sdf`)
and `kernel_params` (up to four floats); the built-in ones do. A plug-in shape without a
kernel makes the planner keep the numpy path for the whole field: one shape's code is
then all it needs.
"""

from __future__ import annotations

import math

import numpy as np

from emrm_drake.mechanics.lie_core import mul3, so3_exp, so3_log
from emrm_drake.runtime.jit import njit

SPHERE, BOX, CYLINDER, CAPSULE = 0, 1, 2, 3  # the shapes `_local_sdf` knows
MAX_PARAMS = 4


class PackedObstacles:
    """The obstacles as arrays: kind (m,), rotation R (m, 3, 3) and centre c (m, 3) of the
    pose, rotated (m,) 0/1 (R is the identity: skipped, as `Obstacle.distance` does),
    params (m, 4)."""

    def __init__(self, obstacles):
        m = len(obstacles)
        self.kind = np.zeros(m, np.int64)
        self.R = np.tile(np.eye(3), (m, 1, 1))
        self.c = np.zeros((m, 3))
        self.rotated = np.zeros(m, np.int64)
        self.params = np.zeros((m, MAX_PARAMS))
        for j, ob in enumerate(obstacles):
            self.kind[j] = ob.kernel
            params = ob.kernel_params()
            self.params[j, :len(params)] = params
            pose = ob.pose
            self.c[j] = pose.translation()
            R = pose.rotation().matrix()
            if not np.array_equal(R, np.eye(3)):  # as `Obstacle.distance` skips it
                self.R[j], self.rotated[j] = R, 1

    @staticmethod
    def supports(obstacles) -> bool:
        """Whether every obstacle's shape has a compiled distance: its class names a
        kernel itself (a subclass of a built-in shape that does not may have changed the
        distance)."""
        return all(type(ob).__dict__.get("kernel") is not None for ob in obstacles)


@njit
def _local_sdf(kind, prm, x, y, z):
    """Signed distance and unit outward gradient of one point in the obstacle frame: the
    shapes' `local_distance`, term for term."""
    if kind == CAPSULE:
        half = 0.5 * prm[1]
        z = z - min(max(z, -half), half)
        kind = SPHERE
    if kind == SPHERE:
        n = math.sqrt(x * x + y * y + z * z)
        if n == 0.0:
            return n - prm[0], 0.0, 0.0, 1.0
        return n - prm[0], x / n, y / n, z / n
    if kind == BOX:
        p = (x, y, z)
        q0, q1, q2 = abs(x) - 0.5 * prm[0], abs(y) - 0.5 * prm[1], abs(z) - 0.5 * prm[2]
        a0, a1, a2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
        outside = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        top = max(q0, max(q1, q2))
        d = outside + min(top, 0.0)
        s0 = 1.0 if p[0] >= 0 else -1.0
        s1 = 1.0 if p[1] >= 0 else -1.0
        s2 = 1.0 if p[2] >= 0 else -1.0
        if outside > 0:
            return d, a0 * s0 / outside, a1 * s1 / outside, a2 * s2 / outside
        k = 0  # the nearest face: the first largest q, as argmax takes it
        if q1 > q0:
            k = 1
        if q2 > (q1 if k == 1 else q0):
            k = 2
        return d, s0 if k == 0 else 0.0, s1 if k == 1 else 0.0, s2 if k == 2 else 0.0
    # CYLINDER
    r, half = prm[0], 0.5 * prm[1]
    rho = math.sqrt(x * x + y * y)
    if rho == 0:
        ux, uy = 1.0, 0.0
    else:
        ux, uy = x / rho, y / rho
    qr, qz = rho - r, abs(z) - half
    out_r, out_z = max(qr, 0.0), max(qz, 0.0)
    outside = math.sqrt(out_r * out_r + out_z * out_z)
    d = outside + min(max(qr, qz), 0.0)
    if outside > 0:
        radial, axial = out_r / outside, out_z / outside
    else:
        radial, axial = (1.0 if qr > qz else 0.0), (1.0 if qr <= qz else 0.0)
    axial = axial * (1.0 if z >= 0 else -1.0)
    return d, radial * ux, radial * uy, axial


@njit
def _distance(kind, R, c, rotated, prm, j, px, py, pz):
    """`Obstacle.distance` of one world point to obstacle j: (d, gx, gy, gz)."""
    x, y, z = px - c[j, 0], py - c[j, 1], pz - c[j, 2]
    if rotated[j]:
        Rj = R[j]
        x, y, z = (x * Rj[0, 0] + y * Rj[1, 0] + z * Rj[2, 0],
                   x * Rj[0, 1] + y * Rj[1, 1] + z * Rj[2, 1],
                   x * Rj[0, 2] + y * Rj[1, 2] + z * Rj[2, 2])
    d, gx, gy, gz = _local_sdf(kind[j], prm[j], x, y, z)
    if rotated[j]:
        Rj = R[j]
        gx, gy, gz = (gx * Rj[0, 0] + gy * Rj[0, 1] + gz * Rj[0, 2],
                      gx * Rj[1, 0] + gy * Rj[1, 1] + gz * Rj[1, 2],
                      gx * Rj[2, 0] + gy * Rj[2, 1] + gz * Rj[2, 2])
    return d, gx, gy, gz


@njit
def _fraction(k, points):
    """np.linspace(0, 1, points)[k]."""
    if points == 1:
        return 0.0
    if k == points - 1:
        return 1.0
    return k * (1.0 / (points - 1))


@njit
def _tool_distance(kind, R, c, rotated, prm, j, p, tool, has_tool, points):
    """`planner.tool_distance`: the nearest of the tool's points (the first of equals)."""
    if not has_tool or points < 2:
        return _distance(kind, R, c, rotated, prm, j, p[0], p[1], p[2])
    best = (np.inf, 0.0, 0.0, 0.0)
    for k in range(points):
        f = _fraction(k, points)
        out = _distance(kind, R, c, rotated, prm, j, p[0] + f * tool[0], p[1] + f * tool[1],
                        p[2] + f * tool[2])
        if out[0] < best[0]:
            best = out
    return best


@njit
def _path_clear(kind, R, c, rotated, prm, j, p, goal, tool, has_tool, points, margin,
                samples_max):
    """`planner._path_clear`: the tool moved straight to the goal keeps the margin."""
    gx, gy, gz = goal[0] - p[0], goal[1] - p[1], goal[2] - p[2]
    length = math.sqrt(gx * gx + gy * gy + gz * gz)
    steps = min(max(4, math.ceil(length / max(0.5 * margin, 1e-6))), samples_max)
    tool_points = points if has_tool and points >= 2 else 1
    for i in range(1, steps + 1):
        f = _fraction(i, steps + 1)
        x, y, z = p[0] + f * gx, p[1] + f * gy, p[2] + f * gz
        for k in range(tool_points):  # the tip alone: t = 0
            t = _fraction(k, tool_points)
            d = _distance(kind, R, c, rotated, prm, j, x + t * tool[0], y + t * tool[1],
                          z + t * tool[2])[0]
            if not d > margin:
                return False
    return True


@njit
def field_velocity_core(p, goal, kind, R, c, rotated, prm, tool, has_tool, points,
                        attractive_gain, rho0, eta, margin, goal_aware, goal_distance,
                        clear_path, tangential_gain, samples_max, with_memory, tangents,
                        passed):
    """`planner.field_velocity`'s velocity: with `with_memory`, `tangents` (m, 3) and
    `passed` (m,) are updated in place as the FieldState's are. Returns (v, clearances)."""
    m = len(kind)
    v = np.empty(3)
    for i in range(3):
        v[i] = attractive_gain * (goal[i] - p[i])
    rep_sum = np.zeros(3)
    tan_sum = np.zeros(3)
    clearances = np.empty(m)
    g = goal - p
    gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
    g_norm = math.sqrt(gg)
    for j in range(m):
        d, nx, ny, nz = _tool_distance(kind, R, c, rotated, prm, j, p, tool, has_tool, points)
        rho = max(d - margin, 1e-4)
        clearances[j] = rho
        if rho >= rho0:
            if with_memory:
                tangents[j, 0] = tangents[j, 1] = tangents[j, 2] = 0.0
                passed[j] = 0.0
            continue
        k = eta * (1.0 / rho - 1.0 / rho0) / rho ** 2
        rx, ry, rz = k * nx, k * ny, k * nz
        if goal_aware:
            s2 = goal_distance ** 2
            sigma = gg / (gg + s2)
            U = 0.5 * eta * (1.0 / rho - 1.0 / rho0) ** 2
            rx, ry, rz = sigma * rx, sigma * ry, sigma * rz
            w = U * 2.0 * s2 / (gg + s2) ** 2
            rep_sum[0] += rx + w * g[0]
            rep_sum[1] += ry + w * g[1]
            rep_sum[2] += rz + w * g[2]
        else:
            rep_sum[0] += rx
            rep_sum[1] += ry
            rep_sum[2] += rz
        gn = g[0] * nx + g[1] * ny + g[2] * nz
        if gn >= 0.0:
            if with_memory:
                passed[j] = 1.0
            continue
        if with_memory and passed[j]:
            continue
        if clear_path and _path_clear(kind, R, c, rotated, prm, j, p, goal, tool, has_tool,
                                      points, margin, samples_max):
            if with_memory:
                passed[j] = 1.0
            continue
        if with_memory:
            px, py, pz = tangents[j, 0], tangents[j, 1], tangents[j, 2]
        else:
            px, py, pz = 0.0, 0.0, 0.0
        if px * px + py * py + pz * pz > 0.0:
            pn = px * nx + py * ny + pz * nz
            tx, ty, tz = px - pn * nx, py - pn * ny, pz - pn * nz
        else:
            tx, ty, tz = g[0] - gn * nx, g[1] - gn * ny, g[2] - gn * nz
        t_norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        if t_norm < 1e-6 * max(g_norm, 1e-9):  # `planner._fallback_tangent`
            a0, a1, a2 = abs(nx), abs(ny), abs(nz)
            e = 0
            if a1 < a0:
                e = 1
            if a2 < (a1 if e == 1 else a0):
                e = 2
            ex, ey, ez = (1.0 if e == 0 else 0.0), (1.0 if e == 1 else 0.0), \
                (1.0 if e == 2 else 0.0)
            tx, ty, tz = ny * ez - nz * ey, nz * ex - nx * ez, nx * ey - ny * ex
            t_norm = math.sqrt(tx * tx + ty * ty + tz * tz)
            tx, ty, tz = tx / t_norm, ty / t_norm, tz / t_norm
            t_norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        tx, ty, tz = tx / t_norm, ty / t_norm, tz / t_norm
        if with_memory:
            tangents[j, 0], tangents[j, 1], tangents[j, 2] = tx, ty, tz
        rep_norm = math.sqrt(rx * rx + ry * ry + rz * rz)
        tan_sum[0] += tangential_gain * rep_norm * tx
        tan_sum[1] += tangential_gain * rep_norm * ty
        tan_sum[2] += tangential_gain * rep_norm * tz
    for i in range(3):
        v[i] = v[i] + rep_sum[i] + tan_sum[i]
    return v, clearances


# --------------------------------------------------------------------------- one period
@njit
def _norm3(v):
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit
def _saturate3(v, limit):
    n = _norm3(v)
    return v if n <= limit else v * (limit / n)


@njit
def planner_step_core(p_ref, memory, p_meas, goal, kind, R, c, rotated, prm, params):
    """`planner.PotentialField.step` on the planner's state groups: `p_ref` (3) and
    `memory` ([R_ref row by row; tangents (3m); passed (m); stall timer; the goal held]),
    the measured tip position and `goal` ([p; R row by row]); `params`:
    `planner.step_params`, in its order. Returns the next (desired_position,
    spatial_velocity, status, memory) groups, the memory aimed at `goal`. Drake's
    `ProjectToRotationMatrix` (an SVD projection) as U V'."""
    (max_lag, replan_lag, tool_length, points, attractive_gain, rho0, eta, margin,
     goal_aware, goal_distance, clear_path, tangential_gain, samples_max, max_speed,
     orientation_gain, max_angular_speed, dt, goal_tolerance, stall_speed,
     stall_time) = (params[0], params[1], params[2], int(params[3]), params[4], params[5],
                    params[6], params[7], params[8] > 0.5, params[9], params[10] > 0.5,
                    params[11], int(params[12]), params[13], params[14], params[15],
                    params[16], params[17], params[18], params[19])
    m = kind.shape[0]
    R_ref = memory[:9].copy().reshape(3, 3)
    tangents = memory[9:9 + 3 * m].copy().reshape(m, 3)
    passed = memory[9 + 3 * m:9 + 4 * m].copy()
    stall_timer = memory[9 + 4 * m]
    goal_p = goal[:3].copy()
    goal_R = goal[3:].copy().reshape(3, 3)
    p = p_ref.copy()
    if max_lag > 0 and _norm3(p_meas - p) > replan_lag:
        p = p_meas.copy()
    tool = np.zeros(3)
    if tool_length > 0:
        for i in range(3):
            tool[i] = -tool_length * R_ref[i, 2]
    v, _ = field_velocity_core(p, goal_p, kind, R, c, rotated, prm, tool, tool_length > 0,
                               points, attractive_gain, rho0, eta, margin, goal_aware,
                               goal_distance, clear_path, tangential_gain, samples_max, True,
                               tangents, passed)
    v = _saturate3(v, max_speed)
    field_speed = _norm3(v)
    if max_lag > 0:
        lag = _norm3(p_meas - p)
        v = v * min(max(2.0 - lag / max_lag, 0.0), 1.0)
    omega = _saturate3(orientation_gain * so3_log(mul3(goal_R, R_ref.T.copy())),
                       max_angular_speed)
    p = p + v * dt
    U, _, Vt = np.linalg.svd(mul3(so3_exp(omega * dt), R_ref))
    R_ref = mul3(U, Vt)
    far = _norm3(goal_p - p) > goal_tolerance
    stall_timer = stall_timer + dt if far and field_speed < stall_speed else 0.0
    stalled = far and stall_timer >= stall_time
    spatial = np.empty(6)
    spatial[:3], spatial[3:] = omega, v
    status = np.array([1.0 if stalled else 0.0, _norm3(goal_p - p)])
    out = np.empty(memory.shape[0])
    out[:9] = R_ref.ravel()
    out[9:9 + 3 * m] = tangents.ravel()
    out[9 + 3 * m:9 + 4 * m] = passed
    out[9 + 4 * m] = stall_timer
    out[10 + 4 * m:] = goal
    return p, spatial, status, out

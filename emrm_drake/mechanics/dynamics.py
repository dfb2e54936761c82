"""Lie-group rigid-body dynamics (dissertation ch. IV, eq. 34-39; Park, Bobrow and Ploen 1995).

M(q) vdot + C(q, v) v + phi(q) + J_t(q)' F_t = tau (eq. 39) for any serial `Chain`, batched:
`inverse_dynamics` (recursive Newton-Euler, eq. 35-37, O(n)), `mass_matrix`,
`coriolis_matrix`, `gravity_forces` and `global_matrices` (the global form, eq. 38-39),
`bias_forces`, `forward_dynamics`. Conventions and the algorithm: docs/dynamics.md; the
dissertation's errata, numbered and cited below as "erratum N": docs/dynamics.md, "The
dissertation's errata in chapter IV".
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from emrm_drake.mechanics.lie import adjoint, inverse_pose, skew
from emrm_drake.arm.spec import GRAVITY as SPEC_GRAVITY, as_chain

GRAVITY = (0.0, 0.0, -SPEC_GRAVITY)  # m/s^2, Drake's default


# --------------------------------------------------------------------------- model


@dataclass(frozen=True)
class _Model:
    S: np.ndarray  # (n, 6) joint screws in the child body frame
    origins: np.ndarray  # (n, 3) child frame origin in the parent frame at q = 0
    K: np.ndarray  # (n, 3, 3) skew(axis) of revolute joints, 0 for prismatic ones
    K2: np.ndarray  # (n, 3, 3) K @ K
    slide: np.ndarray  # (n, 3) axis of prismatic joints, 0 for revolute ones
    origins_hat: np.ndarray  # (n, 3, 3) skew(origins)
    slide_hat: np.ndarray  # (n, 3, 3) skew(slide)
    J: np.ndarray  # (n, 6, 6) spatial inertia of the moving bodies about their frame origin
    adS: np.ndarray  # (n, 6, 6) ad_{S_i}
    tip_AdT: np.ndarray  # (6, 6) Ad(f_{n,n+1}^-1)': tip wrench into the last body frame
    reflected: np.ndarray  # (n,) actuator reflected inertia, rotor_inertia * gear_ratio^2


def spatial_inertia(mass: float, com, inertia) -> np.ndarray:
    """Eq. 34: the 6x6 inertia about a body frame's origin, [omega; v] ordering."""
    r = skew(np.asarray(com, dtype=float))
    J = np.zeros((6, 6))
    J[:3, :3] = np.asarray(inertia, dtype=float) - mass * r @ r
    J[:3, 3:] = mass * r
    J[3:, :3] = -mass * r
    J[3:, 3:] = mass * np.eye(3)
    return J


@lru_cache(maxsize=128)
def _model(spec):
    """(chain, _Model) of a spec; cached on the (frozen, hashable) spec itself because
    building and hashing a Chain costs more than a small arm's whole recursion."""
    chain = as_chain(spec)
    n = chain.num_dof
    S = np.zeros((n, 6))
    for i, joint in enumerate(chain.joints):
        if joint.parent != chain.bodies[i].name or joint.child != chain.bodies[i + 1].name:
            raise ValueError(f"{chain.name}: joint {joint.name} must join bodies[{i}] and "
                             f"bodies[{i + 1}] (a serial chain)")
        axis = np.asarray(joint.axis, dtype=float)
        if joint.kind == "revolute":
            S[i, :3] = axis
        elif joint.kind == "prismatic":
            S[i, 3:] = axis
        else:
            raise ValueError(f"joint {joint.name}: unsupported kind {joint.kind!r}")
    origins = np.array([j.origin for j in chain.joints], dtype=float)
    K = skew(S[:, :3])
    J = np.array([spatial_inertia(b.mass, b.com, b.inertia) for b in chain.bodies[1:]])
    tip = np.eye(4)
    tip[:3, 3] = chain.tip_offset
    tip_AdT = adjoint(inverse_pose(tip)).T.copy()
    model = _Model(S, origins, K, K @ K, S[:, 3:].copy(), skew(origins), skew(S[:, 3:]), J,
                   _ad(S), tip_AdT, chain.reflected_inertias)
    for a in vars(model).values():
        a.flags.writeable = False
    return chain, model


def _check(chain, name, x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[-1] != chain.num_dof:
        raise ValueError(f"{name} must have shape (..., {chain.num_dof}) for {chain.name} "
                         f"with {chain.num_dof} DOF (got {x.shape})")
    return x


def _check_vec(name, x, size) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape[-1:] != (size,) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be a finite vector of shape (..., {size}) (got {x.shape})")
    return x


def _table(*blocks):
    """Scatter table of a 6x6 matrix built from skew blocks: (row, col, source) triples
    say "skew(x[source:source + 3]) sits at rows row.., cols col..". Building ad_V this
    way is one gather and one scatter instead of a dozen small numpy calls."""
    flat, src, sign = [], [], []
    for r, c, k in blocks:
        for (i, j, a, sg) in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1),
                              (2, 0, 1, -1), (2, 1, 0, 1)):
            flat.append(6 * (r + i) + c + j)
            src.append(k + a)
            sign.append(sg)
    return np.array(flat), np.array(src), np.array(sign, dtype=float)


_AD = _table((0, 0, 0), (3, 3, 0), (3, 0, 3))  # [[w^, 0], [v^, w^]]
_BAR = _table((0, 0, 0), (0, 3, 3), (3, 0, 3))  # [[h^, l^], [l^, 0]]


def _build(x, table):
    flat, src, sign = table
    out = np.zeros(x.shape[:-1] + (36,))
    out[..., flat] = x[..., src] * sign
    return out.reshape(x.shape[:-1] + (6, 6))


def _ad(V: np.ndarray) -> np.ndarray:
    """ad_V (..., 6, 6) for twists V (..., 6): ad_X Y = [X, Y]."""
    return _build(V, _AD)


def _bar(P: np.ndarray) -> np.ndarray:
    """bar(P) (..., 6, 6), skew symmetric, with bar(J V) V = ad_V' J V for momenta P = J V."""
    return _build(P, _BAR)


def _rotations(m, q):
    """R_i(q_i) of f_{i-1,i} (Rodrigues; the identity for prismatic joints), (..., n, 3, 3)."""
    s, c = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
    return np.eye(3) + s * m.K + (1.0 - c) * m.K2


def _relative_poses(m, q) -> np.ndarray:
    """f_{i-1,i}(q_i) = Trans(origin_i) exp([S_i] q_i), shape (..., n, 4, 4)."""
    f = np.zeros(q.shape + (4, 4))
    f[..., :3, :3] = _rotations(m, q)
    f[..., :3, 3] = m.origins + m.slide * q[..., None]
    f[..., 3, 3] = 1.0
    return f


def _ad_inv_relative(m, q) -> np.ndarray:
    """Ad(f_{i-1,i}^-1) = [[R', 0], [-R' p^, R']], (..., n, 6, 6), without forming f."""
    Rt = np.swapaxes(_rotations(m, q), -1, -2)
    p_hat = m.origins_hat + m.slide_hat * q[..., None, None]
    out = np.zeros(q.shape + (6, 6))
    out[..., :3, :3] = Rt
    out[..., 3:, 3:] = Rt
    out[..., 3:, :3] = -Rt @ p_hat
    return out


# --------------------------------------------------------------------------- recursive


def inverse_dynamics(spec, q, v, vdot, gravity=GRAVITY, tip_wrench=None) -> np.ndarray:
    """tau = M vdot + C v + phi + J_t' F_t by the recursive Newton-Euler algorithm (eq. 35-37).

    q, v, vdot: (..., n) (leading axes broadcast); gravity: (3,) in m/s^2, world frame;
    tip_wrench: optional (..., 6) wrench [torque; force] the `ee_tip` frame exerts on the
    environment, in the `ee_tip` frame. Returns tau (..., n) in N m or N.
    """
    chain, m = _model(spec)
    q, v, vdot = (_check(chain, k, x) for k, x in (("q", q), ("v", v), ("vdot", vdot)))
    g = _check_vec("gravity", gravity, 3)
    if not q.shape == v.shape == vdot.shape or g.ndim > 1:
        shape = np.broadcast_shapes(q.shape, v.shape, vdot.shape, g.shape[:-1] + (1,))
        q, v, vdot = (np.broadcast_to(x, shape) for x in (q, v, vdot))
    shape = q.shape[:-1]

    # The loops run over the joint axis, moved to the front; each step is one batched
    # 6x6 product on (..., 6, 1) columns. Everything else is vectorised over the joints.
    Ad = np.moveaxis(_ad_inv_relative(m, q), -3, 0)  # (n, ..., 6, 6) Ad(f_{i-1,i}^-1)
    Sqd = np.moveaxis(m.S * v[..., None], -2, 0)[..., None]  # (n, ..., 6, 1)
    Sqdd = np.moveaxis(m.S * vdot[..., None], -2, 0)[..., None]

    n = chain.num_dof
    V = np.empty((n,) + shape + (6, 1))
    prev = np.zeros(shape + (6, 1))  # V_0 = 0: the base is fixed
    for i in range(n):  # eq. 36, velocities
        prev = V[i] = Ad[i] @ prev + Sqd[i]
    # S_i qdd_i + ad_{V_i} S_i qd_i (docs/dynamics.md, erratum 3), with ad_{V} S = -ad_S V
    # and ad_S constant
    lead = (n,) + (1,) * len(shape)
    adS = m.adS.reshape(lead + (6, 6))
    rhs = Sqdd - np.moveaxis(v, -1, 0)[..., None, None] * (adS @ V)

    A = np.empty((n,) + shape + (6, 1))
    prev = np.zeros(g.shape[:-1] + (6, 1))
    prev[..., 3:, 0] = -g  # Vdot_0 = [0; -g] (docs/dynamics.md, erratum 1)
    for i in range(n):  # eq. 36, accelerations
        prev = A[i] = Ad[i] @ prev + rhs[i]
    J = m.J.reshape(lead + (6, 6))
    P = J @ V  # momenta
    b = J @ A - _bar(P[..., 0]) @ V  # J Vdot - ad*_V (J V), as ad_V' P = bar(P) V

    AdT = np.swapaxes(Ad, -1, -2)
    F = np.empty((n,) + shape + (6, 1))
    prev = np.zeros(shape + (6, 1))
    if tip_wrench is not None:
        Ft = _check_vec("tip_wrench", tip_wrench, 6)
        prev = prev + m.tip_AdT @ Ft[..., None]
    for i in range(n - 1, -1, -1):  # eq. 37, forces back from the tip
        prev = F[i] = prev + b[i]
        prev = AdT[i] @ prev  # into the parent's frame (docs/dynamics.md, erratum 4)
    F = F[..., 0]  # (n, ..., 6)
    tau = np.moveaxis(np.einsum("i...j,ij->i...", F, m.S), 0, -1)  # tau_i = S_i' F_i
    return tau + m.reflected * vdot  # the geared motors' rotors (arm/spec.py, "Actuators")


def bias_forces(spec, q, v, gravity=GRAVITY) -> np.ndarray:
    """C(q, v) v + phi(q): what a computed-torque controller adds to M vdot (the
    dissertation's f_0)."""
    v = np.asarray(v, dtype=float)
    return inverse_dynamics(spec, q, v, np.zeros(v.shape), gravity)


def forward_dynamics(spec, q, v, tau, gravity=GRAVITY, tip_wrench=None) -> np.ndarray:
    """vdot = M^-1 (tau - C v - phi - J_t' F_t)."""
    chain = as_chain(spec)
    tau = _check(chain, "tau", tau)
    v = _check(chain, "v", v)
    rhs = tau - inverse_dynamics(chain, q, v, np.zeros(v.shape), gravity, tip_wrench)
    M = mass_matrix(chain, q)
    rhs = np.broadcast_to(rhs, np.broadcast_shapes(rhs.shape, M.shape[:-1]))
    return np.linalg.solve(M, rhs[..., None])[..., 0]


# --------------------------------------------------------------------------- global form


def _global(spec, q):
    """G's blocks (..., n, n, 6, 6), G_ij = Ad(f_{j,i}^-1) for i >= j, else 0;
    W = GS (..., n, 6, n), whose block row i is body i's Jacobian in its own frame; and
    P0's only block, Ad(f_{0,1}^-1)."""
    chain, m = _model(spec)
    q = _check(chain, "q", q)
    n = chain.num_dof
    f = _relative_poses(m, q)
    T = np.empty_like(f)  # body poses in the base frame, f_{0,i}
    acc = f[..., 0, :, :]
    T[..., 0, :, :] = acc
    for i in range(1, n):
        acc = acc @ f[..., i, :, :]
        T[..., i, :, :] = acc
    Ad_inv = adjoint(inverse_pose(T))  # Ad(f_{0,i}^-1)
    G = Ad_inv[..., :, None, :, :] @ adjoint(T)[..., None, :, :, :]
    G *= np.tril(np.ones((n, n)))[:, :, None, None]
    W = np.einsum("...ijab,jb->...iaj", G, m.S)
    return chain, m, G, W, Ad_inv[..., 0, :, :]


def _dense(G):
    """(..., n, n, 6, 6) blocks -> (..., 6n, 6n)."""
    n = G.shape[-3]
    return np.swapaxes(G, -3, -2).reshape(G.shape[:-4] + (6 * n, 6 * n))


def _quad(W, X):
    """sum_i W_i' X_i over bodies: S'G' (.) GS with the block-diagonal middle applied."""
    n = W.shape[-1]
    Wf = W.reshape(W.shape[:-3] + (6 * n, n))
    return np.swapaxes(Wf, -1, -2) @ X.reshape(X.shape[:-3] + (6 * n, X.shape[-1]))


def mass_matrix(spec, q) -> np.ndarray:
    """M(q) = S'G'JGS (eq. 39) + diag(reflected actuator inertia), (..., n, n), symmetric
    positive definite."""
    _, m, _, W, _ = _global(spec, q)
    M = _quad(W, m.J @ W)
    return 0.5 * (M + np.swapaxes(M, -1, -2)) + np.diag(m.reflected)


def coriolis_matrix(spec, q, v, form: str = "dissertation") -> np.ndarray:
    """C(q, v) (..., n, n) with C v the Coriolis and centrifugal forces (eq. 39).

    form "dissertation": C = S'G'(JG ad_Sqd Gamma + ad*_V J)GS, the dissertation's
    (docs/dynamics.md, erratum 5 for signs);
    form "skew": ad*_V J replaced by -bar(JV), so that Mdot - 2C is skew symmetric
    (docs/dynamics.md, erratum 7). Both give the same C v.
    """
    if form not in ("dissertation", "skew"):
        raise ValueError(f"coriolis_matrix: form must be 'dissertation' or 'skew' (got {form!r})")
    chain, m, G, W, _ = _global(spec, q)
    v = _check(chain, "v", v)
    n = chain.num_dof
    shape = np.broadcast_shapes(W.shape[:-3], v.shape[:-1])
    W = np.broadcast_to(W, shape + W.shape[-3:])
    G = np.broadcast_to(G, shape + G.shape[-4:])
    V = W @ v[..., None, :, None]  # (..., n, 6, 1): V = GS qd
    P = m.J @ V  # momenta
    # Gamma W: block i is Ad(f_{i-1,i}^-1) W_{i-1} = G_{i,i-1} W_{i-1}
    GammaW = np.zeros(W.shape)
    idx = np.arange(1, n)
    GammaW[..., 1:, :, :] = G[..., idx, idx - 1, :, :] @ W[..., :-1, :, :]
    Y = -_ad(m.S * v[..., None]) @ GammaW  # ad_Sqd Gamma W, ad_Sqd = diag(-ad_{S_i qd_i})
    Wdot = (_dense(G) @ Y.reshape(shape + (6 * n, n))).reshape(Y.shape)  # G ad_Sqd Gamma GS
    if form == "dissertation":
        X = m.J @ Wdot - np.swapaxes(_ad(V[..., 0]), -1, -2) @ (m.J @ W)
    else:
        X = m.J @ Wdot - _bar(P[..., 0]) @ W
    return _quad(W, X)


def gravity_forces(spec, q, gravity=GRAVITY) -> np.ndarray:
    """phi(q) = S'G'JGP0 Vdot0 with Vdot0 = [0; -g] (eq. 39; docs/dynamics.md,
    erratum 1), (..., n).

    On the left-hand side of eq. 33: phi = -tau_g of Drake's CalcGravityGeneralizedForces.
    """
    _, m, G, W, P0 = _global(spec, q)
    g = _check_vec("gravity", gravity, 3)
    Vdot0 = np.zeros(g.shape[:-1] + (6, 1))
    Vdot0[..., 3:, 0] = -g
    # P0 = column[Ad(f_{0,1}^-1), 0, ..., 0]: only G's first block column acts on it
    a = G[..., :, 0, :, :] @ (P0 @ Vdot0)[..., None, :, :]
    return _quad(W, m.J @ a)[..., 0]


def global_matrices(spec, q, v=None) -> dict:
    """Every matrix of eq. 38-39 at one state, dense: S (6n, n), G, Gamma, J, ad_Sqd,
    ad*_V (6n, 6n), P0 (6n, 6), Ir (n, n: the actuators' reflected inertia) and, with `v`,
    V (6n,). For reading and tests; the
    functions above never form the block-diagonal ones."""
    chain, m, Gb, W, P0b = _global(spec, q)
    if Gb.ndim != 4:
        raise ValueError("global_matrices: q must be a single configuration of shape (n,)")
    n = chain.num_dof
    eye = np.eye(n)
    S = np.einsum("ij,ia->iaj", eye, m.S).reshape(6 * n, n)
    J = _dense(np.einsum("ij,iab->ijab", eye, m.J))
    G = _dense(Gb)
    Gamma = np.zeros_like(G)
    for i in range(1, n):
        Gamma[6 * i:6 * i + 6, 6 * i - 6:6 * i] = Gb[i, i - 1]
    P0 = np.zeros((6 * n, 6))
    P0[:6] = P0b
    # the actuators' reflected inertia, which eq. 39 does not have: M = S'G'JGS + Ir
    out = {"S": S, "G": G, "Gamma": Gamma, "J": J, "P0": P0, "Ir": np.diag(m.reflected)}
    if v is not None:
        v = _check(chain, "v", v)
        V = G @ S @ v
        out["V"] = V
        out["ad_Sqd"] = _dense(np.einsum("ij,iab->ijab", eye, -_ad(m.S * v[:, None])))
        out["ad_V_star"] = _dense(np.einsum(
            "ij,iab->ijab", eye, -np.swapaxes(_ad(V.reshape(n, 6)), -1, -2)))
    return out

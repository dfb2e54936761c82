"""Product-of-exponentials kinematics (dissertation eq. 7-16), vectorised over batches, no Drake.

Twists are derived from the model's `Chain` (not transcribed from the dissertation's eq. 11,
which has sign and index errors): at q = 0 every joint frame is parallel to the world,
so joint i's unit twist in the space frame is

    revolute:  xi_i = [w_i; -w_i x p_i],   prismatic:  xi_i = [0; v_i]

with rows ordered [omega; v] (Modern Robotics and Drake), p_i the joint origin at q = 0.
Then g(q) = exp(xi_1 q_1) ... exp(xi_n q_n) g(0) (eq. 7) and the spatial Jacobian's
column i is Ad(exp(xi_1 q_1) ... exp(xi_{i-1} q_{i-1})) xi_i (eq. 15); its v rows are the
velocity of the body point that is passing through the world origin, as in Drake's
spatial velocity of a frame measured at the world origin.

Every function takes `q` of shape (..., n) and returns arrays with the same leading
batch shape.
"""

from __future__ import annotations

import numpy as np

from emrm_drake.arm.spec import as_chain, cached_on
from emrm_drake.mechanics.lie import adjoint, exp_twist, inverse_pose


def _twists_cached(chain):
    return cached_on(chain, "_poe", lambda: _poe_model(chain))


def _poe_model(chain):
    origins = chain.joint_origins_world
    twists = np.zeros((chain.num_dof, 6))
    for i, (joint, p) in enumerate(zip(chain.joints, origins)):
        axis = np.asarray(joint.axis, dtype=float)
        if joint.kind == "revolute":
            twists[i, :3] = axis
            twists[i, 3:] = -np.cross(axis, p)
        elif joint.kind == "prismatic":
            twists[i, 3:] = axis
        else:
            raise ValueError(f"joint {joint.name}: unsupported kind {joint.kind!r}")
    home_frames = np.tile(np.eye(4), (chain.num_dof, 1, 1))
    home_frames[:, :3, 3] = origins
    home_tip = np.eye(4)
    home_tip[:3, 3] = chain.tip_world
    revolute = np.array([j.kind == "revolute" for j in chain.joints])
    for a in (twists, home_frames, home_tip, revolute):
        a.flags.writeable = False
    return twists, home_frames, home_tip, revolute


def twists(spec) -> np.ndarray:
    """(n, 6) unit twists [omega; v] in the space frame at q = 0."""
    return _twists_cached(as_chain(spec))[0]


def home_tip_pose(spec) -> np.ndarray:
    """g_st(0): the `ee_tip` pose at q = 0 (eq. 12)."""
    return _twists_cached(as_chain(spec))[2]


def home_joint_frames(spec) -> np.ndarray:
    """(n, 4, 4): every joint frame (its child body's frame) at q = 0."""
    return _twists_cached(as_chain(spec))[1]


def check_q(chain, q) -> np.ndarray:
    """q as a float array of shape (..., the chain's dof), or a ValueError saying so."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != chain.num_dof:
        raise ValueError(f"q must have shape (..., {chain.num_dof}) for {chain.name} "
                         f"with {chain.num_dof} DOF (got {q.shape})")
    return q


def _prefix_products(spec, q):
    """exp(xi_1 q_1) ... exp(xi_i q_i) for i = 1..n, shape (..., n, 4, 4)."""
    chain = as_chain(spec)
    q = check_q(chain, q)
    S = _twists_cached(chain)[0]
    E = exp_twist(S, q)  # (..., n, 4, 4)
    out = np.empty_like(E)
    acc = E[..., 0, :, :]
    out[..., 0, :, :] = acc
    for i in range(1, chain.num_dof):
        acc = acc @ E[..., i, :, :]
        out[..., i, :, :] = acc
    return out


def forward_kinematics(spec, q) -> np.ndarray:
    """Pose of `ee_tip` in the world, (..., 4, 4) (dissertation eq. 7 and 13)."""
    P = _prefix_products(spec, q)
    return P[..., -1, :, :] @ home_tip_pose(spec)


def joint_frame_poses(spec, q) -> np.ndarray:
    """(..., n, 4, 4): pose in the world of every joint frame, which is its child body's
    frame (the base, welded at the identity, is not included)."""
    chain = as_chain(spec)
    P = _prefix_products(chain, q)
    return P @ _twists_cached(chain)[1]


def _space_jacobian_from(chain, P) -> np.ndarray:
    S = _twists_cached(chain)[0]
    J = np.empty(P.shape[:-3] + (6, chain.num_dof))
    J[..., :, 0] = S[0]
    if chain.num_dof > 1:
        Ad = adjoint(P[..., :-1, :, :])  # (..., n-1, 6, 6)
        J[..., :, 1:] = np.swapaxes(np.einsum("...kij,kj->...ki", Ad, S[1:]), -1, -2)
    return J


def space_jacobian(spec, q) -> np.ndarray:
    """Spatial Jacobian (..., 6, n), rows [omega; v] (dissertation eq. 15)."""
    chain = as_chain(spec)
    return _space_jacobian_from(chain, _prefix_products(chain, q))


def body_jacobian(spec, q) -> np.ndarray:
    """Body Jacobian (..., 6, n) in the `ee_tip` frame, rows [omega; v]: Ad(g^-1) J_s."""
    g, _, Js = pose_and_jacobians(spec, q)
    return adjoint(inverse_pose(g)) @ Js


def pose_and_jacobians(spec, q):
    """(tip pose, tip-point Jacobian, space Jacobian) from one product of exponentials:
    what an IK step needs, without computing the products three times."""
    chain = as_chain(spec)
    P = _prefix_products(chain, q)
    g = P[..., -1, :, :] @ _twists_cached(chain)[2]
    Js = _space_jacobian_from(chain, P)
    Jt = Js.copy()
    # v_tip = v_origin + omega x p_tip
    Jt[..., 3:, :] += np.cross(Js[..., :3, :], g[..., :3, 3][..., :, None], axis=-2)
    return g, Jt, Js


def tip_point_jacobian(spec, q) -> np.ndarray:
    """(..., 6, n): [omega; velocity of the `ee_tip` origin], both in the world frame.

    This is what a Cartesian controller usually wants (Drake's
    CalcJacobianSpatialVelocity at the tip point).
    """
    return pose_and_jacobians(spec, q)[1]

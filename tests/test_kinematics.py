import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from conftest import SPECS, random_q
from emrm_drake import ArmSpec
from emrm_drake.mechanics.kinematics import (body_jacobian, forward_kinematics,
                                             joint_frame_poses, space_jacobian,
                                             tip_point_jacobian, twists)
from emrm_drake.mechanics.lie import exp_twist, inverse_pose, so3_exp, so3_log
from emrm_drake.arm.plant import make_plant, tip_frame


@pytest.mark.parametrize("name", list(SPECS))
def test_poe_matches_drake(name, rng):
    spec = SPECS[name]
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    W, F = plant.world_frame(), tip_frame(plant)
    q = random_q(spec, rng, 200)
    g = forward_kinematics(spec, q)
    Js = space_jacobian(spec, q)
    Jt = tip_point_jacobian(spec, q)
    frames = joint_frame_poses(spec, q)
    bodies = [plant.GetBodyByName(b.name) for b in spec.chain().bodies[1:]]
    for k in range(len(q)):
        plant.SetPositions(ctx, q[k])
        X = plant.CalcRelativeTransform(ctx, W, F).GetAsMatrix4()
        np.testing.assert_allclose(g[k], X, atol=1e-9)
        # spatial velocity measured at the world origin: the point of F at -R^T p
        p_FWo = -X[:3, :3].T @ X[:3, 3]
        Jd = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, F, p_FWo, W, W)
        np.testing.assert_allclose(Js[k], Jd, atol=1e-9)
        Jd_tip = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, F,
                                                   np.zeros(3), W, W)
        np.testing.assert_allclose(Jt[k], Jd_tip, atol=1e-9)
        for body, T in zip(bodies, frames[k]):
            np.testing.assert_allclose(
                plant.EvalBodyPoseInWorld(ctx, body).GetAsMatrix4(), T, atol=1e-9)


@pytest.mark.parametrize("name", ["emrm2", "emrm3", "jpl", "link"])
def test_jacobians_match_central_differences(name, rng):
    spec = SPECS[name]
    h = 1e-6
    for q in random_q(spec, rng, 10):
        g = forward_kinematics(spec, q)
        Js, Jb = space_jacobian(spec, q), body_jacobian(spec, q)
        for i in range(len(q)):
            dq = np.zeros_like(q)
            dq[i] = h
            dg = (forward_kinematics(spec, q + dq) - forward_kinematics(spec, q - dq)) / (2 * h)
            spatial = dg @ inverse_pose(g)  # [xi_s] = gdot g^-1 (dissertation eq. 14)
            body = inverse_pose(g) @ dg  # [xi_b] = g^-1 gdot
            for hat, J in ((spatial, Js), (body, Jb)):
                vee = np.array([hat[2, 1], hat[0, 2], hat[1, 0], *hat[:3, 3]])
                np.testing.assert_allclose(J[:, i], vee, atol=1e-7)


def test_batches_and_shapes(rng):
    spec = ArmSpec()
    q = random_q(spec, rng, 24).reshape(2, 3, 4, 7)
    assert forward_kinematics(spec, q).shape == (2, 3, 4, 4, 4)
    assert space_jacobian(spec, q).shape == (2, 3, 4, 6, 7)
    assert joint_frame_poses(spec, q).shape == (2, 3, 4, 7, 4, 4)
    flat = forward_kinematics(spec, q.reshape(-1, 7))
    np.testing.assert_allclose(flat.reshape(2, 3, 4, 4, 4), forward_kinematics(spec, q))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 7\)"):
        forward_kinematics(spec, np.zeros(6))


def test_twists_are_derived_not_transcribed():
    # The dissertation's eq. 11 prints xi_3 = [l1 + l2, 0, 0, 0, 1, 0] in [v; omega] order; a
    # rotation about y through (0, 0, h) has v = -w x p = (-h, 0, 0): the sign is wrong.
    # Its xi_6 = [l1 + l2 + l4 + l5, ...] also omits l3; ours sits at 2 * 180 mm.
    S = twists(ArmSpec())
    np.testing.assert_allclose(S[2], [0, 1, 0, -0.180, 0, 0])
    np.testing.assert_allclose(S[5], [0, 1, 0, -0.360, 0, 0])
    np.testing.assert_allclose(S[6], [1, 0, 0, 0, 0.360, 0])  # seed prints [0 0 L 1 0 0]
    np.testing.assert_allclose(S[0], [0, 0, 0, 0, 0, 1])


def test_exp_twist_pure_translation_and_rotation():
    T = exp_twist(np.array([0, 0, 0, 0, 0, 1.0]), 0.02)
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.02])
    T = exp_twist(np.array([0, 0, 1.0, 0, 0, 0]), np.pi / 2)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("angles", [(0.0, 1e-6), (1e-6, 3.0), (3.0, np.pi - 1e-6),
                                    (np.pi - 1e-6, np.pi - 1e-12)], ids=str)
def test_so3_log_is_drakes_angle_axis(angles, rng):
    """The log map against Drake's RotationMatrix.ToAngleAxis to 1e-12 rad, near pi too
    (where the antisymmetric part vanishes and the axis comes from the symmetric part)."""
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RotationMatrix

    for _ in range(300):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = RotationMatrix(AngleAxis(rng.uniform(*angles), axis)).matrix()
        drake = RotationMatrix(R).ToAngleAxis()
        np.testing.assert_allclose(so3_log(R), drake.angle() * drake.axis(), rtol=0, atol=1e-12)


def test_so3_log_at_pi():
    for axis in (*np.eye(3), np.array([1.0, -2.0, 2.0]) / 3.0):
        R = so3_exp(np.pi * axis)
        w = so3_log(R)
        assert np.linalg.norm(w) == pytest.approx(np.pi, abs=1e-12)
        np.testing.assert_allclose(so3_exp(w), R, atol=1e-12)  # either sign is the rotation

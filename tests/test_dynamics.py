"""The Lie-group dynamics (emrm_drake.mechanics.dynamics) against Drake, finite differences and a
hand-computed case.

Relative error: max |ours - Drake| / scale with scale the largest |Drake| entry; for the
Coriolis term C v, which can vanish identically (the single 3-DOF link), scale is also at
least max|M| max|v|^2, the size such a term would have.
"""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from conftest import random_q
from emrm_drake import ArmSpec, SerpentineSpec
from emrm_drake.mechanics.dynamics import (bias_forces, coriolis_matrix, forward_dynamics,
                                 global_matrices, gravity_forces, inverse_dynamics,
                                 mass_matrix, spatial_inertia)
from emrm_drake.mechanics.kinematics import body_jacobian
from emrm_drake.arm.plant import make_plant, tip_frame, uncertain_arm

RTOL = 1e-8
STATES = 100

CASES = {
    "emrm1": ArmSpec(modules=1),
    "emrm2": ArmSpec(),
    "emrm4": ArmSpec(modules=4),
    "link": ArmSpec(modules=1, end_effector=None),  # the dissertation's eq. 77 single link
    "jpl": SerpentineSpec(),
    "emrm2_true_10pct": uncertain_arm(ArmSpec(), 0.10, seed=3).true_spec,
}


def random_state(spec, rng, count):
    q = random_q(spec, rng, count)
    vmax = spec.chain().velocity_limits
    v = rng.uniform(-2 * vmax, 2 * vmax, size=q.shape)
    vdot = rng.normal(scale=3.0, size=q.shape)
    return q, v, vdot


def assert_rel(ours, ref, scale=0.0, rtol=RTOL):
    scale = max(np.abs(ref).max(), scale)
    err = np.abs(ours - ref).max() / scale
    assert err <= rtol, f"relative error {err:.2e} > {rtol:.0e}"


@pytest.mark.parametrize("name", list(CASES))
def test_matches_drake(name, rng):
    spec = CASES[name]
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    q, v, vdot = random_state(spec, rng, STATES)
    tau = inverse_dynamics(spec, q, v, vdot)
    M = mass_matrix(spec, q)
    Cv = {form: np.einsum("kij,kj->ki", coriolis_matrix(spec, q, v, form=form), v)
          for form in ("dissertation", "skew")}
    phi = gravity_forces(spec, q)
    forces = MultibodyForces(plant)
    for k in range(STATES):
        plant.SetPositions(ctx, q[k])
        plant.SetVelocities(ctx, v[k])
        plant.CalcForceElementsContribution(ctx, forces)  # gravity
        assert_rel(tau[k], plant.CalcInverseDynamics(ctx, vdot[k], forces))
        Md = plant.CalcMassMatrix(ctx)
        assert_rel(M[k], Md)
        bias = plant.CalcBiasTerm(ctx)
        for form in Cv:
            assert_rel(Cv[form][k], bias, scale=np.abs(Md).max() * np.abs(v[k]).max() ** 2)
        assert_rel(phi[k], -plant.CalcGravityGeneralizedForces(ctx))


def test_every_arm_size_matches_drake(rng):
    """A few states for every size, with and without end-effector, EMRM and JPL."""
    specs = [cls(**{size: N}, **ee) for N in range(1, 11)
             for ee in ({}, {"end_effector": None})
             for cls, size in ((ArmSpec, "modules"), (SerpentineSpec, "links"))]
    assert len(specs) == 40
    for spec in specs:
        plant = make_plant(spec)
        ctx = plant.CreateDefaultContext()
        forces = MultibodyForces(plant)
        q, v, vdot = random_state(spec, rng, 3)
        tau, M = inverse_dynamics(spec, q, v, vdot), mass_matrix(spec, q)
        Cv = np.einsum("kij,kj->ki", coriolis_matrix(spec, q, v), v)
        for k in range(len(q)):
            plant.SetPositions(ctx, q[k])
            plant.SetVelocities(ctx, v[k])
            plant.CalcForceElementsContribution(ctx, forces)
            assert_rel(tau[k], plant.CalcInverseDynamics(ctx, vdot[k], forces))
            Md = plant.CalcMassMatrix(ctx)
            assert_rel(M[k], Md)
            assert_rel(Cv[k], plant.CalcBiasTerm(ctx),
                       scale=np.abs(Md).max() * np.abs(v[k]).max() ** 2)


@pytest.mark.parametrize("name", ["emrm2", "jpl"])
def test_forward_dynamics_matches_drake(name, rng):
    spec = CASES[name]
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    q, v, _ = random_state(spec, rng, 20)
    tau = rng.normal(size=q.shape)
    vdot = forward_dynamics(spec, q, v, tau)
    port = plant.get_applied_generalized_force_input_port()
    plant.get_actuation_input_port().FixValue(ctx, np.zeros(plant.num_actuators()))
    n = spec.num_dof
    for k in range(len(q)):
        plant.SetPositions(ctx, q[k])
        plant.SetVelocities(ctx, v[k])
        port.FixValue(ctx, tau[k])
        xdot = plant.EvalTimeDerivatives(ctx).CopyToVector()
        assert_rel(vdot[k], xdot[n:])
    np.testing.assert_allclose(inverse_dynamics(spec, q, v, vdot), tau, atol=1e-10)


@pytest.mark.parametrize("name", ["emrm2", "jpl"])
def test_tip_wrench_is_body_jacobian_transpose(name, rng):
    """Eq. 39's J_t' F_t: J_t = P_t G S is the body Jacobian at `ee_tip` (Drake's, and
    kinematics.body_jacobian)."""
    spec = CASES[name]
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    F = tip_frame(plant)
    q, v, vdot = random_state(spec, rng, 20)
    wrench = rng.normal(size=(len(q), 6))
    extra = (inverse_dynamics(spec, q, v, vdot, tip_wrench=wrench)
             - inverse_dynamics(spec, q, v, vdot))
    Jb = body_jacobian(spec, q)
    for k in range(len(q)):
        plant.SetPositions(ctx, q[k])
        Jd = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, F, np.zeros(3),
                                               plant.world_frame(), F)
        np.testing.assert_allclose(Jb[k], Jd, atol=1e-12)
        assert_rel(extra[k], Jd.T @ wrench[k])


def test_global_matrices_are_eq_38_39(rng):
    """The dense matrices of eq. 38 reproduce M, C, phi, and V is the bodies' twists."""
    spec = CASES["emrm2"]
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    n = spec.num_dof
    for q, v, _ in zip(*random_state(spec, rng, 5)):
        g = global_matrices(spec, q, v)
        S, G, Gamma, J, P0 = g["S"], g["G"], g["Gamma"], g["J"], g["P0"]
        I = np.eye(6 * n)
        np.testing.assert_allclose(G, np.linalg.inv(I - Gamma), atol=1e-12)
        np.testing.assert_allclose(G, sum(np.linalg.matrix_power(Gamma, k) for k in range(n)),
                                   atol=1e-12)
        assert np.all(np.linalg.matrix_power(Gamma, n) == 0)  # nilpotent
        M = S.T @ G.T @ J @ G @ S
        np.testing.assert_allclose(M, M.T, atol=1e-15)  # symmetric before any symmetrising
        np.testing.assert_allclose(M + g["Ir"], mass_matrix(spec, q), atol=1e-14)
        C = S.T @ G.T @ (J @ G @ g["ad_Sqd"] @ Gamma + g["ad_V_star"] @ J) @ G @ S
        np.testing.assert_allclose(C, coriolis_matrix(spec, q, v), atol=1e-14)
        Vdot0 = np.r_[0, 0, 0, 0, 0, 9.81]
        np.testing.assert_allclose(S.T @ G.T @ J @ G @ P0 @ Vdot0, gravity_forces(spec, q),
                                   atol=1e-13)
        plant.SetPositions(ctx, q)
        plant.SetVelocities(ctx, v)
        for i, body in enumerate(spec.chain().bodies[1:]):
            b = plant.GetBodyByName(body.name)
            R = plant.EvalBodyPoseInWorld(ctx, b).rotation().matrix()
            V = plant.EvalBodySpatialVelocityInWorld(ctx, b)
            np.testing.assert_allclose(g["V"][6 * i:6 * i + 6],
                                       np.r_[R.T @ V.rotational(), R.T @ V.translational()],
                                       atol=1e-12)


@pytest.mark.parametrize("name", ["emrm2", "emrm4", "jpl", "link"])
def test_mass_matrix_spd_and_passivity(name, rng):
    spec = CASES[name]
    q, v, _ = random_state(spec, rng, STATES)
    M = mass_matrix(spec, q)
    assert np.linalg.eigvalsh(M).min() > 0
    h = 1e-6
    Mdot = (mass_matrix(spec, q + h * v) - mass_matrix(spec, q - h * v)) / (2 * h)
    # v'Mdot v is of order max|M| max|v|^3 (M is a function of angles and metres)
    vmax = np.abs(v).max(axis=-1)
    Mmax = np.abs(M).max(axis=(-1, -2))
    scale = Mmax * vmax ** 3
    for form in ("dissertation", "skew"):
        N = Mdot - 2 * coriolis_matrix(spec, q, v, form=form)
        quad = np.einsum("ki,kij,kj->k", v, N, v)
        assert np.all(np.abs(quad) <= 1e-7 * scale), form
    N = Mdot - 2 * coriolis_matrix(spec, q, v, form="skew")
    sym = np.abs(N + np.swapaxes(N, -1, -2)).max(axis=(-1, -2))
    assert np.all(sym <= 1e-7 * Mmax * vmax)


def test_seed_coriolis_is_not_skew(rng):
    """Erratum 7 (docs/dynamics.md): the dissertation's C satisfies only v'(Mdot - 2C)v = 0."""
    spec = CASES["emrm2"]
    q, v, _ = random_state(spec, rng, 20)
    h = 1e-6
    Mdot = (mass_matrix(spec, q + h * v) - mass_matrix(spec, q - h * v)) / (2 * h)
    N = Mdot - 2 * coriolis_matrix(spec, q, v)
    sym = np.abs(N + np.swapaxes(N, -1, -2)).max(axis=(-1, -2))
    assert np.all(sym > 1e-3 * np.abs(Mdot).max(axis=(-1, -2)))


def test_single_link_by_hand(rng):
    """The dissertation's single 3-DOF link (eq. 77) in our geometry: the knuckle is the only body
    the bend moves, and it is a cylinder centred on the bend axis, so M is constant and
    diagonal (plus the actuators' reflected inertia), C v = 0 and only the extension feels
    gravity."""
    spec = CASES["link"]
    slider, tube, knuckle = spec.chain().bodies[1:]
    mass = slider.mass + tube.mass + knuckle.mass
    radius = knuckle.shape.size[0]
    I_tube, I_knuckle = tube.inertia, knuckle.inertia  # about the com, body axes
    expected = np.diag([mass, I_tube[2, 2] + I_knuckle[2, 2], 0.5 * knuckle.mass * radius ** 2])
    expected += np.diag([j.rotor_inertia * j.gear_ratio ** 2 for j in spec.chain().joints])
    q, v, vdot = random_state(spec, rng, 50)
    np.testing.assert_allclose(mass_matrix(spec, q), np.broadcast_to(expected, (50, 3, 3)),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(gravity_forces(spec, q),
                               np.broadcast_to([mass * 9.81, 0, 0], (50, 3)), atol=1e-13)
    np.testing.assert_allclose(bias_forces(spec, q, v, gravity=(0, 0, 0)), 0, atol=1e-14)
    np.testing.assert_allclose(inverse_dynamics(spec, q, v, vdot),
                               vdot @ expected + [mass * 9.81, 0, 0], rtol=1e-12, atol=1e-13)


def test_spatial_inertia_is_eq_34():
    """J about the frame origin = J about the com shifted by r (parallel axis theorem)."""
    m, r, I = 0.3, np.array([0.01, -0.02, 0.05]), np.diag([1e-4, 2e-4, 3e-4])
    J = spatial_inertia(m, r, I)
    np.testing.assert_allclose(J, J.T)
    np.testing.assert_allclose(J[:3, :3], I + m * (r @ r * np.eye(3) - np.outer(r, r)))
    # kinetic energy of a body turning about its frame origin at w: 1/2 w'(I + m r^2..)w
    w = np.array([0.3, -1.0, 2.0])
    vc = np.cross(w, r)
    assert np.isclose(0.5 * np.r_[w, 0, 0, 0] @ J @ np.r_[w, 0, 0, 0],
                      0.5 * w @ I @ w + 0.5 * m * vc @ vc)


def test_batches_broadcast_and_gravity_argument(rng):
    spec = CASES["emrm2"]
    q, v, vdot = random_state(spec, rng, 6)
    batched = inverse_dynamics(spec, q.reshape(2, 3, -1), v.reshape(2, 3, -1),
                               vdot.reshape(2, 3, -1))
    single = np.array([inverse_dynamics(spec, *x) for x in zip(q, v, vdot)])
    np.testing.assert_allclose(batched.reshape(6, -1), single, rtol=1e-13, atol=1e-14)
    # one configuration, many velocities
    tau = inverse_dynamics(spec, q[0], v, vdot)
    np.testing.assert_allclose(tau[2], inverse_dynamics(spec, q[0], v[2], vdot[2]), atol=1e-14)
    # gravity enters linearly, and phi is the zero-velocity inverse dynamics
    g = np.array([1.0, -2.0, -9.0])
    np.testing.assert_allclose(gravity_forces(spec, q, g),
                               inverse_dynamics(spec, q, 0 * v, 0 * v, gravity=g), atol=1e-13)
    np.testing.assert_allclose(gravity_forces(spec, q, 2 * g), 2 * gravity_forces(spec, q, g),
                               atol=1e-13)
    np.testing.assert_allclose(inverse_dynamics(spec, q, v, vdot)
                               - inverse_dynamics(spec, q, v, vdot, gravity=(0, 0, 0)),
                               gravity_forces(spec, q), atol=1e-13)
    assert np.abs(gravity_forces(spec, q)).max() > 1.0  # N: the arm weighs about 15 N


@pytest.mark.parametrize("call, message", [
    (lambda s: inverse_dynamics(s, np.zeros(6), np.zeros(7), np.zeros(7)), "q must have shape"),
    (lambda s: inverse_dynamics(s, np.zeros(7), np.zeros(7), np.zeros(8)), "vdot must"),
    (lambda s: inverse_dynamics(s, np.zeros(7), np.zeros(7), np.zeros(7), gravity=(0, 9.8)),
     "gravity must"),
    (lambda s: inverse_dynamics(s, np.zeros(7), np.zeros(7), np.zeros(7),
                                tip_wrench=np.zeros(3)), "tip_wrench must"),
    (lambda s: coriolis_matrix(s, np.zeros(7), np.zeros(7), form="christoffel"), "form must"),
    (lambda s: mass_matrix(s, np.zeros((3, 5))), "q must have shape"),
])
def test_bad_input_is_a_clear_error(call, message):
    with pytest.raises(ValueError, match=message):
        call(ArmSpec())


def test_appendix_entries_that_survived_ocr(rng):
    """The appendix's 7x7 M uses our joint order (extension, rotation, bend per module,
    then the end-effector revolute). The entries short enough to survive OCR hold:
    M11 = all moving mass, M44 = K19 = the mass above joint 4, M14 = K19 c3, M12 = M45 =
    M67 = 0, M77 = Ixx7 + m7 d^2 (d: the end-effector's com from the wrist axis; the
    dissertation writes L7/2). The dissertation has no actuator inertia: compare M less its
    reflected part."""
    spec = CASES["emrm2"]
    bodies = spec.chain().bodies
    total = sum(b.mass for b in bodies[1:])
    K19 = sum(b.mass for b in bodies[4:])  # module 2's slider, tube, knuckle; the ee
    ee = bodies[-1]
    q = random_q(spec, rng, 50)
    M = mass_matrix(spec, q) - np.diag(spec.chain().reflected_inertias)
    np.testing.assert_allclose(M[:, 0, 0], total, rtol=1e-12)
    np.testing.assert_allclose(M[:, 3, 3], K19, rtol=1e-12)
    np.testing.assert_allclose(M[:, 0, 3], K19 * np.cos(q[:, 2]), rtol=1e-12, atol=1e-15)
    for i, j in ((0, 1), (3, 4), (5, 6)):
        np.testing.assert_allclose(M[:, i, j], 0, atol=1e-15)
    np.testing.assert_allclose(M[:, 6, 6], ee.inertia[0, 0] + ee.mass * ee.com[2] ** 2,
                               rtol=1e-12)

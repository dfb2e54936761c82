import numpy as np
import pytest
from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint

from emrm_drake import ArmSpec, SerpentineSpec
from emrm_drake.arm.spec import MAX_MODULES
from emrm_drake.arm.plant import make_plant, tip_frame
from emrm_drake.arm.sdf import COMMITTED_MODELS, MODELS_DIR, spec_to_sdf


def test_default_arm_is_the_seeds():
    spec = ArmSpec()
    assert spec.modules == 2 and spec.num_dof == 7
    assert spec.nominal_length == pytest.approx(0.400)
    assert spec.max_length == pytest.approx(0.460)
    m = spec.module_specs[0]
    lo, hi = spec.extension_range
    assert (m.length + lo, m.length + hi) == pytest.approx((0.180, 0.210))


@pytest.mark.parametrize("n", range(1, MAX_MODULES + 1))
def test_module_counts_load_in_drake(n):
    spec = ArmSpec(modules=n)
    plant = make_plant(spec)
    assert plant.num_positions() == plant.num_velocities() == 3 * n + 1
    assert plant.num_actuators() == 3 * n + 1
    ctx = plant.CreateDefaultContext()
    X = plant.CalcRelativeTransform(ctx, plant.world_frame(), tip_frame(plant))
    np.testing.assert_allclose(X.translation(), [0, 0, 0.180 * n + 0.040], atol=1e-12)


def test_single_link_without_end_effector():
    spec = ArmSpec(modules=1, end_effector=None)
    assert spec.num_dof == 3
    assert make_plant(spec).num_positions() == 3


@pytest.mark.parametrize("bad", [0, 11, -1, 2.0, True, "2"])
def test_module_count_is_checked(bad):
    with pytest.raises(ValueError, match=r"ArmSpec.modules must be an integer in 1..10"):
        ArmSpec(modules=bad)


def test_joint_order_axes_and_limits_in_drake():
    spec = ArmSpec()
    plant = make_plant(spec)
    expected = []
    for i in (1, 2):
        expected += [(f"module{i}_extension", PrismaticJoint, [0, 0, 1], (0, 0.030)),
                     (f"module{i}_rotation", RevoluteJoint, [0, 0, 1], (-np.pi, np.pi)),
                     (f"module{i}_bend", RevoluteJoint, [0, 1, 0], (-np.pi / 4, np.pi / 4))]
    expected.append(("end_effector_rotation", RevoluteJoint, [1, 0, 0], (-np.pi / 4, np.pi / 4)))
    for k, (name, cls, axis, (lo, hi)) in enumerate(expected):
        joint = plant.GetJointByName(name)
        assert isinstance(joint, cls)
        assert joint.position_start() == k
        lower, upper = joint.position_lower_limits()[0], joint.position_upper_limits()[0]
        assert (lower, upper) == pytest.approx((lo, hi))
        np.testing.assert_allclose(joint.velocity_upper_limits(), [np.pi / 4])
        got_axis = joint.translation_axis() if cls is PrismaticJoint else joint.revolute_axis()
        np.testing.assert_allclose(got_axis, axis)


def test_every_body_has_geometry_and_valid_inertia():
    for spec in (ArmSpec(modules=3), SerpentineSpec()):
        for body in spec.chain().bodies:
            I = body.inertia
            assert body.mass > 0
            d = np.diag(I)
            assert np.all(d > 0)
            # triangle inequality of principal moments (what Drake checks)
            assert d[0] + d[1] >= d[2] and d[1] + d[2] >= d[0] and d[0] + d[2] >= d[1]


def test_committed_models_match_generator():
    for filename, spec in COMMITTED_MODELS.items():
        committed = (MODELS_DIR / filename).read_text()
        assert committed == spec_to_sdf(spec), (
            f"models/{filename} is stale: run `emrm models --write`")


def test_jpl_comparator():
    spec = SerpentineSpec()
    assert spec.num_dof == 7
    assert spec.nominal_length == pytest.approx(3 * 0.180 + 0.040)
    plant = make_plant(spec)
    assert plant.num_positions() == 7


def test_perturbed_is_seeded_bounded_and_consistent():
    spec = ArmSpec()
    a = spec.perturbed(0.05, np.random.default_rng(3))
    b = spec.perturbed(0.05, np.random.default_rng(3))
    c = spec.perturbed(0.05, np.random.default_rng(4))
    assert a == b and a != c
    pairs = [(getattr(m0, f), getattr(m1, f))
             for m0, m1 in zip(spec.module_specs, a.module_specs)
             for f in ("lower_length", "upper_length", "lower_mass", "upper_mass", "knuckle_mass")]
    pairs += [(spec.end_effector.length, a.end_effector.length),
              (spec.end_effector.mass, a.end_effector.mass)]
    ratios = np.array([p1 / p0 for p0, p1 in pairs])
    assert len(ratios) == 12
    assert np.all(np.abs(ratios - 1) <= 0.05) and np.any(np.abs(ratios - 1) > 0.01)
    assert len(set(np.round(ratios, 12))) == 12  # independent factors
    # inertias follow the scaled shape and mass: a box's I_xx scales with m * (w^2 + l^2)
    body0, body1 = spec.chain().bodies[1], a.chain().bodies[1]
    assert body1.inertia[0, 0] != pytest.approx(body0.inertia[0, 0])
    make_plant(a)  # a perturbed arm is still a valid Drake model


@pytest.mark.parametrize("fraction", [-0.01, 0.51, float("nan")])
def test_perturbed_fraction_is_checked(fraction):
    with pytest.raises(ValueError, match=r"fraction must be in \[0, 0.5\]"):
        ArmSpec().perturbed(fraction, np.random.default_rng(0))


def test_uncertain_arm_pair():
    from emrm_drake.arm.plant import uncertain_arm

    pair = uncertain_arm(ArmSpec(), 0.05, seed=7)
    assert pair.true_spec == uncertain_arm(ArmSpec(), 0.05, seed=7).true_spec
    assert pair.true_spec != pair.nominal_spec and pair.nominal_spec == ArmSpec()
    plant = pair.nominal_plant()
    assert plant.time_step() == 0 and plant.num_positions() == 7


def test_actuator_reflected_inertia_reaches_drake():
    # Drake adds rotor_inertia * gear_ratio^2 to M's diagonal: compare M with and without
    spec = ArmSpec()
    bare = ArmSpec(rotor_inertia=0.0)
    a, b = make_plant(spec), make_plant(bare)
    ca, cb = a.CreateDefaultContext(), b.CreateDefaultContext()
    q = np.array([0.01, 0.3, -0.2, 0.02, 1.0, 0.4, -0.3])
    a.SetPositions(ca, q)
    b.SetPositions(cb, q)
    diff = a.CalcMassMatrix(ca) - b.CalcMassMatrix(cb)
    expected = spec.chain().reflected_inertias
    np.testing.assert_allclose(diff, np.diag(expected), atol=1e-12)
    assert expected[0] == pytest.approx(1e-7 * (2 * np.pi / 0.002) ** 2)  # 2 mm-lead screw
    assert expected[1] == pytest.approx(1e-7 * 300 ** 2)

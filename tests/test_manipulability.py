import json
import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw

from conftest import random_q
from emrm_drake import ArmSpec, SerpentineSpec
from emrm_drake.analysis import manipulability as mn
from emrm_drake.analysis.manipulability import GOAL_POSITION, GOAL_RPY
from emrm_drake.cli import main
from emrm_drake.mechanics.kinematics import forward_kinematics


def test_scaled_translational_rows_are_finite_differences_of_the_tip(rng):
    spec = ArmSpec()
    R = spec.chain().velocity_limits
    for q in random_q(spec, rng, 5):
        J = mn.scaled_jacobian(spec, q)
        eps = 1e-6
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            dp = (forward_kinematics(spec, q + dq)[:3, 3] - forward_kinematics(spec, q - dq)[:3, 3])
            np.testing.assert_allclose(J[3:, i], dp / (2 * eps) * R[i], atol=1e-8)


def test_straight_arm_by_hand():
    # q = 0: the arm stands along z. Tip velocity columns (before scaling by r = pi/4):
    # extensions give z; bend 1 gives x * 0.22 m (tip 220 mm above it); bend 2 gives
    # x * 0.04 m; the end-effector revolute gives -y * 0.04 m; the axial joints none.
    spec = ArmSpec()
    r = spec.velocity_limit
    L_tip1 = spec.nominal_length - spec.module_specs[0].length
    L_ee = spec.end_effector.length
    e = mn.velocity_ellipsoids(spec, np.zeros(7))
    np.testing.assert_allclose(e["translational"]["semi_axes"],
                               r * np.array([math.sqrt(2), math.hypot(L_tip1, L_ee), L_ee]),
                               atol=1e-14)
    axes = np.abs(e["translational"]["axes"])
    np.testing.assert_allclose(axes, [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(e["rotational"]["semi_axes"], r * np.array([math.sqrt(2),
                               math.sqrt(2), 1.0]), atol=1e-14)
    m = mn.measures(spec, np.zeros(7))
    assert m["inverse_condition_number"] < 1e-15  # bend 1 straight: singular (Table 2)


def test_measures_definitions_and_batches(rng):
    spec = ArmSpec()
    q = random_q(spec, rng, 12).reshape(3, 4, 7)
    m = mn.measures(spec, q)
    J = mn.scaled_jacobian(spec, q)
    assert m["singular_values"].shape == (3, 4, 6)
    np.testing.assert_allclose(m["yoshikawa"], np.sqrt(np.linalg.det(J @ np.swapaxes(J, -1, -2))),
                               rtol=1e-9)
    assert np.all(m["condition_number"] >= 1.0)
    np.testing.assert_allclose(m["condition_number"] * m["inverse_condition_number"], 1.0)
    e = mn.velocity_ellipsoids(spec, q)
    # every unit normalised-rate vector maps inside the translational ellipsoid, and the
    # first right singular vector reaches its major semi-axis
    Jv = J[0, 0, 3:]
    A_inv = np.linalg.inv(Jv @ Jv.T)
    u = rng.normal(size=(200, 7))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = u @ Jv.T
    assert np.all(np.einsum("ki,ij,kj->k", v, A_inv, v) <= 1 + 1e-9)
    vmax = e["translational"]["axes"][0, 0][:, 0] * e["translational"]["semi_axes"][0, 0, 0]
    assert vmax @ A_inv @ vmax == pytest.approx(1.0)
    np.testing.assert_allclose(e["translational"]["quadratic_form_diagonal"][0, 0], np.diag(A_inv))


def test_rpy_matches_drake():
    for rpy in [(0.2, 0.4, 0.25), (-1.0, 0.3, 2.0)]:
        np.testing.assert_allclose(mn.rpy_matrix(rpy),
                                   RollPitchYaw(*rpy).ToRotationMatrix().matrix(), atol=1e-15)


def test_solve_pose_recovers_a_reachable_pose(rng):
    spec = ArmSpec()
    q_true = random_q(spec, rng, 1)[0]
    g = forward_kinematics(spec, q_true)
    rpy = RollPitchYaw(g[:3, :3]).vector()
    q, (ep, er) = mn.solve_pose(spec, g[:3, 3], rpy, q0=q_true + 0.05)
    assert ep < 1e-9 and er < 1e-9


def test_case_study_goal_is_out_of_reach_by_geometry():
    # The wrist (last bend axis) sits ee_length behind the tip along the goal's z axis.
    # Module 1 cannot leave the z axis, so the wrist is at (0, 0, L1) + L2 u with
    # L1, L2 <= 210 mm: the smallest L2 that reaches it, with L1 = 210 mm, exceeds 210 mm.
    spec = ArmSpec()
    wrist = np.array(GOAL_POSITION) - spec.end_effector.length * mn.rpy_matrix(GOAL_RPY)[:, 2]
    Lmax = spec.module_specs[0].length + spec.extension_range[1]
    need = math.hypot(math.hypot(wrist[0], wrist[1]), wrist[2] - Lmax)
    assert need > Lmax + 1e-3
    q, (ep, er) = mn.solve_pose(spec, GOAL_POSITION, GOAL_RPY)
    assert ep > 1e-3  # the best compromise misses by millimetres
    assert ep < 5e-3 and er < 1e-2


def test_dissertation_eq30_candidates_are_consistent():
    spec = ArmSpec()
    q = np.array([0, math.pi / 8, math.pi / 6, 0, math.pi / 8, math.pi / 6, math.pi / 8])
    c = mn.dissertation_eq30_candidates(spec, q)
    assert c["condition_number_m"] >= 1 and 0 < c["inverse_condition_number_m"] <= 1
    assert c["inverse_condition_number_JJt_m"] == pytest.approx(c["inverse_condition_number_m"] ** 2)
    assert c["inverse_condition_number_mm"] < c["inverse_condition_number_m"]


def test_workspace_map_and_jpl():
    w = mn.workspace_map(SerpentineSpec(), samples=4000, bins=10)
    for k, m in w["maps"].items():
        assert m.shape == (10, 10)
        assert np.isfinite(m).sum() > 10
        assert np.nanmax(m) == pytest.approx(w["overall"][k]["max"])


def test_cli_manipulability(tmp_path):
    out = tmp_path / "m"
    q = ["0.01", "0.3", "0.2", "0.0", "-0.4", "0.5", "0.1"]
    assert main(["manipulability", "--samples", "3000", "--ik-starts", "2", "--q", *q,
                 "--out", str(out)]) == 0
    data = json.loads((out / "manipulability.json").read_text())
    assert data["at_q"]["q"] == [float(x) for x in q]
    g = data["goal_pose"]
    assert g["position_error_m"] > 1e-3
    assert 0 < g["inverse_condition_number"] <= 1
    assert (out / "manipulability_map.png").stat().st_size > 0


def test_cli_manipulability_bad_q(capsys):
    assert main(["manipulability", "--q", "0", "0"]) == 2
    assert "--q must give 7 values" in capsys.readouterr().err
    assert main(["manipulability", "--q", "0.5", "0", "0", "0", "0", "0", "0"]) == 2
    assert "module1_extension must be in [0, 0.03] m" in capsys.readouterr().err

import json

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from conftest import random_q
from emrm_drake import ArmSpec
from emrm_drake.analysis import singularity as sg
from emrm_drake.cli import main
from emrm_drake.mechanics.kinematics import tip_point_jacobian
from emrm_drake.arm.plant import make_plant, tip_frame


def _drake_rank(spec, q):
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, tip_frame(plant),
                                          np.zeros(3), plant.world_frame(), plant.world_frame())
    J[3:] /= spec.nominal_length
    s = np.linalg.svd(J, compute_uv=False)
    return int(np.sum(s > 1e-8 * s[0]))


def test_bend1_straight_is_singular_because_axes_coincide(rng):
    spec = ArmSpec()
    q = random_q(spec, rng, 50)
    q[:, 2] = 0.0
    J = tip_point_jacobian(spec, q)
    np.testing.assert_allclose(J[:, :, 0], J[:, :, 3], atol=1e-15)  # both extensions along z
    np.testing.assert_allclose(J[:, :, 1], J[:, :, 4], atol=1e-15)  # both axial joints on z
    assert np.all(sg.is_singular(spec, q))
    assert _drake_rank(spec, q[0]) == 5


def test_random_configurations_are_not_singular(rng):
    spec = ArmSpec()
    q = random_q(spec, rng, 2000)
    ratio = sg.singular_ratio(spec, q)
    # Inside the limits the arm nears a singularity only as bend 1 straightens: the ratio
    # stays above a fixed multiple of |theta_3| (measured: >= 0.061 |theta_3| over 2e5 q).
    assert np.all(ratio > 0.03 * np.abs(q[:, 2]))
    assert np.median(ratio) > 1e6 * sg.SINGULAR_TOL
    assert _drake_rank(spec, q[0]) == 6


def test_table2_rows():
    rows = {r["row"]: r for r in sg.check_table2(ArmSpec(), count=40)}
    for row in (1, 2, 3, 4, 5, 6, 8, 9):
        assert rows[row]["verdict"] == "singular", rows[row]
    for row in (10, 11, 12):
        assert rows[row]["verdict"] == "not singular", rows[row]
        assert rows[row]["min_ratio"] > 1e3 * sg.SINGULAR_TOL
    assert rows[7]["verdict"] == "no real configuration"
    # only rows 2 and 3 can be reached inside the joint limits
    inside = [r for r, e in rows.items() if e["within_limits_fraction"]]
    assert inside == [2, 3]


def test_table2_matches_its_own_samples(rng):
    spec = ArmSpec()
    q = sg.sample_row(spec, 2, 5, rng)
    for qi in q:
        assert 2 in sg.table2_matches(spec, qi)
    q_generic = np.array([0.01, 0.3, 0.0, 0.0, 0.2, 0.1, 0.0])
    assert sg.is_singular(spec, q_generic)
    assert sg.table2_matches(spec, q_generic) == []  # singular, yet no row lists it


def test_search_inside_limits_finds_only_bend1_straight():
    found = sg.search(ArmSpec(), starts=3, seed=1)
    assert all(f["singular"] for f in found)
    assert {f["family"] for f in found} == {"bend1 straight (theta_3 = 0)"}
    assert all(f["within_limits"] for f in found)


def test_table_requires_the_dissertations_arm():
    with pytest.raises(ValueError, match="Table 2 is written for the dissertation's 2-module"):
        sg.sample_row(ArmSpec(modules=3), 1, 2, np.random.default_rng(0))


def test_cli_singularities(tmp_path):
    out = tmp_path / "s"
    assert main(["singularities", "--samples", "5", "--starts", "1", "--out", str(out)]) == 0
    data = json.loads((out / "singularities.json").read_text())
    assert len(data["table2"]) == 12
    md = (out / "table2.md").read_text()
    assert md.count("\n| ") >= 12 and "bend1 straight" in md

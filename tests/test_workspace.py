import json
import math

import numpy as np
import pytest

from conftest import SPECS, random_q
from emrm_drake import ArmSpec, SerpentineSpec
from emrm_drake.analysis import link_study as ls
from emrm_drake.analysis import tip_sampling as ts
from emrm_drake.analysis import voxels as vx
from emrm_drake.analysis import workspace as ws
from emrm_drake.cli import main
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.arm.spec import Body, Chain, Joint, Shape
from emrm_drake.arm.plant import make_plant, tip_frame


def _chain(joints, tip=(0.0, 0.0, 0.0)):
    """A kinematic test chain (bodies only carry names)."""
    body = lambda n: Body(n, 1.0, Shape("box", (0.01, 0.01, 0.01), (0, 0, 0)), (1, 1, 1, 1))
    bodies = [body("base")] + [body(f"b{i}") for i in range(len(joints))]
    js = [Joint(f"j{i}", kind, bodies[i].name, bodies[i + 1].name, origin, axis, lo, hi, 1.0, 1.0)
          for i, (kind, origin, axis, lo, hi) in enumerate(joints)]
    return Chain("test", tuple(bodies), tuple(js), tip)


def _box(x=(0.0, 0.1), y=(0.0, 0.1), z=(0.0, 0.1)):
    return _chain([("prismatic", (0, 0, 0), (1, 0, 0), *x), ("prismatic", (0, 0, 0), (0, 1, 0), *y),
                   ("prismatic", (0, 0, 0), (0, 0, 1), *z)])


@pytest.mark.parametrize("name", sorted(SPECS))
def test_tip_positions_match_forward_kinematics(name, rng):
    spec = SPECS[name]
    q = random_q(spec, rng, 500)
    np.testing.assert_allclose(ts.tip_positions(spec, q), forward_kinematics(spec, q)[:, :3, 3],
                               atol=1e-14)


def test_tip_positions_general_axes_take_the_rodrigues_path(rng):
    a = np.array([0.0, 0.6, 0.8])
    b = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    chain = _chain([("revolute", (0, 0, 0.1), tuple(a), -2, 2),
                    ("prismatic", (0.05, 0, 0.1), tuple(b), 0, 0.1),
                    ("revolute", (0, 0.02, 0.1), (0, 0, -1), -3, 3)], tip=(0.01, 0.0, 0.05))
    q = rng.uniform(chain.lower_limits, chain.upper_limits, size=(200, 3))
    np.testing.assert_allclose(ts.tip_positions(chain, q), forward_kinematics(chain, q)[:, :3, 3],
                               atol=1e-14)


@pytest.mark.parametrize("spec", [ArmSpec(), SerpentineSpec()], ids=["emrm", "jpl"])
def test_tip_positions_match_drake(spec, rng):
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    q = random_q(spec, rng, 20)
    p = ts.tip_positions(spec, q)
    for qi, pi in zip(q, p):
        plant.SetPositions(ctx, qi)
        np.testing.assert_allclose(tip_frame(plant).CalcPoseInWorld(ctx).translation(), pi,
                                   atol=1e-14)


def test_box_volume_is_exact_and_converged():
    # A Cartesian 0.1 m cube whose faces lie on voxel boundaries: 20^3 voxels of 5 mm.
    # uniform sampling: samples on the bound faces would mark the voxels beyond them
    r = ws.reachable_workspace(_box(), 200_000, 0.005, chunk=50_000, bounds_fraction=0.0)
    assert r.volume_m3 == pytest.approx(1e-3, rel=1e-12)
    assert r.converged
    assert r.samples == 200_000
    np.testing.assert_allclose(r.bbox_min_m, 0, atol=1e-4)
    np.testing.assert_allclose(r.bbox_max_m, 0.1, atol=1e-4)
    vols = [v for _, v in r.convergence]
    assert vols == sorted(vols) and [s for s, _ in r.convergence][-1] == 200_000


def test_annulus_volume_within_its_boundary_layer():
    # rotation about z, then radial and vertical strokes: an annular cylinder of volume
    # pi (b^2 - a^2) h, swept uniformly in angle.
    a, b, h = 0.05, 0.12, 0.08
    chain = _chain([("revolute", (0, 0, 0), (0, 0, 1), -math.pi, math.pi),
                    ("prismatic", (a, 0, 0), (1, 0, 0), 0, b - a),
                    ("prismatic", (0, 0, 0), (0, 0, 1), 0, h)])
    r = ws.reachable_workspace(chain, 2_000_000, 0.005)
    exact = math.pi * (b * b - a * a) * h
    assert abs(r.volume_m3 - exact) < r.boundary_layer_m3
    assert r.volume_coarse_m3 > r.volume_m3  # coarse voxels only add boundary
    assert r.rotational_symmetry > 0.99
    assert r.mirror_symmetry_xz > 0.99 and r.mirror_symmetry_yz > 0.99


def test_symmetry_indices_separate_symmetric_from_not():
    centred = ws.reachable_workspace(_box((-0.05, 0.05), (-0.05, 0.05)), 300_000, 0.005)
    assert centred.mirror_symmetry_xz > 0.99 and centred.mirror_symmetry_yz > 0.99
    assert centred.rotational_symmetry_by_angle[90] > 0.99  # a square turns onto itself
    assert centred.rotational_symmetry_by_angle[30] < 0.9
    offset = ws.reachable_workspace(_box((0.02, 0.08), (-0.05, 0.05)), 300_000, 0.005)
    assert offset.mirror_symmetry_yz < 0.01  # x -> -x moves it off itself entirely
    assert offset.mirror_symmetry_xz > 0.99


def test_emrm_is_rotationally_symmetric_and_jpl_less(rng):
    emrm = ws.reachable_workspace(ArmSpec(), 1_000_000, 0.01)
    jpl = ws.reachable_workspace(SerpentineSpec(), 1_000_000, 0.01)
    assert emrm.rotational_symmetry > 0.995
    assert jpl.rotational_symmetry < emrm.rotational_symmetry - 0.01
    assert jpl.rotational_symmetry_by_angle[180] > 0.995  # point-symmetric about z
    assert jpl.mirror_symmetry_xz > 0.99 and jpl.mirror_symmetry_yz > 0.99
    assert jpl.volume_m3 > 5 * emrm.volume_m3
    # the reach bound is honest: the straight, fully extended tip attains it, and no
    # sample lies beyond it
    R = ts.reach_bound(ArmSpec())
    assert R == pytest.approx(ArmSpec().max_length)
    assert np.all(np.abs(emrm.bbox_min_m) <= R) and np.all(np.abs(emrm.bbox_max_m) <= R)


def test_projection_depth_matches_the_occupancy():
    r = ws.reachable_workspace(_box(), 100_000, 0.005, bounds_fraction=0.0)
    img, ext = ws.projection(r, "xy")
    assert img.max() == pytest.approx(0.1)  # a 0.1 m column of occupied voxels
    assert np.count_nonzero(img) == 400
    with pytest.raises(ValueError, match="plane must be one of"):
        ws.projection(r, "xx")


def test_link_study_dimensions():
    study = ls.link_study(samples=20_000, voxel_size=0.01)
    assert [d["dimension"] for d in study.values()] == [1, 2, 3]
    bend = study["bending"]["points"]
    np.testing.assert_allclose(bend[:, 1], 0, atol=1e-15)  # an arc in the x-z plane
    length = ls.link_study_spec().end_effector.length
    base = ArmSpec(modules=1).module_specs[0].length
    np.testing.assert_allclose(np.linalg.norm(bend - [0, 0, base], axis=1), length, atol=1e-12)


def test_the_link_study_figure_is_at_equal_scale():
    """Fig. 18's 3-D views: a millimetre as long on x, y and z (the box aspect is the
    limits' ranges) and every tip point within the limits; a cap 50 mm high and 240 mm
    across is drawn flat, as it is (matplotlib's default box is 4:4:3 whatever the data)."""
    study = ls.link_study(samples=20_000, voxel_size=0.01)
    fig = ls.plot_link_study(study)
    assert len(fig.axes) == 3
    for ax, d in zip(fig.axes, study.values()):
        limits = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])
        ranges = limits[:, 1] - limits[:, 0]
        aspect = np.asarray(ax.get_box_aspect())
        np.testing.assert_allclose(aspect / aspect[0], ranges / ranges[0], rtol=1e-9)
        p = d["points"] * 1e3
        assert np.all(p >= limits[:, 0]) and np.all(p <= limits[:, 1])
        assert ranges[2] < 0.6 * ranges[0]  # the sets are flat: so is their box
    assert "seed" not in fig.get_suptitle().lower()


def test_jpl_comparators():
    arm = ArmSpec()
    assert ws.jpl_same_link_length().link_length == arm.module_specs[0].length
    assert ws.jpl_same_total_length(arm).nominal_length == pytest.approx(arm.max_length)


def test_bad_inputs():
    with pytest.raises(ValueError, match="samples must be an integer >= 1000"):
        ws.reachable_workspace(ArmSpec(), 10)
    with pytest.raises(ValueError, match="voxel_size must be a positive length"):
        ws.reachable_workspace(ArmSpec(), 10_000, 0.0)
    with pytest.raises(ValueError, match="qT must have shape"):
        ts.tip_positions_T(ArmSpec(), np.zeros((3, 4)))


def test_cli_workspace_compare(tmp_path, capsys):
    out = tmp_path / "ws"
    assert main(["workspace", "--samples", "40000", "--voxel", "20", "--compare",
                 "--link-study", "--out", str(out)]) == 0
    data = json.loads((out / "workspace.json").read_text())
    for key in ("volume_m3", "voxel_size_m", "samples", "rotational_symmetry",
                "mirror_symmetry_xz", "mirror_symmetry_yz", "bbox_min_m", "bbox_max_m",
                "convergence", "volume_coarse_m3"):
        assert key in data
    assert data["voxel_size_m"] == pytest.approx(0.02) and data["samples"] == 40000
    for name in ("workspace_projections.png", "workspace_convergence.png", "comparison.md",
                 "comparison.json", "comparison_projections.png", "link_study.png"):
        assert (out / name).stat().st_size > 0
    assert "EMRM smaller than JPL*: holds" in (out / "comparison.md").read_text()
    assert not list(out.glob("*.tmp"))


def test_cli_workspace_bad_voxel(capsys):
    assert main(["workspace", "--voxel", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--voxel" in err[0] and "mm" in err[0]


def test_long_arms_keep_symmetry_grids_bounded():
    long_box = _box((0.0, 2.6), (0.0, 0.1), (0.0, 0.1))
    r = ws.reachable_workspace(long_box, 20_000, 0.02)
    assert r.grid.n > ws.SYMMETRY_MAX_N
    assert r.symmetry_voxel_size_m == pytest.approx(0.04)
    assert r.mirror_symmetry_xz < 0.05 and r.mirror_symmetry_yz < 0.05  # off both planes


def test_cli_compare_needs_the_emrm(tmp_path, capsys):
    out = tmp_path / "j"
    assert main(["workspace", "--model", "jpl", "--compare", "--out", str(out)]) == 2
    assert "--compare compares an EMRM" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())  # nothing half-done left behind


def test_samples_to_converge_extrapolates_a_geometric_record():
    """Per-doubling changes that shrink by a constant ratio: the estimate is the first
    doubling whose change falls under 1 %, exactly; growing changes give no estimate."""
    rho, n0 = 0.6, 1000
    V = [1.0 - 0.5 * rho ** k for k in range(12)]
    record = [(n0 << k, v) for k, v in enumerate(V)]
    changes = [abs(V[k] / V[k - 1] - 1) for k in range(1, 12)]
    first = next(k for k, c in enumerate(changes, start=1) if c < 0.01)
    # from the first four entries (changes still above 1 %), the ratio of the changes is
    # not exactly rho (relative changes), so allow the estimate one doubling either way
    est = vx.samples_to_converge(record[:4])
    assert est is not None and abs(math.log2(est / n0) - first) <= 1
    assert vx.samples_to_converge(record[:first + 1]) == record[first][0]  # converged: now
    assert vx.samples_to_converge([(1000, 1.0), (2000, 1.1), (4000, 1.3)]) is None
    # per-doubling changes of 10 % then 5 %: three more doublings reach 1 %; changes of
    # 86 % then 85.8 % shrink too, but would need hundreds of doublings: no estimate
    assert vx.samples_to_converge([(1000, 1.0), (2000, 1.1), (4000, 1.155)]) == 4000 << 3
    assert vx.samples_to_converge([(1000, 1.0), (2000, 1.86), (4000, 3.4559)]) is None
    assert vx.aitken_limit([1.0, 1.5, 1.5]) == 1.5  # the record has stopped growing
    assert math.isnan(vx.aitken_limit([1.0, 1.1, 1.3]))  # growing changes: no limit
    assert vx.aitken_limit([1.0, 1.5, 1.75]) == pytest.approx(2.0)  # a geometric series


def test_a_short_last_step_is_not_a_converged_doubling():
    """0.99 % over a 1.9x step is 1.07 % per doubling: not converged at a 1 % rule."""
    record = [(1000, 1.0), (134_217_728, 1.0), (256_000_000, 1.0099)]
    assert vx.doubling_change(record) == pytest.approx(0.0099 / math.log2(256_000_000 / 134_217_728))
    assert vx.doubling_change(record) > 0.01
    assert vx.samples_to_converge(record) is None or vx.samples_to_converge(record) > 256_000_000


def test_an_unconverged_run_says_so(tmp_path, capsys):
    """Too few samples for the JPL arms: their volumes are printed and tabled as lower
    bounds, the ratios as 'at least', and no symmetry verdict is drawn; the EMRM's volume
    comes from its solid of revolution and is not a lower bound."""
    out = tmp_path / "ws"
    assert main(["workspace", "--samples", "20000", "--voxel", "5", "--compare",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("a lower bound, not converged") == 2
    data = json.loads((out / "workspace.json").read_text())
    assert not data["converged"] and data["last_doubling_change"] >= 0.01  # the Monte Carlo
    assert not data["volume"]["lower_bound"] and data["solid_of_revolution"]["converged"]
    md = (out / "comparison.md").read_text()
    assert "**Lower bounds:**" in md and md.count("(not converged) |") == 2
    assert "at least" in md and "*JPL not symmetric*: not resolved" in md
    assert ws.reachable_workspace(_box(), 200_000, 0.005, chunk=50_000,
                                  bounds_fraction=0.0).convergence_note() == ""

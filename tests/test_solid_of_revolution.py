import math

import numpy as np
import pytest

from emrm_drake import ArmSpec, SerpentineSpec
from emrm_drake.analysis import solid_of_revolution as sr
from emrm_drake.analysis import tip_sampling as ts
from emrm_drake.analysis import workspace as ws
from test_workspace import _box, _chain

PI = math.pi


def _shell(a=0.05, b=0.10):
    """Turn about z, polar angle 0..pi about y, radial stroke a..b: a spherical shell."""
    return _chain([("revolute", (0, 0, 0), (0, 0, 1), -PI, PI),
                   ("revolute", (0, 0, 0), (0, 1, 0), 0.0, PI),
                   ("prismatic", (0, 0, 0), (0, 0, 1), a, b)])


def _torus(R=0.12, rho=0.03):
    """Turn about z, an arm of length R, a full turn about y and a stroke 0..rho: a solid
    torus (the two revolutes alone sweep its surface)."""
    return _chain([("revolute", (0, 0, 0), (0, 0, 1), -PI, PI),
                   ("revolute", (R, 0, 0), (0, 1, 0), -PI, PI),
                   ("prismatic", (0, 0, 0), (0, 0, 1), 0.0, rho)])


@pytest.mark.parametrize("chain, exact", [
    (_shell(), 4 / 3 * PI * (0.10 ** 3 - 0.05 ** 3)),
    (_torus(), 2 * PI ** 2 * 0.12 * 0.03 ** 2)])
def test_analytic_solids_to_half_a_percent(chain, exact):
    r = sr.revolved_workspace(chain)
    assert r.converged
    assert r.volume_m3 == pytest.approx(exact, rel=0.005)
    assert abs(r.volume_m3 - exact) < r.volume_uncertainty_m3 + 0.002 * exact
    assert r.volume_cells_m3 > exact  # whole boundary cells only add


def test_voxel_volume_equals_a_voxel_by_voxel_count_on_the_cells():
    """The summed-area table against a loop over voxels, each checking C's cells directly,
    on a torus at 10 and 20 mm: equal to the voxel, so an index slip fails."""
    r = sr.revolved_workspace(_torus(), max_samples=1_000_000)
    c, z0, C = r.cell_size_m, r.grid_z0, r.cells
    for h in (0.01, 0.02):
        k = int(math.ceil((r.r_max_m + c) / h))
        zs = np.arange(math.floor((r.z_range_m[0] - c) / h), math.ceil((r.z_range_m[1] + c) / h)) * h
        count = 0
        for i in range(k):
            for j in range(k):
                x0, y0 = i * h, j * h
                lo = int(np.floor(math.hypot(x0, y0) / c))
                hi = int(np.ceil(math.hypot(x0 + h, y0 + h) / c))
                for z in zs:
                    a = int(np.floor((z - z0) / c))
                    b = int(np.ceil((z + h - z0) / c))
                    count += bool(C[max(lo, 0):max(hi, 0), max(a, 0):max(b, 0)].any())
        assert r.voxel_volume(h) == pytest.approx(4 * count * h ** 3, rel=1e-12)


def test_an_unconverged_cross_section_is_a_lower_bound(monkeypatch):
    import functools

    monkeypatch.setattr(sr, "revolved_workspace",  # a short record: 4 modules do not converge
                        functools.partial(sr.revolved_workspace, max_samples=1_000_000))
    m = sr.measure_workspace(ArmSpec(modules=4), voxel_size=0.01, samples=20_000)
    rev = m["revolved"]
    assert not rev.converged and m["volume"]["lower_bound"]
    assert rev.volume_uncertainty_m3 > 2 * abs(rev.convergence[-1][1] - rev.convergence[-2][1])


def test_comparison_verdicts_settle_only_on_what_the_volumes_allow():
    def arm(volume, lower, rot="symmetric"):
        v = {"voxel_volume_m3": volume, "lower_bound": lower}
        return {"volume": v, "symmetry_verdicts": {k: {"verdict": rot} for k in
                                                   ("rotational", "mirror_xz", "mirror_yz")}}
    base = lambda e, j1, j2: {"emrm": e, "jpl1": j1, "jpl2": j2}
    v = sr.comparison_verdicts(base(arm(1.0, False), arm(5.0, True, "asymmetric"),
                                    arm(3.0, True, "asymmetric")))
    assert v["emrm_smaller"] == "holds" and v["jpl_asymmetric"] == "holds"
    assert sr.comparison_verdicts(base(arm(1.0, True), arm(5.0, True), arm(3.0, True)))[
        "emrm_smaller"] == "not resolved"  # an unconverged EMRM settles nothing
    assert sr.comparison_verdicts(base(arm(4.0, False), arm(3.0, False), arm(2.0, False)))[
        "emrm_smaller"] == "refuted"
    assert sr.comparison_verdicts(base(arm(4.0, False), arm(3.0, True), arm(2.0, True)))[
        "emrm_smaller"] == "not resolved"  # JPL lower bounds below the EMRM: no verdict
    mixed = sr.comparison_verdicts(base(arm(1.0, False, "not resolved"),
                                        arm(5.0, True, "asymmetric"), arm(3.0, True, "symmetric")))
    assert mixed["emrm_symmetric"] == "not resolved" and mixed["jpl_asymmetric"] == "not resolved"


def test_exact_voxel_volume_of_a_shell():
    """A voxel meets the shell a <= |p| <= b iff its nearest point is within b and its
    farthest beyond a: counted directly on the same grid."""
    a, b, h = 0.05, 0.10, 0.01
    r = sr.revolved_workspace(_shell(a, b))
    edges = np.arange(-12, 12) * h
    x, y, z = np.meshgrid(edges, edges, edges, indexing="ij")
    near = np.sqrt(sum(np.clip(0.0, c, c + h) ** 2 for c in (x, y, z)))
    far = np.sqrt(sum(np.maximum(np.abs(c), np.abs(c + h)) ** 2 for c in (x, y, z)))
    direct = np.count_nonzero((near <= b) & (far >= a)) * h ** 3
    assert r.voxel_volume(h) == pytest.approx(direct, rel=0.01)


def test_revolution_joint_is_found_only_where_the_arm_spins_about_z():
    arm = ArmSpec()
    assert arm.chain().joints[sr.revolution_joint(arm)].name == "module1_rotation"
    assert sr.revolution_joint(SerpentineSpec()) is None
    assert sr.revolution_joint(_box()) is None
    with pytest.raises(ValueError, match="not a solid of revolution"):
        sr.revolved_workspace(SerpentineSpec())


def test_emrm_monte_carlo_voxels_approach_the_exact_count_from_below():
    arm = ArmSpec()
    rev = sr.revolved_workspace(arm, tol=0.002)
    exact = rev.voxel_volume(0.01)
    mc = ws.reachable_workspace(arm, 2_000_000, 0.01, symmetry=False)
    assert 0.9 * exact < mc.volume_m3 <= exact * 1.001
    assert rev.volume_m3 < exact  # voxels add their boundary layer


def test_bound_sampling_puts_the_asked_share_on_the_bounds(rng):
    chain = ArmSpec().chain()
    q = ts.sample_with_bounds(chain, rng, 100_000, bounds_fraction=0.5, dtype=np.float64)
    lo, hi = chain.lower_limits[:, None], chain.upper_limits[:, None]
    assert np.all((q >= lo) & (q <= hi))
    at = lambda b: np.isclose(q, b, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(np.mean(at(lo), axis=1), 0.25, atol=0.01)  # f/2 at each bound
    np.testing.assert_allclose(np.mean(at(hi), axis=1), 0.25, atol=0.01)
    from scipy.stats import kstest
    for row, a, b in zip(q, lo[:, 0], hi[:, 0]):  # uniform in between
        inner = row[(row > a + 1e-12) & (row < b - 1e-12)]
        assert kstest((inner - a) / (b - a), "uniform").pvalue > 1e-4
    with pytest.raises(ValueError, match="bounds_fraction"):
        ts.sample_with_bounds(chain, rng, 10, bounds_fraction=1.0)


def test_stopping_rule_stops_a_converged_record_early():
    r = ws.reachable_workspace(_box(), 4_000_000, 0.005, chunk=25_000, tol=0.01, symmetry=False,
                               bounds_fraction=0.0)
    assert r.converged and r.samples < 4_000_000
    assert r.volume_m3 == pytest.approx(1e-3, rel=1e-12)


def test_symmetry_verdicts_need_a_resolved_sampling():
    few = ws.reachable_workspace(ArmSpec(), 20_000, 0.005)
    assert ws.symmetry_verdict(few.symmetry_by_resolution, "rotational")["verdict"] == "not resolved"
    centred = ws.reachable_workspace(_box((-0.05, 0.05), (-0.05, 0.05)), 300_000, 0.005)
    offset = ws.reachable_workspace(_box((0.02, 0.08), (-0.05, 0.05)), 300_000, 0.005)
    assert ws.symmetry_verdict(centred.symmetry_by_resolution, "mirror_yz")["verdict"] == "symmetric"
    assert ws.symmetry_verdict(offset.symmetry_by_resolution, "mirror_yz")["verdict"] == "asymmetric"
    assert ws.symmetry_verdict(offset.symmetry_by_resolution, "mirror_xz")["verdict"] == "symmetric"


def test_cross_section_grid_is_bounded():
    with pytest.raises(ValueError, match="use a cell_size >="):
        sr.revolved_workspace(ArmSpec(modules=10), cell_size=1e-4)
    assert sr.cell_for(ArmSpec(), 0.005) == sr.CELL_SIZE
    assert sr.cell_for(ArmSpec(), 0.0015) == pytest.approx(1.5e-4)
    long_arm = ArmSpec(modules=10)  # 2.3 m of reach: the grid's bound sets the cell
    c = sr.cell_for(long_arm, 0.005)
    assert c > sr.CELL_SIZE
    assert int(math.ceil(ts.reach_bound(long_arm) * 1.001 / c)) + 2 <= sr.MAX_RADIAL_CELLS

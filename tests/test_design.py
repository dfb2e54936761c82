import json
import math

import numpy as np
import pytest

from conftest import random_q
from emrm_drake import ArmSpec
from emrm_drake.analysis import design as ds
from emrm_drake.cli import main
from emrm_drake.arm.plant import make_plant


@pytest.mark.parametrize("modules", [1, 2, 3])
def test_gravity_torque_matches_drake(modules, rng):
    spec = ArmSpec(modules=modules)
    plant = make_plant(spec)
    ctx = plant.CreateDefaultContext()
    for q in random_q(spec, rng, 10):
        plant.SetPositions(ctx, q)
        tau_g = plant.CalcGravityGeneralizedForces(ctx)
        for j in (ds.JOINT3, 1, spec.num_dof - 1):
            assert ds.gravity_torque(spec, q, joint=j) == pytest.approx(-tau_g[j], abs=1e-12)


def test_gravity_torque_by_hand():
    spec = ArmSpec(modules=1)
    assert ds.gravity_torque(spec, np.zeros(4)) == pytest.approx(0.0, abs=1e-15)  # upright
    # bend 1 at 90 deg: the end-effector lies horizontal; the knuckle sits on the axis.
    q = np.array([0.0, 0.0, math.pi / 2, 0.0])
    ee = spec.chain().bodies[-1]
    assert abs(ds.gravity_torque(spec, q)) == pytest.approx(ee.mass * ds.GRAVITY * ee.com[2])


def test_max_torque_bounds_every_point_of_the_box(rng):
    spec = ArmSpec(modules=2)
    T, q = ds.max_joint3_torque(spec, samples=2000)
    lo, hi = ds.sweep_box(spec)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert math.degrees(hi[2]) == pytest.approx(30.0) and hi[0] == spec.extension_range[1]
    probe = rng.uniform(lo, hi, size=(5000, spec.num_dof))
    assert np.abs(ds.gravity_torque(spec, probe)).max() <= T + 1e-12
    assert T == pytest.approx(ds.drake_joint3_torque(spec, q), rel=1e-12)


def test_dissertation_closed_forms_reading():
    f = ds.dissertation_closed_forms()
    W, T = list(f["W_m3"].values()), list(f["T_Nm"].values())
    assert all(w > 0 for w in W) and W == sorted(W)
    assert T == sorted(T)
    m = ArmSpec().module_specs[0]
    ee = ArmSpec().end_effector
    assert f["T_Nm"][1] == pytest.approx(0.125 * ee.length * ee.mass * ds.GRAVITY
                                         * (math.pi + math.sqrt(2)))
    assert f["symbols"]["L0"] == m.length


def test_non_dominated_by_hand():
    assert ds.non_dominated([1, 2, 3], [1, 2, 1.5]) == [0, 2]
    assert ds.non_dominated([1, 2, 3], [1, 2, 3]) == [0, 1, 2]


def test_utilities_are_monotone_and_normalised():
    W, T = [1.0, 3.0, 10.0, 20.0], [0.1, 1.0, 2.0, 5.0]
    for a in (0.0, 1.0, 4.0):
        U1, U2 = ds.utilities(W, T, a)
        assert np.all(np.diff(U1) > 0) and np.all(np.diff(U2) < 0)
        assert U1[0] == pytest.approx(0) and U1[-1] == pytest.approx(1)
        assert U2[0] == pytest.approx(1) and U2[-1] == pytest.approx(0)
    U1, _ = ds.utilities(W, T, 0.0)
    np.testing.assert_allclose(U1, (np.array(W) - 1) / 19)
    U1c, _ = ds.utilities(W, T, 2.0)
    assert np.all(U1c[1:-1] > U1[1:-1])  # concave: above the chord


def test_argmax_limits_of_K1():
    W, T, counts = [1.0, 3.0, 10.0, 20.0], [0.1, 1.0, 2.0, 5.0], [1, 2, 3, 4]
    K1s, choice = ds.argmax_curve(W, T, counts)
    assert choice[0] == 1 and choice[-1] == 4  # all torque -> fewest; all workspace -> most
    assert np.all(np.diff(choice) >= 0)  # more weight on workspace never picks fewer modules
    pts = ds.switch_points(K1s, choice)
    assert pts[0] == {"from_K1": 0.0, "modules": 1} and pts[-1]["modules"] == 4


def test_cli_design(tmp_path):
    out = tmp_path / "d"
    assert main(["design", "--samples", "20000", "--max-modules", "3", "--out", str(out)]) == 0
    data = json.loads((out / "design.json").read_text())
    rows = data["model"]["rows"]
    assert [r["modules"] for r in rows] == [1, 2, 3]
    assert all(r["T_Nm"] == pytest.approx(r["T_drake_Nm"]) for r in rows)
    assert [r["W_m3"] for r in rows] == sorted(r["W_m3"] for r in rows)
    # the dissertation's forms
    assert data["dissertation_closed_forms"]["decision"]["argmax_modules"] == 3
    assert (out / "design.png").stat().st_size > 0
    assert data["two_modules_if"]["dissertation_closed_forms"]["torque_cap_Nm"] == [
        [pytest.approx(2.0782, abs=1e-3), pytest.approx(7.5754, abs=1e-3)]]


def test_two_modules_win_only_under_a_requirement_or_a_cap():
    """The dissertation's closed forms: 3 modules win eq. 5 as printed; a workspace requirement
    between W(1) and a value past W(2), or a torque cap in [T(2), T(3)), makes 2 win, and
    just outside either range it does not."""
    f = ds.dissertation_closed_forms()
    W, T, n = list(f["W_m3"].values()), list(f["T_Nm"].values()), list(f["W_m3"])
    assert ds.decide(W, T, n)["argmax_modules"] == 3
    c = ds.conditions_for(W, T, n, target=2)
    [[lo, hi]] = c["workspace_requirement_m3"]
    assert W[0] < lo and W[1] <= hi < W[2]
    assert ds._argmax_counts(W, T, n, 0.65, 1.0, W_req=(lo + hi) / 2) == 2
    assert ds._argmax_counts(W, T, n, 0.65, 1.0, W_req=hi * 1.05) != 2
    [[t_lo, t_hi]] = c["torque_cap_Nm"]
    assert (t_lo, t_hi) == (pytest.approx(T[1]), pytest.approx(T[2]))
    assert "0.254-1.51 L" in ds.conditions_text(c) and "[2.08, 7.58) N m" in ds.conditions_text(c)
    # 3 modules win as printed: their ranges have no upper end
    c3 = ds.conditions_for(W, T, n, target=3)
    assert c3["workspace_requirement_m3"][-1][1] is None and c3["torque_cap_Nm"][-1][1] is None
    assert ds.conditions_for(W, T, n, target=4) == dict(ds.conditions_for(W, T, n, target=4),
                                                         workspace_requirement_m3=[],
                                                         torque_cap_Nm=[])


def test_conditions_are_every_interval_not_their_hull():
    """A win set split in two gives two intervals."""
    W, T, n = [1.0, 2.0, 4.0], [1.0, 2.0, 3.0], [1, 2, 3]
    wins = lambda target: [ds._argmax_counts(W, T, n, 0.65, 1.0, w) == target
                           for w in np.geomspace(1.0, 4.0, 400)]
    for target in (1, 2, 3):
        c = ds.conditions_for(W, T, n, target=target)
        runs = sum(1 for a, b in zip([False] + wins(target), wins(target)) if b and not a)
        assert len(c["workspace_requirement_m3"]) == runs


def test_the_design_figure_counts_modules_on_integer_ticks():
    """Module counts are whole: the AU bars' x axis and the argmax's y axis tick 1, 2, ...
    only (matplotlib's default put ticks every 0.5); legends name the dissertation."""
    f = ds.dissertation_closed_forms()
    W, T = list(f["W_m3"].values()), list(f["T_Nm"].values())
    rows = {"modules": list(f["W_m3"]), "W_m3": W, "T_Nm": T,
            "decision": ds.decide(W, T, list(f["W_m3"]))}
    model = {"modules": [1, 2, 3], "W_m3": W[:3], "T_Nm": T[:3],
             "decision": ds.decide(W[:3], T[:3], [1, 2, 3])}
    fig = ds.plot_design(rows, model)
    fig.canvas.draw()  # ticks as drawn
    bars, argmax = fig.axes[1], fig.axes[2]
    assert list(bars.get_xticks()) == [1, 2, 3, 4]
    lo, hi = argmax.get_ylim()
    assert [t for t in argmax.get_yticks() if lo <= t <= hi] == [1, 2, 3, 4]
    labels = [t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()]
    assert "the dissertation's closed forms" in labels
    assert not any("seed" in label for label in labels)

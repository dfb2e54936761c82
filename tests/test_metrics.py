"""Metrics on signals whose values are known in closed form."""

import numpy as np
import pytest

from emrm_drake.experiments.metrics import METRIC_KEYS, default_cutoff_hz, hf_power_fraction, tracking_metrics

H = 1e-3
T = 6.0  # whole cycles of every sinusoid below
t = np.arange(int(T / H)) * H


def test_closed_form_values():
    a, f = 0.2, 0.5  # joint 2's error: a sin(2 pi f t)
    q_d = np.zeros((t.size, 2))
    q = np.stack([-0.1 * np.ones_like(t), -a * np.sin(2 * np.pi * f * t)], axis=1)
    b = 3.0
    u = np.stack([2.0 * np.ones_like(t), b * np.sin(2 * np.pi * f * t)], axis=1)
    m = tracking_metrics(t, q, q_d, u, reference_frequency_hz=f, prismatic=[False, False])
    np.testing.assert_allclose(m["rms_joint_error_per_joint"], [0.1, a / np.sqrt(2)],
                               rtol=1e-6)
    np.testing.assert_allclose(m["max_joint_error_per_joint"], [0.1, a], rtol=1e-6)
    np.testing.assert_allclose(m["iae_per_joint"], [0.1 * T, a * T * 2 / np.pi], rtol=1e-3)
    np.testing.assert_allclose(m["control_effort_per_joint"], [4.0 * T, b * b * T / 2],
                               rtol=1e-6)
    # TV of a sine: 4 b per cycle; u reverses twice per cycle.
    np.testing.assert_allclose(m["chattering_tv_per_s_per_joint"], [0.0, 4 * b * f], rtol=1e-3)
    np.testing.assert_allclose(m["du_sign_changes_per_s_per_joint"], [0.0, 2 * f], atol=0.2)
    assert m["rms_error_revolutes_rad"] == pytest.approx(np.sqrt((0.01 + a * a / 2) / 2),
                                                         rel=1e-6)
    assert m["max_error_revolutes_rad"] == pytest.approx(a)  # the larger of 0.1 and a
    assert m["rms_error_extensions_m"] is None  # no prismatic joint: no number in m
    assert m["joint_units"] == ["rad", "rad"]
    assert m["control_effort"] == pytest.approx(sum(m["control_effort_per_joint"]))
    for key in METRIC_KEYS:
        assert isinstance(m[key], float) and len(m[f"{key}_per_joint"]) == 2


def test_joint_errors_have_one_unit_per_key():
    """An extension's error (m) and a revolute's (rad) never share a scalar."""
    q_d = np.zeros((t.size, 3))
    q = np.column_stack([np.full(t.size, -0.003), np.full(t.size, -0.3), np.full(t.size, 0.4)])
    m = tracking_metrics(t, q, q_d, np.zeros_like(q), 0.5, prismatic=[True, False, False])
    assert m["joint_units"] == ["m", "rad", "rad"]
    assert m["rms_error_extensions_m"] == pytest.approx(0.003)
    assert m["max_error_extensions_m"] == pytest.approx(0.003)
    assert m["rms_error_revolutes_rad"] == pytest.approx(np.sqrt((0.09 + 0.16) / 2))
    assert m["max_error_revolutes_rad"] == pytest.approx(0.4)
    assert m["steady_rms_error_revolutes_rad"] == pytest.approx(np.sqrt((0.09 + 0.16) / 2))
    assert not any(k.endswith("_rad") and "joint" in k for k in m)
    with pytest.raises(ValueError, match="prismatic"):
        tracking_metrics(t, q, q_d, np.zeros_like(q), 0.5, prismatic=[True])


def test_steady_rms_uses_the_last_third():
    e = np.where(t < 2 * T / 3, 1.0, 0.01)
    m = tracking_metrics(t, -e[:, None], np.zeros((t.size, 1)), np.zeros((t.size, 1)), 0.5,
                         prismatic=[False])
    assert m["steady_rms_error_revolutes_rad"] == pytest.approx(0.01, rel=1e-3)
    assert m["rms_error_revolutes_rad"] > 0.8


def test_hf_power_fraction_of_a_two_tone_signal():
    low, high = np.sin(2 * np.pi * 1.0 * t), 0.1 * np.sin(2 * np.pi * 50.0 * t)
    per, pooled = hf_power_fraction(np.stack([low + high, low], axis=1), H, cutoff_hz=4.0)
    assert per[0] == pytest.approx(0.01 / 1.01, rel=0.05)
    assert per[1] < 1e-3
    assert pooled == pytest.approx(0.01 / 2.01, rel=0.05)
    # chattering at 250 Hz (a period-4 switch) is almost all high frequency
    sq = np.sign(np.sin(2 * np.pi * 250.0 * t + 0.1))
    assert hf_power_fraction(sq[:, None], H, 4.0)[0][0] > 0.99


def test_default_cutoff_and_bad_inputs():
    assert default_cutoff_hz(0.4, 1e-3) == pytest.approx(4.0)
    assert default_cutoff_hz(50.0, 1e-3) == pytest.approx(100.0)  # Nyquist / 5
    z = np.zeros((t.size, 1))
    with pytest.raises(ValueError, match="uniformly"):
        tracking_metrics(np.r_[t[:-1], t[-1] + 1.0], z, z, z, 0.5, prismatic=[False])
    with pytest.raises(ValueError, match="q and q_d"):
        tracking_metrics(t, z, np.zeros((t.size, 2)), z, 0.5, prismatic=[False])
    with pytest.raises(ValueError, match="NaN"):
        tracking_metrics(t, np.full_like(z, np.nan), z, z, 0.5, prismatic=[False])
    with pytest.raises(ValueError, match="cutoff_hz"):
        hf_power_fraction(z, H, 600.0)

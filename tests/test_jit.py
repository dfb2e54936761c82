"""The compiled numeric cores (numba, the optional `fast` extra) against their numpy
references, and where the compiled code is cached."""

import os
import subprocess
import sys

import numpy as np
import pytest

from emrm_drake.runtime import jit
from emrm_drake.systems.oca_ik import _bvls, box_qp_core, box_qp_numpy

compiled = pytest.mark.skipif(not jit.COMPILED, reason="the compiled cores need numba "
                              "(the fast extra)")


def _problems(rng, count):
    """Random 7-joint box QPs: well posed, near singular, with tight boxes (most bounds
    active), a point box (lo = hi) and warm starts."""
    for k in range(count):
        n = 7
        M = rng.normal(size=(n + 3, n))
        if k % 4 == 1:  # near singular: two columns almost equal
            M[:, 3] = M[:, 2] + 1e-7 * rng.normal(size=n + 3)
        A = M.T @ M + (1e-9 if k % 4 == 1 else 1e-3) * np.eye(n)
        b = 3.0 * rng.normal(size=n)
        scale = 0.05 if k % 4 == 2 else 1.0  # tight: most joints on a bound
        lo, hi = -scale * rng.uniform(0.1, 1, n), scale * rng.uniform(0.1, 1, n)
        if k % 4 == 3:
            lo[2] = hi[2] = 0.3 * scale
        active = (np.sign(rng.normal(size=n)) * (rng.uniform(size=n) < 0.3)) if k % 2 else None
        yield A, b, lo, hi, active


@compiled
def test_the_compiled_box_qp_agrees_with_the_numpy_reference():
    rng = np.random.default_rng(7)
    tight = 0
    for A, b, lo, hi, active in _problems(rng, 400):
        at = np.zeros(7) if active is None else active.astype(float)
        x, at_c, done = box_qp_core(A, b, lo, hi, at, 120)
        if not done:  # the reference hands these to BVLS too
            x, at_c = _bvls(A, b, lo, hi)
        x_ref, at_ref = box_qp_numpy(A, b, lo, hi, active)
        scale = max(1.0, float(np.abs(x_ref).max()))
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-12 * scale)
        np.testing.assert_array_equal(at_c, at_ref)
        tight += int(np.count_nonzero(at_ref)) >= 4
    assert tight > 50  # the saturated cases were there


@compiled
def test_the_compiled_box_qp_stops_unfinished_after_its_iterations():
    rng = np.random.default_rng(3)
    A, b, lo, hi, _ = next(_problems(rng, 3))
    lo, hi = 0.01 * lo, 0.01 * hi  # every bound binds
    _, _, done = box_qp_core(A, b, lo, hi, np.zeros(7), 0)
    assert not done


@compiled
def test_the_box_qp_the_ik_calls_is_the_compiled_one_only_when_asked(monkeypatch):
    from emrm_drake.systems import oca_ik

    rng = np.random.default_rng(5)
    A, b, lo, hi, _ = next(_problems(rng, 1))
    calls = []
    monkeypatch.setattr(oca_ik, "box_qp_core", lambda *a: calls.append(1) or box_qp_core(*a))
    monkeypatch.delenv("EMRM_JIT", raising=False)
    oca_ik.box_qp(A, b, lo, hi)
    assert not calls
    monkeypatch.setenv("EMRM_JIT", "1")
    x, _ = oca_ik.box_qp(A, b, lo, hi)
    assert calls
    np.testing.assert_allclose(x, box_qp_numpy(A, b, lo, hi)[0], atol=1e-12)


def test_the_cache_lives_in_the_users_cache_directory(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert jit.cache_dir() == tmp_path / "emrm_drake" / "numba"
    code = ("import os; from emrm_drake.runtime import jit; "
            "print(os.environ['NUMBA_CACHE_DIR'])")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], env={**env, "XDG_CACHE_HOME": str(tmp_path)},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == str(tmp_path / "emrm_drake" / "numba")


def test_without_numba_the_package_runs_on_the_numpy_path():
    code = ("import sys; sys.modules['numba'] = None\n"  # import numba fails
            "import numpy as np\n"
            "from emrm_drake.runtime import jit\n"
            "from emrm_drake.systems import oca_ik\n"
            "assert not jit.COMPILED and not jit.enabled()\n"
            "x, _ = oca_ik.box_qp(np.eye(2), np.array([2.0, 0.0]), -np.ones(2), np.ones(2))\n"
            "print(x.tolist())")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "EMRM_JIT": "1"},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[1.0, 0.0]"

"""The package installs anywhere: a built wheel, in a fresh virtual environment outside
the repository, finds its models and scenarios and runs."""

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

import emrm_drake

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_is_listed_for_the_wheel():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.relative_to(ROOT).parent.parts)
               for p in (ROOT / "emrm_drake").rglob("__init__.py")}
    assert on_disk | {"emrm_drake.models"} == listed


def test_license_file_matches_the_metadata():
    assert PYPROJECT["project"]["license"]["text"] == "BSD-3-Clause"
    assert (ROOT / "LICENSE").read_text().startswith("BSD 3-Clause License")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A wheel of the working tree in a fresh venv, its dependencies borrowed from this
    environment's site-packages (the install under test is the wheel's, not an editable
    one: this environment's .pth files are not processed there)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"  # a copy: building writes build/ and *.egg-info beside the sources
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for name in ("emrm_drake", "models"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    wheels = tmp / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels),
                    str(src)], check=True, timeout=600, capture_output=True)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "-q",
                    *map(str, wheels.glob("*.whl"))], check=True, timeout=300,
                   capture_output=True)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], check=True, capture_output=True, text=True).stdout
    (Path(site.strip()) / "borrowed_dependencies.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n")
    return venv, tmp


def _run(venv, cwd, *args):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(venv / "bin" / "emrm"), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, env=env)


def test_a_built_wheel_runs_from_anywhere(installed):
    venv, tmp = installed
    where = subprocess.run([str(venv / "bin" / "python"), "-c",
                            "import emrm_drake, emrm_drake.arm.sdf as s; "
                            "print(emrm_drake.__file__); print(s.MODELS_DIR)"],
                           cwd=tmp, capture_output=True, text=True, check=True).stdout.split()
    assert str(ROOT) not in where[0] and str(ROOT) not in where[1]  # the wheel's own copy
    result = _run(venv, tmp, "models")
    assert result.returncode == 0, result.stderr
    assert "emrm.sdf: up to date" in result.stdout
    models = Path(where[1])
    before = {p.name: p.stat().st_mtime_ns for p in models.iterdir()}
    result = _run(venv, tmp, "models", "--write")  # never into site-packages
    assert result.returncode == 2 and "would write into the installed package" in result.stderr
    assert f"--out models writes {tmp / 'models'}" in result.stderr, result.stderr
    assert {p.name: p.stat().st_mtime_ns for p in models.iterdir()} == before
    assert not (tmp / "models").exists()
    result = _run(venv, tmp, "simulate", "case_study", "--duration", "0.2", "--no-replay",
                  "--out", str(tmp / "run"))
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp / "run" / "metrics.json").is_file()
    assert Path(emrm_drake.__file__).resolve().is_relative_to(ROOT)  # this test's own import

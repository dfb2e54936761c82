"""Output directories as a user's disk: a temporary is deleted only when it is ours, and
an --out that is a link stands for its target."""

import os
from pathlib import Path

import pytest

from emrm_drake.runtime import files


@pytest.fixture(autouse=True)
def no_cluster(monkeypatch):
    monkeypatch.setattr("emrm_drake.batch.sweep.run.dask_client",
                        lambda *a, **k: pytest.fail("a cluster started"))


def tree(root: Path) -> dict:
    """Every path under `root` (links as links) with its bytes or link target."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        out[rel] = (("link", os.readlink(p)) if p.is_symlink() else
                    ("dir",) if p.is_dir() else ("file", p.read_bytes()))
    return out


def make_run_directory(path: Path) -> None:
    with files.run_directory(path) as work:
        files.write_text(work / "metrics.json", "{}\n")


# ------------------------------------------------------------------ temporaries


def test_names_that_look_like_a_temporary_are_not_deleted(tmp_path):
    runs = tmp_path / "runs"
    make_run_directory(runs / ".case_study.partial-4000003-dd")  # a valid scenario name
    (runs / ".case_study.old-4000003-x").mkdir()  # a user's directory
    (runs / ".case_study.old-4000003-x" / "keep").write_text("mine\n")
    fake = runs / f".case_study.emrm~partial-4000003-{'0' * 16}"  # our pattern, no mark
    fake.mkdir()
    (fake / "keep").write_text("mine\n")
    before = tree(runs)
    make_run_directory(runs / "case_study")
    make_run_directory(runs / "case_study")  # replacing an earlier one
    after = tree(runs)
    assert {k: v for k, v in after.items() if not k.startswith("case_study")} == before
    # a temporary of ours whose process is gone is removed
    stale = runs / f".case_study.emrm~partial-4000003-{'a' * 16}"
    stale.mkdir()
    (stale / files.TEMPORARY_MARK).write_text(stale.name)
    make_run_directory(runs / "case_study")
    assert not stale.exists() and fake.exists()
    assert not (runs / "case_study" / files.TEMPORARY_MARK).exists()


def test_an_out_that_is_a_link_is_written_at_its_target_and_nothing_is_left(tmp_path):
    target, link = tmp_path / "target", tmp_path / "latest"
    target.mkdir()
    os.symlink("target", link)
    make_run_directory(link)
    make_run_directory(link)  # replacing the earlier run at the target
    assert os.readlink(link) == "target" and (target / "metrics.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest", "target"]



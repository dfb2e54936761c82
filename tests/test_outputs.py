"""Output directories as a user's disk: `simulate`, `sweep` and `tune` write only into a
new or empty directory or their own earlier output (each kind marked by its own file), no
output follows a symbolic link planted in --out, the sweep's lock is exclusive and never
left behind, a temporary is deleted only when it is ours, an --out that is a link stands
for its target, --out (and suite-report's --md and --plot) is checked before any work, an
error from the outside world (a full disk) is one line, and `emrm report` names final
locations only. In this process (the refusals come before a cluster, a search or a
simulation starts)."""

import json
import os
from pathlib import Path

import pytest

from emrm_drake.batch.sweep import SweepError, make_grid, run_sweep
from emrm_drake.batch.sweep.run import LOCK_FILE, check_sweep_directory, sweep_lock
from emrm_drake.batch.sweep.table import ResultsTable
from emrm_drake.cli import main
from emrm_drake.runtime import files

SWEEP = ["sweep", "case_study", "--vary", "controller=smc", "--duration", "0.01"]
TUNE = ["tune", "case_study", "--controller", "smc", "--duration", "0.01"]
SIMULATE = ["simulate", "case_study", "--duration", "0.01", "--no-replay"]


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


def refused(capsys, argv, needle=""):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], (rc, err)
    return err[0]


def user_dir(tmp_path) -> Path:
    d = tmp_path / "mine"
    d.mkdir()
    for name in ("summary.md", "summary.json", "history.csv", "tuning.json", "results.csv",
                 "notes.txt"):
        (d / name).write_text(f"the user's {name}\n")
    return d


# ------------------------------------------------------------------ kinds


def test_a_users_directory_is_left_byte_for_byte_by_sweep_tune_and_simulate(tmp_path, capsys):
    d = user_dir(tmp_path)
    before = tree(tmp_path)
    for argv, kind in ((SWEEP, "sweep"), (TUNE, "tune"), (SIMULATE, "run")):
        refused(capsys, argv + ["--out", str(d)], f"holds files that are not an emrm {kind}")
        assert tree(tmp_path) == before


def make_run_directory(path: Path) -> None:
    with files.run_directory(path) as work:
        files.write_text(work / "metrics.json", "{}\n")


def make_sweep_directory(path: Path) -> None:
    """A sweep of one run (its row written here), then its manifest and summary."""
    grid = make_grid("case_study", ["controller=smc"], "1")
    with sweep_lock(path):
        real = check_sweep_directory(path)
        if not (real / "results.csv").exists():
            ResultsTable(real / "results.csv", grid.fields).append(
                ("smc", "1"), {"status": "ok", "error": "", "metrics": {}})
        run_sweep(grid, path, None, progress=False, lock=False)  # nothing left to run


def test_a_sweep_directory_and_a_run_directory_do_not_replace_each_other(tmp_path, capsys):
    run, swept = tmp_path / "run", tmp_path / "sweep"
    make_run_directory(run)
    grid = make_grid("case_study", ["controller=smc"], "1")
    sweep_table = ResultsTable(swept / "results.csv", grid.fields)
    sweep_table.append(("smc", "1"), {"status": "ok", "error": "", "metrics": {}})
    with pytest.raises(SweepError, match="holds files that are not an emrm sweep"):
        check_sweep_directory(swept)  # a results.csv alone is not a sweep's directory
    (swept / "results.csv").unlink()
    swept.rmdir()
    make_sweep_directory(swept)
    assert json.loads((swept / ".emrm-sweep.json").read_text())["kind"] == "sweep"
    assert json.loads((run / ".emrm-run.json").read_text())["kind"] == "run"
    before = tree(tmp_path)
    refused(capsys, SWEEP + ["--out", str(run)], "is an emrm run directory")
    refused(capsys, TUNE + ["--out", str(run)], "is an emrm run directory")
    refused(capsys, SIMULATE + ["--out", str(swept)], "is an emrm sweep directory")
    refused(capsys, TUNE + ["--out", str(swept)], "is an emrm sweep directory")
    assert tree(tmp_path) == before
    # each takes its own kind again
    make_sweep_directory(swept)
    make_run_directory(run)
    files.check_run_directory(tmp_path / "tune", "tune")


def test_a_sweep_started_before_the_marker_is_still_resumed(tmp_path):
    grid = make_grid("case_study", ["controller=smc"], "1")
    make_sweep_directory(tmp_path / "s")
    (tmp_path / "s" / ".emrm-sweep.json").unlink()  # as an older version wrote it
    assert check_sweep_directory(tmp_path / "s") == tmp_path / "s"
    report = run_sweep(grid, tmp_path / "s", None, progress=False)
    assert report.skipped == 1 and (tmp_path / "s" / ".emrm-sweep.json").is_file()


# ------------------------------------------------------------------ links and the lock


@pytest.mark.parametrize("name", ["results.csv", "runs", "summary.md", "sweep.json",
                                  LOCK_FILE])
def test_a_link_planted_in_a_sweep_directory_is_never_followed(tmp_path, capsys, name):
    out = tmp_path / "s"
    make_sweep_directory(out)
    (out / name).unlink() if (out / name).exists() else None
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / ("dir" if name == "runs" else "victim")
    if name == "runs":
        target.mkdir()
    elif name != LOCK_FILE:  # the lock's link dangles: its target must not be created
        target.write_text("precious\n")
    os.symlink(target, out / name)
    before = tree(outside)
    refused(capsys, SWEEP + ["--out", str(out)], "is a symbolic link")
    assert tree(outside) == before
    assert os.path.islink(out / name)


def test_the_results_table_never_appends_through_a_link(tmp_path):
    victim = tmp_path / "victim.csv"
    victim.write_text("precious\n")
    (tmp_path / "s").mkdir()
    os.symlink(victim, tmp_path / "s" / "results.csv")
    table = ResultsTable(tmp_path / "s" / "absent.csv", ["controller"])
    table.path = tmp_path / "s" / "results.csv"
    with pytest.raises(OSError):
        table.append(("smc", "1"), {"status": "ok", "error": "", "metrics": {}})
    assert victim.read_text() == "precious\n"


def test_a_refused_sweep_leaves_no_lock_and_a_killed_ones_lock_is_taken_over(tmp_path):
    out = tmp_path / "s"
    make_sweep_directory(out)
    assert not (out / LOCK_FILE).exists()
    changed = make_grid("case_study", ["controller=smc"], "1")
    changed.scenario_text += "\n# edited\n"
    with pytest.raises(SweepError, match="base scenario changed"):
        run_sweep(changed, out, None, progress=False)
    assert not (out / LOCK_FILE).exists()
    (out / LOCK_FILE).write_text("4000003\n")  # a sweep killed with SIGKILL: no flock
    with sweep_lock(out):
        with pytest.raises(SweepError, match="another sweep is writing"):
            with sweep_lock(out):
                pass
        assert (out / LOCK_FILE).read_text() == f"{os.getpid()}\n"
    assert not (out / LOCK_FILE).exists()
    with sweep_lock(tmp_path / "new"):  # a sweep that wrote nothing leaves no directory
        pass
    assert not (tmp_path / "new").exists()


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


def test_a_sweeps_out_that_is_a_link_is_written_at_its_target(tmp_path):
    os.symlink("target", tmp_path / "swept")
    make_sweep_directory(tmp_path / "swept")
    make_sweep_directory(tmp_path / "swept")  # resumed through the link
    assert (tmp_path / "target" / "sweep.json").is_file()
    assert os.readlink(tmp_path / "swept") == "target"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["swept", "target"]


# ------------------------------------------------------------------ writability


def test_sweep_and_tune_refuse_an_unwritable_out_before_any_work(tmp_path, capsys,
                                                                   monkeypatch):
    monkeypatch.setattr("emrm_drake.batch.tuning.make_problem",
                        lambda *a, **k: pytest.fail("the search was set up"))
    (tmp_path / "file").write_text("x\n")
    for argv in (SWEEP, TUNE):
        refused(capsys, argv + ["--out", str(tmp_path / "file" / "sub")], "cannot be written")
        refused(capsys, argv + ["--out", str(tmp_path / "file")], "is a file")
    if os.geteuid() != 0:  # root writes a read-only directory
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        try:
            refused(capsys, SWEEP + ["--out", str(ro)], "cannot be written")
            refused(capsys, TUNE + ["--out", str(ro / "t")], "cannot be written")
        finally:
            ro.chmod(0o700)
    assert sorted(p.name for p in tmp_path.iterdir()) in (["file"], ["file", "ro"])


# ------------------------------------------------------------------ the outside world


def test_an_os_error_is_one_line_naming_the_final_path(tmp_path, capsys, monkeypatch):
    import errno

    def full_disk(work, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(work / "suite.json"))

    monkeypatch.setattr("emrm_drake.experiments.suite.write_suite_files", full_disk)
    out = tmp_path / "suite"
    line = refused(capsys, ["suite", "--count", "1", "--modules", "2", "--out", str(out)])
    assert line == f"emrm: error: {out / 'suite.json'}: No space left on device"
    assert list(tmp_path.iterdir()) == []


def suite_sweep(tmp_path) -> Path:
    d = tmp_path / "sweep"
    table = ResultsTable(d / "results.csv", ["scenario", "planning"])
    table.append(("suite_m2_000", "drake-diffik", "1"), {"status": "ok", "error": "",
                                                          "metrics": {"outcome": "collision"}})
    return d


@pytest.mark.parametrize("flags, needle", [
    (["--md", "{tmp}"], "--md must name a .md file"),
    (["--md", "{tmp}/d.md"], "--md: "),  # a directory named .md
    (["--md", "{tmp}/file/x.md"], "not a file this user can write"),
    (["--md", "{tmp}/missing/x.md"], "in an existing directory"),
    (["--md", "{tmp}/r.md", "--plot", "{tmp}/x.txt"], "--plot must name a .png or .pdf or .svg"),
    (["--plot", "{tmp}/file/p.png"], "not a file this user can write"),
    (["--md", "{tmp}/r.md", "--plot", "{tmp}/same.png"], "--md and --plot must name different"),
])
def test_suite_report_checks_its_files_before_any_work(tmp_path, capsys, flags, needle):
    d = suite_sweep(tmp_path)
    (tmp_path / "file").write_text("x\n")
    (tmp_path / "d.md").mkdir()
    os.symlink("r.md", tmp_path / "same.png")
    before = tree(tmp_path)
    argv = ["suite-report", str(d), *(f.replace("{tmp}", str(tmp_path)) for f in flags)]
    refused(capsys, argv, needle)
    assert tree(tmp_path) == before


def test_suite_report_writes_both_files(tmp_path, capsys):
    d = suite_sweep(tmp_path)
    assert main(["suite-report", str(d), "--md", str(tmp_path / "r.md"), "--plot",
                 str(tmp_path / "r.svg")]) == 0
    assert "suite_m2_000" in (tmp_path / "r.md").read_text()
    assert (tmp_path / "r.svg").read_text().lstrip().startswith("<?xml")


def test_report_prints_and_writes_final_paths_only(tmp_path, capsys, monkeypatch):
    from emrm_drake.cli import report

    suite = report.Experiment("suite", "a suite", "s", ("suite", "--count", "1", "--modules",
                                                        "2"),
                              ("suite", "--count", "1", "--modules", "2"), (), None,
                              lambda d: [report.Finding("k", "c", "holds",
                                                        (d / "suite.json").read_text()[:1])])
    monkeypatch.setattr(report, "EXPERIMENTS", (suite,))
    out = tmp_path / "r"
    assert main(["report", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert f"in {out / 'suite'}; run them with: emrm sweep {out / 'suite'} " in printed.out
    written = [p.read_text() for p in out.rglob("*") if p.suffix in (".html", ".json", ".md")]
    for text in [printed.out, printed.err, *written]:
        assert "emrm~" not in text and "partial" not in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]

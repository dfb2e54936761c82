"""`emrm report`: the quick smoke run writes a self-contained page and the findings; the
README's findings table is the committed full run's."""

import dataclasses
import html
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from emrm_drake.cli import main, report

ROOT = Path(__file__).resolve().parents[1]
FINDINGS = ROOT / "docs" / "findings.json"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "r"
    assert main(["report", "--quick", "--out", str(out)]) == 0
    return out


def test_quick_report_is_one_self_contained_page(quick):
    page = (quick / "report.html").read_text()
    for ex in report.EXPERIMENTS:
        assert f"id='{ex.key}'" in page
        assert html.escape(ex.seed_says) in page
    assert page.count("data:image/png;base64,") >= 6  # figures embedded, no links out
    assert not re.search(r"(src|href)=['\"](?!data:|#)", page)
    data = json.loads((quick / "findings.json").read_text())
    assert data["mode"] == "quick" and data["seconds"] > 0
    assert all(f["verdict"] in report.VERDICTS for f in data["findings"])
    assert all(f["command"].startswith("emrm ") for f in data["findings"])


def test_quick_report_has_the_full_runs_findings(quick):
    """Every finding the README states is one the report computes."""
    quick_keys = [f["key"] for f in json.loads((quick / "findings.json").read_text())["findings"]]
    full_keys = [f["key"] for f in json.loads(FINDINGS.read_text())["findings"]]
    assert quick_keys == full_keys


def test_verdicts_that_do_not_need_size_agree_with_the_full_run(quick):
    quick_v = {f["key"]: f["verdict"] for f in
               json.loads((quick / "findings.json").read_text())["findings"]}
    full_v = {f["key"]: f["verdict"] for f in json.loads(FINDINGS.read_text())["findings"]}
    for key in ("workspace_smaller", "table2", "eq30", "two_modules", "belbic_converges",
                "belbic_chatters_less", "belbic_as_printed"):
        assert quick_v[key] == full_v[key], key


def test_readme_findings_table_is_the_committed_full_run():
    data = json.loads(FINDINGS.read_text())
    assert data["mode"] == "full"
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- findings:begin -->\n(.*?)\n<!-- findings:end -->", readme, re.S)
    assert block, "README.md lacks the findings block"
    assert block.group(1).strip() == report.findings_table(data["findings"]).strip(), (
        "README's findings table differs from docs/findings.json: paste "
        "runs/report/findings.md after `make report`")


def test_a_failing_experiment_writes_no_report(tmp_path, monkeypatch, capsys):
    bad = report.Experiment("bad", "t", "s", ("workspace", "--voxel", "0"),
                            ("workspace", "--voxel", "0"), (), None, lambda d: [])
    monkeypatch.setattr(report, "EXPERIMENTS", (bad,))
    out = tmp_path / "r"
    assert main(["report", "--quick", "--out", str(out)]) == 2
    assert not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("emrm: error: bad:") and "no report written" in err[-1]


def test_markdown_tables_become_html_tables():
    page = report._md_to_html("# T\n\n| a | b |\n|---|---|\n| 1 | `x` |\n\ntext **bold**")
    assert "<table><tr><th>a</th><th>b</th></tr><tr><td>1</td><td><code>x</code></td></tr></table>" in page
    assert "<p>text <b>bold</b></p>" in page and "<h3>T</h3>" in page


@pytest.mark.parametrize("findings, needle", [("x.txt", "must name a .json file"),
                                              ("missing/x.json", "existing directory"),
                                              ("r/x.json", "outside --out")])
def test_a_bad_findings_path_is_refused_before_any_work(tmp_path, capsys, findings, needle):
    out = tmp_path / "r"
    if findings.startswith("r/"):
        out.mkdir()  # an earlier run's directory
    assert main(["report", "--quick", "--out", str(out), "--findings",
                 str(tmp_path / findings)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists() or not any(out.iterdir())


def regenerate_commands(page: str) -> list[str]:
    return [html.unescape(c) for c in re.findall(r"Regenerate: <code>(.*?)</code>", page)]


def test_a_regenerate_command_of_the_page_runs_as_printed(tmp_path, monkeypatch):
    """The case study's Regenerate line, copied from the page into a shell where the report
    ran, writes the folder it names (a 0.2 s case study keeps this cheap)."""
    case = next(ex for ex in report.EXPERIMENTS if ex.key == "case_study")
    short = dataclasses.replace(case, quick=("compare", "case_study", "--no-replay",
                                             "--duration", "0.2"))
    monkeypatch.setattr(report, "EXPERIMENTS", (short,))
    monkeypatch.chdir(tmp_path)
    assert main(["report", "--quick", "--out", "runs/report"]) == 0
    page = (tmp_path / "runs" / "report" / "report.html").read_text()
    commands = [c for c in regenerate_commands(page) if c.startswith("emrm compare")]
    assert commands == ["emrm compare case_study --duration 0.2 --no-replay --out "
                        "runs/report/case_study"]
    written = tmp_path / "runs" / "report" / "case_study"
    shutil.rmtree(written)
    argv = shlex.split(commands[0])
    result = subprocess.run([sys.executable, "-m", "emrm_drake", *argv[1:]], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0, result.stderr
    assert "summary: runs/report/case_study/summary.md" in result.stdout
    assert f"Regenerate: `{commands[0]}`" in (written / "summary.md").read_text()
    runs = json.loads((written / "compare.json").read_text())["runs"]
    assert all(r["sim_time_s"] == pytest.approx(0.2, abs=1e-3) for r in runs)
    assert all((written / r["controller"] / "metrics.json").is_file() for r in runs)

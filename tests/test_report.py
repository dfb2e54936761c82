"""`emrm report`: the quick smoke run writes a self-contained page and the findings; the
README's findings table is the committed full run's."""

import contextlib
import dataclasses
import html
import io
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
from emrm_drake.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
FINDINGS = ROOT / "docs" / "findings.json"


# a temporary directory's name (runtime.files._temporary_name): no path shown names one
TEMPORARY = re.compile(r"emrm~|\.emrm~(partial|old)-\d+-[0-9a-f]{16}")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "r"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
        assert main(["report", "--quick", "--out", str(out)]) == 0
    (out.parent / "progress.txt").write_text(printed.getvalue())
    return out


def page_text(page: str) -> str:
    return report._text(page)


def test_quick_report_is_one_self_contained_page(quick):
    page = (quick / "report.html").read_text()
    for ex in report.EXPERIMENTS:
        assert f"id='{ex.key}'" in page
        assert html.escape(ex.dissertation_says) in page
    assert page.count("data:image/png;base64,") >= 6  # figures embedded, no links out
    assert not re.search(r"(src|href)=['\"](?!data:|#)", page)
    text = page_text(page)  # the source document is the dissertation; a seed is a random one
    for phrase in ("the seed's", "The seed's", "seed ch.", "seed eq.", "seed Fig."):
        assert phrase not in text, phrase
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
    return [html.unescape(c) for c in
            re.findall(r"Regenerate(?: the page, from the repository's root)?:(?:</b>)? "
                       r"<code>(.*?)</code>", page)]


def test_no_file_and_no_progress_line_names_a_temporary(quick):
    """Every path a person reads is a final one: under --out as given, never its
    temporary sibling (runtime.files.run_directory)."""
    printed = (quick.parent / "progress.txt").read_text()
    assert f"[8/10] case_study: emrm compare case_study --no-replay --duration 3 --out " \
           f"{quick / 'case_study'}" in printed
    texts = {"progress": printed}
    texts.update({str(p): p.read_text() for p in quick.rglob("*")
                  if p.suffix in (".html", ".md", ".json", ".csv")})
    assert len(texts) > 20 and any(p.endswith("case_study/summary.md") for p in texts)
    for name, text in texts.items():
        assert not TEMPORARY.search(text), name
        for path in re.findall(re.escape(str(quick.parent)) + r"[^\s'\"<>`);]*", text):
            assert path == str(quick) or path.startswith(f"{quick}/"), (name, path)


def test_every_regenerate_command_of_the_page_is_a_command_writing_under_out(quick):
    page = (quick / "report.html").read_text()
    commands = regenerate_commands(page)
    assert commands[0] == f"emrm report --out {quick} --quick"
    assert len(commands) == 1 + len(report.EXPERIMENTS) + 1  # + case_study/summary.md's
    for command in commands:
        for step in command.split(" && "):
            argv = shlex.split(step)
            assert argv[0] == "emrm"
            args = build_parser().parse_args(argv[1:])  # a usage error raises
            if args.command == "sweep-plot":
                wheres = [args.dir]
            elif args.command == "design-study-report":  # reads DIR, writes --md, --plot
                wheres = [*args.dirs, args.md, args.plot]
            else:
                wheres = [args.out]
            for where in wheres:
                assert where == quick or quick in where.parents, step


def test_the_first_screen_says_what_the_page_is_and_where_each_verdict_is(quick):
    page = (quick / "report.html").read_text()
    first = page[:page.index("<h2 id='verdicts'>")]  # intro and contents, before any table
    assert "<table" not in first and "<img" not in first
    assert "reruns every experiment behind a verdict on the claims of H. Yi's dissertation" \
        in first
    assert f"<code>emrm report --out {quick} --quick</code>" in first
    toc = re.search(r"<nav>(.*?)</nav>", first, re.S).group(1)
    targets = re.findall(r"href='#([a-z_]+)'", toc)
    assert targets == ["verdicts", *(ex.key for ex in report.EXPERIMENTS), "glossary"]
    for key in targets:
        assert page.count(f"id='{key}'") == 1
    assert "seed" not in page_text(first).lower()


def test_the_glossary_defines_every_abbreviation_the_page_prints(quick):
    page = (quick / "report.html").read_text()
    body, glossary = page.split("<section id='glossary'>")
    terms = dict(re.findall(r"<dt>(.*?)</dt><dd>(.*?)</dd>", glossary))
    assert "high-frequency power fraction" in terms["HF"]
    assert "total variation of the control u per second" in terms["TV"]
    assert "U1, U2, a" in terms and "K1, K2, AU" in terms
    defined = set(re.findall(r"[A-Za-z0-9_]+", " ".join(terms)))
    roman = {"II", "III", "IV", "V", "VI", "VII"}  # the dissertation's chapters
    words = set(re.findall(r"\b[A-Za-z][A-Za-z0-9_]*\b", page_text(body)))
    abbreviations = {w for w in words if sum(c.isupper() for c in w) >= 2
                     or (w[0].isupper() and any(c.isdigit() for c in w))}
    assert {"HF", "TV", "RMS", "U1", "K1", "OMPL"} <= abbreviations
    assert abbreviations - roman - {"AB"} <= defined, abbreviations - roman - defined
    for term, _, _ in report.GLOSSARY:  # and no entry the page does not use
        if f"<dt>{html.escape(term)}</dt>" in glossary:
            assert any(re.search(pattern, page_text(body))
                       for t, pattern, _ in report.GLOSSARY if t == term)


def test_fractions_are_shown_as_percentages(quick):
    page = (quick / "report.html").read_text()
    robustness = page[page.index("<section id='robustness'>"):page.index(
        "<section id='planning_suite'>")]
    head = re.search(r"<tr>(<th>controller</th>.*?)</tr>", robustness).group(1)
    columns = re.findall(r"<th>(.*?)</th>", head)
    assert "[fraction]" not in page and "fraction]" not in robustness
    for row in re.findall(r"<tr>(<td>(?:belbic-smc|smc)</td>.*?)</tr>", robustness):
        cells = dict(zip(columns, re.findall(r"<td>(.*?)</td>", row)))
        for column in ("reach and hold", "reached goal", "ends in goal", "HF power fraction"):
            assert re.fullmatch(r"\d+(\.\d)? ± \d+(\.\d)?\u00a0%", cells[column]), cells[column]
        assert not cells["final error [mm]"].endswith("%")  # not a fraction: as it was
    summary = json.loads((quick / "robustness" / "summary.json").read_text())
    assert all(0 <= g["metrics"]["reach_and_hold"]["mean"] <= 1 for g in summary["groups"])
    case = page[page.index("<section id='case_study'>"):page.index("<section id='robustness'>")]
    hf = re.search(r"<td>HF power fraction of u</td>(.*?)</tr>", case).group(1)
    assert len(re.findall(r"<td>\d+\.\d\u00a0%</td>", hf)) == 5


def test_the_robustness_section_embeds_its_box_plots(quick):
    page = (quick / "report.html").read_text()
    section = page[page.index("<section id='robustness'>"):page.index("</section>", page.index(
        "<section id='robustness'>"))]
    assert section.count("data:image/png;base64,") == 1
    assert f"<figcaption>{quick / 'robustness' / 'box_plots.png'}</figcaption>" in section
    assert (quick / "robustness" / "box_plots.png").read_bytes()[:4] == b"\x89PNG"


def test_every_table_fits_the_page_or_scrolls_in_its_own_box(quick):
    page = (quick / "report.html").read_text()
    assert "max-width:1200px" in report.CSS
    assert ".scroll{max-width:100%;overflow-x:auto}" in report.CSS
    assert page.count("<table") == page.count("<div class='scroll'><table")
    for table in re.findall(r"<table[^>]*>.*?</table>", page, re.S):
        columns = len(re.findall(r"<th>", re.search(r"<tr>.*?</tr>", table).group(0)))
        assert table.startswith("<table class='wide'>") == (columns > report.WIDE_TABLE)


def test_a_regenerate_command_of_the_page_runs_as_printed(tmp_path, monkeypatch):
    """The case study's Regenerate line, copied from the page into a shell where the report
    ran (with --out relative to it), writes the folder it names (a 0.2 s case study keeps
    this cheap)."""
    case = next(ex for ex in report.EXPERIMENTS if ex.key == "case_study")
    short = dataclasses.replace(case, quick=("compare", "case_study", "--no-replay",
                                             "--duration", "0.2"))
    monkeypatch.setattr(report, "EXPERIMENTS", (short,))
    monkeypatch.chdir(tmp_path)
    assert main(["report", "--quick", "--out", "runs/report"]) == 0
    page = (tmp_path / "runs" / "report" / "report.html").read_text()
    commands = [c for c in regenerate_commands(page) if c.startswith("emrm compare")]
    assert commands == [  # the section's, and case_study/summary.md's (compare's own)
        "emrm compare case_study --no-replay --duration 0.2 --out runs/report/case_study",
        "emrm compare case_study --duration 0.2 --no-replay --out runs/report/case_study"]
    written = tmp_path / "runs" / "report" / "case_study"
    shutil.rmtree(written)
    argv = shlex.split(commands[0])
    result = subprocess.run([sys.executable, "-m", "emrm_drake", *argv[1:]], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0, result.stderr
    assert "summary: runs/report/case_study/summary.md" in result.stdout
    assert f"Regenerate: `{commands[1]}`" in (written / "summary.md").read_text()
    runs = json.loads((written / "compare.json").read_text())["runs"]
    assert all(r["sim_time_s"] == pytest.approx(0.2, abs=1e-3) for r in runs)
    assert all((written / r["controller"] / "metrics.json").is_file() for r in runs)


def test_an_experiment_left_out_is_named_in_the_contents(tmp_path, monkeypatch):
    """Outside a clone the planning verdict cannot be computed: the page says so."""
    planning = next(ex for ex in report.EXPERIMENTS if ex.key == "planning_suite")
    monkeypatch.setattr(report, "EXPERIMENTS", (dataclasses.replace(
        planning, needs=(str(tmp_path / "not_here"),)),))
    out = tmp_path / "r"
    assert main(["report", "--quick", "--out", str(out)]) == 0
    page = (out / "report.html").read_text()
    toc = re.search(r"<nav>(.*?)</nav>", page, re.S).group(1)
    assert f"{html.escape(planning.title)}: left out ({tmp_path / 'not_here'} is not here" in toc
    assert "href='#planning_suite'" not in toc and "id='planning_suite'" not in page
    assert f"<code>emrm report --out {out} --quick</code>" in page

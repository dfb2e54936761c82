import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from emrm_drake.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "emrm_drake", *args],
                          capture_output=True, text=True, timeout=120)


def test_info_prints_joint_table(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "DOF: 7" in out
    assert "nominal length (q = 0, base to ee_tip): 400.0 mm" in out
    assert "module1_extension      prismatic  z     0.0 mm      30.0 mm" in out
    assert "module2_bend           revolute   y     -45.0 deg   45.0 deg" in out
    assert "end_effector_rotation  revolute   x" in out


def test_info_jpl_and_module_count(capsys):
    assert main(["info", "--model", "jpl"]) == 0
    out = capsys.readouterr().out
    assert "jpl_serpentine" in out and "DOF: 7" in out and "link3_yaw" in out
    assert main(["info", "--modules", "4"]) == 0
    assert "DOF: 13" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["info", "--modules", "0"], "argument --modules: must be an integer in 1..10 (got 0)"),
    (["info", "--modules", "11"], "argument --modules: must be an integer in 1..10 (got 11)"),
    (["info", "--modules", "two"], "argument --modules: must be an integer in 1..10"),
    (["info", "--model", "kuka"], "argument --model: invalid choice: 'kuka'"),
    (["frobnicate"], "argument COMMAND: invalid choice"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, needle):
    result = run(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert needle in lines[0]
    assert "Traceback" not in result.stderr


def test_models_check_reports_up_to_date():
    result = run("models")
    assert result.returncode == 0, result.stderr
    assert "models/emrm.sdf: up to date" in result.stdout


def _options():
    import argparse

    from emrm_drake.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if action.help == argparse.SUPPRESS:  # an old spelling, not shown
                continue
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                yield name, action, formatter._get_help_string(action) if action.help else ""


def test_every_option_explains_itself():
    """Help text, its range (numbers) and its default for every option of every command."""
    import argparse

    missing = []
    for name, action, text in _options():
        flag = f"{name} {action.option_strings[0]}"
        if not text:
            missing.append(f"{flag}: no help")
            continue
        describe = getattr(action.type, "describe", None)
        if describe and describe not in text:
            missing.append(f"{flag}: no range")
        if not (action.required or isinstance(action, argparse._StoreTrueAction)
                or "default" in text):
            missing.append(f"{flag}: no default")
    assert not missing


def test_help_states_units_where_a_number_has_one(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "simulated time, s (default: the scenario's) (in [0.001, 600] s)" in out


def test_committed_scenarios_are_listed_and_a_wrong_name_lists_them(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("case_study", "link_example", "reach_left", "reach_right", "reach_forward"):
        line = next(x for x in out.splitlines() if x.startswith(name))
        assert len(line.split(None, 1)[1]) > 20  # a description
    assert main(["simulate", "casestudy"]) == 2
    err = capsys.readouterr().err
    assert "casestudy is neither a file nor a committed scenario" in err and "case_study" in err


def test_progress_is_a_bar_on_a_terminal_and_lines_in_a_log(monkeypatch, capsys):
    from emrm_drake.runtime import simulation

    monkeypatch.setattr(simulation, "PROGRESS_LINE_PERIOD", 0.0)
    p = simulation.Progress(4.0, "lines", "simulated", "s")
    for k in range(1, 5):
        p.update(float(k))
    p.close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("simulated: 4/4 s")
    monkeypatch.setattr(simulation, "PROGRESS_LINE_PERIOD", 3600.0)
    p = simulation.Progress(4.0, "lines", "simulated", "s")
    p.update(4.0)
    quiet = simulation.Progress(4.0, False)
    quiet.update(4.0)
    assert capsys.readouterr().err == ""  # at most one line per period; none when off


def test_set_takes_the_fields_that_have_a_flag_too(tmp_path, capsys):
    """--set controller=... and --set duration=... (fields sweep --vary takes) run; a
    flag given beside them wins."""
    out = tmp_path / "run"
    assert main(["simulate", "case_study", "--no-replay", "--out", str(out),
                 "--set", "controller=pd", "--set", "duration=0.05"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "pd" and m["sim_time_s"] == pytest.approx(0.05)
    assert main(["simulate", "case_study", "--no-replay", "--out", str(out),
                 "--set", "duration=5", "--duration", "0.04", "--controller", "smc",
                 "--set", "controller=pd"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "smc" and m["sim_time_s"] == pytest.approx(0.04)
    assert main(["simulate", "case_study", "--out", str(out), "--set", "controller=nope"]) == 2
    assert "controller must be one of" in capsys.readouterr().err


def test_simulate_a_joint_sine_scenario_prints_its_tracking_errors(tmp_path, capsys):
    out = tmp_path / "link"
    assert main(["simulate", "link_example", "--duration", "0.2", "--no-replay",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "steady RMS joint error" in printed and "goal" not in printed
    assert (out / "metrics.json").is_file()


def test_version(capsys):
    from emrm_drake import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"emrm {__version__}"


@pytest.mark.parametrize("uid, root_flag", [("0", True), ("1000", False)])
def test_make_lab_binds_loopback_with_a_token_as_root_and_as_a_user(uid, root_flag):
    import shutil
    import subprocess
    from pathlib import Path

    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run(["make", "-n", "-B", "lab", f"USER_ID={uid}"], cwd=root,
                         capture_output=True, text=True, check=True).stdout
    line = next(x for x in out.splitlines() if "jupyter lab" in x)
    assert "--ip=127.0.0.1" in line and "--no-browser" in line
    assert ("--allow-root" in line) == root_flag
    assert "token" not in line  # JupyterLab's own token stays on; it prints the URL with it


def _subcommands():
    from emrm_drake.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices


CONVENTIONS = {"--seed": "SEED", "--run-seed": "SEED", "--search-seed": "SEED", "--out": "DIR",
               "--md": "FILE", "--samples": "N"}


def test_every_subcommand_follows_the_cli_conventions(capsys):
    """Lower-case options, one metavar per option name, a default --out everywhere, the
    scenario positional, and "the dissertation" (never "the seed's") in every help."""
    import argparse

    metavars = {}
    for name, sub in _subcommands().items():
        shown = [a for a in sub._actions if a.help != argparse.SUPPRESS]
        for action in shown:
            for option in action.option_strings:
                assert option == option.lower(), f"{name} {option}"
                if option in CONVENTIONS:
                    assert action.metavar == CONVENTIONS[option], f"{name} {option}"
                metavars.setdefault(option, set()).add(action.metavar)
            if "--out" in action.option_strings:
                assert not action.required, f"{name}: --out has no default"
        assert not any("--scenario" in a.option_strings for a in shown), name
        text = sub.format_help()
        for phrase in ("the seed's", "seed ch.", "seed eq.", "seed Fig."):
            assert phrase not in text, f"{name}: {phrase}"
    for option, shown in metavars.items():
        if option not in VALUE_FORMS:
            assert len(shown) == 1, (option, shown)


# options whose value takes a different form by command: one count, a range, a list
VALUE_FORMS = {"--modules"}


def test_the_top_level_help_and_version_print(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--version" in out and "COMMAND" in out
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("emrm ")


def test_an_old_spelling_is_accepted_with_one_line_naming_the_new(tmp_path, capsys):
    assert main(["design", "--K1", "0.5", "--samples", "10000", "--max-modules", "1",
                 "--out", str(tmp_path / "d")]) == 0
    err = capsys.readouterr().err
    assert "emrm: warning: --K1 is deprecated, use --k1" in err


def test_models_write_refuses_an_installed_package(monkeypatch, tmp_path, capsys):
    from emrm_drake.cli import arm

    monkeypatch.setattr(arm, "installed_package", lambda path: True)
    assert main(["models", "--write"]) == 2
    err = capsys.readouterr().err
    assert "would write into the installed package" in err and "--out models writes" in err
    assert main(["models", "--write", "--out", str(tmp_path / "sdf")]) == 0
    assert sorted(p.name for p in (tmp_path / "sdf").iterdir()) == ["emrm.sdf",
                                                                     "jpl_serpentine.sdf"]


SOURCE_AS_SEED = re.compile(r"\b(the seed's|the seed (says|prints|writes|has|gives|uses)|"
                            r"seed (eq|fig|ch|table)\b|seed errata|seed forms|"
                            r"seed: (\[|\"))", re.IGNORECASE)


def test_user_facing_text_calls_the_source_the_dissertation():
    """"Seed" means a random seed: the README, the docs and the notebooks (their text and
    their stored outputs) call the source document the dissertation."""
    root = Path(__file__).resolve().parent.parent
    texts = {p: p.read_text() for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))]}
    for p in sorted((root / "notebooks").glob("*.ipynb")):
        cells = json.loads(p.read_text())["cells"]
        texts[p] = "\n".join("".join(c["source"]) + "".join(
            "".join(o.get("text", "")) for o in c.get("outputs", [])) for c in cells)
    found = [f"{p.name}: {m.group(0)!r}" for p, text in texts.items()
             for m in SOURCE_AS_SEED.finditer(text)]
    assert not found, found


def test_warm_compiles_the_cores_or_says_why_not(monkeypatch, capsys):
    from emrm_drake.runtime import jit

    monkeypatch.setenv("EMRM_JIT", "0")
    assert main(["warm"]) == 0
    assert "EMRM_JIT=0: the numpy path runs, nothing to compile" in capsys.readouterr().out
    if not jit.COMPILED:
        return
    monkeypatch.delenv("EMRM_JIT")
    assert main(["warm"]) == 0  # the cache is warm here (make test warms it)
    out = capsys.readouterr().out
    assert out.startswith("numeric cores ready in ") and str(jit.cache_dir()) in out
    assert any(jit.cache_dir().rglob("*.nbi"))  # numba's index files

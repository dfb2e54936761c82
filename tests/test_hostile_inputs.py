"""Scenario files and arguments as untrusted input: every hostile or malformed case ends
as one short line on stderr, exit code 2, bounded time and memory, and nothing written.

Each case runs the real command line in a subprocess with an address-space limit, so an
input that would exhaust the machine fails the test instead of the machine."""

import os
import resource
import signal
import subprocess
import sys
import textwrap
import time

import pytest

MEMORY_LIMIT = 3 << 30  # bytes of address space for one refused command
TIME_LIMIT = 60.0  # s for one refused command (importing pydrake is most of it)


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def emrm(*args, cwd=None, timeout=TIME_LIMIT):
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "emrm_drake", *map(str, args)],
                            capture_output=True, text=True, timeout=timeout, cwd=cwd,
                            preexec_fn=_limit_memory)
    return result, time.monotonic() - start


def alias_bomb(levels: int = 8, width: int = 10) -> str:
    lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]")
    lines.append(f"name: *a{levels}")
    return "\n".join(lines) + "\n"


ROCK = "obstacles: [{name: rock, shape: sphere, radius: 0.01, position: [0.04, 0.05, 0.45]}]\n"
# id -> (scenario file text or bytes, or None for case_study; extra argv; what stderr says).
# In argv, "{tmp}" is the test's directory and "{s}" the scenario file.
CASES = {
    "name_absolute": ("name: /tmp/elsewhere\n", [], "name must be"),
    "name_parent": ("name: ../../x\n", [], "name must be"),
    "alias_bomb": (alias_bomb(), [], "YAML nodes"),
    "too_big": ("name: x\n" + "# pad\n" * 200_000, [], "at most 1048576 bytes"),
    "deep": ("name: " + "[" * 5000 + "]" * 5000 + "\n", [], "YAML"),
    "syntax": ("name: [x\n", [], "not valid YAML"),
    "nul": (b"name: x\x00\n", [], "not valid YAML"),
    "not_utf8": (b"name: caf\xe9\n", [], "not UTF-8"),
    "directory": (None, ["simulate", "{tmp}"], "is a directory"),
    "duplicate_key": ("name: x\nseed: 1\nseed: 2\n", [], "appears twice"),
    "private_key": ("_hidden: 1\nname: x\n", [], "'_hidden'"),
    "huge_duration": ("name: x\nduration: 1.0e+9\n", [], "duration must be"),
    "infinite": ("name: x\nduration: .inf\n", [], "duration must be"),
    "nan": ("name: x\nuncertainty: .nan\n", [], "uncertainty must be"),
    "big_seed": (f"name: x\nseed: {2 ** 31}\n", [], "seed must be"),
    "steep_surface": ("name: x\nsliding_slope: 1.0e+6\n", [], "sliding_slope must be"),
    "ee_effort_negative": ("name: x\nee_effort: -2.0\n", [], "ee_effort must be"),
    "tangent_release_unknown": ("name: x\nplanner: {tangent_release: sometimes}\n", [],
                                "planner.tangent_release must be one of"),
    "goal_in_obstacle": ("name: x\ngoal: {position: [0.04, 0.05, 0.45]}\n" + ROCK, [],
                         "goal.position is inside obstacles.rock"),
    "goal_below_base": ("name: x\ngoal: {position: [0.2, 0.0, -0.05]}\n", [],
                        "goal.position must lie above the base"),
    "goal_in_module_1": ("name: x\ngoal: {position: [0.0, 0.005, 0.1]}\n", [],
                         "inside the arm's first module"),
    "eq78_on_seven_joints": ("name: x\ndisturbance: eq78\n", [], "disturbance"),
    "unwritable_out": (None, ["simulate", "case_study", "--out", "{tmp}/a.yaml/sub"], "--out"),
    "scheduler": (None, ["sweep", "case_study", "--scheduler", "nonsense"], "--scheduler"),
    "sweep_duration": (None, ["sweep", "case_study", "--vary", "duration=1e4"],
                       "duration must be"),
    "tune_duration": (None, ["tune", "case_study", "--controller", "smc", "--duration", "1e4"],
                      "--duration"),
    "flag_duration": (None, ["simulate", "case_study", "--duration", "601"], "--duration"),
    # the other commands that read a scenario file read it through the same bounded reader
    "sweep_too_big": ("name: x\n" + "# pad\n" * 200_000, ["sweep", "{s}", "--vary", "seed=1"],
                      "at most 1048576 bytes"),
    "tune_too_big": ("name: x\n" + "# pad\n" * 200_000, ["tune", "{s}", "--controller", "smc"],
                     "at most 1048576 bytes"),
    "tune_not_utf8": (b"name: caf\xe9\n", ["tune", "{s}", "--controller", "smc"], "not UTF-8"),
    "compare_alias_bomb": (alias_bomb(), ["compare", "{s}"], "YAML nodes"),
    # an obstacle's name of 60 000 characters made Drake crash with SIGSEGV
    "obstacle_name_long": ("name: x\nobstacles: [{name: " + "n" * 60_000 + ", radius: 0.01, "
                           "position: [0.3, 0.3, 0.1]}]\n", [], "obstacles.name must be 1-64"),
    "set_tiny_time_step": (None, ["simulate", "case_study", "--set", "time_step=1e-9"],
                           "time_step must be a number in [5e-05, 0.01] s"),
    # output paths (the in-process cases: tests/test_outputs.py)
    "sweep_out_under_a_file": (None, ["sweep", "case_study", "--out", "{tmp}/a.yaml/sub"],
                               "cannot be written"),
    "tune_out_under_a_file": (None, ["tune", "case_study", "--controller", "smc", "--out",
                                     "{tmp}/a.yaml/sub"], "cannot be written"),
    "tune_out_a_users_directory": (None, ["tune", "case_study", "--controller", "smc",
                                          "--out", "{tmp}"], "not an emrm tune"),
}

# Values that were accepted and then hung, exhausted memory, or crashed late (NaN, an
# overflow, LinAlgError, QhullError, an AssertionError from Drake's loader): each is
# refused at load time with one line naming the field and its range.
LOADER_CASES = {
    "time_step: 1.0e-9": "time_step must be a number in [5e-05, 0.01] s",
    "time_step: 1.0e-4\nduration: 600": "time_step must be at least duration / 1000000",
    "planner: {period: 1.0e-9}": "planner.period must be a number in [0.001, 0.1] s",
    "ik: {period: 1.0e-9}": "ik.period must be a number in [0.001, 0.1] s",
    "control: {period: 1.0e-12}": "control.period must be a number in [5e-05, 0.01] s",
    "planner: {tool_points: 1000000000}": "planner.tool_points must be an integer in 1..64",
    "disturbance_scale: 1.0e300": "disturbance_scale must be a number in [0, 100]",
    "ik: {damping: 0}": "ik.damping must be a number in [1e-06, 1] m",
    "planner: {influence_distance: 1.0e300}": "planner.influence_distance must be a number",
    "ik: {limit_margin: 1.0e308}": "ik.limit_margin must be a number in [0, 0.01]",
    "joint_sine: {period: 1.0e-300}": "joint_sine.period must be a number in [0.1, 600] s",
    "obstacles: [{name: r, radius: 1.0e-308, position: [0.3, 0.3, 0.1]}]":
        "obstacles.r.radius must be a number in [0.0001, 10] m",
    "obstacles: [{name: r, shape: box, size: [1.0e300, 1, 1], position: [0.3, 0.3, 0.1]}]":
        "obstacles.r.size[0] must be a number in [0.0001, 10] m",
    "obstacles: [{name: r, radius: 0.01, position: [1.0e24, 0.3, 0.1]}]":
        "obstacles.r.position[0] must be a number in [-10, 10] m",
    "goal: null": "goal must be a mapping (got None)",
    "planner: null": "planner must be a mapping (got None)",
    "control: null": "control must be a mapping (got None)",
    "goal: [0.0, 0.0, 0.3]": "goal must be a mapping (got [0.0, 0.0, 0.3])",
    "obstacles: {a: 1}": "obstacles must be a list of mappings",
    "modules: '2'": "modules must be an integer (got '2')",
    "modules: 0x2": "modules must be an integer (got '0x2')",
    "modules: 2.0": "modules must be an integer (got 2.0)",
    "end_effector: 'false'": "end_effector must be true or false (got 'false')",
    "end_effector: no": "end_effector must be true or false (got 'no')",
    "description: " + "d" * 501: "description must be a string of at most 500 characters",
    "obstacles: [" + ", ".join(f"{{name: s{k}, radius: 0.001, position: [0.3, 0.3, "
                               f"{0.01 * k + 0.02:.2f}]}}" for k in range(201)) + "]":
        "obstacles must be a list of at most 200 obstacles",
}


@pytest.mark.parametrize("text", sorted(LOADER_CASES))
def test_values_that_cost_unbounded_or_crash_later_are_refused_at_load(text):
    from emrm_drake.experiments.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError) as e:
        load_scenario(text=f"name: x\n{text}\n")
    assert LOADER_CASES[text] in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_the_geometry_check_pairs_the_arm_with_each_obstacle_only():
    """Obstacles may touch each other (no pair of them is queried, so the check is linear
    in their number); one that touches the arm is refused."""
    from emrm_drake.experiments.case_study import build_case_study, check_geometry
    from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path

    touching = [{"name": f"s{k}", "radius": 0.005, "position": [0.3 + 0.004 * k, 0.3, 0.1]}
                for k in range(200)]
    check_geometry(build_case_study(load_scenario(scenario_path("case_study"),
                                                  obstacles=touching)))
    touching[-1] = {"name": "hit", "radius": 0.02, "position": [0.0, 0.0, 0.1]}
    with pytest.raises(ScenarioError, match="obstacles.hit overlaps the arm"):
        check_geometry(build_case_study(load_scenario(scenario_path("case_study"),
                                                      obstacles=touching)))


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_input_is_one_line_exit_2_and_writes_nothing(tmp_path, case):
    text, argv, needle = CASES[case]
    (tmp_path / "a.yaml").write_text("name: a_file\n")  # a file where --out wants a dir
    if text is not None:
        path = tmp_path / "s.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        argv = argv or ["simulate", "{s}"]
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{s}", str(tmp_path / "s.yaml"))
            for a in argv]
    if "--out" not in argv:
        argv = argv + ["--out", str(tmp_path / "out")]
    before = sorted(p.name for p in tmp_path.iterdir())
    result, elapsed = emrm(*argv, cwd=tmp_path)
    assert result.returncode == 2, (result.returncode, result.stderr[-500:])
    err = result.stderr.strip()
    assert err.count("\n") == 0 and len(err) < 300, err[:600]
    assert needle in err, err
    assert elapsed < TIME_LIMIT
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "runs").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no file beside the input


def test_the_alias_bomb_is_refused_cheaply():
    """The 8-level bomb expands to 10^9 nodes; it is refused by counting, not expanding."""
    from emrm_drake.experiments.scenario import ScenarioError, load_scenario

    start = time.perf_counter()
    with pytest.raises(ScenarioError, match="YAML nodes"):
        load_scenario(text=alias_bomb(12, 10))
    assert time.perf_counter() - start < 1.0
    # aliases themselves are fine: a shared block used twice
    s = load_scenario(text="name: x\ngoal: {position: &p [0.04, 0.05, 0.45]}\n"
                           "planner: {}\nstart_q: []\n")
    assert s.goal.position == [0.04, 0.05, 0.45]


def test_yaml_1_2_numbers_are_numbers():
    from emrm_drake.experiments.scenario import ScenarioError, load_scenario

    s = load_scenario(text="name: x\nduration: 5e-2\nuncertainty: 1e-2\n"
                           "planner: {max_speed: 4E-2}\n")
    assert (s.duration, s.uncertainty, s.planner.max_speed) == (0.05, 0.01, 0.04)
    assert load_scenario(text="name: x\ndisturbance_bound: [1e3]\n").disturbance_bound == [1e3]
    for big in ("1e308", "1e309"):  # in range as YAML, beyond the field's; inf
        with pytest.raises(ScenarioError, match=r"disturbance_bound.0. must be a number in "
                                                r"\[0, 10000\] N or N m"):
            load_scenario(text=f"name: x\ndisturbance_bound: [{big}]\n")


@pytest.mark.parametrize("modules", [3, 6, 10])
def test_every_module_count_runs_with_eq79(modules, tmp_path):
    """A valid input runs: eq. 79 is read for N modules."""
    from emrm_drake.experiments.scenario import hyper_redundant_scenario
    from emrm_drake.experiments.case_study import run_scenario

    s = hyper_redundant_scenario(modules, duration=0.05, disturbance="eq79")
    m = run_scenario(s, None, replay=False, plots=False)
    assert len(m["rms_joint_error_per_joint"]) == 3 * modules + 1
    assert m["collision_steps"] == m["touch_steps"] == 0


# ------------------------------------------------------------------ crash safety


def _kill_mid_write(out, tmp_path, *, replay: bool):
    """Start a run into `out` that blocks while writing its files; SIGKILL it there."""
    gate = tmp_path / "gate"
    code = textwrap.dedent(f"""
        import os, time
        from emrm_drake.runtime import files
        real = files.save_npz
        def slow(path, **arrays):
            real(path, **arrays)
            open({str(gate)!r}, "w").close()
            time.sleep(60)  # killed here: the replay is written, log.npz too, no metrics
        files.save_npz = slow
        import emrm_drake.experiments.case_study as cs
        cs.save_npz = slow
        from emrm_drake import load_scenario, scenario_path, run_scenario
        run_scenario(load_scenario(scenario_path("case_study"), duration=0.1, seed=7),
                     {str(out)!r}, replay={replay})
    """)
    proc = subprocess.Popen([sys.executable, "-c", code])
    deadline = time.monotonic() + 120
    while not gate.exists():
        assert proc.poll() is None, "the run ended before it was killed"
        assert time.monotonic() < deadline
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_a_run_killed_mid_write_leaves_the_previous_run_whole(tmp_path):
    from emrm_drake import load_scenario, run_scenario, scenario_path

    out = tmp_path / "run"
    run_scenario(load_scenario(scenario_path("case_study"), duration=0.1, seed=3), out,
                 replay=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert "metrics.json" in before and "replay.html" not in before
    _kill_mid_write(out, tmp_path, replay=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched, whole
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".run.")]
    assert leftovers  # the killed run's partial directory, beside it
    # the next run cleans it up, and replaces the previous run whole
    run_scenario(load_scenario(scenario_path("case_study"), duration=0.1, seed=4), out,
                 replay=False)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run.")]
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["seed"] == 4
    assert sorted(metrics["files"]) == sorted(p.name for p in out.iterdir()
                                              if not p.name.startswith("."))
    assert not (out / "replay.html").exists()


def test_a_first_run_killed_mid_write_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    _kill_mid_write(out, tmp_path, replay=False)
    assert not out.exists()


def test_files_are_readable_by_others(tmp_path):
    from emrm_drake import load_scenario, run_scenario, scenario_path

    old = os.umask(0o022)
    try:
        run_scenario(load_scenario(scenario_path("case_study"), duration=0.05), tmp_path / "r",
                     replay=False)
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "r").iterdir()}
    assert set(modes.values()) == {0o644}, modes
    assert (tmp_path / "r").stat().st_mode & 0o777 == 0o755


def test_a_directory_of_other_files_is_not_replaced(tmp_path):
    precious = tmp_path / "home"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    result, _ = emrm("simulate", "case_study", "--duration", "0.05", "--no-replay",
                     "--out", precious)
    assert result.returncode == 2 and "not an emrm run" in result.stderr
    assert (precious / "thesis.tex").read_text() == "years of work"


def _limit_file_size(limit: int):
    def preexec():
        _limit_memory()
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit: EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_a_file_size_limit_is_one_line_and_leaves_nothing_half_written(tmp_path):
    """As a full disk would: the write fails (EFBIG), the error names the file, exit 2."""
    out = tmp_path / "suite"
    result = subprocess.run([sys.executable, "-m", "emrm_drake", "suite", "--count", "1",
                             "--modules", "2", "--out", str(out)], capture_output=True,
                            text=True, timeout=TIME_LIMIT, cwd=tmp_path,
                            preexec_fn=_limit_file_size(700))
    # a loaded machine may take long enough for a progress line before it
    *progress, err = result.stderr.strip().splitlines()
    assert result.returncode == 2 and all(p.startswith("suite: ") for p in progress), (
        result.returncode, result.stderr[-800:])
    assert err == f"emrm: error: {out / 'suite_m2_000.yaml'}: File too large", err
    assert list(tmp_path.iterdir()) == []


def test_the_documented_bounds_are_the_codes():
    from pathlib import Path

    from emrm_drake.experiments.scenario import scenario_bounds

    doc = (Path(__file__).resolve().parent.parent / "docs" / "case_study.md").read_text()
    for name, allowed in scenario_bounds():
        assert f"| `{name}` | {allowed} |" in doc, name

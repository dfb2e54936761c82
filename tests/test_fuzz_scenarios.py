"""The scenario loader under property-based fuzzing (hypothesis): every committed scenario,
mutated (types, nulls, containers, extremes, unicode, long strings, enum values, unknown
and duplicate keys, nesting), either loads or is refused with one ScenarioError line;
accepted ones run to the end or are refused before simulating; a sample goes through the
command line. Derandomized, so CI sees the same cases every run; a larger run, opt-in
behind the `fuzz` marker (one to four minutes): `.venv/bin/python -m pytest -m fuzz
tests/test_fuzz_scenarios.py` (EMRM_FUZZ_EXAMPLES sets its size, default 5000)."""

import json
import math
import os
import subprocess
import sys

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from emrm_drake.experiments.scenario import (ScenarioError, committed_scenarios,  # noqa: E402
                                             load_scenario)

EXAMPLES = 300
LARGE = int(os.environ.get("EMRM_FUZZ_EXAMPLES", "5000"))
COMMITTED = {name: yaml.safe_load(path.read_text()) for name, path in
             committed_scenarios().items()}
NAMES = sorted(COMMITTED)

ATOMS = st.one_of(
    st.none(), st.booleans(),
    st.integers(-2 ** 70, 2 ** 70), st.sampled_from([0, 1, 2, 3, 10, 11, -1, 2 ** 31]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 5e-5, 1e-3, 0.01, 0.5, 1.0, 600.0, 1e308, -1e308]),
    st.text(max_size=20), st.text(min_size=1000, max_size=70_000, alphabet="ab\u00e9\u4e2d"),
    st.sampled_from(["belbic-smc", "smc", "pd", "sphere", "box", "capsule", "eq79",
                     "none", "trajopt-guided", "khatib", "desired", "first", "mo", "", ".",
                     "..", "../x", "x" * 65, "\u2603", "true", "0x2", "1e3", "- a"]))
VALUES = st.recursive(ATOMS, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.text(max_size=12), inner, max_size=4)), max_leaves=12)


def _paths(node, prefix=()):
    """Every (path, value) of a parsed scenario, containers included."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


def _set(root, path, value):
    node = root
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


@st.composite
def mutated_texts(draw):
    """A committed scenario with one to three mutations, as YAML text."""
    import copy

    data = copy.deepcopy(COMMITTED[draw(st.sampled_from(NAMES))])
    extra = []
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(data) if p]
        kind = draw(st.sampled_from(["replace", "replace", "delete", "add", "duplicate",
                                     "nest", "field"]))
        if kind == "field":  # a known field of a known block, any value
            block = draw(st.sampled_from(["", "planner.", "ik.", "control.", "goal.",
                                          "control.belbic_smc.", "control.pd.", "joint_sine."]))
            leaf = draw(st.sampled_from([
                "period", "duration", "time_step", "modules", "seed", "radius", "mu",
                "bandwidth", "damping", "tool_points", "position", "rpy", "name", "shape",
                "influence_distance", "switching_gain", "obstacles", "controller"]))
            path = tuple((block + leaf).split("."))
            node = data
            for p in path[:-1]:
                node = node.setdefault(p, {}) if isinstance(node, dict) else node
            if isinstance(node, dict):
                node[path[-1]] = draw(VALUES)
        elif kind == "replace" and paths:
            _set(data, draw(st.sampled_from(paths)), draw(VALUES))
        elif kind == "delete" and paths:
            path = draw(st.sampled_from(paths))
            parent = data
            for p in path[:-1]:
                parent = parent[p]
            del parent[path[-1]]
        elif kind == "add":
            data[draw(st.text(min_size=1, max_size=10))] = draw(VALUES)
        elif kind == "nest":
            data[draw(st.sampled_from(["goal", "planner", "control", "ik"]))] = \
                draw(st.recursive(st.just({}), lambda x: st.dictionaries(
                    st.sampled_from(["a", "period", "goal"]), x, max_size=2), max_leaves=30))
        elif kind == "duplicate":
            extra.append(draw(st.sampled_from(["name", "seed", "modules", "duration"])))
    text = yaml.safe_dump(data, allow_unicode=True, sort_keys=False)
    return text + "".join(f"{k}: 1\n" for k in extra)


def _load(text):
    """The scenario, or None with a one-line refusal; anything else fails the test."""
    try:
        return load_scenario(text=text)
    except ScenarioError as e:
        message = str(e)
        assert message and "\n" not in message and len(message) < 400, message[:500]
        return None


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(mutated_texts())
def test_a_mutated_scenario_loads_or_is_refused_in_one_line(text):
    _load(text)


@pytest.mark.fuzz
@settings(max_examples=LARGE, derandomize=True, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(mutated_texts())
def test_many_mutated_scenarios_load_or_are_refused_in_one_line(text):
    _load(text)


@settings(max_examples=12, derandomize=True, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(mutated_texts())
def test_an_accepted_mutation_runs_or_is_refused_before_simulating(text):
    from emrm_drake.experiments.case_study import run_scenario

    scenario = _load(text)
    if scenario is None:
        return
    scenario.duration = min(scenario.duration, 0.03)
    try:
        metrics = run_scenario(scenario, None, replay=False, plots=False)
    except ScenarioError as e:  # the geometry check, before the simulation
        assert "\n" not in str(e)
        return
    assert metrics["sim_time_s"] == pytest.approx(scenario.duration, abs=2e-3)
    for key in ("rms_error_revolutes_rad", "final_position_error_m", "control_effort"):
        value = metrics.get(key)
        assert value is None or math.isfinite(value), (key, value)


@settings(max_examples=4, derandomize=True, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(mutated_texts())
def test_a_sample_through_the_command_line(tmp_path_factory, text):
    tmp = tmp_path_factory.mktemp("fuzz")
    path = tmp / "s.yaml"
    path.write_text(text)
    out = tmp / "out"
    result = subprocess.run([sys.executable, "-m", "emrm_drake", "simulate", str(path),
                             "--duration", "0.03", "--no-replay", "--out", str(out)],
                            capture_output=True, text=True, timeout=120, cwd=tmp)
    err = result.stderr.strip()
    assert result.returncode in (0, 2), (result.returncode, err[-800:])
    assert "Traceback" not in err
    if result.returncode == 2:
        assert err.count("\n") == 0 and err.startswith("emrm: error:"), err[:600]
        assert not out.exists()
    else:
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["sim_time_s"] == pytest.approx(0.03, abs=2e-3)

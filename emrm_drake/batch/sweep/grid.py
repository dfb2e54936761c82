"""The grid of a sweep: the `--vary FIELD=V1,V2,...` grammar over the scenario's fields
(aliases included), the `--seeds` ranges, and `make_grid`, which expands them (and a
suite directory's files) into the runs and validates every combination before any run.
`SweepError` is the one-line refusal of every part of a sweep.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
import typing
from dataclasses import dataclass, field

from emrm_drake.experiments.scenario import RENAMED, Scenario
from emrm_drake.systems.controllers import controllers

# Aliases for the dissertation's symbols (chapter VI): K_m = K_r, phi, the slope lambda,
# and each controller's own (`Controller.aliases`: BELBIC's mu, alpha, beta, ...).
ALIASES = {
    "gain": "control.switching_gain",
    "K_m": "control.switching_gain",
    "K_r": "control.switching_gain",
    "phi": "control.boundary_layer",
    "slope": "sliding_slope",
    **{k: v for c in controllers().values() for k, v in c.aliases.items()},
}
NOT_VARIED = {"seed": "use --seeds", "name": "it only labels the scenario",
              "obstacles": "vary obstacle layouts with separate scenario files"}


class SweepError(ValueError):
    """A sweep that cannot start: one line naming the argument."""


# ------------------------------------------------------------------ grid parsing


def _field_type(path: str):
    """The Python type of the scenario field at dotted `path` (SweepError if none)."""
    cls, tp = Scenario, None
    parts = path.split(".")
    for k, part in enumerate(parts):
        if cls is None:
            raise SweepError(f"--vary {path}: {'.'.join(parts[:k])} is not a group of fields")
        names = [f.name for f in dataclasses.fields(cls)]
        if part not in names:
            where = ".".join(parts[:k])
            raise SweepError(f"--vary {path}: unknown field {part!r}"
                             f"{' in ' + where if where else ''} (allowed: {', '.join(names)})")
        tp = typing.get_type_hints(cls)[part]
        cls = tp if dataclasses.is_dataclass(tp) else None
    if cls is not None:
        raise SweepError(f"--vary {path}: a group of fields; vary one of its fields "
                         f"({', '.join(f.name for f in dataclasses.fields(cls))})")
    return tp


def resolve_field(name: str) -> tuple[str, object]:
    """(canonical dotted name, type) of a --vary field or alias."""
    path = ALIASES.get(name, name).replace("__", ".")
    if path in NOT_VARIED:
        raise SweepError(f"--vary {name}: not a sweep field ({NOT_VARIED[path]})")
    for old, new in RENAMED.items():  # an old field names its new place
        if path == old or path.startswith(old + "."):
            raise SweepError(f"--vary {name}: {old} has moved to {new}")
    tp = _field_type(path)
    origin = typing.get_origin(tp)
    if tp not in (int, float, str, bool) and not (origin is list and
                                                   typing.get_args(tp) == (float,)):
        raise SweepError(f"--vary {name}: fields of type {tp} cannot be varied")
    return path, tp


def _split_values(text: str) -> list[str]:
    """Split at commas outside brackets: `[0,0,0.4],[0,0,0.5]` is two values."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_value(name: str, tp, text: str):
    """`text` as a value of type `tp` (SweepError naming the field if it is not one)."""
    if text == "":
        raise SweepError(f"--vary {name}: empty value")
    if tp is bool:
        if text.lower() not in ("true", "false"):
            raise SweepError(f"--vary {name}: {text!r} is not true or false")
        return text.lower() == "true"
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise SweepError(f"--vary {name}: {text!r} is not an integer") from None
    if tp is float:
        try:
            value = float(text)
        except ValueError:
            raise SweepError(f"--vary {name}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise SweepError(f"--vary {name}: {text!r} is not a finite number")
        return value
    if tp is str:
        return text
    # list[float]; a bare number is a one-element list (one value for every joint)
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not (isinstance(value, list) and all(isinstance(v, (int, float)) and
                                            not isinstance(v, bool) for v in value)):
        raise SweepError(f"--vary {name}: {text!r} is not a list of numbers like [0, 0, 0.4]")
    return [float(v) for v in value]


def canonical(value) -> str:
    """The text a value is stored and compared as in results.csv."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return json.dumps([float(v) for v in value])
    return str(value)


def parse_vary(texts: list[str]) -> dict[str, list]:
    """{canonical field: [typed values]} from `FIELD=V1,V2,...` strings, in order."""
    grid: dict[str, list] = {}
    for text in texts:
        name, sep, values = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise SweepError(f"--vary {text!r}: expected FIELD=V1,V2,...")
        path, tp = resolve_field(name)
        if path in grid:
            raise SweepError(f"--vary {name}: {path} is varied twice")
        parsed = [parse_value(name, tp, v) for v in _split_values(values)]
        seen = set()
        for v in parsed:
            if canonical(v) in seen:
                raise SweepError(f"--vary {name}: the value {canonical(v)} is given twice")
            seen.add(canonical(v))
        grid[path] = parsed
    return grid


FILE_SEEDS = "file"  # --seeds file: every scenario keeps its own seed (a suite's files)


def parse_seeds(text: str, file_seeds: bool = False) -> list[int | None]:
    """`A-B` (inclusive), `A`, or comma-separated pieces of those: `1-30`, `1,4,7-9`; or,
    with `file_seeds` (a sweep), `file`: one run per scenario with the seed its file gives
    (None here)."""
    if text.strip() == FILE_SEEDS:
        if not file_seeds:
            raise SweepError("--seeds file is for emrm sweep (each scenario file's own seed)")
        return [None]
    seeds: list[int] = []
    for piece in text.split(","):
        piece = piece.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", piece)
        if not m:
            raise SweepError(f"--seeds: {piece!r} is not A-B or A with integers >= 0")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise SweepError(f"--seeds: {piece!r} is an empty range (B < A)")
        seeds.extend(range(a, b + 1))
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"--seeds: {text!r} names a seed twice")
    return seeds


def flatten_overrides(data: dict, prefix: str = "") -> dict:
    """{"control": {"pd": {"bandwidth": 5}}} -> {"control.pd.bandwidth": 5} (a snippet)."""
    out = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_overrides(value, path + "."))
        else:
            out[path] = value
    return out


# ------------------------------------------------------------------ the grid


@dataclass(frozen=True)
class Run:
    values: tuple  # typed values, in the grid's field order
    seed: int | None  # None: the scenario file's own

    def key(self) -> tuple[str, ...]:
        return tuple(canonical(v) for v in self.values) + (
            FILE_SEEDS if self.seed is None else str(self.seed),)


SUITE_FIELD = "scenario"  # the leading field of a sweep over a directory of scenarios
MAX_SUITE_FILES = 5000


@dataclass
class Grid:
    scenario_text: str  # the scenario (of a suite: every file's text, for the manifest)
    fields: list[str]
    values: list[list]
    seeds: list[int]
    base_overrides: dict = field(default_factory=dict)  # e.g. from --include
    suite: dict = field(default_factory=dict)  # file stem -> text: fields[0] is "scenario"

    def runs(self) -> list[Run]:
        return [Run(tuple(combo), seed)
                for combo in itertools.product(*self.values) for seed in self.seeds]

    def text(self, run: Run) -> str:
        return self.suite[run.values[0]] if self.suite else self.scenario_text

    def overrides(self, run: Run) -> dict:
        pairs = {f: v for f, v in zip(self.fields, run.values) if f != SUITE_FIELD}
        seed = {} if run.seed is None else {"seed": run.seed}
        return {**self.base_overrides, **pairs, **seed}

    def validate(self) -> None:
        """Load every combination (with the first seed): a ScenarioError becomes a
        SweepError naming the combination, before any run is submitted."""
        from emrm_drake.experiments.scenario import ScenarioError, load_scenario

        for combo in itertools.product(*self.values):
            run = Run(tuple(combo), self.seeds[0])
            try:
                load_scenario(text=self.text(run), **self.overrides(run))
            except ScenarioError as e:
                label = ", ".join(f"{f}={canonical(v)}" for f, v in zip(self.fields, combo))
                raise SweepError(f"{label or 'the scenario'}: {e}") from None


def make_grid(scenario_path, vary: list[str], seeds: str, include=None,
              overrides: dict | None = None) -> Grid:
    """The validated grid of an `emrm sweep` command line (SweepError on any bad part);
    `overrides` (e.g. the duration) apply to every run, after `include`'s fields."""
    from emrm_drake.experiments.scenario import (ScenarioError, load_scenario,
                                                 parse_yaml_mapping, read_scenario_text,
                                                 snippet_path)
    from emrm_drake.experiments.scenario import scenario_path as resolve

    suite = {}
    path = resolve(scenario_path)
    try:
        if path.is_dir():  # a suite: every *.yaml in it, one more grid axis
            files = sorted(path.glob("*.yaml"))
            if not files:
                raise SweepError(f"{scenario_path}: a directory without scenario files (*.yaml)")
            if len(files) > MAX_SUITE_FILES:
                raise SweepError(f"{scenario_path}: at most {MAX_SUITE_FILES} scenario files "
                                 f"(got {len(files)})")
            for f in files:
                try:
                    suite[f.stem] = read_scenario_text(f)
                except ScenarioError as e:
                    raise SweepError(f"{f}: {e}") from None
            text = "".join(f"# {k}\n{v}" for k, v in suite.items())
        else:
            text = read_scenario_text(path)
    except ScenarioError as e:
        raise SweepError(f"{scenario_path}: {e}") from None
    base = {}
    if include is not None:
        try:
            base = flatten_overrides(parse_yaml_mapping(read_scenario_text(
                snippet_path(include))))
            load_scenario(text=next(iter(suite.values()), text), **base)
        except ScenarioError as e:
            raise SweepError(f"--include {include}: {e}") from None
    base.update({k: v for k, v in (overrides or {}).items() if v is not None})
    grid_map = parse_vary(vary)
    fields, values = list(grid_map), list(grid_map.values())
    if suite:
        fields, values = [SUITE_FIELD] + fields, [list(suite)] + values
    grid = Grid(text, fields, values, parse_seeds(seeds, file_seeds=True), base, suite)
    grid.validate()
    return grid

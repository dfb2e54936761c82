"""Monte-Carlo sweeps of scenarios on Dask's distributed scheduler (`emrm sweep`).

`make_grid` expands the varied scenario fields (`--vary`) over the seeds and validates
every combination first; `run_sweep` runs each as one Dask task (a local cluster by
default, or `--scheduler`) and appends it to the resumable `ResultsTable`
(`DIR/results.csv`); `write_summary` and `box_plots` summarise it. The table, resume,
failure and summary rules: docs/sweeps.md, "`emrm sweep`".
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import re
import subprocess
import time
import traceback
import typing
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emrm_drake.runtime.files import save_figure, write_json, write_text
from emrm_drake.runtime.simulation import Progress, terminal_progress
from emrm_drake.experiments.scenario import Scenario
from emrm_drake.experiments.metrics import by_joint_kind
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

# The table's metric columns (scalars of case_study.run; absent ones stay empty).
METRICS = (
    "reach_and_hold", "outcome", "reached_goal", "time_to_goal_s", "in_goal_fraction_after_reaching", "ends_in_goal",
    "final_position_error_m", "final_orientation_error_rad", "goal_reach_shortfall_m",
    "min_obstacle_distance_m", "collision_steps", "max_active_obstacle_tasks", "planner_stalled",
    "max_reference_tracking_error_m", "rms_error_extensions_m", "rms_error_revolutes_rad",
    "max_error_extensions_m", "max_error_revolutes_rad", "steady_rms_error_extensions_m",
    "steady_rms_error_revolutes_rad", "iae", "control_effort", "chattering_tv_per_s",
    "hf_power_fraction", "du_sign_changes_per_s", "sim_time_s", "wall_time_s",
    "real_time_factor", "true_arm_max_length_m", "path_length_ratio", "planning_time_s",
    "planning_success", "planned_duration_s", "planning", "repulsion", "modules",
)
# Per-joint metrics over one kind of joint, so that each column has one unit (the joint
# errors come so from the run): (column, metric, how the joints combine, prismatic)
KIND_METRICS = (
    ("control_tv_extensions_n_per_s", "chattering_tv_per_s", "sum", True),
    ("control_tv_revolutes_nm_per_s", "chattering_tv_per_s", "sum", False),
)
METRICS = METRICS + tuple(k[0] for k in KIND_METRICS)
DEG = 180.0 / math.pi
# (metric, label in summary.md, scale for the label's unit)
SUMMARY_METRICS = (
    ("reach_and_hold", "reach and hold [fraction]", 1.0),
    ("reached_goal", "reached goal [fraction]", 1.0),
    ("ends_in_goal", "ends in goal [fraction]", 1.0),
    ("final_position_error_m", "final error [mm]", 1e3),
    ("final_orientation_error_rad", "final angle error [deg]", 180.0 / math.pi),
    ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
    ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
    ("steady_rms_error_extensions_m", "steady RMS error, extensions [mm]", 1e3),
    ("steady_rms_error_revolutes_rad", "steady RMS error, revolutes [deg]", DEG),
    ("control_tv_extensions_n_per_s", "control TV, extensions [N/s]", 1.0),
    ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0),
    ("hf_power_fraction", "HF power fraction", 1.0),
    ("collision_steps", "collision steps", 1.0),
    ("wall_time_s", "wall time [s]", 1.0),
)
KEY_STATUS = ("seed", "status", "error")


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


def parse_seeds(text: str) -> list[int]:
    """`A-B` (inclusive), `A`, or comma-separated pieces of those: `1-30`, `1,4,7-9`."""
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
    seed: int

    def key(self) -> tuple[str, ...]:
        return tuple(canonical(v) for v in self.values) + (str(self.seed),)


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
        return {**self.base_overrides, **pairs, "seed": run.seed}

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
    grid = Grid(text, fields, values, parse_seeds(seeds), base, suite)
    grid.validate()
    return grid


# ------------------------------------------------------------------ the worker side

DEFAULT_RUN_TIME_LIMIT = 600.0  # s of wall time per run; a run past it is a failed row


def case_study_metrics(scenario) -> dict:
    """The default run: the case study without replay, plots or files."""
    from emrm_drake.experiments.case_study import run_scenario

    return run_scenario(scenario, None, replay=False, progress=False, plots=False)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def execute(run_fn, scenario_text: str, overrides: dict,
            time_limit_s: float | None = DEFAULT_RUN_TIME_LIMIT) -> dict:
    """One run in a worker: never raises; a failure (a run past its wall-time limit
    included) is returned as its one-line error."""
    from emrm_drake.experiments.scenario import load_scenario
    from emrm_drake.runtime.simulation import time_limit

    start = time.perf_counter()
    try:
        scenario = load_scenario(text=scenario_text, **overrides)
        with time_limit(time_limit_s):
            metrics = run_fn(scenario)
        return {"status": "ok", "error": "", "metrics": metrics,
                "elapsed_s": time.perf_counter() - start}
    except Exception as e:  # a failed run is a result (docs/sweeps.md)
        return {"status": "error", "error": _one_line(e), "metrics": {},
                "traceback": traceback.format_exc(limit=8),
                "elapsed_s": time.perf_counter() - start}


# ------------------------------------------------------------------ the table


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


class ResultsTable:
    """`DIR/results.csv`: read what is there, append rows durably (docs/sweeps.md,
    "`emrm sweep`")."""

    def __init__(self, path: Path, fields: list[str]):
        self.path = Path(path)
        self.header = list(fields) + list(KEY_STATUS) + [m for m in METRICS if m not in fields]
        self.fields = list(fields)
        self.rows: list[dict] = []
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        raw = self.path.read_text()
        if raw and not raw.endswith("\n"):  # a row cut short by a hard kill
            raw = raw[: raw.rfind("\n") + 1]
            write_text(self.path, raw)
        reader = csv.reader(io.StringIO(raw))
        header = next(reader, None)
        if header is None:
            return
        if header[: len(self.fields) + 1] != self.fields + ["seed"]:
            old = header[: header.index("seed")] if "seed" in header else header
            raise SweepError(f"{self.path} holds a sweep over ({', '.join(old)}); this one "
                             f"varies ({', '.join(self.fields)}): use another --out")
        self.header = header  # append in the file's columns, whatever METRICS is now
        rows = [dict(zip(header, cells)) for cells in reader if len(cells) == len(header)]
        by_key: dict[tuple, dict] = {}
        for r in rows:  # one row per run: an "ok" row wins, else the first
            k = self.key(r)
            if k not in by_key or (by_key[k]["status"] != "ok" and r["status"] == "ok"):
                by_key[k] = r
        self.rows = list(by_key.values())
        if len(self.rows) < len(rows):  # written twice (e.g. by two sweeps at once)
            self._rewrite()

    def _rewrite(self) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, self.header, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(self.rows)
        write_text(self.path, buf.getvalue())

    def key(self, row: dict) -> tuple[str, ...]:
        return tuple(row[f] for f in self.fields) + (row["seed"],)

    def done(self) -> dict[tuple, str]:
        return {self.key(r): r["status"] for r in self.rows}

    def drop_failed(self) -> int:
        kept = [r for r in self.rows if r["status"] == "ok"]
        dropped = len(self.rows) - len(kept)
        if dropped:
            self.rows = kept
            self._rewrite()
        return dropped

    def append(self, key: tuple[str, ...], result: dict) -> dict:
        row = dict(zip(self.fields + ["seed"], key))
        row["status"] = result["status"]
        row["error"] = result["error"]
        metrics = result.get("metrics") or {}
        for name, metric, how, prismatic in KIND_METRICS:
            if f"{metric}_per_joint" in metrics and name not in metrics:
                metrics = dict(metrics)
                metrics[name] = by_joint_kind(metrics, metric, how, prismatic)
        for name in METRICS:
            if name not in self.fields:  # a varied field (e.g. modules) keeps its value
                row[name] = _cell(metrics.get(name))
        buf = io.StringIO()
        w = csv.DictWriter(buf, self.header, extrasaction="ignore", lineterminator="\n")
        new = not self.path.exists() or self.path.stat().st_size == 0
        if new:
            w.writeheader()
        w.writerow(row)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        self.rows.append(row)
        return row


def run_file_name(fields: list[str], key: tuple[str, ...]) -> str:
    label = "_".join(f"{f.split('.')[-1]}-{v}" for f, v in zip(fields + ["seed"], key))
    label = re.sub(r"[^A-Za-z0-9.+-]+", "_", label)[:80]
    digest = hashlib.sha1("\x1f".join(key).encode()).hexdigest()[:8]
    return f"{label}-{digest}.json"


# ------------------------------------------------------------------ Dask


LOCAL_HOST = "127.0.0.1"  # every server a local cluster starts listens here by default
_SCHEDULER_ADDRESS = re.compile(r"(?:(tcp|tls)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})")


def check_scheduler_address(address: str) -> str:
    """`tcp://host:port` (or `host:port`, `tls://...`): what --scheduler accepts."""
    m = _SCHEDULER_ADDRESS.fullmatch(address or "")
    if not m or not 0 < int(m.group(3)) < 65536:
        raise SweepError(f"--scheduler must be an address like tcp://127.0.0.1:8786 "
                         f"(got {address[:80]!r})")
    return address if m.group(1) else f"tcp://{address}"


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                host: str = LOCAL_HOST):
    """A Dask client: on `scheduler` (an existing cluster) or on a local cluster of
    `workers` single-threaded processes (default: one per core) whose scheduler, workers
    and dashboard listen on `host` only (default 127.0.0.1; unauthenticated servers)."""
    import logging

    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise SweepError("emrm sweep needs Dask: pip install 'emrm_drake[sweep]'") from None
    if scheduler is not None:
        address = check_scheduler_address(scheduler)
        try:
            client = Client(address, timeout="10s")
        except Exception as e:  # OSError, TimeoutError, ValueError: one line
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({_one_line(e)})") \
                from None
        try:
            yield client
        finally:
            client.close()
        return
    with LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                      processes=True, host=host,
                      dashboard_address=f"{host}:0",  # no fixed port to clash on
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        yield client


def git_commit() -> str | None:
    """The package checkout's short commit, or None outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5,
                               cwd=Path(__file__).resolve().parent)
        if out.returncode == 0:
            return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


@dataclass
class SweepReport:
    total: int
    skipped: int
    ran: int
    failed: int
    results_csv: Path
    summary_md: Path


def _check_manifest(out: Path, grid: Grid, command: str | None) -> None:
    manifest = out / "sweep.json"
    digest = hashlib.sha256(grid.scenario_text.encode()).hexdigest()
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if old.get("scenario_sha256") != digest:
            raise SweepError(f"{out}: the base scenario changed since this sweep started "
                             f"(sweep.json); use another --out")
        if old.get("base_overrides", {}) != json.loads(json.dumps(grid.base_overrides)):
            raise SweepError(f"{out}: this sweep was started with other --include gains; "
                             f"use another --out")
    write_json(manifest, {
        "scenario_sha256": digest, "scenario": grid.scenario_text,
        "fields": grid.fields, "values": [[canonical(v) for v in vs] for vs in grid.values],
        "seeds": grid.seeds, "base_overrides": grid.base_overrides, "command": command,
        "git_commit": git_commit()})


def pending_runs(grid: Grid, out: str | Path, retry_failed: bool = False) -> int:
    """How many runs of `grid` are not yet in `out/results.csv` (no cluster needed)."""
    path = Path(out) / "results.csv"
    done = ResultsTable(path, grid.fields).done() if path.is_file() else {}
    return sum(1 for r in grid.runs()
               if done.get(r.key()) not in (("ok",) if retry_failed else ("ok", "error")))


def run_sweep(grid: Grid, out: str | Path, client, *, run_fn=case_study_metrics,
              retry_failed: bool = False, progress: bool | None = None,
              command: str | None = None, on_result=None,
              time_limit_s: float | None = DEFAULT_RUN_TIME_LIMIT,
              lock: bool = True) -> SweepReport:
    """Run every (combination, seed) of `grid` not yet in `out/results.csv` on `client`,
    appending each row as it finishes; then write summary.md. One sweep at a time writes
    to a directory (an exclusive lock on DIR/.sweep.lock; a second one is refused). Each
    run stops after `time_limit_s` of wall time as a failed row. `on_result(row)` is called
    after each row is written (tests use it to interrupt). With `lock=False` the caller
    holds `sweep_lock(out)` already."""
    out = Path(out)
    if not lock:
        return _run_sweep(grid, out, client, run_fn, retry_failed, progress, command,
                          on_result, time_limit_s)
    with sweep_lock(out):
        return _run_sweep(grid, out, client, run_fn, retry_failed, progress, command,
                          on_result, time_limit_s)


LOCK_FILE = ".sweep.lock"


@contextmanager
def sweep_lock(out):
    """The exclusive right to write to a sweep directory (created if missing, and removed
    again if the sweep wrote nothing into it)."""
    import fcntl

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out must be a directory (got the file {out})")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SweepError(f"--out {out} cannot be created ({e.strerror})") from None
    path = out / LOCK_FILE
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(f"another sweep is writing to {path.parent} (it holds "
                             f"{path.name}); wait for it or use another --out") from None
        try:
            yield
        finally:
            if created and [p.name for p in out.iterdir()] == [LOCK_FILE]:
                path.unlink()
                out.rmdir()
            fcntl.flock(f, fcntl.LOCK_UN)


def _run_sweep(grid, out, client, run_fn, retry_failed, progress, command, on_result,
               time_limit_s) -> SweepReport:
    from dask.distributed import as_completed

    table = ResultsTable(out / "results.csv", grid.fields)
    _check_manifest(out, grid, command)
    if retry_failed:
        table.drop_failed()
    done = table.done()
    runs = grid.runs()
    todo = [r for r in runs if r.key() not in done]
    skipped = len(runs) - len(todo)
    if progress is None:
        progress = terminal_progress()
    futures = {}
    if todo and client is None:
        raise ValueError("run_sweep: runs to do need a Dask client")
    for r in todo:
        fut = client.submit(execute, run_fn, grid.text(r), grid.overrides(r),
                            time_limit_s, pure=False)
        futures[fut] = r
    failed = 0
    bar = Progress(len(todo), progress, "sweep", "runs")
    try:
        for fut in (as_completed(futures) if futures else ()):
            r = futures.pop(fut)
            try:
                result = fut.result()
            except Exception as e:  # the worker died (KilledWorker) or the task was lost
                result = {"status": "error", "error": _one_line(e), "metrics": {}}
            row = table.append(r.key(), result)
            write_json(out / "runs" / run_file_name(grid.fields, r.key()),
                       {"overrides": grid.overrides(r), **result})
            failed += result["status"] != "ok"
            bar.update(bar.done + 1, f"{failed} failed")
            if on_result is not None:
                on_result(row)
    finally:
        bar.close()
        if futures:
            client.cancel(list(futures))
    summary = write_summary(out, table)
    return SweepReport(len(runs), skipped, len(todo), failed, table.path, summary)


# ------------------------------------------------------------------ summary


def cell_number(text: str) -> float | None:
    """A results.csv cell as a number (True/False as 1/0); None for an empty or non-numeric cell."""
    if text in ("", None):
        return None
    if text in ("true", "True"):
        return 1.0
    if text in ("false", "False"):
        return 0.0
    try:
        return float(text)
    except ValueError:
        return None


def group_stats(rows: list[dict], fields: list[str]) -> list[dict]:
    """Per group of varied values: runs, failures, mean and std of SUMMARY_METRICS."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[f] for f in fields), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple(_sort_key(v) for v in k)):
        members = groups[key]
        ok = [r for r in members if r["status"] == "ok"]
        stats = {}
        for name, _, _ in SUMMARY_METRICS:
            x = np.array([v for v in (cell_number(r.get(name) or "") for r in ok) if v is not None
                          and math.isfinite(v)])
            stats[name] = {"mean": float(x.mean()) if x.size else None,
                           "std": float(x.std(ddof=1)) if x.size > 1 else (0.0 if x.size else None),
                           "n": int(x.size)}
        out.append({"group": dict(zip(fields, key)), "runs": len(members),
                    "failed": len(members) - len(ok), "metrics": stats})
    return out


def _sort_key(v: str):
    n = cell_number(v)
    return (0, n, "") if n is not None else (1, 0.0, v)


def summary_markdown(stats: list[dict], fields: list[str], title: str) -> str:
    head = [*fields, "runs", "failed"] + [label for _, label, _ in SUMMARY_METRICS]
    lines = [f"# {title}", "",
             "Mean +- sample standard deviation over the successful seeds of each group "
             "(results.csv holds every run).", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for g in stats:
        cells = [g["group"][f] for f in fields] + [str(g["runs"]), str(g["failed"])]
        for name, _, scale in SUMMARY_METRICS:
            m = g["metrics"][name]
            if m["mean"] is None:
                cells.append("-")
            else:
                cells.append(f"{m['mean'] * scale:.4g} +- {m['std'] * scale:.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, table: ResultsTable) -> Path:
    stats = group_stats(table.rows, table.fields)
    write_json(out / "summary.json", {"fields": table.fields, "groups": stats})
    return write_text(out / "summary.md", summary_markdown(
        stats, table.fields, f"Sweep over {', '.join(table.fields) or 'seeds'}"))


def read_results(path: str | Path) -> tuple[list[str], list[dict]]:
    """(varied fields, rows) of a results.csv."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        rows = [r for r in reader if None not in r]
    fields = header[: header.index("seed")] if "seed" in header else []
    return fields, rows


def _label(field, value) -> str:
    """A controller's label (`emrm sweep --vary controller=...`), else the value."""
    c = controllers().get(value) if field == "controller" else None
    return c.label if c is not None else str(value)


def box_plots(results_csv: str | Path, png: str | Path, *, x: str, hue: str | None = None,
              metrics=(("final_position_error_m", "final position error [mm]", 1e3),
                       ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
                       ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
                       ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0)),
              log_metrics=("rms_error_extensions_m", "rms_error_revolutes_rad",
                           "control_tv_revolutes_nm_per_s")) -> Path:
    """One panel per metric: a box per value of `x`, side by side per value of `hue`."""
    fields, rows = read_results(results_csv)
    ok = [r for r in rows if r["status"] == "ok"]
    for name in (x, hue):
        if name is not None and name not in fields:
            raise SweepError(f"box plots: {name!r} is not a varied field of {results_csv} "
                             f"({', '.join(fields)})")
    xs = sorted({r[x] for r in rows}, key=_sort_key)
    hues = sorted({r[hue] for r in rows}, key=_sort_key) if hue else [None]
    from matplotlib import rcParams
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(metrics), 3.8))
    axes = fig.subplots(1, len(metrics))
    axes = np.atleast_1d(axes)
    width = 0.8 / len(hues)
    cycle = rcParams["axes.prop_cycle"].by_key()["color"]

    def color(field, value, k):  # a controller's own colour, else the cycle's
        if field == "controller" and value in controllers():
            return controllers()[value].color
        return cycle[k % len(cycle)]

    for ax, (name, label, scale) in zip(axes, metrics):
        for h, hv in enumerate(hues):
            data, pos = [], []
            for i, xv in enumerate(xs):
                vals = [cell_number(r[name]) for r in ok if r[x] == xv and (hue is None or r[hue] == hv)]
                data.append([v * scale for v in vals if v is not None])
                pos.append(i + (h - (len(hues) - 1) / 2) * width)
            bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                            manage_ticks=False)
            for i, patch in enumerate(bp["boxes"]):
                patch.set_facecolor(color(hue, hv, h) if hue else color(x, xs[i], 0))
                patch.set_alpha(0.6)
            if hue:
                ax.plot([], [], "s", color=color(hue, hv, h),
                        label=f"{hue.split('.')[-1]} = {_label(hue, hv)}")
        ax.set_xticks(range(len(xs)), [_label(x, v) for v in xs], rotation=20)
        ax.set_xlabel(x)
        ax.set_ylabel(label)
        if name in log_metrics:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if hue:
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, png)


def medians_markdown(results_csv: str | Path, *, x: str, hue: str | None = None) -> str:
    """Per (x, hue) group: medians (with min and max) of final error, RMS joint error and
    chattering TV over the successful seeds, and counts of goal and contact outcomes."""
    fields, rows = read_results(results_csv)
    for name in (x, hue):
        if name is not None and name not in fields:
            raise SweepError(f"{name!r} is not a varied field of {results_csv} "
                             f"({', '.join(fields)})")
    keys = sorted({(r[x], r[hue] if hue else "") for r in rows},
                  key=lambda k: (_sort_key(k[0]), _sort_key(k[1])))
    head = [x] + ([hue] if hue else []) + [
        "runs ok", "reach and hold", "reached goal", "ends in goal",
        "final error [mm] median [min, max]",
        "RMS error, extensions [mm] median [min, max]",
        "RMS error, revolutes [deg] median [min, max]",
        "control TV, extensions [N/s] median [min, max]",
        "control TV, revolutes [N m/s] median [min, max]", "runs with contact"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]

    def spread(vals, scale, fmt):
        v = np.array(vals) * scale
        return (f"{fmt.format(np.median(v))} [{fmt.format(v.min())}, {fmt.format(v.max())}]"
                if v.size else "-")

    for kx, kh in keys:
        group = [r for r in rows if r[x] == kx and (not hue or r[hue] == kh)]
        ok = [r for r in group if r["status"] == "ok"]

        def col(name):
            return [v for v in (cell_number(r.get(name) or "") for r in ok) if v is not None]

        def count(name):  # "-" for a column this table does not have
            vals = col(name)
            return str(sum(1 for v in vals if v > 0)) if vals else "-"

        cells = [kx] + ([kh] if hue else []) + [
            f"{len(ok)}/{len(group)}", count("reach_and_hold"), count("reached_goal"),
            count("ends_in_goal"),
            spread(col("final_position_error_m"), 1e3, "{:.1f}"),
            spread(col("rms_error_extensions_m"), 1e3, "{:.3g}"),
            spread(col("rms_error_revolutes_rad"), DEG, "{:.3g}"),
            spread(col("control_tv_extensions_n_per_s"), 1.0, "{:.0f}"),
            spread(col("control_tv_revolutes_nm_per_s"), 1.0, "{:.0f}"),
            count("collision_steps")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# Metrics of a paired comparison: (column, label, scale to the label's unit)
PAIRED_METRICS = (
    ("final_position_error_m", "final error [mm]", 1e3),
    ("rms_error_extensions_m", "RMS error, extensions [mm]", 1e3),
    ("rms_error_revolutes_rad", "RMS error, revolutes [deg]", DEG),
    ("control_tv_extensions_n_per_s", "control TV, extensions [N/s]", 1.0),
    ("control_tv_revolutes_nm_per_s", "control TV, revolutes [N m/s]", 1.0),
)


def paired_comparison(a: list[float], b: list[float]) -> dict:
    """Seed-paired a against b: how often a is lower, the medians of the per-seed ratios
    a / b and differences a - b, and the two-sided Wilcoxon signed-rank p (scipy's
    defaults; nan when every difference is zero)."""
    from scipy.stats import wilcoxon

    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(b != 0, a / b, np.nan)
    p = float(wilcoxon(a, b).pvalue) if np.any(d != 0) else float("nan")
    return {"pairs": int(a.size), "a_lower": int(np.sum(d < 0)), "a_higher": int(np.sum(d > 0)),
            "median_ratio": float(np.nanmedian(ratio)) if np.any(np.isfinite(ratio)) else float("nan"),
            "median_difference": float(np.median(d)), "p": p}


def paired_markdown(dirs, *, x: str = "controller", by: str | None = "uncertainty",
                    reference: list[str] | None = None, seeds=None, only_arms=None,
                    metrics=PAIRED_METRICS) -> str:
    """Arms = (sweep directory, value of `x`); every pair of arms (or every arm against
    the `reference` labels) compared seed by seed within each value of `by`, on the seeds
    both ran successfully (and, given `seeds`, only those; given `only_arms`, only those
    arms). Labels are "DIRNAME:VALUE"."""
    only = None if seeds is None else {str(int(v)) for v in seeds}
    arms: dict[str, dict[tuple[str, str], dict]] = {}
    for d in dirs:
        d = Path(d)
        fields, rows = read_results(d / "results.csv")
        for name in (x, by):
            if name is not None and name not in fields:
                raise SweepError(f"{d}: {name!r} is not a varied field ({', '.join(fields)})")
        for r in rows:
            if r["status"] == "ok" and (only is None or r["seed"] in only):
                arms.setdefault(f"{d.name}:{r[x]}", {})[(r[by] if by else "", r["seed"])] = r
    for keep in only_arms or []:
        if keep not in arms:
            raise SweepError(f"--arm {keep}: not an arm (arms: {', '.join(arms)})")
    if only_arms:
        arms = {k: v for k, v in arms.items() if k in only_arms}
    labels = list(arms)
    for ref in reference or []:
        if ref not in arms:
            raise SweepError(f"--reference {ref}: not an arm (arms: {', '.join(labels)})")
    pairs = [(a, b) for i, a in enumerate(labels) for b in labels[i + 1:]
             if not reference or (b in reference and a not in reference)
             or (a in reference and b not in reference)]
    pairs = [(b, a) if reference and a in reference else (a, b) for a, b in pairs]
    levels = sorted({k[0] for arm in arms.values() for k in arm}, key=_sort_key)
    head = ["a", "b"] + ([by] if by else []) + ["seeds"] + [
        f"{label}: a lower, ratio a/b, p" for _, label, _ in metrics]
    lines = ["Seed-paired: 'a lower' counts the seeds on which a's value is below b's; "
             "ratio = median of the per-seed a/b; p = two-sided Wilcoxon signed-rank "
             "(scipy.stats.wilcoxon, default settings).", "",
             "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for a, b in pairs:
        for level in levels:
            common = sorted({s for (lv, s) in arms[a] if lv == level}
                            & {s for (lv, s) in arms[b] if lv == level}, key=_sort_key)
            if not common:
                continue
            cells = [a, b] + ([level] if by else []) + [str(len(common))]
            for name, _, _ in metrics:
                va = [cell_number(arms[a][level, s].get(name) or "") for s in common]
                vb = [cell_number(arms[b][level, s].get(name) or "") for s in common]
                keep = [(u, v) for u, v in zip(va, vb) if u is not None and v is not None]
                if not keep:
                    cells.append("-")
                    continue
                c = paired_comparison(*zip(*keep))
                cells.append(f"{c['a_lower']}/{c['pairs']}, {c['median_ratio']:.3g}, "
                             f"{c['p']:.2g}")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)

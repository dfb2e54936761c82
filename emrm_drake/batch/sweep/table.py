"""A sweep's results table, `DIR/results.csv`: its columns, `ResultsTable` (read what is
there, append rows durably) and the reading side (`read_results`, `cell_number`,
`cell_sort_key`) that the summaries and the reports use.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from emrm_drake.batch.sweep.grid import SweepError
from emrm_drake.experiments.metrics import by_joint_kind
from emrm_drake.runtime.files import write_text

# The table's metric columns (scalars of case_study.run; absent ones stay empty).
METRICS = (
    "reach_and_hold", "reach_and_hold_position", "outcome", "reached_goal", "time_to_goal_s",
    "time_to_pose_s", "held_time_s", "in_goal_fraction_after_reaching", "ends_in_goal",
    "final_position_error_m", "final_orientation_error_rad", "goal_reach_shortfall_m",
    "min_obstacle_distance_m", "touch_steps", "collision_steps", "max_active_obstacle_tasks",
    "planner_stalled",
    "max_reference_tracking_error_m", "rms_error_extensions_m", "rms_error_revolutes_rad",
    "max_error_extensions_m", "max_error_revolutes_rad", "steady_rms_error_extensions_m",
    "steady_rms_error_revolutes_rad", "iae", "control_effort", "chattering_tv_per_s",
    "hf_power_fraction", "du_sign_changes_per_s", "sim_time_s", "wall_time_s",
    "real_time_factor", "true_arm_max_length_m", "path_length_ratio", "planning_time_s",
    "planning_success", "planned_duration_s", "planning_failure", "planning", "repulsion",
    "modules", "energy_J", "peak_torque_share", "tasks_given", "tasks_reached",
)
# Per-joint metrics over one kind of joint, so that each column has one unit (the joint
# errors come so from the run): (column, metric, how the joints combine, prismatic)
KIND_METRICS = (
    ("control_tv_extensions_n_per_s", "chattering_tv_per_s", "sum", True),
    ("control_tv_revolutes_nm_per_s", "chattering_tv_per_s", "sum", False),
)
METRICS = METRICS + tuple(k[0] for k in KIND_METRICS)
KEY_STATUS = ("seed", "status", "error")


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
        # never through a link planted in the directory; a row that cannot be written
        # whole (a full disk, a size limit) is cut off again
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        size = os.fstat(fd).st_size
        try:
            data = buf.getvalue().encode()
            while data:
                data = data[os.write(fd, data):]
            os.fsync(fd)
        except OSError as e:
            os.ftruncate(fd, size)
            raise OSError(e.errno, e.strerror, str(self.path)) from None
        finally:
            os.close(fd)
        self.rows.append(row)
        return row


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


def cell_sort_key(v: str):
    """The order of results.csv cells: numbers first, by value, then text."""
    n = cell_number(v)
    return (0, n, "") if n is not None else (1, 0.0, v)


def read_results(path: str | Path) -> tuple[list[str], list[dict]]:
    """(varied fields, rows) of a results.csv."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        rows = [r for r in reader if None not in r]
    fields = header[: header.index("seed")] if "seed" in header else []
    return fields, rows

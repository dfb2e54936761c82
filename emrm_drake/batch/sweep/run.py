"""Running a sweep on Dask: the client (an existing scheduler or a local cluster), one
run per task with its wall-time limit (`execute`), the directory's lock and manifest, and
`run_sweep`, which skips what `DIR/results.csv` already holds (resume) and appends each
finished run.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import subprocess
import time
import traceback
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

from emrm_drake.batch.sweep.grid import Grid, SweepError, canonical
from emrm_drake.batch.sweep.summary import write_summary
from emrm_drake.batch.sweep.table import ResultsTable
from emrm_drake.runtime.files import (MARKERS, OutputError, check_output_directory, shown,
                                      write_json)
from emrm_drake.runtime.signals import sigint_held
from emrm_drake.runtime.simulation import Progress, terminal_progress

DEFAULT_RUN_TIME_LIMIT = 600.0  # s of wall time per run; a run past it is a failed row
DEFAULT_WORKER_TIMEOUT = 60.0  # s a sweep waits on a cluster that has no worker left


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
        with sigint_held():  # the threads Dask starts as it imports inherit the block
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
            with sigint_held():
                client.close()
        return
    # Spawning a worker starts multiprocessing's resource tracker, which unblocks SIGINT
    # in the spawning thread (CPython's ensure_running, SIG_UNBLOCK, not the old mask):
    # started here, before the hold, Dask's threads and workers keep the block.
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    stack = ExitStack()
    try:
        with sigint_held():  # a cluster stopped half-way is not closed cleanly
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                processes=True, host=host,
                dashboard_address=f"{host}:0",  # no fixed port to clash on
                silence_logs=logging.CRITICAL))
            client = stack.enter_context(Client(cluster))
        yield client
    finally:
        with sigint_held():
            stack.close()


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


SWEEP_MARKER = MARKERS["sweep"]
LOCK_FILE = ".sweep.lock"
# what a sweep writes into its directory (and `emrm sweep-plot` beside them)
SWEEP_FILES = ("results.csv", "sweep.json", "summary.md", "summary.json", "runs",
               "medians.md", "box_plots.png", LOCK_FILE, SWEEP_MARKER)


def _started_before_markers(path: Path) -> bool:
    """A sweep directory written before sweep directories had their marker: its
    sweep.json (a regular file) records the base scenario's digest."""
    manifest = path / "sweep.json"
    try:
        if not stat.S_ISREG(os.lstat(manifest).st_mode):
            return False
        return "scenario_sha256" in json.loads(manifest.read_text())
    except (OSError, ValueError, TypeError):
        return False


def check_sweep_directory(out) -> Path:
    """Refuse, before any work, an --out a sweep must not write to: a file, a directory
    holding anything but an earlier sweep (its marker .emrm-sweep.json, or sweep.json of
    a sweep started before the marker), one this user cannot write, or one where a file
    the sweep writes is a symbolic link (never followed). Returns the directory."""
    try:
        out = check_output_directory(out, "sweep", in_place=True,
                                     earlier=_started_before_markers)
    except OutputError as e:
        raise SweepError(f"--out: {e}") from None
    for name in SWEEP_FILES:
        path = out / name
        if os.path.islink(path):
            raise SweepError(f"--out: {shown(path)} is a symbolic link; a sweep writes its own "
                             "files only: remove it or choose another --out")
    if (out / "runs").exists() and not (out / "runs").is_dir():
        raise SweepError(f"--out: {shown(out / 'runs')} is not a directory")
    return out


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
              lock: bool = True,
              worker_timeout_s: float | None = DEFAULT_WORKER_TIMEOUT) -> SweepReport:
    """Run every (combination, seed) of `grid` not yet in `out/results.csv` on `client`,
    appending each row as it finishes; then write summary.md. `out` is new, empty or an
    earlier sweep's (`check_sweep_directory`). One sweep at a time writes to a directory
    (DIR/.sweep.lock, created exclusively; a second one is refused). Each
    run stops after `time_limit_s` of wall time as a failed row. `on_result(row)` is called
    after each row is written (tests use it to interrupt). With `lock=False` the caller
    holds `sweep_lock(out)` already. A cluster that has had no worker for
    `worker_timeout_s` ends the sweep with a SweepError (the rows done are kept)."""
    out = check_sweep_directory(out)
    if not lock:
        return _run_sweep(grid, out, client, run_fn, retry_failed, progress, command,
                          on_result, time_limit_s, worker_timeout_s)
    with sweep_lock(out):
        return _run_sweep(grid, out, client, run_fn, retry_failed, progress, command,
                          on_result, time_limit_s, worker_timeout_s)


def _take_lock(path: Path) -> int:
    """Create `path` exclusively (never through a link) and hold an flock on it; one left
    by a sweep that was killed (no process holds its flock) is removed first."""
    import fcntl

    for attempt in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        except FileExistsError:
            if attempt == 0 and _remove_stale_lock(path):
                continue
            raise SweepError(f"another sweep is writing to {shown(path.parent)} (it holds "
                             f"{path.name}); wait for it or use another --out") from None
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, f"{os.getpid()}\n".encode())
        return fd
    raise AssertionError("unreachable")


def _remove_stale_lock(path: Path) -> bool:
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        return True  # gone meanwhile
    except OSError:  # a link (ELOOP): not ours to remove
        raise SweepError(f"--out: {shown(path)} is not a lock file this sweep can take; "
                         "remove it or choose another --out") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return False  # a live sweep holds it
    try:
        if os.lstat(path).st_ino == os.fstat(fd).st_ino:
            os.unlink(path)
    except FileNotFoundError:
        pass
    finally:
        os.close(fd)
    return True


@contextmanager
def sweep_lock(out):
    """The exclusive right to write to a sweep directory: DIR/.sweep.lock, created
    exclusively and removed on every way out (the directory too if the sweep wrote
    nothing into it). The directory is checked first (`check_sweep_directory`) and gets
    its marker."""
    out = check_sweep_directory(out)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SweepError(f"--out {shown(out)} cannot be created ({e.strerror})") from None
    path = out / LOCK_FILE
    fd = _take_lock(path)
    try:
        if not (out / SWEEP_MARKER).exists():
            write_json(out / SWEEP_MARKER, {"kind": "sweep"})
        yield
    finally:
        try:
            os.unlink(path)
        finally:
            os.close(fd)
        if created and sorted(os.listdir(out)) == [SWEEP_MARKER]:
            os.unlink(out / SWEEP_MARKER)
            out.rmdir()


def _workers(client) -> int:
    try:
        return len(client.nthreads())
    except (OSError, TimeoutError):  # the scheduler itself is unreachable: none either
        return 0


def _finished(futures, client, worker_timeout_s: float | None, results_csv: Path,
              poll_s: float = 0.05):
    """The futures as they finish (Dask's as_completed); a SweepError once the cluster has
    had no worker for `worker_timeout_s` (its tasks would otherwise wait forever)."""
    from dask.distributed import as_completed

    pending = as_completed(futures)
    check_every = min(1.0, worker_timeout_s / 4) if worker_timeout_s else None
    checked = without_since = None
    while not pending.is_empty():
        if pending.has_ready():
            yield next(pending)
            continue
        now = time.monotonic()
        if check_every is not None and (checked is None or now - checked >= check_every):
            checked = now
            if _workers(client):
                without_since = None
            elif without_since is None:
                without_since = now
            elif now - without_since >= worker_timeout_s:
                raise SweepError(f"no Dask worker for {worker_timeout_s:g} s "
                                 f"(--worker-timeout): the cluster lost every worker; the "
                                 f"runs done are kept in {results_csv} (run the same "
                                 f"command again to resume)")
        time.sleep(poll_s)


def _run_sweep(grid, out, client, run_fn, retry_failed, progress, command, on_result,
               time_limit_s, worker_timeout_s) -> SweepReport:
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
        for fut in (_finished(futures, client, worker_timeout_s, table.path)
                    if futures else ()):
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

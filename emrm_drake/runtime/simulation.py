"""Making and advancing a Drake simulator: in chunks, with an optional progress bar."""

from __future__ import annotations

import contextvars
import sys
import time
from contextlib import contextmanager

import numpy as np

_DEADLINE = contextvars.ContextVar("emrm_run_deadline", default=None)


class RunTimeout(RuntimeError):
    """A simulation that ran past the wall-time limit its caller set (`time_limit`)."""


@contextmanager
def time_limit(seconds: float | None):
    """Every `advance` inside stops with RunTimeout once `seconds` of wall time have
    passed (checked after each chunk of simulated time); None: no limit."""
    if seconds is None:
        yield
        return
    token = _DEADLINE.set((time.monotonic() + float(seconds), float(seconds)))
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def make_simulator(diagram, time_step: float):
    """A Simulator for a diagram whose dynamics are discrete at `time_step`. A continuous
    state that is left (e.g. the unused integral inside Drake's InverseDynamicsController
    of the computed-torque baseline, whose ki is 0) would make the default error-controlled
    integrator take sub-steps between the discrete events; it is integrated by explicit
    Euler at the plant step instead."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    simulator = Simulator(diagram)
    if diagram.num_continuous_states():
        ResetIntegratorFromFlags(simulator, "explicit_euler", time_step)
    return simulator


def release_diagram(diagram) -> None:
    """Let Python free `diagram` once nothing will use it again (call it last).

    pydrake keeps each Python-derived system (our planner, IK and pose sensor) alive from
    its C++ side, and ties every system to its diagram with references of its own; the
    two together keep a finished diagram, its plants and SceneGraph included, alive for
    good, so a process that builds one diagram per run (a sweep's worker) grows by a
    diagram per run. Dropping the ties lets the diagram go; the Python systems stay
    (`bench/sweep.py` measures what is left per run)."""
    from pydrake.systems.framework import Diagram

    stack = [diagram]
    while stack:
        system = stack.pop()
        if isinstance(system, Diagram):
            stack.extend(system.GetSystems())
        getattr(system, "__dict__", {}).pop("_pydrake_internal_ref_cycle_peers", None)


PROGRESS_LINE_PERIOD = 5.0  # s of wall time between progress lines off a terminal


def terminal_progress():
    """What a command shows while it works: a tqdm bar on a terminal, else (a log, CI,
    make) a plain line at most every PROGRESS_LINE_PERIOD s of wall time."""
    return True if sys.stderr.isatty() else "lines"


class Progress:
    """Progress of `total` units of work: a tqdm bar (`mode` True), lines on stderr at
    most every PROGRESS_LINE_PERIOD s (`mode` "lines"), or nothing (False)."""

    def __init__(self, total: float, mode=False, description: str = "", unit: str = "",
                 bar_format: str | None = None):
        self.total, self.mode, self.description, self.unit = total, mode, description, unit
        self.done = 0.0
        self._bar = None
        self._start = self._last = time.monotonic()
        if mode is True:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=description or None, unit=unit, leave=False,
                             file=sys.stderr, bar_format=bar_format, dynamic_ncols=True)

    def update(self, done: float, note: str = "") -> None:
        step, self.done = done - self.done, done
        if self._bar is not None:
            self._bar.update(step)
            if note:
                self._bar.set_postfix_str(note)
        elif self.mode == "lines":
            now = time.monotonic()
            if now - self._last >= PROGRESS_LINE_PERIOD:
                self._last = now
                print(f"{self.description or 'progress'}: {self.done:.4g}/{self.total:.4g} "
                      f"{self.unit}{', ' + note if note else ''} ({now - self._start:.0f} s)",
                      file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def advance(simulator, duration: float, *, progress=False, chunk: float = 0.05,
            on_chunk=None, description: str = "") -> None:
    """AdvanceTo(now + duration) in steps of `chunk` s of simulated time; `progress`: True
    for a tqdm bar on stderr, "lines" for a line every few seconds (`Progress`);
    `on_chunk(t)` is called after each step."""
    context = simulator.get_context()
    t0 = context.get_time()
    t_end = t0 + duration
    steps = max(1, int(np.ceil(duration / chunk)))
    bar = Progress(round(duration, 3), progress, description or "simulated", "s",
                   "{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")
    try:
        for k in range(1, steps + 1):
            t = min(t_end, t0 + k * duration / steps)
            simulator.AdvanceTo(t)
            deadline = _DEADLINE.get()
            if deadline is not None and time.monotonic() > deadline[0]:
                raise RunTimeout(f"the run exceeded its wall-time limit of {deadline[1]:g} s "
                                 f"at t = {t:.2f} s of {t_end:g} s simulated")
            bar.update(t - t0)
            if on_chunk is not None:
                on_chunk(t)
    finally:
        bar.close()

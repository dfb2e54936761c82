"""Making and advancing a Drake simulator: in chunks, with an optional progress bar."""

from __future__ import annotations

import contextvars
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


def advance(simulator, duration: float, *, progress: bool = False, chunk: float = 0.05,
            on_chunk=None, description: str = "") -> None:
    """AdvanceTo(now + duration) in steps of `chunk` s of simulated time; `progress=True`
    shows a tqdm bar (stderr); `on_chunk(t)` is called after each step."""
    context = simulator.get_context()
    t0 = context.get_time()
    t_end = t0 + duration
    steps = max(1, int(np.ceil(duration / chunk)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(duration, 3), desc=description or None, unit="sim s",
                   leave=False,
                   bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")
    try:
        for k in range(1, steps + 1):
            t = min(t_end, t0 + k * duration / steps)
            simulator.AdvanceTo(t)
            deadline = _DEADLINE.get()
            if deadline is not None and time.monotonic() > deadline[0]:
                raise RunTimeout(f"the run exceeded its wall-time limit of {deadline[1]:g} s "
                                 f"at t = {t:.2f} s of {t_end:g} s simulated")
            if bar is not None:
                bar.update(t - t0 - bar.n)
            if on_chunk is not None:
                on_chunk(t)
    finally:
        if bar is not None:
            bar.close()

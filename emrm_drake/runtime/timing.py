"""Where a simulation's wall time goes: timers around named Python callbacks, off unless a
`CallbackTimers` is active (the benches use it; nothing in a run pays for it otherwise),
and `patched_methods`, the class patching they and the benches' other probes share."""

from __future__ import annotations

import contextlib
import functools
import time


@contextlib.contextmanager
def patched_methods(targets, make):
    """For the block, each (owner, name) of `targets` is `make((owner, name), original)`;
    every original comes back on exit, also when patching fails halfway."""
    saved = []
    try:
        for owner, name in targets:
            original = getattr(owner, name)
            setattr(owner, name, make((owner, name), original))
            saved.append((owner, name, original))
        yield
    finally:
        for owner, name, original in reversed(saved):
            setattr(owner, name, original)


class CallbackTimers:
    """While active, the wall time and call count of each target callback.

    `targets` maps a label to (class, method name), e.g. {"planner":
    (PotentialFieldPlanner, "_update")}; it patches the classes, so the calls of systems
    built while it is active are counted (Drake keeps the callbacks a system declared)."""

    def __init__(self, targets: dict):
        self.targets = dict(targets)
        self.seconds = {label: 0.0 for label in self.targets}
        self.calls = {label: 0 for label in self.targets}
        self._patches = None

    def __enter__(self):
        labels = {target: label for label, target in self.targets.items()}

        def make(target, original):
            label = labels[target]

            @functools.wraps(original)
            def timed(*args, **kwargs):
                start = time.perf_counter()
                try:
                    return original(*args, **kwargs)
                finally:
                    self.seconds[label] += time.perf_counter() - start
                    self.calls[label] += 1
            return timed

        self._patches = patched_methods(list(self.targets.values()), make)
        self._patches.__enter__()
        return self

    def __exit__(self, *exc):
        patches, self._patches = self._patches, None
        return patches.__exit__(*exc) if patches is not None else False

    def reset(self) -> None:
        for label in self.targets:
            self.seconds[label], self.calls[label] = 0.0, 0


def real_time_line(simulated_s: float, simulation_wall_s: float, command_wall_s: float,
                   runs: int = 1) -> str:
    """The line a simulating command ends with: the simulated time, the wall time the
    simulations took and their real-time factor, and the whole command's wall time (the
    build, any planning, the metrics and the files included)."""
    what = f"{runs} runs: " if runs > 1 else ""
    factor = simulated_s / simulation_wall_s if simulation_wall_s > 0 else float("inf")
    return (f"{what}simulated {simulated_s:.1f} s in {simulation_wall_s:.1f} s of wall time, "
            f"{factor:.1f}x real time; the whole command took {command_wall_s:.1f} s")

"""Where a simulation's wall time goes: timers around named Python callbacks, off unless a
`CallbackTimers` is active (the benches use it; nothing in a run pays for it otherwise)."""

from __future__ import annotations

import functools
import time


class CallbackTimers:
    """While active, the wall time and call count of each target callback.

    `targets` maps a label to (class, method name), e.g. {"planner":
    (PotentialFieldPlanner, "_update")}; it patches the classes, so the calls of systems
    built while it is active are counted (Drake keeps the callbacks a system declared)."""

    def __init__(self, targets: dict):
        self.targets = dict(targets)
        self.seconds = {label: 0.0 for label in self.targets}
        self.calls = {label: 0 for label in self.targets}
        self._saved = []

    def __enter__(self):
        for label, (owner, name) in self.targets.items():
            original = getattr(owner, name)
            self._saved.append((owner, name, original))

            @functools.wraps(original)
            def timed(*args, _original=original, _label=label, **kwargs):
                start = time.perf_counter()
                try:
                    return _original(*args, **kwargs)
                finally:
                    self.seconds[_label] += time.perf_counter() - start
                    self.calls[_label] += 1

            setattr(owner, name, timed)
        return self

    def __exit__(self, *exc):
        for owner, name, original in reversed(self._saved):
            setattr(owner, name, original)
        self._saved.clear()
        return False

    def reset(self) -> None:
        for label in self.targets:
            self.seconds[label], self.calls[label] = 0.0, 0

"""The fixed cost of one Python system's periodic update in a Drake simulation, before it
computes anything: what merging two Python systems into one update could save.

    .venv/bin/python bench/python_systems.py [--updates 20000]

A diagram of a constant source and one Python LeafSystem with a periodic discrete update
(1 ms) is advanced through `--updates` updates; the same diagram without the update is
the baseline, subtracted. Variants add, one at a time, what the planner's and the
OCA-IK's updates do besides their arithmetic: read a vector input, read an abstract
(RigidTransform) input, read the own state, write four state groups. Microseconds per
update, best of three runs, printed with the plain update's cost as the ratio's unit.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.cli.args import HelpFormatter, int_in_range  # noqa: E402

PERIOD = 1e-3  # s

VARIANTS = {
    "no update (baseline)": (),
    "an empty update": ("update",),
    "+ read a vector input": ("update", "vector"),
    "+ read an abstract input": ("update", "vector", "abstract"),
    "+ read the own state": ("update", "vector", "abstract", "state"),
    "+ write four state groups": ("update", "vector", "abstract", "state", "write"),
}


class Probe(LeafSystem):
    def __init__(self, parts):
        super().__init__()
        self.parts = set(parts)
        self._vector = self.DeclareVectorInputPort("vector", 7)
        self._pose = self.DeclareAbstractInputPort("pose", Value(RigidTransform()))
        sizes = (3, 6, 2, 30)  # the planner's groups
        self._groups = [self.DeclareDiscreteState(n) for n in sizes]
        self._values = [np.zeros(n) for n in sizes]
        if "update" in self.parts:
            self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._update)

    def _update(self, context, discrete_state):
        if "vector" in self.parts:
            self._vector.Eval(context)
        if "abstract" in self.parts:
            self._pose.Eval(context)
        if "state" in self.parts:
            context.get_discrete_state(self._groups[3]).value()
        if "write" in self.parts:
            for group, value in zip(self._groups, self._values):
                discrete_state.set_value(group, value)


def run(parts, updates: int) -> float:
    builder = DiagramBuilder()
    probe = builder.AddSystem(Probe(parts))
    source = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
    pose = builder.AddSystem(ConstantValueSource(Value(RigidTransform())))
    builder.Connect(source.get_output_port(), probe.get_input_port(0))
    builder.Connect(pose.get_output_port(), probe.get_input_port(1))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(updates * PERIOD)
    return time.perf_counter() - start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--updates", type=int_in_range(100, 10**7), default=20000)
    args = ap.parse_args(argv)
    walls = {name: min(run(parts, args.updates) for _ in range(3))
             for name, parts in VARIANTS.items()}
    base = walls["no update (baseline)"]
    unit = (walls["an empty update"] - base) / args.updates * 1e6
    print(f"µs per update of one Python system, best of 3 runs of {args.updates} updates, "
          f"{os.cpu_count()} cores (the baseline diagram without the update subtracted)")
    for name, wall in walls.items():
        if name == "no update (baseline)":
            continue
        us = (wall - base) / args.updates * 1e6
        print(f"  {name:<28}{us:7.2f} µs  {us / unit:5.2f} x an empty update")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Closed-loop case-study diagram vs a plant-only simulation of the same duration.

    .venv/bin/python bench/case_study.py [--duration 2] [--rounds 3] [--out runs/bench/case_study]

The plant-only baseline is the scenario's station (`station.make_station`: the true
arm's discrete plant at 1 ms, its obstacles and SceneGraph) without disturbance and with
zero actuation, so no Python system runs in it; it is measured in the same run and
interleaved with the closed-loop runs (best of `rounds`), so machine noise hits both.

Both are timed from `Simulator.Initialize()` to the end of `AdvanceTo`; building the
diagrams (and the gain design) and the metrics computed after a run (the true clearance
at every step, `evaluate`) are outside both timings.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.experiments.case_study import build_case_study  # noqa: E402
from emrm_drake.experiments.scenario import CONTROLLERS, load_scenario, scenario_path  # noqa: E402
from emrm_drake.experiments.station import make_station  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.runtime.simulation import make_simulator  # noqa: E402


def plant_only(scenario):
    station = make_station(dataclasses.replace(scenario, disturbance="none"))
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(station.plant.num_actuators())))
    builder.Connect(zero.get_output_port(), station.diagram.GetInputPort("actuation"))
    return builder.Build()


def timed(simulator, duration):
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    return time.perf_counter() - start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="case_study")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("runs/bench/case_study"))
    args = ap.parse_args(argv)
    base = load_scenario(scenario_path(args.scenario), duration=args.duration)
    best = {name: np.inf for name in ("plant_only",) + CONTROLLERS}
    for _ in range(args.rounds):
        best["plant_only"] = min(best["plant_only"],
                                 timed(Simulator(plant_only(base)), args.duration))
        for controller in CONTROLLERS:
            s = load_scenario(scenario_path(args.scenario), duration=args.duration,
                              controller=controller)
            best[controller] = min(best[controller],
                                   timed(make_simulator(build_case_study(s).diagram, s.time_step),
                                         args.duration))
    rows = []
    print(f"{args.scenario}, {args.duration:g} s simulated, best of {args.rounds}")
    print(f"{'diagram':<18}{'wall [s]':>10}{'x plant-only':>14}{'real-time factor':>18}")
    for name, wall in best.items():
        ratio = wall / best["plant_only"]
        rows.append({"diagram": name, "wall_time_s": wall, "ratio_to_plant_only": ratio,
                     "real_time_factor": args.duration / wall})
        print(f"{name:<18}{wall:>10.3f}{ratio:>14.2f}{args.duration / wall:>18.2f}")
    write_json(args.out.with_suffix(".json"), {"scenario": args.scenario,
                                              "duration_s": args.duration,
                                              "rounds": args.rounds, "results": rows})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

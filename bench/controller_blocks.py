"""Where a controller diagram's time per control tick goes, block by block.

    .venv/bin/python bench/controller_blocks.py [--scenario case_study] [--calls 2000]
                                                [--out runs/bench/controller_blocks]

For every registered controller, its C++ diagram (`make_controller`, as the closed loop
builds it, diagnostics off) is given the scenario's start state, a desired state a few
millimetres and milliradians off it and zero desired acceleration. Then:

* each leaf block alone: its every output port computed `--calls` times into an
  allocated output (`CalcOutput`, no cache), and, for a block with discrete state, its
  forced discrete update; microseconds per call, best of three batches;
* the whole diagram as one tick costs it in the closed loop: the forced discrete update
  of the diagram (every hold samples its input, which evaluates the chain behind it)
  after its inputs changed (the cache invalidated, as the plant's step does), best of
  three batches.

The blocks' sum against the tick says what the framework adds (cache bookkeeping, port
routing, event dispatch). Everything goes to OUT.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.cli.args import HelpFormatter, int_in_range  # noqa: E402
from emrm_drake.experiments.control_design import design_controller, make_controller  # noqa: E402
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path  # noqa: E402
from emrm_drake.experiments.station import make_station  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.systems.controllers import controller_names  # noqa: E402


def best_per_call(fn, calls: int, batches: int = 3) -> float:
    """Microseconds per call of `fn`, best of `batches` batches of `calls`."""
    best = float("inf")
    for _ in range(batches):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return 1e6 * best


def _fix_inputs(diagram, context, x, x_d):
    n = len(x) // 2
    diagram.GetInputPort("estimated_state").FixValue(context, x)
    diagram.GetInputPort("desired_state").FixValue(context, x_d)
    diagram.GetInputPort("desired_acceleration").FixValue(context, np.zeros(n))


def block_costs(diagram, context, calls: int) -> dict:
    """µs per call of each leaf block's outputs and discrete update, its inputs fixed to
    what they are in `context`."""
    rows = {}
    for system in diagram.GetSystems():
        sub = system.GetMyContextFromRoot(context)
        own = system.CreateDefaultContext()
        own.SetTimeStateAndParametersFrom(sub)
        for k in range(system.num_input_ports()):
            port = system.get_input_port(k)
            if port.HasValue(sub):
                port.FixValue(own, port.Eval(sub))
        output = system.AllocateOutput()
        cost = best_per_call(lambda: system.CalcOutput(own, output), calls)
        if own.num_discrete_state_groups():
            state = system.AllocateDiscreteVariables()
            cost += best_per_call(
                lambda: system.CalcForcedDiscreteVariableUpdate(own, state), calls)
        rows[f"{system.get_name()} ({type(system).__name__})"] = cost
    return rows


def tick_cost(diagram, context, x, x_d, calls: int) -> float:
    """µs per control tick: the diagram's forced discrete update after an input change."""
    state = diagram.AllocateDiscreteVariables()
    port = diagram.GetInputPort("estimated_state")
    xs = [x, x + 1e-9]

    def tick(k=[0]):
        k[0] ^= 1
        port.FixValue(context, xs[k[0]])  # invalidates what depends on it
        diagram.CalcForcedDiscreteVariableUpdate(context, state)
    return best_per_call(tick, calls)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", default="case_study")
    ap.add_argument("--calls", type=int_in_range(10, 10**6), default=2000,
                    help="calls per timed batch")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/controller_blocks"))
    args = ap.parse_args(argv)
    try:
        base = load_scenario(scenario_path(args.scenario))
    except ScenarioError as e:
        ap.error(str(e))
    results = {}
    print(f"{args.scenario}: µs per call, best of 3 batches of {args.calls}, "
          f"{os.cpu_count()} cores")
    for name in controller_names():
        import dataclasses

        s = dataclasses.replace(base, controller=name)
        station = make_station(s)
        nominal = station.arm.nominal_plant()
        diagram = make_controller(s, nominal, design_controller(s, nominal), diagnostics=False)
        context = diagram.CreateDefaultContext()
        plant_context = station.plant.CreateDefaultContext()
        x = station.plant.GetPositionsAndVelocities(plant_context)
        x_d = x + np.r_[np.full(len(x) // 2, 3e-3), np.zeros(len(x) // 2)]
        _fix_inputs(diagram, context, x, x_d)
        blocks = block_costs(diagram, context, args.calls)
        tick = tick_cost(diagram, context, x, x_d, args.calls)
        total = sum(blocks.values())
        results[name] = {"blocks_us": blocks, "blocks_sum_us": total, "tick_us": tick,
                         "leaf_blocks": len(blocks)}
        print(f"\n{name}: one tick {tick:.1f} µs; its {len(blocks)} blocks alone "
              f"{total:.1f} µs, the framework the rest ({tick - total:.1f} µs)")
        for block, us in sorted(blocks.items(), key=lambda kv: -kv[1]):
            print(f"  {us:7.2f}  {block}")
    write_json(args.out.with_suffix(".json"), {"scenario": args.scenario,
                                               "calls": args.calls, "cores": os.cpu_count(),
                                               "results": results})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

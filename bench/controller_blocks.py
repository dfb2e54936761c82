"""Where a controller diagram's time per control tick goes, block by block.

    .venv/bin/python bench/controller_blocks.py [--scenario case_study | --modules N]
                                                [--calls 2000]
                                                [--out runs/bench/controller_blocks]

(`--modules N`: the case study carried over to an N-module arm,
`scenario.hyper_redundant_scenario`.)

For every registered controller, its C++ diagram (`make_controller`, as the closed loop
builds it, diagnostics off) is given the scenario's start state, a desired state a few
millimetres and milliradians off it and zero desired acceleration. Then:

* each leaf block alone: its every output port computed `--calls` times into an
  allocated output (`CalcOutput`, no cache), and, for a block with discrete state, its
  forced discrete update; microseconds per call, best of three batches;
* the whole diagram as one tick costs it in the closed loop: in a Simulator, fed a state
  that changes every tick (a C++ TrajectorySource), `--calls` control ticks, less the
  same run with a bare ZeroOrderHold in its place (the event loop's share), best of
  three.

Last, what merging blocks would buy: the switching controllers' error and surface chain
(`blocks.add_error_and_inverse_dynamics` without InverseDynamics: a Gain and an Adder for
the error, a Demultiplexer, two Gains and two Adders for s and the commanded
acceleration) against the same two outputs from one MatrixGain on the multiplexed error,
each behind a ZeroOrderHold fed a changing state, µs per tick beyond a bare hold.

The per-block numbers include pybind11's cost of a call from Python (about 0.4 µs; an
Adder's own arithmetic is a few ns), so they rank the blocks; the tick, which makes no
call from Python, is what the closed loop pays. Everything goes to OUT.json.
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


def per_tick(wire, x0, ticks: int, period: float) -> float:
    """µs per control tick in a Simulator of what `wire(builder, state_port)` adds, fed a
    state that changes every tick (a C++ TrajectorySource from x0), less the same run
    with a bare ZeroOrderHold of the state in its place (the event loop's share); best of
    three each."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource, ZeroOrderHold
    from pydrake.trajectories import PiecewisePolynomial

    def run(wire) -> float:
        builder = DiagramBuilder()
        state = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
            [0.0, ticks * period], np.stack([x0, x0 + 1e-3]).T))).get_output_port()
        if wire is None:
            hold = builder.AddSystem(ZeroOrderHold(period, len(x0)))
            builder.Connect(state, hold.get_input_port())
        else:
            wire(builder, state)
        simulator = Simulator(builder.Build())
        simulator.Initialize()
        start = time.perf_counter()
        simulator.AdvanceTo(ticks * period)
        return time.perf_counter() - start

    walls = [(run(wire), run(None)) for _ in range(3)]
    return 1e6 * (min(w for w, _ in walls) - min(b for _, b in walls)) / ticks


def _constant(builder, port, value) -> None:
    from pydrake.systems.primitives import ConstantVectorSource

    builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)


def tick_cost(make, x, x_d, ticks: int, period: float) -> float:
    """µs per control tick of the controller `make()` builds, given x_d and zero desired
    acceleration (`per_tick`)."""
    def wire(builder, state):
        c = builder.AddSystem(make())
        builder.Connect(state, c.GetInputPort("estimated_state"))
        _constant(builder, c.GetInputPort("desired_state"), x_d)
        _constant(builder, c.GetInputPort("desired_acceleration"), np.zeros(len(x) // 2))
    return per_tick(wire, x, ticks, period)


def _chain(builder, n: int, slope: float):
    """The switching controllers' chain: (state input, desired input, acceleration input,
    [s; a] output)."""
    from pydrake.systems.primitives import Adder, Demultiplexer, Gain, Multiplexer

    minus = builder.AddSystem(Gain(-1.0, 2 * n))
    error = builder.AddSystem(Adder(2, 2 * n))
    builder.Connect(minus.get_output_port(), error.get_input_port(1))
    split = builder.AddSystem(Demultiplexer([n, n]))
    builder.Connect(error.get_output_port(), split.get_input_port())
    slope_edot = builder.AddSystem(Gain(np.full(n, slope)))
    builder.Connect(split.get_output_port(1), slope_edot.get_input_port())
    slope_e = builder.AddSystem(Gain(np.full(n, slope)))
    builder.Connect(split.get_output_port(0), slope_e.get_input_port())
    surface = builder.AddSystem(Adder(2, n))
    builder.Connect(split.get_output_port(1), surface.get_input_port(0))
    builder.Connect(slope_e.get_output_port(), surface.get_input_port(1))
    acceleration = builder.AddSystem(Adder(2, n))
    builder.Connect(slope_edot.get_output_port(), acceleration.get_input_port(1))
    out = builder.AddSystem(Multiplexer([n, n]))
    builder.Connect(surface.get_output_port(), out.get_input_port(0))
    builder.Connect(acceleration.get_output_port(), out.get_input_port(1))
    return (minus.get_input_port(), error.get_input_port(0), acceleration.get_input_port(0),
            out.get_output_port())


def _merged(builder, n: int, slope: float):
    """The same [s; a] from one MatrixGain on [e; edot; qdd_d]."""
    from pydrake.systems.primitives import Adder, Gain, MatrixGain, Multiplexer

    minus = builder.AddSystem(Gain(-1.0, 2 * n))
    error = builder.AddSystem(Adder(2, 2 * n))
    builder.Connect(minus.get_output_port(), error.get_input_port(1))
    stack = builder.AddSystem(Multiplexer([2 * n, n]))
    builder.Connect(error.get_output_port(), stack.get_input_port(0))
    I, Z = np.eye(n), np.zeros((n, n))
    gain = builder.AddSystem(MatrixGain(np.block([[slope * I, I, Z], [Z, slope * I, I]])))
    builder.Connect(stack.get_output_port(), gain.get_input_port())
    return (minus.get_input_port(), error.get_input_port(0), stack.get_input_port(1),
            gain.get_output_port())


def chain_tick(build, n: int, ticks: int, period: float = 1e-3, slope: float = 160.0):
    """µs per tick of `build`'s chain behind a ZeroOrderHold (`per_tick`)."""
    from pydrake.systems.primitives import ZeroOrderHold

    def wire(builder, state):
        x_in, x_d_in, a_in, out = build(builder, n, slope)
        builder.Connect(state, x_in)
        _constant(builder, x_d_in, np.ones(2 * n))
        _constant(builder, a_in, np.ones(n))
        hold = builder.AddSystem(ZeroOrderHold(period, 2 * n))
        builder.Connect(out, hold.get_input_port())
    return per_tick(wire, np.zeros(2 * n), ticks, period)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", default="case_study")
    ap.add_argument("--modules", type=int_in_range(1, 10), default=None,
                    help="time the case study carried over to N modules instead")
    ap.add_argument("--calls", type=int_in_range(10, 10**6), default=2000,
                    help="calls per timed batch")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/controller_blocks"))
    args = ap.parse_args(argv)
    try:
        if args.modules is not None:
            from emrm_drake.experiments.scenario import hyper_redundant_scenario

            base = hyper_redundant_scenario(args.modules)
            args.scenario = f"case_study at {args.modules} modules"
        else:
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

        def make():
            return make_controller(s, nominal, design_controller(s, nominal),
                                   diagnostics=False)
        tick = tick_cost(make, x, x_d, args.calls, s.control.period)
        total = sum(blocks.values())
        results[name] = {"blocks_us": blocks, "blocks_sum_us": total, "tick_us": tick,
                         "leaf_blocks": len(blocks)}
        print(f"\n{name}: one tick {tick:.1f} µs in a Simulator; its {len(blocks)} blocks "
              f"called one by one from Python {total:.1f} µs")
        for block, us in sorted(blocks.items(), key=lambda kv: -kv[1]):
            print(f"  {us:7.2f}  {block}")
    n = 7
    chain = {"chain_us": chain_tick(_chain, n, 10 * args.calls),
             "merged_us": chain_tick(_merged, n, 10 * args.calls)}
    print(f"\nthe switching controllers' error chain, 7 joints: {chain['chain_us']:.1f} µs "
          f"per tick as Gains and Adders, {chain['merged_us']:.1f} µs as one MatrixGain "
          f"(beyond a bare hold)")
    write_json(args.out.with_suffix(".json"), {"scenario": args.scenario,
                                               "calls": args.calls, "cores": os.cpu_count(),
                                               "results": results, "error_chain": chain})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Closed-loop case-study diagram vs a plant-only simulation of the same scenario.

    .venv/bin/python bench/case_study.py [--scenario case_study] [--duration 2] [--rounds 5]
                                         [--out runs/bench/case_study]

The plant-only baseline is the scenario's station (`experiments.station.make_station`)
with the disturbance "none" (a C++ zero source) and zero actuation: Drake's discrete
MultibodyPlant of the true (perturbed) arm at the scenario's time step (1 ms), its SAP
solver with the default (lagged) contact approximation and the hydroelastic-with-fallback
contact model, the scenario's obstacles as world collision geometry, the SDF's collision
filter between bodies at most two apart, and its SceneGraph; nothing in Python runs in it
(the pose sensor is not read). The unactuated arm rests on its joint limits, which the
solver treats as constraints: that is this baseline's cost.

Every diagram is timed from `Simulator.Initialize()` to the end of `AdvanceTo`, best of
`rounds`, interleaved (one round runs every diagram once), so machine noise hits all
alike. The ratio to plant-only is of the best times; beside it, the median over the
rounds of each round's own ratio (the diagram's time over that round's plant-only time),
which one lucky plant-only round cannot move. The plant-only diagram's slowest round over
its fastest says how much the machine drifted during the run (every round's time is in
the JSON). Building the diagrams (and the gain design) and the metrics computed after a
run are outside the timings. Every registered controller gets its rows.

The plant's own cost depends on what it is driven through (an arm resting on a joint
limit costs the solver more), so each controller's torques, logged from one closed-loop
run, are also replayed open-loop into the same station: that row is the plant's share of
the closed loop, and the difference to the closed loop the control stack's. A third row
per controller splits the stack: the station and the controller's C++ diagram alone, fed
the closed-loop run's logged desired state (a first-order-hold `TrajectorySource`) and
zero desired acceleration in place of the planner and the OCA-IK; what it adds to the
replayed plant is the controller's share, the rest of the closed loop the planner's and
the IK's (their Python updates and what they evaluate).

A fourth row per controller bounds what compiled numeric cores could buy: the closed
loop again, with the planner's `PotentialField.step` and the OCA-IK's `OcaIk.step`
returning, in order, the outputs they gave in a recorded run, so their arithmetic and
the Drake calls inside them (the nominal plant's kinematics and Jacobians, the projection
onto SO(3)) cost nothing, and everything else stays: their systems' state reads and
writes, their input evaluations (the pose sensor, SceneGraph's distance query), the holds
and the logs. Its trajectory is the recorded one (checked: every recorded output played
and the final states identical, or the bench says so).

After the timed rounds, one more run of each closed loop with `runtime.timing.CallbackTimers`
on reports where the time goes: the milliseconds per simulated second spent in each Python
callback, and the rest (Drake's C++: the plant, SceneGraph, the C++ blocks, the event
loop). The timers add their own overhead, so those runs are not the ratios' timings.
Everything goes to OUT.json.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.cli.args import HelpFormatter, float_in_range, int_in_range  # noqa: E402
from emrm_drake.experiments.case_study import build_case_study, simulate  # noqa: E402
from emrm_drake.experiments.scenario import (ScenarioError, load_scenario,  # noqa: E402
                                             scenario_path)
from emrm_drake.experiments.station import make_station  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.runtime.simulation import make_simulator  # noqa: E402
from emrm_drake.runtime.timing import CallbackTimers, patched_methods  # noqa: E402
from emrm_drake.systems import disturbances, goals, oca_ik, planner, sensors  # noqa: E402
from emrm_drake.systems.controllers import controller_names  # noqa: E402

CALLBACKS = {
    "planner update (100 Hz)": (planner.PotentialFieldPlanner, "_update"),
    "planner desired_pose": (planner.PotentialFieldPlanner, "_calc_pose"),
    "OCA-IK update (100 Hz)": (oca_ik.OcaIk, "_update"),
    "OCA-IK desired_state (Python hold)": (oca_ik.OcaIk, "_calc_desired_state"),
    "pose sensor": (sensors.EndEffectorPoseSensor, "_calc"),
    "disturbance (Python source)": (disturbances.DisturbanceSource, "_calc"),
    "goal source update": (goals.TaskSequencer, "_update"),
    "goal source outputs": (goals.TaskSequencer, "_calc_goal"),
    "goal source log": (goals.TaskSequencer, "_calc_goal_vector"),
}


def plant_only(scenario):
    station = make_station(dataclasses.replace(scenario, disturbance="none"))
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(station.plant.num_actuators())))
    builder.Connect(zero.get_output_port(), station.diagram.GetInputPort("actuation"))
    return builder.Build()


def replayed(scenario, tau_times, tau):
    """The scenario's station driven open-loop by the torques of a closed-loop run."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    station = make_station(scenario)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        tau_times, tau.T)))
    builder.Connect(source.get_output_port(), station.diagram.GetInputPort("actuation"))
    return builder.Build()


def controller_alone(scenario, times, desired_state):
    """The station closed by the scenario's C++ controller, fed a logged desired state."""
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from emrm_drake.experiments.control_design import design_controller, make_controller

    station = make_station(scenario)
    nominal = station.arm.nominal_plant()
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    controller = builder.AddSystem(make_controller(scenario, nominal,
                                                   design_controller(scenario, nominal),
                                                   diagnostics=False))
    reference = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        times, desired_state.T)))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(station.plant.num_velocities())))
    builder.Connect(reference.get_output_port(), controller.GetInputPort("desired_state"))
    builder.Connect(zero.get_output_port(), controller.GetInputPort("desired_acceleration"))
    builder.Connect(station.diagram.GetOutputPort("state"),
                    controller.GetInputPort("estimated_state"))
    builder.Connect(controller.GetOutputPort("generalized_force"),
                    station.diagram.GetInputPort("actuation"))
    return builder.Build()


def timed(diagram, scenario, duration, final_state: list | None = None):
    """Wall time of `duration` simulated s; with `final_state`, appends the station's
    final [q; v] to it."""
    simulator = make_simulator(diagram, scenario.time_step)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    if final_state is not None:
        station = diagram.GetSubsystemByName("station") if diagram.HasSubsystemNamed(
            "station") else diagram.GetSubsystemByName("closed_loop").GetSubsystemByName(
            "station")
        final_state.append(station.GetOutputPort("state").Eval(
            station.GetMyContextFromRoot(simulator.get_context())))
    return wall


class CoreTape:
    """The planner's and the OCA-IK's numeric-core outputs of one run: `with
    tape.recording():` stores them, `with tape.playing():` returns them in order in place
    of the calls (the closed loop with its cores at zero cost). Either patches the classes
    for the duration of the block; past the tape's end the original runs, and `complete()`
    says whether the last playback used every entry and no more."""

    TARGETS = ((planner.PotentialField, "step"), (oca_ik.OcaIk, "step"))

    def __init__(self):
        self.tapes = {target: [] for target in self.TARGETS}
        self.played = {}

    def recording(self):
        def make(target, original):
            tape = self.tapes[target]

            def recorded(*args, **kwargs):
                out = original(*args, **kwargs)
                tape.append(copy.deepcopy(out))
                return out
            return recorded
        return patched_methods(self.TARGETS, make)

    def playing(self):
        def make(target, original):
            tape, self.played[target] = self.tapes[target], 0

            def played(*args, **kwargs):
                k = self.played[target]
                self.played[target] = k + 1
                return tape[k] if k < len(tape) else original(*args, **kwargs)
            return played
        return patched_methods(self.TARGETS, make)

    def complete(self) -> bool:
        return all(self.played.get(t) == len(self.tapes[t]) for t in self.TARGETS)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", default="case_study")
    ap.add_argument("--duration", type=float_in_range(0.05, 60.0, "s"), default=2.0,
                    help="simulated s per run")
    ap.add_argument("--rounds", type=int_in_range(1, 100), default=5,
                    help="timed runs per diagram")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/case_study"))
    args = ap.parse_args(argv)
    try:
        base = load_scenario(scenario_path(args.scenario), duration=args.duration)
    except ScenarioError as e:
        ap.error(str(e))
    names = controller_names()
    walls = {"plant_only": [], **{c: [] for c in names}}  # every round's
    torques, tapes, diverged = {}, {}, set()
    for controller in names:
        s = dataclasses.replace(base, controller=controller)
        tape, final = CoreTape(), []
        with tape.recording():
            timed(build_case_study(s).diagram, s, args.duration, final)
        tapes[controller] = (tape, final[0])
        _, arrays = simulate(build_case_study(s))
        torques[controller] = (s, arrays["t"], arrays["tau"],
                               np.hstack([arrays["q_d"], arrays["v_d"]]))
        for row in ("plant driven by {}", "{} on a logged x_d", "{}, cores replayed"):
            walls[row.format(controller)] = []
    for _ in range(args.rounds):
        for controller, (s, t, tau, x_d) in torques.items():
            name = f"plant driven by {controller}"
            walls[name].append(timed(replayed(s, t, tau), s, args.duration))
            name = f"{controller} on a logged x_d"
            walls[name].append(timed(controller_alone(s, t, x_d), s, args.duration))
            name, (tape, final_state) = f"{controller}, cores replayed", tapes[controller]
            diagram, final = build_case_study(s).diagram, []
            with tape.playing():
                walls[name].append(timed(diagram, s, args.duration, final))
            if not (tape.complete() and np.array_equal(final[0], final_state)):
                diverged.add(controller)
        walls["plant_only"].append(timed(plant_only(base), base, args.duration))
        for controller in names:
            s = dataclasses.replace(base, controller=controller)
            walls[controller].append(timed(build_case_study(s).diagram, s, args.duration))
    costs = {}
    for controller in names:
        s = dataclasses.replace(base, controller=controller)
        with CallbackTimers(CALLBACKS) as timers:  # systems built inside are timed
            case = build_case_study(s)
            timers.reset()
            wall = timed(case.diagram, s, args.duration)
        per_s = {k: 1e3 * v / args.duration for k, v in timers.seconds.items() if timers.calls[k]}
        per_s["rest: Drake C++ (plant, SceneGraph, C++ blocks, events)"] = (
            1e3 * wall / args.duration - sum(per_s.values()))
        costs[controller] = {"wall_time_s": wall, "ms_per_simulated_s": per_s,
                                               "calls": {k: v for k, v in timers.calls.items() if v}}
    rows = []
    print(f"{args.scenario}, {args.duration:g} s simulated, best of {args.rounds}, "
          f"{os.cpu_count()} cores")
    print(f"{'diagram':<34}{'wall [s]':>10}{'x plant-only':>14}{'median x':>10}"
          f"{'real-time factor':>18}")
    order = ["plant_only", *names,
             *(f"{p}{c}{q}" for c in names
               for p, q in (("plant driven by ", ""), ("", " on a logged x_d"),
                            ("", ", cores replayed")))]
    baseline = np.array(walls["plant_only"])
    for name in order:
        wall, ratio = min(walls[name]), min(walls[name]) / baseline.min()
        median = float(np.median(np.array(walls[name]) / baseline))  # the rounds' own ratios
        rows.append({"diagram": name, "wall_time_s": wall, "ratio_to_plant_only": ratio,
                     "median_round_ratio": median, "round_wall_times_s": walls[name],
                     "real_time_factor": args.duration / wall})
        print(f"{name:<34}{wall:>10.3f}{ratio:>14.2f}{median:>10.2f}"
              f"{args.duration / wall:>18.2f}")
    print(f"the machine's drift in this run: the plant-only diagram's slowest round took "
          f"{baseline.max() / baseline.min():.2f}x its fastest")
    for controller in sorted(diverged):
        print(f"note: {controller}, cores replayed, did not play its tape through or ended in "
              f"another state than the logged run (its timing is not the closed loop's)")
    print("\nwhere the time goes (one timed run each; ms per simulated second):")
    for name, c in costs.items():
        parts = ", ".join(f"{k} {v:.0f}" for k, v in c["ms_per_simulated_s"].items())
        print(f"  {name}: {parts}")
    write_json(args.out.with_suffix(".json"), {
        "scenario": args.scenario, "duration_s": args.duration, "rounds": args.rounds,
        "cores": os.cpu_count(), "results": rows,
        "cores_replay_diverged": sorted(diverged), "where_the_time_goes": costs})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The joint-sweep demo: the arm's station driven through every joint's range, recorded.

Every joint moves at once, 0 -> upper -> lower -> 0 (98 % of each range, so the
controller never pushes into the plant's joint-limit constraints), on cubic Hermite
segments with zero velocity at the knots. Each segment lasts long enough that no joint
exceeds its velocity limit (a cubic's peak speed is 1.5x its mean), which makes the axial
rotations (+-176 deg at pi/4 rad/s) set the pace: about 24 s of simulated time.

The scenario is the nominal arm (no uncertainty, no disturbance, no obstacles) tracked by
the computed-torque baseline of `control_design`; tracking errors go to `demo.json`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from emrm_drake.arm.spec import as_chain
from emrm_drake.experiments.control_design import make_controller
from emrm_drake.experiments.scenario import Scenario
from emrm_drake.experiments.station import make_station
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.runtime.files import check_run_directory, run_directory, write_json
from emrm_drake.runtime.replay import draw_path, make_meshcat, record_replay, write_replay
from emrm_drake.runtime.simulation import make_simulator
from emrm_drake.systems.controllers import MODEL_BASED

SWEEP_FRACTION = 0.98
HOLD = 0.5  # s at rest before and after the sweep


def joint_sweep(spec, fraction: float = SWEEP_FRACTION) -> PiecewisePolynomial:
    """0 -> upper -> lower -> 0 for every joint at once, within the velocity limits."""
    chain = as_chain(spec)
    lo, hi, vmax = chain.lower_limits, chain.upper_limits, chain.velocity_limits
    zero = np.clip(np.zeros(chain.num_dof), lo, hi)
    knots = [zero, zero + fraction * (hi - zero), zero + fraction * (lo - zero), zero]
    times = [0.0, HOLD]
    for a, b in zip(knots[:-1], knots[1:]):
        times.append(times[-1] + 1.5 * np.max(np.abs(b - a) / vmax))
    times.append(times[-1] + HOLD)
    samples = np.column_stack([knots[0]] + knots + [knots[-1]])
    return PiecewisePolynomial.CubicHermite(times, samples, np.zeros_like(samples))


def sweep_scenario(modules: int = 2, duration: float = 1.0) -> Scenario:
    """The nominal `modules`-module arm, alone, under the computed-torque baseline."""
    return Scenario(name="joint_sweep", modules=modules, uncertainty=0.0, disturbance="none",
                    controller=MODEL_BASED, duration=duration).validate()


def build_sweep_diagram(scenario: Scenario, meshcat, trajectory: PiecewisePolynomial):
    """The station tracking `trajectory` ([q; v] and qdd from a TrajectorySource)."""
    builder = DiagramBuilder()
    station = make_station(scenario, meshcat)
    builder.AddSystem(station.diagram)
    n = station.plant.num_positions()
    controller = builder.AddNamedSystem("controller", make_controller(
        scenario, station.arm.nominal_plant()))
    source = builder.AddNamedSystem("joint_sweep", TrajectorySource(
        trajectory, output_derivative_order=2))
    demux = builder.AddNamedSystem("split", Demultiplexer([2 * n, n]))
    builder.Connect(source.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(0), controller.GetInputPort("desired_state"))
    builder.Connect(demux.get_output_port(1), controller.GetInputPort("desired_acceleration"))
    builder.Connect(station.diagram.GetOutputPort("state"),
                    controller.GetInputPort("estimated_state"))
    builder.Connect(controller.GetOutputPort("generalized_force"),
                    station.diagram.GetInputPort("actuation"))
    state_log = builder.AddNamedSystem("state_log", VectorLogSink(2 * n, publish_period=0.01))
    builder.Connect(station.diagram.GetOutputPort("state"), state_log.get_input_port())
    desired_log = builder.AddNamedSystem("desired_log", VectorLogSink(2 * n, publish_period=0.01))
    builder.Connect(demux.get_output_port(0), desired_log.get_input_port())
    diagram = builder.Build()
    return diagram, station.visualizer, state_log, desired_log


def run_joint_sweep_demo(modules: int, out_dir: str | Path, progress: bool = False) -> Path:
    """Run the sweep of the `modules`-module arm, write `replay.html` and `demo.json` into
    `out_dir`; returns the replay."""
    out_dir = check_run_directory(out_dir)
    probe = sweep_scenario(modules)
    spec = probe.spec()
    trajectory = joint_sweep(spec)
    scenario = sweep_scenario(modules, trajectory.end_time())
    meshcat = make_meshcat()
    diagram, visualizer, state_log, desired_log = build_sweep_diagram(scenario, meshcat,
                                                                      trajectory)
    ts = np.linspace(trajectory.start_time(), trajectory.end_time(), 400)
    tip_path = forward_kinematics(spec, np.array([trajectory.value(t).ravel() for t in ts]))
    draw_path(meshcat, "ee_tip_planned", tip_path[:, :3, 3])
    simulator = make_simulator(diagram, scenario.time_step)
    simulator.Initialize()
    wall = time.perf_counter()
    record_replay(simulator, visualizer, meshcat, trajectory.end_time(), None,
                  progress=progress)
    wall = time.perf_counter() - wall
    context = simulator.get_context()
    n = as_chain(spec).num_dof
    q = state_log.FindLog(context).data()[:n]
    q_d = desired_log.FindLog(context).data()[:n]
    with run_directory(out_dir) as work:
        write_replay(meshcat, work / "replay.html", f"joint sweep: {modules}-module arm",
                     f"joint sweep of the {modules}-module arm: every joint through 98 % of its "
                     "range, tracked by computed torque\ngreen: the tip's planned path")
        write_json(work / "demo.json", _sweep_report(spec, q, q_d, trajectory.end_time(), wall))
    return out_dir / "replay.html"


def _sweep_report(spec, q, q_d, duration: float, wall: float) -> dict:
    err = np.abs(q - q_d)
    chain = as_chain(spec)
    return {
        "model": repr(spec),
        "joints": [j.name for j in chain.joints],
        "sweep_fraction_of_range": SWEEP_FRACTION,
        "sim_time_s": duration,
        "wall_time_s": wall,
        "real_time_factor": duration / wall,
        "max_abs_tracking_error": err.max(axis=1).tolist(),  # m or rad, per joint
        "reached_lower_limit": (q.min(axis=1) <= chain.lower_limits * SWEEP_FRACTION * 0.99
                                + 1e-9).tolist(),
        "reached_upper_limit": (q.max(axis=1) >= chain.upper_limits * SWEEP_FRACTION * 0.99
                                - 1e-9).tolist(),
        "replay": "replay.html",
    }

"""The joint-sweep demo: the arm's diagram driven through every joint's range, recorded.

Every joint moves at once, 0 -> upper -> lower -> 0 (98 % of each range, so the
controller never pushes into the plant's joint-limit constraints), on cubic Hermite
segments with zero velocity at the knots. Each segment lasts long enough that no joint
exceeds its velocity limit (a cubic's peak speed is 1.5x its mean), which makes the axial
rotations (+-176 deg at pi/4 rad/s) set the pace: about 24 s of simulated time.

Drake's InverseDynamicsController (computed torque, on a separate nominal plant) tracks
the sweep on the discrete simulated plant; tracking errors go to `demo.json`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from emrm_drake.runtime.files import write_json
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.arm.spec import ArmSpec, as_chain
from emrm_drake.arm.plant import add_plant_and_scene_graph, make_plant
from emrm_drake.runtime.replay import add_visualizer, draw_path, make_meshcat, record_replay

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


def build_sweep_diagram(spec, meshcat, trajectory: PiecewisePolynomial,
                        kp: float = 100.0, kd: float = 20.0):
    """Plant + SceneGraph + computed-torque tracking of `trajectory` + Meshcat."""
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, spec)
    plant.Finalize()
    n = plant.num_positions()
    nominal = make_plant(spec)
    controller = builder.AddSystem(InverseDynamicsController(
        nominal, kp=np.full(n, kp), ki=np.zeros(n), kd=np.full(n, kd),
        has_reference_acceleration=True))
    controller.set_name("computed_torque")
    source = builder.AddSystem(TrajectorySource(trajectory, output_derivative_order=2))
    source.set_name("joint_sweep")
    demux = builder.AddSystem(Demultiplexer([2 * n, n]))
    builder.Connect(source.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(0), controller.get_input_port_desired_state())
    builder.Connect(demux.get_output_port(1), controller.get_input_port_desired_acceleration())
    builder.Connect(plant.get_state_output_port(), controller.get_input_port_estimated_state())
    builder.Connect(controller.get_output_port_control(), plant.get_actuation_input_port())
    visualizer = add_visualizer(builder, scene_graph, meshcat)
    state_log = builder.AddSystem(VectorLogSink(2 * n, publish_period=0.01))
    state_log.set_name("state_log")
    builder.Connect(plant.get_state_output_port(), state_log.get_input_port())
    desired_log = builder.AddSystem(VectorLogSink(2 * n, publish_period=0.01))
    desired_log.set_name("desired_log")
    builder.Connect(demux.get_output_port(0), desired_log.get_input_port())
    diagram = builder.Build()
    return diagram, visualizer, state_log, desired_log


def run_joint_sweep_demo(spec: ArmSpec, out_dir: str | Path, progress: bool = False) -> Path:
    """Run the sweep, write `replay.html` and `demo.json` into `out_dir`; returns the replay."""
    out_dir = Path(out_dir)
    trajectory = joint_sweep(spec)
    meshcat = make_meshcat()
    diagram, visualizer, state_log, desired_log = build_sweep_diagram(spec, meshcat, trajectory)
    ts = np.linspace(trajectory.start_time(), trajectory.end_time(), 400)
    tip_path = forward_kinematics(spec, np.array([trajectory.value(t).ravel() for t in ts]))
    draw_path(meshcat, "ee_tip_planned", tip_path[:, :3, 3])
    simulator = Simulator(diagram)
    simulator.Initialize()
    wall = time.perf_counter()
    replay = record_replay(simulator, visualizer, meshcat, trajectory.end_time(),
                           out_dir / "replay.html", progress=progress)
    wall = time.perf_counter() - wall
    context = simulator.get_context()
    n = as_chain(spec).num_dof
    q = state_log.FindLog(context).data()[:n]
    q_d = desired_log.FindLog(context).data()[:n]
    err = np.abs(q - q_d)
    chain = as_chain(spec)
    write_json(out_dir / "demo.json", {
        "model": repr(spec),
        "joints": [j.name for j in chain.joints],
        "sweep_fraction_of_range": SWEEP_FRACTION,
        "sim_time_s": trajectory.end_time(),
        "wall_time_s": wall,
        "real_time_factor": trajectory.end_time() / wall,
        "max_abs_tracking_error": err.max(axis=1).tolist(),  # m or rad, per joint
        "reached_lower_limit": (q.min(axis=1) <= chain.lower_limits * SWEEP_FRACTION * 0.99
                                + 1e-9).tolist(),
        "reached_upper_limit": (q.max(axis=1) >= chain.upper_limits * SWEEP_FRACTION * 0.99
                                - 1e-9).tolist(),
        "replay": replay.name,
    })
    return replay

"""The seed's case study as one Drake diagram (DESIGN.md "The diagram"), and its runs.

    PotentialFieldPlanner --(desired pose, twist)--> OcaIk --(q_d, v_d, a_d)--> controller
        ^ measured ee pose                            ^ state, SceneGraph query    ^ state
    plant (true, perturbed) <--(tau)-- controller;  plant <--(-tau_d)-- DisturbanceSource
    SceneGraph --> MeshcatVisualizer (recorded) --> replay.html;  loggers --> log.npz

The simulated plant is built from `uncertain_arm(...).true_spec`; the IK and the
controller own plants of the nominal spec. The planner and the IK's calibration see the
measured end-effector pose (EndEffectorPoseSensor on the true plant's body poses).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from emrm_drake.runtime.files import save_npz, write_json
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.mechanics.lie import so3_log
from emrm_drake.experiments.metrics import tracking_metrics
from emrm_drake.systems.obstacles import add_obstacles_to_plant
from emrm_drake.arm.plant import add_plant_and_scene_graph, uncertain_arm
from emrm_drake.experiments.scenario import CONTROLLERS, Scenario, ScenarioError
from emrm_drake.runtime.simulation import advance
from emrm_drake.systems.controllers import (BelbicSmcController, BoundaryLayerSmc,
                                            SlidingModeController, computed_torque_gains,
                                            make_computed_torque_controller)
from emrm_drake.systems.disturbances import DisturbanceSource, disturbance_profile_values
from emrm_drake.systems.oca_ik import OcaIk
from emrm_drake.systems.planner import PotentialFieldPlanner
from emrm_drake.systems.sensors import EndEffectorPoseSensor, clearance_trace

LOG_PERIOD = 1e-3  # s: every plant step, so chattering metrics see the control rate
DIAGNOSTIC_LOG_PERIOD = 0.01  # s: the planner's and the IK's own outputs
CLEARANCE_RANGE = 0.05  # m: true clearances beyond this are reported as this


def goal_pose(scenario: Scenario) -> RigidTransform:
    return RigidTransform(RollPitchYaw(np.asarray(scenario.goal.rpy, float)),
                          np.asarray(scenario.goal.position, float))


def switching_gains(scenario: Scenario, nominal_plant) -> np.ndarray:
    """K_r = K_m per joint: the scenario's, or 1.5 x the disturbance's peak over the run
    plus 5 % of the effort limit (the lumped model uncertainty the seed's eq. 58 bounds)."""
    n = nominal_plant.num_velocities()
    given = scenario.control.switching_gain
    if given:
        return np.broadcast_to(np.asarray(given, float), (n,)).copy()
    h = scenario.control.period
    t = np.arange(int(round(scenario.duration / h)) + 1) * h
    td = disturbance_profile_values(scenario.disturbance, t, n, scenario.seed,
                                    scenario.disturbance_hold)
    effort = scenario.spec().chain().effort_limits
    return 1.5 * np.abs(td).max(axis=0) + 0.05 * effort


def boundary_layers(scenario: Scenario, nominal_plant, gains) -> np.ndarray:
    """phi per joint: the scenario's, or 2 h K / M0_jj at the start (the width one sign
    switch moves s by in one control tick)."""
    n = nominal_plant.num_velocities()
    given = scenario.control.boundary_layer
    if given:
        return np.broadcast_to(np.asarray(given, float), (n,)).copy()
    ctx = nominal_plant.CreateDefaultContext()
    nominal_plant.SetPositions(ctx, scenario.q0())
    return 2.0 * scenario.control.period * gains / np.diag(nominal_plant.CalcMassMatrix(ctx))


def make_controller(name: str, nominal_plant, scenario: Scenario):
    """The four controllers of issue 4, with the scenario's gains (K_r = K_m)."""
    c = scenario.control
    if name in ("smc", "smc-boundary", "belbic-smc"):
        gains = switching_gains(scenario, nominal_plant)
    if name == "smc":
        return SlidingModeController(nominal_plant, scenario.sliding_slope, gains, c.period)
    if name == "smc-boundary":
        return BoundaryLayerSmc(nominal_plant, scenario.sliding_slope, gains,
                                boundary_layers(scenario, nominal_plant, gains), c.period)
    if name == "belbic-smc":  # its layer starts as smc-boundary's and learning narrows it
        return BelbicSmcController(nominal_plant, scenario.sliding_slope, gains, c.belbic,
                                   c.period, boundary_layers(scenario, nominal_plant, gains))
    if name == "computed-torque":
        return make_computed_torque_controller(nominal_plant, *computed_torque_gains(c.period),
                                               c.period)
    raise ScenarioError(f"controller must be one of {', '.join(CONTROLLERS)} (got {name!r})")


@dataclass
class CaseStudy:
    scenario: Scenario
    diagram: object
    plant: object
    scene_graph: object
    planner: PotentialFieldPlanner
    ik: OcaIk
    controller: object
    obstacle_ids: list
    logs: dict
    arm: object
    meshcat: object = None
    visualizer: object = None


def build_case_study(scenario: Scenario, meshcat=None) -> CaseStudy:
    """Wire the whole case-study diagram for `scenario` (validated)."""
    arm = uncertain_arm(scenario.spec(), scenario.uncertainty, scenario.seed)
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, arm.true_spec, scenario.time_step)
    obstacle_ids = add_obstacles_to_plant(plant, scenario.obstacles)
    plant.Finalize()
    plant.SetDefaultPositions(scenario.q0())
    n = plant.num_positions()

    sensor = builder.AddNamedSystem("end_effector_pose_sensor", EndEffectorPoseSensor(plant))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port())
    tool_length = float(np.linalg.norm(arm.nominal_spec.chain().tip_offset))
    planner = builder.AddNamedSystem("planner", PotentialFieldPlanner(
        goal_pose(scenario), scenario.obstacles, scenario.planner, tool_length))
    builder.Connect(sensor.get_output_port(), planner.GetInputPort("end_effector_pose"))
    ik = builder.AddNamedSystem("oca_ik", OcaIk(arm.nominal_spec, plant, scenario.ik))
    builder.Connect(planner.GetOutputPort("desired_pose"), ik.GetInputPort("desired_pose"))
    builder.Connect(planner.GetOutputPort("desired_spatial_velocity"),
                    ik.GetInputPort("desired_spatial_velocity"))
    builder.Connect(sensor.get_output_port(), ik.GetInputPort("end_effector_pose"))
    builder.Connect(plant.get_state_output_port(), ik.GetInputPort("estimated_state"))
    builder.Connect(scene_graph.get_query_output_port(), ik.GetInputPort("geometry_query"))

    controller = builder.AddNamedSystem(
        "controller", make_controller(scenario.controller, arm.nominal_plant(), scenario))
    builder.Connect(ik.GetOutputPort("desired_state"), controller.GetInputPort("desired_state"))
    builder.Connect(ik.GetOutputPort("desired_acceleration"),
                    controller.GetInputPort("desired_acceleration"))
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("estimated_state"))
    builder.Connect(controller.GetOutputPort("generalized_force"),
                    plant.get_actuation_input_port())
    disturbance = builder.AddNamedSystem("disturbance", DisturbanceSource(
        scenario.disturbance, n, seed=scenario.seed, hold_period=scenario.disturbance_hold))
    builder.Connect(disturbance.get_output_port(), plant.get_applied_generalized_force_input_port())

    logs = {}
    for name, port, period in (
            ("state", plant.get_state_output_port(), LOG_PERIOD),
            ("desired_state", ik.GetOutputPort("desired_state"), LOG_PERIOD),
            ("tau", controller.GetOutputPort("generalized_force"), LOG_PERIOD),
            ("disturbance", disturbance.get_output_port(), LOG_PERIOD),
            ("reference_position", planner.GetOutputPort("desired_position"),
             DIAGNOSTIC_LOG_PERIOD),
            ("planner_status", planner.GetOutputPort("status"), DIAGNOSTIC_LOG_PERIOD),
            ("sensed_clearance", ik.GetOutputPort("clearance"), DIAGNOSTIC_LOG_PERIOD),
            ("active_tasks", ik.GetOutputPort("active_tasks"), DIAGNOSTIC_LOG_PERIOD)):
        sink = builder.AddNamedSystem(f"log_{name}", VectorLogSink(port.size(), period))
        builder.Connect(port, sink.get_input_port())
        logs[name] = sink

    visualizer = None
    if meshcat is not None:
        from emrm_drake.runtime.replay import add_visualizer

        visualizer = add_visualizer(builder, scene_graph, meshcat)
        _draw_goal(meshcat, scenario)
    diagram = builder.Build()
    diagram.set_name(f"case_study_{scenario.name}")
    return CaseStudy(scenario, diagram, plant, scene_graph, planner, ik, controller, obstacle_ids,
                     logs, arm, meshcat, visualizer)


def _draw_goal(meshcat, scenario: Scenario) -> None:
    X = goal_pose(scenario)
    meshcat.SetObject("/goal/surface", Sphere(scenario.goal_tolerance), Rgba(0.1, 0.8, 0.2, 0.35))
    meshcat.SetTransform("/goal", X)
    for k, rgba in enumerate((Rgba(1, 0, 0, 1), Rgba(0, 1, 0, 1), Rgba(0, 0, 1, 1))):
        axis = np.zeros((3, 2))
        axis[k, 1] = 0.02
        meshcat.SetLine(f"/goal/axis{k}", axis, 2.0, rgba)


def goal_reach_shortfall(spec, goal: RigidTransform) -> float | None:
    """How far (m) the arm's tip stays from the goal position when it holds the goal
    orientation, at best: module 1 cannot leave the z axis, so the wrist (the tip less the
    end-effector along the tool axis) must lie within the other modules' fully extended
    length of module 1's top. Positive: the goal pose is out of reach by that much (a
    lower bound on the final position error at the goal orientation; exact for two
    modules within the bend limits). None for an arm without end-effector."""
    if spec.end_effector is None:
        return None
    stroke = spec.extension_range[1]
    lengths = [m.length for m in spec.module_specs]
    wrist = goal.translation() - spec.end_effector.length * goal.rotation().matrix()[:, 2]
    h = np.clip(wrist[2], lengths[0], lengths[0] + stroke)
    distance = np.linalg.norm(wrist - [0.0, 0.0, h])
    return float(distance - sum(lengths[1:]) - (len(lengths) - 1) * stroke)


def check_geometry(case: CaseStudy) -> None:
    """Refuse a scenario the arm cannot start: a goal out of reach, an obstacle overlapping
    the arm at the start (ScenarioError naming the field)."""
    s = case.scenario
    spec = case.arm.nominal_spec
    reach = spec.max_length
    distance = float(np.linalg.norm(s.goal.position))
    if distance > reach:
        raise ScenarioError(f"goal.position is outside the arm's reach: {distance * 1e3:.1f} mm "
                            f"from the base, the arm reaches at most {reach * 1e3:.1f} mm")
    context = case.diagram.CreateDefaultContext()
    query = case.scene_graph.get_query_output_port().Eval(
        case.scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.0):
        names = [inspector.GetName(g) for g in (pair.id_A, pair.id_B)]
        obstacle = [nm for nm in names if nm.startswith("obstacle_")]
        if len(obstacle) == 1 and pair.distance <= 0.0:
            name = obstacle[0].split("::")[-1][len("obstacle_"):]
            raise ScenarioError(f"obstacles.{name} overlaps the arm at the start "
                                f"(penetration {-pair.distance * 1e3:.1f} mm)")


def make_simulator(case: CaseStudy) -> Simulator:
    """A Simulator for the case-study diagram. Everything in it is discrete except, with
    the computed-torque baseline, the integrator state inside Drake's
    InverseDynamicsController (unused there: its ki is 0 and ours is ClampedIntegral); the
    default error-controlled integrator would take sub-steps between the 1 ms events for
    it, so it is integrated by explicit Euler at the plant step instead."""
    simulator = Simulator(case.diagram)
    if case.diagram.num_continuous_states():
        ResetIntegratorFromFlags(simulator, "explicit_euler", case.scenario.time_step)
    return simulator


def _log(case: CaseStudy, context, name):
    log = case.logs[name].FindLog(context)
    return log.sample_times(), log.data().T


def run(scenario: Scenario, out_dir: str | Path | None = None, *, replay: bool = True,
        progress: bool = False, plots: bool = True) -> dict:
    """Simulate `scenario`; with `out_dir`, write metrics.json, log.npz, the PNGs and
    (with `replay`) replay.html. Returns the metrics. Nothing is written when the
    scenario is refused."""
    from emrm_drake.runtime.replay import draw_path, make_meshcat, record_replay, write_replay

    meshcat = make_meshcat() if (replay and out_dir is not None) else None
    case = build_case_study(scenario, meshcat)
    check_geometry(case)
    simulator = make_simulator(case)
    simulator.Initialize()
    wall = time.perf_counter()
    if meshcat is not None:
        record_replay(simulator, case.visualizer, meshcat, scenario.duration, None,
                      progress=progress)
    else:
        advance(simulator, scenario.duration, progress=progress)
    wall = time.perf_counter() - wall
    context = simulator.get_context()
    metrics, arrays = evaluate(case, context, wall)
    if out_dir is not None:
        out_dir = Path(out_dir)
        if meshcat is not None:  # the paths are known only now
            draw_path(meshcat, "reference", arrays["reference_position"])
            draw_path(meshcat, "end_effector", arrays["ee_position"], Rgba(0.9, 0.2, 0.1, 1.0))
            write_replay(meshcat, out_dir / "replay.html")
        save_npz(out_dir / "log.npz", **arrays)
        write_json(out_dir / "metrics.json", metrics)
        if plots:
            from emrm_drake.experiments.case_study_plots import write_plots

            write_plots(out_dir, scenario, arrays)
    return metrics


def evaluate(case: CaseStudy, context, wall_time: float):
    """The metrics of a finished run and the arrays of log.npz."""
    s = case.scenario
    n = case.plant.num_positions()
    t, x = _log(case, context, "state")
    _, xd = _log(case, context, "desired_state")
    _, tau = _log(case, context, "tau")
    q, q_d = x[:, :n], xd[:, :n]
    X_ee = forward_kinematics(case.arm.true_spec, q)  # the true arm's measured tip
    goal = goal_pose(s)
    Rg, pg = goal.rotation().matrix(), goal.translation()
    pos_err = np.linalg.norm(X_ee[:, :3, 3] - pg, axis=1)
    ang_err = np.array([np.linalg.norm(so3_log(Rg @ X[:3, :3].T)) for X in X_ee])
    t_diag, ref_diag = _log(case, context, "reference_position")
    ref = np.column_stack([np.interp(t, t_diag, ref_diag[:, k]) for k in range(3)])
    clearance = clearance_trace(case.diagram, case.plant, case.scene_graph, q,
                                case.obstacle_ids, CLEARANCE_RANGE)
    _, status = _log(case, context, "planner_status")
    _, sensed = _log(case, context, "sensed_clearance")
    _, active = _log(case, context, "active_tasks")
    _, dist = _log(case, context, "disturbance")
    inside = np.flatnonzero(pos_err <= s.goal_tolerance)
    metrics = {
        "scenario": s.name,
        "controller": s.controller,
        "seed": s.seed,
        "uncertainty": s.uncertainty,
        "disturbance": s.disturbance,
        # the seed's "reaches the surface area (4 mm ...) of a goal": entering it; how well
        # it then stays is the next two numbers
        "reached_goal": bool(len(inside)),
        "time_to_goal_s": float(t[inside[0]]) if len(inside) else None,
        "in_goal_fraction_after_reaching": (float(np.mean(pos_err[inside[0]:] <= s.goal_tolerance))
                                            if len(inside) else 0.0),
        "ends_in_goal": bool(pos_err[-1] <= s.goal_tolerance),
        "final_position_error_m": float(pos_err[-1]),
        "final_orientation_error_rad": float(ang_err[-1]),
        "min_obstacle_distance_m": float(clearance.min()) if s.obstacles else None,
        "collision_steps": int(np.count_nonzero(clearance <= 0.0)) if s.obstacles else 0,
        "max_active_obstacle_tasks": int(active.max()),
        "planner_stalled": bool(status[:, 0].max() > 0.5),
        "max_reference_tracking_error_m": float(np.linalg.norm(X_ee[:, :3, 3] - ref, axis=1).max()),
        "sim_time_s": float(t[-1]),
        "wall_time_s": float(wall_time),
        "real_time_factor": float(t[-1] / wall_time) if wall_time > 0 else None,
        "true_arm_max_length_m": case.arm.true_spec.max_length,
        "goal_reach_shortfall_m": goal_reach_shortfall(case.arm.true_spec, goal),
    }
    metrics.update(tracking_metrics(t, q, q_d, tau, reference_frequency_hz=1.0 / s.duration))
    arrays = {"t": t, "q": q, "v": x[:, n:], "q_d": q_d, "v_d": xd[:, n:], "tau": tau,
              "disturbance": dist, "ee_pose": X_ee, "ee_position": X_ee[:, :3, 3],
              "reference_position": ref, "position_error": pos_err, "angle_error": ang_err,
              "clearance": clearance, "t_diagnostic": t_diag, "sensed_clearance": sensed,
              "active_tasks": active[:, 0], "planner_status": status}
    return metrics, arrays

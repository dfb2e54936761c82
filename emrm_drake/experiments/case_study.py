"""A scenario's closed loop as one Drake diagram, and its runs (the seed's case study).

    station (plant, SceneGraph, obstacles, disturbance, pose sensor, visualizer)
        --end_effector_pose--> PotentialFieldPlanner --desired pose, twist--> OcaIk
        --state, query_object--> OcaIk --desired_state, desired_acceleration--> controller
        --state--> controller --generalized_force--> station.actuation
    loggers --> log.npz;  the visualizer (recorded) --> replay.html

With `joint_sine` (the single-link benchmark) a joint-space sinusoid from Drake's `Sine`
replaces the planner and the IK. The station's plant is the true (perturbed) arm; the IK
and the controller own plants of the nominal spec only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Rgba, Role, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, Multiplexer, Sine,
                                        VectorLogSink)

from emrm_drake.experiments.control_design import (ControllerDesign, design_controller,
                                                   make_controller)
from emrm_drake.experiments.metrics import tracking_metrics
from emrm_drake.experiments.scenario import Scenario, ScenarioError
from emrm_drake.experiments.station import Station, make_station
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.mechanics.lie import so3_log
from emrm_drake.runtime.files import (TEMPORARY_MARK, check_run_directory, run_directory,
                                      save_npz, write_json)
from emrm_drake.runtime.simulation import advance, make_simulator, release_diagram
from emrm_drake.systems.oca_ik import OcaIk, add_desired_state_hold
from emrm_drake.systems.planner import MOTION_PERIOD, PotentialFieldPlanner
from emrm_drake.systems.sensors import add_model_geometry, clearance_trace

DIAGNOSTIC_LOG_PERIOD = MOTION_PERIOD  # s: the planner's and the IK's own outputs
CLEARANCE_RANGE = 0.05  # m: true clearances beyond this are reported as this


def goal_pose(scenario: Scenario) -> RigidTransform:
    return RigidTransform(RollPitchYaw(np.asarray(scenario.goal.rpy, float)),
                          np.asarray(scenario.goal.position, float))


@dataclass
class CaseStudy:
    """The built closed loop; `station` holds the plant, SceneGraph and arm pair."""

    scenario: Scenario
    diagram: object
    station: Station
    controller: object
    design: ControllerDesign
    logs: dict
    planner: object = None  # PotentialFieldPlanner, or drake_planning.TrajectoryGuide
    ik: OcaIk | None = None
    meshcat: object = None
    reference: dict = field(default_factory=dict)  # joint_sine: center, amplitude
    planning: dict = field(default_factory=dict)  # Drake's/OMPL's planners: time, success


def _add_joint_sine(builder, scenario: Scenario, n: int):
    """q_d = c - A cos(w t) from Drake's Sine (its outputs: the value and two
    derivatives); returns the (desired_state, desired_acceleration) ports and c, A."""
    center, amplitude = scenario.joint_sine.center_and_amplitude(scenario.spec())
    w = 2.0 * math.pi / scenario.joint_sine.period
    sine = builder.AddNamedSystem("reference_sine", Sine(
        -amplitude, np.full(n, w), np.full(n, math.pi / 2), True))  # -A cos(w t)
    offset = builder.AddNamedSystem("reference_center", ConstantVectorSource(center))
    q_d = builder.AddNamedSystem("reference_position", Adder(2, n))
    builder.Connect(sine.get_output_port(0), q_d.get_input_port(0))
    builder.Connect(offset.get_output_port(), q_d.get_input_port(1))
    x_d = builder.AddNamedSystem("desired_state", Multiplexer([n, n]))
    builder.Connect(q_d.get_output_port(), x_d.get_input_port(0))
    builder.Connect(sine.get_output_port(1), x_d.get_input_port(1))
    return x_d.get_output_port(), sine.get_output_port(2), {"center": center,
                                                              "amplitude": amplitude}


def planning_spec(scenario: Scenario, arm):
    """The arm Drake's planners plan on: the true arm under `information: sensed` (its
    distances are the station's; a Drake distance query is tied to one plant, so its
    kinematics come with them, more than the OCA-IK's nominal kinematics and measured tip
    pose), the nominal arm under `nominal`."""
    return arm.true_spec if scenario.information == "sensed" else arm.nominal_spec


def _field_planner(scenario: Scenario, arm) -> PotentialFieldPlanner:
    tool_length = float(np.linalg.norm(arm.nominal_spec.chain().tip_offset))
    return PotentialFieldPlanner(goal_pose(scenario), scenario.obstacles, scenario.planner,
                                 tool_length, scenario.goal_tolerance)


def build_case_study(scenario: Scenario, meshcat=None) -> CaseStudy:
    """Wire the closed loop of `scenario` (validated) around its station. Everything that
    runs at the control rate is a C++ block (the disturbance table, the IK's hold, the
    controller)."""
    builder = DiagramBuilder()
    station = make_station(scenario, meshcat)
    builder.AddSystem(station.diagram)
    arm = station.arm
    n = station.plant.num_positions()
    nominal = arm.nominal_plant()
    design = design_controller(scenario, nominal)
    controller = builder.AddNamedSystem(
        "controller", make_controller(scenario, nominal, design,
                                      diagnostics=scenario.joint_sine is not None))
    state = station.diagram.GetOutputPort("state")
    pose = station.diagram.GetOutputPort("end_effector_pose")
    planner = ik = None
    sine = {}
    if scenario.joint_sine is not None:
        desired_state, desired_acceleration, sine = _add_joint_sine(builder, scenario, n)
    elif scenario.planning not in ("potential-field", "trajopt-guided", "ompl-guided"):
        from emrm_drake.systems.drake_planning.motion import make_drake_motion

        motion, planning_info = make_drake_motion(
            scenario.planning, planning_spec(scenario, arm), scenario.obstacles,
            goal_pose(scenario), scenario.q0(), arm.nominal_spec.chain().velocity_limits,
            duration=scenario.duration)
        ik = builder.AddNamedSystem("drake_motion", motion)
        if scenario.planning == "drake-diffik":  # Drake's servo on the field's reference
            planner = builder.AddNamedSystem("planner", _field_planner(scenario, arm))
            builder.Connect(pose, planner.GetInputPort("end_effector_pose"))
            builder.Connect(planner.GetOutputPort("desired_pose"),
                            ik.GetInputPort("desired_pose"))
        builder.Connect(pose, ik.GetInputPort("end_effector_pose"))
        builder.Connect(state, ik.GetInputPort("estimated_state"))
        desired_state = add_desired_state_hold(builder, ik)
        desired_acceleration = ik.GetOutputPort("desired_acceleration")
    else:
        guide = None
        if scenario.planning == "trajopt-guided":
            from emrm_drake.systems.drake_planning.guide import plan_guide

            guide, planning_info = plan_guide(
                planning_spec(scenario, arm), scenario.obstacles, goal_pose(scenario),
                scenario.q0(),
                arm.nominal_spec.chain().velocity_limits, scenario.ik.period,
                duration=scenario.duration)
        elif scenario.planning == "ompl-guided":
            from emrm_drake.systems.drake_planning.ompl_plan import OmplMissing, plan_ompl_guide

            try:
                guide, planning_info = plan_ompl_guide(
                    planning_spec(scenario, arm), scenario.obstacles, goal_pose(scenario),
                    scenario.q0(),
                    arm.nominal_spec.chain().velocity_limits, scenario.ik.period,
                    duration=scenario.duration, seed=scenario.seed)
            except OmplMissing as e:
                raise ScenarioError(str(e)) from None
        if guide is not None:
            planner = builder.AddNamedSystem("guide", guide)
        else:  # the dissertation's field (also where Drake's plan failed)
            planner = builder.AddNamedSystem("planner", _field_planner(scenario, arm))
            builder.Connect(pose, planner.GetInputPort("end_effector_pose"))
        if scenario.information == "sensed":  # the IR sensors on the true arm
            query, arm_geometries = (station.diagram.GetOutputPort("query_object"),
                                     station.arm_geometries)
        else:  # the nominal arm and the obstacle map, posed at the measured joints
            query, arm_geometries = add_model_geometry(builder, arm.nominal_spec,
                                                       scenario.obstacles, state)
        ik = builder.AddNamedSystem("oca_ik", OcaIk(arm.nominal_spec, arm_geometries,
                                                     scenario.ik, scenario.sensor_range,
                                                     posture_input=guide is not None))
        if guide is not None:
            builder.Connect(guide.GetOutputPort("posture"), ik.GetInputPort("posture"))
        builder.Connect(planner.GetOutputPort("desired_pose"), ik.GetInputPort("desired_pose"))
        builder.Connect(planner.GetOutputPort("desired_spatial_velocity"),
                        ik.GetInputPort("desired_spatial_velocity"))
        builder.Connect(pose, ik.GetInputPort("end_effector_pose"))
        builder.Connect(state, ik.GetInputPort("estimated_state"))
        builder.Connect(query, ik.GetInputPort("geometry_query"))
        desired_state = add_desired_state_hold(builder, ik)
        desired_acceleration = ik.GetOutputPort("desired_acceleration")
    builder.Connect(desired_state, controller.GetInputPort("desired_state"))
    builder.Connect(desired_acceleration, controller.GetInputPort("desired_acceleration"))
    builder.Connect(state, controller.GetInputPort("estimated_state"))
    builder.Connect(controller.GetOutputPort("generalized_force"),
                    station.diagram.GetInputPort("actuation"))

    h = scenario.control.period  # every control tick, so chattering metrics see the rate
    ports = [("state", state, h), ("desired_state", desired_state, h),
             ("tau", controller.GetOutputPort("generalized_force"), h),
             ("disturbance", station.diagram.GetOutputPort("disturbance"), h)]
    if planner is not None:
        ports += [("reference_position", planner.GetOutputPort("desired_position"),
                   DIAGNOSTIC_LOG_PERIOD),
                  ("planner_status", planner.GetOutputPort("status"), DIAGNOSTIC_LOG_PERIOD),
                  ("sensed_clearance", ik.GetOutputPort("clearance"), DIAGNOSTIC_LOG_PERIOD),
                  ("active_tasks", ik.GetOutputPort("active_tasks"), DIAGNOSTIC_LOG_PERIOD)]
    elif ik is not None:  # Drake's motion: its reference and clearance, no planner status
        ports += [(name, ik.GetOutputPort(port), DIAGNOSTIC_LOG_PERIOD) for name, port in (
            ("reference_position", "desired_position"), ("sensed_clearance", "clearance"),
            ("active_tasks", "active_tasks"))]
    else:  # the benchmark's verdict reads the robust term and the emotional learning
        ports += [(name, controller.GetOutputPort(name), h)
                  for name in ("robust_force", "belbic_state") if controller.HasOutputPort(name)]
    logs = {}  # name -> (sink, slice of its columns): one sink per log period is cheaper
    for period in sorted({p for _, _, p in ports}):
        group = [(name, port) for name, port, p in ports if p == period]
        mux = builder.AddNamedSystem(f"log_inputs_{period:g}s", Multiplexer(
            [port.size() for _, port in group]))
        sink = builder.AddNamedSystem(f"log_{period:g}s", VectorLogSink(
            mux.get_output_port().size(), period))
        builder.Connect(mux.get_output_port(), sink.get_input_port())
        start = 0
        for k, (name, port) in enumerate(group):
            builder.Connect(port, mux.get_input_port(k))
            logs[name] = (sink, slice(start, start + port.size()))
            start += port.size()

    diagram = builder.Build()
    diagram.set_name(f"case_study_{scenario.name}")
    case = CaseStudy(scenario, diagram, station, controller, design, logs, planner, ik,
                     meshcat, sine)
    if scenario.joint_sine is None and scenario.planning != "potential-field":
        case.planning = planning_info
    return case


def _draw_goal(meshcat, scenario: Scenario, view_radius: float) -> None:
    """The goal, seen at any zoom: a triad of the goal orientation and a marker sized for
    the view, and the goal surface (the tolerance) as a translucent sphere around them."""
    X = goal_pose(scenario)
    meshcat.SetTransform("/goal", X)
    meshcat.SetObject("/goal/surface", Sphere(scenario.goal_tolerance), Rgba(0.1, 0.8, 0.2, 0.3))
    meshcat.SetObject("/goal/marker", Sphere(max(0.0006, 0.012 * view_radius)),
                      Rgba(0.05, 0.5, 0.1, 1.0))
    length, radius = 0.22 * view_radius, max(0.0003, 0.006 * view_radius)
    for k, rgba in enumerate((Rgba(0.9, 0.1, 0.1, 1), Rgba(0.1, 0.7, 0.1, 1),
                              Rgba(0.1, 0.2, 0.9, 1))):
        axis = np.zeros(3)
        axis[k] = 1.0
        # a cylinder lies along its z: turn z onto the axis, its centre half a length out
        rpy = [(0.0, np.pi / 2, 0.0), (-np.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.0)][k]
        meshcat.SetObject(f"/goal/axis{k}", Cylinder(radius, length), rgba)
        meshcat.SetTransform(f"/goal/axis{k}", RigidTransform(RollPitchYaw(*rpy),
                                                               0.5 * length * axis))


def _replay_scene(meshcat, scenario: Scenario, arrays: dict) -> tuple[str, str]:
    """Paths, goal and camera of a finished run's replay; returns (title, caption)."""
    from emrm_drake.runtime.replay import draw_path, frame_camera

    title = f"{scenario.name}: {scenario.controller}, seed {scenario.seed}"
    points = [arrays["ee_position"]]
    if "reference_position" in arrays:
        points.append(arrays["reference_position"])
    if scenario.joint_sine is None:
        g = np.asarray(scenario.goal.position, float)
        points.append(g + scenario.goal_tolerance * np.vstack([np.eye(3), -np.eye(3)]))
    for ob in scenario.obstacles:
        points.append(np.asarray(ob.position, float) + ob.bounding_radius() * np.vstack(
            [np.eye(3), -np.eye(3)]))
    points = np.vstack(points)
    view_radius = max(0.5 * float(np.linalg.norm(points.max(0) - points.min(0))), 0.02)
    tube = max(0.0004, 0.008 * view_radius)
    if "reference_position" in arrays:
        draw_path(meshcat, "reference", arrays["reference_position"],
                  Rgba(0.1, 0.65, 0.1, 1.0), radius=tube)
    draw_path(meshcat, "end_effector", arrays["ee_position"], Rgba(0.85, 0.1, 0.1, 1.0),
              radius=tube)
    caption = [title, "red: the end-effector's path (the true, perturbed arm)"]
    if scenario.joint_sine is None:
        _draw_goal(meshcat, scenario, view_radius)
        caption += ["green: the planned path (potential field)",
                    f"translucent green sphere: the {scenario.goal_tolerance * 1e3:g} mm goal "
                    "surface; triad: the goal orientation (x red, y green, z blue)"]
    if scenario.obstacles:
        caption.append("brown: obstacles")
    frame_camera(meshcat, points)
    return title, "\n".join(caption)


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
    if s.joint_sine is None:
        reach = case.station.arm.nominal_spec.max_length
        distance = float(np.linalg.norm(s.goal.position))
        if distance > reach:
            raise ScenarioError(f"goal.position is outside the arm's reach: {distance * 1e3:.1f} "
                                f"mm from the base, the arm reaches at most {reach * 1e3:.1f} mm")
    if not s.obstacles:
        return
    context = case.diagram.CreateDefaultContext()
    query = case.station.scene_graph.get_query_output_port().Eval(
        case.station.scene_graph.GetMyContextFromRoot(context))
    obstacles = set(case.station.obstacle_ids)
    arm = [g for g in query.inspector().GetAllGeometryIds(Role.kProximity)
           if g not in obstacles]
    # arm-obstacle pairs only: linear in the obstacles (obstacles may touch each other)
    for gid, ob in zip(case.station.obstacle_ids, s.obstacles):
        for g in arm:
            pair = query.ComputeSignedDistancePairClosestPoints(g, gid)
            if pair.distance <= 0.0:
                raise ScenarioError(f"obstacles.{ob.name} overlaps the arm at the start "
                                    f"(penetration {-pair.distance * 1e3:.1f} mm)")


def _log(case: CaseStudy, context, name):
    sink, columns = case.logs[name]
    log = sink.FindLog(context)
    return log.sample_times(), log.data()[columns].T


def simulate(case: CaseStudy, *, progress: bool = False) -> tuple[dict, dict]:
    """Run a built closed loop for its scenario's duration (recording the replay when it
    has a Meshcat); returns (metrics, arrays) of `evaluate`."""
    from emrm_drake.runtime.replay import record_replay

    check_geometry(case)
    simulator = make_simulator(case.diagram, case.scenario.time_step)
    simulator.Initialize()
    wall = time.perf_counter()
    if case.station.visualizer is not None:
        record_replay(simulator, case.station.visualizer, case.meshcat, case.scenario.duration, None,
                      progress=progress)
    else:
        advance(simulator, case.scenario.duration, progress=progress)
    wall = time.perf_counter() - wall
    return evaluate(case, simulator.get_context(), wall)


def run_scenario(scenario: Scenario, out_dir: str | Path | None = None, *, replay: bool = True,
                 progress=False, plots: bool = True, meshcat=None) -> dict:
    """Simulate `scenario`; with `out_dir`, write metrics.json, log.npz, the PNGs and
    (with `replay`) replay.html as one unit (`runtime.files.run_directory`: the directory
    is the previous run or this one, never a mix). Returns the metrics. Nothing is written
    when the scenario or the directory is refused, which happens before the simulation.
    A `meshcat` (e.g. a live one a person watches) is used for the recording; by default
    a private one is made."""
    from emrm_drake.runtime.replay import make_meshcat, write_replay

    if out_dir is not None:
        check_run_directory(out_dir)
    if not (replay and out_dir is not None):
        meshcat = None
    elif meshcat is None:
        meshcat = make_meshcat()
    case = build_case_study(scenario, meshcat)
    try:
        metrics, arrays = simulate(case, progress=progress)
    finally:
        release_diagram(case.diagram)  # the diagram is not used again: let it go
    del case
    if out_dir is None:
        return metrics
    with run_directory(out_dir) as tmp:
        if meshcat is not None:  # the paths are known only now
            title, caption = _replay_scene(meshcat, scenario, arrays)
            write_replay(meshcat, tmp / "replay.html", title, caption)
        save_npz(tmp / "log.npz", **arrays)
        if plots:
            from emrm_drake.experiments.case_study_plots import write_plots

            write_plots(tmp, scenario, arrays)
        metrics["files"] = sorted([p.name for p in tmp.iterdir() if p.name != TEMPORARY_MARK]
                                  + ["metrics.json"])
        write_json(tmp / "metrics.json", metrics)
    return metrics


def evaluate(case: CaseStudy, context, wall_time: float):
    """The metrics of a finished run and the arrays of log.npz."""
    s = case.scenario
    n = case.station.plant.num_positions()
    t, x = _log(case, context, "state")
    _, xd = _log(case, context, "desired_state")
    _, tau = _log(case, context, "tau")
    _, dist = _log(case, context, "disturbance")
    q, q_d = x[:, :n], xd[:, :n]
    X_ee = forward_kinematics(case.station.arm.true_spec, q)  # the true arm's measured tip
    joints = case.station.arm.nominal_spec.chain().joints
    metrics = {"scenario": s.name, "controller": s.controller, "seed": s.seed,
               "uncertainty": s.uncertainty, "disturbance": s.disturbance,
               "joints": [j.name for j in joints],
               "prismatic_joints": [j.kind == "prismatic" for j in joints]}
    arrays = {"t": t, "q": q, "v": x[:, n:], "q_d": q_d, "v_d": xd[:, n:], "tau": tau,
              "disturbance": dist, "ee_pose": X_ee, "ee_position": X_ee[:, :3, 3]}
    if s.joint_sine is None:
        _goal_metrics(case, context, metrics, arrays)
        reference_frequency = 1.0 / s.duration
    else:
        reference_frequency = 1.0 / s.joint_sine.period
        _benchmark_metrics(case, context, metrics, arrays)
    metrics.update({
        "sim_time_s": float(t[-1]),
        "wall_time_s": float(wall_time),
        "real_time_factor": float(t[-1] / wall_time) if wall_time > 0 else None,
        "true_arm_max_length_m": case.station.arm.true_spec.max_length,
    })
    metrics.update(tracking_metrics(t, q, q_d, tau, reference_frequency_hz=reference_frequency,
                                    prismatic=metrics["prismatic_joints"]))
    return metrics, arrays


def _goal_metrics(case: CaseStudy, context, metrics: dict, arrays: dict) -> None:
    s = case.scenario
    t, q, X_ee = arrays["t"], arrays["q"], arrays["ee_pose"]
    goal = goal_pose(s)
    Rg, pg = goal.rotation().matrix(), goal.translation()
    pos_err = np.linalg.norm(X_ee[:, :3, 3] - pg, axis=1)
    ang_err = np.array([np.linalg.norm(so3_log(Rg @ X[:3, :3].T)) for X in X_ee])
    t_diag, ref_diag = _log(case, context, "reference_position")
    ref = np.column_stack([np.interp(t, t_diag, ref_diag[:, k]) for k in range(3)])
    clearance = clearance_trace(case.diagram, case.station.plant, case.station.scene_graph, q,
                                case.station.obstacle_ids, CLEARANCE_RANGE)
    if "planner_status" in case.logs:
        _, status = _log(case, context, "planner_status")
    else:  # Drake's motion has no planner to stall
        status = np.zeros((len(t_diag), 2))
    _, sensed = _log(case, context, "sensed_clearance")
    _, active = _log(case, context, "active_tasks")
    near = pos_err <= s.goal_tolerance
    tolerance = s.goal.orientation_tolerance_rad
    at_pose = near if tolerance is None else near & (ang_err <= tolerance)
    position, pose = goal_hold(t, near, s.goal.hold), goal_hold(t, at_pose, s.goal.hold)
    touch, collision = contact_steps(clearance) if s.obstacles else (0, 0)
    metrics.update({
        # the dissertation's "reaches the surface area (4 mm ...) of a goal": entering it;
        # how well it then stays is what the hold criteria below judge
        "reached_goal": position["entered_s"] is not None,
        "time_to_goal_s": position["entered_s"],
        "in_goal_fraction_after_reaching": position["fraction"],
        "ends_in_goal": bool(near[-1]),
        "position_hold": position["state"],
        "held_time_position_s": position["held_s"],
        "time_to_pose_s": pose["entered_s"],
        "pose_hold": pose["state"],
        "held_time_s": pose["held_s"],
        "goal_hold_s": s.goal.hold,
        "goal_orientation_tolerance_rad": tolerance,
        "final_position_error_m": float(pos_err[-1]),
        "final_orientation_error_rad": float(ang_err[-1]),
        "min_obstacle_distance_m": float(clearance.min()) if s.obstacles else None,
        "touch_steps": touch,
        "collision_steps": collision,
        "max_active_obstacle_tasks": int(active.max()),
        "planner_stalled": bool(status[:, 0].max() > 0.5),
        "max_reference_tracking_error_m": float(np.linalg.norm(X_ee[:, :3, 3] - ref, axis=1).max()),
        "goal_reach_shortfall_m": goal_reach_shortfall(case.station.arm.true_spec, goal),
    })
    straight = float(np.linalg.norm(pg - X_ee[0, :3, 3]))
    path = float(np.sum(np.linalg.norm(np.diff(X_ee[:, :3, 3], axis=0), axis=1)))
    metrics["path_length_ratio"] = path / straight if straight > 0 else None
    metrics["planning_time_s"] = case.planning.get("planning_time_s", 0.0)
    metrics["planning_success"] = case.planning.get("planning_success", True)
    metrics["planned_duration_s"] = case.planning.get("planned_duration_s")
    metrics["planning_failure"] = case.planning.get("planning_failure")
    metrics["information"] = s.information
    metrics["planning"] = s.planning
    metrics["repulsion"] = s.planner.repulsion
    metrics["modules"] = s.modules
    metrics["outcome"] = outcome(metrics)
    metrics["reach_and_hold"] = metrics["outcome"] == "reach-and-hold"
    metrics["reach_and_hold_position"] = outcome(metrics, orientation=False) == "reach-and-hold"
    arrays.update({"reference_position": ref, "position_error": pos_err, "angle_error": ang_err,
                   "clearance": clearance, "t_diagnostic": t_diag, "sensed_clearance": sensed,
                   "active_tasks": active[:, 0], "planner_status": status})


HOLD_FRACTION = 0.95  # of the time after entering the goal, spent inside it
# m: a true clearance in (-TOUCH_DEPTH, 0] is a touch, at or below -TOUCH_DEPTH a collision:
# grazing a surface and pushing half a millimetre or more into it are different failures
TOUCH_DEPTH = 5e-4
OUTCOMES = ("reach-and-hold", "collision", "touch", "no-goal-configuration", "no-plan",
            "unreachable", "orientation", "drift", "trapped", "timeout")
# a planned method's `planning_failure` (metrics.json) -> its class; other values are no class
PLANNING_FAILURES = {"no-goal-configuration": "no-goal-configuration", "no-plan": "no-plan",
                     "plan-too-long": "no-plan"}


def contact_steps(clearance) -> tuple[int, int]:
    """(touch steps, collision steps) of a trace of true signed clearances (m, negative in
    penetration, as `sensors.min_obstacle_clearance` gives them): a touch at a clearance
    in (-TOUCH_DEPTH, 0], a collision at -TOUCH_DEPTH or deeper."""
    c = np.asarray(clearance, float)
    collision = c <= -TOUCH_DEPTH
    return int(np.count_nonzero((c <= 0.0) & ~collision)), int(np.count_nonzero(collision))


def goal_hold(t, inside, hold: float) -> dict:
    """How a run kept one goal criterion (`inside`: a boolean per sample time in `t`, s):
    `entered_s` (the first time inside, None if never), `fraction` (of the samples from
    then on, inside), `held_s` (the length of the last continuous inside interval that
    ends at the run's end, 0 if the run ends outside) and `state`: "held" (entered,
    inside for at least the last `hold` s, and for >= HOLD_FRACTION of the time after
    entering), "left" (entered, then left, not held), "late" (entered and never left,
    but too late to be inside for `hold` s before the run ended) or "never"."""
    t, inside = np.asarray(t, float), np.asarray(inside, bool)
    k = np.flatnonzero(inside)
    if not len(k):
        return {"entered_s": None, "fraction": 0.0, "held_s": 0.0, "state": "never"}
    after = inside[k[0]:]
    outside = np.flatnonzero(~inside)
    start = outside[-1] + 1 if len(outside) else 0
    held = float(t[-1] - t[start]) if inside[-1] else 0.0
    fraction = float(np.mean(after))
    # 1e-9 s: sample times are sums of the log period, a hold of exactly `hold` counts
    if inside[-1] and held >= hold - 1e-9 and fraction >= HOLD_FRACTION:
        state = "held"
    else:
        state = "left" if not after.all() else "late"
    return {"entered_s": float(t[k[0]]), "fraction": fraction, "held_s": held, "state": state}


def outcome(m: dict, *, orientation: bool = True) -> str:
    """A run's class (docs/planning.md, section 2): "reach-and-hold" when the goal is held
    (`pose_hold`, or with `orientation` False `position_hold`, is "held": `goal_hold`),
    with no touch and no collision step, and no planning failure; else the first that
    applies of "collision" (a step at least TOUCH_DEPTH deep), "touch" (a step at a
    clearance in (-TOUCH_DEPTH, 0]), "no-goal-configuration" or "no-plan" (a planned
    method whose planning failed: `planning_failure`, "plan-too-long" counting as
    "no-plan"), "unreachable" (the true, perturbed arm cannot reach the goal position at
    the goal orientation: `goal_reach_shortfall_m` > 0), "orientation" (the position held
    but not the orientation), "drift" (entered, then left), "trapped" (never entered; the
    planner reported a stall) and "timeout" (never entered, still on its way; or entered
    and stayed, but too late to hold). With `orientation` False the orientation is
    ignored: the position-only class, never "orientation"."""
    held = m["pose_hold"] if orientation else m["position_hold"]
    touch, collision = m.get("touch_steps") or 0, m["collision_steps"]
    planning = PLANNING_FAILURES.get(m.get("planning_failure"))
    if held == "held" and not touch and not collision and planning is None:
        return "reach-and-hold"
    if collision > 0:
        return "collision"
    if touch > 0:
        return "touch"
    if planning is not None:
        return planning
    if (m.get("goal_reach_shortfall_m") or 0.0) > 0.0:
        return "unreachable"
    if orientation and m["position_hold"] == "held":
        return "orientation"
    if held == "left":
        return "drift"
    if held == "never" and m["planner_stalled"]:
        return "trapped"
    return "timeout"


def _benchmark_metrics(case: CaseStudy, context, metrics: dict, arrays: dict) -> None:
    """How much of its switching gain the robust term uses, and where BELBIC's learning
    ends (the single-link benchmark's verdict reads these)."""
    n = arrays["q"].shape[1]
    if "robust_force" in case.logs:
        _, robust = _log(case, context, "robust_force")
        arrays["robust"] = robust
        metrics["robust_max_over_gain_per_joint"] = (
            np.abs(robust).max(axis=0) / case.design.switching_gain).tolist()
    if "belbic_state" in case.logs:
        _, b = _log(case, context, "belbic_state")
        arrays["belbic_state"] = b
        metrics["belbic_final_amygdala_weight"] = b[-1, :n].tolist()
        metrics["belbic_final_orbitofrontal_weight"] = b[-1, n:2 * n].tolist()
        metrics["belbic_final_integral"] = b[-1, 2 * n:3 * n].tolist()

"""A scenario's closed loop as one Drake diagram, and its runs (the dissertation's case study).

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
from emrm_drake.experiments.scenario import Scenario, ScenarioError, goal_refusal
from emrm_drake.experiments.station import Station, make_station
from emrm_drake.mechanics.kinematics import forward_kinematics, joint_frame_poses
from emrm_drake.mechanics.lie import so3_log
from emrm_drake.runtime.files import (TEMPORARY_MARK, check_run_directory, run_directory,
                                      save_npz, write_json)
from emrm_drake.runtime.simulation import advance, make_simulator, release_diagram
from emrm_drake.systems.controllers import effort_limits_in_velocity_order
from emrm_drake.systems.goals import HELD, SequencedGoal, TaskSequencer, goal_transform
from emrm_drake.systems.oca_ik import OcaIk, add_desired_state_hold
from emrm_drake.systems.planner import MOTION_PERIOD, PotentialFieldPlanner
from emrm_drake.systems.sensors import add_model_geometry, clearance_trace

DIAGNOSTIC_LOG_PERIOD = MOTION_PERIOD  # s: the planner's and the IK's own outputs
CLEARANCE_RANGE = 0.05  # m: true clearances beyond this are reported as this


def goal_pose(scenario: Scenario, k: int = 0) -> RigidTransform:
    """X_W_goal of the scenario's task k (its goal, for k = 0)."""
    task = scenario.task_list()[k]
    return goal_transform(task.position, task.rpy)


def sequenced_goals(scenario: Scenario) -> list[SequencedGoal]:
    """The scenario's tasks as the sequencer judges them."""
    return [SequencedGoal(goal_transform(t.position, t.rpy), scenario.goal_tolerance,
                          t.orientation_tolerance_rad, t.hold, t.timeout)
            for t in scenario.task_list()]


@dataclass
class CaseStudy:
    """The built case study: `closed_loop` (the station, the motion layer and the
    controller, exporting `goal_pose`) driven by `goal_source` in `diagram`; `station`
    holds the plant, SceneGraph and arm pair."""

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
    closed_loop: object = None
    goal_source: object = None  # TaskSequencer, or a source the caller added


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
    return PotentialFieldPlanner(scenario.obstacles, scenario.planner, tool_length,
                                 scenario.goal_tolerance)


GOAL = "goal_pose"  # the closed loop's goal input port


def build_closed_loop(scenario: Scenario, meshcat=None, *,
                      disturbance_period: float | None = None) -> CaseStudy:
    """The closed loop of `scenario` (validated) around its station, as a diagram that
    exports a `goal_pose` input port (RigidTransform, the tip's goal; not with
    `joint_sine`) and the station's `state` and `end_effector_pose` outputs; everything
    that runs at the control rate is a C++ block (the disturbance table, the IK's hold,
    the controller). `disturbance_period`: `make_station`'s (for runs past the
    scenario's duration, as `emrm live`'s). Returns the CaseStudy without a goal source
    (`build_case_study` adds one)."""
    builder = DiagramBuilder()
    station = make_station(scenario, meshcat, disturbance_period=disturbance_period)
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
    goal_readers = []  # every port the exported goal input feeds
    if scenario.joint_sine is not None:
        desired_state, desired_acceleration, sine = _add_joint_sine(builder, scenario, n)
    elif scenario.planning not in ("potential-field", "trajopt-guided", "ompl-guided"):
        from emrm_drake.systems.drake_planning.motion import make_drake_motion

        motion, planning_info = make_drake_motion(
            scenario.planning, planning_spec(scenario, arm), scenario.obstacles,
            goal_pose(scenario), scenario.q0(), arm.nominal_spec.chain().velocity_limits,
            duration=scenario.duration)
        ik = builder.AddNamedSystem("drake_motion", motion)
        goal_readers.append(ik.GetInputPort(GOAL))
        if scenario.planning == "drake-diffik":  # Drake's servo on the field's reference
            planner = builder.AddNamedSystem("planner", _field_planner(scenario, arm))
            goal_readers.append(planner.GetInputPort(GOAL))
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
        # the dissertation's field: the planner, or the guide's fallback (where Drake's
        # plan failed, and from the first goal the plan was not made for)
        field_planner = builder.AddNamedSystem("planner", _field_planner(scenario, arm))
        goal_readers.append(field_planner.GetInputPort(GOAL))
        builder.Connect(pose, field_planner.GetInputPort("end_effector_pose"))
        planner = field_planner
        if guide is not None:
            from emrm_drake.systems.drake_planning.guide import PLAN_PORTS, GuideOrField

            guide = builder.AddNamedSystem("guide", guide)
            planner = builder.AddNamedSystem("guide_or_field", GuideOrField(
                goal_pose(scenario), n, scenario.ik.period))
            goal_readers.append(planner.GetInputPort(GOAL))
            for name in PLAN_PORTS:
                builder.Connect(guide.GetOutputPort(name), planner.GetInputPort(f"plan_{name}"))
                builder.Connect(field_planner.GetOutputPort(name),
                                planner.GetInputPort(f"field_{name}"))
            builder.Connect(guide.GetOutputPort("posture"), planner.GetInputPort("plan_posture"))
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
            builder.Connect(planner.GetOutputPort("posture"), ik.GetInputPort("posture"))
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

    for k, port in enumerate(goal_readers):
        builder.ExportInput(port, GOAL) if k == 0 else builder.ConnectInput(GOAL, port)
    builder.ExportOutput(state, "state")
    builder.ExportOutput(pose, "end_effector_pose")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    case = CaseStudy(scenario, diagram, station, controller, design, logs, planner, ik,
                     meshcat, sine, closed_loop=diagram)
    if scenario.joint_sine is None and scenario.planning != "potential-field":
        case.planning = planning_info
    return case


def add_log(builder, logs: dict, name: str, port, period: float) -> None:
    """Log `port` every `period` s into `logs[name]` (a sink of its own)."""
    sink = builder.AddNamedSystem(f"log_{name}", VectorLogSink(port.size(), period))
    builder.Connect(port, sink.get_input_port())
    logs[name] = (sink, slice(0, port.size()))


def build_case_study(scenario: Scenario, meshcat=None, goal_source=None, *,
                     disturbance_period: float | None = None) -> CaseStudy:
    """The case study of `scenario` (validated): its closed loop (`build_closed_loop`)
    with its goal input driven by `goal_source(builder, case)`, a function that adds a
    system with `goal_pose` and `goal` ([index, x, y, z, roll, pitch, yaw], the index
    counting goals from 0) outputs and an `end_effector_pose` input, and returns it; by
    default the scenario's tasks (`goals.TaskSequencer`). The joint-space benchmark has
    no goal and no source."""
    case = build_closed_loop(scenario, meshcat, disturbance_period=disturbance_period)
    builder = DiagramBuilder()
    loop = builder.AddSystem(case.closed_loop)
    if scenario.joint_sine is None:
        if goal_source is None:
            source = builder.AddNamedSystem("goals", TaskSequencer(sequenced_goals(scenario)))
        else:
            source = goal_source(builder, case)
        builder.Connect(source.GetOutputPort(GOAL), loop.GetInputPort(GOAL))
        builder.Connect(loop.GetOutputPort("end_effector_pose"),
                        source.GetInputPort("end_effector_pose"))
        add_log(builder, case.logs, "goal", source.GetOutputPort("goal"), DIAGNOSTIC_LOG_PERIOD)
        case.goal_source = source
    case.diagram = builder.Build()
    case.diagram.set_name(f"case_study_{scenario.name}")
    return case


TRIAD_SHARE = 0.22  # a goal triad's axes are this long per metre of the view's radius


def draw_goal(meshcat, path: str, X: RigidTransform, tolerance: float, view_radius: float,
               rgba: Rgba = Rgba(0.05, 0.5, 0.1, 1.0)) -> None:
    """A goal at `path`, seen at any zoom: a triad of the goal orientation and a marker
    sized for the view, and the goal surface (the tolerance) as a translucent sphere."""
    meshcat.SetTransform(path, X)
    meshcat.SetObject(f"{path}/surface", Sphere(tolerance),
                      Rgba(rgba.r(), rgba.g(), rgba.b(), 0.3))
    meshcat.SetObject(f"{path}/marker", Sphere(max(0.0006, 0.012 * view_radius)), rgba)
    length, radius = TRIAD_SHARE * view_radius, max(0.0003, 0.006 * view_radius)
    for k, color in enumerate((Rgba(0.9, 0.1, 0.1, 1), Rgba(0.1, 0.7, 0.1, 1),
                               Rgba(0.1, 0.2, 0.9, 1))):
        axis = np.zeros(3)
        axis[k] = 1.0
        # a cylinder lies along its z: turn z onto the axis, its centre half a length out
        rpy = [(0.0, np.pi / 2, 0.0), (-np.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.0)][k]
        meshcat.SetObject(f"{path}/axis{k}", Cylinder(radius, length), color)
        meshcat.SetTransform(f"{path}/axis{k}", RigidTransform(RollPitchYaw(*rpy),
                                                                0.5 * length * axis))


CURRENT_GOAL = "/goals/current"  # the ring that marks the goal in force in a replay


def _draw_goals(meshcat, scenario: Scenario, arrays: dict, view_radius: float,
                recording=None) -> str:
    """Every goal the run was given, and every task of the scenario it did not begin; with
    more than one, numbered by colour from dark to light green (grey: not begun), and a
    yellow halo that moves, in the replay's animation, to the goal in force. Returns the
    caption's line."""
    tolerance = scenario.goal_tolerance
    t_goal, log = arrays["t_goal"], arrays["goal"]
    starts = [int(np.flatnonzero(log[:, 0] == k)[0]) for k in dict.fromkeys(log[:, 0].tolist())]
    goals = [(log[row, 1:4], log[row, 4:7]) for row in starts]
    unvisited = [(t.position, t.rpy) for t in scenario.task_list()[len(starts):]]
    if len(goals) + len(unvisited) == 1:
        draw_goal(meshcat, "/goal", goal_transform(*goals[0]), tolerance, view_radius)
        return (f"translucent green sphere: the {tolerance * 1e3:g} mm goal surface; triad: the "
                "goal orientation (x red, y green, z blue)")
    for j, goal in enumerate(goals):
        shade = 0.35 + 0.5 * j / max(len(goals) - 1, 1)
        draw_goal(meshcat, f"/goals/{j}", goal_transform(*goal), tolerance, view_radius,
                  Rgba(0.05, shade, 0.1, 1.0))
    for j, goal in enumerate(unvisited, start=len(goals)):
        draw_goal(meshcat, f"/goals/{j}", goal_transform(*goal), tolerance, view_radius,
                  Rgba(0.55, 0.55, 0.55, 1.0))
    meshcat.SetObject(CURRENT_GOAL, Sphere(2.2 * tolerance), Rgba(1.0, 0.85, 0.1, 0.35))
    for row in starts:
        X = RigidTransform(np.asarray(log[row, 1:4], float))
        if recording is not None:
            recording.SetTransform(recording.frame(float(t_goal[row])), CURRENT_GOAL, X)
    if recording is not None:
        meshcat.SetAnimation(recording)
    else:
        meshcat.SetTransform(CURRENT_GOAL, RigidTransform(np.asarray(log[starts[-1], 1:4])))
    later = (f"; grey: the {len(unvisited)} the run did not begin" if unvisited else "")
    return (f"green spheres: the {len(goals)} goals' {tolerance * 1e3:g} mm surfaces, in the "
            f"order visited from dark to light{later}; yellow halo: the goal in force; "
            "triads: the goal orientations (x red, y green, z blue)")


def _replay_scene(meshcat, scenario: Scenario, arrays: dict,
                  recording=None) -> tuple[str, str]:
    """Paths, goals and camera of a finished run's replay (the current-goal marker moves
    in `recording`, the visualizer's MeshcatAnimation, republished); the camera opens on
    the whole arm over the run, from its base, with the paths, goals and obstacles, clear
    of the caption; returns (title, caption)."""
    from emrm_drake.runtime.replay import draw_path, frame_camera

    title = f"{scenario.name}: {scenario.controller}, seed {scenario.seed}"
    points = [arrays["ee_position"]]
    if "reference_position" in arrays:
        points.append(arrays["reference_position"])
    if scenario.joint_sine is None:
        for g in arrays["goal"][:, 1:4]:
            points.append(g + scenario.goal_tolerance * np.vstack([np.eye(3), -np.eye(3)]))
    for ob in scenario.obstacles:
        points.append(np.asarray(ob.position, float) + ob.bounding_radius() * np.vstack(
            [np.eye(3), -np.eye(3)]))
    points = np.vstack(points)
    view_radius = max(0.5 * float(np.linalg.norm(points.max(0) - points.min(0))), 0.02)
    framed = [points, arm_extent(scenario.spec(), arrays["q"])]
    if scenario.joint_sine is None:  # the goals' triads
        for g in arrays["goal"][:, 1:4]:
            framed.append(g + TRIAD_SHARE * view_radius * np.vstack([np.eye(3), -np.eye(3)]))
    framed = np.vstack(framed)
    tube = max(0.0004, 0.008 * view_radius)
    if "reference_position" in arrays:
        draw_path(meshcat, "reference", arrays["reference_position"],
                  Rgba(0.1, 0.65, 0.1, 1.0), radius=tube)
    draw_path(meshcat, "end_effector", arrays["ee_position"], Rgba(0.85, 0.1, 0.1, 1.0),
              radius=tube)
    caption = [title, "red: the end-effector's path (the true, perturbed arm)"]
    if scenario.joint_sine is None:
        caption += ["green: the planned path (potential field)",
                    _draw_goals(meshcat, scenario, arrays, view_radius, recording)]
    if scenario.obstacles:
        caption.append("brown: obstacles")
    frame_camera(meshcat, framed, elevation_deg=REPLAY_ELEVATION_DEG,  # the arm and the action
                 clear_top=REPLAY_CAPTION_SHARE)
    return title, "\n".join(caption)


REPLAY_CAPTION_SHARE = 0.15  # of the replay's height: its caption's, kept clear at the top
REPLAY_ELEVATION_DEG = 50.0  # the replay camera looks down on the action, the arm below it
ARM_HALF_WIDTH = 0.03  # m: about every body of the arm within this of its joint frames


def arm_extent(spec, q, samples: int = 60) -> np.ndarray:
    """Points (m) that hold the arm over a run (`q` (k, n), joint positions, subsampled to
    `samples`): its base at the origin and every joint frame and the tip, each widened by
    ARM_HALF_WIDTH across x and y; for framing a replay's camera on the whole arm."""
    q = np.atleast_2d(np.asarray(q, float))
    q = q[np.unique(np.linspace(0, len(q) - 1, min(len(q), samples)).round().astype(int))]
    frames = np.concatenate([joint_frame_poses(spec, q)[..., :3, 3],
                             forward_kinematics(spec, q)[:, None, :3, 3]], axis=1)
    centres = np.vstack([np.zeros((1, 3)), frames.reshape(-1, 3)])
    widen = ARM_HALF_WIDTH * np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0],
                                       [0, -1, 0]], float)
    return (centres[:, None, :] + widen[None]).reshape(-1, 3)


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
        for k, task in enumerate(s.task_list()):
            reason = goal_refusal(case.station.arm.nominal_spec, s.obstacles, task.position,
                                  reach=True)
            if reason is not None:
                raise ScenarioError(f"{s.task_label(k)}.position {reason}")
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
        if meshcat is not None:  # the paths are known only now
            title, caption = _replay_scene(meshcat, scenario, arrays,
                                           case.station.visualizer.get_mutable_recording())
    finally:
        release_diagram(case.diagram)  # the diagram is not used again: let it go
    del case
    if out_dir is None:
        return metrics
    with run_directory(out_dir) as tmp:
        if meshcat is not None:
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
    metrics.update(actuation_metrics(t, x[:, n:], tau,
                                     effort_limits_in_velocity_order(case.station.plant)))
    return metrics, arrays


def actuation_metrics(t, v, tau, limit) -> dict:
    """What the actuators spend: `energy_J`, the integral of |tau . v| (the net
    mechanical power's magnitude, rectangle rule on the log's samples), and
    `peak_torque_share`, the largest |tau| over an actuator's effort limit (1: saturated)."""
    power = np.abs(np.einsum("ij,ij->i", tau, v))
    energy = float(np.sum(power[:-1] * np.diff(t))) if len(t) > 1 else 0.0
    share = float(np.max(np.abs(tau) / np.asarray(limit, float))) if len(tau) else 0.0
    return {"energy_J": energy, "peak_torque_share": share}


def goal_segments(t, t_goal, goal_log) -> tuple[np.ndarray, list[dict]]:
    """The goal in force at each sample time `t`, from a goal source's logged `goal`
    output (`goal_log` rows [index, x, y, z, roll, pitch, yaw] at times `t_goal`): the
    index per sample, and per goal index in the order they came, {"index", "pose" (4x4),
    "samples" (a boolean mask over t)}."""
    row = np.clip(np.searchsorted(t_goal, t, side="right") - 1, 0, len(t_goal) - 1)
    index = goal_log[row, 0].astype(int)
    segments = []
    for k in dict.fromkeys(index.tolist()):
        first = goal_log[int(np.flatnonzero(goal_log[:, 0] == k)[0])]
        segments.append({"index": k, "position": first[1:4].tolist(), "rpy": first[4:7].tolist(),
                         "pose": goal_transform(first[1:4], first[4:7]).GetAsMatrix4(),
                         "samples": index == k})
    return index, segments


def _goal_metrics(case: CaseStudy, context, metrics: dict, arrays: dict) -> None:
    """The goal metrics of a finished run: per task (`tasks`, one entry per goal the
    source gave, in order) and, at the top level, the last goal's with the run's totals
    (with one goal, exactly that goal's)."""
    s = case.scenario
    t, q, X_ee = arrays["t"], arrays["q"], arrays["ee_pose"]
    t_goal, goal_log = _log(case, context, "goal")
    index, segments = goal_segments(t, t_goal, goal_log)
    sequenced = isinstance(case.goal_source, TaskSequencer)
    if sequenced:  # the sequencer's own poses, not their round trip through rpy
        for seg in segments:
            task = s.task_list()[seg["index"]]
            seg.update(pose=goal_pose(s, seg["index"]).GetAsMatrix4(),
                       position=list(task.position), rpy=list(task.rpy))
    pos_err, ang_err = np.empty(len(t)), np.empty(len(t))
    for seg in segments:
        m, X = seg["samples"], seg["pose"]
        pos_err[m] = np.linalg.norm(X_ee[m, :3, 3] - X[:3, 3], axis=1)
        ang_err[m] = [np.linalg.norm(so3_log(X[:3, :3] @ Y[:3, :3].T)) for Y in X_ee[m]]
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
    tasks = s.task_list()
    verdicts = case.goal_source.sequence(context) if sequenced else None
    entries = []
    for j, seg in enumerate(segments):
        task = tasks[seg["index"]] if seg["index"] < len(tasks) else tasks[-1]
        last = j == len(segments) - 1
        entries.append(_task_metrics(s, task, seg, t, near, ang_err, pos_err, clearance,
                                     t_diag, status, last, verdicts,
                                     case.station.arm.true_spec, case.planning))
    final = entries[-1]
    if sequenced:  # the tasks the run never came to: the run ran out of time
        for task in tasks[len(segments):]:
            entries.append({"index": len(entries), "position": list(task.position),
                            "rpy": list(task.rpy), "started_s": None, "ended_s": None,
                            "ended_by": "not begun", "time_to_enter_s": None,
                            "time_to_pose_s": None, "held_s": 0.0,
                            "final_position_error_m": None, "final_orientation_error_rad": None,
                            "min_obstacle_distance_m": None, "touch_steps": 0,
                            "collision_steps": 0, "goal_reach_shortfall_m": goal_reach_shortfall(
                                case.station.arm.true_spec, goal_pose(s, len(entries))),
                            "outcome": "timeout", "position_outcome": "timeout", "reached": False})
    touch, collision = contact_steps(clearance) if s.obstacles else (0, 0)
    goal = RigidTransform(segments[-1]["pose"])
    metrics.update({
        # the dissertation's "reaches the surface area (4 mm ...) of a goal": entering it;
        # how well it then stays is what the hold criteria below judge
        "reached_goal": final["_position"]["entered_s"] is not None,
        "time_to_goal_s": final["_position"]["entered_s"],
        "in_goal_fraction_after_reaching": final["_position"]["fraction"],
        "ends_in_goal": bool(near[-1]),
        "position_hold": final["_position"]["state"],
        "held_time_position_s": final["_position"]["held_s"],
        "time_to_pose_s": final["_pose"]["entered_s"],
        "pose_hold": final["_pose"]["state"],
        "held_time_s": final["_pose"]["held_s"],
        "goal_hold_s": final["_hold"],
        "goal_orientation_tolerance_rad": final["_tolerance"],
        "final_position_error_m": float(pos_err[-1]),
        "final_orientation_error_rad": float(ang_err[-1]),
        "min_obstacle_distance_m": float(clearance.min()) if s.obstacles else None,
        "touch_steps": touch,
        "collision_steps": collision,
        "max_active_obstacle_tasks": int(active.max()),
        "planner_stalled": bool(status[:, 0].max() > 0.5),
        "max_reference_tracking_error_m": float(np.linalg.norm(X_ee[:, :3, 3] - ref, axis=1).max()),
        "goal_reach_shortfall_m": (goal_reach_shortfall(case.station.arm.true_spec, goal)
                                   if len(entries) == 1 else
                                   _max_or_none(e["goal_reach_shortfall_m"] for e in entries)),
    })
    waypoints = np.vstack([X_ee[0, :3, 3]] + [seg["pose"][:3, 3] for seg in segments])
    straight = float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1)))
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
    if len(entries) == 1:
        metrics["outcome"] = outcome(metrics)
        position_outcome = outcome(metrics, orientation=False)
    else:  # every task held, or the first that was not (contact is the run's, first)
        metrics["outcome"] = _tour_outcome(metrics, entries, "outcome")
        position_outcome = _tour_outcome(metrics, entries, "position_outcome")
    metrics["reach_and_hold"] = metrics["outcome"] == "reach-and-hold"
    metrics["reach_and_hold_position"] = position_outcome == "reach-and-hold"
    metrics["tasks"] = [{k: v for k, v in e.items() if not k.startswith("_")} for e in entries]
    metrics["tasks_reached"] = sum(e["reached"] for e in entries)
    metrics["tasks_given"] = len(tasks)
    arrays.update({"reference_position": ref, "position_error": pos_err, "angle_error": ang_err,
                   "clearance": clearance, "t_diagnostic": t_diag, "sensed_clearance": sensed,
                   "active_tasks": active[:, 0], "planner_status": status,
                   "goal_index": index, "t_goal": t_goal, "goal": goal_log})


def _max_or_none(values):
    values = [v for v in values if v is not None]
    return max(values) if values else None


def _task_metrics(s, task, seg, t, near, ang_err, pos_err, clearance, t_diag, status, last,
                  verdicts, true_spec, planning) -> dict:
    """One goal's entry of metrics["tasks"] (keys starting with _ are for the top level
    only). The last goal is judged at the run's end as a single goal is (`goal_hold`);
    an earlier one by the sequencer's verdict (held, or timed out), or, from another
    source, by `goal_hold` at the moment the goal changed."""
    m = seg["samples"]
    ts, inside = t[m], near[m]
    tolerance = task.orientation_tolerance_rad
    at_pose = inside if tolerance is None else inside & (ang_err[m] <= tolerance)
    position, pose = goal_hold(ts, inside, task.hold), goal_hold(ts, at_pose, task.hold)
    if not last and verdicts is not None:  # the sequencer moved on: held, or timed out
        count = (len(verdicts) - 2) // 2
        verdict = verdicts[2 + count + seg["index"]]
        ended_by = "held" if verdict == HELD else "timeout"
        pose["state"] = "held" if verdict == HELD else (
            "never" if pose["entered_s"] is None else "left")
    else:
        ended_by = "run end" if last else "goal changed"
    c = clearance[m]
    touch, collision = contact_steps(c) if s.obstacles else (0, 0)
    in_segment = (t_diag >= ts[0]) & (t_diag <= ts[-1])
    shortfall = goal_reach_shortfall(true_spec, RigidTransform(seg["pose"]))
    entry = {
        "index": seg["index"],
        "position": seg["position"], "rpy": seg["rpy"],
        "started_s": float(ts[0]), "ended_s": float(ts[-1]), "ended_by": ended_by,
        "time_to_enter_s": (None if position["entered_s"] is None
                            else position["entered_s"] - float(ts[0])),
        "time_to_pose_s": (None if pose["entered_s"] is None
                           else pose["entered_s"] - float(ts[0])),
        "held_s": pose["held_s"],
        "final_position_error_m": float(pos_err[m][-1]),
        "final_orientation_error_rad": float(ang_err[m][-1]),
        "min_obstacle_distance_m": float(c.min()) if s.obstacles else None,
        "touch_steps": touch, "collision_steps": collision,
        "goal_reach_shortfall_m": shortfall,
        "_position": position, "_pose": pose, "_hold": task.hold, "_tolerance": tolerance}
    judged = {"pose_hold": pose["state"], "position_hold": position["state"],
              "touch_steps": touch, "collision_steps": collision,
              "planning_failure": planning.get("planning_failure"),
              "goal_reach_shortfall_m": shortfall,
              "planner_stalled": bool(in_segment.any() and status[in_segment, 0].max() > 0.5)}
    entry["outcome"] = outcome(judged)
    entry["position_outcome"] = outcome(judged, orientation=False)
    entry["reached"] = entry["outcome"] == "reach-and-hold"
    return entry


def _tour_outcome(metrics: dict, entries: list[dict], key: str) -> str:
    if metrics["collision_steps"]:
        return "collision"
    if metrics.get("touch_steps"):
        return "touch"
    return next((e[key] for e in entries if e[key] != "reach-and-hold"), "reach-and-hold")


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

"""The station: everything of a scenario's world that is not a controller or a planner.

In the spirit of `MakeHardwareStation` of the MIT manipulation course (its
`manipulation/station.py`): `make_station(scenario)` builds one Drake `Diagram` holding
the simulated (true, perturbed) arm's discrete `MultibodyPlant` with its `SceneGraph`,
the scenario's obstacles as world geometry, the eq. 78/79 disturbance source on the
plant's applied-generalized-force input, the end-effector pose sensor and, given a
Meshcat, its visualizer. Every experiment (the case study, the single-link benchmark,
the joint sweep, the sweeps and the benches) adds this one diagram to its builder and
talks to it through its exported ports:

    input   actuation            generalized force per joint (N or N m)
    output  state                [q; v] of the simulated arm
    output  end_effector_pose    RigidTransform X_W_tip of the simulated arm
    output  query_object         SceneGraph's QueryObject (the IR sensors' distances)
    output  body_poses           the plant's body poses
    output  disturbance          the applied disturbance -T_d(t) (for logs)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from emrm_drake.arm.plant import (UncertainArm, add_plant_and_scene_graph,
                                  arm_collision_geometries, uncertain_arm)
from emrm_drake.experiments.scenario import Scenario
from emrm_drake.systems.disturbances import DisturbanceSource, disturbance_trajectory_source
from emrm_drake.systems.obstacles import add_obstacles_to_plant
from emrm_drake.systems.sensors import EndEffectorPoseSensor


@dataclass
class Station:
    """The station diagram and the pieces an experiment reads after the run."""

    diagram: object  # pydrake Diagram, named "station"
    plant: object  # the simulated (true) arm's MultibodyPlant
    scene_graph: object
    arm: UncertainArm  # the true and the nominal spec
    obstacle_ids: list = field(default_factory=list)  # collision GeometryIds, scenario order
    arm_geometries: dict = field(default_factory=dict)  # GeometryId -> arm body name
    visualizer: object = None  # MeshcatVisualizer, when a Meshcat was given


def make_station(scenario: Scenario, meshcat=None, *, table: bool = True,
                 disturbance_period: float | None = None) -> Station:
    """The station of a validated `scenario` (module doc); with `meshcat`, its
    illustration geometry is published there (and can be recorded).

    With `table` the disturbance is the run's values at the plant's steps up to the
    scenario's duration, played by a C++ TrajectorySource (past the duration it holds the
    last value: simulate the scenario's duration, or pass table=False for the Python
    source, which is exact at any time and costs a Python call per plant step). With
    `disturbance_period` the Python source repeats the profile's first that many seconds
    (`DisturbanceSource`'s period)."""
    arm = uncertain_arm(scenario.spec(), scenario.uncertainty, scenario.seed)
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_plant_and_scene_graph(builder, arm.true_spec,
                                                      scenario.time_step)
    obstacle_ids = add_obstacles_to_plant(plant, scenario.obstacles)
    plant.Finalize()
    plant.SetDefaultPositions(scenario.q0())
    n = plant.num_positions()

    sensor = builder.AddNamedSystem("end_effector_pose_sensor", EndEffectorPoseSensor(plant))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port())
    disturbance = None
    if scenario.disturbance == "none":  # a C++ zero source: nothing to evaluate per step
        disturbance = ConstantVectorSource(np.zeros(n))
    elif table and disturbance_period is None:  # the run's values, played back in C++ (identical at the plant's steps)
        disturbance = disturbance_trajectory_source(
            scenario.disturbance, n, scenario.time_step, scenario.duration, scenario.seed,
            scenario.disturbance_hold, scenario.disturbance_scale)
    if disturbance is None:  # evaluated in Python at every plant step, at any time
        disturbance = DisturbanceSource(scenario.disturbance, n, seed=scenario.seed,
                                        hold_period=scenario.disturbance_hold,
                                        scale=scenario.disturbance_scale,
                                        period=disturbance_period)
    builder.AddNamedSystem("disturbance", disturbance)
    builder.Connect(disturbance.get_output_port(),
                    plant.get_applied_generalized_force_input_port())

    visualizer = None
    if meshcat is not None:
        from emrm_drake.runtime.replay import add_visualizer

        visualizer = add_visualizer(builder, scene_graph, meshcat)

    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    builder.ExportOutput(sensor.get_output_port(), "end_effector_pose")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(disturbance.get_output_port(), "disturbance")
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram, plant, scene_graph, arm, obstacle_ids,
                   arm_collision_geometries(plant), visualizer)

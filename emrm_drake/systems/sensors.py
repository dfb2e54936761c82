"""Measurements taken on the simulated arm: the end-effector pose (what the planner and
the IK's calibration see), and the true clearance to every obstacle (for metrics only,
computed after the run; the IK's sensors are range-limited, see oca_ik)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class EndEffectorPoseSensor(LeafSystem):
    """`body_poses` (the plant's output) in, `end_effector_pose` (X_W_tip) out."""

    def __init__(self, plant, frame_name: str = "ee_tip"):
        super().__init__()
        frame = plant.GetFrameByName(frame_name)
        self._body_index = int(frame.body().index())
        self._X_BF = frame.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort("body_poses", Value([RigidTransform()]))
        self.DeclareAbstractOutputPort("end_effector_pose", lambda: Value(RigidTransform()),
                                       self._calc)

    def _calc(self, context, output):
        X_WB = self._poses.Eval(context)[self._body_index]
        output.set_value(X_WB @ self._X_BF)


def min_obstacle_clearance(query: QueryObject, obstacle_ids, max_distance: float) -> float:
    """The smallest true signed distance (m; negative in penetration) between the arm and
    any of `obstacle_ids`, searched up to `max_distance` (returned when nothing is nearer)."""
    obstacles = set(obstacle_ids)
    best = max_distance
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance):
        if (pair.id_A in obstacles) != (pair.id_B in obstacles):
            best = min(best, pair.distance)
    return best


def clearance_trace(diagram, plant, scene_graph, q, obstacle_ids, max_distance: float):
    """`min_obstacle_clearance` at each row of q (samples x positions), on a scratch
    context of `diagram`. Metrics are computed after the run from the logged states, so
    the true clearance costs the closed loop nothing."""
    out = np.full(len(q), float(max_distance))
    if not obstacle_ids:
        return out
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sg_context = scene_graph.GetMyContextFromRoot(context)
    port = scene_graph.get_query_output_port()
    for k, q_k in enumerate(q):
        plant.SetPositions(plant_context, q_k)
        out[k] = min_obstacle_clearance(port.Eval(sg_context), obstacle_ids, max_distance)
    return out


def add_model_geometry(builder, spec, obstacles, state_port):
    """The arm `spec` and the obstacle map in a SceneGraph of their own, posed at the
    joints of `state_port` ([q; v]): distances on a model instead of the simulated arm
    (`information: nominal`, the OCA-IK fed the nominal arm at the measured joints).
    Drake's `MultibodyPositionToGeometryPose` poses a plant that is never simulated.
    Returns (the SceneGraph's query output port, {GeometryId: body name})."""
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose

    from emrm_drake.arm.plant import add_arm, arm_collision_geometries
    from emrm_drake.systems.obstacles import add_obstacles_to_plant

    scene_graph = builder.AddNamedSystem("model_scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_arm(plant, spec)
    add_obstacles_to_plant(plant, obstacles)
    plant.Finalize()
    geometries = arm_collision_geometries(plant)
    to_pose = builder.AddNamedSystem(
        "model_geometry_pose", MultibodyPositionToGeometryPose(plant, input_multibody_state=True))
    builder.Connect(state_port, to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(plant.get_source_id()))
    return scene_graph.get_query_output_port(), geometries

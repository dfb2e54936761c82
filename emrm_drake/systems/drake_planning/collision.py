"""`CollisionModel`: the nominal arm and the obstacles as Drake's planners know the world."""

from __future__ import annotations

import logging

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.planning import RobotDiagramBuilder, SceneGraphCollisionChecker

from emrm_drake.arm.plant import add_arm
from emrm_drake.runtime.drake_log import drake_log_level
from emrm_drake.systems.obstacles import add_obstacles_to_plant

class CollisionModel:
    """The nominal arm and the obstacles in a `RobotDiagram`, with Drake's
    `SceneGraphCollisionChecker`: what Drake's planners know of the world."""

    def __init__(self, spec, obstacles):
        builder = RobotDiagramBuilder(time_step=0.0)
        self.spec = spec
        self.plant = builder.plant()
        self.instance = add_arm(self.plant, spec)
        add_obstacles_to_plant(self.plant, obstacles)
        self.plant.Finalize()
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.tip = self.plant.GetFrameByName("ee_tip")
        with drake_log_level(logging.WARNING):  # not its INFO line on threads
            self.checker = SceneGraphCollisionChecker(
                model=self.diagram, robot_model_instances=[self.instance],
                edge_step_size=0.005, env_collision_padding=0.0, self_collision_padding=0.0)
        self.n = self.plant.num_positions()

    def tip_pose(self, q) -> np.ndarray:
        self.plant.SetPositions(self.plant_context, q)
        return self.plant.CalcRelativeTransform(self.plant_context, self.plant.world_frame(),
                                                self.tip).GetAsMatrix4()

    def tip_pose_and_jacobian(self, q):
        """The nominal tip pose (RigidTransform) and its [omega; v] world Jacobian at q."""
        plant, context, world = self.plant, self.plant_context, self.plant.world_frame()
        plant.SetPositions(context, np.asarray(q, float))
        return (plant.CalcRelativeTransform(context, world, self.tip),
                plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, self.tip,
                                                  np.zeros(3), world, world))

    def clearance(self, q, influence: float = 0.05) -> float:
        """Smallest signed distance from the arm to an obstacle (or itself) at q."""
        d = self.checker.CalcRobotClearance(np.asarray(q, float), influence).distances()
        return float(d.min()) if len(d) else influence

"""`DiffIkServo`: Drake's `DifferentialInverseKinematicsSystem` as a function, the joint
velocity that moves the tip toward a pose (`drake-diffik`, and the finish of
`drake-trajopt`).
"""

from __future__ import annotations

import contextlib
import logging
import os

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsSystem
from pydrake.multibody.math import SpatialVelocity
from pydrake.planning import DofMask, JointLimits
from pydrake.systems.framework import BusValue

from emrm_drake.runtime.drake_log import drake_log_level
from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.params import DrakeMotionParams

@contextlib.contextmanager
def _quiet_stdout():
    """The C stdout pointed at /dev/null for the block. Drake's differential IK solves its
    QP with OSQP, whose polish step printf's "Polishing not needed - no active set detected
    at optimal point" to the C stdout (not Drake's logger, and the system takes no solver
    options to turn polishing off), up to once a period; this keeps it off ours."""
    try:
        fd = os.dup(1)
    except OSError:  # no stdout to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)
        os.close(devnull)


class DiffIkServo:
    """Drake's DifferentialInverseKinematicsSystem as a function: the joint velocity that
    moves the tip toward a pose (its own context, evaluated on demand). `safety_distance`
    replaces the params' where the start is closer than it (`start_margin`)."""

    def __init__(self, model: CollisionModel, params: DrakeMotionParams,
                 safety_distance: float | None = None):
        D = DifferentialInverseKinematicsSystem
        recipe = D.Recipe()
        least_squares = D.LeastSquaresCost.Config()
        least_squares.cartesian_qp_weight = 100.0  # the null-space posture term is secondary
        recipe.AddIngredient(D.LeastSquaresCost(least_squares))
        centering = D.JointCenteringCost.Config()
        centering.posture_gain = params.posture_gain
        recipe.AddIngredient(D.JointCenteringCost(centering))
        collision = D.CollisionConstraint.Config()
        collision.safety_distance = (params.safety_distance if safety_distance is None
                                     else safety_distance)
        collision.influence_distance = params.influence_distance
        recipe.AddIngredient(D.CollisionConstraint(collision))
        recipe.AddIngredient(D.JointVelocityLimitConstraint(
            D.JointVelocityLimitConstraint.Config(), JointLimits(model.plant)))
        limit = SpatialVelocity(np.full(3, params.max_angular_speed),
                                np.full(3, params.max_speed))
        self.system = D(recipe, "world", model.checker, DofMask(model.n, True), params.period,
                        params.gain, limit)
        self.context = self.system.CreateDefaultContext()
        self._frame = str(model.tip.scoped_name())
        self._ports = {name: self.system.GetInputPort(name)
                       for name in ("position", "nominal_posture", "desired_cartesian_poses")}
        self._out = self.system.GetOutputPort("commanded_velocity")

    def velocity(self, q, X_target: RigidTransform, posture) -> np.ndarray:
        self._ports["position"].FixValue(self.context, np.asarray(q, float))
        self._ports["nominal_posture"].FixValue(self.context, np.asarray(posture, float))
        bus = BusValue()
        bus.Set(self._frame, Value(X_target))
        self._ports["desired_cartesian_poses"].FixValue(self.context, bus)
        with _quiet_stdout(), drake_log_level(logging.ERROR):
            # a QP that fails returns zero velocity and logs a WARNING why (Drake's
            # logger), every period it fails
            return np.array(self._out.Eval(self.context))

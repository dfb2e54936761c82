"""Drake's own motion tools as the yardstick of the seed's planner + OCA-IK
(docs/planning.md): the same goal, arm model, obstacles and joint controllers, another
way to make the joint reference.

* `drake-diffik`: Drake's `DifferentialInverseKinematicsSystem` (a least-squares cost on
  the tip's spatial velocity, joint centring in the null space, Drake's joint-velocity
  limit and its `CollisionConstraint` against the obstacles) servoing the tip toward the
  goal pose, its velocity clamped to the seed planner's speeds;
* `drake-trajopt`: a collision-free joint path planned before the run, Drake's
  `InverseKinematics` for the goal configuration and `KinematicTrajectoryOptimization`
  (minimum time and path length, `MinimumDistanceLowerBoundConstraint` at samples along
  the path), followed by the controller, then the same Drake servo to finish and hold.

Both servo with the calibration the OCA-IK uses (`OcaIkParams.calibration`): the goal is
corrected by the filtered offset between the measured and the nominal tip pose, so the
comparison is of the motion layers, not of who knows the true arm.

* `trajopt-guided` (ours, on Drake's planner): the trajectory optimisation's plan
  (`plan_guide`) played by a `TrajectoryGuide` into the OCA-IK, which tracks its tip path
  and follows its joints in the null space, with the IR-sensor tasks and the calibration
  on as with the field (the case study falls back to the field where no plan is found).

`DrakeMotion` is the `LeafSystem`; `CollisionModel`, `solve_goal_configuration`,
`plan_trajectory` and `DiffIkServo` are its numeric parts, callable without a diagram.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (DifferentialInverseKinematicsSystem,
                                                  InverseKinematics,
                                                  MinimumDistanceLowerBoundConstraint)
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.planning import (DofMask, JointLimits, KinematicTrajectoryOptimization,
                              RobotDiagramBuilder, SceneGraphCollisionChecker)
from pydrake.solvers import Solve
from pydrake.systems.framework import BusValue, LeafSystem
from pydrake.trajectories import BsplineTrajectory

from emrm_drake.arm.plant import add_arm
from emrm_drake.runtime.drake_log import drake_log_level
from emrm_drake.mechanics.lie import so3_exp
from emrm_drake.systems.obstacles import add_obstacles_to_plant
from emrm_drake.systems.oca_ik import held_desired_state, pose_error
from emrm_drake.systems.planner import MOTION_PERIOD

PLANNINGS = ("potential-field", "drake-diffik", "drake-trajopt", "trajopt-guided")
# s, the duration a planned trajectory may take (plan_trajectory's duration constraint)
MIN_PLAN_DURATION, MAX_PLAN_DURATION = 0.1, 30.0


@dataclass(frozen=True)
class DrakeMotionParams:
    period: float = MOTION_PERIOD  # s, the servo's rate (the OCA-IK's)
    max_speed: float = 0.04  # m/s, the tip (the seed planner's)
    max_angular_speed: float = 0.4  # rad/s
    gain: float = 0.1  # K_VX: the fraction of the pose error asked for in one period
    safety_distance: float = 0.006  # m, CollisionConstraint (a margin for the model error)
    influence_distance: float = 0.012  # m
    posture_gain: float = 1.0  # 1/s, JointCenteringCost toward the start posture
    offset_time: float = 0.05  # s, the calibration filter (the OCA-IK's)
    max_acceleration: float = 8.0  # per joint, as the OCA-IK's
    trajectory_clearance: float = 0.008  # m, along the planned path (nominal arm)
    trajectory_samples: int = 25
    speed_fraction: float = 0.5  # of each joint's velocity limit, along the planned path
    # `trajopt-guided` plans at trajectory_clearance and at guide_clearance (SNOPT stops
    # at local optima of the duration, and the two differ, at times by several times),
    # each at guide_speed_fraction (the OCA-IK, not the controller, follows it) or, where
    # SNOPT fails there, at speed_fraction, and keeps the plan that ends first once
    # slowed to the tip speeds below
    guide_clearance: float = 0.005  # m
    guide_speed_fraction: float = 0.8
    guide_hold: float = 1.0  # s: a plan must end this long before the run does
    # the guide plays a plan no faster than the tip moves this fast (m/s) and turns this
    # fast (rad/s): a plan at the joints' speed limits can carry the tool into an obstacle
    # faster than the OCA-IK's obstacle tasks answer; 2.5 times the field's speed limits
    guide_tip_speed: float = 0.1
    guide_angular_speed: float = 1.0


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


class CollisionModel:
    """The nominal arm and the obstacles in a `RobotDiagram`, with Drake's
    `SceneGraphCollisionChecker`: what Drake's planners know of the world."""

    def __init__(self, spec, obstacles):
        builder = RobotDiagramBuilder(time_step=0.0)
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


def solve_goal_configuration(model: CollisionModel, goal: RigidTransform, q_seed,
                             clearance: float, position_tolerance: float = 5e-4,
                             angle_tolerance: float = 0.02, starts: int = 12, seed: int = 0):
    """(q, success): Drake's InverseKinematics for the goal pose within the tolerances,
    `clearance` from every obstacle, closest to `q_seed`. SNOPT from `q_seed` first, then
    from up to `starts` random configurations (a straight, singular start is a poor one);
    the first success, or the last attempt."""
    rng = np.random.default_rng(seed)
    lo, hi = model.plant.GetPositionLowerLimits(), model.plant.GetPositionUpperLimits()
    q, ok = _goal_ik(model, goal, q_seed, np.asarray(q_seed, float) + 0.01, clearance,
                     position_tolerance, angle_tolerance)
    for _ in range(starts if not ok else 0):
        guess = lo + (hi - lo) * rng.uniform(0.25, 0.75, model.n)
        q, ok = _goal_ik(model, goal, q_seed, guess, clearance, position_tolerance,
                         angle_tolerance)
        if ok:
            break
    return q, ok


def _goal_ik(model, goal, q_seed, guess, clearance, position_tolerance, angle_tolerance):
    ik = InverseKinematics(model.plant, model.plant_context)
    p = goal.translation()
    ik.AddPositionConstraint(model.tip, np.zeros(3), model.plant.world_frame(),
                             p - position_tolerance, p + position_tolerance)
    ik.AddOrientationConstraint(model.plant.world_frame(), goal.rotation(), model.tip,
                                RotationMatrix(), angle_tolerance)
    ik.AddMinimumDistanceLowerBoundConstraint(clearance, 5 * clearance)
    prog = ik.get_mutable_prog()
    q = ik.q()
    prog.AddQuadraticErrorCost(np.eye(model.n), np.asarray(q_seed, float), q)
    prog.SetInitialGuess(q, guess)
    result = Solve(prog)
    return result.GetSolution(q), bool(result.is_success())


def plan_trajectory(model: CollisionModel, q0, q_goal, params: DrakeMotionParams,
                    velocity_limits, control_points: int = 10):
    """(trajectory, success): KinematicTrajectoryOptimization from q0 to q_goal at rest,
    minimum duration and path length, within the joint limits, `speed_fraction` of the
    velocity limits and the acceleration bound, and `trajectory_clearance` from every
    obstacle at `trajectory_samples` points along the path (solved once without the
    distance constraints, then again from that path with them, as Drake's examples do)."""
    n = model.n
    q0, q_goal = np.asarray(q0, float), np.asarray(q_goal, float)
    trajopt = KinematicTrajectoryOptimization(n, control_points)
    prog = trajopt.get_mutable_prog()
    trajopt.AddDurationCost(1.0)
    trajopt.AddPathLengthCost(1.0)
    trajopt.AddPositionBounds(model.plant.GetPositionLowerLimits(),
                              model.plant.GetPositionUpperLimits())
    v = params.speed_fraction * np.asarray(velocity_limits, float)
    trajopt.AddVelocityBounds(-v, v)
    a = np.full(n, params.max_acceleration)
    trajopt.AddAccelerationBounds(-a, a)
    trajopt.AddDurationConstraint(MIN_PLAN_DURATION, MAX_PLAN_DURATION)
    trajopt.AddPathPositionConstraint(q0, q0, 0.0)
    trajopt.AddPathPositionConstraint(q_goal, q_goal, 1.0)
    zero = np.zeros(n)
    trajopt.AddPathVelocityConstraint(zero, zero, 0.0)
    trajopt.AddPathVelocityConstraint(zero, zero, 1.0)
    guess = np.linspace(q0, q_goal, control_points).T
    trajopt.SetInitialGuess(BsplineTrajectory(trajopt.basis(),
                                              [guess[:, i:i + 1] for i in range(control_points)]))
    first = Solve(prog)
    if first.is_success():
        trajopt.SetInitialGuess(trajopt.ReconstructTrajectory(first))
    distance = MinimumDistanceLowerBoundConstraint(model.plant, params.trajectory_clearance,
                                                   model.plant_context, None,
                                                   5 * params.trajectory_clearance)
    for s in np.linspace(0.0, 1.0, params.trajectory_samples):
        trajopt.AddPathPositionConstraint(distance, s)
    result = Solve(prog)
    return trajopt.ReconstructTrajectory(result), bool(result.is_success())


class DiffIkServo:
    """Drake's DifferentialInverseKinematicsSystem as a function: the joint velocity that
    moves the tip toward a pose (its own context, evaluated on demand)."""

    def __init__(self, model: CollisionModel, params: DrakeMotionParams):
        D = DifferentialInverseKinematicsSystem
        recipe = D.Recipe()
        least_squares = D.LeastSquaresCost.Config()
        least_squares.cartesian_qp_weight = 100.0  # the null-space posture term is secondary
        recipe.AddIngredient(D.LeastSquaresCost(least_squares))
        centering = D.JointCenteringCost.Config()
        centering.posture_gain = params.posture_gain
        recipe.AddIngredient(D.JointCenteringCost(centering))
        collision = D.CollisionConstraint.Config()
        collision.safety_distance = params.safety_distance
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


def _offset_pose(X: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The pose X moved by the calibration offset [rotation vector; translation]."""
    out = X.copy()
    out[:3, :3] = so3_exp(offset[:3]) @ X[:3, :3]
    out[:3, 3] = X[:3, 3] + offset[3:]
    return out


class DrakeMotion(LeafSystem):
    """The joint reference from Drake's tools (module doc). Inputs `end_effector_pose`
    (measured RigidTransform) and `estimated_state`; outputs like the OCA-IK's:
    `desired_state`, `desired_acceleration`, the state port `desired_sample` ([q_d; v_d;
    t_k], for the C++ first-order hold), `desired_position` (where the reference puts the tip, after
    calibration), `clearance` (the nominal arm's smallest distance at q_d, one number) and
    `active_tasks` (1 while Drake's collision constraint sees an obstacle, else 0).

    With `trajectory` the reference follows it (shifted by its start time) until it
    ends, then the servo finishes and holds; without it, the servo runs from the start."""

    def __init__(self, model: CollisionModel, goal: RigidTransform, q0, velocity_limits,
                 params: DrakeMotionParams | None = None, trajectory=None,
                 planning_time: float = 0.0):
        super().__init__()
        self.params = p = params or DrakeMotionParams()
        self.model = model
        self.n = n = model.n
        self.goal = goal.GetAsMatrix4()
        self.posture = np.asarray(q0, float).copy()
        self.servo = DiffIkServo(model, p)
        self.trajectory = trajectory
        self.planning_time = float(planning_time)
        self.lower = model.plant.GetPositionLowerLimits()
        self.upper = model.plant.GetPositionUpperLimits()
        self._pose = self.DeclareAbstractInputPort("end_effector_pose", Value(RigidTransform()))
        self._state = self.DeclareVectorInputPort("estimated_state", 2 * n)
        # `sample` is [q_d; v_d; t_k], the OCA-IK's layout (`oca_ik.held_desired_state`)
        sizes = {"sample": 2 * n + 1, "a_d": n, "offset": 6, "desired_position": 3,
                 "clearance": 1, "active_tasks": 1}
        self._group = {k: self.DeclareDiscreteState(v) for k, v in sizes.items()}
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(p.period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._group["sample"]),
                                   self.time_ticket()})
        self.DeclareStateOutputPort("desired_acceleration", self._group["a_d"])
        self.DeclareStateOutputPort("desired_sample", self._group["sample"])
        for name in ("desired_position", "clearance", "active_tasks"):
            self.DeclareStateOutputPort(name, self._group[name])

    def _v(self, context, name):
        if name in ("q_d", "v_d"):
            sample = context.get_discrete_state(self._group["sample"]).value()
            return sample[:self.n] if name == "q_d" else sample[self.n:2 * self.n]
        return context.get_discrete_state(self._group[name]).value()

    def _set(self, discrete_state, q_d, v_d, t_k, **values):
        values["sample"] = np.concatenate([q_d, v_d, [t_k]])
        for name, value in values.items():
            discrete_state.get_mutable_vector(self._group[name]).SetFromVector(
                np.atleast_1d(np.asarray(value, float)))

    def _measured_offset(self, X_m, q_d) -> np.ndarray:
        return pose_error(X_m, self.model.tip_pose(q_d))

    def _initialize(self, context, discrete_state):
        q = np.clip(self._state.Eval(context)[:self.n], self.lower, self.upper)
        X_m = self._pose.Eval(context).GetAsMatrix4()
        self._set(discrete_state, q_d=q, v_d=np.zeros(self.n), a_d=np.zeros(self.n),
                  t_k=context.get_time(), offset=self._measured_offset(X_m, q),
                  desired_position=X_m[:3, 3], clearance=self.model.clearance(q),
                  active_tasks=0.0)

    def _update(self, context, discrete_state):
        p, h = self.params, self.params.period
        t = context.get_time()
        q_d, v_prev = self._v(context, "q_d").copy(), self._v(context, "v_d").copy()
        X_m = self._pose.Eval(context).GetAsMatrix4()
        alpha = h / (p.offset_time + h) if p.offset_time > 0 else 1.0
        offset = self._v(context, "offset") + alpha * (self._measured_offset(X_m, q_d)
                                                       - self._v(context, "offset"))
        traj = self.trajectory
        if traj is not None and t + h <= traj.end_time():
            q_next = traj.value(t + h).ravel()
            v = (q_next - q_d) / h
        else:
            # the pose the nominal arm must reach for the true tip to be at the goal
            X_target = self.goal.copy()
            X_target[:3, :3] = so3_exp(-offset[:3]) @ self.goal[:3, :3]
            X_target[:3, 3] = self.goal[:3, 3] - offset[3:]
            v = self.servo.velocity(q_d, RigidTransform(X_target), self.posture)
            dv = np.clip(v - v_prev, -p.max_acceleration * h, p.max_acceleration * h)
            v = v_prev + dv
            q_next = np.clip(q_d + v * h, self.lower, self.upper)
            v = (q_next - q_d) / h
        X_ref = _offset_pose(self.model.tip_pose(q_next), offset)
        clearance = self.model.clearance(q_next)
        self._set(discrete_state, q_d=q_next, v_d=v, a_d=(v - v_prev) / h, t_k=t,
                  offset=offset, desired_position=X_ref[:3, 3], clearance=clearance,
                  active_tasks=float(clearance < p.influence_distance))

    def _calc_desired_state(self, context, output):
        output.SetFromVector(held_desired_state(
            context.get_discrete_state(self._group["sample"]).value(), context.get_time(),
            self.params.period))


def make_drake_motion(planning: str, spec, obstacles, goal: RigidTransform, q0,
                      velocity_limits, params: DrakeMotionParams | None = None):
    """The `DrakeMotion` system of `planning` ("drake-diffik" or "drake-trajopt"), and
    what planning it cost: {"planning_time_s", "planning_success", "planned_duration_s"}."""
    if planning not in ("drake-diffik", "drake-trajopt"):
        raise ValueError(f"planning must be drake-diffik or drake-trajopt (got {planning!r})")
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    model = CollisionModel(spec, obstacles)
    trajectory, success = None, True
    if planning == "drake-trajopt":
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, p.trajectory_clearance)
        trajectory, ok_traj = plan_trajectory(model, q0, q_goal, p, velocity_limits)
        success = ok_ik and ok_traj
    elapsed = time.perf_counter() - start
    system = DrakeMotion(model, goal, q0, velocity_limits, p, trajectory, elapsed)
    return system, {"planning_time_s": elapsed, "planning_success": bool(success),
                    "planned_duration_s": (float(trajectory.end_time()) if trajectory is not None
                                           else None)}


class TrajectoryGuide(LeafSystem):
    """Drake's planned joint path as the OCA-IK's reference (`planning: trajopt-guided`):
    the planner's ports (`desired_pose`, `desired_spatial_velocity` [omega; v],
    `desired_position`, `status` [0, distance to the goal]) from the nominal arm's tip
    along the path, and `posture` [q; v] of the path, which the OCA-IK's damping follows
    in its null space so the links take the way the plan found around the obstacles.
    Sampled once at construction (period h, the value for t + h at t), the path played
    `time_scale` (>= 1) times slower than planned; past its end: the goal itself (the
    path ends within the goal IK's 0.5 mm and 0.02 rad of it), at rest, posture the path's
    last point."""

    def __init__(self, model: CollisionModel, trajectory, goal: RigidTransform, period: float,
                 time_scale: float = 1.0):
        super().__init__()
        if not (np.isfinite(time_scale) and time_scale >= 1.0):
            raise ValueError(f"time_scale must be >= 1 (got {time_scale!r})")
        self.period = h = float(period)
        n, k = model.n, float(time_scale)
        start, end = trajectory.start_time(), trajectory.end_time()
        steps = int(np.ceil(k * (end - start) / h)) + 1
        times = np.minimum(start + np.arange(steps + 1) * h / k, end)  # plan time
        dq = trajectory.MakeDerivative()
        q = np.array([trajectory.value(t).ravel() for t in times])
        v = np.array([dq.value(t).ravel() for t in times]) / k
        v[-1] = 0.0
        poses, twists = [], []
        for qk, vk in zip(q, v):
            X, J = model.tip_pose_and_jacobian(qk)
            poses.append(X)
            twists.append(J @ vk)
        poses[-1], twists[-1] = goal, np.zeros(6)
        self._poses, self._twists, self._posture = poses, np.array(twists), np.hstack([q, v])
        self._goal = np.asarray(goal.translation(), float)
        self.DeclareAbstractOutputPort("desired_pose", lambda: Value(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("desired_spatial_velocity", 6,
                                     lambda c, o: o.SetFromVector(self._twists[self._k(c)]),
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("posture", 2 * n,
                                     lambda c, o: o.SetFromVector(self._posture[self._k(c)]),
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort(
            "desired_position", 3,
            lambda c, o: o.SetFromVector(self._poses[self._k(c)].translation()),
            prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("status", 2, self._calc_status,
                                     prerequisites_of_calc={self.time_ticket()})

    def _k(self, context) -> int:
        return min(int(round(context.get_time() / self.period)) + 1, len(self._poses) - 1)

    def _calc_pose(self, context, output):
        output.set_value(self._poses[self._k(context)])

    def _calc_status(self, context, output):
        p = self._poses[self._k(context)].translation()
        output.SetFromVector([0.0, float(np.linalg.norm(self._goal - p))])


def tip_time_scale(model: CollisionModel, trajectory, max_speed: float,
                   max_angular_speed: float, samples: int = 200) -> float:
    """How many times slower to play `trajectory` so that the nominal tip moves no faster
    than max_speed and turns no faster than max_angular_speed (at least 1)."""
    dq = trajectory.MakeDerivative()
    peak = 1.0
    for t in np.linspace(trajectory.start_time(), trajectory.end_time(), samples):
        V = model.tip_pose_and_jacobian(trajectory.value(t).ravel())[1] @ dq.value(t).ravel()
        peak = max(peak, np.linalg.norm(V[3:]) / max_speed,
                   np.linalg.norm(V[:3]) / max_angular_speed)
    return float(peak)




def guide_can_plan(duration: float, params: DrakeMotionParams | None = None) -> bool:
    """Whether a plan could end `guide_hold` before a run of `duration` s ends."""
    return duration - (params or DrakeMotionParams()).guide_hold >= MIN_PLAN_DURATION


def plan_guide(spec, obstacles, goal: RigidTransform, q0, velocity_limits, period: float,
               duration: float = np.inf, params: DrakeMotionParams | None = None):
    """(TrajectoryGuide or None, info): Drake's goal IK and trajectory optimisation as in
    `drake-trajopt`, at two clearances and up to two speed fractions, each plan slowed to
    the guide's tip speeds (`DrakeMotionParams`, `tip_time_scale`); the plan that ends
    first, if it ends `guide_hold` before the run's `duration`. None when none does, and
    without planning when no plan could (the caller falls back to the field)."""
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    deadline = duration - p.guide_hold
    if not guide_can_plan(duration, p):
        return None, {"planning_time_s": 0.0, "planning_success": False,
                      "planned_duration_s": None}
    model = CollisionModel(spec, obstacles)
    best, best_end = None, np.inf
    for clearance in (p.trajectory_clearance, p.guide_clearance):
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, clearance)
        if not ok_ik:
            continue
        for fraction in (p.guide_speed_fraction, p.speed_fraction):
            trajectory, ok = plan_trajectory(
                model, q0, q_goal, dataclasses.replace(p, trajectory_clearance=clearance,
                                                       speed_fraction=fraction),
                velocity_limits)
            if ok:
                break
        if not ok:
            continue
        scale = tip_time_scale(model, trajectory, p.guide_tip_speed, p.guide_angular_speed)
        end = scale * trajectory.end_time()
        if end < best_end:
            best, best_end = (trajectory, scale), end
    used = best is not None and best_end <= deadline
    guide = TrajectoryGuide(model, best[0], goal, period, best[1]) if used else None
    elapsed = time.perf_counter() - start
    return guide, {"planning_time_s": elapsed, "planning_success": bool(used),
                   "planned_duration_s": float(best_end) if best is not None else None}

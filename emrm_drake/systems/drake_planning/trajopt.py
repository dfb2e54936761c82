"""Planning before the run: Drake's `InverseKinematics` for a collision-free goal
configuration (`solve_goal_configuration`) and `KinematicTrajectoryOptimization` for the
joint path to it (`plan_trajectory`).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (InverseKinematics,
                                                  MinimumDistanceLowerBoundConstraint)
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import SnoptSolver, SolverOptions, Solve
from pydrake.trajectories import BsplineTrajectory

from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.params import (MAX_PLAN_DURATION, MIN_PLAN_DURATION,
                                                     DrakeMotionParams, start_margin)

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
                    velocity_limits):
    """(trajectory, success): KinematicTrajectoryOptimization from q0 to q_goal at rest,
    minimum duration and path length, within the joint limits, `speed_fraction` of the
    velocity limits and the acceleration bound. Solved first without the distance
    constraints from the straight joint-space guess (as Drake's examples do), then from
    that path with `trajectory_clearance` from every obstacle at `trajectory_samples`
    points past the start (the start is given, and a margin it does not keep is lowered
    to its clearance, `start_margin`); with each count of `control_points` in turn until
    one solves, SNOPT capped at `major_iterations`. The last attempt when none does."""
    bound = start_margin(params.trajectory_clearance, model.clearance(q0))
    options = SolverOptions()
    options.SetOption(SnoptSolver().solver_id(), "Major iterations limit",
                      int(params.major_iterations))
    for k in params.control_points:
        trajectory, ok = _solve_trajectory(model, np.asarray(q0, float),
                                           np.asarray(q_goal, float), params, velocity_limits,
                                           int(k), bound, options)
        if ok:
            break
    return trajectory, ok


def _solve_trajectory(model, q0, q_goal, params, velocity_limits, k, bound, options):
    n = model.n
    trajopt = KinematicTrajectoryOptimization(n, k)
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
    guess = np.linspace(q0, q_goal, k).T
    trajopt.SetInitialGuess(BsplineTrajectory(trajopt.basis(),
                                              [guess[:, i:i + 1] for i in range(k)]))
    first = Solve(prog, solver_options=options)
    if first.is_success():
        trajopt.SetInitialGuess(trajopt.ReconstructTrajectory(first))
    distance = MinimumDistanceLowerBoundConstraint(model.plant, bound, model.plant_context,
                                                   None, 5 * bound)
    for s in np.linspace(0.0, 1.0, params.trajectory_samples)[1:]:
        trajopt.AddPathPositionConstraint(distance, s)
    result = Solve(prog, solver_options=options)
    return trajopt.ReconstructTrajectory(result), bool(result.is_success())

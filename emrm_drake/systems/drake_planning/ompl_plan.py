"""`ompl-guided`: a joint path from OMPL's RRT-Connect on Drake's collision checker, played
by a `TrajectoryGuide` into the OCA-IK as `trajopt-guided` plays the optimiser's
(`plan_ompl_guide`). A sampling planner finds a way around obstacles where the
optimiser, started on the straight line, stops at a local optimum; its path is kept
straight between waypoints, so what was checked is what is played.

`plan_ompl_path` plans and shortens the path, `rest_to_rest_trajectory` times it within
the joints' speed and acceleration limits. OMPL is an optional dependency (the `ompl`
extra), imported only when a plan is asked for.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JointIndex
from pydrake.trajectories import PathParameterizedTrajectory, PiecewisePolynomial

from emrm_drake.arm.spec import LINK_WIDTH
from emrm_drake.systems.drake_planning.collision import CollisionModel
from emrm_drake.systems.drake_planning.guide import (TrajectoryGuide, guide_can_plan,
                                                     tip_time_scale)
from emrm_drake.systems.drake_planning.params import (MIN_PLAN_DURATION, DrakeMotionParams,
                                                     start_margin)
from emrm_drake.systems.drake_planning.trajopt import solve_goal_configuration

OMPL_MISSING = "planning: ompl-guided needs the ompl package: pip install 'emrm-drake[ompl]'"
# m: the most any point of the arm may move between two checked states of an edge (a
# bound: between them the arm keeps the margin less half of it from an obstacle, less all
# of it from itself) ...
EDGE_STEP = 0.002
# ... and along the final path's re-check, four times denser
RECHECK_STEP = EDGE_STEP / 4
SIMPLIFY_ROUNDS = 5  # shortening rounds at most (`_shorten`)
SHORTCUT_TRIES = 40  # a round: OMPL's default, as many as the path has states, is a few


class OmplMissing(RuntimeError):
    """`ompl-guided` asked for without the ompl package; the message is one line (the case
    study makes it a ScenarioError, which the CLI prints)."""


def import_ompl():
    """OMPL's (base, geometric, util) modules, or `OmplMissing` naming the package."""
    try:
        from ompl import base, geometric, util
    except ImportError:
        raise OmplMissing(OMPL_MISSING) from None
    return base, geometric, util


def displacement_weights(model: CollisionModel) -> np.ndarray:
    """Per joint, how far (m) any point of the arm can move per unit of that joint: 1 for a
    prismatic joint (m/m); for a revolute one (m/rad) its distance to the tip along the
    straight arm with every slider out, plus a link's width: no point the joint moves is
    farther from its axis, however the arm bends. The weighted sum of a joint step bounds
    the step of every point, so edges are checked at a Cartesian resolution whatever the
    joint mix, finer near the base than at the tip."""
    plant, context, world = model.plant, model.plant_context, model.plant.world_frame()
    joints = [plant.get_joint(JointIndex(i)) for i in range(plant.num_joints())]
    joints = [j for j in joints if j.num_positions() == 1]
    prismatic = {j.position_start() for j in joints if j.type_name() == "prismatic"}
    straight = np.zeros(model.n)
    for i in prismatic:
        straight[i] = plant.GetPositionUpperLimits()[i]
    plant.SetPositions(context, straight)
    tip = plant.CalcPointsPositions(context, model.tip, np.zeros(3), world).ravel()
    weights = np.ones(model.n)
    for j in joints:
        if j.position_start() not in prismatic:
            axis = j.frame_on_child().CalcPoseInWorld(context).translation()
            weights[j.position_start()] = np.linalg.norm(tip - axis) + LINK_WIDTH
    return weights


class ClearanceValidity:
    """Whether a configuration keeps `clearance` (m) from every obstacle and from the arm
    itself on Drake's `SceneGraphCollisionChecker` (the nominal arm), and whether a
    straight joint segment does at every `step` (m, `displacement_weights`) along it."""

    def __init__(self, model: CollisionModel, clearance: float):
        self.checker = model.checker
        self.clearance = float(clearance)
        self.influence = self.clearance + 0.005  # pairs beyond this are clear anyway
        self.weights = displacement_weights(model)

    def __call__(self, q) -> bool:
        d = self.checker.CalcRobotClearance(np.asarray(q, float), self.influence).distances()
        return not len(d) or float(d.min()) >= self.clearance

    def samples(self, qa, qb, step: float) -> np.ndarray:
        """The configurations checked along qa -> qb: qb and every `step` of motion before it
        (qa, the previous end, not again), coarse ones first so a blocked edge fails early."""
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        k = max(1, int(np.ceil(self.weights @ np.abs(qb - qa) / step)))
        s = np.arange(1, k + 1) / k
        coarse = np.arange(k - 1, -1, -8)  # qb, then every 8th back toward qa
        order = np.concatenate([coarse, np.setdiff1d(np.arange(k), coarse)])
        return qa + np.outer(s[order], qb - qa)

    def segment(self, qa, qb, step: float = EDGE_STEP) -> bool:
        return all(self(q) for q in self.samples(qa, qb, step))


def _shorten(simplifier, path) -> None:
    """OMPL's shortening, deterministic (a number of tries, not a time): vertex reduction
    and shortcuts between points anywhere along the path, `SHORTCUT_TRIES` a round, until a
    round shortens nothing. Every knot is a stop in `rest_to_rest_trajectory`, so the
    fewer the better."""
    for _ in range(SIMPLIFY_ROUNDS):
        fewer = simplifier.reduceVertices(path, 0, 0, 1.0)
        shorter = simplifier.partialShortcutPath(path, SHORTCUT_TRIES, SHORTCUT_TRIES // 4, 1.0)
        if not (fewer or shorter):
            break
    simplifier.reduceVertices(path, 0, 0, 1.0)


def _array(state, n: int) -> np.ndarray:
    return np.array([state[i] for i in range(n)])


def plan_ompl_path(model: CollisionModel, q0, q_goal, clearance: float, time_budget_s: float,
                   seed: int = 0):
    """(waypoints (k, n) or None, info): OMPL's RRT-Connect from q0 to q_goal in joint space
    within the plant's position limits, a state valid when it keeps `clearance` (m; lowered
    to the start's clearance where the start is closer, `start_margin`) on Drake's
    checker and an edge when it does at every `EDGE_STEP` of motion; solved for at
    most `time_budget_s` s, then shortened (OMPL's vertex reduction and shortcuts, a fixed
    number of tries) and every segment re-checked at `RECHECK_STEP`. The straight segments
    between the waypoints are the path. Deterministic for a given `seed` (OMPL's seed
    generator is reset on every call; it logs an error when reset after a first plan, and
    resets all the same, so its own lines are silenced while planning). info: "status"
    (OMPL's, or why the path was refused), "solve_time_s", "waypoints"."""
    ob, og, ou = import_ompl()
    plant, n = model.plant, model.n
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("plan_ompl_path needs finite position limits on every joint")
    # SNOPT may leave the goal IK a hair outside a limit, which OMPL's bounds refuse
    q0, q_goal = np.clip(q0, lo, hi), np.clip(q_goal, lo, hi)
    valid = ClearanceValidity(model, start_margin(clearance, model.clearance(q0)))
    info = {"status": None, "solve_time_s": 0.0, "waypoints": 0}

    class StraightEdges(ob.MotionValidator):
        """OMPL's edge check: the straight joint segment, at EDGE_STEP."""

        def checkMotion(self, s1, s2):
            return valid.segment(_array(s1, n), _array(s2, n))

    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % (2 ** 32 - 1) + 1)  # OMPL's seeds: 32 bits, not 0
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for i in range(n):
            bounds.setLow(i, float(lo[i]))
            bounds.setHigh(i, float(hi[i]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(lambda s: valid(_array(s, n)))
        edges = StraightEdges(si)
        si.setMotionValidator(edges)
        si.setup()
        start, goal = si.allocState(), si.allocState()
        for i in range(n):
            start[i], goal[i] = float(q0[i]), float(q_goal[i])
        setup = og.SimpleSetup(si)
        setup.setStartAndGoalStates(start, goal)
        setup.setPlanner(og.RRTConnect(si))
        t = time.perf_counter()
        status = setup.solve(float(time_budget_s))
        info["solve_time_s"] = time.perf_counter() - t
        info["status"] = status.asString()
        if not setup.haveExactSolutionPath():
            return None, info
        path = setup.getSolutionPath()
        _shorten(og.PathSimplifier(si), path)
        waypoints = np.array([_array(s, n) for s in path.getStates()])
    finally:
        ou.setLogLevel(level)
    waypoints[0], waypoints[-1] = q0, q_goal
    keep = np.concatenate([[True], np.abs(np.diff(waypoints, axis=0)).max(axis=1) > 0])
    waypoints = waypoints[keep]
    info["waypoints"] = len(waypoints)
    if not (valid(waypoints[0]) and all(valid.segment(a, b, RECHECK_STEP)
                                        for a, b in zip(waypoints[:-1], waypoints[1:]))):
        info["status"] = "the path failed its dense re-check"
        return None, info
    return waypoints, info


def rest_to_rest_trajectory(waypoints, velocity_limits, fraction: float,
                            max_acceleration: float) -> PiecewisePolynomial:
    """The waypoints timed rest to rest: along each straight segment a cubic Hermite with
    zero velocity at both knots, q = q_i + dq (3 s^2 - 2 s^3), which stays exactly on the
    segment (a path checked straight is played straight). Its peak speed is 1.5 times the
    average and its peak acceleration 6 |dq| / T^2, so a segment takes the longer of
    1.5 max_j |dq_j| / (fraction v_j) and sqrt(6 max_j |dq_j| / max_acceleration) s."""
    W = np.asarray(waypoints, float)
    if len(W) < 2:  # already there: hold the one point
        W = np.vstack([W[:1], W[:1]])
    dq = np.abs(np.diff(W, axis=0))
    v = fraction * np.asarray(velocity_limits, float)
    T = np.maximum(1.5 * (dq / v).max(axis=1), np.sqrt(6.0 * dq.max(axis=1) / max_acceleration))
    T = np.where(T > 0, T, MIN_PLAN_DURATION)
    breaks = np.concatenate([[0.0], np.cumsum(T)])
    return PiecewisePolynomial.CubicHermite(breaks, W.T, np.zeros_like(W.T))


SMOOTH_REFINEMENTS = 3  # times the waypoints are doubled before the smooth path is dropped


def smooth_trajectory(model: CollisionModel, waypoints, valid: ClearanceValidity,
                      velocity_limits, fraction: float, max_acceleration: float,
                      tip_speed: float):
    """The waypoints as one smooth path, timed by Drake's TOPP-RA (`Toppra`) within
    `fraction` of the joint speed limits, the acceleration bound and `tip_speed` (m/s) of
    the tip; None when no smooth path keeps the margin. The path is a cubic spline through
    the waypoints at rest at both ends, on their cumulative joint distance, checked at
    every RECHECK_STEP of motion; where it leaves the margin (a spline rounds a corner,
    and may cut it) every segment's midpoint is added, which draws the spline toward the
    checked polyline, up to SMOOTH_REFINEMENTS times. A path with corners cannot be timed
    without stopping at each; a smooth one can pass them."""
    from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra

    W = np.asarray(waypoints, float)
    if len(W) < 2:
        return None
    for _ in range(SMOOTH_REFINEMENTS + 1):
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))])
        breaks = chord / chord[-1]
        zero = np.zeros((W.shape[1], 1))
        path = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(breaks, W.T, zero, zero)
        k = max(2, int(np.ceil(valid.weights @ np.abs(np.diff(W, axis=0)).sum(axis=0)
                               / RECHECK_STEP)))
        if all(valid(path.value(s).ravel()) for s in np.linspace(0.0, 1.0, k + 1)):
            break
        W = np.insert(W, np.arange(1, len(W)), 0.5 * (W[:-1] + W[1:]), axis=0)
    else:
        return None
    grid = Toppra.CalcGridPoints(path, CalcGridPointsOptions())
    toppra = Toppra(path, model.plant, grid)
    v = fraction * np.asarray(velocity_limits, float)
    toppra.AddJointVelocityLimit(-v, v)
    a = np.full(model.n, max_acceleration)
    toppra.AddJointAccelerationLimit(-a, a)
    toppra.AddFrameTranslationalSpeedLimit(model.tip, tip_speed)
    timing = toppra.SolvePathParameterization()
    if timing is None:
        return None
    return PathParameterizedTrajectory(path, timing)


def plan_ompl_guide(spec, obstacles, goal: RigidTransform, q0, velocity_limits, period: float,
                    duration: float = np.inf, params: DrakeMotionParams | None = None,
                    seed: int = 0):
    """(TrajectoryGuide or None, info) as `plan_guide`, the path from OMPL: the goal IK at
    `trajectory_clearance`, RRT-Connect at the same margin (`ompl_time_budget` s), and at
    `guide_clearance` where either fails there; the path smoothed and timed by TOPP-RA
    (`smooth_trajectory`; rest to rest where no smooth path keeps the margin) at
    `guide_speed_fraction` of the joint speed limits, slowed to the guide's tip speeds, and
    used if it ends `guide_hold` before the run's `duration`. info adds "planning_failure":
    None, "no-goal-configuration", "no-plan" or "plan-too-long" (also when the run leaves
    no time for any plan). A missing ompl package is `OmplMissing` whatever the run."""
    import_ompl()
    p = params or DrakeMotionParams()
    start = time.perf_counter()
    if not guide_can_plan(duration, p):
        return None, {"planning_time_s": 0.0, "planning_success": False,
                      "planned_duration_s": None, "planning_failure": "plan-too-long"}
    model = CollisionModel(spec, obstacles)
    waypoints, failure = None, "no-goal-configuration"
    for clearance in (p.trajectory_clearance, p.guide_clearance):
        q_goal, ok_ik = solve_goal_configuration(model, goal, q0, clearance)
        if not ok_ik:
            continue
        waypoints, _ = plan_ompl_path(model, q0, q_goal, clearance, p.ompl_time_budget, seed)
        if waypoints is not None:
            break
        failure = "no-plan"
    guide, end = None, None
    if waypoints is not None:
        valid = ClearanceValidity(model, start_margin(clearance, model.clearance(q0)))
        trajectory = smooth_trajectory(model, waypoints, valid, velocity_limits,
                                       p.guide_speed_fraction, p.max_acceleration,
                                       p.guide_tip_speed)
        if trajectory is None:  # no smooth path keeps the margin: stop at every knot
            trajectory = rest_to_rest_trajectory(waypoints, velocity_limits,
                                                 p.guide_speed_fraction, p.max_acceleration)
        # the tip's peak speed is mid-segment: samples enough to see each segment's
        scale = tip_time_scale(model, trajectory, p.guide_tip_speed, p.guide_angular_speed,
                               samples=max(200, 40 * len(waypoints)))
        end = scale * trajectory.end_time()
        if end <= duration - p.guide_hold:
            guide, failure = TrajectoryGuide(model, trajectory, goal, period, scale), None
        else:
            failure = "plan-too-long"
    return guide, {"planning_time_s": time.perf_counter() - start,
                   "planning_success": guide is not None,
                   "planned_duration_s": float(end) if end is not None else None,
                   "planning_failure": failure}

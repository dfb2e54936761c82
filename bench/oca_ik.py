"""OCA-IK against Drake's DoDifferentialInverseKinematics on the committed scenarios.

    .venv/bin/python bench/oca_ik.py [--duration T] [--out runs/bench/oca_ik]

Each scenario runs for its own duration unless --duration is given.

Kinematic runs (the IK's q is the arm's q: no dynamics, no uncertainty, no disturbance),
each IK driven by the same potential-field planner at the same 100 Hz, with the same
task-space feedback. Three IKs:

- `oca_ik`: ours, eq. 19 with the obstacle tasks (IR sensors, 10 mm);
- `oca_ik_no_obstacles`: ours with the obstacle weight 0 (what the tasks buy);
- `drake_diff_ik`: Drake's DoDifferentialInverseKinematics (the QP of the manipulation
  course: J v = alpha V, joint position/velocity/acceleration limits, no collision term;
  its Python binding offers no linear velocity constraint to add one).

Each runs twice: with the planner knowing the obstacles (the case study), and with a
planner that does not (a straight line through them: only the IR sensors and the IK's
obstacle tasks can keep the arm off). Reported per scenario, planner and IK: success
(tip within the goal surface at the end), minimum true clearance (SceneGraph), collision
steps, final errors and microseconds per step.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (DifferentialInverseKinematicsParameters,
                                                  DoDifferentialInverseKinematics)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from emrm_drake.experiments.case_study import goal_pose  # noqa: E402
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.mechanics.kinematics import forward_kinematics, pose_and_jacobians  # noqa: E402
from emrm_drake.mechanics.lie import so3_log  # noqa: E402
from emrm_drake.experiments.scenario import SCENARIOS_DIR, load_scenario  # noqa: E402
from emrm_drake.experiments.station import make_station  # noqa: E402
from emrm_drake.systems.oca_ik import OcaIk, pose_error  # noqa: E402
from emrm_drake.systems.planner import PotentialField  # noqa: E402
from emrm_drake.systems.sensors import min_obstacle_clearance  # noqa: E402

IKS = ("oca_ik", "oca_ik_no_obstacles", "drake_diff_ik")


def run_ik(scenario, which: str, planner_knows: bool = True):
    """Kinematic run of one IK: the nominal arm's station (no uncertainty, no disturbance)."""
    station = make_station(dataclasses.replace(scenario, uncertainty=0.0, disturbance="none"))
    spec, plant, scene_graph = scenario.spec(), station.plant, station.scene_graph
    ids = station.obstacle_ids
    context = station.diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(context)
    sgc = scene_graph.GetMyContextFromRoot(context)
    ik = OcaIk(spec, station.arm_geometries, scenario.ik, scenario.sensor_range)
    if which == "oca_ik_no_obstacles":
        ik.params.obstacle_weight = 0.0
    P = scenario.ik
    h = P.period
    n = spec.num_dof
    chain = spec.chain()
    params = DifferentialInverseKinematicsParameters(n, n)
    params.set_time_step(h)
    params.set_joint_position_limits((chain.lower_limits, chain.upper_limits))
    params.set_joint_velocity_limits((-chain.velocity_limits, chain.velocity_limits))
    params.set_joint_acceleration_limits((-np.full(n, P.max_acceleration),
                                          np.full(n, P.max_acceleration)))
    tool = float(np.linalg.norm(chain.tip_offset))
    planner_params = scenario.planner
    planner_params.period = h
    core = PotentialField(goal_pose(scenario), scenario.obstacles if planner_knows else [],
                          planner_params, tool, scenario.goal_tolerance)
    q, v = scenario.q0().copy(), np.zeros(n)
    X = forward_kinematics(spec, q)
    state = core.initial_state(RigidTransform(X))
    clearances, step_time, bounds = [], 0.0, None
    steps = int(round(scenario.duration / h))
    for _ in range(steps):
        plant.SetPositions(pc, q)
        query = scene_graph.get_query_output_port().Eval(sgc)
        clearances.append(min_obstacle_clearance(query, ids, 0.05))
        state = core.step(state, RigidTransform(X))
        X_d = RigidTransform(RotationMatrix(state.R_ref), state.p_ref).GetAsMatrix4()
        V_d = np.concatenate([state.omega, state.v])
        start = time.perf_counter()
        if which == "drake_diff_ik":
            _, J, _ = pose_and_jacobians(spec, q)
            e = pose_error(X_d, X)
            V = V_d + np.concatenate([P.orientation_gain * e[:3], P.position_gain * e[3:]])
            result = DoDifferentialInverseKinematics(q, v, V, J, params)
            v_next = (result.joint_velocities if result.joint_velocities is not None
                      else np.zeros(n))
        else:
            out = ik.step(q, v, np.zeros(6), X_d, V_d, q, X, ik.sense(query), bounds)
            v_next, bounds = out["v_d"], out["bounds_active"]  # warm start, as in the diagram
        step_time += time.perf_counter() - start
        v = np.asarray(v_next, float).ravel()
        q = np.clip(q + h * v, chain.lower_limits, chain.upper_limits)
        X = forward_kinematics(spec, q)
    goal = goal_pose(scenario)
    pos_err = float(np.linalg.norm(X[:3, 3] - goal.translation()))
    ang_err = float(np.linalg.norm(so3_log(goal.rotation().matrix() @ X[:3, :3].T)))
    clearances = np.array(clearances)
    return {"success": bool(pos_err <= scenario.goal_tolerance),
            "final_position_error_m": pos_err, "final_orientation_error_rad": ang_err,
            "min_clearance_m": float(clearances.min()),
            "collision_steps": int(np.count_nonzero(clearances <= 0.0)),
            "us_per_step": 1e6 * step_time / steps}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time per run, s (default: each scenario's)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/oca_ik"))
    args = ap.parse_args(argv)
    rows = []
    print(f"{'scenario':<15}{'planner':<9}{'IK':<22}{'success':>8}{'final [mm]':>11}"
          f"{'min clr [mm]':>13}{'coll. steps':>12}{'us/step':>9}")
    for path in sorted(SCENARIOS_DIR.glob("*.yaml")):
        if load_scenario(path).joint_sine is not None:
            continue  # no goal, no planner: nothing for an IK to do
        for knows in (True, False):
            for which in IKS:
                scenario = load_scenario(path, duration=args.duration)  # None: its own
                r = run_ik(scenario, which, knows)
                label = "map" if knows else "blind"
                rows.append({"scenario": scenario.name, "planner": label, "ik": which, **r})
                print(f"{scenario.name:<15}{label:<9}{which:<22}{str(r['success']):>8}"
                      f"{r['final_position_error_m'] * 1e3:>11.2f}"
                      f"{r['min_clearance_m'] * 1e3:>13.2f}{r['collision_steps']:>12d}"
                      f"{r['us_per_step']:>9.0f}")
    write_json(args.out.with_suffix(".json"), {"duration_s": args.duration, "results": rows})
    print(f"wrote {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

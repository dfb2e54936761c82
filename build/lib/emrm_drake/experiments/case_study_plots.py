"""Figures of a case-study run, like the seed's Fig. 22 (path), 23 (position and angle
error) and 24 (joint errors). Millimetres and degrees, labelled, in the figures only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from emrm_drake.runtime.files import save_figure


def _obstacle_outline(ax, ob, k):
    c = np.asarray(ob.position) * 1e3
    if ob.shape == "sphere":
        u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
        r = ob.radius * 1e3
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                          c[2] + r * np.cos(v), color="sienna", linewidth=0.4,
                          label="obstacle" if k == 0 else None)
    else:
        ax.scatter(*c, color="sienna", marker="s", s=40, label="obstacle" if k == 0 else None)


def write_plots(out_dir: str | Path, scenario, arrays: dict) -> list[Path]:
    out_dir = Path(out_dir)
    t = arrays["t"]
    ee = arrays["ee_position"] * 1e3
    ref = arrays["reference_position"] * 1e3
    goal = np.asarray(scenario.goal.position) * 1e3
    written = []

    fig = Figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*ref.T, color="tab:green", label="planned (potential field)")
    ax.plot(*ee.T, color="tab:red", label="end-effector (true arm)")
    ax.scatter(*ee[0], color="k", label="start")
    ax.scatter(*goal, color="tab:green", marker="*", s=120, label="goal")
    for k, ob in enumerate(scenario.obstacles):
        _obstacle_outline(ax, ob, k)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("Generated path (cf. seed Fig. 22)")
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(ref[:, 0], ref[:, 1], color="tab:green", label="planned")
    ax2.plot(ee[:, 0], ee[:, 1], color="tab:red", label="end-effector")
    for ob in scenario.obstacles:
        c = np.asarray(ob.position) * 1e3
        r = (ob.radius if ob.shape != "box" else 0.5 * max(ob.size[:2])) * 1e3
        ax2.add_patch(Circle(c[:2], r, color="sienna", alpha=0.4))
    ax2.scatter(*goal[:2], color="tab:green", marker="*", s=120)
    ax2.set_xlabel("x [mm]")
    ax2.set_ylabel("y [mm]")
    ax2.set_aspect("equal")
    ax2.set_title("Top view (obstacles as their x-y extent)")
    ax2.legend(fontsize=8)
    written.append(save_figure(fig, out_dir / "path.png"))

    fig = Figure(figsize=(8, 6))
    (a, b) = fig.subplots(2, 1, sharex=True)
    a.plot(t, arrays["position_error"] * 1e3, label="end-effector to goal")
    a.plot(t, np.linalg.norm(arrays["ee_position"] - arrays["reference_position"], axis=1) * 1e3,
           label="end-effector to planned reference")
    a.axhline(scenario.goal_tolerance * 1e3, color="k", linestyle="--", linewidth=0.8,
              label=f"goal surface ({scenario.goal_tolerance * 1e3:g} mm)")
    a.set_ylabel("position error [mm]")
    a.legend(fontsize=8)
    a.set_title("Trajectory errors (cf. seed Fig. 23)")
    b.plot(t, np.degrees(arrays["angle_error"]))
    b.set_ylabel("orientation error to goal [deg]")
    b.set_xlabel("time [s]")
    written.append(save_figure(fig, out_dir / "errors.png"))

    from emrm_drake.arm.spec import as_chain

    chain = as_chain(scenario.spec())
    e = arrays["q_d"] - arrays["q"]
    fig = Figure(figsize=(8, 6))
    (a, b) = fig.subplots(2, 1, sharex=True)
    for j, joint in enumerate(chain.joints):
        if joint.kind == "prismatic":
            a.plot(t, e[:, j] * 1e3, label=joint.name)
        else:
            b.plot(t, np.degrees(e[:, j]), label=joint.name)
    a.set_ylabel("prismatic error [mm]")
    b.set_ylabel("revolute error [deg]")
    b.set_xlabel("time [s]")
    a.legend(fontsize=7)
    b.legend(fontsize=7, ncol=2)
    a.set_title(f"Joint errors q_d - q, {scenario.controller} (cf. seed Fig. 24)")
    written.append(save_figure(fig, out_dir / "joint_errors.png"))
    return written

"""Figures of a case-study run, like the seed's Fig. 22 (path), 23 (position and angle
error) and 24 (joint errors). Millimetres and degrees, labelled, in the figures only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from emrm_drake.runtime.files import save_figure


def obstacle_surface(ob, resolution: int = 16) -> np.ndarray:
    """Points (..., 3) in mm on the obstacle's surface (its shape's `surface`), in the
    world frame; for drawing it as its shape."""
    return 1e3 * ob.surface(resolution)


def _draw_obstacles_3d(ax, obstacles):
    for k, ob in enumerate(obstacles):
        P = obstacle_surface(ob)
        ax.plot_wireframe(P[..., 0], P[..., 1], P[..., 2], color="sienna", linewidth=0.35,
                          label="obstacle" if k == 0 else None)


def _equal_axes_3d(ax, points):
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.05
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))


def _projected(ax, obstacles, axes, label):
    """Each obstacle's outline in the plane of `axes` (its surface points' convex hull)."""
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull

    for k, ob in enumerate(obstacles):
        pts = obstacle_surface(ob).reshape(-1, 3)[:, axes]
        hull = ConvexHull(pts)
        ax.add_patch(Polygon(pts[hull.vertices], closed=True, color="sienna", alpha=0.35,
                             label=label if k == 0 else None))


def _goal_starts(arrays: dict) -> list[int]:
    """The rows of the logged `goal` where each goal came in force."""
    index = arrays["goal"][:, 0]
    return [int(np.flatnonzero(index == k)[0]) for k in dict.fromkeys(index.tolist())]


def _goal_rows(arrays: dict) -> np.ndarray:
    """One logged `goal` row ([index, x, y, z, roll, pitch, yaw]) per goal, in order."""
    return arrays["goal"][_goal_starts(arrays)]


def _path_figure(scenario, ee, ref, goals):
    """Fig. 22 in three views: 3-D (equal axes), top (colour: height) and side; `goals`
    one (3,) or several (k, 3), mm, numbered in the order visited."""
    from matplotlib.collections import LineCollection

    goals = np.atleast_2d(goals)
    fig = Figure(figsize=(15, 5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*ref.T, color="tab:green", label="planned (potential field)")
    ax.plot(*ee.T, color="tab:red", label="end-effector (true arm)")
    ax.scatter(*ee[0], color="k", s=30, label="start")
    label = "goal" if len(goals) == 1 else "goals"
    ax.scatter(*goals.T, color="tab:green", marker="*", s=140, label=label)
    _draw_obstacles_3d(ax, scenario.obstacles)
    everything = np.vstack([ee, ref, goals] + [obstacle_surface(o).reshape(-1, 3)
                                                    for o in scenario.obstacles])
    _equal_axes_3d(ax, everything)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("Generated path, equal axes\n(cf. the dissertation's Fig. 22)")

    top = fig.add_subplot(1, 3, 2)
    _projected(top, scenario.obstacles, [0, 1], "obstacle (x-y outline)")
    z_lo, z_hi = everything[:, 2].min(), everything[:, 2].max()
    for path, style, name in ((ref, "-", "planned"), (ee, "-", "end-effector")):
        segments = np.stack([path[:-1, :2], path[1:, :2]], axis=1)
        lines = LineCollection(segments, cmap="viridis", linewidths=2.4 if name == "planned"
                               else 1.2, linestyles=style, label=name)
        lines.set_array(0.5 * (path[:-1, 2] + path[1:, 2]))
        lines.set_clim(z_lo, z_hi)
        top.add_collection(lines)
    fig.colorbar(lines, ax=top, shrink=0.85, label="height z [mm]")
    top.scatter(*ee[0, :2], color="k", s=30, zorder=3)
    top.scatter(*goals[:, :2].T, color="tab:green", marker="*", s=140, zorder=3)
    top.set_aspect("equal")
    top.autoscale_view()
    top.set_xlabel("x [mm]")
    top.set_ylabel("y [mm]")
    top.set_title("Top view: colour is height (thick: planned, thin: end-effector)")

    side = fig.add_subplot(1, 3, 3)
    _projected(side, scenario.obstacles, [0, 2], "obstacle (x-z outline)")
    side.plot(ref[:, 0], ref[:, 2], color="tab:green", label="planned")
    side.plot(ee[:, 0], ee[:, 2], color="tab:red", label="end-effector")
    side.scatter(ee[0, 0], ee[0, 2], color="k", s=30, zorder=3, label="start")
    side.scatter(goals[:, 0], goals[:, 2], color="tab:green", marker="*", s=140, zorder=3,
                 label=label)
    if len(goals) > 1:  # the order of the visits
        for k, g in enumerate(goals):
            top.annotate(str(k + 1), g[:2], textcoords="offset points", xytext=(6, 6),
                         fontsize=8)
            side.annotate(str(k + 1), g[[0, 2]], textcoords="offset points", xytext=(6, 6),
                          fontsize=8)
    side.set_aspect("equal")
    side.autoscale_view()
    side.set_xlabel("x [mm]")
    side.set_ylabel("z [mm]")
    side.set_title("Side view (looking along +y)")
    side.legend(fontsize=7)
    fig.tight_layout()
    return fig


def write_plots(out_dir: str | Path, scenario, arrays: dict) -> list[Path]:
    out_dir = Path(out_dir)
    t = arrays["t"]
    ee = arrays["ee_position"] * 1e3
    written = []
    if "reference_position" in arrays:
        ref = arrays["reference_position"] * 1e3
        goals = _goal_rows(arrays)[:, 1:4] * 1e3
        written.append(save_figure(_path_figure(scenario, ee, ref, goals), out_dir / "path.png"))
        fig = Figure(figsize=(8, 6))
        (a, b) = fig.subplots(2, 1, sharex=True)
        a.plot(t, arrays["position_error"] * 1e3, label="end-effector to the goal in force")
        a.plot(t, np.linalg.norm(arrays["ee_position"] - arrays["reference_position"],
                                 axis=1) * 1e3, label="end-effector to planned reference")
        a.axhline(scenario.goal_tolerance * 1e3, color="k", linestyle="--", linewidth=0.8,
                  label=f"goal surface ({scenario.goal_tolerance * 1e3:g} mm)")
        changes = arrays["t_goal"][_goal_starts(arrays)[1:]]
        for k, tc in enumerate(changes):
            for axis in (a, b):
                axis.axvline(tc, color="tab:purple", linestyle=":", linewidth=1.0,
                             label="new goal" if k == 0 and axis is a else None)
        a.set_ylabel("position error [mm]")
        a.legend(fontsize=8)
        a.set_title("Trajectory errors (cf. the dissertation's Fig. 23)")
        b.plot(t, np.degrees(arrays["angle_error"]))
        b.set_ylabel("orientation error [deg]")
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
    a.set_title(f"Joint errors q_d - q, {scenario.controller} (cf. the dissertation's Fig. 24)")
    written.append(save_figure(fig, out_dir / "joint_errors.png"))
    return written

"""Figures of a case-study run, like the dissertation's Fig. 22 (path), 23 (position and
angle error) and 24 (joint errors). Millimetres and degrees, labelled, in the figures only."""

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


def _outline(ob, axes) -> np.ndarray:
    """The obstacle's outline (mm) in the plane of `axes`: its surface points' convex hull,
    as the hull's vertices in order."""
    from scipy.spatial import ConvexHull

    pts = obstacle_surface(ob).reshape(-1, 3)[:, axes]
    return pts[ConvexHull(pts).vertices]


def _projected(ax, obstacles, axes, label):
    """Each obstacle's outline in the plane of `axes` (its surface points' convex hull)."""
    from matplotlib.patches import Polygon

    for k, ob in enumerate(obstacles):
        ax.add_patch(Polygon(_outline(ob, axes), closed=True, color="sienna", alpha=0.35,
                             zorder=1.5, label=label if k == 0 else None))


PASSES = {"below": "--", "above": ":", "through": "-."}  # the top view's line styles


def passes(path, obstacles) -> list[tuple[int, int, str, int]]:
    """Where the path's top view crosses an obstacle's x-y outline: (first, last sample,
    side, obstacle index) for each stretch, side "below" or "above" the obstacle (the path
    lower or higher than its centre) or "through" it (inside the obstacle). `path` (k, 3)
    in mm, as the figures draw it."""
    from matplotlib.path import Path as Outline

    path = np.asarray(path, float)
    out = []
    for i, ob in enumerate(obstacles):
        inside = Outline(_outline(ob, [0, 1])).contains_points(path[:, :2])
        if not inside.any():
            continue
        side = np.where(path[:, 2] < 1e3 * float(ob.position[2]), "below", "above")
        side = np.where(ob.distance(path * 1e-3)[0] < 0, "through", side)
        label = np.where(inside, side, "")
        change = np.flatnonzero(label[1:] != label[:-1]) + 1
        for a, b in zip(np.r_[0, change], np.r_[change, len(path)]):
            if label[a]:
                out.append((int(a), int(b - 1), str(label[a]), i))
    return out


def _draw_top_path(ax, path, width, norm, cmap, obstacles) -> list[dict]:
    """`path` (mm) in the top view coloured by height, solid, except where it crosses an
    obstacle's outline: there in the style of PASSES, below the obstacle's patch when it
    passes below it. Returns those stretches: {"points" (mm), "side", "obstacle" (index),
    "clearance" (mm, vertical, between the path and the obstacle; 0 through it)}."""
    from matplotlib.collections import LineCollection

    stretches = passes(path, obstacles)
    hidden = np.zeros(len(path) - 1, bool)  # segment j joins samples j and j + 1
    for a, b, _, _ in stretches:
        hidden[max(a - 1, 0):b + 1] = True
    segments = np.stack([path[:-1, :2], path[1:, :2]], axis=1)
    heights = 0.5 * (path[:-1, 2] + path[1:, 2])
    lines = LineCollection(segments[~hidden], cmap=cmap, norm=norm, linewidths=width,
                           zorder=2)
    lines.set_array(heights[~hidden])
    ax.add_collection(lines)
    out = []
    for a, b, side, i in stretches:
        z_ob = obstacle_surface(obstacles[i])[..., 2]
        z = path[a:b + 1, 2]
        gap = {"below": z_ob.min() - z.max(), "above": z.min() - z_ob.max(),
               "through": 0.0}[side]
        stretch = path[max(a - 1, 0):min(b + 1, len(path) - 1) + 1]  # joined to the rest
        ax.plot(stretch[:, 0], stretch[:, 1], PASSES[side], linewidth=width,
                color=cmap(norm(float(np.mean(stretch[:, 2])))),
                zorder=1.0 if side == "below" else 2.5)
        out.append({"points": stretch, "side": side, "obstacle": i,
                    "clearance": max(float(gap), 0.0)})
    return out


def _annotate_passes(ax, stretches: dict[str, list[dict]]) -> None:
    """One note per obstacle and side beside the first such stretch ("planned and
    end-effector pass below"), on the left of the path's direction there."""
    seen: dict[tuple, list[str]] = {}
    where = {}
    for name, found in stretches.items():
        for st in found:
            key = (st["obstacle"], st["side"])
            seen.setdefault(key, [])
            if name not in seen[key]:
                seen[key].append(name)
            where.setdefault(key, st["points"])
    for (_, side), names in seen.items():
        pts = where[(_, side)]
        mid, direction = pts[len(pts) // 2], pts[-1, :2] - pts[0, :2]
        normal = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction),
                                                              1e-12)
        verb = "passes" if len(names) == 1 else "pass"
        ax.annotate(f"{' and '.join(names)}\n{verb} {side}", mid[:2],
                    textcoords="offset points", xytext=tuple(10 * normal), fontsize=7,
                    ha="right" if normal[0] < 0 else "left",
                    va="bottom" if normal[1] > 0 else "top",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8),
                    zorder=3)


def nominal_start(scenario) -> np.ndarray:
    """The tip (mm) of the scenario's nominal arm (the controllers' model) at its start
    joints q0: where the start would be without the model uncertainty."""
    from emrm_drake.mechanics.kinematics import forward_kinematics

    return 1e3 * forward_kinematics(scenario.spec(), scenario.q0())[:3, 3]


def start_label(start, nominal=None, uncertainty=None) -> str:
    """The start marker's legend: the plotted start is the true arm's tip (the perturbed
    arm the simulation runs), which is not the nominal arm's."""
    if nominal is None:
        return "start"
    how = (f"lengths \u00b1{uncertainty * 100:g} %" if uncertainty else "perturbed")
    return (f"start, true arm ({how}): z = {start[2]:.0f} mm;\n"
            f"nominal arm: z = {nominal[2]:.0f} mm")


def _goal_starts(arrays: dict) -> list[int]:
    """The rows of the logged `goal` where each goal came in force."""
    index = arrays["goal"][:, 0]
    return [int(np.flatnonzero(index == k)[0]) for k in dict.fromkeys(index.tolist())]


def _goal_rows(arrays: dict) -> np.ndarray:
    """One logged `goal` row ([index, x, y, z, roll, pitch, yaw]) per goal, in order."""
    return arrays["goal"][_goal_starts(arrays)]


def _legend_below(ax) -> dict:
    """Legend keywords that put it under `ax`'s x label, clear of the data."""
    from matplotlib.transforms import ScaledTranslation

    return dict(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2,
                bbox_transform=ax.transAxes + ScaledTranslation(
                    0, -0.5, ax.figure.dpi_scale_trans))


def _path_figure(scenario, ee, ref, goals, nominal=None):
    """Fig. 22 in three views: 3-D (equal axes), top (colour: height; dashed or dotted
    where the path passes below or above an obstacle) and side; `goals` one (3,) or
    several (k, 3), mm, numbered in the order visited; `nominal` the nominal arm's start
    (mm, `nominal_start`), shown beside the true arm's."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    goals = np.atleast_2d(goals)
    start = start_label(ee[0], nominal, getattr(scenario, "uncertainty", None))
    fig = Figure(figsize=(16, 5.6))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*ref.T, color="tab:green", label="planned (potential field)")
    ax.plot(*ee.T, color="tab:red", label="end-effector (true arm)")
    ax.scatter(*ee[0], color="k", s=30, label=start)
    if nominal is not None:
        ax.scatter(*nominal, facecolors="none", edgecolors="k", s=30, label="nominal start")
    label = "goal" if len(goals) == 1 else "goals"
    ax.scatter(*goals.T, color="tab:green", marker="*", s=140, label=label)
    _draw_obstacles_3d(ax, scenario.obstacles)
    everything = np.vstack([ee, ref, goals] + [obstacle_surface(o).reshape(-1, 3)
                                                    for o in scenario.obstacles]
                           + ([nominal[None]] if nominal is not None else []))
    _equal_axes_3d(ax, everything)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("Generated path, equal axes\n(cf. the dissertation's Fig. 22)")

    top = fig.add_subplot(1, 3, 2)
    _projected(top, scenario.obstacles, [0, 1], "obstacle (x-y outline)")
    norm = Normalize(everything[:, 2].min(), everything[:, 2].max())
    cmap = colormaps["viridis"]
    stretches = {name: _draw_top_path(top, path, width, norm, cmap, scenario.obstacles)
                 for path, width, name in ((ref, 2.4, "planned"), (ee, 1.2, "end-effector"))}
    _annotate_passes(top, stretches)
    sides = {}
    for st in (st for found in stretches.values() for st in found):
        sides[st["side"]] = min(sides.get(st["side"], np.inf), st["clearance"])
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=top.inset_axes([1.04, 0, 0.05, 1]),
                 label="height z [mm]")
    top.scatter(*ee[0, :2], color="k", s=30, zorder=3)
    top.scatter(*goals[:, :2].T, color="tab:green", marker="*", s=140, zorder=3)
    handles = [Line2D([], [], color="0.35", linewidth=2.4, label="planned (colour: height)"),
               Line2D([], [], color="0.35", linewidth=1.2, label="end-effector (true arm)")]
    for side, how in (("below", "{:.0f} mm beneath it at least"),
                      ("above", "{:.0f} mm over it at least"), ("through", "collides")):
        if side in sides:
            handles.append(Line2D([], [], color="0.35", linestyle=PASSES[side],
                                  linewidth=1.6, label=f"passes {side} an obstacle "
                                                       f"({how.format(sides[side])})"))
    top.legend(handles=handles + top.get_legend_handles_labels()[0], **_legend_below(top))
    top.set_aspect("equal")
    top.autoscale_view()
    top.set_xlabel("x [mm]")
    top.set_ylabel("y [mm]")
    top.set_title("Top view: colour is height,\nline style where it passes an obstacle")

    side = fig.add_subplot(1, 3, 3)
    _projected(side, scenario.obstacles, [0, 2], "obstacle (x-z outline)")
    side.plot(ref[:, 0], ref[:, 2], color="tab:green", label="planned")
    side.plot(ee[:, 0], ee[:, 2], color="tab:red", label="end-effector")
    side.scatter(ee[0, 0], ee[0, 2], color="k", s=30, zorder=3, label=start)
    if nominal is not None:
        side.scatter(nominal[0], nominal[2], facecolors="none", edgecolors="k", s=30,
                     zorder=3, label="nominal start")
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
    side.set_title("Side view\n(looking along +y)")
    side.legend(**_legend_below(side))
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
        written.append(save_figure(_path_figure(scenario, ee, ref, goals,
                                                nominal_start(scenario)), out_dir / "path.png"))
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

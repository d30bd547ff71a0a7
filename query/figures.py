"""Top-down figures of the query results: base placements (like the thesis' Fig. 4.7) and
navigation plans (like Fig. 4.8)."""

from __future__ import annotations

import numpy as np

from cocoa_db.spatial import BasePose

__all__ = ["plot_base_placements", "plot_navigation"]


def _scene_axes(scene, title: str, ax=None, margin: float = 0.3):
    from cocoa_db import render

    fig, ax = render.new_axes("top", title, ax=ax)
    render.draw_obstacles(ax, scene.obstacles, "top", color="0.65", alpha=0.7)
    objs = [scene.object_obstacle(o.name) for o in scene.objects]
    render.draw_obstacles(ax, objs, "top", color="tab:orange", alpha=0.9)
    b = scene.bounds
    ax.plot([b[0, 0], b[0, 1], b[0, 1], b[0, 0], b[0, 0]], [b[1, 0], b[1, 0], b[1, 1], b[1, 1], b[1, 0]],
            color="0.3", lw=0.6, ls=":")
    ax.set_xlim(b[0, 0] - margin, b[0, 1] + margin)
    ax.set_ylim(b[1, 0] - margin, b[1, 1] + margin)
    return fig, ax


def _footprint(ax, footprint, pose, **style):
    """The footprint's lowest box at base ``pose (3,)`` ``(x, y, yaw)`` (or a placement row
    ``(4,)`` ``(x, y, yaw, torso)``), with a heading tick."""
    from matplotlib.patches import Polygon

    lo, hi = footprint.boxes[0][0], footprint.boxes[0][1]
    corners_base = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    T_world_base = BasePose.from_array(pose[:3]).T_world_base
    corners_world = corners_base @ T_world_base[:2, :2].T + T_world_base[:2, 3]
    ax.add_patch(Polygon(corners_world, closed=True, **style))
    heading = T_world_base[:2, 0]
    ax.plot([pose[0], pose[0] + 0.3 * heading[0]], [pose[1], pose[1] + 0.3 * heading[1]],
            color=style.get("edgecolor", "k"), lw=1)


def plot_base_placements(planner, result, path, *, zoom: float | None = 2.0):
    """Write a PNG: the scene from above, the candidate base positions coloured by their score,
    every verified placement's footprint, the best one with the robot reaching, the target as a
    red square. ``zoom`` (m): half-size of the view around the target (None: the whole scene)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cocoa_db import render

    scene = planner.scene
    fig, ax = _scene_axes(scene, f"{scene.name}: base placements for {result.target} ({result.arm}, {result.method})")
    d = result.distribution
    if d is not None and len(d):
        w = result.weights if result.weights is not None and len(result.weights) == len(d) else np.ones(len(d))
        sc = ax.scatter(d[:, 0], d[:, 1], c=w, s=6, cmap="viridis", alpha=0.8, zorder=3)
        ax.quiver(d[:, 0], d[:, 1], np.cos(d[:, 2]), np.sin(d[:, 2]), w, cmap="viridis", scale=40, width=0.002,
                  alpha=0.5, zorder=3)
        fig.colorbar(sc, ax=ax, shrink=0.7, label="candidate score")
    fp = planner.footprint
    for p in result.placements[1:]:
        _footprint(ax, fp, p.pose, facecolor="none", edgecolor="tab:green", lw=1.0, zorder=4)
    if result.placements:
        best = result.best
        render.draw_robot(ax, planner.full_checker(), best.q, best.T_world_base, "top", color="tab:blue", alpha=0.5)
        _footprint(ax, fp, best.pose, facecolor="none", edgecolor="tab:blue", lw=1.8, zorder=5)
        t = best.T_world_tool[:3, 3]
    else:
        t = None
    if t is None and result.placements == [] and d is not None and len(d):
        t = np.r_[d[:, :2].mean(axis=0), 0.0]
    if t is not None:
        ax.plot(t[0], t[1], "s", color="red", ms=8, zorder=6, label="target")
        if zoom is not None:
            ax.set_xlim(t[0] - zoom, t[0] + zoom)
            ax.set_ylim(t[1] - zoom, t[1] + zoom)
    ax.legend(loc="upper right", fontsize=7)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_navigation(planner, plan, path, *, every: float = 0.6):
    """Write a PNG: the scene from above, the planner's raw path, the simplified and blended
    path, the robot's footprint every ``every`` m along it, start and goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = planner.scene
    fig, ax = _scene_axes(scene, f"{scene.name}: {plan.planner} path, {plan.length:.2f} m, {plan.duration:.1f} s")
    raw = plan.raw_waypoints
    ax.plot(raw[:, 0], raw[:, 1], ":", color="0.4", lw=0.8, label=f"{plan.planner} ({len(raw)} states)")
    W = plan.waypoints
    ax.plot(W[:, 0], W[:, 1], "--", color="tab:purple", lw=0.8, label=f"shortcut ({len(W)} waypoints)")
    q = plan.poses(0.01)
    ax.plot(q[:, 0], q[:, 1], color="tab:blue", lw=1.6, label="blended contour")
    fp = planner.footprint
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q[:, :2], axis=0), axis=1))])
    for target in np.arange(0.0, s[-1], every)[1:]:
        k = int(np.searchsorted(s, target))
        _footprint(ax, fp, q[min(k, len(q) - 1)], facecolor="none", edgecolor="tab:blue", lw=0.5, alpha=0.6)
    _footprint(ax, fp, plan.start, facecolor="tab:green", edgecolor="tab:green", alpha=0.35, lw=1.2)
    _footprint(ax, fp, plan.goal, facecolor="tab:red", edgecolor="tab:red", alpha=0.35, lw=1.2)
    ax.plot(*plan.start[:2], "o", color="tab:green", label="start")
    ax.plot(*plan.goal[:2], "o", color="tab:red", label="goal")
    ax.legend(loc="upper right", fontsize=7)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return str(path)

"""PNG snapshots of the Chapter 5 scenarios: :func:`snapshot` draws the robot, the scene, the
objects (where the simulated world has them: held ones in the gripper), the goals and the base
path in a top-down and a side view, side by side in one PNG (like the snapshots of Figs. 5.1-5.3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["snapshot"]


def snapshot(path, title: str, robot, checker, q, T_world_base, obstacles, objects: dict, *, goals: dict | None = None,
             path_xy=None, view_box=None, focus=None, depth: float = 1.2, highlight: str | None = None,
             labels: dict | None = None) -> Path:
    """Write a PNG with a top-down and a side view.

    ``checker``: a :class:`~cocoa_db.collision.CollisionChecker` of the robot (for its geometry);
    ``q (nv,)`` and ``T_world_base (4, 4)`` the robot; ``obstacles``: the fixed scene obstacles;
    ``objects``: ``{name: (kind, T_world_object)}`` drawn in orange (``highlight`` in red);
    ``goals``: ``{name: (kind, T_world_object)}`` drawn as dashed green outlines; ``path_xy (K, 2)``
    a base path; ``view_box`` ``[[x0, x1], [y0, y1]]`` of the top view (default: the obstacles'
    extent). The side view looks across the line from the base to ``focus (2,)`` (default: 1 m
    ahead of the base): along +y (world x-z plane) or along -x (y-z plane), whichever shows that
    line longer, with the obstacles within ``depth`` m of the base across it. ``labels``:
    ``{object name: text}`` written beside the objects in the top view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cocoa_db.render import draw_obstacles, draw_robot, new_axes
    from cocoa_db.scene import obstacle_aabb

    T_world_base = np.asarray(T_world_base, dtype=float)
    base_xy = T_world_base[:2, 3]
    focus = base_xy + T_world_base[:2, 0] if focus is None else np.asarray(focus, dtype=float)[:2]
    d = focus - base_xy
    side = "side" if abs(d[0]) >= abs(d[1]) else "front"
    h, across = (0, 1) if side == "side" else (1, 0)   # world axes along and across the side view
    fig, (ax_top, ax_side) = plt.subplots(1, 2, figsize=(12, 5.6), gridspec_kw={"width_ratios": [1.1, 1.0]})
    new_axes("top", "top view", ax_top)
    new_axes(side, "side view (looking along +y)" if side == "side" else "side view (looking along -x)", ax_side)
    aabbs = np.array([obstacle_aabb(o) for o in obstacles]).reshape(-1, 2, 3)
    c = base_xy[across]
    near = [o for o, a in zip(obstacles, aabbs) if a[0, across] - depth <= c <= a[1, across] + depth]
    draw_obstacles(ax_top, obstacles, "top", color="0.7", alpha=0.6)
    draw_obstacles(ax_side, near, side, color="0.7", alpha=0.35)
    views = ((ax_top, "top"), (ax_side, side))
    _draw_objects(views, goals or {}, objects, highlight)
    for ax, view in views:
        draw_robot(ax, checker, q, T_world_base, view, color="tab:blue", alpha=0.45)
    _draw_labels(ax_top, objects, labels or {})
    _draw_base_path(ax_top, path_xy)
    _set_limits(ax_top, ax_side, view_box, aabbs, base_xy, focus, h)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _outline(kind: str, T_world_object):
    """Points of a ``kind`` object's mesh at ``T_world_object (4, 4)``, to draw its hull."""
    from cocoa_db.collision import Obstacle
    from cocoa_db.render import primitive_points
    from cocoa_db.scene import object_mesh

    o = Obstacle("o", "mesh", (), np.asarray(T_world_object, dtype=float), mesh=object_mesh(kind))
    return primitive_points(o.coal_shape(), o.T_world_obstacle)


def _draw_objects(views, goals: dict, objects: dict, highlight) -> None:
    """The goals as dashed green outlines, the objects filled (orange, ``highlight`` red)."""
    from cocoa_db.render import draw_points_hull

    for kind, T in goals.values():
        pts = _outline(kind, T)
        for ax, view in views:
            draw_points_hull(ax, pts, view, facecolor="none", edgecolor="tab:green", lw=1.0, linestyle="--")
    for name, (kind, T) in objects.items():
        pts = _outline(kind, T)
        color = "tab:red" if name == highlight else "tab:orange"
        for ax, view in views:
            draw_points_hull(ax, pts, view, facecolor=color, edgecolor="k", alpha=0.9, lw=0.5)


def _draw_labels(ax_top, objects: dict, labels: dict) -> None:
    for name, text in labels.items():
        if name in objects:
            p = np.asarray(objects[name][1])[:3, 3]
            ax_top.annotate(text, (p[0], p[1]), xytext=(6, 4), textcoords="offset points", fontsize=7,
                            color="k", bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="0.5", alpha=0.8))


def _draw_base_path(ax_top, path_xy) -> None:
    if path_xy is not None and len(path_xy):
        p = np.asarray(path_xy, dtype=float)
        ax_top.plot(p[:, 0], p[:, 1], "-", color="tab:purple", lw=1.5, label="base path")
        ax_top.plot(p[-1, 0], p[-1, 1], "o", color="tab:purple", ms=4)
        ax_top.legend(loc="upper right", fontsize=7)


def _set_limits(ax_top, ax_side, view_box, aabbs, base_xy, focus, h: int) -> None:
    """The top view's box (default: the obstacles and the base), the side view along world axis
    ``h`` around the base and ``focus``."""
    if view_box is None:
        lo = np.minimum(aabbs[:, 0, :2].min(axis=0), base_xy - 0.6) if len(aabbs) else base_xy - 1.5
        hi = np.maximum(aabbs[:, 1, :2].max(axis=0), base_xy + 0.6) if len(aabbs) else base_xy + 1.5
        view_box = [[lo[0] - 0.1, hi[0] + 0.1], [lo[1] - 0.1, hi[1] + 0.1]]
    ax_top.set_xlim(*view_box[0])
    ax_top.set_ylim(*view_box[1])
    centre = 0.5 * (base_xy[h] + focus[h])
    half = max(1.2, 0.5 * abs(focus[h] - base_xy[h]) + 0.9)
    ax_side.set_xlim(centre - half, centre + half)
    ax_side.set_ylim(0.0, 2.3)

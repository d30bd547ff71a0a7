"""Top-down and side views of a robot and a scene as matplotlib drawings (for PNG snapshots).

Every primitive is drawn as the convex hull of its outline projected onto the view plane:
exact for boxes and spheres, and for cylinders up to the 24-gon of their caps. That is what a
reader needs to see where the robot stands and what it reaches, without a 3-D renderer.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

VIEWS = {"top": (0, 1), "side": (0, 2), "front": (1, 2)}  # view -> (horizontal, vertical) world axes


def primitive_points(shape, T_world_shape: np.ndarray) -> np.ndarray:
    """Points ``(K, 3)`` in the world on the outline of a coal primitive (Box, Cylinder, Sphere)
    or a BVH mesh."""
    import coal

    if isinstance(shape, coal.Box):
        h = np.asarray(shape.halfSide)
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    elif isinstance(shape, coal.Cylinder):
        a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        ring = np.stack([shape.radius * np.cos(a), shape.radius * np.sin(a)], axis=1)
        local = np.vstack([np.c_[ring, np.full(24, z)] for z in (-shape.halfLength, shape.halfLength)])
    elif isinstance(shape, coal.Sphere):
        rng = np.random.default_rng(0)
        v = rng.normal(size=(200, 3))
        local = shape.radius * v / np.linalg.norm(v, axis=1, keepdims=True)
        # make the silhouette exact on the three principal planes
        a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        c, s = shape.radius * np.cos(a), shape.radius * np.sin(a)
        z = np.zeros_like(a)
        local = np.vstack([local, np.c_[c, s, z], np.c_[c, z, s], np.c_[z, c, s]])
    elif hasattr(shape, "vertices"):
        local = np.asarray(shape.vertices())
    else:  # pragma: no cover - unknown shapes are skipped by callers
        return np.zeros((0, 3))
    return local @ T_world_shape[:3, :3].T + T_world_shape[:3, 3]


def draw_points_hull(ax, points_3d: np.ndarray, view: str, **style) -> None:
    """Fill the convex hull of ``points_3d (K, 3)`` projected onto ``view``'s plane."""
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull, QhullError

    i, j = VIEWS[view]
    pts = points_3d[:, [i, j]]
    if len(pts) < 3:
        return
    try:
        hull = ConvexHull(pts)
    except QhullError:  # degenerate (flat in this view): draw a line
        ax.plot(pts[:, 0], pts[:, 1], color=style.get("edgecolor", "k"), lw=1)
        return
    ax.add_patch(Polygon(pts[hull.vertices], closed=True, **style))


def draw_robot(ax, checker, q: np.ndarray, T_world_base: np.ndarray, view: str = "top",
               color: str = "tab:blue", alpha: float = 0.5, skip: Sequence[str] = ()) -> None:
    """Draw the robot's collision primitives at configuration ``q (nv,)`` and base pose ``T_world_base``.

    ``checker`` is a :class:`cocoa_db.collision.CollisionChecker` for the robot.
    """
    for name, shape, T_base_geom in checker.geometry_placements(q):
        if any(s in name for s in skip):
            continue
        pts = primitive_points(shape, T_world_base @ T_base_geom)
        draw_points_hull(ax, pts, view, facecolor=color, edgecolor="k", alpha=alpha, lw=0.4)


def draw_obstacles(ax, obstacles: Iterable, view: str = "top", color: str = "0.6", alpha: float = 0.6,
                   label_names: bool = False) -> None:
    """Draw :class:`cocoa_db.collision.Obstacle` objects."""
    for o in obstacles:
        pts = primitive_points(o.coal_shape(), o.T_world_obstacle)
        draw_points_hull(ax, pts, view, facecolor=color, edgecolor="k", alpha=alpha, lw=0.5)
        if label_names and len(pts):
            i, j = VIEWS[view]
            c = pts.mean(axis=0)
            ax.text(c[i], c[j], o.name, fontsize=6, ha="center", va="center")


def new_axes(view: str, title: str = "", ax=None):
    """A figure and axes with equal scaling and labelled metres for ``view``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 6))
    else:
        fig = ax.figure
    names = "xyz"
    i, j = VIEWS[view]
    ax.set_aspect("equal")
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    if title:
        ax.set_title(title, fontsize=9)
    return fig, ax

"""The viewer's layers: what each database or query result becomes in a viser scene.

Every layer lives under its own scene node (``/scene``, ``/robot``, ``/reachability``,
``/placements``, ``/grasps``, ``/path``), so switching a layer off hides one node. The layers
only draw: the data come from the :class:`~cocoa_db.query.Planner` (scene, query results) and
the stores' readers (:mod:`cocoa_db.stores`). Poses are world frame, m (docs/ARCHITECTURE.md,
"Notation"); viser takes quaternions as ``wxyz``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cocoa_db.errors import RobotModelError
from cocoa_db.query.viewer.browser import wxyz_position
from cocoa_db.validate import check_array, check_transforms

__all__ = ["COLORS", "colormap", "RobotView", "draw_scene", "ReachabilityLayer", "PlacementLayer", "GraspLayer",
           "PathLayer"]

#: RGB of each kind of thing drawn (uint8); the tests look for these
COLORS = {
    "robot": (95, 110, 130),          # steel grey-blue
    "placement_robot": (40, 170, 60),  # the robot reaching from the best base placement
    "command": (230, 140, 30),        # the commanded pose during an execution (a ghost)
    "furniture": (176, 150, 118),
    "wall": (205, 200, 192),
    "object": (230, 120, 20),
    "selected": (220, 30, 160),
    "verified": (30, 200, 70),
    "path": (30, 90, 230),
    "tool_path": (220, 30, 160),
}

# viridis at 0, 0.25, 0.5, 0.75, 1 (low reachability dark violet, high yellow)
_MAP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float)


def colormap(values, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """``(N, 3) uint8`` colours of ``values (N,)`` scaled from ``[lo, hi]`` on viridis."""
    v = np.asarray(values, dtype=float)
    s = np.clip((v - lo) / (hi - lo) if hi > lo else np.ones_like(v), 0.0, 1.0) * (len(_MAP) - 1)
    k = np.minimum(s.astype(int), len(_MAP) - 2)
    f = (s - k)[:, None]
    return np.rint(_MAP[k] * (1 - f) + _MAP[k + 1] * f).astype(np.uint8)


def _place(handle, T) -> None:
    wxyz, pos = wxyz_position(T)
    handle.wxyz, handle.position = wxyz, pos


def _primitive(server, name: str, obstacle, color, **kw):
    """A viser node for a :class:`~cocoa_db.collision.Obstacle` (box, cylinder, sphere, mesh)."""
    import trimesh

    wxyz, pos = wxyz_position(obstacle.T_world_obstacle)
    if obstacle.kind == "box":
        return server.scene.add_box(name, color=color, dimensions=tuple(obstacle.size), wxyz=wxyz, position=pos, **kw)
    if obstacle.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=obstacle.size[0], height=obstacle.size[1], sections=32)
    elif obstacle.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=obstacle.size[0])
    else:
        mesh = obstacle.mesh
    return server.scene.add_mesh_simple(name, np.asarray(mesh.vertices, dtype=np.float32),
                                        np.asarray(mesh.faces, dtype=np.uint32), color=color, wxyz=wxyz,
                                        position=pos, **kw)


def draw_scene(server, scene, root: str = "/scene") -> tuple[dict, dict]:
    """The furniture, walls and objects of ``scene`` under ``root``, and a label with each name
    (under ``/names``). Returns ``(nodes, labels)``: name -> viser handle."""
    from cocoa_db.scene import object_mesh

    nodes, labels = {}, {}
    for o in scene.obstacles:
        wall = o.name.startswith(("wall", "partition", "closet"))
        key = o.name.replace("/", "__")
        # walls see-through, so that a camera outside the room sees in
        nodes[o.name] = _primitive(server, f"{root}/{key}", o, COLORS["wall"] if wall else COLORS["furniture"],
                                   **({"opacity": 0.2, "cast_shadow": False} if wall else {}))
        top = o.T_world_obstacle[:3, 3] + [0, 0, (o.size[-1] / 2 if o.kind != "sphere" else o.size[0]) + 0.05]
        if "/" not in o.name or o.name.endswith(("/top", "/board_1")):   # one label per piece of furniture
            labels[o.name] = server.scene.add_label(f"/names/{key}", o.name.split("/")[0], position=top)
    for ob in scene.objects:
        mesh = object_mesh(ob.kind)
        wxyz, pos = wxyz_position(ob.T_world_object)
        nodes[ob.name] = server.scene.add_mesh_simple(
            f"{root}/objects/{ob.name}", np.asarray(mesh.vertices, dtype=np.float32),
            np.asarray(mesh.faces, dtype=np.uint32), color=COLORS["object"], wxyz=wxyz, position=pos)
        labels[ob.name] = server.scene.add_label(f"/names/objects/{ob.name}", ob.name,
                                                 position=ob.T_world_object[:3, 3] + [0, 0, 0.12])
    b = scene.bounds
    server.scene.add_grid(f"{root}/floor", width=float(b[0, 1] - b[0, 0]), height=float(b[1, 1] - b[1, 0]),
                          cell_size=0.5, position=(float(b[0].mean()), float(b[1].mean()), 0.0))
    return nodes, labels


class RobotView:
    """The robot's URDF in viser (``viser.extras.ViserUrdf``) under node ``name``, placed with
    :meth:`set`: ``q (nv,)`` in the robot's active joint order and ``T_world_base (4, 4)``.
    ``color`` (RGB or RGBA 0-1) overrides the URDF's materials (a ghost)."""

    def __init__(self, server, robot, name: str = "/robot", color=None):
        from viser.extras import ViserUrdf

        self.robot = robot
        self.frame = server.scene.add_frame(name, show_axes=False)
        self.urdf = ViserUrdf(server, Path(robot.urdf_path), root_node_name=name, mesh_color_override=color)
        names = self.urdf.get_actuated_joint_names()
        missing = [n for n in names if n not in robot.active_joint_names]
        if missing:
            raise RobotModelError(f"the URDF's actuated joints {missing} are not active joints of the robot model")
        self._index = np.array([robot.active_joint_names.index(n) for n in names], dtype=int)
        self.q = None
        self.T_world_base = np.eye(4)

    def set(self, q=None, T_world_base=None) -> None:
        """Move the robot to ``q (nv,)`` and/or ``T_world_base (4, 4)``."""
        if q is not None:
            self.q = check_array("q", q, (self.robot.nv,)).copy()
            self.urdf.update_cfg(self.q[self._index])
        if T_world_base is not None:
            self.T_world_base = check_transforms("T_world_base", T_world_base)
            _place(self.frame, self.T_world_base)

    @property
    def visible(self) -> bool:
        return self.frame.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.frame.visible = bool(value)


class ReachabilityLayer:
    """The reachability map of one arm (a :class:`~cocoa_db.stores.reachability.ReachabilityTable`)
    as coloured points in the world, cut by a horizontal plane and a threshold.

    The map is in the arm's mount frame; :meth:`update` places it with ``T_world_mount (4, 4)``
    (it moves with the base and the torso). ``mode="below"``: every voxel under the slice
    height (a cut-away, the inside shows on the cut); ``"slice"``: one voxel layer at that
    height (thesis Fig. 4.6 sliced). Only voxels with ``value >= threshold`` are drawn;
    ``value`` is the reachability index (fraction of rotations with an IK solution) or the
    density (mean solutions per rotation, scaled to its maximum)."""

    def __init__(self, server, table, name: str = "/reachability", color_by: str = "reachability"):
        grid = table.grid("reachability" if color_by == "reachability" else "density")   # read now if lazy
        flat = np.flatnonzero(grid.ravel() > 0)
        ijk = np.column_stack(np.unravel_index(flat, table.shape))
        self.points_mount = table.origin + ijk * table.delta      #: (V, 3) voxel centres, mount frame
        v = grid.ravel()[flat].astype(float)
        self.values = v / v.max() if len(v) and color_by == "density" else v   #: (V,) in [0, 1]
        self.colors = colormap(self.values)
        self.delta = float(table.delta)
        self.server, self.name = server, name
        self.handle = None
        self.points_world = self.points_mount.copy()
        self.drawn = 0                 #: points drawn by the last update

    @property
    def z_range(self) -> tuple[float, float]:
        """World heights ``(lowest, highest)`` of the voxels at the last placement, m."""
        if len(self.points_world) == 0:
            return (0.0, 1.0)
        return float(self.points_world[:, 2].min()), float(self.points_world[:, 2].max())

    def place(self, T_world_mount) -> None:
        T = check_transforms("T_world_mount", T_world_mount)
        self.points_world = self.points_mount @ T[:3, :3].T + T[:3, 3]

    def selection(self, height: float | None, threshold: float, mode: str = "below") -> np.ndarray:
        """``(V,)`` bool: the voxels drawn for a slice ``height`` (m, world; None: no cut)."""
        keep = self.values >= threshold
        if height is not None:
            z = self.points_world[:, 2]
            keep &= (np.abs(z - height) <= self.delta / 2) if mode == "slice" else (z <= height + 1e-9)
        return keep

    def update(self, height: float | None, threshold: float, mode: str = "below", visible: bool = True) -> int:
        """Redraw with the cut; returns the points drawn."""
        keep = self.selection(height, threshold, mode)
        pts, cols = self.points_world[keep].astype(np.float32), self.colors[keep]
        if len(pts) == 0:     # viser needs one point: an invisible stand-in
            pts, cols, visible = np.zeros((1, 3), np.float32), np.zeros((1, 3), np.uint8), False
        if self.handle is None:
            self.handle = self.server.scene.add_point_cloud(self.name, pts, cols, point_size=self.delta * 0.8,
                                                            point_shape="square", point_shading="flat",
                                                            precision="float32", visible=visible)
        else:
            self.handle.points, self.handle.colors = pts, cols
            self.handle.visible = visible
        self.drawn = int(keep.sum())
        return self.drawn


def _arrows(poses, length: float, z: float = 0.03) -> np.ndarray:
    """``(N, 2, 3)`` arrows along the heading of floor poses ``(N, >=3)`` ``[x, y, yaw]``."""
    p = np.asarray(poses, dtype=float)
    start = np.column_stack([p[:, 0], p[:, 1], np.full(len(p), z)])
    end = start + length * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2]), np.zeros(len(p))])
    return np.stack([start, end], axis=1)


class PlacementLayer:
    """Base placements (:class:`~cocoa_db.query.base_poses.BasePlacementResult`): the
    inverse-reachability candidates as arrows coloured by their weight, the verified placements
    as larger green arrows with their rank, and the robot (a green ghost) reaching from the best."""

    def __init__(self, server, robot, name: str = "/placements"):
        self.server, self.name = server, name
        self.root = server.scene.add_frame(name, show_axes=False)
        self.robot = robot
        self.ghost = None          # the robot at the best placement, made on the first result
        self.result = None
        self._nodes = []

    def show(self, result) -> None:
        for n in self._nodes:
            n.remove()
        self._nodes = []
        self.result = result
        d = result.distribution
        if d is not None and len(d):
            w = result.weights if result.weights is not None and len(result.weights) == len(d) else np.ones(len(d))
            lo, hi = float(np.min(w)), float(np.max(w))
            self._nodes.append(self.server.scene.add_arrows(f"{self.name}/candidates", _arrows(d, 0.15),
                                                            colormap(w, lo, hi), shaft_radius=0.008,
                                                            head_radius=0.02, head_length=0.04))
        poses = np.array([p.pose for p in result.placements])
        self._nodes.append(self.server.scene.add_arrows(f"{self.name}/verified", _arrows(poses, 0.35, 0.05),
                                                        COLORS["verified"], shaft_radius=0.02, head_radius=0.05,
                                                        head_length=0.1))
        for k, p in enumerate(result.placements):
            self._nodes.append(self.server.scene.add_label(f"{self.name}/rank_{k}", f"#{k + 1}",
                                                           position=(float(p.pose[0]), float(p.pose[1]), 0.1)))
        best = result.best
        if self.ghost is None:
            self.ghost = RobotView(self.server, self.robot, f"{self.name}/robot",
                                   color=tuple(c / 255 for c in COLORS["placement_robot"]))
        self.ghost.set(best.q, best.T_world_base)
        self.ghost.visible = True


class GraspLayer:
    """The stored grasps of one object (a :class:`~cocoa_db.stores.grasp.GraspTable` at the
    object's pose) as short approach arrows coloured by epsilon, and the valid grasps of a
    query (:class:`~cocoa_db.query.grasps.GraspResult`) with the chosen one highlighted by a frame."""

    def __init__(self, server, name: str = "/grasps", approach: float = 0.08):
        self.server, self.name, self.approach = server, name, approach
        self.root = server.scene.add_frame(name, show_axes=False)
        self._nodes = []

    def clear(self) -> None:
        for n in self._nodes:
            n.remove()
        self._nodes = []

    def show(self, table, T_world_object, result=None) -> int:
        """Draw ``table``'s grasps at ``T_world_object (4, 4)``; with ``result`` its valid grasps
        and the chosen (best) one. Returns the number of stored grasps drawn."""
        self.clear()
        Ts = check_transforms("T_world_object", T_world_object) @ table.Ts_object_gripper     # (G, 4, 4) world
        a = np.asarray(table.approach_axis_tool, dtype=float)
        a = a / np.linalg.norm(a)
        tips = Ts[:, :3, 3]
        dirs = Ts[:, :3, :3] @ a                        # the approach axis in the world
        if len(Ts):
            eps = np.asarray(table.epsilon, dtype=float)
            self._nodes.append(self.server.scene.add_arrows(
                f"{self.name}/stored", np.stack([tips - self.approach * dirs, tips], axis=1),
                colormap(eps, float(eps.min()), float(eps.max())), shaft_radius=0.002, head_radius=0.006,
                head_length=0.012))
        if result is not None and len(result):
            valid = np.array([g.T_world_tool for g in result])
            vt, vd = valid[:, :3, 3], valid[:, :3, :3] @ a
            self._nodes.append(self.server.scene.add_arrows(
                f"{self.name}/valid", np.stack([vt - 1.5 * self.approach * vd, vt], axis=1), COLORS["verified"],
                shaft_radius=0.004, head_radius=0.01, head_length=0.02))
            wxyz, pos = wxyz_position(result.best.T_world_tool)
            self._nodes.append(self.server.scene.add_frame(f"{self.name}/chosen", wxyz=wxyz, position=pos,
                                                           axes_length=0.1, axes_radius=0.006))
        return len(Ts)


class PathLayer:
    """A navigation path (the base's blended path on the floor) or an arm motion (the tool's
    path), as a line."""

    def __init__(self, server, name: str = "/path"):
        self.server, self.name = server, name
        self.root = server.scene.add_frame(name, show_axes=False)
        self._node = None

    def show(self, points, color) -> None:
        P = check_array("points", points, (None, 3))
        if self._node is not None:
            self._node.remove()
            self._node = None
        if len(P) >= 2:
            seg = np.stack([P[:-1], P[1:]], axis=1).astype(np.float32)
            self._node = self.server.scene.add_line_segments(f"{self.name}/line", seg, color, thickness=0.03)

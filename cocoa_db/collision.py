"""Collision checking of robot configurations with coal, against itself and a scene.

The robot's own pairs are those of :class:`~cocoa_db.robot.RobotModel` (the SRDF's disabled
pairs removed). Scene obstacles are coal shapes with poses in the world; the robot stands at
``T_world_base`` (its root frame in the world), so each check places the obstacles in the
robot's root frame. Frames, shapes and units follow docs/ARCHITECTURE.md, "Notation";
:func:`coal_transform` is the one place a ``(4, 4)`` transform becomes a ``coal.Transform3s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.spatial import invert_transforms
from cocoa_db.validate import check_array, check_transforms


@dataclass(frozen=True)
class Obstacle:
    """A fixed obstacle: a primitive (``box`` half-extents... see :func:`make_shape`) at a world pose."""

    name: str                  #: unique name
    kind: str                  #: "box" | "cylinder" | "sphere" | "mesh"
    size: tuple                #: box (x, y, z) full extents m; cylinder (radius, length) m; sphere (radius,) m
    T_world_obstacle: np.ndarray = field(default_factory=lambda: np.eye(4))  #: (4, 4)
    mesh: object = None        #: trimesh.Trimesh for kind "mesh"

    def __post_init__(self):
        if self.kind not in ("box", "cylinder", "sphere", "mesh"):
            raise InvalidInput(f"Obstacle.kind must be one of ['box', 'cylinder', 'sphere', 'mesh'], got {self.kind!r}")
        need = {"box": 3, "cylinder": 2, "sphere": 1, "mesh": 0}[self.kind]
        if len(self.size) != need or any(not (s > 0) for s in self.size):
            raise InvalidInput(f"Obstacle {self.name!r}: size for a {self.kind} must be {need} positive numbers, got {self.size!r}")
        if self.kind == "mesh" and self.mesh is None:
            raise InvalidInput(f"Obstacle {self.name!r}: kind 'mesh' needs mesh=trimesh.Trimesh")
        object.__setattr__(self, "T_world_obstacle", check_transforms("T_world_obstacle", self.T_world_obstacle))

    def coal_shape(self):
        return make_shape(self.kind, self.size, self.mesh)


def make_shape(kind: str, size: Sequence[float], mesh=None):
    """A coal collision geometry for a primitive (sizes as in :class:`Obstacle`)."""
    import coal

    if kind == "box":
        return coal.Box(*map(float, size))
    if kind == "cylinder":
        return coal.Cylinder(float(size[0]), float(size[1]))
    if kind == "sphere":
        return coal.Sphere(float(size[0]))
    if kind == "mesh":
        model = coal.BVHModelOBBRSS()
        model.beginModel(len(mesh.faces), len(mesh.vertices))
        model.addVertices(np.asarray(mesh.vertices, dtype=float))
        model.addTriangles(np.asarray(mesh.faces, dtype=np.int64))
        model.endModel()
        return model
    raise InvalidInput(f"kind must be one of ['box', 'cylinder', 'sphere', 'mesh'], got {kind!r}")


def coal_transform(T):
    """A ``coal.Transform3s`` of a rigid ``(4, 4)`` transform (not validated: it sits in the
    collision loops, and its callers hold transforms that are rigid by construction)."""
    import coal

    T = np.asarray(T, dtype=float)
    return coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def make_geometry_data(geom_model):
    """pinocchio GeometryData whose requests give correct verdicts.

    coal 3.0.3 misses shallow cylinder-cylinder penetrations (a few mm) when a request has
    ``enable_contact = False``, pinocchio's default; python-fcl found them (see
    tests/test_collision.py). Asking for the contact makes coal run EPA and get them right.
    """
    import pinocchio as pin

    geom_data = pin.GeometryData(geom_model)
    for req in geom_data.collisionRequests:
        req.enable_contact = True
    return geom_data


class CollisionChecker:
    """Batched collision checks of active configurations ``(N, nv)`` of a robot.

    >>> checker = CollisionChecker(robot, obstacles)
    >>> hits = checker.in_collision(qs, T_world_base)   # (N,) bool
    """

    def __init__(self, robot, obstacles: Sequence[Obstacle] = ()):
        import pinocchio as pin

        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.geom_model = robot.collision_model.copy()
        self.n_robot_geoms = len(self.geom_model.geometryObjects)
        self.n_self_pairs = len(self.geom_model.collisionPairs)
        self.obstacles = tuple(obstacles)
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise InvalidInput(f"obstacles must have unique names, got {names}")
        self._obstacle_ids = []
        for o in self.obstacles:
            gobj = pin.GeometryObject(f"obstacle:{o.name}", 0, 0, pin.SE3(o.T_world_obstacle), o.coal_shape())
            gid = self.geom_model.addGeometryObject(gobj)
            self._obstacle_ids.append(gid)
            for rid in range(self.n_robot_geoms):
                self.geom_model.addCollisionPair(pin.CollisionPair(rid, gid))
        self.geom_data = make_geometry_data(self.geom_model)
        self._T_world_obstacles = np.array([o.T_world_obstacle for o in self.obstacles]).reshape(-1, 4, 4)
        self._placed_for = None
        self._pairs_mode = "all"

    def _place_obstacles(self, T_world_base: np.ndarray) -> None:
        import pinocchio as pin

        key = T_world_base.tobytes()
        if self._placed_for == key or not self.obstacles:
            return
        T_base_obstacles = invert_transforms(T_world_base) @ self._T_world_obstacles
        for gid, T in zip(self._obstacle_ids, T_base_obstacles):
            self.geom_model.geometryObjects[gid].placement = pin.SE3(T)
        self._placed_for = key

    def _select_pairs(self, pairs: str) -> None:
        """Activate the robot's own pairs (``"self"``), the robot-obstacle pairs (``"scene"``) or both."""
        if self._pairs_mode == pairs:
            return
        for k in range(len(self.geom_model.collisionPairs)):
            on = pairs == "all" or (pairs == "self") == (k < self.n_self_pairs)
            self.geom_data.activateCollisionPair(k) if on else self.geom_data.deactivateCollisionPair(k)
        self._pairs_mode = pairs

    def _check(self, qs, T_world_base, pairs: str) -> np.ndarray:
        import pinocchio as pin

        qs = check_array("qs", qs, (Ellipsis, self.robot.nv))
        batch = qs.shape[:-1]
        flat = qs.reshape(-1, self.robot.nv)
        if T_world_base is None:
            Tb = np.broadcast_to(np.eye(4), (len(flat), 4, 4))
        else:
            Tb = check_transforms("T_world_base", T_world_base)
            Tb = np.broadcast_to(Tb, batch + (4, 4)).reshape(-1, 4, 4)
        self._select_pairs(pairs)
        out = np.empty(len(flat), dtype=bool)
        pin_qs = self.robot.to_pinocchio(flat)
        for i in range(len(flat)):
            self._place_obstacles(np.ascontiguousarray(Tb[i]))
            out[i] = pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, pin_qs[i], True)
        return out.reshape(batch)

    def in_collision(self, qs, T_world_base=None) -> np.ndarray:
        """``(...)`` bool: configuration ``qs (..., nv)`` collides with itself or the scene."""
        return self._check(qs, T_world_base, "all")

    def self_collision(self, qs) -> np.ndarray:
        """``(...)`` bool: configuration ``qs (..., nv)`` collides with itself."""
        return self._check(qs, None, "self")

    def scene_collision(self, qs, T_world_base=None) -> np.ndarray:
        """``(...)`` bool: the robot at ``qs (..., nv)`` touches a scene obstacle."""
        return self._check(qs, T_world_base, "scene")

    def colliding_pairs(self, q, T_world_base=None) -> list[tuple[str, str]]:
        """Names of every colliding geometry pair at one configuration ``q (nv,)`` (for messages)."""
        import pinocchio as pin

        q = check_array("q", q, (self.robot.nv,))
        self._place_obstacles(np.eye(4) if T_world_base is None else check_transforms("T_world_base", T_world_base))
        self._select_pairs("all")
        pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, self.robot.to_pinocchio(q), False)
        out = []
        for k, cp in enumerate(self.geom_model.collisionPairs):
            if self.geom_data.collisionResults[k].isCollision():
                g = self.geom_model.geometryObjects
                out.append((g[cp.first].name, g[cp.second].name))
        return out

    def geometry_placements(self, q) -> list[tuple[str, object, np.ndarray]]:
        """(name, coal shape, T_base_geometry (4, 4)) of every robot geometry at ``q (nv,)``:
        for drawings and for cross-checks with another collision library."""
        import pinocchio as pin

        q = check_array("q", q, (self.robot.nv,))
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, self.robot.to_pinocchio(q))
        return [
            (g.name, g.geometry, self.geom_data.oMg[k].homogeneous.copy())
            for k, g in enumerate(self.geom_model.geometryObjects[: self.n_robot_geoms])
        ]

"""Scenes: fixed furniture, objects with world poses, named base poses and room bounds.

A scene is a YAML file in ``data/scenes/`` (or any path)::

    name: shelf
    description: Scenario 1 ...
    bounds: {x: [-1.5, 2.0], y: [-1.5, 1.5]}    # the floor area the base may use, m
    robot: {base: [0.0, 0.0, 0.0]}              # default base pose [x, y, yaw] (m, m, rad)
    furniture:                                   # templates that expand to several obstacles
      - {name: shelf, type: shelf, size: [1.0, 0.4, 2.1], xy: [0.8, 0.0], yaw: 3.14159,
         boards: [0.9, 1.5, 2.0]}
      - {name: table, type: table, size: [1.2, 0.8, 0.75], xy: [0.9, 0.0]}
    obstacles:                                   # primitives; z omitted = standing on the floor
      - {name: wall_n, box: [6.0, 0.1, 2.5], xy: [0.0, 3.0]}
      - {name: plant, cylinder: [0.25, 1.0], xyz: [1.0, 1.0, 0.5], rpy: [0, 0, 0]}
    library: my_objects.yaml                     # optional: user object libraries (a file or a list)
    objects:                                     # library objects (cocoa_db.objects): mug, knife, ...
      - {name: can, object: can, surface: shelf/board_2, xy: [0.75, 0.1], yaw: 0.0}
      - {name: mug_9, object: mug, xyz: [1.0, 0.2, 0.77], rpy: [0, 0, 0]}
      - {name: part_1, mesh: meshes/part.stl, mass: 0.2, friction: 0.6, surface: table, xy: [0.9, -0.2]}
    targets:                                     # goal poses of objects (same keys as objects)
      - {name: knife, surface: table, xy: [0.9, 0.2], yaw: 0.0}
    poses:                                       # named base poses [x, y, yaw]
      start: [0.0, 0.0, 0.0]

Templates. ``table``: ``size`` = (length x, width y, height) with the top surface at ``height``;
a 0.03 m top and four 0.04 m square legs set 0.05 m in from the corners; its support surface is
``<name>``. ``shelf``: ``size`` = (width, depth, height); two side panels and a back panel
0.02 m thick, a board (0.02 m) with its top surface at each height in ``boards``; the shelf's
open side faces its local +x (``yaw`` turns it); board ``k`` (1-based, bottom up) is the
surface ``<name>/board_k``. Every part becomes an :class:`~cocoa_db.collision.Obstacle` named
``<name>/top``, ``<name>/leg_1``, ``<name>/board_1``, ``<name>/side_left`` and so on.

Poses: ``xyz`` (m) and ``rpy`` (rad, URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)), or
``xy`` with an optional ``yaw``; a primitive without z stands on the floor, an object with
``surface: NAME`` and ``xy`` rests on that surface (its lowest point on the surface). Every
object name must be unique among obstacles and objects; an object's ``object`` names its kind
in the object library.

User objects. ``library`` names object library files (the YAML of ``build grasp --library``,
or a mesh file: one object named after its stem); their objects are kinds like the built-in
ones. An object entry with ``mesh: FILE`` is a user mesh: its kind is ``object`` or the file's
stem, with ``mass`` (kg), ``friction``, ``symmetry`` and ``scale`` (m per mesh unit), defaults
:data:`cocoa_db.objects.MESH_DEFAULTS`, as ``cocoa-db build grasp --mesh FILE`` uses. Paths are
relative to the scene file. User kinds are registered for the process
(:func:`cocoa_db.objects.register_object`): one kind, one mesh.

Frames, shapes and units follow docs/ARCHITECTURE.md, "Notation"; a base pose ``[x, y, yaw]``
is the floor pose of :class:`~cocoa_db.spatial.BasePose`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from cocoa_db.collision import Obstacle
from cocoa_db.errors import InvalidInput
from cocoa_db.spatial import BasePose, planar_transform

__all__ = [
    "SceneObject",
    "Surface",
    "Scene",
    "load_scene",
    "scene_names",
    "scene_path",
    "object_mesh",
    "rpy_transform",
]

SCENE_DIR = Path(__file__).resolve().parent.parent / "data" / "scenes"

# object kinds known without the object library (the ones the built-in scenes use)
_BUILTIN_KINDS = ("mug", "knife", "can", "box", "bowl")


def _scene_dir() -> Path:
    try:
        import importlib.resources as res

        d = Path(str(res.files("cocoa_db.data"))) / "scenes"
        if d.is_dir():
            return d
    except (ImportError, ModuleNotFoundError, TypeError):  # pragma: no cover - odd installs
        pass
    return SCENE_DIR


def rpy_transform(xyz, rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(4, 4)`` transform from a translation ``xyz (3,)`` m and roll-pitch-yaw ``rpy (3,)`` rad
    (URDF convention: ``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    from scipy.spatial.transform import Rotation

    from cocoa_db.validate import check_array

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", check_array("rpy", rpy, (3,))).as_matrix()
    T[:3, 3] = check_array("xyz", xyz, (3,))
    return T


@dataclass(frozen=True)
class SceneObject:
    """A movable library object in the scene."""

    name: str                    #: unique name in the scene, e.g. "mug_1"
    kind: str                    #: object-library name: "mug", "knife", "can", "box", "bowl", ...
    T_world_object: np.ndarray   #: (4, 4) pose of the object's frame in the world

    def __post_init__(self):
        from cocoa_db.validate import check_transforms

        object.__setattr__(self, "T_world_object", check_transforms(f"object {self.name!r} pose", self.T_world_object))


@dataclass(frozen=True)
class Surface:
    """A horizontal support surface (a table top, a shelf board): the top face of an obstacle box."""

    name: str                    #: "table", "shelf/board_2", ...
    obstacle: str                #: name of the obstacle whose top face it is
    z: float                     #: height of the surface above the floor, m
    T_world_surface: np.ndarray  #: (4, 4) centre of the top face, z up
    size: tuple                  #: (length, width) of the face along the surface frame's x and y, m

    def contains(self, xy, margin: float = 0.0) -> bool:
        """Whether world point ``xy (2,)`` lies on the face, at least ``margin`` m inside its edges."""
        p = np.linalg.solve(self.T_world_surface, np.array([xy[0], xy[1], self.z, 1.0]))[:2]
        return bool(abs(p[0]) <= self.size[0] / 2 - margin and abs(p[1]) <= self.size[1] / 2 - margin)


def object_mesh(kind: str):
    """The collision mesh (``trimesh.Trimesh``, in the object's frame) of an object kind: a
    built-in library object or a user object a scene or ``--library`` registered
    (:func:`cocoa_db.objects.find_object`). Raises :class:`~cocoa_db.errors.InvalidInput` for
    an unknown kind."""
    from cocoa_db.objects import find_object

    return find_object(kind).mesh


@dataclass(frozen=True)
class Scene:
    """Furniture, objects and the floor area of a scene (see the module docstring for the file).

    ``obstacles`` are the fixed parts; ``objects`` the movable library objects (they are
    obstacles too, except the one being grasped: :meth:`collision_obstacles`).
    """

    name: str                                     #: scene name
    bounds: np.ndarray                            #: (2, 2) [[x_min, x_max], [y_min, y_max]] the base may use, m
    obstacles: tuple = ()                         #: tuple of Obstacle: furniture and walls
    objects: tuple = ()                           #: tuple of SceneObject
    surfaces: Mapping = field(default_factory=dict)  #: name -> Surface
    targets: Mapping = field(default_factory=dict)   #: object name -> (4, 4) goal pose T_world_object
    poses: Mapping = field(default_factory=dict)     #: name -> (x, y, yaw) named base poses
    base_pose: tuple = (0.0, 0.0, 0.0)            #: default base pose (x, y, yaw), m, m, rad
    description: str = ""                         #: free text
    source: str = ""                              #: the file it came from
    user_objects: Mapping = field(default_factory=dict)  #: kind -> GraspObject: the scene's meshes and libraries

    def __post_init__(self):
        names = [o.name for o in self.obstacles] + [o.name for o in self.objects]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidInput(f"scene {self.name!r}: names must be unique among obstacles and objects, repeated: {dup}")
        b = np.asarray(self.bounds, dtype=float)
        if b.shape != (2, 2) or not np.all(np.isfinite(b)) or np.any(b[:, 1] <= b[:, 0]):
            raise InvalidInput(f"scene {self.name!r}: bounds must be [[x_min, x_max], [y_min, y_max]] with min < max, got {b.tolist()}")
        object.__setattr__(self, "bounds", b)

    # ----- look-ups ----------------------------------------------------------------------
    @property
    def object_names(self) -> tuple:
        return tuple(o.name for o in self.objects)

    @property
    def obstacle_names(self) -> tuple:
        return tuple(o.name for o in self.obstacles)

    def object(self, name: str) -> SceneObject:
        """The object called ``name``, or the only object of kind ``name``."""
        for o in self.objects:
            if o.name == name:
                return o
        of_kind = [o for o in self.objects if o.kind == name]
        if len(of_kind) == 1:
            return of_kind[0]
        raise InvalidInput(
            f"object must be one of the objects of scene {self.name!r} {list(self.object_names)}"
            + (f" (kind {name!r} is ambiguous: {[o.name for o in of_kind]})" if of_kind else "")
            + f", got {name!r}"
        )

    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise InvalidInput(f"obstacle must be one of the obstacles of scene {self.name!r} {list(self.obstacle_names)}, got {name!r}")

    def surface(self, name: str) -> Surface:
        if name not in self.surfaces:
            raise InvalidInput(f"surface must be one of the surfaces of scene {self.name!r} {sorted(self.surfaces)}, got {name!r}")
        return self.surfaces[name]

    def object_obstacle(self, name: str) -> Obstacle:
        """The object ``name`` as a mesh :class:`Obstacle` at its pose."""
        o = self.object(name)   # its pose checked when the scene was made (SceneObject)
        return Obstacle.of_checked(o.name, "mesh", (), o.T_world_object, mesh=object_mesh(o.kind))

    def collision_obstacles(self, exclude=(), include_objects: bool = True) -> tuple:
        """Obstacles ``(Obstacle, ...)`` for a :class:`~cocoa_db.collision.CollisionChecker`:
        the furniture and (unless ``include_objects=False``) the objects, without those named
        in ``exclude``."""
        exclude = set([exclude] if isinstance(exclude, str) else exclude)
        known = set(self.obstacle_names) | set(self.object_names)
        unknown = exclude - known
        if unknown:
            raise InvalidInput(f"exclude must name obstacles or objects of scene {self.name!r}, unknown: {sorted(unknown)}")
        out = [o for o in self.obstacles if o.name not in exclude]
        if include_objects:
            out += [self.object_obstacle(o.name) for o in self.objects if o.name not in exclude]
        return tuple(out)

    def T_world_base(self, pose=None) -> np.ndarray:
        """``(4, 4)`` base transform for a :class:`~cocoa_db.spatial.BasePose`, a pose
        ``(x, y, yaw)`` or a named pose (default: the scene's)."""
        if pose is None:
            pose = self.base_pose
        if isinstance(pose, BasePose):
            return pose.T_world_base
        if isinstance(pose, str):
            if pose not in self.poses:
                raise InvalidInput(f"pose must be one of the named poses of scene {self.name!r} {sorted(self.poses)}, got {pose!r}")
            pose = self.poses[pose]
        x, y, yaw = (float(v) for v in pose)
        return planar_transform(x, y, yaw)

    # ----- edits (scenes are immutable: these return new scenes) ----------------------------
    def with_object_pose(self, name: str, T_world_object) -> "Scene":
        """A copy with object ``name`` at ``T_world_object (4, 4)``."""
        o = self.object(name)
        objs = tuple(replace(x, T_world_object=np.asarray(T_world_object, dtype=float)) if x.name == o.name else x
                     for x in self.objects)
        return replace(self, objects=objs)

    def without_object(self, name: str) -> "Scene":
        """A copy without object ``name`` (e.g. once it is in the gripper)."""
        o = self.object(name)
        return replace(self, objects=tuple(x for x in self.objects if x.name != o.name))

    def with_object(self, name: str, kind: str, T_world_object) -> "Scene":
        """A copy with one more object."""
        object_mesh(kind)  # validates the kind
        return replace(self, objects=self.objects + (SceneObject(name, kind, np.asarray(T_world_object, dtype=float)),))

    def resting_pose(self, surface: str, kind: str, xy, yaw: float = 0.0, rpy=None) -> np.ndarray:
        """``(4, 4)`` pose of a ``kind`` object resting on ``surface`` at world ``xy (2,)``,
        turned by ``yaw`` about the vertical (or oriented by ``rpy``)."""
        s = self.surface(surface)
        if not s.contains(xy):
            raise InvalidInput(f"xy {list(map(float, xy))} is not on surface {surface!r} of scene {self.name!r}")
        return _rest_on(s.z, kind, xy, (0.0, 0.0, float(yaw)) if rpy is None else rpy)

    # ----- geometry summaries --------------------------------------------------------------
    def obstacle_aabbs(self, include_objects: bool = True) -> tuple[list, np.ndarray]:
        """Names and world AABBs ``(K, 2, 3)`` ([min, max] corners) of the collision obstacles."""
        obs = self.collision_obstacles(include_objects=include_objects)
        return [o.name for o in obs], np.array([obstacle_aabb(o) for o in obs]).reshape(-1, 2, 3)


_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])   # (8, 3) of a unit box


def obstacle_aabb(o: Obstacle) -> np.ndarray:
    """World axis-aligned bounding box ``(2, 3)`` of an obstacle."""
    if o.kind == "mesh":
        v = np.asarray(o.mesh.vertices, dtype=float)
    elif o.kind == "box":
        v = _BOX_CORNERS * (np.asarray(o.size, dtype=float) / 2)
    elif o.kind == "cylinder":
        r, L = o.size
        a = np.linspace(0, 2 * np.pi, 33)
        ring = np.c_[r * np.cos(a), r * np.sin(a)] / math.cos(math.pi / 32)
        v = np.vstack([np.c_[ring, np.full(len(a), z)] for z in (-L / 2, L / 2)])
    else:  # sphere
        r = o.size[0]
        return np.array([o.T_world_obstacle[:3, 3] - r, o.T_world_obstacle[:3, 3] + r])
    w = np.ascontiguousarray((v @ o.T_world_obstacle[:3, :3].T + o.T_world_obstacle[:3, 3]).T)   # (3, V): rows
    return np.array([w.min(axis=1), w.max(axis=1)])   # reduced along rows: ~4 us, not ~30 us down the columns


def _rest_on(z_surface: float, kind: str, xy, rpy) -> np.ndarray:
    mesh = object_mesh(kind)
    T = rpy_transform((float(xy[0]), float(xy[1]), 0.0), rpy)
    v = np.asarray(mesh.vertices, dtype=float) @ T[:3, :3].T
    T[2, 3] = z_surface - float(v[:, 2].min())
    return T


# ----- the YAML loader ---------------------------------------------------------------------------
def scene_names() -> tuple:
    """Names of the built-in scenes (files ``data/scenes/*.yaml``)."""
    return tuple(sorted(p.stem for p in _scene_dir().glob("*.yaml")))


def scene_path(name_or_path) -> Path:
    """Path of a built-in scene name or of a YAML file."""
    p = Path(os.fspath(name_or_path))
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise InvalidInput(f"scene file {str(p)!r} does not exist")
        return p
    cand = _scene_dir() / f"{p.name}.yaml"
    if not cand.is_file():
        raise InvalidInput(f"scene must be one of the built-in scenes {list(scene_names())} or a .yaml file, got {str(name_or_path)!r}")
    return cand


def load_scene(name_or_path) -> "Scene":
    """Load and validate a scene: a built-in name (``"shelf"``, ``"table_mugs"``,
    ``"apartment"``) or a path to a YAML file. Bad content raises
    :class:`~cocoa_db.errors.InvalidInput` naming the file, the entry and the key."""
    if isinstance(name_or_path, Scene):
        return name_or_path
    path = scene_path(name_or_path)
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InvalidInput(f"scene file {str(path)!r} is not valid YAML: {exc}") from None
    return parse_scene(doc, source=str(path))


_TOP_KEYS = {"name", "description", "bounds", "robot", "furniture", "obstacles", "objects", "targets", "poses",
             "library"}
_MESH_KEYS = {"mesh", "mass", "friction", "symmetry", "scale"}
_PRIMITIVE_KEYS = {"box", "cylinder", "sphere"}


class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def err(self, where: str, msg: str) -> InvalidInput:
        return InvalidInput(f"scene {self.source!r}, {where}: {msg}")

    def numbers(self, where: str, key: str, value, n: int | None, positive: bool = False) -> list:
        if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
            want = f"a list of {n} numbers" if n else "a list of numbers"
            raise self.err(where, f"{key} must be {want}, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.err(where, f"{key} must hold finite numbers, got {value!r}")
            if positive and v <= 0:
                raise self.err(where, f"{key} must hold numbers > 0, got {value!r}")
            out.append(float(v))
        return out

    def number(self, where: str, key: str, value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.err(where, f"{key} must be a finite number, got {value!r}")
        return float(value)

    def mapping(self, where: str, value, allowed: set) -> dict:
        if not isinstance(value, dict):
            raise self.err(where, f"must be a mapping, got {type(value).__name__}")
        extra = set(value) - allowed
        if extra:
            raise self.err(where, f"unknown keys {sorted(extra)}; allowed: {sorted(allowed)}")
        return value

    def name(self, where: str, entry: dict) -> str:
        n = entry.get("name")
        if not isinstance(n, str) or not n:
            raise self.err(where, f"needs a non-empty string 'name', got {n!r}")
        return n


def _pose(ctx: _Ctx, where: str, e: dict, z_default=None) -> tuple[np.ndarray, bool]:
    """Transform from ``xyz``+``rpy`` or ``xy``+``yaw``; second value True when z was given."""
    if "xyz" in e and "xy" in e:
        raise ctx.err(where, "give either xyz or xy, not both")
    if "rpy" in e and "yaw" in e:
        raise ctx.err(where, "give either rpy or yaw, not both")
    rpy = ctx.numbers(where, "rpy", e["rpy"], 3) if "rpy" in e else [0.0, 0.0, ctx.number(where, "yaw", e.get("yaw", 0.0))]
    if "xyz" in e:
        return rpy_transform(ctx.numbers(where, "xyz", e["xyz"], 3), rpy), True
    if "xy" in e:
        xy = ctx.numbers(where, "xy", e["xy"], 2)
        return rpy_transform([xy[0], xy[1], 0.0 if z_default is None else z_default], rpy), False
    raise ctx.err(where, "needs a position: xyz [x, y, z] or xy [x, y] (m)")


def _standing_z(kind: str, size) -> float:
    return {"box": size[2] / 2 if len(size) == 3 else 0.0, "cylinder": size[1] / 2 if len(size) == 2 else 0.0,
            "sphere": size[0]}[kind]


def _parse_obstacle(ctx: _Ctx, k: int, e) -> Obstacle:
    where = f"obstacles[{k}]"
    e = ctx.mapping(where, e, {"name", "xyz", "xy", "rpy", "yaw"} | _PRIMITIVE_KEYS)
    name = ctx.name(where, e)
    where = f"obstacle {name!r}"
    kinds = [p for p in _PRIMITIVE_KEYS if p in e]
    if len(kinds) != 1:
        raise ctx.err(where, f"needs exactly one shape key of {sorted(_PRIMITIVE_KEYS)} (box [x y z] full extents, "
                             f"cylinder [radius length], sphere [radius]), got {kinds}")
    kind = kinds[0]
    n = {"box": 3, "cylinder": 2, "sphere": 1}[kind]
    size = ctx.numbers(where, kind, e[kind], n, positive=True)
    T, has_z = _pose(ctx, where, e)
    if not has_z:
        if kind != "box" and kind != "cylinder" and kind != "sphere":  # pragma: no cover
            raise ctx.err(where, "needs xyz")
        R = T[:3, :3]
        if not np.allclose(R[:, 2], [0, 0, 1]):
            raise ctx.err(where, "an obstacle given by xy (standing on the floor) may only turn about z (yaw); use xyz and rpy")
        T[2, 3] = _standing_z(kind, size)
    return Obstacle(name, kind, tuple(size), T)


def _parse_furniture(ctx: _Ctx, k: int, e) -> tuple[list, dict]:
    where = f"furniture[{k}]"
    e = ctx.mapping(where, e, {"name", "type", "size", "xy", "yaw", "boards", "thickness"})
    name = ctx.name(where, e)
    where = f"furniture {name!r}"
    kind = e.get("type")
    if kind not in ("table", "shelf"):
        raise ctx.err(where, f"type must be one of ['table', 'shelf'], got {kind!r}")
    size = ctx.numbers(where, "size", e.get("size"), 3, positive=True)
    if "xy" not in e:
        raise ctx.err(where, "needs xy [x, y] (m)")
    x, y = ctx.numbers(where, "xy", e["xy"], 2)
    yaw = ctx.number(where, "yaw", e.get("yaw", 0.0))
    T0 = planar_transform(x, y, yaw)
    parts, surfaces = [], {}

    def part(pname, box, centre):
        T = T0 @ rpy_transform(centre)
        parts.append(Obstacle(f"{name}/{pname}", "box", tuple(float(b) for b in box), T))
        return T

    if kind == "table":
        if "boards" in e:
            raise ctx.err(where, "boards belongs to type shelf")
        L, W, H = size
        top = ctx.number(where, "thickness", e.get("thickness", 0.03))
        if not 0 < top < H:
            raise ctx.err(where, f"thickness must lie in (0, height {H}), got {top}")
        leg = 0.04
        if L < 2 * (leg + 0.05) or W < 2 * (leg + 0.05):
            raise ctx.err(where, f"size must be at least 0.18 x 0.18 m for the legs, got {size}")
        Tt = part("top", (L, W, top), (0, 0, H - top / 2))
        for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1)), start=1):
            part(f"leg_{i}", (leg, leg, H - top), (sx * (L / 2 - 0.05 - leg / 2), sy * (W / 2 - 0.05 - leg / 2), (H - top) / 2))
        Ts = Tt.copy()
        Ts[2, 3] = H
        surfaces[name] = Surface(name, f"{name}/top", float(H), Ts, (L, W))
    else:  # shelf, open towards its local +x
        W, D, H = size
        t = ctx.number(where, "thickness", e.get("thickness", 0.02))
        if not 0 < t < min(W, D) / 4:
            raise ctx.err(where, f"thickness must lie in (0, {min(W, D) / 4:g}), got {t}")
        boards = ctx.numbers(where, "boards", e.get("boards", []), None)
        if not boards:
            raise ctx.err(where, "a shelf needs boards: a list of board heights (top surface, m)")
        if sorted(boards) != boards or any(b <= t or b > H for b in boards):
            raise ctx.err(where, f"boards must be increasing heights in ({t}, {H}] m, got {boards}")
        part("back", (t, W, H), (-D / 2 + t / 2, 0, H / 2))
        part("side_left", (D, t, H), (0, W / 2 - t / 2, H / 2))
        part("side_right", (D, t, H), (0, -W / 2 + t / 2, H / 2))
        inner_w, inner_d = W - 2 * t, D - t
        for i, zb in enumerate(boards, start=1):
            Tb = part(f"board_{i}", (inner_d, inner_w, t), (t / 2, 0, zb - t / 2))
            Ts = Tb.copy()
            Ts[2, 3] = zb
            surfaces[f"{name}/board_{i}"] = Surface(f"{name}/board_{i}", f"{name}/board_{i}", float(zb), Ts, (inner_d, inner_w))
    return parts, surfaces


def _parse_placed(ctx: _Ctx, where: str, e: dict, surfaces: dict, kind: str) -> np.ndarray:
    if "surface" in e:
        s = e["surface"]
        if s not in surfaces:
            raise ctx.err(where, f"surface must name a surface {sorted(surfaces)}, got {s!r}")
        if "xyz" in e:
            raise ctx.err(where, "an object placed on a surface takes xy (and yaw or rpy), not xyz")
        if "xy" not in e:
            raise ctx.err(where, "needs xy [x, y] on its surface")
        xy = ctx.numbers(where, "xy", e["xy"], 2)
        if not surfaces[s].contains(xy):
            raise ctx.err(where, f"xy {xy} is not on surface {s!r}")
        if "rpy" in e and "yaw" in e:
            raise ctx.err(where, "give either rpy or yaw, not both")
        rpy = ctx.numbers(where, "rpy", e["rpy"], 3) if "rpy" in e else [0.0, 0.0, ctx.number(where, "yaw", e.get("yaw", 0.0))]
        return _rest_on(surfaces[s].z, kind, xy, rpy)
    if "xy" in e:
        raise ctx.err(where, "an object needs xyz, or surface: NAME with xy")
    T, _ = _pose(ctx, where, e)
    return T


def _base_pose(ctx: _Ctx, where: str, v) -> tuple:
    x, y, yaw = ctx.numbers(where, "base pose", v, 3)
    return (x, y, yaw)


def parse_scene(doc, source: str = "<dict>") -> "Scene":
    """Build a :class:`Scene` from the parsed YAML mapping ``doc`` (see the module docstring)."""
    ctx = _Ctx(source)
    doc = ctx.mapping("top level", doc, _TOP_KEYS)
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ctx.err("top level", f"name must be a non-empty string, got {name!r}")
    b = ctx.mapping("bounds", doc.get("bounds"), {"x", "y"}) if "bounds" in doc else None
    if b is None or set(b) != {"x", "y"}:
        raise ctx.err("bounds", "needs x: [x_min, x_max] and y: [y_min, y_max] (m)")
    bounds = np.array([ctx.numbers("bounds", "x", b["x"], 2), ctx.numbers("bounds", "y", b["y"], 2)])
    if np.any(bounds[:, 1] <= bounds[:, 0]):
        raise ctx.err("bounds", f"min must be below max, got {bounds.tolist()}")

    obstacles, surfaces = [], {}
    for k, e in enumerate(_list(ctx, doc, "furniture")):
        parts, surf = _parse_furniture(ctx, k, e)
        obstacles += parts
        surfaces.update(surf)
    plain = [_parse_obstacle(ctx, k, e) for k, e in enumerate(_list(ctx, doc, "obstacles"))]
    obstacles += plain
    # plain upright boxes are surfaces too (their top face), addressed by their name
    for o in plain:
        if o.kind == "box" and o.name not in surfaces and np.allclose(o.T_world_obstacle[:3, 2], [0, 0, 1]):
            Ts = o.T_world_obstacle.copy()
            Ts[2, 3] += o.size[2] / 2
            surfaces.setdefault(o.name, Surface(o.name, o.name, float(Ts[2, 3]), Ts, (o.size[0], o.size[1])))

    user = _user_libraries(ctx, doc)
    objects = []
    for k, e in enumerate(_list(ctx, doc, "objects")):
        where = f"objects[{k}]"
        e = ctx.mapping(where, e, {"name", "object", "surface", "xy", "xyz", "rpy", "yaw"} | _MESH_KEYS)
        oname = ctx.name(where, e)
        where = f"object {oname!r}"
        kind = _object_kind(ctx, where, e, user)
        objects.append(SceneObject(oname, kind, _parse_placed(ctx, where, e, surfaces, kind)))
    kinds = {o.name: o.kind for o in objects}

    targets = {}
    for k, e in enumerate(_list(ctx, doc, "targets")):
        where = f"targets[{k}]"
        e = ctx.mapping(where, e, {"name", "surface", "xy", "xyz", "rpy", "yaw"})
        tname = ctx.name(where, e)
        if tname not in kinds:
            raise ctx.err(where, f"name must be one of the scene's objects {sorted(kinds)}, got {tname!r}")
        targets[tname] = _parse_placed(ctx, f"target {tname!r}", e, surfaces, kinds[tname])

    poses = {}
    p = doc.get("poses", {}) or {}
    if not isinstance(p, dict):
        raise ctx.err("poses", f"must be a mapping name: [x, y, yaw], got {type(p).__name__}")
    for pname, v in p.items():
        poses[str(pname)] = _base_pose(ctx, f"poses.{pname}", v)
    robot = ctx.mapping("robot", doc.get("robot", {}) or {}, {"base"})
    base = _base_pose(ctx, "robot.base", robot["base"]) if "base" in robot else (0.0, 0.0, 0.0)

    try:
        scene = Scene(name=name, bounds=bounds, obstacles=tuple(obstacles), objects=tuple(objects),
                      surfaces=surfaces, targets=targets, poses=poses, base_pose=base,
                      description=str(doc.get("description", "")), source=source, user_objects=user)
    except InvalidInput as exc:
        raise InvalidInput(f"scene {source!r}: {exc}") from None
    for pname, (x, y, _) in list(poses.items()) + [("robot.base", base)]:
        if not (bounds[0, 0] <= x <= bounds[0, 1] and bounds[1, 0] <= y <= bounds[1, 1]):
            raise ctx.err(f"poses.{pname}" if pname != "robot.base" else pname,
                          f"({x}, {y}) lies outside the bounds {bounds.tolist()}")
    return scene


def _relative(ctx: _Ctx, value) -> Path:
    """A path from the scene file: relative ones are from the file's folder."""
    p = Path(os.fspath(value))
    if not p.is_absolute() and ctx.source not in ("", "<dict>"):
        p = Path(ctx.source).parent / p
    return p


def _user_libraries(ctx: _Ctx, doc: dict) -> dict:
    """The objects of the scene's ``library: FILE`` (or a list of files), registered by kind."""
    from cocoa_db.objects import register_object, ObjectLibrary

    libs = doc.get("library") or []
    libs = [libs] if isinstance(libs, str) else libs
    if not isinstance(libs, list) or not all(isinstance(x, str) and x for x in libs):
        raise ctx.err("library", f"must be an object library file (YAML or a mesh) or a list of them, got {libs!r}")
    user = {}
    for x in libs:
        try:
            lib = ObjectLibrary(_relative(ctx, x))
            for n in lib.names:
                user[n] = register_object(lib.load(n))
        except InvalidInput as exc:
            raise ctx.err("library", str(exc)) from None
    return user


def _object_kind(ctx: _Ctx, where: str, e: dict, user: dict) -> str:
    """The kind of an object entry: ``object: KIND`` (built-in, or from the scene's libraries), or
    a user mesh ``mesh: FILE`` (kind: ``object`` or the file's stem) with mass, friction, symmetry
    and scale; a mesh object joins ``user``."""
    from cocoa_db.objects import mesh_object, register_object

    kind = e.get("object")
    if "mesh" not in e:
        given = sorted(set(e) & (_MESH_KEYS - {"mesh"}))
        if given:
            raise ctx.err(where, f"{given} belong to a user mesh (mesh: FILE); a library object's come from its library")
        if not isinstance(kind, str):
            raise ctx.err(where, f"needs object: KIND (a built-in object such as {list(_BUILTIN_KINDS)} or one of the "
                                 f"scene's library), or mesh: FILE (a user mesh), got {kind!r}")
    elif kind is not None and not isinstance(kind, str):
        raise ctx.err(where, f"object must be a kind name for the mesh, got {kind!r}")
    try:
        if "mesh" in e:
            if not isinstance(e["mesh"], str) or not e["mesh"]:
                raise InvalidInput(f"mesh must be a mesh file path (relative to the scene file), got {e['mesh']!r}")
            obj = register_object(mesh_object(_relative(ctx, e["mesh"]), name=kind, mass=e.get("mass"),
                                              friction=e.get("friction"), symmetry=e.get("symmetry"),
                                              scale=e.get("scale", 1.0), where=f"mesh of {where}"))
            user[obj.name] = obj
            return obj.name
        object_mesh(kind)
    except InvalidInput as exc:   # keeps its type (InvalidMesh, UnknownObject), adds the scene and entry
        raise type(exc)(str(ctx.err(where, str(exc)))) from None
    return kind


def _list(ctx: _Ctx, doc: dict, key: str) -> list:
    v = doc.get(key, []) or []
    if not isinstance(v, list):
        raise ctx.err(key, f"must be a list, got {type(v).__name__}")
    return v

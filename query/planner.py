"""The query facade: one object that holds the robot, the scene and the databases, and answers
grasp, base-placement, navigation and arm-motion queries.

>>> from cocoa_db.query import Planner
>>> planner = Planner(robot, "db/", "apartment")          # robot: RobotModel or None (CoCoA)
>>> places = planner.base_poses("knife")                   # verified base placements, best first
>>> nav = planner.navigate(None, places.best.base_pose)    # from the current base pose
>>> planner.set_state(base_pose=nav.goal)
>>> grasp = planner.grasps("knife").best                   # valid grasps at the new base pose
>>> reach = planner.arm_motion("left_arm", None, grasp.q_pregrasp_arm)

State: ``planner.q (nv,)`` is the robot's configuration (default: the navigation configuration,
arms tucked, torso down) and ``planner.base_pose`` its ``(x, y, yaw)`` on the floor (default:
the scene's). Queries read them and never change them: call :meth:`set_state` (and the scene
edits :meth:`move_object`, :meth:`remove_object`, :meth:`add_object`) as the plans are
executed.

Databases in ``db_dir`` (opened read-only, on first use, once): ``grasp.<gripper>.<object>.h5``
for :meth:`grasps` and :meth:`base_poses` with an object, ``inverse_reachability.<arm>.h5`` for
:meth:`base_poses`, and optionally ``ik.<arm>.h5`` (the IK solver's settings). Navigation and
joint-goal arm motions need no database. A missing database raises
:class:`~cocoa_db.errors.DatabaseError` with the command that builds it; a failed query raises
:class:`~cocoa_db.errors.PlanningFailed` with a ``reason``.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from cocoa_db.collision import Obstacle
from cocoa_db.errors import DatabaseError, InvalidInput, PlanningFailed
from cocoa_db.query.arm_motion import (
    ArmCollisionModel, ArmMotionConfig, ArmPlan, ArmTemplate, load_roadmap, plan_arm_motion,
)
from cocoa_db.query.base_poses import (
    BasePlacementResult, BasePoseConfig, Stages, cell_values, clear_fraction, raise_if_empty, spread, uniform_candidates,
    verify_placements,
)
from cocoa_db import stores
from cocoa_db.query.grasps import GraspQueryConfig, GraspResult, find_grasps
from cocoa_db.query.navigation import (
    FloorMap, Footprint, FootprintChecker, NavigationConfig, NavigationPlan, navigation_configuration, plan_navigation,
)
from cocoa_db.scene import Scene, load_scene
from cocoa_db.spatial import BasePose, invert_transforms, planar_transform
from cocoa_db.stores.grasp import GraspTable
from cocoa_db.validate import check_array, check_choice, check_transforms

__all__ = ["Planner"]


@dataclass(frozen=True)
class _SharedShapeObstacle(Obstacle):
    """An :class:`~cocoa_db.collision.Obstacle` whose coal shape comes from its Planner's memo: the
    scene's copies of one mesh (five mugs) share one BVH, built once per Planner, not once per
    obstacle and checker (geometry only: the pose is the obstacle's own)."""

    memo: dict = field(default=None, compare=False, repr=False)

    def coal_shape(self, bv: str = "OBBRSS"):
        key = (self.kind, tuple(float(v) for v in self.size), id(self.mesh), bv if self.kind == "mesh" else None)
        hit = self.memo.get(key)
        if hit is None or hit[0] is not self.mesh:
            hit = self.memo[key] = (self.mesh, super().coal_shape(bv))
        return hit[1]


def _shares_shape(o: Obstacle, memo) -> _SharedShapeObstacle:
    """``o`` (validated when it was made) as a :class:`_SharedShapeObstacle` of ``memo``, its
    fields as they are (not validated again: the copy is in the cold path of every query)."""
    out = object.__new__(_SharedShapeObstacle)
    for f in fields(Obstacle):
        object.__setattr__(out, f.name, getattr(o, f.name))
    object.__setattr__(out, "memo", memo)
    return out


#: coal shapes of obstacle geometry shared by every Planner of the process: (kind, size, id(mesh),
#: a mesh's bounding volumes or None) -> (mesh, shape); the entry holds the mesh, so its id is not reused while it is kept
_SHAPES: OrderedDict = OrderedDict()
_MAX_SHAPES = 64           # a long-lived process (the service) keeps at most this many beyond its Planners


class _ShapeMemo(dict):
    """The Planners' :data:`_SHAPES` behind the dict interface :class:`_SharedShapeObstacle` uses
    (geometry only, immutable once built: a BVH of a mesh costs ~1-2 ms, a primitive µs)."""

    def get(self, key, default=None):
        hit = _SHAPES.get(key)
        if hit is None:
            return default
        _SHAPES.move_to_end(key)
        return hit

    def __setitem__(self, key, value):
        _SHAPES[key] = value
        while len(_SHAPES) > _MAX_SHAPES:
            _SHAPES.popitem(last=False)


_NO_FILE = ()   # the identity of what depends on the robot alone (no store)
_MAX_OPENINGS = 64   # gripper openings whose GripperParts a robot keeps (stores with many distinct preshapes)


def _robot_shared(robot) -> dict:
    """What every Planner of one robot model object shares (docs/queries.md, "Cold start"). Kept
    on the robot object itself, so it goes when the robot goes (in a WeakKeyDictionary the IK
    solvers and checkers, which hold the robot, would keep it alive)."""
    d = robot.__dict__.get("_planner_shared")
    if d is None:
        d = robot.__dict__.setdefault("_planner_shared", {})
    return d


def _shared(robot, key, ident, build, keep: int | None = None):
    """``build()``, once per robot model object, ``key`` and ``ident``: the file identity of the
    store it is built from (:func:`cocoa_db.stores.hdf5.file_identity`: a rebuild or an in-place
    write changes it, so the next Planner opens the new file), or :data:`_NO_FILE`. ``ident``
    None (a file changed in the last seconds, or missing): built for the caller alone.
    ``keep``: at most that many entries of this key's kind (``key[0]``), the oldest dropped."""
    if ident is None:
        return build()
    cache = _robot_shared(robot)
    hit = cache.get(key)
    if hit is None or hit[0] != ident:
        cache.pop(key, None)                  # re-inserted: the newest of its kind
        hit = cache[key] = (ident, build())
        if keep is not None:
            kind = [k for k in cache if k[0] == key[0]]
            for k in kind[: max(0, len(kind) - keep)]:
                del cache[k]
    return hit[1]


class _Replay:
    """An iterator's items, kept: every iteration replays those produced so far, then draws
    (and keeps) new ones from the source as far as it is consumed."""

    def __init__(self, source):
        self._source = source
        self._items: list = []
        self._done = False

    def __iter__(self):
        k = 0
        while True:
            if k < len(self._items):
                yield self._items[k]
                k += 1
                continue
            if self._done:
                return
            item = next(self._source, None)
            if item is None:
                self._done = True
                return
            self._items.append(item)


@dataclass
class _PlacementContext:
    robot: object
    arm: object
    ik: object
    torso_index: int | None
    q_rest: np.ndarray
    q_ref: np.ndarray
    footprint: FootprintChecker
    arm_checker: ArmCollisionModel
    full_checker: object
    max_approach_joint_step: float
    resolution: float
    floor_map: FloorMap
    floor_component: int
    discarded: int = 0       # candidates ruled out by the floor map before they were proposed

    def T_base_mount(self, q_rest) -> np.ndarray:
        return self.robot.frame_poses(q_rest, [self.arm.base_frame])[0]


class Planner:
    """Grasp, base-placement, navigation and arm-motion queries in one scene (module docstring).

    ``robot``: a :class:`~cocoa_db.robot.RobotModel` (None: the built-in CoCoA); ``db_dir``:
    the folder of the databases (None: only navigation and joint-goal motions); ``scene``: a
    built-in scene name, a YAML path or a :class:`~cocoa_db.scene.Scene`. ``q (nv,)`` and
    ``base_pose (x, y, yaw)`` set the initial state. ``library``: a user object library (YAML,
    or a mesh file) whose objects scenes may hold (:func:`cocoa_db.objects.use_library`). The configs set the defaults of each
    query; every query also takes a ``config`` for one call.
    """

    def __init__(self, robot=None, db_dir=None, scene="apartment", *, q=None, base_pose=None,
                 navigation: NavigationConfig = NavigationConfig(), arm_motion: ArmMotionConfig = ArmMotionConfig(),
                 grasp: GraspQueryConfig = GraspQueryConfig(), base: BasePoseConfig = BasePoseConfig(), library=None):
        if library is not None:   # user objects (a library YAML or a mesh file), known by kind to the scene and stores
            from cocoa_db.objects import use_library

            use_library(library)
        if robot is None:
            from cocoa_db.robot import load_robot

            robot = load_robot()
        self.robot = robot
        self.db_dir = None if db_dir is None else Path(db_dir)
        if self.db_dir is not None and not self.db_dir.is_dir():
            raise InvalidInput(f"db_dir must be an existing folder of databases, got {str(db_dir)!r}")
        for name, cfg, cls in (("navigation", navigation, NavigationConfig), ("arm_motion", arm_motion, ArmMotionConfig),
                               ("grasp", grasp, GraspQueryConfig), ("base", base, BasePoseConfig)):
            if not isinstance(cfg, cls):
                raise InvalidInput(f"{name} must be a {cls.__name__}, got {type(cfg).__name__}")
        self.navigation_config = navigation
        self.arm_motion_config = arm_motion
        self.grasp_config = grasp
        self.base_config = base
        self.q_navigation = navigation_configuration(robot)   #: (nv,) arms tucked, torso down
        self._scene: Scene = load_scene(scene)
        self._scene_version = 0
        self.q = self.q_navigation.copy() if q is None else check_array("q", q, (robot.nv,)).copy()
        self.base_pose = tuple(float(v) for v in (self._scene.base_pose if base_pose is None else
                                                  check_array("base_pose", base_pose, (3,))))
        self._footprint = Footprint.from_robot(robot, self.q_navigation)
        self._nav = None          # (version, clearance) -> (FootprintChecker, FloorMap)
        self._arm_checkers: OrderedDict = OrderedDict()
        self._full_checkers: dict = {}
        self._grasp_tables: dict = {}
        self._irm: dict = {}
        self._ik: dict = {}
        self._reach: dict = {}
        self._shapes = _ShapeMemo()       # (kind, size, id(mesh), bv) -> (mesh, coal shape), process-wide: _SHAPES
        self._obstacle_lists: dict = {}   # sorted excluded names -> the obstacles (_obstacles), this scene version
        self._obstacle_boxes: dict = {}   # obstacle name -> (2, 3) its world box (_aabbs), this scene version
        self._placement_cache: dict = {}   # grasp targets, candidate lists, clear fractions (scene-versioned keys)

    # ----- state -----------------------------------------------------------------------------
    @property
    def scene(self) -> Scene:
        return self._scene

    @property
    def T_world_base(self) -> np.ndarray:
        """``(4, 4)`` the robot's current base pose."""
        return planar_transform(*self.base_pose)

    @property
    def arm_names(self) -> tuple:
        return tuple(self.robot.manipulator_names)

    @property
    def footprint(self) -> Footprint:
        """The navigation footprint (boxes bounding the robot in its navigation configuration)."""
        return self._footprint

    @property
    def torso_index(self) -> int | None:
        """Index of the torso joint in the active vector (None without a torso group)."""
        return self._torso_index()

    def ik_solver(self, arm=None):
        """The (cached) IK solver of ``arm``: the ``ik.<arm>.h5`` settings when present, else ``arm.ik()``."""
        return self._ik_solver(self._arm(arm))

    def set_state(self, q=None, base_pose=None) -> None:
        """Set the robot's configuration ``q (nv,)`` and/or base pose ``(x, y, yaw)``."""
        if q is not None:
            self.q = check_array("q", q, (self.robot.nv,)).copy()
        if base_pose is not None:
            self.base_pose = tuple(float(v) for v in check_array("base_pose", base_pose, (3,)))

    def set_scene(self, scene) -> None:
        """Replace the scene (a name, a path or a Scene)."""
        self._scene = load_scene(scene)
        self._changed()

    def with_scene(self, scene=None, *, q=None, base_pose=None) -> "Planner":
        """A new Planner of ``scene`` (None: this one's) and state ``q (nv,)`` / ``base_pose (x, y, yaw)``
        (None: this one's) with the same robot, databases and configs, sharing this Planner's
        opened stores (grasp tables, inverse reachability maps, IK solvers: none depends on the
        scene). Its scene edits and state are its own."""
        p = Planner(self.robot, self.db_dir, self._scene if scene is None else scene,
                    q=self.q if q is None else q, base_pose=self.base_pose if base_pose is None else base_pose,
                    navigation=self.navigation_config, arm_motion=self.arm_motion_config,
                    grasp=self.grasp_config, base=self.base_config)
        p._grasp_tables, p._irm, p._ik, p._reach = self._grasp_tables, self._irm, self._ik, self._reach
        return p

    def move_object(self, name: str, T_world_object) -> None:
        """Put object ``name`` at ``T_world_object (4, 4)`` (e.g. where it was placed)."""
        self._scene = self._scene.with_object_pose(name, check_transforms("T_world_object", T_world_object))
        self._changed()

    def remove_object(self, name: str) -> None:
        """Take object ``name`` out of the scene (e.g. while it is in the gripper)."""
        self._scene = self._scene.without_object(name)
        self._changed()

    def add_object(self, name: str, kind: str, T_world_object) -> None:
        self._scene = self._scene.with_object(name, kind, check_transforms("T_world_object", T_world_object))
        self._changed()

    def _obstacles(self, exclude=()) -> list:
        """The scene's collision obstacles without ``exclude``, sharing coal shapes
        (:class:`_SharedShapeObstacle`); kept per ``exclude`` until the scene changes (a grasp
        query's arm and gripper checkers ask for the same list). The scene's obstacles are made
        once per scene version; a list without some is a filter of them."""
        key = tuple(sorted([exclude] if isinstance(exclude, str) else exclude))
        hit = self._obstacle_lists.get(key)
        if hit is None:
            full = self._obstacle_lists.get(())
            if full is None:
                full = self._obstacle_lists[()] = tuple(_shares_shape(o, self._shapes)
                                                        for o in self._scene.collision_obstacles())
            if set(key) - set(self._scene.obstacle_names) - set(self._scene.object_names):
                self._scene.collision_obstacles(exclude=key)   # raises, naming the unknown ones
            hit = self._obstacle_lists[key] = tuple(o for o in full if o.name not in key)
        return list(hit)

    def _aabbs(self, obstacles) -> np.ndarray:
        """``(K, 2, 3)`` the world boxes of ``obstacles`` (of :meth:`_obstacles`), each computed
        once per scene version (a mesh's are its vertices placed)."""
        from cocoa_db.scene import obstacle_aabb

        for o in obstacles:
            if o.name not in self._obstacle_boxes:
                self._obstacle_boxes[o.name] = obstacle_aabb(o)
        return np.array([self._obstacle_boxes[o.name] for o in obstacles]).reshape(-1, 2, 3)

    def _changed(self) -> None:
        self._scene_version += 1
        self._obstacle_lists.clear()
        self._obstacle_boxes.clear()
        self._nav = None
        self._arm_checkers.clear()
        self._full_checkers.clear()
        self._placement_cache.clear()

    # ----- helpers ---------------------------------------------------------------------------
    def _arm(self, arm):
        if arm is None:
            arm = self.robot.manipulator_names[0]
        if isinstance(arm, str):
            return self.robot.manipulator(arm)
        return arm

    def _T_base(self, T_world_base=None, base_pose=None) -> np.ndarray:
        """``(4, 4)`` the base pose a query uses: ``T_world_base (4, 4)``, or ``base_pose`` (a
        :class:`~cocoa_db.spatial.BasePose` or ``(3,)`` ``[x, y, yaw]``), or (neither) the current one."""
        if T_world_base is not None and base_pose is not None:
            raise InvalidInput("give T_world_base (4, 4) or base_pose (x, y, yaw), not both")
        if base_pose is not None:
            pose = base_pose if isinstance(base_pose, BasePose) else BasePose.from_array(base_pose)
            return pose.T_world_base
        if T_world_base is None:
            return self.T_world_base
        T = check_transforms("T_world_base", T_world_base)
        if T.shape != (4, 4):
            raise InvalidInput(f"T_world_base must be one (4, 4) transform (a floor pose goes in base_pose), got {T.shape}")
        return T

    def _ik_solver(self, arm):
        """The IK solver of ``arm``, shared by the robot's Planners (it depends on the arm and the
        ``ik.<arm>.h5`` settings only, and keeps no state between solves)."""
        if arm.name not in self._ik:
            path = None if self.db_dir is None else stores.ik.path(self.db_dir, arm.name)
            if path is not None and path.is_file():
                self._ik[arm.name] = _shared(self.robot, ("ik", arm, str(path)), stores.hdf5.file_identity(path),
                                             lambda: stores.ik.open(path, arm).solver(arm))
            else:
                self._ik[arm.name] = _shared(self.robot, ("ik", arm, None), _NO_FILE, arm.ik)
        return self._ik[arm.name]

    def _need_db(self, what: str):
        if self.db_dir is None:
            raise DatabaseError(f"{what} needs databases: create the Planner with db_dir=FOLDER "
                                f"(build them with `cocoa-db build all --out FOLDER`)")
        return self.db_dir

    def grasp_table(self, arm, kind: str) -> GraspTable:
        """The (cached) grasp store of ``arm``'s gripper (a name or the manipulator) for object
        kind ``kind``, opened lazily and checked against the object and the gripper's geometry."""
        arm = self._arm(arm)
        db = self._need_db("a grasp query")
        gripper = arm.gripper.name if arm.gripper is not None else arm.name
        others = [e.name for e in self.robot.end_effectors if e.name != gripper]
        path = stores.grasp.find(db, gripper, kind, others)
        if path not in self._grasp_tables:
            from cocoa_db.objects import find_object

            # shared by the robot's Planners (a lazy table reads each dataset once), checked
            # against this robot's gripper geometry when opened
            table = _shared(self.robot, ("grasp", arm, str(path)), stores.hdf5.file_identity(path),
                            lambda: self._open_grasp_table(path, arm))
            try:
                obj = find_object(kind)
            except InvalidInput:   # an object the library does not hold: nothing to check against
                obj = None
            if obj is not None:    # per Planner: the object library may change (Planner(library=...))
                table.check_object(obj)
            self._grasp_tables[path] = table
        return self._grasp_tables[path]

    def _open_grasp_table(self, path, arm) -> GraspTable:
        from cocoa_db.gripper import Gripper

        table = stores.grasp.open(path, lazy=True)   # a query reads a few of its datasets
        # the geometry decides, not the name: another robot's "left_gripper" is refused
        gripper = _shared(self.robot, ("gripper", arm), _NO_FILE, lambda: Gripper.from_robot(self.robot, arm.name))
        digest = _shared(self.robot, ("gripper_hash", arm), _NO_FILE, gripper.geometry_hash)   # ~0.1 ms each
        table.check_gripper(gripper, robot=self.robot, geometry_hash=digest)
        return table


    def _inverse_reachability(self, arm):
        if arm.name not in self._irm:
            db = self._need_db("a base placement query")
            path = stores.inverse_reachability.path(db, arm.name)
            if not path.is_file():
                raise DatabaseError(f"no inverse reachability database for {arm.name} in {str(db)!r} (expected "
                                    f"{path.name}); build it with `cocoa-db build all --manipulator {arm.name} --out {db}`")
            from cocoa_db.query.reachability import InverseReachabilityMap

            self._irm[arm.name] = _shared(self.robot, ("irm", arm, str(path)), stores.hdf5.file_identity(path),
                                          lambda: InverseReachabilityMap.load(path, robot=self.robot, manipulator=arm.name))
        return self._irm[arm.name]

    def _gripper_index(self, arm):
        names = getattr(arm, "gripper_joint_names", ())
        return [self.robot.active_joint_names.index(j) for j in names]

    def _torso_index(self):
        if "torso" in self.robot.srdf.groups:
            joints = self.robot.group_joint_names("torso")
            if joints:
                return self.robot.active_joint_names.index(joints[0])
        return None

    def arm_checker(self, arm, q_rest=None, T_world_base=None, *, ignore=(), touching=None,
                    reach_filter: bool = True, held=None) -> ArmCollisionModel:
        """The (cached) collision model of ``arm`` moving with the rest of the robot at
        ``q_rest`` and the base at ``T_world_base``; ``ignore``: objects left out; ``touching``:
        an object the gripper's links may touch; ``held``: ``(kind, T_tool_object)`` carried."""
        from cocoa_db.query.grasps import _gripper_links

        arm = self._arm(arm)
        q_rest = self.q if q_rest is None else np.asarray(q_rest, dtype=float)
        T = self._T_base(T_world_base)
        ignore = tuple(sorted([ignore] if isinstance(ignore, str) else ignore))
        held_key = None if held is None else (held[0], np.asarray(held[1], dtype=float).tobytes())
        key = (arm.name, q_rest.tobytes(), T.tobytes(), ignore, touching, reach_filter, held_key, self._scene_version)
        if key in self._arm_checkers:
            self._arm_checkers.move_to_end(key)
            return self._arm_checkers[key]
        allowed = [(link, touching) for link in _gripper_links(self.robot, arm)] if touching else []
        # the robot's part (its trimmed geometry, the cull's robot boxes) is the robot's Planners' own
        template = _shared(self.robot, ("arm_template", arm.name), _NO_FILE, lambda: ArmTemplate(self.robot, arm))
        obstacles = self._obstacles(ignore)
        ch = ArmCollisionModel(self.robot, arm, obstacles, q_rest, T, allowed_contacts=allowed, reach_filter=reach_filter,
                               held=held, template=template, aabbs=self._aabbs(obstacles))
        self._arm_checkers[key] = ch
        while len(self._arm_checkers) > 16:
            self._arm_checkers.popitem(last=False)
        return ch

    def gripper_checker(self, arm, preshape: float, target: str | None):
        """The (cached) gripper-only checker of ``arm``'s gripper at opening ``preshape`` against
        the scene without ``target``."""
        from cocoa_db.query.grasps import GripperChecker, GripperParts

        arm = self._arm(arm)
        key = ("gripper", arm.name, float(preshape), target, self._scene_version)
        if key not in self._full_checkers:
            # the gripper's links at this opening (and their sweeps) are the robot's Planners' own
            parts = _shared(self.robot, ("gripper_parts", arm.name, float(preshape)), _NO_FILE,
                            lambda: GripperParts(self.robot, arm, float(preshape), self._robot_checker()),
                            keep=_MAX_OPENINGS)
            obstacles = self._obstacles(() if target is None else (target,))
            self._full_checkers[key] = GripperChecker(self.robot, arm, float(preshape), obstacles, parts=parts,
                                                      aabbs=self._aabbs(obstacles))
        return self._full_checkers[key]

    def _robot_checker(self):
        """A :class:`~cocoa_db.collision.CollisionChecker` of the robot alone (its geometry
        placements), shared by the robot's Planners (no obstacles: nothing of the scene)."""
        if "robot" not in self._full_checkers:
            from cocoa_db.collision import CollisionChecker

            self._full_checkers["robot"] = _shared(self.robot, ("robot_checker",), _NO_FILE,
                                                   lambda: CollisionChecker(self.robot))
        return self._full_checkers["robot"]

    def full_checker(self, ignore=()):
        """A (cached) :class:`~cocoa_db.collision.CollisionChecker` of the whole robot and the scene
        without the objects in ``ignore``."""
        from cocoa_db.collision import CollisionChecker

        ignore = tuple(sorted([ignore] if isinstance(ignore, str) else ignore))
        if ignore not in self._full_checkers:
            self._full_checkers[ignore] = CollisionChecker(self.robot, self._obstacles(ignore))
        return self._full_checkers[ignore]

    def footprint_checker(self, clearance: float | None = None) -> tuple[FootprintChecker, FloorMap]:
        """The navigation footprint's checker and floor map for the current scene (cached)."""
        c = self.navigation_config.clearance if clearance is None else float(clearance)
        if self._nav is None or self._nav[0] != c:
            ch = FootprintChecker(self._footprint, self._scene.collision_obstacles(), self._scene.bounds, clearance=c,
                                  resolution=self.navigation_config.resolution)
            self._nav = (c, ch, FloorMap(ch, self.navigation_config.flood_cell))
        return self._nav[1], self._nav[2]

    # ----- queries ---------------------------------------------------------------------------
    def navigate(self, start, goal, *, seed: int = 0, planner: str | None = None,
                 config: NavigationConfig | None = None) -> NavigationPlan:
        """A collision-free base motion from ``start`` to ``goal`` (each ``(x, y, yaw)`` or a
        named pose of the scene; ``start=None``: the current base pose) with the robot in its
        navigation configuration (:mod:`cocoa_db.query.navigation`). ``planner`` overrides the
        config's (``"rrtconnect"``, ``"rrtstar"``, ...); ``seed`` seeds OMPL."""
        cfg = config or self.navigation_config
        if planner is not None:
            from dataclasses import replace

            cfg = replace(cfg, planner=planner)
        start = self.base_pose if start is None else start
        start = self._scene.poses[start] if isinstance(start, str) and start in self._scene.poses else start
        goal = self._scene.poses[goal] if isinstance(goal, str) and goal in self._scene.poses else goal
        for name, p in (("start", start), ("goal", goal)):
            if isinstance(p, str):
                raise InvalidInput(f"{name} must be (x, y, yaw) or a named pose of scene {self._scene.name!r} "
                                   f"{sorted(self._scene.poses)}, got {p!r}")
        checker, floor = self.footprint_checker(cfg.clearance)
        return plan_navigation(checker, start, goal, cfg, seed=seed, floor_map=floor)

    def arm_motion(self, arm, q_start, goal, *, seed: int = 0, T_world_base=None, base_pose=None, q=None, ignore=(),
                   touching: str | None = None, held=None, config: ArmMotionConfig | None = None) -> ArmPlan:
        """A collision-free motion of ``arm`` from ``q_start (n,)`` (None: its joints in ``q``)
        to ``goal``: a joint goal ``(n,)`` or a tool pose ``T_world_tool (4, 4)`` (solved by
        IK; every collision-free solution is a goal state, the closest first). The rest of the
        robot stays at ``q`` (default: the planner's state), the base at ``T_world_base (4, 4)`` or
        ``base_pose`` (:class:`~cocoa_db.spatial.BasePose` or ``(x, y, yaw)``; neither: the current one).
        ``ignore``: objects left out of the checks; ``touching``: an object the gripper's links
        may touch (the one being grasped); ``held``: ``(kind, T_tool_object (4, 4))`` an object
        carried in the gripper (take it out of the scene first, :meth:`remove_object`; for a
        :class:`~cocoa_db.query.grasps.Grasp` ``g``: ``(kind, inv(g.T_object_tool))``), checked
        against the scene and the robot while it moves."""
        cfg = config or self.arm_motion_config
        arm = self._arm(arm)
        q_rest = self.q if q is None else check_array("q", q, (self.robot.nv,))
        idx = list(arm.indices)
        q_start = q_rest[idx].copy() if q_start is None else check_array("q_start", q_start, (arm.dof,))
        q_rest = q_rest.copy()
        q_rest[idx] = q_start
        T = self._T_base(T_world_base, base_pose)
        checker = self.arm_checker(arm, q_rest, T, ignore=ignore, touching=touching, held=held)
        goal = np.asarray(goal, dtype=float)
        if goal.shape == (4, 4):
            goals = self._ik_goals(arm, check_transforms("goal", goal), q_rest, T, checker, q_start, cfg)
        elif goal.shape == (arm.dof,):
            goals = check_array("goal", goal, (arm.dof,))[None]
        else:
            raise InvalidInput(f"goal must be joint values ({arm.dof},) or a tool pose T_world_tool (4, 4), got shape {goal.shape}")
        # the parts that do not move are checked once, here
        ignore_all = tuple([ignore] if isinstance(ignore, str) else ignore) + ((touching,) if touching else ())
        full = self.full_checker(ignore_all)
        if full.in_collision(q_rest, T):
            pairs = full.colliding_pairs(q_rest, T)
            raise PlanningFailed(f"the robot's start configuration is in collision: {pairs[:4]}", reason="start_in_collision")
        roadmap = load_roadmap(self.db_dir, self.robot, arm) if cfg.planner == "roadmap" else None  # roadmap.<arm>.h5
        return plan_arm_motion(checker, q_start, goals, cfg, seed=seed, roadmap=roadmap)

    def _ik_goals(self, arm, T_world_tool, q_rest, T_world_base, checker, q_ref, cfg) -> np.ndarray:
        T_world_mount = T_world_base @ self.robot.frame_poses(q_rest, [arm.base_frame])[0]
        sols = self._ik_solver(arm).solve((invert_transforms(T_world_mount) @ T_world_tool)[None]).solutions(0)
        if len(sols) == 0:
            raise PlanningFailed(f"the tool pose is out of reach of {arm.name} from this base pose and torso height "
                                 f"(no IK solution)", reason="no_ik")
        sols = sols[np.argsort(np.linalg.norm(sols - q_ref, axis=1))]
        free = [q for q in sols if not checker.in_collision(q)]
        if not free:
            raise PlanningFailed(f"all {len(sols)} IK solutions of {arm.name} for the tool pose are in collision",
                                 reason="goal_in_collision")
        return np.array(free[: cfg.max_goal_solutions])

    def grasps(self, obj: str, T_world_base=None, arm=None, *, base_pose=None, q=None,
               config: GraspQueryConfig | None = None) -> GraspResult:
        """The valid grasps of object ``obj`` (a name in the scene), best first, each with its IK
        solutions (:mod:`cocoa_db.query.grasps`), the base at ``T_world_base (4, 4)`` or ``base_pose``
        (:class:`~cocoa_db.spatial.BasePose` or ``(x, y, yaw)``; neither: the current pose) and the
        rest of the robot at ``q``."""
        cfg = config or self.grasp_config
        t0 = time.perf_counter()
        arm = self._arm(arm)
        o = self._scene.object(obj)
        table = self.grasp_table(arm, o.kind)
        reach_map, ik = self._reachability_map(arm), self._ik_solver(arm)
        q_rest = self.q if q is None else check_array("q", q, (self.robot.nv,))
        T = self._T_base(T_world_base, base_pose)
        grip = self._gripper_index(arm)
        t_open = time.perf_counter() - t0

        def checker_for(preshape):
            qr = q_rest.copy()
            qr[grip] = preshape
            return self.arm_checker(arm, qr, T, touching=o.name)

        res = find_grasps(self.robot, arm, table, o.name, o.T_world_object, T, q_rest, checker_for, cfg,
                          q_ref=np.asarray(self.robot.q_home)[list(arm.indices)], ik=ik,
                          gripper_for=lambda preshape: self.gripper_checker(arm, preshape, o.name), reach_map=reach_map)
        res.stages["open_stores"] = t_open   # the grasp table, the reachability map, the IK solver (once per Planner)
        return res

    def _reachability_map(self, arm):
        """The (cached) reachability map of ``arm`` for ranking grasps, or None without its store
        (the ranking is an optimisation: the grasp query works without it). Opened lazily: the
        look-ups read the rows of the solution counts they need, not the 2-30 MB store."""
        if arm.name not in self._reach:
            path = None if self.db_dir is None else stores.reachability.path(self.db_dir, arm.name)
            if path is None or not path.is_file():
                self._reach[arm.name] = None
            else:
                from cocoa_db.query.reachability import ReachabilityMap

                # shared by the robot's Planners: the rows one has read serve the others
                self._reach[arm.name] = _shared(self.robot, ("reach", arm, str(path)), stores.hdf5.file_identity(path),
                                                lambda: ReachabilityMap.load(path, arm=arm, lazy=True))
        return self._reach[arm.name]

    def base_poses(self, target, arm=None, *, method: str = "inverse_reachability", seed: int = 0,
                   config: BasePoseConfig | None = None) -> BasePlacementResult:
        """Verified base placements ``(x, y, yaw, torso)`` from which ``arm`` reaches ``target``:
        an object name (its best grasps are the targets) or a tool pose ``T_world_tool (4, 4)``
        (:mod:`cocoa_db.query.base_poses`). ``method="uniform"`` samples OpenRAVE's uniform
        baseline instead of the database (seeded by ``seed``). With the floor map the current
        base pose must be clear (PlanningFailed ``"start_in_collision"``, as for :meth:`navigate`):
        the placements must be connected to it. ``result.stages``: the time per stage."""
        check_choice("method", method, ("inverse_reachability", "uniform"))
        cfg = config or self.base_config
        arm = self._arm(arm)
        t0 = time.perf_counter()
        st = Stages()
        if cfg.use_floor_map:
            self._check_start()
        targets, name, touching = self._placement_targets(arm, target, cfg)
        ctx = self._placement_context(arm, touching)
        st.lap("targets")
        if method == "inverse_reachability":
            irm = self._inverse_reachability(arm)
            cands = self._irm_candidates(irm, targets, cfg, ctx, arm, target)
        else:
            lo, hi = (0.0, 0.0)
            if ctx.torso_index is not None:
                lo, hi = float(self.robot.lower[ctx.torso_index]), float(self.robot.upper[ctx.torso_index])
            cands = self._uniform_candidates(targets, np.random.default_rng(seed), (lo, hi), cfg)
        return raise_if_empty(verify_placements(ctx, cands, cfg, t0, method, name, stages=st))

    def _check_start(self) -> None:
        """PlanningFailed ``"start_in_collision"`` when the robot's current base pose puts its
        navigation footprint within the clearance of an obstacle (the test :meth:`navigate` makes)."""
        checker, _ = self.footprint_checker()
        x, y, yaw = self.base_pose
        if checker.distance(x, y, yaw) <= checker.clearance:
            hit = checker.touching(x, y, yaw)
            raise PlanningFailed(
                f"the start pose ({x:.3f}, {y:.3f}, {yaw:.3f}) puts the robot's navigation footprint within "
                f"{checker.clearance:g} m of {', '.join(hit) if hit else 'an obstacle'}", reason="start_in_collision")

    def _placement_targets(self, arm, target, cfg):
        """``[(T_world_tool, grasp_index, T_world_pregrasp), ...]`` best first, a name, the touched
        object. An object's targets depend on the scene and the store only: cached."""
        if isinstance(target, str):
            o = self._scene.object(target)
            key = ("targets", arm.name, target, self._scene_version, cfg.max_grasps, self.grasp_config.approach_distance)
            hit = self._placement_cache.get(key)
            if hit is None:
                hit = self._keep(key, self._object_targets(arm, o, cfg))
            return hit, o.name, o.name
        T = check_transforms("target", target)
        if T.shape != (4, 4):
            raise InvalidInput(f"target must be an object name or a tool pose T_world_tool (4, 4), got shape {T.shape}")
        return [(T, None, None)], "pose", None

    def _object_targets(self, arm, o, cfg) -> list:
        """The tool poses of the best grasps of scene object ``o`` whose gripper and approach are
        clear of the scene, with their pregrasps."""
        table = self.grasp_table(arm, o.kind)
        if len(table) == 0:
            raise PlanningFailed(f"the grasp database {table.path.name} holds no grasp of {o.kind!r}", reason="no_grasp")
        d = self.grasp_config.approach_distance
        back = np.eye(4)
        back[:3, 3] = -d * table.approach_axis_tool / np.linalg.norm(table.approach_axis_tool)
        out = []
        for i in range(len(table)):
            T = o.T_world_object @ table.Ts_object_gripper[i]
            if self.gripper_checker(arm, float(table.preshape[i]), o.name).approach_clear(T, table.approach_axis_tool, d):
                out.append((T, i, T @ back if d > 0 else None))
                if len(out) >= cfg.max_grasps:
                    break
        if not out:
            raise PlanningFailed(f"every stored grasp of {o.name!r} puts the gripper into the scene", reason="no_grasp")
        return out

    def _placement_context(self, arm, touching) -> _PlacementContext:
        tor = self._torso_index()
        q_rest = self.q_navigation.copy()
        grip = self._gripper_index(arm)
        if touching is not None and grip:
            q_rest[grip] = self.q[grip]  # the gripper as it is now (open)
        footprint, floor = self.footprint_checker()
        ch = self.arm_checker(arm, q_rest, np.eye(4), touching=touching, reach_filter=False)
        full = self.full_checker(ignore=() if touching is None else (touching,))
        here = floor.component(self.base_pose[0], self.base_pose[1])
        q_ref = np.asarray(self.robot.q_home)[list(arm.indices)]  # the working posture, not the folded tuck
        return _PlacementContext(self.robot, arm, self._ik_solver(arm), tor, q_rest, q_ref,
                                 footprint, ch, full, self.grasp_config.max_approach_joint_step,
                                 self.grasp_config.resolution, floor, here if here > 0 else None)

    def _clear_fraction(self):
        """The floor map's clear fraction per cell (:func:`~cocoa_db.query.base_poses.clear_fraction`), cached."""
        checker, floor = self.footprint_checker()
        key = ("clear_fraction", id(floor))
        hit = self._placement_cache.get(key)
        if hit is None or hit[0] is not floor:
            hit = self._keep(key, (floor, clear_fraction(floor, checker)))
        return hit[1]

    def _irm_candidates(self, irm, targets, cfg, ctx, arm, target):
        """The database's base poses for the targets (best grasp first), each scored by the
        database's weight times the floor map's clear fraction at its cell (so the distribution
        knows the scene, with or without the map's mask), best first, spread apart. With the floor
        map (``use_floor_map``) the poses on unusable floor are dropped (counted as discarded).
        The list depends on the scene, the store and the config only: it is kept and replayed
        (and extended as far as a query needs), so a repeated query starts verifying at once."""
        T_key = target if isinstance(target, str) else np.asarray(target, dtype=float).tobytes()
        key = ("irm", arm.name, T_key, self._scene_version, ctx.floor_component if cfg.use_floor_map else None,
               cfg.use_floor_map, cfg.pool, cfg.candidates_per_target, cfg.spread_xy, cfg.spread_yaw, cfg.max_grasps)
        replay = self._placement_cache.get(key)
        if replay is None:
            replay = self._keep(key, _Replay(self._irm_stream(irm, targets, cfg, ctx)))
        try:
            for pose, score, k, discarded in replay:
                ctx.discarded = discarded
                yield pose, score, targets[k]
        except GeneratorExit:       # the query stopped drawing: the list stays kept
            raise
        except BaseException:
            self._placement_cache.pop(key, None)   # a list cut short by an error is not kept
            raise

    def _keep(self, key, value):
        """Keep ``value`` in the placement cache, the oldest entries dropped beyond 64 (tool-pose
        targets differ from query to query)."""
        self._placement_cache[key] = value
        while len(self._placement_cache) > 64:
            self._placement_cache.pop(next(iter(self._placement_cache)))
        return value

    def _irm_stream(self, irm, targets, cfg, ctx):
        """``(pose (4,), score, target index, discarded so far)`` in the order to try them."""
        frac = self._clear_fraction()
        discarded = 0
        for k in range(len(targets)):
            try:
                bp = irm.base_poses(targets[k][0], n=max(cfg.pool, cfg.candidates_per_target))
            except PlanningFailed:
                continue
            poses = bp.poses
            scores = bp.scores * cell_values(ctx.floor_map, frac, poses[:, 0], poses[:, 1])
            if cfg.use_floor_map:
                ok = ctx.floor_map.free(poses[:, 0], poses[:, 1], ctx.floor_component)
                discarded += int((~ok).sum())
                poses, scores = poses[ok], scores[ok]
            order = np.argsort(-scores, kind="stable")
            poses, scores = poses[order], scores[order]
            for i in spread(poses, cfg.candidates_per_target, cfg.spread_xy, cfg.spread_yaw):
                yield poses[i], float(scores[i]), k, discarded

    def _uniform_candidates(self, targets, rng, torso_range, cfg):
        k = 0
        while True:
            T_tool, g, T_pre = targets[k % len(targets)]
            yield uniform_candidates(T_tool, rng, 1, torso_range)[0], 0.0, (T_tool, g, T_pre)
            k += 1

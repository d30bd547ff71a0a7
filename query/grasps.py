"""Valid grasps in a scene: grasp database x IK x collision, approach clear (thesis Sections 4.3, 5.1).

What OpenRAVE's ``computeValidGrasps`` did, batched: the stored grasps of the object (best
first) become tool poses in the world (``T_world_tool = T_world_object @ T_object_gripper``),
then in the arm's mount frame at the robot's base pose and torso height; the analytic IK solves
a chunk of them at once (all solutions over the free joint), and each grasp is kept when

1. one of its IK solutions (the closest to the reference arm configuration, by default the
   arm's home posture, first) is free of
   collisions with the scene and the robot itself, the gripper open at the grasp's preshape;
   the gripper's links may touch the object being grasped (the grasp database simulated that
   contact), the arm's other links may not;
2. the *approach* is clear: the pregrasp pose, ``approach_distance`` back along the tool's
   approach axis, has a collision-free IK solution close to the grasp's (every joint within
   ``max_approach_joint_step``), and the straight joint-space motion between the two is clear
   at every ``resolution`` rad.

It stops after ``max_grasps`` valid grasps. Every result names the counts of what was
rejected and why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cocoa_db.errors import DatabaseError, InvalidInput, PlanningFailed
from cocoa_db.spatial import invert_transforms, rows_to_transforms
from cocoa_db.validate import check_positive

__all__ = ["GraspQueryConfig", "Grasp", "GraspResult", "GraspTable", "GripperChecker", "grasp_store_path", "find_grasps"]

GRASP_FORMAT, GRASP_VERSION = "cocoa-db/grasp", 1


@dataclass(frozen=True)
class GraspQueryConfig:
    """Settings of :func:`find_grasps`."""

    #: valid grasps to return at most, best first (default 5; OpenRAVE's returnnum)
    max_grasps: int = 5
    #: stored grasps to test at most (None: all of them)
    max_tested: int | None = None
    #: distance of the pregrasp behind the grasp along the tool's approach axis, m (default 0.08)
    approach_distance: float = 0.08
    #: IK solutions tried per grasp, closest to the reference configuration first (default 16)
    max_solutions: int = 16
    #: largest joint change between the pregrasp and the grasp solutions, rad (default 0.6)
    max_approach_joint_step: float = 0.6
    #: spacing of the approach motion's collision checks, rad (default 0.01)
    resolution: float = 0.01
    #: grasps solved per IK batch (default 32)
    chunk: int = 32

    def __post_init__(self):
        for name in ("max_grasps", "max_solutions", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInput(f"GraspQueryConfig.{name} must be a positive integer, got {v!r}")
        if self.max_tested is not None and (not isinstance(self.max_tested, (int, np.integer)) or self.max_tested < 1):
            raise InvalidInput(f"GraspQueryConfig.max_tested must be a positive integer or None, got {self.max_tested!r}")
        check_positive("GraspQueryConfig.approach_distance", self.approach_distance, strict=False)
        check_positive("GraspQueryConfig.max_approach_joint_step", self.max_approach_joint_step)
        check_positive("GraspQueryConfig.resolution", self.resolution)


@dataclass
class Grasp:
    """One valid grasp with its IK solutions.

    Poses ``(4, 4)``: ``T_world_tool`` (the grasp), ``T_world_pregrasp`` (the approach's
    start), ``T_object_tool`` (as stored). ``q_arm``/``q_pregrasp_arm`` ``(n,)`` the arm's
    joints there; ``q``/``q_pregrasp`` ``(nv,)`` the whole robot (gripper open at
    ``preshape``); ``finger_values (F,)`` the gripper when closed on the object.
    """

    object: str
    arm: str
    index: int                    #: row in the grasp database (0 = its best)
    T_world_tool: np.ndarray
    T_world_pregrasp: np.ndarray
    T_object_tool: np.ndarray
    q_arm: np.ndarray
    q_pregrasp_arm: np.ndarray
    q: np.ndarray
    q_pregrasp: np.ndarray
    preshape: float
    finger_values: np.ndarray
    epsilon: float
    robustness: float
    volume: float
    standoff: float
    T_world_base: np.ndarray = field(repr=False, default=None)

    def summary(self) -> dict:
        from cocoa_db.spatial import transforms_to_rows

        return {"object": self.object, "arm": self.arm, "index": self.index,
                "T_world_tool": transforms_to_rows(self.T_world_tool).round(5).tolist(),
                "q_arm": self.q_arm.round(5).tolist(), "q_pregrasp_arm": self.q_pregrasp_arm.round(5).tolist(),
                "preshape": round(float(self.preshape), 5), "finger_values": self.finger_values.round(5).tolist(),
                "epsilon": round(float(self.epsilon), 6), "robustness": round(float(self.robustness), 4),
                "standoff": round(float(self.standoff), 4)}


@dataclass
class GraspResult:
    """The valid grasps of one query, best first, and what was rejected."""

    object: str
    arm: str
    grasps: list
    tested: int                 #: stored grasps tested
    stored: int                 #: grasps in the database
    rejected: dict              #: reason -> count: "unreachable", "gripper_in_collision", "no_ik", "in_collision",
                                #: "approach_no_ik", "approach_blocked"
    time: float                 #: s
    database: str               #: the grasp store read

    @property
    def best(self) -> Grasp:
        return self.grasps[0]

    def __len__(self) -> int:
        return len(self.grasps)

    def __iter__(self):
        return iter(self.grasps)

    def summary(self) -> dict:
        return {"object": self.object, "arm": self.arm, "valid": len(self.grasps), "tested": self.tested,
                "stored": self.stored, "rejected": dict(self.rejected), "time_s": round(self.time, 4),
                "database": self.database, "grasps": [g.summary() for g in self.grasps]}


@dataclass
class GraspTable:
    """The grasps of one store (``G`` rows, best first)."""

    path: Path
    kind: str                   #: object name the store was built for
    gripper: str                #: gripper name
    Ts_object_tool: np.ndarray  #: (G, 4, 4)
    preshape: np.ndarray        #: (G,)
    finger_values: np.ndarray   #: (G, F)
    epsilon: np.ndarray
    robustness: np.ndarray
    volume: np.ndarray
    standoff: np.ndarray
    approach_axis_tool: np.ndarray  #: (3,) the tool-frame axis the gripper approaches along
    mesh_hash: str = ""         #: the object's mesh hash the grasps were computed for

    def check_object(self, obj) -> None:
        """Raise :class:`~cocoa_db.errors.StaleDatabase` when the library object ``obj``
        (a :class:`~cocoa_db.objects.GraspObject`) is not the one these grasps were computed for."""
        from cocoa_db.errors import StaleDatabase

        now = getattr(obj, "mesh_hash", "")
        name = getattr(obj, "name", self.kind)
        if (self.mesh_hash and now and self.mesh_hash != now) or name != self.kind:
            raise StaleDatabase(f"{self.path} holds grasps of {self.kind!r} computed for another mesh than the object "
                                f"library's {name!r} (mesh hash {self.mesh_hash}, the library's is {now}); rebuild it with "
                                f"`cocoa-db build grasp --object {name} --out {self.path.parent}`")

    def __len__(self) -> int:
        return len(self.epsilon)

    @classmethod
    def load(cls, path) -> "GraspTable":
        from cocoa_db import store

        with store.open_store(path, format=GRASP_FORMAT, format_version=GRASP_VERSION) as s:
            a = s.attrs
            rows = np.asarray(s["T_object_gripper"], dtype=float)
            G = len(rows)
            obj = a.get("object", {}) or {}
            grip = a.get("gripper", {}) or {}

            def get(name, shape):
                return np.asarray(s[name], dtype=float) if name in s.names() else np.zeros(shape)

            return cls(
                path=Path(path), kind=str(obj.get("name", Path(path).stem.split(".")[-1])),
                gripper=str(grip.get("name", "")), Ts_object_tool=rows_to_transforms(rows) if G else np.zeros((0, 4, 4)),
                preshape=get("preshape", (G,)), finger_values=get("finger_values", (G, 0)), epsilon=get("epsilon", (G,)),
                robustness=get("robustness", (G,)), volume=get("volume", (G,)), standoff=get("standoff", (G,)),
                approach_axis_tool=np.asarray(a.get("approach_axis_tool", [1.0, 0.0, 0.0]), dtype=float),
                mesh_hash=str(obj.get("mesh_hash", "")),
            )


def grasp_store_path(db_dir, gripper: str, kind: str) -> Path:
    """``DB_DIR/grasp.<gripper>.<object>.h5``."""
    return Path(db_dir) / f"grasp.{gripper}.{kind}.h5"


def find_grasp_store(db_dir, gripper: str, kind: str, other_grippers=()) -> Path:
    """The grasp store of ``kind`` for ``gripper``, else for one of ``other_grippers`` (identical
    grippers share grasps: the poses are of the tool frame). Raises DatabaseError naming the
    build command when there is none."""
    for g in (gripper, *other_grippers):
        p = grasp_store_path(db_dir, g, kind)
        if p.is_file():
            return p
    raise DatabaseError(f"no grasp database for object {kind!r} and gripper {gripper!r} in {str(db_dir)!r} "
                        f"(expected {grasp_store_path(db_dir, gripper, kind).name}); build it with "
                        f"`cocoa-db build grasp --object {kind} --out {db_dir}`")


def _gripper_links(robot, arm) -> tuple:
    if arm.gripper is None:
        return ()
    g = robot.srdf.groups.get(arm.gripper.group, {})
    links = list(g.get("links", []))
    if arm.gripper.parent_link not in links:
        links.append(arm.gripper.parent_link)
    return tuple(links)


class GripperChecker:
    """The gripper alone (its links' collision primitives at an opening ``preshape``), placed by
    tool poses ``T_world_tool``, against scene obstacles (OpenRAVE's CheckEndEffectorCollision)."""

    def __init__(self, robot, arm, preshape: float, obstacles):
        import coal

        from cocoa_db.collision import CollisionChecker
        from cocoa_db.scene import obstacle_aabb

        links = set(_gripper_links(robot, arm))
        q = np.array(robot.q_home, dtype=float)
        for j in getattr(arm, "gripper_joint_names", ()):
            q[robot.active_joint_names.index(j)] = preshape
        T_base_tool = robot.frame_poses(q, [arm.tool_frame])[0]
        T_tool_base = invert_transforms(T_base_tool)
        gobjs = robot.collision_model.geometryObjects
        self.shapes, self.T_tool_geom, self.radius = [], [], []
        for k, (name, shape, T) in enumerate(CollisionChecker(robot).geometry_placements(q)):
            if robot.model.frames[gobjs[k].parentFrame].name in links:
                self.shapes.append(shape)
                Tt = T_tool_base @ T
                self.T_tool_geom.append(Tt)
                shape.computeLocalAABB()
                a = shape.aabb_local
                self.radius.append(float(np.linalg.norm(np.abs(np.c_[a.min_, a.max_]).max(axis=1))) + float(np.linalg.norm(Tt[:3, 3])))
        self.reach = max(self.radius) if self.radius else 0.0
        self.obstacles = tuple(obstacles)
        self._obs = [(o.coal_shape(), _tf(coal, o.T_world_obstacle)) for o in self.obstacles]
        self._aabb = np.array([obstacle_aabb(o) for o in self.obstacles]).reshape(-1, 2, 3)
        self._coal = coal
        self._req = coal.CollisionRequest()
        self._req.enable_contact = True  # coal misses shallow cylinder contacts without it (see cocoa_db.collision)
        self._res = coal.CollisionResult()

    def in_collision(self, T_world_tool) -> bool:
        """Whether the gripper at ``T_world_tool (4, 4)`` touches an obstacle."""
        p = T_world_tool[:3, 3]
        a = self._aabb
        if len(a) == 0:
            return False
        gap = np.linalg.norm(np.maximum(np.maximum(a[:, 0] - p, p - a[:, 1]), 0.0), axis=1)
        near = np.flatnonzero(gap <= self.reach)
        if len(near) == 0:
            return False
        coal = self._coal
        for shape, T in zip(self.shapes, self.T_tool_geom):
            tf = _tf(coal, T_world_tool @ T)
            for k in near:
                self._res.clear()
                if coal.collide(shape, tf, self._obs[k][0], self._obs[k][1], self._req, self._res):
                    return True
        return False

    def approach_clear(self, T_world_tool, approach_axis, distance: float, step: float = 0.01) -> bool:
        """The gripper clear at the grasp and at every ``step`` m back along ``approach_axis (3,)``
        (tool frame) up to ``distance``."""
        n = max(1, int(np.ceil(distance / step))) if distance > 0 else 0
        axis = np.asarray(approach_axis, dtype=float) / np.linalg.norm(approach_axis)
        for i in [0] + list(range(n, 0, -1)):
            T = np.asarray(T_world_tool, dtype=float).copy()
            T[:3, 3] -= (T[:3, :3] @ axis) * (distance * i / n if n else 0.0)
            if self.in_collision(T):
                return False
        return True


def _tf(coal, T):
    tf = coal.Transform3s()
    tf.setRotation(np.ascontiguousarray(T[:3, :3]))
    tf.setTranslation(np.ascontiguousarray(T[:3, 3]))
    return tf


def find_grasps(robot, arm, table: GraspTable, object_name: str, T_world_object, T_world_base, q_rest, checker_for,
                config: GraspQueryConfig = GraspQueryConfig(), q_ref=None, ik=None, gripper_for=None) -> GraspResult:
    """The valid grasps of ``object_name`` (at ``T_world_object (4, 4)``) by ``arm``, the robot at
    ``T_world_base (4, 4)`` in configuration ``q_rest (nv,)`` (torso, other arm).

    ``checker_for(preshape) -> ArmCollisionModel``: the arm's collision model with the gripper
    at that opening and the gripper's links allowed to touch the object (the Planner caches
    them); ``gripper_for(preshape) -> GripperChecker`` (optional): the gripper alone against
    the scene without the object, tested first along the approach (cheap, before any IK). ``q_ref (n,)``: solutions closest to it first (default: the arm in ``q_rest``).
    Raises :class:`~cocoa_db.errors.PlanningFailed` (``"no_grasp"``, ``"no_ik"``,
    ``"in_collision"``, ``"approach_blocked"``) when none is valid.
    """
    t0 = time.perf_counter()
    ik = ik or arm.ik()
    idx_arm = list(arm.indices)
    q_rest = np.asarray(q_rest, dtype=float)
    q_ref = q_rest[idx_arm] if q_ref is None else np.asarray(q_ref, dtype=float)
    G = len(table)
    rejected = {"unreachable": 0, "gripper_in_collision": 0, "no_ik": 0, "in_collision": 0, "approach_no_ik": 0,
                "approach_blocked": 0}
    if G == 0:
        raise PlanningFailed(f"the grasp database {table.path.name} holds no force-closure grasp of {table.kind!r}",
                             reason="no_grasp")
    # tool poses in the world and in the arm's mount frame
    Ts_world_tool = np.asarray(T_world_object) @ table.Ts_object_tool
    T_base_mount = robot.frame_poses(q_rest, [arm.base_frame])[0]
    T_mount_world = invert_transforms(np.asarray(T_world_base) @ T_base_mount)
    Ts_mount_tool = T_mount_world @ Ts_world_tool
    back = np.eye(4)
    back[:3, 3] = -config.approach_distance * table.approach_axis_tool / np.linalg.norm(table.approach_axis_tool)
    Ts_mount_pre = Ts_mount_tool @ back
    # cheap reach test: the tool within the arm's reach of its shoulder (mount frame)
    shoulder = arm.shoulder_point()
    centre = np.zeros(3) if shoulder is None else shoulder
    reach = arm.reach() if shoulder is not None else arm.chain_length() + 0.3
    ok = np.linalg.norm(Ts_mount_tool[:, :3, 3] - centre, axis=1) <= reach + 1e-6
    order = np.arange(G)
    if config.max_tested is not None:
        order = order[: config.max_tested]
    cand = order[ok[order]]
    out = []
    last = -1  # the last stored grasp examined
    for start in range(0, len(cand), config.chunk):
        chunk = cand[start:start + config.chunk]
        res = ik.solve(Ts_mount_tool[chunk])
        res_pre = ik.solve(Ts_mount_pre[chunk]) if config.approach_distance > 0 else None
        for i, g in enumerate(chunk):
            last = int(g)
            sols = res.solutions(i)
            if len(sols) == 0:
                rejected["no_ik"] += 1
                continue
            if gripper_for is not None and not gripper_for(float(table.preshape[g])).approach_clear(
                    Ts_world_tool[g], table.approach_axis_tool, config.approach_distance):
                rejected["gripper_in_collision"] += 1
                continue
            checker = checker_for(float(table.preshape[g]))
            sols = sols[np.argsort(np.linalg.norm(sols - q_ref, axis=1))][: config.max_solutions]
            q_g = next((q for q in sols if not checker.in_collision(q)), None)
            if q_g is None:
                rejected["in_collision"] += 1
                continue
            if res_pre is not None:
                pre = res_pre.solutions(i)
                if len(pre):
                    step = np.abs(pre - q_g).max(axis=1)
                    pre = pre[step <= config.max_approach_joint_step]
                if len(pre) == 0:
                    rejected["approach_no_ik"] += 1
                    continue
                pre = pre[np.argsort(np.abs(pre - q_g).max(axis=1))][: config.max_solutions]
                q_p = next((q for q in pre if not checker.in_collision(q)
                            and checker.segment_valid(q, q_g, config.resolution)), None)
                if q_p is None:
                    rejected["approach_blocked"] += 1
                    continue
            else:
                q_p = q_g
            q_full = checker.q_rest.copy()
            q_full[idx_arm] = q_g
            q_pre_full = checker.q_rest.copy()
            q_pre_full[idx_arm] = q_p
            out.append(Grasp(
                object=object_name, arm=arm.name, index=int(g), T_world_tool=Ts_world_tool[g],
                T_world_pregrasp=Ts_world_tool[g] @ back, T_object_tool=table.Ts_object_tool[g], q_arm=q_g.copy(),
                q_pregrasp_arm=q_p.copy(), q=q_full, q_pregrasp=q_pre_full, preshape=float(table.preshape[g]),
                finger_values=np.asarray(table.finger_values[g], dtype=float), epsilon=float(table.epsilon[g]),
                robustness=float(table.robustness[g]), volume=float(table.volume[g]), standoff=float(table.standoff[g]),
                T_world_base=np.asarray(T_world_base, dtype=float).copy(),
            ))
            if len(out) >= config.max_grasps:
                break
        if len(out) >= config.max_grasps:
            break
    if len(out) < config.max_grasps or last < 0:
        last = int(order[-1])  # everything was examined
    examined = order[order <= last]
    tested = len(examined)
    rejected["unreachable"] = int((~ok[examined]).sum())
    result = GraspResult(object_name, arm.name, out, tested, G, rejected, time.perf_counter() - t0, str(table.path))
    if not out:
        main = max(("no_ik", "in_collision", "approach_no_ik", "approach_blocked", "unreachable", "gripper_in_collision"),
                   key=lambda k: rejected[k])
        reason = {"approach_no_ik": "approach_blocked", "unreachable": "no_ik", "gripper_in_collision": "in_collision"}.get(main, main)
        raise PlanningFailed(
            f"no valid grasp of {object_name!r} for {arm.name} among {tested} stored grasps: " +
            ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in rejected.items() if v), reason=reason)
    return result

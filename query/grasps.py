"""Valid grasps in a scene: grasp database x IK x collision, approach clear (thesis Sections 4.3, 5.1).

What OpenRAVE's ``computeValidGrasps`` did, batched: the stored grasps of the object (best
first) become tool poses in the world (``T_world_tool = T_world_object @ T_object_gripper``),
then in the arm's mount frame at the robot's base pose and torso height; those the arm's
reachability map holds reachable are tested first (a look-up, :func:`_ranked`), the gripper
alone is checked along the approach before any IK, the analytic IK solves a chunk of grasps and
their pregrasps at once (on the free-joint grid), and each grasp is kept when

1. one of its IK solutions (the closest to the reference arm configuration, by default the
   arm's home posture, first) is free of
   collisions with the scene and the robot itself, the gripper open at the grasp's preshape;
   the gripper's links may touch the object being grasped (the grasp database simulated that
   contact), the arm's other links may not;
2. the *approach* is clear: the pregrasp pose, ``approach_distance`` back along the tool's
   approach axis, has a collision-free IK solution close to the grasp's (every joint within
   ``max_approach_joint_step``), and the straight joint-space motion between the two is clear
   at every ``resolution`` rad of the joint that moves most (no joint moves more between two
   checked configurations: the dense re-check's criterion).

The arm's checks of a chunk are batched (:meth:`~cocoa_db.query.arm_motion.ArmCollisionModel.screen`):
its grasp solutions in one screen, its pregrasp candidates in another, the motions from each
grasp's first free candidate in a third; the gripper's approach is checked as each part's sweep
first (:meth:`GripperChecker.approach_clear`).

It stops after ``max_grasps`` valid grasps. Every result names the counts of what was
rejected and why.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.collision import coal_transform
from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.ik import solve_on_grid
from cocoa_db.spatial import invert_transforms
from cocoa_db.stores.grasp import GraspTable
from cocoa_db.validate import check_array, check_int, check_positive

__all__ = ["GraspQueryConfig", "Grasp", "GraspResult", "GripperChecker", "find_grasps"]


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
    #: spacing of the approach motion's collision checks, rad of the joint that moves most (default 0.01)
    resolution: float = 0.01
    #: grasps solved per IK batch (default 32)
    chunk: int = 32

    def __post_init__(self):
        for name in ("max_grasps", "max_solutions", "chunk"):
            check_int(f"GraspQueryConfig.{name}", getattr(self, name), low=1)
        if self.max_tested is not None:
            check_int("GraspQueryConfig.max_tested (or None: all)", self.max_tested, low=1)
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

    def summary(self, T_world_tool_row=None) -> dict:
        """The grasp as JSON; ``T_world_tool_row (7,)``: its pose already as a row (a result
        converts all of its grasps' poses at once: one conversion costs ~0.1 ms)."""
        from cocoa_db.spatial import transforms_to_rows

        row = transforms_to_rows(self.T_world_tool) if T_world_tool_row is None else np.asarray(T_world_tool_row)
        return {"object": self.object, "arm": self.arm, "index": self.index,
                "T_world_tool": row.round(5).tolist(),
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
    stages: dict = field(default_factory=dict, repr=False)   #: stage -> s spent in it (the profile)

    @property
    def best(self) -> Grasp:
        return self.grasps[0]

    def __len__(self) -> int:
        return len(self.grasps)

    def __iter__(self):
        return iter(self.grasps)

    def summary(self, rows=None) -> dict:
        """The result as JSON; ``rows (G, 7)``: the grasps' ``T_world_tool`` already as rows (the
        service converts all of an answer's poses at once), None: converted here."""
        rows = self._rows() if rows is None else rows
        return {"object": self.object, "arm": self.arm, "valid": len(self.grasps), "tested": self.tested,
                "stored": self.stored, "rejected": dict(self.rejected), "time_s": round(self.time, 4),
                "database": self.database, "grasps": [g.summary(row) for g, row in zip(self.grasps, rows)]}

    def _rows(self) -> np.ndarray:
        """``(G, 7)`` every grasp's ``T_world_tool`` as a row, in one conversion."""
        from cocoa_db.spatial import transforms_to_rows

        if not self.grasps:
            return np.zeros((0, 7))
        return transforms_to_rows(np.stack([g.T_world_tool for g in self.grasps]))


def _gripper_links(robot, arm) -> tuple:
    if arm.gripper is None:
        return ()
    g = robot.srdf.groups.get(arm.gripper.group, {})
    links = list(g.get("links", []))
    if arm.gripper.parent_link not in links:
        links.append(arm.gripper.parent_link)
    return tuple(links)


class GripperParts:
    """The gripper's links at an opening ``preshape`` in the tool frame, from the robot alone:
    their coal shapes, ``T_tool_geom (4, 4)`` each, each one's radius about the tool point and
    the largest (``reach``, m), and their approach sweeps (:meth:`GripperChecker._sweeps`, kept
    as asked). Built once per robot, arm and opening (the Planner shares them between its
    Planners); a :class:`GripperChecker` adds a scene's obstacles."""

    def __init__(self, robot, arm, preshape: float, robot_checker=None):
        from cocoa_db.collision import CollisionChecker, collision_bv

        self.robot, self.arm_name, self.preshape = robot, arm.name, float(preshape)
        links = set(_gripper_links(robot, arm))
        q = np.array(robot.q_home, dtype=float)
        for j in getattr(arm, "gripper_joint_names", ()):
            q[robot.active_joint_names.index(j)] = preshape
        T_base_tool = robot.frame_poses(q, [arm.tool_frame])[0]
        T_tool_base = invert_transforms(T_base_tool)
        gobjs = robot.collision_model.geometryObjects
        self.shapes, self.T_tool_geom, self.radius = [], [], []
        for k, (name, shape, T) in enumerate((robot_checker or CollisionChecker(robot)).geometry_placements(q)):
            if robot.model.frames[gobjs[k].parentFrame].name in links:
                self.shapes.append(shape)
                Tt = T_tool_base @ T
                self.T_tool_geom.append(Tt)
                shape.computeLocalAABB()
                a = shape.aabb_local
                self.radius.append(float(np.linalg.norm(np.abs(np.c_[a.min_, a.max_]).max(axis=1))) + float(np.linalg.norm(Tt[:3, 3])))
        self.reach = max(self.radius) if self.radius else 0.0
        self.sweeps: dict = {}
        self.bv = collision_bv(self.shapes)   #: the BV type of the scene's meshes checked against these (collisions only)


class GripperChecker:
    """The gripper alone (its links' collision primitives at an opening ``preshape``), placed by
    tool poses ``T_world_tool``, against scene obstacles (OpenRAVE's CheckEndEffectorCollision).
    ``parts``: the robot's :class:`GripperParts` at that opening (built here when not given);
    ``aabbs (K, 2, 3)``: the obstacles' world boxes (:func:`cocoa_db.scene.obstacle_aabb`), when the caller keeps them."""

    def __init__(self, robot, arm, preshape: float, obstacles, robot_checker=None, parts: "GripperParts | None" = None,
                 aabbs=None):
        import coal

        from cocoa_db.scene import obstacle_aabb

        parts = parts if parts is not None else GripperParts(robot, arm, preshape, robot_checker)
        if parts.robot is not robot or parts.arm_name != arm.name or parts.preshape != float(preshape):
            raise InvalidInput(f"parts must be the GripperParts of this robot, {arm.name!r} and preshape {float(preshape)}, "
                               f"got those of {parts.arm_name!r} at {parts.preshape}")
        self.parts = parts
        self.shapes, self.T_tool_geom, self.radius, self.reach = parts.shapes, parts.T_tool_geom, parts.radius, parts.reach
        self.obstacles = tuple(obstacles)
        self._obs = [None] * len(self.obstacles)   # coal shapes, built when an obstacle is first near the gripper
        self._aabb = (np.array([obstacle_aabb(o) for o in self.obstacles]).reshape(-1, 2, 3) if aabbs is None else
                      check_array("aabbs", aabbs, (len(self.obstacles), 2, 3)))
        self._coal = coal
        self._req = coal.CollisionRequest()
        self._req.enable_contact = True  # coal misses shallow cylinder contacts without it (see cocoa_db.collision)
        self._res = coal.CollisionResult()
        self._sweep = parts.sweeps   # (axis, distance) -> the parts' sweeps (:meth:`_sweeps`)

    def _obstacle(self, k: int) -> list:
        """``[shape or None, tf, bound]`` of obstacle ``k``: its coal shape (a mesh's BVH,
        built when a part first reaches the mesh's bound), its coal transform, and a mesh's
        solid bound (:func:`~cocoa_db.collision.mesh_bound`, placed) or None."""
        if self._obs[k] is None:
            from cocoa_db.collision import mesh_bound

            o = self.obstacles[k]
            bound = None
            if o.kind == "mesh":
                box, T_mesh_box = mesh_bound(o.mesh)
                bound = (box, coal_transform(o.T_world_obstacle @ T_mesh_box))
            self._obs[k] = [None if bound else o.coal_shape(), coal_transform(o.T_world_obstacle), bound]
        return self._obs[k]

    def _collides(self, shape, tf, k: int) -> bool:
        """Whether ``shape`` at the coal transform ``tf`` touches obstacle ``k`` (a mesh: its
        bound first, clear of which the mesh is; collisions only: a BVH of the parts' ``bv``)."""
        coal, entry = self._coal, self._obstacle(k)
        if entry[2] is not None:
            self._res.clear()
            if not coal.collide(shape, tf, entry[2][0], entry[2][1], self._req, self._res):
                return False
            if entry[0] is None:
                entry[0] = self.obstacles[k].coal_shape(self.parts.bv)
        self._res.clear()
        return bool(coal.collide(shape, tf, entry[0], entry[1], self._req, self._res))

    def in_collision(self, T_world_tool) -> bool:
        """Whether the gripper at ``T_world_tool (4, 4)`` touches an obstacle."""
        near = self._near(T_world_tool[:3, 3])
        if len(near) == 0:
            return False
        near = near.tolist()
        for shape, T in zip(self.shapes, self.T_tool_geom):
            tf = coal_transform(T_world_tool @ T)
            for k in near:
                if self._collides(shape, tf, k):
                    return True
        return False

    def approach_clear(self, T_world_tool, approach_axis, distance: float, step: float = 0.01,
                       sweep: bool = True) -> bool:
        """The gripper clear at the grasp and at every ``step`` m back along ``approach_axis (3,)``
        (tool frame) up to ``distance``.

        First (``sweep``) each part's sweep (a box translated along a line sweeps exactly the
        convex hull of its two ends) against the obstacles near the path, one check per part and
        obstacle: when none touches, no step can. Only when one does are the steps checked one by
        one, so the verdict is the steps' either way."""
        T_world_tool = np.asarray(T_world_tool, dtype=float)
        n = max(1, int(np.ceil(distance / step))) if distance > 0 else 0
        axis = np.asarray(approach_axis, dtype=float) / np.linalg.norm(approach_axis)
        sweeps = self._sweeps(axis, distance) if n and sweep else None
        if sweeps is not None:
            near = self._near(T_world_tool[:3, 3] - (T_world_tool[:3, :3] @ axis) * (distance / 2), distance / 2)
            if len(near) == 0 or not self._touches(sweeps, coal_transform(T_world_tool), near):
                return True
        for i in [0] + list(range(n, 0, -1)):
            T = T_world_tool.copy()
            T[:3, 3] -= (T[:3, :3] @ axis) * (distance * i / n if n else 0.0)
            if self.in_collision(T):
                return False
        return True

    def _near(self, p, extra: float = 0.0) -> np.ndarray:
        """Indices of the obstacles whose box is within the gripper's reach (+ ``extra`` m) of ``p (3,)``."""
        a = self._aabb
        gap = np.linalg.norm(np.maximum(np.maximum(a[:, 0] - p, p - a[:, 1]), 0.0), axis=1)
        return np.flatnonzero(gap <= self.reach + extra)

    def _touches(self, shapes, tf, near) -> bool:
        """Whether one of ``shapes`` (placed by the coal transform ``tf``) touches an obstacle of ``near``."""
        for k in near.tolist():
            for shape in shapes:
                if self._collides(shape, tf, k):
                    return True
        return False

    def _sweeps(self, axis, distance: float):
        """The parts' sweeps in the tool frame back along ``axis (3,)`` by ``distance`` m: each
        box's convex hull at both ends (corners 0.1 mm out, so rounding cannot make a sweep miss
        what a step touches); None when a part is not a box (then the steps are checked)."""
        key = (axis.tobytes(), float(distance))
        if key not in self._sweep:
            coal = self._coal
            out = []
            for shape, T in zip(self.shapes, self.T_tool_geom):
                if not isinstance(shape, coal.Box):
                    out = None
                    break
                h = np.asarray(shape.halfSide, dtype=float) + 1e-4
                corners = np.array(list(itertools.product(*[(-v, v) for v in h]))) @ T[:3, :3].T + T[:3, 3]
                pts = coal.StdVec_Vec3s()
                for c in np.vstack([corners, corners - distance * axis]):
                    pts.append(c)
                out.append(coal.Convex.convexHull(pts, False, ""))
            self._sweep[key] = out
        return self._sweep[key]


@dataclass
class _GraspPoses:
    """The stored grasps of one query as tool poses: ``(G, 4, 4)`` each."""

    Ts_world_tool: np.ndarray
    Ts_mount_tool: np.ndarray       #: in the arm's mount frame (what the IK solves)
    Ts_mount_pregrasp: np.ndarray
    T_tool_pregrasp: np.ndarray     #: (4, 4) ``approach_distance`` back along the approach axis


def _grasp_poses(robot, arm, table: GraspTable, T_world_object, T_world_base, q_rest,
                 approach_distance: float) -> _GraspPoses:
    Ts_world_tool = np.asarray(T_world_object) @ table.Ts_object_gripper
    T_base_mount = robot.frame_poses(q_rest, [arm.base_frame])[0]
    T_mount_world = invert_transforms(np.asarray(T_world_base) @ T_base_mount)
    Ts_mount_tool = T_mount_world @ Ts_world_tool
    back = np.eye(4)
    back[:3, 3] = -approach_distance * table.approach_axis_tool / np.linalg.norm(table.approach_axis_tool)
    return _GraspPoses(Ts_world_tool, Ts_mount_tool, Ts_mount_tool @ back, back)


_REACH: dict = {}   # id(arm) -> (arm, shoulder (3,), reach m): FK the arm's geometry once


def _within_reach(arm, Ts_mount_tool) -> np.ndarray:
    """``(G,)`` bool, the cheap reach test: the tool within the arm's reach of its shoulder (mount frame)."""
    hit = _REACH.get(id(arm))
    if hit is None or hit[0] is not arm:
        shoulder = arm.shoulder_point()
        centre = np.zeros(3) if shoulder is None else shoulder
        reach = arm.reach() if shoulder is not None else arm.chain_length() + 0.3
        hit = _REACH[id(arm)] = (arm, centre, reach)
    _, centre, reach = hit
    return np.linalg.norm(Ts_mount_tool[:, :3, 3] - centre, axis=1) <= reach + 1e-6


def _no_grasp(object_name: str, arm, tested: int, rejected: dict) -> PlanningFailed:
    """The failure of a query without a valid grasp, its reason the most frequent rejection."""
    main = max(("no_ik", "in_collision", "approach_no_ik", "approach_blocked", "unreachable", "gripper_in_collision"),
               key=lambda k: rejected[k])
    reason = {"approach_no_ik": "approach_blocked", "unreachable": "no_ik", "gripper_in_collision": "in_collision"}.get(main, main)
    return PlanningFailed(
        f"no valid grasp of {object_name!r} for {arm.name} among {tested} stored grasps: " +
        ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in rejected.items() if v), reason=reason)


def _ranked(poses: _GraspPoses, order: np.ndarray, reach_map, block: int = 64):
    """The grasps of ``order`` (an iterator), those whose tool pose the reachability map
    ``reach_map`` holds as reachable from this mount first: looked up ``block`` at a time (nearest
    voxel and grid rotation), the reachable ones of each block at once, the others deferred to
    the end, the database's order within each tier. The map is a ranking, not a filter: its grid
    is coarse, so the others are tested too when the first tier runs out."""
    if reach_map is None:
        yield from (int(g) for g in order)
        return
    deferred = []
    for start in range(0, len(order), block):
        b = order[start:start + block]
        reachable = reach_map.is_reachable(poses.Ts_mount_tool[b])
        yield from (int(g) for g in b[reachable])
        deferred.extend(int(g) for g in b[~reachable])
    yield from deferred


def find_grasps(robot, arm, table: GraspTable, object_name: str, T_world_object, T_world_base, q_rest, checker_for,
                config: GraspQueryConfig = GraspQueryConfig(), q_ref=None, ik=None, gripper_for=None,
                reach_map=None) -> GraspResult:
    """The valid grasps of ``object_name`` (at ``T_world_object (4, 4)``) by ``arm``, the robot at
    ``T_world_base (4, 4)`` in configuration ``q_rest (nv,)`` (torso, other arm).

    ``checker_for(preshape) -> ArmCollisionModel``: the arm's collision model with the gripper
    at that opening and the gripper's links allowed to touch the object (the Planner caches
    them); ``gripper_for(preshape) -> GripperChecker`` (optional): the gripper alone against
    the scene without the object, tested first along the approach (cheap, before any IK).
    ``reach_map`` (optional :class:`~cocoa_db.query.reachability.ReachabilityMap` of ``arm``):
    the grasps it holds reachable are tested first (:func:`_ranked`). IK runs in chunks that
    double from ``max_grasps`` to ``chunk``, grasps and pregrasps in one solve, only for the
    grasps whose gripper is clear. ``q_ref (n,)``: solutions closest to it first (default: the arm in ``q_rest``).
    Raises :class:`~cocoa_db.errors.PlanningFailed` (``"no_grasp"``, ``"no_ik"``,
    ``"in_collision"``, ``"approach_blocked"``) when none is valid. ``result.stages``: s per stage.
    """
    from cocoa_db.query.base_poses import Stages

    st = Stages()
    ik = ik or arm.ik()
    idx_arm = list(arm.indices)
    q_rest = np.asarray(q_rest, dtype=float)
    q_ref = q_rest[idx_arm] if q_ref is None else np.asarray(q_ref, dtype=float)
    G = len(table)
    rejected = {"unreachable": 0, "gripper_in_collision": 0, "no_ik": 0, "in_collision": 0, "approach_no_ik": 0,
                "approach_blocked": 0}
    if G == 0:
        raise PlanningFailed(f"the grasp database {table.path.name} holds no force-closure grasp of "
                             f"{table.object_name!r}", reason="no_grasp")
    memo: dict = {}

    def checker_of(preshape: float):   # one look-up per opening and query
        if preshape not in memo:
            memo[preshape] = checker_for(preshape)
        return memo[preshape]

    def gripper_of(preshape: float):
        if ("gripper", preshape) not in memo:
            memo["gripper", preshape] = gripper_for(preshape)
        return memo["gripper", preshape]

    poses = _grasp_poses(robot, arm, table, T_world_object, T_world_base, q_rest, config.approach_distance)
    order = np.arange(G) if config.max_tested is None else np.arange(G)[: config.max_tested]
    ok = _within_reach(arm, poses.Ts_mount_tool[order])
    rejected["unreachable"] = int((~ok).sum())
    cand = _ranked(poses, order[ok], reach_map)
    out, tested, size = [], rejected["unreachable"], config.max_grasps
    while len(out) < config.max_grasps:
        chunk = list(itertools.islice(cand, size))
        st.lap("rank")
        if not chunk:
            break
        tested += len(chunk)
        chunk = _clear_gripper(table, poses, chunk, gripper_of if gripper_for else None, config, rejected)
        size = min(2 * size, max(config.chunk, config.max_grasps))
        st.lap("gripper")
        if len(chunk):
            _test_chunk(robot, arm, table, object_name, poses, chunk, checker_of, q_ref, config, ik, idx_arm,
                        T_world_base, out, rejected, st)
    if not out:
        raise _no_grasp(object_name, arm, tested, rejected)
    out.sort(key=lambda g: g.index)     # best first, as stored
    return GraspResult(object_name, arm.name, out, tested, G, rejected, time.perf_counter() - st.t0, str(table.path),
                       stages=dict(st.times))


def _clear_gripper(table, poses, chunk, gripper_for, config, rejected) -> np.ndarray:
    """The grasps of ``chunk`` whose gripper alone is clear at the grasp and along the approach."""
    if gripper_for is None:
        return np.array(chunk, dtype=int)
    keep = [g for g in chunk if gripper_for(float(table.preshape[g])).approach_clear(
        poses.Ts_world_tool[g], table.approach_axis_tool, config.approach_distance)]
    rejected["gripper_in_collision"] += len(chunk) - len(keep)
    return np.array(keep, dtype=int)


def _test_chunk(robot, arm, table, object_name, poses, chunk, checker_for, q_ref, config, ik, idx_arm, T_world_base,
                out, rejected, st) -> None:
    """IK (grasps and pregrasps in one solve) and the collision and approach checks for ``chunk``,
    appending the valid grasps to ``out`` until it holds ``max_grasps``: of each grasp, its IK
    solution closest to ``q_ref`` free of collisions, then its pregrasp solution within
    ``max_approach_joint_step`` of that (the closest first) free of collisions and joined to it
    by a clear straight motion. The chunk's candidates are culled together; the rejections are
    counted for the grasps tested before ``out`` is full."""
    n, approach = len(chunk), config.approach_distance > 0
    Ts = poses.Ts_mount_tool[chunk]
    if approach:
        Ts = np.concatenate([Ts, poses.Ts_mount_pregrasp[chunk]])
    res = solve_on_grid(ik, Ts)   # a screen over the stored grasps
    st.lap("ik")
    checkers = {i: checker_for(float(table.preshape[g])) for i, g in enumerate(chunk)}
    sols = {}
    for i in range(n):
        q = res.solutions(i)
        if len(q):
            sols[i] = q[np.argsort(np.linalg.norm(q - q_ref, axis=1))][: config.max_solutions]
    q_grasp = {}
    for i, (verdict, start) in _screens(sols, checkers).items():
        j = next((j for j in range(len(sols[i])) if not verdict(start + j)), None)
        if j is not None:
            q_grasp[i] = sols[i][j]
    st.lap("arm_collision")
    pre = {}
    for i, q_g in q_grasp.items():
        q = res.solutions(n + i) if approach else q_g[None]
        if len(q):
            q = q[np.abs(q - q_g).max(axis=1) <= config.max_approach_joint_step]
        pre[i] = q[np.argsort(np.abs(q - q_g).max(axis=1))][: config.max_solutions]
    approaches = _approaches(pre, q_grasp, checkers, config.resolution) if approach else {}
    for i, g in enumerate(chunk):
        if len(out) >= config.max_grasps:
            break
        reason = ("no_ik" if i not in sols else "in_collision" if i not in q_grasp else
                  "approach_no_ik" if len(pre[i]) == 0 else None)
        q_p = (next(approaches[i], None) if approach else q_grasp[i]) if reason is None else None
        if reason is None and q_p is None:
            reason = "approach_blocked"
        if reason is not None:
            rejected[reason] += 1
            continue
        out.append(_grasp(object_name, arm, table, int(g), poses, (q_grasp[i], q_p), checkers[i].q_rest, idx_arm,
                          T_world_base))
    st.lap("approach")


def _approaches(pre: dict, q_grasp: dict, checkers: dict, resolution: float) -> dict:
    """``i -> iterator`` over the pregrasp solutions ``pre[i] (P_i, n)`` (best first) that are
    free of collisions and joined to ``q_grasp[i] (n,)`` by a clear straight motion
    (:meth:`~cocoa_db.query.arm_motion.ArmCollisionModel.segment_valid`'s configurations): every
    grasp's candidates in one screen per checker, then the motions from each grasp's first free
    candidate in another (the usual answer); the motions of later candidates when needed."""
    from cocoa_db.query.arm_motion import segment_points

    pre = {i: p for i, p in pre.items() if len(p)}
    screens = _screens(pre, checkers)
    free = {}
    for i, (verdict, start) in screens.items():
        free[i] = [q for j, q in enumerate(pre[i]) if not verdict(start + j)]
    segs = {i: segment_points(f[0], q_grasp[i], resolution) for i, f in free.items() if f}
    motions = _screens(segs, checkers)
    return {i: _clear_pregrasps(free[i], q_grasp[i], checkers[i], resolution, motions.get(i), len(segs.get(i, ())))
            for i in free}


def _clear_pregrasps(free, q_g, checker, resolution: float, first, n_first: int):
    """The rows of ``free`` (collision-free pregrasp solutions, best first) joined to ``q_g`` by a
    clear motion, lazily; ``first = (verdict, start)``: the screen holding the first one's motion
    (``n_first`` configurations) from ``start``."""
    for j, q in enumerate(free):
        if j == 0:
            verdict, start = first
            clear = not any(verdict(start + k) for k in range(n_first))
        else:
            clear = checker.segment_valid(q, q_g, resolution)
        if clear:
            yield q


def _screens(cands: dict, checkers: dict) -> dict:
    """``i -> (verdict, start)``: one :meth:`~cocoa_db.query.arm_motion.ArmCollisionModel.screen`
    per checker over all of its grasps' candidates ``cands[i] (S_i, n)``, ``cands[i][j]``
    being its configuration ``start + j``."""
    out, groups = {}, {}
    for i in cands:
        groups.setdefault(id(checkers[i]), []).append(i)
    for members in groups.values():
        verdict = checkers[members[0]].screen(np.concatenate([cands[i] for i in members]))
        start = 0
        for i in members:
            out[i] = (verdict, start)
            start += len(cands[i])
    return out


def _grasp(object_name: str, arm, table: GraspTable, g: int, poses: _GraspPoses, found, q_rest_full, idx_arm,
           T_world_base) -> Grasp:
    """The :class:`Grasp` of stored grasp ``g`` with the arm solutions ``found = (q_grasp, q_pregrasp)``."""
    q_g, q_p = found
    q_full = q_rest_full.copy()
    q_full[idx_arm] = q_g
    q_pre_full = q_rest_full.copy()
    q_pre_full[idx_arm] = q_p
    return Grasp(
        object=object_name, arm=arm.name, index=g, T_world_tool=poses.Ts_world_tool[g],
        T_world_pregrasp=poses.Ts_world_tool[g] @ poses.T_tool_pregrasp, T_object_tool=table.Ts_object_gripper[g],
        q_arm=q_g.copy(), q_pregrasp_arm=q_p.copy(), q=q_full, q_pregrasp=q_pre_full, preshape=float(table.preshape[g]),
        finger_values=np.asarray(table.finger_values[g], dtype=float), epsilon=float(table.epsilon[g]),
        robustness=float(table.robustness[g]), volume=float(table.volume[g]), standoff=float(table.standoff[g]),
        T_world_base=np.asarray(T_world_base, dtype=float).copy(),
    )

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
   at every ``resolution`` rad.

It stops after ``max_grasps`` valid grasps. Every result names the counts of what was
rejected and why.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.collision import coal_transform
from cocoa_db.errors import PlanningFailed
from cocoa_db.ik import solve_on_grid
from cocoa_db.spatial import invert_transforms
from cocoa_db.stores.grasp import GraspTable
from cocoa_db.validate import check_int, check_positive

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
    #: spacing of the approach motion's collision checks, rad (default 0.01)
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

    def summary(self) -> dict:
        return {"object": self.object, "arm": self.arm, "valid": len(self.grasps), "tested": self.tested,
                "stored": self.stored, "rejected": dict(self.rejected), "time_s": round(self.time, 4),
                "database": self.database, "grasps": [g.summary(row) for g, row in zip(self.grasps, self._rows())]}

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


class GripperChecker:
    """The gripper alone (its links' collision primitives at an opening ``preshape``), placed by
    tool poses ``T_world_tool``, against scene obstacles (OpenRAVE's CheckEndEffectorCollision)."""

    def __init__(self, robot, arm, preshape: float, obstacles, robot_checker=None):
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
        for k, (name, shape, T) in enumerate((robot_checker or CollisionChecker(robot)).geometry_placements(q)):
            if robot.model.frames[gobjs[k].parentFrame].name in links:
                self.shapes.append(shape)
                Tt = T_tool_base @ T
                self.T_tool_geom.append(Tt)
                shape.computeLocalAABB()
                a = shape.aabb_local
                self.radius.append(float(np.linalg.norm(np.abs(np.c_[a.min_, a.max_]).max(axis=1))) + float(np.linalg.norm(Tt[:3, 3])))
        self.reach = max(self.radius) if self.radius else 0.0
        self.obstacles = tuple(obstacles)
        self._obs = [None] * len(self.obstacles)   # coal shapes, built when an obstacle is first near the gripper
        self._aabb = np.array([obstacle_aabb(o) for o in self.obstacles]).reshape(-1, 2, 3)
        self._coal = coal
        self._req = coal.CollisionRequest()
        self._req.enable_contact = True  # coal misses shallow cylinder contacts without it (see cocoa_db.collision)
        self._res = coal.CollisionResult()

    def _obstacle(self, k: int):
        if self._obs[k] is None:
            o = self.obstacles[k]
            self._obs[k] = (o.coal_shape(), coal_transform(o.T_world_obstacle))
        return self._obs[k]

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
        obs = [self._obstacle(int(k)) for k in near]
        for shape, T in zip(self.shapes, self.T_tool_geom):
            tf = coal_transform(T_world_tool @ T)
            for o_shape, o_tf in obs:
                self._res.clear()
                if coal.collide(shape, tf, o_shape, o_tf, self._req, self._res):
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


def _grasp_solution(sols, pre, checker, q_ref, config: GraspQueryConfig, st=None):
    """``(q_grasp, q_pregrasp)`` for one grasp from its IK solutions ``sols (S, n)`` and the
    pregrasp's ``pre (P, n)`` (None: no approach), or the reason it is rejected (a str)."""
    sols = sols[np.argsort(np.linalg.norm(sols - q_ref, axis=1))][: config.max_solutions]
    q_g = next((q for q in sols if not checker.in_collision(q)), None)
    if st is not None:
        st.lap("arm_collision")
    if q_g is None:
        return "in_collision"
    if pre is None:
        return q_g, q_g
    if len(pre):
        pre = pre[np.abs(pre - q_g).max(axis=1) <= config.max_approach_joint_step]
    if len(pre) == 0:
        return "approach_no_ik"
    pre = pre[np.argsort(np.abs(pre - q_g).max(axis=1))][: config.max_solutions]
    q_p = next((q for q in pre if not checker.in_collision(q) and checker.segment_valid(q, q_g, config.resolution)), None)
    if st is not None:
        st.lap("approach")
    if q_p is None:
        return "approach_blocked"
    return q_g, q_p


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
        chunk = _clear_gripper(table, poses, chunk, gripper_for, config, rejected)
        size = min(2 * size, max(config.chunk, config.max_grasps))
        st.lap("gripper")
        if len(chunk):
            _test_chunk(robot, arm, table, object_name, poses, chunk, checker_for, q_ref, config, ik, idx_arm,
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
    appending the valid grasps to ``out`` until it holds ``max_grasps``."""
    Ts = poses.Ts_mount_tool[chunk]
    if config.approach_distance > 0:
        Ts = np.concatenate([Ts, poses.Ts_mount_pregrasp[chunk]])
    res = solve_on_grid(ik, Ts)   # a screen over the stored grasps
    st.lap("ik")
    for i, g in enumerate(chunk):
        if len(out) >= config.max_grasps:
            break
        sols = res.solutions(i)
        if len(sols) == 0:
            rejected["no_ik"] += 1
            continue
        checker = checker_for(float(table.preshape[g]))
        found = _grasp_solution(sols, res.solutions(len(chunk) + i) if config.approach_distance > 0 else None,
                                checker, q_ref, config, st)
        if isinstance(found, str):
            rejected[found] += 1
            continue
        out.append(_grasp(object_name, arm, table, int(g), poses, found, checker.q_rest, idx_arm, T_world_base))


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

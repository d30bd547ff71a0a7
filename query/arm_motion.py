"""Collision-free arm motions in joint space with OMPL and coal (thesis Sections 4.5, 5.1).

The arm moves, everything else (base pose, torso, the other arm, the grippers) stays where
the rest configuration puts it. :class:`ArmCollisionModel` is the robot's pinocchio/coal
geometry plus the scene, keeping only the pairs that can change while this arm moves: its
links (and its gripper's) against every other robot link and against the obstacles within its
reach. The pairs between parts that do not move are checked once, for the start.

Pipeline of :func:`plan_arm_motion`: the start checked (the whole robot); a joint goal, or
the collision-free IK solutions of a tool-pose goal as goal states (the closest first); by
default a lazy search of the arm's offline roadmap (``roadmap.<arm>.h5``, :func:`roadmap_path`:
A* on the graph, the candidate path's nodes and edges checked against the scene, blocked ones
dropped and the search run again), else, or when the roadmap has no clear path, OMPL through
the query layer's adapter (:mod:`._ompl`; RRTConnect) on the arm's joint box, within one time
budget, every straight motion checked every ``planning_resolution`` rad of the joint that moves
most (:func:`segment_points`: the dense re-check's own criterion); shortcut smoothing (for OMPL's paths its vertex reduction and
partial shortcuts, then for every path a greedy string-pulling pass); corner blending (circular arcs within
``max_deviation`` rad, the whole blended path re-checked every ``resolution`` rad, the blends
shrunk where it touches); a rest-to-rest trajectory within the joint velocity limits (2 rad/s for CoCoA, times ``velocity_scale``) and
acceleration limits (default 3 rad/s^2).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query._ompl import PLANNERS, Space, check_planner, solve, string_pull
from cocoa_db.trajectory import DEFAULT_ARM_ACCELERATION, BlendedPath, Trajectory, time_parameterize
from cocoa_db.validate import check_array, check_choice, check_int, check_positive, check_transforms

__all__ = ["ARM_PLANNERS", "ArmMotionConfig", "ArmPlan", "ArmCollisionModel", "plan_arm_motion", "load_roadmap",
           "roadmap_path", "segment_points"]

#: every ``ArmMotionConfig.planner``: the lazy roadmap search, then OMPL's planners
ARM_PLANNERS = ("roadmap",) + tuple(PLANNERS)


@dataclass(frozen=True)
class ArmMotionConfig:
    """Settings of :func:`plan_arm_motion`."""

    #: "roadmap" (default: the arm's roadmap store searched lazily, :func:`roadmap_path`; without
    #: a store, the fallback planner) or an OMPL planner, a name in cocoa_db.query._ompl.PLANNERS
    planner: str = "roadmap"
    #: OMPL planner used when the roadmap has no clear path (default "rrtconnect")
    fallback_planner: str = "rrtconnect"
    #: roadmap nodes the start and each goal are joined to (nearest first; default 12)
    roadmap_connections: int = 12
    #: time budget of the planner, s (default 2.0); no path by then raises PlanningFailed("timeout")
    time_budget: float = 2.0
    #: RRT*-family: stop once the path is shorter than this factor x the start-goal distance (default 1.2)
    cost_factor: float = 1.2
    #: spacing of the collision checks along the returned path, rad (Euclidean in joint space; default 0.01)
    resolution: float = 0.01
    #: spacing of the checks while planning and shortcutting, rad of the joint that moves most
    #: (default 0.03); the result is re-checked at ``resolution`` and re-planned at
    #: ``resolution`` if that finds a contact
    planning_resolution: float = 0.03
    #: largest distance between a corner of the simplified path and its blend, rad (default 0.1)
    max_deviation: float = 0.1
    #: fraction of the URDF joint velocity limits to use (default 1.0: 2 rad/s on CoCoA)
    velocity_scale: float = 1.0
    #: joint acceleration limit, rad/s^2 (default 3.0: the thesis' 4 m/s^2 tool acceleration at 1.2 m)
    acceleration_limit: float = DEFAULT_ARM_ACCELERATION
    #: how many collision-free IK solutions of a tool-pose goal become goal states (default 16)
    max_goal_solutions: int = 16
    #: OMPL's extension range, rad (None = OMPL's default)
    range: float | None = None
    #: shortcut-smooth the planner's path (default True)
    simplify: bool = True

    def __post_init__(self):
        check_choice("ArmMotionConfig.planner", self.planner, ARM_PLANNERS)
        check_planner("ArmMotionConfig.fallback_planner", self.fallback_planner)
        check_int("ArmMotionConfig.roadmap_connections", self.roadmap_connections, low=1)
        check_positive("ArmMotionConfig.time_budget", self.time_budget)
        if not self.cost_factor >= 1.0:
            raise InvalidInput(f"ArmMotionConfig.cost_factor must be >= 1, got {self.cost_factor}")
        check_positive("ArmMotionConfig.resolution", self.resolution)
        check_positive("ArmMotionConfig.planning_resolution", self.planning_resolution)
        check_positive("ArmMotionConfig.max_deviation", self.max_deviation, strict=False)
        v = check_positive("ArmMotionConfig.velocity_scale", self.velocity_scale)
        if v > 1.0:
            raise InvalidInput(f"ArmMotionConfig.velocity_scale must lie in (0, 1], got {v}")
        check_positive("ArmMotionConfig.acceleration_limit", self.acceleration_limit)
        check_int("ArmMotionConfig.max_goal_solutions", self.max_goal_solutions, low=1)
        if self.range is not None:
            check_positive("ArmMotionConfig.range", self.range)


@dataclass
class ArmPlan:
    """A collision-free motion of one arm.

    ``q_start``, ``q_goal`` ``(n,)`` arm joints (rad); ``waypoints (M, n)`` the simplified
    path; ``path`` those with blended corners; ``trajectory`` rest to rest over the arm's
    ``joint_names``; ``q_rest (nv,)`` the rest of the robot during the motion; ``T_world_base``
    where the robot stood.
    """

    arm: str
    joint_names: tuple
    q_start: np.ndarray
    q_goal: np.ndarray
    waypoints: np.ndarray
    path: BlendedPath = field(repr=False)
    trajectory: Trajectory = field(repr=False)
    q_rest: np.ndarray = field(repr=False)
    T_world_base: np.ndarray = field(repr=False)
    arm_indices: np.ndarray = field(repr=False)
    planner: str = "rrtconnect"
    seed: int = 0
    duration: float = 0.0             #: s
    length: float = 0.0               #: joint-space length of the blended path, rad
    planning_time: float = 0.0        #: OMPL solve, s
    simplification_time: float = 0.0  #: shortcutting, blending, dense re-check, time parameterisation, s
    total_time: float = 0.0           #: the whole query, s
    blend_deviation: float = 0.0      #: rad

    def full_configurations(self, q_arm) -> np.ndarray:
        """Whole-robot configurations ``(K, nv)`` for arm configurations ``q_arm (K, n)``."""
        q_arm = check_array("q_arm", q_arm, (None, len(self.joint_names)))
        out = np.repeat(self.q_rest[None], len(q_arm), axis=0)
        out[:, self.arm_indices] = q_arm
        return out

    @property
    def q_goal_full(self) -> np.ndarray:
        """``(nv,)`` the whole robot at the goal."""
        return self.full_configurations(self.q_goal[None])[0]

    def summary(self) -> dict:
        return {
            "arm": self.arm, "planner": self.planner, "seed": self.seed,
            "q_start": self.q_start.round(4).tolist(), "q_goal": self.q_goal.round(4).tolist(),
            "waypoints": len(self.waypoints), "length_rad": round(self.length, 4), "duration_s": round(self.duration, 3),
            "planning_time_s": round(self.planning_time, 4), "simplification_time_s": round(self.simplification_time, 4),
            "total_time_s": round(self.total_time, 4),
        }


def _geometry_reach(model, gm, moving, j0: int) -> np.ndarray:
    """``(G,)`` m, for each moving geometry a bound on the distance of any of its points from the
    origin of the arm's first joint ``j0``, over every configuration: the joint offsets on its
    path up to ``j0`` (a revolute or spherical joint's origin keeps its distance from its
    parent's; a prismatic joint's adds its travel) plus its box's farthest corner from its
    joint. Inf for a geometry under another kind of joint or not under ``j0``, and for the
    static ones (they are not filtered)."""
    from cocoa_db.collision import _local_box

    out = np.full(len(moving), np.inf)
    lower, upper = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    offset = {}
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        kind = jm.shortname()
        d = float(np.linalg.norm(model.jointPlacements[jid].translation))
        if kind.startswith("JointModelR") or kind == "JointModelSpherical":
            offset[jid] = d
        elif kind.startswith("JointModelP") and jm.nq == 1:
            offset[jid] = d + float(max(abs(lower[jm.idx_q]), abs(upper[jm.idx_q])))
        else:
            offset[jid] = np.inf
    corners = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=bool)
    for g in np.flatnonzero(moving):
        go = gm.geometryObjects[int(g)]
        jid, total = go.parentJoint, 0.0
        while jid not in (j0, 0):
            total += offset[jid]
            jid = model.parents[jid]
        if jid != j0:
            continue
        box, P = _local_box(go.geometry), go.placement.homogeneous
        pts = np.where(corners, box[1], box[0]) @ P[:3, :3].T + P[:3, 3]
        out[g] = total + float(np.linalg.norm(pts, axis=1).max())
    return out


class ArmTemplate:
    """What an :class:`ArmCollisionModel` of one arm takes from the robot alone, built once per
    robot model and arm (the Planner shares it between its Planners): the robot's geometry with
    only the self pairs that have a member moved by the arm, which geometries move, each
    geometry's link, the arm joints' slots in pinocchio's configuration, and ``pairs_memo``
    (:class:`~cocoa_db.collision.ArmPairs`' robot-only parts). A model copies the geometry and
    adds only the scene's obstacles."""

    def __init__(self, robot, arm):
        import pinocchio as pin

        from cocoa_db.collision import collision_bv

        model = robot.model
        self.robot, self.arm_name = robot, arm.name
        gm = robot.collision_model.copy()
        # joints moved by the arm: the arm's joints and everything below them
        arm_joints = {model.getJointId(j) for j in arm.joint_names}
        moving_joints = set()
        for jid in range(1, model.njoints):
            k = jid
            while k > 0:
                if k in arm_joints:
                    moving_joints.add(jid)
                    break
                k = model.parents[k]
        moving = np.array([g.parentJoint in moving_joints for g in gm.geometryObjects])
        self.moving, self.moving_geometries = moving, tuple(g.name for g, m in zip(gm.geometryObjects, moving) if m)
        # keep the self pairs with at least one moving member
        for k in reversed(range(len(gm.collisionPairs))):
            cp = gm.collisionPairs[k]
            if not (moving[cp.first] or moving[cp.second]):
                gm.removeCollisionPair(pin.CollisionPair(cp.first, cp.second))
        self.geom_model = gm
        self.n_robot = len(gm.geometryObjects)
        # the scene's and a held object's meshes: BVHs the robot's own can be checked against
        self.bv = collision_bv([g.geometry for g in gm.geometryObjects])
        self.chain_length = arm.chain_length()   #: m (:meth:`~cocoa_db.robot.Manipulator.chain_length`: an FK)
        self.link_of = [model.frames[g.parentFrame].name for g in gm.geometryObjects]
        self.slots = []
        for j in arm.joint_names:
            jm = model.joints[model.getJointId(j)]
            self.slots.append((jm.idx_q, jm.nq))
        self.simple = all(nq == 1 for _, nq in self.slots)
        self.idx = np.array([iq for iq, _ in self.slots])
        self.pairs_memo: dict = {}
        self._per_thread = threading.local()
        self.first_joint = model.getJointId(arm.joint_names[0])
        self.reach_of = _geometry_reach(model, gm, moving, self.first_joint)

    def data(self):
        """A pinocchio ``Data`` of the robot for the calling thread: the scratch of one pinocchio
        call at a time (forward kinematics, geometry placements), shared by the thread's models
        of this arm (a model's own cost ~0.2-0.3 ms in a query's first call), never by two threads."""
        d = getattr(self._per_thread, "data", None)
        if d is None:
            d = self._per_thread.data = self.robot.model.createData()
        return d


class ArmCollisionModel:
    """Collision checks of one arm's configurations ``(n,)`` with the rest of the robot fixed:
    one at a time with pinocchio's broadphase (:meth:`in_collision`), many at once by
    :meth:`screen` (segments, batches, dense paths: the same verdicts).

    ``robot``: a RobotModel; ``arm``: its Manipulator; ``obstacles``: scene
    :class:`~cocoa_db.collision.Obstacle` objects; ``q_rest (nv,)``; ``T_world_base (4, 4)``.
    Only the pairs that involve a geometry moved by the arm's joints are kept, and (with
    ``reach_filter``) only the obstacles within ``reach + margin`` of the arm's mount, each paired
    only with the geometries that can reach it from this placement (:meth:`_add_obstacles`).
    ``allowed_contacts``: ``(link name, obstacle name)`` pairs that are not checked (the
    gripper's links against the object it grasps). ``held``: ``(kind, T_tool_object (4, 4))``
    an object-library object carried in the gripper: it moves with the tool and is checked
    against the scene and the robot (not against the gripper holding it).
    :meth:`set_placement` moves the robot (base pose and rest configuration) without rebuilding
    (a model built with ``reach_filter=False``: the filtered pairs hold for one placement only).
    ``template``: the robot's :class:`ArmTemplate` of ``arm`` (built here when not given);
    ``aabbs (K, 2, 3)``: the obstacles' world boxes (:func:`cocoa_db.scene.obstacle_aabb` of each),
    when the caller keeps them.
    """

    def __init__(self, robot, arm, obstacles, q_rest, T_world_base, margin: float = 0.1,
                 allowed_contacts=(), reach_filter: bool = True, held=None, template: "ArmTemplate | None" = None,
                 aabbs=None):
        import pinocchio as pin

        from cocoa_db.collision import make_geometry_data
        from cocoa_db.scene import obstacle_aabb
        from cocoa_db.spatial import invert_transforms

        self.robot = robot
        self.arm = arm
        self.q_rest = check_array("q_rest", q_rest, (robot.nv,)).copy()
        self.T_world_base = check_transforms("T_world_base", T_world_base)
        model = robot.model
        self.model = model
        t = template if template is not None else ArmTemplate(robot, arm)
        if t.robot is not robot or t.arm_name != arm.name:
            raise InvalidInput(f"template must be the ArmTemplate of this robot and {arm.name!r}, got one of {t.arm_name!r}")
        self.template = t
        gm = t.geom_model.copy()
        self.moving_geometries = t.moving_geometries
        self.n_self_pairs = len(gm.collisionPairs)
        # obstacles near the arm, placed in the robot's root frame
        T_base_world = invert_transforms(self.T_world_base)
        q_pin = robot.to_pinocchio(self.q_rest)
        data = t.data()
        pin.framesForwardKinematics(model, data, q_pin)
        T_base_mount = data.oMf[model.getFrameId(arm.base_frame)].homogeneous
        anchor = (self.T_world_base @ T_base_mount)[:3, 3]
        origin = self.T_world_base[:3, :3] @ data.oMi[t.first_joint].translation + self.T_world_base[:3, 3]
        obstacles = list(obstacles)
        aabbs = (np.array([obstacle_aabb(o) for o in obstacles]).reshape(-1, 2, 3) if aabbs is None else
                 check_array("aabbs", aabbs, (len(obstacles), 2, 3)))
        self._add_obstacles(pin, gm, obstacles, aabbs, (anchor, origin), T_base_world, margin, allowed_contacts,
                            reach_filter)
        self.reach_filter = bool(reach_filter)   #: pairs chosen for this placement (set_placement refuses)
        self.allowed_contacts = tuple(allowed_contacts)
        self.held = None
        if held is not None:
            self._attach(pin, gm, model, arm, held, t.link_of, robot)
        self.geom_model = gm
        self.geom_data = make_geometry_data(gm)
        self.n_pairs = len(gm.collisionPairs)
        # (P,) bool: the pairs with a stand-in (a screen's narrowphase on one builds the BVHs first)
        self._lazy_pairs = None
        if self._lazy:
            M = np.asarray(gm.collisionPairMapping)   # geometry x geometry -> pair id, -1 when none (both ways)
            k = M[:, [g for g, _ in self._lazy]]
            self._lazy_pairs = np.zeros(self.n_pairs, dtype=bool)
            self._lazy_pairs[k[k >= 0]] = True
        self._broadphase = None   # built at the first whole-model check (in_collision): a screen does not use it
        self._q_pin = q_pin.copy()
        self._slots, self._simple, self._idx = t.slots, t.simple, t.idx
        self.n_checks = 0
        self._pin = pin
        self._pairs = None             # the batched checks' cull (:class:`~cocoa_db.collision.ArmPairs`), built when first used
        self.roadmap_memo: dict = {}   #: the roadmap nodes and edges found clear here (:func:`roadmap_path`)

    def _add_obstacles(self, pin, gm, obstacles, aabbs, points, T_base_world, margin, allowed_contacts, reach_filter):
        """Add the obstacles near the arm to ``gm`` (placed in the robot's root frame) and their
        pairs with the moving geometries. ``points``: the arm's mount and first joint in the world;
        with ``reach_filter`` an obstacle farther than the arm's reach from the mount is left out,
        and a geometry is paired with an obstacle only when the obstacle's box is within that
        geometry's reach of the first joint (+1 mm; :func:`_geometry_reach`: the others cannot touch
        in any configuration)."""
        from cocoa_db.collision import mesh_stand_in

        t, (anchor, origin) = self.template, points
        allowed = {}
        for link, obstacle in allowed_contacts:
            allowed.setdefault(obstacle, set()).add(link)
        self.obstacles, self._obstacle_ids = [], []
        self._lazy = []   # (geometry id, obstacle): a mesh's stand-in, its BVH built when a check needs it
        gap = np.linalg.norm(np.maximum(np.maximum(aabbs[:, 0] - anchor, anchor - aabbs[:, 1]), 0.0), axis=1)
        gap0 = np.linalg.norm(np.maximum(np.maximum(aabbs[:, 0] - origin, origin - aabbs[:, 1]), 0.0), axis=1)
        reach = t.chain_length + 0.3  # tool and gripper beyond the last anchor
        movers = np.flatnonzero(t.moving)
        for o, far, g0 in zip(obstacles, (gap > reach + margin).tolist(), gap0):
            if reach_filter and far:
                continue
            # a mesh's stand-in until a narrowphase needs it (_materialise); collisions only: t.bv
            shape = mesh_stand_in(o.mesh, t.bv) if o.kind == "mesh" else o.coal_shape(t.bv)
            gid = gm.addGeometryObject(pin.GeometryObject(f"obstacle:{o.name}", 0, 0, pin.SE3(T_base_world @ o.T_world_obstacle),
                                                          shape))
            if o.kind == "mesh":
                self._lazy.append((gid, o))
            skip = allowed.get(o.name, set())
            for rid in (movers[t.reach_of[movers] + 1e-3 >= g0] if reach_filter else movers).tolist():
                if t.link_of[rid] not in skip:
                    gm.addCollisionPair(pin.CollisionPair(rid, gid))
            self.obstacles.append(o)
            self._obstacle_ids.append(gid)

    @property
    def data(self):
        """The pinocchio ``Data`` of the calling thread (:meth:`ArmTemplate.data`): scratch, valid
        until this thread's next check of this arm."""
        return self.template.data()

    def _materialise(self) -> None:
        """Put the meshes' BVHs in place of their stand-ins (:func:`~cocoa_db.collision.mesh_stand_in`:
        the same type and local box, so the cull's boxes and pinocchio's pair functors hold):
        before the first check that could reach a stand-in's narrowphase."""
        for gid, o in self._lazy:
            shape = o.coal_shape(self.template.bv)
            shape.computeLocalAABB()   # the broadphase reads it (its update does not compute it)
            self.geom_model.geometryObjects[gid].geometry = shape
        self._lazy, self._lazy_pairs = [], None

    def _attach(self, pin, gm, model, arm, held, link_of, robot) -> None:
        """Add the held object as a geometry of the tool's parent joint, paired with every
        obstacle and every robot geometry except the gripper's."""
        from cocoa_db.collision import Obstacle
        from cocoa_db.query.grasps import _gripper_links
        from cocoa_db.scene import object_mesh

        kind, T_tool_object = held
        T_tool_object = check_transforms("held T_tool_object", T_tool_object)
        fr = model.frames[model.getFrameId(arm.tool_frame)]
        T_joint_object = fr.placement.homogeneous @ T_tool_object
        shape = Obstacle(f"held:{kind}", "mesh", (), np.eye(4), mesh=object_mesh(kind)).coal_shape(self.template.bv)
        gid = gm.addGeometryObject(pin.GeometryObject(f"held:{kind}", fr.parentJoint, model.getFrameId(arm.tool_frame),
                                                      pin.SE3(T_joint_object), shape))
        grip = set(_gripper_links(robot, arm))
        n_robot = len(link_of)
        for rid in range(n_robot):
            if link_of[rid] not in grip:
                gm.addCollisionPair(pin.CollisionPair(rid, gid))
        for oid in self._obstacle_ids:
            gm.addCollisionPair(pin.CollisionPair(gid, oid))
        self.held = (kind, T_tool_object)

    def set_placement(self, T_world_base=None, q_rest=None) -> None:
        """Move the robot: a new base pose ``(4, 4)`` and/or rest configuration ``(nv,)``
        (the arm's own joints in it are ignored). Needs a model built with ``reach_filter=False``:
        a filtered model's pairs are those that can touch from its own placement (1 mm of slack)."""
        if self.reach_filter:
            raise InvalidInput("set_placement needs an ArmCollisionModel built with reach_filter=False: this one "
                               "keeps only the obstacles and pairs that can touch from the placement it was built for")
        pin = self._pin
        from cocoa_db.spatial import invert_transforms

        self.roadmap_memo.clear()
        if q_rest is not None:
            self.q_rest = check_array("q_rest", q_rest, (self.robot.nv,)).copy()
            self._q_pin = self.robot.to_pinocchio(self.q_rest)
        if T_world_base is not None:
            self.T_world_base = check_transforms("T_world_base", T_world_base)
            T_base_world = invert_transforms(self.T_world_base)
            for o, gid in zip(self.obstacles, self._obstacle_ids):
                self.geom_model.geometryObjects[gid].placement = pin.SE3(T_base_world @ o.T_world_obstacle)
        if self._pairs:
            self._pairs.refresh(self._q_pin)

    def _q(self, q_arm) -> np.ndarray:
        q = self._q_pin.copy()
        if self._simple:
            q[self._idx] = q_arm
        else:
            for (iq, nq), v in zip(self._slots, q_arm):
                if nq == 1:
                    q[iq] = v
                else:
                    q[iq], q[iq + 1] = math.cos(v), math.sin(v)
        return q

    def in_collision(self, q_arm) -> bool:
        """Whether arm configuration ``q_arm (n,)`` touches the robot or the scene."""
        self.n_checks += 1
        if self._lazy:
            self._materialise()
        if self._broadphase is None:   # a dynamic AABB tree culls the far pairs (the pairwise loop's verdicts, ~4x faster)
            self._broadphase = self._pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, self.geom_model,
                                                                                          self.geom_data)
        return bool(self._pin.computeCollisions(self.model, self.data, self._broadphase, self._q(q_arm), True))

    def in_collision_batch(self, qs_arm) -> np.ndarray:
        """``(K,)`` bool for arm configurations ``qs_arm (K, n)``."""
        qs = np.atleast_2d(np.asarray(qs_arm, dtype=float))
        out = np.zeros(len(qs), dtype=bool)
        for i in self._hits(qs, np.arange(len(qs))):
            out[i] = True
        return out

    def first_collision(self, qs_arm) -> int:
        """Index of the first colliding configuration of ``qs_arm (K, n)``, or -1."""
        qs = np.atleast_2d(np.asarray(qs_arm, dtype=float))
        return next(self._hits(qs, np.arange(len(qs))), -1)

    def valid(self, q_arm) -> bool:
        q_arm = np.asarray(q_arm, dtype=float)
        return bool(np.all(q_arm >= self.arm.lower) and np.all(q_arm <= self.arm.upper)) and not self.in_collision(q_arm)

    def segment_valid(self, qa, qb, resolution: float) -> bool:
        """The straight joint-space motion ``qa -> qb`` is clear at every ``resolution`` rad of
        the joint that moves most (the tests' criterion: no joint moves more than
        ``resolution`` between two checked configurations), ``qb`` included, ``qa`` not
        (:func:`segment_points`, coarse first)."""
        pts = segment_points(qa, qb, resolution)
        return next(self._hits(pts, np.arange(len(pts))), -1) < 0

    def _hits(self, qs, order):
        """The indices of the colliding configurations of ``qs (K, n)`` in ``order``, lazily (a
        caller wanting the first stops there)."""
        verdict = self.screen(qs)
        return (int(i) for i in order if verdict(int(i)))

    def screen(self, qs_arm):
        """``verdict(i) -> bool``, whether configuration ``qs_arm[i]`` (``(K, n)``) collides: the
        cull of all K done at once (:class:`~cocoa_db.collision.ArmPairs`), each verdict's
        narrowphase when asked, on only the pairs live there (pinocchio's, so the verdicts of
        checking every pair). Fewer than ``_SCREEN_MIN`` configurations, or without the cull (a
        joint it does not model): one whole-model check per verdict."""
        qs = np.atleast_2d(np.asarray(qs_arm, dtype=float))
        if self._pairs is None:
            from cocoa_db.collision import ArmPairs

            ap = ArmPairs(self.model, self.geom_model, self.geom_data, self.arm.joint_names, self._q_pin,
                          shared=self.template.pairs_memo, n_robot=self.template.n_robot)
            self._pairs = ap if ap.supported else False
        if not self._pairs or len(qs) < _SCREEN_MIN:
            return lambda i: self.in_collision(qs[i])
        pin, model, gm, gd, data_of = self._pin, self.model, self.geom_model, self.geom_data, self.template.data
        parts: dict = {}   # block of _SCREEN_BLOCK configurations -> (pair ids, (B, L) live, (B,) any live)

        def verdict(i: int) -> bool:
            self.n_checks += 1
            b, r = divmod(i, _SCREEN_BLOCK)
            part = parts.get(b)
            if part is None:
                ids, hit = self._pairs.live(*self._pairs.boxes(qs[b * _SCREEN_BLOCK:(b + 1) * _SCREEN_BLOCK]))
                part = parts[b] = (ids, hit, hit.any(axis=1).tolist())
                if self._lazy and self._lazy_pairs[ids[hit.any(axis=0)]].any():
                    self._materialise()
            if not part[2][r]:
                return False
            pin.updateGeometryPlacements(model, data_of(), gm, gd, self._q(qs[i]))
            for k in part[0][part[1][r]].tolist():
                if pin.computeCollision(gm, gd, k):
                    return True
            return False

        return verdict

    def colliding_pairs(self, q_arm) -> list[tuple[str, str]]:
        """Names of the colliding pairs at ``q_arm (n,)`` (for messages)."""
        pin = self._pin
        if self._lazy:
            self._materialise()
        pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, self._q(q_arm), False)
        out = []
        g = self.geom_model.geometryObjects
        for k, cp in enumerate(self.geom_model.collisionPairs):
            if self.geom_data.collisionResults[k].isCollision():
                out.append((g[cp.first].name, g[cp.second].name))
        return out


#: configurations culled together by :meth:`ArmCollisionModel.screen` (long dense paths in blocks)
_SCREEN_BLOCK = 256
#: fewer configurations than this are checked one by one (the cull's numpy costs ~8 broadphase checks)
_SCREEN_MIN = 10


def segment_points(qa, qb, resolution: float) -> np.ndarray:
    """``(n, d)`` the configurations :meth:`ArmCollisionModel.segment_valid` checks on the straight
    motion ``qa -> qb`` (``(d,)`` each), in its order: ``n`` equal steps, no joint moving more than
    ``resolution`` in one, ``qb`` included and ``qa`` not; ``qb`` first, then the middle, the
    quarters... (so a blocked motion fails early)."""
    qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
    n = max(1, int(math.ceil(float(np.abs(qb - qa).max()) / resolution)))
    return qa + (qb - qa) * _bisection_fractions(n)


@functools.lru_cache(maxsize=512)
def _bisection_fractions(n: int) -> np.ndarray:
    """``(n, 1)`` :func:`_bisection_order` ``/ n`` (read-only: shared by every segment of ``n`` steps)."""
    t = (np.array(_bisection_order(n), dtype=float) / n)[:, None]
    t.flags.writeable = False
    return t


def _bisection_order(n: int) -> list[int]:
    """Indices 1..n in the order middle, quarters, eighths... (n last is included)."""
    seen, out = set(), []
    out.append(n)
    seen.add(n)
    step = n
    while step > 1:
        step = max(1, step // 2)
        for i in range(step, n, step):
            if i not in seen:
                seen.add(i)
                out.append(i)
    for i in range(1, n):
        if i not in seen:
            out.append(i)
    return out


def plan_arm_motion(checker: ArmCollisionModel, q_start, goals, config: ArmMotionConfig = ArmMotionConfig(),
                    seed: int = 0, full_checker=None, roadmap=None) -> ArmPlan:
    """A collision-free motion of ``checker.arm`` from ``q_start (n,)`` to one of ``goals (G, n)``
    (joint goals; the first reachable one is taken, the planners connect to any).

    ``roadmap``: the arm's :class:`~cocoa_db.stores.roadmap.RoadmapTable` (:func:`load_roadmap`),
    searched first with ``config.planner == "roadmap"`` (:func:`roadmap_path`); the fallback
    planner gets what is left of ``config.time_budget`` when it has no clear path, or when
    there is no roadmap. ``full_checker``: an optional :class:`~cocoa_db.collision.CollisionChecker` of the whole
    robot and scene, used to name what the start touches. Raises
    :class:`~cocoa_db.errors.PlanningFailed` with reason ``"start_in_collision"``,
    ``"goal_in_collision"`` or ``"timeout"``, and :class:`~cocoa_db.errors.InvalidInput` for
    configurations outside the joint limits.
    """
    t_begin = time.perf_counter()
    arm = checker.arm
    n = arm.dof
    q_start = check_array("q_start", q_start, (n,))
    goals = np.atleast_2d(check_array("goals", goals, None))
    if goals.ndim != 2 or goals.shape[1] != n or len(goals) == 0:
        raise InvalidInput(f"goals must have shape (G, {n}) with G >= 1, got {np.shape(goals)}")
    for name, q in [("q_start", q_start)] + [(f"goal {i}", g) for i, g in enumerate(goals)]:
        bad = np.flatnonzero((q < arm.lower - 1e-9) | (q > arm.upper + 1e-9))
        if len(bad):
            j = bad[0]
            raise InvalidInput(f"{name}: joint {arm.joint_names[j]!r} = {q[j]:.4f} rad is outside its limits "
                               f"[{arm.lower[j]:.4f}, {arm.upper[j]:.4f}]")
    q_start = np.clip(q_start, arm.lower, arm.upper)
    goals = np.clip(goals, arm.lower, arm.upper)
    if checker.in_collision(q_start):
        pairs = checker.colliding_pairs(q_start)
        raise PlanningFailed(f"the start configuration of {arm.name} is in collision: {pairs[:4]}", reason="start_in_collision")
    free = [g for g in goals if not checker.in_collision(g)]
    if not free:
        pairs = checker.colliding_pairs(goals[0])
        raise PlanningFailed(f"every goal configuration of {arm.name} ({len(goals)}) is in collision, e.g. {pairs[:4]}",
                             reason="goal_in_collision")
    res = config.resolution
    vmax = np.asarray(arm.velocity_limit, dtype=float) * config.velocity_scale
    amax = np.full(n, float(config.acceleration_limit))

    # already there, or a straight line: no planner needed
    for g in free:
        if checker.segment_valid(q_start, g, res):
            W = np.array([q_start, g])
            return _finish(checker, W, config, vmax, amax, seed, 0.0, t_begin, arm, "direct")
    free = sorted(free, key=lambda g: float(np.linalg.norm(g - q_start)))[: config.max_goal_solutions]
    planning_time = 0.0
    deadline = t_begin + config.time_budget
    for res_plan in dict.fromkeys((max(config.planning_resolution, res), res)):
        W, dt, name = _plan_any(checker, q_start, free, config, res_plan, seed, roadmap, deadline)
        planning_time += dt
        try:  # the blended path is checked every res rad there, down to the corners themselves
            return _finish(checker, W, config, vmax, amax, seed, planning_time, t_begin, arm, name)
        except PlanningFailed as exc:
            if exc.reason != "verification_failed":
                raise  # pragma: no cover
    raise PlanningFailed(f"the path of {arm.name} failed its dense re-check at {res} rad", reason="verification_failed")  # pragma: no cover


#: the closest goal states the roadmap search joins (the fallback planner gets all): each goal's
#: connections are tried one blocked leg per search, so a goal in clutter costs up to that many
_ROADMAP_GOALS = 4


def _plan_any(checker, q_start, free, config: ArmMotionConfig, res: float, seed: int, roadmap, deadline: float):
    """The roadmap's path when it has a clear one, else the fallback planner's within what is
    left of the budget: ``(waypoints (M, n), planning time s, planner name)``."""
    t0 = time.perf_counter()
    if config.planner == "roadmap" and roadmap is not None:
        W = roadmap_path(checker, roadmap, q_start, free[:_ROADMAP_GOALS], res, deadline, config.roadmap_connections)
        if W is not None:
            if config.simplify:
                W = string_pull(W, lambda qa, qb: checker.segment_valid(qa, qb, res))
            return W, time.perf_counter() - t0, "roadmap"
    ompl = config.fallback_planner if config.planner == "roadmap" else config.planner
    left = deadline - time.perf_counter()
    if left <= 0.0:
        raise PlanningFailed(f"no collision-free motion of {checker.arm.name} within the time budget of "
                             f"{config.time_budget:g} s (the roadmap found no clear path)", reason="timeout")
    W, dt = _plan_once(checker, q_start, free, replace(config, planner=ompl, time_budget=left), res, seed)
    return W, time.perf_counter() - t0, ompl


def _joint_space(arm) -> Space:
    """The arm's joint box (its limits, rad); configurations ``(n,)``."""
    n = arm.dof

    def build(ob):
        space = ob.RealVectorStateSpace(n)
        box = ob.RealVectorBounds(n)
        for i in range(n):
            box.setLow(i, float(arm.lower[i]))
            box.setHigh(i, float(arm.upper[i]))
        space.setBounds(box)
        return space

    def write(state, q) -> None:
        for i in range(n):
            state[i] = float(q[i])

    return Space(build=build, read=lambda s: [s[i] for i in range(n)], write=write)


def _plan_once(checker: ArmCollisionModel, q_start, free, config: ArmMotionConfig, res: float, seed: int):
    """One OMPL query at check spacing ``res`` to any of the goals ``free (G, n)``: the
    (simplified) waypoints ``(M, n)`` and the solve time, s."""
    def motion_valid(qa, qb) -> bool:
        return checker.segment_valid(qa, qb, res)

    solution = solve(
        _joint_space(checker.arm), lambda q: not checker.in_collision(q), motion_valid, q_start, np.array(free),
        planner=config.planner, time_budget=config.time_budget, seed=seed,
        what=f"collision-free motion of {checker.arm.name}",
        cost_threshold=config.cost_factor * float(np.linalg.norm(free[0] - q_start)), extension_range=config.range)
    if not config.simplify:
        return solution.raw, solution.planning_time
    return string_pull(solution.simplified(), motion_valid), solution.planning_time


def _finish(checker, W, config, vmax, amax, seed, planning_time, t_begin, arm, planner_name) -> ArmPlan:
    t1 = time.perf_counter()
    res = config.resolution
    dev = config.max_deviation
    while True:
        blended = BlendedPath(W, dev)
        clear = checker.first_collision(blended.dense_points(res)) < 0
        if clear or dev == 0.0:
            break
        dev = dev / 2 if dev > 0.005 else 0.0
    if not clear:
        raise PlanningFailed(f"the simplified path of {arm.name} failed its dense re-check", reason="verification_failed")
    traj = time_parameterize(blended, vmax, amax, grid=min(0.02, res * 2), names=arm.joint_names)
    return ArmPlan(
        arm=arm.name, joint_names=tuple(arm.joint_names), q_start=W[0].copy(), q_goal=W[-1].copy(), waypoints=W,
        path=blended, trajectory=traj, q_rest=checker.q_rest.copy(), T_world_base=checker.T_world_base.copy(),
        arm_indices=np.asarray(arm.indices), planner=planner_name, seed=int(seed), duration=traj.duration,
        length=float(blended.length), planning_time=planning_time, simplification_time=time.perf_counter() - t1,
        total_time=time.perf_counter() - t_begin, blend_deviation=dev,
    )


# ----------------------------------------------------------------------------------------
# the roadmap, searched lazily (issue 20, item 4)
# ----------------------------------------------------------------------------------------
_ROADMAPS: dict = {}   # (path, mtime_ns, size, robot hash) -> (RoadmapTable, _RoadmapGraph)


def load_roadmap(db_dir, robot, arm):
    """The roadmap store of ``arm`` in ``db_dir`` (``roadmap.<arm>.h5``), opened once per file
    version and checked against ``robot``; None without a folder or a store. A store built for
    another robot model raises :class:`~cocoa_db.errors.StaleDatabase` with its rebuild command."""
    from pathlib import Path

    from cocoa_db.stores import roadmap as store

    if db_dir is None:
        return None
    p = store.path(Path(db_dir), arm.name)
    try:
        st = p.stat()
    except OSError:
        return None
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size, id(robot))
    if key not in _ROADMAPS:
        table = store.open(p, robot, arm.name)
        if table.nodes.shape[1:] != (arm.dof,):
            raise InvalidInput(f"{p} holds configurations of {table.nodes.shape[1]} joints, {arm.name} has {arm.dof}")
        for k in [k for k in _ROADMAPS if k[0] == key[0]]:
            del _ROADMAPS[k]
        _ROADMAPS[key] = (table, _RoadmapGraph(table))
    return _ROADMAPS[key][0]


class _RoadmapGraph:
    """A roadmap's edges as arrays and its nearest-node tree (built once per store)."""

    def __init__(self, table):
        from scipy.spatial import cKDTree

        self.nodes = np.ascontiguousarray(table.nodes, dtype=float)
        self.tree = cKDTree(self.nodes)
        E = np.asarray(table.edges, dtype=np.int64).reshape(-1, 2)
        self.i, self.j = E[:, 0], E[:, 1]
        self.length = np.asarray(table.edge_length, dtype=float)
        self.edge_of = {(int(a), int(b)): e for e, (a, b) in enumerate(E.tolist())}   # (i < j) -> edge id


def _graph_of(table) -> _RoadmapGraph:
    for t, g in _ROADMAPS.values():
        if t is table:
            return g
    g = _RoadmapGraph(table)        # a table not opened by load_roadmap: keep the last few
    for k in [k for k in _ROADMAPS if k[0] == "table"][:-3]:
        del _ROADMAPS[k]
    _ROADMAPS[("table", id(table))] = (table, g)
    return g


def _memo(checker, table, res: float) -> dict:
    """What this checker (one scene and placement) found of the roadmap's nodes and edges at check
    spacing ``res``: ``node``/``edge`` int8 arrays (0 unknown, 1 clear, -1 blocked)."""
    key = (table.checksum, float(res))
    m = checker.roadmap_memo.get(key)
    if m is None:
        m = {"node": np.zeros(len(table.nodes), dtype=np.int8), "edge": np.zeros(len(table.edges), dtype=np.int8)}
        checker.roadmap_memo[key] = m
    return m


def roadmap_path(checker: ArmCollisionModel, table, q_start, goals, res: float, deadline: float,
                 connections: int = 12):
    """A lazy search of the roadmap ``table`` from ``q_start (n,)`` to any of ``goals (G, n)``
    (both clear): ``(M, n)`` waypoints whose nodes and straight motions ``checker`` found clear
    at every ``res`` rad, or None when the roadmap holds no clear path (or ``deadline``, a
    ``time.perf_counter()`` instant, passes).

    The start and each goal are joined to their ``connections`` nearest nodes; Dijkstra (path
    length, scipy's) finds the shortest path over the nodes and edges not found blocked; its
    unchecked nodes, then its unchecked edges are checked, and the search runs again until a
    path is clear. The verdicts are kept on the
    checker (:attr:`ArmCollisionModel.roadmap_memo`), so the next query in the same scene skips
    those checks; since each search is exact, the path found is the shortest clear one of the
    graph either way (the same with or without the memory).
    """
    g = _graph_of(table)
    memo = _memo(checker, table, res)
    q_start, goals = np.asarray(q_start, dtype=float), np.atleast_2d(np.asarray(goals, dtype=float))
    N = len(g.nodes)
    k = min(connections, N)
    if k == 0:
        return None
    ends = np.vstack([q_start[None], goals])            # virtual nodes N (start), N+1.. (goals)
    d, idx = g.tree.query(ends, k=k)
    d, idx = np.reshape(d, (len(ends), k)), np.reshape(idx, (len(ends), k))
    # the query's graph: the roadmap's edges, then the virtual ones (end, node)
    vi = np.repeat(N + np.arange(len(ends)), k)
    rows, cols = np.concatenate([g.i, vi]), np.concatenate([g.j, idx.ravel()])
    length = np.concatenate([g.length, d.ravel()])
    edge_state = np.concatenate([memo["edge"], np.zeros(len(vi), dtype=np.int8)])
    E = len(g.i)
    virtual = {(int(a), int(b)): E + m for m, (a, b) in enumerate(zip(vi.tolist(), idx.ravel().tolist()))}
    graph = _QueryGraph(rows, cols, length, N + len(ends))
    searches = 0
    while time.perf_counter() < deadline:
        searches += 1
        if searches == _SCREEN_AFTER:   # a cluttered query: every node's verdict now, in one pass
            for v in np.flatnonzero(memo["node"] == 0):
                memo["node"][v] = -1 if checker.in_collision(g.nodes[v]) else 1
        path = graph.shortest(memo["node"], edge_state, N, len(goals))
        if path is None:
            return None
        legs = [g.edge_of[(a, b)] if b < N else virtual[(b, a)] if a < N else virtual[(a, b)]
                for a, b in (sorted(leg) for leg in zip(path[:-1], path[1:]))]
        clear = _check_path(checker, g, memo["node"], edge_state, path, legs, rows, cols, ends, res, deadline)
        memo["edge"][:] = edge_state[:E]
        if clear:
            return np.array([_point(g, ends, v) for v in path])
    return None


def _point(g, ends, v: int) -> np.ndarray:
    N = len(g.nodes)
    return g.nodes[v] if v < N else ends[v - N]


#: searches of one query after which every unchecked node is checked at once (a node check is
#: one collision check; each node found blocked on a path otherwise costs a search)
_SCREEN_AFTER = 8


class _QueryGraph:
    """One query's graph (roadmap edges, then the start and goal legs) as a CSR matrix holding
    both directions, built once; :meth:`shortest` re-weights it (blocked: inf) and runs
    scipy's Dijkstra from the start."""

    def __init__(self, rows, cols, length, V: int):
        from scipy.sparse import csr_matrix

        self.rows, self.cols, self.length = rows, cols, length
        ids = np.arange(1, len(rows) + 1, dtype=float)
        A = csr_matrix((np.concatenate([ids, ids]), (np.concatenate([rows, cols]), np.concatenate([cols, rows]))),
                       shape=(V, V))
        self.edge_at = A.data.astype(np.int64) - 1        # CSR slot -> edge id
        self.A = A

    def shortest(self, node_state, edge_state, N: int, n_goals: int):
        """The shortest start-goal path over the edges not known blocked (virtual ids: N the
        start, N+1+i goal i): its node ids, or None."""
        from scipy.sparse.csgraph import dijkstra

        alive = np.concatenate([node_state, np.zeros(1 + n_goals, dtype=np.int8)]) >= 0
        ok = (edge_state >= 0) & alive[self.rows] & alive[self.cols]
        e = self.edge_at
        self.A.data = np.where(ok[e], self.length[e] + 1e-12, np.inf)
        dist, pred = dijkstra(self.A, directed=True, indices=N, return_predecessors=True)
        goal_ids = N + 1 + np.arange(n_goals)
        best = goal_ids[np.argmin(dist[goal_ids])]
        if not np.isfinite(dist[best]):
            return None
        path = [int(best)]
        while path[-1] != N:
            path.append(int(pred[path[-1]]))
        return path[::-1]


def _check_path(checker, g, node_state, edge_state, path, legs, rows, cols, ends, res: float, deadline: float) -> bool:
    """Check ``path``'s unknown nodes, then (when they are clear) its unknown edges, shortest first:
    all of them, since a blocked path costs a search and a clear edge is kept for later; mark what
    is found. True when the whole path is clear."""
    N = len(g.nodes)
    blocked = False
    for v in path[1:-1]:
        if node_state[v] == 0:
            node_state[v] = -1 if checker.in_collision(g.nodes[v]) else 1
            blocked |= node_state[v] < 0
    if blocked:
        return False
    todo = [e for e in legs if edge_state[e] == 0]
    pts = {e: (_point(g, ends, int(rows[e])), _point(g, ends, int(cols[e]))) for e in todo}
    for e in sorted(todo, key=lambda e: float(np.linalg.norm(pts[e][1] - pts[e][0]))):
        if time.perf_counter() > deadline:
            return False
        edge_state[e] = 1 if checker.segment_valid(pts[e][0], pts[e][1], res) else -1
        blocked |= edge_state[e] < 0
    return not blocked

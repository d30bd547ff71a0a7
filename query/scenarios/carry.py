"""Objects in the hand: the query layer checks the arm, not what it carries.

:func:`carried_sweep` re-checks a planned motion densely with the carried object's mesh (shrunk
by ``shrink`` about its centre, so the surface it rests on at the start is not a contact) against
the scene and the robot's links outside the gripper, with coal. :func:`find_carry_configuration`
finds an arm configuration to drive with the object over the base, and
:func:`carrying_footprint` the navigation footprint of the robot holding it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.collision import CollisionChecker, coal_transform
from cocoa_db.query.scenarios.world import Attachment
from cocoa_db.scene import object_mesh
from cocoa_db.spatial import invert_transforms

__all__ = ["SweepCheck", "carried_sweep", "CarryConfiguration", "find_carry_configuration", "carrying_footprint"]


@dataclass
class SweepCheck:
    """A motion re-checked with the carried object: ``clear``, the samples checked, and the
    first contact (sample index and what it touches) if any."""

    clear: bool
    samples: int
    first: int = -1
    touching: str = ""
    seconds: float = 0.0
    notes: list = field(default_factory=list)


def _shrunk_mesh_bvh(kind: str, shrink: float):
    """The object's mesh as a coal BVH, scaled about its bounding-box centre so every surface point
    moves inward by at least ``shrink`` m along each axis where the object is thicker than
    ``4 shrink`` (thin directions keep half their thickness)."""
    import coal

    mesh = object_mesh(kind)
    v = np.asarray(mesh.vertices, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    scale = np.where(half > 2 * shrink, (half - shrink) / np.maximum(half, 1e-12), 0.5)
    vs = c + (v - c) * scale
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(mesh.faces), len(vs))
    m.addVertices(np.ascontiguousarray(vs))
    m.addTriangles(np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64)))
    m.endModel()
    return m


def carried_sweep(robot, plan, attachment: Attachment, obstacles, *, step: float = 0.02, shrink: float = 0.002,
                  endpoint_slack: float = 0.01, gripper_links=()) -> SweepCheck:
    """Re-check ``plan`` (an ArmPlan) with the object of ``attachment`` riding with the tool:
    at configurations at most ``step`` rad apart along the path, the object's mesh (shrunk by
    ``shrink`` m) against ``obstacles`` (scene :class:`~cocoa_db.collision.Obstacle`) and against
    the robot's collision geometry outside ``gripper_links``. Within ``endpoint_slack`` m of the
    object's start and end poses, contacts with the obstacles are allowed: a lift starts, and a
    placing motion ends, with the object on its support (the grasp holds it a few mm off the
    pose the planner assumed, by the tracking error)."""
    import coal


    t0 = time.perf_counter()
    arm = robot.manipulator(plan.arm)
    shape = _shrunk_mesh_bvh(attachment.kind, shrink)
    T_tool_object = invert_transforms(attachment.T_object_tool)
    pts = plan.path.dense_points(step)
    qs = plan.full_configurations(pts)
    T_world_mount = plan.T_world_base @ robot.frame_poses(plan.q_rest, [arm.base_frame])[0]
    Ts_world_object = T_world_mount @ arm.fk(pts) @ T_tool_object
    req = coal.CollisionRequest()
    obstacle_shapes = [(o.name, o.coal_shape(), coal_transform(o.T_world_obstacle)) for o in obstacles]
    checker = CollisionChecker(robot)
    skip = set(gripper_links)
    gobjs = robot.collision_model.geometryObjects
    links = [robot.model.frames[g.parentFrame].name for g in gobjs]
    p0, p1 = Ts_world_object[0, :3, 3], Ts_world_object[-1, :3, 3]
    for i, (q, T) in enumerate(zip(qs, Ts_world_object)):
        tf = coal_transform(T)
        near_end = min(np.linalg.norm(T[:3, 3] - p0), np.linalg.norm(T[:3, 3] - p1)) <= endpoint_slack
        for name, s, tfo in ([] if near_end else obstacle_shapes):
            res = coal.CollisionResult()
            if coal.collide(shape, tf, s, tfo, req, res):
                return SweepCheck(False, len(qs), i, name, time.perf_counter() - t0)
        T_base_object = invert_transforms(plan.T_world_base) @ T
        tfb = coal_transform(T_base_object)
        for k, (_, gshape, T_base_geom) in enumerate(checker.geometry_placements(q)):
            if links[k] in skip:
                continue
            res = coal.CollisionResult()
            if coal.collide(shape, tfb, gshape, coal_transform(T_base_geom), req, res):
                return SweepCheck(False, len(qs), i, f"robot:{links[k]}", time.perf_counter() - t0)
    return SweepCheck(True, len(qs), -1, "", time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------
# driving with an object in the hand
# --------------------------------------------------------------------------------------------
@dataclass
class CarryConfiguration:
    """An arm configuration ``q_arm (n,)`` (the whole robot: ``q (nv,)``) to drive with a held
    object: free of self-collision and of object-robot contact, the object above the base body
    and within its outline; ``T_base_object (4, 4)`` where the object is then; ``distance`` (rad)
    from the tuck it was searched around; ``tried`` candidates."""

    q_arm: np.ndarray
    q: np.ndarray
    T_base_object: np.ndarray
    distance: float
    tried: int


def find_carry_configuration(robot, arm, attachment: Attachment, q_navigation, base_box, *, centres=(), seed: int = 0,
                             samples: int = 1000, uniform: int = 6000, sigma: float = 0.5, shrink: float = 0.002,
                             margin: float = 0.05,
                             overhang: float = 0.1, keep: int = 12, gripper_links=()) -> CarryConfiguration | None:
    """A configuration of ``arm`` to drive with its held object: the rest of the robot at
    ``q_navigation (nv,)`` (torso down, the other arm tucked), the object at least ``margin`` m
    above the top of ``base_box (2, 3)`` (the base body's box in the base frame, [min, max]) and
    within its planar outline grown by ``overhang`` m, without self-collision or object-robot
    contact (the object's mesh shrunk by ``shrink`` m, the gripper's links excepted).

    Candidates (seeded): ``samples`` Gaussian samples (``sigma`` rad) around each of ``centres``
    (arm configurations, e.g. the current one) and the tuck, and ``uniform`` samples in the joint
    limits. They are tested nearest to the first centre first; of the first ``keep`` that qualify,
    the one whose robot-and-object outline sticks out least beyond the base outline (then: the
    nearest) is returned; None if none qualifies."""
    import coal

    from cocoa_db.render import primitive_points

    arm = robot.manipulator(arm) if isinstance(arm, str) else arm
    idx = list(arm.indices)
    q_nav = np.asarray(q_navigation, dtype=float)
    centres = [np.asarray(c, dtype=float) for c in centres] + [q_nav[idx]]
    base_box = np.asarray(base_box, dtype=float)
    rng = np.random.default_rng(seed)
    checker = CollisionChecker(robot)
    shape = _shrunk_mesh_bvh(attachment.kind, shrink)
    mesh_v = np.asarray(object_mesh(attachment.kind).vertices, dtype=float)
    T_tool_object = invert_transforms(attachment.T_object_tool)
    gobjs = robot.collision_model.geometryObjects
    links = [robot.model.frames[g.parentFrame].name for g in gobjs]
    skip = set(gripper_links)
    req = coal.CollisionRequest()
    T_mount = robot.frame_poses(q_nav, [arm.base_frame])[0]
    per = max(1, samples // len(centres))
    cands = np.vstack([np.clip(c + rng.normal(0.0, sigma, size=(per, len(idx))), arm.lower, arm.upper) for c in centres]
                      + [np.array(centres)] + [rng.uniform(arm.lower, arm.upper, size=(uniform, len(idx)))])
    Ts = T_mount @ arm.fk(cands) @ T_tool_object          # (K, 4, 4) the object in the base frame
    # the cheap test first, for all at once: the object's mesh over the base
    V = np.einsum("kij,vj->kvi", Ts[:, :3, :3], mesh_v) + Ts[:, None, :3, 3]
    lo_xy, hi_xy = base_box[0, :2] - overhang, base_box[1, :2] + overhang
    ok = ((V[..., 2].min(axis=1) >= base_box[1, 2] + margin) & np.all(V[..., :2] >= lo_xy, axis=(1, 2))
          & np.all(V[..., :2] <= hi_xy, axis=(1, 2)))
    sel = np.flatnonzero(ok)
    sel = sel[np.argsort(np.linalg.norm(cands[sel] - centres[0], axis=1))]   # nearest the first centre first
    found = []
    tried = 0
    for q_arm, T_base_object, v in zip(cands[sel], Ts[sel], V[sel]):
        tried += 1
        q = q_nav.copy()
        q[idx] = q_arm
        if checker.self_collision(q):
            continue
        placements = checker.geometry_placements(q)
        tf = coal_transform(T_base_object)
        if any(links[k] not in skip and coal.collide(shape, tf, s, coal_transform(T), req, coal.CollisionResult())
               for k, (_, s, T) in enumerate(placements)):
            continue
        pts = np.vstack([v] + [primitive_points(s, T) for _, s, T in placements])
        out = float(max(np.max(base_box[0, :2] - pts[:, :2]), np.max(pts[:, :2] - base_box[1, :2]), 0.0))
        found.append((out, float(np.linalg.norm(q_arm - centres[0])), q_arm.copy(), q, T_base_object.copy()))
        if len(found) >= keep:
            break
    if not found:
        return None
    out, dist, q_arm, q, T = min(found, key=lambda f: (round(f[0], 2), f[1]))
    return CarryConfiguration(q_arm, q, T, dist, tried)


def carrying_footprint(robot, q, kind: str, T_base_object, base_footprint=None):
    """The navigation :class:`~cocoa_db.query.navigation.Footprint` of the robot at ``q (nv,)``
    holding a ``kind`` object at ``T_base_object (4, 4)``: the robot's boxes, the upper one grown
    to contain the object's mesh. The inscribed radii (used only to prove areas enclosed) are
    kept from ``base_footprint`` (the tucked robot's) where given: smaller radii keep that proof
    conservative."""
    from cocoa_db.query.navigation import Footprint

    fp = Footprint.from_robot(robot, q)
    v = np.asarray(object_mesh(kind).vertices, dtype=float)
    T = np.asarray(T_base_object, dtype=float)
    w = v @ T[:3, :3].T + T[:3, 3]
    boxes = fp.boxes.copy()
    k = int(np.argmax(boxes[:, 1, 2]))           # the band that reaches highest: torso and arms
    boxes[k, 0] = np.minimum(boxes[k, 0], w.min(axis=0))
    boxes[k, 1] = np.maximum(boxes[k, 1], w.max(axis=0))
    corners = boxes[:, :, :2]
    radius = float(max(np.hypot(corners[:, i, 0], corners[:, j, 1]).max() for i in (0, 1) for j in (0, 1)))
    inscribed = fp.inscribed if base_footprint is None else np.minimum(
        fp.inscribed, np.resize(base_footprint.inscribed, fp.inscribed.shape))
    return Footprint(boxes=boxes, radius=radius, inscribed=inscribed)

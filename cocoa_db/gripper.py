"""A gripper built from the robot model, and the simulation of a grasp with it.

:class:`Gripper` reads an SRDF ``end_effector`` (its group's joints and links) and the URDF:
the static links (the palm) and the finger links, each finger turning about its joint
(the gripper joint or a mimic of it), with the links' collision primitives. Everything is
expressed in the arm's tool frame (``left_tool`` for CoCoA: between the fingertips, 0.14 m
from the palm along the palm's x axis); the approach direction is the tool's +x.

:class:`GraspSimulator` plays OpenRAVE's grasper against one object with coal:

1. place the open gripper (the *preshape*) far back along an approach direction, with a roll
   about it, and move it along the approach until it first touches the object (conservative
   advancement with coal's signed distances: a translation by the current distance cannot
   penetrate);
2. back off by the *standoff*;
3. close each finger (independently) until it touches the object or reaches its closed limit
   (conservative advancement in the joint angle: no point of the finger moves faster than
   its farthest point from the axis); fingers that end up crossing each other make the grasp
   invalid (the real ones would have stopped on each other);
4. collect the contacts: for box primitives the whole contact patch (the part of the object's
   surface within ``contact_margin`` of the box, clipped triangle by triangle, reduced to its
   extreme points), each with its inward normal; for mesh shapes (the PR2's finger pads) the
   patch is the shape's surface samples (every :data:`MESH_PATCH_SPACING` m) within
   ``contact_margin`` of the object, at their nearest object points, reduced the same way, with
   coal's nearest point; other primitives give coal's nearest point.

>>> gripper = Gripper.from_robot(robot, "left_gripper")
>>> sim = GraspSimulator(gripper, load_object("mug"))
>>> g = sim.simulate(point, direction, roll=0.0, standoff=0.0, preshape=gripper.open_value)
>>> g.contacts.points, g.contacts.normals        # (C, 3), (C, 3) in the object frame
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from cocoa_db.collision import coal_transform, mesh_bvh
from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.spatial import axis_angle_rotations, cross
from cocoa_db.validate import check_array, check_int, check_number, check_transforms

APPROACH_AXIS_TOOL = np.array([1.0, 0.0, 0.0])  #: the approach direction in the tool frame
#: m: the spacing of the points sampled on a mesh shape's surface for its contact patch
MESH_PATCH_SPACING = 0.002


# ----------------------------------------------------------------------------------------
# small rotation helpers
def _unit(name: str, v) -> np.ndarray:
    """``v (3,)`` checked (finite, not zero) and scaled to unit length."""
    v = check_array(name, v, (3,))
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise InvalidInput(f"{name} must be a non-zero 3-vector, got {v.tolist()}")
    return v / norm


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation ``(3, 3)`` taking unit vector ``a (3,)`` to unit vector ``b (3,)``
    (for opposite vectors: a half turn about a fixed axis perpendicular to ``a``)."""
    a, b = _unit("a", a), _unit("b", b)
    c = float(a @ b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [0.0, 0.0, 1.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return axis_angle_rotations(perp / np.linalg.norm(perp), np.pi)
    return axis_angle_rotations(v / s, np.arctan2(s, c))


def approach_rotation(direction, roll: float, approach_axis=APPROACH_AXIS_TOOL) -> np.ndarray:
    """``R_object_tool (3, 3)``: the tool's approach axis along ``direction (3,)`` (object frame),
    then turned by ``roll`` rad about it."""
    d = _unit("direction", direction)
    return axis_angle_rotations(d, check_number("roll", roll, unit="rad")) @ rotation_between(approach_axis, d)


# ----------------------------------------------------------------------------------------
# the gripper
@dataclass(frozen=True, eq=False)
class GripperShape:
    """One collision primitive of a gripper link."""

    name: str                 #: geometry object name in the robot's collision model
    link: str                 #: link it belongs to
    kind: str                 #: "box" or "other" (coal shape of another kind)
    half_extents: np.ndarray  #: (3,) m for boxes, else zeros
    shape: object             #: the coal geometry
    T_frame_shape: np.ndarray  #: (4, 4) in the tool frame (static) or in its finger joint's frame
    finger: int               #: index into Gripper.fingers, or -1 for a static (palm) shape
    reach: float              #: m per unit gripper value: a bound on the speed of the shape's points
    segment: int = 0          #: the finger link it hangs from (index into Finger.segments; 0: the first)


@dataclass(frozen=True, eq=False)
class FingerJoint:
    """A joint further down a multi-link finger (the PR2's finger tip), in its parent joint's frame."""

    joint: str                #: joint name (a mimic of the gripper joint)
    T_parent_joint: np.ndarray  #: (4, 4) the joint frame at 0, in the previous finger joint's frame
    axis: np.ndarray          #: (3,) unit axis in the joint frame
    prismatic: bool           #: slides (m) instead of turning (rad)
    multiplier: float         #: joint value per unit gripper value
    offset: float             #: rad or m


@dataclass(frozen=True, eq=False)
class Finger:
    """A finger: a link moving with its joint (turning, or sliding for ``prismatic``), the joint
    value ``multiplier * g + offset`` for the gripper value ``g``; ``segments[k]`` are the
    further joints down to the finger's link ``k`` (``()`` for the first link: palm -> finger
    -> finger tip has segments ``((), (tip_joint,))``)."""

    link: str                 #: the finger link
    joint: str                #: its joint (the gripper joint or a mimic of it)
    T_tool_joint: np.ndarray  #: (4, 4) the joint frame at 0, in the tool frame
    axis: np.ndarray          #: (3,) unit axis in the joint frame
    multiplier: float         #: joint value per unit gripper value
    offset: float             #: rad or m
    prismatic: bool = False   #: the Panda's fingers slide
    segments: tuple = ((),)   #: per finger link, the FingerJoint chain below the first joint


class Gripper:
    """A one-DoF gripper extracted from a robot's URDF + SRDF (see the module docstring)."""

    def __init__(self, name: str, manipulator: str, tool_frame: str, joint: str, lower: float, upper: float,
                 open_value: float, fingers: tuple, shapes: tuple, close_toward: str = "lower",
                 approach_axis=APPROACH_AXIS_TOOL):
        self.name = name                  #: end effector name (SRDF)
        self.manipulator = manipulator    #: the arm group it is attached to
        self.tool_frame = tool_frame      #: the frame grasp poses are given in
        self.joint = joint                #: the gripper's actuated joint
        self.lower = float(lower)         #: rad
        self.upper = float(upper)         #: rad
        self.open_value = float(open_value)  #: rad, the preshape by default (SRDF "open" state)
        self.fingers = tuple(fingers)
        self.shapes = tuple(shapes)
        if close_toward not in ("lower", "upper"):
            raise InvalidInput(f"close_toward must be one of ['lower', 'upper'], got {close_toward!r}")
        self.close_toward = close_toward
        self.closed_value = self.lower if close_toward == "lower" else self.upper  #: rad, fully closed
        self.close_sign = -1.0 if close_toward == "lower" else 1.0
        self.approach_axis = np.asarray(approach_axis, dtype=float) / np.linalg.norm(approach_axis)

    def __repr__(self) -> str:
        return (f"Gripper({self.name!r}, joint {self.joint!r} [{self.lower:.3f}, {self.upper:.3f}] rad, "
                f"open {self.open_value:.3f}, {len(self.fingers)} fingers, {len(self.shapes)} shapes, tool {self.tool_frame!r})")

    @property
    def link_names(self) -> tuple:
        return tuple(dict.fromkeys(s.link for s in self.shapes))

    @classmethod
    def from_robot(cls, robot, name: str | None = None, close_toward: str = "lower") -> "Gripper":
        """The gripper of an SRDF ``end_effector`` called ``name`` (or of the manipulator called
        ``name``; default: the first end effector)."""
        ees = robot.end_effectors
        if not ees:
            raise RobotModelError("the SRDF has no end_effector: no gripper to build")
        if name is None:
            ee = ees[0]
        else:
            ee = next((e for e in ees if e.name == name or e.parent_group == name), None)
            if ee is None:
                raise InvalidInput(f"gripper must be one of the SRDF end effectors {[e.name for e in ees]} "
                                   f"(or their arms {[e.parent_group for e in ees]}), got {name!r}")
        arm = robot.manipulator(ee.parent_group)
        model = robot.model
        joints = robot.group_joint_names(ee.group)
        if len(joints) != 1:
            raise RobotModelError(f"gripper {ee.name!r}: group {ee.group!r} must have exactly one actuated joint, got {list(joints)}")
        joint = joints[0]
        jid = model.getJointId(joint)
        tool_fid = model.getFrameId(arm.tool_frame)
        tool_frame = model.frames[tool_fid]
        T_parent_tool = tool_frame.placement.homogeneous
        T_tool_parent = np.linalg.inv(T_parent_tool)
        parent_joint = tool_frame.parentJoint
        urdf = robot.urdf_joints
        # the actuated joint and the mimics that follow it (same configuration index)
        moving = [model.names[k] for k in range(1, model.njoints)
                  if model.joints[k].idx_q == model.joints[jid].idx_q
                  and (k == jid or model.joints[k].shortname() == "JointModelMimic")]
        links = list(robot.srdf.groups[ee.group]["links"])
        if ee.parent_link not in links:
            links.insert(0, ee.parent_link)
        gm = robot.collision_model
        # the palm: the links the fingers hang from (the Panda's hand is in no SRDF group)
        for jname in moving:
            parent = urdf.get(jname, {}).get("parent")
            if parent and parent not in links and urdf.get(jname, {}).get("mimic") is None:
                links.append(parent)
        fingers, where = _fingers(model, urdf, ee.name, joint, moving, parent_joint, T_tool_parent, gm)
        shapes = []
        for g in gm.geometryObjects:
            link = model.frames[g.parentFrame].name
            if link not in links and g.parentJoint not in where:
                continue
            geom = g.geometry
            kind = "box" if type(geom).__name__ == "Box" else "other"
            half = np.array(geom.halfSide, dtype=float) if kind == "box" else np.zeros(3)
            if g.parentJoint == parent_joint:
                shapes.append(GripperShape(g.name, link, kind, half, geom, T_tool_parent @ g.placement.homogeneous, -1, 0.0))
                continue
            if g.parentJoint not in where:
                raise RobotModelError(f"gripper {ee.name!r}: link {link!r} moves with joint {model.names[g.parentJoint]!r}, "
                                      f"which is neither static nor a finger joint")
            fi, seg = where[g.parentJoint]
            T = g.placement.homogeneous
            reach = _segment_speed(fingers[fi], seg, geom, kind, half, T)
            shapes.append(GripperShape(g.name, link, kind, half, geom, T, fi, reach, seg))
        used = sorted({sh.finger for sh in shapes if sh.finger >= 0})   # fingers with geometry only
        remap = {old: new for new, old in enumerate(used)}
        fingers = [fingers[i] for i in used]
        shapes = [sh if sh.finger < 0 else GripperShape(sh.name, sh.link, sh.kind, sh.half_extents, sh.shape,
                                                        sh.T_frame_shape, remap[sh.finger], sh.reach, sh.segment)
                  for sh in shapes]
        if not fingers or not any(s.finger >= 0 for s in shapes):
            raise RobotModelError(f"gripper {ee.name!r}: no finger link with collision geometry")
        idx = robot.active_joint_names.index(joint)
        lower, upper = float(robot.lower[idx]), float(robot.upper[idx])
        state = robot.srdf.group_states.get((ee.group, "open"), {})
        open_value = float(state.get(joint, upper if close_toward == "lower" else lower))
        g = cls(ee.name, ee.parent_group, arm.tool_frame, joint, lower, upper, open_value,
                tuple(fingers), tuple(shapes), close_toward=close_toward)
        g.approach_axis = _approach_axis(g)
        return g

    # -- kinematics ------------------------------------------------------------------------
    def finger_angles(self, values) -> np.ndarray:
        """Joint angles ``(..., F)`` of the fingers for per-finger gripper values ``(..., F)``."""
        v = np.asarray(values, dtype=float)
        m = np.array([f.multiplier for f in self.fingers])
        o = np.array([f.offset for f in self.fingers])
        return m * v + o

    def finger_transform(self, finger: int, value: float, segment: int = 0) -> np.ndarray:
        """``T_tool_link (4, 4)`` of finger ``finger``'s link ``segment`` at gripper value ``value``
        (rad, or m for sliding fingers)."""
        f = self.fingers[finger]
        T = f.T_tool_joint @ _joint_motion(f.axis, f.prismatic, f.multiplier * value + f.offset)
        for j in f.segments[segment]:
            T = T @ j.T_parent_joint @ _joint_motion(j.axis, j.prismatic, j.multiplier * value + j.offset)
        return T

    def shape_poses(self, finger_values) -> np.ndarray:
        """``Ts_tool_shape (S, 4, 4)`` for per-finger gripper values ``(F,)`` (rad)."""
        fv = check_array("finger_values", finger_values, (len(self.fingers),))
        return np.array([s.T_frame_shape if s.finger < 0 else self.finger_transform(s.finger, fv[s.finger], s.segment)
                         @ s.T_frame_shape for s in self.shapes])

    def geometry_hash(self) -> str:
        """Hash of what a grasp database depends on: shapes, finger kinematics, limits, preshape."""
        h = hashlib.sha256()
        for s in self.shapes:
            h.update(s.name.encode() + s.kind.encode())
            h.update(np.round(np.concatenate([s.half_extents, s.T_frame_shape.ravel()]), 9).tobytes())
        for f in self.fingers:
            h.update(np.round(np.concatenate([f.T_tool_joint.ravel(), f.axis, [f.multiplier, f.offset]]), 9).tobytes())
            if f.prismatic or f.segments != ((),):   # (revolute one-link fingers hash as before)
                h.update(b"P" if f.prismatic else b"R")
                for seg in f.segments:
                    for j in seg:
                        h.update(np.round(np.concatenate([j.T_parent_joint.ravel(), j.axis,
                                                          [j.multiplier, j.offset, j.prismatic]]), 9).tobytes())
        for sh in self.shapes:
            if sh.segment:
                h.update(f"{sh.name}:{sh.segment}".encode())
        h.update(np.round([self.lower, self.upper, self.open_value, self.close_sign], 9).tobytes())
        h.update(np.round(self.approach_axis, 9).tobytes())
        return h.hexdigest()[:16]

    def summary(self) -> dict:
        """JSON-able description, complete enough for :meth:`from_summary` (box shapes)."""
        return {
            "name": self.name, "manipulator": self.manipulator, "tool_frame": self.tool_frame, "joint": self.joint,
            "limits_rad": [self.lower, self.upper], "open_rad": self.open_value, "closes_toward": self.close_toward,
            "approach_axis_tool": self.approach_axis.tolist(),
            "fingers": [{"link": f.link, "joint": f.joint, "multiplier": f.multiplier, "offset": f.offset,
                         "axis": f.axis.tolist(), "T_tool_joint": f.T_tool_joint.tolist(), "prismatic": f.prismatic,
                         "segments": [[{"joint": j.joint, "T_parent_joint": j.T_parent_joint.tolist(),
                                        "axis": j.axis.tolist(), "prismatic": j.prismatic, "multiplier": j.multiplier,
                                        "offset": j.offset} for j in seg] for seg in f.segments]}
                        for f in self.fingers],
            "shapes": [{"name": s.name, "link": s.link, "kind": s.kind, "size_m": (2 * s.half_extents).tolist(),
                        "finger": s.finger, "reach_m": s.reach, "T_frame_shape": s.T_frame_shape.tolist(),
                        "segment": s.segment}
                       for s in self.shapes],
            "geometry_hash": self.geometry_hash(),
        }

    @classmethod
    def from_summary(cls, summary: dict) -> "Gripper":
        """A gripper from :meth:`summary` (e.g. a grasp store's ``gripper`` attribute), without
        the robot model. Only box shapes are supported."""
        import coal

        try:
            fingers = tuple(Finger(f["link"], f["joint"], np.array(f["T_tool_joint"], dtype=float),
                                   np.array(f["axis"], dtype=float), float(f["multiplier"]), float(f["offset"]),
                                   bool(f.get("prismatic", False)),
                                   tuple(tuple(FingerJoint(j["joint"], np.array(j["T_parent_joint"], dtype=float),
                                                           np.array(j["axis"], dtype=float), bool(j["prismatic"]),
                                                           float(j["multiplier"]), float(j["offset"])) for j in seg)
                                         for seg in f.get("segments", [[]])))
                            for f in summary["fingers"])
            shapes = []
            for s in summary["shapes"]:
                if s["kind"] != "box":
                    raise InvalidInput(f"gripper summary: shape {s['name']!r} of kind {s['kind']!r} cannot be rebuilt (boxes only)")
                half = np.array(s["size_m"], dtype=float) / 2
                shapes.append(GripperShape(s["name"], s["link"], "box", half, coal.Box(*(2 * half)),
                                           np.array(s["T_frame_shape"], dtype=float), int(s["finger"]), float(s["reach_m"]),
                                           int(s.get("segment", 0))))
            lower, upper = summary["limits_rad"]
            return cls(summary["name"], summary["manipulator"], summary["tool_frame"], summary["joint"], lower, upper,
                       summary["open_rad"], fingers, tuple(shapes), close_toward=summary["closes_toward"],
                       approach_axis=summary["approach_axis_tool"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"summary is not a Gripper.summary() dict: {exc!r}") from None


_BOX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_BOX_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                       if np.sum(_BOX_SIGNS[i] != _BOX_SIGNS[j]) == 1])  # (12, 2)


def _fingers(model, urdf: dict, name: str, joint: str, moving: list, parent_joint: int, T_tool_parent, gm):
    """The fingers (one per moving joint that leaves the palm) and, per moving joint id,
    ``(finger index, segment index)``. Every joint between the palm and a finger link must be
    the gripper joint or one of its mimics: the closing is in that joint space."""
    def value_map(jname):
        info = urdf.get(jname)
        if info is None or info["type"] not in ("revolute", "continuous", "prismatic"):
            raise RobotModelError(f"gripper {name!r}: finger joint {jname!r} must be revolute or prismatic")
        if jname == joint:
            return info, 1.0, 0.0
        mimic = info.get("mimic")
        if mimic is None or mimic[0] != joint:
            raise RobotModelError(f"gripper {name!r}: joint {jname!r} must mimic {joint!r}")
        return info, mimic[1], mimic[2]

    ids = {model.getJointId(j) for j in moving}
    fingers, where = [], {}
    for k in sorted(ids):
        chain, up = [k], model.parents[k]
        while up != parent_joint:
            if up == 0 or up not in ids:
                raise RobotModelError(
                    f"gripper {name!r}: finger joint {model.names[k]!r} must hang from the tool frame's link "
                    f"({model.names[parent_joint]!r}) through the gripper joint and its mimics only; "
                    f"{model.names[up]!r} is neither")
            chain.insert(0, up)
            up = model.parents[up]
        links = [model.frames[g.parentFrame].name for g in gm.geometryObjects if g.parentJoint == k]
        if len(chain) == 1:
            info, mult, off = value_map(model.names[k])
            fingers.append(Finger(links[0] if links else model.names[k], model.names[k],
                                  T_tool_parent @ model.jointPlacements[k].homogeneous,
                                  np.asarray(info["axis"], dtype=float), mult, off, info["type"] == "prismatic"))
            where[k] = (len(fingers) - 1, 0)
            continue
        fi, _ = where[chain[0]]
        tail = []
        for c in chain[1:]:
            info, mult, off = value_map(model.names[c])
            tail.append(FingerJoint(model.names[c], model.jointPlacements[c].homogeneous.copy(),
                                    np.asarray(info["axis"], dtype=float), info["type"] == "prismatic", mult, off))
        f = fingers[fi]
        fingers[fi] = Finger(f.link, f.joint, f.T_tool_joint, f.axis, f.multiplier, f.offset, f.prismatic,
                             f.segments + (tuple(tail),))
        where[k] = (fi, len(fingers[fi].segments) - 1)
    return fingers, where


def _joint_motion(axis, prismatic: bool, value: float) -> np.ndarray:
    """``(4, 4)``: a joint's motion by ``value`` (rad, or m if prismatic) about/along ``axis``."""
    M = np.eye(4)
    if prismatic:
        M[:3, 3] = value * np.asarray(axis)
    else:
        M[:3, :3] = axis_angle_rotations(np.asarray(axis), value)
    return M


def _segment_speed(finger, seg: int, geom, kind: str, half, T_link_shape) -> float:
    """A bound (m per unit gripper value) on the speed of a shape's points on finger link
    ``seg``: each joint of the chain adds ``|multiplier|`` times (1 if it slides, else the
    largest distance of the shape from it: exact about the last joint's axis, bounded through
    the later joints' offsets by the triangle inequality for the earlier ones)."""
    joints = [(finger.axis, finger.prismatic, finger.multiplier)] + [
        (j.axis, j.prismatic, j.multiplier) for j in finger.segments[seg]]
    offsets = [np.linalg.norm(j.T_parent_joint[:3, 3]) for j in finger.segments[seg]]
    speed = 0.0
    r_origin = _shape_reach(geom, kind, half, T_link_shape, np.zeros(3))   # from the last joint's origin
    for i in range(len(joints) - 1, -1, -1):
        axis, prismatic, mult = joints[i]
        if prismatic:
            speed += abs(mult)
        else:
            r = _shape_reach(geom, kind, half, T_link_shape, np.asarray(axis)) if i == len(joints) - 1 else r_origin
            speed += abs(mult) * r
        if i > 0:
            r_origin += offsets[i - 1]
    return float(speed)


def _approach_axis(gripper) -> np.ndarray:
    """The tool axis (+-x, +-y, +-z) nearest the direction from the palm's shapes to the fingers'
    (CoCoA's, the PR2's: +x; the Panda's TCP: +z); +x without palm shapes."""
    T = gripper.shape_poses(np.full(len(gripper.fingers), gripper.open_value))
    palm = [T[i][:3, 3] for i, sh in enumerate(gripper.shapes) if sh.finger < 0]
    fing = [T[i][:3, 3] for i, sh in enumerate(gripper.shapes) if sh.finger >= 0]
    if not palm or not fing:
        return APPROACH_AXIS_TOOL.copy()
    d = np.mean(fing, axis=0) - np.mean(palm, axis=0)
    if np.linalg.norm(d) < 1e-9:
        return APPROACH_AXIS_TOOL.copy()
    k = int(np.argmax(np.abs(d)))
    out = np.zeros(3)
    out[k] = np.sign(d[k])
    return out


def _shape_reach(geom, kind: str, half: np.ndarray, T_joint_shape: np.ndarray, axis: np.ndarray) -> float:
    """Largest distance (m) of a shape from the joint axis through the joint origin (from the
    origin itself for a zero ``axis``)."""
    if kind == "box":
        pts = (_BOX_SIGNS * half) @ T_joint_shape[:3, :3].T + T_joint_shape[:3, 3]
    else:
        geom.computeLocalAABB()
        lo, hi = np.array(geom.aabb_local.min_), np.array(geom.aabb_local.max_)
        pts = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        pts = pts @ T_joint_shape[:3, :3].T + T_joint_shape[:3, 3]
    radial = pts - np.outer(pts @ axis, axis)
    return float(np.max(np.linalg.norm(radial, axis=1)))


# ----------------------------------------------------------------------------------------
# the object as the simulator needs it
class ObjectGeometry:
    """An object mesh prepared for grasp simulation: coal BVH, triangle arrays and their boxes."""

    def __init__(self, mesh):
        import coal

        self.vertices = np.asarray(mesh.vertices, dtype=float)    #: (V, 3) m
        self.faces = np.asarray(mesh.faces, dtype=np.int64)       #: (F, 3)
        self.triangles = self.vertices[self.faces]                #: (F, 3, 3)
        self.normals = np.asarray(mesh.face_normals, dtype=float)  #: (F, 3) outward unit
        self.tri_lo = self.triangles.min(axis=1)                  #: (F, 3)
        self.tri_hi = self.triangles.max(axis=1)                  #: (F, 3)
        self.center = 0.5 * (self.vertices.min(0) + self.vertices.max(0))
        self.radius = float(np.max(np.linalg.norm(self.vertices - self.center, axis=1)))
        self.bvh = mesh_bvh(self.vertices, self.faces, "OBBRSS")   # distances too (the closing fingers' advancement)
        self.identity = coal.Transform3s()


@dataclass
class Contacts:
    """Contacts of a grasp, in the object frame."""

    points: np.ndarray   #: (C, 3) m
    normals: np.ndarray  #: (C, 3) unit, pointing into the object (the direction the gripper pushes)
    shapes: np.ndarray   #: (C,) int, index into Gripper.shapes

    @classmethod
    def empty(cls) -> "Contacts":
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=int))

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class GraspSimulation:
    """The outcome of one simulated grasp."""

    T_object_tool: np.ndarray     #: (4, 4) the tool frame at the closed grasp, in the object frame
    preshape: float               #: rad, gripper value the fingers started from
    finger_values: np.ndarray     #: (F,) rad, gripper value at which each finger stopped
    finger_touching: np.ndarray   #: (F,) bool: stopped on the object (False: reached the closed limit)
    travel: float                 #: m moved along the approach before the first contact
    contacts: Contacts            #: contacts after closing
    valid: bool                   #: False if the approach never touched or the fingers collide with each other
    reason: str = ""              #: why not valid
    iterations: int = 0           #: distance queries used


class GraspSimulator:
    """Simulates grasps of one object with one gripper (see the module docstring).

    ``tolerance`` (m): a shape closer than this is touching (approach and closing stop);
    ``contact_margin`` (m): object surface within this of a shape is in its contact patch;
    ``max_contacts_per_group``: extreme points kept per contact patch of one normal direction.
    """

    def __init__(self, gripper: Gripper, obj, tolerance: float = 1e-4, contact_margin: float = 2e-4,
                 max_contacts_per_group: int = 4, max_iterations: int = 400):
        import coal

        if not (tolerance > 0 and contact_margin >= tolerance):
            raise InvalidInput(f"tolerance must be > 0 and contact_margin >= tolerance, got {tolerance!r}, {contact_margin!r}")
        self.gripper = gripper
        mesh = getattr(obj, "mesh", obj)
        self.geometry = ObjectGeometry(mesh)
        self.tolerance = float(tolerance)
        self.contact_margin = float(contact_margin)
        self.max_contacts_per_group = check_int("max_contacts_per_group", max_contacts_per_group, low=1)
        self.max_iterations = check_int("max_iterations", max_iterations, low=1)
        self._dreq = coal.DistanceRequest()
        self._dres = coal.DistanceResult()
        self._finger_shapes = [[i for i, s in enumerate(gripper.shapes) if s.finger == f] for f in range(len(gripper.fingers))]
        # the gripper's extent about the tool point, to start the approach out of contact
        pts = []
        for fv in (gripper.lower, gripper.upper, gripper.open_value):
            for T, s in zip(gripper.shape_poses(np.full(len(gripper.fingers), fv)), gripper.shapes):
                half = s.half_extents if s.kind == "box" else np.full(3, 0.1)
                pts.append((_BOX_SIGNS * half) @ T[:3, :3].T + T[:3, 3])
        self._gripper_radius = float(np.max(np.linalg.norm(np.vstack(pts), axis=1)))
        boxes = [s.half_extents for s in gripper.shapes if s.kind == "box"]
        #: m, the most a step may go beyond the safe one: a quarter of the thinnest shape
        self.step_cap = 0.5 * float(np.min(boxes)) if boxes else 0.0
        #: per mesh shape, its surface samples ``(S, 3)`` in the shape frame (the contact patch's candidates)
        self.mesh_samples = {i: surface_samples(np.asarray(s.shape.vertices(), dtype=float), _bvh_faces(s.shape),
                                                MESH_PATCH_SPACING)
                             for i, s in enumerate(gripper.shapes) if s.kind != "box" and hasattr(s.shape, "tri_indices")}
        #: the fingers' shapes first: a store keeps the first ``max_contacts`` contacts of a grasp
        self._contact_order = sorted(range(len(gripper.shapes)), key=lambda i: gripper.shapes[i].finger < 0)
        self.queries = 0

    # -- geometry queries --------------------------------------------------------------------
    def shape_distance(self, index: int, T_object_shape: np.ndarray) -> float:
        """Signed distance (m, negative in penetration) between gripper shape ``index`` at
        ``T_object_shape (4, 4)`` and the object."""
        import coal

        self._dres.clear()
        self.queries += 1
        return float(coal.distance(self.gripper.shapes[index].shape, coal_transform(T_object_shape),
                                   self.geometry.bvh, self.geometry.identity, self._dreq, self._dres))

    # -- the three phases ---------------------------------------------------------------------
    def _first_contact(self, shape_dist, idx, s_max: float, check_start: bool = False) -> tuple[float, float, bool, int]:
        """First contact along a motion parameterised by ``s`` (m): no point of the moving shapes
        ``idx`` moves farther than ``s``, so the signed distance ``f(s) = min_i shape_dist(i, s)``
        changes by at most ``|ds|``.

        Conservative advancement (a step of ``f(s)`` cannot reach the object), sped up by a
        secant step on ``f`` (an extra of at most ``self.step_cap`` beyond the safe step, less
        than a quarter of any shape's thickness, so no thin feature can be jumped over) and a
        bisection when that overshoots. Each shape keeps its last distance as a Lipschitz lower
        bound and is queried only when it could be the nearest. ``check_start``: a contact at
        ``s = 0`` counts only if moving on pushes into the object (not a touch on the back).
        Returns ``(s, f(s), touching, queries)``.
        """
        tol, cap = self.tolerance, self.step_cap
        cache: dict = {}
        count = [0]

        def f(s):
            bounds = sorted((cache[i][1] - abs(s - cache[i][0]) if i in cache else -np.inf, i) for i in idx)
            best = np.inf
            for lb, i in bounds:
                if lb >= best:
                    break
                d = shape_dist(i, s)
                count[0] += 1
                cache[i] = (s, d)
                best = min(best, d)
            return best

        s, d = 0.0, f(0.0)
        if check_start and d < tol:
            if s_max <= 0:
                return 0.0, d, True, count[0]
            sp = min(tol, s_max)
            dp = f(sp)
            if dp <= d or dp < 0:  # moving on pushes into the object
                return 0.0, d, True, count[0]
            s, d = sp, dp          # a touch on the back: it comes free
        ps = pd = None
        while count[0] < self.max_iterations:
            if d < tol:
                return s, d, True, count[0]
            if s >= s_max:
                return s_max, d, False, count[0]
            guess = d
            if pd is not None and pd - d > 1e-15:
                guess = max(d, d * (s - ps) / (pd - d))  # secant estimate of the distance to contact
            s_new = min(s + min(guess, d + cap) - 0.5 * tol, s_max)
            d_new = f(s_new)
            if d_new >= 0:
                ps, pd, s, d = s, d, s_new, d_new
                continue
            # overshoot: the first contact lies in (s, s_new), where f changes sign once
            a, fa, b = s, d, s_new
            while count[0] < self.max_iterations and fa >= tol and b - a > 0.25 * tol:
                m = a + max(fa - 0.5 * tol, 0.5 * (b - a))
                if m >= b:
                    m = 0.5 * (a + b)
                fm = f(m)
                if fm >= 0:
                    a, fa = m, fm
                else:
                    b = m
            return a, fa, True, count[0]
        return s, d, d < tol, count[0]

    def approach(self, T_object_tool_start: np.ndarray, finger_values: np.ndarray) -> tuple[float | None, int]:
        """Travel (m) along the tool's approach axis from ``T_object_tool_start (4, 4)`` until the
        gripper (fingers at ``finger_values (F,)``) first touches the object; ``None`` if it never
        does. Returns ``(travel, distance queries)``."""
        T_tool_shapes = self.gripper.shape_poses(finger_values)
        T0 = T_object_tool_start
        d_obj = T0[:3, :3] @ self.gripper.approach_axis
        max_travel = 2 * (self._gripper_radius + self.geometry.radius) + np.linalg.norm(T0[:3, 3] - self.geometry.center)
        Ts0 = T0 @ T_tool_shapes

        def shape_dist(i, s):
            T = Ts0[i].copy()
            T[:3, 3] += s * d_obj
            return self.shape_distance(i, T)

        travel, _, touching, n = self._first_contact(shape_dist, range(len(self.gripper.shapes)), max_travel)
        return (travel if touching else None), n

    def close_finger(self, finger: int, T_object_tool: np.ndarray, start: float) -> tuple[float, bool, int]:
        """Close finger ``finger`` from gripper value ``start`` toward the closed limit until it
        touches the object. Returns ``(value, touching, queries)``."""
        g = self.gripper
        idx = self._finger_shapes[finger]
        reach = max(g.shapes[i].reach for i in idx)   # m per unit value, multipliers included
        span = g.close_sign * (g.closed_value - start)
        if reach <= 0 or span <= 0:
            return start, False, 0

        def shape_dist(i, s):  # s: arc length of the finger's farthest point
            Tf = T_object_tool @ g.finger_transform(finger, start + g.close_sign * s / reach, g.shapes[i].segment)
            return self.shape_distance(i, Tf @ g.shapes[i].T_frame_shape)

        s, _, touching, n = self._first_contact(shape_dist, idx, reach * span, check_start=True)
        value = g.closed_value if (not touching and s >= reach * span) else start + g.close_sign * s / reach
        return value, touching, n

    def contacts(self, T_object_tool: np.ndarray, finger_values: np.ndarray, touching=None) -> Contacts:
        """Contacts of the gripper at ``T_object_tool (4, 4)`` with fingers at ``finger_values (F,)``;
        ``touching (F,)`` bool, if known, marks the fingers known to touch (their distance query is skipped)."""
        Ts = T_object_tool @ self.gripper.shape_poses(finger_values)
        pts, nrm, who = [], [], []
        for i in self._contact_order:
            s = self.gripper.shapes[i]
            known = touching is not None and s.finger >= 0 and bool(touching[s.finger]) and s.kind == "box"
            if not known and self.shape_distance(i, Ts[i]) > self.contact_margin:
                continue
            if s.kind == "box":
                p, n = box_contact_patch(s.half_extents, Ts[i], self.geometry, self.contact_margin)
            else:  # coal's witness point on the object; its normal points from the shape to the object
                p = np.array([self._dres.getNearestPoint2()], dtype=float)
                n = np.array([self._dres.normal], dtype=float)
                if not (np.all(np.isfinite(n)) and abs(np.linalg.norm(n) - 1.0) < 1e-3):
                    # coal gives no normal in some mesh-mesh touches: the object's face at the point
                    k = int(np.argmin(np.linalg.norm(self.geometry.triangles.mean(axis=1) - p[0], axis=1)))
                    n = -self.geometry.normals[k][None, :]
                if i in self.mesh_samples:   # a mesh pad touches along a patch, not at one point
                    pp, nn = mesh_contact_patch(self.mesh_samples[i], Ts[i], self.geometry, self.contact_margin)
                    p, n = np.vstack([p, pp]), np.vstack([n, nn])
            if len(p):
                # a mesh patch keeps its extreme points whatever their normals (a curved patch
                # would give a group per 20 degrees), a box patch those of each normal direction
                p, n = reduce_contacts(p, n, self.max_contacts_per_group, np.pi if i in self.mesh_samples else np.radians(20.0))
                pts.append(p)
                nrm.append(n)
                who.append(np.full(len(p), i))
        if not pts:
            return Contacts.empty()
        return Contacts(np.vstack(pts), np.vstack(nrm), np.concatenate(who))

    def fingers_collide(self, T_object_tool: np.ndarray, finger_values: np.ndarray) -> bool:
        """Whether shapes of different fingers overlap (fingers crossed without an object between)."""
        import coal

        Ts = self.gripper.shape_poses(finger_values)
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        for a in range(len(self.gripper.shapes)):
            for b in range(a + 1, len(self.gripper.shapes)):
                sa, sb = self.gripper.shapes[a], self.gripper.shapes[b]
                if sa.finger < 0 or sb.finger < 0 or sa.finger == sb.finger:
                    continue
                res.clear()
                if coal.collide(sa.shape, coal_transform(Ts[a]), sb.shape, coal_transform(Ts[b]), req, res):
                    return True
        return False

    # -- a whole grasp ------------------------------------------------------------------------
    def start_pose(self, point, direction, roll: float) -> np.ndarray:
        """``T_object_tool (4, 4)`` far back along ``direction`` from ``point``, out of contact."""
        R = approach_rotation(direction, roll, self.gripper.approach_axis)
        d = R @ self.gripper.approach_axis
        back = self._gripper_radius + self.geometry.radius + np.linalg.norm(np.asarray(point) - self.geometry.center) + 0.01
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.asarray(point, dtype=float) - back * d
        return T

    def simulate(self, point, direction, roll: float, standoff: float, preshape: float,
                 perturbation: np.ndarray | None = None) -> GraspSimulation:
        """Simulate the grasp approaching ``point (3,)`` along ``direction (3,)`` (object frame)
        with ``roll`` (rad), ``standoff`` (m) and the fingers open at ``preshape`` (rad).
        ``perturbation (4, 4)``, if given, moves the approach (rotation about ``point``, then
        translation) before the simulation: a pose error of the executed grasp."""
        point = np.asarray(point, dtype=float)
        T_start = self.start_pose(point, direction, roll)
        if perturbation is not None:
            P = check_transforms("perturbation", perturbation)
            T_point = np.eye(4)
            T_point[:3, 3] = point
            T_start = T_point @ P @ np.linalg.inv(T_point) @ T_start
        return self.simulate_from(T_start, standoff, preshape)

    def simulate_from(self, T_object_tool_start: np.ndarray, standoff: float, preshape: float) -> GraspSimulation:
        """Simulate a grasp that approaches along the tool axis from ``T_object_tool_start (4, 4)``."""
        g = self.gripper
        F = len(g.fingers)
        lo, hi = min(g.lower, g.upper), max(g.lower, g.upper)
        if not (lo <= preshape <= hi):
            raise InvalidInput(f"preshape must lie in the gripper's limits [{lo:g}, {hi:g}] rad, got {preshape!r}")
        if not (np.isfinite(standoff) and standoff >= 0):
            raise InvalidInput(f"standoff must be a finite distance >= 0 m, got {standoff!r}")
        q0 = self.queries
        open_values = np.full(F, float(preshape))
        travel, _ = self.approach(T_object_tool_start, open_values)
        if travel is None:
            return GraspSimulation(T_object_tool_start, preshape, open_values, np.zeros(F, bool), np.inf,
                                   Contacts.empty(), False, "approach never touches the object", self.queries - q0)
        d_obj = T_object_tool_start[:3, :3] @ g.approach_axis
        T = T_object_tool_start.copy()
        T[:3, 3] += (travel - standoff) * d_obj
        values = np.empty(F)
        touching = np.zeros(F, bool)
        for f in range(F):
            values[f], touching[f], _ = self.close_finger(f, T, float(preshape))
        if self.fingers_collide(T, values):
            return GraspSimulation(T, preshape, values, touching, travel, Contacts.empty(), False,
                                   "the fingers close onto each other", self.queries - q0)
        contacts = self.contacts(T, values, touching)
        return GraspSimulation(T, preshape, values, touching, travel, contacts, True, "", self.queries - q0)


# ----------------------------------------------------------------------------------------
# contact patches
def box_contact_patch(half_extents, T_object_box, geometry: ObjectGeometry, margin: float,
                      snap_angle: float = np.radians(25.0)) -> tuple[np.ndarray, np.ndarray]:
    """The contact patch between a box (``half_extents (3,)`` at ``T_object_box (4, 4)``) and an
    object: the vertices of the object's surface clipped to the box grown by ``margin``.

    Returns ``points (K, 3)`` and inward unit ``normals (K, 3)`` in the object frame: where the
    object's surface runs along a box face (normals within ``snap_angle`` rad) the object's
    normal if that surface is flat, the face's if it is curved; a box face on an object edge or
    vertex pushes along the face normal, a box edge or corner on an object face along the
    object's normal.
    """
    half = np.asarray(half_extents, dtype=float)
    He = half + margin
    R, t = T_object_box[:3, :3], T_object_box[:3, 3]
    cand, P = _triangles_near_box(He, R, t, geometry)
    if len(cand) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    slack = 1e-12 + 1e-9 * float(np.max(He))
    parts = (_vertices_in_box(P, He, slack), _edges_through_box_faces(P, He, slack), _box_edges_through_triangles(P, He))
    Q = np.vstack([q for q, _ in parts])
    ti = np.concatenate([i for _, i in parts])
    if len(Q) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    Q, normals = _patch_normals(Q, -geometry.normals[cand[ti]], R, half, margin, snap_angle)
    return Q @ R.T + t, normals


def _triangles_near_box(He: np.ndarray, R: np.ndarray, t: np.ndarray, geometry: ObjectGeometry):
    """The object triangles whose bounds meet the box of half extents ``He (3,)`` at ``(R, t)``:
    their indices ``(K,)`` and their corners in the box frame ``(K, 3, 3)``."""
    corners = (_BOX_SIGNS * He) @ R.T + t
    lo, hi = corners.min(0), corners.max(0)
    cand = np.nonzero(np.all(geometry.tri_hi >= lo, axis=1) & np.all(geometry.tri_lo <= hi, axis=1))[0]
    if len(cand) == 0:
        return cand, np.zeros((0, 3, 3))
    P = (geometry.triangles[cand] - t) @ R  # (K, 3, 3) in the box frame
    keep = np.all(P.max(axis=1) >= -He, axis=1) & np.all(P.min(axis=1) <= He, axis=1)
    return cand[keep], P[keep]


def _vertices_in_box(P: np.ndarray, He: np.ndarray, slack: float):
    """Triangle corners ``P (K, 3, 3)`` inside the box ``|x| <= He``: points ``(M, 3)`` and
    their triangles ``(M,)``."""
    V = P.reshape(-1, 3)
    inside = np.all(np.abs(V) <= He + slack, axis=1)
    return V[inside], np.repeat(np.arange(len(P)), 3)[inside]


def _edges_through_box_faces(P: np.ndarray, He: np.ndarray, slack: float):
    """Where the triangle edges of ``P (K, 3, 3)`` cross the box's six faces: points ``(M, 3)``
    and their triangles ``(M,)``. Edges ``(K, 3, 1, 3)`` against planes ``(6,)``."""
    Dfull = np.roll(P, -1, axis=1) - P
    A, D = P[:, :, None, :], Dfull[:, :, None, :]
    axes = np.array([0, 0, 1, 1, 2, 2])
    levels = np.array([-He[0], He[0], -He[1], He[1], -He[2], He[2]])
    Ak, Dk = P[:, :, axes], Dfull[:, :, axes]  # (K, 3, 6): the coordinate each plane cuts
    nz = np.abs(Dk) > 1e-15
    tt = (levels - Ak) / np.where(nz, Dk, 1.0)
    ok = nz & (tt >= 0) & (tt <= 1)
    Qb = A + tt[..., None] * D  # (K, 3, 6, 3)
    inside_b = np.abs(Qb) <= He + slack
    inside_b[..., np.arange(6), axes] = True  # the plane's own coordinate is on the face
    ok &= inside_b.all(axis=-1)
    ti, _, _ = np.nonzero(ok)
    return Qb[ok], ti


def _box_edges_through_triangles(P: np.ndarray, He: np.ndarray):
    """Where the box's twelve edges pierce the triangles ``P (K, 3, 3)`` (Moller-Trumbore on
    segments): points ``(M, 3)`` and their triangles ``(M,)``."""
    C = _BOX_SIGNS * He
    E0, E1 = C[_BOX_EDGES[:, 0]], C[_BOX_EDGES[:, 1]]  # (12, 3)
    dvec = (E1 - E0)[:, None, :]
    v0, e1, e2 = P[None, :, 0], (P[:, 1] - P[:, 0])[None], (P[:, 2] - P[:, 0])[None]
    pvec = cross(dvec, e2)
    det = np.sum(e1 * pvec, axis=-1)
    okd = np.abs(det) > 1e-18
    inv = np.where(okd, 1.0 / np.where(okd, det, 1.0), 0.0)
    tvec = E0[:, None, :] - v0
    u = np.sum(tvec * pvec, axis=-1) * inv
    qvec = cross(tvec, e1)
    v = np.sum(dvec * qvec, axis=-1) * inv
    tt = np.sum(e2 * qvec, axis=-1) * inv
    hit = okd & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt >= 0) & (tt <= 1)
    ei, ti = np.nonzero(hit)
    return E0[ei] + tt[ei, ti][:, None] * (E1 - E0)[ei], ti


def _patch_normals(Q: np.ndarray, tri_normal: np.ndarray, R: np.ndarray, half: np.ndarray, margin: float,
                   snap_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The patch points ``Q (M, 3)`` (box frame) that are contacts, and their inward normals
    (object frame), from the normals into the object of their triangles ``tri_normal (M, 3)``."""
    near = np.abs(Q) >= half - margin  # (M, 3): within the margin of a face plane
    signs = np.where(Q >= 0, 1.0, -1.0)
    n_near = near.sum(axis=1)
    align = np.where(near, (tri_normal @ R) * signs, -np.inf)  # cos(triangle normal, near face's outward normal)
    face_axis = np.argmax(align, axis=1)
    rows = np.arange(len(Q))
    best = align[rows, face_axis]
    face_normal = R[:, face_axis].T * signs[rows, face_axis][:, None]  # outward from the box = into the object
    one = n_near == 1
    within = best >= np.cos(snap_angle)               # the object surface lies along a box face here
    # Along a face: a flat object surface (its triangles agree) pushes along its own normal (a
    # face on a face, or a box edge on a slightly tilted face); a curved one (a cylinder on a
    # finger) along the box face's normal. Across: a box face on an object edge or vertex pushes
    # along the face normal; a box edge or corner on an object face along the object's normal;
    # an object triangle that does not face the box (a side face meeting the contact at its edge)
    # is no contact.
    flat = False
    if within.any():
        tn = tri_normal[within]
        flat = bool(np.min(tn @ (tn.mean(axis=0) / np.linalg.norm(tn.mean(axis=0)))) > np.cos(np.radians(1.0)))
    along = face_normal if not flat else tri_normal
    normals = np.where(within[:, None], along, np.where(one[:, None], face_normal, tri_normal))
    keep = (n_near == 0) | within | one | (best > 0.5)
    return Q[keep], normals[keep]


def _bvh_faces(bvh) -> np.ndarray:
    """The triangles ``(T, 3)`` of a coal BVH model."""
    return np.array([[t[0], t[1], t[2]] for t in (bvh.tri_indices(k) for k in range(bvh.num_tris))],
                    dtype=np.int64).reshape(-1, 3)


def surface_samples(vertices, faces, spacing: float, *, with_faces: bool = False):
    """Points ``(S, 3)`` on a triangle mesh's surface at most about ``spacing`` m apart: each
    triangle's barycentric grid, its corners and edges included (deterministic); with
    ``with_faces`` also the triangle ``(S,)`` each point lies on (points shared by triangles repeat)."""
    V, F = np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64)
    out, tri = [], []
    for k, (a, b, c) in enumerate(V[F]):
        n = max(1, int(np.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b)) / spacing)))
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n
        out.append(a + u[:, None] * (b - a) + v[:, None] * (c - a))
        tri.append(np.full(len(u), k))
    P = np.vstack(out) if out else np.zeros((0, 3))
    if with_faces:
        return P, (np.concatenate(tri) if tri else np.zeros(0, dtype=np.int64))
    return np.unique(np.round(P, 9), axis=0)


def _surface_index(geometry: ObjectGeometry, spacing: float):
    """The object's surface samples in a k-d tree with their triangles (built once per object)."""
    from scipy.spatial import cKDTree

    cache = geometry.__dict__.setdefault("_surface_index", {})
    if spacing not in cache:
        P, tri = surface_samples(geometry.vertices, geometry.faces, spacing, with_faces=True)
        cache[spacing] = (cKDTree(P), tri)
    return cache[spacing]


def mesh_contact_patch(samples, T_object_shape, geometry: ObjectGeometry, margin: float,
                       spacing: float = MESH_PATCH_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """The contact patch of a mesh shape: its surface ``samples (S, 3)`` (shape frame) at
    ``T_object_shape (4, 4)`` that lie within ``margin`` of the object's surface, as their
    nearest object points ``(K, 3)`` with the inward unit normals ``(K, 3)`` of those faces
    (object frame). The candidates come from a k-d tree of the object's surface sampled every
    ``spacing`` m: a point within ``margin`` of a triangle is within ``margin + spacing`` of one
    of its samples; then the exact distance to those samples' triangles."""
    from trimesh.triangles import closest_point

    P = np.asarray(samples, dtype=float) @ T_object_shape[:3, :3].T + T_object_shape[:3, 3]
    lo, hi = geometry.vertices.min(0) - margin, geometry.vertices.max(0) + margin
    P = P[np.all((P >= lo) & (P <= hi), axis=1)]
    empty = np.zeros((0, 3)), np.zeros((0, 3))
    if len(P) == 0:
        return empty
    tree, tri_of = _surface_index(geometry, spacing)
    d, _ = tree.query(P, distance_upper_bound=margin + spacing)
    P = P[np.isfinite(d)]
    if len(P) == 0:
        return empty
    # (point, triangle) pairs: each candidate point with the triangles of its samples in reach
    from itertools import chain

    balls = tree.query_ball_point(P, margin + spacing)
    counts = np.fromiter(map(len, balls), np.int64, len(balls))
    near = tri_of[np.fromiter(chain.from_iterable(balls), np.int64, int(counts.sum()))]
    key = np.unique(np.repeat(np.arange(len(P), dtype=np.int64), counts) * len(geometry.faces) + near)
    pairs = np.c_[key // len(geometry.faces), key % len(geometry.faces)]
    pts = closest_point(geometry.triangles[pairs[:, 1]], P[pairs[:, 0]])
    dist = np.linalg.norm(pts - P[pairs[:, 0]], axis=1)
    order = np.lexsort((dist, pairs[:, 0]))                  # by point, nearest first
    first = order[np.r_[True, pairs[order[1:], 0] != pairs[order[:-1], 0]]]
    best_d, best_p, best_t = dist[first], pts[first], pairs[first, 1]
    keep = best_d <= margin
    return best_p[keep], -geometry.normals[best_t[keep]]


def reduce_contacts(points, normals, max_per_group: int = 4, angle: float = np.radians(20.0)) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a contact patch ``points, normals (K, 3)`` to its extreme points: points are
    grouped by normal direction (within ``angle``), and each group keeps at most
    ``max_per_group`` points by farthest-point selection (the patch's corners first)."""
    if len(points) == 0:
        return points, normals
    P, N = np.asarray(points, dtype=float), np.asarray(normals, dtype=float)
    cos_a = np.cos(angle)
    free = np.ones(len(P), bool)
    keep = []
    while free.any():
        i = int(np.flatnonzero(free)[0])
        members = np.flatnonzero(free & (N @ N[i] >= cos_a))
        free[members] = False
        G = P[members]
        chosen = [int(np.argmax(np.linalg.norm(G - G.mean(0), axis=1)))]
        dmin = np.linalg.norm(G - G[chosen[0]], axis=1)
        while len(chosen) < max_per_group:
            j = int(np.argmax(dmin))
            if dmin[j] <= 1e-9:
                break
            chosen.append(j)
            dmin = np.minimum(dmin, np.linalg.norm(G - G[j], axis=1))
        keep.extend(members[chosen].tolist())
    keep = np.array(sorted(keep))
    return P[keep], N[keep]


__all__ = ["Gripper", "GripperShape", "Finger", "GraspSimulator", "GraspSimulation", "Contacts", "ObjectGeometry",
           "approach_rotation", "rotation_between", "box_contact_patch", "reduce_contacts", "APPROACH_AXIS_TOOL",
           "MESH_PATCH_SPACING", "surface_samples", "mesh_contact_patch"]

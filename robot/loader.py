"""Load a URDF + SRDF into a :class:`RobotModel`: pinocchio kinematics, coal collision
geometry with the SRDF's disabled pairs removed, groups and named manipulators.

Nothing here is specific to CoCoA: any URDF whose SRDF has groups (a ``chain`` or
``joint`` list) and ``end_effector`` entries works.
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.robot.model_checks import check_srdf, check_urdf
from cocoa_db.validate import check_array

if TYPE_CHECKING:  # pragma: no cover
    import pinocchio

ROBOT_DIR = Path(__file__).resolve().parent
DEFAULT_URDF = ROBOT_DIR / "cocoa.urdf"
DEFAULT_SRDF = ROBOT_DIR / "cocoa.srdf"


@dataclass(frozen=True)
class EndEffector:
    """An SRDF ``end_effector``: a gripper group attached to an arm group.

    As read, ``parent_group`` may be ``None`` (MoveIt allows it; the parent link decides) and
    ``group`` may be the arm itself (the stock Panda's); :attr:`RobotModel.end_effectors` holds
    them resolved: the arm that carries the parent link, and the gripper group below it.
    """

    name: str
    parent_link: str
    group: str
    parent_group: str | None = None


@dataclass(frozen=True)
class Srdf:
    """What cocoa-db reads of an SRDF (docs/robots.md lists it element by element)."""

    groups: dict          #: group name -> {"joints", "chains": [(base, tip)], "links", "subgroups"}
    end_effectors: tuple  #: EndEffector entries as written
    group_states: dict    #: (group, state) -> {joint name: value}
    disabled_pairs: tuple  #: (link_a, link_b, reason)
    virtual_joints: tuple = ()  #: (name, type, parent_frame, child_link); planar/floating: a mobile base
    passive_joints: tuple = ()  #: joint names marked passive


def parse_srdf(path: Path) -> Srdf:
    """Read an SRDF as MoveIt's setup assistant writes it; RobotModelError on bad XML or a
    group, end effector or state that lacks a required attribute."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotModelError(f"srdf {str(path)!r} is not valid XML: {exc}") from None

    def need(elem, attr):
        v = elem.get(attr)
        if not v:
            raise RobotModelError(f"srdf {str(path)!r}: <{elem.tag}> lacks the attribute {attr!r}: "
                                  f"{ET.tostring(elem, encoding='unicode').strip()[:120]}")
        return v

    groups = {}
    for g in root.findall("group"):
        groups[need(g, "name")] = {
            "joints": [need(j, "name") for j in g.findall("joint")],
            "chains": [(need(c, "base_link"), need(c, "tip_link")) for c in g.findall("chain")],
            "links": [need(lk, "name") for lk in g.findall("link")],
            "subgroups": [need(sg, "name") for sg in g.findall("group")],
        }
    for name, g in groups.items():
        for sg in g["subgroups"]:
            if sg not in groups:
                raise RobotModelError(f"srdf {str(path)!r}: group {name!r} names the subgroup {sg!r}, "
                                      f"which is not a group; groups: {sorted(groups)}")
    ees = tuple(EndEffector(need(e, "name"), need(e, "parent_link"), need(e, "group"), e.get("parent_group") or None)
                for e in root.findall("end_effector"))
    states = {}
    for s in root.findall("group_state"):
        try:
            states[(need(s, "group"), need(s, "name"))] = {need(j, "name"): float(need(j, "value").split()[0])
                                                            for j in s.findall("joint")}
        except ValueError as exc:
            raise RobotModelError(f"srdf {str(path)!r}: group_state {s.get('name')!r}: {exc}") from None
    pairs = tuple((need(d, "link1"), need(d, "link2"), d.get("reason", "")) for d in root.findall("disable_collisions"))
    virtual = tuple((need(v, "name"), need(v, "type"), v.get("parent_frame", ""), v.get("child_link", ""))
                    for v in root.findall("virtual_joint"))
    passive = tuple(need(p, "name") for p in root.findall("passive_joint"))
    return Srdf(groups, ees, states, pairs, virtual, passive)


@dataclass(frozen=True)
class Chain:
    """A serial chain as numpy arrays, for vectorised FK and IK derivations.

    ``T_parent_joint[i]`` places joint ``i`` in the frame of joint ``i-1`` (joint 0 in the
    manipulator's base frame); ``axes[i]`` is the unit axis in joint ``i``'s own frame;
    ``T_last_tool`` places the tool frame in the last joint's frame.
    """

    T_parent_joint: np.ndarray  #: (n, 4, 4)
    axes: np.ndarray            #: (n, 3)
    prismatic: np.ndarray       #: (n,) bool
    T_last_tool: np.ndarray     #: (4, 4)

    @property
    def n(self) -> int:
        return len(self.axes)

    def joint_frames(self, qs: np.ndarray) -> np.ndarray:
        """Frames of every joint after its motion, ``(..., n, 4, 4)`` in the base frame,
        for configurations ``qs (..., n)``; the tool frame is ``frames[..., -1] @ T_last_tool``."""
        from cocoa_db.spatial import axis_angle_rotations

        qs = np.asarray(qs, dtype=float)
        batch = qs.shape[:-1]
        out = np.empty(batch + (self.n, 4, 4))
        T = np.broadcast_to(np.eye(4), batch + (4, 4))
        for i in range(self.n):
            T = T @ self.T_parent_joint[i]
            M = np.zeros(batch + (4, 4))
            M[..., 3, 3] = 1.0
            if self.prismatic[i]:
                M[..., :3, :3] = np.eye(3)
                M[..., :3, 3] = qs[..., i, None] * self.axes[i]
            else:
                M[..., :3, :3] = axis_angle_rotations(self.axes[i], qs[..., i])
            T = T @ M
            out[..., i, :, :] = T
        return out

    def fk(self, qs: np.ndarray) -> np.ndarray:
        """Tool poses ``(..., 4, 4)`` in the base frame for ``qs (..., n)``."""
        return self.joint_frames(qs)[..., -1, :, :] @ self.T_last_tool


class Manipulator:
    """An arm of a :class:`RobotModel`: a group with a chain from a base frame to a tool frame."""

    def __init__(self, robot: "RobotModel", name: str, joint_names: tuple, base_frame: str, tool_frame: str,
                 gripper: EndEffector | None):
        self.robot = robot
        self.name = name
        self.joint_names = joint_names
        self.base_frame = base_frame
        self.tool_frame = tool_frame
        self.gripper = gripper
        self.indices = np.array([robot.active_joint_names.index(j) for j in joint_names])  #: into the active vector
        self.lower = robot.lower[self.indices].copy()              #: (n,) rad or m
        self.upper = robot.upper[self.indices].copy()              #: (n,)
        self.velocity_limit = robot.velocity_limit[self.indices].copy()  #: (n,) rad/s or m/s
        self.chain = self._extract_chain()

    def __repr__(self) -> str:
        return f"Manipulator({self.name!r}, {len(self.joint_names)} joints, {self.base_frame} -> {self.tool_frame})"

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def gripper_joint_names(self) -> tuple:
        if self.gripper is None:
            return ()
        return tuple(j for j in self.robot.group_joint_names(self.gripper.group))

    def _extract_chain(self) -> Chain:
        import pinocchio as pin

        model = self.robot.model
        jids = [model.getJointId(j) for j in self.joint_names]
        base_fid = model.getFrameId(self.base_frame)
        tool_fid = model.getFrameId(self.tool_frame)
        base_frame = model.frames[base_fid]
        # each chain joint's parent must be the previous one (the base frame's joint for the first)
        expected_parent = base_frame.parentJoint
        T_list, axes, prism = [], [], []
        for name, jid in zip(self.joint_names, jids):
            if model.parents[jid] != expected_parent:
                raise RobotModelError(
                    f"manipulator {self.name!r}: joint {name!r} does not follow "
                    f"{model.names[expected_parent]!r} in the kinematic tree"
                )
            expected_parent = jid
        # placements relative to the previous joint (or the base frame)
        T_prev = base_frame.placement  # base frame in its parent joint
        for k, jid in enumerate(jids):
            placement = model.jointPlacements[jid]
            T_list.append((T_prev.inverse() * placement).homogeneous if k == 0 else placement.homogeneous)
            shortname = model.joints[jid].shortname()
            axis, is_prismatic = _joint_axis(model.joints[jid], shortname, name=self.joint_names[k])
            axes.append(axis)
            prism.append(is_prismatic)
        tool_frame = model.frames[tool_fid]
        if tool_frame.parentJoint != jids[-1]:
            raise RobotModelError(
                f"manipulator {self.name!r}: tool frame {self.tool_frame!r} is not attached to the last chain joint"
            )
        return Chain(np.array(T_list), np.array(axes), np.array(prism), tool_frame.placement.homogeneous.copy())

    def fk(self, qs) -> np.ndarray:
        """Tool poses ``Ts_base_tool (N, 4, 4)`` for joint values ``qs (N, n)`` (any leading dims)."""
        qs = check_array("qs", qs, (Ellipsis, self.dof))
        return self.chain.fk(qs)

    def check_limits(self, qs, tol: float = 1e-9) -> np.ndarray:
        """``(...)`` bool: each configuration ``qs (..., n)`` within joint limits."""
        qs = np.asarray(qs, dtype=float)
        return np.all((qs >= self.lower - tol) & (qs <= self.upper + tol), axis=-1)

    def anchor_points(self) -> np.ndarray:
        """Joint origins and the tool point at the zero configuration, ``(n + 1, 3)`` in the base frame."""
        frames = self.chain.joint_frames(np.zeros(self.dof))
        pts = list(frames[:, :3, 3]) + [(frames[-1] @ self.chain.T_last_tool)[:3, 3]]
        return np.array(pts)

    def shoulder_point(self) -> np.ndarray | None:
        """The common point of the first three joint axes (base frame), or ``None`` if they do not meet."""
        frames = self.chain.joint_frames(np.zeros(self.dof))
        ps = frames[:3, :3, 3]
        ds = np.einsum("kij,kj->ki", frames[:3, :3, :3], self.chain.axes[:3])
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for p, d in zip(ps, ds):
            P = np.eye(3) - np.outer(d, d)  # projector orthogonal to the axis
            A += P
            b += P @ p
        if np.linalg.matrix_rank(A, tol=1e-9) < 3:
            return None
        x = np.linalg.solve(A, b)
        residual = max(np.linalg.norm((np.eye(3) - np.outer(d, d)) @ (x - p)) for p, d in zip(ps, ds))
        return x if residual < 1e-9 else None

    def chain_length(self) -> float:
        """Sum of distances between consecutive joint anchors and the tool (m), from the first joint."""
        pts = self.anchor_points()
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def reach(self) -> float:
        """Largest distance (m) from the shoulder point (or the first joint) that the tool can
        reach: the chain's length after that point (exact for an arm that can straighten)."""
        pts = self.anchor_points()
        origin = self.shoulder_point()
        if origin is None:
            return self.chain_length()
        after = pts[_last_at(pts, origin) + 1:]
        path = np.vstack([origin, after])
        return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))

    def workspace_reach(self, samples: int = 20000, seed: int = 0, margin: float = 0.02) -> float:
        """An upper bound (m) on the tool's distance from the first joint's origin (a point of
        its axis, which no configuration moves): the largest distance over ``samples`` random
        configurations within limits, refined by hill climbing from the 16 farthest, times
        ``1 + margin``, and never more than :meth:`chain_length`. Deterministic (``seed``)."""
        rng = np.random.default_rng(seed)
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        origin = self.anchor_points()[0]

        def dist(qs):
            return np.linalg.norm(self.chain.fk(qs)[..., :3, 3] - origin, axis=-1)

        qs = rng.uniform(lo, hi, size=(samples, self.dof))
        d = dist(qs)
        best = qs[np.argsort(d)[-16:]]
        d_best = dist(best)   # kept with ``best``: one FK per trial, not two
        step = (hi - lo) / 8
        for _ in range(60):   # coordinate steps of shrinking size, keeping improvements
            for j in range(self.dof):
                for sign in (-1.0, 1.0):
                    trial = best.copy()
                    trial[:, j] = np.clip(trial[:, j] + sign * step[j], lo[j], hi[j])
                    d_trial = dist(trial)
                    better = d_trial > d_best
                    best[better], d_best[better] = trial[better], d_trial[better]
            step = step * 0.85
        d_max = max(float(d.max()), float(d_best.max()))
        return float(min(d_max * (1.0 + margin), self.chain_length()))

    def kinematics_hash(self) -> str:
        """Hash of what IK and reachability depend on: the chain and the joint limits."""
        h = hashlib.sha256()
        for arr in (self.chain.T_parent_joint, self.chain.axes, self.chain.prismatic.astype(float),
                    self.chain.T_last_tool, self.lower, self.upper):
            h.update(np.round(np.asarray(arr, dtype=float), 9).tobytes())
        return h.hexdigest()[:16]

    def ik(self, kind: str = "auto", **options):
        """An IK solver for this arm: analytic where the structure allows it, numeric otherwise.

        ``kind``: ``"auto"``, ``"analytic"`` or ``"numeric"``.
        """
        from cocoa_db.ik import make_solver

        return make_solver(self, kind=kind, **options)

    def full_configuration(self, q_arm, q_rest=None) -> np.ndarray:
        """The robot's active vector ``(..., 25)`` with this arm's joints set to ``q_arm (..., n)``."""
        q_arm = check_array("q_arm", q_arm, (Ellipsis, self.dof))
        base = self.robot.q_home if q_rest is None else check_array("q_rest", q_rest, (Ellipsis, self.robot.nv))
        out = np.array(np.broadcast_to(base, q_arm.shape[:-1] + (self.robot.nv,)), dtype=float)
        out[..., self.indices] = q_arm
        return out


def _last_at(pts: np.ndarray, origin: np.ndarray) -> int:
    """Index of the last anchor that coincides with ``origin``, else -1."""
    at = [i for i in range(len(pts)) if np.linalg.norm(pts[i] - origin) <= 1e-9]
    return at[-1] if at else -1


def _joint_axis(joint, shortname: str, name: str) -> tuple[np.ndarray, bool]:
    for suffix, axis in (("X", (1.0, 0, 0)), ("Y", (0, 1.0, 0)), ("Z", (0, 0, 1.0))):
        if shortname in (f"JointModelR{suffix}", f"JointModelRUB{suffix}"):
            return np.array(axis), False
        if shortname == f"JointModelP{suffix}":
            return np.array(axis), True
    if shortname in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        return np.array(joint.extract().axis, dtype=float), False
    if shortname == "JointModelPrismaticUnaligned":
        return np.array(joint.extract().axis, dtype=float), True
    raise RobotModelError(f"joint {name!r} of type {shortname} is not a 1-DoF revolute or prismatic joint")


class RobotModel:
    """A loaded robot: pinocchio model, coal collision geometry, groups and manipulators.

    The *active vector* is the robot's configuration with one value per actuated joint
    (mimic joints excluded), in pinocchio's velocity order: ``nv`` values (25 for CoCoA).
    Continuous joints hold an angle there; :meth:`to_pinocchio` makes pinocchio's ``q``.
    """

    def __init__(self, urdf: Path, srdf: Path, package_dirs=(), collision_meshes: bool = True,
                 torso_joint: str | None = None):
        import pinocchio as pin

        from cocoa_db.robot.meshes import resolved_urdf

        self.urdf_path = urdf
        self.srdf_path = srdf
        self.package_dirs = tuple(str(Path(d).expanduser().resolve()) for d in package_dirs)  #: --package-dir
        self.collision_meshes = bool(collision_meshes)  #: False: --no-collision-meshes
        text, self.dropped_collision_meshes = resolved_urdf(urdf, self.package_dirs, self.collision_meshes)
        # a bad model is refused here, naming the file and the element, before pinocchio sees it
        names = check_urdf(urdf, text)
        self.srdf = parse_srdf(srdf)
        check_srdf(srdf, self.srdf, names)
        self.urdf_joints = _urdf_joints(text)  #: joint name -> (type, parent link, child link)
        try:
            self.model = pin.buildModelFromXML(text, mimic=True)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f"urdf {str(urdf)!r} could not be loaded: {exc}") from None
        self.data = self.model.createData()
        try:
            self.collision_model = pin.buildGeomFromUrdfString(self.model, text, pin.COLLISION)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f"urdf {str(urdf)!r} collision geometry could not be loaded: {exc}") from None
        self._torso_override = torso_joint
        self.collision_model.addAllCollisionPairs()
        self._remove_disabled_pairs()
        model = self.model
        names, self._q_slices, self._v_index = [], [], []
        for jid in range(1, model.njoints):
            j = model.joints[jid]
            if j.nv == 0:  # mimic joints follow their primary
                continue
            names.append(model.names[jid])
            self._q_slices.append((j.idx_q, j.nq))
            self._v_index.append(j.idx_v)
        order = np.argsort(self._v_index)
        self.active_joint_names = tuple(names[i] for i in order)  #: (nv,) joint names
        self._q_slices = [self._q_slices[i] for i in order]
        self.nv = len(self.active_joint_names)
        lower, upper = np.empty(self.nv), np.empty(self.nv)
        for k, (iq, nq) in enumerate(self._q_slices):
            if nq == 1:
                lower[k], upper[k] = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
            else:  # continuous joint
                lower[k], upper[k] = -np.inf, np.inf
        self.lower = lower                                   #: (nv,) rad or m
        self.upper = upper                                   #: (nv,)
        self.velocity_limit = np.array(model.velocityLimit)  #: (nv,) rad/s or m/s
        self.effort_limit = np.array(model.effortLimit)      #: (nv,) N m or N
        self._manipulators: dict[str, Manipulator] = {}

    def _remove_disabled_pairs(self) -> None:
        import pinocchio as pin

        gm = self.collision_model
        link_of = [self.model.frames[g.parentFrame].name for g in gm.geometryObjects]
        disabled = {frozenset((a, b)) for a, b, _ in self.srdf.disabled_pairs}
        for k in reversed(range(len(gm.collisionPairs))):
            cp = gm.collisionPairs[k]
            a, b = link_of[cp.first], link_of[cp.second]
            if a == b or frozenset((a, b)) in disabled:
                gm.removeCollisionPair(pin.CollisionPair(cp.first, cp.second))

    # ----- groups ------------------------------------------------------------------------
    @property
    def group_names(self) -> tuple:
        return tuple(self.srdf.groups)

    def group_joint_names(self, group: str) -> tuple:
        """Active joints of an SRDF group: its joints, the joints of its chains, the parent
        joints of its links and the joints of its subgroups (MoveIt's reading). A pure joint
        list keeps its order; anything else is in kinematic (pinocchio) order."""
        if group not in self.srdf.groups:
            raise InvalidInput(f"group must be one of {list(self.srdf.groups)}, got {group!r}")
        g = self.srdf.groups[group]
        joints = [j for j in g["joints"] if j in self.active_joint_names]
        for base, tip in g["chains"]:
            joints += [j for j in self._chain_joints(base, tip) if j not in joints]
        for link in g["links"]:
            jname = self._parent_joint_of_link(link)
            if jname in self.active_joint_names and jname not in joints:
                joints.append(jname)
        for sg in g["subgroups"]:
            joints += [j for j in self.group_joint_names(sg) if j not in joints]
        if g["chains"] or g["links"] or g["subgroups"]:
            joints.sort(key=self.model.getJointId)
        return tuple(joints)

    def _parent_joint_of_link(self, link: str) -> str | None:
        for name, info in self.urdf_joints.items():
            if info["child"] == link:
                return name
        return None

    def _chain_joints(self, base_link: str, tip_link: str) -> list:
        model = self.model
        for frame in (base_link, tip_link):
            if not model.existFrame(frame):
                raise RobotModelError(f"srdf chain frame {frame!r} is not in the URDF")
        stop = model.frames[model.getFrameId(base_link)].parentJoint
        jid = model.frames[model.getFrameId(tip_link)].parentJoint
        out = []
        while jid != stop:
            if jid == 0:
                raise RobotModelError(f"srdf chain {base_link!r} -> {tip_link!r}: the base is not an ancestor of the tip")
            if model.joints[jid].nv > 0:
                out.append(model.names[jid])
            jid = model.parents[jid]
        return out[::-1]

    def _is_serial(self, joints: tuple) -> bool:
        """Each joint is an ancestor of the next, with no actuated joint between them."""
        model = self.model
        ids = [model.getJointId(j) for j in joints]
        for a, b in zip(ids, ids[1:]):
            jid = model.parents[b]
            while jid != a:
                if jid == 0 or model.joints[jid].nv > 0:
                    return False
                jid = model.parents[jid]
        return True

    @cached_property
    def _arms(self) -> dict:
        """manipulator name -> (joints, base link, tool frame). A manipulator is a group whose
        joints (3 or more) form a serial chain, that is no end effector's gripper group, the
        torso or the base, and that holds no smaller such group (PR2's ``left_arm_and_torso``
        holds ``left_arm``)."""
        # a gripper group hangs below its end effector's link; the stock Panda names its arm there
        ee_groups = {e.group for e in self.srdf.end_effectors if not self._link_below_group(e.parent_link, e.group)}
        cands = {}
        for g in self.srdf.groups:
            if g in ee_groups or g in ("torso", "base"):
                continue
            joints = self.group_joint_names(g)
            if len(joints) >= 3 and self._is_serial(joints):
                cands[g] = joints
        arms = {g: j for g, j in cands.items()
                if not any(h != g and set(k) < set(j) for h, k in cands.items())}
        return {g: (j, self._arm_base(g, j), self._arm_tool(g, j)) for g, j in arms.items()}

    def _link_below_group(self, link: str, group: str) -> bool:
        """Whether ``link`` moves with the last joint of ``group`` (the Panda's end effector
        names its arm as the group, with the hand's link as parent)."""
        if not self.model.existFrame(link):
            return False
        joints = self.group_joint_names(group)
        return bool(joints) and self.model.frames[self.model.getFrameId(link)].parentJoint == \
            self.model.getJointId(joints[-1])

    def _arm_base(self, group: str, joints: tuple) -> str:
        chains = self.srdf.groups[group]["chains"]
        if chains:
            return chains[0][0]
        return self.urdf_joints[joints[0]]["parent"]

    def _arm_tool(self, group: str, joints: tuple) -> str:
        """The chain's tip; else the parent link of an end effector on the last joint; else
        the last joint's child link."""
        chains = self.srdf.groups[group]["chains"]
        if chains:
            return chains[0][1]
        last = self.model.getJointId(joints[-1])
        for e in self.srdf.end_effectors:
            if self.model.existFrame(e.parent_link) and \
                    self.model.frames[self.model.getFrameId(e.parent_link)].parentJoint == last:
                return e.parent_link
        return self.urdf_joints[joints[-1]]["child"]

    @cached_property
    def end_effectors(self) -> tuple:
        """The SRDF's end effectors resolved (:class:`EndEffector` with ``parent_group`` the
        arm carrying ``parent_link`` and ``group`` the gripper group hanging below it)."""
        out = []
        for e in self.srdf.end_effectors:
            arm = e.parent_group
            if arm is None or arm not in self._arms:
                arm = self._arm_of_link(e.parent_link)
            if arm is None:
                continue
            group = e.group
            if group == arm or group in self._arms:
                group = self._gripper_group_below(e.parent_link, arm)
            if group is not None:
                out.append(EndEffector(e.name, e.parent_link, group, arm))
        return tuple(out)

    def _arm_of_link(self, link: str) -> str | None:
        """The arm whose joints move ``link``, the one with the most of them."""
        if not self.model.existFrame(link):
            return None
        jid = self.model.frames[self.model.getFrameId(link)].parentJoint
        above = set()
        while jid:
            above.add(self.model.names[jid])
            jid = self.model.parents[jid]
        best = [(len(above & set(j)), g) for g, (j, _, _) in self._arms.items() if above & set(j)]
        return max(best)[1] if best else None

    def _gripper_group_below(self, link: str, arm: str) -> str | None:
        """A group (not an arm) whose actuated joints all hang below ``link``."""
        jid = self.model.frames[self.model.getFrameId(link)].parentJoint
        for g in self.srdf.groups:
            joints = self.group_joint_names(g)
            if g == arm or g in self._arms or not joints or set(joints) & set(self._arms[arm][0]):
                continue
            if all(self._descends(self.model.getJointId(j), jid) for j in joints):
                return g
        return None

    def _descends(self, jid: int, ancestor: int) -> bool:
        while jid:
            jid = self.model.parents[jid]
            if jid == ancestor:
                return True
        return False

    @property
    def manipulator_names(self) -> tuple:
        """The SRDF groups that are serial chains (see :attr:`_arms`), in SRDF order."""
        return tuple(self._arms)

    def manipulator(self, name: str) -> Manipulator:
        """The manipulator for an SRDF group, e.g. ``"left_arm"``."""
        if not self._arms:
            raise RobotModelError(
                f"srdf {str(self.srdf_path)!r} has no group whose joints form a serial chain of 3 or more "
                f"joints (groups: {list(self.srdf.groups) or 'none'}); write one with "
                f"`cocoa-db robot setup --urdf {self.urdf_path} -o robot.srdf` (docs/robots.md)")
        if name not in self._arms:
            raise InvalidInput(f"manipulator must be one of {list(self.manipulator_names)}, got {name!r}")
        if name not in self._manipulators:
            joints, base, tip = self._arms[name]
            ee = next((e for e in self.end_effectors if e.parent_group == name), None)
            self._manipulators[name] = Manipulator(self, name, joints, base, tip, ee)
        return self._manipulators[name]

    # ----- torso and base -----------------------------------------------------------------
    @cached_property
    def torso_choice(self) -> tuple[str, str]:
        """``(torso joint or "", why)``: ``--torso-joint``/``--no-torso`` if given, else the
        SRDF group ``torso`` (its one prismatic joint), else the one prismatic joint that is an
        ancestor of every arm's first joint."""
        if self._torso_override is not None:
            j = self._torso_override
            if j and j not in self.active_joint_names:
                raise InvalidInput(f"--torso-joint must be an active joint {list(self.active_joint_names)}, got {j!r}")
            return j, "--no-torso" if not j else "--torso-joint"
        if "torso" in self.srdf.groups:
            pj = [j for j in self.group_joint_names("torso") if self.urdf_joints.get(j, {}).get("type") == "prismatic"]
            if len(pj) == 1:
                return pj[0], "the SRDF group 'torso'"
        firsts = [self.model.getJointId(j[0]) for j, _, _ in self._arms.values()]
        common = [n for n in self.active_joint_names if self.urdf_joints.get(n, {}).get("type") == "prismatic"
                  and firsts and all(self._descends(f, self.model.getJointId(n)) for f in firsts)]
        if len(common) == 1:
            return common[0], "the prismatic joint above every arm"
        return "", "no torso group and no single prismatic joint above the arms"

    @property
    def torso_joint(self) -> str:
        """The torso joint (m) that lifts the arms' mounts, or "" (see :attr:`torso_choice`)."""
        return self.torso_choice[0]

    @property
    def mobile_base(self) -> bool:
        """A planar or floating SRDF virtual joint, or a group named ``base``, marks a mobile base."""
        return any(t in ("planar", "floating") for _, t, _, _ in self.srdf.virtual_joints) or "base" in self.srdf.groups

    @property
    def load_args(self) -> dict:
        """The keyword arguments of :func:`load_robot` that load this robot again (for workers)."""
        return {"urdf": str(self.urdf_path), "srdf": str(self.srdf_path), "package_dirs": list(self.package_dirs),
                "collision_meshes": self.collision_meshes, "torso_joint": self._torso_override}

    def cli_args(self) -> str:
        """The ``cocoa-db`` options naming this robot, shell-quoted ("" for the built-in CoCoA)."""
        import shlex

        if (Path(self.urdf_path).resolve() == DEFAULT_URDF and Path(self.srdf_path).resolve() == DEFAULT_SRDF
                and not self.package_dirs and self.collision_meshes and self._torso_override is None):
            return ""
        out = ["--urdf", str(Path(self.urdf_path).resolve()), "--srdf", str(Path(self.srdf_path).resolve())]
        for d in self.package_dirs:
            out += ["--package-dir", d]
        if not self.collision_meshes:
            out.append("--no-collision-meshes")
        if self._torso_override == "":
            out.append("--no-torso")
        elif self._torso_override:
            out += ["--torso-joint", self._torso_override]
        return " ".join(shlex.quote(x) for x in out)

    def joint_kind(self, name: str) -> str:
        """Actuation of a joint, by group: ``"wheel_steer"``, ``"wheel_drive"``, ``"torso"``,
        ``"bowden"`` (an arm joint before the wrist: EPOS3 on EtherCAT), ``"servo"`` (wrist
        and gripper: Dynamixel), or ``"other"``."""
        if name not in self.active_joint_names:
            raise InvalidInput(f"name must be an active joint {list(self.active_joint_names)}, got {name!r}")
        groups = self.srdf.groups
        if "base" in groups and name in self.group_joint_names("base"):
            return "wheel_steer" if "steer" in name else "wheel_drive"
        if "torso" in groups and name in self.group_joint_names("torso"):
            return "torso"
        for m in self.manipulator_names:
            arm = self.group_joint_names(m)
            if name in arm:
                return "bowden" if arm.index(name) < len(arm) - 2 else "servo"
        for e in self.end_effectors:
            if name in self.group_joint_names(e.group):
                return "servo"
        return "other"

    # ----- configurations ---------------------------------------------------------------
    @cached_property
    def q_home(self) -> np.ndarray:
        """The home configuration ``(nv,)``: SRDF ``home``/``open`` states, else 0 (or the
        middle of the limits where 0 is outside them)."""
        inside = (self.lower <= 0) & (self.upper >= 0)
        q = np.where(inside, 0.0, (np.where(inside, 0.0, self.lower) + np.where(inside, 0.0, self.upper)) / 2)
        for (group, state), values in self.srdf.group_states.items():
            if state in ("home", "open"):
                for j, v in values.items():
                    if j in self.active_joint_names:
                        q[self.active_joint_names.index(j)] = v
        q.setflags(write=False)
        return q

    #: SRDF group-state names of the posture the robot drives in (arms tucked)
    DRIVING_STATES = ("tuck", "tucked", "nav", "navigation")

    def driving_configuration(self, except_group: str | None = None) -> np.ndarray:
        """The configuration ``(nv,)`` the robot drives in: ``q_home`` with the SRDF group states
        named in :attr:`DRIVING_STATES` (every group's but ``except_group``'s) and the torso at its
        lowest unless a torso state is given."""
        q = np.array(self.q_home, dtype=float)
        names = list(self.active_joint_names)
        set_groups = set()
        for (group, state), values in self.srdf.group_states.items():
            if group != except_group and state in self.DRIVING_STATES:
                for j, v in values.items():
                    if j in names:
                        q[names.index(j)] = v
                set_groups.add(group)
        if "torso" in self.srdf.groups and "torso" not in set_groups:
            for j in self.group_joint_names("torso"):
                k = names.index(j)
                if np.isfinite(self.lower[k]):
                    q[k] = self.lower[k]
        return q

    def to_pinocchio(self, qs) -> np.ndarray:
        """Active vectors ``(..., nv)`` -> pinocchio configurations ``(..., nq)``."""
        qs = check_array("qs", qs, (Ellipsis, self.nv))
        out = np.empty(qs.shape[:-1] + (self.model.nq,))
        for k, (iq, nq) in enumerate(self._q_slices):
            if nq == 1:
                out[..., iq] = qs[..., k]
            else:
                out[..., iq] = np.cos(qs[..., k])
                out[..., iq + 1] = np.sin(qs[..., k])
        return out

    def frame_poses(self, q, frames) -> np.ndarray:
        """Poses ``(F, 4, 4)`` of named frames in the robot's root frame at one active vector ``q (nv,)``."""
        import pinocchio as pin

        q = check_array("q", q, (self.nv,))
        pin.framesForwardKinematics(self.model, self.data, self.to_pinocchio(q))
        out = []
        for f in frames:
            if not self.model.existFrame(f):
                raise InvalidInput(f"frames: {f!r} is not a frame of the robot")
            out.append(self.data.oMf[self.model.getFrameId(f)].homogeneous.copy())
        return np.array(out)

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, nv)`` configurations uniform within limits (continuous joints in [-pi, pi])."""
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        return rng.uniform(lo, hi, size=(n, self.nv))

    def geometry_hash(self) -> str:
        """Hash of the collision geometry and the enabled pairs (for collision-aware databases)."""
        h = hashlib.sha256()
        for g in self.collision_model.geometryObjects:
            h.update(g.name.encode())
            h.update(np.round(g.placement.homogeneous, 9).tobytes())
            h.update(type(g.geometry).__name__.encode())
        h.update(json.dumps([(p.first, p.second) for p in self.collision_model.collisionPairs]).encode())
        return h.hexdigest()[:16]

    def summary(self) -> dict:
        """What `cocoa-db robot` and `make demo` print."""
        out = {
            "urdf": str(self.urdf_path),
            "active_dof": self.nv,
            "groups": {g: len(self.group_joint_names(g)) for g in self.group_names},
            "collision_geometries": len(self.collision_model.geometryObjects),
            "collision_pairs_checked": len(self.collision_model.collisionPairs),
            "manipulators": {},
        }
        shoulders = []
        for m in self.manipulator_names:
            arm = self.manipulator(m)
            sp = arm.shoulder_point()
            out["manipulators"][m] = {
                "joints": list(arm.joint_names),
                "reach_from_shoulder_m": round(arm.reach(), 4),
                "chain_length_from_first_joint_m": round(arm.chain_length(), 4),
                "spherical_shoulder": sp is not None,
                "base_frame": arm.base_frame,
                "tool_frame": arm.tool_frame,
            }
            if sp is not None:
                T = self.frame_poses(self.q_home, [arm.base_frame])[0]
                shoulders.append(T[:3, :3] @ sp + T[:3, 3])
        if len(shoulders) == 2:
            out["shoulder_distance_m"] = round(float(np.linalg.norm(shoulders[0] - shoulders[1])), 4)
        torso, why = self.torso_choice
        out["torso_joint"], out["torso_source"] = torso, why
        if torso:
            k = self.active_joint_names.index(torso)
            out["torso_range_m"] = [float(self.lower[k]), float(self.upper[k])]
            out["torso_stroke_m"] = round(float(self.upper[k] - self.lower[k]), 4)
        out["end_effectors"] = {e.name: {"arm": e.parent_group, "gripper_group": e.group, "parent_link": e.parent_link}
                                for e in self.end_effectors}
        out["mobile_base"] = self.mobile_base
        out["collision_meshes_dropped"] = self.dropped_collision_meshes
        return out


def load_robot(urdf=None, srdf=None, package_dirs=(), collision_meshes: bool = True,
               torso_joint: str | None = None) -> RobotModel:
    """Load a robot; with no arguments, the built-in CoCoA (``robot/cocoa.urdf`` + ``.srdf``).

    ``package_dirs``: folders holding ``package://`` packages (:mod:`cocoa_db.robot.meshes`);
    ``collision_meshes=False`` drops the URDF's collision meshes (primitives only);
    ``torso_joint``: the torso joint, ``""`` for none, ``None`` to read it from the SRDF.
    """
    import os

    for arg, v in (("urdf", urdf), ("srdf", srdf)):
        if v is not None and not isinstance(v, (str, os.PathLike)):
            raise InvalidInput(f"{arg} must be a file path (str or os.PathLike), got {type(v).__name__}: {v!r}")
    urdf_path = Path(urdf) if urdf is not None else DEFAULT_URDF
    if srdf is not None:
        srdf_path = Path(srdf)
    elif urdf is None:
        srdf_path = DEFAULT_SRDF
    else:
        srdf_path = urdf_path.with_suffix(".srdf")
    for arg, p in (("urdf", urdf_path), ("srdf", srdf_path)):
        if not p.is_file():
            raise RobotModelError(f"{arg}: file {str(p)!r} does not exist")
    return RobotModel(urdf_path, srdf_path, package_dirs, collision_meshes, torso_joint)


def _urdf_joints(text: str) -> dict:
    """URDF joints: name -> {"type", "parent", "child", "axis" (unit), "mimic": (joint, multiplier, offset) | None}."""
    root = ET.fromstring(text)
    out = {}
    for j in root.findall("joint"):
        ax = j.find("axis")
        axis = np.array([float(x) for x in ax.get("xyz").split()] if ax is not None else [1.0, 0.0, 0.0])
        mim = j.find("mimic")
        mimic = None
        if mim is not None:
            mimic = (mim.get("joint"), float(mim.get("multiplier", 1.0)), float(mim.get("offset", 0.0)))
        parent, child = j.find("parent"), j.find("child")
        out[j.get("name")] = {"type": j.get("type"), "parent": parent.get("link") if parent is not None else None,
                              "child": child.get("link") if child is not None else None,
                              "axis": list(axis / (np.linalg.norm(axis) or 1.0)), "mimic": mimic}   # a fixed joint's may be 0
    return out

"""The checks :func:`~cocoa_db.robot.load_robot` runs on a URDF and its SRDF, so that a bad model
is refused when it is loaded, with a :class:`~cocoa_db.errors.RobotModelError` naming the file
and the element, not later with a message about neither.

- :func:`check_urdf` (on the XML, before pinocchio builds anything): the size of the tree
  (:data:`MAX_LINKS`, :data:`MAX_JOINTS`), joint limits that are not numbers, not finite or
  inverted (``lower > upper``; ``lower == upper`` is a joint that cannot move, which URDFs use),
  negative velocity or effort limits, zero or non-finite joint axes, joints between links that do
  not exist and mimics of joints that do not exist.
- :func:`check_srdf` (with the URDF's names and limits): every name an SRDF gives (group joints,
  links, chain ends, subgroups, end effectors and their groups, group states, disabled pairs,
  passive joints, virtual joints' child links) exists, and group states are within the limits.
  As MoveIt reads an SRDF, a group or state may name a virtual joint, a disabled pair names links
  and a passive joint names a joint of the URDF or a virtual one; as pinocchio reads one, a state
  may also name ``root_joint``, the floating base pinocchio adds to a legged robot (Talos).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from cocoa_db.errors import RobotModelError

__all__ = ["MAX_LINKS", "MAX_JOINTS", "STATE_TOLERANCE", "UrdfNames", "check_urdf", "check_srdf"]

#: the most links a URDF may have: pinocchio's model, data and the collision pairs (quadratic in the
#: links) of a tree of thousands of links crash, hang or exhaust memory (the PR2 has 94, CoCoA 70)
MAX_LINKS = 1000
#: the most joints a URDF may have (a tree has one fewer than links)
MAX_JOINTS = 1000
#: how far a group state may lie outside its joint's limits (rounding in a written SRDF) [rad or m]
STATE_TOLERANCE = 1e-6

_MOVING = ("revolute", "continuous", "prismatic", "planar", "floating")


class UrdfNames:
    """What :func:`check_srdf` needs of a URDF: ``links`` (set), ``joints`` (name -> type) and
    ``limits`` (name -> (lower, upper) of revolute and prismatic joints)."""

    def __init__(self, links: set, joints: dict, limits: dict):
        self.links, self.joints, self.limits = links, joints, limits


def _number(path, where: str, attr: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise RobotModelError(f"urdf {str(path)!r}: {where}: {attr}={text!r} is not a number") from None


def _check_limit(path, name: str, jtype: str, limit) -> tuple | None:
    """``(lower, upper)`` of a revolute or prismatic joint's ``<limit>`` after the checks, else None."""
    if limit is None:
        return None
    where = f"<joint name={name!r}> <limit>"
    vals = {a: _number(path, where, a, limit.get(a)) for a in ("lower", "upper", "velocity", "effort")
            if limit.get(a) is not None}
    for a, v in vals.items():
        if math.isnan(v) or (a in ("lower", "upper") and jtype != "continuous" and not math.isfinite(v)):
            raise RobotModelError(f"urdf {str(path)!r}: {where}: {a}={limit.get(a)!r} must be a finite number")
    for a in ("velocity", "effort"):
        if vals.get(a, 0.0) < 0:
            raise RobotModelError(f"urdf {str(path)!r}: {where}: {a}={limit.get(a)!r} must be >= 0")
    if jtype not in ("revolute", "prismatic"):
        return None
    lo, hi = vals.get("lower", 0.0), vals.get("upper", 0.0)
    if lo > hi:
        raise RobotModelError(f"urdf {str(path)!r}: {where}: lower={lo:g} is above upper={hi:g} (inverted limits)")
    return lo, hi


def _check_axis(path, name: str, axis) -> None:
    if axis is None:
        return
    text = axis.get("xyz", "1 0 0")
    parts = text.split()
    xyz = [_number(path, f"<joint name={name!r}> <axis>", "xyz", p) for p in parts]
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz) or math.sqrt(sum(v * v for v in xyz)) < 1e-9:
        raise RobotModelError(f"urdf {str(path)!r}: <joint name={name!r}> <axis xyz={text!r}> must be 3 finite "
                              f"numbers, not all zero (a joint's axis is a direction)")


def check_urdf(path, text: str) -> UrdfNames:
    """Check a URDF's XML ``text`` (from ``path``, named in the messages) before pinocchio reads it."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotModelError(f"urdf {str(path)!r} is not valid XML: {exc}") from None
    links = root.findall("link")
    joints = root.findall("joint")
    for what, items, most in (("links", links, MAX_LINKS), ("joints", joints, MAX_JOINTS)):
        if len(items) > most:
            raise RobotModelError(f"urdf {str(path)!r} has {len(items)} <{what[:-1]}> elements; at most {most} "
                                  f"are supported (cocoa_db.robot.model_checks.MAX_{what.upper()})")
    link_names = {lk.get("name") for lk in links}
    types, limits = {}, {}
    for j in joints:
        name, jtype = j.get("name"), j.get("type")
        types[name] = jtype
        for end in ("parent", "child"):
            e = j.find(end)
            if e is not None and e.get("link") not in link_names:
                raise RobotModelError(f"urdf {str(path)!r}: <joint name={name!r}> <{end} link={e.get('link')!r}> "
                                      f"names no <link> of the URDF")
        if jtype in _MOVING:
            _check_axis(path, name, j.find("axis"))
            lim = _check_limit(path, name, jtype, j.find("limit"))
            if lim is not None:
                limits[name] = lim
    for j in joints:
        m = j.find("mimic")
        if m is not None and m.get("joint") not in types:
            raise RobotModelError(f"urdf {str(path)!r}: <joint name={j.get('name')!r}> <mimic joint={m.get('joint')!r}> "
                                  f"names no joint of the URDF")
    return UrdfNames(link_names, types, limits)


def check_srdf(path, srdf, urdf: UrdfNames) -> None:
    """Check that every name in ``srdf`` (a parsed :class:`~cocoa_db.robot.loader.Srdf` read from
    ``path``) exists in the URDF and that its group states are within the joint limits."""
    virtual = {v[0] for v in srdf.virtual_joints}
    joint_ok = set(urdf.joints) | virtual

    def need(kind: str, name: str, known, where: str) -> None:
        if name not in known:
            near = sorted(known)[:12]
            raise RobotModelError(f"srdf {str(path)!r}: {where} names the {kind} {name!r}, which the URDF does not "
                                  f"have (its {kind}s include {near}{' ...' if len(known) > 12 else ''})")

    for name, parent, _, child in srdf.virtual_joints:
        if child:
            need("link", child, urdf.links, f"<virtual_joint name={name!r}>")
    for g, spec in srdf.groups.items():
        for j in spec["joints"]:
            need("joint", j, joint_ok, f"<group name={g!r}> <joint>")
        for lk in spec["links"]:
            need("link", lk, urdf.links, f"<group name={g!r}> <link>")
        for base, tip in spec["chains"]:
            need("link", base, urdf.links, f"<group name={g!r}> <chain base_link>")
            need("link", tip, urdf.links, f"<group name={g!r}> <chain tip_link>")
    for e in srdf.end_effectors:
        where = f"<end_effector name={e.name!r}>"
        need("link", e.parent_link, urdf.links, where + " parent_link")
        need("group", e.group, srdf.groups, where + " group")
        if e.parent_group is not None:
            need("group", e.parent_group, srdf.groups, where + " parent_group")
    for a, b, _ in srdf.disabled_pairs:
        need("link", a, urdf.links, f"<disable_collisions link1={a!r} link2={b!r}>")
        need("link", b, urdf.links, f"<disable_collisions link1={a!r} link2={b!r}>")
    for p in srdf.passive_joints:
        need("joint", p, joint_ok, "<passive_joint>")
    _check_states(path, srdf, urdf, joint_ok, need)


def _check_states(path, srdf, urdf: UrdfNames, joint_ok: set, need) -> None:
    joint_ok = joint_ok | {"root_joint"}   # pinocchio's floating base (loadReferenceConfigurations)
    for (group, state), values in srdf.group_states.items():
        where = f"<group_state name={state!r} group={group!r}>"
        need("group", group, srdf.groups, where)
        for j, v in values.items():
            need("joint", j, joint_ok, where + " <joint>")
            if not math.isfinite(v):
                raise RobotModelError(f"srdf {str(path)!r}: {where}: {j!r} = {v!r} must be a finite number")
            if j in urdf.limits:
                lo, hi = urdf.limits[j]
                if not lo - STATE_TOLERANCE <= v <= hi + STATE_TOLERANCE:
                    raise RobotModelError(f"srdf {str(path)!r}: {where}: {j!r} = {v:g} is outside its URDF limits "
                                          f"[{lo:g}, {hi:g}]")

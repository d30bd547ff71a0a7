"""``cocoa-db robot setup``: write a working SRDF for a URDF that has none (the MoveIt setup
assistant's job, reduced to what cocoa-db reads; docs/robots.md).

From the URDF alone, by rule (each choice is returned, and the CLI prints it):

- **grippers' joints**: ``--gripper-joints``, else the actuated joints below a *hand*: a rigid
  body that two or more moving joints leave, with at most 2 actuated joints below it (the
  Panda's hand: one finger joint and its mimic; the PR2's palm: one and four mimics).
- **arms**: each leaf link gives the actuated, non-mimic joints on its path from the root,
  the torso and the gripper joints left out. Paths of 3 or more joints are arm candidates, and
  a candidate that a longer one extends is part of it (the PR2's forearm camera). The tip is the link reached from the arm's last joint through fixed joints only,
  preferring ``tcp``, ``tool``, ``ee`` in the name; the base is the first joint's parent link.
  ``--base-link/--tip-link`` give one arm's chain instead.
- **torso**: ``--torso-joint J``, else the one prismatic joint above every arm (none with ``--no-torso``).
- **grippers**: a group ``<arm>_gripper`` of the gripper joints below each arm's last joint,
  and an ``end_effector`` with ``parent_link`` = the tip and ``parent_group`` = the arm.
- **states**: ``home`` per arm (0, or the middle of the limits where 0 is outside them) and
  ``open`` per gripper (the joint's upper limit, the wider opening for the Panda and the PR2).
- **disable_collisions**: sampled as :mod:`cocoa_db.robot.compute_disabled_collisions` does.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from cocoa_db.errors import InvalidInput, RobotModelError

__all__ = ["SetupResult", "setup_srdf"]

_TIP_WORDS = ("tcp", "tool", "ee", "grip", "flange")


@dataclass
class SetupResult:
    """What :func:`setup_srdf` chose and wrote."""

    srdf: Path                                  #: the SRDF written
    arms: dict = field(default_factory=dict)    #: arm group -> (base link, tip link, joints)
    grippers: dict = field(default_factory=dict)  #: gripper group -> (arm, joints)
    torso: str = ""                             #: torso joint, "" for none
    disabled: dict = field(default_factory=dict)  #: reason -> count of disabled pairs
    notes: list = field(default_factory=list)   #: the rules applied, in words


def _tree(joints: dict):
    """children: link -> [joint names]; root link."""
    children, childs = {}, set()
    for name, j in joints.items():
        children.setdefault(j["parent"], []).append(name)
        childs.add(j["child"])
    roots = [j["parent"] for j in joints.values() if j["parent"] not in childs]
    if not roots:
        raise RobotModelError("urdf: no root link (the joints form a loop)")
    return children, roots[0]


def _paths(joints: dict) -> dict:
    """leaf link -> the joint names from the root to it."""
    children, root = _tree(joints)
    out, stack = {}, [(root, [])]
    while stack:
        link, path = stack.pop()
        kids = children.get(link, [])
        if not kids:
            out[link] = path
        for j in kids:
            stack.append((joints[j]["child"], path + [j]))
    return out


def _actuated(joints: dict, name: str) -> bool:
    j = joints[name]
    return j["type"] in ("revolute", "continuous", "prismatic") and j["mimic"] is None


def _auto_gripper_joints(joints) -> set:
    """Actuated joints below a *hand*: a rigid body (links joined by fixed joints) from which
    two or more moving joints leave, whose subtree holds at most 2 actuated joints (fingers
    come in pairs, the second usually a mimic; a torso carrying two arms holds many more)."""
    children, root = _tree(joints)

    def body_exits(link):
        """Moving joints leaving the rigid body of ``link``."""
        out, stack = [], [link]
        while stack:
            for j in children.get(stack.pop(), []):
                (stack.append(joints[j]["child"]) if joints[j]["type"] == "fixed" else out.append(j))
        return out

    def subtree(j):
        out, stack = [], [j]
        while stack:
            k = stack.pop()
            out.append(k)
            stack += children.get(joints[k]["child"], [])
        return out

    found = set()
    for name, j in joints.items():
        if not _actuated(joints, name):
            continue
        exits = body_exits(j["child"])
        below = {k for e in exits for k in subtree(e) if _actuated(joints, k)}
        if len(exits) >= 2 and 1 <= len(below) <= 2:
            found |= below
    return found


def _torso(joints, paths, torso_joint):
    if torso_joint is not None:
        if torso_joint and (torso_joint not in joints or joints[torso_joint]["type"] != "prismatic"):
            raise InvalidInput(f"--torso-joint must be a prismatic joint of the URDF, got {torso_joint!r}")
        return torso_joint
    prism = {j for p in paths.values() for j in p if _actuated(joints, j) and joints[j]["type"] == "prismatic"}
    long = [p for p in paths.values() if sum(_actuated(joints, j) for j in p) >= 4]
    above = [j for j in prism if long and all(j in p[:-3] for p in long)]
    return above[0] if len(above) == 1 else ""


def _arm_name(k: int, n: int, joints: list) -> str:
    if n == 1:
        return "arm"
    first = joints[0].lower()
    for side, prefixes in (("left", ("l_", "left")), ("right", ("r_", "right"))):
        if first.startswith(prefixes):
            return f"{side}_arm"
    return f"arm_{k + 1}"


def _suggest_arms(joints, paths, torso, gripper_joints):
    """[(joints, tip link)] per arm, by the rules of the module docstring."""
    act = {leaf: tuple(j for j in p if _actuated(joints, j) and j != torso and j not in gripper_joints)
           for leaf, p in paths.items()}
    cands = {a for a in act.values() if len(a) >= 3}
    # a path that another extends (the PR2's forearm camera) is part of a longer arm
    arms = sorted(a for a in cands if not any(b != a and b[:len(a)] == a for b in cands))
    out = []
    for a in arms:
        fixed_leaves = [leaf for leaf, p in paths.items() if a[-1] in p
                        and all(joints[j]["type"] == "fixed" for j in p[p.index(a[-1]) + 1:])]
        score = lambda leaf: (next((k for k, w in enumerate(_TIP_WORDS) if w in leaf.lower()), len(_TIP_WORDS)),
                              len(paths[leaf]), leaf)
        tip = min(fixed_leaves, key=score) if fixed_leaves else joints[a[-1]]["child"]
        out.append((a, tip))
    return out


def _gripper_joints_below(joints, paths, arm_joints, given):
    """Actuated joints after the arm's last joint on any path (or the given ones there)."""
    last, found = arm_joints[-1], []
    for p in paths.values():
        if last in p:
            for j in p[p.index(last) + 1:]:
                if _actuated(joints, j) and j not in found and (not given or j in given):
                    found.append(j)
    return found


def _srdf_text(name, arms, grippers, states, torso, pairs) -> str:
    q = quoteattr
    lines = ['<?xml version="1.0"?>', f"<!-- written by `cocoa-db robot setup` (docs/robots.md) -->",
             f"<robot name={q(name)}>"]
    for g, (base, tip, _) in arms.items():
        lines += [f"  <group name={q(g)}>", f"    <chain base_link={q(base)} tip_link={q(tip)}/>", "  </group>"]
    if torso:
        lines += ['  <group name="torso">', f"    <joint name={q(torso)}/>", "  </group>"]
    for g, (arm, js) in grippers.items():
        lines += [f"  <group name={q(g)}>"] + [f"    <joint name={q(j)}/>" for j in js] + ["  </group>"]
    for (group, state), values in states.items():
        lines += [f"  <group_state name={q(state)} group={q(group)}>"]
        lines += [f"    <joint name={q(j)} value=\"{v:.6g}\"/>" for j, v in values.items()] + ["  </group_state>"]
    for g, (arm, _) in grippers.items():
        lines.append(f"  <end_effector name={q(g)} parent_link={q(arms[arm][1])} group={q(g)} parent_group={q(arm)}/>")
    lines += [f"  <disable_collisions link1={q(a)} link2={q(b)} reason={q(r)}/>" for a, b, r in pairs]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _plan(joints, base_link, tip_link, gripper_joints, torso_joint):
    """(arms, grippers, torso, notes) from the URDF's joints and the user's choices."""
    paths = _paths(joints)
    for j in gripper_joints:
        if j not in joints:
            raise InvalidInput(f"--gripper-joints: {j!r} is not a joint of the URDF")
    torso = _torso(joints, paths, torso_joint)
    notes = [f"torso: {torso or 'none'}" + (" (given)" if torso_joint is not None else " (by rule)")]
    if (base_link is None) != (tip_link is None):
        raise InvalidInput("give --base-link and --tip-link together (or neither, to have them suggested)")
    links = {j["child"] for j in joints.values()} | {j["parent"] for j in joints.values()}
    if base_link is not None:
        for arg, v in (("--base-link", base_link), ("--tip-link", tip_link)):
            if v not in links:
                raise InvalidInput(f"{arg} must be a link of the URDF, got {v!r}")
        path = next((p for leaf, p in paths.items() if any(joints[j]["child"] == tip_link for j in p) or leaf == tip_link), [])
        names = [joints[j]["child"] for j in path]
        if tip_link not in names or (base_link not in names and base_link != joints[path[0]]["parent"]):
            raise InvalidInput(f"--base-link {base_link!r} is not an ancestor of --tip-link {tip_link!r}")
        start = 0 if base_link not in names else names.index(base_link) + 1
        seg = [j for j in path[start:names.index(tip_link) + 1] if _actuated(joints, j)]
        suggested = [(tuple(seg), tip_link)]
        notes.append("arm: the chain given by --base-link/--tip-link")
    else:
        hands = set(gripper_joints) or _auto_gripper_joints(joints)
        suggested = _suggest_arms(joints, paths, torso, hands)
        gripper_joints = tuple(sorted(hands))
        notes.append("arms: suggested from the URDF's leaves (a chain of >= 3 actuated joints each)")
    if not suggested:
        raise RobotModelError("urdf: no chain of 3 or more actuated joints from the root to a leaf; "
                              "give --base-link and --tip-link")
    arms, grippers = {}, {}
    for k, (js, tip) in enumerate(suggested):
        name = _arm_name(k, len(suggested), list(js))
        base = base_link if base_link is not None else joints[js[0]]["parent"]
        arms[name] = (base, tip, list(js))
        g = _gripper_joints_below(joints, paths, js, set(gripper_joints))
        if g:
            grippers[("gripper" if name == "arm" else name.replace("_arm", "") + "_gripper")] = (name, g)
    return arms, grippers, torso, notes


def setup_srdf(urdf, out, *, base_link=None, tip_link=None, gripper_joints=(), torso_joint=None,
               package_dirs=(), collision_meshes=True, samples: int = 20000, seed: int = 0,
               progress: bool = False) -> SetupResult:
    """Write an SRDF for ``urdf`` to ``out`` (see the module docstring) and return the choices.
    ``torso_joint``: None to find it by rule, "" for none."""
    from cocoa_db.robot import compute_disabled_collisions as cdc
    from cocoa_db.robot.loader import RobotModel, _urdf_joints
    from cocoa_db.robot.meshes import resolved_urdf
    from cocoa_db.validate import check_int

    samples = check_int("samples", samples, low=1)
    urdf, out = Path(urdf), Path(out)
    if not urdf.is_file():
        raise RobotModelError(f"urdf: file {str(urdf)!r} does not exist")
    text, _ = resolved_urdf(urdf, package_dirs, collision_meshes)
    joints = _urdf_joints(text)
    arms, grippers, torso, notes = _plan(joints, base_link, tip_link, tuple(gripper_joints), torso_joint)
    import xml.etree.ElementTree as ET

    name = ET.fromstring(text).get("name", urdf.stem)
    with tempfile.TemporaryDirectory() as tmp:
        bare = Path(tmp) / "groups.srdf"
        bare.write_text(_srdf_text(name, arms, grippers, {}, torso, []))
        robot = RobotModel(urdf, bare, package_dirs, collision_meshes, torso)
        states = {}
        for g, (_, _, js) in arms.items():
            states[(g, "home")] = {j: float(robot.q_home[robot.active_joint_names.index(j)]) for j in js}
        for g, (_, js) in grippers.items():
            states[(g, "open")] = {j: float(robot.upper[robot.active_joint_names.index(j)]) for j in js}
        bare.write_text(_srdf_text(name, arms, grippers, states, torso, []))
        robot = RobotModel(urdf, bare, package_dirs, collision_meshes, torso)
        pairs = cdc.compute(robot, samples, seed, progress=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(_srdf_text(name, arms, grippers, states, torso, pairs))
    disabled = {}
    for *_, r in pairs:
        disabled[r] = disabled.get(r, 0) + 1
    notes.append(f"disable_collisions: {len(pairs)} pairs from {samples} samples (seed {seed})")
    return SetupResult(out, arms, grippers, torso, disabled, notes)

"""The objects of a scenario's simulated world, on top of the robot on the controller
(:class:`~cocoa_db.query.execute.Simulation`).

Grasping. Closing the gripper on object ``o`` with grasp ``T_object_tool`` holds it when the
true tool pose is within ``grasp_position_tolerance`` / ``grasp_rotation_tolerance``
(:class:`~cocoa_db.query.execute.ExecutionConfig`) of ``T_world_object @ T_object_tool`` (the
object where the world has it); from then on the object rides with the tool frame,
``T_world_object = T_world_tool(q_true) @ inv(T_object_tool)``, until the gripper opens and
leaves it there; it then comes to rest on the surface under it (:meth:`World.settle`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.query.execute import ExecutionRecord, Simulation
from cocoa_db.scene import object_mesh
from cocoa_db.spatial import invert_transforms, pose_error

__all__ = ["Attachment", "GripResult", "World"]


@dataclass
class Attachment:
    """An object held by an arm's gripper: ``T_object_tool (4, 4)`` is the grasp (tool in the
    object frame)."""

    object: str
    kind: str
    arm: str
    T_object_tool: np.ndarray


@dataclass(frozen=True)
class GripResult:
    """A gripper closed on an object: whether it ``held`` it, and how far the true tool pose was
    from the grasp (m, rad)."""

    held: bool
    position_error_m: float
    rotation_error_rad: float


class World:
    """The movable objects around the simulated robot ``sim``: ``objects`` ``{name: (kind,
    T_world_object (4, 4))}`` where they lie; the ones held ride with their gripper."""

    def __init__(self, sim: Simulation, objects: dict):
        self.sim = sim
        self.objects = {name: (kind, np.asarray(T, dtype=float).copy()) for name, (kind, T) in objects.items()}
        self.attached: dict = {}            # arm name -> Attachment
        self.releases: dict = {}            # object -> the joint states, base pose and grasp it was released with

    def object_pose(self, name: str) -> np.ndarray:
        """``(4, 4)`` where object ``name`` is: riding with its gripper while held, else where it lies."""
        for att in self.attached.values():
            if att.object == name:
                return self.sim.T_world_tool(att.arm) @ invert_transforms(att.T_object_tool)
        if name not in self.objects:
            raise InvalidInput(f"object must be one of {sorted(self.objects)}, got {name!r}")
        return self.objects[name][1].copy()

    def holder(self, name: str) -> str | None:
        """The arm that holds object ``name``, or None."""
        return next((a for a, att in self.attached.items() if att.object == name), None)

    def close_gripper(self, arm, value: float, obj: str, T_object_tool, label: str) -> tuple[ExecutionRecord, GripResult]:
        """Close ``arm``'s gripper to ``value`` rad on object ``obj``, held with the grasp
        ``T_object_tool (4, 4)`` when the true tool pose is within the grasp tolerances."""
        arm = self.sim.robot.manipulator(arm) if isinstance(arm, str) else arm
        if obj not in self.objects:
            raise InvalidInput(f"object must be one of {sorted(self.objects)}, got {obj!r}")
        rec = self.sim.move_gripper(arm, value, label)
        kind, T_world_object = self.objects[obj]
        T_expected = T_world_object @ np.asarray(T_object_tool, dtype=float)
        dp, dr = pose_error(self.sim.T_world_tool(arm), T_expected)
        cfg = self.sim.config
        held = dp <= cfg.grasp_position_tolerance and dr <= cfg.grasp_rotation_tolerance
        if held:
            self.attached[arm.name] = Attachment(obj, kind, arm.name, np.asarray(T_object_tool, dtype=float).copy())
            del self.objects[obj]
        return rec, GripResult(bool(held), dp, dr)

    def open_gripper(self, arm, value: float, label: str) -> tuple[ExecutionRecord, str | None]:
        """Open ``arm``'s gripper to ``value`` rad; a held object stays where it is (returned)."""
        arm = self.sim.robot.manipulator(arm) if isinstance(arm, str) else arm
        rec = self.sim.move_gripper(arm, value, label)
        att = self.attached.pop(arm.name, None)
        if att is None:
            return rec, None
        self.objects[att.object] = (att.kind, self.sim.T_world_tool(arm) @ invert_transforms(att.T_object_tool))
        # what the release pose follows from (for an independent re-check)
        self.releases[att.object] = {"arm": arm.name, "q_true": self.sim.q_true, "base_true": self.sim.pose_true.copy(),
                                     "T_object_tool": att.T_object_tool.copy(), "settle_dz": 0.0}
        return rec, att.object

    def settle(self, name: str, surfaces, *, max_drop: float = 0.03, max_press: float = 0.005,
               max_tilt: float = 0.1) -> float | None:
        """Let the released object ``name`` come to rest on the highest of ``surfaces``
        (:class:`~cocoa_db.scene.Surface`) under its centre: when it is upright (its z axis within
        ``max_tilt`` rad of vertical, as the library's objects rest) and its lowest point is at most
        ``max_drop`` m above the surface (it falls straight down) or ``max_press`` m into it (the
        surface pushes it up). Returns the height change (m; None when it has no support)."""
        kind, T = self.objects[name]
        if T[2, 2] < math.cos(max_tilt):
            return None
        v = np.asarray(object_mesh(kind).vertices, dtype=float) @ T[:3, :3].T + T[:3, 3]
        bottom = float(v[:, 2].min())
        below = [sf for sf in surfaces if sf.contains(T[:2, 3]) and sf.z <= bottom + max_press]
        if not below:
            return None
        top = max(below, key=lambda sf: sf.z)
        gap = bottom - top.z
        if gap > max_drop:
            return None
        T = T.copy()
        T[2, 3] -= gap
        self.objects[name] = (kind, T)
        if name in self.releases:
            self.releases[name]["settle_dz"] = -float(gap)
        return -gap

"""Plans a query returns, kept for ``POST /v1/executions``: what the simulated robot starts from
and the steps it runs, as JSON plus arrays (no pickle) in the shared state.

A plan doc: ``kind``, ``q0 (nv,)`` and ``base_pose0 [x, y, yaw]`` (where the query planned
from), ``objects`` ``{name: [kind, pose row]}`` (the scene's movable objects) and ``steps``:

- ``{"op": "drive", "waypoints": (M, 3)}``: a navigation plan's collision-certified waypoints,
  driven rest to rest on the wheel modules;
- ``{"op": "arm", "joint_names", "key"}``: an arm plan's trajectory, sampled at 1 kHz into the
  arrays ``<key>_t (T,)`` s and ``<key>_q (T, n)``;
- ``{"op": "joints", "targets": {joint: value}, "duration"}``: a straight joint move (quintic), used
  for a grasp's approach, whose straight joint motion the grasp query verified clear;
- ``{"op": "torso", "joint", "value"}``: the torso to a placement's height;
- ``{"op": "close", "arm", "value", "object", "T_object_tool"}``: the gripper closed on an object.
"""

from __future__ import annotations

import numpy as np

from cocoa_db.spatial import transforms_to_rows

#: trajectories of arm plans are stored at this rate, Hz (the controller's 1 kHz cycle)
STORED_RATE = 1000.0
#: a grasp's approach moves at this fraction of the joints' velocity limits
APPROACH_SPEED = 0.3


#: the scene objects of recent plans, by their names, kinds and poses' bytes (see :func:`_objects`)
_OBJECTS: dict = {}
#: at most this many scenes' object lists are kept
_OBJECTS_KEPT = 64


def _objects(planner) -> dict:
    """``{name: [kind, pose row]}`` of the scene's objects. The rows' conversion (~0.1 ms, scipy's
    checks) is done once per set of object poses: every plan of an unchanged scene reuses it."""
    objs = list(planner.scene.objects)
    if not objs:
        return {}
    T = np.stack([o.T_world_object for o in objs])
    key = (tuple((o.name, o.kind) for o in objs), T.tobytes())
    rows = _OBJECTS.get(key)
    if rows is None:
        if len(_OBJECTS) >= _OBJECTS_KEPT:
            _OBJECTS.clear()
        rows = _OBJECTS[key] = transforms_to_rows(T).tolist()   # one conversion
    return {o.name: [o.kind, list(row)] for o, row in zip(objs, rows)}


def _start(planner, q=None, base_pose=None) -> dict:
    objects = _objects(planner)
    return {"q0": np.asarray(planner.q if q is None else q, dtype=float).tolist(),
            "base_pose0": [float(v) for v in (planner.base_pose if base_pose is None else base_pose)],
            "objects": objects}


def navigation_plan(planner, plan, scene_id) -> tuple[dict, dict]:
    """The plan doc and arrays of a NavigationPlan: drive its waypoints from ``plan.start``."""
    doc = dict(kind="navigate", scene_id=scene_id, **_start(planner, planner.q_navigation, plan.start))
    doc["steps"] = [{"op": "drive", "label": "drive the base", "waypoints": np.asarray(plan.waypoints).tolist()}]
    return doc, {}


def arm_plan(planner, plan, scene_id) -> tuple[dict, dict]:
    """The plan doc and arrays of an ArmPlan: its trajectory at 1 kHz from ``q_rest`` with the
    arm at ``q_start``, the base where the plan was made."""
    from cocoa_db.spatial import BasePose

    pts = plan.trajectory.at_rate(STORED_RATE)
    base = BasePose.from_transform(plan.T_world_base).as_array()
    doc = dict(kind="arm_motion", scene_id=scene_id, **_start(planner, plan.q_rest, base))
    doc["steps"] = [{"op": "arm", "label": f"{plan.arm}: arm motion", "joint_names": list(plan.joint_names), "key": "arm"}]
    return doc, {"arm_t": pts.t, "arm_q": pts.q}


def grasp_plan(planner, res, scene_id, T_object_tool_row=None) -> tuple[dict, dict]:
    """The plan doc of a GraspResult's best grasp: from its pregrasp (gripper open), the straight
    approach to the grasp, then the gripper closed on the object. ``T_object_tool_row``: the best
    grasp's row when the caller has it already (the answer's), else converted here."""
    g = res.best
    arm = planner.robot.manipulator(g.arm)
    dq = np.abs(np.asarray(g.q_arm) - np.asarray(g.q_pregrasp_arm))
    duration = max(0.5, float(np.max(dq / (APPROACH_SPEED * arm.velocity_limit))))
    doc = dict(kind="grasp", scene_id=scene_id, **_start(planner, g.q_pregrasp))
    steps = [{"op": "joints", "label": f"{g.arm}: approach {g.object}", "duration": duration,
              "targets": {j: float(v) for j, v in zip(arm.joint_names, g.q_arm)}}]
    grip = arm.gripper_joint_names
    if grip and len(g.finger_values):
        j = planner.robot.active_joint_names.index(grip[0])
        value = float(np.clip(np.mean(g.finger_values), planner.robot.lower[j], planner.robot.upper[j]))
        steps.append({"op": "close", "label": f"{g.arm}: close the gripper on {g.object}", "arm": g.arm, "value": value,
                      "object": g.object, "T_object_tool": (transforms_to_rows(g.T_object_tool).tolist()
                                                             if T_object_tool_row is None else list(T_object_tool_row))})
    doc["steps"] = steps
    return doc, {}


def placement_plan(planner, res, scene_id) -> tuple[dict, dict]:
    """The plan doc of a BasePlacementResult's best placement: standing there in the navigation
    configuration, the torso raised to the placement's height."""
    p = res.best
    doc = dict(kind="base_pose", scene_id=scene_id, **_start(planner, planner.q_navigation, p.base_pose))
    tor = planner.torso_index
    doc["steps"] = [] if tor is None else [
        {"op": "torso", "label": "torso to the placement's height", "joint": planner.robot.active_joint_names[tor],
         "value": float(p.torso)}]
    return doc, {}

"""The simulated world of the Chapter 5 scenarios: the robot on the simulated fieldbus controller,
its base pose from wheel odometry, and the objects it moves.

:class:`Simulation` owns one :class:`~cocoa_db.control.controller.Controller` for every joint of
the robot (CoCoA: 19 CiA 402 drives on EtherCAT, 6 Dynamixel servos) and executes the query
layer's plans on it:

- arm plans (:class:`~cocoa_db.query.arm_motion.ArmPlan`): the time-parameterised trajectory
  sampled at the controller's cycle, then a short hold so the joints settle;
- gripper and torso moves: :meth:`Controller.move_to` (quintic, rest to rest);
- navigation plans: the simplified, collision-certified waypoints become rest-to-rest steering
  and wheel trajectories (:func:`cocoa_db.control.base_drive.plan_base_trajectory`) for the 8
  base axes.

After every execution the base pose is integrated from the wheel joint states of the log
(:func:`~cocoa_db.control.base_drive.odometry_from_joint_states`), twice: from the positions the
controller *measured* over the buses (the robot's own estimate, what the next query is planned
from) and from the simulation's *true* joint positions (the ground truth, what success is judged
by). Tool poses are forward kinematics of joint states at a base pose, never the plan.

Grasping. Closing the gripper on object ``o`` with grasp ``T_object_tool`` holds it when the
true tool pose is within ``grasp_position_tolerance`` / ``grasp_rotation_tolerance`` of
``T_world_object @ T_object_tool`` (the object where the world has it); from then on the object
rides with the tool frame, ``T_world_object = T_world_tool(q_true) @ inv(T_object_tool)``, until
the gripper opens and leaves it there.

Carried objects. The query layer checks the arm, not what it carries: :func:`carried_sweep`
re-checks a planned motion densely with the carried object's mesh (shrunk by ``shrink`` about
its centre, so the surface it rests on at the start is not a contact) against the scene and the
robot's links outside the gripper, with coal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.scene import object_mesh, yaw_transform
from cocoa_db.spatial import invert_transforms
from cocoa_db.validate import check_positive

__all__ = ["ExecutionConfig", "ExecutionRecord", "Attachment", "Simulation", "carried_sweep", "pose_error", "pose_of"]


@dataclass(frozen=True)
class ExecutionConfig:
    """How the scenarios drive the simulated controller."""

    #: controller cycle, s (default 0.001: the thesis' 1 kHz EtherCAT cycle)
    cycle_time: float = 0.001
    #: Dynamixel bus period, s (default 0.01; a multiple of cycle_time)
    servo_period: float = 0.01
    #: hold appended to every arm motion so the joints settle, s (default 0.1)
    settle_time: float = 0.1
    #: duration of a gripper opening or closing, s (default 0.5)
    gripper_time: float = 0.5
    #: fraction of the torso joint's velocity limit its moves use (default 0.8; CoCoA: 0.015 m/s)
    torso_speed: float = 0.8
    #: a closing gripper holds the object when the tool is this close to the grasp, m (default 0.02:
    #: the open fingers capture and centre an object that much off)
    grasp_position_tolerance: float = 0.02
    #: ... and turned less than this from it, rad (default 0.1)
    grasp_rotation_tolerance: float = 0.1

    def __post_init__(self):
        for name in ("cycle_time", "servo_period", "gripper_time", "torso_speed", "grasp_position_tolerance",
                     "grasp_rotation_tolerance"):
            check_positive(f"ExecutionConfig.{name}", getattr(self, name))
        check_positive("ExecutionConfig.settle_time", self.settle_time, strict=False)


@dataclass
class ExecutionRecord:
    """One execution on the controller: ``sim_time`` simulated s, ``wall_time`` s, the largest
    tracking error ``|demand - true|`` of each moving joint (rad or m) and the true base pose
    change it caused."""

    label: str
    sim_time: float
    wall_time: float
    max_tracking_error: dict
    joints: tuple

    def summary(self) -> dict:
        return {"label": self.label, "sim_time_s": round(self.sim_time, 4), "wall_time_s": round(self.wall_time, 4),
                "max_tracking_error": {k: float(f"{v:.3g}") for k, v in self.max_tracking_error.items()}}


@dataclass
class Attachment:
    """An object held by an arm's gripper: ``T_object_tool (4, 4)`` is the grasp (tool in the
    object frame)."""

    object: str
    kind: str
    arm: str
    T_object_tool: np.ndarray


def pose_error(T_a, T_b) -> tuple[float, float]:
    """Position (m) and rotation (rad) distance between two ``(4, 4)`` poses."""
    T_a, T_b = np.asarray(T_a, dtype=float), np.asarray(T_b, dtype=float)
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, float(math.acos(max(-1.0, min(1.0, c))))


def pose_of(T) -> dict:
    """A ``(4, 4)`` pose as ``{"xyz": [..], "rpy": [..]}`` (m, rad; URDF roll-pitch-yaw) for reports."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=float)
    return {"xyz": [round(float(v), 5) for v in T[:3, 3]],
            "rpy": [round(float(v), 5) for v in Rotation.from_matrix(T[:3, :3]).as_euler("xyz")]}


class Simulation:
    """The robot on the simulated controller, its odometry and the objects (module docstring).

    ``robot``: a RobotModel; ``q0 (nv,)`` the initial configuration (every joint is put there
    before the segment starts); ``base_pose (3,)`` ``(x, y, yaw)`` where the base stands;
    ``objects``: ``{name: (kind, T_world_object (4, 4))}`` the movable objects.
    """

    def __init__(self, robot, q0, base_pose, objects: dict, config: ExecutionConfig = ExecutionConfig()):
        from cocoa_db.control.controller import Controller, ControllerConfig
        from cocoa_db.control.wheels import WheelBaseGeometry

        if not isinstance(config, ExecutionConfig):
            raise InvalidInput(f"config must be an ExecutionConfig, got {type(config).__name__}")
        self.robot = robot
        self.config = config
        self.names = tuple(robot.active_joint_names)
        q0 = np.clip(np.asarray(q0, dtype=float), robot.lower, robot.upper)
        ctl_cfg = ControllerConfig(cycle_time=config.cycle_time, servo_period=config.servo_period)
        self.controller = Controller(robot, ctl_cfg, q0=dict(zip(self.names, q0)))
        if tuple(self.controller.names) != self.names:  # pragma: no cover - the controller follows the model
            raise InvalidInput("the controller's joint order differs from the robot model's")
        self.controller.start()
        self.geometry = None
        try:
            self.geometry = WheelBaseGeometry.from_robot(robot)
        except Exception:  # noqa: BLE001 - a robot without a wheeled base: the base stays put
            self.geometry = None
        if self.geometry is not None:
            self._steer = [self.names.index(f"wheel_{n}_steer") for n in self.geometry.names]
            self._drive = [self.names.index(f"wheel_{n}_drive") for n in self.geometry.names]
        self.pose_measured = np.array(base_pose, dtype=float)   #: (3,) base pose from measured joint states
        self.pose_true = np.array(base_pose, dtype=float)       #: (3,) base pose from the true joint states
        self._q_true = q0.copy()
        self._q_measured_before = self.controller.current_positions()
        self.objects = {name: (kind, np.asarray(T, dtype=float).copy()) for name, (kind, T) in objects.items()}
        self.attached: dict = {}            # arm name -> Attachment
        self.releases: dict = {}            # object -> the joint states, base pose and grasp it was released with
        self.records: list = []
        self.sim_time = 0.0
        self.wall_time = 0.0
        n = len(self.names)
        self._sq = np.zeros(n)
        self._count = 0
        self._max = np.zeros(n)

    # ----- state -------------------------------------------------------------------------
    @property
    def q_measured(self) -> np.ndarray:
        """``(nv,)`` joint positions as the controller last measured them over the buses."""
        return self.controller.current_positions()

    @property
    def q_true(self) -> np.ndarray:
        """``(nv,)`` the simulation's true joint positions (ground truth)."""
        return self._q_true.copy()

    def T_world_base(self, truth: bool = True) -> np.ndarray:
        return yaw_transform(*(self.pose_true if truth else self.pose_measured))

    def T_world_tool(self, arm, truth: bool = True) -> np.ndarray:
        """``(4, 4)`` the tool pose of ``arm`` by FK of the true (or measured) joint states at the
        true (or odometry-estimated) base pose."""
        arm = self._arm(arm)
        q = self._q_true if truth else self.q_measured
        return self.T_world_base(truth) @ self.robot.frame_poses(q, [arm.tool_frame])[0]

    def object_pose(self, name: str) -> np.ndarray:
        """``(4, 4)`` where object ``name`` is: riding with its gripper while held, else where it lies."""
        for att in self.attached.values():
            if att.object == name:
                return self.T_world_tool(att.arm) @ invert_transforms(att.T_object_tool)
        if name not in self.objects:
            raise InvalidInput(f"object must be one of {sorted(self.objects)}, got {name!r}")
        return self.objects[name][1].copy()

    def _arm(self, arm):
        return self.robot.manipulator(arm) if isinstance(arm, str) else arm

    # ----- execution ---------------------------------------------------------------------
    def execute(self, traj, label: str) -> ExecutionRecord:
        """Run a :class:`~cocoa_db.control.controller.JointTrajectory` and update the odometry."""
        from cocoa_db.control.controller import JointTrajectory

        ctl = self.controller
        before_true, before_meas = self._q_true.copy(), ctl.current_positions()
        # every joint the trajectory does not name holds where it was measured, clipped into its
        # limits (the controller would hold the raw measurement, and refuse a trajectory when a
        # joint resting at a limit reads a count beyond it)
        moving = list(traj.joint_names)
        rest = [n for n in self.names if n not in moving]
        if rest:
            ri = [self.names.index(n) for n in rest]
            hold = np.clip(before_meas[ri], self.robot.lower[ri], self.robot.upper[ri])
            traj = JointTrajectory(tuple(moving) + tuple(rest), traj.times,
                                   np.hstack([traj.positions, np.tile(hold, (len(traj.times), 1))]))
        t0 = time.perf_counter()
        log = ctl.execute(traj)
        wall = time.perf_counter() - t0
        self._q_true = log.true[-1].copy()
        err = np.abs(log.demand - log.true)
        self._sq += np.sum(err ** 2, axis=0)
        self._count += len(err)
        self._max = np.maximum(self._max, err.max(axis=0))
        self._integrate_odometry(log, before_true, before_meas)
        sim = float(len(log.t) * self.config.cycle_time)
        self.sim_time += sim
        self.wall_time += wall
        cols = [self.names.index(n) for n in moving]
        rec = ExecutionRecord(label, sim, wall, {self.names[c]: float(err[:, c].max()) for c in cols}, tuple(moving))
        self.records.append(rec)
        return rec

    def _integrate_odometry(self, log, before_true, before_meas) -> None:
        if self.geometry is None:
            return
        from cocoa_db.control.base_drive import odometry_from_joint_states

        dt = self.config.cycle_time
        for attr, rows, before in (("pose_true", log.true, before_true), ("pose_measured", log.actual, before_meas)):
            steer = np.vstack([before[self._steer], rows[:, self._steer]])
            wheel = np.vstack([before[self._drive], rows[:, self._drive]])
            poses = odometry_from_joint_states(self.geometry, steer, wheel, dt, getattr(self, attr))
            setattr(self, attr, poses[-1].copy())

    def execute_arm(self, plan, label: str) -> ExecutionRecord:
        """Execute an :class:`~cocoa_db.query.arm_motion.ArmPlan` (its trajectory at the cycle
        rate, then ``settle_time`` of hold)."""
        from cocoa_db.control.controller import JointTrajectory

        rate = min(1000.0, 1.0 / self.config.cycle_time)
        pts = plan.trajectory.at_rate(rate)
        idx = [self.names.index(n) for n in plan.joint_names]
        t, q = pts.t, np.clip(pts.q, self.robot.lower[idx], self.robot.upper[idx])
        if self.config.settle_time > 0:
            t = np.append(t, t[-1] + self.config.settle_time)
            q = np.vstack([q, q[-1]])
        if len(t) < 2:  # an empty motion (already there): hold briefly
            t, q = np.array([0.0, max(self.config.settle_time, self.config.cycle_time * 2)]), np.vstack([q[:1], q[:1]])
        return self.execute(JointTrajectory(tuple(plan.joint_names), t, q), label)

    def move_joints(self, targets: dict, duration: float, label: str) -> ExecutionRecord:
        """Move named joints to ``targets`` (rad or m) along a quintic in ``duration`` s."""
        from cocoa_db.control.controller import JointTrajectory

        check_positive("duration", duration)
        names = tuple(targets)
        idx = [self.names.index(n) for n in names]
        lo, hi = self.robot.lower[idx], self.robot.upper[idx]
        q0 = np.clip(self.q_measured[idx], lo, hi)
        q1 = np.clip(np.array([float(targets[n]) for n in names]), lo, hi)
        n = max(int(round(duration / 0.01)), 2) + 1
        t = np.linspace(0.0, duration, n)
        s = t / duration
        blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        q = q0 + np.outer(blend, q1 - q0)
        if self.config.settle_time > 0:
            t = np.append(t, duration + self.config.settle_time)
            q = np.vstack([q, q[-1]])
        return self.execute(JointTrajectory(names, t, q), label)

    def move_torso(self, joint: str, value: float, label: str) -> ExecutionRecord | None:
        """Move the torso joint to ``value`` m within ``torso_speed`` x its velocity limit (None when
        it is already there)."""
        here = float(self.q_measured[self.names.index(joint)])
        if abs(value - here) < 2e-3:
            return None
        vmax = self.config.torso_speed * float(self.robot.velocity_limit[self.names.index(joint)])
        duration = max(0.3, 1.875 * abs(value - here) / vmax)  # a quintic's peak speed is 15/8 of its mean
        return self.move_joints({joint: value}, duration, label)

    def drive_base(self, waypoints, label: str, limits=None) -> ExecutionRecord:
        """Drive the base through ``waypoints (K, 3)`` ``[x, y, yaw]`` (straight segments, rest to
        rest) on the 8 base axes; the odometry follows from the joint states."""
        from cocoa_db.control.base_drive import BaseMotionLimits, plan_base_trajectory
        from cocoa_db.control.controller import JointTrajectory

        if self.geometry is None:
            raise InvalidInput("the robot has no wheeled base to drive")
        wp = np.asarray(waypoints, dtype=float)
        q = self.q_measured
        bt = plan_base_trajectory(wp, self.geometry, limits or BaseMotionLimits(), dt=self.config.cycle_time,
                                  steer0=q[self._steer])
        names = tuple(self.names[i] for i in self._steer) + tuple(self.names[i] for i in self._drive)
        pos = np.hstack([bt.steer, bt.wheel_angle + q[self._drive]])
        return self.execute(JointTrajectory(names, bt.t, pos), label)

    # ----- grasping ----------------------------------------------------------------------
    def gripper_joint(self, arm) -> str:
        arm = self._arm(arm)
        names = tuple(getattr(arm, "gripper_joint_names", ()))
        if not names:
            raise InvalidInput(f"{arm.name} has no gripper joint")
        return names[0]

    def open_gripper(self, arm, value: float, label: str) -> tuple[ExecutionRecord, str | None]:
        """Open ``arm``'s gripper to ``value`` rad; a held object stays where it is (returned)."""
        arm = self._arm(arm)
        rec = self.move_joints({self.gripper_joint(arm): value}, self.config.gripper_time, label)
        released = None
        att = self.attached.pop(arm.name, None)
        if att is not None:
            T = self.T_world_tool(arm) @ invert_transforms(att.T_object_tool)
            self.objects[att.object] = (att.kind, T)
            released = att.object
            # what the release pose follows from (for an independent re-check)
            self.releases[att.object] = {"arm": arm.name, "q_true": self._q_true.copy(), "base_true": self.pose_true.copy(),
                                         "T_object_tool": att.T_object_tool.copy(), "settle_dz": 0.0}
        return rec, released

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

    def close_gripper(self, arm, value: float, obj: str, T_object_tool, label: str) -> tuple[ExecutionRecord, dict]:
        """Close ``arm``'s gripper to ``value`` rad on object ``obj``, held with the grasp
        ``T_object_tool (4, 4)`` when the true tool pose is within the grasp tolerances.
        Returns the record and ``{"held", "position_error_m", "rotation_error_rad"}``."""
        arm = self._arm(arm)
        if obj not in self.objects:
            raise InvalidInput(f"object must be one of {sorted(self.objects)}, got {obj!r}")
        rec = self.move_joints({self.gripper_joint(arm): value}, self.config.gripper_time, label)
        kind, T_world_object = self.objects[obj]
        T_expected = T_world_object @ np.asarray(T_object_tool, dtype=float)
        dp, dr = pose_error(self.T_world_tool(arm), T_expected)
        held = dp <= self.config.grasp_position_tolerance and dr <= self.config.grasp_rotation_tolerance
        if held:
            self.attached[arm.name] = Attachment(obj, kind, arm.name, np.asarray(T_object_tool, dtype=float).copy())
            del self.objects[obj]
        return rec, {"held": bool(held), "position_error_m": dp, "rotation_error_rad": dr}

    # ----- summaries ---------------------------------------------------------------------
    def tracking_summary(self) -> dict:
        """Per joint: the largest and the RMS ``|demand - true|`` over every cycle run (rad or m)."""
        if self._count == 0:
            return {}
        rms = np.sqrt(self._sq / self._count)
        return {n: {"max": float(f"{self._max[i]:.4g}"), "rms": float(f"{rms[i]:.4g}")} for i, n in enumerate(self.names)}

    def close(self) -> None:
        self.controller.close()


# --------------------------------------------------------------------------------------------
# carried objects
# --------------------------------------------------------------------------------------------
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


def _coal_transform(T):
    import coal

    tf = coal.Transform3s()
    tf.setRotation(np.ascontiguousarray(T[:3, :3]))
    tf.setTranslation(np.ascontiguousarray(T[:3, 3]))
    return tf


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

    from cocoa_db.collision import CollisionChecker

    t0 = time.perf_counter()
    arm = robot.manipulator(plan.arm)
    shape = _shrunk_mesh_bvh(attachment.kind, shrink)
    T_tool_object = invert_transforms(attachment.T_object_tool)
    pts = plan.path.dense_points(step)
    qs = plan.full_configurations(pts)
    T_world_mount = plan.T_world_base @ robot.frame_poses(plan.q_rest, [arm.base_frame])[0]
    Ts_world_object = T_world_mount @ arm.fk(pts) @ T_tool_object
    req = coal.CollisionRequest()
    obstacle_shapes = [(o.name, o.coal_shape(), _coal_transform(o.T_world_obstacle)) for o in obstacles]
    checker = CollisionChecker(robot)
    skip = set(gripper_links)
    gobjs = robot.collision_model.geometryObjects
    links = [robot.model.frames[g.parentFrame].name for g in gobjs]
    p0, p1 = Ts_world_object[0, :3, 3], Ts_world_object[-1, :3, 3]
    for i, (q, T) in enumerate(zip(qs, Ts_world_object)):
        tf = _coal_transform(T)
        near_end = min(np.linalg.norm(T[:3, 3] - p0), np.linalg.norm(T[:3, 3] - p1)) <= endpoint_slack
        for name, s, tfo in ([] if near_end else obstacle_shapes):
            res = coal.CollisionResult()
            if coal.collide(shape, tf, s, tfo, req, res):
                return SweepCheck(False, len(qs), i, name, time.perf_counter() - t0)
        T_base_object = invert_transforms(plan.T_world_base) @ T
        tfb = _coal_transform(T_base_object)
        for k, (_, gshape, T_base_geom) in enumerate(checker.geometry_placements(q)):
            if links[k] in skip:
                continue
            res = coal.CollisionResult()
            if coal.collide(shape, tfb, gshape, _coal_transform(T_base_geom), req, res):
                return SweepCheck(False, len(qs), i, f"robot:{links[k]}", time.perf_counter() - t0)
    return SweepCheck(True, len(qs), -1, "", time.perf_counter() - t0)


def check_plan_or_raise(check: SweepCheck, what: str) -> None:
    if not check.clear:
        raise PlanningFailed(f"{what}: the carried object touches {check.touching} at sample {check.first} of "
                             f"{check.samples}", reason="carried_object_in_collision")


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

    from cocoa_db.collision import CollisionChecker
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
        tf = _coal_transform(T_base_object)
        if any(links[k] not in skip and coal.collide(shape, tf, s, _coal_transform(T), req, coal.CollisionResult())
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

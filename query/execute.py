"""Plans to the controller: the one bridge from the query layer's results to the simulated
fieldbus controller, used by the scenarios (:mod:`cocoa_db.query.scenarios`) and the runtime
service alike. No other module of the query layer imports ``cocoa_db.control`` or
``cocoa_db.fieldbus``.

:func:`build_simulation` puts a robot on one :class:`~cocoa_db.control.controller.Controller`
for every joint (CoCoA: 19 CiA 402 drives on EtherCAT, 6 Dynamixel servos); the
:class:`Simulation` executes on it:

- arm plans (:class:`~cocoa_db.query.arm_motion.ArmPlan`, :meth:`Simulation.execute_arm_plan`):
  the time-parameterised trajectory sampled at the controller's cycle, then a short hold so the
  joints settle;
- joint, torso and gripper moves (:meth:`~Simulation.move_joints`, :meth:`~Simulation.move_torso`,
  :meth:`~Simulation.move_gripper`): a quintic, rest to rest;
- navigation plans (:class:`~cocoa_db.query.navigation.NavigationPlan`,
  :meth:`~Simulation.execute_navigation_plan`) and base waypoints (:meth:`~Simulation.drive_base`):
  rest-to-rest steering and wheel trajectories for the 8 base axes
  (:func:`cocoa_db.control.base_drive.plan_base_trajectory`), driven as turns in place and
  straight drives where the navigation footprint checker certifies them
  (:func:`cocoa_db.control.base_drive.drive_waypoints`).

After every execution the base pose ``(x, y, yaw)`` is integrated from the wheel joint states of
the log (:func:`~cocoa_db.control.base_drive.odometry_from_joint_states`), twice: from the
positions the controller *measured* over the buses (the robot's own estimate, what the next query
is planned from: :meth:`~Simulation.measured_state`) and from the simulation's *true* joint
positions (the ground truth: :meth:`~Simulation.true_state`). Tool poses are forward kinematics of
joint states at a base pose, never the plan. Every execution returns an :class:`ExecutionRecord`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cocoa_db.control.base_drive import (
    BaseMotionLimits, drive_waypoints, odometry_from_joint_states, plan_base_trajectory,
)
from cocoa_db.control.controller import Controller, ControllerConfig, JointTrajectory
from cocoa_db.control.wheels import WheelBaseGeometry
from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.fieldbus.cia402 import Cw
from cocoa_db.spatial import BasePose, planar_transform
from cocoa_db.validate import check_positive

#: control cycles between two steps of the live odometry (:meth:`Simulation.live_state`): 50 ms at 1 kHz
#: (a step costs ~1 ms: every 10 cycles made a drive 1.85x slower in wall time)
LIVE_ODOMETRY_CYCLES = 50

__all__ = ["ExecutionConfig", "ExecutionRecord", "RobotState", "Simulation", "build_simulation"]


@dataclass(frozen=True)
class ExecutionConfig:
    """How plans are executed on the simulated controller."""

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
    #: the EtherCAT master: "sim" (in-process, default) or "soem:IFACE" (SOEM on that interface:
    #: `cocoa-db fieldbus emulate` or real drives on the other end)
    ethercat: str = "sim"
    #: network namespace to open the soem interface in (None: this process's own)
    netns: str | None = None
    #: the drives' sync-manager watchdog, s (default 0.1). On a wire, planning in this process can
    #: hold the GIL for a long C call (OMPL, coal) and delay the master's keep-alive: give more
    watchdog_timeout: float = 0.1

    def __post_init__(self):
        for name in ("cycle_time", "servo_period", "gripper_time", "torso_speed", "grasp_position_tolerance",
                     "grasp_rotation_tolerance", "watchdog_timeout"):
            check_positive(f"ExecutionConfig.{name}", getattr(self, name))
        check_positive("ExecutionConfig.settle_time", self.settle_time, strict=False)


@dataclass
class ExecutionRecord:
    """One execution on the controller: ``sim_time`` simulated s, ``wall_time`` s, and the largest
    tracking error ``|demand - true|`` of each moving joint (rad or m); ``joints`` the moving
    joints' names."""

    label: str
    sim_time: float
    wall_time: float
    max_tracking_error: dict
    joints: tuple

    def summary(self) -> dict:
        return {"label": self.label, "sim_time_s": round(self.sim_time, 4), "wall_time_s": round(self.wall_time, 4),
                "max_tracking_error": {k: float(f"{v:.3g}") for k, v in self.max_tracking_error.items()}}


@dataclass(frozen=True)
class RobotState:
    """The robot as measured (joint encoders over the buses, wheel odometry) or as it truly is:
    ``q (nv,)`` in ``joint_names`` order (rad or m) and the base pose."""

    joint_names: tuple
    q: np.ndarray
    base_pose: BasePose

    @property
    def T_world_base(self) -> np.ndarray:
        """``(4, 4)``."""
        return self.base_pose.T_world_base


def _wheel_geometry(robot) -> WheelBaseGeometry | None:
    """The robot's wheeled base, or None when it has none (the base then stays put)."""
    try:
        return WheelBaseGeometry.from_robot(robot)
    except RobotModelError:
        return None


class Simulation:
    """The robot on the simulated controller and its odometry (module docstring).

    ``robot``: a RobotModel; ``q0 (nv,)`` the initial configuration (every joint is put there
    before the segment starts, clipped into its limits); ``base_pose (3,)`` ``(x, y, yaw)`` where
    the base stands. The segment is brought to OP and every drive enabled on construction;
    :meth:`close` stops it.
    """

    def __init__(self, robot, q0, base_pose, config: ExecutionConfig = ExecutionConfig()):
        if not isinstance(config, ExecutionConfig):
            raise InvalidInput(f"config must be an ExecutionConfig, got {type(config).__name__}")
        self.robot = robot
        self.config = config
        self.names = tuple(robot.active_joint_names)
        q0 = np.clip(np.asarray(q0, dtype=float), robot.lower, robot.upper)
        ctl_cfg = ControllerConfig(cycle_time=config.cycle_time, servo_period=config.servo_period,
                                   watchdog_timeout=config.watchdog_timeout)
        self.controller = Controller(robot, ctl_cfg, q0=dict(zip(self.names, q0)), ethercat=config.ethercat,
                                     netns=config.netns)
        if tuple(self.controller.names) != self.names:  # pragma: no cover - the controller follows the model
            raise InvalidInput("the controller's joint order differs from the robot model's")
        self.controller.start()
        self.geometry = _wheel_geometry(robot)
        if self.geometry is not None:
            self._steer = [self.names.index(f"wheel_{n}_steer") for n in self.geometry.names]
            self._drive = [self.names.index(f"wheel_{n}_drive") for n in self.geometry.names]
        self.pose_measured = np.array(base_pose, dtype=float)   #: (3,) (x, y, yaw) from measured joint states
        self.pose_true = np.array(base_pose, dtype=float)       #: (3,) (x, y, yaw) from the true joint states
        self._q_true = q0.copy()
        self.records: list = []         #: [ExecutionRecord]
        self.sim_time = 0.0             #: simulated s, over every execution
        self.wall_time = 0.0            #: wall s, over every execution
        n = len(self.names)
        self._sq = np.zeros(n)
        self._count = 0
        self._max = np.zeros(n)
        self._live = None        # while a motion runs: what live_state() reads (another thread)
        self._live_base = None   # while a drive runs: its planned (t (T,), poses (T, 3))

    # ----- state -------------------------------------------------------------------------
    @property
    def q_measured(self) -> np.ndarray:
        """``(nv,)`` joint positions as the controller last measured them over the buses."""
        return self.controller.current_positions()

    @property
    def q_true(self) -> np.ndarray:
        """``(nv,)`` the simulation's true joint positions (ground truth)."""
        return self._q_true.copy()

    def measured_state(self) -> RobotState:
        """The joints as measured and the base pose the wheel odometry estimated."""
        return RobotState(self.names, self.q_measured, BasePose.from_array(self.pose_measured))

    def true_state(self) -> RobotState:
        """The true joints and base pose (ground truth)."""
        return RobotState(self.names, self.q_true, BasePose.from_array(self.pose_true))

    def live_state(self) -> dict:
        """The state while a motion runs, for a live view from another thread: ``q (nv,)`` as
        measured, ``base_pose (3,)`` (the odometry the control loop integrates every
        :data:`LIVE_ODOMETRY_CYCLES` cycles; the every-cycle odometry when the motion ends), and
        the demand: ``q_command (nv,)`` and ``base_command (3,)``, where the trajectory has the
        robot now; ``time`` (s, the controller's clock) is when all of it held: one snapshot taken
        by the control loop, so a reader that runs late never pairs a new time with an old pose.
        Between motions the demand is the measured state."""
        live = self._live
        if live is None:
            q, pose = self.controller.current_positions(), self.pose_measured.copy()
            return {"time": self.controller.time, "q": q, "base_pose": pose, "q_command": q.copy(),
                    "base_command": pose.copy()}
        t, q = live["t"], live["q"]
        traj = live["traj"]
        q_cmd = q.copy()
        for j, name in enumerate(traj.joint_names):
            q_cmd[self.names.index(name)] = np.interp(t, traj.times, traj.positions[:, j])
        pose = live["pose"]
        base_cmd = pose.copy()
        base = self._live_base
        if base is not None:
            base_cmd = np.array([np.interp(t, base[0], base[1][:, i]) for i in range(3)])
        return {"time": live["t0"] + t, "q": q.copy(), "base_pose": np.array(pose), "q_command": q_cmd,
                "base_command": base_cmd}

    def _live_odometry(self) -> None:
        """In the control loop: the measured joints and the odometry since the last call (a known
        simulated spacing, so a loaded machine does not coarsen it), for :meth:`live_state`."""
        live = self._live
        if live is None:
            return
        t = self.controller.time - live["t0"]
        if t <= live["t"]:
            return
        q = self.controller.current_positions()
        pose = live["pose"]
        if self.geometry is not None:
            pose = odometry_from_joint_states(self.geometry, np.vstack([live["q"][self._steer], q[self._steer]]),
                                              np.vstack([live["q"][self._drive], q[self._drive]]), t - live["t"],
                                              pose)[-1]
        self._live = {**live, "pose": pose, "q": q, "t": t}    # one reference swap: readers see a whole state

    def correct_odometry(self, base_pose) -> None:
        """Replace the odometry's estimate by ``base_pose (3,)`` ``(x, y, yaw)`` (a localization)."""
        self.pose_measured = BasePose.from_array(base_pose).as_array()

    def T_world_base(self, truth: bool = True) -> np.ndarray:
        """``(4, 4)`` the true (or odometry-estimated) base pose."""
        return planar_transform(*(self.pose_true if truth else self.pose_measured))

    def T_world_tool(self, arm, truth: bool = True) -> np.ndarray:
        """``(4, 4)`` the tool pose of ``arm`` by FK of the true (or measured) joint states at the
        true (or odometry-estimated) base pose."""
        arm = self._arm(arm)
        q = self._q_true if truth else self.q_measured
        return self.T_world_base(truth) @ self.robot.frame_poses(q, [arm.tool_frame])[0]

    def gripper_joint(self, arm) -> str:
        """The joint that opens and closes ``arm``'s gripper."""
        arm = self._arm(arm)
        names = tuple(getattr(arm, "gripper_joint_names", ()))
        if not names:
            raise InvalidInput(f"{arm.name} has no gripper joint")
        return names[0]

    def _arm(self, arm):
        return self.robot.manipulator(arm) if isinstance(arm, str) else arm

    # ----- execution ---------------------------------------------------------------------
    def execute(self, traj: JointTrajectory, label: str) -> ExecutionRecord:
        """Run a :class:`~cocoa_db.control.controller.JointTrajectory` and update the odometry."""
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
        self._live = {"t0": ctl.time, "traj": traj, "pose": self.pose_measured.copy(), "q": before_meas, "t": 0.0}
        try:
            log = ctl.execute(traj, monitor=self._live_odometry, monitor_every=LIVE_ODOMETRY_CYCLES)
        except BaseException:
            self._live = None
            raise
        wall = time.perf_counter() - t0
        self._q_true = log.true[-1].copy()
        err = np.abs(log.demand - log.true)
        self._sq += np.sum(err ** 2, axis=0)
        self._count += len(err)
        self._max = np.maximum(self._max, err.max(axis=0))
        self._integrate_odometry(log, before_true, before_meas)
        self._live = None    # after the odometry: a live view never sees the pose from before the motion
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
        dt = self.config.cycle_time
        for attr, rows, before in (("pose_true", log.true, before_true), ("pose_measured", log.actual, before_meas)):
            steer = np.vstack([before[self._steer], rows[:, self._steer]])
            wheel = np.vstack([before[self._drive], rows[:, self._drive]])
            poses = odometry_from_joint_states(self.geometry, steer, wheel, dt, getattr(self, attr))
            setattr(self, attr, poses[-1].copy())

    def execute_arm_plan(self, plan, label: str) -> ExecutionRecord:
        """Execute an :class:`~cocoa_db.query.arm_motion.ArmPlan` (its trajectory at the cycle
        rate, then ``settle_time`` of hold)."""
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

    def move_gripper(self, arm, value: float, label: str) -> ExecutionRecord:
        """Open or close ``arm``'s gripper to ``value`` rad in ``gripper_time``."""
        return self.move_joints({self.gripper_joint(arm): value}, self.config.gripper_time, label)

    def drive_base(self, waypoints, label: str, limits: BaseMotionLimits | None = None) -> ExecutionRecord:
        """Drive the base through ``waypoints (K, 3)`` ``[x, y, yaw]`` (straight segments, rest to
        rest) on the 8 base axes; the odometry follows from the joint states."""
        if self.geometry is None:
            raise InvalidInput("the robot has no wheeled base to drive")
        wp = np.asarray(waypoints, dtype=float)
        q = self.q_measured
        bt = plan_base_trajectory(wp, self.geometry, limits or BaseMotionLimits(), dt=self.config.cycle_time,
                                  steer0=q[self._steer])
        names = tuple(self.names[i] for i in self._steer) + tuple(self.names[i] for i in self._drive)
        pos = np.hstack([bt.steer, bt.wheel_angle + q[self._drive]])
        self._live_base = (bt.t, bt.poses)
        try:
            return self.execute(JointTrajectory(names, bt.t, pos), label)
        finally:
            self._live_base = None

    def execute_navigation_plan(self, plan, label: str, checker=None,
                                limits: BaseMotionLimits | None = None) -> tuple[ExecutionRecord, np.ndarray]:
        """Drive a :class:`~cocoa_db.query.navigation.NavigationPlan`: its waypoints as turns in
        place and straight drives where ``checker`` (the plan's
        :class:`~cocoa_db.query.navigation.FootprintChecker`) certifies them
        (:func:`~cocoa_db.control.base_drive.drive_waypoints`), else as planned. Returns the record
        and the waypoints driven ``(M, 3)``."""
        wp = plan.waypoints if checker is None else drive_waypoints(checker, plan.waypoints)
        return self.drive_base(wp, label, limits), np.asarray(wp, dtype=float)

    def request_quick_stop(self) -> None:
        """Ask every drive for a quick stop (CiA 402 controlword 0x02), from another thread while
        an execution runs: the controller's cycle loop sees the drives leave OPERATION ENABLED,
        stops every axis (``Controller.quick_stop``) and raises a
        :class:`~cocoa_db.errors.FieldbusFault`. Between executions it does nothing."""
        if self.controller.rx is not None:
            self.controller.rx["controlword"] = Cw.QUICK_STOP

    # ----- summaries ---------------------------------------------------------------------
    def tracking_summary(self) -> dict:
        """Per joint: the largest and the RMS ``|demand - true|`` over every cycle run (rad or m)."""
        if self._count == 0:
            return {}
        rms = np.sqrt(self._sq / self._count)
        return {n: {"max": float(f"{self._max[i]:.4g}"), "rms": float(f"{rms[i]:.4g}")} for i, n in enumerate(self.names)}

    def close(self) -> None:
        self.controller.close()


def build_simulation(robot, q0=None, base_pose=(0.0, 0.0, 0.0),
                     config: ExecutionConfig = ExecutionConfig()) -> Simulation:
    """A :class:`Simulation` of ``robot`` at ``q0 (nv,)`` (default: the model's neutral
    configuration, clipped into the limits) and ``base_pose (3,)`` ``(x, y, yaw)``, its
    controller started."""
    q0 = np.zeros(len(robot.active_joint_names)) if q0 is None else q0
    return Simulation(robot, q0, BasePose.from_array(base_pose).as_array(), config)

"""The joint controller: hands joint trajectories to the (simulated) fieldbuses.

``Controller(robot)`` builds the robot's drive system from its actuator file
(``robot/cocoa.actuators.yaml``: which bus, device and plant drive each joint), one bus
adapter per bus (:mod:`cocoa_db.control.buses`: start, write, cycle, read, quick stop,
close): the Bowden-cable arm joints, the torso and the wheel modules are CiA 402 drives
(EPOS3-like) on one EtherCAT line, in-process (``ethercat="sim"``) or through SOEM on a
network interface (``"soem:IFACE"``); the wrist and gripper joints are Dynamixel Protocol 1.0
servos driven through the real ``dynamixel-sdk``. :meth:`Controller.start` brings the segment
through INIT, PRE-OP (SDO configuration of modes, windows, limits, gains), SAFE-OP and OP
and enables every drive with the CiA 402 sequence; :meth:`Controller.execute` runs a
:class:`JointTrajectory` at the 1 kHz cycle, in Cyclic Synchronous Position (set-points
streamed every cycle) or Profile Position mode (one set-point per trajectory segment, with
the new-set-point handshake), sync-writing goal positions to the servos every
``servo_period``. It logs demand and actual per joint (:class:`ExecutionLog`).

Safety. Every target is checked against the joint limits before anything is sent: a
trajectory with one sample outside them is refused with :class:`~cocoa_db.errors.InvalidInput`
and never reaches the bus. During execution, a drive fault (following error, watchdog), a
working-counter mismatch on more than ``max_lost_frames`` consecutive cycles or a failed
servo transaction quick-stops every axis (controlword 0x02 to every drive, goal := present
position on every servo, cycling until the drives have stopped) and raises a
:class:`~cocoa_db.fieldbus.faults.BusFault` whose ``axis`` and ``cause`` name what failed;
the log up to the fault is attached as ``exc.log``.

Simulation time is advanced only by the bus cycles: runs are deterministic and faster than
real time (see benchmarks/fieldbus.py). The controller code is the same whatever the buses:
each cycle, every adapter writes its outputs, cycles, then reads and checks its answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping, Sequence

import numpy as np

from cocoa_db import accel
from cocoa_db.control.actuators import actuators_of
from cocoa_db.control.buses import ADAPTERS, BusAdapter, adapter_for_plant, ethercat_drives
from cocoa_db.control.joint_plant import JointPlantConfig
from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.dynamixel import ServoMechanics
from cocoa_db.fieldbus.faults import BusFault
from cocoa_db.validate import check_fields, check_int, check_number

#: the most memory one execution may allocate for its per-cycle arrays [bytes]: the resampled
#: demand and the log's demand, actual, motor and true columns, cycles x joints x 8 bytes each
#: (25 joints at 1 kHz: ~1 MB per simulated second, so about 500 s of motion)
MAX_EXECUTION_BYTES = 512 * 2**20
#: per-cycle (cycles, joints) float64 arrays one execution holds (resample + the log's four)
_ARRAYS_PER_CYCLE = 6
#: a quintic rest-to-rest move over d in T: peak speed 15/8 d/T, peak acceleration 10/sqrt(3) d/T^2
_QUINTIC_PEAK_SPEED, _QUINTIC_PEAK_ACCEL = 1.875, 10.0 / math.sqrt(3.0)

#: joint kinds (plants) per bus, from the adapters
ETHERCAT_KINDS = ADAPTERS["ethercat"].PLANTS
SERVO_KINDS = ADAPTERS["dynamixel"].PLANTS


@dataclass(frozen=True)
class JointSpec:
    """One actuated joint as the controller needs it."""

    #: joint name
    name: str
    #: the plant behind the drive: "bowden", "servo", "torso", "wheel_steer", "wheel_drive", or
    #: "other" (any other joint of a URDF: an EtherCAT drive with a geared motor, no cable, no joint sensor)
    kind: str
    #: lower position limit [rad] or [m] (-inf for a continuous joint)
    lower: float
    #: upper position limit [rad] or [m]
    upper: float
    #: velocity limit [rad/s] or [m/s]
    velocity_limit: float
    #: effort limit [Nm] or [N]
    effort_limit: float
    #: the bus (a key of cocoa_db.control.buses.ADAPTERS: "ethercat", "dynamixel"); "" = the
    #: first bus whose adapter drives this kind
    bus: str = ""
    #: the device's id on its bus (Dynamixel: 1-253); 0 = none (EtherCAT: the line order), or
    #: the lowest free id
    bus_id: int = 0

    def __post_init__(self):
        kinds = tuple(p for cls in ADAPTERS.values() for p in cls.PLANTS)
        if self.kind not in kinds:
            raise InvalidInput(f"JointSpec.kind of {self.name!r} must be one of {kinds}, got {self.kind!r}")
        if not self.lower < self.upper:
            raise InvalidInput(f"JointSpec {self.name!r}: lower ({self.lower}) must be < upper ({self.upper})")
        if not self.velocity_limit > 0 or not self.effort_limit > 0:
            raise InvalidInput(f"JointSpec {self.name!r}: velocity and effort limits must be > 0")
        bus = self.bus or adapter_for_plant(self.kind)
        if bus not in ADAPTERS or self.kind not in ADAPTERS[bus].PLANTS:
            raise InvalidInput(f"JointSpec {self.name!r}: bus {self.bus!r} must be one of {list(ADAPTERS)} and drive "
                               f"kind {self.kind!r}")
        object.__setattr__(self, "bus", bus)
        check_int(f"JointSpec.bus_id of {self.name!r}", self.bus_id, low=0, high=253)


def joint_specs_from_robot(robot) -> tuple[JointSpec, ...]:
    """The controller's view of a robot model (``active_joint_names``, limits), each joint's
    kind, bus and bus id from the robot's actuator file
    (:func:`cocoa_db.control.actuators.actuators_of`)."""
    names = tuple(robot.active_joint_names)
    acts = actuators_of(robot)
    lo, hi = np.asarray(robot.lower, dtype=float), np.asarray(robot.upper, dtype=float)
    vel, eff = np.asarray(robot.velocity_limit, dtype=float), np.asarray(robot.effort_limit, dtype=float)
    return tuple(JointSpec(n, acts.kind(n), float(lo[i]), float(hi[i]), float(vel[i]), float(eff[i]),
                           acts.by_joint[n].bus, acts.by_joint[n].bus_id) for i, n in enumerate(names))


@dataclass(frozen=True)
class ControllerConfig:
    """How the controller drives the buses. Joint units "u": rad, or m for the torso."""

    #: EtherCAT cycle and SYNC0 period [s]; 1 ms (Table 1: 1 kHz)
    cycle_time: float = 1e-3
    #: "csp" (set-point every cycle) or "ppm" (one profile set-point per trajectory segment)
    mode: str = "csp"
    #: cable joints: dual loop (joint sensor + motor encoder) rather than single loop
    dual_loop: bool = True
    #: cable-joint position-loop bandwidth in single loop [rad/s]
    bandwidth_single: float = 60.0
    #: cable-joint position-loop bandwidth in dual loop [rad/s]
    bandwidth_dual: float = 50.0
    #: torso and wheel position-loop bandwidth [rad/s]
    bandwidth_base: float = 40.0
    #: following-error window (0x6065) on the joint side [u]
    following_error_window: float = 0.1
    #: position window (0x6067) for "target reached" [u]
    position_window: float = 0.002
    #: position window time (0x6068) [s]
    position_window_time: float = 0.01
    #: quick-stop deceleration (0x6085), joint side [u/s^2]
    quick_stop_deceleration: float = 20.0
    #: PPM profile acceleration and deceleration, joint side [u/s^2]
    profile_acceleration: float = 20.0
    #: the joint acceleration move_to's quintic may ask for (the URDF has no acceleration limits) [u/s^2]
    max_acceleration: float = 20.0
    #: sync-manager watchdog of every slave [s]
    watchdog_timeout: float = 0.1
    #: consecutive working-counter mismatches tolerated before quick stop [-]
    max_lost_frames: int = 3
    #: Dynamixel bus period: goal SYNC_WRITE and present-position reads [s]
    servo_period: float = 0.01
    #: "loopback" (in-process PortHandler) or "pty" (the SDK on a pseudo-terminal)
    servo_transport: str = "loopback"
    #: servo compliance margin (both directions) [position units]
    servo_margin: int = 1
    #: servo compliance slope (both directions) [position units]
    servo_slope: int = 32
    #: servo punch [0-1023]
    servo_punch: int = 32
    #: mechanics integration steps per cycle [-]
    plant_substeps: int = 1
    #: cable elasticity on (off: the cable is 100x stiffer) [-]
    elasticity: bool = True
    #: gearhead/cable backlash on [-]
    backlash: bool = True
    #: on a wire (ethercat="soem:IFACE"): hold the cycle time by the wall clock, as real drives
    #: need; off, the emulator's mechanics advance one cycle per frame as fast as it answers [-]
    paced: bool = False

    def __post_init__(self):
        check_fields(self, ("cycle_time", "bandwidth_single", "bandwidth_dual", "bandwidth_base", "following_error_window",
                            "position_window", "quick_stop_deceleration", "profile_acceleration", "max_acceleration",
                            "watchdog_timeout", "servo_period"), check_number, positive=True)
        if not isinstance(self.position_window_time, (int, float)) or not 0 <= self.position_window_time < 65.535:
            raise InvalidInput(f"ControllerConfig.position_window_time must be in [0, 65.535) s, got {self.position_window_time!r}")
        if self.mode not in ("csp", "ppm"):
            raise InvalidInput(f"ControllerConfig.mode must be 'csp' or 'ppm', got {self.mode!r}")
        if self.servo_transport not in ("loopback", "pty"):
            raise InvalidInput(f"ControllerConfig.servo_transport must be 'loopback' or 'pty', got {self.servo_transport!r}")
        for name, lo, hi in (("max_lost_frames", 0, 1000), ("servo_margin", 0, 255), ("servo_slope", 1, 254),
                             ("servo_punch", 0, 1023), ("plant_substeps", 1, 100)):
            check_int(f"ControllerConfig.{name}", getattr(self, name), low=lo, high=hi)
        for name in ("dual_loop", "elasticity", "backlash", "paced"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInput(f"ControllerConfig.{name} must be a bool, got {getattr(self, name)!r}")
        ratio = self.servo_period / self.cycle_time
        if abs(ratio - round(ratio)) > 1e-9:
            raise InvalidInput(f"ControllerConfig.servo_period ({self.servo_period} s) must be a multiple of cycle_time ({self.cycle_time} s)")

    def replace(self, **changes) -> "ControllerConfig":
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        vals.update(changes)
        return ControllerConfig(**vals)


def _ethercat_choice(ethercat) -> str:
    """Validate the ``ethercat`` choice: ``"sim"`` or ``"soem:IFACE"``."""
    if ethercat == "sim" or (isinstance(ethercat, str) and ethercat.startswith("soem:") and len(ethercat) > 5):
        return ethercat
    raise InvalidInput(f"ethercat must be 'sim' (the in-process segment) or 'soem:IFACE' (SOEM on a network interface), "
                       f"got {ethercat!r}")


@dataclass(frozen=True)
class JointTrajectory:
    """Joint positions over time for some joints (the rest hold where they are).

    ``joint_names`` (J,), ``times`` (T,) strictly increasing [s] from 0, ``positions`` (T, J) [u].
    """

    joint_names: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray

    def __post_init__(self):
        names = tuple(self.joint_names)
        object.__setattr__(self, "joint_names", names)
        t = np.asarray(self.times, dtype=np.float64)
        q = np.asarray(self.positions, dtype=np.float64)
        if t.ndim != 1 or t.size < 2:
            raise InvalidInput(f"times must have shape (T,) with T >= 2, got {t.shape}")
        if q.shape != (t.size, len(names)):
            raise InvalidInput(f"positions must have shape (T, J) = ({t.size}, {len(names)}), got {q.shape}")
        if not np.all(np.isfinite(t)) or not np.all(np.isfinite(q)):
            raise InvalidInput("times and positions must be finite")
        if np.any(np.diff(t) <= 0) or t[0] < 0:
            raise InvalidInput(f"times must start at >= 0 and increase strictly, got {t[:5]}...")
        if len(set(names)) != len(names):
            raise InvalidInput(f"joint_names must be distinct, got {names}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", q)

    @classmethod
    def of(cls, traj, *, rate: float = 1000.0) -> "JointTrajectory":
        """Accept a :class:`JointTrajectory`, anything with ``joint_names``, ``times`` and
        ``positions``, or a :class:`cocoa_db.trajectory.Trajectory` (``names``, ``t``, ``q``;
        sampled exactly at ``rate`` [Hz] with its ``at_rate``)."""
        if isinstance(traj, cls):
            return traj
        if all(hasattr(traj, a) for a in ("joint_names", "times", "positions")):
            return cls(tuple(traj.joint_names), traj.times, traj.positions)
        if all(hasattr(traj, a) for a in ("names", "t", "q")):
            names = tuple(traj.names)
            if not names:
                raise InvalidInput("a cocoa_db.trajectory.Trajectory needs joint names (names=...) to be executed")
            if hasattr(traj, "at_rate"):
                pts = traj.at_rate(rate)
                return cls(names, pts.t, pts.q)
            return cls(names, traj.t, traj.q)
        raise InvalidInput(f"trajectory must have joint_names, times and positions (or names, t, q), got {type(traj).__name__}")


@dataclass
class ExecutionLog:
    """What the controller sent and measured, one row per cycle.

    ``t`` (T,) [s]; ``demand`` (T, J) the set-point sent; ``actual`` (T, J) the position read
    back over the bus (joint sensor for cable joints, motor encoder through the gear for the
    other drives, present position for servos, held between servo reads); ``motor`` (T, J)
    the motor-encoder position on the joint side (NaN for servos); ``true`` (T, J) the
    simulated joint position (ground truth, not visible to a real controller).
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    demand: np.ndarray
    actual: np.ndarray
    motor: np.ndarray
    true: np.ndarray

    def column(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise InvalidInput(f"no joint named {name!r} in the log; joints are {self.joint_names}") from None

    def error(self, name: str, *, truth: bool = True) -> np.ndarray:
        """Tracking error ``demand - position`` (T,) of one joint (true or measured position)."""
        j = self.column(name)
        return self.demand[:, j] - (self.true[:, j] if truth else self.actual[:, j])

    def rms_error(self, name: str, *, truth: bool = True) -> float:
        """RMS tracking error of one joint [u]."""
        e = self.error(name, truth=truth)
        return float(np.sqrt(np.mean(e**2)))

    def rms_percent(self, name: str, *, truth: bool = True) -> float:
        """RMS tracking error as a % of the demand's peak-to-peak range."""
        d = self.demand[:, self.column(name)]
        span = float(np.ptp(d))
        return 100.0 * self.rms_error(name, truth=truth) / span if span > 0 else float("nan")

    def truncated(self, n: int) -> "ExecutionLog":
        return ExecutionLog(self.joint_names, self.t[:n], self.demand[:n], self.actual[:n], self.motor[:n], self.true[:n])


class Controller:
    """Drives ``robot``'s joints over its fieldbuses, one :mod:`bus adapter <cocoa_db.control.buses>`
    per bus: the EtherCAT line (in-process ``"sim"``, or SOEM on a wire ``"soem:IFACE"``) and the
    Dynamixel servo bus.

    ``robot``: a robot model (``active_joint_names``, ``lower``, ``upper``,
    ``velocity_limit``, ``effort_limit``, and its actuator file or ``joint_kind``) or a sequence
    of :class:`JointSpec`. ``plant``: per-joint :class:`JointPlantConfig` overrides; ``q0``:
    initial joint positions by name (default: 0 clipped into the limits). On a wire the drives
    are where they are: a ``q0`` given for an EtherCAT joint is checked against what the bus
    measures at :meth:`start`. ``netns``: open the ``soem`` interface inside this network
    namespace.
    """

    def __init__(self, robot, config: ControllerConfig | None = None, *, plant: Mapping[str, JointPlantConfig] | None = None,
                 servo_mechanics: ServoMechanics | None = None, q0: Mapping[str, float] | None = None,
                 ethercat: str = "sim", netns: str | None = None):
        self.config = config or ControllerConfig()
        if not isinstance(self.config, ControllerConfig):
            raise InvalidInput(f"config must be a ControllerConfig, got {type(self.config).__name__}")
        specs = tuple(robot) if isinstance(robot, (list, tuple)) else joint_specs_from_robot(robot)
        if not specs or not all(isinstance(s, JointSpec) for s in specs):
            raise InvalidInput("robot must be a robot model or a non-empty sequence of JointSpec")
        self.specs = specs
        self.names = tuple(s.name for s in specs)
        self.lower = np.array([s.lower for s in specs])
        self.upper = np.array([s.upper for s in specs])
        plant = dict(plant or {})
        unknown = set(plant) - set(self.names)
        if unknown:
            raise InvalidInput(f"plant overrides name unknown joints {sorted(unknown)}")
        q0 = dict(q0 or {})
        if set(q0) - set(self.names):
            raise InvalidInput(f"q0 names unknown joints {sorted(set(q0) - set(self.names))}")
        self._q0_given = tuple(q0)
        self.q0 = np.array([float(q0.get(n, min(max(0.0, s.lower), s.upper))) for n, s in zip(self.names, specs)])
        bad = (self.q0 < self.lower) | (self.q0 > self.upper)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise InvalidInput(f"q0[{self.names[j]!r}] = {self.q0[j]} is outside [{self.lower[j]}, {self.upper[j]}]")
        self.ethercat = _ethercat_choice(ethercat)
        self.buses: list[BusAdapter] = []  #: one adapter per bus, in :data:`ADAPTERS` order
        for bus, adapter in ADAPTERS.items():
            idx = np.array([i for i, s in enumerate(specs) if s.bus == bus], dtype=np.int64)
            if len(idx):
                self.buses.append(adapter.for_controller(
                    [specs[i] for i in idx], idx, self.q0[idx], self.config, ethercat=self.ethercat, netns=netns,
                    plant=plant, servo_mechanics=servo_mechanics))
        self._tolerance = np.zeros(len(specs))
        for b in self.buses:
            self._tolerance[b.idx] = b.start_tolerance
        self.started = False

    # ----------------------------------------------------------------------------------
    def bus(self, name: str) -> BusAdapter:
        """The adapter of bus ``name`` (``"ethercat"``, ``"dynamixel"``)."""
        for b in self.buses:
            if b.BUS == name:
                return b
        raise InvalidInput(f"the robot has no joint on bus {name!r}; its buses are {[b.BUS for b in self.buses]}")

    def _indices(self, name: str) -> np.ndarray:
        return next((b.idx for b in self.buses if b.BUS == name), np.zeros(0, dtype=np.int64))

    @property
    def ec_idx(self) -> np.ndarray:
        """``(E,)`` indices of the joints on EtherCAT, in line order."""
        return self._indices("ethercat")

    @property
    def servo_idx(self) -> np.ndarray:
        """``(S,)`` indices of the joints on the Dynamixel bus."""
        return self._indices("dynamixel")

    @property
    def master(self):
        """The EtherCAT master (in-process ``Master`` or ``SoemMaster``)."""
        return self.bus("ethercat").master

    @property
    def rx(self):
        """The EtherCAT drives' outputs (structured view of the process image), None before start."""
        return next((b.rx for b in self.buses if b.BUS == "ethercat"), None)

    @property
    def time(self) -> float:
        """The clock of the first bus [s]: the EtherCAT master's cycles (simulated time in-process)."""
        return self.buses[0].time

    def start(self) -> None:
        """Bring every bus up (EtherCAT: OP and every drive enabled; servos: pinged, torque on);
        on a wire, check that the drives are where ``q0`` said."""
        accel.warm_up()   # the kernels compiled before the first cycle, not during it
        for b in self.buses:
            b.start(self._tick)
        self.started = True
        self._check_start()

    def _check_start(self) -> None:
        given = [self.names.index(n) for n in self._q0_given]
        if self.ethercat == "sim" or not given:
            return
        here = self.current_positions()
        off = [i for i in given if i in set(self.ec_idx) and abs(here[i] - self.q0[i]) > self._tolerance[i]]
        if off:
            i = off[0]
            raise BusFault(f"{self.names[i]!r} is at {here[i]:.4g} on the wire, not at the q0 = {self.q0[i]:.4g} asked for "
                           f"(start the emulator there, e.g. `cocoa-db fieldbus emulate --start ...`, or move the robot)",
                           axis=self.names[i], cause="start")

    def _tick(self) -> None:
        """One cycle of every bus (nothing sent but what the outputs hold)."""
        for b in self.buses:
            b.cycle()

    # ----------------------------------------------------------------------------------
    def check_limits(self, names: Sequence[str], positions: np.ndarray) -> None:
        """Refuse (InvalidInput) any position outside its joint's limits: ``positions`` (T, J)."""
        idx = [self.names.index(n) for n in names]
        lo, hi = self.lower[idx], self.upper[idx]
        bad = (positions < lo) | (positions > hi)
        if bad.any():
            t, j = (int(v) for v in np.argwhere(bad)[0])
            raise InvalidInput(
                f"target for {names[j]!r} at sample {t} is {positions[t, j]:.6g}, outside its limits "
                f"[{lo[j]:.6g}, {hi[j]:.6g}]; refused before reaching the bus"
            )

    def current_positions(self) -> np.ndarray:
        """Positions of every joint ``(J,)`` as last measured over the buses."""
        q = np.empty(len(self.names))
        for b in self.buses:
            q[b.idx] = b.positions()
        return q

    def _hold_positions(self) -> np.ndarray:
        """Where joints that a trajectory does not command are held: where they are measured, except
        that a joint resting at a limit and read just past it (by less than its start tolerance:
        sensor resolution, cable stretch) is held at the limit, not refused."""
        q = self.current_positions()
        for i, s in enumerate(self.specs):
            tol = self._start_tolerance(i)
            if s.lower - tol <= q[i] < s.lower:
                q[i] = s.lower
            elif s.upper < q[i] <= s.upper + tol:
                q[i] = s.upper
        return q

    def resample(self, traj: JointTrajectory) -> tuple[np.ndarray, np.ndarray]:
        """Demand for every joint at every cycle: ``(t (K,), q (K, J))``; joints not in the
        trajectory hold their current position; linear interpolation between samples."""
        dt = self.config.cycle_time
        k = int(math.floor(traj.times[-1] / dt + 1e-9)) + 1
        t = np.arange(k) * dt
        q = np.tile(self._hold_positions(), (k, 1))
        for j, name in enumerate(traj.joint_names):
            col = self.names.index(name)
            q[:, col] = np.interp(t, traj.times, traj.positions[:, j])
        return t, q

    def execute(self, trajectory, *, monitor=None, monitor_every: int = 10) -> ExecutionLog:
        """Run ``trajectory`` (a :class:`JointTrajectory` or anything with ``joint_names``,
        ``times``, ``positions``) and return the log. Raises InvalidInput before sending
        anything if a sample is outside the joint limits, BusFault on a fault. ``monitor()``,
        if given, is called in the control loop every ``monitor_every`` cycles (a live view's
        odometry: it reads :meth:`current_positions` at a known simulated spacing)."""
        if monitor is not None:
            monitor_every = check_int("monitor_every", monitor_every, low=1)
        if not self.started:
            raise InvalidInput("Controller.start() must be called before execute()")
        traj = JointTrajectory.of(trajectory, rate=1.0 / self.config.cycle_time)
        self._check_length("the trajectory's duration", float(traj.times[-1]))
        unknown = [n for n in traj.joint_names if n not in self.names]
        if unknown:
            raise InvalidInput(f"trajectory names unknown joints {unknown}; joints are {self.names}")
        self.check_limits(traj.joint_names, traj.positions)
        here = self.current_positions()
        idx = [self.names.index(n) for n in traj.joint_names]
        jump = np.abs(traj.positions[0] - here[idx])
        tol = self._tolerance[idx]
        if np.any(jump > tol):
            j = int(np.argmax(jump - tol))
            raise InvalidInput(
                f"trajectory starts {traj.joint_names[j]!r} at {traj.positions[0, j]:.6g} but the joint is at "
                f"{here[idx[j]]:.6g} (more than {tol[j]:.3g} away); move there first (Controller.move_to)"
            )
        t, q = self.resample(traj)
        self.check_limits(self.names, q)
        samples = np.tile(here, (len(traj.times), 1))  # profile modes: the trajectory's own samples
        samples[:, idx] = traj.positions
        for b in self.buses:
            b.prepare(t, q[:, b.idx], traj.times, samples[:, b.idx])
        return self._loop(t, q, monitor, monitor_every)

    def _loop(self, t: np.ndarray, q: np.ndarray, monitor=None, monitor_every: int = 10) -> ExecutionLog:
        nan = np.full(q.shape, np.nan)
        log = ExecutionLog(self.names, t, q, nan.copy(), nan.copy(), nan.copy())
        buses = self.buses
        k = 0
        try:
            for k in range(len(t)):
                for b in buses:
                    b.write(k)
                for b in buses:
                    b.cycle()
                for b in buses:
                    b.read(k)
                if monitor is not None and k % monitor_every == monitor_every - 1:
                    monitor()
        except BusFault as exc:
            for b in buses:
                b.record(log, k)
            exc.log = log.truncated(k)
            self.quick_stop()
            raise
        for b in buses:
            b.record(log, len(t))
        return log

    # ----------------------------------------------------------------------------------
    def request_quick_stop(self) -> None:
        """From another thread while an execution runs: every bus stops it at its next cycle
        (the drives leave OPERATION ENABLED), :meth:`quick_stop` follows and the execution
        raises a :class:`~cocoa_db.fieldbus.faults.BusFault`."""
        for b in self.buses:
            b.request_quick_stop()

    def quick_stop(self, *, max_cycles: int = 2000) -> None:
        """Quick-stop every drive (controlword 0x02) and hold every servo where it is; cycle
        until every drive reports (over the bus) that it is stopped and no longer enabled, or
        for ``max_cycles`` (with a dead bus the drives' watchdogs stop them meanwhile)."""
        pending = [b for b in self.buses if b.quick_stop()]
        if not pending:
            return
        for _ in range(max_cycles):
            self._tick()
            if all(b.stopped() for b in pending):
                break

    def recover(self) -> None:
        """After a fault: acknowledge slave errors, return to OP, fault-reset and re-enable."""
        for b in self.buses:
            b.recover(self._tick)

    def _start_tolerance(self, i: int) -> float:
        return float(self._tolerance[i])

    def _check_length(self, name: str, seconds: float) -> None:
        """Refuse (InvalidInput naming ``name``) a motion whose per-cycle arrays would pass
        :data:`MAX_EXECUTION_BYTES`."""
        cycles = seconds / self.config.cycle_time + 1
        need = cycles * len(self.names) * 8 * _ARRAYS_PER_CYCLE
        if need > MAX_EXECUTION_BYTES:
            most = (MAX_EXECUTION_BYTES / (len(self.names) * 8 * _ARRAYS_PER_CYCLE) - 1) * self.config.cycle_time
            raise InvalidInput(f"{name} = {seconds:g} s would need {need / 2**20:,.0f} MiB of per-cycle arrays for "
                               f"{len(self.names)} joints at {self.config.cycle_time:g} s cycles; at most {most:,.1f} s "
                               f"(MAX_EXECUTION_BYTES = {MAX_EXECUTION_BYTES / 2**20:,.0f} MiB) per execution")

    def min_move_duration(self, targets: Mapping[str, float]) -> tuple[float, str]:
        """``(seconds, why)``: the shortest quintic :meth:`move_to` to ``targets`` that stays within
        every joint's velocity limit and ``config.max_acceleration``, and the joint and limit that set it."""
        names, q1, q0 = self._move_targets(targets)
        best, why = 0.0, "no motion"
        a_max = self.config.max_acceleration
        for n, d in zip(names, np.abs(q1 - q0)):
            v_max = self.specs[self.names.index(n)].velocity_limit
            t_v, t_a = _QUINTIC_PEAK_SPEED * d / v_max, math.sqrt(_QUINTIC_PEAK_ACCEL * d / a_max)
            if max(t_v, t_a) > best:
                best = max(t_v, t_a)
                why = (f"{n!r} moves {d:.4g} u: its velocity limit {v_max:g} u/s" if t_v >= t_a else
                       f"{n!r} moves {d:.4g} u: max_acceleration {a_max:g} u/s^2")
        return best, why

    def _move_targets(self, targets: Mapping[str, float]) -> tuple[tuple, np.ndarray, np.ndarray]:
        """``(names, q1, q0)`` of a move: the named joints, their checked targets and where they are."""
        if not isinstance(targets, Mapping) or not targets:
            raise InvalidInput(f"targets must be a non-empty mapping of joint name -> position, got {targets!r}")
        names = tuple(targets)
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise InvalidInput(f"move_to names unknown joints {unknown}")
        q1 = np.array([check_number(f"targets[{n!r}]", targets[n]) for n in names])
        self.check_limits(names, q1[None, :])
        return names, q1, self.current_positions()[[self.names.index(n) for n in names]]

    def move_to(self, targets: Mapping[str, float], duration: float) -> ExecutionLog:
        """Move the named joints to ``targets`` [u] along a quintic (rest to rest) in ``duration`` [s].
        A duration shorter than :meth:`min_move_duration` (the velocity and acceleration limits) or
        longer than :data:`MAX_EXECUTION_BYTES` allows is refused with :class:`InvalidInput`."""
        duration = check_number("duration", duration, positive=True, unit="s")
        self._check_length("duration", duration)
        names, q1, q0 = self._move_targets(targets)
        shortest, why = self.min_move_duration(targets)
        if duration < shortest * (1 - 1e-9):
            raise InvalidInput(f"duration = {duration:g} s is too short for this move: at least {shortest:.4g} s "
                               f"({why})")
        n = max(int(round(duration / 0.01)), 2) + 1
        t = np.linspace(0.0, duration, n)
        s = t / duration
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        return self.execute(JointTrajectory(names, t, q0 + np.outer(blend, q1 - q0)))

    def hold(self, seconds: float) -> ExecutionLog:
        """Hold every joint where it is for ``seconds`` (> 0, within :data:`MAX_EXECUTION_BYTES`)."""
        seconds = check_number("seconds", seconds, positive=True, unit="s")
        self._check_length("seconds", seconds)
        q = self.current_positions()
        return self.execute(JointTrajectory(self.names, np.array([0.0, seconds]), np.vstack([q, q])))

    def close(self) -> None:
        """Disable the drives, release the servos, take the segment to INIT, close the ports."""
        errors = []
        for b in self.buses:  # every bus is closed, whatever another one raised
            try:
                b.close(self._tick if self.started else None)
            except Exception as exc:  # noqa: BLE001 - re-raised below
                errors.append(exc)
        self.started = False
        if errors:
            raise errors[0]

    def __enter__(self) -> "Controller":
        if not self.started:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reference_input(kind: str, spec: JointSpec, *, q0: float | None = None, duration: float | None = None) -> JointTrajectory:
    """The test inputs of Figs. 3.8-3.21 for one joint, as a :class:`JointTrajectory`.

    ``kind``: ``"step"`` (hold 0.1 s, then a step of 1 rad, or 90 deg for a servo joint, as in
    Fig. 3.19, shrunk to fit the limits), ``"ramp"`` (hold, then 0.5 rad/s, or half the
    velocity limit if lower, for 1.5 s, then hold) or ``"trajectory"`` (a smooth planner-like
    motion: quintic rest-to-rest segments through four waypoints spanning 60 % of the range,
    1 s each or longer to stay within 80 % of the velocity limit). ``q0``: start position
    (default: the middle of the limits); ``duration``: total length [s].
    """
    if not isinstance(spec, JointSpec):
        raise InvalidInput(f"spec must be a JointSpec, got {type(spec).__name__}")
    if duration is not None:
        duration = check_number("duration", duration, positive=True, unit="s")
    lo, hi = spec.lower, spec.upper
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = -math.pi, math.pi
    q0 = 0.5 * (lo + hi) if q0 is None else check_number("q0", q0)
    if not lo <= q0 <= hi:
        raise InvalidInput(f"q0 = {q0} is outside the limits [{lo}, {hi}] of {spec.name!r}")
    span = hi - lo
    if kind == "step":
        amp = (math.pi / 2 if spec.kind in SERVO_KINDS else 1.0)
        amp = min(amp, 0.45 * span) if q0 + min(amp, 0.45 * span) <= hi else -min(amp, 0.45 * span)
        T = duration or max(1.5, 0.6 + 1.5 * abs(amp) / spec.velocity_limit)
        t = np.array([0.0, 0.1, 0.101, T])
        q = np.array([q0, q0, q0 + amp, q0 + amp])
    elif kind == "ramp":
        rate = min(0.5, 0.5 * spec.velocity_limit)
        ramp_t = 1.5
        d = rate * ramp_t
        if q0 + d > hi:
            d = -d
        T = duration or 2.5
        t = np.array([0.0, 0.2, 0.2 + ramp_t, T])
        q = np.array([q0, q0, q0 + d, q0 + d])
    elif kind == "trajectory":
        way = q0 + 0.3 * span * np.array([0.0, 0.8, -0.4, 0.6, 0.0]) * (0.2 if spec.kind == "torso" else 1.0)
        way = np.clip(way, lo, hi)
        # 1 s per segment, longer where the quintic's peak speed 1.875 d / T would pass 80 % of the limit
        seg = max(1.0, 1.875 * float(np.abs(np.diff(way)).max()) / (0.8 * spec.velocity_limit))
        n = 50
        ts, qs = [0.0], [way[0]]
        for i in range(len(way) - 1):
            s = np.linspace(0.0, 1.0, n + 1)[1:]
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5
            ts.extend(i * seg + s * seg)
            qs.extend(way[i] + blend * (way[i + 1] - way[i]))
        t, q = np.array(ts), np.array(qs)
        if duration is not None and duration > t[-1]:
            t, q = np.append(t, duration), np.append(q, q[-1])
    else:
        raise InvalidInput(f"kind must be 'step', 'ramp' or 'trajectory', got {kind!r}")
    return JointTrajectory((spec.name,), t, q[:, None])


__all__ = [
    "MAX_EXECUTION_BYTES",
    "reference_input",
    "ETHERCAT_KINDS",
    "SERVO_KINDS",
    "JointSpec",
    "joint_specs_from_robot",
    "ControllerConfig",
    "JointTrajectory",
    "ExecutionLog",
    "Controller",
    "ethercat_drives",
]

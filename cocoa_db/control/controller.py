"""The joint controller: hands joint trajectories to the (simulated) fieldbuses.

``Controller(robot)`` builds the robot's drive system from its joint kinds: the Bowden-cable
arm joints, the torso and the wheel modules are CiA 402 drives (EPOS3-like) on one EtherCAT
segment, the wrist and gripper joints are Dynamixel Protocol 1.0 servos on a serial bus
driven through the real ``dynamixel-sdk``. :meth:`Controller.start` brings the segment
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
real time (see benchmarks/fieldbus.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping, Sequence

import numpy as np

from cocoa_db.control.actuators import actuators_of
from cocoa_db.control.joint_plant import JointPlant, JointPlantConfig, default_plant_config, tune_gains
from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.cia402 import ERROR_COMMUNICATION, ERROR_FOLLOWING, ERROR_TEXT, GAIN_NAMES, Cw, DriveAxis, DriveBank, Mode
from cocoa_db.fieldbus.dynamixel import (
    DynamixelBus,
    LoopbackPort,
    PtyServoBus,
    ServoChain,
    ServoMechanics,
    angle_of_units,
    units_of_angle,
)
from cocoa_db.fieldbus.ethercat import AlState, CycleResult, Master, Segment
from cocoa_db.fieldbus.faults import BusFault, DriveFault, ServoFault
from cocoa_db.validate import check_fields, check_int, check_number

ETHERCAT_KINDS = ("bowden", "torso", "wheel_steer", "wheel_drive", "other")
SERVO_KINDS = ("servo",)


@dataclass(frozen=True)
class JointSpec:
    """One actuated joint as the controller needs it."""

    #: joint name
    name: str
    #: "bowden", "servo", "torso", "wheel_steer", "wheel_drive", or "other" (any other
    #: joint of a URDF: an EtherCAT drive with a geared motor, no cable, no joint sensor)
    kind: str
    #: lower position limit [rad] or [m] (-inf for a continuous joint)
    lower: float
    #: upper position limit [rad] or [m]
    upper: float
    #: velocity limit [rad/s] or [m/s]
    velocity_limit: float
    #: effort limit [Nm] or [N]
    effort_limit: float

    def __post_init__(self):
        if self.kind not in ETHERCAT_KINDS + SERVO_KINDS:
            raise InvalidInput(f"JointSpec.kind of {self.name!r} must be one of {ETHERCAT_KINDS + SERVO_KINDS}, got {self.kind!r}")
        if not self.lower < self.upper:
            raise InvalidInput(f"JointSpec {self.name!r}: lower ({self.lower}) must be < upper ({self.upper})")
        if not self.velocity_limit > 0 or not self.effort_limit > 0:
            raise InvalidInput(f"JointSpec {self.name!r}: velocity and effort limits must be > 0")


def joint_specs_from_robot(robot) -> tuple[JointSpec, ...]:
    """The controller's view of a robot model (``active_joint_names``, limits), each joint's
    kind from the robot's actuator file (:func:`cocoa_db.control.actuators.actuators_of`)."""
    names = tuple(robot.active_joint_names)
    acts = actuators_of(robot)
    lo, hi = np.asarray(robot.lower, dtype=float), np.asarray(robot.upper, dtype=float)
    vel, eff = np.asarray(robot.velocity_limit, dtype=float), np.asarray(robot.effort_limit, dtype=float)
    return tuple(JointSpec(n, acts.kind(n), float(lo[i]), float(hi[i]), float(vel[i]), float(eff[i])) for i, n in enumerate(names))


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
                            "position_window", "quick_stop_deceleration", "profile_acceleration", "watchdog_timeout",
                            "servo_period"), check_number, positive=True)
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


def ethercat_drives(specs: Sequence[JointSpec], q0: np.ndarray, config: ControllerConfig,
                    plant: Mapping[str, JointPlantConfig] | None = None) -> tuple[list[JointPlantConfig], JointPlant, DriveBank]:
    """The CiA 402 drives of the EtherCAT joints ``specs`` (in line order) on their mechanics.

    ``q0`` (J,) the joints' initial positions [u]; ``config`` switches cable elasticity and
    backlash; ``plant`` overrides a joint's :class:`JointPlantConfig` by name. Returns the
    plant configurations, the :class:`JointPlant` and the :class:`DriveBank`. The in-process
    bus and the wire emulator (``cocoa-db fieldbus emulate``) build their drives here.
    """
    plant = dict(plant or {})
    configs = []
    for s in specs:
        pc = plant.get(s.name) or default_plant_config(s.kind)
        if s.kind == "bowden":
            if not config.backlash:
                pc = pc.with_(backlash=0.0)
            if not config.elasticity:
                pc = pc.with_(stiffness=pc.stiffness * 100.0)
        configs.append(pc)
    substeps = config.plant_substeps if config.elasticity else max(config.plant_substeps, 8)
    joint_plant = JointPlant(configs, np.asarray(q0, dtype=float), substeps=substeps)
    axes = [DriveAxis(s.name, pc.gear_ratio, pc.encoder_cpr, pc.joint_sensor_resolution, pc.torque_constant, pc.rated_torque)
            for s, pc in zip(specs, configs)]
    return configs, joint_plant, DriveBank(axes, joint_plant)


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
    """Drives ``robot``'s joints over a simulated EtherCAT segment and servo bus.

    ``robot``: a robot model (``active_joint_names``, ``lower``, ``upper``,
    ``velocity_limit``, ``effort_limit``, ``joint_kind``) or a sequence of :class:`JointSpec`.
    ``plant``: per-joint :class:`JointPlantConfig` overrides; ``q0``: initial joint positions
    by name (default: 0 clipped into the limits).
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
        self.ec_idx = np.array([i for i, s in enumerate(specs) if s.kind in ETHERCAT_KINDS], dtype=np.int64)
        self.servo_idx = np.array([i for i, s in enumerate(specs) if s.kind in SERVO_KINDS], dtype=np.int64)
        plant = dict(plant or {})
        unknown = set(plant) - set(self.names)
        if unknown:
            raise InvalidInput(f"plant overrides name unknown joints {sorted(unknown)}")
        q0 = dict(q0 or {})
        if set(q0) - set(self.names):
            raise InvalidInput(f"q0 names unknown joints {sorted(set(q0) - set(self.names))}")
        self.q0 = np.array([float(q0.get(n, min(max(0.0, s.lower), s.upper))) for n, s in zip(self.names, specs)])
        bad = (self.q0 < self.lower) | (self.q0 > self.upper)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise InvalidInput(f"q0[{self.names[j]!r}] = {self.q0[j]} is outside [{self.lower[j]}, {self.upper[j]}]")

        cfg = self.config
        self.plant_configs, self.plant, self.bank = ethercat_drives([specs[i] for i in self.ec_idx], self.q0[self.ec_idx], cfg, plant)
        self.ethercat = _ethercat_choice(ethercat)
        if self.ethercat == "sim":
            self.segment: Segment | None = Segment([self.bank], watchdog_timeout=cfg.watchdog_timeout)
            self.master = Master(self.segment, cycle_time=cfg.cycle_time)
        else:  # the drives are on a wire: this process keeps their model only for units and types
            from cocoa_db.fieldbus.soem import SoemMaster

            self.segment = None
            self.master = SoemMaster(self.ethercat.split(":", 1)[1], names=[specs[i].name for i in self.ec_idx],
                                     reference=self.bank.ods[0] if self.bank.n else None, cycle_time=cfg.cycle_time,
                                     paced=cfg.paced, netns=netns, keepalive=cfg.watchdog_timeout / 2)
        self.cpu = np.array([pc.counts_per_unit for pc in self.plant_configs])
        self.jres = np.array([pc.joint_sensor_resolution for pc in self.plant_configs])
        self.servo_ids = list(range(1, len(self.servo_idx) + 1))
        self.chain = ServoChain(self.servo_ids, self.q0[self.servo_idx], servo_mechanics)
        self.pty: PtyServoBus | None = None
        self.servo_bus: DynamixelBus | None = None
        self.rx = self.tx = None
        self.started = False
        self._servo_every = int(round(cfg.servo_period / cfg.cycle_time))
        self._servo_actual = angle_of_units(self.chain.present_position)

    # ----------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (in-process) or the master's cycle clock (on a wire) [s]."""
        return self.master.time

    def _ec_kind(self, k: int) -> str:
        return self.specs[self.ec_idx[k]].kind

    def start(self) -> None:
        """Bring the segment to OP, enable every drive, ping and enable the servos."""
        cfg = self.config
        m = self.master
        if not len(self.ec_idx):  # servos only: an empty segment, empty process image
            from cocoa_db.fieldbus.pdo import EPOS3_RXPDO_1604, EPOS3_TXPDO_1A04, SIM_TXPDO_1A05, layout_from_entries

            od = self.bank.ods[0] if self.bank.n else DriveBank(
                [DriveAxis("layout", 74.0, 2000, 0.0, 0.0302, 0.19)], JointPlant([JointPlantConfig()])).ods[0]
            self.rx = np.zeros(0, layout_from_entries(od, EPOS3_RXPDO_1604).numpy_dtype)
            self.tx = np.zeros(0, layout_from_entries(od, EPOS3_TXPDO_1A04 + SIM_TXPDO_1A05).numpy_dtype)
            self._start_servos()
            self.started = True
            return
        n = m.scan()
        if n != len(self.ec_idx):
            raise BusFault(f"found {n} EtherCAT slaves, expected {len(self.ec_idx)}", axis=None, cause="topology")
        for p in range(n):
            if m.identities[p] != (DriveBank.VENDOR_ID, DriveBank.PRODUCT_CODE):
                raise BusFault(f"slave {p} has identity {m.identities[p]}, not an EPOS3", axis=m.names[p], cause="topology")
        rpm = lambda k, x: int(round(x * self.plant_configs[k].gear_ratio * 60.0 / (2 * math.pi)))  # noqa: E731
        for p in range(n):
            pc, s = self.plant_configs[p], self.specs[self.ec_idx[p]]
            cpu = self.cpu[p]
            dual = cfg.dual_loop and s.kind == "bowden" and pc.joint_sensor_resolution > 0
            m.sdo_write(p, 0x6060, 0, Mode.CYCLIC_SYNC_POSITION if cfg.mode == "csp" else Mode.PROFILE_POSITION)
            m.sdo_write(p, 0x6065, 0, min(int(round(cfg.following_error_window * cpu)), 0xFFFFFFFE))
            m.sdo_write(p, 0x6067, 0, max(int(round(cfg.position_window * cpu)), 1))
            m.sdo_write(p, 0x6068, 0, int(round(cfg.position_window_time * 1000)))
            m.sdo_write(p, 0x6085, 0, max(rpm(p, cfg.quick_stop_deceleration), 1))
            m.sdo_write(p, 0x607F, 0, max(rpm(p, s.velocity_limit), 1))
            m.sdo_write(p, 0x6083, 0, max(rpm(p, cfg.profile_acceleration), 1))
            m.sdo_write(p, 0x6084, 0, max(rpm(p, cfg.profile_acceleration), 1))
            if math.isfinite(s.lower) and math.isfinite(s.upper):
                m.sdo_write(p, 0x607D, 1, int(math.floor(s.lower * cpu)))
                m.sdo_write(p, 0x607D, 2, int(math.ceil(s.upper * cpu)))
            bw = cfg.bandwidth_base if s.kind != "bowden" else (cfg.bandwidth_dual if dual else cfg.bandwidth_single)
            g = tune_gains(pc, bw)
            for struct_id, idx in ((1, 0x4001), (2, 0x4002)):
                for sub, name in enumerate(GAIN_NAMES, start=1):
                    m.sdo_write(p, idx, sub, getattr(g, name))
            m.sdo_write(p, 0x4000, 1, 2 if dual else 1)
            tau_max = max(s.effort_limit / pc.gear_ratio, pc.rated_torque)
            m.sdo_write(p, 0x4003, 1, int(round(tau_max / pc.torque_constant * 1000)))
            m.set_watchdog(p, cfg.watchdog_timeout)
        m.config_map()
        self.rx, self.tx = m.views(range(n))
        self.rx["controlword"] = 0
        # mapped objects take their value from the process image, not from the SDO writes
        acc = np.array([max(rpm(p, cfg.profile_acceleration), 1) for p in range(n)])
        self.rx["profile_acceleration"] = acc
        self.rx["profile_deceleration"] = acc
        self.rx["profile_velocity"] = np.array([max(rpm(p, self.specs[self.ec_idx[p]].velocity_limit), 1) for p in range(n)])
        self.rx["modes_of_operation"] = Mode.CYCLIC_SYNC_POSITION if cfg.mode == "csp" else Mode.PROFILE_POSITION
        m.go_operational()
        self._enable_drives()
        self._start_servos()
        self.started = True

    def _wait(self, predicate, cycles: int, what: str, *, follow: bool = False) -> None:
        for _ in range(cycles):
            if follow:  # CSP: the target follows the axis until the drive is enabled
                self.rx["target_position"] = self.tx["position_actual"]
            self._tick()
            if predicate():
                return
        sw = self.tx["statusword"]
        raise DriveFault(f"drives did not {what} within {cycles} cycles; statuswords {[hex(int(x)) for x in sw]}",
                         axis=None, cause="enable")

    def _enable_drives(self) -> None:
        rx, tx = self.rx, self.tx
        rx["target_position"] = tx["position_actual"]
        if np.any((tx["statusword"] & 0x4F) == 0x08):
            rx["controlword"] = Cw.FAULT_RESET
            self._wait(lambda: not np.any((self.tx["statusword"] & 0x4F) == 0x08), 20, "reset their faults")
        for cw, mask, value, what in ((Cw.SHUTDOWN, 0x6F, 0x21, "become ready to switch on"),
                                      (Cw.SWITCH_ON, 0x6F, 0x23, "switch on"),
                                      (Cw.ENABLE_OPERATION, 0x6F, 0x27, "enable operation")):
            rx["target_position"] = tx["position_actual"]
            rx["controlword"] = cw
            self._wait(lambda: bool(np.all((self.tx["statusword"] & mask) == value)), 20, what, follow=True)
        rx["target_position"] = tx["position_actual"]

    def _start_servos(self) -> None:
        if not len(self.servo_idx):
            return
        cfg = self.config
        if cfg.servo_transport == "pty":
            self.pty = PtyServoBus(self.chain)
            port = self.pty.port_handler()
            settle = self.pty.settle
        else:
            port = LoopbackPort(self.chain)
            settle = None
        names = [self.names[i] for i in self.servo_idx]
        self.servo_bus = bus = DynamixelBus(port, self.servo_ids, names, settle=settle)
        models = bus.ping()
        if any(mdl != 18 for mdl in models):
            raise ServoFault(f"servo models {models}, expected AX-18A (18)", axis=None, cause="topology")
        for k, i in enumerate(self.servo_idx):  # angle limits from the joint limits
            s = self.specs[i]
            bus.write2(k, "cw_angle_limit", int(np.clip(units_of_angle(s.lower), 0, 1023)))
            bus.write2(k, "ccw_angle_limit", int(np.clip(units_of_angle(s.upper), 0, 1023)))
        bus.configure(margin=cfg.servo_margin, slope=cfg.servo_slope, punch=cfg.servo_punch)
        present = bus.read_positions()
        bus.write_goals(present)
        bus.torque(True)
        self._servo_actual = angle_of_units(present)

    def _tick(self) -> CycleResult:
        r = self.master.cycle()
        self.chain.step(self.config.cycle_time)
        return r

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
        if len(self.ec_idx):
            q[self.ec_idx] = self._ec_measured()
        if len(self.servo_idx):
            q[self.servo_idx] = self._servo_actual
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

    def _ec_measured(self) -> np.ndarray:
        motor = self.tx["motor_encoder_position"] / self.cpu
        joint = self.tx["joint_sensor_position"] * self.jres
        return np.where(self.jres > 0, joint, motor)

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

    def execute(self, trajectory) -> ExecutionLog:
        """Run ``trajectory`` (a :class:`JointTrajectory` or anything with ``joint_names``,
        ``times``, ``positions``) and return the log. Raises InvalidInput before sending
        anything if a sample is outside the joint limits, BusFault on a fault."""
        if not self.started:
            raise InvalidInput("Controller.start() must be called before execute()")
        traj = JointTrajectory.of(trajectory, rate=1.0 / self.config.cycle_time)
        unknown = [n for n in traj.joint_names if n not in self.names]
        if unknown:
            raise InvalidInput(f"trajectory names unknown joints {unknown}; joints are {self.names}")
        self.check_limits(traj.joint_names, traj.positions)
        here = self.current_positions()
        idx = [self.names.index(n) for n in traj.joint_names]
        jump = np.abs(traj.positions[0] - here[idx])
        tol = np.array([self._start_tolerance(i) for i in idx])
        if np.any(jump > tol):
            j = int(np.argmax(jump - tol))
            raise InvalidInput(
                f"trajectory starts {traj.joint_names[j]!r} at {traj.positions[0, j]:.6g} but the joint is at "
                f"{here[idx[j]]:.6g} (more than {tol[j]:.3g} away); move there first (Controller.move_to)"
            )
        t, q = self.resample(traj)
        self.check_limits(self.names, q)
        if self.config.mode == "ppm":
            return self._run_ppm(traj, t, q)
        return self._run_csp(t, q)

    def _alloc_log(self, t, q) -> ExecutionLog:
        nan = np.full(q.shape, np.nan)
        return ExecutionLog(self.names, t, q, nan.copy(), nan.copy(), nan.copy())

    def _run_csp(self, t: np.ndarray, q: np.ndarray) -> ExecutionLog:
        ec, sv = self.ec_idx, self.servo_idx
        counts = np.rint(q[:, ec] * self.cpu).astype(np.int64)
        if np.any(np.abs(counts) > 2**31 - 1):
            raise InvalidInput("a target exceeds the drives' 32-bit position range; refused before reaching the bus")
        counts = counts.astype(np.int32)
        units = units_of_angle(q[:, sv]) if len(sv) else None
        return self._loop(t, q, None, units, counts=counts)

    def _run_ppm(self, traj: JointTrajectory, t: np.ndarray, q: np.ndarray) -> ExecutionLog:
        """One PPM set-point per trajectory segment: at each sample time the drives get the
        next sample as target, with the profile velocity that covers the distance from where
        the axis is (position actual) to that target in the segment's time."""
        ec, sv = self.ec_idx, self.servo_idx
        dt = self.config.cycle_time
        starts = np.rint(traj.times / dt).astype(np.int64)
        full = np.tile(self.current_positions(), (len(traj.times), 1))
        for j, name in enumerate(traj.joint_names):
            full[:, self.names.index(name)] = traj.positions[:, j]
        gear = np.array([pc.gear_ratio for pc in self.plant_configs])
        rpm_per_ups = gear * 60.0 / (2 * math.pi)
        plan = {}
        for i in range(len(starts) - 1):
            seg_t = traj.times[i + 1] - traj.times[i]
            plan[int(starts[i])] = (np.rint(full[i + 1, ec] * self.cpu).astype(np.int32), seg_t)
        rpm_per_count_s = rpm_per_ups / self.cpu  # motor rpm per (qc / s)
        vmax = np.array([self.master.sdo_read(p, 0x607F) for p in range(len(ec))])
        units = units_of_angle(q[:, sv]) if len(sv) else None
        rx = self.rx
        state = {"release": -1}

        def write(k):
            if k in plan:
                target, seg_t = plan[k]
                dist = np.abs(target.astype(np.int64) - self.tx["position_actual"])
                vel = np.clip(np.rint(dist / seg_t * rpm_per_count_s * 1.05), 1, vmax).astype(np.int64)
                rx["target_position"] = target
                rx["profile_velocity"] = vel
                rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT | Cw.CHANGE_IMMEDIATELY
                state["release"] = k + 1
            elif k == state["release"] or (state["release"] >= 0 and k > state["release"]):
                if np.all(self.tx["statusword"] & 0x1000) or k > state["release"] + 5:
                    rx["controlword"] = Cw.ENABLE_OPERATION
                    state["release"] = -1

        return self._loop(t, q, write, units)

    def _loop(self, t, q, write, units, counts=None) -> ExecutionLog:
        cfg = self.config
        log = self._alloc_log(t, q)
        ec, sv = self.ec_idx, self.servo_idx
        K = len(t)
        raw_mc = np.zeros((K, len(ec)), dtype=np.int64)
        raw_jc = np.zeros((K, len(ec)), dtype=np.int64)
        true_ec = np.zeros((K, len(ec)))
        true_sv = np.zeros((K, len(sv)))
        act_sv = np.zeros((K, len(sv)))
        tx = self.tx
        # field views are made once; each read goes to the IOmap bytes
        sw_view, mc_view, jc_view = tx["statusword"], tx["motor_encoder_position"], tx["joint_sensor_position"]
        target_view = self.rx["target_position"]
        lost = 0
        every = self._servo_every
        chain, plant, master, dt = self.chain, self.plant, self.master, cfg.cycle_time
        truth = self.segment is not None  # on a wire the joints' true positions are not visible
        bus = self.servo_bus
        band, count = np.bitwise_and, np.count_nonzero
        k = 0
        try:
            for k in range(K):
                if counts is not None:
                    target_view[...] = counts[k]
                else:
                    write(k)
                r = master.cycle()
                chain.step(dt)
                if r.wkc != r.expected_wkc:
                    lost += 1
                    if lost > cfg.max_lost_frames:
                        self._raise_wkc(r)
                else:
                    lost = 0
                    if count(band(sw_view, 0x6F) != 0x27):
                        self._raise_drive()
                if bus is not None and k % every == 0:
                    bus.write_goals(units[k])
                    self._servo_actual = angle_of_units(bus.read_positions())
                raw_mc[k] = mc_view
                raw_jc[k] = jc_view
                if truth:
                    true_ec[k] = plant.q_joint
                true_sv[k] = chain.q
                act_sv[k] = self._servo_actual
        except BusFault as exc:
            self._fill_log(log, k, raw_mc, raw_jc, None if not truth else true_ec, true_sv, act_sv)
            exc.log = log.truncated(k)
            self.quick_stop()
            raise
        self._fill_log(log, K, raw_mc, raw_jc, None if not truth else true_ec, true_sv, act_sv)
        return log

    def _fill_log(self, log, n, raw_mc, raw_jc, true_ec, true_sv, act_sv) -> None:
        ec, sv = self.ec_idx, self.servo_idx
        motor = raw_mc[:n] / self.cpu
        joint = np.where(self.jres > 0, raw_jc[:n] * self.jres, motor)
        log.motor[:n, ec] = motor
        log.actual[:n, ec] = joint
        log.true[:n, ec] = joint if true_ec is None else true_ec[:n]  # on a wire: the best measurement
        log.true[:n, sv] = true_sv[:n]
        log.actual[:n, sv] = act_sv[:n]

    # ----------------------------------------------------------------------------------
    def _raise_wkc(self, r) -> None:
        bad = [d for d in self.master.diagnose() if not d.responding or d.al_state != AlState.OP]
        axis = bad[0].name if bad else None
        detail = "; ".join(d.text for d in bad) if bad else "every slave answers and is in OP: frames lost on the wire"
        raise BusFault(f"working counter {r.wkc} != expected {r.expected_wkc} for more than {self.config.max_lost_frames} "
                       f"cycles at t = {r.time:.3f} s: {detail}", axis=axis, cause="working_counter")

    def _raise_drive(self) -> None:
        sw = self.tx["statusword"]
        bad = np.flatnonzero((sw & 0x6F) != 0x27)
        p = int(bad[0])
        name = self.master.names[p]
        try:
            code = int(self.master.sdo_read(p, 0x603F, 0))
        except BusFault:
            code = 0
        cause = {ERROR_FOLLOWING: "following_error", ERROR_COMMUNICATION: "watchdog"}.get(code, "drive_state")
        text = ERROR_TEXT.get(code, f"statusword 0x{int(sw[p]):04X}")
        raise DriveFault(f"drive {name} left OPERATION ENABLED at t = {self.time:.3f} s: {text} (error code 0x{code:04X})",
                         axis=name, cause=cause, error_code=code)

    def quick_stop(self, *, max_cycles: int = 2000) -> None:
        """Quick-stop every drive (controlword 0x02) and hold every servo where it is; cycle
        until every drive reports (over the bus) that it is stopped and no longer enabled, or
        for ``max_cycles`` (with a dead bus the drives' watchdogs stop them meanwhile)."""
        if self.servo_bus is not None:
            try:
                present = self.servo_bus.read_positions()
            except ServoFault:  # a servo does not answer: hold the others where last seen
                present = units_of_angle(self._servo_actual)
            try:
                self.servo_bus.write_goals(present)
            except ServoFault:
                pass  # the servo bus itself failed: nothing more can be sent on it
        if self.rx is None:
            return
        self.rx["controlword"] = Cw.QUICK_STOP
        for _ in range(max_cycles):
            r = self._tick()
            if not r.ok:
                continue
            sw = self.tx["statusword"]
            enabled_or_reacting = ((sw & 0x6F) == 0x27) | ((sw & 0x4F) == 0x0F)
            moving = self.tx["velocity_actual"] != 0
            if not np.any(enabled_or_reacting) and not np.any(moving):
                break

    def recover(self) -> None:
        """After a fault: acknowledge slave errors, return to OP, fault-reset and re-enable."""
        m = self.master
        for d in m.diagnose():
            if not d.responding:
                raise BusFault(f"cannot recover: {d.text}", axis=d.name, cause="link")
            if d.al_state & 0x10 or (d.al_state & 0x0F) != AlState.OP:
                m.request_state(AlState.SAFE_OP, ack=True, positions=[d.position])
        self.rx["controlword"] = 0
        self.rx["target_position"] = self.tx["position_actual"]
        m.go_operational()
        self._enable_drives()

    def _start_tolerance(self, i: int) -> float:
        if self.specs[i].kind in SERVO_KINDS:
            return 4 * 0.0052  # a few servo position units
        return 0.25 * self.config.following_error_window

    def move_to(self, targets: Mapping[str, float], duration: float) -> ExecutionLog:
        """Move the named joints to ``targets`` [u] along a quintic (rest to rest) in ``duration`` [s]."""
        if not duration > 0:
            raise InvalidInput(f"duration must be > 0 s, got {duration!r}")
        names = tuple(targets)
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise InvalidInput(f"move_to names unknown joints {unknown}")
        q1 = np.array([float(targets[n]) for n in names])
        q0 = self.current_positions()[[self.names.index(n) for n in names]]
        self.check_limits(names, q1[None, :])
        n = max(int(round(duration / 0.01)), 2) + 1
        t = np.linspace(0.0, duration, n)
        s = t / duration
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        return self.execute(JointTrajectory(names, t, q0 + np.outer(blend, q1 - q0)))

    def hold(self, seconds: float) -> ExecutionLog:
        """Hold every joint where it is for ``seconds``."""
        q = self.current_positions()
        return self.execute(JointTrajectory(self.names, np.array([0.0, seconds]), np.vstack([q, q])))

    def close(self) -> None:
        """Disable the drives, release the servos, take the segment to INIT, close the port."""
        try:
            if self.rx is not None and self.started:
                self.rx["controlword"] = Cw.SHUTDOWN
                for _ in range(3):
                    self._tick()
                try:
                    self.master.request_state(AlState.INIT)
                except BusFault:
                    pass  # a slave that cannot be reached is left to its watchdog
            if self.servo_bus is not None:
                try:
                    self.servo_bus.torque(False)
                except ServoFault:
                    pass
                self.servo_bus.port.closePort()
        finally:
            self.master.close()
            if self.pty is not None:
                self.pty.close()
                self.pty = None
            self.started = False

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
    lo, hi = spec.lower, spec.upper
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = -math.pi, math.pi
    q0 = 0.5 * (lo + hi) if q0 is None else float(q0)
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

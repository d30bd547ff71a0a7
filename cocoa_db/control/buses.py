"""The controller's bus adapters: one small interface, one adapter per fieldbus.

:class:`~cocoa_db.control.controller.Controller` knows no bus. It resamples a trajectory to
its cycle, checks the limits, and then per cycle calls every adapter's :meth:`BusAdapter.write`
(the outputs of cycle ``k``), :meth:`~BusAdapter.cycle` (one bus cycle: an EtherCAT frame, or
the servos' mechanics) and :meth:`~BusAdapter.read` (check the answer, raise a
:class:`~cocoa_db.fieldbus.faults.BusFault`, record). Around that: :meth:`~BusAdapter.start`,
:meth:`~BusAdapter.quick_stop`, :meth:`~BusAdapter.recover` and :meth:`~BusAdapter.close`.
An adapter that needs whole robot cycles to change state (enabling drives, stopping them)
gets the controller's ``tick``, so every other bus keeps its clock meanwhile.

- :class:`EthercatSim`: the in-process segment (:class:`~cocoa_db.fieldbus.ethercat.Segment`
  and its SOEM-like :class:`~cocoa_db.fieldbus.ethercat.Master`), the default, deterministic;
- :class:`EthercatSoem`: SOEM through pysoem on a network interface
  (:class:`~cocoa_db.fieldbus.soem.SoemMaster`), the emulated segment or real EPOS3 drives;
- :class:`DynamixelAdapter`: Protocol 1.0 servos through dynamixel-sdk, on an in-process port,
  a pty, or a real serial port (``ControllerConfig.servo_transport``).

Which joint is on which bus is the robot's actuator file (:mod:`cocoa_db.control.actuators`):
``bus:`` names a key of :data:`ADAPTERS`. A new fieldbus (or device family) is one adapter
class here, registered in :data:`ADAPTERS` with its ``DEVICES`` and ``PLANTS``, and one entry
per joint in the actuator file.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np

from cocoa_db.control.joint_plant import JointPlant, JointPlantConfig, default_plant_config, tune_gains
from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.cia402 import ERROR_COMMUNICATION, ERROR_FOLLOWING, ERROR_TEXT, GAIN_NAMES, Cw, DriveAxis, DriveBank, Mode
from cocoa_db.fieldbus.dynamixel import DynamixelBus, LoopbackPort, PtyServoBus, ServoChain, angle_of_units, units_of_angle
from cocoa_db.fieldbus.ethercat import AlState, Master, Segment
from cocoa_db.fieldbus.faults import BusFault, DriveFault, SdoAbort, ServoFault

Tick = Callable[[], None]

#: process-image fields the controller writes (RxPDO) and reads (TxPDO) on every drive
RX_FIELDS = ("controlword", "target_position", "profile_velocity", "profile_acceleration", "profile_deceleration",
             "modes_of_operation")
TX_FIELDS = ("statusword", "position_actual", "velocity_actual")


class BusAdapter:
    """One fieldbus under the controller. ``idx`` (J,) are the controller's joint indices this
    bus drives (in its line or id order); ``start_tolerance`` [u] how far a trajectory may
    start from where a joint is measured."""

    BUS = ""            #: the actuator file's ``bus:`` value
    DEVICES: tuple = ()  #: device models (``device:``)
    PLANTS: tuple = ()   #: mechanics behind them (``plant:``)
    start_tolerance = 0.0

    def __init__(self, specs: Sequence, idx: np.ndarray, config):
        self.specs, self.idx, self.config = list(specs), np.asarray(idx, dtype=np.int64), config
        self.dt = config.cycle_time
        self.started = False

    @property
    def time(self) -> float:
        """This bus's clock [s]."""
        raise NotImplementedError

    def start(self, tick: Tick) -> None:
        """Bring the bus up and the devices to where they follow set-points."""
        raise NotImplementedError

    def positions(self) -> np.ndarray:
        """``(J,)`` positions as last measured over this bus [u]."""
        raise NotImplementedError

    def prepare(self, t: np.ndarray, q: np.ndarray, times: np.ndarray, samples: np.ndarray) -> None:
        """Before an execution of ``len(t)`` cycles: the demand per cycle ``q (K, J)`` [u], and the
        trajectory's own samples ``samples (T, J)`` at ``times (T,)`` (for profile modes).
        Converts to device units and refuses (InvalidInput) what the devices cannot take."""
        raise NotImplementedError

    def write(self, k: int) -> None:
        """The outputs of cycle ``k``."""

    def cycle(self) -> None:
        """One cycle of this bus."""
        raise NotImplementedError

    def read(self, k: int) -> None:
        """Check the answer of cycle ``k`` (raise BusFault) and record it."""

    def record(self, log, n: int) -> None:
        """Write this bus's columns of ``log`` for its first ``n`` cycles."""

    def request_quick_stop(self) -> None:
        """From another thread, while an execution runs: make it stop with a fault."""

    def quick_stop(self) -> bool:
        """Stop every device on this bus; True when it needs cycles to finish (:meth:`stopped`)."""
        return False

    def stopped(self) -> bool:
        return True

    def recover(self, tick: Tick) -> None:
        """After a fault: back to following set-points."""

    def close(self, tick: Tick | None) -> None:
        """Release the devices and the port (``tick`` None when never started)."""


# -- EtherCAT ------------------------------------------------------------------------------
def ethercat_drives(specs: Sequence, q0: np.ndarray, config,
                    plant: Mapping[str, JointPlantConfig] | None = None) -> tuple[list[JointPlantConfig], JointPlant, DriveBank]:
    """The CiA 402 drives of the EtherCAT joints ``specs`` (in line order) on their mechanics.

    ``q0`` (J,) the joints' initial positions [u]; ``config`` (a ControllerConfig) switches
    cable elasticity and backlash; ``plant`` overrides a joint's :class:`JointPlantConfig` by
    name. Returns the plant configurations, the :class:`JointPlant` and the
    :class:`DriveBank`. The in-process bus and the wire emulator (``cocoa-db fieldbus
    emulate``) build their drives here.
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


class EthercatAdapter(BusAdapter):
    """CiA 402 drives (EPOS3) on one EtherCAT line, through a master with the interface of
    :class:`~cocoa_db.fieldbus.ethercat.Master`. The drive model (``bank``, ``plant``) is built
    either way: in-process it is the segment, on a wire it gives units and data types only."""

    BUS = "ethercat"
    DEVICES = ("epos3",)
    PLANTS = ("bowden", "torso", "wheel_steer", "wheel_drive", "other")

    def __init__(self, specs, idx, q0, config, *, plant=None):
        super().__init__(specs, idx, config)
        self.plant_configs, self.plant, self.bank = ethercat_drives(self.specs, q0, config, plant)
        self.cpu = np.array([pc.counts_per_unit for pc in self.plant_configs])
        self.jres = np.array([pc.joint_sensor_resolution for pc in self.plant_configs])
        self.start_tolerance = 0.25 * config.following_error_window
        self.segment: Segment | None = None
        self.master = self._make_master()
        self.truth = self.segment is not None  #: the joints' true positions are visible (in-process only)
        self.rx = self.tx = None
        self.sim_objects: list[bool] = []  #: per drive: it has this simulation's gain objects 0x4001/0x4002 (start)
        self.raw_counts = None   #: TxPDO 0x1A05 (0x4010 raw encoder counts) is mapped (set by start)
        self.last = None

    @classmethod
    def for_controller(cls, specs, idx, q0, config, *, ethercat="sim", netns=None, plant=None, **_):
        adapter = EthercatSim if ethercat == "sim" else EthercatSoem
        return adapter(specs, idx, q0, config, plant=plant, ethercat=ethercat, netns=netns)

    def _make_master(self):
        raise NotImplementedError

    @property
    def time(self) -> float:
        return self.master.time

    # -- start ------------------------------------------------------------------------------
    def _rpm(self, p: int, x: float) -> int:
        """Joint-side [u/s] or [u/s^2] to motor rpm (or rpm/s), at least 1."""
        return max(int(round(x * self.plant_configs[p].gear_ratio * 60.0 / (2 * math.pi))), 1)

    def _has(self, p: int, index: int, sub: int) -> bool:
        try:
            self.master.sdo_read(p, index, sub)
            return True
        except SdoAbort:
            return False

    def _configure(self, p: int) -> None:
        """PRE-OP: modes, windows, limits by SDO; gains, loop structure and current limit into
        this simulation's 0x4000-0x4003 only where the drive has them (a real EPOS3 has not:
        tune it in its own objects)."""
        cfg, m, pc, s, cpu = self.config, self.master, self.plant_configs[p], self.specs[p], self.cpu[p]
        dual = cfg.dual_loop and s.kind == "bowden" and pc.joint_sensor_resolution > 0
        m.sdo_write(p, 0x6060, 0, Mode.CYCLIC_SYNC_POSITION if cfg.mode == "csp" else Mode.PROFILE_POSITION)
        m.sdo_write(p, 0x6065, 0, min(int(round(cfg.following_error_window * cpu)), 0xFFFFFFFE))
        m.sdo_write(p, 0x6067, 0, max(int(round(cfg.position_window * cpu)), 1))
        m.sdo_write(p, 0x6068, 0, int(round(cfg.position_window_time * 1000)))
        m.sdo_write(p, 0x6085, 0, self._rpm(p, cfg.quick_stop_deceleration))
        m.sdo_write(p, 0x607F, 0, self._rpm(p, s.velocity_limit))
        m.sdo_write(p, 0x6083, 0, self._rpm(p, cfg.profile_acceleration))
        m.sdo_write(p, 0x6084, 0, self._rpm(p, cfg.profile_acceleration))
        if math.isfinite(s.lower) and math.isfinite(s.upper):
            m.sdo_write(p, 0x607D, 1, int(math.floor(s.lower * cpu)))
            m.sdo_write(p, 0x607D, 2, int(math.ceil(s.upper * cpu)))
        gains = self._has(p, 0x4001, 1)
        self.sim_objects.append(gains)
        if gains:
            bw = cfg.bandwidth_base if s.kind != "bowden" else (cfg.bandwidth_dual if dual else cfg.bandwidth_single)
            g = tune_gains(pc, bw)
            for idx in (0x4001, 0x4002):
                for sub, name in enumerate(GAIN_NAMES, start=1):
                    m.sdo_write(p, idx, sub, getattr(g, name))
        if self._has(p, 0x4000, 1):
            m.sdo_write(p, 0x4000, 1, 2 if dual else 1)
        if self._has(p, 0x4003, 1):
            tau_max = max(s.effort_limit / pc.gear_ratio, pc.rated_torque)
            m.sdo_write(p, 0x4003, 1, int(round(tau_max / pc.torque_constant * 1000)))
        m.set_watchdog(p, cfg.watchdog_timeout)

    def _check_mapping(self) -> None:
        """The mapped process image has what the controller writes and reads; the raw encoder
        counts (0x4010, TxPDO 0x1A05: this simulation's) are optional, else 0x6064 measures."""
        names_rx, names_tx = set(self.rx.dtype.names or ()), set(self.tx.dtype.names or ())
        missing = [f for f in RX_FIELDS if f not in names_rx] + [f for f in TX_FIELDS if f not in names_tx]
        if missing:
            raise BusFault(f"the drives' PDO assignment lacks {missing}: assign RxPDO 0x1604 and TxPDO 0x1A04 (0x1C12/0x1C13) "
                           f"in PRE-OP", axis=self.master.names[0], cause="mapping")
        self.raw_counts = {"motor_encoder_position", "joint_sensor_position"} <= names_tx
        cfg = self.config
        self._dual = np.array([cfg.dual_loop and s.kind == "bowden" and pc.joint_sensor_resolution > 0
                               for s, pc in zip(self.specs, self.plant_configs)], dtype=bool)

    def start(self, tick: Tick) -> None:
        m, n_expected = self.master, len(self.specs)
        n = m.scan()
        if n != n_expected:
            raise BusFault(f"found {n} EtherCAT slaves, expected {n_expected}", axis=None, cause="topology")
        for p in range(n):
            if m.identities[p] != (DriveBank.VENDOR_ID, DriveBank.PRODUCT_CODE):
                raise BusFault(f"slave {p} has identity {m.identities[p]}, not an EPOS3", axis=m.names[p], cause="topology")
        self.sim_objects = []
        for p in range(n):
            self._configure(p)
        m.config_map()
        self.rx, self.tx = m.views(range(n))
        self._check_mapping()
        cfg = self.config
        self.rx["controlword"] = 0
        # mapped objects take their value from the process image, not from the SDO writes
        acc = np.array([self._rpm(p, cfg.profile_acceleration) for p in range(n)])
        self.rx["profile_acceleration"] = acc
        self.rx["profile_deceleration"] = acc
        self.rx["profile_velocity"] = np.array([self._rpm(p, self.specs[p].velocity_limit) for p in range(n)])
        self.rx["modes_of_operation"] = Mode.CYCLIC_SYNC_POSITION if cfg.mode == "csp" else Mode.PROFILE_POSITION
        m.go_operational()
        self._enable_drives(tick)
        self.started = True

    def _wait(self, tick: Tick, predicate, cycles: int, what: str, *, follow: bool = False) -> None:
        for _ in range(cycles):
            if follow:  # CSP: the target follows the axis until the drive is enabled
                self.rx["target_position"] = self.tx["position_actual"]
            tick()
            if predicate():
                return
        sw = self.tx["statusword"]
        raise DriveFault(f"drives did not {what} within {cycles} cycles; statuswords {[hex(int(x)) for x in sw]}",
                         axis=None, cause="enable")

    def _enable_drives(self, tick: Tick) -> None:
        rx, tx = self.rx, self.tx
        rx["target_position"] = tx["position_actual"]
        if np.any((tx["statusword"] & 0x4F) == 0x08):
            rx["controlword"] = Cw.FAULT_RESET
            self._wait(tick, lambda: not np.any((self.tx["statusword"] & 0x4F) == 0x08), 20, "reset their faults")
        for cw, mask, value, what in ((Cw.SHUTDOWN, 0x6F, 0x21, "become ready to switch on"),
                                      (Cw.SWITCH_ON, 0x6F, 0x23, "switch on"),
                                      (Cw.ENABLE_OPERATION, 0x6F, 0x27, "enable operation")):
            rx["target_position"] = tx["position_actual"]
            rx["controlword"] = cw
            self._wait(tick, lambda: bool(np.all((self.tx["statusword"] & mask) == value)), 20, what, follow=True)
        rx["target_position"] = tx["position_actual"]

    # -- measuring ---------------------------------------------------------------------------
    def _joint_side(self, motor_counts, joint_counts) -> np.ndarray:
        """Joint-side position [u] from the raw motor-encoder and joint-sensor counts."""
        motor = motor_counts / self.cpu
        return np.where(self.jres > 0, joint_counts * self.jres, motor)

    def positions(self) -> np.ndarray:
        tx = self.tx
        if not self.raw_counts:  # 0x6064: the joint sensor in dual loop, the motor encoder in single loop
            return tx["position_actual"] / self.cpu
        return self._joint_side(tx["motor_encoder_position"], tx["joint_sensor_position"])

    # -- executing ---------------------------------------------------------------------------
    def prepare(self, t, q, times, samples) -> None:
        K, J = len(t), len(self.specs)
        self._lost = 0
        self._raw_m = np.zeros((K, J), dtype=np.int64)
        self._raw_j = np.zeros((K, J), dtype=np.int64)
        self._true = np.zeros((K, J)) if self.truth else None
        tx = self.tx
        # field views are made once; each read goes to the IOmap bytes
        self._sw = tx["statusword"]
        self._mc = tx["motor_encoder_position"] if self.raw_counts else tx["position_actual"]
        self._jc = tx["joint_sensor_position"] if self.raw_counts else None
        self._target = self.rx["target_position"]
        if self.config.mode == "ppm":
            self._prepare_ppm(times, samples)
            return
        counts = np.rint(q * self.cpu).astype(np.int64)
        if np.any(np.abs(counts) > 2**31 - 1):
            raise InvalidInput("a target exceeds the drives' 32-bit position range; refused before reaching the bus")
        self._counts = counts.astype(np.int32)

    def _prepare_ppm(self, times, samples) -> None:
        """One PPM set-point per trajectory segment: at each sample time the drives get the
        next sample as target, with the profile velocity that covers the distance from where
        the axis is (position actual) to that target in the segment's time."""
        self._counts = None
        starts = np.rint(times / self.dt).astype(np.int64)
        gear = np.array([pc.gear_ratio for pc in self.plant_configs])
        self._rpm_per_count_s = gear * 60.0 / (2 * math.pi) / self.cpu  # motor rpm per (qc / s)
        self._plan = {int(starts[i]): (np.rint(samples[i + 1] * self.cpu).astype(np.int32), times[i + 1] - times[i])
                      for i in range(len(starts) - 1)}
        self._vmax = np.array([self.master.sdo_read(p, 0x607F) for p in range(len(self.specs))])
        self._release = -1

    def write(self, k: int) -> None:
        if self._counts is not None:
            self._target[...] = self._counts[k]
            return
        rx, tx = self.rx, self.tx
        if k in self._plan:
            target, seg_t = self._plan[k]
            dist = np.abs(target.astype(np.int64) - tx["position_actual"])
            vel = np.clip(np.rint(dist / seg_t * self._rpm_per_count_s * 1.05), 1, self._vmax).astype(np.int64)
            rx["target_position"] = target
            rx["profile_velocity"] = vel
            rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT | Cw.CHANGE_IMMEDIATELY
            self._release = k + 1
        elif self._release >= 0 and k >= self._release:
            if np.all(tx["statusword"] & 0x1000) or k > self._release + 5:
                rx["controlword"] = Cw.ENABLE_OPERATION
                self._release = -1

    def cycle(self) -> None:
        self.last = self.master.cycle()

    def read(self, k: int) -> None:
        r = self.last
        if r.wkc != r.expected_wkc:
            self._lost += 1
            if self._lost > self.config.max_lost_frames:
                self._raise_wkc(r)
        else:
            self._lost = 0
            if np.count_nonzero(np.bitwise_and(self._sw, 0x6F) != 0x27):
                self._raise_drive()
        self._raw_m[k] = self._mc
        if self._jc is not None:
            self._raw_j[k] = self._jc
        if self._true is not None:
            self._true[k] = self.plant.q_joint

    def record(self, log, n: int) -> None:
        c = self.idx
        if self.raw_counts:
            log.motor[:n, c] = self._raw_m[:n] / self.cpu
            joint = self._joint_side(self._raw_m[:n], self._raw_j[:n])
        else:  # 0x6064 only: the motor side is seen in single loop only
            joint = self._raw_m[:n] / self.cpu
            log.motor[:n, c] = np.where(self._dual, np.nan, joint)
        log.actual[:n, c] = joint
        log.true[:n, c] = joint if self._true is None else self._true[:n]  # on a wire: the best measurement

    def _raise_wkc(self, r) -> None:
        bad = [d for d in self.master.diagnose() if not d.responding or d.al_state != AlState.OP]
        axis = bad[0].name if bad else None
        detail = "; ".join(d.text for d in bad) if bad else "every slave answers and is in OP: frames lost on the wire"
        raise BusFault(f"working counter {r.wkc} != expected {r.expected_wkc} for more than {self.config.max_lost_frames} "
                       f"cycles at t = {r.time:.3f} s: {detail}", axis=axis, cause="working_counter")

    def _raise_drive(self) -> None:
        sw = self.tx["statusword"]
        p = int(np.flatnonzero((sw & 0x6F) != 0x27)[0])
        name = self.master.names[p]
        try:
            code = int(self.master.sdo_read(p, 0x603F, 0))
        except BusFault:
            code = 0
        cause = {ERROR_FOLLOWING: "following_error", ERROR_COMMUNICATION: "watchdog"}.get(code, "drive_state")
        text = ERROR_TEXT.get(code, f"statusword 0x{int(sw[p]):04X}")
        raise DriveFault(f"drive {name} left OPERATION ENABLED at t = {self.time:.3f} s: {text} (error code 0x{code:04X})",
                         axis=name, cause=cause, error_code=code)

    # -- stopping ----------------------------------------------------------------------------
    def request_quick_stop(self) -> None:
        if self.rx is not None:
            self.rx["controlword"] = Cw.QUICK_STOP

    def quick_stop(self) -> bool:
        if self.rx is None:
            return False
        self.rx["controlword"] = Cw.QUICK_STOP
        return True

    def stopped(self) -> bool:
        """Every drive reports (over the bus) that it is stopped and no longer enabled."""
        r = self.last
        if r is None or not r.ok:
            return False
        sw = self.tx["statusword"]
        enabled_or_reacting = ((sw & 0x6F) == 0x27) | ((sw & 0x4F) == 0x0F)
        return not np.any(enabled_or_reacting) and not np.any(self.tx["velocity_actual"] != 0)

    def recover(self, tick: Tick) -> None:
        """Acknowledge slave errors, return to OP, fault-reset and re-enable."""
        m = self.master
        for d in m.diagnose():
            if not d.responding:
                raise BusFault(f"cannot recover: {d.text}", axis=d.name, cause="link")
            if d.al_state & 0x10 or (d.al_state & 0x0F) != AlState.OP:
                m.request_state(AlState.SAFE_OP, ack=True, positions=[d.position])
        self.rx["controlword"] = 0
        self.rx["target_position"] = self.tx["position_actual"]
        m.go_operational()
        self._enable_drives(tick)

    def close(self, tick: Tick | None) -> None:
        """Disable the drives, take the segment to INIT, close the master."""
        try:
            if self.rx is not None and self.started and tick is not None:
                self.rx["controlword"] = Cw.SHUTDOWN
                for _ in range(3):
                    tick()
                try:
                    self.master.request_state(AlState.INIT)
                except BusFault:
                    pass  # a slave that cannot be reached is left to its watchdog
        finally:
            self.master.close()
            self.started = False


class EthercatSim(EthercatAdapter):
    """``ethercat="sim"``: the in-process segment of the drive bank."""

    def __init__(self, specs, idx, q0, config, *, plant=None, **_):
        super().__init__(specs, idx, q0, config, plant=plant)

    def _make_master(self):
        self.segment = Segment([self.bank], watchdog_timeout=self.config.watchdog_timeout)
        return Master(self.segment, cycle_time=self.config.cycle_time)


class EthercatSoem(EthercatAdapter):
    """``ethercat="soem:IFACE"``: SOEM (pysoem) on a network interface, inside ``netns`` if given."""

    def __init__(self, specs, idx, q0, config, *, plant=None, ethercat="soem:", netns=None, **_):
        self.iface, self.netns = ethercat.split(":", 1)[1], netns
        super().__init__(specs, idx, q0, config, plant=plant)

    def _make_master(self):
        from cocoa_db.fieldbus.soem import SoemMaster

        cfg = self.config
        return SoemMaster(self.iface, names=[s.name for s in self.specs], reference=self.bank.ods[0] if self.bank.n else None,
                          cycle_time=cfg.cycle_time, paced=cfg.paced, netns=self.netns, keepalive=cfg.watchdog_timeout / 2)


# -- Dynamixel -----------------------------------------------------------------------------
class DynamixelAdapter(BusAdapter):
    """Dynamixel Protocol 1.0 servos (AX-18A) through dynamixel-sdk: goal positions by
    SYNC_WRITE and present positions read every ``servo_period``. ``ids`` (J,) their bus ids;
    the simulated servos (``chain``) answer on an in-process port or a pty."""

    BUS = "dynamixel"
    DEVICES = ("ax18a",)
    PLANTS = ("servo",)
    start_tolerance = 4 * 0.0052  # a few servo position units

    def __init__(self, specs, idx, q0, config, *, ids: Sequence[int], servo_mechanics=None):
        super().__init__(specs, idx, config)
        self.ids = list(ids)
        self.chain = ServoChain(self.ids, np.asarray(q0, dtype=float), servo_mechanics)
        self.pty: PtyServoBus | None = None
        self.servo_bus: DynamixelBus | None = None
        self.every = int(round(config.servo_period / config.cycle_time))
        self.actual = angle_of_units(self.chain.present_position)
        self.cycles = 0
        self._stop_requested = False

    @classmethod
    def for_controller(cls, specs, idx, q0, config, *, servo_mechanics=None, **_):
        ids, used = [], {s.bus_id for s in specs if s.bus_id}
        free = (i for i in range(1, 254) if i not in used)
        for s in specs:  # ids from the actuator file; joints without one get the lowest free ids
            ids.append(s.bus_id or next(free))
        return cls(specs, idx, q0, config, ids=ids, servo_mechanics=servo_mechanics)

    @property
    def time(self) -> float:
        return self.cycles * self.dt

    def start(self, tick: Tick) -> None:
        cfg = self.config
        if cfg.servo_transport == "pty":
            self.pty = PtyServoBus(self.chain)
            port, settle = self.pty.port_handler(), self.pty.settle
        else:
            port, settle = LoopbackPort(self.chain), None
        self.servo_bus = bus = DynamixelBus(port, self.ids, [s.name for s in self.specs], settle=settle)
        models = bus.ping()
        if any(mdl != 18 for mdl in models):
            raise ServoFault(f"servo models {models}, expected AX-18A (18)", axis=None, cause="topology")
        for k, s in enumerate(self.specs):  # angle limits from the joint limits
            bus.write2(k, "cw_angle_limit", int(np.clip(units_of_angle(s.lower), 0, 1023)))
            bus.write2(k, "ccw_angle_limit", int(np.clip(units_of_angle(s.upper), 0, 1023)))
        bus.configure(margin=cfg.servo_margin, slope=cfg.servo_slope, punch=cfg.servo_punch)
        present = bus.read_positions()
        bus.write_goals(present)
        bus.torque(True)
        self.actual = angle_of_units(present)
        self.started = True

    def positions(self) -> np.ndarray:
        return self.actual

    def prepare(self, t, q, times, samples) -> None:
        self._units = units_of_angle(q)
        self._true = np.zeros(q.shape)
        self._act = np.zeros(q.shape)

    def cycle(self) -> None:
        self.chain.step(self.dt)
        self.cycles += 1

    def read(self, k: int) -> None:
        if self._stop_requested:
            self._stop_requested = False
            raise ServoFault("quick stop requested", axis=None, cause="quick_stop")
        if k % self.every == 0:
            self.servo_bus.write_goals(self._units[k])
            self.actual = angle_of_units(self.servo_bus.read_positions())
        self._true[k] = self.chain.q
        self._act[k] = self.actual

    def record(self, log, n: int) -> None:
        log.true[:n, self.idx] = self._true[:n]
        log.actual[:n, self.idx] = self._act[:n]

    def request_quick_stop(self) -> None:
        self._stop_requested = True

    def quick_stop(self) -> bool:
        """Hold every servo where it is (a servo that does not answer: where it was last seen)."""
        if self.servo_bus is None:
            return False
        try:
            present = self.servo_bus.read_positions()
        except ServoFault:
            present = units_of_angle(self.actual)
        try:
            self.servo_bus.write_goals(present)
        except ServoFault:
            pass  # the servo bus itself failed: nothing more can be sent on it
        return False

    def close(self, tick: Tick | None) -> None:
        """Torque off, close the port and the pty."""
        try:
            if self.servo_bus is not None:
                try:
                    self.servo_bus.torque(False)
                except ServoFault:
                    pass
                self.servo_bus.port.closePort()
                self.servo_bus = None
        finally:
            if self.pty is not None:
                self.pty.close()
                self.pty = None
            self.started = False


#: the buses an actuator file may name (``bus:``), in the order the controller cycles them
ADAPTERS: dict[str, type[BusAdapter]] = {"ethercat": EthercatAdapter, "dynamixel": DynamixelAdapter}


def adapter_for_plant(plant: str) -> str:
    """The bus of a joint kind (plant) when no actuator file says: the first adapter listing it."""
    for bus, cls in ADAPTERS.items():
        if plant in cls.PLANTS:
            return bus
    kinds = [p for cls in ADAPTERS.values() for p in cls.PLANTS]
    raise InvalidInput(f"joint kind must be one of {kinds}, got {plant!r}")


__all__ = ["BusAdapter", "EthercatAdapter", "EthercatSim", "EthercatSoem", "DynamixelAdapter", "ADAPTERS",
           "adapter_for_plant", "ethercat_drives", "RX_FIELDS", "TX_FIELDS"]

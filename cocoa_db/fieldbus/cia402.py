"""CiA 402 drives (EPOS3-like) as one vectorised bank: state machine, Profile Position and
Cyclic Synchronous Position modes, trapezoidal profile generator, position control in
single or dual loop, following-error and communication faults.

All ``N`` drives of a :class:`DriveBank` advance together once per SYNC0 event
(:meth:`DriveBank.step`); every per-drive quantity is an ``(N,)`` array, so a bus of 19
drives costs about as much per cycle as one. Each drive still has its own object dictionary
(:attr:`DriveBank.ods`), whose entries read and write elements of those arrays, and its own
PDO mapping; process data reach the bank through :class:`ProcessDataIO`, a set of numpy
views onto the slaves' sync-manager memory.

Units. On the bus (PDOs and SDOs) the drive uses EPOS3's units: positions in quadcounts of
the motor encoder (qc), velocities in motor rpm, accelerations in rpm/s, current in mA.
Inside, everything is SI on the joint side: rad (or m for a prismatic axis), rad/s, Nm (N).
``gear_ratio`` is motor rad per joint unit and ``encoder_cpr`` motor counts per turn, so
``counts_per_unit = gear_ratio * encoder_cpr / (2 pi)``.

Control (a choice the thesis leaves open, see docs/control.md). The position PID runs at
the cycle rate (1 kHz) and commands motor torque through an ideal current loop: the EPOS3's
10 kHz PI current loop has a bandwidth far above the position loop's, so the current is
taken to follow its demand within the cycle, clipped to the current limit (object 0x4003).

    tau_joint = Kp e + Ki int(e) + Kd (v_d - v_motor) + Kvff v_d + Kaff a_d
    e = p_d - p_fb;  p_fb = motor encoder (single loop) or joint sensor (dual loop)

The derivative always uses the motor-encoder velocity (1st-order filtered difference): in
dual loop that is the "auxiliary" loop of Fig. 3.7 damping the drive train, while the
joint sensor closes the main position loop, so cable elasticity, backlash and joint
friction are inside the loop. Gains are REAL32 objects 0x4001 (single) / 0x4002 (dual),
sub 1..5 = Kp [Nm/rad], Ki [Nm/(rad s)], Kd [Nm s/rad], Kvff [Nm s/rad], Kaff [kg m^2].

Objects 0x4000-0x4010 are this simulation's own (manufacturer-specific range): 0x4000:01
control structure (1 single loop, 2 dual loop), 0x4003:01 current limit (mA), 0x4010:01/02
raw motor-encoder and joint-sensor counts.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from cocoa_db.fieldbus.coe import RO, RW, DataType, ObjectDictionary, ODEntry
from cocoa_db.fieldbus.pdo import EPOS3_RXPDO_1604, EPOS3_TXPDO_1A04, SIM_TXPDO_1A05, PdoTables

U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32, F32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32, DataType.REAL32


class State(enum.IntEnum):
    """CiA 402 power state machine states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


#: Statusword state bits (mask 0x6F, or 0x4F for the states where bit 5 is free); bit 4
#: "voltage enabled" is set while the power stage is on, as EPOS3 does (0x0037 enabled),
#: and bit 9 "remote" always.
STATUS_BITS = np.array([0x0000, 0x0240, 0x0221, 0x0223, 0x0237, 0x0217, 0x021F, 0x0208], dtype=np.int64)


def state_of_statusword(sw: int) -> State:
    """Decode a statusword with the CiA 402 masks."""
    if sw & 0x4F == 0x00:
        return State.NOT_READY_TO_SWITCH_ON
    if sw & 0x4F == 0x40:
        return State.SWITCH_ON_DISABLED
    if sw & 0x6F == 0x21:
        return State.READY_TO_SWITCH_ON
    if sw & 0x6F == 0x23:
        return State.SWITCHED_ON
    if sw & 0x6F == 0x27:
        return State.OPERATION_ENABLED
    if sw & 0x6F == 0x07:
        return State.QUICK_STOP_ACTIVE
    if sw & 0x4F == 0x0F:
        return State.FAULT_REACTION_ACTIVE
    if sw & 0x4F == 0x08:
        return State.FAULT
    raise ValueError(f"statusword 0x{sw:04X} matches no CiA 402 state")


class Cw:
    """Controlword commands (value) and bits."""

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    ENABLE_OPERATION = 0x0F
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    DISABLE_OPERATION = 0x07
    FAULT_RESET = 0x80
    NEW_SET_POINT = 0x10
    CHANGE_IMMEDIATELY = 0x20
    RELATIVE = 0x40
    HALT = 0x100


class Sw:
    """Statusword bits."""

    VOLTAGE_ENABLED = 0x10
    TARGET_REACHED = 0x400
    INTERNAL_LIMIT = 0x800
    SET_POINT_ACK = 0x1000  # PPM; "drive follows command value" in CSP
    FOLLOWING_ERROR = 0x2000


class Mode(enum.IntEnum):
    """Modes of operation (0x6060) this drive supports."""

    PROFILE_POSITION = 1
    CYCLIC_SYNC_POSITION = 8


# Decoded controlword commands.
_NONE, _DV, _QS, _SD, _SO, _EO = range(6)
_CMD_LUT = np.zeros(256, dtype=np.int64)
for _cw in range(256):
    if _cw & 0x82 == 0x00:
        _CMD_LUT[_cw] = _DV
    elif _cw & 0x86 == 0x02:
        _CMD_LUT[_cw] = _QS
    elif _cw & 0x87 == 0x06:
        _CMD_LUT[_cw] = _SD
    elif _cw & 0x8F == 0x07:
        _CMD_LUT[_cw] = _SO
    elif _cw & 0x8F == 0x0F:
        _CMD_LUT[_cw] = _EO

_S = State
_T = np.tile(np.arange(8, dtype=np.int64)[:, None], (1, 6))  # default: stay
_T[_S.SWITCH_ON_DISABLED, _SD] = _S.READY_TO_SWITCH_ON  # 2
_T[_S.READY_TO_SWITCH_ON, [_SO, _EO, _DV, _QS]] = [_S.SWITCHED_ON, _S.OPERATION_ENABLED, _S.SWITCH_ON_DISABLED, _S.SWITCH_ON_DISABLED]  # 3(+4), 7
_T[_S.SWITCHED_ON, [_EO, _SD, _DV, _QS]] = [_S.OPERATION_ENABLED, _S.READY_TO_SWITCH_ON, _S.SWITCH_ON_DISABLED, _S.SWITCH_ON_DISABLED]  # 4, 6, 10
_T[_S.OPERATION_ENABLED, [_SO, _SD, _DV, _QS]] = [_S.SWITCHED_ON, _S.READY_TO_SWITCH_ON, _S.SWITCH_ON_DISABLED, _S.QUICK_STOP_ACTIVE]  # 5, 8, 9, 11
_T[_S.QUICK_STOP_ACTIVE, _DV] = _S.SWITCH_ON_DISABLED  # 12
TRANSITIONS = _T

#: Error codes (0x603F) the simulated drive raises.
ERROR_FOLLOWING = 0x8611
ERROR_COMMUNICATION = 0x8100
ERROR_TEXT = {ERROR_FOLLOWING: "following error", ERROR_COMMUNICATION: "communication lost (sync manager watchdog or bus state)"}

_POWERED = np.zeros(8, dtype=bool)
_POWERED[[_S.OPERATION_ENABLED, _S.QUICK_STOP_ACTIVE, _S.FAULT_REACTION_ACTIVE]] = True

GAIN_NAMES = ("kp", "ki", "kd", "kvff", "kaff")


class Plant(Protocol):
    """What a drive bank needs from the mechanics it drives (``(N,)`` arrays)."""

    def step(self, motor_torque: np.ndarray, dt: float) -> None: ...

    def motor_counts(self) -> np.ndarray: ...

    def joint_counts(self) -> np.ndarray: ...


@dataclass(frozen=True)
class DriveAxis:
    """Static data of one drive's axis.

    ``name``: axis name; ``gear_ratio``: motor rad per joint unit (rad or m) [-] or [rad/m];
    ``encoder_cpr``: motor encoder counts per motor turn (quadrature) [-];
    ``joint_sensor_resolution``: joint units per joint-sensor count, 0 for none [rad];
    ``torque_constant`` [Nm/A]; ``rated_torque`` motor torque for 0x6077's per mille [Nm].
    """

    name: str
    gear_ratio: float
    encoder_cpr: int
    joint_sensor_resolution: float
    torque_constant: float
    rated_torque: float


class DriveBank:
    """``N`` CiA 402 drives stepped together; ``plant`` is the mechanics they drive.

    ``axes``: one :class:`DriveAxis` per drive; ``vendor_id`` / ``product_code`` go to 0x1018.
    """

    VENDOR_ID = 0x000000FB
    PRODUCT_CODE = 0x64400000

    def __init__(self, axes: Sequence[DriveAxis], plant: Plant, *, vendor_id: int = VENDOR_ID, product_code: int = PRODUCT_CODE):
        n = len(axes)
        self.n = n
        self.axes = tuple(axes)
        self.plant = plant
        self.vendor_id, self.product_code = vendor_id, product_code
        f = lambda v=0.0: np.full(n, v, dtype=np.float64)  # noqa: E731
        i = lambda v=0: np.full(n, v, dtype=np.int64)  # noqa: E731
        self.gear = np.array([a.gear_ratio for a in axes], dtype=np.float64)
        self.cpr = np.array([a.encoder_cpr for a in axes], dtype=np.float64)
        self.cpu = self.gear * self.cpr / (2 * math.pi)  # qc per joint unit
        self.rpm_per_ups = self.gear * 60.0 / (2 * math.pi)  # motor rpm per joint unit/s
        self.joint_res = np.array([a.joint_sensor_resolution for a in axes], dtype=np.float64)
        self.has_joint_sensor = self.joint_res > 0
        self.kt = np.array([a.torque_constant for a in axes], dtype=np.float64)
        self.rated_torque = np.array([a.rated_torque for a in axes], dtype=np.float64)

        # --- object storage in bus units (names as in pdo.OBJECT_NAMES) ----------------------
        self.a: dict[str, np.ndarray] = {
            "controlword": i(), "statusword": i(), "modes_of_operation": i(1), "modes_of_operation_display": i(1),
            "target_position": i(), "target_velocity": i(), "profile_velocity": i(1000), "profile_acceleration": i(10000),
            "profile_deceleration": i(10000), "position_actual": i(), "velocity_actual": i(), "torque_actual": i(),
            "current_actual": i(), "following_error_actual": i(), "following_error_actual_i16": i(),
            "digital_outputs": i(), "digital_inputs": i(), "epos_20c4_01": i(), "motor_encoder_position": i(),
            "joint_sensor_position": i(), "position_demand": i(),
        }
        # --- parameters (bus units where they are objects) -----------------------------------
        self.following_error_window = i(2000)  # qc (0x6065)
        self.position_window = i(50)  # qc (0x6067)
        self.position_window_time = i(10)  # ms (0x6068)
        self.max_profile_velocity = i(10000)  # rpm (0x607F)
        self.quick_stop_deceleration = i(50000)  # rpm/s (0x6085)
        self.quick_stop_option = i(2)  # 0x605A
        self.sw_limit_min = i(0)  # qc (0x607D:01); min >= max disables
        self.sw_limit_max = i(0)
        self.structure = i(1)  # 0x4000:01, 1 single loop, 2 dual loop
        self.current_limit = f(10.0)  # A (0x4003:01 in mA)
        self.gains = {1: {g: f() for g in GAIN_NAMES}, 2: {g: f() for g in GAIN_NAMES}}
        self.error_code = i()
        self.velocity_filter = 0.5  # weight of the newest difference in the velocity estimate

        # --- internal state (joint units) ---------------------------------------------------
        self.state = i(State.SWITCH_ON_DISABLED)  # NOT_READY -> SWITCH_ON_DISABLED after init
        self.prev_cw = i()
        self.p = f()  # position demand
        self.v = f()  # velocity demand
        self.a_d = f()  # acceleration demand
        self.ppm_target = f()
        self.ppm_vmax, self.ppm_acc, self.ppm_dec = f(1.0), f(1.0), f(1.0)
        self.buf_full = np.zeros(n, dtype=bool)
        self.buf_target, self.buf_vmax, self.buf_acc, self.buf_dec = f(), f(1.0), f(1.0), f(1.0)
        self.ack = np.zeros(n, dtype=bool)
        self.win_cycles = i()
        self.limit_active = np.zeros(n, dtype=bool)
        self.fe_flag = np.zeros(n, dtype=bool)
        self.csp_prev = f()
        self.csp_prev_v = f()
        self.integral = f()
        self.vel_motor = f()  # joint units/s from the motor encoder
        self.pos_motor = f()  # joint units from the motor encoder
        self.pos_joint = f()  # joint units from the joint sensor
        self.prev_motor_counts = np.asarray(plant.motor_counts(), dtype=np.int64).copy()
        self.torque = f()  # motor torque commanded [Nm]
        self.comm_ok = np.ones(n, dtype=bool)  # outputs valid (slave in OP)
        self.io: ProcessDataIO | None = None
        self._sample()
        self.ods = [self._make_od(k) for k in range(n)]
        self.pdo = [
            PdoTables(
                self.ods[k],
                rx={0x1604: EPOS3_RXPDO_1604},
                tx={0x1A04: EPOS3_TXPDO_1A04, 0x1A05: SIM_TXPDO_1A05},
                rx_assign=[0x1604],
                tx_assign=[0x1A04, 0x1A05],
                writable=lambda k=k: self.pdo_writable[k],
            )
            for k in range(n)
        ]
        self.pdo_writable = [True] * n  # set by the slave's ESC: True in PRE-OP only

    # ------------------------------------------------------------------------------------
    # object dictionary
    def _make_od(self, k: int) -> ObjectDictionary:
        od = ObjectDictionary(name=self.axes[k].name)
        a = self.a

        def arr(index, sub, name, dtype, access, store, *, mappable="", check=None, to_bus=None, from_bus=None):
            if to_bus is None:
                get = lambda: int(store[k]) if dtype.is_integer else float(store[k])  # noqa: E731
            else:
                get = lambda: to_bus(store[k])  # noqa: E731
            if access == RO:
                setter = None
            elif from_bus is None:
                def setter(v):
                    store[k] = v
            else:
                def setter(v):
                    store[k] = from_bus(v)
            od.add(ODEntry(index, sub, name, dtype, access, get, setter, mappable, check))

        not_enabled = lambda v: 0x08000022 if _POWERED[self.state[k]] else 0  # noqa: E731
        od.variable(0x1000, 0, "device type", U32, RO, 0x00020192)
        arr(0x1001, 0, "error register", U8, RO, self.error_code, to_bus=lambda e: 0x01 if e else 0)
        od.variable(0x1018, 1, "vendor id", U32, RO, self.vendor_id)
        od.variable(0x1018, 2, "product code", U32, RO, self.product_code)
        od.variable(0x1018, 3, "revision", U32, RO, 0x00010000)
        od.variable(0x1018, 4, "serial number", U32, RO, 0x1000 + k)
        arr(0x603F, 0, "error code", U16, RO, self.error_code, mappable="tx")
        arr(0x6040, 0, "controlword", U16, RW, a["controlword"], mappable="rx")
        arr(0x6041, 0, "statusword", U16, RO, a["statusword"], mappable="tx")
        arr(0x605A, 0, "quick stop option code", I16, RW, self.quick_stop_option, check=lambda v: 0 if v in (2, 6) else 0x06090030)
        arr(0x6060, 0, "modes of operation", I8, RW, a["modes_of_operation"], mappable="rx")
        arr(0x6061, 0, "modes of operation display", I8, RO, a["modes_of_operation_display"], mappable="tx")
        arr(0x6062, 0, "position demand value", I32, RO, a["position_demand"], mappable="tx")
        arr(0x6064, 0, "position actual value", I32, RO, a["position_actual"], mappable="tx")
        arr(0x6065, 0, "following error window", U32, RW, self.following_error_window)
        arr(0x6067, 0, "position window", U32, RW, self.position_window)
        arr(0x6068, 0, "position window time", U16, RW, self.position_window_time)
        arr(0x606C, 0, "velocity actual value", I32, RO, a["velocity_actual"], mappable="tx")
        od.variable(0x6076, 0, "motor rated torque (mNm)", U32, RO, int(round(self.rated_torque[k] * 1000)))
        arr(0x6077, 0, "torque actual value", I16, RO, a["torque_actual"], mappable="tx")
        arr(0x6078, 0, "current actual value", I16, RO, a["current_actual"], mappable="tx")
        arr(0x607A, 0, "target position", I32, RW, a["target_position"], mappable="rx")
        arr(0x607D, 1, "min software position limit", I32, RW, self.sw_limit_min)
        arr(0x607D, 2, "max software position limit", I32, RW, self.sw_limit_max)
        arr(0x607F, 0, "max profile velocity", U32, RW, self.max_profile_velocity)
        arr(0x6081, 0, "profile velocity", U32, RW, a["profile_velocity"], mappable="rx")
        arr(0x6083, 0, "profile acceleration", U32, RW, a["profile_acceleration"], mappable="rx", check=lambda v: 0 if v > 0 else 0x06090030)
        arr(0x6084, 0, "profile deceleration", U32, RW, a["profile_deceleration"], mappable="rx", check=lambda v: 0 if v > 0 else 0x06090030)
        arr(0x6085, 0, "quick stop deceleration", U32, RW, self.quick_stop_deceleration, check=lambda v: 0 if v > 0 else 0x06090030)
        od.variable(0x6086, 0, "motion profile type", I16, RW, 0, check=lambda v: 0 if v == 0 else 0x06090030)
        arr(0x60F4, 0, "following error actual value", I32, RO, a["following_error_actual"], mappable="tx")
        arr(0x20F4, 0, "following error actual value (i16)", I16, RO, a["following_error_actual_i16"], mappable="tx")
        arr(0x60FF, 0, "target velocity", I32, RW, a["target_velocity"], mappable="rx")
        od.variable(0x6502, 0, "supported drive modes", U32, RO, (1 << 0) | (1 << 7))
        arr(0x2078, 1, "digital outputs", U16, RW, a["digital_outputs"], mappable="rx")
        arr(0x2071, 1, "digital inputs", U16, RO, a["digital_inputs"], mappable="tx")
        arr(0x20C4, 1, "EPOS3 0x20C4:01 (simulated as 0)", U16, RO, a["epos_20c4_01"], mappable="tx")

        def check_structure(v):
            if _POWERED[self.state[k]]:
                return 0x08000022
            if v not in (1, 2) or (v == 2 and not self.has_joint_sensor[k]):
                return 0x06090030
            return 0

        arr(0x4000, 1, "control structure (1 single loop, 2 dual loop)", U8, RW, self.structure, check=check_structure)
        for idx, struct_id in ((0x4001, 1), (0x4002, 2)):
            for sub, g in enumerate(GAIN_NAMES, start=1):
                arr(idx, sub, f"{'single' if struct_id == 1 else 'dual'}-loop {g}", F32, RW, self.gains[struct_id][g],
                    check=lambda v: 0 if math.isfinite(v) and v >= 0 else 0x06090030)
        arr(0x4003, 1, "current limit (mA)", U32, RW, self.current_limit,
            to_bus=lambda x: int(round(x * 1000)), from_bus=lambda v: v / 1000.0, check=lambda v: 0 if v > 0 else 0x06090030)
        arr(0x4010, 1, "motor encoder position (qc)", I32, RO, a["motor_encoder_position"], mappable="tx")
        arr(0x4010, 2, "joint sensor position (counts)", I32, RO, a["joint_sensor_position"], mappable="tx")
        del not_enabled
        return od

    # ------------------------------------------------------------------------------------
    # ESC side
    def comm_lost(self, k: int) -> None:
        """The slave's ESC left OP (watchdog or master request): fault if not already."""
        self.comm_ok[k] = False
        if self.state[k] != State.FAULT and self.state[k] != State.FAULT_REACTION_ACTIVE and self.state[k] >= State.SWITCHED_ON:
            self._enter_fault(np.array([k]), ERROR_COMMUNICATION)

    def comm_restored(self, k: int) -> None:
        self.comm_ok[k] = True

    # ------------------------------------------------------------------------------------
    def _sample(self) -> None:
        """Read the sensors after a plant step; update the actual-value objects."""
        mc = np.asarray(self.plant.motor_counts(), dtype=np.int64)
        jc = np.asarray(self.plant.joint_counts(), dtype=np.int64)
        self.pos_motor = mc / self.cpu
        self.pos_joint = np.where(self.has_joint_sensor, jc * self.joint_res, self.pos_motor)
        self._mc, self._jc = mc, jc

    def _velocity(self, dt: float) -> None:
        raw = (self._mc - self.prev_motor_counts) / (self.cpu * dt)
        self.prev_motor_counts = self._mc
        w = self.velocity_filter
        self.vel_motor = w * raw + (1.0 - w) * self.vel_motor

    def _enter_fault(self, idx: np.ndarray, code: int) -> None:
        powered = _POWERED[self.state[idx]]
        self.state[idx] = np.where(powered, State.FAULT_REACTION_ACTIVE, State.FAULT)
        self.error_code[idx] = code
        # ramp down from where the motor actually is
        self.p[idx] = self._fb()[idx]
        self.v[idx] = self.vel_motor[idx]
        self.integral[idx] = 0.0

    def _fb(self) -> np.ndarray:
        return np.where(self.structure == 2, self.pos_joint, self.pos_motor)

    def step(self, dt: float) -> None:
        """One SYNC0 period: latch outputs, run state machine, profile, control, plant."""
        a = self.a
        if self.io is not None:
            self.io.latch_rx(a, self.comm_ok)
        cw = a["controlword"]
        self._velocity(dt)
        fb = self._fb()

        # -- state machine ------------------------------------------------------------------
        state_before = self.state.copy()
        reset = ((cw & 0x80) != 0) & ((self.prev_cw & 0x80) == 0) & (self.state == State.FAULT) & self.comm_ok
        cmd = np.where(self.comm_ok, _CMD_LUT[cw & 0xFF], _NONE)
        new_state = TRANSITIONS[self.state, cmd]
        if reset.any():
            new_state[reset] = State.SWITCH_ON_DISABLED
            self.error_code[reset] = 0
            self.fe_flag[reset] = False
        self.state = new_state
        entered_enabled = (self.state == State.OPERATION_ENABLED) & (state_before != State.OPERATION_ENABLED)
        entered_stop = (self.state == State.QUICK_STOP_ACTIVE) & (state_before != State.QUICK_STOP_ACTIVE)
        if entered_enabled.any() or entered_stop.any():
            e = entered_enabled | entered_stop
            self.p[e] = fb[e]
            self.v[e] = np.where(entered_stop[e], self.vel_motor[e], 0.0)
            self.ppm_target[entered_enabled] = fb[entered_enabled]
            self.buf_full[entered_enabled] = False
            self.csp_prev[entered_enabled] = fb[entered_enabled]
            self.csp_prev_v[entered_enabled] = 0.0
            self.integral[e] = 0.0
            self.win_cycles[entered_enabled] = 0

        # modes of operation display follows the requested mode when supported
        mode_req = a["modes_of_operation"]
        ok_mode = (mode_req == Mode.PROFILE_POSITION) | (mode_req == Mode.CYCLIC_SYNC_POSITION)
        mode_changed = ok_mode & (mode_req != a["modes_of_operation_display"])
        if mode_changed.any():
            a["modes_of_operation_display"][mode_changed] = mode_req[mode_changed]
            enabled = mode_changed & (self.state == State.OPERATION_ENABLED)
            self.p[enabled] = fb[enabled]
            self.v[enabled] = 0.0
            self.ppm_target[enabled] = fb[enabled]
            self.csp_prev[enabled] = fb[enabled]
            self.csp_prev_v[enabled] = 0.0
        mode = a["modes_of_operation_display"]
        enabled = self.state == State.OPERATION_ENABLED
        ppm = enabled & (mode == Mode.PROFILE_POSITION)
        csp = enabled & (mode == Mode.CYCLIC_SYNC_POSITION)
        stopping = (self.state == State.QUICK_STOP_ACTIVE) | (self.state == State.FAULT_REACTION_ACTIVE)

        target = a["target_position"] / self.cpu
        lim_on = self.sw_limit_min < self.sw_limit_max
        if lim_on.any():
            lo, hi = self.sw_limit_min / self.cpu, self.sw_limit_max / self.cpu
            clipped = lim_on & ((target < lo) | (target > hi))
            target = np.where(lim_on, np.clip(target, lo, hi), target)
        else:
            clipped = np.zeros(self.n, dtype=bool)

        p_old, v_old = self.p, self.v
        p_new, v_new = p_old.copy(), v_old.copy()

        # -- profile position ------------------------------------------------------------------
        if ppm.any():
            self._ppm(ppm, cw, target, clipped, fb, dt, p_new, v_new)
        # -- cyclic synchronous position -------------------------------------------------------
        if csp.any():
            p_new[csp] = target[csp]
            vc = (target - self.csp_prev) / dt
            v_new[csp] = vc[csp]
            self.csp_prev = np.where(csp, target, self.csp_prev)
            self.limit_active = np.where(csp, clipped, self.limit_active)
        # -- quick stop / fault reaction ramps ------------------------------------------------
        if stopping.any():
            dec = self.quick_stop_deceleration / self.rpm_per_ups
            vs = v_old - np.sign(v_old) * np.minimum(np.abs(v_old), dec * dt)
            p_new = np.where(stopping, p_old + 0.5 * (v_old + vs) * dt, p_new)
            v_new = np.where(stopping, vs, v_new)
            done = stopping & (vs == 0.0)
            if done.any():
                qs_done = done & (self.state == State.QUICK_STOP_ACTIVE) & (self.quick_stop_option == 2)
                self.state[qs_done] = State.SWITCH_ON_DISABLED
                self.state[done & (self.state == State.FAULT_REACTION_ACTIVE)] = State.FAULT

        powered = _POWERED[self.state]
        self.a_d = np.where(powered, (v_new - v_old) / dt, 0.0)
        self.p = np.where(powered, p_new, fb)
        self.v = np.where(powered, v_new, 0.0)

        # -- following error ---------------------------------------------------------------------
        fe_counts = np.rint((self.p - fb) * self.cpu).astype(np.int64)
        fe_window_on = self.following_error_window < 0xFFFFFFFF
        fe = (ppm | csp) & fe_window_on & (np.abs(fe_counts) > self.following_error_window)
        if fe.any():
            self.fe_flag |= fe
            self._enter_fault(np.flatnonzero(fe), ERROR_FOLLOWING)
            powered = _POWERED[self.state]

        # -- position control (PID over an ideal current loop) -------------------------------
        tau = self._control(powered, fb, dt)
        self.torque = tau
        self.plant.step(tau, dt)
        self.prev_cw = cw.copy()

        # -- actual values -------------------------------------------------------------------
        self._sample()
        self._publish(fe_counts, ppm, csp)
        if self.io is not None:
            self.io.publish_tx(a)

    def _ppm(self, ppm, cw, target, clipped, fb, dt, p_new, v_new) -> None:
        edge = ppm & ((cw & Cw.NEW_SET_POINT) != 0) & ((self.prev_cw & Cw.NEW_SET_POINT) == 0)
        done = (self.p == self.ppm_target) & (self.v == 0.0)
        if edge.any():
            a = self.a
            vmax = np.minimum(a["profile_velocity"], self.max_profile_velocity) / self.rpm_per_ups
            acc = a["profile_acceleration"] / self.rpm_per_ups
            dec = a["profile_deceleration"] / self.rpm_per_ups
            relative = (cw & Cw.RELATIVE) != 0
            value = np.where(relative, self.ppm_target + target, target)
            if relative.any() and (self.sw_limit_min < self.sw_limit_max).any():
                lim = self.sw_limit_min < self.sw_limit_max
                value = np.where(lim, np.clip(value, self.sw_limit_min / self.cpu, self.sw_limit_max / self.cpu), value)
            now = edge & (((cw & Cw.CHANGE_IMMEDIATELY) != 0) | done)
            buffered = edge & ~now & ~self.buf_full
            for dst, src in ((self.ppm_target, value), (self.ppm_vmax, vmax), (self.ppm_acc, acc), (self.ppm_dec, dec)):
                dst[now] = src[now]
            for dst, src in ((self.buf_target, value), (self.buf_vmax, vmax), (self.buf_acc, acc), (self.buf_dec, dec)):
                dst[buffered] = src[buffered]
            self.buf_full |= buffered
            self.ack |= now | buffered
            self.limit_active = np.where(now, clipped, self.limit_active)
            self.win_cycles[now] = 0
        self.ack &= (cw & Cw.NEW_SET_POINT) != 0
        # buffered set-point starts when the current one has finished
        start = ppm & done & self.buf_full
        if start.any():
            for dst, src in ((self.ppm_target, self.buf_target), (self.ppm_vmax, self.buf_vmax), (self.ppm_acc, self.buf_acc), (self.ppm_dec, self.buf_dec)):
                dst[start] = src[start]
            self.buf_full[start] = False
        halt = (cw & Cw.HALT) != 0
        pn, vn = trapezoid_step(self.p, self.v, self.ppm_target, self.ppm_vmax, self.ppm_acc, self.ppm_dec, dt, halt)
        p_new[ppm] = pn[ppm]
        v_new[ppm] = vn[ppm]

    def _control(self, powered: np.ndarray, fb: np.ndarray, dt: float) -> np.ndarray:
        dual = self.structure == 2
        g1, g2 = self.gains[1], self.gains[2]
        kp = np.where(dual, g2["kp"], g1["kp"])
        ki = np.where(dual, g2["ki"], g1["ki"])
        kd = np.where(dual, g2["kd"], g1["kd"])
        kvff = np.where(dual, g2["kvff"], g1["kvff"])
        kaff = np.where(dual, g2["kaff"], g1["kaff"])
        e = self.p - fb
        u = kp * e + ki * self.integral + kd * (self.v - self.vel_motor) + kvff * self.v + kaff * self.a_d
        tau_max = self.current_limit * self.kt
        tau = u / self.gear
        saturated = np.abs(tau) >= tau_max
        # conditional integration: no wind-up while the current is at its limit
        self.integral = np.where(powered & ~(saturated & (np.sign(e) == np.sign(u))), self.integral + e * dt, self.integral)
        self.integral = np.where(powered, self.integral, 0.0)
        return np.where(powered, np.clip(tau, -tau_max, tau_max), 0.0)

    def _publish(self, fe_counts, ppm, csp) -> None:
        a = self.a
        fb = self._fb()
        pos_counts = np.rint(fb * self.cpu).astype(np.int64)
        a["position_actual"][:] = _wrap32(pos_counts)
        a["position_demand"][:] = _wrap32(np.rint(self.p * self.cpu).astype(np.int64))
        a["velocity_actual"][:] = np.rint(self.vel_motor * self.rpm_per_ups)
        current = self.torque / self.kt
        a["current_actual"][:] = np.clip(np.rint(current * 1000.0), -32768, 32767)
        a["torque_actual"][:] = np.clip(np.rint(self.torque / self.rated_torque * 1000.0), -32768, 32767)
        a["following_error_actual"][:] = np.clip(fe_counts, -(2**31), 2**31 - 1)
        a["following_error_actual_i16"][:] = np.clip(fe_counts, -32768, 32767)
        a["motor_encoder_position"][:] = _wrap32(self._mc)
        a["joint_sensor_position"][:] = _wrap32(self._jc)
        sw = STATUS_BITS[self.state]
        # PPM: target reached when the profile is done and the actual position has stayed in the
        # window for the window time; halted drives report it once stopped.
        inside = np.abs(self.ppm_target * self.cpu - pos_counts) <= self.position_window
        done = (self.p == self.ppm_target) & (self.v == 0.0)
        self.win_cycles = np.where(ppm & done & inside, self.win_cycles + 1, 0)
        halted = ppm & ((a["controlword"] & Cw.HALT) != 0) & (self.v == 0.0)
        reached = ppm & ((self.win_cycles >= np.maximum(self.position_window_time, 1)) | halted)
        sw = sw | np.where(reached, Sw.TARGET_REACHED, 0)
        sw = sw | np.where(ppm & self.ack, Sw.SET_POINT_ACK, 0) | np.where(csp, Sw.SET_POINT_ACK, 0)
        sw = sw | np.where((ppm | csp) & self.limit_active, Sw.INTERNAL_LIMIT, 0)
        sw = sw | np.where(self.fe_flag, Sw.FOLLOWING_ERROR, 0)
        a["statusword"][:] = sw


def _wrap32(x: np.ndarray) -> np.ndarray:
    """Two's-complement wrap to int32 range (positions roll over like on the bus)."""
    return ((x + 2**31) % 2**32) - 2**31


def trapezoid_step(p, v, target, vmax, acc, dec, dt, halt=None):
    """One step of the online trapezoidal profile generator (all ``(N,)``).

    Moves demand position ``p`` / velocity ``v`` toward ``target`` accelerating with ``acc``
    up to ``vmax`` and braking with ``dec`` so as to stop on the target; where ``halt`` is
    set, brakes to a stop instead. Returns ``(p_next, v_next)``.
    """
    d = target - p
    dist = np.abs(d)
    h = 0.5 * dec * dt
    v_brake = -h + np.sqrt(h * h + 2.0 * dec * dist)
    vt = np.sign(d) * np.minimum(vmax, v_brake)
    if halt is not None:
        vt = np.where(halt, 0.0, vt)
    dv = vt - v
    speeding_up = (vt * v >= 0.0) & (np.abs(vt) > np.abs(v))
    lim = np.where(speeding_up, acc, dec) * dt
    v_next = v + np.clip(dv, -lim, lim)
    p_next = p + 0.5 * (v + v_next) * dt
    d_next = target - p_next
    crossed = (d_next * d <= 0.0) | (np.abs(d_next) < 1e-12)
    snap = crossed & (np.abs(v_next) <= dec * dt * (1.0 + 1e-9) + 1e-12)
    if halt is not None:
        snap &= ~halt
    p_next = np.where(snap, target, p_next)
    v_next = np.where(snap, 0.0, v_next)
    return p_next, v_next


class ProcessDataIO:
    """Numpy views of a bank's slaves' sync-manager memory.

    ``rx_groups`` / ``tx_groups``: lists of ``(bank_indices, view)`` where ``view`` is a
    structured array over the ESC memory of those slaves (identically mapped, back to back).
    """

    def __init__(self, rx_groups, tx_groups):
        self.rx_groups = [(np.asarray(i, dtype=np.int64), v, list(v.dtype.names)) for i, v in rx_groups]
        self.tx_groups = [(np.asarray(i, dtype=np.int64), v, list(v.dtype.names)) for i, v in tx_groups]
        self._rx_full = [len(i) == 0 or (np.array_equal(i, np.arange(i[0], i[0] + len(i)))) for i, _, _ in self.rx_groups]

    def latch_rx(self, arrays: dict[str, np.ndarray], valid: np.ndarray) -> None:
        for (idx, view, names) in self.rx_groups:
            ok = valid[idx]
            if ok.all():
                for name in names:
                    if name in arrays:
                        arrays[name][idx] = view[name]
            elif ok.any():
                sel = idx[ok]
                for name in names:
                    if name in arrays:
                        arrays[name][sel] = view[name][ok]

    def publish_tx(self, arrays: dict[str, np.ndarray]) -> None:
        for (idx, view, names) in self.tx_groups:
            for name in names:
                if name in arrays:
                    view[name] = arrays[name][idx]


__all__ = [
    "State",
    "STATUS_BITS",
    "state_of_statusword",
    "Cw",
    "Sw",
    "Mode",
    "TRANSITIONS",
    "ERROR_FOLLOWING",
    "ERROR_COMMUNICATION",
    "ERROR_TEXT",
    "GAIN_NAMES",
    "Plant",
    "DriveAxis",
    "DriveBank",
    "trapezoid_step",
    "ProcessDataIO",
]

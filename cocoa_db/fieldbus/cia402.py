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

Objects 0x4000-0x4012 are this simulation's own (manufacturer-specific range): 0x4000:01
control structure (1 single loop, 2 dual loop), 0x4003:01 current limit (mA), 0x4010:01/02
raw motor-encoder and joint-sensor counts, 0x4011 a text describing the simulated axis (longer
than one mailbox: read in segments), 0x4012 a free text label the master may write. 0x1C00
(sync-manager communication types) and 0x1008 (device name) are the CiA 301 objects a master
reads during start-up.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from cocoa_db.accel import njit
from cocoa_db.fieldbus.coe import RO, RW, DataType, ObjectDictionary, ODEntry
from cocoa_db.fieldbus.pdo import EPOS3_RXPDO_1604, EPOS3_TXPDO_1A04, SIM_TXPDO_1A05, PdoTables
from cocoa_db.validate import check_positive

U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32, F32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32, DataType.REAL32
STR = DataType.VISIBLE_STRING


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


#: (mask, value, state) of the statusword, tested in this order
_STATUSWORD_PATTERNS = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def state_of_statusword(sw: int) -> State:
    """Decode a statusword with the CiA 402 masks."""
    for mask, value, state in _STATUSWORD_PATTERNS:
        if sw & mask == value:
            return state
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

_SOD, _OE, _QSA, _FRA, _FAULT = (int(_S.SWITCH_ON_DISABLED), int(_S.OPERATION_ENABLED), int(_S.QUICK_STOP_ACTIVE),
                                 int(_S.FAULT_REACTION_ACTIVE), int(_S.FAULT))
_any = np.count_nonzero  # the cheapest "any" on small arrays
_SW_CSP_ENABLED = int(STATUS_BITS[_OE]) | 0x1000  # operation enabled, drive follows the command value
#: TxPDO objects that change only on a state or mode change
_STATIC_TX = frozenset({"modes_of_operation_display", "digital_inputs", "epos_20c4_01", "error_code"})


#: SDO abort codes of the object checks (CiA 301)
_ABORT_VALUE_RANGE = 0x06090030
_ABORT_DEVICE_STATE = 0x08000022


def _accept(ok: bool) -> int:
    """An object check's answer: 0 (accept) or the value-range abort code."""
    return 0 if ok else _ABORT_VALUE_RANGE


def _positive(v) -> int:
    return _accept(v > 0)


class Plant(Protocol):
    """What a drive bank needs from the mechanics it drives (``(N,)`` arrays)."""

    def step(self, motor_torque: np.ndarray, dt: float) -> None: ...

    def motor_counts(self) -> np.ndarray: ...

    def joint_counts(self) -> np.ndarray: ...


@dataclass(frozen=True)
class DriveAxis:
    """Static data of one drive's axis ("u" = the joint unit: rad, or m for a linear axis)."""

    #: axis (joint) name
    name: str
    #: motor rad per joint unit (gearhead x belt or spindle) [rad/u]
    gear_ratio: float
    #: motor encoder counts per motor turn, quadrature [-]
    encoder_cpr: int
    #: joint units per joint-sensor count, 0 for no joint sensor [u]
    joint_sensor_resolution: float
    #: motor torque constant [Nm/A]
    torque_constant: float
    #: motor rated torque, the 1000 per mille of object 0x6077 [Nm]
    rated_torque: float

    def __post_init__(self):
        for name in ("gear_ratio", "encoder_cpr", "torque_constant", "rated_torque"):
            check_positive(f"DriveAxis {self.name!r}: {name}", getattr(self, name))
        check_positive(f"DriveAxis {self.name!r}: joint_sensor_resolution", self.joint_sensor_resolution, strict=False)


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
        self._init_axis_constants()
        self._init_objects()
        self._init_parameters()
        self._init_motion_state()
        self._init_fast_paths()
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

    def _full(self, value: float = 0.0) -> np.ndarray:
        """``(N,)`` float64 array of ``value``."""
        return np.full(self.n, value, dtype=np.float64)

    def _full_int(self, value: int = 0) -> np.ndarray:
        """``(N,)`` int64 array of ``value``."""
        return np.full(self.n, value, dtype=np.int64)

    def _init_axis_constants(self) -> None:
        """Per-axis unit conversions from the :class:`DriveAxis` data."""
        axes = self.axes
        self.gear = np.array([a.gear_ratio for a in axes], dtype=np.float64)
        self.cpr = np.array([a.encoder_cpr for a in axes], dtype=np.float64)
        self.cpu = self.gear * self.cpr / (2 * math.pi)  # qc per joint unit
        self.rpm_per_ups = self.gear * 60.0 / (2 * math.pi)  # motor rpm per joint unit/s
        self.joint_res = np.array([a.joint_sensor_resolution for a in axes], dtype=np.float64)
        self.has_joint_sensor = self.joint_res > 0
        self.kt = np.array([a.torque_constant for a in axes], dtype=np.float64)
        self.rated_torque = np.array([a.rated_torque for a in axes], dtype=np.float64)
        self.inv_cpu = 1.0 / self.cpu
        self.inv_gear = 1.0 / self.gear
        self.ma_per_nm = 1000.0 / self.kt
        self.permille_per_nm = 1000.0 / self.rated_torque
        self._jc_to_counts = self.joint_res * self.cpu

    def _init_objects(self) -> None:
        """Object storage in bus units (names as in pdo.OBJECT_NAMES) and the actual values."""
        i = self._full_int
        self.a: dict[str, np.ndarray] = {
            "controlword": i(), "statusword": i(), "modes_of_operation": i(1), "modes_of_operation_display": i(1),
            "target_position": i(), "target_velocity": i(), "profile_velocity": i(1000), "profile_acceleration": i(10000),
            "profile_deceleration": i(10000), "digital_outputs": i(), "digital_inputs": i(), "epos_20c4_01": i(),
        }
        # actual values are computed from the drive's state when read (SDO) or mapped (PDO)
        self.actuals = {
            "position_actual": self._position_actual,
            "position_demand": lambda: (self.p * self.cpu).astype(np.int64).astype(np.int32),
            "velocity_actual": lambda: self.vel_motor * self.rpm_per_ups,
            # |torque| <= current limit * kt and the limit is at most 32.767 A: no clipping needed
            "current_actual": lambda: self.torque * self.ma_per_nm,
            "torque_actual": lambda: np.minimum(np.maximum(self.torque * self.permille_per_nm, -32768.0), 32767.0),
            "following_error_actual": lambda: np.minimum(np.maximum(self._fe_counts, -2147483648.0), 2147483647.0),
            "following_error_actual_i16": lambda: np.minimum(np.maximum(self._fe_counts, -32768.0), 32767.0),
            "motor_encoder_position": lambda: self._mc,  # wraps to int32 on assignment, like the counter
            "joint_sensor_position": lambda: self._jc,
        }

    def _init_parameters(self) -> None:
        """Parameters, in bus units where they are objects."""
        f, i = self._full, self._full_int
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

    def _init_motion_state(self) -> None:
        """The internal state, in joint units."""
        n, f, i = self.n, self._full, self._full_int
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
        self.prev_motor_counts = np.array(self.plant.motor_counts(), dtype=np.int64)
        self.torque = f()  # motor torque commanded [Nm]
        self.comm_ok = np.zeros(n, dtype=bool)  # outputs valid: the slave's ESC is in OP
        self.io: ProcessDataIO | None = None

    def _init_fast_paths(self) -> None:
        """Masks and flags that let :meth:`step` skip work, recomputed by :meth:`_invalidate`."""
        n, f = self.n, self._full
        self._true = np.ones(n, dtype=bool)
        self._false = np.zeros(n, dtype=bool)
        self._ppm_mask, self._csp_mask = self._false, self._false
        self._fe_counts = f()
        self._gains_cache = None
        self._dual_any = False
        self._limits_any = False
        self._lim_lo, self._lim_hi = f(-np.inf), f(np.inf)
        self._all_csp = False  # fast path flag: every drive enabled in CSP
        self._comm_all_ok = False
        self._fe_any = False
        self._static_dirty = True
        self._dual_mask = self._false
        self._vel_dt = -1.0
        self.use_kernel = _pid_kernel is not None

    # ------------------------------------------------------------------------------------
    # object dictionary
    def _make_od(self, k: int) -> ObjectDictionary:
        """Drive ``k``'s object dictionary; its entries read and write element ``k`` of the bank's arrays."""
        od = ObjectDictionary(name=self.axes[k].name)
        add = self._od_adder(od, k)
        self._add_identity_objects(od, add, k)
        self._add_cia402_objects(od, add, k)
        self._add_vendor_objects(add, k)
        return od

    def _od_adder(self, od: ObjectDictionary, k: int):
        """``add(index, sub, name, dtype, access, store, ...)``: an entry of ``od`` backed by
        ``store[k]`` (an array), or by a computed actual value when ``store`` names one."""
        def add(index, sub, name, dtype, access, store, *, mappable="", check=None, to_bus=None, from_bus=None, hook=None):
            if isinstance(store, str):  # a computed actual value
                fn = self.actuals[store]
                half = 2 ** (dtype.bits - 1)

                def get_actual(fn=fn, half=half):  # two's-complement wrap, as the PDO assignment does
                    return (int(np.asarray(fn()[k]).astype(np.int64)) + half) % (2 * half) - half

                od.add(ODEntry(index, sub, name, dtype, access, get_actual, None, mappable, check))
                return
            if to_bus is None:
                get = lambda: int(store[k]) if dtype.is_integer else float(store[k])  # noqa: E731
            else:
                get = lambda: to_bus(store[k])  # noqa: E731
            if access == RO:
                setter = None
            else:
                def setter(v):
                    store[k] = v if from_bus is None else from_bus(v)
                    if hook is not None:
                        hook()
            od.add(ODEntry(index, sub, name, dtype, access, get, setter, mappable, check))

        return add

    def _add_identity_objects(self, od: ObjectDictionary, add, k: int) -> None:
        """CiA 301 communication objects: device type, error register, identity (0x1018)."""
        od.variable(0x1000, 0, "device type", U32, RO, 0x00020192)
        add(0x1001, 0, "error register", U8, RO, self.error_code, to_bus=lambda e: 0x01 if e else 0)
        od.variable(0x1018, 1, "vendor id", U32, RO, self.vendor_id)
        od.variable(0x1018, 2, "product code", U32, RO, self.product_code)
        od.variable(0x1018, 3, "revision", U32, RO, 0x00010000)
        od.variable(0x1018, 4, "serial number", U32, RO, 0x1000 + k)
        od.variable(0x1008, 0, "manufacturer device name", STR, RO, "EPOS3 70/10 EtherCAT")
        # sync manager communication types (read by a master's PDO mapping): mailbox out,
        # mailbox in, outputs, inputs
        od.variable(0x1C00, 0, "SM communication type count", U8, RO, 4)
        for sm, kind in enumerate((1, 2, 3, 4), start=1):
            od.variable(0x1C00, sm, f"SM{sm - 1} communication type", U8, RO, kind)
        a = self.axes[k]
        od.variable(0x4011, 0, "simulated axis description", STR, RO,
                    f"simulated EPOS3 axis {a.name}: gear ratio {a.gear_ratio:.6g} motor rad per joint unit, motor encoder "
                    f"{a.encoder_cpr} qc per turn, joint sensor {a.joint_sensor_resolution:.6g} joint units per count, torque "
                    f"constant {a.torque_constant:.6g} Nm/A, rated torque {a.rated_torque:.6g} Nm")
        od.variable(0x4012, 0, "axis label (free text set by the master)", STR, RW, a.name)

    def _add_cia402_objects(self, od: ObjectDictionary, add, k: int) -> None:
        """The CiA 402 device profile objects (0x603F-0x6502)."""
        a = self.a
        add(0x603F, 0, "error code", U16, RO, self.error_code, mappable="tx")
        add(0x6040, 0, "controlword", U16, RW, a["controlword"], mappable="rx")
        add(0x6041, 0, "statusword", U16, RO, a["statusword"], mappable="tx")
        add(0x605A, 0, "quick stop option code", I16, RW, self.quick_stop_option, check=lambda v: _accept(v in (2, 6)))
        add(0x6060, 0, "modes of operation", I8, RW, a["modes_of_operation"], mappable="rx")
        add(0x6061, 0, "modes of operation display", I8, RO, a["modes_of_operation_display"], mappable="tx")
        add(0x6062, 0, "position demand value", I32, RO, "position_demand", mappable="tx")
        add(0x6064, 0, "position actual value", I32, RO, "position_actual", mappable="tx")
        add(0x6065, 0, "following error window", U32, RW, self.following_error_window)
        add(0x6067, 0, "position window", U32, RW, self.position_window)
        add(0x6068, 0, "position window time", U16, RW, self.position_window_time)
        add(0x606C, 0, "velocity actual value", I32, RO, "velocity_actual", mappable="tx")
        od.variable(0x6076, 0, "motor rated torque (mNm)", U32, RO, int(round(self.rated_torque[k] * 1000)))
        add(0x6077, 0, "torque actual value", I16, RO, "torque_actual", mappable="tx")
        add(0x6078, 0, "current actual value", I16, RO, "current_actual", mappable="tx")
        add(0x607A, 0, "target position", I32, RW, a["target_position"], mappable="rx")
        add(0x607D, 1, "min software position limit", I32, RW, self.sw_limit_min, hook=self._invalidate)
        add(0x607D, 2, "max software position limit", I32, RW, self.sw_limit_max, hook=self._invalidate)
        add(0x607F, 0, "max profile velocity", U32, RW, self.max_profile_velocity)
        add(0x6081, 0, "profile velocity", U32, RW, a["profile_velocity"], mappable="rx")
        add(0x6083, 0, "profile acceleration", U32, RW, a["profile_acceleration"], mappable="rx", check=_positive)
        add(0x6084, 0, "profile deceleration", U32, RW, a["profile_deceleration"], mappable="rx", check=_positive)
        add(0x6085, 0, "quick stop deceleration", U32, RW, self.quick_stop_deceleration, check=_positive)
        od.variable(0x6086, 0, "motion profile type", I16, RW, 0, check=lambda v: _accept(v == 0))
        add(0x60F4, 0, "following error actual value", I32, RO, "following_error_actual", mappable="tx")
        add(0x20F4, 0, "following error actual value (i16)", I16, RO, "following_error_actual_i16", mappable="tx")
        add(0x60FF, 0, "target velocity", I32, RW, a["target_velocity"], mappable="rx")
        od.variable(0x6502, 0, "supported drive modes", U32, RO, (1 << 0) | (1 << 7))

    def _add_vendor_objects(self, add, k: int) -> None:
        """EPOS3 digital I/O and this simulation's own objects (0x4000-0x4010, see the module docstring)."""
        a = self.a
        add(0x2078, 1, "digital outputs", U16, RW, a["digital_outputs"], mappable="rx")
        add(0x2071, 1, "digital inputs", U16, RO, a["digital_inputs"], mappable="tx")
        add(0x20C4, 1, "EPOS3 0x20C4:01 (simulated as 0)", U16, RO, a["epos_20c4_01"], mappable="tx")

        def check_structure(v):
            if _POWERED[self.state[k]]:
                return _ABORT_DEVICE_STATE
            return _accept(v in (1, 2) and not (v == 2 and not self.has_joint_sensor[k]))

        add(0x4000, 1, "control structure (1 single loop, 2 dual loop)", U8, RW, self.structure, check=check_structure,
            hook=self._invalidate)
        for idx, struct_id in ((0x4001, 1), (0x4002, 2)):
            for sub, g in enumerate(GAIN_NAMES, start=1):
                add(idx, sub, f"{'single' if struct_id == 1 else 'dual'}-loop {g}", F32, RW, self.gains[struct_id][g],
                    check=lambda v: _accept(math.isfinite(v) and v >= 0), hook=self._invalidate)
        add(0x4003, 1, "current limit (mA)", U32, RW, self.current_limit,
            to_bus=lambda x: int(round(x * 1000)), from_bus=lambda v: v / 1000.0,
            check=lambda v: _accept(0 < v <= 32767),
            hook=self._invalidate)
        add(0x4010, 1, "motor encoder position (qc)", I32, RO, "motor_encoder_position", mappable="tx")
        add(0x4010, 2, "joint sensor position (counts)", I32, RO, "joint_sensor_position", mappable="tx")

    # ------------------------------------------------------------------------------------
    # ESC side
    def comm_lost(self, k: int) -> None:
        """The slave's ESC left OP (watchdog or master request): fault if switched on."""
        self.comm_ok[k] = False
        self._comm_all_ok = False
        self._all_csp = False
        if self.state[k] in (_S.SWITCHED_ON, _OE, _QSA):
            self._enter_fault(np.array([k]), ERROR_COMMUNICATION)

    def comm_restored(self, k: int) -> None:
        """The slave's ESC is in OP again: its outputs are valid."""
        self.comm_ok[k] = True
        self._comm_all_ok = bool(self.comm_ok.all())

    # ------------------------------------------------------------------------------------
    def _sample(self) -> None:
        """Read the sensors after a plant step: feedback position (motor encoder, or joint
        sensor where the loop is dual) in joint units and in bus counts."""
        mc = self.plant.motor_counts()
        jc = self.plant.joint_counts()
        self.pos_motor = mc * self.inv_cpu
        if self._dual_any:
            dual = self._dual_mask  # only axes with a joint sensor can be dual
            self.pos_joint = jc * self.joint_res
            self._fb_now = np.where(dual, self.pos_joint, self.pos_motor)
            self._pos_counts = np.where(dual, np.rint(jc * self._jc_to_counts), mc).astype(np.int64)
        else:
            self.pos_joint = self._fb_now = self.pos_motor
            self._pos_counts = mc
        self._mc, self._jc = mc, jc

    def _velocity(self, dt: float) -> None:
        # first-order filtered difference of the motor encoder
        if dt != self._vel_dt:
            self._vel_gain = self.velocity_filter * self.inv_cpu / dt
            self._vel_dt = dt
        self.vel_motor = self.vel_motor * (1.0 - self.velocity_filter) + (self._mc - self.prev_motor_counts) * self._vel_gain
        self.prev_motor_counts = self._mc.copy()  # the plant reuses its count buffer

    def _enter_fault(self, idx: np.ndarray, code: int) -> None:
        powered = _POWERED[self.state[idx]]
        self.state[idx] = np.where(powered, _FRA, _FAULT)
        self.error_code[idx] = code
        # ramp down from where the motor actually is
        self.p[idx] = self._fb()[idx]
        self.v[idx] = self.vel_motor[idx]
        self.integral[idx] = 0.0
        self._all_csp = False

    def _fb(self) -> np.ndarray:
        return self._fb_now

    def _gain_arrays(self) -> tuple[np.ndarray, ...]:
        if self._gains_cache is None:
            dual = self.structure == 2
            g1, g2 = self.gains[1], self.gains[2]
            kp, ki, kd, kvff, kaff = (np.where(dual, g2[g], g1[g]) for g in GAIN_NAMES)
            tau_max = self.current_limit * self.kt
            i_max = np.where(ki > 0, tau_max * self.gear / np.where(ki > 0, ki, 1.0), 0.0)
            self._gains_cache = (kp, ki, kd, kd + kvff, kaff, tau_max, i_max)
            self._gains_matrix = np.ascontiguousarray(np.stack(self._gains_cache))
        return self._gains_cache

    def _invalidate(self, *_):
        self._gains_cache = None
        self._dual_mask = self.structure == 2
        self._dual_any = bool(_any(self._dual_mask))
        if self.io is not None or hasattr(self, "_mc"):
            self._sample()
        lim_on = self.sw_limit_min < self.sw_limit_max
        self._limits_any = bool(_any(lim_on))
        self._lim_lo = np.where(lim_on, self.sw_limit_min * self.inv_cpu, -np.inf)
        self._lim_hi = np.where(lim_on, self.sw_limit_max * self.inv_cpu, np.inf)

    def step(self, dt: float) -> None:
        """One SYNC0 period: latch outputs, run state machine, profile, control, plant."""
        a = self.a
        if self.io is not None:
            self.io.latch_rx(a, self.comm_ok, self._comm_all_ok)
        cw = a["controlword"]
        self._velocity(dt)
        # fast path: every drive enabled in CSP and neither the controlword nor the requested
        # mode changed since last cycle, so no transition can happen
        if self._all_csp and not _any(cw != self.prev_cw) and not _any(a["modes_of_operation"] != 8):
            self._step_csp(dt)
            self.plant.step(self.torque, dt)
            self._sample()
            if self._fe_any:
                self._publish()
            elif self._limits_any:  # every drive enabled in CSP: only bit 11 can differ
                a["statusword"][:] = _SW_CSP_ENABLED | (self.limit_active * Sw.INTERNAL_LIMIT)
            else:
                a["statusword"][:] = _SW_CSP_ENABLED
        else:
            cmd = _CMD_LUT[cw & 0xFF] if self._comm_all_ok else np.where(self.comm_ok, _CMD_LUT[cw & 0xFF], _NONE)
            self._step_general(dt, cw, TRANSITIONS[self.state, cmd])
            self.plant.step(self.torque, dt)
            self.prev_cw = cw.copy()
            self._sample()
            self._publish()
            self._static_dirty = True
        if self.io is not None:
            self.io.publish_tx(self.tx_value, self._static_dirty)
            self._static_dirty = False

    def _step_csp(self, dt: float) -> None:
        """Fast path: every drive enabled in CSP, no state change, no mode change."""
        fb = self._fb()
        target = self.a["target_position"] * self.inv_cpu
        if self._limits_any:
            target, clipped = self._clip_limits(target)
            self.limit_active = clipped
        v_new = (target - self.csp_prev) * (1.0 / dt)
        self.a_d = (v_new - self.v) * (1.0 / dt)
        self.p = target
        self.v = v_new
        self.csp_prev = target
        self._ppm_mask = self._false
        self._csp_mask = self._true
        self._check_following(fb, True)
        self.torque = self._control(True if not self._fe_any else _POWERED[self.state], fb, dt)

    def _clip_limits(self, target):
        out = np.minimum(np.maximum(target, self._lim_lo), self._lim_hi)
        return out, out != target

    def _check_following(self, fb, active) -> None:
        fe_counts = (self.p - fb) * self.cpu
        self._fe_counts = fe_counts
        fe = np.abs(fe_counts) > self.following_error_window
        if active is not True:
            fe &= active
        if _any(fe):
            self.fe_flag |= fe
            self._fe_any = True
            self._enter_fault(np.flatnonzero(fe), ERROR_FOLLOWING)

    def _step_general(self, dt: float, cw: np.ndarray, new_state: np.ndarray) -> None:
        a = self.a
        fb = self._fb()
        state_before = self.state
        reset = ((cw & 0x80) != 0) & ((self.prev_cw & 0x80) == 0) & (state_before == _FAULT) & self.comm_ok
        if _any(reset):
            new_state = new_state.copy()
            new_state[reset] = _SOD
            self.error_code[reset] = 0
            self.fe_flag[reset] = False
            self._fe_any = bool(_any(self.fe_flag))
        self.state = new_state
        entered_enabled = (new_state == _OE) & (state_before != _OE)
        entered_stop = (new_state == _QSA) & (state_before != _QSA)
        if _any(entered_enabled) or _any(entered_stop):
            e = entered_enabled | entered_stop
            self.p[e] = fb[e]
            self.v[e] = np.where(entered_stop[e], self.vel_motor[e], 0.0)
            self.ppm_target[entered_enabled] = fb[entered_enabled]
            self.buf_full[entered_enabled] = False
            self.csp_prev[entered_enabled] = fb[entered_enabled]
            self.integral[e] = 0.0
            self.win_cycles[entered_enabled] = 0

        # modes of operation display follows the requested mode when supported
        mode_req = a["modes_of_operation"]
        ok_mode = (mode_req == Mode.PROFILE_POSITION) | (mode_req == Mode.CYCLIC_SYNC_POSITION)
        mode_changed = ok_mode & (mode_req != a["modes_of_operation_display"])
        if _any(mode_changed):
            a["modes_of_operation_display"][mode_changed] = mode_req[mode_changed]
            enabled = mode_changed & (self.state == _OE)
            self.p[enabled] = fb[enabled]
            self.v[enabled] = 0.0
            self.ppm_target[enabled] = fb[enabled]
            self.csp_prev[enabled] = fb[enabled]
        mode = a["modes_of_operation_display"]
        enabled = self.state == _OE
        ppm = enabled & (mode == Mode.PROFILE_POSITION)
        csp = enabled & (mode == Mode.CYCLIC_SYNC_POSITION)
        stopping = (self.state == _QSA) | (self.state == _FRA)

        target = a["target_position"] * self.inv_cpu
        if self._limits_any:
            target, clipped = self._clip_limits(target)
        else:
            clipped = np.zeros(self.n, dtype=bool)

        p_old, v_old = self.p, self.v
        p_new, v_new = p_old.copy(), v_old.copy()
        if _any(ppm):
            self._ppm(ppm, cw, target, clipped, dt, p_new, v_new)
        if _any(csp):
            p_new[csp] = target[csp]
            vc = (target - self.csp_prev) / dt
            v_new[csp] = vc[csp]
            self.limit_active = np.where(csp, clipped, self.limit_active)
        self.csp_prev = np.where(csp, target, fb)
        if _any(stopping):
            dec = self.quick_stop_deceleration / self.rpm_per_ups
            vs = v_old - np.sign(v_old) * np.minimum(np.abs(v_old), dec * dt)
            p_new = np.where(stopping, p_old + 0.5 * (v_old + vs) * dt, p_new)
            v_new = np.where(stopping, vs, v_new)
            done = stopping & (vs == 0.0)
            if _any(done):
                qs_done = done & (self.state == _QSA) & (self.quick_stop_option == 2)
                self.state[qs_done] = _SOD
                self.state[done & (self.state == _FRA)] = _FAULT

        powered = _POWERED[self.state]
        self.a_d = np.where(powered, (v_new - v_old) / dt, 0.0)
        self.p = np.where(powered, p_new, fb)
        self.v = np.where(powered, v_new, 0.0)
        self._ppm_mask, self._csp_mask = ppm, csp
        self._check_following(fb, ppm | csp)
        powered = _POWERED[self.state]
        self.torque = self._control(powered, fb, dt)
        self._all_csp = bool(not _any(self.state != _OE) and not _any(mode != Mode.CYCLIC_SYNC_POSITION)) and self._comm_all_ok

    def _ppm(self, ppm, cw, target, clipped, dt, p_new, v_new) -> None:
        edge = ppm & ((cw & Cw.NEW_SET_POINT) != 0) & ((self.prev_cw & Cw.NEW_SET_POINT) == 0)
        done = (self.p == self.ppm_target) & (self.v == 0.0)
        if _any(edge):
            a = self.a
            vmax = np.minimum(a["profile_velocity"], self.max_profile_velocity) / self.rpm_per_ups
            acc = a["profile_acceleration"] / self.rpm_per_ups
            dec = a["profile_deceleration"] / self.rpm_per_ups
            relative = (cw & Cw.RELATIVE) != 0
            value = np.where(relative, self.ppm_target + target, target)
            if _any(relative) and self._limits_any:
                value, rel_clipped = self._clip_limits(value)
                clipped = np.where(relative, rel_clipped, clipped)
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
        # a buffered set-point starts when the current one has finished
        start = ppm & done & self.buf_full
        if _any(start):
            for dst, src in ((self.ppm_target, self.buf_target), (self.ppm_vmax, self.buf_vmax), (self.ppm_acc, self.buf_acc), (self.ppm_dec, self.buf_dec)):
                dst[start] = src[start]
            self.buf_full[start] = False
        halt = (cw & Cw.HALT) != 0
        pn, vn = trapezoid_step(self.p, self.v, self.ppm_target, self.ppm_vmax, self.ppm_acc, self.ppm_dec, dt, halt)
        p_new[ppm] = pn[ppm]
        v_new[ppm] = vn[ppm]

    def _control(self, powered, fb: np.ndarray, dt: float) -> np.ndarray:
        """PID + feed-forward -> motor torque [Nm]; ``powered`` is a mask or ``True``."""
        kp, ki, kd, kdv, kaff, tau_max, i_max = self._gain_arrays()
        if self.use_kernel:
            tau = np.empty(self.n)
            _pid_kernel(self.p, fb, self.v, self.vel_motor, self.a_d, self.integral, self._gains_matrix, self.inv_gear, dt,
                        self._true if powered is True else powered, tau)
            return tau
        e = self.p - fb
        # anti-windup: the integral is clamped to what alone would saturate the current
        integral = np.minimum(np.maximum(self.integral + e * dt, -i_max), i_max)
        u = kp * e + ki * integral + kdv * self.v - kd * self.vel_motor + kaff * self.a_d
        tau = np.minimum(np.maximum(u * self.inv_gear, -tau_max), tau_max)
        if powered is True:
            self.integral = integral
            return tau
        self.integral = np.where(powered, integral, 0.0)
        return np.where(powered, tau, 0.0)

    def _position_actual(self) -> np.ndarray:
        return self._pos_counts  # int64; wraps to int32 on assignment

    def tx_value(self, name: str) -> np.ndarray:
        """Current value of a TxPDO-mappable object, ``(N,)``, by field name."""
        if name in self.actuals:
            return self.actuals[name]()
        return self.a[name]

    def _publish(self) -> None:
        a = self.a
        sw = STATUS_BITS[self.state]
        ppm = self._ppm_mask
        if _any(ppm):
            # PPM: target reached when the profile is done and the actual position has stayed
            # in the window for the window time; a halted drive reports it once stopped.
            pos_counts = self._position_actual()
            inside = np.abs(self.ppm_target * self.cpu - pos_counts) <= self.position_window
            done = (self.p == self.ppm_target) & (self.v == 0.0)
            self.win_cycles = np.where(ppm & done & inside, self.win_cycles + 1, 0)
            halted = ppm & ((a["controlword"] & Cw.HALT) != 0) & (self.v == 0.0)
            reached = ppm & ((self.win_cycles >= np.maximum(self.position_window_time, 1)) | halted)
            sw = sw | np.where(reached, Sw.TARGET_REACHED, 0) | np.where(ppm & self.ack, Sw.SET_POINT_ACK, 0)
        sw = sw | np.where(self._csp_mask, Sw.SET_POINT_ACK, 0)
        if self._limits_any:
            sw = sw | np.where((ppm | self._csp_mask) & self.limit_active, Sw.INTERNAL_LIMIT, 0)
        if _any(self.fe_flag):
            sw = sw | np.where(self.fe_flag, Sw.FOLLOWING_ERROR, 0)
        a["statusword"][:] = sw


def _pid_loop(p, fb, v, vel, a, integral, G, inv_gear, dt, powered, tau):  # pragma: no cover - compiled
    """Compiled form of the position loop of :meth:`DriveBank._control`."""
    for i in range(p.shape[0]):
        if not powered[i]:
            integral[i] = 0.0
            tau[i] = 0.0
            continue
        kp, ki, kd, kdv, kaff, tau_max, i_max = G[0, i], G[1, i], G[2, i], G[3, i], G[4, i], G[5, i], G[6, i]
        e = p[i] - fb[i]
        integ = min(max(integral[i] + e * dt, -i_max), i_max)
        integral[i] = integ
        u = kp * e + ki * integ + kdv * v[i] - kd * vel[i] + kaff * a[i]
        tau[i] = min(max(u * inv_gear[i], -tau_max), tau_max)


def _pid_example():
    """Arguments of :func:`_pid_loop`'s types (one drive), for :func:`cocoa_db.accel.warm_up`."""
    z = [np.zeros(1) for _ in range(6)]
    return (*z, np.ones((7, 1)), np.ones(1), 1e-3, np.ones(1, dtype=bool), np.zeros(1))


_pid_kernel = njit(_pid_loop, _pid_example)


def trapezoid_step(p, v, target, vmax, acc, dec, dt, halt=None):
    """One step of the online trapezoidal profile generator (all ``(N,)``).

    Moves demand position ``p`` / velocity ``v`` toward ``target`` accelerating with ``acc``
    up to ``vmax`` and braking with ``dec`` so as to stop on the target; where ``halt`` is
    set, brakes to a stop instead. Returns ``(p_next, v_next)``.
    """
    d = target - p
    dist = np.abs(d)
    # the highest speed from which braking at dec in steps of dt stops on the target
    h = 0.5 * dec * dt
    v_brake = -h + np.sqrt(h * h + 2.0 * dec * dist)
    vt = np.sign(d) * np.minimum(vmax, v_brake)
    if halt is not None:
        vt = np.where(halt, 0.0, vt)
    dv = vt - v
    speeding_up = (vt * v >= 0.0) & (np.abs(vt) > np.abs(v))
    lim = np.where(speeding_up, acc, dec) * dt
    v_next = v + np.clip(dv, -lim, lim)
    # rectangle rule: with it the braking curve above decelerates by exactly dec*dt per step
    p_next = p + v_next * dt
    d_next = target - p_next
    crossed = (d_next * d <= 0.0) | (np.abs(d_next) < 1e-12)
    snap = crossed & (np.abs(v_next) <= dec * dt * (1.0 + 1e-9) + 1e-12)
    if halt is not None:
        snap &= ~halt
    p_next = np.where(snap, target, p_next)
    v_next = np.where(snap, 0.0, v_next)
    return p_next, v_next


_ALL = slice(None)


class ProcessDataIO:
    """Numpy views of a bank's slaves' sync-manager memory.

    ``rx_groups`` / ``tx_groups``: lists of ``(bank_indices, view)`` where ``view`` is a
    structured array over the ESC memory of those slaves (identically mapped, back to back).
    """

    def __init__(self, rx_groups, tx_groups, n_total: int | None = None):
        contiguous = lambda i: len(i) > 0 and np.array_equal(i, np.arange(i[0], i[0] + len(i)))  # noqa: E731
        self.rx_groups, self.tx_groups = [], []
        for groups, out in ((rx_groups, self.rx_groups), (tx_groups, self.tx_groups)):
            for idx, view in groups:
                idx = np.asarray(idx, dtype=np.int64)
                sel = slice(int(idx[0]), int(idx[0]) + len(idx)) if contiguous(idx) else idx
                # field views are made once: assigning through them writes the frame bytes
                if isinstance(sel, slice) and sel.start == 0 and sel.stop == n_total:
                    sel = _ALL
                out.append((idx, sel, [(name, view[name]) for name in view.dtype.names]))

    def latch_rx(self, arrays: dict[str, np.ndarray], valid: np.ndarray, all_valid: bool = False) -> None:
        """Copy the mapped outputs of the slaves whose outputs are ``valid`` into ``arrays``."""
        for idx, sel, fields_ in self.rx_groups:
            ok = True if all_valid else valid[idx]
            if ok is True or ok.all():
                for name, fv in fields_:
                    dst = arrays.get(name)
                    if dst is not None:
                        dst[sel] = fv
            elif ok.any():
                rows = idx[ok]
                for name, fv in fields_:
                    dst = arrays.get(name)
                    if dst is not None:
                        dst[rows] = fv[ok]

    def publish_tx(self, value, write_static: bool = True) -> None:
        """Write every mapped object; ``value(name)`` gives its ``(N,)`` array. Objects that
        change only with the drive state are skipped unless ``write_static``."""
        cache = {}
        for idx, sel, fields_ in self.tx_groups:
            for name, fv in fields_:
                if not write_static and name in _STATIC_TX:
                    continue
                v = cache.get(name)
                if v is None:
                    v = cache[name] = value(name)
                fv[...] = v if sel is _ALL else v[sel]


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

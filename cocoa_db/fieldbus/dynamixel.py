"""Dynamixel Protocol 1.0: simulated AX-18A-class servos, byte for byte, and the client
side that drives them with the real ``dynamixel-sdk``.

:class:`ServoChain` is a chain of servos on one half-duplex bus. It consumes instruction
bytes (``FF FF ID LEN INST P1..Pn CHK``, ``CHK = ~(ID + LEN + INST + sum P) & 0xFF``) and
produces status packets (``FF FF ID LEN ERR P1..Pn CHK``) exactly as the servos would:
PING, READ, WRITE, REG_WRITE, ACTION, RESET and SYNC_WRITE, status return level, broadcast
(no reply), and the error bits (angle limit, range, checksum, instruction). Its control
table is the AX-18A's (EEPROM 0-23, RAM 24-49, :data:`CONTROL_TABLE`).

Mechanics (per servo, vectorised over the chain, stepped in simulated time by
:meth:`ServoChain.step`): a DC motor with 254:1 gearing, torque = duty x stall torque
minus back-EMF (stall torque 2.5 Nm, no-load 55 rpm: the wrist/gripper actuators of
Section 2.1.2). The duty follows the compliance curve of Fig. 3.18 on the position error
``e`` (goal minus present, in position units): zero inside the compliance margin, from the
punch up to the torque limit across the compliance slope (which acts in 7 levels, the
highest set bit: 2, 4, ..., 128), and the torque limit beyond. The direction of the error
picks the CW (``e < 0``) or CCW margin and slope. A non-zero moving speed makes the goal a
set-point ramp at that speed (0.111 rpm per unit). Position is 0-1023 over 300 deg, 512 is
the joint zero.

Transports: :class:`PtyServoBus` serves the chain on the master end of a pseudo-terminal
from a thread, so ``dynamixel_sdk.PortHandler(bus.port_name)`` talks to it as to a USB2Dynamixel;
:class:`LoopbackPort` is a ``PortHandler`` that hands the same bytes to the chain in-process
(no thread, no serial port), for runs that must be fast and bit-for-bit repeatable.

:class:`DynamixelBus` is the controller's side: ``PacketHandler(1.0)``, ``GroupSyncWrite``
on goal position, reads of present position, with failed transactions and servo error
bits turned into :class:`~cocoa_db.fieldbus.faults.ServoFault` naming the joint.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput, MissingDependency
from cocoa_db.accel import njit
from cocoa_db.fieldbus.faults import ServoFault
from cocoa_db.validate import check_positive

# -- protocol constants -------------------------------------------------------------------
BROADCAST_ID = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x83
ERR_VOLTAGE, ERR_ANGLE, ERR_OVERHEAT, ERR_RANGE, ERR_CHECKSUM, ERR_OVERLOAD, ERR_INSTRUCTION = (1 << b for b in range(7))

#: Position resolution: 0-1023 over 300 degrees [rad per unit].
RAD_PER_UNIT = math.radians(300.0) / 1023.0
#: Position value of the joint zero.
CENTER = 512
#: Speed unit (present speed, moving speed): 0.111 rpm [rad/s per unit].
RADS_PER_SPEED_UNIT = 0.111 * 2 * math.pi / 60.0

# -- AX-18A control table: address -> (name, size, writable, default, (min, max)) ----------
CONTROL_TABLE: dict[int, tuple[str, int, bool, int, tuple[int, int]]] = {
    0: ("model_number", 2, False, 18, (0, 65535)),
    2: ("firmware_version", 1, False, 0x29, (0, 255)),
    3: ("id", 1, True, 1, (0, 253)),
    4: ("baud_rate", 1, True, 1, (0, 254)),
    5: ("return_delay_time", 1, True, 250, (0, 254)),
    6: ("cw_angle_limit", 2, True, 0, (0, 1023)),
    8: ("ccw_angle_limit", 2, True, 1023, (0, 1023)),
    11: ("highest_limit_temperature", 1, True, 75, (0, 150)),
    12: ("lowest_limit_voltage", 1, True, 60, (50, 250)),
    13: ("highest_limit_voltage", 1, True, 140, (50, 250)),
    14: ("max_torque", 2, True, 1023, (0, 1023)),
    16: ("status_return_level", 1, True, 2, (0, 2)),
    17: ("alarm_led", 1, True, 36, (0, 127)),
    18: ("alarm_shutdown", 1, True, 36, (0, 127)),
    24: ("torque_enable", 1, True, 0, (0, 1)),
    25: ("led", 1, True, 0, (0, 1)),
    26: ("cw_compliance_margin", 1, True, 1, (0, 255)),
    27: ("ccw_compliance_margin", 1, True, 1, (0, 255)),
    28: ("cw_compliance_slope", 1, True, 32, (1, 254)),
    29: ("ccw_compliance_slope", 1, True, 32, (1, 254)),
    30: ("goal_position", 2, True, CENTER, (0, 1023)),
    32: ("moving_speed", 2, True, 0, (0, 1023)),
    34: ("torque_limit", 2, True, 1023, (0, 1023)),
    36: ("present_position", 2, False, CENTER, (0, 1023)),
    38: ("present_speed", 2, False, 0, (0, 2047)),
    40: ("present_load", 2, False, 0, (0, 2047)),
    42: ("present_voltage", 1, False, 120, (0, 255)),
    43: ("present_temperature", 1, False, 32, (0, 255)),
    44: ("registered", 1, False, 0, (0, 1)),
    46: ("moving", 1, False, 0, (0, 1)),
    47: ("lock", 1, True, 0, (0, 1)),
    48: ("punch", 2, True, 32, (0, 1023)),
}
ADDR = {name: addr for addr, (name, *_rest) in CONTROL_TABLE.items()}
TABLE_SIZE = 50
EEPROM_END = 24
_OWNER = {}  # byte address -> start address of its field
for _a, (_n, _size, *_r) in CONTROL_TABLE.items():
    for _b in range(_a, _a + _size):
        _OWNER[_b] = _a


def checksum(body: bytes | Sequence[int]) -> int:
    """Protocol 1.0 checksum of ID, LEN, INST/ERR and parameters."""
    return (~sum(body)) & 0xFF


def instruction_packet(servo_id: int, instruction: int, params: Sequence[int] = ()) -> bytes:
    body = bytes([servo_id, len(params) + 2, instruction, *params])
    return b"\xff\xff" + body + bytes([checksum(body)])


def status_packet(servo_id: int, error: int, params: Sequence[int] = ()) -> bytes:
    body = bytes([servo_id, len(params) + 2, error, *params])
    return b"\xff\xff" + body + bytes([checksum(body)])


@dataclass(frozen=True)
class ServoMechanics:
    """Mechanics of one servo (wrist or gripper actuator)."""

    #: output stall torque at full duty [Nm]; Section 2.1.2: 2.5 Nm
    stall_torque: float = 2.5
    #: no-load output speed [rad/s]; Section 2.1.2: 55 rpm
    no_load_speed: float = 55.0 * 2 * math.pi / 60.0
    #: output inertia (rotor through 254:1 plus the link) [kg m^2]
    inertia: float = 0.003
    #: output Coulomb friction [Nm]
    coulomb: float = 0.05
    #: output viscous friction besides the back-EMF [Nm s/rad]
    viscous: float = 0.01

    def __post_init__(self):
        for f in fields(self):
            check_positive(f"ServoMechanics.{f.name}", getattr(self, f.name),
                           strict=f.name in ("stall_torque", "no_load_speed", "inertia"))


def slope_level(slope: np.ndarray) -> np.ndarray:
    """Effective compliance slope: its highest set bit (2, 4, ..., 128; 1 for 1)."""
    s = np.maximum(np.asarray(slope, dtype=np.int64), 1)
    return (2 ** np.floor(np.log2(s))).astype(np.float64)


def compliance_duty(error, margin_cw, margin_ccw, slope_cw, slope_ccw, punch, torque_limit):
    """Signed duty (-1..1) of Fig. 3.18 for position ``error`` = goal - present [units]."""
    e = np.asarray(error, dtype=np.float64)
    ccw = e > 0
    margin = np.where(ccw, margin_ccw, margin_cw)
    slope = np.where(ccw, slope_level(slope_ccw), slope_level(slope_cw))
    mag = np.abs(e)
    lim = np.asarray(torque_limit, dtype=np.float64) / 1023.0
    pun = np.minimum(np.asarray(punch, dtype=np.float64) / 1023.0, lim)
    frac = np.clip((mag - margin) / slope, 0.0, 1.0)
    duty = np.where(mag <= margin, 0.0, pun + (lim - pun) * frac)
    return np.sign(e) * duty


class ServoChain:
    """Servos with ``ids`` on one bus; ``positions`` are their initial joint angles [rad].

    ``mechanics``: one :class:`ServoMechanics` for all, or one per servo.
    """

    def __init__(self, ids: Sequence[int], positions=None, mechanics: ServoMechanics | Sequence[ServoMechanics] | None = None):
        ids = [int(i) for i in ids]
        if len(set(ids)) != len(ids) or any(not 0 <= i <= 253 for i in ids):
            raise InvalidInput(f"ids must be distinct integers in 0..253, got {ids}")
        self.ids = ids
        n = len(ids)
        self.n = n
        mech = mechanics if isinstance(mechanics, (list, tuple)) else [mechanics or ServoMechanics()] * n
        col = lambda name: np.array([getattr(m, name) for m in mech], dtype=np.float64)  # noqa: E731
        self.stall, self.w0, self.J = col("stall_torque"), col("no_load_speed"), col("inertia")
        self.coulomb, self.viscous = col("coulomb"), col("viscous")
        self.tables = []
        for sid in ids:
            t = bytearray(TABLE_SIZE)
            for addr, (name, size, _w, default, _r) in CONTROL_TABLE.items():
                t[addr:addr + size] = int(default).to_bytes(size, "little")
            t[ADDR["id"]] = sid
            self.tables.append(t)
        q0 = np.zeros(n) if positions is None else np.asarray(positions, dtype=np.float64).reshape(n)
        self.q = q0.copy()  # output angle [rad], 0 = position 512
        self.w = np.zeros(n)
        self.setpoint = self.q / RAD_PER_UNIT + CENTER  # ramped goal [units]
        self.torque = np.zeros(n)  # motor torque at the output [Nm]
        self.external_torque = np.zeros(n)  # load a test may apply [Nm]
        self.registered: list[bytes | None] = [None] * n
        self._ids: dict[int, int] = {}
        self.use_kernel = True
        self.lock = threading.Lock()
        self._rx = bytearray()
        self.packets_seen = 0
        for k in range(n):
            goal = int(round(np.clip(self.setpoint[k], 0, 1023)))
            self.tables[k][30:32] = goal.to_bytes(2, "little")
        self._decode_all()
        self._encode_present()

    # -- control table <-> arrays ------------------------------------------------------------
    def _u(self, k: int, name: str) -> int:
        addr = ADDR[name]
        size = CONTROL_TABLE[addr][1]
        return int.from_bytes(self.tables[k][addr:addr + size], "little")

    def _decode_all(self) -> None:
        n = self.n
        self.goal, self.torque_enable = np.zeros(n), np.zeros(n, dtype=bool)
        self.margin_cw, self.margin_ccw, self.slope_cw, self.slope_ccw = np.zeros(n), np.zeros(n), np.ones(n), np.ones(n)
        self.punch, self.torque_limit, self.moving_speed = np.zeros(n), np.zeros(n), np.zeros(n)
        for k in range(n):
            self._decode(k, derive=False)
        self._derive()  # also for a chain of no servos, which step() then steps as a no-op

    def _decode(self, k: int, addr: int = 0, size: int = TABLE_SIZE, derive: bool = True) -> None:
        """Copy servo ``k``'s RAM settings into the mechanics' arrays (after a write of
        ``size`` bytes at ``addr``)."""
        u = lambda name: self._u(k, name)  # noqa: E731
        self.goal[k] = u("goal_position")
        if addr >= ADDR["goal_position"] and addr + size <= ADDR["goal_position"] + 2:
            return  # the common case: a new goal only
        if addr + size <= ADDR["torque_enable"]:
            return  # EEPROM only
        self.torque_enable[k] = u("torque_enable") > 0
        self.margin_cw[k], self.margin_ccw[k] = u("cw_compliance_margin"), u("ccw_compliance_margin")
        self.slope_cw[k], self.slope_ccw[k] = u("cw_compliance_slope"), u("ccw_compliance_slope")
        self.punch[k], self.torque_limit[k], self.moving_speed[k] = u("punch"), u("torque_limit"), u("moving_speed")
        if derive:
            self._derive()

    def _derive(self) -> None:
        """The step constants, derived once per write, not per step."""
        self._slope_cw_eff = slope_level(self.slope_cw)
        self._slope_ccw_eff = slope_level(self.slope_ccw)
        self._inv_slope_cw, self._inv_slope_ccw = 1.0 / self._slope_cw_eff, 1.0 / self._slope_ccw_eff
        self._lim = self.torque_limit / 1023.0
        self._pun = np.minimum(self.punch / 1023.0, self._lim)
        self._dlim = self._lim - self._pun
        self._inv_w0 = 1.0 / self.w0
        self._drive_gain = self.stall * self.torque_enable  # stall torque where torque is enabled
        self._symmetric = bool(np.array_equal(self.margin_cw, self.margin_ccw) and np.array_equal(self._slope_cw_eff, self._slope_ccw_eff))
        self._rate_dt = None
        self._kparams = None

    def _encode_present(self, ks: Sequence[int] | None = None, addr: int = 36, n: int = 11) -> None:
        """Write the present values of servos ``ks`` into their tables (only the fields that
        overlap addresses ``addr .. addr + n - 1``)."""
        end = addr + n
        for k in (range(self.n) if ks is None else ks):
            t = self.tables[k]
            if addr < 38 and end > 36:
                pos = int(round(min(max(float(self.q[k]) / RAD_PER_UNIT + CENTER, 0.0), 1023.0)))
                t[36], t[37] = pos & 0xFF, pos >> 8
            if addr < 40 and end > 38:
                w = float(self.w[k])
                spd = min(int(round(abs(w) / RADS_PER_SPEED_UNIT)), 1023) | (1024 if w < 0 else 0)
                t[38], t[39] = spd & 0xFF, spd >> 8
            if addr < 42 and end > 40:
                tau = float(self.torque[k])
                load = min(int(round(abs(tau) / float(self.stall[k]) * 1023)), 1023) | (1024 if tau < 0 else 0)
                t[40], t[41] = load & 0xFF, load >> 8
            if addr < 47 and end > 44:
                t[44] = 1 if self.registered[k] is not None else 0
                moving = abs(float(self.setpoint[k]) - float(self.goal[k])) > 1e-9 or abs(float(self.w[k])) > RADS_PER_SPEED_UNIT
                t[46] = 1 if moving else 0

    # -- mechanics ------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the servos' mechanics by ``dt`` [s] (their own controllers included)."""
        mn, mx = np.minimum, np.maximum
        with self.lock:
            if self._rate_dt != dt:
                # set-point ramp at the moving speed (0 = as fast as possible: the goal itself)
                self._rate = np.where(self.moving_speed > 0, self.moving_speed * (RADS_PER_SPEED_UNIT / RAD_PER_UNIT) * dt, np.inf)
                self._hJ = dt / self.J
                self._imp = self.coulomb * self._hJ
                self._damp = 1.0 - self._hJ * self.viscous
                self._no_ramp = bool(np.all(self.moving_speed == 0))
                self._rate_dt = dt
                self._kparams = None
            if _servo_kernel is not None and self.use_kernel:
                if self._kparams is None:
                    self._kparams = np.ascontiguousarray(np.stack([
                        self._rate, self.margin_cw, self.margin_ccw, self._inv_slope_cw, self._inv_slope_ccw, self._pun, self._dlim,
                        self._drive_gain, self._inv_w0, self._hJ, self._imp, self._damp]))
                _servo_kernel(self.q, self.w, self.setpoint, self.torque, self.goal, self.external_torque, self._kparams, dt)
                return
            # numpy reference (the compiled loop does the same arithmetic per servo)
            if self._no_ramp:
                self.setpoint[:] = self.goal
            else:
                rate = self._rate
                self.setpoint[:] = self.setpoint + mn(mx(self.goal - self.setpoint, -rate), rate)
            e = self.setpoint - (self.q * (1.0 / RAD_PER_UNIT) + CENTER)
            if self._symmetric:
                margin, inv_slope = self.margin_cw, self._inv_slope_cw
            else:
                ccw = e > 0.0
                margin = np.where(ccw, self.margin_ccw, self.margin_cw)
                inv_slope = np.where(ccw, self._inv_slope_ccw, self._inv_slope_cw)
            mag = np.abs(e)
            frac = mn(mx((mag - margin) * inv_slope, 0.0), 1.0)
            duty = (mag > margin) * (self._pun + self._dlim * frac) * np.sign(e)
            # DC motor: torque = stall * (duty - w / w0), back-EMF only while driven
            tau = self._drive_gain * (duty - self.w * self._inv_w0)
            self.torque[:] = tau
            w = self.w * self._damp + (tau - self.external_torque) * self._hJ
            self.w[:] = w - mn(mx(w, -self._imp), self._imp)
            self.q[:] = self.q + self.w * dt

    @property
    def present_position(self) -> np.ndarray:
        """Present position units ``(n,)`` as the servos would report them."""
        return np.clip(np.rint(self.q / RAD_PER_UNIT + CENTER), 0, 1023).astype(np.int64)

    # -- protocol ---------------------------------------------------------------------------
    def process(self, data: bytes) -> bytes:
        """Feed bus bytes; return the status packets the servos send back."""
        with self.lock:
            if not self._rx and len(data) >= 6 and data[0] == 0xFF and data[1] == 0xFF and data[2] != 0xFF \
                    and data[3] >= 2 and data[3] + 4 == len(data):
                self.packets_seen += 1  # the usual case: exactly one whole packet
                return self._handle(bytes(data))
            self._rx.extend(data)
            out = bytearray()
            while True:
                start = self._rx.find(b"\xff\xff")
                if start < 0:
                    # keep a trailing 0xFF: it may be the first header byte
                    del self._rx[: max(len(self._rx) - 1, 0) if self._rx[-1:] == b"\xff" else len(self._rx)]
                    break
                if start:
                    del self._rx[:start]
                # skip extra 0xFF (a header may be preceded by idle 0xFF bytes)
                while len(self._rx) >= 3 and self._rx[2] == 0xFF:
                    del self._rx[0]
                if len(self._rx) < 4:
                    break
                length = self._rx[3]
                if length < 2:
                    del self._rx[:2]
                    continue
                total = length + 4
                if len(self._rx) < total:
                    # a partial or oversized header must not make the bus deaf until enough bytes
                    # pile up: like a servo, resynchronise on a later header starting a whole packet
                    nxt = self._next_packet_start()
                    if nxt < 0:
                        break
                    del self._rx[:nxt]
                    continue
                packet = bytes(self._rx[:total])
                if checksum(packet[2:-1]) != packet[-1]:
                    # a packet cut short: a header inside it (whole, or still arriving) counts
                    nxt = self._next_packet_start()
                    nxt = nxt if 0 < nxt < total else self._rx.find(b"\xff", 3, total)
                    if nxt > 0:
                        del self._rx[:nxt]
                        continue
                del self._rx[:total]
                self.packets_seen += 1
                out += self._handle(packet)
            return bytes(out)

    def _next_packet_start(self) -> int:
        """Index in the receive buffer of the first header after the current one that starts a
        whole packet whose checksum holds; -1 if there is none (yet)."""
        rx = self._rx
        i = rx.find(b"\xff\xff", 2)
        while i >= 0:
            j = i
            while j + 2 < len(rx) and rx[j + 2] == 0xFF:
                j += 1
            if j + 3 < len(rx):
                total = rx[j + 3] + 4
                if total >= 6 and j + total <= len(rx) and checksum(rx[j + 2: j + total - 1]) == rx[j + total - 1]:
                    return j
            i = rx.find(b"\xff\xff", i + 1)
        return -1

    def _index(self, servo_id: int) -> int | None:
        k = self._ids.get(servo_id)
        if k is not None and self.tables[k][ADDR["id"]] == servo_id:
            return k
        # the id table may have changed (a WRITE to address 3, or a test poking the table)
        self._ids = {}
        for j in range(self.n):
            self._ids.setdefault(self.tables[j][ADDR["id"]], j)
        return self._ids.get(servo_id)

    def _reply(self, k: int, instruction: int, error: int, params: bytes = b"", level: int | None = None) -> bytes:
        if level is None:
            level = self.tables[k][ADDR["status_return_level"]]
        if instruction == PING or level == 2 or (level == 1 and instruction == READ):
            return status_packet(self.tables[k][ADDR["id"]], error, params)
        return b""

    def _handle(self, packet: bytes) -> bytes:
        sid, inst = packet[2], packet[4]
        params = packet[5:-1]
        broadcast = sid == BROADCAST_ID
        k = None if broadcast else self._index(sid)
        if not broadcast and k is None:
            return b""  # nobody with that id on the bus
        if checksum(packet[2:-1]) != packet[-1]:
            return b"" if broadcast else status_packet(sid, ERR_CHECKSUM)
        if inst == SYNC_WRITE:
            if not broadcast or len(params) < 2:
                return b"" if broadcast else self._reply(k, inst, ERR_INSTRUCTION)
            addr, n = params[0], params[1]
            body = params[2:]
            if n == 0 or len(body) % (n + 1):
                return b""
            for off in range(0, len(body), n + 1):
                j = self._index(body[off])
                if j is not None:
                    self._write(j, addr, body[off + 1: off + 1 + n])
            return b""
        targets = range(self.n) if broadcast else [k]
        replies = bytearray()
        for j in targets:
            level = self.tables[j][ADDR["status_return_level"]]  # the level in force when the packet came
            err, data = self._execute(j, inst, params)
            if not broadcast:
                replies += self._reply(j, inst, err, data, level)
        return bytes(replies)

    def _execute(self, k: int, inst: int, params: bytes) -> tuple[int, bytes]:
        if inst == PING:
            return 0, b""
        if inst == READ:
            if len(params) != 2:
                return ERR_INSTRUCTION, b""
            addr, n = params
            if addr + n > TABLE_SIZE or n == 0:
                return ERR_RANGE, b""
            self._encode_present([k], addr, n)
            return 0, bytes(self.tables[k][addr: addr + n])
        if inst == WRITE:
            if len(params) < 2:
                return ERR_INSTRUCTION, b""
            return self._write(k, params[0], params[1:]), b""
        if inst == REG_WRITE:
            if len(params) < 2:
                return ERR_INSTRUCTION, b""
            err = self._check_write(k, params[0], params[1:])
            if err:
                return err, b""
            self.registered[k] = bytes(params)
            return 0, b""
        if inst == ACTION:
            if self.registered[k] is None:
                return ERR_INSTRUCTION, b""
            reg, self.registered[k] = self.registered[k], None
            return self._write(k, reg[0], reg[1:]), b""
        if inst == RESET:
            for addr, (name, size, _w, default, _r) in CONTROL_TABLE.items():
                if name not in ("present_position", "present_speed", "present_load"):
                    self.tables[k][addr:addr + size] = int(default).to_bytes(size, "little")
            self.tables[k][ADDR["id"]] = 1
            self._decode(k)
            return 0, b""
        return ERR_INSTRUCTION, b""

    def _check_write(self, k: int, addr: int, data: bytes) -> int:
        if not data or addr + len(data) > TABLE_SIZE:
            return ERR_RANGE
        staged = bytearray(self.tables[k])
        staged[addr: addr + len(data)] = data
        touched = sorted({_OWNER.get(b, -1) for b in range(addr, addr + len(data))})
        for start in touched:
            if start < 0:
                return ERR_RANGE  # a reserved byte
            name, size, writable, _d, (lo, hi) = CONTROL_TABLE[start]
            if not writable:
                return ERR_RANGE
            if start < EEPROM_END and self.tables[k][ADDR["lock"]]:
                return ERR_RANGE
            value = int.from_bytes(staged[start: start + size], "little")
            if not lo <= value <= hi:
                return ERR_RANGE
            if name == "goal_position":
                cw = int.from_bytes(staged[6:8], "little")
                ccw = int.from_bytes(staged[8:10], "little")
                if cw or ccw:  # 0/0 would be wheel mode, not simulated
                    if not cw <= value <= ccw:
                        return ERR_ANGLE
        return 0

    def _write(self, k: int, addr: int, data: bytes) -> int:
        if addr == 30 and len(data) == 2:  # the usual case: a new goal position
            t = self.tables[k]
            goal = data[0] | (data[1] << 8)
            cw, ccw = t[6] | (t[7] << 8), t[8] | (t[9] << 8)
            if goal > 1023:
                return ERR_RANGE
            if (cw or ccw) and not cw <= goal <= ccw:
                return ERR_ANGLE
            t[30], t[31] = data[0], data[1]
            self.goal[k] = goal
            return 0
        err = self._check_write(k, addr, data)
        if err:
            return err
        self.tables[k][addr: addr + len(data)] = data
        self._decode(k, addr, len(data))
        if addr <= ADDR["torque_enable"] < addr + len(data) and not self.torque_enable[k]:
            self.setpoint[k] = self.q[k] / RAD_PER_UNIT + CENTER
        return 0


def _servo_loop(q, w, setpoint, torque, goal, external, P, dt):  # pragma: no cover - compiled
    """Compiled form of :meth:`ServoChain.step` (same arithmetic, one servo at a time)."""
    for i in range(q.shape[0]):
        rate, m_cw, m_ccw, is_cw, is_ccw, pun, dlim = P[0, i], P[1, i], P[2, i], P[3, i], P[4, i], P[5, i], P[6, i]
        gain, inv_w0, hJ, imp, damp = P[7, i], P[8, i], P[9, i], P[10, i], P[11, i]
        if rate == np.inf:
            sp = goal[i]
        else:
            sp = setpoint[i] + min(max(goal[i] - setpoint[i], -rate), rate)
        setpoint[i] = sp
        e = sp - (q[i] * (1.0 / RAD_PER_UNIT) + CENTER)
        margin = m_ccw if e > 0.0 else m_cw
        inv_slope = is_ccw if e > 0.0 else is_cw
        mag = abs(e)
        frac = min(max((mag - margin) * inv_slope, 0.0), 1.0)
        duty = (pun + dlim * frac) if mag > margin else 0.0
        if e < 0.0:
            duty = -duty
        elif e == 0.0:
            duty = 0.0
        tau = gain * (duty - w[i] * inv_w0)
        torque[i] = tau
        wn = w[i] * damp + (tau - external[i]) * hJ
        wn = wn - min(max(wn, -imp), imp)
        w[i] = wn
        q[i] = q[i] + wn * dt


def _servo_example():
    """Arguments of :func:`_servo_loop`'s types (one servo), for :func:`cocoa_db.accel.warm_up`."""
    return (*[np.zeros(1) for _ in range(6)], np.ones((12, 1)), 1e-3)


_servo_kernel = njit(_servo_loop, _servo_example)


class LoopbackPort:
    """A ``dynamixel_sdk.PortHandler`` whose wire is a :class:`ServoChain` in this process."""

    def __new__(cls, chain: ServoChain, port_name: str = "loopback"):
        PortHandler = _sdk().PortHandler

        class _Loopback(PortHandler):
            def __init__(self, chain, port_name):
                super().__init__(port_name)
                self.chain = chain
                self._rx = bytearray()

            def openPort(self):
                return self.setBaudRate(self.baudrate)

            def closePort(self):
                self.is_open = False

            def clearPort(self):
                self._rx.clear()

            def setupPort(self, cflag_baud):
                self.is_open = True
                self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
                return True

            def getBytesAvailable(self):
                return len(self._rx)

            def readPort(self, length):
                out = bytes(self._rx[:length])
                del self._rx[:length]
                return out

            def writePort(self, packet):
                data = bytes(packet)
                self._rx += self.chain.process(data)
                return len(data)

        return _Loopback(chain, port_name)


class PtyServoBus:
    """Serve a :class:`ServoChain` on a pseudo-terminal; ``port_name`` is the path to open.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, chain: ServoChain):
        import pty

        self.chain = chain
        self.master_fd, self.slave_fd = pty.openpty()
        tty.setraw(self.slave_fd)
        tty.setraw(self.master_fd)
        self.port_name = os.ttyname(self.slave_fd)
        self._stop = threading.Event()
        self._busy = threading.Event()
        self.bytes_in = 0
        self._thread = threading.Thread(target=self._serve, name=f"dynamixel-pty {self.port_name}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master_fd], [], [], 0.02)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            self._busy.set()
            try:
                data = os.read(self.master_fd, 4096)
            except OSError:
                self._busy.clear()
                return
            self.bytes_in += len(data)
            reply = self.chain.process(data)
            if reply:
                os.write(self.master_fd, reply)
            self._busy.clear()

    def port_handler(self, *, timeout_margin_ms: float = 250.0):
        """A ``dynamixel_sdk.PortHandler`` on this pty whose reply timeout is the SDK's own
        (~34 ms at 1 Mbps) plus ``timeout_margin_ms``: the servo here is a thread on a shared
        host, not a chip, and may be scheduled late."""
        base = _sdk().PortHandler
        margin = float(timeout_margin_ms)

        class _PtyPort(base):
            def setPacketTimeout(self, packet_length):
                super().setPacketTimeout(packet_length)
                self.packet_timeout += margin

        return _PtyPort(self.port_name)

    def settle(self, timeout: float = 0.5) -> None:
        """Wait until every byte written to the port has been processed by the servos."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            pending, _, _ = select.select([self.master_fd], [], [], 0)
            if not pending and not self._busy.is_set():
                return
            time.sleep(20e-6)
        raise ServoFault(f"servo bus on {self.port_name} did not settle within {timeout} s", axis=None, cause="timeout")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PtyServoBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sdk():
    try:
        import dynamixel_sdk
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise MissingDependency("the servo client needs dynamixel-sdk: pip install dynamixel-sdk") from exc
    return dynamixel_sdk


def units_of_angle(q) -> np.ndarray:
    """Joint angles [rad] -> position units (0-1023, 512 at 0), rounded."""
    return np.rint(np.asarray(q, dtype=np.float64) / RAD_PER_UNIT + CENTER).astype(np.int64)


def angle_of_units(u) -> np.ndarray:
    """Position units -> joint angles [rad]."""
    return (np.asarray(u, dtype=np.float64) - CENTER) * RAD_PER_UNIT


class DynamixelBus:
    """The controller's side of a Protocol 1.0 bus, through ``dynamixel-sdk``.

    ``port``: an opened-or-not ``PortHandler`` (a pty path's or a :class:`LoopbackPort`);
    ``names``: joint name per servo id in ``ids``; ``settle``: called after transmit-only
    packets so simulated time never runs ahead of the servos (no-op on real hardware).
    """

    def __init__(self, port, ids: Sequence[int], names: Sequence[str], *, baudrate: int = 1_000_000, settle=None):
        sdk = _sdk()
        self.sdk = sdk
        self.port = port
        self.ids = [int(i) for i in ids]
        self.names = list(names)
        if len(self.ids) != len(self.names):
            raise InvalidInput(f"ids and names must have the same length, got {len(self.ids)} and {len(self.names)}")
        self.ph = sdk.PacketHandler(1.0)
        self.settle = settle or (lambda: None)
        if not port.is_open and not port.openPort():
            raise ServoFault(f"cannot open servo port {port.getPortName()}", axis=None, cause="port")
        if not port.setBaudRate(baudrate):
            raise ServoFault(f"cannot set {baudrate} baud on {port.getPortName()}", axis=None, cause="port")
        self.sync_goal = sdk.GroupSyncWrite(port, self.ph, ADDR["goal_position"], 2)

    def _check(self, k: int, result: int, error: int, what: str) -> None:
        if result != self.sdk.COMM_SUCCESS:
            raise ServoFault(f"{self.names[k]} (id {self.ids[k]}): {what} failed: {self.ph.getTxRxResult(result)}",
                             axis=self.names[k], cause="communication", comm_result=result)
        if error:
            raise ServoFault(f"{self.names[k]} (id {self.ids[k]}): {what}: {self.ph.getRxPacketError(error)} (error 0x{error:02X})",
                             axis=self.names[k], cause="servo_error", error_bits=error)

    def ping(self) -> list[int]:
        """Ping every servo; returns the model numbers."""
        models = []
        for k, sid in enumerate(self.ids):
            model, result, error = self.ph.ping(self.port, sid)
            self._check(k, result, error, "ping")
            models.append(model)
        return models

    def write1(self, k: int, name: str, value: int) -> None:
        result, error = self.ph.write1ByteTxRx(self.port, self.ids[k], ADDR[name], int(value))
        self._check(k, result, error, f"write {name}={value}")

    def write2(self, k: int, name: str, value: int) -> None:
        result, error = self.ph.write2ByteTxRx(self.port, self.ids[k], ADDR[name], int(value))
        self._check(k, result, error, f"write {name}={value}")

    def read2(self, k: int, name: str) -> int:
        value, result, error = self.ph.read2ByteTxRx(self.port, self.ids[k], ADDR[name])
        self._check(k, result, error, f"read {name}")
        return value

    def configure(self, *, margin: int = 1, slope: int = 32, punch: int = 32, torque_limit: int = 1023, moving_speed: int = 0) -> None:
        """Set compliance margin/slope, punch, torque limit and moving speed on every servo."""
        for k in range(len(self.ids)):
            for name, v in (("cw_compliance_margin", margin), ("ccw_compliance_margin", margin),
                            ("cw_compliance_slope", slope), ("ccw_compliance_slope", slope)):
                self.write1(k, name, v)
            self.write2(k, "punch", punch)
            self.write2(k, "torque_limit", torque_limit)
            self.write2(k, "moving_speed", moving_speed)

    def torque(self, on: bool) -> None:
        for k in range(len(self.ids)):
            self.write1(k, "torque_enable", 1 if on else 0)

    def write_goals(self, units: Sequence[int]) -> None:
        """One SYNC_WRITE of goal positions (units) to every servo."""
        group = self.sync_goal
        fresh = not group.data_dict
        for sid, u in zip(self.ids, units):
            u = int(u)
            data = [u & 0xFF, (u >> 8) & 0xFF]
            if fresh:
                group.addParam(sid, data)
            else:
                group.changeParam(sid, data)
        result = group.txPacket()
        if result != self.sdk.COMM_SUCCESS:
            raise ServoFault(f"SYNC_WRITE of goal positions failed: {self.ph.getTxRxResult(result)}", axis=None,
                             cause="communication", comm_result=result)
        self.settle()

    def read_positions(self) -> np.ndarray:
        """Present position units of every servo ``(n,)``."""
        return np.array([self.read2(k, "present_position") for k in range(len(self.ids))], dtype=np.int64)


__all__ = [
    "BROADCAST_ID", "PING", "READ", "WRITE", "REG_WRITE", "ACTION", "RESET", "SYNC_WRITE",
    "ERR_VOLTAGE", "ERR_ANGLE", "ERR_OVERHEAT", "ERR_RANGE", "ERR_CHECKSUM", "ERR_OVERLOAD", "ERR_INSTRUCTION",
    "RAD_PER_UNIT", "CENTER", "RADS_PER_SPEED_UNIT", "CONTROL_TABLE", "ADDR", "checksum", "instruction_packet",
    "status_packet", "ServoMechanics", "slope_level", "compliance_duty", "ServoChain", "LoopbackPort", "PtyServoBus",
    "DynamixelBus", "units_of_angle", "angle_of_units",
]

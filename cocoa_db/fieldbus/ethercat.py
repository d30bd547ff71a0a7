"""A simulated EtherCAT segment and a SOEM-like master.

:class:`Segment` is the wire and the slaves' EtherCAT slave controllers (ESCs): the AL state
machine (INIT, PRE-OP, SAFE-OP, OP, error flag and AL status code), the mailbox (CoE SDO
upload/download and the SDO information service, PRE-OP and up), the process-data sync
managers reached through FMMUs at logical addresses, the working counter (+2 for a slave
that took its outputs, +1 for one that gave its inputs) and the sync-manager watchdog. Its
methods are the datagrams a master can send, so :class:`Master` sees the slaves only
through them, as SOEM sees a real bus: scan, identity, state requests, SDOs, mapping
read-out, one LRW frame per cycle.

Simulated time advances by one cycle per :meth:`Master.cycle`: the frame is exchanged, then
the SYNC0 event runs every slave application (the CiA 402 drive banks, which step the
mechanics), so inputs read in cycle k were sampled at the end of cycle k-1, as with
distributed clocks. Nothing here looks at the wall clock: a run is deterministic and as
fast as the host allows.

Fault injection: :meth:`Segment.lose_frames` (frames lost on the wire: no datagram comes
back, WKC 0), :meth:`Segment.miss_frames` (one slave does not process n frames, e.g. CRC
errors at its port) and :meth:`Segment.cut_link` (slaves behind a position are unreachable).

Process data: ESC memory is kept as one logical image with the master's layout (outputs then
inputs, each slave at the logical address its FMMU maps), so identically mapped slaves that
follow each other are one numpy structured array for their application.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.cia402 import DriveBank, ProcessDataIO
from cocoa_db.fieldbus.coe import DataType
from cocoa_db.fieldbus.faults import BusFault, StateTransitionRefused
from cocoa_db.fieldbus.pdo import Layout, read_layout


class AlState(enum.IntEnum):
    """EtherCAT application-layer states (AL status register values)."""

    INIT = 0x01
    PRE_OP = 0x02
    BOOT = 0x03
    SAFE_OP = 0x04
    OP = 0x08


AL_ERROR_FLAG = 0x10
_OP = int(AlState.OP)

#: AL status codes (ETG.1000.6) the simulated ESC reports.
AL_STATUS_CODES = {
    0x0000: "no error",
    0x0011: "invalid requested state change",
    0x0012: "unknown requested state",
    0x0016: "invalid mailbox configuration",
    0x0019: "no valid outputs",
    0x001B: "sync manager watchdog",
    0x001D: "invalid output configuration",
    0x001E: "invalid input configuration",
}

_DTYPES = {t.code: t for t in DataType}


def al_request(current: AlState, error: bool, code: int, control: int, check) -> tuple[AlState, bool, int]:
    """The ESC's answer to a write of ``control`` into the AL control register (0x0120).

    ``current``, ``error``, ``code``: the AL state, error flag and AL status code before;
    ``control``: requested state in bits 0-3, error acknowledge in bit 4; ``check(current,
    target)``: the application's refusal code for an upward transition (0 accepts). Returns
    the new ``(state, error flag, status code)``. An error indication must be acknowledged
    before any other request is taken; a refused request leaves the state, sets the error flag
    and the code (ETG.1000.6: 0x0011 invalid change, 0x0012 unknown state).
    """
    if error and not control & 0x10:
        return current, error, code
    if control & 0x10:
        error, code = False, 0
    try:
        target = AlState(control & 0x0F)
    except ValueError:
        return current, True, 0x0012
    if target == current:
        return current, error, code
    downward = target == AlState.INIT or (target in (AlState.PRE_OP, AlState.SAFE_OP) and target < current and current != AlState.BOOT)
    upward = (current, target) in ((AlState.INIT, AlState.PRE_OP), (AlState.PRE_OP, AlState.SAFE_OP), (AlState.SAFE_OP, AlState.OP))
    if downward:
        return target, error, code
    if not upward:
        return current, True, 0x0011
    refusal = check(current, target)
    if refusal:
        return current, True, refusal
    return target, error, code


@dataclass
class EscSlave:
    """One slave's ESC: identity, AL state, FMMU/SM configuration, watchdog."""

    position: int
    name: str
    bank: DriveBank
    index: int
    al_state: AlState = AlState.INIT
    error: bool = False
    al_status_code: int = 0
    out_off: int = -1
    out_len: int = 0
    in_off: int = -1
    in_len: int = 0
    outputs_seen: bool = False
    watchdog_timeout: float = 0.1
    missed_frames: int = 0

    @property
    def station_address(self) -> int:
        return 0x1001 + self.position

    @property
    def od(self):
        return self.bank.ods[self.index]

    @property
    def pdo(self):
        return self.bank.pdo[self.index]


class Segment:
    """The simulated line of slaves: one per drive of each bank, in bank order.

    ``banks``: the drive banks on the line; ``watchdog_timeout``: default sync-manager
    watchdog [s] (ESC default 100 ms).
    """

    def __init__(self, banks: Sequence[DriveBank], *, watchdog_timeout: float = 0.1):
        if not watchdog_timeout > 0:
            raise InvalidInput(f"watchdog_timeout must be > 0 s, got {watchdog_timeout!r}")
        self.banks = list(banks)
        self.slaves: list[EscSlave] = []
        for bank in self.banks:
            for k in range(bank.n):
                self.slaves.append(EscSlave(len(self.slaves), bank.axes[k].name, bank, k, watchdog_timeout=watchdog_timeout))
        n = len(self.slaves)
        self.time = 0.0
        self.cycles = 0
        self._lost = 0
        self._cut_after: int | None = None
        self._cut_cycles = 0
        self._image = bytearray()
        self._out_size = 0
        self._total = 0
        self._dirty = True
        self._state = np.full(n, int(AlState.INIT), dtype=np.int64)
        self._wd_left = np.zeros(n)
        self._wd_timeout = np.full(n, watchdog_timeout)
        self._fast = False
        for s in self.slaves:
            self._sync_app(s)

    # -- helpers -------------------------------------------------------------------------
    def _slave(self, position: int) -> EscSlave:
        if not 0 <= position < len(self.slaves):
            raise InvalidInput(f"slave position must be in 0..{len(self.slaves) - 1}, got {position!r}")
        return self.slaves[position]

    def _reachable(self, s: EscSlave) -> bool:
        return self._cut_after is None or s.position <= self._cut_after

    def _responds(self, s: EscSlave) -> None:
        if not self._reachable(s):
            raise BusFault(f"slave {s.position} ({s.name}) does not answer: link lost", axis=s.name, cause="link")

    def _sync_app(self, s: EscSlave) -> None:
        s.bank.pdo_writable[s.index] = s.al_state == AlState.PRE_OP
        self._state[s.position] = int(s.al_state)
        self._fast = bool(np.all(self._state == AlState.OP)) and self._cut_after is None and not self._dirty

    # -- datagrams: discovery and AL control ---------------------------------------------
    def count_slaves(self) -> int:
        """BRD to the AL status register: the WKC is the number of slaves that answer."""
        return sum(1 for s in self.slaves if self._reachable(s))

    def read_identity(self, position: int) -> tuple[int, int]:
        """(vendor id, product code) from the slave's SII EEPROM."""
        s = self._slave(position)
        self._responds(s)
        return s.bank.vendor_id, s.bank.product_code

    def al_status(self, position: int) -> tuple[int, int]:
        """(AL status register incl. error flag, AL status code)."""
        s = self._slave(position)
        self._responds(s)
        return int(s.al_state) | (AL_ERROR_FLAG if s.error else 0), s.al_status_code

    def al_control(self, position: int, state: int, *, ack: bool = False) -> None:
        """Write the AL control register: request ``state`` (acknowledging an error with ``ack``)."""
        s = self._slave(position)
        self._responds(s)
        new, s.error, s.al_status_code = al_request(s.al_state, s.error, s.al_status_code, int(state) | (0x10 if ack else 0),
                                                    lambda cur, tgt: self._transition_check(s, cur, tgt))
        if new != s.al_state:
            if new == AlState.SAFE_OP and s.al_state == AlState.PRE_OP:
                s.outputs_seen = False
                self._dirty = True
            elif new == AlState.OP:
                s.missed_frames = 0
                self._wd_left[s.position] = self._wd_timeout[s.position]
            self._set_state(s, new)

    def _transition_check(self, s: EscSlave, current: AlState, target: AlState) -> int:
        """The slave application's refusal code (0: accept) for an upward transition."""
        if (current, target) == (AlState.PRE_OP, AlState.SAFE_OP):
            rx, tx = s.pdo.layout("rx"), s.pdo.layout("tx")
            if s.out_len != rx.size or (rx.size and s.out_off < 0):
                return 0x001D
            if s.in_len != tx.size or (tx.size and s.in_off < 0):
                return 0x001E
        if (current, target) == (AlState.SAFE_OP, AlState.OP) and s.out_len and not s.outputs_seen:
            return 0x0019
        return 0

    def _refuse(self, s: EscSlave, code: int) -> None:
        s.error = True
        s.al_status_code = code

    def _set_state(self, s: EscSlave, target: AlState) -> None:
        was_op = s.al_state == AlState.OP
        s.al_state = target
        self._sync_app(s)
        if was_op and target != AlState.OP:
            s.bank.comm_lost(s.index)
        elif target == AlState.OP:
            s.bank.comm_restored(s.index)

    # -- mailbox ------------------------------------------------------------------------
    def _mailbox(self, position: int) -> EscSlave:
        s = self._slave(position)
        self._responds(s)
        if s.al_state == AlState.INIT:
            raise BusFault(f"slave {position} ({s.name}): no mailbox in INIT", axis=s.name, cause="mailbox")
        return s

    def sdo_upload(self, position: int, index: int, subindex: int) -> bytes:
        return self._mailbox(position).od.upload(index, subindex)

    def sdo_download(self, position: int, index: int, subindex: int, data: bytes) -> None:
        self._mailbox(position).od.download(index, subindex, data)

    def sdo_info(self, position: int, index: int, subindex: int) -> int:
        """CoE SDO information service, entry description: the object's data type code."""
        return self._mailbox(position).od.entry(index, subindex).dtype.code

    # -- configuration registers -----------------------------------------------------------
    def configure_process_data(self, position: int, out_off: int, out_len: int, in_off: int, in_len: int) -> None:
        """Program SM2/SM3 lengths and the FMMUs mapping them to logical addresses."""
        s = self._slave(position)
        self._responds(s)
        s.out_off, s.out_len, s.in_off, s.in_len = out_off, out_len, in_off, in_len
        self._dirty = True
        self._fast = False

    def set_watchdog(self, position: int, timeout: float) -> None:
        """Program the sync-manager watchdog [s]."""
        if not timeout > 0:
            raise InvalidInput(f"watchdog timeout must be > 0 s, got {timeout!r}")
        s = self._slave(position)
        self._responds(s)
        s.watchdog_timeout = timeout
        self._wd_timeout[position] = timeout

    def _rebuild(self) -> None:
        """Lay out the logical image and hand each bank numpy views onto it."""
        ends = [s.out_off + s.out_len for s in self.slaves if s.out_len] + [s.in_off + s.in_len for s in self.slaves if s.in_len]
        self._total = max(ends, default=0)
        self._out_size = max([s.out_off + s.out_len for s in self.slaves if s.out_len], default=0)
        self._image = bytearray(self._total)
        for bank in self.banks:
            members = [s for s in self.slaves if s.bank is bank]
            groups = {}
            for direction in ("rx", "tx"):
                gl = []
                cur = None
                for s in members:
                    layout = s.pdo.layout(direction)
                    off, ln = (s.out_off, s.out_len) if direction == "rx" else (s.in_off, s.in_len)
                    if ln == 0 or off < 0 or s.al_state < AlState.SAFE_OP:
                        cur = None
                        continue
                    if cur is not None and cur["sig"] == layout.signature and off == cur["off"] + cur["size"] * len(cur["idx"]):
                        cur["idx"].append(s.index)
                    else:
                        cur = {"sig": layout.signature, "off": off, "size": layout.size, "idx": [s.index], "layout": layout}
                        gl.append(cur)
                groups[direction] = [
                    (g["idx"], np.ndarray((len(g["idx"]),), dtype=g["layout"].numpy_dtype, buffer=self._image, offset=g["off"]))
                    for g in gl
                ]
            bank.io = ProcessDataIO(groups["rx"], groups["tx"], n_total=bank.n)
            bank._static_dirty = True
        self._dirty = False
        self._fast = bool(np.all(self._state == AlState.OP)) and self._cut_after is None

    # -- cyclic --------------------------------------------------------------------------
    def exchange(self, frame: bytearray) -> int:
        """One LRW datagram over the whole logical image; returns the working counter.

        ``frame`` has the master's layout (outputs then inputs). A lost frame changes
        nothing and returns 0, as no datagram comes back.
        """
        if self._dirty:
            self._rebuild()
        if self._lost:
            self._lost -= 1
            return 0
        if self._fast:
            out = self._out_size
            self._image[:out] = frame[:out]
            frame[out:self._total] = self._image[out:self._total]
            self._wd_left[:] = self._wd_timeout
            return 3 * len(self.slaves)
        wkc = 0
        image = self._image
        for s in self.slaves:
            if not self._reachable(s):
                continue
            if s.missed_frames:
                s.missed_frames -= 1
                continue
            if s.al_state >= AlState.SAFE_OP:
                if s.out_len:
                    a, b = s.out_off, s.out_off + s.out_len
                    image[a:b] = frame[a:b]
                    s.outputs_seen = True
                    self._wd_left[s.position] = self._wd_timeout[s.position]
                    wkc += 2
                if s.in_len:
                    a, b = s.in_off, s.in_off + s.in_len
                    frame[a:b] = image[a:b]
                    wkc += 1
        if self._cut_cycles and self._cut_after is not None:
            self._cut_cycles -= 1  # this frame was cut; the link comes back after the last one
            if self._cut_cycles == 0:
                self._cut_after = None
        self._fast = bool(np.all(self._state == _OP)) and self._cut_after is None and not any(s.missed_frames for s in self.slaves)
        return wkc

    def sync(self, dt: float) -> None:
        """SYNC0: watchdogs count down, then every bank runs one control period."""
        self._wd_left -= dt
        expired = (self._state == _OP) & (self._wd_left <= 1e-12)
        if np.count_nonzero(expired):
            for pos in np.flatnonzero(expired):
                s = self.slaves[pos]
                s.error = True
                s.al_status_code = 0x001B
                self._set_state(s, AlState.SAFE_OP)
        for bank in self.banks:
            bank.step(dt)
        self.time += dt
        self.cycles += 1

    # -- fault injection -----------------------------------------------------------------
    def lose_frames(self, n: int) -> None:
        """The next ``n`` frames are lost on the wire (none comes back)."""
        self._lost += int(n)

    def miss_frames(self, name: str, n: int) -> None:
        """Slave ``name`` does not process the next ``n`` frames that reach it."""
        for s in self.slaves:
            if s.name == name:
                s.missed_frames += int(n)
                self._fast = False
                return
        raise InvalidInput(f"no slave named {name!r}; slaves are {[s.name for s in self.slaves]}")

    def cut_link(self, after_position: int | None, cycles: int = 0) -> None:
        """Slaves behind ``after_position`` become unreachable (for ``cycles`` frames, 0 = until restored)."""
        self._cut_after = after_position
        self._cut_cycles = int(cycles)
        self._fast = False


@dataclass(slots=True)
class CycleResult:
    """Outcome of one process-data cycle."""

    #: working counter that came back (0 when the frame was lost)
    wkc: int
    #: working counter the master expects: 2 x outputs + inputs
    expected_wkc: int
    #: simulated time at the end of the cycle [s]
    time: float

    @property
    def ok(self) -> bool:
        return self.wkc == self.expected_wkc


@dataclass(frozen=True)
class SlaveDiagnosis:
    """What the master finds on one slave after a working-counter mismatch."""

    position: int
    name: str
    responding: bool
    al_state: int
    al_status_code: int

    @property
    def text(self) -> str:
        if not self.responding:
            return f"slave {self.position} ({self.name}) not responding"
        err = self.al_state & AL_ERROR_FLAG
        st = AlState(self.al_state & 0x0F).name
        return f"slave {self.position} ({self.name}) in {st}{'+ERROR' if err else ''}, AL status 0x{self.al_status_code:04X} ({AL_STATUS_CODES.get(self.al_status_code, '?')})"


class Master:
    """A SOEM-like EtherCAT master over a :class:`Segment`.

    ``cycle_time``: process-data period (SYNC0) [s], 1 ms for the 1 kHz loop.
    """

    def __init__(self, segment: Segment, *, cycle_time: float = 1e-3):
        if not cycle_time > 0:
            raise InvalidInput(f"cycle_time must be > 0 s, got {cycle_time!r}")
        self.segment = segment
        self.cycle_time = cycle_time
        self.names: list[str] = []
        self.identities: list[tuple[int, int]] = []
        self.rx_layouts: list[Layout] = []
        self.tx_layouts: list[Layout] = []
        self.out_offsets: list[int] = []
        self.in_offsets: list[int] = []
        self.iomap = bytearray()
        self.out_size = 0
        self.expected_wkc = 0
        self.last: CycleResult | None = None

    # -- set-up --------------------------------------------------------------------------
    def scan(self) -> int:
        """Count the slaves, read their identities, put them in INIT then PRE-OP."""
        n = self.segment.count_slaves()
        self.names = [s.name for s in self.segment.slaves[:n]]
        self.identities = [self.segment.read_identity(p) for p in range(n)]
        self.request_state(AlState.INIT)
        self.request_state(AlState.PRE_OP)
        return n

    def request_state(self, state: AlState, *, ack: bool = False, positions: Sequence[int] | None = None) -> None:
        """Request ``state`` on every slave (or ``positions``); refuse with the slave's AL code."""
        targets = range(len(self.names)) if positions is None else positions
        for p in targets:
            self.segment.al_control(p, int(state), ack=ack)
        for p in targets:
            status, code = self.segment.al_status(p)
            if status & AL_ERROR_FLAG or (status & 0x0F) != int(state):
                raise StateTransitionRefused(
                    f"slave {p} ({self.names[p]}) refused {AlState(state).name}: AL status 0x{status:02X}, "
                    f"code 0x{code:04X} ({AL_STATUS_CODES.get(code, 'unknown')})",
                    axis=self.names[p],
                    al_status_code=code,
                )

    def sdo_read(self, position: int, index: int, subindex: int = 0) -> int | float:
        """SDO upload, decoded with the type from the SDO information service."""
        dtype = _DTYPES[self.segment.sdo_info(position, index, subindex)]
        return struct.unpack("<" + dtype.fmt, self.segment.sdo_upload(position, index, subindex))[0]

    def sdo_write(self, position: int, index: int, subindex: int, value: int | float) -> None:
        """SDO download of ``value`` encoded with the object's type."""
        from cocoa_db.fieldbus.faults import SdoAbort

        dtype = _DTYPES[self.segment.sdo_info(position, index, subindex)]
        if dtype.is_integer:
            lo, hi = dtype.bounds
            if int(value) != value or not lo <= int(value) <= hi:
                raise SdoAbort(index, subindex, 0x06090030, axis=self.names[position] if self.names else None)
            data = struct.pack("<" + dtype.fmt, int(value))
        else:
            data = struct.pack("<" + dtype.fmt, float(value))
        self.segment.sdo_download(position, index, subindex, data)

    def _read_layout(self, position: int, sm: int) -> Layout:
        def dtype_of(index: int, subindex: int, _size: int):
            return _DTYPES[self.segment.sdo_info(position, index, subindex)]

        return read_layout(self.sdo_read, dtype_of, position, sm)

    def config_map(self) -> int:
        """Read every slave's PDO assignment by SDO, lay out the IOmap (outputs then inputs),
        program the FMMUs and go to SAFE-OP. Returns the IOmap size in bytes."""
        n = len(self.names)
        self.rx_layouts = [self._read_layout(p, 0x1C12) for p in range(n)]
        self.tx_layouts = [self._read_layout(p, 0x1C13) for p in range(n)]
        self.out_offsets, off = [], 0
        for lay in self.rx_layouts:
            self.out_offsets.append(off)
            off += lay.size
        self.out_size = off
        self.in_offsets = []
        for lay in self.tx_layouts:
            self.in_offsets.append(off)
            off += lay.size
        self.iomap = bytearray(off)
        for p in range(n):
            self.segment.configure_process_data(p, self.out_offsets[p], self.rx_layouts[p].size, self.in_offsets[p], self.tx_layouts[p].size)
        outputs_wkc = sum(1 for lay in self.rx_layouts if lay.size)
        inputs_wkc = sum(1 for lay in self.tx_layouts if lay.size)
        self.expected_wkc = 2 * outputs_wkc + inputs_wkc
        self.request_state(AlState.SAFE_OP)
        return len(self.iomap)

    def go_operational(self, *, cycles: int = 3) -> None:
        """Send valid outputs for a few cycles in SAFE-OP, then request OP."""
        for _ in range(cycles):
            self.cycle()
        self.request_state(AlState.OP)

    # -- cyclic --------------------------------------------------------------------------
    def cycle(self) -> CycleResult:
        """Exchange one frame, then let SYNC0 run one period."""
        wkc = self.segment.exchange(self.iomap)
        self.segment.sync(self.cycle_time)
        self.last = CycleResult(wkc, self.expected_wkc, self.segment.time)
        return self.last

    def diagnose(self) -> list[SlaveDiagnosis]:
        """Read every slave's AL status; slaves that do not answer are reported as such."""
        out = []
        for p, name in enumerate(self.names):
            try:
                status, code = self.segment.al_status(p)
                out.append(SlaveDiagnosis(p, name, True, status, code))
            except BusFault:
                out.append(SlaveDiagnosis(p, name, False, 0, 0))
        return out

    def set_watchdog(self, position: int, timeout: float) -> None:
        """Program the slave's sync-manager watchdog [s]."""
        self.segment.set_watchdog(position, timeout)

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.segment.time

    def close(self) -> None:
        """Nothing to release in-process (the interface of :class:`~cocoa_db.fieldbus.soem.SoemMaster`)."""

    # -- process-image views -------------------------------------------------------------
    def views(self, positions: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Structured ``(len(positions),)`` views of outputs and inputs of consecutive,
        identically mapped slaves, over the IOmap bytes."""
        positions = list(positions)
        if not positions:
            raise InvalidInput("positions must name at least one slave")
        if positions != list(range(positions[0], positions[0] + len(positions))):
            raise InvalidInput(f"positions must be consecutive, got {positions}")
        rx0, tx0 = self.rx_layouts[positions[0]], self.tx_layouts[positions[0]]
        for p in positions:
            if self.rx_layouts[p].signature != rx0.signature or self.tx_layouts[p].signature != tx0.signature:
                raise InvalidInput(f"slave {p} ({self.names[p]}) is mapped differently from slave {positions[0]}")
        rx = np.ndarray((len(positions),), dtype=rx0.numpy_dtype, buffer=self.iomap, offset=self.out_offsets[positions[0]])
        tx = np.ndarray((len(positions),), dtype=tx0.numpy_dtype, buffer=self.iomap, offset=self.in_offsets[positions[0]])
        return rx, tx


__all__ = ["AlState", "AL_ERROR_FLAG", "AL_STATUS_CODES", "al_request", "EscSlave", "Segment", "CycleResult", "SlaveDiagnosis", "Master"]

"""A real EtherCAT master, SOEM through ``pysoem``, with the interface of the in-process
:class:`~cocoa_db.fieldbus.ethercat.Master`: the controller drives the emulated segment on a
wire (``cocoa-db fieldbus emulate``) or real EPOS3 drives through it unchanged.

What it does on the wire is SOEM's own: ``config_init`` (scan, SII, mailboxes, PRE-OP),
CoE SDOs, ``config_map`` (PDO assignment read by SDO, FMMUs, SAFE-OP), distributed clocks
(``config_dc`` and SYNC0 at the cycle time on every DC slave), OP after a few cycles of valid
outputs, then one LRW (+ FRMW of the DC time) per :meth:`SoemMaster.cycle`.

The process image is kept in this object's own IOmap (outputs of every slave, then inputs,
the layout :meth:`views` gives numpy views over); each cycle copies it to and from pysoem's
per-slave buffers. A keep-alive thread writes the held outputs whenever the owner has not
cycled for ``keepalive`` seconds, so the drives' sync-manager watchdogs do not trip while the
controller plans (a real master's cyclic task never stops either). It writes them into each
slave's SM2 buffer by FPWR (one frame, a datagram per slave), not by the cyclic LRW: a write to the
sync manager triggers its watchdog on any ESC, and the emulator advances its mechanics per
cyclic (logical) frame only, so idle time adds no hold periods and neither this master's
clock nor the drives' simulated time moves while the controller is idle (as in-process).

Data types of SDO values come from ``reference`` (an object dictionary of the same device:
the EPOS3 model), since SOEM's SDO calls carry bytes only.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput, MissingDependency
from cocoa_db.fieldbus.coe import DataType, ObjectDictionary
from cocoa_db.fieldbus.ethercat import AL_ERROR_FLAG, AL_STATUS_CODES, AlState, CycleResult, SlaveDiagnosis
from cocoa_db.fieldbus.faults import BusFault, SdoAbort, StateTransitionRefused
from cocoa_db.fieldbus.pdo import Layout, read_layout

_UNSIGNED = {8: DataType.UNSIGNED8, 16: DataType.UNSIGNED16, 32: DataType.UNSIGNED32}


class SoemMaster:
    """SOEM on ``iface``. ``names``: what to call slave k in messages (the joint names);
    ``cycle_time`` [s]: process-data period and SYNC0 cycle; ``receive_timeout`` [s]: how long
    a cycle waits for its frame; ``paced``: sleep to hold ``cycle_time`` (real drives) or run as
    fast as the wire answers (the emulator, whose mechanics advance per frame); ``dc``: use
    distributed clocks; ``keepalive`` [s]: idle time after which the held outputs are resent
    (0: off); ``netns``: open the interface inside this network namespace."""

    def __init__(self, iface: str, *, names: Sequence[str] = (), reference: ObjectDictionary | None = None,
                 cycle_time: float = 1e-3, receive_timeout: float = 0.02, paced: bool = False, dc: bool = True,
                 keepalive: float = 0.02, netns: str | None = None):
        try:
            import pysoem
        except ImportError:
            raise MissingDependency("ethercat='soem:...' needs pysoem (pip install pysoem)") from None
        if not iface:
            raise InvalidInput("ethercat='soem:IFACE' needs an interface name, e.g. soem:eth0")
        self.pysoem = pysoem
        self.iface, self.reference, self.netns = iface, reference, netns
        self.cycle_time, self.receive_timeout, self.paced, self.dc = cycle_time, receive_timeout, paced, dc
        self.keepalive = keepalive
        self._given_names = list(names)
        self.names: list[str] = []
        self.identities: list[tuple[int, int]] = []
        self.rx_layouts: list[Layout] = []
        self.tx_layouts: list[Layout] = []
        self.out_offsets: list[int] = []
        self.sm2_starts: list[int] = []  #: each slave's SM2 (outputs) physical start address
        self.keepalive_writes = 0  #: keep-alive writes of the held outputs
        self.in_offsets: list[int] = []
        self.iomap = bytearray()
        self.expected_wkc = 0
        self.time = 0.0  #: the master's clock: cycles x cycle_time [s]
        self.last: CycleResult | None = None
        self._m = None
        self._lock = threading.RLock()
        self._last_cycle = time.monotonic()
        self._next = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._raw = None  # the keep-alive's raw socket

    # -- set-up --------------------------------------------------------------------------
    def _open(self):
        m = self.pysoem.Master()
        if self.netns:
            from cocoa_db.fieldbus.wire import in_netns

            with in_netns(self.netns):
                m.open(self.iface)
        else:
            m.open(self.iface)
        return m

    def scan(self) -> int:
        """``config_init``: count the slaves, read their SII, put them in PRE-OP."""
        with self._lock:
            try:
                self._m = self._open()
            except Exception as exc:  # pysoem raises ConnectionError or its own types
                raise BusFault(f"cannot open {self.iface!r} for EtherCAT: {exc}", cause="link") from None
            n = self._m.config_init()
            if n <= 0:
                raise BusFault(f"no EtherCAT slave answers on {self.iface!r}", cause="topology")
            slaves = self._m.slaves
            self.names = [self._given_names[p] if p < len(self._given_names) else f"slave {p}" for p in range(n)]
            self.identities = [(s.man, s.id) for s in slaves]
            self.request_state(AlState.PRE_OP)
            return n

    def _slave(self, p: int):
        return self._m.slaves[p]

    def _dtype(self, index: int, sub: int, size: int) -> DataType:
        ref = self.reference
        if ref is not None and (index, sub) in ref:
            return ref.entry(index, sub).dtype
        return _UNSIGNED.get(8 * size, DataType.UNSIGNED32)

    def sdo_read(self, position: int, index: int, subindex: int = 0) -> int | float:
        """SDO upload, decoded with the reference dictionary's type of the object."""
        data = self._mailbox(position, index, subindex, lambda s: s.sdo_read(index, subindex))
        dtype = self._dtype(index, subindex, len(data))
        if dtype.is_string:
            return data.decode("ascii", "replace")
        return struct.unpack("<" + dtype.fmt, data[:dtype.size].ljust(dtype.size, b"\x00"))[0]

    def sdo_write(self, position: int, index: int, subindex: int, value: int | float) -> None:
        """SDO download of ``value`` encoded with the reference dictionary's type."""
        dtype = self._dtype(index, subindex, 4)
        if dtype.is_integer:
            lo, hi = dtype.bounds
            if int(value) != value or not lo <= int(value) <= hi:
                raise SdoAbort(index, subindex, 0x06090030, axis=self.names[position])
            data = struct.pack("<" + dtype.fmt, int(value))
        else:
            data = struct.pack("<" + dtype.fmt, float(value))
        self._mailbox(position, index, subindex, lambda s: s.sdo_write(index, subindex, data))

    def _mailbox(self, position: int, index: int, subindex: int, transfer, attempts: int = 3):
        """One SDO transfer; an abort is the slave's answer, a lost mailbox frame is retried."""
        err = None
        for _ in range(attempts):
            with self._lock:
                try:
                    return transfer(self._slave(position))
                except self.pysoem.SdoError as exc:
                    raise SdoAbort(index, subindex, int(exc.abort_code), axis=self.names[position]) from None
                except (self.pysoem.WkcError, self.pysoem.MailboxError, self.pysoem.PacketError) as exc:
                    err = exc
        raise BusFault(f"SDO 0x{index:04X}:{subindex:02X} of {self.names[position]} failed {attempts} times: "
                       f"{type(err).__name__} {err}", axis=self.names[position], cause="mailbox")

    def set_watchdog(self, position: int, timeout: float) -> None:
        """Program the sync-manager watchdog (0x0420, in units of the 100 us divider) [s]."""
        units = int(round(timeout / 100e-6))
        if not 1 <= units <= 0xFFFF:
            raise InvalidInput(f"watchdog timeout must be in [0.0001, 6.5535] s, got {timeout!r}")
        with self._lock:
            self._slave(position)._fpwr(0x0420, struct.pack("<H", units))

    def _read_layout(self, position: int, sm: int) -> Layout:
        return read_layout(self.sdo_read, self._dtype, position, sm)

    def config_map(self) -> int:
        """SOEM's ``config_map`` (SAFE-OP), distributed clocks, and this side's IOmap layout."""
        n = len(self.names)
        self.rx_layouts = [self._read_layout(p, 0x1C12) for p in range(n)]
        self.tx_layouts = [self._read_layout(p, 0x1C13) for p in range(n)]
        with self._lock:
            size, slaves = self._map(attempts=3), self._m.slaves
            if self.dc and self._m.config_dc():
                for s in slaves:
                    s.dc_sync(True, int(round(self.cycle_time * 1e9)))
            self.expected_wkc = self._m.expected_wkc
        self.out_offsets = list(np.cumsum([0] + [lay.size for lay in self.rx_layouts])[:-1])
        out_size = sum(lay.size for lay in self.rx_layouts)
        self.in_offsets = list(out_size + np.cumsum([0] + [lay.size for lay in self.tx_layouts])[:-1])
        self.iomap = bytearray(out_size + sum(lay.size for lay in self.tx_layouts))
        self._check_state(AlState.SAFE_OP, range(n))
        with self._lock:
            self.sm2_starts = [struct.unpack("<H", bytes(s._fprd(0x0810, 2))[:2])[0] for s in self._m.slaves]
        self._start_keepalive()
        return size

    def _map(self, attempts: int) -> int:
        """SOEM's ``config_map``, checked against the PDO assignment read by SDO. SOEM reads
        the mappings of several slaves in parallel threads; a mailbox answer later than its
        frame timeout (a loaded host) leaves a hole, so a mismatch is retried from PRE-OP."""
        for attempt in range(attempts):
            size = self._m.config_map()
            bad = [(p, len(s.output), len(s.input)) for p, s in enumerate(self._m.slaves)
                   if (len(s.output), len(s.input)) != (self.rx_layouts[p].size, self.tx_layouts[p].size)]
            if not bad:
                return size
            self.request_state(AlState.PRE_OP)
        p, n_out, n_in = bad[0]
        raise BusFault(f"{self.names[p]}: SOEM mapped {n_out} + {n_in} bytes in {attempts} attempts, the PDO assignment says "
                       f"{self.rx_layouts[p].size} + {self.tx_layouts[p].size}", axis=self.names[p], cause="mapping")

    def go_operational(self, *, cycles: int = 3) -> None:
        """Valid outputs for a few cycles in SAFE-OP, then OP (cycling until every slave is there)."""
        for _ in range(cycles):
            self.cycle()
        with self._lock:
            self._m.state = self.pysoem.OP_STATE
            self._m.write_state()
            for _ in range(200):
                self.cycle()
                if self._m.state_check(self.pysoem.OP_STATE, 1000) == self.pysoem.OP_STATE:
                    return
        self._check_state(AlState.OP, range(len(self.names)))

    def request_state(self, state: AlState, *, ack: bool = False, positions: Sequence[int] | None = None) -> None:
        """Request ``state`` on every slave (or ``positions``); refuse with the slave's AL code."""
        targets = list(range(len(self.names)) if positions is None else positions)
        with self._lock:
            for p in targets:
                s = self._slave(p)
                s.state = int(state) | (0x10 if ack else 0)
                s.write_state()
            self._check_state(state, targets)

    def _check_state(self, state: AlState, targets) -> None:
        with self._lock:
            for p in targets:
                s = self._slave(p)
                got = s.state_check(int(state), 200_000)
                if got != int(state):
                    self._m.read_state()
                    code = s.al_status
                    raise StateTransitionRefused(
                        f"slave {p} ({self.names[p]}) refused {AlState(state).name}: AL status 0x{s.state:02X}, "
                        f"code 0x{code:04X} ({AL_STATUS_CODES.get(code, self.pysoem.al_status_code_to_string(code))})",
                        axis=self.names[p], al_status_code=code)

    # -- cyclic --------------------------------------------------------------------------
    def cycle(self) -> CycleResult:
        """One frame: outputs out, inputs in; the working counter that came back (0: none)."""
        with self._lock:
            if self.paced:
                now = time.perf_counter()
                self._next = now if self._next is None or self._next < now - self.cycle_time else self._next
                if self._next > now:
                    time.sleep(self._next - now)
                self._next += self.cycle_time
            io, slaves = self.iomap, self._m.slaves
            for s, o, lay in zip(slaves, self.out_offsets, self.rx_layouts):
                s.output = bytes(io[o:o + lay.size])
            self._m.send_processdata()
            wkc = self._m.receive_processdata(int(self.receive_timeout * 1e6))
            if wkc > 0:
                for s, i, lay in zip(slaves, self.in_offsets, self.tx_layouts):
                    io[i:i + lay.size] = s.input
            self.time += self.cycle_time
            self._last_cycle = time.monotonic()
            self.last = CycleResult(max(wkc, 0), self.expected_wkc, self.time)
            return self.last

    def diagnose(self) -> list[SlaveDiagnosis]:
        """Every slave's AL state and code (``read_state``); a slave that does not answer reads 0."""
        out = []
        with self._lock:
            self._m.read_state()
            for p, (s, name) in enumerate(zip(self._m.slaves, self.names)):
                state = s.state
                out.append(SlaveDiagnosis(p, name, state != 0, state, s.al_status if state & AL_ERROR_FLAG else 0))
        return out

    def views(self, positions: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Structured ``(len(positions),)`` views of the outputs and inputs of consecutive,
        identically mapped slaves over this master's IOmap."""
        positions = list(positions)
        if not positions or positions != list(range(positions[0], positions[0] + len(positions))):
            raise InvalidInput(f"positions must be consecutive slaves, got {positions}")
        rx0, tx0 = self.rx_layouts[positions[0]], self.tx_layouts[positions[0]]
        for p in positions:
            if self.rx_layouts[p].signature != rx0.signature or self.tx_layouts[p].signature != tx0.signature:
                raise InvalidInput(f"slave {p} ({self.names[p]}) is mapped differently from slave {positions[0]}")
        rx = np.ndarray((len(positions),), dtype=rx0.numpy_dtype, buffer=self.iomap, offset=int(self.out_offsets[positions[0]]))
        tx = np.ndarray((len(positions),), dtype=tx0.numpy_dtype, buffer=self.iomap, offset=int(self.in_offsets[positions[0]]))
        return rx, tx

    # -- keep-alive and close --------------------------------------------------------------
    def _start_keepalive(self) -> None:
        if self.keepalive <= 0 or self._thread is not None:
            return

        def run():
            while not self._stop.wait(self.keepalive / 4):
                if time.monotonic() - self._last_cycle > self.keepalive:
                    try:
                        self.hold_outputs()
                    except Exception:  # the owner sees the failure on its next cycle
                        pass

        self._thread = threading.Thread(target=run, name="soem-keepalive", daemon=True)
        self._thread.start()

    def hold_outputs(self) -> None:
        """Write the held outputs into every slave's SM2 buffer: one frame of FPWR datagrams
        (one per slave, at SOEM's station addresses 0x1001 + position) sent on a raw socket of
        this interface. The sync-manager watchdogs see the write; no cyclic (logical) frame
        goes out and the clock does not advance. The frame's index (0xFF) is beyond SOEM's
        buffers, so SOEM drops its copy of the answer."""
        with self._lock:
            if self._raw is None:
                self._raw = self._open_raw()
            io, parts = self.iomap, []
            items = [(p, start, bytes(io[o:o + lay.size])) for p, (start, o, lay)
                     in enumerate(zip(self.sm2_starts, self.out_offsets, self.rx_layouts)) if lay.size]
            for k, (p, start, data) in enumerate(items):
                more = 0x8000 if k < len(items) - 1 else 0
                parts.append(struct.pack("<BBHHHH", 5, 0xFF, 0x1001 + p, start, len(data) | more, 0) + data + b"\x00\x00")
            body = b"".join(parts)
            frame = b"\xff" * 6 + b"\x01" * 6 + b"\x88\xa4" + struct.pack("<H", len(body) | 0x1000) + body
            self._drain()
            self._raw.send(frame.ljust(60, b"\x00"))
            self._last_cycle = time.monotonic()
            self.keepalive_writes += 1

    def _open_raw(self):
        import socket

        def make():
            sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4))
            sock.bind((self.iface, 0x88A4))
            sock.setblocking(False)
            return sock

        if self.netns:
            from cocoa_db.fieldbus.wire import in_netns

            with in_netns(self.netns):
                return make()
        return make()

    def _drain(self) -> None:
        """Empty the raw socket's queue (it sees every EtherCAT frame, SOEM's answers too)."""
        while True:
            try:
                self._raw.recv(2048)
            except (BlockingIOError, InterruptedError):
                return

    def close(self) -> None:
        """Stop the keep-alive, take every slave to INIT, close the interface."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._raw is not None:
                self._raw.close()
                self._raw = None
            if self._m is not None:
                try:
                    self._m.state = self.pysoem.INIT_STATE
                    self._m.write_state()
                finally:
                    self._m.close()
                    self._m = None


__all__ = ["SoemMaster"]

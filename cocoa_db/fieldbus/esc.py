"""EtherCAT slave controllers (ESCs) in front of the simulated drives, answering real frames.

:class:`EscSegment` is a line of emulated ESCs, one per drive of each
:class:`~cocoa_db.fieldbus.cia402.DriveBank`. :meth:`EscSegment.process` takes one EtherCAT
frame as it arrives on the wire (Ethernet header, EtherType 0x88A4) and returns the frame as
it comes back to the master: every datagram handled by every slave it reaches, data and
working counter filled in, auto-increment addresses counted up. What an ESC does is the
ET1100 register map (Beckhoff datasheet, section II) as far as a master touches it:

- identity and features (0x0000-0x0008, DC supported), station address and alias
  (0x0010/0x0012), DL control and status (0x0100/0x0110: the ports of a line), AL control,
  status and status code (0x0120/0x0130/0x0134), PDI control (0x0140), the watchdog divider
  and the sync-manager watchdog (0x0400/0x0420), the SII EEPROM interface (0x0500-0x050F:
  4- or 8-byte reads of :mod:`~cocoa_db.fieldbus.sii` images), FMMUs (0x0600), sync managers
  (0x0800) and the distributed-clock registers SOEM uses (0x0900-0x09A7);
- read-only fields stay read-only (a write changes only the bits a master may write);
- SM0/SM1 as mailboxes (full when their last byte is written, empty when their last byte is
  read) carrying CoE (:mod:`~cocoa_db.fieldbus.mailbox`), SM2/SM3 as process data reached
  through the FMMUs by LRD/LWR/LRW, with the working-counter rules (+1 read, +1 write; +2 for
  the write of an LRW or of any read-write command);
- the AL state machine with the checks of the slave application
  (:func:`~cocoa_db.fieldbus.ethercat.al_request`): mailbox configuration for PRE-OP (0x0016),
  SM2/SM3 lengths and FMMUs for SAFE-OP (0x001D/0x001E), valid outputs for OP (0x0019), and
  the sync-manager watchdog dropping OP to SAFE-OP+ERROR (0x001B) on the ESC's own clock.

The drives behind it are today's :class:`~cocoa_db.fieldbus.cia402.DriveBank` objects, with
their object dictionaries and PDO tables. The process data of all slaves live in two shared
buffers, one per direction, with each bank's numpy views over them, so a cycle costs a few
slice copies. Mechanics advance only through :meth:`EscSegment.sync`, which the wire loop
calls once per cyclic frame (one with a logical datagram): the simulation is deterministic
whatever the wall clock does. Only the watchdog looks at the wall clock, as the hardware does.

Fault injection: :meth:`EscSegment.lose_frames` (cyclic frames lost: no answer, the drives'
SYNC0 still runs), :meth:`EscSegment.miss_frames` (one slave skips frames),
:meth:`EscSegment.cut_link` (slaves behind a position unreachable).
"""

from __future__ import annotations

import struct
import time
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.cia402 import DriveBank, ProcessDataIO
from cocoa_db.fieldbus.ethercat import AlState, al_request
from cocoa_db.fieldbus.mailbox import MBX_HEADER, CoeServer
from cocoa_db.fieldbus.sii import SM_CONTROL, SiiIdentity, SiiLayout, sii_image

ETHERTYPE = 0x88A4
MEMORY = 0x3000  # registers 0x0000-0x0FFF and 8 KiB of process RAM
RAM = 0x1000
# datagram commands
NOP, APRD, APWR, APRW, FPRD, FPWR, FPRW, BRD, BWR, BRW, LRD, LWR, LRW, ARMW, FRMW = range(15)
_READS = {APRD, APRW, FPRD, FPRW, BRD, BRW, ARMW, FRMW}
_WRITES = {APWR, APRW, FPWR, FPRW, BWR, BRW}
#: DC: receive-time step between neighbouring ports [ns] (a cable and an ESC's forwarding)
PORT_DELAY_NS = 100


def _writable_mask() -> bytearray:
    """Per register byte, the bits a master may write (0: read-only for EtherCAT)."""
    m = bytearray(MEMORY)

    def rw(start, n, value=0xFF):
        m[start:start + n] = bytes([value]) * n

    rw(0x0010, 2)  # configured station address
    rw(0x0100, 4)  # DL control
    rw(0x0108, 2)  # physical read/write offset
    rw(0x0120, 2)  # AL control
    rw(0x0200, 2)  # ECAT event mask
    rw(0x0300, 14)  # error counters (a write clears them)
    rw(0x0400, 2); rw(0x0410, 2); rw(0x0420, 2)  # watchdog divider, PDI and SM watchdog times
    rw(0x0500, 1, 0x03)  # EEPROM configuration
    m[0x0502], m[0x0503] = 0x01, 0x07  # EEPROM write enable, command
    rw(0x0504, 4); rw(0x0508, 8)  # EEPROM address and data
    rw(0x0600, 256)  # FMMUs
    for k in range(16):  # sync managers: start, length, control, (status), activate, (PDI control)
        rw(0x0800 + 8 * k, 5)
        m[0x0806 + 8 * k] = 0x03  # enable, repeat request
    rw(0x0900, 4)  # a write latches the receive times
    rw(0x0910, 8)  # system time (a write is the drift compensation)
    rw(0x0920, 12); rw(0x0930, 2); rw(0x0934, 2)  # offset, delay; speed counter, filter depths
    rw(0x0980, 2); rw(0x0990, 8); rw(0x09A0, 8)  # cyclic unit, activation, start time, cycle times
    return m


_MASK = _writable_mask()


class Esc:
    """One emulated ESC: register memory, SII image, mailbox, FMMU and SM configuration."""

    def __init__(self, segment: "EscSegment", position: int, bank: DriveBank, index: int, sii: bytes, layout: SiiLayout):
        self.segment, self.position, self.bank, self.index = segment, position, bank, index
        self.name = bank.axes[index].name
        self.sii = bytearray(sii)
        self.layout = layout
        self.mem = bytearray(MEMORY)
        self.coe = CoeServer(bank.ods[index], layout.mbx_in[1])
        self.al_state = AlState.INIT
        self.error = False
        self.code = 0
        self.missed = 0
        self.pd: list[tuple[int, int, bytearray, int, bool]] = []  # (start, length, buffer, offset, output)
        self._mbx_full = [False, False]  # SM0, SM1
        self._queue: list[bytes] = []
        self._last_sent = b""
        self.latched = (0, 0)  # DC receive times at ports 0 and 1 [ns]
        m = self.mem
        struct.pack_into("<BBHBBHH", m, 0, 0x11, 0x02, 0x0001, 8, 8, 0x0F08, 0x000C)  # ET1100-like, 8 KiB, DC 64 bit
        m[0x0007] = 0x0F  # ports 0 and 1: MII
        struct.pack_into("<H", m, 0x0012, struct.unpack_from("<H", sii, 8)[0])  # alias from SII word 4
        struct.pack_into("<H", m, 0x0140, struct.unpack_from("<H", sii, 0)[0])  # PDI control from SII word 0
        struct.pack_into("<H", m, 0x0400, 2498)  # watchdog divider: 100 us
        struct.pack_into("<HH", m, 0x0410, 1000, 0)
        struct.pack_into("<H", m, 0x0420, 1000)  # SM watchdog: 1000 x 100 us
        m[0x0440] = 0x01
        struct.pack_into("<H", m, 0x0502, 0x0040)  # 8-byte EEPROM reads
        self._publish_al()

    @property
    def station_address(self) -> int:
        return struct.unpack_from("<H", self.mem, 0x0010)[0]

    # -- AL state -----------------------------------------------------------------------
    def _publish_al(self) -> None:
        struct.pack_into("<HHH", self.mem, 0x0130, int(self.al_state) | (0x10 if self.error else 0), 0, self.code)

    def _check(self, current: AlState, target: AlState) -> int:
        """The slave application's refusal code (0: accept) for an upward transition."""
        if target == AlState.PRE_OP:
            for k, (start, length), mode in ((0, self.layout.mbx_out, 0x06), (1, self.layout.mbx_in, 0x02)):
                s, n, ctrl, act = self.sm(k)
                if (s, n) != (start, length) or ctrl & 0x0F != mode or not act & 1:
                    return 0x0016
        elif target == AlState.SAFE_OP:
            for k, direction, code, ftype in ((2, "rx", 0x001D, 2), (3, "tx", 0x001E, 1)):
                size = self.bank.pdo[self.index].layout(direction).size
                s, n, ctrl, act = self.sm(k)
                if size and (n != size or not act & 1 or not self._fmmu_covers(s, n, ftype)):
                    return code
        elif target == AlState.OP and self.bank.pdo[self.index].layout("rx").size and not self.outputs_seen:
            return 0x0019
        return 0

    def al_control(self, control: int) -> None:
        before = self.al_state
        state, self.error, self.code = al_request(before, self.error, self.code, control, self._check)
        if state != before:
            self.set_state(state)
        self._publish_al()

    def set_state(self, state: AlState) -> None:
        """Enter ``state`` (the application's side: mailboxes, process data, the drive)."""
        before, self.al_state = self.al_state, state
        if state == AlState.SAFE_OP and before == AlState.PRE_OP:
            self.segment.seen[self.position] = False
        self.segment.op[self.position] = state == AlState.OP
        if state < AlState.PRE_OP or state == AlState.BOOT:
            self._mbx_full = [False, False]
            self._queue.clear()
        self.bank.pdo_writable[self.index] = state == AlState.PRE_OP
        if before == AlState.OP and state != AlState.OP:
            self.bank.comm_lost(self.index)
        elif state == AlState.OP:
            self.segment.watchdog_kick(self.position)
            self.bank.comm_restored(self.index)
        self._publish_al()
        self.segment.invalidate()

    def fault(self, code: int, state: AlState = AlState.SAFE_OP) -> None:
        """The application drops to ``state`` with the error flag and ``code`` (e.g. the watchdog)."""
        self.error, self.code = True, code
        self.set_state(state)

    # -- configuration --------------------------------------------------------------------
    def sm(self, k: int) -> tuple[int, int, int, int]:
        """Sync manager ``k``: (physical start, length, control byte, activate byte)."""
        s, n, ctrl, _, act = struct.unpack_from("<HHBBB", self.mem, 0x0800 + 8 * k)
        return s, n, ctrl, act

    def fmmus(self) -> list[tuple[int, int, int, int]]:
        """Active FMMUs: (logical start, length, physical start, type: 1 read, 2 write, 3 both)."""
        out = []
        for k in range(16):
            ls, ln, _, _, ps, _, kind, act = struct.unpack_from("<IHBBHBBB", self.mem, 0x0600 + 16 * k)
            if act & 1 and ln and kind & 3:
                out.append((ls, ln, ps, kind & 3))
        return out

    def _fmmu_covers(self, start: int, length: int, kind: int) -> bool:
        covered = set()
        for ls, ln, ps, k in self.fmmus():
            if k & kind:
                covered.update(range(max(ps, start), min(ps + ln, start + length)))
        return len(covered) == length

    def sm_usable(self, k: int) -> bool:
        """SM ``k`` is enabled by the master and not switched off by the application."""
        if not self.sm(k)[3] & 1:
            return False
        return self.al_state >= AlState.PRE_OP and self.al_state != AlState.BOOT if k < 2 else self.al_state >= AlState.SAFE_OP

    def watchdog_time(self) -> float:
        """The process-data watchdog [s] (inf when SM2 has it switched off)."""
        divider, wd = struct.unpack_from("<H", self.mem, 0x0400)[0], struct.unpack_from("<H", self.mem, 0x0420)[0]
        if not wd or not self.sm(2)[2] & 0x40:
            return float("inf")
        return wd * (divider + 2) * 40e-9

    # -- memory access --------------------------------------------------------------------
    def read(self, addr: int, n: int) -> bytes | None:
        """What the ESC returns for a read of ``n`` bytes at ``addr`` (None: not granted)."""
        end = addr + n
        if end > MEMORY:
            return None
        if addr <= 0x0917 and end > 0x0910:
            struct.pack_into("<Q", self.mem, 0x0910, self.system_time() & 0xFFFFFFFFFFFFFFFF)
        if addr < 0x0806 + 8 * 2 and end > 0x0805:
            for k in (0, 1):
                self.mem[0x0805 + 8 * k] = 0x08 if self._mbx_full[k] else 0x00
        if end <= RAM:
            return bytes(self.mem[addr:end])
        mbx = self._mailbox_overlap(addr, end)
        if mbx == 0:
            return None  # the master cannot read its own mailbox
        if mbx == 1:
            if not self._mbx_full[1]:
                return None
            out = bytes(self.mem[addr:end])
            if end >= self.layout.mbx_in[0] + self.layout.mbx_in[1]:
                self._mbx_full[1] = False
                self._next_message()
            return out
        out = bytearray(self.mem[addr:end])
        for start, length, buf, off, _ in self.pd:
            lo, hi = max(addr, start), min(end, start + length)
            if lo < hi:
                out[lo - addr:hi - addr] = buf[off + lo - start:off + hi - start]
        return bytes(out)

    def write(self, addr: int, data: bytes) -> bool:
        """A write of ``data`` at ``addr``; returns whether the ESC took it."""
        end = addr + len(data)
        if end > MEMORY:
            return False
        if addr < RAM:
            m = self.mem
            for i, b in enumerate(data, addr):
                mask = _MASK[i]
                if mask:
                    m[i] = (m[i] & ~mask) | (b & mask)
            self._register_hooks(addr, end)
            return True
        mbx = self._mailbox_overlap(addr, end)
        if mbx == 1:
            return False
        if mbx == 0:
            if self._mbx_full[0]:
                return False
            self.mem[addr:end] = data
            start, length = self.layout.mbx_out
            if end >= start + length:
                self._mailbox_received(bytes(self.mem[start:start + length]))
            return True
        self.mem[addr:end] = data
        for start, length, buf, off, output in self.pd:
            lo, hi = max(addr, start), min(end, start + length)
            if lo < hi:
                buf[off + lo - start:off + hi - start] = data[lo - addr:hi - addr]
                if output:
                    self.outputs_written()
        return True

    @property
    def outputs_seen(self) -> bool:
        """Valid outputs arrived since the slave entered SAFE-OP."""
        return bool(self.segment.seen[self.position])

    def outputs_written(self) -> None:
        self.segment.seen[self.position] = True
        self.segment.watchdog_kick(self.position)

    def _register_hooks(self, addr: int, end: int) -> None:
        def hit(a, n=1):
            return addr < a + n and end > a

        if hit(0x0120, 2):
            self.al_control(struct.unpack_from("<H", self.mem, 0x0120)[0])
        if hit(0x0300, 14):
            self.mem[max(addr, 0x0300):min(end, 0x030E)] = bytes(min(end, 0x030E) - max(addr, 0x0300))
        if hit(0x0502, 2):
            self._eeprom_command()
        if hit(0x0600, 256) or hit(0x0800, 128) or hit(0x0400, 2) or hit(0x0420, 2) or hit(0x0980, 2) or hit(0x09A0, 4):
            self.segment.invalidate()
        if hit(0x0900, 4):
            self.segment.latch_receive_times()
        if hit(0x0806, 1) or hit(0x080E, 1):
            self._repeat_request()

    def _mailbox_overlap(self, addr: int, end: int) -> int:
        """0 / 1 when the access touches the SM0 / SM1 mailbox, else -1."""
        for k, (start, length) in enumerate((self.layout.mbx_out, self.layout.mbx_in)):
            if addr < start + length and end > start and self.sm_usable(k):
                return k
        return -1

    # -- EEPROM -----------------------------------------------------------------------------
    def _eeprom_command(self) -> None:
        ctl = struct.unpack_from("<H", self.mem, 0x0502)[0]
        word = struct.unpack_from("<I", self.mem, 0x0504)[0]
        command = ctl & 0x0700
        if command == 0x0100:  # read 8 bytes from the word address
            a = 2 * (word & 0xFFFF)
            self.mem[0x0508:0x0510] = bytes(self.sii[a:a + 8]).ljust(8, b"\xff")
        elif command == 0x0200 and ctl & 0x0001:  # write one word (needs the write enable bit)
            a = 2 * (word & 0xFFFF)
            if a + 2 <= len(self.sii):
                self.sii[a:a + 2] = self.mem[0x0508:0x050A]
        struct.pack_into("<H", self.mem, 0x0502, 0x0040)  # done: not busy, no error

    # -- mailbox ----------------------------------------------------------------------------
    def _mailbox_received(self, message: bytes) -> None:
        self._mbx_full[0] = False  # the application takes the message at once
        self._queue.extend(self.coe.handle(message))
        self._next_message()

    def _next_message(self) -> None:
        if self._mbx_full[1] or not self._queue:
            return
        start, length = self.layout.mbx_in
        msg = self._queue.pop(0)[:length]
        self.mem[start:start + length] = msg.ljust(length, b"\x00")
        self._last_sent = msg
        self._mbx_full[1] = True

    def _repeat_request(self) -> None:
        """SM1 repeat: the master lost the last read; put the same message back."""
        act, pdi = self.mem[0x080E], self.mem[0x080F]
        if (act ^ (pdi << 0)) & 0x02:
            self.mem[0x080F] = (pdi & ~0x02) | (act & 0x02)
            if self._last_sent and not self._mbx_full[1]:
                self._queue.insert(0, self._last_sent)
                self._next_message()

    # -- distributed clocks -----------------------------------------------------------------
    def system_time(self) -> int:
        offset = struct.unpack_from("<q", self.mem, 0x0920)[0]
        return self.segment.clock_ns() + PORT_DELAY_NS * self.position + offset

    def latch(self, t0: int, t1: int) -> None:
        self.latched = (t0, t1)
        struct.pack_into("<IIII", self.mem, 0x0900, t0 & 0xFFFFFFFF, t1 & 0xFFFFFFFF, 0, 0)
        struct.pack_into("<Q", self.mem, 0x0918, t0)

    def sync0_period(self) -> float | None:
        """The SYNC0 cycle [s] when the master has activated it, else None."""
        if self.mem[0x0981] & 0x03 == 0x03:
            cycle = struct.unpack_from("<I", self.mem, 0x09A0)[0]
            if cycle:
                return cycle * 1e-9
        return None


def drive_identity(bank: DriveBank, k: int) -> SiiIdentity:
    """The SII identity of drive ``k`` of ``bank``: the EPOS3's vendor and product, the same
    revision and serial number as its object 0x1018, the axis name as the device name."""
    od = bank.ods[k]
    return SiiIdentity(bank.vendor_id, bank.product_code, int(od.read(0x1018, 3)), int(od.read(0x1018, 4)),
                       name="EPOS3 70/10 EtherCAT", order=bank.axes[k].name)


class EscSegment:
    """A line of emulated ESCs, one per drive of each bank, in bank order.

    ``banks``: the drive banks on the line; ``period``: the control period the mechanics
    advance per cyclic frame when the master has not activated SYNC0 [s].
    """

    def __init__(self, banks: Sequence[DriveBank], *, period: float = 1e-3, layout: SiiLayout = SiiLayout()):
        if not period > 0:
            raise InvalidInput(f"period must be > 0 s, got {period!r}")
        self.banks = list(banks)
        self.period = period
        self.slaves: list[Esc] = []
        n = sum(b.n for b in self.banks)
        self.op = np.zeros(n, dtype=bool)
        self.seen = np.zeros(n, dtype=bool)
        for bank in self.banks:
            for k in range(bank.n):
                p = bank.pdo[k]
                image = sii_image(drive_identity(bank, k), bank.ods[k], p.rx, p.tx, p.assign[0x1C12], p.assign[0x1C13], layout)
                self.slaves.append(Esc(self, len(self.slaves), bank, k, image, layout))
        n = len(self.slaves)
        self.time = 0.0  #: simulated time [s]
        self.cycles = 0  #: cyclic frames (mechanics steps)
        self.frames = 0  #: frames answered
        self._t0 = time.monotonic_ns()
        self._wd_last = np.zeros(n)
        self._wd_time = np.full(n, np.inf)
        self.op = np.zeros(n, dtype=bool)  #: slaves in OP
        self.seen = np.zeros(n, dtype=bool)  #: slaves that took outputs since entering SAFE-OP
        self._dc_period: float | None = None
        self._lost = 0
        self._cut_after: int | None = None
        self._plans: dict = {}
        self._out = bytearray()
        self._in = bytearray()
        self._dirty = True
        for s in self.slaves:
            s.bank.pdo_writable[s.index] = False
        self._update_topology()

    # -- clocks and bookkeeping -------------------------------------------------------------
    def clock_ns(self) -> int:
        """The ESCs' local clock [ns] (wall clock since start: only DC registers and the watchdog use it)."""
        return time.monotonic_ns() - self._t0

    def reachable(self) -> int:
        """How many slaves a frame reaches."""
        return len(self.slaves) if self._cut_after is None else min(self._cut_after + 1, len(self.slaves))

    def invalidate(self) -> None:
        self._dirty = True

    def watchdog_kick(self, position: int) -> None:
        self._wd_last[position] = time.monotonic()

    def latch_receive_times(self) -> None:
        """BWR 0x0900: every reached ESC latches when the frame passed its ports 0 and 1."""
        t, n = self.clock_ns(), self.reachable()
        for s in self.slaves[:n]:
            back = t + PORT_DELAY_NS * (2 * (n - 1) - s.position) + PORT_DELAY_NS // 2 if s.position < n - 1 else 0
            s.latch(t + PORT_DELAY_NS * s.position, back)

    def _update_topology(self) -> None:
        n = self.reachable()
        for s in self.slaves:
            # PDI operational; port 0 open with communication; port 1 open (next slave) or
            # closed; ports 2 and 3 not there (closed, no link)
            last = s.position >= n - 1
            dl = 0x0001 | 0x0010 | 0x0200 | 0x1000 | 0x4000 | (0x0400 if last else 0x0820)
            struct.pack_into("<H", s.mem, 0x0110, dl)

    def _rebuild(self) -> None:
        """Lay the SM2/SM3 memory of every slave into two shared buffers (kept contents) and
        hand each bank numpy views over the slaves whose mapping matches their PDO layout."""
        old = {(s.position, o): (buf, off, ln) for s in self.slaves for st, ln, buf, off, o in s.pd}
        sizes = [(s.sm(2)[1] if s.sm(2)[3] & 1 else 0, s.sm(3)[1] if s.sm(3)[3] & 1 else 0) for s in self.slaves]
        self._out = bytearray(sum(a for a, _ in sizes))
        self._in = bytearray(sum(b for _, b in sizes))
        offs = {True: 0, False: 0}
        for s, (n_out, n_in) in zip(self.slaves, sizes):
            s.pd = []
            for output, k, n, buf in ((True, 2, n_out, self._out), (False, 3, n_in, self._in)):
                if not n:
                    continue
                prev = old.get((s.position, output))
                if prev is not None:
                    buf[offs[output]:offs[output] + min(n, prev[2])] = prev[0][prev[1]:prev[1] + min(n, prev[2])]
                s.pd.append((s.sm(k)[0], n, buf, offs[output], output))
                offs[output] += n
        for bank in self.banks:
            self._bank_views(bank)
        self._wd_time = np.array([s.watchdog_time() for s in self.slaves])
        self._dc_period = next((p for p in (s.sync0_period() for s in self.slaves) if p), None)
        self._plans.clear()
        self._dirty = False

    def _bank_views(self, bank: DriveBank) -> None:
        groups = {}
        for output, direction in ((True, "rx"), (False, "tx")):
            runs, cur = [], None
            for s in (s for s in self.slaves if s.bank is bank):
                layout = bank.pdo[s.index].layout(direction)
                win = [(buf, off, n) for _, n, buf, off, o in s.pd if o == output]
                if not win or win[0][2] != layout.size or not layout.size or s.al_state < AlState.SAFE_OP:
                    cur = None
                    continue
                buf, off, _ = win[0]
                if cur is not None and cur["sig"] == layout.signature and off == cur["off"] + layout.size * len(cur["idx"]):
                    cur["idx"].append(s.index)
                else:
                    cur = {"sig": layout.signature, "off": off, "idx": [s.index], "layout": layout, "buf": buf}
                    runs.append(cur)
            groups[direction] = [(g["idx"], np.ndarray((len(g["idx"]),), dtype=g["layout"].numpy_dtype, buffer=g["buf"],
                                                       offset=g["off"])) for g in runs]
        bank.io = ProcessDataIO(groups["rx"], groups["tx"], n_total=bank.n)
        bank._static_dirty = True

    # -- frames -----------------------------------------------------------------------------
    def process(self, frame: bytes) -> tuple[bytearray | None, bool]:
        """One frame from the master: ``(the frame as it returns, or None, cyclic)``.

        ``cyclic`` says the frame carried a logical (process-data) datagram: the caller then
        runs :meth:`sync` once, after sending the answer. A frame lost by fault injection
        returns ``(None, True)``: nothing answers, but SYNC0 still runs.
        """
        if len(frame) < 28 or frame[12] != 0x88 or frame[13] != 0xA4:
            return None, False
        header = frame[14] | frame[15] << 8
        if header >> 12 != 1:
            return None, False
        if self._dirty:
            self._rebuild()
        self.check_watchdogs()
        buf = bytearray(frame)
        datagrams, cyclic, off = [], False, 16
        while off + 12 <= len(buf):
            cmd, _, adp, ado, flags = struct.unpack_from("<BBHHH", buf, off)
            n = flags & 0x7FF
            if off + 12 + n > len(buf):
                break
            cyclic |= cmd in (LRD, LWR, LRW)
            datagrams.append((off, cmd, adp, ado, n))
            if not flags & 0x8000:
                break
            off += 12 + n
        if cyclic and self._lost:
            self._lost -= 1
            return None, True
        buf[6] |= 0x02  # the ESC that sends the frame back marks the source address as local
        for off, cmd, adp, ado, n in datagrams:
            inc, adp_after = self._datagram(cmd, adp, ado, buf, off + 10, n)
            w = off + 10 + n
            struct.pack_into("<H", buf, w, (struct.unpack_from("<H", buf, w)[0] + inc) & 0xFFFF)
            if adp_after != adp:
                struct.pack_into("<H", buf, off + 2, adp_after & 0xFFFF)
        self.frames += 1
        return buf, cyclic

    def _datagram(self, cmd: int, adp: int, ado: int, buf: bytearray, d: int, n: int) -> tuple[int, int]:
        """Every reached slave handles one datagram: ``(working-counter increment, ADP after)``."""
        if cmd in (LRD, LWR, LRW):
            return self._logical(cmd, adp | (ado << 16), buf, d, n), adp
        reach = self.slaves[:self.reachable()]
        if cmd in (APRD, APWR, APRW, ARMW):
            pos = (0x10000 - adp) & 0xFFFF
            target = reach[pos] if pos < len(reach) else None
            after = adp + len(reach)
        elif cmd in (FPRD, FPWR, FPRW, FRMW):
            target = next((s for s in reach if s.station_address == adp), None)
            after = adp
        elif cmd in (BRD, BWR, BRW):
            return self._broadcast(cmd, reach, ado, buf, d, n), adp + len(reach)
        else:
            return 0, adp
        if cmd in (ARMW, FRMW):  # the addressed slave reads, every other one writes
            inc = self._access(target, FPRD, ado, buf, d, n) if target is not None else 0
            data = bytes(buf[d:d + n])
            for s in reach:
                if s is not target and s.write(ado, data):
                    inc += 1
            return inc, after
        return (self._access(target, cmd, ado, buf, d, n) if target is not None else 0), after

    def _access(self, s: Esc, cmd: int, ado: int, buf: bytearray, d: int, n: int) -> int:
        inc, data = 0, bytes(buf[d:d + n])
        if cmd in _READS:
            got = s.read(ado, n)
            if got is not None:
                buf[d:d + n] = got
                inc += 1
        if cmd in _WRITES and s.write(ado, data):
            inc += 2 if cmd in (APRW, FPRW, BRW) else 1
        return inc

    def _broadcast(self, cmd: int, reach: list[Esc], ado: int, buf: bytearray, d: int, n: int) -> int:
        data, acc, inc = bytes(buf[d:d + n]), bytearray(buf[d:d + n]), 0
        for s in reach:
            if cmd in (BRD, BRW):
                got = s.read(ado, n)
                if got is not None:
                    acc = bytearray(a | b for a, b in zip(acc, got))
                    inc += 1
            if cmd in (BWR, BRW) and s.write(ado, data):
                inc += 2 if cmd == BRW else 1
        if cmd in (BRD, BRW):
            buf[d:d + n] = acc
        return inc

    # -- process data ---------------------------------------------------------------------
    def _logical(self, cmd: int, laddr: int, buf: bytearray, d: int, n: int) -> int:
        missing = any(s.missed for s in self.slaves)
        plan = None if missing else self._plans.get((cmd, laddr, n))
        if plan is None:
            plan = self._plan(cmd, laddr, n)
            if not missing:
                self._plans[(cmd, laddr, n)] = plan
        writes, reads, inc, written = plan
        mv = memoryview(buf)
        for f, mem, m, ln in writes:
            mem[m:m + ln] = mv[d + f:d + f + ln]
        for f, mem, m, ln in reads:
            mv[d + f:d + f + ln] = mem[m:m + ln]
        if len(written):
            self.seen[written] = True
            self._wd_last[written] = time.monotonic()
        return inc

    def _plan(self, cmd: int, laddr: int, n: int):
        """Which bytes of a logical datagram go to / come from which slave's SM memory."""
        writes, reads, inc, written = [], [], 0, []
        for s in self.slaves[:self.reachable()]:
            if s.missed:
                continue
            got = {True: False, False: False}
            for ls, ln, ps, kind in s.fmmus():
                lo, hi = max(laddr, ls), min(laddr + n, ls + ln)
                if lo >= hi:
                    continue
                for output, bit, ok in ((True, 2, cmd in (LWR, LRW)), (False, 1, cmd in (LRD, LRW))):
                    if not (kind & bit and ok and s.sm_usable(2 if output else 3)):
                        continue
                    for start, length, mem, off, o in s.pd:
                        p0, p1 = max(ps + lo - ls, start), min(ps + hi - ls, start + length)
                        if o == output and p0 < p1:
                            (writes if output else reads).append((p0 - ps + ls - laddr, mem, off + p0 - start, p1 - p0))
                            got[output] = True
            inc += (2 if cmd == LRW else 1) * got[True] + got[False]
            if got[True]:
                written.append(s.position)
        return _merge(writes), _merge(reads), inc, np.array(written, dtype=np.int64)

    def sync(self) -> float:
        """SYNC0: every bank runs one control period (the SYNC0 cycle the master set, else
        ``period``); returns the period [s]."""
        dt = self._dc_period or self.period
        for bank in self.banks:
            bank.step(dt)
        for s in self.slaves:
            if s.missed:
                s.missed -= 1
                self._plans.clear()
        self.time += dt
        self.cycles += 1
        return dt

    def check_watchdogs(self, now: float | None = None) -> None:
        """Slaves in OP whose outputs stopped for longer than their SM watchdog drop to
        SAFE-OP with AL status code 0x001B (the drive sees its communication lost)."""
        if not self.op.any():
            return
        now = time.monotonic() if now is None else now
        for p in np.flatnonzero(self.op & (now - self._wd_last > self._wd_time)):
            self.slaves[p].fault(0x001B)

    # -- fault injection --------------------------------------------------------------------
    def lose_frames(self, n: int) -> None:
        """The next ``n`` cyclic frames are lost on the wire (no answer)."""
        self._lost += int(n)

    def miss_frames(self, name: str, n: int) -> None:
        """Slave ``name`` does not process the next ``n`` cyclic frames."""
        for s in self.slaves:
            if s.name == name:
                s.missed += int(n)
                return
        raise InvalidInput(f"no slave named {name!r}; slaves are {[s.name for s in self.slaves]}")

    def cut_link(self, after_position: int | None) -> None:
        """Slaves behind ``after_position`` become unreachable (None: the link is back)."""
        if after_position is not None and not -1 <= after_position < len(self.slaves):
            raise InvalidInput(f"after_position must be in -1..{len(self.slaves) - 1} or None, got {after_position!r}")
        self._cut_after = after_position
        self._update_topology()
        self.invalidate()


def _merge(ops: list[tuple[int, bytearray, int, int]]) -> list[tuple[int, bytearray, int, int]]:
    """Join copies that are contiguous both in the frame and in the same buffer."""
    out: list[list] = []
    for f, mem, m, ln in sorted(ops, key=lambda o: o[0]):
        if out and out[-1][1] is mem and out[-1][0] + out[-1][3] == f and out[-1][2] + out[-1][3] == m:
            out[-1][3] += ln
        else:
            out.append([f, mem, m, ln])
    return [tuple(o) for o in out]


__all__ = ["ETHERTYPE", "Esc", "EscSegment", "drive_identity", "PORT_DELAY_NS"]

"""CoE over the EtherCAT mailbox: the slave side of SDO transfers and the SDO information
service, served from a drive's :class:`~cocoa_db.fieldbus.coe.ObjectDictionary`.

A mailbox message is a 6-byte header (length of what follows, address, channel/priority,
type in the low nibble and a 3-bit counter) and, for CoE (type 3), a 2-byte CoE header whose
top 4 bits are the service: 2 SDO request, 3 SDO response, 8 SDO information. The SDO
command byte follows CiA 301: download initiate (expedited up to 4 bytes, or normal with a
size), download segment, upload initiate (expedited or normal), upload segment (toggle bit,
"last" bit, unused-byte count), abort (a 32-bit code). Objects longer than one mailbox go in
segments; SDO information answers longer than one mailbox go in fragments, which the
ESC hands out one per read of the slave-to-master mailbox.

:class:`CoeServer` turns one received message into the list of messages to send back.
"""

from __future__ import annotations

import struct

from cocoa_db.fieldbus.coe import RO, WO, ObjectDictionary
from cocoa_db.fieldbus.faults import SdoAbort

MBX_HEADER = 6
MBX_ERR, MBX_COE = 0x00, 0x03
COE_SDO_REQUEST, COE_SDO_RESPONSE, COE_SDO_INFO = 2, 3, 8
#: mailbox error detail: unsupported protocol
MBX_ERR_UNSUPPORTED = 0x0002
ABORT_COMMAND, ABORT_TOGGLE, ABORT_ACCESS, ABORT_LENGTH = 0x05040001, 0x05030000, 0x06010000, 0x06070010


def _access_bits(entry) -> int:
    """SDO information object access word: read/write in PRE-OP, SAFE-OP, OP; PDO mapping."""
    bits = {RO: 0x07, WO: 0x38}.get(entry.access, 0x3F)
    return bits | {"rx": 0x40, "tx": 0x80}.get(entry.pdo_mappable, 0)


class CoeServer:
    """The CoE service of one slave. ``capacity``: the slave-to-master mailbox size [byte]."""

    def __init__(self, od: ObjectDictionary, capacity: int):
        self.od = od
        self.capacity = capacity
        self._upload = None  # [index, sub, data, offset, toggle]
        self._download = None  # [index, sub, size, buffer, toggle]
        self._count = 0

    # -- framing ------------------------------------------------------------------------
    def _message(self, kind: int, payload: bytes) -> bytes:
        self._count = self._count % 7 + 1  # 1..7, 0 is reserved
        return struct.pack("<HHBB", len(payload), 0, 0, kind | (self._count << 4)) + payload

    def _sdo(self, command: int, index: int, sub: int, data: bytes = b"\x00\x00\x00\x00") -> bytes:
        return self._message(MBX_COE, struct.pack("<HBHB", COE_SDO_RESPONSE << 12, command, index, sub) + data)

    def _abort(self, index: int, sub: int, code: int) -> bytes:
        self._upload = self._download = None
        return self._sdo(0x80, index, sub, struct.pack("<I", code))

    def handle(self, message: bytes) -> list[bytes]:
        """Answer one master-to-slave mailbox message; returns the messages to send back."""
        length, _, _, kind = struct.unpack_from("<HHBB", message)
        body = bytes(message[MBX_HEADER:MBX_HEADER + length])
        if kind & 0x0F != MBX_COE or len(body) < 2:
            return [self._message(MBX_ERR, struct.pack("<HH", 0x0001, MBX_ERR_UNSUPPORTED))]
        service = struct.unpack_from("<H", body)[0] >> 12
        if service == COE_SDO_REQUEST and len(body) >= 6:
            return self._sdo_request(body)
        if service == COE_SDO_INFO and len(body) >= 6:
            return self._sdo_info(body)
        return [self._message(MBX_ERR, struct.pack("<HH", 0x0001, MBX_ERR_UNSUPPORTED))]

    # -- SDO ------------------------------------------------------------------------------
    def _sdo_request(self, body: bytes) -> list[bytes]:
        cmd = body[2]
        index, sub = struct.unpack_from("<HB", body, 3)
        ccs = cmd >> 5
        try:
            if ccs == 4:  # abort from the master: drop any transfer, no answer
                self._upload = self._download = None
                return []
            if ccs in (1, 2) and cmd & 0x10:  # complete access is not offered (SII CoE details)
                return [self._abort(index, sub, ABORT_ACCESS)]
            handler = {1: self._download_init, 0: self._download_segment, 2: self._upload_init, 3: self._upload_segment}.get(ccs)
            if handler is None:
                return [self._abort(index, sub, ABORT_COMMAND)]
            return [handler(cmd, index, sub, body)]
        except SdoAbort as exc:
            return [self._abort(index, sub, exc.code)]

    def _download_init(self, cmd, index, sub, body) -> bytes:
        self._upload = self._download = None
        data = body[6:]
        if cmd & 0x02:  # expedited
            n = 4 - ((cmd >> 2) & 0x03) if cmd & 0x01 else 4
            self.od.download(index, sub, data[:n])
            return self._sdo(0x60, index, sub)
        size = struct.unpack_from("<I", data)[0]
        chunk = data[4:4 + size]
        if len(chunk) >= size:
            self.od.download(index, sub, chunk[:size])
        else:
            self.od.entry(index, sub)  # unknown objects abort before any segment is sent
            self._download = [index, sub, size, bytearray(chunk), 0x00]
        return self._sdo(0x60, index, sub)

    def _download_segment(self, cmd, index, sub, body) -> bytes:
        t = self._download
        if t is None:
            return self._abort(0, 0, ABORT_COMMAND)
        index, sub, size, buf, toggle = t
        if cmd & 0x10 != toggle:
            return self._abort(index, sub, ABORT_TOGGLE)
        seg = body[3:]
        if len(body) == 10:  # a minimal segment tells how many of its 7 bytes are unused
            seg = seg[:7 - ((cmd >> 1) & 0x07)]
        buf += seg
        t[4] ^= 0x10
        if cmd & 0x01:  # last segment
            self._download = None
            if len(buf) != size:
                return self._abort(index, sub, ABORT_LENGTH)
            self.od.download(index, sub, bytes(buf))
        return self._message(MBX_COE, struct.pack("<HB", COE_SDO_RESPONSE << 12, 0x20 | toggle) + bytes(7))

    def _upload_init(self, cmd, index, sub, body) -> bytes:
        self._upload = self._download = None
        data = self.od.upload(index, sub)
        if 0 < len(data) <= 4:  # expedited, size indicated
            return self._sdo(0x43 | ((4 - len(data)) << 2), index, sub, data.ljust(4, b"\x00"))
        room = self.capacity - MBX_HEADER - 10
        if len(data) > room:
            self._upload = [index, sub, data, room, 0x00]
        return self._sdo(0x41, index, sub, struct.pack("<I", len(data)) + data[:room])

    def _upload_segment(self, cmd, index, sub, body) -> bytes:
        t = self._upload
        if t is None:
            return self._abort(index, sub, ABORT_COMMAND)
        index, sub, data, offset, toggle = t
        if cmd & 0x10 != toggle:
            return self._abort(index, sub, ABORT_TOGGLE)
        room = self.capacity - MBX_HEADER - 3
        chunk = data[offset:offset + room]
        last = offset + len(chunk) >= len(data)
        t[3], t[4] = offset + len(chunk), toggle ^ 0x10
        if last:
            self._upload = None
        unused = (7 - len(chunk)) << 1 if len(chunk) < 7 else 0
        return self._message(MBX_COE, struct.pack("<HB", COE_SDO_RESPONSE << 12, toggle | unused | int(last)) + chunk.ljust(7, b"\x00"))

    # -- SDO information ------------------------------------------------------------------
    def _info(self, opcode: int, payload: bytes, fragments_left: int = 0) -> bytes:
        more = 0x80 if fragments_left else 0
        return self._message(MBX_COE, struct.pack("<HBBH", COE_SDO_INFO << 12, opcode | more, 0, fragments_left) + payload)

    def _sdo_info(self, body: bytes) -> list[bytes]:
        opcode = body[2] & 0x7F
        data = body[6:]
        try:
            if opcode == 0x01 and len(data) >= 2:
                return self._od_list(struct.unpack_from("<H", data)[0])
            if opcode == 0x03 and len(data) >= 2:
                return [self._object_description(struct.unpack_from("<H", data)[0])]
            if opcode == 0x05 and len(data) >= 3:
                index, sub = struct.unpack_from("<HB", data)
                return [self._entry_description(index, sub)]
            return [self._info(0x07, struct.pack("<I", ABORT_COMMAND))]
        except SdoAbort as exc:
            return [self._info(0x07, struct.pack("<I", exc.code))]

    def _od_list(self, list_type: int) -> list[bytes]:
        entries = list(self.od)
        groups = {
            1: sorted({e.index for e in entries}),
            2: sorted({e.index for e in entries if e.pdo_mappable == "rx"}),
            3: sorted({e.index for e in entries if e.pdo_mappable == "tx"}),
            4: [], 5: [],
        }
        if list_type == 0:
            words = [len(groups[k]) for k in (1, 2, 3, 4, 5)]
        else:
            words = groups.get(list_type, [])
        words = [list_type] + list(words)
        per = (self.capacity - MBX_HEADER - 6) // 2
        chunks = [words[i:i + per] for i in range(0, len(words), per)] or [[list_type]]
        return [self._info(0x02, struct.pack(f"<{len(c)}H", *c), len(chunks) - 1 - k) for k, c in enumerate(chunks)]

    def _object_description(self, index: int) -> bytes:
        subs = sorted(e.subindex for e in self.od if e.index == index)
        if not subs:
            self.od.entry(index, 0)  # raises the "object does not exist" abort
        first = self.od.entry(index, subs[0])
        if subs == [0]:
            dtype, code, name = first.dtype.code, 7, first.name  # VAR
        else:
            dtype, code, name = 0x0000, 9, first.name.rsplit(" count", 1)[0]  # RECORD
        return self._info(0x04, struct.pack("<HHBB", index, dtype, max(subs), code) + name.encode("ascii", "replace")[:80])

    def _entry_description(self, index: int, sub: int) -> bytes:
        e = self.od.entry(index, sub)
        bits = len(e.encode()) * 8 if e.dtype.is_string else e.dtype.bits
        head = struct.pack("<HBBHHH", index, sub, 0, e.dtype.code, bits, _access_bits(e))
        return self._info(0x06, head + e.name.encode("ascii", "replace")[:80])


__all__ = ["CoeServer", "MBX_HEADER", "MBX_COE", "MBX_ERR", "COE_SDO_REQUEST", "COE_SDO_RESPONSE", "COE_SDO_INFO"]

"""The Slave Information Interface (SII EEPROM) image of an emulated EtherCAT slave.

Word addresses and category layouts follow ETG.1000.6 / ETG.2010; the fields SOEM reads
(``ethercatconfig.c``: ``ecx_config_init``, ``ecx_siifind``, ``ecx_siiSM``, ``ecx_siiFMMU``)
are the identity words 0x08-0x0F, the standard mailbox words 0x18-0x1C and, from word 0x40
on, the General (30), Strings (10), FMMU (40), SM (41), TxPDO (50) and RxPDO (51) categories.

:func:`sii_image` builds it from a :class:`SiiIdentity` and the slave's PDO tables, so the
PDO categories describe the same default mapping the object dictionary holds.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

from cocoa_db.fieldbus.coe import ObjectDictionary
from cocoa_db.fieldbus.pdo import PdoEntry

#: SII word addresses SOEM reads (``ECT_SII_*``)
SII_VENDOR, SII_PRODUCT, SII_REVISION, SII_SERIAL = 0x08, 0x0A, 0x0C, 0x0E
SII_RX_MAILBOX, SII_TX_MAILBOX, SII_MAILBOX_PROTOCOLS = 0x18, 0x1A, 0x1C
SII_CATEGORIES = 0x40
CAT_STRINGS, CAT_GENERAL, CAT_FMMU, CAT_SM, CAT_TXPDO, CAT_RXPDO, CAT_END = 10, 30, 40, 41, 50, 51, 0xFFFF

#: mailbox protocols (word 0x1C): CoE
MBX_COE = 0x0004
#: General category "CoE details": SDO, SDO information, PDO assign, PDO configuration
#: (no complete access: SOEM then reads the mapping one sub-index at a time)
COE_DETAILS = 0x01 | 0x02 | 0x04 | 0x08


@dataclass(frozen=True)
class SiiLayout:
    """Where the slave's sync managers sit in its process RAM (bytes)."""

    #: SM0, master-to-slave mailbox: physical start and size [byte]
    mbx_out: tuple[int, int] = (0x1000, 128)
    #: SM1, slave-to-master mailbox: physical start and size [byte]
    mbx_in: tuple[int, int] = (0x1080, 128)
    #: SM2 (outputs) physical start [byte]
    outputs: int = 0x1800
    #: SM3 (inputs) physical start [byte]
    inputs: int = 0x1C00


#: SM control bytes (ET1100 0x0804): mailbox write + PDI irq, mailbox read + PDI irq,
#: buffered write + PDI irq + watchdog, buffered read + PDI irq
SM_CONTROL = (0x26, 0x22, 0x64, 0x20)


@dataclass(frozen=True)
class SiiIdentity:
    """What a slave tells about itself in its EEPROM."""

    #: vendor id (0x000000FB: Maxon Motor)
    vendor_id: int
    #: product code
    product_code: int
    #: revision number
    revision: int
    #: serial number
    serial: int
    #: device name (string 1, the name SOEM reports)
    name: str
    #: order code / group strings
    order: str = ""
    group: str = "Drives"


def _category(kind: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\x00"
    return struct.pack("<HH", kind, len(data) // 2) + data


def _strings(strings: Sequence[str]) -> bytes:
    out = bytes([len(strings)])
    for s in strings:
        b = s.encode("ascii", "replace")[:255]
        out += bytes([len(b)]) + b
    return out


def _pdo_category(od: ObjectDictionary, pdos: dict[int, Sequence[PdoEntry]], assigned: Sequence[int], sm: int) -> bytes:
    out = b""
    for index, entries in pdos.items():
        flags = 0x0000 if index in assigned else 0x0001  # 1: optional (not assigned by default)
        out += struct.pack("<HBBBBH", index, len(entries), sm if index in assigned else 0xFF, 0, 0, flags)
        for e in entries:
            dtype = od.entry(e.index, e.subindex).dtype.code if (e.index, e.subindex) in od else 0
            out += struct.pack("<HBBBBH", e.index, e.subindex, 0, dtype, e.bits, 0)
    return out


def sii_image(ident: SiiIdentity, od: ObjectDictionary, rx: dict[int, Sequence[PdoEntry]], tx: dict[int, Sequence[PdoEntry]],
              rx_assign: Sequence[int], tx_assign: Sequence[int], layout: SiiLayout = SiiLayout()) -> bytes:
    """The EEPROM bytes (little-endian words, 2 KiB) of one slave."""
    words = bytearray(2048)
    # ESC configuration area: PDI control (SPI), configured station alias 0, checksum
    struct.pack_into("<HHHHH", words, 0, 0x0005, 0x0000, 0x0000, 0x0000, 0x0000)
    words[14] = _crc8(bytes(words[:14]))
    struct.pack_into("<IIII", words, 2 * SII_VENDOR, ident.vendor_id, ident.product_code, ident.revision, ident.serial)
    (mo, ml), (mi, mil) = layout.mbx_out, layout.mbx_in
    struct.pack_into("<HHHHH", words, 2 * SII_RX_MAILBOX, mo, ml, mi, mil, MBX_COE)
    struct.pack_into("<HH", words, 2 * 0x3E, 15, 1)  # 16 kbit EEPROM, SII version 1
    strings = [ident.name, ident.group, ident.order or ident.name]
    general = struct.pack("<BBBBBBBBBBBBhBB", 2, 0, 3, 1, 0, COE_DETAILS, 0, 0, 0, 1, 0, 0, 0, 2, 0)
    general += struct.pack("<HH", 0x0011, 0) + bytes(12)  # two MII ports
    sms = b"".join(struct.pack("<HHBBBB", start, length, ctrl, 0, 1, kind)
                   for (start, length), ctrl, kind in zip(
                       (layout.mbx_out, layout.mbx_in, (layout.outputs, 0), (layout.inputs, 0)), SM_CONTROL, (1, 2, 3, 4)))
    cats = (_category(CAT_STRINGS, _strings(strings)) + _category(CAT_GENERAL, general)
            + _category(CAT_FMMU, bytes([1, 2, 3, 0])) + _category(CAT_SM, sms)
            + _category(CAT_TXPDO, _pdo_category(od, tx, tx_assign, 3))
            + _category(CAT_RXPDO, _pdo_category(od, rx, rx_assign, 2)) + struct.pack("<H", CAT_END))
    words[2 * SII_CATEGORIES:2 * SII_CATEGORIES + len(cats)] = cats
    return bytes(words)


def _crc8(data: bytes) -> int:
    """The ESC configuration-area checksum (CRC-8, polynomial 0x07, initial 0xFF)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def sii_categories(image: bytes) -> dict[int, bytes]:
    """Parse the category list of an image: ``{category type: data}`` (first of each type)."""
    out, a = {}, 2 * SII_CATEGORIES
    while a + 4 <= len(image):
        kind, n = struct.unpack_from("<HH", image, a)
        if kind == CAT_END:
            break
        out.setdefault(kind, image[a + 4:a + 4 + 2 * n])
        a += 4 + 2 * n
    return out


__all__ = ["SiiIdentity", "SiiLayout", "sii_image", "sii_categories", "SM_CONTROL", "COE_DETAILS", "MBX_COE"]

"""CANopen-over-EtherCAT object dictionary and SDO (expedited and normal) transfers.

A slave's object dictionary maps ``(index, subindex)`` to an :class:`ODEntry` with a CoE
data type, an access right and get/set callables, so the same object can live in a plain
variable or in one element of a vectorised drive bank's array. SDO uploads and downloads
go through :meth:`ObjectDictionary.upload` / :meth:`ObjectDictionary.download` on the
little-endian bytes a mailbox would carry and fail with :class:`~cocoa_db.fieldbus.faults.SdoAbort`
and the CiA 301 abort code a real slave would send.
"""

from __future__ import annotations

import enum
import numbers
import struct
from dataclasses import dataclass, field
from typing import Callable, Iterator

from cocoa_db.fieldbus.faults import SdoAbort


class DataType(enum.Enum):
    """CoE basic data types: (CiA 301 type code, struct format, bit length)."""

    INTEGER8 = (0x0002, "b", 8)
    INTEGER16 = (0x0003, "h", 16)
    INTEGER32 = (0x0004, "i", 32)
    UNSIGNED8 = (0x0005, "B", 8)
    UNSIGNED16 = (0x0006, "H", 16)
    UNSIGNED32 = (0x0007, "I", 32)
    REAL32 = (0x0008, "f", 32)
    #: text of up to 255 bytes; its size is that of the value (``bits``/``size`` are 0)
    VISIBLE_STRING = (0x0009, "s", 0)

    @property
    def code(self) -> int:
        return self.value[0]

    @property
    def fmt(self) -> str:
        """struct format character (little-endian is applied by the caller)."""
        return self.value[1]

    @property
    def bits(self) -> int:
        return self.value[2]

    @property
    def size(self) -> int:
        return self.value[2] // 8

    @property
    def numpy(self) -> str:
        """Little-endian numpy dtype string."""
        return {"b": "i1", "h": "<i2", "i": "<i4", "B": "u1", "H": "<u2", "I": "<u4", "f": "<f4"}[self.fmt]

    @property
    def is_integer(self) -> bool:
        return self.fmt not in "fs"

    @property
    def is_string(self) -> bool:
        return self.fmt == "s"

    @property
    def bounds(self) -> tuple[int, int]:
        if not self.is_integer:
            return (-(2**128), 2**128)
        if self.fmt.isupper():
            return (0, 2**self.bits - 1)
        return (-(2 ** (self.bits - 1)), 2 ** (self.bits - 1) - 1)


RO, RW, WO = "ro", "rw", "wo"


@dataclass
class ODEntry:
    """One object dictionary entry.

    ``get()`` returns the value (int, or float for REAL32); ``set(value)`` stores it.
    ``check(value)`` returns an SDO abort code (e.g. 0x06090030) or 0 to accept.
    ``pdo_mappable`` says which direction may map it: ``"rx"``, ``"tx"`` or ``""``.
    """

    index: int
    subindex: int
    name: str
    dtype: DataType
    access: str
    get: Callable[[], int | float]
    set: Callable[[int | float], None] | None = None
    pdo_mappable: str = ""
    check: Callable[[int | float], int] | None = None

    def encode(self) -> bytes:
        if self.dtype.is_string:
            return str(self.get()).encode("ascii", "replace")
        return struct.pack("<" + self.dtype.fmt, self.get())

    def decode(self, data: bytes) -> int | float | str:
        if self.dtype.is_string:
            return bytes(data).decode("ascii", "replace")
        return struct.unpack("<" + self.dtype.fmt, data)[0]


@dataclass
class Variable:
    """A plain mutable cell for objects that live outside any array."""

    value: int | float = 0

    def get(self) -> int | float:
        return self.value

    def set(self, value: int | float) -> None:
        self.value = value


@dataclass
class ObjectDictionary:
    """The object dictionary of one slave; ``name`` is used in abort messages."""

    name: str = ""
    entries: dict[tuple[int, int], ODEntry] = field(default_factory=dict)

    def add(self, entry: ODEntry) -> ODEntry:
        self.entries[(entry.index, entry.subindex)] = entry
        return entry

    def variable(
        self,
        index: int,
        subindex: int,
        name: str,
        dtype: DataType,
        access: str = RW,
        value: int | float = 0,
        *,
        pdo_mappable: str = "",
        check: Callable[[int | float], int] | None = None,
    ) -> Variable:
        """Add an entry backed by a new :class:`Variable` and return the variable."""
        cell = Variable(value)
        self.add(ODEntry(index, subindex, name, dtype, access, cell.get, cell.set, pdo_mappable, check))
        return cell

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self.entries

    def __iter__(self) -> Iterator[ODEntry]:
        return iter(self.entries.values())

    def entry(self, index: int, subindex: int) -> ODEntry:
        """The entry, or :class:`SdoAbort` 0x06020000 / 0x06090011 as a slave would answer."""
        try:
            return self.entries[(index, subindex)]
        except KeyError:
            code = 0x06090011 if any(i == index for i, _ in self.entries) else 0x06020000
            raise SdoAbort(index, subindex, code, axis=self.name or None) from None

    # -- SDO services --------------------------------------------------------------------
    def upload(self, index: int, subindex: int) -> bytes:
        """SDO upload (read): the object's little-endian bytes."""
        e = self.entry(index, subindex)
        if e.access == WO:
            raise SdoAbort(index, subindex, 0x06010001, axis=self.name or None)
        return e.encode()

    def download(self, index: int, subindex: int, data: bytes) -> None:
        """SDO download (write) of little-endian ``data``."""
        e = self.entry(index, subindex)
        if e.access == RO or e.set is None:
            raise SdoAbort(index, subindex, 0x06010002, axis=self.name or None)
        if (len(data) > 255) if e.dtype.is_string else (len(data) != e.dtype.size):
            raise SdoAbort(index, subindex, 0x06070010, axis=self.name or None)
        value = e.decode(bytes(data))
        if e.check is not None:
            code = e.check(value)
            if code:
                raise SdoAbort(index, subindex, code, axis=self.name or None)
        e.set(value)

    def read(self, index: int, subindex: int = 0) -> int | float | str:
        """Typed convenience over :meth:`upload`."""
        e = self.entry(index, subindex)
        return e.decode(self.upload(index, subindex))

    def write(self, index: int, subindex: int, value: int | float) -> None:
        """Typed convenience over :meth:`download`; out-of-type values abort with 0x06090030."""
        e = self.entry(index, subindex)
        if e.dtype.is_string:
            self.download(index, subindex, str(value).encode("ascii", "replace"))
            return
        if e.dtype.is_integer:
            lo, hi = e.dtype.bounds
            if not isinstance(value, numbers.Integral) or not lo <= int(value) <= hi:
                raise SdoAbort(index, subindex, 0x06090030, axis=self.name or None)
        self.download(index, subindex, struct.pack("<" + e.dtype.fmt, int(value) if e.dtype.is_integer else float(value)))


__all__ = ["DataType", "ODEntry", "Variable", "ObjectDictionary", "RO", "RW", "WO"]

"""PDO mapping: which object dictionary entries travel in the cyclic process data, and
the byte layout that follows from it.

A mapping entry is the CoE u32 ``index << 16 | subindex << 8 | bit_length``. RxPDOs
(0x1600-0x17FF, master to slave) and TxPDOs (0x1A00-0x1BFF, slave to master) list entries
in sub-indices 1..n with the count in sub-index 0; the sync-manager assignment objects
0x1C12 (outputs) and 0x1C13 (inputs) list the PDOs in use. As on a real CoE slave these are
written by SDO in PRE-OP only, by first setting sub-index 0 to 0, then the entries, then the
count, which is when the mapping is checked.

:class:`Layout` turns an assignment into packed little-endian byte offsets and a numpy
structured dtype, so a bank of identically mapped slaves lying back to back in the process
image can be read and written as ``(n_slaves,)`` arrays over the very bytes of the frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from cocoa_db.fieldbus.coe import RW, DataType, ObjectDictionary, ODEntry

#: Field names used in process-image views for the objects the drives map.
OBJECT_NAMES: dict[tuple[int, int], str] = {
    (0x6040, 0): "controlword",
    (0x6041, 0): "statusword",
    (0x6060, 0): "modes_of_operation",
    (0x6061, 0): "modes_of_operation_display",
    (0x607A, 0): "target_position",
    (0x60FF, 0): "target_velocity",
    (0x6081, 0): "profile_velocity",
    (0x6083, 0): "profile_acceleration",
    (0x6084, 0): "profile_deceleration",
    (0x6064, 0): "position_actual",
    (0x606C, 0): "velocity_actual",
    (0x6077, 0): "torque_actual",
    (0x6078, 0): "current_actual",
    (0x60F4, 0): "following_error_actual",
    (0x20F4, 0): "following_error_actual_i16",
    (0x2078, 1): "digital_outputs",
    (0x2071, 1): "digital_inputs",
    (0x20C4, 1): "epos_20c4_01",
    (0x4010, 1): "motor_encoder_position",
    (0x4010, 2): "joint_sensor_position",
}


def field_name(index: int, subindex: int) -> str:
    return OBJECT_NAMES.get((index, subindex), f"x{index:04X}_{subindex:02X}")


@dataclass(frozen=True)
class PdoEntry:
    """One mapped object: ``index``, ``subindex``, ``bits`` (its bit length)."""

    index: int
    subindex: int
    bits: int

    @property
    def word(self) -> int:
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @classmethod
    def from_word(cls, word: int) -> "PdoEntry":
        return cls((word >> 16) & 0xFFFF, (word >> 8) & 0xFF, word & 0xFF)


@dataclass(frozen=True)
class LayoutField:
    """A mapped object in a PDO image: name, object, data type and byte offset."""

    name: str
    index: int
    subindex: int
    dtype: DataType
    offset: int


@dataclass(frozen=True)
class Layout:
    """Packed byte layout of one direction (outputs or inputs) of one slave."""

    fields: tuple[LayoutField, ...]
    size: int

    @property
    def numpy_dtype(self) -> np.dtype:
        return np.dtype(
            {
                "names": [f.name for f in self.fields],
                "formats": [f.dtype.numpy for f in self.fields],
                "offsets": [f.offset for f in self.fields],
                "itemsize": self.size,
            }
        )

    @property
    def signature(self) -> tuple:
        return tuple((f.index, f.subindex, f.offset) for f in self.fields)

    def has(self, name: str) -> bool:
        return any(f.name == name for f in self.fields)


#: Largest process-data image per direction the simulated ESC's sync manager accepts (bytes).
MAX_PDO_BYTES = 64


class PdoTables:
    """The PDO mapping and assignment objects of one slave, installed into its dictionary.

    ``rx`` / ``tx`` map PDO index to its entry list; ``rx_assign`` / ``tx_assign`` list the
    PDOs assigned to sync managers 2 and 3. ``writable()`` says whether the slave's state
    allows changes (PRE-OP only); otherwise SDO writes abort with 0x08000022.
    """

    def __init__(
        self,
        od: ObjectDictionary,
        rx: dict[int, Sequence[PdoEntry]],
        tx: dict[int, Sequence[PdoEntry]],
        rx_assign: Sequence[int],
        tx_assign: Sequence[int],
        writable: Callable[[], bool],
    ):
        self.od = od
        self.rx = {k: list(v) for k, v in rx.items()}
        self.tx = {k: list(v) for k, v in tx.items()}
        self.assign = {0x1C12: list(rx_assign), 0x1C13: list(tx_assign)}
        self._writable = writable
        self._staged: dict[int, list[PdoEntry]] = {}  # entries written while sub 0 was 0
        self._staged_assign: dict[int, list[int]] = {}
        for pdo in list(self.rx) + list(self.tx):
            self._install_pdo(pdo)
        for sm in (0x1C12, 0x1C13):
            self._install_assign(sm)

    # -- OD plumbing -----------------------------------------------------------------------
    def _table(self, pdo: int) -> list[PdoEntry]:
        return self.rx[pdo] if pdo in self.rx else self.tx[pdo]

    def _direction(self, pdo: int) -> str:
        return "rx" if pdo in self.rx else "tx"

    def _install_pdo(self, pdo: int) -> None:
        od = self.od

        def get_count(pdo=pdo) -> int:
            return len(self._table(pdo))

        def check_count(value, pdo=pdo) -> int:
            if not self._writable():
                return 0x08000022
            if value > 8:
                return 0x06090030
            staged = self._staged.get(pdo, [])
            if value > len(staged):
                return 0x06090030
            entries = staged[:value]
            size = 0
            for e in entries:
                if (e.index, e.subindex) not in od:
                    return 0x06040041
                target = od.entry(e.index, e.subindex)
                if target.pdo_mappable != self._direction(pdo) or target.dtype.bits != e.bits:
                    return 0x06040041
                size += e.bits // 8
            if size > MAX_PDO_BYTES:
                return 0x06040042
            return 0

        def set_count(value, pdo=pdo) -> None:
            if value == 0:  # start of a re-mapping: entries are staged from the current ones
                self._staged[pdo] = list(self._table(pdo))
            entries = self._staged.get(pdo, [])[:value]
            self._table(pdo)[:] = entries

        od.add(ODEntry(pdo, 0, f"PDO 0x{pdo:04X} count", DataType.UNSIGNED8, RW, get_count, set_count, check=check_count))
        for sub in range(1, 9):

            def get_entry(pdo=pdo, sub=sub) -> int:
                table = self._table(pdo)
                return table[sub - 1].word if sub <= len(table) else 0

            def check_entry(value, pdo=pdo) -> int:
                if not self._writable():
                    return 0x08000022
                if len(self._table(pdo)) != 0:
                    return 0x06090030  # sub-index 0 must be 0 while entries change
                return 0

            def set_entry(value, pdo=pdo, sub=sub) -> None:
                staged = self._staged.setdefault(pdo, [])
                while len(staged) < sub:
                    staged.append(PdoEntry(0, 0, 0))
                staged[sub - 1] = PdoEntry.from_word(int(value))

            od.add(ODEntry(pdo, sub, f"PDO 0x{pdo:04X} entry {sub}", DataType.UNSIGNED32, RW, get_entry, set_entry, check=check_entry))

    def _install_assign(self, sm: int) -> None:
        od = self.od
        direction = "rx" if sm == 0x1C12 else "tx"
        pool = self.rx if direction == "rx" else self.tx

        def get_count(sm=sm) -> int:
            return len(self.assign[sm])

        def check_count(value, sm=sm) -> int:
            if not self._writable():
                return 0x08000022
            staged = self._staged_assign.get(sm, [])
            if value > len(staged) or any(p not in pool for p in staged[:value]):
                return 0x06090030
            return 0

        def set_count(value, sm=sm) -> None:
            if value == 0:
                self._staged_assign[sm] = list(self.assign[sm])
            self.assign[sm] = list(self._staged_assign.get(sm, [])[:value])

        od.add(ODEntry(sm, 0, f"SM assign 0x{sm:04X} count", DataType.UNSIGNED8, RW, get_count, set_count, check=check_count))
        for sub in range(1, 5):

            def get_entry(sm=sm, sub=sub) -> int:
                return self.assign[sm][sub - 1] if sub <= len(self.assign[sm]) else 0

            def check_entry(value, sm=sm) -> int:
                if not self._writable():
                    return 0x08000022
                return 0x06090030 if len(self.assign[sm]) != 0 else 0

            def set_entry(value, sm=sm, sub=sub) -> None:
                staged = self._staged_assign.setdefault(sm, [])
                while len(staged) < sub:
                    staged.append(0)
                staged[sub - 1] = int(value)

            od.add(ODEntry(sm, sub, f"SM assign 0x{sm:04X} PDO {sub}", DataType.UNSIGNED16, RW, get_entry, set_entry, check=check_entry))

    # -- layouts ---------------------------------------------------------------------------
    def layout(self, direction: str) -> Layout:
        """The packed layout of ``"rx"`` (outputs, SM2) or ``"tx"`` (inputs, SM3)."""
        return layout_from_entries(self.od, self.entries(direction))

    def entries(self, direction: str) -> list[PdoEntry]:
        sm = 0x1C12 if direction == "rx" else 0x1C13
        pool = self.rx if direction == "rx" else self.tx
        return [e for pdo in self.assign[sm] for e in pool[pdo]]


def layout_from_entries(od: ObjectDictionary, entries: Iterable[PdoEntry]) -> Layout:
    """Packed layout of ``entries`` (byte aligned; padding entries, index 0, take space)."""
    fields, offset, seen = [], 0, set()
    for e in entries:
        if e.index == 0:  # a gap (padding) entry
            offset += e.bits // 8
            continue
        dtype = od.entry(e.index, e.subindex).dtype
        name = field_name(e.index, e.subindex)
        if name in seen:
            name = f"{name}_{offset}"
        seen.add(name)
        fields.append(LayoutField(name, e.index, e.subindex, dtype, offset))
        offset += dtype.size
    return Layout(tuple(fields), offset)


def entries_of(objects: Iterable[tuple[int, int, DataType]]) -> list[PdoEntry]:
    return [PdoEntry(i, s, t.bits) for i, s, t in objects]


U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32

#: EPOS3 PPM RxPDO 0x1604: controlword, target position, target velocity, profile
#: acceleration and deceleration, profile velocity, modes of operation, digital outputs.
EPOS3_RXPDO_1604 = entries_of(
    [(0x6040, 0, U16), (0x607A, 0, I32), (0x60FF, 0, I32), (0x6083, 0, U32), (0x6084, 0, U32),
     (0x6081, 0, U32), (0x6060, 0, I8), (0x2078, 1, U16)]
)
#: EPOS3 PPM TxPDO 0x1A04: statusword, position actual, velocity actual, current actual,
#: following error actual (i16), modes of operation display, digital inputs, 0x20C4:01.
EPOS3_TXPDO_1A04 = entries_of(
    [(0x6041, 0, U16), (0x6064, 0, I32), (0x606C, 0, I32), (0x6078, 0, I16), (0x20F4, 0, I16),
     (0x6061, 0, I8), (0x2071, 1, U16), (0x20C4, 1, U16)]
)
#: TxPDO 0x1A05 of the simulated drive: the raw motor-encoder and joint-sensor counts
#: (objects 0x4010:01/02), so the master can log both sides of a cable joint.
SIM_TXPDO_1A05 = entries_of([(0x4010, 1, I32), (0x4010, 2, I32)])

__all__ = [
    "OBJECT_NAMES",
    "field_name",
    "PdoEntry",
    "LayoutField",
    "Layout",
    "PdoTables",
    "layout_from_entries",
    "MAX_PDO_BYTES",
    "EPOS3_RXPDO_1604",
    "EPOS3_TXPDO_1A04",
    "SIM_TXPDO_1A05",
]


def read_layout(sdo_read, dtype_of, position: int, sm: int) -> Layout:
    """The process-data layout a slave's sync manager ``sm`` (0x1C12 RxPDO, 0x1C13 TxPDO) carries,
    read over SDO the way a master does: the assigned PDOs, then each PDO's entries.

    ``sdo_read(position, index, subindex) -> int``; ``dtype_of(index, subindex, size_bytes) ->
    DataType`` (from the slave's SDO information, or its dictionary). Padding entries (index 0)
    take bytes but no field."""
    fields, offset = [], 0
    for sub in range(1, int(sdo_read(position, sm, 0)) + 1):
        pdo = int(sdo_read(position, sm, sub))
        for esub in range(1, int(sdo_read(position, pdo, 0)) + 1):
            e = PdoEntry.from_word(int(sdo_read(position, pdo, esub)))
            if e.index:
                dtype = dtype_of(e.index, e.subindex, e.bits // 8)
                fields.append(LayoutField(field_name(e.index, e.subindex), e.index, e.subindex, dtype, offset))
            offset += e.bits // 8
    return Layout(tuple(fields), offset)


"""Typed fieldbus faults, all subclasses of :class:`cocoa_db.errors.FieldbusFault`.

Every fault carries ``axis`` (the joint or slave name it concerns, or ``None`` for the
whole bus) and ``cause`` (a short machine-readable tag such as ``"following_error"``,
``"working_counter"``, ``"watchdog"``, ``"sdo_abort"``, ``"checksum"``), so a caller can
react without parsing the message.
"""

from __future__ import annotations

from cocoa_db.errors import FieldbusFault


class BusFault(FieldbusFault):
    """A bus or drive fault on one axis (``axis``) or on the whole bus (``axis is None``).

    ``cause`` is a short tag; ``message`` the human-readable text.
    """

    def __init__(self, message: str, *, axis: str | None = None, cause: str = "unspecified"):
        super().__init__(message)
        self.axis = axis
        self.cause = cause


class SdoAbort(BusFault):
    """An SDO transfer was aborted by the slave with a CoE abort code (``code``)."""

    #: CoE SDO abort codes used by the simulated drives (CiA 301).
    CODES = {
        0x05030000: "toggle bit not changed",
        0x05040001: "client/server command specifier not valid",
        0x06010000: "unsupported access to an object",
        0x06010001: "attempt to read a write-only object",
        0x06010002: "attempt to write a read-only object",
        0x06020000: "object does not exist in the object dictionary",
        0x06040041: "object cannot be mapped to the PDO",
        0x06040042: "number and length of mapped objects exceed the PDO length",
        0x06070010: "data type does not match, length of service parameter does not match",
        0x06070012: "data type does not match, length of service parameter too high",
        0x06090011: "sub-index does not exist",
        0x06090030: "value range of parameter exceeded",
        0x08000022: "data cannot be transferred because of the present device state",
    }

    def __init__(self, index: int, subindex: int, code: int, *, axis: str | None = None):
        text = self.CODES.get(code, "unknown abort code")
        super().__init__(
            f"SDO abort 0x{code:08X} ({text}) on object 0x{index:04X}:{subindex:02X}"
            + (f" of {axis}" if axis else ""),
            axis=axis,
            cause="sdo_abort",
        )
        self.index = index
        self.subindex = subindex
        self.code = code


class StateTransitionRefused(BusFault):
    """An EtherCAT slave refused a requested AL state change (``al_status_code``)."""

    def __init__(self, message: str, *, axis: str | None, al_status_code: int):
        super().__init__(message, axis=axis, cause="al_state")
        self.al_status_code = al_status_code


class DriveFault(BusFault):
    """A CiA 402 drive entered FAULT (``error_code`` is object 0x603F)."""

    def __init__(self, message: str, *, axis: str | None, cause: str, error_code: int = 0):
        super().__init__(message, axis=axis, cause=cause)
        self.error_code = error_code


class ServoFault(BusFault):
    """A Dynamixel transaction failed or a servo reported error bits (``error_bits``)."""

    def __init__(self, message: str, *, axis: str | None, cause: str, error_bits: int = 0, comm_result: int = 0):
        super().__init__(message, axis=axis, cause=cause)
        self.error_bits = error_bits
        self.comm_result = comm_result


__all__ = ["BusFault", "SdoAbort", "StateTransitionRefused", "DriveFault", "ServoFault"]

"""Simulated fieldbuses, built so the same controller code would drive real ones.

- :mod:`~cocoa_db.fieldbus.ethercat`: an EtherCAT segment (ESC state machine, mailbox,
  FMMU/sync managers, working counter, watchdog) and a SOEM-like master.
- :mod:`~cocoa_db.fieldbus.coe` and :mod:`~cocoa_db.fieldbus.pdo`: CoE object dictionaries,
  SDO transfers, PDO mapping and the process-image layout.
- :mod:`~cocoa_db.fieldbus.cia402`: EPOS3-like CiA 402 drives (state machine, PPM, CSP,
  position loop in single or dual loop), vectorised over a bank of drives.
- :mod:`~cocoa_db.fieldbus.dynamixel`: Dynamixel Protocol 1.0 servos (AX-18A control table)
  on a pseudo-terminal or in-process port, and the ``dynamixel-sdk`` client side.
- :mod:`~cocoa_db.fieldbus.faults`: the typed faults (all :class:`cocoa_db.errors.FieldbusFault`).
- On a wire: :mod:`~cocoa_db.fieldbus.esc` (ESCs answering real EtherCAT frames: registers,
  :mod:`~cocoa_db.fieldbus.sii` images, the CoE :mod:`~cocoa_db.fieldbus.mailbox`, FMMUs, AL,
  DC, watchdog), :mod:`~cocoa_db.fieldbus.wire` (the AF_PACKET loop, fault commands, private
  network namespaces) and :mod:`~cocoa_db.fieldbus.soem` (SOEM through pysoem as the master).

Nothing here knows about planning; :mod:`cocoa_db.control.controller` puts it together.
"""

from cocoa_db.fieldbus.cia402 import Cw, DriveAxis, DriveBank, Mode, State, Sw, state_of_statusword, trapezoid_step
from cocoa_db.fieldbus.coe import DataType, ObjectDictionary
from cocoa_db.fieldbus.dynamixel import DynamixelBus, LoopbackPort, PtyServoBus, ServoChain, ServoMechanics
from cocoa_db.fieldbus.esc import EscSegment
from cocoa_db.fieldbus.ethercat import AlState, CycleResult, Master, Segment
from cocoa_db.fieldbus.faults import BusFault, DriveFault, SdoAbort, ServoFault, StateTransitionRefused
from cocoa_db.fieldbus.pdo import Layout, PdoEntry

__all__ = [
    "AlState", "BusFault", "EscSegment", "Cw", "CycleResult", "DataType", "DriveAxis", "DriveBank", "DriveFault", "DynamixelBus",
    "Layout", "LoopbackPort", "Master", "Mode", "ObjectDictionary", "PdoEntry", "PtyServoBus", "SdoAbort", "Segment",
    "ServoChain", "ServoFault", "ServoMechanics", "State", "StateTransitionRefused", "Sw", "state_of_statusword",
    "trapezoid_step",
]

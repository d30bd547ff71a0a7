"""CoE object dictionary, SDO aborts and PDO (re)mapping."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from cocoa_db.control.joint_plant import JointPlant, default_plant_config
from cocoa_db.fieldbus.cia402 import DriveAxis, DriveBank
from cocoa_db.fieldbus.coe import DataType, ObjectDictionary
from cocoa_db.fieldbus.ethercat import AlState, Master, Segment
from cocoa_db.fieldbus.faults import SdoAbort
from cocoa_db.fieldbus.pdo import PdoEntry


def make_bank(n=2):
    cfgs = [default_plant_config("bowden")] * n
    plant = JointPlant(cfgs)
    axes = [DriveAxis(f"j{i}", c.gear_ratio, c.encoder_cpr, c.joint_sensor_resolution, c.torque_constant, c.rated_torque)
            for i, c in enumerate(cfgs)]
    return DriveBank(axes, plant)


def test_variable_typed_read_write_and_aborts():
    od = ObjectDictionary("x")
    od.variable(0x2000, 0, "u16", DataType.UNSIGNED16, value=5)
    od.variable(0x2001, 0, "ro", DataType.INTEGER32, access="ro", value=-7)
    od.variable(0x2002, 1, "f", DataType.REAL32, value=1.5)
    assert od.read(0x2000) == 5
    od.write(0x2000, 0, 65535)
    assert od.upload(0x2000, 0) == b"\xff\xff"
    assert od.read(0x2001) == -7
    assert od.read(0x2002, 1) == 1.5
    cases = [
        (lambda: od.read(0x3000), 0x06020000),  # no such object
        (lambda: od.read(0x2002, 2), 0x06090011),  # no such sub-index
        (lambda: od.write(0x2001, 0, 1), 0x06010002),  # read-only
        (lambda: od.write(0x2000, 0, 65536), 0x06090030),  # out of the type's range
        (lambda: od.download(0x2000, 0, b"\x01"), 0x06070010),  # wrong length
    ]
    for call, code in cases:
        with pytest.raises(SdoAbort) as exc:
            call()
        assert exc.value.code == code
        assert exc.value.cause == "sdo_abort"


def test_drive_od_identity_and_checks():
    bank = make_bank(1)
    od = bank.ods[0]
    assert od.read(0x1018, 1) == 0xFB and od.read(0x1018, 2) == 0x64400000
    assert od.read(0x6502) & 0x81 == 0x81  # PP and CSP supported
    with pytest.raises(SdoAbort) as exc:
        od.write(0x6086, 0, 3)  # only the linear (trapezoidal) profile
    assert exc.value.code == 0x06090030
    od.write(0x4000, 1, 2)  # dual loop allowed: the axis has a joint sensor
    assert bank.structure[0] == 2
    with pytest.raises(SdoAbort):
        od.write(0x4000, 1, 3)


def test_default_mapping_layout_is_epos3_ppm():
    bank = make_bank(1)
    rx = bank.pdo[0].layout("rx")
    tx = bank.pdo[0].layout("tx")
    assert [(f.index, f.offset) for f in rx.fields] == [
        (0x6040, 0), (0x607A, 2), (0x60FF, 6), (0x6083, 10), (0x6084, 14), (0x6081, 18), (0x6060, 22), (0x2078, 23)]
    assert rx.size == 25
    assert [f.index for f in tx.fields][:8] == [0x6041, 0x6064, 0x606C, 0x6078, 0x20F4, 0x6061, 0x2071, 0x20C4]
    assert tx.size == 19 + 8


def test_remap_in_preop_changes_the_process_image():
    bank = make_bank(2)
    seg = Segment([bank])
    m = Master(seg)
    m.scan()
    # RxPDO 0x1604 reduced to controlword + target position, by SDO, the CoE way
    for p in range(2):
        m.sdo_write(p, 0x1604, 0, 0)
        m.sdo_write(p, 0x1604, 1, PdoEntry(0x6040, 0, 16).word)
        m.sdo_write(p, 0x1604, 2, PdoEntry(0x607A, 0, 32).word)
        m.sdo_write(p, 0x1604, 0, 2)
    size = m.config_map()
    assert m.rx_layouts[0].size == 6
    assert size == 2 * 6 + 2 * 27
    m.go_operational()
    rx, tx = m.views([0, 1])
    rx["target_position"] = [123456, -654321]
    m.cycle()
    # the bytes of the frame are what the layout says
    assert struct.unpack_from("<Hi", m.iomap, 6) == (0, -654321)
    assert m.sdo_read(1, 0x607A) == -654321
    assert int(bank.a["target_position"][0]) == 123456


def test_remap_refused_outside_preop_and_bad_entries():
    bank = make_bank(1)
    seg = Segment([bank])
    m = Master(seg)
    m.scan()
    with pytest.raises(SdoAbort) as exc:  # 0x6041 is an input: not mappable to an RxPDO
        m.sdo_write(0, 0x1604, 0, 0)
        m.sdo_write(0, 0x1604, 1, PdoEntry(0x6041, 0, 16).word)
        m.sdo_write(0, 0x1604, 0, 1)
    assert exc.value.code == 0x06040041
    m.sdo_write(0, 0x1604, 1, PdoEntry(0x6040, 0, 16).word)
    m.sdo_write(0, 0x1604, 0, 1)
    m.config_map()
    assert seg.slaves[0].al_state == AlState.SAFE_OP
    with pytest.raises(SdoAbort) as exc:
        m.sdo_write(0, 0x1604, 0, 0)
    assert exc.value.code == 0x08000022


def test_process_image_views_are_the_frame_bytes():
    bank = make_bank(3)
    m = Master(Segment([bank]))
    m.scan()
    m.config_map()
    rx, tx = m.views(range(3))
    rx["controlword"] = [0x06, 0x07, 0x0F]
    rx["modes_of_operation"] = 8
    for p in range(3):
        off = m.out_offsets[p]
        assert struct.unpack_from("<H", m.iomap, off)[0] == [0x06, 0x07, 0x0F][p]
        assert struct.unpack_from("<b", m.iomap, off + 22)[0] == 8
    m.go_operational()
    m.cycle()
    m.cycle()
    sw = [struct.unpack_from("<H", m.iomap, m.in_offsets[p])[0] for p in range(3)]
    assert np.array_equal(sw, tx["statusword"])
    # shutdown takes switch-on-disabled to ready-to-switch-on; switch on / enable operation
    # are not transitions out of switch-on-disabled, so those drives stay there
    assert sw[0] & 0x6F == 0x21
    assert sw[1] & 0x4F == 0x40 and sw[2] & 0x4F == 0x40

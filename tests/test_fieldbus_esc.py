"""The emulated ESCs frame by frame, without a network: datagrams, working counters,
read-only registers, the SII, the CoE mailbox (expedited, segmented, aborts) and process data."""

from __future__ import annotations

import struct

import pytest

from cocoa_db.control.actuators import actuators_of, load_actuators
from cocoa_db.control.joint_plant import JointPlant, JointPlantConfig
from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.cia402 import DriveAxis, DriveBank
from cocoa_db.fieldbus.esc import APRD, APWR, BRD, BWR, FPRD, FPWR, LRW, EscSegment
from cocoa_db.fieldbus.ethercat import AlState
from cocoa_db.fieldbus.sii import CAT_GENERAL, CAT_SM, CAT_STRINGS, sii_categories


def _segment(n=2):
    cfgs = [JointPlantConfig() for _ in range(n)]
    bank = DriveBank([DriveAxis(f"j{i}", c.gear_ratio, c.encoder_cpr, c.joint_sensor_resolution, c.torque_constant,
                                c.rated_torque) for i, c in enumerate(cfgs)], JointPlant(cfgs))
    return EscSegment([bank]), bank


def _frame(*datagrams):
    body = b""
    for k, (cmd, adp, ado, data) in enumerate(datagrams):
        more = 0x8000 if k < len(datagrams) - 1 else 0
        body += struct.pack("<BBHHHH", cmd, k, adp, ado, len(data) | more, 0) + data + b"\x00\x00"
    return bytes(6 * [0xFF]) + bytes([1] * 6) + b"\x88\xa4" + struct.pack("<H", len(body) | 0x1000) + body


def _answers(reply, datagrams):
    out, off = [], 16
    for _, _, _, data in datagrams:
        out.append((bytes(reply[off + 10:off + 10 + len(data)]), struct.unpack_from("<H", reply, off + 10 + len(data))[0]))
        off += 12 + len(data)
    return out


def _send(seg, *datagrams):
    reply, _ = seg.process(_frame(*datagrams))
    return _answers(reply, datagrams)


def _bring_up(seg):
    for p in range(len(seg.slaves)):
        _send(seg, (APWR, (-p) & 0xFFFF, 0x0010, struct.pack("<H", 0x1001 + p)))
    for p in range(len(seg.slaves)):  # SM0 and SM1 as the SII says, then PRE-OP
        _send(seg, (FPWR, 0x1001 + p, 0x0800, struct.pack("<HHBBBBHHBBBB", 0x1000, 128, 0x26, 0, 1, 0, 0x1080, 128, 0x22, 0, 1, 0)))
        _send(seg, (FPWR, 0x1001 + p, 0x0120, struct.pack("<H", 0x12)))


def _sdo(seg, station, payload):
    """One CoE message through SM0 -> SM1; returns the answer's CoE body."""
    msg = struct.pack("<HHBB", len(payload), 0, 0, 0x13) + payload
    assert _send(seg, (FPWR, station, 0x1000, msg.ljust(128, b"\x00")))[0][1] == 1
    assert _send(seg, (FPRD, station, 0x080D, b"\x00"))[0][0][0] & 0x08  # mailbox full
    data, wkc = _send(seg, (FPRD, station, 0x1080, bytes(128)))[0]
    assert wkc == 1
    return data[6:6 + struct.unpack_from("<H", data)[0]]


def test_broadcast_counts_and_auto_increment_addresses():
    seg, _ = _segment(3)
    (_, wkc), = _send(seg, (BRD, 0, 0x0000, b"\x00\x00"))
    assert wkc == 3
    _bring_up(seg)
    got = _send(seg, *[(APRD, (-p) & 0xFFFF, 0x0010, b"\x00\x00") for p in range(3)])
    assert [struct.unpack("<H", d)[0] for d, _ in got] == [0x1001, 0x1002, 0x1003] and all(w == 1 for _, w in got)
    assert all(s.al_state == AlState.PRE_OP for s in seg.slaves)
    # read-only: the type register and the AL status do not change on a write
    _send(seg, (BWR, 0, 0x0000, b"\x55"), (BWR, 0, 0x0130, b"\x08\x00"))
    assert _send(seg, (FPRD, 0x1002, 0x0000, b"\x00"), (FPRD, 0x1002, 0x0130, b"\x00\x00"))[0][0] == b"\x11"
    assert _send(seg, (FPRD, 0x1002, 0x0130, b"\x00\x00"))[0][0] == b"\x02\x00"
    seg.cut_link(0)  # behind slave 0 nothing answers
    assert _send(seg, (BRD, 0, 0x0000, b"\x00\x00"))[0][1] == 1


def test_sii_through_the_eeprom_registers():
    seg, _ = _segment(1)
    _bring_up(seg)
    words = {}
    for word in (0x08, 0x0A, 0x0C, 0x0E):
        _send(seg, (FPWR, 0x1001, 0x0502, struct.pack("<HI", 0x0100, word)))
        words[word] = struct.unpack("<I", _send(seg, (FPRD, 0x1001, 0x0508, bytes(4)))[0][0])[0]
    assert words[0x08] == 0x000000FB and words[0x0A] == 0x64400000 and words[0x0E] == 0x1000
    cats = sii_categories(bytes(seg.slaves[0].sii))
    assert {CAT_STRINGS, CAT_GENERAL, CAT_SM, 50, 51} <= set(cats)
    assert cats[CAT_STRINGS][2:2 + cats[CAT_STRINGS][1]] == b"EPOS3 70/10 EtherCAT"


def test_coe_expedited_segmented_and_aborts():
    seg, bank = _segment(1)
    _bring_up(seg)
    up = lambda index, sub: struct.pack("<HBHB", 0x2000, 0x40, index, sub) + bytes(4)  # noqa: E731
    ans = _sdo(seg, 0x1001, up(0x1018, 1))
    assert ans[2] & 0x02 and struct.unpack_from("<I", ans, 6)[0] == 0xFB  # expedited
    text = bank.ods[0].read(0x4011, 0).encode()
    ans = _sdo(seg, 0x1001, up(0x4011, 0))  # longer than the mailbox: normal, then segments
    assert ans[2] == 0x41 and struct.unpack_from("<I", ans, 6)[0] == len(text)
    got, toggle = bytearray(ans[10:]), 0
    while len(got) < len(text):
        seg_ans = _sdo(seg, 0x1001, struct.pack("<HB", 0x2000, 0x60 | toggle) + bytes(7))
        assert seg_ans[2] & 0x10 == toggle
        got += seg_ans[3:]
        toggle ^= 0x10
    assert bytes(got[:len(text)]) == text and seg_ans[2] & 0x01
    ans = _sdo(seg, 0x1001, up(0x7777, 0))
    assert ans[2] == 0x80 and struct.unpack_from("<I", ans, 6)[0] == 0x06020000
    ans = _sdo(seg, 0x1001, struct.pack("<HBHBI", 0x2000, 0x2B, 0x6041, 0, 5))  # write a read-only object
    assert ans[2] == 0x80 and struct.unpack_from("<I", ans, 6)[0] == 0x06010002
    label = b"left elbow, CoCoA" * 8  # segmented download
    ans = _sdo(seg, 0x1001, struct.pack("<HBHBI", 0x2000, 0x21, 0x4012, 0, len(label)) + label[:100])
    assert ans[2] == 0x60
    ans = _sdo(seg, 0x1001, struct.pack("<HB", 0x2000, 0x00 | 0x01) + label[100:])
    assert ans[2] == 0x20 and bank.ods[0].read(0x4012, 0) == label.decode()


def test_safe_op_is_refused_without_process_data_and_lrw_counts_three():
    seg, bank = _segment(2)
    _bring_up(seg)
    _send(seg, (FPWR, 0x1001, 0x0120, b"\x04\x00"))

    st = _send(seg, (FPRD, 0x1001, 0x0130, bytes(6)))[0][0]
    assert struct.unpack_from("<H", st)[0] == 0x12 and struct.unpack_from("<H", st, 4)[0] == 0x001D
    out_n, in_n = bank.pdo[0].layout("rx").size, bank.pdo[0].layout("tx").size
    for p in range(2):
        station = 0x1001 + p
        _send(seg, (FPWR, station, 0x0810, struct.pack("<HHBBBB", 0x1800, out_n, 0x64, 0, 1, 0)),
              (FPWR, station, 0x0818, struct.pack("<HHBBBB", 0x1C00, in_n, 0x20, 0, 1, 0)))
        _send(seg, (FPWR, station, 0x0600, struct.pack("<IHBBHBBB3x", p * out_n, out_n, 0, 7, 0x1800, 0, 2, 1)),
              (FPWR, station, 0x0610, struct.pack("<IHBBHBBB3x", 2 * out_n + p * in_n, in_n, 0, 7, 0x1C00, 0, 1, 1)))
        _send(seg, (FPWR, station, 0x0120, b"\x14\x00"))  # SAFE-OP, acknowledging the error
    assert [s.al_state for s in seg.slaves] == [AlState.SAFE_OP] * 2
    image = bytes(2 * (out_n + in_n))
    (data, wkc), = _send(seg, (LRW, 0, 0, image))
    assert wkc == 6
    seg.sync()
    (data, _), = _send(seg, (LRW, 0, 0, image))
    statusword = struct.unpack_from("<H", data, 2 * out_n)[0]
    assert statusword & 0x4F == 0x40  # switch on disabled, published through SM3 and FMMU1
    _send(seg, (BWR, 0, 0x0120, b"\x08\x00"))
    assert all(s.al_state == AlState.OP for s in seg.slaves)


def test_the_actuator_file(robot, tmp_path):
    acts = actuators_of(robot)
    assert acts.source.endswith("cocoa.actuators.yaml")
    assert len(acts.on("ethercat")) == 19 and [a.bus_id for a in acts.on("dynamixel")] == [1, 2, 3, 4, 5, 6]
    assert all(acts.kind(n) == robot.joint_kind(n) for n in robot.active_joint_names)
    bad = tmp_path / "x.actuators.yaml"
    bad.write_text("joints:\n  a: {bus: canopen}\n")
    with pytest.raises(InvalidInput, match="bus must be one of"):
        load_actuators(bad)
    bad.write_text("joints:\n  a: {bus: ethercat, plant: servo}\n")
    with pytest.raises(InvalidInput, match="plant must be one of"):
        load_actuators(bad)
    with pytest.raises(InvalidInput, match="missing"):
        load_actuators(acts.source, list(robot.active_joint_names) + ["extra_joint"])

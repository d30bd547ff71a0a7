"""The simulated AX-18A servos driven by the real dynamixel-sdk over a pseudo-terminal."""

from __future__ import annotations

import math

import numpy as np
import pytest

sdk = pytest.importorskip("dynamixel_sdk")

from cocoa_db import accel as _accel  # noqa: E402
from cocoa_db.fieldbus.dynamixel import (  # noqa: E402
    ADDR,
    ERR_ANGLE,
    ERR_CHECKSUM,
    ERR_INSTRUCTION,
    ERR_RANGE,
    RAD_PER_UNIT,
    DynamixelBus,
    LoopbackPort,
    PtyServoBus,
    ServoChain,
    checksum,
    compliance_duty,
    instruction_packet,
    slope_level,
)
from cocoa_db.fieldbus.faults import ServoFault  # noqa: E402


@pytest.fixture
def pty_bus():
    chain = ServoChain([1, 2, 3])
    bus = PtyServoBus(chain)
    port = bus.port_handler()  # dynamixel_sdk.PortHandler on the pty path, reply timeout + margin
    assert isinstance(port, sdk.PortHandler)
    assert port.openPort() and port.setBaudRate(1_000_000)
    ph = sdk.PacketHandler(1.0)
    yield chain, bus, port, ph
    port.closePort()
    bus.close()


def test_packet_format():
    pkt = instruction_packet(1, 0x03, [30, 0x00, 0x02])
    assert pkt == bytes([0xFF, 0xFF, 1, 5, 3, 30, 0, 2, (~(1 + 5 + 3 + 30 + 0 + 2)) & 0xFF])
    assert checksum(pkt[2:-1]) == pkt[-1]


def test_ping_read_back_what_was_written(pty_bus):
    chain, bus, port, ph = pty_bus
    model, result, error = ph.ping(port, 2)  # PING, then READ of address 0 (model number)
    assert (model, result, error) == (18, sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, ADDR["goal_position"], 700) == (sdk.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, ADDR["goal_position"]) == (700, sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, ADDR["cw_compliance_slope"], 64) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 3, ADDR["cw_compliance_slope"]) == (64, sdk.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, ADDR["goal_position"])[0] == 512  # the others untouched
    model, result, _ = ph.ping(port, 9)  # nobody there: no status packet
    assert result == sdk.COMM_RX_TIMEOUT


def test_sync_write_moves_several_servos(pty_bus):
    chain, bus, port, ph = pty_bus
    for sid in (1, 2, 3):
        assert ph.write1ByteTxRx(port, sid, ADDR["torque_enable"], 1) == (sdk.COMM_SUCCESS, 0)
    goals = {1: 600, 2: 400, 3: 800}
    group = sdk.GroupSyncWrite(port, ph, ADDR["goal_position"], 2)
    for sid, g in goals.items():
        assert group.addParam(sid, [g & 0xFF, g >> 8])
    assert group.txPacket() == sdk.COMM_SUCCESS  # broadcast: no status packet comes back
    bus.settle()
    for _ in range(3000):  # 3 s of servo time
        chain.step(1e-3)
    for sid, g in goals.items():
        pos, result, error = ph.read2ByteTxRx(port, sid, ADDR["present_position"])
        assert result == sdk.COMM_SUCCESS and error == 0
        assert abs(pos - g) <= 2, (sid, pos, g)  # within the compliance margin
        assert ph.read1ByteTxRx(port, sid, ADDR["moving"])[0] == 0


def test_corrupted_checksum_gets_the_checksum_error_bit(pty_bus):
    chain, bus, port, ph = pty_bus
    good = instruction_packet(2, 0x02, [ADDR["present_position"], 2])
    bad = good[:-1] + bytes([good[-1] ^ 0x5A])
    port.clearPort()
    port.writePort(bad)
    port.setPacketTimeout(6)
    rx, result = ph.rxPacket(port)
    assert result == sdk.COMM_SUCCESS
    assert rx[2] == 2 and rx[4] & ERR_CHECKSUM
    assert ph.getRxPacketError(rx[4]) == "[RxPacketError] Checksum error!"
    # the servo is still fine afterwards
    assert ph.read2ByteTxRx(port, 2, ADDR["model_number"]) == (18, sdk.COMM_SUCCESS, 0)


def test_error_bits_range_angle_instruction_and_reg_write(pty_bus):
    chain, bus, port, ph = pty_bus
    assert ph.write2ByteTxRx(port, 1, ADDR["goal_position"], 1024) == (sdk.COMM_SUCCESS, ERR_RANGE)
    assert ph.write2ByteTxRx(port, 1, ADDR["present_position"], 10) == (sdk.COMM_SUCCESS, ERR_RANGE)  # read-only
    assert ph.write2ByteTxRx(port, 1, ADDR["ccw_angle_limit"], 600) == (sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, ADDR["goal_position"], 700) == (sdk.COMM_SUCCESS, ERR_ANGLE)
    assert ph.read2ByteTxRx(port, 1, ADDR["goal_position"])[0] == 512  # refused writes change nothing
    # ACTION with nothing registered is an instruction error; REG_WRITE + ACTION applies it
    rx, result, error = ph.txRxPacket(port, list(instruction_packet(2, 0x05)))
    assert result == sdk.COMM_SUCCESS and error == ERR_INSTRUCTION
    assert ph.regWriteTxRx(port, 2, ADDR["goal_position"], 2, [0x58, 0x02]) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, ADDR["registered"])[0] == 1
    assert ph.read2ByteTxRx(port, 2, ADDR["goal_position"])[0] == 512
    assert ph.action(port, 0xFE) == sdk.COMM_SUCCESS  # broadcast ACTION
    bus.settle()
    assert ph.read2ByteTxRx(port, 2, ADDR["goal_position"])[0] == 0x258
    assert ph.read1ByteTxRx(port, 2, ADDR["registered"])[0] == 0
    # status return level 1: no reply to WRITE, still to READ
    assert ph.write1ByteTxRx(port, 3, ADDR["status_return_level"], 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 3, ADDR["goal_position"], 500)[0] == sdk.COMM_RX_TIMEOUT
    assert ph.read2ByteTxRx(port, 3, ADDR["goal_position"]) == (500, sdk.COMM_SUCCESS, 0)


def test_compliance_curve_fig_3_18():
    assert list(slope_level(np.array([1, 2, 3, 32, 33, 64, 127, 128, 254]))) == [1, 2, 2, 32, 32, 64, 64, 128, 128]
    e = np.array([-100.0, -40.0, -17.0, -1.0, 0.0, 1.0, 2.0, 17.0, 40.0])
    duty = compliance_duty(e, 1, 1, 32, 32, 32, 1023)
    assert np.all(duty[3:6] == 0.0)  # inside the margin: no torque
    assert duty[0] == -1.0 and duty[-1] == 1.0  # beyond margin + slope: the torque limit
    punch = 32 / 1023
    assert duty[6] == pytest.approx(punch + (1 - punch) * (1 / 32))
    assert duty[7] == pytest.approx(punch + (1 - punch) * (16 / 32))
    assert np.all(np.diff(duty) >= 0)
    # a torque limit caps the curve; different CW/CCW settings act per direction
    assert compliance_duty(np.array([100.0]), 1, 1, 32, 32, 32, 512)[0] == pytest.approx(512 / 1023)
    d = compliance_duty(np.array([-10.0, 10.0]), 1, 9, 32, 32, 32, 1023)
    assert d[0] < 0 and d[1] == pytest.approx(punch + (1 - punch) * 1 / 32)


def test_softer_slope_gives_a_larger_error_under_load():
    errs = []
    for slope in (8, 128):
        chain = ServoChain([1])
        bus = DynamixelBus(LoopbackPort(chain), [1], ["wrist"])
        bus.configure(margin=1, slope=slope)
        bus.torque(True)
        bus.port.closePort()
        chain.external_torque[0] = 0.5
        for _ in range(2000):
            chain.step(1e-3)
        errs.append(abs(chain.q[0]))
    assert errs[1] > 3 * errs[0]


def test_bus_client_faults_name_the_joint():
    chain = ServoChain([1, 2])
    bus = DynamixelBus(LoopbackPort(chain), [1, 3], ["left_wrist_pitch", "left_gripper"])
    with pytest.raises(ServoFault) as exc:
        bus.ping()
    assert exc.value.axis == "left_gripper" and exc.value.cause == "communication"
    with pytest.raises(ServoFault) as exc:
        bus.write2(0, "goal_position", 2000)
    assert exc.value.axis == "left_wrist_pitch" and exc.value.error_bits == ERR_RANGE


@pytest.mark.skipif(not _accel.ENABLED, reason="numba not installed (or COCOA_DB_NUMBA=0): only the numpy path exists")
def test_compiled_servo_kernel_matches_numpy():
    a, b = ServoChain([1, 2, 3]), ServoChain([1, 2, 3])
    b.use_kernel = False
    for ch in (a, b):
        for k in range(3):
            ch.tables[k][ADDR["torque_enable"]] = 1
            ch.tables[k][ADDR["cw_compliance_margin"]] = 3
        ch._decode_all()
        ch.goal[:] = [300, 700, 520]
        ch.external_torque[:] = [0.1, -0.2, 0.0]
    for _ in range(1500):
        a.step(1e-3)
        b.step(1e-3)
    assert np.allclose(a.q, b.q, atol=1e-12) and np.allclose(a.w, b.w, atol=1e-10)


def test_stock_port_handler_on_the_pty_path():
    """The SDK's own PortHandler (its ~34 ms reply timeout, no margin) on the pty path. A real
    master retries a timed-out transaction; on a loaded host so does this test, 3 times."""
    chain = ServoChain([5])
    with PtyServoBus(chain) as bus:
        port = sdk.PortHandler(bus.port_name)
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = sdk.PacketHandler(1.0)
        for want, call in ((18, lambda: ph.read2ByteTxRx(port, 5, ADDR["model_number"])),
                           (512, lambda: ph.read2ByteTxRx(port, 5, ADDR["present_position"]))):
            for _ in range(3):
                value, result, error = call()
                if result == sdk.COMM_SUCCESS:
                    break
            assert (value, result, error) == (want, sdk.COMM_SUCCESS, 0)
        port.closePort()
    assert math.isclose(RAD_PER_UNIT * 1023, math.radians(300))


def test_a_chain_of_no_servos_steps_as_a_no_op():
    """A controller of EtherCAT joints only (the base) steps an empty servo chain."""
    chain = ServoChain([])
    chain.step(1e-3)
    chain.step(2e-3)
    assert chain.q.shape == (0,) and chain.n == 0

"""EtherCAT segment and master: AL state machine, working counter, frame loss, watchdog."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.control.joint_plant import JointPlant, default_plant_config, tune_gains
from cocoa_db.fieldbus.cia402 import GAIN_NAMES, Cw, DriveAxis, DriveBank, Mode, State, state_of_statusword
from cocoa_db.fieldbus.ethercat import AL_ERROR_FLAG, AlState, Master, Segment
from cocoa_db.fieldbus.faults import BusFault, StateTransitionRefused


def make(n=4, watchdog=0.1):
    cfgs = [default_plant_config("bowden")] * n
    plant = JointPlant(cfgs)
    axes = [DriveAxis(f"j{i}", c.gear_ratio, c.encoder_cpr, c.joint_sensor_resolution, c.torque_constant, c.rated_torque)
            for i, c in enumerate(cfgs)]
    bank = DriveBank(axes, plant)
    seg = Segment([bank], watchdog_timeout=watchdog)
    return bank, seg, Master(seg)


def operational(n=4, watchdog=0.1, enable=True):
    bank, seg, m = make(n, watchdog)
    m.scan()
    g = tune_gains(default_plant_config("bowden"), 50.0)
    for p in range(n):
        m.sdo_write(p, 0x6060, 0, int(Mode.CYCLIC_SYNC_POSITION))
        for sub, name in enumerate(GAIN_NAMES, 1):
            m.sdo_write(p, 0x4001, sub, getattr(g, name))
    m.config_map()
    rx, tx = m.views(range(n))
    rx["modes_of_operation"] = int(Mode.CYCLIC_SYNC_POSITION)
    m.go_operational()
    if enable:
        rx["target_position"] = tx["position_actual"]
        for cw in (Cw.SHUTDOWN, Cw.SWITCH_ON, Cw.ENABLE_OPERATION):
            rx["controlword"] = cw
            m.cycle()
            m.cycle()
    return bank, seg, m, rx, tx


def test_scan_identity_and_al_state_machine():
    bank, seg, m = make(3)
    assert m.scan() == 3
    assert m.identities == [(0xFB, 0x64400000)] * 3
    assert all(s.al_state == AlState.PRE_OP for s in seg.slaves)
    # INIT -> OP is not a valid transition
    m.request_state(AlState.INIT)
    with pytest.raises(StateTransitionRefused) as exc:
        m.request_state(AlState.OP)
    assert exc.value.al_status_code == 0x0011 and exc.value.axis == "j0"
    status, code = seg.al_status(0)
    assert status & AL_ERROR_FLAG and code == 0x0011
    # the error must be acknowledged before any other change
    seg.al_control(0, AlState.PRE_OP)
    assert seg.slaves[0].al_state == AlState.INIT
    m.request_state(AlState.PRE_OP, ack=True)
    assert all(s.al_state == AlState.PRE_OP for s in seg.slaves)


def test_mailbox_needs_preop_and_safeop_needs_mapping():
    bank, seg, m = make(2)
    m.names = [s.name for s in seg.slaves]
    with pytest.raises(BusFault) as exc:
        m.sdo_read(0, 0x1000)
    assert exc.value.cause == "mailbox"
    m.scan()
    assert m.sdo_read(0, 0x1000) == 0x00020192
    with pytest.raises(StateTransitionRefused) as exc:  # FMMUs/SMs not programmed
        m.request_state(AlState.SAFE_OP)
    assert exc.value.al_status_code == 0x001D


def test_op_needs_valid_outputs_first():
    bank, seg, m = make(2)
    m.scan()
    m.config_map()
    with pytest.raises(StateTransitionRefused) as exc:
        m.request_state(AlState.OP)
    assert exc.value.al_status_code == 0x0019
    m.request_state(AlState.SAFE_OP, ack=True)
    m.go_operational()
    assert all(s.al_state == AlState.OP for s in seg.slaves)


def test_working_counter_expected_and_outputs_only_in_op():
    bank, seg, m = make(4)
    m.scan()
    assert m.config_map() == 4 * (25 + 27)
    assert m.expected_wkc == 2 * 4 + 4
    rx, tx = m.views(range(4))
    rx["controlword"] = Cw.SHUTDOWN
    r = m.cycle()
    assert r.wkc == r.expected_wkc == 12 and r.ok
    # SAFE-OP: the outputs reach the ESC but the drive keeps them safe (no transition)
    m.cycle()
    assert [state_of_statusword(int(s)) for s in tx["statusword"]] == [State.SWITCH_ON_DISABLED] * 4
    m.go_operational()
    m.cycle()
    m.cycle()
    assert [state_of_statusword(int(s)) for s in tx["statusword"]] == [State.READY_TO_SWITCH_ON] * 4


def test_dropped_frames_show_in_the_same_cycle():
    bank, seg, m, rx, tx = operational(4)
    assert m.cycle().ok
    seg.lose_frames(1)
    r = m.cycle()
    assert r.wkc == 0 and not r.ok  # the frame did not come back: mismatch in this cycle
    assert m.cycle().ok  # and the next one is fine again
    seg.miss_frames("j2", 1)
    r = m.cycle()
    assert r.wkc == r.expected_wkc - 3  # one slave did not process it
    assert m.cycle().ok
    seg.cut_link(1, cycles=2)  # slaves 2 and 3 unreachable for two frames
    r = m.cycle()
    assert r.wkc == 6
    diag = m.diagnose()
    assert [d.responding for d in diag] == [True, True, False, False]
    assert "not responding" in diag[2].text
    assert m.cycle().wkc == 6  # the second cut frame
    assert m.cycle().ok


def test_watchdog_quick_stops_within_its_timeout():
    dt, timeout = 1e-3, 0.05
    bank, seg, m, rx, tx = operational(2, watchdog=timeout)
    # move, so the quick stop has something to stop
    start = tx["position_actual"].copy()
    cpu = bank.cpu[0]
    for k in range(300):
        rx["target_position"] = start + int(k * 1e-3 * cpu)
        m.cycle()
    assert np.all(bank.state == State.OPERATION_ENABLED)
    v_before = bank.v.copy()
    assert np.all(v_before > 0.5)
    seg.lose_frames(10_000)
    t_loss = seg.time
    reaction = None
    for k in range(200):
        m.cycle()
        if reaction is None and np.all(bank.state == State.FAULT_REACTION_ACTIVE):
            reaction = seg.time - t_loss
    assert reaction is not None and reaction <= timeout + dt + 1e-9
    assert all(s.al_state == AlState.SAFE_OP and s.error and s.al_status_code == 0x001B for s in seg.slaves)
    # the fault reaction ramps at the quick-stop deceleration to rest, then FAULT
    for _ in range(2000):
        m.cycle()
    assert np.all(bank.state == State.FAULT)
    assert np.all(bank.torque == 0.0)
    assert np.all(np.abs(bank.v) == 0.0)
    # frames back: the master sees the faults, acknowledges, returns to OP, resets
    seg._lost = 0
    m.request_state(AlState.SAFE_OP, ack=True)
    m.go_operational()
    m.cycle()
    assert [state_of_statusword(int(s)) for s in tx["statusword"]] == [State.FAULT] * 2
    assert m.sdo_read(0, 0x603F) == 0x8100
    rx["controlword"] = Cw.FAULT_RESET
    m.cycle()
    m.cycle()
    assert [state_of_statusword(int(s)) for s in tx["statusword"]] == [State.SWITCH_ON_DISABLED] * 2


def test_quick_stop_ramp_is_at_the_quick_stop_deceleration():
    bank, seg, m, rx, tx = operational(1)
    m.sdo_write(0, 0x6085, 0, 10_000)  # rpm/s at the motor
    start = tx["position_actual"].copy()
    for k in range(300):
        rx["target_position"] = start + int(k * 1e-3 * bank.cpu[0])
        m.cycle()
    rx["controlword"] = Cw.QUICK_STOP
    m.cycle()
    v = [bank.v[0]]
    while bank.state[0] == State.QUICK_STOP_ACTIVE:
        m.cycle()
        v.append(bank.v[0])
    dec = 10_000 / bank.rpm_per_ups[0]
    dv = -np.diff(v)[:-1]
    assert np.allclose(dv[dv > 0][1:], dec * 1e-3, rtol=1e-6)
    assert bank.state[0] == State.SWITCH_ON_DISABLED

"""CiA 402 drives over the EtherCAT segment: state machine, PPM handshake and profile, CSP,
following error and fault reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cocoa_db.control.joint_plant import JointPlant, default_plant_config, tune_gains
from cocoa_db.fieldbus.cia402 import (
    ERROR_FOLLOWING,
    GAIN_NAMES,
    Cw,
    DriveAxis,
    DriveBank,
    Mode,
    State,
    Sw,
    state_of_statusword,
    trapezoid_step,
)
from cocoa_db.fieldbus.ethercat import Master, Segment


class Rig:
    """n Bowden-cable drives on a segment, configured like the controller does, via SDO."""

    def __init__(self, n=2, mode=Mode.PROFILE_POSITION, dual=False, fe_window=0.05):
        cfgs = [default_plant_config("bowden")] * n
        self.plant = JointPlant(cfgs)
        axes = [DriveAxis(f"j{i}", c.gear_ratio, c.encoder_cpr, c.joint_sensor_resolution, c.torque_constant, c.rated_torque)
                for i, c in enumerate(cfgs)]
        self.bank = DriveBank(axes, self.plant)
        self.m = Master(Segment([self.bank]))
        self.m.scan()
        self.cpu = cfgs[0].counts_per_unit
        self.rpm = cfgs[0].gear_ratio * 60 / (2 * math.pi)
        g = tune_gains(cfgs[0], 50.0)
        for p in range(n):
            for sub, name in enumerate(GAIN_NAMES, 1):
                self.m.sdo_write(p, 0x4001, sub, getattr(g, name))
                self.m.sdo_write(p, 0x4002, sub, getattr(g, name))
            self.m.sdo_write(p, 0x4000, 1, 2 if dual else 1)
            self.m.sdo_write(p, 0x6065, 0, int(fe_window * self.cpu))
            self.m.sdo_write(p, 0x6060, 0, int(mode))
        self.m.config_map()
        self.rx, self.tx = self.m.views(range(n))
        self.rx["modes_of_operation"] = int(mode)
        self.rx["profile_velocity"] = int(1.0 * self.rpm)
        self.rx["profile_acceleration"] = int(10.0 * self.rpm)
        self.rx["profile_deceleration"] = int(10.0 * self.rpm)
        self.m.go_operational()

    def cycles(self, n=1):
        for _ in range(n):
            r = self.m.cycle()
        return r

    def states(self):
        return [state_of_statusword(int(sw)) for sw in self.tx["statusword"]]

    def enable(self):
        self.rx["target_position"] = self.tx["position_actual"]
        for cw in (Cw.SHUTDOWN, Cw.SWITCH_ON, Cw.ENABLE_OPERATION):
            self.rx["controlword"] = cw
            self.cycles(2)
        assert self.states() == [State.OPERATION_ENABLED] * len(self.states())

    def set_point(self, target, flags=0):
        """Raise NEW_SET_POINT with ``target`` (joint units) and hold it 2 cycles."""
        self.rx["target_position"] = int(target * self.cpu)
        self.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT | flags
        self.cycles(2)

    def peak_demand(self, n):
        """The highest position demand of drive 0 over the next ``n`` cycles."""
        peak = -np.inf
        for _ in range(n):
            self.cycles(1)
            peak = max(peak, self.bank.p[0])
        return peak


def test_statusword_masks():
    assert state_of_statusword(0x0140) == State.SWITCH_ON_DISABLED
    assert state_of_statusword(0x0121) == State.READY_TO_SWITCH_ON
    assert state_of_statusword(0x0123) == State.SWITCHED_ON
    assert state_of_statusword(0x0037) == State.OPERATION_ENABLED  # EPOS3's enabled value
    assert state_of_statusword(0x0007) == State.QUICK_STOP_ACTIVE
    assert state_of_statusword(0x000F) == State.FAULT_REACTION_ACTIVE
    assert state_of_statusword(0x0008) == State.FAULT


def test_power_state_machine_sequence_and_quick_stop():
    r = Rig(1)
    assert r.states() == [State.SWITCH_ON_DISABLED]
    r.rx["controlword"] = Cw.SWITCH_ON  # not a transition from switch-on-disabled
    r.cycles(2)
    assert r.states() == [State.SWITCH_ON_DISABLED]
    seq = [(Cw.SHUTDOWN, State.READY_TO_SWITCH_ON), (Cw.SWITCH_ON, State.SWITCHED_ON),
           (Cw.ENABLE_OPERATION, State.OPERATION_ENABLED), (Cw.DISABLE_OPERATION, State.SWITCHED_ON),
           (Cw.ENABLE_OPERATION, State.OPERATION_ENABLED), (Cw.SHUTDOWN, State.READY_TO_SWITCH_ON),
           (Cw.ENABLE_OPERATION, State.OPERATION_ENABLED), (Cw.DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED)]
    r.rx["target_position"] = r.tx["position_actual"]
    for cw, want in seq:
        r.rx["controlword"] = cw
        r.cycles(2)
        assert r.states() == [want], hex(cw)
    # quick stop from a motion: ramps to rest at the quick-stop deceleration, then (option 2)
    # switch-on-disabled
    r.enable()
    r.rx["target_position"] = r.tx["position_actual"] + int(0.5 * r.cpu)
    r.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT
    r.cycles(300)
    assert abs(r.bank.v[0]) > 0.5
    r.rx["controlword"] = Cw.QUICK_STOP
    r.cycles(2)
    assert r.states() == [State.QUICK_STOP_ACTIVE]
    r.cycles(2000)
    assert r.states() == [State.SWITCH_ON_DISABLED]
    assert r.bank.torque[0] == 0.0


def test_trapezoid_profile_shape():
    p, v = np.zeros(3), np.zeros(3)
    target = np.array([1.0, -0.3, 0.01])
    vmax, acc, dec, dt = np.full(3, 2.0), np.full(3, 8.0), np.full(3, 4.0), 1e-3
    ps, vs = [], []
    for _ in range(3000):
        p, v = trapezoid_step(p, v, target, vmax, acc, dec, dt)
        ps.append(p.copy())
        vs.append(v.copy())
    ps, vs = np.array(ps), np.array(vs)
    assert np.array_equal(ps[-1], target)  # lands on the target exactly
    assert np.all(np.abs(vs) <= vmax + 1e-12)
    assert np.all(np.abs(np.diff(vs[:, 0])) <= acc[0] * dt * (1 + 1e-9))
    # duration of the full trapezoid (1 rad): d/vmax + vmax/(2 acc) + vmax/(2 dec)
    t_done = np.argmax(np.all(ps == target, axis=1) & (vs == 0).all(axis=1))
    arrive0 = np.argmax((ps[:, 0] == 1.0) & (vs[:, 0] == 0.0)) * dt
    expect = 1.0 / 2.0 + 2.0 / (2 * 8.0) + 2.0 / (2 * 4.0)
    assert arrive0 == pytest.approx(expect, abs=3e-3)
    assert t_done > 0


def test_ppm_handshake_target_reached_and_relative():
    r = Rig(1)
    r.enable()
    p0 = int(r.tx["position_actual"][0])
    r.rx["target_position"] = p0 + int(0.2 * r.cpu)
    r.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT
    r.cycles(1)
    r.cycles(1)
    assert r.tx["statusword"][0] & Sw.SET_POINT_ACK  # acknowledged
    assert not r.tx["statusword"][0] & Sw.TARGET_REACHED
    r.rx["controlword"] = Cw.ENABLE_OPERATION  # release bit 4: the drive drops the ack
    r.cycles(2)
    assert not r.tx["statusword"][0] & Sw.SET_POINT_ACK
    for _ in range(3000):
        r.cycles(1)
        if r.tx["statusword"][0] & Sw.TARGET_REACHED:
            break
    assert r.tx["statusword"][0] & Sw.TARGET_REACHED
    assert abs(r.plant.q_joint[0] - (p0 / r.cpu + 0.2)) < 0.02
    # relative move: +0.1 rad on the previous target
    r.rx["target_position"] = int(0.1 * r.cpu)
    r.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT | Cw.RELATIVE
    r.cycles(2)
    r.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.RELATIVE
    r.cycles(1500)
    assert r.bank.ppm_target[0] == pytest.approx(p0 / r.cpu + 0.3, abs=2 / r.cpu)


def test_ppm_buffered_and_immediate_set_points():
    r = Rig(1)
    r.enable()
    p0 = r.tx["position_actual"][0] / r.cpu
    # set-point 1, then set-point 2 without "change immediately": queued behind 1
    r.set_point(p0 + 0.3)
    r.rx["controlword"] = Cw.ENABLE_OPERATION
    r.cycles(2)
    r.set_point(p0 - 0.1)
    assert r.bank.buf_full[0] and r.bank.ppm_target[0] == pytest.approx(p0 + 0.3, abs=1e-4)
    r.rx["controlword"] = Cw.ENABLE_OPERATION
    peak = r.peak_demand(3000)
    assert peak == pytest.approx(p0 + 0.3, abs=1e-4)  # the first one was completed
    assert r.bank.p[0] == pytest.approx(p0 - 0.1, abs=1e-4)
    # change immediately: the profile turns around before reaching the first target
    r.set_point(p0 + 0.5)
    r.rx["controlword"] = Cw.ENABLE_OPERATION
    r.cycles(200)
    r.rx["target_position"] = int((p0 - 0.2) * r.cpu)
    r.rx["controlword"] = Cw.ENABLE_OPERATION | Cw.NEW_SET_POINT | Cw.CHANGE_IMMEDIATELY
    peak = r.peak_demand(3000)
    assert peak < p0 + 0.45
    assert r.bank.p[0] == pytest.approx(p0 - 0.2, abs=1e-4)


def test_csp_follows_and_software_limit_clamps():
    r = Rig(1, mode=Mode.CYCLIC_SYNC_POSITION)
    r.enable()
    q0 = r.tx["position_actual"][0] / r.cpu
    for k in range(1000):
        r.rx["target_position"] = int((q0 + 0.2 * math.sin(2 * math.pi * k / 1000)) * r.cpu)
        r.cycles(1)
        assert r.tx["statusword"][0] & Sw.SET_POINT_ACK  # "drive follows the command value"
    assert abs(r.plant.q_joint[0] - q0) < 0.02
    # software limits: a target beyond them is clamped and flagged (internal limit active)
    r.rx["controlword"] = Cw.DISABLE_VOLTAGE
    r.cycles(2)
    m = r.m
    m.request_state(m.segment.slaves[0].al_state.__class__.PRE_OP)
    m.sdo_write(0, 0x607D, 1, int((q0 - 0.05) * r.cpu))
    m.sdo_write(0, 0x607D, 2, int((q0 + 0.05) * r.cpu))
    m.config_map()
    r.rx, r.tx = m.views([0])  # a new mapping is a new IOmap
    r.rx["modes_of_operation"] = int(Mode.CYCLIC_SYNC_POSITION)
    m.go_operational()
    r.enable()
    for k in range(300):
        r.rx["target_position"] = int((q0 + min(k, 100) * 1e-3) * r.cpu)
        r.cycles(1)
    assert r.tx["statusword"][0] & Sw.INTERNAL_LIMIT
    assert r.bank.p[0] <= q0 + 0.05 + 1e-9


def test_following_error_faults_and_reset_recovers():
    r = Rig(2, mode=Mode.CYCLIC_SYNC_POSITION, fe_window=0.05)
    r.enable()
    r.plant.external_torque[1] = 25.0  # axis 1 meets a load beyond the motor's 22 Nm
    pos = r.tx["position_actual"].copy()
    for k in range(400):
        r.rx["target_position"] = pos + int(k * 1e-3 * r.cpu)
        r.cycles(1)
        if r.states()[1] == State.FAULT:
            break
    assert r.states()[1] == State.FAULT
    assert r.tx["statusword"][1] & Sw.FOLLOWING_ERROR
    assert r.m.sdo_read(1, 0x603F) == ERROR_FOLLOWING
    assert r.states()[0] == State.OPERATION_ENABLED  # the other axis is not affected
    assert r.bank.torque[1] == 0.0
    # fault reset acts on the rising edge of bit 7 only; first let the unpowered axis coast to rest
    r.plant.external_torque[1] = 0.0
    for _ in range(5000):
        r.cycles(1)
        if abs(r.plant.w_joint[1]) < 1e-6 and abs(r.plant.w_motor[1]) < 1e-6:
            break
    r.rx["controlword"] = np.array([Cw.ENABLE_OPERATION, Cw.FAULT_RESET])
    r.cycles(3)
    assert r.states()[1] == State.SWITCH_ON_DISABLED
    assert not r.tx["statusword"][1] & Sw.FOLLOWING_ERROR
    assert r.m.sdo_read(1, 0x603F) == 0
    for cw in (Cw.SHUTDOWN, Cw.SWITCH_ON, Cw.ENABLE_OPERATION):
        r.rx["controlword"] = np.array([Cw.ENABLE_OPERATION, cw])
        for _ in range(2):
            r.rx["target_position"] = r.tx["position_actual"]  # CSP: follow the coasting axis until enabled
            r.cycles(1)
    assert r.states() == [State.OPERATION_ENABLED] * 2
    start = r.tx["position_actual"].copy()
    for k in range(800):  # a 0.05 rad ramp on the recovered axis
        r.rx["target_position"] = start + np.array([0, int(min(k, 200) / 200 * 0.05 * r.cpu)])
        r.cycles(1)
    assert r.states() == [State.OPERATION_ENABLED] * 2
    assert abs(r.tx["position_actual"][1] - (start[1] + 0.05 * r.cpu)) < 0.01 * r.cpu


def test_dual_loop_holds_the_joint_against_a_load():
    """Under a static load the cable stretches: single loop holds the motor, dual the joint."""
    out = {}
    for dual in (False, True):
        r = Rig(1, mode=Mode.CYCLIC_SYNC_POSITION, dual=dual)
        r.enable()
        q_d = r.tx["position_actual"][0] / r.cpu if not dual else r.bank.pos_joint[0]
        r.plant.external_torque[0] = 4.0
        r.cycles(3000)
        out[dual] = abs(r.plant.q_joint[0] - q_d)
    deflection = 4.0 / default_plant_config("bowden").stiffness
    assert out[False] > 0.8 * deflection  # the cable stretch and backlash stay in the error
    assert out[True] < 0.3 * out[False]
    assert out[True] < 2 * math.radians(0.07)  # within a couple of joint-sensor counts


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    target=st.floats(-1.0, 1.0),
    v0=st.floats(-1.0, 1.0),
    vmax=st.floats(0.5, 3.0),
    acc=st.floats(2.0, 50.0),
    dec=st.floats(2.0, 50.0),
)
def test_trapezoid_property_lands_and_respects_limits(target, v0, vmax, acc, dec):
    """From any start velocity the generator ends on the target at rest, never faster than
    max(vmax, |v0|), changing speed by at most max(acc, dec) per step (twice that on the
    final step onto the target)."""
    dt = 1e-3
    p, v = np.zeros(1), np.array([v0])
    t_, vm, a_, d_ = (np.array([x]) for x in (target, vmax, acc, dec))
    prev = v.copy()
    for _ in range(6000):
        p, v = trapezoid_step(p, v, t_, vm, a_, d_, dt)
        assert abs(v[0]) <= max(vmax, abs(v0)) + 1e-9
        last = p[0] == target and v[0] == 0.0
        assert abs(v[0] - prev[0]) <= (2 if last else 1) * max(acc, dec) * dt * (1 + 1e-9) + 1e-12
        prev = v.copy()
        if p[0] == target and v[0] == 0.0:
            break
    assert p[0] == target and v[0] == 0.0

"""The controller's EtherCAT master is SOEM (pysoem) on a veth pair in a private namespace,
the emulated drives (``cocoa-db fieldbus emulate``) on the other end: moves in CSP and PPM,
the faults on the wire, and the same tracking as the in-process bus."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cocoa_db.control.controller import Controller, ControllerConfig, reference_input
from cocoa_db.fieldbus.faults import BusFault, DriveFault
from cocoa_db.fieldbus.wire import emulated_wire, netns_unavailable

pytest.importorskip("pysoem")
REASON = netns_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"wire tests need a private network namespace: {REASON}")

JOINT = "left_elbow"
#: the drives' sync-manager watchdog [s]: the ESC's runs on the wall clock, as the hardware's
#: does; 0.5 s rides out a stall of either process on a loaded 2-CPU host
WATCHDOG = 0.5


def _controller(robot, ns, **config):
    config.setdefault("watchdog_timeout", WATCHDOG)
    ctl = Controller(robot, ControllerConfig(**config), ethercat=f"soem:{ns.master_iface}", netns=ns.name)
    ctl.start()
    return ctl


def _truth(emu, name):
    status = emu.command("status")
    return status["q_joint"][status["names"].index(name)]


@pytest.mark.parametrize("mode", ["csp", "ppm"])
def test_a_move_over_the_wire_ends_where_the_in_process_bus_does(robot, mode):
    targets = {JOINT: 0.4, "torso_lift": 0.535, "wheel_fl_steer": -0.5}  # the torso within its 0.015 m/s limit in 1 s
    sim = Controller(robot, ControllerConfig(mode=mode))
    sim.start()
    sim.move_to(targets, 1.0)
    sim.hold(0.3)
    expected = dict(zip([sim.names[i] for i in sim.ec_idx], sim.bus("ethercat").plant.q_joint))
    sim.close()
    with emulated_wire() as (ns, emu):
        ctl = _controller(robot, ns, mode=mode)
        try:
            assert ctl.master.expected_wkc == 3 * 19 and len(ctl.master.names) == 19
            ctl.move_to(targets, 1.0)
            ctl.hold(0.3)
            here = ctl.current_positions()
            status = emu.command("status")  # the emulator's own simulated joints, not the controller's view
        finally:
            ctl.close()
    truth = dict(zip(status["names"], status["q_joint"]))
    assert abs(truth[JOINT] - 0.4) < 0.01 and abs(truth["wheel_fl_steer"] + 0.5) < 0.01
    assert abs(here[ctl.names.index(JOINT)] - truth[JOINT]) < 0.005  # measured over the bus: the joint sensor
    for name, q in expected.items():
        assert abs(truth[name] - q) < 1e-3, (name, truth[name], q)


def test_sim_and_soem_track_the_same_trajectory_within_one_percent(robot):
    spec = next(s for s in Controller(robot).specs if s.name == JOINT)
    errors, cycles = {}, {}
    for bus in ("sim", "soem"):
        with emulated_wire() as (ns, emu):
            ctl = Controller(robot, ControllerConfig(watchdog_timeout=WATCHDOG),
                             ethercat="sim" if bus == "sim" else f"soem:{ns.master_iface}", netns=ns.name)
            ctl.start()
            try:
                # straight from a move, with the controller idle in between (planning): the
                # wire master's keep-alive writes the held outputs without a cyclic frame, so
                # the idle time adds no hold periods to the drives' mechanics
                ctl.move_to({JOINT: 0.3}, 0.4)
                time.sleep(3 * WATCHDOG)
                q0 = ctl.current_positions()[ctl.names.index(JOINT)]
                log = ctl.execute(reference_input("trajectory", spec, q0=q0))
                if bus == "soem":
                    cycles = {"emulator": emu.command("status")["cycles"], "master": round(ctl.master.time / 1e-3),
                              "keepalive": ctl.master.keepalive_writes}
            finally:
                ctl.close()
            errors[bus] = log.rms_error(JOINT, truth=False)  # joint side, as measured over the bus
    assert errors["sim"] > 0
    assert abs(errors["soem"] - errors["sim"]) <= 0.01 * errors["sim"], errors
    assert cycles["keepalive"] >= 2 and cycles["emulator"] == cycles["master"], cycles


def test_lost_frames_and_a_cut_link_raise_working_counter_faults(robot):
    with emulated_wire() as (ns, emu):
        # each lost frame costs the master its 20 ms receive timeout: a 0.5 s watchdog keeps the
        # slaves in OP while it counts them
        ctl = _controller(robot, ns)
        try:
            emu.command("lose 6")
            with pytest.raises(BusFault) as lost:
                ctl.hold(0.1)
            assert lost.value.cause == "working_counter" and "frames lost on the wire" in str(lost.value)
            ctl.recover()
            ctl.hold(0.05)
            emu.command("cut 6")  # the line is cut behind slave 6: 7..18 are gone
            with pytest.raises(BusFault) as cut:
                ctl.hold(0.1)
            assert cut.value.cause == "working_counter" and cut.value.axis == ctl.master.names[7]
            assert "not responding" in str(cut.value)
        finally:
            emu.command("restore")
            ctl.close()


def test_the_watchdog_quick_stops_and_a_following_error_faults_then_resets(robot):
    with emulated_wire() as (ns, emu):
        ctl = _controller(robot, ns)
        try:
            ctl.master.keepalive = 10.0  # the master stops cycling: no outputs reach the drives
            time.sleep(WATCHDOG + 0.5)
            with pytest.raises(DriveFault) as wd:
                ctl.hold(0.05)
            assert wd.value.cause == "watchdog" and wd.value.error_code == 0x8100
            ctl.master.keepalive = WATCHDOG / 2
            ctl.recover()
            ctl.hold(0.05)
            # a window of 0.1 mrad: the first move leaves it, the drive goes to FAULT
            p = ctl.names.index(JOINT)
            ctl.master.sdo_write(list(ctl.ec_idx).index(p), 0x6065, 0, 1)
            with pytest.raises(DriveFault) as fe:
                ctl.move_to({JOINT: ctl.current_positions()[p] + 0.3}, 0.3)
            assert fe.value.cause == "following_error" and fe.value.axis == JOINT
            ctl.master.sdo_write(list(ctl.ec_idx).index(p), 0x6065, 0, 2000)
            ctl.recover()  # fault reset, re-enable
            ctl.move_to({JOINT: 0.2}, 0.5)
            ctl.hold(0.2)
            truth = _truth(emu, JOINT)
        finally:
            ctl.close()
        assert abs(truth - 0.2) < 0.02


def test_a_missing_slave_is_a_topology_fault(robot):
    with emulated_wire("--drives", "18") as (ns, emu):
        ctl = Controller(robot, ControllerConfig(watchdog_timeout=WATCHDOG), ethercat=f"soem:{ns.master_iface}", netns=ns.name)
        with pytest.raises(BusFault) as exc:
            ctl.start()
        ctl.close()
    assert exc.value.cause == "topology" and "found 18" in str(exc.value)


def test_control_test_cli_over_the_wire():
    import subprocess
    import sys

    with emulated_wire() as (ns, emu):
        r = subprocess.run(ns.exec_prefix() + [sys.executable, "-c", "from cocoa_db.cli.main import cli; cli()", "control-test",
                                               "--joint", JOINT, "--input", "ramp", "--ethercat", f"soem:{ns.master_iface}",
                                               "--watchdog", str(WATCHDOG)],
                           capture_output=True, text=True, timeout=120)
        frames = emu.command("status")["frames"]
    assert r.returncode == 0, r.stderr
    assert f"{JOINT} (bowden, single loop, CSP), ramp: RMS tracking error" in r.stdout
    assert frames > 2500  # the ramp's 2.5 s at 1 kHz went over the wire
    bad = subprocess.run([sys.executable, "-c", "from cocoa_db.cli.main import cli; cli()", "control-test", "--joint", JOINT,
                          "--ethercat", "ethercat0"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "ethercat must be 'sim'" in bad.stderr and "Traceback" not in bad.stderr

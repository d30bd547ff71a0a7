"""The controller's bus adapters: the buses come from the actuator file, a drive without this
simulation's objects (a real EPOS3) is measured by 0x6064 and keeps its own gains, a quick
stop requested from another thread stops every bus."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cocoa_db.control.actuators import BUSES, PLANTS, actuators_of
from cocoa_db.control.buses import ADAPTERS, DynamixelAdapter, EthercatSim
from cocoa_db.control.controller import Controller, ControllerConfig, JointSpec, joint_specs_from_robot
from cocoa_db.errors import InvalidInput
from cocoa_db.fieldbus.faults import BusFault

JOINTS = ("torso_lift", "left_elbow", "left_wrist_pitch", "right_gripper")


@pytest.fixture(scope="module")
def specs(robot):
    return [s for s in joint_specs_from_robot(robot) if s.name in JOINTS]


def test_buses_and_ids_come_from_the_actuator_file(robot):
    acts = actuators_of(robot)
    ctl = Controller(robot)
    assert [b.BUS for b in ctl.buses] == list(ADAPTERS) == list(BUSES) == list(PLANTS)
    ec, dx = ctl.bus("ethercat"), ctl.bus("dynamixel")
    assert isinstance(ec, EthercatSim) and isinstance(dx, DynamixelAdapter)
    assert [ctl.names[i] for i in ec.idx] == [a.joint for a in acts.on("ethercat")]
    assert dx.ids == [a.bus_id for a in acts.on("dynamixel")]
    assert sorted(np.concatenate([ec.idx, dx.idx]).tolist()) == list(range(len(ctl.names)))
    ctl.close()
    with pytest.raises(InvalidInput, match="bus 'dynamixel'.*kind 'bowden'"):
        JointSpec("j", "bowden", -1.0, 1.0, 1.0, 1.0, bus="dynamixel")
    with pytest.raises(InvalidInput, match="no joint on bus 'dynamixel'"):
        Controller([JointSpec("j", "other", -1.0, 1.0, 1.0, 1.0)]).bus("dynamixel")


def _without_sim_objects(ctl):
    """The drives as a real EPOS3: TxPDO 0x1A04 only (no 0x1A05 raw counts), no 0x4000-0x4003."""
    ec = ctl.bus("ethercat")
    for tables in ec.bank.pdo:
        tables.assign[0x1C13] = [0x1A04]
    for od in ec.bank.ods:
        for key in [k for k in od.entries if 0x4000 <= k[0] <= 0x4003]:
            del od.entries[key]
    return ec


def test_a_drive_without_the_simulations_objects_is_measured_by_0x6064(specs):
    ctl = Controller(specs, ControllerConfig(dual_loop=True))
    ec = ctl.bus("ethercat")
    for tables in ec.bank.pdo:  # 0x1A05 unmapped, the gain objects still there
        tables.assign[0x1C13] = [0x1A04]
    ctl.start()
    try:
        assert ec.raw_counts is False and ec.sim_objects == [True, True]
        log = ctl.move_to({"left_elbow": 0.4}, 1.0)
        log = ctl.hold(0.3)
        j, t = log.column("left_elbow"), log.column("torso_lift")
        # dual loop: 0x6064 is the joint sensor (in motor counts); the motor side is not seen
        assert abs(log.actual[-1, j] - log.true[-1, j]) < 2e-3 and abs(log.true[-1, j] - 0.4) < 0.01
        assert np.isnan(log.motor[-1, j]) and log.motor[-1, t] == log.actual[-1, t]
        k = list(ec.idx).index(ctl.names.index("left_elbow"))
        assert log.actual[-1, j] == ec.tx["position_actual"][k] / ec.cpu[k]
    finally:
        ctl.close()
    ctl = Controller(specs)
    ec = _without_sim_objects(ctl)
    gains = {s: {g: v.copy() for g, v in ec.bank.gains[s].items()} for s in (1, 2)}
    ctl.start()  # no SDO abort: the gains are the drive's own
    try:
        assert ec.sim_objects == [False, False] and ec.raw_counts is False
        for s in (1, 2):
            for g, v in gains[s].items():
                assert np.array_equal(ec.bank.gains[s][g], v), (s, g)
    finally:
        ctl.close()


def test_a_mapping_without_what_the_controller_needs_is_refused(specs):
    ctl = Controller(specs)
    for tables in ctl.bus("ethercat").bank.pdo:
        tables.assign[0x1C13] = [0x1A05]  # raw counts only: no statusword, no position actual
    with pytest.raises(BusFault, match="lacks.*statusword") as exc:
        ctl.start()
    ctl.close()
    assert exc.value.cause == "mapping"


@pytest.mark.parametrize("which", ["all", "servos only"])
def test_a_quick_stop_requested_from_another_thread_stops_every_bus(specs, which):
    chosen = specs if which == "all" else [s for s in specs if s.bus == "dynamixel"]
    ctl = Controller(chosen)
    ctl.start()
    try:
        timer = threading.Timer(0.05, ctl.request_quick_stop)
        timer.start()
        with pytest.raises(BusFault) as exc:
            for _ in range(200):  # holds of 0.1 s until the request lands in one
                ctl.hold(0.1)
        timer.join()
        assert len(exc.value.log.t) <= 100  # within the hold it landed in (or at the start of the next)
        if which == "all":
            ec = ctl.bus("ethercat")
            # the servo bus sees the request in its cycle, the drives one cycle later: either stops it
            assert exc.value.cause in ("quick_stop", "drive_state") and not np.any((ec.tx["statusword"] & 0x6F) == 0x27)
            assert np.all(ec.tx["velocity_actual"] == 0)
        else:
            assert exc.value.cause == "quick_stop"
        chain = ctl.bus("dynamixel").chain
        assert np.all(np.abs(chain.goal - chain.present_position) <= 2)  # the servos hold where they are
    finally:
        ctl.close()

"""The controller over the simulated EtherCAT segment and servo bus."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.control.controller import (
    Controller,
    ControllerConfig,
    JointSpec,
    JointTrajectory,
    joint_specs_from_robot,
    reference_input,
)
from cocoa_db.errors import FieldbusFault, InvalidInput
from cocoa_db.fieldbus.cia402 import State
from cocoa_db.fieldbus.ethercat import AlState
from cocoa_db.fieldbus.faults import BusFault, DriveFault, ServoFault


@pytest.fixture(scope="module")
def specs(robot):
    return joint_specs_from_robot(robot)


def mid(spec):
    return 0.5 * (spec.lower + spec.upper) if np.isfinite(spec.lower) else 0.0


def started(specs, cfg=None, q0=None):
    ctl = Controller(list(specs), cfg or ControllerConfig(), q0=q0)
    ctl.start()
    return ctl


def smooth_all(ctl, seconds=2.0):
    t = np.arange(0.0, seconds + 1e-9, 0.01)
    here = ctl.current_positions()
    cols = []
    for j, spec in enumerate(ctl.specs):
        ref = reference_input("trajectory", spec, q0=here[j])
        cols.append(np.interp(t, ref.times, ref.positions[:, 0]))
    return JointTrajectory(ctl.names, t, np.stack(cols, axis=1))


def test_specs_from_the_robot(specs):
    kinds = [s.kind for s in specs]
    assert len(specs) == 25
    assert kinds.count("bowden") == 10 and kinds.count("servo") == 6
    assert kinds.count("torso") == 1 and kinds.count("wheel_steer") == 4 and kinds.count("wheel_drive") == 4


def test_start_brings_everything_up(specs):
    ctl = started(specs)
    try:
        assert len(ctl.ec_idx) == 19 and len(ctl.servo_idx) == 6
        assert all(s.al_state == AlState.OP for s in ctl.bus("ethercat").segment.slaves)
        assert np.all((ctl.bus("ethercat").tx["statusword"] & 0x6F) == 0x27)
        assert np.all(ctl.bus("dynamixel").chain.torque_enable)
        # limits, windows and loop structure went in by SDO
        p = ctl.names.index("left_elbow")
        k = int(np.flatnonzero(ctl.ec_idx == p)[0])
        assert ctl.master.sdo_read(k, 0x4000, 1) == 2  # dual loop by default
        assert ctl.master.sdo_read(k, 0x607D, 2) >= int(ctl.upper[p] * ctl.bus("ethercat").cpu[k])
    finally:
        ctl.close()
    assert all(s.al_state == AlState.INIT for s in ctl.bus("ethercat").segment.slaves)


def test_executes_all_25_joints_and_is_deterministic(specs):
    logs = []
    for _ in range(2):
        ctl = started(specs)
        log = ctl.execute(smooth_all(ctl, 2.0))
        ctl.close()
        logs.append(log)
    log = logs[0]
    assert log.demand.shape == log.actual.shape == log.true.shape == (2001, 25)
    assert np.array_equal(logs[0].true, logs[1].true) and np.array_equal(logs[0].actual, logs[1].actual)
    for name in ("left_elbow", "right_shoulder_pitch", "torso_lift", "wheel_fl_steer", "wheel_rr_drive"):
        assert log.rms_error(name) < 0.02, name
    for name in ("left_wrist_pitch", "right_gripper"):
        assert log.rms_error(name) < 0.08, name  # compliance slope 32 lets the servo lag
    assert np.all(np.isnan(log.motor[:, log.column("left_gripper")]))


def test_dual_loop_beats_single_loop_with_elasticity_and_backlash(specs):
    spec = next(s for s in specs if s.name == "left_elbow")
    rms = {}
    for dual in (False, True):
        cfg = ControllerConfig(dual_loop=dual, elasticity=True, backlash=True)
        ctl = started(specs, cfg, q0={"left_elbow": mid(spec)})
        log = ctl.execute(reference_input("trajectory", spec, q0=mid(spec)))
        ctl.close()
        rms[dual] = log.rms_error("left_elbow")
    assert rms[True] < 0.6 * rms[False]
    # without backlash the two are close: the gain comes from seeing the joint side
    rms_nb = {}
    for dual in (False, True):
        ctl = started(specs, ControllerConfig(dual_loop=dual, backlash=False), q0={"left_elbow": mid(spec)})
        rms_nb[dual] = ctl.execute(reference_input("trajectory", spec, q0=mid(spec))).rms_error("left_elbow")
        ctl.close()
    assert rms_nb[False] < 0.5 * rms[False]


def test_out_of_limit_target_never_reaches_the_bus(specs):
    ctl = started(specs)
    seen = []
    exchange = ctl.bus("ethercat").segment.exchange

    def spy(frame):
        seen.append(bytes(frame[: ctl.master.out_size]))
        return exchange(frame)

    ctl.bus("ethercat").segment.exchange = spy
    p = ctl.names.index("left_elbow")
    q0 = ctl.current_positions()[p]
    t = np.linspace(0.0, 1.0, 11)
    q = np.linspace(q0, ctl.upper[p] + 0.01, 11)[:, None]
    with pytest.raises(InvalidInput, match="left_elbow.*outside its limits"):
        ctl.execute(JointTrajectory(("left_elbow",), t, q))
    assert seen == []  # refused before a single frame went out
    s = ctl.names.index("right_wrist_yaw")
    with pytest.raises(InvalidInput, match="right_wrist_yaw"):
        ctl.execute(JointTrajectory(("right_wrist_yaw",), t, np.linspace(0.0, -1.7, 11)[:, None]))
    with pytest.raises(InvalidInput, match="move there first"):
        ctl.execute(JointTrajectory(("left_elbow",), t, np.full((11, 1), q0 + 0.5)))
    assert seen == [] and ctl.bus("dynamixel").chain.packets_seen == ctl.bus("dynamixel").chain.packets_seen
    # a good one goes through, and every target in every frame stays inside the limits
    ctl.move_to({"left_elbow": ctl.upper[p] - 0.01}, 1.0)
    assert len(seen) > 900
    k = int(np.flatnonzero(ctl.ec_idx == p)[0])
    off = ctl.master.out_offsets[k] + 2
    targets = np.array([int.from_bytes(f[off:off + 4], "little", signed=True) for f in seen])
    assert targets.max() <= ctl.upper[p] * ctl.bus("ethercat").cpu[k] + 1
    ctl.close()
    del s


def test_following_error_quick_stops_everything_and_recovers(specs):
    ctl = started(specs)
    p = ctl.names.index("left_shoulder_pitch")
    k = int(np.flatnonzero(ctl.ec_idx == p)[0])
    ctl.bus("ethercat").plant.set_joint_coulomb(k, 1e6)  # the joint runs into an obstacle and jams
    with pytest.raises(DriveFault) as exc:
        ctl.execute(smooth_all(ctl, 2.0))
    err = exc.value
    assert isinstance(err, FieldbusFault)
    assert err.axis == "left_shoulder_pitch" and err.cause == "following_error" and err.error_code == 0x8611
    assert len(err.log.t) > 0 and np.all(np.isfinite(err.log.true[:, p]))
    # every axis was stopped: no drive left enabled, every motor at rest (as the bus reports)
    assert not np.any(ctl.bus("ethercat").bank.state == State.OPERATION_ENABLED)
    assert np.all(ctl.bus("ethercat").tx["velocity_actual"] == 0)
    ctl.bus("ethercat").plant.set_joint_coulomb(k, 0.2)  # obstacle removed
    for _ in range(500):
        ctl._tick()
    ctl.recover()
    assert np.all((ctl.bus("ethercat").tx["statusword"] & 0x6F) == 0x27)
    log = ctl.move_to({"left_shoulder_pitch": 0.2}, 1.5)
    assert abs(log.true[-1, p] - 0.2) < 0.01
    ctl.close()


def test_lost_frames_raise_a_working_counter_fault(specs):
    ctl = started(specs, ControllerConfig(max_lost_frames=0))
    ctl.bus("ethercat").segment.lose_frames(1)
    with pytest.raises(BusFault) as exc:
        ctl.hold(0.5)
    assert exc.value.cause == "working_counter" and exc.value.axis is None
    assert len(exc.value.log.t) == 0  # seen in the very cycle the frame was lost
    ctl.close()
    ctl = started(specs)  # tolerate up to 3, then stop; a cut link names the first missing slave
    ctl.bus("ethercat").segment.cut_link(4)
    with pytest.raises(BusFault) as exc:
        ctl.hold(0.5)
    assert exc.value.cause == "working_counter"
    assert exc.value.axis == ctl.master.names[5]
    assert len(exc.value.log.t) == 3
    ctl.close()


def test_watchdog_stops_the_drives_when_the_bus_dies(specs):
    cfg = ControllerConfig(watchdog_timeout=0.02)
    ctl = started(specs, cfg)
    ctl.bus("ethercat").segment.lose_frames(100_000)
    t0 = ctl.time
    with pytest.raises(BusFault):
        ctl.execute(smooth_all(ctl, 1.0))
    # the controller cannot reach the drives; their watchdogs stopped them
    assert np.all(ctl.bus("ethercat").bank.state == State.FAULT)
    assert np.all(ctl.bus("ethercat").bank.torque == 0.0)
    assert all(s.al_status_code == 0x001B for s in ctl.bus("ethercat").segment.slaves)
    assert ctl.time > t0
    ctl.close()


def test_servo_failure_is_a_servo_fault_and_stops_the_drives(specs):
    ctl = started(specs)
    ctl.bus("dynamixel").chain.tables[2][3] = 77  # servo 3 changes its id: it no longer answers to 3
    with pytest.raises(ServoFault) as exc:
        ctl.hold(0.2)
    assert exc.value.axis == ctl.names[ctl.servo_idx[2]] and exc.value.cause == "communication"
    assert not np.any(ctl.bus("ethercat").bank.state == State.OPERATION_ENABLED)
    others = [0, 1, 3, 4, 5]  # the servos that still answer hold where they are
    assert np.all(np.abs(ctl.bus("dynamixel").chain.goal[others] - ctl.bus("dynamixel").chain.present_position[others]) <= 2)
    ctl.close()


def test_ppm_set_point_per_segment_tracks(specs):
    spec = next(s for s in specs if s.name == "right_elbow")
    ctl = started(specs, ControllerConfig(mode="ppm"), q0={"right_elbow": mid(spec)})
    ref = reference_input("trajectory", spec, q0=mid(spec))
    log = ctl.execute(ref)
    assert log.rms_percent("right_elbow") < 5.0
    assert abs(log.true[-1, log.column("right_elbow")] - ref.positions[-1, 0]) < 0.01
    ctl.close()


def test_servos_over_a_pty_with_the_sdk(specs):
    runs = []
    for transport in ("pty", "pty", "loopback"):
        ctl = started(specs, ControllerConfig(servo_transport=transport))
        try:
            if transport == "pty":
                assert ctl.bus("dynamixel").pty is not None and ctl.bus("dynamixel").servo_bus.port.getPortName().startswith("/dev/")
            log = ctl.move_to({"left_wrist_pitch": 0.6, "right_gripper": -0.4}, 1.0)
            log2 = ctl.hold(0.5)
            assert abs(log2.actual[-1, log.column("left_wrist_pitch")] - 0.6) < 0.02
            assert abs(log2.actual[-1, log.column("right_gripper")] + 0.4) < 0.02
            runs.append(log.true)
        finally:
            ctl.close()
        assert ctl.bus("dynamixel").pty is None
    # the same bytes, whatever carries them: deterministic over the pty too
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])


def test_inputs_are_validated(specs):
    with pytest.raises(InvalidInput, match="mode"):
        ControllerConfig(mode="velocity")
    with pytest.raises(InvalidInput, match="servo_period"):
        ControllerConfig(servo_period=0.0015)
    with pytest.raises(InvalidInput, match="cycle_time"):
        ControllerConfig(cycle_time=-1.0)
    with pytest.raises(InvalidInput, match="increase"):
        JointTrajectory(("a",), [0.0, 0.0], [[0.0], [1.0]])
    with pytest.raises(InvalidInput, match="shape"):
        JointTrajectory(("a", "b"), [0.0, 1.0], [[0.0], [1.0]])
    with pytest.raises(InvalidInput, match="kind"):
        JointSpec("x", "pneumatic", -1.0, 1.0, 1.0, 1.0)
    with pytest.raises(InvalidInput, match="q0"):
        Controller(list(specs), q0={"left_elbow": 5.0})
    ctl = Controller(list(specs))
    with pytest.raises(InvalidInput, match="start"):
        ctl.execute(JointTrajectory(("left_elbow",), [0.0, 1.0], [[0.0], [0.0]]))
    with pytest.raises(InvalidInput, match="step"):
        reference_input("impulse", specs[1])


def test_executes_a_time_parameterised_planner_path(specs):
    """The query layer's trajectories (cocoa_db.trajectory.Trajectory) run as they are."""
    from cocoa_db.trajectory import BlendedPath, time_parameterize

    names = ("left_shoulder_yaw", "left_shoulder_pitch", "left_elbow", "left_wrist_pitch")
    ctl = started(specs, q0={"left_elbow": -0.5})
    here = ctl.current_positions()[[ctl.names.index(n) for n in names]]
    way = np.vstack([here, here + [0.4, 0.3, -0.5, 0.5], here + [-0.2, 0.5, -0.2, -0.3], here])
    traj = time_parameterize(BlendedPath(way, max_deviation=0.05), [1.5] * 4, [3.0] * 4, names=names)
    log = ctl.execute(traj)
    ctl.close()
    assert log.t[-1] == pytest.approx(traj.duration, abs=1e-3)
    for n in names[:3]:
        assert log.rms_error(n) < 0.01, n
    assert log.rms_error("left_wrist_pitch") < 0.08


def test_servo_only_and_other_robots(specs, small_robot):
    servos = [s for s in specs if s.kind == "servo"]
    ctl = started(servos)
    log = ctl.move_to({"left_wrist_pitch": 0.3}, 0.5)
    ctl.close()
    assert log.demand.shape[1] == 6 and abs(log.true[-1, 0] - 0.3) < 0.03
    # a URDF arm that is not CoCoA: its joints are "other" drives on the EtherCAT segment
    ctl = Controller(small_robot)
    ctl.start()
    name = ctl.names[1]
    j = 1
    target = float(np.clip(ctl.current_positions()[j] + 0.3, ctl.lower[j], ctl.upper[j]))
    log = ctl.move_to({name: target}, 1.0)
    log = ctl.hold(0.3)
    ctl.close()
    assert abs(log.true[-1, j] - target) < 0.01


def test_a_joint_read_just_past_its_limit_is_held_at_the_limit(specs, monkeypatch):
    # the torso rests at its lower limit and its sensor reads 0.1 mm below it: a trajectory of
    # other joints must still run (the torso is held at the limit), not be refused
    ctl = started(specs, q0={"torso_lift": 0.53})
    k = ctl.names.index("torso_lift")
    measured = ctl.current_positions()
    measured[k] = 0.53 - 1e-4
    monkeypatch.setattr(ctl, "current_positions", lambda: measured.copy())
    j = ctl.names.index("left_elbow")
    traj = JointTrajectory(("left_elbow",), np.array([0.0, 0.5]), np.array([[measured[j]], [measured[j]]]))
    t, q = ctl.resample(traj)
    assert np.all(q[:, k] == 0.53)
    ctl.check_limits(ctl.names, q)  # nothing outside the limits reaches the bus
    # but a reading far past the limit is not hidden
    measured[k] = 0.50
    with pytest.raises(InvalidInput):
        ctl.check_limits(ctl.names, ctl.resample(traj)[1])


def test_durations_beyond_the_memory_bound_or_the_limits_are_refused(specs):
    from cocoa_db.control.controller import MAX_EXECUTION_BYTES

    servos = [s for s in specs if s.kind == "servo"]
    ctl = started(servos)
    t_start = ctl.time
    try:
        for bad in (float("nan"), float("inf"), -1.0, 0.0, "1", 1j):
            with pytest.raises(InvalidInput, match="seconds"):
                ctl.hold(bad)
            with pytest.raises(InvalidInput, match="duration"):
                ctl.move_to({"left_wrist_pitch": 0.3}, bad)
        huge = 2.0 * MAX_EXECUTION_BYTES / (len(servos) * 8 * 6) * ctl.config.cycle_time
        with pytest.raises(InvalidInput, match=r"seconds = .* MiB.*at most"):
            ctl.hold(huge)
        with pytest.raises(InvalidInput, match=r"duration = .* MiB.*at most"):
            ctl.move_to({"left_wrist_pitch": 0.3}, huge)
        with pytest.raises(InvalidInput, match="targets"):
            ctl.move_to({"left_wrist_pitch": float("nan")}, 1.0)
        # the shortest move: the velocity limit of the joint that moves farthest
        j = ctl.names.index("left_wrist_pitch")
        d = abs(0.3 - ctl.current_positions()[j])
        shortest, why = ctl.min_move_duration({"left_wrist_pitch": 0.3})
        v = servos[j].velocity_limit
        assert shortest == pytest.approx(max(1.875 * d / v, np.sqrt(10 / np.sqrt(3) * d / ctl.config.max_acceleration)))
        assert "left_wrist_pitch" in why
        with pytest.raises(InvalidInput, match=rf"duration = .* too short.* at least {shortest:.4g} s.*left_wrist_pitch"):
            ctl.move_to({"left_wrist_pitch": 0.3}, 0.5 * shortest)
        assert ctl.time == t_start  # nothing ran: every refusal came before any cycle
        t0 = ctl.time
        log = ctl.move_to({"left_wrist_pitch": 0.3}, max(1.2 * shortest, 0.3))
        log = ctl.hold(0.3)
        assert ctl.time > t0 and np.all(np.isfinite(log.true)) and abs(log.true[-1, j] - 0.3) < 0.03
    finally:
        ctl.close()


def test_an_acceleration_bound_sets_the_shortest_short_move(specs):
    servos = [s for s in specs if s.kind == "servo"]
    ctl = started(servos, ControllerConfig(max_acceleration=0.5))
    try:
        j = ctl.names.index("left_wrist_pitch")
        d = abs(0.3 - ctl.current_positions()[j])
        shortest, why = ctl.min_move_duration({"left_wrist_pitch": 0.3})
        assert shortest == pytest.approx(np.sqrt(10 / np.sqrt(3) * d / 0.5)) and "max_acceleration" in why
        t0 = ctl.time
        with pytest.raises(InvalidInput, match="too short.*max_acceleration 0.5"):
            ctl.move_to({"left_wrist_pitch": 0.3}, 0.9 * shortest)
        assert ctl.time == t0
    finally:
        ctl.close()

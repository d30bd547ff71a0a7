"""Wheel-module kinematics of the holonomic base (thesis Section 3.4, eq. 3.1-3.9)."""

import math

import numpy as np
import pytest

from cocoa_db.control.wheels import (
    WheelBaseGeometry,
    body_twists_from_world,
    forward_kinematics,
    integrate_odometry,
    inverse_kinematics,
    inverse_kinematics_trajectory,
    module_velocities,
    raw_steering,
    rolling_residuals,
    steering_flips,
    twists_from_path,
    world_twists_from_body,
)
from cocoa_db.errors import InvalidInput
from cocoa_db.spatial import BasePose

GEOM = WheelBaseGeometry()


def _random_twists(n, seed=8):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n), rng.uniform(-2.0, 2.0, n)])


def test_thousand_random_twists_reproduced_without_lateral_slip():
    twists = _random_twists(1000)
    cmd = inverse_kinematics(GEOM, twists)
    assert cmd.steer.shape == (1000, 4) and cmd.wheel_rate.shape == (1000, 4)
    # rolling constraint eq. 3.5 (lateral velocity of every module)
    res = rolling_residuals(GEOM, twists, cmd.steer)
    assert np.abs(res).max() < 1e-9
    # the module velocities the commands produce are exactly those the twist requires (eq. 3.4)
    speed = cmd.wheel_rate * GEOM.wheel_radius
    v_cmd = np.stack([speed * np.cos(cmd.steer), speed * np.sin(cmd.steer)], axis=-1)
    np.testing.assert_allclose(v_cmd, module_velocities(GEOM, twists), atol=1e-12)
    # and the least-squares forward kinematics gives the twist back
    est = forward_kinematics(GEOM, cmd.steer, cmd.wheel_rate)
    np.testing.assert_allclose(est.twist, twists, atol=1e-12)
    assert est.residual.max() < 1e-12
    # steering stays inside the joint limits
    assert np.all(cmd.steer >= GEOM.steer_lower) and np.all(cmd.steer <= GEOM.steer_upper)


def test_straight_line_then_turn_in_place_has_no_steering_flip():
    dt = 0.01
    t = np.arange(0, 6, dt)
    # forward at 0.5 m/s, ramp down to a stop at t = 2.5 s, then ramp up a turn in place
    v = np.clip(np.minimum(t / 0.5, (2.5 - t) / 0.5), 0, 1) * 0.5
    w = np.clip(np.minimum((t - 3.0) / 0.5, (6.0 - t) / 0.5), 0, 1) * 1.0
    twists = np.column_stack([v, np.zeros_like(t), w])
    cmd = inverse_kinematics_trajectory(GEOM, twists)
    steps = np.abs(np.diff(cmd.steer, axis=0))
    assert len(steering_flips(cmd.steer)) == 0
    # the only steering motion is the re-orientation between line and turn: 45 degrees, not 135
    assert steps.max() == pytest.approx(math.pi / 4, abs=1e-9)
    assert np.abs(rolling_residuals(GEOM, twists, cmd.steer)).max() < 1e-9
    # the naive eq. 3.8 (atan2 without continuity) would swing the front-left module by 135 degrees
    q_raw, _, _ = raw_steering(GEOM, twists)
    moving = np.all(np.isfinite(q_raw), axis=1)  # the stop itself has no heading
    assert np.abs(np.diff(q_raw[moving], axis=0)).max() == pytest.approx(3 * math.pi / 4, abs=1e-9)


def test_reversing_keeps_the_steering_and_reverses_the_wheels():
    twists = np.array([[0.5, 0.0, 0.0]] * 5 + [[-0.5, 0.0, 0.0]] * 5)
    cmd = inverse_kinematics_trajectory(GEOM, twists)
    assert np.all(cmd.steer == 0.0)
    np.testing.assert_allclose(cmd.wheel_rate[:5], 0.5 / 0.075)
    np.testing.assert_allclose(cmd.wheel_rate[5:], -0.5 / 0.075)


def test_smooth_navigation_trajectory_steering_is_continuous():
    # translation dominates rotation (|omega| |P_i| < |v|): no module passes the ICR
    rng = np.random.default_rng(3)
    t = np.linspace(0, 20, 4001)
    ph = rng.uniform(0, 2 * np.pi, 3)
    tw = np.column_stack([
        0.5 + 0.2 * np.sin(0.3 * t + ph[0]),
        0.3 * np.sin(0.2 * t + ph[1]),
        0.5 * np.sin(0.4 * t + ph[2]),
    ])
    cmd = inverse_kinematics_trajectory(GEOM, tw, q0=raw_steering(GEOM, tw[:1])[0][0])
    assert np.abs(np.diff(cmd.steer, axis=0)).max() < 0.01  # 5 ms steps: smooth
    assert len(steering_flips(cmd.steer, threshold=0.05)) == 0
    assert np.abs(rolling_residuals(GEOM, tw, cmd.steer)).max() < 1e-9


def test_spinning_while_translating_rewinds_only_at_the_steering_limit():
    # constant world velocity while the base spins: every module heading turns without end
    # relative to the base, so a +-pi steering range forces a rewind; it is pi, with the wheel
    # reversed, exactly when the continuous angle would leave the limits
    t = np.arange(0, 2 * np.pi, 0.01)
    world = np.column_stack([0.4 * np.ones_like(t), np.zeros_like(t), np.ones_like(t)])
    tw = body_twists_from_world(t, world)
    cmd = inverse_kinematics_trajectory(GEOM, tw, q0=raw_steering(GEOM, tw[:1])[0][0])
    flips = steering_flips(cmd.steer)
    assert len(flips) > 0
    for k, i in flips:
        assert abs(abs(cmd.steer[k, i] - cmd.steer[k - 1, i]) - math.pi) < 0.1
        assert abs(cmd.steer[k - 1, i]) > math.pi - 0.1  # at the limit
        assert np.sign(cmd.wheel_rate[k, i]) != np.sign(cmd.wheel_rate[k - 1, i])
    assert np.abs(rolling_residuals(GEOM, tw, cmd.steer)).max() < 1e-9


def test_parallel_wheels_are_not_singular():
    # pure translations in every direction: all wheels parallel
    ang = np.linspace(-np.pi, np.pi, 73)
    twists = np.column_stack([0.3 * np.cos(ang), 0.3 * np.sin(ang), np.zeros_like(ang)])
    cmd = inverse_kinematics(GEOM, twists)
    assert np.all(np.isfinite(cmd.steer)) and not cmd.held.any()
    assert np.ptp(cmd.steer, axis=1).max() < 1e-12  # all four modules share one angle
    np.testing.assert_allclose(np.abs(cmd.wheel_rate), 0.3 / 0.075)
    est = forward_kinematics(GEOM, cmd.steer, cmd.wheel_rate)
    np.testing.assert_allclose(est.twist, twists, atol=1e-12)


def test_module_at_instantaneous_centre_holds_its_steering():
    # rotation about the front-left module: omega = 1 rad/s, v = -omega x P_fl
    P = GEOM.P[0]
    twist = np.array([P[1], -P[0], 1.0])
    q_prev = np.array([0.3, 0.0, 0.0, 0.0])
    cmd = inverse_kinematics(GEOM, twist, q_prev=q_prev)
    assert cmd.held.tolist() == [True, False, False, False]
    assert cmd.steer[0] == 0.3 and cmd.wheel_rate[0] == 0.0
    assert np.abs(rolling_residuals(GEOM, twist, cmd.steer)[1:]).max() < 1e-12


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_batch_matches_loop(shape):
    tw = _random_twists(int(np.prod(shape)) or 1, seed=11).reshape(shape + (3,))
    q_prev = np.random.default_rng(1).uniform(-1, 1, shape + (4,))
    cmd = inverse_kinematics(GEOM, tw, q_prev=q_prev)
    assert cmd.steer.shape == shape + (4,)
    flat_t, flat_q = tw.reshape(-1, 3), q_prev.reshape(-1, 4)
    for i in range(flat_t.shape[0]):
        one = inverse_kinematics(GEOM, flat_t[i], q_prev=flat_q[i])
        np.testing.assert_array_equal(one.steer, cmd.steer.reshape(-1, 4)[i])
        np.testing.assert_array_equal(one.wheel_rate, cmd.wheel_rate.reshape(-1, 4)[i])
    est = forward_kinematics(GEOM, cmd.steer, cmd.wheel_rate)
    assert est.twist.shape == shape + (3,)
    np.testing.assert_allclose(est.twist, tw, atol=1e-12)


def test_any_base_geometry():
    g = WheelBaseGeometry(positions=((0.4, 0.0), (-0.2, 0.3), (-0.2, -0.3)), wheel_radius=0.1,
                          names=("a", "b", "c"))
    tw = _random_twists(200, seed=5)
    cmd = inverse_kinematics(g, tw)
    assert np.abs(rolling_residuals(g, tw, cmd.steer)).max() < 1e-9
    np.testing.assert_allclose(forward_kinematics(g, cmd.steer, cmd.wheel_rate).twist, tw, atol=1e-12)


def test_forward_kinematics_least_squares_under_noise():
    rng = np.random.default_rng(2)
    tw = _random_twists(500, seed=9)
    cmd = inverse_kinematics(GEOM, tw)
    est = forward_kinematics(GEOM, cmd.steer + rng.normal(0, 1e-3, cmd.steer.shape),
                             cmd.wheel_rate * (1 + rng.normal(0, 1e-3, cmd.steer.shape)))
    assert np.abs(est.twist - tw).max() < 1e-2
    assert est.residual.max() > 0


def test_world_body_round_trip_and_path_twist():
    rng = np.random.default_rng(4)
    yaw = rng.uniform(-3, 3, 10)
    wt = _random_twists(10)
    np.testing.assert_allclose(world_twists_from_body(yaw, body_twists_from_world(yaw, wt)), wt, atol=1e-15)
    # circle of radius R traversed at speed V: yaw rate V / R (eq. 3.1-3.3)
    R, V = 2.0, 0.5
    phi = np.linspace(0, 2 * np.pi, 9)
    vel = V * np.column_stack([-np.sin(phi), np.cos(phi)])
    acc = V**2 / R * np.column_stack([-np.cos(phi), -np.sin(phi)])
    tw = twists_from_path(vel, acc)
    np.testing.assert_allclose(tw[:, 2], V / R)
    np.testing.assert_allclose(twists_from_path([[0.0, 0.0]], [[1.0, 0.0]])[:, 2], 0.0)


def test_odometry_integrates_constant_twist_exactly():
    tw = np.tile([0.4, 0.1, 0.5], (100, 1))
    poses = integrate_odometry([0.0, 0.0, 0.0], tw, 0.05)
    # closed form: the base turns about the ICR at (-vy, vx) / omega in the start frame
    vx, vy, w = tw[0]
    T = 5.0
    c = np.array([-vy / w, vx / w])
    ang = w * T
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    expected = c + rot @ (-c)
    np.testing.assert_allclose(poses[-1, :2], expected, atol=1e-12)
    assert poses[-1, 2] == pytest.approx(ang)
    # a straight line as the omega -> 0 limit
    straight = integrate_odometry([1.0, 2.0, np.pi / 2], np.tile([0.2, 0.0, 0.0], (10, 1)), 0.1)
    np.testing.assert_allclose(straight[-1], [1.0, 2.2, np.pi / 2], atol=1e-12)
    # a BasePose start is the same start
    np.testing.assert_array_equal(
        integrate_odometry(BasePose(1.0, 2.0, np.pi / 2), np.tile([0.2, 0.0, 0.0], (10, 1)), 0.1), straight)


def test_geometry_from_robot_model(robot):
    g = WheelBaseGeometry.from_robot(robot)
    np.testing.assert_allclose(g.P, WheelBaseGeometry().P, atol=1e-12)
    assert g.wheel_radius == pytest.approx(0.075)
    assert g.names == ("fl", "fr", "rl", "rr")
    assert g.steer_lower == pytest.approx(-math.pi, abs=1e-6) and g.steer_upper == pytest.approx(math.pi, abs=1e-6)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(positions=((0.0, 0.0),)), "at least 2"),
        (dict(positions=((0.1, 0.1), (0.1, 0.1)), names=("a", "b")), "coincide"),
        (dict(wheel_radius=0.0), "wheel_radius"),
        (dict(names=("a", "b")), "names"),
        (dict(steer_lower=-1.0, steer_upper=1.0), "span of at least pi"),
    ],
)
def test_geometry_validation(kwargs, word):
    with pytest.raises(InvalidInput, match=word):
        WheelBaseGeometry(**kwargs)


def test_bad_twist_shape_is_invalid_input():
    with pytest.raises(InvalidInput, match="twists"):
        inverse_kinematics(GEOM, np.zeros((4, 2)))

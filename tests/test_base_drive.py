"""Base trajectory to wheel-module joint targets, odometry from joint states, and the base's
8 axes driven through the simulated EtherCAT segment."""

import math

import numpy as np
import pytest

from cocoa_db.control.base_drive import (
    BaseMotionLimits,
    odometry_from_joint_states,
    odometry_report,
    plan_base_trajectory,
)
from cocoa_db.control.wheels import WheelBaseGeometry, rolling_residuals, steering_flips
from cocoa_db.errors import InvalidInput

GEOM = WheelBaseGeometry()
#: a navigation-like plan: drive, turn while driving, strafe back, return home
WAYPOINTS = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.5, math.pi / 2], [0.5, 2.0, math.pi], [0.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def plan():
    return plan_base_trajectory(WAYPOINTS, GEOM)


def test_plan_is_within_limits_and_continuous(plan):
    lim = BaseMotionLimits()
    dt = plan.dt
    assert np.allclose(np.diff(plan.t), dt)
    np.testing.assert_allclose(plan.poses[0], WAYPOINTS[0])
    np.testing.assert_allclose(plan.poses[-1], WAYPOINTS[-1], atol=1e-12)
    speed = np.linalg.norm(np.diff(plan.poses[:, :2], axis=0), axis=1) / dt
    assert speed.max() <= lim.max_speed * 1.001
    assert (np.abs(np.diff(plan.poses[:, 2])) / dt).max() <= lim.max_yaw_rate * 1.001
    # steering targets never jump: rate-limited re-alignment at rest, continuous while moving
    steer_rate = np.abs(np.diff(plan.steer, axis=0)) / dt
    assert steer_rate.max() <= lim.max_steer_rate * 1.001
    assert len(steering_flips(plan.steer)) == 0
    assert np.all(plan.steer >= GEOM.steer_lower) and np.all(plan.steer <= GEOM.steer_upper)
    # the wheels roll without lateral slip everywhere (eq. 3.5)
    assert np.abs(rolling_residuals(GEOM, plan.body_twists, plan.steer)).max() < 1e-9
    # while the steering re-aligns the base is at rest and the wheels stand still
    rest = plan.phase == 0
    assert np.all(plan.wheel_rate[rest] == 0) and np.all(plan.body_twists[rest] == 0)


def test_odometry_of_the_ideal_joint_states_reproduces_the_plan(plan):
    odo = odometry_from_joint_states(GEOM, plan.steer, plan.wheel_angle, plan.dt, plan.poses[0])
    rep = odometry_report(odo, plan.poses)
    assert rep.path_length == pytest.approx(plan.path_length)
    assert rep.max_position_error < 1e-6 and abs(rep.final_heading_error) < 1e-6


def test_odometry_drift_grows_with_a_wheel_radius_error(plan):
    # a 1% larger real wheel: the odometry under-reads the distance by 1%
    big = WheelBaseGeometry(wheel_radius=GEOM.wheel_radius * 1.01)
    odo = odometry_from_joint_states(GEOM, plan.steer, plan.wheel_angle, plan.dt, plan.poses[0])
    true = odometry_from_joint_states(big, plan.steer, plan.wheel_angle, plan.dt, plan.poses[0])
    rep = odometry_report(odo, true)
    assert 1e-3 < rep.max_position_error < 0.05


def test_plan_from_xy_waypoints_faces_the_direction_of_travel():
    tr = plan_base_trajectory(np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 2.0]]), GEOM)
    # segments: drive at 45 deg, turn in place to 90 deg, drive at 90 deg
    assert tr.phase.max() == 3
    np.testing.assert_allclose(tr.poses[tr.phase == 1, 2], math.pi / 4)
    np.testing.assert_allclose(tr.poses[tr.phase == 3, 2], math.pi / 2)
    turn = tr.phase == 2
    assert np.abs(tr.body_twists[turn, :2]).max() < 1e-12 and tr.body_twists[turn, 2].max() > 0
    moving = tr.phase % 2 == 1
    assert np.abs(tr.body_twists[moving, 1]).max() < 1e-12  # it drives forward, not sideways
    assert len(steering_flips(tr.steer)) == 0


def test_plan_validation():
    with pytest.raises(InvalidInput, match="waypoints"):
        plan_base_trajectory(np.zeros((1, 3)), GEOM)
    with pytest.raises(InvalidInput, match="coincide"):
        plan_base_trajectory(np.zeros((3, 3)), GEOM)
    with pytest.raises(InvalidInput, match="max_wheel_rate"):
        plan_base_trajectory(WAYPOINTS, GEOM, BaseMotionLimits(max_speed=3.0, max_accel=5.0, max_wheel_rate=20.0))
    with pytest.raises(InvalidInput, match="max_speed"):
        BaseMotionLimits(max_speed=0.0)


@pytest.fixture(scope="module")
def driven(robot):
    from cocoa_db.control.base_drive import drive_through_fieldbus

    wp = ((0.0, 0.0, 0.0), (0.6, 0.0, 0.0), (0.6, 0.4, math.pi / 4))
    return drive_through_fieldbus(wp, robot)


def test_base_axes_follow_the_plan_through_the_ethercat_segment(driven):
    r = driven
    assert r.t.size == r.plan.shape[0] and r.t[-1] > 5.0
    assert r.joint_names[:4] == ("wheel_fl_steer", "wheel_fr_steer", "wheel_rl_steer", "wheel_rr_steer")
    # every axis tracked its CSP set-points well inside the following-error window (0.1 rad)
    assert r.max_tracking_error.max() < 0.03
    # the true joint positions end where the plan does (within the transmissions' backlash)
    np.testing.assert_allclose(r.true[-1], r.demand[-1], atol=0.01)


def test_odometry_drift_is_reported(driven):
    r = driven
    s = r.summary()
    # odometry from the encoders read over the bus follows the plan to well under a millimetre
    assert r.odometry_vs_plan.max_position_error < 1e-3
    # against what the wheels really did (load side, behind belt compliance and backlash) it drifts
    d = r.odometry_vs_truth
    assert d.path_length == pytest.approx(r.odometry_vs_plan.path_length, rel=0.01)
    assert 0 < d.final_position_error < 0.05 and np.isfinite(d.drift_per_metre)
    assert s["odometry_vs_wheel_truth"]["final_position_error"] == d.final_position_error
    # an independent check of the report: the distance between the two final poses
    assert d.final_position_error == pytest.approx(float(np.hypot(*(r.odometry[-1, :2] - r.wheel_truth[-1, :2]))))

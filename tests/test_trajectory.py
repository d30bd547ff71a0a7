"""Time parameterisation: blended paths and trajectories within velocity and acceleration limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput
from cocoa_db.trajectory import BaseLimits, BlendedPath, time_parameterize, time_parameterize_base


def _dense(traj, rate=2000.0):
    return traj.sample(np.linspace(0.0, traj.duration, int(traj.duration * rate) + 2))


def test_straight_line_is_trapezoidal():
    # 2 m at <= 1 m/s, <= 2 m/s^2: 0.5 s up, 1.5 s cruise, 0.5 s down = 2.5 s
    traj = time_parameterize(BlendedPath([[0.0], [2.0]]), [1.0], [2.0], safety=1.0, grid=0.005)
    assert traj.duration == pytest.approx(2.5, rel=1e-6)
    pts = traj.sample([0.25, 1.25, 2.25])
    assert pts.qd[:, 0] == pytest.approx([0.5, 1.0, 0.5], rel=1e-6)
    assert pts.qdd[:, 0] == pytest.approx([2.0, 0.0, -2.0], rel=1e-6)
    # too short to cruise: triangular, 2 sqrt(d / a)
    tri = time_parameterize(BlendedPath([[0.0], [0.1]]), [1.0], [2.0], safety=1.0, grid=0.001)
    assert tri.duration == pytest.approx(2 * math.sqrt(0.1 / 2.0), rel=1e-6)


def test_rest_to_rest_and_endpoints():
    W = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, -0.3], [0.2, 1.4, 0.9]])
    traj = time_parameterize(BlendedPath(W, 0.1), [2.0] * 3, [3.0] * 3)
    assert np.allclose(traj.q[0], W[0]) and np.allclose(traj.q[-1], W[-1])
    assert np.allclose(traj.qd[[0, -1]], 0.0)
    end = traj.sample([traj.duration + 1.0])
    assert np.allclose(end.q[0], W[-1]) and np.allclose(end.qd, 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_joint_paths_respect_limits(seed):
    rng = np.random.default_rng(seed)
    W = rng.uniform(-2.0, 2.0, (5, 7))
    vmax, amax = np.full(7, 2.0), np.full(7, 3.0)
    traj = time_parameterize(BlendedPath(W, 0.1), vmax, amax, grid=0.02)
    pts = _dense(traj)
    assert np.all(np.abs(pts.qd) <= vmax)
    assert np.all(np.abs(pts.qdd) <= amax)
    # the samples are consistent: finite differences of q give qd
    dt = np.diff(pts.t)
    fd = np.diff(pts.q, axis=0) / dt[:, None]
    assert np.abs(fd - 0.5 * (pts.qd[1:] + pts.qd[:-1])).max() < 1e-2
    # the positions follow the path: every sample lies on the blended path
    on = traj.path.positions(pts.u)
    assert np.abs(on - pts.q).max() < 1e-12


def test_blend_geometry():
    W = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    p = BlendedPath(W, 0.05)
    assert [s.kind for s in p.segments] == ["line", "arc", "line"]
    u = np.linspace(0, p.length, 4001)
    q, d1, d2 = p.derivatives(u)
    assert np.allclose(np.linalg.norm(d1, axis=1), 1.0)          # arc length parameter
    assert np.linalg.norm(q - [1.0, 0.0], axis=1).min() == pytest.approx(0.05, abs=1e-3)  # deviation at the corner
    # C1 at the segment boundaries
    for b in p.boundaries[1:-1]:
        _, a, _ = p.derivatives([b], side=-1)
        _, c, _ = p.derivatives([b], side=1)
        assert np.allclose(a, c, atol=1e-9)
    assert p.kinks == []
    # no blending keeps the corner as a kink where the motion stops
    k = BlendedPath(W, 0.0)
    assert k.kinks == [pytest.approx(1.0)]
    traj = time_parameterize(k, [1.0, 1.0], [1.0, 1.0])
    stop = traj.sample([traj.t[np.argmin(np.abs(traj.u - 1.0))]])
    assert np.allclose(stop.qd, 0.0, atol=1e-9)


def test_reversal_is_a_kink():
    p = BlendedPath([[0.0], [1.0], [0.5]], 0.1)
    assert len(p.kinks) == 1
    traj = time_parameterize(p, [1.0], [1.0])
    assert np.all(np.abs(_dense(traj).qd) <= 1.0)


def test_base_limits():
    W = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.5], [2.0, 2.0, 1.5], [2.0, 2.0, 3.0], [0.0, 3.0, 3.0]])
    lim = BaseLimits(max_speed=0.5, max_accel=0.5, max_yaw_rate=0.6, max_yaw_accel=0.8)
    traj = time_parameterize_base(BlendedPath(W, 0.2, scale=[1, 1, 0.35]), lim)
    pts = _dense(traj, 500.0)
    assert np.linalg.norm(pts.qd[:, :2], axis=1).max() <= lim.max_speed
    assert np.linalg.norm(pts.qdd[:, :2], axis=1).max() <= lim.max_accel
    assert np.abs(pts.qd[:, 2]).max() <= lim.max_yaw_rate
    assert np.abs(pts.qdd[:, 2]).max() <= lim.max_yaw_accel
    # the turn in place (waypoints 3-4 share x, y) is part of the trajectory
    assert pts.q[:, 2].max() == pytest.approx(3.0, abs=1e-9)
    assert np.allclose(traj.q[-1], W[-1])


def test_sample_batch_matches_loop():
    traj = time_parameterize(BlendedPath([[0.0, 0.0], [1.0, 0.3], [0.4, 1.0]], 0.1), [1.0, 1.0], [2.0, 2.0])
    ts = np.linspace(0, traj.duration, 7)
    batch = traj.sample(ts)
    for i, t in enumerate(ts):
        one = traj.sample(t)
        assert np.allclose(one.q[0], batch.q[i]) and np.allclose(one.qd[0], batch.qd[i])
    rate = traj.at_rate(1000.0)
    assert rate.t[0] == 0.0 and rate.t[-1] == pytest.approx(traj.duration)
    assert np.allclose(np.diff(rate.t)[:-1], 1e-3)


def test_single_point_path():
    traj = time_parameterize(BlendedPath([[0.3, 0.4]]), [1.0, 1.0], [1.0, 1.0])
    assert traj.duration == 0.0
    assert np.allclose(traj.sample([0.0, 1.0]).q, [0.3, 0.4])


@pytest.mark.parametrize("kwargs, match", [
    ({"velocity_limits": [1.0], "acceleration_limits": [1.0, 1.0]}, "velocity_limits must have shape"),
    ({"velocity_limits": [1.0, 0.0], "acceleration_limits": [1.0, 1.0]}, "must be > 0"),
    ({"velocity_limits": [1.0, 1.0], "acceleration_limits": [1.0, 1.0], "safety": 1.5}, "safety"),
    ({"velocity_limits": [1.0, 1.0], "acceleration_limits": [1.0, 1.0], "grid": -1.0}, "grid"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        time_parameterize(BlendedPath([[0.0, 0.0], [1.0, 1.0]]), **kwargs)


def test_bad_paths_and_limits():
    with pytest.raises(InvalidInput, match="waypoints"):
        BlendedPath(np.zeros((0, 2)))
    with pytest.raises(InvalidInput, match="max_deviation"):
        BlendedPath([[0.0], [1.0]], -0.1)
    with pytest.raises(InvalidInput, match="scale"):
        BlendedPath([[0.0, 0.0], [1.0, 1.0]], scale=[1.0, 0.0])
    with pytest.raises(InvalidInput, match="max_speed"):
        BaseLimits(max_speed=0.0)
    with pytest.raises(InvalidInput, match="3 coordinates"):
        time_parameterize_base(BlendedPath([[0.0, 0.0], [1.0, 1.0]]))


def test_a_path_shorter_than_the_grid_still_moves():
    # 0.015 rad against a 0.02 grid: rest to rest needs interior grid points
    from cocoa_db.trajectory import BlendedPath, time_parameterize

    path = BlendedPath(np.array([np.zeros(7), np.r_[0.015, np.zeros(6)]]), 0.1)
    traj = time_parameterize(path, [2.0] * 7, [3.0] * 7, grid=0.02)
    np.testing.assert_allclose(traj.q[-1], np.r_[0.015, np.zeros(6)], atol=1e-12)
    assert np.abs(traj.qd).max() <= 2.0 + 1e-9 and np.abs(traj.qdd).max() <= 3.0 + 1e-9
    bang_bang = 2 * np.sqrt(0.015 / 3.0)  # the time-optimal rest-to-rest motion
    assert bang_bang - 1e-9 <= traj.t[-1] <= 1.1 * bang_bang

"""Batched spatial maths, each batch function against a loop over single items."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cocoa_db import spatial
from cocoa_db.errors import InvalidInput


def random_transforms(shape, seed=0):
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape)) if shape else 1
    R = Rotation.random(n, random_state=rng).as_matrix()
    p = rng.normal(size=(n, 3))
    return spatial.make_transforms(R, p).reshape(tuple(shape) + (4, 4))


@pytest.mark.parametrize("shape", [(), (1,), (5,), (2, 3)])
def test_rows_roundtrip_and_batch_matches_loop(shape):
    Ts = random_transforms(shape)
    rows = spatial.transforms_to_rows(Ts)
    assert rows.shape == tuple(shape) + (7,)
    np.testing.assert_allclose(spatial.rows_to_transforms(rows), Ts, atol=1e-12)
    flat_T, flat_r = Ts.reshape(-1, 4, 4), rows.reshape(-1, 7)
    for T, r in zip(flat_T, flat_r):
        np.testing.assert_allclose(spatial.transforms_to_rows(T), r, atol=1e-12)
    assert np.all(rows[..., 6] >= 0)


@pytest.mark.parametrize("shape", [(), (4,), (2, 2)])
def test_invert_transforms(shape):
    Ts = random_transforms(shape, seed=3)
    np.testing.assert_allclose(spatial.invert_transforms(Ts) @ Ts, np.broadcast_to(np.eye(4), Ts.shape), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_quaternion_distance_is_sign_invariant_and_matches_matrices(seed):
    rng = np.random.default_rng(seed)
    a, b = Rotation.random(2, random_state=rng)
    qa, qb = a.as_quat(), b.as_quat()
    d = spatial.quaternion_distances(qa, qb)
    assert d == pytest.approx(spatial.quaternion_distances(qa, -qb))
    assert d == pytest.approx(spatial.rotation_distances(a.as_matrix(), b.as_matrix()), abs=1e-7)
    assert d == pytest.approx((a.inv() * b).magnitude(), abs=1e-7)


def test_axis_angle_matches_scipy():
    rng = np.random.default_rng(2)
    axes = rng.normal(size=(10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-4, 4, size=10)
    expected = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    np.testing.assert_allclose(spatial.axis_angle_rotations(axes, angles), expected, atol=1e-12)


@pytest.mark.parametrize("level, count, spacing", [(0, 72, 0.516), (1, 576, 0.252)])
def test_hopf_grid_counts_and_uniform_spacing(level, count, spacing):
    q = spatial.hopf_rotation_grid(level)
    assert q.shape == (count, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    # nearest-neighbour distance, as a quaternion arc (half the rotation angle), as FACTS.md gives it
    dots = np.abs(q @ q.T)
    np.fill_diagonal(dots, -1)
    nearest = np.arccos(np.clip(dots.max(axis=1), -1, 1))
    assert nearest.mean() == pytest.approx(spacing, rel=0.03)
    assert nearest.min() > 0.8 * spacing  # no two samples bunch up
    # coverage: every random rotation is near a grid point
    rnd = Rotation.random(2000, random_state=np.random.default_rng(0)).as_quat()
    cover = np.arccos(np.clip(np.abs(rnd @ q.T).max(axis=1), -1, 1))
    assert cover.max() < 1.5 * spacing


def test_bad_inputs_raise_invalid_input():
    with pytest.raises(InvalidInput, match="Ts"):
        spatial.transforms_to_rows(np.ones((3, 4)))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidInput, match="rigid"):
        spatial.transforms_to_rows(bad)
    with pytest.raises(InvalidInput, match="level"):
        spatial.hopf_rotation_grid(-1)
    with pytest.raises(InvalidInput, match="unit quaternions"):
        spatial.rows_to_transforms([0, 0, 0, 0, 0, 0, 2.0])


@pytest.mark.parametrize("batch", [(), (1,), (2, 3)])
def test_planar_transforms_match_the_single_form(batch):
    rng = np.random.default_rng(4)
    poses = rng.uniform(-3, 3, batch + (3,))
    Ts = spatial.planar_transforms(poses, z=0.2)
    assert Ts.shape == batch + (4, 4)
    for idx in np.ndindex(*batch):
        np.testing.assert_allclose(Ts[idx], spatial.planar_transform(*poses[idx], z=0.2), atol=1e-12)
        np.testing.assert_allclose(Ts[idx][:3, :3], spatial.axis_angle_rotations([0, 0, 1.0], poses[idx][2]),
                                   atol=1e-12)


def test_base_pose_round_trips_and_refuses_bad_values():
    pose = spatial.BasePose(1.0, -2.0, 2.5)
    back = spatial.BasePose.from_transform(pose.T_world_base)
    np.testing.assert_allclose(back.as_array(), [1.0, -2.0, 2.5], atol=1e-12)
    assert spatial.BasePose.from_array([1, 2, 3]) == spatial.BasePose(1.0, 2.0, 3.0)
    with pytest.raises(InvalidInput, match="yaw"):
        spatial.BasePose(0.0, 0.0, float("nan"))
    with pytest.raises(InvalidInput, match="start"):
        spatial.BasePose.from_array([1, 2], name="start")
    assert spatial.BasePose.from_value(pose) is pose
    assert spatial.BasePose.from_value(np.array([1.0, -2.0, 2.5])) == pose
    with pytest.raises(InvalidInput, match="pose0"):
        spatial.BasePose.from_value((1.0, 2.0), "pose0")


def test_cross_and_pose_error_agree_with_numpy_and_the_batch_form():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(spatial.cross(a, b), np.cross(a, b), atol=1e-12)
    Ts = spatial.planar_transforms(rng.uniform(-1, 1, (2, 3)))
    dp, dr = spatial.pose_errors(Ts[0], Ts[1])
    assert spatial.pose_error(Ts[0], Ts[1]) == pytest.approx((float(dp), float(dr)))

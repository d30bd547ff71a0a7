"""The built-in CoCoA model and the generic loader."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cocoa_db.errors import CocoaError, InvalidInput, RobotModelError
from cocoa_db.robot import load_robot

# eq. 2.1-2.2 of the thesis, in metres: written out here, not read from the model
L1, L3, L5, L6, L7, L8 = 0.260, 0.552, 0.396, 0.067, 0.042, 0.140


def Ry(a):
    return Rotation.from_euler("y", a).as_matrix()


def Rz(a):
    return Rotation.from_euler("z", a).as_matrix()


def test_25_active_dof_and_groups(robot):
    assert robot.nv == 25
    sizes = {g: len(robot.group_joint_names(g)) for g in robot.group_names}
    assert sizes == {"base": 8, "torso": 1, "left_arm": 7, "right_arm": 7, "left_gripper": 1, "right_gripper": 1}
    assert set(robot.manipulator_names) == {"left_arm", "right_arm"}


@pytest.mark.parametrize(
    "q, p_expected, R_expected",
    [
        # arm straight forward
        (np.zeros(7), [L3 + L5 + L6 + L7 + L8, 0, L1], np.eye(3)),
        # shoulder pitch +90 deg: the straight arm hangs down
        ([0, np.pi / 2, 0, 0, 0, 0, 0], [0, 0, L1 - (L3 + L5 + L6 + L7 + L8)], Ry(np.pi / 2)),
        # yaw +90 deg (upper arm along +y), elbow -90 deg (forearm up)
        ([np.pi / 2, 0, 0, -np.pi / 2, 0, 0, 0], [0, L3, L1 + L5 + L6 + L7 + L8], Rz(np.pi / 2) @ Ry(-np.pi / 2)),
    ],
)
def test_fk_matches_hand_computed_pose(left_arm, q, p_expected, R_expected):
    T = left_arm.fk(np.array(q))
    np.testing.assert_allclose(T[:3, 3], p_expected, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], R_expected, atol=1e-12)


def test_fk_agrees_with_pinocchio_and_batch_matches_loop(robot, left_arm):
    rng = np.random.default_rng(0)
    qs = rng.uniform(left_arm.lower, left_arm.upper, size=(20, 7))
    batch = left_arm.fk(qs)
    for q, T in zip(qs, batch):
        np.testing.assert_allclose(left_arm.fk(q), T, atol=1e-12)
        full = left_arm.full_configuration(q)
        T_root_base, T_root_tool = robot.frame_poses(full, [left_arm.base_frame, left_arm.tool_frame])
        np.testing.assert_allclose(np.linalg.inv(T_root_base) @ T_root_tool, T, atol=1e-10)
    assert left_arm.fk(qs.reshape(4, 5, 7)).shape == (4, 5, 4, 4)


def test_reach_from_shoulder_equals_chain_length(left_arm):
    expected = L3 + L5 + L6 + L7 + L8
    assert left_arm.reach() == pytest.approx(expected, abs=1e-12)
    shoulder = left_arm.shoulder_point()
    np.testing.assert_allclose(shoulder, [0, 0, L1], atol=1e-12)
    rng = np.random.default_rng(1)
    qs = rng.uniform(left_arm.lower, left_arm.upper, size=(5000, 7))
    d = np.linalg.norm(left_arm.fk(qs)[:, :3, 3] - shoulder, axis=1)
    assert d.max() <= expected + 1e-12
    assert np.linalg.norm(left_arm.fk(np.zeros(7))[:3, 3] - shoulder) == pytest.approx(expected)


def test_thesis_limits_and_mounting(robot, left_arm):
    deg = np.degrees
    np.testing.assert_allclose(deg(left_arm.lower), [-180, -90, -180, -135, -180, -90, -90])
    np.testing.assert_allclose(deg(left_arm.upper), [180, 90, 180, 45, 180, 90, 90])
    np.testing.assert_allclose(left_arm.velocity_limit, 2.0)
    k = robot.active_joint_names.index("torso_lift")
    assert (robot.lower[k], robot.upper[k]) == pytest.approx((0.53, 0.93))
    g = robot.active_joint_names.index("left_gripper")
    assert deg(robot.upper[g]) == pytest.approx(60) and deg(robot.lower[g]) == pytest.approx(-60)
    summary = robot.summary()
    assert summary["shoulder_distance_m"] == pytest.approx(0.54)
    assert summary["torso_stroke_m"] == pytest.approx(0.40)


def test_generic_small_arm_loads(small_robot):
    arm = small_robot.manipulator("arm")
    assert arm.dof == 6 and small_robot.nv == 6
    assert arm.shoulder_point() is None  # j1, j2 offset: the axes do not meet
    q = np.array([0.3, -0.4, 0.8, 0.1, -0.7, 0.5])
    T_root_base, T_root_tool = small_robot.frame_poses(q, [arm.base_frame, arm.tool_frame])
    np.testing.assert_allclose(arm.fk(q), np.linalg.inv(T_root_base) @ T_root_tool, atol=1e-12)


@pytest.mark.parametrize(
    "call, argument",
    [
        (lambda r: r.manipulator("left_arm").fk(np.zeros((3, 6))), "qs"),
        (lambda r: r.manipulator("left_arm").fk(np.full(7, np.nan)), "qs"),
        (lambda r: r.manipulator("left_leg"), "manipulator"),
        (lambda r: r.to_pinocchio(np.zeros(24)), "qs"),
    ],
)
def test_bad_input_raises_typed_error_naming_argument(robot, call, argument):
    with pytest.raises(InvalidInput, match=argument):
        call(robot)


def test_missing_urdf_raises_robot_model_error(tmp_path):
    with pytest.raises(RobotModelError, match="urdf"):
        load_robot(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    (tmp_path / "bad.srdf").write_text("<robot name='x'/>")
    with pytest.raises(CocoaError, match="urdf"):
        load_robot(bad)

"""Numeric IK: any chain, limits respected, checked by FK."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cocoa_db.errors import InvalidInput
from cocoa_db.ik import NumericIK
from cocoa_db.ik.numeric import ChainKinematics, rotation_logs


def rot_err(Ra, Rb):
    d = np.sqrt(np.sum((Ra - Rb) ** 2, axis=(-2, -1)))
    return 2 * np.arcsin(np.clip(d / math.sqrt(8), 0, 1))


def check(arm, res, T, tol=1e-8):
    Tq = arm.fk(res.q)
    dp = np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)
    dr = rot_err(Tq[..., :3, :3], T[:, None, :3, :3])
    assert np.all(dp[res.valid] < tol) and np.all(dr[res.valid] < tol)
    assert np.all(arm.check_limits(res.q[res.valid]))
    assert np.all(np.isfinite(res.q))


def test_small_arm_success(small_robot):
    """The 6-DoF test arm with a non-spherical wrist: >= 99.5% of reachable poses solved (numeric
    asked for: auto now gives it the closed form, as its three parallel axes are UR's family)."""
    arm = small_robot.manipulator("arm")
    ik = arm.ik(kind="numeric")
    assert isinstance(ik, NumericIK)
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.lower, arm.upper, size=(400, arm.dof))
    T = arm.fk(q)
    res = ik.solve(T)
    check(arm, res, T)
    assert res.found.mean() >= 0.995


def test_left_arm_numeric(left_arm):
    ik = left_arm.ik(kind="numeric", max_solutions=3)
    rng = np.random.default_rng(1)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(150, 7))
    T = left_arm.fk(q)
    res = ik.solve(T)
    check(left_arm, res, T)
    assert res.found.mean() >= 0.99
    assert res.valid.sum(-1).max() <= 3
    for i in range(len(T)):        # distinct solutions
        s = res.solutions(i)
        d = np.abs(np.mod(s[:, None] - s[None] + np.pi, 2 * np.pi) - np.pi).max(-1)
        assert np.all(d[~np.eye(len(s), dtype=bool)] > 1e-4)


def test_held_free_joint_and_ik_types(left_arm):
    rng = np.random.default_rng(2)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(60, 7))
    T = left_arm.fk(q)
    ik = left_arm.ik(kind="numeric", free_index=0)
    res = ik.solve(T, free_values=q[:, :1])
    check(left_arm, res, T)
    assert res.found.mean() >= 0.95
    assert np.all(res.q[res.valid][:, 0] == q[np.nonzero(res.valid)[0], 0])
    tr = left_arm.ik(kind="numeric", ik_type="Translation3D")
    res = tr.solve(T[:, :3, 3])
    Tq = left_arm.fk(res.q)
    assert res.found.all()
    assert np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)[res.valid].max() < 1e-8
    ro = left_arm.ik(kind="numeric", ik_type="Rotation3D")
    res = ro.solve(T[:, :3, :3])
    assert res.found.all()
    assert rot_err(left_arm.fk(res.q)[..., :3, :3], T[:, None, :3, :3])[res.valid].max() < 1e-8


def test_invalid_inputs(left_arm):
    ik = left_arm.ik(kind="numeric")
    bad = np.eye(4)
    bad[:3, :3] *= 1.1
    with pytest.raises(InvalidInput):
        ik.solve(bad[None])
    with pytest.raises(InvalidInput, match="finite"):
        ik.solve(np.full((1, 4, 4), np.nan))
    with pytest.raises(InvalidInput, match="shape"):
        ik.solve(np.zeros((2, 4)))
    with pytest.raises(InvalidInput, match="free_index"):
        ik.solve(np.eye(4)[None], free_values=[0.0])
    with pytest.raises(InvalidInput, match="seeds"):
        left_arm.ik(kind="numeric", seeds=0)


def test_chain_kinematics_and_logs(left_arm):
    rng = np.random.default_rng(3)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(50, 7))
    R, p, J = ChainKinematics(left_arm.chain).fk_jacobian(q)
    T = left_arm.fk(q)
    np.testing.assert_allclose(R, T[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(p, T[:, :3, 3], atol=1e-12)
    # Jacobian against central differences of the manipulator's FK
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        dp = (left_arm.fk(q + dq)[:, :3, 3] - left_arm.fk(q - dq)[:, :3, 3]) / (2 * h)
        np.testing.assert_allclose(J[:, :3, j], dp, atol=1e-6)
    Rs = Rotation.random(200, random_state=4)
    rv = Rs.as_rotvec()
    np.testing.assert_allclose(rotation_logs(Rs.as_matrix()), rv, atol=1e-9)
    near_pi = Rotation.from_rotvec(np.array([[0, 0, np.pi - 1e-9], [np.pi, 0, 0]])).as_matrix()
    out = rotation_logs(near_pi)
    assert np.allclose(np.linalg.norm(out, axis=1), [np.pi - 1e-9, np.pi], atol=1e-7)


def test_single_call_path_pinocchio(left_arm, small_robot):
    """solve_one (Transform6D, no free value) iterates with pinocchio's FK and Jacobian of the
    chain alone: that model's FK equals the manipulator's, its solutions are exact by FK and
    within limits, and a warm start at the answer returns it."""
    from cocoa_db.ik.numeric import PinocchioChain

    for arm in (left_arm, small_robot.manipulator("arm")):
        rng = np.random.default_rng(9)
        q = rng.uniform(arm.lower, arm.upper, size=(25, arm.dof))
        T = arm.fk(q)
        pc = PinocchioChain(arm.chain)
        R, p, J = pc.fk_jacobian(q[0])
        np.testing.assert_allclose(R, T[0, :3, :3], atol=1e-12)
        np.testing.assert_allclose(p, T[0, :3, 3], atol=1e-12)
        _, _, J_np = ChainKinematics(arm.chain).fk_jacobian(q[:1])
        np.testing.assert_allclose(J, J_np[0], atol=1e-12)
        num = NumericIK(arm)
        for i in range(len(T)):
            sol = num.solve_one(T[i])
            assert sol.shape == (1, arm.dof)
            Tq = arm.fk(sol[0])
            assert np.abs(Tq - T[i]).max() < 1e-8 and arm.check_limits(sol)[0]
        warm = num.solve_one(T[3], q_ref=q[3])
        assert np.abs(warm[0] - q[3]).max() < 1e-6


def test_skewed_arm_no_family_single_calls():
    """A 6R chain with skewed axes and offsets (tests/data/skew_arm.urdf) is outside every
    closed-form family, so ``auto`` gives the numeric solver; its single calls solve >= 99.5% of
    reachable poses, each exact by FK and within the limits (issue 15's chain; its speed
    against TRAC-IK is in ``benchmarks/ik.py --latency``)."""
    from pathlib import Path

    from cocoa_db.errors import RobotModelError
    from cocoa_db.robot import load_robot

    data = Path(__file__).resolve().parent / "data"
    arm = load_robot(data / "skew_arm.urdf", data / "skew_arm.srdf").manipulator("arm")
    with pytest.raises(RobotModelError, match="no family fits"):
        arm.ik(kind="analytic")
    ik = arm.ik()
    assert isinstance(ik, NumericIK)
    rng = np.random.default_rng(12)
    q = rng.uniform(arm.lower, arm.upper, size=(200, arm.dof))
    T = arm.fk(q)
    solved = 0
    for i in range(len(T)):
        sol = ik.solve_one(T[i])
        assert len(sol) <= 1
        if len(sol):
            assert np.abs(arm.fk(sol[0]) - T[i]).max() < 1e-8 and arm.check_limits(sol)[0]
            solved += 1
    assert solved / len(T) >= 0.995

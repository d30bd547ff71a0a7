"""Analytic IK: structure read from the model, all solutions, checked by FK (never by the
solver's own intermediate values)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik import AnalyticIK, DecompositionIK, IKResult, NumericIK, make_solver
from cocoa_db.robot import load_robot

TOL = 1e-9  # m and rad: what a closed-form solution must meet

# CoCoA's left arm, written out from the thesis (Chapter 2, link lengths; Fig. 4.1 mounting), not read from the model
SHOULDER_N = np.array([0.0, 0.0, 0.26])
UPPER_ARM, FOREARM, R_TO_TOOL = 0.552, 0.463, 0.182


def rot_err(Ra, Rb):
    """Angle between rotations, accurate near 0 (arccos of the trace is not)."""
    d = np.sqrt(np.sum((np.asarray(Ra) - np.asarray(Rb)) ** 2, axis=(-2, -1)))
    return 2 * np.arcsin(np.clip(d / math.sqrt(8), 0, 1))


def fk_errors(arm, q, T):
    Tq = arm.fk(q)
    return np.linalg.norm(Tq[..., :3, 3] - T[..., :3, 3], axis=-1), rot_err(Tq[..., :3, :3], T[..., :3, :3])


def wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


@pytest.fixture(scope="module")
def ik(left_arm):
    return left_arm.ik()


@pytest.fixture(scope="module")
def ik_nolim(left_arm):
    return left_arm.ik(check_limits=False)


def test_auto_picks_the_solver_from_the_structure(left_arm, small_robot):
    assert isinstance(left_arm.ik(), AnalyticIK)
    assert isinstance(left_arm.ik(kind="numeric"), NumericIK)
    small = small_robot.manipulator("arm")   # three parallel axes, last two meeting: UR's family
    assert isinstance(small.ik(), DecompositionIK) and small.ik().family.name == "three_parallel"
    assert isinstance(small.ik(ik_type="Translation3D"), NumericIK)   # decomposition places whole poses only
    with pytest.raises(RobotModelError, match="not spherical.*Transform6D only"):
        small.ik(kind="analytic", ik_type="Rotation3D")
    with pytest.raises(InvalidInput, match="kind"):
        make_solver(left_arm, kind="closed")
    with pytest.raises(InvalidInput, match="bogus"):
        make_solver(left_arm, bogus=1)
    with pytest.raises(RobotModelError, match="free joint"):
        left_arm.ik(kind="analytic", free_index=1)
    with pytest.raises(RobotModelError, match="free"):
        left_arm.ik(kind="analytic", free_index=3)


def test_structure_is_read_from_the_model(ik):
    s = ik.structure
    assert s.free_index == 0 and s.pair == (1, 2) and s.elbow == 3 and s.wrist == (4, 5, 6)
    np.testing.assert_allclose(s.shoulder_point, SHOULDER_N, atol=1e-12)
    np.testing.assert_allclose(s.wrist_point, SHOULDER_N + [UPPER_ARM + FOREARM, 0, 0], atol=1e-12)
    assert s.parameters["upper_arm_m"] == pytest.approx(UPPER_ARM)
    assert s.parameters["forearm_m"] == pytest.approx(FOREARM)
    assert s.parameters["tool_offset_m"] == pytest.approx(R_TO_TOOL)


def test_free_grid(ik, left_arm):
    g = ik.free_grid()
    assert len(g) == 63 and np.all(np.diff(g) == pytest.approx(0.1))
    assert np.any(g == 0.0)                                   # the home value is on the grid
    assert g[0] >= left_arm.lower[0] and g[-1] <= left_arm.upper[0]
    assert g[0] - left_arm.lower[0] < 0.1 and left_arm.upper[0] - g[-1] < 0.1
    d = np.abs(wrapped(g[:, None] - g[None]))
    assert np.all(d[~np.eye(len(g), dtype=bool)] > 0.05)   # no angle twice modulo 2 pi


def _sampled_found(arm, sols, q_true, T):
    """The sampled configuration is a returned solution, or reached from one along an exact
    self-motion (checked by FK)."""
    from cocoa_db.generators.ik import reached_by_self_motion

    if len(sols) == 0:
        return False
    if np.any(np.abs(wrapped(sols - q_true)).max(axis=1) <= 1e-6):
        return True
    hit = reached_by_self_motion(arm, "Transform6D", sols, np.broadcast_to(q_true, sols.shape),
                                 np.broadcast_to(T, (len(sols), 4, 4)), [0], 1e-6)
    return bool(hit.any())


def test_random_configurations_all_solutions_checked_by_fk(left_arm, ik):
    rng = np.random.default_rng(3)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(400, 7))
    T = left_arm.fk(q)
    res = ik.solve(T, free_values=q[:, :1])
    assert isinstance(res, IKResult) and res.q.shape[:2] == res.valid.shape and res.q.shape[2] == 7
    assert np.all(np.isfinite(res.q))
    assert np.all(res.found)
    dp, dr = fk_errors(left_arm, res.q, T[:, None])
    assert np.all(dp[res.valid] < TOL) and np.all(dr[res.valid] < TOL)
    assert np.all(left_arm.check_limits(res.q[res.valid]))
    assert np.all(res.q[res.valid][:, 0] == q[np.nonzero(res.valid)[0], 0])   # the free joint as given
    assert np.all(res.free_values[res.valid] == res.q[res.valid][:, 0])
    assert np.all(res.q[~res.valid] == 0)
    for i in range(len(q)):
        sols = res.solutions(i)
        assert len(sols) <= 8
        d = np.abs(wrapped(sols[:, None] - sols[None])).max(axis=-1)
        assert np.all(d[~np.eye(len(sols), dtype=bool)] > 1e-6)            # deduplicated
        assert _sampled_found(left_arm, sols, q[i], T[i])


def test_eight_solutions_without_limits(left_arm, ik_nolim):
    """A generic pose has 8 solutions per free value when the limits are ignored."""
    q = np.array([0.3, 0.4, -0.7, -1.1, 0.5, 0.6, -0.4])
    T = left_arm.fk(q)
    sols = ik_nolim.solve_one(T, free_values=[0.3])
    assert sols.shape == (8, 7)
    dp, dr = fk_errors(left_arm, sols, T)
    assert dp.max() < TOL and dr.max() < TOL
    assert np.any(np.abs(wrapped(sols - q)).max(axis=1) < 1e-9)


def test_agrees_with_pinocchio_fk(robot, left_arm, ik):
    """Solutions put pinocchio's tool frame on the target (a second, independent FK)."""
    rng = np.random.default_rng(5)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(5, 7))
    for qi in q:
        full = left_arm.full_configuration(qi)
        T_world_base, T_world_tool = robot.frame_poses(full, [left_arm.base_frame, left_arm.tool_frame])
        T = np.linalg.inv(T_world_base) @ T_world_tool
        for s in ik.solve_one(T):
            Ts = np.linalg.inv(T_world_base) @ robot.frame_poses(left_arm.full_configuration(s), [left_arm.tool_frame])[0]
            assert np.abs(Ts - T).max() < 1e-8


DEGENERATE = st.sampled_from([0.0, math.pi / 2, -math.pi / 2])


@st.composite
def configurations(draw):
    """Random configurations within limits, each joint with probability 1/3 at -pi/2, 0 or
    pi/2 (clamped to the limits): straight elbow (q4 = 0), wrist pitch 0 or at +-pi/2 (axes
    5 and 7 in line), shoulder pitch +-pi/2 (axes 1 and 3 in line)."""
    arm_lo = np.array([-math.pi, -math.pi / 2, -math.pi, -3 * math.pi / 4, -math.pi, -math.pi / 2, -math.pi / 2])
    arm_hi = np.array([math.pi, math.pi / 2, math.pi, math.pi / 4, math.pi, math.pi / 2, math.pi / 2])
    q = []
    for j in range(7):
        if draw(st.integers(0, 2)) == 0:
            v = draw(DEGENERATE)
        else:
            v = draw(st.floats(float(arm_lo[j]), float(arm_hi[j]), allow_nan=False))
        q.append(float(np.clip(v, arm_lo[j], arm_hi[j])))
    return np.array(q)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(configurations())
def test_property_random_and_degenerate_configurations(left_arm, ik, q):
    q = np.clip(q, left_arm.lower, left_arm.upper)  # the model's limits are pi rounded to 8 decimals
    T = left_arm.fk(q)
    sols = ik.solve_one(T, free_values=[q[0]])
    assert np.all(np.isfinite(sols))
    assert len(sols) >= 1
    dp, dr = fk_errors(left_arm, sols, T)
    assert dp.max() < 1e-8 and dr.max() < 1e-8
    assert np.all(left_arm.check_limits(sols))
    assert _sampled_found(left_arm, sols, q, T)


@pytest.mark.parametrize("q4", [0.625, 0.56725208, 0.3, 1e-9])
def test_double_root_at_a_joint_limit(left_arm, ik, q4):
    """Shoulder pitch at its limit pi/2 is also subproblem 2's double root, and the wrist is
    straight (axes 5 and 7 in line): rounding split the root by ~1.5e-8 rad and both halves
    fell outside a limit. Written out because hypothesis only draws it when other test
    modules' constants (0.625) are in its pool."""
    q = np.clip(np.array([0.0, math.pi / 2, math.pi / 2, q4, 0.0, 0.0, math.pi / 2]), left_arm.lower, left_arm.upper)
    T = left_arm.fk(q)
    sols = ik.solve_one(T, free_values=[q[0]])
    assert len(sols) >= 1
    dp, dr = fk_errors(left_arm, sols, T)
    assert dp.max() < 1e-8 and dr.max() < 1e-8   # as the property test: the model's pi is rounded to 1e-8
    assert np.all(left_arm.check_limits(sols))
    assert _sampled_found(left_arm, sols, q, T)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(-1.6, 1.6), st.floats(-1.6, 1.6), st.floats(-0.6, 1.9),
       st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_property_random_poses(left_arm, ik, x, y, z, a, b, c):
    """Any pose (reachable or not): what is returned is exact; nothing is NaN."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [a, b, c]).as_matrix()
    T[:3, 3] = [x, y, z]
    res = ik.solve(T[None])
    assert np.all(np.isfinite(res.q))
    sols = res.solutions(0)
    if len(sols):
        dp, dr = fk_errors(left_arm, sols, T)
        assert dp.max() < 1e-8 and dr.max() < 1e-8
    assert ik.count_solutions(T[None])[0] == len(sols)


def test_unreachable_pose_returns_nothing(ik):
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.0]
    res = ik.solve(np.stack([T, T]))
    assert res.q.shape == (2, 0, 7) and not res.found.any()
    assert ik.solve_one(T).shape == (0, 7)
    assert ik.count_solutions(T[None]).tolist() == [0]


def test_batch_equals_loop_and_count_equals_solve(left_arm, ik):
    rng = np.random.default_rng(11)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(30, 7))
    T = left_arm.fk(q)
    res = ik.solve(T)
    for i in range(len(T)):
        one = ik.solve_one(T[i])
        batch = res.solutions(i)
        assert one.shape == batch.shape
        key = lambda a: np.round(a, 9).tolist()   # noqa: E731
        assert sorted(key(one)) == sorted(key(batch))
    # count_solutions is solve(...).valid.sum(-1): reachable, random and per-pose free values
    from cocoa_db.spatial import random_rotations

    Tr = np.tile(np.eye(4), (300, 1, 1))
    Tr[:, :3, :3] = random_rotations(300, rng)
    Tr[:, :3, 3] = rng.uniform(-1.3, 1.3, size=(300, 3))
    for Ts in (T, Tr):
        assert np.array_equal(ik.count_solutions(Ts), ik.solve(Ts).valid.sum(-1))
    fv = rng.uniform(-3, 3, size=(30, 4))
    assert np.array_equal(ik.count_solutions(T, free_values=fv), ik.solve(T, free_values=fv).valid.sum(-1))
    small_chunks = AnalyticIK(left_arm, type(ik.config)(chunk_poses=7))
    assert np.array_equal(small_chunks.count_solutions(Tr), ik.count_solutions(Tr))



@pytest.mark.parametrize("free_index", [0, 2])
def test_shoulder_screen_keeps_every_pair_with_a_root(left_arm, free_index):
    """count_solutions' screen of the (elbow row x free value) product (AnalyticIK._shoulder_exists)
    keeps every pair whose shoulder subproblem 2 has a root by the exact test, including
    tangencies (shoulder pitch at its +-pi/2 limit, at the pose's own free value) and straight
    elbows, and drops the rest but for a margin."""
    from cocoa_db.ik import _vec as V
    from cocoa_db.ik.analytic import _sp2_exists

    solver = left_arm.ik(free_index=free_index)
    rng = np.random.default_rng(11)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(400, 7))
    q[:100, 1] = np.where(np.arange(100) % 2 == 0, np.pi / 2, -np.pi / 2)   # tangent
    q[100:150, 3] = 0.0                                                     # straight elbow
    T = left_arm.fk(q)
    T[200:, :3, 3] += rng.normal(0.0, 0.2, size=(200, 3))                   # many without a root
    fi = solver.free_index
    for fv in (solver.free_grid(), q[:, fi:fi + 1], np.concatenate([q[:, fi:fi + 1], rng.uniform(-3, 3, (400, 6))], 1)):
        W, _ = solver._position_target(T, None)
        elbow = solver._elbow_stage(W, None)
        free = solver._free_values(fv)
        c_e, c_pose, c_key = solver._candidates(elbow.pose, free)
        p, qv = solver._shoulder_vectors(W, elbow, free, c_e, c_pose, c_key)
        sh = solver._sh
        Q1 = V.dot(sh["w1"], qv)
        _, exact = _sp2_exists(sh, V.dot(sh["w2"], p), Q1, V.perp2(sh["w1"], qv, Q1), V.norm2(qv))
        F = free.count
        if free.shared:
            cos, sin, col = free.cos[None, :], free.sin[None, :], c_key
        else:
            keys = elbow.pose[:, None] * F + np.arange(F)
            cos, sin, col = free.cos[keys], free.sin[keys], c_key - c_pose * F
        screen = np.broadcast_to(solver._shoulder_exists(elbow, cos, sin), (len(elbow.pose), F))[c_e, col]
        assert exact.sum() > 50
        assert not np.any(exact & ~screen)
        assert screen.sum() <= exact.sum() + 0.01 * len(screen)

def test_free_joint_three(left_arm):
    """The upper-arm roll as the free joint (structure check: axes 1 and 2 meet at N)."""
    ik3 = left_arm.ik(free_index=2)
    assert ik3.structure.pair == (0, 1)
    rng = np.random.default_rng(2)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(50, 7))
    T = left_arm.fk(q)
    res = ik3.solve(T, free_values=q[:, 2:3])
    assert res.found.all()
    dp, dr = fk_errors(left_arm, res.q, T[:, None])
    assert dp[res.valid].max() < TOL and dr[res.valid].max() < TOL
    assert np.all(res.q[res.valid][:, 2] == res.free_values[res.valid])


def test_translation3d_and_rotation3d(left_arm):
    rng = np.random.default_rng(4)
    q = rng.uniform(left_arm.lower, left_arm.upper, size=(100, 7))
    T = left_arm.fk(q)
    tr = left_arm.ik(ik_type="Translation3D")
    res = tr.solve(T[:, :3, 3], free_values=q[:, :1], q_ref=q)
    assert res.found.all() and res.valid.sum(-1).max() <= 4
    Tq = left_arm.fk(res.q)
    assert np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)[res.valid].max() < TOL
    assert np.all(res.q[res.valid][:, 4:] == np.repeat(q[:, 4:], res.valid.sum(-1), axis=0))
    ro = left_arm.ik(ik_type="Rotation3D")
    res = ro.solve(T[:, :3, :3], free_values=q[:, :1], q_ref=q)
    assert res.found.all() and res.valid.sum(-1).max() <= 2
    Tq = left_arm.fk(res.q)
    assert rot_err(Tq[..., :3, :3], T[:, None, :3, :3])[res.valid].max() < TOL
    assert np.all(res.q[res.valid][:, 1:4] == np.repeat(q[:, 1:4], res.valid.sum(-1), axis=0))


def test_invalid_inputs(ik):
    T = np.eye(4)
    bad = T.copy()
    bad[0, 1] = 0.1                            # not orthonormal
    with pytest.raises(InvalidInput, match="orthonormal"):
        ik.solve(bad[None])
    nan = T.copy()
    nan[0, 3] = np.nan
    with pytest.raises(InvalidInput, match="finite"):
        ik.solve(nan[None])
    with pytest.raises(InvalidInput, match="shape"):
        ik.solve(np.zeros((3, 3, 4)))
    with pytest.raises(InvalidInput, match="shape"):
        ik.solve_one(np.zeros((2, 4, 4)))
    with pytest.raises(InvalidInput, match="free_values"):
        ik.solve(np.stack([T, T]), free_values=np.zeros((3, 2)))
    with pytest.raises(InvalidInput, match="q_ref"):
        ik.solve(T[None], q_ref=np.zeros(5))
    with pytest.raises(InvalidInput, match="free_inc"):
        make_solver(ik.manipulator, free_inc=-0.1)


# ----- a different arm, written as URDF here: the solver must follow the model -----------------
def _srs_urdf(tmp, name, wrist_offset=0.0, n=7):
    """An S-R-S arm with tilted joint frames, non-coordinate axes and other lengths."""
    joints = [
        ("j1", "0 0 0.1", "0.1 -0.2 0.3", "0 0 1"),
        ("j2", "0 0 0.3", "0.3 0 0", "0 1 0"),
        ("j3", "0 0 0", "0 0 0.4", "0.6 0 0.8"),
        ("j4", "0.40 0 0", "0 0.2 0", "0 1 0"),
        ("j5", "0 0 0", "0 0 0", "1 0 0"),
        ("j6", f"0.35 {wrist_offset} 0", "0 0 0.3", "0 1 0"),
        ("j7", "0 0 0", "0 0 0", "0 0 1"),
    ]
    if n == 6:
        joints = [joints[0]] + joints[2:]
        joints[1] = ("j3", "0 0 0.3", "0 0 0.4", "0.6 0 0.8")
    links = ["base"] + [f"l{k + 1}" for k in range(len(joints))] + ["tip"]
    xml = [f'<robot name="{name}">'] + [f'<link name="{lk}"/>' for lk in links]
    for k, (jn, xyz, rpy, axis) in enumerate(joints):
        xml.append(f'<joint name="{jn}" type="revolute"><parent link="{links[k]}"/><child link="{links[k + 1]}"/>'
                   f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
                   f'<limit lower="-3.0" upper="3.0" effort="1" velocity="1"/></joint>')
    xml.append(f'<joint name="flange" type="fixed"><parent link="{links[-2]}"/><child link="tip"/>'
               f'<origin xyz="0.1 0.02 0.05" rpy="0.2 0 0.1"/></joint></robot>')
    (tmp / f"{name}.urdf").write_text("\n".join(xml))
    (tmp / f"{name}.srdf").write_text(
        f'<robot name="{name}"><group name="arm"><chain base_link="base" tip_link="tip"/></group></robot>')
    return load_robot(tmp / f"{name}.urdf", tmp / f"{name}.srdf").manipulator("arm")


@pytest.mark.parametrize("n", [7, 6])
def test_other_srs_arm_from_its_urdf(tmp_path, n):
    arm = _srs_urdf(tmp_path, f"srs{n}", n=n)
    ik = arm.ik()
    assert isinstance(ik, AnalyticIK)
    rng = np.random.default_rng(8)
    q = rng.uniform(arm.lower, arm.upper, size=(200, n))
    T = arm.fk(q)
    res = ik.solve(T, free_values=q[:, :1] if n == 7 else None)
    assert res.found.all()
    dp, dr = fk_errors(arm, res.q, T[:, None])
    assert dp[res.valid].max() < TOL and dr[res.valid].max() < TOL
    hit = np.any(res.valid & (np.abs(wrapped(res.q - q[:, None])).max(axis=-1) < 1e-6), axis=1)
    assert hit.mean() > 0.99
    assert np.array_equal(ik.count_solutions(T), ik.solve(T).valid.sum(-1))


def test_wrist_offset_is_solved_with_the_last_joint_free(tmp_path):
    """An offset wrist is not S-R-S, but with joint 7 free the rest is a spherical shoulder."""
    arm = _srs_urdf(tmp_path, "offset", wrist_offset=0.02)
    with pytest.raises(RobotModelError, match="spherical"):
        AnalyticIK(arm)
    ik = arm.ik()
    assert isinstance(ik, DecompositionIK) and ik.free_index == 6 and ik.family.reversed
    rng = np.random.default_rng(9)
    q = rng.uniform(arm.lower, arm.upper, size=(200, 7))
    T = arm.fk(q)
    res = ik.solve(T, free_values=q[:, 6:])
    dp, dr = fk_errors(arm, res.q, T[:, None])
    assert res.found.all() and dp[res.valid].max() < TOL and dr[res.valid].max() < TOL
    hit = np.any(res.valid & (np.abs(wrapped(res.q - q[:, None])).max(axis=-1) < 1e-6), axis=1)
    assert hit.mean() > 0.99


@pytest.mark.parametrize("free_index,limits", [(0, True), (0, False), (2, True)])
def test_lean_single_call_equals_batch(left_arm, free_index, limits):
    """solve_one with the free value given takes the float path (ik.lean) and returns the batched
    solver's solutions: same count, same configurations (modulo 2 pi; a clipped +-pi limit may
    land on either side), exact by FK; self-motions go to the batched path."""
    from cocoa_db.generators.ik import sample_configurations

    ik = left_arm.ik(free_index=free_index, check_limits=limits)
    rng = np.random.default_rng(21)
    q = np.concatenate([rng.uniform(left_arm.lower, left_arm.upper, size=(150, 7)),
                        sample_configurations(left_arm.lower, left_arm.upper, 150, rng)])
    T = left_arm.fk(q)
    lean_calls = 0
    for i in range(len(q)):
        v = q[i, free_index]
        lean = ik._lean_one(T[i], v, None)
        one = ik.solve_one(T[i], free_values=v)
        ref = ik.solve(T[i][None], free_values=[v]).solutions(0)
        assert one.shape == ref.shape
        if lean is None:
            continue
        lean_calls += 1
        assert lean.shape == ref.shape
        if len(ref):
            d = np.abs(wrapped(lean[:, None] - ref[None])).max(axis=-1)
            assert d.min(axis=0).max() < 1e-8 and d.min(axis=1).max() < 1e-8
            dp, dr = fk_errors(left_arm, lean, T[i])
            assert dp.max() < 1e-8 and dr.max() < 1e-8
    assert lean_calls > 0.9 * len(q)


def test_solve_without_free_values_finds_every_iktest_pose(left_arm):
    """IKTest samples (joints on their limits, straight elbows: the workable free-joint range is
    often a point or falls between grid values) are all solved by solve(T) with no free value,
    though the grid alone misses some; every added solution exact by FK and within limits."""
    from cocoa_db.generators.ik import sample_configurations

    q = sample_configurations(left_arm.lower, left_arm.upper, 400, np.random.default_rng(8))
    T = left_arm.fk(q)
    grid_only = left_arm.ik(free_search=False).solve(T)
    assert (~grid_only.found).sum() >= 10
    ik = left_arm.ik()
    res = ik.solve(T)
    assert res.found.all()
    dp, dr = fk_errors(left_arm, res.q, T[:, None])
    assert dp[res.valid].max() < 1e-8 and dr[res.valid].max() < 1e-8
    assert np.all(left_arm.check_limits(res.q[res.valid]))
    assert np.all(res.free_values[res.valid] == res.q[res.valid][:, 0])
    i = int(np.flatnonzero(~grid_only.found)[0])
    one = ik.solve_one(T[i])
    assert len(one) and np.allclose(np.sort(one, axis=0), np.sort(res.solutions(i), axis=0))
    straight = np.flatnonzero(q[:, 3] == 0.0)   # the free joint is fixed by the wrist centre
    assert len(straight) and res.found[straight].all()

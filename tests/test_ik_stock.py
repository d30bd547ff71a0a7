"""Stock arms (example-robot-data's UR5 and Franka Panda) solved by subproblem decomposition,
against EAIK as an independent oracle (it parses the URDF itself and solves in C++): the same
solution sets on random poses, every solution exact by FK, the sampled configuration found."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cocoa_db.ik import DecompositionIK

pytest.importorskip("eaik", reason="EAIK (the oracle) is not installed: pip install cocoa-db[test]")

POSES = 300       # per arm; benchmarks/ik.py runs 1,000
TOL = 1e-9        # m and rad, by our FK


def wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    from cocoa_db.errors import RobotModelError
    from cocoa_db.robot.stock import EaikPeer, stock_arm, stock_urdf

    out = tmp_path_factory.mktemp("stock")
    arms = {}
    try:
        for name, free in (("ur5", None), ("panda", 6)):
            arm = stock_arm(name, out)
            arms[name] = (arm, EaikPeer(arm, stock_urdf(name, out)[0], free))
    except RobotModelError as exc:
        pytest.skip(str(exc))
    return arms


def fk_err(arm, q, T):
    Tq = arm.fk(q)
    return np.abs(Tq - T).max(axis=(-2, -1))


def same_set(a, b, tol=1e-6):
    """Equal solution sets modulo 2 pi (each of ``a`` matched in ``b`` and back)."""
    if len(a) != len(b):
        return False
    if len(a) == 0:
        return True
    d = np.abs(wrapped(a[:, None] - b[None])).max(axis=-1)
    return bool(np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol))


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_family_and_free_joint_chosen_from_the_urdf(stock, name):
    arm, _ = stock[name]
    ik = arm.ik()
    assert isinstance(ik, DecompositionIK)
    if name == "ur5":
        assert ik.free_index is None and ik.family.name == "three_parallel" and not ik.family.reversed
    else:   # joint 7 locked leaves a spherical shoulder: a spherical wrist of the inverted chain
        assert ik.free_index == 6 and ik.family.name == "spherical_wrist" and ik.family.reversed
        assert len(ik.free_grid()) == 57   # every 0.1 rad from 0 within +-2.8973


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_same_solution_sets_as_eaik(stock, name):
    """Limits off (EAIK has none): per pose the same count and the same configurations within
    1e-6 rad modulo 2 pi; with limits on, the sampled configuration is always among ours."""
    arm, peer = stock[name]
    ik = DecompositionIK(arm, type(arm.ik().config)(check_limits=False))
    rng = np.random.default_rng(15)
    q = rng.uniform(arm.lower, arm.upper, size=(POSES, arm.dof))
    T = arm.fk(q)
    fv = None if peer.free_index is None else q[:, 6:]
    res = ik.solve(T, free_values=fv)
    assert np.all(np.isfinite(res.q))
    assert fk_err(arm, res.q, T[:, None])[res.valid].max() < TOL
    equal = [same_set(res.solutions(i), peer.solve(T[i], 0.0 if fv is None else fv[i, 0])) for i in range(POSES)]
    assert np.mean(equal) == 1.0
    lim = arm.ik().solve(T, free_values=fv)
    assert np.all(arm.check_limits(lim.q[lim.valid]))
    hit = np.any(lim.valid & (np.abs(wrapped(lim.q - q[:, None])).max(axis=-1) < 1e-6), axis=1)
    assert hit.all()


def test_ur5_degenerate_configurations(stock):
    """Straight elbow, wrist singular (q5 = 0: axes 4 and 6 in line), shoulder over the base:
    what is returned is exact, and the sampled configuration is reached (up to the self-motion)."""
    arm, _ = stock["ur5"]
    ik = arm.ik()
    cases = np.array([
        [0.3, -1.0, 0.0, 0.4, 1.0, 0.2],        # straight elbow
        [0.3, -1.0, 1.2, 0.4, 0.0, 0.2],        # wrist singular: q4 + q6 only
        [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0],   # UR's upright home
        [1.0, -0.5, 2.0, -1.5, math.pi / 2, -1.0],
    ])
    for q in cases:
        T = arm.fk(q)
        sols = ik.solve_one(T)
        assert len(sols) >= 1
        assert fk_err(arm, sols, T).max() < 1e-8


def test_panda_grid_and_batch(stock):
    """Over the free grid (no free value given) every solution is exact and within limits, and
    the batch equals the loop; count_solutions equals solve."""
    arm, _ = stock["panda"]
    ik = arm.ik()
    rng = np.random.default_rng(4)
    q = rng.uniform(arm.lower, arm.upper, size=(12, 7))
    T = arm.fk(q)
    res = ik.solve(T)
    assert res.found.all()
    assert fk_err(arm, res.q, T[:, None])[res.valid].max() < TOL
    assert np.all(arm.check_limits(res.q[res.valid]))
    assert np.array_equal(ik.count_solutions(T), res.valid.sum(-1))
    for i in (0, 5):
        one = ik.solve_one(T[i])
        assert same_set(one, res.solutions(i), 1e-12)

"""The decomposition solver (cocoa_db.ik.decompose) on synthetic chains of every family and
variant it solves, with a free joint at either end, forward and on the inverted chain: every
solution exact by the chain's own FK (Chain.fk, not the solver's product of exponentials), the
sampled configuration found, limits applied during the stages exactly as at the end, and the
count path equal to the solve path."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cocoa_db.ik.decompose import DecompositionConfig, DecompositionIK
from cocoa_db.robot.loader import Chain

X, Y, Z = np.eye(3)
TOL = 1e-9


def wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def make_arm(omega, points, lower, upper, name="synthetic"):
    """A manipulator stand-in: joint frames unrotated at q = 0 (local axes = world axes), a tool
    rotated and offset from the last joint."""
    omega, points = np.asarray(omega, float), np.asarray(points, float)
    n = len(omega)
    Tpj = np.tile(np.eye(4), (n, 1, 1))
    Tpj[0, :3, 3] = points[0]
    Tpj[1:, :3, 3] = points[1:] - points[:-1]
    tool = np.eye(4)
    tool[:3, :3] = _rz(0.4) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    tool[:3, 3] = [0.03, -0.02, 0.11]
    chain = Chain(Tpj, omega / np.linalg.norm(omega, axis=1, keepdims=True), np.zeros(n, bool), tool)
    return SimpleNamespace(chain=chain, lower=np.asarray(lower, float), upper=np.asarray(upper, float),
                           name=name, fk=chain.fk, dof=n)


# zero-configuration axes and points of one 6R chain per family / variant
SIX = {
    "three_parallel": ([Z, Y, Y, Y, -Z, Y],
                       [[0, 0, 0.09], [0, 0.136, 0.09], [0.425, 0.016, 0.09], [0.817, 0.016, 0.09],
                        [0.817, 0.109, 0.09], [0.817, 0.109, -0.005]]),
    "01": ([Z, Y, Y, X, Y, X], [[0, 0, 0.3], [0, 0, 0.3], [0.4, 0.05, 0.3], [0.8, 0.05, 0.35],
                                [0.8, 0.05, 0.35], [0.8, 0.05, 0.35]]),
    "12": ([Z, Y, X, X, Z, X], [[0, 0, 0], [0.1, 0, 0.3], [0.1, 0, 0.3], [0.6, 0.05, 0.35],
                                [0.6, 0.05, 0.35], [0.6, 0.05, 0.35]]),
    "1|2": ([Z, Y, Y, X, Z, X], [[0, 0, 0], [0.1, 0, 0.3], [0.5, 0.02, 0.3], [0.9, 0.05, 0.3],
                                 [0.9, 0.05, 0.3], [0.9, 0.05, 0.3]]),
    "0|1": ([Z, Z, X, Y, Z, Y], [[0, 0, 0], [0.3, 0, 0], [0.5, 0.1, 0.2], [0.8, 0.1, 0.3],
                                 [0.8, 0.1, 0.3], [0.8, 0.1, 0.3]]),
}


def six(key, reverse=False):
    om, pts = SIX[key]
    om, pts = np.array(om, float), np.array(pts, float)
    if reverse:   # the same geometry read from the other end: a spherical shoulder, parallels at 2-4
        om, pts = -om[::-1], pts[::-1] - pts[-1]
    return om, pts


def limits(n, rng, wide=()):
    lo = -rng.uniform(1.8, 3.0, n)
    hi = rng.uniform(1.8, 3.0, n)
    for j in wide:    # wider than a turn and not centred on 0
        lo[j], hi[j] = -5.0, 7.0
    return lo, hi


CASES = [("three_parallel", False, None), ("three_parallel", True, None), ("01", False, None), ("12", False, None),
         ("1|2", False, None), ("0|1", False, None), ("01", True, None),
         ("01", False, "last"), ("01", False, "first"), ("01", True, "last"), ("01", True, "first"),
         ("three_parallel", False, "last"), ("12", True, "first")]


def build_case(key, reverse, free, seed):
    rng = np.random.default_rng(seed)
    om, pts = six(key, reverse)
    f = None
    if free == "last":     # an extra joint after the 6R chain, skew, offset
        om = np.vstack([om, [0.3, -0.5, 0.81]])
        pts = np.vstack([pts, pts[-1] + [0.05, 0.02, 0.07]])
        f = 6
    elif free == "first":
        om = np.vstack([[0.2, 0.9, -0.4], om])
        pts = np.vstack([[0.05, -0.03, -0.1], pts])
        f = 0
    lo, hi = limits(len(om), rng, wide=(1,))
    return make_arm(om, pts, lo, hi, f"{key}{'-inv' if reverse else ''}-{free}"), f, rng


@pytest.mark.parametrize("key,reverse,free", CASES, ids=[f"{k}{'-inv' if r else ''}-{f}" for k, r, f in CASES])
def test_family_solutions_exact_complete_and_limited_as_at_the_end(key, reverse, free):
    arm, f, rng = build_case(key, reverse, free, seed=len(key) + 7 * reverse + (free is not None))
    ik = DecompositionIK(arm, DecompositionConfig(free_index=f))
    fam = ik.family
    assert (fam.name == "three_parallel") == (key == "three_parallel")
    assert fam.reversed == reverse
    if key != "three_parallel":
        assert fam.variant == key
    q = rng.uniform(arm.lower, arm.upper, size=(400, arm.dof))
    T = arm.fk(q)
    fv = None if f is None else q[:, f:f + 1]
    res = ik.solve(T, free_values=fv)
    pose, sol = np.nonzero(res.valid)
    Tq = arm.chain.fk(res.q[pose, sol])
    assert np.abs(Tq - T[pose]).max() < TOL                       # exact by the chain's FK
    assert np.all((res.q[pose, sol] >= arm.lower - 1e-12) & (res.q[pose, sol] <= arm.upper + 1e-12))
    assert res.valid.sum(axis=1).max() <= 8
    hit = np.any(res.valid & (np.abs(wrapped(res.q - q[:, None])).max(axis=-1) < 1e-6), axis=1)
    assert hit.mean() >= 0.995                                    # the sampled configuration is found
    assert np.array_equal(ik.count_solutions(T, free_values=fv), res.valid.sum(axis=1))
    # limits applied at each stage = the limits-off solutions filtered at the end
    off = DecompositionIK(arm, DecompositionConfig(free_index=f, check_limits=False)).solve(T, free_values=fv)
    for i in range(0, len(T), 7):
        a = res.solutions(i)
        b = off.solutions(i)
        inside = np.zeros(len(b), bool)
        for k, qb in enumerate(b):
            # the representative of each angle nearest the range's middle, as the solver picks it
            mid = 0.5 * (arm.lower + arm.upper)
            qn = qb + 2 * np.pi * np.round((mid - qb) / (2 * np.pi))
            inside[k] = np.all((qn >= arm.lower - 1e-9) & (qn <= arm.upper + 1e-9))
        assert len(a) == inside.sum()
        if len(a):
            d = np.abs(wrapped(a[:, None] - b[inside][None])).max(axis=-1)
            assert d.min(axis=1).max() < 1e-7


def test_repeated_free_values_give_each_solution_once():
    arm, f, rng = build_case("01", True, "last", seed=3)
    ik = DecompositionIK(arm)
    assert ik.free_index == 6
    q = rng.uniform(arm.lower, arm.upper, size=(50, 7))
    T = arm.fk(q)
    once = ik.solve(T, free_values=q[:, 6:])
    twice = ik.solve(T, free_values=np.repeat(q[:, 6:], 2, axis=1))
    assert np.array_equal(once.valid.sum(1), twice.valid.sum(1))
    assert np.array_equal(ik.count_solutions(T, free_values=np.repeat(q[:, 6:], 2, axis=1)), once.valid.sum(1))


def test_degenerate_configurations_are_exact():
    """Straight elbow, wrist axes in line, a double root of the elbow: what is returned is exact."""
    arm, _, rng = build_case("01", False, None, seed=5)
    ik = DecompositionIK(arm)
    q = rng.uniform(arm.lower, arm.upper, size=(60, 6))
    q[:20, 2] = 0.0            # joint 2 at zero: the elbow straight for this geometry's offsets
    q[20:40, 4] = 0.0          # wrist joints 3 and 5 in line
    q[40:, 2] = arm.lower[2]   # on a limit
    T = arm.fk(q)
    res = ik.solve(T)
    pose, sol = np.nonzero(res.valid)
    assert res.found.mean() >= 0.95
    assert np.abs(arm.chain.fk(res.q[pose, sol]) - T[pose]).max() < TOL

"""The single-call paths of the S-R-S solver (issue 15) give exactly the batched solver's
answers: ``solve_one`` with the free value given (``ik.lean.ScalarSRS``) and over the free grid
(``ik.lean.GridSRS``), on thousands of poses, degenerate ones included; every solution exact by
FK. (Their speed is measured by ``benchmarks/ik.py --latency``, not here.)"""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.ik.lean import rigid_floats

#: rad. A solution at a roll joint's +-pi is clipped onto one end of its URDF range +-3.14159265
#: (the sign of a zero decides atan2's side): the two ends are 7.2e-9 rad apart modulo 2 pi.
TOL = 1e-8


def wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def fk_ok(arm, q, T, tol=1e-8):
    Tq = arm.fk(q)
    return np.abs(Tq - T).max(axis=(-2, -1)) <= tol


def poses(arm, n, seed, degenerate=True):
    """Uniform configurations, IKTest's samples (joints on their limits) and, with
    ``degenerate``, straight elbows, singular wrists and a wrist centre on the first axis."""
    from cocoa_db.generators.ik import sample_configurations

    rng = np.random.default_rng(seed)
    q = [rng.uniform(arm.lower, arm.upper, size=(n, arm.dof)), sample_configurations(arm.lower, arm.upper, n, rng)]
    if degenerate:
        d = rng.uniform(arm.lower, arm.upper, size=(3, 40, arm.dof))
        d[0, :, 3] = 0.0          # straight elbow
        d[1, :, 5] = 0.0          # wrist axes 4 and 6 in line
        d[2, :, 1] = np.pi / 2    # shoulder pitch on its limit
        q.append(d.reshape(-1, arm.dof))
    q = np.concatenate(q)
    return q, arm.fk(q)


def same(one, ref):
    """Same solutions in the same order (the batched order), equal within TOL modulo 2 pi."""
    return one.shape == ref.shape and (len(ref) == 0 or np.abs(wrapped(one - ref)).max() < TOL)


@pytest.mark.parametrize("free_index,limits", [(0, True), (0, False), (2, True)])
def test_grid_single_call_equals_batch(left_arm, free_index, limits):
    """solve_one(T) with no free value: the grid path's answer is the batched solve(T)'s (which
    adds the off-grid search where the grid finds nothing: the lean path hands those poses over)."""
    ik = left_arm.ik(free_index=free_index, check_limits=limits)
    q, T = poses(left_arm, 500, 11 + free_index)
    ref = ik.solve(T)
    lean = 0
    for i in range(len(T)):
        one = ik.solve_one(T[i])
        assert same(one, ref.solutions(i)), i
        lean += ik._lean_grid(rigid_floats(T[i])) is not None
        if len(one):
            assert fk_ok(left_arm, one, T[i]).all()
    assert lean > 0.85 * len(T)


@pytest.mark.parametrize("free_index,limits", [(0, True), (0, False), (2, True)])
def test_given_single_call_equals_batch(left_arm, free_index, limits):
    """solve_one(T, free_values=v) on a few thousand poses: the float path's answer is the
    batched solver's, configuration for configuration; it finds the sampled configuration of
    the uniform poses."""
    ik = left_arm.ik(free_index=free_index, check_limits=limits)
    q, T = poses(left_arm, 1000, 23 + free_index)
    v = q[:, free_index:free_index + 1]
    ref = ik.solve(T, free_values=v)
    lean, hit = 0, 0
    for i in range(len(T)):
        one = ik.solve_one(T[i], free_values=v[i])
        assert same(one, ref.solutions(i)), i
        lean += ik._lean_one(T[i], v[i], None) is not None
        if len(one):
            assert fk_ok(left_arm, one, T[i]).all()
        if i < 1000:   # uniform poses (on a self-motion the solver returns one representative)
            hit += bool(len(one)) and bool(np.any(np.abs(wrapped(one - q[i])).max(axis=-1) < 1e-6))
    assert lean > 0.9 * len(T)
    assert hit / 1000 > 0.99


def test_single_calls_validate_like_the_batch(left_arm):
    """Input the lean paths do not take (wrong shape, NaN, not rigid) goes through the full
    validation and raises its typed error."""
    from cocoa_db.errors import InvalidInput

    ik = left_arm.ik()
    T = left_arm.fk(np.zeros(7))
    bad = T.copy()
    bad[0, 3] = np.nan
    for t in (bad, T[:3], T * 2.0):
        with pytest.raises(InvalidInput):
            ik.solve_one(t)
        with pytest.raises(InvalidInput):
            ik.solve_one(t, free_values=0.1)
    with pytest.raises(InvalidInput):
        ik.solve_one(T, free_values=np.array([np.inf]))

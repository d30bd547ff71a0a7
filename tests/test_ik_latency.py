"""The single-call paths of the S-R-S solver (issue 15) give exactly the batched solver's
answers: ``solve_one`` with the free value given and over the free grid, on thousands of poses,
degenerate ones included, through both the compiled kernel (``ik.srs_kernel``) and the numpy
reference (``ik.lean.ScalarSRS``, ``ik.lean.GridSRS``, what runs with ``COCOA_DB_NUMBA=0``);
the kernel's counting entry points equal the batched solver's counts; every solution exact by
FK. (Their speed is measured by ``benchmarks/ik.py --latency``, not here.)"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cocoa_db.ik import srs_kernel
from cocoa_db.ik.lean import rigid_floats

needs_numba = pytest.mark.skipif(not srs_kernel.ENABLED, reason="numba is not installed (or COCOA_DB_NUMBA=0)")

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
    kernel, grid = ik._gridsrs.kernel(), ik.free_grid()
    cs = (grid, np.cos(grid), np.sin(grid))
    ref_grid = ik.solve(T, free_values=grid)
    lean = 0
    for i in range(len(T)):
        one = ik.solve_one(T[i])
        assert same(one, ref.solutions(i)), i
        lean += ik._lean_grid(rigid_floats(T[i]), T[i]) is not None
        if len(one):
            assert fk_ok(left_arm, one, T[i]).all()
        # both paths, whichever solve_one took: the same answer where they answer (a pose without
        # a grid solution is completed by the free-joint search, which only the batched path runs)
        numpy_q = ik._gridsrs.solve(rigid_floats(T[i]), *cs)
        assert numpy_q is None or same(numpy_q, ref_grid.solutions(i)), i
        if kernel is not None:
            kernel_q = kernel.grid(T[i], *cs)
            assert (kernel_q is None) == (numpy_q is None), i
            assert kernel_q is None or same(kernel_q, ref_grid.solutions(i)), i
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
    v2 = np.concatenate([v, v + 0.5], axis=1)   # two values: the batched order is elbow-major
    ref2 = ik.solve(T, free_values=v2)
    kernel = ik._gridsrs.kernel()
    lean, hit = 0, 0
    for i in range(len(T)):
        one = ik.solve_one(T[i], free_values=v[i])
        assert same(one, ref.solutions(i)), i
        assert same(ik.solve_one(T[i], free_values=v2[i]), ref2.solutions(i)), i
        lean += ik._lean_one(T[i], v[i], None) is not None
        numpy_q = ik._scalar.solve(rigid_floats(T[i]), float(v[i, 0]))   # the reference without numba
        assert numpy_q is None or same(np.array(numpy_q).reshape(-1, left_arm.dof), ref.solutions(i)), i
        if kernel is not None:
            kernel_q = kernel.given(T[i], v[i])
            assert (kernel_q is None) == (numpy_q is None), i
            assert kernel_q is None or same(kernel_q, ref.solutions(i)), i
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


@needs_numba
@pytest.mark.parametrize("free_index,limits", [(0, True), (2, False)])
def test_kernel_counts_equal_batch(left_arm, free_index, limits):
    """``SRSKernel.count`` (poses x free values -> number of solutions) and ``solve_many`` (their
    joint vectors) equal the batched solver's on the grid; -1 only where it saw a self-motion."""
    ik = left_arm.ik(free_index=free_index, check_limits=limits)
    q, T = poses(left_arm, 300, 37 + free_index)
    grid = ik.free_grid()
    kernel = ik._gridsrs.kernel()
    ref = ik.solve(T, free_values=grid)
    counts = kernel.count(T, grid)
    bad = (counts < 0).any(axis=1)
    per_value = (ref.valid[:, :, None] & (ref.free_values[:, :, None] == grid)).sum(axis=1)
    assert counts.shape == (len(T), len(grid))
    assert np.array_equal(counts[~bad], per_value[~bad])
    assert np.array_equal(counts[~bad].sum(axis=1), ik.count_solutions(T[~bad]))
    assert bad.sum() < 0.1 * len(T) and counts.sum() > len(T)
    counts2, pose, qs = kernel.solve_many(T, grid)
    assert np.array_equal(counts2, counts) and not np.isin(pose, np.flatnonzero(bad)).any()
    for i in np.flatnonzero(~bad):
        assert same(qs[pose == i], ref.solutions(i)), i
    assert fk_ok(left_arm, qs, T[pose]).all()


def test_numpy_reference_without_numba(left_arm, monkeypatch):
    """With the kernel off (what ``COCOA_DB_NUMBA=0`` gives) solve_one takes the numpy paths and
    answers as with it; ``kernel_for`` then returns None."""
    ik = left_arm.ik()
    q, T = poses(left_arm, 100, 5, degenerate=False)
    on = [(ik.solve_one(T[i]), ik.solve_one(T[i], free_values=q[i, :1])) for i in range(len(T))]
    ik._gridsrs._kernel = False
    for i in range(len(T)):
        assert same(ik.solve_one(T[i]), on[i][0]) and same(ik.solve_one(T[i], free_values=q[i, :1]), on[i][1]), i
    monkeypatch.setattr(srs_kernel, "ENABLED", False)
    assert srs_kernel.kernel_for(ik._scalar) is None


def test_import_does_not_load_numba():
    """``import cocoa_db.ik``, building a solver and a batched solve leave numba unimported (a cold
    CLI or query does not pay for it); the first ``solve_one`` loads the kernel."""
    code = ("import sys, numpy as np; import cocoa_db.ik; from cocoa_db.robot import load_robot; "
            "arm = load_robot().manipulator('left_arm'); ik = arm.ik(); T = arm.fk(np.zeros(7)); ik.solve(T[None]); "
            "print('numba' in sys.modules); ik.solve_one(T); print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", str(srs_kernel.ENABLED)]


@needs_numba
@pytest.mark.parametrize("n", [7, 6])
def test_kernel_on_a_tilted_srs_arm(tmp_path, n):
    """On an S-R-S arm with tilted frames and non-coordinate axes (and with 6 joints: no free
    joint), the kernel's single calls and counts are the batched solver's."""
    from test_ik import _srs_urdf

    arm = _srs_urdf(tmp_path, f"srs{n}", n=n)
    ik = arm.ik()
    kernel = ik._gridsrs.kernel()
    rng = np.random.default_rng(31)
    q = rng.uniform(arm.lower, arm.upper, size=(300, n))
    T = arm.fk(q)
    grid = ik.free_grid() if n == 7 else np.zeros(1)
    ref = ik.solve(T, free_values=grid if n == 7 else None)
    given = ik.solve(T, free_values=q[:, :1]) if n == 7 else ref
    counts = kernel.count(T, grid)
    own = ~(counts < 0).any(axis=1)
    assert own.mean() > 0.95 and np.array_equal(counts[own].sum(axis=1), ref.valid[own].sum(axis=1))
    for i in range(len(T)):
        one = ik.solve_one(T[i], free_values=q[i, :1] if n == 7 else None)
        assert same(one, given.solutions(i)), i
        assert len(one) and fk_ok(arm, one, T[i]).all(), i
        if n == 7:
            k = kernel.grid(T[i], grid, np.cos(grid), np.sin(grid))
            assert (k is None) == (not own[i]) and (k is None or same(k, ref.solutions(i))), i

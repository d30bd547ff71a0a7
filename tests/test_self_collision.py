"""The arm's self-collision tables, checked against python-fcl (an independent library) and
against the facts of CoCoA's geometry."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.collision import CollisionChecker
from cocoa_db.errors import InvalidInput
from cocoa_db.self_collision import arm_self_collision


@pytest.fixture(scope="module")
def table(robot, left_arm):
    return arm_self_collision(robot, left_arm)


def _fcl_object(shape, T):
    import fcl

    kind = type(shape).__name__
    if kind == "Box":
        geom = fcl.Box(*(2 * np.asarray(shape.halfSide)))
    elif kind == "Cylinder":
        geom = fcl.Cylinder(shape.radius, 2 * shape.halfLength)
    elif kind == "Sphere":
        geom = fcl.Sphere(shape.radius)
    else:  # pragma: no cover - CoCoA's arm is made of primitives
        raise AssertionError(f"no fcl conversion for {kind}")
    return fcl.CollisionObject(geom, fcl.Transform(T[:3, :3], T[:3, 3]))


def _fcl_pair_verdicts(robot, checker, q_full, pairs) -> np.ndarray:
    """``(N, P)`` python-fcl's verdict for each named geometry pair at each configuration."""
    import fcl

    out = np.zeros((len(q_full), len(pairs)), dtype=bool)
    for i, q in enumerate(q_full):
        placed = {name: (shape, T) for name, shape, T in checker.geometry_placements(q)}
        for k, (a, b) in enumerate(pairs):
            oa, ob = _fcl_object(*placed[a]), _fcl_object(*placed[b])
            out[i, k] = fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
    return out


def test_tabulates_the_arm_pairs_that_fold(table):
    pairs = {t.geometries: t.joints for t in table.tables}
    # the forearm against the upper arm depends on the elbow and the forearm roll (joints 3, 4)
    assert pairs[("left_upper_arm_link_0", "left_forearm_link_0")] == (3, 4)
    assert all(1 <= len(j) <= 2 for j in pairs.values())
    s = table.summary()
    assert s["not_tabulated"]["depends on joints outside the arm"] > 0   # e.g. the base, via the torso
    assert len(table.digest()) == 16


def _neighbours(t, q):
    """``(3**k - 1, n)``: ``q`` moved by one grid step along the table's joints (diagonals too)."""
    import itertools

    out = []
    for d in itertools.product((-1, 0, 1), repeat=len(t.joints)):
        if any(d):
            p = q.copy()
            p[list(t.joints)] += np.array(d) * t.steps
            out.append(p)
    return np.array(out)


def test_table_against_python_fcl_on_grid_points(robot, left_arm, table):
    """At grid points: every collision python-fcl sees, the table sees; where the table says
    collision and fcl does not, fcl sees one at a neighbouring grid point (the grown margin)."""
    rng = np.random.default_rng(0)
    checker = CollisionChecker(robot)
    q_arm = robot.random_configurations(300, rng)[:, left_arm.indices]
    # snap the tabulated joints onto their grids (pairs sharing a joint share its grid)
    for t in table.tables:
        for k, j in enumerate(t.joints):
            i = rng.integers(0, t.colliding.shape[k], len(q_arm))
            q_arm[:, j] = t.lower[k] + t.steps[k] * i
    q_full = left_arm.full_configuration(q_arm, robot.q_home)
    fcl_hits = _fcl_pair_verdicts(robot, checker, q_full, [t.geometries for t in table.tables])
    lookup = np.stack([t.lookup(q_arm) for t in table.tables], axis=1)
    assert fcl_hits.any() and not fcl_hits.all()   # both verdicts occur in the sample
    assert not (fcl_hits & ~lookup).any()
    for i, k in zip(*np.nonzero(lookup & ~fcl_hits)):
        t = table.tables[k]
        near = np.clip(_neighbours(t, q_arm[i]), left_arm.lower, left_arm.upper)
        assert _fcl_pair_verdicts(robot, checker, left_arm.full_configuration(near, robot.q_home),
                                  [t.geometries])[:, 0].any()


def test_table_off_grid_errs_on_the_side_of_collision(robot, left_arm, table):
    rng = np.random.default_rng(1)
    checker = CollisionChecker(robot)
    q_arm = robot.random_configurations(400, rng)[:, left_arm.indices]
    q_full = left_arm.full_configuration(q_arm, robot.q_home)
    fcl_hits = _fcl_pair_verdicts(robot, checker, q_full, [t.geometries for t in table.tables])
    lookup = np.stack([t.lookup(q_arm) for t in table.tables], axis=1)
    assert fcl_hits.any()
    assert not (fcl_hits & ~lookup).any()                      # no collision called free
    assert (lookup & ~fcl_hits).any(axis=1).mean() < 0.05      # the margin costs little


def test_elbow_folds_into_the_upper_arm(table, left_arm, robot):
    q = np.array(robot.q_home)[left_arm.indices].copy()
    assert not table.colliding(q)
    q[3] = -2.2            # within the elbow's limit (-2.356), but the forearm meets the upper arm
    assert table.colliding(q)
    assert table.free(np.array([q, robot.q_home[left_arm.indices]])).tolist() == [False, True]


def test_bad_arguments(robot, left_arm):
    with pytest.raises(InvalidInput, match="step"):
        arm_self_collision(robot, left_arm, step=0)
    with pytest.raises(InvalidInput, match="max_joints"):
        arm_self_collision(robot, left_arm, max_joints=3)


def test_ik_counts_only_accepted_solutions(left_arm, table, robot):
    ik = left_arm.ik()
    rng = np.random.default_rng(3)
    Ts = left_arm.fk(robot.random_configurations(200, rng)[:, left_arm.indices])
    res = ik.solve(Ts, free_values=ik.free_grid())   # count_solutions counts the grid's solutions
    expect = np.array([table.free(res.solutions(i)).sum() if len(res.solutions(i)) else 0 for i in range(len(Ts))])
    got = ik.count_solutions(Ts, accept=table.free)
    np.testing.assert_array_equal(got, expect)
    assert (got < res.valid.sum(-1)).any()        # some solutions fold the arm
    np.testing.assert_array_equal(ik.count_solutions(Ts, accept=lambda q: np.ones(len(q), bool)),
                                  ik.count_solutions(Ts))

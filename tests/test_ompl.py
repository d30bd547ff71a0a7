"""The OMPL adapter (query/_ompl.py) on a toy problem: the unit square with a disc in the middle."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query import ArmMotionConfig, NavigationConfig
from cocoa_db.query._ompl import PLANNERS, Space, check_planner, solve, string_pull

CENTRE, RADIUS = np.array([0.5, 0.5]), 0.2
START, GOAL = np.array([0.1, 0.1]), np.array([0.9, 0.9])


def _square() -> Space:
    def build(ob):
        space = ob.RealVectorStateSpace(2)
        space.setBounds(0.0, 1.0)
        return space

    def write(state, q):
        state[0], state[1] = float(q[0]), float(q[1])

    return Space(build=build, read=lambda s: [s[0], s[1]], write=write)


def _free(q) -> bool:
    return bool(np.linalg.norm(np.asarray(q) - CENTRE) > RADIUS)


def _segment_free(qa, qb, step=0.005) -> bool:
    qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
    n = max(1, int(np.ceil(np.linalg.norm(qb - qa) / step)))
    return all(_free(qa + (qb - qa) * (i / n)) for i in range(n + 1))


def _solve(planner="rrtconnect", seed=0, goals=GOAL, time_budget=1.0, **kw):
    return solve(_square(), _free, _segment_free, START, goals, planner=planner, time_budget=time_budget,
                 seed=seed, what="toy path", **kw)


def _assert_clear(W, goals):
    assert np.allclose(W[0], START)
    assert np.min(np.linalg.norm(np.atleast_2d(goals) - W[-1], axis=1)) < 1e-9
    assert all(_segment_free(a, b) for a, b in zip(W[:-1], W[1:]))


def test_registry_holds_every_name_the_queries_accepted():
    navigation = ("rrtconnect", "rrt", "rrtstar", "informedrrtstar", "bitstar", "prm")
    arm_motion = navigation + ("kpiece", "bkpiece")
    assert set(PLANNERS) == set(arm_motion)
    from ompl import geometric as og

    for name, spec in PLANNERS.items():
        assert spec.name == name and hasattr(og, spec.ompl_class)
    assert {n for n, s in PLANNERS.items() if s.optimizing} == {"rrtstar", "informedrrtstar", "bitstar", "prm"}
    for name in arm_motion:
        assert NavigationConfig(planner=name).planner == name
        assert ArmMotionConfig(planner=name).planner == name


def test_unknown_planner_names_the_allowed_ones():
    for call in (lambda: check_planner("planner", "astar"), lambda: NavigationConfig(planner="astar"),
                 lambda: ArmMotionConfig(planner="astar"), lambda: _solve(planner="astar")):
        with pytest.raises(InvalidInput, match="astar") as e:
            call()
        assert all(name in str(e.value) for name in PLANNERS)


@pytest.mark.parametrize("planner", list(PLANNERS))
def test_every_planner_solves(planner):
    sol = _solve(planner, seed=1, cost_threshold=10.0)
    _assert_clear(sol.raw, GOAL)
    assert sol.planning_time > 0.0


def test_seeding_makes_runs_equal():
    a, b = _solve("rrt", seed=5), _solve("rrt", seed=5)
    assert np.array_equal(a.raw, b.raw)
    assert np.array_equal(a.simplified(), b.simplified())
    assert not np.array_equal(a.raw, _solve("rrt", seed=6).raw)


def test_simplification_and_string_pulling():
    sol = _solve("rrt", seed=2, extension_range=0.05)
    W = sol.simplified()
    _assert_clear(W, GOAL)
    assert len(W) <= len(sol.raw)
    pulled = string_pull(W, _segment_free)
    _assert_clear(pulled, GOAL)
    assert len(pulled) <= len(W)
    # a straight line of collinear free points pulls to its two ends
    line = np.linspace([0.0, 0.9], [1.0, 0.9], 7)
    assert np.array_equal(string_pull(line, _segment_free), line[[0, -1]])


def test_any_of_several_goals():
    goals = np.array([[0.9, 0.9], [0.9, 0.1]])
    _assert_clear(_solve(goals=goals, seed=3).raw, goals)


def test_timeout_is_a_planning_failure():
    # the goal inside the disc's ring: free, but no motion reaches it
    def ring_free(q):
        r = np.linalg.norm(np.asarray(q) - CENTRE)
        return bool(r < 0.1 or r > 0.2)

    def ring_segment_free(qa, qb):
        qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
        return all(ring_free(qa + (qb - qa) * t) for t in np.linspace(0.0, 1.0, 50))

    with pytest.raises(PlanningFailed, match="rrtconnect found no toy path within the time budget of 0.1 s") as e:
        solve(_square(), ring_free, ring_segment_free, START, CENTRE, planner="rrtconnect", time_budget=0.1,
              seed=0, what="toy path")
    assert e.value.reason == "timeout"

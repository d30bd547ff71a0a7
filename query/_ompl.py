"""The one OMPL adapter of the query layer: :mod:`.navigation` and :mod:`.arm_motion` bring
their state space and validity checks, this module does the rest.

- the import guard (:func:`ompl_modules`: a :class:`~cocoa_db.errors.MissingDependency` naming
  the package to install);
- seeding (:func:`seed_ompl`: the planners and samplers created afterwards are deterministic);
- the planner registry (:data:`PLANNERS`, every name a query accepts);
- :func:`solve`: one seeded query with a time budget, each motion checked by the caller's
  ``motion_valid`` (OMPL's own sampling validator is never used), the RRT* family stopped at a
  cost threshold;
- simplification (:meth:`Solution.simplified`: OMPL's vertex reduction and partial shortcuts)
  and :func:`string_pull` (a deterministic greedy shortcut pass after it).

Configurations cross the boundary as numpy arrays ``(d,)``, paths as ``(M, d)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cocoa_db.errors import PlanningFailed
from cocoa_db.validate import check_choice

__all__ = ["PlannerSpec", "PLANNERS", "Space", "Solution", "check_planner", "ompl_modules", "seed_ompl", "solve",
           "string_pull"]


@dataclass(frozen=True)
class PlannerSpec:
    """An OMPL geometric planner a query can use."""

    name: str          #: what users pass (``NavigationConfig.planner``, ``ArmMotionConfig.planner``)
    ompl_class: str    #: its class in ``ompl.geometric``
    optimizing: bool   #: gets a path-length objective whose cost threshold ends the search


PLANNERS: dict[str, PlannerSpec] = {spec.name: spec for spec in (
    PlannerSpec("rrtconnect", "RRTConnect", False),
    PlannerSpec("rrt", "RRT", False),
    PlannerSpec("rrtstar", "RRTstar", True),
    PlannerSpec("informedrrtstar", "InformedRRTstar", True),
    PlannerSpec("bitstar", "BITstar", True),
    PlannerSpec("prm", "PRM", True),
    PlannerSpec("kpiece", "KPIECE1", False),
    PlannerSpec("bkpiece", "BKPIECE1", False),
)}


def check_planner(name: str, value) -> str:
    """Validate a planner name against :data:`PLANNERS`; the error names the allowed ones."""
    return check_choice(name, value, PLANNERS)


def ompl_modules():
    """``(ompl.base, ompl.geometric, ompl.util)``, or a MissingDependency naming the package."""
    try:
        from ompl import base as ob, geometric as og, util as ou
    except ImportError as exc:  # pragma: no cover - a declared dependency
        from cocoa_db.errors import MissingDependency

        raise MissingDependency(f"motion planning (navigation, arm motions) needs OMPL's Python bindings: "
                                f"pip install 'ompl>=2.0' ({exc})") from None
    return ob, og, ou


def seed_ompl(seed: int) -> None:
    """Seed OMPL's random number generators (the planners and samplers created after this call)."""
    _, _, ou = ompl_modules()
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)  # OMPL warns that re-seeding is not deterministic once started;
    try:                                   # it is for every generator created afterwards, which is ours
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    finally:
        ou.setLogLevel(level)


@dataclass(frozen=True)
class Space:
    """A query's configuration space as OMPL sees it.

    ``build(ob) -> ob.StateSpace`` makes the bounded space (called after seeding, so its
    samplers are seeded); ``read(state) -> (d,)`` and ``write(state, q (d,))`` convert between
    OMPL states and configurations.
    """

    build: Callable
    read: Callable
    write: Callable


@dataclass
class Solution:
    """The path OMPL found: ``raw (M, d)`` its waypoints, ``planning_time`` the solve, s.

    Holds the OMPL objects the path lives in (the Python motion validator must outlive them)
    and a simplifier made right after the solve, so its random shortcuts are seeded too, however
    many queries run in between.
    """

    raw: np.ndarray
    planning_time: float
    _space: Space = field(repr=False)
    _path: object = field(repr=False)
    _simplifier: object = field(repr=False)
    _keep_alive: tuple = field(repr=False)

    def simplified(self) -> np.ndarray:
        """``(K, d)`` waypoints after OMPL's vertex reduction and partial shortcuts (each new
        motion checked by the query's ``motion_valid``); shortens the held path in place."""
        self._simplifier.reduceVertices(self._path)
        self._simplifier.partialShortcutPath(self._path)
        self._simplifier.reduceVertices(self._path)
        return _waypoints(self._space, self._path)


def solve(space: Space, state_valid, motion_valid, start, goals, *, planner: str, time_budget: float, seed: int,
          what: str, cost_threshold: float | None = None, extension_range: float | None = None) -> Solution:
    """One seeded OMPL query from ``start (d,)`` to any of ``goals (G, d)``.

    ``state_valid(q (d,)) -> bool`` and ``motion_valid(qa, qb) -> bool`` are the query's checks
    (the motion one for the straight interpolation OMPL uses in ``space``). ``planner``: a name
    in :data:`PLANNERS`; ``cost_threshold``: the path length at which an optimizing planner
    stops (ignored by the others); ``extension_range``: the planner's range, where it has one
    (None = OMPL's default). Raises :class:`~cocoa_db.errors.PlanningFailed` (``"timeout"``)
    saying ``planner found no {what}`` when no exact path is found within ``time_budget`` s.
    """
    spec = PLANNERS[check_planner("planner", planner)]
    ob, og, ou = ompl_modules()
    if ou.getLogLevel() != ou.LogLevel.LOG_NONE:  # OMPL reports every solve at INFO; a caller's silence stays
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
    seed_ompl(seed)
    ompl_space = space.build(ob)
    setup = og.SimpleSetup(ompl_space)
    si = setup.getSpaceInformation()
    read = space.read
    setup.setStateValidityChecker(lambda s: state_valid(read(s)))

    class _QueryMotions(ob.MotionValidator):
        def checkMotion(self, s1, s2, *last_valid):
            return motion_valid(read(s1), read(s2))

    validator = _QueryMotions(si)
    si.setMotionValidator(validator)
    _set_endpoints(ob, setup, ompl_space, space, start, np.atleast_2d(goals))
    ompl_planner = getattr(og, spec.ompl_class)(si)
    if extension_range is not None and hasattr(ompl_planner, "setRange"):
        ompl_planner.setRange(float(extension_range))
    setup.setPlanner(ompl_planner)
    if spec.optimizing and cost_threshold is not None:
        objective = ob.PathLengthOptimizationObjective(si)
        objective.setCostThreshold(ob.Cost(float(cost_threshold)))
        setup.setOptimizationObjective(objective)
    setup.setup()
    t0 = time.perf_counter()
    status = setup.solve(float(time_budget))
    planning_time = time.perf_counter() - t0
    if not setup.haveExactSolutionPath():
        raise PlanningFailed(f"{planner} found no {what} within the time budget of {time_budget:g} s "
                             f"(status: {status})", reason="timeout")
    path = setup.getSolutionPath()
    return Solution(raw=_waypoints(space, path), planning_time=planning_time, _space=space, _path=path,
                    _simplifier=og.PathSimplifier(si), _keep_alive=(setup, validator))


def _set_endpoints(ob, setup, ompl_space, space: Space, start, goals: np.ndarray) -> None:
    """The start state and one goal state, or a set of goal states (OMPL connects to any)."""

    def state(q):
        s = ompl_space.allocState()
        space.write(s, q)
        return s

    setup.setStartState(state(start))
    if len(goals) == 1:
        setup.setGoalState(state(goals[0]))
        return
    goal_states = ob.GoalStates(setup.getSpaceInformation())
    for q in goals:
        goal_states.addState(state(q))
    setup.setGoal(goal_states)


def _waypoints(space: Space, path) -> np.ndarray:
    return np.array([space.read(s) for s in path.getStates()], dtype=float)


def string_pull(W: np.ndarray, segment_valid) -> np.ndarray:
    """Greedy shortcut of waypoints ``W (M, d)``: from each kept waypoint, jump to the farthest
    later one that ``segment_valid(W[i], W[j])`` joins by a straight motion. ``(K, d)``, K <= M."""
    out = [W[0]]
    i = 0
    n = len(W)
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not segment_valid(W[i], W[j]):
            j -= 1
        out.append(W[j])
        i = j
    return np.array(out)

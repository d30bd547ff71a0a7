"""Base placements for a manipulation, from the inverse reachability database (thesis Section 4.4,
Fig. 4.7; Scenario 3).

For a target tool pose (or an object: the tool poses of its best stored grasps), the inverse
reachability map proposes weighted base poses ``(x, y, yaw, torso)``, best first. Each
candidate is verified, cheapest test first:

1. the *navigation footprint* (the whole robot with its arms tucked, as the base drives there:
   :class:`~cocoa_db.query.navigation.FootprintChecker`) keeps its clearance at ``(x, y, yaw)``
   - else ``"base_in_collision"``;
2. the arm's IK has a solution for the target from the base pose at that torso height - else
   ``"no_ik"``;
3. one of those solutions (the closest to the arm's home posture first) is free of
   collisions with the scene and the robot itself (the gripper's links may touch the object
   being grasped) - else ``"in_collision"``; for an object, the grasp's approach is clear as in
   :mod:`cocoa_db.query.grasps` - else ``"approach_blocked"``;
4. the whole robot at that configuration (torso raised, the other arm tucked) is collision-free
   against the scene (:class:`~cocoa_db.collision.CollisionChecker`) - else ``"in_collision"``.

The baseline of the thesis' peer, OpenRAVE's ``randomBaseDistributionIterator`` (a uniform
yaw and a base position uniform within +-1 m of the target in x and y; here with a uniform torso
height), goes through the same verification (:func:`uniform_candidates`), so the two can be
compared by the candidates they try before the first verified placement.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import PlanningFailed
from cocoa_db.ik import solve_on_grid
from cocoa_db.spatial import invert_transforms, planar_transform
from cocoa_db.validate import check_fields, check_int, check_positive

__all__ = ["BasePoseConfig", "BasePlacement", "BasePlacementResult", "uniform_candidates", "verify_placements", "spread"]


@dataclass(frozen=True)
class BasePoseConfig:
    """Settings of the base placement query."""

    #: verified placements to return, best first (default 5)
    n: int = 5
    #: inverse-reachability candidates drawn per target tool pose (default 50)
    candidates_per_target: int = 50
    #: best-scored inverse-reachability poses the candidates are picked from (default 100000:
    #: in effect all of them; the database answers that in a few ms)
    pool: int = 100000
    #: candidates picked from the pool (in score order) lie at least this far apart in x-y, m
    #: or in yaw (default 0.15 m, 0.5 rad), so a blocked spot is not tried twice (0: no spreading)
    spread_xy: float = 0.15
    spread_yaw: float = 0.5
    #: grasps of an object used as targets, best first (default 10)
    max_grasps: int = 10
    #: candidates verified at most in one query (default 400)
    max_candidates: int = 400
    #: IK solutions tried per candidate, closest to the arm's home posture first (default 16)
    max_solutions: int = 16
    #: candidates whose IK is solved in one batch (default 16)
    batch: int = 16
    #: stop after the first verified placement (default False: collect n)
    first_only: bool = False
    #: skip candidates whose base position the floor map proves unusable (a cell where the
    #: base's inscribed disc meets an obstacle, or not connected to where the robot stands);
    #: they are counted in ``discarded``, not in ``candidates_tried`` (default True)
    use_floor_map: bool = True

    def __post_init__(self):
        check_fields(self, ("spread_xy", "spread_yaw"), check_positive, strict=False)
        check_fields(self, ("n", "candidates_per_target", "pool", "max_grasps", "max_candidates", "max_solutions", "batch"),
                     check_int, low=1)


@dataclass
class BasePlacement:
    """A verified base placement: ``pose (4,)`` ``[x, y, yaw, torso]`` (m, m, rad, m), the score
    the candidate came with, the target ``T_world_tool (4, 4)`` it reaches, the whole-robot
    configuration ``q (nv,)`` there (``q_arm (n,)`` the arm's part)."""

    pose: np.ndarray
    score: float
    T_world_base: np.ndarray
    T_world_tool: np.ndarray
    q: np.ndarray
    q_arm: np.ndarray
    grasp_index: int | None = None      #: the grasp (row of the grasp database) for object targets
    q_pregrasp_arm: np.ndarray | None = None
    candidate: int = 0                  #: its position in the order the candidates were proposed and tried (0-based)

    @property
    def base_pose(self) -> tuple:
        """``(x, y, yaw)`` for :meth:`Planner.navigate`."""
        return (float(self.pose[0]), float(self.pose[1]), float(self.pose[2]))

    @property
    def torso(self) -> float:
        return float(self.pose[3])

    def summary(self) -> dict:
        return {"x": round(float(self.pose[0]), 4), "y": round(float(self.pose[1]), 4),
                "yaw": round(float(self.pose[2]), 4), "torso": round(float(self.pose[3]), 4),
                "score": float(self.score), "grasp_index": self.grasp_index, "candidate": self.candidate,
                "q_arm": self.q_arm.round(5).tolist()}


@dataclass
class BasePlacementResult:
    """Verified placements best first, and how the query got there."""

    target: str                      #: object name, or "pose"
    arm: str
    method: str                      #: "inverse_reachability" or "uniform"
    placements: list
    candidates_tried: int            #: candidates verified in all
    tried_to_first: int              #: candidates up to and including the first verified one, in the order proposed (0: none)
    time_to_first: float             #: s from the query's start to the first verified placement (inf: none)
    time: float                      #: s, the whole query
    rejected: dict                   #: reason -> count
    discarded: int = 0               #: candidates the floor map ruled out before any check
    distribution: np.ndarray = field(repr=False, default=None)   #: (K, 4) the candidates proposed
    weights: np.ndarray = field(repr=False, default=None)        #: (K,) their scores

    @property
    def best(self) -> BasePlacement:
        return self.placements[0]

    def __len__(self) -> int:
        return len(self.placements)

    def __iter__(self):
        return iter(self.placements)

    def summary(self) -> dict:
        return {"target": self.target, "arm": self.arm, "method": self.method,
                "placements": [p.summary() for p in self.placements], "candidates_tried": self.candidates_tried,
                "tried_to_first": self.tried_to_first,
                "time_to_first_s": None if not math.isfinite(self.time_to_first) else round(self.time_to_first, 4),
                "time_s": round(self.time, 4), "rejected": dict(self.rejected), "discarded_by_floor_map": self.discarded}


def uniform_candidates(T_world_tool, rng: np.random.Generator, n: int, torso_range=(0.0, 0.0), radius: float = 1.0) -> np.ndarray:
    """OpenRAVE's ``randomBaseDistributionIterator``: ``(n, 4)`` ``[x, y, yaw, torso]`` with the
    position uniform in the square of half-side ``radius`` (m) around the target's xy, the yaw
    uniform in [-pi, pi) and the torso uniform in ``torso_range`` (m)."""
    check_positive("radius", radius)
    p = np.asarray(T_world_tool, dtype=float)[:2, 3]
    xy = p + rng.uniform(-radius, radius, size=(n, 2))
    yaw = rng.uniform(-math.pi, math.pi, size=n)
    lo, hi = torso_range
    torso = rng.uniform(lo, hi, size=n) if hi > lo else np.full(n, lo)
    return np.column_stack([xy, yaw, torso])


def spread(poses: np.ndarray, scores: np.ndarray, k: int, dxy: float, dyaw: float) -> np.ndarray:
    """Indices of up to ``k`` poses ``(N, >=3)`` taken in the given order (best first), each at
    least ``dxy`` m (x-y) or ``dyaw`` rad (yaw) away from every one taken before."""
    if dxy <= 0 and dyaw <= 0:
        return np.arange(min(k, len(poses)))
    keep = []
    for i in range(len(poses)):
        if keep:
            P = poses[keep]
            d = np.hypot(P[:, 0] - poses[i, 0], P[:, 1] - poses[i, 1])
            a = np.abs(np.angle(np.exp(1j * (P[:, 2] - poses[i, 2]))))
            if np.any((d < dxy) & (a < dyaw)):
                continue
        keep.append(i)
        if len(keep) >= k:
            break
    return np.array(keep, dtype=int)


@dataclass
class _Candidate:
    """A base pose whose footprint is clear, waiting for the batched IK."""

    pose: np.ndarray                    #: (4,) [x, y, yaw, torso] (m, m, rad, m)
    score: float
    T_world_tool: np.ndarray            #: (4, 4) the target
    grasp_index: int | None
    T_world_pregrasp: np.ndarray | None  #: (4, 4) the approach's start, for object targets
    q_rest: np.ndarray                  #: (nv,) the robot's rest configuration at this torso height
    T_world_base: np.ndarray            #: (4, 4)
    ordinal: int                        #: position among the candidates given a check (0-based)


@dataclass
class _Tally:
    """What the verification has found so far."""

    t0: float                           #: s, perf_counter at the query's start
    placements: list = field(default_factory=list)
    rejected: dict = field(default_factory=lambda: dict.fromkeys(
        ("base_in_collision", "no_ik", "in_collision", "approach_blocked"), 0))
    tried: int = 0
    tried_to_first: int = 0
    time_to_first: float = math.inf

    def enough(self, config: BasePoseConfig) -> bool:
        return len(self.placements) >= config.n or (config.first_only and bool(self.placements))

    def accept(self, placement: BasePlacement) -> None:
        self.placements.append(placement)
        if len(self.placements) == 1:
            # footprint rejections are counted as they happen and IK waits for a full batch,
            # so the running count overstates it: the candidate's own position is the figure
            self.tried_to_first = placement.candidate + 1
            self.time_to_first = time.perf_counter() - self.t0


def verify_placements(ctx, candidates, config: BasePoseConfig, t0: float, method: str, target: str) -> BasePlacementResult:
    """Verify candidates in order. ``candidates``: an iterable of ``(pose (4,), score, target)``
    where ``target`` is ``(T_world_tool (4, 4), grasp_index or None, T_world_pregrasp or None)``.

    ``ctx`` carries the robot, arm, IK solver, torso joint index, rest configuration, the
    footprint checker, the arm collision model (built with ``reach_filter=False``), the full
    collision checker and the approach settings (see :meth:`Planner._placement_context`).
    """
    tally = _Tally(t0)
    batch = []
    done = False
    proposed, weights = [], []
    discarded = 0
    seen = 0          # candidates given a check, in order
    floor = ctx.floor_map if config.use_floor_map else None
    for pose, score, tgt in candidates:
        if tally.tried + len(batch) >= config.max_candidates or discarded > 50 * config.max_candidates:
            break
        proposed.append(pose)
        weights.append(score)
        x, y, yaw, torso = (float(v) for v in pose)
        if floor is not None and not floor.free(x, y, ctx.floor_component):
            discarded += 1
            continue
        ordinal = seen
        seen += 1
        if not ctx.footprint.valid(x, y, yaw):
            tally.tried += 1
            tally.rejected["base_in_collision"] += 1
            continue
        q_rest = ctx.q_rest.copy()
        if ctx.torso_index is not None:
            q_rest[ctx.torso_index] = torso
        T_tool, grasp_index, T_pre = tgt
        batch.append(_Candidate(np.array([x, y, yaw, torso]), score, T_tool, grasp_index, T_pre, q_rest,
                                planar_transform(x, y, yaw), ordinal))
        if len(batch) >= config.batch:
            done = _verify_batch(ctx, config, batch, tally)
            batch = []
            if done:
                break
    if batch and not done:
        _verify_batch(ctx, config, batch, tally)
    return BasePlacementResult(
        target=target, arm=ctx.arm.name, method=method, placements=tally.placements, candidates_tried=tally.tried,
        tried_to_first=tally.tried_to_first, time_to_first=tally.time_to_first, time=time.perf_counter() - t0,
        rejected=tally.rejected, distribution=np.array(proposed).reshape(-1, 4), weights=np.array(weights, dtype=float),
        discarded=discarded + int(getattr(ctx, "discarded", 0)))


def _verify_batch(ctx, config: BasePoseConfig, batch: list, tally: _Tally) -> bool:
    """Steps 2-4 for a batch of candidates, in order, until enough are verified; True if enough are."""
    res, res_pre, pre_rows = _solve_batch_ik(ctx, batch)
    for i, c in enumerate(batch):
        if tally.enough(config):
            return True
        tally.tried += 1
        pregrasp = None if c.T_world_pregrasp is None else (res_pre, int(pre_rows[i]))
        verdict = _verify_candidate(ctx, config, c, res.solutions(i), pregrasp)
        if isinstance(verdict, str):
            tally.rejected[verdict] += 1
        else:
            tally.accept(verdict)
    return tally.enough(config)


def _solve_batch_ik(ctx, batch: list):
    """IK for the whole batch at once, each candidate's target in its mount frame: the grasp
    solutions, the pregrasp solutions (None if no candidate has a pregrasp) and each
    candidate's row among the pregrasps ``(B,)``."""
    Ts, pre = [], []
    for c in batch:
        T_mount_world = invert_transforms(c.T_world_base @ ctx.T_base_mount(c.q_rest))
        Ts.append(T_mount_world @ c.T_world_tool)
        pre.append(T_mount_world @ c.T_world_pregrasp if c.T_world_pregrasp is not None else None)
    res = solve_on_grid(ctx.ik, np.array(Ts))   # a screen: the first candidate that verifies wins
    has_pre = [p is not None for p in pre]
    res_pre = solve_on_grid(ctx.ik, np.array([p for p in pre if p is not None])) if any(has_pre) else None
    return res, res_pre, np.cumsum(has_pre) - 1


def _verify_candidate(ctx, config: BasePoseConfig, c: _Candidate, sols: np.ndarray, pregrasp) -> BasePlacement | str:
    """Steps 2-4 for one candidate with its IK solutions ``sols (S, n)``: the verified placement,
    or the reason it was rejected. ``pregrasp``: ``(IK result, row)`` of its pregrasp, or None."""
    if len(sols) == 0:
        return "no_ik"
    checker = ctx.arm_checker
    checker.set_placement(c.T_world_base, c.q_rest)
    sols = sols[np.argsort(np.linalg.norm(sols - ctx.q_ref, axis=1))][: config.max_solutions]
    q_g = next((q for q in sols if not checker.in_collision(q)), None)
    if q_g is None:
        return "in_collision"
    q_p = None
    if pregrasp is not None:
        res_pre, row = pregrasp
        q_p = _clear_approach(ctx, config, checker, q_g, res_pre.solutions(row))
        if q_p is None:
            return "approach_blocked"
    q_full = c.q_rest.copy()
    q_full[list(ctx.arm.indices)] = q_g
    if ctx.full_checker.in_collision(q_full, c.T_world_base):
        return "in_collision"
    return BasePlacement(
        pose=np.asarray(c.pose, dtype=float).copy(), score=float(c.score), T_world_base=c.T_world_base,
        T_world_tool=c.T_world_tool, q=q_full, q_arm=q_g.copy(), grasp_index=c.grasp_index, q_pregrasp_arm=q_p,
        candidate=c.ordinal)


def _clear_approach(ctx, config: BasePoseConfig, checker, q_grasp: np.ndarray, cand: np.ndarray):
    """A collision-free pregrasp ``(n,)`` among the IK solutions ``cand (S, n)`` from which the
    straight joint-space approach to ``q_grasp`` is clear (nearest first), or None."""
    if not len(cand):
        return None
    cand = cand[np.abs(cand - q_grasp).max(axis=1) <= ctx.max_approach_joint_step]
    cand = cand[np.argsort(np.abs(cand - q_grasp).max(axis=1))][: config.max_solutions]
    return next((q for q in cand if not checker.in_collision(q)
                 and checker.segment_valid(q, q_grasp, ctx.resolution)), None)


def raise_if_empty(result: BasePlacementResult) -> BasePlacementResult:
    if result.placements:
        return result
    rej = result.rejected
    if result.candidates_tried == 0:
        raise PlanningFailed(f"no base pose candidate for {result.target!r} with {result.arm}", reason="unreachable")
    if rej["base_in_collision"] == result.candidates_tried:
        reason = "base_in_collision"
    else:
        reason = max(("no_ik", "in_collision", "approach_blocked", "base_in_collision"), key=lambda k: rej[k])
    raise PlanningFailed(
        f"none of {result.candidates_tried} base poses for {result.target!r} with {result.arm} was verified: " +
        ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in rej.items() if v), reason=reason)

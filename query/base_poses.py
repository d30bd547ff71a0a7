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

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.ik import solve_on_grid
from cocoa_db.spatial import invert_transforms, planar_transform
from cocoa_db.validate import check_array, check_fields, check_int, check_number, check_positive, check_transforms

__all__ = ["BasePoseConfig", "BasePlacement", "BasePlacementResult", "uniform_candidates", "verify_placements", "spread",
           "clear_fraction", "cell_values", "Stages"]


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
    stages: dict = field(repr=False, default_factory=dict)       #: stage -> s spent in it (the profile)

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
    n = check_int("n", n, low=0)
    lo, hi = check_array("torso_range", torso_range, (2,))
    p = check_transforms("T_world_tool", T_world_tool)[:2, 3]
    xy = p + rng.uniform(-radius, radius, size=(n, 2))
    yaw = rng.uniform(-math.pi, math.pi, size=n)
    torso = rng.uniform(lo, hi, size=n) if hi > lo else np.full(n, lo)
    return np.column_stack([xy, yaw, torso])


def spread(poses: np.ndarray, k: int, dxy: float, dyaw: float) -> np.ndarray:
    """Indices of up to ``k`` poses ``(N, >=3)`` taken in the given order (best first), each at
    least ``dxy`` m (x-y) or ``dyaw`` rad (yaw) away from every one taken before.

    A pose that shares a cell of ``dxy / sqrt(2)`` m x ``dyaw`` rad with a better one is within
    both of it: those are dropped at once (vectorised), the exact test runs on the rest."""
    poses = check_array("poses", poses, (None, None))
    if poses.shape[1] < 3:
        raise InvalidInput(f"poses must have shape (N, >=3) [x, y, yaw, ...], got {poses.shape}")
    k = check_int("k", k, low=0)
    dxy = check_number("dxy", dxy, nonnegative=True, unit="m")
    dyaw = check_number("dyaw", dyaw, nonnegative=True, unit="rad")
    if dxy <= 0 and dyaw <= 0:
        return np.arange(min(k, len(poses)))
    cand = np.arange(len(poses))
    if dxy > 0 and dyaw > 0 and len(poses):
        s = dxy / math.sqrt(2.0)
        cell = np.column_stack([np.floor(poses[:, 0] / s), np.floor(poses[:, 1] / s),
                                np.floor((poses[:, 2] + math.pi) / dyaw)]).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        cand = np.sort(first)          # the best pose of each cell, in the given order
    keep = []
    for i in cand:
        if keep:
            P = poses[keep]
            d = np.hypot(P[:, 0] - poses[i, 0], P[:, 1] - poses[i, 1])
            a = np.abs((P[:, 2] - poses[i, 2] + math.pi) % (2 * math.pi) - math.pi)
            if np.any((d < dxy) & (a < dyaw)):
                continue
        keep.append(int(i))
        if len(keep) >= k:
            break
    return np.array(keep, dtype=int)


def clear_fraction(floor_map, footprint_checker) -> np.ndarray:
    """``(nx, ny)`` per floor-map cell, the share of the base's yaws its footprint is expected to
    be clear at: 1 where the map proves it clear at every yaw, 0 where the inscribed disc meets an
    obstacle (or the cell is not free), in between the distance to the nearest blocked cell over
    the gap between the inscribed and the circumscribed radius (linear: a proxy, the verification
    stays exact). Weights the database's candidates by the scene (not only masks them)."""
    from scipy import ndimage

    fp = footprint_checker.footprint
    gap = max(float(fp.radius) + float(footprint_checker.clearance) - float(np.min(fp.inscribed)), floor_map.cell)
    d = ndimage.distance_transform_edt(floor_map.labels > 0) * floor_map.cell
    frac = np.clip(d / gap, 0.0, 1.0)
    frac[floor_map.clear] = 1.0
    frac[floor_map.labels == 0] = 0.0
    return frac


def cell_values(floor_map, grid: np.ndarray, x, y) -> np.ndarray:
    """``grid (nx, ny)`` at the floor-map cells of points ``x``, ``y`` (0 outside the map)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    i = np.floor((x - floor_map.origin[0]) / floor_map.cell).astype(int)
    j = np.floor((y - floor_map.origin[1]) / floor_map.cell).astype(int)
    inside = (i >= 0) & (j >= 0) & (i < grid.shape[0]) & (j < grid.shape[1])
    out = np.zeros(np.shape(x), dtype=float)
    out[inside] = grid[i[inside], j[inside]]
    return out


class Stages:
    """Wall time per stage of a query, s (``benchmarks/queries.py --profile``)."""

    def __init__(self):
        self.times: dict = {}
        self.t0 = self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        """Charge the time since the last lap to ``stage``."""
        t = time.perf_counter()
        self.times[stage] = self.times.get(stage, 0.0) + t - self._t
        self._t = t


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


def verify_placements(ctx, candidates, config: BasePoseConfig, t0: float, method: str, target: str,
                      stages: Stages | None = None) -> BasePlacementResult:
    """Verify candidates in order. ``candidates``: an iterable of ``(pose (4,), score, target)``
    where ``target`` is ``(T_world_tool (4, 4), grasp_index or None, T_world_pregrasp or None)``.

    ``ctx`` carries the robot, arm, IK solver, torso joint index, rest configuration, the
    footprint checker, the arm collision model (built with ``reach_filter=False``), the full
    collision checker and the approach settings (see :meth:`Planner._placement_context`).
    IK runs in batches that double from 1 to ``config.batch`` (the first verified placement
    after as little IK as one candidate needs). ``stages``: the time per stage is added to it.
    """
    st = stages or Stages()
    tally = _Tally(t0)
    batch = []
    done = False
    proposed, weights = [], []
    discarded = 0
    seen = 0          # candidates given a check, in order
    size = 1          # the next IK batch's size
    floor = ctx.floor_map if config.use_floor_map else None
    it = iter(candidates)
    st.lap("targets")
    while True:
        item = next(it, None)
        st.lap("candidates")
        if item is None or tally.tried + len(batch) >= config.max_candidates or discarded > 50 * config.max_candidates:
            break
        pose, score, tgt = item
        proposed.append(pose)
        weights.append(score)
        x, y, yaw, torso = (float(v) for v in pose)
        if floor is not None and not floor.free(x, y, ctx.floor_component):
            discarded += 1
            st.lap("floor_map")
            continue
        st.lap("floor_map")
        ordinal = seen
        seen += 1
        if not ctx.footprint.valid(x, y, yaw):
            tally.tried += 1
            tally.rejected["base_in_collision"] += 1
            st.lap("footprint")
            continue
        st.lap("footprint")
        q_rest = ctx.q_rest.copy()
        if ctx.torso_index is not None:
            q_rest[ctx.torso_index] = torso
        T_tool, grasp_index, T_pre = tgt
        batch.append(_Candidate(np.array([x, y, yaw, torso]), score, T_tool, grasp_index, T_pre, q_rest,
                                planar_transform(x, y, yaw), ordinal))
        if len(batch) >= size:
            done = _verify_batch(ctx, config, batch, tally, st)
            batch = []
            size = min(2 * size, config.batch)
            if done:
                break
    if batch and not done:
        _verify_batch(ctx, config, batch, tally, st)
    return BasePlacementResult(
        target=target, arm=ctx.arm.name, method=method, placements=tally.placements, candidates_tried=tally.tried,
        tried_to_first=tally.tried_to_first, time_to_first=tally.time_to_first, time=time.perf_counter() - t0,
        rejected=tally.rejected, distribution=np.array(proposed).reshape(-1, 4), weights=np.array(weights, dtype=float),
        discarded=discarded + int(getattr(ctx, "discarded", 0)), stages=dict(st.times))


def _verify_batch(ctx, config: BasePoseConfig, batch: list, tally: _Tally, st: Stages) -> bool:
    """Steps 2-4 for a batch of candidates, in order, until enough are verified; True if enough are."""
    res, pre_rows = _solve_batch_ik(ctx, batch)
    st.lap("ik")
    for i, c in enumerate(batch):
        if tally.enough(config):
            return True
        tally.tried += 1
        pre = None if pre_rows[i] < 0 else res.solutions(int(pre_rows[i]))
        verdict = _verify_candidate(ctx, config, c, res.solutions(i), pre, st)
        if isinstance(verdict, str):
            tally.rejected[verdict] += 1
        else:
            tally.accept(verdict)
    return tally.enough(config)


def _solve_batch_ik(ctx, batch: list):
    """IK of the batch's targets and pregrasps in one call (the solver's cost is mostly per
    call, not per pose), each in its candidate's mount frame: the result (rows ``0..B-1`` the
    targets) and each candidate's pregrasp row ``(B,)`` (-1: none)."""
    Ts, pre_rows = [], []
    for c in batch:
        Ts.append(invert_transforms(c.T_world_base @ ctx.T_base_mount(c.q_rest)))
    pre = [(i, Ts[i] @ c.T_world_pregrasp) for i, c in enumerate(batch) if c.T_world_pregrasp is not None]
    rows = np.full(len(batch), -1)
    for k, (i, _) in enumerate(pre):
        rows[i] = len(batch) + k
    poses = [T @ c.T_world_tool for T, c in zip(Ts, batch)] + [T for _, T in pre]
    return solve_on_grid(ctx.ik, np.array(poses)), rows   # a screen: the first candidate that verifies wins


def _verify_candidate(ctx, config: BasePoseConfig, c: _Candidate, sols: np.ndarray, pre, st: Stages) -> BasePlacement | str:
    """Steps 2-4 for one candidate with its IK solutions ``sols (S, n)`` and its pregrasp's
    ``pre (P, n)`` (None: no approach): the verified placement, or the reason it was rejected."""
    if len(sols) == 0:
        return "no_ik"
    checker = ctx.arm_checker
    checker.set_placement(c.T_world_base, c.q_rest)
    sols = sols[np.argsort(np.linalg.norm(sols - ctx.q_ref, axis=1))][: config.max_solutions]
    q_g = next((q for q in sols if not checker.in_collision(q)), None)
    st.lap("arm_collision")
    if q_g is None:
        return "in_collision"
    q_p = None
    if pre is not None:
        q_p = _clear_approach(ctx, config, checker, q_g, pre)
        st.lap("approach")
        if q_p is None:
            return "approach_blocked"
    q_full = c.q_rest.copy()
    q_full[list(ctx.arm.indices)] = q_g
    hit = ctx.full_checker.in_collision(q_full, c.T_world_base)
    st.lap("robot_collision")
    if hit:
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

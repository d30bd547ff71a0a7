"""Scenario 2 (thesis Section 5.2, Algorithm 3): rearrangement of five mugs on a table.

Five mugs stand at random (seeded) on the table, the base fixed. Pre-check: which arm can take
which mug to its goal (one grasp must serve both the pick and the place: the mug does not move
in the hand). The left arm takes every mug it can; then the right arm, assisting; a mug that
neither can take directly goes through an intermediate spot that one arm can set it down on and
the other can take it from to its goal.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from cocoa_db.errors import CocoaError, InvalidInput, PlanningFailed
from cocoa_db.query.scenarios import steps
from cocoa_db.query.scenarios.report import ScenarioReport, StepLog, pose_of
from cocoa_db.query.scenarios.run import Abort, Run, ScenarioConfig, as_abort, finish, load_scenario_scene

__all__ = ["run_mugs", "place_mugs", "DATABASES", "SCENE"]

#: the databases the scenario reads: ("ik", arm), ("grasp", object kind)
DATABASES = (("ik", "left_arm"), ("ik", "right_arm"), ("grasp", "mug"), ("roadmap", "left_arm"), ("roadmap", "right_arm"))
SCENE = "table_mugs"


def place_mugs(scene, rng, names=None, *, margin: float = 0.07, spacing: float = 0.13, region=None,
               tries: int = 2000):
    """Put the scene's mugs at random on the table: positions uniform in ``region``
    ``[[x0, x1], [y0, y1]]`` (default: the table's top without a ``margin`` and without the row of
    goals), at least ``spacing`` m apart and from every goal, yaw uniform. Returns the new scene."""
    names = [o.name for o in scene.objects if o.kind == "mug"] if names is None else list(names)
    surf = scene.surface("table")
    c = surf.T_world_surface[:2, 3]
    L, W = surf.size
    goals = np.array([scene.targets[n][:2, 3] for n in names if n in scene.targets]).reshape(-1, 2)
    if region is None:
        x0 = c[0] - L / 2 + margin
        if len(goals):
            x0 = max(x0, float(goals[:, 0].max()) + spacing)
        region = [[x0, c[0] + L / 2 - margin - 0.2], [c[1] - W / 2 + margin + 0.15, c[1] + W / 2 - margin - 0.15]]
    region = np.asarray(region, dtype=float)
    placed = []
    out = scene
    for n in names:
        for _ in range(tries):
            xy = rng.uniform(region[:, 0], region[:, 1])
            if all(np.hypot(*(xy - p)) >= spacing for p in placed) and all(np.hypot(*(xy - g)) >= spacing for g in goals):
                break
        else:
            raise InvalidInput(f"cannot place {len(names)} mugs {spacing} m apart in region {region.tolist()}")
        placed.append(xy)
        out = out.with_object_pose(n, scene.resting_pose("table", scene.object(n).kind, xy, float(rng.uniform(-math.pi, math.pi))))
    return out


def run_mugs(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
             arrange: bool = True, log: StepLog | None = None) -> ScenarioReport:
    """Scenario 2 (Algorithm 3): five mugs at random (seeded) on the table go to their goals.

    Pre-check: for each mug and arm, the grasps valid where the mug stands and the grasps valid
    at its goal (the same grasp must serve both: the mug does not move in the hand). Then, mugs in
    random order: the left arm takes every mug it can take to its goal; then the right arm; a mug
    that neither can take directly goes through an intermediate spot on the table that the arm
    that can pick it can place it on, and the other arm can take it from to the goal. The checks
    are re-run before each move, since every move changes the table. ``arrange=False`` keeps the
    mugs where ``scene`` has them.
    """
    sc = load_scenario_scene(SCENE, scene)
    rng = np.random.default_rng(config.seed)
    mugs = [o.name for o in sc.objects if o.kind == "mug"]
    missing = [m for m in mugs if m not in sc.targets]
    if missing:
        raise InvalidInput(f"scene {sc.name!r}: every mug needs a target, these have none: {missing}")
    if arrange:
        sc = place_mugs(sc, rng, mugs)
    order = [mugs[i] for i in rng.permutation(len(mugs))]
    run = Run("mugs", robot, db_dir, sc, config, out_dir, log, rest="home")
    goals = {n: sc.targets[n] for n in mugs}
    run.goals = {n: ("mug", T) for n, T in goals.items()}
    arms = [a for a in ("left_arm", "right_arm") if a in run.robot.manipulator_names]
    moves = []
    feas = {}
    failure = None
    try:
        run.snap("five mugs placed at random; goals dashed", focus=(0.85, 0.0))
        feas = _mug_precheck(run, order, goals, arms)
        run.snap("pre-check: which arm can take which mug to its goal (L: left, R: right, -: neither)",
                 focus=(0.85, 0.0), labels={m: "+".join(a[0].upper() for a, v in d.items() if v["direct"]) or "-"
                                            for m, d in feas.items()})
        pending = list(order)
        for arm in arms:                 # the left arm first, then the right one, assisting
            _direct_moves(run, arm, pending, goals, moves)
        for m in list(pending):
            moves.append(_move_through_handover(run, m, goals[m], arms))
            pending.remove(m)
        for a in arms:
            steps.tuck(run, a, f"{a}: back to its rest configuration")
        run.snap("all mugs at their goals", focus=(0.85, 0.0))
    except (Abort, CocoaError) as exc:
        failure = as_abort(exc)
    finally:
        run.close()
    extra = {"order": order, "moves": moves,
             "initial": {n: pose_of(sc.object(n).T_world_object) for n in mugs},
             "precheck": feas}
    return finish(run, goals, failure, extra)


def _direct_moves(run: Run, arm: str, pending: list, goals: dict, moves: list) -> None:
    """``arm`` takes every mug of ``pending`` it can take to its goal (removed from ``pending``,
    recorded in ``moves``)."""
    _rest_others(run, arm)
    for m in list(pending):
        pair = _direct(run, m, goals[m], arm)
        if pair is None:
            continue
        _move_mug(run, arm, m, pair[0], goals[m], f"{m} ({arm.split('_')[0]} arm)")
        moves.append({"mug": m, "arm": arm, "via": None})
        pending.remove(m)
        run.snap(f"{m} placed by the {arm.split('_')[0]} arm", focus=(0.85, 0.0), highlight=m)


def _move_through_handover(run: Run, m: str, T_goal, arms) -> dict:
    """Mug ``m`` to ``T_goal`` through an intermediate spot: one arm sets it down there, the other
    takes it to the goal. Returns the move's record."""
    for a in arms:
        steps.tuck(run, a, f"{a}: back to its rest configuration")
    route = _handover(run, m, T_goal, arms)
    if route is None:
        raise Abort("unreachable", f"{m}: no arm takes it to its goal, directly or through an intermediate spot")
    first, (g1, T_spot), second = route
    _move_mug(run, first, m, g1, T_spot, f"{m} to the intermediate spot ({first.split('_')[0]} arm)")
    run.snap(f"{m} at the intermediate spot (handover {first.split('_')[0]} -> {second.split('_')[0]})",
             focus=(0.85, 0.0), highlight=m)
    _rest_others(run, second)
    pair = _direct(run, m, T_goal, second)
    if pair is None:
        raise Abort("handover_failed", f"{m}: the {second} cannot take it from the intermediate spot after all")
    _move_mug(run, second, m, pair[0], T_goal, f"{m} ({second.split('_')[0]} arm, assisting)")
    run.snap(f"{m} placed by the {second.split('_')[0]} arm after the handover", focus=(0.85, 0.0), highlight=m)
    return {"mug": m, "arm": second, "via": {"arm": first, "spot": pose_of(T_spot)}}


_MUG_GRASPS = 12   # valid grasps collected per mug and arm (pick and place must share one)


def _valid_grasps(run: Run, m: str, arm: str, T_at=None, label: str = ""):
    """Valid grasps of mug ``m`` by ``arm`` (dict index -> Grasp) where it stands, or as if it stood
    at ``T_at``."""
    cfg = replace(run.planner.grasp_config, max_grasps=_MUG_GRASPS)
    sc = run.planner.scene
    key = (m, arm, None if T_at is None else np.round(T_at, 4).tobytes(), np.round(run.planner.q, 3).tobytes(),
           tuple((o.name, np.round(o.T_world_object, 4).tobytes()) for o in sc.objects),
           np.round(run.planner.base_pose, 4).tobytes())
    if key in run.grasp_cache:   # nothing has changed since the same query
        return run.grasp_cache[key]
    moved = T_at is not None
    if moved:
        T_here = run.planner.scene.object(m).T_world_object
        run.planner.move_object(m, T_at)
    try:
        res = run.query(label or f"grasps of {m} ({arm})", run.planner.grasps, m, arm=arm, config=cfg)
        out = {g.index: g for g in res}
    except PlanningFailed:
        out = {}
    finally:
        if moved:
            run.planner.move_object(m, T_here)
    run.grasp_cache[key] = out
    return out


def _direct(run: Run, m: str, T_goal, arm: str):
    """A grasp with which ``arm`` can pick ``m`` where it is and set it down at ``T_goal``:
    ``(pick Grasp, place Grasp)`` or None."""
    pick = _valid_grasps(run, m, arm, label=f"grasps of {m} where it stands ({arm})")
    if not pick:
        return None
    place = _valid_grasps(run, m, arm, T_goal, label=f"grasps of {m} at its goal ({arm})")
    for i in (i for i in pick if i in place):
        if _lift_and_carry_reachable(run, arm, pick[i], place[i]):
            return pick[i], place[i]
    return None


def _lift_and_carry_reachable(run: Run, arm: str, g_pick, g_place) -> bool:
    """The tool ``lift`` (and 15 mm more) above the pick and above the place has a collision-free
    IK solution (the rest of the robot as it is now)."""
    q, T_base = run.planner.q, run.planner.T_world_base
    for T in (g_pick.T_world_tool, g_place.T_world_tool):
        for extra in (0.0, 0.015):   # and a little higher: the real tool is a few mm off the plan
            T_up = np.asarray(T, dtype=float).copy()
            T_up[2, 3] += run.config.lift + extra
            if not steps.has_free_ik(run, arm, T_up, q, T_base):
                return False
    return True


def _mug_precheck(run: Run, order, goals, arms) -> dict:
    out = {}
    for m in order:
        out[m] = {}
        for arm in arms:
            pick = _valid_grasps(run, m, arm, label=f"pre-check: grasps of {m} where it stands ({arm})")
            place = _valid_grasps(run, m, arm, goals[m], label=f"pre-check: grasps of {m} at its goal ({arm})")
            out[m][arm] = {"pick": len(pick), "place": len(place), "direct": bool(set(pick) & set(place))}
        run.check(f"pre-check {m}: " + ", ".join(f"{a.split('_')[0]} {'direct' if v['direct'] else ('pick only' if v['pick'] else ('place only' if v['place'] else 'no'))}"
                                                 for a, v in out[m].items()), True)
    return out


def _handover(run: Run, m: str, T_goal, arms):
    """``(first arm, (its pick Grasp, T_spot), second arm)``: an intermediate spot on the table
    where ``first`` can set ``m`` down and ``second`` can take it from to ``T_goal``."""
    sc = run.planner.scene
    surf = sc.surface("table")
    others = [o.T_world_object[:2, 3] for o in sc.objects if o.name != m]
    goals_xy = [T[:2, 3] for n, (k, T) in run.goals.items() if n != m]
    c = surf.T_world_surface[:2, 3]
    L = surf.size[0]
    # candidate spots between the arms, nearest the robot's centre line first
    xs = np.arange(c[0] - L / 2 + 0.15, c[0] + L / 2 - 0.15, 0.05)
    ys = np.arange(-0.3, 0.301, 0.05)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    spots = np.c_[X.ravel(), Y.ravel()]
    spots = spots[np.argsort(np.abs(spots[:, 1]) + 0.3 * np.abs(spots[:, 0] - (c[0] - L / 4)), kind="stable")]
    spots = [s for s in spots if all(np.hypot(*(s - p)) >= 0.13 for p in others + goals_xy)]
    yaw0 = math.atan2(T_goal[1, 0], T_goal[0, 0])
    for first in arms:
        pick = _valid_grasps(run, m, first, label=f"handover: grasps of {m} where it stands ({first})")
        if not pick:
            continue
        for second in arms:
            if second == first:
                continue
            goal_grasps = _valid_grasps(run, m, second, T_goal, label=f"handover: grasps of {m} at its goal ({second})")
            if not goal_grasps:
                continue
            for s in spots[:12]:
                for yaw in (yaw0, yaw0 + math.pi / 2, yaw0 - math.pi / 2):
                    T_spot = sc.resting_pose("table", "mug", s, yaw)
                    put = _valid_grasps(run, m, first, T_spot, label=f"handover: {first} at spot ({s[0]:.2f}, {s[1]:.2f})")
                    common1 = [i for i in pick if i in put and _lift_and_carry_reachable(run, first, pick[i], put[i])]
                    if not common1:
                        continue
                    take = _valid_grasps(run, m, second, T_spot, label=f"handover: {second} at spot ({s[0]:.2f}, {s[1]:.2f})")
                    if any(i in goal_grasps and _lift_and_carry_reachable(run, second, take[i], goal_grasps[i]) for i in take):
                        run.check(f"{m}: intermediate spot ({s[0]:.2f}, {s[1]:.2f}) reached by both arms", True)
                        return first, (pick[common1[0]], T_spot), second
    return None


def _rest_others(run: Run, arm: str) -> None:
    """Every arm but ``arm`` back to its rest configuration, out of the way."""
    for other in run.robot.manipulator_names:
        if other != arm and other in run.grippers:
            steps.tuck(run, other, f"{other}: back to its rest configuration, out of the way")


def _move_mug(run: Run, arm: str, m: str, g_pick, T_goal, label: str) -> None:
    """Pick ``m`` with ``g_pick``, set it down at ``T_goal``, withdraw. The other arm goes back to
    rest first if it is out (this arm stays out: its next reach starts above the table)."""
    _rest_others(run, arm)
    steps.pick(run, arm, m, g_pick, label)
    steps.place(run, arm, m, T_goal, label)

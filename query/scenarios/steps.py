"""The steps the scenarios share, each on a :class:`~cocoa_db.query.scenarios.run.Run`: pick,
place, tuck, open the gripper, fold the arm with an object over the base, navigate (with the
object in the hand) and drive, localize on arrival; and the checks they rest on (a
collision-free IK solution, the height to release an object at).
"""

from __future__ import annotations

import math
import time

import numpy as np

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query.scenarios.carry import carrying_footprint, find_carry_configuration
from cocoa_db.query.scenarios.run import Abort, Run
from cocoa_db.spatial import invert_transforms

__all__ = ["localize", "open_gripper", "close_value", "pick", "place", "tuck", "fold", "hold_for_driving",
           "navigate", "navigate_to_first", "drive", "has_free_ik", "release_height"]


# ------------------------------------------------------------------------------------------------
# the gripper and the arm
# ------------------------------------------------------------------------------------------------
def open_gripper(run: Run, arm: str, value: float, name: str):
    """Open ``arm``'s gripper to ``value`` rad (nothing when it is there and holds nothing); a
    released object comes to rest on the surface under it. Returns the released object or None."""
    sim, world = run.sim, run.world
    gj = sim.gripper_joint(arm)
    if arm not in world.attached and abs(sim.q_measured[sim.names.index(gj)] - value) < 2e-2:
        return None
    rec, released = world.open_gripper(arm, value, name)
    run.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time, released=released or "")
    if released is not None:
        dz = world.settle(released, run.planner.scene.surfaces.values(), max_drop=run.config.max_drop)
        if dz is None:
            how = "where it is released (no support under it)"
        elif dz <= 0:
            how = f"on its support, {-dz * 1000:.1f} mm below where it was released"
        else:
            how = f"on its support, {dz * 1000:.1f} mm above where it was released (pressed into it)"
        run.log.add("check", f"{released} released: it comes to rest {how}", 0.0, ok=dz is not None,
                    settle_m=None if dz is None else round(dz, 5))
        kind, T = world.objects[released]
        run.planner.add_object(released, kind, T)
    run.sync()
    return released


def close_value(run: Run, arm: str, grasp) -> float:
    """The gripper value (rad) that closes ``arm``'s gripper on ``grasp``'s object."""
    g = run.grippers[arm]
    v = np.asarray(grasp.finger_values, dtype=float)
    value = float(v.min() if g.close_sign < 0 else v.max()) if len(v) else g.closed_value
    return float(np.clip(value, g.lower, g.upper))


def pick(run: Run, arm: str, obj: str, grasp, label: str = "", reach=None) -> None:
    """Reach the pregrasp (with the plan ``reach`` if given), approach, close the gripper,
    lift by ``lift`` (the object in hand)."""
    label = label or obj
    cfg = run.config
    gj = run.sim.gripper_joint(arm)
    here = run.sim.q_measured[run.sim.names.index(gj)]
    if abs(here - grasp.preshape) > 2e-2:
        reach = None
        run.move({gj: grasp.preshape}, cfg.execution.gripper_time, f"{arm}: open the gripper to {grasp.preshape:.2f} rad")
    if reach is None:
        reach = run.plan_arm(arm, grasp.q_pregrasp_arm, f"{arm}: reach the pregrasp of {label} (arm_motion)")
    run.execute_arm(reach, f"{arm}: reach the pregrasp of {label}")
    approach = run.plan_arm(arm, grasp.q_arm, f"{arm}: approach {label} (arm_motion)", touching=obj)
    run.execute_arm(approach, f"{arm}: approach {label}")
    _close_on(run, arm, obj, grasp, label)
    run.planner.remove_object(obj)
    _lift(run, arm, label)


def _close_on(run: Run, arm: str, obj: str, grasp, label: str) -> None:
    """Close the gripper on ``obj``; abort when it misses the grasp."""
    name = f"{arm}: close the gripper on {label}"
    rec, grip = run.world.close_gripper(arm, close_value(run, arm, grasp), obj, grasp.T_object_tool, name)
    run.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time, ok=grip.held, held=grip.held,
                tool_error_m=round(grip.position_error_m, 5), tool_error_rad=round(grip.rotation_error_rad, 5))
    run.sync()
    if not grip.held:
        raise Abort("grasp_missed", f"the gripper closed {grip.position_error_m * 1000:.1f} mm / "
                                    f"{math.degrees(grip.rotation_error_rad):.2f} deg away from the grasp of {label}")


def _lift(run: Run, arm: str, label: str) -> None:
    """Lift the held object by ``lift`` (at the edge of the workspace: half as high)."""
    lift, height = None, run.config.lift
    for height in (run.config.lift, run.config.lift / 2):
        T_lift = run.sim.T_world_tool(arm, truth=False)
        T_lift[2, 3] += height
        try:
            lift = run.plan_arm(arm, T_lift, f"{arm}: lift {label} by {height * 100:.0f} cm (arm_motion, tool-pose goal)",
                                carrying=run.world.attached[arm])
            break
        except PlanningFailed as exc:
            if exc.reason != "no_ik" or height != run.config.lift:
                raise
    run.execute_arm(lift, f"{arm}: lift {label} by {height * 100:.0f} cm")


def place(run: Run, arm: str, obj: str, T_world_goal, label: str = "", retreat: bool = True,
          release_height: float = 0.0) -> None:
    """Carry the held object above ``T_world_goal``, lower it to ``release_height`` m above it,
    open (it comes to rest on its support), withdraw."""
    label = label or obj
    lift = run.config.lift
    att = run.world.attached.get(arm)
    if att is None or att.object != obj:
        raise InvalidInput(f"{arm} does not hold {obj!r}")
    T_place = np.asarray(T_world_goal, dtype=float) @ att.T_object_tool
    T_place[2, 3] += release_height
    T_above = T_place.copy()
    T_above[2, 3] += lift
    carry = run.plan_arm(arm, T_above, f"{arm}: carry {label} above its place (arm_motion, tool-pose goal, held)",
                         carrying=att, held=True)
    run.execute_arm(carry, f"{arm}: carry {label} above its place")
    lower = run.plan_arm(arm, T_place, f"{arm}: lower {label} (arm_motion, tool-pose goal)", carrying=att)
    run.execute_arm(lower, f"{arm}: lower {label} onto its place")
    open_gripper(run, arm, run.grippers[arm].open_value, f"{arm}: open the gripper, release {label}")
    if retreat:
        T_back = run.sim.T_world_tool(arm, truth=False)
        T_back[2, 3] += lift
        up = run.plan_arm(arm, T_back, f"{arm}: withdraw from {label} (arm_motion, tool-pose goal)", touching=obj)
        run.execute_arm(up, f"{arm}: withdraw from {label}")


def tuck(run: Run, arm: str, name: str | None = None, carrying=None) -> None:
    """Move ``arm`` to its rest configuration (tucked for driving, or home)."""
    idx = list(run.robot.manipulator(arm).indices)
    q_tuck = run.q_rest[idx]
    here = run.sim.q_measured[idx]
    if np.linalg.norm(here - q_tuck) < 0.03:   # there, within the tracking error (and the time
        return                                   # parameterisation refuses paths under 0.02 rad)
    plan = run.plan_arm(arm, q_tuck, name or f"{arm}: tuck (arm_motion, joint goal)", carrying=carrying)
    run.execute_arm(plan, name or f"{arm}: tuck")


def has_free_ik(run: Run, arm: str, T_world_tool, q, T_world_base) -> bool:
    """``T_world_tool (4, 4)`` has an IK solution for ``arm`` free of collisions, the rest of the
    robot at ``q (nv,)`` and the base at ``T_world_base (4, 4)``."""
    a = run.robot.manipulator(arm)
    T_world_mount = T_world_base @ run.robot.frame_poses(q, [a.base_frame])[0]
    sols = run.planner.ik_solver(a).solve((invert_transforms(T_world_mount) @ T_world_tool)[None]).solutions(0)
    if len(sols) == 0:
        return False
    ch = run.planner.arm_checker(a, q, T_world_base)
    return any(not ch.in_collision(s) for s in sols)


def release_height(run: Run, arm: str, obj: str, grasp, T_goal, step: float = 0.0025, margin: float = 0.005):
    """The height (m) above ``T_goal`` at which ``grasp`` lets ``obj`` go: the lowest multiple of
    ``step`` where the gripper closed on it and opened to release it, and then withdrawn straight
    up by ``lift``, is clear of the scene, plus ``margin`` (the tracking and odometry errors), at
    most ``max_drop``; None if there is none."""
    T_place = np.asarray(T_goal, dtype=float) @ grasp.T_object_tool
    closed = run.planner.gripper_checker(arm, close_value(run, arm, grasp), obj)
    opened = run.planner.gripper_checker(arm, run.grippers[arm].open_value, obj)
    for h in np.arange(0.0, run.config.max_drop + 1e-9, step):
        T = T_place.copy()
        T[2, 3] += h
        if closed.in_collision(T) or opened.in_collision(T):
            continue
        clear = True
        for dz in np.linspace(0.0, run.config.lift, 5)[1:]:
            Tu = T.copy()
            Tu[2, 3] += dz
            if opened.in_collision(Tu):
                clear = False
                break
        if clear:
            return float(min(h + margin, run.config.max_drop))
    return None


# ------------------------------------------------------------------------------------------------
# driving, with an object in the hand
# ------------------------------------------------------------------------------------------------
def fold(run: Run, arm: str, att) -> None:
    """Fold ``arm`` with the object over the base, for driving."""
    grip = run.grippers.get(arm)
    t = time.perf_counter()
    base_box = run.planner.footprint.boxes[int(np.argmin(run.planner.footprint.boxes[:, 1, 2]))]
    a = run.robot.manipulator(arm)
    carry = find_carry_configuration(run.robot, arm, att, run.planner.q_navigation, base_box,
                                     centres=(run.planner.q[list(a.indices)],), seed=run.next_seed(),
                                     gripper_links=grip.link_names if grip else ())
    run.log.add("plan", f"a configuration to drive with the {att.object}: over the base, no contact",
                time.perf_counter() - t, ok=carry is not None,
                **({} if carry is None else {"distance_rad": round(carry.distance, 3), "tried": carry.tried}))
    if carry is None:
        raise Abort("no_carry_configuration", f"no arm configuration holds the {att.object} over the base")
    plan = run.plan_arm(arm, carry.q_arm, f"{arm}: fold with the {att.object} (arm_motion, joint goal, held)",
                        carrying=att, held=True)
    run.execute_arm(plan, f"{arm}: fold with the {att.object}")


def hold_for_driving(run: Run, att) -> None:
    """``run.carry_footprint``: the navigation footprint of the robot as it is (measured) with the
    object it holds."""
    T_base_object = invert_transforms(run.sim.T_world_base(truth=False)) @ run.world.object_pose(att.object)
    run.carry_footprint = carrying_footprint(run.robot, run.planner.q, att.kind, T_base_object, run.planner.footprint)
    b = run.carry_footprint.boxes
    run.check(f"navigation footprint with the {att.object}: {b[:, 1, 0].max() - b[:, 0, 0].min():.2f} x "
              f"{b[:, 1, 1].max() - b[:, 0, 1].min():.2f} x {b[:, 1, 2].max():.2f} m, radius "
              f"{run.carry_footprint.radius:.3f} m", True)


def navigate(run: Run, start, goal, seed: int, name: str):
    """A navigation plan: the planner's query, or with an object in the hand the same planner on
    the footprint that contains it."""
    if run.carry_footprint is None:
        return run.query(name, run.planner.navigate, start, goal, seed=seed)
    from cocoa_db.query.navigation import FloorMap, FootprintChecker, plan_navigation

    cfg = run.planner.navigation_config
    sc = run.planner.scene
    checker = FootprintChecker(run.carry_footprint, sc.collision_obstacles(), sc.bounds, clearance=cfg.clearance,
                               resolution=cfg.resolution)
    run.carry_checker = checker
    start = run.planner.base_pose if start is None else start
    return run.query(name + " (footprint with the carried object)", plan_navigation, checker, start, goal, cfg,
                     seed=seed, floor_map=FloorMap(checker, cfg.flood_cell))


def navigate_to_first(run: Run, places, what: str, *, above=None, arm=None, carrying=None):
    """The first placement (best first) with a navigation plan (and, with ``above``, a
    collision-free IK solution for the tool ``lift`` above that pose, where the object is carried
    to): ``(NavigationPlan, BasePlacement)``."""
    last = None
    for k, p in enumerate(_by_torso(run, places)):
        if above is not None:
            T_above = np.asarray(above, dtype=float).copy()
            T_above[2, 3] += run.config.lift
            q = run.planner.q_navigation.copy()
            if run.torso_joint is not None:
                q[run.robot.active_joint_names.index(run.torso_joint)] = p.torso
            if not has_free_ik(run, arm, T_above, q, p.T_world_base):
                run.check(f"placement {k}: the carry pose above the goal has no collision-free IK; next", False)
                continue
        if carrying is not None:
            # the torso goes to the placement's height before driving (it is slow: one move, not two),
            # and the footprint that navigation checks holds the robot as it is and the object
            run.move_torso(p.torso, f"torso to {p.torso:.3f} m (for placement {k})")
            hold_for_driving(run, carrying)
        try:
            nav = navigate(run, None, p.base_pose, run.next_seed(), f"navigate to {what} (placement {k})")
        except PlanningFailed as exc:
            last = exc
            continue
        return nav, p
    raise last or Abort("no_placement", f"no verified base placement for {what} can be reached")


def _by_torso(run: Run, places, keep: float = 0.5) -> list:
    """The verified placements, those scoring at least ``keep`` x the best first, in order of the
    torso travel they need (CoCoA's torso moves at 15 mm/s: 27 s for its stroke), then the rest."""
    ps = list(places)
    if run.torso_joint is None or not ps:
        return ps
    here = float(run.planner.q[run.robot.active_joint_names.index(run.torso_joint)])
    best = max(p.score for p in ps)
    good = [p for p in ps if p.score >= keep * best]
    return sorted(good, key=lambda p: abs(p.torso - here)) + [p for p in ps if p.score < keep * best]


def drive(run: Run, nav, what: str) -> None:
    """Drive the navigation plan ``nav`` as turns in place and straight drives (where the
    footprint checker, with the carried object if any, certifies them)."""
    checker = run.carry_checker if run.carry_footprint is not None else run.planner.footprint_checker()[0]
    rec, wp = run.sim.execute_navigation_plan(nav, what, checker)
    run.log.add("execute", f"{what} ({len(wp) - 1} segments: turns in place and straight drives ahead, 8 base axes)",
                rec.wall_time, sim_seconds=rec.sim_time, pose_measured=run.sim.pose_measured.round(4),
                pose_true=run.sim.pose_true.round(4))
    run.sync()


def localize(run: Run, what: str) -> None:
    """Correct the odometry from an observation of ``what`` (an object, or the spot an object
    goes to, whose world pose the scene knows): the base pose it implies is the true one plus the
    sensor's error (``ScenarioConfig.localization_sigma``), seeded."""
    if not run.config.localize_on_arrival:
        return
    sim = run.sim
    rng = np.random.default_rng([int(run.config.seed), len(run.log.steps)])
    s_xy, s_yaw = run.config.localization_sigma
    before = float(np.hypot(*(sim.pose_measured[:2] - sim.pose_true[:2])))
    sim.correct_odometry(sim.pose_true + rng.normal(0.0, [s_xy, s_xy, s_yaw]))
    after = float(np.hypot(*(sim.pose_measured[:2] - sim.pose_true[:2])))
    run.log.add("sense", f"localize against {what}: the odometry was {before * 1000:.1f} mm off, the "
                         f"observation {after * 1000:.1f} mm", 0.0, odometry_error_m=round(before, 5),
                corrected_error_m=round(after, 5))
    run.sync()

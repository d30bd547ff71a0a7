"""Scenario 3 (thesis Section 5.3): mobile manipulation, set the table.

1. a base pose to grasp the knife on the shelf (inverse reachability), and the way there:
   navigate, drive, localize on arrival;
2. grasp it (Algorithm 2) with a grasp that can also set it down at its goal;
3. fold the arm with the knife over the base; a base pose to set it down, and the way there;
4. place it, withdraw, tuck.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cocoa_db.errors import CocoaError, InvalidInput, PlanningFailed
from cocoa_db.query.scenarios import steps
from cocoa_db.query.scenarios.report import ScenarioReport, StepLog
from cocoa_db.query.scenarios.run import Abort, Run, ScenarioConfig, as_abort, finish, jitter_object, load_scenario_scene

__all__ = ["run_mobile", "DATABASES", "SCENE"]

#: the databases the scenario reads: ("ik", arm), ("reachability", arm), ("inverse_reachability", arm),
#: ("grasp", object kind)
DATABASES = (("ik", "left_arm"), ("reachability", "left_arm"), ("inverse_reachability", "left_arm"), ("grasp", "knife"),
             ("roadmap", "left_arm"))
SCENE = "apartment"


def run_mobile(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
               obj: str = "knife", arm: str = "left_arm", log: StepLog | None = None) -> ScenarioReport:
    """Scenario 3: fetch the ``obj`` (knife) from the shelf and place it at its goal on the table.

    Base pose for the grasp from the inverse reachability database (verified: footprint, IK,
    collisions), a collision-free navigation plan (OMPL RRTConnect), drive there (turns in place
    and straight drives, on the 8 base axes); torso up; the valid grasps at the pose the odometry
    gives (Algorithm 2), the first one that can also set the knife down at its goal (gripper clear
    there, a verified base pose for it); reach, approach, close, lift; fold the arm with the knife
    over the base; torso to the second placement's height; navigate with a footprint that holds
    the robot and the knife; carry above the goal, lower, release, withdraw, tuck. Success: the
    knife where the gripper released it (FK of the true joint states at the true base pose)
    within the tolerances of its goal.
    """
    sc = load_scenario_scene(SCENE, scene)
    rng = np.random.default_rng(config.seed)
    if config.seed != 0:
        sc = jitter_object(sc, obj, rng, config)
    o = sc.object(obj)
    if o.name not in sc.targets:
        raise InvalidInput(f"scene {sc.name!r} has no target for {o.name!r}: the mobile scenario needs one")
    T_goal = sc.targets[o.name]
    run = Run("mobile", robot, db_dir, sc, config, out_dir, log)
    run.goals = {o.name: (o.kind, T_goal)}
    failure = None
    extra = {}
    try:
        T_obj = run.world.objects[o.name][1]
        run.snap(f"start: the {obj} is on the shelf, its place on the table dashed", focus=T_obj[:2, 3], highlight=obj)
        _go_to_the_object(run, o.name, obj, arm, T_obj, extra)
        grasp, release, places = _grasp_to_set_down(run, o.name, obj, arm, T_goal, extra)
        run.snap(f"the {obj} grasped", focus=T_obj[:2, 3], highlight=obj)
        _carry_to_the_goal(run, obj, arm, T_goal, release, places, extra)
        _set_down(run, o.name, obj, arm, T_goal, release)
    except (Abort, CocoaError) as exc:
        failure = as_abort(exc)
    finally:
        run.close()
    return finish(run, {o.name: T_goal}, failure, extra)


def _go_to_the_object(run: Run, name: str, obj: str, arm: str, T_obj, extra: dict) -> None:
    """Step 1: a base pose to grasp the object (inverse reachability), the way there, drive,
    localize on arrival."""
    places = run.query(f"base poses to grasp the {obj} (inverse reachability)", run.planner.base_poses, name, arm=arm)
    nav, placement = steps.navigate_to_first(run, places, f"the {obj} on the shelf")
    extra["grasp_placement"] = placement.summary()
    extra["navigation_1"] = nav.summary()
    run.base_path = nav.poses(0.05)[:, :2]
    run.snap(f"navigation plan to the {obj} (RRTConnect, {nav.length:.1f} m)", focus=T_obj[:2, 3], highlight=obj)
    steps.drive(run, nav, "drive to the shelf")
    arrived = float(np.hypot(*(run.sim.pose_true[:2] - np.asarray(placement.base_pose[:2]))))
    run.check(f"arrived {arrived * 1000:.1f} mm from the planned base pose (odometry error "
              f"{np.hypot(*(run.sim.pose_measured[:2] - run.sim.pose_true[:2])) * 1000:.1f} mm)", True)
    steps.localize(run, f"the {obj} on the shelf")
    run.snap(f"at the shelf (estimate {run.sim.pose_measured[0]:.2f}, {run.sim.pose_measured[1]:.2f})",
             focus=T_obj[:2, 3], highlight=obj)
    run.move_torso(placement.torso, f"torso to {placement.torso:.3f} m")


def _grasp_to_set_down(run: Run, name: str, obj: str, arm: str, T_goal, extra: dict):
    """Step 2 (Algorithm 2) at the pose the robot believes it is at: the first valid grasp that
    can also set the object down at ``T_goal`` (the object does not move in the hand): the
    gripper clear there, a base pose for it; picked. Returns ``(grasp, release height m, the
    base placements to set it down)``."""
    grasps = run.query(f"grasps of the {obj} ({arm})", run.planner.grasps, name, arm=arm,
                       config=replace(run.planner.grasp_config, max_grasps=20))
    for g in grasps:
        h = steps.release_height(run, arm, name, g, T_goal)
        if h is None:
            run.check(f"grasp {g.index}: the gripper would hit the table at the goal; next grasp", False)
            continue
        T_tool_goal = T_goal @ g.T_object_tool
        T_tool_goal[2, 3] += h
        try:
            places = run.query(f"base poses to set the {obj} down with grasp {g.index} (inverse reachability)",
                               run.planner.base_poses, T_tool_goal, arm=arm)
        except PlanningFailed as exc:
            run.check(f"grasp {g.index}: no base pose to set the {obj} down ({exc.reason}); next grasp", False)
            continue
        try:
            steps.pick(run, arm, name, g, f"the {obj}")
        except PlanningFailed as exc:
            if name in run.world.objects and arm not in run.world.attached:
                run.check(f"grasp {g.index}: {exc.reason}; next grasp", False)
                continue
            raise
        run.check(f"grasp {g.index}: released {h * 1000:.1f} mm above its goal", True)
        extra["grasp"] = g.summary()
        return g, h, places
    raise Abort("no_grasp", f"no grasp of the {obj} could be executed and set down at its goal")


def _carry_to_the_goal(run: Run, obj: str, arm: str, T_goal, release: float, places, extra: dict) -> None:
    """Step 3: fold the arm with the object over the base; the base pose to set it down, the way
    there (the footprint holding the object), drive, localize on arrival."""
    att = run.world.attached[arm]
    steps.fold(run, arm, att)
    T_tool_goal = T_goal @ att.T_object_tool
    T_tool_goal[2, 3] += release
    nav, placement = steps.navigate_to_first(run, places, f"the {obj}'s place on the table", above=T_tool_goal,
                                             arm=arm, carrying=att)
    extra["place_placement"] = placement.summary()
    extra["navigation_2"] = nav.summary()
    run.base_path = nav.poses(0.05)[:, :2]
    run.snap(f"navigation plan to the table ({nav.length:.1f} m)", focus=T_goal[:2, 3], highlight=obj)
    steps.drive(run, nav, "drive to the table")
    steps.localize(run, f"the {obj}'s place on the table")
    run.move_torso(placement.torso, f"torso to {placement.torso:.3f} m")


def _set_down(run: Run, name: str, obj: str, arm: str, T_goal, release: float) -> None:
    """Step 4: place the object ``release`` m above its goal, withdraw, tuck."""
    steps.place(run, arm, name, T_goal, f"the {obj}", release_height=release)
    run.carry_footprint = run.carry_checker = None
    run.snap(f"the {obj} placed on the table", focus=T_goal[:2, 3], highlight=obj)
    steps.tuck(run, arm, f"{arm}: tuck")
    run.snap("done: the table is set", focus=T_goal[:2, 3], highlight=obj)

"""Scenario 1 (thesis Section 5.1, Algorithm 2): reaching to a shelf and grasping an object.

The base stays fixed in front of the shelf. ``validgrasp`` := the grasps of the object that are
collision-free and have an IK solution (at the lowest torso height that has any); while
``validgrasp != None``: if its reach can be planned, grasp (reach, approach, close, lift), else
check the next valid grasp; when none is left, abort the manipulation.
"""

from __future__ import annotations

import numpy as np

from cocoa_db.errors import CocoaError, PlanningFailed
from cocoa_db.query.scenarios import steps
from cocoa_db.query.scenarios.report import ScenarioReport, StepLog
from cocoa_db.query.scenarios.run import Abort, Run, ScenarioConfig, as_abort, finish, jitter_object, load_scenario_scene

__all__ = ["run_shelf", "DATABASES", "SCENE"]

#: the databases the scenario reads: ("ik", arm), ("grasp", object kind)
DATABASES = (("ik", "left_arm"), ("grasp", "can"), ("roadmap", "left_arm"))
SCENE = "shelf"


def run_shelf(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
              obj: str = "can", arm: str = "left_arm", log: StepLog | None = None) -> ScenarioReport:
    """Scenario 1 (Algorithm 2): the base fixed, grasp ``obj`` on the high shelf board with ``arm``.

    The torso rises from its lowest to its highest setting in steps until the grasp query finds
    collision-free grasps with an IK solution; then, best grasp first, the reach to its pregrasp
    is planned (the next grasp when it cannot be) and executed, the gripper approaches and closes,
    and the object is lifted by ``lift``. Success: the object, riding with the tool by FK of the
    controller's final joint states, is ``lift`` above where it lay.
    """
    sc = load_scenario_scene(SCENE, scene)
    rng = np.random.default_rng(config.seed)
    if config.seed != 0:
        sc = jitter_object(sc, obj, rng, config)
    run = Run("shelf", robot, db_dir, sc, config, out_dir, log, rest="home")
    T_start = run.world.objects[sc.object(obj).name][1].copy()
    T_goal = T_start.copy()
    T_goal[2, 3] += config.lift
    failure = None
    chosen = None
    try:
        run.snap(f"start: the {obj} on the shelf", focus=T_start[:2, 3], highlight=obj)
        _torso_to_lowest_with_grasps(run, obj, arm)
        result = run.query(f"grasps of the {obj} ({arm})", run.planner.grasps, obj, arm=arm)
        run.check(f"{len(result)} valid grasps of the {obj}", True, rejected=result.rejected,
                  note=f"best: grasp {result.best.index} (robustness {result.best.robustness:.2f})")
        run.snap(f"feasible grasp {result.best.index} chosen (collision-free, IK solution)", focus=T_start[:2, 3],
                 highlight=obj)
        steps.open_gripper(run, arm, result.best.preshape, f"{arm}: open the gripper to {result.best.preshape:.2f} rad")
        chosen, reach = _first_reachable(run, result, arm)
        if chosen is None:
            raise Abort("no_reach", f"no valid grasp of the {obj} has a plannable reach: abort manipulation")
        steps.pick(run, arm, obj, chosen, f"the {obj}", reach=reach)
        run.snap(f"the {obj} grasped and lifted", focus=T_start[:2, 3], highlight=obj)
    except (Abort, CocoaError) as exc:
        failure = as_abort(exc)
    finally:
        run.close()
    extra = {"grasp": None if chosen is None else chosen.summary()}
    return finish(run, {obj: T_goal}, failure, extra)


def _torso_to_lowest_with_grasps(run: Run, obj: str, arm: str) -> None:
    """The torso to the lowest of five settings (lowest to highest) where the robot is clear and
    the grasp query finds valid grasps of ``obj``."""
    robot = run.robot
    lo, hi = 0.0, 0.0
    if run.torso_joint is not None:
        k = robot.active_joint_names.index(run.torso_joint)
        lo, hi = float(robot.lower[k]), float(robot.upper[k])
    for h in (np.linspace(lo, hi, 5) if hi > lo else [lo]):
        q = None
        if run.torso_joint is not None:
            q = run.planner.q.copy()
            q[robot.active_joint_names.index(run.torso_joint)] = h
            if run.planner.full_checker().in_collision(q, run.planner.T_world_base):
                run.check(f"torso at {h:.2f} m: robot in collision", False)
                continue
        try:
            run.query(f"grasps of the {obj} ({arm}, torso {h:.2f} m)", run.planner.grasps, obj, arm=arm, q=q)
        except PlanningFailed:
            continue
        run.move_torso(h, f"torso to {h:.2f} m")
        return
    raise Abort("no_grasp", f"no collision-free grasp with an IK solution of the {obj} at any torso height")


def _first_reachable(run: Run, grasps, arm: str):
    """Algorithm 2's loop: the first valid grasp whose reach to its pregrasp can be planned,
    ``(Grasp, ArmPlan)``, or ``(None, None)``."""
    for g in grasps:
        try:
            reach = run.plan_arm(arm, g.q_pregrasp_arm, f"{arm}: reach the pregrasp of grasp {g.index} (arm_motion)")
        except PlanningFailed as exc:
            run.check(f"grasp {g.index}: no reach ({exc.reason}); next grasp", False)
            continue
        return g, reach
    return None, None

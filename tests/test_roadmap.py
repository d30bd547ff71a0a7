"""The arm roadmap: its store (deterministic with any number of workers, checked on open), and
arm motions planned on it, re-checked densely (0.01 rad) with the whole robot and the scene."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput, PlanningFailed, StaleDatabase
from cocoa_db.generators import roadmap as gen
from cocoa_db.query import ArmMotionConfig, Planner
from cocoa_db.stores import roadmap as store
from test_arm_motion import assert_motion_ok as assert_plan_clear

TINY = gen.RoadmapConfig(manipulator="left_arm", samples=240, neighbours=6, posture_neighbours=12,
                         samples_per_chunk=80, edges_per_chunk=300)


def assert_motion_ok(plan, robot, exact, arm_name, resolution=0.01):
    """The plan's blended path every ``resolution`` rad is clear of the robot and the scene
    (the whole-robot checker, not the arm's), within the limits, and its trajectory follows it,
    from rest to rest."""
    assert_plan_clear(plan, robot, exact, arm_name, resolution)
    pts = plan.trajectory.at_rate(1000.0)
    assert np.allclose(pts.qd[[0, -1]], 0.0)


def _datasets(path) -> dict:
    from cocoa_db import stores

    with stores.open_store(path) as s:
        return {k: s.dataset_attrs(k)["sha256"] for k in s.names()}


def test_build_is_deterministic_and_checked(tmp_path, robot):
    a = gen.build(TINY, tmp_path / "a", robot=robot, executor="serial", progress=False)
    b = gen.build(TINY, tmp_path / "b", robot=robot, executor="processes", workers=2, progress=False)
    assert _datasets(a.path) == _datasets(b.path)
    t = store.open(a.path, robot, "left_arm")
    arm = robot.manipulator("left_arm")
    # the postures first, as the SRDF has them
    named = store.postures(robot, "left_arm")
    assert set(t.postures) == {"tuck", "home"}
    for name, k in t.postures.items():
        assert np.allclose(t.nodes[k], named[name])
    assert a.counts["nodes"] == len(t.nodes) and a.counts["edges"] == len(t.edges) > 0
    # every node leaves the robot (standing as it was built) clear of itself
    from cocoa_db.collision import CollisionChecker

    full = np.repeat(t.q_rest[None], len(t.nodes), axis=0)
    full[:, list(arm.indices)] = t.nodes
    assert not CollisionChecker(robot).self_collision(full).any()
    assert np.all(t.nodes >= arm.lower) and np.all(t.nodes <= arm.upper)
    # edges: node pairs i < j, lengths their joint-space distance
    assert np.all(t.edges[:, 0] < t.edges[:, 1]) and t.edges.max() < len(t.nodes)
    assert np.allclose(t.edge_length, np.linalg.norm(t.nodes[t.edges[:, 1]] - t.nodes[t.edges[:, 0]], axis=1))
    assert sum(t.components) == len(t.nodes)
    # the rest configuration is the driving posture: the other arm tucked, the torso down
    from cocoa_db.query.navigation import navigation_configuration

    others = [i for i in range(robot.nv) if i not in set(arm.indices)]
    assert np.allclose(t.q_rest[others], navigation_configuration(robot)[others])
    # another arm's store, and a store of another robot model
    with pytest.raises(InvalidInput, match="right_arm"):
        store.open(a.path, robot, "right_arm")
    from cocoa_db import stores

    with pytest.raises(StaleDatabase, match="cocoa-db build roadmap"):
        with stores.open_store(a.path, robot_hash="0" * 16, rebuild_command=store.rebuild_command("left_arm")):
            pass


def test_config_validation():
    for bad in (dict(samples=0), dict(near_fraction=1.5), dict(edge_resolution=0.5), dict(neighbours=0),
                dict(manipulator="")):
        with pytest.raises(InvalidInput):
            gen.RoadmapConfig(**bad)
    with pytest.raises(InvalidInput, match="planner"):
        ArmMotionConfig(planner="lazyprm")
    with pytest.raises(InvalidInput, match="fallback_planner"):
        ArmMotionConfig(fallback_planner="roadmap")


@pytest.fixture(scope="module")
def planner(robot, roadmap_db):
    return Planner(robot, roadmap_db, "table_mugs", arm_motion=ArmMotionConfig(time_budget=30.0))


@pytest.fixture(scope="module")
def exact(robot, planner):
    from cocoa_db.collision import CollisionChecker

    return CollisionChecker(robot, planner.scene.collision_obstacles())


def _goals(planner, robot, n, seed=0):
    arm = robot.manipulator("left_arm")
    ch = planner.arm_checker(arm)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        g = rng.uniform(arm.lower, arm.upper)
        if not ch.in_collision(g) and robot.frame_poses(arm.full_configuration(g, planner.q), [arm.tool_frame])[0][2, 3] > 0.85:
            out.append(g)
    return out


def test_out_of_the_tuck_on_the_roadmap(planner, robot, exact):
    """From the tuck to goals above the table: planned on the roadmap, densely clear; the same
    query again (now with the checks kept) gives the same path, and so does a fresh planner."""
    arm = robot.manipulator("left_arm")
    names = []
    plans = []
    for k, g in enumerate(_goals(planner, robot, 6)):
        plan = planner.arm_motion("left_arm", None, g, seed=k)
        assert np.allclose(plan.q_start, planner.q[list(arm.indices)]) and np.allclose(plan.q_goal, g)
        assert_motion_ok(plan, robot, exact, "left_arm")
        names.append(plan.planner)
        plans.append(plan)
    assert names.count("roadmap") >= 5, names
    again = planner.arm_motion("left_arm", None, plans[-1].q_goal, seed=99)
    assert np.array_equal(again.waypoints, plans[-1].waypoints)
    fresh = planner.with_scene().arm_motion("left_arm", None, plans[-1].q_goal, seed=5)
    assert np.array_equal(fresh.waypoints, plans[-1].waypoints)
    # into the tuck: back from the last goal
    back = planner.arm_motion("left_arm", plans[-1].q_goal, planner.q[list(arm.indices)])
    assert_motion_ok(back, robot, exact, "left_arm")


def test_tool_pose_goal_and_held_object(planner, robot, exact):
    T = np.eye(4)
    T[:3, 3] = (0.95, 0.27, 0.95)
    plan = planner.arm_motion("left_arm", None, T, seed=0)
    assert_motion_ok(plan, robot, exact, "left_arm")
    T_tool_object = np.eye(4)
    T_tool_object[:3, 3] = (0.0, 0.0, -0.25)   # the can below the tool: into the table at that goal
    with pytest.raises(PlanningFailed):
        planner.arm_motion("left_arm", None, plan.q_goal, held=("can", T_tool_object))


def test_fallback_and_budget(planner, robot, exact, roadmap_db):
    """A roadmap whose nodes all stand in the table: no clear path, so RRTConnect plans; a
    budget too short for anything raises a timeout within it."""
    from cocoa_db.query.arm_motion import load_roadmap, plan_arm_motion

    arm = robot.manipulator("left_arm")
    real = load_roadmap(roadmap_db, robot, arm)
    ch = planner.arm_checker(arm)
    blocked = [q for q in real.nodes if ch.in_collision(q)][:30]
    assert len(blocked) >= 2
    fake = replace(real, checksum="fake", nodes=np.array(blocked), edges=np.array([[0, 1]], dtype=np.int32),
                   edge_length=np.array([np.linalg.norm(blocked[1] - blocked[0])]), postures={})
    q0 = planner.q[list(arm.indices)]
    goal = _goals(planner, robot, 1, seed=3)[0]
    plan = plan_arm_motion(ch, q0, goal[None], ArmMotionConfig(time_budget=30.0), seed=0, roadmap=fake)
    assert plan.planner == "rrtconnect"
    assert_motion_ok(plan, robot, exact, "left_arm")
    t = time.perf_counter()
    with pytest.raises(PlanningFailed) as e:
        plan_arm_motion(ch, q0, goal[None], ArmMotionConfig(time_budget=1e-4, fallback_planner="rrtconnect"), seed=0,
                        roadmap=fake)
    assert e.value.reason == "timeout"
    assert time.perf_counter() - t < 1.0
    # without a roadmap store the default planner is its fallback
    assert Planner(robot, None, "table_mugs").arm_motion("left_arm", None, goal, seed=0).planner in ("rrtconnect", "direct")


def test_build_missing_and_cli(tmp_path, robot, roadmap_db):
    """``build_missing`` knows the roadmap; ``cocoa-db verify --robot`` checks one."""
    import json

    from click.testing import CliRunner

    from cocoa_db.cli.main import cli
    from cocoa_db.generators.missing import KINDS, small_config, store_path

    assert "roadmap" in KINDS
    assert store_path(tmp_path, "roadmap", "left_arm", robot) == store.path(tmp_path, "left_arm")
    assert small_config("roadmap", "left_arm", robot).samples == 1500
    res = CliRunner().invoke(cli, ["verify", str(store.path(roadmap_db, "left_arm")), "--robot", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["format"] == store.FORMAT and out["robot_check"] == "robot hash matches the robot model"
    res = CliRunner().invoke(cli, ["build", "roadmap", "--out", str(tmp_path), "--samples", "0"])
    assert res.exit_code == 2 and "samples" in res.output

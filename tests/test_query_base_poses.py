"""Base placement queries: every placement re-verified (footprint, FK, whole-robot collision), and
the robot can drive there."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cocoa_db.errors import DatabaseError, PlanningFailed
from cocoa_db.query import BasePoseConfig, Planner


@pytest.fixture(scope="module")
def db(knife_db):
    """Coarse databases: reachability at 0.15 m / 72 rotations, its inverse, the knife's grasps (conftest)."""
    return knife_db


@pytest.fixture(scope="module")
def planner(db, robot):
    return Planner(robot, db, "apartment")


def verify_placement(planner, robot, p, target_object=None):
    from cocoa_db.collision import CollisionChecker
    from cocoa_db.spatial import planar_transform

    arm = robot.manipulator("left_arm")
    b = planner.scene.bounds
    assert b[0, 0] <= p.pose[0] <= b[0, 1] and b[1, 0] <= p.pose[1] <= b[1, 1]
    assert np.allclose(p.T_world_base, planar_transform(*p.pose[:3]))
    torso = robot.active_joint_names.index("torso_lift")
    assert p.q[torso] == pytest.approx(p.pose[3])
    assert robot.lower[torso] <= p.pose[3] <= robot.upper[torso]
    # FK reaches the target
    T = p.T_world_base @ robot.frame_poses(p.q, [arm.tool_frame])[0]
    assert np.abs(T - p.T_world_tool).max() < 1e-6
    # the whole robot there, and the tucked robot driving in, are collision-free (exact geometry)
    exclude = [target_object] if target_object else []
    exact = CollisionChecker(robot, planner.scene.collision_obstacles(exclude=exclude))
    assert not exact.in_collision(p.q, p.T_world_base), exact.colliding_pairs(p.q, p.T_world_base)
    assert not exact.in_collision(planner.q_navigation, p.T_world_base)


def test_knife_placements(planner, robot):
    res = planner.base_poses("knife")
    assert res.method == "inverse_reachability"
    assert 1 <= len(res) <= planner.base_config.n
    assert 1 <= res.tried_to_first <= res.candidates_tried
    # the count to the first is its position in the order tried: every one before was rejected
    assert res.tried_to_first == res.placements[0].candidate + 1
    assert [p.candidate for p in res] == sorted(p.candidate for p in res)
    assert sum(res.rejected.values()) >= res.tried_to_first - 1
    assert res.time_to_first <= res.time
    for p in res:
        verify_placement(planner, robot, p, "knife")
        assert p.grasp_index is not None and p.q_pregrasp_arm is not None
    # the robot can drive there from the start
    nav = planner.navigate("start", res.best.base_pose, seed=0)
    assert np.allclose(nav.goal[:2], res.best.pose[:2])


def test_then_grasp_from_there(planner, robot):
    """The scenario's chain: place the base, then the grasp query at that base pose and torso."""
    best = planner.base_poses("knife").best
    q = planner.q_navigation.copy()
    q[robot.active_joint_names.index("torso_lift")] = best.torso
    grasps = planner.grasps("knife", T_world_base=best.T_world_base, q=q)
    assert len(grasps) >= 1


def test_uniform_baseline(planner, robot):
    res = planner.base_poses("knife", method="uniform", seed=3, config=replace(planner.base_config, n=2))
    assert res.method == "uniform" and len(res) >= 1
    for p in res:
        verify_placement(planner, robot, p, "knife")
    d = res.distribution
    knife = planner.scene.object("knife").T_world_object[:2, 3]
    # OpenRAVE's sampler: within +-1 m of the target (the grasp point, centimetres from the knife's frame)
    assert np.all(np.abs(d[:, :2] - knife) <= 1.0 + 0.15)


def test_tool_pose_target(planner, robot):
    T = np.eye(4)
    T[:3, 3] = (5.8, 3.3, 0.95)           # 20 cm above the dining table's near edge
    res = planner.base_poses(T, config=BasePoseConfig(n=2))
    assert res.target == "pose"
    for p in res:
        verify_placement(planner, robot, p)
        assert np.allclose(p.T_world_tool, T)
    far = T.copy()
    far[2, 3] = 3.5
    with pytest.raises(PlanningFailed):
        planner.base_poses(far)


def test_unreachable_from_the_closet(db, robot):
    # standing in the doorless closet, no placement is connected to the robot
    p = Planner(robot, db, "apartment", base_pose=(0.6, 0.6, 0.0))
    with pytest.raises(PlanningFailed):
        p.base_poses("knife", config=BasePoseConfig(max_candidates=50))


def test_cli_base_placement(db, tmp_path):
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    png = tmp_path / "placement.png"
    r = CliRunner().invoke(cli, ["base-placement", "--scene", "apartment", "--object", "knife", "--db", str(db),
                                 "-o", str(png), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["target"] == "knife" and len(d["placements"]) >= 1
    assert png.stat().st_size > 10_000
    r = CliRunner().invoke(cli, ["base-placement", "--scene", "apartment", "--object", "knife", "--db", str(db)])
    assert r.exit_code == 0 and "verified base placements" in r.output


def test_missing_inverse_reachability(tmp_path, robot, db):
    import shutil

    shutil.copy(db / "grasp.left_gripper.knife.h5", tmp_path)
    p = Planner(robot, tmp_path, "apartment")
    with pytest.raises(DatabaseError, match="inverse_reachability.left_arm.h5"):
        p.base_poses("knife")


def test_first_only_repeat_and_fresh_agree(planner, db, robot):
    """The kept candidate list replays the same order: a repeated query and a fresh Planner give
    the same first placement, verified."""
    cfg = replace(planner.base_config, first_only=True)
    a = planner.base_poses("knife", config=cfg)
    b = planner.base_poses("knife", config=cfg)
    c = Planner(robot, db, "apartment").base_poses("knife", config=cfg)
    assert len(a) == 1 and a.tried_to_first == 1 + a.best.candidate
    assert np.array_equal(a.best.pose, b.best.pose) and np.array_equal(a.best.pose, c.best.pose)
    assert a.discarded == b.discarded == c.discarded
    kept = [k for k in planner._placement_cache if k[0] == "irm"]
    assert len(kept) == len(set(kept)) >= 1      # the list is kept after a query that stopped drawing from it
    verify_placement(planner, robot, a.best, "knife")
    assert set(a.stages) >= {"targets", "ik", "arm_collision", "robot_collision"}
    assert all(v >= 0 for v in a.stages.values())


def test_scene_aware_without_floor_map(planner, robot):
    """Without the floor map's mask the candidates are still weighted by its clear fraction: the
    first ones over the coffee table stand on clear floor (they used to be all in furniture)."""
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    T[:3, 3] = (1.5, 3.9, 0.65)
    res = planner.base_poses(T, config=BasePoseConfig(n=1, use_floor_map=False, max_candidates=50))
    verify_placement(planner, robot, res.best)
    assert res.rejected["base_in_collision"] < res.candidates_tried
    checker, floor = planner.footprint_checker()
    d = res.distribution[:10]
    assert floor.free(d[:, 0], d[:, 1]).mean() >= 0.5


def test_cache_follows_the_scene(db, robot):
    """Moving the target object drops the kept candidates: the placement reaches the new pose."""
    p = Planner(robot, db, "apartment")
    first = p.base_poses("knife", config=BasePoseConfig(n=1))
    T = p.scene.object("knife").T_world_object.copy()
    T[0, 3] -= 0.2                        # along the shelf's top board
    p.move_object("knife", T)
    moved = p.base_poses("knife", config=BasePoseConfig(n=1))
    g = moved.best.grasp_index
    assert np.allclose(moved.best.T_world_tool, T @ p.grasp_table(robot.manipulator("left_arm"), "knife").Ts_object_gripper[g])
    assert not np.allclose(first.best.T_world_tool, moved.best.T_world_tool)
    verify_placement(p, robot, moved.best, "knife")


def test_spread_keeps_poses_apart():
    from cocoa_db.query.base_poses import spread

    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(0, 1, 2000), rng.uniform(0, 1, 2000), rng.uniform(-np.pi, np.pi, 2000)])
    keep = spread(P, 60, 0.15, 0.5)
    assert 10 <= len(keep) <= 60 and len(set(keep.tolist())) == len(keep)
    Q = P[keep]
    for i in range(len(Q)):
        for j in range(i):
            d = np.hypot(*(Q[i, :2] - Q[j, :2]))
            a = abs((Q[i, 2] - Q[j, 2] + np.pi) % (2 * np.pi) - np.pi)
            assert d >= 0.15 or a >= 0.5
    assert keep[0] == 0     # the best first


def test_start_in_collision(db, robot):
    """Standing inside the sofa: the same PlanningFailed as navigate, from Python and the CLI."""
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    p = Planner(robot, db, "apartment", base_pose=(1.6, 5.45, 0.0))
    with pytest.raises(PlanningFailed) as e:
        p.base_poses("knife")
    assert e.value.reason == "start_in_collision"
    with pytest.raises(PlanningFailed) as e2:
        p.navigate(None, "at_shelf")
    assert e2.value.reason == "start_in_collision"
    r = CliRunner().invoke(cli, ["query", "base-placement", "--scene", "apartment", "--object", "knife", "--db", str(db),
                                 "--start", "1.6", "5.45", "0"])
    assert r.exit_code == 2, r.output
    assert "start pose" in r.output and "Traceback" not in r.output

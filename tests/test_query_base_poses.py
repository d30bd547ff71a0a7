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

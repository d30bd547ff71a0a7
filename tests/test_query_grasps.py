"""Grasp queries: every returned grasp is re-verified by FK and by an independent collision check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cocoa_db.errors import DatabaseError, PlanningFailed
from cocoa_db.query import GraspQueryConfig, Planner

# coarse grasp databases: a 0.04 m ray grid, no robustness samples, one standoff
COARSE = dict(grid_spacing=0.04, robust_samples=0, standoffs=(0.0,))


@pytest.fixture(scope="module")
def db(tmp_path_factory, robot):
    from cocoa_db.generators.grasp import GraspConfig, build
    from cocoa_db.objects import load_object

    out = tmp_path_factory.mktemp("grasp_db")
    for name in ("mug", "can"):
        build(GraspConfig(**COARSE), out, obj=load_object(name), robot=robot, executor="serial", progress=False)
    return out


@pytest.fixture(scope="module")
def mugs(db, robot):
    return Planner(robot, db, "table_mugs")


def verify_grasp(planner, robot, g):
    """FK of the IK solutions equals the grasp and pregrasp poses; the robot is collision-free
    with the scene (the object's own contact with the gripper allowed, nothing else); the
    approach is clear at 0.01 rad."""
    from cocoa_db.collision import CollisionChecker
    from cocoa_db.query.grasps import _gripper_links

    arm = robot.manipulator(g.arm)
    o = planner.scene.object(g.object)
    assert np.allclose(g.T_world_tool, o.T_world_object @ g.T_object_tool)
    for q, T in ((g.q, g.T_world_tool), (g.q_pregrasp, g.T_world_pregrasp)):
        T_fk = g.T_world_base @ robot.frame_poses(q, [arm.tool_frame])[0]
        assert np.abs(T_fk - T).max() < 1e-6
    assert np.allclose(g.q[list(arm.indices)], g.q_arm)
    grip = [robot.active_joint_names.index(j) for j in arm.gripper_joint_names]
    assert np.allclose(g.q[grip], g.preshape)
    others = CollisionChecker(robot, planner.scene.collision_obstacles(exclude=[g.object]))
    steps = int(np.ceil(np.abs(g.q_pregrasp_arm - g.q_arm).max() / 0.01)) + 1
    approach = np.linspace(g.q_pregrasp, g.q, steps)
    assert not others.in_collision(approach, g.T_world_base).any()
    target = CollisionChecker(robot, [planner.scene.object_obstacle(g.object)])
    links = set(_gripper_links(robot, arm))
    link_of = {geom.name: robot.model.frames[geom.parentFrame].name for geom in robot.collision_model.geometryObjects}
    for q in approach:
        for a, b in target.colliding_pairs(q, g.T_world_base):
            robot_geom = a if not a.startswith("obstacle:") else b
            if robot_geom in link_of:   # a robot-robot pair would be a self collision
                assert link_of[robot_geom] in links, (a, b)


@pytest.mark.parametrize("mug, arm", [("mug_1", "left_arm"), ("mug_3", "left_arm"), ("mug_5", "right_arm")])
def test_valid_grasps_verified(mugs, robot, mug, arm):
    res = mugs.grasps(mug, arm=arm)
    assert 1 <= len(res) <= mugs.grasp_config.max_grasps
    assert [g.index for g in res] == sorted(g.index for g in res)   # best first, as stored
    for g in res:
        verify_grasp(mugs, robot, g)
    assert res.tested <= res.stored
    assert sum(res.rejected.values()) <= res.tested


def test_left_arm_cannot_reach_far_right_mug(mugs):
    with pytest.raises(PlanningFailed) as e:
        mugs.grasps("mug_5", arm="left_arm")
    assert e.value.reason == "no_ik"


def test_base_pose_argument(mugs, robot):
    # moving the base back by 0.6 m takes every mug out of reach
    with pytest.raises(PlanningFailed) as e:
        mugs.grasps("mug_1", base_pose=(-0.6, 0.0, 0.0))
    assert e.value.reason == "no_ik"
    res = mugs.grasps("mug_1", base_pose=(0.05, 0.0, 0.0), config=GraspQueryConfig(max_grasps=2))
    assert len(res) == 2
    for g in res:
        verify_grasp(mugs, robot, g)


def test_shelf_can(db, robot):
    p = Planner(robot, db, "shelf")
    res = p.grasps("can")
    for g in res:
        verify_grasp(p, robot, g)


def test_cli_query_grasp(db):
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    r = CliRunner().invoke(cli, ["query", "grasp", "--scene", "shelf", "--object", "can", "--db", str(db), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["object"] == "can" and d["valid"] == len(d["grasps"]) >= 1
    assert len(d["grasps"][0]["q_arm"]) == 7
    r = CliRunner().invoke(cli, ["query", "grasp", "--scene", "shelf", "--object", "can", "--db", str(db)])
    assert r.exit_code == 0 and "valid grasps of 'can'" in r.output


def test_missing_database(tmp_path, robot):
    p = Planner(robot, tmp_path, "table_mugs")
    with pytest.raises(DatabaseError, match="cocoa-db build grasp --object mug"):
        p.grasps("mug_1")
    with pytest.raises(DatabaseError, match="db_dir"):
        Planner(robot, None, "table_mugs").grasps("mug_1")


def test_stale_grasp_database(db, tmp_path, robot):
    """Grasps computed for another mesh (here: the mug's, filed as the can's) are refused."""
    import shutil

    from cocoa_db.errors import StaleDatabase

    shutil.copy(db / "grasp.left_gripper.mug.h5", tmp_path / "grasp.left_gripper.can.h5")
    with pytest.raises(StaleDatabase, match="cocoa-db build grasp --object can"):
        Planner(robot, tmp_path, "shelf").grasps("can")


def test_ranked_by_the_reachability_map(db, knife_db, robot, tmp_path):
    """With the arm's reachability store in the folder, the grasps it holds reachable are tested
    first: fewer tested for the same number of valid grasps, each verified as before."""
    import shutil

    from cocoa_db import stores

    shutil.copy(db / "grasp.left_gripper.mug.h5", tmp_path)
    shutil.copy(knife_db / "reachability.left_arm.h5", tmp_path)
    ranked = Planner(robot, tmp_path, "table_mugs")
    plain = Planner(robot, db, "table_mugs")
    arm = robot.manipulator("left_arm")
    assert ranked._reachability_map(arm) is not None and plain._reachability_map(arm) is None
    for mug in ("mug_1", "mug_3"):
        a, b = ranked.grasps(mug), plain.grasps(mug)
        assert len(a) == len(b) and a.tested <= b.tested
        for g in a:
            verify_grasp(ranked, robot, g)
        assert [g.index for g in a] == sorted(g.index for g in a)
        assert {"rank", "ik", "approach"} <= set(a.stages)
    # the lazy map answers as the eager one
    lazy = ranked._reachability_map(arm)
    from cocoa_db.query.reachability import ReachabilityMap

    eager = ReachabilityMap.load(stores.reachability.path(tmp_path, "left_arm"), arm=arm)
    rng = np.random.default_rng(1)
    qs = rng.uniform(arm.lower, arm.upper, size=(40, arm.dof))
    Ts = arm.fk(qs)
    assert np.array_equal(lazy.solution_counts(Ts), eager.solution_counts(Ts))
    assert eager.is_reachable(Ts).mean() > 0.3


def test_lazy_grasp_table(db):
    """The query's grasp table reads a dataset when first used, and gives what the eager read gives."""
    from cocoa_db import stores

    path = db / "grasp.left_gripper.mug.h5"
    eager = stores.grasp.open(path)
    lazy = stores.grasp.open(path, lazy=True)
    assert "contacts" not in vars(lazy)
    assert len(lazy) == len(eager) and np.array_equal(lazy.Ts_object_gripper, eager.Ts_object_gripper)
    assert "contacts" not in vars(lazy) and "epsilon" in vars(lazy)
    assert np.array_equal(lazy.contacts, eager.contacts, equal_nan=True)
    assert lazy.object_name == eager.object_name and np.allclose(lazy.approach_axis_tool, eager.approach_axis_tool)


def test_gripper_sweep_agrees_with_the_steps(mugs, robot):
    """The gripper's approach check tries each part's sweep first (one check instead of one per
    0.01 m); its verdict is the step-by-step check's on every stored grasp of three mugs, both
    verdicts occurring."""
    from cocoa_db.query.grasps import _grasp_poses

    arm = robot.manipulator("left_arm")
    fast, steps = [], []
    for mug in ("mug_1", "mug_2", "mug_3"):
        o = mugs.scene.object(mug)
        table = mugs.grasp_table(arm, o.kind)
        poses = _grasp_poses(robot, arm, table, o.T_world_object, mugs.T_world_base, mugs.q, 0.08)
        for g in range(len(table)):
            gc = mugs.gripper_checker(arm, float(table.preshape[g]), o.name)
            for sweep, out in ((True, fast), (False, steps)):
                out.append(gc.approach_clear(poses.Ts_world_tool[g], table.approach_axis_tool, 0.08, sweep=sweep))
    assert fast == steps and 0 < sum(fast) < len(fast)


def test_without_approach(mugs, robot):
    """approach_distance 0: each grasp's pregrasp is the grasp itself, verified as any other."""
    res = mugs.grasps("mug_1", config=GraspQueryConfig(approach_distance=0.0, max_grasps=2))
    assert len(res) == 2
    for g in res:
        assert np.array_equal(g.q_pregrasp_arm, g.q_arm)
        verify_grasp(mugs, robot, g)


def test_cold_planner_shares_the_robot_parts_and_answers_the_same(db, mugs, robot):
    """A second Planner of the robot (issue 20, cold start) reuses the first's robot-only parts:
    the arm's collision template (its trimmed geometry, the cull's robot boxes) and the gripper's
    links at the opening; what it builds itself holds the scene alone. Its grasps equal those of
    a Planner whose checkers are each built from scratch (no shared part)."""
    from cocoa_db.query.arm_motion import ArmCollisionModel
    from cocoa_db.query.grasps import GripperChecker

    first = mugs.grasps("mug_1")
    cold = Planner(robot, db, "table_mugs")
    again = cold.grasps("mug_1")
    arm = robot.manipulator("left_arm")
    preshape = float(cold.grasp_table(arm, "mug").preshape[first.best.index])
    assert cold.gripper_checker(arm, preshape, "mug_1").parts is mugs.gripper_checker(arm, preshape, "mug_1").parts
    a, b = cold.arm_checker(arm, touching="mug_1"), mugs.arm_checker(arm, touching="mug_1")
    assert a is not b and a.template is b.template
    assert [g.index for g in again] == [g.index for g in first]
    for g, h in zip(again, first):
        np.testing.assert_array_equal(g.q, h.q)
        np.testing.assert_array_equal(g.q_pregrasp, h.q_pregrasp)
    # from scratch: checkers without the shared parts (and so without their memos)
    scratch, built = Planner(robot, db, "table_mugs"), []

    def arm_checker(arm_, q_rest=None, T_world_base=None, *, touching=None, **kw):
        built.append("arm")
        return ArmCollisionModel(robot, arm_, scratch._obstacles(()), q_rest, T_world_base,
                                 allowed_contacts=[(link, touching) for link in _links(robot, arm_)])

    def gripper_checker(arm_, p, target):
        built.append("gripper")
        return GripperChecker(robot, arm_, p, scratch._obstacles((target,)))

    scratch.arm_checker, scratch.gripper_checker = arm_checker, gripper_checker
    alone = scratch.grasps("mug_1")
    assert {"arm", "gripper"} <= set(built)
    assert scratch.arm_checker(arm, cold.q, cold.T_world_base, touching="mug_1").template is not a.template
    assert [g.index for g in alone] == [g.index for g in first]
    for g, h in zip(alone, first):
        np.testing.assert_array_equal(g.q, h.q)
        np.testing.assert_array_equal(g.q_pregrasp, h.q_pregrasp)


def _links(robot, arm):
    from cocoa_db.query.grasps import _gripper_links

    return _gripper_links(robot, arm)


def test_query_table_holds_the_stored_datasets(db):
    """Format 2: a query's first call reads the packed query table once (not the 8 datasets);
    its transforms are rows_to_transforms of the stored rows, bit for bit, and its columns the
    stored datasets."""
    from cocoa_db import stores
    from cocoa_db.spatial import rows_to_transforms

    path = db / "grasp.left_gripper.mug.h5"
    eager = stores.grasp.open(path)
    lazy = stores.grasp.open(path, lazy=True)
    assert eager.attrs["format_version"] == 2 and stores.grasp.QUERY_TABLE in lazy._store.names()
    assert len(lazy) == len(eager) > 0
    assert {"Ts_object_gripper", "preshape", "finger_values", "standoff"} <= set(vars(lazy))   # one read gave all
    assert "T_object_gripper" not in vars(lazy)
    np.testing.assert_array_equal(lazy.Ts_object_gripper, rows_to_transforms(eager.T_object_gripper))
    for name in ("finger_values",) + stores.grasp.QUERY_COLUMNS:
        assert np.array_equal(getattr(lazy, name), getattr(eager, name), equal_nan=True), name
        assert getattr(lazy, name).flags.c_contiguous


def test_format_1_store_answers_the_same(db, robot, tmp_path, monkeypatch):
    """A store written before format 2 (no query table) is still read, dataset by dataset, and
    gives the same grasps; a format this cocoa-db does not know is refused with the rebuild."""
    from cocoa_db import stores
    from cocoa_db.errors import StaleDatabase
    from cocoa_db.generators import grasp as gen
    from cocoa_db.generators.grasp import GraspConfig, build
    from cocoa_db.objects import load_object

    old = tmp_path / "old"
    old.mkdir()
    with monkeypatch.context() as m:      # the format 1 writer: no query table
        m.setattr(stores.grasp, "FORMAT_VERSION", 1)
        m.setattr(gen, "_write_query_table", lambda w, F: None)
        build(GraspConfig(**COARSE), old, obj=load_object("can"), robot=robot, executor="serial", progress=False)
    table = stores.grasp.open(old / "grasp.left_gripper.can.h5", lazy=True)
    assert table.attrs["format_version"] == 1 and not table._packed
    a, b = Planner(robot, db, "shelf").grasps("can"), Planner(robot, old, "shelf").grasps("can")
    assert [g.index for g in a] == [g.index for g in b] and len(a) > 0
    for g, h in zip(a, b):
        np.testing.assert_array_equal(g.q, h.q)
        np.testing.assert_array_equal(g.T_object_tool, h.T_object_tool)
        assert (g.epsilon, g.standoff, g.preshape) == (h.epsilon, h.standoff, h.preshape)
    monkeypatch.setattr(stores.grasp, "READ_VERSIONS", (1,))
    with pytest.raises(StaleDatabase, match="format version 2.*rebuild with: cocoa-db build grasp"):
        stores.grasp.open(db / "grasp.left_gripper.mug.h5", lazy=True)

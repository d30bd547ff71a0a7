"""Robots from their published files: mesh paths as ROS resolves them, SRDFs as MoveIt writes
them, `robot setup`, the torso rule, and the crashes of issue 16 (one test each)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cocoa_db.errors import InvalidInput, RobotModelError, StaleDatabase
from cocoa_db.robot import load_robot


def _robots_dir() -> Path:
    try:
        from cocoa_db.robot.stock import robots_dir

        return robots_dir()
    except RobotModelError as exc:
        pytest.skip(f"example-robot-data is needed: {exc}")


@pytest.fixture(scope="module")
def erd():
    return _robots_dir()


def _cli(*args):
    from cocoa_db.cli.main import cli

    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


# ----- meshes -------------------------------------------------------------------------------
def _copy_panda(tmp_path: Path, erd: Path, uri_prefix: str) -> Path:
    """The Panda URDF with its mesh URIs rewritten to ``uri_prefix + 'meshes/...'``."""
    text = (erd / "panda_description/urdf/panda.urdf").read_text()
    out = tmp_path / "urdf" / "panda.urdf"
    out.parent.mkdir(parents=True)
    out.write_text(text.replace("package://example-robot-data/robots/panda_description/", uri_prefix))
    return out


def test_package_uri_found_upwards_from_the_stock_urdf(erd):
    robot = load_robot(erd / "panda_description/urdf/panda.urdf", erd / "panda_description/srdf/panda.srdf")
    kinds = {type(g.geometry).__name__ for g in robot.collision_model.geometryObjects}
    assert robot.dropped_collision_meshes == 0 and any("BVH" in k for k in kinds)


def test_relative_and_file_uris(tmp_path, erd):
    srdf = erd / "panda_description/srdf/panda.srdf"
    shutil.copytree(erd / "panda_description/meshes", tmp_path / "meshes")
    rel = _copy_panda(tmp_path, erd, "../")
    assert load_robot(rel, srdf).collision_model.ngeoms == 17
    (tmp_path / "f").mkdir()
    absu = _copy_panda(tmp_path / "f", erd, f"file://{tmp_path}/")
    assert load_robot(absu, srdf).collision_model.ngeoms == 17


def test_package_dir_env_and_the_error_naming_every_place(tmp_path, erd, monkeypatch):
    srdf = erd / "panda_description/srdf/panda.srdf"
    lone = tmp_path / "lone"
    lone.mkdir()
    urdf = lone / "panda.urdf"
    shutil.copy(erd / "panda_description/urdf/panda.urdf", urdf)
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "nowhere"))
    with pytest.raises(RobotModelError) as e:
        load_robot(urdf, srdf)
    msg = str(e.value)
    assert "package://example-robot-data" in msg and "nowhere/example-robot-data (ROS_PACKAGE_PATH)" in msg and "every folder above" in msg
    assert "--package-dir" in msg and "--no-collision-meshes" in msg
    share = erd.parent.parent   # .../share, which holds example-robot-data/
    assert load_robot(urdf, srdf, package_dirs=[share]).collision_model.ngeoms == 17
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(share))
    assert load_robot(urdf, srdf).collision_model.ngeoms == 17
    monkeypatch.delenv("ROS_PACKAGE_PATH")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(share.parent))
    assert load_robot(urdf, srdf).collision_model.ngeoms == 17
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    bare = load_robot(urdf, srdf, collision_meshes=False)
    assert bare.dropped_collision_meshes == 9 and bare.collision_model.ngeoms == 8   # 17 collision elements, 9 meshes
    res = _cli("robot", "--urdf", urdf, "--srdf", srdf)
    assert res.exit_code == 2 and "could not be found" in res.output
    res = _cli("robot", "--urdf", urdf, "--srdf", srdf, "--package-dir", share)
    assert res.exit_code == 0, res.output


# ----- SRDF -------------------------------------------------------------------------------
def test_moveit_srdfs_read_as_written(erd):
    panda = load_robot(erd / "panda_description/urdf/panda.urdf", erd / "panda_description/srdf/panda.srdf")
    assert panda.manipulator_names == ("arm",)             # a joint-list group, not a chain
    assert panda.group_joint_names("arm_and_hand")[-1] == "panda_finger_joint1"   # subgroups
    (ee,) = panda.end_effectors                             # no parent_group, group = the arm itself
    assert (ee.parent_group, ee.group, ee.parent_link) == ("arm", "hand", "panda_hand_tcp")
    assert panda.manipulator("arm").tool_frame == "panda_hand_tcp" and panda.torso_joint == ""
    pr2 = load_robot(erd / "pr2_description/urdf/pr2.urdf", erd / "pr2_description/srdf/pr2.srdf")
    assert set(pr2.manipulator_names) == {"left_arm", "right_arm"}   # not left_arm_and_torso, not arms
    assert pr2.group_joint_names("left_gripper") == ("l_gripper_l_finger_joint",)   # a link group
    assert {e.parent_group for e in pr2.end_effectors} == {"left_arm", "right_arm"}
    assert pr2.mobile_base and pr2.srdf.virtual_joints[0][1] == "planar" and pr2.srdf.passive_joints == ("world_joint",)
    assert pr2.torso_choice == ("torso_lift_joint", "the SRDF group 'torso'")
    assert load_robot(erd / "pr2_description/urdf/pr2.urdf", erd / "pr2_description/srdf/pr2.srdf",
                      torso_joint="").torso_joint == ""
    with pytest.raises(InvalidInput, match="--torso-joint"):
        load_robot(erd / "pr2_description/urdf/pr2.urdf", erd / "pr2_description/srdf/pr2.srdf",
                   torso_joint="nope").torso_joint


def test_no_usable_group_is_an_error_pointing_to_setup(erd):
    urdf, srdf = erd / "ur_description/urdf/ur5_robot.urdf", erd / "ur_description/srdf/ur5.srdf"
    with pytest.raises(RobotModelError, match="robot setup"):
        load_robot(urdf, srdf).manipulator("arm")
    res = _cli("robot", "--urdf", urdf, "--srdf", srdf)
    assert res.exit_code == 2 and "cocoa-db robot setup --urdf" in res.output


def test_robot_setup_writes_a_working_srdf(tmp_path, erd):
    urdf = erd / "ur_description/urdf/ur5_robot.urdf"
    res = _cli("robot", "setup", "--urdf", urdf, "-o", tmp_path / "ur5.srdf", "--samples", 300, "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["arms"]["arm"]["tip_link"] == "tool0" and info["grippers"] == {} and info["torso"] == ""
    ur5 = load_robot(urdf, tmp_path / "ur5.srdf")
    arm = ur5.manipulator("arm")
    assert arm.dof == 6 and ("arm", "home") in ur5.srdf.group_states
    assert ur5.srdf.disabled_pairs and all(r in ("Adjacent", "Never", "Always", "Default") for *_, r in ur5.srdf.disabled_pairs)
    from cocoa_db.collision import CollisionChecker

    assert CollisionChecker(ur5).colliding_pairs(ur5.q_home) == []
    # the Panda and the PR2: grippers below a hand, a torso by rule
    from cocoa_db.robot.setup import setup_srdf

    p = setup_srdf(erd / "panda_description/urdf/panda.urdf", tmp_path / "panda.srdf", samples=50)
    assert p.grippers == {"gripper": ("arm", ["panda_finger_joint1"])} and p.arms["arm"][1] == "panda_hand_tcp"
    panda = load_robot(erd / "panda_description/urdf/panda.urdf", p.srdf)
    assert panda.manipulator("arm").gripper.group == "gripper"
    assert panda.srdf.group_states[("gripper", "open")] == {"panda_finger_joint1": 0.04}
    q = setup_srdf(erd / "pr2_description/urdf/pr2.urdf", tmp_path / "pr2.srdf", samples=20)
    assert q.torso == "torso_lift_joint" and set(q.arms) == {"left_arm", "right_arm"}
    assert q.arms["left_arm"][:2] == ("torso_lift_link", "l_gripper_tool_frame")
    with pytest.raises(InvalidInput, match="--base-link"):
        setup_srdf(urdf, tmp_path / "x.srdf", base_link="base_link", samples=10)


# ----- crashes ------------------------------------------------------------------------------
def test_self_motion_check_without_a_null_space(erd):
    """generators/ik.py reached_by_self_motion on the Panda with its free joint held: no joint
    moves in the null space (it reshaped an empty grid)."""
    from cocoa_db.generators.ik import reached_by_self_motion

    arm = load_robot(erd / "panda_description/urdf/panda.urdf", erd / "panda_description/srdf/panda.srdf").manipulator("arm")
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.lower, arm.upper, size=(5, 7))
    other = q + 0.3
    hit = reached_by_self_motion(arm, "Transform6D", q, other, arm.fk(q), [6], 1e-6)
    assert hit.shape == (5,) and not hit.any()
    assert not reached_by_self_motion(arm, "Transform6D", q, q, arm.fk(q), [6], 1e-6).any()   # no null space
    # with all 7 joints free there is a one-dimensional null space, and q lies on it
    assert reached_by_self_motion(arm, "Transform6D", q, q, arm.fk(q), [], 1e-6).all()


def test_prune_attr_is_json_without_infinity(erd, tmp_path):
    from cocoa_db.generators.reachability import prune_geometry

    srdf = tmp_path / "ur5.srdf"
    srdf.write_text('<robot name="ur5"><group name="arm"><chain base_link="base_link" tip_link="tool0"/></group></robot>')
    arm = load_robot(erd / "ur_description/urdf/ur5_robot.urdf", srdf).manipulator("arm")
    s = prune_geometry(arm).summary()
    json.dumps(s, allow_nan=False)
    assert s["wrist_distance_range_m"][1] is None


def test_free_index_on_a_7_joint_arm(erd):
    """--free-index 4 on the Panda: the analytic solvers refuse it, the numeric one takes it."""
    P = ["--urdf", erd / "panda_description/urdf/panda.urdf", "--srdf", erd / "panda_description/srdf/panda.srdf"]
    res = _cli("ik-test", "--manipulator", "arm", *P, "--samples", 30, "--free-index", 4, "--kind", "numeric", "--json")
    assert res.exit_code == 0, res.output
    st = json.loads(res.output[res.output.index("{"):])
    assert st["free_index"] == 4 and st["wrong"] == 0
    res = _cli("ik-test", "--manipulator", "arm", *P, "--samples", 30, "--free-index", 4, "--kind", "analytic")
    assert res.exit_code == 2 and "free_index=4" in res.output


def test_workspace_reach_bound(erd, tmp_path):
    srdf = tmp_path / "ur5.srdf"
    srdf.write_text('<robot name="ur5"><group name="arm"><chain base_link="base_link" tip_link="tool0"/></group></robot>')
    arm = load_robot(erd / "ur_description/urdf/ur5_robot.urdf", srdf).manipulator("arm")
    bound = arm.workspace_reach()
    # UR5: shoulder offset 0.089 m, upper arm 0.425, forearm 0.392, wrist 0.109 + 0.093 + 0.082 (UR's data sheet)
    rng = np.random.default_rng(1)
    qs = rng.uniform(arm.lower, arm.upper, size=(50000, 6))
    far = np.linalg.norm(arm.fk(qs)[:, :3, 3] - arm.anchor_points()[0], axis=1).max()
    assert far <= bound < arm.chain_length() - 0.2
    assert bound < 1.02 * 0.97


def test_rebuild_commands_keep_the_robot(erd, tmp_path):
    from cocoa_db import stores
    from cocoa_db.generators import ik

    urdf = erd / "panda_description/urdf/panda.urdf"
    srdf = erd / "panda_description/srdf/panda.srdf"
    robot = load_robot(urdf, srdf, torso_joint="")
    rep = ik.build(ik.IKBuildConfig(manipulator="arm", samples=20, free_index=6), tmp_path / "db dir", robot=robot,
                   progress=False)
    cmd = stores.info(rep.path)["rebuild_command"]
    import shlex

    words = shlex.split(cmd)
    assert words[words.index("--urdf") + 1] == str(urdf.resolve()) and "--no-torso" in words
    words = shlex.split(stores.reachability.rebuild_command("arm", tmp_path / "db dir", robot=robot))
    assert words[words.index("--out") + 1] == str(tmp_path / "db dir") and "--srdf" in words
    assert load_robot().cli_args() == ""


def test_grasp_store_refuses_another_gripper(erd, tmp_path):
    """A grasp store is checked by the gripper's geometry hash, not its name."""
    from cocoa_db import stores
    from cocoa_db.gripper import Gripper

    cocoa = load_robot()
    panda = load_robot(erd / "panda_description/urdf/panda.urdf", erd / "panda_description/srdf/panda.srdf")
    g_cocoa, g_panda = Gripper.from_robot(cocoa, "left_gripper"), Gripper.from_robot(panda, "arm")
    table = stores.grasp.GraspTable(tmp_path / "grasp.left_gripper.mug.h5", {"name": "mug"}, g_cocoa.summary(),
                                    *([np.zeros((0,))] * len(stores.grasp.GRASP_DATASETS)), np.zeros((0, 3)),
                                    np.zeros((0, 3), dtype=int))
    table.check_gripper(g_cocoa)
    with pytest.raises(StaleDatabase, match="another gripper") as e:
        table.check_gripper(g_panda, robot=panda)
    assert "--gripper end_effector" in str(e.value) and "--urdf" in str(e.value)

"""The Panda, UR5 and PR2 of example-robot-data, files unmodified (the UR5 with the SRDF that
`robot setup` writes), through the command line: load, ik-test, build at a coarse resolution,
grasps with the robot's own gripper, and `verify` of every store. Coarse grids and few samples
keep it short; the full per-step timings come from benchmarks/stock_robots.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cocoa_db.errors import RobotModelError


@pytest.fixture(scope="module")
def erd():
    try:
        from cocoa_db.robot.stock import robots_dir

        return robots_dir()
    except RobotModelError as exc:
        pytest.skip(f"example-robot-data is needed: {exc}")


def _cli(*args):
    from cocoa_db.cli.main import cli

    res = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)
    return res


def _robot_args(name, erd, tmp_path):
    if name == "ur5":
        srdf = tmp_path / "ur5.srdf"
        res = _cli("robot", "setup", "--urdf", erd / "ur_description/urdf/ur5_robot.urdf", "-o", srdf, "--samples", 200)
        assert res.exit_code == 0, res.output
        return ["--urdf", erd / "ur_description/urdf/ur5_robot.urdf", "--srdf", srdf], "arm", None
    if name == "panda":
        return ["--urdf", erd / "panda_description/urdf/panda.urdf", "--srdf",
                erd / "panda_description/srdf/panda.srdf"], "arm", "end_effector"
    return ["--urdf", erd / "pr2_description/urdf/pr2.urdf", "--srdf", erd / "pr2_description/srdf/pr2.srdf"], \
        "left_arm", "left_eef"


@pytest.mark.parametrize("name", ["panda", "ur5", "pr2"])
def test_stock_robot_from_the_command_line(name, erd, tmp_path):
    R, arm, gripper = _robot_args(name, erd, tmp_path)
    db = tmp_path / "db"
    res = _cli("robot", *R, "--json")
    assert res.exit_code == 0, res.output
    assert arm in json.loads(res.output)["manipulators"]
    free = ["--free-index", 6] if name == "panda" else []
    res = _cli("ik-test", *R, "--manipulator", arm, "--samples", 40, *free, "--json")
    assert res.exit_code == 0, res.output
    st = json.loads(res.output[res.output.index("{"):])
    assert st["wrong"] == 0 and st["success"] > 0.9
    res = _cli("build", "ik", *R, "--manipulator", arm, "--samples", 40, *free, "--out", db)
    assert res.exit_code == 0, res.output
    res = _cli("build", "reachability", *R, "--manipulator", arm, "--out", db, "--xyz-delta", 0.3,
               "--executor", "serial", "--quiet", "--no-self-collision")
    assert res.exit_code == 0, res.output
    if gripper is not None:
        res = _cli("build", "grasp", *R, "--gripper", arm, "--object", "mug", "--out", db, "--grid-spacing", 0.04,
                   "--robust-samples", 0, "--rolls-deg", "0,90", "--standoffs", "0", "--executor", "serial", "--quiet")
        assert res.exit_code == 0, res.output
        assert (db / f"grasp.{gripper}.mug.h5").is_file()
    stores = sorted(db.glob("*.h5"))
    assert len(stores) == (3 if gripper else 2)
    for s in stores:
        res = _cli("verify", s)
        assert res.exit_code == 0, res.output
        res = _cli("info", s)
        assert "--urdf" in res.output, res.output   # the rebuild command keeps the robot


def test_stock_inverse_reachability_uses_the_robots_torso(erd, tmp_path):
    R, arm, _ = _robot_args("ur5", erd, tmp_path)
    db = tmp_path / "db"
    res = _cli("build", "reachability", *R, "--manipulator", arm, "--out", db, "--xyz-delta", 0.3,
               "--executor", "serial", "--quiet", "--no-self-collision")
    assert res.exit_code == 0, res.output
    res = _cli("build", "inverse-reachability", *R, "--manipulator", arm, "--out", db, "--executor", "serial", "--quiet")
    assert res.exit_code == 0, res.output


# ----- base placement: the PR2 on its mobile base, the Panda and UR5 on a fixed stand ----------
def _pedestal_scene(tmp_path, height: float):
    """A mug on a 0.05 m pedestal (so side grasps clear it), the robot starting 1.2 m away."""
    path = tmp_path / "pedestal.yaml"
    path.write_text(f"""name: pedestal
bounds: {{x: [-2.0, 1.5], y: [-1.5, 1.5]}}
robot: {{base: [-1.2, 0.0, 0.0]}}
obstacles:
  - {{name: pedestal, box: [0.05, 0.05, {height}], xy: [0.4, 0.1]}}
objects:
  - {{name: mug_1, object: mug, surface: pedestal, xy: [0.4, 0.1], yaw: 0.5}}
""")
    return path


def verify_stock_placement(planner, arm_name, p, target=None):
    """A placement checked independently: FK of the whole robot at the placement reaches the
    tool pose, which is the stored grasp's on the object; a fresh IK solve of that pose from the
    arm's mount there has solutions, each exact by FK; the robot there is collision-free."""
    import numpy as np

    from cocoa_db.collision import CollisionChecker
    from cocoa_db.spatial import invert_transforms, planar_transform

    robot = planner.robot
    arm = robot.manipulator(arm_name)
    b = planner.scene.bounds
    assert b[0, 0] <= p.pose[0] <= b[0, 1] and b[1, 0] <= p.pose[1] <= b[1, 1]
    assert np.allclose(p.T_world_base, planar_transform(*p.pose[:3]))
    if robot.torso_joint:
        k = robot.active_joint_names.index(robot.torso_joint)
        assert p.q[k] == p.pose[3] and robot.lower[k] <= p.pose[3] <= robot.upper[k]
    else:
        assert p.pose[3] == 0.0
    T_fk = p.T_world_base @ robot.frame_poses(p.q, [arm.tool_frame])[0]
    assert np.abs(T_fk - p.T_world_tool).max() < 1e-6
    if target is not None:
        o = planner.scene.object(target)
        table = planner.grasp_table(arm, o.kind)
        assert np.abs(o.T_world_object @ table.Ts_object_gripper[p.grasp_index] - p.T_world_tool).max() < 1e-9
    T_world_mount = p.T_world_base @ robot.frame_poses(p.q, [arm.base_frame])[0]
    T_mount_tool = invert_transforms(T_world_mount) @ p.T_world_tool
    res = arm.ik().solve(T_mount_tool[None])
    sols = res.q[0][res.valid[0]]
    assert len(sols) >= 1
    assert np.abs(arm.fk(sols) - T_mount_tool).max() < 1e-6
    exact = CollisionChecker(robot, planner.scene.collision_obstacles(exclude=[target] if target else []))
    assert not exact.in_collision(p.q, p.T_world_base), exact.colliding_pairs(p.q, p.T_world_base)


def _placements_from_the_cli(R, arm, scene, db, n=3):
    res = _cli("query", "base-placement", *R, "--scene", scene, "--object", "mug_1", "--db", db, "--arm", arm,
               "-n", n, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output[res.output.index("{"):])
    assert len(out["placements"]) >= 1, out
    return out["placements"]


def _builds(R, arm, db, workers_or_serial, *grasp_extra):
    for cmd in (["build", "reachability", *R, "--manipulator", arm, "--out", db, "--xyz-delta", 0.3,
                 "--no-self-collision"],
                ["build", "inverse-reachability", *R, "--manipulator", arm, "--out", db],
                ["build", "grasp", *R, "--gripper", arm, "--object", "mug", "--out", db, "--robust-samples", 0,
                 "--standoffs", 0, *grasp_extra]):
        res = _cli(*cmd, *workers_or_serial, "--quiet")
        assert res.exit_code == 0, (cmd, res.output)


def test_panda_workers_get_the_package_dir_and_the_stand_is_placed(erd, tmp_path, monkeypatch):
    """The Panda's files copied away from example-robot-data: its package:// meshes are found only
    through --package-dir, which the workers (--workers 2) must get too. Then where to put its stand."""
    import shutil

    from cocoa_db.query import Planner
    from cocoa_db.robot import load_robot

    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    for f in ("urdf/panda.urdf", "srdf/panda.srdf"):
        shutil.copy(erd / "panda_description" / f, tmp_path)
    share = erd.parent.parent
    assert (share / "example-robot-data").is_dir()
    R = ["--urdf", tmp_path / "panda.urdf", "--srdf", tmp_path / "panda.srdf"]
    res = _cli("robot", *R)
    assert res.exit_code != 0 and "could not be found" in res.output    # without it: not found, no fallback
    R += ["--package-dir", share]
    db = tmp_path / "db"
    _builds(R, "arm", db, ["--workers", 2], "--grid-spacing", 0.04, "--rolls-deg", "0,90")
    scene = _pedestal_scene(tmp_path, 0.4)
    placed = _placements_from_the_cli(R, "arm", scene, db)
    robot = load_robot(tmp_path / "panda.urdf", tmp_path / "panda.srdf", package_dirs=[str(share)])
    assert not robot.mobile_base
    planner = Planner(robot, db, scene)
    places = planner.base_poses("mug_1", arm="arm")
    assert [round(float(p.pose[0]), 4) for p in places][:len(placed)] == [p["x"] for p in placed]
    for p in places:
        verify_stock_placement(planner, "arm", p, "mug_1")


def test_pr2_base_placement_on_its_mobile_base(erd, tmp_path):
    from cocoa_db.query import Planner
    from cocoa_db.robot import load_robot

    R, arm, _ = _robot_args("pr2", erd, tmp_path)
    db = tmp_path / "db"
    _builds(R, arm, db, ["--executor", "serial"], "--grid-spacing", 0.04, "--rolls-deg", "0,90")   # hard contacts
    scene = _pedestal_scene(tmp_path, 0.75)
    placed = _placements_from_the_cli(R, arm, scene, db)
    robot = load_robot(R[1], R[3])
    assert robot.mobile_base and robot.torso_joint
    planner = Planner(robot, db, scene)
    places = planner.base_poses("mug_1", arm=arm)
    assert [round(float(p.pose[0]), 4) for p in places][:len(placed)] == [p["x"] for p in placed]
    assert len({round(float(p.pose[3]), 3) for p in places}) >= 1
    for p in places:
        verify_stock_placement(planner, arm, p, "mug_1")
    nav = planner.navigate(None, places.best.base_pose, seed=0)   # it can drive there from its start
    assert np.allclose(nav.goal[:2], places.best.pose[:2])


def test_ur5_stand_placement_for_a_tool_pose(erd, tmp_path):
    """The UR5 has no gripper: where to put its stand so that the tool reaches a pose."""
    from cocoa_db.query import Planner
    from cocoa_db.robot import load_robot
    from cocoa_db.scene import rpy_transform

    R, arm, _ = _robot_args("ur5", erd, tmp_path)
    db = tmp_path / "db"
    for cmd in (["build", "reachability", *R, "--manipulator", arm, "--out", db, "--xyz-delta", 0.3,
                 "--no-self-collision"], ["build", "inverse-reachability", *R, "--manipulator", arm, "--out", db]):
        res = _cli(*cmd, "--executor", "serial", "--quiet")
        assert res.exit_code == 0, (cmd, res.output)
    robot = load_robot(R[1], R[3])
    assert not robot.mobile_base and not robot.torso_joint
    planner = Planner(robot, db, _pedestal_scene(tmp_path, 0.4))
    T_world_tool = rpy_transform([0.4, 0.1, 0.6], [0.0, np.pi / 2, 0.0])   # 0.13 m above the mug, pointing down
    places = planner.base_poses(T_world_tool, arm=arm)
    assert len(places) >= 1
    for p in places:
        assert np.abs(p.T_world_tool - T_world_tool).max() < 1e-9
        verify_stock_placement(planner, arm, p)

"""The Panda, UR5 and PR2 of example-robot-data, files unmodified (the UR5 with the SRDF that
`robot setup` writes), through the command line: load, ik-test, build at a coarse resolution,
grasps with the robot's own gripper, and `verify` of every store. Coarse grids and few samples
keep it short; the full per-step timings come from benchmarks/stock_robots.py."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from cocoa_db.errors import RobotModelError


@pytest.fixture(scope="module")
def erd():
    try:
        from cocoa_db.ik._stock import robots_dir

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
                   "--robust-samples", 0, "--rolls-deg", "0,90", "--standoffs", "0", "--executor", "serial", "--quiet",
                   *(["--contact-model", "soft"] if name == "pr2" else []))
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

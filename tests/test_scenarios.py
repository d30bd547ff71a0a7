"""The Chapter 5 scenarios end to end (issue 9): small databases built once, each scenario run for
ten seeds on the simulated controller, success re-checked here from the controller's true joint
states by an independent forward kinematics (the manipulator's numpy chain, not pinocchio).

The 30 runs (and a handover case) go through a pool of ``COCOA_TEST_WORKERS`` processes (default
2), at a 5 ms controller cycle (the controller's own option; the demo and the CLI default to the
thesis' 1 ms) and without PNG output; one CLI run writes the snapshots and the report.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

SEEDS = range(10)
CYCLE = 0.005
WORKERS = int(os.environ.get("COCOA_TEST_WORKERS", "2"))


# ------------------------------------------------------------------------------------------------
# fixtures
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_db(tmp_path_factory):
    from cocoa_db.cli.scenario_cmds import ensure_databases

    db = tmp_path_factory.mktemp("scenario_db")
    builds = ensure_databases(["shelf", "mugs", "mobile"], db, workers=WORKERS, progress=False, echo=lambda m: None)
    assert all(b["built"] for b in builds)
    return db


def handover_scene():
    """table_mugs with mug_1 at the right corner, where only the right arm can take it, and its
    goal at the left edge, where only the left arm can set it down."""
    from cocoa_db.scene import load_scene

    sc = load_scene("table_mugs")
    sc = sc.with_object_pose("mug_1", sc.resting_pose("table", "mug", (0.95, -0.72), 0.0))
    targets = dict(sc.targets)
    targets["mug_1"] = sc.resting_pose("table", "mug", (0.62, 0.72), math.pi)
    return dataclasses.replace(sc, targets=targets)


def _run_one(args):
    name, seed, db, special = args
    from cocoa_db.query.execute import ExecutionConfig
    from cocoa_db.query.scenarios import ScenarioConfig, run_mugs, run_scenario

    cfg = ScenarioConfig(seed=seed, snapshots=False, verbose=False, execution=ExecutionConfig(cycle_time=CYCLE))
    if special == "handover":
        rep = run_mugs(db, None, cfg, scene=handover_scene(), arrange=False)
    elif special == "odometry_only":
        rep = run_scenario(name, db, None, dataclasses.replace(cfg, localize_on_arrival=False))
    else:
        rep = run_scenario(name, db, None, cfg)
    return (name if not special else special, seed), rep.to_dict()


@pytest.fixture(scope="module")
def reports(small_db):
    jobs = [(n, s, str(small_db), None) for n in ("mobile", "mugs", "shelf") for s in SEEDS]
    jobs.append(("mugs", 0, str(small_db), "handover"))
    jobs.append(("mobile", 0, str(small_db), "odometry_only"))
    if WORKERS > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(WORKERS, mp_context=mp.get_context("forkserver")) as ex:
            return dict(ex.map(_run_one, jobs))
    return dict(map(_run_one, jobs))


@pytest.fixture(scope="module")
def robot():
    from cocoa_db.robot import load_robot

    return load_robot()


# ------------------------------------------------------------------------------------------------
# the independent check: FK of the true joint states
# ------------------------------------------------------------------------------------------------
def _yaw(x, y, th):
    T = np.eye(4)
    T[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
    T[:2, 3] = x, y
    return T


def _T_from_report(p):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", p["rpy"]).as_matrix()
    T[:3, 3] = p["xyz"]
    return T


def _object_pose_by_fk(robot, src) -> np.ndarray:
    """T_world_object = T_world_base @ T_base_mount(q) @ fk(q_arm) @ inv(T_object_tool), then the
    settling drop: with the chain's numpy FK (not the pinocchio frames the simulation used)."""
    arm = robot.manipulator(src.get("held_by") or src["arm"])
    q = np.asarray(src["q_true"])
    # the mount moves with the torso only: its pose from the model at q, the arm by the chain
    T_base_mount = robot.frame_poses(q, [arm.base_frame])[0]
    T_mount_tool = arm.fk(q[list(arm.indices)])
    T = _yaw(*src["base_true"]) @ T_base_mount @ T_mount_tool @ np.linalg.inv(np.asarray(src["T_object_tool"]))
    T[2, 3] += src["settle_dz"]
    return T


def _check_objects(robot, rep, tol_m):
    assert rep["success"], rep["reason"]
    for name, o in rep["objects"].items():
        src = o["from_joint_states"]
        assert src, f"{name}: no joint states to re-check"
        T = _object_pose_by_fk(robot, src)
        T_goal = _T_from_report(o["goal"])
        dp = np.linalg.norm(T[:3, 3] - T_goal[:3, 3])
        dr = math.acos(np.clip((np.trace(T[:3, :3].T @ T_goal[:3, :3]) - 1) / 2, -1, 1))
        assert dp <= tol_m, f"{name}: {dp * 1000:.1f} mm from its goal by FK"
        assert dr <= 0.1, f"{name}: {math.degrees(dr):.2f} deg from its goal by FK"
        # the report says the same
        assert abs(dp - o["position_error_m"]) < 1e-3
        assert o["ok"]


# ------------------------------------------------------------------------------------------------
# ten seeds each
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_shelf_grasp_and_lift(reports, robot, seed):
    rep = reports[("shelf", seed)]
    _check_objects(robot, rep, 0.02)
    can = rep["objects"]["can"]
    assert can["from_joint_states"]["held_by"] == "left_arm"          # still in the gripper, lifted
    names = [s["name"] for s in rep["steps"]]
    assert any("close the gripper" in n for n in names)
    assert rep["extra"]["grasp"] is not None
    assert rep["execution"]["sim_time_s"] > 0 and rep["planning"]["queries"] >= 3
    # tracking errors are reported for every joint, and stay inside the following-error window
    assert len(rep["tracking_errors"]) == robot.nv
    assert max(v["max"] for v in rep["tracking_errors"].values()) < 0.1


@pytest.mark.parametrize("seed", SEEDS)
def test_mugs_all_five_at_their_goals(reports, robot, seed):
    rep = reports[("mugs", seed)]
    _check_objects(robot, rep, 0.02)
    assert sorted(rep["objects"]) == [f"mug_{i}" for i in range(1, 6)]
    moves = rep["extra"]["moves"]
    assert sorted(m["mug"] for m in moves) == sorted(rep["objects"])
    # Algorithm 3: the left arm's moves come first
    arms = [m["arm"] for m in moves if m["via"] is None]
    assert arms == sorted(arms, key=lambda a: a != "left_arm")
    # every mug was set down by the arm the report names (its last release)
    for m in moves:
        assert rep["objects"][m["mug"]]["from_joint_states"]["arm"] == m["arm"]
    # the mugs were placed at random: seeds differ
    if seed > 0:
        assert rep["extra"]["initial"] != reports[("mugs", 0)]["extra"]["initial"]


def test_mugs_handover_through_an_intermediate_spot(reports, robot):
    rep = reports[("handover", 0)]
    _check_objects(robot, rep, 0.02)
    pre = rep["extra"]["precheck"]["mug_1"]
    assert not pre["left_arm"]["direct"] and not pre["right_arm"]["direct"]
    (move,) = [m for m in rep["extra"]["moves"] if m["mug"] == "mug_1"]
    assert move["via"] is not None and move["via"]["arm"] != move["arm"]
    assert move["arm"] == "left_arm"                                     # the left arm completes it


@pytest.mark.parametrize("seed", SEEDS)
def test_mobile_sets_the_table(reports, robot, seed):
    rep = reports[("mobile", seed)]
    _check_objects(robot, rep, 0.02)   # the odometry corrected on arrival (localize_on_arrival)
    x = rep["extra"]
    assert x["grasp_placement"]["torso"] >= 0.53 and x["place_placement"]["torso"] >= 0.53
    for k in ("navigation_1", "navigation_2"):
        assert x[k]["length_m"] > 0.5
    # the base really moved: the true base pose (odometry of the true wheel states) is at the table
    bx, by, _ = rep["base"]["true"]
    goal = rep["objects"]["knife"]["goal"]["xyz"]
    assert math.hypot(bx - goal[0], by - goal[1]) < 1.2
    assert rep["base"]["odometry_error_m"] < 0.03
    # the robot localized itself at the shelf and at the table, from what it observed
    sensed = [st for st in rep["steps"] if st["kind"] == "sense"]
    assert len(sensed) == 2 and all(st["detail"]["corrected_error_m"] < 0.015 for st in sensed)
    # the knife was released over its goal, then came to rest on the table
    src = rep["objects"]["knife"]["from_joint_states"]
    assert -0.03 <= src["settle_dz"] <= 0.005


def test_mobile_on_wheel_odometry_alone(reports, robot):
    """As in the thesis's runs: no observation on arrival, the odometry's drift in the result."""
    rep = reports[("odometry_only", 0)]
    _check_objects(robot, rep, 0.03)
    assert not [st for st in rep["steps"] if st["kind"] == "sense"]


# ------------------------------------------------------------------------------------------------
# the command, the snapshots, the report, the databases
# ------------------------------------------------------------------------------------------------
def test_cli_shelf_writes_snapshots_and_report(small_db, tmp_path):
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    out = tmp_path / "shelf"
    res = CliRunner().invoke(cli, ["scenario", "shelf", "--seed", "3", "--db", str(small_db), "-o", str(out),
                                   "--cycle-time", str(CYCLE), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "SUCCESS" in res.output and "report.json" in res.output
    rep = json.loads((out / "report.json").read_text())
    for key in ("success", "steps", "planning", "execution", "tracking_errors", "objects", "snapshots"):
        assert key in rep
    assert rep["success"] and rep["databases"]["builds"] and not any(b["built"] for b in rep["databases"]["builds"])
    pngs = sorted(out.glob("shelf_*.png"))
    assert len(pngs) >= 3 and [str(p) for p in pngs] == sorted(rep["snapshots"])
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    kinds = {s["kind"] for s in rep["steps"]}
    assert {"plan", "execute", "check"} <= kinds
    assert all(s["seconds"] >= 0 for s in rep["steps"])


def test_cli_bad_input_names_the_argument(small_db, tmp_path):
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    res = CliRunner().invoke(cli, ["scenario", "shelf", "--seed", "-1", "--db", str(small_db), "-o", str(tmp_path)])
    assert res.exit_code == 2 and "--seed" in res.output
    res = CliRunner().invoke(cli, ["scenario", "mobile", "--cycle-time", "0", "--db", str(small_db)])
    assert res.exit_code == 2 and "--cycle-time" in res.output


def test_ensure_databases_builds_only_what_is_missing_or_broken(small_db, tmp_path):
    import shutil

    from cocoa_db.cli.scenario_cmds import ensure_databases

    assert not any(b["built"] for b in ensure_databases(["shelf"], small_db, progress=False, echo=lambda m: None))
    db = tmp_path / "db"
    db.mkdir()
    for name in ("ik.left_arm.h5", "grasp.left_gripper.can.h5"):
        shutil.copy(small_db / name, db / name)
    (db / "ik.left_arm.h5").write_bytes(b"not an hdf5 store")          # damaged: rebuilt
    builds = {b["store"]: b for b in ensure_databases(["shelf"], db, progress=False, echo=lambda m: None)}
    assert builds["ik.left_arm.h5"]["built"] and "CorruptDatabase" in builds["ik.left_arm.h5"]["reason"]
    assert not builds["grasp.left_gripper.can.h5"]["built"]


# ------------------------------------------------------------------------------------------------
# the pieces
# ------------------------------------------------------------------------------------------------
def test_configs_refuse_bad_values():
    from cocoa_db.errors import InvalidInput
    from cocoa_db.query.execute import ExecutionConfig
    from cocoa_db.query.scenarios import ScenarioConfig, run_scenario

    with pytest.raises(InvalidInput, match="seed"):
        ScenarioConfig(seed=-1)
    with pytest.raises(InvalidInput, match="cycle_time"):
        ExecutionConfig(cycle_time=0.0)
    with pytest.raises(InvalidInput, match="position_tolerance"):
        ScenarioConfig(position_tolerance=-0.01)
    with pytest.raises(InvalidInput, match="scenario must be one of"):
        run_scenario("kitchen", ".")


def test_gripper_holds_only_what_it_closes_on(robot):
    """The grasp is judged from the true tool pose by FK: closing 5 cm away from the object holds nothing."""
    from cocoa_db.query.execute import ExecutionConfig, build_simulation
    from cocoa_db.query.navigation import navigation_configuration
    from cocoa_db.query.scenarios.world import World

    q0 = navigation_configuration(robot)
    arm = robot.manipulator("left_arm")
    T_tool = robot.frame_poses(q0, [arm.tool_frame])[0]
    sim = build_simulation(robot, q0, (0.0, 0.0, 0.0), ExecutionConfig(cycle_time=CYCLE))
    world = World(sim, {"a": ("mug", T_tool.copy()), "b": ("mug", T_tool.copy())})
    try:
        far = np.eye(4)
        far[0, 3] = 0.05
        _, held = world.close_gripper(arm, 0.1, "a", far, "close")
        assert not held.held and held.position_error_m == pytest.approx(0.05, abs=0.005)
        _, held = world.close_gripper(arm, 0.1, "b", np.eye(4), "close")
        assert held.held and held.position_error_m < 0.01
        # it rides with the tool frame: T_world_object = T_world_tool(q) @ inv(T_object_tool)
        assert np.allclose(world.object_pose("b"), sim.T_world_tool(arm), atol=1e-9)
    finally:
        sim.close()


def test_drive_waypoints_stay_certified(robot):
    """Every segment of the base drive is certified by the navigation footprint checker, checked
    again here by sampling it every 1 cm and 0.01 rad, and the drive ends at the plan's goal."""
    from cocoa_db.control.base_drive import drive_waypoints
    from cocoa_db.query.planner import Planner

    p = Planner(robot, None, "apartment")
    checker, _ = p.footprint_checker()
    nav = p.navigate("start", "at_shelf", seed=1)
    wp = drive_waypoints(checker, nav.waypoints)
    assert np.allclose(wp[-1], nav.waypoints[-1]) and np.allclose(wp[0], nav.waypoints[0])
    for a, b in zip(wp[:-1], wp[1:]):
        dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        n = int(max(np.hypot(*(b[:2] - a[:2])) / 0.01, abs(dyaw) / 0.01)) + 1
        for t in np.linspace(0.0, 1.0, n + 1):
            x, y = a[:2] + t * (b[:2] - a[:2])
            assert checker.distance(x, y, a[2] + t * dyaw) > 0.0
        # each piece is a turn in place or a drive with a fixed heading, or a planned segment
        turn = np.hypot(*(b[:2] - a[:2])) < 1e-9
        fixed = abs(dyaw) < 1e-9
        on_plan = any(_on_segment(a, b, nav.waypoints[k], nav.waypoints[k + 1]) for k in range(len(nav.waypoints) - 1))
        assert turn or fixed or on_plan


def _on_segment(a, b, p, q) -> bool:
    d = q - p
    for r in (a, b):
        t = np.dot(r - p, d) / max(np.dot(d, d), 1e-12)
        if not (-1e-9 <= t <= 1 + 1e-9 and np.allclose(p + t * d, r, atol=1e-6)):
            return False
    return True

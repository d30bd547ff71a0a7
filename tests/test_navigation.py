"""Navigation: every returned base path is re-checked densely with the exact robot geometry."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query import NavigationConfig, Planner, navigation_configuration
from cocoa_db.scene import parse_scene
from cocoa_db.spatial import planar_transforms


@pytest.fixture(scope="module")
def planner(robot):
    return Planner(robot, None, "apartment")


@pytest.fixture(scope="module")
def exact(robot, planner):
    """The whole robot (every collision primitive, pinocchio + coal pairs) against the scene: an
    independent check of the planner's box footprint."""
    from cocoa_db.collision import CollisionChecker

    return CollisionChecker(robot, planner.scene.collision_obstacles())


def dense_poses(plan, step=0.01, yaw_step=0.01):
    """Poses along the returned path with no more than ``step`` m and ``yaw_step`` rad between
    them (the trajectory follows that path: checked below)."""
    rho = plan.path.scale[2]
    out = plan.path.dense_points(min(step, yaw_step * rho))
    assert np.linalg.norm(np.diff(out[:, :2], axis=0), axis=1).max() <= step * (1 + 1e-9)
    assert np.abs(np.diff(out[:, 2])).max() <= yaw_step * (1 + 1e-9)
    pts = plan.trajectory.sample(np.linspace(0.0, plan.duration, 500))
    assert np.abs(plan.path.positions(pts.u) - pts.q).max() < 1e-9
    return out


def assert_plan_ok(plan, planner, exact, robot):
    q_nav = planner.q_navigation
    poses = dense_poses(plan)
    T = planar_transforms(poses)
    hits = exact.in_collision(np.repeat(q_nav[None], len(T), axis=0), T)
    assert not hits.any(), f"contact at {poses[np.argmax(hits)]}"
    b = planner.scene.bounds
    assert np.all((poses[:, 0] >= b[0, 0]) & (poses[:, 0] <= b[0, 1]) & (poses[:, 1] >= b[1, 0]) & (poses[:, 1] <= b[1, 1]))
    # ends where asked
    assert np.allclose(poses[0, :2], plan.start[:2]) and np.allclose(poses[-1, :2], plan.goal[:2])
    assert math.cos(poses[-1, 2] - plan.goal[2]) == pytest.approx(1.0)
    # limits (base_drive's defaults)
    pts = plan.trajectory.sample(np.linspace(0, plan.duration, int(plan.duration * 200) + 2))
    lim = planner.navigation_config.limits
    assert np.linalg.norm(pts.qd[:, :2], axis=1).max() <= lim.max_speed
    assert np.linalg.norm(pts.qdd[:, :2], axis=1).max() <= lim.max_accel
    assert np.abs(pts.qd[:, 2]).max() <= lim.max_yaw_rate
    assert np.abs(pts.qdd[:, 2]).max() <= lim.max_yaw_accel
    assert np.allclose(pts.qd[[0, -1]], 0.0)
    # the contour is the same planar path, by arc length
    c = plan.contour
    s = np.linspace(c.s_min, c.s_max, 300)
    f, d1, _ = c.derivatives(s)
    assert np.abs(np.linalg.norm(d1, axis=1) - 1.0).max() < 1e-2
    xy = plan.poses(0.001)[:, :2]
    gap = np.min(np.linalg.norm(f[:, None, :] - xy[None, :, :], axis=2), axis=1)
    assert gap.max() < 1e-3
    assert c.s_max == pytest.approx(plan.length, rel=1e-3)


def test_navigation_configuration_fits_the_base(robot):
    from cocoa_db.collision import CollisionChecker
    from cocoa_db.query.navigation import Footprint

    q = navigation_configuration(robot)
    checker = CollisionChecker(robot)
    assert not checker.self_collision(q)
    fp = Footprint.from_robot(robot, q)
    # every primitive of the robot lies inside one of the footprint's boxes (checked on its vertices)
    from cocoa_db.render import primitive_points

    for name, shape, T in checker.geometry_placements(q):
        pts = primitive_points(shape, T)
        inside = [np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9)) for lo, hi in fp.boxes]
        assert any(inside), name
    assert np.abs(fp.boxes[:, :, :2]).max() <= 0.35 + 1e-9     # within the 0.70 x 0.70 m base
    assert fp.boxes[0, 1, 2] == pytest.approx(0.25)           # the base band ends at the base's top


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rrtconnect_paths_are_clear(planner, exact, robot, seed):
    plan = planner.navigate("start", "at_shelf", seed=seed)
    assert plan.planner == "rrtconnect"
    assert_plan_ok(plan, planner, exact, robot)


def test_rrtstar_selectable(planner, exact, robot):
    cfg = replace(planner.navigation_config, planner="rrtstar", time_budget=0.5)
    plan = planner.navigate("kitchen", "at_table", seed=3, config=cfg)
    assert plan.planner == "rrtstar"
    assert_plan_ok(plan, planner, exact, robot)


def test_seeded_runs_are_deterministic(planner):
    a = planner.navigate("start", "at_table", seed=7)
    b = planner.navigate("start", "at_table", seed=7)
    assert np.array_equal(a.raw_waypoints, b.raw_waypoints)
    assert np.array_equal(a.waypoints, b.waypoints)


def test_goal_in_obstacle(planner):
    with pytest.raises(PlanningFailed, match="sofa") as e:
        planner.navigate("start", (1.6, 5.45, 0.0))
    assert e.value.reason == "goal_in_collision"


def test_goal_in_enclosed_area(planner):
    # the closet has no door: the goal itself is free, but nothing joins it to the start
    checker, _ = planner.footprint_checker()
    assert checker.valid(*planner.scene.poses["closet"])
    with pytest.raises(PlanningFailed, match="enclosed") as e:
        planner.navigate("start", "closet")
    assert e.value.reason == "goal_unreachable"


def test_start_in_collision(planner):
    with pytest.raises(PlanningFailed) as e:
        planner.navigate((6.0, 3.6, 0.0), "start")   # under the dining table
    assert e.value.reason == "start_in_collision"


def test_bad_input(planner):
    with pytest.raises(InvalidInput, match="floor area"):
        planner.navigate("start", (9.0, 1.0, 0.0))
    with pytest.raises(InvalidInput, match="named pose"):
        planner.navigate("start", "garden")
    with pytest.raises(InvalidInput, match="goal must have shape"):
        planner.navigate("start", (1.0, 2.0))
    with pytest.raises(InvalidInput, match="planner"):
        NavigationConfig(planner="astar")


def test_timeout_reason(robot):
    # a wall with a gap narrower than the base but wider than the flood fill's cells: the floor
    # map cannot prove it closed, and the planner finds nothing in its budget
    # (0.70 m: the base is 0.70 m wide and keeps 0.05 m clearance, its inscribed disc is 0.70 m)
    doc = {"name": "slit", "bounds": {"x": [0.0, 4.0], "y": [0.0, 2.0]},
           "obstacles": [{"name": "wall_a", "box": [0.1, 0.65, 2.0], "xy": [2.0, 0.325]},
                         {"name": "wall_b", "box": [0.1, 0.65, 2.0], "xy": [2.0, 1.675]}]}
    p = Planner(robot, None, parse_scene(doc))
    with pytest.raises(PlanningFailed, match="time budget") as e:
        p.navigate((0.6, 1.0, 0.0), (3.4, 1.0, 0.0), config=replace(p.navigation_config, time_budget=0.2))
    assert e.value.reason == "timeout"
    # narrower than the inscribed disc: the floor map proves it closed, at once
    doc["obstacles"][0]["box"] = [0.1, 0.95, 2.0]
    doc["obstacles"][0]["xy"] = [2.0, 0.475]
    p2 = Planner(robot, None, parse_scene(doc))
    with pytest.raises(PlanningFailed) as e:
        p2.navigate((0.6, 1.0, 0.0), (3.4, 1.0, 0.0))
    assert e.value.reason == "goal_unreachable"


def test_cli_navigate(tmp_path):
    import json

    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    png = tmp_path / "path.png"
    args = ["navigate", "--scene", "apartment", "--start", "1.2", "2.2", "0", "--goal", "6.0", "0.95", "-1.5708",
            "-o", str(png)]
    r = CliRunner().invoke(cli, args + ["--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["goal"][:2] == [6.0, 0.95] and d["length_m"] > 4.8   # at least the straight-line distance
    assert png.stat().st_size > 10_000
    r = CliRunner().invoke(cli, ["navigate", "--scene", "apartment", "--start", "1.2", "2.2", "0", "--goal", "1.6", "5.45", "0"])
    assert r.exit_code == 2 and "PlanningFailed" in r.output and "sofa" in r.output

"""Collision checking: the home pose, scenes, and coal against python-fcl (an independent library)."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.collision import CollisionChecker, Obstacle
from cocoa_db.errors import InvalidInput


def test_home_pose_is_collision_free(robot):
    checker = CollisionChecker(robot)
    assert checker.colliding_pairs(robot.q_home) == []
    assert not checker.in_collision(robot.q_home)


def _fcl_object(shape, T):
    import coal
    import fcl

    if isinstance(shape, coal.Box):
        geom = fcl.Box(*(2 * np.asarray(shape.halfSide)))
    elif isinstance(shape, coal.Cylinder):
        geom = fcl.Cylinder(shape.radius, 2 * shape.halfLength)
    elif isinstance(shape, coal.Sphere):
        geom = fcl.Sphere(shape.radius)
    else:  # pragma: no cover - the model uses primitives only
        raise TypeError(type(shape))
    return fcl.CollisionObject(geom, fcl.Transform(T[:3, :3], T[:3, 3]))


def test_coal_agrees_with_python_fcl_on_random_configurations(robot):
    import fcl

    checker = CollisionChecker(robot)
    pairs = [(cp.first, cp.second) for cp in robot.collision_model.collisionPairs]
    rng = np.random.default_rng(7)
    qs = robot.random_configurations(300, rng)
    coal_verdicts = checker.self_collision(qs)
    fcl_verdicts = []
    for q in qs:
        objs = [_fcl_object(shape, T) for _, shape, T in checker.geometry_placements(q)]
        hit = False
        for a, b in pairs:
            if fcl.collide(objs[a], objs[b], fcl.CollisionRequest(), fcl.CollisionResult()):
                hit = True
                break
        fcl_verdicts.append(hit)
    fcl_verdicts = np.array(fcl_verdicts)
    # both outcomes occur, so the comparison means something
    assert 0 < coal_verdicts.sum() < len(qs)
    np.testing.assert_array_equal(coal_verdicts, fcl_verdicts)


def test_scene_obstacle_moves_with_the_base(robot):
    T_world_box = np.eye(4)
    T_world_box[:3, 3] = [2.0, 0.0, 0.5]
    checker = CollisionChecker(robot, [Obstacle("box", "box", (0.4, 0.4, 1.0), T_world_box)])
    T_world_base = np.eye(4)
    assert not checker.in_collision(robot.q_home, T_world_base)
    T_world_base[:3, 3] = [1.9, 0.0, 0.0]  # drive the base into the box
    assert checker.in_collision(robot.q_home, T_world_base)
    assert checker.scene_collision(robot.q_home, T_world_base)
    assert not checker.self_collision(robot.q_home)
    both = checker.in_collision(np.stack([robot.q_home] * 2), np.stack([np.eye(4), T_world_base]))
    np.testing.assert_array_equal(both, [False, True])


def test_obstacle_validation():
    with pytest.raises(InvalidInput, match="size"):
        Obstacle("b", "box", (1.0, -1.0, 1.0))
    with pytest.raises(InvalidInput, match="kind"):
        Obstacle("b", "cone", (1.0,))


def test_tuck_pose_is_collision_free_and_inside_the_footprint(robot):
    from cocoa_db.render import primitive_points

    q = robot.q_home.copy()
    for side in ("left", "right"):
        for joint, value in robot.srdf.group_states[(f"{side}_arm", "tuck")].items():
            q[robot.active_joint_names.index(joint)] = value
    checker = CollisionChecker(robot)
    assert checker.colliding_pairs(q) == []
    outline = np.vstack([primitive_points(shape, T) for _, shape, T in checker.geometry_placements(q)])
    assert np.abs(outline[:, :2]).max() <= 0.35 + 1e-9  # the base is 0.70 m square


def test_tuck_pose_keeps_a_margin_for_tracking_errors(robot):
    """The arms drive tucked while the controller holds them: a 0.05 rad error in any one arm
    joint must not bring two links into contact (the first tuck cleared the shoulder by 3 mm)."""
    import coal

    from cocoa_db.query.navigation import navigation_configuration

    checker = CollisionChecker(robot)
    gm = robot.collision_model
    names = [g.name for g in gm.geometryObjects]
    pairs = [(names[cp.first], names[cp.second]) for cp in gm.collisionPairs]

    def clearance(q):
        placed = {n: (s, T) for n, s, T in checker.geometry_placements(q)}
        out = np.inf
        for a, b in pairs:
            (sa, Ta), (sb, Tb) = placed[a], placed[b]
            out = min(out, coal.distance(sa, coal.Transform3s(Ta[:3, :3], Ta[:3, 3]), sb,
                                         coal.Transform3s(Tb[:3, :3], Tb[:3, 3]), coal.DistanceRequest(),
                                         coal.DistanceResult()))
        return out

    q = navigation_configuration(robot)
    assert clearance(q) >= 0.012
    for side in ("left_arm", "right_arm"):
        for k in robot.manipulator(side).indices:
            for dq in (-0.05, 0.05):
                moved = q.copy()
                moved[k] += dq
                assert clearance(moved) >= 0.008, (side, robot.active_joint_names[k], dq)


def test_pair_geometries_from_the_mapping_are_the_pairs(robot):
    """ArmPairs reads the pairs' geometries from pinocchio's pair mapping (one array): the pairs
    read one by one, each as (lower, higher), with obstacles and a held object's pairs too."""
    import pinocchio as pin

    from cocoa_db.collision import pair_geometries
    from cocoa_db.query import Planner

    planner = Planner(robot, None, "table_mugs")
    T_tool_object = np.eye(4)
    T_tool_object[0, 3] = 0.1
    for checker in (planner.arm_checker("left_arm", touching="mug_1"), planner.arm_checker("left_arm", held=("can", T_tool_object))):
        gm = checker.geom_model
        ab = np.array([(cp.first, cp.second) for cp in gm.collisionPairs])
        assert len(ab) > 200 and (ab[:, 0] > ab[:, 1]).any() == (checker.held is not None)
        np.testing.assert_array_equal(pair_geometries(gm), np.sort(ab, axis=1))
    gm = pin.GeometryModel()   # no pairs
    assert pair_geometries(gm).shape == (0, 2)

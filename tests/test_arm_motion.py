"""Arm motions: re-checked densely (0.01 rad) with the whole robot, within the joint limits."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query import ArmMotionConfig, Planner


@pytest.fixture(scope="module")
def planner(robot):
    # A budget no loaded CI machine runs out of: a seeded search that ends on a solution is
    # the same search however slow the machine (the default 2 s is for interactive use).
    return Planner(robot, None, "table_mugs", arm_motion=ArmMotionConfig(time_budget=30.0))


@pytest.fixture(scope="module")
def exact(robot, planner):
    from cocoa_db.collision import CollisionChecker

    return CollisionChecker(robot, planner.scene.collision_obstacles())


def assert_motion_ok(plan, robot, exact, arm_name, resolution=0.01):
    arm = robot.manipulator(arm_name)
    q = plan.path.dense_points(resolution)
    assert np.abs(np.diff(q, axis=0)).max() <= resolution * (1 + 1e-9)
    full = plan.full_configurations(q)
    hits = exact.in_collision(full, plan.T_world_base)
    assert not hits.any(), exact.colliding_pairs(full[np.argmax(hits)], plan.T_world_base)
    assert np.all(q >= arm.lower - 1e-9) and np.all(q <= arm.upper + 1e-9)
    pts = plan.trajectory.at_rate(1000.0)
    assert np.abs(plan.path.positions(pts.u) - pts.q).max() < 1e-9       # the trajectory follows the path
    assert np.all(np.abs(pts.qd) <= arm.velocity_limit)                   # 2 rad/s
    assert np.all(np.abs(pts.qdd) <= 3.0)                                 # the default acceleration limit
    assert np.allclose(pts.qd[[0, -1]], 0.0)
    assert plan.trajectory.names == arm.joint_names


def _free_goal(planner, robot, arm_name, rng, tries=200):
    arm = robot.manipulator(arm_name)
    ch = planner.arm_checker(arm)
    for _ in range(tries):
        g = rng.uniform(arm.lower, arm.upper)
        # somewhere above the table, reached around it
        if not ch.in_collision(g) and robot.frame_poses(arm.full_configuration(g, planner.q), [arm.tool_frame])[0][2, 3] > 0.85:
            return g
    raise AssertionError("no free goal found")


@pytest.mark.parametrize("arm_name, seed", [("left_arm", 0), ("right_arm", 1), ("left_arm", 2)])
def test_joint_goal(planner, robot, exact, arm_name, seed):
    goal = _free_goal(planner, robot, arm_name, np.random.default_rng(seed))
    plan = planner.arm_motion(arm_name, None, goal, seed=seed)
    assert np.allclose(plan.q_start, planner.q[list(robot.manipulator(arm_name).indices)])
    assert np.allclose(plan.q_goal, goal)
    assert_motion_ok(plan, robot, exact, arm_name)


def test_tool_pose_goal(planner, robot, exact):
    arm = robot.manipulator("left_arm")
    T = np.eye(4)
    T[:3, 3] = (0.95, 0.27, 0.95)          # 20 cm above the table, reaching forward
    plan = planner.arm_motion("left_arm", None, T, seed=0)
    assert_motion_ok(plan, robot, exact, "left_arm")
    T_reached = planner.T_world_base @ robot.frame_poses(plan.q_goal_full, [arm.tool_frame])[0]
    assert np.abs(T_reached - T).max() < 1e-6


def test_seeded_and_selectable(planner, robot, exact):
    goal = _free_goal(planner, robot, "left_arm", np.random.default_rng(5))
    a = planner.arm_motion("left_arm", None, goal, seed=4)
    b = planner.arm_motion("left_arm", None, goal, seed=4)
    assert np.array_equal(a.waypoints, b.waypoints)
    c = planner.arm_motion("left_arm", None, goal, seed=4, config=ArmMotionConfig(planner="rrt", time_budget=30.0))
    assert c.planner in ("rrt", "direct")
    assert_motion_ok(c, robot, exact, "left_arm")


def test_failures(planner, robot):
    arm = robot.manipulator("left_arm")
    q0 = planner.q[list(arm.indices)]
    # the tool inside the table top
    inside = np.eye(4)
    inside[:3, 3] = (0.7, 0.0, 0.735)
    with pytest.raises(PlanningFailed) as e:
        planner.arm_motion("left_arm", None, inside)
    assert e.value.reason == "goal_in_collision"
    far = np.eye(4)
    far[:3, 3] = (3.0, 0.0, 1.0)
    with pytest.raises(PlanningFailed) as e:
        planner.arm_motion("left_arm", None, far)
    assert e.value.reason == "no_ik"
    with pytest.raises(InvalidInput, match="outside its limits"):
        planner.arm_motion("left_arm", None, q0 + np.r_[0, 0, 0, 3.0, 0, 0, 0])
    with pytest.raises(InvalidInput, match="goal must be"):
        planner.arm_motion("left_arm", None, np.zeros(6))
    # a start inside the table: the arm stretched down through it
    bad = q0.copy()
    bad[:] = 0.0
    bad[1] = 0.6
    with pytest.raises(PlanningFailed) as e:
        planner.arm_motion("left_arm", bad, q0)
    assert e.value.reason == "start_in_collision"


def test_config_validation():
    with pytest.raises(InvalidInput, match="velocity_scale"):
        ArmMotionConfig(velocity_scale=1.5)
    with pytest.raises(InvalidInput, match="planner"):
        ArmMotionConfig(planner="chomp")


def test_held_object_is_checked(planner, robot):
    """A can held 0.3 m out along the tool's z axis: the same goal that is free with an empty
    gripper puts the can into the table."""
    arm = robot.manipulator("left_arm")
    T = np.eye(4)
    T[:3, 3] = (0.95, 0.27, 0.95)
    free = planner.arm_motion("left_arm", None, T, seed=0)
    T_tool_object = np.eye(4)
    T_tool_object[:3, 3] = (0.0, 0.0, -0.25)    # below the tool: into the table top
    checker = planner.arm_checker("left_arm", held=("can", T_tool_object))
    import pinocchio as pin

    pin.updateGeometryPlacements(checker.model, checker.data, checker.geom_model, checker.geom_data, checker._q(free.q_goal))
    gid = checker.geom_model.getGeometryId("held:can")
    T_base_tool = robot.frame_poses(free.q_goal_full, [arm.tool_frame])[0]
    assert np.abs(checker.geom_data.oMg[gid].homogeneous - T_base_tool @ T_tool_object).max() < 1e-9
    assert checker.in_collision(free.q_goal)
    assert not planner.arm_checker("left_arm").in_collision(free.q_goal)
    with pytest.raises(PlanningFailed):
        planner.arm_motion("left_arm", None, free.q_goal, held=("can", T_tool_object))


def _near_contact(checker, rng, n=60):
    """Configurations 1e-3 and 1e-4 rad (along a line) from a collision boundary, bisected between a
    free and a colliding configuration, on both sides, and random ones: ``(M, dof)``. (Not on
    the boundary itself: there coal's verdicts depend on its tolerances and even differ between
    pinocchio's broadphase and its pairwise loop.)"""
    arm = checker.arm
    qs = rng.uniform(arm.lower, arm.upper, size=(400, arm.dof))
    hit = np.array([checker.in_collision(q) for q in qs])
    free, blocked = qs[~hit], qs[hit]
    out = [qs[:120]]
    for a, b in zip(free[:n], blocked[:n]):
        for _ in range(22):
            m = (a + b) / 2
            a, b = (a, m) if checker.in_collision(m) else (m, b)
        d = (b - a) / np.linalg.norm(b - a)
        out.append(np.array([a - 1e-3 * d, b + 1e-3 * d, a - 1e-4 * d, b + 1e-4 * d]))
    return np.clip(np.concatenate(out), arm.lower, arm.upper)


def test_a_reach_filtered_model_refuses_to_move(planner, robot):
    """Its pairs are those that can touch from the placement it was built for (1 mm of slack): a
    move would keep stale ones, so set_placement says to build with reach_filter=False."""
    from cocoa_db.errors import InvalidInput

    checker = planner.arm_checker(robot.manipulator("left_arm"))
    assert checker.reach_filter
    with pytest.raises(InvalidInput, match="reach_filter=False"):
        checker.set_placement(planner.T_world_base)


@pytest.mark.parametrize("case", ["touching", "held", "moved"])
def test_batched_checks_agree_with_the_whole_model(planner, robot, case):
    """The batched checks (the arm's poses in numpy, only the pairs whose boxes overlap, each by
    pinocchio's narrowphase) give the whole-model check's verdict at every configuration,
    near contacts included: with the gripper allowed to touch a mug, carrying a can, and after
    the robot moved (set_placement)."""
    arm = robot.manipulator("left_arm")
    rng = np.random.default_rng({"touching": 1, "held": 2, "moved": 3}[case])
    if case == "touching":
        checker = planner.arm_checker(arm, touching="mug_1")
    elif case == "held":
        T_tool_object = np.eye(4)
        T_tool_object[:3, 3] = (0.05, 0.0, -0.1)
        checker = planner.arm_checker(arm, held=("can", T_tool_object))
    else:
        from cocoa_db.query import ArmCollisionModel

        checker = ArmCollisionModel(robot, arm, planner.scene.collision_obstacles(), planner.q, planner.T_world_base,
                                    reach_filter=False)
        checker.in_collision_batch(np.zeros((1, arm.dof)))         # the cull built, then moved with the robot
        T = planner.T_world_base.copy()
        T[:3, 3] += (0.08, -0.05, 0.0)
        q_rest = planner.q.copy()
        q_rest[list(robot.manipulator("right_arm").indices)] += 0.3
        checker.set_placement(T, q_rest)
    qs = _near_contact(checker, rng)
    whole = np.array([checker.in_collision(q) for q in qs])
    assert 0.1 < whole.mean() < 0.9                                   # both verdicts, many at contact
    np.testing.assert_array_equal(checker.in_collision_batch(qs), whole)
    k = int(np.argmax(whole))
    assert checker.first_collision(qs) == k
    assert checker.screen(qs)(k) and not checker.screen(qs)(int(np.argmin(whole)))
    # segments between neighbouring near-contact configurations: segment_valid is the verdict of
    # its configurations one by one, clear and blocked segments both occurring
    from cocoa_db.query.arm_motion import segment_points

    segs = [(qs[i], qs[i + 4]) for i in range(120, len(qs) - 4, 4)]
    fast = [checker.segment_valid(a, b, 0.01) for a, b in segs]
    slow = [not any(checker.in_collision(q) for q in segment_points(a, b, 0.01)) for a, b in segs]
    assert fast == slow and 0 < sum(fast) < len(fast)


def test_segment_points_follow_the_tests_criterion():
    """segment_valid's configurations: no joint moves more than the resolution between two of
    them (the dense re-check's criterion), the goal included, the start not, coarse first."""
    from cocoa_db.query.arm_motion import segment_points

    rng = np.random.default_rng(0)
    for _ in range(20):
        qa, qb = rng.uniform(-2, 2, 7), rng.uniform(-2, 2, 7)
        pts = segment_points(qa, qb, 0.01)
        n = int(np.ceil(np.abs(qb - qa).max() / 0.01))
        assert len(pts) == n and np.allclose(pts[0], qb)
        t = np.sort(np.linalg.norm(pts - qa, axis=1)) / np.linalg.norm(qb - qa)
        ordered = qa + np.outer(t, qb - qa)
        assert np.abs(np.diff(np.vstack([qa, ordered]), axis=0)).max() <= 0.01 + 1e-12
        assert np.abs(pts[1] - (qa + qb) / 2).max() < 0.01   # the middle right after the goal


def test_shared_template_culls_as_a_checker_built_alone(planner, robot):
    """The arm's template (shared by the robot's Planners) keeps the cull's robot-only parts
    from one scene to the next: a checker from it, after another scene's checker filled its
    memo, holds the cull arrays of one built alone (with a held object, and after moving)."""
    from cocoa_db.query import ArmCollisionModel

    arm = robot.manipulator("left_arm")
    other = Planner(robot, None, "shelf")
    other.arm_checker(arm).in_collision_batch(np.zeros((12, arm.dof)))      # the memo filled in another scene
    T_tool_object = np.eye(4)
    T_tool_object[:3, 3] = (0.05, 0.0, -0.1)
    kw = dict(held=("can", T_tool_object), reach_filter=False)
    shared = ArmCollisionModel(robot, arm, planner.scene.collision_obstacles(), planner.q, planner.T_world_base,
                               template=other.arm_checker(arm).template, **kw)
    alone = ArmCollisionModel(robot, arm, planner.scene.collision_obstacles(), planner.q, planner.T_world_base, **kw)
    assert shared.template is other.arm_checker(arm).template and alone.template is not shared.template
    T = planner.T_world_base.copy()
    T[:3, 3] += (0.05, 0.02, 0.0)
    for move in (False, True):
        qs = np.random.default_rng(4).uniform(arm.lower, arm.upper, size=(64, arm.dof))
        np.testing.assert_array_equal(shared.in_collision_batch(qs), alone.in_collision_batch(qs))
        for name in ("_ms", "_mm", "_sbox", "_gc", "_gh", "_ganchor"):
            np.testing.assert_array_equal(getattr(shared._pairs, name), getattr(alone._pairs, name), err_msg=name)
        assert len(shared._pairs._chain) == len(alone._pairs._chain)
        for (ua, Ca), (ub, Cb) in zip(shared._pairs._chain, alone._pairs._chain):
            assert ua == ub and np.array_equal(Ca, Cb)
        if not move:
            for ch in (shared, alone):
                ch.set_placement(T, planner.q)
    with pytest.raises(InvalidInput, match="template"):
        ArmCollisionModel(robot, robot.manipulator("right_arm"), (), planner.q, planner.T_world_base,
                          template=shared.template)

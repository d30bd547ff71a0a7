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


def _robot_link_shapes(robot):
    """The robot's collision primitives (one of each link), in their own frames."""
    return [g.geometry for g in robot.collision_model.geometryObjects]


def test_obb_and_obbrss_bvhs_give_the_same_verdicts_as_python_fcl(robot):
    """A mesh's OBB BVH (the collision-only users' since issue 20) and its OBBRSS BVH (the
    distance users') answer the same for every robot link shape at random poses about the mug,
    with the project's request (enable_contact); python-fcl agrees where the shape is clear of
    the shallow-contact band."""
    import coal
    import fcl

    from cocoa_db.collision import coal_transform, make_shape
    from cocoa_db.scene import object_mesh
    from cocoa_db.spatial import axis_angle_rotations

    mesh = object_mesh("mug")
    obb, obbrss = make_shape("mesh", (), mesh, "OBB"), make_shape("mesh", (), mesh, "OBBRSS")
    assert obb.getNodeType() == coal.NODE_TYPE.BV_OBB and obbrss.getNodeType() == coal.NODE_TYPE.BV_OBBRSS
    g = fcl.BVHModel()
    g.beginModel(len(mesh.vertices), len(mesh.faces))
    g.addSubModel(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int32))
    g.endModel()
    fcl_mesh = fcl.CollisionObject(g, fcl.Transform())
    req, res, I = coal.CollisionRequest(), coal.CollisionResult(), coal.Transform3s()
    req.enable_contact = True
    rng = np.random.default_rng(3)
    hits = agree = 0
    for shape in _robot_link_shapes(robot):
        axes = rng.normal(size=(30, 3))
        R = axis_angle_rotations(axes / np.linalg.norm(axes, axis=1, keepdims=True), rng.uniform(0, np.pi, 30))
        for k in range(30):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R[k], rng.uniform([-0.12, -0.12, -0.05], [0.15, 0.12, 0.15])
            verdicts = []
            for bvh in (obb, obbrss):
                res.clear()
                verdicts.append(bool(coal.collide(shape, coal_transform(T), bvh, I, req, res)))
            assert verdicts[0] == verdicts[1]
            hits += verdicts[0]
            f = fcl.collide(_fcl_object(shape, T), fcl_mesh, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
            agree += f == verdicts[0]
    n = 30 * len(_robot_link_shapes(robot))
    assert 0.1 * n < hits < 0.9 * n        # both outcomes well represented
    assert agree >= 0.99 * n, (agree, n, hits)   # a second library (shallow contacts aside)


def test_mesh_stand_in_and_bound(robot):
    """A mesh's stand-in has its BVH's local box and node type (what a pinocchio model's cull and
    pair functors read); its solid bound is conservative: whatever touches the mesh touches it."""
    import coal

    from cocoa_db.collision import coal_transform, mesh_bound, mesh_bvh, mesh_stand_in
    from cocoa_db.scene import object_mesh

    mesh = object_mesh("mug")
    for bv in ("OBB", "OBBRSS"):
        real, stand_in = mesh_bvh(mesh.vertices, mesh.faces, bv), mesh_stand_in(mesh, bv)
        assert stand_in is mesh_stand_in(mesh, bv) and stand_in.getNodeType() == real.getNodeType()
        for s in (real, stand_in):
            s.computeLocalAABB()
        np.testing.assert_array_equal(stand_in.aabb_local.min_, real.aabb_local.min_)
        np.testing.assert_array_equal(stand_in.aabb_local.max_, real.aabb_local.max_)
    box, T_mesh_box = mesh_bound(mesh)
    bvh = mesh_bvh(mesh.vertices, mesh.faces, "OBB")
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    req.enable_contact = True
    rng = np.random.default_rng(5)
    touching = outside_box = 0
    for k in range(600):
        T = np.eye(4)
        T[:3, 3] = rng.uniform(-0.1, 0.14, 3)
        shape = coal.Box(*rng.uniform(0.005, 0.05, 3))
        res.clear()
        on_mesh = coal.collide(shape, coal_transform(T), bvh, coal.Transform3s(), req, res)
        res.clear()
        on_bound = coal.collide(shape, coal_transform(T), box, coal_transform(T_mesh_box), req, res)
        assert on_bound or not on_mesh
        touching += bool(on_mesh)
        outside_box += not on_bound
    assert touching > 50 and outside_box > 50


def test_arm_model_builds_a_mesh_bvh_only_when_a_check_needs_it(robot):
    """The arm model holds the mugs' stand-ins until a check can reach one (the cull's live pairs
    or a whole-model check); its verdicts are those of the model with the BVHs in place and of
    the model with every pair (no per-geometry reach filter), on random configurations."""
    from cocoa_db.query import Planner

    planner = Planner(robot, None, "table_mugs")
    arm = planner._arm(None)
    lazy = planner.arm_checker(arm, touching="mug_1")
    assert lazy._lazy and lazy._lazy_pairs.sum() > 0
    eager = planner.arm_checker(arm, touching="mug_1", reach_filter=False)
    eager._materialise()
    assert not eager._lazy and len(eager.geom_model.collisionPairs) > len(lazy.geom_model.collisionPairs)
    qs = np.random.default_rng(11).uniform(arm.lower, arm.upper, (600, len(arm.lower)))
    verdict_lazy, verdict_eager = lazy.screen(qs), eager.screen(qs)
    got = np.array([verdict_lazy(i) for i in range(len(qs))])
    np.testing.assert_array_equal(got, [verdict_eager(i) for i in range(len(qs))])
    assert 0 < got.sum() < len(qs)
    assert not lazy._lazy                     # some configuration reached a mug: the BVHs are in place
    np.testing.assert_array_equal(eager.in_collision_batch(qs[:200]), got[:200])
    fresh = planner.arm_checker(arm, touching="mug_2")
    assert fresh._lazy
    assert fresh.in_collision(qs[0]) == eager.in_collision(qs[0]) and not fresh._lazy


def test_geometry_data_requests_are_pinocchios_with_the_contact(robot):
    """make_geometry_data replaces the requests at once: each one has every setting of
    pinocchio's own request for its pair, enable_contact on, and is a copy of its own."""
    import warnings

    import pinocchio as pin

    from cocoa_db.collision import make_geometry_data

    gm = robot.collision_model
    ref = pin.GeometryData(gm)
    for r in ref.collisionRequests:
        r.enable_contact = True
    got = make_geometry_data(gm)

    def settings(r):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            vals = {a: getattr(r, a) for a in dir(r) if not a.startswith("_")}
        return {a: (v if isinstance(v, (bool, int, float, str)) else str(np.asarray(v).tolist()))
                for a, v in vals.items() if not callable(v)}

    assert len(got.collisionRequests) == len(ref.collisionRequests) > 100
    assert [settings(r) for r in got.collisionRequests] == [settings(r) for r in ref.collisionRequests]
    assert all(r.enable_contact for r in got.collisionRequests)
    got.collisionRequests[0].security_margin = 0.25
    assert got.collisionRequests[1].security_margin == 0.0

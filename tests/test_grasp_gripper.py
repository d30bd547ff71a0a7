"""The gripper from the robot model and the closing simulation, checked with python-fcl."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from cocoa_db.errors import InvalidInput
from cocoa_db.gripper import (GraspSimulator, Gripper, approach_rotation, box_contact_patch, reduce_contacts,
                              rotation_between)
from cocoa_db.objects import GraspObject, load_object


@pytest.fixture(scope="module")
def gripper(robot):
    return Gripper.from_robot(robot, "left_gripper")


def _fcl_mesh(mesh):
    import fcl

    m = fcl.BVHModel()
    m.beginModel(len(mesh.vertices), len(mesh.faces))
    m.addSubModel(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int32))
    m.endModel()
    return fcl.CollisionObject(m, fcl.Transform())


def _fcl_box(half, T):
    import fcl

    return fcl.CollisionObject(fcl.Box(*(2 * np.asarray(half))), fcl.Transform(T[:3, :3], T[:3, 3]))


def _fcl_collide(a, b) -> bool:
    import fcl

    return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


def _fcl_distance(a, b) -> float:
    import fcl

    return fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult())


def _gripper_boxes(gripper, T_object_tool, finger_values):
    return [(s, T) for s, T in zip(gripper.shapes, T_object_tool @ gripper.shape_poses(finger_values))]


def test_gripper_is_read_from_the_srdf_and_urdf(gripper, robot):
    assert gripper.name == "left_gripper" and gripper.manipulator == "left_arm" and gripper.tool_frame == "left_tool"
    assert gripper.joint == "left_gripper"
    assert gripper.lower == pytest.approx(-math.pi / 3) and gripper.upper == pytest.approx(math.pi / 3)
    assert gripper.open_value == pytest.approx(0.3)          # SRDF group_state "open"
    assert [f.joint for f in gripper.fingers] == ["left_gripper", "left_gripper_mimic"]
    assert [f.multiplier for f in gripper.fingers] == [1.0, -1.0]
    assert sorted(s.link for s in gripper.shapes) == ["left_finger_1_link", "left_finger_2_link", "left_palm_link"]
    palm = next(s for s in gripper.shapes if s.link == "left_palm_link")
    # the palm's box (0.02 x 0.11 x 0.05) is centred 0.135 m behind the tool point along x
    np.testing.assert_allclose(2 * palm.half_extents, [0.02, 0.11, 0.05])
    np.testing.assert_allclose(palm.T_frame_shape[:3, 3], [-0.135, 0, 0], atol=1e-12)
    assert Gripper.from_robot(robot, "left_arm").name == "left_gripper"
    with pytest.raises(InvalidInput, match="gripper must be one of"):
        Gripper.from_robot(robot, "third_hand")


@pytest.mark.parametrize("value", [-1.0, -0.3, 0.0, 0.3, 1.0])
def test_shape_poses_match_pinocchio_geometry_placements(gripper, robot, value):
    import pinocchio as pin

    q = robot.q_home.copy()
    q[robot.active_joint_names.index("left_gripper")] = value
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, robot.to_pinocchio(q))
    T_root_tool = robot.frame_poses(q, ["left_tool"])[0]
    ours = gripper.shape_poses(np.full(len(gripper.fingers), value))
    for s, T in zip(gripper.shapes, ours):
        T_pin = np.linalg.inv(T_root_tool) @ gdata.oMg[robot.collision_model.getGeometryId(s.name)].homogeneous
        np.testing.assert_allclose(T, T_pin, atol=1e-12)


def test_gripper_round_trips_through_its_summary(gripper):
    again = Gripper.from_summary(gripper.summary())
    assert again.geometry_hash() == gripper.geometry_hash()
    np.testing.assert_allclose(again.shape_poses([0.1, -0.2]), gripper.shape_poses([0.1, -0.2]))
    with pytest.raises(InvalidInput, match="summary"):
        Gripper.from_summary({"name": "x"})


def test_approach_rotation_puts_the_tool_x_axis_on_the_direction():
    rng = np.random.default_rng(1)
    for d in list(rng.normal(size=(20, 3))) + [np.array([-1.0, 0, 0]), np.array([1.0, 0, 0])]:
        d = d / np.linalg.norm(d)
        for roll in (0.0, 1.0, math.pi):
            R = approach_rotation(d, roll)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)
            np.testing.assert_allclose(R[:, 0], d, atol=1e-12)
        # roll turns the closing axis (tool y) about the approach
        R0, R1 = approach_rotation(d, 0.0), approach_rotation(d, 0.7)
        assert math.acos(np.clip(R0[:, 1] @ R1[:, 1], -1, 1)) == pytest.approx(0.7, abs=1e-9)
    np.testing.assert_allclose(rotation_between([0, 0, 1.0], [0, 0, 1.0]), np.eye(3))


def _slab(width: float, depth: float, height: float = 0.05):
    """A box object: ``width`` along y (the fingers close across it), ``depth`` along x."""
    mesh = trimesh.creation.box((depth, width, height))
    return GraspObject("slab", mesh, 0.1, 0.4)


def test_closing_on_a_thin_deep_slab_matches_the_analytic_finger_angle(gripper):
    # The palm meets the slab's front face; each finger then turns until its tip's inner corner
    # (0.125 m out, 0.016 m in from the pivot line at y = +-0.04) reaches the side at y = +-w/2:
    # 0.04 + 0.125 sin g - 0.016 cos g = w/2.
    w = 0.03
    slab = _slab(w, depth=0.3)
    sim = GraspSimulator(gripper, slab)
    g = sim.simulate(point=[0.15, 0, 0], direction=[-1, 0, 0], roll=0.0, standoff=0.0, preshape=gripper.open_value)
    assert g.valid and g.finger_touching.all()
    # the palm's front face (0.125 behind the tool point, here toward +x) on the slab's face at x = 0.15
    assert g.T_object_tool[0, 3] + 0.125 == pytest.approx(0.15, abs=2e-4)
    expected = [v for v in np.linspace(-1.0, 0.3, 200001)
                if abs(0.04 + 0.125 * math.sin(v) - 0.016 * math.cos(v) - w / 2) < 1e-5][0]
    np.testing.assert_allclose(g.finger_values, [expected, expected], atol=2e-3)
    # contacts: the palm patch (normal -x into the slab) and the fingertip edges on the side faces
    c = g.contacts
    links = [gripper.shapes[i].link for i in c.shapes]
    assert set(links) == {"left_palm_link", "left_finger_1_link", "left_finger_2_link"}
    palm = c.normals[np.array(links) == "left_palm_link"]
    np.testing.assert_allclose(palm, np.tile([-1.0, 0, 0], (len(palm), 1)), atol=1e-9)
    f1 = c.normals[np.array(links) == "left_finger_1_link"]
    np.testing.assert_allclose(np.abs(f1[:, 1]), 1.0, atol=1e-9)  # the slab's side normal, not the finger's tilt


def test_closing_result_is_checked_with_python_fcl(gripper):
    can = load_object("can")
    sim = GraspSimulator(gripper, can)
    obj = _fcl_mesh(can.mesh)
    checked = 0
    for point, direction, roll, standoff in (([0.033, 0, 0.06], [-1, 0, 0], 0.0, 0.0),
                                             ([0.0, 0.033, 0.09], [0, -1, 0], math.pi, 0.025),
                                             ([0.0, 0.0, 0.12], [0, 0, -1], 0.0, 0.0)):
        g = sim.simulate(point, direction, roll, standoff, gripper.open_value)
        assert g.valid
        boxes = _gripper_boxes(gripper, g.T_object_tool, g.finger_values)
        # nothing penetrates, and every finger that touches is within the tolerance
        for s, T in boxes:
            d = _fcl_distance(_fcl_box(s.half_extents, T), obj)
            assert d > -1e-6
        for f, touching in enumerate(g.finger_touching):
            s, T = boxes[1 + f]
            d = _fcl_distance(_fcl_box(s.half_extents, T), obj)
            if touching:
                assert d < 2 * sim.tolerance
                # closing 5 mrad further makes it collide
                more = g.finger_values.copy()
                more[f] += gripper.close_sign * 0.005
                s2, T2 = _gripper_boxes(gripper, g.T_object_tool, more)[1 + f]
                assert _fcl_collide(_fcl_box(s2.half_extents, T2), obj)
                checked += 1
            else:
                assert g.finger_values[f] == pytest.approx(gripper.closed_value)
        # moving the open gripper 1 mm further along the approach (before the standoff) collides
        T = g.T_object_tool.copy()
        T[:3, 3] += (standoff + 1e-3) * (T[:3, :3] @ gripper.approach_axis)
        assert any(_fcl_collide(_fcl_box(s.half_extents, Tb), obj)
                   for s, Tb in _gripper_boxes(gripper, T, np.full(2, gripper.open_value)))
        # contacts lie on the surface with unit inward normals
        for p, n in zip(g.contacts.points, g.contacts.normals):
            import fcl

            dot = fcl.CollisionObject(fcl.Sphere(1e-7), fcl.Transform(p))
            assert _fcl_distance(dot, obj) < 1e-3
            assert np.linalg.norm(n) == pytest.approx(1.0)
            radial = np.r_[p[:2], 0.0]
            if np.linalg.norm(radial) > 0.03 and abs(n[2]) < 0.5:   # on the side: pushing toward the axis
                assert n @ radial < 0
    assert checked >= 4


def test_fingers_reaching_their_limit_without_contact_are_reported(gripper):
    # a thin rod the fingers cannot reach near the palm: they close onto each other
    rod = GraspObject("rod", trimesh.creation.box((0.2, 0.01, 0.01)), 0.05, 0.4)
    sim = GraspSimulator(gripper, rod)
    g = sim.simulate([0.0, 0, 0.005], [0, 0, -1], 0.0, 0.0, gripper.open_value)
    assert not g.valid and "each other" in g.reason
    assert len(g.contacts) == 0


def test_contact_patch_of_a_face_on_a_face_is_the_overlap_rectangle():
    # a 0.02 x 0.02 x 0.02 box resting on a big flat box: the patch is its bottom face (grown by the margin)
    from cocoa_db.gripper import ObjectGeometry

    big = ObjectGeometry(trimesh.creation.box((0.2, 0.2, 0.1)))
    T = np.eye(4)
    T[:3, 3] = [0.03, -0.02, 0.05 + 0.01 + 5e-5]
    P, N = box_contact_patch(np.full(3, 0.01), T, big, margin=2e-4)
    P, N = reduce_contacts(P, N, 4)
    assert len(P) == 4
    np.testing.assert_allclose(sorted(map(tuple, np.round(P[:, :2], 6))),
                               [(0.02, -0.03), (0.02, -0.01), (0.04, -0.03), (0.04, -0.01)], atol=2.5e-4)
    np.testing.assert_allclose(N, np.tile([0, 0, -1.0], (4, 1)), atol=1e-12)


def test_mesh_contact_patch_of_a_face_on_a_face_is_the_overlap_rectangle_and_a_curve_a_line():
    # the same cube as a mesh shape: its surface samples within the margin are its bottom face
    from cocoa_db.gripper import ObjectGeometry, mesh_contact_patch, surface_samples

    cube = trimesh.creation.box((0.02, 0.02, 0.02))
    samples = surface_samples(cube.vertices, cube.faces, 0.002)
    assert len(samples) > 100 and np.abs(samples).max() <= 0.01 + 1e-12
    big = ObjectGeometry(trimesh.creation.box((0.2, 0.2, 0.1)))
    T = np.eye(4)
    T[:3, 3] = [0.03, -0.02, 0.05 + 0.01 + 5e-5]
    P, N = mesh_contact_patch(samples, T, big, margin=2e-4)
    assert len(P) >= 36                                      # the bottom face's 11 x 11 grid at least
    np.testing.assert_allclose(P[:, 2], 0.05, atol=1e-12)    # on the big box's top face
    P, N = reduce_contacts(P, N, 4, np.pi)
    np.testing.assert_allclose(sorted(map(tuple, np.round(P[:, :2], 6))),
                               [(0.02, -0.03), (0.02, -0.01), (0.04, -0.03), (0.04, -0.01)], atol=1e-9)
    np.testing.assert_allclose(N, np.tile([0, 0, -1.0], (4, 1)), atol=1e-12)
    # lifted clear by more than the margin: no contact
    T[2, 3] += 1e-3
    assert len(mesh_contact_patch(samples, T, big, margin=2e-4)[0]) == 0
    # a flat pad on a cylinder's side touches along a line parallel to its axis: the extreme points
    # span the pad's length, at the cylinder's surface, normals pointing into it
    cyl = ObjectGeometry(trimesh.creation.cylinder(radius=0.04, height=0.2, sections=256))
    T = np.eye(4)
    T[:3, 3] = [0.04 + 0.01 + 5e-5, 0.0, 0.0]
    P, N = mesh_contact_patch(samples, T, cyl, margin=2e-4)
    np.testing.assert_allclose(np.linalg.norm(P[:, :2], axis=1), 0.04, atol=1e-4)
    assert np.ptp(P[:, 2]) == pytest.approx(0.02, abs=1e-9) and np.ptp(P[:, 1]) < 0.01
    assert np.all(N[:, 0] < -0.99)


def test_bad_simulation_input_names_the_argument(gripper):
    sim = GraspSimulator(gripper, load_object("box"))
    with pytest.raises(InvalidInput, match="preshape must lie"):
        sim.simulate([0.03, 0, 0.05], [-1, 0, 0], 0.0, 0.0, 2.0)
    with pytest.raises(InvalidInput, match="standoff must be"):
        sim.simulate([0.03, 0, 0.05], [-1, 0, 0], 0.0, -0.1, 0.3)


# ----- stock grippers (example-robot-data): the Panda hand and the PR2 gripper ------------------
def _stock(name):
    from cocoa_db.errors import RobotModelError
    from cocoa_db.robot import load_robot

    try:
        from cocoa_db.robot.stock import robots_dir

        d = robots_dir()
    except RobotModelError as exc:
        pytest.skip(f"example-robot-data is needed: {exc}")
    files = {"panda": ("panda_description/urdf/panda.urdf", "panda_description/srdf/panda.srdf", "arm"),
             "pr2": ("pr2_description/urdf/pr2.urdf", "pr2_description/srdf/pr2.srdf", "left_arm")}[name]
    return load_robot(d / files[0], d / files[1]), files[2]


def _user_box(tmp_path):
    """A user mesh (a 4 x 5 x 9 cm block, in mm) in a user library."""
    import trimesh

    m = trimesh.creation.box((40.0, 50.0, 90.0))
    m.apply_translation((0, 0, 45.0))
    m.export(tmp_path / "block.stl")
    (tmp_path / "mine.yaml").write_text("objects:\n  block:\n    mesh: block.stl\n    mass: 0.2\n"
                                        "    friction: 0.6\n    scale: 0.001\n")
    return tmp_path / "mine.yaml"


def _antipodal(points, normals, fingers, mu) -> bool:
    """Independent of grasp_quality: two contacts on different fingers whose connecting line lies
    in both friction cones (normals point into the object)."""
    half = np.arctan(mu) + 1e-9
    for i in range(len(points)):
        for j in range(len(points)):
            if fingers[i] == fingers[j]:
                continue
            d = points[j] - points[i]
            L = np.linalg.norm(d)
            if L < 1e-6:
                continue
            a_i = np.arccos(np.clip(normals[i] @ d / L, -1, 1))
            a_j = np.arccos(np.clip(-normals[j] @ d / L, -1, 1))
            if a_i <= half and a_j <= half:
                return True
    return False


@pytest.mark.parametrize("name, model", [("panda", "hard"), ("pr2", "hard")])
def test_stock_grippers_close_in_their_joint_space_and_get_force_closure(name, model, tmp_path):
    from cocoa_db import stores
    from cocoa_db.generators import grasp as gen
    from cocoa_db.gripper import Gripper
    from cocoa_db.objects import load_object

    robot, arm = _stock(name)
    g = Gripper.from_robot(robot, arm)
    if name == "panda":   # two sliding fingers, the second the mimic of the first; approach along the TCP's z
        assert [f.prismatic for f in g.fingers] == [True, True] and g.approach_axis.tolist() == [0, 0, 1]
        T0, T1 = g.finger_transform(0, 0.0), g.finger_transform(0, 0.03)
        assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) == pytest.approx(0.03, abs=1e-12)
    else:                 # palm -> finger -> finger tip, all from one joint and its mimics
        assert [len(f.segments) for f in g.fingers] == [2, 2]
        # the tip follows the finger by forward kinematics through pinocchio at the same joint value
        import pinocchio as pin

        q = robot.q_home.copy()
        q[robot.active_joint_names.index(g.joint)] = 0.3
        Tw = robot.frame_poses(q, [g.tool_frame, "l_gripper_l_finger_tip_link"])
        seg = next(s.segment for s in g.shapes if s.link == "l_gripper_l_finger_tip_link")
        np.testing.assert_allclose(np.linalg.inv(Tw[0]) @ Tw[1], g.finger_transform(0, 0.3, seg), atol=1e-9)
    lib = _user_box(tmp_path)
    cfg = gen.GraspConfig(gripper=arm, grid_spacing=0.03, rolls=(0.0, np.pi / 2), standoffs=(0.0,),
                          robust_samples=0, contact_model=model)
    for obj_name, library in (("mug", None), ("block", lib)):
        obj = load_object(obj_name, library)
        rep = gen.build(cfg, tmp_path, obj=obj, robot=robot, library=None if library is None else str(library),
                        executor="serial", progress=False)
        table = stores.grasp.open(rep.path)
        table.check_gripper(g)
        assert len(table) >= 3, (name, obj_name, len(table))
        best = min(20, len(table))
        mu = obj.friction
        for k in range(best):
            n = int(table.n_contacts[k])
            links = table.contact_links[k, :n]
            names = table.attrs["contact_link_names"]
            finger_of = [next((s.finger for s in g.shapes if s.link == names[c]), -1) for c in links]
            assert _antipodal(table.contacts[k, :n], table.contact_normals[k, :n], finger_of, mu), (name, obj_name, k)

"""The grasp database: OpenRAVE's sampling, the store, parallel/serial/resume, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from cocoa_db import stores
from cocoa_db.errors import InvalidInput, StaleDatabase
from cocoa_db.generators import grasp as G
from cocoa_db.generators.grasp import GraspConfig, approach_rays, build
from cocoa_db.grasp_quality import grasp_quality
from cocoa_db.gripper import GraspSimulator, Gripper
from cocoa_db.objects import load_object

#: coarse sampling for tests
COARSE = GraspConfig(grid_spacing=0.04, rolls=(0.0, math.pi / 2), standoffs=(0.0, 0.025), robust_samples=3,
                     rays_per_chunk=6)

DATASETS = ("T_object_gripper", "approach_direction", "approach_point", "roll", "standoff", "preshape", "finger_values",
            "finger_touching", "contacts", "contact_normals", "contact_links", "n_contacts", "epsilon", "volume",
            "robustness", "ray_index", "object_vertices", "object_faces")


@pytest.fixture(scope="module")
def can():
    return load_object("can")


@pytest.fixture(scope="module")
def can_store(tmp_path_factory, robot, can):
    out = tmp_path_factory.mktemp("grasp")
    res = build(COARSE, out, obj=can, robot=robot, executor="serial", progress=False)
    return res


def _datasets(path) -> dict:
    with stores.open_store(path, format=stores.grasp.FORMAT) as s:
        return {k: s[k] for k in s.names()}


def test_approach_rays_follow_openrave_box_grid():
    mesh = trimesh.creation.box((0.06, 0.04, 0.10))
    rays = approach_rays(mesh, grid_spacing=0.02, box_padding=0.01)
    # OpenRAVE's axis grid: from -e in steps of delta, 0, then delta.. below e (e = half extent + padding)
    axis = {e: G._grid_axis(e, 0.02) for e in (0.04, 0.03, 0.06)}
    np.testing.assert_allclose(axis[0.04], [-0.04, -0.02, 0.0, 0.02])
    n_faces = 2 * (len(axis[0.04]) * len(axis[0.03]) + len(axis[0.04]) * len(axis[0.06]) + len(axis[0.03]) * len(axis[0.06]))
    assert rays.n_cast == n_faces
    # every hit is on the box surface, approached along the negative outward normal (the cast direction)
    assert len(rays) > 0
    on_face = np.isclose(np.abs(rays.points), [0.03, 0.02, 0.05], atol=1e-12).any(axis=1)
    assert on_face.all()
    np.testing.assert_allclose(rays.directions, rays.cast, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rays.normals, axis=1), 1.0)


def test_store_layout_attributes_and_best_first_order(can_store, can, robot):
    res = can_store
    assert res.path.name == "grasp.left_gripper.can.h5" and res.counts["force_closure"] > 0
    gs = stores.grasp.open(res.path)
    assert len(gs) == res.counts["force_closure"]
    d = _datasets(res.path)
    assert set(DATASETS) <= set(d)
    G_, C = len(gs), COARSE.max_contacts
    assert d["T_object_gripper"].shape == (G_, 7) and d["contacts"].shape == (G_, C, 3) and d["finger_values"].shape == (G_, 2)
    a = gs.attrs
    assert a["grasp_frame"] == "left_tool" and "T_world_tool = T_world_object @ T_object_gripper" in a["pose_convention"]
    assert a["counts"]["tested"] == res.counts["tested"] == len(approach_rays(can.mesh, 0.04, 0.01)) * 4
    assert a["object"]["name"] == "can" and a["gripper"]["tool_frame"] == "left_tool"
    # best first: robustness, then epsilon
    key = list(zip(-gs.robustness, -gs.epsilon))
    assert key == sorted(key)
    assert np.all(gs.epsilon > 0) and np.all((gs.robustness >= 0) & (gs.robustness <= 1))
    # the tool's approach axis is the stored approach direction; contacts padded with NaN
    Ts = gs.Ts_object_gripper
    np.testing.assert_allclose(Ts[:, :3, 0], gs.approach_direction, atol=1e-9)
    n = d["n_contacts"]
    for g in range(G_):
        assert np.isfinite(gs.contacts[g, :n[g]]).all() and np.isnan(gs.contacts[g, n[g]:]).all()
        assert np.all(gs.contact_links[g, n[g]:] == -1)


def test_stored_quality_recomputes_from_stored_contacts(can_store, can):
    gs = stores.grasp.open(can_store.path)
    for g in range(min(len(gs), 15)):
        ok = np.isfinite(gs.contacts[g]).all(axis=1)
        q = grasp_quality(gs.contacts[g][ok], gs.contact_normals[g][ok], can.friction, can.center_of_mass,
                          can.characteristic_length)
        assert q.force_closure and q.epsilon == pytest.approx(gs.epsilon[g], rel=1e-6)


def test_a_stored_grasp_re_simulates_to_itself(can_store, can, robot):
    gs = stores.grasp.open(can_store.path)
    sim = GraspSimulator(Gripper.from_robot(robot), can)
    for g in (0, len(gs) // 2, len(gs) - 1):
        s = sim.simulate(gs.approach_point[g], gs.approach_direction[g], gs.roll[g], gs.standoff[g], gs.preshape[g])
        np.testing.assert_allclose(s.T_object_tool, gs.Ts_object_gripper[g], atol=1e-9)
        np.testing.assert_allclose(s.finger_values, gs.finger_values[g], atol=1e-12)


def test_processes_and_serial_builds_write_the_same_datasets(can_store, can, robot, tmp_path):
    res = build(COARSE, tmp_path, obj=can, robot=robot, executor="processes", workers=2, progress=False)
    assert res.workers == 2
    a, b = _datasets(can_store.path), _datasets(res.path)
    for k in DATASETS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_an_interrupted_build_resumes_to_the_same_store(can_store, can, robot, tmp_path, monkeypatch):
    real_work = G.work

    def failing(chunk):
        if chunk.id == 2:
            raise RuntimeError("killed")
        return real_work(chunk)

    monkeypatch.setattr(G, "work", failing)
    with pytest.raises(RuntimeError, match="killed"):
        build(COARSE, tmp_path, obj=can, robot=robot, executor="serial", progress=False)
    partial = stores.partial_path(tmp_path / "grasp.left_gripper.can.h5")
    assert partial.exists()
    monkeypatch.setattr(G, "work", real_work)
    res = build(COARSE, tmp_path, obj=can, robot=robot, executor="serial", progress=False, resume=True)
    assert not partial.exists()
    a, b = _datasets(can_store.path), _datasets(res.path)
    for k in DATASETS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_store_identity_checks(can_store, can, robot):
    gripper = Gripper.from_robot(robot)
    good = stores.grasp.gripper_object_hash(gripper, can)
    assert stores.grasp.open(can_store.path, expected_hash=good).attrs["robot_hash"] == good
    assert stores.grasp.gripper_object_hash(gripper, can.scaled(1.01)) != good
    with pytest.raises(StaleDatabase, match="rebuild"):
        stores.grasp.open(can_store.path, expected_hash="0" * 16)


def test_mug_has_handle_and_body_grasps(robot, tmp_path):
    mug = load_object("mug")
    cfg = GraspConfig(rolls=(0.0, math.pi / 2), standoffs=(0.0,), robust_samples=0, rays_per_chunk=40)
    res = build(cfg, tmp_path, obj=mug, robot=robot, executor="serial", progress=False)
    gs = stores.grasp.open(res.path)
    radius = np.linalg.norm(gs.contacts[..., :2], axis=-1)
    fingers = gs.contact_links >= 1  # shapes 1 and 2 are the fingers
    on_handle = np.array([np.all(radius[g][fingers[g]] > 0.041) for g in range(len(gs))])
    on_body = np.array([np.all(radius[g][fingers[g]] < 0.0405) for g in range(len(gs))])
    assert on_handle.sum() >= 1 and on_body.sum() >= 20


@pytest.mark.parametrize("name", ["mug", "knife", "can", "box", "bowl"])
def test_every_library_object_gets_force_closure_grasps(robot, tmp_path, name):
    # a quarter of the default sampling (benchmarks/grasp.py checks >= 20 at the default)
    cfg = GraspConfig(grid_spacing=0.03, rolls=(0.0, math.pi / 2), standoffs=(0.025,), robust_samples=0,
                      rays_per_chunk=100)
    res = build(cfg, tmp_path, obj=load_object(name), robot=robot, executor="serial", progress=False)
    assert res.counts["force_closure"] >= 5


def test_config_validation_names_the_field():
    with pytest.raises(InvalidInput, match="grid_spacing must be"):
        GraspConfig(grid_spacing=0.0)
    with pytest.raises(InvalidInput, match="standoffs must hold finite numbers >= 0"):
        GraspConfig(standoffs=(-0.01,))
    with pytest.raises(InvalidInput, match="rolls must not be empty"):
        GraspConfig(rolls=())
    with pytest.raises(InvalidInput, match="robust_samples must be an integer"):
        GraspConfig(robust_samples=-1)
    with pytest.raises(InvalidInput, match="contact_margin must be >= tolerance"):
        GraspConfig(tolerance=1e-3, contact_margin=1e-4)
    with pytest.raises(InvalidInput, match="rolls must be angles in rad"):
        GraspConfig(rolls=(0.0, 90.0))


def _cli(args):
    from cocoa_db.cli.main import cli

    return CliRunner().invoke(cli, args, catch_exceptions=False)


def test_cli_build_and_plot(tmp_path):
    r = _cli(["build", "grasp", "--object", "can", "--out", str(tmp_path), "--grid-spacing", "0.05", "--rolls-deg", "0,90",
              "--standoffs", "0.025", "--robust-samples", "2", "--executor", "serial", "--quiet"])
    assert r.exit_code == 0, r.output
    assert "can:" in r.output and "force-closure grasps" in r.output
    path = tmp_path / "grasp.left_gripper.can.h5"
    assert path.exists()
    png = tmp_path / "can.png"
    r = _cli(["plot", "grasps", str(path), "-o", str(png)])
    assert r.exit_code == 0, r.output
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600


def test_cli_unknown_object_is_a_clear_error(tmp_path):
    from cocoa_db.cli.main import cli

    r = CliRunner().invoke(cli, ["build", "grasp", "--object", "teapot", "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "error: UnknownObject: object must be one of ['mug'" in r.output


def test_a_sphere_larger_than_the_opening_gets_no_grasp_and_the_build_says_so(tmp_path):
    import yaml

    trimesh.creation.icosphere(subdivisions=3, radius=0.2).export(tmp_path / "big_sphere.ply")
    (tmp_path / "objects.yaml").write_text(yaml.safe_dump(
        {"objects": {"big_sphere": {"mesh": "big_sphere.ply", "mass": 2.0, "friction": 0.5,
                                    "symmetry": {"axis": [0, 0, 1], "order": 0}}}}))
    out = tmp_path / "out"
    r = _cli(["build", "grasp", "--object", "all", "--library", str(tmp_path / "objects.yaml"), "--out", str(out),
              "--grid-spacing", "0.1", "--rolls-deg", "0,90", "--standoffs", "0", "--robust-samples", "0",
              "--executor", "serial", "--quiet"])
    assert r.exit_code == 0, r.output
    assert "big_sphere: 0 force-closure grasps" in r.output             # stdout and stderr, interleaved
    assert "warning: no force-closure grasp found for 'big_sphere'" in r.output
    gs = stores.grasp.open(out / "grasp.left_gripper.big_sphere.h5")
    assert len(gs) == 0 and gs.T_object_gripper.shape == (0, 7)
    assert "no force-closure grasp" in gs.attrs["warning"] and gs.attrs["counts"]["tested"] > 0


def test_cli_info_and_verify_know_grasp_stores(can_store):
    r = _cli(["verify", str(can_store.path), "--robot"])
    assert r.exit_code == 0, r.output
    assert "robot hash matches the robot model" in r.output
    r = _cli(["info", str(can_store.path)])
    assert r.exit_code == 0 and "cocoa-db/grasp" in r.output and "T_object_gripper" in r.output


def test_build_takes_an_object_name_and_rejects_anything_else(robot, tmp_path):
    cfg = GraspConfig(grid_spacing=0.06, rolls=(0.0,), standoffs=(0.0,), robust_samples=0)
    res = build(cfg, tmp_path, obj="box", robot=robot, executor="serial", progress=False)
    assert res.details["object"] == "box" and res.path.exists()
    with pytest.raises(InvalidInput, match="obj must be a GraspObject"):
        build(cfg, tmp_path, obj=42, robot=robot, executor="serial", progress=False)

"""User objects (issue 16 item 7): a user's mesh gets grasps with `build grasp --mesh`, is placed
in a scene YAML (a mesh entry, or a user library the scene names), and `query grasp` /
`query base-placement` answer for it; every answer is re-checked as the query tests do (FK,
an independent collision check, the approach). Bad meshes are typed errors naming the file."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cocoa_db.errors import InvalidInput
from cocoa_db.objects import InvalidMesh, find_object, mesh_object, register_object
from cocoa_db.query import Planner
from cocoa_db.scene import load_scene, object_mesh
from test_query_base_poses import verify_placement
from test_query_grasps import verify_grasp


def _cli(*args):
    from cocoa_db.cli.main import cli

    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def _block(path, size=(0.03, 0.05, 0.10)):
    """A box standing on its bottom face (the object frame's origin), written with trimesh."""
    import trimesh

    m = trimesh.creation.box(size)
    m.apply_translation([0, 0, size[2] / 2])
    m.export(path)
    return path


def _apartment_with(tmp_path, entry: dict, extra: dict | None = None):
    """The apartment with the user object ``entry`` where the knife lies (the knife's target left out)."""
    from cocoa_db.scene import scene_path

    doc = yaml.safe_load(scene_path("apartment").read_text())
    knife = next(o for o in doc["objects"] if o["name"] == "knife")
    place = {k: knife[k] for k in ("surface", "xy", "yaw")}
    doc["objects"] = [o for o in doc["objects"] if o["name"] != "knife"] + [dict(entry, **place)]
    doc.pop("targets", None)
    doc.update(extra or {})
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture(scope="module")
def user_db(knife_db, tmp_path_factory):
    """The knife databases' reachability stores beside the user block's grasps (built by the CLI)."""
    d = tmp_path_factory.mktemp("user_db")
    for f in knife_db.glob("*.h5"):
        if not f.name.startswith("grasp."):
            os.symlink(f, d / f.name)
    mesh = _block(d / "uo_block.stl")
    res = _cli("build", "grasp", "--mesh", mesh, "--out", d, "--grid-spacing", 0.03, "--robust-samples", 0,
               "--standoffs", 0, "--executor", "serial", "--quiet")
    assert res.exit_code == 0, res.output
    assert (d / "grasp.left_gripper.uo_block.h5").is_file()
    return d


def test_build_grasp_mesh_store_records_the_object(user_db):
    from cocoa_db import stores

    table = stores.grasp.open(user_db / "grasp.left_gripper.uo_block.h5")
    assert len(table) > 0 and table.object_name == "uo_block"
    cfg = table.attrs["config"]
    assert cfg["library"].endswith("uo_block.stl") and cfg["object_properties"]["mass"] == pytest.approx(0.1)
    assert "--mesh" in table.attrs["rebuild_command"]
    res = _cli("verify", "--robot", user_db / "grasp.left_gripper.uo_block.h5")
    assert res.exit_code == 0 and "matches" in res.output, res.output


def test_user_mesh_in_a_scene_gets_placements_and_grasps(user_db, robot, tmp_path):
    scene = _apartment_with(tmp_path, {"name": "block_1", "mesh": str(user_db / "uo_block.stl")})
    res = _cli("query", "base-placement", "--scene", scene, "--object", "block_1", "--db", user_db, "-n", 3, "--json")
    assert res.exit_code == 0, res.output
    cli_places = json.loads(res.output)["placements"]
    assert len(cli_places) >= 1
    planner = Planner(robot, user_db, scene)
    assert planner.scene.object("block_1").kind == "uo_block"
    places = planner.base_poses("block_1")
    assert [round(p.pose[0], 4) for p in places][:len(cli_places)] == [p["x"] for p in cli_places][:len(places)]
    for p in places:
        verify_placement(planner, robot, p, "block_1")
    x, y, yaw, _ = places.best.pose
    res = _cli("query", "grasp", "--scene", scene, "--object", "block_1", "--db", user_db, "--base", x, y, yaw, "--json")
    assert res.exit_code == 0, res.output
    cli_grasps = json.loads(res.output)["grasps"]
    planner.set_state(q=places.best.q, base_pose=(x, y, yaw))
    grasps = planner.grasps("block_1")
    assert len(grasps) >= 1 and [g["index"] for g in cli_grasps] == [g.index for g in grasps]
    for g in grasps:
        verify_grasp(planner, robot, g)


def test_query_library_option_and_a_store_for_other_properties(user_db, tmp_path):
    """`--library` makes a user kind known to the query; a scene giving the block another mass
    than its store was built with is a StaleDatabase, not a silent answer."""
    _block(tmp_path / "uo_cli_kind.stl", (0.04, 0.04, 0.06))
    scene = _apartment_with(tmp_path, {"name": "k_1", "object": "uo_cli_kind"})
    nav = ["query", "navigate", "--scene", scene, "--start", 1.2, 2.2, 0, "--goal", 1.6, 2.4, 0, "--json"]
    res = _cli(*nav)
    assert res.exit_code == 2 and "UnknownObject" in res.output and "uo_cli_kind" in res.output, res.output
    res = _cli(*nav, "--library", tmp_path / "uo_cli_kind.stl")
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["goal"][:2] == [1.6, 2.4]
    db = tmp_path / "db"
    res = _cli("build", "grasp", "--mesh", user_db / "uo_block.stl", "--name", "uo_stale", "--out", db,
               "--grid-spacing", 0.05, "--robust-samples", 0, "--standoffs", 0, "--executor", "serial", "--quiet")
    assert res.exit_code == 0, res.output
    heavy = _apartment_with(tmp_path, {"name": "block_1", "mesh": str(user_db / "uo_block.stl"), "object": "uo_stale",
                                       "mass": 0.3})
    res = _cli("query", "grasp", "--scene", heavy, "--object", "block_1", "--db", db)
    assert res.exit_code == 2 and "StaleDatabase" in res.output and "another mesh" in res.output, res.output


def test_scene_library_and_planner_library(tmp_path):
    """An OBJ in a user library: named by the scene's ``library:``, or given as Planner(library=...)."""
    _block(tmp_path / "prism.obj", (0.04, 0.04, 0.08))
    (tmp_path / "lib.yaml").write_text(yaml.safe_dump(
        {"objects": {"uo_prism": {"mesh": "prism.obj", "mass": 0.3, "friction": 0.7}}}))
    scene = _apartment_with(tmp_path, {"name": "prism_1", "object": "uo_prism"}, {"library": "lib.yaml"})
    s = load_scene(scene)
    assert s.object("prism_1").kind == "uo_prism" and s.user_objects["uo_prism"].friction == 0.7
    ob = s.object_obstacle("prism_1")
    assert np.allclose(ob.mesh.extents, [0.04, 0.04, 0.08])
    # the object rests on the shelf board: its lowest point on the surface
    lowest = (np.asarray(ob.mesh.vertices) @ ob.T_world_obstacle[:3, :3].T + ob.T_world_obstacle[:3, 3])[:, 2].min()
    assert lowest == pytest.approx(s.surface("knife_shelf/board_3").z, abs=1e-9)
    assert "prism_1" in [o.name for o in s.collision_obstacles()]
    # Planner(library=...): the scene names the kind only
    doc = yaml.safe_load(scene.read_text())
    doc.pop("library")
    (tmp_path / "bare.yaml").write_text(yaml.safe_dump(doc))
    p = Planner(None, None, tmp_path / "bare.yaml", library=tmp_path / "lib.yaml")
    assert p.scene.object("prism_1").kind == "uo_prism"
    assert find_object("uo_prism").mass == 0.3


def test_one_kind_one_mesh(tmp_path):
    a = mesh_object(_block(tmp_path / "a.stl"), name="uo_clash")
    register_object(a)
    assert register_object(mesh_object(tmp_path / "a.stl", name="uo_clash")) is a   # the same mesh again: fine
    other = mesh_object(_block(tmp_path / "b.stl", (0.05, 0.05, 0.05)), name="uo_clash")
    with pytest.raises(InvalidInput, match=r"uo_clash.*b\.stl.*a\.stl"):
        register_object(other)
    big_mug = mesh_object(_block(tmp_path / "m.stl"), name="mug")
    with pytest.raises(InvalidInput, match="'mug'.*another mesh"):
        register_object(big_mug)
    with pytest.raises(InvalidInput, match="uo_never_registered"):
        object_mesh("uo_never_registered")


def _bad_meshes(tmp_path):
    import trimesh

    out = {}
    out["missing"] = (tmp_path / "missing.stl", "not found")
    (tmp_path / "empty.stl").write_bytes(b"")
    out["empty"] = (tmp_path / "empty.stl", "empty")
    holed = trimesh.creation.box([0.05, 0.05, 0.05])
    holed.update_faces(np.arange(len(holed.faces)) != 0)
    holed.export(tmp_path / "holed.stl")
    out["holed"] = (tmp_path / "holed.stl", "not watertight")
    m = trimesh.creation.box([0.05, 0.05, 0.05])
    v = m.vertices.copy()
    v[0] = np.nan
    trimesh.Trimesh(v, m.faces, process=False).export(tmp_path / "nan.obj")
    out["nan"] = (tmp_path / "nan.obj", "NaN")
    _block(tmp_path / "huge.stl", (3.0, 0.05, 0.05))
    out["huge"] = (tmp_path / "huge.stl", "m across")
    trimesh.creation.icosphere(4, 0.03).export(tmp_path / "dense.stl")
    out["dense"] = (tmp_path / "dense.stl", "faces, more than")
    return out


def test_bad_meshes_are_typed_errors_naming_the_file(tmp_path, monkeypatch):
    import cocoa_db.objects as objects

    monkeypatch.setattr(objects, "MAX_MESH_FACES", 1000)      # the icosphere's 5120 faces are "too many"
    for key, (path, match) in _bad_meshes(tmp_path).items():
        with pytest.raises(InvalidMesh, match=match) as exc:
            mesh_object(path, name=f"uo_{key}")
        assert str(path) in str(exc.value), key
        # the same from a scene's mesh entry, naming the scene entry too
        scene = _apartment_with(tmp_path, {"name": f"bad_{key}", "mesh": path.name})
        with pytest.raises(InvalidMesh, match=match) as exc:
            load_scene(scene)
        assert str(path) in str(exc.value) and f"bad_{key}" in str(exc.value), key
        # and from the command line: exit 2, the typed error, no traceback
        res = _cli("build", "grasp", "--mesh", path, "--out", tmp_path / "db")
        assert res.exit_code == 2 and "InvalidMesh" in res.output and str(path) in res.output, res.output
        assert "Traceback" not in res.output


def test_scene_mesh_entry_errors(tmp_path):
    _block(tmp_path / "uo_e.stl")
    for entry, match in [({"name": "e", "object": "mug", "mass": 0.2}, "belong to a user mesh"),
                         ({"name": "e", "mesh": 3}, "mesh must be a mesh file"),
                         ({"name": "e", "mesh": "uo_e.stl", "mass": -1}, "mass must be > 0"),
                         ({"name": "e", "mesh": "uo_e.stl", "scale": 0}, "scale must be a number > 0"),
                         ({"name": "e", "mesh": "uo_e.stl", "symmetry": "round"}, "symmetry must be")]:
        with pytest.raises(InvalidInput, match=match):
            load_scene(_apartment_with(tmp_path, entry))
    with pytest.raises(InvalidInput, match="library"):
        load_scene(_apartment_with(tmp_path, {"name": "e", "object": "mug"}, {"library": "nope.yaml"}))


def test_query_library_option_is_refused_with_a_server(tmp_path):
    res = _cli("query", "grasp", "--server", "http://127.0.0.1:9", "--object", "x", "--library", _block(tmp_path / "l.stl"))
    assert res.exit_code == 2 and "--library" in res.output, res.output


def test_a_named_mesh_store_with_its_own_properties_verifies_and_hints_its_own_build(tmp_path):
    from cocoa_db import stores
    from cocoa_db.errors import StaleDatabase
    from cocoa_db.objects import load_object

    mesh = _block(tmp_path / "part.stl", size=(0.03, 0.04, 0.08))
    res = _cli("build", "grasp", "--mesh", mesh, "--name", "widget", "--mass", 0.25, "--friction", 0.7, "--out", tmp_path,
               "--grid-spacing", 0.05, "--robust-samples", 0, "--standoffs", 0, "--executor", "serial", "--quiet")
    assert res.exit_code == 0, res.output
    store = tmp_path / "grasp.left_gripper.widget.h5"
    res = _cli("verify", "--robot", store)
    assert res.exit_code == 0 and "matches" in res.output, res.output
    table = stores.grasp.open(store)
    with pytest.raises(StaleDatabase) as e:
        table.check_object(load_object("mug"))      # another object: the hint is the store's own --mesh build
    assert "--mesh" in str(e.value) and "widget" in str(e.value)

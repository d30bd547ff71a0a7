"""The object library: built-in meshes, YAML properties, validation, ray casting."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cocoa_db.errors import InvalidInput
from cocoa_db.objects import (GraspObject, InvalidMesh, ObjectLibrary, Symmetry, UnknownObject, load_object,
                              object_names, ray_hits)

BUILT_IN = ("mug", "knife", "can", "box", "bowl")


@pytest.fixture(scope="module")
def library():
    return ObjectLibrary()


def _write_library(tmp_path: Path, entries: dict, meshes: dict) -> Path:
    import yaml

    for name, mesh in meshes.items():
        if isinstance(mesh, bytes):
            (tmp_path / name).write_bytes(mesh)
        else:
            mesh.export(tmp_path / name)
    path = tmp_path / "objects.yaml"
    path.write_text(yaml.safe_dump({"objects": entries}))
    return path


def test_builtin_library_has_the_five_objects_watertight_and_small(library):
    assert set(BUILT_IN) <= set(library.names)
    for obj in library.load_all():
        assert obj.mesh.is_watertight and obj.mesh.is_winding_consistent and obj.mesh.volume > 0
        assert 0 < len(obj.mesh.faces) <= 3000
        assert obj.mass > 0 and 0 < obj.friction < 1
        assert obj.characteristic_length > 0
        lo, _ = obj.mesh.bounds
        assert abs(lo[2]) < 1e-9  # rests on z = 0


def test_builtin_sizes_fit_the_gripper(library):
    # the can's diameter, the mug body and handle, the knife's built-up handle (see data/make_objects.py)
    assert library.load("can").extents[:2] == pytest.approx([0.066, 0.066], abs=1e-3)
    mug = library.load("mug")
    assert mug.extents[0] == pytest.approx(0.118, abs=2e-3)        # body 0.08 + handle
    assert library.load("knife").extents[1] == pytest.approx(0.044, abs=1e-3)
    assert library.load("bowl").extents[0] <= 0.123                  # below the open fingertip gap


def test_properties_and_symmetry_parse(library):
    can = library.load("can")
    assert can.symmetry == Symmetry((0.0, 0.0, 1.0), 0) and can.symmetry.kind == "continuous"
    assert library.load("mug").symmetry.kind == "none"
    assert library.load("box").symmetry.order == 2
    props = can.properties()
    assert props["name"] == "can" and props["mesh_hash"] == can.mesh_hash and props["faces"] == len(can.mesh.faces)
    np.testing.assert_allclose(can.center_of_mass, [0, 0, 0.06], atol=1e-6)


def test_load_object_and_names_match_the_library():
    assert object_names()[:5] == BUILT_IN
    assert load_object("mug").mesh_hash == ObjectLibrary().load("mug").mesh_hash
    assert ObjectLibrary().resolve("all") == object_names()
    assert ObjectLibrary().resolve("mug, can") == ("mug", "can")


def test_unknown_object_name_is_a_typed_error_listing_the_names(library):
    with pytest.raises(UnknownObject, match=r"object must be one of \['mug'.*got 'teapot'"):
        library.load("teapot")
    with pytest.raises(UnknownObject):
        library.resolve("mug,teapot")
    assert issubclass(UnknownObject, InvalidInput)


def test_non_watertight_mesh_is_a_typed_error(tmp_path):
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    holed = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    path = _write_library(tmp_path, {"holed": {"mesh": "holed.ply", "mass": 0.1, "friction": 0.4}}, {"holed.ply": holed})
    with pytest.raises(InvalidMesh, match=r"'holed'.*not watertight"):
        ObjectLibrary(path).load("holed")
    with pytest.raises(InvalidMesh, match="not watertight"):
        GraspObject("holed", holed, 0.1, 0.4)


def test_empty_and_missing_meshes_are_typed_errors(tmp_path):
    empty = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n" \
            b"element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    path = _write_library(tmp_path, {"empty": {"mesh": "empty.ply", "mass": 0.1, "friction": 0.4},
                                     "ghost": {"mesh": "ghost.ply", "mass": 0.1, "friction": 0.4}}, {"empty.ply": empty})
    lib = ObjectLibrary(path)
    with pytest.raises(InvalidMesh, match=r"'empty'.*(empty|no triangles)"):
        lib.load("empty")
    with pytest.raises(InvalidMesh, match="not found"):
        lib.load("ghost")
    with pytest.raises(InvalidMesh, match="empty"):
        GraspObject("e", trimesh.Trimesh(), 0.1, 0.4)


@pytest.mark.parametrize("entry, match", [
    ({"mesh": "s.ply", "mass": -1.0, "friction": 0.4}, "mass must be > 0"),
    ({"mesh": "s.ply", "mass": 0.1, "friction": -0.1}, "friction must be >= 0"),
    ({"mesh": "s.ply", "mass": 0.1, "friction": 0.4, "colour": "red"}, "unknown fields"),
    ({"mesh": "s.ply", "mass": 0.1}, "needs a 'friction' field"),
    ({"mesh": "s.ply", "mass": 0.1, "friction": 0.4, "symmetry": {"axis": [0, 0, 0], "order": 2}}, "symmetry.axis"),
    ({"mesh": "s.ply", "mass": 0.1, "friction": 0.4, "symmetry": "round"}, "symmetry must be 'none'"),
    ({"mesh": "s.ply", "mass": 0.1, "friction": 0.4, "scale": 0}, "scale must be a number > 0"),
])
def test_bad_properties_name_the_field(tmp_path, entry, match):
    path = _write_library(tmp_path, {"s": entry}, {"s.ply": trimesh.creation.icosphere(2, 0.03)})
    with pytest.raises(InvalidInput, match=match):
        ObjectLibrary(path).load("s")


def test_adding_an_object_is_a_mesh_and_one_entry_with_scale(tmp_path):
    # a mesh in millimetres with scale 0.001 loads in metres
    mesh_mm = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    path = _write_library(tmp_path, {"ball": {"mesh": "ball.stl", "mass": 0.05, "friction": 0.5, "scale": 0.001,
                                              "symmetry": {"axis": [0, 0, 1], "order": 0}}}, {"ball.stl": mesh_mm})
    ball = ObjectLibrary(path).load("ball")
    assert ball.extents == pytest.approx([0.06, 0.06, 0.06], rel=1e-3)
    assert ball.characteristic_length == pytest.approx(0.03, rel=1e-3)
    big = ball.scaled(1000.0)
    assert big.characteristic_length == pytest.approx(1000 * ball.characteristic_length)
    assert big.mesh.is_watertight


def test_ray_hits_match_analytic_box_and_sphere():
    box = trimesh.creation.box((0.2, 0.1, 0.06))
    rng = np.random.default_rng(0)
    yz = rng.uniform([-0.04, -0.025], [0.04, 0.025], size=(50, 2))
    O = np.column_stack([np.full(50, 1.0), yz])
    h = ray_hits(box, O, np.tile([-1.0, 0, 0], (50, 1)))
    assert h.hit.all()
    np.testing.assert_allclose(h.points[:, 0], 0.1, atol=1e-12)
    np.testing.assert_allclose(h.distance, 0.9, atol=1e-12)
    np.testing.assert_allclose(h.normals, np.tile([1.0, 0, 0], (50, 1)), atol=1e-12)
    miss = ray_hits(box, [[1.0, 0.2, 0.0]], [[-1.0, 0, 0]])
    assert not miss.hit[0] and miss.faces[0] == -1 and np.isnan(miss.points).all()
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    d = rng.normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hs = ray_hits(sphere, np.zeros((40, 3)), d)  # from the centre outward: one hit each
    assert hs.hit.all()
    np.testing.assert_allclose(np.linalg.norm(hs.points, axis=1), 0.5, atol=2e-3)  # tessellation error


def test_make_objects_regenerates_the_shipped_meshes(tmp_path, library):
    spec = importlib.util.spec_from_file_location("make_objects", Path(__file__).parents[1] / "data" / "make_objects.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["--out", str(tmp_path)])
    for name in BUILT_IN:
        fresh = ObjectLibrary(_write_library(tmp_path, {name: {"mesh": f"{name}.ply", "mass": 1.0, "friction": 0.4}}, {})).load(name)
        shipped = library.load(name)
        assert fresh.mesh_hash.split()[0] != "" and len(fresh.mesh.faces) == len(shipped.mesh.faces)
        np.testing.assert_allclose(fresh.mesh.vertices, shipped.mesh.vertices, atol=1e-7)

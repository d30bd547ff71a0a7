"""Scenes: the built-in scenes load and make sense; the loader rejects bad files clearly."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput
from cocoa_db.scene import load_scene, object_mesh, parse_scene, scene_names


@pytest.fixture(scope="module")
def scenes():
    return {n: load_scene(n) for n in ("shelf", "table_mugs", "apartment")}


def _fcl_objects(obstacles):
    """python-fcl objects for obstacles: a second collision library for the cross-check."""
    import fcl

    out = []
    for o in obstacles:
        if o.kind == "box":
            g = fcl.Box(*o.size)
        elif o.kind == "cylinder":
            g = fcl.Cylinder(o.size[0], o.size[1])
        elif o.kind == "sphere":
            g = fcl.Sphere(o.size[0])
        else:
            g = fcl.BVHModel()
            g.beginModel(len(o.mesh.vertices), len(o.mesh.faces))
            g.addSubModel(np.asarray(o.mesh.vertices, dtype=float), np.asarray(o.mesh.faces, dtype=np.int32))
            g.endModel()
        T = o.T_world_obstacle
        out.append((o.name, fcl.CollisionObject(g, fcl.Transform(T[:3, :3], T[:3, 3]))))
    return out


def test_builtin_scenes_listed(scenes):
    assert {"shelf", "table_mugs", "apartment"} <= set(scene_names())


def test_shelf_scene(scenes):
    s = scenes["shelf"]
    boards = sorted(v.z for k, v in s.surfaces.items() if k.startswith("shelf/board"))
    assert boards == pytest.approx([0.9, 1.5, 2.0])
    can = s.object("can")
    assert can.kind == "can"
    assert can.T_world_object[2, 3] == pytest.approx(1.5, abs=1e-9)
    # the shelf's open front faces the robot at the origin
    assert s.T_world_base()[:3, 3] == pytest.approx([0, 0, 0])
    front = min(s.obstacle(n).T_world_obstacle[0, 3] - s.obstacle(n).size[0] / 2 for n in s.obstacle_names if n.startswith("shelf/board"))
    assert 0.5 < front < 0.7


def test_table_mugs_scene(scenes):
    s = scenes["table_mugs"]
    mugs = [o for o in s.objects if o.kind == "mug"]
    assert len(mugs) == 5
    assert set(s.targets) == {o.name for o in mugs}
    table = s.surface("table")
    for o in mugs:
        assert table.contains(o.T_world_object[:2, 3], margin=0.04)
        assert table.contains(s.targets[o.name][:2, 3], margin=0.04)
    # some mugs lie right of the robot's centre line (the right arm's side), some left
    ys = np.array([o.T_world_object[1, 3] for o in mugs])
    assert (ys < -0.2).any() and (ys > 0.2).any()


def test_apartment_scene(scenes):
    s = scenes["apartment"]
    knife = s.object("knife")
    assert knife.T_world_object[2, 3] == pytest.approx(1.2, abs=1e-9)
    assert s.surface("knife_shelf/board_3").contains(knife.T_world_object[:2, 3])
    assert s.surface("dining_table").contains(s.targets["knife"][:2, 3])
    assert {"start", "at_shelf", "at_table", "closet"} <= set(s.poses)
    assert s.bounds.tolist() == [[0.0, 8.0], [0.0, 6.0]]


@pytest.mark.parametrize("name", ["shelf", "table_mugs", "apartment"])
def test_objects_rest_on_surfaces_without_penetration(scenes, name):
    """Each object's lowest point is on a surface; 1 mm higher it touches no furniture, 5 mm
    lower it does (checked with python-fcl, not coal)."""
    import fcl

    s = scenes[name]
    furniture = _fcl_objects(s.obstacles)

    def hits(obstacle, dz):
        o2 = type(obstacle)(obstacle.name, obstacle.kind, obstacle.size,
                            obstacle.T_world_obstacle + np.pad([[0.0], [0.0], [dz]], ((0, 1), (3, 0))), obstacle.mesh)
        (_, obj), = _fcl_objects([o2])
        return [fname for fname, f in furniture if fcl.collide(obj, f, fcl.CollisionRequest(), fcl.CollisionResult())]

    for o in s.objects:
        v = np.asarray(object_mesh(o.kind).vertices) @ o.T_world_object[:3, :3].T + o.T_world_object[:3, 3]
        zs = [sf.z for sf in s.surfaces.values() if sf.contains(o.T_world_object[:2, 3])]
        assert any(abs(v[:, 2].min() - z) < 1e-9 for z in zs), (o.name, v[:, 2].min(), zs)
        ob = s.object_obstacle(o.name)
        assert hits(ob, 0.001) == [], o.name
        assert hits(ob, -0.005) != [], o.name


@pytest.mark.parametrize("name", ["shelf", "table_mugs", "apartment"])
def test_named_poses_and_obstacles(scenes, name):
    s = scenes[name]
    for pname, (x, y, _) in s.poses.items():
        assert s.bounds[0, 0] <= x <= s.bounds[0, 1] and s.bounds[1, 0] <= y <= s.bounds[1, 1]
    names = s.obstacle_names + s.object_names
    assert len(set(names)) == len(names)
    obs = s.collision_obstacles()
    assert len(obs) == len(s.obstacles) + len(s.objects)
    assert len(s.collision_obstacles(exclude=[s.objects[0].name])) == len(obs) - 1
    assert len(s.collision_obstacles(include_objects=False)) == len(s.obstacles)


def test_scene_edits(scenes):
    s = scenes["table_mugs"]
    T = s.resting_pose("table", "mug", (0.7, 0.0), yaw=1.0)
    assert T[2, 3] == pytest.approx(0.75)
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [math.cos(1.0), math.sin(1.0), 0])
    moved = s.with_object_pose("mug_1", T)
    assert np.allclose(moved.object("mug_1").T_world_object, T)
    assert np.allclose(s.object("mug_1").T_world_object[:2, 3], [0.85, 0.45])  # the original is unchanged
    fewer = s.without_object("mug_2")
    assert "mug_2" not in fewer.object_names and len(fewer.objects) == 4
    more = s.with_object("cup", "can", T)
    assert more.object("cup").kind == "can"
    with pytest.raises(InvalidInput, match="not on surface"):
        s.resting_pose("table", "mug", (3.0, 0.0))
    with pytest.raises(InvalidInput, match="ambiguous"):
        s.object("mug")
    assert scenes["shelf"].object("can").name == "can"


def test_collision_obstacles_exclude_unknown(scenes):
    with pytest.raises(InvalidInput, match="exclude"):
        scenes["shelf"].collision_obstacles(exclude=["nothing"])


def test_T_world_base_named_pose(scenes):
    s = scenes["apartment"]
    T = s.T_world_base("at_shelf")
    assert T[:3, 3] == pytest.approx([6.0, 0.95, 0.0])
    assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(-math.pi / 2)
    with pytest.raises(InvalidInput, match="named poses"):
        s.T_world_base("kitchen_sink")


# ----- validation --------------------------------------------------------------------------------
GOOD = {
    "name": "t",
    "bounds": {"x": [-1.0, 1.0], "y": [-1.0, 1.0]},
    "furniture": [{"name": "table", "type": "table", "size": [0.8, 0.8, 0.75], "xy": [0.5, 0.0]}],
    "obstacles": [{"name": "post", "cylinder": [0.05, 1.0], "xy": [-0.8, 0.8]}],
    "objects": [{"name": "m", "object": "mug", "surface": "table", "xy": [0.5, 0.0]}],
    "poses": {"start": [0.0, 0.0, 0.0]},
}


def _bad(**edits):
    doc = copy.deepcopy(GOOD)
    for path, value in edits.items():
        keys = path.split("__")
        d = doc
        for k in keys[:-1]:
            d = d[int(k)] if isinstance(d, list) else d[k]
        last = keys[-1]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    return doc


def test_parse_good():
    s = parse_scene(copy.deepcopy(GOOD))
    assert s.obstacle("post").T_world_obstacle[2, 3] == pytest.approx(0.5)  # standing on the floor
    assert s.obstacle("table/top").T_world_obstacle[2, 3] == pytest.approx(0.75 - 0.015)
    assert s.object("m").T_world_object[2, 3] == pytest.approx(0.75)


@pytest.mark.parametrize("edits, match", [
    ({"bounds": KeyError}, "bounds"),
    ({"bounds": {"x": [1.0, -1.0], "y": [-1.0, 1.0]}}, "min must be below max"),
    ({"colour": "red"}, r"unknown keys \['colour'\]"),
    ({"obstacles__0__cylinder": [-0.05, 1.0]}, "numbers > 0"),
    ({"obstacles__0__name": ""}, "non-empty string 'name'"),
    ({"obstacles__0__box": [1, 1, 1]}, "exactly one shape key"),
    ({"obstacles__0__xy": [0.0]}, "xy must be a list of 2 numbers"),
    ({"obstacles__0__name": "table/top"}, "unique"),
    ({"furniture__0__type": "sofa"}, "type must be one of"),
    ({"objects__0__object": "teapot"}, "teapot"),
    ({"objects__0__surface": "floor"}, "surface must name a surface"),
    ({"objects__0__xy": [5.0, 0.0]}, "is not on surface"),
    ({"objects__0__on": True}, "unknown keys"),  # YAML 1.1 reads `on:` as True
    ({"poses__start": [3.0, 0.0, 0.0]}, "outside the bounds"),
    ({"poses__start": [0.0, "x", 0.0]}, "finite numbers"),
])
def test_parse_errors(edits, match):
    with pytest.raises(InvalidInput, match=match):
        parse_scene(_bad(**edits), source="bad.yaml")


def test_error_names_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("name: broken\nbounds: {x: [0, 1], y: [0, 1]}\nobstacles:\n  - {name: a, box: [1, 1]}\n")
    with pytest.raises(InvalidInput, match=r"broken\.yaml.*obstacle 'a'.*box must be a list of 3 numbers"):
        load_scene(p)
    with pytest.raises(InvalidInput, match="built-in scenes"):
        load_scene("no_such_scene")
    (tmp_path / "nl.yaml").write_text("name: [unclosed\n")
    with pytest.raises(InvalidInput, match="not valid YAML"):
        load_scene(tmp_path / "nl.yaml")

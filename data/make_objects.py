"""Generate the built-in object meshes of ``data/objects/`` with trimesh.

Run ``python data/make_objects.py`` (or ``python -m cocoa_db.data.make_objects``) to rewrite
the mesh files; their properties (mass, friction, symmetry) live in ``objects/objects.yaml``,
which this script does not touch. Every mesh is watertight, small (a few thousand faces at
most), in metres, in the object frame: z up, origin at the centre of the face the object
rests on (so ``T_world_object`` puts it on a table top).

Sizes are chosen to fit the CoCoA gripper: finger pivots 0.08 m apart, fingers 0.125 m long,
0.016 m thick and 0.03 m wide, opening to the SRDF's ``open`` state (0.3 rad: 0.049 m between the
finger faces at the pivots, 0.12 m at the tips).

Shapes made of parts (the mug's handle, the knife's blade) are closed shells that overlap:
the handle's ends are sunk into the mug wall, the blade's root into the knife handle. Each
shell is closed and consistently wound, so the mesh is watertight and the first surface a
ray or a finger meets is the true outside surface.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

OBJECTS_DIR = Path(__file__).resolve().parent / "objects"


def revolve(profile_rz, sections: int = 48) -> trimesh.Trimesh:
    """A solid of revolution about z from a closed profile ``(P, 2)`` of (r, z) points,
    counter-clockwise in the (r, z) half plane, starting and ending on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, dtype=float), sections=sections)
    mesh.merge_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def sweep_circle(path, radius: float, segments: int = 12) -> trimesh.Trimesh:
    """A closed tube of circular section ``radius`` along a polyline ``path (K, 3)``, with flat caps."""
    path = np.asarray(path, dtype=float)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    # parallel-transported frame along the path
    ref = np.array([0.0, 1.0, 0.0]) if abs(tangents[0, 1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(tangents[0], ref)
    u /= np.linalg.norm(u)
    rings = []
    # facets (not vertices) face the start frame's axes: flat faces on top and on the sides
    angles = (np.arange(segments) + 0.5) * 2 * np.pi / segments
    for k in range(len(path)):
        t = tangents[k]
        u = u - t * (u @ t)
        u /= np.linalg.norm(u)
        v = np.cross(t, u)
        rings.append(path[k] + radius * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v))
    verts = np.vstack(rings + [path[:1], path[-1:]])
    K, M = len(path), segments
    faces = []
    for k in range(K - 1):
        for j in range(M):
            a, b = k * M + j, k * M + (j + 1) % M
            c, d = a + M, b + M
            faces += [[a, b, d], [a, d, c]]
    start, end = K * M, K * M + 1
    for j in range(M):
        faces.append([start, (j + 1) % M, j])
        faces.append([end, (K - 1) * M + j, (K - 1) * M + (j + 1) % M])
    mesh = trimesh.Trimesh(verts, np.array(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def make_mug() -> trimesh.Trimesh:
    """A mug: outer radius 0.04 m, height 0.095 m, wall 6 mm, bottom 8 mm; a D-shaped handle
    (tube radius 6 mm) on +x: horizontal top and bottom bars at z = 0.083 and 0.027 m joined by
    a vertical bar at x = 0.072 m (outer edge 0.078 m), leaving a 0.026 x 0.044 m opening.

    The handle's top is 6 mm below the rim: CoCoA's fingers (closing vertically, in front of the
    palm) then meet the handle before the rim and can pinch the whole handle top to bottom."""
    r_out, r_in, h, bottom = 0.040, 0.034, 0.095, 0.008
    body = revolve([[0, 0], [r_out, 0], [r_out, h], [r_in, h], [r_in, bottom], [0, bottom]], sections=48)
    # handle centre line: stubs sunk into the wall (to mid-wall, x = 0.036), bars joined by
    # quarter circles of radius 0.012 m
    z_top, z_low, x_out, rc = 0.083, 0.027, 0.072, 0.012
    a = np.linspace(0, np.pi / 2, 5)
    top = [[x, 0, z_top] for x in np.linspace(0.036, x_out - rc, 5)]
    bend1 = [[x_out - rc + rc * np.sin(t), 0, z_top - rc + rc * np.cos(t)] for t in a[1:]]
    side = [[x_out, 0, z] for z in np.linspace(z_top - rc, z_low + rc, 5)[1:]]
    bend2 = [[x_out - rc + rc * np.cos(t), 0, z_low + rc - rc * np.sin(t)] for t in a[1:]]
    low = [[x, 0, z_low] for x in np.linspace(x_out - rc, 0.036, 5)[1:]]
    handle = sweep_circle(np.array(top + bend1 + side + bend2 + low), radius=0.006, segments=24)
    return trimesh.util.concatenate([body, handle])


def make_knife() -> trimesh.Trimesh:
    """A table knife with a built-up handle (the thick grip of assistive cutlery), lying flat:
    handle 0.10 m long, 0.044 m across (round, domed butt); blade 0.13 m long, 0.022 m wide,
    2 mm thick, tapering to the tip, at the handle's mid-height; x along the knife, blade on +x.

    The handle is that thick because CoCoA's fingers turn about their outer faces: the gap
    between the finger faces next to the palm never drops below 0.049 m, so a narrower handle
    could only be pinched by the fingertips with the palm ~0.09 m away, beyond the standard
    standoffs (0 and 0.025 m)."""
    r = 0.022
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)]) * r
    pts = [np.column_stack([np.full(len(ring), x), ring]) for x in (-0.01, -0.10)]
    # domed butt: shrinking rings behind x = -0.10
    for t in (0.3, 0.6, 0.85):
        pts.append(np.column_stack([np.full(len(ring), -0.10 - 0.012 * np.sin(t * np.pi / 2)), ring * np.cos(t * np.pi / 2)]))
    handle = trimesh.convex.convex_hull(np.vstack(pts))
    # blade: a convex outline in x-y extruded 2 mm in z, its root sunk 0.015 m into the handle
    outline = np.array([[-0.025, -0.009], [0.0, -0.011], [0.09, -0.011], [0.12, -0.006], [0.13, 0.0],
                        [0.10, 0.011], [0.0, 0.011], [-0.025, 0.009]])
    blade = trimesh.convex.convex_hull(np.vstack([np.column_stack([outline, np.full(len(outline), z)]) for z in (-0.001, 0.001)]))
    mesh = trimesh.util.concatenate([handle, blade])
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, 0, r])  # centre the length on the origin, rest on z = 0
    return mesh


def make_can() -> trimesh.Trimesh:
    """A drink can: radius 0.033 m, height 0.12 m."""
    mesh = trimesh.creation.cylinder(radius=0.033, height=0.12, sections=48)
    mesh.apply_translation([0, 0, 0.06])
    return mesh


def make_box() -> trimesh.Trimesh:
    """A tea box: 0.06 x 0.04 x 0.10 m."""
    mesh = trimesh.creation.box(extents=(0.06, 0.04, 0.10))
    mesh.apply_translation([0, 0, 0.05])
    return mesh


def make_bowl() -> trimesh.Trimesh:
    """A small bowl: rim radius 0.055 m, foot radius 0.03 m, height 0.05 m, wall 5 mm."""
    outer = [[0.0, 0.0], [0.030, 0.0], [0.030, 0.004]]
    # outer wall: a quarter-ellipse from the foot up to the rim
    t = np.linspace(0, np.pi / 2, 9)[1:]
    outer += [[0.030 + 0.025 * np.sin(s), 0.004 + 0.046 * (1 - np.cos(s))] for s in t]
    inner = [[0.050, 0.050]]
    t = np.linspace(np.pi / 2, 0, 9)[1:]
    inner += [[0.0 + 0.050 * np.sin(s), 0.009 + 0.041 * (1 - np.cos(s))] for s in t]
    profile = outer + inner
    profile[-1] = [0.0, 0.009]
    return revolve(profile, sections=48)


BUILDERS = {"mug": make_mug, "knife": make_knife, "can": make_can, "box": make_box, "bowl": make_bowl}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OBJECTS_DIR, help="folder for the mesh files")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, build in BUILDERS.items():
        mesh = build()
        if not mesh.is_watertight or not mesh.is_winding_consistent:
            raise SystemExit(f"{name}: generated mesh is not watertight")
        path = args.out / f"{name}.ply"
        mesh.export(path)
        lo, hi = mesh.bounds
        print(f"{name:6s} {len(mesh.faces):5d} faces  extents {np.round(hi - lo, 4).tolist()} m  -> {path}")


if __name__ == "__main__":
    main()

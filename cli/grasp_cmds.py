"""``cocoa-db build grasp`` and ``cocoa-db plot grasps``: the grasp database (thesis Section 4.3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from cocoa_db.cli.options import (
    FigureFile, OutputDir, executor_args, executor_options, json_option, load_robot_options, number_list, robot_options,
)
from cocoa_db.cli.options import SEED, count, number, positive
from cocoa_db.validate import check_int


@click.command("grasp")
@click.option("--object", "object_spec", default=None,
              help="Object name from the library, several separated by commas, or 'all' (or give --mesh).")
@click.option("--mesh", type=click.Path(dir_okay=False), default=None,
              help="A user mesh file (STL, OBJ, PLY, ...; metres) to grasp, instead of --object: its kind is the file's "
                   "stem or --name, its mass --mass and its friction --friction (defaults 0.1 kg, 0.5).")
@click.option("--name", "mesh_name", default=None, help="The kind name of the --mesh object (default: the file's stem).")
@click.option("--mass", type=positive(1e4), default=None, help="The --mesh object's mass, kg (default 0.1).")
@click.option("--out", "out_dir", required=True, type=OutputDir(),
              help="Directory for the stores grasp.<gripper>.<object>.h5 (created if missing).")
@click.option("--library", type=click.Path(), default=None, help="Object library YAML (default: the built-in one).")
@click.option("--gripper", default="left_gripper", show_default=True, help="SRDF end effector (or its arm).")
@robot_options
@click.option("--grid-spacing", default=0.02, show_default=True, type=number(0.001, 1.0), help="Approach-ray grid spacing, m.")
@click.option("--box-padding", default=0.01, show_default=True, type=number(0.0, 1.0), help="Bounding box growth, m.")
@click.option("--rolls-deg", default="0,90,180,270", show_default=True, help="Rolls about the approach, degrees.")
@click.option("--standoffs", default="0,0.025", show_default=True, help="Standoffs, m.")
@click.option("--preshapes-deg", default="", help="Finger opening(s) to start from, degrees (default: the SRDF 'open' state).")
@click.option("--friction", type=positive(10.0), default=None, help="Friction coefficient (default: the object's).")
@click.option("--contact-model", type=click.Choice(["hard", "soft"]), default="hard", show_default=True)
@click.option("--robust-samples", default=10, show_default=True, type=count(0, 10**5),
              help="Perturbed re-simulations per force-closure grasp (0: no robustness).")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Base random seed (each approach ray gets its own seed from it).")
@executor_options
@json_option("Print the build summaries as JSON.")
def build_grasp(object_spec, mesh, mesh_name, mass, out_dir, library, gripper, urdf, srdf, grid_spacing, box_padding,
                rolls_deg, standoffs, preshapes_deg, friction, contact_model, robust_samples, seed, executor, workers,
                scheduler, resume, quiet, as_json):
    """Compute force-closure grasps of library objects and store them best first.

    OpenRAVE's sampling (approach rays from a grid on the grown bounding box, along the
    negative surface normal, 4 rolls, 2 standoffs), the fingers closed until they touch,
    force closure and epsilon with torque scaling, robustness under pose and friction noise.
    """
    from cocoa_db.generators import grasp

    objs, library, friction = _objects(object_spec, mesh, mesh_name, mass, friction, library)
    cfg = grasp.GraspConfig(gripper=gripper, grid_spacing=grid_spacing, box_padding=box_padding,
                            rolls=number_list("--rolls-deg", rolls_deg, math.pi / 180),
                            standoffs=number_list("--standoffs", standoffs),
                            preshapes=number_list("--preshapes-deg", preshapes_deg, math.pi / 180), friction=friction,
                            contact_model=contact_model, robust_samples=robust_samples, seed=seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot_options(urdf, srdf)
    run = executor_args(executor, workers, scheduler, resume, quiet)
    extra = "".join(f" --{k} {v}" for k, v in (("library", library), ("urdf", urdf), ("srdf", srdf)) if v and not mesh)
    results = []
    for obj in objs:
        name = obj.name
        cmd = _mesh_command(mesh, obj, out_dir, robot) if mesh else \
            f"cocoa-db build grasp --object {name} --out {out_dir}{extra}"
        res = grasp.build(cfg, out, obj=obj, robot=robot, rebuild_command=cmd,
                          library=None if library is None else str(Path(library).resolve()), **run)
        results.append(res)
        n = res.counts
        if not as_json:
            click.echo(f"{name}: {n['force_closure']} force-closure grasps of {n['tested']} tested "
                       f"({n['rays']} approach rays) in {res.seconds:.1f} s, {res.rate('tested'):.0f} grasps/s "
                       f"-> {res.path}")
        if n["force_closure"] == 0:
            click.echo(f"warning: no force-closure grasp found for {name!r} ({n['tested']} grasps tested, "
                       f"{n['rays']} approach rays): the object may not fit the gripper's opening; "
                       f"the store holds 0 grasps", err=True)
    if as_json:
        click.echo(json.dumps([{"object": r.details["object"], "path": str(r.path), "rays": r.counts["rays"],
                                "tested": r.counts["tested"], "valid": r.counts["valid"],
                                "force_closure": r.counts["force_closure"], "seconds": round(r.seconds, 3),
                                "tested_per_second": round(r.rate("tested"), 2), "workers": r.workers}
                               for r in results], indent=2))


def _objects(object_spec, mesh, mesh_name, mass, friction, library):
    """``(objects, library path, config friction)`` for ``--object [--library]`` or ``--mesh``
    (one object: the mesh with its name, mass and friction; its library path is the mesh file)."""
    from cocoa_db.errors import InvalidInput
    from cocoa_db.objects import ObjectLibrary, mesh_object

    if (object_spec is None) == (mesh is None):
        raise InvalidInput("give the object as --object NAME[,NAME...] (from the library) or --mesh FILE (one of them)")
    if mesh is None:
        for opt, v in (("--name", mesh_name), ("--mass", mass)):
            if v is not None:
                raise InvalidInput(f"{opt} belongs to --mesh FILE (a library object's come from its library), got {opt} {v}")
        lib = ObjectLibrary(library)
        return [lib.load(n) for n in lib.resolve(object_spec)], library, friction
    if library is not None:
        raise InvalidInput(f"give --mesh FILE or --library FILE, not both (got --library {library})")
    obj = mesh_object(mesh, name=mesh_name, mass=mass, friction=friction)
    return [obj], str(Path(mesh).resolve()), None     # the object's own friction is the one given


def _mesh_command(mesh, obj, out_dir, robot) -> str:
    """The shell-quoted command that builds the store of a ``--mesh`` object again (with the robot's options)."""
    import shlex

    cmd = shlex.join(["cocoa-db", "build", "grasp", "--mesh", str(Path(mesh).resolve()), "--name", obj.name,
                      "--mass", f"{obj.mass:g}", "--friction", f"{obj.friction:g}", "--out", str(out_dir)])
    extra = robot.cli_args() if robot is not None else ""
    return f"{cmd} {extra}" if extra else cmd


# ----------------------------------------------------------------------------------------
# plot
def _distinct(gs, count: int, min_angle_deg: float = 25.0, min_dist: float = 0.02) -> list:
    """Indices of up to ``count`` grasps, best first, skipping near-duplicates of one already chosen."""
    import numpy as np

    chosen = []
    cos_a = math.cos(math.radians(min_angle_deg))
    for i in range(len(gs)):
        d, p = gs.approach_direction[i], gs.approach_point[i]
        if all(float(d @ gs.approach_direction[j]) < cos_a or np.linalg.norm(p - gs.approach_point[j]) > min_dist
               for j in chosen):
            chosen.append(i)
        if len(chosen) == count:
            break
    return chosen


def _box_faces(half, T):
    import numpy as np

    s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    c = (s * half) @ T[:3, :3].T + T[:3, 3]
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [c[list(q)] for q in quads]


def _draw_grasp(ax, gs, i: int, gripper, colours: dict):
    """Draw grasp ``i`` of ``gs``: the gripper's boxes (one colour per link, kept in ``colours``),
    its contacts and their normals; returns the box corners ``(N, 3)`` (for the panel's limits)."""
    import matplotlib
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    corners = []
    T = gs.Ts_object_gripper[i]
    for s, Ts_shape in zip(gripper.shapes, T @ gripper.shape_poses(gs.finger_values[i])):
        col = colours.setdefault(s.link, ("tab:blue", "tab:orange", "tab:green", "tab:purple")[len(colours) % 4])
        faces = _box_faces(s.half_extents, Ts_shape)
        corners.append(np.vstack(faces))
        ax.add_collection3d(Poly3DCollection(faces, facecolor=matplotlib.colors.to_rgba(col, 0.45),
                                             edgecolor=matplotlib.colors.to_rgba(col, 0.9), linewidths=0.6))
    finite = np.all(np.isfinite(gs.contacts[i]), axis=1)
    c, n = gs.contacts[i][finite], gs.contact_normals[i][finite]
    if len(c):
        ax.scatter(*c.T, color="red", s=10, depthshade=False)
        for p, d in zip(c, n):
            ax.plot(*np.c_[p - 0.02 * d, p], color="red", lw=0.8)
    ax.set_title(f"#{i + 1}: eps {gs.epsilon[i]:.3f}, robust {gs.robustness[i]:.2f}\n"
                 f"roll {math.degrees(gs.roll[i]):.0f} deg, standoff {gs.standoff[i] * 1000:.0f} mm", fontsize=8)
    return np.vstack(corners)


def render_grasps(gs, path, count: int = 6, title: str | None = None) -> Path:
    """Draw the object with its ``count`` best distinct grasps, one panel each (like Fig. 4.5),
    plus a panel of every stored grasp's approach (coloured by epsilon). Returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    V, Fc = gs.object_vertices, gs.object_faces
    picks = _distinct(gs, count) if len(gs) else []
    n_panels = 1 + max(1, len(picks))
    cols = min(4, n_panels)
    rows = int(math.ceil(n_panels / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.2 * rows))
    name = gs.object.get("name", "object")
    fig.suptitle(title or f"{name}: {len(gs)} force-closure grasps ({gs.gripper.get('name', 'gripper')}), best first",
                 fontsize=12)
    lo, hi = V.min(0), V.max(0)

    def setup(ax, extra=None):
        pts = V if extra is None else np.vstack([V, extra])
        a, b = pts.min(0), pts.max(0)
        c, r = (a + b) / 2, max(float(np.max(b - a)) / 2, 1e-3)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.view_init(elev=25, azim=-60)

    def draw_object(ax, alpha=0.35):
        ax.add_collection3d(Poly3DCollection(V[Fc], facecolor=(0.75, 0.75, 0.8, alpha), edgecolor=(0.4, 0.4, 0.5, 0.15),
                                             linewidths=0.2))

    # panel 1: every grasp's approach point and direction
    ax = fig.add_subplot(rows, cols, 1, projection="3d")
    draw_object(ax, 0.25)
    if len(gs):
        eps = gs.epsilon
        sc = ax.scatter(*gs.approach_point.T, c=eps, cmap="viridis", s=8, depthshade=False)
        L = 0.3 * float(np.max(hi - lo))
        tails = gs.approach_point - L * gs.approach_direction
        for p, t in zip(gs.approach_point[:400], tails[:400]):
            ax.plot(*np.c_[t, p], color="tab:red", lw=0.4, alpha=0.4)
        fig.colorbar(sc, ax=ax, shrink=0.6, label="epsilon")
    else:
        ax.text2D(0.1, 0.5, "no force-closure grasp", transform=ax.transAxes, color="tab:red")
    ax.set_title("approach directions", fontsize=9)
    setup(ax)
    if picks:
        gripper = gs.gripper_model()
        colours = {}
        for k, i in enumerate(picks):
            ax = fig.add_subplot(rows, cols, k + 2, projection="3d")
            draw_object(ax)
            setup(ax, _draw_grasp(ax, gs, i, gripper, colours))
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@click.command("grasps")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", "output", required=True, type=FigureFile(), help="PNG to write.")
@click.option("--count", default=7, show_default=True, type=count(1, 1000), help="Best distinct grasps to draw.")
def plot_grasps(file, output, count):
    """Draw the object of a grasp store with its best grasps (like the thesis' Fig. 4.5)."""
    from cocoa_db import stores

    check_int("--count", count, low=1)
    gs = stores.grasp.open(file)
    out = render_grasps(gs, output, count=count)
    click.echo(f"{gs.object.get('name', file)}: {len(gs)} grasps, drew the best {min(count, len(gs))} distinct -> {out}")

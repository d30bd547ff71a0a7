"""``cocoa-db build reachability|inverse-reachability|all`` and ``cocoa-db plot reachability``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cocoa_db.cli.grasp_cmds import build_grasp
from cocoa_db.cli.ik_cmds import build_ik
from cocoa_db.cli.options import (COORDINATE, FigureFile, OutputDir, count, executor_args, executor_options, json_option,
                                  load_robot_options, number, robot_options)
from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_choice

BUILD_JSON_HELP = "Print the build summary as JSON."


def _run_reachability(manipulator, out_dir, xyz_delta, rotation_level, free_inc, ik_kind, poses_per_chunk,
                      urdf, srdf, run: dict, self_collision=True):
    from cocoa_db.generators import reachability as gen

    cfg = gen.ReachabilityConfig(manipulator=manipulator, xyz_delta=xyz_delta, rotation_level=rotation_level,
                                 free_inc=free_inc, ik_kind=ik_kind, poses_per_chunk=poses_per_chunk,
                                 self_collision=self_collision)
    robot = load_robot_options(urdf, srdf)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = gen.path(out, manipulator)
    # Ctrl-C / SIGTERM: the store attaches its .partial to the stop exception, and cli/main.py's
    # one handler prints how to resume
    return gen.build(cfg, path, robot=robot, urdf=urdf, srdf=srdf, **run)


@click.command("reachability")
@click.option("--manipulator", default="left_arm", show_default=True, help="Arm (SRDF group).")
@click.option("--out", "out_dir", required=True, type=OutputDir(),
              help="Directory for reachability.<manip>.h5 (created if missing).")
@click.option("--xyz-delta", default=0.04, show_default=True, type=number(0.005, 0.5), help="Voxel size, m.")
@click.option("--rotation-level", default=0, show_default=True, type=count(0, 3), help="Hopf grid level: 72 * 8**L rotations.")
@click.option("--free-inc", default=0.1, show_default=True, type=number(0.001, 1.0), help="IK free-joint step, rad.")
@click.option("--ik-kind", type=click.Choice(["auto", "analytic", "numeric"]), default="auto", show_default=True)
@click.option("--poses-per-chunk", default=20000, show_default=True, type=count(100, 10**7), help="Poses per work chunk.")
@click.option("--self-collision/--no-self-collision", default=True, show_default=True,
              help="Count only IK solutions free of the arm's own collisions (tabulated pairs of one or two joints).")
@robot_options
@executor_options
@json_option(BUILD_JSON_HELP)
def build_reachability(manipulator, out_dir, xyz_delta, rotation_level, free_inc, ik_kind, poses_per_chunk,
                       self_collision, urdf, srdf, executor, workers, scheduler, resume, quiet, as_json):
    """Kinematic reachability: IK solution counts over a voxel grid x a uniform rotation grid."""
    rep = _run_reachability(manipulator, out_dir, xyz_delta, rotation_level, free_inc, ik_kind, poses_per_chunk,
                            urdf, srdf, executor_args(executor, workers, scheduler, resume, quiet), self_collision)
    n = rep.counts
    summary = {"path": str(rep.path), "seconds": round(rep.seconds, 3), "poses_in_sphere": n["poses_total"],
               "poses_ik": n["poses_ik"], "poses_reachable": n["poses_reachable"],
               "poses_per_second": round(rep.rate("poses_total"), 1), "executor": rep.executor,
               "workers": rep.workers, "resumed_chunks": rep.job.skipped}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"{rep.path}: {n['poses_reachable']:,} reachable of {n['poses_total']:,} in-sphere poses "
                   f"({n['poses_ik']:,} given to IK) in {rep.seconds:.1f} s ({rep.rate('poses_total'):,.0f} poses/s, "
                   f"{rep.executor} x {rep.workers})")


def _run_inverse(manipulator, out_dir, reachability, height_step, tilt_step, urdf, srdf, run: dict):
    from cocoa_db.generators import inverse_reachability as gen
    from cocoa_db.generators import reachability as reach_gen

    robot = load_robot_options(urdf, srdf)
    cfg = gen.InverseReachabilityConfig(manipulator=manipulator, height_step=height_step, tilt_step=tilt_step,
                                        torso_joint=robot.torso_joint)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src = Path(reachability) if reachability else reach_gen.path(out, manipulator)
    path = gen.path(out, manipulator)
    return gen.build(cfg, path, reachability=src, robot=robot, **run)


@click.command("inverse-reachability")
@click.option("--manipulator", default="left_arm", show_default=True, help="Arm (SRDF group).")
@click.option("--out", "out_dir", required=True, type=OutputDir(),
              help="Directory for inverse_reachability.<manip>.h5.")
@click.option("--reachability", type=click.Path(dir_okay=False), default=None,
              help="Reachability store (default: OUT/reachability.<manip>.h5).")
@click.option("--height-step", default=0.05, show_default=True, type=number(0.005, 1.0), help="Class height bin, m.")
@click.option("--tilt-step", default=0.15, show_default=True, type=number(0.01, 1.0), help="Class tilt bin, rad.")
@robot_options
@executor_options
@json_option(BUILD_JSON_HELP)
def build_inverse_reachability(manipulator, out_dir, reachability, height_step, tilt_step, urdf, srdf, executor,
                               workers, scheduler, resume, quiet, as_json):
    """Inverse reachability: base poses (x, y, yaw, torso) per class of tool height and tilt."""
    rep = _run_inverse(manipulator, out_dir, reachability, height_step, tilt_step, urdf, srdf,
                       executor_args(executor, workers, scheduler, resume, quiet))
    n = rep.counts
    summary = {"path": str(rep.path), "seconds": round(rep.seconds, 3), "members": n["members"], "classes": n["classes"]}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"{rep.path}: {n['classes']:,} classes, {n['members']:,} base offsets in {rep.seconds:.1f} s")


DATABASES = ("ik", "reachability", "inverse-reachability", "grasp", "roadmap")


@click.command("all")
@click.option("--manipulator", "manipulators", multiple=True, default=("left_arm",), show_default=True,
              help="Arm(s); repeat the option for several.")
@click.option("--out", "out_dir", required=True, type=OutputDir(), help="Directory for the stores.")
@click.option("--xyz-delta", default=0.04, show_default=True, type=number(0.005, 0.5), help="Reachability voxel size, m.")
@click.option("--rotation-level", default=0, show_default=True, type=count(0, 3), help="Hopf grid level.")
@click.option("--skip", "skip", default="", help="Databases to leave out, comma separated: ik,reachability,inverse-reachability,grasp,roadmap.")
@robot_options
@executor_options
@click.pass_context
def build_all(ctx, manipulators, out_dir, xyz_delta, rotation_level, skip, urdf, srdf, executor, workers, scheduler,
              resume, quiet):
    """Every database for the arm(s): IK, reachability, inverse reachability, grasps and the arm roadmap."""
    skipped = {s.strip() for s in skip.split(",") if s.strip()}
    bad = skipped - set(DATABASES)
    if bad:
        raise InvalidInput(f"--skip: unknown database(s) {sorted(bad)}; allowed: {', '.join(DATABASES)}")
    robot = load_robot_options(urdf, srdf)
    for m in manipulators:
        check_choice("--manipulator", m, robot.manipulator_names)
    common = dict(out_dir=out_dir, urdf=urdf, srdf=srdf)
    run = dict(executor=executor, workers=workers, scheduler=scheduler, resume=resume, quiet=quiet)
    for m in manipulators:
        if "ik" not in skipped:
            ctx.invoke(build_ik, manipulator=m, **common)
        if "reachability" not in skipped:
            ctx.invoke(build_reachability, manipulator=m, xyz_delta=xyz_delta, rotation_level=rotation_level,
                       **common, **run)
        if "inverse-reachability" not in skipped:
            ctx.invoke(build_inverse_reachability, manipulator=m, **common, **run)
        gripper = robot.manipulator(m).gripper
        if "grasp" not in skipped and gripper is not None:
            ctx.invoke(build_grasp, object_spec="all", gripper=gripper.name, **common, **run)
        if "roadmap" not in skipped:
            from cocoa_db.cli.roadmap_cmds import build_roadmap

            ctx.invoke(build_roadmap, manipulator=m, **common, **run)


@click.command("reachability")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@click.option("--z", "z", type=COORDINATE, required=True, help="Height of the slice, m (in --frame).")
@click.option("-o", "--output", "output", required=True, type=FigureFile(), help="PNG to write.")
@click.option("--frame", type=click.Choice(["robot", "base"]), default="robot", show_default=True,
              help="robot: z above the floor with the torso at --torso; base: the arm's mount frame.")
@click.option("--torso", type=COORDINATE, default=None, help="Torso joint value for --frame robot, m (default: lowest).")
@click.option("--quantity", type=click.Choice(["reachability", "density", "manipulability"]), default="reachability",
              show_default=True)
@robot_options
def plot_reachability(file, z, output, frame, torso, quantity, urdf, srdf):
    """A heat-map slice of a reachability database (like the thesis's Fig. 4.6)."""
    from cocoa_db.query.reachability import ReachabilityMap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    T_base_mount = np.eye(4)
    note = "arm mount frame"
    if frame == "robot":
        from cocoa_db.reach_geometry import torso_model

        robot = load_robot_options(urdf, srdf)
        rm = ReachabilityMap.load(file)
        if rm.attrs["manipulator"] not in robot.manipulator_names:
            raise InvalidInput(f"{file} is for {rm.attrs['manipulator']!r}, not an arm of the loaded robot; use --frame base")
        arm = robot.manipulator(rm.attrs["manipulator"])
        rm = ReachabilityMap.load(file, arm=arm)
        tm = torso_model(robot, arm, robot.torso_joint)
        t = tm.lo if torso is None else torso
        if tm.joint and not tm.lo - 1e-9 <= t <= tm.hi + 1e-9:
            raise InvalidInput(f"--torso must lie in [{tm.lo:g}, {tm.hi:g}] m, got {t:g}")
        T_base_mount = tm.T_base_mount(t)
        if np.abs(T_base_mount[:3, :3] - np.eye(3)).max() > 1e-9:
            raise InvalidInput("--frame robot needs a mount frame parallel to the robot's; use --frame base")
        note = f"robot frame, torso {t:.2f} m" if tm.joint else "robot frame"
    else:
        rm = ReachabilityMap.load(file)
    grid = getattr(rm, quantity)
    z_mount = z - T_base_mount[2, 3]
    k = int(round((z_mount - rm.origin[2]) / rm.delta))
    if not 0 <= k < rm.shape[2]:
        lo = rm.origin[2] + T_base_mount[2, 3]
        hi = lo + rm.delta * (rm.shape[2] - 1)
        raise InvalidInput(f"--z must lie in [{lo:.3f}, {hi:.3f}] m for this database and frame, got {z:g}")
    sl = grid[:, :, k].T
    x0 = rm.origin[0] + T_base_mount[0, 3]
    y0 = rm.origin[1] + T_base_mount[1, 3]
    ext = [x0 - rm.delta / 2, x0 + rm.delta * (rm.shape[0] - 0.5), y0 - rm.delta / 2, y0 + rm.delta * (rm.shape[1] - 0.5)]
    fig, ax = plt.subplots(figsize=(6.4, 5.4), dpi=120)
    masked = np.ma.masked_where(sl <= 0, sl)
    im = ax.imshow(masked, origin="lower", extent=ext, cmap="jet", interpolation="nearest",
                   vmin=0, vmax=max(float(grid.max()), 1e-12) if quantity != "reachability" else 1.0)
    label = {"reachability": f"reachability (fraction of {len(rm.rotations)} rotations)",
             "density": "IK solutions per rotation", "manipulability": "manipulability sqrt(det(J J^T))"}[quantity]
    fig.colorbar(im, ax=ax, label=label)
    sh = np.array(rm.attrs.get("prune", {}).get("shoulder_m", [0, 0, 0]))
    ax.plot(sh[0] + T_base_mount[0, 3], sh[1] + T_base_mount[1, 3], "k+", ms=12, label="shoulder")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{rm.attrs['manipulator']} {quantity} at z = {rm.origin[2] + k * rm.delta + T_base_mount[2, 3]:.3f} m "
                 f"({note})", fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output)
    plt.close(fig)
    click.echo(f"{output}: {quantity} slice {k} of {rm.shape[2]} (max {float(sl.max()):.3g})")

"""``cocoa-db robot`` (load a robot, print what cocoa-db reads of it) and ``cocoa-db robot setup``
(write a working SRDF for a URDF; :mod:`cocoa_db.robot.setup`). docs/robots.md has both."""

from __future__ import annotations

import json
import sys

import click

from cocoa_db.cli.options import SEED, OutputFile, count, json_option, load_robot_options, robot_options


def print_robot_summary(summary: dict) -> None:
    click.echo(f"robot: {summary['urdf']}")
    click.echo(f"  active DoF: {summary['active_dof']}")
    for g, n in summary["groups"].items():
        click.echo(f"    {g:<16} {n} DoF")
    for m, info in summary["manipulators"].items():
        click.echo(f"  {m}: reach from the shoulder {info['reach_from_shoulder_m']:.3f} m "
                   f"(chain from the first joint {info['chain_length_from_first_joint_m']:.3f} m), "
                   f"{info['base_frame']} -> {info['tool_frame']}")
    for e, info in summary.get("end_effectors", {}).items():
        click.echo(f"  end effector {e}: group {info['gripper_group']} on {info['arm']} at {info['parent_link']}")
    if "shoulder_distance_m" in summary:
        click.echo(f"  shoulder distance: {summary['shoulder_distance_m']:.3f} m")
    if summary.get("torso_joint"):
        lo, hi = summary["torso_range_m"]
        click.echo(f"  torso: {summary['torso_joint']} ({summary['torso_source']}), {lo:.3f}-{hi:.3f} m, "
                   f"stroke {summary['torso_stroke_m']:.3f} m")
    else:
        click.echo(f"  torso: none ({summary.get('torso_source', '')})")
    if summary.get("mobile_base"):
        click.echo("  mobile base: yes (a planar/floating virtual joint or a 'base' group)")
    click.echo(f"  collision: {summary['collision_geometries']} geometries, {summary['collision_pairs_checked']} pairs checked"
               + (f", {summary['collision_meshes_dropped']} collision meshes dropped (--no-collision-meshes)"
                  if summary.get("collision_meshes_dropped") else ""))


@click.group("robot", invoke_without_command=True)
@robot_options
@json_option()
@click.pass_context
def robot(ctx, urdf, srdf, as_json):
    """Load a robot and print its summary; check that its home pose is collision-free.

    It fails (exit 2) when the SRDF has no group that forms a serial chain: `cocoa-db robot
    setup` writes one."""
    if ctx.invoked_subcommand is not None:
        return
    from cocoa_db.collision import CollisionChecker

    model = load_robot_options(urdf, srdf)
    if not model.manipulator_names:
        model.manipulator("")  # raises the RobotModelError that points to `robot setup`
    summary = model.summary()
    pairs = CollisionChecker(model).colliding_pairs(model.q_home)
    summary["home_collision_free"] = not pairs
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        print_robot_summary(summary)
        click.echo("  home pose: " + ("collision-free" if not pairs else f"IN COLLISION: {pairs}"))
    if pairs:
        sys.exit(1)


@robot.command("setup")
@click.option("--urdf", required=True, type=click.Path(dir_okay=False, exists=True), help="The robot's URDF.")
@click.option("-o", "--out", "out", required=True, type=OutputFile(), help="SRDF to write.")
@click.option("--base-link", default=None, help="The arm chain's base link (with --tip-link; default: suggested).")
@click.option("--tip-link", default=None, help="The arm chain's tip link (default: suggested from the URDF's leaves).")
@click.option("--gripper-joints", default="", help="Gripper joints, comma separated (default: the joints below a hand).")
@click.option("--samples", default=20000, show_default=True, type=count(1, 10**7),
              help="Random configurations sampled for the disabled collision pairs.")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--package-dir", "package_dirs", multiple=True, type=click.Path(file_okay=False),
              help="Folder holding the packages of package:// mesh paths (repeatable).")
@click.option("--no-collision-meshes", is_flag=True, help="Use the URDF's primitives only.")
@click.option("--torso-joint", default=None, help="Prismatic joint lifting the arms (default: found by rule).")
@click.option("--no-torso", is_flag=True, help="The robot has no torso joint.")
@json_option()
def setup(urdf, out, base_link, tip_link, gripper_joints, samples, seed, package_dirs, no_collision_meshes,
          torso_joint, no_torso, as_json):
    """Write a working SRDF: arm chains, gripper groups and end effectors, `home`/`open` states,
    a torso group, and the disabled collision pairs (sampled)."""
    from cocoa_db.errors import InvalidInput
    from cocoa_db.robot.setup import setup_srdf

    if torso_joint and no_torso:
        raise InvalidInput(f"give --torso-joint {torso_joint} or --no-torso, not both")
    res = setup_srdf(urdf, out, base_link=base_link, tip_link=tip_link,
                     gripper_joints=tuple(j.strip() for j in gripper_joints.split(",") if j.strip()),
                     torso_joint="" if no_torso else torso_joint, package_dirs=package_dirs,
                     collision_meshes=not no_collision_meshes, samples=samples, seed=seed, progress=not as_json)
    info = {"srdf": str(res.srdf), "arms": {k: {"base_link": b, "tip_link": t, "joints": j}
                                             for k, (b, t, j) in res.arms.items()},
            "grippers": {k: {"arm": a, "joints": j} for k, (a, j) in res.grippers.items()},
            "torso": res.torso, "disabled_pairs": res.disabled, "notes": res.notes}
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    click.echo(f"wrote {res.srdf}")
    for k, (b, t, j) in res.arms.items():
        click.echo(f"  {k}: {b} -> {t} ({len(j)} joints)")
    for k, (a, j) in res.grippers.items():
        click.echo(f"  {k} on {a}: {', '.join(j)}")
    for n in res.notes:
        click.echo(f"  {n}")

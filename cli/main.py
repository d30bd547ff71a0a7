"""The ``cocoa-db`` command.

Subcommands live in their own modules and load lazily, so ``cocoa-db --help`` stays fast and
a command whose module is not installed yet is simply not listed.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys

# Batches here are many small matrix products: BLAS threads only oversubscribe the cores that
# the job engine's worker processes already use. A user's own setting wins.
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import click  # noqa: E402

from cocoa_db.errors import CocoaError

# command name -> "module:attribute" (modules under cocoa_db.cli)
BUILD_COMMANDS = {
    "ik": "cocoa_db.cli.ik_cmds:build_ik",
    "reachability": "cocoa_db.cli.reach_cmds:build_reachability",
    "inverse-reachability": "cocoa_db.cli.reach_cmds:build_inverse_reachability",
    "grasp": "cocoa_db.cli.grasp_cmds:build_grasp",
    "all": "cocoa_db.cli.reach_cmds:build_all",
}
PLOT_COMMANDS = {
    "reachability": "cocoa_db.cli.reach_cmds:plot_reachability",
    "grasps": "cocoa_db.cli.grasp_cmds:plot_grasps",
}
ROOT_COMMANDS = {
    "info": "cocoa_db.cli.store_cmds:info",
    "verify": "cocoa_db.cli.store_cmds:verify",
    "ik-test": "cocoa_db.cli.ik_cmds:ik_test",
    "query": "cocoa_db.cli.query_cmds:query",
    "base-placement": "cocoa_db.cli.query_cmds:base_placement",
    "navigate": "cocoa_db.cli.query_cmds:navigate",
    "control-test": "cocoa_db.cli.control_cmds:control_test",
    "pvfc": "cocoa_db.cli.base_cmds:pvfc",
    "hic": "cocoa_db.cli.base_cmds:hic",
    "scenario": "cocoa_db.cli.scenario_cmds:scenario",
    "serve": "cocoa_db.cli.serve_cmds:serve",
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def __init__(self, *args, lazy: dict | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def _available(self, name: str) -> bool:
        module = self.lazy[name].split(":")[0]
        return importlib.util.find_spec(module) is not None

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | {n for n in self.lazy if self._available(n)})

    def get_command(self, ctx, name):
        if name in self.lazy and self._available(name):
            module, attr = self.lazy[name].split(":")
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def invoke(self, ctx):
        # A cocoa-db error is the user's to read, not a traceback.
        try:
            return super().invoke(ctx)
        except CocoaError as exc:
            click.echo(f"error: {type(exc).__name__}: {exc}", err=True)
            sys.exit(2)


@click.group(cls=LazyGroup, lazy=ROOT_COMMANDS)
@click.version_option(package_name="cocoa-db")
def cli():
    """cocoa-db: databases, queries and a simulated controller for CoCoA and any URDF arm."""


@cli.group(cls=LazyGroup, lazy=BUILD_COMMANDS)
def build():
    """Build a database (HDF5 store) with parallel batch jobs."""


@cli.group(cls=LazyGroup, lazy=PLOT_COMMANDS)
def plot():
    """Draw a database as a PNG."""


def robot_options(f):
    f = click.option("--urdf", type=click.Path(dir_okay=False), default=None, help="URDF (default: built-in CoCoA)")(f)
    f = click.option("--srdf", type=click.Path(dir_okay=False), default=None, help="SRDF (default: beside the URDF)")(f)
    return f


def print_robot_summary(summary: dict) -> None:
    click.echo(f"robot: {summary['urdf']}")
    click.echo(f"  active DoF: {summary['active_dof']}")
    for g, n in summary["groups"].items():
        click.echo(f"    {g:<16} {n} DoF")
    for m, info in summary["manipulators"].items():
        click.echo(f"  {m}: reach from the shoulder {info['reach_from_shoulder_m']:.3f} m "
                   f"(chain from the first joint {info['chain_length_from_first_joint_m']:.3f} m), "
                   f"{info['base_frame']} -> {info['tool_frame']}")
    if "shoulder_distance_m" in summary:
        click.echo(f"  shoulder distance: {summary['shoulder_distance_m']:.3f} m")
    if "torso_stroke_m" in summary:
        lo, hi = summary["torso_range_m"]
        click.echo(f"  torso: {lo:.3f}-{hi:.3f} m, stroke {summary['torso_stroke_m']:.3f} m")
    click.echo(f"  collision: {summary['collision_geometries']} primitives, {summary['collision_pairs_checked']} pairs checked")


@cli.command("robot")
@robot_options
@click.option("--json", "as_json", is_flag=True, help="print JSON")
def robot_cmd(urdf, srdf, as_json):
    """Load a robot and print its summary; check that its home pose is collision-free."""
    from cocoa_db.collision import CollisionChecker
    from cocoa_db.robot import load_robot

    robot = load_robot(urdf, srdf)
    summary = robot.summary()
    checker = CollisionChecker(robot)
    pairs = checker.colliding_pairs(robot.q_home)
    summary["home_collision_free"] = not pairs
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        print_robot_summary(summary)
        click.echo("  home pose: " + ("collision-free" if not pairs else f"IN COLLISION: {pairs}"))
    if pairs:
        sys.exit(1)


@cli.command()
@click.option("-o", "--out", "out_dir", default="demo-out", show_default=True, type=click.Path(file_okay=False))
@click.pass_context
def demo(ctx, out_dir):
    """The main job on built-in defaults (what `make demo` runs)."""
    if importlib.util.find_spec("cocoa_db.cli.scenario_cmds") is not None:
        from cocoa_db.cli.scenario_cmds import run_demo

        run_demo(out_dir)
        return
    ctx.invoke(robot_cmd, urdf=None, srdf=None, as_json=False)


if __name__ == "__main__":  # pragma: no cover
    cli()

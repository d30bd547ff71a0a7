"""``cocoa-db query grasp``, ``cocoa-db base-placement`` and ``cocoa-db navigate``."""

from __future__ import annotations

import json
import math
import os

import click

DB_HELP = "Folder of the databases (default: $COCOA_DB_DIR or ./db)."


def _db_dir(db):
    return db or os.environ.get("COCOA_DB_DIR") or "db"


def _planner(scene, db, robot_args=(None, None), need_db=True, **kw):
    from cocoa_db.errors import DatabaseError
    from cocoa_db.query import Planner
    from cocoa_db.robot import load_robot

    urdf, srdf = robot_args
    robot = load_robot(urdf, srdf)
    d = _db_dir(db)
    if need_db and not os.path.isdir(d):
        raise DatabaseError(f"the database folder {d!r} does not exist: pass --db DIR or build the databases with "
                            f"`cocoa-db build all --out {d}` and `cocoa-db build grasp --object all --out {d}`")
    return Planner(robot, d if os.path.isdir(d) else None, scene, **kw)


def _robot_options(f):
    f = click.option("--urdf", type=click.Path(dir_okay=False), default=None, help="URDF (default: built-in CoCoA).")(f)
    f = click.option("--srdf", type=click.Path(dir_okay=False), default=None, help="SRDF (default: beside the URDF).")(f)
    return f


@click.group("query")
def query():
    """Run-time queries against the databases."""


@query.command("grasp")
@click.option("--scene", default="shelf", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--object", "obj", required=True, help="Object name in the scene (or its kind, if unique).")
@click.option("--arm", default=None, help="Manipulator (default: the first, left_arm).")
@click.option("--db", default=None, help=DB_HELP)
@click.option("--base", nargs=3, type=float, default=None, metavar="X Y YAW",
              help="Base pose (m, m, rad; default: the scene's).")
@click.option("--max", "max_grasps", default=5, show_default=True, type=int, help="Valid grasps to return.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@_robot_options
def grasp(scene, obj, arm, db, base, max_grasps, as_json, urdf, srdf):
    """The valid grasps of an object with the base fixed: grasp database x IK x collision,
    approach clear, best first."""
    from dataclasses import replace

    planner = _planner(scene, db, (urdf, srdf), base_pose=base)
    res = planner.grasps(obj, arm=arm, config=replace(planner.grasp_config, max_grasps=max_grasps))
    if as_json:
        click.echo(json.dumps(res.summary(), indent=2))
        return
    click.echo(f"{len(res)} valid grasps of {res.object!r} with {res.arm} in {planner.scene.name} "
               f"({res.tested} of {res.stored} stored grasps tested, {1e3 * res.time:.1f} ms)")
    rej = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in res.rejected.items() if v)
    if rej:
        click.echo(f"  rejected: {rej}")
    for k, g in enumerate(res.grasps):
        p = g.T_world_tool[:3, 3]
        click.echo(f"  {k}: grasp #{g.index} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, epsilon {g.epsilon:.4f}, "
                   f"robustness {g.robustness:.2f}, q = [{', '.join(f'{v:+.3f}' for v in g.q_arm)}]")


@click.command("base-placement")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--object", "obj", required=True, help="Object to reach (name in the scene).")
@click.option("--arm", default=None, help="Manipulator (default: the first, left_arm).")
@click.option("--db", default=None, help=DB_HELP)
@click.option("-n", "n", default=5, show_default=True, type=int, help="Verified placements to return.")
@click.option("--method", type=click.Choice(["inverse_reachability", "uniform"]), default="inverse_reachability",
              show_default=True, help="Candidates from the database, or OpenRAVE's uniform sampler (the baseline).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the uniform sampler.")
@click.option("--start", nargs=3, type=float, default=None, metavar="X Y YAW",
              help="Where the robot stands now (placements must be connected to it; default: the scene's).")
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False), default=None, help="Top-down PNG (like Fig. 4.7).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@_robot_options
def base_placement(scene, obj, arm, db, n, method, seed, start, out, as_json, urdf, srdf):
    """The best base poses (x, y, yaw, torso) from which an arm reaches an object, each verified:
    footprint collision-free, a collision-free IK solution."""
    from dataclasses import replace

    from cocoa_db.query.figures import plot_base_placements

    planner = _planner(scene, db, (urdf, srdf), base_pose=start)
    res = planner.base_poses(obj, arm=arm, method=method, seed=seed, config=replace(planner.base_config, n=n))
    fig = plot_base_placements(planner, res, out) if out else None
    if as_json:
        d = res.summary()
        d["figure"] = fig
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(f"{len(res)} verified base placements for {res.target!r} with {res.arm} ({res.method}): "
               f"{res.candidates_tried} candidates tried, the first verified after {res.tried_to_first} "
               f"in {1e3 * res.time_to_first:.1f} ms; {res.discarded} ruled out by the floor map")
    for k, p in enumerate(res.placements):
        x, y, yaw, torso = p.pose
        click.echo(f"  {k}: x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):+.1f} deg, torso {torso:.3f} m, "
                   f"score {p.score:.4g}" + (f", grasp #{p.grasp_index}" if p.grasp_index is not None else ""))
    if fig:
        click.echo(f"figure: {fig}")


@click.command("navigate")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--start", nargs=3, type=float, required=True, metavar="X Y YAW", help="Start base pose (m, m, rad).")
@click.option("--goal", nargs=3, type=float, required=True, metavar="X Y YAW", help="Goal base pose (m, m, rad).")
@click.option("--planner", "planner_name", default="rrtconnect", show_default=True,
              type=click.Choice(["rrtconnect", "rrt", "rrtstar", "informedrrtstar", "bitstar", "prm"]))
@click.option("--time-budget", default=1.0, show_default=True, type=float, help="Planner time budget, s.")
@click.option("--seed", default=0, show_default=True, type=int, help="OMPL seed.")
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False), default=None, help="Top-down PNG (like Fig. 4.8).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@_robot_options
def navigate(scene, start, goal, planner_name, time_budget, seed, out, as_json, urdf, srdf):
    """A collision-free base path in SE(2) with OMPL, simplified, blended, time-parameterised."""
    from dataclasses import replace

    from cocoa_db.query.figures import plot_navigation

    planner = _planner(scene, None, (urdf, srdf), need_db=False)
    cfg = replace(planner.navigation_config, planner=planner_name, time_budget=time_budget)
    plan = planner.navigate(start, goal, seed=seed, config=cfg)
    fig = plot_navigation(planner, plan, out) if out else None
    if as_json:
        d = plan.summary()
        d["figure"] = fig
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(f"{plan.planner}: {plan.length:.3f} m in {len(plan.waypoints) - 1} segments, {plan.duration:.2f} s at "
               f"<= {cfg.limits.max_speed:g} m/s; clearance >= {plan.min_clearance:.3f} m; planned in "
               f"{1e3 * plan.planning_time:.1f} ms, simplified in {1e3 * plan.simplification_time:.1f} ms "
               f"(total {1e3 * plan.total_time:.1f} ms)")
    for w in plan.waypoints:
        click.echo(f"  ({w[0]:.3f}, {w[1]:.3f}, {math.degrees(w[2]):+.1f} deg)")
    if fig:
        click.echo(f"figure: {fig}")

"""``cocoa-db query grasp|base-placement|navigate|arm-motion``, and the aliases
``cocoa-db base-placement`` / ``cocoa-db navigate`` (the names from before the query group).

Every query command takes :func:`~cocoa_db.cli.options.query_options`. With ``--server URL`` it
asks a running ``cocoa-db serve`` (:class:`~cocoa_db.query.client.Client`) instead of loading the
stores; the output is the same (the client returns the same result dataclasses).
"""

from __future__ import annotations

import json
import math
import os

import click

from cocoa_db.cli.options import (
    FigureFile, json_option, load_robot_options, number_list, query_library, query_options, robot_option_values,
)
from cocoa_db.cli.options import COORDINATE, SEED, count, positive

DB_HELP = "Folder of the databases (default: $COCOA_DB_DIR or ./db)."
PLANNER_HELP = ("OMPL planner: rrtconnect, or another of the query layer's registry (docs/queries.md lists them; "
                "a wrong name is an error that lists them).")


def _db_dir(db):
    return db or os.environ.get("COCOA_DB_DIR") or "db"


def _echo_json(summary: dict, **extra) -> None:
    """A query's ``summary()`` (plus ``extra`` fields, e.g. the figure's path) as the JSON output."""
    click.echo(json.dumps({**summary, **extra}, indent=2))


def _planner(scene, db, robot_args=(None, None), need_db=True, **kw):
    """A :class:`~cocoa_db.query.Planner` in ``scene`` over the databases in ``db`` (see
    :data:`DB_HELP`); ``need_db``: a missing folder is an error (else: no databases)."""
    from cocoa_db.errors import DatabaseError
    from cocoa_db.query import Planner

    robot = load_robot_options(*robot_args)
    d = _db_dir(db)
    if need_db and not os.path.isdir(d):
        raise DatabaseError(f"the database folder {d!r} does not exist: pass --db DIR or build the databases with "
                            f"`cocoa-db build all --out {d}` and `cocoa-db build grasp --object all --out {d}`")
    return Planner(robot, d if os.path.isdir(d) else None, scene, library=query_library(), **kw)


def _remote(server, scene, db, robot_args, base_pose=None):
    """A :class:`~cocoa_db.query.client.Client` of the service at ``server`` (token:
    ``$COCOA_DB_TOKEN``) and the scene its queries see. The robot, the databases and the scene
    are the service's: ``--db``/``--urdf``/``--srdf`` are refused, and so is a ``--scene`` given
    explicitly that is not the service's. ``base_pose (x, y, yaw)``: the queries plan from there
    (in a scene copy of this client's)."""
    from pathlib import Path

    from cocoa_db.errors import InvalidInput
    from cocoa_db.query.client import Client

    extra = robot_option_values()
    for name, value in (("--db", db), ("--urdf", robot_args[0]), ("--srdf", robot_args[1]),
                        ("--package-dir", extra["package_dirs"] or None), ("--torso-joint/--no-torso", extra["torso_joint"]),
                        ("--no-collision-meshes", None if extra["collision_meshes"] else True),
                        ("--library", query_library())):
        if value is not None:
            raise InvalidInput(f"{name} is the service's with --server (cocoa-db serve {name} ...): give {name} "
                               f"or --server, not both (got {name} {value})")
    client = Client(server, token=os.environ.get("COCOA_DB_TOKEN") or None)
    served = client.robot()["scene"]
    explicit = click.get_current_context().get_parameter_source("scene") != click.core.ParameterSource.DEFAULT
    if explicit and scene != served and Path(scene).stem != served:
        client.close()
        raise InvalidInput(f"--scene must be the service's scene with --server ({served!r}; start `cocoa-db serve "
                           f"--scene {scene}` for another), got {scene!r}")
    if base_pose is not None:
        client.new_scene()
        client.set_state(base_pose=base_pose)
    return client, served


def _figure_planner(scene):
    """A Planner without databases in ``scene``, for drawing a figure of a service's answer."""
    return _planner(scene, None, need_db=False)


def alias(command: click.Command, path: str) -> click.Command:
    """A top-level name for ``cocoa-db {path}``: the same options, callback and output, its
    help saying what it aliases."""
    return click.Command(command.name, params=command.params, callback=command.callback,
                         help=f"Alias of `cocoa-db {path}`.\n\n{command.help}", short_help=f"Alias of `cocoa-db {path}`.",
                         context_settings=command.context_settings)


@click.group("query")
def query():
    """Run-time queries against the databases."""


@query.command("grasp")
@click.option("--scene", default="shelf", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--object", "obj", required=True, help="Object name in the scene (or its kind, if unique).")
@click.option("--arm", default=None, help="Manipulator (default: the first, left_arm).")
@click.option("--db", default=None, help=DB_HELP)
@click.option("--base", nargs=3, type=COORDINATE, default=None, metavar="X Y YAW",
              help="Base pose (m, m, rad; default: the scene's).")
@click.option("--max", "max_grasps", default=5, show_default=True, type=count(1, 10**4), help="Valid grasps to return.")
@json_option()
@query_options
def grasp(scene, obj, arm, db, base, max_grasps, as_json, urdf, srdf, server):
    """The valid grasps of an object with the base fixed: grasp database x IK x collision,
    approach clear, best first."""
    from dataclasses import replace

    if server:
        client, scene_name = _remote(server, scene, db, (urdf, srdf))
        with client:
            res = client.grasps(obj, arm=arm, base_pose=base, max_grasps=max_grasps)
    else:
        planner = _planner(scene, db, (urdf, srdf), base_pose=base)
        scene_name = planner.scene.name
        res = planner.grasps(obj, arm=arm, config=replace(planner.grasp_config, max_grasps=max_grasps))
    if as_json:
        _echo_json(res.summary())
        return
    click.echo(f"{len(res)} valid grasps of {res.object!r} with {res.arm} in {scene_name} "
               f"({res.tested} of {res.stored} stored grasps tested, {1e3 * res.time:.1f} ms)")
    rej = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in res.rejected.items() if v)
    if rej:
        click.echo(f"  rejected: {rej}")
    for k, g in enumerate(res.grasps):
        p = g.T_world_tool[:3, 3]
        click.echo(f"  {k}: grasp #{g.index} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, epsilon {g.epsilon:.4f}, "
                   f"robustness {g.robustness:.2f}, q = [{', '.join(f'{v:+.3f}' for v in g.q_arm)}]")


@query.command("base-placement")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--object", "obj", required=True, help="Object to reach (name in the scene).")
@click.option("--arm", default=None, help="Manipulator (default: the first, left_arm).")
@click.option("--db", default=None, help=DB_HELP)
@click.option("-n", "n", default=5, show_default=True, type=count(1, 10**4), help="Verified placements to return.")
@click.option("--method", type=click.Choice(["inverse_reachability", "uniform"]), default="inverse_reachability",
              show_default=True, help="Candidates from the database, or OpenRAVE's uniform sampler (the baseline).")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the uniform sampler.")
@click.option("--start", nargs=3, type=COORDINATE, default=None, metavar="X Y YAW",
              help="Where the robot stands now (placements must be connected to it; default: the scene's).")
@click.option("-o", "--output", "out", type=FigureFile(), default=None, help="Top-down PNG (like Fig. 4.7).")
@json_option()
@query_options
def base_placement(scene, obj, arm, db, n, method, seed, start, out, as_json, urdf, srdf, server):
    """The best base poses (x, y, yaw, torso) from which an arm reaches an object, each verified:
    footprint collision-free, a collision-free IK solution."""
    from dataclasses import replace

    from cocoa_db.query.figures import plot_base_placements

    if server:
        client, scene_name = _remote(server, scene, db, (urdf, srdf), base_pose=start)
        with client:
            res = client.base_poses(obj, arm=arm, method=method, seed=seed, n=n)
        planner = _figure_planner(scene_name) if out else None
    else:
        planner = _planner(scene, db, (urdf, srdf), base_pose=start)
        res = planner.base_poses(obj, arm=arm, method=method, seed=seed, config=replace(planner.base_config, n=n))
    fig = plot_base_placements(planner, res, out) if out else None
    if as_json:
        return _echo_json(res.summary(), figure=fig)
    click.echo(f"{len(res)} verified base placements for {res.target!r} with {res.arm} ({res.method}): "
               f"{res.candidates_tried} candidates tried, the first verified after {res.tried_to_first} "
               f"in {1e3 * res.time_to_first:.1f} ms; {res.discarded} ruled out by the floor map")
    for k, p in enumerate(res.placements):
        x, y, yaw, torso = p.pose
        click.echo(f"  {k}: x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):+.1f} deg, torso {torso:.3f} m, "
                   f"score {p.score:.4g}" + (f", grasp #{p.grasp_index}" if p.grasp_index is not None else ""))
    if fig:
        click.echo(f"figure: {fig}")


@query.command("navigate")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--start", nargs=3, type=COORDINATE, required=True, metavar="X Y YAW", help="Start base pose (m, m, rad).")
@click.option("--goal", nargs=3, type=COORDINATE, required=True, metavar="X Y YAW", help="Goal base pose (m, m, rad).")
@click.option("--planner", "planner_name", default="rrtconnect", show_default=True, metavar="NAME", help=PLANNER_HELP)
@click.option("--time-budget", default=1.0, show_default=True, type=positive(3600.0), help="Planner time budget, s.")
@click.option("--seed", default=0, show_default=True, type=SEED, help="OMPL seed.")
@click.option("-o", "--output", "out", type=FigureFile(), default=None, help="Top-down PNG (like Fig. 4.8).")
@json_option()
@query_options
def navigate(scene, start, goal, planner_name, time_budget, seed, out, as_json, urdf, srdf, server):
    """A collision-free base path in SE(2) with OMPL, simplified, blended, time-parameterised."""
    from dataclasses import replace

    from cocoa_db.query.figures import plot_navigation

    if server:
        client, scene_name = _remote(server, scene, None, (urdf, srdf))
        with client:
            plan = client.navigate(start, goal, seed=seed, planner=planner_name, time_budget=time_budget)
        planner = _figure_planner(scene_name) if out else None
        speed = "the service's speed limits"
    else:
        planner = _planner(scene, None, (urdf, srdf), need_db=False)
        cfg = replace(planner.navigation_config, planner=planner_name, time_budget=time_budget)
        plan = planner.navigate(start, goal, seed=seed, config=cfg)
        speed = f"<= {cfg.limits.max_speed:g} m/s"
    fig = plot_navigation(planner, plan, out) if out else None
    if as_json:
        return _echo_json(plan.summary(), figure=fig)
    click.echo(f"{plan.planner}: {plan.length:.3f} m in {len(plan.waypoints) - 1} segments, {plan.duration:.2f} s at "
               f"{speed}; clearance >= {plan.min_clearance:.3f} m; planned in "
               f"{1e3 * plan.planning_time:.1f} ms, simplified in {1e3 * plan.simplification_time:.1f} ms "
               f"(total {1e3 * plan.total_time:.1f} ms)")
    for w in plan.waypoints:
        click.echo(f"  ({w[0]:.3f}, {w[1]:.3f}, {math.degrees(w[2]):+.1f} deg)")
    if fig:
        click.echo(f"figure: {fig}")


@query.command("arm-motion")
@click.option("--scene", default="shelf", show_default=True, help="Built-in scene name or a scene YAML file.")
@click.option("--arm", default=None, help="Manipulator (default: the first, left_arm).")
@click.option("--db", default=None, help=DB_HELP + " An IK store there is used for a tool-pose goal.")
@click.option("--goal-joints", default=None, metavar="Q1,...,QN", help="Goal joint values of the arm, rad.")
@click.option("--goal-pose", default=None, metavar="X,Y,Z,QX,QY,QZ,QW",
              help="Goal tool pose T_world_tool (m; unit quaternion), solved by IK: every collision-free solution "
                   "is a goal, the closest first.")
@click.option("--start-joints", default=None, metavar="Q1,...,QN",
              help="Start joint values of the arm, rad (default: the navigation configuration, arms tucked).")
@click.option("--base", nargs=3, type=COORDINATE, default=None, metavar="X Y YAW",
              help="Base pose (m, m, rad; default: the scene's).")
@click.option("--planner", "planner_name", default="roadmap", show_default=True, metavar="NAME",
              help="roadmap (the arm's roadmap store, searched lazily; RRTConnect when it has no clear path or "
                   "there is no store), or an OMPL planner of the query layer's registry (docs/queries.md).")
@click.option("--time-budget", default=None, type=positive(3600.0), help="Planner time budget, s (default: 2).")
@click.option("--seed", default=0, show_default=True, type=SEED, help="OMPL seed.")
@json_option("Print the plan's summary as JSON.")
@query_options
def arm_motion(scene, arm, db, goal_joints, goal_pose, start_joints, base, planner_name, time_budget, seed, as_json,
               urdf, srdf, server):
    """A collision-free motion of one arm in joint space (the arm's roadmap, else OMPL), the rest of
    the robot and the base fixed: shortcut, blended, time-parameterised within the joint limits."""
    from dataclasses import replace

    from cocoa_db.errors import InvalidInput
    from cocoa_db.spatial import rows_to_transforms

    if (goal_joints is None) == (goal_pose is None):
        raise InvalidInput("give the goal as --goal-joints Q1,...,QN or as --goal-pose X,Y,Z,QX,QY,QZ,QW (one of them)")
    goal = (number_list("--goal-joints", goal_joints) if goal_pose is None
            else rows_to_transforms(number_list("--goal-pose", goal_pose)))
    q_start = None if start_joints is None else number_list("--start-joints", start_joints)
    if server:
        client, _ = _remote(server, scene, db, (urdf, srdf), base_pose=base)
        with client:
            plan = client.arm_motion(arm or next(iter(client.robot()["arms"])), q_start, goal, seed=seed,
                                     planner=planner_name, time_budget=time_budget)
    else:
        planner = _planner(scene, db, (urdf, srdf), need_db=False, base_pose=base)
        cfg = replace(planner.arm_motion_config, planner=planner_name)
        if time_budget is not None:
            cfg = replace(cfg, time_budget=time_budget)
        plan = planner.arm_motion(arm, q_start, goal, seed=seed, config=cfg)
    if as_json:
        _echo_json(plan.summary())
        return
    click.echo(f"{plan.arm} with {plan.planner}: {plan.length:.3f} rad in {len(plan.waypoints) - 1} segments, "
               f"{plan.duration:.2f} s; planned in {1e3 * plan.planning_time:.1f} ms, simplified in "
               f"{1e3 * plan.simplification_time:.1f} ms (total {1e3 * plan.total_time:.1f} ms)")
    for w in plan.waypoints:
        click.echo("  [" + ", ".join(f"{v:+.3f}" for v in w) + "]")


base_placement_alias = alias(base_placement, "query base-placement")
navigate_alias = alias(navigate, "query navigate")

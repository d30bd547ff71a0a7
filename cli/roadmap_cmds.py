"""``cocoa-db build roadmap``: an arm's roadmap of configurations free of the robot's own body."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cocoa_db.cli.options import (SEED, OutputDir, count, executor_args, executor_options, json_option,
                                  load_robot_options, number, robot_options)


@click.command("roadmap")
@click.option("--manipulator", default="left_arm", show_default=True, help="Arm (SRDF group).")
@click.option("--out", "out_dir", required=True, type=OutputDir(), help="Directory for roadmap.<manip>.h5.")
@click.option("--samples", default=4000, show_default=True, type=count(1, 10**7),
              help="Configurations drawn (the self-collision-free ones become nodes).")
@click.option("--neighbours", default=10, show_default=True, type=count(1, 1000), help="Nearest nodes joined to each node.")
@click.option("--edge-resolution", default=0.05, show_default=True, type=number(0.001, 0.2),
              help="Spacing of the self-collision checks along an edge, rad.")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Base seed of the chunks.")
@robot_options
@executor_options
@json_option("Print the build summary as JSON.")
def build_roadmap(manipulator, out_dir, samples, neighbours, edge_resolution, seed, urdf, srdf, executor, workers,
                  scheduler, resume, quiet, as_json):
    """Roadmap: the arm's self-collision-free configurations (the tuck and home among them) and
    the straight motions between neighbours, scene-independent; arm motions search it lazily."""
    from cocoa_db.generators import roadmap as gen

    robot = load_robot_options(urdf, srdf)
    cfg = gen.RoadmapConfig(manipulator=manipulator, samples=samples, neighbours=neighbours,
                            edge_resolution=edge_resolution, seed=seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = gen.path(out, manipulator)
    # a Ctrl-C is reported by the cli (the partial's path and --resume)
    rep = gen.build(cfg, path, robot=robot, urdf=urdf, srdf=srdf, **executor_args(executor, workers, scheduler, resume, quiet))
    n = rep.counts
    summary = {"path": str(rep.path), "seconds": round(rep.seconds, 3), **n, "postures": rep.details["postures"],
               "executor": rep.executor, "workers": rep.workers}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"{rep.path}: {n['nodes']:,} nodes ({', '.join(rep.details['postures'])} among them), "
                   f"{n['edges']:,} of {n['candidate_edges']:,} edges free, largest component {n['largest_component']:,} "
                   f"nodes, in {rep.seconds:.1f} s ({rep.executor} x {rep.workers})")

"""``cocoa-db build ik`` and ``cocoa-db ik-test``: the IK database and its IKTest statistics."""

from __future__ import annotations

import json

import click

from cocoa_db.cli.options import SEED, OutputDir, count, json_option, load_robot_options, number, robot_options


def _stats_lines(st: dict) -> list:
    pct = lambda v: "n/a" if v is None else f"{100 * v:.3f}%"  # noqa: E731
    us = lambda v: "n/a" if v is None else f"{v:.1f} us"  # noqa: E731
    return [
        f"solver {st['solver']} ({st['ik_type']}), free joint {st['free_index']}, free_inc {st['free_inc']} rad "
        f"({st['grid_size']} values), {st['samples']} samples, threshold {st['threshold']:g}",
        f"  success {pct(st['success'])}  wrong {pct(st['wrong'])}  no solution {pct(st['no_solution'])}  "
        f"missing {pct(st['missing'])} (strict, without self-motions: {pct(st['missing_strict'])})",
        f"  on the free grid: no solution {pct(st['no_solution_grid'])}  missing {pct(st['missing_grid'])} "
        f"(strict {pct(st['missing_grid_strict'])})",
        f"  solutions per pose {st['solutions_per_pose']:.2f} (free joint given), "
        f"{'n/a' if st['solutions_per_pose_grid'] is None else round(st['solutions_per_pose_grid'], 2)} (grid)",
        f"  time per pose {us(st['us_per_pose'])} (free joint given), {us(st['us_per_pose_grid'])} (all grid values); "
        f"largest FK error {st['max_error']:.2e}",
    ]


def _config(manipulator, kind, ik_type, free_index, free_inc, samples, seed):
    from cocoa_db.generators.ik import IKBuildConfig

    return IKBuildConfig(manipulator=manipulator, kind=kind, ik_type=ik_type, free_index=free_index,
                         free_inc=free_inc, samples=samples, seed=seed)


def _common(f):
    f = click.option("--seed", default=0, show_default=True, type=SEED, help="IKTest random seed.")(f)
    f = click.option("--free-inc", default=0.1, show_default=True, type=number(0.001, 1.0), help="Free-joint grid spacing, rad.")(f)
    f = click.option("--free-index", default=None, type=count(0, 63),
                     help="Free joint of a redundant arm (0-based; default: the solver's choice, "
                          "CoCoA's first joint, the Panda's seventh).")(f)
    f = click.option("--ik-type", type=click.Choice(["Transform6D", "Translation3D", "Rotation3D"]),
                     default="Transform6D", show_default=True)(f)
    f = click.option("--kind", type=click.Choice(["auto", "analytic", "numeric"]), default="auto", show_default=True,
                     help="Solver: analytic where the model allows it (auto), or forced.")(f)
    f = click.option("--manipulator", "manipulator", default="left_arm", show_default=True, help="Arm (SRDF group).")(f)
    return robot_options(f)


@click.command("ik")
@_common
@click.option("--samples", default=100_000, show_default=True, type=count(1, 10**7), help="IKTest samples.")
@click.option("--out", "out_dir", required=True, type=OutputDir(), help="Directory for ik.<manip>.h5.")
@json_option("Print the statistics as JSON.")
def build_ik(urdf, srdf, manipulator, kind, ik_type, free_index, free_inc, seed, samples, out_dir, as_json):
    """Build ik.<manip>.h5: solver, extracted parameters, free joint and IKTest statistics."""
    from cocoa_db.generators import ik

    rep = ik.build(_config(manipulator, kind, ik_type, free_index, free_inc, samples, seed), out_dir,
                   robot=load_robot_options(urdf, srdf))
    st = rep.details.to_dict()
    if as_json:
        click.echo(json.dumps({"path": str(rep.path), **st}, indent=2))
        return
    click.echo(f"wrote {rep.path}")
    for line in _stats_lines(st):
        click.echo(line)


@click.command("ik-test")
@_common
@click.option("--samples", default=10_000, show_default=True, type=count(1, 10**7), help="IKTest samples.")
@json_option("Print the statistics as JSON.")
def ik_test(urdf, srdf, manipulator, kind, ik_type, free_index, free_inc, seed, samples, as_json):
    """Run IKTest (OpenRAVE's definitions) and print success / wrong / no solution / missing."""
    from cocoa_db.generators.ik import run_iktest

    arm = load_robot_options(urdf, srdf).manipulator(manipulator)
    st = run_iktest(arm, _config(manipulator, kind, ik_type, free_index, free_inc, samples, seed)).to_dict()
    if as_json:
        click.echo(json.dumps(st, indent=2))
        return
    for line in _stats_lines(st):
        click.echo(line)

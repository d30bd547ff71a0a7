"""``cocoa-db info FILE`` and ``cocoa-db verify FILE``: what a store holds, and whether it is intact."""

from __future__ import annotations

import json

import click

from cocoa_db.cli.options import json_option, load_robot_options, robot_options


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB"):
        if n < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} GiB"


@click.command("info")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@json_option()
def info(file, as_json):
    """Print a store's attributes and datasets (shape, dtype, units, columns, size)."""
    from cocoa_db import stores

    i = stores.info(file)
    if as_json:
        click.echo(json.dumps(i, indent=2))
        return
    click.echo(f"{i['path']}: {i['format']} v{i['format_version']}, {_fmt_bytes(i['file_bytes'])}")
    click.echo(f"  manipulator: {i['manipulator']}   robot hash: {i['robot_hash']}   "
               f"generator: {i['generator_version']}   created: {i['created']}")
    click.echo(f"  config: {json.dumps(i['config'], sort_keys=True)}")
    if i["rebuild_command"]:
        click.echo(f"  rebuild: {i['rebuild_command']}")
    for k, v in sorted(i["attrs"].items()):
        text = json.dumps(v, sort_keys=True)
        click.echo(f"  {k}: {text if len(text) <= 160 else text[:157] + '...'}")
    click.echo("  datasets:")
    width = max((len(n) for n in i["datasets"]), default=0)
    for name, d in sorted(i["datasets"].items()):
        shape = "(" + ", ".join(str(s) for s in d["shape"]) + ")"
        units = d["units"] if isinstance(d["units"], str) else ",".join(d["units"])
        cols = f" [{' '.join(d['columns'])}]" if d["columns"] else ""
        click.echo(f"    {name:<{width}}  {shape:<16} {d['dtype']:<8} {units or '-':<24} "
                   f"{_fmt_bytes(d['stored_bytes']):>10}{cols}")


@click.command("verify")
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@click.option("--robot/--no-robot", "check_robot", default=False,
              help="Also check the robot hash against the robot model (--urdf/--srdf, default CoCoA).")
@robot_options
@json_option()
def verify(file, check_robot, urdf, srdf, as_json):
    """Check a store's integrity: structure, header checksum and every dataset's checksum.

    Exit 0 when intact; a damaged or stale store prints `error: CorruptDatabase: ...` or
    `error: StaleDatabase: ...` (with the rebuild command) and exits 2.
    """
    from cocoa_db import stores

    expected = None
    note = "robot hash not checked"
    if check_robot:
        head = stores.info(file)
        module = stores.FORMATS.get(head["format"])
        if module is None:
            note = f"robot hash not checked: no checker for {head['format']!r}"
        else:
            expected = module.expected_hash(load_robot_options(urdf, srdf), head["manipulator"], head["config"])
            note = "robot hash matches the robot model"
    res = stores.verify(file, robot_hash=expected)
    res["robot_check"] = note
    if as_json:
        click.echo(json.dumps(res, indent=2))
    else:
        click.echo(f"OK {res['path']}: {res['format']} v{res['format_version']}, {res['datasets']} datasets, "
                   f"{_fmt_bytes(res['bytes_checked'])} checked; {note}")


"""``cocoa-db scenario shelf|mugs|mobile`` and ``run_demo`` (what ``cocoa-db demo`` and
``make demo`` run): the three scenarios of thesis Chapter 5, with the small databases they need
built first (:func:`cocoa_db.generators.missing.build_missing`, which says what "small" means).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click

from cocoa_db.cli.options import SEED, OutputDir, json_option, number, workers_option
from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_int

__all__ = ["scenario", "run_demo", "ensure_databases"]

#: the drives' watchdog over ``--ethercat soem:IFACE``, s: a planning call that holds the GIL
#: (OMPL, coal) stops the master's keep-alive thread meanwhile
WIRE_WATCHDOG = 2.0


def ensure_databases(scenarios, db_dir, *, robot=None, workers=None, progress: bool = True, log=None,
                     echo=None) -> list:
    """Build the small databases that ``scenarios`` (names) need and ``db_dir`` lacks (or holds
    stale copies of, built with the small settings). Returns ``[{store, built, seconds, ...}]``.
    ``log``: a :class:`~cocoa_db.query.scenarios.report.StepLog` to record the builds in."""
    from cocoa_db.generators.missing import build_missing
    from cocoa_db.query.scenarios import REQUIRED_DATABASES
    from cocoa_db.robot import load_robot

    required = [need for s in scenarios for need in REQUIRED_DATABASES[s]]

    def record(rec):
        if log is not None:
            info = {k: v for k, v in rec.items() if k not in ("store", "built", "reason", "seconds")}
            log.add("build", f"{rec['store']} ({rec['reason']})", rec["seconds"], **info)

    return build_missing(robot or load_robot(), db_dir, required, workers=workers, progress=progress,
                         echo=echo or (lambda msg: click.echo(msg, err=True)), on_built=record)


def _run(name: str, seed: int, db_dir, out_dir, snapshots: bool, cycle_time: float, workers, quiet: bool,
         ethercat: str = "sim"):
    from cocoa_db.query.execute import ExecutionConfig
    from cocoa_db.query.scenarios import StepLog
    from cocoa_db.query.scenarios import ScenarioConfig, run_scenario
    from cocoa_db.robot import load_robot

    robot = load_robot()
    log = StepLog(echo=None if quiet else print)
    t = time.perf_counter()
    builds = ensure_databases([name], db_dir, robot=robot, workers=workers, progress=not quiet, log=log,
                              echo=(lambda m: None) if quiet else None)
    build_s = time.perf_counter() - t
    cfg = ScenarioConfig(seed=seed, snapshots=snapshots, execution=ExecutionConfig(
                             cycle_time=cycle_time, ethercat=ethercat,
                             # on a wire the planner shares this process with the master's keep-alive
                             watchdog_timeout=0.1 if ethercat == "sim" else WIRE_WATCHDOG),
                         verbose=not quiet)
    rep = run_scenario(name, db_dir, out_dir, cfg, robot=robot, log=log)
    rep.databases["builds"] = builds
    rep.databases["build_time_s"] = round(build_s, 2)
    if out_dir is not None:
        rep.write(Path(out_dir) / "report.json")
    return rep


def _print_result(rep, out_dir) -> None:
    for line in rep.summary_lines():
        click.echo(line)
    if rep.snapshots:
        click.echo(f"  snapshots: {len(rep.snapshots)} PNG in {Path(rep.snapshots[0]).parent}/ "
                   f"({Path(rep.snapshots[0]).name} ... {Path(rep.snapshots[-1]).name})")
    if out_dir is not None:
        click.echo(f"  report: {Path(out_dir) / 'report.json'}")


def _options(f):
    f = click.option("--quiet", is_flag=True, help="No step log or build progress.")(f)
    f = json_option("Print the report as JSON.")(f)
    f = workers_option("Worker processes for database builds (default: all CPUs).")(f)
    f = click.option("--cycle-time", type=number(1e-4, 0.1), default=0.001, show_default=True,
                     help="Controller cycle, s (1 kHz as in the thesis; 0.005 simulates 5x fewer cycles).")(f)
    f = click.option("--ethercat", default="sim", show_default=True,
                     help="EtherCAT master: sim (in-process) or soem:IFACE (SOEM on a network interface; start "
                          "`cocoa-db fieldbus emulate --start tuck` (mobile) or `--start home` on its other end).")(f)
    f = click.option("--no-snapshots", is_flag=True, help="Write no PNG snapshots.")(f)
    f = click.option("-o", "--out", "out_dir", default=None, type=OutputDir(),
                     help="Folder for the PNG snapshots and report.json (default: scenario-out/NAME).")(f)
    f = click.option("--db", "db_dir", default="db-small", show_default=True, type=click.Path(file_okay=False),
                     help="Folder of the databases; missing small ones are built there first.")(f)
    f = click.option("--seed", default=0, show_default=True, type=SEED,
                     help="Random seed (mug places, planner seeds; not 0: a jitter of the object's pose).")(f)
    return f


@click.group()
def scenario():
    """The three scenarios of thesis Chapter 5, end to end on the simulated controller."""


def _command(name: str, doc: str):
    @scenario.command(name, help=doc)
    @_options
    def cmd(seed, db_dir, out_dir, no_snapshots, ethercat, cycle_time, workers, as_json, quiet):
        check_int("--seed", seed, low=0)
        if not cycle_time > 0:
            raise InvalidInput(f"--cycle-time must be > 0 s, got {cycle_time}")
        out = Path(out_dir) if out_dir is not None else Path("scenario-out") / name
        if ethercat != "sim" and not (ethercat.startswith("soem:") and len(ethercat) > 5):
            raise InvalidInput(f"--ethercat must be 'sim' or 'soem:IFACE', got {ethercat!r}")
        rep = _run(name, seed, db_dir, out, not no_snapshots, cycle_time, workers, quiet, ethercat)
        if as_json:
            click.echo(json.dumps(rep.to_dict(), indent=2))
        else:
            _print_result(rep, out)
        if not rep.success:
            sys.exit(1)

    return cmd


_command("shelf", "Scenario 1 (Algorithm 2): the base fixed, grasp the can on the high shelf board and lift it.")
_command("mugs", "Scenario 2 (Algorithm 3): five mugs at random on a table go to their goals; the left arm first, "
                 "the right arm assisting, handovers through an intermediate spot.")
_command("mobile", "Scenario 3: fetch the knife from the shelf (inverse reachability, navigation) and set it on the "
                   "dining table.")


def run_demo(out_dir) -> None:
    """``cocoa-db demo`` / ``make demo``: the mobile scenario on the built-in defaults (seed 0,
    1 kHz controller), the small databases built first into ``OUT_DIR/db``; prints where the
    pictures and the report are. Exits with status 1 if the scenario fails."""
    out = Path(out_dir)
    t = time.perf_counter()
    click.echo(f"cocoa-db demo: Scenario 3 of thesis Chapter 5 (set the table) -> {out}/", err=True)
    rep = _run("mobile", 0, out / "db", out, True, 0.001, None, False)
    click.echo("")
    _print_result(rep, out)
    click.echo(f"  databases: {out / 'db'}/ ({len([b for b in rep.databases.get('builds', []) if b.get('built')])} built "
               f"in {rep.databases.get('build_time_s', 0):.0f} s)")
    click.echo(f"demo finished in {time.perf_counter() - t:.0f} s: pictures {out}/mobile_*.png, report {out}/report.json")
    if not rep.success:
        sys.exit(1)

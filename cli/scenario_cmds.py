"""``cocoa-db scenario shelf|mugs|mobile`` and ``run_demo`` (what ``cocoa-db demo`` and
``make demo`` run): the three scenarios of thesis Chapter 5, with the small databases they need
built first.

The small databases (:func:`_small_configs`) are coarse so that a fresh clone builds them in about a
minute on two cores: IKTest on 2,000 samples, reachability on 0.1 m voxels and 72 rotations,
inverse reachability from it, grasps on a 0.02-0.03 m approach-ray grid without robustness
sampling. A store that exists is used as it is; one that is stale (the robot model or the
object library changed) is rebuilt when it was built with these small settings, and reported
otherwise (a full-size database is never overwritten).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import click

from cocoa_db.errors import CocoaError, DatabaseError, InvalidInput

__all__ = ["scenario", "run_demo", "ensure_databases", "small_grasp_config"]


def _small_configs() -> dict:
    from cocoa_db.generators.ik import IKBuildConfig
    from cocoa_db.generators.inverse_reachability import InverseReachabilityConfig
    from cocoa_db.generators.reachability import ReachabilityConfig

    return {
        "ik": lambda arm: IKBuildConfig(samples=2000, seed=0),
        "reachability": lambda arm: ReachabilityConfig(manipulator=arm, xyz_delta=0.1, rotation_level=0),
        "inverse_reachability": lambda arm: InverseReachabilityConfig(manipulator=arm),
        "grasp": lambda kind, gripper="left_gripper": small_grasp_config(kind, gripper),
    }


def small_grasp_config(kind: str, gripper: str = "left_gripper"):
    """The small grasp database settings: approach rays every 0.03 m (0.02 m for thin objects such
    as the knife, which a coarser grid barely hits), both standoffs for the knife, no robustness
    re-simulation (grasps ranked by epsilon)."""
    from cocoa_db.generators.grasp import GraspConfig

    thin = kind == "knife"
    return GraspConfig(gripper=gripper, grid_spacing=0.02 if thin else 0.03, robust_samples=0,
                       standoffs=(0.0, 0.025) if thin else (0.0,))


def _needs(scenarios) -> list:
    from cocoa_db.query.scenarios import REQUIRED_DATABASES

    out = []
    for s in scenarios:
        for need in REQUIRED_DATABASES[s]:
            if need not in out:
                out.append(need)
    # the inverse reachability is built from the reachability
    for kind, arm in list(out):
        if kind == "inverse_reachability" and ("reachability", arm) not in out:
            out.insert(out.index((kind, arm)), ("reachability", arm))
    return out


def _store_path(db: Path, kind: str, name: str, robot) -> Path:
    from cocoa_db.generators import ik, inverse_reachability, reachability
    from cocoa_db.generators.grasp import grasp_store_name

    if kind == "ik":
        return ik.database_path(db, name)
    if kind == "reachability":
        return reachability.output_path(db, name)
    if kind == "inverse_reachability":
        return inverse_reachability.output_path(db, name)
    return db / grasp_store_name(_gripper_name(robot), name)


def _gripper_name(robot) -> str:
    ees = robot.srdf.end_effectors
    return ees[0].name if ees else "left_gripper"


def _small_config(kind: str, name: str, robot):
    cfgs = _small_configs()
    return cfgs[kind](name) if kind != "grasp" else cfgs["grasp"](name, _gripper_name(robot))


def _check_store(kind: str, name: str, path: Path, robot) -> None:
    """Open ``path`` as its reader would, checking format, version, robot hash (and for the
    inverse reachability: built from the reachability store beside it). Raises DatabaseError."""
    from cocoa_db import store
    from cocoa_db.errors import StaleDatabase

    if kind == "ik":
        arm = robot.manipulator(name)
        with store.open_store(path, format="cocoa-db/ik", format_version=1, robot_hash=arm.kinematics_hash()):
            return
    if kind == "reachability":
        from cocoa_db.generators import reachability as gen

        with store.open_store(path, format=gen.FORMAT, format_version=gen.FORMAT_VERSION,
                              robot_hash=gen.robot_hash(robot.manipulator(name))):
            return
    if kind == "inverse_reachability":
        from cocoa_db.generators import reachability as reach_gen
        from cocoa_db.query.reachability import InverseReachabilityMap

        InverseReachabilityMap.load(path, robot=robot, manipulator=name)
        reach = reach_gen.output_path(path.parent, name)
        with store.open_store(path, verify=False) as s:
            want = s.config.get("reachability_checksum")
        if reach.is_file():
            with store.open_store(reach, verify=False) as r:
                if want is not None and r.attrs.get("checksum") != want:
                    raise StaleDatabase(f"{path} was built from another {reach.name} than the one beside it")
        return
    from cocoa_db.generators.grasp import grasp_hash, load_grasps
    from cocoa_db.gripper import Gripper
    from cocoa_db.objects import load_object

    load_grasps(path, robot_hash=grasp_hash(Gripper.from_robot(robot, _gripper_name(robot)), load_object(name)))


def _built_small(path: Path, config) -> bool:
    """Whether the store at ``path`` was built with ``config`` (so it may be rebuilt)."""
    from cocoa_db import store

    try:
        with store.open_store(path, verify=False) as s:
            stored = dict(s.config)
    except CocoaError:
        return True  # unreadable: nothing to keep
    want = json.loads(json.dumps(asdict(config)))
    return all(stored.get(k) == v for k, v in want.items())


def _build(kind: str, name: str, db: Path, robot, workers, progress: bool):
    cfg = _small_config(kind, name, robot)
    if kind == "ik":
        from cocoa_db.generators.ik import build_ik_database

        path, stats = build_ik_database(robot.manipulator(name), db, cfg, progress=progress)
        return path, {"samples": cfg.samples, "success": stats.success, "solver": stats.solver}
    if kind == "reachability":
        from cocoa_db.generators import reachability as gen

        rep = gen.build(cfg, db, robot=robot, workers=workers, progress=progress)
        return rep.path, {"xyz_delta_m": cfg.xyz_delta, "rotations": cfg.n_rotations, "reachable_poses": rep.poses_reachable}
    if kind == "inverse_reachability":
        from cocoa_db.generators import inverse_reachability as gen
        from cocoa_db.generators import reachability as reach_gen

        rep = gen.build(cfg, db, reachability=reach_gen.output_path(db, name), robot=robot, workers=workers,
                        progress=progress)
        return rep.path, {"classes": rep.classes, "members": rep.members}
    from cocoa_db.generators.grasp import build_grasp_database
    from cocoa_db.objects import load_object

    rep = build_grasp_database(load_object(name), cfg, db, robot=robot, workers=workers, progress=progress)
    return rep.path, {"grid_spacing_m": cfg.grid_spacing, "grasps": rep.n_force_closure, "tested": rep.n_tested}


def ensure_databases(scenarios, db_dir, *, robot=None, workers=None, progress: bool = True, log=None,
                     echo=None) -> list:
    """Build the small databases that ``scenarios`` (names) need and ``db_dir`` lacks (or holds
    stale copies of, built with the small settings). Returns ``[{store, built, seconds, ...}]``.
    ``log``: a :class:`~cocoa_db.query.scenario_report.StepLog` to record the builds in."""
    from cocoa_db.errors import StaleDatabase
    from cocoa_db.robot import load_robot

    robot = robot or load_robot()
    db = Path(db_dir)
    db.mkdir(parents=True, exist_ok=True)
    say = echo or (lambda msg: click.echo(msg, err=True))
    out = []
    for kind, name in _needs(scenarios):
        path = _store_path(db, kind, name, robot)
        why = "missing"
        if path.is_file():
            try:
                _check_store(kind, name, path, robot)
                out.append({"store": path.name, "built": False})
                continue
            except DatabaseError as exc:
                if not _built_small(path, _small_config(kind, name, robot)):
                    raise StaleDatabase(f"{exc} (it was not built with the scenario's small settings, so it is left "
                                        f"alone: rebuild it, or give --db another folder)") from None
                why = f"stale ({type(exc).__name__})"
        say(f"building {path.name} ({why}; small settings) ...")
        t = time.perf_counter()
        built, info = _build(kind, name, db, robot, workers, progress)
        dt = time.perf_counter() - t
        say(f"built {Path(built).name} in {dt:.1f} s")
        rec = {"store": Path(built).name, "built": True, "reason": why, "seconds": round(dt, 2), **info}
        out.append(rec)
        if log is not None:
            log.add("build", f"{Path(built).name} ({why})", dt, **info)
    return out


def _run(name: str, seed: int, db_dir, out_dir, snapshots: bool, cycle_time: float, workers, quiet: bool):
    from cocoa_db.query.scenario_exec import ExecutionConfig
    from cocoa_db.query.scenario_report import StepLog
    from cocoa_db.query.scenarios import ScenarioConfig, run_scenario
    from cocoa_db.robot import load_robot

    robot = load_robot()
    log = StepLog(echo=None if quiet else print)
    t = time.perf_counter()
    builds = ensure_databases([name], db_dir, robot=robot, workers=workers, progress=not quiet, log=log,
                              echo=(lambda m: None) if quiet else None)
    build_s = time.perf_counter() - t
    cfg = ScenarioConfig(seed=seed, snapshots=snapshots, execution=ExecutionConfig(cycle_time=cycle_time),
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
    f = click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")(f)
    f = click.option("--workers", type=int, default=None, help="Worker processes for database builds (default: all CPUs).")(f)
    f = click.option("--cycle-time", type=float, default=0.001, show_default=True,
                     help="Controller cycle, s (1 kHz as in the thesis; 0.005 simulates 5x fewer cycles).")(f)
    f = click.option("--no-snapshots", is_flag=True, help="Write no PNG snapshots.")(f)
    f = click.option("-o", "--out", "out_dir", default=None, type=click.Path(file_okay=False),
                     help="Folder for the PNG snapshots and report.json (default: scenario-out/NAME).")(f)
    f = click.option("--db", "db_dir", default="db-small", show_default=True, type=click.Path(file_okay=False),
                     help="Folder of the databases; missing small ones are built there first.")(f)
    f = click.option("--seed", default=0, show_default=True, type=int,
                     help="Random seed (mug places, planner seeds; not 0: a jitter of the object's pose).")(f)
    return f


@click.group()
def scenario():
    """The three scenarios of thesis Chapter 5, end to end on the simulated controller."""


def _command(name: str, doc: str):
    @scenario.command(name, help=doc)
    @_options
    def cmd(seed, db_dir, out_dir, no_snapshots, cycle_time, workers, as_json, quiet):
        if seed < 0:
            raise InvalidInput(f"--seed must be >= 0, got {seed}")
        if not cycle_time > 0:
            raise InvalidInput(f"--cycle-time must be > 0 s, got {cycle_time}")
        out = Path(out_dir) if out_dir is not None else Path("scenario-out") / name
        rep = _run(name, seed, db_dir, out, not no_snapshots, cycle_time, workers, quiet)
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

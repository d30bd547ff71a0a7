"""Build the small databases a caller needs and a folder lacks (the scenarios and the demo).

The small settings (:func:`small_config`) are coarse so that a fresh clone builds them in about
a minute on two cores: IKTest on 2,000 samples, reachability on 0.1 m voxels and 72 rotations,
inverse reachability from it, grasps on a 0.02-0.03 m approach-ray grid without robustness
sampling, arm roadmaps of 1,500 samples (:func:`small_roadmap_config`). A store that exists is used as it is; one that is stale (the robot model or the
object library changed) is rebuilt when it was built with these small settings, and reported
otherwise (a full-size database is never overwritten).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from cocoa_db import stores
from cocoa_db.errors import CocoaError, DatabaseError, InvalidInput, StaleDatabase
from cocoa_db.stores import roadmap as roadmap_store

#: the kinds of database :func:`build_missing` builds; each is needed as ``(kind, name)`` with
#: ``name`` an arm (SRDF group), or for ``"grasp"`` an object of the library
KINDS = ("ik", "reachability", "inverse_reachability", "grasp", "roadmap")


def small_grasp_config(kind: str, gripper: str = "left_gripper"):
    """The small grasp database settings: approach rays every 0.03 m (0.02 m for thin objects such
    as the knife, which a coarser grid barely hits), both standoffs for the knife, no robustness
    re-simulation (grasps ranked by epsilon)."""
    from cocoa_db.generators.grasp import GraspConfig

    thin = kind == "knife"
    return GraspConfig(gripper=gripper, grid_spacing=0.02 if thin else 0.03, robust_samples=0,
                       standoffs=(0.0, 0.025) if thin else (0.0,))


def small_roadmap_config(manipulator: str):
    """The small roadmap settings: 1,500 samples (about 950 nodes on CoCoA, ~10 s on two cores)
    and the default neighbours; the query falls back to RRTConnect where it has no clear path."""
    from cocoa_db.generators.roadmap import RoadmapConfig

    return RoadmapConfig(manipulator=manipulator, samples=1500)


def small_config(kind: str, name: str, robot):
    """The small settings of database ``kind`` for the arm (or grasp object) ``name``."""
    from cocoa_db.generators.ik import IKBuildConfig
    from cocoa_db.generators.inverse_reachability import InverseReachabilityConfig
    from cocoa_db.generators.reachability import ReachabilityConfig

    if kind == "ik":
        return IKBuildConfig(manipulator=name, samples=2000, seed=0)
    if kind == "reachability":
        return ReachabilityConfig(manipulator=name, xyz_delta=0.1, rotation_level=0)
    if kind == "inverse_reachability":
        return InverseReachabilityConfig(manipulator=name)
    if kind == "roadmap":
        return small_roadmap_config(name)
    return small_grasp_config(name, _gripper_name(robot))


def _gripper_name(robot) -> str:
    ees = robot.srdf.end_effectors
    return ees[0].name if ees else "left_gripper"


def store_path(db_dir, kind: str, name: str, robot) -> Path:
    """Where database ``kind`` of ``name`` lives in ``db_dir``."""
    if kind == "grasp":
        return stores.grasp.path(db_dir, _gripper_name(robot), name)
    if kind == "roadmap":
        return roadmap_store.path(db_dir, name)
    return {"ik": stores.ik, "reachability": stores.reachability,
            "inverse_reachability": stores.inverse_reachability}[kind].path(db_dir, name)


def _check_store(kind: str, name: str, path: Path, robot) -> None:
    """Open ``path`` with its reader, checking format, version and hash (and for the inverse
    reachability: built from the reachability store beside it). Raises DatabaseError."""
    if kind == "ik":
        stores.ik.open(path, robot.manipulator(name))
    elif kind == "reachability":
        stores.reachability.open(path, arm=robot.manipulator(name), poses=False)
    elif kind == "roadmap":
        roadmap_store.open(path, robot, name)
    elif kind == "inverse_reachability":
        want = stores.inverse_reachability.open(path, robot=robot, manipulator=name).config.get("reachability_checksum")
        reach = stores.reachability.path(path.parent, name)
        if reach.is_file():
            with stores.open_store(reach, verify=False) as r:
                if want is not None and r.attrs.get("checksum") != want:
                    raise StaleDatabase(f"{path} was built from another {reach.name} than the one beside it")
    else:
        from cocoa_db.gripper import Gripper
        from cocoa_db.objects import load_object

        gripper = Gripper.from_robot(robot, _gripper_name(robot))
        stores.grasp.open(path, expected_hash=stores.grasp.gripper_object_hash(gripper, load_object(name)))


def _built_small(path: Path, config) -> bool:
    """Whether the store at ``path`` was built with ``config`` (so it may be rebuilt)."""
    try:
        with stores.open_store(path, verify=False) as s:
            stored = dict(s.config)
    except CocoaError:
        return True  # unreadable: nothing to keep
    want = json.loads(json.dumps(asdict(config)))
    return all(stored.get(k) == v for k, v in want.items())


def _build(kind: str, name: str, db: Path, robot, workers, progress: bool):
    """Build one small database; returns its :class:`~cocoa_db.generators.BuildReport` and a
    summary of it (dict)."""
    cfg = small_config(kind, name, robot)
    if kind == "ik":
        from cocoa_db.generators import ik

        rep = ik.build(cfg, db, robot=robot, progress=progress)
        return rep, {"samples": cfg.samples, "success": rep.details.success, "solver": rep.details.solver}
    if kind == "reachability":
        from cocoa_db.generators import reachability

        rep = reachability.build(cfg, db, robot=robot, workers=workers, progress=progress)
        return rep, {"xyz_delta_m": cfg.xyz_delta, "rotations": cfg.n_rotations,
                     "reachable_poses": rep.counts["poses_reachable"]}
    if kind == "inverse_reachability":
        from cocoa_db.generators import inverse_reachability

        rep = inverse_reachability.build(cfg, db, reachability=stores.reachability.path(db, name), robot=robot,
                                         workers=workers, progress=progress)
        return rep, {"classes": rep.counts["classes"], "members": rep.counts["members"]}
    if kind == "roadmap":
        from cocoa_db.generators import roadmap

        rep = roadmap.build(cfg, db, robot=robot, workers=workers, progress=progress)
        return rep, {"samples": cfg.samples, "nodes": rep.counts["nodes"], "edges": rep.counts["edges"]}
    from cocoa_db.generators import grasp
    from cocoa_db.objects import load_object

    rep = grasp.build(cfg, db, obj=load_object(name), robot=robot, workers=workers, progress=progress)
    return rep, {"grid_spacing_m": cfg.grid_spacing, "grasps": rep.counts["force_closure"],
                 "tested": rep.counts["tested"]}


def with_dependencies(required) -> list:
    """``required`` ``[(kind, name), ...]`` without repeats, each inverse reachability preceded by
    the reachability it is built from."""
    out = []
    for need in required:
        kind = need[0]
        if kind not in KINDS:
            raise InvalidInput(f"database kind must be one of {list(KINDS)}, got {kind!r}")
        if kind == "inverse_reachability" and ("reachability", need[1]) not in out:
            out.append(("reachability", need[1]))
        if tuple(need) not in out:
            out.append(tuple(need))
    return out


def build_missing(robot, db_dir, required, *, workers=None, progress: bool = True, echo=None,
                  on_built=None) -> list:
    """Build the small databases of ``required`` (``[(kind, name), ...]``, see :data:`KINDS`) that
    ``db_dir`` lacks, or holds stale copies of built with the small settings (a stale store built
    otherwise raises :class:`~cocoa_db.errors.StaleDatabase`). Returns one record per database,
    ``{store, built, reason, seconds, ...}``. ``echo(msg)``: progress messages;
    ``on_built(record)``: called after each build."""
    db = Path(db_dir)
    db.mkdir(parents=True, exist_ok=True)
    say = echo or (lambda msg: None)
    out = []
    for kind, name in with_dependencies(required):
        path = store_path(db, kind, name, robot)
        why = "missing"
        if path.is_file():
            try:
                _check_store(kind, name, path, robot)
                out.append({"store": path.name, "built": False})
                continue
            except DatabaseError as exc:
                if not _built_small(path, small_config(kind, name, robot)):
                    raise StaleDatabase(f"{exc} (it was not built with the scenario's small settings, so it is left "
                                        f"alone: rebuild it, or give --db another folder)") from None
                why = f"stale ({type(exc).__name__})"
        say(f"building {path.name} ({why}; small settings) ...")
        t = time.perf_counter()
        rep, info = _build(kind, name, db, robot, workers, progress)
        dt = time.perf_counter() - t
        say(f"built {Path(rep.path).name} in {dt:.1f} s")
        record = {"store": Path(rep.path).name, "built": True, "reason": why, "seconds": round(dt, 2), **info}
        out.append(record)
        if on_built is not None:
            on_built(record)
    return out


__all__ = ["KINDS", "small_config", "small_grasp_config", "small_roadmap_config", "store_path", "with_dependencies", "build_missing"]

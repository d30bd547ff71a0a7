"""The inverse reachability database ``inverse_reachability.<manipulator>.h5`` (thesis Section 4.4).

Written by :mod:`cocoa_db.generators.inverse_reachability` (which documents every dataset);
read here, by :func:`open`. Poses are of the robot's root frame on the floor. Hash: the arm's
kinematics plus where the torso puts the arm's mount (:func:`mount_hash`); the store's config
also records the checksum of the reachability store it was built from.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.reach_geometry import TorsoModel, torso_model
from cocoa_db.stores.hdf5 import open_store

FORMAT = "cocoa-db/inverse-reachability"
FORMAT_VERSION = 1
MEMBER_COLUMNS = ["x", "y", "yaw", "z0", "weight"]
MEMBER_UNITS = ["m", "m", "rad", "m", "solutions"]


def path(db_dir, manipulator: str) -> Path:
    """``DB_DIR/inverse_reachability.<manipulator>.h5``."""
    return Path(db_dir) / f"inverse_reachability.{manipulator}.h5"


def mount_hash(arm, torso: TorsoModel) -> str:
    """The hash an inverse-reachability store is checked against: the arm's kinematics plus
    where the torso puts its mount."""
    h = hashlib.sha256(arm.kinematics_hash().encode())
    for a in (torso.R, torso.p0, torso.d, np.array([torso.lo, torso.hi])):
        h.update(np.round(np.asarray(a, dtype=float), 9).tobytes())
    return h.hexdigest()[:16]


def expected_hash(robot, manipulator: str, config: dict) -> str:
    """The hash a store of ``manipulator`` should have for ``robot`` (``cocoa-db verify --robot``)."""
    if manipulator not in robot.manipulator_names:
        raise InvalidInput(f"the store is for {manipulator!r}, which is not an arm of the robot {list(robot.manipulator_names)}")
    arm = robot.manipulator(manipulator)
    return mount_hash(arm, torso_model(robot, arm, config.get("torso_joint", robot.torso_joint)))


def rebuild_command(manipulator: str, db_dir="DIR") -> str:
    return f"cocoa-db build inverse-reachability --manipulator {manipulator} --out {db_dir}"


@dataclass
class InverseReachabilityTable:
    """The datasets of an inverse reachability store (``Nm`` members, ``C`` classes, ``R`` rotations)."""

    path: Path
    manipulator: str
    attrs: dict                  #: root attributes (decoded)
    config: dict                 #: the build's InverseReachabilityConfig (+ reachability_checksum), as stored
    torso: TorsoModel            #: how the torso moves the arm's mount
    members: np.ndarray          #: (Nm, 5) [x y yaw z0 weight], by class then weight (best first)
    member_rotation: np.ndarray  #: (Nm,) int64 index into ``rotations``
    class_offsets: np.ndarray    #: (C + 1,) member ranges
    class_height_bin: np.ndarray  #: (C,)
    class_tilt_bin: np.ndarray   #: (C,)
    class_rotation: np.ndarray   #: (C,) int64 reference rotation index
    rotations: np.ndarray        #: (R, 4) tool rotations in the root frame [qx qy qz qw]
    rotation_tilt_bin: np.ndarray  #: (R,) int64
    tilt_ring_offsets: np.ndarray  #: (rings + 1,) first tilt bin of each ring


def _torso(attrs: dict) -> TorsoModel:
    t = attrs["torso"]
    return TorsoModel(t["joint"], float(t["range_m"][0]), float(t["range_m"][1]), np.array(t["R_base_mount"]),
                      np.array(t["p_base_mount_at_lo_m"]), np.array(t["direction"]))


def open(path, *, robot=None, manipulator: str | None = None, verify: bool = True) -> InverseReachabilityTable:
    """Read the inverse reachability store ``path``; with ``robot`` refuse one built for another
    arm kinematics or torso (:func:`mount_hash`), with ``manipulator`` one of another arm."""
    path = Path(path)
    expected = None
    if robot is not None:
        with open_store(path, format=FORMAT, format_version=FORMAT_VERSION, verify=False) as head:
            name = manipulator or head.manipulator
            config = dict(head.config)
        if name not in robot.manipulator_names:
            raise InvalidInput(f"manipulator must be one of {list(robot.manipulator_names)}, got {name!r}")
        expected = expected_hash(robot, name, config)
    with open_store(path, format=FORMAT, format_version=FORMAT_VERSION, robot_hash=expected, verify=verify) as s:
        if manipulator is not None and s.manipulator != manipulator:
            raise InvalidInput(f"{path} is the inverse reachability of {s.manipulator!r}, not of {manipulator!r}")
        return InverseReachabilityTable(
            path=s.path, manipulator=s.manipulator, attrs=s.attrs, config=s.config, torso=_torso(s.attrs),
            members=s["members"], member_rotation=s["member_rotation"].astype(np.int64),
            class_offsets=s["class_offsets"], class_height_bin=s["class_height_bin"],
            class_tilt_bin=s["class_tilt_bin"], class_rotation=s["class_rotation"].astype(np.int64),
            rotations=s["rotations"], rotation_tilt_bin=s["rotation_tilt_bin"].astype(np.int64),
            tilt_ring_offsets=s["tilt_ring_offsets"])


__all__ = ["FORMAT", "FORMAT_VERSION", "MEMBER_COLUMNS", "MEMBER_UNITS", "path", "mount_hash", "expected_hash",
           "rebuild_command", "InverseReachabilityTable", "open"]

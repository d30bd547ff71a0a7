"""The kinematic reachability database ``reachability.<manipulator>.h5`` (thesis Section 4.4).

Written by :mod:`cocoa_db.generators.reachability` (which documents every dataset); read here,
by :func:`open`. All poses are in the arm's base (mount) frame, ``T_base_tool``. Hash: the
chain's kinematics and joint limits (``arm.kinematics_hash()``); a store counted with
self-collision tables also records their digest in its ``self_collision`` attribute.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.stores.hdf5 import open_store
# A reachability store depends on the chain's kinematics and limits, as an IK store does.
from cocoa_db.stores.ik import expected_hash, kinematics_hash  # noqa: F401 (part of this module's API)

FORMAT = "cocoa-db/reachability"
FORMAT_VERSION = 1
STATS_COLUMNS = ["x", "y", "z", "qx", "qy", "qz", "qw", "count"]
STATS_UNITS = ["m", "m", "m", "1", "1", "1", "1", "1"]


def path(db_dir, manipulator: str) -> Path:
    """``DB_DIR/reachability.<manipulator>.h5``."""
    return Path(db_dir) / f"reachability.{manipulator}.h5"


def rebuild_command(manipulator: str, db_dir="DIR", *, xyz_delta: float | None = None,
                    rotation_level: int | None = None, robot=None) -> str:
    """The command that builds the store (with the grid options when given, and the options
    naming ``robot`` unless it is the built-in CoCoA), shell-quoted."""
    import shlex

    cmd = f"cocoa-db build reachability --manipulator {shlex.quote(manipulator)} --out {shlex.quote(str(db_dir))}"
    if xyz_delta is not None:
        cmd += f" --xyz-delta {xyz_delta:g}"
    if rotation_level is not None:
        cmd += f" --rotation-level {rotation_level}"
    extra = robot.cli_args() if robot is not None else ""
    return f"{cmd} {extra}" if extra else cmd


@dataclass
class ReachabilityTable:
    """The datasets of a reachability store (``K`` grid points per axis, ``R`` rotations, ``V``
    voxels given to IK, ``M`` reachable poses), base frame."""

    path: Path
    manipulator: str
    attrs: dict                  #: root attributes (decoded)
    config: dict                 #: the build's ReachabilityConfig, as stored
    checksum: str                #: the store's checksum (an inverse reachability records what it was built from)
    origin: np.ndarray           #: (3,) m, centre of voxel (0, 0, 0)
    delta: float                 #: m, voxel size
    shape: tuple                 #: (K, K, K)
    reachability: np.ndarray     #: (K, K, K) fraction of rotations with >= 1 solution
    density: np.ndarray          #: (K, K, K) mean solution count per rotation
    manipulability: np.ndarray   #: (K, K, K)
    rotations: np.ndarray        #: (R, 4) [qx qy qz qw]
    voxel_index: np.ndarray      #: (V,) ascending flat (C-order) voxel indices
    voxel_counts: np.ndarray     #: (V, R) solution counts
    stats: np.ndarray            #: (M, 8) [x y z qx qy qz qw count] every reachable pose ((0, 8) if not read)
    reach_bound_m: float | None = None  #: m, the workspace bound about the first joint the grid used (None: older store)
    store: object = None         #: the open store of a lazy table (its grids None until :meth:`grid` reads them)

    def grid(self, name: str) -> np.ndarray:
        """``reachability``, ``density`` or ``manipulability`` ``(K, K, K)``, read now if the table is lazy."""
        if getattr(self, name) is None:
            setattr(self, name, self.store[name])
        return getattr(self, name)


def open(path, *, arm=None, verify: bool = True, poses: bool = True, lazy: bool = False) -> ReachabilityTable:
    """Read the reachability store ``path``; with ``arm`` refuse one built for other kinematics
    or another arm. ``poses=False`` leaves ``stats`` empty (the inverse-reachability workers
    need only the voxel counts); ``verify=False`` checks each dataset as it is read.
    ``lazy=True`` (implies ``verify=False``): ``voxel_counts`` is a
    :class:`~cocoa_db.stores.hdf5.RowReader` over the store, kept open, that reads the rows a
    look-up needs (checked by the chunks' Fletcher-32), the three grids are read when first
    used (:meth:`ReachabilityTable.grid`), and ``stats`` is not read."""
    path = Path(path)
    manipulator = None if arm is None else arm.name
    s = open_store(path, format=FORMAT, format_version=FORMAT_VERSION,
                   robot_hash=None if arm is None else kinematics_hash(arm), verify=verify and not lazy)
    try:
        if manipulator is not None and s.manipulator != manipulator:
            raise InvalidInput(f"{path} is the reachability of {s.manipulator!r}, not of {manipulator!r}")
        return _table(s, poses and not lazy, lazy)
    finally:
        if not lazy:
            s.close()


def _table(s, poses: bool, lazy: bool) -> ReachabilityTable:
    return ReachabilityTable(
        path=s.path, manipulator=s.manipulator, attrs=s.attrs, config=s.config, checksum=s.attrs["checksum"],
        origin=s["grid_origin"], delta=float(s["grid_delta"]), shape=tuple(int(k) for k in s["grid_shape"]),
        reachability=None if lazy else s["reachability"], density=None if lazy else s["density"],
        manipulability=None if lazy else s["manipulability"],
        rotations=s["rotations"], voxel_index=s["voxel_index"],
        voxel_counts=s.rows("voxel_counts") if lazy else s["voxel_counts"],
        stats=s["reachability_stats"] if poses else np.zeros((0, 8)), reach_bound_m=s.attrs.get("reach_bound_m"),
        store=s if lazy else None)


__all__ = ["FORMAT", "FORMAT_VERSION", "STATS_COLUMNS", "STATS_UNITS", "path", "kinematics_hash", "expected_hash",
           "rebuild_command", "ReachabilityTable", "open"]

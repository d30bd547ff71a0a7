"""The IK database ``ik.<manipulator>.h5`` (thesis Section 4.2): the solver chosen for an arm,
its extracted structure, free joint and increment, and IKTest statistics.

Written by :mod:`cocoa_db.generators.ik`; read here, by :func:`open`. Hash: the chain's
kinematics and joint limits (``arm.kinematics_hash()``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.stores.hdf5 import open_store

FORMAT = "cocoa-db/ik"
FORMAT_VERSION = 1


def path(db_dir, manipulator: str) -> Path:
    """``DB_DIR/ik.<manipulator>.h5``."""
    return Path(db_dir) / f"ik.{manipulator}.h5"


def kinematics_hash(arm) -> str:
    """The hash an IK store is checked against: the chain's kinematics and joint limits."""
    return arm.kinematics_hash()


def expected_hash(robot, manipulator: str, config: dict) -> str:
    """The hash a store of ``manipulator`` should have for ``robot`` (``cocoa-db verify --robot``)."""
    if manipulator not in robot.manipulator_names:
        raise InvalidInput(f"the store is for {manipulator!r}, which is not an arm of the robot {list(robot.manipulator_names)}")
    return kinematics_hash(robot.manipulator(manipulator))


def rebuild_command(manipulator: str, db_dir="DIR") -> str:
    return f"cocoa-db build ik --manipulator {manipulator} --out {db_dir}"


@dataclass
class IKTable:
    """A loaded ``ik.<manip>.h5``: the solver it describes and its IKTest statistics."""

    path: Path
    manipulator: str
    solver_kind: str            #: "analytic" or "numeric"
    config: dict                #: the build's IKBuildConfig, as stored
    structure: dict | None      #: the analytic solver's structure summary (None: numeric)
    stats: dict                 #: IKTest statistics (IKTestStats fields)
    free_grid: np.ndarray       #: (G,) rad, the free joint's values

    def solver(self, arm, **options):
        """The IK solver of ``arm`` this database was built with (``options`` override the stored ones)."""
        from cocoa_db.ik import make_solver

        opts = {k: self.config[k] for k in ("ik_type", "free_inc") if k in self.config}
        if self.solver_kind == "analytic" and "free_index" in self.config:
            opts["free_index"] = self.config["free_index"]
        opts.update(options)
        return make_solver(arm, kind=self.solver_kind, **opts)


def open(path, arm, *, verify: bool = True) -> IKTable:
    """Read the IK store ``path`` of ``arm``; one built for other kinematics or limits raises
    :class:`~cocoa_db.errors.StaleDatabase` naming the rebuild command."""
    path = Path(path)
    with open_store(path, format=FORMAT, format_version=FORMAT_VERSION, robot_hash=kinematics_hash(arm),
                    rebuild_command=rebuild_command(arm.name, path.parent), verify=verify) as s:
        a = s.attrs
        return IKTable(path, s.manipulator, a.get("solver", "auto"), dict(s.config), a.get("structure"),
                       a.get("iktest", {}), np.asarray(s["free_grid"]))


__all__ = ["FORMAT", "FORMAT_VERSION", "path", "kinematics_hash", "expected_hash", "rebuild_command", "IKTable", "open"]

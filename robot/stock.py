"""Stock robots from the ``example-robot-data`` package (a test and benchmark extra): where its
files are, the UR5 and Franka Panda arms loaded by :func:`cocoa_db.robot.load_robot` from the
package's own files, and the EAIK peer (the IK tests' and benchmark's oracle) built from the same URDF.

The Panda is read with its stock URDF and SRDF (group ``arm``, tool ``panda_hand_tcp``). The
stock UR5 SRDF has no groups, so its SRDF is written by :func:`cocoa_db.robot.setup.setup_srdf`
(as ``cocoa-db robot setup`` does; few collision samples: IK does not use them).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from cocoa_db.errors import RobotModelError

#: arm -> (URDF, SRDF inside example-robot-data's robots/; None: written by robot setup)
STOCK_ARMS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None),
    "panda": ("panda_description/urdf/panda.urdf", "panda_description/srdf/panda.srdf"),
}


def robots_dir() -> Path:
    """example-robot-data's ``robots/`` folder; RobotModelError when the package is missing."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise RobotModelError("the example-robot-data package is not installed (pip install example-robot-data)") from None
    d = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))
    if not d.is_dir():
        raise RobotModelError(f"example-robot-data's robots folder {str(d)!r} does not exist")
    return d


def stock_urdf(name: str, out_dir) -> tuple[Path, Path]:
    """The stock URDF and an SRDF with the group ``arm`` (the stock one, or for the UR5 one
    written into ``out_dir`` by ``robot setup``)."""
    if name not in STOCK_ARMS:
        raise RobotModelError(f"stock arm {name!r} is not known; allowed: {sorted(STOCK_ARMS)}")
    urdf_rel, srdf_rel = STOCK_ARMS[name]
    root = robots_dir()
    urdf = root / urdf_rel
    if srdf_rel is not None:
        return urdf, root / srdf_rel
    from cocoa_db.robot.setup import setup_srdf

    srdf = Path(out_dir) / f"{name}.srdf"
    if not srdf.is_file():
        setup_srdf(urdf, srdf, samples=200)
    return urdf, srdf


def stock_arm(name: str, out_dir):
    """The manipulator ``arm`` of a stock robot, through :func:`cocoa_db.robot.load_robot`."""
    from cocoa_db.robot import load_robot

    return load_robot(*stock_urdf(name, out_dir)).manipulator("arm")


class EaikPeer:
    """EAIK (``eaik`` package) on the same URDF, in the manipulator's base and tool frames.

    EAIK reads every actuated URDF joint, so the Panda's finger joints are made fixed in its
    copy; a 7-joint arm is solved with one joint locked (EAIK's ``fixed_axes``), one EAIK robot
    per locked value (cached). ``solve(T, free_value)`` returns the exact solutions ``(k, n)``:
    EAIK's least-squares answers dropped, the rest checked by our FK to ``tol``.
    """

    def __init__(self, arm, urdf: Path, free_index: int | None = None, tol: float = 1e-8):
        self.arm, self.free_index, self.tol = arm, free_index, tol
        # a copy of its own (the stock URDF lives in site-packages), removed with the peer
        self._tmp = tempfile.TemporaryDirectory(prefix="eaik_")
        self._urdf = Path(self._tmp.name) / (urdf.stem + "_eaik.urdf")
        self._urdf.write_text(urdf.read_text().replace('type="prismatic"', 'type="fixed"'))
        self._robots: dict = {}

    def robot(self, free_value: float = 0.0):
        """``(eaik robot, B)`` with EAIK's tool frame = ours @ B."""
        from eaik.IK_URDF import UrdfRobot

        key = round(float(free_value), 15)
        if key not in self._robots:
            q0 = np.zeros(self.arm.dof)
            if self.free_index is None:
                rob = UrdfRobot(str(self._urdf))
            else:
                rob = UrdfRobot(str(self._urdf), [(self.free_index, float(free_value))])
                q0[self.free_index] = free_value
            B = np.linalg.inv(self.arm.fk(q0)) @ rob.fwdKin(q0 if self.free_index is not None else q0)
            self._robots = {key: (rob, B)} if len(self._robots) > 64 else {**self._robots, key: (rob, B)}
        return self._robots[key]

    def solve(self, T_base_tool: np.ndarray, free_value: float = 0.0) -> np.ndarray:
        rob, B = self.robot(free_value)
        sol = rob.IK(T_base_tool @ B)
        if sol.num_solutions() == 0:
            return np.zeros((0, self.arm.dof))
        Q = np.asarray(sol.Q)[~np.asarray(sol.is_LS, dtype=bool)]
        if len(Q) == 0:
            return Q.reshape(0, self.arm.dof)
        err = np.abs(self.arm.fk(Q) - T_base_tool).max(axis=(1, 2))
        return Q[err <= self.tol]

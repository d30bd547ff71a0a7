"""Stock arms from the ``example-robot-data`` package (UR5, Franka Panda) as manipulators, for
the IK tests and benchmark, and the EAIK peer built from the same URDF.

A stop-gap until :func:`cocoa_db.robot.load_robot` loads these robots itself (issue 16): their
URDFs name meshes as ``package://example-robot-data/...`` (which the loader does not resolve)
and their SRDFs have no groups. So the URDF is copied with those URIs made absolute, next to an
SRDF holding one group ``arm`` (a chain from the base link to the flange), and loaded through
the public ``load_robot(urdf, srdf)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cocoa_db.errors import RobotModelError

#: arm -> (URDF inside example-robot-data's robots/, base link, tip link)
STOCK_ARMS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "base_link", "tool0"),
    "panda": ("panda_description/urdf/panda.urdf", "panda_link0", "panda_link8"),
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
    """Write ``<name>.urdf`` (mesh URIs absolute) and ``<name>.srdf`` (group ``arm``) into
    ``out_dir``; returns their paths."""
    if name not in STOCK_ARMS:
        raise RobotModelError(f"stock arm {name!r} is not known; allowed: {sorted(STOCK_ARMS)}")
    rel, base, tip = STOCK_ARMS[name]
    root = robots_dir()
    text = (root / rel).read_text().replace("package://example-robot-data/robots/", f"{root}/")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    urdf, srdf = out / f"{name}.urdf", out / f"{name}.srdf"
    urdf.write_text(text)
    srdf.write_text(f'<robot name="{name}"><group name="arm"><chain base_link="{base}" tip_link="{tip}"/></group></robot>')
    return urdf, srdf


def stock_arm(name: str, out_dir):
    """The manipulator ``arm`` of a stock robot (see the module docstring)."""
    from cocoa_db.robot import load_robot

    urdf, srdf = stock_urdf(name, out_dir)
    return load_robot(urdf, srdf).manipulator("arm")


class EaikPeer:
    """EAIK (``eaik`` package) on the same URDF, in the manipulator's base and tool frames.

    EAIK reads every actuated URDF joint, so the Panda's finger joints are made fixed in its
    copy; a 7-joint arm is solved with one joint locked (EAIK's ``fixed_axes``), one EAIK robot
    per locked value (cached). ``solve(T, free_value)`` returns the exact solutions ``(k, n)``:
    EAIK's least-squares answers dropped, the rest checked by our FK to ``tol``.
    """

    def __init__(self, arm, urdf: Path, free_index: int | None = None, tol: float = 1e-8):
        self.arm, self.free_index, self.tol = arm, free_index, tol
        self._urdf = urdf.with_name(urdf.stem + "_eaik.urdf")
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

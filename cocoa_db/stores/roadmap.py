"""The arm roadmap database ``roadmap.<manipulator>.h5``: a graph of one arm's configurations
free of the robot's own body, scene-independent, with the arm's named postures (the SRDF's
``tuck`` and ``home``) among its nodes.

Written by :mod:`cocoa_db.generators.roadmap`; read here, by :func:`open`, and searched lazily
against the scene by :mod:`cocoa_db.query.arm_motion`. The rest of the robot stands in
:func:`rest_configuration` while the nodes and edges are checked. Hash (:func:`roadmap_hash`):
the arm's kinematics and limits, the robot's collision geometry and enabled pairs, and that
rest configuration.

Datasets: ``nodes (N, n)`` rad, the named postures first; ``edges (E, 2)`` int32 node indices
(i < j), each a straight joint-space motion free of the robot's body at the build's
``edge_resolution``; ``edge_length (E,)`` rad (Euclidean). Attributes: ``postures`` (name ->
node index), ``q_rest`` (the rest configuration, rad), ``components`` (sizes of the graph's
connected components, largest first), ``posture_component`` (the component size of each
posture's node).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput, StaleDatabase
from cocoa_db.stores.hdf5 import open_store

FORMAT = "cocoa-db/roadmap"
FORMAT_VERSION = 1


def path(db_dir, manipulator: str) -> Path:
    """``DB_DIR/roadmap.<manipulator>.h5``."""
    return Path(db_dir) / f"roadmap.{manipulator}.h5"


def rest_configuration(robot, manipulator: str) -> np.ndarray:
    """``(nv,)`` the rest of the robot while the roadmap of ``manipulator`` is built: the
    robot's driving posture with every other group tucked
    (:meth:`~cocoa_db.robot.RobotModel.driving_configuration`); the arm's own joints are
    overwritten by each node."""
    return robot.driving_configuration(except_group=manipulator)


def postures(robot, manipulator: str) -> dict:
    """The arm's named postures ``{name: (n,) rad}`` from the SRDF's group states of the arm
    (CoCoA: ``home`` and ``tuck``), within the joint limits, in the SRDF's order."""
    arm = robot.manipulator(manipulator)
    out = {}
    for (group, state), values in robot.srdf.group_states.items():
        if group != manipulator:
            continue
        q = np.array(robot.q_home, dtype=float)[list(arm.indices)]
        for i, j in enumerate(arm.joint_names):
            if j in values:
                q[i] = float(values[j])
        out[state] = np.clip(q, arm.lower, arm.upper)
    return out


def roadmap_hash(robot, manipulator: str) -> str:
    """The hash a roadmap store is checked against (module docstring)."""
    arm = robot.manipulator(manipulator)
    h = hashlib.sha256(arm.kinematics_hash().encode())
    h.update(robot.geometry_hash().encode())
    h.update(np.round(rest_configuration(robot, manipulator), 9).tobytes())
    return h.hexdigest()[:16]


def expected_hash(robot, manipulator: str, config: dict) -> str:
    """The hash a store of ``manipulator`` should have for ``robot`` (``cocoa-db verify --robot``)."""
    if manipulator not in robot.manipulator_names:
        raise InvalidInput(f"the store is for {manipulator!r}, which is not an arm of the robot {list(robot.manipulator_names)}")
    return roadmap_hash(robot, manipulator)


def rebuild_command(manipulator: str, db_dir="DIR") -> str:
    return f"cocoa-db build roadmap --manipulator {manipulator} --out {db_dir}"


@dataclass
class RoadmapTable:
    """A loaded ``roadmap.<manip>.h5`` (``N`` nodes of ``n`` joints, ``E`` edges)."""

    path: Path
    manipulator: str
    checksum: str                #: the store's checksum (a query cache key)
    config: dict                 #: the build's RoadmapConfig, as stored
    nodes: np.ndarray            #: (N, n) rad
    edges: np.ndarray            #: (E, 2) int32, i < j
    edge_length: np.ndarray      #: (E,) rad
    postures: dict               #: name -> node index
    q_rest: np.ndarray           #: (nv,) rad, the rest of the robot at build time
    components: list             #: component sizes, largest first

    def __len__(self) -> int:
        return len(self.nodes)


def open(path, robot=None, manipulator: str | None = None, *, verify: bool = True) -> RoadmapTable:
    """Read the roadmap store ``path``. With ``robot`` and ``manipulator`` the hash is checked
    (:class:`~cocoa_db.errors.StaleDatabase` naming the rebuild command for another robot model)."""
    path = Path(path)
    want = None
    if robot is not None:
        if manipulator is None:
            raise InvalidInput("open(path, robot, manipulator): give the manipulator with the robot")
        want = expected_hash(robot, manipulator, {})
    cmd = rebuild_command(manipulator or "ARM", path.parent)
    with open_store(path, format=FORMAT, format_version=FORMAT_VERSION, rebuild_command=cmd, verify=verify) as s:
        if manipulator is not None and s.manipulator != manipulator:
            raise InvalidInput(f"{path} is the roadmap of {s.manipulator!r}, not of {manipulator!r}")
        if want is not None and s.robot_hash != want:
            raise StaleDatabase(f"{path} was built for another robot model (robot hash {s.robot_hash}, the loaded robot "
                                f"has {want}): the kinematics, limits, collision geometry or rest posture changed; "
                                f"rebuild with: {cmd}")
        a = s.attrs
        return RoadmapTable(path=s.path, manipulator=s.manipulator, checksum=a["checksum"], config=dict(s.config),
                            nodes=np.asarray(s["nodes"], dtype=float), edges=np.asarray(s["edges"], dtype=np.int32),
                            edge_length=np.asarray(s["edge_length"], dtype=float),
                            postures={k: int(v) for k, v in a.get("postures", {}).items()},
                            q_rest=np.asarray(a.get("q_rest", []), dtype=float), components=list(a.get("components", [])))


__all__ = ["FORMAT", "FORMAT_VERSION", "path", "rest_configuration", "postures", "roadmap_hash",
           "expected_hash", "rebuild_command", "RoadmapTable", "open"]

"""Geometry that the inverse-reachability generator, its store and its query share.

How the torso moves an arm's mount, and yaw alignment about the vertical. The generator
(``generators.inverse_reachability``), the store (``cocoa_db.stores.inverse_reachability``, whose
hash covers the torso) and the query (``query.reachability``) import it from here, so neither
side imports the other (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError


@dataclass(frozen=True)
class TorsoModel:
    """How the arm's mount moves in the root frame: ``T_base_mount(t) = [R, p0 + (t - lo) d]``."""

    joint: str           #: torso joint ("" if none)
    lo: float            #: m, lowest torso value
    hi: float            #: m, highest torso value
    R: np.ndarray        #: (3, 3) mount rotation in the root frame
    p0: np.ndarray       #: (3,) m, mount position at ``lo``
    d: np.ndarray        #: (3,) mount displacement per metre of torso

    def T_base_mount(self, t: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.p0 + (t - self.lo) * self.d
        return T

    def summary(self) -> dict:
        return {"joint": self.joint, "range_m": [self.lo, self.hi], "R_base_mount": self.R.tolist(),
                "p_base_mount_at_lo_m": self.p0.tolist(), "direction": self.d.tolist()}


def torso_model(robot, arm, torso_joint: str) -> TorsoModel:
    """Read the torso's effect on the arm's mount from the model (two torso values, checked at a third)."""
    q = np.array(robot.q_home, dtype=float)
    if not torso_joint:
        T = robot.frame_poses(q, [arm.base_frame])[0]
        return TorsoModel("", 0.0, 0.0, T[:3, :3].copy(), T[:3, 3].copy(), np.zeros(3))
    if torso_joint not in robot.active_joint_names:
        raise InvalidInput(f"torso_joint {torso_joint!r} is not an active joint of the robot "
                           f"(joints: {list(robot.active_joint_names)}); pass '' for a robot without one")
    k = robot.active_joint_names.index(torso_joint)
    if k in set(arm.indices.tolist()):
        raise InvalidInput(f"torso_joint {torso_joint!r} is a joint of the arm {arm.name!r}")
    lo, hi = float(robot.lower[k]), float(robot.upper[k])
    poses = []
    for t in (lo, hi, 0.5 * (lo + hi)):
        q[k] = t
        poses.append(robot.frame_poses(q, [arm.base_frame])[0])
    A, B, C = poses
    if hi <= lo:
        raise RobotModelError(f"torso_joint {torso_joint!r} has no stroke ({lo}..{hi})")
    if np.abs(A[:3, :3] - B[:3, :3]).max() > 1e-9:
        raise RobotModelError(f"torso_joint {torso_joint!r} rotates the mount {arm.base_frame!r}; "
                              "inverse reachability needs a torso that translates it")
    d = (B[:3, 3] - A[:3, 3]) / (hi - lo)
    if np.abs(C[:3, 3] - (A[:3, 3] + 0.5 * (hi - lo) * d)).max() > 1e-9:
        raise RobotModelError(f"torso_joint {torso_joint!r} does not move the mount along a straight line")
    if abs(d[2]) < 1e-6:
        raise RobotModelError(f"torso_joint {torso_joint!r} does not change the mount's height")
    return TorsoModel(torso_joint, lo, hi, A[:3, :3].copy(), A[:3, 3].copy(), d)


# ----------------------------------------------------------------------------------------
# tilt bins and yaw alignment
# ----------------------------------------------------------------------------------------
def yaw_to_align(R_from: np.ndarray, R_to: np.ndarray) -> np.ndarray:
    """Yaw ``a (...)`` minimising the angle between ``Rz(a) @ R_from`` and ``R_to`` (closed form)."""
    M = R_to @ np.swapaxes(R_from, -1, -2)        # Rz(a) ~ M: maximise trace(Rz(a)^T M)
    return np.arctan2(M[..., 1, 0] - M[..., 0, 1], M[..., 0, 0] + M[..., 1, 1])

"""An arm's own collisions as a joint-space lookup table, for counting IK solutions fast.

A pair of the robot's collision geometries whose relative pose depends on one or two of the
arm's joints only (CoCoA: the forearm against the upper arm, through the elbow and the forearm
roll) collides or not as a function of those joints alone. :func:`arm_self_collision`
tabulates each such pair once, with coal, on a grid of ``step`` rad over the joints' limits;
:meth:`ArmSelfCollision.colliding` then answers for a batch of arm configurations by lookup
(nearest grid point), at numpy speed. Each table is grown by one grid point, so it errs on the
side of collision. The reachability database counts only the IK solutions this table calls
free, so its densest poses are not ones where the arm folds onto itself.

Pairs whose relative pose depends on three or more arm joints, or on a joint outside the arm
(the torso, the other arm, the gripper), are not tabulated and are listed as such: the query's
full collision check still sees them. Near a boundary the table calls a configuration up to about
1.5 ``step`` rad per joint from a collision colliding too.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_array

__all__ = ["PairTable", "ArmSelfCollision", "arm_self_collision"]


@dataclass(frozen=True)
class PairTable:
    """One geometry pair's collisions over the joints it depends on."""

    geometries: tuple        #: (name_a, name_b) collision geometry names
    joints: tuple            #: indices into the arm's joint vector, 1 or 2
    lower: np.ndarray        #: (k,) rad, first grid value per joint
    steps: np.ndarray        #: (k,) rad, grid spacing per joint (at most the requested step)
    wrap: np.ndarray         #: (k,) bool: the joint's grid covers a full turn (angles wrap)
    colliding: np.ndarray    #: bool, shape (n_1[, n_2]): the pair collides at that grid point

    def lookup(self, q_arm: np.ndarray) -> np.ndarray:
        """``(N,)`` bool for arm configurations ``q_arm (N, n)``."""
        return self.lookup_columns({j: q_arm[:, j] for j in self.joints})

    def lookup_columns(self, cols: dict) -> np.ndarray:
        """``(N,)`` bool from the values ``cols[j] (N,)`` of its joints alone (the IK counts
        with a table as soon as its joints are solved)."""
        idx = []
        for k, j in enumerate(self.joints):
            size = self.colliding.shape[k]
            x = (cols[j] - self.lower[k]) / self.steps[k]
            i = np.rint(x).astype(np.int64)
            i = np.mod(i, size) if self.wrap[k] else np.clip(i, 0, size - 1)
            idx.append(i)
        return self.colliding[tuple(idx)]


@dataclass(frozen=True)
class ArmSelfCollision:
    """The tabulated self-collision pairs of an arm (see the module docstring)."""

    arm: str
    step: float
    tables: tuple            #: PairTable per tabulated pair
    untabulated: tuple       #: (name_a, name_b, reason) of the arm's other enabled pairs

    def colliding(self, q_arm) -> np.ndarray:
        """``(N,)`` bool: configuration ``q_arm (N, n)`` (or ``(n,)`` -> ``()``) collides in a
        tabulated pair."""
        q = np.asarray(q_arm, dtype=float)
        single = q.ndim == 1
        q2 = q[None] if single else q
        out = np.zeros(len(q2), dtype=bool)
        for t in self.tables:
            out |= t.lookup(q2)
        return out[0] if single else out

    def free(self, q_arm) -> np.ndarray:
        """``(N,)`` bool, the complement of :meth:`colliding` (the IK counting filter)."""
        return ~self.colliding(q_arm)

    def __call__(self, q_arm) -> np.ndarray:
        """:meth:`free`: the object is itself an ``accept`` filter. Passed as one, it lets
        the analytic IK apply each table as soon as the table's joints are solved."""
        return self.free(q_arm)

    def digest(self) -> str:
        """Hash of the tables (stored with a database built with them)."""
        h = hashlib.sha256(f"{self.arm}:{self.step!r}".encode())
        for t in self.tables:
            h.update(repr((t.geometries, t.joints)).encode())
            h.update(np.packbits(t.colliding).tobytes())
        return h.hexdigest()[:16]

    def summary(self) -> dict:
        return {"step_rad": self.step, "digest": self.digest(),
                "tabulated": [{"pair": list(t.geometries), "joints": list(t.joints),
                               "colliding_fraction": round(float(t.colliding.mean()), 6)} for t in self.tables],
                "not_tabulated": {reason: sum(1 for u in self.untabulated if u[2] == reason)
                                  for reason in sorted({u[2] for u in self.untabulated})}}


def _grid(lo: float, hi: float, step: float) -> tuple[np.ndarray, bool]:
    """Grid values of a joint and whether they wrap (a full turn, or an unlimited joint)."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo >= 2 * math.pi - 1e-9:
        n = int(math.ceil(2 * math.pi / step))
        lo0 = lo if np.isfinite(lo) else -math.pi
        return lo0 + (2 * math.pi / n) * np.arange(n), True
    n = int(math.ceil((hi - lo) / step)) + 1
    return np.linspace(lo, hi, n), False


def arm_self_collision(robot, arm, step: float = 0.02, max_joints: int = 2) -> ArmSelfCollision:
    """Tabulate the enabled pairs of ``robot``'s collision model whose relative pose depends on
    at most ``max_joints`` (1 or 2) joints of ``arm`` and on nothing else, on a ``step`` rad grid
    (m for a prismatic joint).

    Cost: one coal check per grid point (CoCoA's left arm at 0.02 rad: 0.5 s)."""
    import pinocchio as pin

    from cocoa_db.collision import make_geometry_data

    if isinstance(step, bool) or not isinstance(step, (int, float)) or not 0.001 <= step <= 0.5:
        raise InvalidInput(f"step must be a number of radians in [0.001, 0.5], got {step!r}")
    if max_joints not in (1, 2):
        raise InvalidInput(f"max_joints must be 1 or 2, got {max_joints!r}")
    model = robot.model
    gm = robot.collision_model
    arm_jid = {model.getJointId(j): k for k, j in enumerate(arm.joint_names)}
    supports = [set(model.supports[j]) for j in range(model.njoints)]
    geoms = gm.geometryObjects
    tables, untabulated = [], []
    gd = make_geometry_data(gm)
    data = model.createData()
    q_home = np.array(robot.q_home, dtype=float)
    for k, cp in enumerate(gm.collisionPairs):
        ga, gb = geoms[cp.first], geoms[cp.second]
        path = supports[ga.parentJoint] ^ supports[gb.parentJoint]
        in_arm = [arm_jid[j] for j in path if j in arm_jid]
        if not in_arm:
            continue                      # not moved by this arm
        names = (ga.name, gb.name)
        if len(in_arm) != len(path):
            untabulated.append((*names, "depends on joints outside the arm"))
            continue
        if len(in_arm) > max_joints:
            untabulated.append((*names, f"depends on {len(in_arm)} arm joints"))
            continue
        joints = tuple(sorted(in_arm))
        grids, wraps = zip(*(_grid(float(arm.lower[j]), float(arm.upper[j]), float(step)) for j in joints))
        mesh = np.meshgrid(*grids, indexing="ij")
        flat = np.stack([m.ravel() for m in mesh], axis=1)          # (G, k)
        q_arm = np.broadcast_to(q_home[arm.indices], (len(flat), arm.dof)).copy()
        q_arm[:, list(joints)] = flat
        qs = robot.to_pinocchio(arm.full_configuration(q_arm, q_home))
        hit = np.empty(len(flat), dtype=bool)
        for i, q in enumerate(qs):
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, gm, gd)
            hit[i] = pin.computeCollision(gm, gd, k)
        tables.append(PairTable(names, joints, np.array([g[0] for g in grids]),
                                np.array([g[1] - g[0] for g in grids]), np.array(wraps),
                                _dilate(hit.reshape(mesh[0].shape), wraps)))
    return ArmSelfCollision(arm.name, float(step), tuple(tables), tuple(untabulated))


def _dilate(hit: np.ndarray, wraps) -> np.ndarray:
    """Grow the colliding cells by one grid point along each joint (and diagonally), so that a
    configuration the table calls free has no colliding grid point next to it: the lookup errs
    on the side of collision."""
    out = hit.copy()
    for axis, wrap in enumerate(wraps):
        grown = out.copy()
        for shift in (-1, 1):
            moved = np.roll(out, shift, axis=axis)
            if not wrap:   # no neighbour past the ends of a limited joint
                edge = [slice(None)] * out.ndim
                edge[axis] = 0 if shift == 1 else -1
                moved[tuple(edge)] = False
            grown |= moved
        out = grown
    return out

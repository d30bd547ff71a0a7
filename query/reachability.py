"""Run-time queries on the reachability and inverse reachability databases.

:class:`ReachabilityMap` (``reachability.<manip>.h5``; poses in the arm's base frame,
``T_base_tool``): the reachability index at points, whether poses are reachable, the
nearest reachable stored poses (a KD-tree in which ``q`` and ``-q`` are the same rotation).

:class:`InverseReachabilityMap` (``inverse_reachability.<manip>.h5``): for a target
``T_world_tool``, weighted base poses ``(x, y, yaw, torso)`` of the robot on the floor, best
first. Candidates still need the caller's collision and IK checks (as in OpenRAVE).

Both read their store through its one reader (:mod:`cocoa_db.stores.reachability`,
:mod:`cocoa_db.stores.inverse_reachability`), which checks format, version and (when given the
robot or the arm) the store's hash: a stale store raises :class:`~cocoa_db.errors.StaleDatabase`
with the rebuild command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cocoa_db import stores
from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.reach_geometry import yaw_to_align
from cocoa_db.spatial import canonical_quaternions, invert_transforms, make_transforms, yaw_rotations
from cocoa_db.validate import check_array, check_int, check_positive, check_transforms


def _as_transforms(name: str, poses) -> tuple[np.ndarray, tuple]:
    """``(..., 4, 4)`` transforms or ``(..., 7)`` pose rows -> flat ``(N, 4, 4)`` and the batch shape."""
    arr = check_array(name, poses, None)
    if arr.ndim >= 2 and arr.shape[-2:] == (4, 4):
        T = check_transforms(name, arr)
    elif arr.ndim >= 1 and arr.shape[-1] == 7:
        from cocoa_db.spatial import rows_to_transforms

        T = rows_to_transforms(arr)
    else:
        raise InvalidInput(f"{name} must be transforms (..., 4, 4) or pose rows (..., 7) [x y z qx qy qz qw], got {arr.shape}")
    batch = T.shape[:-2]
    return T.reshape(-1, 4, 4), batch


def _quats(Rs: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if len(Rs) == 0:
        return np.zeros((0, 4))
    return canonical_quaternions(Rotation.from_matrix(Rs).as_quat())


@dataclass
class NearestPoses:
    """The ``k`` nearest reachable stored poses of each query, nearest first."""

    rows: np.ndarray            #: (..., k, 8) ``[x y z qx qy qz qw count]`` in the arm's base frame
    index: np.ndarray           #: (..., k) row in ``reachability_stats``
    distance: np.ndarray        #: (..., k) the KD-tree metric, m
    position_error: np.ndarray  #: (..., k) m
    rotation_error: np.ndarray  #: (..., k) rad


class ReachabilityMap:
    """A reachability database loaded for queries (see the module docstring).

    ``ReachabilityMap.load(path, arm=arm)`` checks the store against ``arm``'s kinematics.
    """

    def __init__(self, table: stores.reachability.ReachabilityTable):
        self.path = table.path
        self.attrs = table.attrs
        self.config = table.config
        self.frame = table.attrs.get("frame", "")       #: the arm's base frame (poses are in it)
        self.origin = table.origin                      #: (3,) m, centre of voxel (0, 0, 0)
        self.delta = table.delta                        #: m
        self.shape = table.shape                        #: (K, K, K)
        self._table = table                             # its grids: reachability, density, manipulability
        self.rotations = table.rotations                #: (R, 4) [qx qy qz qw]
        self.voxel_index = table.voxel_index            #: (V,) ascending flat indices
        self.voxel_counts = table.voxel_counts          #: (V, R) solution counts
        self.stats = table.stats                        #: (M, 8) reachable poses
        self._rot_tree = None
        self._trees: dict = {}

    #: (K, K, K) fraction of rotations reachable; mean solutions per rotation; manipulability
    reachability = property(lambda self: self._table.grid("reachability"))
    density = property(lambda self: self._table.grid("density"))
    manipulability = property(lambda self: self._table.grid("manipulability"))

    @classmethod
    def load(cls, path, *, arm=None, verify: bool = True, poses: bool = True, lazy: bool = False) -> "ReachabilityMap":
        """Open ``path`` read-only; with ``arm`` refuse a store built for other kinematics.
        ``poses=False``: without the reachable-pose list (no :meth:`nearest_reachable`; the
        look-ups by voxel and rotation work), ``verify=False``: each dataset checked as it is
        read; ``lazy=True``: the solution counts read by rows as look-ups need them
        (:func:`cocoa_db.stores.reachability.open`), for a query's first call."""
        return cls(stores.reachability.open(path, arm=arm, verify=verify, poses=poses, lazy=lazy))

    # --- voxels ----------------------------------------------------------------------------
    def _voxels(self, points) -> tuple[np.ndarray, np.ndarray]:
        P = check_array("points", points, (Ellipsis, 3))
        ijk = np.rint((P - self.origin) / self.delta).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=-1)
        flat = np.where(inside, np.ravel_multi_index(tuple(np.moveaxis(np.clip(ijk, 0, np.array(self.shape) - 1), -1, 0)),
                                                     self.shape), 0)
        return flat, inside

    def _grid_value(self, grid: np.ndarray, points) -> np.ndarray:
        flat, inside = self._voxels(points)
        return np.where(inside, grid.ravel()[flat], 0.0)

    def reachability_at(self, points) -> np.ndarray:
        """Reachability index ``(...)`` (fraction of rotations reachable) of the voxel nearest to
        each point ``(..., 3)`` (base frame, m); 0 outside the grid."""
        return self._grid_value(self.reachability, points)

    def density_at(self, points) -> np.ndarray:
        """Mean IK solutions per rotation ``(...)`` at points ``(..., 3)``."""
        return self._grid_value(self.density, points)

    def manipulability_at(self, points) -> np.ndarray:
        """Manipulability measure ``(...)`` at points ``(..., 3)``."""
        return self._grid_value(self.manipulability, points)

    # --- poses ------------------------------------------------------------------------------
    def nearest_rotation(self, quats) -> tuple[np.ndarray, np.ndarray]:
        """Index ``(N,)`` of the nearest grid rotation and the angle ``(N,)`` rad, for ``(N, 4)``."""
        from scipy.spatial import cKDTree

        q = np.asarray(quats, dtype=float).reshape(-1, 4)
        if self._rot_tree is None:
            self._rot_tree = cKDTree(np.vstack([self.rotations, -self.rotations]))
        _, i = self._rot_tree.query(q)
        i = np.asarray(i) % len(self.rotations)
        dot = np.abs(np.sum(self.rotations[i] * q, axis=1))
        return i, 2 * np.arccos(np.clip(dot, 0.0, 1.0))

    def solution_counts(self, Ts_base_tool) -> np.ndarray:
        """IK solution count ``(...)`` stored for the grid pose nearest to each pose
        (``(..., 4, 4)`` or rows ``(..., 7)``): nearest voxel, nearest grid rotation."""
        T, batch = _as_transforms("Ts_base_tool", Ts_base_tool)
        flat, inside = self._voxels(T[:, :3, 3])
        r, _ = self.nearest_rotation(_quats(T[:, :3, :3]))
        pos = np.searchsorted(self.voxel_index, flat)
        pos_c = np.minimum(pos, max(len(self.voxel_index) - 1, 0))
        found = inside & (len(self.voxel_index) > 0)
        if len(self.voxel_index):
            found &= self.voxel_index[pos_c] == flat
        out = np.zeros(len(T), dtype=np.int64)
        out[found] = self.voxel_counts[pos_c[found], r[found]]
        return out.reshape(batch)

    def is_reachable(self, Ts_base_tool) -> np.ndarray:
        """``(...)`` bool: the nearest grid pose of each pose has at least one IK solution."""
        return self.solution_counts(Ts_base_tool) > 0

    def nearest_reachable(self, Ts_base_tool, k: int = 1, *, metres_per_radian: float = 0.25) -> NearestPoses:
        """The ``k`` reachable stored poses nearest to each pose (``(..., 4, 4)`` or ``(..., 7)``).

        Metric: ``sqrt(|dp|^2 + (2 m_r |q - s|)^2)`` with ``|q - s|`` the smaller of the
        quaternion chords to ``s`` and ``-s`` (about ``angle / 2``), so a rotation of ``a``
        rad weighs like ``m_r * a`` metres (``metres_per_radian``, default 0.25).
        """
        from scipy.spatial import cKDTree

        check_int("k", k, low=1)
        check_positive("metres_per_radian", metres_per_radian)
        if len(self.stats) == 0:
            raise PlanningFailed(f"{self.path} holds no reachable pose", reason="empty_database")
        k = int(min(k, len(self.stats)))
        T, batch = _as_transforms("Ts_base_tool", Ts_base_tool)
        rho = 2.0 * float(metres_per_radian)
        tree = self._trees.get(rho)
        if tree is None:
            pts = np.hstack([self.stats[:, :3], rho * self.stats[:, 3:7]])
            tree = self._trees[rho] = cKDTree(pts)
        q = _quats(T[:, :3, :3])
        cands_d, cands_i = [], []
        for sign in (1.0, -1.0):   # q and -q are one rotation: query both, keep the nearer
            d, i = tree.query(np.hstack([T[:, :3, 3], sign * rho * q]), k=k)
            cands_d.append(np.asarray(d).reshape(len(T), k))
            cands_i.append(np.asarray(i).reshape(len(T), k))
        D = np.concatenate(cands_d, axis=1)
        I = np.concatenate(cands_i, axis=1)
        order = np.argsort(D, axis=1, kind="stable")
        D = np.take_along_axis(D, order, axis=1)
        I = np.take_along_axis(I, order, axis=1)
        # drop the second copy of an index found by both queries
        out_i = np.empty((len(T), k), dtype=np.int64)
        out_d = np.empty((len(T), k))
        for n in range(len(T)):
            _, first = np.unique(I[n], return_index=True)
            keep = np.sort(first)[:k]
            out_i[n], out_d[n] = I[n, keep], D[n, keep]
        rows = self.stats[out_i]
        dp = np.linalg.norm(rows[..., :3] - T[:, None, :3, 3], axis=-1)
        dot = np.abs(np.einsum("nkj,nj->nk", rows[..., 3:7], q))
        ang = 2 * np.arccos(np.clip(dot, 0.0, 1.0))
        return NearestPoses(rows.reshape(batch + (k, 8)), out_i.reshape(batch + (k,)), out_d.reshape(batch + (k,)),
                            dp.reshape(batch + (k,)), ang.reshape(batch + (k,)))


# ----------------------------------------------------------------------------------------
# inverse reachability
# ----------------------------------------------------------------------------------------
# The geometry shared with generators/inverse_reachability.py lives in cocoa_db.reach_geometry.


@dataclass
class BasePoses:
    """Weighted base poses for one target, best first."""

    poses: np.ndarray           #: (n, 4) ``[x, y, yaw, torso]``: base on the floor (m, m, rad) and torso joint (m)
    weights: np.ndarray         #: (n,) normalised to sum 1, descending
    scores: np.ndarray          #: (n,) unnormalised: member weight x exp(-(rotation_error / sigma)^2 / 2)
    rotation_error: np.ndarray  #: (n,) rad: tool rotation from the stored pose vs. the target
    candidates: int             #: candidates scored before keeping the best n

    @property
    def best(self) -> np.ndarray:
        """``(4,)`` the best ``[x, y, yaw, torso]``."""
        return self.poses[0]

    @property
    def T_world_base(self) -> np.ndarray:
        """``(n, 4, 4)`` base poses on the floor."""
        return make_transforms(yaw_rotations(self.poses[:, 2]), np.c_[self.poses[:, :2], np.zeros(len(self.poses))])

    def __len__(self) -> int:
        return len(self.poses)


class InverseReachabilityMap:
    """An inverse reachability database loaded for queries (see the module docstring).

    ``InverseReachabilityMap.load(path, robot=robot)`` checks the store against the robot.
    """

    def __init__(self, table: stores.inverse_reachability.InverseReachabilityTable):
        from scipy.spatial.transform import Rotation

        self.path = table.path
        self.attrs = table.attrs
        self.config = table.config
        self.torso = table.torso                         #: how the torso moves the arm's mount
        self.members = table.members                     #: (Nm, 5) [x y yaw z0 weight]
        self._x, self._y, self._delta, self._z0, self._weight = (np.ascontiguousarray(self.members[:, j]) for j in range(5))
        self.member_rotation = table.member_rotation
        self.offsets = table.class_offsets
        self.class_height_bin = table.class_height_bin
        self.class_tilt_bin = table.class_tilt_bin
        self.class_rotation = table.class_rotation
        self.rotations = table.rotations                 #: (R, 4) tool rotations in the root frame
        self.height_step = float(self.config["height_step"])
        self.tilt_step = float(self.config["tilt_step"])
        self.n_tilt = int(table.tilt_ring_offsets[-1])
        self.class_key = self.class_height_bin * self.n_tilt + self.class_tilt_bin
        self.R = Rotation.from_quat(self.rotations).as_matrix() if len(self.rotations) else np.zeros((0, 3, 3))
        self.tilt = np.swapaxes(self.R, -1, -2)[:, :, 2]        # world up in the tool frame (yaw-invariant)
        self.rotation_tilt_bin = table.rotation_tilt_bin
        reach_cfg = table.attrs.get("reachability", {}).get("config", {})
        self.xyz_delta = float(reach_cfg.get("xyz_delta", self.height_step))

    @classmethod
    def load(cls, path, *, robot=None, manipulator: str | None = None, verify: bool = True) -> "InverseReachabilityMap":
        """Open ``path`` read-only; with ``robot`` refuse a store built for another robot."""
        return cls(stores.inverse_reachability.open(path, robot=robot, manipulator=manipulator, verify=verify))

    def base_poses(self, T_world_tool, n: int = 50, *, sigma: float | None = None,
                   max_rotation_error: float | None = None) -> BasePoses:
        """Base poses ``(x, y, yaw, torso)`` from which the tool can be at ``T_world_tool (4, 4)``, best first.

        Candidates: members of the classes of the target's height (over the torso's stroke)
        whose grid rotation's tilt is within ``tilt_step`` of the best available tilt (and
        within ``max_rotation_error`` after the yaw is aligned, if given). Each is placed so
        the tool point lands exactly on the target, with the torso giving the exact height.
        ``n``: how many to return (at most). ``sigma`` (rad, default ``tilt_step``): the
        score's rotation-error scale. Raises :class:`PlanningFailed` when there is none.
        """
        T = check_transforms("T_world_tool", T_world_tool)
        if T.shape != (4, 4):
            raise InvalidInput(f"T_world_tool must have shape (4, 4), got {T.shape}")
        n = check_int("n", n, low=1)
        sigma = self.tilt_step if sigma is None else float(check_positive("sigma", sigma))
        if max_rotation_error is not None:
            check_positive("max_rotation_error", max_rotation_error)
        Rt, pt = T[:3, :3], T[:3, 3]
        if len(self.R) == 0 or len(self.members) == 0:
            raise PlanningFailed(f"{self.path} holds no base pose", reason="empty_database")
        sel = self._rotations_near(Rt, max_rotation_error)
        ci, idx, pos, rot, torso = self._members_at_height(pt, sel)
        # turn each class's reference rotation onto the target (best yaw, closed form)
        beta = yaw_to_align(self.R[self.class_rotation[ci]], Rt[None])[pos]
        yaw = beta + self._delta[idx]
        err = self._rotation_errors(Rt, rot, yaw)
        if max_rotation_error is not None:
            keep = err <= max_rotation_error
            if not keep.any():
                raise PlanningFailed(f"no base pose reaches the target within {max_rotation_error} rad", reason="unreachable")
            idx, beta, yaw, torso, err = idx[keep], beta[keep], yaw[keep], torso[keep], err[keep]
        score = self._weight[idx] * np.exp(-0.5 * (err / sigma) ** 2)
        k = int(min(n, len(score)))
        top = np.argpartition(-score, k - 1)[:k] if k < len(score) else np.arange(len(score))
        top = top[np.lexsort((idx[top], -score[top]))]        # best first; ties by storage order
        poses = self._place(pt, idx[top], beta[top], yaw[top], torso[top])
        sc = score[top]
        total = sc.sum()
        weights = sc / total if total > 0 else np.full(k, 1.0 / k)
        return BasePoses(poses, weights, sc, err[top], int(len(score)))

    def _rotations_near(self, Rt: np.ndarray, max_rotation_error: float | None) -> np.ndarray:
        """``(R,)`` bool: grid rotations whose tilt is near the target's (yaw is free: the base turns)."""
        vt = Rt.T[:, 2]
        tilt_err = np.arccos(np.clip(self.tilt @ vt, -1.0, 1.0))
        sel = tilt_err <= tilt_err.min() + self.tilt_step
        if max_rotation_error is not None:
            sel &= tilt_err <= max_rotation_error
        if not sel.any():
            raise PlanningFailed(f"no stored tool rotation has a tilt within {max_rotation_error} rad of the target",
                                 reason="unreachable")
        return sel

    def _members_at_height(self, pt: np.ndarray, sel: np.ndarray) -> tuple:
        """The members that reach the target's height ``pt[2]`` with rotations in ``sel``:
        ``(ci, idx, pos, rot, torso)`` the selected classes, then per member its row, its
        class (index into ``ci``), its grid rotation and the torso value (m) it needs."""
        tor = self.torso
        dz = tor.d[2]
        # heights: z0 (tool height at the lowest torso) over the torso's stroke
        if tor.joint:
            z_lo, z_hi = sorted((pt[2] - (tor.hi - tor.lo) * dz, pt[2]))
        else:
            z_lo, z_hi = pt[2] - 0.5 * self.xyz_delta, pt[2] + 0.5 * self.xyz_delta
        hbins = np.arange(int(np.floor(z_lo / self.height_step)), int(np.floor(z_hi / self.height_step)) + 1)
        tbins = np.unique(self.rotation_tilt_bin[sel])
        keys = (hbins[:, None] * self.n_tilt + tbins[None, :]).ravel()
        ci = np.searchsorted(self.class_key, keys)
        ci = ci[(ci < len(self.class_key))]
        ci = ci[np.isin(self.class_key[ci], keys)]
        if len(ci) == 0:
            raise PlanningFailed("the target is out of reach of every base pose (height or tilt not in the database)",
                                 reason="unreachable")
        starts, stops = self.offsets[ci], self.offsets[ci + 1]
        lens = stops - starts
        idx = np.repeat(starts - np.r_[0, np.cumsum(lens)[:-1]], lens) + np.arange(lens.sum())
        pos = np.repeat(np.arange(len(ci)), lens)
        rot = self.member_rotation[idx]
        ok = sel[rot]
        idx, pos, rot = idx[ok], pos[ok], rot[ok]
        if tor.joint:
            torso = tor.lo + (pt[2] - self._z0[idx]) / dz
            ok = (torso >= tor.lo - 1e-9) & (torso <= tor.hi + 1e-9)
            idx, pos, rot, torso = idx[ok], pos[ok], rot[ok], np.clip(torso[ok], tor.lo, tor.hi)
        else:
            torso = np.zeros(len(idx))
        if len(idx) == 0:
            raise PlanningFailed("no stored pose reaches the target's height within the torso's stroke",
                                 reason="unreachable")
        return ci, idx, pos, rot, torso

    def _rotation_errors(self, Rt: np.ndarray, rot: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """``(m,)`` rad between the tool rotation reached, ``Rz(yaw) R_rot``, and the target ``Rt``."""
        # trace(Rz(yaw) R_r R_t^T) = cos(yaw) (M00 + M11) + sin(yaw) (M01 - M10) + M22 with M = R_r R_t^T
        M = self.R @ Rt.T
        A, B, C = M[:, 0, 0] + M[:, 1, 1], M[:, 0, 1] - M[:, 1, 0], M[:, 2, 2]
        cos = (np.cos(yaw) * A[rot] + np.sin(yaw) * B[rot] + C[rot] - 1.0) / 2.0
        return np.arccos(np.clip(cos, -1.0, 1.0))

    def _place(self, pt: np.ndarray, i: np.ndarray, beta: np.ndarray, yaw: np.ndarray, torso: np.ndarray) -> np.ndarray:
        """``(m, 4)`` ``[x, y, yaw, torso]``: the base placed so that the tool point of members
        ``i`` lands on ``pt``, ``p_t + Rz(beta) (x, y)``, yaw wrapped to [-pi, pi)."""
        tor = self.torso
        c, s_ = np.cos(beta), np.sin(beta)
        x = pt[0] + c * self._x[i] - s_ * self._y[i]
        y = pt[1] + s_ * self._x[i] + c * self._y[i]
        if tor.joint and np.any(tor.d[:2] != 0):       # a torso that also moves the mount sideways
            shift = (torso - tor.lo)[:, None] * tor.d[None, :2]
            cy, sy = np.cos(yaw), np.sin(yaw)
            x -= cy * shift[:, 0] - sy * shift[:, 1]
            y -= sy * shift[:, 0] + cy * shift[:, 1]
        yaw_w = np.mod(yaw + np.pi, 2 * np.pi) - np.pi
        return np.stack([x, y, yaw_w, torso], axis=1)

    def T_mount_tool(self, T_world_tool, pose) -> np.ndarray:
        """The tool pose in the arm's mount frame ``(4, 4)`` for a base pose ``[x, y, yaw, torso]``
        (what to hand to the arm's IK)."""
        T = check_transforms("T_world_tool", T_world_tool)
        p = check_array("pose", pose, (4,))
        T_world_base = make_transforms(yaw_rotations(p[2]), np.array([p[0], p[1], 0.0]))
        T_world_mount = T_world_base @ self.torso.T_base_mount(p[3] if self.torso.joint else self.torso.lo)
        return invert_transforms(T_world_mount) @ T


__all__ = ["ReachabilityMap", "NearestPoses", "InverseReachabilityMap", "BasePoses"]

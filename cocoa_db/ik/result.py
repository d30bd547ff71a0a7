"""The result type shared by every IK solver, and the input validation they share."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_array, check_choice, check_positive, check_transforms

IK_TYPES = ("Transform6D", "Translation3D", "Rotation3D")


@dataclass
class IKResult:
    """Solutions of a batch of ``N`` IK queries, packed to the front.

    ``S`` is the largest number of solutions any pose got. Entries where ``valid`` is False
    hold zeros (never NaN). Within a pose the order of the solutions is unspecified.
    """

    q: np.ndarray            #: (N, S, n) joint values, rad
    valid: np.ndarray        #: (N, S) bool
    free_values: np.ndarray  #: (N, S) value of the free joint for each solution (rad; 0 if none)
    singular: np.ndarray     #: (N, S) bool: on a self-motion (aligned axes); the solver chose one representative
    free_index: int | None   #: the free joint, or None
    free_grid: np.ndarray    #: (F,) or (N, F): the free-joint values that were tried
    ik_type: str             #: "Transform6D", "Translation3D" or "Rotation3D"
    solver: str              #: "analytic" or "numeric"

    @property
    def num_solutions(self) -> np.ndarray:
        """``(N,)`` number of valid solutions per pose."""
        return self.valid.sum(axis=-1)

    @property
    def found(self) -> np.ndarray:
        """``(N,)`` bool: at least one solution."""
        return self.valid.any(axis=-1)

    def solutions(self, i: int) -> np.ndarray:
        """The valid solutions ``(k, n)`` of pose ``i``."""
        return self.q[i][self.valid[i]]

    def first(self) -> np.ndarray:
        """``(N, n)`` the first solution of each pose (zeros where none; see :attr:`found`)."""
        out = np.zeros((self.q.shape[0], self.q.shape[2]))
        if self.q.shape[1]:
            has = self.valid[:, 0]
            out[has] = self.q[has, 0]
        return out


def pack_solutions(n_poses: int, pose_idx: np.ndarray, q: np.ndarray, free_vals: np.ndarray,
                   singular: np.ndarray, dof: int) -> tuple:
    """Pack flat solutions (``pose_idx`` sorted ascending) into ``(N, S, n)`` arrays."""
    counts = np.bincount(pose_idx, minlength=n_poses)
    S = int(counts.max()) if n_poses and len(pose_idx) else 0
    Q = np.zeros((n_poses, S, dof))
    V = np.zeros((n_poses, S), dtype=bool)
    Fv = np.zeros((n_poses, S))
    Sg = np.zeros((n_poses, S), dtype=bool)
    if len(pose_idx):
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        flat = np.arange(len(pose_idx)) - starts[pose_idx] + pose_idx * S   # slot pose * S + rank
        Q.reshape(-1, dof)[flat] = q
        V.reshape(-1)[flat] = True
        Fv.reshape(-1)[flat] = free_vals
        Sg.reshape(-1)[flat] = singular
    return Q, V, Fv, Sg


def check_targets(ik_type: str, targets, name: str = "Ts_base_tool") -> np.ndarray:
    """Validate IK targets and return ``(N, 4, 4)`` transforms.

    Transform6D: ``(N, 4, 4)`` (or one ``(4, 4)``). Translation3D: ``(N, 4, 4)`` or
    positions ``(N, 3)``. Rotation3D: ``(N, 4, 4)`` or rotations ``(N, 3, 3)``.
    """
    check_choice("ik_type", ik_type, IK_TYPES)
    arr = check_array(name, targets, None)
    if arr.ndim >= 2 and arr.shape[-2:] == (4, 4):
        T = check_transforms(name, arr)
    elif ik_type == "Translation3D" and arr.ndim >= 1 and arr.shape[-1] == 3 and arr.ndim <= 2:
        T = np.broadcast_to(np.eye(4), arr.shape[:-1] + (4, 4)).copy()
        T[..., :3, 3] = arr
    elif ik_type == "Rotation3D" and arr.ndim >= 2 and arr.shape[-2:] == (3, 3) and arr.ndim <= 3:
        T3 = np.broadcast_to(np.eye(4), arr.shape[:-2] + (4, 4)).copy()
        T3[..., :3, :3] = arr
        T = check_transforms(name, T3)
    else:
        want = {"Transform6D": "(N, 4, 4)", "Translation3D": "(N, 4, 4) or (N, 3)",
                "Rotation3D": "(N, 4, 4) or (N, 3, 3)"}[ik_type]
        raise InvalidInput(f"{name} must have shape {want} for {ik_type}, got {arr.shape}")
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3:
        raise InvalidInput(f"{name} must be one pose or a flat batch (N, 4, 4), got {np.shape(targets)}")
    return T


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Angles to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def centred_grid(lower: float, upper: float, inc: float) -> np.ndarray:
    """Values ``anchor + k inc`` within ``[lower, upper]`` (anchor 0, or the middle of the range
    when 0 is outside it; a continuous joint spans [-pi, pi)), ascending; for a range of 2 pi
    or more an angle already present modulo 2 pi is dropped."""
    lo, hi = float(lower), float(upper)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        lo, hi = -math.pi, math.pi
    anchor = 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)
    k0 = math.ceil((lo - anchor) / inc - 1e-9)
    k1 = math.floor((hi - anchor) / inc + 1e-9)
    grid = anchor + inc * np.arange(k0, k1 + 1)
    grid = grid[(grid >= lo - 1e-12) & (grid <= hi + 1e-12)]
    if hi - lo >= 2.0 * math.pi - 1e-9:
        keep = []
        for v in sorted(grid, key=lambda x: abs(x - anchor)):
            if all(abs(wrap_angles(np.array(v - w))) > 1e-9 for w in keep):
                keep.append(v)
        grid = np.sort(np.array(keep))
    return grid


class SolverBase:
    """What every IK solver shares: :meth:`solve_one` on top of the batched ``solve``.

    A subclass provides ``solve(Ts_base_tool, free_values, q_ref) -> IKResult``, ``n`` (joints)
    and ``ik_type``.
    """

    def _check_q_ref(self, q_ref, N: int):
        """``q_ref`` as ``(N, n)``: one ``(n,)`` for every target or one per target (None stays None)."""
        if q_ref is None:
            return None
        qr = check_array("q_ref", q_ref, (Ellipsis, self.n))
        if qr.ndim == 1:
            return np.broadcast_to(qr, (N, self.n))
        if qr.shape != (N, self.n):
            raise InvalidInput(f"q_ref must have shape ({self.n},) or (N={N}, {self.n}), got {qr.shape}")
        return qr

    def free_grid(self, free_inc: float | None = None) -> np.ndarray:
        """The default free-joint values (of the closed-form solvers) ``(F,)``: every ``free_inc`` from 0 (or the middle of
        the range when 0 is outside it) out to both limits, ascending, without repeating an
        angle modulo 2 pi; ``(1,)`` zeros if there is no free joint."""
        if self.free_index is None:
            return np.zeros(1)
        inc = self.config.free_inc if free_inc is None else check_positive("free_inc", free_inc)
        f = self.free_index
        return centred_grid(self.lower[f], self.upper[f], inc)

    def _free_input(self, free_values, N: int):
        """``free_values`` as ``(F,)`` or ``(N, F)`` (None: the solver's grid); a solver of an arm
        without a free joint takes only zeros."""
        if free_values is None:
            return self.free_grid()
        fv = check_array("free_values", free_values, None)
        if fv.ndim == 0:
            fv = fv[None]
        if fv.ndim == 2 and fv.shape[0] != N:
            raise InvalidInput(f"free_values must have shape (F,) or (N={N}, F), got {fv.shape}")
        if fv.ndim not in (1, 2) or fv.shape[-1] == 0:
            raise InvalidInput(f"free_values must have shape (F,) or (N, F) with F >= 1, got {fv.shape}")
        if self.free_index is None and not np.all(fv == 0):
            raise InvalidInput("free_values must be None: this arm has no free joint")
        return fv

    def _lean_one(self, T_base_tool, free_values, q_ref) -> np.ndarray | None:
        """A solver's single-call path (no array validation sized for a batch), or None."""
        return None

    def solve_one(self, T_base_tool, free_values=None, q_ref=None) -> np.ndarray:
        """All valid solutions ``(k, n)`` of one target (``(4, 4)``; ``(3,)`` for Translation3D)
        over the free values."""
        lean = self._lean_one(T_base_tool, free_values, q_ref)
        if lean is not None:
            return lean
        T = check_array("T_base_tool", T_base_tool, None)
        if T.ndim not in (1, 2) or (T.ndim == 1 and self.ik_type != "Translation3D"):
            raise InvalidInput(f"T_base_tool must be one target (4, 4), got shape {T.shape}")
        fv = None if free_values is None else np.atleast_1d(check_array("free_values", free_values, None))
        qr = None if q_ref is None else check_array("q_ref", q_ref, (self.n,))
        return self.solve(T[None], fv, qr).solutions(0)

"""Closed-form, all-solutions IK by subproblem decomposition for the 6R families of
:func:`cocoa_db.ik.structure.classify_6r`, and 7R arms with a free joint at either end.

The chain is written in product-of-exponentials form at q = 0 with the tool offset taken
into the target (``g = T M^-1 = e_0 ... e_5``). With a free joint ``f`` at value ``v`` the
6R target is ``g e_6(v)^-1`` (last joint free) or ``e_0(v)^-1 g`` (first); a spherical
shoulder is solved on the inverted chain (``g^-1 = e_5^-1 ... e_0^-1``). Per family, with
the Paden-Kahan subproblems SP1 (one rotation), SP2 (two meeting axes), SP3 (one rotation to
a distance), SP4 (one rotation to a height along an axis):

* **spherical wrist** (axes 3, 4, 5 meet in R): the wrist centre ``W = g R`` is placed by
  the first three joints -- axes 0, 1 meet: SP3 on 2, SP2 on (0, 1); axes 1, 2 meet: SP3 on
  0, SP2 on (1, 2); axes 1 || 2: SP4 on 0, SP3 on 2, SP1 on 1; axes 0 || 1: SP4 on 2, SP3 on
  1, SP1 on 0 -- then the wrist rotation is SP2 on (3, 4) and SP1 on 5. Up to 8 solutions.
* **three parallel** (axes 1, 2, 3 parallel to h, axes 4, 5 meet in X; UR): SP4 on 0 (the
  height of ``g X`` along h), SP4 on 4 (``h . R_0^T R_g k_5``), SP1 on 5, SP1 for the sum of
  the three parallel angles, SP3 on 2 and SP1 on 1 in the plane. Up to 8 solutions.

Everything runs on flat numpy arrays of candidates (target x branch), each stage expanding
the rows that have a root. Near a double root (a discriminant within rounding of zero) the
two roots are one. Every solution is checked by the chain's FK before it is returned
(``fk_tol``), and joint limits are applied to the result (joints wider than 2 pi: the
representative nearest the middle of the range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik import free_search
from cocoa_db.ik.result import IKResult, SolverBase, check_targets, pack_solutions, wrap_angles
from cocoa_db.ik.structure import Family, choose_free_joint
from cocoa_db.spatial import axis_angle_rotations, invert_transforms
from cocoa_db.validate import check_array, check_int, check_positive

TWO_PI = 2.0 * math.pi
SNAP = 1e-7   #: rad: roots closer than this to a double root are one (the equation's error is quadratic)


@dataclass(frozen=True)
class DecompositionConfig:
    """Options of :class:`DecompositionIK`."""

    free_index: int | None = None   #: 7 joints: the free joint (0 or n-1); None picks it (fastest family)
    free_inc: float = 0.1           #: rad, spacing of the default free-joint grid
    ik_type: str = "Transform6D"    #: only "Transform6D" (the families place the whole pose)
    check_limits: bool = True       #: drop solutions outside the joint limits
    limit_tol: float = 1e-9         #: rad, slack on the limits; accepted values are clipped onto them
    fk_tol: float = 1e-8            #: m and rad: every returned solution reproduces the target to this by FK
    chunk_poses: int = 2048         #: targets (pose x free value) per vectorised chunk
    structure_tol: float = 1e-9     #: m, largest offset accepted as zero when reading the structure
    free_search: bool = True        #: solve(T) without free values also brackets the free joint where the grid finds nothing (ik.free_search)

    def __post_init__(self):
        if self.ik_type != "Transform6D":
            raise InvalidInput(f"ik_type must be 'Transform6D' for subproblem decomposition, got {self.ik_type!r}")
        for name in ("free_inc", "fk_tol", "structure_tol"):
            check_positive(name, getattr(self, name))
        check_positive("limit_tol", self.limit_tol, strict=False)
        check_int("chunk_poses", self.chunk_poses, low=1)
        if self.free_index is not None:
            check_int("free_index", self.free_index)
        for name in ("check_limits", "free_search"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidInput(f"{name} must be True or False, got {getattr(self, name)!r}")


# ----- batched subproblems on (M, 3) arrays ----------------------------------------------------
def _dot(a, b):
    return np.einsum("...i,...i->...", a, b) if np.ndim(a) > 1 or np.ndim(b) > 1 else float(np.dot(a, b))


def _rot(k, th, v):
    """Rotate ``v (M, 3)`` about the unit axis ``k (3,)`` by ``th (M,)`` (Rodrigues)."""
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    kv = (v @ k)[:, None]
    return v * c + np.cross(k, v) * s + k * (kv * (1.0 - c))


def _rot_dot(k, p, q):
    """``q . Rot(k, t) p = K + A cos t + B sin t``: returns ``(K, A, B)``."""
    kp, kq = _dot(p, k), _dot(q, k)
    K = kp * kq
    return K, _dot(p, q) - K, _dot(q, np.cross(k, p))


def _trig(A, B, C):
    """Roots of ``A cos t + B sin t = C``: ``theta (2, M)`` and ``ok (2, M)`` (a double root once)."""
    A, B, C = np.broadcast_arrays(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float))
    rho = np.hypot(A, B)
    scale = np.maximum(rho, 1e-300)
    x = C / scale
    ok = (rho > 1e-12) & (np.abs(x) <= 1.0 + 1e-12)
    ac = np.arccos(np.clip(x, -1.0, 1.0))
    dup = (ac < SNAP) | (ac > math.pi - SNAP)
    ac = np.where(ac < SNAP, 0.0, np.where(ac > math.pi - SNAP, math.pi, ac))
    phi = np.arctan2(B, A)
    return np.stack([phi + ac, phi - ac]), np.stack([ok, ok & ~dup])


def _sp1(k, p, q):
    """``t`` with ``Rot(k, t) p`` along ``q`` (their components across ``k``); 0 where ``p`` is on the axis."""
    _, A, B = _rot_dot(k, p, q)
    return np.arctan2(B, A)


def _sp2(k1, k2, p, q):
    """``Rot(k1, t1) Rot(k2, t2) p = q`` (axes meeting at the origin): ``t1, t2 (2, M)``, ``ok (2, M)``."""
    k12 = float(np.dot(k1, k2))
    n = np.cross(k1, k2)
    nn = float(np.dot(n, n))
    p = np.broadcast_to(p, np.shape(q))
    P2, Q1 = p @ k2, q @ k1
    D = k12 * k12 - 1.0
    alpha = (k12 * P2 - Q1) / D
    beta = (k12 * Q1 - P2) / D
    qq = _dot(q, q)
    g2 = (qq - alpha * alpha - beta * beta - 2.0 * alpha * beta * k12) / nn
    ok = g2 >= -1e-14 * qq
    dup = g2 <= (SNAP * SNAP) * qq
    gamma = np.sqrt(np.where(dup, 0.0, np.maximum(g2, 0.0)))
    t1, t2 = [], []
    for sgn in (1.0, -1.0):
        c = alpha[:, None] * k1 + beta[:, None] * k2 + (sgn * gamma)[:, None] * n
        t2.append(_sp1(k2, p, c))
        t1.append(_sp1(k1, c, q))
    return np.stack(t1), np.stack(t2), np.stack([ok, ok & ~dup])


class _Rows:
    """Candidates of one chunk: the target each row solves and the angles found so far."""

    def __init__(self, n_targets: int):
        self.src = np.arange(n_targets)
        self.th: dict[int, np.ndarray] = {}
        self.arrays: dict[str, np.ndarray] = {}

    def set(self, j: int, theta: np.ndarray):
        self.th[j] = theta


def _Rz(fam: Family, j: int, th):
    return axis_angle_rotations(fam.omega[j], th)


# ----- the families -------------------------------------------------------------------------------
def _position_spherical(fam: Family, W: np.ndarray, rows: _Rows) -> bool:
    """Joints 0, 1, 2 carry the wrist centre R to ``W (K, 3)`` (per target)."""
    k, p, R = fam.omega, fam.points, fam.point
    v = fam.variant
    if v in ("01", "12"):
        N = fam.centre
        if v == "01":
            Wr = W[rows.src]
            K, A, B = _rot_dot(k[2], R - p[2], np.broadcast_to(N - p[2], Wr.shape))
            C = 0.5 * (_dot(R - p[2], R - p[2]) + _dot(N - p[2], N - p[2]) - _dot(Wr - N, Wr - N)) - K
            th, ok = _trig(A, B, C)
            if not _expand_one(rows, ok, 2, th):
                return False
            Z = p[2] + _rot(k[2], rows.th[2], np.broadcast_to(R - p[2], (len(rows.src), 3)))
            t0, t1, ok = _sp2(k[0], k[1], Z - N, W[rows.src] - N)
            return _expand_pair(rows, ok, 0, t0, 1, t1)
        Wr = W[rows.src]
        K, A, B = _rot_dot(k[0], np.broadcast_to(N - p[0], Wr.shape), Wr - p[0])
        C = 0.5 * (_dot(N - p[0], N - p[0]) + _dot(Wr - p[0], Wr - p[0]) - _dot(R - N, R - N)) - K
        th, ok = _trig(A, B, C)
        if not _expand_one(rows, ok, 0, th):
            return False
        Y = p[0] + _rot(k[0], -rows.th[0], W[rows.src] - p[0])
        t1, t2, ok = _sp2(k[1], k[2], R - N, Y - N)
        return _expand_pair(rows, ok, 1, t1, 2, t2)
    if v == "1|2":
        h = k[1]
        Wr = W[rows.src]
        K, A, B = _rot_dot(k[0], h, Wr - p[0])
        th, ok = _trig(A, B, float(np.dot(h, R - p[0])) - K)
        if not _expand_one(rows, ok, 0, th):
            return False
        Y = p[0] + _rot(k[0], -rows.th[0], W[rows.src] - p[0])
        K, A, B = _rot_dot(k[2], R - p[2], np.broadcast_to(p[1] - p[2], Y.shape))
        C = 0.5 * (_dot(R - p[2], R - p[2]) + _dot(p[1] - p[2], p[1] - p[2]) - _dot(Y - p[1], Y - p[1])) - K
        th, ok = _trig(A, B, C)
        if not _expand_one(rows, ok, 2, th):
            return False
        Y = p[0] + _rot(k[0], -rows.th[0], W[rows.src] - p[0])
        Z = p[2] + _rot(k[2], rows.th[2], np.broadcast_to(R - p[2], Y.shape))
        rows.set(1, _sp1(k[1], Z - p[1], Y - p[1]))
        return True
    # "0|1": SP4 on 2 (height along axis 0), SP3 on 1, SP1 on 0
    h = k[0]
    Wr = W[rows.src]
    K, A, B = _rot_dot(k[2], R - p[2], np.broadcast_to(h, Wr.shape))
    th, ok = _trig(A, B, (Wr - p[2]) @ h - K)
    if not _expand_one(rows, ok, 2, th):
        return False
    Wr = W[rows.src]
    Z = p[2] + _rot(k[2], rows.th[2], np.broadcast_to(R - p[2], Wr.shape))
    K, A, B = _rot_dot(k[1], Z - p[1], np.broadcast_to(p[0] - p[1], Wr.shape))
    C = 0.5 * (_dot(Z - p[1], Z - p[1]) + _dot(p[0] - p[1], p[0] - p[1]) - _dot(Wr - p[0], Wr - p[0])) - K
    th, ok = _trig(A, B, C)
    if not _expand_one(rows, ok, 1, th):
        return False
    Wr = W[rows.src]
    Z = p[2] + _rot(k[2], rows.th[2], np.broadcast_to(R - p[2], Wr.shape))
    Z1 = p[1] + _rot(k[1], rows.th[1], Z - p[1])
    rows.set(0, _sp1(k[0], Z1 - p[0], Wr - p[0]))
    return True


def _expand_one(rows: _Rows, ok, j, th) -> bool:
    br, r = np.nonzero(ok)
    order = np.argsort(r * 2 + br, kind="stable")
    br, r = br[order], r[order]
    rows.src = rows.src[r]
    rows.th = {i: v[r] for i, v in rows.th.items()}
    rows.arrays = {n: v[r] for n, v in rows.arrays.items()}
    rows.th[j] = th[br, r]
    return len(r) > 0


def _expand_pair(rows: _Rows, ok, ja, ta, jb, tb) -> bool:
    br, r = np.nonzero(ok)
    order = np.argsort(r * 2 + br, kind="stable")
    br, r = br[order], r[order]
    rows.src = rows.src[r]
    rows.th = {i: v[r] for i, v in rows.th.items()}
    rows.arrays = {n: v[r] for n, v in rows.arrays.items()}
    rows.th[ja], rows.th[jb] = ta[br, r], tb[br, r]
    return len(r) > 0


def _wrist_spherical(fam: Family, Rg: np.ndarray, rows: _Rows) -> bool:
    """Joints 3, 4, 5 (meeting in R) give the rotation ``(R_0 R_1 R_2)^T R_g``."""
    k = fam.omega
    R012 = _Rz(fam, 0, rows.th[0]) @ _Rz(fam, 1, rows.th[1]) @ _Rz(fam, 2, rows.th[2])
    Rw = np.swapaxes(R012, 1, 2) @ Rg[rows.src]
    t3, t4, ok = _sp2(k[3], k[4], k[5], Rw @ k[5])
    if not _expand_pair(rows, ok, 3, t3, 4, t4):
        return False
    R012 = _Rz(fam, 0, rows.th[0]) @ _Rz(fam, 1, rows.th[1]) @ _Rz(fam, 2, rows.th[2])
    Rw = np.swapaxes(R012, 1, 2) @ Rg[rows.src]
    R34 = _Rz(fam, 3, rows.th[3]) @ _Rz(fam, 4, rows.th[4])
    v = _perpendicular(k[5])
    rows.set(5, _sp1(k[5], np.broadcast_to(v, (len(rows.src), 3)), np.einsum("mji,mj->mi", R34, Rw @ v)))
    return True


def _perpendicular(k):
    e = np.zeros(3)
    e[int(np.argmin(np.abs(k)))] = 1.0
    v = e - np.dot(e, k) * k
    return v / np.linalg.norm(v)


def _three_parallel(fam: Family, g: np.ndarray, rows: _Rows) -> bool:
    """UR family: axes 1, 2, 3 parallel to h, axes 4, 5 meeting in X."""
    k, p, X = fam.omega, fam.points, fam.point
    h = k[1]
    Xt = g[:, :3, :3] @ X + g[:, :3, 3]
    K, A, B = _rot_dot(k[0], h, Xt - p[0])
    th, ok = _trig(A, B, float(np.dot(h, X - p[0])) - K)
    if not _expand_one(rows, ok, 0, th):
        return False
    Rg = g[rows.src, :3, :3]
    M = np.swapaxes(_Rz(fam, 0, rows.th[0]), 1, 2) @ Rg      # R_1 R_2 R_3 R_4 R_5
    K, A, B = _rot_dot(k[4], k[5], np.broadcast_to(h, (len(rows.src), 3)))
    th, ok = _trig(A, B, (M @ k[5]) @ h - K)
    if not _expand_one(rows, ok, 4, th):
        return False
    n_r = len(rows.src)
    Rg = g[rows.src, :3, :3]
    R0 = _Rz(fam, 0, rows.th[0])
    M = np.swapaxes(R0, 1, 2) @ Rg
    R4 = _Rz(fam, 4, rows.th[4])
    # R_5^T R_4^T h = M^T h  ->  Rot(k5, t5) (M^T h) = R_4^T h
    rows.set(5, _sp1(k[5], np.einsum("mji,j->mi", M, h), np.einsum("mji,j->mi", R4, h)))
    R5 = _Rz(fam, 5, rows.th[5])
    S = M @ np.swapaxes(R5, 1, 2) @ np.swapaxes(R4, 1, 2)       # Rot(h, sum of signed parallel angles)
    v = _perpendicular(h)
    ts = _sp1(h, np.broadcast_to(v, (n_r, 3)), S @ v)
    Y = p[0] + _rot(k[0], -rows.th[0], Xt[rows.src] - p[0])
    Z = Y - _rot(h, ts, np.broadcast_to(X - p[3], (n_r, 3)))     # = e_1 e_2 (p_3)
    rows.arrays["ts"], rows.arrays["Z"] = ts, Z
    K, A, B = _rot_dot(k[2], p[3] - p[2], np.broadcast_to(p[1] - p[2], (n_r, 3)))
    C = 0.5 * (_dot(p[3] - p[2], p[3] - p[2]) + _dot(p[1] - p[2], p[1] - p[2]) - _dot(Z - p[1], Z - p[1])) - K
    th, ok = _trig(A, B, C)
    if not _expand_one(rows, ok, 2, th):
        return False
    Z = rows.arrays["Z"]
    Z2 = p[2] + _rot(k[2], rows.th[2], np.broadcast_to(p[3] - p[2], Z.shape))
    rows.set(1, _sp1(k[1], Z2 - p[1], Z - p[1]))
    s2, s3 = float(np.sign(np.dot(k[2], h))), float(np.sign(np.dot(k[3], h)))
    rows.set(3, s3 * (rows.arrays["ts"] - rows.th[1] - s2 * rows.th[2]))
    return True


class DecompositionIK(SolverBase):
    """All-solutions closed-form IK by subproblem decomposition (see the module docstring).

    ``solve(Ts_base_tool (N, 4, 4), free_values=None|(F,)|(N, F)) -> IKResult``;
    ``solve_one(T) -> (k, n)``; ``count_solutions(Ts) -> (N,)``.
    """

    kind = "analytic"

    def __init__(self, manipulator, config: DecompositionConfig | None = None):
        self.manipulator = manipulator
        self.config = cfg = config or DecompositionConfig()
        chain = manipulator.chain
        self.n = chain.n
        self.free_index, self.family = choose_free_joint(
            chain, cfg.free_index, cfg.structure_tol, getattr(manipulator, "name", "manipulator"))
        self.lower = np.asarray(manipulator.lower, dtype=float)
        self.upper = np.asarray(manipulator.upper, dtype=float)
        self._chain = chain
        self._M_inv = np.linalg.inv(chain.fk(np.zeros(self.n)))
        self._keep = [j for j in range(self.n) if j != self.free_index]
        from cocoa_db.ik.structure import zero_configuration_axes

        om, pts = zero_configuration_axes(chain)
        self._free_axis = None if self.free_index is None else (om[self.free_index], pts[self.free_index])
        lo, hi = self.lower, self.upper
        self._wide = (lo < -math.pi - 1e-12) | (hi > math.pi + 1e-12)
        self._mid = np.where(np.isfinite(lo) & np.isfinite(hi), (lo + hi) / 2, 0.0)

    @property
    def ik_type(self) -> str:
        return "Transform6D"

    @property
    def structure(self) -> Family:
        return self.family


    # ----- public API ----------------------------------------------------------------------------
    def solve(self, Ts_base_tool, free_values=None, q_ref=None) -> IKResult:
        """All solutions for ``Ts_base_tool (N, 4, 4)``; ``free_values`` None (the grid), ``(F,)``
        or ``(N, F)``. ``q_ref`` is accepted for the common interface and not used."""
        T = check_targets("Transform6D", Ts_base_tool)
        N = len(T)
        fv = self._free_input(free_values, N)
        self._check_q_ref(q_ref, N)
        pose, q, fvals = self._solve_all(T, fv)
        Q, Vd, Fv, Sg = pack_solutions(N, pose, q, fvals, np.zeros(len(pose), bool), self.n)
        res = IKResult(Q, Vd, Fv, Sg, self.free_index, fv, "Transform6D", self.kind)
        if free_values is None and self.config.free_search:
            res = free_search.complete(self, T, None, res)
        return res

    def count_solutions(self, Ts_base_tool, free_values=None, q_ref=None, accept=None) -> np.ndarray:
        """``(N,)`` valid solutions per target over the free values (``accept``: ``q (M, n) -> (M,) bool``)."""
        T = check_targets("Transform6D", Ts_base_tool)
        fv = self._free_input(free_values, len(T))
        pose, q, _ = self._solve_all(T, fv)
        if accept is not None and len(pose):
            pose = pose[np.asarray(accept(q), dtype=bool)]
        return np.bincount(pose, minlength=len(T)).astype(np.int64)


    # ----- the pipeline --------------------------------------------------------------------------
    def _solve_all(self, T, fv):
        """Flat solutions ``(pose (M,), q (M, n), free value (M,))``, pose ascending."""
        N = len(T)
        F = fv.shape[-1]
        tpose = np.repeat(np.arange(N), F)
        tfree = np.broadcast_to(fv, (N, F)).reshape(-1) if fv.ndim == 1 else fv.reshape(-1)
        if self.free_index is not None and self.config.check_limits:
            f, tol = self.free_index, self.config.limit_tol
            inside = (tfree >= self.lower[f] - tol) & (tfree <= self.upper[f] + tol)
            tpose, tfree = tpose[inside], tfree[inside]
        c = int(self.config.chunk_poses)
        parts = [self._solve_targets(T, tpose[i:i + c], tfree[i:i + c]) for i in range(0, len(tpose), c)]
        if not parts:
            return np.zeros(0, np.int64), np.zeros((0, self.n)), np.zeros(0)
        pose = np.concatenate([p[0] for p in parts])
        q = np.concatenate([p[1] for p in parts])
        order = np.argsort(pose, kind="stable")
        return pose[order], q[order], (q[order, self.free_index] if self.free_index is not None else np.zeros(len(pose)))

    def _six_targets(self, T, tpose, tfree):
        """The 6R targets ``g (K, 4, 4)`` of the family's chain (free joint removed, inverted if so)."""
        g = T[tpose] @ self._M_inv
        f = self.free_index
        if f is not None:
            w, pt = self._free_axis
            E = np.tile(np.eye(4), (len(tfree), 1, 1))
            E[:, :3, :3] = axis_angle_rotations(w, -tfree)
            E[:, :3, 3] = pt - E[:, :3, :3] @ pt           # e_f(-v) = e_f(v)^-1
            g = g @ E if f == self.n - 1 else E @ g
        if self.family.reversed:
            g = invert_transforms(g)
        return g

    def _solve_targets(self, T, tpose, tfree):
        fam = self.family
        g = self._six_targets(T, tpose, tfree)
        rows = _Rows(len(g))
        if fam.name == "three_parallel":
            found = _three_parallel(fam, g, rows)
        else:
            W = g[:, :3, :3] @ fam.point + g[:, :3, 3]
            found = _position_spherical(fam, W, rows) and _wrist_spherical(fam, g[:, :3, :3], rows)
        if not found:
            return np.zeros(0, np.int64), np.zeros((0, self.n))
        six = np.stack([rows.th[j] for j in range(6)], axis=1)
        if fam.reversed:
            six = six[:, ::-1]
        q = np.empty((len(six), self.n))
        q[:, self._keep] = six
        if self.free_index is not None:
            q[:, self.free_index] = tfree[rows.src]
        return self._accept(T, tpose[rows.src], q)

    def _accept(self, T, pose, q):
        """Angles to the joints' ranges, limits, FK check and de-duplication."""
        q = wrap_angles(q)
        q = np.where(self._wide, q + TWO_PI * np.round((self._mid - q) / TWO_PI), q)
        ok = np.ones(len(q), bool)
        if self.config.check_limits:
            tol = self.config.limit_tol
            ok = np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=1)
            q = np.clip(q, self.lower, self.upper)
        pose, q = pose[ok], q[ok]
        Tq = self._chain.fk(q)
        dp = np.linalg.norm(Tq[:, :3, 3] - T[pose, :3, 3], axis=1)
        dr = np.linalg.norm(Tq[:, :3, :3] - T[pose, :3, :3], axis=(1, 2)) / math.sqrt(2.0)
        good = (dp <= self.config.fk_tol) & (dr <= self.config.fk_tol)
        pose, q = pose[good], q[good]
        if len(q) > 1:   # double roots met from two sides of a branch: keep one
            key = np.round(wrap_angles(q) / 1e-6).astype(np.int64)
            _, first = np.unique(np.column_stack([pose, key]), axis=0, return_index=True)
            first.sort()
            pose, q = pose[first], q[first]
        return pose, q


def supports(manipulator, free_index=None, tol: float = 1e-9) -> bool:
    """Whether :class:`DecompositionIK` solves ``manipulator`` (no exception)."""
    try:
        choose_free_joint(manipulator.chain, free_index, tol)
    except (RobotModelError, InvalidInput):
        return False
    return True

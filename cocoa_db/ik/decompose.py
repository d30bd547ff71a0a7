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
the rows that have a root, component-wise (a vector is three contiguous arrays; products with
the model's constant axes skip their zero entries, so coordinate axes cost only the terms that
are not zero). The cosine and sine of every root come from the subproblem's own numbers by the
angle-sum rule (``t = atan2(B, A) +- acos(C / rho)``: ``cos t = (A C -+ B s) / rho^2`` with ``s``
the square root of the discriminant), so no cos or sin is evaluated per candidate (numpy's cost
~25 ns each on this machine, 10x an arithmetic operation); the angle is ``atan2`` of them. A
joint's limits are applied as soon as its angle is known (the final test, so only work changes).
Near a double root (a discriminant within rounding of zero) the two roots are one. Every solution
is checked by FK before it is returned (``fk_tol``): the product of exponentials of the chain's
zero-configuration axes on the candidate's cosines and sines (made again from the angle where a
limit clip moved it), against the target pose. Joints wider than 2 pi take the representative
nearest the middle of their range. The 6R target of a spherical family is not formed per target:
``g`` is a per-pose transform composed with the free joint's rotation, and only the three vectors
the stages need (wrist centre, ``R_g k_5``, ``R_g v``) are made, the per-pose part once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik import _vec as V
from cocoa_db.ik import free_search
from cocoa_db.ik.result import IKResult, SolverBase, check_targets, pack_solutions, wrap_angles
from cocoa_db.ik.structure import Family, choose_free_joint, zero_configuration_axes
from cocoa_db.spatial import invert_transforms
from cocoa_db.validate import check_int, check_positive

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
    chunk_poses: int = 8192         #: targets (pose x free value) per vectorised chunk (numpy call overhead ~ 1 us: larger amortises it)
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


# ----- component-wise vectors (cocoa_db.ik._vec): a batch vector is a tuple of 3 arrays, a
# constant one a (3,) array; products with a constant's zero entries are skipped ----------------
def _c(v) -> bool:
    return isinstance(v, np.ndarray)


def _dot(a, b):
    """``a . b`` for constant or batch vectors."""
    if _c(a):
        return float(a @ b) if _c(b) else V.dot(a, b)
    if _c(b):
        return V.dot(b, a)
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a, b):
    """``a - b`` for constant or batch vectors."""
    if _c(a) and _c(b):
        return a - b
    if _c(b):
        return tuple(a[i] - b[i] if b[i] != 0.0 else a[i] for i in range(3))
    if _c(a):
        return tuple(a[i] - b[i] if a[i] != 0.0 else -b[i] for i in range(3))
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a, b):
    """``a + b``, ``b`` constant or batch, ``a`` batch."""
    if _c(b):
        return tuple(a[i] + b[i] if b[i] != 0.0 else a[i] for i in range(3))
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _kcross(k, v):
    """``k x v`` for a constant ``k`` and a constant or batch ``v``."""
    if _c(v):
        return np.cross(k, v)
    return (V.lin([(k[1], v[2]), (-k[2], v[1])]), V.lin([(k[2], v[0]), (-k[0], v[2])]),
            V.lin([(k[0], v[1]), (-k[1], v[0])]))


def _rot(k, cs, v, inverse: bool = False):
    """``Rot(k, +-t) v`` with ``cs = (cos t, sin t)`` arrays; ``v`` constant or batch."""
    return V.rotate(k, cs[0], cs[1], tuple(v) if _c(v) else v, inverse)


def _mat(R, v):
    """``R v`` for a batch rotation ``R[i][j]`` and a constant or batch ``v``."""
    if _c(v):
        return tuple(V.lin([(v[j], R[i][j]) for j in range(3)]) for i in range(3))
    return tuple(R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2] for i in range(3))


def _mat_t(R, v):
    """``R^T v`` for a batch rotation and a batch ``v``."""
    return tuple(R[0][j] * v[0] + R[1][j] * v[1] + R[2][j] * v[2] for j in range(3))


def _rot_dot(k, p, q):
    """``q . Rot(k, t) p = K + A cos t + B sin t``: returns ``(K, A, B)``."""
    K = _dot(p, k) * _dot(q, k)
    return K, _dot(p, q) - K, _dot(q, _kcross(k, p))


def _trig(A, B, C):
    """Roots ``t = phi +- a`` of ``A cos t + B sin t = C`` (``phi = atan2(B, A)``, ``cos a = C / rho``):
    ``(theta, cos, sin)`` each ``(2, M)`` and ``ok (2, M)`` (a double root once). The cosines and
    sines come from ``A, B, C`` by the angle-sum rule (numpy's cos and sin cost ~25 ns each here)."""
    A, B, C = np.broadcast_arrays(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float))
    rho = np.sqrt(A * A + B * B)
    scale = np.maximum(rho, 1e-300)
    x = C / scale
    ok = (rho > 1e-12) & (np.abs(x) <= 1.0 + 1e-12)
    x = np.clip(x, -1.0, 1.0)
    sa = np.sqrt((1.0 - x) * (1.0 + x))
    dup = sa < SNAP            # a within SNAP of 0 or pi: one double root, at a = 0 or pi exactly
    ca = np.where(dup, np.where(x < 0.0, -1.0, 1.0), x)
    sa = np.where(dup, 0.0, sa)
    cp, sp = A / scale, B / scale          # rho = 0: both 0 (and ok False)
    M = np.shape(x)
    c, s, okk = np.empty((2,) + M), np.empty((2,) + M), np.empty((2,) + M, bool)
    u, v = cp * ca, sp * sa
    np.subtract(u, v, out=c[0])
    np.add(u, v, out=c[1])
    u, v = sp * ca, cp * sa
    np.add(u, v, out=s[0])
    np.subtract(u, v, out=s[1])
    okk[0] = ok
    np.logical_and(ok, ~dup, out=okk[1])
    return np.arctan2(s, c), c, s, okk


def _sp1(k, p, q):
    """``(t, cos t, sin t)`` with ``Rot(k, t) p`` along ``q`` (their components across ``k``);
    ``t = 0`` where ``p`` is on the axis."""
    _, A, B = _rot_dot(k, p, q)
    h = np.sqrt(A * A + B * B)
    zero = h == 0.0
    h = np.where(zero, 1.0, h)
    return np.arctan2(B, A), np.where(zero, 1.0, A / h), B / h


def _sp2(k1, k2, p, q):
    """``Rot(k1, t1) Rot(k2, t2) p = q`` (axes meeting at the origin): ``t1, t2 (2, M)``, ``ok (2, M)``."""
    k12 = float(np.dot(k1, k2))
    n = np.cross(k1, k2)
    nn = float(np.dot(n, n))
    P2, Q1 = _dot(p, k2), _dot(q, k1)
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
        c = tuple(alpha * k1[i] + beta * k2[i] + (sgn * n[i]) * gamma for i in range(3))
        t2.append(_sp1(k2, p, c))
        t1.append(_sp1(k1, c, q))
    return tuple(np.stack(a) for a in zip(*t1)), tuple(np.stack(a) for a in zip(*t2)), np.stack([ok, ok & ~dup])


class _Rows:
    """Candidates of one chunk: the target each row solves, the angles found so far with their
    cosines and sines, and per-row arrays carried along. ``inside(j, theta)``: None, or where
    the 6R joint ``j``'s angles ``theta`` are within its limits (rows outside are dropped as soon
    as the angle is known: the same test as the final one, so nothing changes but the work)."""

    def __init__(self, n_targets: int, inside=None):
        self.src = np.arange(n_targets)
        self.th: dict[int, np.ndarray] = {}
        self._cs: dict[int, tuple] = {}
        self.arrays: dict[str, tuple] = {}
        self.inside = inside or (lambda j, th: None)

    def cs(self, j: int) -> tuple:
        return self._cs[j]

    def set(self, j: int, tcs: tuple) -> bool:
        """Joint ``j``'s ``(angle, cos, sin)`` per row; rows outside its limits are dropped.
        False when none is left."""
        ok = self.inside(j, tcs[0])
        if ok is None:
            self.th[j], self._cs[j] = tcs[0], (tcs[1], tcs[2])
            return len(self.src) > 0
        return self.expand(ok[None], {j: tuple(a[None] for a in tcs)})

    def expand(self, ok: np.ndarray, new: dict) -> bool:
        """Keep one row per (row, branch) where ``ok (B, M)``, in row then branch order, with
        ``new[j]`` = ``(angle, cos, sin)`` each ``(B, M)`` as joint ``j``'s; rows outside a new
        joint's limits are dropped too. False when none is left."""
        for j, tcs in new.items():
            lim = self.inside(j, tcs[0])
            if lim is not None:
                ok = ok & lim
        r, br = np.nonzero(ok.T)
        self.src = self.src[r]
        self.th = {i: v[r] for i, v in self.th.items()}
        self._cs = {i: (c[r], s[r]) for i, (c, s) in self._cs.items()}
        self.arrays = {k: V.take(v, r) for k, v in self.arrays.items()}
        for j, (th, c, s) in new.items():
            self.th[j], self._cs[j] = th[br, r], (c[br, r], s[br, r])
        return len(r) > 0


# ----- the families -------------------------------------------------------------------------------
def _sp3(k, p, q, d2):
    """Subproblem 3 on joint ``k`` (through the origin): ``|Rot(k, t) p - q|^2 = d2``, as
    ``(A, B, C)`` of ``A cos t + B sin t = C``."""
    K, A, B = _rot_dot(k, p, q)
    return A, B, 0.5 * (_dot(p, p) + _dot(q, q) - d2) - K


def _position_spherical(fam: Family, W, rows: _Rows) -> bool:
    """Joints 0, 1, 2 carry the wrist centre R to ``W`` (batch vector per target)."""
    k, p, R = fam.omega, fam.points, fam.point
    v = fam.variant
    if v == "01":        # SP3 on 2 (|Z - N| = |W - N|), SP2 on (0, 1)
        N = fam.centre
        dW = _sub(V.take(W, rows.src), N)
        *th, ok = _trig(*_sp3(k[2], R - p[2], N - p[2], _dot(dW, dW)))
        if not rows.expand(ok, {2: th}):
            return False
        Z = _add(_rot(k[2], rows.cs(2), R - p[2]), p[2] - N)
        t0, t1, ok = _sp2(k[0], k[1], Z, _sub(V.take(W, rows.src), N))
        return rows.expand(ok, {0: t0, 1: t1})
    if v == "12":        # SP3 on 0 (|Rot(k0, -t0)(W - p0) - (N - p0)| = |R - N|), SP2 on (1, 2)
        N = fam.centre
        Wp = _sub(V.take(W, rows.src), p[0])
        *th, ok = _trig(*_sp3(k[0], N - p[0], Wp, float(np.dot(R - N, R - N))))
        if not rows.expand(ok, {0: th}):
            return False
        Y = _add(_rot(k[0], rows.cs(0), _sub(V.take(W, rows.src), p[0]), inverse=True), p[0] - N)
        t1, t2, ok = _sp2(k[1], k[2], R - N, Y)
        return rows.expand(ok, {1: t1, 2: t2})
    if v == "1|2":       # SP4 on 0 (height along h = k1), SP3 on 2, SP1 on 1
        h = k[1]
        K, A, B = _rot_dot(k[0], h, _sub(V.take(W, rows.src), p[0]))
        *th, ok = _trig(A, B, float(np.dot(h, R - p[0])) - K)
        if not rows.expand(ok, {0: th}):
            return False
        Y = _add(_rot(k[0], rows.cs(0), _sub(V.take(W, rows.src), p[0]), inverse=True), p[0])
        Yp = _sub(Y, p[1])
        *th, ok = _trig(*_sp3(k[2], R - p[2], p[1] - p[2], _dot(Yp, Yp)))
        rows.arrays["Y"] = Y
        if not rows.expand(ok, {2: th}):
            return False
        Z = _add(_rot(k[2], rows.cs(2), R - p[2]), p[2] - p[1])
        return rows.set(1, _sp1(k[1], Z, _sub(rows.arrays["Y"], p[1])))
    # "0|1": SP4 on 2 (height along h = k0), SP3 on 1, SP1 on 0
    h = k[0]
    K, A, B = _rot_dot(k[2], R - p[2], h)
    *th, ok = _trig(A, B, _dot(h, _sub(V.take(W, rows.src), p[2])) - K)
    if not rows.expand(ok, {2: th}):
        return False
    Wr = V.take(W, rows.src)
    Z = _add(_rot(k[2], rows.cs(2), R - p[2]), p[2] - p[1])          # Z - p1
    Wp = _sub(Wr, p[0])
    *th, ok = _trig(*_sp3(k[1], Z, p[0] - p[1], _dot(Wp, Wp)))
    rows.arrays["Z"] = Z
    if not rows.expand(ok, {1: th}):
        return False
    Z1 = _add(_rot(k[1], rows.cs(1), rows.arrays["Z"]), p[1] - p[0])
    return rows.set(0, _sp1(k[0], Z1, _sub(V.take(W, rows.src), p[0])))


def _wrist_spherical(fam: Family, Rk5, Rv, rows: _Rows) -> bool:
    """Joints 3, 4, 5 (meeting in R) give the rotation ``(R_0 R_1 R_2)^T R_g``; ``Rk5``, ``Rv``:
    ``R_g k_5`` and ``R_g v`` per target (``v`` a unit vector across ``k_5``)."""
    k = fam.omega

    def back(x):   # (R_0 R_1 R_2)^T x
        for j in (0, 1, 2):
            x = _rot(k[j], rows.cs(j), x, inverse=True)
        return x

    t3, t4, ok = _sp2(k[3], k[4], k[5], back(V.take(Rk5, rows.src)))
    if not rows.expand(ok, {3: t3, 4: t4}):
        return False
    v = _perpendicular(k[5])
    x = back(V.take(Rv, rows.src))
    x = _rot(k[4], rows.cs(4), _rot(k[3], rows.cs(3), x, inverse=True), inverse=True)
    return rows.set(5, _sp1(k[5], v, x))


def _perpendicular(k):
    e = np.zeros(3)
    e[int(np.argmin(np.abs(k)))] = 1.0
    v = e - np.dot(e, k) * k
    return v / np.linalg.norm(v)


def _three_parallel(fam: Family, Rg, tg, rows: _Rows) -> bool:
    """UR family: axes 1, 2, 3 parallel to h, axes 4, 5 meeting in X."""
    k, p, X = fam.omega, fam.points, fam.point
    h = k[1]
    Xt = _add(_mat(Rg, X), tg)                                    # g X, per target
    K, A, B = _rot_dot(k[0], h, _sub(Xt, p[0]))                  # SP4 on 0: h . e_0^-1 g X = h . X
    *th, ok = _trig(A, B, float(np.dot(h, X - p[0])) - K)
    if not rows.expand(ok, {0: th}):
        return False
    Rr = [[Rg[i][j][rows.src] for j in range(3)] for i in range(3)]
    Mk5 = _rot(k[0], rows.cs(0), _mat(Rr, k[5]), inverse=True)   # R_0^T R_g k_5 = R_1..R_5 k_5
    K, A, B = _rot_dot(k[4], k[5], h)                            # SP4 on 4: h . R_4 k_5 = h . M k_5
    *th, ok = _trig(A, B, _dot(h, Mk5) - K)
    if not rows.expand(ok, {4: th}):
        return False
    Rr = [[Rg[i][j][rows.src] for j in range(3)] for i in range(3)]
    # R_5^T R_4^T h = M^T h  ->  Rot(k5, t5) (M^T h) = R_4^T h
    MTh = _mat_t(Rr, _rot(k[0], rows.cs(0), h))
    if not rows.set(5, _sp1(k[5], MTh, _rot(k[4], rows.cs(4), h, inverse=True))):
        return False
    Rr = [[Rg[i][j][rows.src] for j in range(3)] for i in range(3)]
    v = _perpendicular(h)
    x = _rot(k[5], rows.cs(5), _rot(k[4], rows.cs(4), v, inverse=True), inverse=True)
    Sv = _rot(k[0], rows.cs(0), _mat(Rr, x), inverse=True)      # Rot(h, sum of signed parallel angles) v
    ts = _sp1(h, v, Sv)
    cts = ts[1:]
    Y = _rot(k[0], rows.cs(0), _sub(V.take(Xt, rows.src), p[0]), inverse=True)     # e_0^-1 g X - p0
    Z = _sub(_add(Y, p[0] - p[1]), _rot(h, cts, X - p[3]))      # e_1 e_2 (p_3) - p1
    rows.arrays["ts"], rows.arrays["Z"] = ts, Z
    *th, ok = _trig(*_sp3(k[2], p[3] - p[2], p[1] - p[2], _dot(Z, Z)))
    if not rows.expand(ok, {2: th}):
        return False
    Z2 = _add(_rot(k[2], rows.cs(2), p[3] - p[2]), p[2] - p[1])
    if not rows.set(1, _sp1(k[1], Z2, rows.arrays["Z"])):
        return False
    s2, s3 = float(np.sign(np.dot(k[2], h))), float(np.sign(np.dot(k[3], h)))
    # the third parallel angle from the sum: its cosine and sine by the angle-sum rule
    (ts, ct, st), (c1, s1), (c2, s2_) = rows.arrays["ts"], rows.cs(1), rows.cs(2)
    c12, s12 = c1 * c2 - s1 * s2_ * s2, s1 * c2 + s2 * c1 * s2_          # angle t1 + s2 t2
    c3, s3_ = ct * c12 + st * s12, st * c12 - ct * s12                   # angle ts - t1 - s2 t2
    return rows.set(3, (wrap_angles(s3 * (ts - rows.th[1] - s2 * rows.th[2])), c3, s3 * s3_))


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
        om, pts = zero_configuration_axes(chain)
        # entries within rounding of zero made zero, so the kernels skip their products (the
        # stock URDFs' rpy leave 2e-16 and, on the UR5, 1e-11 in axes that are coordinate axes)
        om, pts = _snap_unit(om, 1e-10), _snap(pts, 1e-15)
        self._axes = (om, pts)
        fam = self.family
        self._fam = replace(fam, omega=_snap_unit(fam.omega, 1e-10), points=_snap(fam.points, 1e-15),
                            point=_snap(fam.point, 1e-15), centre=_snap(fam.centre, 1e-15))
        self._M = chain.fk(np.zeros(self.n))
        self._free_axis = None if self.free_index is None else (om[self.free_index], pts[self.free_index])
        lo, hi = self.lower, self.upper
        self._wide = (lo < -math.pi - 1e-12) | (hi > math.pi + 1e-12)
        finite = np.isfinite(lo) & np.isfinite(hi)
        self._mid = np.where(finite, (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)) / 2, 0.0)
        # a wide joint centred on 0 keeps every angle of (-pi, pi] (the shift to the middle is 0)
        self._wide &= self._mid != 0.0
        #: joints whose limits can reject an angle in (-pi, pi] (after the wide joints' shift)
        self._limited = cfg.check_limits & ((lo > -math.pi) | (hi < math.pi) | self._wide)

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
        flat = lambda a: np.broadcast_to(a, (N, F)).reshape(-1)   # noqa: E731  (F,) shared or (N, F)
        # the cosines and sines of the free values before a shared grid is repeated per pose
        tfree, tc, ts = flat(fv), flat(np.cos(fv)), flat(np.sin(fv))
        if self.free_index is not None and self.config.check_limits:
            f, tol = self.free_index, self.config.limit_tol
            inside = (tfree >= self.lower[f] - tol) & (tfree <= self.upper[f] + tol)
            tpose, tfree, tc, ts = tpose[inside], tfree[inside], tc[inside], ts[inside]
        # a free value given twice for a pose repeats its solutions in another target: then the
        # de-duplication looks across targets (a sort), else only among one target's <= 8 rows
        srt = np.sort(np.atleast_2d(fv), axis=1)
        across = bool(np.any(srt[:, 1:] == srt[:, :-1]))
        c = int(self.config.chunk_poses)
        G = T @ self._M_inv                                   # g before the free joint, per pose
        GH = (G, invert_transforms(G) if self.family.reversed else G)
        parts = [self._solve_targets(T, GH, tpose[i:i + c], tfree[i:i + c], (tc[i:i + c], ts[i:i + c]), across)
                 for i in range(0, len(tpose), c)]
        if not parts:
            return np.zeros(0, np.int64), np.zeros((0, self.n)), np.zeros(0)
        # already ascending: targets are pose-major and every stage keeps the rows' order
        pose = np.concatenate([p[0] for p in parts])
        q = np.concatenate([p[1] for p in parts])
        return pose, q, (q[:, self.free_index] if self.free_index is not None else np.zeros(len(pose)))

    def _six_targets(self, G, tpose, cs):
        """The 6R targets ``g`` of the family's chain (free joint removed, inverted if so), as a
        batch transform ``(R[i][j], t[i])`` of arrays ``(K,)``."""
        # G = T M^-1 per pose (made once per call), then per target
        R = [[np.ascontiguousarray(G[tpose, i, j]) for j in range(3)] for i in range(3)]
        t = tuple(np.ascontiguousarray(G[tpose, i, 3]) for i in range(3))
        f = self.free_index
        if f is not None:
            w, pt = self._free_axis
            if f == self.n - 1:     # g e_f(v)^-1: rows rotated by Rot(w, v); t + R (pt - Rot(w, -v) pt)
                rows = [_rot(w, cs, tuple(R[i]), inverse=False) for i in range(3)]
                d = _sub(pt, _rot(w, cs, pt, inverse=True))
                t = tuple(t[i] + R[i][0] * d[0] + R[i][1] * d[1] + R[i][2] * d[2] for i in range(3))
                R = [list(r) for r in rows]
            else:                   # e_f(v)^-1 g: columns rotated by Rot(w, -v); pt + Rot(w, -v)(t - pt)
                cols = [_rot(w, cs, (R[0][j], R[1][j], R[2][j]), inverse=True) for j in range(3)]
                R = [[cols[j][i] for j in range(3)] for i in range(3)]
                t = _add(_rot(w, cs, _sub(t, pt), inverse=True), pt)
        if self.family.reversed:
            Rt = [[R[j][i] for j in range(3)] for i in range(3)]
            t = tuple(-(Rt[i][0] * t[0] + Rt[i][1] * t[1] + Rt[i][2] * t[2]) for i in range(3))
            R = Rt
        return R, t

    def _target_vectors(self, G, tpose, cs, point, dirs):
        """``g point`` and ``R_g d`` for each ``d`` in ``dirs`` per target (batch vectors), ``g``
        the 6R target of :meth:`_six_targets`, without forming it: ``g`` is ``H`` (``G = T M^-1``
        or its inverse, per pose) composed with the free joint's motion; what ``H`` does is done
        once per pose, and only the free rotation per target. ``G``: ``H`` per pose."""
        f, rev = self.free_index, self.family.reversed
        # the free motion e_f(-v) (free last) or e_f(-v) on the left (free first); inverted chain:
        # g = (G e)^-1 = e^-1 G^-1 (free last: outer) or G^-1 e^-1 (free first: inner)
        outer = f is not None and ((f == 0) != rev)
        inv_sign = not rev       # the free rotation is Rot(w, -v) (e_f(-v)); on the inverted chain Rot(w, v)
        vecs = [point] + list(dirs)
        if f is None or outer:
            out = []
            for x, is_pt in zip(vecs, [True] + [False] * len(dirs)):
                y = G[:, :3, :3] @ x + (G[:, :3, 3] if is_pt else 0.0)       # per pose
                y = tuple(np.ascontiguousarray(y[tpose, i]) for i in range(3))
                if f is not None:
                    w, pt = self._free_axis
                    y = _add(_rot(w, cs, _sub(y, pt) if is_pt else y, inverse=inv_sign), pt) if is_pt else \
                        _rot(w, cs, y, inverse=inv_sign)
                out.append(y)
            return out
        # inner: g x = H (p + Rot(w, -+v)(x - p)): H's images of the parts along, across and
        # normal to w per pose, combined with cos v and sin v per target
        w, pt = self._free_axis
        sg = -1.0 if inv_sign else 1.0
        out = []
        for x, is_pt in zip(vecs, [True] + [False] * len(dirs)):
            y = np.asarray(x, float) - (pt if is_pt else 0.0)
            par, perp, nrm = np.dot(w, y) * w + (pt if is_pt else 0.0), y - np.dot(w, y) * w, np.cross(w, y)
            A = G[:, :3, :3] @ par + (G[:, :3, 3] if is_pt else 0.0)
            B, C = G[:, :3, :3] @ perp, G[:, :3, :3] @ nrm
            out.append(tuple(A[tpose, i] + cs[0] * B[tpose, i] + (sg * cs[1]) * C[tpose, i] for i in range(3)))
        return out

    def _solve_targets(self, T, GH, tpose, tfree, tcs, across):
        fam = self._fam
        rows = _Rows(len(tpose), self._inside)
        if fam.name == "three_parallel":
            Rg, tg = self._six_targets(GH[0], tpose, tcs)
            found = _three_parallel(fam, Rg, tg, rows)
        else:
            W, Rk5, Rv = self._target_vectors(GH[1], tpose, tcs, fam.point, (fam.omega[5], _perpendicular(fam.omega[5])))
            found = _position_spherical(fam, W, rows) and _wrist_spherical(fam, Rk5, Rv, rows)
        if not found:
            return np.zeros(0, np.int64), np.zeros((0, self.n))
        cols, cs, exact = [None] * self.n, [None] * self.n, [True] * self.n
        for j in range(6):
            jj = self._keep[5 - j if fam.reversed else j]
            cols[jj], cs[jj] = rows.th[j], rows.cs(j)
        if self.free_index is not None:
            cols[self.free_index] = tfree[rows.src]
            cs[self.free_index] = (tcs[0][rows.src], tcs[1][rows.src])
            exact[self.free_index] = False
        return self._accept(T, tpose[rows.src], rows.src, cols, cs, exact, across)

    def _fk_error(self, T, pose, cs):
        """Position (m) and rotation (``|dR|_F / sqrt 2``) error against ``T[pose]`` of the
        configurations whose joint ``j`` has cosines and sines ``cs[j] (2, M)``, by the product of
        exponentials of the chain's zero-configuration axes (``e_0(q_0) ... e_{n-1}(q_{n-1}) M``),
        component-wise."""
        om, pts = self._axes
        M = self._M
        x = tuple(np.full(len(pose), M[i, 3]) for i in range(3))
        # two columns of the rotation; the third is their cross product (a rotation's)
        d = [tuple(np.full(len(pose), M[i, j]) for i in range(3)) for j in range(2)]
        for j in range(self.n - 1, -1, -1):
            cs_j = cs[j]
            x = _add(_rot(om[j], cs_j, _sub(x, pts[j])), pts[j])
            d = [_rot(om[j], cs_j, dj) for dj in d]
        Tp = T[pose]
        dp = np.sqrt(sum((x[i] - Tp[:, i, 3]) ** 2 for i in range(3)))
        a, b = d
        d.append((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))
        dr = np.sqrt(sum((d[j][i] - Tp[:, i, j]) ** 2 for i in range(3) for j in range(3)) / 2.0)
        return dp, dr

    def _inside(self, j6: int, th):
        """Where the 6R joint ``j6``'s angles ``th`` (in ``[-pi, pi]``) are within the chain joint's
        limits, by :meth:`_accept`'s test; None when every angle is (or limits are off)."""
        j = self._keep[5 - j6 if self.family.reversed else j6]
        if not self._limited[j]:
            return None
        q = np.where(th <= -math.pi, th + TWO_PI, th)
        if self._wide[j]:
            q = q + TWO_PI * np.round((self._mid[j] - q) / TWO_PI)
        tol = self.config.limit_tol
        return (q >= self.lower[j] - tol) & (q <= self.upper[j] + tol)

    def _accept(self, T, pose, src, cols, cs, exact, across):
        """Angles to the joints' ranges, limits, FK check and de-duplication; ``(pose (M,), q (M, n))``.
        ``cols[j] (M,)``: joint ``j``'s angles, in ``[-pi, pi]`` where ``exact[j]`` (atan2's, or
        wrapped already) and wrapped here otherwise; ``cs[j]``: their cosines and sines, so the FK check needs no
        trigonometry (where a limit clip moved an angle they are made again from the clipped value)."""
        tol = self.config.limit_tol
        ok = None
        for j in range(self.n):
            qj = cols[j]
            qj = np.where(qj <= -math.pi, qj + TWO_PI, qj) if exact[j] else wrap_angles(qj)   # to (-pi, pi]
            if self._wide[j]:
                qj = qj + TWO_PI * np.round((self._mid[j] - qj) / TWO_PI)
            if self._limited[j]:
                inside = (qj >= self.lower[j] - tol) & (qj <= self.upper[j] + tol)
                ok = inside if ok is None else ok & inside
            cols[j] = qj
        if ok is not None:
            pose, src = pose[ok], src[ok]
            cols = [c[ok] for c in cols]
            cs = [(c[ok], s[ok]) for c, s in cs]
        if self.config.check_limits:
            for j in range(self.n):
                qc = np.clip(cols[j], self.lower[j], self.upper[j])
                moved = qc != cols[j]
                if moved.any():
                    c, s = cs[j][0].copy(), cs[j][1].copy()
                    c[moved], s[moved] = np.cos(qc[moved]), np.sin(qc[moved])
                    cs[j], cols[j] = (c, s), qc
        dp, dr = self._fk_error(T, pose, cs)
        good = np.flatnonzero((dp <= self.config.fk_tol) & (dr <= self.config.fk_tol))
        pose, src = pose[good], src[good]
        q = np.empty((len(good), self.n))
        for j in range(self.n):
            q[:, j] = cols[j][good]
        if len(q) > 1:   # double roots met from two sides of a branch: keep one (same pose, same angles to 1e-6)
            h = pose.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            for j in range(self.n):
                qj = wrap_angles(q[:, j]) if self._wide[j] else q[:, j]
                h = (h ^ np.round(qj * 1e6).astype(np.int64).astype(np.uint64)) * np.uint64(0x100000001B3)
            if across:
                _, first = np.unique(h, return_index=True)
                keep = np.zeros(len(q), bool)
                keep[first] = True
            else:       # a target's rows are consecutive, at most 8: compare each with the 7 before
                keep = np.ones(len(q), bool)
                for d in range(1, 8):
                    keep[d:] &= ~((h[d:] == h[:-d]) & (src[d:] == src[:-d]))
            if not keep.all():
                pose, q = pose[keep], q[keep]
        return pose, q


def _snap(a: np.ndarray, tol: float) -> np.ndarray:
    return np.where(np.abs(a) < tol, 0.0, a)


def _snap_unit(axes: np.ndarray, tol: float) -> np.ndarray:
    """Unit axes ``(k, 3)`` with entries below ``tol`` made zero (and renormalised: the FK check
    and the structure tolerance absorb the ~tol change of direction)."""
    a = _snap(axes, tol)
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def supports(manipulator, free_index=None, tol: float = 1e-9) -> bool:
    """Whether :class:`DecompositionIK` solves ``manipulator`` (no exception)."""
    try:
        choose_free_joint(manipulator.chain, free_index, tol)
    except (RobotModelError, InvalidInput):
        return False
    return True

"""Closed-form, all-solutions IK for S-R-S arms (spherical shoulder pair, elbow, spherical
wrist), derived from the robot model and vectorised over (pose, free value, branch).

The decomposition, in product-of-exponentials form with the zero-configuration axes
``omega[i]`` of :mod:`cocoa_db.ik.structure` (``e_i`` = the rigid motion of joint ``i``):

1. The wrist centre ``W`` of the target is fixed by the pose: ``W = T_base_tool @ r`` with
   ``r`` the wrist point in the tool frame (the wrist joints do not move it).
2. With the free joint fixed, the shoulder pair rotates about ``N`` and so keeps ``|W - N|``;
   only the elbow changes it: ``A cos q_e + B sin q_e = K(|W - N|)`` gives 0, 1 or 2 elbow
   angles (law of cosines; Paden-Kahan subproblem 3).
3. The shoulder pair moves the elbow-rotated wrist centre onto ``W``: two rotations about
   intersecting axes (Paden-Kahan subproblem 2), 0, 1 or 2 solutions.
4. The wrist rotation ``Q = (R_0 ... R_e)^T R_target M^T`` is split into three rotations
   about axes through ``R``: subproblem 2 on the last axis, then subproblem 1: 2 solutions.

So up to 2 x 2 x 2 = 8 solutions per free value. Every step is written on scalar products
with the model's constant axes, so it runs as a few hundred numpy element-wise operations
over flat arrays of candidates, pruned after each step (unreachable wrist centres, joint
limits), with no Python loop over poses.

Degenerate configurations return what exists: a double root gives one solution; where the
model has a self-motion (two joint axes aligned: straight elbow, wrist axes in line, wrist
centre on a shoulder axis) one representative is returned, flagged ``singular``; no NaN
leaves the solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik import _vec as V
from cocoa_db.ik import free_search
from cocoa_db.ik.lean import GridSRS, ScalarSRS, free_floats, rigid_floats
from cocoa_db.ik.result import IK_TYPES, IKResult, SolverBase, check_targets, pack_solutions, wrap_angles
from cocoa_db.ik.structure import ArmStructure, analyse_structure
from cocoa_db.validate import check_array, check_choice, check_int, check_positive

TWO_PI = 2.0 * math.pi
#: |gamma| / |q| below which subproblem 2's two roots are one double root. Rounding splits a
#: true double root by ~sqrt(eps) = 1.5e-8 (the square root of a discriminant that is zero up to
#: eps); a threshold at that level let one split root fall outside a joint limit that the true
#: root touches (CoCoA's shoulder pitch at +-pi/2 is both its limit and the tangency). Taking
#: gamma = 0 costs only gamma^2 / |q| <= 1e-14 |q| of position: the error is quadratic in gamma.
SP2_SNAP = 1e-7


@dataclass(frozen=True)
class AnalyticConfig:
    """Options of :class:`AnalyticIK` (all serialised into ``ik.<manip>.h5``)."""

    free_index: int | None = 0      #: 0-based free joint: 0 (the first, default, as in the thesis) or 2; None for 6 joints
    free_inc: float = 0.1           #: rad, spacing of the default free-joint grid (OpenRAVE's default)
    ik_type: str = "Transform6D"    #: "Transform6D", "Translation3D" (tool position) or "Rotation3D" (tool orientation)
    check_limits: bool = True       #: drop solutions outside the joint limits (IKTest sets False)
    limit_tol: float = 1e-9         #: rad, slack on the limits; accepted values are clipped onto them
    chunk_poses: int = 1024         #: poses per vectorised chunk: ~75k (elbow row, free value) pairs screened (up to 10% faster than 256, 2048)
    structure_tol: float = 1e-9     #: m, largest offset accepted as zero when reading the structure
    free_search: bool = True        #: solve(T) without free values also brackets the free joint where the grid finds nothing (ik.free_search)

    def __post_init__(self):
        check_choice("ik_type", self.ik_type, IK_TYPES)
        check_positive("free_inc", self.free_inc)
        check_positive("limit_tol", self.limit_tol, strict=False)
        check_positive("structure_tol", self.structure_tol)
        check_int("chunk_poses", self.chunk_poses, low=1)
        if self.free_index is not None:
            check_int("free_index", self.free_index)
        for name in ("check_limits", "free_search"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidInput(f"{name} must be True or False, got {getattr(self, name)!r}")


def _sp2_constants(w1: np.ndarray, w2: np.ndarray) -> dict:
    """Constants of subproblem 2 for unit axes ``w1``, ``w2`` through a common point."""
    n = np.cross(w1, w2)
    w12 = float(np.dot(w1, w2))
    return {"w1": w1, "w2": w2, "w12": w12, "D": w12 * w12 - 1.0, "n": n, "nn": float(np.dot(n, n)),
            "m1": np.cross(w1, n), "m2": np.cross(n, w2)}


def _sp2(k: dict, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1, qperp2, scale, snap: float, force=None):
    """Subproblem 2: ``Rot(w1, t1) Rot(w2, t2) p = q`` (``|p| = |q|``) from scalar products
    (``P1 = w1.p, P2 = w2.p, Pn = n.p, Pm2 = m2.p``; ``Q1 = w1.q`` ...; ``qperp2 = |q - Q1 w1|^2``
    summed component-wise; ``scale = |q|^2``).

    ``c = alpha w1 + beta w2 + gamma n`` with ``gamma^2 nn = qperp2 - (P2 - w12 Q1)^2 / nn``
    (the component of ``c`` along ``n``; written so that a small ``gamma`` keeps its digits).
    Returns ``ok`` (a solution exists), ``dup`` (the branches coincide) and the atan2 arguments
    ``(y2, x2)`` of ``t2`` and ``(y1, x1)`` of ``t1``, each ``(2, M)`` for ``gamma = +-|gamma|``.
    """
    w12, D = k["w12"], k["D"]
    if w12 == 0.0:
        alpha, beta = Q1, P2
    else:
        alpha = (w12 * P2 - Q1) / D
        beta = (w12 * Q1 - P2) / D
    g2, ok = _sp2_exists(k, P2, Q1, qperp2, scale)
    # gamma <= snap |q|: one (double) root; and within snap of the part of q across w1, else
    # near q || w1 (a wrist close to singular) t1 = atan2 of that small part turns by O(1)
    dup = g2 <= (snap * snap) * np.minimum(scale, qperp2)
    if force is not None:      # p or q on an axis: c = p (or q) exactly, gamma = 0
        dup = dup | force
    gamma = np.sqrt(np.where(dup, 0.0, np.maximum(g2, 0.0)))
    G = np.stack([gamma, -gamma])

    def comb(*terms):
        """Sum of products, skipping factors that are the float 0 (a constant of the model)."""
        out = None
        for t in terms:
            if any(isinstance(f, float) and f == 0.0 for f in t):
                continue
            v = t[0]
            for f in t[1:]:
                v = v if (isinstance(f, float) and f == 1.0) else v * f
            out = v if out is None else out + v
        return 0.0 if out is None else out

    # t2 = SP1(w2, p -> c); with w12 = 0, beta = P2 and beta P2 - P2^2 vanishes exactly
    y2 = comb((alpha, Pn), (G, Pm2))
    x2 = comb((alpha, P1), (G, Pn)) if w12 == 0.0 else comb((alpha, P1), (beta, P2), (-1.0, P2, P2), (G, Pn))
    # t1 = SP1(w1, c -> q); with w12 = 0, alpha = Q1 and alpha Q1 - Q1^2 vanishes exactly
    y1 = comb((beta, Qn), (G, Qm1))
    x1 = comb((beta, Q2), (G, Qn)) if w12 == 0.0 else comb((alpha, Q1), (beta, Q2), (-1.0, Q1, Q1), (G, Qn))
    shape = G.shape
    y2, x2, y1, x1 = (np.broadcast_to(v, shape) for v in (y2, x2, y1, x1))
    return ok, dup, (y2, x2), (y1, x1)


def _sp2_exists(k: dict, P2, Q1, qperp2, scale):
    """``(gamma^2 nn, ok)`` of :func:`_sp2` (its existence test alone, element-wise, so it can
    run on every candidate before the rest runs on the survivors)."""
    w12, nn = k["w12"], k["nn"]
    e2 = P2 if w12 == 0.0 else P2 - w12 * Q1
    g2 = qperp2 - e2 * e2 if nn == 1.0 else (qperp2 - e2 * e2 / nn) / nn
    # near tangency the error of gamma := 0 is sqrt(-g2): accept only rounding (1e-7 |q|)
    return g2, g2 >= -1e-14 * scale



def _branch_take(arrays, br, idx):
    """``a[br, idx]`` for each ``(2, M)`` array of branches (a broadcast row read once; the
    rest through one flat index, ~3x faster than numpy's two-array fancy indexing)."""
    flat = None
    out = []
    for a in arrays:
        if a.strides[0] == 0:
            out.append(a[0][idx])
            continue
        if flat is None:
            flat = br * a.shape[1] + idx
        out.append(a.reshape(-1)[flat])
    return out


class _FreeValues(NamedTuple):
    """The free-joint values of one chunk, flattened."""

    values: np.ndarray        #: (F,) shared by every pose, or (n * F,) pose-major, rad
    cos: np.ndarray           #: cos(values)
    sin: np.ndarray           #: sin(values)
    ok: np.ndarray | None     #: within the free joint's limits (None: not checked)
    count: int                #: F, values per pose
    shared: bool              #: one grid for every pose


class _ElbowSolutions(NamedTuple):
    """The elbow angles of one chunk (step 2), one row per (pose, elbow branch)."""

    pose: np.ndarray          #: (E,) pose index
    theta: np.ndarray         #: (E,) elbow angle, rad
    cos: np.ndarray           #: (E,) cos(theta)
    sin: np.ndarray           #: (E,) sin(theta)
    xe: tuple                 #: 3 x (E,) the wrist centre (or tool point) after the elbow, m
    dW: tuple                 #: 3 x (n_p,) target point minus the shoulder point N, m


class AnalyticIK(SolverBase):
    """All-solutions closed-form IK of an S-R-S manipulator (see the module docstring).

    ``solve(Ts_base_tool (N, 4, 4)) -> IKResult`` with ``q (N, S, n)``; ``solve_one(T) -> (k, n)``;
    ``count_solutions(Ts) -> (N,)``, equal to ``solve(Ts).valid.sum(-1)``.
    """

    kind = "analytic"

    def __init__(self, manipulator, config: AnalyticConfig | None = None, structure: ArmStructure | None = None):
        self.manipulator = manipulator
        self.config = config or AnalyticConfig()
        cfg = self.config
        chain = manipulator.chain
        self.structure = structure or analyse_structure(
            chain, cfg.free_index if chain.n == 7 else None, cfg.structure_tol, getattr(manipulator, "name", "manipulator"))
        st = self.structure
        self.n = st.n
        self.free_index = st.free_index
        if not st.elbow_per_pose:
            raise RobotModelError(
                f"analytic IK for {getattr(manipulator, 'name', 'manipulator')!r} with free joint {st.free_index} is not "
                f"supported: the free joint's axis must pass through the shoulder point (use kind='numeric')")
        self.lower = np.asarray(manipulator.lower, dtype=float)
        self.upper = np.asarray(manipulator.upper, dtype=float)
        self._prepare()
        self._scalar = ScalarSRS(self) if self.ik_type == "Transform6D" else None
        self._gridsrs = GridSRS(self._scalar) if self._scalar is not None else None
        self._grid_cs = None

    def _lean_one(self, T_base_tool, free_values, q_ref):
        """One pose: with its free values given, the compiled kernel
        (:mod:`~cocoa_db.ik.srs_kernel`; without numba :class:`~cocoa_db.ik.lean.ScalarSRS` for
        one value, :class:`~cocoa_db.ik.lean.GridSRS` for several: the batched order); without,
        the free grid (:meth:`_lean_grid`). None on a self-motion or input the full validation
        must see."""
        if self._scalar is None or q_ref is not None:
            return None
        kernel = self._gridsrs.kernel()
        if kernel is not None and (free_values is not None or self.free_index is None):
            q = kernel.one(T_base_tool, free_values)   # one value: validated in the kernel
            if q is not None:
                return q
        r = rigid_floats(T_base_tool)
        if r is None:
            return None
        if free_values is None and self.free_index is not None:
            return self._lean_grid(r, T_base_tool)
        vals = free_floats(free_values, self.free_index is not None)
        if vals is None:
            return None
        if kernel is not None:
            return kernel.given(T_base_tool, np.array(vals))
        if len(vals) == 1:
            s = self._scalar.solve(r, vals[0])
            return None if s is None else np.array(s, dtype=float).reshape(len(s), self.n)
        if self.free_index is None:
            return None
        v = np.array(vals)
        return self._gridsrs.solve(r, v, np.cos(v), np.sin(v))

    def _lean_grid(self, r: list, T: np.ndarray):
        """The free grid (its values, cosines and sines kept: they depend on the configuration
        only) for the target ``T`` (``r`` its entries): the compiled kernel, or without numba
        :class:`~cocoa_db.ik.lean.GridSRS`; None for the batched path."""
        if self._grid_cs is None:
            grid = self.free_grid()
            self._grid_cs = (grid, np.cos(grid), np.sin(grid))
        kernel = self._gridsrs.kernel()
        q = self._gridsrs.solve(r, *self._grid_cs) if kernel is None else kernel.grid(T, *self._grid_cs)
        if q is None or (len(q) == 0 and self.config.free_search and self.config.check_limits):
            return None
        return q

    # ----- constants -----------------------------------------------------------------------
    def _prepare(self) -> None:
        st = self.structure
        om, pts = st.omega, st.points
        a, b = st.pair
        e = st.elbow
        w0, w1, w2 = st.wrist
        self._N = st.shoulder_point
        self._R = st.wrist_point
        # elbow: x_e(q_e) = X0 + Xc cos + Xs sin for the wrist centre
        pe, we = pts[e], om[e]
        u = self._R - pe
        self._elbow = (pe, we)
        self._Xe = (pe + np.dot(we, u) * we, u - np.dot(we, u) * we, np.cross(we, u))
        self._sh = _sp2_constants(om[a], om[b])
        self._wr = _sp2_constants(om[w0], om[w1])
        pw = om[w2]
        kw = self._wr
        self._wrP = (float(np.dot(kw["w1"], pw)), float(np.dot(kw["w2"], pw)), float(np.dot(kw["n"], pw)),
                     float(np.dot(kw["m2"], pw)))
        al = V.axis_aligned(pw)
        if al is not None:
            vref = np.zeros(3)
            vref[(al[0] + 1) % 3] = 1.0
        else:
            j = int(np.argmin(np.abs(pw)))
            ej = np.zeros(3)
            ej[j] = 1.0
            vref = ej - np.dot(ej, pw) * pw
            vref /= np.linalg.norm(vref)
        self._vref = vref
        self._vref_perp = np.cross(pw, vref)
        MR = st.M[:3, :3]
        self._MRt_pw = MR.T @ pw     # Rt' k = R_target (M_R^T k)
        self._MRt_v = MR.T @ vref
        self._T0 = st.M[:3, 3]
        # limits
        lo, hi = self.lower, self.upper
        self._wide = (lo < -math.pi - 1e-12) | (hi > math.pi + 1e-12)
        self._mid = np.where(np.isfinite(lo) & np.isfinite(hi), (lo + hi) / 2, 0.0)
        self._canon = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, self._mid)

    # ----- public API ----------------------------------------------------------------------
    @property
    def ik_type(self) -> str:
        return self.config.ik_type


    def solve(self, Ts_base_tool, free_values=None, q_ref=None) -> IKResult:
        """All solutions for a batch of targets.

        ``Ts_base_tool``: ``(N, 4, 4)`` tool poses in the manipulator's base frame (for
        Translation3D also ``(N, 3)`` positions, for Rotation3D ``(N, 3, 3)`` rotations).
        ``free_values``: None (the :meth:`free_grid`), ``(F,)`` for every pose, or ``(N, F)``
        per pose. ``q_ref``: ``(n,)`` or ``(N, n)``; for Translation3D the wrist joints, for
        Rotation3D the joints before the wrist, are taken from it (default zeros).
        Returns an :class:`IKResult` with ``q (N, S, n)``, ``valid (N, S)``.
        """
        T, fv, qr = self._inputs(Ts_base_tool, free_values, q_ref)
        parts = [self._run(T[s], fv[s] if fv.ndim == 2 else fv, None if qr is None else qr[s], True)
                 for s in self._chunks(len(T))]
        pose = np.concatenate([p[0] + s.start for p, s in zip(parts, self._chunks(len(T)))]) if parts else np.zeros(0, int)
        q = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, self.n))
        fvals = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
        sing = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0, bool)
        Q, Vd, Fv, Sg = pack_solutions(len(T), pose, q, fvals, sing, self.n)
        res = IKResult(Q, Vd, Fv, Sg, self.free_index, fv, self.ik_type, self.kind)
        if free_values is None and self.config.free_search:
            res = free_search.complete(self, T, qr, res)
        return res

    def free_critical_values(self, T: np.ndarray) -> np.ndarray | None:
        """``(P, 8)`` free values (NaN-padded) where the shoulder pair's subproblem 2 gains or
        loses its roots, per target ``T (P, 4, 4)`` (Transform6D). The free axis passes through
        N, so one side of subproblem 2 is fixed and the other's component along a shoulder axis
        is a sinusoid of the free value; roots exist while that component lies in
        ``w12 X +- sqrt(nn (|d|^2 - X^2))`` (X the fixed side's component; a straight elbow makes
        that a single value, so the free joint is fixed by the wrist centre)."""
        f = self.free_index
        if f is None or self.ik_type != "Transform6D" or len(T) == 0:
            return None
        W, _ = self._position_target(T, None)
        elbow = self._elbow_stage(W, None)
        P = len(T)
        out = np.full((P, 8), np.nan)
        if elbow is None:
            return out
        sh, om = self._sh, self.structure.omega[f]
        w12, nn = sh["w12"], sh["nn"]
        d = np.stack([elbow.dW[i][elbow.pose] for i in range(3)], axis=1)         # W - N per elbow row
        pe = np.stack([elbow.xe[i] - self._N[i] for i in range(3)], axis=1)      # x_e - N
        dd = np.einsum("ij,ij->i", d, d)
        first = not (f == 2 or f > self.structure.pair[1])
        # the moving side m(v) = Rot(om, -+v) . x: its component along axis w: K + A cos v + B sin v
        w, x, fixed = (sh["w1"], d, pe @ sh["w2"]) if first else (sh["w2"], pe, d @ sh["w1"])
        K = (om @ w) * (x @ om)
        A = x @ w - K
        B = x @ np.cross(om, w) if first else -(x @ np.cross(om, w))
        half = np.sqrt(np.maximum(nn * (dd - fixed * fixed), 0.0))
        rho, phi = np.hypot(A, B), np.arctan2(B, A)
        cols = []
        for c in (w12 * fixed + half, w12 * fixed - half):
            x_ = (c - K) / np.where(rho > 0, rho, 1.0)
            ok = (rho > 1e-12) & (np.abs(x_) <= 1.0 + 1e-12)
            ac = np.arccos(np.clip(x_, -1.0, 1.0))
            for v in (phi + ac, phi - ac):
                v = self._fit(f, wrap_angles(v))[0]
                cols.append(np.where(ok, v, np.nan))
        vals = np.stack(cols, axis=1)                                           # (E, 4)
        rank = np.arange(len(elbow.pose)) - np.searchsorted(elbow.pose, elbow.pose)
        for r in range(2):
            sel = rank == r
            out[elbow.pose[sel], 4 * r:4 * r + 4] = vals[sel]
        return out

    def count_solutions(self, Ts_base_tool, free_values=None, q_ref=None, accept=None) -> np.ndarray:
        """``(N,)`` int: the number of valid solutions of each target summed over the free
        values (None: the grid, without :mod:`~cocoa_db.ik.free_search`), exactly
        ``solve(..., free_values=free_grid())`` ``.valid.sum(-1)`` but without assembling the joint vectors
        (the reachability database's fast path). ``accept``: a function ``q (M, n) -> (M,)
        bool``; only the solutions it accepts are counted (then the joint vectors are made).
        An :class:`~cocoa_db.self_collision.ArmSelfCollision` as ``accept`` counts the same,
        faster: each table is applied once its joints are solved, the wrist step in a
        compiled loop (:mod:`cocoa_db.ik.wrist_count`; without numba, the path above)."""
        T, fv, qr = self._inputs(Ts_base_tool, free_values, q_ref)
        out = np.zeros(len(T), dtype=np.int64)
        staged = self._staged(accept)
        for s in self._chunks(len(T)):
            args = (T[s], fv[s] if fv.ndim == 2 else fv, None if qr is None else qr[s])
            if accept is None:
                out[s] = self._run(*args, False)
            elif staged is not None:
                out[s] = self._count_staged(*args, staged)
            else:
                pose, q = self._run(*args, True)[:2]
                out[s] = np.bincount(pose[np.asarray(accept(q), dtype=bool)], minlength=s.stop - s.start)
        return out

    def _staged(self, accept):
        """For an :class:`~cocoa_db.self_collision.ArmSelfCollision` ``accept`` (Transform6D,
        numba present): ``(tables, the joints they look up, the kernel's constants, the
        kernel)``, cached per tables; else None."""
        from cocoa_db.self_collision import ArmSelfCollision

        if not isinstance(accept, ArmSelfCollision) or self.ik_type != "Transform6D":
            return None
        cache = getattr(self, "_staged_cache", None)
        if cache is not None and cache[0] is accept:
            return cache
        from cocoa_db.ik import wrist_count

        kernel = wrist_count.kernel()
        if kernel is None:
            return None
        need = {j for t in accept.tables for j in t.joints}
        self._staged_cache = (accept, need, wrist_count.pack(self), kernel)
        return self._staged_cache

    def _count_staged(self, T, fv, qr, staged):
        """:meth:`count_solutions` of one chunk with self-collision tables ``staged``
        (:meth:`_staged`): numpy for the elbow, the compiled loops (:mod:`cocoa_db.ik.wrist_count`)
        for the shoulder candidates, the shoulder pair and the wrist, then numpy for the angles
        the tables look up (:meth:`_count_accepted`); candidates on a self-motion take the
        numpy path."""
        sc, need, (C, K), (solve, solve_grid) = staged
        n_p = len(T)
        free = self._free_values(fv)
        W, u_pt = self._position_target(T, qr)
        elbow = self._elbow_stage(W, u_pt)
        if elbow is None:
            return np.zeros(n_p, dtype=np.int64)
        Rt = T[:, :3, :3]
        g, h = Rt @ self._MRt_pw, Rt @ self._MRt_v
        f = self.free_index
        if free.shared and f is not None and not (f == 2 or f > self.structure.pair[1]):
            # the free joint before the pair, one grid: the loop makes the candidates itself
            E, F = len(elbow.pose), free.count
            pE = np.stack([x - n for x, n in zip(elbow.xe, self._N)], axis=1)
            out, hb = np.empty((12, 4 * E * F)), np.empty((E * F, 2), dtype=np.int64)
            fok = np.ones(F, dtype=bool) if free.ok is None else free.ok
            S, nhb = solve_grid(C, K, elbow.pose, pE, np.stack(W, axis=1), np.stack(elbow.dW, axis=1), elbow.cos,
                                elbow.sin, free.cos, free.sin, fok, g, h, out, hb, np.zeros((self.n, 2)))
            back = (hb[:nhb, 0], hb[:nhb, 1])
        else:
            cand = self._shoulder_candidates(W, elbow, free)
            if cand is None:
                return np.zeros(n_p, dtype=np.int64)
            c_e, c_pose, c_key, p, qv = cand
            flat = [np.ascontiguousarray(x, dtype=float) for x in (*p, *qv)]
            out, handback = np.empty((12, 4 * len(c_e))), np.zeros(len(c_e), dtype=bool)
            S = solve(C, K, c_pose, c_key, c_e, *flat, free.cos, free.sin, elbow.cos, elbow.sin, g, h, out, handback,
                      np.zeros((self.n, 2)))
            back = (c_e[handback], c_key[handback])
        counts = self._count_accepted(sc, need, out, S, elbow, free, n_p)
        if len(back[0]):
            c_e, c_key = back
            c_pose = elbow.pose[c_e]
            p, qv = self._shoulder_vectors(W, elbow, free, c_e, c_pose, c_key)
            res = self._from_candidates(T, n_p, qr, elbow, free, (c_e, c_pose, c_key, p, qv), True)
            counts += np.bincount(res[0][sc.free(res[1])], minlength=n_p)
        return counts

    def _count_accepted(self, sc, need, out, S: int, elbow: _ElbowSolutions, free: _FreeValues, n_p: int):
        """``(n_p,)`` the solutions in the first ``S`` columns of a compiled loop's ``out`` that
        the tables ``sc`` call free: the joint values they look up (``need``) as :meth:`solve`
        makes them (numpy's atan2 on the loop's arguments, the range representative, the clip)."""
        e_row, key = out[10, :S].astype(np.int64), out[11, :S].astype(np.int64)
        (a, b), (w0, w1, w2), e = self.structure.pair, self.structure.wrist, self.structure.elbow
        cols = {j: self._clip(j, self._output_angle(j, out[2 * k, :S], out[2 * k + 1, :S]))
                for k, j in enumerate((a, b, w0, w1, w2)) if j in need}
        if self.free_index in need:
            cols[self.free_index] = free.values[key]
        if e in need:
            cols[e] = self._clip(e, elbow.theta[e_row])
        ok = np.ones(S, dtype=bool)
        for t in sc.tables:
            ok &= ~t.lookup_columns(cols)
        return np.bincount(elbow.pose[e_row[ok]], minlength=n_p)

    def _chunks(self, n: int):
        c = int(self.config.chunk_poses)
        return [slice(i, min(i + c, n)) for i in range(0, n, c)]

    def _inputs(self, Ts, free_values, q_ref):
        T = check_targets(self.ik_type, Ts)
        N = len(T)
        fv = self._free_input(free_values, N)
        qr = self._check_q_ref(q_ref, N)
        return T, fv, qr

    # ----- angle bookkeeping ---------------------------------------------------------------
    def _fit(self, j: int, theta: np.ndarray):
        """Bring angles of joint ``j`` to the representative nearest its range middle and
        test the limits; returns ``(theta, ok)`` (``ok`` None when limits are not checked)."""
        if self._wide[j]:
            theta = theta + TWO_PI * np.round((self._mid[j] - theta) / TWO_PI)
        if not self.config.check_limits:
            return theta, None
        tol = self.config.limit_tol
        lo, hi = self.lower[j], self.upper[j]
        ok = (theta >= lo - tol) & (theta <= hi + tol)
        return theta, ok

    def _clip(self, j, theta):
        if self.config.check_limits:
            return np.clip(theta, self.lower[j], self.upper[j])
        return theta

    def _inside(self, j: int, y, x):
        """Limit test of the angle ``atan2(y, x)`` of joint ``j`` without computing it:
        ``cos(theta - mid) >= cos(half + tol)``; None when every angle is allowed (or the
        limits are not checked). The same test decides in :meth:`solve` and :meth:`count_solutions`."""
        if not self.config.check_limits:
            return None
        lo, hi = self.lower[j], self.upper[j]
        tol = self.config.limit_tol
        if not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo + 2 * tol >= TWO_PI:
            return None
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) + tol
        if half >= math.pi:
            return None
        xr = x if mid == 0.0 else x * math.cos(mid) + y * math.sin(mid)
        ch = math.cos(half)
        lim = (x * x + y * y) * (ch * ch)          # (h cos(half))^2, no square root
        if ch >= 0.0:
            return (xr >= 0.0) & (xr * xr >= lim)
        return (xr >= 0.0) | (xr * xr <= lim)

    def _canon_ok(self, j: int) -> bool:
        if not self.config.check_limits:
            return True
        c, tol = self._canon[j], self.config.limit_tol
        return bool(self.lower[j] - tol <= c <= self.upper[j] + tol)

    def _output_angle(self, j, y, x, degenerate=None):
        """Angles of survivors: atan2, the canonical value where degenerate, the representative
        nearest the range middle for joints wider than 2 pi."""
        th = np.arctan2(y, x)
        if degenerate is not None and np.any(degenerate):
            th = np.where(degenerate, self._canon[j], th)
        if self._wide[j]:
            th = th + TWO_PI * np.round((self._mid[j] - th) / TWO_PI)
        return th

    @staticmethod
    def _cos_sin(y, x, degenerate, canon):
        """Cosine and sine of ``atan2(y, x)`` (``canon`` where ``degenerate``) without trigonometry."""
        h = np.hypot(x, y)
        if degenerate is not None and np.any(degenerate):
            h = np.where(degenerate, 1.0, h)
            c = np.where(degenerate, math.cos(canon), x / h)
            s = np.where(degenerate, math.sin(canon), y / h)
            return c, s
        h = np.where(h > 0.0, h, 1.0)
        return x / h, y / h

    # ----- the pipeline --------------------------------------------------------------------
    def _run(self, T: np.ndarray, fv: np.ndarray, qr, want: bool):
        """Solve one chunk. ``fv``: ``(F,)`` shared or ``(n, F)`` per pose.
        Returns ``(pose_idx, q (M, n), free (M,), singular (M,))`` or counts ``(n,)``."""
        if self.ik_type == "Rotation3D":
            return self._run_rotation(T, fv, qr, want)
        n_p = len(T)
        free = self._free_values(fv)
        W, u_pt = self._position_target(T, qr)
        elbow = self._elbow_stage(W, u_pt)
        if elbow is None:
            return self._empty(n_p, want)
        cand = self._shoulder_candidates(W, elbow, free)
        if cand is None:
            return self._empty(n_p, want)
        return self._from_candidates(T, n_p, qr, elbow, free, cand, want)

    def _from_candidates(self, T, n_p, qr, elbow: _ElbowSolutions, free: _FreeValues, cand, want: bool):
        """Steps 3 and 4 of :meth:`_run` for the shoulder candidates ``cand`` (of
        :meth:`_shoulder_candidates`)."""
        st = self.structure
        f = self.free_index
        a, b = st.pair
        e = st.elbow
        c_e, c_pose, c_key, p, qv = cand
        shoulder = self._shoulder_stage(p, qv, want)
        if shoulder is None:
            return self._empty(n_p, want)
        ci, rot_a, rot_b, th_a, th_b, deg_b, sing = shoulder
        s_pose, s_key, s_e = c_pose[ci], c_key[ci], c_e[ci]
        # counting needs only joint b's angle (a straight elbow's self-motion moves it)
        cols = {a: th_a, b: th_b, e: elbow.theta[s_e]} if want else {b: th_b}
        if self.ik_type == "Translation3D":
            return self._finish_translation(n_p, qr, s_pose, s_key, free.values, cols, sing, want)
        rots = {a: rot_a, b: rot_b, e: (elbow.cos[s_e], elbow.sin[s_e])}
        if f is not None:
            rots[f] = (free.cos[s_key], free.sin[s_key])
        return self._wrist(T, n_p, s_pose, s_key, free.values, rots, cols, sing, want, deg_b=deg_b)

    def _free_values(self, fv: np.ndarray) -> _FreeValues:
        """The free-joint values of a chunk flattened (``(F,)`` or ``(n * F,)``), with their
        cosines, sines and limit test."""
        f = self.free_index
        fvf = fv.reshape(-1)
        ok = None
        if f is not None and self.config.check_limits:
            tol = self.config.limit_tol
            ok = (fvf >= self.lower[f] - tol) & (fvf <= self.upper[f] + tol)
        return _FreeValues(fvf, np.cos(fvf), np.sin(fvf), ok, fv.shape[-1], fv.ndim == 1)

    def _wrist_reference(self, qr, n_p: int) -> np.ndarray:
        """``(n_p, 3)`` wrist joints taken from ``q_ref`` (zeros without one)."""
        w0, w1, w2 = self.structure.wrist
        return np.zeros((n_p, 3)) if qr is None else qr[:, [w0, w1, w2]]

    def _position_target(self, T: np.ndarray, qr):
        """The point the position stage places, per pose: the wrist centre (Transform6D) or
        the tool origin (Translation3D), as 3 arrays ``(n_p,)``. Also ``u_pt``: None (the
        point moved by the elbow is the constant wrist point R) or ``(n_p, 3)`` the tool
        origin at the wrist joints of ``q_ref``, before the elbow."""
        st = self.structure
        pt = T[:, :3, 3]
        if self.ik_type == "Transform6D":
            Wv = pt + T[:, :3, :3] @ st.wrist_in_tool
            u_pt = None
        else:
            Wv = pt
            w0, w1, w2 = st.wrist
            qw = self._wrist_reference(qr, len(T))
            off = np.broadcast_to(self._T0 - self._R, (len(T), 3))
            vec = tuple(np.ascontiguousarray(off[:, i]) for i in range(3))
            for j, col in ((w2, 2), (w1, 1), (w0, 0)):
                vec = V.rotate(st.omega[j], np.cos(qw[:, col]), np.sin(qw[:, col]), vec)
            u_pt = np.stack([self._R[i] + vec[i] for i in range(3)], axis=1)
        return tuple(np.ascontiguousarray(Wv[:, i]) for i in range(3)), u_pt

    def _elbow_stage(self, W, u_pt) -> _ElbowSolutions | None:
        """Step 2 (law of cosines, per pose: the free joint's axis passes through N): 0, 1 or
        2 elbow angles for each target point, within the elbow's limits; None if there is none."""
        e = self.structure.elbow
        N = self._N
        pe, we = self._elbow
        dW = (W[0] - N[0], W[1] - N[1], W[2] - N[2])
        d2 = V.norm2(dW)
        v = N - pe
        if u_pt is None:
            X0, Xc, Xs = self._Xe
            uu = float(np.dot(self._R - pe, self._R - pe))
            uw = float(np.dot(we, self._R - pe))
            A = float(np.dot(Xc, v))
            B = float(np.dot(Xs, v))
        else:
            U = u_pt - pe
            uw = U @ we
            uu = np.einsum("ij,ij->i", U, U)
            Xc = U - uw[:, None] * we
            Xs = np.cross(we, U)
            X0 = pe + uw[:, None] * we
            A = Xc @ v
            B = Xs @ v
        K = 0.5 * (uu + float(np.dot(v, v)) - d2) - uw * float(np.dot(we, v))
        rho = np.hypot(A, B)
        phi = np.arctan2(B, A)
        xr = K / rho
        reach = np.abs(xr) <= 1.0 + 1e-12
        acs = np.arccos(np.clip(xr, -1.0, 1.0))
        snap = 1e-7
        lowdup = acs < snap
        highdup = acs > math.pi - snap
        acs = np.where(lowdup, 0.0, np.where(highdup, math.pi, acs))
        dup_e = lowdup | highdup
        th_e = np.stack([wrap_angles(phi + acs), wrap_angles(phi - acs)])  # (2, n_p)
        ok_e = np.stack([reach, reach & ~dup_e])
        th_e, lim = self._fit(e, th_e)
        if lim is not None:
            ok_e &= lim
        ei_pose, ei_branch = np.nonzero(ok_e.T)
        the = th_e[ei_branch, ei_pose]
        if len(the) == 0:
            return None
        ce, se = np.cos(the), np.sin(the)
        # the wrist centre (or tool point) after the elbow: x_e = X0 + Xc cos + Xs sin
        if u_pt is None:
            xe = tuple(X0[i] + Xc[i] * ce + Xs[i] * se for i in range(3))
        else:
            xe = tuple(X0[ei_pose, i] + Xc[ei_pose, i] * ce + Xs[ei_pose, i] * se for i in range(3))
        return _ElbowSolutions(ei_pose, the, ce, se, xe, dW)

    @staticmethod
    def _candidates(pose: np.ndarray, free: _FreeValues):
        """Every ``(row, free value)`` pair for rows of ``pose`` (``(E,)`` pose indices), the
        free values outside the limits dropped: ``(c_row, c_pose, c_key)`` with ``c_key`` the
        index into ``free.values``; None if none is left."""
        F = free.count
        c_e = np.repeat(np.arange(len(pose)), F)
        c_pose = pose[c_e]
        c_free = np.tile(np.arange(F), len(pose))
        c_key = c_free if free.shared else c_pose * F + c_free
        if free.ok is not None:
            keep = free.ok[c_key]
            if not keep.all():
                c_e, c_pose, c_key = c_e[keep], c_pose[keep], c_key[keep]
        if len(c_e) == 0:
            return None
        return c_e, c_pose, c_key

    def _shoulder_candidates(self, W, elbow: _ElbowSolutions, free: _FreeValues):
        """The ``(elbow row, free value)`` pairs that may have a shoulder solution, with their
        subproblem-2 vectors. On CoCoA's reachability grid ~80% of the pairs have none, so
        :meth:`_shoulder_exists` screens the ``(E, F)`` product first, in a few operations
        and with a margin (a superset of :func:`_sp2_exists`, which then decides exactly on
        the survivors). Returns None or ``(c_e, c_pose, c_key, p, qv)``, elbow-row major,
        ``c_key`` the index into ``free.values``."""
        E, F = len(elbow.pose), free.count
        if free.shared:
            cos, sin = free.cos[None, :], free.sin[None, :]
            ok = None if free.ok is None or free.ok.all() else free.ok[None, :]
        else:
            keys = elbow.pose[:, None] * F + np.arange(F)
            cos, sin = free.cos[keys], free.sin[keys]
            ok = None if free.ok is None else free.ok[keys]
        mask = self._shoulder_exists(elbow, cos, sin)
        if ok is not None:
            mask = mask & ok
        idx = np.flatnonzero(np.broadcast_to(mask, (E, F)))
        if len(idx) == 0:
            return None
        c_e = idx // F
        c_key = idx - c_e * F
        c_pose = elbow.pose[c_e]
        if not free.shared:
            c_key = c_key + c_pose * F
        p, qv = self._shoulder_vectors(W, elbow, free, c_e, c_pose, c_key)
        return c_e, c_pose, c_key, p, qv

    def _shoulder_exists(self, elbow: _ElbowSolutions, cos, sin):
        """``(E, F)`` (or broadcasting to it) bool, True where subproblem 2 on the shoulder
        pair may have a root for elbow row x free value (``cos``, ``sin``: ``(1, F)`` or
        ``(E, F)``). The free axis passes through N, so it keeps ``|q| = |W - N|`` and only
        one scalar product varies with the free value, as ``S = K + A cos v + B sin v``:
        ``w1 . q`` when the free joint precedes the pair, ``w2 . p`` when it follows it. The
        test is ``_sp2_exists``'s ``gamma^2 nn >= 0`` written on S, with a margin of 1e-9 of
        the squared lengths (rounding is ~1e-16 of them): it never drops a pair that
        :func:`_sp2_exists` keeps."""
        st, sh = self.structure, self._sh
        f = self.free_index
        d = np.stack([dw[elbow.pose] for dw in elbow.dW], axis=1)          # (E, 3) W - N
        u = np.stack([x - n for x, n in zip(elbow.xe, self._N)], axis=1)  # (E, 3) x_e - N
        dd, uu = np.einsum("ij,ij->i", d, d), np.einsum("ij,ij->i", u, u)
        w1, w2, w12, nn = sh["w1"], sh["w2"], sh["w12"], sh["nn"]
        margin = (1e-9 * (1.0 + 1.0 / nn)) * (dd + uu)
        if f is None:
            Q1, P2 = d @ w1, u @ w2
            return ((dd - Q1 * Q1) - (P2 - w12 * Q1) ** 2 / nn >= -margin)[:, None]
        wf = st.omega[f]
        first = not (f == 2 or f > st.pair[1])
        # S(v) = w . Rot(wf, -+v) x: A cos v + B sin v + K
        w, x = (w1, d) if first else (w2, u)
        K = (wf @ w) * (x @ wf)
        A = x @ w - K
        B = -(x @ np.cross(w, wf)) if first else x @ np.cross(w, wf)
        S = A[:, None] * cos + B[:, None] * sin
        if np.any(K != 0.0):
            S = S + K[:, None]
        if first:
            P2 = (u @ w2)[:, None]
            if w12 == 0.0:   # CoCoA: |w1 . q| <= sqrt(|q|^2 - (w2 . p)^2 / nn), two passes
                return S * S <= dd[:, None] - P2 * P2 / nn + margin[:, None]
            return (dd[:, None] - S * S) - (P2 - w12 * S) ** 2 / nn >= -margin[:, None]
        Q1 = d @ w1
        e2 = S - (w12 * Q1)[:, None]
        return (dd - Q1 * Q1)[:, None] - e2 * e2 / nn >= -margin[:, None]

    def _shoulder_vectors(self, W, elbow: _ElbowSolutions, free: _FreeValues, c_e, c_pose, c_key):
        """The subproblem-2 vectors of each candidate, relative to N: ``p`` (the point after
        the elbow, and after the free joint when it follows the pair) and ``q`` (the target,
        with the free joint undone when it precedes the pair)."""
        st = self.structure
        f = self.free_index
        b = st.pair[1]
        xe, Np = elbow.xe, self._N
        if f == 2 or (f is not None and f > b):
            # p = e_f(x_e) - N per candidate, q = W - N per pose
            pf, wf = st.points[f], st.omega[f]
            xr_ = (xe[0][c_e] - pf[0], xe[1][c_e] - pf[1], xe[2][c_e] - pf[2])
            xr_ = V.rotate(wf, free.cos[c_key], free.sin[c_key], xr_)
            p = (xr_[0] + (pf[0] - Np[0]), xr_[1] + (pf[1] - Np[1]), xr_[2] + (pf[2] - Np[2]))
            return p, V.take(elbow.dW, c_pose)
        pE = (xe[0] - Np[0], xe[1] - Np[1], xe[2] - Np[2])
        p = V.take(pE, c_e)
        if f is None:
            return p, V.take(elbow.dW, c_pose)
        # q = e_f^-1 W - N = R_f^T (W - p_f) + p_f - N
        pf, wf = st.points[f], st.omega[f]
        y = (W[0][c_pose] - pf[0], W[1][c_pose] - pf[1], W[2][c_pose] - pf[2])
        y = V.rotate(wf, free.cos[c_key], free.sin[c_key], y, inverse=True)
        return p, (y[0] + (pf[0] - Np[0]), y[1] + (pf[1] - Np[1]), y[2] + (pf[2] - Np[2]))

    def _shoulder_stage(self, p, qv, want: bool):
        """Step 3 (subproblem 2 on the shoulder pair): 2 branches per candidate within the
        pair's limits. Returns None or ``(ci, (cos, sin) of a, (cos, sin) of b, theta_a,
        theta_b, deg_b, singular)`` for the surviving rows ``ci`` of the candidates."""
        sh = self._sh
        a, b = self.structure.pair
        P1, P2, Pn, Pm2 = V.dot(sh["w1"], p), V.dot(sh["w2"], p), V.dot(sh["n"], p), V.dot(sh["m2"], p)
        pp = V.norm2(p)
        Q1, Q2, Qn, Qm1 = V.dot(sh["w1"], qv), V.dot(sh["w2"], qv), V.dot(sh["n"], qv), V.dot(sh["m1"], qv)
        qq = V.norm2(qv)
        q_perp = V.perp2(sh["w1"], qv, Q1)
        deg_b = V.perp2(sh["w2"], p, P2) <= 1e-16 * pp   # p along axis b: q_b is arbitrary
        deg_a = q_perp <= 1e-16 * qq                      # q along axis a: q_a is arbitrary
        ok, dup, (y2, x2), (y1, x1) = _sp2(sh, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1, q_perp, qq, SP2_SNAP,
                                           force=deg_a | deg_b)
        okb = np.stack([ok, ok & ~dup])
        for j, (y_, x_), dg in ((a, (y1, x1), deg_a), (b, (y2, x2), deg_b)):
            ins = self._inside(j, y_, x_)
            if ins is not None:
                okb &= (ins | dg) if self._canon_ok(j) else (ins & ~dg)
        ci, br = np.nonzero(okb.T)   # candidate-major: keeps the pose order
        if len(ci) == 0:
            return None
        da, db = deg_a[ci], deg_b[ci]
        y1, x1, y2, x2 = _branch_take((y1, x1, y2, x2), br, ci)
        rot_a = self._cos_sin(y1, x1, da, self._canon[a])
        rot_b = self._cos_sin(y2, x2, db, self._canon[b])
        if want:
            th_a, th_b = self._output_angle(a, y1, x1, da), self._output_angle(b, y2, x2, db)
        else:   # counting: only the straight-elbow representatives need the angle (see _wrist)
            th_a = np.zeros(len(ci))
            th_b = np.where(db, self._output_angle(b, np.zeros(1), np.ones(1), np.ones(1, dtype=bool))[0], 0.0)
        return ci, rot_a, rot_b, th_a, th_b, db, da | db

    def _finish_translation(self, n_p, qr, s_pose, s_key, fvf, cols, sing, want):
        """Translation3D: the wrist joints come from ``q_ref``, tested against their limits."""
        w0, w1, w2 = self.structure.wrist
        qw = self._wrist_reference(qr, n_p)
        cols = {**cols, w0: qw[s_pose, 0], w1: qw[s_pose, 1], w2: qw[s_pose, 2]}
        okw = np.ones(len(s_pose), dtype=bool)
        if self.config.check_limits:
            for j in (w0, w1, w2):
                _, lim = self._fit(j, cols[j])
                okw &= lim
        return self._finish(n_p, s_pose, s_key, fvf, cols, sing, okw, want)

    def _run_rotation(self, T, fv, qr, want):
        """Rotation3D: the joints before the wrist from ``q_ref``, the free joint on the grid."""
        st = self.structure
        f = self.free_index
        a, b = st.pair
        e = st.elbow
        n_p = len(T)
        free = self._free_values(fv)
        cand = self._candidates(np.arange(n_p), free)
        if cand is None:
            return self._empty(n_p, want)
        _, c_pose, c_key = cand
        qr = np.zeros((n_p, self.n)) if qr is None else qr
        if self.config.check_limits:
            keep = np.ones(len(c_pose), dtype=bool)
            for j in (a, b, e):
                _, lim = self._fit(j, qr[:, j])
                keep &= lim[c_pose]
            c_pose, c_key = c_pose[keep], c_key[keep]
        rots, cols = {}, {}
        for j in (a, b, e):
            th = qr[c_pose, j]
            rots[j] = (np.cos(th), np.sin(th))
            cols[j] = th
        if f is not None:
            rots[f] = (free.cos[c_key], free.sin[c_key])
        sing = np.zeros(len(c_pose), dtype=bool)
        return self._wrist(T, n_p, c_pose, c_key, free.values, rots, cols, sing, want)

    def _margin(self, j, th):
        lo, hi = self.lower[j], self.upper[j]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            return np.full(np.shape(th), np.inf)
        return np.minimum(th - lo, hi - th)

    def _split(self, ja, jb, tha, thb, sigma):
        """On a self-motion ``th_a + sigma th_b = const`` (joints ``ja``, ``jb`` in line) pick
        the representative farthest inside both joints' limits (three candidates: ``jb``
        mid-range, ``ja`` mid-range, halfway)."""
        C = tha + sigma * thb
        cands = []
        for tb in (np.full_like(thb, self._mid[jb]),
                   np.clip(wrap_angles(sigma * (C - self._mid[ja])), self.lower[jb], self.upper[jb])):
            cands.append(tb)
        cands.append(0.5 * (cands[0] + cands[1]))
        best_a, best_b, best_m = tha, thb, np.minimum(self._margin(ja, tha), self._margin(jb, thb))
        for tb in cands:
            ta = wrap_angles(C - sigma * tb)
            ta = ta + TWO_PI * np.round((self._mid[ja] - ta) / TWO_PI) if self._wide[ja] else ta
            m = np.minimum(self._margin(ja, ta), self._margin(jb, tb))
            better = m > best_m
            best_a, best_b, best_m = np.where(better, ta, best_a), np.where(better, tb, best_b), np.maximum(m, best_m)
        return best_a, best_b

    def _wrist(self, T, n_p, s_pose, s_key, fvf, rots, cols, sing, want, deg_b=None):
        """Step 4, the spherical wrist for each shoulder solution: 2 branches. ``deg_b``: the
        shoulder's second joint is in line with the first wrist joint (straight elbow)."""
        w0, w1, w2 = self.structure.wrist
        kw = self._wr
        gq, hq = self._wrist_frame_vectors(T, s_pose, rots)
        P1, P2, Pn, Pm2 = self._wrP
        Q1, Q2, Qn, Qm1 = V.dot(kw["w1"], gq), V.dot(kw["w2"], gq), V.dot(kw["n"], gq), V.dot(kw["m1"], gq)
        q_perp = V.perp2(kw["w1"], gq, Q1)
        deg0 = q_perp <= 1e-16   # last axis in line with the first wrist axis
        ok, dup, (y2, x2), (y1, x1) = _sp2(kw, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1, q_perp, 1.0, SP2_SNAP, force=deg0)
        okw = np.stack([ok, ok & ~dup])
        movable = deg0 if deg_b is None else (deg0 | deg_b)   # th0 can still be shifted below
        ins0 = self._inside(w0, y1, x1)
        if ins0 is not None:
            okw &= ins0 | movable
        ins1 = self._inside(w1, y2, x2)
        if ins1 is not None:
            okw &= ins1
        si, br = np.nonzero(okw.T)
        if len(si) == 0:
            return self._empty(n_p, want)
        d0 = deg0[si]
        y1, x1, y2, x2 = _branch_take((y1, x1, y2, x2), br, si)
        y6, x6 = self._last_wrist_arguments(hq, si, y1, x1, y2, x2, d0)
        keep = self._inside(w2, y6, x6)
        mv = movable[si]
        out = {j: col[si] for j, col in cols.items()} if want or np.any(mv) else {}
        th0 = th1 = th2 = None
        if want:
            th0 = self._output_angle(w0, y1, x1, d0)
            th1 = self._output_angle(w1, y2, x2)
            th2 = self._output_angle(w2, y6, x6)
        if np.any(mv):
            keep, th0, th2 = self._along_self_motions(
                np.flatnonzero(mv), si, (y1, x1), (y6, x6), d0, Q1, deg_b, rots, out, keep, th0, th2, want)
        if want:
            out[w0], out[w1], out[w2] = th0, th1, th2
        if not want:
            return self._finish(n_p, s_pose[si], None, fvf, out, None, keep, want)
        return self._finish(n_p, s_pose[si], s_key[si], fvf, out, sing[si] | d0, keep, want)

    def _wrist_frame_vectors(self, T, s_pose, rots):
        """``Q k`` for the two reference directions ``k`` (the last wrist axis and ``vref``):
        ``R_target M^T k`` taken back through the joints before the wrist, per candidate."""
        st = self.structure
        Rt = T[:, :3, :3]
        g = Rt @ self._MRt_pw   # (n_p, 3): R_target M^T omega_w2
        h = Rt @ self._MRt_v
        gq = tuple(col[s_pose] for col in g.T.copy())   # contiguous columns gather ~3x faster
        hq = tuple(col[s_pose] for col in h.T.copy())
        # Q k = R_{n-4}^T ... R_0^T (Rt' k): back through the joints before the wrist, in order
        for j in range(st.wrist[0]):
            c, s = rots[j]
            gq = V.rotate(st.omega[j], c, s, gq, inverse=True)
            hq = V.rotate(st.omega[j], c, s, hq, inverse=True)
        return gq, hq

    def _last_wrist_arguments(self, hq, si, y1, x1, y2, x2, d0):
        """The atan2 arguments of the last wrist angle: ``Rot(w2) vref = R_w1^T R_w0^T (Q vref)``."""
        st = self.structure
        w0, w1, _ = st.wrist
        c0, s0 = self._cos_sin(y1, x1, d0, self._canon[w0])
        c1, s1 = self._cos_sin(y2, x2, None, 0.0)
        r = V.take(hq, si)
        r = V.rotate(st.omega[w0], c0, s0, r, inverse=True)
        r = V.rotate(st.omega[w1], c1, s1, r, inverse=True)
        return V.dot(self._vref_perp, r), V.dot(self._vref, r)

    def _along_self_motions(self, k, si, yx1, yx6, d0, Q1, deg_b, rots, out, keep, th0, th2, want):
        """Move the survivors ``k`` that lie on a self-motion to the representative farthest
        inside the limits, then test those limits on the angles (in both solve and count).
        Updates ``out`` (shoulder joint b) in place; returns ``(keep, th0, th2)``."""
        st = self.structure
        w0, _, w2 = st.wrist
        b = st.pair[1]
        (y1, x1), (y6, x6) = yx1, yx6
        t0 = self._output_angle(w0, y1[k], x1[k], d0[k])
        t2 = self._output_angle(w2, y6[k], x6[k])
        dk = d0[k]
        if np.any(dk):   # wrist axes w0 and w2 in line: th0 + sigma th2 = const
            kk = np.flatnonzero(dk)
            t0[kk], t2[kk] = self._split(w0, w2, t0[kk], t2[kk], np.sign(Q1[si[k[kk]]]))
        bcol = None
        if deg_b is not None and np.any(deg_b[si[k]]):
            # straight elbow: shoulder joint b and wrist joint w0 in line
            kk = np.flatnonzero(deg_b[si[k]])
            ce, se = rots[st.elbow]
            axis = V.rotate(st.omega[st.elbow], ce[si[k[kk]]], se[si[k[kk]]],
                            tuple(np.full(len(kk), st.omega[w0][i]) for i in range(3)))
            sigma = np.sign(V.dot(st.omega[b], axis))
            bcol = out[b][k].copy()
            bcol[kk], t0[kk] = self._split(b, w0, bcol[kk], t0[kk], sigma)
        ok_m = np.ones(len(k), dtype=bool)
        if self.config.check_limits:
            ok_m = self._fit(w0, t0)[1] & self._fit(w2, t2)[1]
            if bcol is not None:
                ok_m &= self._fit(b, bcol)[1]
        keep = np.ones(len(si), dtype=bool) if keep is None else keep.copy()
        keep[k] = ok_m
        if want:
            th0, th2 = th0.copy(), th2.copy()
            th0[k], th2[k] = t0, t2
            if bcol is not None:
                out[b] = out[b].copy()
                out[b][k] = bcol
        return keep, th0, th2

    def _finish(self, n_p, pose, key, fvf, cols, sing, keep, want):
        if not want:   # counting: the kept solutions' poses only
            return np.bincount(pose if keep is None or keep.all() else pose[keep], minlength=n_p)
        if keep is not None and not keep.all():
            pose, key, sing = pose[keep], key[keep], sing[keep]
            cols = {j: c[keep] for j, c in cols.items()}
        f = self.free_index
        M = len(pose)
        q = np.empty((M, self.n))
        for j, col in cols.items():
            q[:, j] = self._clip(j, col)
        fv = np.zeros(M)
        if f is not None:
            q[:, f] = fvf[key]
            fv = q[:, f].copy()
        return pose, q, fv, sing

    def _empty(self, n_p, want):
        if not want:
            return np.zeros(n_p, dtype=np.int64)
        return np.zeros(0, dtype=np.int64), np.zeros((0, self.n)), np.zeros(0), np.zeros(0, dtype=bool)

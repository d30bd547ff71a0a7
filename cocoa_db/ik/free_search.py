"""``solve(T)`` with no free value that does not miss a pose whose workable free-joint range
falls between grid values: bracket the free-joint intervals, refine them, solve there.

A 7-joint closed form fixes one joint (the free joint ``f``) and sweeps it over a grid
(every 0.1 rad). The set of free values at which a solution exists within the limits is a
union of intervals per solution branch; an interval narrower than the grid step -- or one
that is a single point, when two joints sit on their limits, as IKTest's samples often do
-- contains no grid value. Its ends are where something changes sign: a joint limit
(``cos(q_j - mid_j) - cos(half_j)``, continuous through +-pi) or the existence of the branch
(a subproblem's discriminant, where the branch merges with its twin and vanishes). So, for
the poses the grid left without a solution:

1. solve, with the joint limits off, on the grid plus the free joint's limits plus (S-R-S) the
   free values where the shoulder's subproblem 2 gains or loses its roots
   (``AnalyticIK.free_critical_values``; a straight elbow fixes the free joint there);
2. follow each branch from one value to the next (nearest solution both ways, chord distance
   modulo 2 pi); in a cell, a joint whose limit margin changes sign, or a branch that appears
   or vanishes, brackets an interval end; a branch with a joint outside its limits at both ends
   is skipped, and the cell flagged for a finer look if that joint is near its limit or swings;
3. refine every bracket (false position on the margin, bisection on existence) to ~1e-13 rad,
   following the branch by continuity;
4. solve, with the limits on, at both sides of each refined end and at the midpoints between
   consecutive ends: a feasible interval is either a point (two ends that meet, within the
   solver's 1e-9 rad limit slack) or contains a midpoint;
5. for the poses still without a solution, split the flagged cells 5 times (twice) and repeat.

The solver with its limits on, then FK, make the final decision, so nothing wrong is added.
What can still be missed: a joint outside its limits at both ends of a cell, more than
``NEAR_RAD`` beyond them, that moves less than ``FAST_RAD`` across the cell and still dips
inside (IKTest: 1 CoCoA pose and 4 Panda poses in 10,000; ``benchmarks/ik.py --free-search``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cocoa_db.ik.result import IKResult, pack_solutions

TWO_PI = 2.0 * math.pi
MATCH_RAD = 0.5      #: rad: a solution within this of the followed one continues its branch
WIDTH_RAD = 1e-13    #: rad: a refined bracket is this narrow (well inside the solvers' 1e-9 limit slack)
MARGIN_EPS = 1e-13   #: a limit margin (cosine form) this small puts the joint within ~1e-13 rad of its limit
NEAR_RAD = 0.05      #: rad: a joint this close to its limit at both ends of a cell may dip inside (finer look)
FAST_RAD = 0.3       #: rad: a joint moving this much across one cell may pass through its range (finer look)


def _wrapped(a):
    return np.mod(a + math.pi, TWO_PI) - math.pi


def unlimited(solver):
    """The same solver with the joint limits off (cached on it)."""
    nolim = getattr(solver, "_nolim", None)
    if nolim is None:
        cfg = dataclasses.replace(solver.config, check_limits=False)
        kw = {"structure": solver.structure} if hasattr(solver, "_prepare") else {}
        nolim = type(solver)(solver.manipulator, cfg, **kw)
        solver._nolim = nolim
    return nolim


class _Margins:
    """Joint-limit margins in the solvers' cosine form: ``>= 0`` inside (slack ``limit_tol``)."""

    def __init__(self, solver):
        lo, hi = solver.lower, solver.upper
        tol = solver.config.limit_tol
        finite = np.isfinite(lo) & np.isfinite(hi)
        self.mid = np.where(finite, 0.5 * (lo + hi), 0.0)
        half = np.where(finite, 0.5 * (hi - lo) + tol, math.pi)
        self.test = finite & (half < math.pi)
        if solver.free_index is not None:
            self.test[solver.free_index] = False
        self.half = half
        self.cos_half = np.cos(np.where(self.test, half, math.pi))

    def outside(self, q):
        """``(..., n)`` rad beyond the limits (<= 0 inside; -inf for joints without a test)."""
        d = np.abs(np.mod(q - self.mid + math.pi, TWO_PI) - math.pi) - self.half
        return np.where(self.test, d, -np.inf)

    def __call__(self, q):
        """``(..., n)`` margins; +1 for joints without a test (NaN stays NaN)."""
        m = np.cos(q - self.mid) - self.cos_half
        return np.where(self.test, m, 1.0)


def search_grid(solver, grid, critical=None):
    """Per pose ``(P, F')``: the grid, the free joint's limits, and (S-R-S) the free values where
    the shoulder's subproblem 2 gains or loses its roots with the midpoints between them;
    ascending, padded by repeating the last value (a zero-width cell changes nothing)."""
    f = solver.free_index
    lo, hi = solver.lower[f], solver.upper[f]
    ends = [v for v in (lo, hi) if np.isfinite(v)] or [-math.pi, math.pi]
    base = np.unique(np.concatenate([grid, ends]))
    if critical is None:
        return base[None]
    rows = []
    for c in critical:
        c = np.sort(c[np.isfinite(c)])
        extra = np.concatenate([c, 0.5 * (c[1:] + c[:-1])])
        rows.append(np.unique(np.concatenate([base, extra[(extra >= lo) & (extra <= hi)]])))
    width = max(len(r) for r in rows)
    return np.stack([np.pad(r, (0, width - len(r)), mode="edge") for r in rows])


def _dense(nolim, T, qr, G):
    """Solutions at every ``(pose, G[pose, k])`` with the limits off: ``D (P, F', S, n)``, NaN
    where none (one solver row per pose and value, so the columns are known)."""
    P, F = G.shape
    rows = np.repeat(np.arange(P), F)
    res = nolim.solve(T[rows], free_values=G.reshape(-1, 1), q_ref=None if qr is None else qr[rows])
    Q = np.where(res.valid[..., None], res.q, np.nan)
    return Q.reshape(P, F, Q.shape[1], Q.shape[2]) if Q.shape[1] else np.full((P, F, 1, nolim.n), np.nan)


def _chord_distances(L, R, f):
    """``sum_j |e^{i a_j} - e^{i b_j}|^2`` between every left and right solution of a cell (the
    free joint left out): modulo 2 pi by construction, and one batched matrix product instead
    of an (S x S x n) array of wrapped differences."""
    keep = [j for j in range(L.shape[-1]) if j != f]
    def embed(X):
        X = X[..., keep]
        return np.concatenate([np.cos(X), np.sin(X)], axis=-1)
    a, b = embed(L), embed(R)
    a, b = np.nan_to_num(a, nan=0.0), np.nan_to_num(b, nan=0.0)
    d = (a * a).sum(-1)[..., :, None] + (b * b).sum(-1)[..., None, :] - 2.0 * (a @ np.swapaxes(b, -1, -2))
    missing = np.isnan(L[..., 0])[..., :, None] | np.isnan(R[..., 0])[..., None, :]
    return np.where(missing, np.inf, np.maximum(d, 0.0))


def _brackets(D, G, margins, f, existence: bool = True):
    """Intervals ``(pose, v_anchor, v_other, q_anchor, kind, margin_other)`` to refine: ``kind`` j >= 0 a limit
    of joint j changes sign (anchor = left end), -1 the branch exists only at the anchor (not
    when ``existence`` is False: the critical values put those ends on the grid). Also the
    cells ``(pose, v_left, v_right)`` worth a finer look: a branch whose joints outside their
    limits at both ends are within ``NEAR_RAD`` of them at one end or move by more than
    ``FAST_RAD`` across the cell (either may dip inside)."""
    P, F, S, n = D.shape
    if F < 2:
        return None
    G = np.broadcast_to(G, (P, F))
    L, R = D[:, :-1], D[:, 1:]                               # (P, F-1, S, n)
    d = _chord_distances(L, R, f)                             # (P, F-1, S, S), inf where either is missing
    li = d.argmin(axis=3)                                     # nearest right solution of each left one
    ri = d.argmin(axis=2)                                     # nearest left solution of each right one
    lex, rex = ~np.isnan(L[..., 0]), ~np.isnan(R[..., 0])
    mutual = lex & (np.take_along_axis(ri, li, axis=2) == np.arange(S)) & (np.take_along_axis(d, li[..., None], 3)[..., 0] < np.inf)
    out = []
    # pairs: each solution with its nearest on the other side (both ways: at a double root one
    # solution continues two branches, the twins that merge there)
    p1, c1, s1 = np.nonzero(lex & (np.take_along_axis(d, li[..., None], 3)[..., 0] < np.inf))
    p2, c2, s2 = np.nonzero(rex & (np.take_along_axis(d, ri[:, :, None, :], 2)[:, :, 0, :] < np.inf))
    pairs = np.unique(np.concatenate([np.column_stack([p1, c1, s1, li[p1, c1, s1]]),
                                      np.column_stack([p2, c2, ri[p2, c2, s2], s2])]), axis=0)
    p, c, s, t = pairs.T if len(pairs) else (np.zeros(0, int),) * 4
    if len(p):
        qa, qb = L[p, c, s], R[p, c, t]
        ma, mb = margins(qa) >= 0, margins(qb) >= 0
        both = ~ma & ~mb
        hopeless = np.any(both, axis=1)                       # a joint outside at both ends: not here
        flip = (ma != mb) & ~hopeless[:, None]
        b, j = np.nonzero(flip)
        out.append((p[b], G[p[b], c[b]], G[p[b], c[b] + 1], qa[b], j, margins(qb)[b, j]))
        near = np.minimum(margins.outside(qa), margins.outside(qb)) < NEAR_RAD
        fast = np.abs(_wrapped(qb - qa)) > FAST_RAD        # near a singular wrist joints swing through
        sus = hopeless & np.all(~both | near | fast, axis=1)
        suspicious = (p[sus], G[p[sus], c[sus]], G[p[sus], c[sus] + 1])
    else:
        suspicious = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    # branches without a partner: they appear or vanish inside the cell
    matched_r = np.zeros_like(rex)
    pm, cm, sm = np.nonzero(mutual)
    matched_r[pm, cm, li[pm, cm, sm]] = True
    for ex, side, Q, other in ((lex & ~mutual, 0, L, 1), (rex & ~matched_r, 1, R, 0)):
        p, c, s = np.nonzero(ex & existence)
        if len(p):
            out.append((p, G[p, c + side], G[p, c + other], Q[p, c, s], np.full(len(p), -1), np.full(len(p), np.nan)))
    br = tuple(np.concatenate([o[i] for o in out]) for i in range(6)) if out else None
    return br, suspicious


def _nearest(res, q_follow, f):
    """Per row the solution of ``res`` nearest ``q_follow (B, n)``: ``(q (B, n), distance (B,))``."""
    d = np.abs(_wrapped(res.q - q_follow[:, None]))
    d[..., f] = 0.0
    d = np.where(res.valid, d.max(axis=-1), np.inf)
    if d.shape[1] == 0:
        return np.full_like(q_follow, np.nan), np.full(len(q_follow), np.inf)
    j = d.argmin(axis=1)
    rows = np.arange(len(j))
    return res.q[rows, j], d[rows, j]


def _refine(nolim, T, qr, br, margins, iterations):
    """Refine every bracket: false position (kept within the middle 80% of the bracket) on a
    limit margin, smooth along a branch, until the margin is below ``MARGIN_EPS`` or the bracket
    ``WIDTH_RAD`` wide; bisection on an existence end. Returns both ends ``(pose, v_a, v_b)``."""
    pose, va, vb, qa, kind, mb = br
    va, vb, qa, mb = va.copy(), vb.copy(), qa.copy(), mb.copy()
    f = nolim.free_index
    lim = kind >= 0
    ja = np.where(lim, kind, 0)
    ma = np.where(lim, margins(qa)[np.arange(len(pose)), ja], np.nan)
    done = np.zeros(len(pose), bool)
    for _ in range(iterations):
        act = np.flatnonzero(~done & (np.abs(vb - va) > WIDTH_RAD))
        if len(act) == 0:
            break
        a_, b_, fa, fb = va[act], vb[act], ma[act], mb[act]
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.clip(fa / (fa - fb), 0.1, 0.9)
        t = np.where(lim[act] & np.isfinite(t), t, 0.5)
        vm = a_ + t * (b_ - a_)
        res = nolim.solve(T[pose[act]], free_values=vm[:, None], q_ref=None if qr is None else qr[pose[act]])
        qm, dist = _nearest(res, qa[act], f)
        same = dist < MATCH_RAD
        with np.errstate(invalid="ignore"):
            fm = margins(np.nan_to_num(qm))[np.arange(len(act)), ja[act]]
        move = np.where(lim[act], same & ((fm >= 0) == (fa >= 0)), same)
        va[act] = np.where(move, vm, a_)
        vb[act] = np.where(move, b_, vm)
        qa[act] = np.where(move[:, None], qm, qa[act])
        ma[act] = np.where(move, fm, fa)
        mb[act] = np.where(move, fb, np.where(same, fm, np.nan))
        hit = lim[act] & same & (np.abs(fm) < MARGIN_EPS)      # on the limit: both ends there
        va[act[hit]] = vb[act[hit]] = vm[hit]
        done[act[hit]] = True
    return pose, va, vb


def _candidates(pose, va, vb):
    """Free values to solve at: both ends of each refined bracket and the midpoints between
    consecutive ends of one pose (sorted; a cell holds few ends, so pairs across cells are
    harmless extras)."""
    ends = np.concatenate([va, vb])
    ep = np.concatenate([pose, pose])
    order = np.lexsort((ends, ep))
    ends, ep = ends[order], ep[order]
    same = ep[1:] == ep[:-1]
    mids = 0.5 * (ends[1:] + ends[:-1])[same]
    cp = np.concatenate([ep, ep[1:][same]])
    cv = np.concatenate([ends, mids])
    key = np.unique(np.column_stack([cp, np.round(cv, 15)]), axis=0)
    return key[:, 0].astype(np.int64), key[:, 1]


def search(solver, T, qr, grid, iterations: int = 60, chunk: int = 32, grids=None):
    """Solutions of targets ``T (P, 4, 4)`` found between the grid values (see the module
    docstring): ``(pose (M,), q (M, n), free value (M,), singular (M,))``, pose ascending, and
    the cells worth a finer grid ``(pose, v_left, v_right)``. ``grids``: per-pose values
    ``(P, F)`` used instead of ``grid`` (and of the critical values)."""
    f = solver.free_index
    none = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    empty = (np.zeros(0, np.int64), np.zeros((0, solver.n)), np.zeros(0), np.zeros(0, bool))
    if f is None or len(T) == 0:
        return empty + (none,)
    nolim = unlimited(solver)
    margins = _Margins(solver)
    has_crit = getattr(solver, "free_critical_values", None) is not None
    crit_fn = solver.free_critical_values if has_crit and grids is None else None
    cand_p, cand_v, parts, sus = [], [], [], []
    for s in range(0, len(T), chunk):   # the pairwise distances are (poses, F, S, S, n)
        sl = slice(s, min(s + chunk, len(T)))
        if grids is None:
            G = search_grid(solver, grid, None if crit_fn is None else crit_fn(T[sl]))
            G = np.broadcast_to(G, (sl.stop - sl.start, G.shape[1]))
        else:
            G = grids[sl]
        qs = None if qr is None else qr[sl]
        D = _dense(nolim, T[sl], qs, G)
        # a new grid value (a limit, a critical value) may already be feasible: solve there
        ok = np.all(margins(np.nan_to_num(D, nan=1e3)) >= 0, axis=-1) & ~np.isnan(D[..., 0])
        hit_p, hit_k = np.nonzero(ok.any(axis=2))
        cand_p.append(hit_p + s)
        cand_v.append(G[hit_p, hit_k])
        rest = np.setdiff1d(np.arange(len(G)), hit_p)
        if len(rest):
            # with the critical values on the grid (and on the finer cells' ends) a branch's ends
            # of existence are grid values: no existence bracket to refine
            br, sp = _brackets(D[rest], G[rest], margins, f, existence=not has_crit)
            if br is not None:
                parts.append((rest[br[0]] + s,) + br[1:])
            sus.append((rest[sp[0]] + s, sp[1], sp[2]))
    if parts:
        br = tuple(np.concatenate([p[i] for p in parts]) for i in range(6))
        pose, va, vb = _refine(nolim, T, qr, br, margins, iterations)
        cp, cv = _candidates(pose, va, vb)
        cand_p.append(cp)
        cand_v.append(cv)
    suspicious = tuple(np.concatenate([x[i] for x in sus]) for i in range(3)) if sus else none
    cp, cv = np.concatenate(cand_p).astype(np.int64), np.concatenate(cand_v)
    if len(cp) == 0:
        return empty + (suspicious,)
    final = solver.solve(T[cp], free_values=cv[:, None], q_ref=None if qr is None else qr[cp])
    si, sj = np.nonzero(final.valid)
    q = final.q[si, sj]
    # the final say is FK's (a refined end sits at a limit, often next to a singular wrist)
    good = _fk_ok(solver, q, T[cp[si]])
    si, sj, q = si[good], sj[good], q[good]
    order = np.argsort(cp[si], kind="stable")
    return cp[si][order], q[order], final.free_values[si, sj][order], final.singular[si, sj][order], suspicious


def _fk_ok(solver, q, T, tol: float = 1e-8):
    Tq = solver.manipulator.chain.fk(q)
    dp = np.linalg.norm(Tq[:, :3, 3] - T[:, :3, 3], axis=1)
    dr = np.linalg.norm(Tq[:, :3, :3] - T[:, :3, :3], axis=(1, 2)) / math.sqrt(2.0)
    rows = {"Transform6D": (dp <= tol) & (dr <= tol), "Translation3D": dp <= tol, "Rotation3D": dr <= tol}
    return rows[solver.ik_type]


def _local_grids(pose, vl, vr, todo, factor: int):
    """Per pose of ``todo`` the values splitting each of its cells ``[vl, vr]`` into ``factor``
    (padded by repeating the last): the finer look at the cells :func:`search` flagged."""
    rows = []
    for p in todo:
        k = pose == p
        vals = np.unique(np.concatenate([np.linspace(a, b, factor + 1) for a, b in zip(vl[k], vr[k])]))
        rows.append(vals)
    width = max(len(r) for r in rows)
    return np.stack([np.pad(r, (0, width - len(r)), mode="edge") for r in rows])


def search_refining(solver, T, qr, grid, levels: int = 2, factor: int = 5, iterations: int = 60):
    """:func:`search`, then, for the poses still without a solution, again on its flagged cells
    split ``factor`` times (``levels`` times): a joint that leaves and re-enters its limits
    within one cell is caught once the cells are narrower than its excursion."""
    todo = np.arange(len(T))
    out = []
    grids = None
    for level in range(levels + 1):
        pose, q, fv, sing, (sp, sl, sr) = search(solver, T[todo], None if qr is None else qr[todo], grid,
                                                 iterations, grids=grids)
        out.append((todo[pose], q, fv, sing))
        keep = np.setdiff1d(np.unique(sp), pose)          # flagged and still unsolved (indices into todo)
        if len(keep) == 0 or level == levels:
            break
        grids = _local_grids(sp, sl, sr, keep, factor)
        todo = todo[keep]
    pose = np.concatenate([o[0] for o in out])
    order = np.argsort(pose, kind="stable")
    return (pose[order],) + tuple(np.concatenate([o[i] for o in out])[order] for i in range(1, 4))


def complete(solver, T, qr, res: IKResult, iterations: int = 60) -> IKResult:
    """``res`` (the grid's result) with :func:`search_refining`'s solutions added for the poses that got none."""
    miss = np.flatnonzero(~res.found)
    if len(miss) == 0 or solver.free_index is None or not solver.config.check_limits:
        return res
    pose, q, fv, sing = search_refining(solver, T[miss], None if qr is None else qr[miss], np.atleast_1d(res.free_grid),
                                        iterations=iterations)
    if len(pose) == 0:
        return res
    si, sj = np.nonzero(res.valid)
    all_pose = np.concatenate([si, miss[pose]])
    order = np.argsort(all_pose, kind="stable")
    q_all = np.concatenate([res.q[si, sj], q])[order]
    f_all = np.concatenate([res.free_values[si, sj], fv])[order]
    s_all = np.concatenate([res.singular[si, sj], sing])[order]
    Q, V, Fv, Sg = pack_solutions(len(T), all_pose[order], q_all, f_all, s_all, solver.n)
    return IKResult(Q, V, Fv, Sg, res.free_index, res.free_grid, res.ik_type, res.solver)

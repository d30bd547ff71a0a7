"""The S-R-S closed form of one pose over all its free values as one compiled loop (numba).

:class:`~cocoa_db.ik.lean.GridSRS` solves one pose over the free grid in small numpy arrays,
~190 array operations of ~1 us each; here the same steps (elbow by the law of cosines,
subproblem 2 on the shoulder pair, subproblem 2 + 1 on the wrist) run as nested loops over
(elbow branch, free value, shoulder branch, wrist branch), the batched solver's order.

The kernels are generic: a chain enters as two constant vectors (``C`` floats, ``K`` ints,
built once per solver by :func:`pack` from its :class:`~cocoa_db.ik.lean.ScalarSRS`), so one
compiled and cached (``cache=True``) machine code serves every arm and nothing is compiled per
chain. The formulas, tolerances and order of the decisions are
:class:`~cocoa_db.ik.lean.ScalarSRS`'s (inline limit tests, the double-root snap); the
arithmetic is branch-free where that text specialises on the constants (full dot products and
Rodrigues rotations, not the coordinate-axis shortcuts: branches on the constants cost the
compiled loop more than the multiplications they save), so the results differ from it by
rounding only (~1e-13 rad). As there, a self-motion (straight elbow, wrist centre on a shoulder
axis, wrist axes in line) returns -1: "use the batched path".

This module imports numba (through :mod:`cocoa_db.accel`) when it is imported: the solver
imports it at its first single call, not at ``import cocoa_db.ik``. Without numba (or with
``COCOA_DB_NUMBA=0``) :func:`kernel_for` returns None and the numpy ``GridSRS`` /
``ScalarSRS`` paths, the reference, run instead. Entry points: :meth:`SRSKernel.grid` (one
pose, all solutions), :meth:`SRSKernel.count` (poses x free values -> number of solutions)
and :meth:`SRSKernel.solve_many` (poses -> all joint vectors, for an ``accept`` filter).
``tests/test_ik_latency.py`` checks all three against the batched solver.
"""

from __future__ import annotations

import math

import numpy as np

from cocoa_db import accel

TWO_PI = 2.0 * math.pi
PI = math.pi
MAXJ = 7   # joints a packed chain may have

# ----- layout of the float constants C -------------------------------------------------------
RW, NP, X0, XC, XS = 0, 3, 6, 9, 12            # wrist centre in the tool, shoulder point, elbow circle
K0, RHO, PHI = 15, 16, 17                      # law of cosines of the elbow
GK, HK, PF = 18, 21, 24                        # M_R^T k of the two wrist directions; free joint's point
SH, WR = 27, 45                                # subproblem-2 constants: w1 w2 n m1 m2 (3 each) w12 D nn
W1, W2, NN_, M1, M2, W12, DD, NNV = 0, 3, 6, 9, 12, 15, 16, 17
WRP, VREF, VPERP, TOL, SNAP = 63, 67, 70, 73, 74
OM, LO, HI, MID, LIM = 75, 96, 103, 110, 117   # axes (MAXJ x 3), limits, range middles, limit tests (MAXJ x 3)
NC = 138
# ----- layout of the int constants K ---------------------------------------------------------
KN, KF, KA, KB, KE, KW0, KW1, KW2, KCHECK, KLEAD, KFIRST, KNREST = range(12)
KREST, KROLE, KWIDE, KLIM = 12, 19, 26, 33     # MAXJ each
NK = 40


def pack(s):
    """``(C (NC,) float, K (NK,) int)``: the constants of the :class:`~cocoa_db.ik.lean.ScalarSRS`
    ``s``, or None if the chain does not fit the layout (more than MAXJ joints)."""
    if s.n > MAXJ:
        return None
    C, K = np.zeros(NC), np.zeros(NK, dtype=np.int64)
    C[RW:RW + 3], C[NP:NP + 3], C[X0:X0 + 3], C[XC:XC + 3], C[XS:XS + 3] = s.Rw, s.N, s.X0, s.Xc, s.Xs
    C[K0], C[RHO], C[PHI] = s.elbow_K0, s.elbow_rho, s.elbow_phi
    C[GK:GK + 3], C[HK:HK + 3] = s.gk, s.hk
    f = -1 if s.f is None else s.f
    if f >= 0:
        C[PF:PF + 3] = s.pts[f]
    for base, k in ((SH, s.sh), (WR, s.wr)):
        for off, v in ((W1, k.w1), (W2, k.w2), (NN_, k.n), (M1, k.m1), (M2, k.m2)):
            C[base + off:base + off + 3] = v
        C[base + W12], C[base + DD], C[base + NNV] = k.w12, k.D, k.nn
    C[WRP:WRP + 4], C[VREF:VREF + 3], C[VPERP:VPERP + 3] = s.wrP, s.vref, s.vref_perp
    C[TOL], C[SNAP] = s.tol, s.snap
    names = {s.a: 0, s.b: 1, s.e: 2}
    if f >= 0:
        names[f] = 3
    K[KN], K[KF], K[KA], K[KB], K[KE] = s.n, f, s.a, s.b, s.e
    K[KW0], K[KW1], K[KW2] = s.w
    K[KCHECK], K[KLEAD], K[KFIRST], K[KNREST] = s.check, s.lead_free, s.free_first, len(s.rest)
    for i, j in enumerate(s.rest):
        if j not in names:
            return None
        K[KREST + i], K[KROLE + i] = j, names[j]
    for j in range(s.n):
        C[OM + 3 * j:OM + 3 * j + 3] = s.om[j]
        C[LO + j], C[HI + j], C[MID + j] = s.lo[j], s.hi[j], s.mid[j]
        K[KWIDE + j] = s.wide[j]
        if s.L[j] is not None:
            cm, sm, c2, pos = s.L[j]
            C[LIM + 3 * j:LIM + 3 * j + 3] = cm, sm, c2
            K[KLIM + j] = 1 if pos else 2
    return C, K


# ----- the arithmetic ---------------------------------------------------------------------------
def _dot(C, o, x, y, z):
    """``k . (x, y, z)`` for ``k = C[o:o+3]`` (``lean._dot_text`` skips the zero terms: the sums
    differ in the sign of a zero only)."""
    return C[o] * x + C[o + 1] * y + C[o + 2] * z


def _perp(C, o, x, y, z, kv):
    """``|v - kv k|^2`` for the unit ``k = C[o:o+3]`` and ``kv = k . v`` (for a coordinate axis
    exactly ``lean._perp_text``'s sum of the other two squares)."""
    d0, d1, d2 = x - C[o] * kv, y - C[o + 1] * kv, z - C[o + 2] * kv
    return d0 * d0 + d1 * d1 + d2 * d2


def _rot(C, K, j, inv, c, s, x, y, z):
    """Rotation about joint ``j``'s axis (``inv``: about its negation, the inverse) by the angle
    of cosine ``c`` and sine ``s`` (``lean._rotator``'s Rodrigues form)."""
    o = OM + 3 * j
    kx, ky, kz = (-C[o], -C[o + 1], -C[o + 2]) if inv else (C[o], C[o + 1], C[o + 2])
    t = (1.0 - c) * (kx * x + ky * y + kz * z)
    return (c * x + s * (ky * z - kz * y) + t * kx, c * y + s * (kz * x - kx * z) + t * ky,
            c * z + s * (kx * y - ky * x) + t * kz)


def _inside(C, K, j, y, x):
    """The limit test of joint ``j``'s angle ``atan2(y, x)`` (``lean._inside_text``)."""
    kind = K[KLIM + j]
    if kind == 0:
        return True
    o = LIM + 3 * j
    cm, sm, c2 = C[o], C[o + 1], C[o + 2]
    xr = x if (cm == 1.0 and sm == 0.0) else x * cm + y * sm
    bd = (x * x + y * y) * c2
    if kind == 1:
        return xr >= 0.0 and xr * xr >= bd
    return xr >= 0.0 or xr * xr <= bd


def _angle(C, K, j, th):
    """Joint ``j``'s representative (wide joints) and its clip onto the limits (``lean._angle_text``)."""
    if K[KWIDE + j]:
        th = th + TWO_PI * np.rint((C[MID + j] - th) / TWO_PI)
    if K[KCHECK]:
        lo, hi = C[LO + j], C[HI + j]
        th = lo if th < lo else (hi if th > hi else th)
    return th


def _unit(y, x):
    """``(cos, sin)`` of ``atan2(y, x)`` ((1, 0) where both vanish)."""
    hh = x * x + y * y
    if hh > 0.0:
        inv = 1.0 / math.sqrt(hh)
        return x * inv, y * inv
    return 1.0, 0.0


def _sp2(C, b, P2, Q1, qperp2, scale, snap):
    """Subproblem 2's roots as ``lean._sp2``: ``(count, alpha, beta, gamma)``, count 0, 1 (a
    double root) or 2 (``gamma``, then ``-gamma``)."""
    w12, nn = C[b + W12], C[b + NNV]
    if w12 == 0.0:
        alpha, beta, e2 = Q1, P2, P2
    else:
        alpha, beta, e2 = (w12 * P2 - Q1) / C[b + DD], (w12 * Q1 - P2) / C[b + DD], P2 - w12 * Q1
    g2 = qperp2 - e2 * e2 if nn == 1.0 else (qperp2 - e2 * e2 / nn) / nn
    if g2 < -1e-14 * scale:
        return 0, alpha, beta, 0.0
    if g2 <= (snap * snap) * min(scale, qperp2):
        return 1, alpha, beta, 0.0
    return 2, alpha, beta, math.sqrt(max(g2, 0.0))


def _sp2_row(w12, G, alpha, beta, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1):
    """``(y2, x2, y1, x1)`` of the branch ``G`` (``lean._sp2_rows``)."""
    y2 = alpha * Pn + G * Pm2
    y1 = beta * Qn + G * Qm1
    if w12 == 0.0:
        return y2, alpha * P1 + G * Pn, y1, beta * Q2 + G * Qn
    return y2, alpha * P1 + beta * P2 - P2 * P2 + G * Pn, y1, alpha * Q1 + beta * Q2 - Q1 * Q1 + G * Qn


# ----- the stages ------------------------------------------------------------------------------
def _wrist(C, K, g0, g1, g2, h0, h1, h2, ta, tb, te, v, out, cnt, want):
    """Step 4 (subproblem 2 on the first two wrist axes, subproblem 1 on the last) for one
    shoulder branch: writes its solutions to ``out[cnt:]`` (``want``); their number, -1 on a
    self-motion (the last wrist axis in line with the first)."""
    Q1 = _dot(C, WR + W1, g0, g1, g2)
    qperp = _perp(C, WR + W1, g0, g1, g2, Q1)
    if qperp <= 1e-16:
        return -1
    P1, P2, Pn, Pm2 = C[WRP], C[WRP + 1], C[WRP + 2], C[WRP + 3]
    Q2, Qn, Qm1 = _dot(C, WR + W2, g0, g1, g2), _dot(C, WR + NN_, g0, g1, g2), _dot(C, WR + M1, g0, g1, g2)
    nb, alpha, beta, gamma = _sp2(C, WR, P2, Q1, qperp, 1.0, C[SNAP])
    w0, w1, w2 = K[KW0], K[KW1], K[KW2]
    k = 0
    for ib in range(nb):
        y2, x2, y1, x1 = _sp2_row(C[WR + W12], gamma if ib == 0 else -gamma, alpha, beta, P1, P2, Pn, Pm2,
                                  Q1, Q2, Qn, Qm1)
        if not _inside(C, K, w0, y1, x1) or not _inside(C, K, w1, y2, x2):
            continue
        c0, s0 = _unit(y1, x1)
        c1, s1 = _unit(y2, x2)
        r0, r1, r2 = _rot(C, K, w0, True, c0, s0, h0, h1, h2)
        r0, r1, r2 = _rot(C, K, w1, True, c1, s1, r0, r1, r2)
        y6, x6 = _dot(C, VPERP, r0, r1, r2), _dot(C, VREF, r0, r1, r2)
        if not _inside(C, K, w2, y6, x6):
            continue
        if want:
            row = cnt + k
            for j in range(K[KN]):
                out[row, j] = v
            out[row, K[KA]] = _angle(C, K, K[KA], ta)
            out[row, K[KB]] = _angle(C, K, K[KB], tb)
            out[row, K[KE]] = _angle(C, K, K[KE], te)
            out[row, w0] = _angle(C, K, w0, math.atan2(y1, x1))
            out[row, w1] = _angle(C, K, w1, math.atan2(y2, x2))
            out[row, w2] = _angle(C, K, w2, math.atan2(y6, x6))
        k += 1
    return k


def _back(C, K, ca, sa, cb, sb, ce, se, cf, sf, x, y, z):
    """A wrist reference vector taken back through the joints before the wrist (``lean._back_chain``)."""
    for i in range(K[KNREST]):
        j, role = K[KREST + i], K[KROLE + i]
        if role == 0:
            x, y, z = _rot(C, K, j, True, ca, sa, x, y, z)
        elif role == 1:
            x, y, z = _rot(C, K, j, True, cb, sb, x, y, z)
        elif role == 2:
            x, y, z = _rot(C, K, j, True, ce, se, x, y, z)
        else:
            x, y, z = _rot(C, K, j, True, cf, sf, x, y, z)
    return x, y, z


def _shoulder(C, K, th_e, ce, se, p0, p1, p2, q0, q1, q2, cf, sf, g, h, v, out, cnt, want):
    """Step 3 (subproblem 2 on the shoulder pair) for one elbow angle and free value, then the
    wrist of each branch within the limits: the number of solutions written, -1 on a self-motion.
    Most candidates end at the existence test or the limit tests, so what only a surviving
    branch needs (the other scalar products; ``g`` and ``h`` through a leading free joint) waits."""
    P2 = _dot(C, SH + W2, p0, p1, p2)
    Q1 = _dot(C, SH + W1, q0, q1, q2)
    qperp = _perp(C, SH + W1, q0, q1, q2, Q1)
    qq = q0 * q0 + q1 * q1 + q2 * q2
    if qperp <= 1e-16 * qq or _perp(C, SH + W2, p0, p1, p2, P2) <= 1e-16 * (p0 * p0 + p1 * p1 + p2 * p2):
        return -1   # q on axis a or p on axis b: a self-motion
    nb, alpha, beta, gamma = _sp2(C, SH, P2, Q1, qperp, qq, C[SNAP])
    if nb == 0:
        return 0
    P1, Pn, Pm2 = _dot(C, SH + W1, p0, p1, p2), _dot(C, SH + NN_, p0, p1, p2), _dot(C, SH + M2, p0, p1, p2)
    Q2, Qn, Qm1 = _dot(C, SH + W2, q0, q1, q2), _dot(C, SH + NN_, q0, q1, q2), _dot(C, SH + M1, q0, q1, q2)
    lead = K[KLEAD] != 0   # the free joint comes first in Q = ... R_0^T: g, h through it once
    k = 0
    for ib in range(nb):
        y2, x2, y1, x1 = _sp2_row(C[SH + W12], gamma if ib == 0 else -gamma, alpha, beta, P1, P2, Pn, Pm2,
                                  Q1, Q2, Qn, Qm1)
        if not _inside(C, K, K[KA], y1, x1) or not _inside(C, K, K[KB], y2, x2):
            continue
        if lead:
            g = _rot(C, K, K[KF], True, cf, sf, g[0], g[1], g[2])
            h = _rot(C, K, K[KF], True, cf, sf, h[0], h[1], h[2])
            lead = False
        ca, sa = _unit(y1, x1)
        cb, sb = _unit(y2, x2)
        g0, g1, g2 = _back(C, K, ca, sa, cb, sb, ce, se, cf, sf, g[0], g[1], g[2])
        h0, h1, h2 = _back(C, K, ca, sa, cb, sb, ce, se, cf, sf, h[0], h[1], h[2])
        ta, tb = (math.atan2(y1, x1), math.atan2(y2, x2)) if want else (0.0, 0.0)
        m = _wrist(C, K, g0, g1, g2, h0, h1, h2, ta, tb, th_e, v, out, cnt + k, want)
        if m < 0:
            return -1
        k += m
    return k


def _elbows(C, K, dW0, dW1, dW2):
    """``(count, th1, th2)``: the elbow angles within the limits (law of cosines)."""
    xr = (C[K0] - 0.5 * (dW0 * dW0 + dW1 * dW1 + dW2 * dW2)) / C[RHO]
    if abs(xr) > 1.0 + 1e-12:
        return 0, 0.0, 0.0
    acs = math.acos(-1.0 if xr < -1.0 else (1.0 if xr > 1.0 else xr))
    dup = acs < 1e-7 or acs > PI - 1e-7
    if dup:
        acs = 0.0 if acs < 1e-7 else PI
    e, tol = K[KE], C[TOL]
    ne, th1, th2 = 0, 0.0, 0.0
    for sg in range(1 if dup else 2):
        th = C[PHI] + (1.0 if sg == 0 else -1.0) * acs
        th = PI - (PI - th) % TWO_PI
        if K[KWIDE + e]:
            th = th + TWO_PI * np.rint((C[MID + e] - th) / TWO_PI)
        if K[KCHECK] and not (C[LO + e] - tol <= th <= C[HI + e] + tol):
            continue
        if ne == 0:
            th1 = th
        else:
            th2 = th
        ne += 1
    return ne, th1, th2


def _pose(T, C, K, vals, cfs, sfs, out, cnt, want, row):
    """All solutions of the target ``T (4, 4)`` over the free values ``vals (F,)`` (``cfs``,
    ``sfs`` their cosines and sines), in the batched order (elbow, free value, shoulder branch,
    wrist branch): written to ``out[cnt:]`` when ``want``; ``row (F,)`` gets each value's number
    of solutions, -1 where a candidate is a self-motion. Returns the end of the rows written."""
    N0, N1, N2 = C[NP], C[NP + 1], C[NP + 2]
    px, py, pz = T[0, 3], T[1, 3], T[2, 3]
    W0 = px + _dot(C, RW, T[0, 0], T[0, 1], T[0, 2])
    W1_ = py + _dot(C, RW, T[1, 0], T[1, 1], T[1, 2])
    W2_ = pz + _dot(C, RW, T[2, 0], T[2, 1], T[2, 2])
    dW0, dW1, dW2 = W0 - N0, W1_ - N1, W2_ - N2
    ne, th1, th2 = _elbows(C, K, dW0, dW1, dW2)
    if ne == 0:
        return cnt
    g = (_dot(C, GK, T[0, 0], T[0, 1], T[0, 2]), _dot(C, GK, T[1, 0], T[1, 1], T[1, 2]), _dot(C, GK, T[2, 0], T[2, 1], T[2, 2]))
    h = (_dot(C, HK, T[0, 0], T[0, 1], T[0, 2]), _dot(C, HK, T[1, 0], T[1, 1], T[1, 2]), _dot(C, HK, T[2, 0], T[2, 1], T[2, 2]))
    f, check, tol = K[KF], K[KCHECK], C[TOL]
    pf0, pf1, pf2 = C[PF], C[PF + 1], C[PF + 2]
    for ie in range(ne):
        th_e = th1 if ie == 0 else th2
        ce, se = math.cos(th_e), math.sin(th_e)
        xe0 = C[X0] + C[XC] * ce + C[XS] * se
        xe1 = C[X0 + 1] + C[XC + 1] * ce + C[XS + 1] * se
        xe2 = C[X0 + 2] + C[XC + 2] * ce + C[XS + 2] * se
        for iv in range(len(vals)):
            v = vals[iv]
            if f >= 0 and check and not (C[LO + f] - tol <= v <= C[HI + f] + tol):
                continue
            cf, sf = cfs[iv], sfs[iv]
            q0, q1, q2 = dW0, dW1, dW2
            if K[KFIRST]:   # q = e_f^-1 W - N
                y0, y1, y2 = _rot(C, K, f, True, cf, sf, W0 - pf0, W1_ - pf1, W2_ - pf2)
                q0, q1, q2 = y0 + pf0 - N0, y1 + pf1 - N1, y2 + pf2 - N2
            if f >= 0 and not K[KFIRST]:   # p = e_f(x_e) - N
                y0, y1, y2 = _rot(C, K, f, False, cf, sf, xe0 - pf0, xe1 - pf1, xe2 - pf2)
                p0, p1, p2 = y0 + pf0 - N0, y1 + pf1 - N1, y2 + pf2 - N2
            else:
                p0, p1, p2 = xe0 - N0, xe1 - N1, xe2 - N2
            m = _shoulder(C, K, th_e, ce, se, p0, p1, p2, q0, q1, q2, cf, sf, g, h, v, out, cnt, want)
            if m < 0:
                row[iv] = -1
            elif row[iv] >= 0:
                row[iv] += m
                cnt += m
    return cnt


def _grid(T, C, K, vals, cfs, sfs):
    """``(count, out (count', n))``: all solutions of one target over the values; count -1 on a self-motion."""
    F = len(vals)
    out = np.empty((8 * F, K[KN]))
    row = np.zeros(F, dtype=np.int64)
    cnt = _pose(T, C, K, vals, cfs, sfs, out, 0, True, row)
    for iv in range(F):
        if row[iv] < 0:
            return -1, out[:0]
    return cnt, out[:cnt]


def _given(T, C, K, vals):
    """:func:`_grid` for free values given (their cosines and sines computed here)."""
    return _grid(T, C, K, vals, np.cos(vals), np.sin(vals))


def _rigid(T):
    """``lean.rigid_floats``'s test of a finite rigid transform ``T (4, 4)``, the same arithmetic."""
    tot = 0.0
    for i in range(4):
        for j in range(4):
            tot += T[i, j]
    if not math.isfinite(tot):   # a NaN or an infinity makes the sum so
        return False
    a, b, c, d, e, f, g, h, i = T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2]
    for u in (a * a + d * d + g * g - 1.0, b * b + e * e + h * h - 1.0, c * c + f * f + i * i - 1.0,
              a * b + d * e + g * h, a * c + d * f + g * i, b * c + e * f + h * i):
        if abs(u) > 1e-6:
            return False
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return det > 0.0 and abs(T[3, 0]) <= 1e-6 and abs(T[3, 1]) <= 1e-6 and abs(T[3, 2]) <= 1e-6 and abs(T[3, 3] - 1.0) <= 1e-6


def _one(T, C, K, v):
    """:func:`_given` for one free value ``v`` (0 without a free joint), validating here what
    the numpy path's ``rigid_floats`` / ``free_floats`` do: count -2 for input the full path must see."""
    vals = np.empty(1)
    vals[0] = v
    if not _rigid(T) or not math.isfinite(v) or (K[KF] < 0 and v != 0.0):
        return -2, np.empty((0, K[KN]))
    return _grid(T, C, K, vals, np.cos(vals), np.sin(vals))


def _count(Ts, C, K, vals, cfs, sfs):
    """``(N, F)`` int: the number of solutions of each target ``Ts (N, 4, 4)`` per free value, -1
    where a candidate is a self-motion (the batched solver decides those)."""
    counts = np.zeros((Ts.shape[0], len(vals)), dtype=np.int64)
    dummy = np.empty((1, K[KN]))
    for i in range(Ts.shape[0]):
        _pose(Ts[i], C, K, vals, cfs, sfs, dummy, 0, False, counts[i])
    return counts


def _solve_many(Ts, C, K, vals, cfs, sfs):
    """``(counts (N, F), pose (M,), q (M, n))``: :func:`_count`, then the joint vectors of every
    target without a self-motion (a target with one has no rows: the batched solver decides it)."""
    counts = _count(Ts, C, K, vals, cfs, sfs)
    N, F = counts.shape
    total = 0
    good = np.ones(N, dtype=np.bool_)
    for i in range(N):
        for iv in range(F):
            if counts[i, iv] < 0:
                good[i] = False
        if good[i]:
            total += counts[i].sum()
    q = np.empty((total, K[KN]))
    pose = np.empty(total, dtype=np.int64)
    row = np.zeros(F, dtype=np.int64)
    cnt = 0
    for i in range(N):
        if good[i]:
            row[:] = 0
            end = _pose(Ts[i], C, K, vals, cfs, sfs, q, cnt, True, row)
            pose[cnt:end] = i
            cnt = end
    return counts, pose, q


# ----- compilation and the entry points ---------------------------------------------------------
#: True when the kernels can be compiled (numba installed, ``COCOA_DB_NUMBA`` not ``0``).
ENABLED = accel.ENABLED
_NAMES = ("_dot", "_perp", "_rot", "_inside", "_angle", "_unit", "_sp2", "_sp2_row", "_wrist", "_back",
          "_shoulder", "_elbows", "_pose", "_grid", "_given", "_rigid", "_one", "_count", "_solve_many")
_loaded = False


def _load() -> None:
    """Compile (or load from numba's cache) every function above, helpers first, and bind the
    module's names to the compiled ones: the kernels call the helpers as compiled globals. This
    is where numba is imported (at the solver's first single call, ~0.5-1 s from the cache)."""
    global _loaded
    if not _loaded:
        accel.compile_functions(globals(), _NAMES)
        _loaded = True


def _f64(a) -> np.ndarray:
    return a if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous else np.ascontiguousarray(a, dtype=float)


class SRSKernel:
    """The compiled S-R-S solve of an :class:`~cocoa_db.ik.analytic.AnalyticIK` (Transform6D):
    its chain packed once (:func:`pack`), the kernels shared by every chain."""

    def __init__(self, C: np.ndarray, K: np.ndarray, n: int):
        self.C, self.K, self.n = C, K, n

    def grid(self, T: np.ndarray, vals: np.ndarray, cf: np.ndarray, sf: np.ndarray):
        """``(M, n)`` solutions of one target ``T (4, 4)`` over the free values ``vals (F,)``
        (``cf``, ``sf`` their cosines and sines), or None on a self-motion (the batched path)."""
        cnt, q = _grid(_f64(T), self.C, self.K, vals, cf, sf)
        return None if cnt < 0 else q

    def given(self, T: np.ndarray, vals: np.ndarray):
        """As :meth:`grid` for a few given free values ``vals (F,)``."""
        cnt, q = _given(_f64(T), self.C, self.K, _f64(vals))
        return None if cnt < 0 else q

    def one(self, T, free_value):
        """``solve_one(T, free_values=free_value)``'s answer for one free value (a number or a
        1-element float array; None for a chain without a free joint), or None where the full
        path must decide: a self-motion, or input that is not a finite rigid ``(4, 4)`` float
        transform and a finite value (the full path then raises the typed error)."""
        if type(T) is not np.ndarray or T.shape != (4, 4) or T.dtype != np.float64:
            return None
        if free_value is None:
            v = 0.0
        elif type(free_value) is np.ndarray and free_value.size == 1 and free_value.ndim <= 1 \
                and free_value.dtype.kind in "fi":
            v = float(free_value.item())
        elif isinstance(free_value, (float, int)) and not isinstance(free_value, bool):
            v = float(free_value)
        else:
            return None
        cnt, q = _one(_f64(T), self.C, self.K, v)
        return None if cnt < 0 else q

    def count(self, Ts: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """``(N, F)`` int64: the number of valid solutions of each target ``Ts (N, 4, 4)`` at each
        free value ``vals (F,)``; -1 where the batched solver must decide (a self-motion).
        ``Ts`` are not validated here (the caller's ``check_targets``)."""
        vals = _f64(vals)
        return _count(_f64(Ts), self.C, self.K, vals, np.cos(vals), np.sin(vals))

    def solve_many(self, Ts: np.ndarray, vals: np.ndarray):
        """``(counts (N, F), pose (M,), q (M, n))``: :meth:`count` and the joint vectors of the
        targets without a self-motion (rows of target ``pose[m]``; targets with a -1 in their
        ``counts`` row have none), for an ``accept`` filter."""
        vals = _f64(vals)
        return _solve_many(_f64(Ts), self.C, self.K, vals, np.cos(vals), np.sin(vals))


def kernel_for(scalar) -> SRSKernel | None:
    """The compiled kernel for the solver whose :class:`~cocoa_db.ik.lean.ScalarSRS` is
    ``scalar``, or None (numba off or missing, or a chain outside the layout): use numpy."""
    if not ENABLED or scalar is None:
        return None
    packed = pack(scalar)
    _load()
    return None if packed is None else SRSKernel(packed[0], packed[1], scalar.n)

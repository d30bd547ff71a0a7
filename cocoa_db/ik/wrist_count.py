"""Steps 3 and 4 of the S-R-S solver (the shoulder pair and the wrist) as compiled counting
loops (numba), for the reachability build's ``count_solutions(..., accept=ArmSelfCollision)``.

The batched solver (:mod:`cocoa_db.ik.analytic`) counts a pose's self-collision-free
solutions by assembling every joint vector and looking the tables up afterwards, ~100 numpy
array operations per (elbow row, free value) candidate. Here numpy keeps the elbow step (per
pose, a small part); :func:`_solve_grid` makes the candidates of a free joint before the
shoulder pair on a grid shared by every pose (the build's case: the screen of
``AnalyticIK._shoulder_exists``, then ``_shoulder_vectors``' q), :func:`_solve` takes them
from numpy otherwise, and both run :func:`_candidate` on each: subproblem 2 on the shoulder
pair within its limits, the target's directions taken back through the joints before the
wrist, subproblem 2 on the wrist, the limit tests and the last wrist angle's arguments. Each
solution within the limits leaves the atan2 arguments of its angles; numpy then makes the
angles the tables look up exactly as :meth:`AnalyticIK.solve` does (its atan2, the range
representative, the clip) and counts the solutions the tables call free
(``AnalyticIK._count_accepted``).

The loops are the numpy code's arithmetic operation for operation (:mod:`cocoa_db.ik._vec`'s
products skipping the constants' zero and +-1 entries, rotations about signed coordinate axes
in four multiplications, ``_sp2``'s term order, ``_inside``'s test), with one exception: a
cosine and sine are ``x / sqrt(x^2 + y^2)`` here and ``x / hypot(x, y)`` there (an ulp apart
at most, at a quarter of the cost), which can move a limit decision only within an ulp of the
limit. A candidate on a self-motion (an axis in line with another: straight elbow, wrist
centre on a shoulder axis, wrist axes in line) is handed back to the numpy path.
``tests/test_reachability.py`` checks the counts against the numpy path; on CoCoA's whole
0.04 m build every dataset of the store is the same, bit for bit.

numba is imported (through :mod:`cocoa_db.accel`) at the first :func:`kernel` call, the
solver's first such count. Without numba :func:`kernel` returns None and the numpy path runs.
"""

from __future__ import annotations

import math

import numpy as np

from cocoa_db import accel
from cocoa_db.ik import _vec as V
from cocoa_db.ik._vec import _scaled   # compiled here by kernel(), as this module's own helper

# ----- layout of the float constants C --------------------------------------------------------
MAXJ = 7
WR = 0            # wrist subproblem 2: w1 (3) w2 (3) n (3) m1 (3) w12 D nn
WRP = 15          # P1 P2 Pn Pm2 of the last wrist axis
VREF, VPERP = 19, 22
SH = 25           # shoulder subproblem 2: w1 (3) w2 (3) n (3) m1 (3) m2 (3) w12 D nn
PF, PFN = 43, 46  # the free joint's axis point p_f, and p_f - N
J0 = 49           # per joint j at J0 + JW j: axis (3), inside test (cos mid, sin mid, cos^2 half), lo, hi, mid
JW = 12
NC = J0 + JW * MAXJ
# ----- int constants K: joints, then per joint at KJ0 + 3 j: axis code, inside mode, flags (1 wide, 2 clip)
KN, KW0, KW1, KW2, KF, KA, KB, KE = range(8)
KJ0 = 12
NK = KJ0 + 3 * MAXJ


def _code(k) -> int:
    """-1 for a general unit axis, else ``3 (sign < 0) + index`` of a signed coordinate axis."""
    al = V.axis_aligned(np.asarray(k, dtype=float))
    return -1 if al is None else al[0] + (3 if al[1] < 0 else 0)


def pack(ik) -> tuple[np.ndarray, np.ndarray]:
    """The float and int constants of an :class:`~cocoa_db.ik.analytic.AnalyticIK` the loop needs."""
    st = ik.structure
    C = np.zeros(NC)
    K = np.zeros(NK, dtype=np.int64)
    kw = ik._wr
    C[WR:WR + 12] = np.concatenate([kw["w1"], kw["w2"], kw["n"], kw["m1"]])
    C[WR + 12:WR + 15] = (kw["w12"], kw["D"], kw["nn"])
    C[WRP:WRP + 4] = ik._wrP
    C[VREF:VREF + 3], C[VPERP:VPERP + 3] = ik._vref, ik._vref_perp
    sh = ik._sh
    C[SH:SH + 15] = np.concatenate([sh["w1"], sh["w2"], sh["n"], sh["m1"], sh["m2"]])
    C[SH + 15:SH + 18] = (sh["w12"], sh["D"], sh["nn"])
    K[KN], (K[KW0], K[KW1], K[KW2]) = st.n, st.wrist
    K[KF], (K[KA], K[KB]), K[KE] = -1 if st.free_index is None else st.free_index, st.pair, st.elbow
    if st.free_index is not None:
        pf = st.points[st.free_index]
        C[PF:PF + 3] = pf
        C[PFN:PFN + 3] = [pf[i] - ik._N[i] for i in range(3)]
    check = ik.config.check_limits
    tol = ik.config.limit_tol
    for j in range(st.n):
        o, ko = J0 + JW * j, KJ0 + 3 * j
        C[o:o + 3] = st.omega[j]
        K[ko] = _code(st.omega[j])
        lo, hi = float(ik.lower[j]), float(ik.upper[j])
        C[o + 6:o + 8] = (lo, hi)
        C[o + 8] = ik._mid[j]
        K[ko + 2] = (1 if ik._wide[j] else 0) | (2 if check else 0)
        # _inside's test: mode 0 none, 1 (ch >= 0), 2 (ch < 0); +4 when mid == 0
        if not check or not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo + 2 * tol >= 2 * math.pi:
            continue
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) + tol
        if half >= math.pi:
            continue
        ch = math.cos(half)
        C[o + 3:o + 6] = (math.cos(mid), math.sin(mid), ch * ch)
        K[ko + 1] = (1 if ch >= 0.0 else 2) + (4 if mid == 0.0 else 0)
    return C, K


def _lin(k0, a0, k1, a1, k2, a2):
    """:func:`cocoa_db.ik._vec.lin` of three terms (a zero ``k`` drops its term)."""
    out = 0.0
    started = False
    for k, a in ((k0, a0), (k1, a1), (k2, a2)):
        if k == 0.0:
            continue
        if not started:
            out = _scaled(k, a)
            started = True
        elif k == 1.0:
            out = out + a
        elif k == -1.0:
            out = out - a
        else:
            out = out + k * a
    return out


def _dot(C, o, x, y, z):
    """:func:`cocoa_db.ik._vec.dot` with the constant ``C[o:o + 3]``."""
    return _lin(C[o], x, C[o + 1], y, C[o + 2], z)


def _perp2(C, o, x, y, z, kv):
    """:func:`cocoa_db.ik._vec.perp2`."""
    out = 0.0
    for i, v in ((0, x), (1, y), (2, z)):
        k = C[o + i]
        r = v if k == 0.0 else v - _scaled(k, kv)
        out = r * r if i == 0 else out + r * r
    return out


def _rot_inv(C, K, j, c, s, x, y, z):
    """:func:`cocoa_db.ik._vec.rotate` about joint ``j``'s axis, ``inverse=True``."""
    code = K[KJ0 + 3 * j]
    if code == 0:      # +x, turned by minus the angle
        return x, c * y + s * z, c * z - s * y
    if code == 3:      # -x
        return x, c * y - s * z, s * y + c * z
    if code == 1:      # +y: (j1, j2) = (z, x)
        return c * x - s * z, y, c * z + s * x
    if code == 4:
        return s * z + c * x, y, c * z - s * x
    if code == 2:      # +z: (j1, j2) = (x, y)
        return c * x + s * y, c * y - s * x, z
    if code == 5:
        return c * x - s * y, s * x + c * y, z
    o = J0 + JW * j
    k0, k1, k2 = C[o], C[o + 1], C[o + 2]
    kv = _lin(k0, x, k1, y, k2, z)
    kx0 = _lin(k1, z, -k2, y, 0.0, 0.0)
    kx1 = _lin(k2, x, -k0, z, 0.0, 0.0)
    kx2 = _lin(k0, y, -k1, x, 0.0, 0.0)
    t = kv - c * kv
    o0, o1, o2 = c * x - s * kx0, c * y - s * kx1, c * z - s * kx2
    if k0 != 0.0:
        o0 = o0 + _scaled(k0, t)
    if k1 != 0.0:
        o1 = o1 + _scaled(k1, t)
    if k2 != 0.0:
        o2 = o2 + _scaled(k2, t)
    return o0, o1, o2


def _back(C, K, cs, w0, gx, gy, gz, hx, hy, hz):
    """``g`` and ``h`` taken back through joints ``0 .. w0 - 1`` in order (``cs (n, 2)``: their
    cosines and sines; :func:`_rot_inv` each, in one call)."""
    for j in range(w0):
        c, s = cs[j, 0], cs[j, 1]
        code = K[KJ0 + 3 * j]
        if code == 0:
            gy, gz, hy, hz = c * gy + s * gz, c * gz - s * gy, c * hy + s * hz, c * hz - s * hy
        elif code == 3:
            gy, gz, hy, hz = c * gy - s * gz, s * gy + c * gz, c * hy - s * hz, s * hy + c * hz
        elif code == 1:
            gx, gz, hx, hz = c * gx - s * gz, c * gz + s * gx, c * hx - s * hz, c * hz + s * hx
        elif code == 4:
            gx, gz, hx, hz = s * gz + c * gx, c * gz - s * gx, s * hz + c * hx, c * hz - s * hx
        elif code == 2:
            gx, gy, hx, hy = c * gx + s * gy, c * gy - s * gx, c * hx + s * hy, c * hy - s * hx
        elif code == 5:
            gx, gy, hx, hy = c * gx - s * gy, s * gx + c * gy, c * hx - s * hy, s * hx + c * hy
        else:
            gx, gy, gz = _rot_inv(C, K, j, c, s, gx, gy, gz)
            hx, hy, hz = _rot_inv(C, K, j, c, s, hx, hy, hz)
    return gx, gy, gz, hx, hy, hz


def _inside(C, K, j, y, x):
    """``AnalyticIK._inside`` for joint ``j`` (True where it returns None)."""
    mode = K[KJ0 + 3 * j + 1]
    if mode == 0:
        return True
    o = J0 + JW * j
    xr = x if mode >= 4 else x * C[o + 3] + y * C[o + 4]
    lim = (x * x + y * y) * C[o + 5]
    if (mode & 3) == 1:
        return xr >= 0.0 and xr * xr >= lim
    return xr >= 0.0 or xr * xr <= lim


def _unit(y, x):
    """``AnalyticIK._cos_sin`` without a degenerate row."""
    h = math.sqrt(x * x + y * y)    # hypot's result to an ulp, at a quarter of its cost
    if not h > 0.0:
        h = 1.0
    return x / h, y / h


def _sp2_args(C, G, alpha, beta, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1):
    """``analytic._sp2``'s atan2 arguments ``(y2, x2, y1, x1)`` for one sign of gamma, its terms
    in its order (``comb``: a term with a constant factor 0 dropped)."""
    w12 = C[WR + 12]
    y2 = _lin(Pn, alpha, Pm2, G, 0.0, 0.0)
    y1 = _lin(1.0, beta * Qn, 1.0, G * Qm1, 0.0, 0.0) if w12 != 0.0 or P2 != 0.0 else G * Qm1
    if w12 == 0.0:
        x2 = _lin(P1, alpha, Pn, G, 0.0, 0.0)
        x1 = _lin(1.0, beta * Q2, 1.0, G * Qn, 0.0, 0.0) if P2 != 0.0 else G * Qn
    else:
        if P1 == 0.0 and P2 == 0.0:
            x2 = _scaled(Pn, G) if Pn != 0.0 else 0.0
        else:
            x2 = _lin(P1, alpha, P2, beta, 0.0, 0.0)
            if P2 != 0.0:
                m = -1.0 * P2 if P2 != 1.0 else -1.0
                m = m * P2 if P2 != 1.0 else m
                x2 = x2 + m
            if Pn != 0.0:
                x2 = x2 + _scaled(Pn, G)
        x1 = alpha * Q1 + beta * Q2 + (-1.0 * Q1) * Q1 + G * Qn
    return y2, x2, y1, x1


def _wrist_row(C, K, cs, gx, gy, gz, hx, hy, hz, out, cnt):
    """Step 4 for one shoulder solution (``cs (n, 2)``: cosine and sine of each joint before the
    wrist; ``g``, ``h``: the target's two directions, ``AnalyticIK._wrist_frame_vectors``):
    each wrist solution within the limits writes the atan2 arguments of its three angles to
    rows 4-9 of column ``cnt`` of ``out``. Returns the next free column, or -1 when the wrist
    axes are in line (a self-motion: the numpy path decides)."""
    w0, w1, w2 = K[KW0], K[KW1], K[KW2]
    gx, gy, gz, hx, hy, hz = _back(C, K, cs, w0, gx, gy, gz, hx, hy, hz)
    w12, D, nn = C[WR + 12], C[WR + 13], C[WR + 14]
    P1, P2, Pn, Pm2 = C[WRP], C[WRP + 1], C[WRP + 2], C[WRP + 3]
    Q1 = _dot(C, WR, gx, gy, gz)
    Q2 = _dot(C, WR + 3, gx, gy, gz)
    Qn = _dot(C, WR + 6, gx, gy, gz)
    Qm1 = _dot(C, WR + 9, gx, gy, gz)
    qperp = _perp2(C, WR, gx, gy, gz, Q1)
    if qperp <= 1e-16:
        return -1
    e2 = P2 if w12 == 0.0 else P2 - w12 * Q1
    g2 = qperp - e2 * e2 if nn == 1.0 else (qperp - e2 * e2 / nn) / nn
    if not g2 >= -1e-14:
        return cnt
    dup = g2 <= (1e-7 * 1e-7) * min(1.0, qperp)
    gamma = math.sqrt(0.0 if dup else max(g2, 0.0))
    if w12 == 0.0:
        alpha, beta = Q1, P2
    else:
        alpha, beta = (w12 * P2 - Q1) / D, (w12 * Q1 - P2) / D
    for br in range(1 if dup else 2):
        G = gamma if br == 0 else -gamma
        y2, x2, y1, x1 = _sp2_args(C, G, alpha, beta, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1)
        if not (_inside(C, K, w0, y1, x1) and _inside(C, K, w1, y2, x2)):
            continue
        c0, s0 = _unit(y1, x1)
        c1, s1 = _unit(y2, x2)
        rx, ry, rz = _rot_inv(C, K, w0, c0, s0, hx, hy, hz)
        rx, ry, rz = _rot_inv(C, K, w1, c1, s1, rx, ry, rz)
        y6 = _dot(C, VPERP, rx, ry, rz)
        x6 = _dot(C, VREF, rx, ry, rz)
        if not _inside(C, K, w2, y6, x6):
            continue
        out[4, cnt], out[5, cnt], out[6, cnt], out[7, cnt], out[8, cnt], out[9, cnt] = y1, x1, y2, x2, y6, x6
        cnt += 1
    return cnt


def _candidate(C, K, cs, X, Y, Z, U, V, W, g, h, p, out, cnt):
    """Steps 3 and 4 for one shoulder candidate (``p``, ``q`` the subproblem-2 vectors of
    ``AnalyticIK._shoulder_vectors``; ``cs (n, 2)`` with the free joint's and the elbow's cosine
    and sine set; ``p`` its pose, the row of ``g``, ``h``): subproblem 2 on the shoulder pair
    within its limits (``AnalyticIK._shoulder_stage``), then :func:`_wrist_row`. Each solution
    within the limits fills column ``cnt`` of ``out`` rows 0-9 with the atan2 arguments
    ``(y, x)`` of joints a, b, w0, w1, w2. Returns the next free column, or -1 (nothing
    written) for a candidate on a self-motion (an axis in line with another)."""
    a, b = K[KA], K[KB]
    w12, D, nn = C[SH + 15], C[SH + 16], C[SH + 17]
    P1, P2, Pn, Pm2 = _dot(C, SH, X, Y, Z), _dot(C, SH + 3, X, Y, Z), _dot(C, SH + 6, X, Y, Z), _dot(C, SH + 12, X, Y, Z)
    Q1, Q2, Qn, Qm1 = _dot(C, SH, U, V, W), _dot(C, SH + 3, U, V, W), _dot(C, SH + 6, U, V, W), _dot(C, SH + 9, U, V, W)
    pp, qq = X * X + Y * Y + Z * Z, U * U + V * V + W * W
    qperp = _perp2(C, SH, U, V, W, Q1)
    if _perp2(C, SH + 3, X, Y, Z, P2) <= 1e-16 * pp or qperp <= 1e-16 * qq:
        return -1
    e2 = P2 if w12 == 0.0 else P2 - w12 * Q1
    g2 = qperp - e2 * e2 if nn == 1.0 else (qperp - e2 * e2 / nn) / nn
    if not g2 >= -1e-14 * qq:
        return cnt
    dup = g2 <= (1e-7 * 1e-7) * min(qq, qperp)
    gamma = math.sqrt(0.0 if dup else max(g2, 0.0))
    alpha, beta = (Q1, P2) if w12 == 0.0 else ((w12 * P2 - Q1) / D, (w12 * Q1 - P2) / D)
    start = cnt
    for br in range(1 if dup else 2):
        G = gamma if br == 0 else -gamma
        y2, y1 = alpha * Pn + G * Pm2, beta * Qn + G * Qm1
        if w12 == 0.0:
            x2, x1 = alpha * P1 + G * Pn, beta * Q2 + G * Qn
        else:
            x2 = alpha * P1 + beta * P2 + (-1.0 * P2) * P2 + G * Pn
            x1 = alpha * Q1 + beta * Q2 + (-1.0 * Q1) * Q1 + G * Qn
        if not (_inside(C, K, a, y1, x1) and _inside(C, K, b, y2, x2)):
            continue
        cs[a, 0], cs[a, 1] = _unit(y1, x1)
        cs[b, 0], cs[b, 1] = _unit(y2, x2)
        end = _wrist_row(C, K, cs, g[p, 0], g[p, 1], g[p, 2], h[p, 0], h[p, 1], h[p, 2], out, cnt)
        if end < 0:
            return -1
        for k in range(cnt, end):
            out[0, k], out[1, k], out[2, k], out[3, k] = y1, x1, y2, x2
        cnt = end
    return cnt


def _solve(C, K, c_pose, c_key, c_e, px, py, pz, qx, qy, qz, fcos, fsin, ecos, esin, g, h, out, handback, cs):
    """:func:`_candidate` for each shoulder candidate ``r`` (pose ``c_pose[r]``, free value
    ``c_key[r]``, elbow row ``c_e[r]``; ``p``, ``q`` from ``_shoulder_vectors``). Each solution
    is a column of ``out (12, 4 M)``: :func:`_candidate`'s rows, then its elbow row and free
    value's index (rows 10, 11). Returns the number of columns; a candidate on a self-motion
    writes none and is flagged in ``handback``. ``cs (n, 2)``: scratch for the joints' cosines
    and sines."""
    f, e = K[KF], K[KE]
    cnt = 0
    for r in range(c_pose.shape[0]):
        if f >= 0:
            cs[f, 0], cs[f, 1] = fcos[c_key[r]], fsin[c_key[r]]
        cs[e, 0], cs[e, 1] = ecos[c_e[r]], esin[c_e[r]]
        end = _candidate(C, K, cs, px[r], py[r], pz[r], qx[r], qy[r], qz[r], g, h, c_pose[r], out, cnt)
        if end < 0:
            handback[r] = True
            continue
        for k in range(cnt, end):
            out[10, k], out[11, k] = c_e[r], c_key[r]
        cnt = end
    return cnt


def _solve_grid(C, K, e_pose, pE, Wp, dW, ecos, esin, fcos, fsin, fok, g, h, out, hb, cs):
    """As :func:`_solve` for a free joint before the shoulder pair on one grid of free values
    (``fcos``, ``fsin`` ``(F,)``, ``fok`` within its limits) shared by every pose, the
    candidates made here: each elbow row ``i`` (pose ``e_pose[i]``, ``pE[i]`` = x_e - N) x free
    value, screened as ``AnalyticIK._shoulder_exists`` (a superset with a margin: the exact
    test is subproblem 2's), its vector ``q`` = ``Rot(w_f)^T (W - p_f) + p_f - N`` as
    ``_shoulder_vectors``'. Returns ``(columns, handed-back candidates)``, those as rows
    ``(elbow row, free index)`` of ``hb``. ``Wp``, ``dW`` ``(P, 3)``: the wrist centre W and W - N;
    ``cs (n, 2)`` scratch as :func:`_solve`'s."""
    f, e = K[KF], K[KE]
    o = J0 + JW * f
    nn, w12 = C[SH + 17], C[SH + 15]
    wf0, wf1, wf2 = C[o], C[o + 1], C[o + 2]
    w10, w11, w12_ = C[SH], C[SH + 1], C[SH + 2]
    # w1 x wf, for the screen's sinusoid
    cx0, cx1, cx2 = w11 * wf2 - w12_ * wf1, w12_ * wf0 - w10 * wf2, w10 * wf1 - w11 * wf0
    pf0, pf1, pf2, pn0, pn1, pn2 = C[PF], C[PF + 1], C[PF + 2], C[PFN], C[PFN + 1], C[PFN + 2]
    cnt, nhb = 0, 0
    for i in range(e_pose.shape[0]):
        p = e_pose[i]
        d0, d1, d2 = dW[p, 0], dW[p, 1], dW[p, 2]
        u0, u1, u2 = pE[i, 0], pE[i, 1], pE[i, 2]
        dd, uu = d0 * d0 + d1 * d1 + d2 * d2, u0 * u0 + u1 * u1 + u2 * u2
        margin = (1e-9 * (1.0 + 1.0 / nn)) * (dd + uu)
        Kc = (wf0 * w10 + wf1 * w11 + wf2 * w12_) * (d0 * wf0 + d1 * wf1 + d2 * wf2)
        A = d0 * w10 + d1 * w11 + d2 * w12_ - Kc
        B = -(d0 * cx0 + d1 * cx1 + d2 * cx2)
        P2 = _dot(C, SH + 3, u0, u1, u2)
        cs[e, 0], cs[e, 1] = ecos[i], esin[i]
        # W - p_f, taken back through the free joint per value
        y0, y1, y2 = Wp[p, 0] - pf0, Wp[p, 1] - pf1, Wp[p, 2] - pf2
        for k in range(fcos.shape[0]):
            if not fok[k]:
                continue
            S = A * fcos[k] + B * fsin[k] + Kc
            if w12 == 0.0:
                if S * S > dd - P2 * P2 / nn + margin:
                    continue
            elif (dd - S * S) - (P2 - w12 * S) ** 2 / nn < -margin:
                continue
            cs[f, 0], cs[f, 1] = fcos[k], fsin[k]
            r0, r1, r2 = _rot_inv(C, K, f, fcos[k], fsin[k], y0, y1, y2)
            end = _candidate(C, K, cs, u0, u1, u2, r0 + pn0, r1 + pn1, r2 + pn2, g, h, p, out, cnt)
            if end < 0:
                hb[nhb, 0], hb[nhb, 1] = i, k
                nhb += 1
                continue
            for j in range(cnt, end):
                out[10, j], out[11, j] = i, k
            cnt = end
    return cnt, nhb


_NAMES = ("_scaled", "_lin", "_dot", "_perp2", "_rot_inv", "_back", "_inside", "_unit", "_sp2_args", "_wrist_row", "_candidate",
          "_solve", "_solve_grid")
_loaded = False


def kernel():
    """``(_solve, _solve_grid)`` compiled (or loaded from numba's cache) at the first call, the
    helpers first and the module's names bound to them (the loops call them as globals); or
    None without numba (``COCOA_DB_NUMBA=0``): the caller uses numpy.

    Compiled without numba's reference counting (``_nrt=False``; nothing here allocates: the
    callers pass every array, the scratch ``cs`` too). With it, each call of a helper that takes
    arrays (``_candidate``'s six, ``_wrist_row``'s four, ``_sp2_args``' one), inlined or not,
    paid an atomic increment and decrement per array: ~half the loop's time (CoCoA's 0.04 m
    build: the loop 0.565 -> 0.288 s on 8 chunks, the same columns bit for bit)."""
    global _loaded
    if not accel.ENABLED:
        return None
    if not _loaded:   # compile_functions holds accel's lock and skips what another thread compiled
        accel.compile_functions(globals(), _NAMES, inline=_NAMES[:8], options={"_nrt": False})
        _loaded = True
    return _solve, _solve_grid

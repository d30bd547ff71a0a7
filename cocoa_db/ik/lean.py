"""The single-call path of the S-R-S solver: one pose, one free value, in plain Python floats.

A batched numpy call costs ~1 us per array operation whatever the array's size, and the
closed form of :mod:`cocoa_db.ik.analytic` takes a few hundred of them, so one pose paid
~600 us for work that is ~2,000 floating-point operations. Here the same decomposition
(elbow by the law of cosines, subproblem 2 on the shoulder pair, subproblem 2 + 1 on the
wrist) runs on floats with the model's constants read once (:class:`ScalarSRS`); rotations
about coordinate axes are specialised when the solver is built.

It takes exactly the decisions of the batched solver (same formulas, same tolerances, same
double-root snap) and returns None -- "use the batched path" -- wherever that solver would
treat a self-motion (an axis in line with another: straight elbow, wrist centre on a
shoulder axis, wrist axes in line), so degenerate poses keep one implementation.
``tests/test_ik.py::test_lean_single_call_equals_batch`` checks the two agree.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi
_PI = math.pi


def rigid_floats(T) -> list | None:
    """The 16 entries of one ``(4, 4)`` float transform as floats, or None when it is not a
    finite rigid transform (the caller's full validation then raises the typed error)."""
    if type(T) is not np.ndarray or T.shape != (4, 4) or T.dtype != np.float64:
        return None
    r = T.ravel().tolist()
    if not all(map(math.isfinite, r)):
        return None
    a, b, c, _, d, e, f, _, g, h, i, _, z0, z1, z2, one = r
    # columns orthonormal (R^T R = I within 1e-6, as validate.check_transforms), det > 0, last row 0 0 0 1
    for u, v, w in ((a * a + d * d + g * g - 1.0, b * b + e * e + h * h - 1.0, c * c + f * f + i * i - 1.0),
                    (a * b + d * e + g * h, a * c + d * f + g * i, b * c + e * f + h * i)):
        if abs(u) > 1e-6 or abs(v) > 1e-6 or abs(w) > 1e-6:
            return None
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if det <= 0.0 or abs(z0) > 1e-6 or abs(z1) > 1e-6 or abs(z2) > 1e-6 or abs(one - 1.0) > 1e-6:
        return None
    return r


def _rotator(k: np.ndarray):
    """``rot(c, s, x, y, z) -> (x', y', z')``: rotation about the constant unit axis ``k`` by the
    angle of cosine ``c`` and sine ``s`` (pass ``-s`` for the inverse); coordinate axes get a
    four-multiplication form."""
    nz = np.flatnonzero(k)
    if len(nz) == 1 and abs(abs(k[nz[0]]) - 1.0) < 1e-15:
        j, sign = int(nz[0]), float(np.sign(k[nz[0]]))
        if j == 0:
            return (lambda c, s, x, y, z: (x, c * y - s * z, s * y + c * z)) if sign > 0 else \
                (lambda c, s, x, y, z: (x, c * y + s * z, c * z - s * y))
        if j == 1:
            return (lambda c, s, x, y, z: (c * x + s * z, y, c * z - s * x)) if sign > 0 else \
                (lambda c, s, x, y, z: (c * x - s * z, y, s * x + c * z))
        return (lambda c, s, x, y, z: (c * x - s * y, s * x + c * y, z)) if sign > 0 else \
            (lambda c, s, x, y, z: (c * x + s * y, c * y - s * x, z))
    kx, ky, kz = (float(t) for t in k)

    def rot(c, s, x, y, z):
        t = (1.0 - c) * (kx * x + ky * y + kz * z)
        return (c * x + s * (ky * z - kz * y) + t * kx, c * y + s * (kz * x - kx * z) + t * ky,
                c * z + s * (kx * y - ky * x) + t * kz)
    return rot


def _floats(v) -> tuple:
    return tuple(float(t) for t in v)


class _SP2:
    """Constants of subproblem 2 on two meeting unit axes (as ``analytic._sp2_constants``)."""

    def __init__(self, k: dict):
        self.w1, self.w2, self.n = _floats(k["w1"]), _floats(k["w2"]), _floats(k["n"])
        self.m1, self.m2 = _floats(k["m1"]), _floats(k["m2"])
        self.w12, self.D, self.nn = float(k["w12"]), float(k["D"]), float(k["nn"])


def _sp2(k: _SP2, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1, qperp2, scale, snap):
    """Subproblem 2 as ``analytic._sp2`` for one candidate: the branches ``(y2, x2, y1, x1)``
    (atan2 arguments of the second and the first angle), one for a double root, none if no root."""
    w12, nn = k.w12, k.nn
    if w12 == 0.0:
        alpha, beta, e2 = Q1, P2, P2
    else:
        alpha, beta, e2 = (w12 * P2 - Q1) / k.D, (w12 * Q1 - P2) / k.D, P2 - w12 * Q1
    g2 = qperp2 - e2 * e2 if nn == 1.0 else (qperp2 - e2 * e2 / nn) / nn
    if g2 < -1e-14 * scale:
        return ()
    dup = g2 <= (snap * snap) * min(scale, qperp2)   # as analytic._sp2
    gamma = 0.0 if dup else math.sqrt(max(g2, 0.0))
    out = []
    for G in ((gamma,) if dup else (gamma, -gamma)):
        y2 = alpha * Pn + G * Pm2
        y1 = beta * Qn + G * Qm1
        if w12 == 0.0:
            x2 = alpha * P1 + G * Pn
            x1 = beta * Q2 + G * Qn
        else:
            x2 = alpha * P1 + beta * P2 - P2 * P2 + G * Pn
            x1 = alpha * Q1 + beta * Q2 - Q1 * Q1 + G * Qn
        out.append((y2, x2, y1, x1))
    return out


def _cs(y, x):
    h = math.hypot(x, y)
    if h <= 0.0:
        return 1.0, 0.0
    return x / h, y / h


class ScalarSRS:
    """One pose, one free value of an :class:`~cocoa_db.ik.analytic.AnalyticIK` (Transform6D),
    in Python floats; built from the solver's prepared constants (see the module docstring)."""

    def __init__(self, ik):
        from cocoa_db.ik.analytic import SP2_SNAP

        st = ik.structure
        cfg = ik.config
        self.n, self.f = st.n, st.free_index
        self.a, self.b = st.pair
        self.e = st.elbow
        self.w = st.wrist
        self.snap = SP2_SNAP
        self.check = bool(cfg.check_limits)
        self.tol = float(cfg.limit_tol)
        self.lo, self.hi = ik.lower.tolist(), ik.upper.tolist()
        self.wide, self.mid = ik._wide.tolist(), ik._mid.tolist()
        self.rot = [_rotator(st.omega[j]) for j in range(self.n)]
        self.om = [_floats(st.omega[j]) for j in range(self.n)]
        self.pts = [_floats(st.points[j]) for j in range(self.n)]
        self.N = _floats(ik._N)
        self.Rw = _floats(st.wrist_in_tool)
        pe, we = ik._elbow
        u, v = ik._R - pe, ik._N - pe
        X0, Xc, Xs = ik._Xe
        self.X0, self.Xc, self.Xs = _floats(X0), _floats(Xc), _floats(Xs)
        A, B = float(np.dot(Xc, v)), float(np.dot(Xs, v))
        self.elbow_rho, self.elbow_phi = math.hypot(A, B), math.atan2(B, A)
        self.elbow_K0 = 0.5 * (float(np.dot(u, u)) + float(np.dot(v, v))) - float(np.dot(we, u)) * float(np.dot(we, v))
        self.sh, self.wr = _SP2(ik._sh), _SP2(ik._wr)
        self.wrP = ik._wrP
        self.gk, self.hk = _floats(ik._MRt_pw), _floats(ik._MRt_v)
        self.vref, self.vref_perp = _floats(ik._vref), _floats(ik._vref_perp)
        self.lims = self._limits(ik)
        self.free_first = self.f is not None and not (self.f == 2 or self.f > self.b)

    def _angle(self, j, th):
        """``(theta, ok)`` as ``AnalyticIK._fit``: the representative of a wide joint, the limit test."""
        if self.wide[j]:
            th = th + TWO_PI * round((self.mid[j] - th) / TWO_PI)
        if not self.check:
            return th, True
        return th, self.lo[j] - self.tol <= th <= self.hi[j] + self.tol

    def _inside(self, j, y, x) -> bool:
        """``AnalyticIK._inside`` for one angle ``atan2(y, x)``: the cosine-form limit test, so
        both paths take the same decision at a limit (near +-pi it is looser than 1e-9 rad)."""
        lim = self.lims[j]
        if lim is None:
            return True
        cm, sm, ch = lim
        xr = x * cm + y * sm
        bound = (x * x + y * y) * (ch * ch)
        if ch >= 0.0:
            return xr >= 0.0 and xr * xr >= bound
        return xr >= 0.0 or xr * xr <= bound

    def _limits(self, ik):
        """Per joint: None (no test: limits off, or a range of 2 pi) or (cos mid, sin mid, cos half)."""
        out = []
        for j in range(self.n):
            lo, hi, tol = self.lo[j], self.hi[j], self.tol
            if not self.check or not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo + 2 * tol >= TWO_PI \
                    or 0.5 * (hi - lo) + tol >= math.pi:
                out.append(None)
                continue
            mid = 0.5 * (lo + hi)
            out.append((1.0, 0.0, math.cos(0.5 * (hi - lo) + tol)) if mid == 0.0 else
                       (math.cos(mid), math.sin(mid), math.cos(0.5 * (hi - lo) + tol)))
        return out

    def _out(self, j, y, x) -> float:
        """``AnalyticIK._output_angle``: atan2, and the representative of a wide joint."""
        th = math.atan2(y, x)
        if self.wide[j]:
            th = th + TWO_PI * round((self.mid[j] - th) / TWO_PI)
        return th

    def _clip(self, j, th):
        if self.check:
            return min(max(th, self.lo[j]), self.hi[j])
        return th

    def solve(self, r: list, v: float):
        """Solutions (a list of joint lists) of the pose with entries ``r`` (see
        :func:`rigid_floats`) and free value ``v``; None where the batched path must decide."""
        f = self.f
        if f is not None and self.check and not (self.lo[f] - self.tol <= v <= self.hi[f] + self.tol):
            return []
        cf, sf = (math.cos(v), math.sin(v)) if f is not None else (1.0, 0.0)
        R00, R01, R02, px, R10, R11, R12, py, R20, R21, R22, pz = r[:12]
        rx, ry, rz = self.Rw
        W = (px + R00 * rx + R01 * ry + R02 * rz, py + R10 * rx + R11 * ry + R12 * rz, pz + R20 * rx + R21 * ry + R22 * rz)
        N = self.N
        dW = (W[0] - N[0], W[1] - N[1], W[2] - N[2])
        xr = (self.elbow_K0 - 0.5 * (dW[0] * dW[0] + dW[1] * dW[1] + dW[2] * dW[2])) / self.elbow_rho
        if abs(xr) > 1.0 + 1e-12:
            return []
        acs = math.acos(min(max(xr, -1.0), 1.0))
        dup = acs < 1e-7 or acs > _PI - 1e-7
        if dup:
            acs = 0.0 if acs < 1e-7 else _PI
        gk, hk = self.gk, self.hk
        g = (R00 * gk[0] + R01 * gk[1] + R02 * gk[2], R10 * gk[0] + R11 * gk[1] + R12 * gk[2], R20 * gk[0] + R21 * gk[1] + R22 * gk[2])
        h = (R00 * hk[0] + R01 * hk[1] + R02 * hk[2], R10 * hk[0] + R11 * hk[1] + R12 * hk[2], R20 * hk[0] + R21 * hk[1] + R22 * hk[2])
        qv = dW
        if self.free_first:   # q = e_f^-1 W - N
            pf = self.pts[f]
            y = self.rot[f](cf, -sf, W[0] - pf[0], W[1] - pf[1], W[2] - pf[2])
            qv = (y[0] + pf[0] - N[0], y[1] + pf[1] - N[1], y[2] + pf[2] - N[2])
        out = []
        for sgn in ((1.0,) if dup else (1.0, -1.0)):
            th = self.elbow_phi + sgn * acs
            th, ok = self._angle(self.e, _PI - (_PI - th) % TWO_PI)
            if not ok:
                continue
            if self._shoulder(th, qv, (cf, sf), W, g, h, v, out) is None:
                return None
        return out

    def _shoulder(self, th_e, qv, csf, W, g, h, v, out):
        """Step 3 for one elbow angle; appends to ``out``; None on a self-motion."""
        ce, se = math.cos(th_e), math.sin(th_e)
        X0, Xc, Xs, N = self.X0, self.Xc, self.Xs, self.N
        xe = (X0[0] + Xc[0] * ce + Xs[0] * se, X0[1] + Xc[1] * ce + Xs[1] * se, X0[2] + Xc[2] * ce + Xs[2] * se)
        f = self.f
        if f is not None and not self.free_first:   # p = e_f(x_e) - N
            pf = self.pts[f]
            y = self.rot[f](csf[0], csf[1], xe[0] - pf[0], xe[1] - pf[1], xe[2] - pf[2])
            p0, p1, p2 = y[0] + pf[0] - N[0], y[1] + pf[1] - N[1], y[2] + pf[2] - N[2]
        else:
            p0, p1, p2 = xe[0] - N[0], xe[1] - N[1], xe[2] - N[2]
        q0, q1, q2 = qv
        k = self.sh
        w1, w2, kn, m1, m2 = k.w1, k.w2, k.n, k.m1, k.m2
        P1 = w1[0] * p0 + w1[1] * p1 + w1[2] * p2
        P2 = w2[0] * p0 + w2[1] * p1 + w2[2] * p2
        Q1 = w1[0] * q0 + w1[1] * q1 + w1[2] * q2
        d0, d1, d2 = q0 - w1[0] * Q1, q1 - w1[1] * Q1, q2 - w1[2] * Q1
        qperp = d0 * d0 + d1 * d1 + d2 * d2
        d0, d1, d2 = p0 - w2[0] * P2, p1 - w2[1] * P2, p2 - w2[2] * P2
        qq = q0 * q0 + q1 * q1 + q2 * q2
        if qperp <= 1e-16 * qq or d0 * d0 + d1 * d1 + d2 * d2 <= 1e-16 * (p0 * p0 + p1 * p1 + p2 * p2):
            return None   # q on axis a or p on axis b: a self-motion (batched path)
        branches = _sp2(k, P1, P2, kn[0] * p0 + kn[1] * p1 + kn[2] * p2, m2[0] * p0 + m2[1] * p1 + m2[2] * p2,
                        Q1, w2[0] * q0 + w2[1] * q1 + w2[2] * q2, kn[0] * q0 + kn[1] * q1 + kn[2] * q2,
                        m1[0] * q0 + m1[1] * q1 + m1[2] * q2, qperp, qq, self.snap)
        a, b, e = self.a, self.b, self.e
        inside, rot = self._inside, self.rot
        for y2, x2, y1, x1 in branches:
            if not (inside(a, y1, x1) and inside(b, y2, x2)):
                continue
            cs = [None] * self.n
            cs[a], cs[b], cs[e] = _cs(y1, x1), _cs(y2, x2), (ce, se)
            if f is not None:
                cs[f] = csf
            gq, hq = g, h
            for j in range(self.w[0]):   # Q k = R_{w0-1}^T ... R_0^T (R_target M^T k)
                c, s = cs[j]
                gq = rot[j](c, -s, *gq)
                hq = rot[j](c, -s, *hq)
            if self._wrist(gq, hq, (self._out(a, y1, x1), self._out(b, y2, x2), th_e), v, out) is None:
                return None
        return out

    def _wrist(self, gq, hq, abe, v, out):
        """Step 4: subproblem 2 on the first two wrist axes, subproblem 1 on the last."""
        k = self.wr
        w0, w1, w2 = self.w
        P1, P2, Pn, Pm2 = self.wrP
        g0, g1, g2 = gq
        kw1, kw2, kn, km1 = k.w1, k.w2, k.n, k.m1
        Q1 = kw1[0] * g0 + kw1[1] * g1 + kw1[2] * g2
        d0, d1, d2 = g0 - kw1[0] * Q1, g1 - kw1[1] * Q1, g2 - kw1[2] * Q1
        qperp = d0 * d0 + d1 * d1 + d2 * d2
        if qperp <= 1e-16:
            return None   # last wrist axis in line with the first: a self-motion
        branches = _sp2(k, P1, P2, Pn, Pm2, Q1, kw2[0] * g0 + kw2[1] * g1 + kw2[2] * g2,
                        kn[0] * g0 + kn[1] * g1 + kn[2] * g2, km1[0] * g0 + km1[1] * g1 + km1[2] * g2,
                        qperp, 1.0, self.snap)
        vr, vp = self.vref, self.vref_perp
        inside, out_angle, clip = self._inside, self._out, self._clip
        a, b, e, f = self.a, self.b, self.e, self.f
        for y2, x2, y1, x1 in branches:
            if not (inside(w0, y1, x1) and inside(w1, y2, x2)):
                continue
            c0, s0 = _cs(y1, x1)
            c1, s1 = _cs(y2, x2)
            r = self.rot[w1](c1, -s1, *self.rot[w0](c0, -s0, *hq))
            y6, x6 = vp[0] * r[0] + vp[1] * r[1] + vp[2] * r[2], vr[0] * r[0] + vr[1] * r[1] + vr[2] * r[2]
            if not inside(w2, y6, x6):
                continue
            q = [0.0] * self.n
            q[a], q[b], q[e] = clip(a, abe[0]), clip(b, abe[1]), clip(e, abe[2])
            q[w0], q[w1], q[w2] = clip(w0, out_angle(w0, y1, x1)), clip(w1, out_angle(w1, y2, x2)), clip(w2, out_angle(w2, y6, x6))
            if f is not None:
                q[f] = v
            out.append(q)
        return out


def free_floats(free_values, has_free: bool) -> list | None:
    """The free values of one call as floats (a number or a short 1-D array; ``[0.0]`` without a
    free joint), or None where the full validation must look (then it raises or takes the grid)."""
    if free_values is None:
        return None if has_free else [0.0]
    if isinstance(free_values, (float, int)) and not isinstance(free_values, bool):
        vals = [float(free_values)]
    elif type(free_values) is np.ndarray and free_values.ndim <= 1 and free_values.size <= 8 \
            and free_values.dtype.kind in "fi":
        vals = free_values.astype(float).ravel().tolist()
    else:
        return None
    if not vals or not all(map(math.isfinite, vals)) or (not has_free and any(vals)):
        return None
    return vals

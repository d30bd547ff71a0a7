"""The single-call paths of the S-R-S solver: one pose with its free value in plain Python
floats (:class:`ScalarSRS`), one pose over the free grid in small numpy arrays (:class:`GridSRS`).

A batched numpy call costs ~1 us per array operation whatever the array's size, and the
closed form of :mod:`cocoa_db.ik.analytic` takes a few hundred of them, so one pose paid
~600 us for work that is ~2,000 floating-point operations. Here the same decomposition
(elbow by the law of cosines, subproblem 2 on the shoulder pair, subproblem 2 + 1 on the
wrist) runs on floats, its shoulder and wrist steps compiled per arm as straight-line Python
with the model's constants in the text (:func:`_compile`); over the grid, the elbow stays in
floats (it does not depend on the free value) and the rest runs on arrays over (elbow branch,
free value, branch).

Both take exactly the decisions of the batched solver (same formulas, same tolerances, same
double-root snap) and return None -- "use the batched path" -- wherever that solver would
treat a self-motion (an axis in line with another: straight elbow, wrist centre on a
shoulder axis, wrist axes in line), so degenerate poses keep one implementation.
``tests/test_ik_latency.py`` and ``tests/test_ik.py::test_lean_single_call_equals_batch``
check they agree.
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
    if not math.isfinite(sum(r)):   # a NaN or an infinity makes the sum so (an overflow only sends it to the full path)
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


#: Rotation of ``(x, y, z)`` about a coordinate axis ``(index, sign)`` by the angle of cosine
#: ``c`` and sine ``s``, four multiplications (the same text is compiled for floats and arrays).
_AXIS_FORMS = {
    (0, 1.0): ("{x}", "{c} * {y} - {s} * {z}", "{s} * {y} + {c} * {z}"),
    (0, -1.0): ("{x}", "{c} * {y} + {s} * {z}", "{c} * {z} - {s} * {y}"),
    (1, 1.0): ("{c} * {x} + {s} * {z}", "{y}", "{c} * {z} - {s} * {x}"),
    (1, -1.0): ("{c} * {x} - {s} * {z}", "{y}", "{s} * {x} + {c} * {z}"),
    (2, 1.0): ("{c} * {x} - {s} * {y}", "{s} * {x} + {c} * {y}", "{z}"),
    (2, -1.0): ("{c} * {x} + {s} * {y}", "{c} * {y} - {s} * {x}", "{z}"),
}


def _axis(k):
    """``(index, sign)`` if ``k`` is exactly a signed coordinate axis, else None."""
    k = np.asarray(k, dtype=float)
    nz = np.flatnonzero(k)
    if len(nz) == 1 and abs(abs(k[nz[0]]) - 1.0) < 1e-15:
        return int(nz[0]), float(np.sign(k[nz[0]]))
    return None


def _rotator(k: np.ndarray):
    """``rot(c, s, x, y, z) -> (x', y', z')``: rotation about the constant unit axis ``k`` by the
    angle of cosine ``c`` and sine ``s`` (``_rotator(-k)`` is exactly the inverse,
    ``rot(c, -s, ...)``); coordinate axes get a four-multiplication form."""
    al = _axis(k)
    if al is not None:
        forms = [t.format(c="c", s="s", x="x", y="y", z="z") for t in _AXIS_FORMS[al]]
        return eval("lambda c, s, x, y, z: (" + ", ".join(forms) + ")")   # noqa: S307 (our own text)
    kx, ky, kz = (float(t) for t in k)

    def rot(c, s, x, y, z):
        t = (1.0 - c) * (kx * x + ky * y + kz * z)
        return (c * x + s * (ky * z - kz * y) + t * kx, c * y + s * (kz * x - kx * z) + t * ky,
                c * z + s * (kx * y - ky * x) + t * kz)
    return rot


def _back_chain(omega, joints, names: dict, vectors: str = "gh"):
    """``back(ca, sa, cb, sb, ce, se, cf, sf, g, h) -> (g', h')``: the two wrist reference
    vectors taken back through ``joints`` in order (``R_j^T``; joint ``j``'s cosine and sine are
    the arguments ``names[j]``), compiled once per arm as straight-line code: a Python call and
    a tuple per joint and vector are what a loop of :func:`_rotator` calls costs. The same
    arithmetic, on floats or arrays alike."""
    lines = [f"def back(ca, sa, cb, sb, ce, se, cf, sf, {', '.join(vectors)}):"] + [f"    {v}0, {v}1, {v}2 = {v}" for v in vectors]
    ns = {}
    for j in joints:
        c, s = names[j]
        k = -np.asarray(omega[j], dtype=float)
        al = _axis(k)
        for v in vectors:
            x, y, z = f"{v}0", f"{v}1", f"{v}2"
            if al is None:
                ns[f"rot{j}"] = _rotator(k)
                lines.append(f"    {x}, {y}, {z} = rot{j}({c}, {s}, {x}, {y}, {z})")
            else:
                forms = [t.format(c=c, s=s, x=x, y=y, z=z) for t in _AXIS_FORMS[al]]
                lines.append(f"    {x}, {y}, {z} = " + ", ".join(forms))
    lines.append("    return " + ", ".join(f"({v}0, {v}1, {v}2)" for v in vectors))
    exec("\n".join(lines), ns)   # noqa: S102 (our own text)
    return ns["back"]


def _floats(v) -> tuple:
    return tuple(float(t) for t in v)


class _SP2:
    """Constants of subproblem 2 on two meeting unit axes (as ``analytic._sp2_constants``)."""

    def __init__(self, k: dict):
        self.w1, self.w2, self.n = _floats(k["w1"]), _floats(k["w2"]), _floats(k["n"])
        self.m1, self.m2 = _floats(k["m1"]), _floats(k["m2"])
        self.w12, self.D, self.nn = float(k["w12"]), float(k["D"]), float(k["nn"])


def _sp2_rows(G, alpha, beta, w12, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1):
    """``(y2, x2, y1, x1)``: the arguments of the two angles of subproblem 2 for the branch
    ``G`` (floats, or arrays that broadcast): one formula for the float and the array paths."""
    y2 = alpha * Pn + G * Pm2
    y1 = beta * Qn + G * Qm1
    if w12 == 0.0:
        return y2, alpha * P1 + G * Pn, y1, beta * Q2 + G * Qn
    return y2, alpha * P1 + beta * P2 - P2 * P2 + G * Pn, y1, alpha * Q1 + beta * Q2 - Q1 * Q1 + G * Qn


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
        out.append(_sp2_rows(G, alpha, beta, w12, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1))
    return out


def _num(c: float) -> str:
    return f"({float(c)!r})"


def _dot_text(k, v) -> str:
    """``k . v`` as text for the constant ``k`` and the variable names ``v``: zero entries
    skipped, +-1 entries not multiplied (the sum differs from the full one only in the sign of a zero)."""
    out = ""
    for c, name in zip(k, v):
        c = float(c)
        if c == 0.0:
            continue
        if c in (1.0, -1.0):
            out += (f" + {name}" if out else name) if c == 1.0 else (f" - {name}" if out else f"-{name}")
        else:
            out += f" + {_num(c)} * {name}" if out else f"{_num(c)} * {name}"
    return out or "0.0"


def _perp_text(k, v, kv: str) -> str:
    """``|v - kv k|^2`` as text, component-wise; a component that vanishes identically (``k``
    a signed coordinate axis) is left out of the sum (exactly: it adds a zero)."""
    al = _axis(k)
    if al is not None:
        rest = [v[i] for i in range(3) if i != al[0]]
        return f"{rest[0]} * {rest[0]} + {rest[1]} * {rest[1]}"
    d = [f"({v[i]} - {_num(k[i])} * {kv})" for i in range(3)]
    return " + ".join(f"{t} * {t}" for t in d)


def _inside_text(L, y: str, x: str) -> str:
    """The limit test of one angle ``atan2(y, x)`` as a condition (``L`` as ``ScalarSRS.L``)."""
    if L is None:
        return "True"
    cm, sm, c2, pos = L
    xr = x if cm == 1.0 and sm == 0.0 else f"({x} * {_num(cm)} + {y} * {_num(sm)})"
    bd = f"(({x} * {x} + {y} * {y}) * {_num(c2)})"
    return f"({xr} >= 0.0 and {xr} * {xr} >= {bd})" if pos else f"({xr} >= 0.0 or {xr} * {xr} <= {bd})"


def _angle_text(s, j: int, th: str) -> list:
    """Lines: joint ``j``'s representative (wide joints) and its clip onto the limits."""
    lines = []
    if s.wide[j]:
        lines.append(f"{th} = {th} + TWO_PI * round(({_num(s.mid[j])} - {th}) / TWO_PI)")
    if s.check:
        lo, hi = _num(s.lo[j]), _num(s.hi[j])
        lines.append(f"{th} = {lo} if {th} < {lo} else {hi} if {th} > {hi} else {th}")
    return lines


def _wrist_text(s) -> list:
    """Step 4 (subproblem 2 on the first two wrist axes, subproblem 1 on the last) as the
    lines of ``wrist(gq, hq, ta, tb, te, v, out)``: appends the joint lists, None on a self-motion."""
    w0, w1, w2 = s.w
    k = s.wr
    g = ("g0", "g1", "g2")
    L = ["def wrist(gq, hq, ta, tb, te, v, out):", "    g0, g1, g2 = gq", f"    Q1 = {_dot_text(k.w1, g)}",
         f"    qperp = {_perp_text(k.w1, g, 'Q1')}",
         "    if qperp <= 1e-16:", "        return None   # last wrist axis in line with the first: a self-motion",
         f"    for y2, x2, y1, x1 in sp2(kwr, {_num(s.wrP[0])}, {_num(s.wrP[1])}, {_num(s.wrP[2])}, {_num(s.wrP[3])}, "
         f"Q1, {_dot_text(k.w2, g)}, {_dot_text(k.n, g)}, {_dot_text(k.m1, g)}, qperp, 1.0, snap):",
         f"        if not {_inside_text(s.L[w0], 'y1', 'x1')}:", "            continue",
         f"        if not {_inside_text(s.L[w1], 'y2', 'x2')}:", "            continue",
         "        hy = hypot(x1, y1)", "        c0, s0 = (x1 / hy, y1 / hy) if hy > 0.0 else (1.0, 0.0)",
         "        hy = hypot(x2, y2)", "        c1, s1 = (x2 / hy, y2 / hy) if hy > 0.0 else (1.0, 0.0)",
         "        r0, r1, r2 = hq"]
    for j, (c, sn) in ((w0, ("c0", "s0")), (w1, ("c1", "s1"))):
        forms = _rot_forms(-np.asarray(s.om[j]), c, sn, ("r0", "r1", "r2"))
        L.append("        r0, r1, r2 = " + ", ".join(forms))
    r = ("r0", "r1", "r2")
    L += [f"        y6 = {_dot_text(s.vref_perp, r)}", f"        x6 = {_dot_text(s.vref, r)}",
          f"        if not {_inside_text(s.L[w2], 'y6', 'x6')}:", "            continue",
          "        t3, t4, t5 = atan2(y1, x1), atan2(y2, x2), atan2(y6, x6)"]
    for j, th in zip(s.order, ("ta", "tb", "te", "t3", "t4", "t5")):
        L += ["        " + t for t in _angle_text(s, j, th)]
    q = ["v"] * s.n
    for j, th in zip(s.order, ("ta", "tb", "te", "t3", "t4", "t5")):
        q[j] = th
    L += [f"        out.append([{', '.join(q)}])", "    return out"]
    return L


def _rot_forms(k, c: str, sn: str, v) -> list:
    """The three expressions of a rotation about the constant axis ``k`` (as :func:`_rotator`)."""
    al = _axis(k)
    x, y, z = v
    if al is not None:
        return [t.format(c=c, s=sn, x=x, y=y, z=z) for t in _AXIS_FORMS[al]]
    kx, ky, kz = (_num(t) for t in k)
    t = f"((1.0 - {c}) * ({kx} * {x} + {ky} * {y} + {kz} * {z}))"
    return [f"{c} * {x} + {sn} * ({ky} * {z} - {kz} * {y}) + {t} * {kx}",
            f"{c} * {y} + {sn} * ({kz} * {x} - {kx} * {z}) + {t} * {ky}",
            f"{c} * {z} + {sn} * ({kx} * {y} - {ky} * {x}) + {t} * {kz}"]


def _shoulder_text(s) -> list:
    """Step 3 (subproblem 2 on the shoulder pair) for one elbow angle as the lines of
    ``shoulder(th_e, qv, cf, sf, g, h, v, out)``; None on a self-motion."""
    k = s.sh
    X0, Xc, Xs, N = s.X0, s.Xc, s.Xs, s.N
    L = ["def shoulder(th_e, qv, cf, sf, g, h, v, out):", "    ce, se = cos(th_e), sin(th_e)"]
    for i in range(3):
        L.append(f"    xe{i} = {_num(X0[i])} + {_num(Xc[i])} * ce + {_num(Xs[i])} * se")
    if s.f is not None and not s.free_first:   # p = e_f(x_e) - N
        pf = s.pts[s.f]
        L.append(f"    y0, y1, y2 = xe0 - {_num(pf[0])}, xe1 - {_num(pf[1])}, xe2 - {_num(pf[2])}")
        L.append("    y0, y1, y2 = " + ", ".join(_rot_forms(np.asarray(s.om[s.f]), "cf", "sf", ("y0", "y1", "y2"))))
        L += [f"    p{i} = y{i} + {_num(pf[i])} - {_num(N[i])}" for i in range(3)]
    else:
        L += [f"    p{i} = xe{i} - {_num(N[i])}" for i in range(3)]
    p, q = ("p0", "p1", "p2"), ("q0", "q1", "q2")
    L += ["    q0, q1, q2 = qv", f"    P1 = {_dot_text(k.w1, p)}", f"    P2 = {_dot_text(k.w2, p)}",
          f"    Q1 = {_dot_text(k.w1, q)}", f"    qperp = {_perp_text(k.w1, q, 'Q1')}",
          "    qq = q0 * q0 + q1 * q1 + q2 * q2",
          f"    if qperp <= 1e-16 * qq or {_perp_text(k.w2, p, 'P2')} <= 1e-16 * (p0 * p0 + p1 * p1 + p2 * p2):",
          "        return None   # q on axis a or p on axis b: a self-motion (batched path)",
          f"    for y2, x2, y1, x1 in sp2(ksh, P1, P2, {_dot_text(k.n, p)}, {_dot_text(k.m2, p)}, Q1, "
          f"{_dot_text(k.w2, q)}, {_dot_text(k.n, q)}, {_dot_text(k.m1, q)}, qperp, qq, snap):",
          f"        if not {_inside_text(s.L[s.a], 'y1', 'x1')}:", "            continue",
          f"        if not {_inside_text(s.L[s.b], 'y2', 'x2')}:", "            continue",
          "        hy = hypot(x1, y1)", "        ca, sa = (x1 / hy, y1 / hy) if hy > 0.0 else (1.0, 0.0)",
          "        hy = hypot(x2, y2)", "        cb, sb = (x2 / hy, y2 / hy) if hy > 0.0 else (1.0, 0.0)",
          "        gq, hq = back(ca, sa, cb, sb, ce, se, cf, sf, g, h)",
          "        if wrist(gq, hq, atan2(y1, x1), atan2(y2, x2), th_e, v, out) is None:", "            return None",
          "    return out"]
    return L


def _solve_text(s) -> list:
    """The whole float path of one pose and one free value (:meth:`ScalarSRS.solve` up to
    step 3, then ``shoulder``) as the lines of ``solve(r, v)``."""
    f, e = s.f, s.e
    L = ["def solve(r, v):"]
    if f is not None and s.check:
        L += [f"    if not ({_num(s.lo[f] - s.tol)} <= v <= {_num(s.hi[f] + s.tol)}):", "        return []"]
    L.append("    cf, sf = cos(v), sin(v)" if f is not None else "    cf, sf = 1.0, 0.0")
    L.append("    R00, R01, R02, px, R10, R11, R12, py, R20, R21, R22, pz = r[:12]")
    rows = (("R00", "R01", "R02"), ("R10", "R11", "R12"), ("R20", "R21", "R22"))
    for i, (p, row) in enumerate(zip(("px", "py", "pz"), rows)):
        L.append(f"    W{i} = {p} + {_dot_text(s.Rw, row)}")
        L.append(f"    dW{i} = W{i} - {_num(s.N[i])}")
    L += [f"    xr = ({_num(s.elbow_K0)} - 0.5 * (dW0 * dW0 + dW1 * dW1 + dW2 * dW2)) / {_num(s.elbow_rho)}",
          "    if abs(xr) > 1.0 + 1e-12:", "        return []",
          "    acs = acos(-1.0 if xr < -1.0 else 1.0 if xr > 1.0 else xr)",
          "    dup = acs < 1e-7 or acs > PI - 1e-7", "    if dup:", "        acs = 0.0 if acs < 1e-7 else PI"]
    for name, k in (("g", s.gk), ("h", s.hk)):
        L.append(f"    {name}0, {name}1, {name}2 = " + ", ".join(_dot_text(k, row) for row in rows))
    if s.lead_free:   # the free joint comes first in Q = ... R_0^T: shared by every branch
        k = -np.asarray(s.om[f])
        for name in "gh":
            L.append(f"    {name}0, {name}1, {name}2 = " + ", ".join(_rot_forms(k, "cf", "sf", tuple(f"{name}{i}" for i in range(3)))))
    if s.free_first:   # q = e_f^-1 W - N
        pf, N = s.pts[f], s.N
        L.append("    y0, y1, y2 = " + ", ".join(f"W{i} - {_num(pf[i])}" for i in range(3)))
        L.append("    y0, y1, y2 = " + ", ".join(_rot_forms(-np.asarray(s.om[f]), "cf", "sf", ("y0", "y1", "y2"))))
        L.append("    qv = (" + ", ".join(f"y{i} + {_num(pf[i])} - {_num(N[i])}" for i in range(3)) + ")")
    else:
        L.append("    qv = (dW0, dW1, dW2)")
    L += ["    g, h = (g0, g1, g2), (h0, h1, h2)", "    out = []",
          "    for sgn in ((1.0,) if dup else (1.0, -1.0)):",
          f"        th = {_num(s.elbow_phi)} + sgn * acs", "        th = PI - (PI - th) % TWO_PI"]
    if s.wide[e]:
        L.append(f"        th = th + TWO_PI * round(({_num(s.mid[e])} - th) / TWO_PI)")
    if s.check:
        L += [f"        if not ({_num(s.lo[e] - s.tol)} <= th <= {_num(s.hi[e] + s.tol)}):", "            continue"]
    L += ["        if shoulder(th, qv, cf, sf, g, h, v, out) is None:", "            return None", "    return out"]
    return L


def _compile(s) -> object:
    """:class:`ScalarSRS`'s steps 3 and 4 as straight-line Python with the arm's constants in
    the text (zero terms of the constant axes dropped, limit tests and clips inline): one pose
    pays for the arithmetic, not for attribute look-ups, tuple indexing and calls. The same
    formulas, in the same order, as the batched solver's; returns ``shoulder`` and ``solve``."""
    ns = {"cos": math.cos, "sin": math.sin, "acos": math.acos, "atan2": math.atan2, "hypot": math.hypot,
          "TWO_PI": TWO_PI, "PI": _PI, "sp2": _sp2, "ksh": s.sh, "kwr": s.wr, "snap": s.snap, "back": s.back}
    exec("\n".join(_wrist_text(s) + [""] + _shoulder_text(s) + [""] + _solve_text(s)), ns)   # noqa: S102 (our own text)
    return ns["shoulder"], ns["solve"]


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
        self.rot_inv = [_rotator(-st.omega[j]) for j in range(self.n)]   # exactly rot(c, -s, ...)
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
        # inline limit tests: None or (cos mid, sin mid, cos^2 half, cos half >= 0); None also where
        # the test passes every angle in floating point: mid 0 and cos^2 half == 1 (a range of
        # 2 pi - 7e-9 as +-3.14159265 with its slack), as x^2 <= fl(x^2 + y^2) always holds
        self.L = [None if lim is None or (lim[:2] == (1.0, 0.0) and lim[2] < 0.0 and lim[2] * lim[2] >= 1.0)
                  else (lim[0], lim[1], lim[2] * lim[2], lim[2] >= 0.0) for lim in self.lims]
        self.lead_free = self.f == 0 and self.w[0] > 0
        self.rest = [j for j in range(self.w[0]) if not (self.lead_free and j == self.f)]
        names = {self.a: ("ca", "sa"), self.b: ("cb", "sb"), self.e: ("ce", "se")}
        if self.f is not None:
            names[self.f] = ("cf", "sf")
        self.back = _back_chain(st.omega, self.rest, names)
        self.order = (self.a, self.b, self.e) + tuple(self.w)
        # solve(r, v) -> solutions (a list of joint lists) of the pose with entries r (see rigid_floats)
        # and free value v, None where the batched path must decide: compiled (_solve_text)
        self.shoulder, self.solve = _compile(self)

    def _angle(self, j, th):
        """``(theta, ok)`` as ``AnalyticIK._fit``: the representative of a wide joint, the limit test."""
        if self.wide[j]:
            th = th + TWO_PI * round((self.mid[j] - th) / TWO_PI)
        if not self.check:
            return th, True
        return th, self.lo[j] - self.tol <= th <= self.hi[j] + self.tol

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

    def _pose(self, r):
        """What one pose fixes whatever the free value: the wrist centre ``W``, ``W - N``, the
        elbow angles within limits (law of cosines), ``R_target M^T k`` for the two wrist
        reference directions; None if the wrist centre is out of reach."""
        R00, R01, R02, px, R10, R11, R12, py, R20, R21, R22, pz = r[:12]
        rx, ry, rz = self.Rw
        W = (px + R00 * rx + R01 * ry + R02 * rz, py + R10 * rx + R11 * ry + R12 * rz, pz + R20 * rx + R21 * ry + R22 * rz)
        N = self.N
        dW = (W[0] - N[0], W[1] - N[1], W[2] - N[2])
        xr = (self.elbow_K0 - 0.5 * (dW[0] * dW[0] + dW[1] * dW[1] + dW[2] * dW[2])) / self.elbow_rho
        if abs(xr) > 1.0 + 1e-12:
            return None
        acs = math.acos(min(max(xr, -1.0), 1.0))
        dup = acs < 1e-7 or acs > _PI - 1e-7
        if dup:
            acs = 0.0 if acs < 1e-7 else _PI
        elbows = []
        for sgn in ((1.0,) if dup else (1.0, -1.0)):
            th = self.elbow_phi + sgn * acs
            th, ok = self._angle(self.e, _PI - (_PI - th) % TWO_PI)
            if ok:
                elbows.append(th)
        gk, hk = self.gk, self.hk
        g = (R00 * gk[0] + R01 * gk[1] + R02 * gk[2], R10 * gk[0] + R11 * gk[1] + R12 * gk[2], R20 * gk[0] + R21 * gk[1] + R22 * gk[2])
        h = (R00 * hk[0] + R01 * hk[1] + R02 * hk[2], R10 * hk[0] + R11 * hk[1] + R12 * hk[2], R20 * hk[0] + R21 * hk[1] + R22 * hk[2])
        return W, dW, elbows, g, h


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


def _dotter(k):
    """``v -> k . v`` for the constant ``k (3,)`` as :func:`_dot_text` compiles it: over arrays
    every zero or +-1 entry of ``k`` is an array operation saved."""
    return eval("lambda v: " + _dot_text(k, ("v[0]", "v[1]", "v[2]")))   # noqa: S307 (our own text)


def _perper(k):
    """``(v, kv) -> |v - kv k|^2`` for the constant unit ``k`` as :func:`_perp_text` compiles it."""
    return eval("lambda v, kv: " + _perp_text(k, ("v[0]", "v[1]", "v[2]"), "kv"))   # noqa: S307 (our own text)


def _sp2_arrays(k: _SP2, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1, qperp2, scale, snap):
    """:func:`_sp2` over arrays of candidates: ``ok (M,)``, ``second (M,)`` (the second root is
    distinct) and the atan2 arguments ``(y2, x2, y1, x1)`` of both roots, each ``(2 M,)``."""
    w12, nn = k.w12, k.nn
    if w12 == 0.0:
        alpha, beta, e2 = Q1, P2, P2
    else:
        alpha, beta, e2 = (w12 * P2 - Q1) / k.D, (w12 * Q1 - P2) / k.D, P2 - w12 * Q1
    g2 = qperp2 - e2 * e2 if nn == 1.0 else (qperp2 - e2 * e2 / nn) / nn
    ok = g2 >= -1e-14 * scale
    dup = g2 <= (snap * snap) * np.minimum(scale, qperp2)
    gamma = np.sqrt(np.where(dup, 0.0, np.maximum(g2, 0.0)))
    G = np.array([gamma, -gamma])     # (2, M): the (M,) terms broadcast, ravel() is branch-major
    y2, x2, y1, x1 = _sp2_rows(G, alpha, beta, w12, P1, P2, Pn, Pm2, Q1, Q2, Qn, Qm1)
    y2, x2, y1, x1 = (np.broadcast_to(t, G.shape) if t.shape != G.shape else t for t in (y2, x2, y1, x1))
    if ok.shape != G.shape[1:]:
        ok, dup = np.broadcast_to(ok, G.shape[1:]), np.broadcast_to(dup, G.shape[1:])
    return np.concatenate([ok, ok & ~dup]).ravel(), (y2.ravel(), x2.ravel(), y1.ravel(), x1.ravel())


def _inside_arrays(L, y, x):
    """The inline limit test of :class:`ScalarSRS` over arrays (``L`` not None)."""
    cm, sm, c2, pos = L
    xr = x if cm == 1.0 and sm == 0.0 else x * cm + y * sm
    bd = (x * x + y * y) * c2
    return ((xr >= 0.0) & (xr * xr >= bd)) if pos else ((xr >= 0.0) | (xr * xr <= bd))


def _unit(y, x):
    """``(cos, sin)`` of ``atan2(y, x)`` without trigonometry ((1, 0) where both vanish)."""
    h = np.hypot(x, y)
    zero = h <= 0.0
    if np.count_nonzero(zero):   # a C call: ndarray.any() goes through Python
        h = np.where(zero, 1.0, h)
        return np.where(zero, 1.0, x / h), np.where(zero, 0.0, y / h)
    return x / h, y / h


def _any(x) -> bool:
    return np.count_nonzero(x) > 0 if isinstance(x, np.ndarray) else bool(x)


def _full(t, M: int) -> np.ndarray:
    return t if isinstance(t, np.ndarray) and t.shape == (M,) else np.full(M, float(t))


def _bcast(v, M: int):
    """A batch vector with its scalar components made ``(M,)`` arrays."""
    return tuple(t if isinstance(t, np.ndarray) else np.full(M, t) for t in v)


class GridSRS:
    """One pose over many free values (the free-joint grid) of an S-R-S solver: the elbow in
    floats (it does not depend on the free value), the shoulder and the wrist as numpy arrays
    over (free value, branch). The same formulas and tolerances as :class:`ScalarSRS`; None
    ("use the batched path") on any self-motion. ``tests/test_ik_latency.py`` checks it
    against the batched solver."""

    def __init__(self, scalar: ScalarSRS):
        self.s = scalar
        sh, wr = scalar.sh, scalar.wr
        self.sh_dots = tuple(_dotter(k) for k in (sh.w1, sh.w2, sh.n, sh.m1, sh.m2))
        self.wr_dots = tuple(_dotter(k) for k in (wr.w1, wr.w2, wr.n, wr.m1))
        self.ref_dots = (_dotter(scalar.vref_perp), _dotter(scalar.vref))
        self.sh_perp = (_perper(sh.w1), _perper(sh.w2))
        self.wr_perp = _perper(wr.w1)
        names = {scalar.a: ("ca", "sa"), scalar.b: ("cb", "sb"), scalar.e: ("ce", "se")}
        if scalar.f is not None:
            names[scalar.f] = ("cf", "sf")
        self.back = _back_chain(scalar.om, scalar.rest, names, "g")
        self.order = list(scalar.order)   # the columns of (a, b, e, w0, w1, w2), and their constants
        self.wide = np.array([scalar.wide[j] for j in self.order], dtype=float)
        self.any_wide = bool(self.wide.any())
        self.mid = np.array([scalar.mid[j] for j in self.order])
        self.lo, self.hi = np.array([scalar.lo[j] for j in self.order]), np.array([scalar.hi[j] for j in self.order])
        self._kernel = None

    def kernel(self):
        """The compiled form of this solve and of :class:`ScalarSRS`'s
        (:class:`cocoa_db.ik.srs_kernel.SRSKernel`), built at the first call (that imports numba:
        a single call's business, not ``import cocoa_db.ik``'s); None without numba."""
        if self._kernel is None:
            from cocoa_db.ik.srs_kernel import kernel_for

            self._kernel = kernel_for(self.s) or False
        return self._kernel or None

    def solve(self, r: list, vals: np.ndarray, cf: np.ndarray, sf: np.ndarray):
        """``(M, n)`` solutions of the pose with entries ``r`` over the free values ``vals (F,)``
        (``cf``, ``sf`` their cosines and sines), or None where the batched path must decide."""
        s = self.s
        f = s.f
        if s.check:
            keep = (vals >= s.lo[f] - s.tol) & (vals <= s.hi[f] + s.tol)
            if np.count_nonzero(keep) < len(keep):
                vals, cf, sf = vals[keep], cf[keep], sf[keep]
        pose = s._pose(r)
        if pose is None or len(vals) == 0:
            return np.zeros((0, s.n))
        W, dW, elbows, g, h = pose
        rot = s.rot_inv[f]
        qv = dW
        if s.lead_free and s.free_first:   # g, h and W - p_f back through the free joint at once: (3, F)
            N, pf, F = s.N, s.pts[f], len(cf)
            Y = rot(cf, sf, *(np.array([[g[i]], [h[i]], [W[i] - pf[i]]]) for i in range(3)))
            # a component the rotation leaves alone stays (3, 1): a float (one free value: all (1,) rows)
            g, h, y = (tuple(t[k] if t.shape[1] > 1 or F == 1 else float(t[k, 0]) for t in Y) for k in range(3))
            qv = (y[0] + pf[0] - N[0], y[1] + pf[1] - N[1], y[2] + pf[2] - N[2])
        else:
            if s.lead_free:
                g, h = rot(cf, sf, *g), rot(cf, sf, *h)
            if s.free_first:
                N, pf = s.N, s.pts[f]
                y = rot(cf, sf, W[0] - pf[0], W[1] - pf[1], W[2] - pf[2])
                qv = (y[0] + pf[0] - N[0], y[1] + pf[1] - N[1], y[2] + pf[2] - N[2])
        if not elbows:
            return np.zeros((0, s.n))
        part = self._shoulder(elbows, qv, cf, sf, g, h)
        if part is None:
            return None
        if not part:
            return np.zeros((0, s.n))
        return self._wrist(*part, vals)

    def _shoulder(self, elbows, qv, cf, sf, g, h):
        """Step 3 over (elbow angle, free value), elbow-major as the batched solver orders them:
        ``(idx, (th_a, th_b, th_e), gq, hq)`` of the surviving branches (``idx`` into the free
        values), () if none, None on a self-motion."""
        s = self.s
        F, E = len(cf), len(elbows)

        def per_elbow(vals):   # one value per elbow angle: a column, broadcast against the (F,) rows
            return vals[0] if E == 1 else np.array(vals)[:, None]
        X0, Xc, Xs, N = s.X0, s.Xc, s.Xs, s.N
        cse = [(math.cos(t), math.sin(t)) for t in elbows]
        xe = [[X0[i] + Xc[i] * c + Xs[i] * sn for c, sn in cse] for i in range(3)]
        ce, se, th_e = per_elbow([c for c, _ in cse]), per_elbow([sn for _, sn in cse]), per_elbow(elbows)
        f = s.f
        if not s.free_first:   # p = e_f(x_e) - N
            pf = s.pts[f]
            y = s.rot[f](cf, sf, *(per_elbow([x - pf[i] for x in xe[i]]) for i in range(3)))
            p = (y[0] + pf[0] - N[0], y[1] + pf[1] - N[1], y[2] + pf[2] - N[2])
        else:
            p = tuple(per_elbow([x - N[i] for x in xe[i]]) for i in range(3))
        q0, q1, q2 = qv
        p0, p1, p2 = p
        dw1, dw2, dn, dm1, dm2 = self.sh_dots
        P1, P2, Q1 = dw1(p), dw2(p), dw1(qv)
        qperp = self.sh_perp[0](qv, Q1)
        qq = q0 * q0 + q1 * q1 + q2 * q2
        if _any(qperp <= 1e-16 * qq) or _any(self.sh_perp[1](p, P2) <= 1e-16 * (p0 * p0 + p1 * p1 + p2 * p2)):
            return None
        ok, (y2, x2, y1, x1) = _sp2_arrays(s.sh, P1, P2, dn(p), dm2(p), Q1, dw2(qv), dn(qv), dm1(qv), qperp, qq, s.snap)
        a, b, e = s.a, s.b, s.e
        if s.L[a] is not None:
            ok &= _inside_arrays(s.L[a], y1, x1)
        if s.L[b] is not None:
            ok &= _inside_arrays(s.L[b], y2, x2)
        EF = ok.size // 2
        ci, br = np.nonzero(ok.reshape(2, EF).T)   # candidate-major (elbow, free value), as the batched solver
        if len(ci) == 0:
            return ()
        sel = br * EF + ci
        y1, x1, y2, x2 = y1[sel], x1[sel], y2[sel], x2[sel]
        M = len(sel)
        fi, ei = ci % F, ci // F

        def take(t):   # a scalar, a row (F,), a column (E, 1) or (E, F) -> per surviving candidate
            if not isinstance(t, np.ndarray):
                return t
            if t.ndim == 1:
                return t[fi]
            return t[ei, 0] if t.shape[1] == 1 else t.ravel()[ci]
        (ca, sa), (cb, sb) = _unit(y1, x1), _unit(y2, x2)
        # g and h as the two rows of (2, M) components: one set of array operations per joint for both
        GH = tuple(np.array([_full(take(u), M), _full(take(w), M)]) for u, w in zip(g, h))
        GH = self.back(ca, sa, cb, sb, take(ce), take(se), take(cf), take(sf), GH)
        th_e = take(th_e) if isinstance(th_e, np.ndarray) else np.full(M, th_e)
        return fi, (np.arctan2(y1, x1), np.arctan2(y2, x2), th_e), tuple(t[0] for t in GH), tuple(t[1] for t in GH)

    def _wrist(self, idx, abe, gq, hq, vals):
        """Step 4 over the shoulder survivors; ``(M, n)`` solutions or None on a self-motion."""
        s = self.s
        w0, w1, w2 = s.w
        P1, P2, Pn, Pm2 = s.wrP
        dw1, dw2, dn, dm1 = self.wr_dots
        Q1 = dw1(gq)
        qperp = self.wr_perp(gq, Q1)
        if _any(qperp <= 1e-16):
            return None
        ok, (y2, x2, y1, x1) = _sp2_arrays(s.wr, P1, P2, Pn, Pm2, Q1, dw2(gq), dn(gq), dm1(gq), qperp, 1.0, s.snap)
        if s.L[w0] is not None:
            ok &= _inside_arrays(s.L[w0], y1, x1)
        if s.L[w1] is not None:
            ok &= _inside_arrays(s.L[w1], y2, x2)
        M = len(idx)
        src, br = np.nonzero(ok.reshape(2, M).T)
        sel = br * M + src
        y1, x1, y2, x2 = y1[sel], x1[sel], y2[sel], x2[sel]
        c0, s0 = _unit(y1, x1)
        c1, s1 = _unit(y2, x2)
        r0, r1, r2 = s.rot_inv[w1](c1, s1, *s.rot_inv[w0](c0, s0, *(t[src] for t in hq)))
        r = (r0, r1, r2)
        y6, x6 = self.ref_dots[0](r), self.ref_dots[1](r)
        th = np.array([abe[0][src], abe[1][src], abe[2][src], np.arctan2(y1, x1), np.arctan2(y2, x2),
                       np.arctan2(y6, x6)])   # (6, M'): filtered once below
        if s.L[w2] is not None:
            keep = _inside_arrays(s.L[w2], y6, x6)
            src, th = src[keep], th[:, keep]
        th = th.T
        q = np.empty((len(src), s.n))
        if self.any_wide:
            th = th + TWO_PI * np.round((self.mid - th) / TWO_PI) * self.wide
        q[:, self.order] = np.minimum(np.maximum(th, self.lo), self.hi) if s.check else th
        q[:, s.f] = vals[idx[src]]
        return q

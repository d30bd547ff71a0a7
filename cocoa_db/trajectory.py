"""Time parameterisation of joint and base paths under velocity and acceleration limits.

A planner returns a polyline of waypoints. This module turns it into a trajectory in two steps:

1. :class:`BlendedPath`: the polyline with each corner replaced by a circular arc that stays
   within ``max_deviation`` of the corner (Kunz & Stilman, "Time-optimal trajectory generation
   for path following with bounded acceleration and velocity", RSS 2012). The result is C^1 and
   parameterised by its arc length ``u``; ``q(u)``, ``q'(u)``, ``q''(u)`` are exact. A corner
   that cannot be blended (a reversal, or ``max_deviation = 0``) stays a *kink*, where the
   motion comes to rest.
2. :func:`time_parameterize`: the fastest ``u(t)`` from rest to rest along the path such that
   every limit holds at every grid point (a TOPP-style forward-backward integration of
   ``x = u_dot^2`` with piecewise-constant ``u_ddot``). For one straight segment this is the
   trapezoidal (or triangular) velocity profile. Joint paths use per-joint limits; base paths
   (:func:`time_parameterize_base`) limit the linear speed and acceleration (the norm in the
   plane) and the yaw rate and acceleration separately.

Limits are enforced at every grid point (spacing ``grid`` in path length, plus every
segment boundary from both sides); between grid points a safety factor (default 0.98) on
every limit covers the small variation, so a dense re-check stays within the nominal limits.

>>> path = BlendedPath(waypoints, max_deviation=0.05)           # (M, n)
>>> traj = time_parameterize(path, velocity_limits=[2.0] * 7, acceleration_limits=[3.0] * 7)
>>> pts = traj.sample(np.arange(0, traj.duration, 0.001))         # 1 kHz for the controllers

Shapes and units follow docs/ARCHITECTURE.md, "Notation"; a base path's coordinates are the
floor pose ``[x, y, yaw]`` of :class:`~cocoa_db.spatial.BasePose` (m, m, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_array, check_positive

__all__ = [
    "BaseLimits",
    "BlendedPath",
    "Trajectory",
    "TrajectoryPoints",
    "time_parameterize",
    "time_parameterize_base",
    "DEFAULT_ARM_ACCELERATION",
]

#: default joint acceleration limit of the arms, rad/s^2: the thesis' peak tool acceleration
#: of 4 m/s^2 (Table 1) at the arm's 1.2 m reach from the shoulder, rounded down
DEFAULT_ARM_ACCELERATION = 3.0
# the acceleration part of the maximum velocity curve is derated so the solution can follow it
# smoothly instead of chattering along it
_ACC_MVC_DERATE = 0.9


@dataclass(frozen=True)
class BaseLimits:
    """Limits of a base trajectory (motorised-wheelchair indoor speeds). The drive's
    :class:`cocoa_db.control.base_drive.BaseMotionLimits`, which executes them, extends it."""

    #: peak linear speed (norm of the planar velocity), m/s (> 0; default 0.5)
    max_speed: float = 0.5
    #: peak linear acceleration (norm of the planar acceleration), m/s^2 (> 0; default 0.5)
    max_accel: float = 0.5
    #: peak yaw rate, rad/s (> 0; default 0.6)
    max_yaw_rate: float = 0.6
    #: peak yaw acceleration, rad/s^2 (> 0; default 0.8)
    max_yaw_accel: float = 0.8

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "max_yaw_rate", "max_yaw_accel"):
            check_positive(f"{type(self).__name__}.{name}", getattr(self, name))


# ------------------------------------------------------------------------------------------------
# the geometric path
# ------------------------------------------------------------------------------------------------
@dataclass
class _Segment:
    u0: float          # path length at the start
    length: float
    kind: str          # "line" | "arc"
    # line: p0 + d * s ; arc: c + r (x cos(s/r) + y sin(s/r))
    p0: np.ndarray = None
    d: np.ndarray = None
    c: np.ndarray = None
    r: float = 0.0
    x: np.ndarray = None
    y: np.ndarray = None


class BlendedPath:
    """A polyline through ``waypoints (M, n)`` with circular corner blends, by arc length.

    ``max_deviation`` is the largest distance (in the scaled space) between a corner and its
    blend; 0 keeps the polyline. ``scale (n,)`` weighs the coordinates before measuring lengths
    and blending (e.g. ``[1, 1, 0.35]`` for a base ``[x, y, yaw]``, 0.35 m per rad); ``u`` is the
    arc length in that scaled space. Consecutive duplicate waypoints are dropped.

    Attributes: ``length`` (the total ``u``), ``waypoints (M', n)`` (kept, unscaled),
    ``kinks`` (u of the corners that were not blended: the motion stops there),
    ``boundaries`` (u of every segment boundary).
    """

    def __init__(self, waypoints, max_deviation: float = 0.0, scale=None):
        W = check_array("waypoints", waypoints, (None, None))
        if len(W) < 1:
            raise InvalidInput(f"waypoints must hold at least one point, got shape {W.shape}")
        n = W.shape[1]
        self.n = n
        self.scale = np.ones(n) if scale is None else check_array("scale", scale, (n,))
        if np.any(self.scale <= 0):
            raise InvalidInput(f"scale must be > 0 per coordinate, got {self.scale.tolist()}")
        self.max_deviation = check_positive("max_deviation", max_deviation, strict=False)
        P = W * self.scale
        keep = np.ones(len(P), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-12
        P = P[keep]
        self.waypoints = P / self.scale
        self.segments: list[_Segment] = []
        self.kinks: list[float] = []
        self._build(P)
        self.length = self.segments[-1].u0 + self.segments[-1].length if self.segments else 0.0
        self.boundaries = np.array([s.u0 for s in self.segments] + [self.length])
        self._starts = np.array([s.u0 for s in self.segments])
        self._arrays = None

    def _build(self, P: np.ndarray) -> None:
        M = len(P)
        if M == 1:
            self._point = P[0]
            return
        d = np.diff(P, axis=0)
        L = np.linalg.norm(d, axis=1)
        yhat = d / L[:, None]
        # per interior corner i (1..M-2): trim length l_i and the arc
        trim = np.zeros(M)
        arcs = {}
        for i in range(1, M - 1):
            cosang = float(np.clip(yhat[i - 1] @ yhat[i], -1.0, 1.0))
            alpha = math.acos(cosang)  # turning angle
            if alpha < 1e-9:
                continue  # straight through
            if alpha > math.pi - 1e-6 or self.max_deviation <= 0:
                arcs[i] = None  # kink
                continue
            l = min(L[i - 1] / 2, L[i] / 2, self.max_deviation * math.sin(alpha / 2) / (1 - math.cos(alpha / 2)))
            if l < 1e-9:
                arcs[i] = None
                continue
            r = l / math.tan(alpha / 2)
            bis = yhat[i] - yhat[i - 1]
            bis /= np.linalg.norm(bis)
            c = P[i] + bis * r / math.cos(alpha / 2)
            start = P[i] - l * yhat[i - 1]
            x = (start - c) / np.linalg.norm(start - c)
            arcs[i] = (c, r, x, yhat[i - 1].copy(), alpha * r)
            trim[i] = l
        u = 0.0
        for i in range(M - 1):
            a = P[i] + trim[i] * yhat[i]
            b = P[i + 1] - trim[i + 1] * yhat[i]
            seg_len = float(np.linalg.norm(b - a))
            if seg_len > 1e-12:
                self.segments.append(_Segment(u, seg_len, "line", p0=a, d=yhat[i].copy()))
                u += seg_len
            if i + 1 < M - 1 and i + 1 in arcs:
                arc = arcs[i + 1]
                if arc is None:
                    self.kinks.append(u)
                else:
                    c, r, x, y, alen = arc
                    self.segments.append(_Segment(u, alen, "arc", c=c, r=r, x=x, y=y))
                    u += alen

    # ----- evaluation -------------------------------------------------------------------------
    def _locate(self, u: np.ndarray, side: int) -> np.ndarray:
        if side < 0:
            idx = np.searchsorted(self._starts, u, side="left") - 1
        else:
            idx = np.searchsorted(self._starts, u, side="right") - 1
        return np.clip(idx, 0, len(self.segments) - 1)

    def derivatives(self, u, side: int = 1):
        """``(q, q', q'')`` at path lengths ``u (K,)``: three ``(K, n)`` arrays (unscaled
        coordinates, derivatives per unit of ``u``). At a segment boundary ``side=-1`` takes the
        segment before it, ``side=+1`` the one after."""
        u = np.atleast_1d(np.asarray(u, dtype=float))
        if not self.segments:
            q = np.broadcast_to(self._point / self.scale, (len(u), self.n)).copy()
            return q, np.zeros_like(q), np.zeros_like(q)
        u = np.clip(u, 0.0, self.length)
        idx = self._locate(u, side)
        arc, u0, r, P0, X, Y = (a[idx] for a in self._segment_arrays())
        s = u - u0
        # every sample in one pass (a loop over segments cost ~10 us each): lines p0 + s d
        # (d stored in X), arcs c + r (x cos a + y sin a), a = s / r
        a = s / r
        ca, sa = np.cos(a)[:, None], np.sin(a)[:, None]
        radial = X * ca + Y * sa
        line = ~arc[:, None]
        q = np.where(line, P0 + s[:, None] * X, P0 + r[:, None] * radial)
        d1 = np.where(line, X, -X * sa + Y * ca)
        d2 = np.where(line, 0.0, -radial / r[:, None])
        return q / self.scale, d1 / self.scale, d2 / self.scale

    def _segment_arrays(self) -> tuple:
        """The segments as arrays ``(S,)``/``(S, n)``: is-arc, start length, radius (1 for lines),
        origin (a line's start, an arc's centre), X (a line's direction, an arc's x), Y (0, y)."""
        if self._arrays is None:
            segs = self.segments
            arc = np.array([g.kind == "arc" for g in segs])
            zero = np.zeros(self.n)
            self._arrays = (arc, np.array([g.u0 for g in segs]), np.array([g.r if g.kind == "arc" else 1.0 for g in segs]),
                            np.array([g.c if g.kind == "arc" else g.p0 for g in segs]),
                            np.array([g.x if g.kind == "arc" else g.d for g in segs]),
                            np.array([g.y if g.kind == "arc" else zero for g in segs]))
        return self._arrays

    def positions(self, u) -> np.ndarray:
        """``q(u)`` ``(K, n)``."""
        return self.derivatives(u)[0]

    def grid(self, step: float) -> np.ndarray:
        """Path lengths ``(K,)`` every ``step`` (at most), with every segment boundary and kink."""
        if self.length <= 0:
            return np.array([0.0])
        pts = [self.boundaries, np.asarray(self.kinks, dtype=float)]
        for a, b in zip(self.boundaries[:-1], self.boundaries[1:]):
            m = max(1, int(math.ceil((b - a) / step)))
            pts.append(np.linspace(a, b, m + 1))
        g = np.unique(np.concatenate(pts))
        return g[np.concatenate([[True], np.diff(g) > 1e-12])]

    def dense_points(self, step: float) -> np.ndarray:
        """``q`` every ``step`` of path length (and at every boundary): ``(K, n)``, for collision checks."""
        return self.positions(self.grid(step))


# ------------------------------------------------------------------------------------------------
# trajectories
# ------------------------------------------------------------------------------------------------
@dataclass
class TrajectoryPoints:
    """Samples of a trajectory: ``t (T,)`` s, ``q``, ``qd``, ``qdd`` ``(T, n)`` and the path
    length ``u (T,)`` reached."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    u: np.ndarray


@dataclass
class Trajectory:
    """A time-parameterised path, rest to rest.

    ``t (K,)`` s at the grid points, ``q``, ``qd``, ``qdd`` ``(K, n)`` there (unscaled
    coordinates: rad or m, and per second), ``u``/``ud``/``udd (K,)`` the path length and its
    first two time derivatives. :meth:`sample` evaluates it anywhere (exactly: ``u_ddot`` is
    constant between grid points). ``names`` names the coordinates (joint names, or ``x y yaw``).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    u: np.ndarray
    ud: np.ndarray
    udd: np.ndarray
    path: BlendedPath = field(repr=False)
    names: tuple = ()

    @property
    def duration(self) -> float:
        """Total time, s."""
        return float(self.t[-1])

    @property
    def n(self) -> int:
        return self.q.shape[1]

    def sample(self, ts) -> TrajectoryPoints:
        """The trajectory at times ``ts (T,)`` s (clamped to ``[0, duration]``)."""
        ts = np.clip(np.atleast_1d(np.asarray(ts, dtype=float)), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.t, ts, side="right") - 1, 0, max(len(self.t) - 2, 0))
        if len(self.t) == 1:
            q = np.repeat(self.q, len(ts), axis=0)
            z = np.zeros_like(q)
            return TrajectoryPoints(ts, q, z, z.copy(), np.zeros(len(ts)))
        tau = ts - self.t[k]
        udd = self.udd[k]
        ud = self.ud[k] + udd * tau
        u = np.minimum(self.u[k] + self.ud[k] * tau + 0.5 * udd * tau**2, self.u[k + 1])
        q, d1, d2 = self.path.derivatives(u, side=1)
        qd = d1 * ud[:, None]
        qdd = d1 * udd[:, None] + d2 * (ud**2)[:, None]
        return TrajectoryPoints(ts, q, qd, qdd, u)

    def at_rate(self, rate: float = 1000.0) -> TrajectoryPoints:
        """Samples every ``1 / rate`` s from 0 to the end (inclusive), e.g. 1 kHz for the drives."""
        rate = check_positive("rate", rate)
        n = int(math.floor(self.duration * rate + 1e-9)) + 1
        ts = np.arange(n) / rate
        if ts[-1] < self.duration - 1e-12:
            ts = np.append(ts, self.duration)
        return self.sample(ts)


def _rows_generic(d1: np.ndarray, d2: np.ndarray, vmax: np.ndarray, amax: np.ndarray):
    """Per-coordinate constraints: velocity rows ``(c, v)`` and acceleration rows ``(a, b, alpha)``."""
    K, n = d1.shape
    return d1, np.broadcast_to(vmax, (K, n)), d1, d2, np.broadcast_to(amax, (K, n))


def _rows_base(d1: np.ndarray, d2: np.ndarray, lim: BaseLimits):
    """Base constraints (coordinates x, y, yaw): linear speed and yaw rate; tangential and
    normal linear acceleration (each within max_accel / sqrt 2, so the norm is within
    max_accel) and yaw acceleration."""
    K = len(d1)
    p1, p2 = d1[:, :2], d2[:, :2]
    sp = np.linalg.norm(p1, axis=1)
    moving = sp > 1e-9
    t = np.zeros_like(p1)
    t[moving] = p1[moving] / sp[moving, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    tan_b = np.where(moving, np.einsum("ij,ij->i", t, p2), 0.0)
    nor_b = np.where(moving, np.abs(np.einsum("ij,ij->i", nrm, p2)), np.linalg.norm(p2, axis=1))
    a_lin = lim.max_accel / math.sqrt(2.0)
    c = np.stack([sp, d1[:, 2]], axis=1)
    v = np.broadcast_to([lim.max_speed, lim.max_yaw_rate], (K, 2))
    a = np.stack([sp, np.zeros(K), d1[:, 2]], axis=1)
    b = np.stack([tan_b, nor_b, d2[:, 2]], axis=1)
    al = np.broadcast_to([a_lin, a_lin, lim.max_yaw_accel], (K, 3))
    return c, v, a, b, al


def _bounds(rows):
    """Per grid point and row: ``u_ddot`` in ``[lo0 + sl x, hi0 + sl x]`` (rows with ``a != 0``)
    and the bound on ``x`` alone from the velocity rows and the rows with ``a == 0``."""
    c, v, A, B, AL = rows
    with np.errstate(divide="ignore", invalid="ignore"):
        xv = np.where(np.abs(c) > 1e-12, (v / np.abs(c)) ** 2, np.inf).min(axis=1)
        zero_a = np.abs(A) <= 1e-12
        xa0 = np.where(zero_a & (np.abs(B) > 1e-12), AL / np.abs(B), np.inf).min(axis=1)
        Asafe = np.where(zero_a, 1.0, A)
        hi0 = np.where(zero_a, np.inf, np.abs(AL / Asafe))
        lo0 = -hi0
        sl = np.where(zero_a, 0.0, -B / Asafe)
    return np.minimum(xv, xa0), lo0, hi0, sl


def _max_velocity_curve(xb, lo0, hi0, sl) -> np.ndarray:
    """Largest ``x`` per grid point with ``max_j lo_j(x) <= min_i hi_i(x)`` (pairwise) and ``x <= xb``."""
    K = len(xb)
    den = sl[:, :, None] - sl[:, None, :]             # slope of hi_i minus slope of lo_j
    num = lo0[:, None, :] - hi0[:, :, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.where((den < -1e-15) & np.isfinite(num), num / den, np.inf)
    xacc = cand.reshape(K, -1).min(axis=1) if cand.size else np.full(K, np.inf)
    return np.maximum(np.minimum(xb, _ACC_MVC_DERATE * xacc), 0.0)


# A rest-to-rest motion needs interior grid points: with only its two ends (both at rest) one
# interval of constant path acceleration cannot move at all. Short paths get a finer grid.
MIN_GRID_INTERVALS = 8


def _integrate(path: BlendedPath, rows_fn, grid_step: float, names=()) -> Trajectory:
    u = path.grid(min(grid_step, path.length / MIN_GRID_INTERVALS) if path.length > 0 else grid_step)
    K = len(u)
    if path.length <= 0 or K < 2:
        q = path.positions(np.array([0.0]))
        z = np.zeros_like(q)
        return Trajectory(np.zeros(1), q, z, z.copy(), np.zeros(1), np.zeros(1), np.zeros(1), path, tuple(names))
    # the constraints from both sides of each grid point (they differ only at segment boundaries)
    _, d1L, d2L = path.derivatives(u, side=-1)
    q, d1R, d2R = path.derivatives(u, side=1)
    rows = [np.concatenate([a, b], axis=1) for a, b in zip(rows_fn(d1L, d2L), rows_fn(d1R, d2R))]
    xb, lo0, hi0, sl = _bounds(rows)
    mvc = _max_velocity_curve(xb, lo0, hi0, sl)
    if len(path.kinks):
        mvc[np.isin(np.round(u, 12), np.round(np.asarray(path.kinks, dtype=float), 12))] = 0.0
    mvc[0] = mvc[-1] = 0.0

    # Interval k has constant u_ddot = (x_{k+1} - x_k) / (2 du_k), and it must satisfy the rows
    # of both of its ends. Each row gives an affine bound, so one step of each pass is a min of
    # affine functions of the neighbouring x:
    #   backward: x_k <= P x_{k+1} + Q      forward: x_{k+1} <= F x_k + G
    two_d = 2.0 * np.diff(u)[:, None]                 # (K-1, 1)
    fin = np.isfinite(lo0)
    slk, lok, hik = sl[:-1], lo0[:-1], hi0[:-1]       # rows at the interval's start
    sln, lon, hin = sl[1:], lo0[1:], hi0[1:]          # rows at its end
    fk, fn = fin[:-1], fin[1:]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # start rows: u_ddot >= lo(x_k) -> x_{k+1} >= x_k (1 + 2d sl) + 2d lo0
        ek = 1.0 + two_d * slk
        okb = fk & (ek > 1e-12)
        P1 = np.where(okb, 1.0 / ek, np.inf)
        Q1 = np.where(okb, -two_d * lok / ek, np.inf)
        # end rows: u_ddot >= lo(x_{k+1}) -> x_{k+1} >= (x_k + 2d lo0) / (1 - 2d sl)
        en = 1.0 - two_d * sln
        okn = fn & (en > 1e-12)
        P2 = np.where(okn, en, np.inf)
        Q2 = np.where(okn, -two_d * lon, np.inf)
        # forward: u_ddot <= hi(x_k) and u_ddot <= hi(x_{k+1})
        F1 = np.where(fk, ek, np.inf)
        G1 = np.where(fk, two_d * hik, np.inf)
        F2 = np.where(okn, 1.0 / en, np.inf)
        G2 = np.where(okn, two_d * hin / en, np.inf)
    P = np.concatenate([P1, P2], axis=1)
    Q = np.concatenate([Q1, Q2], axis=1)
    F = np.concatenate([F1, F2], axis=1)
    G = np.concatenate([G1, G2], axis=1)
    # drop rows that never bind (inf) to keep the Python loops short
    Pl = [list(zip(pk[np.isfinite(pk)], qk[np.isfinite(pk)])) for pk, qk in zip(P, Q)]
    Fl = [list(zip(fk_[np.isfinite(fk_)], gk[np.isfinite(fk_)])) for fk_, gk in zip(F, G)]
    beta = mvc.tolist()
    for k in range(K - 2, -1, -1):
        b = beta[k + 1]
        best = beta[k]
        for pj, qj in Pl[k]:
            v_ = pj * b + qj
            if v_ < best:
                best = v_
        beta[k] = best if best > 0.0 else 0.0
    x = [0.0] * K
    for k in range(K - 1):
        xk = x[k]
        best = beta[k + 1]
        for fj, gj in Fl[k]:
            v_ = fj * xk + gj
            if v_ < best:
                best = v_
        x[k + 1] = best if best > 0.0 else 0.0
    x = np.asarray(x)
    udd = np.zeros(K)
    udd[:-1] = np.diff(x) / two_d[:, 0]
    ud = np.sqrt(x)
    s = ud[:-1] + ud[1:]
    if np.any(s <= 1e-12):
        raise InvalidInput("the path cannot be time-parameterised: the limits allow no motion along part of it "
                           "(check that every velocity and acceleration limit is > 0)")
    t = np.concatenate([[0.0], np.cumsum(two_d[:, 0] / s)])
    traj = Trajectory(t, q, d1R * ud[:, None], d1R * udd[:, None] + d2R * x[:, None], u, ud, udd, path, tuple(names))
    return _slow_down_to_limits(traj, rows_fn)


def _slow_down_to_limits(traj: Trajectory, rows_fn) -> Trajectory:
    """Check the rows at the quarter points of every interval and, if a limit is exceeded
    there, stretch time uniformly (velocities scale by 1/lambda, accelerations by 1/lambda^2)."""
    if len(traj.t) < 2:
        return traj
    ts = (traj.t[:-1, None] + np.diff(traj.t)[:, None] * np.array([0.25, 0.5, 0.75])).ravel()
    pts = traj.sample(ts)
    ud = np.interp(ts, traj.t, traj.ud)  # only used for the sign-free magnitude below
    k = np.clip(np.searchsorted(traj.t, ts, side="right") - 1, 0, len(traj.t) - 2)
    udd = traj.udd[k]
    ud = traj.ud[k] + udd * (ts - traj.t[k])
    _, d1, d2 = traj.path.derivatives(pts.u, side=1)
    c, v, A, B, AL = rows_fn(d1, d2)
    with np.errstate(divide="ignore", invalid="ignore"):
        rv = np.where(v > 0, np.abs(c) * ud[:, None] / v, 0.0)
        ra = np.where(AL > 0, np.abs(A * udd[:, None] + B * (ud**2)[:, None]) / AL, 0.0)
    lam = max(1.0, float(np.nanmax(rv)) if rv.size else 1.0, math.sqrt(float(np.nanmax(ra))) if ra.size else 1.0)
    if lam <= 1.0 + 1e-12:
        return traj
    return Trajectory(traj.t * lam, traj.q, traj.qd / lam, traj.qdd / lam**2, traj.u, traj.ud / lam,
                      traj.udd / lam**2, traj.path, traj.names)


def time_parameterize(path: BlendedPath, velocity_limits, acceleration_limits, *, grid: float = 0.01,
                      safety: float = 0.98, names=()) -> Trajectory:
    """Fastest rest-to-rest trajectory along ``path`` with ``|qd_i| <= velocity_limits[i]`` and
    ``|qdd_i| <= acceleration_limits[i]`` (``(n,)`` each, > 0; rad/s and rad/s^2 or m/s, m/s^2).

    ``grid`` is the grid spacing in path length (the path's scaled units); ``safety`` (in
    (0, 1]) scales every limit down to cover the variation between grid points.
    """
    n = path.n
    vmax = check_array("velocity_limits", velocity_limits, (n,))
    amax = check_array("acceleration_limits", acceleration_limits, (n,))
    if np.any(vmax <= 0) or np.any(amax <= 0):
        raise InvalidInput(f"velocity_limits and acceleration_limits must be > 0, got {vmax.tolist()} and {amax.tolist()}")
    grid = check_positive("grid", grid)
    safety = float(safety)
    if not 0 < safety <= 1:
        raise InvalidInput(f"safety must lie in (0, 1], got {safety}")
    return _integrate(path, lambda d1, d2: _rows_generic(d1, d2, vmax * safety, amax * safety), grid, names)


def time_parameterize_base(path: BlendedPath, limits: BaseLimits = BaseLimits(), *, grid: float = 0.01,
                           safety: float = 0.98) -> Trajectory:
    """Fastest rest-to-rest trajectory of a base path ``[x, y, yaw]`` (``path.n == 3``) within
    :class:`BaseLimits`: planar speed and acceleration norms, yaw rate and yaw acceleration."""
    if path.n != 3:
        raise InvalidInput(f"path must have 3 coordinates [x, y, yaw] for a base trajectory, got {path.n}")
    if not isinstance(limits, BaseLimits):
        raise InvalidInput(f"limits must be a BaseLimits, got {type(limits).__name__}")
    grid = check_positive("grid", grid)
    safety = float(safety)
    if not 0 < safety <= 1:
        raise InvalidInput(f"safety must lie in (0, 1], got {safety}")
    lim = BaseLimits(limits.max_speed * safety, limits.max_accel * safety, limits.max_yaw_rate * safety,
                     limits.max_yaw_accel * safety)
    return _integrate(path, lambda d1, d2: _rows_base(d1, d2, lim), grid, ("x", "y", "yaw"))

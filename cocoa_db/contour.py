"""Planar parametric contours and the feedback-stabilised closest-point tracker (Section 3.5).

A contour is a C^2 curve ``f(s)`` in the plane, ``s`` a scalar parameter (not necessarily arc
length). Each contour gives ``f``, ``f'`` and ``f''`` for batches of parameters; closed
contours are periodic in ``s`` with :attr:`Contour.period`.

Built-in contours: :class:`Ellipse`, :class:`FigureEight` (a lemniscate of Gerono) and
:class:`SplineContour` (an arc-length cubic spline through points, e.g. read from a CSV file
with :func:`load_contour_csv`).

The closest point ``s*`` of the base position ``r`` satisfies ``g(s, r) = f'(s) . (r - f(s)) =
0``. Following the online velocity-field generation the thesis cites ([29]), ``s*`` is not
searched for at every step but tracked: differentiating ``g`` along the motion and adding
feedback on ``g`` gives

    s_dot = (f'(s) . r_dot + K g(s, r)) / D,    D = |f'(s)|^2 - f''(s) . (r - f(s)),

so that ``g_dot = -K g``: ``s`` follows the closest point and any initial error on it decays at
rate ``K`` (1/s). ``D > 0`` as long as the base stays on the inner side of the local centre of
curvature; :class:`ClosestPointTracker` raises :class:`~cocoa_db.errors.PlanningFailed`
(reason ``"tracker_lost"``) otherwise, since the closest point is then no longer unique.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.validate import check_array, check_int, check_positive

__all__ = [
    "Contour",
    "Ellipse",
    "FigureEight",
    "SplineContour",
    "load_contour_csv",
    "make_contour",
    "ClosestPointTracker",
    "TrackerConfig",
]


class Contour:
    """Base class: subclasses define :meth:`derivatives` for parameters in
    ``[s_min, s_max]`` and set ``closed``."""

    #: True when ``f`` is periodic with period ``s_max - s_min``
    closed: bool = True
    #: parameter range start
    s_min: float = 0.0
    #: parameter range end
    s_max: float = 2 * math.pi

    @property
    def period(self) -> float:
        """Parameter period ``s_max - s_min`` (the whole parameter range for open contours)."""
        return self.s_max - self.s_min

    def _eval(self, s: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def wrap(self, s) -> np.ndarray:
        """Map parameters into ``[s_min, s_max)`` (closed) or check them (open)."""
        s = np.asarray(s, dtype=float)
        if self.closed:
            return self.s_min + np.mod(s - self.s_min, self.period)
        return s

    def derivatives(self, s):
        """``(f, f', f'')`` at parameters ``s`` ``(...)``: three ``(..., 2)`` arrays (m, m, m)."""
        return self._eval(self.wrap(s))

    def point(self, s) -> np.ndarray:
        """``f(s)`` ``(..., 2)`` in m."""
        return self.derivatives(s)[0]

    def unit_tangent(self, s) -> np.ndarray:
        """``f'(s) / |f'(s)|`` ``(..., 2)``."""
        d1 = self.derivatives(s)[1]
        return d1 / np.linalg.norm(d1, axis=-1, keepdims=True)

    def unit_normal(self, s) -> np.ndarray:
        """Left normal (tangent rotated by +90 degrees) ``(..., 2)``."""
        t = self.unit_tangent(s)
        return np.stack([-t[..., 1], t[..., 0]], axis=-1)

    def tangent_angle(self, s) -> np.ndarray:
        """Heading of the tangent, rad, in ``(-pi, pi]``; shape ``(...)``."""
        d1 = self.derivatives(s)[1]
        return np.arctan2(d1[..., 1], d1[..., 0])

    def curvature(self, s) -> np.ndarray:
        """Signed curvature ``(f' x f'') / |f'|^3`` in 1/m; shape ``(...)``."""
        _, d1, d2 = self.derivatives(s)
        cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        return cross / np.linalg.norm(d1, axis=-1) ** 3

    def sample(self, n: int = 1000) -> np.ndarray:
        """``n`` points ``(n, 2)`` evenly spaced in the parameter."""
        n = check_int("n", n, low=2)
        s = np.linspace(self.s_min, self.s_max, n, endpoint=not self.closed)
        return self.point(s)

    def length(self, n: int = 4000) -> float:
        """Arc length in m (composite Simpson rule over ``n`` intervals of the parameter)."""
        n += n % 2
        s = np.linspace(self.s_min, self.s_max, n + 1)
        speed = np.linalg.norm(self._eval(self.wrap(s) if self.closed else s)[1], axis=-1)
        if self.closed:
            speed[-1] = speed[0]
        h = (self.s_max - self.s_min) / n
        return float(h / 3 * (speed[0] + speed[-1] + 4 * speed[1:-1:2].sum() + 2 * speed[2:-1:2].sum()))

    def closest(self, r, s_guess=None, n_coarse: int = 400, iters: int = 30) -> np.ndarray:
        """Closest-point parameters ``(...)`` for points ``r`` ``(..., 2)``.

        Global: a coarse search over ``n_coarse`` samples, or a local one around ``s_guess``
        (within a quarter of the period) when given; then Newton iterations on
        ``g(s) = f'(s) . (r - f(s))``.
        """
        r = check_array("r", r, (Ellipsis, 2))
        flat = r.reshape(-1, 2)
        if s_guess is None:
            grid = np.linspace(self.s_min, self.s_max, n_coarse, endpoint=not self.closed)
        else:
            g0 = np.broadcast_to(np.asarray(s_guess, dtype=float), r.shape[:-1]).reshape(-1)
            offs = np.linspace(-0.25, 0.25, 101) * self.period
        out = np.empty(flat.shape[0])
        for j, p in enumerate(flat):
            cand = grid if s_guess is None else g0[j] + offs
            if not self.closed:
                cand = np.clip(cand, self.s_min, self.s_max)
            pts = self.point(cand)
            s = float(cand[np.argmin(np.sum((pts - p) ** 2, axis=-1))])
            for _ in range(iters):
                f, d1, d2 = self.derivatives(s)
                e = p - f
                g = d1 @ e
                D = d1 @ d1 - d2 @ e
                if D <= 0:
                    break
                step = g / D
                s += step
                if not self.closed:
                    s = min(max(s, self.s_min), self.s_max)
                if abs(step) < 1e-14 * max(1.0, self.period):
                    break
            out[j] = s
        return out.reshape(r.shape[:-1])


def _check_center(center) -> tuple:
    c = check_array("center", center, (2,))
    return (float(c[0]), float(c[1]))


@dataclass(frozen=True)
class Ellipse(Contour):
    """``f(s) = c + [a cos s, b sin s]``, ``s`` in ``[0, 2 pi)``, counter-clockwise."""

    #: semi-axis along x, m (> 0)
    a: float = 2.0
    #: semi-axis along y, m (> 0)
    b: float = 1.2
    #: centre (x, y), m
    center: tuple = (0.0, 0.0)

    def __post_init__(self):
        check_positive("a", self.a)
        check_positive("b", self.b)
        object.__setattr__(self, "center", _check_center(self.center))

    def _eval(self, s):
        c, sn = np.cos(s), np.sin(s)
        cx, cy = self.center
        f = np.stack([cx + self.a * c, cy + self.b * sn], axis=-1)
        d1 = np.stack([-self.a * sn, self.b * c], axis=-1)
        d2 = np.stack([-self.a * c, -self.b * sn], axis=-1)
        return f, d1, d2


@dataclass(frozen=True)
class FigureEight(Contour):
    """Lemniscate of Gerono ``f(s) = c + [a sin s, w sin 2s]``, ``s`` in ``[0, 2 pi)``.

    Crosses itself at the centre; ``|f'|`` never vanishes, so the tangent is defined
    everywhere. The tracker follows the branch it is on through the crossing.
    """

    #: half length along x, m (> 0)
    a: float = 2.0
    #: half width along y, m (> 0)
    w: float = 1.0
    #: centre (x, y), m
    center: tuple = (0.0, 0.0)

    def __post_init__(self):
        check_positive("a", self.a)
        check_positive("w", self.w)
        object.__setattr__(self, "center", _check_center(self.center))

    def _eval(self, s):
        cx, cy = self.center
        f = np.stack([cx + self.a * np.sin(s), cy + self.w * np.sin(2 * s)], axis=-1)
        d1 = np.stack([self.a * np.cos(s), 2 * self.w * np.cos(2 * s)], axis=-1)
        d2 = np.stack([-self.a * np.sin(s), -4 * self.w * np.sin(2 * s)], axis=-1)
        return f, d1, d2


@dataclass(frozen=True, eq=False)
class SplineContour(Contour):
    """Cubic spline through points, parameterised by arc length (m).

    ``points`` ``(M, 2)``: consecutive duplicates are dropped. ``closed=None`` decides from the
    data: closed when the last point repeats the first (within 1e-6 m). A closed spline is
    periodic (C^2 at the seam). The parameter is first the chord length, then re-fitted once
    to the spline's own arc length, so ``|f'(s)| = 1`` to well under 1e-3 for smooth data.
    """

    #: the points, ``(M, 2)`` as a tuple of (x, y) pairs, m
    points: tuple = ()
    #: closed loop (periodic) or open path; None: closed iff the last point repeats the first
    closed: bool | None = None
    _spline: object = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self):
        P = check_array("points", self.points, (None, 2))
        keep = np.ones(len(P), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-9
        P = P[keep]
        closed = self.closed
        if closed is None:
            closed = len(P) > 2 and float(np.linalg.norm(P[-1] - P[0])) <= 1e-6
        if closed and np.linalg.norm(P[-1] - P[0]) > 1e-6:
            P = np.vstack([P, P[:1]])  # close the loop
        elif closed:
            P[-1] = P[0]
        need = 5 if closed else 4
        if len(P) < need:
            raise InvalidInput(
                f"points must hold at least {need - (1 if closed else 0)} distinct points for a "
                f"{'closed' if closed else 'open'} cubic spline contour, got {len(P) - (1 if closed else 0)}"
            )
        from scipy.interpolate import CubicSpline

        bc = "periodic" if closed else "not-a-knot"
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        spl = CubicSpline(u, P, bc_type=bc)
        # re-parameterise by the spline's arc length (Gauss-Legendre per segment)
        xg, wg = np.polynomial.legendre.leggauss(8)
        a, b = u[:-1, None], u[1:, None]
        ss = (a + b) / 2 + (b - a) / 2 * xg
        seg = ((b - a) / 2 * wg * np.linalg.norm(spl(ss, 1), axis=-1)).sum(axis=1)
        u2 = np.concatenate([[0.0], np.cumsum(seg)])
        spl = CubicSpline(u2, P, bc_type=bc)
        object.__setattr__(self, "points", tuple(map(tuple, P.tolist())))
        object.__setattr__(self, "closed", bool(closed))
        object.__setattr__(self, "_spline", spl)
        object.__setattr__(self, "s_min", 0.0)
        object.__setattr__(self, "s_max", float(u2[-1]))

    def wrap(self, s):
        s = np.asarray(s, dtype=float)
        if self.closed:
            return self.s_min + np.mod(s - self.s_min, self.period)
        return np.clip(s, self.s_min, self.s_max)

    def _eval(self, s):
        spl = self._spline
        return spl(s), spl(s, 1), spl(s, 2)


def load_contour_csv(path: str | os.PathLike, closed: bool | None = None) -> SplineContour:
    """Read a CSV of ``x,y`` points (m; an optional header row naming ``x`` and ``y``; extra
    columns are ignored when a header names x and y) into an arc-length :class:`SplineContour`.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InvalidInput(f"contour file {path!r} does not exist (expected a CSV of x,y points in m)")
    rows = []
    with open(path, newline="") as fh:
        reader = csv.reader(line for line in fh if line.strip() and not line.lstrip().startswith("#"))
        ix, iy = 0, 1
        for n, row in enumerate(reader):
            cells = [c.strip() for c in row]
            if n == 0:
                try:
                    [float(c) for c in cells[:2]]
                except ValueError:
                    names = [c.lower() for c in cells]
                    if "x" in names and "y" in names:
                        ix, iy = names.index("x"), names.index("y")
                        continue
                    raise InvalidInput(
                        f"contour file {path!r}: header {cells} must name columns 'x' and 'y'"
                    ) from None
            try:
                rows.append((float(cells[ix]), float(cells[iy])))
            except (ValueError, IndexError):
                raise InvalidInput(
                    f"contour file {path!r}, data row {n + 1}: expected two numbers x,y in m, got {row}"
                ) from None
    return SplineContour(points=tuple(rows), closed=closed)


def make_contour(spec: str, closed: bool | None = None) -> Contour:
    """``"ellipse"``, ``"figure8"`` (the defaults of :class:`Ellipse`, :class:`FigureEight`)
    or a path to a CSV file of points."""
    if spec == "ellipse":
        return Ellipse()
    if spec in ("figure8", "figure-8", "eight"):
        return FigureEight()
    if os.path.isfile(spec):
        return load_contour_csv(spec, closed=closed)
    raise InvalidInput(f"contour must be 'ellipse', 'figure8' or an existing CSV file of x,y points, got {spec!r}")


@dataclass(frozen=True)
class TrackerConfig:
    """Closest-point tracker settings."""

    #: feedback gain K on g = f'.(r - f), 1/s (> 0)
    gain: float = 20.0
    #: D = |f'|^2 - f''.(r - f) below min_denominator * |f'|^2 means the tracker is lost
    min_denominator: float = 0.05

    def __post_init__(self):
        check_positive("gain", self.gain)
        if not (0 < self.min_denominator < 1):
            raise InvalidInput(f"min_denominator must lie in (0, 1), got {self.min_denominator!r}")


class ClosestPointTracker:
    """Feedback-stabilised closest-point tracker ``s_dot = (f'.r_dot + K g) / D``."""

    def __init__(self, contour: Contour, config: TrackerConfig = TrackerConfig()):
        if not isinstance(contour, Contour):
            raise InvalidInput(f"contour must be a Contour, got {type(contour).__name__}")
        self.contour = contour
        self.config = config

    def rate(self, s: float, r, r_dot) -> float:
        """``s_dot`` for the tracked parameter ``s``, position ``r`` (2,) m and velocity
        ``r_dot`` (2,) m/s."""
        f, d1, d2 = self.contour.derivatives(s)
        e = np.asarray(r, dtype=float) - f
        D = float(d1 @ d1 - d2 @ e)
        if D < self.config.min_denominator * float(d1 @ d1):
            raise PlanningFailed(
                f"closest-point tracker lost the contour at s = {s:.6g}: the base at "
                f"{np.round(r, 4).tolist()} m is {np.linalg.norm(e):.4g} m off the contour, beyond "
                f"the local centre of curvature (D = {D:.3g}); reduce the disturbance or raise the normal gain",
                reason="tracker_lost",
            )
        return float(d1 @ np.asarray(r_dot, dtype=float) + self.config.gain * (d1 @ e)) / D

"""Grasp quality from contacts: force closure, Ferrari-Canny epsilon, hull volume.

Each contact ``i`` at ``p_i`` with inward unit normal ``n_i`` (the direction the finger pushes
on the object) and Coulomb friction ``mu`` transmits forces in a cone, linearised by
``friction_edges`` edges ``f_ij = n_i + mu (cos a_j t1 + sin a_j t2)`` (unit normal part, so the
metric bounds the sum of normal forces: Ferrari and Canny's L1 grasp wrench space). Each edge
gives a wrench ``[f_ij ; (p_i - c) x f_ij / L]`` about the object's centre of mass ``c``; the
torque is divided by the object's characteristic length ``L`` (Dex-Net's torque scaling) so that
the wrench is a force and epsilon does not depend on the unit of length. OpenRAVE's grasper
uses the same hull without the scaling.

- force closure: the convex hull of the wrenches (qhull) strictly contains the origin;
- ``epsilon``: the smallest distance from the origin to a facet of that hull (0 if not in closure);
- ``volume``: the hull's 6-D volume (0 if the wrenches do not span 6-D).

The ``"hard"`` contact model (the default, OpenRAVE's) is a point contact with friction: two
point contacts never resist a torque about the line through them, so a two-finger grasp needs
contact patches (several points per finger). The ``"soft"`` model (Dex-Net's soft fingers) adds
a torsional friction moment up to ``mu * torsion_radius`` times the normal force about ``n_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.spatial import cross
from cocoa_db.validate import check_array, check_int, check_number


@dataclass(frozen=True)
class QualityConfig:
    """How contacts become wrenches."""

    #: edges per linearised friction cone (OpenRAVE and Dex-Net: 8), >= 3
    friction_edges: int = 8
    #: "hard" (point contact with friction) or "soft" (adds torsional friction)
    contact_model: str = "hard"
    #: m, soft model only: torsional friction moment = mu * torsion_radius * normal force
    torsion_radius: float = 0.005

    def __post_init__(self):
        object.__setattr__(self, "friction_edges", check_int("friction_edges", self.friction_edges, low=3))
        if self.contact_model not in ("hard", "soft"):
            raise InvalidInput(f"contact_model must be one of ['hard', 'soft'], got {self.contact_model!r}")
        if not (np.isfinite(self.torsion_radius) and self.torsion_radius >= 0):
            raise InvalidInput(f"torsion_radius must be a finite length >= 0 m, got {self.torsion_radius!r}")


@dataclass(frozen=True)
class GraspQuality:
    """The quality of one grasp."""

    force_closure: bool  #: the wrench hull strictly contains the origin
    epsilon: float       #: smallest origin-facet distance of the hull (force units per unit normal force), 0 if not closure
    volume: float        #: 6-D hull volume, 0 if the wrenches do not span 6-D
    n_wrenches: int      #: wrenches in the hull


def tangent_bases(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents ``(C, 3)`` each, orthogonal to unit ``normals (C, 3)`` and to each other."""
    n = check_array("normals", normals, (None, 3))
    ref = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = cross(n, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = cross(n, t1)
    return t1, t2


def friction_cone_edges(normals, mu: float, n_edges: int = 8) -> np.ndarray:
    """Edges ``(C, E, 3)`` of the linearised friction cones about unit ``normals (C, 3)``:
    ``n + mu (cos a t1 + sin a t2)``, unit normal component; ``E = 1`` if ``mu == 0``."""
    n = check_array("normals", normals, (None, 3))
    mu = check_number("mu", mu, nonnegative=True)
    n_edges = check_int("n_edges", n_edges, low=1)
    if mu == 0:
        return n[:, None, :].copy()
    t1, t2 = tangent_bases(n)
    a = 2 * np.pi * np.arange(n_edges) / n_edges
    return n[:, None, :] + mu * (np.cos(a)[None, :, None] * t1[:, None, :] + np.sin(a)[None, :, None] * t2[:, None, :])


def contact_wrenches(points, normals, mu: float, center, length: float, config: QualityConfig | None = None) -> np.ndarray:
    """Wrenches ``(W, 6)`` ``[f ; (p - c) x f / L]`` of contacts at ``points (C, 3)`` with inward
    unit ``normals (C, 3)``, friction ``mu``, torque reference ``center (3,)`` and
    characteristic length ``length`` (same unit as the points)."""
    cfg = config or QualityConfig()
    p = check_array("points", points, (None, 3))
    n = check_array("normals", normals, (len(p), 3))
    c = check_array("center", center, (3,))
    length = check_number("length", length, positive=True, unit="m (the characteristic length)")
    mu = check_number("mu", mu, nonnegative=True, unit="(the friction coefficient)")
    norms = np.linalg.norm(n, axis=1)
    if len(n) and np.any(np.abs(norms - 1) > 1e-6):
        raise InvalidInput(f"normals must be unit vectors, norms range {norms.min():.6g}..{norms.max():.6g}")
    if len(p) == 0:
        return np.zeros((0, 6))
    f = friction_cone_edges(n, mu, cfg.friction_edges)  # (C, E, 3)
    r = (p - c)[:, None, :]
    tau = cross(r, f) / length
    w = np.concatenate([f, tau], axis=-1)  # (C, E, 6)
    if cfg.contact_model == "soft" and mu > 0 and cfg.torsion_radius > 0:
        twist = (mu * cfg.torsion_radius / length) * n[:, None, :]  # torsion about the normal
        w = np.concatenate([w + np.concatenate([np.zeros_like(f), twist.repeat(f.shape[1], 1)], -1),
                            w - np.concatenate([np.zeros_like(f), twist.repeat(f.shape[1], 1)], -1)], axis=1)
    return w.reshape(-1, 6)


def _prepared(wrenches):
    w = check_array("wrenches", wrenches, (None, 6))
    if len(w) == 0:
        return w, 0.0, False
    w = np.unique(np.round(w, 12), axis=0)
    scale = float(np.max(np.linalg.norm(w, axis=1)))
    spans = len(w) >= 7 and scale > 0 and np.linalg.matrix_rank(w - w.mean(0), tol=1e-9 * scale) == 6
    return w, scale, spans


def wrench_force_closure(wrenches, *, tol: float = 1e-9) -> bool:
    """Whether the convex hull of ``wrenches (W, 6)`` strictly contains the origin, without
    building the hull: the wrenches span R^6 and some combination with every weight >= 1
    sums to zero (a non-negative least-squares problem, ~0.1 ms; the hull takes ~10-50 ms)."""
    from scipy.optimize import nnls

    w = check_array("wrenches", wrenches, (None, 6))
    scale = float(np.max(np.abs(w))) if len(w) else 0.0
    if len(w) < 7 or scale == 0 or np.linalg.matrix_rank(w - w.mean(0), tol=1e-9 * scale) < 6:
        return False
    # lambda = 1 + x, x >= 0:  min |W^T x + W^T 1|  is 0 iff the origin is a strictly positive combination
    _, residual = nnls(w.T, -w.sum(axis=0), maxiter=50 * len(w))
    return bool(residual <= tol * scale * len(w))


def wrench_hull_quality(wrenches, *, tol: float = 1e-9) -> GraspQuality:
    """Force closure, epsilon and volume of the convex hull of ``wrenches (W, 6)``.

    Closure needs the wrenches to span R^6 and every facet of their hull to lie more than
    ``tol`` (relative to the largest wrench) from the origin. The hull is built by qhull with
    joggled input (``QJ``: a perturbation of ~1e-11 of the wrench size, so that the many
    coplanar wrenches of flat contact patches give a triangulated hull instead of a precision error).
    """
    from scipy.spatial import ConvexHull, QhullError

    w, scale, spans = _prepared(wrenches)
    if not spans:
        return GraspQuality(False, 0.0, 0.0, len(w))
    hull = None
    for options in ("QJ", "Qt Qx"):
        try:
            hull = ConvexHull(w, qhull_options=options)
            break
        except QhullError:
            continue
    if hull is None:  # pragma: no cover - qhull failed twice: closure from the LP, no metric
        return GraspQuality(wrench_force_closure(w, tol=tol), 0.0, 0.0, len(w))
    # facets: unit normal . x + offset <= 0 inside, so the origin's distance is -offset
    eps = float(np.min(-hull.equations[:, -1]))
    closure = eps > tol * scale
    return GraspQuality(bool(closure), eps if closure else 0.0, float(hull.volume), len(w))


def grasp_quality(points, normals, mu: float, center, length: float, config: QualityConfig | None = None) -> GraspQuality:
    """:class:`GraspQuality` of one grasp's contacts (``points``, ``normals``: ``(C, 3)``)."""
    return wrench_hull_quality(contact_wrenches(points, normals, mu, center, length, config))


def force_closure(points, normals, mu: float, center, length: float, config: QualityConfig | None = None) -> bool:
    """Whether contacts at ``points (C, 3)`` with inward ``normals (C, 3)`` are in force closure
    (the fast test of :func:`wrench_force_closure`; :func:`grasp_quality` agrees)."""
    return wrench_force_closure(contact_wrenches(points, normals, mu, center, length, config))


def grasp_qualities(points, normals, mu, center, length: float, config: QualityConfig | None = None) -> dict:
    """Batch form: contacts ``points, normals (G, C, 3)`` padded with NaN rows, ``mu`` scalar
    or ``(G,)``. Returns ``{"force_closure": (G,) bool, "epsilon": (G,), "volume": (G,)}``."""
    P = check_array("points", points, (None, None, 3), finite=False)
    N = check_array("normals", normals, P.shape, finite=False)
    mus = np.broadcast_to(np.asarray(mu, dtype=float), (len(P),))
    out = {"force_closure": np.zeros(len(P), bool), "epsilon": np.zeros(len(P)), "volume": np.zeros(len(P))}
    for g in range(len(P)):
        ok = np.all(np.isfinite(P[g]), axis=1) & np.all(np.isfinite(N[g]), axis=1)
        q = grasp_quality(P[g][ok], N[g][ok], float(mus[g]), center, length, config)
        out["force_closure"][g], out["epsilon"][g], out["volume"][g] = q.force_closure, q.epsilon, q.volume
    return out


__all__ = ["QualityConfig", "GraspQuality", "tangent_bases", "friction_cone_edges", "contact_wrenches",
           "wrench_hull_quality", "wrench_force_closure", "grasp_quality", "force_closure", "grasp_qualities"]

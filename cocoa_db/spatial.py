"""Batched spatial maths: transforms, pose rows, quaternions, uniform SO(3) grids.

Notation (docs/ARCHITECTURE.md, "Notation"): ``T_a_b`` maps b-coordinates into a; a pose row is
``[x, y, z, qx, qy, qz, qw]`` (ROS / scipy order); transforms are ``(..., 4, 4)`` homogeneous
matrices; leading batch dimensions are kept. A base pose on the floor is :class:`BasePose`
``(x, y, yaw)`` (m, m, rad), the same in control and query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cocoa_db.validate import check_array, check_int, check_number, check_quaternions, check_transforms


def make_transforms(Rs: np.ndarray, ps: np.ndarray) -> np.ndarray:
    """Stack rotations ``(..., 3, 3)`` and translations ``(..., 3)`` into ``(..., 4, 4)``."""
    Rs = np.asarray(Rs, dtype=float)
    ps = np.asarray(ps, dtype=float)
    shape = np.broadcast_shapes(Rs.shape[:-2], ps.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = Rs
    T[..., :3, 3] = ps
    T[..., 3, 3] = 1.0
    return T


def invert_transforms(Ts: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses R^T, not a general inverse)."""
    Ts = np.asarray(Ts, dtype=float)
    R_T = np.swapaxes(Ts[..., :3, :3], -1, -2)
    out = np.zeros_like(Ts)
    out[..., :3, :3] = R_T
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_T, Ts[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transforms_to_rows(Ts) -> np.ndarray:
    """``(..., 4, 4)`` transforms -> ``(..., 7)`` rows ``[x y z qx qy qz qw]``.

    The quaternion sign is fixed to ``qw >= 0`` so equal rotations give equal rows.
    """
    Ts = check_transforms("Ts", Ts)
    batch = Ts.shape[:-2]
    flat = Ts.reshape(-1, 4, 4)
    q = Rotation.from_matrix(flat[:, :3, :3]).as_quat() if len(flat) else np.zeros((0, 4))
    q = canonical_quaternions(q)
    return np.concatenate([flat[:, :3, 3], q], axis=1).reshape(batch + (7,))


def rows_to_transforms(rows) -> np.ndarray:
    """``(..., 7)`` rows ``[x y z qx qy qz qw]`` -> ``(..., 4, 4)`` transforms."""
    rows = check_array("rows", rows, (Ellipsis, 7))
    check_quaternions("rows[..., 3:7]", rows[..., 3:7])
    batch = rows.shape[:-1]
    flat = rows.reshape(-1, 7)
    R = Rotation.from_quat(flat[:, 3:7]).as_matrix() if len(flat) else np.zeros((0, 3, 3))
    return make_transforms(R, flat[:, :3]).reshape(batch + (4, 4))


def canonical_quaternions(qs: np.ndarray) -> np.ndarray:
    """Flip ``[qx qy qz qw]`` quaternions ``(..., 4)`` to the hemisphere ``qw >= 0``."""
    qs = np.array(qs, dtype=float, copy=True)
    flip = qs[..., 3] < 0
    qs[flip] *= -1.0
    return qs


_I3, _J, _K = np.arange(3), np.array([2, 0, 1]), np.array([1, 2, 0])


def matrices_to_quaternions(Rs) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` ``[qx qy qz qw]`` with
    ``qw >= 0``: :func:`transforms_to_rows`' quaternions within rounding (1e-15), in one numpy
    pass without its checks or scipy's set-up (~25 us for ten, against ~90 us), for rotations the
    code computed itself (a query's answer). Unchecked: a matrix that is not a rotation gives a
    meaningless quaternion.

    Markley's method, as scipy's ``from_matrix``: each row of the symmetric ``(4, 4)`` matrix ``M``
    built here is ``q`` up to its norm; row ``argmax(R00, R11, R22, trace)`` has the largest pivot
    (well conditioned).
    """
    R = np.asarray(Rs, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    diag = R[:, _I3, _I3]
    tr = diag[:, 0] + diag[:, 1] + diag[:, 2]
    M = np.empty((len(R), 4, 4))
    M[:, :3, :3] = R + R.transpose(0, 2, 1)
    M[:, _I3, _I3] += (1.0 - tr)[:, None]           # 1 - tr + 2 R_ii
    M[:, :3, 3] = M[:, 3, :3] = R[:, _J, _K] - R[:, _K, _J]   # R21 - R12, R02 - R20, R10 - R01
    M[:, 3, 3] = 1.0 + tr
    q = M[np.arange(len(R)), np.argmax(np.concatenate([diag, tr[:, None]], axis=1), axis=1)]
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(batch + (4,))


def quaternions_to_matrices(qs) -> np.ndarray:
    """Quaternions ``(..., 4)`` ``[qx qy qz qw]`` (normalised here) -> rotation matrices
    ``(..., 3, 3)``: :func:`rows_to_transforms`' rotations within rounding, in one numpy pass
    without its checks or scipy's set-up, for quaternions the code wrote itself (an answer read back)."""
    q = np.asarray(qs, dtype=float)
    batch = q.shape[:-1]
    q = q.reshape(-1, 4)
    q = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    v, w = q[:, :3], q[:, 3]
    R = 2.0 * v[:, :, None] * v[:, None, :]                  # (w^2 - |v|^2) I + 2 v v^T + 2 w [v]x
    R[:, _I3, _I3] += (w * w - np.einsum("ij,ij->i", v, v))[:, None]
    wv = 2.0 * w[:, None] * v
    R[:, _J, _K] += wv                                       # R21, R02, R10
    R[:, _K, _J] -= wv                                       # R12, R20, R01
    return R.reshape(batch + (3, 3))


def quaternion_distances(q1, q2) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions ``(..., 4)``; ``q`` and ``-q`` are equal."""
    q1 = check_quaternions("q1", q1)
    q2 = check_quaternions("q2", q2)
    dot = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def rotation_distances(R1, R2) -> np.ndarray:
    """Geodesic angle (rad) between rotation matrices ``(..., 3, 3)``.

    atan2 of the relative rotation's sine (its skew part) and cosine (its trace): accurate
    near 0 and near pi, where the arccos of the trace alone loses about 1e-8 rad.
    """
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    R = np.einsum("...ji,...jk->...ik", R1, R2)  # R1^T R2
    sin2 = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    cos2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0
    return np.arctan2(np.linalg.norm(sin2, axis=-1), cos2)


def pose_errors(Ts_a, Ts_b) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (rad) error between transforms ``(..., 4, 4)``."""
    Ts_a = np.asarray(Ts_a, dtype=float)
    Ts_b = np.asarray(Ts_b, dtype=float)
    dp = np.linalg.norm(Ts_a[..., :3, 3] - Ts_b[..., :3, 3], axis=-1)
    return dp, rotation_distances(Ts_a[..., :3, :3], Ts_b[..., :3, :3])


def pose_error(T_a, T_b) -> tuple[float, float]:
    """Translation (m) and rotation (rad) error between two ``(4, 4)`` transforms."""
    dp, dr = pose_errors(T_a, T_b)
    return float(dp), float(dr)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis ``(..., 3)`` (broadcast), without np.cross's overhead on
    small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def yaw_rotations(yaws) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` about +z by ``yaws (...)`` rad."""
    a = np.asarray(yaws, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def planar_transform(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """``(4, 4)`` transform of a pose on the floor ``(x, y, yaw)`` (m, m, rad), raised to ``z`` (m)."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def planar_transforms(poses, z: float = 0.0) -> np.ndarray:
    """``(..., 4, 4)`` transforms of floor poses ``(..., 3)`` ``[x, y, yaw]`` (m, m, rad) at height ``z``."""
    poses = check_array("poses", poses, (Ellipsis, 3))
    T = make_transforms(yaw_rotations(poses[..., 2]), np.zeros(poses.shape[:-1] + (3,)))
    T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = poses[..., 0], poses[..., 1], z
    return T


@dataclass(frozen=True)
class BasePose:
    """A mobile base's pose on the floor, ``T_world_base`` projected to the plane."""

    x: float    #: m, world frame
    y: float    #: m, world frame
    yaw: float  #: rad, about world +z

    def __post_init__(self):
        for name in ("x", "y", "yaw"):
            object.__setattr__(self, name, check_number(f"BasePose.{name}", getattr(self, name)))

    @classmethod
    def from_array(cls, xy_yaw, name: str = "base_pose") -> "BasePose":
        """From a ``(3,)`` ``[x, y, yaw]``; errors name the argument ``name``."""
        x, y, yaw = check_array(name, xy_yaw, (3,))
        return cls(float(x), float(y), float(yaw))

    @classmethod
    def from_value(cls, pose, name: str = "base_pose") -> "BasePose":
        """``pose`` as is if it is a :class:`BasePose`, else from a ``(3,)`` ``[x, y, yaw]``."""
        return pose if isinstance(pose, cls) else cls.from_array(pose, name)

    @classmethod
    def from_transform(cls, T_world_base) -> "BasePose":
        """The floor pose of a ``(4, 4)`` transform (its height and tilt are dropped)."""
        T = check_transforms("T_world_base", T_world_base)
        return cls(float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))

    @property
    def T_world_base(self) -> np.ndarray:
        """``(4, 4)``, at height 0."""
        return planar_transform(self.x, self.y, self.yaw)

    def as_array(self) -> np.ndarray:
        """``(3,)`` ``[x, y, yaw]``."""
        return np.array([self.x, self.y, self.yaw])


def axis_angle_rotations(axes, angles) -> np.ndarray:
    """Rodrigues: unit axes ``(..., 3)`` and angles ``(...)`` -> rotations ``(..., 3, 3)``."""
    axes = np.asarray(axes, dtype=float)
    angles = np.asarray(angles, dtype=float)
    x, y, z = axes[..., 0], axes[..., 1], axes[..., 2]
    c, s = np.cos(angles), np.sin(angles)
    C = 1.0 - c
    shape = np.broadcast_shapes(axes.shape[:-1], angles.shape)
    R = np.empty(shape + (3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R


def _healpix_centres(nside: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres (theta, phi) of the 12 * nside^2 HEALPix pixels, RING ordering."""
    npix = 12 * nside * nside
    ncap = 2 * nside * (nside - 1)
    p = np.arange(npix)
    theta = np.empty(npix)
    phi = np.empty(npix)
    north = p < ncap
    south = p >= npix - ncap
    equator = ~(north | south)
    # north polar cap
    pn = p[north]
    ring = np.floor((1 + np.sqrt(1 + 2 * pn)) / 2).astype(int)
    iphi = pn + 1 - 2 * ring * (ring - 1)
    theta[north] = np.arccos(1 - ring**2 / (3.0 * nside**2))
    phi[north] = (iphi - 0.5) * np.pi / (2 * ring)
    # equatorial belt
    pe = p[equator] - ncap
    ring = pe // (4 * nside) + nside
    iphi = pe % (4 * nside) + 1
    fodd = 0.5 * (1 + ((ring + nside) % 2))
    theta[equator] = np.arccos((2 * nside - ring) * 2.0 / (3 * nside))
    phi[equator] = (iphi - fodd) * np.pi / (2 * nside)
    # south polar cap
    ps = npix - p[south]
    ring = np.floor((1 + np.sqrt(2 * ps - 1)) / 2).astype(int)
    iphi = 4 * ring + 1 - (ps - 2 * ring * (ring - 1))
    theta[south] = np.arccos(-1 + ring**2 / (3.0 * nside**2))
    phi[south] = (iphi - 0.5) * np.pi / (2 * ring)
    return theta, phi


def hopf_rotation_grid(level: int = 0) -> np.ndarray:
    """Uniform SO(3) grid of Yershova et al. (2009): HEALPix sphere x circle (Hopf fibration).

    ``72 * 8**level`` rotations: ``12 * 4**level`` sphere points times ``6 * 2**level``
    circle points. Returns unit quaternions ``(M, 4)`` ``[qx qy qz qw]`` with ``qw >= 0``.
    Level 0 is OpenRAVE's default (``quatdelta = 0.5``).
    """
    level = check_int("level", level, low=0, high=6)
    nside = 2**level
    theta, phi = _healpix_centres(nside)
    n_psi = 6 * 2**level
    psi = (np.arange(n_psi) + 0.5) * 2 * np.pi / n_psi
    th = np.repeat(theta, n_psi)
    ph = np.repeat(phi, n_psi)
    ps = np.tile(psi, len(theta))
    # Hopf coordinates -> quaternion (w, x, y, z) as in Yershova et al., eq. (4)
    w = np.cos(th / 2) * np.cos(ps / 2)
    x = np.cos(th / 2) * np.sin(ps / 2)
    y = np.sin(th / 2) * np.cos(ph + ps / 2)
    z = np.sin(th / 2) * np.sin(ph + ps / 2)
    return canonical_quaternions(np.stack([x, y, z, w], axis=1))


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly random rotation matrices ``(n, 3, 3)`` from a seeded generator."""
    return Rotation.random(n, random_state=rng).as_matrix()

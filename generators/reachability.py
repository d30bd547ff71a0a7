"""Kinematic reachability database ``reachability.<manip>.h5`` (thesis §4.4, OpenRAVE's
``kinematicreachability``), written through :mod:`cocoa_db.stores.reachability`.

Poses: voxel centres of a cubic grid of ``xyz_delta`` centred on the arm's first joint and
inside OpenRAVE's radius (the chain length plus ``xyz_delta * sqrt(3) * 1.05``), times the
Hopf-fibration SO(3) grid of ``72 * 8**rotation_level`` rotations. For every pose the number
of IK solutions over the solver's free-joint grid (all of them) is counted with the real IK
solver (``arm.ik()``), and by default only the solutions free of the arm's own collisions: the
pairs of the collision model that depend on one or two arm joints only (CoCoA: the forearm
against the upper arm, the upper arm against the shoulder) are tabulated once over those
joints (:mod:`cocoa_db.self_collision`, attribute ``self_collision``) and each solution is
looked up. Without that, the densest poses are ones where the elbow folds the forearm into the
upper arm, and the inverse reachability map sends the base where the arm cannot work.
All poses are in the manipulator's base frame (``T_base_tool``).

Before calling IK, poses that no configuration can reach are pruned by geometry that is exact
for the model (never by guessing): a voxel farther from the shoulder point than
``arm.reach()``, and, for an arm whose only joint that changes the shoulder-wrist distance is
the elbow (an S-R-S arm like CoCoA's), a pose whose wrist centre ``T_base_tool @ w_tool`` is
outside the range of distances the elbow's limits allow. Pruned poses count 0.

Datasets (all in the base frame; K = grid points per axis):

``reachability_stats`` (M, 8) ``[x y z qx qy qz qw count]``: every reachable pose;
``reachability`` (K, K, K): fraction of rotations with >= 1 solution per voxel;
``density`` (K, K, K): mean solution count per rotation; ``manipulability`` (K, K, K): mean over
up to ``manipulability_rotations`` reachable rotations (evenly spread over the reachable ones)
of the best Yoshikawa measure ``sqrt(det(J J^T))`` among 8 of the pose's solutions (evenly spread)
(J the 6 x n geometric Jacobian in the base frame);
``grid_origin`` (3,) m (centre of voxel [0, 0, 0]); ``grid_delta`` () m; ``grid_shape`` (3,);
``rotations`` (R, 4) ``[qx qy qz qw]``; ``voxel_index`` (V,) flat indices (C order) of the
voxels given to IK, ascending; ``voxel_counts`` (V, R) solution counts per rotation;
``voxel_manipulability`` (V,); ``voxel_ik_rotations`` (V,) rotations given to IK (the others pruned).
"""

from __future__ import annotations

import inspect
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cocoa_db import accel, jobs, stores
from cocoa_db.errors import InvalidInput
from cocoa_db.generators.inputs import build_robot, store_file
from cocoa_db.generators.report import BuildReport
from cocoa_db.ik.structure import common_point
from cocoa_db.self_collision import arm_self_collision
from cocoa_db.spatial import hopf_rotation_grid, make_transforms
from cocoa_db.stores.reachability import STATS_COLUMNS, STATS_UNITS
from cocoa_db.validate import check_choice, check_int

GENERATOR_VERSION = "2"
_COUNT_MAX = np.iinfo(np.uint16).max
_MANIP_SOLUTIONS = 8    # solutions per pose whose manipulability is evaluated (evenly spread)
MIN_CHUNKS = 8          # chunks a build is split into at least (when it has that many voxels)
_SLOW_BATCH = 256       # IK batch of a solver that is not closed-form (~1 ms per pose: a report each < 2 s)


@dataclass(frozen=True)
class ReachabilityConfig:
    """What a reachability database is a function of (with the robot's kinematics)."""

    manipulator: str = "left_arm"      #: arm (SRDF group), default "left_arm"
    xyz_delta: float = 0.04            #: m, voxel size; default 0.04 (OpenRAVE's)
    rotation_level: int = 0            #: Hopf grid level, 72 * 8**level rotations; default 0 (72)
    ik_kind: str = "auto"              #: "auto" | "analytic" | "numeric"; default "auto"
    free_inc: float = 0.1              #: rad, free-joint grid step of the IK solver; default 0.1
    poses_per_chunk: int = 20000       #: poses per work chunk (about); default 20000
    manipulability_rotations: int = 2  #: reachable rotations per voxel whose manipulability is averaged; default 2
    #: count only solutions free of the arm's own collisions in the pairs that depend on at most
    #: two arm joints (:mod:`cocoa_db.self_collision`); default True
    self_collision: bool = True
    self_collision_step: float = 0.02  #: rad, grid step of those tables; default 0.02

    def __post_init__(self):
        if not isinstance(self.manipulator, str) or not self.manipulator:
            raise InvalidInput(f"manipulator must be a non-empty str, got {self.manipulator!r}")
        if not isinstance(self.xyz_delta, (int, float)) or not 0.005 <= self.xyz_delta <= 0.5:
            raise InvalidInput(f"xyz_delta must be a number of metres in [0.005, 0.5], got {self.xyz_delta!r}")
        check_int("rotation_level (72 * 8**level rotations)", self.rotation_level, low=0, high=3)
        check_choice("ik_kind", self.ik_kind, ("auto", "analytic", "numeric"))
        if not isinstance(self.free_inc, (int, float)) or not 0.001 <= self.free_inc <= 1.0:
            raise InvalidInput(f"free_inc must be in [0.001, 1.0] rad, got {self.free_inc!r}")
        check_int("poses_per_chunk", self.poses_per_chunk, low=100)
        check_int("manipulability_rotations", self.manipulability_rotations, low=0)
        if not isinstance(self.self_collision, bool):
            raise InvalidInput(f"self_collision must be True or False, got {self.self_collision!r}")
        if (isinstance(self.self_collision_step, bool) or not isinstance(self.self_collision_step, (int, float))
                or not 0.001 <= self.self_collision_step <= 0.5):
            raise InvalidInput(f"self_collision_step must be in [0.001, 0.5] rad, got {self.self_collision_step!r}")
        object.__setattr__(self, "self_collision_step", float(self.self_collision_step))
        object.__setattr__(self, "xyz_delta", float(self.xyz_delta))
        object.__setattr__(self, "free_inc", float(self.free_inc))

    @property
    def n_rotations(self) -> int:
        return 72 * 8 ** self.rotation_level


@dataclass(frozen=True)
class Grid:
    """The position grid: voxel ``(i, j, k)`` has its centre at ``origin + delta * (i, j, k)``."""

    origin: np.ndarray     #: (3,) m, centre of voxel (0, 0, 0), base frame
    delta: float           #: m
    K: int                 #: points per axis (odd: the first joint is the centre voxel)
    centre: np.ndarray     #: (3,) m, the first joint's anchor
    radius: float          #: m, OpenRAVE's radius: voxels with |p - centre| < radius are in the sphere

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """Voxel centres ``(V, 3)`` of flat (C-order) indices ``(V,)``."""
        ijk = np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), (self.K,) * 3), axis=-1)
        return self.origin + self.delta * ijk

    def index_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest voxel ``(..., 3)`` integer indices and a ``(...)`` mask of points inside the grid."""
        ijk = np.rint((np.asarray(points, dtype=float) - self.origin) / self.delta).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < self.K), axis=-1)
        return ijk, inside


@dataclass(frozen=True)
class PruneGeometry:
    """Exact necessary conditions for a pose to be reachable (see the module docstring)."""

    shoulder: np.ndarray             #: (3,) m, base frame
    reach: float                     #: m, largest tool distance from the shoulder
    wrist_in_tool: np.ndarray | None  #: (3,) m, wrist centre in the tool frame (None: no wrist test)
    wrist_min: float                 #: m, smallest shoulder-wrist distance
    wrist_max: float                 #: m, largest shoulder-wrist distance

    def summary(self) -> dict:
        return {"shoulder_m": self.shoulder.tolist(), "reach_m": self.reach,
                "wrist_in_tool_m": None if self.wrist_in_tool is None else self.wrist_in_tool.tolist(),
                # JSON has no infinity: an open upper end is null
                "wrist_distance_range_m": [self.wrist_min, self.wrist_max if np.isfinite(self.wrist_max) else None]}


# ----------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------
_REACH_BOUND: dict = {}


def reach_bound(arm) -> float:
    """The arm's workspace bound about its first joint (m, :meth:`Manipulator.workspace_reach`),
    computed once per kinematics."""
    key = arm.kinematics_hash()
    if key not in _REACH_BOUND:
        _REACH_BOUND[key] = arm.workspace_reach()
    return _REACH_BOUND[key]


def make_grid(arm, xyz_delta: float) -> Grid:
    """OpenRAVE's grid: a cube of ``xyz_delta`` around the first joint, inside the radius of the
    arm's workspace bound (:func:`reach_bound`, not the sum of joint distances) plus half a
    voxel diagonal (x 1.05)."""
    centre = arm.anchor_points()[0]
    radius = reach_bound(arm) + xyz_delta * np.sqrt(3.0) * 1.05
    n = int(np.floor(radius / xyz_delta))
    return Grid(origin=centre - n * xyz_delta, delta=float(xyz_delta), K=2 * n + 1, centre=centre, radius=float(radius))


def prune_geometry(arm) -> PruneGeometry:
    """The shoulder point, the reach, and (where it is exact) the shoulder-wrist distance range."""
    chain = arm.chain
    n = chain.n
    shoulder = arm.shoulder_point()
    if shoulder is None:
        shoulder = arm.anchor_points()[0]
        reach = reach_bound(arm)     # about the first joint's origin, where the grid is centred
    else:
        reach = float(arm.reach())   # exact from a spherical shoulder
    none = PruneGeometry(shoulder, reach, None, 0.0, np.inf)
    if n < 5 or np.any(chain.prismatic):
        return none
    frames = chain.joint_frames(np.zeros(n))
    omega = np.einsum("kij,kj->ki", frames[:, :3, :3], chain.axes)
    pts = frames[:, :3, 3]
    wrist, residual = common_point(pts[n - 3:], omega[n - 3:])
    if wrist is None or residual >= 1e-9:
        return none

    def on_axis(x, j):
        r = x - pts[j]
        return np.linalg.norm(r - np.dot(r, omega[j]) * omega[j]) < 1e-9

    # |W - S| depends on the elbow alone when the joints before it turn about axes through S
    # (so S stays put) and the joints after it about axes through W (so W stays put in the
    # elbow's link): then it is a function of q_elbow, sampled finely over its limits
    b = 0
    while b < n and on_axis(shoulder, b):
        b += 1
    a = n
    while a > 0 and on_axis(wrist, a - 1):
        a -= 1
    if a - b != 1:
        return none
    e = b
    M = chain.fk(np.zeros(n))
    wrist_in_last = np.linalg.solve(frames[-1], np.append(wrist, 1.0))
    wrist_in_tool = np.linalg.solve(M, np.append(wrist, 1.0))[:3]
    lo = max(arm.lower[e], -np.pi) if np.isfinite(arm.lower[e]) else -np.pi
    hi = min(arm.upper[e], np.pi) if np.isfinite(arm.upper[e]) else np.pi
    qs = np.zeros((20001, n))
    qs[:, e] = np.linspace(lo, hi, len(qs))
    W = (chain.joint_frames(qs)[:, -1] @ wrist_in_last)[:, :3]
    d = np.linalg.norm(W - shoulder, axis=1)
    # d(q_e) is smooth (a sqrt of A cos + B sin + C): the sampled extremes are within ~1e-8 m
    return PruneGeometry(shoulder, reach, wrist_in_tool, float(max(0.0, d.min() - 1e-6)), float(d.max() + 1e-6))


def ik_voxels(grid: Grid, prune: PruneGeometry) -> np.ndarray:
    """Flat indices (ascending) of voxels inside the sphere and within reach of the shoulder."""
    ax = np.arange(grid.K)
    I, J, K = np.meshgrid(ax, ax, ax, indexing="ij")
    P = grid.origin + grid.delta * np.stack([I.ravel(), J.ravel(), K.ravel()], axis=1)
    inside = np.linalg.norm(P - grid.centre, axis=1) < grid.radius
    near = np.linalg.norm(P - prune.shoulder, axis=1) <= prune.reach + 1e-9
    return np.flatnonzero(inside & near).astype(np.int64)


def in_sphere_count(grid: Grid) -> int:
    ax = grid.origin[0] + grid.delta * np.arange(grid.K) - grid.centre[0]
    ay = grid.origin[1] + grid.delta * np.arange(grid.K) - grid.centre[1]
    az = grid.origin[2] + grid.delta * np.arange(grid.K) - grid.centre[2]
    r2 = ax[:, None, None] ** 2 + ay[None, :, None] ** 2 + az[None, None, :] ** 2
    return int(np.count_nonzero(r2 < grid.radius ** 2))


def manipulability(chain, qs: np.ndarray) -> np.ndarray:
    """Yoshikawa's measure ``sqrt(det(J J^T))`` ``(N,)`` of the 6 x n geometric Jacobian at
    ``qs (N, n)``: the compiled loop (:func:`_yoshikawa`), without numba the numpy reference
    (:func:`manipulability_numpy`); the two agree to rounding (a different elimination order
    for the determinant: tests/test_reachability.py)."""
    qs = np.asarray(qs, dtype=float)
    if len(qs) == 0:
        return np.zeros(0)
    if _YOSHIKAWA is None:
        return manipulability_numpy(chain, qs)
    out = np.empty(len(qs))
    _YOSHIKAWA(np.ascontiguousarray(qs), np.ascontiguousarray(chain.T_parent_joint, dtype=float),
               np.ascontiguousarray(chain.axes, dtype=float), np.ascontiguousarray(chain.prismatic, dtype=np.bool_),
               np.ascontiguousarray(chain.T_last_tool, dtype=float), out)
    return out


def _yoshikawa(qs, T_parent_joint, axes, prismatic, T_last_tool, out):
    """:func:`manipulability_numpy` per configuration ``qs[i]`` into ``out[i]``, as one compiled
    loop (the numpy version spends ~5 us per configuration in ~40 array operations): the joint
    frames in the chain's order, the Jacobian's columns, ``J J^T`` and its determinant by
    Gaussian elimination with partial pivoting."""
    N, n = qs.shape
    T, Tn = np.empty((4, 4)), np.empty((4, 4))     # the frame so far, and times the next joint's origin
    w, p = np.empty((n, 3)), np.empty((n, 3))       # each joint's axis and origin
    J, A, pt = np.empty((6, n)), np.empty((6, 6)), np.empty(3)
    for i in range(N):
        for r in range(4):
            for c in range(4):
                T[r, c] = 1.0 if r == c else 0.0
        for j in range(n):
            Tn[:, :] = 0.0
            for r in range(4):                         # T @ T_parent_joint[j]
                for c in range(4):
                    acc = 0.0
                    for k in range(4):
                        acc += T[r, k] * T_parent_joint[j, k, c]
                    Tn[r, c] = acc
            kx, ky, kz = axes[j, 0], axes[j, 1], axes[j, 2]
            if prismatic[j]:
                for r in range(3):
                    Tn[r, 3] += qs[i, j] * (Tn[r, 0] * kx + Tn[r, 1] * ky + Tn[r, 2] * kz)
                T[:, :] = Tn
            else:                                      # @ Rot(axis, q): Rodrigues
                c_, s_ = np.cos(qs[i, j]), np.sin(qs[i, j])
                v = 1.0 - c_
                R = ((c_ + kx * kx * v, kx * ky * v - kz * s_, kx * kz * v + ky * s_),
                     (ky * kx * v + kz * s_, c_ + ky * ky * v, ky * kz * v - kx * s_),
                     (kz * kx * v - ky * s_, kz * ky * v + kx * s_, c_ + kz * kz * v))
                for r in range(4):
                    for c in range(3):
                        T[r, c] = Tn[r, 0] * R[0][c] + Tn[r, 1] * R[1][c] + Tn[r, 2] * R[2][c]
                    T[r, 3] = Tn[r, 3]
            for r in range(3):
                w[j, r] = T[r, 0] * kx + T[r, 1] * ky + T[r, 2] * kz
                p[j, r] = T[r, 3]
        for r in range(3):                             # the tool point
            pt[r] = T[r, 0] * T_last_tool[0, 3] + T[r, 1] * T_last_tool[1, 3] + T[r, 2] * T_last_tool[2, 3] + T[r, 3]
        for j in range(n):
            if prismatic[j]:
                for r in range(3):
                    J[r, j], J[3 + r, j] = w[j, r], 0.0
            else:
                d0, d1, d2 = pt[0] - p[j, 0], pt[1] - p[j, 1], pt[2] - p[j, 2]
                J[0, j] = w[j, 1] * d2 - w[j, 2] * d1
                J[1, j] = w[j, 2] * d0 - w[j, 0] * d2
                J[2, j] = w[j, 0] * d1 - w[j, 1] * d0
                for r in range(3):
                    J[3 + r, j] = w[j, r]
        for r in range(6):
            for c in range(6):
                acc = 0.0
                for k in range(n):
                    acc += J[r, k] * J[c, k]
                A[r, c] = acc
        det = 1.0
        for c in range(6):                             # LU with partial pivoting
            piv = c
            for r in range(c + 1, 6):
                if abs(A[r, c]) > abs(A[piv, c]):
                    piv = r
            if A[piv, c] == 0.0:
                det = 0.0
                break
            if piv != c:
                for k in range(6):
                    A[c, k], A[piv, k] = A[piv, k], A[c, k]
                det = -det
            det *= A[c, c]
            for r in range(c + 1, 6):
                f = A[r, c] / A[c, c]
                for k in range(c + 1, 6):
                    A[r, k] -= f * A[c, k]
        out[i] = np.sqrt(max(det, 0.0))


def _yoshikawa_example():
    qs = np.zeros((1, 2))
    T = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    return qs, T, np.array([[0.0, 0.0, 1.0]] * 2), np.zeros(2, dtype=np.bool_), np.eye(4), np.empty(1)


_YOSHIKAWA = accel.njit(_yoshikawa, _yoshikawa_example)


def manipulability_numpy(chain, qs: np.ndarray) -> np.ndarray:
    """:func:`manipulability` in numpy (the reference of the compiled loop)."""
    qs = np.asarray(qs, dtype=float)
    if len(qs) == 0:
        return np.zeros(0)
    F = chain.joint_frames(qs)                                   # (N, n, 4, 4)
    p_tool = (F[:, -1] @ chain.T_last_tool)[:, :3, 3]            # (N, 3)
    w = np.einsum("nkij,kj->nki", F[:, :, :3, :3], chain.axes)  # (N, n, 3) world axes
    p = F[:, :, :3, 3]
    J = np.empty((len(qs), 6, chain.n))
    lin = np.where(chain.prismatic[None, :, None], w, np.cross(w, p_tool[:, None, :] - p))
    J[:, :3, :] = np.swapaxes(lin, 1, 2)
    J[:, 3:, :] = np.where(chain.prismatic[None, None, :], 0.0, np.swapaxes(w, 1, 2))
    det = np.linalg.det(J @ np.swapaxes(J, 1, 2))
    return np.sqrt(np.maximum(det, 0.0))


# ----------------------------------------------------------------------------------------
# plan / work / merge
# ----------------------------------------------------------------------------------------
def path(db_dir, manipulator: str) -> Path:
    """Where :func:`build` writes the reachability of ``manipulator`` in a directory
    (:func:`cocoa_db.stores.reachability.path`)."""
    return stores.reachability.path(db_dir, manipulator)


def plan(arm, config: ReachabilityConfig, *, urdf=None, srdf=None, solver_factory: str | None = None,
         ik_batch: int = 4096, robot_options: dict | None = None) -> list:
    """Chunks of consecutive IK voxels, about ``config.poses_per_chunk`` poses each."""
    grid = make_grid(arm, config.xyz_delta)
    prune = prune_geometry(arm)
    voxels = ik_voxels(grid, prune)
    per = max(1, config.poses_per_chunk // config.n_rotations)
    # a small build still gets MIN_CHUNKS chunks, so the workers share it and the progress line
    # moves (one chunk of a slow solver showed 0/1 for minutes; issue 18 item 9)
    per = min(per, max(1, -(-len(voxels) // MIN_CHUNKS)))
    common = {
        "urdf": None if urdf is None else str(urdf), "srdf": None if srdf is None else str(srdf),
        "robot_options": robot_options or {},
        "manipulator": config.manipulator, "rotation_level": config.rotation_level,
        "ik_kind": config.ik_kind, "free_inc": config.free_inc, "solver_factory": solver_factory,
        "grid": {"origin": grid.origin.tolist(), "delta": grid.delta, "K": grid.K,
                 "centre": grid.centre.tolist(), "radius": grid.radius},
        "manipulability_rotations": config.manipulability_rotations, "ik_batch": int(ik_batch),
        "self_collision_step": config.self_collision_step if config.self_collision else None,
    }
    chunks = []
    for cid, start in enumerate(range(0, len(voxels), per)):
        v = voxels[start:start + per]
        chunks.append(jobs.Chunk(id=cid, seed=cid, payload=dict(common, voxels=v), weight=len(v) * config.n_rotations))
    return chunks


_CONTEXT: dict = {}


def _load_factory(spec: str):
    import importlib

    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise InvalidInput(f"solver_factory must be 'module:function', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def make_solver(arm, kind: str, free_inc: float, solver_factory: str | None = None):
    """The IK solver a build uses: ``arm.ik(kind, free_inc=...)`` or a test stand-in."""
    if solver_factory:
        return _load_factory(solver_factory)(arm, kind=kind, free_inc=free_inc)
    return arm.ik(kind=kind, free_inc=free_inc)


def count_solutions(solver, Ts: np.ndarray, accept=None) -> np.ndarray:
    """``(N,)`` number of IK solutions of ``Ts (N, 4, 4)`` over the free-joint grid (only those
    ``accept(q (M, n)) -> (M,) bool`` accepts, if given)."""
    fn = getattr(solver, "count_solutions", None)
    if fn is not None and accept is None:
        return np.asarray(fn(Ts))
    if fn is not None and "accept" in inspect.signature(fn).parameters:
        return np.asarray(fn(Ts, accept=accept))
    res = solver.solve(Ts)
    return np.asarray(_accepted(res, accept).sum(axis=-1))


def _accepted(res, accept) -> np.ndarray:
    """``(N, S)`` the valid solutions of an IK result that ``accept`` (None: all) accepts."""
    if accept is None:
        return res.valid
    pose, sol = np.nonzero(res.valid)
    ok = np.zeros_like(res.valid)
    ok[pose, sol] = np.asarray(accept(res.q[pose, sol]), dtype=bool)
    return ok


def _context(payload: dict) -> dict:
    key = (payload["urdf"], payload["srdf"], payload["manipulator"], payload["ik_kind"], payload["free_inc"],
           payload["solver_factory"], payload["rotation_level"], payload["self_collision_step"],
           repr(payload.get("robot_options")))
    ctx = _CONTEXT.get(key)
    if ctx is None:
        from cocoa_db.robot import load_robot

        robot = load_robot(payload["urdf"], payload["srdf"], **payload.get("robot_options", {}))
        arm = robot.manipulator(payload["manipulator"])
        quats = hopf_rotation_grid(payload["rotation_level"])
        from scipy.spatial.transform import Rotation

        step = payload["self_collision_step"]
        ctx = {"arm": arm, "solver": make_solver(arm, payload["ik_kind"], payload["free_inc"], payload["solver_factory"]),
               "quats": quats, "Rs": Rotation.from_quat(quats).as_matrix(), "prune": prune_geometry(arm),
               # the tables themselves (callable as the filter): the analytic IK applies each as
               # soon as its joints are solved
               "accept": None if step is None else arm_self_collision(robot, arm, step)}
        _CONTEXT.clear()
        _CONTEXT[key] = ctx
    return ctx


def _grid_from(payload) -> Grid:
    g = payload["grid"]
    return Grid(np.array(g["origin"]), g["delta"], g["K"], np.array(g["centre"]), g["radius"])


def work(chunk: jobs.Chunk) -> dict:
    """Count IK solutions for every pose of the chunk's voxels (runs in the workers)."""
    pl = chunk.payload
    ctx = _context(pl)
    arm, solver, quats, Rs, prune = ctx["arm"], ctx["solver"], ctx["quats"], ctx["Rs"], ctx["prune"]
    grid = _grid_from(pl)
    vox = np.asarray(pl["voxels"], dtype=np.int64)
    P = grid.centres(vox)                                       # (V, 3)
    V, R = len(vox), len(quats)
    # exact necessary conditions; everything else goes to IK
    if prune.wrist_in_tool is not None:
        W = P[:, None, :] + np.einsum("rij,j->ri", Rs, prune.wrist_in_tool)[None]   # (V, R, 3)
        d = np.linalg.norm(W - prune.shoulder, axis=-1)
        keep = (d >= prune.wrist_min) & (d <= prune.wrist_max)
    else:
        keep = np.ones((V, R), dtype=bool)
    counts = np.zeros((V, R), dtype=np.int64)
    vi, ri = np.nonzero(keep)
    batch = pl["ik_batch"] if getattr(solver, "kind", None) == "analytic" else min(pl["ik_batch"], _SLOW_BATCH)
    for s in range(0, len(vi), batch):
        v, r = vi[s:s + batch], ri[s:s + batch]
        Ts = make_transforms(Rs[r], P[v])
        counts[v, r] = count_solutions(solver, Ts, ctx["accept"])
        # poses of this chunk done so far (the pruned ones count as done with the IK ones)
        jobs.report_progress(V * R * (s + len(v)) // max(len(vi), 1))
    counts = np.minimum(counts, _COUNT_MAX).astype(np.uint16)
    # manipulability: up to m reachable rotations per voxel, evenly spread over the reachable ones
    m = pl["manipulability_rotations"]
    manip = np.zeros(V)
    if m > 0 and hasattr(solver, "solve"):
        sv, sr = _manipulability_picks(counts, m)
        if len(sv):
            best = np.zeros(len(sv))
            for s in range(0, len(sv), 512):
                res = solver.solve(make_transforms(Rs[sr[s:s + 512]], P[sv[s:s + 512]]))
                # up to _MANIP_SOLUTIONS solutions per pose, evenly spread over its valid ones
                ok = _accepted(res, ctx["accept"])
                n_valid = ok.sum(axis=1, keepdims=True)
                rank = np.cumsum(ok, axis=1) - 1
                step = np.maximum(1, -(-n_valid // _MANIP_SOLUTIONS))
                valid = ok & (rank % step == 0)
                pose, sol = np.nonzero(valid)
                if len(pose):
                    w = manipulability(arm.chain, res.q[pose, sol])
                    b = np.zeros(len(res.valid))
                    np.maximum.at(b, pose, w)
                    best[s:s + 512] = b
            sums = np.bincount(sv, weights=best, minlength=V)
            ns = np.bincount(sv, minlength=V)
            manip = np.where(ns > 0, sums / np.maximum(ns, 1), 0.0)
    # the reachable poses, voxel-major then rotation order
    rv, rr = np.nonzero(counts)
    stats = np.empty((len(rv), 8))
    stats[:, :3] = P[rv]
    stats[:, 3:7] = quats[rr]
    stats[:, 7] = counts[rv, rr]
    out = {"voxels": vox, "counts": counts, "manipulability": manip, "stats": stats,
           "ik_rotations": keep.sum(axis=1).astype(np.uint16), "n_ik": int(len(vi))}
    if ctx["accept"] is not None:   # the tables' summary for the store, so the driver need not build them
        if "accept_summary" not in ctx:
            ctx["accept_summary"] = ctx["accept"].summary()
        out["self_collision"] = ctx["accept_summary"]
    return out


def _manipulability_picks(counts: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Voxel and rotation indices ``(sv, sr)`` of up to ``m`` reachable rotations per voxel of
    ``counts (V, R)``, evenly spread over its reachable ones (``round(linspace(0, n - 1, min(m, n)))``
    of them, duplicates once), voxel then rotation order; without a loop over voxels."""
    vk, rk = np.nonzero(counts)                       # reachable pairs, voxel-major
    n = np.bincount(vk, minlength=len(counts))        # reachable rotations per voxel
    has = np.flatnonzero(n)
    if len(has) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nk = n[has]
    mk = np.minimum(m, nk)
    j = np.arange(m)[None, :]
    # linspace's arithmetic: step = (n - 1) / (num - 1), j * step, the last value exactly n - 1
    step = np.where(mk > 1, (nk - 1) / np.maximum(mk - 1, 1), 0.0)[:, None]
    pos = np.round(j * step).astype(np.int64)
    last = (j == (mk - 1)[:, None]) & (mk > 1)[:, None]   # linspace(a, b, 1) is [a]
    pos = np.where(last, (nk - 1)[:, None], pos)
    use = j < mk[:, None]
    use[:, 1:] &= pos[:, 1:] != pos[:, :-1]          # unique (the positions do not decrease)
    start = np.concatenate([[0], np.cumsum(n)])[has]
    idx = (start[:, None] + pos)[use]
    return vk[idx], rk[idx]


def merge(w: stores.StoreWriter, chunk: jobs.Chunk, arrays: dict, n_rotations: int) -> None:
    """Append one chunk's arrays to the store being built (in the driver)."""
    w.append("voxel_index", arrays["voxels"], units="1")
    w.append("voxel_counts", arrays["counts"], units="1", columns=[f"r{i}" for i in range(n_rotations)]
             if n_rotations <= 64 else None)
    w.append("voxel_manipulability", arrays["manipulability"], units="m^3 (Yoshikawa, mixed)")
    w.append("reachability_stats", arrays["stats"], units=STATS_UNITS, columns=STATS_COLUMNS)
    w.append("voxel_ik_rotations", arrays["ik_rotations"], units="1")
    w.mark_done(chunk.id)


# ----------------------------------------------------------------------------------------
# build
# ----------------------------------------------------------------------------------------
def build(config: ReachabilityConfig, out, *, robot=None, urdf=None, srdf=None, executor: str = "processes",
          workers: int | None = None, scheduler=None, resume: bool = False, progress: bool = True,
          solver_factory: str | None = None, ik_batch: int = 4096) -> BuildReport:
    """Build ``out`` (a ``.h5`` path, or a directory for ``reachability.<manip>.h5``).

    The report's counts: ``poses_total`` (in-sphere voxels x rotations), ``poses_ik`` (poses
    given to IK after pruning), ``poses_reachable`` (rows of ``reachability_stats``).

    ``robot`` (a loaded RobotModel) or ``urdf``/``srdf`` (default: the built-in CoCoA); the
    workers load the robot from ``urdf``/``srdf``, so pass those for a custom robot.
    ``solver_factory``: ``"module:function(arm, kind=, free_inc=)"`` returning a solver (tests).
    """
    t0 = time.perf_counter()
    robot, urdf, srdf = build_robot(config.manipulator, robot, urdf, srdf)
    arm = robot.manipulator(config.manipulator)
    store_path = store_file(out, lambda d: path(d, config.manipulator))
    grid = make_grid(arm, config.xyz_delta)
    prune = prune_geometry(arm)
    # fail early, in the driver, if the solver cannot be made for this arm
    solver = make_solver(arm, config.ik_kind, config.free_inc, solver_factory)
    extra = {k: v for k, v in robot.load_args.items() if k not in ("urdf", "srdf")} if hasattr(robot, "load_args") else {}
    chunks = plan(arm, config, urdf=urdf, srdf=srdf, solver_factory=solver_factory, ik_batch=ik_batch,
                  robot_options=extra)
    R = config.n_rotations
    cmd = stores.reachability.rebuild_command(config.manipulator, store_path.parent, xyz_delta=config.xyz_delta,
                                              rotation_level=config.rotation_level, robot=robot)
    w = stores.create(store_path, format=stores.reachability.FORMAT, format_version=stores.reachability.FORMAT_VERSION,
                      robot_hash=stores.reachability.kinematics_hash(arm), manipulator=config.manipulator,
                      config=asdict(config), generator_version=GENERATOR_VERSION, rebuild_command=cmd, resume=resume)
    tables = {}   # the self-collision summary the workers report (they built the tables)

    def merge_chunk(c, a):
        tables.setdefault("summary", a.get("self_collision"))
        merge(w, c, a, R)

    with w:
        rep = jobs.run(chunks, work, merge_chunk, executor=executor, workers=workers,
                       scheduler=scheduler, skip=w.done_chunks(), label=f"reachability {config.manipulator}",
                       unit="poses", progress=progress, preload=["cocoa_db.robot", "scipy.spatial.transform"])
        vox = w.read("voxel_index") if chunks else np.zeros(0, dtype=np.int64)
        counts = w.read("voxel_counts").astype(np.float64) if chunks else np.zeros((0, R))
        man = w.read("voxel_manipulability") if chunks else np.zeros(0)
        n_ik = int(w.read("voxel_ik_rotations").sum(dtype=np.int64)) if chunks else 0
        n_reach = int(np.count_nonzero(counts))
        K = grid.K
        reach = np.zeros(K ** 3)
        dens = np.zeros(K ** 3)
        mani = np.zeros(K ** 3)
        reach[vox] = (counts > 0).mean(axis=1) if len(vox) else 0
        dens[vox] = counts.mean(axis=1) if len(vox) else 0
        mani[vox] = man
        w.write("reachability", reach.reshape(K, K, K), units="1")
        w.write("density", dens.reshape(K, K, K), units="solutions per rotation")
        w.write("manipulability", mani.reshape(K, K, K), units="m^3 (Yoshikawa, mixed)")
        w.write("grid_origin", grid.origin, units="m", columns=None)
        w.write("grid_delta", np.float64(grid.delta), units="m")
        w.write("grid_shape", np.array([K, K, K], dtype=np.int64), units="1")
        w.write("rotations", hopf_rotation_grid(config.rotation_level), units="1", columns=["qx", "qy", "qz", "qw"])
        w.set_attr("frame", arm.base_frame)
        w.set_attr("tool_frame", arm.tool_frame)
        w.set_attr("grid", {"centre_m": grid.centre.tolist(), "radius_m": grid.radius, "K": K,
                            "in_sphere_voxels": in_sphere_count(grid), "ik_voxels": int(len(vox))})
        w.set_attr("prune", prune.summary())
        w.set_attr("reach_bound_m", reach_bound(arm))
        if config.self_collision:   # built here only when every chunk was merged by an earlier run
            w.set_attr("self_collision", tables.get("summary")
                       or arm_self_collision(robot, arm, config.self_collision_step).summary())
        w.set_attr("solver", {"kind": config.ik_kind, "class": type(solver).__name__,
                              "module": type(solver).__module__, "factory": solver_factory})
        poses_total = in_sphere_count(grid) * R
        w.set_attr("poses", {"in_sphere": poses_total, "ik": n_ik, "reachable": n_reach})
        w.set_attr("build", {"executor": executor, "workers": rep.workers, "seconds_this_run": time.perf_counter() - t0,
                             "resumed_chunks": rep.skipped})
        final = w.commit()
    counts = {"poses_total": poses_total, "poses_ik": n_ik, "poses_reachable": n_reach}
    return BuildReport(final, time.perf_counter() - t0, counts, rep)


__all__ = ["GENERATOR_VERSION", "ReachabilityConfig", "Grid", "PruneGeometry", "make_grid", "prune_geometry",
           "ik_voxels", "manipulability", "path", "plan", "work", "merge", "build", "count_solutions", "make_solver"]

"""The IK database (thesis Section 4.2): the solver chosen for a manipulator, its extracted
parameters, its free joint and increment, and IKTest statistics with OpenRAVE's definitions,
in the store :mod:`cocoa_db.stores.ik` (``ik.<manip>.h5``).

IKTest (OpenRAVE ``ikfastmodule`` DebugIK, see ``shared/reference/FACTS.md``):

* samples: the first at all zeros; then each joint uniform within its limits shrunk by 0.01%,
  except that with probability 0.2 it is set to -pi/2, 0 or pi/2 (clamped onto those limits);
* the solver is run with joint limits ignored, once with the free joint at the sampled value
  and once on the free-value grid;
* **wrong**: a returned solution whose FK is off by more than ``threshold`` (1e-6, in m for the
  position and rad for the rotation); **no solution**: nothing returned (free joint at the
  sampled value); **success**: no wrong solution and at least one correct one;
  **missing**: solutions were returned but the sampled configuration is not among them (every
  joint within ``threshold`` rad, angles compared modulo 2 pi).
* Where the sampled configuration lies on a self-motion (e.g. a straight elbow puts the upper-
  arm roll and the forearm roll on one line: only their sum is determined) a closed-form solver
  can return only one representative. Such a sample also counts as found when a returned
  solution reaches it along an exact self-motion: a straight line in joint space through the
  Jacobian's null space, checked by FK at the sampled end. ``missing`` uses this;
  ``missing_strict`` does not.
* **missing on the grid**: the sample with its free joint moved to the nearest grid value,
  solved on the grid; the same test.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cocoa_db import stores
from cocoa_db.errors import InvalidInput
from cocoa_db.generators.inputs import build_robot
from cocoa_db.generators.report import BuildReport
from cocoa_db.validate import check_choice, check_int, check_positive

GENERATOR_VERSION = "1"


@dataclass(frozen=True)
class IKBuildConfig:
    """What ``cocoa-db build ik`` does (stored as the store's ``config``)."""

    manipulator: str = "left_arm"   #: arm (SRDF group) whose solver is tested and stored
    kind: str = "auto"              #: "auto", "analytic" or "numeric"
    ik_type: str = "Transform6D"    #: IK type tested and stored
    #: free joint of a redundant arm (0-based); None: the solver's choice (CoCoA: the first, as the
    #: thesis; the Panda: the seventh, which leaves the closed-form family)
    free_index: int | None = None
    free_inc: float = 0.1           #: rad, free-joint grid spacing
    samples: int = 100_000          #: IKTest samples
    threshold: float = 1e-6         #: m and rad: wrong / found tolerance
    degenerate_probability: float = 0.2  #: probability a joint is set to -pi/2, 0 or pi/2
    seed: int = 0                   #: IKTest random seed
    chunk: int = 5000               #: samples per batch

    def __post_init__(self):
        if not isinstance(self.manipulator, str) or not self.manipulator:
            raise InvalidInput(f"manipulator must be a non-empty str, got {self.manipulator!r}")
        check_choice("kind", self.kind, ("auto", "analytic", "numeric"))
        check_choice("ik_type", self.ik_type, ("Transform6D", "Translation3D", "Rotation3D"))
        check_positive("free_inc", self.free_inc)
        check_positive("threshold", self.threshold)
        check_int("samples", self.samples, low=1)
        check_int("chunk", self.chunk, low=1)
        if not 0.0 <= float(self.degenerate_probability) <= 1.0:
            raise InvalidInput(f"degenerate_probability must lie in [0, 1], got {self.degenerate_probability!r}")
        if self.free_index is not None:
            check_int("free_index", self.free_index, low=0)


@dataclass
class IKTestStats:
    """IKTest outcome rates (fractions of ``samples``) and timings."""

    samples: int
    solver: str
    ik_type: str
    free_index: int | None
    free_inc: float
    success: float              #: no wrong solution and >= 1 correct one (free joint at the sampled value)
    wrong: float                #: >= 1 returned solution off by more than the threshold (either run)
    no_solution: float          #: nothing returned with the free joint at the sampled value
    missing: float              #: solutions returned, sampled configuration not among them (self-motion aware)
    missing_strict: float       #: the same, comparing joint values only
    no_solution_grid: float     #: nothing returned on the free grid (sample moved onto the grid)
    missing_grid: float         #: sample moved onto the nearest grid value, not found on the grid
    missing_grid_strict: float
    solutions_per_pose: float   #: mean number of solutions, free joint at the sampled value
    solutions_per_pose_grid: float  #: mean number over the grid
    us_per_pose: float          #: solve time per pose, free joint at the sampled value, microseconds
    us_per_pose_grid: float     #: solve time per pose over all grid values, microseconds
    max_error: float            #: largest FK error of any returned solution (m or rad)
    threshold: float
    grid_size: int

    def to_dict(self) -> dict:
        return asdict(self)


def sample_configurations(lower, upper, n: int, rng: np.random.Generator, p_degenerate: float = 0.2) -> np.ndarray:
    """IKTest samples ``(n, dof)``: row 0 all zeros; then uniform in the limits shrunk by 0.01%,
    each joint replaced with probability ``p_degenerate`` by -pi/2, 0 or pi/2 clamped onto them."""
    lo = np.where(np.isfinite(lower), lower, -math.pi)
    hi = np.where(np.isfinite(upper), upper, math.pi)
    lo_s = lo * 0.9999 + 0.0001 * hi
    hi_s = lo * 0.0001 + 0.9999 * hi
    q = rng.uniform(lo_s, hi_s, size=(n, len(lo)))
    special = rng.random((n, len(lo))) < p_degenerate
    value = np.array([-math.pi / 2, 0.0, math.pi / 2])[rng.integers(0, 3, size=(n, len(lo)))]
    value = np.clip(value, lo_s, hi_s)
    q = np.where(special, value, q)
    q[0] = np.clip(0.0, lo_s, hi_s)
    return q


def rotation_errors(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) between rotations, accurate near 0: ``2 asin(|Ra - Rb|_F / sqrt(8))``."""
    d = np.sqrt(np.sum((Ra - Rb) ** 2, axis=(-2, -1)))
    return 2.0 * np.arcsin(np.clip(d / math.sqrt(8.0), 0.0, 1.0))


def target_errors(ik_type: str, Ts_a: np.ndarray, Ts_b: np.ndarray) -> np.ndarray:
    """FK error for an IK type: position (m) and/or rotation (rad), the larger of the two."""
    ep = np.linalg.norm(Ts_a[..., :3, 3] - Ts_b[..., :3, 3], axis=-1)
    er = rotation_errors(Ts_a[..., :3, :3], Ts_b[..., :3, :3])
    if ik_type == "Translation3D":
        return ep
    if ik_type == "Rotation3D":
        return er
    return np.maximum(ep, er)


def joint_distances(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Largest joint difference (rad), modulo 2 pi."""
    d = np.mod(qa - qb + math.pi, 2 * math.pi) - math.pi
    return np.abs(d).max(axis=-1)


def _kinematics(arm):
    from cocoa_db.ik.numeric import ChainKinematics

    return ChainKinematics(arm.chain)


def fk_transforms(arm, q: np.ndarray) -> np.ndarray:
    """FK ``(M, 4, 4)`` of flat configurations ``(M, n)`` (the chain's batched FK, equal to
    ``arm.fk`` to 1e-15 and about 3x faster)."""
    kin = _kinematics(arm)
    T = np.zeros((len(q), 4, 4))
    T[:, 3, 3] = 1.0
    for s in range(0, len(q), 65536):   # blocks that stay in cache
        R, p, _ = kin.fk_jacobian(q[s:s + 65536], want_jacobian=False)
        T[s:s + 65536, :3, :3] = R
        T[s:s + 65536, :3, 3] = p
    return T


def reached_by_self_motion(arm, ik_type: str, q_sol: np.ndarray, q_target: np.ndarray, T: np.ndarray,
                           fixed: list, threshold: float) -> np.ndarray:
    """``(M,)`` bool: ``q_target[k]`` lies on a straight self-motion through ``q_sol[k]``: a line
    in the null space of the Jacobian (columns ``fixed`` held) along which FK keeps ``T[k]``
    (checked by FK at 9 points of the line), ending within ``threshold`` of ``q_target[k]``."""
    M, n = q_sol.shape
    if M == 0:
        return np.zeros(0, dtype=bool)
    rows = {"Transform6D": slice(0, 6), "Translation3D": slice(0, 3), "Rotation3D": slice(3, 6)}[ik_type]
    free = [j for j in range(n) if j not in fixed]
    J = _kinematics(arm).fk_jacobian(q_sol)[2][:, rows][:, :, free]
    _, sv, Vt = np.linalg.svd(J, full_matrices=True)
    k = len(free)
    n_sig = np.sum(sv > 1e-7 * np.maximum(sv[:, :1], 1e-12), axis=1)
    null = np.arange(k)[None, :] >= n_sig[:, None]             # (M, k): rows of Vt in the null space
    d = np.mod(q_target - q_sol + math.pi, 2 * math.pi) - math.pi
    ok = np.all(np.abs(d[:, fixed]) <= threshold, axis=1) if fixed else np.ones(M, dtype=bool)
    # joints equal modulo 2 pi: try the differences d + 2 pi s on the joints the null space moves
    moved = np.abs(np.einsum("mr,mrk->mk", null.astype(float), np.abs(Vt))) > 1e-6   # (M, k)
    support = np.flatnonzero(moved.any(axis=0))[:4]
    if len(support):
        shifts = np.array(np.meshgrid(*[[-1, 0, 1]] * len(support), indexing="ij")).reshape(len(support), -1).T
    else:   # no null space at these solutions (a 7-joint arm with its free joint held): no shift to try
        shifts = np.zeros((1, 0), dtype=int)
    best = np.full(M, np.inf)
    step = np.zeros((M, n))
    for sh in shifts:
        df = d[:, free].copy()
        df[:, support] += 2 * math.pi * sh
        coef = np.einsum("mrk,mk->mr", Vt, df) * null
        st = np.zeros((M, n))
        st[:, free] = np.einsum("mr,mrk->mk", coef, Vt)
        dist = joint_distances(q_sol + st, q_target)
        better = dist < best
        best = np.where(better, dist, best)
        step[better] = st[better]
    ok &= null.any(axis=1) & (best <= threshold)
    ts = np.linspace(0.0, 1.0, 9)
    line = q_sol[:, None] + ts[None, :, None] * step[:, None]
    Ts = fk_transforms(arm, line.reshape(-1, n)).reshape(M, len(ts), 4, 4)
    ok &= np.all(target_errors(ik_type, Ts, T[:, None]) <= threshold, axis=1)
    return ok


def _check(arm, ik_type, res, T, q_true, threshold, fixed):
    """Per sample: any wrong, any correct, found strictly, found allowing self-motions; max error."""
    N = len(T)
    z = np.zeros(N, dtype=bool)
    si, sj = np.nonzero(res.valid)
    if len(si) == 0:
        return z, z.copy(), z.copy(), z.copy(), 0.0
    qf = res.q[si, sj]
    err = target_errors(ik_type, fk_transforms(arm, qf), T[si])
    bad = err > threshold
    wrong = np.bincount(si[bad], minlength=N) > 0
    correct = np.bincount(si[~bad], minlength=N) > 0
    near = (joint_distances(qf, q_true[si]) <= threshold) & ~bad
    strict = np.bincount(si[near], minlength=N) > 0
    found = strict.copy()
    look = (~strict & correct)[si] & ~bad
    if np.any(look):
        idx = np.flatnonzero(look)
        hit = reached_by_self_motion(arm, ik_type, qf[idx], q_true[si[idx]], T[si[idx]], fixed, threshold)
        found[si[idx[hit]]] = True
    return wrong, correct, strict, found, float(err.max())


def run_iktest(arm, config: IKBuildConfig | None = None, progress: bool = True) -> IKTestStats:
    """IKTest of ``arm``'s solver (``config.kind``) on ``config.samples`` samples."""
    from cocoa_db.ik import make_solver

    cfg = config or IKBuildConfig()
    opts = {"ik_type": cfg.ik_type, "check_limits": False, "free_index": cfg.free_index if arm.dof > 6 else None,
            "free_inc": cfg.free_inc}
    solver = make_solver(arm, kind=cfg.kind, **opts)
    f = solver.free_index if solver.kind == "analytic" else cfg.free_index
    if solver.kind == "numeric" and (arm.dof <= 6 or f is None or f >= arm.dof):
        f = None   # no redundancy to hold a joint for
    rng = np.random.default_rng(cfg.seed)
    q_all = sample_configurations(arm.lower, arm.upper, cfg.samples, rng, cfg.degenerate_probability)
    if f is not None:
        grid = solver.free_grid(cfg.free_inc)
    else:
        grid = np.zeros(1)
    fixed_given = {"Transform6D": [], "Translation3D": list(range(arm.dof - 3, arm.dof)),
                   "Rotation3D": list(range(arm.dof - 3))}[cfg.ik_type]
    # joints the solver takes from q_ref (Translation3D: wrist; Rotation3D: the joints before it)
    fixed = sorted(set(fixed_given + ([f] if f is not None else [])))
    grid_test = solver.kind == "analytic"   # a numeric solver on 63 free values per sample is a benchmark, not a test
    tot = {k: 0 for k in ("wrong", "success", "nosol", "missing", "missing_strict", "nosol_g", "missing_g",
                          "missing_g_strict", "nsol", "nsol_g")}
    t_free = t_grid = 0.0
    max_err = 0.0
    t0 = time.perf_counter()
    for start in range(0, cfg.samples, cfg.chunk):
        q = q_all[start:start + cfg.chunk]
        T = arm.fk(q)
        qref = q if cfg.ik_type != "Transform6D" else None
        fv = q[:, [f]] if f is not None else None
        t = time.perf_counter()
        res = solver.solve(T, free_values=fv, q_ref=qref)
        t_free += time.perf_counter() - t
        wrong, correct, strict, found, me = _check(arm, cfg.ik_type, res, T, q, cfg.threshold, fixed)
        max_err = max(max_err, me)
        has = res.found
        tot["wrong"] += int(np.sum(wrong))
        tot["success"] += int(np.sum(~wrong & correct))
        tot["nosol"] += int(np.sum(~has))
        tot["missing"] += int(np.sum(has & ~found))
        tot["missing_strict"] += int(np.sum(has & ~strict))
        tot["nsol"] += int(res.valid.sum())
        if grid_test:
            t_grid, max_err = _grid_part(arm, solver, cfg, q, f, grid, qref, fixed, tot, wrong, correct, t_grid, max_err)
        if progress:
            done = min(start + cfg.chunk, cfg.samples)
            el = time.perf_counter() - t0
            rate = done / el if el > 0 else 0.0
            eta = (cfg.samples - done) / rate if rate > 0 else 0.0
            print(f"\riktest {arm.name}: {done}/{cfg.samples} samples, {rate:.0f}/s, ETA {eta:.0f} s",
                  end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    n = cfg.samples
    g = (lambda k: tot[k] / n) if grid_test else (lambda k: None)
    return IKTestStats(
        samples=n, solver=solver.kind, ik_type=cfg.ik_type, free_index=f, free_inc=cfg.free_inc,
        success=tot["success"] / n, wrong=tot["wrong"] / n, no_solution=tot["nosol"] / n,
        missing=tot["missing"] / n, missing_strict=tot["missing_strict"] / n,
        no_solution_grid=g("nosol_g"), missing_grid=g("missing_g"), missing_grid_strict=g("missing_g_strict"),
        solutions_per_pose=tot["nsol"] / n, solutions_per_pose_grid=g("nsol_g"),
        us_per_pose=1e6 * t_free / n, us_per_pose_grid=(1e6 * t_grid / n) if grid_test else None,
        max_error=max_err, threshold=cfg.threshold, grid_size=len(grid))


def _grid_part(arm, solver, cfg, q, f, grid, qref, fixed, tot, wrong, correct, t_grid, max_err):
    """The grid half of IKTest: the sample moved onto the nearest grid value, solved on the grid.
    A wrong solution here also un-counts the sample's success."""
    qg = q.copy()
    if f is not None:
        k = np.argmin(np.abs(np.mod(q[:, [f]] - grid[None] + math.pi, 2 * math.pi) - math.pi), axis=1)
        qg[:, f] = grid[k]
    Tg = arm.fk(qg)
    t = time.perf_counter()
    res_g = solver.solve(Tg, free_values=grid if f is not None else None, q_ref=qg if qref is not None else None)
    t_grid += time.perf_counter() - t
    wrong_g, correct_g, strict_g, found_g, me = _check(arm, cfg.ik_type, res_g, Tg, qg, cfg.threshold, fixed)
    max_err = max(max_err, me)
    has_g = res_g.found
    tot["wrong"] += int(np.sum(wrong_g & ~wrong))
    tot["success"] -= int(np.sum(wrong_g & ~wrong & correct))
    tot["nosol_g"] += int(np.sum(~has_g))
    tot["missing_g"] += int(np.sum(has_g & ~found_g))
    tot["missing_g_strict"] += int(np.sum(has_g & ~strict_g))
    tot["nsol_g"] += int(res_g.valid.sum())
    return t_grid, max_err


# ----- the store -----------------------------------------------------------------------------
def path(db_dir, manipulator: str) -> Path:
    """Where :func:`build` writes the IK database of ``manipulator`` (:func:`cocoa_db.stores.ik.path`)."""
    return stores.ik.path(db_dir, manipulator)


def build(config: IKBuildConfig, out, *, robot=None, urdf=None, srdf=None, progress: bool = True) -> BuildReport:
    """Run IKTest of ``config.manipulator`` and write ``ik.<manip>.h5`` in the directory ``out``.

    ``robot`` (a loaded RobotModel) or ``urdf``/``srdf`` (default: the built-in CoCoA). IKTest
    runs in the driver (its timings are per-pose solve times), so there is no executor. The
    report's ``details`` are the :class:`IKTestStats`.
    """
    from cocoa_db.ik import make_solver

    t0 = time.perf_counter()
    robot, _, _ = build_robot(config.manipulator, robot, urdf, srdf)
    arm = robot.manipulator(config.manipulator)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    solver = make_solver(arm, kind=config.kind, ik_type=config.ik_type, free_inc=config.free_inc,
                         free_index=config.free_index if arm.dof > 6 else None)
    stats = run_iktest(arm, config, progress=progress)
    w = stores.create(path(out, arm.name), format=stores.ik.FORMAT, format_version=stores.ik.FORMAT_VERSION,
                      robot_hash=stores.ik.kinematics_hash(arm), manipulator=arm.name, config=asdict(config),
                      generator_version=GENERATOR_VERSION,
                      rebuild_command=_with_robot(stores.ik.rebuild_command(arm.name, out), robot))
    with w:
        w.set_attr("solver", solver.kind)
        w.set_attr("structure", solver.structure.summary() if solver.kind == "analytic" else None)
        w.set_attr("iktest", stats.to_dict())
        w.set_attr("joint_names", list(arm.joint_names))
        grid = solver.free_grid(config.free_inc) if solver.kind == "analytic" or solver.free_index is not None else np.zeros(0)
        w.write("free_grid", np.asarray(grid, dtype=float), units="rad")
        w.write("joint_limits", np.stack([arm.lower, arm.upper], axis=1), units="rad", columns=["lower", "upper"])
        final = w.commit()
    return BuildReport(Path(final), time.perf_counter() - t0, {"samples": stats.samples}, None, stats)


def _with_robot(command: str, robot) -> str:
    """``command`` with the options that name ``robot`` (none for the built-in CoCoA)."""
    extra = robot.cli_args()
    return f"{command} {extra}" if extra else command


__all__ = ["GENERATOR_VERSION", "IKBuildConfig", "IKTestStats", "run_iktest", "sample_configurations",
           "rotation_errors", "target_errors", "joint_distances", "fk_transforms", "reached_by_self_motion", "path",
           "build"]

"""Numeric IK for any serial chain: batched damped least squares with adaptive damping
(Levenberg-Marquardt in Sugihara's form), many random seeds per target, joint limits kept
by projection after every step.

All targets and seeds of a chunk iterate together as one numpy batch; FK and the geometric
Jacobian come from the manipulator's :class:`~cocoa_db.robot.loader.Chain` (the same numbers
pinocchio computes, without a Python loop over configurations). A run that converges to
``tol`` is recorded and leaves the batch; a target that got ``max_solutions`` distinct
solutions stops; the others get fresh seeds, up to ``max_rounds`` rounds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.ik.result import IK_TYPES, IKResult, SolverBase, centred_grid, check_targets, pack_solutions
from cocoa_db.validate import check_array, check_choice, check_int, check_positive


@dataclass(frozen=True)
class NumericConfig:
    """Options of :class:`NumericIK`."""

    ik_type: str = "Transform6D"    #: "Transform6D", "Translation3D" or "Rotation3D"
    seeds: int = 4                  #: random seeds per target in the first round
    max_rounds: int = 10            #: rounds of fresh seeds (doubling, up to 16 x seeds) for targets still unsolved
    max_iterations: int = 50        #: iterations per round
    tol: float = 1e-9               #: m and rad: convergence (well below IKTest's 1e-6)
    damping: float = 0.05           #: weight of |e|^2 in the damping term (1/m^2)
    min_damping: float = 1e-9       #: damping floor
    max_step: float = 0.4           #: rad (or m), largest joint change per iteration
    max_solutions: int = 1          #: stop a target after this many distinct solutions
    distinct_tol: float = 1e-4      #: rad: solutions closer than this are one solution
    check_limits: bool = True       #: keep joints within limits (projection); False ignores limits
    free_index: int | None = None   #: joint held at ``free_values`` when they are given to solve()
    free_inc: float = 0.1           #: rad, spacing of free_grid() (for a like-for-like comparison)
    chunk_poses: int = 4096         #: targets per batch
    seed: int = 0                   #: random seed of the seeds
    time_budget: float = 0.02       #: s, solve_one (Transform6D, no free value): restarts of the single-pose loop, then the batched rounds
    restarts: int = 256             #: solve_one: most seeds tried within the time budget

    def __post_init__(self):
        check_choice("ik_type", self.ik_type, IK_TYPES)
        for name in ("seeds", "max_rounds", "max_iterations", "max_solutions", "chunk_poses"):
            check_int(name, getattr(self, name), low=1)
        for name in ("tol", "damping", "max_step", "distinct_tol", "free_inc"):
            check_positive(name, getattr(self, name))
        check_positive("min_damping", self.min_damping, strict=False)
        check_positive("time_budget", self.time_budget)
        check_int("restarts", self.restarts, low=1)
        if self.free_index is not None:
            check_int("free_index", self.free_index)
        check_int("seed", self.seed)


def rotation_logs(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(M, 3)`` of rotations ``(M, 3, 3)`` (stable at 0 and at pi)."""
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cos = np.clip((tr - 1.0) * 0.5, -1.0, 1.0)
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.linalg.norm(w, axis=1)
    theta = np.arctan2(sin, cos)
    factor = np.where(sin > 1e-12, theta / np.where(sin > 1e-12, sin, 1.0), 1.0)
    out = w * factor[:, None]
    big = cos < 0.0
    if np.any(big):
        Rb, cb, wb, tb = R[big], cos[big], w[big], theta[big]
        S = 0.5 * (Rb + np.swapaxes(Rb, 1, 2)) - cb[:, None, None] * np.eye(3)
        d = np.stack([S[:, 0, 0], S[:, 1, 1], S[:, 2, 2]], axis=1)
        j = np.argmax(d, axis=1)
        col = S[np.arange(len(j)), :, j]
        axis = col / np.maximum(np.linalg.norm(col, axis=1), 1e-300)[:, None]
        sign = np.where(np.einsum("ij,ij->i", axis, wb) < 0, -1.0, 1.0)
        out[big] = axis * (sign * tb)[:, None]
    return out


class ChainKinematics:
    """Batched FK and geometric Jacobian of a :class:`Chain` (numpy, no per-configuration loop)."""

    def __init__(self, chain):
        self.chain = chain
        self.n = chain.n
        self.PR = [np.ascontiguousarray(T[:3, :3]) for T in chain.T_parent_joint]
        self.Pt = [T[:3, 3].copy() for T in chain.T_parent_joint]
        self.axes = [np.asarray(a, dtype=float) for a in chain.axes]
        self.K = [np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]) for a in self.axes]
        self.prismatic = np.asarray(chain.prismatic, dtype=bool)
        self.TR = chain.T_last_tool[:3, :3].copy()
        self.Tt = chain.T_last_tool[:3, 3].copy()

    @staticmethod
    def _mul(R: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``R (M, 3, 3) @ C (3, 3)`` (numpy's stacked loop: one big BLAS call stalls for
        ~0.2 s when other processes load the cores and BLAS threads wait for each other)."""
        return np.matmul(R, C)

    def fk_jacobian(self, q: np.ndarray, want_jacobian: bool = True):
        """Tool rotation ``(M, 3, 3)``, position ``(M, 3)`` and Jacobian ``(M, 6, n)``
        (rows: linear velocity of the tool point, then angular velocity, in the base frame)."""
        M = q.shape[0]
        R = np.broadcast_to(np.eye(3), (M, 3, 3))
        p = np.zeros((M, 3))
        zs, os = [], []
        for i in range(self.n):
            p = p + R @ self.Pt[i] if np.any(self.Pt[i]) else p
            R = self._mul(R, self.PR[i]) if not np.array_equal(self.PR[i], np.eye(3)) else R
            a = self.axes[i]
            z = R @ a
            zs.append(z)
            os.append(p)
            if self.prismatic[i]:
                p = p + z * q[:, i, None]
            else:
                c = np.cos(q[:, i])[:, None, None]
                s = np.sin(q[:, i])[:, None, None]
                RK = self._mul(R, self.K[i])
                R = c * R + s * RK + (1.0 - c) * (z[:, :, None] * a[None, None, :])
        p_tool = p + R @ self.Tt
        R_tool = self._mul(R, self.TR)
        if not want_jacobian:
            return R_tool, p_tool, None
        J = np.empty((M, 6, self.n))
        for i in range(self.n):
            z = zs[i]
            if self.prismatic[i]:
                J[:, :3, i] = z
                J[:, 3:, i] = 0.0
            else:
                J[:, :3, i] = np.cross(z, p_tool - os[i])
                J[:, 3:, i] = z
        return R_tool, p_tool, J


class PinocchioChain:
    """The manipulator's chain alone as a pinocchio model (the loader's placements, axes and
    tool frame), for single calls: FK and the frame Jacobian in pinocchio's C++ per iteration,
    instead of a numpy batch whose per-call overhead dominates one pose."""

    def __init__(self, chain):
        import pinocchio as pin

        self.pin = pin
        model = pin.Model()
        parent = 0
        for i in range(chain.n):
            axis = np.asarray(chain.axes[i], dtype=float)
            jm = pin.JointModelPrismaticUnaligned(axis) if chain.prismatic[i] else pin.JointModelRevoluteUnaligned(axis)
            T = np.asarray(chain.T_parent_joint[i], dtype=float)
            parent = model.addJoint(parent, jm, pin.SE3(T[:3, :3], T[:3, 3]), f"joint_{i}")
        Tt = np.asarray(chain.T_last_tool, dtype=float)
        self.frame = model.addFrame(pin.Frame("tool", parent, pin.SE3(Tt[:3, :3], Tt[:3, 3]), pin.FrameType.OP_FRAME))
        self.model, self.data = model, model.createData()

    def fk_jacobian(self, q: np.ndarray):
        """Tool rotation ``(3, 3)``, position ``(3,)`` and Jacobian ``(6, n)`` (linear velocity of
        the tool point, angular velocity, base frame) at ``q (n,)``."""
        pin, m, d = self.pin, self.model, self.data
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacement(m, d, self.frame)
        J = pin.getFrameJacobian(m, d, self.frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        oMf = d.oMf[self.frame]
        return oMf.rotation, oMf.translation, J


class NumericIK(SolverBase):
    """Batched multi-seed damped-least-squares IK for any chain (see the module docstring).

    Same interface as :class:`~cocoa_db.ik.analytic.AnalyticIK`: ``solve``, ``solve_one``,
    ``count_solutions``. Solutions are found, not enumerated: ``count_solutions`` counts what
    the seeds found (at most ``max_solutions`` per target and free value).
    """

    kind = "numeric"

    def __init__(self, manipulator, config: NumericConfig | None = None):
        self.manipulator = manipulator
        self.config = config or NumericConfig()
        self.n = manipulator.dof
        self.kin = ChainKinematics(manipulator.chain)
        self.lower = np.asarray(manipulator.lower, dtype=float)
        self.upper = np.asarray(manipulator.upper, dtype=float)
        self._lo = np.where(np.isfinite(self.lower), self.lower, -math.pi)
        self._hi = np.where(np.isfinite(self.upper), self.upper, math.pi)
        f = self.config.free_index
        if f is not None and not 0 <= f < self.n:
            raise InvalidInput(f"free_index must be in [0, {self.n - 1}] or None, got {f}")
        self.free_index = f
        t = self.config.ik_type
        self._rows = {"Transform6D": slice(0, 6), "Translation3D": slice(0, 3), "Rotation3D": slice(3, 6)}[t]

    @property
    def ik_type(self) -> str:
        return self.config.ik_type

    def _lean_one(self, T_base_tool, free_values, q_ref):
        """One Transform6D pose, no free value: damped least squares with pinocchio's FK and
        Jacobian per iteration, warm-started at ``q_ref`` (else the middle of the limits), then
        seeded random restarts until a solution or ``time_budget``; None (the batched solver)
        for other calls and for a pose not solved within the budget."""
        from cocoa_db.ik.lean import rigid_floats

        cfg = self.config
        if self.ik_type != "Transform6D" or free_values is not None or cfg.max_solutions != 1:
            return None
        if rigid_floats(T_base_tool) is None:
            return None
        q0 = (self._lo + self._hi) / 2 if q_ref is None else np.clip(check_array("q_ref", q_ref, (self.n,)), self._lo, self._hi)
        if getattr(self, "_pin", None) is None:
            self._pin = PinocchioChain(self.manipulator.chain)
        rng = np.random.default_rng(cfg.seed)
        deadline = time.perf_counter() + cfg.time_budget
        Rt, pt = T_base_tool[:3, :3], T_base_tool[:3, 3]
        for k in range(cfg.restarts):
            q = q0 if k == 0 else rng.uniform(self._lo, self._hi)
            q = self._descend(q, Rt, pt, deadline)
            if q is not None:
                return q[None]
            if time.perf_counter() > deadline:
                break
        return None   # the batched rounds (up to 16 x seeds each) get the hard poses

    def _descend(self, q, Rt, pt, deadline):
        """One seed's damped-least-squares run (as the batched iteration); q or None."""
        cfg = self.config
        pin = self._pin.pin
        from scipy.linalg.lapack import dposv   # Cholesky solve of J J^T + lam I: less overhead than np.linalg.solve

        e = np.empty(6)
        lim = cfg.check_limits
        err_before = np.inf
        for it in range(cfg.max_iterations + 1):
            R, p, J = self._pin.fk_jacobian(q)
            e[:3] = pt - p
            e[3:] = pin.log3(Rt @ R.T)
            err = np.abs(e).max()
            if err <= cfg.tol:
                return q if lim else np.mod(q + math.pi, 2 * math.pi) - math.pi
            if it == cfg.max_iterations:
                return None
            if it % 8 == 7:   # stuck (a limit, a local minimum): a new seed is cheaper than more steps
                if err > 0.5 * err_before or time.perf_counter() > deadline:
                    return None
                err_before = err
            lam = cfg.damping * float(e @ e) + cfg.min_damping
            A = J @ J.T
            A.flat[::7] += lam
            dq = J.T @ dposv(A, e, overwrite_a=1)[1]
            big = np.abs(dq).max()
            if big > cfg.max_step:
                dq *= cfg.max_step / big
            q = q + dq
            if lim:
                q = np.clip(q, self._lo, self._hi)
        return None

    def free_grid(self, free_inc: float | None = None) -> np.ndarray:
        """Free-joint values ``(F,)`` as :meth:`AnalyticIK.free_grid` (needs ``free_index``)."""
        if self.free_index is None:
            raise InvalidInput("free_grid needs free_index (this numeric solver has no free joint)")
        inc = self.config.free_inc if free_inc is None else check_positive("free_inc", free_inc)
        return centred_grid(self.lower[self.free_index], self.upper[self.free_index], inc)

    # ----- public API ------------------------------------------------------------------------
    def solve(self, Ts_base_tool, free_values=None, q_ref=None) -> IKResult:
        """Solutions for ``Ts_base_tool (N, 4, 4)`` (Translation3D also ``(N, 3)``, Rotation3D
        ``(N, 3, 3)``). ``q_ref (n,)`` or ``(N, n)`` is the first seed of every target.
        ``free_values`` ``(F,)`` or ``(N, F)`` (needs ``free_index``): one problem per free
        value with that joint held. Returns :class:`IKResult` ``q (N, S, n)``, ``valid (N, S)``."""
        T = check_targets(self.ik_type, Ts_base_tool)
        N = len(T)
        qr = self._check_q_ref(q_ref, N)
        fv = None
        if free_values is not None:
            if self.free_index is None:
                raise InvalidInput("free_values need free_index: make the solver with free_index=<joint>")
            fv = check_array("free_values", free_values, None)
            if fv.ndim == 0:
                fv = fv[None]
            if fv.ndim == 1:
                fv = np.broadcast_to(fv, (N, len(fv)))
            if fv.ndim != 2 or fv.shape[0] != N or fv.shape[1] == 0:
                raise InvalidInput(f"free_values must have shape (F,) or (N={N}, F), got {fv.shape}")
        F = 1 if fv is None else fv.shape[1]
        # problems: (pose, free value)
        prob_pose = np.repeat(np.arange(N), F)
        prob_free = None if fv is None else fv.reshape(-1)
        rng = np.random.default_rng(self.config.seed)
        parts = []
        c = max(1, self.config.chunk_poses)
        for s in range(0, len(prob_pose), c):
            sl = slice(s, min(s + c, len(prob_pose)))
            pp = prob_pose[sl]
            pf = None if prob_free is None else prob_free[sl]
            idx, q = self._solve_problems(T[pp], pf, None if qr is None else qr[pp], rng)
            parts.append((pp[idx], q, np.zeros(len(idx)) if pf is None else pf[idx]))
        pose = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, int)
        q = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, self.n))
        fvals = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
        order = np.argsort(pose, kind="stable")
        pose, q, fvals = pose[order], q[order], fvals[order]
        Q, Vd, Fv, Sg = pack_solutions(N, pose, q, fvals, np.zeros(len(pose), bool), self.n)
        grid = np.zeros((N, 0)) if fv is None else fv
        return IKResult(Q, Vd, Fv, Sg, None if fv is None else self.free_index, grid, self.ik_type, self.kind)

    def count_solutions(self, Ts_base_tool, free_values=None, q_ref=None, accept=None) -> np.ndarray:
        """``(N,)`` number of solutions found, ``solve(...).valid.sum(-1)``; with ``accept``
        (``q (M, n) -> (M,) bool``) only those it accepts."""
        res = self.solve(Ts_base_tool, free_values, q_ref)
        if accept is None:
            return res.valid.sum(-1)
        pose, sol = np.nonzero(res.valid)
        ok = np.asarray(accept(res.q[pose, sol]), dtype=bool)
        return np.bincount(pose[ok], minlength=len(res.valid))

    # ----- the batch iteration ---------------------------------------------------------------
    def _errors(self, R, p, Rt, pt):
        e = np.empty((len(p), 6))
        e[:, :3] = pt - p
        e[:, 3:] = rotation_logs(Rt @ np.swapaxes(R, 1, 2))
        return e

    def _solve_problems(self, T, free, qref, rng):
        """Solve problems ``T (P, 4, 4)`` (free joint held at ``free (P,)`` if given).
        Returns ``(problem_index (K,), q (K, n))`` of the distinct solutions found."""
        cfg = self.config
        n = self.n
        P = len(T)
        rows = self._rows
        lo, hi = self._lo, self._hi
        lim = cfg.check_limits
        mask = np.ones(n)
        fidx = self.free_index if free is not None else None
        if fidx is not None:
            mask[fidx] = 0.0
        n_found = np.zeros(P, dtype=np.int64)
        found_idx, found_q = [], []
        for rnd in range(cfg.max_rounds):
            todo = np.flatnonzero(n_found < cfg.max_solutions)
            if len(todo) == 0:
                break
            k_seeds = cfg.seeds * 2 ** min(rnd, 4)    # targets still unsolved get more seeds
            run_prob = np.repeat(todo, k_seeds)
            q = rng.uniform(lo, hi, size=(len(run_prob), n))
            if rnd == 0:
                first = np.arange(0, len(run_prob), k_seeds)
                q[first] = np.clip(qref[todo], lo, hi) if qref is not None else (lo + hi) / 2
            if fidx is not None:
                q[:, fidx] = free[run_prob]
            Rt, pt = T[run_prob, :3, :3], T[run_prob, :3, 3]
            for it in range(cfg.max_iterations + 1):
                R, p, J = self.kin.fk_jacobian(q)
                e = self._errors(R, p, Rt, pt)[:, rows]
                err = np.abs(e).max(axis=1)
                conv = err <= cfg.tol
                if np.any(conv):
                    found_idx.append(run_prob[conv])
                    found_q.append(q[conv].copy())
                    if cfg.max_solutions == 1:
                        n_found[run_prob[conv]] = 1
                    else:
                        np.add.at(n_found, run_prob[conv], 1)
                alive = ~conv & (n_found[run_prob] < cfg.max_solutions)
                if it == cfg.max_iterations or not np.any(alive):
                    break
                if not alive.all():
                    run_prob, q, e, J = run_prob[alive], q[alive], e[alive], J[alive]
                    Rt, pt = Rt[alive], pt[alive]
                J = J[:, rows] * mask
                lam = cfg.damping * np.einsum("ij,ij->i", e, e) + cfg.min_damping
                A = J @ np.swapaxes(J, 1, 2)
                m = A.shape[1]
                A[:, np.arange(m), np.arange(m)] += lam[:, None]
                dq = np.einsum("rji,rj->ri", J, np.linalg.solve(A, e[..., None])[..., 0])
                big = np.abs(dq).max(axis=1)
                scale = np.where(big > cfg.max_step, cfg.max_step / np.maximum(big, 1e-300), 1.0)
                q = q + dq * scale[:, None]
                if lim:
                    q = np.clip(q, lo, hi)
        if not found_idx:
            return np.zeros(0, dtype=np.int64), np.zeros((0, n))
        idx = np.concatenate(found_idx)
        qs = np.concatenate(found_q)
        if not lim:
            qs = np.mod(qs + math.pi, 2 * math.pi) - math.pi
        return self._distinct(idx, qs, cfg.max_solutions, cfg.distinct_tol)

    @staticmethod
    def _distinct(idx, qs, max_solutions, tol):
        order = np.argsort(idx, kind="stable")
        idx, qs = idx[order], qs[order]
        if max_solutions == 1:
            first = np.concatenate([[True], idx[1:] != idx[:-1]])
            return idx[first], qs[first]
        keep = []
        start = 0
        while start < len(idx):
            stop = start
            while stop < len(idx) and idx[stop] == idx[start]:
                stop += 1
            kept = []
            for k in range(start, stop):
                d = np.abs(np.mod(qs[k] - qs[kept] + math.pi, 2 * math.pi) - math.pi).max(axis=1) if kept else None
                if d is None or np.all(d > tol):
                    kept.append(k)
                if len(kept) >= max_solutions:
                    break
            keep += kept
            start = stop
        keep = np.array(keep, dtype=np.int64)
        return idx[keep], qs[keep]

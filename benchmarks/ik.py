"""IK benchmark (issue 3): analytic, numeric and pinocchio's documented CLIK loop on the same
reachable poses (FK of random configurations within the joint limits).

    .venv/bin/python benchmarks/ik.py                 # 10,000 poses (the peer takes minutes)
    .venv/bin/python benchmarks/ik.py --poses 500     # a quick run
    .venv/bin/python benchmarks/ik.py --throughput-only
    .venv/bin/python benchmarks/ik.py --urdf tests/data/small_arm.urdf --manipulator arm   # numeric only
    .venv/bin/python benchmarks/ik.py --arms [--poses 1000]        # issue 15: CoCoA, UR5, Panda, EAIK, TRAC-IK
    .venv/bin/python benchmarks/ik.py --latency [--poses 300]      # issue 15: single calls
    .venv/bin/python benchmarks/ik.py --free-search [--samples N]  # issue 15: solve(T) on IKTest poses

Per method: success (>= 1 returned solution within the joint limits whose FK is within 1e-6 m
and rad of the target), wrong (a returned solution off by more), microseconds per pose,
solutions per pose; then the ratios. Also the batched Transform6D throughput in pose x
free-value evaluations per second (all solutions, limits checked), ``count_solutions``
throughput, and ``solve_one`` over all free values. The machine is shared: quote medians and
the load average printed at the start and the end.

The peer is the example of pinocchio's documentation ("inverse kinematics", CLIK): from the
neutral configuration, ``err = log(oMi.actInv(oMdes))``, ``J = -Jlog6(iMd.inverse()) J``,
``v = -J^T (J J^T + damp I)^-1 err``, ``q = integrate(q, v * DT)``, eps 1e-4, 1000 iterations,
DT 0.1, damp 1e-12, on the arm's joints (the rest of the robot locked at home). It succeeds
when it converges (its own eps) with the result inside the joint limits; ``success@1e-6`` also
asks our FK tolerance.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def errors(arm, q, T):
    from cocoa_db.generators.ik import target_errors

    return target_errors("Transform6D", arm.fk(q), T)


def score(arm, res, T, tol=1e-6):
    """success, wrong, solutions per pose of an IKResult (checked by the manipulator's FK)."""
    si, sj = np.nonzero(res.valid)
    q = res.q[si, sj]
    err = errors(arm, q, T[si])
    inside = arm.check_limits(q)
    good = (err <= tol) & inside
    N = len(T)
    success = np.bincount(si[good], minlength=N) > 0
    wrong = np.bincount(si[err > tol], minlength=N) > 0
    return float(success.mean()), float(wrong.mean()), float(res.valid.sum() / N)


def timed(fn, repeat=5):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def pinocchio_clik(arm, T_base_tool, it_max=1000, eps=1e-4, dt=1e-1, damp=1e-12):
    """The documented CLIK loop, one seed (the arm at zero), per pose, on the robot's model with
    only the arm's joints moving (pinocchio's reduced model does not take CoCoA's mimic joints).
    Returns q (N, n), converged (N,)."""
    import pinocchio as pin

    robot = arm.robot
    model = robot.model
    data = model.createData()
    jid = model.getJointId(arm.joint_names[-1])
    fid = model.getFrameId(arm.tool_frame)
    T_world_base = robot.frame_poses(robot.q_home, [arm.base_frame])[0]
    tool_in_joint = model.frames[fid].placement
    iq = [model.joints[model.getJointId(j)].idx_q for j in arm.joint_names]
    iv = [model.joints[model.getJointId(j)].idx_v for j in arm.joint_names]
    q_start = robot.to_pinocchio(robot.q_home)   # the rest of the robot stays at home
    q_start[iq] = 0.0                            # the arm starts at its neutral (zero) configuration
    out_q = np.zeros((len(T_base_tool), arm.dof))
    conv = np.zeros(len(T_base_tool), dtype=bool)
    for k, T in enumerate(T_base_tool):
        oMdes = pin.SE3(T_world_base @ T) * tool_in_joint.inverse()
        q = q_start.copy()
        i = 0
        while True:
            pin.forwardKinematics(model, data, q)
            iMd = data.oMi[jid].actInv(oMdes)
            err = pin.log(iMd).vector
            if np.linalg.norm(err) < eps:
                conv[k] = True
                break
            if i >= it_max:
                break
            J = pin.computeJointJacobian(model, data, q, jid)[:, iv]   # the arm's columns
            J = -np.dot(pin.Jlog6(iMd.inverse()), J)
            v_arm = -J.T.dot(np.linalg.solve(J.dot(J.T) + damp * np.eye(6), err))
            v = np.zeros(model.nv)
            v[iv] = v_arm
            q = pin.integrate(model, q, v * dt)
            i += 1
        out_q[k] = q[iq]
    return out_q, conv


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=None,
                    help="benchmark poses (FK of random configurations); default 10,000, 1,000 with --arms, 300 with --latency")
    ap.add_argument("--peer-poses", type=int, default=None, help="poses for the pinocchio CLIK peer (default: all)")
    ap.add_argument("--manipulator", default="left_arm")
    ap.add_argument("--urdf", default=None, help="another robot (default: CoCoA)")
    ap.add_argument("--srdf", default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--throughput-only", action="store_true")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON at the end")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--arms", action="store_true",
                      help="issue 15: CoCoA, UR5 and Panda side by side with EAIK and TRAC-IK (recall, counts, times)")
    mode.add_argument("--latency", action="store_true",
                      help="issue 15: single-call latency, compiled kernel against the numpy path and EAIK")
    mode.add_argument("--free-search", action="store_true",
                      help="issue 15: solve(T) without free values on IKTest poses (CoCoA and the Panda)")
    ap.add_argument("--samples", type=int, default=10_000, help="IKTest poses per arm with --free-search")
    return ap


def throughput(arm, ana, rng, poses: int) -> dict:
    """Batched Transform6D evaluations per second (solve, count_solutions) and solve_one over
    the free grid, on poses from FK and on random poses in a 2.6 m cube."""
    from cocoa_db.spatial import random_rotations

    F = len(ana.free_grid())
    n_tp = max(2000, min(16000, poses * 2))
    T_tp = arm.fk(rng.uniform(arm.lower, arm.upper, size=(n_tp, arm.dof)))
    T_rand = np.zeros((n_tp, 4, 4))
    T_rand[:, :3, :3] = random_rotations(n_tp, rng)
    T_rand[:, :3, 3] = rng.uniform(-1.3, 1.3, size=(n_tp, 3))
    T_rand[:, 3, 3] = 1.0
    ana.solve(T_tp[:100])
    t_solve, _ = timed(lambda: ana.solve(T_tp))
    t_count, _ = timed(lambda: ana.count_solutions(T_tp))
    t_count_r, _ = timed(lambda: ana.count_solutions(T_rand))
    one = [timed(lambda: ana.solve_one(T_tp[i]), repeat=1)[0] for i in range(200)]
    tp = {"free_values": F, "solve_evals_per_s_reachable": n_tp * F / t_solve,
          "count_evals_per_s_reachable": n_tp * F / t_count, "count_evals_per_s_random_poses": n_tp * F / t_count_r,
          "solve_one_ms_median": 1e3 * statistics.median(one), "solve_one_ms_p95": 1e3 * float(np.percentile(one, 95))}
    print(f"batched Transform6D, {n_tp} poses x {F} free values, all solutions, limits checked:")
    print(f"  solve            {tp['solve_evals_per_s_reachable'] / 1e6:.2f} M pose x free-value evaluations/s "
          f"(poses from FK: every wrist centre reachable)")
    print(f"  count_solutions  {tp['count_evals_per_s_reachable'] / 1e6:.2f} M/s (same poses), "
          f"{tp['count_evals_per_s_random_poses'] / 1e6:.2f} M/s (random poses in a 2.6 m cube)")
    print(f"  solve_one over all {F} free values: median {tp['solve_one_ms_median']:.3f} ms, "
          f"p95 {tp['solve_one_ms_p95']:.3f} ms")
    return tp


def _row(arm, T, fn) -> dict:
    t, res = timed(fn, repeat=1)
    s, w, n = score(arm, res, T)
    return {"success": s, "wrong": w, "us_per_pose": 1e6 * t / len(T), "solutions_per_pose": n}


def methods(arm, ana, num, T, q_true, peer_poses) -> dict:
    """Success, wrong, time and solutions per pose of each method, the pinocchio CLIK peer last."""
    rows = {}
    if ana.kind == "analytic":
        rows["analytic (free grid)"] = _row(arm, T, lambda: ana.solve(T))
        rows["analytic (free joint given)"] = _row(arm, T, lambda: ana.solve(T, free_values=q_true[:, [ana.free_index]]))
    rows["numeric (DLS, multi-seed)"] = _row(arm, T, lambda: num.solve(T))
    n_peer = len(T) if peer_poses is None else min(peer_poses, len(T))
    print(f"pinocchio CLIK on {n_peer} poses (up to 1000 iterations each) ...", flush=True)
    t0 = time.perf_counter()
    q_peer, conv = pinocchio_clik(arm, T[:n_peer])
    t_peer = time.perf_counter() - t0
    inside = arm.check_limits(q_peer)
    err = errors(arm, q_peer, T[:n_peer])
    rows["pinocchio CLIK (documented example)"] = {
        "success": float(np.mean(conv & inside)), "success@1e-6": float(np.mean(conv & inside & (err <= 1e-6))),
        "wrong": float(np.mean(conv & (err > 1e-6))), "converged": float(np.mean(conv)),
        "us_per_pose": 1e6 * t_peer / n_peer, "solutions_per_pose": float(np.mean(conv)), "poses": n_peer}
    return rows


def print_methods(arm, rows: dict, n_poses: int) -> dict:
    """The table of :func:`methods` and each method's ratios against the peer."""
    print(f"\n{n_poses} reachable poses of {arm.name} (FK of random configurations within the limits)")
    print(f"{'method':<38}{'success':>10}{'wrong':>9}{'us/pose':>12}{'sol/pose':>10}")
    for name, r in rows.items():
        print(f"{name:<38}{100 * r['success']:>9.2f}%{100 * r['wrong']:>8.2f}%{r['us_per_pose']:>12.1f}"
              f"{r['solutions_per_pose']:>10.2f}")
    peer = rows["pinocchio CLIK (documented example)"]
    print(f"  (pinocchio CLIK: converged {100 * peer['converged']:.2f}%, within limits and 1e-6: "
          f"{100 * peer['success@1e-6']:.2f}%)")
    ratios = {}
    for name, r in rows.items():
        if name.startswith("pinocchio"):
            continue
        ratios[name] = {"speedup_vs_peer": peer["us_per_pose"] / r["us_per_pose"],
                        "success_vs_peer": r["success"] / max(peer["success"], 1e-12)}
        print(f"ratio {name}: {ratios[name]['speedup_vs_peer']:.1f}x faster per pose, "
              f"{ratios[name]['success_vs_peer']:.2f}x the success rate of the peer")
    return ratios


def main(argv=None):
    args = _parser().parse_args(argv)
    print(f"load average at start: {load()}")
    if args.arms or args.latency or args.free_search:
        if args.arms:
            compare_arms(args.poses or 1000, 1)
        elif args.latency:
            latency(args.poses or 300)
        else:
            free_search_figures(args.samples)
        print(f"load average at end: {load()}")
        return None

    from cocoa_db.robot import load_robot

    robot = load_robot(args.urdf, args.srdf)
    arm = robot.manipulator(args.manipulator)
    rng = np.random.default_rng(args.seed)
    poses = args.poses or 10_000
    q_true = rng.uniform(arm.lower, arm.upper, size=(poses, arm.dof))
    T = arm.fk(q_true)
    ana = arm.ik()
    out = {"poses": poses, "manipulator": arm.name, "analytic_solver": ana.kind}
    if ana.kind == "analytic":
        out["throughput"] = throughput(arm, ana, rng, poses)
    if not args.throughput_only:
        out["methods"] = methods(arm, ana, arm.ik(kind="numeric"), T, q_true, args.peer_poses)
        out["ratios"] = print_methods(arm, out["methods"], len(T))
    print(f"load average at end: {load()}")
    if args.json:
        print(json.dumps(out, indent=2))
    return out

# ----- issue 15: CoCoA, UR5 and Panda side by side (--arms) ---------------------------------------
def _median_p95_us(fn, items, repeat=1):
    ts = []
    for it in items:
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(it)
            ts.append(time.perf_counter() - t0)
    ts = np.array(ts) * 1e6
    return float(np.median(ts)), float(np.percentile(ts, 95))


def _wrapped(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def tracik_single(arm, urdf_text: str, base_tip, T, idx, mode: str, timeout: float = 0.005):
    """TRAC-IK (``pytracik``) single calls on poses ``T[idx]`` from the middle of the limits:
    success (checked by our FK to 1e-5) and ``(median, p95)`` us per call."""
    import pytracik
    from scipy.spatial.transform import Rotation

    quat = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    # the seed inside the limits: the Panda's joint 4 range [-3.07, -0.07] excludes 0, and
    # KDL's solvers then fail every pose (the cause of the 0% of the first run)
    q_seed = 0.5 * (np.asarray(arm.lower) + np.asarray(arm.upper))
    tr = pytracik.TRAC_IK(base_tip[0], base_tip[1], urdf_text, timeout, 1e-5, getattr(pytracik, mode))
    # pytracik reads the stock Panda's limits as [0, 0] (upper -0.07 on joint 4; see
    # get_joint_lower_bounds) though its URDF has them: every pose failed (-3). Set them.
    pytracik.set_joint_limits(tr, np.asarray(arm.lower, float), np.asarray(arm.upper, float))
    ok, ts = 0, []
    for i in idx:
        t0 = time.perf_counter()
        r = pytracik.ik(tr, q_seed, *T[i, :3, 3], *quat[i])
        ts.append(time.perf_counter() - t0)
        qq = np.asarray(r)[-arm.dof:]
        ok += bool(r[0] >= 0) and errors(arm, qq[None], T[i][None])[0] <= 1e-5
    return ok / len(idx), (float(np.median(ts) * 1e6), float(np.percentile(ts, 95) * 1e6))


def compare_arms(poses: int, seed: int, single: int = 200, numeric_poses: int = 200):
    """Per arm, on the same FK-of-random-configuration poses: ours (analytic, numeric), EAIK,
    TRAC-IK (Speed, Distance; 5 ms). Recall = the sampled configuration is returned (free joint
    at its sampled value); counts are compared with EAIK with the limits off (EAIK has none)."""
    import tempfile
    from pathlib import Path

    from cocoa_db.ik import make_solver
    from cocoa_db.robot.stock import EaikPeer, stock_arm, stock_urdf
    from cocoa_db.robot import load_robot

    out = Path(tempfile.mkdtemp(prefix="ik_bench_"))
    rows = []
    for name in ("left_arm", "ur5", "panda"):
        if name == "left_arm":
            arm, urdf_text, base_tip = load_robot().manipulator("left_arm"), None, None
            peer = None
        else:
            arm = stock_arm(name, out)
            urdf = stock_urdf(name, out)[0]
            urdf_text, base_tip = urdf.read_text(), (arm.base_frame, arm.tool_frame)
            peer = EaikPeer(arm, urdf, 6 if arm.dof == 7 else None)
        rng = np.random.default_rng(seed)
        q = rng.uniform(arm.lower, arm.upper, size=(poses, arm.dof))
        T = arm.fk(q)
        ana = arm.ik()
        f = ana.free_index
        fv = None if f is None else q[:, f:f + 1]
        row = {"arm": name, "solver": type(ana).__name__, "free_index": f}
        res = ana.solve(T, free_values=fv)
        hit = np.any(res.valid & (np.abs(_wrapped(res.q - q[:, None])).max(axis=-1) < 1e-6), axis=1)
        row["ours_recall"] = float(hit.mean())
        row["ours_solutions_per_pose"] = float(res.valid.sum() / poses)
        row["ours_wrong"] = int((errors(arm, res.q[res.valid], T[np.nonzero(res.valid)[0]]) > 1e-6).sum())
        t, _ = timed(lambda: ana.solve(T, free_values=fv), repeat=3)
        row["ours_batched_us_per_pose_x_free"] = t / poses * 1e6
        grid = ana.free_grid()
        t, _ = timed(lambda: ana.count_solutions(T[:200]), repeat=2)
        row["ours_count_grid_us_per_pose_x_free"] = t / (200 * len(grid)) * 1e6
        idx = range(min(single, poses))
        row["ours_single_free_given_us"] = _median_p95_us(
            lambda i: ana.solve_one(T[i], free_values=None if fv is None else fv[i]), idx)
        row["ours_single_grid_us"] = _median_p95_us(lambda i: ana.solve_one(T[i]), range(min(50, poses)))
        num = arm.ik(kind="numeric")
        ni = range(min(numeric_poses, poses))
        row["numeric_single_us"] = _median_p95_us(lambda i: num.solve_one(T[i]), ni)
        row["numeric_success"] = float(np.mean([len(num.solve_one(T[i])) > 0 for i in ni]))
        if peer is not None:
            nolim = make_solver(arm, kind="analytic", check_limits=False)
            rn = nolim.solve(T, free_values=fv)
            eq, es, ehit = 0, 0, 0
            for i in range(poses):
                e = peer.solve(T[i], 0.0 if fv is None else fv[i, 0])
                es += len(e)
                mine = rn.solutions(i)
                if len(e) == len(mine):
                    eq += 1
                ehit += bool(len(e)) and bool(np.any(np.abs(_wrapped(e - q[i])).max(axis=-1) < 1e-6))
            row["eaik_count_equal"] = eq / poses
            row["eaik_solutions_per_pose"] = es / poses
            row["eaik_recall"] = ehit / poses
            rob, B = peer.robot(0.0 if fv is None else float(fv[0, 0]))
            row["eaik_single_us"] = _median_p95_us(lambda i: rob.IK(T[i] @ B), idx)
            try:
                import pytracik
            except ImportError:
                pytracik = None
            if pytracik is not None:
                for mode in ("Speed", "Distance"):
                    ok, med = tracik_single(arm, urdf_text, base_tip, T, idx, mode)
                    row[f"tracik_{mode.lower()}_success"] = ok
                    row[f"tracik_{mode.lower()}_single_us"] = med
        rows.append(row)
        print(json.dumps(row))
    return rows


def free_search_figures(samples: int, seed: int = 5):
    """``solve(T)`` with no free value on IKTest samples (within the limits: every pose is
    reachable there): success of the grid alone and with the free-joint search (ik.free_search),
    wrong by FK, time per pose; CoCoA left_arm and the Panda."""
    import tempfile
    from pathlib import Path

    from cocoa_db.generators.ik import sample_configurations
    from cocoa_db.ik import make_solver
    from cocoa_db.robot.stock import stock_arm
    from cocoa_db.robot import load_robot

    out = Path(tempfile.mkdtemp(prefix="ik_bench_"))
    rows = []
    for name in ("left_arm", "panda"):
        arm = load_robot().manipulator("left_arm") if name == "left_arm" else stock_arm(name, out)
        q = sample_configurations(arm.lower, arm.upper, samples, np.random.default_rng(seed))
        T = arm.fk(q)
        row = {"arm": name, "samples": samples}
        for label, fs in (("grid", False), ("search", True)):
            ik = make_solver(arm, free_search=fs)
            t0 = time.perf_counter()
            res = ik.solve(T)
            dt = time.perf_counter() - t0
            si, sj = np.nonzero(res.valid)
            err = errors(arm, res.q[si, sj], T[si])
            row[f"{label}_success"] = float(res.found.mean())
            row[f"{label}_wrong"] = int((err > 1e-6).sum())
            row[f"{label}_outside_limits"] = int((~arm.check_limits(res.q[si, sj])).sum())
            row[f"{label}_us_per_pose"] = dt / samples * 1e6
        miss = ~make_solver(arm, free_search=False).solve(T[:200]).found
        ik = make_solver(arm)
        idx = np.flatnonzero(miss)[:20]
        if len(idx):
            row["search_single_call_missed_pose_ms"] = _median_p95_us(lambda i: ik.solve_one(T[i]), idx)[0] / 1e3
        rows.append(row)
        print(json.dumps(row))
    return rows


def _eaik_hp(ik, free_value: float):
    """EAIK's ``HPRobot`` on an S-R-S solver's chain (its axes and points at zero, joint ``f``
    locked at ``free_value``) and ``M_R``: EAIK's tool has the base's orientation at zero, so
    its target is ``[R M_R^T, p]``."""
    from eaik.IK_HP import HPRobot

    st = ik.structure
    pts = np.asarray(st.points)
    P = np.vstack([pts[0], np.diff(pts, axis=0), st.M[:3, 3] - pts[-1]])
    return HPRobot(np.asarray(st.omega), P, [(ik.free_index, float(free_value))]), st.M[:3, :3]


def _kernel_vs_numpy(ik, T, q, idx) -> dict:
    """The compiled single-call kernel (``ik.srs_kernel``, what ``solve_one`` runs with numba)
    against the numpy reference it replaces (``ik.lean``: what runs with ``COCOA_DB_NUMBA=0``) on
    the same poses, and the kernel's counting entry point against ``count_solutions`` (batched
    numpy) in ns per pose x free value; medians."""
    gs, f, grid = ik._gridsrs, ik.free_index, ik.free_grid()
    kernel = gs.kernel()
    row = {"kernel": kernel is not None}
    if kernel is None:
        return row
    gs._kernel = False
    try:
        ik.solve_one(T[0]), ik.solve_one(T[0], free_values=q[0, f:f + 1])
        row["grid_numpy_us"] = _median_p95_us(lambda i: ik.solve_one(T[i]), idx)
        row["given_numpy_us"] = _median_p95_us(lambda i: ik.solve_one(T[i], free_values=q[i, f:f + 1]), idx)
    finally:
        gs._kernel = kernel
    kernel.count(T[:2], grid)
    per = 1e9 / (len(T) * len(grid))
    (tk, counts), (tn, ref) = timed(lambda: kernel.count(T, grid)), timed(lambda: ik.count_solutions(T))
    row["count_kernel_ns"], row["count_numpy_ns"] = tk * per, tn * per
    own = ~(counts < 0).any(axis=1)   # -1: a self-motion, which count_solutions decides in numpy
    row["count_equal"] = bool(np.array_equal(counts[own].sum(axis=1), ref[own]))
    row["count_poses_to_numpy"] = int((~own).sum())
    return row


def latency(poses: int, seed: int = 1):
    """Single-call latency, warm, on FK poses within the limits (issue 15): CoCoA's ``solve_one``
    with the free value given and over the free joint (and the batched call on one pose, the
    path both took before), EAIK on the same chain with that joint locked; the numeric
    ``solve_one`` on the Panda and on ``tests/data/skew_arm.urdf`` (a 6R chain no closed-form
    family covers) against TRAC-IK. Medians and p95 in us; every answer checked by FK."""
    import tempfile
    from pathlib import Path

    from cocoa_db.robot.stock import stock_arm, stock_urdf
    from cocoa_db.robot import load_robot

    out = Path(tempfile.mkdtemp(prefix="ik_lat_"))
    arm = load_robot().manipulator("left_arm")
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.lower, arm.upper, size=(poses, arm.dof))
    T = arm.fk(q)
    ik = arm.ik()
    f, grid, idx = ik.free_index, ik.free_grid(), range(poses)
    for i in range(20):   # warm: caches of the single-call paths, the branch predictor
        ik.solve_one(T[i], free_values=q[i, f:f + 1]), ik.solve_one(T[i])
    row = {"arm": "left_arm", "poses": poses, "free_values_on_grid": len(grid)}
    row["given_us"] = _median_p95_us(lambda i: ik.solve_one(T[i], free_values=q[i, f:f + 1]), idx)
    row["given_batched_us"] = _median_p95_us(lambda i: ik.solve(T[i][None], free_values=q[i, f:f + 1]), idx)
    row["grid_us"] = _median_p95_us(lambda i: ik.solve_one(T[i]), idx)
    row["grid_batched_us"] = _median_p95_us(lambda i: ik.solve(T[i][None], free_values=grid), idx)
    one = [ik.solve_one(T[i], free_values=q[i, f:f + 1]) for i in idx]
    row["given_recall"] = float(np.mean([np.any(np.abs(_wrapped(s - q[i])).max(axis=-1) < 1e-6) for i, s in zip(idx, one)]))
    row["given_wrong"] = int(sum((errors(arm, s, np.broadcast_to(T[i], (len(s), 4, 4))) > 1e-6).sum() for i, s in zip(idx, one)))
    sols = [ik.solve_one(T[i]) for i in idx]
    row["grid_found"] = float(np.mean([len(s) > 0 for s in sols]))
    row["grid_wrong"] = int(sum((errors(arm, s, np.broadcast_to(T[i], (len(s), 4, 4))) > 1e-6).sum() for i, s in zip(idx, sols)))
    row.update(_kernel_vs_numpy(ik, T, q, idx))
    try:
        rob, MR = _eaik_hp(ik, q[0, f])
        Te = T.copy()
        Te[:, :3, :3] = T[:, :3, :3] @ MR.T
        row["eaik_given_us"] = _median_p95_us(lambda i: rob.IK(Te[i]), idx)
        row["ratio_given_vs_eaik"] = row["given_us"][0] / row["eaik_given_us"][0]
        row["ratio_grid_vs_eaik_one_value"] = row["grid_us"][0] / row["eaik_given_us"][0]
    except ImportError:
        row["eaik_given_us"] = None
    print(json.dumps(row), flush=True)
    rows = [row]
    for name in ("panda", "skew_arm"):
        if name == "panda":
            narm = stock_arm("panda", out)
            urdf_text, base_tip = stock_urdf("panda", out)[0].read_text(), (narm.base_frame, narm.tool_frame)
        else:
            data = Path(__file__).resolve().parent.parent / "tests" / "data"
            narm = load_robot(data / "skew_arm.urdf", data / "skew_arm.srdf").manipulator("arm")
            urdf_text, base_tip = (data / "skew_arm.urdf").read_text(), (narm.base_frame, narm.tool_frame)
        qn = np.random.default_rng(seed).uniform(narm.lower, narm.upper, size=(poses, narm.dof))
        Tn = narm.fk(qn)
        num = narm.ik(kind="numeric")
        num.solve_one(Tn[0])
        res = {}
        nrow = {"arm": name, "poses": poses, "numeric_us": _median_p95_us(lambda i: res.__setitem__(i, num.solve_one(Tn[i])), idx)}
        good = [len(res[i]) > 0 and errors(narm, res[i], np.broadcast_to(Tn[i], (len(res[i]), 4, 4))).max() <= 1e-6
                and bool(narm.check_limits(res[i]).all()) for i in idx]
        nrow["numeric_success"] = float(np.mean(good))
        try:
            for mode in ("Speed", "Distance"):
                ok, med = tracik_single(narm, urdf_text, base_tip, Tn, idx, mode)
                nrow[f"tracik_{mode.lower()}_success"], nrow[f"tracik_{mode.lower()}_us"] = ok, med
            nrow["ratio_numeric_vs_tracik_speed"] = nrow["numeric_us"][0] / nrow["tracik_speed_us"][0]
        except ImportError:
            nrow["tracik_speed_us"] = None
        print(json.dumps(nrow), flush=True)
        rows.append(nrow)
    return rows


if __name__ == "__main__":
    main()

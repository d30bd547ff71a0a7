"""Measure the figures of issue 4: reachability build time and poses per second at
(0.08 m, 72), (0.04 m, 72) and (0.03 m, 576 rotations), the agreement of the database with an
independent IK re-check, and the inverse reachability query (success from the best base pose,
checked with IK; time per query).

    .venv/bin/python benchmarks/reachability.py                      # 0.08/72 and 0.04/72 built, 0.03/576 extrapolated
    .venv/bin/python benchmarks/reachability.py --configs 0.08:72    # a subset
    .venv/bin/python benchmarks/reachability.py --full-slow          # also build 0.03/576 for real (long)
    .venv/bin/python benchmarks/reachability.py --json
    # issue 15: where a 0.04 m x 72 build's CPU time goes (IK counting, the self-collision
    # filter, manipulability, the store writes), CoCoA and the stock arms, nothing built:
    .venv/bin/python benchmarks/reachability.py --configs "" --no-extrapolate --check-poses 0 --ir-targets 0 \
        --profile-chunks 6 --profile-robots cocoa,ur5,panda

The peer is the thesis: OpenRAVE's serial loop, about 12 hours for one CoCoA arm at 0.04 m and
72 rotations. Builds use the default executor (a process pool over all CPUs). The independent
check uses the numeric IK (damped least squares, many seeds), not the analytic solver that
built the database: 2,000 random stored poses should all have a solution; 2,000 random
in-sphere grid poses that are not stored should have one in <= 0.5% of cases.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

THESIS_SECONDS = 12 * 3600.0


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def parse_configs(text: str) -> list:
    out = []
    for item in text.split(","):
        if not item.strip():
            continue
        d, r = item.split(":")
        n_rot = int(r)
        level = {72: 0, 576: 1, 4608: 2}.get(n_rot)
        if level is None:
            raise SystemExit(f"rotations must be 72, 576 or 4608, got {n_rot}")
        out.append((float(d), level))
    return out


def build(robot, delta, level, out_dir, workers):
    from cocoa_db.generators import reachability as gen

    cfg = gen.ReachabilityConfig(xyz_delta=delta, rotation_level=level)
    path = Path(out_dir) / f"reachability.{delta:g}.{72 * 8 ** level}.h5"
    la0 = load()
    rep = gen.build(cfg, path, robot=robot, workers=workers, progress=True)
    return path, {
        "xyz_delta_m": delta, "rotations": 72 * 8 ** level, "seconds": round(rep.seconds, 2),
        "poses_in_sphere": rep.counts["poses_total"], "poses_given_to_ik": rep.counts["poses_ik"],
        "poses_reachable": rep.counts["poses_reachable"], "in_sphere_poses_per_second": round(rep.rate("poses_total")),
        "ik_poses_per_second": round(rep.rate("poses_ik")), "workers": rep.workers, "file_MiB": round(path.stat().st_size / 2 ** 20, 1),
        "speedup_vs_thesis_12h": round(THESIS_SECONDS / rep.seconds) if (delta, level) == (0.04, 0) else None,
        "load_before": la0, "load_after": load(),
    }


def extrapolate(robot, delta, level, workers, fraction, seed=0):
    """Time a uniform random sample of the build's chunks on the default pool; scale to all."""
    from cocoa_db import jobs
    from cocoa_db.generators import reachability as gen

    cfg = gen.ReachabilityConfig(xyz_delta=delta, rotation_level=level)
    arm = robot.manipulator(cfg.manipulator)
    chunks = gen.plan(arm, cfg)
    rng = np.random.default_rng(seed)
    n = max(2 * (workers or jobs.default_workers()), int(round(fraction * len(chunks))))
    sample = [chunks[i] for i in sorted(rng.choice(len(chunks), min(n, len(chunks)), replace=False))]
    la0 = load()
    n_ik = []
    jobs.run(sample[:workers or jobs.default_workers()], gen.work, lambda c, a: None, workers=workers,
             progress=False, preload=["cocoa_db.robot"])      # warm the workers' caches (not timed)
    t0 = time.perf_counter()
    rep = jobs.run(sample, gen.work, lambda c, a: n_ik.append(a["n_ik"]), workers=workers, label="sample", unit="poses",
                   preload=["cocoa_db.robot"])
    el = time.perf_counter() - t0
    grid = gen.make_grid(arm, delta)
    total_poses = gen.in_sphere_count(grid) * cfg.n_rotations
    est = el * len(chunks) / len(sample)
    return {
        "xyz_delta_m": delta, "rotations": cfg.n_rotations, "chunks": len(chunks), "chunks_timed": len(sample),
        "sample_seconds": round(el, 2), "estimated_build_seconds": round(est, 1),
        "poses_in_sphere": total_poses, "estimated_poses_given_to_ik": int(np.sum(n_ik) * len(chunks) / len(sample)),
        "estimated_in_sphere_poses_per_second": round(total_poses / est), "workers": rep.workers,
        "load_before": la0, "load_after": load(),
    }


def _store_seconds(arm, cfg, outs):
    """CPU seconds of the driver's writes: the sampled chunks' segments, and a commit (its fixed
    datasets at the full grid size)."""
    import dataclasses

    from cocoa_db import stores
    from cocoa_db.generators import reachability as gen

    with tempfile.TemporaryDirectory() as tmp:
        w = stores.create(Path(tmp) / "r.h5", format=stores.reachability.FORMAT,
                          format_version=stores.reachability.FORMAT_VERSION,
                          robot_hash=stores.reachability.kinematics_hash(arm), manipulator=cfg.manipulator,
                          config=dataclasses.asdict(cfg), generator_version=gen.GENERATOR_VERSION,
                          rebuild_command="benchmark", resume=False)
        with w:
            t = time.process_time()
            for c, a in outs:
                gen.merge(w, c, a, cfg.n_rotations)
            merge = time.process_time() - t
            K = gen.make_grid(arm, cfg.xyz_delta).K
            t = time.process_time()
            for name in ("reachability", "density", "manipulability"):
                w.write(name, np.zeros((K, K, K)), units="1")
            w.commit()
            commit = time.process_time() - t
    return merge, commit


def _timed(fn, acc):
    """``fn`` adding its CPU seconds to ``acc[0]`` at each call."""
    def run(*a, **k):
        t0 = time.process_time()
        out = fn(*a, **k)
        acc[0] += time.process_time() - t0
        return out
    return run


def _ik_poses(gen, ctx, chunk):
    """The tool poses ``(M, 4, 4)`` the chunk gives to IK: its voxels x rotations less those the
    wrist-distance prune drops (as the build's work does)."""
    from cocoa_db.spatial import make_transforms

    P = gen._grid_from(chunk.payload).centres(chunk.payload["voxels"])
    pr = ctx["prune"]
    keep = np.ones((len(P), len(ctx["Rs"])), bool)
    if pr.wrist_in_tool is not None:
        d = np.linalg.norm(P[:, None, :] + np.einsum("rij,j->ri", ctx["Rs"], pr.wrist_in_tool)[None] - pr.shoulder, axis=-1)
        keep = (d >= pr.wrist_min) & (d <= pr.wrist_max)
    vi, ri = np.nonzero(keep)
    return make_transforms(ctx["Rs"][ri], P[vi])


def cpu_profile(robot, delta, level, n_chunks, seed=0, manipulator="left_arm"):
    """CPU seconds of the build's work, split into IK counting as the build calls it (with the
    self-collision tables; for CoCoA: the compiled loop, the tables' lookups with the angles they
    need, and numpy's part), manipulability, the rest of the work, and the driver's store writes
    (segments, then the commit's HDF5 file), from a sample of chunks run in this process (what
    bounds the build on an idle machine)."""
    from cocoa_db import jobs
    from cocoa_db.generators import reachability as gen

    cfg = gen.ReachabilityConfig(manipulator=manipulator, xyz_delta=delta, rotation_level=level)
    arm = robot.manipulator(cfg.manipulator)
    urdf, srdf = getattr(robot, "urdf_path", None), getattr(robot, "srdf_path", None)
    chunks = gen.plan(arm, cfg, urdf=urdf, srdf=srdf)
    rng = np.random.default_rng(seed)
    sample = [chunks[i] for i in sorted(rng.choice(len(chunks), min(n_chunks, len(chunks)), replace=False))]
    gen.work(sample[0])                                     # warm the caches (and compile)
    ctx = next(iter(gen._CONTEXT.values()))
    accept, t_accept, t_loop = ctx["accept"], [0.0], [0.0]
    solver = ctx["solver"]

    # the build's count with the tables (cocoa_db.ik.wrist_count for CoCoA): time its compiled
    # loops and its table lookups (with the angles they need); any other solver: the filter calls
    staged = getattr(solver, "_staged_cache", None)
    if staged is not None:
        solver._staged_cache = (*staged[:3], tuple(_timed(k, t_loop) for k in staged[3]))
        solver._count_accepted = _timed(solver._count_accepted, t_accept)
        build_accept = accept
    else:
        build_accept = None if accept is None else _timed(accept, t_accept)

    full = no_manip = ik = loop_ik = accept_ik = 0.0
    n_ik, outs = 0, []
    for c in sample:
        t = time.process_time()
        a = gen.work(c)
        full += time.process_time() - t
        outs.append((c, a))
        c0 = jobs.Chunk(c.id, c.seed, dict(c.payload, manipulability_rotations=0), c.weight)
        t = time.process_time()
        gen.work(c0)
        no_manip += time.process_time() - t
        # the IK calls alone, on the poses the chunk gives to IK, then with the self-collision filter
        Ts = _ik_poses(gen, ctx, c)
        t, l0, a0 = time.process_time(), t_loop[0], t_accept[0]
        for s0 in range(0, len(Ts), 4096):
            gen.count_solutions(solver, Ts[s0:s0 + 4096], build_accept)
        ik += time.process_time() - t
        loop_ik += t_loop[0] - l0        # (the work() calls above ran the timed parts too)
        accept_ik += t_accept[0] - a0
        n_ik += a["n_ik"]
    if staged is not None:
        solver._staged_cache = staged
        del solver._count_accepted
    merge, commit = _store_seconds(arm, cfg, outs)
    scale = len(chunks) / len(sample)
    free = len(solver.free_grid()) if getattr(solver, "free_index", None) is not None else 1
    return {
        "arm": manipulator if manipulator == "left_arm" else f"{Path(str(urdf)).stem}:{manipulator}",
        "xyz_delta_m": delta, "rotations": cfg.n_rotations, "chunks_sampled": len(sample), "chunks": len(chunks),
        "solver": type(solver).__name__,
        "cpu_seconds_total_est": round(full * scale, 1), "cpu_seconds_ik_count_est": round(ik * scale, 1),
        # of the IK count: the compiled loop (shoulder candidates, shoulder pair, wrist), the tables
        # (their lookups and the angles they need), numpy's elbow step and validation (the rest)
        "cpu_seconds_ik_compiled_loop_est": round(loop_ik * scale, 1),
        "cpu_seconds_self_collision_est": round(accept_ik * scale, 1),
        "cpu_seconds_ik_numpy_est": round((ik - loop_ik - accept_ik) * scale, 1),
        "cpu_seconds_manipulability_est": round((full - no_manip) * scale, 1),
        "cpu_seconds_rest_est": round((no_manip - ik) * scale, 1),
        "cpu_seconds_store_est": round(merge * scale + commit, 1),
        "ik_us_per_pose": round(1e6 * ik / max(n_ik, 1), 2), "free_values_per_pose": free,
        "ik_us_per_pose_x_free": round(1e6 * ik / max(n_ik, 1) / free, 3),
        "ideal_wall_seconds_on_cpus": round((full * scale + merge * scale + commit) / (os.cpu_count() or 1), 1),
        "load": load(),
    }


def _stock_robot(name, out_dir):
    """example-robot-data's UR5 or Panda through the loader (cocoa_db.robot.stock)."""
    from cocoa_db.robot.stock import stock_urdf
    from cocoa_db.robot import load_robot

    return load_robot(*stock_urdf(name, out_dir))


def agreement(robot, path, n, seed=0):
    """Numeric IK on n stored poses and n in-sphere grid poses that are not stored."""
    from scipy.spatial.transform import Rotation

    from cocoa_db.generators import reachability as gen
    from cocoa_db.query.reachability import ReachabilityMap
    from cocoa_db.self_collision import arm_self_collision
    from cocoa_db.spatial import make_transforms, pose_errors, rows_to_transforms

    arm = robot.manipulator("left_arm")
    rm = ReachabilityMap.load(path, arm=arm)
    rng = np.random.default_rng(seed)
    num = arm.ik(kind="numeric")
    # the database counts only solutions free of the arm's own collisions: so does the check
    free = arm_self_collision(robot, arm).free if rm.attrs.get("self_collision") else (lambda q: np.ones(len(q), bool))
    rows = rm.stats[rng.choice(len(rm.stats), n, replace=False)]
    Ts = rows_to_transforms(rows[:, :7])
    t0 = time.perf_counter()
    res = num.solve(Ts)
    t_stored = time.perf_counter() - t0
    ok = np.zeros(n, dtype=bool)
    for i in range(n):      # check the numeric solutions by FK too
        q = res.solutions(i)
        if len(q):
            dp, dr = pose_errors(arm.fk(q), Ts[i])
            ok[i] = bool(((dp < 1e-6) & (dr < 1e-6) & arm.check_limits(q) & free(q)).any())
    missed = np.flatnonzero(~ok)
    fk_confirmed = 0
    if len(missed):         # are the analytic solutions of the misses real?
        ares = arm.ik().solve(Ts[missed])
        for j, i in enumerate(missed):
            q = ares.solutions(j)
            dp, dr = pose_errors(arm.fk(q), Ts[i])
            fk_confirmed += bool(len(q) and (dp < 1e-6).all() and (dr < 1e-6).all() and free(q).any())
    # in-sphere grid poses with no stored solution (pruned ones included)
    g = gen.make_grid(arm, rm.delta)
    K = rm.shape[0]
    picks = []
    while sum(len(p) for p in picks) < n:
        flat = rng.integers(0, K ** 3, 4 * n)
        P = rm.origin + rm.delta * np.stack(np.unravel_index(flat, (K,) * 3), axis=1)
        P = P[np.linalg.norm(P - g.centre, axis=1) < g.radius]
        r = rng.integers(0, len(rm.rotations), len(P))
        T = make_transforms(Rotation.from_quat(rm.rotations[r]).as_matrix(), P)
        picks.append(T[rm.solution_counts(T) == 0])
    T_out = np.concatenate(picks)[:n]
    t0 = time.perf_counter()
    res_out = num.solve(T_out)
    t_out = time.perf_counter() - t0
    found_out = 0
    for i in range(n):
        q = res_out.solutions(i)
        if len(q):
            dp, dr = pose_errors(arm.fk(q), T_out[i])
            found_out += bool(((dp < 1e-6) & (dr < 1e-6) & arm.check_limits(q) & free(q)).any())
    return {
        "database": str(path), "checker": "numeric IK (arm.ik(kind='numeric'), default options), solutions checked by FK "
                   "and the self-collision tables",
        "stored_poses": n, "stored_with_numeric_solution": int(ok.sum()),
        "stored_missed_by_numeric_but_analytic_fk_exact": int(fk_confirmed),
        "not_stored_poses": n, "not_stored_with_numeric_solution": int(found_out),
        "not_stored_with_solution_pct": round(100.0 * found_out / n, 3),
        "numeric_ms_per_pose": round(1e3 * (t_stored + t_out) / (2 * n), 2),
    }


def inverse(robot, reach_path, out_dir, workers, n_targets, seed=0):
    from cocoa_db.generators import inverse_reachability as igen
    from cocoa_db.query.reachability import InverseReachabilityMap
    from cocoa_db.spatial import make_transforms, pose_errors, yaw_rotations

    arm = robot.manipulator("left_arm")
    path = Path(out_dir) / f"inverse_{reach_path.stem}.h5"
    t0 = time.perf_counter()
    igen.build(igen.InverseReachabilityConfig(), path, reachability=reach_path, robot=robot, workers=workers,
               progress=False)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    m = InverseReachabilityMap.load(path, robot=robot)
    t_load = time.perf_counter() - t0
    ik = arm.ik()
    rng = np.random.default_rng(seed)
    targets = []
    while len(targets) < n_targets:     # reachable (FK of a random torso + arm configuration), in front
        t = rng.uniform(m.torso.lo, m.torso.hi)
        T = m.torso.T_base_mount(t) @ arm.fk(rng.uniform(arm.lower, arm.upper))
        if T[0, 3] > 0.45 and T[2, 3] > 0.3:
            W = make_transforms(yaw_rotations(rng.uniform(-np.pi, np.pi)), np.r_[rng.uniform(-3, 3, 2), 0.0])
            targets.append(W @ T)
    for T in targets[:5]:
        m.base_poses(T)                 # warm up
    times, ok, ok_top5 = [], 0, 0
    for T in targets:
        t0 = time.perf_counter()
        bp = m.base_poses(T, n=50)
        times.append(time.perf_counter() - t0)
        hits = []
        for p in bp.poses[:5]:
            Tm = m.T_mount_tool(T, p)
            res = ik.solve(Tm[None])
            q = res.solutions(0)
            good = False
            if len(q):
                dp, dr = pose_errors(arm.fk(q), Tm)
                good = bool(((dp < 1e-6) & (dr < 1e-6) & arm.check_limits(q)).any())
            hits.append(good)
        ok += hits[0]
        ok_top5 += any(hits)
    times = np.array(times) * 1e3
    return {
        "database": str(path), "build_seconds": round(t_build, 2), "load_seconds": round(t_load, 2),
        "targets": n_targets, "best_pose_solvable": int(ok), "best_pose_solvable_pct": round(100.0 * ok / n_targets, 1),
        "any_of_top5_solvable": int(ok_top5), "query_ms_median": round(float(np.median(times)), 2),
        "query_ms_p95": round(float(np.percentile(times, 95)), 2), "query_ms_max": round(float(times.max()), 2),
        "checker": "analytic IK on T_mount_tool from the returned base pose, solutions checked by FK and limits",
    }


def print_report(report: dict) -> None:
    """The benchmark's report as lines: builds, the estimate, each profile, the IK check, inverse reachability."""
    print(f"cpus {report['cpus']}, load average {report['load_at_start']} at start, {report['load_at_end']} at end")
    for b in report["builds"]:
        extra = f", {b['speedup_vs_thesis_12h']}x faster than the thesis's 12 h" if b["speedup_vs_thesis_12h"] else ""
        print(f"reachability {b['xyz_delta_m']:g} m x {b['rotations']} rotations: {b['seconds']:.1f} s, "
              f"{b['in_sphere_poses_per_second']:,} in-sphere poses/s, {b['ik_poses_per_second']:,} IK poses/s, "
              f"{b['poses_reachable']:,} reachable, {b['file_MiB']} MiB{extra}")
    if report["extrapolated"]:
        e = report["extrapolated"]
        print(f"reachability 0.03 m x 576 rotations (estimated from {e['chunks_timed']} of {e['chunks']} chunks): "
              f"{e['estimated_build_seconds']:.0f} s, {e['estimated_in_sphere_poses_per_second']:,} in-sphere poses/s")
    for p in report["profile"] or ():
        print(f"what bounds {p['arm']} at 0.04 m x 72 (CPU seconds, from {p['chunks_sampled']} of {p['chunks']} chunks, "
              f"{p['solver']}, load {p['load']}): total {p['cpu_seconds_total_est']}, IK counting "
              f"{p['cpu_seconds_ik_count_est']} ({p['ik_us_per_pose']} us per pose over {p['free_values_per_pose']} free "
              f"values = {p['ik_us_per_pose_x_free']} us per pose x free value; of it compiled loop "
              f"{p['cpu_seconds_ik_compiled_loop_est']}, self-collision tables {p['cpu_seconds_self_collision_est']}, "
              f"numpy {p['cpu_seconds_ik_numpy_est']}), manipulability {p['cpu_seconds_manipulability_est']}, rest "
              f"{p['cpu_seconds_rest_est']}, store writes (driver) {p['cpu_seconds_store_est']}; on {report['cpus']} idle "
              f"CPUs >= {p['ideal_wall_seconds_on_cpus']} s")
    if report["agreement"]:
        a = report["agreement"]
        print(f"independent IK check ({a['checker']}): stored {a['stored_with_numeric_solution']}/{a['stored_poses']} "
              f"solved (+{a['stored_missed_by_numeric_but_analytic_fk_exact']} misses of the numeric IK whose analytic "
              f"solutions are FK-exact); not stored {a['not_stored_with_numeric_solution']}/{a['not_stored_poses']} "
              f"solved ({a['not_stored_with_solution_pct']}%, bar <= 0.5%)")
    if report["inverse_reachability"]:
        r = report["inverse_reachability"]
        print(f"inverse reachability: build {r['build_seconds']} s; best base pose solvable for "
              f"{r['best_pose_solvable']}/{r['targets']} targets ({r['best_pose_solvable_pct']}%, bar >= 90%), "
              f"top 5 {r['any_of_top5_solvable']}; query {r['query_ms_median']} ms median, {r['query_ms_p95']} ms p95 "
              f"(bar <= 50 ms)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", default="0.08:72,0.04:72", help="xyz_delta:rotations to build, comma separated")
    ap.add_argument("--full-slow", action="store_true", help="also build 0.03:576 for real (tens of minutes)")
    ap.add_argument("--no-extrapolate", action="store_true", help="do not estimate 0.03:576 from a sample of its chunks")
    ap.add_argument("--sample-fraction", type=float, default=0.03, help="fraction of 0.03:576 chunks timed")
    ap.add_argument("--check-poses", type=int, default=2000, help="poses per side of the independent IK check (0: skip)")
    ap.add_argument("--ir-targets", type=int, default=100, help="inverse reachability targets (0: skip)")
    ap.add_argument("--profile-chunks", type=int, default=12, help="chunks of 0.04:72 profiled for CPU time (0: skip)")
    ap.add_argument("--profile-robots", default="cocoa", help="arms profiled, comma separated: cocoa, ur5, panda "
                    "(example-robot-data's stock files)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all CPUs)")
    ap.add_argument("--out", default=None, help="keep the databases in this directory (default: a temporary one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from cocoa_db.robot import load_robot

    robot = load_robot()
    out_dir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="cocoa-reach-bench-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    configs = parse_configs(args.configs)
    if args.full_slow and (0.03, 1) not in configs:
        configs.append((0.03, 1))
    report = {"cpus": os.cpu_count(), "load_at_start": load(), "builds": [], "extrapolated": None,
              "profile": None, "agreement": None, "inverse_reachability": None}
    try:
        built = {}
        for delta, level in configs:
            path, row = build(robot, delta, level, out_dir, args.workers)
            built[(delta, level)] = path
            report["builds"].append(row)
            print(f"build {delta:g} m x {row['rotations']}: {row['seconds']:.1f} s, "
                  f"{row['in_sphere_poses_per_second']:,} in-sphere poses/s ({row['poses_given_to_ik']:,} to IK, "
                  f"{row['poses_reachable']:,} reachable), {row['file_MiB']} MiB, load {row['load_before']} -> {row['load_after']}",
                  file=sys.stderr)
        if not args.no_extrapolate and (0.03, 1) not in built:
            report["extrapolated"] = extrapolate(robot, 0.03, 1, args.workers, args.sample_fraction)
            e = report["extrapolated"]
            print(f"estimate 0.03 m x 576: {e['estimated_build_seconds']:.0f} s from {e['chunks_timed']}/{e['chunks']} "
                  f"chunks in {e['sample_seconds']} s", file=sys.stderr)
        if args.profile_chunks > 0:
            report["profile"] = []
            for name in args.profile_robots.split(","):
                rob, man = (robot, "left_arm") if name == "cocoa" else (_stock_robot(name, out_dir), "arm")
                report["profile"].append(cpu_profile(rob, 0.04, 0, args.profile_chunks, manipulator=man))
                print(f"profile {name} 0.04 m x 72: {json.dumps(report['profile'][-1])}", file=sys.stderr)
        finest = min(built, key=lambda k: (k[0], -k[1])) if built else None
        if finest is not None and args.check_poses > 0:
            report["agreement"] = agreement(robot, built[finest], args.check_poses)
            print(f"agreement: {json.dumps(report['agreement'])}", file=sys.stderr)
        if finest is not None and args.ir_targets > 0:
            ir_src = built.get((0.04, 0), built[finest])
            report["inverse_reachability"] = inverse(robot, ir_src, out_dir, args.workers, args.ir_targets)
            print(f"inverse reachability: {json.dumps(report['inverse_reachability'])}", file=sys.stderr)
        report["load_at_end"] = load()
    finally:
        if not args.out:
            shutil.rmtree(out_dir, ignore_errors=True)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print_report(report)


if __name__ == "__main__":
    main()

"""Latency of the run-time queries on the built-in scenes, and base placement from the inverse
reachability database against OpenRAVE's uniform base sampler.

    .venv/bin/python benchmarks/queries.py --db DIR [--build] [--runs 50] [--json out.json]

``--build`` first builds whatever database is missing in DIR at benchmark settings
(reachability 0.08 m / 72 rotations for the left arm and its inverse; grasps of the mug,
knife, bowl and can on a 0.02 m ray grid without robustness samples), serially.

Figures (median and 95th percentile, wall-clock, this process, warm caches unless noted):

- navigate(): apartment, start -> at_shelf and four more start/goal pairs, RRTConnect, ``--runs``
  seeds each: success rate, total query time (pre-checks, OMPL, simplification, blending,
  verification, time parameterisation); RRT* on the main pair with its cost threshold.
- grasps(): a mug on the table (table_mugs, mug_1 and mug_3, left arm, base fixed) - the first
  (cold) call of a fresh Planner and the warm ones; cold / warm.
- base_poses(): knife on the shelf, mug on the coffee table, bowl on the counter, and tool poses
  (pointing down) over the dining table, the counter and the coffee table (apartment, left
  arm): candidates tried until the first verified placement and the time to it, for the
  inverse reachability database and for the uniform sampler (random yaw, +-1 m; --seeds, 50),
  each with and without the floor map; the ratios of candidates and of median time.
- ``--profile``: where each grasp and base-placement query spends its time, per stage
  (targets, candidates, floor map, footprint, IK, arm collision, approach, whole-robot
  collision; for grasps: rank, gripper, IK, arm collision, approach).

The figures of issue 20 (base placement and grasps), in under a minute on an idle machine:

    .venv/bin/python benchmarks/queries.py --db DIR --only grasps,base_poses --runs 20 --seeds 50 --profile
- arm_motion(): table_mugs, left arm, from the tucked arm to ``--runs`` free goals above the
  table: the default planner (the roadmap, ``roadmap.left_arm.h5`` in ``--db``, built there if
  missing) against RRTConnect and KPIECE1 on the same goals and seeds (benchmarks/_arm_motion.py).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def stats(xs) -> dict:
    xs = np.asarray(xs, dtype=float)
    if len(xs) == 0:
        return {"n": 0}
    return {"n": int(len(xs)), "median": float(np.median(xs)), "p95": float(np.percentile(xs, 95)),
            "mean": float(xs.mean()), "min": float(xs.min()), "max": float(xs.max())}


def ms(d: dict) -> str:
    if not d.get("n"):
        return "n/a"
    return f"median {1e3 * d['median']:.1f} ms, p95 {1e3 * d['p95']:.1f} ms (n={d['n']})"


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:  # pragma: no cover
        return "uptime unavailable"


def build_missing(db: Path, robot) -> None:
    from cocoa_db.generators import grasp
    from cocoa_db.generators import inverse_reachability as irm
    from cocoa_db.generators import reachability as reach
    from cocoa_db.objects import load_object

    db.mkdir(parents=True, exist_ok=True)
    if not irm.path(db, "left_arm").is_file():
        t = time.perf_counter()
        rp = reach.path(db, "left_arm")
        if not rp.is_file():
            rp = reach.build(reach.ReachabilityConfig(manipulator="left_arm", xyz_delta=0.08), db, robot=robot,
                             executor="serial", progress=True).path
        irm.build(irm.InverseReachabilityConfig(manipulator="left_arm"), db, reachability=rp, robot=robot,
                  executor="serial", progress=True)
        print(f"built the reachability and inverse reachability of left_arm in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    for name in ("mug", "knife", "bowl", "can"):
        if not grasp.path(db, "left_gripper", name).is_file():
            t = time.perf_counter()
            grasp.build(grasp.GraspConfig(robust_samples=0), db, obj=load_object(name), robot=robot, executor="serial",
                        progress=True)
            print(f"built the grasps of {name} in {time.perf_counter() - t:.1f} s", file=sys.stderr)


def bench_navigation(robot, runs: int) -> dict:
    from cocoa_db.errors import PlanningFailed
    from cocoa_db.query import Planner

    p = Planner(robot, None, "apartment")
    p.navigate("start", "at_shelf", seed=10_000)  # warm: imports, floor map
    pairs = [("start", "at_shelf"), ("start", "at_table"), ("living_room", "kitchen"), ("at_shelf", "at_table"),
             ("kitchen", "living_room")]
    out = {}
    for a, b in pairs:
        times, fails, lengths = [], 0, []
        for seed in range(runs):
            t = time.perf_counter()
            try:
                plan = p.navigate(a, b, seed=seed)
                lengths.append(plan.length)
            except PlanningFailed:
                fails += 1
                continue
            finally:
                times.append(time.perf_counter() - t)
        out[f"{a}->{b}"] = {"time": stats(times), "success": (runs - fails) / runs, "length_m": stats(lengths)}
    cfg = replace(p.navigation_config, planner="rrtstar", time_budget=1.0)
    times, lengths = [], []
    for seed in range(min(runs, 10)):
        t = time.perf_counter()
        plan = p.navigate("start", "at_shelf", seed=seed, config=cfg)
        times.append(time.perf_counter() - t)
        lengths.append(plan.length)
    out["rrtstar start->at_shelf"] = {"time": stats(times), "success": 1.0, "length_m": stats(lengths)}
    # the failure cases answer at once
    for name, goal in (("goal in the sofa", (1.6, 5.45, 0.0)), ("goal in the closet", "closet")):
        t = time.perf_counter()
        try:
            p.navigate("start", goal)
            reason = "planned?!"
        except PlanningFailed as e:
            reason = e.reason
        out[name] = {"reason": reason, "time_s": time.perf_counter() - t}
    return out


def _mean_stages(results) -> dict:
    """Mean s per stage over query results that carry ``stages``."""
    out: dict = {}
    for r in results:
        for k, v in r.stages.items():
            out[k] = out.get(k, 0.0) + v / len(results)
    return out


def bench_grasps(robot, db, runs: int) -> dict:
    """Cold: the first call of a fresh Planner (the modules imported and a Planner of another
    scene used first, so the figure is the query's, not the imports'); warm: ``runs`` repeats.
    Each also in this thread's CPU time (``*_cpu``): one cold call on a loaded machine may wait
    for a core, a median of warm ones does not."""
    from cocoa_db.query import Planner

    Planner(robot, db, "shelf").grasps("can")   # imports (h5py, coal, the IK), not this query's stores
    out = {}
    for mug in ("mug_1", "mug_3"):
        p = Planner(robot, db, "table_mugs")
        c, t = time.thread_time(), time.perf_counter()
        r = p.grasps(mug)
        cold, cold_cpu = time.perf_counter() - t, time.thread_time() - c
        cold_stages = dict(r.stages)
        times, cpu, rs = [], [], []
        for _ in range(runs):
            c, t = time.thread_time(), time.perf_counter()
            rs.append(p.grasps(mug))
            times.append(time.perf_counter() - t)
            cpu.append(time.thread_time() - c)
        w = stats(times)
        w_cpu = float(np.median(cpu))
        out[mug] = {"cold_s": cold, "warm": w, "cold_over_warm": cold / w["median"], "cold_cpu_s": cold_cpu,
                    "warm_cpu_median_s": w_cpu, "cold_over_warm_cpu": cold_cpu / w_cpu, "valid": len(r), "tested": r.tested,
                    "stored": r.stored, "success": 1.0, "stages_warm": _mean_stages(rs), "stages_cold": cold_stages,
                    **_store_layout(r.database)}
    return out


def _store_layout(path) -> dict:
    """Whether the grasp store was written with the root manifest (issue 20: a faster first
    open) and its format version (2: the query table, one read in a first call); a rebuild adds both."""
    import h5py

    with h5py.File(path, "r", locking=False) as f:
        return {"root_manifest": "manifest" in f.attrs, "format_version": int(f.attrs["format_version"])}


def _targets() -> dict:
    """Objects of the apartment, and tool poses (tool pointing down) over its furniture."""
    def down(x, y, z):
        T = np.eye(4)
        T[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]   # the tool's x (approach) along -z
        T[:3, 3] = (x, y, z)
        return T

    return {"knife": "knife", "mug": "mug", "bowl": "bowl", "over_dining_table": down(5.8, 3.35, 0.95),
            "over_counter": down(7.5, 3.8, 1.05), "over_coffee_table": down(1.5, 3.9, 0.65)}


_BASE_RUNS = (("inverse_reachability", "inverse_reachability", True),
              ("inverse_reachability_no_map", "inverse_reachability", False),
              ("uniform", "uniform", False), ("uniform_with_map", "uniform", True))


def bench_base_poses(robot, db, seeds: int) -> dict:
    """Per target and method: candidates tried to the first verified placement and the time to
    it (``first_only``), over ``seeds`` seeds for the uniform sampler and 10 repeats for the
    database (deterministic: the same candidates every time). Every method is warmed once on the
    target first (checkers, the object's grasp targets); ``first_query_s``: the database's warm-up
    call, the first on that target (its candidate list not yet kept)."""
    from cocoa_db.query import Planner

    p = Planner(robot, db, "apartment")
    out = {}
    base = replace(p.base_config, first_only=True)
    for obj, target in _targets().items():
        row = {}
        for label, method, use_map in _BASE_RUNS:
            cfg = replace(base, use_floor_map=use_map, max_candidates=3000)
            tried, t_first, ok, results = [], [], 0, []
            n = 10 if method == "inverse_reachability" else seeds
            first = None
            try:   # warm: checkers, the grasp targets (shared by the methods), the database's arrays
                first = p.base_poses(target, method=method, seed=10_000, config=cfg).time_to_first
            except Exception:  # noqa: BLE001 - the timed runs below report it
                pass
            for seed in range(n):
                try:
                    r = p.base_poses(target, method=method, seed=seed, config=cfg)
                    tried.append(r.tried_to_first)
                    t_first.append(r.time_to_first)
                    results.append(r)
                    ok += 1
                except Exception as e:  # noqa: BLE001 - reported, not hidden
                    row.setdefault("errors", []).append(f"{label}: {type(e).__name__}: {e}")
            row[label] = {"tried_to_first": stats(tried), "time_to_first": stats(t_first), "success": ok / n,
                          "stages": _mean_stages(results) if results else {}}
            if method == "inverse_reachability" and first is not None:
                row[label]["first_query_s"] = first
        a, u = row["inverse_reachability"], row["uniform"]
        if a["tried_to_first"].get("n") and u["tried_to_first"].get("n"):
            row["ratio_uniform_over_irm_mean_tried"] = u["tried_to_first"]["mean"] / a["tried_to_first"]["mean"]
            row["ratio_uniform_over_irm_median_time"] = u["time_to_first"]["median"] / a["time_to_first"]["median"]
        out[obj] = row
    irm = [r["inverse_reachability"]["tried_to_first"].get("mean") for r in out.values()]
    uni = [r["uniform"]["tried_to_first"].get("mean") for r in out.values()]
    if all(v is not None for v in irm + uni):
        out["all_targets"] = {"irm_mean_tried": float(np.mean(irm)), "uniform_mean_tried": float(np.mean(uni)),
                              "ratio_of_means": float(np.mean(uni) / np.mean(irm)),
                              "median_of_ratios": float(np.median(np.array(uni) / np.array(irm)))}
    return out


def _stage_line(stages: dict) -> str:
    total = sum(stages.values()) or 1.0
    return ", ".join(f"{k} {1e3 * v:.2f} ms ({100 * v / total:.0f}%)" for k, v in sorted(stages.items(), key=lambda kv: -kv[1]))


def print_grasps(gr: dict, profile: bool) -> None:
    print("\ngrasps() on table_mugs, left arm, base fixed (cold: a fresh Planner's first call):")
    for k, v in gr.items():
        print(f"  {k}: cold {1e3 * v['cold_s']:.1f} ms; warm {ms(v['warm'])}; cold/warm {v['cold_over_warm']:.2f}x; "
              f"{v['valid']} valid of {v['tested']} tested ({v['stored']} stored), success {100 * v['success']:.0f}%")
        if "cold_cpu_s" in v:
            print(f"    in CPU time: cold {1e3 * v['cold_cpu_s']:.1f} ms; warm median {1e3 * v['warm_cpu_median_s']:.1f} ms; "
                  f"cold/warm {v['cold_over_warm_cpu']:.2f}x")
        if not v.get("root_manifest", True):
            print("    (its grasp store predates the root manifest: its first open reads every dataset's attributes)")
        if v.get("format_version", 2) < 2:
            print("    (its grasp store is of format 1: a first call reads 8 datasets, not the query table; rebuild it)")
        if profile:
            print(f"    warm stages: {_stage_line(v['stages_warm'])}")
            print(f"    cold stages: {_stage_line(v['stages_cold'])} (checkers built inside the stages that first use them)")


def print_base_poses(bp: dict, profile: bool) -> None:
    print("\nbase_poses() in apartment, left arm, first_only: candidates tried to the first verified placement, time to it")
    for obj, row in bp.items():
        if obj == "all_targets":
            print(f"  all targets: mean candidates tried {row['irm_mean_tried']:.1f} (inverse reachability) vs "
                  f"{row['uniform_mean_tried']:.1f} (uniform): {row['ratio_of_means']:.1f}x fewer; median of the "
                  f"per-target ratios {row['median_of_ratios']:.1f}x")
            continue
        for label, v in row.items():
            if isinstance(v, dict):
                t = v["tried_to_first"]
                extra = f"  first query {1e3 * v['first_query_s']:.1f} ms" if "first_query_s" in v else ""
                print(f"  {obj:17s} {label:28s} tried mean {t.get('mean', float('nan')):6.1f} median {t.get('median', float('nan')):5.1f}"
                      f"  time {ms(v['time_to_first'])}  success {100 * v['success']:.0f}%{extra}")
                if profile and v.get("stages"):
                    print(f"  {'':17s}   stages per query: {_stage_line(v['stages'])}")
        if "ratio_uniform_over_irm_mean_tried" in row:
            print(f"  {obj:17s} uniform / inverse reachability: {row['ratio_uniform_over_irm_mean_tried']:.1f}x the candidates, "
                  f"{row['ratio_uniform_over_irm_median_time']:.2f}x the median time to the first")
        for e in row.get("errors", [])[:3]:
            print(f"  {obj:17s} error: {e[:160]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", default=os.environ.get("COCOA_DB_DIR", "db"), help="database folder")
    ap.add_argument("--build", action="store_true", help="build the missing databases first")
    ap.add_argument("--runs", type=int, default=50, help="seeds per navigation pair, repetitions per grasp query")
    ap.add_argument("--seeds", type=int, default=50, help="seeds of the uniform base sampler")
    ap.add_argument("--json", default=None, help="write the figures as JSON here")
    ap.add_argument("--only", default=None, help="comma list of navigation,grasps,base_poses,arm_motion")
    ap.add_argument("--profile", action="store_true",
                    help="also print where each query's time goes, per stage (grasps, base_poses)")
    args = ap.parse_args(argv)

    from cocoa_db.robot import load_robot

    robot = load_robot()
    db = Path(args.db)
    if args.build:
        build_missing(db, robot)
    only = set(args.only.split(",")) if args.only else {"navigation", "grasps", "base_poses", "arm_motion"}
    report = {"uptime_start": uptime(), "cpus": os.cpu_count()}
    print(f"load at start: {report['uptime_start']}")
    if "navigation" in only:
        nav = report["navigation"] = bench_navigation(robot, args.runs)
        print("\nnavigate() in apartment (RRTConnect unless noted; total query time):")
        for k, v in nav.items():
            if "time" in v:
                print(f"  {k:28s} success {100 * v['success']:.0f}%  {ms(v['time'])}  length median {v['length_m'].get('median', float('nan')):.2f} m")
            else:
                print(f"  {k:28s} -> PlanningFailed({v['reason']}) in {1e3 * v['time_s']:.1f} ms")
    if "grasps" in only:
        report["grasps"] = bench_grasps(robot, db, args.runs)
        print_grasps(report["grasps"], args.profile)
    if "base_poses" in only:
        report["base_poses"] = bench_base_poses(robot, db, args.seeds)
        print_base_poses(report["base_poses"], args.profile)
    if "arm_motion" in only:
        # the roadmap (built in --db if missing) against RRTConnect and KPIECE1: benchmarks/_arm_motion.py
        from _arm_motion import bench as bench_arm_roadmap, print_report as print_arm_roadmap

        am = report["arm_motion"] = bench_arm_roadmap(robot, db, args.runs)
        print()
        print_arm_roadmap(am)
    report["uptime_end"] = uptime()
    print(f"\nload at end: {report['uptime_end']}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

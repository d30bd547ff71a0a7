"""Arm motion out of the tuck: the roadmap against RRTConnect and KPIECE1, same goals and seeds.

    .venv/bin/python benchmarks/_arm_motion.py [--db DIR] [--runs 50] [--samples 4000] [--json out.json]

(also ``benchmarks/queries.py --only arm_motion``). table_mugs, the left arm tucked, ``--runs``
seeded random joint goals that are collision-free and put the tool above the table (z > 0.85 m),
the same for every planner; query ``k`` has seed ``k``. Planners, each on the same Planner (so
on the same cached collision model):

- ``roadmap``: the default, ``roadmap.left_arm.h5`` in ``--db`` (built there with ``--samples``
  if missing), the clear checks kept between queries as the Planner keeps them;
- ``roadmap_no_memo``: the same with that memory emptied before every query (each query checks
  every node and edge it uses);
- ``rrtconnect`` and ``kpiece`` (KPIECE1), the OMPL planners, with no roadmap.

Each planner first answers one untimed query to another goal (the store is opened, OMPL
imported). Printed per planner: median, p95 and max of the whole query (IK-free: joint goals),
success, how many plans came from the roadmap, the path length and trajectory duration; the
ratios of the medians and p95s against the roadmap; the load before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

PLANNERS = ("roadmap", "roadmap_no_memo", "rrtconnect", "kpiece")


def _stats(xs) -> dict:
    xs = np.asarray(xs, dtype=float)
    if not len(xs):
        return {"n": 0}
    return {"n": int(len(xs)), "median": float(np.median(xs)), "p95": float(np.percentile(xs, 95)),
            "max": float(xs.max()), "mean": float(xs.mean())}


def ensure_roadmap(db: Path, robot, samples: int) -> dict:
    """Build ``roadmap.left_arm.h5`` in ``db`` with ``samples`` if it is missing; its size."""
    from cocoa_db.generators import roadmap as gen
    from cocoa_db.stores import roadmap as store

    db.mkdir(parents=True, exist_ok=True)
    p = store.path(db, "left_arm")
    built = None
    if not p.is_file():
        rep = gen.build(gen.RoadmapConfig(manipulator="left_arm", samples=samples), db, robot=robot, progress=False)
        built = {"seconds": round(rep.seconds, 2), "workers": rep.workers, "load": os.getloadavg()[0]}
    t = store.open(p, robot, "left_arm")
    return {"path": str(p), "samples": t.config.get("samples"), "nodes": len(t.nodes), "edges": len(t.edges),
            "bytes": p.stat().st_size, "built_now": built}


def goals_above_table(planner, robot, n: int, seed: int = 0) -> list:
    """``n`` seeded joint goals of the left arm: collision-free, the tool above the table."""
    arm = robot.manipulator("left_arm")
    ch = planner.arm_checker(arm)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        g = rng.uniform(arm.lower, arm.upper)
        if not ch.in_collision(g) and robot.frame_poses(arm.full_configuration(g, planner.q), [arm.tool_frame])[0][2, 3] > 0.85:
            out.append(g)
    return out


def _run(p, goals, name: str, warm_goal) -> dict:
    cfg = replace(p.arm_motion_config, planner="roadmap" if name.startswith("roadmap") else name)
    checker = p.arm_checker("left_arm")
    try:
        p.arm_motion("left_arm", None, warm_goal, seed=10_000, config=cfg)
    except Exception:  # noqa: BLE001 - only a warm-up
        pass
    times, lengths, durations, used, errors = [], [], [], Counter(), []
    for k, g in enumerate(goals):
        if name == "roadmap_no_memo":
            checker.roadmap_memo.clear()
        t = time.perf_counter()
        try:
            plan = p.arm_motion("left_arm", None, g, seed=k, config=cfg)
            used[plan.planner] += 1
            lengths.append(plan.length)
            durations.append(plan.duration)
        except Exception as e:  # noqa: BLE001 - counted and reported
            errors.append(f"goal {k}: {type(e).__name__}: {e}"[:200])
        times.append(time.perf_counter() - t)
    return {"time_s": _stats(times), "success": (len(goals) - len(errors)) / len(goals), "planner_used": dict(used),
            "length_rad": _stats(lengths), "duration_s": _stats(durations), "errors": errors[:5]}


def bench(robot, db, runs: int = 50, samples: int = 4000) -> dict:
    """Every planner of :data:`PLANNERS` on the same ``runs`` goals and seeds (module docstring)."""
    from cocoa_db.query import Planner

    db = Path(db)
    out = {"load_start": os.getloadavg(), "store": ensure_roadmap(db, robot, samples), "runs": runs}
    p = Planner(robot, db, "table_mugs")
    goals = goals_above_table(p, robot, runs + 1)
    warm, goals = goals[-1], goals[:-1]
    for name in PLANNERS:
        out[name] = _run(p, goals, name, warm)
    base = out[PLANNERS[0]]["time_s"]
    for name in PLANNERS[1:]:
        t = out[name]["time_s"]
        if t.get("n") and base.get("n"):
            out[name]["ratio_to_roadmap"] = {"median": t["median"] / base["median"], "p95": t["p95"] / base["p95"]}
    out["load_end"] = os.getloadavg()
    return out


def print_report(r: dict) -> None:
    rm = r["store"]
    print(f"arm_motion() on table_mugs, left arm, from the tuck to {r['runs']} free goals above the table "
          f"(load {r['load_start'][0]:.2f} at start, {r['load_end'][0]:.2f} at end)")
    print(f"  roadmap store: {rm['nodes']:,} nodes, {rm['edges']:,} edges ({rm['samples']} samples), "
          f"{rm['bytes'] / 1024:.0f} KiB" + (f", built now in {rm['built_now']['seconds']} s" if rm["built_now"] else ""))
    for name in PLANNERS:
        v = r[name]
        t = v["time_s"]
        ratio = v.get("ratio_to_roadmap")
        print(f"  {name:16s} median {1e3 * t['median']:7.1f} ms  p95 {1e3 * t['p95']:7.1f} ms  max {1e3 * t['max']:7.1f} ms"
              f"  success {100 * v['success']:5.1f}%  used {v['planner_used']}"
              f"  path median {v['length_rad'].get('median', float('nan')):.2f} rad"
              f"  duration median {v['duration_s'].get('median', float('nan')):.2f} s"
              + (f"  (x{ratio['median']:.1f} median, x{ratio['p95']:.1f} p95 the roadmap's)" if ratio else ""))
        for e in v["errors"][:3]:
            print(f"    {e}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", default=os.environ.get("COCOA_DB_DIR", "db"), help="database folder (the roadmap is built there if missing)")
    ap.add_argument("--runs", type=int, default=50, help="goals (one query each per planner)")
    ap.add_argument("--samples", type=int, default=4000, help="samples of a roadmap built here")
    ap.add_argument("--json", default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    from cocoa_db.robot import load_robot

    r = bench(load_robot(), args.db, args.runs, args.samples)
    print_report(r)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The three scenarios over many seeds: success rate, wall and planning time, placement errors.

    .venv/bin/python benchmarks/scenarios.py [--db DIR] [--seeds 10] [--workers 2] [--cycle 0.005] [--json out.json]

Each scenario (shelf, mugs, mobile) runs for seeds 0..N-1 on the simulated controller at the
given cycle time (5 ms by default, as in tests/test_scenarios.py; 1 ms is the real bus rate), and
the mobile scenario once more on wheel odometry alone (``localize_on_arrival=False``, the
thesis's setup), so the two are compared in the same run. The small scenario databases are
built in ``--db`` if missing (``cocoa-db scenario`` does the same). Figures: per scenario the
success rate, the reasons of the failures, the median and maximum wall time per run and
planning time per run, the median and maximum placement error of the objects in the successful
runs (from the simulation's true joint states), and for the mobile runs the largest odometry error: the one each
localization found on arrival, or (odometry alone) the one at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np


def _one(args):
    name, seed, db, cycle, localize = args
    from cocoa_db.query.execute import ExecutionConfig
    from cocoa_db.query.scenarios import ScenarioConfig, run_scenario

    cfg = ScenarioConfig(seed=seed, snapshots=False, verbose=False, localize_on_arrival=localize,
                         execution=ExecutionConfig(cycle_time=cycle))
    t = time.perf_counter()
    d = run_scenario(name, db, None, cfg).to_dict()
    wall = time.perf_counter() - t
    errors = [o["position_error_m"] for o in d["objects"].values() if o.get("position_error_m") is not None]
    # the odometry's error: found on arrival by each localization, else (odometry alone) at the end
    odo = [st["detail"]["odometry_error_m"] for st in d["steps"] if st["kind"] == "sense"]
    if not odo and name == "mobile" and d.get("base", {}).get("odometry_error_m") is not None:
        odo = [d["base"]["odometry_error_m"]]
    return {"scenario": name, "localize": localize, "seed": seed, "success": d["success"], "reason": d["reason"],
            "wall_s": wall, "planning_s": d["planning"]["total_s"], "errors_m": errors,
            "odometry_error_m": odo}


def _summary(rows) -> dict:
    ok = [r for r in rows if r["success"]]
    errs = np.concatenate([r["errors_m"] for r in ok]) if ok else np.zeros(0)   # of the successful runs
    odo = [e for r in rows for e in r["odometry_error_m"]]
    return {"runs": len(rows), "success": len(ok), "success_rate": len(ok) / max(1, len(rows)),
            "failures": {r["seed"]: r["reason"][:120] for r in rows if not r["success"]},
            "wall_s_median": float(np.median([r["wall_s"] for r in rows])),
            "wall_s_max": float(np.max([r["wall_s"] for r in rows])),
            "planning_s_median": float(np.median([r["planning_s"] for r in rows])),
            "placement_error_mm_median": float(1e3 * np.median(errs)) if len(errs) else None,
            "placement_error_mm_max": float(1e3 * np.max(errs)) if len(errs) else None,
            "odometry_error_mm_max": float(1e3 * max(odo)) if odo else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", default="/tmp/cocoa-scenario-bench-db", help="scenario databases (built if missing)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds per scenario")
    ap.add_argument("--workers", type=int, default=2, help="runs in parallel")
    ap.add_argument("--cycle", type=float, default=0.005, help="controller cycle time, s")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args(argv)

    from cocoa_db.cli.scenario_cmds import ensure_databases

    db = Path(args.db)
    db.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    ensure_databases(["shelf", "mugs", "mobile"], db, workers=args.workers, progress=False, echo=lambda m: None)
    print(f"databases ready in {time.perf_counter() - t:.1f} s ({db})")
    print("load at start:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    jobs = [(n, s, str(db), args.cycle, True) for n in ("shelf", "mugs", "mobile") for s in range(args.seeds)]
    jobs += [("mobile", s, str(db), args.cycle, False) for s in range(args.seeds)]
    t = time.perf_counter()
    if args.workers > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("forkserver")) as ex:
            rows = list(ex.map(_one, jobs))
    else:
        rows = [_one(j) for j in jobs]
    print(f"{len(rows)} runs in {time.perf_counter() - t:.1f} s on {args.workers} workers, cycle {1e3 * args.cycle:g} ms")
    report = {}
    for name, localize, label in (("shelf", True, "shelf"), ("mugs", True, "mugs"),
                                  ("mobile", True, "mobile (localized on arrival)"),
                                  ("mobile", False, "mobile (wheel odometry alone)")):
        s = report[label] = _summary([r for r in rows if r["scenario"] == name and r["localize"] == localize])
        odo = "" if s["odometry_error_mm_max"] is None else \
            f", odometry error {'on arrival' if localize else 'at the end'} up to {s['odometry_error_mm_max']:.1f} mm"
        print(f"  {label:32s} {s['success']}/{s['runs']} succeed; wall median {s['wall_s_median']:.1f} s "
              f"(max {s['wall_s_max']:.1f}), planning median {s['planning_s_median']:.2f} s; placement error (successes) "
              f"median {s['placement_error_mm_median']:.1f} mm, max {s['placement_error_mm_max']:.1f} mm{odo}")
        for seed, reason in s["failures"].items():
            print(f"      seed {seed}: {reason}")
    print("load at end:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": report, "runs": rows}, indent=2, default=float))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())

"""Measure the figure of issue 19: the viewer is up within 3 s with CoCoA and a 0.04 m
reachability map loaded; print the points drawn and the seconds.

    cocoa-db build reachability --xyz-delta 0.04 --out /tmp/reach04      # once (~3-4 min on 2 cores)
    .venv/bin/python benchmarks/viewer.py --db /tmp/reach04
    .venv/bin/python benchmarks/viewer.py --db /tmp/reach04 --repeats 5 --browser --json

Each run is a fresh process (imports included), timed from the parent's spawn to the child
reporting that the server serves the scene, the robot and the map: "up". The child also
reports its own phases (imports, Planner, Viewer). The peer, measured in the same run the same
way, is the smallest viser viewer of the same robot: a server with CoCoA's URDF in
``ViserUrdf`` and nothing else. ``--browser`` also times, once per run, a headless Chromium
from launch to its first settled frame of the viewer (what a user waits for before seeing it).
Medians over the repeats, with the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

VIEWER = r"""
import time, json, sys
t0 = time.perf_counter()
from cocoa_db.query import Planner
from cocoa_db.query.viewer import Viewer, ViewerConfig
t1 = time.perf_counter()
planner = Planner(None, sys.argv[1], "apartment")
t2 = time.perf_counter()
viewer = Viewer(planner, ViewerConfig(port=0, slice_height=None if sys.argv[2] == "cut" else 10.0))
t3 = time.perf_counter()
out = {"imports_s": t1 - t0, "planner_s": t2 - t1, "viewer_s": t3 - t2, "in_process_s": t3 - t0,
       "points": viewer.reach.drawn if viewer.reach is not None else 0,
       "voxels": len(viewer.reach.values) if viewer.reach is not None else 0}
print("READY " + json.dumps(out), flush=True)
if sys.argv[3] == "browser":
    from cocoa_db.query.viewer import Camera, HeadlessBrowser, settled_render
    tb = time.perf_counter()
    with HeadlessBrowser(viewer.url, width=640, height=480) as b:
        client = b.wait_for_client(viewer.server)
        settled_render(client, Camera((3.2, 0.4, 2.6), (1.2, 2.2, 0.7)), 640, 480)
    print("FRAME " + json.dumps({"first_frame_s": time.perf_counter() - tb}), flush=True)
viewer.close()
"""

PEER = r"""
import time, json
t0 = time.perf_counter()
from pathlib import Path
import viser
from viser.extras import ViserUrdf
from cocoa_db.robot.loader import DEFAULT_URDF
t1 = time.perf_counter()
server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
ViserUrdf(server, Path(DEFAULT_URDF), root_node_name="/")
t2 = time.perf_counter()
print("READY " + json.dumps({"imports_s": t1 - t0, "viewer_s": t2 - t1, "in_process_s": t2 - t0}), flush=True)
server.stop()
"""


def load() -> list:
    return [round(x, 2) for x in os.getloadavg()]


def timed_child(script: str, args: list) -> dict:
    """Spawn ``python -c script args``; seconds from spawn to its READY line, and what it reported."""
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                         text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    info = None
    for line in p.stdout:
        if line.startswith("READY "):
            up = time.perf_counter() - t0
            info = json.loads(line[6:])
            info["up_s"] = up
        elif line.startswith("FRAME ") and info is not None:
            info.update(json.loads(line[6:]))
    p.wait(120)
    if info is None:
        raise SystemExit(f"the child failed (status {p.returncode}): run it by hand to see why")
    return info


def median(runs: list, key: str) -> float:
    vals = [r[key] for r in runs if key in r]
    return round(statistics.median(vals), 3) if vals else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", required=True, type=Path, help="folder holding reachability.left_arm.h5 (0.04 m)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--browser", action="store_true", help="also time a headless Chromium's first settled frame")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    store = a.db / "reachability.left_arm.h5"
    if not store.is_file():
        raise SystemExit(f"no {store}: build it with `cocoa-db build reachability --xyz-delta 0.04 --out {a.db}`")
    with __import__("h5py").File(store, "r") as f:
        delta = float(f["grid_delta"][()])
    load_before = load()
    rows = {"viewer (cut at the shoulder)": [], "viewer (whole map)": [], "peer: viser + URDF only": []}
    for k in range(a.repeats):
        browser = "browser" if a.browser and k == 0 else "none"
        rows["viewer (cut at the shoulder)"].append(timed_child(VIEWER, [str(a.db), "cut", browser]))
        rows["viewer (whole map)"].append(timed_child(VIEWER, [str(a.db), "all", "none"]))
        rows["peer: viser + URDF only"].append(timed_child(PEER, []))
    peer_up = median(rows["peer: viser + URDF only"], "up_s")
    result = {"store": str(store), "xyz_delta_m": delta, "repeats": a.repeats, "load_before": load_before,
              "load_after": load(), "cpus": os.cpu_count(), "rows": {}}
    for name, runs in rows.items():
        r = {key: median(runs, key) for key in ("up_s", "in_process_s", "imports_s", "planner_s", "viewer_s",
                                                "first_frame_s") if any(key in x for x in runs)}
        if "points" in runs[0]:
            r["points"], r["voxels"] = runs[0]["points"], runs[0]["voxels"]
        r["ratio_to_peer"] = round(r["up_s"] / peer_up, 2)
        result["rows"][name] = r
    if a.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"viewer start-up, {store} ({delta:g} m voxels), median of {a.repeats} fresh processes; "
          f"load {load_before} -> {result['load_after']} on {result['cpus']} CPUs")
    for name, r in result["rows"].items():
        pts = f"{r['points']:>7,} of {r['voxels']:,} voxels drawn" if "points" in r else " " * 27
        extra = (f"  (in the process {r['in_process_s']:.2f}: imports {r['imports_s']:.2f}, "
                 f"Planner {r.get('planner_s', 0):.2f}, viewer {r['viewer_s']:.2f})")
        ff = f"  first browser frame {r['first_frame_s']:.1f} s" if "first_frame_s" in r else ""
        print(f"  {name:<30} up {r['up_s']:5.2f} s  x{r['ratio_to_peer']:.2f} peer  {pts}{extra}{ff}")
    worst = max(r["up_s"] for n, r in result["rows"].items() if n.startswith("viewer"))
    print(f"  target: up <= 3 s: {'met' if worst <= 3.0 else 'NOT met'} ({worst:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Grasp database builds at the default sampling: time per object, grasps tested per second.

Builds ``grasp.left_gripper.<object>.h5`` for every library object with the default
:class:`~cocoa_db.generators.grasp.GraspConfig` (OpenRAVE's sampling: 0.02 m grid on the grown
box, 4 rolls, standoffs 0 and 0.025 m; 25 robustness samples) on the default executor (a process
per CPU), and checks the issue's bars: at most 60 s per object, at least 20 force-closure grasps
per object, handle and body grasps on the mug, none on a sphere much larger than the opening.
The machine is shared: the load (``uptime``) is printed before and after.

    python benchmarks/grasp.py [--objects mug,can] [--workers N] [--out DIR] [--scaling]

``--scaling`` also builds the mug with 1 worker and prints the speed-up of the default.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:  # pragma: no cover
        return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def mug_classes(gs) -> tuple[int, int]:
    """(handle, body) grasps: every finger contact beyond the mug wall (r > 0.041 m) / on it."""
    r = np.linalg.norm(gs.contacts[..., :2], axis=-1)
    fingers = gs.contact_links >= 1
    handle = sum(bool(np.all(r[g][fingers[g]] > 0.041)) for g in range(len(gs)))
    body = sum(bool(np.all(r[g][fingers[g]] < 0.0405)) for g in range(len(gs)))
    return handle, body


def main(argv=None) -> int:
    import trimesh

    from cocoa_db import stores
    from cocoa_db.generators.grasp import GraspConfig, build
    from cocoa_db.objects import GraspObject, ObjectLibrary
    from cocoa_db.robot import load_robot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default="all")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--scaling", action="store_true")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="grasp-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    lib = ObjectLibrary()
    names = lib.resolve(args.objects)
    robot = load_robot()
    cfg = GraspConfig()
    print(f"before: {load()}")
    print(f"config: grid {cfg.grid_spacing} m, padding {cfg.box_padding} m, {len(cfg.rolls)} rolls, standoffs "
          f"{list(cfg.standoffs)} m, robustness {cfg.robust_samples} samples, workers {args.workers or os.cpu_count()}")
    print(f"{'object':8s} {'rays':>5s} {'tested':>7s} {'fc':>5s} {'time s':>7s} {'tested/s':>9s}  bars")
    ok = True
    rows = []
    for name in names:
        obj = lib.load(name)
        res = build(cfg, out, obj=obj, robot=robot, workers=args.workers, progress=False)
        gs = stores.grasp.open(res.path)
        bars = [f"<=60s {'ok' if res.seconds <= 60 else 'FAIL'}", f">=20 fc {'ok' if res.counts['force_closure'] >= 20 else 'FAIL'}"]
        ok &= res.seconds <= 60 and res.counts['force_closure'] >= 20
        if name == "mug":
            handle, body = mug_classes(gs)
            bars.append(f"handle {handle} body {body} {'ok' if handle and body else 'FAIL'}")
            ok &= handle > 0 and body > 0
        rows.append(res)
        print(f"{name:8s} {res.counts['rays']:5d} {res.counts['tested']:7d} {res.counts['force_closure']:5d} {res.seconds:7.1f} "
              f"{res.rate('tested'):9.1f}  {', '.join(bars)}  (median robustness {np.median(gs.robustness):.2f}, "
              f"best epsilon {gs.epsilon.max() if len(gs) else 0:.3f})")
    total = sum(r.seconds for r in rows)
    print(f"total {total:.1f} s for {len(rows)} objects; median {np.median([r.seconds for r in rows]):.1f} s per object, "
          f"{sum(r.counts['tested'] for r in rows) / total:.1f} grasps tested per second overall")
    # a sphere much larger than the opening (0.4 m across; the open fingertips are 0.12 m apart)
    sphere = GraspObject("big_sphere", trimesh.creation.icosphere(subdivisions=3, radius=0.2), 2.0, 0.5)
    coarse = GraspConfig(grid_spacing=0.05)
    t = time.perf_counter()
    res = build(coarse, out, obj=sphere, robot=robot, workers=args.workers, progress=False)
    print(f"big_sphere (r 0.2 m, grid 0.05 m): {res.counts['force_closure']} force-closure grasps of {res.counts['tested']} tested in "
          f"{time.perf_counter() - t:.1f} s  {'ok' if res.counts['force_closure'] == 0 else 'FAIL'}")
    ok &= res.counts['force_closure'] == 0
    if args.scaling:
        mug = lib.load("mug")
        w1 = out / "one-worker"
        w1.mkdir(exist_ok=True)
        one = build(cfg, w1, obj=mug, robot=robot, workers=1, progress=False)
        base = next((r for r in rows if r.details['object'] == "mug"), None)
        if base is None:
            base = build(cfg, out, obj=mug, robot=robot, workers=args.workers, progress=False)
        same = all(np.array_equal(a, b) for a, b in zip(
            (stores.grasp.open(one.path).epsilon, stores.grasp.open(one.path).T_object_gripper),
            (stores.grasp.open(base.path).epsilon, stores.grasp.open(base.path).T_object_gripper)))
        print(f"mug: 1 worker {one.seconds:.1f} s, {base.workers} workers {base.seconds:.1f} s: "
              f"speed-up {one.seconds / base.seconds:.2f}x; same datasets: {same}")
        ok &= same
    print(f"after: {load()}")
    print(f"stores in {out}")
    print("all bars met" if ok else "SOME BARS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Per-step wall times of the Panda, UR5 and PR2 (example-robot-data, files unmodified; the UR5
with the SRDF `robot setup` writes) through the `cocoa-db` command line, at a given resolution.

Run: ``.venv/bin/python benchmarks/stock_robots.py [--xyz-delta 0.15] [--samples 2000] [--workers 2]``.
Prints one line per robot and step (seconds, the command's exit code) and the load average
before and after: the machine is shared, so compare steps within one run.

Issue 15's reachability figure (0.04 m, 72 rotations, every self-collision-free solution counted,
``cocoa-db build reachability --workers 2``), CoCoA's left arm in the same run as the peer:

    .venv/bin/python benchmarks/stock_robots.py --robots cocoa,ur5,panda --only "build reachability" --xyz-delta 0.04

(the UR5's ``robot setup`` still runs first, untimed in that figure: the stock UR5 SRDF has no groups).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
CLI = str(Path(sys.executable).with_name("cocoa-db"))


def steps(name: str, erd: Path, db: Path, a) -> list[tuple[str, list]]:
    run = ["--workers", str(a.workers), "--quiet"]
    if name == "cocoa":      # the built-in robot, the peer of the stock arms' figures
        return [(f"build reachability {a.xyz_delta} m", ["build", "reachability", "--manipulator", "left_arm",
                                                         "--out", str(db), "--xyz-delta", str(a.xyz_delta), *run])]
    urdf = {"panda": "panda_description/urdf/panda.urdf", "ur5": "ur_description/urdf/ur5_robot.urdf",
            "pr2": "pr2_description/urdf/pr2.urdf"}[name]
    srdf = {"panda": erd / "panda_description/srdf/panda.srdf", "ur5": db / "ur5.srdf",
            "pr2": erd / "pr2_description/srdf/pr2.srdf"}[name]
    R = ["--urdf", str(erd / urdf), "--srdf", str(srdf)]
    arm = "left_arm" if name == "pr2" else "arm"
    free = ["--free-index", "6"] if name == "panda" else []
    out = []
    if name == "ur5":
        out.append(("robot setup", ["robot", "setup", "--urdf", str(erd / urdf), "-o", str(srdf), "--samples", "20000"]))
    out += [("robot", ["robot", *R]),
            ("ik-test", ["ik-test", *R, "--manipulator", arm, "--samples", str(a.samples), *free]),
            ("build ik", ["build", "ik", *R, "--manipulator", arm, "--samples", str(a.samples), *free, "--out", str(db)]),
            (f"build reachability {a.xyz_delta} m", ["build", "reachability", *R, "--manipulator", arm, "--out", str(db),
                                                     "--xyz-delta", str(a.xyz_delta), *run]),
            ("build inverse-reachability", ["build", "inverse-reachability", *R, "--manipulator", arm, "--out", str(db), *run])]
    if name != "ur5":
        model = ["--contact-model", "soft"] if name == "pr2" else []
        out.append(("build grasp mug", ["build", "grasp", *R, "--gripper", arm, "--object", "mug", "--out", str(db),
                                        "--robust-samples", "0", *model, *run]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--xyz-delta", type=float, default=0.15)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--robots", default="panda,ur5,pr2", help="comma separated: panda, ur5, pr2, cocoa (the built-in arm)")
    ap.add_argument("--only", default="", help="run only the steps whose label starts with this (the UR5's robot setup always runs)")
    a = ap.parse_args(argv)
    from cocoa_db.robot.stock import robots_dir

    erd = robots_dir()
    print(f"load before: {os.getloadavg()}")
    for name in a.robots.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            db = Path(tmp)
            for label, args in steps(name, erd, db, a):
                if a.only and not label.startswith(a.only) and label != "robot setup":
                    continue
                la = os.getloadavg()[0]
                t = time.perf_counter()
                p = subprocess.run([CLI, *args], capture_output=True, text=True)
                dt = time.perf_counter() - t
                note = "" if p.returncode == 0 else " " + (p.stderr.strip().splitlines() or [""])[-1][:150]
                print(f"{name:6s} {label:32s} {dt:8.1f} s  exit {p.returncode}  load {la:.1f} -> {os.getloadavg()[0]:.1f}{note}",
                      flush=True)
            for s in sorted(db.glob("*.h5")) if not a.only else ():
                t = time.perf_counter()
                p = subprocess.run([CLI, "verify", str(s)], capture_output=True, text=True)
                print(f"{name:6s} verify {s.name:25s} {time.perf_counter() - t:8.1f} s  exit {p.returncode}", flush=True)
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Issue 18's figures: a real ``cocoa-db build reachability`` killed at 20 random moments.

1. SIGKILL (the driver alone, as the OOM killer would) at 20 uniform random moments of an
   uninterrupted build's duration, then ``--resume``: every store is compared dataset by dataset
   (bytes and sha256) with the uninterrupted one.
2. SIGINT to the whole process group (Ctrl-C) at 20 random moments: the exit code, the time from
   the signal to the exit, the "interrupted" line, no "Exception ignored", no process left.
3. The price of durable chunks: the same tiny generator written through ``stores`` (segment
   files, fsync per chunk) and, as the peer, straight h5py appends with a flush per chunk (the
   previous layout), medians of 5, as a ratio.

    python benchmarks/hardening.py [--kills 20] [--xyz-delta 0.2]

Prints medians, ratios and the load (os.getloadavg()).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COCOA = [sys.executable, "-m", "cocoa_db.cli.main"]


def _datasets(path):
    from cocoa_db import stores

    with stores.open_store(path) as s:
        return {n: (s[n].tobytes(), s.dataset_attrs(n)["sha256"]) for n in s.names()}


def _pids_in_group(pgid):
    out = subprocess.run(["ps", "-eo", "pid=,pgid=,stat="], capture_output=True, text=True).stdout.splitlines()
    return [int(a) for a, b, st in (l.split() for l in out if l.strip()) if int(b) == pgid and "Z" not in st]


def _start(out, args):
    env = dict(os.environ, COCOA_DB_PROGRESS_INTERVAL="0.5")
    return subprocess.Popen(COCOA + ["build", "reachability", "--out", str(out), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)


def kills(n, args, rng, t_ref, ref, root):
    same, resumed = 0, []
    for k in range(n):
        out = root / f"kill{k}"
        p = _start(out, args)
        time.sleep(float(rng.uniform(0.02, 1.0)) * t_ref)
        os.kill(p.pid, signal.SIGKILL)
        p.communicate()
        t0 = time.time()
        while _pids_in_group(p.pid) and time.time() - t0 < 10:
            time.sleep(0.1)
        r = subprocess.run(COCOA + ["build", "reachability", "--out", str(out), *args, "--resume", "--json", "--quiet"],
                           capture_output=True, text=True)
        store = out / "reachability.left_arm.h5"
        ok = r.returncode == 0 and _datasets(store) == ref
        same += ok
        resumed.append(r.stdout.count('"resumed_chunks"') and int(r.stdout.split('"resumed_chunks":')[1].split("}")[0]))
        print(f"  SIGKILL {k + 1:2d}: resumed {resumed[-1]} chunks, identical: {ok}" + ("" if ok else f" {r.stderr[-300:]}"))
    return same, resumed


def ctrl_c(n, args, rng, t_ref, root):
    rows = []
    for k in range(n):
        out = root / f"int{k}"
        p = _start(out, args)
        time.sleep(float(rng.uniform(0.02, 0.8)) * t_ref)        # while it runs (the load varies)
        os.killpg(p.pid, signal.SIGINT)
        t_sig = time.time()
        _, err = p.communicate(timeout=60)
        dt = time.time() - t_sig
        time.sleep(0.5)
        left = _pids_in_group(p.pid)
        ok = p.returncode in (0, 130) and "Exception ignored" not in err and "Traceback" not in err and not left
        line = err.count("interrupted")
        rows.append((p.returncode, dt, line, left, ok))
        print(f"  SIGINT {k + 1:2d}: exit {p.returncode} in {dt:.2f} s, {line} interrupted line(s), left {left}"
              + ("" if ok else f"\n{err[-1500:]}"))
    return rows


def write_overhead(root, reps=5):
    """Seconds to write 10 chunks of (20000, 8) through stores vs straight h5py appends (peer)."""
    import h5py

    from cocoa_db import stores

    rng = np.random.default_rng(0)
    arrays = [rng.normal(size=(20000, 8)) for _ in range(10)]
    hdr = dict(format="cocoa-db/bench", format_version=1, robot_hash="h", manipulator="a", config={},
               generator_version="1")
    t_ours, t_peer = [], []
    for r in range(reps):
        t0 = time.perf_counter()
        w = stores.create(root / f"o{r}.h5", **hdr)
        for i, a in enumerate(arrays):
            w.append("x", a)
            w.mark_done(i)
        w.commit()
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        with h5py.File(root / f"p{r}.h5", "w") as f:
            ds = f.create_dataset("x", shape=(0, 8), dtype="f8", maxshape=(None, 8), chunks=(4096, 8), compression="gzip",
                                  compression_opts=4, shuffle=True, fletcher32=True)
            for a in arrays:
                n = ds.shape[0]
                ds.resize(n + len(a), axis=0)
                ds[n:] = a
                f.flush()
        t_peer.append(time.perf_counter() - t0)
    return float(np.median(t_ours)), float(np.median(t_peer))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--only-write", action="store_true", help="Only the write-cost comparison.")
    ap.add_argument("--only-sigint", action="store_true", help="Only the Ctrl-C part.")
    ap.add_argument("--xyz-delta", type=float, default=0.2)
    ap.add_argument("--poses-per-chunk", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=18)
    a = ap.parse_args()
    args = ["--xyz-delta", str(a.xyz_delta), "--poses-per-chunk", str(a.poses_per_chunk), "--workers", "2"]
    rng = np.random.default_rng(a.seed)
    print(f"load at start {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if a.only_write:
            ours, peer = write_overhead(root)
            print(f"durable chunks: 10 x (20000, 8) through stores {ours * 1e3:.0f} ms vs straight h5py appends "
                  f"{peer * 1e3:.0f} ms (median of 5): ratio {ours / peer:.2f}; load {os.getloadavg()}")
            return
        t0 = time.perf_counter()
        subprocess.run(COCOA + ["build", "reachability", "--out", str(root / "ref"), *args, "--quiet"], check=True)
        t_ref = time.perf_counter() - t0
        ref = _datasets(root / "ref" / "reachability.left_arm.h5")
        print(f"uninterrupted build: {t_ref:.1f} s, {len(ref)} datasets")
        if a.only_sigint:
            rows = ctrl_c(a.kills, args, rng, t_ref, root)
            print(f"SIGINT: {sum(r[0] == 130 for r in rows)} exit 130, clean {sum(r[4] for r in rows)}/{a.kills}")
            return
        same, resumed = kills(a.kills, args, rng, t_ref, ref, root)
        print(f"SIGKILL at {a.kills} random moments: {same}/{a.kills} resumed to identical datasets; "
              f"{sum(r > 0 for r in resumed)} of them after chunks were merged (resumed chunks: median "
              f"{np.median(resumed):.0f}, max {max(resumed)}), the others while the robot loaded or planned")
        rows = ctrl_c(a.kills, args, rng, t_ref, root)
        stopped = [r for r in rows if r[0] == 130]
        dts = [r[1] for r in stopped]
        print(f"SIGINT to the group at {a.kills} random moments: {len(stopped)} exit 130 "
              f"({a.kills - len(stopped)} had finished: exit 0), clean {sum(r[4] for r in rows)}/{a.kills}; "
              f"signal to exit median {np.median(dts):.2f} s, max {max(dts):.2f} s "
              f"({max(dts) / t_ref:.2f} x the build's duration)" if dts else "no run was interrupted")
        ours, peer = write_overhead(root)
        print(f"durable chunks: 10 x (20000, 8) through stores {ours * 1e3:.0f} ms vs straight h5py appends "
              f"{peer * 1e3:.0f} ms (median of 5): ratio {ours / peer:.2f}")
    print(f"load at end {os.getloadavg()}")


if __name__ == "__main__":
    main()

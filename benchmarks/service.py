"""Load test of ``cocoa-db serve`` on loopback against the in-process Planner and the one-shot CLI.

    .venv/bin/python benchmarks/service.py --db DIR [--build] [--workers 2] [--requests 400] [--soak 600]
    .venv/bin/python benchmarks/service.py --db DIR --overhead-only      # the warm overhead only, ~1 min

Runs 1, 16 and 64 concurrent clients (threads, one connection each) with a mixed workload
(grasps, base poses, navigation, 1,000-pose IK batches), bounded by ``--requests`` per level
and ``--max-seconds``; prints per endpoint p50, p95, p99, throughput and errors, each worker's
resident memory before and after; the warm HTTP overhead against the same in-process calls;
10,000-pose IK batches in JSON and .npy against the in-process batch; and the one-shot CLI on
the same queries. ``--soak S`` then runs 16 clients for S seconds and reports memory growth.
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import httpx  # noqa: E402
import numpy as np  # noqa: E402

GOAL = None  # set from the best placement


def build_db(out: Path, robot) -> None:
    """The coarse knife databases of the tests (tests/conftest.py knife_db)."""
    from cocoa_db.generators import inverse_reachability as irm
    from cocoa_db.generators import reachability as reach
    from cocoa_db.generators import grasp
    from cocoa_db.objects import load_object

    rep = reach.build(reach.ReachabilityConfig(manipulator="left_arm", xyz_delta=0.15, free_inc=0.2), out, robot=robot,
                      executor="serial", progress=False)
    irm.build(irm.InverseReachabilityConfig(manipulator="left_arm"), out, reachability=rep.path, robot=robot,
              executor="serial", progress=False)
    grasp.build(grasp.GraspConfig(grid_spacing=0.04, robust_samples=0, standoffs=(0.0,)), out, obj=load_object("knife"),
                robot=robot, executor="serial", progress=False)


def start_server(db, workers: int, fast: tuple = ("auto", "auto", "loop")):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    state = tempfile.mkdtemp(prefix="bench-state-")
    proc = subprocess.Popen([sys.executable, "-m", "cocoa_db.cli.main", "serve", "--db", str(db), "--port", str(port),
                             "--workers", str(workers), "--state-dir", state, "--log-level", "warning", "--timeout", "30",
                             "--http", fast[0], "--loop", fast[1], "--run-on", fast[2]],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            httpx.get(url + "/healthz", timeout=5)
            break
        except httpx.TransportError:
            time.sleep(0.2)
    return proc, url


def worker_pids(proc, workers: int) -> list:
    if workers == 1:
        return [proc.pid]
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True).stdout.split()
    pids = []
    for p in map(int, out):   # the children but multiprocessing's resource tracker
        with open(f"/proc/{p}/cmdline", "rb") as f:
            if b"resource_tracker" not in f.read():
                pids.append(p)
    return pids


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q)) if len(x) else float("nan")


class Workload:
    """The mixed requests, in a fixed rotation: grasps, base poses, navigation, a 1,000-pose IK batch."""

    def __init__(self, url, scene_id, place, ik_rows):
        self.url, self.scene_id, self.place, self.ik_rows = url, scene_id, place, ik_rows

    def request(self, c, k: int):
        kind = ("grasps", "base-poses", "navigate", "ik")[k % 4]
        body = {"grasps": {"object": "knife", "scene_id": self.scene_id},
                "base-poses": {"target": "knife"},
                "navigate": {"goal": list(self.place.base_pose), "seed": k % 7},
                "ik": {"arm": "left_arm", "poses": self.ik_rows[:1000]}}[kind]
        return kind, c.post(f"/v1/{kind}", json=body)


def _client_loop(work: Workload, next_k, end: float, record) -> None:
    """One client: its own connection, requests ``next_k()`` (None: done) until ``end`` (monotonic)."""
    with httpx.Client(base_url=work.url, timeout=60.0) as c:
        while time.monotonic() < end:
            k = next_k()
            if k is None:
                return
            t0 = time.perf_counter()
            try:
                kind, r = work.request(c, k)
                ok = r.status_code == 200
            except httpx.HTTPError:
                kind, ok = "transport", False
            record(kind, time.perf_counter() - t0, ok)


def _process_client(work, counter, requests, end, out) -> None:
    recs = []

    def next_k():
        with counter.get_lock():
            if counter.value >= requests:
                return None
            counter.value += 1
            return counter.value - 1

    _client_loop(work, next_k, end, lambda kind, dt, ok: recs.append((kind, dt, ok)))
    out.put(recs)


def run_level(work: Workload, clients: int, requests: int, max_seconds: float, procs: bool = False) -> dict:
    """``clients`` concurrent clients (threads of this process, or with ``procs`` processes of
    their own: no GIL shared by the clients, whose hand-offs otherwise add to the measured tail)
    sharing ``requests`` requests, for at most ``max_seconds``."""
    lat: dict = {}
    errors: dict = {}
    lock = threading.Lock()
    end = time.monotonic() + max_seconds

    def record(kind, dt, ok):
        with lock:
            lat.setdefault(kind, []).append(dt)
            if not ok:
                errors[kind] = errors.get(kind, 0) + 1

    t0 = time.perf_counter()
    if procs:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        counter, out = ctx.Value("q", 0), ctx.Queue()
        ps = [ctx.Process(target=_process_client, args=(work, counter, requests, end, out)) for _ in range(clients)]
        for p in ps:
            p.start()
        for _ in ps:
            for rec in out.get():
                record(*rec)
        for p in ps:
            p.join()
    else:
        counter = iter(range(requests))

        def next_k():
            with lock:
                return next(counter, None)

        threads = [threading.Thread(target=_client_loop, args=(work, next_k, end, record)) for _ in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    wall = time.perf_counter() - t0
    return {"lat": lat, "errors": errors, "wall": wall}


def print_level(clients: int, res: dict) -> None:
    total = sum(len(v) for v in res["lat"].values())
    print(f"\n{clients} concurrent clients: {total} requests in {res['wall']:.1f} s "
          f"({total / res['wall']:.1f} req/s), errors {sum(res['errors'].values())} {res['errors']}, {load()}")
    print(f"  {'endpoint':<12} {'n':>5} {'p50 ms':>9} {'p95 ms':>9} {'p99 ms':>9} {'p99/p50':>8} {'req/s':>7}")
    for kind, v in sorted(res["lat"].items()):
        print(f"  {kind:<12} {len(v):>5} {pct(v, 50):>9.1f} {pct(v, 95):>9.1f} {pct(v, 99):>9.1f} "
              f"{pct(v, 99) / pct(v, 50):>8.2f} {len(v) / res['wall']:>7.1f}")


def median_time(fn, n: int) -> float:
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def load() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


def server_run(r, part: str = "run") -> float:
    """A span of the server's ``server-timing`` header of response ``r``, s (NaN without one)."""
    spans = dict(p.strip().split(";dur=") for p in r.headers.get("server-timing", "").split(",") if ";dur=" in p)
    return float(spans[part]) / 1e3 if part in spans else float("nan")


def warm_overhead(url, planner, place, scene_id, n: int) -> None:
    """The same query in-process and over HTTP, interleaved (in-process, HTTP, in-process, ...)
    so both see the same load; the overhead is the median of the paired differences. The
    client's own share (decoding the answer and rebuilding the result) is timed on the bytes."""
    import orjson

    from cocoa_db.query import Planner
    from cocoa_db.query.client import Client
    from cocoa_db.query.service import wire

    p2 = Planner(planner.robot, planner.db_dir, "apartment", q=place.q, base_pose=place.base_pose)
    c = Client(url, scene_id=None)
    cs = Client(url, scene_id=scene_id)
    goal = [float(v) for v in place.base_pose]
    rows = [("grasps", lambda: p2.grasps("knife"), lambda: cs.grasps("knife"),
             ("/v1/grasps", {"object": "knife", "scene_id": scene_id}), wire.grasps_from_wire),
            ("base_poses", lambda: planner.base_poses("knife"), lambda: c.base_poses("knife"),
             ("/v1/base-poses", {"target": "knife"}), wire.placements_from_wire),
            ("navigate", lambda: planner.navigate(None, place.base_pose), lambda: c.navigate(None, place.base_pose),
             ("/v1/navigate", {"goal": goal, "rate_hz": 50.0}), wire.navigation_from_wire)]
    print(f"\nwarm, one client, {n} interleaved pairs (Client over HTTP vs the in-process Planner), {load()}:")
    print(f"  {'query':<12} {'in-process ms':>14} {'HTTP ms':>9} {'overhead ms':>12} {'client decode ms':>17} "
          f"{'answer KB':>10} {'run paired ms':>14} {'run alone':>9} {'hop ms':>9} {'outside ms':>13}")
    print("  (run: the server's on its planner thread, query + wire + plan + encoding, paired: in the interleaved\n"
          "   Client calls, alone: in back-to-back raw requests; hop: queued for that thread;\n"
          "   outside: the raw request's round trip minus the run: loopback, HTTP parsing, routing, thread hops)")
    replies = []     # each Client request's reply, read after the timed loop (parsing inside it would be timed)
    for client in (c, cs):
        client._conns.hooks.append(replies.append)
    for name, local, remote, (path, body), from_wire in rows:
        local(), remote()
        a, b = [], []
        replies.clear()
        for _ in range(n):
            for fn, out in ((local, a), (remote, b)):
                t0 = time.perf_counter()
                fn()
                out.append(time.perf_counter() - t0)
        runs = [server_run(r) for r in replies]      # the server's run of each, and its phases (server-timing)
        phases = {part: [server_run(r, part) for r in replies] for part in ("scene", "query", "wire", "plan", "app")}
        paired_run = np.median(runs)
        paired = {k: np.array(v) for k, v in phases.items()}
        paired_runs = np.array(runs)
        total, run, wait = [], [], []
        for _ in range(n):   # the same request raw: the server's own account (server-timing)
            t0 = time.perf_counter()
            r = c._conns.request("POST", path, orjson.dumps(body))
            total.append(time.perf_counter() - t0)
            run.append(server_run(r))
            wait.append(server_run(r, "wait"))
        raw = r.content     # in the Client's encoding (msgpack; JSON without msgpack)
        decode = median_time(lambda: from_wire(r.json()), n)
        diff = np.median(np.subtract(b, a))
        print(f"  {name:<12} {np.median(a) * 1e3:>14.2f} {np.median(b) * 1e3:>9.2f} {diff * 1e3:>12.2f} "
              f"{decode * 1e3:>17.2f} {len(raw) / 1e3:>10.1f} {paired_run * 1e3:>11.2f} {np.median(run) * 1e3:>9.2f} "
              f"{np.median(wait) * 1e3:>9.2f} {np.median(np.subtract(total, run)) * 1e3:>13.2f}")
        app = paired.pop("app")
        print("  " + " " * 12 + "  server phases, paired, median ms: " + ", ".join(
            f"{k} {1e3 * np.median(v):.2f}" for k, v in paired.items())
            + f"; the app around the run (body, validation, routing, thread hops) {1e3 * np.median(app - paired_runs):.2f}"
            + f"; outside the app (loopback, HTTP, client) {1e3 * np.median(np.subtract(b, app)):.2f}")
    empty_requests(c, n)
    c.close()
    cs.close()


def empty_requests(c, n: int) -> None:
    """Requests that do (almost) nothing: what HTTP itself costs (loopback, parsing, routing, the client)."""
    rows = {"GET /v1/none (404, no route)": lambda: c._conns.request("GET", "/v1/none", None),
            "GET /healthz (the planner thread)": lambda: c._conns.request("GET", "/healthz", None),
            "GET /v1/none, httpx (for comparison)": lambda: c._http.get("/v1/none")}
    for name, fn in rows.items():
        print(f"  empty request {name:<36} {median_time(fn, n) * 1e3:>7.2f} ms")


def ik_throughput(url, planner, ik_T, repeats: int) -> None:
    from cocoa_db.query.client import Client

    solver = planner.ik_solver("left_arm")
    c = Client(url)
    runs = {"local": lambda: solver.solve(ik_T), "json": lambda: c.ik("left_arm", ik_T, binary=False),
            "npy": lambda: c.ik("left_arm", ik_T, binary=True)}
    times: dict = {k: [] for k in runs}
    for fn in runs.values():
        fn()
    for _ in range(repeats):   # interleaved, so that the three see the same load
        for k, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    local, js, npy = (float(np.median(times[k])) for k in runs)
    n = len(ik_T)
    print(f"\nIK, {n} poses per batch, median of {repeats}, {load()}:")
    print(f"  in-process {n / local:>9.0f} poses/s ({local * 1e3:.0f} ms)")
    print(f"  HTTP JSON  {n / js:>9.0f} poses/s ({js * 1e3:.0f} ms): {100 * local / js:.0f}% of in-process")
    print(f"  HTTP .npy  {n / npy:>9.0f} poses/s ({npy * 1e3:.0f} ms): {100 * local / npy:.0f}% of in-process")
    c.close()


def one_shot_cli(db, place) -> None:
    x, y, yaw = place.base_pose
    cmds = {"base-placement": ["base-placement", "--db", str(db), "--object", "knife", "--json"],
            "navigate": ["navigate", "--start", "1.2", "2.2", "0", "--goal", str(x), str(y), str(yaw), "--json"]}
    print("\none-shot CLI (a new process each: load, answer, exit):")
    for name, args in cmds.items():
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "cocoa_db.cli.main", *args], capture_output=True, check=True)
        print(f"  cocoa-db {name:<16} {time.perf_counter() - t0:.2f} s")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", type=Path, default=None, help="databases (default: build the coarse knife set)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--requests", type=int, default=400, help="requests per concurrency level")
    ap.add_argument("--max-seconds", type=float, default=120.0, help="time cap per level")
    ap.add_argument("--soak", type=float, default=0.0, help="seconds of 16-client load after the levels")
    ap.add_argument("--overhead-only", action="store_true",
                    help="only the warm HTTP overhead against in-process and the empty requests (about 1 min)")
    ap.add_argument("--http", default="auto", choices=["auto", "httptools", "h11"], help="the service's HTTP parser")
    ap.add_argument("--loop", default="auto", choices=["auto", "uvloop", "asyncio"], help="the service's event loop")
    ap.add_argument("--run-on", default="loop", choices=["loop", "thread"], help="where the service runs queries")
    ap.add_argument("--pairs", type=int, default=40, help="interleaved pairs per query in the overhead table")
    ap.add_argument("--levels", default="1,16,64", help="concurrent clients of the load test, comma-separated")
    ap.add_argument("--client-procs", action="store_true",
                    help="the load test's clients as processes (default: threads of this process, sharing its GIL)")
    ap.add_argument("--load-only", action="store_true",
                    help="only the load test's levels (no overhead table, IK batches or one-shot CLI)")
    args = ap.parse_args(argv)

    from cocoa_db.query import Planner
    from cocoa_db.robot import load_robot
    from cocoa_db.spatial import transforms_to_rows

    robot = load_robot()
    db = args.db
    if db is None:
        db = Path(tempfile.mkdtemp(prefix="bench-db-"))
        build_db(db, robot)
    planner = Planner(robot, db, "apartment")
    place = planner.base_poses("knife").best
    arm = robot.manipulator("left_arm")
    rng = np.random.default_rng(0)
    q = np.tile(np.asarray(robot.q_home, dtype=float), (10_000, 1))
    q[:, arm.indices] = rng.uniform(arm.lower, arm.upper, (10_000, arm.dof))
    ik_T = np.array([np.linalg.inv(a) @ b for a, b in (robot.frame_poses(qi, [arm.base_frame, arm.tool_frame]) for qi in q)])
    ik_rows = transforms_to_rows(ik_T).tolist()

    proc, url = start_server(db, args.workers, (args.http, args.loop, args.run_on))
    try:
        with httpx.Client(base_url=url, timeout=30) as c:
            scene_id = c.post("/v1/scenes").json()["scene_id"]
            c.put(f"/v1/scenes/{scene_id}/state", json={"q": place.q.tolist(), "base_pose": list(place.base_pose)})
        pids = worker_pids(proc, args.workers)
        print(f"cocoa-db serve, {args.workers} workers on {os.cpu_count()} cores, --http {args.http} --loop {args.loop} "
              f"--run-on {args.run_on}, "
              f"database {db}, {load()}")
        work = Workload(url, scene_id, place, ik_rows)
        run_level(work, 4, 40, 60)       # warm every worker's stores
        gc.collect()
        gc.freeze()     # this process's Planner and robot: no full collection of them stalls the client threads
        if args.overhead_only:
            warm_overhead(url, planner, place, scene_id, args.pairs)
            return
        before = {p: rss_mib(p) for p in pids}
        for clients in (int(v) for v in args.levels.split(",")):
            print_level(clients, run_level(work, clients, args.requests, args.max_seconds, args.client_procs))
        after = {p: rss_mib(p) for p in pids}
        print("\nworker memory (RSS, MiB) before -> after the load test: "
              + ", ".join(f"[{p}] {before[p]:.0f} -> {after[p]:.0f}" for p in pids))
        if args.load_only:
            return
        warm_overhead(url, planner, place, scene_id, args.pairs)
        ik_throughput(url, planner, ik_T, 5)
        one_shot_cli(db, place)
        if args.soak > 0:
            start = {p: rss_mib(p) for p in pids}
            res = run_level(work, 16, 10 ** 9, args.soak, args.client_procs)
            end = {p: rss_mib(p) for p in pids}
            print_level(16, res)
            print(f"\nsoak {args.soak:.0f} s: worker memory " + ", ".join(
                f"[{p}] {start[p]:.0f} -> {end[p]:.0f} MiB ({100 * (end[p] / start[p] - 1):+.1f}%)" for p in pids))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()

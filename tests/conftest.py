"""Shared fixtures: the built-in robot and the small test arm, loaded once per session."""

from __future__ import annotations

import os
from pathlib import Path

# As in the CLI: one BLAS thread per process (set before numpy loads); figures off-screen.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")

TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def robot():
    from cocoa_db.robot import load_robot

    return load_robot()


@pytest.fixture(scope="session")
def left_arm(robot):
    return robot.manipulator("left_arm")


@pytest.fixture(scope="session")
def small_robot():
    from cocoa_db.robot import load_robot

    return load_robot(TEST_DATA / "small_arm.urdf", TEST_DATA / "small_arm.srdf")


@pytest.fixture(scope="session")
def roadmap_db(tmp_path_factory, robot):
    """A coarse roadmap of the left arm (600 samples, ~380 nodes; a few seconds)."""
    from cocoa_db.generators import roadmap

    out = tmp_path_factory.mktemp("roadmap_db")
    roadmap.build(roadmap.RoadmapConfig(manipulator="left_arm", samples=600), out, robot=robot, executor="serial",
                  progress=False)
    return out


@pytest.fixture(scope="session")
def knife_db(tmp_path_factory, robot):
    """Coarse databases for the apartment's knife: reachability at 0.15 m / 72 rotations, its
    inverse, the knife's grasps (about 6 s)."""
    from cocoa_db.generators import inverse_reachability as irm
    from cocoa_db.generators import reachability as reach
    from cocoa_db.generators import grasp
    from cocoa_db.objects import load_object

    out = tmp_path_factory.mktemp("knife_db")
    rep = reach.build(reach.ReachabilityConfig(manipulator="left_arm", xyz_delta=0.15, free_inc=0.2), out, robot=robot,
                      executor="serial", progress=False)
    irm.build(irm.InverseReachabilityConfig(manipulator="left_arm"), out, reachability=rep.path, robot=robot,
              executor="serial", progress=False)
    grasp.build(grasp.GraspConfig(grid_spacing=0.04, robust_samples=0, standoffs=(0.0,)), out, obj=load_object("knife"),
                robot=robot, executor="serial", progress=False)
    return out


class Server:
    """A real ``cocoa-db serve`` on a free loopback port, stopped by :meth:`stop` (the fixtures do)."""

    def __init__(self, db, state_dir, *, workers: int = 1, token: str | None = None, extra=()):
        import socket
        import subprocess
        import sys

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = token
        cmd = [sys.executable, "-m", "cocoa_db.cli.main", "serve", "--db", str(db), "--port", str(self.port),
               "--workers", str(workers), "--state-dir", str(state_dir), "--log-level", "warning",
               "--timeout", "60", *extra]   # a budget no loaded machine runs out of (the 504 test asks for its own)
        env = dict(os.environ)
        env.pop("COCOA_DB_TOKEN", None)
        if token:
            env["COCOA_DB_TOKEN"] = token
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.wait_ready()

    def headers(self) -> dict:
        return {"authorization": f"Bearer {self.token}"} if self.token else {}

    def wait_ready(self, timeout: float = 120.0) -> None:
        import time

        import httpx

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited: {self.proc.stderr.read().decode()[-2000:]}")
            try:
                httpx.get(self.url + "/healthz", headers=self.headers(), timeout=5.0)
                return
            except httpx.TransportError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError("the server did not answer within its start-up time")

    def stop(self) -> None:
        import signal
        import subprocess

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stderr.close()

"""``cocoa-db serve --viewer``: the viewer beside the service, driven live by the executions that
``/v1/executions`` starts, with the commanded pose as a ghost (cocoa_db.query.viewer.live).

One real service with its viewer on free loopback ports; the viewer's state is read from the
status it writes from its own scene nodes, and one frame from its own headless browser
(skipped without Chromium). Every process started here is ended here."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

pytest.importorskip("viser", reason="the viewer needs viser (pip install 'cocoa-db[viewer]')")
pytest.importorskip("yourdfpy", reason="the viewer's robot needs yourdfpy (pip install 'cocoa-db[viewer]')")

from cocoa_db.query.client import Client  # noqa: E402
from cocoa_db.query.viewer import Camera, find_chromium, project_points  # noqa: E402
from cocoa_db.query.viewer.live import read_status, request_renders  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait(predicate, timeout_s: float):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        out = predicate()
        if out:
            return out
        time.sleep(0.1)
    return predicate()


def test_serve_viewer_follows_an_execution_with_its_ghost(knife_db, tmp_path):
    from conftest import Server

    port = _free_port()
    state = tmp_path / "state"
    state.mkdir()
    server = Server(knife_db, state, extra=["--viewer", "--viewer-port", str(port)])
    viewer_pid = None
    try:
        status = _wait(lambda: read_status(state), 120)
        assert status is not None, "the viewer wrote no status"
        viewer_pid = status["pid"]
        assert status["url"].startswith(f"http://127.0.0.1:{port}") and status["ghost"] is None
        start = np.array(status["robot"]["position"][:2])
        c = Client(server.url)
        nav = c.navigate(None, (start[0] + 2.0, start[1], 0.3))     # a 2 m drive: its middle lasts a few looks of the viewer
        run = c.execute(nav.plan_id)
        eid = run["execution_id"]
        events = list(c.events(eid))             # the service's own stream, to its end
        assert events[-1]["type"] == "end"
        end = _wait(lambda: (lambda s: s if s["state"] == "succeeded" else None)(read_status(state)), 30)
        assert end is not None and end["execution_id"] == eid and end["events"] >= 2, read_status(state)
        goal = np.asarray(nav.goal[:2])
        robot_xy = np.array(end["robot"]["position"][:2])
        assert np.linalg.norm(robot_xy - goal) < 0.05, (robot_xy, goal)      # moved to where the drive ended
        trail = np.asarray(end["trail"])         # where the viewer drew the robot, event by event
        # the viewer draws the newest of the events it finds at each look (it may skip some), never more
        assert len(trail) == end["events"] <= sum(e["type"] == "joint_state" for e in events)
        # live, on the way: a drawn position that is neither end. The simulation runs faster than
        # real time (numba kernels: a 2 m drive in well under a second) and the viewer looks every
        # 0.1 s, so the one drawn on the way may be in the final approach (2.8 cm from the goal in
        # one CI run): more than 1 mm from both ends.
        assert any(min(np.linalg.norm(p - start), np.linalg.norm(p - goal)) > 1e-3 for p in trail), trail
        ghost = end["ghost"]
        assert ghost["visible"] and len(ghost["q"]) == len(end["robot"]["q"])
        assert np.linalg.norm(np.array(ghost["position"][:2]) - robot_xy) < 0.05   # the demand, where the robot is at rest
        c.close()
        if find_chromium() is None:
            pytest.skip("no Chromium (Debian: apt-get install chromium): the render of the followed robot is not checked")
        _check_render(state, tmp_path, goal)
    finally:
        server.stop()
        if viewer_pid is not None:
            assert _wait(lambda: not _alive(viewer_pid), 15), f"the viewer (pid {viewer_pid}) outlived the service"


def _check_render(state, tmp_path, goal) -> None:
    """One frame through the viewer's own browser, looking at where the drive ended: the robot and
    its ghost are drawn there (hiding them empties the robot's box)."""
    W, H = 400, 300
    cam = Camera((goal[0] - 2.0, goal[1] - 2.5, 2.5), (goal[0], goal[1], 0.7))
    shots = {k: str(tmp_path / f"{k}.png") for k in ("all", "no_robot", "none")}
    hide = {"all": ["names"], "no_robot": ["names", "robot"], "none": ["names", "robot", "ghost"]}
    done = request_renders(state, [{"path": p, "camera": [list(cam.position), list(cam.look_at)], "size": [W, H],
                                    "hide": hide[k]} for k, p in shots.items()])
    assert done["error"] is None, done
    from PIL import Image

    img = {k: np.asarray(Image.open(p).convert("RGB")).astype(int) for k, p in shots.items()}
    corners = np.array([[goal[0] + dx, goal[1] + dy, z] for dx in (-0.5, 0.5) for dy in (-0.5, 0.5) for z in (0.0, 1.6)])
    uv = project_points(cam, corners, W, H)
    u0, v0 = np.clip(np.floor(np.nanmin(uv, axis=0)).astype(int), 0, [W, H])
    u1, v1 = np.clip(np.ceil(np.nanmax(uv, axis=0)).astype(int), 0, [W, H])
    box = (slice(v0, v1), slice(u0, u1))

    def changed(a, b):
        return int((np.abs(img[a] - img[b]).sum(axis=2) > 40)[box].sum())

    robot_px, ghost_px = changed("all", "no_robot"), changed("no_robot", "none")
    assert robot_px > 200, robot_px        # the robot is drawn at the goal
    assert ghost_px > 200, ghost_px        # so is its ghost, without the robot in front of it
    assert changed("all", "none") > 0.8 * robot_px

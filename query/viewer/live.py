"""The viewer beside a running service: every execution the service starts drives the viewer's
robot (the measured joints and base pose), with the commanded pose as a ghost
(``cocoa-db view --follow-executions DIR``, which ``cocoa-db serve --viewer`` starts).

Renders on request: a client writes :data:`RENDER_REQUEST` (:func:`request_renders`) and the
viewer answers through a headless Chromium of its own, as ``cocoa-db view --screenshot`` does.

The service's workers write each execution's events to their shared state folder
(:mod:`cocoa_db.query.service.events` reads them), so the viewer sees executions of every
worker without a connection to the service, and the service needs no change to host it.
What the viewer shows is written to ``DIR/viewer.json`` (:data:`STATUS_FILE`) as it changes, from
the viser scene's own nodes: the robot's and the ghost's base poses, the joints, the execution
followed and the events applied.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np

from cocoa_db.query.service.events import follow_executions

__all__ = ["RENDER_DONE", "RENDER_REQUEST", "STATUS_FILE", "follow_service", "read_status", "request_renders"]

#: the file in the service's state folder that says what the viewer shows
STATUS_FILE = "viewer.json"
#: a request for renders: ``{"renders": [{"path", "camera": [[x, y, z], [tx, ty, tz]], "size"?: [w, h],
#: "hide"?: [layer or "ghost", ...]}]}``; answered by :data:`RENDER_DONE` ``{"written": [...], "error"}``
RENDER_REQUEST = "viewer.render.json"
RENDER_DONE = "viewer.render.done.json"
#: the status is rewritten at most this often while events come, s (and at each execution's end)
STATUS_EVERY_S = 0.1
#: robot positions kept in the status's ``trail`` (where the followed robot was drawn), the newest
TRAIL_LENGTH = 500


def _node(view) -> dict | None:
    """A RobotView's placement as the viser scene holds it: ``position (3,)`` m, ``wxyz (4,)``, visible."""
    if view is None:
        return None
    return {"position": np.asarray(view.frame.position, dtype=float).round(5).tolist(),
            "wxyz": np.asarray(view.frame.wxyz, dtype=float).round(6).tolist(), "visible": bool(view.frame.visible),
            "q": None if view.q is None else np.round(view.q, 6).tolist()}


def _write_status(viewer, path: Path, status: dict) -> None:
    status.update(pid=os.getpid(), url=viewer.url, wall=round(time.time(), 3), robot=_node(viewer.robot_view),
                  ghost=_node(viewer.command_view))
    _atomic_json(path, status)     # readers see the old status or the new one, whole


def read_status(state_dir) -> dict | None:
    """What the viewer beside the service at ``state_dir`` shows (None before it wrote anything)."""
    try:
        return json.loads((Path(state_dir) / STATUS_FILE).read_text())
    except FileNotFoundError:
        return None


def _atomic_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def request_renders(state_dir, renders: list, timeout_s: float = 120.0) -> dict:
    """Ask the viewer following the service at ``state_dir`` for renders through its own browser
    (:data:`RENDER_REQUEST`) and wait for its answer (TimeoutError after ``timeout_s``)."""
    root = Path(state_dir)
    (root / RENDER_DONE).unlink(missing_ok=True)
    _atomic_json(root / RENDER_REQUEST, {"renders": renders})
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            return json.loads((root / RENDER_DONE).read_text())
        except FileNotFoundError:
            time.sleep(0.1)
    raise TimeoutError(f"the viewer answered no render request within {timeout_s} s")


def _render_one(viewer, client, r: dict) -> None:
    from PIL import Image

    from cocoa_db.query.viewer.app import LAYERS
    from cocoa_db.query.viewer.browser import Camera, settled_render

    hide = list(r.get("hide", ()))
    shown = {name: bool(viewer.gui[f"layer_{name}"].value) for name in hide if name in LAYERS}
    ghost = viewer.command_view
    try:
        for name in shown:
            viewer.set_layer(name, False)
        if ghost is not None and "ghost" in hide:
            ghost.visible = False
        w, h = r.get("size", (640, 480))
        img = settled_render(client, Camera(*r["camera"]), int(w), int(h))
        Image.fromarray(img).save(r["path"])
    finally:
        for name, on in shown.items():
            viewer.set_layer(name, on)
        if ghost is not None:
            ghost.visible = True


def _serve_renders(viewer, root: Path, stop: threading.Event) -> None:
    """Answer render requests (one headless browser per request, ended after it)."""
    from cocoa_db.query.viewer.browser import HeadlessBrowser

    req_path = root / RENDER_REQUEST
    while not stop.wait(0.1):
        try:
            req = json.loads(req_path.read_text())
        except FileNotFoundError:
            continue
        req_path.unlink(missing_ok=True)
        done = {"written": [], "error": None}
        try:
            with HeadlessBrowser(viewer.url) as browser:
                client = browser.wait_for_client(viewer.server)
                for r in req["renders"]:
                    _render_one(viewer, client, r)
                    done["written"].append(r["path"])
        except Exception as exc:   # the answer says why; the viewer keeps following
            done["error"] = f"{type(exc).__name__}: {exc}"
        _atomic_json(root / RENDER_DONE, done)


def follow_service(viewer, state_dir, stop: threading.Event | None = None) -> threading.Thread:
    """Drive ``viewer`` from every execution started in the service's ``state_dir`` from now on
    (:meth:`Viewer.follow` on :func:`follow_executions`), in a thread, until ``stop`` is set;
    the status file says what it shows."""
    stop = stop or threading.Event()
    path = Path(state_dir) / STATUS_FILE
    status = {"execution_id": None, "events": 0, "state": "waiting", "trail": []}
    _write_status(viewer, path, status)

    def events():
        last = 0.0
        for ev in follow_executions(state_dir, stop):
            if ev["execution_id"] != status["execution_id"]:
                status.update(execution_id=ev["execution_id"], events=0, state="running", trail=[])
            yield ev          # the viewer draws it before asking for the next one
            kind = ev.get("type")
            if kind == "joint_state":
                status["events"] += 1
                # where the robot was drawn, kept between status writes (they are at most every STATUS_EVERY_S)
                status["trail"] = (status["trail"] + [_node(viewer.robot_view)["position"][:2]])[-TRAIL_LENGTH:]
            if kind == "end":
                status["state"] = ev.get("state")
            if kind == "end" or time.monotonic() - last >= STATUS_EVERY_S:
                last = time.monotonic()
                _write_status(viewer, path, status)

    thread = viewer.follow(events())
    threading.Thread(target=_serve_renders, args=(viewer, Path(state_dir), stop), daemon=True,
                     name="viewer-renders").start()
    thread.stop = stop
    return thread

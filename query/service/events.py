"""Reading the executions' event files of a service's state folder, outside the service: what
``cocoa-db view --follow-executions DIR`` (and so ``cocoa-db serve --viewer``) shows live.

Each execution appends one JSON line per event to ``DIR/executions/<id>.events``
(:mod:`.executions`); a reader takes only whole lines (up to the last newline), so it never parses
half an event. Imports nothing heavy: the viewer's process does not load the controller.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

#: how often a follower looks for new lines and new executions, s
POLL_S = 0.02


def tail_events(path, stop: threading.Event, poll_s: float = POLL_S, *, latest: bool = False):
    """The events (dicts) of one execution's event file as they are written, until its ``end``
    event or ``stop`` is set. ``latest``: of the ``joint_state`` events written since the last
    read only the newest (a live view that draws slower than 50 Hz shows now, not the past)."""
    path, offset = Path(path), 0
    while not stop.is_set():
        try:
            with open(path, "rb") as f:
                f.seek(offset)
                chunk = f.read()
        except FileNotFoundError:     # removed from the bounded state: nothing more will come
            return
        end = chunk.rfind(b"\n") + 1
        if not end:
            stop.wait(poll_s)
            continue
        offset += end
        events = [json.loads(line) for line in chunk[:end].splitlines()]
        states = [k for k, e in enumerate(events) if e.get("type") == "joint_state"]
        for k, event in enumerate(events):
            if latest and event.get("type") == "joint_state" and k != states[-1]:
                continue
            yield event
            if event.get("type") == "end":
                return


def follow_executions(state_dir, stop: threading.Event, poll_s: float = POLL_S, *, latest: bool = True):
    """The events of every execution started in the service's ``state_dir`` after this call, one
    execution after the other (the newest waiting one next), each with ``execution_id``; until
    ``stop`` is set. ``latest``: see :func:`tail_events`."""
    root = Path(state_dir) / "executions"
    seen = {p.stem for p in root.glob("*.events")}     # what ran before the follower started
    while not stop.is_set():
        waiting = []
        for p in root.glob("*.events"):
            if p.stem not in seen:
                try:
                    waiting.append((p.stat().st_mtime_ns, p))
                except FileNotFoundError:
                    continue
        if not waiting:
            stop.wait(poll_s)
            continue
        _, path = max(waiting)
        seen.add(path.stem)
        for event in tail_events(path, stop, poll_s, latest=latest):
            yield {**event, "execution_id": path.stem}

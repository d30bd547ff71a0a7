"""One worker process's Planners: the service's scene and the scene copies, over stores that are
reopened when a rebuild replaces them.

A rebuild writes ``NAME.h5.partial`` and renames it to ``NAME.h5``: the file's inode and
modification time change, and the folder's. :class:`StoreWatcher` stats the database folder on
every request (one ``stat``; the stores' own when it changed) and, when anything changed, the
next request gets a new :class:`~cocoa_db.query.Planner`, which opens the stores again on first
use. A request already running keeps the Planner (and the tables) it started with.

Every Planner of a worker is used from one thread (:attr:`WorkerPlanners.executor`): the
Planner caches collision checkers and OMPL seeds a process-wide generator, so two queries at
once in one process would neither be safe nor give the same answer for the same seed. The
worker processes (``--workers N``) answer in parallel.
"""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from cocoa_db import stores
from cocoa_db.errors import CocoaError, CorruptDatabase, DatabaseError
from cocoa_db.spatial import rows_to_transforms

#: scene-copy Planners a worker keeps built (each holds its scene's collision checkers)
MAX_SCENE_PLANNERS = 16
#: the store folder's files are stat-ed again at least this often, s (:meth:`StoreWatcher.current`)
RESCAN_S = 1.0
#: ... and on every request while the folder changed within this, s (file times tick coarsely)
COARSE_S = 0.1


class StoreWatcher:
    """The stores ``db_dir/*.h5``: their stat signature, and each file's health (checked once per change)."""

    def __init__(self, db_dir):
        self.db_dir = None if db_dir is None else Path(db_dir)
        self.required = tuple(sorted(self.signature()))       #: the stores present at start
        self._health: dict = {}                                 # name -> (stat key, "ok" or error text)
        self._folder = None                                     # the folder's stat key at the last scan
        self._scanned = -RESCAN_S                               # time.monotonic() of the last scan
        self._last: dict = {}                                   # the last scan's signature

    def current(self) -> dict:
        """:meth:`signature`, scanned again only when it may have changed: a rename into the
        folder (a rebuild's) or a store added or removed changes the folder's own stat, one
        ``stat`` instead of one per store (~1 us against ~7, several times that after an idle).
        File times tick coarsely, so while the folder changed within :data:`COARSE_S` every call
        scans; and every :data:`RESCAN_S` at the latest (a store rewritten in place)."""
        if self.db_dir is None:
            return {}
        st = os.stat(self.db_dir)
        folder = (st.st_ino, st.st_mtime_ns, st.st_ctime_ns)
        now = time.monotonic()
        if folder != self._folder or now - self._scanned > RESCAN_S or time.time() - st.st_ctime < COARSE_S:
            self._last, self._folder, self._scanned = self.signature(), folder, now
        return self._last

    def signature(self) -> dict:
        """``{file name: (inode, size, mtime_ns, ctime_ns)}`` of every store in the folder (ctime
        too: an in-place write whose mtime was put back still changes it)."""
        if self.db_dir is None:
            return {}
        out = {}
        with os.scandir(self.db_dir) as it:
            for e in it:
                if e.name.endswith(".h5") and e.is_file():
                    st = e.stat()
                    out[e.name] = (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        return out

    def health(self) -> dict:
        """``{file name: "ok" | error}``: every store opened and its checksums verified (once per
        version of the file); a required store that disappeared is ``"missing"``."""
        sig = self.signature()
        out = {}
        for name in sorted(set(sig) | set(self.required)):
            if name not in sig:
                out[name] = f"DatabaseError: {name} is missing from {self.db_dir}"
                continue
            cached = self._health.get(name)
            if cached is None or cached[0] != sig[name]:
                try:
                    stores.verify(self.db_dir / name)
                    status = "ok"
                except CorruptDatabase as exc:
                    status = f"CorruptDatabase: {with_rebuild_command(exc, self.db_dir)}"
                except CocoaError as exc:
                    status = f"{type(exc).__name__}: {exc}"
                cached = self._health[name] = (sig[name], status)
            out[name] = cached[1]
        return out

    def stores(self) -> list:
        """Each store as ``cocoa-db info --json`` prints it, with its ``checksum`` and ``status``."""
        out = []
        for name, status in self.health().items():
            path = self.db_dir / name
            entry = {"path": str(path), "status": status}
            if status == "ok":
                entry.update(stores.info(path))
                with stores.open_store(path, verify=False) as s:
                    entry["checksum"] = s.attrs["checksum"]
            out.append(entry)
        return out


class WorkerPlanners:
    """The Planners of one worker process (module docstring). Use them only on :attr:`executor`."""

    def __init__(self, config, robot):
        self.config = config
        self.robot = robot
        self.watcher = StoreWatcher(config.db_dir)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")
        self._signature = None
        self._base = None
        self._copies: OrderedDict = OrderedDict()    # (scene_id, version) -> Planner

    def _fresh(self, scene=None, q=None, base_pose=None):
        from cocoa_db.query import Planner

        return Planner(self.robot, self.config.db_dir, self.config.scene if scene is None else scene, q=q,
                       base_pose=base_pose)

    def base(self):
        """The Planner of the service's scene, new when a store changed since the last request."""
        sig = self.watcher.current()
        if self._base is None or sig != self._signature:
            self._base = self._fresh()
            self._signature = sig
            self._copies.clear()
        return self._base

    def for_scene(self, doc: dict | None):
        """The Planner of a scene copy ``doc`` (:mod:`.scenes`), or the service's for None."""
        base = self.base()
        if doc is None:
            return base
        key = (doc["scene_id"], doc["version"])
        if key in self._copies:
            self._copies.move_to_end(key)
            return self._copies[key]
        p = build_scene_planner(base.with_scene(q=doc["q"], base_pose=doc["base_pose"]), doc)
        self._copies[key] = p
        while len(self._copies) > MAX_SCENE_PLANNERS:
            self._copies.popitem(last=False)
        return p


def build_scene_planner(planner, doc: dict):
    """``planner`` (a new Planner of the service's scene, :meth:`Planner.with_scene`, sharing the
    service Planner's opened stores) with the edits of scene copy ``doc`` applied."""
    for name, edit in doc["edits"].items():
        present = name in planner.scene.object_names
        if edit is None:
            if present:
                planner.remove_object(name)
            continue
        T = rows_to_transforms(edit["pose"])
        if present and planner.scene.object(name).kind == edit["kind"]:
            planner.move_object(name, T)
        else:
            if present:
                planner.remove_object(name)
            planner.add_object(name, edit["kind"], T)
    return planner


def rebuild_command(path) -> str | None:
    """The command that rebuilds the store at ``path``, from its file name (the stores' ``path``
    functions spell it): for a file too damaged to say it itself. None for another name."""
    path = Path(path)
    parts = path.name.split(".")
    module = getattr(stores, parts[0], None) if parts[-1] == "h5" else None
    if module is None or parts[0] not in ("grasp", "ik", "inverse_reachability", "reachability"):
        return None
    if parts[0] == "grasp":
        return module.rebuild_command(parts[-2], path.parent) if len(parts) == 4 else None
    return module.rebuild_command(parts[1], path.parent) if len(parts) == 3 else None


def with_rebuild_command(exc: CorruptDatabase, db_dir) -> CorruptDatabase:
    """``exc``, or (when its message names no ``cocoa-db`` command) a CorruptDatabase naming the
    rebuild command of the store of ``db_dir`` its message starts with."""
    text = str(exc)
    if "cocoa-db " in text or db_dir is None:
        return exc
    for name in sorted(os.listdir(db_dir)):
        full = str(Path(db_dir) / name)
        if text.startswith(full) or text.startswith(name):
            cmd = rebuild_command(full)
            if cmd:
                return CorruptDatabase(f"{text}: `{cmd}`")
    return exc


def require_db(config) -> None:
    if config.db_dir is None:
        raise DatabaseError("the service runs without databases (start it with --db DIR)")

"""State every worker process sees: scene copies, plans and executions in one shared folder.

uvicorn's ``--workers N`` runs N processes on one socket, so any worker gets any request. What
one request creates, another worker must find: each entry is a file in ``state_dir/<kind>/``,
written atomically (a temporary file, then :func:`os.replace`), so a reader sees the old
version or the new one, never half. Each kind is bounded by count and by age since last use
(reading an entry touches it; the least recently used go first). Replicas on several machines
share this state only if they share the folder.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import secrets
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

from cocoa_db.query.service.errors import NotFound
from cocoa_db.stores.hdf5 import STABLE_NS

KINDS = ("scenes", "plans", "executions")
#: a worker prunes each kind at most this often, s
PRUNE_EVERY_S = 0.5
#: a worker marks an entry used (its mtime) at most this often, s: a use is one ``utime`` (a
#: metadata write) that a scene copy's every query would pay; ages are kept in hours
TOUCH_EVERY_S = 1.0


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see all of it or the previous file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    done = False
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
        done = True
    finally:
        if not done:
            Path(tmp).unlink(missing_ok=True)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (another user's counts: signalling it is refused, not absent)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def new_id(prefix: str) -> str:
    """A random id such as ``plan-3f9c0a1b2c4d5e6f`` (64 random bits)."""
    return f"{prefix}-{secrets.token_hex(8)}"


class SharedState:
    """Bounded, atomically written entries in ``root/<kind>/<id>.json`` (+ ``<id>.npz`` arrays).

    ``max_entries`` per kind and ``max_age_s`` since last use bound what is kept. Pruning lists
    the kind's folder (~1 ms at 256 entries), so a worker prunes a kind at most every
    :data:`PRUNE_EVERY_S`: between prunes a kind may briefly hold what arrived since the last.
    """

    def __init__(self, root, max_entries: int = 256, max_age_s: float = 3600.0):
        self.root = Path(root)
        self.max_entries = int(max_entries)
        self.max_age_s = float(max_age_s)
        self._pruned: dict = {}      # kind -> time.monotonic() of this process's last prune
        self._touched: dict = {}     # (kind, id) -> time.monotonic() of this process's last touch
        self._docs: dict = {}        # (kind, id) -> (file key, doc) of get(shared=True)
        for kind in KINDS:
            (self.root / kind).mkdir(parents=True, exist_ok=True)

    def _path(self, kind: str, entry_id: str, suffix: str = ".json") -> Path:
        if not entry_id or not all(c.isalnum() or c == "-" for c in entry_id):
            raise NotFound(f"{kind[:-1]} id must be letters, digits and '-', got {entry_id!r}")
        return self.root / kind / f"{entry_id}{suffix}"

    def put(self, kind: str, entry_id: str, doc: dict, arrays: dict | None = None) -> None:
        """Store ``doc`` (JSON) and ``arrays`` (name -> ndarray, stored as .npz without pickle)."""
        if arrays:
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            atomic_write(self._path(kind, entry_id, ".npz"), buf.getvalue())
        atomic_write(self._path(kind, entry_id), orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS))
        now = time.monotonic()
        if now - self._pruned.get(kind, -PRUNE_EVERY_S) >= PRUNE_EVERY_S:
            self._pruned[kind] = now
            self.prune(kind)

    def get(self, kind: str, entry_id: str, *, touch: bool = True, shared: bool = False) -> dict:
        """The entry's JSON (raises :class:`NotFound`); reading it counts as a use (marked at most
        every :data:`TOUCH_EVERY_S` by this process). ``shared``: the caller does not change the
        doc, so the one this process read last is returned while the file is the same (its
        inode, size, mtime and ctime: every write is a new file, :func:`atomic_write`): one
        ``stat`` instead of reading and parsing it. A doc is kept only when read after its file
        settled (written :data:`~cocoa_db.stores.hdf5.STABLE_NS` ago or more): writes within one
        timestamp granule onto a reused inode could leave all four equal, a later write cannot
        (:meth:`touch` leaves the write time as it is)."""
        path = self._path(kind, entry_id)
        try:
            if shared:
                st = os.stat(path)
                key = (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
                hit = self._docs.get((kind, entry_id))
                if hit is not None and hit[0] == key:
                    doc = hit[1]
                else:
                    doc = orjson.loads(path.read_bytes())
                    if len(self._docs) >= self.max_entries:
                        self._docs.clear()
                    if time.time_ns() - st.st_mtime_ns >= STABLE_NS:
                        self._docs[(kind, entry_id)] = (key, doc)
                    else:
                        self._docs.pop((kind, entry_id), None)
            else:
                doc = orjson.loads(path.read_bytes())
        except FileNotFoundError:
            self._docs.pop((kind, entry_id), None)
            raise NotFound(f"no {kind[:-1]} {entry_id!r}: unknown, or removed (kept: the last "
                           f"{self.max_entries}, used within {self.max_age_s:g} s)") from None
        if touch:
            now = time.monotonic()
            if now - self._touched.get((kind, entry_id), -TOUCH_EVERY_S) >= TOUCH_EVERY_S:
                if len(self._touched) > 4 * self.max_entries:
                    self._touched.clear()
                self._touched[(kind, entry_id)] = now
                self.touch(kind, entry_id)
        return doc

    def arrays(self, kind: str, entry_id: str) -> dict:
        """The entry's arrays (name -> ndarray)."""
        try:
            with np.load(self._path(kind, entry_id, ".npz"), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise NotFound(f"no arrays for {kind[:-1]} {entry_id!r}") from None

    def touch(self, kind: str, entry_id: str) -> None:
        """Mark the entry used: its access time (the write time, mtime, stays: :meth:`get`)."""
        path = self._path(kind, entry_id)
        try:
            os.utime(path, ns=(time.time_ns(), os.stat(path).st_mtime_ns))
        except FileNotFoundError:
            pass

    def delete(self, kind: str, entry_id: str) -> None:
        for suffix in (".json", ".npz", ".events", ".stop", ".lock"):
            self._path(kind, entry_id, suffix).unlink(missing_ok=True)

    @contextlib.contextmanager
    def locked(self, kind: str, entry_id: str):
        """Hold the entry's lock (``flock`` on ``<id>.lock``, across the workers' processes): a
        read-modify-write of the entry inside it is not lost to another worker's at the same
        moment (scene edits). Locks are advisory and per machine: replicas on several machines
        sharing the folder need a file system whose flock spans them."""
        fd = os.open(self._path(kind, entry_id, ".lock"), os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)       # closing releases the lock

    def path(self, kind: str, entry_id: str, suffix: str) -> Path:
        """The path of a side file of an entry (an execution's ``.events`` and ``.stop``)."""
        return self._path(kind, entry_id, suffix)

    def prune(self, kind: str) -> None:
        """Drop entries unused for ``max_age_s``, then the least recently used beyond ``max_entries``."""
        now = time.time()
        entries = []
        for p in (self.root / kind).glob("*.json"):
            try:
                st = p.stat()
                used = max(st.st_atime, st.st_mtime)   # the last write or :meth:`touch`
                if p.name.startswith(".tmp-"):   # atomic_write's, left by a worker killed mid-write
                    if now - used > self.max_age_s:
                        p.unlink(missing_ok=True)
                    continue
                entries.append((used, p.stem))
            except FileNotFoundError:
                continue  # another worker removed it meanwhile
        entries.sort()
        excess = len(entries) - self.max_entries
        for k, (used, stem) in enumerate(entries):
            if k < excess or now - used > self.max_age_s:
                self.delete(kind, stem)

"""Keep-alive connections spread evenly over the worker processes.

uvicorn's workers share one listening socket, and the worker that wakes first accepts every
connection waiting: 16 clients connecting at once split 15/1, 11/5 or 8/8 (measured on this
machine), and a keep-alive client stays on its worker. The clients of the crowded worker then wait
for all the others' queries: at 14/2 the medians were 954 and 135 ms and p99/p50 ~10, at 8/8 2-3.

Each worker counts its open connections in its slot of a small file shared through the state
folder (:class:`ConnectionSlots`). A worker holding more than one connection above the least
loaded live worker answers the next request of one of its connections with ``Connection: close``
(uvicorn's own retirement: the answer is whole, the client opens a new connection for its next
request, the Client and httpx do so by themselves), and the new connection goes to whichever
worker accepts first: one busy in a query accepts nothing, so usually the free one. A slot of a
worker that died is taken over by the next worker that starts.
"""

from __future__ import annotations

import fcntl
import mmap
import os
import struct
import time
from pathlib import Path

from cocoa_db.query.service.state import pid_alive

#: worker slots in the file (``--workers`` is at most 64)
SLOTS = 64
_SLOT = struct.Struct("<qqq")         # pid, its parent (the service's supervisor), open connections
_ALL = struct.Struct("<" + "qqq" * SLOTS)
_FILE = "connections.slots"
#: how often a worker reads the other workers' counts, s
REFRESH_S = 0.05


class ConnectionSlots:
    """This worker's slot in ``state_dir/connections.slots`` (``SLOTS`` x (pid, parent pid,
    count) int64, mapped shared; the workers of one service have the same parent): :meth:`opened`/:meth:`closed` count this worker's connections, :meth:`crowded`
    says whether one of them should be retired. One writer per slot (its worker's event loop)."""

    def __init__(self, state_dir):
        path = Path(state_dir) / _FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)      # claiming a slot: one worker at a time
            if os.fstat(fd).st_size < SLOTS * _SLOT.size:
                os.ftruncate(fd, SLOTS * _SLOT.size)
            self._map = mmap.mmap(fd, SLOTS * _SLOT.size)
            self.parent = os.getppid()
            self.index = self._claim()
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        self.count = 0
        self.retiring = 0        #: connections told to close after their answer, not closed yet
        self._read_at, self._least = -1.0, None

    def _claim(self) -> int:
        me = os.getpid()
        for k in range(SLOTS):
            pid, _, _ = _SLOT.unpack_from(self._map, k * _SLOT.size)
            if pid == 0 or pid == me or not pid_alive(pid):
                _SLOT.pack_into(self._map, k * _SLOT.size, me, self.parent, 0)
                return k
        raise RuntimeError(f"more than {SLOTS} live workers share the state folder's connection slots")

    def _write(self) -> None:
        _SLOT.pack_into(self._map, self.index * _SLOT.size, os.getpid(), self.parent, self.count)

    def opened(self) -> None:
        self.count += 1
        self._write()

    def closed(self, retired: bool) -> None:
        self.count -= 1
        if retired:
            self.retiring -= 1
        self._write()

    def crowded(self) -> bool:
        """True when this worker keeps more than one connection above the least loaded live
        worker of its service (:meth:`_excess`): retire one (the caller counts it in :attr:`retiring`). The others' counts are read at most every
        :data:`REFRESH_S` (one read of the file, ~5 us), so a request pays a comparison."""
        now = time.monotonic()
        if now - self._read_at > REFRESH_S:
            self._read_at, self._least = now, self._least_other()
        return self._least is not None and self._excess(self._least[0]) and self._confirm()

    def _excess(self, least: int) -> bool:
        """More than one connection above ``least`` once the retiring ones are counted as moved
        there (so that 15/1 retires 7, not 13: the retired ones reconnect, mostly to the other)."""
        return (self.count - self.retiring) - (least + self.retiring) > 1

    def _least_other(self):
        """``(count, pid, slot)`` of the least loaded other worker of this service, or None."""
        v = _ALL.unpack_from(self._map, 0)
        others = [(v[3 * k + 2], v[3 * k], k) for k in range(SLOTS)
                  if k != self.index and v[3 * k] and v[3 * k + 1] == self.parent]
        return min(others) if others else None

    def _confirm(self) -> bool:
        """The least loaded other worker is alive (else its slot is freed and the counts read again)."""
        while self._least is not None and not pid_alive(self._least[1]):
            _SLOT.pack_into(self._map, self._least[2] * _SLOT.size, 0, 0, 0)   # a dead worker's slot: free it
            self._least = self._least_other()
        return self._least is not None and self._excess(self._least[0])


_slots: ConnectionSlots | None = None
_checked = False


def worker_slots() -> ConnectionSlots | None:
    """This worker's :class:`ConnectionSlots` when the service runs several workers
    (``cocoa-db serve --workers N``, N > 1), else None."""
    global _slots, _checked
    if not _checked:
        _checked = True
        from cocoa_db.query.service.config import CONFIG_ENV, ServiceConfig

        if os.environ.get(CONFIG_ENV):
            config = ServiceConfig.from_env()
            if config.workers > 1:
                try:
                    _slots = ConnectionSlots(config.state_dir)
                except (OSError, RuntimeError) as exc:   # no balancing, the service still answers
                    import logging

                    logging.getLogger("uvicorn.error").warning("connections are not balanced over the workers: %s", exc)
    return _slots

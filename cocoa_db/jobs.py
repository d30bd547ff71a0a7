"""The job engine: plan / work / merge on a serial, process-pool or Dask executor (docs/ARCHITECTURE.md).

A generator plans a deterministic list of :class:`Chunk` (each with its own seed), gives a pure,
importable ``work(chunk) -> dict of arrays`` that runs in the workers, and a ``merge(chunk,
arrays)`` that runs only in the driver, **in chunk order** whatever order the workers finish
in. So a build writes the same datasets with 1 worker, N workers or a Dask cluster.

Executors:

- ``"serial"``: in the driver process;
- ``"processes"`` (the default): a local pool of ``workers`` processes (default: all CPUs)
  started with the ``forkserver`` method (``spawn`` where there is none), never ``fork``,
  so threads in the driver (h5py, BLAS, Dask) cannot deadlock a worker. Each worker has its
  own pipe (no shared queue, no helper thread), so stopping the pool at any moment never
  hangs. Workers ignore SIGINT (the driver handles Ctrl-C) and exit when the driver dies; a
  worker that dies (e.g. killed for memory) stops the run with a clear error;
- ``"dask"``: ``distributed.Client(scheduler)`` for ``scheduler="tcp://HOST:PORT"`` (or a
  ``Client`` object); without a scheduler a ``LocalCluster`` of ``workers`` processes.

Progress goes to stderr: ``label: done/total chunks, items/total_items unit (pct) | rate |
elapsed | ETA``, counted in items (e.g. poses), not only chunks: a ``work`` function calls
:func:`report_progress` as it goes, so a long chunk moves the rate and ETA before it ends. On
a terminal it redraws one line; otherwise it prints a line at most every
``COCOA_DB_PROGRESS_INTERVAL`` seconds (default 2), also while no chunk finishes.

Stopping: inside :func:`stop_signals` (the CLI wraps every command in it, :func:`run` enters it
too) SIGINT raises :class:`Interrupted` (a :class:`KeyboardInterrupt`, ``exit_code`` 130) and SIGTERM
:class:`Terminated` (``exit_code`` 143) in the driver's main thread. The first signal is also remembered
and the engine checks it at every step (and wakes from its waits on it), so a signal whose
exception Python dropped (one that lands in a weakref callback or ``__del__``) still stops the
run, without the "Exception ignored" noise. The workers ignore both signals and are killed by
the driver, so none outlives it; every merged chunk stays in the store.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from cocoa_db.errors import InvalidInput, MissingDependency
from cocoa_db.validate import check_int

EXECUTORS = ("serial", "processes", "dask")


@dataclass(frozen=True)
class Chunk:
    """One unit of work: picklable, deterministic given its fields."""

    id: int                                     #: unique, >= 0; merge order is ascending id
    seed: int                                   #: the chunk's own random seed
    payload: dict = field(default_factory=dict)  #: picklable arguments of ``work``
    weight: int = 1                             #: items in the chunk (e.g. poses), for progress rates

    def __post_init__(self):
        for name in ("id", "seed", "weight"):
            object.__setattr__(self, name, check_int(f"Chunk.{name}", getattr(self, name), low=0))
        if not isinstance(self.payload, dict):
            raise InvalidInput(f"Chunk.payload must be a dict, got {type(self.payload).__name__}")


@dataclass
class JobReport:
    """What :func:`run` did."""

    executor: str          #: "serial" | "processes" | "dask"
    workers: int           #: worker processes (or Dask worker threads) used
    total: int             #: chunks planned
    skipped: int           #: chunks already done (from a resumed store)
    done: int              #: chunks worked and merged in this run
    items: int             #: sum of the weights of the chunks done in this run
    seconds: float         #: wall time of this run, s

    @property
    def items_per_second(self) -> float:
        return self.items / self.seconds if self.seconds > 0 else float("inf")


# ----------------------------------------------------------------------------------------
# stopping on SIGINT / SIGTERM
# ----------------------------------------------------------------------------------------
class _StopSignal:
    """What :class:`Interrupted` and :class:`Terminated` share: the signal and the exit code."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)               #: the signal that stopped the work

    @property
    def exit_code(self) -> int:
        """128 + the signal: 130 for SIGINT, 143 for SIGTERM (what a shell reports)."""
        return 128 + self.signum


class Interrupted(_StopSignal, KeyboardInterrupt):
    """SIGINT (Ctrl-C) stopped the work (a :class:`KeyboardInterrupt`; ``exit_code`` 130)."""


class Terminated(_StopSignal, BaseException):
    """SIGTERM stopped the work (``exit_code`` 143); not a KeyboardInterrupt, so code that turns
    Ctrl-C into something else lets it through."""


def _stop_exception(signum: int) -> BaseException:
    return Interrupted(signum) if signum == signal.SIGINT else Terminated(signum)


class _StopState:
    depth = 0                # nesting of stop_signals()
    signum = None            # the first signal received, or None
    wake_r = None            # socket the signals' wakeup fd writes to (the engine waits on it)


_STOP = _StopState()


def _on_stop_signal(signum, frame):
    if _STOP.signum is None:
        _STOP.signum = signum
        raise _stop_exception(signum)
    # a second signal while the first unwinds: noted already, cleanup goes on


def _quiet_unraisable(prev):
    def hook(unraisable):
        # an Interrupted dropped by Python (raised inside a weakref callback or __del__) is
        # raised again by check_stop(); saying "Exception ignored" would only mislead
        if not isinstance(unraisable.exc_value, _StopSignal):
            prev(unraisable)
    return hook


@contextlib.contextmanager
def stop_signals():
    """SIGINT raises :class:`Interrupted` and SIGTERM :class:`Terminated` in the main thread while
    inside (re-entrant; a no-op outside the main thread). The previous handlers come back on exit."""
    if threading.current_thread() is not threading.main_thread() or _STOP.depth:
        _STOP.depth += bool(_STOP.depth)
        try:
            yield
        finally:
            _STOP.depth -= bool(_STOP.depth)
        return
    r, w = socket.socketpair()
    r.setblocking(False)
    w.setblocking(False)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    old_fd = signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
    old_hook = sys.unraisablehook
    _STOP.depth, _STOP.signum, _STOP.wake_r = 1, None, r
    try:
        sys.unraisablehook = _quiet_unraisable(old_hook)
        for s in old:
            signal.signal(s, _on_stop_signal)
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        signal.set_wakeup_fd(old_fd)
        sys.unraisablehook = old_hook
        _STOP.depth, _STOP.signum, _STOP.wake_r = 0, None, None
        r.close()
        w.close()


def check_stop() -> None:
    """Raise :class:`Interrupted` / :class:`Terminated` if a stop signal came (inside :func:`stop_signals`)."""
    if _STOP.wake_r is not None:
        try:
            while _STOP.wake_r.recv(512):
                pass
        except (BlockingIOError, OSError):
            pass
    if _STOP.signum is not None:
        raise _stop_exception(_STOP.signum)


_REPORT = {"conn": None, "callback": None, "last": 0.0}


def report_progress(items: int) -> None:
    """Called by ``work`` while it runs: ``items`` of the current chunk are done so far (cumulative).

    In a pool worker it tells the driver at most every 0.5 s; in the driver (``serial``) it
    updates the progress line; elsewhere (Dask) it does nothing.
    """
    now = time.monotonic()
    if _REPORT["callback"] is not None:
        _REPORT["callback"](int(items))
    elif _REPORT["conn"] is not None and now - _REPORT["last"] >= 0.5:
        _REPORT["last"] = now
        import pickle

        try:
            _REPORT["conn"].send_bytes(pickle.dumps(("progress", int(items))))
        except OSError:
            pass


# ----------------------------------------------------------------------------------------
# progress
# ----------------------------------------------------------------------------------------
def _fmt_time(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:02d}:{sec:02d}"


class Progress:
    """Chunks and items done, rate and ETA on a stream (stderr by default).

    ``total_items`` counts every chunk, the skipped ones included; the rate counts this run's
    items only, finished chunks plus what running chunks reported (:func:`report_progress`).
    """

    def __init__(self, label: str, total: int, total_items: int, unit: str, skipped: int = 0,
                 stream=None, enabled: bool = True, skipped_items: int = 0):
        self.label = label
        self.total = total
        self.total_items = total_items
        self.unit = unit
        self.done = skipped
        self.items = 0                 # items of the chunks finished in this run
        self.running = {}              # chunk id -> items it reported so far
        self.skipped = skipped
        self.skipped_items = skipped_items
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        try:
            self.interval = float(os.environ.get("COCOA_DB_PROGRESS_INTERVAL", "0.2" if self.tty else "2"))
        except ValueError:
            self.interval = 2.0
        self.t0 = time.perf_counter()
        self._last = -1e9

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        run_items = self.items + sum(self.running.values())
        rate = run_items / el if el > 0 else 0.0
        done_items = self.skipped_items + run_items
        remaining = max(0, self.total_items - done_items)
        eta = remaining / rate if rate > 0 else float("nan")
        if self.done >= self.total:
            pct, eta = 100.0, 0.0
        else:
            pct = 100.0 * done_items / self.total_items if self.total_items else 100.0 * self.done / max(1, self.total)
        return (f"{self.label}: {self.done}/{self.total} chunks, {done_items:,}/{self.total_items:,} {self.unit} "
                f"({pct:.0f}%) | {rate:,.0f} {self.unit}/s | elapsed {_fmt_time(el)} | ETA {_fmt_time(eta)}")

    def update(self, weight: int, chunk_id=None) -> None:
        """A chunk of ``weight`` items finished."""
        self.done += 1
        self.items += weight
        self.running.pop(chunk_id, None)
        self._maybe_emit(force=self.done == self.total)

    def partial(self, chunk_id, items: int, weight: int) -> None:
        """A running chunk reported ``items`` (of its ``weight``) done."""
        self.running[chunk_id] = max(0, min(int(items), int(weight)))
        self._maybe_emit()

    def tick(self) -> None:
        """Redraw if the interval has passed (elapsed time moves while chunks run)."""
        self._maybe_emit()

    def _maybe_emit(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.enabled and (force or now - self._last >= self.interval):
            self._last = now
            self._emit()

    def _emit(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def start(self) -> None:
        self._last = time.perf_counter()
        if self.enabled:
            self._emit()

    def finish(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ----------------------------------------------------------------------------------------
# workers
# ----------------------------------------------------------------------------------------
def _watch_driver(driver_pid: int) -> None:  # pragma: no cover - runs in worker processes
    while True:
        time.sleep(1.0)
        try:
            os.kill(driver_pid, 0)
        except ProcessLookupError:
            os._exit(3)
        except PermissionError:
            pass
        if os.getppid() == 1:
            os._exit(3)


def _worker_init(driver_pid: int) -> None:  # pragma: no cover - runs in worker processes
    # Ctrl-C (and a SIGTERM to the group) reaches every process: the driver decides and kills
    # the workers; a worker dying first would look like a crash
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    threading.Thread(target=_watch_driver, args=(driver_pid,), daemon=True).start()


_SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_FORKSERVER_CONFIGURED = False


def _mp_context(preload: Iterable[str]):
    global _FORKSERVER_CONFIGURED
    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        if not _FORKSERVER_CONFIGURED:
            # modules imported once in the server, inherited by every worker it forks
            ctx.set_forkserver_preload(["numpy", "cocoa_db.jobs", *preload])
            _FORKSERVER_CONFIGURED = True
        return ctx
    return multiprocessing.get_context("spawn")


def default_workers() -> int:
    """Worker count of the default executor: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# ----------------------------------------------------------------------------------------
# run
# ----------------------------------------------------------------------------------------
def _check_chunks(chunks) -> list:
    chunks = list(chunks)
    for c in chunks:
        if not isinstance(c, Chunk):
            raise InvalidInput(f"chunks must be jobs.Chunk objects, got {type(c).__name__}")
    ids = [c.id for c in chunks]
    if len(set(ids)) != len(ids):
        raise InvalidInput("chunks: ids must be unique")
    return sorted(chunks, key=lambda c: c.id)


def run(chunks, work: Callable, merge: Callable, *, executor: str = "processes", workers: int | None = None,
        scheduler=None, skip: Iterable[int] = (), label: str = "job", unit: str = "items",
        progress: bool = True, max_pending: int | None = None, preload: Iterable[str] = (), out=None) -> JobReport:
    """Run ``work`` on every chunk not in ``skip`` and ``merge`` the results in ascending chunk id.

    ``work(chunk) -> dict`` runs in the workers (it must be importable by name for
    ``processes`` and ``dask``); ``merge(chunk, result)`` runs in the driver. ``workers``
    defaults to all CPUs; ``scheduler`` (``"tcp://HOST:PORT"`` or a ``distributed.Client``)
    selects the cluster for ``executor="dask"``. ``max_pending`` bounds the chunks in flight
    or waiting to be merged (default ``4 * workers``). ``preload``: modules the forkserver
    imports once for all workers. An exception in ``work`` is re-raised once every chunk
    before it is merged (so a resumed build continues right there); one in ``merge`` stops the
    run at once. ``out``: the folder the results are stored in; before the first result is merged,
    it must have room for the whole job (:func:`space_needed` of that result, plus
    :data:`~cocoa_db.stores.hdf5.MIN_FREE_BYTES`), else :class:`~cocoa_db.errors.DatabaseError`.
    """
    if executor not in EXECUTORS:
        raise InvalidInput(f"executor must be one of {list(EXECUTORS)}, got {executor!r}")
    if workers is not None:
        check_int("workers (None: all CPUs)", workers, low=1)
    if scheduler is not None and executor != "dask":
        raise InvalidInput(f"scheduler={scheduler!r} needs executor='dask', got executor={executor!r}")
    if not callable(work) or not callable(merge):
        raise InvalidInput("work and merge must be callables")
    all_chunks = _check_chunks(chunks)
    skip = set(int(i) for i in skip)
    todo = [c for c in all_chunks if c.id not in skip]
    n_workers = workers or default_workers()
    if max_pending is None:
        max_pending = 4 * n_workers
    if max_pending < 1:
        raise InvalidInput(f"max_pending must be >= 1, got {max_pending}")
    if out is not None:
        merge = _space_checked(merge, out, todo, label, unit)
    prog = Progress(label, len(all_chunks), sum(c.weight for c in all_chunks), unit,
                    skipped=len(all_chunks) - len(todo), enabled=progress,
                    skipped_items=sum(c.weight for c in all_chunks if c.id in skip))
    t0 = time.perf_counter()
    with stop_signals():
        prog.start()
        try:
            if not todo:
                pass
            elif executor == "serial":
                n_workers = 1
                _run_serial(todo, work, merge, prog)
            elif executor == "processes":
                _run_processes(todo, work, merge, n_workers, max_pending, prog, preload)
            else:
                n_workers = _run_dask(todo, work, merge, workers, scheduler, max_pending, prog, label)
        finally:
            prog.finish()
    return JobReport(executor=executor, workers=n_workers, total=len(all_chunks),
                     skipped=len(all_chunks) - len(todo), done=len(todo),
                     items=sum(c.weight for c in todo), seconds=time.perf_counter() - t0)


#: bytes on disk per byte of results until the commit: the chunk files and the committed store
#: exist together while the store is written (stores/hdf5.py), then the chunk files go
SPACE_FACTOR = 2.0


def space_needed(result: dict, weight: int, items: int) -> int:
    """Bytes a job of ``items`` needs on disk, from one chunk's ``result`` (a dict of arrays) of
    ``weight`` items: its bytes per item x ``items`` x :data:`SPACE_FACTOR`."""
    import numpy as np

    nbytes = sum(int(np.asarray(a).nbytes) for a in result.values()) if isinstance(result, dict) else 0
    return int(nbytes / max(int(weight), 1) * items * SPACE_FACTOR)


def _space_checked(merge: Callable, out, todo, label: str, unit: str) -> Callable:
    """``merge``, checking before the first result that ``out`` has room for the whole job."""
    from cocoa_db.stores.hdf5 import check_free_space

    items = sum(c.weight for c in todo)
    first = [True]

    def checked(chunk, result):
        if first[0]:
            first[0] = False
            need = space_needed(result, chunk.weight, items)
            check_free_space(out, need, what=f"{label} ({items:,} {unit}, estimated from chunk {chunk.id}'s results "
                                              f"x {SPACE_FACTOR:g} for the chunk files and the committed store)")
        merge(chunk, result)

    return checked


def _run_serial(todo, work, merge, prog) -> None:
    """Every chunk in the driver; :func:`report_progress` from ``work`` updates the line."""
    for c in todo:
        check_stop()
        _REPORT["callback"] = lambda n, c=c: prog.partial(c.id, n, c.weight)
        try:
            r = work(c)
        finally:
            _REPORT["callback"] = None
        check_stop()
        merge(c, r)
        prog.update(c.weight, c.id)


class _Failed:
    """A chunk whose work raised: re-raised when its turn to merge comes."""

    def __init__(self, exc: BaseException):
        self.exc = exc


def _merge_ready(todo, results, cursor, merge, prog) -> int:
    """Merge the finished results that are next in chunk order; return the new cursor.

    A failed chunk raises its exception here, after every chunk before it was merged.
    """
    while cursor < len(todo) and todo[cursor].id in results:
        c = todo[cursor]
        r = results.pop(c.id)
        if isinstance(r, _Failed):
            raise r.exc
        check_stop()
        merge(c, r)
        prog.update(c.weight, c.id)
        cursor += 1
    return cursor


def _pool_worker(conn, work, driver_pid: int) -> None:  # pragma: no cover - runs in worker processes
    """A worker: receive a chunk, send ``(id, ok, result or (exception, traceback))``; ``None`` stops."""
    import pickle
    import traceback

    _worker_init(driver_pid)
    _REPORT["conn"] = conn
    while True:
        try:
            chunk = conn.recv()
        except (EOFError, OSError):
            return                              # the driver is gone
        if chunk is None:
            return
        try:
            reply = (chunk.id, True, work(chunk))
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:                # noqa: BLE001 - handed to the driver, re-raised there
            tb = traceback.format_exc()
            try:
                data = pickle.dumps((chunk.id, False, (exc, tb)), protocol=pickle.HIGHEST_PROTOCOL)
            except Exception:                   # noqa: BLE001 - an exception that does not pickle
                data = pickle.dumps((chunk.id, False, (RuntimeError(f"{type(exc).__name__}: {exc}"), tb)))
        try:
            conn.send_bytes(data)
        except (BrokenPipeError, OSError):
            return


def _run_processes(todo, work, merge, n_workers, max_pending, prog, preload) -> None:
    """A pool of forkserver processes, one pipe each (no shared queues, no helper threads), so
    stopping it at any moment — Ctrl-C, an error, a worker killed by the OOM killer — never hangs."""
    from cocoa_db.errors import CocoaError

    preload = list(preload) + ([work.__module__] if getattr(work, "__module__", "__main__") != "__main__" else [])
    saved = {k: os.environ.get(k) for k in _SINGLE_THREAD_ENV}
    os.environ.update({k: v for k, v in _SINGLE_THREAD_ENV.items() if saved[k] is None})
    procs, conns = [], []
    clean = False
    try:
        _start_workers(_mp_context(preload), min(n_workers, len(todo)), work, procs, conns)
        _restore_env(saved)            # the workers (and the fork server) have their environment
        idle = list(range(len(procs)))[::-1]
        busy = {}                      # worker -> chunk
        results = {}                   # chunk id -> result, waiting for its turn to merge
        nxt = cursor = 0
        failed = False
        while cursor < len(todo):
            while idle and not failed and nxt < len(todo) and nxt - cursor < max_pending:
                w = idle.pop()
                conns[w].send(todo[nxt])
                busy[w] = todo[nxt]
                nxt += 1
            if not busy:
                cursor = _merge_ready(todo, results, cursor, merge, prog)   # raises at a failed chunk
                if cursor < len(todo):
                    raise CocoaError("job engine: no chunk in flight and none ready to merge (internal error)")
                break
            failed |= _collect_replies(procs, conns, busy, idle, results, prog)
            cursor = _merge_ready(todo, results, cursor, merge, prog)
        clean = True
    finally:
        _restore_env(saved)
        _stop_workers(procs, conns, clean)


def _start_workers(ctx, n: int, work, procs: list, conns: list) -> None:
    """Start ``n`` pool workers, appending each process and the driver's end of its pipe
    (appended one by one, so a failure part-way leaves the started ones to be stopped).

    SIGINT and SIGTERM are blocked meanwhile: the fork server and the resource tracker start
    (and the workers are forked) with them blocked, so a Ctrl-C to the group while they import
    cannot print their tracebacks; the driver gets it when the mask is restored."""
    from multiprocessing import resource_tracker

    # started first: starting it unblocks SIGINT/SIGTERM in this process (multiprocessing's own mask)
    resource_tracker.ensure_running()
    stops = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        for _ in range(n):
            parent, child = ctx.Pipe(duplex=True)
            p = ctx.Process(target=_pool_worker, args=(child, work, os.getpid()), daemon=True)
            p.start()
            child.close()
            procs.append(p)
            conns.append(parent)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _collect_replies(procs, conns, busy: dict, idle: list, results: dict, prog) -> bool:
    """Wait (at most one progress interval) for busy workers to reply or die, or for a stop
    signal; file each reply in ``results`` (a :class:`_Failed` for an exception or a dead
    worker) and each progress report in ``prog``. Returns whether any chunk failed."""
    import pickle
    from multiprocessing.connection import wait as mp_wait

    from cocoa_db.errors import CocoaError

    failed = False
    extra = [_STOP.wake_r] if _STOP.wake_r is not None else []
    ready = set(mp_wait([conns[w] for w in busy] + [procs[w].sentinel for w in busy] + extra,
                        timeout=min(2.0, max(0.2, prog.interval))))
    check_stop()
    prog.tick()
    for w in list(busy):
        c = busy[w]
        died = False
        if conns[w] in ready or (procs[w].sentinel in ready and conns[w].poll()):
            try:
                msg = pickle.loads(conns[w].recv_bytes())
            except (EOFError, OSError):
                died = True
            else:
                if len(msg) == 2:                     # ("progress", items) from report_progress
                    prog.partial(c.id, msg[1], c.weight)
                    continue
                cid, ok, payload = msg
                if ok:
                    results[cid] = payload
                else:
                    exc, tb = payload
                    if hasattr(exc, "add_note"):
                        exc.add_note(f"in the worker process, on chunk {cid}:\n{tb}")
                    results[cid] = _Failed(exc)
                    failed = True
                del busy[w]
                idle.append(w)
        elif procs[w].sentinel in ready:
            died = True
        if died:      # this chunk fails; the chunks before it still merge
            procs[w].join(timeout=1)
            check_stop()                              # killed with the driver's group: a stop, not a crash
            results[c.id] = _Failed(CocoaError(
                f"worker process {procs[w].pid} died (exit code {procs[w].exitcode}) while working on "
                f"chunk {c.id}; if it was killed for memory, use fewer --workers"))
            failed = True
            del busy[w]
    return failed


def _stop_workers(procs, conns, clean: bool) -> None:
    """After a clean run ask the workers to exit; on Ctrl-C, an error, or for stragglers,
    terminate them. Never waits more than a few seconds."""
    if clean:
        for c in conns:
            try:
                c.send(None)
            except OSError:
                pass
        for p in procs:
            p.join(timeout=5)
    for p in procs:
        if p.is_alive():
            p.kill()                  # workers ignore SIGTERM (a signal to the group is the driver's)
    for p in procs:
        p.join(timeout=5)
    for c in conns:
        c.close()


def _restore_env(saved: dict) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _run_dask(todo, work, merge, workers, scheduler, max_pending, prog, label) -> int:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - distributed is a dependency
        raise MissingDependency("executor='dask' needs the distributed package: pip install distributed") from exc
    own_client = own_cluster = None
    if isinstance(scheduler, Client):
        client = scheduler
    elif scheduler is not None:
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise InvalidInput(f"scheduler must be an address like 'tcp://HOST:PORT' or a distributed.Client, got {scheduler!r}")
        try:
            client = own_client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise InvalidInput(f"scheduler {scheduler!r} cannot be reached: {exc}") from None
    else:
        own_cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                   processes=True, dashboard_address=None)
        client = own_client = Client(own_cluster)
    try:
        n_workers = max(1, sum(client.nthreads().values()))
        token = f"{label}-{os.getpid()}-{time.time_ns()}"
        outstanding = {}   # key -> (future, chunk)
        results = {}
        nxt = cursor = 0
        ac = as_completed()
        failed = False
        try:
            while cursor < len(todo):
                while not failed and nxt < len(todo) and nxt - cursor < max_pending:
                    c = todo[nxt]
                    fut = client.submit(work, c, key=f"{token}-{c.id}", pure=False)
                    outstanding[fut.key] = (fut, c)
                    ac.add(fut)
                    nxt += 1
                fut = next(ac)
                check_stop()
                _, c = outstanding.pop(fut.key)
                if fut.status == "error":
                    results[c.id] = _Failed(fut.exception())
                    failed = True
                else:
                    results[c.id] = fut.result()
                fut.release()
                cursor = _merge_ready(todo, results, cursor, merge, prog)
        finally:
            if outstanding:
                client.cancel([f for f, _ in outstanding.values()])
        return n_workers
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


__all__ = ["Chunk", "JobReport", "Progress", "run", "default_workers", "EXECUTORS", "Interrupted", "Terminated", "stop_signals",
           "check_stop", "report_progress", "space_needed", "SPACE_FACTOR"]

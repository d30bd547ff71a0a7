"""cocoa_db.jobs: executors give the same datasets byte for byte; progress; Ctrl-C and SIGKILL resume."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cocoa_db import jobs, stores
from cocoa_db.errors import InvalidInput

HERE = Path(__file__).resolve().parent
HEADER = dict(format="cocoa-db/jobtest", format_version=1, robot_hash="h", manipulator="arm",
              config={"n_chunks": 12}, generator_version="1", rebuild_command="python build_jobtest.py")


# --- a tiny generator: plan / work / merge ---------------------------------------------------
def plan(n_chunks=12):
    return [jobs.Chunk(id=i, seed=1000 + 7 * i, payload={"rows": 20 + 3 * i, "sleep": 0.0}, weight=20 + 3 * i)
            for i in range(n_chunks)]


def work(chunk):
    """Pure function of the chunk; uneven durations so workers finish out of order."""
    rng = np.random.default_rng(chunk.seed)
    time.sleep(chunk.payload["sleep"] * (1 + (chunk.id * 5) % 3))
    n = chunk.payload["rows"]
    return {"poses": rng.normal(size=(n, 8)), "ids": np.full(n, chunk.id, dtype=np.int32),
            "grid": rng.random((4, 4))}


def failing_work(chunk):
    if chunk.id == 3:
        raise InvalidInput("chunk 3 is bad")
    return work(chunk)


def dying_work(chunk):
    if chunk.id == 2:
        os.kill(os.getpid(), signal.SIGKILL)    # as the OOM killer would
    return work(chunk)


def build(path, executor="serial", workers=None, scheduler=None, resume=False, sleep=0.0, n_chunks=12):
    w = stores.create(path, resume=resume, **HEADER)
    chunks = [jobs.Chunk(c.id, c.seed, dict(c.payload, sleep=sleep), c.weight) for c in plan(n_chunks)]

    def merge(chunk, arrays):
        w.append("poses", arrays["poses"], units="m", columns=list("abcdefgh"))
        w.append("ids", arrays["ids"])
        w.append("grids", arrays["grid"][None])
        w.mark_done(chunk.id)

    with w:
        report = jobs.run(chunks, work, merge, executor=executor, workers=workers, scheduler=scheduler,
                          skip=w.done_chunks(), label="jobtest", unit="rows")
        w.write("total", np.int64(sum(c.payload["rows"] for c in chunks)))
        w.commit()
    return report


def datasets(path):
    with stores.open_store(path, **{k: HEADER[k] for k in ("format", "format_version", "robot_hash")}) as s:
        return {n: (s[n], s.dataset_attrs(n)["sha256"]) for n in s.names()}


def assert_same(a, b):
    assert a.keys() == b.keys()
    for n in a:
        assert a[n][0].dtype == b[n][0].dtype and a[n][0].tobytes() == b[n][0].tobytes(), n
        assert a[n][1] == b[n][1], n


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    rep = build(path, "serial")
    assert rep.done == 12 and rep.skipped == 0 and rep.workers == 1
    return datasets(path)


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


# --- executors -------------------------------------------------------------------------------
def test_merge_in_chunk_order_whatever_the_finish_order():
    merged = []
    chunks = [jobs.Chunk(i, i, {"rows": 2, "sleep": 0.02}) for i in (5, 1, 3, 0, 4, 2)]
    jobs.run(chunks, work, lambda c, r: merged.append(c.id), executor="processes", workers=2, progress=False)
    assert merged == [0, 1, 2, 3, 4, 5]


@pytest.mark.parametrize("executor,workers", [("processes", 1), ("processes", 2)])
def test_processes_write_the_same_datasets_as_serial(tmp_path, reference, executor, workers):
    path = tmp_path / "p.h5"
    rep = build(path, executor, workers, sleep=0.01)
    assert rep.executor == "processes" and rep.workers == workers and rep.done == 12
    assert_same(datasets(path), reference)


def test_dask_local_cluster_writes_the_same_datasets(tmp_path, reference, dask_client):
    path = tmp_path / "d.h5"
    rep = build(path, "dask", scheduler=dask_client, sleep=0.01)
    assert rep.executor == "dask" and rep.workers == 2
    assert_same(datasets(path), reference)


def test_dask_through_a_tcp_scheduler_address(tmp_path, reference):
    """As `--scheduler tcp://HOST:PORT` does: the engine connects its own client to the address."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        path = tmp_path / "tcp.h5"
        rep = build(path, "dask", scheduler=cluster.scheduler_address)
        assert rep.executor == "dask" and rep.workers == 2
    assert_same(datasets(path), reference)


def test_skip_and_report():
    seen = []
    rep = jobs.run(plan(5), work, lambda c, r: seen.append(c.id), executor="serial", skip={0, 2}, progress=False)
    assert seen == [1, 3, 4]
    assert (rep.total, rep.skipped, rep.done) == (5, 2, 3)
    assert rep.items == sum(c.weight for c in plan(5) if c.id in (1, 3, 4)) and rep.items_per_second > 0
    rep = jobs.run(plan(3), work, lambda c, r: None, skip={0, 1, 2}, progress=False)
    assert rep.done == 0


@pytest.mark.parametrize("executor", ["serial", "processes", "dask"])
def test_worker_error_propagates_after_the_chunks_before_it(executor, request):
    merged = []
    kw = dict(workers=2) if executor == "processes" else {}
    if executor == "dask":
        kw = dict(scheduler=request.getfixturevalue("dask_client"))
    with pytest.raises(InvalidInput, match="chunk 3 is bad"):
        jobs.run(plan(8), failing_work, lambda c, r: merged.append(c.id), executor=executor, progress=False, **kw)
    assert merged == [0, 1, 2]


def test_a_worker_killed_mid_chunk_is_reported(tmp_path):
    from cocoa_db.errors import CocoaError

    merged = []
    t0 = time.time()
    with pytest.raises(CocoaError, match="died .* chunk 2"):
        jobs.run(plan(6), dying_work, lambda c, r: merged.append(c.id), executor="processes", workers=2, progress=False)
    assert time.time() - t0 < 30
    assert merged[:2] == [0, 1] and 2 not in merged


def test_progress_on_stderr(capsys, monkeypatch):
    monkeypatch.setenv("COCOA_DB_PROGRESS_INTERVAL", "0")
    jobs.run(plan(4), work, lambda c, r: None, executor="serial", label="demo", unit="rows")
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("demo: 0/4 chunks")
    assert err[-1].startswith("demo: 4/4 chunks, ") and "(100%)" in err[-1]
    assert "rows/s" in err[-1] and "ETA" in err[-1] and "elapsed" in err[-1]
    assert len(err) == 5


def test_progress_line_format():
    p = jobs.Progress("x", total=10, total_items=100, unit="poses", stream=io.StringIO())
    p.update(10)
    line = p.line()
    assert line.startswith("x: 1/10 chunks, 10/100 poses (10%)") and "poses/s" in line and "ETA" in line


@pytest.mark.parametrize("kw,match", [
    (dict(executor="threads"), "executor"),
    (dict(workers=0), "workers"),
    (dict(scheduler="tcp://1.2.3.4:1"), "needs executor='dask'"),
    (dict(executor="dask", scheduler="localhost"), "tcp://HOST:PORT"),
])
def test_bad_arguments(kw, match):
    with pytest.raises(InvalidInput, match=match):
        jobs.run(plan(2), work, lambda c, r: None, progress=False, **kw)


def test_chunk_validation():
    with pytest.raises(InvalidInput, match="Chunk.id"):
        jobs.Chunk(-1, 0)
    with pytest.raises(InvalidInput, match="unique"):
        jobs.run([jobs.Chunk(1, 0), jobs.Chunk(1, 1)], work, lambda c, r: None)


# --- interruption ----------------------------------------------------------------------------
DRIVER = textwrap.dedent("""
    import signal, sys
    sys.path.insert(0, {here!r})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import test_jobs
    if __name__ == "__main__":
        try:
            test_jobs.build({path!r}, "processes", 2, resume={resume}, sleep=0.15, n_chunks=12)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            sys.exit(130)
""")


def _start_driver(tmp_path, path, resume=False):
    script = tmp_path / "driver.py"
    script.write_text(DRIVER.format(here=str(HERE), path=str(path), resume=resume))
    env = dict(os.environ, COCOA_DB_PROGRESS_INTERVAL="0")
    return subprocess.Popen([sys.executable, str(script)], stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True, cwd=tmp_path)


def _wait_for_chunks(proc, n, timeout=60):
    t0 = time.time()
    lines = []
    while time.time() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("jobtest: ") and int(line.split()[1].split("/")[0]) >= n:
            return lines
    raise AssertionError(f"driver did not reach {n} chunks: {lines}")


def _pids_in_group(pgid):
    out = subprocess.run(["ps", "-eo", "pid=,pgid="], capture_output=True, text=True).stdout.split("\n")
    return [int(a) for a, b in (l.split() for l in out if l.strip()) if int(b) == pgid]


def test_sigkill_halfway_then_resume_gives_the_same_datasets(tmp_path, reference):
    path = tmp_path / "k.h5"
    proc = _start_driver(tmp_path, path)
    _wait_for_chunks(proc, 6)
    os.kill(proc.pid, signal.SIGKILL)          # the driver only, as the OOM killer would
    proc.wait(timeout=10)
    proc.stderr.close()
    assert not path.exists() and stores.partial_path(path).exists()
    # the orphaned workers notice and exit by themselves
    t0 = time.time()
    while _pids_in_group(proc.pid) and time.time() - t0 < 10:
        time.sleep(0.2)
    assert _pids_in_group(proc.pid) == []
    w = stores.create(path, resume=True, **HEADER)
    done = w.done_chunks()
    w.close()
    assert 6 <= len(done) < 12 and done == set(range(len(done)))
    rep = build(path, "serial", resume=True)
    assert rep.skipped == len(done) and rep.done == 12 - len(done)
    assert_same(datasets(path), reference)


def test_ctrl_c_leaves_a_resumable_partial(tmp_path, reference):
    path = tmp_path / "c.h5"
    proc = _start_driver(tmp_path, path)
    _wait_for_chunks(proc, 3)
    os.killpg(proc.pid, signal.SIGINT)         # Ctrl-C reaches the whole process group
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in err
    assert not path.exists() and stores.partial_path(path).exists()
    proc = _start_driver(tmp_path, path, resume=True)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    first = [l for l in err.splitlines() if l.startswith("jobtest:")][0]
    assert int(first.split()[1].split("/")[0]) >= 3      # resumed, not restarted
    assert_same(datasets(path), reference)

"""The service's two answer encodings (query/service/wire.py) and the Client's own HTTP/1.1
reader (query/client.py), without a running service: a stdlib HTTP server answers the shapes
an HTTP/1.1 server may send (chunked, no body, 100 Continue, close-delimited)."""

from __future__ import annotations

import http.server
import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("msgpack", reason="msgpack is not installed (it comes with distributed, a runtime dependency)")

from cocoa_db.query.client import _Connections  # noqa: E402
from cocoa_db.query.service import wire  # noqa: E402


def test_encode_decode_both_ways():
    rng = np.random.default_rng(3)
    d = {"a": rng.normal(size=(5, 3)), "b": np.arange(4, dtype=np.int32), "c": np.float64("nan"), "d": [1, "x", None],
         "e": {"f": rng.normal(size=0), "g": np.int64(7), "h": True}, "i": rng.normal(size=(2, 3, 2))[:, ::2]}
    back = wire.decode(wire.encode(d, wire.MSGPACK), wire.MSGPACK + "; q=1")
    for key in ("a", "b", "i"):
        assert back[key].dtype == np.asarray(d[key]).dtype and np.array_equal(back[key], d[key])
    assert np.isnan(back["c"]) and back["d"] == [1, "x", None] and back["e"]["g"] == 7 and back["e"]["h"] is True
    assert back["e"]["f"].shape == (0,)
    js = wire.decode(wire.encode(d))                      # JSON: lists, NaN as null (strict JSON)
    assert js["a"] == d["a"].tolist() and js["c"] is None and js["i"] == d["i"].tolist()
    with pytest.raises(TypeError, match="msgpack"):
        wire.encode({"x": object()}, wire.MSGPACK)
    words = {"names": np.array(["a", "b"]), "objects": np.array([1, "x"], dtype=object)}   # not numbers: lists in both
    assert wire.decode(wire.encode(words, wire.MSGPACK), wire.MSGPACK) == wire.decode(wire.encode(words)) == \
        {"names": ["a", "b"], "objects": [1, "x"]}
    import msgpack

    evil = msgpack.packb({"x": msgpack.ExtType(wire.NDARRAY_EXT, bytes((3,)) + b"|O8" + bytes((1,)) + bytes(8))})
    with pytest.raises(ValueError, match="only numbers"):
        wire.decode(evil, wire.MSGPACK)


def test_pose_rows_match_the_checked_conversions():
    """The answers' unchecked pose conversions (spatial.matrices_to_quaternions and back) equal
    transforms_to_rows / rows_to_transforms within rounding, half turns and the identity included."""
    from scipy.spatial.transform import Rotation

    from cocoa_db.spatial import make_transforms, matrices_to_quaternions, rows_to_transforms, transforms_to_rows

    rng = np.random.default_rng(5)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    R = np.concatenate([Rotation.random(3000, random_state=6).as_matrix(), Rotation.from_rotvec(axes * np.pi).as_matrix(),
                        Rotation.from_rotvec(axes * (np.pi - 1e-7)).as_matrix(), np.eye(3)[None],
                        Rotation.from_rotvec(axes * 1e-9).as_matrix()])
    T = make_transforms(R, rng.normal(size=(len(R), 3)))
    ref = transforms_to_rows(T)
    rows = wire._row_array(T)
    assert rows.shape == ref.shape and np.abs(rows - ref).max() < 1e-15
    assert np.all(rows[:, 6] >= 0)
    assert np.abs(wire._Ts_of(ref) - rows_to_transforms(ref)).max() < 1e-15
    batch = ref[:3900].reshape(10, -1, 7)
    assert np.abs(wire._T(batch) - rows_to_transforms(batch)).max() < 1e-15
    assert matrices_to_quaternions(np.zeros((0, 3, 3))).shape == (0, 4)
    assert matrices_to_quaternions(np.tile(np.eye(3), (2, 3, 1, 1))).shape == (2, 3, 4)


def test_connection_slots_balance(tmp_path):
    """Two workers' slots (query/service/balance.py): the crowded one retires a connection until it
    is at most one above the other, a dead worker's slot is freed and taken over."""
    import os
    import subprocess
    import sys

    from cocoa_db.query.service import balance

    a, b = balance.ConnectionSlots(tmp_path), balance.ConnectionSlots(tmp_path)
    assert a.index == b.index            # the same process claims its own slot again
    b.index = a.index + 1                # as a second worker of the same service
    b._write()
    for _ in range(5):
        a.opened()
    b.opened()
    a._read_at = b._read_at = -1.0
    assert a.crowded() and not b.crowded()
    a.retiring += 1
    assert a.crowded()                   # (5 - 1) - (1 + 1) > 1: the retiring ones count as moved
    a.retiring += 1
    assert not a.crowded()               # (5 - 2) - (1 + 2) = 0: 15/1 retires 7, not 13
    a.closed(retired=True)
    assert a.count == 4 and a.retiring == 1
    # a dead worker's slot: freed when it looks least loaded, then taken over by a new worker
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    balance._SLOT.pack_into(a._map, (a.index + 2) * balance._SLOT.size, pid, a.parent, 0)
    a._read_at = -1.0
    a.retiring = 0
    assert a._least_other()[1] == pid
    assert a.crowded()                   # 4 against b's 1, once the dead worker's 0 is seen dead
    assert a._least[1] == os.getpid() and a._least[0] == 1
    assert balance._SLOT.unpack_from(a._map, (a.index + 2) * balance._SLOT.size)[0] == 0
    other = tmp_path / "other"                     # a new worker takes the first slot not held by a live process
    other.mkdir()
    seed = balance.ConnectionSlots(other)
    balance._SLOT.pack_into(seed._map, 0, os.getppid(), 1, 3)      # live (this test's parent)
    balance._SLOT.pack_into(seed._map, balance._SLOT.size, pid, 1, 5)   # dead
    c = balance.ConnectionSlots(other)
    assert c.index == 1 and balance._SLOT.unpack_from(c._map, balance._SLOT.size) == (os.getpid(), os.getppid(), 0)
    assert os.path.getsize(tmp_path / balance._FILE) == balance.SLOTS * balance._SLOT.size


def test_table_reads_rows_like_numpy():
    rows = np.random.default_rng(0).normal(size=(7, 3)).tolist()
    assert np.array_equal(wire._table(rows), np.array(rows))
    assert np.isnan(wire._table([[1.0, None], [2.0, 3.0]])[0, 1])
    for ragged in ([[1.0, 2.0], [3.0], [4.0, 5.0, 6.0]], [[1.0], [2.0, 3.0]]):   # never silently cut or padded
        with pytest.raises(ValueError):
            wire._table(ragged)


class _Shapes(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def do_GET(self):
        w = self.wfile.write
        if self.path == "/chunked":
            w(b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\ncontent-type: application/json\r\n\r\n"
              b"4\r\n{\"a\"\r\n6;ext=1\r\n: [1, \r\n3\r\n2]}\r\n0\r\nx-trailer: 1\r\n\r\n")
        elif self.path == "/empty":
            w(b"HTTP/1.1 204 No Content\r\ncontent-length: 0\r\n\r\n")
        elif self.path == "/continue":
            w(b"HTTP/1.1 100 Continue\r\n\r\nHTTP/1.1 200 OK\r\ncontent-length: 9\r\n\r\n{\"b\": 2}\n")
        elif self.path == "/until-close":
            w(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n\r\n{\"c\": 3}")
            self.close_connection = True
        elif self.path == "/large":     # a body over several reads, larger than one read's buffer
            body = b"[" + b",".join(b"%d" % k for k in range(120_000)) + b"]"
            w(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: %d\r\n\r\n" % len(body) + body[:1000])
            self.wfile.flush()
            time.sleep(0.05)
            w(body[1000:])
        elif self.path == "/truncated":
            w(b"HTTP/1.1 200 OK\r\ncontent-length: 100\r\n\r\n{\"d\"")
            self.close_connection = True
        self.wfile.flush()

    def log_message(self, *args):
        pass


@pytest.fixture()
def shapes():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Shapes)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


def test_client_reads_every_answer_shape(shapes):
    from cocoa_db.errors import CocoaError

    c = _Connections(shapes, {}, 10.0, 5.0)
    try:
        for _ in range(2):   # and again on the kept-open connection
            r = c.request("GET", "/chunked", None)
            assert r.status_code == 200 and r.json() == {"a": [1, 2]}
            r = c.request("GET", "/empty", None)
            assert r.status_code == 204 and r.content == b""
            r = c.request("GET", "/continue", None)
            assert r.status_code == 200 and r.json() == {"b": 2}
            r = c.request("GET", "/large", None)
            assert r.status_code == 200 and r.json() == list(range(120_000))
        conn = c._local.conn
        assert c.request("GET", "/until-close", None).json() == {"c": 3}
        assert c._local.conn is None and conn.sock is None          # not reused after a close-delimited body
        with pytest.raises(CocoaError, match="did not answer") as exc:
            c.request("GET", "/truncated", None)
        assert exc.value.reason == "unreachable"
        assert c.request("GET", "/empty", None).status_code == 204  # a new connection after the failure
    finally:
        c.close()


def test_client_reuses_a_connection_whose_descriptor_is_over_1023(shapes):
    """select() refuses descriptors >= 1024 (a service or a notebook with many files open)."""
    import os
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 1200:
        pytest.skip(f"the hard limit on open files is {hard}: no descriptor over 1023 to test with")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 1200), hard))
    held = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
    c = _Connections(shapes, {}, 10.0, 5.0)
    try:
        assert c.request("GET", "/empty", None).status_code == 204
        conn = c._local.conn
        assert conn.sock.fileno() >= 1024
        assert c.request("GET", "/empty", None).status_code == 204
        assert c._local.conn is conn                  # reused, not dropped as "readable while idle"
    finally:
        c.close()
        for fd in held:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def test_client_closes_the_connections_of_threads_that_ended(shapes):
    c = _Connections(shapes, {}, 10.0, 5.0)
    try:
        for _ in range(20):
            t = threading.Thread(target=lambda: c.request("GET", "/empty", None))
            t.start()
            t.join()
        open_conns = [conn for _, conn in c._all if conn.sock is not None]
        assert len(open_conns) == 1                   # the last thread's; the 19 before it were closed
        assert c.request("GET", "/empty", None).status_code == 204
    finally:
        c.close()
    assert c._all == []


def test_client_request_is_one_write():
    """Request line, headers and body leave in one send (two writes each wake the server)."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        c = _Connections(f"http://127.0.0.1:{srv.getsockname()[1]}", {"authorization": "Bearer t"}, 10.0, 5.0)
        sent = []
        real = socket.socket.sendall

        def spy(sock, data, *a):
            sent.append(bytes(data))
            return real(sock, data, *a)

        done = threading.Event()

        def answer():
            conn, _ = srv.accept()
            with conn:
                data = b""
                while not data.endswith(b'{"x":1}'):
                    data += conn.recv(4096)
                conn.send(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}")   # not the spied sendall
                done.wait(5)

        t = threading.Thread(target=answer)
        t.start()
        socket.socket.sendall = spy
        try:
            assert c.request("POST", "/v1/x", b'{"x":1}').json() == {}
        finally:
            socket.socket.sendall = real
            done.set()
            t.join()
            c.close()
    assert len(sent) == 1 and sent[0].startswith(b"POST /v1/x HTTP/1.1\r\n") and sent[0].endswith(b'\r\n\r\n{"x":1}')
    assert b"authorization: Bearer t\r\n" in sent[0] and b"content-length: 7\r\n" in sent[0]


def test_shared_state_doc_follows_its_file(tmp_path, monkeypatch):
    """``get(shared=True)`` returns the doc read last while the file is the same and settled,
    and the new one as soon as any worker rewrites it (every write is a new file)."""
    from cocoa_db.query.service import state
    from cocoa_db.query.service.errors import NotFound
    from cocoa_db.query.service.state import SharedState

    monkeypatch.setattr(state, "STABLE_NS", 50_000_000)      # 50 ms instead of 2 s
    a, b = SharedState(tmp_path), SharedState(tmp_path)      # two workers
    a.put("scenes", "scene-1", {"version": 0, "q": [0.0]})
    just_written = b.get("scenes", "scene-1", shared=True)
    assert b.get("scenes", "scene-1", shared=True) is not just_written   # not kept before it settled
    time.sleep(0.1)
    b.get("scenes", "scene-1", shared=True)      # marked used (atime, ctime): read again once
    first = b.get("scenes", "scene-1", shared=True)
    assert b.get("scenes", "scene-1", shared=True) is first and first["version"] == 0
    for v in range(1, 6):     # quick rewrites, same size: still seen at once
        a.put("scenes", "scene-1", {"version": v, "q": [0.0]})
        assert b.get("scenes", "scene-1", shared=True)["version"] == v
    a.delete("scenes", "scene-1")
    with pytest.raises(NotFound):
        b.get("scenes", "scene-1", shared=True)


def test_prune_passes_over_a_write_left_half_done(tmp_path):
    """A worker killed inside atomic_write leaves ``.tmp-*.json``: pruning must not take it for
    an entry (its name is no id), and removes it once it is older than the entries' age limit."""
    import os

    from cocoa_db.query.service.state import SharedState

    st = SharedState(tmp_path)
    st.put("plans", "plan-1", {"x": 1})
    leftover = tmp_path / "plans" / ".tmp-abc123.json"
    leftover.write_text("{")
    st.prune("plans")
    assert leftover.exists() and st.get("plans", "plan-1")["x"] == 1
    old = __import__("time").time() - st.max_age_s - 60
    os.utime(leftover, (old, old))
    st.put("plans", "plan-2", {"x": 2})
    st.prune("plans")
    assert not leftover.exists() and st.get("plans", "plan-2")["x"] == 2


def test_store_watcher_sees_a_replaced_store(tmp_path):
    """``StoreWatcher.current`` (one stat of the folder per request): a rebuild's rename, a new
    and a removed store are seen at once, a store rewritten in place within ``RESCAN_S``."""
    import os

    from cocoa_db.query.service import planners

    store = tmp_path / "reachability.left_arm.h5"
    store.write_bytes(b"a" * 100)
    w = planners.StoreWatcher(tmp_path)
    first = w.current()
    assert first == w.signature() and set(first) == {store.name}
    tmp = tmp_path / (store.name + ".partial")
    tmp.write_bytes(b"b" * 100)
    os.replace(tmp, store)                         # what a rebuild does
    assert w.current() != first and w.current() == w.signature()
    (tmp_path / "grasp.left_gripper.knife.h5").write_bytes(b"c")
    assert "grasp.left_gripper.knife.h5" in w.current()
    (tmp_path / "grasp.left_gripper.knife.h5").unlink()
    assert set(w.current()) == {store.name}
    time.sleep(planners.COARSE_S + 0.05)          # the folder's change is no longer recent
    before = w.current()
    with open(store, "r+b") as f:                 # rewritten in place: the folder's stat is the same
        f.seek(0, 2)
        f.write(b"x")
    assert w.current() == before                  # not yet: the folder alone was looked at
    w._scanned -= planners.RESCAN_S + 0.01
    assert w.current() != before and w.current() == w.signature()


def test_query_turns_in_arrival_order():
    """``QueryTurns``: an idle worker runs at once; queries that arrive while one runs take their
    turns in arrival order; a request cancelled while it waits, or after its turn came, blocks no one."""
    import asyncio

    from cocoa_db.query.service.app import QueryTurns

    async def main():
        turns, order = QueryTurns(), []

        async def query(name, hold=0.0):
            await turns.acquire()
            try:
                order.append(name)
                if hold:
                    await asyncio.sleep(hold)    # a query that yields (the loop's others queue meanwhile)
            finally:
                turns.release()

        await query("alone")                     # no waiting
        first = asyncio.create_task(query("a", 0.05))
        await asyncio.sleep(0)
        rest = [asyncio.create_task(query(n)) for n in "bcd"]
        doomed = asyncio.create_task(query("cancelled"))
        await asyncio.sleep(0.01)
        doomed.cancel()                          # while it waits
        late = asyncio.create_task(query("e"))
        await asyncio.gather(first, *rest, late)
        assert order == ["alone", "a", "b", "c", "d", "e"]
        assert doomed.cancelled()
        for cancel_after_hand_over in (False, True):
            del order[:]
            await turns.acquire()                # this test holds the turn
            y, z = asyncio.create_task(query("y")), asyncio.create_task(query("z"))
            await asyncio.sleep(0)               # both wait
            turns.release()                      # y's turn is handed over at the next iteration ...
            if cancel_after_hand_over:
                await asyncio.sleep(0)           # ... which has run: y has its turn but has not run
            y.cancel()
            await z
            assert order == ["z"] and y.cancelled() and not turns._busy and not turns._waiting

    asyncio.run(main())


def test_a_plan_that_could_not_be_stored_is_a_typed_error_for_its_execution(tmp_path):
    """The answer with its plan_id is sent before the plan is stored: when storing fails, starting
    the plan says so (409 plan_not_stored), not 404 "unknown" after a wait."""
    import asyncio

    from cocoa_db.errors import PlanningFailed
    from cocoa_db.query.service.app import Worker
    from cocoa_db.query.service.executions import Executions
    from cocoa_db.query.service.errors import status_of
    from cocoa_db.query.service.state import SharedState

    worker = object.__new__(Worker)         # only what keep_plan uses: no robot, no Planners
    worker.state = SharedState(tmp_path)
    plan_id, store = worker.keep_plan(lambda: {}["no such result"])
    asyncio.run(store())
    executions = Executions(worker.state, robot_loader=None)
    try:
        with pytest.raises(PlanningFailed, match=r"could not be stored: KeyError") as exc:
            executions.start("exec-1", plan_id)
        assert exc.value.reason == "plan_not_stored" and status_of(exc.value) == 409
    finally:
        executions.pool.shutdown()

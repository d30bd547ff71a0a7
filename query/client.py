"""The query API over HTTP: :class:`Client` has the :class:`~cocoa_db.query.Planner`'s method
names and returns the same result dataclasses, from a running ``cocoa-db serve``.

>>> from cocoa_db.query.client import Client
>>> c = Client("http://127.0.0.1:8000")                 # token=... when the service has one
>>> place = c.base_poses("knife").best
>>> nav = c.navigate(None, place.base_pose)
>>> run = c.execute(nav.plan_id)                        # on the simulated controller
>>> for event in c.events(run["execution_id"]): ...

Every result carries ``plan_id`` (for :meth:`execute`); a motion's ``trajectory`` is the
sampled :class:`~cocoa_db.trajectory.TrajectoryPoints` (``path`` and ``contour`` are None).
A failure raises the service's error class from :mod:`cocoa_db.errors` (``PlanningFailed``
with its ``reason``, ``InvalidInput``, ``DatabaseError``, ...).
"""

from __future__ import annotations

import http.client
import json
import select
import socket
import threading
import urllib.parse

import numpy as np

from cocoa_db import errors
from cocoa_db.query.service import wire
from cocoa_db.spatial import transforms_to_rows

NPY = "application/x-npy"


def _raise_for(resp) -> None:
    if resp.status_code < 400:
        return
    try:
        body = resp.json()
        cls_name, reason, message = body["error"], body["reason"], body["message"]
    except (ValueError, KeyError, TypeError):
        raise errors.CocoaError(f"HTTP {resp.status_code}: {resp.text[:200]}") from None
    if cls_name == "PlanningFailed":
        raise errors.PlanningFailed(message, reason=reason)
    from cocoa_db.query.service import errors as service_errors

    cls = getattr(errors, cls_name, None) or getattr(service_errors, cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, errors.CocoaError)):
        cls = errors.CocoaError
    exc = cls(message)
    exc.reason = reason
    raise exc


class Reply:
    """One answer of :class:`_Connections`: ``status_code``, ``headers`` (lower-case names),
    ``content`` (bytes, or the bytearray the body was read into); the part of an
    ``httpx.Response`` the client reads."""

    def __init__(self, status_code: int, headers: dict, content: bytes):
        self.status_code, self.headers, self.content = status_code, headers, content

    def json(self):
        """The decoded answer: msgpack or JSON, as its ``content-type`` says (:func:`~.service.wire.decode`)."""
        return wire.decode(self.content, self.headers.get("content-type", wire.JSON)) if self.content else {}

    @property
    def text(self) -> str:
        return self.content.decode("utf-8", "replace")


#: msgpack answers when msgpack is importable (arrays as raw bytes: :mod:`~.service.wire`), else JSON
_ACCEPT = f"{wire.MSGPACK}, {wire.JSON};q=0.5" if wire.has_msgpack() else wire.JSON


class _Stale(Exception):
    """The service closed a kept-open connection before answering (its idle timeout, a restart)."""


#: errors of a keep-alive connection the service closed meanwhile
_STALE = (_Stale, ConnectionResetError, BrokenPipeError)
_NO_BODY = (204, 304)
_RX = 262144          # bytes a connection reads at once


class _Conn:
    """One HTTP/1.1 connection: a request is one ``sendall`` (request line, headers and body
    together: two writes would each wake the server), the answer is read with ``recv_into`` and
    parsed here (status line, headers, a ``Content-Length`` or chunked body). ``http.client``
    did the same work through ``email.parser`` and a buffered file, about 0.1 ms more a request
    after the client sat idle in its own query (cold caches triple every per-request cost)."""

    def __init__(self, host: str, port: int, https: bool, timeout_s: float, connect_timeout_s: float):
        sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if https:
                import ssl

                sock = ssl.create_default_context().wrap_socket(sock, server_hostname=host)
            sock.settimeout(timeout_s)
        except BaseException:
            sock.close()
            raise
        self.sock = sock
        self._poll = select.poll()   # poll, not select: select refuses descriptors >= 1024
        self._poll.register(sock, select.POLLIN | select.POLLHUP | select.POLLERR)
        self._buf = bytearray()
        self._rx = memoryview(bytearray(_RX))   # every recv lands here (no new 256 KB object per read)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def idle_readable(self) -> bool:
        """True when the server sent something (its close) while nothing was asked: not reusable."""
        return bool(self._buf) or bool(self._poll.poll(0))

    def _more(self) -> None:
        n = self.sock.recv_into(self._rx)
        if not n:
            raise http.client.IncompleteRead(bytes(self._buf))
        self._buf += self._rx[:n]

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._more()
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _body(self, n: int) -> bytearray:
        """The next ``n`` bytes, read straight into their own buffer (an answer's body: one copy)."""
        have = len(self._buf)
        if have >= n:
            if have == n:
                out, self._buf = self._buf, bytearray()
                return out
            out = self._buf[:n]
            del self._buf[:n]
            return out
        out = bytearray(n)
        out[:have] = self._buf
        self._buf.clear()
        view = memoryview(out)[have:]
        while len(view):
            k = self.sock.recv_into(view)
            if not k:
                raise http.client.IncompleteRead(bytes(out[:n - len(view)]))
            view = view[k:]
        return out

    def _line(self) -> bytes:
        while (i := self._buf.find(b"\r\n")) < 0:
            self._more()
        return self._take(i + 2)[:-2]

    def request(self, data: bytes, head_only: bool = False) -> tuple:
        """Send ``data`` (a whole request); ``(status, headers, body, will_close)``."""
        self.sock.sendall(data)
        while True:
            try:
                while (end := self._buf.find(b"\r\n\r\n")) < 0:
                    self._more()
            except http.client.IncompleteRead:
                if not self._buf:
                    raise _Stale("the service closed the connection before answering") from None
                raise
            lines = self._take(end + 4)[:-4].split(b"\r\n")
            version, _, rest = lines[0].partition(b" ")
            status = int(rest[:3])
            if not 100 <= status < 200 or status == 101:
                break                      # 1xx (e.g. 100 Continue): the answer follows
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(b":")
            headers[name.strip().lower().decode("latin-1")] = value.strip().decode("latin-1")
        will_close = version != b"HTTP/1.1" or "close" in headers.get("connection", "").lower()
        if status in _NO_BODY or head_only:
            body = b""
        elif "chunked" in headers.get("transfer-encoding", "").lower():
            body = self._chunked()
        elif "content-length" in headers:
            body = self._body(int(headers["content-length"]))
        else:                              # until the server closes
            will_close = True
            try:
                while True:
                    self._more()
            except http.client.IncompleteRead:
                pass
            body, self._buf = bytes(self._buf), bytearray()
        return status, headers, body, will_close

    def _chunked(self) -> bytes:
        parts = []
        while (size := int(self._line().split(b";", 1)[0], 16)) > 0:
            parts.append(self._take(size))
            self._take(2)
        while self._line():                # trailers, up to the empty line
            pass
        return b"".join(parts)


class _Connections:
    """Keep-alive HTTP/1.1 connections to the service, one per thread, for the JSON requests.

    Why not httpx here: its request costs ~0.7 ms more on loopback (headers and body go out in
    two writes, each waking the server, and h11's per-event work); :class:`_Conn` writes the
    request in one ``send`` with TCP_NODELAY. A connection the server closed while idle (its
    keep-alive timeout) is replaced before use; a request failing on a reused connection is sent
    once more on a new one, except ``POST /v1/executions`` (it would start the plan twice)."""

    def __init__(self, url: str, headers: dict, timeout_s: float, connect_timeout_s: float):
        u = urllib.parse.urlsplit(url)
        if u.scheme not in ("http", "https") or not u.hostname:
            raise errors.InvalidInput(f"url must be http://HOST[:PORT] or https://HOST[:PORT], got {url!r}")
        self.url, self.https, self.host = url, u.scheme == "https", u.hostname
        self.port = u.port or (443 if self.https else 80)
        self.prefix = u.path.rstrip("/")
        fixed = {"host": u.netloc, "accept": _ACCEPT, **headers}
        self._head = "".join(f"{k}: {v}\r\n" for k, v in fixed.items()).encode("latin-1")   # the same on every request
        self.timeout_s, self.connect_timeout_s = timeout_s, connect_timeout_s
        self._local = threading.local()
        self._all: list = []       #: (thread, its connection) of every thread that made one
        self._lock = threading.Lock()
        self.hooks: list = []      #: callables of each Reply (the benchmark reads server-timing)

    def _new(self) -> _Conn:
        """A new connection for this thread; the connections of threads that ended are closed
        (a pool that recycles threads would otherwise keep one socket per thread it ever ran)."""
        conn = _Conn(self.host, self.port, self.https, self.timeout_s, self.connect_timeout_s)
        with self._lock:
            ended = [c for t, c in self._all if not t.is_alive()]
            self._all = [(t, c) for t, c in self._all if t.is_alive()] + [(threading.current_thread(), conn)]
        for c in ended:
            c.close()
        return conn

    def _get(self):
        """This thread's connection and whether it was used before (None: none yet, or closed by the server)."""
        conn = getattr(self._local, "conn", None)
        if conn is not None and (conn.sock is None or conn.idle_readable()):
            self._drop(conn)    # readable while idle: the server closed it (or broke the protocol)
            conn = None
        if conn is None:
            conn = self._local.conn = self._new()
            return conn, False
        return conn, True

    def _drop(self, conn) -> None:
        conn.close()
        self._local.conn = None
        with self._lock:
            self._all = [(t, c) for t, c in self._all if c is not conn]

    def _message(self, method: str, path: str, body: bytes | None) -> bytes:
        line = f"{method} {self.prefix}{path} HTTP/1.1\r\n".encode("latin-1")
        if body is None:
            return line + self._head + b"\r\n"
        return b"".join((line, self._head, b"content-type: application/json\r\ncontent-length: ",
                         str(len(body)).encode(), b"\r\n\r\n", body))

    def request(self, method: str, path: str, body: bytes | None) -> Reply:
        data = self._message(method, path, body)
        for attempt in (0, 1):
            conn = None
            try:
                conn, reused = self._get()
                status, headers, content, will_close = conn.request(data, head_only=method == "HEAD")
            except _STALE as exc:
                if conn is not None:
                    self._drop(conn)
                if attempt == 0 and reused and not (method == "POST" and path == "/v1/executions"):
                    continue
                raise _unreachable(self.url, exc) from None
            except (OSError, ValueError, http.client.HTTPException) as exc:
                if getattr(self._local, "conn", None) is not None:
                    self._drop(self._local.conn)
                raise _unreachable(self.url, exc) from None
            if will_close:
                self._drop(conn)
            reply = Reply(status, headers, content)
            for hook in self.hooks:
                hook(reply)
            return reply

    def close(self) -> None:
        with self._lock:
            conns, self._all = self._all, []
        for _, conn in conns:
            conn.close()


def _encode(body: dict) -> bytes:
    """``body`` as strict JSON (what httpx's ``json=`` sent): NaN and infinity are refused here."""
    try:
        return json.dumps(body, ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode()
    except ValueError as exc:
        raise errors.InvalidInput(f"body: JSON has no NaN or infinity ({exc})") from None


def _unreachable(url: str, exc: Exception) -> errors.CocoaError:
    err = errors.CocoaError(f"the service at {url} did not answer: {type(exc).__name__}: {exc}")
    err.reason = "unreachable"
    return err


def _rows(T) -> list | None:
    return None if T is None else transforms_to_rows(np.asarray(T, dtype=float)).tolist()


def _base(value) -> list | None:
    """A base pose argument: (x, y, yaw), a (4, 4) transform, or None."""
    if value is None:
        return None
    if hasattr(value, "as_array"):     # a BasePose
        value = value.as_array()
    a = np.asarray(value, dtype=float)
    if a.shape == (4, 4):
        from cocoa_db.spatial import BasePose

        a = BasePose.from_transform(a).as_array()
    return a.tolist()


class Client:
    """A client of ``cocoa-db serve`` at ``url`` (``token``: its bearer token). ``timeout_s``: the
    time budget asked of each query (None: the service's)."""

    def __init__(self, url: str, token: str | None = None, *, timeout_s: float | None = None, scene_id: str | None = None):
        import httpx

        headers = {"authorization": f"Bearer {token}"} if token else {}
        self.timeout_s = timeout_s
        self.scene_id = scene_id        #: queries see this scene copy (None: the service's scene)
        self._http = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=httpx.Timeout(60.0, connect=5.0))
        self._conns = _Connections(url.rstrip("/"), headers, 60.0, 5.0)   # the JSON requests (see there why)
        self._robot = None

    def close(self) -> None:
        self._conns.close()
        self._http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ----- plumbing ---------------------------------------------------------------------------
    def request(self, method: str, path: str, body: dict | None = None) -> dict:
        """One JSON request; returns the decoded answer or raises the service's error."""
        resp = self._conns.request(method, path, None if body is None else _encode(body))
        _raise_for(resp)
        return resp.json()

    def _query(self, path: str, body: dict) -> dict:
        body = {k: v for k, v in body.items() if v is not None}
        if self.timeout_s is not None:
            body["timeout_s"] = self.timeout_s
        if self.scene_id is not None:
            body["scene_id"] = self.scene_id
        return self.request("POST", path, body)

    @staticmethod
    def _with_plan(result, d: dict):
        result.plan_id = d.get("plan_id")
        return result

    # ----- info -------------------------------------------------------------------------------
    def health(self) -> dict:
        return self._http.get("/healthz").json()

    def robot(self) -> dict:
        """``GET /v1/robot``: joint names (the order of joint vectors), limits, arms, frames."""
        if self._robot is None:
            self._robot = self.request("GET", "/v1/robot")
        return self._robot

    def stores(self) -> list:
        return self.request("GET", "/v1/stores")["stores"]

    # ----- queries (the Planner's names) ------------------------------------------------------
    def ik(self, arm: str, Ts_base_tool, free_values=None, *, binary: bool = True):
        """Every IK solution of poses ``Ts_base_tool (N, 4, 4)`` (or rows ``(N, 7)``) of ``arm``'s
        tool in its base frame: an :class:`~cocoa_db.ik.result.IKResult`. ``binary``: .npy bodies."""
        T = np.asarray(Ts_base_tool, dtype=float)
        rows = transforms_to_rows(T) if T.shape[-2:] == (4, 4) else T
        rows = rows.reshape(-1, 7)
        if not binary:
            d = self._query("/v1/ik", {"arm": arm, "poses": rows.tolist(),
                                       "free_values": None if free_values is None else list(map(float, free_values))})
            return wire.ik_from_wire(d, len(self.robot()["arms"][arm]["joints"]))
        params = {"arm": arm}
        if free_values is not None:
            params["free_values"] = ",".join(repr(float(v)) for v in free_values)
        if self.timeout_s is not None:
            params["timeout_s"] = str(self.timeout_s)
        resp = self._http.post("/v1/ik", params=params, content=wire.npy_bytes(np.asarray(rows, dtype=float)),
                               headers={"content-type": NPY, "accept": NPY})
        _raise_for(resp)
        meta = json.loads(resp.headers["x-ik-meta"])
        arr = wire.npy_array(resp.content, "the service's answer")
        return wire.ik_from_rows(arr, meta["poses"], meta["slots"], meta["solver"], meta["ik_type"], meta["free_index"])

    def grasps(self, obj: str, T_world_base=None, arm=None, *, base_pose=None, max_grasps: int | None = None):
        """The valid grasps of ``obj`` with the base at ``T_world_base (4, 4)`` or ``base_pose``
        (:class:`~cocoa_db.spatial.BasePose` or ``(x, y, yaw)``; neither: the scene's current pose)."""
        if T_world_base is not None and base_pose is not None:
            raise errors.InvalidInput("give T_world_base (4, 4) or base_pose (x, y, yaw), not both")
        if T_world_base is not None and np.asarray(T_world_base).shape != (4, 4):
            raise errors.InvalidInput(f"T_world_base must be one (4, 4) transform (a floor pose goes in base_pose), "
                                      f"got shape {np.asarray(T_world_base).shape}")
        d = self._query("/v1/grasps", {"object": obj, "arm": arm, "max_grasps": max_grasps,
                                       "base_pose": _base(T_world_base if base_pose is None else base_pose)})
        return self._with_plan(wire.grasps_from_wire(d), d)

    def base_poses(self, target, arm=None, *, method: str = "inverse_reachability", seed: int = 0, n: int | None = None):
        """Verified base placements reaching ``target`` (an object name or ``T_world_tool (4, 4)``)."""
        t = target if isinstance(target, str) else _rows(target)
        d = self._query("/v1/base-poses", {"target": t, "arm": arm, "method": method, "seed": seed, "n": n})
        return self._with_plan(wire.placements_from_wire(d), d)

    def navigate(self, start, goal, *, seed: int = 0, planner: str | None = None, time_budget: float | None = None,
                 rate_hz: float = 50.0):
        """A base motion from ``start`` to ``goal`` (each (x, y, yaw), a named pose, or None: current)."""
        def pose(p):
            return p if p is None or isinstance(p, str) else [float(v) for v in p]

        d = self._query("/v1/navigate", {"start": pose(start), "goal": pose(goal), "seed": seed, "planner": planner,
                                         "time_budget": time_budget, "rate_hz": rate_hz})
        return self._with_plan(wire.navigation_from_wire(d), d)

    def arm_motion(self, arm: str, q_start, goal, *, seed: int = 0, ignore=(), touching: str | None = None,
                   planner: str | None = None, time_budget: float | None = None, rate_hz: float = 50.0):
        """A motion of ``arm`` from ``q_start (n,)`` (None: current) to joints ``(n,)`` or ``T_world_tool (4, 4)``."""
        g = np.asarray(goal, dtype=float)
        goal_wire = {"pose": _rows(g)} if g.shape == (4, 4) else g.tolist()
        d = self._query("/v1/arm-motion", {"arm": arm, "goal": goal_wire, "seed": seed, "ignore": list(ignore),
                                           "q_start": None if q_start is None else np.asarray(q_start, float).tolist(),
                                           "touching": touching, "planner": planner, "time_budget": time_budget,
                                           "rate_hz": rate_hz})
        return self._with_plan(wire.arm_motion_from_wire(d), d)

    # ----- scene copies -----------------------------------------------------------------------
    def new_scene(self) -> str:
        """A private copy of the service's scene; this client's queries see it from now on."""
        self.scene_id = self.request("POST", "/v1/scenes")["scene_id"]
        return self.scene_id

    def move_object(self, name: str, T_world_object, kind: str | None = None) -> dict:
        return self.request("PUT", f"/v1/scenes/{self.scene_id}/objects/{name}", {"pose": _rows(T_world_object), "kind": kind})

    add_object = move_object

    def remove_object(self, name: str) -> dict:
        return self.request("DELETE", f"/v1/scenes/{self.scene_id}/objects/{name}")

    def set_state(self, q=None, base_pose=None) -> dict:
        body = {"q": None if q is None else np.asarray(q, float).tolist(), "base_pose": _base(base_pose)}
        return self.request("PUT", f"/v1/scenes/{self.scene_id}/state", {k: v for k, v in body.items() if v is not None})

    # ----- executions -------------------------------------------------------------------------
    def execute(self, plan_id: str) -> dict:
        """Run a plan on the simulated controller: ``{"execution_id", "plan_id", "state"}``."""
        return self.request("POST", "/v1/executions", {"plan_id": plan_id})

    def execution(self, execution_id: str) -> dict:
        return self.request("GET", f"/v1/executions/{execution_id}")

    def stop(self, execution_id: str) -> dict:
        """Quick stop."""
        return self.request("DELETE", f"/v1/executions/{execution_id}")

    def events(self, execution_id: str):
        """The execution's server-sent events as dicts (``type``: joint_state, step_started,
        step_done, quick_stop, end), until the end."""
        with self._http.stream("GET", f"/v1/executions/{execution_id}/events", timeout=None) as resp:
            if resp.status_code >= 400:
                resp.read()
                _raise_for(resp)
            for line in resp.iter_lines():
                if line.startswith("data: "):
                    event = json.loads(line[6:])
                    yield event
                    if event["type"] == "end":
                        return

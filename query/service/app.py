"""The HTTP application: ``create_app(config)`` (one per worker process) and its routes.

Every route answers JSON, or msgpack to a client that asks (:class:`Answer`; ``/v1/ik`` also
``application/x-npy``); every failure the body of :mod:`.errors`, in JSON. Queries run within a
time budget on the event loop or the worker's planner thread (:meth:`Worker.run`); the routes
with one JSON body skip FastAPI's request handling (:mod:`.fastpath`).
"""

from __future__ import annotations

import asyncio
import collections
import gc
import logging
import threading
import time

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.background import BackgroundTask
from starlette.exceptions import HTTPException as StarletteHTTPException

from cocoa_db.errors import CocoaError, CorruptDatabase, InvalidInput, PlanningFailed
from cocoa_db.query.service import models as m
from cocoa_db.query.service import wire
from cocoa_db.query.service.errors import NotFound, error_body, status_of
from cocoa_db.query.service.fastpath import JSONBodyRoutes
from cocoa_db.query.service.guard import Guard
from cocoa_db.query.service.state import SharedState, new_id

NPY = "application/x-npy"
ERRORS = {s: {"model": m.ErrorBody} for s in (401, 404, 409, 413, 422, 500, 503, 504)}
_spans = threading.local()   # the planner thread's phases of the running request (:func:`mark`)
#: the worker's requests after which everything alive is collected and frozen out of the garbage
#: collector's reach (:meth:`Worker.settle`): by then the stores, tables and checkers are built
FREEZE_AFTER = frozenset(2 ** k for k in range(9))


def mark(phase: str) -> None:
    """End phase ``phase`` of the request running on this planner thread (``query``, ``wire``,
    ``plan``, ...): its duration goes into the answer's ``server-timing`` header."""
    marks = getattr(_spans, "marks", None)
    if marks is not None:
        marks.append((phase, time.perf_counter()))


class QueryTurns:
    """A worker's queries on its event loop, one at a time in arrival order, with the loop's I/O
    between them. Without it the loop ran every ready query back to back in one iteration before
    it looked at its sockets again, and a new connection (accepted, then read, then queried: three
    iterations) waited three rounds of every other client's query: at 64 clients its first answer
    took 5-15 s against ~1 s for the others (p99/p50 10-18). An idle worker runs a query at once."""

    def __init__(self):
        self._busy = False
        self._waiting: collections.deque = collections.deque()

    async def acquire(self) -> None:
        if self._busy or self._waiting:
            fut = asyncio.get_running_loop().create_future()
            self._waiting.append(fut)
            try:
                await fut
            except BaseException:
                if fut.done() and not fut.cancelled():
                    self.release()          # the turn was handed to this request: pass it on
                elif fut in self._waiting:
                    self._waiting.remove(fut)
                raise
        self._busy = True

    def release(self) -> None:
        """The query ended: the next one gets its turn at the loop's next iteration, after the
        loop has read its sockets (requests that arrived meanwhile queue behind)."""
        self._busy = False
        if self._waiting:
            self._busy = True               # held for the next, so that no newcomer overtakes it
            asyncio.get_running_loop().call_soon(self._hand_over)

    def _hand_over(self) -> None:
        while self._waiting:
            fut = self._waiting.popleft()
            if not fut.done():
                fut.set_result(None)
                return
        self._busy = False


class Worker:
    """What one worker process holds: the robot, its Planners, the shared state, its executions."""

    def __init__(self, config):
        from cocoa_db.query.service.executions import Executions
        from cocoa_db.query.service.planners import WorkerPlanners
        self.config = config
        load = config.load_robot
        self.robot = load()
        self.planners = WorkerPlanners(config, self.robot)
        self.state = SharedState(config.state_dir, config.max_entries, config.max_age_s)
        self.executions = Executions(self.state, load)
        self.served = 0       #: requests run (:meth:`run`)
        self.turns = QueryTurns()
        self.settle()

    @staticmethod
    def settle() -> None:
        """Collect, then freeze what is alive (``gc.freeze``): the robot, the open stores, their
        tables and checkers stay for the worker's life, and without this every full collection
        walked them all (~140k objects: 40-160 ms each, 48 times in 400 requests at 16 clients,
        a fifth of the worker's time and its p99). Called at the start and after the worker's
        1st, 2nd, 4th ... 256th request (:data:`FREEZE_AFTER`: the caches the first queries build),
        just after the answer is sent; a frozen object is still freed when its count drops to 0."""
        gc.collect()
        gc.freeze()

    def _count(self) -> None:
        self.served += 1
        if self.served in FREEZE_AFTER:    # after the answer: the loop's next step
            asyncio.get_running_loop().call_soon(self.settle)

    async def run(self, fn, timeout_s: float | None):
        """``fn()``, the worker's only user of its Planners, within ``timeout_s`` (default: the
        service's); past it PlanningFailed 'timeout' (504).

        ``run_on="loop"`` (the default) calls it on the event loop, in its turn (:class:`QueryTurns`):
        no thread hops, which cost 0.5-5 ms a request on a loaded 2-core machine (two wake-ups
        and the GIL passed back and forth), but the loop waits for it, so a query past its budget
        answers 504 when it ends.
        ``run_on="thread"`` runs it on the planner thread and answers 504 at the budget (the query
        still finishes there). A Response gets the header ``server-timing: wait;dur=MS, run;dur=MS,
        PHASE;dur=MS...`` (queued for the thread, running: the query, its wire form, its plan,
        the encoding; the phases the route marks with :func:`mark`)."""
        budget = self.config.timeout_s if timeout_s is None else timeout_s
        t_submit = time.perf_counter()
        spans = []

        def timed():
            t0 = time.perf_counter()
            _spans.marks = [("", t0)]
            try:
                return fn()
            finally:
                t1 = time.perf_counter()
                marks, _spans.marks = _spans.marks, None
                spans.append((t0 - t_submit, t1 - t0, [(name, t - marks[k][1]) for k, (name, t) in enumerate(marks[1:])]))

        late = PlanningFailed(f"the request did not finish within its time budget of {budget:g} s (timeout_s)",
                              reason="timeout")
        fut = None
        try:
            if self.config.run_on == "loop":
                await self.turns.acquire()
                try:
                    out = timed()
                finally:
                    self.turns.release()
                if spans[0][1] > budget:
                    raise late
            else:
                fut = self.planners.executor.submit(timed)
                out = await asyncio.wait_for(asyncio.wrap_future(fut), budget)
        except CorruptDatabase as exc:
            from cocoa_db.query.service.planners import with_rebuild_command

            raise with_rebuild_command(exc, self.config.db_dir) from None
        except asyncio.TimeoutError:
            fut.cancel()
            raise late from None
        finally:
            self._count()
        if isinstance(out, Response) and spans:
            wait, run, phases = spans[0]
            out.headers["server-timing"] = ", ".join(f"{name};dur={1e3 * dt:.2f}" for name, dt in
                                                     [("wait", wait), ("run", run), *phases])
        return out

    def scene_doc(self, scene_id):
        """The scene copy's doc for a query (read-only: edits read their own, under the copy's lock)."""
        return None if scene_id is None else self.state.get("scenes", scene_id, shared=True)

    def keep_plan(self, make) -> tuple[str, BackgroundTask]:
        """A new plan id, and the task that stores the plan ``make()`` gives (its doc and arrays),
        for the answer's ``background``: the plan is built and its files written just after the
        answer is sent (0.1-0.6 ms off each query's latency); a worker asked for the plan in that
        window waits for it (:meth:`~.executions.Executions.start`). ``make`` reads only what
        does not change under it: the query's result and the Planner it ran on (a scene copy's
        Planner is per version, the service's is replaced, not changed, when a store changes)."""
        plan_id = new_id("plan")

        async def store():   # on the loop (~60 us): a thread of starlette's pool cost two hand-offs more
            try:
                self.state.put("plans", plan_id, *make())
            except Exception as exc:   # the answer is sent: leave why, for POST /v1/executions to say
                logging.getLogger("uvicorn.error").error("storing plan %s failed", plan_id, exc_info=exc)
                self.state.put("plans", plan_id, {"failed": f"{type(exc).__name__}: {exc}", "steps": []})

        return plan_id, BackgroundTask(store)


class Answer(Response):
    """A route's answer ``content`` (a dict; numpy arrays allowed), encoded when it is sent, in
    what the request's ``Accept`` asks for: :data:`~.wire.MSGPACK` (the Client: arrays as raw
    bytes) or JSON (everyone else). Routes declare their ``response_model`` for the schema and
    skip FastAPI's re-validation of the answer."""

    def __init__(self, content: dict, status_code: int = 200, background: BackgroundTask | None = None):
        self.content, self.status_code, self.background = content, status_code, background
        self.body = b""
        self.raw_headers = [(b"vary", b"accept")]

    async def __call__(self, scope, receive, send):
        media = wire.JSON
        for name, value in scope.get("headers", ()):
            if name == b"accept":
                if _MSGPACK in value and wire.has_msgpack():
                    media = wire.MSGPACK
                break
        self.body = wire.encode(self.content, media)
        self.raw_headers[:0] = [(b"content-type", media.encode()), (b"content-length", str(len(self.body)).encode())]
        await super().__call__(scope, receive, send)


_MSGPACK = wire.MSGPACK.encode()


def _json(d: dict, status: int = 200, background: BackgroundTask | None = None) -> Answer:
    """The answer ``d`` (:class:`Answer`); ``background``: run after the answer is sent."""
    return Answer(d, status, background)


def _error(exc: Exception) -> JSONResponse:
    return JSONResponse(error_body(exc), status_code=status_of(exc))


def _validation_message(errors) -> str:
    parts = []
    for e in errors[:5]:
        loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
        parts.append(f"{loc or 'body'}: {e.get('msg', 'invalid')}")
    return "; ".join(parts)


def error_response(exc: Exception) -> JSONResponse:
    """The answer to a failure (the application's exception handlers and :mod:`.fastpath`):
    a CocoaError's status, 422 for a request that fails its model, 404 for no route, 500 with the
    class name for anything unexpected; never a traceback."""
    if isinstance(exc, CocoaError):
        return _error(exc)
    if isinstance(exc, RequestValidationError):
        return _error(InvalidInput(_validation_message(exc.errors())))
    if isinstance(exc, StarletteHTTPException):
        if exc.status_code == 404:
            return _error(NotFound(f"no route {exc.detail}"))
        body = {"error": "InvalidInput", "reason": f"http_{exc.status_code}", "message": str(exc.detail)}
        return JSONResponse(body, status_code=exc.status_code)
    return JSONResponse({"error": type(exc).__name__, "reason": "internal", "message": str(exc)}, status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(CocoaError)
    async def cocoa_error(request, exc):
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request, exc):
        return error_response(exc)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request, exc):
        if exc.status_code == 404:
            return _error(NotFound(f"no route {request.method} {request.url.path}"))
        return error_response(exc)

    @app.exception_handler(Exception)
    async def unexpected(request, exc):
        return error_response(exc)


class ServiceApp:
    """What uvicorn serves: the Guard (token, body limit), CORS when asked and the JSON-body fast
    path (:mod:`.fastpath`) in front of the FastAPI application ``api``, whose own stack (its error
    middleware, exception handlers and router) answers everything the fast path does not. Outside
    that stack, a query passes through none of its five layers (~6 us back to back, several times
    that after an idle). Every other attribute is the FastAPI application's (``routes``, ``state``,
    ``openapi()``, ...)."""

    def __init__(self, api: FastAPI, config):
        self.api = api
        inner = JSONBodyRoutes(api, routes=lambda: api.routes)
        if config.cors:
            from fastapi.middleware.cors import CORSMiddleware

            inner = CORSMiddleware(inner, allow_origins=[config.cors], allow_methods=["*"], allow_headers=["*"])
        self._entry = Guard(inner, token=config.token, max_body_bytes=config.max_body_bytes)

    async def __call__(self, scope, receive, send):
        await self._entry(scope, receive, send)

    def __getattr__(self, name):
        return getattr(self.api, name)


def create_app(config) -> ServiceApp:
    """The application of one worker process for ``config`` (a ServiceConfig): the FastAPI
    application of every route behind the Guard (:class:`ServiceApp`)."""
    app = FastAPI(title="cocoa-db", version="1", description="Grasp, base-pose, navigation, arm-motion and IK queries "
                  "over the cocoa-db databases, and plans executed on the simulated controller (docs/service.md).")
    app.state.worker = Worker(config)
    install_error_handlers(app)
    from cocoa_db.query.service import routes

    routes.add_info_routes(app, app.state.worker)
    routes.add_query_routes(app, app.state.worker)
    routes.add_scene_routes(app, app.state.worker)
    routes.add_execution_routes(app, app.state.worker)
    return ServiceApp(app, config)


def app_from_env() -> ServiceApp:
    """uvicorn's factory for worker processes: the config from :data:`~.config.CONFIG_ENV`."""
    from cocoa_db.query.service.config import ServiceConfig

    return create_app(ServiceConfig.from_env())

"""The JSON-body routes without FastAPI's per-request machinery.

A route whose one parameter is a pydantic body model (``POST /v1/grasps``, ``/v1/base-poses``,
``/v1/navigate``, ``/v1/arm-motion``, ``/v1/executions``) is called here directly: the body is read,
validated by the model in pydantic's JSON mode (one pass in Rust, no ``json.loads`` first) and
handed to the route's own endpoint function, whose Response is sent as it is. FastAPI still
declares the routes, so ``/openapi.json`` and ``/docs`` are unchanged, and everything else
(other methods and paths, a body that is not ``application/json``) goes on to FastAPI's own
stack (its error middleware, exception handlers and router).

Why: a warm query waits ~10 ms between requests, and after that idle the worker's code runs
3-4x slower than back to back (cold caches; an empty 404 costs 0.8-1.3 ms then, against 0.3-0.4
ms for a bare ASGI app on the same uvicorn). FastAPI's request handling (routing over every
route, the content-type parse, ``json.loads``, dependency solving) was 0.4-0.6 ms of each query's
latency in that state; this path is a dict look-up and one validation.

The failures are those of FastAPI's handlers (:func:`~.app.error_response`): 422 naming the
field, the route's CocoaError's status, 500 with the class name for anything unexpected.
"""

from __future__ import annotations

import logging

from pydantic import BaseModel, ValidationError
from starlette.responses import Response

_log = logging.getLogger("uvicorn.error")


def body_model_routes(routes) -> dict:
    """``{path: (model, parameter name, endpoint)}`` of the routes this path can call: ``POST``,
    no path, query, header or cookie parameters, no dependencies, one body parameter that is a
    pydantic model (not optional: an optional body is left to FastAPI)."""
    from fastapi.routing import APIRoute

    table = {}
    for r in routes:
        if not isinstance(r, APIRoute) or "POST" not in r.methods or r.param_convertors:
            continue
        d = r.dependant
        if d.path_params or d.query_params or d.header_params or d.cookie_params or d.dependencies:
            continue
        if len(d.body_params) != 1 or d.request_param_name or d.background_tasks_param_name:
            continue
        model = d.body_params[0].field_info.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):
            table[r.path] = (model, d.body_params[0].name, r.endpoint)
    return table


def _is_json(headers) -> bool:
    for name, value in headers:
        if name == b"content-type":
            main = value.split(b";", 1)[0].strip().lower()
            return main == b"application/json" or (main.startswith(b"application/") and main.endswith(b"+json"))
    return False


class JSONBodyRoutes:
    """ASGI middleware in front of the FastAPI application ``app`` (inside the Guard: the token
    and the body limit are checked first; :class:`~.app.ServiceApp`). ``routes``: a callable
    giving the application's routes, read at the first request (they are added after it)."""

    def __init__(self, app, routes):
        self.app = app
        self._routes = routes
        self._table = None

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] == "POST":
            if self._table is None:
                self._table = body_model_routes(self._routes())
            hit = self._table.get(scope["path"])
            if hit is not None and _is_json(scope["headers"]):
                return await self._call(hit, scope, receive, send)
        await self.app(scope, receive, send)

    async def _call(self, hit, scope, receive, send) -> None:
        from cocoa_db.errors import InvalidInput
        from cocoa_db.query.service.app import _validation_message, error_response

        model, name, endpoint = hit
        chunks = []
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        try:
            try:
                req = model.model_validate_json(chunks[0] if len(chunks) == 1 else b"".join(chunks))
            except ValidationError as exc:
                raise InvalidInput(_validation_message(exc.errors())) from None
            response = await endpoint(**{name: req})
            if not isinstance(response, Response):
                raise TypeError(f"the endpoint of {scope['path']} answered a {type(response).__name__}, not a Response")
        except Exception as exc:   # the answers of the application's exception handlers
            response = error_response(exc)
            if response.status_code == 500:
                _log.error("%s %s failed", scope["method"], scope["path"], exc_info=exc)
        await response(scope, receive, send)

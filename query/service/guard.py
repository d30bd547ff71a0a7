"""The service's door: the bearer token and the body limit, checked before any route runs.

A pure ASGI middleware, so it also guards ``/docs``, ``/openapi.json`` and unknown paths, and a
body over the limit is refused from its ``Content-Length`` or, without one, as soon as the bytes
received pass the limit (the rest is never read).
"""

from __future__ import annotations

import hmac
import json
import time

from cocoa_db.query.service.errors import BodyTooLarge, Unauthorized, error_body, status_of


async def _send_error(send, exc: Exception) -> None:
    body = json.dumps(error_body(exc)).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if isinstance(exc, Unauthorized):
        headers.append((b"www-authenticate", b"Bearer"))
    await send({"type": "http.response.start", "status": status_of(exc), "headers": headers})
    await send({"type": "http.response.body", "body": body})


def _with_app_time(message: dict, seconds: float) -> dict:
    """``message`` (an ``http.response.start``) with ``app;dur=MS`` in its ``server-timing`` header:
    from the request's arrival at this middleware to its answer's start."""
    headers = list(message.get("headers") or [])
    span = f"app;dur={1e3 * seconds:.2f}".encode()
    for k, (name, value) in enumerate(headers):
        if name.lower() == b"server-timing":
            headers[k] = (name, value + b", " + span)
            break
    else:
        headers.append((b"server-timing", span))
    return {**message, "headers": headers}


class Guard:
    """``token``: every request needs ``Authorization: Bearer <token>`` (compared in constant
    time; None: no check). ``max_body_bytes``: larger bodies answer 413."""

    def __init__(self, app, token: str | None, max_body_bytes: int):
        self.app = app
        self.expected = None if token is None else f"Bearer {token}".encode()
        self.limit = int(max_body_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        if self.expected is not None and not hmac.compare_digest(headers.get(b"authorization", b""), self.expected):
            return await _send_error(send, Unauthorized("this service needs the header 'Authorization: Bearer <token>'"))
        length = headers.get(b"content-length")
        too_large = BodyTooLarge(f"the request body is larger than the service's limit of {self.limit} bytes")
        if length is not None and length.isdigit() and int(length) > self.limit:
            return await _send_error(send, too_large)
        received = 0
        started = False
        t0 = time.perf_counter()

        async def counted_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise too_large
            return message

        async def tracked_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True   # the application's whole share, after the route's own spans (server-timing)
                message = _with_app_time(message, time.perf_counter() - t0)
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except BodyTooLarge:
            if not started:
                await _send_error(send, too_large)

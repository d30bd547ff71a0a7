"""uvicorn's httptools protocol with each answer leaving in one TCP segment.

uvicorn writes an answer's head (status line and headers) and its body in two ``transport.write``
calls, and with ``TCP_NODELAY`` each is a segment of its own: the client wakes for the head,
finds no body yet and sleeps again (the Client's ``recv`` calls per answer: 2 for 40-60% of
the base-pose and navigation answers and for every 404). A worker here sets
``TCP_CORK`` at the first write of an event-loop step and clears it when the answer is complete
(or, for a stream, from a callback of the loop's next iteration), so the head and the body of an
answer go out together (the kernel sends a corked socket's full segments as they fill, and
everything within 200 ms at the latest).

``cocoa-db serve --http auto`` (the default, with httptools installed) and ``--http httptools``
use :class:`CorkedHttpTools`; ``--http h11`` is uvicorn's own, for comparison.
"""

from __future__ import annotations

import socket

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from cocoa_db.query.service.balance import worker_slots

class _CorkedTransport:
    """``transport`` whose writes within one event-loop step leave together (module docstring);
    everything else is the transport's own."""

    __slots__ = ("_transport", "_sock", "_loop", "_corked")

    def __init__(self, transport, sock, loop):
        self._transport, self._sock, self._loop, self._corked = transport, sock, loop, False

    def write(self, data) -> None:
        if not self._corked:
            try:
                self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 1)
            except OSError:
                return self._transport.write(data)
            self._corked = True
            self._loop.call_soon(self._uncork)
        self._transport.write(data)

    def _uncork(self) -> None:
        if not self._corked:
            return        # sent already (:meth:`CorkedHttpTools.on_response_complete`)
        self._corked = False
        try:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 0)
        except OSError:
            pass          # closed meanwhile: closing sent what was corked

    def __getattr__(self, name):
        return getattr(self._transport, name)


class CorkedHttpTools(HttpToolsProtocol):
    """:class:`~uvicorn.protocols.http.httptools_impl.HttpToolsProtocol` over a
    :class:`_CorkedTransport` (TCP sockets on Linux; any other transport as it is). With several
    workers it also keeps their connections even (:mod:`.balance`): a crowded worker's request is
    answered with ``Connection: close``."""

    _retired = False
    _slots = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._slots = worker_slots()
        if self._slots is not None:
            self._slots.opened()
        sock = transport.get_extra_info("socket")
        if (hasattr(socket, "TCP_CORK") and sock is not None
                and getattr(sock, "family", None) in (socket.AF_INET, socket.AF_INET6)):
            self.transport = _CorkedTransport(transport, sock, self.loop)

    def connection_lost(self, exc) -> None:
        super().connection_lost(exc)
        if self._slots is not None:
            self._slots.closed(self._retired)
            self._slots = None

    def on_headers_complete(self) -> None:
        """A crowded worker retires this connection: its answer closes it (uvicorn's ``deadline``)."""
        slots = self._slots
        if slots is not None and not self._retired and slots.crowded():
            self._retired = True
            slots.retiring += 1
            self.deadline = 0.0
        super().on_headers_complete()

    def on_response_complete(self) -> None:
        """The answer's last byte is written: send it now, not at the loop's next iteration (the
        route's background task, its plan record, starts before that)."""
        if isinstance(self.transport, _CorkedTransport):
            self.transport._uncork()
        super().on_response_complete()

"""uvicorn's httptools protocol with each answer leaving in one write (and one TCP segment).

uvicorn writes an answer's head (status line and headers) and its body in two ``transport.write``
calls, and with ``TCP_NODELAY`` each is a segment of its own: the client wakes for the head,
finds no body yet and sleeps again (the Client's ``recv`` calls per answer: 2 for 40-60% of
the base-pose and navigation answers and for every 404). Here a worker's transport holds a
head back until the next write, its body's, and hands both to the transport's ``writelines``
(one ``writev``, no copy); a head alone (a HEAD answer, an event stream's start, a 100 Continue)
leaves at the event loop's next iteration or when the answer completes. Session 5 did this with
``TCP_CORK`` set at the first write and cleared at the answer's end: two ``setsockopt`` calls
more per answer, and the answer left only at the clearing, after uvicorn's completion steps.

``cocoa-db serve --http auto`` (the default, with httptools installed) and ``--http httptools``
use :class:`JoinedHttpTools`; ``--http h11`` is uvicorn's own, for comparison.
"""

from __future__ import annotations

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from cocoa_db.query.service.balance import worker_slots

_HEAD = b"HTTP/1."     # how uvicorn's answer heads (and 100 Continue) start


class _JoinedTransport:
    """``transport`` whose answer heads wait for the next write (module docstring); everything
    else is the transport's own (closing sends what is held first)."""

    __slots__ = ("_transport", "_loop", "_held")

    def __init__(self, transport, loop):
        self._transport, self._loop, self._held = transport, loop, None

    def write(self, data) -> None:
        held = self._held
        if held is not None:
            self._held = None
            self._transport.writelines((held, data))
        elif data[:7] == _HEAD:
            self._held = data
            self._loop.call_soon(self.flush)
        else:
            self._transport.write(data)

    def writelines(self, chunks) -> None:
        self.flush()
        self._transport.writelines(chunks)

    def flush(self) -> None:
        """Send what is held (a head whose body did not follow in this step)."""
        held, self._held = self._held, None
        if held is not None and not self._transport.is_closing():
            self._transport.write(held)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    def write_eof(self) -> None:
        self.flush()
        self._transport.write_eof()

    def __getattr__(self, name):
        return getattr(self._transport, name)


class JoinedHttpTools(HttpToolsProtocol):
    """:class:`~uvicorn.protocols.http.httptools_impl.HttpToolsProtocol` over a
    :class:`_JoinedTransport`. With several
    workers it also keeps their connections even (:mod:`.balance`): a crowded worker's request is
    answered with ``Connection: close``."""

    _retired = False
    _slots = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._slots = worker_slots()
        if self._slots is not None:
            self._slots.opened()
        self.transport = _JoinedTransport(transport, self.loop)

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
        """The answer is written: what is still held (a head without body) leaves now."""
        self.transport.flush()
        super().on_response_complete()

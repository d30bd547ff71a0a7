"""Failures on the wire: every error answers ``{"error": class, "reason": tag, "message": text}``.

The class is a :mod:`cocoa_db.errors` class (or one of the three below, which derive from them);
an unexpected exception answers 500 with its class name and message, never a traceback.
"""

from __future__ import annotations

from cocoa_db.errors import CocoaError, CorruptDatabase, DatabaseError, InvalidInput, PlanningFailed, StaleDatabase


class NotFound(InvalidInput):
    """An id (plan, scene copy, execution) the service does not know, or no longer keeps."""


class Unauthorized(CocoaError):
    """A request without the service's bearer token."""


class BodyTooLarge(InvalidInput):
    """A request body over the service's limit."""


def status_of(exc: Exception) -> int:
    """The HTTP status of an exception (docs/service.md, "Errors")."""
    if isinstance(exc, NotFound):
        return 404
    if isinstance(exc, BodyTooLarge):
        return 413
    if isinstance(exc, Unauthorized):
        return 401
    if isinstance(exc, PlanningFailed):
        return 504 if exc.reason == "timeout" else 409
    if isinstance(exc, DatabaseError):
        return 503
    if isinstance(exc, (InvalidInput, CocoaError)):
        return 422
    return 500


def reason_of(exc: Exception) -> str:
    """The machine-readable tag of an exception."""
    if isinstance(exc, PlanningFailed):
        return exc.reason
    tags = ((NotFound, "not_found"), (BodyTooLarge, "body_too_large"), (Unauthorized, "unauthorized"),
            (CorruptDatabase, "corrupt"), (StaleDatabase, "stale"), (DatabaseError, "missing"), (InvalidInput, "invalid_input"), (CocoaError, "error"))
    for cls, tag in tags:
        if isinstance(exc, cls):
            return tag
    return "internal"


def error_body(exc: Exception) -> dict:
    """The JSON body of a failure."""
    return {"error": type(exc).__name__, "reason": reason_of(exc), "message": str(exc)}

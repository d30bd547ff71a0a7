"""The one exception hierarchy of cocoa-db.

Every error a user can cause or meet derives from :class:`CocoaError`, so callers can catch
the toolkit's failures without catching programming errors. Messages name the argument,
the bad value and what is allowed.
"""

from __future__ import annotations


class CocoaError(Exception):
    """Base class of every cocoa-db error."""


class InvalidInput(CocoaError, ValueError):
    """An argument has the wrong shape, type, value or range."""


class RobotModelError(CocoaError):
    """A URDF/SRDF is missing, malformed or lacks what a feature needs."""


class MissingDependency(CocoaError, ImportError):
    """An optional dependency is needed for this feature and is not installed."""


class DatabaseError(CocoaError):
    """Base class of store (HDF5 database) errors."""


class CorruptDatabase(DatabaseError):
    """A store is truncated, unreadable, or fails its integrity checks."""


class StaleDatabase(DatabaseError):
    """A store was built for another robot, format version or configuration."""


class PlanningFailed(CocoaError):
    """A query found no answer: no grasp, no IK solution, no base pose, no path.

    ``reason`` is a short machine-readable tag (e.g. ``"no_ik"``, ``"timeout"``).
    """

    def __init__(self, message: str, reason: str = "unspecified"):
        super().__init__(message)
        self.reason = reason


class FieldbusFault(CocoaError):
    """A simulated (or real) bus or drive fault stopped the motion."""


__all__ = [
    "CocoaError",
    "InvalidInput",
    "RobotModelError",
    "MissingDependency",
    "DatabaseError",
    "CorruptDatabase",
    "StaleDatabase",
    "PlanningFailed",
    "FieldbusFault",
]

"""Explicit input validation that raises :class:`~cocoa_db.errors.InvalidInput`.

Each ``check_*`` returns the validated value (as a float64 array where that applies) so a
public function can start with ``Ts = check_transforms("Ts_base_tool", Ts_base_tool)``.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Sequence

import numpy as np

from cocoa_db.errors import InvalidInput


def _shape_str(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("..." if s is Ellipsis else ("N" if s is None else str(s)) for s in shape) + ")"


def check_array(name: str, value, shape: Sequence | None = None, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float64 array of the given shape.

    ``shape`` entries: an int (that size), ``None`` (any size), and an optional leading
    ``...`` (any number of leading batch dimensions); ``None`` means any shape and ``()`` a scalar.
    """
    if np.iscomplexobj(value):   # numpy would drop the imaginary part with only a warning
        raise InvalidInput(f"{name} must be real numbers, got complex values")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None
    if shape is None:
        shape, ok = (), True
    elif len(shape) and shape[0] is Ellipsis:
        tail = shape[1:]
        ok = arr.ndim >= len(tail) and all(
            want is None or got == want for got, want in zip(arr.shape[arr.ndim - len(tail):], tail)
        )
    else:
        ok = arr.ndim == len(shape) and all(want is None or got == want for got, want in zip(arr.shape, shape))
    if not ok:
        raise InvalidInput(f"{name} must have shape {_shape_str(shape)}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite, got NaN or inf at {np.argwhere(~np.isfinite(arr))[:3].tolist()}")
    return arr


def check_transforms(name: str, value, *, tol: float = 1e-6) -> np.ndarray:
    """Validate homogeneous transforms of shape ``(..., 4, 4)``: orthonormal rotation,
    determinant +1, last row ``[0, 0, 0, 1]``."""
    T = check_array(name, value, (Ellipsis, 4, 4))
    R = T[..., :3, :3]
    ortho_err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    bottom_err = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    det = np.einsum("...i,...i->...", R[..., 0, :], np.cross(R[..., 1, :], R[..., 2, :]))   # 6x np.linalg.det's speed
    bad = (ortho_err > tol) | (det < 0) | (bottom_err > tol)
    if np.any(bad):
        idx = tuple(np.argwhere(np.atleast_1d(bad))[0])
        raise InvalidInput(
            f"{name} must hold rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1); "
            f"entry {[int(i) for i in idx]} is not (|R^T R - I| = {np.atleast_1d(ortho_err)[idx]:.3g}, "
            f"det R = {np.atleast_1d(det)[idx]:.3g}, |last row - [0 0 0 1]| = {np.atleast_1d(bottom_err)[idx]:.3g})"
        )
    return T


def check_quaternions(name: str, value, *, tol: float = 1e-6) -> np.ndarray:
    """Validate unit quaternions ``(..., 4)`` in ``[qx, qy, qz, qw]`` order."""
    q = check_array(name, value, (Ellipsis, 4))
    norm = np.linalg.norm(q, axis=-1)
    if np.any(np.abs(norm - 1.0) > tol):
        raise InvalidInput(f"{name} must hold unit quaternions [qx qy qz qw]; norms range {norm.min():.6g}..{norm.max():.6g}")
    return q


def check_int(name: str, value, *, low: int | None = None, high: int | None = None) -> int:
    """Validate a whole number (Python or numpy int, never a bool) in ``[low, high]`` and
    return it as an ``int``; either bound may be ``None`` (open)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InvalidInput(f"{name} must be an integer{_int_range(low, high)}, got {value!r}")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        raise InvalidInput(f"{name} must be an integer{_int_range(low, high)}, got {v}")
    return v


def _int_range(low: int | None, high: int | None) -> str:
    if low is not None and high is not None:
        return f" in [{low}, {high}]"
    if low is not None:
        return f" >= {low}"
    if high is not None:
        return f" <= {high}"
    return ""


def check_number(name: str, value, *, positive: bool = False, nonnegative: bool = False, unit: str = "") -> float:
    """Validate a finite real number (Python or numpy, never a bool), ``> 0`` if ``positive``,
    ``>= 0`` if ``nonnegative``, and return it as a float; ``unit`` (e.g. ``"kg"``) is named in the message."""
    bound = (" > 0" if positive else " >= 0" if nonnegative else "") + (f" {unit}" if unit else "")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInput(f"{name} must be a finite number{bound}, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0) or (nonnegative and v < 0):
        raise InvalidInput(f"{name} must be a finite number{bound}, got {value!r}")
    return v


def check_fields(config, names: Iterable[str], check: Callable, **options) -> None:
    """Run ``check("Type.name", config.name, **options)`` for each field ``name`` of a config
    dataclass: the one loop of a ``__post_init__`` that validates many fields of one kind, e.g.
    ``check_fields(self, ("mass", "speed"), check_number, positive=True)``."""
    for name in names:
        check(f"{type(config).__name__}.{name}", getattr(config, name), **options)


def check_positive(name: str, value, *, strict: bool = True) -> float:
    """Validate a finite positive scalar and return it as a float."""
    arr = check_array(name, value, ())
    v = float(arr)
    if (strict and v <= 0) or (not strict and v < 0):
        raise InvalidInput(f"{name} must be {'> 0' if strict else '>= 0'}, got {v:g}")
    return v


def check_choice(name: str, value, allowed: Iterable[str]):
    """Validate that ``value`` is one of ``allowed``."""
    allowed = list(allowed)
    if value not in allowed:
        raise InvalidInput(f"{name} must be one of {allowed}, got {value!r}")
    return value

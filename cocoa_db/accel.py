"""Optional numba compilation: the one home for the project's compiled kernels (the fieldbus
simulation's per-cycle plant, position loop and servo; the IK's single-call and counting loops).

Every kernel has a numpy implementation next to it, which is the reference; when numba is
importable (and the environment variable ``COCOA_DB_NUMBA`` is not ``0``) the same
arithmetic runs as a compiled loop over axes instead, which removes numpy's per-call
overhead that dominates arrays of 19 or 25 elements. Results agree to rounding (the tests
check both paths against each other).
"""

from __future__ import annotations

import os


def _load():
    if os.environ.get("COCOA_DB_NUMBA", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


_numba = _load()

#: True when the kernels are compiled with numba.
ENABLED = _numba is not None


def njit(fn):
    """``numba.njit(cache=True)(fn)``, or ``None`` without numba (callers use numpy)."""
    if _numba is None:
        return None
    return _numba.njit(cache=True)(fn)


__all__ = ["ENABLED", "njit"]

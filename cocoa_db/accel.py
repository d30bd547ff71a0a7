"""numba compilation: the one home for the project's compiled kernels (the fieldbus
simulation's per-cycle plant, position loop and servo; the IK's single-call and counting loops).

Every kernel has a numpy implementation next to it, which is the reference. numba is a runtime
dependency; unless the environment variable ``COCOA_DB_NUMBA`` is ``0``, the same
arithmetic runs as a compiled loop over axes instead, which removes numpy's per-call
overhead that dominates arrays of 19 or 25 elements. Results agree to rounding (the tests
check both paths against each other).
"""

from __future__ import annotations

import importlib.util
import os
import threading

#: True when the kernels are compiled with numba (numba is installed and ``COCOA_DB_NUMBA`` is
#: not ``0``). numba itself is imported only when a kernel is first needed: ~0.4 s that a command
#: which runs no kernel should not pay.
ENABLED = os.environ.get("COCOA_DB_NUMBA", "1") != "0" and importlib.util.find_spec("numba") is not None

_KERNELS: list = []
#: Held while a module's functions are compiled and rebound (two threads' first calls at once).
_COMPILING = threading.Lock()


class Kernel:
    """A function compiled with ``numba.njit(cache=True)`` on its first call (or by
    :func:`warm_up`); calling it calls the compiled function."""

    def __init__(self, fn, example, options=None):
        self.fn, self.example, self._compiled, self.options = fn, example, None, dict(options or {})

    def __call__(self, *args):
        compiled = self._compiled or self._compile()
        return compiled(*args)

    def _compile(self):
        import numba

        self._compiled = numba.njit(cache=True, **self.options)(self.fn)
        return self._compiled

    def warm_up(self) -> None:
        """Compile now (or load numba's cache: ~0.1-0.4 s a kernel), on the example's argument
        types, so that the first real call does not stall a loop that runs against a clock."""
        compiled = self._compiled or self._compile()
        if self.example is not None and not compiled.signatures:
            compiled(*self.example())


def njit(fn, example=None) -> Kernel | None:
    """``fn`` as a :class:`Kernel`, or ``None`` without numba (callers then use numpy).
    ``example``: a function returning arguments of the types the callers pass (each array
    C-contiguous, as theirs are), for :func:`warm_up`."""
    if not ENABLED:
        return None
    kernel = Kernel(fn, example)
    _KERNELS.append(kernel)
    return kernel


def compile_functions(namespace: dict, names, inline=(), options=None) -> None:
    """Compile the functions ``namespace[name]`` (a module's ``globals()``) in the order given,
    helpers first, and bind each name to its numba dispatcher: compiled functions call each other
    through their module's globals, so the helpers must be dispatchers before their callers
    compile. Those named in ``inline`` are compiled into their callers (numba's
    ``inline="always"``: no call per use, at the price of a longer first compile). ``options``:
    further ``numba.njit`` options for every one of them (e.g. ``{"_nrt": False}``). Needs
    :data:`ENABLED`. Thread-safe and idempotent: a name already bound to a dispatcher (another
    thread compiled it first) is left as it is, since numba refuses to compile a dispatcher."""
    with _COMPILING:
        for name in names:
            if not hasattr(namespace[name], "py_func"):
                each = {**(options or {}), **({"inline": "always"} if name in inline else {})}
                namespace[name] = Kernel(namespace[name], None, each)._compile()


def warm_up() -> None:
    """Compile every kernel defined so far that has an example: call it before a real-time loop
    (the EtherCAT emulator, the controller) starts, where a first-call stall would miss cycles."""
    for kernel in _KERNELS:
        kernel.warm_up()


__all__ = ["ENABLED", "Kernel", "compile_functions", "njit", "warm_up"]

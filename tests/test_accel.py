"""cocoa_db.accel: compiling a module's functions is safe when two threads' first calls race."""

import importlib.util
import sys
import threading

import pytest

from cocoa_db import accel

pytestmark = pytest.mark.skipif(not accel.ENABLED, reason="numba is off (COCOA_DB_NUMBA=0)")

_MODULE = '''
def _helper(x):
    return 2.0 * x

def _caller(x):
    return _helper(x) + 1.0

NAMES = ("_helper", "_caller")
'''


def _fresh_module(tmp_path, name):
    path = tmp_path / f"{name}.py"
    path.write_text(_MODULE)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_compile_functions_from_two_threads_at_once(tmp_path):
    module = _fresh_module(tmp_path, "accel_race_module")
    start, errors = threading.Barrier(2), []

    def compile_first():
        start.wait()
        try:
            accel.compile_functions(vars(module), module.NAMES)
        except Exception as exc:   # the race used to raise numba's "already jitted" TypeError
            errors.append(exc)

    threads = [threading.Thread(target=compile_first) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    assert all(hasattr(getattr(module, name), "py_func") for name in module.NAMES)
    assert module._caller(3.0) == 7.0
    sys.modules.pop("accel_race_module", None)


def test_compile_functions_twice_keeps_the_dispatchers(tmp_path):
    module = _fresh_module(tmp_path, "accel_twice_module")
    accel.compile_functions(vars(module), module.NAMES)
    first = module._caller
    accel.compile_functions(vars(module), module.NAMES)
    assert module._caller is first and module._caller(1.0) == 3.0

"""The options that several ``cocoa-db`` commands share, declared once.

- :func:`robot_options` (``--urdf/--srdf/--package-dir/--no-collision-meshes/--torso-joint/--no-torso``)
  and :func:`load_robot_options`, which turns them into a :class:`~cocoa_db.robot.RobotModel`;
- :func:`executor_options` (``--executor/--workers/--scheduler/--resume/--quiet``, what the
  build commands share) and :func:`executor_args`, which turns them into the keyword arguments
  of a generator's ``build``;
- :func:`query_options`, what every ``cocoa-db query ...`` command takes;
- :func:`json_option`, :func:`workers_option` and :func:`number_list` (comma-separated numbers).

Decorators add their options in the order they are listed in ``--help``. Heavy modules are
imported inside the functions, so ``cocoa-db --help`` stays fast.
"""

from __future__ import annotations

import click

from cocoa_db.errors import InvalidInput

__all__ = ["robot_options", "load_robot_options", "robot_option_values", "executor_options", "executor_args", "query_options",
           "query_library",
           "json_option", "workers_option", "number_list", "EXECUTORS"]

#: the ``--executor`` choices (the job engine's executors, :mod:`cocoa_db.jobs`)
EXECUTORS = ("processes", "serial", "dask")


def _apply(f, options):
    """Apply click options so that they appear in ``--help`` in the order of ``options``."""
    for option in reversed(options):
        f = option(f)
    return f


#: the robot options beyond --urdf/--srdf, kept in the click context (``ctx.meta``) so that
#: every command's ``load_robot_options(urdf, srdf)`` sees them without new parameters
_ROBOT_META = "cocoa_db.robot_options"
_ROBOT_EXTRA = ("package_dirs", "no_collision_meshes", "torso_joint", "no_torso")


def robot_options(f):
    """``--urdf PATH``, ``--srdf PATH`` (both default to the built-in CoCoA), ``--package-dir DIR``
    (repeatable), ``--no-collision-meshes``, ``--torso-joint J`` and ``--no-torso``."""
    import functools

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        extra = {k: kwargs.pop(k) for k in _ROBOT_EXTRA}
        ctx = click.get_current_context(silent=True)
        # a command invoked by another (build all) keeps the outer command's robot options
        if ctx is not None and (any(extra.values()) or _ROBOT_META not in ctx.meta):
            ctx.meta[_ROBOT_META] = extra
        return f(*args, **kwargs)

    return _apply(wrapper, [
        click.option("--urdf", type=click.Path(dir_okay=False), default=None, help="URDF (default: built-in CoCoA)."),
        click.option("--srdf", type=click.Path(dir_okay=False), default=None, help="SRDF (default: beside the URDF)."),
        click.option("--package-dir", "package_dirs", multiple=True, type=click.Path(file_okay=False),
                     help="Folder holding the packages of package:// mesh paths (repeatable; searched before "
                          "ROS_PACKAGE_PATH, AMENT_PREFIX_PATH and the folders above the URDF)."),
        click.option("--no-collision-meshes", is_flag=True,
                     help="Drop the URDF's collision meshes and use its primitives only."),
        click.option("--torso-joint", default=None, help="Prismatic joint lifting the arms (default: from the SRDF)."),
        click.option("--no-torso", is_flag=True, help="The robot has no torso joint."),
    ])


def robot_option_values() -> dict:
    """The current command's robot options beyond --urdf/--srdf as :func:`load_robot` keywords."""
    ctx = click.get_current_context(silent=True)
    extra = (ctx.meta.get(_ROBOT_META) if ctx is not None else None) or {}
    if extra.get("torso_joint") and extra.get("no_torso"):
        raise InvalidInput(f"give --torso-joint {extra['torso_joint']} or --no-torso, not both")
    torso = "" if extra.get("no_torso") else extra.get("torso_joint")
    return {"package_dirs": tuple(extra.get("package_dirs") or ()),
            "collision_meshes": not extra.get("no_collision_meshes"), "torso_joint": torso}


def load_robot_options(urdf, srdf):
    """The :class:`~cocoa_db.robot.RobotModel` that the robot options name (None: the built-in CoCoA)."""
    from cocoa_db.robot import load_robot

    return load_robot(urdf, srdf, **robot_option_values())


# ----------------------------------------------------------------------------------------
# numbers: every numeric option's type, so a bad value is click's exit 2 before any work
# ----------------------------------------------------------------------------------------
class FiniteFloat(click.FloatRange):
    """A float in ``[min, max]`` (``min_open``/``max_open``: exclusive) that is finite: NaN and
    inf are refused, which :class:`click.FloatRange` lets through when a bound is open-ended."""

    name = "finite number"

    def convert(self, value, param, ctx):
        import math

        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return rv


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
           high_open: bool = False) -> FiniteFloat:
    """A finite float option type in ``[low, high]`` (either end open with ``*_open``)."""
    return FiniteFloat(low, high, min_open=low_open, max_open=high_open)


def positive(high: float) -> FiniteFloat:
    """A finite float in ``(0, high]``."""
    return FiniteFloat(0.0, high, min_open=True)


def count(low: int = 1, high: int = 10**7) -> click.IntRange:
    """A whole number option type in ``[low, high]``."""
    return click.IntRange(low, high)


#: a random seed (numpy's generators take any, the stores record it as a 32-bit attribute)
SEED = click.IntRange(0, 2**32 - 1)
#: a coordinate of a base pose or a height: x, y (m) or yaw (rad); a scene is at most 10 km across
COORDINATE = FiniteFloat(-1e4, 1e4)
#: the most --workers asked for before it is refused; above the CPU count it is capped (a note)
MAX_WORKERS = 4096


def _cap_workers(ctx, param, value):
    """More workers than CPUs only oversubscribe them (and one process per chunk costs memory):
    cap ``--workers`` at the CPU count, with a one-line note on stderr."""
    from cocoa_db.jobs import default_workers

    cpus = default_workers()
    if value is not None and value > cpus:
        click.echo(f"note: --workers {value} is more than the {cpus} CPUs here; using {cpus}", err=True)
        return cpus
    return value


def workers_option(help: str = "Worker processes (default: all CPUs).", default: int | None = None):
    """``--workers N`` in ``[1, MAX_WORKERS]``, capped at the CPU count with a note (``default``
    None: all CPUs); ``help`` says what the workers do."""
    return click.option("--workers", type=click.IntRange(1, MAX_WORKERS), default=default, callback=_cap_workers,
                        show_default=default is not None, help=help + " At most the CPU count.")


#: a TCP port; 0 lets the system pick a free one
PORT = click.IntRange(0, 65535)


def executor_options(f):
    """The options of a parallel build: where its chunks run and whether it continues a partial store."""
    return _apply(f, [
        click.option("--executor", type=click.Choice(EXECUTORS), default="processes", show_default=True,
                     help="Where the work chunks run: a local process pool, in this process, or on Dask."),
        workers_option(),
        click.option("--scheduler", default=None, help="Dask scheduler tcp://HOST:PORT (implies --executor dask)."),
        click.option("--resume", is_flag=True, help="Continue an interrupted build (PATH.partial)."),
        click.option("--quiet", is_flag=True, help="No progress lines on stderr."),
    ])


def executor_args(executor: str, workers, scheduler, resume: bool, quiet: bool) -> dict:
    """The :func:`executor_options` values as keyword arguments of a generator's ``build``:
    ``{executor, workers, scheduler, resume, progress}``. ``--scheduler`` selects Dask."""
    if scheduler and workers:
        raise InvalidInput(f"give --workers N or --scheduler ADDR, not both "
                           f"(got --workers {workers} --scheduler {scheduler})")
    if scheduler:
        if executor not in ("dask", "processes"):
            raise InvalidInput(f"--scheduler needs --executor dask, got --executor {executor}")
        executor = "dask"
    return {"executor": executor, "workers": workers, "scheduler": scheduler or None, "resume": resume,
            "progress": not quiet}


def query_options(f):
    """What every ``cocoa-db query ...`` command takes: the robot (:func:`robot_options`) and
    ``--server URL``, a running ``cocoa-db serve`` to ask instead of loading the stores (its
    bearer token from ``$COCOA_DB_TOKEN``), and ``--library FILE``, user objects the scene may
    hold (kept like the robot options, read with :func:`query_library`)."""
    import functools

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        ctx = click.get_current_context(silent=True)
        library = kwargs.pop("library", None)
        if ctx is not None:
            ctx.meta[_LIBRARY_META] = library
        return f(*args, **kwargs)

    return _apply(robot_options(wrapper), [
        click.option("--server", default=None, metavar="URL",
                     help="Ask a running `cocoa-db serve` at URL instead of loading the stores "
                          "(token: $COCOA_DB_TOKEN; the robot, scene and databases are the service's)."),
        click.option("--library", type=click.Path(dir_okay=False), default=None,
                     help="User object library (the YAML of `build grasp --library`, or a mesh file) whose "
                          "objects the scene may hold."),
    ])


_LIBRARY_META = "cocoa_db.library"


def query_library():
    """The current query command's ``--library`` (None: none given)."""
    ctx = click.get_current_context(silent=True)
    return None if ctx is None else ctx.meta.get(_LIBRARY_META)


def json_option(help: str = "Print JSON."):
    """``--json`` (the parameter ``as_json``)."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def number_list(name: str, text: str, scale: float = 1.0) -> tuple:
    """The finite numbers in ``text`` ("0,90,180"), each times ``scale``; ``name`` is the option, for the message."""
    import math

    try:
        out = tuple(float(x) * scale for x in text.split(",") if x.strip())
    except ValueError:
        raise InvalidInput(f"{name} must be numbers separated by commas, got {text!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise InvalidInput(f"{name} must be finite numbers separated by commas, got {text!r}")
    return out


# ----------------------------------------------------------------------------------------
# output paths, checked before any work starts
# ----------------------------------------------------------------------------------------
def _opt(param) -> str:
    return "/".join(param.opts) if param is not None and getattr(param, "opts", None) else "output"


def _writable_dir(opt: str, value: str, d, what: str) -> None:
    """``d`` (the folder, or the nearest existing one above it) is a folder we can create files in."""
    import os
    import tempfile
    from pathlib import Path

    d = Path(d)
    probe = d
    while not probe.exists():
        if probe.is_symlink() or probe.parent == probe:
            raise InvalidInput(f"{opt} {value!r}: {what} {d} cannot be created (no existing folder above it)")
        probe = probe.parent
    if not probe.is_dir():
        raise InvalidInput(f"{opt} {value!r}: {probe} is not a directory, so {what} {d} cannot be there")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".cocoa-db-write-test-", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise InvalidInput(f"{opt} {value!r}: cannot write in {probe} ({exc.strerror or exc})") from None


def _free_space(opt: str, value: str, d) -> None:
    import shutil
    from pathlib import Path

    from cocoa_db.stores.hdf5 import MIN_FREE_BYTES

    probe = Path(d)
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < MIN_FREE_BYTES:
        raise InvalidInput(f"{opt} {value!r}: only {free / 2**20:,.1f} MiB free in {probe}; at least "
                           f"{MIN_FREE_BYTES / 2**20:,.0f} MiB are needed (COCOA_DB_MIN_FREE_BYTES)")


class OutputDir(click.ParamType):
    """A folder to write in (``--out DIR``): an existing folder or one that can be created, writable,
    with the free space every build keeps in hand. Bad values raise :class:`InvalidInput` naming
    the option (``error: InvalidInput: ...``, exit 2) before the command does any work."""

    name = "directory"

    def convert(self, value, param, ctx):
        from pathlib import Path

        opt, p = _opt(param), Path(value)
        if not str(value):
            raise InvalidInput(f"{opt}: an empty path is not a directory")
        if p.exists() and not p.is_dir():
            kind = "a device" if not p.is_file() else "a file"
            raise InvalidInput(f"{opt} {value!r}: {p} is {kind}, not a directory")
        _writable_dir(opt, value, p, "directory")
        _free_space(opt, value, p)
        return str(value)


class OutputFile(click.ParamType):
    """A file to write (``-o FILE``): a regular file or a new one, in a folder that can be written;
    not a directory and not a device (``/dev/full``). ``extensions`` (lower case, with the dot)
    restricts its suffix."""

    name = "file"

    def __init__(self, extensions: tuple | None = None):
        self.extensions = tuple(extensions) if extensions else None

    def allowed(self) -> tuple | None:
        return self.extensions

    def convert(self, value, param, ctx):
        from pathlib import Path

        opt, p = _opt(param), Path(value)
        if not str(value):
            raise InvalidInput(f"{opt}: an empty path is not a file")
        if p.exists() and p.is_dir():
            raise InvalidInput(f"{opt} {value!r}: {p} is a directory, not a file")
        if p.exists() and not p.is_file():
            raise InvalidInput(f"{opt} {value!r}: {p} is a device or special file, not a regular file")
        allowed = self.allowed()
        if allowed is not None and p.suffix.lower() not in allowed:
            raise InvalidInput(f"{opt} {value!r}: the extension {p.suffix or '(none)'!r} is not supported; "
                               f"allowed: {', '.join(allowed)}")
        _writable_dir(opt, value, p.parent if str(p.parent) else Path("."), "the folder")
        _free_space(opt, value, p.parent if str(p.parent) else Path("."))
        return str(value)


class FigureFile(OutputFile):
    """An image to write (``-o FIG``): :class:`OutputFile` with an extension matplotlib can save."""

    name = "figure"

    def allowed(self) -> tuple:
        if self.extensions is None:
            from matplotlib.backend_bases import FigureCanvasBase

            self.extensions = tuple(sorted(f".{e}" for e in FigureCanvasBase.get_supported_filetypes()))
        return self.extensions


__all__ += ["OutputDir", "OutputFile", "FigureFile", "FiniteFloat", "number", "positive", "count", "SEED", "COORDINATE",
            "MAX_WORKERS"]

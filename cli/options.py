"""The options that several ``cocoa-db`` commands share, declared once.

- :func:`robot_options` (``--urdf/--srdf``) and :func:`load_robot_options`, which turns them
  into a :class:`~cocoa_db.robot.RobotModel`;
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

__all__ = ["robot_options", "load_robot_options", "executor_options", "executor_args", "query_options",
           "json_option", "workers_option", "number_list", "EXECUTORS"]

#: the ``--executor`` choices (the job engine's executors, :mod:`cocoa_db.jobs`)
EXECUTORS = ("processes", "serial", "dask")


def _apply(f, options):
    """Apply click options so that they appear in ``--help`` in the order of ``options``."""
    for option in reversed(options):
        f = option(f)
    return f


def robot_options(f):
    """``--urdf PATH`` and ``--srdf PATH`` (both default to the built-in CoCoA)."""
    return _apply(f, [
        click.option("--urdf", type=click.Path(dir_okay=False), default=None, help="URDF (default: built-in CoCoA)."),
        click.option("--srdf", type=click.Path(dir_okay=False), default=None, help="SRDF (default: beside the URDF)."),
    ])


def load_robot_options(urdf, srdf):
    """The :class:`~cocoa_db.robot.RobotModel` that ``--urdf/--srdf`` name (None: the built-in CoCoA)."""
    from cocoa_db.robot import load_robot

    return load_robot(urdf, srdf)


def workers_option(help: str = "Worker processes (default: all CPUs)."):
    """``--workers N`` (default: all CPUs); ``help`` says what the workers do."""
    return click.option("--workers", type=int, default=None, help=help)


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
    bearer token from ``$COCOA_DB_TOKEN``)."""
    return _apply(robot_options(f), [
        click.option("--server", default=None, metavar="URL",
                     help="Ask a running `cocoa-db serve` at URL instead of loading the stores "
                          "(token: $COCOA_DB_TOKEN; the robot, scene and databases are the service's)."),
    ])


def json_option(help: str = "Print JSON."):
    """``--json`` (the parameter ``as_json``)."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def number_list(name: str, text: str, scale: float = 1.0) -> tuple:
    """The numbers in ``text`` ("0,90,180"), each times ``scale``; ``name`` is the option, for the message."""
    try:
        return tuple(float(x) * scale for x in text.split(",") if x.strip())
    except ValueError:
        raise InvalidInput(f"{name} must be numbers separated by commas, got {text!r}") from None

"""The ``cocoa-db`` command.

Subcommands live in their own modules and load lazily (the tables below), so ``cocoa-db --help``
stays fast. A command whose module fails to import is still listed, and invoking it reports
the module and the import error (exit 2): a broken install is never a silently missing command.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading
from pathlib import Path


def _stop_at_start_up(signum, frame):
    """SIGINT/SIGTERM before (or after) a command's own handling (jobs.stop_signals): while the
    interpreter imports the CLI, or while click parses. One line and exit 130 / 143, as a stopped
    command ends, instead of a KeyboardInterrupt traceback or click's "Aborted!" (exit 1). It
    exits at once: nothing is being written yet, and an exception raised here could land inside
    an import (a class body's __set_name__ turns it into a RuntimeError traceback)."""
    name = "SIGINT" if signum == signal.SIGINT else "SIGTERM"
    try:
        sys.stdout.flush()
        os.write(2, f"interrupted ({name})\n".encode())
    finally:
        os._exit(130 if signum == signal.SIGINT else 143)


# Only as the program (`cocoa-db`, `python -m cocoa_db.cli.main`), not when a test or a library imports this
if (__name__ == "__main__" or Path(sys.argv[0]).name == "cocoa-db") and threading.current_thread() is threading.main_thread():
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _stop_at_start_up)

# Batches here are many small matrix products: BLAS threads only oversubscribe the cores that
# the job engine's worker processes already use. A user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import click  # noqa: E402

from cocoa_db.errors import CocoaError  # noqa: E402

# command name -> "module:attribute" (modules under cocoa_db.cli)
BUILD_COMMANDS = {
    "ik": "cocoa_db.cli.ik_cmds:build_ik",
    "reachability": "cocoa_db.cli.reach_cmds:build_reachability",
    "inverse-reachability": "cocoa_db.cli.reach_cmds:build_inverse_reachability",
    "grasp": "cocoa_db.cli.grasp_cmds:build_grasp",
    "roadmap": "cocoa_db.cli.roadmap_cmds:build_roadmap",
    "all": "cocoa_db.cli.reach_cmds:build_all",
}
PLOT_COMMANDS = {
    "reachability": "cocoa_db.cli.reach_cmds:plot_reachability",
    "grasps": "cocoa_db.cli.grasp_cmds:plot_grasps",
}
ROOT_COMMANDS = {
    "info": "cocoa_db.cli.store_cmds:info",
    "verify": "cocoa_db.cli.store_cmds:verify",
    "ik-test": "cocoa_db.cli.ik_cmds:ik_test",
    "query": "cocoa_db.cli.query_cmds:query",
    # aliases of `query base-placement` and `query navigate` (the names before the query group)
    "base-placement": "cocoa_db.cli.query_cmds:base_placement_alias",
    "navigate": "cocoa_db.cli.query_cmds:navigate_alias",
    "control-test": "cocoa_db.cli.control_cmds:control_test",
    "fieldbus": "cocoa_db.cli.fieldbus_cmds:fieldbus",
    "pvfc": "cocoa_db.cli.base_cmds:pvfc",
    "hic": "cocoa_db.cli.base_cmds:hic",
    "scenario": "cocoa_db.cli.scenario_cmds:scenario",
    "robot": "cocoa_db.cli.robot_cmds:robot",
    "serve": "cocoa_db.cli.serve_cmds:serve",
    "view": "cocoa_db.cli.view_cmds:view",
}


def unavailable_command(name: str, target: str, exc: Exception) -> click.Command:
    """A stand-in for command ``name`` whose ``target`` ("module:attribute") failed to load with
    ``exc``: listed in ``--help`` with the reason, and invoking it (with any arguments, ``--help``
    too) prints ``error: <import error class>: ...`` and exits 2."""
    module = target.split(":")[0]
    reason = f"{type(exc).__name__}: {exc}"

    def fail():
        click.echo(f"error: {type(exc).__name__}: the command {name!r} is unavailable: importing {target} "
                   f"failed: {exc} (run `python -c 'import {module}'` for the traceback)", err=True)
        sys.exit(2)

    return click.Command(name, callback=fail, add_help_option=False, short_help=f"UNAVAILABLE ({reason})",
                         context_settings={"ignore_unknown_options": True, "allow_extra_args": True})


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def __init__(self, *args, lazy: dict | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx, name):
        if name not in self.lazy:
            return super().get_command(ctx, name)
        module, attr = self.lazy[name].split(":")
        # Any exception while importing a command module (a missing dependency, a bug) makes
        # that one command unavailable, not the whole CLI.
        try:
            return getattr(importlib.import_module(module), attr)
        except Exception as exc:
            return unavailable_command(name, self.lazy[name], exc)

    def invoke(self, ctx):
        # A cocoa-db error is the user's to read, not a traceback. SIGINT and SIGTERM stop any
        # command (jobs.stop_signals): one line, with how to resume a build, exit 130 / 143.
        from cocoa_db.jobs import Terminated, stop_signals

        leaf = None
        try:
            leaf = _leaf_command(self, ctx)
            with stop_signals():
                return super().invoke(ctx)
        except CocoaError as exc:
            click.echo(f"error: {type(exc).__name__}: {exc}", err=True)
            sys.exit(2)
        except OSError as exc:       # an output the checks could not foresee (a disk gone read-only)
            click.echo(f"error: {type(exc).__name__}: {exc}", err=True)
            sys.exit(2)
        except (KeyboardInterrupt, Terminated) as exc:
            _stopped(exc, resumable=any(p.name == "resume" for p in getattr(leaf, "params", ())))

    def make_context(self, *args, **kwargs):
        # Ctrl-C while click parses (before stop_signals): exit 130 like a stopped command, not
        # click's "Aborted!" with exit 1
        try:
            return super().make_context(*args, **kwargs)
        except KeyboardInterrupt as exc:
            _stopped(exc, resumable=False)


def _leaf_command(group: click.Group, ctx):
    """The command a group's invocation will run (None if it cannot be told before parsing)."""
    protected = ctx._protected_args if hasattr(ctx, "_protected_args") else ctx.protected_args   # click >= 8.2 / 8.1
    args = [*protected, *ctx.args]
    cmd = group
    try:
        while isinstance(cmd, click.Group) and args and not args[0].startswith("-"):
            _, sub, args = cmd.resolve_command(ctx, args)
            if sub is None:
                break
            cmd = sub
    except Exception:       # noqa: BLE001 - click reports a bad command itself, later
        return None
    return cmd


def _stopped(exc: BaseException, resumable: bool):
    """The one line of a command stopped by a signal, then its exit (130 for SIGINT, 143 for SIGTERM).
    A build that takes --resume says how to continue it."""
    name = str(exc) if str(exc).startswith("SIG") else "SIGINT"
    part = getattr(exc, "partial_path", None)
    how = (f": finished chunks are saved in {part}; run the same command with --resume to continue"
           if part is not None and resumable else "")
    lead = "\n" if sys.stderr.isatty() else ""
    click.echo(f"{lead}interrupted ({name}){how}", err=True)
    sys.exit(getattr(exc, "exit_code", 130))


@click.group(cls=LazyGroup, lazy=ROOT_COMMANDS)
@click.version_option(package_name="cocoa-db")
def cli():
    """cocoa-db: databases, queries and a simulated controller for CoCoA and any URDF arm."""


@cli.group(cls=LazyGroup, lazy=BUILD_COMMANDS)
def build():
    """Build a database (HDF5 store) with parallel batch jobs."""


@cli.group(cls=LazyGroup, lazy=PLOT_COMMANDS)
def plot():
    """Draw a database as a PNG."""


@cli.command()
@click.option("-o", "--out", "out_dir", default="demo-out", show_default=True, type=click.Path(file_okay=False))
def demo(out_dir):
    """The main job on built-in defaults (what `make demo` runs)."""
    from cocoa_db.cli.scenario_cmds import run_demo

    run_demo(out_dir)


if __name__ == "__main__":  # pragma: no cover
    cli()

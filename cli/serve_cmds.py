"""``cocoa-db serve``: the runtime query service over HTTP (docs/service.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile

import click

from cocoa_db.cli.options import PORT, count, positive, robot_option_values, robot_options, workers_option


@click.command("serve")
@click.option("--db", "db", default=None, help="Folder of the databases (default: $COCOA_DB_DIR or ./db if it exists).")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@robot_options
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind (not loopback: needs --token).")
@click.option("--port", default=8000, show_default=True, type=PORT, help="TCP port (0: a free one).")
@workers_option("Worker processes sharing the socket.", default=1)
@click.option("--token", envvar="COCOA_DB_TOKEN", default=None, help="Bearer token every request needs ($COCOA_DB_TOKEN).")
@click.option("--cors", default=None, metavar="ORIGIN", help="Allow this origin (CORS; off by default).")
@click.option("--state-dir", type=click.Path(file_okay=False), default=None,
              help="Folder shared by the workers for scene copies, plans and executions (default: a new temporary one).")
@click.option("--timeout", "timeout_s", default=5.0, show_default=True, type=positive(3600.0), help="Default time budget of a request, s.")
@click.option("--max-body", "max_body_bytes", default=8 * 1024 * 1024, show_default=True, type=count(1024, 2**31 - 1),
              help="Largest request body, bytes.")
@click.option("--http", default="auto", show_default=True, type=click.Choice(["auto", "httptools", "h11"]),
              help="HTTP parser (auto: httptools when installed).")
@click.option("--loop", default="auto", show_default=True, type=click.Choice(["auto", "uvloop", "asyncio"]),
              help="Event loop (auto: uvloop when installed).")
@click.option("--run-on", default="loop", show_default=True, type=click.Choice(["loop", "thread"]),
              help="Run queries on the event loop (no thread hops; a late query answers 504 when it ends) "
                   "or on the planner thread (504 at the budget).")
@click.option("--viewer", is_flag=True, help="Also serve the 3D viewer (cocoa-db view): executions started through "
              "/v1/executions drive its robot live, the commanded pose as a ghost.")
@click.option("--viewer-host", default="127.0.0.1", show_default=True,
              help="Address of the viewer (not loopback: needs --viewer-allow-remote; viser has no token check).")
@click.option("--viewer-port", default=8080, show_default=True, type=PORT, help="TCP port of the viewer (0: a free one).")
@click.option("--viewer-allow-remote", is_flag=True, help="Allow a --viewer-host other than loopback (no access control).")
@click.option("--log-level", default="info", show_default=True, type=click.Choice(["critical", "error", "warning", "info", "debug"]))
def serve(db, scene, urdf, srdf, host, port, workers, token, cors, state_dir, timeout_s, max_body_bytes, http, loop,
          run_on, viewer, viewer_host, viewer_port, viewer_allow_remote, log_level):
    """Serve grasp, base-pose, navigation, arm-motion and IK queries over HTTP/JSON, and run plans
    on the simulated controller. The OpenAPI docs are at /docs."""
    from cocoa_db.query.service import ServiceConfig, serve as run

    db = db or os.environ.get("COCOA_DB_DIR") or ("db" if os.path.isdir("db") else None)
    if state_dir is None:
        state_dir = tempfile.mkdtemp(prefix="cocoa-db-serve-")
    else:
        os.makedirs(state_dir, exist_ok=True)
    config = ServiceConfig(db_dir=db, scene=scene, urdf=urdf, srdf=srdf, **robot_option_values(), host=host, port=port, workers=workers,
                           token=token or None, cors=cors, state_dir=state_dir, timeout_s=timeout_s,
                           max_body_bytes=max_body_bytes, http=http, loop=loop, run_on=run_on)
    child = None
    if viewer:
        from cocoa_db.cli.view_cmds import _check_host

        _check_host(viewer_host, viewer_allow_remote)   # before anything starts: the view command's rule
        child = _start_viewer(config, viewer_host, viewer_port, viewer_allow_remote, log_level)
    try:
        run(config, log_level=log_level)
    finally:
        if child is not None:
            _stop(child)


def _viewer_command(config, host: str, port: int, allow_remote: bool) -> list:
    """``cocoa-db view`` on the service's robot, databases and scene, following its executions."""
    cmd = [sys.executable, "-m", "cocoa_db.cli.main", "view", "--scene", config.scene, "--host", host,
           "--port", str(port), "--follow-executions", config.state_dir]
    if config.db_dir:
        cmd += ["--db", config.db_dir]
    for flag, value in (("--urdf", config.urdf), ("--srdf", config.srdf)):
        if value:
            cmd += [flag, value]
    for d in config.package_dirs:
        cmd += ["--package-dir", d]
    if not config.collision_meshes:
        cmd.append("--no-collision-meshes")
    if config.torso_joint == "":
        cmd.append("--no-torso")
    elif config.torso_joint:
        cmd += ["--torso-joint", config.torso_joint]
    if allow_remote:
        cmd.append("--allow-remote")
    return cmd


def _die_with_parent() -> None:   # pragma: no cover - runs in the child, between fork and exec
    """The viewer gets SIGTERM when the service's process ends, however it ends (Linux)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def _start_viewer(config, host: str, port: int, allow_remote: bool, log_level: str):
    """The viewer in a process of its own (its GIL and its viser threads off the workers' loops)."""
    cmd = _viewer_command(config, host, port, allow_remote)
    quiet = subprocess.DEVNULL if log_level in ("critical", "error", "warning") else None
    preexec = _die_with_parent if sys.platform.startswith("linux") else None
    proc = subprocess.Popen(cmd, stdout=quiet, preexec_fn=preexec)
    click.echo(f"viewer: http://{host}:{port} (pid {proc.pid}), following the executions", err=True)
    return proc


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

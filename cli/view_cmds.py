"""``cocoa-db view``: the 3D viewer (:mod:`cocoa_db.query.viewer`) on a scene and a folder of
databases, served to a browser, or rendered once to a PNG (``--screenshot``) through a headless
Chromium that the command starts and ends."""

from __future__ import annotations

import ipaddress
import signal
import time

import click

from cocoa_db.cli.options import COORDINATE, PORT, load_robot_options, number, robot_options
from cocoa_db.errors import InvalidInput

__all__ = ["view"]


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InvalidInput(f"--size must be WIDTHxHEIGHT in pixels (e.g. 960x720), got {text!r}") from None
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise InvalidInput(f"--size must be 64-4096 pixels each way, got {text!r}")
    return w, h


def _check_host(host: str, allow_remote: bool) -> None:
    """Loopback unless told otherwise: viser serves the page and its websocket to anyone who
    can reach the port, without a token."""
    try:
        loop = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise InvalidInput(f"--host must be an IP address or 'localhost', got {host!r}") from None
    if not loop and not allow_remote:
        raise InvalidInput(f"--host {host} is reachable from the network and the viewer has no access control; "
                           f"give --allow-remote to serve it there anyway, or use 127.0.0.1")


def _goal(text: str | None):
    """``--navigate``: 'placement', a named pose of the scene, or 'x,y,yaw' (m, m, rad)."""
    if text is None or "," not in text:
        return text
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise InvalidInput(f"--navigate must be 'placement', a named pose or 'x,y,yaw' (m, m, rad), got {text!r}")
    return v


def _prepare(viewer, obj, arm, grasps: bool, placement: bool, navigate, at_time) -> None:
    """Run the queries asked for on the command line, in the order a user would press them; a
    failed query is an error here (the GUI shows it in the panel instead)."""
    steps = []
    if placement:
        steps.append(lambda: viewer.base_placement(obj, arm))
    if grasps:
        steps.append(lambda: viewer.grasps(obj, arm))
    if navigate is not None:
        steps.append(lambda: viewer.navigate(navigate))
    for step in steps:
        if step() is None and viewer.last_error is not None:
            raise viewer.last_error
    if at_time is not None:
        viewer.set_time(at_time * viewer.motion.duration if viewer.motion is not None else 0.0)


@click.command("view")
@click.option("--db", "db_dir", default=None, type=click.Path(file_okay=False, exists=True),
              help="Folder of the databases (reachability, inverse reachability, grasps).")
@click.option("--scene", default="apartment", show_default=True, help="Built-in scene name or a scene YAML file.")
@robot_options
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to serve on.")
@click.option("--port", default=8080, show_default=True, type=PORT, help="TCP port (0: a free one).")
@click.option("--allow-remote", is_flag=True, help="Allow a --host other than loopback (no access control).")
@click.option("--arm", default=None, help="Arm whose reachability, grasps and placements are shown (default: the first).")
@click.option("--no-reachability", is_flag=True, help="Do not load the reachability map.")
@click.option("--color-by", type=click.Choice(["reachability", "density"]), default="reachability", show_default=True)
@click.option("--slice-height", type=COORDINATE, default=None, help="Height of the reachability cut, m (default: the arm's mount).")
@click.option("--slice-mode", type=click.Choice(["below", "slice"]), default="below", show_default=True,
              help="Draw every voxel below the cut, or one voxel layer at it.")
@click.option("--threshold", type=number(0.0, 1.0), default=0.0, show_default=True, help="Draw voxels with reachability >= this (0-1).")
@click.option("--object", "obj", default=None, help="Object selected in the panel (default: the scene's first).")
@click.option("--base-placement", is_flag=True, help="Run the base placement query for --object at start.")
@click.option("--grasps", is_flag=True, help="Run the grasp query for --object at start.")
@click.option("--navigate", default=None, help="Plan a navigation at start: 'placement', a named pose or 'x,y,yaw'.")
@click.option("--at", "at_time", type=number(0.0, 1.0), default=None, help="Show the motion at this fraction of it (0-1).")
@click.option("--hide", default="", help="Layers to switch off, comma-separated (robot,scene,names,reachability,...).")
@click.option("--screenshot", type=click.Path(dir_okay=False), default=None,
              help="Render one picture through a headless Chromium, write this PNG and exit.")
@click.option("--camera", default=None, help="Screenshot camera 'x,y,z:tx,ty,tz' (position : point looked at, m).")
@click.option("--fov-deg", type=number(1.0, 170.0), default=50.0, show_default=True, help="Screenshot vertical field of view, deg.")
@click.option("--size", default="960x720", show_default=True, help="Screenshot size WIDTHxHEIGHT.")
@click.option("--follow-executions", "follow_dir", default=None, type=click.Path(file_okay=False, exists=True),
              help="The state folder of a running `cocoa-db serve` (its --state-dir): every execution it starts "
                   "drives the robot live, the commanded pose drawn as a ghost (what `serve --viewer` runs).")
def view(db_dir, scene, urdf, srdf, host, port, allow_remote, arm, no_reachability, color_by, slice_height, slice_mode,
         threshold, obj, base_placement, grasps, navigate, at_time, hide, screenshot, camera, fov_deg, size, follow_dir):
    """Open the 3D viewer: robot, scene, reachability, base placements, grasps and plans."""
    from cocoa_db.query import Planner
    from cocoa_db.query.viewer import LAYERS, Camera, Viewer, ViewerConfig

    _check_host(host, allow_remote)
    hidden = [h.strip() for h in hide.split(",") if h.strip()]
    for h in hidden:
        if h not in LAYERS:
            raise InvalidInput(f"--hide must name layers among {list(LAYERS)}, got {h!r}")
    cam = Camera.parse(camera, fov_deg) if camera else None
    width, height = _size(size)
    t0 = time.perf_counter()
    planner = Planner(load_robot_options(urdf, srdf), db_dir, scene)
    cfg = ViewerConfig(host=host, port=0 if screenshot else port, arm=arm, reachability=not no_reachability,
                       color_by=color_by, slice_height=slice_height, slice_mode=slice_mode, threshold=threshold)
    with Viewer(planner, cfg) as viewer:
        if obj is not None:
            viewer.gui["object"].value = planner.scene.object(obj).name
        _prepare(viewer, obj, arm, grasps, base_placement, _goal(navigate), at_time)
        for h in hidden:
            viewer.set_layer(h, False)
        points = viewer.reach.drawn if viewer.reach is not None else 0
        click.echo(f"viewer up in {time.perf_counter() - t0:.2f} s ({viewer.startup_time:.2f} s for the viewer): "
                   f"{planner.scene.name}, {len(planner.scene.obstacles)} obstacles, {len(planner.scene.objects)} objects, "
                   f"{points} reachability points", err=True)
        if screenshot:
            viewer.screenshot(screenshot, cam, width, height)
            click.echo(f"wrote {screenshot} ({width}x{height})")
            return
        follower = None
        if follow_dir:
            from cocoa_db.query.viewer.live import follow_service

            follower = follow_service(viewer, follow_dir)
            click.echo(f"following the executions of the service at {follow_dir}", err=True)
        click.echo(f"open {viewer.url} (Ctrl-C to stop)")
        # SIGTERM (a service manager, `kill`, `serve --viewer` ending) stops it as Ctrl-C does
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            click.echo("stopped", err=True)
        finally:
            if follower is not None:
                follower.stop.set()
                follower.join(timeout=2.0)   # no drawing after the server stops


def _interrupt(signum, frame):
    raise KeyboardInterrupt

"""The 3D viewer: a viser server that shows a :class:`~cocoa_db.query.Planner`'s robot, scene,
databases and plans, and a GUI panel that asks the same Planner for more.

>>> from cocoa_db.query import Planner
>>> from cocoa_db.query.viewer import Viewer
>>> viewer = Viewer(Planner(None, "db/", "apartment"))       # serves http://127.0.0.1:8080
>>> viewer.base_placement("knife")                           # what the "base placement" button does
>>> viewer.screenshot("knife.png", Camera((7.5, -1.5, 3.5), (6.0, 0.9, 0.6)))

Layers (each switched on and off in the panel): the robot (its URDF at the planner's state);
the scene with the names of its parts; the reachability map of the chosen arm
(``reachability.<arm>.h5``) cut by a height slider and a threshold slider; base placements
(inverse-reachability candidates coloured by weight, the verified ones, the robot reaching
from the best); the grasps of the selected object (stored ones coloured by epsilon, the valid
ones, the chosen one); a navigation path or an arm motion with a timeline slider and
play/pause; during an execution, the commanded pose as a ghost (:meth:`Viewer.show_execution_state`,
which an execution's event stream drives, :meth:`Viewer.follow`).

Every button calls the Planner (the same code as the CLI and the service), and a failure
shows its :class:`~cocoa_db.errors.PlanningFailed` reason in the panel. viser has no hover
events: names are labels (a layer), and clicking an object selects it.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cocoa_db import stores
from cocoa_db.errors import CocoaError, InvalidInput, MissingDependency, PlanningFailed
from cocoa_db.query.viewer.browser import Camera, HeadlessBrowser, settled_render
from cocoa_db.query.viewer.layers import (
    COLORS, GraspLayer, PathLayer, PlacementLayer, ReachabilityLayer, RobotView, draw_scene,
)
from cocoa_db.query.viewer.timeline import Motion
from cocoa_db.spatial import BasePose
from cocoa_db.validate import check_array, check_choice, check_int, check_number

__all__ = ["Viewer", "ViewerConfig"]

LAYERS = ("robot", "scene", "names", "reachability", "placements", "grasps", "path")
SLICE_MODES = ("below", "slice")


@dataclass(frozen=True)
class ViewerConfig:
    """How the viewer serves and what it shows first."""

    #: address the server binds (default loopback; anything else is reachable from the network)
    host: str = "127.0.0.1"
    #: TCP port (0: a free one, see Viewer.port)
    port: int = 8080
    #: the arm whose reachability, grasps and placements are shown (None: the robot's first)
    arm: str | None = None
    #: load reachability.<arm>.h5 from the planner's db_dir when it is there
    reachability: bool = True
    #: colour of the reachability voxels: "reachability" (fraction of rotations) or "density"
    color_by: str = "reachability"
    #: world height of the reachability cut, m (None: the arm's mount, so the inside shows)
    slice_height: float | None = None
    #: "below" (every voxel under the cut) or "slice" (one voxel layer at the cut)
    slice_mode: str = "below"
    #: voxels drawn have a reachability value >= this (0-1)
    threshold: float = 0.0
    #: the simulated controller's cycle for "execute", s
    execute_cycle: float = 0.002

    def __post_init__(self):
        check_int("ViewerConfig.port", self.port, low=0, high=65535)
        check_choice("ViewerConfig.color_by", self.color_by, ("reachability", "density"))
        check_choice("ViewerConfig.slice_mode", self.slice_mode, SLICE_MODES)
        t = check_number("ViewerConfig.threshold", self.threshold, nonnegative=True)
        if t > 1:
            raise InvalidInput(f"ViewerConfig.threshold must be in [0, 1], got {t}")
        if self.slice_height is not None:
            check_number("ViewerConfig.slice_height", self.slice_height, unit="m")
        check_number("ViewerConfig.execute_cycle", self.execute_cycle, positive=True, unit="s")


def _import_viser():
    """viser, or a MissingDependency saying what to install (the viewer is an optional extra)."""
    try:
        import viser
        import yourdfpy  # noqa: F401  (ViserUrdf loads the robot with it)
    except ImportError as exc:
        raise MissingDependency(f"the viewer needs viser and yourdfpy ({exc.name} is missing): "
                                f"pip install 'cocoa-db[viewer]'") from None
    return viser


def _set_slider(slider, value: float) -> None:
    """Set a slider, widening its range to hold ``value`` (a cut above the map shows all of it)."""
    slider.min, slider.max = min(slider.min, round(value, 3)), max(slider.max, round(value, 3))
    slider.value = round(value, 3)


class Viewer:
    """A viser server showing ``planner`` (module docstring). ``events``: an iterable of execution
    states (see :meth:`follow`) to show as they come; ``server``: an existing ViserServer to draw
    into (the query service hosts the viewer that way)."""

    def __init__(self, planner, config: ViewerConfig = ViewerConfig(), *, events=None, server=None):
        t0 = time.perf_counter()
        viser = _import_viser()
        if not isinstance(config, ViewerConfig):
            raise InvalidInput(f"config must be a ViewerConfig, got {type(config).__name__}")
        self.planner, self.config = planner, config
        self.arm = check_choice("arm", config.arm, planner.arm_names) if config.arm else planner.arm_names[0]
        self._own_server = server is None       # a host's server (the service's) is the host's to stop
        if server is None:
            with contextlib.redirect_stdout(io.StringIO()):    # viser prints a banner whatever verbose says
                server = viser.ViserServer(host=config.host, port=config.port, label="cocoa-db", verbose=False)
        self.server = server
        self._lock = threading.RLock()          # one query at a time: the Planner is not thread-safe
        self.last_error: CocoaError | None = None
        self.placements = self.grasp_result = self.motion = self.plan = None
        self._nav_armed = False
        self._muted = False                     # panel values set from Python: one redraw, not one per value
        self._playing = threading.Event()
        with self.server.atomic():   # one wake-up of viser's loop for the whole scene, not ~450 (0.4 s loaded)
            self._draw_all(planner)
        self.startup_time = time.perf_counter() - t0      #: s, construction to serving everything
        if events is not None:
            self.follow(events)

    def _draw_all(self, planner) -> None:
        self.server.scene.set_up_direction("+z")
        # Lights without the environment image and shadows: decoding that image and drawing
        # shadows cost 10-15 s per page in a software renderer (SwiftShader), the lights ~0.
        self.server.scene.configure_environment_map(None)
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        self.server.scene.add_light_ambient("/lights/ambient", intensity=0.6)
        self.server.initial_camera.position, self.server.initial_camera.look_at = self._home_camera()
        self.robot_view = RobotView(self.server, planner.robot, "/robot", color=tuple(c / 255 for c in COLORS["robot"]))
        self.command_view = None
        self.scene_nodes, self.labels = draw_scene(self.server, planner.scene)
        self.reach = self._load_reachability()
        self.placement_layer = PlacementLayer(self.server, planner.robot)
        self.grasp_layer = GraspLayer(self.server)
        self.path_layer = PathLayer(self.server)
        self._build_gui()
        self.sync()

    # ----- serving -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.config.host in ("0.0.0.0", "") else self.config.host
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        """Stop the animation and (when the viewer made it) the server."""
        self._playing.clear()
        if self._own_server:
            with contextlib.redirect_stdout(io.StringIO()):     # viser prints "Server stopped"
                self.server.stop()

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _home_camera(self):
        x, y, _ = self.planner.base_pose
        return (x + 2.8, y - 2.8, 2.4), (x, y, 0.8)

    # ----- layers --------------------------------------------------------------------------
    def _load_reachability(self) -> ReachabilityLayer | None:
        db = self.planner.db_dir
        if not self.config.reachability or db is None:
            return None
        path = stores.reachability.path(db, self.arm)
        if not path.is_file():
            return None
        # lazy: only the grid drawn is read (checked against its checksum); the voxel counts
        # (~30 MB for a 0.04 m map, 0.45 s) and the pose table are not, nor is the whole-file verify (~1 s)
        table = stores.reachability.open(path, arm=self.planner.robot.manipulator(self.arm), lazy=True)
        return ReachabilityLayer(self.server, table, color_by=self.config.color_by)

    def set_arm(self, arm: str) -> None:
        """Show ``arm``'s reachability map (and use the arm in the panel's queries)."""
        arm = check_choice("arm", arm, self.planner.arm_names)
        with self._lock:
            if self.reach is not None and self.reach.handle is not None:
                self.reach.handle.remove()
            self.arm = arm
            with self._quietly():
                self.gui["arm"].value = arm
            self.reach = self._load_reachability()
            self.sync()

    @property
    def T_world_mount(self) -> np.ndarray:
        """``(4, 4)`` the chosen arm's mount at the planner's state (where the map is drawn)."""
        arm = self.planner.robot.manipulator(self.arm)
        return self.planner.T_world_base @ self.planner.robot.frame_poses(self.planner.q, [arm.base_frame])[0]

    def sync(self) -> None:
        """Draw the robot (and the reachability map on its arm) at the planner's current state."""
        with self._lock:
            self.robot_view.set(self.planner.q, self.planner.T_world_base)
            if self.reach is not None:
                self.reach.place(self.T_world_mount)
                lo, hi = self.reach.z_range
                s = self.gui["slice"]
                with self._quietly():
                    s.min, s.max = round(min(lo - self.reach.delta, s.value), 3), round(max(hi + self.reach.delta, s.value), 3)
                    if self.config.slice_height is None and not getattr(self, "_slice_set", False):
                        _set_slider(s, float(self.T_world_mount[2, 3]))   # cut at the shoulder: the inside shows
                self.update_reachability()

    def update_reachability(self) -> int:
        """Redraw the reachability layer from the panel's slice height, mode and threshold; the
        points drawn."""
        if self.reach is None:
            return 0
        g = self.gui
        return self.reach.update(float(g["slice"].value), float(g["threshold"].value), g["slice_mode"].value,
                                 visible=bool(g["layer_reachability"].value))

    @contextlib.contextmanager
    def _quietly(self):
        """Set panel values without their callbacks (viser calls them for values set from Python)."""
        self._muted = True
        try:
            yield
        finally:
            self._muted = False

    def set_layer(self, name: str, visible: bool) -> None:
        """Switch layer ``name`` (one of LAYERS) on or off, as its checkbox does."""
        check_choice("layer", name, LAYERS)
        with self._quietly():
            self.gui[f"layer_{name}"].value = bool(visible)
        self._apply_layer(name)

    def _apply_layer(self, name: str) -> None:
        on = bool(self.gui[f"layer_{name}"].value)
        if name == "robot":
            self.robot_view.visible = on
        elif name == "scene":
            for n in self.scene_nodes.values():
                n.visible = on
        elif name == "names":
            for n in self.labels.values():
                n.visible = on
        elif name == "reachability":
            self.update_reachability()
        else:
            layer = {"placements": self.placement_layer, "grasps": self.grasp_layer, "path": self.path_layer}[name]
            layer.root.visible = on
            if name == "placements" and self.placement_layer.ghost is not None:
                self.placement_layer.ghost.visible = on

    def set_slice(self, height: float | None = None, threshold: float | None = None, mode: str | None = None) -> int:
        """Set the reachability cut (m, world), the threshold (0-1) and the mode; the points drawn."""
        with self._quietly():
            if height is not None:
                _set_slider(self.gui["slice"], check_number("height", height, unit="m"))
                self._slice_set = True
            if threshold is not None:
                t = check_number("threshold", threshold, nonnegative=True)
                if t > 1:
                    raise InvalidInput(f"threshold must be in [0, 1], got {t}")
                self.gui["threshold"].value = t
            if mode is not None:
                self.gui["slice_mode"].value = check_choice("mode", mode, SLICE_MODES)
        return self.update_reachability()

    # ----- the GUI -------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, cfg, sc = self.server.gui, self.config, self.planner.scene
        self.gui = g = {}
        with gui.add_folder("Query"):
            objects = list(sc.object_names) or ["(none)"]
            g["object"] = gui.add_dropdown("object", objects, initial_value=objects[0])
            g["arm"] = gui.add_dropdown("arm", list(self.planner.arm_names), initial_value=self.arm)
            for label in ("grasps", "base placement", "navigate here", "plan arm motion", "execute"):
                g[label] = gui.add_button(label)
            g["status"] = gui.add_markdown("Pick an object and an arm, then a query.")
        with gui.add_folder("Layers"):
            for name in LAYERS:
                g[f"layer_{name}"] = gui.add_checkbox(name, True)
            h = cfg.slice_height if cfg.slice_height is not None else 2.5
            g["slice"] = gui.add_slider("slice height (m)", min(0.0, h), max(2.5, h), 0.01, h)
            g["slice_mode"] = gui.add_dropdown("slice mode", list(SLICE_MODES), initial_value=cfg.slice_mode)
            g["threshold"] = gui.add_slider("reachability threshold", 0.0, 1.0, 0.05, cfg.threshold)
        with gui.add_folder("Timeline"):
            g["time"] = gui.add_slider("time (s)", 0.0, 1.0, 0.02, 0.0)
            g["play"] = gui.add_button("play / pause")
            g["motion"] = gui.add_markdown("No motion yet.")
        self._wire_gui()

    def _wire_gui(self) -> None:
        g = self.gui
        g["grasps"].on_click(lambda _: self._in_background(self.grasps))
        g["base placement"].on_click(lambda _: self._in_background(self.base_placement))
        g["navigate here"].on_click(lambda _: self._arm_navigation())
        g["plan arm motion"].on_click(lambda _: self._in_background(self.plan_arm_motion))
        g["execute"].on_click(lambda _: self._in_background(self.execute))
        g["arm"].on_update(lambda _: self._muted or self.set_arm(g["arm"].value))
        for name in LAYERS:
            g[f"layer_{name}"].on_update(lambda _, n=name: self._muted or self._apply_layer(n))
        for key in ("slice", "slice_mode", "threshold"):
            g[key].on_update(lambda _: self._muted or self.update_reachability())
        g["time"].on_update(lambda _: self._show_time(float(g["time"].value)))
        g["play"].on_click(lambda _: self._toggle_play())
        for name, node in self.scene_nodes.items():
            if name in self.planner.scene.object_names:
                node.on_click(lambda _, n=name: setattr(g["object"], "value", n))
        self.server.scene.on_click()(self._on_scene_click)

    def _in_background(self, fn) -> None:
        threading.Thread(target=fn, daemon=True).start()

    def _status(self, text: str) -> None:
        self.gui["status"].content = text

    def _run(self, what: str, fn):
        """``fn()`` under the lock; a CocoaError shows in the panel (its reason for PlanningFailed)
        and is kept in ``last_error``; returns fn's result or None."""
        with self._lock:
            self._status(f"**{what}** ...")
            try:
                out = fn()
            except CocoaError as exc:
                self.last_error = exc
                reason = f" (`{exc.reason}`)" if isinstance(exc, PlanningFailed) else ""
                self._status(f"**{what} failed**{reason}: {exc}")
                return None
            self.last_error = None
            return out

    def _choice(self, obj, arm) -> tuple[str, str]:
        obj = obj or self.gui["object"].value
        arm = arm or self.gui["arm"].value
        if obj not in self.planner.scene.object_names:
            self.planner.scene.object(obj)    # raises naming the scene's objects
        return obj, check_choice("arm", arm, self.planner.arm_names)

    # ----- queries (the panel's buttons) ----------------------------------------------------
    def base_placement(self, obj: str | None = None, arm: str | None = None):
        """Base placements to grasp ``obj`` with ``arm`` (default: the panel's choice), drawn in
        the placements layer; the result or None (the reason is in the panel and ``last_error``)."""
        def query():
            o, a = self._choice(obj, arm)
            res = self.planner.base_poses(o, arm=a)
            self.placements = res
            self.placement_layer.show(res)
            self._apply_layer("placements")
            b = res.best
            self._status(f"**base placement** for `{o}` ({a}): {len(res)} verified of {res.candidates_tried} "
                         f"tried in {res.time:.2f} s; best x {b.pose[0]:.2f} y {b.pose[1]:.2f} yaw "
                         f"{b.pose[2]:.2f} torso {b.torso:.3f}")
            return res
        return self._run("base placement", query)

    def _stored_grasps(self, obj: str, arm: str):
        """The grasp store's table of ``obj`` for ``arm``'s gripper, as the Planner opens it."""
        return self.planner.grasp_table(arm, self.planner.scene.object(obj).kind)

    def grasps(self, obj: str | None = None, arm: str | None = None):
        """The stored grasps of ``obj`` and the valid ones at the robot's current base pose."""
        def query():
            o, a = self._choice(obj, arm)
            table = self._stored_grasps(o, a)
            T_obj = self.planner.scene.object(o).T_world_object
            self.grasp_layer.show(table, T_obj)
            try:
                res = self.planner.grasps(o, arm=a)
            except PlanningFailed:
                self.grasp_result = None
                raise
            self.grasp_result = res
            self.grasp_layer.show(table, T_obj, res)
            self._status(f"**grasps** of `{o}` ({a}): {len(res)} valid of {res.stored} stored; best epsilon "
                         f"{res.best.epsilon:.4f}")
            return res
        return self._run("grasps", query)

    def navigate(self, goal):
        """A navigation plan from the robot's base pose to ``goal`` (``(x, y, yaw)``, a named pose
        of the scene, or ``"placement"``: the best base placement), on the timeline."""
        to_placement = isinstance(goal, str) and goal == "placement"
        if to_placement and self.placements is None:
            self._status("**navigate** needs a base placement first (press *base placement*)")
            self.last_error = InvalidInput("goal 'placement' needs a base placement first")
            return None

        def query():
            plan = self.planner.navigate(None, self.placements.best.base_pose if to_placement else goal)
            self._set_motion(Motion.from_navigation(plan, self.planner.q), plan)
            return plan
        return self._run("navigate", query)

    def plan_arm_motion(self, arm: str | None = None):
        """An arm motion to the pregrasp of the chosen grasp (press *grasps* first), on the timeline."""
        def query():
            if self.grasp_result is None:
                raise PlanningFailed("no grasp chosen: press 'grasps' at a base pose that reaches the object",
                                     reason="no_grasp")
            g = self.grasp_result.best
            plan = self.planner.arm_motion(g.arm, None, g.q_pregrasp_arm)
            tool = self.planner.robot.manipulator(g.arm).tool_frame
            self._set_motion(Motion.from_arm_plan(plan, self.planner.robot, tool), plan)
            return plan
        return self._run("plan arm motion", query)

    def _arm_navigation(self) -> None:
        self._nav_armed = True
        self._status("**navigate here**: click a point on the floor")

    def _on_scene_click(self, event) -> None:
        if not self._nav_armed:
            return
        o, d = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
        if d[2] >= -1e-9:
            self._status("**navigate here**: that click does not meet the floor; click the floor")
            return
        self._nav_armed = False
        self._muted = False                     # panel values set from Python: one redraw, not one per value
        p = o - o[2] / d[2] * d              # the ray meets the floor z = 0
        self._in_background(lambda: self.navigate((float(p[0]), float(p[1]), float(self.planner.base_pose[2]))))

    def execute(self):
        """Execute the plan on the timeline on the simulated controller (:mod:`cocoa_db.query.execute`)
        and move the planner's state to where the robot measured it ended."""
        def run():
            from dataclasses import replace

            from cocoa_db.query.execute import ExecutionConfig, build_simulation
            from cocoa_db.query.navigation import NavigationPlan

            if self.plan is None:
                raise PlanningFailed("nothing to execute: plan a navigation or an arm motion first", reason="no_plan")
            p = self.planner
            sim = build_simulation(p.robot, p.q, p.base_pose, replace(ExecutionConfig(), cycle_time=self.config.execute_cycle))
            try:
                if isinstance(self.plan, NavigationPlan):
                    rec, _ = sim.execute_navigation_plan(self.plan, "navigate", p.footprint_checker()[0])
                else:
                    rec = sim.execute_arm_plan(self.plan, "arm motion")
                state = sim.measured_state()
            finally:
                sim.close()
            p.set_state(q=state.q, base_pose=state.base_pose.as_array())
            self.plan = None
            self.sync()
            self._status(f"**executed** {rec.label}: {rec.sim_time:.1f} s simulated in {rec.wall_time:.1f} s")
            return rec
        return self._run("execute", run)

    # ----- the timeline --------------------------------------------------------------------
    def _set_motion(self, motion: Motion, plan) -> None:
        self.motion, self.plan = motion, plan
        color = COLORS["path"] if "navigation" in motion.label else COLORS["tool_path"]
        self.path_layer.show(motion.path_points, color)
        t = self.gui["time"]
        t.max = max(round(motion.duration, 2), 0.02)
        t.value = 0.0
        self.gui["motion"].content = f"**{motion.label}**"
        self._status(f"**{motion.label}** planned; scrub the timeline or press play, then *execute*")
        self._show_time(0.0)

    def set_time(self, t: float) -> None:
        """Show the motion at time ``t`` s (as the timeline slider does)."""
        if self.motion is None:
            raise InvalidInput("no motion on the timeline: plan a navigation or an arm motion first")
        self.gui["time"].value = min(max(check_number("t", t, nonnegative=True), 0.0), self.motion.duration)
        self._show_time(float(self.gui["time"].value))

    def _show_time(self, t: float) -> None:
        if self.motion is not None:
            q, T = self.motion.at(t)
            self.robot_view.set(q, T)

    def _toggle_play(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            return
        self._playing.set()
        self._in_background(self._play)

    def _play(self) -> None:
        t0 = time.monotonic() - float(self.gui["time"].value)
        while self._playing.is_set() and self.motion is not None:
            t = time.monotonic() - t0
            if t >= self.motion.duration:
                t = self.motion.duration
                self._playing.clear()
            self.gui["time"].value = round(t, 2)
            self._show_time(t)
            time.sleep(0.04)

    # ----- executions ----------------------------------------------------------------------
    def show_execution_state(self, q, base_pose, q_command=None, base_command=None) -> None:
        """Draw the robot at ``q (nv,)`` and ``base_pose (x, y, yaw)`` and, when given, the
        commanded ``q_command (nv,)`` at ``base_command`` as a ghost."""
        q = check_array("q", q, (self.planner.robot.nv,))
        self.robot_view.set(q, BasePose.from_array(base_pose).T_world_base)
        if q_command is not None:
            if self.command_view is None:
                rgba = tuple(c / 255 for c in COLORS["command"]) + (0.4,)
                self.command_view = RobotView(self.server, self.planner.robot, "/command", color=rgba)
            self.command_view.set(check_array("q_command", q_command, (self.planner.robot.nv,)),
                                  BasePose.from_array(base_pose if base_command is None else base_command).T_world_base)

    def follow(self, events) -> threading.Thread:
        """Show each state of ``events`` as it comes, in a thread: an iterable of mappings with
        ``q (nv,)`` and optionally ``base_pose (3,)`` (default: the last one, first the
        planner's), ``q_command (nv,)`` and ``base_command (3,)`` (the ghost). Mappings with a
        ``type`` other than ``joint_state`` (the service's ``step_started``, ``end``, ...) are
        skipped, so ``Client.events(execution_id)`` can be passed as it is."""
        def loop():
            base = self.planner.base_pose
            for ev in events:
                if ev.get("type", "joint_state") != "joint_state" or "q" not in ev:
                    continue
                base = ev.get("base_pose", base)
                self.show_execution_state(ev["q"], base, ev.get("q_command"), ev.get("base_command"))

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        return th

    # ----- pictures ------------------------------------------------------------------------
    def screenshot(self, path, camera: Camera | None = None, width: int = 960, height: int = 720) -> np.ndarray:
        """Render through a headless Chromium (started and ended here) and write a PNG; returns
        the image ``(height, width, 3) uint8``."""
        from PIL import Image

        camera = camera or Camera(*self._home_camera())
        with HeadlessBrowser(self.url, width=max(width, 1280), height=max(height, 960)) as browser:
            client = browser.wait_for_client(self.server)
            img = settled_render(client, camera, width, height)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(img).save(path, optimize=True)
        return img

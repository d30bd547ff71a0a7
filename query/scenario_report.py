"""Step logs, JSON reports and PNG snapshots of the Chapter 5 scenarios.

:class:`StepLog` times every step of a scenario (a database build, a query, an execution on
the controller, a check), prints one line per step (to stderr by default) and collects them
for the report. :class:`ScenarioReport` is what a scenario returns and writes as
``report.json``. :func:`snapshot` draws the robot, the scene, the objects (where the simulated
world has them: held ones in the gripper), the goals and the base path in a top-down and a
side view, side by side in one PNG (like the snapshots of Figs. 5.1-5.3).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Step", "StepLog", "ScenarioReport", "snapshot"]


@dataclass
class Step:
    """One step: ``kind`` is ``"plan"`` (a query), ``"execute"`` (the controller), ``"build"``
    (a database) or ``"check"``; ``seconds`` its wall time; ``sim_seconds`` the simulated time
    of an execution; ``detail`` what it found."""

    index: int
    kind: str
    name: str
    seconds: float
    ok: bool = True
    sim_seconds: float | None = None
    detail: dict = field(default_factory=dict)

    def line(self, t_start: float) -> str:
        sim = f", {self.sim_seconds:.2f} s simulated" if self.sim_seconds is not None else ""
        note = self.detail.get("note", "")
        return (f"[{t_start:7.2f} s] {self.index:3d} {self.kind:<7} {self.name}: {self.seconds * 1000:.0f} ms{sim}"
                f"{'' if self.ok else ' FAILED'}{' - ' + note if note else ''}")


class StepLog:
    """Collects and prints :class:`Step` records (``echo=None``: silent)."""

    def __init__(self, echo=print, stream=None):
        self.steps: list[Step] = []
        self.t0 = time.perf_counter()
        self._echo = echo
        self._stream = stream if stream is not None else sys.stderr

    def add(self, kind: str, name: str, seconds: float, ok: bool = True, sim_seconds: float | None = None,
            **detail) -> Step:
        st = Step(len(self.steps) + 1, kind, name, float(seconds), bool(ok), sim_seconds, _jsonable(detail))
        self.steps.append(st)
        if self._echo is not None:
            self._echo(st.line(time.perf_counter() - self.t0 - seconds), file=self._stream)
        return st

    def note(self, text: str) -> None:
        if self._echo is not None:
            self._echo(f"[{time.perf_counter() - self.t0:7.2f} s]     {text}", file=self._stream)

    def planning_times(self) -> list:
        return [{"step": s.index, "query": s.name, "seconds": round(s.seconds, 4), "ok": s.ok}
                for s in self.steps if s.kind == "plan"]


@dataclass
class ScenarioReport:
    """What a scenario did (``report.json``)."""

    scenario: str
    seed: int
    success: bool
    reason: str                       #: why it failed ("" on success)
    steps: list                       #: [Step]
    planning: dict                    #: queries: count, total and per query seconds
    execution: dict                   #: simulated and wall time on the controller
    tracking_errors: dict             #: joint -> {max, rms} of |demand - true| (rad or m)
    objects: dict                     #: object -> final pose, goal, errors, judged ok
    base: dict = field(default_factory=dict)        #: base pose by odometry (measured, true)
    databases: dict = field(default_factory=dict)   #: the stores used
    snapshots: list = field(default_factory=list)   #: PNG paths
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)
    report_path: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["steps"] = [asdict(s) for s in self.steps]
        return _jsonable(d)

    def write(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.report_path = str(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    def summary_lines(self) -> list:
        p, e = self.planning, self.execution
        lines = [f"{self.scenario} (seed {self.seed}): {'SUCCESS' if self.success else 'FAILED: ' + self.reason}",
                 f"  {len(self.steps)} steps in {self.wall_time:.1f} s; {p.get('queries', 0)} queries, "
                 f"{p.get('total_s', 0):.2f} s planning (median {p.get('median_s', 0) * 1000:.0f} ms); "
                 f"execution {e.get('sim_time_s', 0):.1f} s simulated in {e.get('wall_time_s', 0):.1f} s"]
        for name, o in self.objects.items():
            if "position_error_m" in o:
                lines.append(f"  {name}: {o['position_error_m'] * 1000:.1f} mm, {math.degrees(o['rotation_error_rad']):.2f} deg "
                             f"from its goal ({'ok' if o.get('ok') else 'NOT at its goal'})")
        return lines


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


# --------------------------------------------------------------------------------------------
# snapshots
# --------------------------------------------------------------------------------------------
def snapshot(path, title: str, robot, checker, q, T_world_base, obstacles, objects: dict, *, goals: dict | None = None,
             path_xy=None, view_box=None, focus=None, depth: float = 1.2, highlight: str | None = None,
             labels: dict | None = None) -> Path:
    """Write a PNG with a top-down and a side view.

    ``checker``: a :class:`~cocoa_db.collision.CollisionChecker` of the robot (for its geometry);
    ``q (nv,)`` and ``T_world_base (4, 4)`` the robot; ``obstacles``: the fixed scene obstacles;
    ``objects``: ``{name: (kind, T_world_object)}`` drawn in orange (``highlight`` in red);
    ``goals``: ``{name: (kind, T_world_object)}`` drawn as dashed green outlines; ``path_xy (K, 2)``
    a base path; ``view_box`` ``[[x0, x1], [y0, y1]]`` of the top view (default: the obstacles'
    extent). The side view looks across the line from the base to ``focus (2,)`` (default: 1 m
    ahead of the base): along +y (world x-z plane) or along -x (y-z plane), whichever shows that
    line longer, with the obstacles within ``depth`` m of the base across it. ``labels``:
    ``{object name: text}`` written beside the objects in the top view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cocoa_db.collision import Obstacle
    from cocoa_db.render import draw_obstacles, draw_points_hull, draw_robot, new_axes, primitive_points
    from cocoa_db.scene import obstacle_aabb, object_mesh

    T_world_base = np.asarray(T_world_base, dtype=float)
    base_xy = T_world_base[:2, 3]
    focus = base_xy + T_world_base[:2, 0] if focus is None else np.asarray(focus, dtype=float)[:2]
    d = focus - base_xy
    side = "side" if abs(d[0]) >= abs(d[1]) else "front"
    h, across = (0, 1) if side == "side" else (1, 0)
    fig, (ax_top, ax_side) = plt.subplots(1, 2, figsize=(12, 5.6), gridspec_kw={"width_ratios": [1.1, 1.0]})
    new_axes("top", "top view", ax_top)
    new_axes(side, "side view (looking along +y)" if side == "side" else "side view (looking along -x)", ax_side)
    aabbs = np.array([obstacle_aabb(o) for o in obstacles]).reshape(-1, 2, 3)
    c = base_xy[across]
    near = [o for o, a in zip(obstacles, aabbs) if a[0, across] - depth <= c <= a[1, across] + depth]
    draw_obstacles(ax_top, obstacles, "top", color="0.7", alpha=0.6)
    draw_obstacles(ax_side, near, side, color="0.7", alpha=0.35)

    def outline(kind, T):
        o = Obstacle("o", "mesh", (), np.asarray(T, dtype=float), mesh=object_mesh(kind))
        return primitive_points(o.coal_shape(), o.T_world_obstacle)

    for name, (kind, T) in (goals or {}).items():
        pts = outline(kind, T)
        for ax, view in ((ax_top, "top"), (ax_side, side)):
            draw_points_hull(ax, pts, view, facecolor="none", edgecolor="tab:green", lw=1.0, linestyle="--")
    for name, (kind, T) in objects.items():
        pts = outline(kind, T)
        color = "tab:red" if name == highlight else "tab:orange"
        for ax, view in ((ax_top, "top"), (ax_side, side)):
            draw_points_hull(ax, pts, view, facecolor=color, edgecolor="k", alpha=0.9, lw=0.5)
    for ax, view in ((ax_top, "top"), (ax_side, side)):
        draw_robot(ax, checker, q, T_world_base, view, color="tab:blue", alpha=0.45)
    for name, text in (labels or {}).items():
        if name in objects:
            p = np.asarray(objects[name][1])[:3, 3]
            ax_top.annotate(text, (p[0], p[1]), xytext=(6, 4), textcoords="offset points", fontsize=7,
                            color="k", bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="0.5", alpha=0.8))
    if path_xy is not None and len(path_xy):
        p = np.asarray(path_xy, dtype=float)
        ax_top.plot(p[:, 0], p[:, 1], "-", color="tab:purple", lw=1.5, label="base path")
        ax_top.plot(p[-1, 0], p[-1, 1], "o", color="tab:purple", ms=4)
        ax_top.legend(loc="upper right", fontsize=7)
    if view_box is None:
        lo = np.minimum(aabbs[:, 0, :2].min(axis=0), base_xy - 0.6) if len(aabbs) else base_xy - 1.5
        hi = np.maximum(aabbs[:, 1, :2].max(axis=0), base_xy + 0.6) if len(aabbs) else base_xy + 1.5
        view_box = [[lo[0] - 0.1, hi[0] + 0.1], [lo[1] - 0.1, hi[1] + 0.1]]
    ax_top.set_xlim(*view_box[0])
    ax_top.set_ylim(*view_box[1])
    centre = 0.5 * (base_xy[h] + focus[h])
    half = max(1.2, 0.5 * abs(focus[h] - base_xy[h]) + 0.9)
    lo_h, hi_h = centre - half, centre + half
    ax_side.set_xlim(lo_h, hi_h)
    ax_side.set_ylim(0.0, 2.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

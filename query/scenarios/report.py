"""Step logs and JSON reports of the Chapter 5 scenarios.

:class:`StepLog` times every step of a scenario (a database build, a query, an execution on
the controller, a check), prints one line per step (to stderr by default) and collects them
for the report. :class:`ScenarioReport` is what a scenario returns and writes as
``report.json``; :func:`pose_of` is how a pose appears in it.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Step", "StepLog", "ScenarioReport", "pose_of"]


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


def pose_of(T) -> dict:
    """A ``(4, 4)`` pose as ``{"xyz": [..], "rpy": [..]}`` (m, rad; URDF roll-pitch-yaw) for reports."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=float)
    return {"xyz": [round(float(v), 5) for v in T[:3, 3]],
            "rpy": [round(float(v), 5) for v in Rotation.from_matrix(T[:3, :3]).as_euler("xyz")]}

"""Plans run on the simulated controller, visible to every worker.

The one module of the service that drives the controller: through
:class:`cocoa_db.query.execute.Simulation` and the scenarios' object
:class:`~cocoa_db.query.scenarios.world.World`, the same code ``cocoa-db scenario`` runs (the
robot's 25 joints on a simulated EtherCAT segment and Dynamixel bus, base pose from wheel
odometry). The worker that receives ``POST /v1/executions`` runs the plan in a thread; every
worker reads its progress from the shared state:

- ``executions/<id>.json``: state (queued, running, succeeded, failed, stopped), progress, the
  finished steps with their tracking errors, the worker's pid;
- ``executions/<id>.events``: one JSON line per event: ``joint_state`` (simulated time ``t`` s,
  measured ``q (nv,)`` and ``base_pose [x, y, yaw]``, the demand ``q_command (nv,)`` and
  ``base_command``: ``Simulation.live_state``) every 1 / :data:`EVENT_HZ` s of wall time while the controller runs,
  ``step_started``, ``step_done`` (its record), ``end`` (the final state);
- ``executions/<id>.stop``: a quick-stop request, set by ``DELETE`` on any worker. The running
  worker asks every drive for a quick stop (``Simulation.request_quick_stop``): the controller's
  cycle loop sees the drives leave OPERATION ENABLED and stops every axis.

A worker that dies while running an execution leaves state ``running`` with a dead pid: readers
report it ``failed`` with reason ``worker_died``.
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cocoa_db.errors import CocoaError, PlanningFailed
from cocoa_db.query.execute import Simulation
from cocoa_db.query.scenarios.world import World
from cocoa_db.query.service.errors import error_body
from cocoa_db.query.service.plans import STORED_RATE
from cocoa_db.query.service.state import pid_alive
from cocoa_db.spatial import rows_to_transforms

#: joint-state events per second of wall time while a plan runs
EVENT_HZ = 50.0
FINAL = ("succeeded", "failed", "stopped")
#: a plan asked for within this time of its answer is waited for (its files are written just after the answer), s
PLAN_WAIT_S = 2.0     # the answering worker's loop may run a queued query before it stores the plan


class _StoredTrajectory:
    """An arm plan's trajectory as stored (1 kHz samples), for ``Simulation.execute_arm_plan``."""

    def __init__(self, t, q):
        self.t, self.q = np.asarray(t), np.asarray(q)

    def at_rate(self, rate: float):
        from cocoa_db.trajectory import TrajectoryPoints

        n = int(np.floor(self.t[-1] * rate + 1e-9)) + 1
        ts = np.arange(n) / rate
        if ts[-1] < self.t[-1] - 1e-12:
            ts = np.append(ts, self.t[-1])
        q = np.column_stack([np.interp(ts, self.t, self.q[:, j]) for j in range(self.q.shape[1])])
        z = np.zeros_like(q)
        return TrajectoryPoints(ts, q, z, z.copy(), np.zeros(len(ts)))


class _StoredArmPlan:
    def __init__(self, joint_names, t, q):
        self.joint_names = tuple(joint_names)
        self.trajectory = _StoredTrajectory(t, q)


def read_execution(state, execution_id: str) -> dict:
    """The execution's doc; ``running`` on a worker that died reads as ``failed`` (worker_died)."""
    doc = state.get("executions", execution_id)
    if doc["state"] in ("queued", "running") and not pid_alive(doc["pid"]):
        doc["state"] = "failed"
        doc["error"] = {"error": "FieldbusFault", "reason": "worker_died",
                        "message": f"the worker process {doc['pid']} running the execution died"}
    return doc


class Executions:
    """The executions one worker runs (one at a time, in a thread of its own, on a robot model of its own)."""

    def __init__(self, state, robot_loader):
        self.state = state
        self._load_robot = robot_loader
        self._robot = None
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="execution")

    async def wait_for_plan(self, plan_id: str) -> None:
        """Return once the plan is stored, or after :data:`PLAN_WAIT_S` (then :meth:`start` answers 404).
        A query's answer is sent just before its plan is stored (:meth:`~.app.Worker.keep_plan`): a
        client that starts it at once may arrive first, on another worker or on this one (whose
        event loop writes it: so this waits on the loop, never blocking it)."""
        path = self.state.path("plans", plan_id, ".json")
        deadline = time.monotonic() + PLAN_WAIT_S
        while not path.exists() and time.monotonic() < deadline:
            await asyncio.sleep(0.002)

    def start(self, execution_id: str, plan_id: str) -> dict:
        plan = self.state.get("plans", plan_id)
        if "failed" in plan:      # :meth:`~.app.Worker.keep_plan` could not store it
            raise PlanningFailed(f"plan {plan_id!r} was answered but could not be stored: {plan['failed']}",
                                 reason="plan_not_stored")
        arrays = self.state.arrays("plans", plan_id) if any(s["op"] == "arm" for s in plan["steps"]) else {}
        doc = {"execution_id": execution_id, "plan_id": plan_id, "state": "queued", "progress": 0.0, "steps": [],
               "max_tracking_error": {}, "error": None, "base_pose": None, "q": None, "pid": os.getpid(),
               "created": time.time()}
        self.state.put("executions", execution_id, doc)
        self.state.path("executions", execution_id, ".events").touch()
        self.pool.submit(self._run, doc, plan, arrays)
        return doc

    def _robot_model(self):
        if self._robot is None:
            self._robot = self._load_robot()   # not the Planners' model: pinocchio's data is per model
        return self._robot

    def _run(self, doc: dict, plan: dict, arrays: dict) -> None:
        eid = doc["execution_id"]
        events = _EventLog(self.state.path("executions", eid, ".events"))
        stop_flag = self.state.path("executions", eid, ".stop")
        sim = sampler = None
        try:
            robot = self._robot_model()
            objects = {n: (k, rows_to_transforms(row)) for n, (k, row) in plan["objects"].items()}
            sim = Simulation(robot, plan["q0"], plan["base_pose0"])
            world = World(sim, objects)
            doc["state"] = "running"
            self.state.put("executions", eid, doc)
            sampler = _Sampler(sim, events, stop_flag)
            sampler.start()
            for k, step in enumerate(plan["steps"]):
                if stop_flag.exists():
                    raise PlanningFailed("stopped before the step started", reason="stopped")
                events.write("step_started", index=k, label=step["label"])
                rec, extra = _run_step(world, step, arrays)
                summary = dict(rec.summary(), **extra)
                doc["steps"].append(summary)
                doc["progress"] = (k + 1) / len(plan["steps"])
                doc["max_tracking_error"] = _max_errors(doc["steps"])
                self.state.put("executions", eid, doc)
                events.write("step_done", index=k, **summary)
            doc["state"] = "succeeded"
            doc["progress"] = 1.0
        except (CocoaError, ValueError) as exc:
            doc["state"] = "stopped" if stop_flag.exists() else "failed"
            doc["error"] = error_body(exc)
        finally:
            if sampler is not None:
                sampler.stop()
            if sim is not None:
                doc["q"] = sim.q_measured.tolist()
                doc["base_pose"] = sim.pose_measured.tolist()
                sim.close()
            if doc["state"] not in FINAL:   # an unexpected exception: still an end the readers see
                doc["state"], doc["error"] = "failed", {"error": "InternalError", "reason": "internal", "message": ""}
            self.state.put("executions", eid, doc)
            events.write("end", state=doc["state"], error=doc["error"], base_pose=doc["base_pose"])


def _run_step(world, step: dict, arrays: dict):
    """Run one plan step on the simulated robot and its objects; returns its ExecutionRecord and
    extra report fields."""
    sim = world.sim
    op = step["op"]
    if op == "drive":
        return sim.drive_base(np.asarray(step["waypoints"]), step["label"]), {}
    if op == "arm":
        plan = _StoredArmPlan(step["joint_names"], arrays[f"{step['key']}_t"], arrays[f"{step['key']}_q"])
        return sim.execute_arm_plan(plan, step["label"]), {}
    if op == "joints":
        return sim.move_joints(step["targets"], step["duration"], step["label"]), {}
    if op == "torso":
        rec = sim.move_torso(step["joint"], step["value"], step["label"])
        if rec is None:
            rec = sim.move_joints({step["joint"]: step["value"]}, sim.config.gripper_time, step["label"])
        return rec, {}
    if op == "close":
        rec, held = world.close_gripper(step["arm"], step["value"], step["object"],
                                        rows_to_transforms(step["T_object_tool"]), step["label"])
        return rec, {"held": held.held, "position_error_m": round(held.position_error_m, 5),
                     "rotation_error_rad": round(held.rotation_error_rad, 5)}
    raise PlanningFailed(f"unknown plan step {op!r}", reason="bad_plan")


def _max_errors(steps: list) -> dict:
    out: dict = {}
    for s in steps:
        for j, v in s["max_tracking_error"].items():
            out[j] = max(out.get(j, 0.0), v)
    return out


class _EventLog:
    """Append-only JSON lines, one event each, written whole (a reader never sees half a line
    it would parse: it reads only up to the last newline)."""

    def __init__(self, path):
        self.path = path
        self._lock = threading.Lock()

    def write(self, kind: str, **fields) -> None:
        line = json.dumps({"type": kind, "wall": round(time.time(), 4), **fields}) + "\n"
        with self._lock, open(self.path, "a") as f:
            f.write(line)


class _Sampler(threading.Thread):
    """Every 1 / EVENT_HZ s: the controller's measured joint states as an event; a stop request
    turns into the quick-stop controlword on every drive."""

    def __init__(self, sim, events: _EventLog, stop_flag):
        super().__init__(daemon=True, name="execution-events")
        self.sim, self.events, self.stop_flag = sim, events, stop_flag
        self._done = threading.Event()
        self._stopping = False

    def run(self) -> None:
        ctl = self.sim.controller
        while not self._done.wait(1.0 / EVENT_HZ):
            if not self._stopping and self.stop_flag.exists():
                self._stopping = True
                self.sim.request_quick_stop()
                self.events.write("quick_stop", t=round(ctl.time, 4))
            live = self.sim.live_state()   # measured q and base pose, and the demand (the ghost of a live view)
            t = live.pop("time")           # when that snapshot held (the sampler may run late)
            self.events.write("joint_state", t=round(t, 4), **{k: np.round(v, 6).tolist() for k, v in live.items()})

    def stop(self) -> None:
        self._done.set()
        self.join(timeout=2.0)


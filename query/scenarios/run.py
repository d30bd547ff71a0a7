"""One scenario run: the planner, the simulated robot and world, the step log, the snapshots,
and the retries of a motion that fails to plan.

:class:`Run` holds what every step of a scenario shares: the query facade
(:class:`~cocoa_db.query.planner.Planner`), the robot on the controller
(:class:`~cocoa_db.query.execute.Simulation`) and the objects around it
(:class:`~cocoa_db.query.scenarios.world.World`). Every query and execution goes through it so
it is timed in the :class:`~cocoa_db.query.scenarios.report.StepLog`, and after every execution
the planner's state becomes what the controller measured and the odometry estimated
(:meth:`Run.sync`). :func:`finish` judges the objects against their goals and writes the
:class:`~cocoa_db.query.scenarios.report.ScenarioReport`.
"""

from __future__ import annotations

import dataclasses

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query.execute import ExecutionConfig, Simulation
from cocoa_db.query.scenarios.carry import carried_sweep
from cocoa_db.query.scenarios.report import ScenarioReport, StepLog, pose_of
from cocoa_db.query.scenarios.snapshots import snapshot
from cocoa_db.query.scenarios.world import World
from cocoa_db.spatial import invert_transforms, pose_error
from cocoa_db.validate import check_int, check_positive

__all__ = ["ScenarioConfig", "Abort", "as_abort", "Run", "finish", "load_scenario_scene", "jitter_object"]


@dataclass(frozen=True)
class ScenarioConfig:
    """Settings of a scenario run."""

    #: random seed: the mugs' places, the planners' seeds, and (unless 0) a small jitter of the
    #: object's pose on its surface in the shelf and mobile scenarios (default 0)
    seed: int = 0
    #: write PNG snapshots of the key steps (default True; needs an output folder)
    snapshots: bool = True
    #: how plans are executed on the simulated controller
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    #: lift of a grasped object before it is carried, and height above its goal it is carried to, m (default 0.08)
    lift: float = 0.08
    #: success: the object ends within this distance of its goal, m (default None: 0.02; 0.03 in
    #: the mobile scenario without ``localize_on_arrival``, where the base knows its pose only
    #: from wheel odometry - as in the thesis - which drifts by about 0.2 % of the 8-9 m driven)
    position_tolerance: float | None = None
    #: ... and within this rotation of it, rad (default 0.1)
    rotation_tolerance: float = 0.1
    #: a released object comes to rest on the surface under it from at most this height, m
    #: (default 0.03); thin objects (the knife) are released that little above their goal where
    #: the gripper's fingers, closed around them, would otherwise touch the surface
    max_drop: float = 0.03
    #: planning attempts (different seeds) of one motion before giving up (default 3)
    attempts: int = 3
    #: jitter of the object for seeds other than 0 (shelf, mobile): position, m (default 0.02)
    jitter_position: float = 0.02
    #: ... and yaw, rad (default 0.2)
    jitter_yaw: float = 0.2
    #: print the step log (default True)
    verbose: bool = True
    #: mobile scenario: on arrival the robot observes the object it came for (or the spot it
    #: sets it down on) and corrects its odometry from that, as a camera measuring the object in
    #: the base frame would (default True; False: wheel odometry alone, as in the thesis's runs)
    localize_on_arrival: bool = True
    #: standard deviation of that correction: position m, yaw rad (default (0.003, 0.003))
    localization_sigma: tuple = (0.003, 0.003)

    def __post_init__(self):
        check_int("ScenarioConfig.seed", self.seed, low=0)
        if not isinstance(self.execution, ExecutionConfig):
            raise InvalidInput(f"ScenarioConfig.execution must be an ExecutionConfig, got {type(self.execution).__name__}")
        for name in ("lift", "rotation_tolerance", "max_drop"):
            check_positive(f"ScenarioConfig.{name}", getattr(self, name))
        if self.position_tolerance is not None:
            check_positive("ScenarioConfig.position_tolerance", self.position_tolerance)
        for name in ("jitter_position", "jitter_yaw"):
            check_positive(f"ScenarioConfig.{name}", getattr(self, name), strict=False)
        check_int("ScenarioConfig.attempts", self.attempts, low=1)
        if not isinstance(self.localize_on_arrival, bool):
            raise InvalidInput(f"ScenarioConfig.localize_on_arrival must be True or False, got {self.localize_on_arrival!r}")
        sigma = tuple(self.localization_sigma) if isinstance(self.localization_sigma, (tuple, list)) else ()
        if len(sigma) != 2:
            raise InvalidInput(f"ScenarioConfig.localization_sigma must be (position m, yaw rad), got {self.localization_sigma!r}")
        for name, v in zip(("position", "yaw"), sigma):
            check_positive(f"ScenarioConfig.localization_sigma ({name})", v, strict=False)
        object.__setattr__(self, "localization_sigma", tuple(float(v) for v in sigma))


class Abort(Exception):
    """A scenario step failed: the run ends with success False and this reason."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def as_abort(exc: Exception) -> Abort:
    """The reason a scenario ends on ``exc``: a planner's own reason, else the error's class."""
    if isinstance(exc, Abort):
        return exc
    if isinstance(exc, PlanningFailed):
        return Abort(exc.reason, str(exc))
    return Abort(type(exc).__name__, str(exc))


_QUERY_SUMMARY_KEYS = ("planner", "duration_s", "length_rad", "length_m", "valid", "tested", "candidates_tried",
                       "tried_to_first", "rejected", "planning_time_s", "simplification_time_s")


class Run:
    """One run of scenario ``name`` on ``scene`` (module docstring). ``rest``: where the arms wait,
    ``"tuck"`` (the navigation configuration) or ``"home"`` (their SRDF home states)."""

    def __init__(self, name: str, robot, db_dir, scene, config: ScenarioConfig, out_dir, log: StepLog | None,
                 rest: str = "tuck", base_pose=None):
        from cocoa_db.collision import CollisionChecker
        from cocoa_db.gripper import Gripper
        from cocoa_db.query.planner import Planner

        if rest not in ("home", "tuck"):
            raise InvalidInput(f"rest must be 'tuck' or 'home', got {rest!r}")
        self.name = name
        self.config = config
        self.t0 = time.perf_counter()
        self.log = log or StepLog(echo=print if config.verbose else None)
        self.out_dir = None if out_dir is None else Path(out_dir)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        self.planner = Planner(robot, db_dir, scene, base_pose=base_pose)
        self.robot = self.planner.robot
        self.q_home = self._home_configuration()   #: (nv,) the arms in their SRDF "home" states
        self.q_rest = self.q_home.copy() if rest == "home" else self.planner.q_navigation.copy()  #: where arms wait
        self.planner.set_state(q=self.q_rest)
        self.log.add("setup", f"planner on scene {self.planner.scene.name!r}", time.perf_counter() - t,
                     db_dir=str(db_dir))
        t = time.perf_counter()
        self.sim = Simulation(self.robot, self.planner.q, self.planner.base_pose, config.execution)
        self.world = World(self.sim, {o.name: (o.kind, o.T_world_object) for o in self.planner.scene.objects})
        self.log.add("setup", "controller: EtherCAT segment to OP, drives enabled, servos pinged",
                     time.perf_counter() - t, cycle_time_s=config.execution.cycle_time,
                     joints=len(self.sim.names))
        self.draw_checker = CollisionChecker(self.robot)
        self.grippers = {}
        for arm_name in self.robot.manipulator_names:
            arm = self.robot.manipulator(arm_name)
            if arm.gripper is not None:
                self.grippers[arm_name] = Gripper.from_robot(self.robot, arm.gripper.name)
        self.snapshots: list = []
        self.goals: dict = {}
        self.base_path = None
        self.grasp_cache: dict = {}     # grasp query results while nothing changed
        self.q_commanded: dict = {}     # arm -> its last plan's goal (where the controller was sent)
        self.carry_footprint = None     # the navigation footprint while an object is carried
        self.carry_checker = None
        self.seed_counter = int(config.seed) * 1000
        ti = self.planner.torso_index
        self.torso_joint = None if ti is None else self.robot.active_joint_names[ti]

    def _home_configuration(self) -> np.ndarray:
        q = self.planner.q_navigation.copy()
        for (group, state), values in self.robot.srdf.group_states.items():
            if state == "home" and group in self.robot.manipulator_names:
                for j, v in values.items():
                    q[self.robot.active_joint_names.index(j)] = v
        return q

    # ----- bookkeeping -----------------------------------------------------------------------
    def next_seed(self) -> int:
        self.seed_counter += 1
        return self.seed_counter

    def sync(self) -> None:
        """The planner's state := what the controller measured and the odometry estimated."""
        q = np.clip(self.sim.q_measured, self.robot.lower, self.robot.upper)  # encoder noise at a limit
        self.planner.set_state(q=q, base_pose=self.sim.pose_measured)

    def query(self, name: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``, timed in the log with its result's summary."""
        t = time.perf_counter()
        try:
            res = fn(*args, **kwargs)
        except PlanningFailed as exc:
            self.log.add("plan", name, time.perf_counter() - t, ok=False, reason=exc.reason, note=str(exc))
            raise
        detail = {}
        if hasattr(res, "summary"):
            s = res.summary()
            detail = {k: s[k] for k in _QUERY_SUMMARY_KEYS if k in s}
        self.log.add("plan", name, time.perf_counter() - t, **detail)
        return res

    def check(self, name: str, ok: bool, **detail):
        self.log.add("check", name, 0.0, ok=ok, **detail)
        return ok

    # ----- executions --------------------------------------------------------------------------
    def execute_arm(self, plan, name: str):
        rec = self.sim.execute_arm_plan(plan, name)
        self.q_commanded[plan.arm] = np.asarray(plan.q_goal, dtype=float).copy()
        self.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time,
                     max_tracking_error_rad=max(rec.max_tracking_error.values()))
        self.sync()
        return rec

    def move(self, targets: dict, duration: float, name: str):
        rec = self.sim.move_joints(targets, duration, name)
        self.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time)
        self.sync()
        return rec

    def move_torso(self, value: float, name: str):
        if self.torso_joint is None:
            return None
        rec = self.sim.move_torso(self.torso_joint, value, name)
        if rec is not None:
            self.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time, torso_m=round(value, 4))
            self.sync()
        return rec

    # ----- motions, re-planned ---------------------------------------------------------------
    def plan_arm(self, arm: str, goal, name: str, *, touching=None, carrying=None, held: bool = False, ignore=()):
        """An arm motion from the measured state to ``goal`` (joints or a tool pose), re-planned with
        another seed when it fails or when the carried object would touch something.

        ``carrying``: the :class:`~cocoa_db.query.scenarios.world.Attachment` in the gripper; with
        ``held`` the planner checks it along the way (its start and goal must then be clear of
        everything: not for a lift off, or a lowering onto, a surface); either way the motion is
        re-checked densely with it (:func:`~cocoa_db.query.scenarios.carry.carried_sweep`, which
        lets it touch its support near the ends)."""
        held_arg = None
        if held and carrying is not None:
            held_arg = (carrying.kind, invert_transforms(carrying.T_object_tool))
        last = None
        q_start = None
        for attempt in range(self.config.attempts):
            try:
                plan = self.query(name if attempt == 0 else f"{name} (attempt {attempt + 1})", self.planner.arm_motion,
                                  arm, q_start, goal, seed=self.next_seed(), touching=touching, ignore=ignore,
                                  held=held_arg, config=self._arm_config(attempt))
            except InvalidInput as exc:
                # the time parameterisation refuses some paths ("the limits allow no motion along
                # part of it"); another seed plans another path
                last = PlanningFailed(f"{name}: {exc}", reason="time_parameterisation")
                self.log.add("plan", f"{name}: refused by the time parameterisation", 0.0, ok=False, note=str(exc))
                continue
            except PlanningFailed as exc:
                last = exc
                if exc.reason == "start_in_collision" and q_start is None and arm in self.q_commanded:
                    # the measured joints are a tracking error (~1 mm) into a contact that the last
                    # plan's goal, where the controller was sent, keeps clear of: plan from there
                    idx = list(self.robot.manipulator(arm).indices)
                    if np.abs(self.q_commanded[arm] - self.planner.q[idx]).max() <= 0.02:
                        q_start = self.q_commanded[arm]
                        self.log.note(f"{arm}: the measured joints touch the scene; planning from the commanded ones")
                        continue
                if exc.reason in ("no_ik", "goal_in_collision", "start_in_collision"):
                    break
                continue
            if carrying is None:
                return plan
            sweep = self._sweep(arm, plan, carrying)
            if sweep.clear:
                return plan
            last = PlanningFailed(f"{name}: the carried {carrying.object} touches {sweep.touching}",
                                  reason="carried_object_in_collision")
        raise last

    def _arm_config(self, attempt: int):
        """The arm-motion settings of attempt ``attempt``: the planner's own first; a re-plan
        after a roadmap path (which no seed changes) asks its fallback planner, with the new seed."""
        cfg = self.planner.arm_motion_config
        if attempt == 0 or cfg.planner != "roadmap":
            return cfg
        return dataclasses.replace(cfg, planner=cfg.fallback_planner)

    def _sweep(self, arm: str, plan, carrying):
        """The dense re-check of ``plan`` with the carried object, logged: a
        :class:`~cocoa_db.query.scenarios.carry.SweepCheck`."""
        grip = self.grippers.get(arm)
        t = time.perf_counter()
        sweep = carried_sweep(self.robot, plan, carrying, self.planner.scene.collision_obstacles(),
                              gripper_links=grip.link_names if grip else ())
        self.log.add("check", f"carried {carrying.object}: dense sweep along the motion", time.perf_counter() - t,
                     ok=sweep.clear, samples=sweep.samples,
                     note="" if sweep.clear else f"touches {sweep.touching} at sample {sweep.first}")
        return sweep

    # ----- pictures --------------------------------------------------------------------------
    def snap(self, title: str, focus=None, highlight=None, labels=None) -> None:
        """A PNG of the world as it is now (with snapshots on and an output folder)."""
        if not (self.config.snapshots and self.out_dir is not None):
            return
        t = time.perf_counter()
        k = len(self.snapshots) + 1
        objects = dict(self.world.objects)
        for att in self.world.attached.values():
            objects[att.object] = (att.kind, self.world.object_pose(att.object))
        path = self.out_dir / f"{self.name}_{k:02d}.png"
        sc = self.planner.scene
        b = sc.bounds
        view_box = [[b[0, 0] - 0.2, max(b[0, 1], max((o.T_world_obstacle[0, 3] for o in sc.obstacles), default=b[0, 1])) + 0.3],
                    [b[1, 0] - 0.2, b[1, 1] + 0.2]]
        snapshot(path, f"{self.name} {k}: {title}", self.robot, self.draw_checker, self.sim.q_true,
                 self.sim.T_world_base(), sc.obstacles, objects, goals=self.goals, path_xy=self.base_path,
                 view_box=view_box, focus=focus, highlight=highlight, labels=labels)
        self.snapshots.append(str(path))
        self.log.add("snapshot", path.name, time.perf_counter() - t, title=title)

    def close(self) -> None:
        self.sim.close()


# ------------------------------------------------------------------------------------------------
# the end: objects judged, the report
# ------------------------------------------------------------------------------------------------
def _object_result(run: Run, name: str, T_goal) -> dict:
    """Where object ``name`` ended against ``T_goal``, and what that follows from."""
    T = run.world.object_pose(name)
    dp, dr = pose_error(T, T_goal)
    tol = run.config.position_tolerance
    if tol is None:
        tol = 0.03 if run.name == "mobile" and not run.config.localize_on_arrival else 0.02
    ok = dp <= tol and dr <= run.config.rotation_tolerance
    held_by = run.world.holder(name)
    # what the final pose follows from, for an independent re-check by FK
    if held_by is not None:
        src = {"held_by": held_by, "q_true": run.sim.q_true, "base_true": run.sim.pose_true,
               "T_object_tool": run.world.attached[held_by].T_object_tool, "settle_dz": 0.0}
    elif name in run.world.releases:
        src = dict(run.world.releases[name])
    else:
        src = {}
    src = {k: (np.asarray(v).round(9).tolist() if isinstance(v, np.ndarray) else v) for k, v in src.items()}
    return {"from_joint_states": src, "final": pose_of(T), "goal": pose_of(T_goal), "position_error_m": round(dp, 6),
            "rotation_error_rad": round(dr, 6), "position_tolerance_m": tol,
            "rotation_tolerance_rad": run.config.rotation_tolerance, "held_by": held_by, "ok": bool(ok)}


def _report(run: Run, success: bool, reason: str, objects: dict, extra: dict | None = None) -> ScenarioReport:
    sim = run.sim
    plans = run.log.planning_times()
    secs = [p["seconds"] for p in plans]
    planning = {"queries": len(plans), "total_s": round(sum(secs), 4),
                "median_s": round(statistics.median(secs), 4) if secs else 0.0,
                "max_s": round(max(secs), 4) if secs else 0.0, "per_query": plans}
    execution = {"sim_time_s": round(sim.sim_time, 3), "wall_time_s": round(sim.wall_time, 3),
                 "real_time_factor": round(sim.sim_time / sim.wall_time, 2) if sim.wall_time else None,
                 "cycle_time_s": run.config.execution.cycle_time, "executions": len(sim.records)}
    base = {"measured": [round(float(v), 5) for v in sim.pose_measured],
            "true": [round(float(v), 5) for v in sim.pose_true],
            "q_true_final": sim.q_true.round(9).tolist(), "joint_names": list(sim.names),
            "odometry_error_m": round(float(np.hypot(*(sim.pose_measured[:2] - sim.pose_true[:2]))), 6)}
    dbs = {}
    if run.planner.db_dir is not None:
        dbs = {"db_dir": str(run.planner.db_dir), "stores": sorted(p.name for p in run.planner.db_dir.glob("*.h5"))}
    rep = ScenarioReport(run.name, int(run.config.seed), bool(success), reason, list(run.log.steps), planning,
                         execution, sim.tracking_summary(), objects, base, dbs, list(run.snapshots),
                         round(time.perf_counter() - run.t0, 3), extra or {})
    if run.out_dir is not None:
        rep.write(run.out_dir / "report.json")
    return rep


def finish(run: Run, objects_goals: dict, failure: Abort | None, extra=None) -> ScenarioReport:
    """The report of ``run``: success when nothing aborted and every object of ``objects_goals``
    ``{name: T_world_goal (4, 4)}`` is within the tolerances of its goal."""
    objects = {n: _object_result(run, n, T) for n, T in objects_goals.items()}
    if failure is None:
        bad = [n for n, o in objects.items() if not o["ok"]]
        success = not bad
        reason = "" if success else "object_not_at_goal: " + ", ".join(bad)
    else:
        success, reason = False, f"{failure.reason}: {failure}"
    rep = _report(run, success, reason, objects, extra)
    if run.config.verbose:
        for line in rep.summary_lines():
            run.log.note(line)
    return rep


# ------------------------------------------------------------------------------------------------
# scenes
# ------------------------------------------------------------------------------------------------
def load_scenario_scene(default: str, scene):
    """``scene`` (a Scene, or a scene name) or else the scenario's ``default`` scene."""
    from cocoa_db.scene import load_scene

    return load_scene(default if scene is None else scene)


def jitter_object(scene, name: str, rng, config: ScenarioConfig):
    """The scene with object ``name`` shifted by up to ``jitter_position`` and turned by up to
    ``jitter_yaw`` on its support (seed 0: unchanged)."""
    from cocoa_db.scene import rpy_transform

    o = scene.object(name)
    d = rng.uniform(-config.jitter_position, config.jitter_position, size=2)
    a = rng.uniform(-config.jitter_yaw, config.jitter_yaw)
    T = rpy_transform((d[0], d[1], 0.0), (0.0, 0.0, a))
    T_new = T @ o.T_world_object
    T_new[:2, 3] = o.T_world_object[:2, 3] + d
    return scene.with_object_pose(name, T_new)

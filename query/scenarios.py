"""The three scenarios of thesis Chapter 5, end to end: databases -> queries -> the simulated
controller.

- :func:`run_shelf` (Scenario 1, Algorithm 2): the base fixed in front of a shelf; choose a grasp
  of the can on the 1.5 m board that is collision-free and has an IK solution (the next one when
  its reach cannot be planned), plan the reach, execute it, close the gripper, lift.
- :func:`run_mugs` (Scenario 2, Algorithm 3): five mugs at random (seeded) on a table, the base
  fixed; a pre-check of which arm can take which mug to its goal; the left arm first, then the
  right arm; a mug that neither arm can take from its spot to its goal goes through an
  intermediate spot that one arm can place it on and the other can take it from.
- :func:`run_mobile` (Scenario 3): set the table: the knife on the shelf, a base pose from the
  inverse reachability database, navigate, grasp, a second base pose for the knife's place on the
  dining table, navigate, place.

Every plan comes from the query facade :class:`~cocoa_db.query.planner.Planner` and runs on the
simulated controller (:class:`~cocoa_db.query.scenario_exec.Simulation`): the next query starts
from the joint states the controller measured and the base pose its wheel odometry estimated
(in the mobile scenario corrected on arrival from an observation of the object it came for, or
of the spot it sets it down on: ``ScenarioConfig.localize_on_arrival``).
Success is judged from the simulation's true joint states by forward kinematics: an object held
by a gripper rides with the tool frame, ``T_world_object = T_world_tool(q) @ inv(T_object_tool)``,
and must end within ``position_tolerance`` and ``rotation_tolerance`` of its goal.

Each run prints a step log (wall time of every query and execution), writes PNG snapshots of the
key steps (top-down and side views, like Figs. 5.1-5.3) and ``report.json``
(:class:`~cocoa_db.query.scenario_report.ScenarioReport`) when given an output folder.
The databases must exist in ``db_dir`` (``cocoa-db scenario`` builds the missing small ones
first: :data:`REQUIRED_DATABASES`).
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cocoa_db.errors import CocoaError, InvalidInput, PlanningFailed
from cocoa_db.query.scenario_exec import (
    ExecutionConfig, Simulation, carried_sweep, pose_error, pose_of,
)
from cocoa_db.query.scenario_report import ScenarioReport, StepLog, snapshot
from cocoa_db.validate import check_positive

__all__ = ["ScenarioConfig", "SCENARIOS", "REQUIRED_DATABASES", "run_scenario", "run_shelf", "run_mugs",
           "run_mobile", "place_mugs"]

#: scenario -> the databases it reads: ("ik", arm), ("reachability", arm),
#: ("inverse_reachability", arm), ("grasp", object kind)
REQUIRED_DATABASES = {
    "shelf": (("ik", "left_arm"), ("grasp", "can")),
    "mugs": (("ik", "left_arm"), ("ik", "right_arm"), ("grasp", "mug")),
    "mobile": (("ik", "left_arm"), ("reachability", "left_arm"), ("inverse_reachability", "left_arm"), ("grasp", "knife")),
}
SCENES = {"shelf": "shelf", "mugs": "table_mugs", "mobile": "apartment"}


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
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InvalidInput(f"ScenarioConfig.seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.execution, ExecutionConfig):
            raise InvalidInput(f"ScenarioConfig.execution must be an ExecutionConfig, got {type(self.execution).__name__}")
        for name in ("lift", "rotation_tolerance", "max_drop"):
            check_positive(f"ScenarioConfig.{name}", getattr(self, name))
        if self.position_tolerance is not None:
            check_positive("ScenarioConfig.position_tolerance", self.position_tolerance)
        for name in ("jitter_position", "jitter_yaw"):
            check_positive(f"ScenarioConfig.{name}", getattr(self, name), strict=False)
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, (int, np.integer)) or self.attempts < 1:
            raise InvalidInput(f"ScenarioConfig.attempts must be a positive integer, got {self.attempts!r}")
        if not isinstance(self.localize_on_arrival, bool):
            raise InvalidInput(f"ScenarioConfig.localize_on_arrival must be True or False, got {self.localize_on_arrival!r}")
        sigma = tuple(self.localization_sigma) if isinstance(self.localization_sigma, (tuple, list)) else ()
        if len(sigma) != 2:
            raise InvalidInput(f"ScenarioConfig.localization_sigma must be (position m, yaw rad), got {self.localization_sigma!r}")
        for name, v in zip(("position", "yaw"), sigma):
            check_positive(f"ScenarioConfig.localization_sigma ({name})", v, strict=False)
        object.__setattr__(self, "localization_sigma", tuple(float(v) for v in sigma))


class _Abort(Exception):
    """A scenario step failed: the run ends with success False and this reason."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def _as_abort(exc: Exception) -> _Abort:
    """The reason a scenario ends on ``exc``: a planner's own reason, else the error's class."""
    if isinstance(exc, _Abort):
        return exc
    if isinstance(exc, PlanningFailed):
        return _Abort(exc.reason, str(exc))
    return _Abort(type(exc).__name__, str(exc))


# ------------------------------------------------------------------------------------------------
# one run: planner + simulation + log + snapshots
# ------------------------------------------------------------------------------------------------
class _Run:
    def __init__(self, name: str, robot, db_dir, scene, config: ScenarioConfig, out_dir, log: StepLog | None,
                 rest: str = "tuck", base_pose=None):
        from cocoa_db.collision import CollisionChecker
        from cocoa_db.gripper import Gripper
        from cocoa_db.query.planner import Planner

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
        self.q_home = self.planner.q_navigation.copy()   #: (nv,) the arms in their SRDF "home" states
        for (group, state), values in self.robot.srdf.group_states.items():
            if state == "home" and group in self.robot.manipulator_names:
                for j, v in values.items():
                    self.q_home[self.robot.active_joint_names.index(j)] = v
        self.q_rest = self.q_home.copy() if rest == "home" else self.planner.q_navigation.copy()  #: where arms wait
        if rest not in ("home", "tuck"):
            raise InvalidInput(f"rest must be 'tuck' or 'home', got {rest!r}")
        self.planner.set_state(q=self.q_rest)
        self.log.add("setup", f"planner on scene {self.planner.scene.name!r}", time.perf_counter() - t,
                     db_dir=str(db_dir))
        t = time.perf_counter()
        sc = self.planner.scene
        self.sim = Simulation(self.robot, self.planner.q, self.planner.base_pose,
                              {o.name: (o.kind, o.T_world_object) for o in sc.objects}, config.execution)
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
        self.torso_joint = None
        ti = self.planner.torso_index
        if ti is not None:
            self.torso_joint = self.robot.active_joint_names[ti]

    # ----- bookkeeping -----------------------------------------------------------------------
    def next_seed(self) -> int:
        self.seed_counter += 1
        return self.seed_counter

    def localize(self, what: str) -> None:
        """Correct the odometry from an observation of ``what`` (an object, or the spot an
        object goes to, whose world pose the scene knows): the base pose it implies is the true
        one plus the sensor's error (``ScenarioConfig.localization_sigma``), seeded."""
        if not self.config.localize_on_arrival:
            return
        rng = np.random.default_rng([int(self.config.seed), len(self.log.steps)])
        s_xy, s_yaw = self.config.localization_sigma
        before = float(np.hypot(*(self.sim.pose_measured[:2] - self.sim.pose_true[:2])))
        self.sim.pose_measured = self.sim.pose_true + rng.normal(0.0, [s_xy, s_xy, s_yaw])
        after = float(np.hypot(*(self.sim.pose_measured[:2] - self.sim.pose_true[:2])))
        self.log.add("sense", f"localize against {what}: the odometry was {before * 1000:.1f} mm off, the "
                              f"observation {after * 1000:.1f} mm", 0.0, odometry_error_m=round(before, 5),
                     corrected_error_m=round(after, 5))
        self.sync()

    def sync(self) -> None:
        """The planner's state := what the controller measured and the odometry estimated."""
        q = np.clip(self.sim.q_measured, self.robot.lower, self.robot.upper)  # encoder noise at a limit
        self.planner.set_state(q=q, base_pose=self.sim.pose_measured)

    def query(self, name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        try:
            res = fn(*args, **kwargs)
        except PlanningFailed as exc:
            self.log.add("plan", name, time.perf_counter() - t, ok=False, reason=exc.reason, note=str(exc))
            raise
        detail = {}
        if hasattr(res, "summary"):
            s = res.summary()
            detail = {k: s[k] for k in ("planner", "duration_s", "length_rad", "length_m", "valid", "tested",
                                         "candidates_tried", "tried_to_first", "rejected", "planning_time_s",
                                         "simplification_time_s") if k in s}
        self.log.add("plan", name, time.perf_counter() - t, **detail)
        return res

    def execute_arm(self, plan, name: str):
        rec = self.sim.execute_arm(plan, name)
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

    def check(self, name: str, ok: bool, **detail):
        self.log.add("check", name, 0.0, ok=ok, **detail)
        return ok

    def snap(self, title: str, focus=None, highlight=None, labels=None) -> None:
        if not (self.config.snapshots and self.out_dir is not None):
            return
        t = time.perf_counter()
        k = len(self.snapshots) + 1
        objects = {n: (kind, T) for n, (kind, T) in self.sim.objects.items()}
        for att in self.sim.attached.values():
            objects[att.object] = (att.kind, self.sim.object_pose(att.object))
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

    # ----- motions -----------------------------------------------------------------------------
    def plan_arm(self, arm: str, goal, name: str, *, touching=None, carrying=None, held: bool = False, ignore=()):
        """An arm motion from the measured state to ``goal`` (joints or a tool pose), re-planned with
        another seed when it fails or when the carried object would touch something.

        ``carrying``: the :class:`Attachment` in the gripper; with ``held`` the planner checks it
        along the way (its start and goal must then be clear of everything: not for a lift off,
        or a lowering onto, a surface); either way the motion is re-checked densely with it
        (:func:`carried_sweep`, which lets it touch its support near the ends)."""
        from cocoa_db.spatial import invert_transforms

        held_arg = None
        if held and carrying is not None:
            held_arg = (carrying.kind, invert_transforms(carrying.T_object_tool))
        last = None
        q_start = None
        for attempt in range(self.config.attempts):
            try:
                plan = self.query(name if attempt == 0 else f"{name} (attempt {attempt + 1})", self.planner.arm_motion,
                                  arm, q_start, goal, seed=self.next_seed(), touching=touching, ignore=ignore,
                                  held=held_arg)
            except InvalidInput as exc:
                # work-around: the time parameterisation refuses some paths ("the limits allow no
                # motion along part of it", reported to the query engineer); another seed plans another path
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
            grip = self.grippers.get(arm)
            t = time.perf_counter()
            sweep = carried_sweep(self.robot, plan, carrying, self.planner.scene.collision_obstacles(),
                                  gripper_links=grip.link_names if grip else ())
            self.log.add("check", f"carried {carrying.object}: dense sweep along the motion", time.perf_counter() - t,
                         ok=sweep.clear, samples=sweep.samples,
                         note="" if sweep.clear else f"touches {sweep.touching} at sample {sweep.first}")
            if sweep.clear:
                return plan
            last = PlanningFailed(f"{name}: the carried {carrying.object} touches {sweep.touching}",
                                  reason="carried_object_in_collision")
        raise last

    def open_gripper(self, arm: str, value: float, name: str):
        gj = self.sim.gripper_joint(arm)
        if arm not in self.sim.attached and abs(self.sim.q_measured[self.sim.names.index(gj)] - value) < 2e-2:
            return None
        rec, released = self.sim.open_gripper(arm, value, name)
        self.log.add("execute", name, rec.wall_time, sim_seconds=rec.sim_time,
                     released=released or "")
        if released is not None:
            dz = self.sim.settle(released, self.planner.scene.surfaces.values(), max_drop=self.config.max_drop)
            if dz is None:
                how = "where it is released (no support under it)"
            elif dz <= 0:
                how = f"on its support, {-dz * 1000:.1f} mm below where it was released"
            else:
                how = f"on its support, {dz * 1000:.1f} mm above where it was released (pressed into it)"
            self.log.add("check", f"{released} released: it comes to rest {how}", 0.0, ok=dz is not None,
                         settle_m=None if dz is None else round(dz, 5))
            kind, T = self.sim.objects[released]
            self.planner.add_object(released, kind, T)
        self.sync()
        return released

    def close_value(self, arm: str, grasp) -> float:
        g = self.grippers[arm]
        v = np.asarray(grasp.finger_values, dtype=float)
        value = float(v.min() if g.close_sign < 0 else v.max()) if len(v) else g.closed_value
        return float(np.clip(value, g.lower, g.upper))

    def pick(self, arm: str, obj: str, grasp, label: str = "", reach=None) -> None:
        """Reach the pregrasp (with the plan ``reach`` if given), approach, close the gripper,
        lift by ``lift`` (the object in hand)."""
        label = label or obj
        cfg = self.config
        gj = self.sim.gripper_joint(arm)
        here = self.sim.q_measured[self.sim.names.index(gj)]
        if abs(here - grasp.preshape) > 2e-2:
            reach = None
            self.move({gj: grasp.preshape}, cfg.execution.gripper_time, f"{arm}: open the gripper to {grasp.preshape:.2f} rad")
        if reach is None:
            reach = self.plan_arm(arm, grasp.q_pregrasp_arm, f"{arm}: reach the pregrasp of {label} (arm_motion)")
        self.execute_arm(reach, f"{arm}: reach the pregrasp of {label}")
        approach = self.plan_arm(arm, grasp.q_arm, f"{arm}: approach {label} (arm_motion)", touching=obj)
        self.execute_arm(approach, f"{arm}: approach {label}")
        rec, held = self.sim.close_gripper(arm, self.close_value(arm, grasp), obj, grasp.T_object_tool,
                                           f"{arm}: close the gripper on {label}")
        self.log.add("execute", f"{arm}: close the gripper on {label}", rec.wall_time, sim_seconds=rec.sim_time,
                     ok=held["held"], held=held["held"], tool_error_m=round(held["position_error_m"], 5),
                     tool_error_rad=round(held["rotation_error_rad"], 5))
        self.sync()
        if not held["held"]:
            raise _Abort("grasp_missed", f"the gripper closed {held['position_error_m'] * 1000:.1f} mm / "
                                         f"{math.degrees(held['rotation_error_rad']):.2f} deg away from the grasp of {label}")
        self.planner.remove_object(obj)
        lift, height = None, cfg.lift
        for height in (cfg.lift, cfg.lift / 2):   # at the edge of the workspace: half as high
            T_lift = self.sim.T_world_tool(arm, truth=False)
            T_lift[2, 3] += height
            try:
                lift = self.plan_arm(arm, T_lift, f"{arm}: lift {label} by {height * 100:.0f} cm (arm_motion, tool-pose goal)",
                                     carrying=self.sim.attached[arm])
                break
            except PlanningFailed as exc:
                if exc.reason != "no_ik" or height != cfg.lift:
                    raise
        self.execute_arm(lift, f"{arm}: lift {label} by {height * 100:.0f} cm")

    def place(self, arm: str, obj: str, T_world_goal, label: str = "", retreat: bool = True,
              release_height: float = 0.0) -> None:
        """Carry the held object above ``T_world_goal``, lower it to ``release_height`` m above it,
        open (it comes to rest on its support), withdraw."""
        label = label or obj
        cfg = self.config
        att = self.sim.attached.get(arm)
        if att is None or att.object != obj:
            raise InvalidInput(f"{arm} does not hold {obj!r}")
        T_place = np.asarray(T_world_goal, dtype=float) @ att.T_object_tool
        T_place[2, 3] += release_height
        T_above = T_place.copy()
        T_above[2, 3] += cfg.lift
        carry = self.plan_arm(arm, T_above, f"{arm}: carry {label} above its place (arm_motion, tool-pose goal, held)",
                              carrying=att, held=True)
        self.execute_arm(carry, f"{arm}: carry {label} above its place")
        lower = self.plan_arm(arm, T_place, f"{arm}: lower {label} (arm_motion, tool-pose goal)", carrying=att)
        self.execute_arm(lower, f"{arm}: lower {label} onto its place")
        g = self.grippers[arm]
        self.open_gripper(arm, g.open_value, f"{arm}: open the gripper, release {label}")
        if retreat:
            T_back = self.sim.T_world_tool(arm, truth=False)
            T_back[2, 3] += cfg.lift
            up = self.plan_arm(arm, T_back, f"{arm}: withdraw from {label} (arm_motion, tool-pose goal)", touching=obj)
            self.execute_arm(up, f"{arm}: withdraw from {label}")

    def tuck(self, arm: str, name: str | None = None, carrying=None) -> None:
        """Move ``arm`` to its rest configuration (tucked for driving, or home)."""
        q_tuck = self.q_rest[list(self.robot.manipulator(arm).indices)]
        here = self.sim.q_measured[list(self.robot.manipulator(arm).indices)]
        if np.linalg.norm(here - q_tuck) < 0.03:   # there, within the tracking error (and the time
            return                                   # parameterisation refuses paths under 0.02 rad)
        plan = self.plan_arm(arm, q_tuck, name or f"{arm}: tuck (arm_motion, joint goal)", carrying=carrying)
        self.execute_arm(plan, name or f"{arm}: tuck")

    # ----- the end -----------------------------------------------------------------------------
    def object_result(self, name: str, T_goal) -> dict:
        T = self.sim.object_pose(name)
        dp, dr = pose_error(T, T_goal)
        tol = self.config.position_tolerance
        if tol is None:
            tol = 0.03 if self.name == "mobile" and not self.config.localize_on_arrival else 0.02
        ok = dp <= tol and dr <= self.config.rotation_tolerance
        held_by = next((a for a, att in self.sim.attached.items() if att.object == name), None)
        # what the final pose follows from, for an independent re-check by FK
        if held_by is not None:
            src = {"held_by": held_by, "q_true": self.sim.q_true, "base_true": self.sim.pose_true,
                   "T_object_tool": self.sim.attached[held_by].T_object_tool, "settle_dz": 0.0}
        elif name in self.sim.releases:
            src = dict(self.sim.releases[name])
        else:
            src = {}
        src = {k: (np.asarray(v).round(9).tolist() if isinstance(v, np.ndarray) else v) for k, v in src.items()}
        return {"from_joint_states": src, "final": pose_of(T), "goal": pose_of(T_goal), "position_error_m": round(dp, 6),
                "rotation_error_rad": round(dr, 6), "position_tolerance_m": tol,
                "rotation_tolerance_rad": self.config.rotation_tolerance, "held_by": held_by, "ok": bool(ok)}

    def report(self, success: bool, reason: str, objects: dict, extra: dict | None = None) -> ScenarioReport:
        plans = self.log.planning_times()
        secs = [p["seconds"] for p in plans]
        planning = {"queries": len(plans), "total_s": round(sum(secs), 4),
                    "median_s": round(statistics.median(secs), 4) if secs else 0.0,
                    "max_s": round(max(secs), 4) if secs else 0.0, "per_query": plans}
        execution = {"sim_time_s": round(self.sim.sim_time, 3), "wall_time_s": round(self.sim.wall_time, 3),
                     "real_time_factor": round(self.sim.sim_time / self.sim.wall_time, 2) if self.sim.wall_time else None,
                     "cycle_time_s": self.config.execution.cycle_time, "executions": len(self.sim.records)}
        base = {"measured": [round(float(v), 5) for v in self.sim.pose_measured],
                "true": [round(float(v), 5) for v in self.sim.pose_true],
                "q_true_final": self.sim.q_true.round(9).tolist(), "joint_names": list(self.sim.names),
                "odometry_error_m": round(float(np.hypot(*(self.sim.pose_measured[:2] - self.sim.pose_true[:2]))), 6)}
        dbs = {}
        if self.planner.db_dir is not None:
            dbs = {"db_dir": str(self.planner.db_dir),
                   "stores": sorted(p.name for p in self.planner.db_dir.glob("*.h5"))}
        rep = ScenarioReport(self.name, int(self.config.seed), bool(success), reason, list(self.log.steps), planning,
                             execution, self.sim.tracking_summary(), objects, base, dbs, list(self.snapshots),
                             round(time.perf_counter() - self.t0, 3), extra or {})
        if self.out_dir is not None:
            rep.write(self.out_dir / "report.json")
        return rep

    def close(self) -> None:
        self.sim.close()


def _jitter(scene, name: str, rng, config: ScenarioConfig):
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


def _finish(run: _Run, objects_goals: dict, failure: _Abort | None, extra=None) -> ScenarioReport:
    objects = {n: run.object_result(n, T) for n, T in objects_goals.items()}
    if failure is None:
        bad = [n for n, o in objects.items() if not o["ok"]]
        success = not bad
        reason = "" if success else "object_not_at_goal: " + ", ".join(bad)
    else:
        success, reason = False, f"{failure.reason}: {failure}"
    rep = run.report(success, reason, objects, extra)
    if run.config.verbose:
        for line in rep.summary_lines():
            run.log.note(line)
    return rep


def _scene_for(name: str, scene):
    from cocoa_db.scene import load_scene

    return load_scene(SCENES[name] if scene is None else scene)


# ------------------------------------------------------------------------------------------------
# Scenario 1: reaching to a shelf and grasping an object (Algorithm 2)
# ------------------------------------------------------------------------------------------------
def run_shelf(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
              obj: str = "can", arm: str = "left_arm", log: StepLog | None = None) -> ScenarioReport:
    """Scenario 1 (Algorithm 2): the base fixed, grasp ``obj`` on the high shelf board with ``arm``.

    The torso rises from its lowest to its highest setting in steps until the grasp query finds
    collision-free grasps with an IK solution; then, best grasp first, the reach to its pregrasp
    is planned (the next grasp when it cannot be) and executed, the gripper approaches and closes,
    and the object is lifted by ``lift``. Success: the object, riding with the tool by FK of the
    controller's final joint states, is ``lift`` above where it lay.
    """
    sc = _scene_for("shelf", scene)
    rng = np.random.default_rng(config.seed)
    if config.seed != 0:
        sc = _jitter(sc, obj, rng, config)
    run = _Run("shelf", robot, db_dir, sc, config, out_dir, log, rest="home")
    T_start = run.sim.objects[sc.object(obj).name][1].copy()
    T_goal = T_start.copy()
    T_goal[2, 3] += config.lift
    failure = None
    chosen = None
    try:
        run.snap(f"start: the {obj} on the shelf", focus=T_start[:2, 3], highlight=obj)
        robot_ = run.robot
        lo, hi = 0.0, 0.0
        if run.torso_joint is not None:
            k = robot_.active_joint_names.index(run.torso_joint)
            lo, hi = float(robot_.lower[k]), float(robot_.upper[k])
        heights = np.linspace(lo, hi, 5) if hi > lo else [lo]
        result = None
        for h in heights:                       # the lowest torso setting with a valid grasp
            q = None
            if run.torso_joint is not None:
                q = run.planner.q.copy()
                q[robot_.active_joint_names.index(run.torso_joint)] = h
                if run.planner.full_checker().in_collision(q, run.planner.T_world_base):
                    run.check(f"torso at {h:.2f} m: robot in collision", False)
                    continue
            try:
                result = run.query(f"grasps of the {obj} ({arm}, torso {h:.2f} m)", run.planner.grasps, obj, arm=arm, q=q)
            except PlanningFailed:
                continue
            run.move_torso(h, f"torso to {h:.2f} m")
            break
        if result is None:
            raise _Abort("no_grasp", f"no collision-free grasp with an IK solution of the {obj} at any torso height")
        # Algorithm 2: while validgrasp != None: if IkSolution (and a reach): grasp, else the next grasp
        result = run.query(f"grasps of the {obj} ({arm})", run.planner.grasps, obj, arm=arm)
        run.check(f"{len(result)} valid grasps of the {obj}", True, rejected=result.rejected,
                  note=f"best: grasp {result.best.index} (robustness {result.best.robustness:.2f})")
        run.snap(f"feasible grasp {result.best.index} chosen (collision-free, IK solution)", focus=T_start[:2, 3],
                 highlight=obj)
        run.open_gripper(arm, result.best.preshape, f"{arm}: open the gripper to {result.best.preshape:.2f} rad")
        reach = None
        for g in result:
            try:
                reach = run.plan_arm(arm, g.q_pregrasp_arm, f"{arm}: reach the pregrasp of grasp {g.index} (arm_motion)")
            except PlanningFailed as exc:
                run.check(f"grasp {g.index}: no reach ({exc.reason}); next grasp", False)
                continue
            chosen = g
            break
        if chosen is None:
            raise _Abort("no_reach", f"no valid grasp of the {obj} has a plannable reach: abort manipulation")
        run.pick(arm, obj, chosen, f"the {obj}", reach=reach)
        run.snap(f"the {obj} grasped and lifted", focus=T_start[:2, 3], highlight=obj)
    except (_Abort, CocoaError) as exc:
        failure = _as_abort(exc)
    finally:
        run.close()
    extra = {"grasp": None if chosen is None else chosen.summary()}
    return _finish(run, {obj: T_goal}, failure, extra)


# ------------------------------------------------------------------------------------------------
# Scenario 2: rearrangement of five mugs on a table (Algorithm 3)
# ------------------------------------------------------------------------------------------------
def place_mugs(scene, rng, names=None, *, margin: float = 0.07, spacing: float = 0.13, region=None,
               tries: int = 2000):
    """Put the scene's mugs at random on the table: positions uniform in ``region``
    ``[[x0, x1], [y0, y1]]`` (default: the table's top without a ``margin`` and without the row of
    goals), at least ``spacing`` m apart and from every goal, yaw uniform. Returns the new scene."""
    from cocoa_db.scene import rpy_transform  # noqa: F401

    names = [o.name for o in scene.objects if o.kind == "mug"] if names is None else list(names)
    surf = scene.surface("table")
    c = surf.T_world_surface[:2, 3]
    L, W = surf.size
    goals = np.array([scene.targets[n][:2, 3] for n in names if n in scene.targets]).reshape(-1, 2)
    if region is None:
        x0 = c[0] - L / 2 + margin
        if len(goals):
            x0 = max(x0, float(goals[:, 0].max()) + spacing)
        region = [[x0, c[0] + L / 2 - margin - 0.2], [c[1] - W / 2 + margin + 0.15, c[1] + W / 2 - margin - 0.15]]
    region = np.asarray(region, dtype=float)
    placed = []
    out = scene
    for n in names:
        for _ in range(tries):
            xy = rng.uniform(region[:, 0], region[:, 1])
            if all(np.hypot(*(xy - p)) >= spacing for p in placed) and all(np.hypot(*(xy - g)) >= spacing for g in goals):
                break
        else:
            raise InvalidInput(f"cannot place {len(names)} mugs {spacing} m apart in region {region.tolist()}")
        placed.append(xy)
        out = out.with_object_pose(n, scene.resting_pose("table", scene.object(n).kind, xy, float(rng.uniform(-math.pi, math.pi))))
    return out


def run_mugs(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
             arrange: bool = True, log: StepLog | None = None) -> ScenarioReport:
    """Scenario 2 (Algorithm 3): five mugs at random (seeded) on the table go to their goals.

    Pre-check: for each mug and arm, the grasps valid where the mug stands and the grasps valid
    at its goal (the same grasp must serve both: the mug does not move in the hand). Then, mugs in
    random order: the left arm takes every mug it can take to its goal; then the right arm; a mug
    that neither can take directly goes through an intermediate spot on the table that the arm
    that can pick it can place it on, and the other arm can take it from to the goal. The checks
    are re-run before each move, since every move changes the table. ``arrange=False`` keeps the
    mugs where ``scene`` has them.
    """
    sc = _scene_for("mugs", scene)
    rng = np.random.default_rng(config.seed)
    mugs = [o.name for o in sc.objects if o.kind == "mug"]
    missing = [m for m in mugs if m not in sc.targets]
    if missing:
        raise InvalidInput(f"scene {sc.name!r}: every mug needs a target, these have none: {missing}")
    if arrange:
        sc = place_mugs(sc, rng, mugs)
    order = [mugs[i] for i in rng.permutation(len(mugs))]
    run = _Run("mugs", robot, db_dir, sc, config, out_dir, log, rest="home")
    goals = {n: sc.targets[n] for n in mugs}
    run.goals = {n: ("mug", T) for n, T in goals.items()}
    arms = [a for a in ("left_arm", "right_arm") if a in run.robot.manipulator_names]
    moves = []
    feas = {}
    failure = None
    try:
        run.snap("five mugs placed at random; goals dashed", focus=(0.85, 0.0))
        feas = _mug_precheck(run, order, goals, arms)
        run.snap("pre-check: which arm can take which mug to its goal (L: left, R: right, -: neither)",
                 focus=(0.85, 0.0), labels={m: "+".join(a[0].upper() for a, v in d.items() if v["direct"]) or "-"
                                            for m, d in feas.items()})
        pending = list(order)
        for arm in arms:
            _rest_others(run, arm)
            for m in list(pending):
                pair = _direct(run, m, goals[m], arm)
                if pair is None:
                    continue
                _move_mug(run, arm, m, pair[0], goals[m], f"{m} ({arm.split('_')[0]} arm)")
                moves.append({"mug": m, "arm": arm, "via": None})
                pending.remove(m)
                run.snap(f"{m} placed by the {arm.split('_')[0]} arm", focus=(0.85, 0.0), highlight=m)
        for m in list(pending):
            for a in arms:
                run.tuck(a, f"{a}: back to its rest configuration")
            route = _handover(run, m, goals[m], arms)
            if route is None:
                raise _Abort("unreachable", f"{m}: no arm takes it to its goal, directly or through an intermediate spot")
            first, spot, second = route
            g1, T_spot = spot
            _move_mug(run, first, m, g1, T_spot, f"{m} to the intermediate spot ({first.split('_')[0]} arm)")
            run.snap(f"{m} at the intermediate spot (handover {first.split('_')[0]} -> {second.split('_')[0]})",
                     focus=(0.85, 0.0), highlight=m)
            _rest_others(run, second)
            pair = _direct(run, m, goals[m], second)
            if pair is None:
                raise _Abort("handover_failed", f"{m}: the {second} cannot take it from the intermediate spot after all")
            _move_mug(run, second, m, pair[0], goals[m], f"{m} ({second.split('_')[0]} arm, assisting)")
            moves.append({"mug": m, "arm": second, "via": {"arm": first, "spot": pose_of(T_spot)}})
            pending.remove(m)
            run.snap(f"{m} placed by the {second.split('_')[0]} arm after the handover", focus=(0.85, 0.0), highlight=m)
        for a in arms:
            run.tuck(a, f"{a}: back to its rest configuration")
        run.snap("all mugs at their goals", focus=(0.85, 0.0))
    except (_Abort, CocoaError) as exc:
        failure = _as_abort(exc)
    finally:
        run.close()
    extra = {"order": order, "moves": moves,
             "initial": {n: pose_of(sc.object(n).T_world_object) for n in mugs},
             "precheck": feas}
    return _finish(run, goals, failure, extra)


_MUG_GRASPS = 12   # valid grasps collected per mug and arm (pick and place must share one)


def _valid_grasps(run: _Run, m: str, arm: str, T_at=None, label: str = ""):
    """Valid grasps of mug ``m`` by ``arm`` (dict index -> Grasp) where it stands, or as if it stood
    at ``T_at``."""
    cfg = replace(run.planner.grasp_config, max_grasps=_MUG_GRASPS)
    sc = run.planner.scene
    key = (m, arm, None if T_at is None else np.round(T_at, 4).tobytes(), np.round(run.planner.q, 3).tobytes(),
           tuple((o.name, np.round(o.T_world_object, 4).tobytes()) for o in sc.objects),
           np.round(run.planner.base_pose, 4).tobytes())
    if key in run.grasp_cache:   # nothing has changed since the same query
        return run.grasp_cache[key]
    moved = T_at is not None
    if moved:
        T_here = run.planner.scene.object(m).T_world_object
        run.planner.move_object(m, T_at)
    try:
        res = run.query(label or f"grasps of {m} ({arm})", run.planner.grasps, m, arm=arm, config=cfg)
        out = {g.index: g for g in res}
    except PlanningFailed:
        out = {}
    finally:
        if moved:
            run.planner.move_object(m, T_here)
    run.grasp_cache[key] = out
    return out


def _direct(run: _Run, m: str, T_goal, arm: str):
    """A grasp with which ``arm`` can pick ``m`` where it is and set it down at ``T_goal``:
    ``(pick Grasp, place Grasp)`` or None."""
    pick = _valid_grasps(run, m, arm, label=f"grasps of {m} where it stands ({arm})")
    if not pick:
        return None
    place = _valid_grasps(run, m, arm, T_goal, label=f"grasps of {m} at its goal ({arm})")
    for i in (i for i in pick if i in place):
        if _lift_and_carry_reachable(run, arm, pick[i], place[i]):
            return pick[i], place[i]
    return None


def _lift_and_carry_reachable(run: _Run, arm: str, g_pick, g_place) -> bool:
    """The tool ``lift`` (and 15 mm more) above the pick and above the place has a collision-free
    IK solution (the rest of the robot as it is now)."""
    q, T_base = run.planner.q, run.planner.T_world_base
    for T in (g_pick.T_world_tool, g_place.T_world_tool):
        for extra in (0.0, 0.015):   # and a little higher: the real tool is a few mm off the plan
            T_up = np.asarray(T, dtype=float).copy()
            T_up[2, 3] += run.config.lift + extra
            if not _has_free_ik(run, arm, T_up, q, T_base):
                return False
    return True


def _mug_precheck(run: _Run, order, goals, arms) -> dict:
    out = {}
    for m in order:
        out[m] = {}
        for arm in arms:
            pick = _valid_grasps(run, m, arm, label=f"pre-check: grasps of {m} where it stands ({arm})")
            place = _valid_grasps(run, m, arm, goals[m], label=f"pre-check: grasps of {m} at its goal ({arm})")
            out[m][arm] = {"pick": len(pick), "place": len(place), "direct": bool(set(pick) & set(place))}
        run.check(f"pre-check {m}: " + ", ".join(f"{a.split('_')[0]} {'direct' if v['direct'] else ('pick only' if v['pick'] else ('place only' if v['place'] else 'no'))}"
                                                 for a, v in out[m].items()), True)
    return out


def _handover(run: _Run, m: str, T_goal, arms):
    """``(first arm, (its pick Grasp, T_spot), second arm)``: an intermediate spot on the table
    where ``first`` can set ``m`` down and ``second`` can take it from to ``T_goal``."""
    sc = run.planner.scene
    surf = sc.surface("table")
    others = [o.T_world_object[:2, 3] for o in sc.objects if o.name != m]
    goals_xy = [T[:2, 3] for n, (k, T) in run.goals.items() if n != m]
    c = surf.T_world_surface[:2, 3]
    L = surf.size[0]
    # candidate spots between the arms, nearest the robot's centre line first
    xs = np.arange(c[0] - L / 2 + 0.15, c[0] + L / 2 - 0.15, 0.05)
    ys = np.arange(-0.3, 0.301, 0.05)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    spots = np.c_[X.ravel(), Y.ravel()]
    spots = spots[np.argsort(np.abs(spots[:, 1]) + 0.3 * np.abs(spots[:, 0] - (c[0] - L / 4)), kind="stable")]
    spots = [s for s in spots if all(np.hypot(*(s - p)) >= 0.13 for p in others + goals_xy)]
    yaw0 = math.atan2(T_goal[1, 0], T_goal[0, 0])
    for first in arms:
        pick = _valid_grasps(run, m, first, label=f"handover: grasps of {m} where it stands ({first})")
        if not pick:
            continue
        for second in arms:
            if second == first:
                continue
            goal_grasps = _valid_grasps(run, m, second, T_goal, label=f"handover: grasps of {m} at its goal ({second})")
            if not goal_grasps:
                continue
            for s in spots[:12]:
                for yaw in (yaw0, yaw0 + math.pi / 2, yaw0 - math.pi / 2):
                    T_spot = sc.resting_pose("table", "mug", s, yaw)
                    put = _valid_grasps(run, m, first, T_spot, label=f"handover: {first} at spot ({s[0]:.2f}, {s[1]:.2f})")
                    common1 = [i for i in pick if i in put and _lift_and_carry_reachable(run, first, pick[i], put[i])]
                    if not common1:
                        continue
                    take = _valid_grasps(run, m, second, T_spot, label=f"handover: {second} at spot ({s[0]:.2f}, {s[1]:.2f})")
                    if any(i in goal_grasps and _lift_and_carry_reachable(run, second, take[i], goal_grasps[i]) for i in take):
                        run.check(f"{m}: intermediate spot ({s[0]:.2f}, {s[1]:.2f}) reached by both arms", True)
                        return first, (pick[common1[0]], T_spot), second
    return None


def _rest_others(run: _Run, arm: str) -> None:
    """Every arm but ``arm`` back to its rest configuration, out of the way."""
    for other in run.robot.manipulator_names:
        if other != arm and other in run.grippers:
            run.tuck(other, f"{other}: back to its rest configuration, out of the way")


def _move_mug(run: _Run, arm: str, m: str, g_pick, T_goal, label: str) -> None:
    """Pick ``m`` with ``g_pick``, set it down at ``T_goal``, withdraw. The other arm goes back to
    rest first if it is out (this arm stays out: its next reach starts above the table)."""
    _rest_others(run, arm)
    run.pick(arm, m, g_pick, label)
    run.place(arm, m, T_goal, label)


# ------------------------------------------------------------------------------------------------
# Scenario 3: mobile manipulation (set the table)
# ------------------------------------------------------------------------------------------------
def run_mobile(db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), *, robot=None, scene=None,
               obj: str = "knife", arm: str = "left_arm", log: StepLog | None = None) -> ScenarioReport:
    """Scenario 3: fetch the ``obj`` (knife) from the shelf and place it at its goal on the table.

    Base pose for the grasp from the inverse reachability database (verified: footprint, IK,
    collisions), a collision-free navigation plan (OMPL RRTConnect), drive there (turns in place
    and straight drives, on the 8 base axes); torso up; the valid grasps at the pose the odometry
    gives (Algorithm 2), the first one that can also set the knife down at its goal (gripper clear
    there, a verified base pose for it); reach, approach, close, lift; fold the arm with the knife
    over the base; torso to the second placement's height; navigate with a footprint that holds
    the robot and the knife; carry above the goal, lower, release, withdraw, tuck. Success: the knife where the gripper released it (FK of the true joint states at the
    true base pose) within the tolerances of its goal.
    """
    sc = _scene_for("mobile", scene)
    rng = np.random.default_rng(config.seed)
    if config.seed != 0:
        sc = _jitter(sc, obj, rng, config)
    o = sc.object(obj)
    if o.name not in sc.targets:
        raise InvalidInput(f"scene {sc.name!r} has no target for {o.name!r}: the mobile scenario needs one")
    T_goal = sc.targets[o.name]
    run = _Run("mobile", robot, db_dir, sc, config, out_dir, log)
    run.goals = {o.name: (o.kind, T_goal)}
    failure = None
    extra = {}
    try:
        T_obj = run.sim.objects[o.name][1]
        run.snap(f"start: the {obj} is on the shelf, its place on the table dashed", focus=T_obj[:2, 3], highlight=obj)
        # 1. a base pose to grasp the knife (inverse reachability), and the way there
        places = run.query(f"base poses to grasp the {obj} (inverse reachability)", run.planner.base_poses, o.name, arm=arm)
        nav, placement = _navigate_to_first(run, places, f"the {obj} on the shelf")
        extra["grasp_placement"] = placement.summary()
        extra["navigation_1"] = nav.summary()
        run.base_path = nav.poses(0.05)[:, :2]
        run.snap(f"navigation plan to the {obj} (RRTConnect, {nav.length:.1f} m)", focus=T_obj[:2, 3], highlight=obj)
        _drive(run, nav, "drive to the shelf")
        arrived = float(np.hypot(*(run.sim.pose_true[:2] - np.asarray(placement.base_pose[:2]))))
        run.check(f"arrived {arrived * 1000:.1f} mm from the planned base pose (odometry error "
                  f"{np.hypot(*(run.sim.pose_measured[:2] - run.sim.pose_true[:2])) * 1000:.1f} mm)", True)
        run.localize(f"the {obj} on the shelf")
        run.snap(f"at the shelf (estimate {run.sim.pose_measured[0]:.2f}, {run.sim.pose_measured[1]:.2f})",
                 focus=T_obj[:2, 3], highlight=obj)
        # 2. grasp (Algorithm 2) at the pose the robot believes it is at, with a grasp that can
        #    also set the knife down at its goal (the knife does not move in the hand)
        run.move_torso(placement.torso, f"torso to {placement.torso:.3f} m")
        grasps = run.query(f"grasps of the {obj} ({arm})", run.planner.grasps, o.name, arm=arm,
                           config=replace(run.planner.grasp_config, max_grasps=20))
        chosen, places2 = None, None
        release = None
        for g in grasps:
            h = _release_height(run, arm, o.name, g, T_goal)
            if h is None:
                run.check(f"grasp {g.index}: the gripper would hit the table at the goal; next grasp", False)
                continue
            T_tool_goal = T_goal @ g.T_object_tool
            T_tool_goal[2, 3] += h
            try:
                places2 = run.query(f"base poses to set the {obj} down with grasp {g.index} (inverse reachability)",
                                    run.planner.base_poses, T_tool_goal, arm=arm)
            except PlanningFailed as exc:
                run.check(f"grasp {g.index}: no base pose to set the {obj} down ({exc.reason}); next grasp", False)
                continue
            try:
                run.pick(arm, o.name, g, f"the {obj}")
            except PlanningFailed as exc:
                if o.name in run.sim.objects and arm not in run.sim.attached:
                    run.check(f"grasp {g.index}: {exc.reason}; next grasp", False)
                    continue
                raise
            chosen, release = g, h
            break
        if chosen is None:
            raise _Abort("no_grasp", f"no grasp of the {obj} could be executed and set down at its goal")
        run.check(f"grasp {chosen.index}: released {release * 1000:.1f} mm above its goal", True)
        extra["grasp"] = chosen.summary()
        run.snap(f"the {obj} grasped", focus=T_obj[:2, 3], highlight=obj)
        att = run.sim.attached[arm]
        _fold(run, arm, att)
        # 3. the base pose to set the knife down, and the way there
        T_tool_goal = T_goal @ att.T_object_tool
        T_tool_goal[2, 3] += release
        nav2, placement2 = _navigate_to_first(run, places2, f"the {obj}'s place on the table", above=T_tool_goal,
                                              arm=arm, carrying=att)
        extra["place_placement"] = placement2.summary()
        extra["navigation_2"] = nav2.summary()
        run.base_path = nav2.poses(0.05)[:, :2]
        run.snap(f"navigation plan to the table ({nav2.length:.1f} m)", focus=T_goal[:2, 3], highlight=obj)
        _drive(run, nav2, "drive to the table")
        run.localize(f"the {obj}'s place on the table")
        # 4. place
        run.move_torso(placement2.torso, f"torso to {placement2.torso:.3f} m")
        run.place(arm, o.name, T_goal, f"the {obj}", release_height=release)
        run.carry_footprint = run.carry_checker = None
        run.snap(f"the {obj} placed on the table", focus=T_goal[:2, 3], highlight=obj)
        run.tuck(arm, f"{arm}: tuck")
        run.snap("done: the table is set", focus=T_goal[:2, 3], highlight=obj)
    except (_Abort, CocoaError) as exc:
        failure = _as_abort(exc)
    finally:
        run.close()
    return _finish(run, {o.name: T_goal}, failure, extra)


def _navigate_to_first(run: _Run, places, what: str, *, above=None, arm=None, carrying=None):
    """The first placement (best first) with a navigation plan (and, with ``above``, a
    collision-free IK solution for the tool ``lift`` above that pose, where the object is carried
    to): ``(NavigationPlan, BasePlacement)``."""
    last = None
    for k, p in enumerate(_by_torso(run, places)):
        if above is not None:
            T_above = np.asarray(above, dtype=float).copy()
            T_above[2, 3] += run.config.lift
            q = run.planner.q_navigation.copy()
            if run.torso_joint is not None:
                q[run.robot.active_joint_names.index(run.torso_joint)] = p.torso
            if not _has_free_ik(run, arm, T_above, q, p.T_world_base):
                run.check(f"placement {k}: the carry pose above the goal has no collision-free IK; next", False)
                continue
        if carrying is not None:
            # the torso goes to the placement's height before driving (it is slow: one move, not two),
            # and the footprint that navigation checks holds the robot as it is and the object
            run.move_torso(p.torso, f"torso to {p.torso:.3f} m (for placement {k})")
            _carry_footprint(run, carrying)
        try:
            nav = _navigate(run, None, p.base_pose, run.next_seed(), f"navigate to {what} (placement {k})")
        except PlanningFailed as exc:
            last = exc
            continue
        return nav, p
    raise last or _Abort("no_placement", f"no verified base placement for {what} can be reached")


def _by_torso(run: _Run, places, keep: float = 0.5) -> list:
    """The verified placements, those scoring at least ``keep`` x the best first, in order of the
    torso travel they need (CoCoA's torso moves at 15 mm/s: 27 s for its stroke), then the rest."""
    ps = list(places)
    if run.torso_joint is None or not ps:
        return ps
    here = float(run.planner.q[run.robot.active_joint_names.index(run.torso_joint)])
    best = max(p.score for p in ps)
    good = [p for p in ps if p.score >= keep * best]
    return sorted(good, key=lambda p: abs(p.torso - here)) + [p for p in ps if p.score < keep * best]


def drive_waypoints(checker, waypoints, max_depth: int = 3) -> np.ndarray:
    """Waypoints ``(M, 3)`` ``[x, y, yaw]`` for the base drive from a navigation plan's
    ``waypoints (K, 3)``.

    The wheel odometry drifts where the base turns while it drives and where it translates with
    its steering turned in one direction (the steering's backlash and belt deflection are
    invisible to its motor encoder: docs/base_control.md), about 1 % of the distance; turns in
    place and straight drives drift about ten times less. So each planned segment is driven,
    where the navigation ``checker`` (a :class:`~cocoa_db.query.navigation.FootprintChecker`)
    certifies it, as: turn in place to face the direction of travel (forwards or backwards,
    whichever turns less), drive straight ahead, turn to the final heading - for the segment, or
    else for its halves (points of the certified straight motion), down to ``max_depth``
    halvings; else turn in place, then translate (or translate, then turn), for the segment or
    its halves; else the segment as planned.
    """
    W = np.asarray(waypoints, dtype=float)
    rows = [W[0]]

    def valid(*pts):
        return all(checker.segment_valid(p, q) for p, q in zip(pts[:-1], pts[1:]))

    def ahead(a, b, depth):
        """Face travel, drive ahead, turn: for the segment or (recursively) its halves; None if not."""
        d = b[:2] - a[:2]
        if np.hypot(*d) < 1e-3:
            return [b] if valid(a, b) else None
        h = math.atan2(d[1], d[0])
        h = min((h + k * math.pi for k in range(-2, 3)), key=lambda v: abs(v - a[2]))
        p1, p2 = np.array([a[0], a[1], h]), np.array([b[0], b[1], h])
        if valid(a, p1, p2, b):
            return [p1, p2, b]
        if depth < max_depth:
            m = (a + b) / 2   # on the certified straight motion (yaw interpolated, unwrapped)
            first = ahead(a, m, depth + 1)
            second = ahead(m, b, depth + 1) if first is not None else None
            if second is not None:
                return first + second
        return None

    def piece(a, b, depth):
        d = b[:2] - a[:2]
        if np.hypot(*d) < 1e-3:
            return [b]
        turn_first, move_first = np.array([a[0], a[1], b[2]]), np.array([b[0], b[1], a[2]])
        if valid(a, turn_first, b):
            return [turn_first, b]
        if valid(a, move_first, b):
            return [move_first, b]
        if depth < max_depth:
            m = (a + b) / 2
            return piece(a, m, depth + 1) + piece(m, b, depth + 1)
        return [b]

    for k in range(1, len(W)):
        a, b = rows[-1], W[k]
        rows += ahead(a, b, 0) or piece(a, b, 0)
    out = [np.asarray(rows[0], dtype=float)]
    for r in rows[1:]:
        r = np.asarray(r, dtype=float)
        if np.abs(r - out[-1]).max() <= 1e-9:
            continue
        # two turns in place in a row: one turn, where that is clear
        if (len(out) >= 2 and np.hypot(*(r[:2] - out[-1][:2])) < 1e-9 and np.hypot(*(out[-1][:2] - out[-2][:2])) < 1e-9
                and checker.segment_valid(out[-2], r)):
            out[-1] = r
            continue
        out.append(r)
    return np.array(out)


def _drive(run: _Run, nav, what: str) -> None:
    checker = run.carry_checker if run.carry_footprint is not None else run.planner.footprint_checker()[0]
    wp = drive_waypoints(checker, nav.waypoints)
    rec = run.sim.drive_base(wp, what)
    run.log.add("execute", f"{what} ({len(wp) - 1} segments: turns in place and straight drives ahead, 8 base axes)",
                rec.wall_time, sim_seconds=rec.sim_time, pose_measured=run.sim.pose_measured.round(4),
                pose_true=run.sim.pose_true.round(4))
    run.sync()


def _has_free_ik(run: _Run, arm: str, T_world_tool, q, T_world_base) -> bool:
    a = run.robot.manipulator(arm)
    T_world_mount = T_world_base @ run.robot.frame_poses(q, [a.base_frame])[0]
    from cocoa_db.spatial import invert_transforms

    sols = run.planner.ik_solver(a).solve((invert_transforms(T_world_mount) @ T_world_tool)[None]).solutions(0)
    if len(sols) == 0:
        return False
    ch = run.planner.arm_checker(a, q, T_world_base)
    return any(not ch.in_collision(s) for s in sols)


def _release_height(run: _Run, arm: str, obj: str, grasp, T_goal, step: float = 0.0025, margin: float = 0.005):
    """The height (m) above ``T_goal`` at which ``grasp`` lets ``obj`` go: the lowest multiple of
    ``step`` where the gripper closed on it and opened to release it, and then withdrawn straight
    up by ``lift``, is clear of the scene, plus ``margin`` (the tracking and odometry errors), at
    most ``max_drop``; None if there is none."""
    T_place = np.asarray(T_goal, dtype=float) @ grasp.T_object_tool
    closed = run.planner.gripper_checker(arm, run.close_value(arm, grasp), obj)
    opened = run.planner.gripper_checker(arm, run.grippers[arm].open_value, obj)
    for h in np.arange(0.0, run.config.max_drop + 1e-9, step):
        T = T_place.copy()
        T[2, 3] += h
        if closed.in_collision(T) or opened.in_collision(T):
            continue
        clear = True
        for dz in np.linspace(0.0, run.config.lift, 5)[1:]:
            Tu = T.copy()
            Tu[2, 3] += dz
            if opened.in_collision(Tu):
                clear = False
                break
        if clear:
            return float(min(h + margin, run.config.max_drop))
    return None


def _fold(run: _Run, arm: str, att) -> None:
    """Fold ``arm`` with the object over the base, for driving."""
    from cocoa_db.query.scenario_exec import find_carry_configuration

    grip = run.grippers.get(arm)
    t = time.perf_counter()
    base_box = run.planner.footprint.boxes[int(np.argmin(run.planner.footprint.boxes[:, 1, 2]))]
    a = run.robot.manipulator(arm)
    carry = find_carry_configuration(run.robot, arm, att, run.planner.q_navigation, base_box,
                                     centres=(run.planner.q[list(a.indices)],), seed=run.next_seed(),
                                     gripper_links=grip.link_names if grip else ())
    run.log.add("plan", f"a configuration to drive with the {att.object}: over the base, no contact",
                time.perf_counter() - t, ok=carry is not None,
                **({} if carry is None else {"distance_rad": round(carry.distance, 3), "tried": carry.tried}))
    if carry is None:
        raise _Abort("no_carry_configuration", f"no arm configuration holds the {att.object} over the base")
    plan = run.plan_arm(arm, carry.q_arm, f"{arm}: fold with the {att.object} (arm_motion, joint goal, held)",
                        carrying=att, held=True)
    run.execute_arm(plan, f"{arm}: fold with the {att.object}")


def _carry_footprint(run: _Run, att) -> None:
    """``run.carry_footprint``: the navigation footprint of the robot as it is (measured) with the
    object it holds."""
    from cocoa_db.query.scenario_exec import carrying_footprint
    from cocoa_db.spatial import invert_transforms

    T_base_object = invert_transforms(run.sim.T_world_base(truth=False)) @ run.sim.object_pose(att.object)
    run.carry_footprint = carrying_footprint(run.robot, run.planner.q, att.kind, T_base_object, run.planner.footprint)
    b = run.carry_footprint.boxes
    run.check(f"navigation footprint with the {att.object}: {b[:, 1, 0].max() - b[:, 0, 0].min():.2f} x "
              f"{b[:, 1, 1].max() - b[:, 0, 1].min():.2f} x {b[:, 1, 2].max():.2f} m, radius "
              f"{run.carry_footprint.radius:.3f} m", True)


def _navigate(run: _Run, start, goal, seed: int, name: str):
    """A navigation plan: the planner's query, or with an object in the hand the same planner on
    the footprint that contains it."""
    if run.carry_footprint is None:
        return run.query(name, run.planner.navigate, start, goal, seed=seed)
    from cocoa_db.query.navigation import FloorMap, FootprintChecker, plan_navigation

    cfg = run.planner.navigation_config
    sc = run.planner.scene
    checker = FootprintChecker(run.carry_footprint, sc.collision_obstacles(), sc.bounds, clearance=cfg.clearance,
                               resolution=cfg.resolution)
    run.carry_checker = checker
    start = run.planner.base_pose if start is None else start
    return run.query(name + " (footprint with the carried object)", plan_navigation, checker, start, goal, cfg,
                     seed=seed, floor_map=FloorMap(checker, cfg.flood_cell))


SCENARIOS = {"shelf": run_shelf, "mugs": run_mugs, "mobile": run_mobile}


def run_scenario(name: str, db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), **kwargs) -> ScenarioReport:
    """Run scenario ``name`` (``"shelf"``, ``"mugs"`` or ``"mobile"``)."""
    if name not in SCENARIOS:
        raise InvalidInput(f"scenario must be one of {sorted(SCENARIOS)}, got {name!r}")
    return SCENARIOS[name](db_dir, out_dir, config, **kwargs)

"""Drive the base's 8 axes (4 steering, 4 wheel) along a navigation trajectory and measure the
odometry drift.

1. :func:`plan_base_trajectory` turns base waypoints ``(K, 3)`` ``[x, y, yaw]`` (e.g. a
   navigation plan) into a 1 kHz joint trajectory: each segment is a straight line with a
   synchronised rotation under a minimum-jerk time scaling (rest to rest, within speed and
   acceleration limits); before each segment the base stands still while the steering turns
   to the segment's start direction (smooth, rate-limited), so no steering target ever jumps;
   the wheel kinematics (:mod:`cocoa_db.control.wheels`) give continuous steering angles and
   wheel rates, integrated into wheel angles.
   :func:`drive_waypoints` first turns a navigation plan's waypoints into turns in place and
   straight drives where a footprint checker certifies them (the odometry drifts least there).
2. :func:`odometry_from_joint_states` rebuilds the base pose from joint positions: the steering
   angles and the wheel-angle increments per cycle give, by least squares, the body twist of
   each cycle, integrated on SE(2).
3. :func:`drive_through_fieldbus` streams the steering and wheel targets to simulated CiA 402
   drives in Cyclic Synchronous Position mode, one set per 1 ms cycle, reads the drives'
   position actual values back over the bus and reports the odometry drift against the plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cocoa_db.control.wheels import (
    WheelBaseGeometry,
    body_twists_from_world,
    forward_kinematics,
    integrate_odometry,
    inverse_kinematics_trajectory,
    raw_steering,
)
from cocoa_db.errors import InvalidInput
from cocoa_db.trajectory import BaseLimits
from cocoa_db.validate import check_array, check_int, check_positive

__all__ = [
    "BaseMotionLimits",
    "BaseTrajectory",
    "plan_base_trajectory",
    "drive_waypoints",
    "odometry_from_joint_states",
    "OdometryReport",
    "odometry_report",
    "DEMO_WAYPOINTS",
    "DriveResult",
    "drive_through_fieldbus",
    "benchmark_figures",
]


@dataclass(frozen=True)
class BaseMotionLimits(BaseLimits):
    """Limits of the base trajectory: the planner's :class:`~cocoa_db.trajectory.BaseLimits`
    (speed, acceleration, yaw rate and acceleration, same defaults) plus the drive's own."""

    #: peak steering rate while re-aligning at rest, rad/s (> 0; the URDF allows 4.5)
    max_steer_rate: float = 1.5
    #: peak steering acceleration while re-aligning, rad/s^2 (> 0)
    max_steer_accel: float = 6.0
    #: peak wheel rate, rad/s (> 0; checked, never clipped; the URDF allows 20)
    max_wheel_rate: float = 20.0

    def __post_init__(self):
        super().__post_init__()
        for name in ("max_steer_rate", "max_steer_accel", "max_wheel_rate"):
            check_positive(f"BaseMotionLimits.{name}", getattr(self, name))


# minimum-jerk time scaling sigma(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: peak sigma' = 15/8,
# peak |sigma''| = 10 / sqrt(3)
_MJ_V = 15.0 / 8.0
_MJ_A = 10.0 / math.sqrt(3.0)


def _mj(tau):
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    return s, ds


def _mj_duration(dist: float, vmax: float, amax: float) -> float:
    if dist <= 0:
        return 0.0
    return max(_MJ_V * dist / vmax, math.sqrt(_MJ_A * dist / amax))


@dataclass
class BaseTrajectory:
    """A sampled base trajectory and its joint targets.

    ``t`` (T,) s at the cycle time ``dt``; ``poses`` (T, 3) world ``[x, y, yaw]``;
    ``body_twists`` (T, 3) ``[vx, vy, omega]``; ``steer`` (T, N) rad; ``wheel_rate`` (T, N)
    rad/s; ``wheel_angle`` (T, N) rad (integrated, starting at 0); ``phase`` (T,) 0 while the
    steering re-aligns at rest, else the 1-based segment number.
    """

    t: np.ndarray
    poses: np.ndarray
    body_twists: np.ndarray
    steer: np.ndarray
    wheel_rate: np.ndarray
    wheel_angle: np.ndarray
    phase: np.ndarray
    dt: float

    @property
    def path_length(self) -> float:
        """Length of the translational path, m."""
        return float(np.linalg.norm(np.diff(self.poses[:, :2], axis=0), axis=1).sum())


def plan_base_trajectory(waypoints, geometry: WheelBaseGeometry = WheelBaseGeometry(),
                         limits: BaseMotionLimits = BaseMotionLimits(), dt: float = 0.001,
                         steer0=None) -> BaseTrajectory:
    """Rest-to-rest segments through ``waypoints`` (K, 3) ``[x, y, yaw]`` (K >= 2).

    Waypoints with only ``(K, 2)`` columns: the base faces the direction of each segment and
    turns in place at the corners. ``steer0`` (N,) initial steering angles (default 0).
    """
    wp = _pose_waypoints(waypoints)
    dt = check_positive("dt", dt)
    n = geometry.n_modules
    q = np.zeros(n) if steer0 is None else check_array("steer0", steer0, (n,)).copy()
    parts = []   # (t, poses, body twists, steer, wheel rate, phase) per re-alignment or segment
    t_now = 0.0
    for k in range(len(wp) - 1):
        segment = _segment_samples(wp[k], wp[k + 1], limits, dt)
        if segment is None:
            continue
        T, ts, poses, body = segment
        seg_steer, seg_rate = _segment_steering(geometry, body, q)
        realign = _realign_samples(q, seg_steer[0], wp[k], limits, dt)
        if realign is not None:
            Ts, tsa, *rest = realign
            parts.append((t_now + tsa, *rest))
            t_now += Ts
        q = seg_steer[-1]
        parts.append((t_now + ts, poses, body, seg_steer, seg_rate, np.full(ts.size, k + 1, dtype=int)))
        t_now += T
    if not parts:
        raise InvalidInput("waypoints must not all coincide (nothing to drive)")
    return _assemble(parts, wp[0], n, steer0, limits, dt)


def _pose_waypoints(waypoints) -> np.ndarray:
    """``(K, 3)`` ``[x, y, yaw]`` waypoints from ``(K, 2)`` or ``(K, 3)`` ones: ``(K, 2)`` ones
    face each segment (drive p_k -> p_k+1 at heading h_k, turn in place to h_k+1 at the corner);
    the yaws unwrapped so each segment turns the short way."""
    wp = check_array("waypoints", waypoints, (None, None))
    if wp.shape[1] not in (2, 3) or wp.shape[0] < 2:
        raise InvalidInput(f"waypoints must have shape (K, 2) or (K, 3) with K >= 2, got {wp.shape}")
    if wp.shape[1] == 2:
        d = np.diff(wp, axis=0)
        head = np.arctan2(d[:, 1], d[:, 0])
        rows = [(wp[0, 0], wp[0, 1], head[0])]
        for k in range(len(head)):
            if k > 0:
                rows.append((wp[k, 0], wp[k, 1], head[k]))
            rows.append((wp[k + 1, 0], wp[k + 1, 1], head[k]))
        wp = np.array(rows)
    yaw = wp[:, 2].copy()
    for k in range(1, len(yaw)):
        yaw[k] = yaw[k - 1] + (yaw[k] - yaw[k - 1] + math.pi) % (2 * math.pi) - math.pi
    return np.column_stack([wp[:, :2], yaw])


def _segment_samples(p0, p1, limits: BaseMotionLimits, dt: float):
    """One straight segment ``p0 -> p1`` (each ``[x, y, yaw]``) with a synchronised rotation under
    a minimum-jerk time scaling, on the cycle grid: ``(duration s, t (S,) from dt, poses (S, 3),
    body twists (S, 3))``; None when the two coincide."""
    dist = float(np.hypot(*(p1[:2] - p0[:2])))
    T = max(_mj_duration(dist, limits.max_speed, limits.max_accel),
            _mj_duration(abs(p1[2] - p0[2]), limits.max_yaw_rate, limits.max_yaw_accel))
    if T == 0.0:
        return None
    T = math.ceil(T / dt) * dt
    ts = np.arange(1, int(round(T / dt)) + 1) * dt
    sig, dsig = _mj(ts / T)
    poses = p0 + sig[:, None] * (p1 - p0)
    world = dsig[:, None] * (p1 - p0) / T
    return T, ts, poses, body_twists_from_world(poses[:, 2], world)


def _realign_samples(q_now, q_target, pose, limits: BaseMotionLimits, dt: float):
    """The steering turning from ``q_now (N,)`` to ``q_target (N,)`` at rest at ``pose (3,)``
    (smooth, rate-limited): ``(duration s, t (S,) from dt, poses, body twists, steer, wheel rate,
    phase 0)``; None when it is already there."""
    dq = float(np.abs(q_target - q_now).max())
    Ts = _mj_duration(dq, limits.max_steer_rate, limits.max_steer_accel)
    if Ts <= 0:
        return None
    Ts = math.ceil(Ts / dt) * dt
    tsa = np.arange(1, int(round(Ts / dt)) + 1) * dt
    sga, _ = _mj(tsa / Ts)
    n = len(q_now)
    return (Ts, tsa, np.tile(pose, (tsa.size, 1)), np.zeros((tsa.size, 3)), q_now + sga[:, None] * (q_target - q_now),
            np.zeros((tsa.size, n)), np.zeros(tsa.size, dtype=int))


def _assemble(parts, p_start, n: int, steer0, limits: BaseMotionLimits, dt: float) -> BaseTrajectory:
    """The :class:`BaseTrajectory` of the sampled ``parts`` after the rest sample at ``p_start``;
    the wheel rate checked against ``max_wheel_rate``, the wheel angles integrated."""
    t_parts, pose_parts, tw_parts, st_parts, rate_parts, ph_parts = zip(*parts)
    t = np.concatenate([[0.0]] + list(t_parts))
    poses = np.vstack([p_start[None]] + list(pose_parts))
    body = np.vstack([np.zeros((1, 3))] + list(tw_parts))
    steer0_row = (np.zeros(n) if steer0 is None else np.asarray(steer0, dtype=float))[None]
    steer = np.vstack([steer0_row] + list(st_parts))
    rate = np.vstack([np.zeros((1, n))] + list(rate_parts))
    phase = np.concatenate([[0]] + list(ph_parts))
    peak = float(np.abs(rate).max())
    if peak > limits.max_wheel_rate:
        raise InvalidInput(
            f"limits: the trajectory needs a wheel rate of {peak:.3g} rad/s > max_wheel_rate = "
            f"{limits.max_wheel_rate:g} rad/s; lower max_speed or max_yaw_rate"
        )
    # wheel angles: trapezoid integration of the rates on the cycle grid
    angle = np.concatenate([np.zeros((1, n)), np.cumsum(0.5 * dt * (rate[1:] + rate[:-1]), axis=0)])
    return BaseTrajectory(t=t, poses=poses, body_twists=body, steer=steer, wheel_rate=rate,
                          wheel_angle=angle, phase=phase, dt=dt)


def _segment_steering(geometry: WheelBaseGeometry, body, q_now):
    """Steering (T, N) and wheel rates (T, N) for one rest-to-rest segment.

    The module headings, continuous modulo pi, are lifted once for the whole segment; the
    branch ``+ k pi`` is chosen per module so that the segment fits inside the steering limits
    (no rewind while moving) and, among those, nearest to ``q_now`` (the re-alignment at rest).
    A module whose heading sweeps more than the steering span falls back to the per-sample
    continuity of :func:`inverse_kinematics_trajectory`.
    """
    q_raw, rate_raw, _ = raw_steering(geometry, body)
    n = geometry.n_modules
    steer = np.empty_like(q_raw)
    rate = np.empty_like(q_raw)
    for i in range(n):
        qi = q_raw[:, i]
        ok = np.isfinite(qi)
        if not ok.any():
            steer[:, i], rate[:, i] = q_now[i], 0.0
            continue
        # hold the heading where it is undefined (module speed 0: segment ends, ICR passages)
        idx = np.where(ok, np.arange(qi.size), 0)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(ok))
        idx[:first] = first
        filled = qi[idx]
        lifted = np.unwrap(filled, period=math.pi)
        best = None
        for kk in range(-4, 5):
            cand = lifted + kk * math.pi
            if cand.min() >= geometry.steer_lower - 1e-12 and cand.max() <= geometry.steer_upper + 1e-12:
                cost = abs(cand[0] - q_now[i])
                if best is None or cost < best[0]:
                    best = (cost, cand)
        if best is None:  # the heading sweeps more than the steering span: rewinds are unavoidable
            cmd = inverse_kinematics_trajectory(geometry, body, q0=q_now)
            steer[:, i], rate[:, i] = cmd.steer[:, i], cmd.wheel_rate[:, i]
            continue
        steer[:, i] = best[1]
        sign = np.where(np.cos(best[1] - filled) >= 0, 1.0, -1.0)
        rate[:, i] = np.where(ok, sign * rate_raw[:, i], 0.0)
    return steer, rate


def drive_waypoints(checker, waypoints, max_depth: int = 3) -> np.ndarray:
    """Waypoints ``(M, 3)`` ``[x, y, yaw]`` for the base drive from a navigation plan's
    ``waypoints (K, 3)``.

    The wheel odometry drifts where the base turns while it drives and where it translates with
    its steering turned in one direction (the steering's backlash and belt deflection are
    invisible to its motor encoder: docs/base_control.md), about 1 % of the distance; turns in
    place and straight drives drift about ten times less. So each planned segment is driven,
    where ``checker`` certifies it, as: turn in place to face the direction of travel (forwards
    or backwards, whichever turns less), drive straight ahead, turn to the final heading - for
    the segment, or else for its halves (points of the certified straight motion), down to
    ``max_depth`` halvings; else turn in place, then translate (or translate, then turn), for the
    segment or its halves; else the segment as planned.

    ``checker``: anything with ``segment_valid(p0, p1) -> bool`` for two ``(3,)`` poses (the
    navigation query's footprint checker).
    """
    max_depth = check_int("max_depth", max_depth, low=0)
    W = check_array("waypoints", waypoints, (None, 3))
    rows = [W[0]]
    for k in range(1, len(W)):
        a, b = rows[-1], W[k]
        rows += _drive_ahead(checker, a, b, 0, max_depth) or _turn_and_translate(checker, a, b, 0, max_depth)
    return _merge_turns(checker, rows)


def _all_valid(checker, *poses) -> bool:
    return all(checker.segment_valid(p, q) for p, q in zip(poses[:-1], poses[1:]))


def _drive_ahead(checker, a, b, depth: int, max_depth: int):
    """``a -> b`` as: face the travel, drive ahead, turn; for the segment or (recursively) its
    halves. The poses after ``a``, or None if not certified."""
    d = b[:2] - a[:2]
    if np.hypot(*d) < 1e-3:
        return [b] if _all_valid(checker, a, b) else None
    h = math.atan2(d[1], d[0])
    h = min((h + k * math.pi for k in range(-2, 3)), key=lambda v: abs(v - a[2]))
    p1, p2 = np.array([a[0], a[1], h]), np.array([b[0], b[1], h])
    if _all_valid(checker, a, p1, p2, b):
        return [p1, p2, b]
    if depth < max_depth:
        m = (a + b) / 2   # on the certified straight motion (yaw interpolated, unwrapped)
        first = _drive_ahead(checker, a, m, depth + 1, max_depth)
        second = _drive_ahead(checker, m, b, depth + 1, max_depth) if first is not None else None
        if second is not None:
            return first + second
    return None


def _turn_and_translate(checker, a, b, depth: int, max_depth: int) -> list:
    """``a -> b`` as: turn in place then translate, or translate then turn; for the segment or
    (recursively) its halves; else as planned. The poses after ``a``."""
    d = b[:2] - a[:2]
    if np.hypot(*d) < 1e-3:
        return [b]
    turn_first, move_first = np.array([a[0], a[1], b[2]]), np.array([b[0], b[1], a[2]])
    if _all_valid(checker, a, turn_first, b):
        return [turn_first, b]
    if _all_valid(checker, a, move_first, b):
        return [move_first, b]
    if depth < max_depth:
        m = (a + b) / 2
        return (_turn_and_translate(checker, a, m, depth + 1, max_depth)
                + _turn_and_translate(checker, m, b, depth + 1, max_depth))
    return [b]


def _merge_turns(checker, rows) -> np.ndarray:
    """``rows`` without repeated poses, two turns in place in a row merged into one where that
    is certified: ``(M, 3)``."""
    out = [np.asarray(rows[0], dtype=float)]
    for r in rows[1:]:
        r = np.asarray(r, dtype=float)
        if np.abs(r - out[-1]).max() <= 1e-9:
            continue
        if (len(out) >= 2 and np.hypot(*(r[:2] - out[-1][:2])) < 1e-9 and np.hypot(*(out[-1][:2] - out[-2][:2])) < 1e-9
                and checker.segment_valid(out[-2], r)):
            out[-1] = r
            continue
        out.append(r)
    return np.array(out)


def odometry_from_joint_states(geometry: WheelBaseGeometry, steer, wheel_angle, dt: float, pose0) -> np.ndarray:
    """Base poses from joint positions sampled every ``dt``.

    ``steer`` (T, N) and ``wheel_angle`` (T, N) rad; ``pose0`` (3,). Between samples ``k`` and
    ``k + 1`` the wheel rate is the angle increment over ``dt`` and the steering the mean of the
    two samples; the least-squares body twist of each cycle is integrated on SE(2).
    Returns poses (T, 3).
    """
    q = check_array("steer", steer, (None, geometry.n_modules))
    a = check_array("wheel_angle", wheel_angle, q.shape)
    dt = check_positive("dt", dt)
    q_mid = 0.5 * (q[1:] + q[:-1])
    rate = np.diff(a, axis=0) / dt
    est = forward_kinematics(geometry, q_mid, rate)
    return integrate_odometry(pose0, est.twist, dt)


@dataclass
class OdometryReport:
    """Odometry against a reference: final and maximum position error (m), final heading error
    (rad), path length (m) and the final position error per metre driven (-)."""

    final_position_error: float
    max_position_error: float
    final_heading_error: float
    path_length: float
    drift_per_metre: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def odometry_report(odometry, reference) -> OdometryReport:
    """Compare odometry poses (T, 3) with reference poses (T, 3)."""
    o = check_array("odometry", odometry, (None, 3))
    r = check_array("reference", reference, o.shape)
    err = np.linalg.norm(o[:, :2] - r[:, :2], axis=1)
    dth = (o[-1, 2] - r[-1, 2] + math.pi) % (2 * math.pi) - math.pi
    length = float(np.linalg.norm(np.diff(r[:, :2], axis=0), axis=1).sum())
    return OdometryReport(final_position_error=float(err[-1]), max_position_error=float(err.max()),
                          final_heading_error=float(dth), path_length=length,
                          drift_per_metre=float(err[-1] / length) if length > 0 else 0.0)


#: a navigation-like plan for the demonstration and the benchmark: drive 2 m, turn while
#: driving, cross diagonally with a half turn, return home (x, y in m, yaw in rad)
DEMO_WAYPOINTS = ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (2.0, 1.5, math.pi / 2), (0.5, 2.0, math.pi), (0.0, 0.0, 0.0))


@dataclass
class DriveResult:
    """The base driven through the simulated EtherCAT segment.

    ``t`` (T,) s; ``plan`` (T, 3) planned poses; ``odometry`` (T, 3) poses from the joint
    positions read back over the bus (motor encoders through the gears); ``wheel_truth`` (T, 3)
    poses from the simulated load-side joint positions (what the wheels really did, the
    ground truth of a no-slip floor); ``demand``, ``measured``, ``true`` (T, 8) joint positions
    (4 steering then 4 wheel angles, rad); ``joint_names`` (8,);
    ``odometry_vs_plan``, ``odometry_vs_truth``, ``truth_vs_plan``: :class:`OdometryReport`;
    ``max_tracking_error`` (8,) max |demand - true| per joint, rad; ``wall_time`` s.
    """

    t: np.ndarray
    plan: np.ndarray
    odometry: np.ndarray
    wheel_truth: np.ndarray
    demand: np.ndarray
    measured: np.ndarray
    true: np.ndarray
    joint_names: tuple
    odometry_vs_plan: OdometryReport
    odometry_vs_truth: OdometryReport
    truth_vs_plan: OdometryReport
    max_tracking_error: np.ndarray
    wall_time: float

    def summary(self) -> dict:
        return {
            "duration_s": float(self.t[-1]),
            "cycles": int(self.t.size),
            "path_length_m": self.odometry_vs_plan.path_length,
            "odometry_vs_plan": self.odometry_vs_plan.as_dict(),
            "odometry_vs_wheel_truth": self.odometry_vs_truth.as_dict(),
            "wheel_truth_vs_plan": self.truth_vs_plan.as_dict(),
            "max_tracking_error_rad": dict(zip(self.joint_names, map(float, self.max_tracking_error))),
            "wall_time_s": self.wall_time,
        }


def drive_through_fieldbus(waypoints=DEMO_WAYPOINTS, robot=None, *, limits: BaseMotionLimits = BaseMotionLimits(),
                           controller_config=None, geometry: WheelBaseGeometry | None = None) -> DriveResult:
    """Plan ``waypoints`` (K, 3), stream the 8 base joint targets to simulated EPOS3 drives in
    CSP mode at the controller's cycle (1 kHz), and measure the odometry drift.

    ``robot``: a robot model (default the built-in CoCoA) giving the base joints (``wheel_*``)
    and their drive mechanics; ``controller_config``: a
    :class:`cocoa_db.control.controller.ControllerConfig` (mode is forced to ``"csp"``).
    Raises :class:`~cocoa_db.fieldbus.faults.BusFault` if a drive faults.
    """
    import time

    from cocoa_db.control.controller import Controller, ControllerConfig, JointTrajectory, joint_specs_from_robot

    if robot is None:
        from cocoa_db.robot import load_robot

        robot = load_robot()
    geometry = geometry or WheelBaseGeometry.from_robot(robot)
    cfg = (controller_config or ControllerConfig()).replace(mode="csp")
    plan = plan_base_trajectory(waypoints, geometry, limits, dt=cfg.cycle_time)
    names = tuple(f"wheel_{n}_steer" for n in geometry.names) + tuple(f"wheel_{n}_drive" for n in geometry.names)
    specs = {s.name: s for s in joint_specs_from_robot(robot)}
    missing = [n for n in names if n not in specs]
    if missing:
        raise InvalidInput(f"robot has no base joints {missing}; the base needs wheel_<module>_steer and _drive joints")
    joint_specs = [specs[n] for n in names]
    t0 = time.perf_counter()
    ctl = Controller(joint_specs, cfg)
    try:
        ctl.start()
        log = ctl.execute(JointTrajectory(names, plan.t, np.hstack([plan.steer, plan.wheel_angle])))
    finally:
        ctl.close()
    wall = time.perf_counter() - t0
    cols = [log.column(n) for n in names]
    n = len(geometry.names)
    demand, measured, true = log.demand[:, cols], log.actual[:, cols], log.true[:, cols]
    T = min(len(log.t), len(plan.t))
    pose0 = plan.poses[0]
    odo = odometry_from_joint_states(geometry, measured[:T, :n], measured[:T, n:], cfg.cycle_time, pose0)
    truth = odometry_from_joint_states(geometry, true[:T, :n], true[:T, n:], cfg.cycle_time, pose0)
    ref = plan.poses[:T]
    return DriveResult(
        t=log.t[:T], plan=ref, odometry=odo, wheel_truth=truth, demand=demand[:T], measured=measured[:T],
        true=true[:T], joint_names=names, odometry_vs_plan=odometry_report(odo, ref),
        odometry_vs_truth=odometry_report(odo, truth), truth_vs_plan=odometry_report(truth, ref),
        max_tracking_error=np.abs(demand[:T] - true[:T]).max(axis=0), wall_time=wall,
    )


def benchmark_figures() -> dict:
    """The odometry-drift figures of :data:`DEMO_WAYPOINTS` (used by benchmarks/pvfc.py)."""
    return drive_through_fieldbus().summary()

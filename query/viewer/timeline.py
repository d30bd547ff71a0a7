"""Motions the viewer animates: the robot's configuration and base pose sampled over time.

A :class:`Motion` comes from a navigation plan (the base moves, the joints hold) or an arm plan
(one arm moves, the base stands), both through their own trajectories
(:meth:`~cocoa_db.query.navigation.NavigationPlan.T_world_bases`,
:meth:`~cocoa_db.trajectory.Trajectory.sample`, :meth:`~cocoa_db.query.arm_motion.ArmPlan.full_configurations`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cocoa_db.validate import check_number

__all__ = ["Motion"]

#: samples per second of a motion (the timeline's resolution)
RATE = 50.0


@dataclass(frozen=True)
class Motion:
    """``times (T,)`` s from 0, the robot's ``qs (T, nv)`` and ``Ts_world_base (T, 4, 4)`` then,
    and ``path_points (K, 3)`` (world, m) the path to draw: the base's on the floor or the tool's."""

    label: str
    times: np.ndarray
    qs: np.ndarray
    Ts_world_base: np.ndarray
    path_points: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @classmethod
    def from_navigation(cls, plan, q) -> "Motion":
        """The base along ``plan`` (a NavigationPlan) with the joints at ``q (nv,)``."""
        ts = _times(plan.duration)
        Ts = plan.T_world_bases(ts)
        qs = np.repeat(np.asarray(q, dtype=float)[None], len(ts), axis=0)
        floor = plan.poses(0.05)
        pts = np.column_stack([floor[:, :2], np.full(len(floor), 0.02)])   # just above the floor
        return cls(f"navigation ({plan.length:.2f} m, {plan.duration:.1f} s)", ts, qs, Ts, pts)

    @classmethod
    def from_arm_plan(cls, plan, robot, tool_frame: str) -> "Motion":
        """``plan`` (an ArmPlan) from where the robot stood; the path drawn is the tool's (FK)."""
        ts = _times(plan.duration)
        qs = plan.full_configurations(plan.trajectory.sample(ts).q)
        Ts = np.repeat(np.asarray(plan.T_world_base, dtype=float)[None], len(ts), axis=0)
        tool = np.array([plan.T_world_base @ robot.frame_poses(q, [tool_frame])[0] for q in qs])[:, :3, 3]
        return cls(f"{plan.arm} motion ({plan.duration:.1f} s)", ts, qs, Ts, tool)

    def index(self, t: float) -> int:
        """The sample nearest to time ``t`` s (clamped to the motion)."""
        t = check_number("t", t)
        return int(np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(q (nv,), T_world_base (4, 4))`` at time ``t`` s."""
        k = self.index(t)
        return self.qs[k], self.Ts_world_base[k]


def _times(duration: float) -> np.ndarray:
    d = max(float(duration), 0.0)
    return np.linspace(0.0, d, max(int(np.ceil(d * RATE)), 1) + 1)

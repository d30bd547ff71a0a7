"""Mechanics of the EtherCAT-driven joints: motor, gearhead, elastic transmission with
backlash and friction, motor encoder and joint sensor, vectorised over axes.

Each axis is a two-mass model written on the joint side (motor angle divided by the gear
ratio ``N``)::

    J_m' wdot_m = N tau_motor - tau_s - b_m' w_m - F_m' sgn(w_m)
    J_l  wdot_l = tau_s - b_l w_l - F_l sgn(w_l) - tau_load
    tau_s = K dz(q_m - q_l, B/2) + c (w_m - w_l)   while the backlash is taken up

with ``J_m' = N^2 J_rotor``, ``b_m' = N^2 b_rotor``, ``F_m' = N F_rotor`` and ``dz`` the dead
zone of half-width ``B/2`` (total backlash ``B`` of the gearhead and cable slack). The
motor torque is held over the 1 ms cycle (the current loop is an ideal torque source, see
:mod:`cocoa_db.fieldbus.cia402`) and the mechanics are integrated with ``substeps``
semi-implicit Euler steps per cycle; Coulomb friction is applied implicitly (it can stop a
body within a step but never reverse it), which gives stiction without chattering.

Parameters (Chapter 2 where it gives them; the rest are choices, see docs/control.md):

- Bowden-cable joints: 150 W graphite-brushed DC motor, 190 mNm, 7500 rpm (Maxon RE 40 class:
  rotor 142 g cm^2, 30.2 mNm/A), 74:1 ceramic planetary gearhead (Section 2.1.2), 2000-count
  quadrature motor encoder and a 0.07 deg joint sensor (Section 2.1.3). Cable stiffness
  from Section 2.1.4: k = 5000 N/m at the end effector of the extended arm; seen from the
  joint at the lever l = l5 + l6 + l7 + l8 = 0.645 m (eq. 2.1-2.2) that is
  K = k l^2 = 2080 Nm/rad. Backlash 1.0 deg (gearhead, no-load), cable damping ratio 0.1,
  joint-side Coulomb friction 0.2 Nm (cable in shield, bearings), motor-side 5 mNm.
- Wheel steering: the same motor with 74:1 and a 7:3 belt (N = 172.7); wheel drive: 200 W EC
  motor (EC-4pole 30 class: rotor 33.3 g cm^2, 25.5 mNm/A), 44:1 and a 40:3 belt (N = 586.7)
  (Section 2.3), a quarter of an 80 kg base on a 75 mm wheel; belt stiffness chosen.
- Torso: the same motor with 74:1 on a 10 mm-lead spindle (N = 74 * 2 pi / 0.01 rad/m),
  carrying 20 kg against gravity; no joint sensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.accel import njit
from cocoa_db.validate import check_fields, check_int, check_number

#: End-effector stiffness of the Bowden-cable transmission (Section 2.1.4) [N/m].
CABLE_STIFFNESS_AT_TOOL = 5000.0
#: Lever from the last pivoting cable joint to the tool, l5 + l6 + l7 + l8 (eq. 2.1-2.2) [m].
CABLE_LEVER = 0.396 + 0.067 + 0.042 + 0.140


@dataclass(frozen=True)
class JointPlantConfig:
    """Mechanics of one axis. Units: "u" is the joint unit (rad, or m for the torso)."""

    #: motor rad per joint unit (gearhead x belt or spindle) [rad/u]; default 74:1
    gear_ratio: float = 74.0
    #: motor rotor plus gearhead inertia, motor side [kg m^2]
    rotor_inertia: float = 1.42e-5 + 0.09e-5
    #: link inertia about the joint (mass for the torso) [kg m^2] or [kg]
    load_inertia: float = 0.05
    #: transmission stiffness, joint side [Nm/rad] or [N/m]; Section 2.1.4 -> 2080
    stiffness: float = CABLE_STIFFNESS_AT_TOOL * CABLE_LEVER**2
    #: transmission damping ratio of the load mode [-]
    damping_ratio: float = 0.1
    #: total backlash (dead band) of gearhead and cable, joint side [u]; 1 deg
    backlash: float = math.radians(1.0)
    #: motor-side Coulomb friction [Nm]
    motor_coulomb: float = 0.005
    #: motor-side viscous friction [Nm s/rad]
    motor_viscous: float = 1.0e-6
    #: joint-side Coulomb friction [Nm] or [N]
    joint_coulomb: float = 0.2
    #: joint-side viscous friction [Nm s/rad] or [N s/m]
    joint_viscous: float = 0.05
    #: constant external load on the joint (gravity on the torso) [Nm] or [N]
    load_torque: float = 0.0
    #: motor encoder counts per motor turn, quadrature [-]
    encoder_cpr: int = 2000
    #: joint units per joint-sensor count; 0 = no joint sensor [u]; 0.07 deg
    joint_sensor_resolution: float = math.radians(0.07)
    #: motor torque constant [Nm/A]
    torque_constant: float = 0.0302
    #: motor rated (nominal) torque [Nm]
    rated_torque: float = 0.19

    def __post_init__(self):
        positive = ("gear_ratio", "rotor_inertia", "load_inertia", "stiffness", "encoder_cpr", "torque_constant", "rated_torque")
        nonnegative = ("damping_ratio", "backlash", "motor_coulomb", "motor_viscous", "joint_coulomb", "joint_viscous",
                       "joint_sensor_resolution")
        check_fields(self, positive, check_number, positive=True)
        check_fields(self, nonnegative, check_number, nonnegative=True)
        check_fields(self, [f.name for f in fields(self) if f.name not in positive + nonnegative], check_number)
        if int(self.encoder_cpr) != self.encoder_cpr:
            raise InvalidInput(f"JointPlantConfig.encoder_cpr must be an integer, got {self.encoder_cpr!r}")

    @property
    def reflected_motor_inertia(self) -> float:
        """Motor-side inertia seen at the joint, N^2 J_rotor [kg m^2]."""
        return self.gear_ratio**2 * self.rotor_inertia

    @property
    def total_inertia(self) -> float:
        return self.reflected_motor_inertia + self.load_inertia

    @property
    def counts_per_unit(self) -> float:
        """Motor-encoder counts per joint unit."""
        return self.gear_ratio * self.encoder_cpr / (2 * math.pi)

    def with_(self, **changes) -> "JointPlantConfig":
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        vals.update(changes)
        return JointPlantConfig(**vals)


def default_plant_config(kind: str) -> JointPlantConfig:
    """The built-in mechanics for a joint kind: ``bowden``, ``wheel_steer``, ``wheel_drive``,
    ``torso``, or ``other`` (a geared motor driving the link directly, for joints of other robots)."""
    if kind == "bowden":
        return JointPlantConfig()
    if kind == "wheel_steer":
        return JointPlantConfig(gear_ratio=74.0 * 7.0 / 3.0, load_inertia=0.05, stiffness=500.0, backlash=math.radians(0.5),
                                joint_coulomb=2.0, joint_viscous=0.1, joint_sensor_resolution=0.0)
    if kind == "wheel_drive":
        return JointPlantConfig(gear_ratio=44.0 * 40.0 / 3.0, rotor_inertia=3.33e-6 + 0.1e-6, load_inertia=20.0 * 0.075**2,
                                stiffness=1000.0, backlash=math.radians(0.5), joint_coulomb=1.0, joint_viscous=0.1,
                                joint_sensor_resolution=0.0, torque_constant=0.0255, rated_torque=0.128)
    if kind == "torso":
        return JointPlantConfig(gear_ratio=74.0 * 2 * math.pi / 0.01, load_inertia=20.0, stiffness=2.0e6, backlash=5e-5,
                                joint_coulomb=20.0, joint_viscous=50.0, load_torque=20.0 * 9.81, joint_sensor_resolution=0.0)
    if kind == "other":  # any other joint: the same motor and gearhead driving the link directly
        return JointPlantConfig(stiffness=5000.0, backlash=math.radians(0.2), joint_sensor_resolution=0.0)
    raise InvalidInput(f"kind must be one of 'bowden', 'wheel_steer', 'wheel_drive', 'torso', 'other', got {kind!r}")


@dataclass(frozen=True)
class PidGains:
    """Joint-side position-loop gains."""

    #: proportional gain [Nm/rad]
    kp: float
    #: integral gain [Nm/(rad s)]
    ki: float
    #: derivative gain on the motor velocity [Nm s/rad]
    kd: float
    #: velocity feed-forward [Nm s/rad]
    kvff: float
    #: acceleration feed-forward [kg m^2]
    kaff: float

    def __post_init__(self):
        check_fields(self, [f.name for f in fields(self)], check_number, nonnegative=True)


def tune_gains(config: JointPlantConfig, bandwidth: float, *, damping: float = 1.0, integral_ratio: float = 0.2,
               feedforward: bool = True) -> PidGains:
    """PID by pole placement on the rigid model ``J = J_m' + J_l``.

    ``bandwidth`` is the closed-loop natural frequency [rad/s], ``damping`` its ratio,
    ``integral_ratio`` places the integral zero at that fraction of the bandwidth.
    Feed-forward: viscous friction (``kvff``) and the total inertia (``kaff``).
    """
    if not bandwidth > 0:
        raise InvalidInput(f"bandwidth must be > 0 rad/s, got {bandwidth!r}")
    J = config.total_inertia
    kp = J * bandwidth**2
    kd = 2.0 * damping * J * bandwidth
    ki = kp * bandwidth * integral_ratio
    b = config.joint_viscous + config.gear_ratio**2 * config.motor_viscous
    return PidGains(kp, ki, kd, b if feedforward else 0.0, J if feedforward else 0.0)


class JointPlant:
    """``N`` axes of :class:`JointPlantConfig` mechanics, stepped together.

    ``configs``: one per axis; ``q0``: initial joint positions ``(N,)`` [u] (transmission
    unloaded); ``substeps``: integration steps per :meth:`step`.
    State: ``q_motor``, ``w_motor`` (joint side), ``q_joint``, ``w_joint``, each ``(N,)``.
    """

    def __init__(self, configs: Sequence[JointPlantConfig], q0=None, *, substeps: int = 2):
        substeps = check_int("substeps", substeps, low=1)
        self.configs = tuple(configs)
        n = len(self.configs)
        self.n = n
        self.substeps = substeps
        col = lambda name: np.array([getattr(c, name) for c in self.configs], dtype=np.float64)  # noqa: E731
        self.N = col("gear_ratio")
        self.Jm = self.N**2 * col("rotor_inertia")
        self.Jl = col("load_inertia")
        self.K = col("stiffness")
        self.c = 2.0 * col("damping_ratio") * np.sqrt(self.K * self.Jl)
        self.half_backlash = 0.5 * col("backlash")
        self.Fm = self.N * col("motor_coulomb")
        self.bm = self.N**2 * col("motor_viscous")
        self.Fl = col("joint_coulomb")
        self.bl = col("joint_viscous")
        self.load = col("load_torque")
        self.cpu = self.N * col("encoder_cpr") / (2 * math.pi)
        self.jres = col("joint_sensor_resolution")
        self._inv_jres = np.where(self.jres > 0, 1.0 / np.where(self.jres > 0, self.jres, 1.0), 0.0)
        q0 = np.zeros(n) if q0 is None else np.asarray(q0, dtype=np.float64).reshape(n)
        # start with the static load taken by the spring, so the torso does not drop at t = 0
        pre = np.where(self.load != 0, self.load / self.K + np.sign(self.load) * self.half_backlash, 0.0)
        #: state rows: q_motor, q_joint, w_motor, w_joint (joint side) ``(4, N)``
        self.state = np.zeros((4, n))
        self.state[0] = q0 + pre
        self.state[1] = q0
        self.external_torque = np.zeros(n)  # extra joint-side load a test may apply [Nm]
        self._h = -1.0
        self._mc = np.zeros(n, dtype=np.int64)
        self._jc = np.zeros(n, dtype=np.int64)
        self._update_counts()
        self.use_kernel = _plant_kernel is not None

    q_motor = property(lambda self: self.state[0], lambda self, v: self.state.__setitem__(0, v), doc="motor position, joint side (N,) [u]")
    q_joint = property(lambda self: self.state[1], lambda self, v: self.state.__setitem__(1, v), doc="joint position (N,) [u]")
    w_motor = property(lambda self: self.state[2], lambda self, v: self.state.__setitem__(2, v), doc="motor velocity, joint side (N,) [u/s]")
    w_joint = property(lambda self: self.state[3], lambda self, v: self.state.__setitem__(3, v), doc="joint velocity (N,) [u/s]")

    def set_joint_coulomb(self, index, value: float) -> None:
        """Change the joint-side Coulomb friction of axes ``index`` [Nm]; a very large value
        jams the joint (an obstacle), which fault tests use."""
        if not value >= 0:
            raise InvalidInput(f"joint Coulomb friction must be >= 0, got {value!r}")
        self.Fl[index] = value
        self._h = -1.0  # re-derive the per-step constants

    def _update_counts(self) -> None:
        self._mc[:] = np.floor(self.state[0] * self.cpu)
        self._jc[:] = np.floor(self.state[1] * self._inv_jres)

    def transmission_torque(self) -> np.ndarray:
        delta = self.q_motor - self.q_joint
        dz = delta - np.clip(delta, -self.half_backlash, self.half_backlash)
        return self.K * dz + np.where(dz != 0.0, self.c * (self.w_motor - self.w_joint), 0.0)

    def step(self, motor_torque: np.ndarray, dt: float) -> None:
        """Advance ``dt`` seconds under motor torques ``(N,)`` [Nm] held constant."""
        h = dt / self.substeps
        if h != self._h:
            self._prepare(h)
        if self.use_kernel:
            _plant_kernel(self.state, self._params, motor_torque, self.external_torque, self._counts_scale, self._mc, self._jc,
                          h, self.substeps)
            return
        # numpy reference: motor and joint rows are updated together as (2, N) blocks
        Q, W = self.state[0:2], self.state[2:4]
        F, T2, t1, t2, dz, ts = self._F, self._T2, self._t1, self._t2, self._dz, self._ts
        drive = motor_torque * self.N
        ext = self.load + self.external_torque
        for _ in range(self.substeps):
            np.subtract(Q[0], Q[1], out=t1)  # cable stretch q_m - q_l
            np.maximum(t1, self._nhb, out=t2)
            np.minimum(t2, self.half_backlash, out=t2)
            np.subtract(t1, t2, out=dz)  # dead zone of the backlash
            np.subtract(W[0], W[1], out=t1)
            np.multiply(t1, self.c, out=t1)
            np.multiply(t1, dz != 0.0, out=t1)  # damping only while the backlash is taken up
            np.multiply(self.K, dz, out=ts)
            np.add(ts, t1, out=ts)
            np.subtract(drive, ts, out=F[0])
            np.subtract(ts, ext, out=F[1])
            np.multiply(W, self._A, out=W)  # viscous friction: w (1 - h b / J)
            np.multiply(F, self._H, out=F)
            np.add(W, F, out=W)
            np.maximum(W, self._nI, out=T2)  # implicit Coulomb friction: w - clip(w, -I, I)
            np.minimum(T2, self._I, out=T2)
            np.subtract(W, T2, out=W)
            np.multiply(W, h, out=T2)
            np.add(Q, T2, out=Q)
        self._update_counts()

    def _prepare(self, h: float) -> None:
        n = self.n
        self._h = h
        self._hm, self._hl = h / self.Jm, h / self.Jl
        self._im, self._il = self.Fm * self._hm, self.Fl * self._hl
        self._H = np.stack([self._hm, self._hl])
        self._A = np.stack([1.0 - self._hm * self.bm, 1.0 - self._hl * self.bl])
        self._I = np.stack([self._im, self._il])
        self._nI = -self._I
        self._nhb = -self.half_backlash
        self._F, self._T2 = np.empty((2, n)), np.empty((2, n))
        self._t1, self._t2, self._dz, self._ts = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        self._params = np.ascontiguousarray(np.stack([self.K, self.c, self.half_backlash, self._hm, self._hl, self._im, self._il,
                                                      self._A[0], self._A[1], self.N, self.load]))
        self._counts_scale = np.ascontiguousarray(np.stack([self.cpu, self._inv_jres]))

    def motor_counts(self) -> np.ndarray:
        """Quadrature motor-encoder counts ``(N,)`` (int64), as of the last step (a buffer
        the next step overwrites: copy it to keep it)."""
        return self._mc

    def joint_counts(self) -> np.ndarray:
        """Joint-sensor counts ``(N,)`` (int64); 0 where an axis has none."""
        return self._jc


def _plant_loop(state, params, motor_torque, external, scale, mc, jc, h, substeps):  # pragma: no cover - compiled
    """Compiled form of :meth:`JointPlant.step` (same arithmetic, one axis at a time)."""
    n = state.shape[1]
    for i in range(n):
        K, c, hb, hm, hl = params[0, i], params[1, i], params[2, i], params[3, i], params[4, i]
        im, il, am, al, N, load = params[5, i], params[6, i], params[7, i], params[8, i], params[9, i], params[10, i]
        qm, ql, wm, wl = state[0, i], state[1, i], state[2, i], state[3, i]
        drive = motor_torque[i] * N
        ext = load + external[i]
        for _ in range(substeps):
            delta = qm - ql
            dz = delta - min(max(delta, -hb), hb)
            ts = K * dz + ((wm - wl) * c if dz != 0.0 else 0.0)
            wm = wm * am + (drive - ts) * hm
            wm = wm - min(max(wm, -im), im)
            wl = wl * al + (ts - ext) * hl
            wl = wl - min(max(wl, -il), il)
            qm = qm + wm * h
            ql = ql + wl * h
        state[0, i], state[1, i], state[2, i], state[3, i] = qm, ql, wm, wl
        mc[i] = np.int64(np.floor(qm * scale[0, i]))
        jc[i] = np.int64(np.floor(ql * scale[1, i]))


def _plant_example():
    """Arguments of :func:`_plant_loop`'s types (one axis), for :func:`cocoa_db.accel.warm_up`."""
    return (np.zeros((4, 1)), np.ones((11, 1)), np.zeros(1), np.zeros(1), np.ones((2, 1)),
            np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), 1e-3, 1)


_plant_kernel = njit(_plant_loop, _plant_example)


__all__ = [
    "CABLE_STIFFNESS_AT_TOOL",
    "CABLE_LEVER",
    "JointPlantConfig",
    "default_plant_config",
    "PidGains",
    "tune_gains",
    "JointPlant",
]

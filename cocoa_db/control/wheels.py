"""Kinematics of a base with independently steered and driven wheel modules (thesis Section 3.4).

A module ``i`` has its vertical steering axis at ``P_i = (px_i, py_i)`` in the base frame, a
steering angle ``q_i`` measured from the base x axis (counter-clockwise positive) and a wheel of
radius ``r`` turning at ``alpha_dot_i`` (positive rolls the module along its heading
``(cos q_i, sin q_i)``). The base moves with the *body* twist ``[vx, vy, omega]`` (base frame
velocities of the base origin, and the yaw rate) or the *world* twist ``[x_dot, y_dot,
yaw_rate]``; :func:`body_twists_from_world` converts. A base pose is ``[x, y, yaw]``, the
floor pose of :class:`~cocoa_db.spatial.BasePose` (the thesis writes the yaw ``theta``).

Inverse kinematics (eq. 3.4, 3.8, 3.9). The velocity of the steering axis is, in the base frame,

    v_i = [vx - omega * py_i,  vy + omega * px_i]          # eq. 3.4 in base coordinates

and rolling without lateral slip (eq. 3.5) asks for the wheel heading to be parallel to ``v_i``:

    q_i = atan2(vy + omega px_i,  vx - omega py_i)          # eq. 3.8
    alpha_dot_i = |v_i| / r                                 # eq. 3.9

Eq. 3.8 as printed in the thesis swaps ``P_ix`` and ``P_iy`` between numerator and denominator
and drops a sign; the form above is the one that satisfies the thesis's own rolling constraint
eq. 3.5 (checked by :func:`rolling_residuals`). Because every module is solved from the base
twist (the instantaneous centre of rotation is never computed from the intersection of the wheel
axes), parallel wheels (pure translation) are not a singularity. The only undefined case is a
module whose axis is at the instantaneous centre of rotation (``v_i = 0``): its steering angle
is then held.

Steering continuity: ``(q_i, alpha_dot_i)`` and ``(q_i + pi, -alpha_dot_i)`` give the same
module velocity. :func:`continuous_steering` picks, among ``q_i + k pi`` inside the steering
limits, the one nearest to the previous angle, so the steering never flips by 180 degrees.

Forward kinematics (odometry): given measured steering angles and wheel rates, the base twist
is the least-squares solution of the 2N equations ``A_i [vx, vy, omega] = v_i``, with
``A_i = [[1, 0, -py_i], [0, 1, px_i]]``; :func:`integrate_odometry` integrates the body twists
on SE(2) exactly for piecewise-constant twists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.spatial import BasePose
from cocoa_db.validate import check_array, check_number

__all__ = [
    "WheelBaseGeometry",
    "WheelCommands",
    "TwistEstimate",
    "module_velocities",
    "rolling_residuals",
    "raw_steering",
    "continuous_steering",
    "inverse_kinematics",
    "inverse_kinematics_trajectory",
    "forward_kinematics",
    "body_twists_from_world",
    "world_twists_from_body",
    "twists_from_path",
    "integrate_odometry",
    "steering_flips",
]

#: below this module speed (m/s) the steering angle is undefined and held
DEFAULT_HOLD_SPEED = 1e-9


@dataclass(frozen=True)
class WheelBaseGeometry:
    """Geometry of a base with N steered-and-driven wheel modules.

    The default is CoCoA's base (thesis Section 2.3): four modules at (+-0.25, +-0.25) m from
    the base centre, x forward, y left, wheel radius 0.075 m, steering limits +-pi rad.
    """

    #: steering-axis positions in the base frame, ``(N, 2)`` as a tuple of (x, y) pairs, m
    positions: tuple = ((0.25, 0.25), (0.25, -0.25), (-0.25, 0.25), (-0.25, -0.25))
    #: wheel radius, m (> 0)
    wheel_radius: float = 0.075
    #: module names, one per position
    names: tuple = ("fl", "fr", "rl", "rr")
    #: lower steering limit, rad (the span to ``steer_upper`` must be at least pi)
    steer_lower: float = -math.pi
    #: upper steering limit, rad
    steer_upper: float = math.pi
    #: positions as an ``(N, 2)`` float array (derived, not a constructor argument)
    P: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        P = check_array("positions", self.positions, (None, 2))
        if P.shape[0] < 2:
            raise InvalidInput(f"positions must hold at least 2 modules (rows of x, y in m), got {P.shape[0]}")
        if np.linalg.matrix_rank(_lsq_matrix(P)) < 3:
            raise InvalidInput(
                f"positions must not all coincide (the base twist is then unobservable), got {P.tolist()}"
            )
        check_number("wheel_radius", self.wheel_radius, positive=True, unit="m")
        if len(self.names) != P.shape[0]:
            raise InvalidInput(f"names must have one entry per module ({P.shape[0]}), got {list(self.names)}")
        lo, hi = self.steer_lower, self.steer_upper
        if not (math.isfinite(lo) and math.isfinite(hi) and hi - lo >= math.pi - 1e-9):
            raise InvalidInput(
                f"steer_lower/steer_upper must be finite with a span of at least pi rad "
                f"(so q or q + pi is always reachable), got [{lo!r}, {hi!r}]"
            )
        object.__setattr__(self, "positions", tuple(tuple(float(c) for c in row) for row in P))
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        P.setflags(write=False)
        object.__setattr__(self, "P", P)

    @property
    def n_modules(self) -> int:
        """Number of wheel modules N."""
        return self.P.shape[0]

    @classmethod
    def from_robot(cls, robot=None, base_link: str = "base_link", prefix: str = "wheel_") -> "WheelBaseGeometry":
        """Read module positions, wheel radius and steering limits from a robot model.

        Modules are the joints named ``{prefix}<name>_steer`` (children of ``base_link``) with a
        drive joint ``{prefix}<name>_drive``; the radius is taken from the wheel link's cylinder
        collision geometry. ``robot`` is a :class:`cocoa_db.robot` model (``load_robot()``) or
        ``None`` for the built-in CoCoA.
        """
        return _geometry_from_robot(cls, robot, base_link, prefix)


def _local_axis(joint) -> np.ndarray:
    short = joint.shortname()
    for suffix, axis in (("X", (1.0, 0.0, 0.0)), ("Y", (0.0, 1.0, 0.0)), ("Z", (0.0, 0.0, 1.0))):
        if short.endswith(suffix) and short.startswith("JointModelR"):
            return np.array(axis)
    if "Unaligned" in short:
        return np.array(joint.extract().axis, dtype=float)
    raise RobotModelError(f"joint of type {short} is not a revolute joint")


def _geometry_from_robot(cls, robot, base_link: str, prefix: str) -> "WheelBaseGeometry":
    import re

    if robot is None:
        from cocoa_db.robot import load_robot

        robot = load_robot()
    model = robot.model
    pat = re.compile(rf"^{re.escape(prefix)}(.+)_steer$")
    names = [m.group(1) for n in model.names if (m := pat.match(n))]
    if len(names) < 2:
        raise RobotModelError(f"robot has fewer than 2 steering joints named '{prefix}<name>_steer': {names}")
    q = np.zeros(robot.nv)  # every steering angle 0
    frames = [base_link] + [f"{prefix}{n}_steer" for n in names]
    import pinocchio as pin

    pin.forwardKinematics(model, robot.data, robot.to_pinocchio(q))
    if not model.existFrame(base_link):
        raise RobotModelError(f"robot has no frame {base_link!r}")
    pin.updateFramePlacements(model, robot.data)
    T_root_base = robot.data.oMf[model.getFrameId(base_link)]
    positions, radius, lo, hi = [], None, -math.inf, math.inf
    for n in names:
        sid = model.getJointId(f"{prefix}{n}_steer")
        did = model.getJointId(f"{prefix}{n}_drive")
        if did >= model.njoints:
            raise RobotModelError(f"steering joint {prefix}{n}_steer has no drive joint {prefix}{n}_drive")
        T_base_steer = T_root_base.actInv(robot.data.oMi[sid])
        T_base_drive = T_root_base.actInv(robot.data.oMi[did])
        z = T_base_steer.rotation @ _local_axis(model.joints[sid])
        if abs(abs(z[2]) - 1.0) > 1e-6:
            raise RobotModelError(f"steering axis of {prefix}{n}_steer is not vertical in {base_link}: {z.tolist()}")
        roll = np.cross(T_base_drive.rotation @ _local_axis(model.joints[did]), z)
        if np.linalg.norm(roll[:2] - np.array([1.0, 0.0])) > 1e-6:
            raise RobotModelError(
                f"wheel {prefix}{n}_drive does not roll along the base x axis at zero steering "
                f"(rolling direction {roll.round(6).tolist()}); only that convention is supported"
            )
        positions.append(tuple(T_base_steer.translation[:2]))
        iq = model.joints[sid].idx_q
        lo = max(lo, float(model.lowerPositionLimit[iq]))
        hi = min(hi, float(model.upperPositionLimit[iq]))
        r = None
        for go in robot.collision_model.geometryObjects:
            if go.parentJoint == did and hasattr(go.geometry, "radius"):
                r = float(go.geometry.radius)
        if r is None:
            raise RobotModelError(f"wheel of {prefix}{n}_drive has no cylinder collision geometry to read the radius from")
        if radius is not None and abs(r - radius) > 1e-9:
            raise RobotModelError(f"wheel radii differ ({radius:g} m and {r:g} m); one radius is supported")
        radius = r
    return cls(positions=tuple(positions), wheel_radius=radius, names=tuple(names), steer_lower=lo, steer_upper=hi)


def _lsq_matrix(P: np.ndarray) -> np.ndarray:
    """Stacked ``(2N, 3)`` matrix mapping a body twist to module velocities (eq. 3.4)."""
    n = P.shape[0]
    A = np.zeros((2 * n, 3))
    A[0::2, 0] = 1.0
    A[1::2, 1] = 1.0
    A[0::2, 2] = -P[:, 1]
    A[1::2, 2] = P[:, 0]
    return A


@dataclass
class WheelCommands:
    """Module set-points for a batch of base twists.

    ``steer`` and ``wheel_rate`` have shape ``(..., N)``: steering angles (rad) and wheel
    angular rates (rad/s, positive rolls along the heading); ``module_speed`` ``(..., N)`` is
    ``|v_i|`` in m/s; ``held`` ``(..., N)`` marks modules whose speed was below the hold speed
    (steering angle kept from ``q_prev``).
    """

    steer: np.ndarray
    wheel_rate: np.ndarray
    module_speed: np.ndarray
    held: np.ndarray


@dataclass
class TwistEstimate:
    """Least-squares body twists from measured module states.

    ``twist`` ``(..., 3)`` is ``[vx, vy, omega]`` (m/s, m/s, rad/s) in the base frame;
    ``residual`` ``(...,)`` is the RMS mismatch (m/s) between the measured module velocities
    and those the twist implies: zero without slip or measurement error.
    """

    twist: np.ndarray
    residual: np.ndarray


def module_velocities(geometry: WheelBaseGeometry, twists) -> np.ndarray:
    """Velocities of the steering axes in the base frame (eq. 3.4).

    ``twists`` ``(..., 3)`` body twists ``[vx, vy, omega]``; returns ``(..., N, 2)`` in m/s.
    """
    tw = check_array("twists", twists, (Ellipsis, 3))
    P = geometry.P
    vx = tw[..., 0, None] - tw[..., 2, None] * P[:, 1]
    vy = tw[..., 1, None] + tw[..., 2, None] * P[:, 0]
    return np.stack([vx, vy], axis=-1)


def rolling_residuals(geometry: WheelBaseGeometry, twists, steer) -> np.ndarray:
    """Lateral (slip) velocity of every module, eq. 3.5: ``-sin(q_i) v_ix + cos(q_i) v_iy``.

    In base coordinates; identical to the thesis's world form ``-sin(yaw + q_i) x_i_dot +
    cos(yaw + q_i) y_i_dot`` since both are the same scalar in rotated frames.
    ``twists`` ``(..., 3)``, ``steer`` ``(..., N)``; returns ``(..., N)`` in m/s.
    """
    v = module_velocities(geometry, twists)
    q = check_array("steer", steer, (Ellipsis, geometry.n_modules))
    return -np.sin(q) * v[..., 0] + np.cos(q) * v[..., 1]


def raw_steering(geometry: WheelBaseGeometry, twists, hold_speed: float = DEFAULT_HOLD_SPEED):
    """Eq. 3.8-3.9 without continuity: ``q_i = atan2(v_iy, v_ix)`` in ``(-pi, pi]`` and
    ``alpha_dot_i = |v_i| / r``.

    ``twists`` ``(..., 3)``; returns ``(steer, wheel_rate, speed)``, each ``(..., N)``; modules
    below ``hold_speed`` get ``steer = nan``.
    """
    v = module_velocities(geometry, twists)
    speed = np.hypot(v[..., 0], v[..., 1])
    q = np.arctan2(v[..., 1], v[..., 0])
    q = np.where(speed > hold_speed, q, np.nan)
    return q, speed / geometry.wheel_radius, speed


def continuous_steering(geometry: WheelBaseGeometry, steer_raw, wheel_rate_raw, q_prev):
    """Choose ``q + k pi`` (k in -2..2, wheel reversed for odd k) inside the steering limits
    nearest to ``q_prev``.

    ``steer_raw``, ``wheel_rate_raw``, ``q_prev``: ``(..., N)`` (``q_prev`` broadcasts).
    ``nan`` in ``steer_raw`` (undefined heading) holds ``q_prev`` with a zero wheel rate.
    Returns ``(steer, wheel_rate)`` ``(..., N)``. The step ``|steer - q_prev|`` is at most
    pi/2 whenever both candidates ``q`` and ``q + pi`` lie within the limits near ``q_prev``.
    """
    q = np.asarray(steer_raw, dtype=float)
    w = np.asarray(wheel_rate_raw, dtype=float)
    qp = np.broadcast_to(np.asarray(q_prev, dtype=float), q.shape)
    k = np.arange(-2, 3)
    cand = q[..., None] + k * math.pi  # (..., N, 5)
    tol = 1e-12
    inside = (cand >= geometry.steer_lower - tol) & (cand <= geometry.steer_upper + tol)
    dist = np.where(inside, np.abs(cand - qp[..., None]), np.inf)
    undefined = ~np.isfinite(q)
    dist = np.where(undefined[..., None], 0.0, dist)
    best = np.argmin(dist, axis=-1)
    q_sel = np.take_along_axis(cand, best[..., None], axis=-1)[..., 0]
    sign = np.where(best % 2 == 0, 1.0, -1.0)  # k = best - 2: even k keeps the direction
    steer = np.where(undefined, qp, np.clip(q_sel, geometry.steer_lower, geometry.steer_upper))
    rate = np.where(undefined, 0.0, sign * w)
    return steer, rate


def inverse_kinematics(geometry: WheelBaseGeometry, twists, q_prev=None,
                       hold_speed: float = DEFAULT_HOLD_SPEED) -> WheelCommands:
    """Steering angles and wheel rates for body twists (eq. 3.8-3.9) with steering continuity.

    ``twists`` ``(..., 3)`` body twists ``[vx, vy, omega]``; ``q_prev`` ``(..., N)`` or ``(N,)``
    previous steering angles (default zeros). Each twist is solved independently against
    ``q_prev``; for a time sequence use :func:`inverse_kinematics_trajectory`.
    """
    tw = check_array("twists", twists, (Ellipsis, 3))
    n = geometry.n_modules
    if q_prev is None:
        q_prev = np.zeros(n)
    q_prev = check_array("q_prev", q_prev, (Ellipsis, n))
    q_raw, rate_raw, speed = raw_steering(geometry, tw, hold_speed)
    steer, rate = continuous_steering(geometry, q_raw, rate_raw, q_prev)
    return WheelCommands(steer=steer, wheel_rate=rate, module_speed=speed, held=~np.isfinite(q_raw))


def inverse_kinematics_trajectory(geometry: WheelBaseGeometry, twists, q0=None,
                                  hold_speed: float = DEFAULT_HOLD_SPEED) -> WheelCommands:
    """Sequential inverse kinematics along a trajectory: sample ``t`` continues from ``t - 1``.

    ``twists`` ``(T, 3)`` body twists; ``q0`` ``(N,)`` initial steering (default zeros).
    Returns :class:`WheelCommands` with ``(T, N)`` arrays.
    """
    tw = check_array("twists", twists, (None, 3))
    n = geometry.n_modules
    q = np.zeros(n) if q0 is None else check_array("q0", q0, (n,))
    q_raw, rate_raw, speed = raw_steering(geometry, tw, hold_speed)
    steer = np.empty_like(q_raw)
    rate = np.empty_like(rate_raw)
    for t in range(tw.shape[0]):
        q, r = continuous_steering(geometry, q_raw[t], rate_raw[t], q)
        steer[t], rate[t] = q, r
    return WheelCommands(steer=steer, wheel_rate=rate, module_speed=speed, held=~np.isfinite(q_raw))


def forward_kinematics(geometry: WheelBaseGeometry, steer, wheel_rate) -> TwistEstimate:
    """Least-squares body twist from measured steering angles and wheel rates (odometry).

    ``steer`` ``(..., N)`` rad and ``wheel_rate`` ``(..., N)`` rad/s; returns a
    :class:`TwistEstimate` with ``twist`` ``(..., 3)``. The normal matrix does not depend on
    the steering angles, so the estimate is equally well conditioned for parallel wheels.
    """
    n = geometry.n_modules
    q = check_array("steer", steer, (Ellipsis, n))
    w = check_array("wheel_rate", wheel_rate, (Ellipsis, n))
    q, w = np.broadcast_arrays(q, w)
    speed = w * geometry.wheel_radius
    v = np.stack([speed * np.cos(q), speed * np.sin(q)], axis=-1)  # (..., N, 2)
    b = v.reshape(v.shape[:-2] + (2 * n,))
    A = _lsq_matrix(geometry.P)
    pinv = np.linalg.pinv(A)  # (3, 2N)
    twist = b @ pinv.T
    res = b - twist @ A.T
    rms = np.sqrt(np.mean(res**2, axis=-1))
    return TwistEstimate(twist=twist, residual=rms)


def _broadcastable(name_a: str, a: np.ndarray, name_b: str, twists: np.ndarray) -> None:
    """Headings ``a`` must broadcast against the twists' leading dimensions."""
    try:
        np.broadcast_shapes(a.shape, twists.shape[:-1])
    except ValueError:
        raise InvalidInput(f"{name_a} (shape {a.shape}) must broadcast against the leading dimensions of {name_b} "
                           f"{twists.shape[:-1]}") from None


def body_twists_from_world(yaw, world_twists) -> np.ndarray:
    """Rotate world twists ``[x_dot, y_dot, yaw_rate]`` ``(..., 3)`` into body twists at
    headings ``yaw`` ``(...)`` rad."""
    th = check_array("yaw", yaw, None)
    wt = check_array("world_twists", world_twists, (Ellipsis, 3))
    _broadcastable("yaw", th, "world_twists", wt)
    c, s = np.cos(th), np.sin(th)
    vx = c * wt[..., 0] + s * wt[..., 1]
    vy = -s * wt[..., 0] + c * wt[..., 1]
    return np.stack(np.broadcast_arrays(vx, vy, wt[..., 2]), axis=-1)


def world_twists_from_body(yaw, body_twists) -> np.ndarray:
    """Inverse of :func:`body_twists_from_world`; ``(..., 3)``."""
    th = check_array("yaw", yaw, None)
    bt = check_array("body_twists", body_twists, (Ellipsis, 3))
    _broadcastable("yaw", th, "body_twists", bt)
    c, s = np.cos(th), np.sin(th)
    xd = c * bt[..., 0] - s * bt[..., 1]
    yd = s * bt[..., 0] + c * bt[..., 1]
    return np.stack(np.broadcast_arrays(xd, yd, bt[..., 2]), axis=-1)


def twists_from_path(velocity, acceleration) -> np.ndarray:
    """World twists for a base whose heading follows its path (eq. 3.1-3.3).

    ``velocity`` ``(..., 2)`` and ``acceleration`` ``(..., 2)`` of the path point (m/s, m/s^2).
    ``V = |p_dot|`` (eq. 3.1), the signed curvature ``kappa = (x_dot y_ddot - y_dot x_ddot) /
    V^3`` (``1/R`` of eq. 3.2) and the yaw rate ``V kappa = V / R`` (eq. 3.3). Where ``V = 0``
    the yaw rate is 0. Returns ``(..., 3)`` ``[x_dot, y_dot, yaw_rate]``.
    """
    v = check_array("velocity", velocity, (Ellipsis, 2))
    a = check_array("acceleration", acceleration, (Ellipsis, 2))
    v, a = np.broadcast_arrays(v, a)
    V2 = v[..., 0] ** 2 + v[..., 1] ** 2
    cross = v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw_rate = np.where(V2 > 0, cross / np.where(V2 > 0, V2, 1.0), 0.0)  # V * kappa = cross / V^2
    return np.concatenate([v, yaw_rate[..., None]], axis=-1)


def integrate_odometry(pose0, body_twists, dt) -> np.ndarray:
    """Integrate body twists held constant over steps ``dt`` on SE(2).

    ``pose0`` a :class:`~cocoa_db.spatial.BasePose` or ``(3,)`` ``[x, y, yaw]``; ``body_twists``
    ``(T, 3)``; ``dt`` scalar s or ``(T,)``. Returns poses ``(T + 1, 3)`` ``[x, y, yaw]`` (the
    first is ``pose0``). Exact for a twist constant over each step (the SE(2) exponential), so
    the odometry error is that of the measurement.
    """
    p = BasePose.from_value(pose0, "pose0").as_array()
    tw = check_array("body_twists", body_twists, (None, 3))
    dt = check_array("dt", dt, None)
    if dt.shape not in ((), (tw.shape[0],)):
        raise InvalidInput(f"dt must be a scalar or have shape ({tw.shape[0]},) like body_twists, got {dt.shape}")
    dts = np.broadcast_to(dt, (tw.shape[0],))
    if np.any(dts < 0):
        raise InvalidInput(f"dt must be >= 0 s, got {dts.min():g}")
    out = np.empty((tw.shape[0] + 1, 3))
    out[0] = p
    x, y, yaw = p
    for i in range(tw.shape[0]):
        vx, vy, w = tw[i]
        h = dts[i]
        phi = w * h
        if abs(phi) < 1e-6:
            s_ = 1.0 - phi * phi / 6.0  # sin(phi)/phi
            c_ = phi / 2.0 - phi**3 / 24.0  # (1 - cos(phi))/phi
        else:
            s_ = math.sin(phi) / phi
            c_ = (1.0 - math.cos(phi)) / phi
        # displacement in the start-of-step body frame
        dx = h * (s_ * vx - c_ * vy)
        dy = h * (c_ * vx + s_ * vy)
        ct, st = math.cos(yaw), math.sin(yaw)
        x += ct * dx - st * dy
        y += st * dx + ct * dy
        yaw += phi
        out[i + 1] = (x, y, yaw)
    return out


def steering_flips(steer, threshold: float = math.pi / 2) -> np.ndarray:
    """Indices ``(t, i)`` where the steering of module ``i`` jumps by more than ``threshold``
    between samples ``t - 1`` and ``t``. ``steer`` ``(T, N)``; returns ``(K, 2)`` ints."""
    q = check_array("steer", steer, (None, None))
    jumps = np.abs(np.diff(q, axis=0)) > threshold
    idx = np.argwhere(jumps)
    idx[:, 0] += 1
    return idx

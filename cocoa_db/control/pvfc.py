"""Passive velocity field control of the holonomic base (thesis Section 3.5, eq. 3.10-3.25).

The base is a planar rigid body, ``q = [x, y, yaw]`` (the floor pose of
:class:`~cocoa_db.spatial.BasePose`; the thesis writes the yaw ``theta``) with
``M = diag(m, m, I)`` and no Coriolis terms (``C = 0``); a fictitious flywheel of inertia ``M_F``
is appended, giving the augmented system ``q_bar = [x, y, yaw, q_F]``, ``M_bar = diag(m, m, I, M_F)``.

Velocity field (eq. 3.10-3.11) around the contour point ``f(s*)`` tracked by
:class:`~cocoa_db.contour.ClosestPointTracker`:

    V_xy    = v t(s*) - chi (r - f(s*))        t = f'/|f'| the unit tangent
    V_yaw   = -chi_yaw sin(yaw - yaw_ref(s*))

(smooth, periodic and bounded, so a large heading error cannot exhaust the field energy) with
``yaw_ref`` the tangent heading (``heading="tangent"``) or a constant. The sign of the
normal term is written out: the thesis's ``chi (r - f)`` with ``chi < 0``. The flywheel
velocity (eq. 3.16) ``V_F = sqrt(2 (E_bar - V^T M V / 2) / M_F)`` makes the augmented field's
kinetic energy the constant ``E_bar`` (eq. 3.17-3.18).

Control law (eq. 3.19-3.24), with ``p = M_bar q_bar_dot``, ``P = M_bar V_bar`` and
``w = M_bar V_bar_dot`` (``C_bar = 0``), ``V_bar_dot`` the derivative of the field along the
motion (eq. 3.25, including the tracker's ``s_dot``):

    tau_bar = Omega q_bar_dot,  Omega = (w P^T - P w^T) / (2 E_bar) + gamma (P p^T - p P^T).

``Omega`` is skew-symmetric, so the controller's power ``q_bar_dot^T Omega q_bar_dot`` is
identically zero: the closed loop exchanges energy between base and flywheel and is passive with
respect to the external force (eq. 3.13). With no external force the augmented kinetic energy
is constant and the velocity converges to ``rho V_bar``, ``rho = sqrt(K_bar / E_bar)``
(eq. 3.14).

Integrator: an energy-consistent linearly-implicit midpoint scheme. Per step of length ``h``,
an explicit half step predicts the midpoint state; ``Omega``, the force ``F`` and the damping
``B`` at that midpoint then give the velocity update

    (M_bar - h/2 Omega + h/2 B) v_{k+1} = (M_bar + h/2 Omega - h/2 B) v_k + h F,

and ``q_{k+1} = q_k + h (v_k + v_{k+1}) / 2``. Because ``Omega`` is exactly skew (in floating
point too: ``a_i b_j - b_i a_j``), this update satisfies, to round-off,

    K_{k+1} - K_k = h F . v_mid - h v_mid^T B v_mid,     v_mid = (v_k + v_{k+1}) / 2,

so the kinetic-energy change equals the external work computed by the same midpoint quadrature,
minus the dissipation. The scheme is second-order accurate in ``h`` for the trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.contour import ClosestPointTracker, Contour, TrackerConfig
from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.validate import check_array, check_choice, check_fields, check_number

__all__ = [
    "PVFCConfig",
    "ForceWindow",
    "THESIS_FORCE_WINDOWS",
    "SimulationConfig",
    "FieldState",
    "PVFC",
    "PVFCResult",
    "simulate",
]


@dataclass(frozen=True)
class PVFCConfig:
    """PVFC parameters. Base mass and yaw inertia are CoCoA's URDF values (the thesis gives
    none): 60 kg and ``m (0.7^2 + 0.7^2) / 12 = 4.9`` kg m^2 for the 0.70 m square base."""

    #: base mass m, kg (> 0)
    mass: float = 60.0
    #: base yaw inertia I about the vertical through the centre, kg m^2 (> 0)
    yaw_inertia: float = 4.9
    #: fictitious flywheel inertia M_F, kg (its coordinate is in m) (> 0)
    flywheel_inertia: float = 10.0
    #: augmented-field energy E_bar, J (> m v^2 / 2)
    energy: float = 20.0
    #: tangential field speed v, m/s (> 0)
    speed: float = 0.4
    #: normal field gain chi, 1/s (> 0): V_perp = -chi (r - f(s*))
    normal_gain: float = 1.0
    #: heading reference: "tangent" (face along the contour) or "fixed"
    heading: str = "tangent"
    #: heading field gain chi_yaw, 1/s (> 0)
    heading_gain: float = 1.0
    #: heading for heading="fixed", rad
    fixed_heading: float = 0.0
    #: convergence gain gamma of eq. 3.21, 1/(J s) (any sign; > 0 converges to +rho V)
    coupling_gain: float = 0.1
    #: closest-point tracker settings
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self):
        check_fields(self, ("mass", "yaw_inertia", "flywheel_inertia", "energy", "speed", "normal_gain", "heading_gain"),
                     check_number, positive=True)
        check_fields(self, ("fixed_heading", "coupling_gain"), check_number)
        check_choice("heading", self.heading, ("tangent", "fixed"))
        if not isinstance(self.tracker, TrackerConfig):
            raise InvalidInput(f"tracker must be a TrackerConfig, got {type(self.tracker).__name__}")
        on_contour = 0.5 * self.mass * self.speed**2
        if self.energy <= on_contour:
            raise InvalidInput(
                f"energy must exceed the field's kinetic energy on the contour, m v^2 / 2 = "
                f"{on_contour:.4g} J (mass={self.mass:g} kg, speed={self.speed:g} m/s), got {self.energy:g} J"
            )


@dataclass(frozen=True)
class ForceWindow:
    """An external force applied to the base centre during ``[t_start, t_end)``.

    ``kind="tangential"``: ``magnitude`` times the contour's unit tangent at ``s*`` (negative
    opposes the motion along the contour); ``"normal"``: times the left unit normal;
    ``"world"``: ``magnitude`` times the fixed unit vector ``direction``.
    """

    #: start time, s
    t_start: float
    #: end time, s (> t_start)
    t_end: float
    #: "tangential", "normal" or "world"
    kind: str = "tangential"
    #: force, N (signed)
    magnitude: float = 10.0
    #: direction for kind="world", (2,) unit vector
    direction: tuple = (1.0, 0.0)

    def __post_init__(self):
        check_number("ForceWindow.t_start", self.t_start, nonnegative=True)
        check_number("ForceWindow.t_end", self.t_end)
        if self.t_end <= self.t_start:
            raise InvalidInput(f"t_end must be > t_start ({self.t_start:g} s), got {self.t_end:g} s")
        check_choice("kind", self.kind, ("tangential", "normal", "world"))
        check_number("ForceWindow.magnitude", self.magnitude)
        d = check_array("direction", self.direction, (2,))
        n = float(np.linalg.norm(d))
        if n == 0:
            raise InvalidInput("direction must be a non-zero (2,) vector, got [0, 0]")
        object.__setattr__(self, "direction", (float(d[0] / n), float(d[1] / n)))

    def active(self, t: float) -> bool:
        return self.t_start <= t < self.t_end


#: the force windows of Section 3.5: tangential 1-7 s, negative tangential 15-17 s, normal 30-36 s
THESIS_FORCE_WINDOWS = (
    ForceWindow(1.0, 7.0, "tangential", 5.0),
    ForceWindow(15.0, 17.0, "tangential", -8.0),
    ForceWindow(30.0, 36.0, "normal", 15.0),
)


@dataclass(frozen=True)
class SimulationConfig:
    """A PVFC run: duration, step, disturbances, damping and the initial state."""

    #: simulated time, s (> 0)
    duration: float = 50.0
    #: integration step h, s (> 0)
    dt: float = 0.002
    #: external force windows
    windows: tuple = THESIS_FORCE_WINDOWS
    #: viscous damping on x and y, N s/m (>= 0)
    damping: float = 0.0
    #: viscous damping on the yaw, N m s/rad (>= 0)
    yaw_damping: float = 0.0
    #: contour parameter of the start point
    s0: float = 0.0
    #: initial offset of the base from f(s0) along the left normal, m
    initial_offset: float = 0.1
    #: initial augmented kinetic energy, all in the flywheel with the base at rest, J (> 0);
    #: None: the field energy E_bar (so rho -> 1)
    initial_energy: float | None = None

    def __post_init__(self):
        check_fields(self, ("duration", "dt"), check_number, positive=True)
        if self.dt > self.duration:
            raise InvalidInput(f"dt must be <= duration ({self.duration:g} s), got {self.dt:g} s")
        check_fields(self, ("damping", "yaw_damping"), check_number, nonnegative=True)
        check_fields(self, ("s0", "initial_offset"), check_number)
        if self.initial_energy is not None:
            check_number("SimulationConfig.initial_energy", self.initial_energy, positive=True)
        windows = tuple(self.windows)
        for w in windows:
            if not isinstance(w, ForceWindow):
                raise InvalidInput(f"windows must hold ForceWindow items, got {type(w).__name__}")
        object.__setattr__(self, "windows", windows)

    @property
    def damped(self) -> bool:
        return self.damping > 0 or self.yaw_damping > 0


@dataclass
class FieldState:
    """The augmented field and its derivative at one state.

    ``V`` (4,) augmented field ``[V_x, V_y, V_yaw, V_F]``; ``V_dot`` (4,) its derivative along
    the motion (eq. 3.25); ``s_dot`` the tracker rate; ``error`` (2,) ``r - f(s)`` in m;
    ``tangent`` and ``normal`` (2,) unit vectors at ``s``.
    """

    V: np.ndarray
    V_dot: np.ndarray
    s_dot: float
    error: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray


class PVFC:
    """The PVFC law of eq. 3.19-3.24 for a planar base on a contour."""

    def __init__(self, contour: Contour, config: PVFCConfig = PVFCConfig()):
        if not isinstance(contour, Contour):
            raise InvalidInput(f"contour must be a Contour, got {type(contour).__name__}")
        if not isinstance(config, PVFCConfig):
            raise InvalidInput(f"config must be a PVFCConfig, got {type(config).__name__}")
        self.contour = contour
        self.config = config
        self.tracker = ClosestPointTracker(contour, config.tracker)
        c = config
        #: augmented inertia diag(m, m, I, M_F), (4,)
        self.M_bar = np.array([c.mass, c.mass, c.yaw_inertia, c.flywheel_inertia])

    def field(self, q, v_bar, s: float) -> FieldState:
        """Augmented field ``V_bar(q, s)`` at the base pose ``q (3,)`` ``[x, y, yaw]`` and
        ``V_bar_dot`` along the velocity ``v_bar (4,)``."""
        c = self.config
        x, y, yaw = float(q[0]), float(q[1]), float(q[2])
        xd, yd, yaw_rate = float(v_bar[0]), float(v_bar[1]), float(v_bar[2])
        f, d1, d2 = self.contour.derivatives(s)
        fx, fy = float(f[0]), float(f[1])
        ax, ay = float(d1[0]), float(d1[1])  # f'
        bx, by = float(d2[0]), float(d2[1])  # f''
        L2 = ax * ax + ay * ay
        L = math.sqrt(L2)
        tx, ty = ax / L, ay / L
        ex, ey = x - fx, y - fy
        # closest-point tracker, s_dot = (f'.r_dot + K g) / D
        D = L2 - (bx * ex + by * ey)
        if D < c.tracker.min_denominator * L2:
            self.tracker.rate(s, (x, y), (xd, yd))  # raises PlanningFailed with the details
        s_dot = (ax * xd + ay * yd + c.tracker.gain * (ax * ex + ay * ey)) / D
        # translational field, eq. 3.10-3.11
        Vx = c.speed * tx - c.normal_gain * ex
        Vy = c.speed * ty - c.normal_gain * ey
        # heading field
        if c.heading == "tangent":
            phi = math.atan2(ty, tx)
            dphi = (ax * by - ay * bx) / L2
        else:
            phi, dphi = c.fixed_heading, 0.0
        sin_e, cos_e = math.sin(yaw - phi), math.cos(yaw - phi)
        V_yaw = -c.heading_gain * sin_e  # smooth, periodic, bounded by chi_yaw
        # flywheel, eq. 3.16
        KV = 0.5 * c.mass * (Vx * Vx + Vy * Vy) + 0.5 * c.yaw_inertia * V_yaw * V_yaw
        rem = c.energy - KV
        if rem <= 0:
            raise PlanningFailed(
                f"PVFC field energy V^T M V / 2 = {KV:.4g} J reached E_bar = {c.energy:g} J at "
                f"contour error {math.hypot(ex, ey):.4g} m: raise PVFCConfig.energy or reduce the disturbance",
                reason="energy_too_low",
            )
        VF = math.sqrt(2.0 * rem / c.flywheel_inertia)
        # derivative along the motion, eq. 3.25
        tpx = (bx - tx * (tx * bx + ty * by)) / L  # dt/ds
        tpy = (by - ty * (tx * bx + ty * by)) / L
        Vx_d = c.speed * tpx * s_dot - c.normal_gain * (xd - ax * s_dot)
        Vy_d = c.speed * tpy * s_dot - c.normal_gain * (yd - ay * s_dot)
        V_yaw_d = -c.heading_gain * cos_e * (yaw_rate - dphi * s_dot)
        VF_d = -(c.mass * (Vx * Vx_d + Vy * Vy_d) + c.yaw_inertia * V_yaw * V_yaw_d) / (c.flywheel_inertia * VF)
        return FieldState(
            V=np.array([Vx, Vy, V_yaw, VF]),
            V_dot=np.array([Vx_d, Vy_d, V_yaw_d, VF_d]),
            s_dot=s_dot,
            error=np.array([ex, ey]),
            tangent=np.array([tx, ty]),
            normal=np.array([-ty, tx]),
        )

    def skew_matrix(self, q, v_bar, s: float):
        """``Omega`` (4, 4) of the control law ``tau_bar = Omega v_bar`` and the
        :class:`FieldState` it was computed from."""
        fs = self.field(q, v_bar, s)
        M = self.M_bar
        w = M * fs.V_dot  # eq. 3.24 with C_bar = 0
        P = M * fs.V  # eq. 3.23
        p = M * np.asarray(v_bar, dtype=float)  # eq. 3.22
        Omega = (np.outer(w, P) - np.outer(P, w)) / (2.0 * self.config.energy)  # eq. 3.20
        Omega += self.config.coupling_gain * (np.outer(P, p) - np.outer(p, P))  # eq. 3.21
        return Omega, fs

    def control(self, q, v_bar, s: float) -> np.ndarray:
        """Augmented control force ``tau_bar`` (4,): ``[F_x (N), F_y (N), torque (N m),
        flywheel force (N)]`` (eq. 3.19). The first three act on the base, the last on the
        fictitious flywheel."""
        q = check_array("q", q, (3,))
        v_bar = check_array("v_bar", v_bar, (4,))
        Omega, _ = self.skew_matrix(q, v_bar, float(s))
        return Omega @ v_bar


@dataclass
class PVFCResult:
    """A PVFC run, sampled at ``T`` instants ``t`` (T,).

    ``q`` (T, 3) ``[x, y, yaw]``; ``v_bar`` (T, 4) augmented velocity; ``s`` (T,) tracked
    contour parameter (unwrapped); ``reference`` (T, 2) ``f(s)``; ``contour_error`` (T, 2)
    ``r - f(s)`` (m); ``force`` (T, 2) external force at the sample (N);
    ``kinetic_energy`` (T,) augmented ``v_bar^T M_bar v_bar / 2``, split into
    ``base_energy`` and ``flywheel_energy`` (J); ``work`` (T,) cumulative external work by the
    integrator's midpoint quadrature; ``dissipated`` (T,) cumulative damping loss;
    ``controller_work`` (T,) cumulative ``h v_mid^T Omega v_mid`` (zero but for round-off).
    """

    t: np.ndarray
    q: np.ndarray
    v_bar: np.ndarray
    s: np.ndarray
    reference: np.ndarray
    contour_error: np.ndarray
    force: np.ndarray
    kinetic_energy: np.ndarray
    base_energy: np.ndarray
    flywheel_energy: np.ndarray
    work: np.ndarray
    dissipated: np.ndarray
    controller_work: np.ndarray
    config: PVFCConfig
    sim_config: SimulationConfig
    contour_name: str = ""
    contour: Contour | None = None

    @property
    def energy_balance_error(self) -> np.ndarray:
        """``K(t) - K(0) - W(t) + D(t)`` (T,) in J: zero for an exact passive bookkeeping."""
        return self.kinetic_energy - self.kinetic_energy[0] - self.work + self.dissipated

    @property
    def passivity_error(self) -> float:
        """``max_t |K(t) - K(0) - W(t) + D(t)|`` relative to ``max(K(0), max|W|, max D)``."""
        scale = max(float(self.kinetic_energy[0]), float(np.abs(self.work).max()), float(self.dissipated.max()))
        return float(np.abs(self.energy_balance_error).max() / scale)

    @property
    def contour_error_norm(self) -> np.ndarray:
        """``|r - f(s)|`` (T,) in m."""
        return np.linalg.norm(self.contour_error, axis=-1)

    def at(self, t: float) -> int:
        """Index of the sample nearest to time ``t`` (s)."""
        return int(np.argmin(np.abs(self.t - t)))

    def summary(self) -> dict:
        """Key numbers as a JSON-friendly dict."""
        e = self.contour_error_norm
        out = {
            "contour": self.contour_name,
            "duration_s": float(self.t[-1]),
            "dt_s": self.sim_config.dt,
            "damping_N_s_per_m": self.sim_config.damping,
            "yaw_damping_N_m_s": self.sim_config.yaw_damping,
            "kinetic_energy_start_J": float(self.kinetic_energy[0]),
            "kinetic_energy_end_J": float(self.kinetic_energy[-1]),
            "external_work_J": float(self.work[-1]),
            "dissipated_J": float(self.dissipated[-1]),
            "controller_work_J": float(self.controller_work[-1]),
            "passivity_error_relative": self.passivity_error,
            "max_contour_error_m": float(e.max()),
            "final_contour_error_m": float(e[-1]),
            "windows": [],
        }
        for w in self.sim_config.windows:
            i0, i1 = self.at(w.t_start), self.at(w.t_end)
            out["windows"].append({
                "kind": w.kind, "t_start_s": w.t_start, "t_end_s": w.t_end, "magnitude_N": w.magnitude,
                "work_J": float(self.work[i1] - self.work[i0]),
                "energy_change_J": float(self.kinetic_energy[i1] - self.kinetic_energy[i0]),
                "max_contour_error_m": float(e[i0:i1 + 1].max()) if i1 > i0 else float(e[i0]),
            })
        return out


def _force(windows, t: float, fs: FieldState) -> np.ndarray:
    F = np.zeros(2)
    for w in windows:
        if w.active(t):
            if w.kind == "tangential":
                F += w.magnitude * fs.tangent
            elif w.kind == "normal":
                F += w.magnitude * fs.normal
            else:
                F += w.magnitude * np.asarray(w.direction)
    return F


def simulate(contour: Contour, config: PVFCConfig = PVFCConfig(),
             sim: SimulationConfig = SimulationConfig(), contour_name: str = "") -> PVFCResult:
    """Simulate the base under PVFC with the external forces of ``sim.windows``.

    The base starts at rest at ``f(s0) + initial_offset * n(s0)`` with the tangent (or fixed)
    heading; all the initial energy is in the flywheel. On an open contour the run ends when
    the tracked point reaches the contour's end. See the module docstring for the
    integrator and its energy identity. Raises :class:`~cocoa_db.errors.PlanningFailed` if the
    tracker loses the contour or the field energy exceeds ``E_bar``.
    """
    if not isinstance(sim, SimulationConfig):
        raise InvalidInput(f"sim must be a SimulationConfig, got {type(sim).__name__}")
    ctl = PVFC(contour, config)
    M = ctl.M_bar
    B = np.array([sim.damping, sim.damping, sim.yaw_damping, 0.0])
    h = sim.dt
    n_steps = int(round(sim.duration / h))
    T = n_steps + 1

    p0 = contour.point(sim.s0) + sim.initial_offset * contour.unit_normal(sim.s0)
    s = float(contour.closest(p0, s_guess=sim.s0))
    yaw0 = float(contour.tangent_angle(s)) if config.heading == "tangent" else config.fixed_heading
    q = np.array([p0[0], p0[1], yaw0])
    E0 = config.energy if sim.initial_energy is None else sim.initial_energy
    v = np.array([0.0, 0.0, 0.0, math.sqrt(2.0 * E0 / config.flywheel_inertia)])

    ts = np.arange(T) * h
    Q = np.empty((T, 3)); Vb = np.empty((T, 4)); S = np.empty(T); REF = np.empty((T, 2))
    FRC = np.zeros((T, 2)); W = np.zeros(T); DIS = np.zeros(T); CW = np.zeros(T)
    windows = sim.windows
    eye_h2 = 0.5 * h

    Omega, fs = ctl.skew_matrix(q, v, s)
    for k in range(T):
        Q[k], Vb[k], S[k] = q, v, s
        REF[k] = q[:2] - fs.error
        t = ts[k]
        FRC[k] = _force(windows, t, fs)
        if k == n_steps:
            break
        if not contour.closed and s >= contour.s_max:
            end = k + 1  # an open contour ends the run when its end point is reached
            ts, Q, Vb, S, REF, FRC, W, DIS, CW = (a[:end] for a in (ts, Q, Vb, S, REF, FRC, W, DIS, CW))
            break
        # explicit half step to the midpoint
        F4 = np.zeros(4); F4[:2] = FRC[k]
        a = (Omega @ v + F4 - B * v) / M
        v_h = v + eye_h2 * a
        q_h = q + eye_h2 * v[:3]
        s_h = s + eye_h2 * fs.s_dot
        Om_h, fs_h = ctl.skew_matrix(q_h, v_h, s_h)
        Fm = np.zeros(4); Fm[:2] = _force(windows, t + eye_h2, fs_h)
        # linearly implicit midpoint (Cayley) update: exact energy identity
        A = np.diag(M + eye_h2 * B) - eye_h2 * Om_h
        rhs = (M - eye_h2 * B) * v + eye_h2 * (Om_h @ v) + h * Fm
        v_new = np.linalg.solve(A, rhs)
        v_mid = 0.5 * (v + v_new)
        W[k + 1] = W[k] + h * float(Fm @ v_mid)
        DIS[k + 1] = DIS[k] + h * float(v_mid @ (B * v_mid))
        CW[k + 1] = CW[k] + h * float(v_mid @ (Om_h @ v_mid))
        # tracker rate at the midpoint state with the midpoint velocity
        s_rate = _tracker_rate(ctl, q_h, v_mid, s_h)
        q = q + h * v_mid[:3]
        s = s + h * s_rate
        v = v_new
        Omega, fs = ctl.skew_matrix(q, v, s)

    K_base = 0.5 * (M[:3] * Vb[:, :3] ** 2).sum(axis=1)
    K_fly = 0.5 * M[3] * Vb[:, 3] ** 2
    return PVFCResult(
        t=ts, q=Q, v_bar=Vb, s=S, reference=REF, contour_error=Q[:, :2] - REF, force=FRC,
        kinetic_energy=K_base + K_fly, base_energy=K_base, flywheel_energy=K_fly,
        work=W, dissipated=DIS, controller_work=CW, config=config, sim_config=sim,
        contour_name=contour_name, contour=contour,
    )


def _tracker_rate(ctl: PVFC, q, v, s: float) -> float:
    c = ctl.config.tracker
    f, d1, d2 = ctl.contour.derivatives(s)
    e = np.asarray(q[:2]) - f
    D = float(d1 @ d1 - d2 @ e)
    if D < c.min_denominator * float(d1 @ d1):
        ctl.tracker.rate(s, q[:2], v[:2])  # raises with the details
    return float(d1 @ v[:2] + c.gain * (d1 @ e)) / D


#: file names of the figures written by :func:`save_figures`, keyed by the thesis figure
FIGURE_FILES = {
    "3.24": "fig3_24_contour_path.png",
    "3.26": "fig3_26_x_tracking.png",
    "3.27": "fig3_27_x_contour_error.png",
    "3.28": "fig3_28_y_tracking.png",
    "3.29": "fig3_29_y_contour_error.png",
    "3.30": "fig3_30_kinetic_energy.png",
    "3.31": "fig3_31_kinetic_energy_damped.png",
}


def save_figures(undamped: PVFCResult, damped: PVFCResult | None, out_dir) -> dict:
    """Write the PNGs of Figs. 3.24 and 3.26-3.31 into ``out_dir`` (created if needed).

    Figs. 3.24-3.30 come from ``undamped``; Fig. 3.31 from ``damped`` (skipped when None).
    Returns ``{figure number: path}``. Uses matplotlib's Agg backend.
    """
    import os

    plt = _pyplot()
    os.makedirs(out_dir, exist_ok=True)
    r = undamped
    paths = {}

    def save(num, fig):
        p = os.path.join(out_dir, FIGURE_FILES[num])
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths[num] = p

    save("3.24", _contour_path_figure(plt, r))
    for num, j, name in (("3.26", 0, "x"), ("3.28", 1, "y")):
        save(num, _tracking_figure(plt, r, num, j, name))
    for num, j, name in (("3.27", 0, "x"), ("3.29", 1, "y")):
        save(num, _contour_error_figure(plt, r, num, j, name))
    save("3.30", _energy_figure(plt, r, "Fig. 3.30: kinetic energy of the augmented system, no damping"))
    if damped is not None:
        save("3.31", _energy_figure(plt, damped, f"Fig. 3.31: kinetic energy with damping {damped.sim_config.damping:g} N s/m, "
                                                  f"{damped.sim_config.yaw_damping:g} N m s/rad"))
    return paths


def _pyplot():
    """matplotlib.pyplot on the Agg backend."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - matplotlib is a dependency
        from cocoa_db.errors import MissingDependency

        raise MissingDependency(f"the PVFC figures need matplotlib (pip install matplotlib): {exc}") from None
    return plt


def _shade_windows(ax, res: PVFCResult) -> None:
    """Shade the force windows of a run on a time axis."""
    colors = {"tangential": "tab:green", "normal": "tab:orange", "world": "tab:purple"}
    for w in res.sim_config.windows:
        lab = f"{w.kind} {w.magnitude:+g} N"
        ax.axvspan(w.t_start, min(w.t_end, res.t[-1]), color=colors[w.kind], alpha=0.12, label=lab)


def _contour_path_figure(plt, r: PVFCResult):
    """Fig. 3.24: the reference contour and the base path, red where an external force acts."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    ref = r.contour.sample(1500) if r.contour is not None else r.reference
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference contour")
    ax.plot(r.q[:, 0], r.q[:, 1], "tab:blue", lw=1.0, label="base path")
    ax.plot(r.q[0, 0], r.q[0, 1], "o", color="tab:blue", label="start")
    active = np.linalg.norm(r.force, axis=1) > 0
    ax.plot(np.where(active, r.q[:, 0], np.nan), np.where(active, r.q[:, 1], np.nan), "tab:red", lw=2.0,
            alpha=0.6, label="external force on")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]")
    ax.set_title(f"Fig. 3.24: reference contour and path ({r.contour_name})")
    ax.legend(loc="best", fontsize=8)
    return fig


def _tracking_figure(plt, r: PVFCResult, num: str, j: int, name: str):
    """Figs. 3.26 and 3.28: reference and actual coordinate ``j`` (``name``) over time."""
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.plot(r.t, r.reference[:, j], "k--", lw=1.2, label=f"reference {name} = f_{name}(s*)")
    ax.plot(r.t, r.q[:, j], "tab:blue", lw=1.0, label=f"actual {name}")
    _shade_windows(ax, r)
    ax.set_xlabel("t [s]"); ax.set_ylabel(f"{name} [m]")
    ax.set_title(f"Fig. {num}: reference and actual position along {name}")
    ax.legend(loc="best", fontsize=8)
    return fig


def _contour_error_figure(plt, r: PVFCResult, num: str, j: int, name: str):
    """Figs. 3.27 and 3.29: contour error along coordinate ``j`` (``name``) over time, mm."""
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.plot(r.t, 1e3 * r.contour_error[:, j], "tab:red", lw=1.0)
    _shade_windows(ax, r)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("t [s]"); ax.set_ylabel(f"e_{name} [mm]")
    ax.set_title(f"Fig. {num}: contour error along {name}")
    ax.legend(loc="best", fontsize=8)
    return fig


def _energy_figure(plt, res: PVFCResult, title: str):
    """Figs. 3.30 and 3.31: the augmented kinetic energy against ``K(0)`` plus the external work."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    ax.plot(res.t, res.kinetic_energy, "tab:blue", lw=1.6, label="augmented kinetic energy K")
    ax.plot(res.t, res.kinetic_energy[0] + res.work, "k--", lw=1.0, label="K(0) + external work")
    if res.sim_config.damped:
        ax.plot(res.t, res.kinetic_energy[0] + res.work - res.dissipated, ":", color="tab:red", lw=1.4,
                label="K(0) + work - dissipation")
    ax.plot(res.t, res.base_energy, color="tab:gray", lw=0.8, label="base")
    ax.plot(res.t, res.flywheel_energy, color="tab:olive", lw=0.8, label="flywheel")
    _shade_windows(ax, res)
    ax.set_xlabel("t [s]"); ax.set_ylabel("energy [J]")
    ax.set_title(f"{title}\nK(t) - K(0) - W(t) + D(t): max {res.passivity_error:.1e} relative", fontsize=10)
    ax.legend(loc="best", fontsize=7, ncol=2)
    return fig

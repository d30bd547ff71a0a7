"""Head Injury Criterion of a mass-spring-mass impact (thesis Section 2.1.4, eq. 2.4-2.12).

A robot link of effective mass ``m1`` moving at ``v1`` hits an unconstrained head of mass
``m2`` through a contact stiffness ``k``. While in contact the head acceleration in g is
(eq. 2.5-2.6)

    a_hat(t) = A sin(omega t),  0 <= t <= T = pi / omega,
    omega = sqrt((m1 + m2) k / (m1 m2)),   A = m1 v1 omega / ((m1 + m2) g),

and the HIC over windows no longer than ``dt_max`` (eq. 2.4) has the closed form (eq. 2.7-2.9)

    HIC(dt_max) = 2 A^(5/2) omega^-1 alpha^(-3/2) sin(alpha)^(5/2),
    alpha = min(alpha*, omega dt_max / 2),   3 sin(alpha*) = 5 alpha* cos(alpha*).

The thesis's short-impact form (eq. 2.10-2.11) takes ``alpha = alpha*`` (coefficient
``2 alpha*^-1.5 sin(alpha*)^2.5 = 1.303``); it holds only while the optimal window
``2 alpha* / omega`` fits in ``dt_max``, i.e. for impact durations ``T <= pi dt_max / (2
alpha*)`` = 22.38 ms for HIC_15. :func:`hic_closed_form` reports when it does not hold and by
how much the short form then overestimates.

``HIC_pub`` (eq. 2.12, units m^2.5 s^-4) is the same integral with the acceleration in m/s^2
and the window the whole impact, ``alpha = pi / 2``: its coefficient ``2 (pi/2)^-1.5 = 1.016``.

:func:`simulate_impact` integrates the impact numerically (contact force ``k max(x1 - x2, 0)``)
and :func:`hic_numeric` maximises eq. 2.4 over a sampled acceleration trace, an independent
check of the closed form. :func:`max_tool_speed` inverts the closed form (HIC grows as
``v1^2.5``) for the arm time parameterisation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_int, check_number

__all__ = [
    "G",
    "ALPHA_STAR",
    "SHORT_IMPACT_COEFFICIENT",
    "PUB_COEFFICIENT",
    "ImpactModel",
    "HICResult",
    "ImpactTrace",
    "NumericHIC",
    "alpha_star",
    "hic_coefficient",
    "hic_closed_form",
    "hic_short_impact",
    "hic_pub",
    "short_impact_limit",
    "simulate_impact",
    "hic_numeric",
    "hic_numeric_impact",
    "max_tool_speed",
    "COCOA_ARM",
    "PUMA_560",
]

#: standard gravity, m/s^2
G = 9.80665


def alpha_star() -> float:
    """The root in (0, pi/2) of ``3 sin(a) = 5 a cos(a)`` (eq. 2.9), about 1.0528."""
    from scipy.optimize import brentq

    return float(brentq(lambda a: 3 * math.sin(a) - 5 * a * math.cos(a), 0.5, math.pi / 2, xtol=1e-15))


#: alpha* of eq. 2.9
ALPHA_STAR = alpha_star()


def hic_coefficient(alpha) -> np.ndarray:
    """``2 alpha^-1.5 sin(alpha)^2.5``: HIC = coefficient * A^2.5 / omega (``alpha`` in (0, pi/2])."""
    a = np.asarray(alpha, dtype=float)
    return 2.0 * a**-1.5 * np.sin(a) ** 2.5


#: short-impact coefficient of eq. 2.10 (1.303)
SHORT_IMPACT_COEFFICIENT = float(hic_coefficient(ALPHA_STAR))
#: whole-impact coefficient of eq. 2.12 (1.016)
PUB_COEFFICIENT = float(hic_coefficient(math.pi / 2))


@dataclass(frozen=True)
class ImpactModel:
    """Mass-spring-mass impact parameters."""

    #: effective robot mass m1, kg (> 0)
    m1: float
    #: head mass m2, kg (> 0)
    m2: float = 4.0
    #: contact stiffness k, N/m (> 0)
    k: float = 5000.0
    #: robot speed at impact v1, m/s (> 0)
    v: float = 1.0

    def __post_init__(self):
        for name, unit in (("m1", "kg"), ("m2", "kg"), ("k", "N/m"), ("v", "m/s")):
            object.__setattr__(self, name, check_number(name, getattr(self, name), positive=True, unit=unit))

    @property
    def omega(self) -> float:
        """``sqrt((m1 + m2) k / (m1 m2))``, rad/s (eq. 2.6)."""
        return math.sqrt((self.m1 + self.m2) * self.k / (self.m1 * self.m2))

    @property
    def duration(self) -> float:
        """Impact duration ``T = pi / omega``, s."""
        return math.pi / self.omega

    @property
    def amplitude(self) -> float:
        """Peak head acceleration ``A`` in g (eq. 2.6)."""
        return self.m1 * self.v * self.omega / ((self.m1 + self.m2) * G)


#: CoCoA's arm, Section 2.1.4: last link + wrist + gripper 0.5 kg, 4 kg head, Bowden cable 5000 N/m
COCOA_ARM = ImpactModel(m1=0.5, m2=4.0, k=5000.0, v=1.0)
#: PUMA 560 as compared in Section 2.1.4
PUMA_560 = ImpactModel(m1=25.0, m2=4.0, k=25000.0, v=1.0)


def short_impact_limit(dt_max: float = 0.015) -> float:
    """Longest impact duration ``T = pi dt_max / (2 alpha*)`` (s) for which the short-impact
    form is exact: 22.38 ms for ``dt_max`` = 15 ms."""
    return math.pi * check_number("dt_max", dt_max, positive=True, unit="s") / (2.0 * ALPHA_STAR)


@dataclass
class HICResult:
    """Closed-form HIC of one impact (eq. 2.7-2.12).

    ``hic`` is eq. 2.7 with ``alpha = min(alpha*, omega dt_max / 2)`` (s, accelerations in g);
    ``hic_short`` the short-impact form eq. 2.10-2.11 (``alpha = alpha*``); ``hic_pub`` eq. 2.12
    (m^2.5 s^-4). ``short_impact_valid`` is ``duration <= short_impact_limit``;
    ``short_impact_overestimate`` is ``hic_short / hic - 1`` (0 when valid). ``notes`` says so
    in words.
    """

    m1: float
    m2: float
    k: float
    v: float
    dt_max: float
    omega: float
    duration: float
    amplitude_g: float
    alpha: float
    alpha_star: float
    hic: float
    hic_short: float
    hic_pub: float
    short_impact_limit: float
    short_impact_valid: bool
    short_impact_overestimate: float
    notes: str

    def as_dict(self) -> dict:
        return asdict(self)


def hic_closed_form(m1: float, m2: float = 4.0, k: float = 5000.0, v: float = 1.0,
                    dt_max: float = 0.015) -> HICResult:
    """HIC over windows of at most ``dt_max`` (s) by eq. 2.7-2.9, with the short-impact form
    and HIC_pub alongside; see :class:`HICResult`."""
    imp = ImpactModel(m1, m2, k, v)
    dt_max = check_number("dt_max", dt_max, positive=True, unit="s")
    w, A = imp.omega, imp.amplitude
    alpha = min(ALPHA_STAR, w * dt_max / 2.0)
    hic = float(hic_coefficient(alpha)) * A**2.5 / w
    short = SHORT_IMPACT_COEFFICIENT * A**2.5 / w
    pub = PUB_COEFFICIENT * (A * G) ** 2.5 / w
    limit = short_impact_limit(dt_max)
    valid = imp.duration <= limit * (1 + 1e-12)
    over = short / hic - 1.0
    ms = 1e3 * dt_max
    if valid:
        notes = (f"short-impact assumption holds: impact duration pi/omega = {1e3 * imp.duration:.2f} ms "
                 f"<= {1e3 * limit:.2f} ms, so alpha = alpha* = {ALPHA_STAR:.4f} and eq. 2.11 is exact")
    else:
        notes = (f"short-impact assumption does NOT hold: impact duration pi/omega = {1e3 * imp.duration:.2f} ms "
                 f"> {1e3 * limit:.2f} ms (the optimal window 2 alpha*/omega = {2e3 * ALPHA_STAR / w:.2f} ms exceeds "
                 f"dt_max = {ms:g} ms), so alpha = omega dt_max / 2 = {alpha:.4f} < alpha* = {ALPHA_STAR:.4f}; "
                 f"HIC_{ms:g} = {hic:.4g} and the short-impact form {short:.4g} overestimates it by {100 * over:.1f}%")
    return HICResult(
        m1=imp.m1, m2=imp.m2, k=imp.k, v=imp.v, dt_max=dt_max, omega=w, duration=imp.duration,
        amplitude_g=A, alpha=alpha, alpha_star=ALPHA_STAR, hic=hic, hic_short=short, hic_pub=pub,
        short_impact_limit=limit, short_impact_valid=bool(valid), short_impact_overestimate=over,
        notes=notes,
    )


def hic_short_impact(m1: float, m2: float = 4.0, k: float = 5000.0, v: float = 1.0) -> float:
    """Eq. 2.10-2.11: ``1.303 (k/m2)^(3/4) (m1/(m1+m2))^(7/4) (v/g)^(5/2)`` (s), valid for
    impacts shorter than :func:`short_impact_limit`."""
    imp = ImpactModel(m1, m2, k, v)
    return SHORT_IMPACT_COEFFICIENT * (imp.k / imp.m2) ** 0.75 * (imp.m1 / (imp.m1 + imp.m2)) ** 1.75 * (imp.v / G) ** 2.5


def hic_pub(m1: float, m2: float = 4.0, k: float = 5000.0, v: float = 1.0) -> float:
    """Eq. 2.12: ``1.016 (k/m2)^(3/4) (m1/(m1+m2))^(7/4) v^(5/2)`` in m^2.5 s^-4."""
    imp = ImpactModel(m1, m2, k, v)
    return PUB_COEFFICIENT * (imp.k / imp.m2) ** 0.75 * (imp.m1 / (imp.m1 + imp.m2)) ** 1.75 * imp.v**2.5


@dataclass
class ImpactTrace:
    """A simulated impact sampled uniformly: ``t`` (N,) s, ``x1``, ``x2`` (N,) m, ``v1``,
    ``v2`` (N,) m/s, ``head_acceleration`` (N,) m/s^2; ``contact_end`` s (loss of contact)."""

    t: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    head_acceleration: np.ndarray
    contact_end: float


def simulate_impact(m1: float, m2: float = 4.0, k: float = 5000.0, v: float = 1.0,
                    dt: float | None = None, t_end: float | None = None) -> ImpactTrace:
    """Integrate the impact ``m1 x1'' = -F``, ``m2 x2'' = F``, ``F = k max(x1 - x2, 0)``
    (DOP853, rtol 1e-12) from first contact with the head at rest, sampled every ``dt``
    (default ``T / 4000``) until ``t_end`` (default ``1.5 T``). Contact loss is an event, so the
    acceleration is exactly zero after it."""
    from scipy.integrate import solve_ivp

    imp = ImpactModel(m1, m2, k, v)
    T_est = imp.duration
    dt = T_est / 4000 if dt is None else check_number("dt", dt, positive=True, unit="s")
    t_end = 1.5 * T_est if t_end is None else check_number("t_end", t_end, positive=True, unit="s")

    def rhs(t, y):
        F = imp.k * max(y[0] - y[1], 0.0)
        return [y[2], y[3], -F / imp.m1, F / imp.m2]

    def separation(t, y):
        return y[0] - y[1]

    separation.terminal = True
    separation.direction = -1
    y0 = [0.0, 0.0, imp.v, 0.0]
    # the gap is 0 at t=0 and grows: start the event search just after contact
    sol = solve_ivp(rhs, (0.0, 2 * T_est), y0, method="DOP853", rtol=1e-12, atol=1e-15,
                    events=separation, dense_output=True, first_step=T_est * 1e-6)
    if sol.t_events[0].size == 0:
        raise InvalidInput(f"impact of m1={imp.m1:g} kg, m2={imp.m2:g} kg, k={imp.k:g} N/m did not separate within 2 T")
    t_c = float(sol.t_events[0][0])
    n = int(math.floor(t_end / dt + 1e-9)) + 1
    t = np.arange(n) * dt
    y = np.empty((4, n))
    inside = t <= t_c
    y[:, inside] = sol.sol(t[inside])
    yc = sol.sol(t_c)
    after = ~inside
    y[0, after] = yc[0] + yc[2] * (t[after] - t_c)
    y[1, after] = yc[1] + yc[3] * (t[after] - t_c)
    y[2, after] = yc[2]
    y[3, after] = yc[3]
    acc = np.where(inside, imp.k * np.maximum(y[0] - y[1], 0.0) / imp.m2, 0.0)
    return ImpactTrace(t=t, x1=y[0], x2=y[1], v1=y[2], v2=y[3], head_acceleration=acc, contact_end=t_c)


@dataclass
class NumericHIC:
    """Numeric HIC of a sampled trace: ``hic``, the maximising window ``[t1, t2]`` (s)."""

    hic: float
    t1: float
    t2: float


def hic_numeric(t, acceleration, dt_max: float = 0.015, *, in_g: bool = True) -> NumericHIC:
    """Maximise eq. 2.4 over windows ``[t1, t2]`` of sample times with ``t2 - t1 <= dt_max``.

    ``t`` (N,) uniformly spaced times (s) and ``acceleration`` (N,) the resultant head
    acceleration magnitude (>= 0) in m/s^2; ``in_g`` divides it by g first (HIC_15, HIC_36) or
    keeps SI units (HIC_pub). The integral is the trapezoid rule; every window on the sample
    grid is tried (O(N * dt_max / dt)). ``dt_max = inf`` allows the whole trace.
    """
    from cocoa_db.validate import check_array

    t = check_array("t", t, (None,))
    a = check_array("acceleration", acceleration, (t.shape[0],))
    if t.shape[0] < 2:
        raise InvalidInput(f"t must hold at least 2 samples, got {t.shape[0]}")
    h = float(t[1] - t[0])
    if h <= 0 or np.max(np.abs(np.diff(t) - h)) > 1e-9 * max(h, abs(t[-1])):
        raise InvalidInput("t must be uniformly spaced and increasing")
    if np.any(a < 0):
        raise InvalidInput(f"acceleration must be a magnitude (>= 0), got minimum {a.min():g}")
    if not (dt_max > 0):
        raise InvalidInput(f"dt_max must be > 0 s, got {dt_max!r}")
    if in_g:
        a = a / G
    C = np.concatenate([[0.0], np.cumsum(0.5 * h * (a[1:] + a[:-1]))])
    n = t.shape[0]
    lmax = n - 1 if not math.isfinite(dt_max) else min(n - 1, int(math.floor(dt_max / h * (1 + 1e-12))))
    if lmax < 1:
        raise InvalidInput(f"dt_max ({dt_max:g} s) must be at least the sample spacing ({h:g} s)")
    best, bi, bl = -1.0, 0, 1
    for L in range(1, lmax + 1):
        d = C[L:] - C[:-L]
        i = int(np.argmax(d))
        avg = d[i] / (L * h)
        val = avg**2.5 * L * h if avg > 0 else 0.0
        if val > best:
            best, bi, bl = val, i, L
    return NumericHIC(hic=float(best), t1=float(t[bi]), t2=float(t[bi + bl]))


def hic_numeric_impact(m1: float, m2: float = 4.0, k: float = 5000.0, v: float = 1.0,
                       dt_max: float = 0.015, samples: int = 2000) -> dict:
    """Numeric HIC_{dt_max} and HIC_pub of a simulated impact (``samples`` steps per impact
    duration, with ``dt_max`` a whole number of steps). Returns a dict with ``hic``,
    ``hic_pub``, ``t1``, ``t2`` (s) and ``contact_end`` (s)."""
    imp = ImpactModel(m1, m2, k, v)
    dt_max = check_number("dt_max", dt_max, positive=True, unit="s")
    samples = check_int("samples", samples, low=100)
    dt = dt_max / max(1, round(dt_max / (imp.duration / samples)))
    tr = simulate_impact(imp.m1, imp.m2, imp.k, imp.v, dt=dt, t_end=max(1.2 * imp.duration, dt_max + imp.duration))
    res = hic_numeric(tr.t, tr.head_acceleration, dt_max)
    # HIC_pub: the whole impact in SI units (the integral over the contact, eq. 2.12)
    inside = tr.t <= tr.contact_end
    tt, aa = tr.t[inside], tr.head_acceleration[inside]
    integral = float(np.sum(0.5 * (aa[1:] + aa[:-1]) * np.diff(tt)))
    integral += 0.5 * aa[-1] * (tr.contact_end - tt[-1])  # to the exact separation time
    pub = (integral / tr.contact_end) ** 2.5 * tr.contact_end
    return {"hic": res.hic, "t1": res.t1, "t2": res.t2, "hic_pub": pub, "contact_end": tr.contact_end}


def max_tool_speed(hic_bound: float, m1: float, m2: float = 4.0, k: float = 5000.0,
                   dt_max: float = 0.015, short_impact: bool = False) -> float:
    """Largest impact speed v1 (m/s) with HIC_{dt_max} <= ``hic_bound`` (s).

    HIC is ``c(alpha) A^2.5 / omega`` with ``A`` proportional to ``v1`` and ``alpha``
    independent of ``v1``, so HIC = HIC(1 m/s) v1^2.5 and ``v_max = (bound / HIC(1 m/s))^0.4``
    exactly. ``short_impact=True`` uses eq. 2.11 (conservative when the assumption fails).
    """
    bound = check_number("hic_bound", hic_bound, positive=True, unit="s")
    if short_impact:
        per_unit = hic_short_impact(m1, m2, k, 1.0)
    else:
        per_unit = hic_closed_form(m1, m2, k, 1.0, dt_max).hic
    return (bound / per_unit) ** 0.4

"""Detect, from a manipulator's :class:`~cocoa_db.robot.loader.Chain`, whether its kinematics
allow the closed-form IK of :mod:`cocoa_db.ik.analytic`, and extract the parameters it needs.

The analytic solver handles the "S-R-S" family: all joints revolute, and

* a **spherical wrist**: the last three joint axes meet in one point ``R`` (the wrist centre);
* an **elbow**: the fourth joint from the end (one joint between shoulder and wrist), whose
  rotation changes the distance between ``R`` and the shoulder point;
* a **shoulder pair**: the two non-free joints before the elbow have axes meeting in a point
  ``N`` (the shoulder centre);
* for a 7-joint arm, one **free joint** among the first three (the first by default, as the
  thesis did with IKFast; the third is also supported), swept over a grid or given per pose.
  A 6-joint arm has no free joint.

Everything is read from the chain's joint placements and axes at the zero configuration
(product-of-exponentials form: world axes ``omega[i]`` through points ``points[i]``), with
the offsets that matter checked to be zero within ``tol``. Where a check fails the reason is
raised as :class:`~cocoa_db.errors.RobotModelError` and :func:`cocoa_db.ik.make_solver`
(``kind="auto"``) falls back to the numeric solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.validate import check_int


@dataclass(frozen=True)
class ArmStructure:
    """Geometric parameters of an S-R-S arm, all in the manipulator's base frame at q = 0."""

    n: int                      #: number of joints (6 or 7)
    free_index: int | None      #: the free joint (0-based), None for a 6-joint arm
    pair: tuple                 #: (a, b): the shoulder pair solved in closed form, a < b
    elbow: int                  #: elbow joint index
    wrist: tuple                #: (w0, w1, w2): the spherical-wrist joints
    omega: np.ndarray           #: (n, 3) unit joint axes at q = 0
    points: np.ndarray          #: (n, 3) a point on each axis at q = 0 (the joint origin), m
    shoulder_point: np.ndarray  #: (3,) N: where the shoulder pair's axes meet, m
    wrist_point: np.ndarray     #: (3,) R: where the wrist axes meet, m
    M: np.ndarray               #: (4, 4) tool pose at q = 0
    wrist_in_tool: np.ndarray   #: (3,) R in the tool frame, m
    elbow_per_pose: bool        #: the shoulder-wrist distance does not depend on the free joint
    parameters: dict = field(default_factory=dict)  #: named lengths (m) for the store and docs

    def summary(self) -> dict:
        """JSON-able description (stored in ``ik.<manip>.h5``)."""
        return {
            "n": self.n,
            "free_index": self.free_index,
            "pair": list(self.pair),
            "elbow": self.elbow,
            "wrist": list(self.wrist),
            "axes": np.round(self.omega, 12).tolist(),
            "axis_points_m": np.round(self.points, 12).tolist(),
            "shoulder_point_m": np.round(self.shoulder_point, 12).tolist(),
            "wrist_point_m": np.round(self.wrist_point, 12).tolist(),
            "wrist_in_tool_m": np.round(self.wrist_in_tool, 12).tolist(),
            "elbow_per_pose": self.elbow_per_pose,
            **{k: round(float(v), 12) for k, v in self.parameters.items()},
        }


def zero_configuration_axes(chain) -> tuple[np.ndarray, np.ndarray]:
    """World (base-frame) axes ``(n, 3)`` and axis points ``(n, 3)`` at q = 0."""
    frames = chain.joint_frames(np.zeros(chain.n))
    omega = np.einsum("kij,kj->ki", frames[:, :3, :3], chain.axes)
    omega /= np.linalg.norm(omega, axis=1, keepdims=True)
    return omega, frames[:, :3, 3].copy()


def common_point(points: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray | None, float]:
    """Least-squares common point of lines ``points[k] + t dirs[k]`` and the largest distance
    from it to any line; ``(None, inf)`` when the lines are (nearly) parallel."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, d in zip(points, dirs):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ p
    if np.linalg.svd(A, compute_uv=False)[-1] < 1e-9:
        return None, np.inf
    x = np.linalg.solve(A, b)
    res = max(float(np.linalg.norm((np.eye(3) - np.outer(d, d)) @ (x - p))) for p, d in zip(points, dirs))
    return x, res


def _on_axis(x: np.ndarray, p: np.ndarray, d: np.ndarray, tol: float) -> bool:
    r = x - p
    return float(np.linalg.norm(r - np.dot(r, d) * d)) <= tol


def _parallel(d1: np.ndarray, d2: np.ndarray) -> bool:
    return float(np.linalg.norm(np.cross(d1, d2))) < 1e-6


def analyse_structure(chain, free_index: int | None = 0, tol: float = 1e-9, name: str = "manipulator") -> ArmStructure:
    """Check that ``chain`` is an S-R-S arm with the given free joint and extract its parameters.

    ``free_index``: 0-based index of the free joint for a 7-joint chain (0 or 2); ignored
    (must be None or 0) for 6 joints. ``tol`` (m): how far an offset may be from zero.
    Raises :class:`RobotModelError` naming the first property that does not hold.
    """
    n = chain.n
    why = f"analytic IK for {name!r} is not possible"
    if n not in (6, 7):
        raise RobotModelError(f"{why}: it has {n} joints; the closed form handles 6 or 7 (use kind='numeric')")
    if np.any(chain.prismatic):
        raise RobotModelError(f"{why}: joint {int(np.argmax(chain.prismatic))} is prismatic; the closed form needs revolute joints")
    if n == 7:
        if free_index is None:
            free_index = 0
        free_index = check_int("free_index (0 or 2 for a 7-joint arm)", free_index, low=0, high=n - 1)
        if free_index not in (0, 2):
            raise RobotModelError(
                f"{why} with free_index={free_index}: the free joint must be the first (0) or third (2) "
                f"joint, before the elbow and not between the shoulder pair (use kind='numeric')")
        shoulder = [0, 1, 2]
        pair = tuple(j for j in shoulder if j != free_index)
        elbow = 3
    else:
        if free_index not in (None, 0):
            raise InvalidInput(f"free_index must be None for a 6-joint arm (no free joint), got {free_index!r}")
        free_index = None
        pair = (0, 1)
        elbow = 2
    wrist = (n - 3, n - 2, n - 1)
    omega, points = zero_configuration_axes(chain)

    R, res = common_point(points[list(wrist)], omega[list(wrist)])
    if R is None or res > tol:
        raise RobotModelError(
            f"{why}: the wrist axes (joints {wrist[0]}, {wrist[1]}, {wrist[2]}) do not meet in one point "
            f"(offset {res:.3g} m > {tol:g} m): the wrist is not spherical")
    if _parallel(omega[wrist[0]], omega[wrist[1]]) or _parallel(omega[wrist[1]], omega[wrist[2]]):
        raise RobotModelError(f"{why}: consecutive wrist axes are parallel")
    N, res = common_point(points[list(pair)], omega[list(pair)])
    if N is None or res > tol:
        raise RobotModelError(
            f"{why}: the shoulder axes of joints {pair[0]} and {pair[1]} do not meet "
            f"(offset {res:.3g} m > {tol:g} m)")
    f = free_index
    if f is not None and pair[0] < f < pair[1] and not _on_axis(N, points[f], omega[f], tol):
        raise RobotModelError(f"{why}: the free joint {f} lies between the shoulder pair and its axis misses N")
    # the elbow must change |R - N|: A cos + B sin with rho = hypot(A, B) > 0
    pe, we = points[elbow], omega[elbow]
    u, v = R - pe, N - pe
    A = np.dot(u - np.dot(u, we) * we, v - np.dot(v, we) * we)
    B = np.dot(v, np.cross(we, u))
    if np.hypot(A, B) < 1e-6:
        raise RobotModelError(f"{why}: the elbow joint {elbow} does not change the shoulder-wrist distance")

    M = chain.fk(np.zeros(n))
    R_tool = M[:3, :3].T @ (R - M[:3, 3])
    if f is None:
        elbow_per_pose = True
    elif f < pair[0]:
        elbow_per_pose = _on_axis(N, points[f], omega[f], tol)
    else:
        elbow_per_pose = _on_axis(N, points[f], omega[f], tol)
    elbow_point = pe + np.dot(N - pe, we) * we  # foot of N on the elbow axis
    params = {
        "upper_arm_m": float(np.linalg.norm(np.cross(N - pe, we))),
        "forearm_m": float(np.linalg.norm(np.cross(R - pe, we))),
        "shoulder_to_wrist_max_m": float(np.linalg.norm(np.cross(N - pe, we)) + np.linalg.norm(np.cross(R - pe, we))),
        "elbow_axis_offset_m": float(abs(np.dot(R - elbow_point, we))),
        "tool_offset_m": float(np.linalg.norm(R_tool)),
    }
    return ArmStructure(n, f, pair, elbow, wrist, omega, points, N, R, M, R_tool, bool(elbow_per_pose), params)


# ----- the 6R families solved by subproblem decomposition (cocoa_db.ik.decompose) -----------
#: the families, fastest first (the order in which a 7-joint arm's free joint is chosen)
FAMILIES = ("three_parallel", "spherical_wrist")
#: position stages of the spherical-wrist family: which of the first three axes meet or are parallel
WRIST_VARIANTS = ("01", "12", "1|2", "0|1")


@dataclass(frozen=True)
class Family:
    """A 6R chain that subproblem decomposition solves in closed form (PoE at q = 0, M = I)."""

    name: str                 #: "spherical_wrist" or "three_parallel"
    reversed: bool            #: solved on the inverted chain (spherical shoulder; parallel axes 2-4)
    variant: str              #: spherical wrist: which first axes meet ("01", "12") or are parallel ("0|1", "1|2"); else ""
    omega: np.ndarray         #: (6, 3) unit axes of the chain as solved (inverted if ``reversed``)
    points: np.ndarray        #: (6, 3) a point on each axis, m
    point: np.ndarray         #: (3,) the wrist centre (axes 3, 4, 5) or the point where axes 4 and 5 meet, m
    centre: np.ndarray        #: (3,) where the two meeting first axes meet (variants "01", "12"), else zeros, m

    def summary(self) -> dict:
        return {"family": self.name, "reversed": self.reversed, "variant": self.variant,
                "point_m": np.round(self.point, 12).tolist()}


def _meet(points, omega, idx, tol):
    x, res = common_point(points[list(idx)], omega[list(idx)])
    return x if x is not None and res <= tol else None


def _classify_forward(omega, points, tol, reversed_: bool) -> Family | None:
    """The families with the structure at the end of the chain (wrist point fixed in the tool frame)."""
    par = lambda i, j: _parallel(omega[i], omega[j])   # noqa: E731
    X = _meet(points, omega, (4, 5), tol) if not par(4, 5) else None
    if X is not None and par(1, 2) and par(2, 3) and not par(0, 1) and not par(3, 4):
        return Family("three_parallel", reversed_, "", omega, points, X, np.zeros(3))
    R = _meet(points, omega, (3, 4, 5), tol)
    if R is None or par(3, 4) or par(4, 5):
        return None
    for variant, pair in (("01", (0, 1)), ("12", (1, 2))):
        if not par(*pair):
            N = _meet(points, omega, pair, tol)
            if N is not None:
                return Family("spherical_wrist", reversed_, variant, omega, points, R, N)
    for variant, pair in (("1|2", (1, 2)), ("0|1", (0, 1))):
        if par(*pair):
            return Family("spherical_wrist", reversed_, variant, omega, points, R, np.zeros(3))
    return None


def classify_6r(omega: np.ndarray, points: np.ndarray, tol: float = 1e-9) -> Family | None:
    """The closed-form family of a revolute 6R chain given by its zero-configuration axes
    ``omega (6, 3)`` and points ``(6, 3)``, or None. Tried on the chain as given and inverted
    (``g^-1 = e5^-1 ... e0^-1``: axes reversed in order and direction), so a spherical shoulder
    is a spherical wrist of the inverted chain."""
    fam = _classify_forward(omega, points, tol, False)
    inv = _classify_forward(-omega[::-1].copy(), points[::-1].copy(), tol, True)
    if fam is None or (inv is not None and FAMILIES.index(inv.name) < FAMILIES.index(fam.name)):
        return inv
    return fam


def choose_free_joint(chain, free_index: int | None = None, tol: float = 1e-9, name: str = "manipulator"):
    """``(free_index, Family)`` for a revolute chain of 6 or 7 joints: the free joint of a 7-joint
    chain is ``free_index`` if given, else the end joint (last, then first) whose removal leaves
    the fastest family. Raises :class:`RobotModelError` saying why when none does."""
    n = chain.n
    why = f"analytic IK by subproblem decomposition for {name!r} is not possible"
    if n not in (6, 7):
        raise RobotModelError(f"{why}: it has {n} joints; the closed form handles 6 (7 with a free joint)")
    if np.any(chain.prismatic):
        raise RobotModelError(f"{why}: joint {int(np.argmax(chain.prismatic))} is prismatic; the families are revolute")
    omega, points = zero_configuration_axes(chain)
    if n == 6:
        if free_index is not None:
            raise InvalidInput(f"free_index must be None for a 6-joint arm (no free joint), got {free_index!r}")
        fam = classify_6r(omega, points, tol)
        if fam is None:
            raise RobotModelError(f"{why}: no family fits (three parallel axes with the last two meeting, "
                                  f"or a spherical wrist or shoulder with meeting or parallel first axes)")
        return None, fam
    options = (n - 1, 0) if free_index is None else (check_int("free_index", free_index, low=0, high=n - 1),)
    found = []
    for f in options:
        if f not in (0, n - 1):
            raise RobotModelError(f"{why} with free_index={f}: the free joint must be the first (0) or last ({n - 1})")
        keep = [j for j in range(n) if j != f]
        fam = classify_6r(omega[keep], points[keep], tol)
        if fam is not None:
            found.append((FAMILIES.index(fam.name), f, fam))
    if not found:
        raise RobotModelError(f"{why}: removing joint {' or '.join(str(f) for f in options)} leaves no closed-form 6R family")
    _, f, fam = min(found, key=lambda t: t[0])
    return f, fam

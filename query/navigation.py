"""Navigation of the base in SE(2) with OMPL (thesis Section 4.5).

What collides. The whole robot at its *navigation configuration* (torso at its lowest, both
arms tucked inside the base's outline: :func:`navigation_configuration`) is a rigid body
moving in the plane. For planning it is bounded by one box per height band, in the base frame:
the axis-aligned box around the base's own geometry (body and wheels, up to the base's top,
0.70 x 0.70 x 0.25 m for CoCoA) and the box around everything above it (torso and tucked arms).
Those boxes contain every collision primitive of the robot at that configuration, so a
footprint that is clear of the scene (checked with coal, signed distances) proves the robot is
clear; an obstacle under a table top only has to clear the base band, a table top only the
upper band. Checks keep a ``clearance`` (default 0.05 m) to every obstacle.

Motions are checked continuously, not by sampling: a state at clearance ``d`` certifies
every state whose robot points move less than ``d`` (a point of the robot moves at most
``|dp| + R |dyaw|`` for a base motion ``(dp, dyaw)``, ``R`` the footprint's radius), so the
validator steps along a segment by the certified distance and never steps over an obstacle
(Quinlan's free-space bubbles). The same certificate verifies the final, blended path.

Pipeline: pre-checks (bounds, the goal and start clear, the goal not in an enclosed area:
a flood fill of the floor at the footprint's inscribed radius, which is a conservative
superset of the reachable area, so "enclosed" is a proof) -> OMPL through the query layer's
adapter (:mod:`._ompl`: RRTConnect by default, any planner of its registry selectable; RRT*
stops at a cost threshold or the time budget) -> shortcut simplification (OMPL's vertex
reduction and partial shortcuts, then a deterministic greedy string-pulling pass) -> corner
blending (circular arcs in (x, y, rho yaw), re-verified; the blend shrinks where it would
touch) -> an arc-length spline contour
(:class:`cocoa_db.contour.SplineContour`) and a rest-to-rest trajectory under
:class:`~cocoa_db.trajectory.BaseLimits`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cocoa_db.collision import coal_transform
from cocoa_db.errors import InvalidInput, PlanningFailed
from cocoa_db.query._ompl import Solution, Space, check_planner, solve, string_pull
from cocoa_db.spatial import make_transforms, planar_transform, planar_transforms
from cocoa_db.trajectory import BaseLimits, BlendedPath, Trajectory, time_parameterize_base
from cocoa_db.validate import check_array, check_positive

__all__ = [
    "NavigationConfig",
    "NavigationPlan",
    "Footprint",
    "FootprintChecker",
    "FloorMap",
    "navigation_configuration",
    "plan_navigation",
]


def navigation_configuration(robot) -> np.ndarray:
    """The configuration ``(nv,)`` the robot drives in: SRDF group states named ``tuck`` (or
    ``nav``/``navigation``) where the SRDF has them (CoCoA's: robot/build_cocoa_urdf.py),
    else ``q_home``; the torso at its lowest (:meth:`RobotModel.driving_configuration`)."""
    return robot.driving_configuration()


@dataclass(frozen=True)
class NavigationConfig:
    """Settings of :func:`plan_navigation`."""

    #: OMPL planner: a name in cocoa_db.query._ompl.PLANNERS (default "rrtconnect"; the thesis
    #: used RRT / RRT*)
    planner: str = "rrtconnect"
    #: time budget of the planner, s (default 1.0); no path by then raises PlanningFailed("timeout")
    time_budget: float = 1.0
    #: RRT*-family: stop once the path is shorter than this factor x the start-goal distance
    #: (default 1.25); the time budget bounds it either way
    cost_factor: float = 1.25
    #: clearance kept to every obstacle, m (default 0.05)
    clearance: float = 0.05
    #: smallest step of the motion checks, m of robot-point motion (default 0.01)
    resolution: float = 0.01
    #: m per rad when measuring and blending base motions in (x, y, rho yaw); None = the
    #: footprint's radius (a yaw turn then weighs what the farthest robot point travels)
    yaw_weight: float | None = None
    #: largest distance between a corner of the simplified path and its blend, m (default 0.3)
    max_deviation: float = 0.3
    #: OMPL's RRT extension range, m (None = OMPL's default, 20% of the space's extent)
    range: float | None = None
    #: time-parameterisation limits (default BaseLimits())
    limits: BaseLimits = field(default_factory=BaseLimits)
    #: grid of the enclosed-area flood fill, m (default 0.05)
    flood_cell: float = 0.05

    def __post_init__(self):
        check_planner("NavigationConfig.planner", self.planner)
        check_positive("NavigationConfig.time_budget", self.time_budget)
        if not self.cost_factor >= 1.0:
            raise InvalidInput(f"NavigationConfig.cost_factor must be >= 1, got {self.cost_factor}")
        check_positive("NavigationConfig.clearance", self.clearance, strict=False)
        check_positive("NavigationConfig.resolution", self.resolution)
        if self.yaw_weight is not None:
            check_positive("NavigationConfig.yaw_weight", self.yaw_weight)
        check_positive("NavigationConfig.max_deviation", self.max_deviation, strict=False)
        if self.range is not None:
            check_positive("NavigationConfig.range", self.range)
        if not isinstance(self.limits, BaseLimits):
            raise InvalidInput(f"NavigationConfig.limits must be a BaseLimits, got {type(self.limits).__name__}")
        check_positive("NavigationConfig.flood_cell", self.flood_cell)


@dataclass
class NavigationPlan:
    """A collision-free base motion from ``start`` to ``goal`` (both ``(3,)`` [x, y, yaw]).

    ``waypoints (M, 3)``: the simplified planner path (straight segments between them, yaw
    unwrapped); ``path``: those with blended corners, by length ``u`` in (x, y, rho yaw);
    ``contour``: the planar path as an arc-length :class:`~cocoa_db.contour.SplineContour`
    (None when the base only turns in place); ``trajectory``: rest to rest, coordinates
    ``[x, y, yaw]``; ``raw_waypoints``: the planner's path before simplification.
    """

    start: np.ndarray
    goal: np.ndarray
    waypoints: np.ndarray
    path: BlendedPath = field(repr=False)
    contour: object = field(repr=False)
    trajectory: Trajectory = field(repr=False)
    raw_waypoints: np.ndarray = field(repr=False)
    planner: str = "rrtconnect"
    seed: int = 0
    length: float = 0.0              #: planar length of the blended path, m
    duration: float = 0.0            #: trajectory duration, s
    min_clearance: float = 0.0       #: smallest footprint-obstacle distance along the path, m (capped at 0.5)
    planning_time: float = 0.0       #: OMPL solve, s
    simplification_time: float = 0.0  #: shortcutting, blending, verification, s
    total_time: float = 0.0          #: the whole query, s
    blend_deviation: float = 0.0     #: the corner-blend bound finally used, m

    def poses(self, step: float = 0.01) -> np.ndarray:
        """``(K, 3)`` poses along the blended path, at most ``step`` apart in (x, y, rho yaw)."""
        return self.path.dense_points(step)

    def T_world_bases(self, ts) -> np.ndarray:
        """``(T, 4, 4)`` base transforms at times ``ts (T,)`` s of the trajectory."""
        return planar_transforms(self.trajectory.sample(ts).q)

    def summary(self) -> dict:
        return {
            "start": [float(v) for v in self.start], "goal": [float(v) for v in self.goal],
            "planner": self.planner, "seed": self.seed, "waypoints": self.waypoints.round(4).tolist(),
            "length_m": round(self.length, 4), "duration_s": round(self.duration, 3),
            "min_clearance_m": round(self.min_clearance, 4), "planning_time_s": round(self.planning_time, 4),
            "simplification_time_s": round(self.simplification_time, 4), "total_time_s": round(self.total_time, 4),
        }


# ------------------------------------------------------------------------------------------------
# the footprint and its collision checks
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Footprint:
    """The robot at its navigation configuration, bounded by boxes in the base frame.

    ``boxes (B, 2, 3)`` [min, max] corners, base frame; ``radius`` the largest planar distance
    of a box corner from the base origin (m); ``inscribed (B,)`` per box, the radius of the
    largest disc about the base origin inside its planar outline (0 if the origin is outside).
    """

    boxes: np.ndarray
    radius: float
    inscribed: np.ndarray

    @classmethod
    def from_robot(cls, robot, q=None) -> "Footprint":
        """Bound the robot's collision primitives at ``q (nv,)`` (default: the navigation
        configuration): the base link's subtree below its top in one box, the rest in another."""
        from cocoa_db.collision import CollisionChecker

        q = navigation_configuration(robot) if q is None else check_array("q", q, (robot.nv,))
        checker = CollisionChecker(robot)
        model = robot.model
        root = next(f.name for f in model.frames if f.parentJoint == 0 and str(f.type).endswith("BODY"))
        gobjs = robot.collision_model.geometryObjects
        lows, highs, is_base = [], [], []
        for k, (name, shape, T) in enumerate(checker.geometry_placements(q)):
            lo, hi = _shape_aabb(shape, T)
            lows.append(lo)
            highs.append(hi)
            is_base.append(model.frames[gobjs[k].parentFrame].name == root)
        lows, highs, is_base = np.array(lows), np.array(highs), np.array(is_base)
        if is_base.any():
            z_top = highs[is_base, 2].max()
            low_band = highs[:, 2] <= z_top + 1e-9
        else:
            low_band = np.zeros(len(lows), dtype=bool)
        boxes = []
        for sel in (low_band, ~low_band):
            if sel.any():
                boxes.append([lows[sel].min(axis=0), highs[sel].max(axis=0)])
        boxes = np.array(boxes)
        corners = boxes[:, :, :2]
        radius = float(max(np.hypot(corners[:, i, 0], corners[:, j, 1]).max() for i in (0, 1) for j in (0, 1)))
        inscribed = np.maximum(np.min(np.abs(corners), axis=(1, 2)) * (np.all(corners[:, 0] < 0, axis=1) & np.all(corners[:, 1] > 0, axis=1)), 0.0)
        return cls(boxes=boxes, radius=radius, inscribed=inscribed)


def _shape_aabb(shape, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    shape.computeLocalAABB()
    a = shape.aabb_local
    lo, hi = np.asarray(a.min_), np.asarray(a.max_)
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    w = c @ T[:3, :3].T + T[:3, 3]
    return w.min(axis=0), w.max(axis=0)


class FootprintChecker:
    """Signed clearance of the :class:`Footprint` at base poses ``(x, y, yaw)`` in a scene.

    ``obstacles``: :class:`~cocoa_db.collision.Obstacle` objects; ``bounds (2, 2)`` the floor
    area the base origin may use. ``cap`` (m) bounds the clearance it computes (enough for the
    free-space steps). Counts checks in ``n_checks``.
    """

    def __init__(self, footprint: Footprint, obstacles, bounds, clearance: float = 0.05, cap: float = 0.5,
                 resolution: float = 0.01):
        import coal

        from cocoa_db.scene import obstacle_aabb

        self.footprint = footprint
        self.clearance = float(clearance)
        self.cap = float(cap)
        self.resolution = float(resolution)  #: smallest step of the motion checks, m of robot-point travel
        self.bounds = np.asarray(bounds, dtype=float)
        self.obstacles = tuple(obstacles)
        self._shapes = [o.coal_shape() for o in self.obstacles]
        self._tfs = [coal_transform(o.T_world_obstacle) for o in self.obstacles]
        self._aabbs = np.array([obstacle_aabb(o) for o in self.obstacles]).reshape(-1, 2, 3)
        self._boxes = []
        for lo, hi in footprint.boxes:
            self._boxes.append((coal.Box(*(hi - lo)), (lo + hi) / 2))
        # obstacles that share a height band with each footprint box (the only pairs that can touch)
        m = self.clearance + 1e-6
        self._pairs = [
            np.flatnonzero((self._aabbs[:, 0, 2] <= hi[2] + m) & (self._aabbs[:, 1, 2] >= lo[2] - m))
            for lo, hi in footprint.boxes
        ]
        self._relevant = np.unique(np.concatenate(self._pairs)) if self._pairs else np.zeros(0, dtype=int)
        in_band = {int(k): tuple(bool(np.isin(k, idx)) for idx in self._pairs) for k in self._relevant}
        # per cell of a coarse grid, the obstacles that can lie within ``cap`` of the footprint
        # anywhere in the cell, with their planar boxes and height bands (plain Python: the
        # lists are short and numpy's per-call overhead would dominate)
        self._cell = 0.25
        reach = footprint.radius + self.cap
        lo_xy = self.bounds[:, 0] - reach
        n = np.ceil((self.bounds[:, 1] - self.bounds[:, 0] + 2 * reach) / self._cell).astype(int) + 1
        self._grid_origin, self._grid_n = lo_xy, n
        self._cells = {}
        a = self._aabbs
        rel = self._relevant
        for i in range(n[0]):
            cx0 = lo_xy[0] + i * self._cell
            gx = np.maximum(np.maximum(a[rel, 0, 0] - (cx0 + self._cell), cx0 - a[rel, 1, 0]), 0.0)
            for j in range(n[1]):
                cy0 = lo_xy[1] + j * self._cell
                gy = np.maximum(np.maximum(a[rel, 0, 1] - (cy0 + self._cell), cy0 - a[rel, 1, 1]), 0.0)
                near = rel[np.hypot(gx, gy) < reach]
                if len(near):
                    self._cells[(i, j)] = tuple((int(k), float(a[k, 0, 0]), float(a[k, 1, 0]), float(a[k, 0, 1]),
                                                 float(a[k, 1, 1]), in_band[int(k)]) for k in near)
        self._req = coal.DistanceRequest()
        self._res = coal.DistanceResult()
        self._tf = coal_transform(np.eye(4))  # moved in place by distance(): no allocation per check
        self.n_checks = 0
        self._coal = coal

    # -- single states ------------------------------------------------------------------------
    def in_bounds(self, x: float, y: float) -> bool:
        b = self.bounds
        return b[0, 0] <= x <= b[0, 1] and b[1, 0] <= y <= b[1, 1]

    def distance(self, x: float, y: float, yaw: float) -> float:
        """Signed distance (m) between the footprint at ``(x, y, yaw)`` and the nearest obstacle,
        capped at ``cap`` (negative: penetration depth)."""
        self.n_checks += 1
        near = self._cells.get((int((x - self._grid_origin[0]) // self._cell), int((y - self._grid_origin[1]) // self._cell)))
        if not near:
            return self.cap
        R = self.footprint.radius
        best = self.cap
        # a lower bound per obstacle: planar distance from the base origin to its box, minus R
        cand = []
        for k, x0, x1, y0, y1, bands in near:
            dx = x0 - x if x < x0 else (x - x1 if x > x1 else 0.0)
            dy = y0 - y if y < y0 else (y - y1 if y > y1 else 0.0)
            lb = math.hypot(dx, dy) - R
            if lb < best:
                cand.append((lb, k, bands))
        if not cand:
            return best
        cand.sort()
        c, s = math.cos(yaw), math.sin(yaw)
        tf = self._tf
        tf.setRotation(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
        dist = self._coal.distance
        for b, (box, centre) in enumerate(self._boxes):
            placed = False
            for lb, k, bands in cand:
                if lb >= best:
                    break
                if not bands[b]:
                    continue
                if not placed:
                    tf.setTranslation(np.array([x + c * centre[0] - s * centre[1], y + s * centre[0] + c * centre[1], centre[2]]))
                    placed = True
                self._res.clear()
                d = dist(box, tf, self._shapes[k], self._tfs[k], self._req, self._res)
                if d < best:
                    best = d
        return best

    def valid(self, x: float, y: float, yaw: float) -> bool:
        """The base origin within bounds and the footprint at least ``clearance`` from everything."""
        return self.in_bounds(x, y) and self.distance(x, y, yaw) > self.clearance

    def touching(self, x: float, y: float, yaw: float) -> list[str]:
        """Names of the obstacles closer than ``clearance`` to the footprint at ``(x, y, yaw)``."""
        out = []
        T_world_base = planar_transform(x, y, yaw)
        for (box, centre), idx in zip(self._boxes, self._pairs):
            tf = coal_transform(T_world_base @ make_transforms(np.eye(3), centre))
            for k in idx:
                self._res.clear()
                if self._coal.distance(box, tf, self._shapes[k], self._tfs[k], self._req, self._res) <= self.clearance:
                    if self.obstacles[k].name not in out:
                        out.append(self.obstacles[k].name)
        return out

    # -- motions ------------------------------------------------------------------------------
    def segment_valid(self, p0, p1) -> bool:
        """The straight SE(2) motion ``p0 -> p1`` (each ``(x, y, yaw)``, yaw along the shorter
        way round, as OMPL interpolates) keeps the clearance throughout (certified by
        free-space steps, at least ``resolution``-fine where the clearance is thin)."""
        x0, y0, t0 = p0
        x1, y1, t1 = p1
        dt = math.atan2(math.sin(t1 - t0), math.cos(t1 - t0))
        return self._line_valid(x0, y0, t0, x1 - x0, y1 - y0, dt, self.resolution)

    def _line_valid(self, x0, y0, t0, dx, dy, dt, resolution: float) -> bool:
        R = self.footprint.radius
        span = math.hypot(dx, dy) + R * abs(dt)  # largest robot-point travel over the segment
        if not (self.in_bounds(x0, y0) and self.in_bounds(x0 + dx, y0 + dy)):
            return False
        if span <= 1e-12:
            return self.distance(x0, y0, t0) > self.clearance
        tau = 0.0
        while True:
            d = self.distance(x0 + tau * dx, y0 + tau * dy, t0 + tau * dt) - self.clearance
            if d <= 0.0:
                return False
            if tau >= 1.0:
                return True
            tau = min(1.0, tau + max(d, resolution) / span)

    def path_clearance(self, path: BlendedPath, rho: float, resolution: float | None = None) -> float:
        """Smallest clearance (m, capped) along a blended base path in (x, y, rho yaw), certified
        the same way; ``-inf`` at the first state closer than ``clearance``."""
        R = self.footprint.radius
        resolution = self.resolution if resolution is None else resolution
        rate = 1.0 + R / rho  # robot-point travel per unit of path length u
        u = 0.0
        L = path.length
        worst = self.cap
        bounds = path.boundaries
        while True:
            q = path.positions(np.array([u]))[0]
            if not self.in_bounds(q[0], q[1]):
                return -math.inf
            d = self.distance(q[0], q[1], q[2])
            worst = min(worst, d)
            if d - self.clearance <= 0.0:
                return -math.inf
            if u >= L:
                return worst
            u = min(L, u + max(d - self.clearance, resolution) / rate)


# ------------------------------------------------------------------------------------------------
# the enclosed-area test
# ------------------------------------------------------------------------------------------------
class FloorMap:
    """Connected components of the floor cells where the footprint's inscribed discs fit.

    A cell is marked blocked only when every point in it is closer than a band's inscribed
    radius to an upright obstacle of that band (other obstacles are ignored), so the free cells
    are a superset of the poses the robot can take: two cells in different components (8-
    connected) prove that no motion joins them.
    """

    def __init__(self, checker: FootprintChecker, cell: float = 0.05):
        from scipy import ndimage

        self.cell = float(cell)
        b = checker.bounds
        nx = max(1, int(math.ceil((b[0, 1] - b[0, 0]) / cell)))
        ny = max(1, int(math.ceil((b[1, 1] - b[1, 0]) / cell)))
        self.origin = b[:, 0]
        xs = b[0, 0] + (np.arange(nx) + 0.5) * cell
        ys = b[1, 0] + (np.arange(ny) + 0.5) * cell
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        blocked = np.zeros((nx, ny), dtype=bool)
        half_diag = cell * math.sqrt(0.5)
        fp = checker.footprint
        for band, idx in enumerate(checker._pairs):
            r = fp.inscribed[band] - half_diag
            if r <= 0:
                continue
            for k in idx:
                o = checker.obstacles[k]
                d = _upright_distance(o, X, Y)
                if d is not None:
                    blocked |= d < r
        self.blocked = blocked
        # cells where the whole footprint, at any yaw, keeps the clearance to every obstacle that
        # shares its heights (obstacles other than upright boxes and cylinders by their bounding boxes)
        near = np.full((nx, ny), np.inf)
        for k in checker._relevant:
            o = checker.obstacles[k]
            d = _upright_distance(o, X, Y)
            if d is None:
                lo, hi = checker._aabbs[k]
                d = np.hypot(np.maximum(np.maximum(lo[0] - X, X - hi[0]), 0.0), np.maximum(np.maximum(lo[1] - Y, Y - hi[1]), 0.0))
            near = np.minimum(near, d)
        self.clear = (near - half_diag > fp.radius + checker.clearance) & ~blocked
        self.labels, self.n_components = ndimage.label(~blocked, structure=np.ones((3, 3), dtype=int))

    def free(self, x, y, component: int | None = None) -> np.ndarray:
        """``(...)`` bool: the cells of points ``x``, ``y`` (arrays) are free (and, with
        ``component``, in that connected component)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        i = np.clip(((x - self.origin[0]) // self.cell).astype(int), 0, self.labels.shape[0] - 1)
        j = np.clip(((y - self.origin[1]) // self.cell).astype(int), 0, self.labels.shape[1] - 1)
        inside = (x >= self.origin[0]) & (y >= self.origin[1]) & (x <= self.origin[0] + self.cell * self.labels.shape[0]) \
            & (y <= self.origin[1] + self.cell * self.labels.shape[1])
        lab = self.labels[i, j]
        ok = inside & (lab > 0)
        if component is not None:
            ok &= lab == component
        return ok

    def surely_clear(self, x, y) -> np.ndarray:
        """``(...)`` bool: at points ``x``, ``y`` the footprint keeps its clearance at every yaw."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        i = ((x - self.origin[0]) // self.cell).astype(int)
        j = ((y - self.origin[1]) // self.cell).astype(int)
        inside = (i >= 0) & (j >= 0) & (i < self.clear.shape[0]) & (j < self.clear.shape[1])
        out = np.zeros(np.shape(x), dtype=bool)
        out[inside] = self.clear[i[inside], j[inside]]
        return out

    def component(self, x: float, y: float) -> int:
        i = int(np.clip((x - self.origin[0]) // self.cell, 0, self.labels.shape[0] - 1))
        j = int(np.clip((y - self.origin[1]) // self.cell, 0, self.labels.shape[1] - 1))
        return int(self.labels[i, j])


def _upright_distance(o, X, Y):
    """Planar distance from points to the footprint of an upright box or cylinder (None for others)."""
    T = o.T_world_obstacle
    if o.kind not in ("box", "cylinder") or not np.allclose(T[:3, 2], [0, 0, 1], atol=1e-9):
        return None
    px, py = X - T[0, 3], Y - T[1, 3]
    if o.kind == "cylinder":
        return np.maximum(np.hypot(px, py) - o.size[0], 0.0)
    c, s = T[0, 0], T[1, 0]
    lx, ly = c * px + s * py, -s * px + c * py
    ex = np.maximum(np.abs(lx) - o.size[0] / 2, 0.0)
    ey = np.maximum(np.abs(ly) - o.size[1] / 2, 0.0)
    return np.hypot(ex, ey)


# ------------------------------------------------------------------------------------------------
# the query
# ------------------------------------------------------------------------------------------------
def _pose_arg(name: str, value) -> np.ndarray:
    p = check_array(name, value, (3,))
    yaw = (float(p[2]) + math.pi) % (2 * math.pi) - math.pi  # OMPL's SO(2) holds [-pi, pi)
    return np.array([p[0], p[1], yaw if yaw < math.pi else -math.pi])


def _se2_space(bounds: np.ndarray) -> Space:
    """SE(2) over the floor area ``bounds (2, 2)`` [[x_min, x_max], [y_min, y_max]] m;
    configurations ``(x, y, yaw)``."""

    def build(ob):
        space = ob.SE2StateSpace()
        box = ob.RealVectorBounds(2)
        for axis in (0, 1):
            box.setLow(axis, float(bounds[axis, 0]))
            box.setHigh(axis, float(bounds[axis, 1]))
        space.setBounds(box)
        return space

    def write(state, p) -> None:
        state.setX(float(p[0]))
        state.setY(float(p[1]))
        state.setYaw(float(p[2]))

    return Space(build=build, read=lambda s: (s.getX(), s.getY(), s.getYaw()), write=write)


def plan_navigation(checker: FootprintChecker, start, goal, config: NavigationConfig = NavigationConfig(),
                    seed: int = 0, floor_map: FloorMap | None = None) -> NavigationPlan:
    """A collision-free base motion ``start -> goal`` (each ``(3,)`` [x, y, yaw], m and rad).

    Raises :class:`~cocoa_db.errors.InvalidInput` for poses outside the scene's bounds and
    :class:`~cocoa_db.errors.PlanningFailed` with ``reason`` ``"start_in_collision"``,
    ``"goal_in_collision"``, ``"goal_unreachable"`` (an enclosed area) or ``"timeout"``.
    """
    t_begin = time.perf_counter()
    start = _pose_arg("start", start)
    goal = _pose_arg("goal", goal)
    _check_endpoints(checker, start, goal)
    if floor_map is None:
        floor_map = FloorMap(checker, config.flood_cell)
    _check_connected(checker, floor_map, start, goal)
    rho = config.yaw_weight if config.yaw_weight is not None else checker.footprint.radius
    solution = _search(checker, start, goal, config, seed)

    t1 = time.perf_counter()
    W = _simplify(checker, solution, start)
    blended, clearance, dev = _blend(checker, W, config.max_deviation, rho, config.resolution)
    traj = time_parameterize_base(blended, config.limits)
    contour = _contour(blended)
    simplification_time = time.perf_counter() - t1
    xy = blended.dense_points(0.01)[:, :2]
    length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
    return NavigationPlan(
        start=start, goal=goal, waypoints=W, path=blended, contour=contour, trajectory=traj,
        raw_waypoints=solution.raw, planner=config.planner, seed=int(seed), length=length, duration=traj.duration,
        min_clearance=float(clearance), planning_time=solution.planning_time,
        simplification_time=simplification_time, total_time=time.perf_counter() - t_begin, blend_deviation=dev,
    )


def _check_endpoints(checker: FootprintChecker, start: np.ndarray, goal: np.ndarray) -> None:
    """Both poses ``(3,)`` on the scene's floor area (InvalidInput) and clear of obstacles
    (PlanningFailed ``"goal_in_collision"`` / ``"start_in_collision"``, the goal tested first)."""
    b = checker.bounds
    for name, p in (("start", start), ("goal", goal)):
        if not checker.in_bounds(p[0], p[1]):
            raise InvalidInput(f"{name} ({p[0]:.3f}, {p[1]:.3f}) must lie in the scene's floor area "
                               f"x in [{b[0, 0]:g}, {b[0, 1]:g}], y in [{b[1, 0]:g}, {b[1, 1]:g}] m")
    for name, p, reason in (("goal", goal, "goal_in_collision"), ("start", start, "start_in_collision")):
        if checker.distance(*p) <= checker.clearance:
            hit = checker.touching(*p)
            raise PlanningFailed(
                f"the {name} pose ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) puts the robot's navigation footprint "
                f"within {checker.clearance:g} m of {', '.join(hit) if hit else 'an obstacle'}", reason=reason)


def _check_connected(checker: FootprintChecker, floor_map: FloorMap, start: np.ndarray, goal: np.ndarray) -> None:
    """PlanningFailed ``"goal_unreachable"`` when the floor map proves the goal enclosed."""
    if floor_map.component(start[0], start[1]) != floor_map.component(goal[0], goal[1]):
        raise PlanningFailed(
            f"the goal ({goal[0]:.3f}, {goal[1]:.3f}) lies in an enclosed area: no opening wide enough for the "
            f"base ({2 * float(checker.footprint.inscribed.max()):.2f} m) joins it to the start "
            f"({start[0]:.3f}, {start[1]:.3f})", reason="goal_unreachable")


def _search(checker: FootprintChecker, start: np.ndarray, goal: np.ndarray, config: NavigationConfig,
            seed: int) -> Solution:
    """OMPL in SE(2), every motion certified by the footprint's free-space steps; the RRT*
    family stops at ``cost_factor`` x the straight start-goal cost."""
    turn = math.atan2(math.sin(goal[2] - start[2]), math.cos(goal[2] - start[2]))
    straight = float(np.hypot(*(goal[:2] - start[:2]))) + 0.5 * abs(turn)
    return solve(
        _se2_space(checker.bounds), lambda p: checker.valid(*p), checker.segment_valid, start, goal,
        planner=config.planner, time_budget=config.time_budget, seed=seed,
        what=f"path from ({start[0]:.2f}, {start[1]:.2f}) to ({goal[0]:.2f}, {goal[1]:.2f})",
        cost_threshold=config.cost_factor * straight, extension_range=config.range)


def _simplify(checker: FootprintChecker, solution: Solution, start: np.ndarray) -> np.ndarray:
    """``(M, 3)`` waypoints: OMPL's shortcuts, string pulling, relaxed headings, and the yaw
    unwrapped from the start's (each step the shorter way round, as OMPL interpolates)."""
    W = _relax_yaw(checker, string_pull(solution.simplified(), checker.segment_valid))
    turns = np.diff(W[:, 2])
    W[:, 2] = start[2] + np.concatenate([[0.0], np.cumsum(np.arctan2(np.sin(turns), np.cos(turns)))])
    return W


def _blend(checker: FootprintChecker, W: np.ndarray, max_deviation: float, rho: float,
           resolution: float) -> tuple[BlendedPath, float, float]:
    """Blend the corners of ``W (M, 3)`` in (x, y, rho yaw), shrinking the blends until the whole
    path keeps the clearance: the path, its certified clearance (m) and the deviation used (m)."""
    dev = max_deviation
    while True:
        blended = BlendedPath(W, dev, scale=[1.0, 1.0, rho])
        clearance = checker.path_clearance(blended, rho, resolution)
        if clearance > checker.clearance or dev == 0.0:
            break
        dev = dev / 2 if dev > 0.02 else 0.0
    if not clearance > checker.clearance:  # pragma: no cover - the polyline was certified segment by segment
        raise PlanningFailed("the simplified path failed its verification", reason="verification_failed")
    return blended, clearance, dev


def _relax_yaw(checker: FootprintChecker, W: np.ndarray) -> np.ndarray:
    """Replace the planner's arbitrary intermediate headings by the start-to-goal heading
    interpolated by path length, where the segments stay clear (the planner samples yaw
    uniformly, so its intermediate headings only add turning)."""
    if len(W) <= 2:
        return W
    W = W.copy()
    t0, t1 = W[0, 2], W[-1, 2]
    turn = math.atan2(math.sin(t1 - t0), math.cos(t1 - t0))
    seg = np.linalg.norm(np.diff(W[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 1e-9:
        return W
    for i in range(1, len(W) - 1):
        cand = W[i].copy()
        cand[2] = t0 + turn * s[i] / total
        if checker.valid(*cand) and checker.segment_valid(W[i - 1], cand) and checker.segment_valid(cand, W[i + 1]):
            W[i] = cand
    return W


def _contour(path: BlendedPath):
    from cocoa_db.contour import SplineContour

    xy = path.dense_points(0.01)[:, :2]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6])
    xy = xy[keep]
    if len(xy) < 4:
        if len(xy) < 2:
            return None
        xy = np.linspace(xy[0], xy[-1], 5)
    return SplineContour(points=tuple(map(tuple, xy.tolist())), closed=False)

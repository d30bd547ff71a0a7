"""Collision checking of robot configurations with coal, against itself and a scene.

The robot's own pairs are those of :class:`~cocoa_db.robot.RobotModel` (the SRDF's disabled
pairs removed). Scene obstacles are coal shapes with poses in the world; the robot stands at
``T_world_base`` (its root frame in the world), so each check places the obstacles in the
robot's root frame. Frames, shapes and units follow docs/ARCHITECTURE.md, "Notation";
:func:`coal_transform` is the one place a ``(4, 4)`` transform becomes a ``coal.Transform3s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.spatial import invert_transforms
from cocoa_db.validate import check_array, check_transforms


@dataclass(frozen=True)
class Obstacle:
    """A fixed obstacle: a primitive (``box`` half-extents... see :func:`make_shape`) at a world pose."""

    name: str                  #: unique name
    kind: str                  #: "box" | "cylinder" | "sphere" | "mesh"
    size: tuple                #: box (x, y, z) full extents m; cylinder (radius, length) m; sphere (radius,) m
    T_world_obstacle: np.ndarray = field(default_factory=lambda: np.eye(4))  #: (4, 4)
    mesh: object = None        #: trimesh.Trimesh for kind "mesh"

    def __post_init__(self):
        if self.kind not in ("box", "cylinder", "sphere", "mesh"):
            raise InvalidInput(f"Obstacle.kind must be one of ['box', 'cylinder', 'sphere', 'mesh'], got {self.kind!r}")
        need = {"box": 3, "cylinder": 2, "sphere": 1, "mesh": 0}[self.kind]
        if len(self.size) != need or any(not (s > 0) for s in self.size):
            raise InvalidInput(f"Obstacle {self.name!r}: size for a {self.kind} must be {need} positive numbers, got {self.size!r}")
        if self.kind == "mesh" and self.mesh is None:
            raise InvalidInput(f"Obstacle {self.name!r}: kind 'mesh' needs mesh=trimesh.Trimesh")
        object.__setattr__(self, "T_world_obstacle", check_transforms("T_world_obstacle", self.T_world_obstacle))

    @classmethod
    def of_checked(cls, name: str, kind: str, size: tuple, T_world_obstacle, mesh=None) -> "Obstacle":
        """An obstacle of fields checked where they come from (a scene object's pose, checked
        when the scene was made), not checked again: a query's first call makes one per scene
        object, and each check costs ~30 us."""
        out = object.__new__(cls)
        for k, v in (("name", name), ("kind", kind), ("size", size), ("T_world_obstacle", T_world_obstacle), ("mesh", mesh)):
            object.__setattr__(out, k, v)
        return out

    def coal_shape(self, bv: str = "OBBRSS"):
        """The obstacle's coal geometry; ``bv``: a mesh's bounding volumes (:data:`BV_TYPES`)."""
        return make_shape(self.kind, self.size, self.mesh, bv)


#: the bounding volumes of a mesh's BVH: "OBBRSS" answers distances and collisions (the base's
#: clearance, grasp generation), "OBB" collisions only, built in ~60% of the time and checked
#: ~25% faster with the same verdicts (tests/test_collision.py): the arm's and the gripper's checks
BV_TYPES = ("OBBRSS", "OBB")


def collision_bv(shapes) -> str:
    """The bounding volumes for meshes checked (collisions only) against ``shapes`` (coal
    geometries, a robot's): "OBB", or the BV type of a BVH among them (coal collides two BVHs
    only of one type; pinocchio loads a robot's meshes as OBBRSS)."""
    import coal

    for shape in shapes:
        if isinstance(shape, coal.BVHModelBase):
            return "OBB" if shape.getNodeType() == coal.NODE_TYPE.BV_OBB else "OBBRSS"
    return "OBB"


def make_shape(kind: str, size: Sequence[float], mesh=None, bv: str = "OBBRSS"):
    """A coal collision geometry for a primitive (sizes as in :class:`Obstacle`); a mesh's BVH
    of bounding volumes ``bv`` (:data:`BV_TYPES`)."""
    import coal

    if kind == "box":
        return coal.Box(*map(float, size))
    if kind == "cylinder":
        return coal.Cylinder(float(size[0]), float(size[1]))
    if kind == "sphere":
        return coal.Sphere(float(size[0]))
    if kind == "mesh":
        return mesh_bvh(mesh.vertices, mesh.faces, bv)
    raise InvalidInput(f"kind must be one of ['box', 'cylinder', 'sphere', 'mesh'], got {kind!r}")


def mesh_bvh(vertices, faces, bv: str = "OBBRSS"):
    """coal's BVH of the triangles ``faces (F, 3)`` of ``vertices (V, 3)`` m, bounding volumes ``bv``."""
    import coal

    if bv not in BV_TYPES:
        raise InvalidInput(f"bv must be one of {list(BV_TYPES)}, got {bv!r}")
    model = coal.BVHModelOBB() if bv == "OBB" else coal.BVHModelOBBRSS()
    model.beginModel(len(faces), len(vertices))
    model.addVertices(np.asarray(vertices, dtype=float))
    model.addTriangles(np.asarray(faces, dtype=np.int64))
    model.endModel()
    return model


#: what depends on a mesh's vertices alone: id(mesh) -> (mesh, (2, 3) its local box, bv -> stand-in
#: or None, solid bound or None); the entry holds the mesh, so its id is not reused
_MESH_BOXES: dict = {}


def _mesh_entry(mesh) -> list:
    hit = _MESH_BOXES.get(id(mesh))
    if hit is None or hit[0] is not mesh:
        V = np.asarray(mesh.vertices, dtype=float)
        if len(_MESH_BOXES) >= 64:
            _MESH_BOXES.pop(next(iter(_MESH_BOXES)))
        hit = _MESH_BOXES[id(mesh)] = [mesh, np.array([V.min(axis=0), V.max(axis=0)]), None, None]
    return hit


def mesh_stand_in(mesh, bv: str = "OBB"):
    """A (memoised) BVH of bounding volumes ``bv`` of the 12 triangles of ``mesh``'s box in its
    own frame: the local box (coal's ``aabb_local``) and the node type of the mesh's BVH, built in
    ~20 us. It holds a mesh's place in a pinocchio model until a narrowphase needs the mesh
    (:class:`~cocoa_db.query.arm_motion.ArmCollisionModel`): pinocchio re-reads a geometry
    object's shape at each check, so the BVH can replace it in place (the same type)."""
    import coal

    entry = _mesh_entry(mesh)
    if entry[2] is None:
        entry[2] = {}
    if bv not in entry[2]:
        lo, hi = entry[1]
        corners = np.array([[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
        entry[2][bv] = mesh_bvh(corners, _BOX_FACES, bv)
    return entry[2][bv]


def mesh_bound(mesh, margin: float = 1e-4):
    """``(coal.Box, T_mesh_box (4, 4))``, memoised: a solid box holding ``mesh`` (its local box
    ``margin`` m wider on each side). A shape clear of it is clear of the mesh, so a check can
    test it first and build the mesh's BVH only for a shape that reaches it (the margin: no
    rounding of the box test can clear what touches the mesh)."""
    import coal

    entry = _mesh_entry(mesh)
    if entry[3] is None or entry[3][2] != margin:
        lo, hi = entry[1]
        T = np.eye(4)
        T[:3, 3] = (lo + hi) / 2
        entry[3] = (coal.Box(*(hi - lo + 2 * margin)), T, margin)
    return entry[3][:2]


#: the box's 12 triangles over corners k = x + 2 y + 4 z (bit a of k: the upper bound on axis a)
_BOX_FACES = ((0, 2, 1), (1, 2, 3), (4, 5, 6), (5, 7, 6), (0, 1, 4), (1, 5, 4),
              (2, 6, 3), (3, 6, 7), (0, 4, 2), (2, 4, 6), (1, 3, 5), (3, 7, 5))


def coal_transform(T):
    """A ``coal.Transform3s`` of a rigid ``(4, 4)`` transform (not validated: it sits in the
    collision loops, and its callers hold transforms that are rigid by construction)."""
    import coal

    T = np.asarray(T, dtype=float)
    return coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def make_geometry_data(geom_model):
    """pinocchio GeometryData whose requests give correct verdicts.

    coal 3.0.3 misses shallow cylinder-cylinder penetrations (a few mm) when a request has
    ``enable_contact = False``, pinocchio's default; python-fcl found them (see
    tests/test_collision.py). Asking for the contact makes coal run EPA and get them right.
    """
    import pinocchio as pin

    geom_data = pin.GeometryData(geom_model)
    reqs = geom_data.collisionRequests
    if len(reqs):   # the vector replaced at once (~15 us), not each request set through its proxy (~80 us for 280)
        reqs_new = type(reqs)()
        reqs_new.extend([_contact_request(reqs[0])] * len(reqs))
        geom_data.collisionRequests = reqs_new
    return geom_data


_CONTACT_REQUEST: list = []   # the memo of _contact_request
#: a coal 3 CollisionRequest's settings; tests/test_collision.py compares every attribute with
#: pinocchio's requests
_REQUEST_FIELDS = ("break_distance", "cached_gjk_guess", "enable_cached_gjk_guess", "cached_support_func_guess", "distance_upper_bound",
                   "enable_timings", "epa_max_iterations", "epa_tolerance", "gjk_convergence_criterion",
                   "gjk_convergence_criterion_type", "gjk_initial_guess", "gjk_max_iterations", "gjk_tolerance",
                   "gjk_variant", "num_max_contacts", "security_margin")


def _contact_request(pinocchio_request):
    """A ``coal.CollisionRequest`` with the settings of ``pinocchio_request`` (pinocchio's
    default for a pair, the same for every pair) and ``enable_contact``; made once (the vector
    holds copies)."""
    import coal

    if not _CONTACT_REQUEST:
        import warnings

        req = coal.CollisionRequest()
        with warnings.catch_warnings():   # enable_cached_gjk_guess: deprecated in coal 3, still a field of its own
            warnings.simplefilter("ignore", DeprecationWarning)
            for name in _REQUEST_FIELDS:
                setattr(req, name, getattr(pinocchio_request, name))
        req.enable_contact = True
        _CONTACT_REQUEST.append(req)
    return _CONTACT_REQUEST[0]


class CollisionChecker:
    """Batched collision checks of active configurations ``(N, nv)`` of a robot.

    >>> checker = CollisionChecker(robot, obstacles)
    >>> hits = checker.in_collision(qs, T_world_base)   # (N,) bool
    """

    def __init__(self, robot, obstacles: Sequence[Obstacle] = ()):
        import pinocchio as pin

        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.geom_model = robot.collision_model.copy()
        self.n_robot_geoms = len(self.geom_model.geometryObjects)
        self.n_self_pairs = len(self.geom_model.collisionPairs)
        self.obstacles = tuple(obstacles)
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise InvalidInput(f"obstacles must have unique names, got {names}")
        self._obstacle_ids = []
        for o in self.obstacles:
            gobj = pin.GeometryObject(f"obstacle:{o.name}", 0, 0, pin.SE3(o.T_world_obstacle), o.coal_shape())
            gid = self.geom_model.addGeometryObject(gobj)
            self._obstacle_ids.append(gid)
            for rid in range(self.n_robot_geoms):
                self.geom_model.addCollisionPair(pin.CollisionPair(rid, gid))
        self.geom_data = make_geometry_data(self.geom_model)
        self._T_world_obstacles = np.array([o.T_world_obstacle for o in self.obstacles]).reshape(-1, 4, 4)
        self._placed_for = None
        self._pairs_mode = "all"

    def _place_obstacles(self, T_world_base: np.ndarray) -> None:
        import pinocchio as pin

        key = T_world_base.tobytes()
        if self._placed_for == key or not self.obstacles:
            return
        T_base_obstacles = invert_transforms(T_world_base) @ self._T_world_obstacles
        for gid, T in zip(self._obstacle_ids, T_base_obstacles):
            self.geom_model.geometryObjects[gid].placement = pin.SE3(T)
        self._placed_for = key

    def _select_pairs(self, pairs: str) -> None:
        """Activate the robot's own pairs (``"self"``), the robot-obstacle pairs (``"scene"``) or both."""
        if self._pairs_mode == pairs:
            return
        for k in range(len(self.geom_model.collisionPairs)):
            on = pairs == "all" or (pairs == "self") == (k < self.n_self_pairs)
            self.geom_data.activateCollisionPair(k) if on else self.geom_data.deactivateCollisionPair(k)
        self._pairs_mode = pairs

    def _check(self, qs, T_world_base, pairs: str) -> np.ndarray:
        import pinocchio as pin

        qs = check_array("qs", qs, (Ellipsis, self.robot.nv))
        batch = qs.shape[:-1]
        flat = qs.reshape(-1, self.robot.nv)
        if T_world_base is None:
            Tb = np.broadcast_to(np.eye(4), (len(flat), 4, 4))
        else:
            Tb = check_transforms("T_world_base", T_world_base)
            Tb = np.broadcast_to(Tb, batch + (4, 4)).reshape(-1, 4, 4)
        self._select_pairs(pairs)
        out = np.empty(len(flat), dtype=bool)
        pin_qs = self.robot.to_pinocchio(flat)
        for i in range(len(flat)):
            self._place_obstacles(np.ascontiguousarray(Tb[i]))
            out[i] = pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, pin_qs[i], True)
        return out.reshape(batch)

    def in_collision(self, qs, T_world_base=None) -> np.ndarray:
        """``(...)`` bool: configuration ``qs (..., nv)`` collides with itself or the scene."""
        return self._check(qs, T_world_base, "all")

    def self_collision(self, qs) -> np.ndarray:
        """``(...)`` bool: configuration ``qs (..., nv)`` collides with itself."""
        return self._check(qs, None, "self")

    def scene_collision(self, qs, T_world_base=None) -> np.ndarray:
        """``(...)`` bool: the robot at ``qs (..., nv)`` touches a scene obstacle."""
        return self._check(qs, T_world_base, "scene")

    def colliding_pairs(self, q, T_world_base=None) -> list[tuple[str, str]]:
        """Names of every colliding geometry pair at one configuration ``q (nv,)`` (for messages)."""
        import pinocchio as pin

        q = check_array("q", q, (self.robot.nv,))
        self._place_obstacles(np.eye(4) if T_world_base is None else check_transforms("T_world_base", T_world_base))
        self._select_pairs("all")
        pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, self.robot.to_pinocchio(q), False)
        out = []
        for k, cp in enumerate(self.geom_model.collisionPairs):
            if self.geom_data.collisionResults[k].isCollision():
                g = self.geom_model.geometryObjects
                out.append((g[cp.first].name, g[cp.second].name))
        return out

    def geometry_placements(self, q) -> list[tuple[str, object, np.ndarray]]:
        """(name, coal shape, T_base_geometry (4, 4)) of every robot geometry at ``q (nv,)``:
        for drawings and for cross-checks with another collision library."""
        import pinocchio as pin

        q = check_array("q", q, (self.robot.nv,))
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, self.robot.to_pinocchio(q))
        return [
            (g.name, g.geometry, self.geom_data.oMg[k].homogeneous.copy())
            for k, g in enumerate(self.geom_model.geometryObjects[: self.n_robot_geoms])
        ]


_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


class ArmPairs:
    """Which collision pairs of one arm's model can touch at each of a batch of arm
    configurations: a cull in numpy, before pinocchio checks the survivors one pair at a time.

    ``model``/``geom_model``/``geom_data``: pinocchio's (the obstacles already in the root
    frame); ``arm_joint_names``: the moving joints (revolute about x, y or z: ``supported`` is
    False otherwise, and the caller keeps its own path). :meth:`boxes` runs the forward
    kinematics of ``K`` configurations ``(K, n)`` at once (the arm's joints; the joints below
    them, such as the gripper's, stay where the rest configuration puts them) and boxes each
    moving geometry (its local box rotated, ``margin`` m wider); :meth:`live` keeps, per
    configuration, the pairs whose boxes overlap (moving against static: the static
    geometry's box at the rest configuration; moving against moving). A culled pair cannot
    touch, so checking only the live ones gives the verdicts of checking them all.
    :meth:`refresh` re-reads the static placements (rest configuration, obstacle poses)."""

    def __init__(self, model, geom_model, geom_data, arm_joint_names, q_pin_rest, margin: float = 1e-4,
                 shared: dict | None = None, n_robot: int = 0):
        # ``shared``: a dict the caller keeps for one robot model, arm and margin whose first
        # ``n_robot`` geometries are always the same robot geometries (ArmTemplate): what depends on
        # them alone (joint chain, their local boxes, their boxes per rest configuration) is computed
        # there once; the rest (obstacles, a held object) per instance
        self._memo = shared if shared is not None else {}
        self._n_robot = int(n_robot) if shared is not None else 0
        self.model, self.geom_model, self.margin = model, geom_model, float(margin)
        joints_key = ("joints", tuple(arm_joint_names))
        if joints_key not in self._memo:
            self._memo[joints_key] = self._joint_structure(model, arm_joint_names)
        self._arm_ids, self._parents, self._axis, self.supported, self._moving_joints = self._memo[joints_key]
        moving = set(self._moving_joints)
        gobjs = geom_model.geometryObjects
        self._moving = [g for g, o in enumerate(gobjs) if o.parentJoint in moving]
        moving_g = np.zeros(len(gobjs), dtype=bool)
        moving_g[self._moving] = True
        self._static = np.flatnonzero(~moving_g).tolist()
        slot = np.empty(len(gobjs), dtype=int)   # each geometry's row among the moving or the static ones
        slot[self._moving], slot[self._static] = np.arange(len(self._moving)), np.arange(len(self._static))
        if ("local", self._n_robot) not in self._memo:
            self._memo["local", self._n_robot] = [_local_box(gobjs[g].geometry) for g in range(self._n_robot)]
        robot_boxes = self._memo["local", self._n_robot]
        self._local = robot_boxes + [_local_box(gobjs[g].geometry) for g in range(self._n_robot, len(gobjs))]
        # the active pairs, in their order: moving against moving, moving against static
        ab = pair_geometries(geom_model)
        k = np.flatnonzero(np.array(geom_data.activeCollisionPairs, dtype=bool).reshape(-1))
        a, b = ab[k, 0], ab[k, 1]
        ma, mb = moving_g[a], moving_g[b]
        both, one = ma & mb, ma ^ mb
        mv, st = np.where(ma, a, b)[one], np.where(ma, b, a)[one]
        self._ms = np.stack([slot[mv], slot[st], k[one]], axis=1).reshape(-1, 3)
        self._mm = np.stack([slot[a[both]], slot[b[both]], k[both]], axis=1).reshape(-1, 3)
        self._supported_joints = self.supported
        self.refresh(q_pin_rest)

    @staticmethod
    def _joint_structure(model, arm_joint_names):
        """The arm's joint ids, the model's parents, each arm joint's axis, whether all are
        revolute about x, y or z, and the joints the arm moves (parents first)."""
        arm_ids = [model.getJointId(j) for j in arm_joint_names]
        joints, parents = model.joints, list(model.parents)   # (each access converts the whole vector)
        kinds = [joints[j].shortname() for j in arm_ids]
        moving = []
        for jid in range(1, model.njoints):   # pinocchio's order: parents first
            if jid in arm_ids or parents[jid] in moving:
                moving.append(jid)
        return arm_ids, parents, [_AXES.get(k, 0) for k in kinds], all(k in _AXES for k in kinds), moving

    def refresh(self, q_pin_rest) -> None:
        """Re-read what does not move with the arm at ``q_pin_rest (nq,)`` (pinocchio's
        configuration) and the obstacles' current placements in ``geom_model``."""
        q_pin_rest = np.asarray(q_pin_rest, dtype=float)
        n = self._n_robot
        key = ("rest", q_pin_rest.tobytes())
        hit = self._memo.get(key)
        if hit is None:
            hit = self._rest_part(q_pin_rest, [g for g in self._moving if g < n], [g for g in self._static if g < n])
            if n:
                rest = [k for k in list(self._memo) if k[0] == "rest"]
                for k in rest[: max(0, len(rest) - 31)]:   # at most 32 rest configurations kept
                    self._memo.pop(k, None)
                self._memo[key] = hit
        chain, supported, oMi, (ganchor, gc, gh), sbox = hit
        self._chain = chain
        self.supported = self._supported_joints and supported   # parents first
        if len(self._moving) > len(ganchor) or len(self._static) > len(sbox):   # obstacles, a held object
            extra = self._rest_part(q_pin_rest, [g for g in self._moving if g >= n], [g for g in self._static if g >= n],
                                    chain_oMi=(chain, oMi))
            ganchor, gc, gh = (np.concatenate([a, b]) for a, b in zip((ganchor, gc, gh), extra[3]))
            sbox = np.concatenate([sbox, extra[4]])
        self._ganchor, self._gc, self._gh, self._sbox = ganchor, gc, gh, sbox

    def _rest_part(self, q_pin_rest, moving, static, chain_oMi=None):
        """The chain (T_j = T_anchor @ C_j @ R_axis(q_j)), whether it runs parents first, the
        joints' rest placements, and of geometries ``moving`` their anchor joint, box centre and
        half extents in its frame, of ``static`` their boxes in the root frame, at ``q_pin_rest``."""
        import pinocchio as pin

        model, gobjs = self.model, self.geom_model.geometryObjects
        arm = {j: k for k, j in enumerate(self._arm_ids)}
        if chain_oMi is None:
            data = model.createData()
            pin.forwardKinematics(model, data, q_pin_rest)
            placements, liMi = model.jointPlacements, data.liMi
            oMi = [M.homogeneous for M in data.oMi]
            anchor, fixed = {}, {}   # moving joint -> (arm joint index or -1, its pose in that joint's frame)
            for j in self._moving_joints:
                p = self._parents[j]
                if p in arm:
                    up, F = arm[p], np.eye(4)
                elif p in anchor:
                    up, F = anchor[p], fixed[p]
                else:
                    up, F = -1, oMi[p]
                anchor[j] = up
                fixed[j] = F @ (placements[j].homogeneous if j in arm else liMi[j].homogeneous)
            chain = [(anchor[j], fixed[j]) for j in self._arm_ids]
            links = (anchor, fixed)
        else:
            chain, (oMi, links) = chain_oMi[0], chain_oMi[1]
        anchor, fixed = links
        supported = all(up < k for k, (up, _) in enumerate(chain))
        place, box, ganchor = [], [], []
        for g in moving:
            j = gobjs[g].parentJoint
            k, F = (arm[j], np.eye(4)) if j in arm else (anchor[j], fixed[j])
            ganchor.append(k)
            place.append(F @ gobjs[g].placement.homogeneous)
            box.append(self._local[g])
        place, box = np.array(place).reshape(-1, 4, 4), np.array(box).reshape(-1, 2, 3)
        # each geometry's box in its anchor joint's frame: centre, half extents (|R| h boxes the rotated box)
        gc = np.einsum("gij,gj->gi", place[:, :3, :3], (box[:, 0] + box[:, 1]) / 2) + place[:, :3, 3]
        gh = np.einsum("gij,gj->gi", np.abs(place[:, :3, :3]), (box[:, 1] - box[:, 0]) / 2) + self.margin
        boxes = [_world_box(self._local[g], oMi[gobjs[g].parentJoint] @ gobjs[g].placement.homogeneous) for g in static]
        return chain, supported, (oMi, links), (np.array(ganchor, dtype=int), gc, gh), np.array(boxes).reshape(-1, 2, 3)

    def joint_poses(self, qs) -> np.ndarray:
        """``(n, K, 4, 4)`` the arm joints' placements in the root frame at arm configurations
        ``qs (K, n)``: down the chain, one product and one rotation about the joint's axis each."""
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        c, s = np.cos(qs.T)[:, :, None], np.sin(qs.T)[:, :, None]
        out = np.empty((len(self._chain), len(qs), 4, 4))
        for k, (up, C) in enumerate(self._chain):
            M = C if up < 0 else out[up] @ C
            a = self._axis[k]
            u, v = (a + 1) % 3, (a + 2) % 3       # R_a(q): e_u -> c e_u + s e_v, e_v -> -s e_u + c e_v
            Mu, Mv = M[..., u], M[..., v]
            out[k, :, :, u] = c[k] * Mu + s[k] * Mv
            out[k, :, :, v] = c[k] * Mv - s[k] * Mu
            out[k, :, :, a] = M[..., a]
            out[k, :, :, 3] = M[..., 3]
        return out

    def boxes(self, qs) -> tuple[np.ndarray, np.ndarray]:
        """``lo, hi (Gm, K, 3)``: the moving geometries' boxes at arm configurations ``qs (K, n)``."""
        T = self.joint_poses(qs)
        A = T[self._ganchor]                                 # (Gm, K, 4, 4)
        c, h = self._gc[:, None], self._gh[:, None]          # (Gm, 1, 3)
        R = A[..., :3, :3]
        centre = A[..., :3, 3] + R[..., 0] * c[..., 0:1] + R[..., 1] * c[..., 1:2] + R[..., 2] * c[..., 2:3]
        R = np.abs(R)
        half = R[..., 0] * h[..., 0:1] + R[..., 1] * h[..., 1:2] + R[..., 2] * h[..., 2:3]
        return centre - half, centre + half

    def live(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """The pairs that can touch at the configurations boxed by ``lo, hi (Gm, K, 3)``:
        ``ids (L,)`` rows of ``geom_model.collisionPairs`` and ``(K, L)`` bool, where their
        boxes overlap (moving against static: the batch's union per geometry first)."""
        ulo, uhi = lo.min(axis=1), hi.max(axis=1)
        sb = self._sbox
        m, s = self._ms[:, 0], self._ms[:, 1]
        rows = self._ms[np.all((ulo[m] <= sb[s, 1]) & (uhi[m] >= sb[s, 0]), axis=1)]
        m, s = rows[:, 0], rows[:, 1]
        hit_ms = np.all((lo[m] <= sb[s, None, 1]) & (hi[m] >= sb[s, None, 0]), axis=2)      # (L1, K)
        a, b = self._mm[:, 0], self._mm[:, 1]
        hit_mm = np.all((lo[a] <= hi[b]) & (hi[a] >= lo[b]), axis=2)                           # (L2, K)
        return np.concatenate([rows[:, 2], self._mm[:, 2]]), np.ascontiguousarray(np.concatenate([hit_ms, hit_mm]).T)


def pair_geometries(geom_model) -> np.ndarray:
    """``(P, 2)`` the two geometries of each collision pair of a pinocchio ``GeometryModel``, in
    the pairs' order, each as (lower, higher) index: from its pair mapping in one array read
    (~3 us, against ~0.2 ms reading 280 pairs one by one, a query's first call). A pair added
    as (higher, lower), such as a held object's with an obstacle, comes out turned: the box
    tests (:class:`ArmPairs`) are symmetric. Read pair by pair when the mapping is missing or
    does not hold each pair once."""
    P = len(geom_model.collisionPairs)
    M = getattr(geom_model, "collisionPairMapping", None)
    if M is not None:
        M = np.asarray(M)
        i, j = np.nonzero(np.triu(M >= 0, 1))
        k = M[i, j]
        if len(k) == P and np.array_equal(np.sort(k), np.arange(P)):
            out = np.empty((P, 2), dtype=int)
            out[k, 0], out[k, 1] = i, j
            return out
    ab = np.array([(cp.first, cp.second) for cp in geom_model.collisionPairs], dtype=int).reshape(-1, 2)
    return np.sort(ab, axis=1)


def _local_box(shape) -> np.ndarray:
    """``(2, 3)`` the shape's box in its own frame (coal's local AABB)."""
    shape.computeLocalAABB()
    a = shape.aabb_local
    return np.array([a.min_, a.max_], dtype=float)


def _world_box(box, T) -> np.ndarray:
    """``(2, 3)`` the axis-aligned box of the local box ``box (2, 3)`` placed by ``T (4, 4)``."""
    c, h = (box[0] + box[1]) / 2, (box[1] - box[0]) / 2
    cw, hw = T[:3, :3] @ c + T[:3, 3], np.abs(T[:3, :3]) @ h
    return np.array([cw - hw, cw + hw])

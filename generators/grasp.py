"""The grasp database: force-closure grasps of one object by one gripper (thesis Section 4.3).

OpenRAVE's grasper, with Dex-Net's torque scaling and robustness:

- **approach rays**: a grid of spacing ``grid_spacing`` (0.02 m) on the six faces of the
  object's bounding box grown by ``box_padding`` (0.01 m), each ray cast inward; its first hit
  and the surface normal there give an approach along the negative normal;
- for each ray, each ``preshape`` (the SRDF ``open`` state), each ``roll`` (0, pi/2, pi, 3pi/2)
  and each ``standoff`` (0, 0.025 m): move the open gripper along the approach until it touches,
  back off by the standoff, close the fingers until each touches or reaches its limit
  (:class:`cocoa_db.gripper.GraspSimulator`);
- keep the grasps in **force closure** (:mod:`cocoa_db.grasp_quality`: 8-edge friction cones,
  torques scaled by the object's characteristic length, qhull), with their **epsilon** and
  **hull volume**, and their **robustness**: the fraction of ``robust_samples`` re-simulated
  grasps with Gaussian pose noise (about the approach point) and friction noise that stay in
  force closure (10 samples by default; Dex-Net: 25 samples, 5 mm, friction 0.1);
- store them **best first** (robustness, then epsilon) in ``grasp.<gripper>.<object>.h5``.

The work runs in parallel over approach rays with :mod:`cocoa_db.jobs` (chunks of
``rays_per_chunk`` rays, each ray with its own seed), so a build with 1 worker, N workers or a
Dask cluster writes the same datasets; ``resume=True`` continues a killed build.

The grasp pose stored is ``T_object_gripper``: the pose of the gripper's **tool frame**
(``left_tool`` for CoCoA) in the object frame, as a row ``[x y z qx qy qz qw]``, so that
``T_world_tool = T_world_object @ T_object_gripper`` is the tool pose to give to IK.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput

FORMAT = "cocoa-db/grasp"
FORMAT_VERSION = 1
GENERATOR_VERSION = "1"

_PI = float(np.pi)


def _floats(name: str, value, *, low: float | None = None, nonempty: bool = True) -> tuple:
    try:
        vals = tuple(float(v) for v in value)
    except TypeError:
        raise InvalidInput(f"{name} must be a sequence of numbers, got {value!r}") from None
    if nonempty and not vals:
        raise InvalidInput(f"{name} must not be empty")
    if not all(np.isfinite(vals)) or (low is not None and any(v < low for v in vals)):
        raise InvalidInput(f"{name} must hold finite numbers{'' if low is None else f' >= {low:g}'}, got {value!r}")
    if len(set(vals)) != len(vals):
        raise InvalidInput(f"{name} must not repeat values, got {value!r}")
    return vals


@dataclass(frozen=True)
class GraspConfig:
    """Sampling, simulation, quality and robustness parameters of a grasp database build."""

    #: SRDF end effector (or its arm) whose gripper grasps
    gripper: str = "left_gripper"
    #: m, spacing of the approach-ray grid on the bounding box faces (OpenRAVE 0.02)
    grid_spacing: float = 0.02
    #: m, the bounding box is grown by this on every side (OpenRAVE 0.01)
    box_padding: float = 0.01
    #: rad, rolls about the approach direction (OpenRAVE 0, pi/2, pi, 3pi/2)
    rolls: tuple = (0.0, _PI / 2, _PI, 3 * _PI / 2)
    #: m, distances backed off after the first contact (OpenRAVE 0, 0.025)
    standoffs: tuple = (0.0, 0.025)
    #: rad, gripper values the fingers start from; empty = the SRDF "open" state
    preshapes: tuple = ()
    #: Coulomb friction; None = the object's (from the library)
    friction: float | None = None
    #: edges per linearised friction cone (8)
    friction_edges: int = 8
    #: "hard" (point contacts with friction, OpenRAVE) or "soft" (+ torsional friction)
    contact_model: str = "hard"
    #: m, soft contacts: torsional friction = friction * torsion_radius * normal force (0.005)
    torsion_radius: float = 0.005
    #: perturbed re-simulations per force-closure grasp for its robustness (10; Dex-Net uses 25,
    #: which takes the mug past 60 s on a shared 2-core machine); 0 = none
    robust_samples: int = 10
    #: m, standard deviation of the grasp position noise, per axis (Dex-Net 0.005)
    robust_translation_sigma: float = 0.005
    #: rad, standard deviation of the grasp rotation noise about each axis (0.05)
    robust_rotation_sigma: float = 0.05
    #: standard deviation of the friction coefficient noise, absolute (Dex-Net 0.1; kept >= 0)
    robust_friction_sigma: float = 0.1
    #: m, a gripper shape this close to the object touches (1e-4)
    tolerance: float = 1e-4
    #: m, object surface this close to a shape is in its contact patch (2e-4)
    contact_margin: float = 2e-4
    #: contacts stored per grasp (the width C of the contact datasets; more are dropped) (16)
    max_contacts: int = 16
    #: approach rays per job chunk (4)
    rays_per_chunk: int = 4
    #: base random seed (0)
    seed: int = 0

    def __post_init__(self):
        if not isinstance(self.gripper, str) or not self.gripper:
            raise InvalidInput(f"gripper must be an SRDF end effector name, got {self.gripper!r}")
        for name in ("grid_spacing", "tolerance", "contact_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise InvalidInput(f"{name} must be a finite number > 0 m, got {v!r}")
        for name in ("box_padding", "torsion_radius", "robust_translation_sigma", "robust_rotation_sigma",
                     "robust_friction_sigma"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise InvalidInput(f"{name} must be a finite number >= 0, got {v!r}")
        if self.contact_margin < self.tolerance:
            raise InvalidInput(f"contact_margin must be >= tolerance ({self.tolerance:g} m), got {self.contact_margin:g}")
        object.__setattr__(self, "rolls", _floats("rolls", self.rolls))
        object.__setattr__(self, "standoffs", _floats("standoffs", self.standoffs, low=0.0))
        object.__setattr__(self, "preshapes", _floats("preshapes", self.preshapes, nonempty=False))
        if self.friction is not None and (isinstance(self.friction, bool) or not np.isfinite(self.friction) or self.friction < 0):
            raise InvalidInput(f"friction must be None (the object's) or a number >= 0, got {self.friction!r}")
        for name, low in (("friction_edges", 3), ("robust_samples", 0), ("max_contacts", 1), ("rays_per_chunk", 1),
                          ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise InvalidInput(f"{name} must be an integer >= {low}, got {v!r}")
        if self.contact_model not in ("hard", "soft"):
            raise InvalidInput(f"contact_model must be one of ['hard', 'soft'], got {self.contact_model!r}")
        n = np.max(np.abs(np.asarray(self.rolls)))
        if n > 4 * _PI:
            raise InvalidInput(f"rolls must be angles in rad (|roll| <= 4 pi), got {self.rolls!r}")

    def quality_config(self):
        from cocoa_db.grasp_quality import QualityConfig

        return QualityConfig(self.friction_edges, self.contact_model, self.torsion_radius)


# ----------------------------------------------------------------------------------------
# approach rays
@dataclass
class ApproachRays:
    """Approach rays of an object, in the object frame."""

    origins: np.ndarray     #: (R, 3) m, on the grown bounding box
    cast: np.ndarray        #: (R, 3) unit, the inward direction each ray was cast in
    points: np.ndarray      #: (R, 3) m, first hit on the object
    normals: np.ndarray     #: (R, 3) unit outward surface normal at the hit
    n_cast: int = 0         #: rays cast (hits and misses)

    @property
    def directions(self) -> np.ndarray:
        """(R, 3) approach directions: the negative surface normals."""
        return -self.normals

    def __len__(self) -> int:
        return len(self.points)


def _grid_axis(extent: float, delta: float) -> np.ndarray:
    """OpenRAVE's 1-D grid: from -extent in steps of delta (below -delta/4), 0, and delta, 2 delta,
    ... below extent (a point within 1e-9 delta of extent, from rounding, is left out)."""
    return np.r_[np.arange(-extent, -0.25 * delta, delta), 0.0, np.arange(delta, extent - 1e-9 * delta, delta)]


def approach_rays(mesh, grid_spacing: float = 0.02, box_padding: float = 0.01) -> ApproachRays:
    """OpenRAVE's ``computeBoxApproachRays``: a grid on each face of the bounding box grown by
    ``box_padding``, rays cast inward, the first hit and its outward normal (flipped to face
    the ray if the mesh says otherwise)."""
    from cocoa_db.objects import ray_hits

    lo, hi = np.asarray(mesh.bounds, dtype=float)
    centre, e = (lo + hi) / 2, (hi - lo) / 2 + box_padding
    origins, casts = [], []
    for axis in (2, 1, 0):  # OpenRAVE's order: +-z, +-y, +-x faces
        u, v = [k for k in (0, 1, 2) if k != axis]
        U, V = np.meshgrid(_grid_axis(e[u], grid_spacing), _grid_axis(e[v], grid_spacing))
        for sign in (1.0, -1.0):
            o = np.zeros((U.size, 3))
            o[:, axis] = sign * e[axis]
            o[:, u], o[:, v] = U.ravel(), V.ravel()
            d = np.zeros(3)
            d[axis] = -sign
            origins.append(centre + o)
            casts.append(np.tile(d, (U.size, 1)))
    O, D = np.vstack(origins), np.vstack(casts)
    h = ray_hits(mesh, O, D)
    n = h.normals[h.hit]
    flip = np.sum(n * D[h.hit], axis=1) > 0
    n[flip] *= -1
    return ApproachRays(O[h.hit], D[h.hit], h.points[h.hit], n, n_cast=len(O))


# ----------------------------------------------------------------------------------------
# the store's identity
def grasp_store_name(gripper_name: str, object_name: str) -> str:
    return f"grasp.{gripper_name}.{object_name}.h5"


def grasp_hash(gripper, obj) -> str:
    """The ``robot_hash`` of a grasp store: the gripper's geometry and kinematics and the object."""
    return hashlib.sha256(f"{gripper.geometry_hash()}:{obj.mesh_hash}".encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------
# work (runs in the workers)
_WORKER_CACHE: dict = {}


def _simulator(payload: dict):
    """The worker's (gripper, simulator) for a payload, built once per process."""
    key = (payload["urdf"], payload["srdf"], payload["config"]["gripper"], payload["object"]["mesh_hash"],
           payload["config"]["tolerance"], payload["config"]["contact_margin"])
    if key not in _WORKER_CACHE:
        import trimesh

        from cocoa_db.gripper import Gripper, GraspSimulator
        from cocoa_db.robot import load_robot

        robot = load_robot(payload["urdf"], payload["srdf"])
        gripper = Gripper.from_robot(robot, payload["config"]["gripper"])
        mesh = trimesh.Trimesh(payload["vertices"], payload["faces"], process=False)
        sim = GraspSimulator(gripper, mesh, tolerance=payload["config"]["tolerance"],
                             contact_margin=payload["config"]["contact_margin"])
        _WORKER_CACHE.clear()
        _WORKER_CACHE[key] = (gripper, sim)
    return _WORKER_CACHE[key]


def _random_perturbation(rng: np.random.Generator, sigma_t: float, sigma_r: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    P = np.eye(4)
    P[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, sigma_r, 3)).as_matrix()
    P[:3, 3] = rng.normal(0.0, sigma_t, 3)
    return P


def _pad(a: np.ndarray, C: int, fill) -> np.ndarray:
    out = np.full((C,) + a.shape[1:], fill, dtype=a.dtype if a.dtype.kind != "f" else float)
    n = min(C, len(a))
    out[:n] = a[:n]
    return out


def work(chunk) -> dict:
    """Simulate and rate every grasp of the chunk's approach rays (a pure function of the chunk)."""
    from cocoa_db.grasp_quality import QualityConfig, force_closure, grasp_quality
    from cocoa_db.spatial import transforms_to_rows

    p = chunk.payload
    cfg = p["config"]
    gripper, sim = _simulator(p)
    qcfg = QualityConfig(cfg["friction_edges"], cfg["contact_model"], cfg["torsion_radius"])
    obj = p["object"]
    mu = float(obj["friction"] if cfg["friction"] is None else cfg["friction"])
    com, L = np.asarray(obj["center_of_mass"]), float(obj["characteristic_length"])
    preshapes = tuple(cfg["preshapes"]) or (gripper.open_value,)
    F, C = len(gripper.fingers), int(cfg["max_contacts"])
    rows = {k: [] for k in ("T_object_gripper", "approach_direction", "approach_point", "roll", "standoff", "preshape",
                            "finger_values", "finger_touching", "contacts", "contact_normals", "contact_links",
                            "n_contacts", "epsilon", "volume", "robustness", "ray_index")}
    tested = valid = 0
    for ray, point, direction in zip(p["ray_index"], p["points"], p["directions"]):
        combo = 0
        for pre in preshapes:
            for roll in cfg["rolls"]:
                for standoff in cfg["standoffs"]:
                    combo += 1
                    tested += 1
                    g = sim.simulate(point, direction, roll, standoff, pre)
                    if not g.valid:
                        continue
                    valid += 1
                    c = g.contacts
                    if not force_closure(c.points, c.normals, mu, com, L, qcfg):
                        continue
                    q = grasp_quality(c.points, c.normals, mu, com, L, qcfg)
                    if not q.force_closure:  # pragma: no cover - the LP and the hull disagree only at ~1e-9
                        continue
                    n_fc = 0
                    rng = np.random.default_rng([int(chunk.seed), int(ray), combo])
                    for _ in range(int(cfg["robust_samples"])):
                        P = _random_perturbation(rng, cfg["robust_translation_sigma"], cfg["robust_rotation_sigma"])
                        mu_k = max(0.0, mu + rng.normal(0.0, cfg["robust_friction_sigma"]))
                        gk = sim.simulate(point, direction, roll, standoff, pre, perturbation=P)
                        if gk.valid:
                            n_fc += force_closure(gk.contacts.points, gk.contacts.normals, mu_k, com, L, qcfg)
                    ns = int(cfg["robust_samples"])
                    rows["T_object_gripper"].append(transforms_to_rows(g.T_object_tool))
                    rows["approach_direction"].append(np.asarray(direction, dtype=float))
                    rows["approach_point"].append(np.asarray(point, dtype=float))
                    rows["roll"].append(roll)
                    rows["standoff"].append(standoff)
                    rows["preshape"].append(pre)
                    rows["finger_values"].append(g.finger_values)
                    rows["finger_touching"].append(g.finger_touching)
                    rows["contacts"].append(_pad(c.points, C, np.nan))
                    rows["contact_normals"].append(_pad(c.normals, C, np.nan))
                    rows["contact_links"].append(_pad(c.shapes.astype(np.int16), C, -1))
                    rows["n_contacts"].append(min(len(c), C))
                    rows["epsilon"].append(q.epsilon)
                    rows["volume"].append(q.volume)
                    rows["robustness"].append(n_fc / ns if ns else np.nan)
                    rows["ray_index"].append(ray)
    shapes = {"T_object_gripper": (7,), "approach_direction": (3,), "approach_point": (3,), "finger_values": (F,),
              "finger_touching": (F,), "contacts": (C, 3), "contact_normals": (C, 3), "contact_links": (C,)}
    dtypes = {"finger_touching": bool, "contact_links": np.int16, "n_contacts": np.int16, "ray_index": np.int64}
    out = {}
    for k, v in rows.items():
        dt = dtypes.get(k, float)
        out[k] = np.array(v, dtype=dt).reshape((len(v),) + shapes.get(k, ()))
    out["stats"] = np.array([[chunk.id, tested, valid, len(rows["epsilon"])]], dtype=np.int64)
    return out


# ----------------------------------------------------------------------------------------
# dataset descriptions: units and columns
def _describe(gripper, C: int) -> dict:
    fingers = [f.joint for f in gripper.fingers]
    return {
        "T_object_gripper": ("m, 1", ["x", "y", "z", "qx", "qy", "qz", "qw"]),
        "approach_direction": ("1", ["x", "y", "z"]),
        "approach_point": ("m", ["x", "y", "z"]),
        "roll": ("rad", None),
        "standoff": ("m", None),
        "preshape": ("rad", None),
        "finger_values": ("rad", fingers),
        "finger_touching": ("1", fingers),
        "contacts": ("m", ["x", "y", "z"]),
        "contact_normals": ("1", ["x", "y", "z"]),
        "contact_links": ("1", None),
        "n_contacts": ("1", None),
        "epsilon": ("1", None),
        "volume": ("1", None),
        "robustness": ("1", None),
        "ray_index": ("1", None),
    }


@dataclass
class GraspBuildResult:
    """What a grasp database build did."""

    path: Path               #: the committed store
    object: str              #: object name
    gripper: str             #: gripper name
    n_rays: int              #: approach rays that hit the object
    n_rays_cast: int         #: rays cast
    n_tested: int            #: grasps simulated (rays x preshapes x rolls x standoffs)
    n_valid: int             #: simulated grasps with a valid closing
    n_force_closure: int     #: grasps stored
    seconds: float           #: wall time of the build, s
    workers: int             #: workers used
    executor: str            #: job executor

    @property
    def tested_per_second(self) -> float:
        return self.n_tested / self.seconds if self.seconds > 0 else float("inf")

    def summary_line(self) -> str:
        return (f"{self.object}: {self.n_force_closure} force-closure grasps of {self.n_tested} tested "
                f"({self.n_rays} approach rays) in {self.seconds:.1f} s, {self.tested_per_second:.0f} grasps/s "
                f"-> {self.path}")


def plan(obj, config: GraspConfig, robot, rays: ApproachRays | None = None) -> list:
    """The build's chunks: ``rays_per_chunk`` approach rays each, in ray order."""
    from cocoa_db.jobs import Chunk

    rays = rays if rays is not None else approach_rays(obj.mesh, config.grid_spacing, config.box_padding)
    base = {
        "urdf": str(robot.urdf_path), "srdf": str(robot.srdf_path), "config": asdict(config),
        "vertices": np.asarray(obj.mesh.vertices, dtype=float), "faces": np.asarray(obj.mesh.faces, dtype=np.int64),
        "object": {"name": obj.name, "friction": obj.friction, "center_of_mass": obj.center_of_mass.tolist(),
                   "characteristic_length": obj.characteristic_length, "mesh_hash": obj.mesh_hash},
    }
    n = len(rays)
    k = config.rays_per_chunk
    chunks = []
    for cid, s in enumerate(range(0, n, k)):
        idx = np.arange(s, min(n, s + k))
        payload = dict(base, ray_index=idx, points=rays.points[idx], directions=rays.directions[idx])
        chunks.append(Chunk(id=cid, seed=int(config.seed), payload=payload, weight=len(idx)))
    return chunks


def expected_robot_hash(robot, manipulator: str, config: dict) -> str:
    """The ``robot_hash`` a grasp store should have for this robot and the library's current
    object (what ``cocoa-db verify --robot`` checks); ``config`` is the store's config."""
    from cocoa_db.gripper import Gripper
    from cocoa_db.objects import ObjectLibrary

    if "object" not in config:
        raise InvalidInput("config must name the store's 'object' (a grasp store's config does)")
    obj = ObjectLibrary(config.get("library")).load(config["object"])
    return grasp_hash(Gripper.from_robot(robot, config.get("gripper")), obj)


def build_grasp_database(obj, config: GraspConfig | None = None, out_dir=".", *, robot=None,
                         executor: str = "processes", workers: int | None = None, scheduler=None,
                         resume: bool = False, progress: bool = True, rebuild_command: str | None = None,
                         library: str | None = None) -> GraspBuildResult:
    """Build ``grasp.<gripper>.<object>.h5`` in ``out_dir`` for a :class:`~cocoa_db.objects.GraspObject`
    (or the name of one in ``library``).

    ``library``: the object library file the object came from (None: the built-in one), recorded
    in the store's config with the object's name so that ``cocoa-db verify --robot`` can check it.
    """
    from cocoa_db import jobs, store
    from cocoa_db.gripper import Gripper
    from cocoa_db.robot import load_robot

    from cocoa_db.objects import GraspObject, ObjectLibrary

    config = config or GraspConfig()
    if not isinstance(config, GraspConfig):
        raise InvalidInput(f"config must be a GraspConfig, got {type(config).__name__}")
    if isinstance(obj, str):
        obj = ObjectLibrary(library).load(obj)
    if not isinstance(obj, GraspObject):
        raise InvalidInput(f"obj must be a GraspObject or an object name, got {type(obj).__name__}")
    robot = robot or load_robot()
    gripper = Gripper.from_robot(robot, config.gripper)
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise InvalidInput(f"out_dir must be an existing directory, got {str(out_dir)!r}")
    path = out_dir / grasp_store_name(gripper.name, obj.name)
    t0 = time.perf_counter()
    rays = approach_rays(obj.mesh, config.grid_spacing, config.box_padding)
    chunks = plan(obj, config, robot, rays)
    C = config.max_contacts
    desc = _describe(gripper, C)
    cmd = rebuild_command or f"cocoa-db build grasp --object {obj.name} --out {out_dir}"
    w = store.create(path, format=FORMAT, format_version=FORMAT_VERSION, robot_hash=grasp_hash(gripper, obj),
                     manipulator=gripper.manipulator,
                     config=dict(asdict(config), object=obj.name, library=None if library is None else str(library)),
                     generator_version=GENERATOR_VERSION,
                     rebuild_command=cmd, resume=resume)
    with w:
        def merge(chunk, arrays):
            for name, arr in arrays.items():
                units, cols = desc.get(name, ("1", None))
                w.append(f"raw/{name}", arr, units=units, columns=cols if name != "stats" else
                         ["chunk", "tested", "valid", "force_closure"])
            w.mark_done(chunk.id)

        report = jobs.run(chunks, work, merge, executor=executor, workers=workers, scheduler=scheduler,
                          skip=w.done_chunks(), label=f"grasp {obj.name}", unit="rays", progress=progress,
                          preload=["cocoa_db.gripper", "cocoa_db.grasp_quality", "coal", "pinocchio", "trimesh", "scipy.spatial"])
        names = w.names()
        raw = {k: w.read(f"raw/{k}") for k in list(desc) + ["stats"] if f"raw/{k}" in names}
        stats = raw.pop("stats", np.zeros((0, 4), dtype=np.int64))
        G = len(raw.get("epsilon", ()))
        # best first: robustness, then epsilon, then the sampling order
        order = np.lexsort((np.arange(G), -raw["epsilon"], -np.nan_to_num(raw["robustness"], nan=-1.0))) if G else np.arange(0)
        for name, (units, cols) in desc.items():
            if name in raw:
                arr = raw[name][order]
            else:  # no grasp at all: empty datasets of the right width
                width = {"T_object_gripper": (7,), "approach_direction": (3,), "approach_point": (3,),
                         "finger_values": (len(gripper.fingers),), "finger_touching": (len(gripper.fingers),),
                         "contacts": (C, 3), "contact_normals": (C, 3), "contact_links": (C,)}.get(name, ())
                arr = np.zeros((0,) + width)
            w.write(name, arr, units=units, columns=cols)
        # the object itself, so that a store can be drawn or checked without the library
        w.write("object_vertices", np.asarray(obj.mesh.vertices, dtype=float), units="m", columns=["x", "y", "z"])
        w.write("object_faces", np.asarray(obj.mesh.faces, dtype=np.int64), units="1")
        for name in names:
            if name.startswith("raw/"):
                w.delete(name)
        seconds = time.perf_counter() - t0
        n_tested, n_valid, n_fc = (int(x) for x in stats[:, 1:].sum(axis=0)) if len(stats) else (0, 0, 0)
        w.set_attr("object", obj.properties())
        w.set_attr("gripper", gripper.summary())
        w.set_attr("grasp_frame", gripper.tool_frame)
        w.set_attr("pose_convention", f"T_object_gripper is the pose of the tool frame {gripper.tool_frame!r} in the "
                                      f"object frame, [x y z qx qy qz qw]; T_world_tool = T_world_object @ T_object_gripper")
        w.set_attr("approach_axis_tool", gripper.approach_axis.tolist())
        w.set_attr("contact_link_names", [s.link for s in gripper.shapes])
        w.set_attr("ranking", "robustness descending, then epsilon descending")
        w.set_attr("friction", float(obj.friction if config.friction is None else config.friction))
        w.set_attr("counts", {"rays_cast": rays.n_cast, "rays": len(rays), "tested": n_tested, "valid": n_valid,
                              "force_closure": n_fc})
        w.set_attr("build", {"seconds": round(seconds, 3), "tested_per_second": round(n_tested / seconds, 2) if seconds else None,
                             "executor": report.executor, "workers": report.workers})
        if n_fc == 0:
            w.set_attr("warning", f"no force-closure grasp of {obj.name!r} among {n_tested} tested")
        w.commit()
    return GraspBuildResult(path, obj.name, gripper.name, len(rays), rays.n_cast, n_tested, n_valid, n_fc,
                            time.perf_counter() - t0, report.workers, report.executor)


# ----------------------------------------------------------------------------------------
# reading a grasp store back
@dataclass
class GraspSet:
    """The grasps of a grasp store, best first (``G`` grasps, ``C`` contact slots, ``F`` fingers)."""

    path: Path
    object: dict                 #: the object's properties (name, friction, ...)
    gripper: dict                #: the gripper's summary
    T_object_gripper: np.ndarray  #: (G, 7) tool-frame poses in the object frame
    approach_direction: np.ndarray  #: (G, 3)
    approach_point: np.ndarray    #: (G, 3) m
    roll: np.ndarray              #: (G,) rad
    standoff: np.ndarray          #: (G,) m
    preshape: np.ndarray          #: (G,) rad
    finger_values: np.ndarray     #: (G, F) rad
    contacts: np.ndarray          #: (G, C, 3) m, NaN-padded
    contact_normals: np.ndarray   #: (G, C, 3) NaN-padded
    contact_links: np.ndarray     #: (G, C) index into attrs["contact_link_names"], -1 padded
    epsilon: np.ndarray           #: (G,)
    volume: np.ndarray            #: (G,)
    robustness: np.ndarray        #: (G,) fraction of perturbed re-simulations in force closure
    finger_touching: np.ndarray   #: (G, F) bool: the finger stopped on the object (not at its limit)
    n_contacts: np.ndarray        #: (G,) contacts stored per grasp
    ray_index: np.ndarray         #: (G,) the approach ray each grasp came from
    object_vertices: np.ndarray   #: (V, 3) m, the object's mesh
    object_faces: np.ndarray      #: (F, 3)
    attrs: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.epsilon)

    def gripper_model(self):
        """The :class:`~cocoa_db.gripper.Gripper` the grasps were computed for (from the store)."""
        from cocoa_db.gripper import Gripper

        return Gripper.from_summary(self.gripper)

    def mesh(self):
        """The object's mesh (trimesh) as stored."""
        import trimesh

        return trimesh.Trimesh(self.object_vertices, self.object_faces, process=False)

    @property
    def Ts_object_gripper(self) -> np.ndarray:
        """(G, 4, 4) tool-frame poses in the object frame."""
        from cocoa_db.spatial import rows_to_transforms

        return rows_to_transforms(self.T_object_gripper) if len(self) else np.zeros((0, 4, 4))


def load_grasps(path, *, robot_hash: str | None = None) -> GraspSet:
    """Read a grasp store (checked: format, version, checksums; and ``robot_hash`` if given)."""
    from cocoa_db import store

    with store.open_store(path, format=FORMAT, format_version=FORMAT_VERSION, robot_hash=robot_hash) as s:
        a = s.attrs
        return GraspSet(Path(path), a.get("object", {}), a.get("gripper", {}),
                        *(s[k] for k in ("T_object_gripper", "approach_direction", "approach_point", "roll", "standoff",
                                          "preshape", "finger_values", "contacts", "contact_normals", "contact_links",
                                          "epsilon", "volume", "robustness", "finger_touching", "n_contacts",
                                          "ray_index", "object_vertices", "object_faces")),
                        attrs=dict(a))


__all__ = ["GraspConfig", "ApproachRays", "approach_rays", "plan", "work", "build_grasp_database", "GraspBuildResult",
           "expected_robot_hash",
           "GraspSet", "load_grasps", "grasp_hash", "grasp_store_name", "FORMAT", "FORMAT_VERSION"]

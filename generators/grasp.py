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
- store them **best first** (robustness, then epsilon) in ``grasp.<gripper>.<object>.h5``
  (:mod:`cocoa_db.stores.grasp`, which also reads them back).

The work runs in parallel over approach rays with :mod:`cocoa_db.jobs` (chunks of
``rays_per_chunk`` rays, each ray with its own seed), so a build with 1 worker, N workers or a
Dask cluster writes the same datasets; ``resume=True`` continues a killed build.

The grasp pose stored is ``T_object_gripper``: the pose of the gripper's **tool frame** in the
object frame (:mod:`cocoa_db.stores.grasp` states the convention).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cocoa_db import stores
from cocoa_db.errors import InvalidInput
from cocoa_db.generators.report import BuildReport
from cocoa_db.validate import check_int

GENERATOR_VERSION = "3"   # 2: mesh finger shapes give contact patches, the fingers' contacts first;
                          # 3: the query table (grasp store format 2)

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
            check_int(name, getattr(self, name), low=low)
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


def path(db_dir, gripper: str, object_name: str) -> Path:
    """Where :func:`build` writes the grasps of ``object_name`` by ``gripper``
    (:func:`cocoa_db.stores.grasp.path`)."""
    return stores.grasp.path(db_dir, gripper, object_name)


# ----------------------------------------------------------------------------------------
# work (runs in the workers)
_WORKER_CACHE: dict = {}


def _simulator(payload: dict):
    """The worker's (gripper, simulator) for a payload, built once per process."""
    key = (repr(payload.get("robot_args")), payload["urdf"], payload["srdf"], payload["config"]["gripper"],
           payload["object"]["mesh_hash"],
           payload["config"]["tolerance"], payload["config"]["contact_margin"])
    if key not in _WORKER_CACHE:
        import trimesh

        from cocoa_db.gripper import Gripper, GraspSimulator
        from cocoa_db.robot import load_robot

        # the robot as the driver loaded it: its --package-dir, collision meshes and torso too
        robot = load_robot(**payload.get("robot_args", {"urdf": payload["urdf"], "srdf": payload["srdf"]}))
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
    from cocoa_db.jobs import report_progress

    for k_ray, (ray, point, direction) in enumerate(zip(p["ray_index"], p["points"], p["directions"])):
        report_progress(k_ray)              # rays done: the progress line moves within a chunk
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


def plan(obj, config: GraspConfig, robot, rays: ApproachRays | None = None) -> list:
    """The build's chunks: ``rays_per_chunk`` approach rays each, in ray order."""
    from cocoa_db.jobs import Chunk

    rays = rays if rays is not None else approach_rays(obj.mesh, config.grid_spacing, config.box_padding)
    base = {
        "urdf": str(robot.urdf_path), "srdf": str(robot.srdf_path), "config": asdict(config),
        "robot_args": getattr(robot, "load_args", {"urdf": str(robot.urdf_path), "srdf": str(robot.srdf_path)}),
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



def merge(w: stores.StoreWriter, chunk, arrays: dict, desc: dict) -> None:
    """Append one chunk's grasps to the ``raw/`` scratch datasets (in the driver); :func:`build`
    sorts them best first at the end."""
    for name, arr in arrays.items():
        units, cols = desc.get(name, ("1", None))
        w.append(f"raw/{name}", arr, units=units, columns=cols if name != "stats" else
                 ["chunk", "tested", "valid", "force_closure"])
    w.mark_done(chunk.id)


def _store_config(config: GraspConfig, obj, library) -> dict:
    """The store's config: the build's, the object's name and library, and for a mesh file
    (``build grasp --mesh``) the object's properties (:func:`cocoa_db.objects.object_from_config`)."""
    from cocoa_db.objects import MESH_SUFFIXES

    out = dict(asdict(config), object=obj.name, library=None if library is None else str(library))
    if library is not None and Path(library).suffix.lower() in MESH_SUFFIXES:
        out["object_properties"] = {"mass": obj.mass, "friction": obj.friction, "symmetry": obj.symmetry.to_dict()}
    return out


def _resolve_object(obj, library):
    from cocoa_db.objects import GraspObject, ObjectLibrary

    if isinstance(obj, str):
        obj = ObjectLibrary(library).load(obj)
    if not isinstance(obj, GraspObject):
        raise InvalidInput(f"obj must be a GraspObject or an object name, got {type(obj).__name__}")
    return obj


def _write_sorted(w: stores.StoreWriter, desc: dict, gripper, C: int) -> np.ndarray:
    """The raw grasps best first (robustness, then epsilon, then the sampling order) as the
    final datasets, the scratch left out; returns the per-chunk stats ``(chunks, 4)``."""
    names = w.names()
    raw = {k: w.read(f"raw/{k}") for k in list(desc) + ["stats"] if f"raw/{k}" in names}
    stats = raw.pop("stats", np.zeros((0, 4), dtype=np.int64))
    G = len(raw.get("epsilon", ()))
    order = np.lexsort((np.arange(G), -raw["epsilon"], -np.nan_to_num(raw["robustness"], nan=-1.0))) if G else np.arange(0)
    F = len(gripper.fingers)
    widths = {"T_object_gripper": (7,), "approach_direction": (3,), "approach_point": (3,), "finger_values": (F,),
              "finger_touching": (F,), "contacts": (C, 3), "contact_normals": (C, 3), "contact_links": (C,)}
    for name, (units, cols) in desc.items():
        # no grasp at all: empty datasets of the right width
        arr = raw[name][order] if name in raw else np.zeros((0,) + widths.get(name, ()))
        w.write(name, arr, units=units, columns=cols)
    for name in names:
        if name.startswith("raw/"):
            w.delete(name)
    return stats


def _write_query_table(w: stores.StoreWriter, F: int) -> None:
    """What a query's first call reads, in one read: the query table (the sorted grasps'
    transforms and scores, :func:`cocoa_db.stores.grasp.pack_query_table`), stored contiguous."""
    sg = stores.grasp
    table = sg.pack_query_table(w.read("T_object_gripper"), w.read("finger_values").reshape(-1, F),
                                **{k: w.read(k) for k in sg.QUERY_COLUMNS})
    names, units = sg.query_table_columns(F)
    w.write(sg.QUERY_TABLE, table, units=units, columns=names, compress=False)


def _set_grasp_attrs(w: stores.StoreWriter, obj, gripper, config: GraspConfig, rays: ApproachRays, counts: dict,
                     seconds: float, job) -> None:
    """The object, the gripper, the pose convention and what the build counted."""
    n_tested = counts["tested"]
    w.set_attr("object", obj.properties())
    w.set_attr("gripper", gripper.summary())
    w.set_attr("grasp_frame", gripper.tool_frame)
    w.set_attr("pose_convention", f"T_object_gripper is the pose of the tool frame {gripper.tool_frame!r} in the "
                                  f"object frame, [x y z qx qy qz qw]; T_world_tool = T_world_object @ T_object_gripper")
    w.set_attr("approach_axis_tool", gripper.approach_axis.tolist())
    w.set_attr("contact_link_names", [s.link for s in gripper.shapes])
    w.set_attr("ranking", "robustness descending, then epsilon descending")
    w.set_attr("friction", float(obj.friction if config.friction is None else config.friction))
    w.set_attr("counts", {"rays_cast": rays.n_cast, "rays": len(rays), "tested": n_tested, "valid": counts["valid"],
                          "force_closure": counts["force_closure"]})
    w.set_attr("build", {"seconds": round(seconds, 3), "tested_per_second": round(n_tested / seconds, 2) if seconds else None,
                         "executor": job.executor, "workers": job.workers})
    if counts["force_closure"] == 0:
        w.set_attr("warning", f"no force-closure grasp of {obj.name!r} among {n_tested} tested")


def build(config: GraspConfig, out, *, obj, robot=None, library: str | None = None, executor: str = "processes",
          workers: int | None = None, scheduler=None, resume: bool = False, progress: bool = True,
          rebuild_command: str | None = None) -> BuildReport:
    """Build ``grasp.<gripper>.<object>.h5`` in the existing directory ``out`` for ``obj``, a
    :class:`~cocoa_db.objects.GraspObject` (or the name of one in ``library``).

    ``library``: the object library file the object came from (None: the built-in one), recorded
    in the store's config with the object's name so that ``cocoa-db verify --robot`` can check it.
    The report's counts: ``rays`` (approach rays that hit), ``rays_cast``, ``tested`` (rays x
    preshapes x rolls x standoffs), ``valid`` (a valid closing), ``force_closure`` (stored);
    its details: ``{"object", "gripper"}`` names.
    """
    from cocoa_db import jobs
    from cocoa_db.gripper import Gripper
    from cocoa_db.robot import load_robot

    if not isinstance(config, GraspConfig):
        raise InvalidInput(f"config must be a GraspConfig, got {type(config).__name__}")
    obj = _resolve_object(obj, library)
    robot = robot or load_robot()
    gripper = Gripper.from_robot(robot, config.gripper)
    out = Path(out)
    if not out.is_dir():
        raise InvalidInput(f"out must be an existing directory, got {str(out)!r}")
    t0 = time.perf_counter()
    rays = approach_rays(obj.mesh, config.grid_spacing, config.box_padding)
    chunks = plan(obj, config, robot, rays)
    desc = _describe(gripper, config.max_contacts)
    w = stores.create(path(out, gripper.name, obj.name), format=stores.grasp.FORMAT,
                      format_version=stores.grasp.FORMAT_VERSION,
                      robot_hash=stores.grasp.gripper_object_hash(gripper, obj), manipulator=gripper.manipulator,
                      config=_store_config(config, obj, library),
                      generator_version=GENERATOR_VERSION,
                      rebuild_command=rebuild_command or stores.grasp.rebuild_command(obj.name, out), resume=resume)
    with w:
        job = jobs.run(chunks, work, lambda c, a: merge(w, c, a, desc), executor=executor, workers=workers,
                       scheduler=scheduler, skip=w.done_chunks(), label=f"grasp {obj.name}", unit="rays",
                       progress=progress, out=w.path.parent, preload=["cocoa_db.gripper", "cocoa_db.grasp_quality", "coal", "pinocchio",
                                                   "trimesh", "scipy.spatial"])
        stats = _write_sorted(w, desc, gripper, config.max_contacts)
        # the object itself, so that a store can be drawn or checked without the library
        w.write("object_vertices", np.asarray(obj.mesh.vertices, dtype=float), units="m", columns=["x", "y", "z"])
        w.write("object_faces", np.asarray(obj.mesh.faces, dtype=np.int64), units="1")
        _write_query_table(w, len(gripper.fingers))
        n_tested, n_valid, n_fc = (int(x) for x in stats[:, 1:].sum(axis=0)) if len(stats) else (0, 0, 0)
        counts = {"rays": len(rays), "rays_cast": rays.n_cast, "tested": n_tested, "valid": n_valid,
                  "force_closure": n_fc}
        _set_grasp_attrs(w, obj, gripper, config, rays, counts, time.perf_counter() - t0, job)
        final = w.commit()
    return BuildReport(final, time.perf_counter() - t0, counts, job, {"object": obj.name, "gripper": gripper.name})


__all__ = ["GENERATOR_VERSION", "GraspConfig", "ApproachRays", "approach_rays", "path", "plan", "work", "merge",
           "build"]

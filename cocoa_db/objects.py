"""The object library: meshes with their physical properties, for grasping.

An object is a watertight mesh (in its object frame: z up, origin on the face it rests on)
with a mass, a Coulomb friction coefficient and a symmetry, read from a YAML library file
(``data/objects/objects.yaml`` by default; see the comments there for the fields). Adding an
object is dropping a mesh in the library's folder and adding one YAML entry.

>>> from cocoa_db.objects import load_object, object_names
>>> mug = load_object("mug")
>>> mug.mesh.is_watertight, mug.friction, mug.characteristic_length   # (True, 0.4, ~0.06 m)
>>> [load_object(n) for n in object_names()]                          # the whole library

A user's mesh is an object too: :func:`mesh_object` (``cocoa-db build grasp --mesh FILE``; a
mesh file is also a library of one object, named after its stem). Scenes and queries find
objects by kind with :func:`find_object`: the user objects registered in this process
(:func:`register_object`, :func:`use_library`: a scene's mesh entries and libraries,
``--library``), then the built-in library; one kind names one mesh.

Bad input gets a typed error: :class:`UnknownObject` for a name not in the library,
:class:`InvalidMesh` for a missing, unreadable, empty, non-finite, too large or non-watertight
mesh (naming the file), and
:class:`~cocoa_db.errors.InvalidInput` for a bad property. Both subclass ``InvalidInput``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_int

DEFAULT_LIBRARY = Path(__file__).resolve().parent.parent / "data" / "objects" / "objects.yaml"


def _default_library() -> Path:
    """The installed library (``cocoa_db.data``'s ``objects/objects.yaml``)."""
    try:
        import cocoa_db.data as data_pkg

        path = Path(data_pkg.__file__).resolve().parent / "objects" / "objects.yaml"
        if path.exists():
            return path
    except ImportError:  # pragma: no cover - the data package is part of the install
        pass
    return DEFAULT_LIBRARY


class UnknownObject(InvalidInput):
    """An object name that is not in the library."""


class InvalidMesh(InvalidInput):
    """An object mesh that is missing, unreadable, empty or not watertight."""


@dataclass(frozen=True)
class Symmetry:
    """The object's rotational symmetry: it looks the same after turning by ``2 pi / order``
    about ``axis`` through the object frame's origin (``order`` 0: any angle; 1: none)."""

    axis: tuple = (0.0, 0.0, 1.0)  #: unit axis in the object frame
    order: int = 1                 #: 1 = no symmetry, 0 = continuous (body of revolution), N = N-fold

    def __post_init__(self):
        axis = np.asarray(self.axis, dtype=float)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise InvalidInput(f"symmetry.axis must be a non-zero 3-vector, got {self.axis!r}")
        order = check_int("symmetry.order (0 = continuous)", self.order, low=0)
        object.__setattr__(self, "axis", tuple(float(a) for a in axis / np.linalg.norm(axis)))
        object.__setattr__(self, "order", order)

    @property
    def kind(self) -> str:
        return "none" if self.order == 1 else ("continuous" if self.order == 0 else f"{self.order}-fold")

    def to_dict(self) -> dict:
        return {"axis": list(self.axis), "order": self.order}

    @classmethod
    def parse(cls, value, *, name: str = "symmetry") -> "Symmetry":
        """From YAML: ``none`` / ``null`` or ``{axis: [x, y, z], order: N}``."""
        if value is None or value == "none":
            return cls()
        if isinstance(value, Symmetry):
            return value
        if not isinstance(value, dict) or set(value) - {"axis", "order"} or "order" not in value:
            raise InvalidInput(f"{name} must be 'none' or {{axis: [x, y, z], order: N}}, got {value!r}")
        return cls(tuple(value.get("axis", (0.0, 0.0, 1.0))), value["order"])


@dataclass(frozen=True, eq=False)
class GraspObject:
    """An object to grasp: a watertight mesh in its object frame with physical properties."""

    name: str                          #: library name
    mesh: object                       #: trimesh.Trimesh, in metres, object frame
    mass: float                        #: kg
    friction: float                    #: Coulomb coefficient between fingers and object
    symmetry: Symmetry = field(default_factory=Symmetry)  #: rotational symmetry
    description: str = ""              #: free text
    source: str = ""                   #: mesh file it was read from ("" if built in memory)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\ ."):
            raise InvalidInput(f"object name must be a non-empty string without '/', '\\', '.' or spaces, got {self.name!r}")
        check_mesh(self.name, self.mesh)
        for key, low in (("mass", 0.0), ("friction", None)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise InvalidInput(f"object {self.name!r}: {key} must be a finite number, got {v!r}")
            object.__setattr__(self, key, float(v))
        if self.mass <= 0:
            raise InvalidInput(f"object {self.name!r}: mass must be > 0 kg, got {self.mass:g}")
        if self.friction < 0:
            raise InvalidInput(f"object {self.name!r}: friction must be >= 0, got {self.friction:g}")
        if not isinstance(self.symmetry, Symmetry):
            object.__setattr__(self, "symmetry", Symmetry.parse(self.symmetry, name=f"object {self.name!r}: symmetry"))

    def __repr__(self) -> str:
        return (f"GraspObject({self.name!r}, {len(self.mesh.faces)} faces, mass {self.mass:g} kg, "
                f"friction {self.friction:g}, symmetry {self.symmetry.kind})")

    @cached_property
    def center_of_mass(self) -> np.ndarray:
        """``(3,)`` m in the object frame, for a uniform density (the torque reference point)."""
        return np.asarray(self.mesh.center_mass, dtype=float)

    @cached_property
    def characteristic_length(self) -> float:
        """m: the largest distance from the centre of mass to the mesh (Dex-Net's torque
        scaling): torques divided by it are forces, so grasp quality does not depend on units."""
        return float(np.max(np.linalg.norm(self.mesh.vertices - self.center_of_mass, axis=1)))

    @cached_property
    def extents(self) -> np.ndarray:
        """``(3,)`` m: the size of the axis-aligned bounding box in the object frame."""
        lo, hi = self.mesh.bounds
        return hi - lo

    @cached_property
    def mesh_hash(self) -> str:
        """Hash of the geometry and properties a grasp database depends on."""
        h = hashlib.sha256()
        h.update(np.round(np.asarray(self.mesh.vertices, dtype=float), 9).tobytes())
        h.update(np.asarray(self.mesh.faces, dtype=np.int64).tobytes())
        h.update(repr((self.mass, self.friction, self.symmetry.to_dict())).encode())
        return h.hexdigest()[:16]

    def properties(self) -> dict:
        """JSON-able summary (for store attributes)."""
        return {
            "name": self.name,
            "mass_kg": self.mass,
            "friction": self.friction,
            "symmetry": self.symmetry.to_dict(),
            "faces": int(len(self.mesh.faces)),
            "extents_m": [float(x) for x in self.extents],
            "center_of_mass_m": [float(x) for x in self.center_of_mass],
            "characteristic_length_m": self.characteristic_length,
            "mesh_hash": self.mesh_hash,
            "source": self.source,
            "description": self.description,
        }

    def scaled(self, factor: float, name: str | None = None) -> "GraspObject":
        """The same object with its mesh scaled by ``factor`` (e.g. 1000 for millimetres)."""
        factor = float(factor)
        if not np.isfinite(factor) or factor <= 0:
            raise InvalidInput(f"factor must be a finite number > 0, got {factor!r}")
        mesh = self.mesh.copy()
        mesh.apply_scale(factor)
        return GraspObject(name or self.name, mesh, self.mass, self.friction, self.symmetry, self.description, self.source)


@dataclass
class RayHits:
    """First intersections of rays with a mesh."""

    hit: np.ndarray        #: (R,) bool
    distance: np.ndarray   #: (R,) along each ray, in units of its direction's length (inf if no hit)
    points: np.ndarray     #: (R, 3) hit points (NaN if no hit)
    normals: np.ndarray    #: (R, 3) unit outward face normals at the hits (NaN if no hit)
    faces: np.ndarray      #: (R,) hit face index (-1 if no hit)


def ray_hits(mesh, origins, directions, *, block: int = 64) -> RayHits:
    """First hits of rays ``origins + s * directions`` (``(R, 3)`` each, ``s >= 0``) with a
    mesh's triangles (Moller-Trumbore in numpy, ``block`` rays at a time; no rtree/embree needed)."""
    O = np.asarray(origins, dtype=float).reshape(-1, 3)
    D = np.asarray(directions, dtype=float).reshape(-1, 3)
    if O.shape != D.shape:
        raise InvalidInput(f"origins and directions must have the same shape (R, 3), got {O.shape} and {D.shape}")
    tris = np.asarray(mesh.vertices, dtype=float)[np.asarray(mesh.faces)]
    fn = np.asarray(mesh.face_normals, dtype=float)
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    R = len(O)
    dist = np.full(R, np.inf)
    face = np.full(R, -1, dtype=np.int64)
    for s in range(0, R, block):
        o, d = O[s:s + block, None, :], D[s:s + block, None, :]
        pvec = np.cross(d, e2[None])
        det = np.sum(e1[None] * pvec, axis=-1)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - v0[None]
        u = np.sum(tvec * pvec, axis=-1) * inv
        qvec = np.cross(tvec, e1[None])
        v = np.sum(d * qvec, axis=-1) * inv
        t = np.sum(e2[None] * qvec, axis=-1) * inv
        good = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0)
        t = np.where(good, t, np.inf)
        k = np.argmin(t, axis=1)
        tk = t[np.arange(len(k)), k]
        dist[s:s + block] = tk
        face[s:s + block] = np.where(np.isfinite(tk), k, -1)
    hit = np.isfinite(dist)
    pts = np.full((R, 3), np.nan)
    nrm = np.full((R, 3), np.nan)
    pts[hit] = O[hit] + dist[hit, None] * D[hit]
    nrm[hit] = fn[face[hit]]
    return RayHits(hit, dist, pts, nrm, face)


def check_mesh(name: str, mesh) -> None:
    """Raise :class:`InvalidMesh` unless ``mesh`` is a non-empty, watertight, consistently
    wound trimesh with a positive volume."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise InvalidMesh(f"object {name!r}: mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise InvalidMesh(f"object {name!r}: mesh is empty (0 faces); an object needs a closed surface")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InvalidMesh(f"object {name!r}: mesh has non-finite vertices")
    if not mesh.is_watertight:
        edges = mesh.edges_sorted
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int(np.sum(counts != 2))
        raise InvalidMesh(
            f"object {name!r}: mesh is not watertight ({open_edges} edges not shared by exactly two faces); "
            f"grasping needs a closed surface (repair it, e.g. trimesh.repair.fill_holes)"
        )
    if not mesh.is_winding_consistent or not mesh.volume > 0:
        raise InvalidMesh(f"object {name!r}: mesh faces are not consistently wound outward (volume {mesh.volume:g})")


#: the mesh files an object may come from (what trimesh reads)
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".dae")
#: a user mesh's properties when none are given (``build grasp --mesh``, a scene's mesh entry)
MESH_DEFAULTS = {"mass": 0.1, "friction": 0.5}
#: larger meshes are refused: a graspable object needs no more, and the ray casts scale with it
MAX_MESH_FACES = 200_000
#: m: larger objects are refused (a mesh in millimetres is 1000x too big: give its scale)
MAX_OBJECT_EXTENT = 2.0
#: bytes: larger mesh files are refused before trimesh reads them
MAX_MESH_FILE_BYTES = 64 * 2 ** 20


def _stem_name(path: Path) -> str:
    """The object name a mesh file gives (its stem), or an error saying to name it."""
    name = path.stem
    if not name or any(c in name for c in "/\\ ."):
        raise InvalidInput(f"mesh file {str(path)!r}: its stem {name!r} is not a valid object name (no '.', '/', "
                           f"'\\' or spaces); give the object a name (--name NAME, or 'object: NAME' in a scene)")
    return name


def read_mesh(path, *, name: str, scale=1.0, where: str | None = None):
    """The triangle mesh in file ``path`` (scaled by ``scale``, metres per mesh unit), checked:
    :class:`InvalidMesh` naming the file when it is missing, unreadable, too large, empty, has
    non-finite vertices or, for grasping, is not watertight (:func:`check_mesh`)."""
    import trimesh

    where = where or f"object {name!r}"
    path = Path(path)
    if not path.is_file():
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} not found")
    if path.stat().st_size > MAX_MESH_FILE_BYTES:
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} is {path.stat().st_size / 2 ** 20:.0f} MiB, more than the "
                          f"{MAX_MESH_FILE_BYTES // 2 ** 20} MiB allowed (simplify it)")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or not scale > 0:
        raise InvalidInput(f"{where}: scale must be a number > 0 (finite, metres per mesh unit), got {scale!r}")
    try:
        # process=False: trimesh's processing drops NaN vertices silently; they are refused below
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} could not be read: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh):  # an empty scene comes back as a Scene or list
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} holds no triangles (empty)")
    if len(mesh.faces) == 0:
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} is empty (0 faces); an object needs a closed surface")
    if len(mesh.faces) > MAX_MESH_FACES:
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} has {len(mesh.faces)} faces, more than the "
                          f"{MAX_MESH_FACES} allowed (simplify it, e.g. trimesh's simplify_quadric_decimation)")
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int(np.sum(~np.all(np.isfinite(mesh.vertices), axis=1)))
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} has {bad} vertices with NaN or infinite coordinates")
    mesh.process()   # as trimesh.load(process=True) does: the built-in objects keep their mesh hashes
    if scale != 1.0:
        mesh.apply_scale(float(scale))
    extent = float(np.max(mesh.extents))
    if extent > MAX_OBJECT_EXTENT:
        raise InvalidMesh(f"{where}: mesh file {str(path)!r} is {extent:g} m across (scale {scale:g}), more than "
                          f"the {MAX_OBJECT_EXTENT:g} m a graspable object may be; if it is in millimetres, "
                          f"give scale: 0.001")
    try:
        check_mesh(name, mesh)
    except InvalidMesh as exc:
        raise InvalidMesh(f"{where}: mesh file {str(path)!r}: {exc}") from None
    return mesh


def mesh_object(path, *, name: str | None = None, mass=None, friction=None, symmetry=None, scale=1.0,
                description: str = "", where: str | None = None) -> GraspObject:
    """A :class:`GraspObject` from a mesh file (its name: ``name`` or the file's stem; mass kg
    and friction default to :data:`MESH_DEFAULTS`; ``symmetry`` as in :meth:`Symmetry.parse`)."""
    path = Path(path)
    name = _stem_name(path) if name is None else name
    where = where or f"object {name!r}"
    mesh = read_mesh(path, name=name, scale=scale, where=where)
    return GraspObject(name=name, mesh=mesh, mass=MESH_DEFAULTS["mass"] if mass is None else mass,
                       friction=MESH_DEFAULTS["friction"] if friction is None else friction,
                       symmetry=Symmetry.parse(symmetry, name=f"{where}: symmetry"), description=description,
                       source=str(path))


class ObjectLibrary:
    """A YAML object library and the meshes beside it.

    >>> lib = ObjectLibrary()              # the built-in one
    >>> lib.names                          # ('mug', 'knife', 'can', 'box', 'bowl')
    >>> lib.load("mug")
    """

    def __init__(self, path: str | Path | None = None):
        import yaml

        self.path = Path(path) if path is not None else _default_library()
        if self.path.is_dir():
            self.path = self.path / "objects.yaml"
        if self.path.suffix.lower() in MESH_SUFFIXES:
            # a mesh file is a library of one object: its stem, with the default properties
            self._entries = {_stem_name(self.path): dict(MESH_DEFAULTS, mesh=self.path.name)}
            self._cache: dict[str, GraspObject] = {}
            return
        if not self.path.is_file():
            raise InvalidInput(f"library must be an object library YAML file or a mesh file "
                               f"({', '.join(MESH_SUFFIXES)}), got {str(self.path)!r} (not found)")
        try:
            doc = yaml.safe_load(self.path.read_text())
        except yaml.YAMLError as exc:
            raise InvalidInput(f"library {str(self.path)!r} is not valid YAML: {exc}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("objects"), dict) or not doc["objects"]:
            raise InvalidInput(f"library {str(self.path)!r} must have a non-empty mapping 'objects: {{name: {{...}}}}'")
        self._entries = doc["objects"]
        self._cache: dict[str, GraspObject] = {}

    def __repr__(self) -> str:
        return f"ObjectLibrary({str(self.path)!r}, {list(self.names)})"

    @property
    def names(self) -> tuple:
        return tuple(self._entries)

    def resolve(self, spec: str) -> tuple:
        """Names for a CLI argument: ``"all"``, one name, or names separated by commas."""
        if spec == "all":
            return self.names
        names = tuple(s.strip() for s in str(spec).split(",") if s.strip())
        if not names:
            raise UnknownObject(f"object must be 'all' or names from {list(self.names)}, got {spec!r}")
        for n in names:
            self._entry(n)
        return names

    def _entry(self, name: str) -> dict:
        if name not in self._entries:
            raise UnknownObject(f"object must be one of {list(self.names)} (library {str(self.path)!r}), got {name!r}")
        entry = self._entries[name]
        if not isinstance(entry, dict):
            raise InvalidInput(f"library {str(self.path)!r}: entry {name!r} must be a mapping, got {entry!r}")
        allowed = {"mesh", "mass", "friction", "symmetry", "scale", "description"}
        extra = set(entry) - allowed
        if extra:
            raise InvalidInput(f"library entry {name!r}: unknown fields {sorted(extra)}; allowed {sorted(allowed)}")
        for key in ("mesh", "mass", "friction"):
            if key not in entry:
                raise InvalidInput(f"library entry {name!r} needs a {key!r} field")
        return entry

    def load(self, name: str) -> GraspObject:
        """The object ``name`` (cached)."""
        if name in self._cache:
            return self._cache[name]
        entry = self._entry(name)
        obj = mesh_object(self.path.parent / str(entry["mesh"]), name=name, mass=entry["mass"],
                          friction=entry["friction"], symmetry=entry.get("symmetry"), scale=entry.get("scale", 1.0),
                          description=str(entry.get("description", "")), where=f"library entry {name!r}")
        self._cache[name] = obj
        return obj

    def load_all(self) -> list:
        return [self.load(n) for n in self.names]


def load_object(name: str, library: str | Path | None = None) -> GraspObject:
    """One object of a library (default: the built-in one)."""
    return ObjectLibrary(library).load(name)


def object_names(library: str | Path | None = None) -> tuple:
    """The names in a library (default: the built-in one)."""
    return ObjectLibrary(library).names


# ----- user objects: known by kind to every module (scenes, queries, grasp-store checks) -----
_USER_OBJECTS: dict = {}


@lru_cache(maxsize=1)
def _builtin_library() -> ObjectLibrary:
    return ObjectLibrary()


def register_object(obj: GraspObject) -> GraspObject:
    """Make the user object ``obj`` known by its name (its kind in scenes) to :func:`find_object`,
    for this process. A kind names one mesh: another object of that name (a built-in one or one
    registered before) with a different mesh or properties is :class:`~cocoa_db.errors.InvalidInput`
    naming both files. Returns the object registered."""
    if not isinstance(obj, GraspObject):
        raise InvalidInput(f"obj must be a GraspObject, got {type(obj).__name__}")
    known = _USER_OBJECTS.get(obj.name)
    if known is None and obj.name in _builtin_library().names:
        known = _builtin_library().load(obj.name)
    if known is not None:
        if known.mesh_hash != obj.mesh_hash:
            raise InvalidInput(f"object kind {obj.name!r} from {obj.source or 'memory'!r} is not the {obj.name!r} already "
                               f"known (from {known.source or 'memory'!r}: another mesh or other properties); "
                               f"give the new object another name")
        return known
    _USER_OBJECTS[obj.name] = obj
    return obj


def use_library(library) -> ObjectLibrary:
    """Register every object of a user library (a YAML library or a mesh file; :func:`register_object`)."""
    lib = library if isinstance(library, ObjectLibrary) else ObjectLibrary(library)
    for n in lib.names:
        register_object(lib.load(n))
    return lib


def find_object(kind: str) -> GraspObject:
    """The object of kind ``kind``: a registered user object, else the built-in library's
    (:class:`UnknownObject` naming both when neither has it)."""
    if kind in _USER_OBJECTS:
        return _USER_OBJECTS[kind]
    lib = _builtin_library()
    if kind not in lib.names:
        raise UnknownObject(f"object kind must be one of the built-in objects {list(lib.names)} or a user object "
                            f"(a scene's mesh entry, or --library FILE) {sorted(_USER_OBJECTS)}, got {kind!r}")
    return lib.load(kind)


def object_from_config(config: dict) -> GraspObject:
    """The object a grasp store was built for, from its config (``object``, ``library`` and, for
    ``build grasp --mesh``, ``object_properties``): what ``verify --robot`` checks against."""
    props = config.get("object_properties")
    if props:
        return mesh_object(config["library"], name=config["object"], mass=props["mass"], friction=props["friction"],
                           symmetry=props.get("symmetry"), scale=props.get("scale", 1.0))
    return ObjectLibrary(config.get("library")).load(config["object"])


__all__ = ["GraspObject", "ObjectLibrary", "Symmetry", "UnknownObject", "InvalidMesh", "check_mesh", "RayHits", "ray_hits",
           "load_object", "object_names", "DEFAULT_LIBRARY", "MESH_SUFFIXES", "MESH_DEFAULTS", "read_mesh", "mesh_object",
           "register_object", "use_library", "find_object", "object_from_config"]

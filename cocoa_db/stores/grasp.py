"""The grasp database ``grasp.<gripper>.<object>.h5`` (thesis Section 4.3): force-closure grasps
of one object by one gripper, best first.

Written by :mod:`cocoa_db.generators.grasp`; read here, by :func:`open` (the one reader: the
grasp query, the plots and the scenarios all use it). Hash: the gripper's geometry and finger
kinematics with the object's mesh (:func:`gripper_object_hash`).

Frames: the stored pose column ``T_object_gripper`` (G, 7) ``[x y z qx qy qz qw]`` is the pose of
the gripper's **tool frame** (``left_tool`` for CoCoA) in the object frame; in memory the same
name holds the rows and ``Ts_object_gripper`` (G, 4, 4) the transforms, so that
``T_world_tool = T_world_object @ Ts_object_gripper[i]`` is the tool pose to give to IK. A single
grasp elsewhere (:class:`cocoa_db.query.grasps.Grasp`, the gripper simulation) calls the same
transform ``T_object_tool``.

Format 2 adds :data:`QUERY_TABLE`, what a query reads of every grasp in one contiguous dataset
(the lazy table a Planner opens reads it instead of 8 datasets); format 1 stores are still read.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cocoa_db.errors import DatabaseError, InvalidInput, StaleDatabase
from cocoa_db.stores.hdf5 import open_store

FORMAT = "cocoa-db/grasp"
#: 2: adds ``query_table`` (what a query's first call reads, in one read); version 1 stores are
#: still read (dataset by dataset)
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)

#: the per-grasp datasets, in the order of :class:`GraspTable`'s fields
GRASP_DATASETS = ("T_object_gripper", "approach_direction", "approach_point", "roll", "standoff", "preshape",
                  "finger_values", "contacts", "contact_normals", "contact_links", "epsilon", "volume", "robustness",
                  "finger_touching", "n_contacts", "ray_index")

#: format 2: the per-grasp values a query reads, packed ``(G, 21 + F)`` float64 and stored
#: contiguous (one read, no inflating): each grasp's ``Ts_object_gripper`` (16, row-major, as
#: :func:`~cocoa_db.spatial.rows_to_transforms` makes them of ``T_object_gripper``), then these
#: columns, then ``finger_values`` (F)
QUERY_TABLE = "query_table"
QUERY_COLUMNS = ("preshape", "epsilon", "robustness", "volume", "standoff")


def pack_query_table(T_object_gripper, finger_values, **columns) -> np.ndarray:
    """``(G, 21 + F)`` the :data:`QUERY_TABLE` of the rows ``T_object_gripper (G, 7)``, the
    ``finger_values (G, F)`` and the :data:`QUERY_COLUMNS` ``(G,)`` each (keywords)."""
    from cocoa_db.spatial import rows_to_transforms

    rows = np.asarray(T_object_gripper, dtype=float).reshape(-1, 7)
    G = len(rows)
    Ts = rows_to_transforms(rows) if G else np.zeros((0, 4, 4))
    missing = set(QUERY_COLUMNS) - set(columns)
    if missing:
        raise InvalidInput(f"pack_query_table needs the columns {list(QUERY_COLUMNS)}, missing {sorted(missing)}")
    cols = [np.asarray(columns[k], dtype=float).reshape(G, 1) for k in QUERY_COLUMNS]
    fingers = np.asarray(finger_values, dtype=float)
    return np.hstack([Ts.reshape(G, 16)] + cols + [fingers.reshape(G, fingers.shape[-1] if fingers.ndim == 2 else -1)])


def query_table_columns(F: int) -> tuple:
    """``(names, units)`` of the :data:`QUERY_TABLE` columns for ``F`` fingers."""
    names = [f"T_{i}{j}" for i in range(4) for j in range(4)] + list(QUERY_COLUMNS) + [f"finger_{k}" for k in range(F)]
    units = ["m" if j == 3 and i < 3 else "1" for i in range(4) for j in range(4)] + ["rad", "1", "1", "1", "m"] + ["rad"] * F
    return names, units


def _unpack_query_table(table: np.ndarray) -> dict:
    """The :class:`GraspTable` fields held in a :data:`QUERY_TABLE` (contiguous copies)."""
    G = len(table)
    out = {"Ts_object_gripper": np.ascontiguousarray(table[:, :16]).reshape(G, 4, 4),
           "finger_values": np.ascontiguousarray(table[:, 16 + len(QUERY_COLUMNS):])}
    for k, name in enumerate(QUERY_COLUMNS):
        out[name] = np.ascontiguousarray(table[:, 16 + k])
    return out


def path(db_dir, gripper: str, object_name: str) -> Path:
    """``DB_DIR/grasp.<gripper>.<object>.h5``."""
    return Path(db_dir) / f"grasp.{gripper}.{object_name}.h5"


def find(db_dir, gripper: str, object_name: str, other_grippers=()) -> Path:
    """The grasp store of ``object_name`` for ``gripper``, else for one of ``other_grippers``
    (identical grippers share grasps: the poses are of the tool frame). Raises
    :class:`~cocoa_db.errors.DatabaseError` naming the build command when there is none."""
    for g in (gripper, *other_grippers):
        p = path(db_dir, g, object_name)
        if p.is_file():
            return p
    raise DatabaseError(f"no grasp database for object {object_name!r} and gripper {gripper!r} in {str(db_dir)!r} "
                        f"(expected {path(db_dir, gripper, object_name).name}); build it with "
                        f"`{rebuild_command(object_name, db_dir)}`")


def gripper_object_hash(gripper, obj) -> str:
    """The hash a grasp store is checked against: the gripper's geometry and kinematics
    (:meth:`~cocoa_db.gripper.Gripper.geometry_hash`) and the object's mesh."""
    return hashlib.sha256(f"{gripper.geometry_hash()}:{obj.mesh_hash}".encode()).hexdigest()[:16]


def expected_hash(robot, manipulator: str, config: dict) -> str:
    """The hash a grasp store should have for this robot and the library's current object
    (``cocoa-db verify --robot``); ``config`` is the store's config (it names the object)."""
    from cocoa_db.gripper import Gripper
    from cocoa_db.objects import object_from_config

    if "object" not in config:
        raise InvalidInput("config must name the store's 'object' (a grasp store's config does)")
    obj = object_from_config(config)     # a library object, or a `build grasp --mesh` file with its properties
    return gripper_object_hash(Gripper.from_robot(robot, config.get("gripper")), obj)


def rebuild_command(object_name: str, db_dir="DIR", *, gripper: str | None = None, robot=None) -> str:
    """The command that builds the store, shell-quoted; with ``gripper`` its ``--gripper`` and
    with ``robot`` the options naming the robot (none for the built-in CoCoA)."""
    import shlex

    cmd = f"cocoa-db build grasp --object {shlex.quote(str(object_name))} --out {shlex.quote(str(db_dir))}"
    if gripper is not None:
        cmd += f" --gripper {shlex.quote(gripper)}"
    extra = robot.cli_args() if robot is not None else ""
    return f"{cmd} {extra}" if extra else cmd


@dataclass
class GraspTable:
    """The grasps of a grasp store, best first (``G`` grasps, ``C`` contact slots, ``F`` fingers)."""

    path: Path
    object: dict                  #: the object's properties (name, friction, mesh_hash, ...)
    gripper: dict                 #: the gripper's summary
    T_object_gripper: np.ndarray  #: (G, 7) tool-frame poses in the object frame, as stored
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
    Ts_object_gripper: np.ndarray = field(init=False, repr=False)  #: (G, 4, 4) the rows as transforms

    def __post_init__(self):
        from cocoa_db.spatial import rows_to_transforms

        rows = np.asarray(self.T_object_gripper, dtype=float)
        self.Ts_object_gripper = rows_to_transforms(rows) if len(rows) else np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.epsilon)

    @property
    def object_name(self) -> str:
        """The object the grasps are of."""
        return str(self.object.get("name", self.path.stem.split(".")[-1]))

    @property
    def mesh_hash(self) -> str:
        """The mesh hash of the object the grasps were computed for ("" if not recorded)."""
        return str(self.object.get("mesh_hash", ""))

    @property
    def approach_axis_tool(self) -> np.ndarray:
        """``(3,)`` the tool-frame axis the gripper approaches along."""
        return np.asarray(self.attrs.get("approach_axis_tool", [1.0, 0.0, 0.0]), dtype=float)

    def check_object(self, obj) -> None:
        """Raise :class:`~cocoa_db.errors.StaleDatabase` when the library object ``obj``
        (a :class:`~cocoa_db.objects.GraspObject`) is not the one these grasps were computed for."""
        now = getattr(obj, "mesh_hash", "")
        name = getattr(obj, "name", self.object_name)
        if (self.mesh_hash and now and self.mesh_hash != now) or name != self.object_name:
            raise StaleDatabase(f"{self.path} holds grasps of {self.object_name!r} computed for another mesh than the "
                                f"object library's {name!r} (mesh hash {self.mesh_hash}, the library's is {now}); "
                                f"rebuild it with `{self._rebuild_hint(name)}`")

    def check_gripper(self, gripper, robot=None, geometry_hash: str | None = None) -> None:
        """Raise :class:`~cocoa_db.errors.StaleDatabase` when ``gripper`` (a
        :class:`~cocoa_db.gripper.Gripper`) is not the one these grasps were computed for: the
        geometry hash decides, not the name (CoCoA's and a user SRDF's ``left_gripper`` differ).
        ``robot`` puts its options into the rebuild command; ``geometry_hash``: the gripper's
        :meth:`~cocoa_db.gripper.Gripper.geometry_hash` when the caller keeps it (None: computed)."""
        stored = str(self.gripper.get("geometry_hash", ""))
        now = gripper.geometry_hash() if geometry_hash is None else str(geometry_hash)
        if stored != now:
            cmd = self._rebuild_hint(self.object_name, gripper=gripper.name, robot=robot)
            raise StaleDatabase(f"{self.path} holds grasps computed for another gripper than {gripper.name!r} "
                                f"(geometry hash {stored or 'not recorded'}, this gripper's is {now}); "
                                f"rebuild it with `{cmd}`")

    def _rebuild_hint(self, name: str, *, gripper: str | None = None, robot=None) -> str:
        """The command that rebuilds this store: a `build grasp --mesh` store's own recorded one
        (``--object NAME`` would not find a user mesh), else :func:`rebuild_command`."""
        config = self.attrs.get("config") or {}
        if isinstance(config, dict) and config.get("object_properties") and self.attrs.get("rebuild_command"):
            return str(self.attrs["rebuild_command"])
        return rebuild_command(name, self.path.parent, gripper=gripper, robot=robot)

    def gripper_model(self):
        """The :class:`~cocoa_db.gripper.Gripper` the grasps were computed for (from the store)."""
        from cocoa_db.gripper import Gripper

        return Gripper.from_summary(self.gripper)

    def mesh(self):
        """The object's mesh (trimesh) as stored."""
        import trimesh

        return trimesh.Trimesh(self.object_vertices, self.object_faces, process=False)


class _LazyGraspTable(GraspTable):
    """A :class:`GraspTable` over a store kept open: each dataset is read (and checked against its
    checksum) the first time it is used, so a query reads only what it needs (the poses, the
    preshapes, the scores; not the contacts or the mesh)."""

    _DATASETS = GRASP_DATASETS + ("object_vertices", "object_faces")
    _PACKED = ("Ts_object_gripper", "finger_values") + QUERY_COLUMNS   # in the query table (format 2)

    def __init__(self, store, path: Path, object: dict, gripper: dict, attrs: dict):   # noqa: A002 - the field's name
        self._store = store
        self.path, self.object, self.gripper, self.attrs = path, object, gripper, attrs
        self._packed = QUERY_TABLE in store

    def __getattr__(self, name):
        # only called for attributes not set yet: the datasets, then the transforms made from them
        if name in _LazyGraspTable._PACKED and self.__dict__.get("_packed"):
            for k, v in _unpack_query_table(self._store[QUERY_TABLE]).items():   # one read for all of them
                self.__dict__.setdefault(k, v)
            return self.__dict__[name]
        if name in _LazyGraspTable._DATASETS:
            value = self._store[name]
        elif name == "Ts_object_gripper":
            from cocoa_db.spatial import rows_to_transforms

            rows = np.asarray(self.T_object_gripper, dtype=float)
            value = rows_to_transforms(rows) if len(rows) else np.zeros((0, 4, 4))
        else:
            raise AttributeError(name)
        setattr(self, name, value)
        return value

    def __repr__(self) -> str:
        return f"GraspTable({str(self.path)!r}, lazy)"


def open(path, *, expected_hash: str | None = None, verify: bool = True, lazy: bool = False) -> GraspTable:
    """Read a grasp store (checked: format, version, checksums; and the store's hash against
    ``expected_hash``, e.g. :func:`gripper_object_hash`, if given). ``lazy=True``: keep the file
    open and read each dataset on first use, checked against its checksum then (for queries:
    the first one reads a few of the 18 datasets)."""
    if lazy:
        s = _open_readable(path, expected_hash, verify=False)
        a = s.attrs
        return _LazyGraspTable(s, Path(path), a.get("object", {}) or {}, a.get("gripper", {}) or {}, dict(a))
    with _open_readable(path, expected_hash, verify=verify) as s:
        a = s.attrs
        return GraspTable(Path(path), a.get("object", {}) or {}, a.get("gripper", {}) or {},
                          *(s[k] for k in GRASP_DATASETS + ("object_vertices", "object_faces")), attrs=dict(a))


def _open_readable(path, expected_hash, *, verify: bool):
    """The store opened and checked (:func:`~cocoa_db.stores.hdf5.open_store`), of a format
    version this module reads (:data:`READ_VERSIONS`): another one is
    :class:`~cocoa_db.errors.StaleDatabase` naming the store's rebuild command."""
    s = open_store(path, format=FORMAT, robot_hash=expected_hash, verify=verify)
    version = s.attrs.get("format_version")
    if version not in READ_VERSIONS:
        s.close()
        cmd = s.attrs.get("rebuild_command") or rebuild_command(Path(path).stem.split(".")[-1], Path(path).parent)
        raise StaleDatabase(f"{path} has format version {version} of {FORMAT!r}; this cocoa-db reads versions "
                            f"{list(READ_VERSIONS)}; rebuild with: {cmd}")
    return s


__all__ = ["FORMAT", "FORMAT_VERSION", "READ_VERSIONS", "GRASP_DATASETS", "QUERY_TABLE", "QUERY_COLUMNS",
           "pack_query_table", "query_table_columns", "path", "find", "gripper_object_hash", "expected_hash",
           "rebuild_command", "GraspTable", "open"]

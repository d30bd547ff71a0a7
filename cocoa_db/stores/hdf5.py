"""The HDF5 machinery every store shares: one file per database, checked on every open.

The formats themselves (name, version, file name, hash, reader) are the sibling modules of
:mod:`cocoa_db.stores`; docs/stores.md describes the layout.

A build goes through a :class:`StoreWriter` and :meth:`StoreWriter.commit` writes ``PATH`` in
one rename, so a reader never sees a partial store. Until then the build lives in
``PATH.partial`` (its header, written once) and ``PATH.partial.d/``: one segment file per
finished chunk, written to a temporary file, fsynced and renamed (the rename is the journal
entry: a chunk counts as done only once its data is durable), the datasets written whole, and
the build's lock (``flock``, holding its PID). No HDF5 file is open for writing while chunks are
merged, so a kill at any instant, SIGKILL included, mid-write or mid-commit, leaves a partial that
``create(..., resume=True)`` continues: it checks every segment against its checksums, redoes the
chunks whose segment fails, and writes the same datasets as a build never interrupted. A full
disk raises :class:`DatabaseError` and keeps the finished chunks.

Root attributes (native HDF5 types, readable by any HDF5 tool):
``format`` (str, e.g. ``cocoa-db/reachability``), ``format_version`` (int), ``robot_hash`` (str),
``manipulator`` (str), ``config`` (JSON str), ``generator_version`` (str), ``created`` (ISO 8601
UTC), ``rebuild_command`` (str), ``user_attrs`` (JSON: what :meth:`StoreWriter.set_attr` set),
``datasets`` (JSON list of dataset names), ``manifest`` (JSON: each dataset's dtype, shape,
units, columns and sha256, what an open reads instead of every dataset's attributes; stores
written before issue 20 have none and are read the old way), ``root_attrs`` (all of the above
in one JSON object: what an open reads, :data:`PACKED_ROOT`) and ``checksum`` (SHA-256 over all
of the above and every dataset's name, dtype, shape, units, columns and content checksum).

Datasets carry ``units`` (str, or one str per column), ``columns`` (str array, may be empty) and
``sha256`` (of dtype, shape and the C-order little-endian bytes). Datasets of 1024 elements and
more, and every appended one, are chunked and stored with shuffle + gzip + Fletcher-32.

Errors (:mod:`cocoa_db.errors`): a truncated or unreadable file, a missing attribute or dataset,
or a checksum mismatch raise :class:`CorruptDatabase`; a store of another format, format version
or robot hash raises :class:`StaleDatabase` whose message gives the rebuild command. No partial
result is ever returned.

Example::

    w = stores.create(path, format="cocoa-db/ik", format_version=1, robot_hash=h,
                     manipulator="left_arm", config=asdict(cfg), generator_version="1",
                     rebuild_command="cocoa-db build ik --manipulator left_arm --out DIR")
    for chunk in chunks:                   # skip w.done_chunks() when resuming
        w.append("solutions", arrays["q"], units="rad", columns=[...])
        w.mark_done(chunk.id)
    w.write("summary", table, units="1")
    w.commit()
    with stores.open_store(path, format="cocoa-db/ik", format_version=1, robot_hash=h) as s:
        q = s["solutions"]
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import json
import os
import shutil
import struct
import sys
import time
import zlib
from collections import OrderedDict
from pathlib import Path

import numpy as np

from cocoa_db.errors import CorruptDatabase, DatabaseError, InvalidInput, StaleDatabase
from cocoa_db.validate import check_int

#: root attributes every store has
ROOT_ATTRS = ("format", "format_version", "robot_hash", "manipulator", "config", "generator_version", "created")
_INTERNAL = "_partial"          # group of bookkeeping data in a partial file (removed at commit)
_CHUNK_BYTES = 1 << 18          # target bytes per HDF5 chunk (256 KiB)
_COMPRESS_MIN = 1024            # datasets with at least this many elements are chunked + compressed
_HASH_BLOCK = 1 << 24           # bytes read per block when hashing a dataset


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - h5py is a hard dependency
        from cocoa_db.errors import MissingDependency

        raise MissingDependency("cocoa_db.stores needs h5py: pip install h5py") from exc
    return h5py


def _canonical_json(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _jsonable(name: str, value):
    """Round-trip ``value`` through JSON (tuples become lists, numpy scalars plain numbers)."""

    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"{type(o).__name__} is not JSON-serialisable")

    try:
        return json.loads(json.dumps(value, default=default, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be JSON-serialisable (numbers, strings, lists, dicts), got {value!r}: {exc}") from None


def _check_name(name) -> str:
    if not isinstance(name, str) or not name or name.startswith("/") or name.endswith("/") or "//" in name:
        raise InvalidInput(f"dataset name must be a non-empty relative path like 'a' or 'group/a', got {name!r}")
    if name.split("/")[0] == _INTERNAL:
        raise InvalidInput(f"dataset name {name!r} is reserved (the {_INTERNAL!r} group holds build bookkeeping)")
    return name


def _prepare_array(name: str, array) -> np.ndarray:
    """Arrays a store holds: numbers, bools and byte strings; unicode is stored as UTF-8 bytes."""
    arr = np.asarray(array)
    if arr.dtype.kind == "U":
        arr = np.char.encode(arr, "utf-8")      # fixed-width bytes, as wide as the longest string
    if arr.dtype.kind not in "biufS":
        raise InvalidInput(
            f"dataset {name!r}: dtype {arr.dtype} cannot be stored (allowed: bool, integers, floats, strings); "
            "put other values in an attribute with set_attr"
        )
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return np.require(arr, requirements="C")


def _units_value(name: str, units):
    if units is None:
        return ""
    if isinstance(units, str):
        return units
    if isinstance(units, (list, tuple)) and all(isinstance(u, str) for u in units):
        return list(units)
    raise InvalidInput(f"dataset {name!r}: units must be a str or a list of str (one per column), got {units!r}")


def _columns_value(name: str, columns, arr_shape) -> list:
    if columns is None:
        return []
    if isinstance(columns, str) or not all(isinstance(c, str) for c in columns):
        raise InvalidInput(f"dataset {name!r}: columns must be a list of str, got {columns!r}")
    columns = list(columns)
    if columns and (len(arr_shape) < 2 or arr_shape[-1] != len(columns)):
        raise InvalidInput(
            f"dataset {name!r}: {len(columns)} column names given for an array of shape {tuple(arr_shape)} "
            "(the last axis must have one entry per column)"
        )
    return columns


class _Hasher:
    """SHA-256 over dtype, shape and the little-endian C-order bytes, fed in row blocks."""

    def __init__(self, dtype: np.dtype, shape: tuple):
        self.h = hashlib.sha256()
        self.h.update(_canonical_json([np.dtype(dtype).str, list(shape)]).encode())

    def update(self, block: np.ndarray) -> None:
        # the array's own buffer (C order: the bytes tobytes() would copy; 1 MB in ~0.5 ms, not ~0.8)
        self.h.update(np.require(block, requirements="C").reshape(-1).view(np.uint8))

    def hexdigest(self) -> str:
        return self.h.hexdigest()


def array_checksum(arr: np.ndarray) -> str:
    """The ``sha256`` a store records for an array (dtype, shape, bytes)."""
    arr = _prepare_array("array", arr)
    h = _Hasher(arr.dtype, arr.shape)
    h.update(arr)
    return h.hexdigest()


def _dataset_checksum(ds) -> str:
    """Checksum of an HDF5 dataset, read in blocks of rows."""
    h = _Hasher(ds.dtype, ds.shape)
    if ds.ndim == 0:
        h.update(np.asarray(ds[()]))
        return h.hexdigest()
    row_bytes = max(1, int(np.prod(ds.shape[1:], dtype=np.int64)) * ds.dtype.itemsize)
    step = max(1, _HASH_BLOCK // row_bytes)
    for start in range(0, ds.shape[0], step):
        h.update(ds[start:start + step])
    return h.hexdigest()


def _appendable(ds) -> bool:
    return ds.ndim >= 1 and ds.maxshape[0] is None


def _attr_str(value) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    return str(value)


def _read_units(ds):
    u = ds.attrs.get("units", "")
    if isinstance(u, np.ndarray):
        return [_attr_str(x) for x in u.tolist()]
    return _attr_str(u)


def _read_columns(ds) -> list:
    c = ds.attrs.get("columns", None)
    if c is None:
        return []
    if isinstance(c, (str, bytes)):
        return [_attr_str(c)] if _attr_str(c) else []
    return [_attr_str(x) for x in np.asarray(c).tolist()]


def _write_dataset_attrs(ds, units, columns) -> None:
    h5py = _h5py()
    str_dt = h5py.string_dtype("utf-8")
    if isinstance(units, list):
        ds.attrs.create("units", np.array(units, dtype=object), dtype=str_dt)
    else:
        ds.attrs["units"] = units
    ds.attrs.create("columns", np.array(columns, dtype=object), shape=(len(columns),), dtype=str_dt)


def _manifest_entry(ds, sha: str) -> dict:
    return {"dtype": ds.dtype.str, "shape": list(ds.shape), "units": _read_units(ds),
            "columns": _read_columns(ds), "sha256": sha}


def _stored_manifest_entry(ds) -> dict:
    """:func:`_manifest_entry` of a committed dataset, its ``sha256`` as stored, in one pass over
    its attributes (an open reads this for every dataset: ~0.1 ms per attribute read saved)."""
    a = ds.attrs
    got = {}
    for k in ("units", "columns", "sha256"):
        try:
            got[k] = a[k]
        except KeyError:
            pass
    u = got.get("units", "")
    units = [_attr_str(x) for x in u.tolist()] if isinstance(u, np.ndarray) else _attr_str(u)
    c = got.get("columns")
    if c is None:
        columns = []
    elif isinstance(c, (str, bytes)):
        columns = [_attr_str(c)] if _attr_str(c) else []
    else:
        columns = [_attr_str(x) for x in np.asarray(c).tolist()]
    return {"dtype": ds.dtype.str, "shape": list(ds.shape), "units": units, "columns": columns,
            "sha256": _attr_str(got.get("sha256", ""))}


def _root_checksum(root: dict, manifest: dict) -> str:
    return hashlib.sha256(_canonical_json({"root": root, "datasets": manifest}).encode()).hexdigest()


def _decode_root(attrs) -> dict:
    """Root attributes as plain Python values (JSON ones decoded)."""
    out = {}
    for k in attrs.keys():
        v = attrs[k]
        if isinstance(v, np.generic):
            v = v.item()
        elif isinstance(v, bytes):
            v = v.decode("utf-8")
        out[k] = v
    return out


def _read_root(f) -> dict:
    """:func:`_decode_root` of the open file ``f``, read through h5py's low-level calls (the
    names in one iteration, then one open and read per attribute, a variable-length string
    read without building its numpy type: ~20 us each against ~45 us through ``f.attrs``); the
    same values in the same order. Any attribute that is not a scalar is left to :func:`_decode_root`."""
    names: list = []
    _h5py().h5a.iterate(f.id, names.append)
    out = {}
    for name in names:
        v = _read_scalar_attr(f, name)
        if v is _NOT_SCALAR:
            return _decode_root(f.attrs)
        out[name.decode("utf-8")] = v
    return out


def _read_scalar_attr(f, name: bytes):
    """The scalar root attribute ``name`` of the open file ``f`` as a plain Python value (a
    variable-length string read without building its numpy type), :data:`_NOT_SCALAR` for an
    attribute that is not a scalar; KeyError when there is none."""
    h5py = _h5py()
    a = h5py.h5a.open(f.id, name)
    if a.get_space().get_simple_extent_type() != h5py.h5s.SCALAR:
        return _NOT_SCALAR
    tid = a.get_type()
    vlen_str = tid.get_class() == h5py.h5t.STRING and tid.is_variable_str()
    arr = np.empty((), dtype=_VLEN_STR if vlen_str else tid.dtype)
    a.read(arr)
    v = arr[()]
    if isinstance(v, np.generic):
        v = v.item()
    return v.decode("utf-8") if isinstance(v, bytes) else v


#: numpy's type of an HDF5 variable-length string (h5py reads one into an object array)
_VLEN_STR = np.dtype("O")
_NOT_SCALAR = object()

#: the root attribute holding all the others but ``checksum`` (and itself) in one canonical JSON
#: object (issue 20: an open reads it and ``checksum``, 2 attribute reads instead of 12; the
#: separate attributes stay for HDF5 tools and older readers). It is a root attribute like the
#: others, so the store checksum covers its exact text; :meth:`Store.verify` checks that the
#: separate attributes hold the same values. Stores written before it have none and are read
#: attribute by attribute (:func:`_read_root`).
PACKED_ROOT = "root_attrs"


def _packed_root(values: dict) -> str:
    """The :data:`PACKED_ROOT` text of the root attributes ``values`` (str and int values)."""
    return _canonical_json({k: v for k, v in values.items() if k not in ("checksum", PACKED_ROOT)})


def _read_packed(f) -> dict | None:
    """The root attributes of the open file ``f`` from its :data:`PACKED_ROOT` attribute and
    ``checksum`` (the same names and values :func:`_read_root` reads, the packed text itself
    under :data:`PACKED_ROOT`); None for a store without it. Raises ValueError when the packed
    text is not a JSON object of str and int values."""
    key = PACKED_ROOT.encode()
    if not _h5py().h5a.exists(f.id, key):
        return None
    text = _read_scalar_attr(f, key)
    if not isinstance(text, str):
        raise ValueError(f"{PACKED_ROOT} is not a str")
    raw = json.loads(text)
    ok = isinstance(raw, dict) and not ({"checksum", PACKED_ROOT} & set(raw)) and all(
        isinstance(v, str) or (isinstance(v, int) and not isinstance(v, bool)) for v in raw.values())
    if not ok:
        raise ValueError(f"{PACKED_ROOT} is not a JSON object of str and int values")
    raw[PACKED_ROOT] = text
    if _h5py().h5a.exists(f.id, b"checksum"):  # else reported as a missing root attribute
        raw["checksum"] = _read_scalar_attr(f, b"checksum")
    return raw


def _walk_datasets(group, prefix: str = "") -> list:
    """Names of all datasets under ``group`` (recursively), the bookkeeping group excluded."""
    h5py = _h5py()
    names = []
    for key in group.keys():
        if not prefix and key == _INTERNAL:
            continue
        obj = group[key]
        full = f"{prefix}{key}"
        if isinstance(obj, h5py.Dataset):
            names.append(full)
        else:
            names.extend(_walk_datasets(obj, full + "/"))
    return sorted(names)


def partial_path(path) -> Path:
    """Where a build of ``path`` writes until it is complete: ``PATH.partial``."""
    path = Path(path)
    return path.with_name(path.name + ".partial")




# ----------------------------------------------------------------------------------------
# the partial build: a header file, one segment file per finished chunk, a lock
# ----------------------------------------------------------------------------------------
_SEG_MAGIC = b"COCOA-DB-SEGMENT-1\n"
_SEG_CODEC = "raw"              # segments hold raw bytes: zlib ran at ~5 MB/s on float rows (4x the write cost)
#: bytes of free space every build keeps in hand beyond its own estimate (and checks before it starts)
MIN_FREE_BYTES = int(os.environ.get("COCOA_DB_MIN_FREE_BYTES", 16 << 20))


def segments_dir(path) -> Path:
    """Where a build of ``path`` keeps its finished chunks and its lock: ``PATH.partial.d/``."""
    path = Path(path)
    return path.with_name(path.name + ".partial.d")


def _fsync_dir(d: Path) -> None:
    fd = os.open(d, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _is_disk_full(exc: BaseException) -> bool:
    return getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT) or "No space left" in str(exc)


def _storage_error(path: Path, what: str, exc: BaseException) -> DatabaseError:
    """The typed error of a failed write: a full disk says how to continue."""
    if _is_disk_full(exc):
        return DatabaseError(f"{path}: the disk is full while {what} ({exc}); the finished chunks are kept: free some "
                             "space and run the same command with --resume")
    return DatabaseError(f"{path}: cannot write while {what} ({type(exc).__name__}: {exc}); the finished chunks are "
                         "kept: fix it and run the same command with --resume")


def check_free_space(directory, need_bytes: int = 0, *, what: str = "the build") -> int:
    """Raise :class:`DatabaseError` unless ``directory`` has ``need_bytes`` + :data:`MIN_FREE_BYTES`
    free; return the free bytes."""
    free = shutil.disk_usage(directory).free
    if free < need_bytes + MIN_FREE_BYTES:
        raise DatabaseError(
            f"{directory}: not enough free space for {what}: {free / 2**20:,.1f} MiB free, "
            f"{(need_bytes + MIN_FREE_BYTES) / 2**20:,.1f} MiB needed ({need_bytes / 2**20:,.1f} MiB estimated + "
            f"{MIN_FREE_BYTES / 2**20:,.0f} MiB margin)")
    return free


def _write_atomic(target: Path, parts: list) -> None:
    """Write the byte strings ``parts`` to ``target`` durably: a temporary file, fsync, rename, fsync
    of the folder. A kill at any point leaves either no ``target`` or the whole one."""
    tmp = target.with_name(f".tmp-{os.getpid()}-{target.name}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            for p in parts:
                view = memoryview(p)
                while len(view):
                    view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _segment_bytes(arrays: list) -> list:
    """The parts of a segment file holding ``arrays`` ([(name, array, meta dict)])."""
    entries, blobs, offset = [], [], 0
    for name, arr, meta in arrays:
        blob = np.require(arr, requirements="C").tobytes()
        if _SEG_CODEC == "zlib":
            blob = zlib.compress(blob, 1)
        entries.append(dict(meta, name=name, dtype=arr.dtype.str, shape=list(arr.shape), offset=offset,
                            nbytes=len(blob), codec=_SEG_CODEC, sha256=array_checksum(arr)))
        blobs.append(blob)
        offset += len(blob)
    head = _canonical_json({"arrays": entries}).encode()
    return [_SEG_MAGIC, struct.pack("<Q", len(head)), head, hashlib.sha256(head).digest(), *blobs]


def _read_segment_header(path: Path) -> tuple:
    """``(entries, data offset)`` of a segment file; raises :class:`CorruptDatabase`."""
    with open(path, "rb") as fh:
        if fh.read(len(_SEG_MAGIC)) != _SEG_MAGIC:
            raise CorruptDatabase(f"{path} is not a segment file")
        (n,) = struct.unpack("<Q", fh.read(8))
        head = fh.read(n)
        if len(head) != n or fh.read(32) != hashlib.sha256(head).digest():
            raise CorruptDatabase(f"{path}: segment header fails its checksum")
    return json.loads(head)["arrays"], len(_SEG_MAGIC) + 8 + n + 32


def _load_segment(path: Path, names=None) -> dict:
    """Arrays of a segment file (``names``: only those), each checked against its sha256."""
    entries, base = _read_segment_header(path)
    out = {}
    with open(path, "rb") as fh:
        for e in entries:
            if names is not None and e["name"] not in names:
                continue
            fh.seek(base + e["offset"])
            blob = fh.read(e["nbytes"])
            try:
                raw = zlib.decompress(blob) if e.get("codec", "zlib") == "zlib" else blob
                arr = np.frombuffer(raw, dtype=np.dtype(e["dtype"])).reshape(e["shape"])
            except (zlib.error, ValueError) as exc:
                raise CorruptDatabase(f"{path}: array {e['name']!r} cannot be decoded ({exc})") from None
            if array_checksum(arr) != e["sha256"]:
                raise CorruptDatabase(f"{path}: array {e['name']!r} fails its checksum")
            out[e["name"]] = arr
    return out


class _Lock:
    """An exclusive ``flock`` on ``PATH.partial.d/lock`` holding the builder's PID. The kernel
    drops it when the process dies (even by SIGKILL), so a stale lock never blocks a build."""

    def __init__(self, d: Path, store: Path):
        for _ in range(20):
            d.mkdir(exist_ok=True)
            lock = d / "lock"
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise DatabaseError(f"{store}: another build (PID {holder}) is writing this store; wait for it to "
                                    "finish or stop it, then run again (with --resume to continue its chunks)") from None
            try:                     # the holder may have removed the file just before we locked it
                same = os.stat(lock).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self.fd, self.path = fd, lock
                return
            os.close(fd)
        raise DatabaseError(f"{store}: cannot take the build lock {lock} (it keeps being replaced)")

    def release(self, remove: bool = False) -> None:
        if self.fd is None:
            return
        if remove:
            self.path.unlink(missing_ok=True)
        os.close(self.fd)
        self.fd = None


def _chunk_file(d: Path, chunk_id: int) -> Path:
    return d / f"chunk-{chunk_id:010d}.seg"


def _whole_file(d: Path, name: str) -> Path:
    return d / f"whole-{hashlib.sha1(name.encode()).hexdigest()}.seg"


# ----------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------
class StoreWriter:
    """A store being built; :meth:`commit` writes ``PATH`` from it in one rename.

    Use :func:`create`. ``PATH.partial`` holds the build's header (never written again);
    ``PATH.partial.d/`` holds one segment file per finished chunk (written to a temporary file,
    fsynced, renamed: the rename is the journal entry), the datasets written whole, and the
    build lock. As a context manager it closes on any exit (an exception, Ctrl-C or SIGTERM
    leaves a resumable partial); it never commits by itself.
    """

    def __init__(self, path: Path, header: dict, rebuild_command: str, lock: _Lock, segments: dict,
                 schema: dict, resumed: bool):
        self.path = Path(path)                  #: the final path
        self.partial_path = partial_path(path)  #: the build's header file
        self.segments_dir = segments_dir(path)  #: its finished chunks
        self._header = header
        self._rebuild = str(rebuild_command)
        self._lock = lock
        self._segments = segments             # chunk id -> segment file
        self._schema = schema                 # appended name -> {dtype, row_shape, units, columns, text}
        self._pending = {}                    # appended name -> [arrays] of the chunk being merged
        self._whole = {}                      # name -> segment file of a dataset written whole
        self._gone = set()                    # deleted names
        self._user = {}                       # set_attr values
        self.resumed = resumed                #: True if an existing partial was continued
        self._closed = False

    def _require_open(self) -> None:
        if self._closed:
            raise DatabaseError(f"the store writer for {self.path} is closed")

    def done_chunks(self) -> set:
        """Ids of the chunks recorded as finished (all of them, after a resume)."""
        self._require_open()
        return set(self._segments)

    # --- data ----------------------------------------------------------------------------
    def write(self, name: str, array, *, units=None, columns=None, compress: bool = True) -> None:
        """Write (or replace) a whole dataset ``name`` (e.g. ``"density"`` or ``"classes/offsets"``).
        ``compress=False``: stored contiguous, without gzip (a dataset a query reads whole on its
        first call, where inflating it would cost more than the bytes saved)."""
        self._require_open()
        name = _check_name(name)
        text = np.asarray(array).dtype.kind == "U"
        arr = _prepare_array(name, array)
        meta = {"units": _units_value(name, units), "columns": _columns_value(name, columns, arr.shape), "text": text}
        if not compress:
            meta["compress"] = False
        if name in self._schema and name not in self._gone:
            raise InvalidInput(f"dataset {name!r} is appended chunk by chunk; it cannot also be written whole")
        target = _whole_file(self.segments_dir, name)
        try:
            _write_atomic(target, _segment_bytes([(name, arr, meta)]))
        except OSError as exc:
            raise _storage_error(self.path, f"writing dataset {name!r}", exc) from None
        self._schema.pop(name, None)
        self._gone.discard(name)
        self._whole[name] = target

    def append(self, name: str, array, *, units=None, columns=None) -> None:
        """Append rows ``array (n, ...)`` to the dataset ``name`` (created on first use).

        Rows appended since the last :meth:`mark_done` are discarded if the build is resumed.
        """
        self._require_open()
        name = _check_name(name)
        arr = _prepare_array(name, array)
        if arr.ndim < 1:
            raise InvalidInput(f"append({name!r}): array must have at least one axis (rows), got a scalar")
        units = _units_value(name, units)
        columns = _columns_value(name, columns, arr.shape)
        if name in self._whole and name not in self._gone:
            raise InvalidInput(f"dataset {name!r} was written whole; it cannot be appended to")
        s = self._schema.get(name)
        if s is None:
            if 0 in arr.shape[1:]:
                raise InvalidInput(f"append({name!r}): rows of shape {arr.shape[1:]} have no elements")
            self._schema[name] = {"dtype": arr.dtype.str, "row_shape": list(arr.shape[1:]), "units": units,
                                  "columns": columns, "text": False}
        else:
            if list(arr.shape[1:]) != s["row_shape"] or arr.dtype.str != s["dtype"]:
                raise InvalidInput(
                    f"append({name!r}): rows of shape {arr.shape[1:]} and dtype {arr.dtype} do not match the dataset's "
                    f"{tuple(s['row_shape'])} {np.dtype(s['dtype'])}")
            if (units and units != s["units"]) or (columns and columns != s["columns"]):
                raise InvalidInput(f"append({name!r}): units/columns differ from those given when the dataset was created")
        self._pending.setdefault(name, []).append(arr)

    def mark_done(self, chunk_id: int) -> None:
        """Record chunk ``chunk_id`` as finished: its appended rows go to their own segment file,
        durable (fsynced) before it counts as done.

        The committed store holds the appended rows in ascending chunk id (the order
        :func:`cocoa_db.jobs.run` merges in), whatever order a resumed build redid them in.
        """
        self._require_open()
        chunk_id = check_int("chunk_id", chunk_id, low=0)
        if chunk_id in self._segments:
            raise InvalidInput(f"chunk_id {chunk_id} is already recorded as done")
        arrays = [(n, np.concatenate(parts) if len(parts) > 1 else parts[0],
                   {k: self._schema[n][k] for k in ("units", "columns", "text")})
                  for n, parts in sorted(self._pending.items())]
        target = _chunk_file(self.segments_dir, chunk_id)
        try:
            _write_atomic(target, _segment_bytes(arrays))
        except OSError as exc:
            raise _storage_error(self.path, f"saving chunk {chunk_id}", exc) from None
        self._pending = {}
        self._segments[chunk_id] = target

    def _appended(self, name: str):
        """Row blocks of the appended dataset ``name``: finished chunks in id order, then pending rows."""
        for cid in sorted(self._segments):
            got = _load_segment(self._segments[cid], {name})
            if name in got:
                yield got[name]
        yield from self._pending.get(name, [])

    def read(self, name: str) -> np.ndarray:
        """Read back a dataset of the partial (e.g. to derive final datasets at the end)."""
        self._require_open()
        if name in self._gone or (name not in self._schema and name not in self._whole):
            raise InvalidInput(f"dataset {name!r} is not in {self.partial_path}; it has {self.names()}")
        if name in self._whole:
            return _load_segment(self._whole[name])[name].copy()
        s = self._schema[name]
        blocks = list(self._appended(name))
        if not blocks:
            return np.zeros([0] + s["row_shape"], dtype=np.dtype(s["dtype"]))
        return np.concatenate(blocks)

    def delete(self, name: str) -> None:
        """Leave the dataset ``name`` (a build's scratch data) out of the committed store.

        Its data stays in the partial, so a build killed after ``delete`` still resumes with it;
        resuming forgets the deletion.
        """
        self._require_open()
        name = _check_name(name)
        if name in self._gone or (name not in self._schema and name not in self._whole):
            raise InvalidInput(f"dataset {name!r} is not in {self.partial_path}")
        self._gone.add(name)

    def names(self) -> list:
        """Datasets written so far (and not deleted)."""
        self._require_open()
        return sorted((set(self._schema) | set(self._whole)) - self._gone)

    def set_attr(self, key: str, value) -> None:
        """Set a root attribute ``key`` to a JSON-able value (readable as ``Store.attrs[key]``)."""
        self._require_open()
        if not isinstance(key, str) or not key or key in ROOT_ATTRS or key in (
                "rebuild_command", "user_attrs", "datasets", "checksum"):
            raise InvalidInput(f"set_attr: key must be a new non-empty str (not one of the reserved root attributes), got {key!r}")
        self._user[key] = _jsonable(f"set_attr({key!r})", value)

    # --- finish --------------------------------------------------------------------------
    def _estimate_bytes(self) -> int:
        """Bytes the committed store may take: the compressed segments, plus the pending rows raw."""
        files = list(self._segments.values()) + list(self._whole.values())
        return sum(p.stat().st_size for p in files) + sum(a.nbytes for v in self._pending.values() for a in v)

    def commit(self) -> Path:
        """Write ``PATH`` from the partial (checksummed datasets, root attributes) in a temporary
        file, fsync it, rename it onto ``PATH`` and remove the partial.

        A kill at any moment before the rename leaves the partial as it was (``--resume`` commits
        again); after it, ``PATH`` is complete.
        """
        self._require_open()
        check_free_space(self.path.parent, self._estimate_bytes(), what=f"committing {self.path.name}")
        staging = self.segments_dir / "commit.h5.tmp"
        try:
            self._write_final(staging)
            fd = os.open(staging, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(staging, self.path)
            _fsync_dir(self.path.parent)
        except OSError as exc:
            staging.unlink(missing_ok=True)
            raise _storage_error(self.path, "committing the store", exc) from None
        except BaseException:
            staging.unlink(missing_ok=True)
            raise
        self._closed = True
        self.partial_path.unlink(missing_ok=True)     # first: without its header the rest is litter
        for p in self.segments_dir.iterdir():
            if p.name != "lock":
                p.unlink(missing_ok=True)
        self._lock.release(remove=True)
        try:
            self.segments_dir.rmdir()
        except OSError:
            pass                                       # another build took the folder meanwhile
        return self.path

    def _write_final(self, target: Path) -> None:
        """The committed store's content in the HDF5 file ``target``."""
        h5py = _h5py()
        with h5py.File(target, "w", locking=False) as f:
            for k, v in self._header.items():
                f.attrs[k] = v
            f.attrs["rebuild_command"] = self._rebuild
            f.attrs["user_attrs"] = _canonical_json(self._user)
            # numeric datasets are hashed from the blocks as they are written (the bytes the file
            # holds: same dtype, no conversion), not read back and inflated a second time
            shas = {}
            for name in sorted(set(self._schema) - self._gone - set(self._whole)):
                s = self._schema[name]
                ds = _new_dataset(f, name, np.dtype(s["dtype"]), tuple(s["row_shape"]), appendable=True,
                                  rows=self._appended_rows(name))
                h = _Hasher(ds.dtype, ds.shape) if ds.dtype.kind in "biuf" and not s["text"] else None
                n = 0
                for block in self._appended(name):
                    ds[n:n + len(block)] = block
                    n += len(block)
                    if h is not None and block.dtype == ds.dtype:
                        h.update(block)
                    else:
                        h = None
                if h is not None and n == ds.shape[0]:
                    shas[name] = h.hexdigest()
                _write_dataset_attrs(ds, s["units"], s["columns"])
            for name in sorted(set(self._whole) - self._gone):
                e = _read_segment_header(self._whole[name])[0][0]
                arr = _load_segment(self._whole[name])[name]
                ds = _new_dataset(f, name, arr.dtype, arr.shape[1:], appendable=False, rows=None, data=arr,
                                  compress=e.get("compress", True))
                _write_dataset_attrs(ds, e["units"], e["columns"])
                if e.get("text"):
                    ds.attrs["encoding"] = "utf-8"
                elif arr.dtype.kind in "biuf" and arr.dtype == ds.dtype and arr.shape == ds.shape:
                    shas[name] = array_checksum(arr)
            names = _walk_datasets(f)
            manifest = {}
            for name in names:
                ds = f[name]
                sha = shas.get(name) or _dataset_checksum(ds)
                ds.attrs["sha256"] = sha
                manifest[name] = _manifest_entry(ds, sha)
            f.attrs["datasets"] = _canonical_json(names)
            f.attrs["manifest"] = _canonical_json(manifest)   # an open reads it, not 3 attributes per dataset
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            f.attrs[PACKED_ROOT] = _packed_root(_decode_root(f.attrs))   # what an open reads (with checksum)
            root = {k: v for k, v in _decode_root(f.attrs).items() if k != "checksum"}
            f.attrs["checksum"] = _root_checksum(root, manifest)

    def _appended_rows(self, name: str) -> int:
        n = sum(len(a) for a in self._pending.get(name, []))
        for cid in sorted(self._segments):
            for e in _read_segment_header(self._segments[cid])[0]:
                if e["name"] == name:
                    n += e["shape"][0]
        return n

    def close(self) -> None:
        """Stop without committing (a later ``resume=True`` continues); unfinished rows are dropped."""
        if not self._closed:
            self._closed = True
            self._pending = {}
            self._lock.release()

    abort = close

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        if isinstance(exc, BaseException) and getattr(exc, "partial_path", None) is None:
            try:                     # the CLI names the partial in its one line on how to resume
                exc.partial_path = self.partial_path
            except AttributeError:
                pass
        return False


def _new_dataset(f, name: str, dtype: np.dtype, row_shape: tuple, *, appendable: bool, rows, data=None,
                 compress: bool = True):
    """A dataset laid out as every store's: chunked, shuffle + gzip + Fletcher-32 when appended or
    of at least ``_COMPRESS_MIN`` elements (and ``compress``: else contiguous)."""
    shape = (rows,) + tuple(row_shape) if data is None else data.shape
    size = int(np.prod(shape, dtype=np.int64))
    kwargs = {}
    if appendable or (compress and size >= _COMPRESS_MIN and len(shape) >= 1 and 0 not in shape[1:]):
        row_bytes = max(1, int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize)
        n = max(1, _CHUNK_BYTES // row_bytes)
        if not appendable:
            n = min(n, shape[0])
        kwargs = dict(chunks=(n,) + tuple(shape[1:]), compression="gzip", compression_opts=4, shuffle=True,
                      fletcher32=True)
        if appendable:
            kwargs["maxshape"] = (None,) + tuple(shape[1:])
    if data is not None:
        return f.create_dataset(name, data=data, **kwargs)
    return f.create_dataset(name, shape=shape, dtype=dtype, **kwargs)


def create(path, *, format: str, format_version: int, robot_hash: str, manipulator: str | None,
           config: dict, generator_version: str, rebuild_command: str = "", resume: bool = False) -> StoreWriter:
    """Start (or with ``resume=True`` continue) building the store ``path`` (``PATH.partial`` and
    ``PATH.partial.d/``).

    ``config`` is the generator's config as a dict (``dataclasses.asdict``). Resuming continues a
    partial whose header (format, version, robot hash, manipulator, config, generator version)
    matches: every finished chunk's segment is checked against its checksums, and one that
    fails is dropped (with a warning on stderr) so that the build does it again. A partial with
    another header raises :class:`StaleDatabase`; one too damaged to read is reported on stderr
    and the build starts over. Without ``resume`` any partial is replaced. A second build of the
    same ``path`` raises :class:`DatabaseError` naming the PID of the one that holds it.
    """
    path = Path(path)
    header = _header(path, format, format_version, robot_hash, manipulator, config, generator_version)
    _check_target_dir(path.parent)
    d = segments_dir(path)
    try:
        lock = _Lock(d, path)
    except OSError as exc:
        raise _storage_error(path, f"creating {d}", exc) from None
    try:
        part = partial_path(path)
        if resume and part.exists():
            writer = _reopen_partial(path, part, header, lock, rebuild_command)
            if writer is not None:
                return writer
        return _new_partial(path, part, header, rebuild_command, lock)
    except BaseException:
        lock.release()
        raise


def _check_target_dir(d: Path) -> None:
    """The store's folder exists, is a folder, is writable and has the margin of free space."""
    if not d.exists():
        raise InvalidInput(f"path: directory {d} does not exist")
    if not d.is_dir():
        raise InvalidInput(f"path: {d} is not a directory")
    if not os.access(d, os.W_OK | os.X_OK):
        raise InvalidInput(f"path: directory {d} is not writable")
    check_free_space(d, 0, what="a build")


def _header(path: Path, format, format_version, robot_hash, manipulator, config, generator_version) -> dict:
    """The root attributes a build fixes (and a resumed build must match), validated."""
    if not isinstance(format, str) or not format:
        raise InvalidInput(f"format must be a non-empty str like 'cocoa-db/ik', got {format!r}")
    check_int("format_version", format_version, low=0)
    if not isinstance(robot_hash, str):
        raise InvalidInput(f"robot_hash must be a str, got {robot_hash!r}")
    if not isinstance(config, dict):
        raise InvalidInput(f"config must be a dict (dataclasses.asdict of the generator config), got {type(config).__name__}")
    if not path.parent.exists():
        raise InvalidInput(f"path: directory {path.parent} does not exist")
    return {
        "format": format,
        "format_version": int(format_version),
        "robot_hash": robot_hash,
        "manipulator": manipulator or "",
        "config": _canonical_json(_jsonable("config", config)),
        "generator_version": str(generator_version),
    }


def _read_header(part: Path, header: dict) -> dict | None:
    """The header attributes of ``part`` (None, after a warning, if it cannot be read)."""
    h5py = _h5py()
    try:
        with h5py.File(part, "r", locking=False) as f:
            raw = _decode_root(f.attrs)
        return {k: raw.get(k) for k in header}
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        print(f"warning: {part} cannot be read ({exc}); starting the build over", file=sys.stderr)
        return None


def _reopen_partial(path: Path, part: Path, header: dict, lock: _Lock, rebuild_command: str) -> StoreWriter | None:
    """The writer continuing the partial of ``path`` with the same ``header``, every finished
    chunk verified; None when the partial cannot be continued."""
    got = _read_header(part, header)
    if got is None:
        return None
    diff = [k for k in header if got[k] != header[k]]
    if diff:
        raise StaleDatabase(
            f"{part} was started with another {', '.join(diff)} "
            f"({'; '.join(f'{k}: {got[k]!r} != {header[k]!r}' for k in diff)}); "
            "run the build without --resume to start over")
    d = segments_dir(path)
    segments, schema, whole = {}, {}, {}
    for p in sorted(d.iterdir()):
        if p.name == "lock":
            continue
        kind = p.name.split("-")[0]
        if p.suffix != ".seg" or kind not in ("chunk", "whole"):
            p.unlink(missing_ok=True)      # temporaries, a commit cut short
            continue
        try:
            _load_segment(p)               # every array against its checksum
            entries = _read_segment_header(p)[0]
            if kind == "chunk":
                _merge_schema(schema, entries, p)
                segments[int(p.stem.split("-")[1])] = p
            else:
                whole[entries[0]["name"]] = p
        except (CorruptDatabase, OSError, ValueError, KeyError, IndexError, struct.error) as exc:
            what = "that chunk is built again" if kind == "chunk" else "the final phase writes it again"
            print(f"warning: {p.name} of {part.name} is damaged ({exc}); {what}", file=sys.stderr)
            p.unlink(missing_ok=True)
    w = StoreWriter(path, header, rebuild_command or _stored_rebuild(part), lock, segments, schema, resumed=True)
    w._whole = whole
    return w


def _merge_schema(schema: dict, entries: list, p: Path) -> None:
    """Add a segment's arrays to ``schema``; a segment that disagrees with the others is damaged."""
    new = {}
    for e in entries:
        s = {"dtype": e["dtype"], "row_shape": list(e["shape"][1:]), "units": e["units"], "columns": e["columns"],
             "text": bool(e.get("text"))}
        old = schema.get(e["name"])
        if old is not None and (old["dtype"], old["row_shape"]) != (s["dtype"], s["row_shape"]):
            raise CorruptDatabase(f"{p.name}: {e['name']!r} has rows {s['row_shape']} {s['dtype']}, the other "
                                  f"chunks {old['row_shape']} {old['dtype']}")
        new[e["name"]] = old or s
    schema.update(new)


def _stored_rebuild(part: Path) -> str:
    try:
        with _h5py().File(part, "r", locking=False) as f:
            return _attr_str(f.attrs.get("rebuild_command", ""))
    except OSError:
        return ""


def _new_partial(path: Path, part: Path, header: dict, rebuild_command: str, lock: _Lock) -> StoreWriter:
    """A fresh partial (replacing any): the header file, written atomically, and an empty folder."""
    h5py = _h5py()
    d = segments_dir(path)
    try:
        part.unlink(missing_ok=True)
        for p in d.iterdir():
            if p.name != "lock":
                p.unlink(missing_ok=True)
        tmp = d / "header.h5.tmp"
        with h5py.File(tmp, "w", locking=False) as f:
            for k, v in header.items():
                f.attrs[k] = v
            f.attrs["rebuild_command"] = str(rebuild_command)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, part)
        _fsync_dir(path.parent)
    except OSError as exc:
        raise _storage_error(path, "starting the build", exc) from None
    return StoreWriter(path, header, rebuild_command, lock, {}, {}, resumed=False)


# ----------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------
class Store:
    """A committed store opened read-only; use :func:`open_store`.

    ``attrs`` holds every root attribute (``config`` and the :meth:`StoreWriter.set_attr`
    values decoded from JSON, the latter also at top level); ``s[name]`` reads a whole dataset.
    """

    def __init__(self, path: Path, f, attrs: dict, manifest: dict, verified: bool, checked: _Checked | None = None,
                 deferred: bool = False):
        self.path = Path(path)
        self._f = f
        self.attrs = attrs                   #: dict of root attributes (decoded)
        self.config = attrs["config"]        #: dict: the generator config
        self._manifest = manifest
        self._verified = verified
        self._checked = checked              # this file version's memo entry (_open_checked), or None
        self._deferred = deferred            # the layouts are checked on first use (_check_layout)
        self._laid_out: set = set()          # the datasets whose layout was checked

    def _dataset(self, name: str):
        """The h5py dataset ``name``, its layout checked against the manifest the first time in
        a store whose header holds the manifest (:func:`_check_header`)."""
        if self._deferred and name not in self._laid_out:
            ds = _check_layout(self._f, self.path, name, self._manifest[name], self.attrs)
            self._laid_out.add(name)
            return ds
        return self._f[name]

    format = property(lambda self: self.attrs["format"])
    format_version = property(lambda self: self.attrs["format_version"])
    robot_hash = property(lambda self: self.attrs["robot_hash"])
    manipulator = property(lambda self: self.attrs["manipulator"])

    def names(self) -> list:
        """Dataset names (``group/name`` for nested ones)."""
        return sorted(self._manifest)

    keys = names

    def __contains__(self, name) -> bool:
        return name in self._manifest

    def __iter__(self):
        return iter(self.names())

    def _corrupt(self, name: str, why: str) -> CorruptDatabase:
        return CorruptDatabase(
            f"{self.path}: dataset {name!r} {why}; the file is damaged: rebuild it"
            + (f" with: {self.attrs.get('rebuild_command')}" if self.attrs.get("rebuild_command") else "")
        )

    def __getitem__(self, name) -> np.ndarray:
        if self._f is None:
            raise DatabaseError(f"store {self.path} is closed")
        if name not in self._manifest:
            raise InvalidInput(f"dataset {name!r} is not in {self.path}; it has {self.names()}")
        arr, decode = None, False
        if self._deferred and name not in self._laid_out:   # a first read: the layout checked as it is read
            arr = _read_direct(self._f, self.path, name, self._manifest[name], self.attrs)
            if arr is not None:
                self._laid_out.add(name)
        if arr is None:
            ds = self._dataset(name)
            try:
                arr = ds[()]
            except (OSError, RuntimeError, ValueError) as exc:
                raise self._corrupt(name, f"cannot be read ({exc})") from None
            arr = np.asarray(arr)
            decode = arr.dtype.kind == "S" and _attr_str(ds.attrs.get("encoding", "")) == "utf-8"
        if not self._verified and not (self._checked is not None and name in self._checked.datasets):
            if array_checksum(arr) != self._manifest[name]["sha256"]:
                raise self._corrupt(name, "fails its checksum")
            if self._checked is not None:
                self._checked.datasets.add(name)
        return np.char.decode(arr, "utf-8") if decode else arr

    def rows(self, name) -> "RowReader":
        """Dataset ``name`` read by rows on demand (:class:`RowReader`), for look-ups that touch a
        few rows of a large table. The store stays open while the reader is used."""
        if self._f is None:
            raise DatabaseError(f"store {self.path} is closed")
        if name not in self._manifest:
            raise InvalidInput(f"dataset {name!r} is not in {self.path}; it has {self.names()}")
        return RowReader(self, name)

    def dataset_attrs(self, name) -> dict:
        """``units``, ``columns``, ``shape``, ``dtype``, ``sha256`` of a dataset."""
        if name not in self._manifest:
            raise InvalidInput(f"dataset {name!r} is not in {self.path}; it has {self.names()}")
        m = self._manifest[name]
        return {"units": m["units"], "columns": list(m["columns"]), "shape": tuple(m["shape"]),
                "dtype": m["dtype"], "sha256": m["sha256"]}

    def verify(self, *, recheck: bool = True) -> None:
        """Recompute every dataset's checksum (raises :class:`CorruptDatabase`). ``recheck=False``:
        not those this process verified in this version of the file (:func:`open_store`). The
        separate root attributes are checked against the packed ones too (:func:`_check_separate_root`)."""
        if recheck or self._checked is None or not self._checked.separate_ok:
            _check_separate_root(self._f, self.path, self.attrs)
            if self._checked is not None:
                self._checked.separate_ok = True
        if not recheck and self._checked is not None and self._checked.datasets.issuperset(self._manifest):
            self._verified = True
            return
        for name in self.names():
            ds = (_check_layout(self._f, self.path, name, self._manifest[name], self.attrs, full=True)
                  if self._deferred else self._f[name])
            try:
                sha = _dataset_checksum(ds)
            except (OSError, RuntimeError, ValueError) as exc:
                raise self._corrupt(name, f"cannot be read ({exc})") from None
            if sha != self._manifest[name]["sha256"]:
                raise self._corrupt(name, "fails its checksum")
        if self._checked is not None:
            self._checked.datasets.update(self._manifest)
        self._verified = True

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r}, format={self.format!r} v{self.format_version}, {len(self._manifest)} datasets)"


class RowReader:
    """Rows of a stored dataset read on demand: ``reader[rows, cols]`` with integer arrays reads
    only the HDF5 chunks holding rows not read before (the rows read are kept: a repeated
    look-up reads nothing). The whole-dataset checksum cannot be checked on a part: the chunks'
    Fletcher-32 checksums are (HDF5 checks them on every read of a chunk of a dataset stored with
    them, which every large dataset is), and a failure raises :class:`CorruptDatabase`."""

    def __init__(self, store: Store, name: str):
        self._store, self.name = store, name
        self._ds = store._dataset(name)
        self.shape = tuple(self._ds.shape)
        self.dtype = self._ds.dtype
        self._rows = None                 # (N, ...) the rows read so far (allocated on first use)
        self._have = np.zeros(self.shape[0], dtype=bool)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        rows, cols = key if isinstance(key, tuple) else (key, slice(None))
        rows = np.asarray(rows, dtype=np.int64)
        if self._rows is None:
            self._rows = np.empty(self.shape, dtype=self.dtype)
        missing = np.unique(rows[~self._have[rows]])
        if len(missing):
            try:
                self._rows[missing] = np.asarray(self._ds[missing.tolist()])
            except (OSError, RuntimeError, ValueError) as exc:
                raise self._store._corrupt(self.name, f"cannot be read ({exc})") from None
            self._have[missing] = True
        return self._rows[rows, cols]      # cols: a slice, or paired with rows


def _check_separate_root(f, path: Path, attrs: dict) -> None:
    """A store with the :data:`PACKED_ROOT` attribute: its separate root attributes (what HDF5
    tools and older readers see) hold the packed values, none missing, none extra; raises
    :class:`CorruptDatabase`. A store without it has nothing to compare."""
    hint = _rebuild_hint(attrs, None)
    try:
        packed = _read_packed(f)
        separate = _read_root(f) if packed is not None else {}
    except (OSError, RuntimeError, ValueError, TypeError, KeyError) as exc:
        raise CorruptDatabase(f"{path}: root attributes cannot be read ({exc}){hint}") from None
    for k in sorted(set(packed or {}) | set(separate)):
        if k not in separate or k not in packed or separate[k] != packed[k]:
            what = "is missing" if k not in separate else f"differs from the packed {PACKED_ROOT}"
            raise CorruptDatabase(f"{path}: root attribute {k!r} {what} (the packed attributes are what an open "
                                  f"reads and the store checksum covers): the file was modified or damaged{hint}")


def _rebuild_hint(attrs: dict, rebuild_command: str | None) -> str:
    cmd = rebuild_command or attrs.get("rebuild_command") or ""
    return f"; rebuild with: {cmd}" if cmd else "; rebuild it"


#: ns a store file must have been left unchanged (its mtime and its ctime) before the open memo
#: trusts its identity: two writes within one file-system timestamp granule carry the same times
STABLE_NS = 2_000_000_000
_MEMO_SIZE = 64                 # files remembered (LRU); a rebuild is a new inode, so a new entry


class _Checked:
    """What this process verified of one version of a store file: the header (attributes and
    manifest, the store checksum matched) and the names of the datasets whose content checksum
    matched. Read-only once made, except ``datasets`` (grows) and ``separate_ok`` (set once
    :meth:`Store.verify` found the separate root attributes equal to the packed ones)."""

    __slots__ = ("raw", "manifest", "deferred", "datasets", "separate_ok")

    def __init__(self, raw: dict, manifest: dict, deferred: bool):
        # raw: the root attributes as read (str and numbers: nothing a caller can change)
        self.raw, self.manifest, self.deferred, self.datasets = raw, manifest, deferred, set()
        self.separate_ok = False


_CHECKED: "OrderedDict[tuple, _Checked]" = OrderedDict()   # file identity -> _Checked


def _identity(st) -> tuple | None:
    """``(st_dev, st_ino, st_size, st_mtime_ns, st_ctime_ns)`` of ``os.stat`` result ``st``, or None
    while the file changed less than :data:`STABLE_NS` ago (a write in the same timestamp
    granule as a later one could leave all five equal: such a file is not memoised)."""
    if time.time_ns() - max(st.st_mtime_ns, st.st_ctime_ns) < STABLE_NS:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def file_identity(path) -> tuple | None:
    """The identity of the store file ``path`` as the open memo keys it (:func:`_identity`): a
    rebuild (a rename: a new inode) or an in-place write (new mtime and ctime) changes it. None
    for a missing file or one changed in the last :data:`STABLE_NS`: callers that share what
    they built from a store (the Planner's opened tables) share nothing then."""
    try:
        return _identity(os.stat(path))
    except OSError:
        return None


def _opened_identity(f) -> tuple | None:
    """:func:`_identity` of the file ``f`` has open (its descriptor: a rename between a stat of
    the path and the open cannot mix two versions), None for a driver without a descriptor."""
    try:
        return _identity(os.fstat(f.id.get_vfd_handle()))
    except (OSError, ValueError, TypeError, AttributeError, RuntimeError):
        return None


def forget_checked() -> None:
    """Drop the open memo: every store is checked in full at its next open."""
    _CHECKED.clear()


_READ_FAPL: list = []          # (file-access property list, its driver is sec2) of _open_read, made once


def _open_read(path):
    """``h5py.File(path, "r", locking=False)``, opened through ``h5f.open`` with one file-access
    property list for every open (HDF5's defaults, file locking off: what h5py's File builds
    per open, with its unused creation list, ~0.1-0.2 ms of a first query's open). Raises
    OSError as h5py.File does."""
    h5py = _h5py()
    if not _READ_FAPL:
        fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
        fapl.set_file_locking(False, ignore_when_disabled=False)
        _READ_FAPL.append((fapl, fapl.get_driver() == h5py.h5fd.SEC2))
    return h5py.File(h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDONLY, fapl=_READ_FAPL[0][0]))


def _open_checked(path, *, memo: bool = True):
    """Open ``path`` read-only and check its structure and header checksum.

    Returns ``(h5py.File, attrs, manifest, deferred, checked)``; raises :class:`CorruptDatabase`.
    ``deferred``: the manifest came from the root attribute (:func:`_check_header`), each
    dataset's layout is checked when it is first used (:func:`_check_layout`). ``checked``: the
    memo entry of this version of the file (:class:`_Checked`), or None. With ``memo``, a file
    this process checked before and that is unchanged since (the same :func:`_identity`) is not
    read again: its header as checked then is returned.
    """
    h5py = _h5py()
    path = Path(path)
    if not path.exists():
        part = partial_path(path)
        if part.exists():
            raise DatabaseError(f"{path} does not exist; {part} is an unfinished build: continue it with --resume")
        raise DatabaseError(f"{path} does not exist")
    try:
        f = _open_read(path)
    except OSError as exc:
        raise CorruptDatabase(f"{path} cannot be opened as HDF5 (truncated or damaged: {exc}); rebuild it") from None
    ident = _opened_identity(f)
    hit = _CHECKED.get(ident) if memo and ident is not None else None
    if hit is not None:
        _CHECKED.move_to_end(ident)
        return f, _decoded_attrs(hit.raw), hit.manifest, hit.deferred, hit
    ok = False
    try:
        raw, manifest, deferred, attrs = _check_header(path, f)
        checked = None
        if ident is not None:
            checked = _CHECKED[ident] = _Checked(raw, manifest, deferred)
            while len(_CHECKED) > _MEMO_SIZE:
                _CHECKED.popitem(last=False)
        ok = True
        return f, attrs, manifest, deferred, checked
    finally:
        if not ok:
            f.close()


def _check_header(path: Path, f) -> tuple:
    """``(raw, manifest, deferred, attrs)`` of the open store ``f``: its root attributes as read,
    and decoded (their JSON ones parsed: :func:`_decoded_attrs`), the store checksum matching; raises
    :class:`CorruptDatabase`. The manifest (every dataset's
    dtype, shape, units, columns and sha256) is the root attribute ``manifest`` when the store
    has one (``deferred``: each dataset's layout is checked against it when the dataset is first
    used, :func:`_check_layout`; one attribute read instead of three per dataset), else it is
    read from the datasets, every listed one present. The root attributes are those of the
    :data:`PACKED_ROOT` attribute when the store has one (:func:`_read_packed`)."""
    h5py = _h5py()
    try:
        raw = _read_packed(f)
        if raw is None:                    # written before the packed attribute: one read each
            raw = _read_root(f)
    except (OSError, RuntimeError, ValueError, TypeError, KeyError) as exc:
        raise CorruptDatabase(f"{path}: root attributes cannot be read ({exc}); rebuild it") from None
    missing = [k for k in ROOT_ATTRS + ("datasets", "checksum", "user_attrs") if k not in raw]
    if missing:
        raise CorruptDatabase(
            f"{path} is not a complete cocoa-db store: root attributes {missing} are missing"
            + _rebuild_hint(raw, None)
        )
    try:
        attrs = _decoded_attrs(raw)
        names = attrs["datasets"]
    except (TypeError, ValueError, AttributeError) as exc:
        raise CorruptDatabase(f"{path}: a JSON root attribute cannot be parsed ({exc})" + _rebuild_hint(raw, None)) from None
    deferred = "manifest" in raw
    if deferred:
        manifest = _root_manifest(path, raw, names)
    else:
        manifest = {}
        try:
            for name in names:
                ds = f.get(name) if isinstance(name, str) and name.split("/")[0] != _INTERNAL else None
                if not isinstance(ds, h5py.Dataset):
                    raise CorruptDatabase(f"{path}: dataset {name!r} is missing" + _rebuild_hint(raw, None))
                manifest[name] = _stored_manifest_entry(ds)
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise CorruptDatabase(f"{path}: the file structure cannot be read ({exc})" + _rebuild_hint(raw, None)) from None
    root = {k: v for k, v in raw.items() if k != "checksum"}
    if _root_checksum(root, manifest) != raw["checksum"]:
        raise CorruptDatabase(
            f"{path}: attributes or dataset layout fail the store checksum (the file was modified or damaged)"
            + _rebuild_hint(raw, None)
        )
    return raw, manifest, deferred, attrs


def _decoded_attrs(raw: dict) -> dict:
    """A store's ``attrs`` from its root attributes as read: the JSON ones parsed (``config``,
    ``user_attrs``, ``datasets``), the user attributes also at top level; a new dict each call."""
    attrs = dict(raw)
    attrs.pop("manifest", None)
    attrs.pop(PACKED_ROOT, None)
    attrs["datasets"] = json.loads(raw["datasets"])
    attrs["config"] = json.loads(raw["config"])
    user = attrs["user_attrs"] = json.loads(raw["user_attrs"])
    for k, v in user.items():
        attrs.setdefault(k, v)
    return attrs


def _root_manifest(path: Path, raw: dict, names) -> dict:
    """The ``manifest`` root attribute parsed: one entry per listed dataset (its content is
    covered by the store checksum, checked by the caller)."""
    try:
        manifest = json.loads(raw["manifest"])
    except (TypeError, ValueError) as exc:
        raise CorruptDatabase(f"{path}: the manifest attribute cannot be parsed ({exc})" + _rebuild_hint(raw, None)) from None
    ok = (isinstance(manifest, dict) and isinstance(names, list) and all(isinstance(n, str) for n in names)
          and sorted(manifest) == sorted(names)
          and all(isinstance(e, dict) and {"dtype", "shape", "sha256"} <= set(e) for e in manifest.values()))
    if not ok:
        raise CorruptDatabase(f"{path}: the manifest attribute does not list the datasets" + _rebuild_hint(raw, None))
    return manifest


def _check_layout(f, path: Path, name: str, entry: dict, attrs: dict, *, full: bool = False):
    """The h5py dataset ``name`` of a store with a root manifest, checked against its ``entry``:
    present, with its dtype and shape (``full``: its units, columns and sha256 attributes too);
    raises :class:`CorruptDatabase`."""
    h5py = _h5py()
    hint = _rebuild_hint(attrs, None)
    try:
        ds = f.get(name) if name.split("/")[0] != _INTERNAL else None
        if not isinstance(ds, h5py.Dataset):
            raise CorruptDatabase(f"{path}: dataset {name!r} is missing{hint}")
        now = _stored_manifest_entry(ds) if full else {"dtype": ds.dtype.str, "shape": list(ds.shape)}
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise CorruptDatabase(f"{path}: dataset {name!r} cannot be read ({exc}){hint}") from None
    if any(now[k] != entry.get(k) for k in now):
        diff = {k: (now[k], entry.get(k)) for k in now if now[k] != entry.get(k)}
        raise CorruptDatabase(f"{path}: dataset {name!r} does not match the store's manifest (stored, manifest: "
                              f"{diff}): the file was modified or damaged{hint}")
    return ds


def _read_direct(f, path: Path, name: str, entry: dict, attrs: dict):
    """The numeric dataset ``name`` of a store with a root manifest, read whole through h5py's
    low-level calls, its dtype and shape checked against its manifest ``entry`` as
    :func:`_check_layout` checks them (without building an h5py Dataset: ~0.1-0.2 ms less in a
    query's first read); None for a dataset of another kind (the caller's path reads it).
    Raises :class:`CorruptDatabase`."""
    h5py = _h5py()
    try:
        dt = np.dtype(entry.get("dtype"))
    except TypeError:
        return None
    if dt.kind not in "biuf" or name.split("/")[0] == _INTERNAL:
        return None
    hint = _rebuild_hint(attrs, None)
    try:
        dsid = h5py.h5d.open(f.id, name.encode("utf-8"))
    except (KeyError, OSError, RuntimeError, ValueError, TypeError):
        return None   # missing or not a dataset: _check_layout says which
    try:
        now = {"dtype": dsid.dtype.str, "shape": list(dsid.shape)}
        if any(now[k] != entry.get(k) for k in now):
            diff = {k: (now[k], entry.get(k)) for k in now if now[k] != entry.get(k)}
            raise CorruptDatabase(f"{path}: dataset {name!r} does not match the store's manifest (stored, manifest: "
                                  f"{diff}): the file was modified or damaged{hint}")
        arr = np.empty(dsid.shape, dtype=dsid.dtype)
        if arr.size and not _pread_contiguous(f, dsid, arr):
            dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, arr)
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise CorruptDatabase(f"{path}: dataset {name!r} cannot be read ({exc}){hint}") from None
    return arr


def _pread_contiguous(f, dsid, arr: np.ndarray) -> bool:
    """Fill ``arr`` (the dtype and shape of the dataset ``dsid`` of the open file ``f``) with one
    ``os.preadv`` of the dataset's bytes where HDF5 keeps them as they are in memory: a file of
    the default (sec2) driver, contiguous layout, no filter or external file, exactly
    ``arr.nbytes`` stored (a query table of 75 KB: ~0.02-0.06 ms against ~0.1-0.3 ms for HDF5's
    first read). False when any of that does not hold (the caller reads through HDF5). The
    caller checks what was read against the manifest's sha256 as for an HDF5 read."""
    h5py = _h5py()
    try:
        dcpl = dsid.get_create_plist()
        # f was opened by _open_read (a Store's file): its driver is that of _READ_FAPL (~50 us
        # less than asking the file for its access list)
        if (not _READ_FAPL or not _READ_FAPL[0][1] or dcpl.get_layout() != h5py.h5d.CONTIGUOUS
                or dcpl.get_nfilters() or dcpl.get_external_count()):
            return False
        off = dsid.get_offset()
        if off is None or dsid.get_storage_size() != arr.nbytes or not arr.flags.c_contiguous:
            return False
        from h5py._objects import phil

        with phil:    # h5py's lock: no close of the file (its descriptor) meanwhile
            return os.preadv(f.id.get_vfd_handle(), [arr.reshape(-1).view(np.uint8)], off) == arr.nbytes
    except (OSError, RuntimeError, ValueError, TypeError, AttributeError):
        return False


def open_store(path, *, format: str | None = None, format_version: int | None = None,
               robot_hash: str | None = None, rebuild_command: str | None = None,
               verify: bool = True, recheck: bool = False) -> Store:
    """Open a committed store read-only and check it.

    ``format``, ``format_version`` and ``robot_hash`` are what the caller expects (``None``: not
    checked). ``rebuild_command`` overrides the command stored in the file in error messages.
    ``verify=True`` recomputes every dataset's checksum now; with ``False`` each dataset is
    checked when it is read. Raises :class:`CorruptDatabase` (truncated, damaged, checksum
    mismatch) or :class:`StaleDatabase` (other format, version or robot hash).

    What this process has checked of a file is not checked again while the file is unchanged
    (its :func:`file_identity`: device, inode, size, mtime and ctime; a rebuild is a rename, a new
    inode, and an in-place write changes the times): the header as checked then, and the
    datasets whose checksum matched. ``recheck=True`` checks everything again (:func:`verify`).
    """
    f, attrs, manifest, deferred, checked = _open_checked(path, memo=not recheck)
    ok = False
    try:
        hint = _rebuild_hint(attrs, rebuild_command)
        if format is not None and attrs["format"] != format:
            raise StaleDatabase(f"{path} holds a {attrs['format']!r} store, expected {format!r}{hint}")
        if format_version is not None and int(attrs["format_version"]) != int(format_version):
            raise StaleDatabase(
                f"{path} has format version {attrs['format_version']} of {attrs['format']!r}; this cocoa-db reads "
                f"version {format_version}{hint}"
            )
        if robot_hash is not None and attrs["robot_hash"] != robot_hash:
            raise StaleDatabase(
                f"{path} was built for another robot model (robot hash {attrs['robot_hash']}, the loaded robot "
                f"has {robot_hash}): the kinematics, limits or geometry changed{hint}"
            )
        s = Store(Path(path), f, attrs, manifest, verified=False, checked=checked, deferred=deferred)
        if verify:
            s.verify(recheck=recheck)
        ok = True
        return s
    finally:
        if not ok:
            f.close()


def info(path) -> dict:
    """A summary of a store for ``cocoa-db info``: root attributes, datasets, file size.

    Checks the structure and header checksum (raises :class:`CorruptDatabase`), not the
    dataset checksums (use :func:`verify`).
    """
    f, attrs, manifest, deferred, _ = _open_checked(path)
    try:
        datasets = {}
        for name, m in manifest.items():
            ds = _check_layout(f, Path(path), name, m, attrs) if deferred else f[name]
            datasets[name] = {
                "shape": m["shape"], "dtype": np.dtype(m["dtype"]).name, "units": m["units"], "columns": m["columns"],
                "chunks": list(ds.chunks) if ds.chunks else None, "compression": ds.compression,
                "stored_bytes": int(ds.id.get_storage_size()), "sha256": m["sha256"],
            }
        out = {k: attrs[k] for k in ROOT_ATTRS}
        out["rebuild_command"] = attrs.get("rebuild_command", "")
        out["attrs"] = attrs["user_attrs"]
        out["datasets"] = datasets
        out["path"] = str(Path(path))
        out["file_bytes"] = os.path.getsize(path)
        return out
    finally:
        f.close()


def verify(path, *, format: str | None = None, format_version: int | None = None,
           robot_hash: str | None = None) -> dict:
    """Check everything :func:`open_store` checks, all dataset checksums included.

    Returns ``{"path", "format", "format_version", "datasets", "bytes_checked"}``; raises
    :class:`CorruptDatabase` or :class:`StaleDatabase`. Always reads the whole file, even one
    this process checked before (``recheck``: the disk is what is verified).
    """
    with open_store(path, format=format, format_version=format_version, robot_hash=robot_hash, verify=True,
                    recheck=True) as s:
        nbytes = sum(int(np.prod(m["shape"], dtype=np.int64)) * np.dtype(m["dtype"]).itemsize for m in s._manifest.values())
        return {"path": str(path), "format": s.format, "format_version": s.format_version,
                "robot_hash": s.robot_hash, "datasets": len(s.names()), "bytes_checked": int(nbytes)}


__all__ = ["ROOT_ATTRS", "StoreWriter", "Store", "RowReader", "create", "open_store", "info", "verify", "partial_path",
           "segments_dir", "check_free_space", "MIN_FREE_BYTES", "array_checksum", "file_identity", "forget_checked",
           "STABLE_NS"]

"""The HDF5 machinery every store shares: one file per database, checked on every open.

The formats themselves (name, version, file name, hash, reader) are the sibling modules of
:mod:`cocoa_db.stores`; docs/stores.md describes the layout.

A build writes ``PATH.partial`` through a :class:`StoreWriter` and renames it to ``PATH`` in
:meth:`StoreWriter.commit`, so a reader never sees a partial file. The partial records the
chunks already merged (and the length of every appended dataset at that moment), so a build
killed at any point, even by SIGKILL, continues with ``create(..., resume=True)`` and writes the
same datasets as a build never interrupted.

Root attributes (native HDF5 types, readable by any HDF5 tool):
``format`` (str, e.g. ``cocoa-db/reachability``), ``format_version`` (int), ``robot_hash`` (str),
``manipulator`` (str), ``config`` (JSON str), ``generator_version`` (str), ``created`` (ISO 8601
UTC), ``rebuild_command`` (str), ``user_attrs`` (JSON: what :meth:`StoreWriter.set_attr` set),
``datasets`` (JSON list of dataset names) and ``checksum`` (SHA-256 over all of the above and
every dataset's name, dtype, shape, units, columns and content checksum).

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
import hashlib
import json
import os
import sys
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
        self.h.update(np.require(block, requirements="C").tobytes())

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
# writing
# ----------------------------------------------------------------------------------------
class StoreWriter:
    """A store being built in ``PATH.partial``; :meth:`commit` renames it to ``PATH``.

    Use :func:`create`. As a context manager it closes the partial on any exit (an exception or
    Ctrl-C leaves a resumable partial); it never commits by itself.
    """

    def __init__(self, path: Path, f, header: dict, resumed: bool):
        self.path = Path(path)                #: the final path
        self.partial_path = partial_path(path)  #: where the build writes
        self._f = f
        self._header = header
        self.resumed = resumed                #: True if an existing partial was reopened
        self._closed = False

    # --- bookkeeping ---------------------------------------------------------------------
    def _state(self) -> dict:
        return json.loads(self._f[_INTERNAL].attrs["state"])

    def _set_state(self, state: dict) -> None:
        self._f[_INTERNAL].attrs["state"] = _canonical_json(state)

    def _require_open(self) -> None:
        if self._closed:
            raise DatabaseError(f"the store writer for {self.path} is closed")

    def done_chunks(self) -> set:
        """Ids of the chunks recorded as merged (all of them, after a resume)."""
        self._require_open()
        state = self._state()
        return set(int(i) for i in self._f[_INTERNAL]["done"][: state["n_done"]])

    # --- data ----------------------------------------------------------------------------
    def _create(self, name: str, arr: np.ndarray, units, columns, appendable: bool, text: bool = False):
        f = self._f
        kwargs = {}
        if appendable or (arr.size >= _COMPRESS_MIN and arr.ndim >= 1 and 0 not in arr.shape[1:]):
            row_bytes = max(1, int(np.prod(arr.shape[1:], dtype=np.int64)) * arr.dtype.itemsize)
            rows = max(1, _CHUNK_BYTES // row_bytes)
            if not appendable:
                rows = min(rows, arr.shape[0])
            kwargs = dict(chunks=(rows,) + arr.shape[1:], compression="gzip", compression_opts=4,
                          shuffle=True, fletcher32=True)
            if appendable:
                kwargs["maxshape"] = (None,) + arr.shape[1:]
        ds = f.create_dataset(name, data=arr, **kwargs)
        _write_dataset_attrs(ds, units, columns)
        if text:
            ds.attrs["encoding"] = "utf-8"
        return ds

    def write(self, name: str, array, *, units=None, columns=None) -> None:
        """Write (or replace) a whole dataset ``name`` (e.g. ``"density"`` or ``"classes/offsets"``)."""
        self._require_open()
        name = _check_name(name)
        text = np.asarray(array).dtype.kind == "U"
        arr = _prepare_array(name, array)
        units = _units_value(name, units)
        columns = _columns_value(name, columns, arr.shape)
        if name in self._f:
            if _appendable(self._f[name]) and name not in self._deleted():
                raise InvalidInput(f"dataset {name!r} is appended chunk by chunk; it cannot also be written whole")
            del self._f[name]
            state = self._state()
            if name in state.get("deleted", []):
                state["deleted"] = [n for n in state["deleted"] if n != name]
                state["lengths"].pop(name, None)
                self._set_state(state)
        self._create(name, arr, units, columns, appendable=False, text=text)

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
        if name not in self._f:
            if 0 in arr.shape[1:]:
                raise InvalidInput(f"append({name!r}): rows of shape {arr.shape[1:]} have no elements")
            self._create(name, arr, units, columns, appendable=True)
            return
        ds = self._f[name]
        if not _appendable(ds):
            raise InvalidInput(f"dataset {name!r} was written whole; it cannot be appended to")
        if ds.shape[1:] != arr.shape[1:] or ds.dtype != arr.dtype:
            raise InvalidInput(
                f"append({name!r}): rows of shape {arr.shape[1:]} and dtype {arr.dtype} do not match the dataset's "
                f"{ds.shape[1:]} {ds.dtype}"
            )
        if (units and units != _read_units(ds)) or (columns and columns != _read_columns(ds)):
            raise InvalidInput(f"append({name!r}): units/columns differ from those given when the dataset was created")
        n = ds.shape[0]
        if len(arr):
            ds.resize(n + len(arr), axis=0)
            ds[n:] = arr

    def mark_done(self, chunk_id: int) -> None:
        """Record chunk ``chunk_id`` as merged, with the lengths of all appended datasets, and flush."""
        self._require_open()
        chunk_id = check_int("chunk_id", chunk_id)
        state = self._state()
        lengths = dict(state["lengths"])
        for name in _walk_datasets(self._f):
            ds = self._f[name]
            if _appendable(ds):
                lengths[name] = int(ds.shape[0])
        done = self._f[_INTERNAL]["done"]
        k = state["n_done"]
        if done.shape[0] <= k:
            done.resize(k + 1, axis=0)
        done[k] = int(chunk_id)
        # one attribute write makes the chunk count and the lengths consistent together
        self._set_state(dict(state, n_done=k + 1, lengths=lengths))
        self._f.flush()

    def _deleted(self) -> set:
        return set(self._state().get("deleted", []))

    def read(self, name: str) -> np.ndarray:
        """Read back a dataset of the partial (e.g. to derive final datasets at the end)."""
        self._require_open()
        if name not in self._f or name in self._deleted():
            raise InvalidInput(f"dataset {name!r} is not in {self.partial_path}; it has {self.names()}")
        return self._f[name][()]

    def delete(self, name: str) -> None:
        """Leave the dataset ``name`` (a build's scratch data) out of the committed store.

        The partial keeps it until :meth:`commit` (which copies the rest into a fresh file), so a
        build killed after ``delete`` still resumes with its data; resuming forgets the deletion.
        """
        self._require_open()
        name = _check_name(name)
        if name not in self._f or name in self._deleted():
            raise InvalidInput(f"dataset {name!r} is not in {self.partial_path}")
        state = self._state()
        state["deleted"] = sorted(set(state.get("deleted", [])) | {name})
        self._set_state(state)

    def names(self) -> list:
        """Datasets written so far (and not deleted)."""
        self._require_open()
        gone = self._deleted()
        return [n for n in _walk_datasets(self._f) if n not in gone]

    def set_attr(self, key: str, value) -> None:
        """Set a root attribute ``key`` to a JSON-able value (readable as ``Store.attrs[key]``)."""
        self._require_open()
        if not isinstance(key, str) or not key or key in ROOT_ATTRS or key in (
                "rebuild_command", "user_attrs", "datasets", "checksum"):
            raise InvalidInput(f"set_attr: key must be a new non-empty str (not one of the reserved root attributes), got {key!r}")
        user = json.loads(self._f.attrs["user_attrs"])
        user[key] = _jsonable(f"set_attr({key!r})", value)
        self._f.attrs["user_attrs"] = _canonical_json(user)

    # --- finish --------------------------------------------------------------------------
    def commit(self) -> Path:
        """Checksum every dataset, drop the bookkeeping, and rename ``PATH.partial`` to ``PATH``.

        With deleted datasets the others are first copied into a fresh file (the partial stays
        intact until the final rename).
        """
        self._require_open()
        h5py = _h5py()
        deleted = self._deleted()
        if deleted:
            target = self.partial_path.with_name(self.partial_path.name + ".compact")
            f = h5py.File(target, "w")
            src = self._f
            for k, v in src.attrs.items():
                f.attrs[k] = v
            keep = [n for n in _walk_datasets(src) if n not in deleted]
            for name in keep:
                parent = name.rsplit("/", 1)[0] if "/" in name else ""
                if parent:
                    f.require_group(parent)
                src.copy(src[name], f[parent] if parent else f, name=name.rsplit("/", 1)[-1])
            src.close()
        else:
            target = self.partial_path
            f = self._f
        names = _walk_datasets(f)
        manifest = {}
        for name in names:
            ds = f[name]
            sha = _dataset_checksum(ds)
            ds.attrs["sha256"] = sha
            manifest[name] = _manifest_entry(ds, sha)
        f.attrs["datasets"] = _canonical_json(names)
        f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        root = {k: v for k, v in _decode_root(f.attrs).items() if k != "checksum"}
        f.attrs["checksum"] = _root_checksum(root, manifest)
        if _INTERNAL in f:
            del f[_INTERNAL]          # last: until here a kill leaves a resumable partial
        f.flush()
        f.close()
        self._closed = True
        os.replace(target, self.path)
        if deleted:
            self.partial_path.unlink(missing_ok=True)
        return self.path

    def close(self) -> None:
        """Close the partial file without committing (a later ``resume=True`` continues it)."""
        if not self._closed:
            try:
                self._f.flush()
            finally:
                self._f.close()
                self._closed = True

    abort = close

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def create(path, *, format: str, format_version: int, robot_hash: str, manipulator: str | None,
           config: dict, generator_version: str, rebuild_command: str = "", resume: bool = False) -> StoreWriter:
    """Start (or with ``resume=True`` continue) building the store ``path`` in ``path + '.partial'``.

    ``config`` is the generator's config as a dict (``dataclasses.asdict``). Resuming reopens a
    partial whose header (format, version, robot hash, manipulator, config, generator version)
    matches, drops rows appended after its last finished chunk and keeps its done chunks; a
    partial with another header raises :class:`StaleDatabase`; a partial too damaged to open
    is reported on stderr and the build starts over. Without ``resume`` any partial is replaced.
    """
    path = Path(path)
    header = _header(path, format, format_version, robot_hash, manipulator, config, generator_version)
    part = partial_path(path)
    if resume and part.exists():
        writer = _reopen_partial(path, part, header)
        if writer is not None:
            return writer
    return _new_partial(path, part, header, rebuild_command)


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


def _reopen_partial(path: Path, part: Path, header: dict) -> StoreWriter | None:
    """The writer of an existing partial with the same ``header``, its unfinished rows dropped;
    None (after a warning on stderr) when the partial is too damaged to continue."""
    h5py = _h5py()
    try:
        f = h5py.File(part, "r+")
    except OSError as exc:
        print(f"warning: {part} cannot be opened ({exc}); starting the build over", file=sys.stderr)
        return None
    try:
        got = {k: _decode_root(f.attrs).get(k) for k in header}
        if _INTERNAL not in f or "state" not in f[_INTERNAL].attrs:
            raise CorruptDatabase(f"{part} has no build bookkeeping")
        state = json.loads(f[_INTERNAL].attrs["state"])
        diff = [k for k in header if got[k] != header[k]]
        if diff:
            raise StaleDatabase(
                f"{part} was started with another {', '.join(diff)} "
                f"({'; '.join(f'{k}: {got[k]!r} != {header[k]!r}' for k in diff)}); "
                "run the build without --resume to start over"
            )
        # a final phase that was cut short runs again: forget its deletions
        if state.get("deleted"):
            state["deleted"] = []
            f[_INTERNAL].attrs["state"] = _canonical_json(state)
        # rows appended after the last finished chunk are discarded
        for name in _walk_datasets(f):
            ds = f[name]
            if _appendable(ds):
                n = state["lengths"].get(name)
                if n is None:
                    del f[name]
                elif ds.shape[0] != n:
                    ds.resize(n, axis=0)
        f.flush()
        return StoreWriter(path, f, header, resumed=True)
    except StaleDatabase:
        f.close()
        raise
    except (CorruptDatabase, OSError, KeyError, ValueError) as exc:
        f.close()
        print(f"warning: {part} is damaged ({exc}); starting the build over", file=sys.stderr)
        return None


def _new_partial(path: Path, part: Path, header: dict, rebuild_command: str) -> StoreWriter:
    """A fresh ``PATH.partial`` (replacing any) with ``header`` and empty bookkeeping."""
    f = _h5py().File(part, "w")
    for k, v in header.items():
        f.attrs[k] = v
    f.attrs["rebuild_command"] = str(rebuild_command)
    f.attrs["user_attrs"] = "{}"
    f.attrs["created"] = ""
    g = f.create_group(_INTERNAL)
    g.create_dataset("done", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(4096,))
    g.attrs["state"] = _canonical_json({"n_done": 0, "lengths": {}})
    f.flush()
    return StoreWriter(path, f, header, resumed=False)


# ----------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------
class Store:
    """A committed store opened read-only; use :func:`open_store`.

    ``attrs`` holds every root attribute (``config`` and the :meth:`StoreWriter.set_attr`
    values decoded from JSON, the latter also at top level); ``s[name]`` reads a whole dataset.
    """

    def __init__(self, path: Path, f, attrs: dict, manifest: dict, verified: bool):
        self.path = Path(path)
        self._f = f
        self.attrs = attrs                   #: dict of root attributes (decoded)
        self.config = attrs["config"]        #: dict: the generator config
        self._manifest = manifest
        self._verified = verified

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
        ds = self._f[name]
        try:
            arr = ds[()]
        except (OSError, RuntimeError, ValueError) as exc:
            raise self._corrupt(name, f"cannot be read ({exc})") from None
        arr = np.asarray(arr)
        if not self._verified:
            if array_checksum(arr) != self._manifest[name]["sha256"]:
                raise self._corrupt(name, "fails its checksum")
        if arr.dtype.kind == "S" and _attr_str(ds.attrs.get("encoding", "")) == "utf-8":
            arr = np.char.decode(arr, "utf-8")
        return arr

    def dataset_attrs(self, name) -> dict:
        """``units``, ``columns``, ``shape``, ``dtype``, ``sha256`` of a dataset."""
        if name not in self._manifest:
            raise InvalidInput(f"dataset {name!r} is not in {self.path}; it has {self.names()}")
        m = self._manifest[name]
        return {"units": m["units"], "columns": list(m["columns"]), "shape": tuple(m["shape"]),
                "dtype": m["dtype"], "sha256": m["sha256"]}

    def verify(self) -> None:
        """Recompute every dataset's checksum (raises :class:`CorruptDatabase`)."""
        for name in self.names():
            try:
                sha = _dataset_checksum(self._f[name])
            except (OSError, RuntimeError, ValueError) as exc:
                raise self._corrupt(name, f"cannot be read ({exc})") from None
            if sha != self._manifest[name]["sha256"]:
                raise self._corrupt(name, "fails its checksum")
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


def _rebuild_hint(attrs: dict, rebuild_command: str | None) -> str:
    cmd = rebuild_command or attrs.get("rebuild_command") or ""
    return f"; rebuild with: {cmd}" if cmd else "; rebuild it"


def _open_checked(path):
    """Open ``path`` read-only and check its structure and header checksum.

    Returns ``(h5py.File, attrs, manifest)``; raises :class:`CorruptDatabase`.
    """
    h5py = _h5py()
    path = Path(path)
    if not path.exists():
        part = partial_path(path)
        if part.exists():
            raise DatabaseError(f"{path} does not exist; {part} is an unfinished build: continue it with --resume")
        raise DatabaseError(f"{path} does not exist")
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as exc:
        raise CorruptDatabase(f"{path} cannot be opened as HDF5 (truncated or damaged: {exc}); rebuild it") from None
    ok = False
    try:
        try:
            raw = _decode_root(f.attrs)
        except (OSError, RuntimeError, ValueError, TypeError) as exc:
            raise CorruptDatabase(f"{path}: root attributes cannot be read ({exc}); rebuild it") from None
        missing = [k for k in ROOT_ATTRS + ("datasets", "checksum", "user_attrs") if k not in raw]
        if missing:
            raise CorruptDatabase(
                f"{path} is not a complete cocoa-db store: root attributes {missing} are missing"
                + _rebuild_hint(raw, None)
            )
        try:
            names = json.loads(raw["datasets"])
            config = json.loads(raw["config"])
            user = json.loads(raw["user_attrs"])
        except (TypeError, ValueError) as exc:
            raise CorruptDatabase(f"{path}: a JSON root attribute cannot be parsed ({exc})" + _rebuild_hint(raw, None)) from None
        manifest = {}
        try:
            present = set(_walk_datasets(f))
            for name in names:
                if name not in present:
                    raise CorruptDatabase(f"{path}: dataset {name!r} is missing" + _rebuild_hint(raw, None))
                ds = f[name]
                manifest[name] = _manifest_entry(ds, _attr_str(ds.attrs.get("sha256", "")))
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise CorruptDatabase(f"{path}: the file structure cannot be read ({exc})" + _rebuild_hint(raw, None)) from None
        root = {k: v for k, v in raw.items() if k != "checksum"}
        if _root_checksum(root, manifest) != raw["checksum"]:
            raise CorruptDatabase(
                f"{path}: attributes or dataset layout fail the store checksum (the file was modified or damaged)"
                + _rebuild_hint(raw, None)
            )
        attrs = dict(raw)
        attrs["datasets"] = names
        attrs["config"] = config
        attrs["user_attrs"] = user
        for k, v in user.items():
            attrs.setdefault(k, v)
        ok = True
        return f, attrs, manifest
    finally:
        if not ok:
            f.close()


def open_store(path, *, format: str | None = None, format_version: int | None = None,
               robot_hash: str | None = None, rebuild_command: str | None = None,
               verify: bool = True) -> Store:
    """Open a committed store read-only and check it.

    ``format``, ``format_version`` and ``robot_hash`` are what the caller expects (``None``: not
    checked). ``rebuild_command`` overrides the command stored in the file in error messages.
    ``verify=True`` recomputes every dataset's checksum now; with ``False`` each dataset is
    checked when it is read. Raises :class:`CorruptDatabase` (truncated, damaged, checksum
    mismatch) or :class:`StaleDatabase` (other format, version or robot hash).
    """
    f, attrs, manifest = _open_checked(path)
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
        s = Store(Path(path), f, attrs, manifest, verified=False)
        if verify:
            s.verify()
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
    f, attrs, manifest = _open_checked(path)
    try:
        datasets = {}
        for name, m in manifest.items():
            ds = f[name]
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
    :class:`CorruptDatabase` or :class:`StaleDatabase`.
    """
    with open_store(path, format=format, format_version=format_version, robot_hash=robot_hash, verify=True) as s:
        nbytes = sum(int(np.prod(m["shape"], dtype=np.int64)) * np.dtype(m["dtype"]).itemsize for m in s._manifest.values())
        return {"path": str(path), "format": s.format, "format_version": s.format_version,
                "robot_hash": s.robot_hash, "datasets": len(s.names()), "bytes_checked": int(nbytes)}


__all__ = ["ROOT_ATTRS", "StoreWriter", "Store", "create", "open_store", "info", "verify", "partial_path",
           "array_checksum"]

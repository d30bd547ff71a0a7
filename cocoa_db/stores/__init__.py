"""Every database format of cocoa-db: one module per database, and the HDF5 machinery they share.

* :mod:`~cocoa_db.stores.hdf5` (re-exported here): :func:`create` / :class:`StoreWriter` to
  build a store through ``PATH.partial``, :func:`open_store` / :class:`Store` to read one back
  checked, :func:`info`, :func:`verify`, :func:`partial_path` and :func:`segments_dir` (where a
  build lives until its commit), :func:`check_free_space`, :func:`array_checksum`.
* :mod:`~cocoa_db.stores.ik`, :mod:`~cocoa_db.stores.reachability`,
  :mod:`~cocoa_db.stores.inverse_reachability`, :mod:`~cocoa_db.stores.grasp`,
  :mod:`~cocoa_db.stores.roadmap`: each holds its
  ``FORMAT`` and ``FORMAT_VERSION``, ``path(db_dir, ...)`` (the only place its file name is
  spelled), the hash it is checked against, ``expected_hash(robot, manipulator, config)``,
  ``rebuild_command(...)`` and the typed reader ``open(path, ...) -> table``.

The generators write through these modules and the query layer reads through them; see
docs/stores.md.
"""

from cocoa_db.stores.hdf5 import (
    ROOT_ATTRS, Store, StoreWriter, array_checksum, check_free_space, create, info, open_store, partial_path,
    segments_dir, verify,
)
from cocoa_db.stores import grasp, ik, inverse_reachability, reachability, roadmap

#: format name -> its module (``cocoa-db verify --robot`` finds ``expected_hash`` there)
FORMATS = {m.FORMAT: m for m in (ik, reachability, inverse_reachability, grasp, roadmap)}

__all__ = ["ROOT_ATTRS", "Store", "StoreWriter", "array_checksum", "check_free_space", "create", "info", "open_store",
           "partial_path", "segments_dir", "verify", "FORMATS", "ik", "reachability", "inverse_reachability", "grasp",
           "roadmap"]

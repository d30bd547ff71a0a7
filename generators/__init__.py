"""The database generators, one module per database, all of one shape.

Each module has a frozen config dataclass, ``plan`` (the chunks), ``work`` (one chunk, in the
workers), ``merge`` (one chunk's arrays into the store, in the driver), ``path(...)`` (the
store's file, from :mod:`cocoa_db.stores`) and ``build(config, out, ...) -> BuildReport``.
:func:`cocoa_db.generators.missing.build_missing` builds the small databases a caller lacks.
The roadmap (:mod:`cocoa_db.generators.roadmap`) is scene-independent: one per arm serves every scene.
"""

from cocoa_db.generators.report import BuildReport

__all__ = ["BuildReport"]

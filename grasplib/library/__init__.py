"""The on-disk grasp library: immutable HDF5 segments + an atomically replaced JSON manifest.

>>> lib = Library.create("mylib")                       # doctest: +SKIP
>>> with lib.writer() as w:                             # doctest: +SKIP
...     hid, _ = w.add_hand(hand_record)
>>> snap = lib.snapshot(); snap.grasps                  # doctest: +SKIP

See docs/architecture.md (the contract) and docs/schema.md (the file format).
"""
from .schema import SCHEMA_VERSION
from .snapshot import IndexArtifact, Snapshot
from .store import Library
from .validate import Problem, validate_library
from .writer import Writer

__all__ = ["Library", "Snapshot", "Writer", "IndexArtifact", "SCHEMA_VERSION", "Problem", "validate_library"]

"""Formats grasp researchers exchange, out of a library and back in.

- :mod:`.table`: the grasp table as Parquet (``grasps.parquet`` + ``objects.parquet`` + ``hands.parquet``),
  a catalogue with joint angles, wrist pose, contacts, quality, provenance, grasp type, object family and
  size; read back to records losslessly.
- :mod:`.acronym`: one HDF5 per object in ACRONYM's layout (``object/{file,scale,mass,com,inertia}``,
  ``grasps/transforms (N, 4, 4)``, ``grasps/qualities/...``) plus a ``grasplib/`` group holding what ACRONYM
  cannot (joint angles, contacts, the mesh, the hand), so it reads back losslessly too.
- :mod:`.query_table`: a query result as Parquet, one row per candidate.
- :mod:`.quality`: Q of stored grasps under a task (the column both formats carry).

docs/formats.md documents every column and dataset.
"""
from __future__ import annotations

from .labels import parse_labels

__all__ = ["parse_labels"]

"""Exported grasps back into a library: a Parquet export folder or ACRONYM-layout files.

Everything is read and checked (ids, references, every record's validation against its hand) before one
writer commit, so a bad file leaves the library as it was. Records keep their content ids: re-ingesting an
export into the library it came from adds nothing.
"""
from __future__ import annotations

import logging
from pathlib import Path

from ..errors import RecordError

log = logging.getLogger(__name__)

__all__ = ["ingest_exported", "read_exported"]


def read_exported(parquet=None, acronym=()) -> tuple[list, list, list]:
    """(hands, objects, grasps) from a Parquet export folder and/or ACRONYM-layout files (deduplicated)."""
    from .acronym import read_acronym
    from .table import read_library_parquet

    hands, objects, grasps = {}, {}, {}
    parts = []
    if parquet is not None:
        parts.append(read_library_parquet(parquet))
    for f in acronym:
        h, o, g = read_acronym(f)
        parts.append((h, [o], g))
    for h, o, g in parts:
        hands.update((r.id, r) for r in h)
        objects.update((r.id, r) for r in o)
        grasps.update((r.id, r) for r in g)
    return list(hands.values()), list(objects.values()), list(grasps.values())


def ingest_exported(library, parquet=None, acronym=(), dry_run: bool = False) -> dict:
    """Add the records of exported files to ``library`` (created if missing) in one commit.

    Returns ``{"hands": (added, total), "objects": (added, total), "grasps": (added, total)}``.

    Raises
    ------
    ExportError / RecordError (naming the file or record) before anything is written.
    """
    from ..hand import HandModel
    from ..library import Library

    hands, objects, grasps = read_exported(parquet, acronym)
    models = {h.id: HandModel.from_definition(h.definition, source=f"exported hand {h.id}") for h in hands}
    obj_ids = {o.id for o in objects}
    for h in hands:
        h.validate()
    for o in objects:
        o.validate()
    for g in grasps:
        if g.hand_id not in models or g.object_id not in obj_ids:
            raise RecordError("grasp refers to a hand or object the export does not hold", record=g.id)
        g.validate(models[g.hand_id].n_dof, models[g.hand_id].n_sites)
    counts = {"hands": [0, len(hands)], "objects": [0, len(objects)], "grasps": [0, len(grasps)]}
    if dry_run:
        return {k: tuple(v) for k, v in counts.items()}
    p = Path(library)
    lib = Library.open(p) if p.is_dir() and any(p.iterdir()) else Library.create(p, exist_ok=True)
    with lib.writer() as w:
        for kind, recs, add in (("hands", hands, w.add_hand), ("objects", objects, w.add_object),
                                ("grasps", grasps, w.add_grasp)):
            for r in recs:
                _, added = add(r)
                counts[kind][0] += int(added)
    log.info("ingested exported records into %s: %s", library, counts)
    return {k: tuple(v) for k, v in counts.items()}

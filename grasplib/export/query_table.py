"""A query result as Parquet: one row per candidate (kept ones by rank, then the ones task pruning dropped).

Columns are the fields of :class:`grasplib.query.results.Candidate` (as in ``candidates.json``): numbers as
numbers (NaN as null, as in the JSON), ``transform``/``wrist_pose`` as 16 floats row-major, angle and alpha
vectors and contact points as float lists, site names as string lists, and the nested ``pruned``,
``tendons``, ``contact_forces`` and ``notes`` as JSON text; ``status`` says ``kept`` or ``dropped``. The
query's ``meta`` (mesh, task, params and their hash, seed, timings) and ``reason`` are the schema metadata.
:func:`read_query_parquet` gives back exactly the dicts ``Candidate.to_dict()`` wrote.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .table import ExportError, _write_parquet_atomic

__all__ = ["FORMAT", "read_query_parquet", "write_query_parquet"]

FORMAT = "grasplib-query-table"
VERSION = 1
_JSON = ("pruned", "tendons", "contact_forces", "notes", "check")
_MATRIX = ("transform", "wrist_pose")


def _row(d: dict, status: str) -> dict:
    r = {"status": status}
    for k, v in d.items():
        if k in _JSON:
            r[k] = json.dumps(v, sort_keys=True)
        elif k in _MATRIX:
            r[k] = np.asarray(v, np.float64).reshape(-1).tolist()
        else:
            r[k] = v
    return r


def write_query_parquet(result, path) -> str:
    """Write a :class:`~grasplib.query.results.QueryResult`, or its ``to_dict()`` as ``candidates.json`` holds
    it, to ``path`` (Parquet); returns the path."""
    import pyarrow as pa

    if isinstance(result, dict):
        if result.get("format") != "grasplib-query":
            raise ExportError(f"not a grasplib query result (format={result.get('format')!r})", path=str(path))
        kept, dropped = result.get("candidates", []), result.get("dropped", [])
        meta, reason = result.get("meta", {}), result.get("reason", "")
    else:
        kept = [c.to_dict() for c in result.candidates]
        dropped = [c.to_dict() for c in result.dropped]
        meta, reason = result.meta, result.reason
    rows = [_row(c, "kept") for c in kept] + [_row(c, "dropped") for c in dropped]
    f64, s = pa.float64(), pa.string()
    types = {"status": s, "rank": pa.int64(), "grasp_id": s, "object_id": s, "object_name": s,
             "source_region": s, "retrieval_rank": pa.int64(), "Ew": f64, "transform": pa.list_(f64, 16),
             "wrist_pose": pa.list_(f64, 16), "joint_angles": pa.list_(f64), "captured_angles": pa.list_(f64),
             "cluster": pa.int64(), "cluster_size": pa.int64(), "n_alignments": pa.int64(),
             "contact_sites": pa.list_(s), "contact_points": pa.list_(pa.list_(f64, 3)),
             "contact_normals": pa.list_(pa.list_(f64, 3)), "pose_contacts_reached": pa.list_(s),
             "pose_contacts_missed": pa.list_(s), "max_penetration": f64, "ik_iterations": pa.int64(),
             "ik_residual_start": f64, "ik_residual_end": f64, "Q": f64, "alphas": pa.list_(f64),
             "binding": pa.int64(), "pruned": s, "dropped": s, "notes": s, "tendons": s, "contact_forces": s,
             "dropped_at": s, "failed_check": s, "check": s, "wrist_shift": f64, "finger_state": pa.list_(s),
             "Q_unbounded": pa.bool_(), "Q_rank": f64, "underhand": pa.bool_()}
    from dataclasses import fields

    from ..query.results import Candidate

    names = ["status"] + [f.name for f in fields(Candidate)]
    missing = [n for n in names if n not in types]
    if missing:  # a Candidate field this writer does not know: fail loudly rather than drop it
        raise ExportError(f"query table writer does not know Candidate field(s) {missing}", path=str(path))
    table = pa.table({n: pa.array([r[n] for r in rows], type=types[n]) for n in names})
    meta = {"format": FORMAT, "version": str(VERSION),
            "meta_json": json.dumps(meta, sort_keys=True, default=_json_default), "reason": reason}
    table = table.replace_schema_metadata(meta)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_parquet_atomic(table, path)
    return str(path)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def read_query_parquet(path) -> dict:
    """``{"meta": dict, "reason": str, "candidates": [dict], "dropped": [dict]}`` as ``candidates.json`` has
    them (``Candidate.to_dict()``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as e:
        raise ExportError(f"not a readable Parquet file: {e}", path=str(path)) from None
    md = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    if md.get("format") != FORMAT:
        raise ExportError(f"not a {FORMAT} table (format={md.get('format')!r})", path=str(path))
    out = {"meta": json.loads(md["meta_json"]), "reason": md.get("reason", ""), "candidates": [], "dropped": []}
    for r in t.to_pylist():
        status = r.pop("status")
        for k in _JSON:
            r[k] = json.loads(r[k])
        for k in _MATRIX:
            r[k] = np.asarray(r[k], np.float64).reshape(4, 4).tolist()
        out["candidates" if status == "kept" else "dropped"].append(r)
    return out

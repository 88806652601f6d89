"""The grasp table as Parquet, and back.

``write_library_parquet(snapshot, out_dir)`` writes three files (columns in docs/formats.md):

- ``grasps.parquet``: one row per grasp: ids, hand, object, region, wrist pose (4×4 row-major, plus position
  and ``[w, x, y, z]`` quaternion), joint angles (a list in the hand's DOF order, plus one ``q_<dof>`` column
  per DOF name for browsing; NaN where a grasp's hand lacks that DOF), contacts (sites by index and name,
  points, normals), the alignment triangle, Q under a task, provenance, and the catalogue columns
  ``grasp_type``, ``object_family``, ``object_size`` parsed from ``type:``/``family:``/``size:`` labels with
  the object's bounding-box extents;
- ``objects.parquet``: meshes (metres), masses, units, sources, warnings and region masks;
- ``hands.parquet``: the hand definitions (JSON).

Together they hold every field of every record, so :func:`read_library_parquet` rebuilds records whose
content ids equal the ones written (checked on reading). Floats are float64 throughout: no rounding.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from ..errors import GrasplibError, RecordError
from ..records import WHOLE, GraspRecord, HandRecord, ObjectRecord, Provenance
from .labels import parse_labels

log = logging.getLogger(__name__)

__all__ = ["FORMAT", "ExportError", "grasp_catalogue", "read_library_parquet", "write_library_parquet"]

FORMAT = "grasplib-grasp-table"
VERSION = 1
FILES = ("grasps.parquet", "objects.parquet", "hands.parquet")


class ExportError(GrasplibError):
    """An exported file cannot be written or read back (names the file and the row)."""


def _hand_dofs(snapshot) -> dict:
    out = {}
    for hid, rec in snapshot.hands.items():
        out[hid] = [d["name"] for d in rec.definition.get("dofs", [])]
    return out


def _hand_sites(snapshot) -> dict:
    return {hid: [s["name"] for s in rec.definition.get("sites", [])] for hid, rec in snapshot.hands.items()}


def grasp_catalogue(snapshot, qualities: dict | None = None, task: str = "hold"):
    """pyarrow Table of the grasp rows (the ``grasps.parquet`` content).

    Parameters
    ----------
    snapshot : library snapshot
    qualities : ``{grasp id: Q}`` (see :func:`grasplib.export.quality.grasp_qualities`); None = NaN column
    task : the task name the qualities are for (names the column ``quality_<task>``)
    """
    import pyarrow as pa

    from ..geometry import matrix_to_quat

    dofs = _hand_dofs(snapshot)
    site_names = _hand_sites(snapshot)
    all_dofs = list(dict.fromkeys(n for hid in snapshot.hand_ids for n in dofs[hid]))
    extents = {}
    for oid, o in snapshot.objects.items():
        v = np.asarray(o.vertices, np.float64)
        extents[oid] = np.sort(v.max(axis=0) - v.min(axis=0))[::-1].tolist()
    cols: dict[str, list] = {k: [] for k in (
        "grasp_id", "hand_id", "hand_name", "object_id", "object_name", "region", "n_dof", "joint_names",
        "joint_angles", "wrist_pose", "wrist_position", "wrist_quaternion", "n_contacts", "contact_sites",
        "contact_site_names", "contact_points", "contact_normals", "triangle", f"quality_{task}", "grasp_type",
        "object_family", "object_size", "object_extents", "object_mass", "source_file", "capture_system",
        "subject", "date", "frame", "labels")}
    wide = {n: [] for n in all_dofs}
    for gid in snapshot.grasp_ids:
        g = snapshot.grasps[gid]
        o = snapshot.objects[g.object_id]
        names = dofs[g.hand_id]
        q = np.asarray(g.joint_angles, np.float64)
        W = np.asarray(g.wrist_pose, np.float64)
        p = g.provenance
        lab = parse_labels(p.labels)
        sites = np.asarray(g.contact_sites, np.int32)
        row = {
            "grasp_id": gid, "hand_id": g.hand_id, "hand_name": snapshot.hands[g.hand_id].name,
            "object_id": g.object_id, "object_name": o.name, "region": g.region, "n_dof": len(q),
            "joint_names": names, "joint_angles": q.tolist(), "wrist_pose": W.reshape(-1).tolist(),
            "wrist_position": W[:3, 3].tolist(), "wrist_quaternion": matrix_to_quat(W[:3, :3]).tolist(),
            "n_contacts": len(sites), "contact_sites": sites.tolist(),
            "contact_site_names": [site_names[g.hand_id][i] for i in sites],
            "contact_points": np.asarray(g.contact_points, np.float64).tolist(),
            "contact_normals": np.asarray(g.contact_normals, np.float64).tolist(),
            "triangle": np.asarray(g.triangle, np.int32).tolist(),
            f"quality_{task}": float("nan") if qualities is None else float(qualities.get(gid, float("nan"))),
            **lab, "object_extents": extents[g.object_id], "object_mass": float(o.mass),
            "source_file": p.source_file, "capture_system": p.capture_system, "subject": p.subject,
            "date": p.date, "frame": int(p.frame), "labels": list(p.labels)}
        for k, v in row.items():
            cols[k].append(v)
        by_name = dict(zip(names, q.tolist()))
        for n in all_dofs:
            wide[n].append(by_name.get(n, float("nan")))
    f64, i32, s = pa.float64(), pa.int32(), pa.string()
    types = {
        "n_dof": i32, "joint_names": pa.list_(s), "joint_angles": pa.list_(f64),
        "wrist_pose": pa.list_(f64, 16), "wrist_position": pa.list_(f64, 3), "wrist_quaternion": pa.list_(f64, 4),
        "n_contacts": i32, "contact_sites": pa.list_(i32), "contact_site_names": pa.list_(s),
        "contact_points": pa.list_(pa.list_(f64, 3)), "contact_normals": pa.list_(pa.list_(f64, 3)),
        "triangle": pa.list_(i32, 3), f"quality_{task}": f64, "object_size": f64,
        "object_extents": pa.list_(f64, 3), "object_mass": f64, "frame": pa.int64(), "labels": pa.list_(s)}
    arrays = {k: pa.array(v, type=types.get(k, s)) for k, v in cols.items()}
    for n in all_dofs:
        arrays[f"q_{n}"] = pa.array(wide[n], type=f64)
    meta = {"format": FORMAT, "version": str(VERSION), "snapshot": snapshot.id, "quality_task": task,
            "units": "metres, radians, kilograms; wrist_pose: hand frame in the object frame, row-major 4x4"}
    return pa.table(arrays).replace_schema_metadata({k: str(v) for k, v in meta.items()})


def _objects_table(snapshot):
    import pyarrow as pa

    f64 = pa.float64()
    rows = {k: [] for k in ("object_id", "name", "vertices", "faces", "mass", "source", "units", "warnings",
                            "region_names", "region_masks")}
    for oid, o in snapshot.objects.items():
        rows["object_id"].append(oid)
        rows["name"].append(o.name)
        rows["vertices"].append(np.asarray(o.vertices, np.float64).tolist())
        rows["faces"].append(np.asarray(o.faces, np.int64).tolist())
        rows["mass"].append(float(o.mass))
        rows["source"].append(o.source)
        rows["units"].append(o.units)
        rows["warnings"].append(list(o.warnings))
        rows["region_names"].append(list(o.regions))
        rows["region_masks"].append([np.asarray(m, bool).tolist() for m in o.regions.values()])
    types = {"vertices": pa.list_(pa.list_(f64, 3)), "faces": pa.list_(pa.list_(pa.int64(), 3)), "mass": f64,
             "warnings": pa.list_(pa.string()), "region_names": pa.list_(pa.string()),
             "region_masks": pa.list_(pa.list_(pa.bool_()))}
    t = pa.table({k: pa.array(v, type=types.get(k, pa.string())) for k, v in rows.items()})
    return t.replace_schema_metadata({"format": FORMAT + "-objects", "version": str(VERSION)})


def _hands_table(snapshot):
    import pyarrow as pa

    rows = {"hand_id": [], "name": [], "n_dof": [], "dof_names": [], "definition_json": []}
    for hid, h in snapshot.hands.items():
        rows["hand_id"].append(hid)
        rows["name"].append(h.name)
        names = [d["name"] for d in h.definition.get("dofs", [])]
        rows["n_dof"].append(len(names))
        rows["dof_names"].append(names)
        rows["definition_json"].append(json.dumps(h.definition, sort_keys=True))
    types = {"n_dof": pa.int32(), "dof_names": pa.list_(pa.string())}
    t = pa.table({k: pa.array(v, type=types.get(k, pa.string())) for k, v in rows.items()})
    return t.replace_schema_metadata({"format": FORMAT + "-hands", "version": str(VERSION)})


def _write_parquet_atomic(table, path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_library_parquet(snapshot, out_dir, qualities: dict | None = None, task: str = "hold") -> list[str]:
    """Write ``grasps.parquet``, ``objects.parquet`` and ``hands.parquet`` into ``out_dir``; returns paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = (grasp_catalogue(snapshot, qualities, task), _objects_table(snapshot), _hands_table(snapshot))
    paths = []
    for name, t in zip(FILES, tables):
        _write_parquet_atomic(t, out / name)
        paths.append(str(out / name))
    log.info("wrote %d grasps, %d objects, %d hands to %s", len(snapshot.grasp_ids), len(snapshot.objects),
             len(snapshot.hands), out)
    return paths


def _read(path: Path, kind: str):
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise ExportError(f"missing {path.name} (a grasplib Parquet export has {', '.join(FILES)})", path=path)
    try:
        t = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as e:
        raise ExportError(f"not a readable Parquet file: {e}", path=path) from None
    meta = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    want = FORMAT + ("" if kind == "grasps" else f"-{kind}")
    if meta.get("format") != want:
        raise ExportError(f"not a {want} table (format={meta.get('format')!r})", path=path)
    if int(meta.get("version", "0")) > VERSION:
        raise ExportError(f"written by a newer grasplib (version {meta['version']} > {VERSION})", path=path)
    return t.to_pydict()


def read_library_parquet(folder) -> tuple[list, list, list]:
    """(hands, objects, grasps) records from a :func:`write_library_parquet` folder (ids verified).

    Raises
    ------
    ExportError
        a file is missing or not such a table, or a row's content does not give the id it was written with.
    """
    folder = Path(folder)
    h = _read(folder / "hands.parquet", "hands")
    o = _read(folder / "objects.parquet", "objects")
    g = _read(folder / "grasps.parquet", "grasps")
    hands = [HandRecord(name=n, definition=json.loads(d)) for n, d in zip(h["name"], h["definition_json"])]
    for rec, hid in zip(hands, h["hand_id"]):
        if rec.id != hid:
            raise ExportError(f"hand {hid}: definition does not give its id (got {rec.id})",
                              path=folder / "hands.parquet")
    objects = []
    for k, oid in enumerate(o["object_id"]):
        regions = {n: np.asarray(m, bool) for n, m in zip(o["region_names"][k], o["region_masks"][k])}
        rec = ObjectRecord(name=o["name"][k], vertices=np.asarray(o["vertices"][k], np.float64).reshape(-1, 3),
                           faces=np.asarray(o["faces"][k], np.int64).reshape(-1, 3), mass=float(o["mass"][k]),
                           source=o["source"][k], units=o["units"][k], regions=regions,
                           warnings=tuple(o["warnings"][k]))
        if rec.id != oid:
            raise ExportError(f"object {oid}: mesh does not give its id (got {rec.id})",
                              path=folder / "objects.parquet")
        objects.append(rec)
    grasps = [_grasp_from_row(g, k, folder / "grasps.parquet") for k in range(len(g["grasp_id"]))]
    return hands, objects, grasps


def _grasp_from_row(g: dict, k: int, path) -> GraspRecord:
    prov = Provenance(source_file=g["source_file"][k], capture_system=g["capture_system"][k],
                      subject=g["subject"][k], date=g["date"][k], frame=int(g["frame"][k]),
                      labels=tuple(g["labels"][k]))
    try:
        rec = GraspRecord(
            hand_id=g["hand_id"][k], object_id=g["object_id"][k],
            joint_angles=np.asarray(g["joint_angles"][k], np.float64),
            wrist_pose=np.asarray(g["wrist_pose"][k], np.float64).reshape(4, 4),
            contact_sites=np.asarray(g["contact_sites"][k], np.int32),
            contact_points=np.asarray(g["contact_points"][k], np.float64).reshape(-1, 3),
            contact_normals=np.asarray(g["contact_normals"][k], np.float64).reshape(-1, 3),
            triangle=np.asarray(g["triangle"][k], np.int32), region=g["region"][k] or WHOLE, provenance=prov)
    except (TypeError, ValueError) as e:
        raise ExportError(f"row {k}: malformed grasp ({e})", path=path, record=g["grasp_id"][k]) from None
    if rec.id != g["grasp_id"][k]:
        raise RecordError(f"row {k}: content does not give its id {g['grasp_id'][k]} (got {rec.id}): the row "
                          f"was edited or written lossily", path=str(path), record=g["grasp_id"][k])
    return rec

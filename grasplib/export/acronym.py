"""One HDF5 per object in ACRONYM's layout (Eppner, Mousavian & Fox 2021), and back.

ACRONYM's readers find what they expect::

    object/file      str      the mesh file the object came from
    object/scale     float    1.0 (grasplib meshes are metres already)
    object/mass      float    kg (NaN when unknown)
    object/com       (3,)     centre of mass, m (uniform density)
    object/inertia   (3, 3)   kg m^2 about the centre of mass, uniform density (NaN when the mesh is open
                              or the mass unknown)
    object/volume    float    m^3 (NaN when open);  object/density  float  kg/m^3
    grasps/transforms (N, 4, 4)           the hand (wrist) frame in the object frame, as ACRONYM's gripper
    grasps/qualities/grasplib/Q_<task> (N,)  tendon-driven quality Q (NaN where not computed)

A hand grasp has more than a gripper pose, so a ``grasplib/`` group keeps the rest (datasets, no
attributes): ``format``, ``version``, per grasp ``grasp_ids``, ``hand_ids``, ``regions``, ``provenance_json``,
ragged ``joint_offsets``/``joint_angles``, ``contact_offsets``/``contact_sites``/``contact_points``/
``contact_normals``, ``triangles (N, 3)``; the object's ``object_id``, ``name``, ``units``, ``source``,
``warnings``, ``vertices``, ``faces``, ``region_names``, ``region_masks (R, F)``; the hands' ``hands/ids``
and ``hands/definitions_json``. :func:`read_acronym` rebuilds records whose ids equal those written.
"""
from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

import numpy as np

from ..records import WHOLE, GraspRecord, HandRecord, ObjectRecord, Provenance
from .table import ExportError

log = logging.getLogger(__name__)

__all__ = ["FORMAT", "read_acronym", "write_acronym", "write_acronym_library"]

FORMAT = "grasplib-acronym"
VERSION = 1


def _mass_properties(o):
    """(com (3,), inertia (3, 3), volume, density) of an object record, uniform density."""
    from ..mesh import centre_of_mass, mesh_from_record

    mesh = mesh_from_record(o)
    com = centre_of_mass(mesh)
    vol = float(mesh.volume) if mesh.is_watertight else float("nan")
    if mesh.is_watertight and abs(vol) > 0 and np.isfinite(o.mass):
        density = float(o.mass) / abs(vol)
        # trimesh's moment_inertia is for unit density about the centre of mass
        inertia = np.asarray(mesh.moment_inertia, np.float64) * density * np.sign(vol)
    else:
        density, inertia = float("nan"), np.full((3, 3), np.nan)
    return com, inertia, abs(vol), density


def _str_ds(group, name, values):
    import h5py

    group.create_dataset(name, data=np.array(list(values), dtype=object), dtype=h5py.string_dtype())


def _offsets(counts) -> np.ndarray:
    out = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=out[1:])
    return out


def write_acronym(snapshot, object_id: str, path, qualities: dict | None = None, task: str = "hold") -> str:
    """Write the grasps of one object to ``path`` (ACRONYM layout + ``grasplib/``); returns the path."""
    import h5py

    o = snapshot.objects[object_id]
    gids = [gid for gid in snapshot.grasp_ids if snapshot.grasps[gid].object_id == object_id]
    gs = [snapshot.grasps[g] for g in gids]
    hand_ids = list(dict.fromkeys(g.hand_id for g in gs))
    com, inertia, vol, density = _mass_properties(o)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        with h5py.File(tmp, "w") as f:
            ob = f.create_group("object")
            ob.create_dataset("file", data=o.source or o.name, dtype=h5py.string_dtype())  # scalar, as ACRONYM
            ob.create_dataset("scale", data=1.0)
            ob.create_dataset("mass", data=float(o.mass))
            ob.create_dataset("com", data=com)
            ob.create_dataset("inertia", data=inertia)
            ob.create_dataset("volume", data=vol)
            ob.create_dataset("density", data=density)
            gr = f.create_group("grasps")
            gr.create_dataset("transforms", data=np.array([g.wrist_pose for g in gs], np.float64).reshape(-1, 4, 4))
            qual = gr.create_group("qualities").create_group("grasplib")
            qual.create_dataset(f"Q_{task}", data=np.array(
                [float("nan") if qualities is None else qualities.get(g, float("nan")) for g in gids], np.float64))
            x = f.create_group("grasplib")
            _str_ds(x, "format", [FORMAT])
            x.create_dataset("version", data=VERSION)
            _str_ds(x, "grasp_ids", gids)
            _str_ds(x, "hand_ids", [g.hand_id for g in gs])
            _str_ds(x, "regions", [g.region for g in gs])
            _str_ds(x, "provenance_json", [json.dumps(g.provenance.to_dict(), sort_keys=True) for g in gs])
            x.create_dataset("joint_offsets", data=_offsets([len(g.joint_angles) for g in gs]))
            x.create_dataset("joint_angles", data=np.concatenate([g.joint_angles for g in gs]) if gs
                             else np.zeros(0))
            x.create_dataset("contact_offsets", data=_offsets([len(g.contact_sites) for g in gs]))
            def cat(key, shape, dt, gs=gs):
                if not gs:
                    return np.zeros((0,) + shape[1:], dt)
                return np.concatenate([np.asarray(getattr(g, key), dt).reshape(shape) for g in gs])

            x.create_dataset("contact_sites", data=cat("contact_sites", (-1,), np.int32))
            x.create_dataset("contact_points", data=cat("contact_points", (-1, 3), np.float64))
            x.create_dataset("contact_normals", data=cat("contact_normals", (-1, 3), np.float64))
            x.create_dataset("triangles", data=np.array([g.triangle for g in gs], np.int32).reshape(-1, 3))
            xo = x.create_group("object")
            _str_ds(xo, "object_id", [object_id])
            _str_ds(xo, "name", [o.name])
            _str_ds(xo, "units", [o.units])
            _str_ds(xo, "source", [o.source])
            _str_ds(xo, "warnings", list(o.warnings))
            xo.create_dataset("vertices", data=np.asarray(o.vertices, np.float64))
            xo.create_dataset("faces", data=np.asarray(o.faces, np.int64))
            _str_ds(xo, "region_names", list(o.regions))
            xo.create_dataset("region_masks", data=np.array([np.asarray(m, np.uint8) for m in o.regions.values()],
                                                            np.uint8).reshape(len(o.regions), len(o.faces)))
            xh = x.create_group("hands")
            _str_ds(xh, "ids", hand_ids)
            _str_ds(xh, "definitions_json", [json.dumps(snapshot.hands[h].definition, sort_keys=True)
                                             for h in hand_ids])
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return str(path)


def _file_name(o, oid) -> str:
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", o.name).strip("_") or "object"
    return f"{slug}_{oid[:8]}.h5"


def write_acronym_library(snapshot, out_dir, qualities: dict | None = None, task: str = "hold") -> list[str]:
    """One ACRONYM-layout file per object that has grasps; returns the paths."""
    with_grasps = list(dict.fromkeys(snapshot.grasps[g].object_id for g in snapshot.grasp_ids))
    return [write_acronym(snapshot, oid, Path(out_dir) / _file_name(snapshot.objects[oid], oid), qualities, task)
            for oid in with_grasps]


def _strs(ds) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]


def read_acronym(path) -> tuple[list, ObjectRecord, list]:
    """(hands, object, grasps) records from a :func:`write_acronym` file (ids verified).

    Raises
    ------
    ExportError
        not HDF5, not the layout, an ACRONYM file of gripper grasps only (no ``grasplib/`` group: no hand
        posture to rebuild), or a record whose content does not give its stored id.
    """
    import h5py

    path = str(path)
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ExportError(f"not a readable HDF5 file: {e}", path=path) from None
    with f:
        if "grasps/transforms" not in f or "object" not in f:
            raise ExportError("not in ACRONYM's layout (needs object/ and grasps/transforms)", path=path)
        if "grasplib" not in f:
            raise ExportError("an ACRONYM file without a grasplib/ group holds gripper poses only: no hand "
                              "posture or contacts to ingest", path=path)
        x = f["grasplib"]
        if _strs(x["format"]) != [FORMAT] or int(x["version"][()]) > VERSION:
            raise ExportError(f"grasplib/ group is not {FORMAT} v{VERSION}", path=path)
        xh = x["hands"]
        hands = [HandRecord(name=json.loads(d).get("name", ""), definition=json.loads(d))
                 for d in _strs(xh["definitions_json"])]
        for rec, hid in zip(hands, _strs(xh["ids"])):
            if rec.id != hid:
                raise ExportError(f"hand {hid}: definition does not give its id", path=path)
        xo = x["object"]
        names = _strs(xo["region_names"])
        masks = xo["region_masks"][()].astype(bool)
        obj = ObjectRecord(name=_strs(xo["name"])[0], vertices=xo["vertices"][()], faces=xo["faces"][()],
                           mass=float(f["object/mass"][()]), source=_strs(xo["source"])[0],
                           units=_strs(xo["units"])[0], regions={n: masks[i] for i, n in enumerate(names)},
                           warnings=tuple(_strs(xo["warnings"])))
        oid = _strs(xo["object_id"])[0]
        if obj.id != oid:
            raise ExportError(f"object {oid}: mesh does not give its id", path=path)
        T = f["grasps/transforms"][()]
        jo, co = x["joint_offsets"][()], x["contact_offsets"][()]
        ja, cs = x["joint_angles"][()], x["contact_sites"][()]
        cp, cn, tri = x["contact_points"][()], x["contact_normals"][()], x["triangles"][()]
        grasps = []
        for k, (gid, hid, reg, pj) in enumerate(zip(_strs(x["grasp_ids"]), _strs(x["hand_ids"]),
                                                   _strs(x["regions"]), _strs(x["provenance_json"]))):
            a, b = co[k], co[k + 1]
            rec = GraspRecord(hand_id=hid, object_id=oid, joint_angles=ja[jo[k]:jo[k + 1]], wrist_pose=T[k],
                              contact_sites=cs[a:b], contact_points=cp[a:b], contact_normals=cn[a:b],
                              triangle=tri[k], region=reg or WHOLE, provenance=Provenance.from_dict(json.loads(pj)))
            if rec.id != gid:
                raise ExportError(f"grasp {k}: content does not give its id (written lossily or edited)",
                                  path=path, record=gid)
            grasps.append(rec)
    return hands, obj, grasps

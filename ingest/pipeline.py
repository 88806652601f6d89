"""The ingest pipeline: a manifest (or one capture + one mesh) in, validated records in a library out.

Everything is built and validated in memory first; then the new records are written in **one** library
commit, so a refused entry leaves the library byte-for-byte unchanged (unless ``keep_going``, where the
good entries are written and the bad ones reported). Records already in the library (same content id) are
reported as ``present`` and not written again, so ingesting a manifest twice adds nothing.

Per grasp: read the capture (JSON, CSV, or BVH through a mapping file) -> take the grasp frame -> joint
angles in the hand's DOF order (finite, within the hand's limits up to a tolerance, then clipped) -> the
wrist in the object frame (``T_obj^-1 @ T_wrist``) -> contacts (automatic within
``Params.contact_threshold``, or the listed sites) -> the alignment triangle -> the region -> a
:class:`~grasplib.records.GraspRecord`.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from grasplib.errors import CaptureError, GrasplibError, LibraryError, ManifestError
from grasplib.geometry import invert_rigid
from grasplib.inputs import use_limits
from grasplib.params import DEFAULT, Params
from grasplib.progress import bar_disabled
from grasplib.records import GraspRecord, HandRecord, ObjectRecord, Provenance

from .bvh import read_bvh
from .capture import Capture, read_capture_csv, read_capture_json
from .contacts import auto_contacts, choose_triangle, manual_contacts
from .manifest import POINT_FORMATS, GraspEntry, Manifest, manifest_from_dict, read_manifest
from .mapping import apply_mapping, hand_joint_axes, read_mapping, residual_notes

log = logging.getLogger(__name__)

#: captured angles beyond the hand's limits by more than this (radians) are refused; within it, clipped

COLUMNS = ("kind", "entry", "name", "status", "id", "reason")


@dataclass
class IngestReport:
    """What an ingest did, one row per manifest entry (plus the hand).

    Attributes
    ----------
    entries : DataFrame with columns kind (hand | object | region | grasp), entry (1-based index in its
        table, 0 for the hand), name, status (ingested | present | updated | refused, or would ingest |
        would update in a dry run), id (content id, "" when refused), reason (why refused; notes otherwise)
    library : the library path
    dry_run : nothing was written
    snapshot_id : the library's snapshot after the ingest (None in a dry run or when nothing was written
        to a library that did not exist)
    errors : the refused entries' errors, in order
    """

    entries: pd.DataFrame
    library: str
    dry_run: bool = False
    snapshot_id: str | None = None
    errors: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.entries["status"] == "refused").any()

    def count(self, status: str) -> int:
        return int((self.entries["status"] == status).sum())

    def table(self) -> str:
        """The summary table (one line per entry) as text."""
        df = self.entries.copy()
        df["reason"] = df["reason"].str.slice(0, 160)
        return df.to_string(index=False)


@dataclass
class _Built:
    """Records built for one run, and the report rows."""

    hand: HandRecord
    objects: dict = field(default_factory=dict)  # manifest name -> ObjectRecord (regions final)
    grasps: list = field(default_factory=list)  # (row index, GraspRecord)
    rows: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    extra_hands: dict = field(default_factory=dict)  # id -> HandRecord: subjects' scaled hands (point captures)


def _row(kind, entry, name, status="", rid="", reason=""):
    return {"kind": kind, "entry": entry, "name": name, "status": status, "id": rid, "reason": reason}


#: the manifest path of a quick add (one capture, one mesh): its errors name the files, not manifest entries
QUICK_ADD = "<quick add>"
_ENTRY_PREFIX = re.compile(r"^\[\[\w+\]\] entry \d+( \('[^']*'\))?:? ?")


def _context(e: GrasplibError, where: str, path) -> GrasplibError:
    """The same error class with the manifest entry prefixed and the manifest as the path."""
    if Path(path).name == QUICK_ADD:  # no manifest to point into: the inner error already names the file
        return e
    try:
        return type(e)(f"{where}: {e}", path=str(path))
    except TypeError:  # a subclass with its own constructor
        return GrasplibError(f"{where}: {e}", path=str(path))


def ingest_manifest(path, library, params: Params = DEFAULT, *, mesh_root=None, keep_going: bool = False,
                    dry_run: bool = False, progress: bool = True, allow_outside: bool = False) -> IngestReport:
    """Ingest every entry of a manifest into a library (created if missing).

    Parameters
    ----------
    path : the manifest (TOML)
    library : the library directory
    params : uses ``contact_threshold``
    mesh_root : overrides the manifest's ``mesh_root``
    keep_going : write the good entries and report the bad ones (else the first bad entry raises)
    dry_run : build and validate everything, write nothing
    progress : tqdm bar over the grasps
    allow_outside : allow paths outside the manifest's folder (and ``mesh_root``)

    Raises
    ------
    GrasplibError (ManifestError, MeshError, CaptureError, RecordError, LibraryError) naming the manifest,
    the entry and the file at fault; with ``keep_going`` only for problems of the manifest as a whole.
    """
    with use_limits(params):
        manifest = read_manifest(path, mesh_root=mesh_root, allow_outside=allow_outside)
        return _ingest(manifest, library, params, keep_going=keep_going, dry_run=dry_run, progress=progress)


def ingest_capture(capture, mesh, library, params: Params = DEFAULT, *, units: str | None = None,
                   mass: float | None = None, format: str | None = None, mapping=None, frame: int | None = None,
                   time: float | None = None, contacts="auto", triangle=None, region=None, subject=None,
                   labels=(), object_name: str | None = None, hand: str = "default",
                   angle_units: str | None = None, length_units: str | None = None, dry_run: bool = False,
                   progress: bool = False, markerset=None) -> IngestReport:
    """Ingest one capture of one mesh (the quick add): the same checks as a one-grasp manifest.

    ``region`` is None (whole object) or an inline selector table with a ``name``; other arguments as the
    manifest keys of the same name (docs/ingest.md). The object is named after the mesh file unless
    ``object_name`` is given.
    """
    capture, mesh = Path(capture).absolute(), Path(mesh).absolute()
    name = object_name or mesh.stem
    obj = {"name": name, "file": str(mesh)}
    if units is not None:
        obj["units"] = units
    if mass is not None:
        obj["mass"] = float(mass)
    g = {"name": capture.stem, "object": name, "capture": str(capture), "contacts": contacts,
         "labels": list(labels)}
    for key, value in (("format", format), ("frame", frame), ("time", time), ("triangle", triangle),
                       ("region", region), ("subject", subject), ("angle_units", angle_units),
                       ("length_units", length_units)):
        if value is not None:
            g[key] = list(value) if key == "triangle" else value
    if mapping is not None:
        g["mapping"] = str(Path(mapping).absolute())
    if markerset is not None:  # marker captures (qualisys, c3d)
        g["markerset"] = str(Path(markerset).absolute())
    if contacts != "auto":
        g["contacts"] = list(contacts)
    doc = {"dataset": {"name": "quick-add", "hand": hand}, "objects": [obj], "grasps": [g]}
    try:
        # the files were named on the command line: no path policy
        manifest = manifest_from_dict(doc, Path.cwd() / QUICK_ADD, mesh_root="/", allow_outside=True)
    except ManifestError as e:
        # said in manifest terms ("[[grasps]] entry 1: ... mapping = ..."): restate for the arguments given
        msg = _ENTRY_PREFIX.sub("", e.message).replace('(mapping = "...toml")', "(--mapping FILE, or mapping=)")
        msg = msg.replace('(markerset = "...toml")', "(--markerset FILE, or markerset=)")
        raise ManifestError(msg, path=str(capture)) from None
    with use_limits(params):
        return _ingest(manifest, library, params, keep_going=False, dry_run=dry_run, progress=progress)


def _ingest(manifest: Manifest, library, params: Params, *, keep_going: bool, dry_run: bool,
            progress: bool) -> IngestReport:
    from grasplib.hand import load_hand

    hand = load_hand(manifest.hand)
    built = _build(manifest, hand, params, keep_going, progress)
    _refuse_shared_geometry(built.objects, manifest.path)
    lib = _open_library(library)
    hand_ids, grasp_ids, stored_regions = set(), set(), None
    if lib is not None:
        with lib.snapshot() as snap:
            hand_ids, grasp_ids = set(snap.hand_ids), set(snap.grasp_ids)
            object_ids = set(snap.object_ids)
            stored_regions = {oid: set(snap.regions.get(oid, {})) for oid in object_ids}
            snapshot_id = snap.id
    else:
        snapshot_id = None
    new_hand = built.hand.id not in hand_ids
    to_add_objects = []
    for name, rec in built.objects.items():
        row = next(r for r in built.rows if r["kind"] == "object" and r["name"] == name)
        have = None if stored_regions is None else stored_regions.get(rec.id)
        if have is None:
            row["status"] = "ingested"
            to_add_objects.append(rec)
        elif not set(rec.regions) <= have:
            row["status"] = "updated"
            row["reason"] = f"new regions: {', '.join(sorted(set(rec.regions) - have))}"
            to_add_objects.append(rec)
        else:
            row["status"] = "present"
    to_add_grasps = []
    seen = set()
    for ri, rec in built.grasps:
        row = built.rows[ri]
        if rec.id in grasp_ids or rec.id in seen:
            row["status"] = "present"
        else:
            row["status"] = "ingested"
            to_add_grasps.append(rec)
        seen.add(rec.id)
    ids_by_name = {name: rec.id for name, rec in built.objects.items()}
    for row in built.rows:
        if row["kind"] == "region" and not row["status"]:
            obj, _, reg = row["name"].partition("/")
            have = (stored_regions or {}).get(ids_by_name.get(obj), set())
            row["status"] = "present" if reg in have else "ingested"
    hand_row = built.rows[0]
    writes = bool(to_add_objects or to_add_grasps)
    hand_row["status"] = "ingested" if new_hand and writes else "present" if not new_hand else "skipped"
    if hand_row["status"] == "skipped":
        hand_row["reason"] = "nothing else to write"
    for row in built.rows[1:]:  # subjects' scaled hands of point captures
        if row["kind"] == "hand":
            row["status"] = "present" if row["id"] in hand_ids else "ingested"
    if dry_run:
        for row in built.rows:
            if row["status"] in ("ingested", "updated"):
                row["status"] = {"ingested": "would ingest", "updated": "would update"}[row["status"]]
    elif writes:
        if lib is None:
            lib = _create_library(library)
        with lib.writer() as w:
            if new_hand:
                w.add_hand(built.hand)
            for hid, hrec in built.extra_hands.items():
                if hid not in hand_ids and hid != built.hand.id:
                    w.add_hand(hrec)
            for rec in to_add_objects:
                w.add_object(rec)
            for rec in to_add_grasps:
                w.add_grasp(rec)
        with lib.snapshot() as snap:
            snapshot_id = snap.id
        log.info("%s: wrote %d object(s), %d grasp(s)", library, len(to_add_objects), len(to_add_grasps))
    return IngestReport(entries=pd.DataFrame(built.rows, columns=list(COLUMNS)), library=str(library),
                        dry_run=dry_run, snapshot_id=snapshot_id, errors=built.errors)


def _refuse_shared_geometry(objects: dict, path) -> None:
    """Objects are stored once per geometry (their id hashes the mesh): two names for one geometry would
    silently lose one name."""
    by_id: dict = {}
    for name, rec in objects.items():
        other = by_id.setdefault(rec.id, name)
        if other != name:
            raise ManifestError(f"objects {other!r} and {name!r} have the same mesh geometry; the library stores "
                                f"one object per geometry, so one name would be lost (keep one object)",
                                path=str(path))


def _open_library(path):
    """The library at ``path``, or None when there is none yet (it is created only when written)."""
    from grasplib.library import Library

    p = Path(path)
    if not p.exists() or (p.is_dir() and not any(p.iterdir())):
        return None
    if not p.is_dir():
        raise LibraryError("not a library directory (it is a file)", path=str(p))
    return Library.open(p)


def _create_library(path):
    from grasplib.library import Library

    return Library.create(path)


def _build(manifest: Manifest, hand, params: Params, keep_going: bool, progress: bool) -> _Built:
    """Every record of the manifest, validated; refused entries become report rows (or raise)."""
    from grasplib.mesh import load_mesh
    from grasplib.proximity import SurfaceQuery
    from grasplib.regions import select_region

    mpath = manifest.path
    hand_rec = HandRecord(name=hand.name, definition=hand.definition)
    hand_rec.validate()
    built = _Built(hand=hand_rec)
    built.rows.append(_row("hand", 0, hand.name, rid=hand_rec.id))

    def refuse(kind, entry, name, err: GrasplibError):
        if not keep_going:
            raise err
        built.rows.append(_row(kind, entry, name, "refused", "", str(err)))
        built.errors.append(err)
        log.info("refused: %s", err)  # the caller reports it (the CLI prints one line per refusal)

    # objects and their manifest regions
    meshes: dict = {}
    surfaces: dict = {}
    regions: dict = {}  # object name -> {region name: mask}
    object_rows: dict = {}
    bad_regions: dict = {}  # (object, region) -> reason
    for o in manifest.objects.values():
        where = f"[[objects]] entry {o.index} ({o.name!r})"
        try:
            mesh, report = load_mesh(o.file, units=o.units)
        except GrasplibError as e:
            refuse("object", o.index, o.name, _context(e, where, mpath))
            continue
        meshes[o.name] = (mesh, report)
        regions[o.name] = {}
        object_rows[o.name] = len(built.rows)
        built.rows.append(_row("object", o.index, o.name, reason="; ".join(report.warnings)))
    for r in manifest.regions:
        where = f"[[regions]] entry {r.index} ({r.object}/{r.name})"
        if r.object not in meshes:
            refuse("region", r.index, f"{r.object}/{r.name}",
                   GrasplibError(f"{where}: object {r.object!r} was refused", path=str(mpath)))
            bad_regions[(r.object, r.name)] = "object refused"
            continue
        try:
            regions[r.object][r.name] = select_region(meshes[r.object][0], r.selector)
        except GrasplibError as e:
            bad_regions[(r.object, r.name)] = "region refused"
            refuse("region", r.index, f"{r.object}/{r.name}",
                   _context(e, f"{where} of {manifest.objects[r.object].file}", mpath))
            continue
        built.rows.append(_row("region", r.index, f"{r.object}/{r.name}",
                               reason=f"{int(regions[r.object][r.name].sum())} faces"))

    object_ids = {}
    for name, (mesh, _) in meshes.items():
        object_ids[name] = ObjectRecord(name=name, vertices=np.asarray(mesh.vertices, np.float64),
                                        faces=np.asarray(mesh.faces, np.int64)).id
        built.rows[object_rows[name]]["id"] = object_ids[name]

    axes = hand_joint_axes(hand)
    for g in tqdm(manifest.grasps, desc="ingest", unit="grasp", disable=bar_disabled(progress)):
        where = f"[[grasps]] entry {g.index} ({g.name!r})"
        if g.object not in meshes:
            refuse("grasp", g.index, g.name,
                   GrasplibError(f"{where}: object {g.object!r} was refused", path=str(mpath)))
            continue
        if (g.object, g.region) in bad_regions:
            refuse("grasp", g.index, g.name, GrasplibError(
                f"{where}: region {g.region!r} was refused ({bad_regions[(g.object, g.region)]})",
                path=str(mpath)))
            continue
        mesh = meshes[g.object][0]
        if g.object not in surfaces:
            surfaces[g.object] = SurfaceQuery(mesh)
        if g.format in POINT_FORMATS:  # marker / joint-position captures: one entry, its grasp frames' records
            try:
                made = _point_capture_grasps(g, manifest, hand, mesh, surfaces[g.object], object_ids[g.object],
                                             params, where, select_region)
            except GrasplibError as e:
                refuse("grasp", g.index, g.name, _context(e, where, mpath))
                continue
            for b in made:
                if b.mask is not None:
                    regions[g.object][g.region] = b.mask
                if b.hand is not hand:
                    hrec = HandRecord(name=b.hand.name, definition=b.hand.definition)
                    if hrec.id not in built.extra_hands:
                        built.extra_hands[hrec.id] = hrec
                        built.rows.append(_row("hand", 0, hrec.name, rid=hrec.id, reason="subject's scaled hand"))
                built.rows.append(_row("grasp", g.index, b.name, rid=b.record.id, reason="; ".join(b.notes)))
                built.grasps.append((len(built.rows) - 1, b.record))
            continue
        try:
            rec, notes, mask = _grasp_record(g, manifest, hand, axes, mesh, surfaces[g.object],
                                             object_ids[g.object], params, where, select_region)
            rec.validate(n_dof=hand.n_dof, n_sites=hand.n_sites)
        except GrasplibError as e:
            refuse("grasp", g.index, g.name, _context(e, where, mpath))
            continue
        if mask is not None:
            regions[g.object][g.region] = mask
        built.rows.append(_row("grasp", g.index, g.name, rid=rec.id, reason="; ".join(notes)))
        built.grasps.append((len(built.rows) - 1, rec))

    for name, (mesh, report) in meshes.items():
        o = manifest.objects[name]
        rec = ObjectRecord(name=name, vertices=np.asarray(mesh.vertices, np.float64),
                           faces=np.asarray(mesh.faces, np.int64), mass=o.mass, source=o.source,
                           units=report.units, regions=dict(regions[name]), warnings=tuple(report.warnings))
        try:
            rec.validate()
        except GrasplibError as e:
            refuse("object", o.index, name, _context(e, f"[[objects]] entry {o.index} ({name!r})", mpath))
            continue
        built.objects[name] = rec
    return built


def _point_capture_grasps(g: GraspEntry, manifest, hand, mesh, surface, object_id, params, where, select_region):
    """The grasp records of a marker (qualisys, c3d) or joint-position capture entry (ingest.markers)."""
    if g.format == "joints":
        from .joints import joint_capture_grasps as make
    else:
        from .markers.capture import marker_capture_grasps as make
    return make(g, manifest, hand, mesh, surface, object_id, params, where, select_region)


def load_capture(g: GraspEntry, hand, axes=None) -> tuple[Capture, float | None]:
    """Read a grasp entry's capture in its format (BVH through its mapping file).

    Returns the capture and the mapping's residual threshold in radians (None for JSON and CSV).
    """
    threshold = None
    if g.format == "json":
        cap = read_capture_json(g.capture)
    elif g.format == "csv":
        cap = read_capture_csv(g.capture, angle_units=g.angle_units, length_units=g.length_units)
    else:
        bvh = read_bvh(g.capture)
        mp = read_mapping(g.mapping)
        cap = apply_mapping(bvh, mp, hand.dof_names, hand_joint_axes(hand) if axes is None else axes)
        threshold = mp.residual_warning
    if cap.hand != hand.name:
        raise CaptureError(f"the capture is for hand {cap.hand!r}, the manifest uses hand {hand.name!r}",
                           path=str(g.capture))
    return cap, threshold


def check_limits(q: np.ndarray, hand, tolerance: float, path) -> tuple[np.ndarray, list]:
    """Refuse angles beyond the hand's limits by more than ``tolerance``; clip the rest.

    Returns the clipped angles and notes naming the DOFs clipped.
    """
    lo, hi = hand.limits[:, 0], hand.limits[:, 1]
    excess = np.maximum(lo - q, q - hi)
    worst = int(np.argmax(excess))
    if excess[worst] > tolerance:
        raise CaptureError(f"DOF {hand.dof_names[worst]} = {math.degrees(q[worst]):.1f} deg is outside its limits "
                           f"[{math.degrees(lo[worst]):.1f}, {math.degrees(hi[worst]):.1f}] deg by more than "
                           f"{math.degrees(tolerance):g} deg", path=str(path))
    clipped = np.flatnonzero(excess > 1e-12)
    notes = [f"clipped {hand.dof_names[i]} from {math.degrees(q[i]):.1f} deg" for i in clipped]
    return np.clip(q, lo, hi), notes


def _grasp_record(g: GraspEntry, manifest: Manifest, hand, axes, mesh, surface, object_id: str,
                  params: Params, where: str, select_region):
    cap, thr = load_capture(g, hand, axes)
    frame = cap.frame_index(g.frame, g.time)
    q = cap.joint_vector(hand.dof_names, frame)
    notes = list(cap.notes)
    if thr is not None:
        res = residual_notes(cap, frame, thr)
        for n in res:
            log.warning("%s: %s: %s", g.capture, where, n)
        notes += res
    q, clip_notes = check_limits(q, hand, params.ingest_limit_tolerance, g.capture)
    notes += clip_notes
    T_obj = np.eye(4)
    o = manifest.objects[g.object]
    if g.object_pose in ("auto", "capture") and cap.object is not None:
        T_obj = cap.object[frame]
    elif g.object_pose == "capture":
        raise CaptureError("object_pose = \"capture\" but the capture has no object track", path=str(g.capture))
    elif o.pose is not None:
        T_obj = o.pose
    wrist = invert_rigid(T_obj) @ cap.wrist[frame]
    cwhere = f"frame {frame}: "
    if g.contacts == "auto":
        con = auto_contacts(hand, q, wrist, surface, params.contact_threshold, where=cwhere, path=str(g.capture))
    else:
        con = manual_contacts(hand, q, wrist, surface, g.contacts, where=cwhere, path=str(g.capture),
                              far=params.contact_dist)
    tri = choose_triangle(con, g.triangle, where=cwhere, path=str(g.capture))
    mask = None
    if g.region_selector is not None:
        mask = select_region(mesh, g.region_selector, contacts=con.points)
    labels = tuple(g.labels) + tuple(notes)
    prov = Provenance(source_file=g.source, capture_system=cap.capture_system,
                      subject=cap.subject if g.subject is None else g.subject, date=cap.date, frame=frame,
                      labels=labels)
    rec = GraspRecord(hand_id=HandRecord(hand.name, hand.definition).id, object_id=object_id,
                      joint_angles=q.astype(np.float64), wrist_pose=wrist.astype(np.float64),
                      contact_sites=con.sites, contact_points=con.points, contact_normals=con.normals,
                      triangle=tri, region=g.region, provenance=prov)
    return rec, notes, mask


__all__ = ["IngestReport", "ingest_manifest", "ingest_capture", "load_capture", "check_limits"]

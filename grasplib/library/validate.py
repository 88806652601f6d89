"""Check a library against its schema and every reference between its records.

:func:`validate_library` never raises on a damaged library: it returns one :class:`Problem` per fault
found (file, record id, message), so ``grasplib validate`` can print them all.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..errors import ChecksumError, GrasplibError, LibraryError
from ..records import WHOLE
from . import columns as C
from .checksum import verify_file
from .manifest import read_manifest
from .schema import INDEX_FORMAT, TABLES
from .segment import SegmentFile

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Problem:
    """One fault: where (file), which record (id or None) and what."""

    path: str
    record: str | None
    message: str

    def __str__(self) -> str:
        rec = f" record {self.record}" if self.record else ""
        return f"{self.path}:{rec} {self.message}"


def _read_segment(seg: SegmentFile) -> dict[str, dict]:
    tables = {}
    for kind, cols in TABLES.items():
        t = {}
        for col in cols:
            t[col.name] = seg.read_column(kind, col.name, None if col.rows in ("record", "offsets")
                                          else t[col.rows])
        tables[kind] = t
    return tables


def _checksum_problem(p: Path, entry: dict) -> str | None:
    try:
        verify_file(p, entry, use_cache=False)
    except ChecksumError as e:
        return e.message
    except OSError as e:
        return f"cannot read: {e.strerror or e}"
    return None


def validate_library(path, deep: bool = False) -> list[Problem]:
    """Every problem of the library at ``path``; an empty list means it is sound.

    Checks: the manifest (format, keys, schema version, and the invariants writers rely on, e.g.
    ``next_segment`` above every listed segment); every listed segment and index file exists, has the
    SHA-256 and size the manifest recorded (recomputed, never cached: a damaged file is reported and not
    parsed further), and is a readable grasplib file whose datasets have the schema's names, dtypes,
    shapes and consistent offsets; each record's stored id matches its content and the record validates;
    ids are unique; region masks are 0/1 and as long as the object's faces; every grasp's hand, object
    and region exist, its sites are in the hand's range and its triangle is valid; tombstones name stored
    grasps.

    Parameters
    ----------
    path : str or Path
        The library directory.
    deep : bool
        Also read every array of every index artefact, and check derived data: an index artefact
        claiming to be built from the current records indexes exactly the live grasps.

    Returns
    -------
    list of Problem
        Each with the file (``path``), the record id (or None) and the ``message``.
    """
    root = Path(path)
    problems: list[Problem] = []

    def add(where, record, message):
        problems.append(Problem(str(where), record, message))

    try:
        m = read_manifest(root, allow_older=False)
    except GrasplibError as e:
        return [Problem(e.path or str(root), e.record, e.message)]
    manifest_path = root / "manifest.json"

    hands, objects, regions, grasps = {}, {}, {}, []  # id -> (record, file); grasps: (id, rec, file, table)
    grasp_tables: list[dict] = []
    face_counts: dict[str, int] = {}
    for entry in m.segments:
        p = root / entry["file"]
        if p.is_file():
            bad = _checksum_problem(p, entry)
            if bad is not None:
                add(p, None, bad)
                continue
        try:
            seg = SegmentFile(p)
        except FileNotFoundError:
            add(manifest_path, None, f"manifest names a missing segment {entry['file']}")
            continue
        except LibraryError as e:
            add(e.path or p, None, e.message)
            continue
        try:
            tables = _read_segment(seg)
        except LibraryError as e:
            add(e.path or p, None, e.message)
            continue
        finally:
            seg.close()
        for kind in TABLES:
            n = C.n_rows(kind, tables[kind])
            if kind in entry and entry[kind] != n:
                add(p, None, f"manifest says {entry[kind]} {kind}, the segment holds {n}")
        try:
            seg_hands = C.hands_from_table(tables["hands"])
        except ValueError as e:
            add(p, None, f"a hand definition is not valid JSON: {e}")
            seg_hands = {}
        for hid, rec in seg_hands.items():
            if hid in hands:
                add(p, hid, f"hand stored twice (also in {hands[hid][1]})")
                continue
            hands[hid] = (rec, p)
        t = tables["regions"]
        for oid, name, mask in zip(t["object_ids"].tolist(), t["names"].tolist(),
                                   np.split(t["masks"], t["mask_offsets"][1:-1])):
            if mask.size and mask.max() > 1:
                add(p, oid, f"region {name!r} mask holds values other than 0 and 1")
            if name == WHOLE:
                add(p, oid, f"region name {WHOLE!r} is reserved")
            prev = regions.get((oid, name))
            if prev is not None and not np.array_equal(prev[0], mask):
                add(p, oid, f"region {name!r} stored twice with different masks (also in {prev[1]})")
            regions.setdefault((oid, name), (mask.astype(bool), p))
        for oid, rec in C.objects_from_table(tables["objects"], {}).items():
            if oid in objects:
                add(p, oid, f"object stored twice (also in {objects[oid][1]})")
                continue
            objects[oid] = (rec, p)
            face_counts[oid] = len(rec.faces)
        grasp_tables.append(tables["grasps"])
        for gid, rec in C.grasps_from_table(tables["grasps"]).items():
            grasps.append((gid, rec, p, len(grasp_tables) - 1))

    for p_idx_name, e in m.indices.items():
        p = root / e["file"]
        if not p.is_file():
            add(manifest_path, None, f"manifest names a missing index file {e['file']} ({p_idx_name!r})")
            continue
        bad = _checksum_problem(p, e)
        if bad is not None:
            add(p, None, f"index {p_idx_name!r}: {bad}")
            continue
        try:
            with h5py.File(p, "r", locking=False) as f:
                fmt = f.attrs.get("format")
                if fmt != INDEX_FORMAT:
                    add(p, None, f"index {p_idx_name!r}: not a grasplib index file (format {fmt!r})")
                elif deep:
                    datasets: list = []
                    f.visititems(lambda n, o, acc=datasets: acc.append(n) if isinstance(o, h5py.Dataset) else None)
                    for n in datasets:
                        f[n][()]
        except (OSError, ValueError, RuntimeError) as err:
            add(p, None, f"index {p_idx_name!r}: not a readable HDF5 file: {err}")

    for hid, (rec, p) in hands.items():
        if rec.id != hid:
            add(p, hid, f"stored id does not match the hand's content (content id {rec.id})")
        try:
            rec.validate()
        except GrasplibError as e:
            add(p, hid, e.message)
    for (oid, name), (mask, p) in regions.items():
        if oid not in objects:
            add(p, oid, f"region {name!r} belongs to an object that is not stored")
        elif len(mask) != face_counts[oid]:
            add(p, oid, f"region {name!r} mask has {len(mask)} entries, the object {face_counts[oid]} faces")
    for oid, (rec, p) in objects.items():
        if rec.id != oid:
            add(p, oid, f"stored id does not match the object's geometry (content id {rec.id})")
        try:
            rec.validate()
        except GrasplibError as e:
            add(p, oid, e.message)

    from .writer import _hand_counts

    tomb = set(m.tombstones)
    seen = {}
    counts = {hid: _hand_counts(h[0].definition) for hid, h in hands.items()}
    clear = {}  # grasp id -> True when the vectorised pre-check proves GraspRecord.validate would pass
    for t in grasp_tables:
        ok = _grasps_clearly_valid(t, counts)
        clear.update(zip(t["ids"].tolist(), ok.tolist()))
    for gid, rec, p, _ in grasps:
        if gid in seen:
            add(p, gid, f"grasp stored twice (also in {seen[gid]})")
            continue
        seen[gid] = p
        if gid in tomb:
            continue
        if rec.id != gid:
            add(p, gid, f"stored id does not match the grasp's content (content id {rec.id})")
        hand = hands.get(rec.hand_id)
        if hand is None:
            add(p, gid, f"grasp refers to hand {rec.hand_id}, which is not stored")
        if rec.object_id not in objects:
            add(p, gid, f"grasp refers to object {rec.object_id}, which is not stored")
        elif rec.region != WHOLE and (rec.object_id, rec.region) not in regions:
            add(p, gid, f"grasp uses region {rec.region!r}, which object {rec.object_id} does not have")
        if clear.get(gid):
            continue
        n_dof, n_sites = _hand_counts(hand[0].definition) if hand is not None else (None, None)
        try:
            rec.validate(n_dof, n_sites)
        except GrasplibError as e:
            add(p, gid, e.message)
    for t in sorted(tomb - set(seen)):
        add(manifest_path, t, "tombstone names a grasp no segment holds")
    if len(tomb) != len(m.tombstones):
        add(manifest_path, None, "a tombstone is listed twice")
    if deep and not problems:
        problems.extend(_index_freshness(root))
    log.info("validated %s: %d hands, %d objects, %d grasps, %d problems", root, len(hands), len(objects),
             len(seen) - len(tomb & set(seen)), len(problems))
    return problems


def _grasps_clearly_valid(t: dict, counts: dict) -> np.ndarray:
    """(n,) bool over a grasps table: True where every check of ``GraspRecord.validate`` passes with a
    margin (tolerances halved), computed over whole columns. Rows not proven valid are checked one by one
    by ``GraspRecord.validate`` (which words the problem), so this only skips work, never a fault."""
    n = len(t["ids"])
    if n == 0:
        return np.zeros(0, bool)
    ok = np.ones(n, bool)
    hid = t["hand_ids"].tolist()
    dof = np.array([(counts.get(h) or (None, None))[0] or -1 for h in hid])
    nsites = np.array([(counts.get(h) or (None, None))[1] or -1 for h in hid])
    ok &= np.array([h in counts for h in hid]) & (dof >= 0) & (nsites >= 0)
    jo, co = t["joint_offsets"], t["contact_offsets"]
    ok &= np.diff(jo) == dof
    ja = t["joint_angles"]
    if len(ja):
        bad = ~np.isfinite(ja)
        ok &= np.add.reduceat(bad, jo[:-1].clip(max=len(ja) - 1)) * (np.diff(jo) > 0) == 0
    P = t["wrist_poses"]
    ok &= np.isfinite(P).all(axis=(1, 2))
    with np.errstate(invalid="ignore", over="ignore"):
        R = P[:, :3, :3]
        ok &= (np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)) <= 0.5e-6).all(axis=(1, 2))
        ok &= np.abs(np.linalg.det(np.nan_to_num(R)) - 1) <= 0.5e-6
        ok &= (np.abs(P[:, 3] - [0, 0, 0, 1]) <= 0.5e-8).all(axis=1)
    m = np.diff(co)
    ok &= m >= 3
    owner = np.repeat(np.arange(n), m)
    sites = t["contact_sites"].astype(np.int64)
    if len(sites):
        order = np.lexsort((sites, owner))
        so, oo = sites[order], owner[order]
        dup = (so[1:] == so[:-1]) & (oo[1:] == oo[:-1])
        ok[oo[1:][dup]] = False
        out = (sites < 0) | (sites >= nsites[owner])
        ok[owner[out]] = False
        pts, nrm = t["contact_points"], t["contact_normals"]
        badp = ~(np.isfinite(pts).all(axis=1) & np.isfinite(nrm).all(axis=1))
        with np.errstate(invalid="ignore"):
            badp |= ~(np.abs(np.linalg.norm(nrm, axis=1) - 1) <= 0.5e-6)
        ok[owner[badp]] = False
    tri = t["triangles"].astype(np.int64)
    ok &= (tri >= 0).all(axis=1) & (tri < m[:, None]).all(axis=1)
    ok &= (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    idx = np.where(ok[:, None], co[:-1, None] + tri, 0)
    if len(t["contact_points"]):
        a, b, c = (t["contact_points"][idx[:, k]] for k in range(3))
        with np.errstate(invalid="ignore", divide="ignore"):
            longest = np.maximum.reduce([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                                         np.linalg.norm(a - c, axis=1)])
            ratio = np.linalg.norm(np.cross(b - a, c - a), axis=1) / longest**2
        ok &= (longest > 0) & (ratio >= 0.05 * 1.01)
    ok &= np.array([bool(r) for r in t["regions"].tolist()])
    return ok


def _index_freshness(root: Path, params) -> list[Problem]:
    """Deep check of derived data: an index artefact whose ``meta["snapshot_id"]`` says it was built from
    the current records must index exactly the live grasps (``meta["grasp_ids"]``, when it lists them).
    A stale index is not a problem (it is the normal state after an ingest); ``index status`` says so."""
    from .store import Library

    out = []
    try:
        with Library.open(root).snapshot() as snap:
            live = set(snap.grasp_ids)
            for name in snap.index_names:
                art = snap.index(name)
                ids = art.meta.get("grasp_ids")
                if art.meta.get("snapshot_id") != snap.id or not isinstance(ids, list):
                    continue
                if set(ids) != live:
                    out.append(Problem(art.path, None, f"index {name!r} claims records {snap.id} but indexes "
                                                       f"{len(set(ids) - live)} grasps not live and misses "
                                                       f"{len(live - set(ids))} live ones"))
    except GrasplibError as e:
        out.append(Problem(e.path or str(root), e.record, e.message))
    return out

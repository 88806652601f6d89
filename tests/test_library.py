"""grasplib.library: round trips, dedupe, deletion, locking, snapshots, schema, bad input."""
from __future__ import annotations

import json
import os
import threading
import time

import h5py
import numpy as np
import pytest
from test_library_helpers import assert_grasps_equal, make_grasp, make_hand, make_object, tree_hash

from grasplib.errors import EXIT_DATA, LibraryError, LibraryLockedError, RecordError, SchemaError
from grasplib.library import SCHEMA_VERSION, Library, validate_library
from grasplib.library import columns as C
from grasplib.library.checksum import file_digest
from grasplib.library.segment import write_tables
from grasplib.records import GraspRecord, HandRecord, ObjectRecord


@pytest.fixture
def lib(tmp_path):
    return Library.create(tmp_path / "lib")


@pytest.fixture
def filled(lib, rng):
    """A library with one hand, two objects and 12 grasps in two commits."""
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng, name="a", regions=("top", "side")))
        oid2, _ = w.add_object(make_object(rng, n_faces=30, name="b", regions=()))
        gs = [make_grasp(rng, hid, oid, m=3 + k % 4, region=("whole", "top")[k % 2]) for k in range(7)]
        for g in gs:
            w.add_grasp(g)
    with lib.writer() as w:
        more = [make_grasp(rng, hid, oid2, m=4) for _ in range(5)]
        for g in more:
            w.add_grasp(g)
    return lib, hid, oid, oid2, gs + more


# --- round trips ---------------------------------------------------------------------------------------

def test_round_trip_every_kind(filled, rng):
    lib, hid, oid, oid2, gs = filled
    snap = lib.snapshot()
    assert snap.grasp_ids == [g.id for g in gs]
    assert snap.hand_ids == [hid] and snap.object_ids == [oid, oid2]
    for g in gs:
        assert_grasps_equal(snap.grasps[g.id], g)
    h = snap.hands[hid]
    assert h.definition == make_hand().definition and h.name == "default" and h.id == hid
    o = snap.objects[oid]
    ref = make_object(np.random.default_rng(12345), name="a", regions=("top", "side"))
    assert np.array_equal(o.vertices, ref.vertices) and np.array_equal(o.faces, ref.faces)
    assert o.faces.dtype == np.int64 and o.vertices.dtype == np.float64
    assert set(o.regions) == {"top", "side"}
    for k in ref.regions:
        assert np.array_equal(o.regions[k], ref.regions[k]) and o.regions[k].dtype == bool
    assert (o.name, o.mass, o.source, o.units, o.warnings) == ("a", 0.25, "a.obj", "cm", ("not watertight",))
    assert o.id == oid and snap.objects[oid2].regions == {}
    assert all(snap.grasps[g.id].id == g.id for g in gs)  # content ids survive the trip
    assert snap.counts == {"hands": 1, "objects": 2, "regions": 2, "grasps": 12, "deleted": 0}
    assert snap.grasps is snap.grasps  # cached per snapshot
    assert validate_library(lib.path) == []


def test_records_are_read_only(filled):
    lib, *_, gs = filled
    g = lib.snapshot().grasps[gs[0].id]
    with pytest.raises(ValueError):
        g.contact_points[0, 0] = 1.0


def test_grasp_table_and_columns(filled):
    lib, hid, oid, oid2, gs = filled
    snap = lib.snapshot()
    df = snap.grasp_table()
    assert list(df["id"]) == [g.id for g in gs]
    assert list(df["n_contacts"]) == [len(g.contact_sites) for g in gs]
    assert list(df["region"]) == [g.region for g in gs]
    assert set(df["n_dof"]) == {21} and df["labels"][0] == ("power", "authored")
    cols = snap.grasp_columns()
    off = cols["contact_offsets"]
    k = 5
    assert np.array_equal(cols["contact_points"][off[k]:off[k + 1]], gs[k].contact_points)
    assert cols["wrist_poses"].shape == (12, 4, 4)
    ot = snap.object_table()
    assert list(ot["n_faces"]) == [40, 30] and ot["regions"][0] == ("top", "side")


def test_float32_and_int64_inputs_are_stored_in_schema_dtypes(lib, rng):
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng))
        g = make_grasp(rng, hid, oid)
        g32 = GraspRecord(**{**g.__dict__, "contact_sites": g.contact_sites.astype(np.int64),
                              "triangle": g.triangle.astype(np.int64)})
        gid, added = w.add_grasp(g32)
    assert added
    back = lib.snapshot().grasps[gid]
    assert back.contact_sites.dtype == np.int32 and back.triangle.dtype == np.int32
    assert np.array_equal(back.contact_sites, g.contact_sites)


# --- dedupe and region merging -------------------------------------------------------------------------

def test_dedupe_is_a_noop(filled, rng):
    lib, hid, oid, oid2, gs = filled
    before = tree_hash(lib.path)
    with lib.writer() as w:
        assert w.add_hand(make_hand()) == (hid, False)
        again = make_object(np.random.default_rng(12345), name="a", regions=("top", "side"))
        assert w.add_object(again) == (oid, False)
        assert w.add_grasp(gs[3]) == (gs[3].id, False)
    assert tree_hash(lib.path) == before  # nothing new: no commit
    with lib.writer() as w:
        g = make_grasp(rng, hid, oid)
        assert w.add_grasp(g) == (g.id, True)
        assert w.add_grasp(g) == (g.id, False)
    assert lib.snapshot().grasp_ids.count(g.id) == 1


def test_object_regions_merge(filled):
    lib, hid, oid, *_ = filled
    again = make_object(np.random.default_rng(12345), name="a", regions=("top", "side"))
    mask = np.zeros(40, bool)
    mask[[1, 2, 3]] = True
    extra = ObjectRecord(**{**again.__dict__, "regions": {"top": again.regions["top"], "handle": mask}})
    id0 = lib.snapshot().id
    with lib.writer() as w:
        assert w.add_object(extra) == (oid, False)
        g = make_grasp(np.random.default_rng(3), hid, oid, region="handle")  # the merged region is usable
        w.add_grasp(g)
    snap = lib.snapshot()
    assert set(snap.objects[oid].regions) == {"top", "side", "handle"}
    assert np.array_equal(snap.objects[oid].regions["handle"], mask)
    assert snap.id != id0
    clash = ObjectRecord(**{**again.__dict__, "regions": {"top": mask}})
    before = tree_hash(lib.path)
    with pytest.raises(RecordError, match="different face mask"):
        with lib.writer() as w:
            w.add_object(clash)
    assert tree_hash(lib.path) == before
    lib.compact()
    assert set(lib.snapshot().objects[oid].regions) == {"top", "side", "handle"}
    assert validate_library(lib.path) == []


# --- references ----------------------------------------------------------------------------------------

def test_grasp_references_are_checked(filled, rng):
    lib, hid, oid, oid2, gs = filled
    before = tree_hash(lib.path)
    cases = [
        (make_grasp(rng, "0" * 16, oid), "hand"),
        (make_grasp(rng, hid, "f" * 16), "object"),
        (make_grasp(rng, hid, oid2, region="top"), "region"),
    ]
    g = make_grasp(rng, hid, oid)
    cases.append((GraspRecord(**{**g.__dict__, "joint_angles": np.zeros(20)}), "shape"))
    cases.append((GraspRecord(**{**g.__dict__, "contact_sites": np.array([0, 1, 38, 4, 5], np.int32)}),
                  "out of range"))
    for rec, what in cases:
        with pytest.raises(RecordError, match=what):
            with lib.writer() as w:
                w.add_grasp(make_grasp(rng, hid, oid))  # a good record first: discarded too
                w.add_grasp(rec)
    assert tree_hash(lib.path) == before


def test_references_within_one_writer(lib, rng):
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng))
        gid, added = w.add_grasp(make_grasp(rng, hid, oid, region="top"))
    assert added and lib.snapshot().grasps[gid].region == "top"


# --- deletion and compaction ---------------------------------------------------------------------------

def _grep(root, needle: bytes) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and needle in p.read_bytes()]


def test_delete_and_compact_leave_no_trace(filled):
    lib, hid, oid, oid2, gs = filled
    victim = gs[4].id
    old = lib.snapshot()
    with lib.writer() as w:
        w.delete_grasp(victim)
    snap = lib.snapshot()
    assert victim not in snap.grasp_ids and victim not in snap.grasps
    assert snap.grasp_ids == [g.id for g in gs if g.id != victim]
    assert snap.counts["deleted"] == 1 and snap.id != old.id
    assert victim in old.grasps  # an older snapshot is unaffected
    assert _grep(lib.path, victim.encode())  # still on disk until compaction
    with lib.writer() as w:
        w.put_index("main", {"x": np.arange(3)}, {"snapshot_id": old.id, "grasp_ids": [victim]})
    stats = lib.compact()
    assert stats["segments_before"] == 2 and stats["segments_after"] == 1 and stats["indices_dropped"] == ["main"]
    assert _grep(lib.path, victim.encode()) == []
    snap2 = lib.snapshot()
    assert snap2.grasp_ids == snap.grasp_ids and snap2.id == snap.id  # same records, same id
    for g in gs:
        if g.id != victim:
            assert_grasps_equal(snap2.grasps[g.id], g)
    assert old.grasps[victim].id == victim  # the old snapshot still holds its (now unlinked) files open
    assert validate_library(lib.path) == []
    assert len(list((lib.path / "segments").iterdir())) == 1


def test_delete_errors_and_restore(filled):
    lib, hid, oid, oid2, gs = filled
    with pytest.raises(RecordError, match="no such grasp"):
        with lib.writer() as w:
            w.delete_grasp("0123456789abcdef")
    with lib.writer() as w:
        w.delete_grasp(gs[0].id)
        with pytest.raises(RecordError):
            w.delete_grasp(gs[0].id)
    assert gs[0].id not in lib.snapshot().grasp_ids
    with lib.writer() as w:
        assert w.add_grasp(gs[0]) == (gs[0].id, True)  # restore
    snap = lib.snapshot()
    assert gs[0].id in snap.grasps and snap.counts["deleted"] == 0
    with lib.writer() as w:  # added and deleted within one writer: never stored
        g = make_grasp(np.random.default_rng(9), hid, oid)
        w.add_grasp(g)
        w.delete_grasp(g.id)
    assert g.id not in lib.snapshot().grasp_ids and not _grep(lib.path, g.id.encode())


# --- index artefacts -----------------------------------------------------------------------------------

def test_index_artifacts(filled, rng):
    lib, *_ = filled
    faiss_blob = rng.integers(0, 255, 1000).astype(np.uint8)
    arrays = {"faiss": faiss_blob, "feats": rng.normal(size=(50, 3)).astype(np.float32),
              "obj/abc/pts": np.ones((4, 3)), "ids": np.array(["a1", "bé"]), "raw": np.array([b"x", b"yz"])}
    id0 = lib.snapshot().id
    with lib.writer() as w:
        w.put_index("main", arrays, {"params_hash": "h", "n": 3})
    snap = lib.snapshot()
    assert snap.id == id0  # an index-only commit keeps the records id
    art = snap.index("main")
    assert art.meta == {"params_hash": "h", "n": 3} and snap.index("other") is None
    assert set(art.arrays) == set(arrays)
    for k, a in arrays.items():
        assert np.array_equal(art.arrays[k], a) and art.arrays[k].dtype == a.dtype, k
    first_file = art.path
    with lib.writer() as w:
        w.put_index("main", {"x": np.zeros(2)}, {"v": 2})
    assert not os.path.exists(first_file)  # the replaced artefact is deleted after the commit
    assert np.array_equal(art.arrays["feats"], arrays["feats"])  # (read before: cached)
    assert lib.snapshot().index("main").meta == {"v": 2}
    with lib.writer() as w:
        w.delete_index("main")
    assert lib.snapshot().index("main") is None and list((lib.path / "index").iterdir()) == []


def test_bad_index_inputs_change_nothing(filled):
    lib, *_ = filled
    before = tree_hash(lib.path)
    bad = [("../x", {}, {}), ("main", {"a": [1, 2]}, {}), ("main", {"a": np.array([object()])}, {}),
           ("main", {"/a": np.zeros(1)}, {}), ("main", {"a": np.zeros(1)}, {"x": object()})]
    for name, arrays, meta in bad:
        with pytest.raises(RecordError):
            with lib.writer() as w:
                w.put_index(name, arrays, meta)
    with pytest.raises(ZeroDivisionError):  # any error in the block: the written temp file goes too
        with lib.writer() as w:
            w.put_index("main", {"a": np.zeros(1)}, {})
            1 / 0  # noqa: B018 - an error inside the with block
    assert tree_hash(lib.path) == before


# --- locking and snapshots -----------------------------------------------------------------------------

def test_second_writer_is_locked_out(filled):
    lib, *_ = filled
    held, release = threading.Event(), threading.Event()

    def hold():
        with lib.writer():
            held.set()
            release.wait(10)

    t = threading.Thread(target=hold)
    t.start()
    try:
        assert held.wait(10)
        with pytest.raises(LibraryLockedError, match=f"pid {os.getpid()}"):
            with lib.writer():
                pass
        t0 = time.monotonic()
        with pytest.raises(LibraryLockedError):
            with lib.writer(timeout=0.3):
                pass
        assert time.monotonic() - t0 >= 0.25
        threading.Timer(0.2, release.set).start()
        with lib.writer(timeout=10) as w:  # waits for the first writer, then gets in
            assert w.snapshot.commit == lib.snapshot().commit
    finally:
        release.set()
        t.join()
    assert (lib.path / "lock").read_bytes() == b""


def test_old_snapshot_reads_while_writer_commits(filled, rng):
    lib, hid, oid, oid2, gs = filled
    old = lib.snapshot()
    with lib.writer() as w:
        new = make_grasp(rng, hid, oid)
        w.add_grasp(new)
        assert new.id not in lib.snapshot().grasp_ids  # uncommitted changes are invisible
    assert new.id not in old.grasp_ids and len(old.grasps) == 12
    assert new.id in lib.snapshot().grasp_ids
    assert lib.snapshot().commit == old.commit + 1


# --- schema, migration, damaged files ------------------------------------------------------------------

def _edit_manifest(lib, **changes):
    p = lib.path / "manifest.json"
    d = json.loads(p.read_text())
    d.update(changes)
    p.write_text(json.dumps(d))


def test_newer_schema_is_refused(filled):
    lib, *_ = filled
    _edit_manifest(lib, schema_version=SCHEMA_VERSION + 1)
    for fn in (lambda: Library.open(lib.path), lib.snapshot, lambda: lib.writer().__enter__()):
        with pytest.raises(SchemaError, match="newer|upgrade grasplib"):
            fn()


def test_migration_from_version_0(filled):
    lib, *_, gs = filled
    _edit_manifest(lib, schema_version=0)
    with pytest.raises(SchemaError, match="migrate"):
        Library.open(lib.path)
    lib2 = Library.migrate(lib.path)
    assert json.loads((lib.path / "manifest.json").read_text())["schema_version"] == SCHEMA_VERSION
    assert lib2.snapshot().grasp_ids == [g.id for g in gs]
    _edit_manifest(lib, schema_version=0)
    assert Library.open(lib.path, migrate=True).snapshot().schema_version == SCHEMA_VERSION


@pytest.mark.parametrize("damage", ["not-json", "not-object", "no-key", "bad-type", "bad-segment-name",
                                    "missing-segment", "truncated-segment", "foreign-hdf5", "not-hdf5",
                                    "wrong-dtype"])
def test_damaged_library_gives_clear_error(filled, damage):
    lib, *_ = filled
    mpath = lib.path / "manifest.json"
    seg = lib.path / json.loads(mpath.read_text())["segments"][0]["file"]
    if damage == "not-json":
        mpath.write_text("{\"format\": ")
    elif damage == "not-object":
        mpath.write_text("[1, 2]")
    elif damage == "no-key":
        d = json.loads(mpath.read_text())
        del d["segments"]
        mpath.write_text(json.dumps(d))
    elif damage == "bad-type":
        _edit_manifest(lib, tombstones="abc")
    elif damage == "bad-segment-name":
        _edit_manifest(lib, segments=[{"file": "../../etc/passwd"}])
    elif damage == "missing-segment":
        seg.unlink()
    elif damage == "truncated-segment":
        data = seg.read_bytes()
        seg.write_bytes(data[: len(data) // 2])
    elif damage == "foreign-hdf5":
        seg.unlink()
        with h5py.File(seg, "w") as f:
            f["x"] = np.arange(3)
    elif damage == "not-hdf5":
        seg.write_bytes(b"hello world" * 100)
    elif damage == "wrong-dtype":
        seg.unlink()
        tables = {k: C.empty_table(k) for k in C.TABLES}
        tables["hands"] = C.hands_table([make_hand()])
        write_tables(seg, tables)
        with h5py.File(seg, "a") as f:
            del f["hands/ids"]
            f["hands/ids"] = np.array([1.5])
    before = tree_hash(lib.path)
    where = seg.name if damage in ("missing-segment", "truncated-segment", "foreign-hdf5", "not-hdf5",
                                   "wrong-dtype") else "manifest.json"
    with pytest.raises(LibraryError, match=where):
        s = lib.snapshot()
        s.hands  # noqa: B018 - columns are read on demand
    with pytest.raises(LibraryError, match=where):
        with lib.writer():
            pass
    problems = validate_library(lib.path)
    assert problems and any(where in p.path or where in p.message for p in problems)
    assert tree_hash(lib.path) == before


def test_not_a_library(tmp_path):
    with pytest.raises(LibraryError, match="not a grasplib library"):
        Library.open(tmp_path)
    (tmp_path / "x.txt").write_text("precious")
    with pytest.raises(LibraryError, match="not empty"):
        Library.create(tmp_path)
    lib = Library.open(tmp_path / "new", create=True)
    with pytest.raises(LibraryError, match="already exists"):
        Library.create(lib.path)
    assert Library.create(lib.path, exist_ok=True).snapshot().commit == 0


# --- bad input -----------------------------------------------------------------------------------------

def test_bad_records_change_nothing(filled, rng):
    lib, hid, oid, oid2, gs = filled
    before = tree_hash(lib.path)
    g = make_grasp(rng, hid, oid)
    nan_pose = g.wrist_pose.copy()
    nan_pose[0, 3] = np.nan
    obj = make_object(rng)
    bad = [
        GraspRecord(**{**g.__dict__, "wrist_pose": nan_pose}),
        GraspRecord(**{**g.__dict__, "wrist_pose": np.eye(3)}),
        GraspRecord(**{**g.__dict__, "contact_points": g.contact_points[:, :2]}),
        GraspRecord(**{**g.__dict__, "contact_points": g.contact_points.astype(np.complex128)}),
        GraspRecord(**{**g.__dict__, "contact_sites": g.contact_sites.astype(np.float64)}),
        GraspRecord(**{**g.__dict__, "joint_angles": [0.0] * 21}),
        GraspRecord(**{**g.__dict__, "region": 5}),
        ObjectRecord(**{**obj.__dict__, "faces": obj.faces + 1000}),
        ObjectRecord(**{**obj.__dict__, "vertices": obj.vertices[:, :2]}),
        ObjectRecord(**{**obj.__dict__, "regions": {"top": np.ones(3, bool)}}),
        ObjectRecord(**{**obj.__dict__, "name": None}),
        HandRecord(name="x", definition={"nodofs": 1}),
        HandRecord(name="x", definition={"dofs": [], "bad": object()}),
        "not a record",
    ]
    for rec in bad:
        with pytest.raises(RecordError):
            with lib.writer() as w:
                w.add_object(make_object(rng))  # good work in the same writer is discarded too
                if isinstance(rec, HandRecord):
                    w.add_hand(rec)
                elif isinstance(rec, ObjectRecord):
                    w.add_object(rec)
                else:
                    w.add_grasp(rec)
    assert tree_hash(lib.path) == before
    assert validate_library(lib.path) == []


def test_validate_reports_broken_references(filled, rng):
    lib, hid, oid, oid2, gs = filled
    # a segment written behind the library's back, holding a grasp whose hand is not stored
    orphan = make_grasp(rng, "0" * 16, oid)
    rel = "segments/seg-000099.h5"
    tables = {k: C.empty_table(k) for k in C.TABLES}
    tables["grasps"] = C.grasps_table([orphan])
    write_tables(lib.path / rel, tables)
    d = json.loads((lib.path / "manifest.json").read_text())
    digest, size = file_digest(lib.path / rel)
    d["segments"].append({"file": rel, "sha256": digest, "bytes": size})
    d["next_segment"] = 100
    d["tombstones"].append("feedfacefeedface")
    (lib.path / "manifest.json").write_text(json.dumps(d))
    problems = validate_library(lib.path)
    msgs = {(p.record, p.message.split(",")[0]) for p in problems}
    assert any(r == orphan.id and "hand" in m for r, m in msgs)
    assert any(r == "feedfacefeedface" for r, m in msgs)
    assert len(problems) == 2


# --- CLI -----------------------------------------------------------------------------------------------

def test_cli_init_info_validate(tmp_path, capsys, rng):
    from grasplib.cli import main

    d = str(tmp_path / "lib")
    assert main(["init", "--library", d]) == 0
    with Library.open(d).writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng))
        for _ in range(3):
            w.add_grasp(make_grasp(rng, hid, oid))
    capsys.readouterr()
    assert main(["info", "--library", d, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["hands"], info["objects"], info["grasps"], info["segments"], info["deleted"]) == (1, 1, 3, 1, 0)
    assert info["schema_version"] == SCHEMA_VERSION and info["disk_bytes"] > 0
    assert info["index"]["state"] in ("missing", "unknown")
    assert main(["info", "--library", d]) == 0
    assert "3 grasps" in capsys.readouterr().out
    assert main(["validate", "--library", d]) == 0
    assert main(["compact", "--library", d]) == 0
    (tmp_path / "lib" / "segments").joinpath(os.listdir(tmp_path / "lib" / "segments")[0]).write_bytes(b"junk")
    capsys.readouterr()
    assert main(["validate", "--library", d]) == 1
    out = capsys.readouterr().out
    assert "checksum" in out or "bytes" in out
    assert main(["info", "--library", str(tmp_path / "nope")]) == EXIT_DATA


# --- many commits, concurrent readers ------------------------------------------------------------------

def test_auto_compaction_keeps_segments_bounded(lib, rng, monkeypatch):
    from grasplib.library import writer as store

    monkeypatch.setattr(store, "AUTO_COMPACT_SEGMENTS", 3)
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng))
    added = []
    for k in range(8):
        with lib.writer() as w:
            g = make_grasp(rng, hid, oid)
            w.add_grasp(g)
            added.append(g)
            if k == 5:
                w.delete_grasp(added[0].id)
        assert len(lib.snapshot().segment_files) <= 3
    snap = lib.snapshot()
    assert snap.grasp_ids == [g.id for g in added[1:]]
    assert validate_library(lib.path) == []


def test_readers_never_see_a_partial_commit(lib, rng):
    """A thread commits (and compacts) while the main thread keeps taking snapshots."""
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng))
    batches = [[make_grasp(rng, hid, oid) for _ in range(10)] for _ in range(12)]
    errors = []

    def write():
        try:
            for k, batch in enumerate(batches):
                with lib.writer(timeout=5) as w:
                    for g in batch:
                        w.add_grasp(g)
                if k % 4 == 3:
                    lib.compact(timeout=5)
        except Exception as e:  # noqa: BLE001 - reported by the main thread
            errors.append(e)

    t = threading.Thread(target=write)
    t.start()
    seen = set()
    while t.is_alive() or not seen:
        with lib.snapshot() as s:
            ids = s.grasp_ids
            assert len(ids) % 10 == 0  # whole batches only
            assert ids == [g.id for b in batches[:len(ids) // 10] for g in b]
            assert all(s.grasps[i].id == i for i in ids[-10:])
            seen.add(len(ids))
    t.join()
    assert not errors
    assert len(lib.snapshot().grasp_ids) == 120 and len(seen) > 1


def test_lock_names_the_holding_process(filled):
    import multiprocessing as mp

    lib, *_ = filled
    ctx = mp.get_context("fork")
    held, release = ctx.Event(), ctx.Event()

    def hold():
        with lib.writer():
            held.set()
            release.wait(10)
        os._exit(0)

    p = ctx.Process(target=hold)
    p.start()
    try:
        assert held.wait(10)
        with pytest.raises(LibraryLockedError, match=f"pid {p.pid}") as e:
            with lib.writer():
                pass
        assert e.value.exit_code == 3
    finally:
        release.set()
        p.join(10)
    with lib.writer(timeout=1):  # released by the holder's exit
        pass


def test_ycb_mesh_round_trip(ycb_dir, tmp_path):
    import trimesh

    obj_dir = sorted(p for p in ycb_dir.iterdir() if (p / "textured.obj").is_file())[0]
    mesh = trimesh.load(obj_dir / "textured.obj", force="mesh", process=False)
    faces = np.asarray(mesh.faces, np.int64)
    top = np.asarray(mesh.triangles_center[:, 2] > np.median(mesh.triangles_center[:, 2]))
    rec = ObjectRecord(name=obj_dir.name, vertices=np.asarray(mesh.vertices, np.float64), faces=faces,
                       mass=0.1, source=str(obj_dir / "textured.obj"), regions={"top": top})
    lib = Library.create(tmp_path / "lib")
    with lib.writer() as w:
        oid, added = w.add_object(rec)
    back = lib.snapshot().objects[oid]
    assert added and back.id == oid
    assert np.array_equal(back.vertices, rec.vertices) and np.array_equal(back.faces, faces)
    assert np.array_equal(back.regions["top"], top)


@pytest.mark.parametrize("damage", ["truncated", "missing"])
def test_damaged_index_fails_only_its_reader_and_can_be_replaced(filled, damage):
    lib, *_, gs = filled
    with lib.writer() as w:
        w.put_index("main", {"x": np.arange(1000)}, {"v": 1})
    p = lib.path / lib.snapshot().manifest["indices"]["main"]["file"]
    if damage == "truncated":
        p.write_bytes(p.read_bytes()[:100])
    else:
        p.unlink()
    snap = lib.snapshot()
    assert snap.grasp_ids == [g.id for g in gs]  # records still read
    with pytest.raises(LibraryError, match=p.name):
        snap.index("main")
    assert any(p.name in q.path or p.name in q.message for q in validate_library(lib.path))
    with lib.writer() as w:  # a rebuild replaces it
        w.put_index("main", {"x": np.arange(3)}, {"v": 2})
    assert np.array_equal(lib.snapshot().index("main").arrays["x"], np.arange(3))
    assert validate_library(lib.path) == []

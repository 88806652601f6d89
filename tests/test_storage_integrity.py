"""Issue 16: checksums over everything stored, manifest invariants, migration, disk-full clean-up, stale
index commits, repair.

Bit flips: every flip anywhere in any stored file (segments and index artefacts) is caught by
``validate`` and refused by every reader (a snapshot refuses a damaged segment; ``Snapshot.index`` a
damaged artefact), so no query can answer from damaged bytes. The default run flips a few dozen bits;
``-m slow`` runs the full 240.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil

import numpy as np
import pytest
from test_library_helpers import make_grasp, make_hand, make_object

from grasplib.errors import ChecksumError, LibraryError, SchemaError, StaleIndexError
from grasplib.library import Library, checksum, validate_library
from grasplib.library import writer as store
from grasplib.library.manifest import read_manifest


def tree_hash(root) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _build(path, rng, n_grasps=30):
    lib = Library.create(path)
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng, n_faces=120))
        gs = [make_grasp(rng, hid, oid) for _ in range(n_grasps)]
        for g in gs:
            w.add_grasp(g)
    with lib.writer() as w:  # a second segment and two index artefacts
        oid2, _ = w.add_object(make_object(rng, n_faces=60, name="other"))
        for _ in range(5):
            w.add_grasp(make_grasp(rng, hid, oid2))
        w.put_index("main", {"x": np.arange(200, dtype=np.float64), "names": np.array(["a", "b"])},
                    {"snapshot_id": "x"})
        w.put_index("seg-1", {"faiss": np.arange(3000, dtype=np.uint8)}, {"v": 1})
    return lib


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("integrity") / "lib", np.random.default_rng(3)).path


def _copy(base, tmp_path, name="lib"):
    dst = tmp_path / name
    shutil.copytree(base, dst)
    return dst


def test_manifest_lists_a_digest_of_every_file(base):
    d = json.loads((base / "manifest.json").read_text())
    assert d["schema_version"] == 2
    entries = d["segments"] + list(d["indices"].values())
    assert len(entries) == 4
    for e in entries:
        assert (e["sha256"], e["bytes"]) == checksum.file_digest(base / e["file"])
    assert validate_library(base) == []


def _flip_trials(base, tmp_path, n, seed):
    rng = np.random.default_rng(seed)
    m = read_manifest(base)
    files = m.files()
    caught = 0
    for k in range(n):
        path = _copy(base, tmp_path, f"t{k}")
        rel = files[k % len(files)]  # every file, in turn
        p = path / rel
        data = bytearray(p.read_bytes())
        i = int(rng.integers(len(data)))
        data[i] ^= 1 << int(rng.integers(8))
        p.write_bytes(bytes(data))
        problems = validate_library(path)
        assert problems and any(rel.split("/")[-1] in pr.path for pr in problems), (rel, i)
        if rel.startswith("segments/"):
            with pytest.raises(ChecksumError, match=rel.split("/")[-1]):
                Library.open(path).snapshot()
        else:
            name = next(n for n, e in m.indices.items() if e["file"] == rel)
            with Library.open(path).snapshot() as snap:  # records still readable; the artefact refused
                assert len(snap.grasp_ids) == 35
                with pytest.raises(ChecksumError, match="checksum"):
                    snap.index(name)
        caught += 1
        shutil.rmtree(path)
    return caught


def test_bit_flips_are_all_caught(base, tmp_path):
    assert _flip_trials(base, tmp_path, 24, seed=0) == 24


@pytest.mark.slow
def test_bit_flips_are_all_caught_240(base, tmp_path):
    assert _flip_trials(base, tmp_path, 240, seed=1) == 240


def test_truncation_and_size_change_caught(base, tmp_path):
    path = _copy(base, tmp_path)
    seg = path / read_manifest(path).segments[0]["file"]
    seg.write_bytes(seg.read_bytes() + b"\0")
    with pytest.raises(ChecksumError, match="bytes"):
        Library.open(path).snapshot()
    assert any("bytes" in p.message for p in validate_library(path))


def test_cache_is_per_file_version(base, tmp_path):
    """A second snapshot costs a stat per file; a rewritten file (new inode) is hashed again."""
    path = _copy(base, tmp_path)
    Library.open(path).snapshot().close()
    seg = path / read_manifest(path).segments[0]["file"]
    data = bytearray(seg.read_bytes())
    data[len(data) // 2] ^= 0x10
    seg.unlink()
    seg.write_bytes(bytes(data))  # a new file version: new inode
    with pytest.raises(ChecksumError):
        Library.open(path).snapshot()


def _stamps(folder):
    return sorted(folder.glob("*.json")) if folder.is_dir() else []


def test_verified_stamps_skip_the_hash_once_per_file_version(base, tmp_path, monkeypatch):
    """Across processes (the in-process cache cleared), a verified file version is not hashed again; a
    changed file (even with its size and mtime restored) is hashed again and refused; validate hashes
    everything regardless of stamps."""
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "cache" / "verified"
    path = _copy(base, tmp_path)
    Library.open(path).snapshot().close()
    n_files = len(read_manifest(path).files())
    assert len(_stamps(folder)) == n_files  # every file verified at open, each left a stamp
    hashed = []
    real = checksum.file_digest
    monkeypatch.setattr(checksum, "file_digest", lambda p: hashed.append(str(p)) or real(p))
    checksum.clear_cache()  # a new process
    with Library.open(path).snapshot() as snap:
        snap.index("main")
    assert hashed == []
    # corrupt a segment in place, keeping its size and mtime: its ctime changes, the stamp no longer applies
    seg = path / read_manifest(path).segments[0]["file"]
    st = seg.stat()
    data = bytearray(seg.read_bytes())
    data[len(data) // 3] ^= 0x04
    with open(seg, "r+b") as f:
        f.write(bytes(data))
    os.utime(seg, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert seg.stat().st_mtime_ns == st.st_mtime_ns and seg.stat().st_size == st.st_size
    checksum.clear_cache()
    with pytest.raises(ChecksumError, match="checksum"):
        Library.open(path).snapshot()
    assert any(str(seg) == h for h in hashed)
    hashed.clear()
    assert validate_library(path)  # validate ignores stamps: hashes every file
    assert len(hashed) >= n_files


def test_verified_stamps_can_be_disabled(base, tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("GRASPLIB_VERIFY_STAMPS", "0")
    path = _copy(base, tmp_path)
    Library.open(path).snapshot().close()
    assert _stamps(tmp_path / "cache" / "verified") == []


def test_verified_stamps_stay_one_per_path_and_prune_drops_gone_files(tmp_path, monkeypatch):
    """Re-verifying a rewritten file replaces its stamp (the folder does not grow with file versions);
    prune_stamps removes stamps of deleted files and stamps not named for their path (an older layout)."""
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "cache" / "verified"
    f = tmp_path / "data.bin"
    for k in range(3):  # three versions of one file, each verified
        f.write_bytes(bytes([k]) * 100)
        digest, _ = checksum.file_digest(f)
        checksum.write_stamp(f, digest, f.stat())
        assert checksum.stamped(f, digest)
    assert len(_stamps(folder)) == 1
    g = tmp_path / "gone.bin"
    g.write_bytes(b"x")
    checksum.write_stamp(g, checksum.file_digest(g)[0], g.stat())
    (folder / ("0" * 40 + ".json")).write_text(open(_stamps(folder)[0]).read())  # misnamed copy
    (folder / ("1" * 40 + ".json")).write_text("not json")
    g.unlink()
    assert len(_stamps(folder)) == 4
    assert checksum.prune_stamps() == 3
    assert len(_stamps(folder)) == 1 and checksum.stamped(f, checksum.file_digest(f)[0])


# --- manifest invariants --------------------------------------------------------------------------------

def _edit(path, **changes):
    d = json.loads((path / "manifest.json").read_text())
    d.update(changes)
    (path / "manifest.json").write_text(json.dumps(d))


@pytest.mark.parametrize("value", [1, 2, 0, -1])
def test_bad_next_segment_is_refused_reported_and_repaired(base, tmp_path, value, rng):
    path = _copy(base, tmp_path)
    with Library.open(path).snapshot() as s:
        grasps = set(s.grasp_ids)
    _edit(path, next_segment=value)
    before = tree_hash(path)
    with pytest.raises(LibraryError, match="next_segment"):
        Library.open(path)
    problems = validate_library(path)
    assert len(problems) == 1 and "next_segment" in problems[0].message
    assert tree_hash(path) == before
    from grasplib.library.repair import repair_library

    done = repair_library(path)
    assert any("next_segment" in d for d in done)
    assert validate_library(path) == []
    lib = Library.open(path)
    with lib.writer() as w:  # the next commit writes a new segment and loses nothing
        hid = w.snapshot.hand_ids[0]
        oid = w.snapshot.object_ids[0]
        w.add_grasp(make_grasp(rng, hid, oid))
    with lib.snapshot() as s:
        assert grasps < set(s.grasp_ids) and len(s.grasp_ids) == len(grasps) + 1
    assert validate_library(path) == []


def test_writer_never_publishes_over_a_live_file(base, tmp_path, monkeypatch, rng):
    """Defence in depth: even if the manifest check were bypassed, the writer refuses a live name."""
    from grasplib.library import manifest as M

    path = _copy(base, tmp_path)
    _edit(path, next_segment=1)
    monkeypatch.setattr(M, "_check_invariants", lambda m, p: None)
    before = tree_hash(path)
    with pytest.raises(LibraryError, match="live"):
        with Library.open(path).writer() as w:
            w.add_grasp(make_grasp(rng, w.snapshot.hand_ids[0], w.snapshot.object_ids[0]))
    assert tree_hash(path) == before


@pytest.mark.parametrize("edit", [{"commit": -3}, {"records_id": "zz"}, {"commit": 0}])
def test_other_invariants(base, tmp_path, edit):
    path = _copy(base, tmp_path)
    _edit(path, **edit)  # commit 0 is below the commit the index files were written at
    with pytest.raises(LibraryError, match="malformed manifest"):
        Library.open(path)
    assert len(validate_library(path)) == 1


def test_missing_digest_in_a_schema2_manifest_is_refused(base, tmp_path):
    path = _copy(base, tmp_path)
    d = json.loads((path / "manifest.json").read_text())
    del d["segments"][0]["sha256"]
    (path / "manifest.json").write_text(json.dumps(d))
    with pytest.raises(LibraryError, match="sha256"):
        Library.open(path)


# --- migration ------------------------------------------------------------------------------------------

def test_schema1_library_migrates_to_checksums(base, tmp_path):
    path = _copy(base, tmp_path)
    d = json.loads((path / "manifest.json").read_text())
    for e in d["segments"] + list(d["indices"].values()):
        del e["sha256"], e["bytes"]
    d["schema_version"] = 1
    (path / "manifest.json").write_text(json.dumps(d))
    with pytest.raises(SchemaError, match="migrate"):
        Library.open(path)
    lib = Library.open(path, migrate=True)
    m = json.loads((path / "manifest.json").read_text())
    assert m["schema_version"] == 2 and all("sha256" in e for e in m["segments"])
    assert validate_library(lib.path) == []
    with lib.snapshot() as s:
        assert len(s.grasp_ids) == 35


# --- disk full, stale index commits ---------------------------------------------------------------------

def test_disk_full_while_writing_the_manifest(base, tmp_path, rng):
    path = _copy(base, tmp_path)
    lib = Library.open(path)
    before = tree_hash(path)

    def hook(name):
        if name == "manifest:tmp-written":
            raise OSError(errno.ENOSPC, "No space left on device")
    store._fault_hook = hook
    try:
        with pytest.raises(LibraryError, match="manifest.json.*No space left"):
            with lib.writer() as w:
                w.add_grasp(make_grasp(rng, w.snapshot.hand_ids[0], w.snapshot.object_ids[0]))
                w.put_index("main", {"x": np.arange(5)}, {})
    finally:
        store._fault_hook = None
    assert tree_hash(path) == before  # no .tmp-manifest, no unreferenced segment or index file


def test_disk_full_while_writing_a_segment(base, tmp_path, rng, monkeypatch):
    path = _copy(base, tmp_path)
    before = tree_hash(path)

    def full(p, tables):
        open(p, "wb").write(b"partial")
        raise RuntimeError("Can't write data (file write failed: errno = 28, No space left on device)")
    monkeypatch.setattr(store, "write_tables", full)
    with pytest.raises(LibraryError, match=r"seg-000003\.h5.*No space left"):
        with Library.open(path).writer() as w:
            w.add_grasp(make_grasp(rng, w.snapshot.hand_ids[0], w.snapshot.object_ids[0]))
    assert tree_hash(path) == before


def test_index_from_older_records_is_refused_at_commit(base, tmp_path, rng):
    path = _copy(base, tmp_path)
    lib = Library.open(path)
    with lib.snapshot() as s:
        built_from = s.id
    with lib.writer() as w:  # an ingest commits while the index is being built
        w.add_grasp(make_grasp(rng, w.snapshot.hand_ids[0], w.snapshot.object_ids[0]))
    before = tree_hash(path)
    with pytest.raises(StaleIndexError, match="another writer committed"):
        with lib.writer() as w:
            w.put_index("main", {"x": np.arange(3)}, {"snapshot_id": built_from}, expect_snapshot=built_from)
    assert tree_hash(path) == before
    # and when this writer itself changes the records after put_index
    with lib.snapshot() as s:
        now = s.id
    with pytest.raises(StaleIndexError):
        with lib.writer() as w:
            w.put_index("main", {"x": np.arange(3)}, {}, expect_snapshot=now)
            w.add_grasp(make_grasp(rng, w.snapshot.hand_ids[0], w.snapshot.object_ids[0]))
    assert tree_hash(path) == before
    with lib.writer() as w:  # built from the current records: stored
        w.put_index("main", {"x": np.arange(3)}, {}, expect_snapshot=now)
    assert validate_library(path) == []


def test_index_build_overlapping_an_ingest_is_refused(tmp_path, monkeypatch, rng):
    """`index build` re-checks at commit: records committed during the build make it refuse (exit 4)."""
    from grasplib.cli import main
    from grasplib.library import store as S

    scene = _scene_library(tmp_path / "lib")
    real = S.Library.writer
    raced = []

    def writer(self, timeout=0.0):
        if not raced:  # the build's commit: another writer commits records just before it
            raced.append(1)
            with real(self) as w:
                w.delete_grasp(w.snapshot.grasp_ids[0])
        return real(self, timeout)
    monkeypatch.setattr(S.Library, "writer", writer)
    rc = main(["index", "build", "--library", str(scene), "--no-progress"])
    assert rc == 4
    assert not json.loads((scene / "manifest.json").read_text())["indices"]  # nothing stored
    assert validate_library(scene) == []


def _scene_library(path):
    """A real one-grasp library ingested from the bad-input corpus's good manifest."""
    from test_ingest_bad import BAD, _generate

    from grasplib.cli import main

    data = path.parent / "data"
    shutil.copytree(BAD, data)
    _generate(data)
    assert main(["ingest", str(data / "m_good.toml"), "--library", str(path), "--no-progress"]) == 0
    return path


# --- init and repair ------------------------------------------------------------------------------------

def test_init_leftover_of_an_interrupted_init_is_usable(tmp_path):
    from grasplib.cli import main

    d = tmp_path / "lib"
    (d / "segments").mkdir(parents=True)
    (d / "index").mkdir()
    (d / "lock").write_text("12345")
    assert main(["validate", "--library", str(d)]) == 5
    assert main(["init", "--library", str(d)]) == 0
    assert validate_library(d) == []
    # a hidden build folder of a dead init is removed by repair
    ghost = tmp_path / ".lib2.tmp-init-999999999-abcd"
    ghost.mkdir()
    (tmp_path / "lib2").mkdir()
    assert main(["repair", "--library", str(tmp_path / "lib2")]) == 0
    assert not ghost.exists() and validate_library(tmp_path / "lib2") == []


def test_repair_refuses_a_folder_with_other_files(tmp_path):
    from grasplib.cli import main

    d = tmp_path / "x"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    assert main(["repair", "--library", str(d)]) == 5
    assert main(["init", "--library", str(d)]) == 5
    assert (d / "notes.txt").read_text() == "mine" and len(list(d.iterdir())) == 1


def test_repair_drops_a_damaged_index_and_refuses_a_damaged_segment(base, tmp_path):
    from grasplib.library.repair import repair_library

    path = _copy(base, tmp_path)
    m = read_manifest(path)
    p = path / m.indices["seg-1"]["file"]
    p.write_bytes(p.read_bytes()[:-1] + b"\x01")
    (path / "segments" / ".tmp-seg-000009.h5-4242").write_bytes(b"debris")
    done = repair_library(path)
    assert any("seg-1" in d for d in done) and any(".tmp-seg-000009" in d for d in done)
    assert validate_library(path) == []
    assert Library.open(path).snapshot().index_names == ["main"]
    seg = path / m.segments[0]["file"]
    seg.write_bytes(b"x" + seg.read_bytes()[1:])
    before = tree_hash(path)
    with pytest.raises(LibraryError, match="backup"):
        repair_library(path)
    assert tree_hash(path) == before


def test_vectorised_precheck_never_clears_an_invalid_grasp(rng):
    """validate() skips GraspRecord.validate only for rows the column-wise pre-check proves valid."""
    from grasplib.errors import RecordError
    from grasplib.library import columns as C
    from grasplib.library.validate import _grasps_clearly_valid
    from grasplib.library.writer import _hand_counts
    from grasplib.records import GraspRecord

    hand = make_hand()
    hid = hand.id
    counts = {hid: _hand_counts(hand.definition)}
    n_dof, n_sites = counts[hid]
    recs = []
    for k in range(300):
        g = make_grasp(rng, hid, "0" * 16, m=int(rng.integers(3, 9)))
        kw = {f: getattr(g, f) for f in ("hand_id", "object_id", "joint_angles", "wrist_pose", "contact_sites",
                                          "contact_points", "contact_normals", "triangle", "region", "provenance")}
        kw = {k2: (v.copy() if isinstance(v, np.ndarray) else v) for k2, v in kw.items()}
        kind = k % 10
        if kind == 1:
            kw["contact_normals"][0] *= 1 + 10 ** rng.uniform(-8, -4)
        elif kind == 2:
            kw["wrist_pose"][0, 1] += 10 ** rng.uniform(-8, -4)
        elif kind == 3:
            kw["contact_sites"][1] = kw["contact_sites"][0]
        elif kind == 4:
            kw["contact_points"][kw["triangle"][2]] = kw["contact_points"][kw["triangle"][0]] * (1 + 1e-9)
        elif kind == 5:
            kw["joint_angles"][int(rng.integers(n_dof))] = np.nan
        elif kind == 6:
            kw["contact_sites"][-1] = n_sites + int(rng.integers(0, 3))
        elif kind == 7:
            kw["triangle"] = np.array([0, 0, 1], np.int32)
        elif kind == 8:
            kw["wrist_pose"][3, 0] = 1e-7
        recs.append(GraspRecord(**kw))
    t = C.grasps_table(recs)
    clear = _grasps_clearly_valid(t, counts)
    n_invalid = 0
    for rec, ok in zip(recs, clear):
        try:
            rec.validate(n_dof, n_sites)
            valid = True
        except RecordError:
            valid = False
            n_invalid += 1
        assert not (ok and not valid)
    assert n_invalid > 150 and clear.sum() >= 25  # the mutations bite, and valid rows are cleared


def test_init_through_a_symlink_builds_where_it_points(tmp_path):
    target = tmp_path / "real"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    Library.create(link)
    assert link.is_symlink() and (target / "manifest.json").is_file()
    assert validate_library(link) == []

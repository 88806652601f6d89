"""Snapshot records read one by one (a record's rows) against the whole-table read, and fast text decoding."""
from __future__ import annotations

import numpy as np
import pytest
from test_library_helpers import assert_grasps_equal, make_grasp, make_hand, make_object

from grasplib.errors import LibraryError
from grasplib.library import Library
from grasplib.library import columns as C
from grasplib.library import snapshot as S
from grasplib.library.segment import decode_text


@pytest.fixture
def lib3(tmp_path, rng):
    """Three commits (three segments), one grasp deleted: live rows are not raw rows."""
    lib = Library.create(tmp_path / "lib")
    gs = []
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng, name="a", regions=("top",)))
        for k in range(5):
            g = make_grasp(rng, hid, oid, m=3 + k % 3, region=("whole", "top")[k % 2])
            w.add_grasp(g)
            gs.append(g)
    with lib.writer() as w:
        oid2, _ = w.add_object(make_object(rng, n_faces=30, name="b", regions=()))
        for _ in range(4):
            g = make_grasp(rng, hid, oid2, m=4)
            w.add_grasp(g)
            gs.append(g)
    with lib.writer() as w:
        w.delete_grasp(gs[1].id)
        g = make_grasp(rng, hid, oid, m=5)
        w.add_grasp(g)
        gs.append(g)
    return lib, [g for g in gs if g.id != gs[1].id], gs[1].id


def _same_object(a, b):
    assert (a.name, a.mass, a.source, a.units, a.warnings) == (b.name, b.mass, b.source, b.units, b.warnings)
    assert a.vertices.dtype == b.vertices.dtype and np.array_equal(a.vertices, b.vertices)
    assert a.faces.dtype == b.faces.dtype and np.array_equal(a.faces, b.faces)
    assert set(a.regions) == set(b.regions) and all(np.array_equal(a.regions[k], b.regions[k]) for k in a.regions)


def test_one_by_one_equals_the_whole_table(lib3):
    lib, gs, dead = lib3
    snap = lib.snapshot()
    assert len(snap._segments) == 3
    bulk = C.grasps_from_table(lib.snapshot().table("grasps"))
    assert list(snap.grasps) == [g.id for g in gs] == list(bulk)
    for g in reversed(gs):  # any order: each lookup finds its own rows
        rec = snap.grasps[g.id]
        assert_grasps_equal(rec, bulk[g.id])
        assert_grasps_equal(rec, g)
        assert rec.id == g.id
        assert type(rec.provenance.frame) is int and isinstance(rec.hand_id, str)
        with pytest.raises(ValueError):
            rec.contact_points[0, 0] = 1.0  # read-only, as the whole-table records are
    assert snap.grasps._all is None  # no whole-table read happened
    assert dead not in snap.grasps and "nope" not in snap.grasps
    with pytest.raises(KeyError):
        snap.grasps[dead]
    objs = C.objects_from_table(lib.snapshot().table("objects"), lib.snapshot().regions)
    for oid in snap.object_ids:
        _same_object(snap.objects[oid], objs[oid])
        assert snap.objects[oid].id == oid
    assert snap.object_names() == {oid: o.name for oid, o in objs.items()}


def test_many_lookups_switch_to_one_table_read(lib3, monkeypatch):
    lib, gs, _ = lib3
    monkeypatch.setattr(S, "_BULK_AFTER", 2)
    snap = lib.snapshot()
    first = [snap.grasps[g.id] for g in gs[:2]]
    assert snap.grasps._all is None
    third = snap.grasps[gs[2].id]  # the third lookup reads the table
    assert snap.grasps._all is not None and len(snap.grasps._all) == len(gs)
    assert snap.grasps[gs[0].id] is first[0] and snap.grasps[gs[2].id] is third  # records handed out stay
    for g in gs:
        assert_grasps_equal(snap.grasps[g.id], g)
    # values() / items() read the table at once
    snap2 = lib.snapshot()
    assert [r.id for r in snap2.grasps.values()] == [g.id for g in gs]
    assert dict(snap2.grasps.items()).keys() == {g.id for g in gs}


def test_rows_out_of_range_are_refused(lib3):
    lib, *_ = lib3
    seg = lib.snapshot()._segments[0]
    n = seg.counts["grasps"]
    assert seg.read_rows("grasps", "frames", 0, n).shape == (n,)
    with pytest.raises(LibraryError, match="rows"):
        seg.read_rows("grasps", "frames", 0, n + 1)
    with pytest.raises(LibraryError):
        seg.read_rows("grasps", "contact_offsets", 0, 1)  # offsets columns are read whole


def test_decode_text():
    raw = np.array([b"caf\xc3\xa9", b"", b"x"], dtype=object)
    out = decode_text(raw)
    assert out.dtype == object and out.tolist() == ["café", "", "x"]
    assert decode_text(np.array([b"a\x00b", b"c"], dtype=object)).tolist() == ["a\x00b", "c"]  # a NUL inside
    assert decode_text(np.zeros(0, dtype=object)).shape == (0,)
    assert decode_text(raw.reshape(3, 1)).shape == (3, 1)
    with pytest.raises(UnicodeDecodeError):
        decode_text(np.array([b"ok", b"\xff"], dtype=object))


def test_large_index_arrays_are_mapped_small_ones_read(tmp_path, monkeypatch):
    import h5py

    from grasplib.library.snapshot import _MAP_MIN_BYTES, LazyArrays

    big = np.arange(_MAP_MIN_BYTES // 8 + 10, dtype=np.int64)
    path = tmp_path / "a.h5"
    with h5py.File(path, "w") as f:
        f["big"] = big
        f["small"] = np.arange(5.0)
        f.create_dataset("packed", data=big, chunks=(4096,), compression="gzip")
        f["g/feats"] = np.ones((len(big), 3), np.float32)
    with h5py.File(path, "r") as f:
        arrays = LazyArrays(f, str(path))
        a = arrays["big"]
        assert isinstance(a.base, np.memmap) and type(a) is np.ndarray  # mapped, a plain array
        assert np.array_equal(a, big) and a.dtype == big.dtype and not a.flags.writeable
        assert np.array_equal(arrays["g/feats"], np.ones((len(big), 3), np.float32))
        assert isinstance(arrays["g/feats"].base, np.memmap)
        for key in ("small", "packed"):  # too small to map, or not stored plainly: read
            assert not isinstance(arrays[key].base, np.memmap) and not arrays[key].flags.writeable
        assert np.array_equal(arrays["packed"], big)
        monkeypatch.setenv("GRASPLIB_MMAP", "0")
        off = LazyArrays(f, str(path))["big"]
        assert not isinstance(off.base, np.memmap) and np.array_equal(off, big)

"""Index segments: an update appends one small segment, the merged index equals a full rebuild, compaction."""
from __future__ import annotations

import numpy as np

from grasplib.indexdata import INDEX_NAME, SEGMENT_PREFIX, index_status, load_index
from index import build
from tests.test_index_library import FAST, assert_same_index, make_grasp, make_library


def _segments(lib):
    return [n for n in lib.snapshot().index_names if n.startswith(SEGMENT_PREFIX)]


def _full_rebuild_equals(lib, params=FAST):
    inc = load_index(lib.snapshot(), params)
    rep = build(lib, params, progress=False, force=True)
    assert rep.mode == "full"
    assert_same_index(inc, load_index(lib.snapshot(), params))
    assert len(_segments(lib)) == 1  # a full build drops every older segment


def test_add_appends_a_small_segment(tmp_path):
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=12)
    full = build(lib, FAST, progress=False)
    assert full.n_segments == 1 and _segments(lib) == [SEGMENT_PREFIX + "000001"]
    base_file = lib.snapshot().index(SEGMENT_PREFIX + "000001").path
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[0], meshes[0], rng))
    rep = build(lib, FAST, progress=False)
    assert rep.mode == "incremental" and rep.added == 1 and rep.n_segments == 2
    # the base segment is untouched (same file), the new one holds one pose
    snap = lib.snapshot()
    assert snap.index(SEGMENT_PREFIX + "000001").path == base_file
    seg = snap.index(SEGMENT_PREFIX + "000002")
    assert len(seg.arrays["eps"]) == 1
    # HDF5 files cost ~1.5 kB per array, so a 1-pose segment is mostly overhead: what matters is that its arrays
    # hold the added pose only (and the sparse deltas), never the library
    assert rep.bytes_written < full.bytes_written
    assert len(seg.arrays["pose_feats"]) == 56
    # the kept poses' denominators change by the new pose's matches: counted on read, not written
    stored = np.asarray(snap.index(SEGMENT_PREFIX + "000001").arrays["denominator"])
    merged = load_index(snap, FAST)
    kept_rows = np.concatenate([np.arange(merged.offsets[i], merged.offsets[i + 1]) for i in range(12)])
    assert (merged.denominator[kept_rows] > stored).any() and (merged.denominator[kept_rows] >= stored).all()
    assert index_status(snap, FAST)[0] == "fresh"
    assert "2 segments" in index_status(snap, FAST)[1]
    _full_rebuild_equals(lib)


def test_remove_and_add_then_compact(tmp_path):
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=12)
    build(lib, FAST, progress=False)
    for step in range(3):
        with lib.writer() as w:
            w.delete_grasp(lib.snapshot().grasp_ids[step])
            w.add_grasp(make_grasp(oids[step % 3], meshes[step % 3], rng, region="top"))
        rep = build(lib, FAST, progress=False)
        assert rep.mode == "incremental" and rep.removed == 1 and rep.added == 1
    assert len(_segments(lib)) == 4
    before = load_index(lib.snapshot(), FAST)
    rep = build(lib, FAST, progress=False, compact=True)
    assert rep.mode == "compacted" and rep.n_segments == 1 and len(_segments(lib)) == 1
    assert_same_index(before, load_index(lib.snapshot(), FAST))
    _full_rebuild_equals(lib)


def test_auto_compaction(tmp_path):
    params = FAST.replace(index_max_segments=2)
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=9)
    build(lib, params, progress=False)
    modes = []
    for step in range(3):
        with lib.writer() as w:
            w.add_grasp(make_grasp(oids[step % 3], meshes[step % 3], rng))
        modes.append(build(lib, params, progress=False).mode)
    # 2 segments are allowed; the update making a third merges them all into one
    assert modes == ["incremental", "incremental+compacted", "incremental"]
    assert len(_segments(lib)) == 2
    _full_rebuild_equals(lib, params)


def test_root_meta_is_small(tmp_path):
    """The manifest holds no per-pose lists: a commit adding a segment rewrites O(segments) bytes of it."""
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=12)
    build(lib, FAST, progress=False)
    meta = lib.snapshot().index(INDEX_NAME).meta
    assert "grasp_ids" not in meta and meta["n_poses"] == 12
    ids = np.asarray(lib.snapshot().index(SEGMENT_PREFIX + "000001").arrays["grasp_ids"]).astype(str)
    assert sorted(ids) == sorted(lib.snapshot().grasp_ids)


def test_hnsw_prefilter_beyond_the_flat_size(tmp_path):
    """Past prefilter_flat_max_poses the descriptors go into an HNSW graph with its recall stored; the top
    K stays exactly the exhaustive one (the bound certifies it), also after an appended segment."""
    from grasplib.indexdata import QueryFeatures
    from index import synthetic

    params = FAST.replace(prefilter_flat_max_poses=10, prefilter_recall_queries=20)
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=30)
    build(lib, params, progress=False)
    meta = lib.snapshot().index(INDEX_NAME).meta["prefilter"]
    assert meta["kind"] == "hnsw" and 0.0 <= meta["recall_at_5"] <= 1.0 and meta["recall_queries"] == 20
    assert meta["artefact"] in lib.snapshot().index_names
    assert "pre-filter hnsw" in index_status(lib.snapshot(), params)[1]
    with lib.writer() as w:
        w.delete_grasp(lib.snapshot().grasp_ids[3])
        w.add_grasp(make_grasp(oids[1], meshes[1], rng))
    assert build(lib, params, progress=False).mode == "incremental"
    index = load_index(lib.snapshot(), params)
    q = QueryFeatures(synthetic.primitive("sphere", 0.03), None, params, np.random.default_rng(3))
    full = index.score(q)
    for top in (1, 5):
        pre = index.score(q, top=top, prefilter=True)
        np.testing.assert_array_equal(pre["pose"].to_numpy(), full["pose"].to_numpy()[:top])
    # a full rebuild replaces the graph artefact
    old = meta["artefact"]
    build(lib, params, progress=False, force=True)
    assert old not in lib.snapshot().index_names


def test_status_reports_the_estimator(tmp_path):
    params = FAST.replace(index_den_sample=0.5)
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=9)
    build(lib, params, progress=False)
    state, reason = index_status(lib.snapshot(), params)
    assert state == "fresh" and "ESTIMATED from a 0.5 sample" in reason and "median" in reason
    # the exact default sees the estimated index as stale (a different build)
    assert "index_den_sample" in index_status(lib.snapshot(), FAST)[1]
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[0], meshes[0], rng))
    build(lib, params, progress=False)
    assert "ESTIMATED" in index_status(lib.snapshot(), params)[1]
    assert load_index(lib.snapshot(), params).n_poses == 10


def test_lazy_mapping_computes_on_first_use_only():
    from grasplib.indexdata import LazyMapping

    calls = []
    m = LazyMapping({"a": np.zeros(2), "b": lambda: calls.append(1) or np.ones(3)})
    assert "b" in m and len(m) == 2 and not calls  # membership and size do not compute
    assert m["b"].tolist() == [1, 1, 1] and m["b"].tolist() == [1, 1, 1] and calls == [1]


def test_update_reads_only_the_added_grasps_contacts(tmp_path):
    from index.build import grasp_contacts

    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=5)
    snap = lib.snapshot()
    ids = snap.grasp_ids[3:0:-1]
    for got, gid in zip(grasp_contacts(snap, ids), ids):
        rec = snap.grasps[gid]
        assert got.id == gid and got.object_id == rec.object_id and got.region == rec.region
        np.testing.assert_array_equal(got.contact_points, rec.contact_points)
        np.testing.assert_array_equal(got.contact_normals, rec.contact_normals)


def test_one_segment_stores_its_weights_and_descriptors(tmp_path):
    """A full build and a compaction store the weights, W and descriptors in their one segment; a reader uses
    them, bit for bit what it computes from the counts (an index without them: computed, as before; after an
    appended segment: computed from the merged counts); ``--compact`` adds them to an older one-segment index."""
    from grasplib.indexdata import BASE_ARRAYS, IndexState, read_state

    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=12)
    build(lib, FAST, progress=False)
    state = read_state(lib.snapshot())
    assert state.stored_base() is not None
    stored, _ = state.merged(FAST)
    # the same state without the stored arrays (an index written before they were): computed from the counts
    parts = [{k: v for k, v in p.items() if k not in BASE_ARRAYS} for p in state._parts]
    old = IndexState(state.meta, state.names, parts, {"bin_centres": state.bin_centres})
    assert old.stored_base() is None
    computed, _ = old.merged(FAST)
    for key in ("weights", "W", "descriptors"):
        a, b = np.asarray(stored[key]), np.asarray(computed[key])
        assert a.dtype == b.dtype and np.array_equal(a, b), key
    np.testing.assert_array_equal(stored["numerator"], computed["numerator"])  # still readable on demand
    np.testing.assert_array_equal(stored["denominator"], computed["denominator"])
    # an appended segment changes the denominators: the stored base is not used, and the merged index is a
    # full rebuild's
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[0], meshes[0], rng))
    build(lib, FAST, progress=False)
    assert read_state(lib.snapshot()).stored_base() is None
    before = load_index(lib.snapshot(), FAST)
    build(lib, FAST, progress=False, compact=True)
    after = read_state(lib.snapshot())
    assert after.n_segments == 1 and after.stored_base() is not None
    assert_same_index(before, load_index(lib.snapshot(), FAST))
    _full_rebuild_equals(lib)
    # a one-segment index without the arrays: --compact rewrites it with them (a fresh one is left alone)
    assert build(lib, FAST, progress=False, compact=True).mode == "up-to-date"


def test_compact_adds_the_stored_arrays_to_an_older_index(tmp_path, monkeypatch):
    """An index written before the weights and descriptors were stored opens (computing them) and
    ``index build --compact`` rewrites its one segment with them; the scores do not change."""
    from grasplib.indexdata import read_state
    from index import segments

    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=9)
    with monkeypatch.context() as m:
        m.setattr(segments, "_with_base", lambda seg, bins, params: seg)  # what an older build wrote
        build(lib, FAST, progress=False)
    assert read_state(lib.snapshot()).stored_base() is None
    before = load_index(lib.snapshot(), FAST)
    rep = build(lib, FAST, progress=False, compact=True)
    assert rep.mode == "compacted" and read_state(lib.snapshot()).stored_base() is not None
    after = load_index(lib.snapshot(), FAST)
    assert_same_index(before, after)
    for key in ("weights", "W", "descriptors"):
        np.testing.assert_array_equal(np.asarray(before._arrays[key]), np.asarray(after._arrays[key]), key)


def test_names_are_stored_as_ascii_bytes_when_they_can_be(tmp_path):
    """Segment names (ids, regions) are fixed-width ASCII bytes when every one is ASCII (fast to read), str
    otherwise; readers get str either way."""
    from grasplib.indexdata import read_state
    from index.segments import _text

    assert _text(["ab12", "c"]).dtype.kind == "S" and _text(["top", "poignée"]).dtype.kind == "U"
    assert _text([]).dtype.kind == "S" and _text(["poignée"]).tolist() == ["poignée"]
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=6)
    build(lib, FAST, progress=False)
    snap = lib.snapshot()
    seg = snap.index(SEGMENT_PREFIX + "000001").arrays
    assert all(np.asarray(seg[k]).dtype.kind == "S" for k in ("grasp_ids", "object_ids", "regions"))
    state = read_state(snap)
    assert state.grasp_ids.dtype.kind == "U" and state.live_grasp_ids == list(snap.grasp_ids)
    assert sorted(set(state.regions.tolist())) == sorted({snap.grasps[g].region for g in snap.grasp_ids})

"""Index builds stored in a real library: staleness reasons, incremental builds, region samples, CLI."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from grasplib.errors import StaleIndexError
from grasplib.indexdata import QueryFeatures, index_status, load_index, sample_region
from grasplib.library import Library
from grasplib.params import Params
from grasplib.records import WHOLE, GraspRecord, HandRecord, ObjectRecord, triangle_is_degenerate
from index import build, synthetic

FAST = Params(point_density=2e4, feature_density=1e5)
HAND = HandRecord("test", {"dofs": [f"dof{i}" for i in range(21)], "sites": [f"site{i}" for i in range(38)]})


def make_grasp(object_id, mesh, rng, m=8, region=WHOLE):
    points, normals = synthetic.contacts_on(mesh, m, rng)
    best = max(itertools.combinations(range(m), 3),
               key=lambda t: np.linalg.norm(np.cross(points[t[1]] - points[t[0]], points[t[2]] - points[t[0]])))
    assert not triangle_is_degenerate(*points[list(best)])
    return GraspRecord(hand_id=HAND.id, object_id=object_id, joint_angles=rng.uniform(0, 0.5, 21),
                       wrist_pose=np.eye(4), contact_sites=rng.choice(38, m, replace=False).astype(np.int32),
                       contact_points=points, contact_normals=normals,
                       triangle=np.array(best, np.int32), region=region)


def make_library(path, n_grasps=6, seed=0):
    rng = np.random.default_rng(seed)
    lib = Library.create(path)
    meshes = [synthetic.primitive("sphere", 0.03), synthetic.primitive("box", 0.025),
              synthetic.primitive("cylinder", 0.02)]
    with lib.writer() as w:
        w.add_hand(HAND)
        oids = []
        for i, mesh in enumerate(meshes):
            top = np.asarray(mesh.triangles_center)[:, 2] > 0  # a region: the upper half
            rec = ObjectRecord(name=f"obj{i}", vertices=np.asarray(mesh.vertices, np.float64),
                               faces=np.asarray(mesh.faces, np.int64), mass=0.2, regions={"top": top})
            oids.append(w.add_object(rec)[0])
        for k in range(n_grasps):
            j = k % len(meshes)
            w.add_grasp(make_grasp(oids[j], meshes[j], rng, region="top" if k % 2 else WHOLE))
    return lib, oids, meshes, rng


def test_build_status_and_staleness(tmp_path):
    lib, oids, meshes, rng = make_library(tmp_path / "lib")
    assert index_status(lib.snapshot(), FAST)[0] == "missing"
    with pytest.raises(StaleIndexError, match="no index"):
        load_index(lib.snapshot(), FAST)
    rep = build(lib, FAST, progress=False)
    assert rep.mode == "full" and rep.n_poses == 6 and rep.regions_sampled == 6
    state, reason = index_status(lib.snapshot(), FAST)
    assert state == "fresh", reason
    index = load_index(lib.snapshot(), FAST)
    assert index.n_poses == 6 and index.meta["snapshot_id"]
    # region samples are derived data: not stored, and re-created identically from their seed
    snap = lib.snapshot()
    assert not any(n.startswith("region-") for n in snap.index_names)
    a, b = (sample_region(snap.objects[oids[0]], WHOLE, FAST) for _ in range(2))
    np.testing.assert_array_equal(a.feats, b.feats)
    # a build of a fresh index does nothing
    assert build(lib, FAST, progress=False).mode == "up-to-date"

    # add a grasp: stale with the count
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[1], meshes[1], rng))
    state, reason = index_status(lib.snapshot(), FAST)
    assert state == "stale" and "1 grasp added" in reason
    with pytest.raises(StaleIndexError, match="1 grasp added"):
        load_index(lib.snapshot(), FAST)
    # a changed parameter is named
    state, reason = index_status(lib.snapshot(), FAST.replace(eps_fraction=0.2))
    assert state == "stale" and "eps_fraction" in reason and "0.1" in reason
    # a query-only parameter does not make the index stale
    build(lib, FAST, progress=False)
    assert index_status(lib.snapshot(), FAST.replace(top_poses=9))[0] == "fresh"

    # delete two grasps
    with lib.writer() as w:
        for g in lib.snapshot().grasp_ids[:2]:
            w.delete_grasp(g)
    assert "2 grasps removed" in index_status(lib.snapshot(), FAST)[1]


def _by_grasp(index):
    """{grasp id: (eps, numerator, denominator, weights, W)} of a loaded index (pose order may differ)."""
    out = {}
    for i, g in enumerate(index.grasp_ids):
        s = slice(index.offsets[i], index.offsets[i + 1])
        out[g] = (index.eps[i], index.numerator[s], index.denominator[s], index.weights[s], index.W[i])
    return out


def assert_same_index(a, b):
    ga, gb = _by_grasp(a), _by_grasp(b)
    assert set(ga) == set(gb)
    for g in ga:
        for name, x, y in zip(("eps", "numerator", "denominator", "weights", "W"), ga[g], gb[g]):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, err_msg=f"{name} of {g}")


def test_incremental_build_equals_full_rebuild(tmp_path):
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=9)
    build(lib, FAST, progress=False)
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[2], meshes[2], rng, region="top"))
    rep = build(lib, FAST, progress=False)
    assert rep.mode == "incremental" and rep.added == 1 and rep.kept == 9
    assert rep.regions_sampled == 1  # only the added pose's region is sampled
    inc = load_index(lib.snapshot(), FAST)
    rep2 = build(lib, FAST, progress=False, force=True)
    assert rep2.mode == "full" and rep2.regions_sampled == 6
    full = load_index(lib.snapshot(), FAST)
    assert_same_index(inc, full)
    assert full.meta["mode"] == "full"


def test_scores_from_library_index(tmp_path):
    lib, oids, meshes, rng = make_library(tmp_path / "lib", n_grasps=6)
    build(lib, FAST, progress=False)
    index = load_index(lib.snapshot(), FAST)
    q = QueryFeatures(meshes[0], None, FAST, np.random.default_rng(1))
    df = index.score(q)
    assert list(df.columns[:6]) == ["pose", "grasp_id", "object_id", "region", "E", "Ew"]
    assert df["Ew"].is_monotonic_increasing and len(df) == 6
    top2 = index.score(q, top=2)
    assert top2["grasp_id"].tolist() == df["grasp_id"].tolist()[:2]
    rf = index.region_features(oids[1], "top")
    assert len(rf.feats) > 0 and rf.area > 0


def test_cli_index_build_and_status(tmp_path, capsys):
    from grasplib.cli import main

    make_library(tmp_path / "lib", n_grasps=3)
    # the CLI uses the default parameters: keep this library tiny
    assert main(["index", "status", "--library", str(tmp_path / "lib"), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["state"] == "missing"
    assert main(["index", "build", "--library", str(tmp_path / "lib"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mode"] == "full" and out["n_poses"] == 3
    assert main(["index", "status", "--library", str(tmp_path / "lib")]) == 0
    assert "fresh" in capsys.readouterr().out


def test_empty_library_builds_and_scores(tmp_path):
    lib = Library.create(tmp_path / "lib")
    rep = build(lib, FAST, progress=False)
    assert rep.n_poses == 0
    assert index_status(lib.snapshot(), FAST)[0] == "fresh"
    df = load_index(lib.snapshot(), FAST).score(np.random.default_rng(0).random((50, 3)))
    assert len(df) == 0 and "Ew" in df.columns


def test_query_features_refuse_a_tiny_surface():
    from grasplib.errors import QueryError

    mesh = synthetic.primitive("sphere", 0.0001)  # 0.001 cm²: no two points at 100 per cm²
    with pytest.raises(QueryError, match="too small"):
        QueryFeatures(mesh, None, Params(), np.random.default_rng(0))


def test_grasp_key_is_stable_int64():
    from grasplib.indexdata import grasp_key

    assert grasp_key("0000000000000001") == 1
    assert grasp_key("ffffffffffffffff") == -1
    assert grasp_key("8000000000000000") == -(2**63)

"""Similarity analytics on a small synthetic library: matrices, discrimination, groups, files, CLI."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import trimesh

from grasplib.analytics import SimilarityResult, format_summary, similarity
from grasplib.indexdata import QueryFeatures, load_index
from grasplib.library import Library
from grasplib.params import Params
from grasplib.records import WHOLE, ObjectRecord
from index import build, synthetic
from tests.test_index_library import HAND, make_grasp

P = Params(point_density=5e4, feature_density=4e5)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    path = tmp_path_factory.mktemp("an") / "lib"
    rng = np.random.default_rng(4)
    lib = Library.create(path)
    shapes = [("ball_small", synthetic.primitive("sphere", 0.025)), ("ball_large", synthetic.primitive("sphere", 0.05)),
              ("brick", synthetic.primitive("box", 0.03)), ("can", synthetic.primitive("cylinder", 0.03))]
    with lib.writer() as w:
        w.add_hand(HAND)
        for name, mesh in shapes:
            oid, _ = w.add_object(ObjectRecord(name=name, vertices=np.asarray(mesh.vertices, np.float64),
                                               faces=np.asarray(mesh.faces, np.int64)))
            w.add_grasp(make_grasp(oid, mesh, rng, m=12))
    build(lib, P, progress=False)
    return lib


def test_matrices_and_discrimination(lib):
    snap = lib.snapshot()
    rng = np.random.default_rng(0)
    q = [("ball_query", QueryFeatures(synthetic.primitive("sphere", 0.026), None, P, rng))]
    res = similarity(snap, P, q)
    assert res.E.shape == (5, 4) and res.Ew.shape == (5, 4)
    assert list(res.E.index[:4]) == ["ball_small", "ball_large", "brick", "can"]
    assert res.E.columns[0] == "1-ball_small"
    # the matrices equal the index's own scoring, row by row
    index = load_index(snap, P)
    df = index.score(index.region_features(index.object_ids[2], WHOLE)).sort_values("pose")
    np.testing.assert_allclose(res.Ew.iloc[2].to_numpy(), df.Ew.to_numpy())
    d = res.discrimination()
    assert len(d) == 4 and set(d.columns) >= {"rank_E", "rank_Ew", "top1_Ew", "top3_E"}
    # easy synthetic case: every object's own pose is the closest, weighted and unweighted
    assert d.rank_Ew.tolist() == [1, 1, 1, 1] and d.rank_E.tolist() == [1, 1, 1, 1]
    s = res.summary()
    assert s["top1_Ew"] == 1.0 and s["mrr_E"] == 1.0
    # the query sphere (2.6 cm) is closest to the small ball's pose
    assert res.Ew.loc["ball_query"].idxmin() == "1-ball_small"
    assert "query ball_query" in format_summary(res)


def test_groups_find_confused_rows():
    """Two rows that score each other's pose as well as their own group together; a distinct one does not."""
    M = np.array([[1.0, 1.05, 3.0], [1.1, 1.0, 3.0], [3.0, 3.0, 1.0]])
    rows = pd.DataFrame({"label": ["a", "b", "c"], "kind": "library", "object_id": ["A", "B", "C"],
                         "region": WHOLE, "source": "library"})
    poses = pd.DataFrame({"label": ["1-a", "2-b", "3-c"], "grasp_id": ["g1", "g2", "g3"],
                          "object_id": ["A", "B", "C"], "region": WHOLE, "object_name": ["a", "b", "c"]})
    df = pd.DataFrame(M, index=rows.label, columns=poses.label)
    res = SimilarityResult(E=df, Ew=df, rows=rows, poses=poses)
    assert res.groups() == [["a", "b"]]
    assert res.discrimination().rank_Ew.tolist() == [1, 1, 1]


def test_save_and_cli(lib, tmp_path, capsys):
    res = similarity(lib.snapshot(), P)
    paths = res.save(tmp_path / "out")
    for k in ("E_csv", "Ew_csv", "E_parquet", "Ew_parquet", "E_png", "Ew_png", "discrimination_csv"):
        assert (tmp_path / "out").joinpath(paths[k]).is_file(), k
    back = pd.read_parquet(paths["Ew_parquet"])
    assert len(back) == res.Ew.size and back.distance_m.min() > 0
    csv = pd.read_csv(paths["Ew_csv"], index_col=0)
    np.testing.assert_allclose(csv.to_numpy(), res.Ew.to_numpy() * 100, rtol=1e-5)


def test_cli_with_query_mesh(tmp_path, capsys):
    from grasplib.cli import main

    lib = Library.create(tmp_path / "lib")
    rng = np.random.default_rng(1)
    mesh = synthetic.primitive("sphere", 0.02)
    with lib.writer() as w:
        w.add_hand(HAND)
        for name, m in (("s", mesh), ("c", synthetic.primitive("cylinder", 0.015))):
            oid, _ = w.add_object(ObjectRecord(name=name, vertices=np.asarray(m.vertices, np.float64),
                                               faces=np.asarray(m.faces, np.int64)))
            w.add_grasp(make_grasp(oid, m, rng, m=6))
    qpath = tmp_path / "q.stl"
    trimesh.creation.icosphere(subdivisions=2, radius=0.021).export(qpath)
    out = tmp_path / "out"
    code = main(["analytics", "similarity", "--library", str(tmp_path / "lib"), "--objects", str(qpath),
                 "--units", "m", "--region", "halfspace:0,0,0,0,0,1", "--rebuild-index", "--weighted",
                 "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "top-1 accuracy" in text and "q (part)" in text
    assert (out / "heatmap_Ew.png").is_file() and not (out / "heatmap_E.png").exists()


def test_own_by_object_counts_every_grasp_of_the_object():
    M = np.array([[2.0, 1.0, 3.0], [1.0, 2.0, 3.0]])  # two regions of object A; pose 2 is A's other grasp
    rows = pd.DataFrame({"label": ["a:r1", "a:r2"], "kind": "library", "object_id": ["A", "A"],
                         "region": ["r1", "r2"], "source": "library"})
    poses = pd.DataFrame({"label": ["1-a", "2-a", "3-c"], "grasp_id": ["g1", "g2", "g3"],
                          "object_id": ["A", "A", "C"], "region": ["r1", "r2", WHOLE], "object_name": "a"})
    df = pd.DataFrame(M, index=rows.label, columns=poses.label)
    by_region = SimilarityResult(E=df, Ew=df, rows=rows, poses=poses)
    by_object = SimilarityResult(E=df, Ew=df, rows=rows, poses=poses, own_by="object")
    assert by_region.discrimination().rank_Ew.tolist() == [2, 2]
    assert by_object.discrimination().rank_Ew.tolist() == [1, 1]

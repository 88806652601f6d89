"""Index build: ε, match counts and weights against brute force; incremental == full; determinism;
pre-filter exactness; a pose ranks its own object first."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.indexdata import QueryFeatures
from grasplib.params import DEFAULT, Params
from grasplib.query.retrieval import LibraryIndex
from index import descriptors, synthetic
from index.build import compute_index
from index.features import pose_feature_sets

#: coarse sampling keeps the tests fast: 2 points and 10 features per cm²
FAST = Params(point_density=2e4, feature_density=1e5)


def _lib(n_poses, n_objects, seed=0, contacts=(5, 10)):
    rng = np.random.default_rng(seed)
    objs = synthetic.random_objects(n_objects, rng)
    return synthetic.synthetic_poses(n_poses, objs, rng, contacts=contacts)


def _compute(lib, params=FAST, old=None, keep=None, seed=0):
    keep = range(len(lib["grasp_ids"])) if keep is None else keep
    pick = lambda k: [lib[k][i] for i in keep]  # noqa: E731
    src = synthetic.region_source_for(lib["objects"], params, seed=seed)
    return compute_index(pick("grasp_ids"), pick("object_ids"), pick("regions"), pick("points"),
                         pick("normals"), src, params, old=old), src


def _brute_weights(lib, src, params):
    feats, _, offsets = pose_feature_sets(lib["points"], lib["normals"], params.alpha)
    P = [feats[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]
    dist = lambda a, b: np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))  # noqa: E731
    eps = np.array([params.eps_fraction * dist(p, p).max() for p in P])
    num, den = [], []
    for i, p in enumerate(P):
        q = src(lib["object_ids"][i], lib["regions"][i]).feats
        num.append((dist(p, q) < eps[i]).sum(1))
        den.append(sum((dist(p, P[j]) < eps[i]).sum(1) for j in range(len(P)) if j != i))
    num, den = np.concatenate(num), np.concatenate(den)
    w = num / (den + params.denominator_smoothing)
    W = np.array([w[offsets[i]:offsets[i + 1]].sum() for i in range(len(P))])
    return eps, num, den, w, W


def test_weights_match_brute_force():
    lib = _lib(7, 3)
    (arrays, meta, report), src = _compute(lib)
    eps, num, den, w, W = _brute_weights(lib, src, FAST)
    np.testing.assert_allclose(arrays["eps"], eps, rtol=1e-12)
    np.testing.assert_array_equal(arrays["numerator"], num)
    np.testing.assert_array_equal(arrays["denominator"], den)
    np.testing.assert_allclose(arrays["weights"], w, rtol=1e-12)
    np.testing.assert_allclose(arrays["W"], W, rtol=1e-12)
    assert num.sum() > 0 and den.sum() > 0  # the case is not trivial
    assert report.mode == "full" and meta["n_poses"] == 7


def test_pose_features_both_orders():
    lib = _lib(3, 1)
    feats, pairs, offsets = pose_feature_sets(lib["points"], lib["normals"], 0.01)
    m = len(lib["points"][0])
    assert offsets[1] == m * (m - 1)
    f0, p0 = feats[:offsets[1]], pairs[:offsets[1]]
    swap = {tuple(p): k for k, p in enumerate(p0.tolist())}
    for k, (i, j) in enumerate(p0.tolist()):
        np.testing.assert_allclose(f0[swap[(j, i)]], f0[k][[0, 2, 1]], atol=1e-15)


@pytest.mark.parametrize("change", ["add", "remove", "both"])
def test_incremental_equals_full(change):
    lib = _lib(24, 4, seed=3)
    n = len(lib["grasp_ids"])
    old_keep = {"add": range(n - 1), "remove": range(n), "both": range(2, n)}[change]
    new_keep = {"add": range(n), "remove": range(n - 2), "both": list(range(4, n)) + [0, 1]}[change]
    (old_arrays, old_meta, _), _ = _compute(lib, keep=old_keep)
    (inc, inc_meta, rep), _ = _compute(lib, keep=new_keep, old=(old_arrays, old_meta))
    (full, _, _), _ = _compute(lib, keep=new_keep)
    assert rep.mode == "incremental"
    for name in ("eps", "numerator", "denominator", "pose_feats", "pose_offsets", "cell_centres", "feat_cell"):
        np.testing.assert_array_equal(inc[name], full[name], err_msg=name)
    np.testing.assert_allclose(inc["weights"], full["weights"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(inc["W"], full["W"], rtol=1e-12, atol=0)


def test_incremental_ignored_when_params_change():
    lib = _lib(10, 2)
    (old_arrays, old_meta, _), _ = _compute(lib, keep=range(9))
    p2 = FAST.replace(eps_fraction=0.2)
    (_, _, rep), _ = _compute(lib, params=p2, old=(old_arrays, old_meta))
    assert rep.mode == "full"


def test_deterministic():
    lib = _lib(8, 3, seed=5)
    (a1, _, _), _ = _compute(lib)
    (a2, _, _), _ = _compute(lib)
    for k in a1:
        np.testing.assert_array_equal(a1[k], a2[k], err_msg=k)


def test_own_object_ranks_first():
    """Sphere poses against sphere and box objects of other sizes: each pose's own object scores best."""
    from index.synthetic import primitive
    rng = np.random.default_rng(7)
    objs = [("sphere3", primitive("sphere", 0.03)), ("box3", primitive("box", 0.03)),
            ("sphere6", primitive("sphere", 0.06)), ("cyl2", primitive("cylinder", 0.02))]
    lib = synthetic.synthetic_poses(8, objs, rng, contacts=(10, 14))
    params = Params(point_density=1e5, feature_density=1e6)
    (arrays, meta, _), src = _compute(lib, params=params)
    index = LibraryIndex(arrays, meta)
    for oid in lib["objects"]:
        df = index.score(src(oid, "whole"))
        # the two best poses by E^w are this object's own two poses; by E too
        assert set(df["object_id"].iloc[:2]) == {oid}
        assert set(df.sort_values("E")["object_id"].iloc[:2]) == {oid}


def test_prefilter_returns_exhaustive_top_k():
    lib = _lib(500, 12, seed=11, contacts=(6, 14))
    (arrays, meta, _), src = _compute(lib)
    index = LibraryIndex(arrays, meta)
    assert index.has_prefilter
    rng = np.random.default_rng(2)
    for _name, mesh in synthetic.random_objects(3, rng, sizes=(0.025, 0.05)):
        q = QueryFeatures(mesh, None, FAST, rng)
        full = index.score(q)
        for top in (1, 5, 20, 100):
            pre = index.score(q, top=top, prefilter=True)
            assert pre.attrs["prefilter"]
            np.testing.assert_array_equal(pre["pose"].to_numpy(), full["pose"].to_numpy()[:top])
            # the same distances whatever order and bound the searches used: bit for bit the same scores
            np.testing.assert_array_equal(pre["Ew"].to_numpy(), full["Ew"].to_numpy()[:top])
            np.testing.assert_array_equal(pre["E"].to_numpy(), full["E"].to_numpy()[:top])
        # the number of candidates scored first changes how many poses are scored, never the result
        for n_cand in (1, 500):
            few = LibraryIndex(arrays, meta, params=FAST.replace(prefilter_candidates=n_cand))
            pre = few.score(q, top=5, prefilter=True)
            np.testing.assert_array_equal(pre["pose"].to_numpy(), full["pose"].to_numpy()[:5])
        # the bound is a true lower bound of every pose's exact score
        lb = index.lower_bounds(q.tree)
        ew = full.sort_values("pose")["Ew"].to_numpy()
        assert np.all(lb <= ew * (1 + 1e-12))


def test_prefilter_over_a_subset_returns_its_exhaustive_top_k():
    """rank(poses=rows) with the pre-filter (the query's near-copy leaders) is the exhaustive ranking of those
    rows, cut to top: the excluded poses are never returned, even where they would score best."""
    lib = _lib(400, 10, seed=12, contacts=(6, 14))
    (arrays, meta, _), _ = _compute(lib)
    index = LibraryIndex(arrays, meta)
    rng = np.random.default_rng(8)
    for _name, mesh in synthetic.random_objects(2, rng, sizes=(0.025, 0.05)):
        q = QueryFeatures(mesh, None, FAST, rng)
        full = index.rank(q)
        # leave out the 30 best poses and a random third of the rest
        keep = np.setdiff1d(np.arange(index.n_poses), full.pose[:30])
        keep = np.sort(rng.choice(keep, size=2 * len(keep) // 3, replace=False))
        want = full.pose[np.isin(full.pose, keep)]
        for top in (1, 5, 40):
            pre = index.rank(q, top=top, prefilter=True, poses=keep)
            assert pre.attrs["prefilter"]
            np.testing.assert_array_equal(pre.pose, want[:top])
            np.testing.assert_array_equal(pre.Ew, full.Ew[np.isin(full.pose, keep)][:top])
        # without the pre-filter: every row given, exhaustively, in the same order
        ex = index.rank(q, poses=keep, prefilter=False)
        assert not ex.attrs["prefilter"]
        np.testing.assert_array_equal(ex.pose, want)


def test_prefilter_exact_whatever_the_search_reach(monkeypatch):
    """The bounded searches (cells and screening) look REACH·τ far: any reach, down to below τ itself, and any
    choice of the features screened first give the exhaustive top K, and the truncated cell bound stays a
    lower bound of every pose's score. Coarse cells (2 mm) and one first candidate make the bound loose, so
    that the batches after it are screened and drop poses."""
    from grasplib.query import retrieval

    lib = _lib(300, 8, seed=5, contacts=(5, 12))
    (arrays, meta, _), _ = _compute(lib, params=FAST.replace(prefilter_cell=2e-3))
    index = LibraryIndex(arrays, meta, params=FAST.replace(prefilter_candidates=1))
    rng = np.random.default_rng(4)
    (_, mesh), = synthetic.random_objects(1, rng, sizes=(0.03, 0.05))
    q = QueryFeatures(mesh, None, FAST, rng)
    full = index.rank(q)
    ew = full.Ew[np.argsort(full.pose)]
    scored = []
    for reach in (0.5, 1.0, 2.0, 4.0, np.inf):
        monkeypatch.setattr(retrieval, "REACH", reach)
        for top in (1, 7, 30):
            pre = index.rank(q, top=top, prefilter=True)
            np.testing.assert_array_equal(pre.pose, full.pose[:top])
            np.testing.assert_array_equal(pre.Ew, full.Ew[:top])
            if top == 1:
                scored.append(pre.attrs["n_scored"])
        tau = np.sort(ew)[6]
        lb = retrieval.scores_from_distances(index._cell_bounds(q.tree, reach * tau), index.weights,
                                             index.offsets, index.W)[1]
        assert np.all(lb <= ew * (1 + 1e-12))
    # the pose bounds summed in blocks of rows are those of the (N,) row bounds, whatever the block
    dc = index._cell_distances(q.tree, 4.0 * tau)
    whole = index._pose_bounds(index._cell_bounds(q.tree, dc=dc))
    for block in (1, 7, 1000, 1 << 30):
        monkeypatch.setattr(retrieval, "BOUND_BLOCK", block)
        np.testing.assert_array_equal(index._pose_bounds(dc=dc), whole)
    # below τ the bound rules nothing out; at the default reach the screening drops poses the cells' bound
    # could not: fewer are scored than have a bound below the best score
    below = int(np.sum(index.lower_bounds(q.tree) < full.Ew[0]))
    assert scored[0] == index.n_poses and scored[3] < below, (scored, below)
    # which features a screened pose searches first, and how many poses are screened by their descriptors
    # before the cells, change the work, never the result
    monkeypatch.setattr(retrieval, "REACH", 4.0)
    # (and when the prescreen stops: never, after the first batch, at 1 % of τ)
    for (rounds, pre), stall in zip((((0.0,), 0.0), ((), 1.0), ((2.0,), 1 / 16), ((1e9, 3.0, 0.1), 0.5),
                                     ((4.0, 2.0, 1.0, 0.5), 0.2), ((4.0, 2.0, 1.0, 0.5), 1.0)),
                                    (0.0, 1.0, 0.01, 0.0, 1.0, 0.01)):
        monkeypatch.setattr(retrieval, "SCREEN_ROUNDS", rounds)
        monkeypatch.setattr(retrieval, "PRESCREEN", pre)
        monkeypatch.setattr(retrieval, "PRESCREEN_STALL", stall)
        for top in (1, 7):
            pre = index.rank(q, top=top, prefilter=True)
            np.testing.assert_array_equal(pre.pose, full.pose[:top])
            np.testing.assert_array_equal(pre.E, full.E[:top])


def test_bounded_nn_distances_exact_within_reach(rng):
    from grasplib.matching import feature_tree, nn_distances

    a, b = rng.random((2000, 3)) * 0.01, rng.random((3000, 3)) * 0.012
    tree = feature_tree(a)
    d = nn_distances(tree, b, 1)
    upper = float(np.median(d))
    du = nn_distances(tree, b, 1, upper)
    near = np.isfinite(du)
    np.testing.assert_array_equal(du[near], d[near])  # bit for bit: the same point, the same arithmetic
    assert np.all(d[~near] >= upper) and np.all(d[near] <= upper) and 0 < near.sum() < len(b)


def test_descriptor_ranking_without_faiss_matches_the_flat_index():
    """A merged load stores no flat FAISS index: the ranking is numpy's inner products, the same poses as
    FAISS's IndexFlatIP (up to float32 ties)."""
    import faiss

    from grasplib.matching import nn_distances

    lib = _lib(200, 6, seed=3)
    (arrays, meta, _), _ = _compute(lib)
    arrays = dict(arrays, faiss_index=np.zeros(0, np.uint8))
    index = LibraryIndex(arrays, meta)
    rng = np.random.default_rng(9)
    (_, mesh), = synthetic.random_objects(1, rng)
    q = QueryFeatures(mesh, None, FAST, rng)
    got = index.approximate_ranking(q.tree, 20)
    assert isinstance(index._prefilter["search"], np.ndarray)
    flat = faiss.IndexFlatIP(arrays["descriptors"].shape[1])
    flat.add(np.ascontiguousarray(arrays["descriptors"], np.float32))
    db = nn_distances(q.tree, arrays["bin_centres"])
    dist, ids = flat.search(-db[None, :].astype(np.float32), 20)
    score = arrays["descriptors"].astype(np.float64) @ db
    assert len(got) == 20 and len(set(got)) == 20
    # every pose returned scores no worse than the 20th of FAISS's (float32 round-off aside)
    assert np.all(score[got] <= score[ids[0]].max() + 1e-6)
    assert len(set(got) & set(ids[0])) >= 18


def test_descriptors_rows_sum_to_one():
    lib = _lib(20, 3)
    (arrays, meta, _), _ = _compute(lib)
    np.testing.assert_allclose(arrays["descriptors"].sum(1), 1, rtol=1e-5)
    assert arrays["faiss_index"].dtype == np.uint8
    c, fc, fd = descriptors.feature_cells(arrays["pose_feats"])
    assert np.all(fd <= DEFAULT.prefilter_cell * np.sqrt(3) / 2 + 1e-15)


def test_eps_numpy_path_equals_compiled(monkeypatch):
    """Updates compute ε of a few poses with numpy, full builds with the compiled kernel: bit for bit equal."""
    from index import weights

    lib = _lib(40, 3, contacts=(4, 12))
    feats, _, offsets = pose_feature_sets(lib["points"], lib["normals"], FAST.alpha)
    e1, o1 = weights.pose_eps_and_own(feats, offsets, 0.1)
    monkeypatch.setattr(weights, "_FEW_POSES", 10_000)
    e2, o2 = weights.pose_eps_and_own(feats, offsets, 0.1)
    np.testing.assert_array_equal(e1, e2)
    np.testing.assert_array_equal(o1, o2)


def test_sampled_denominators_are_unbiased():
    """Opt-in estimate (index_den_sample < 1): over independent samples the mean estimate approaches the exact
    counts, within the standard error the build reports; sample 1 is the exact count."""
    lib = _lib(30, 3, seed=2, contacts=(6, 10))
    (exact, _, _), _ = _compute(lib)
    f = 0.3
    sums = []
    for seed in range(40):
        (est, meta, _), _ = _compute(lib, params=FAST.replace(index_den_sample=f, index_seed=seed))
        assert est["denominator"].dtype == np.float64 and meta["estimator"]["sample"] == f
        sums.append(est["denominator"].sum())
    sums = np.array(sums)
    true = exact["denominator"].sum()
    assert true > 1000
    assert abs(sums.mean() - true) < 4 * sums.std() / np.sqrt(len(sums)) + 1e-9
    assert sums.std() > 0  # really sampled
    assert meta["estimator"]["rse_median"] > 0


def test_full_sample_is_exact():
    lib = _lib(8, 2)
    (a, meta, _), _ = _compute(lib, params=FAST.replace(index_den_sample=1.0))
    assert a["denominator"].dtype == np.int64 and "estimator" not in meta

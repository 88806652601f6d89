"""E, E^w and matchCount against brute force; FAISS float32 vs k-d tree."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib import matching


def _feats(rng, n):
    return rng.random((n, 3)) * [0.1, 0.0314, 0.0314]


def test_scores_match_brute_force(rng):
    q = _feats(rng, 3000)
    counts = np.array([12, 30, 0, 56, 2])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    pf = _feats(rng, offsets[-1])
    w = rng.random(offsets[-1])
    E, Ew = matching.score_poses(matching.feature_tree(q), pf, w, offsets)
    # explicit Eq. 1 and Eq. 3, one pose at a time
    for i in range(len(counts)):
        P = pf[offsets[i]:offsets[i + 1]]
        if len(P) == 0:
            assert E[i] == 0
            continue
        nn = np.sqrt(((P[:, None, :] - q[None]) ** 2).sum(-1)).min(1)
        wi = w[offsets[i]:offsets[i + 1]]
        assert E[i] == pytest.approx(nn.mean(), rel=1e-12)
        assert Ew[i] == pytest.approx((wi * nn).sum() / wi.sum(), rel=1e-12)
    E2, Ew2 = matching.brute_force_scores(q, pf, w, offsets)
    np.testing.assert_allclose(E, E2, rtol=1e-12)
    np.testing.assert_allclose(Ew, Ew2, rtol=1e-12)


def test_zero_weights_fall_back_to_unweighted(rng):
    q = _feats(rng, 500)
    pf = _feats(rng, 20)
    offsets = np.array([0, 10, 20])
    w = np.ones(20)
    w[:10] = 0
    E, Ew = matching.score_poses(matching.feature_tree(q), pf, w, offsets)
    assert Ew[0] == E[0] and np.isfinite(Ew).all()


def test_match_counts_exact_and_strict(rng):
    a = _feats(rng, 4000)
    b = _feats(rng, 300)
    eps = rng.uniform(0.002, 0.01, size=len(b))
    got = matching.match_counts(matching.feature_tree(a), b, eps)
    d = np.sqrt(((b[:, None, :] - a[None]) ** 2).sum(-1))
    np.testing.assert_array_equal(got, (d < eps[:, None]).sum(1))
    # strictness: a point exactly at distance eps does not match (Eq. 8 uses <)
    a2 = np.array([[0.0, 0, 0], [0.25, 0, 0], [0.5, 0, 0]])
    assert matching.match_counts(matching.feature_tree(a2), np.zeros((1, 3)), 0.25)[0] == 1
    assert matching.match_counts(matching.feature_tree(a2), np.zeros((1, 3)), 0.2500001)[0] == 2


def test_faiss_flat_l2_is_inexact_tree_is_exact(rng):
    """FAISS IndexFlatL2 computes |x|^2 + |y|^2 - 2x.y in float32: NN distances lose precision at the
    scale of pair features (metres, ~1e-3 apart), which is why matching uses k-d trees in float64."""
    faiss = pytest.importorskip("faiss")
    # features far from the origin relative to their spacing: the inner-product expansion cancels badly
    q = _feats(rng, 20000) + [0.15, 0.0, 0.0]
    p = q[rng.choice(len(q), 2000)] + rng.normal(0, 1e-5, (2000, 3))
    index = faiss.IndexFlatL2(3)
    index.add(q.astype(np.float32))
    d2, _ = index.search(p.astype(np.float32), 1)
    d_faiss = np.sqrt(np.maximum(d2[:, 0], 0))
    d_tree = matching.nn_distances(matching.feature_tree(q), p)
    # brute force in float64, in chunks
    d_true = np.empty(len(p))
    for s in range(0, len(p), 200):
        d_true[s:s + 200] = np.sqrt(((p[s:s + 200, None, :] - q[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(d_tree, d_true, rtol=1e-12, atol=1e-15)
    rel = np.abs(d_faiss - d_true) / d_true
    assert np.median(rel) > 1e-3  # float32 cancellation: errors far above float64 round-off


def test_segment_sums_and_rows(rng):
    offsets = np.array([0, 3, 3, 7, 10])
    v = rng.random(10)
    np.testing.assert_allclose(matching.segment_sums(v, offsets), [v[:3].sum(), 0, v[3:7].sum(), v[7:].sum()])
    rows = matching.rows_of(offsets, np.array([3, 0, 1]))
    np.testing.assert_array_equal(rows, [7, 8, 9, 0, 1, 2])
    np.testing.assert_array_equal(matching.subset_offsets(offsets, np.array([3, 0, 1])), [0, 3, 6, 6])

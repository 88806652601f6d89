"""grasplib.kmeans: the one k-means (query clustering and index descriptor bins use it)."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.kmeans import kmeans
from grasplib.params import Params


@pytest.mark.parametrize("init", ["k-means++", "random"])
def test_fixed_point_of_lloyd_and_deterministic(init):
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 5))
    labels, C, inertia = kmeans(X, 6, 4, np.random.default_rng(11), init=init)
    d2 = ((X[:, None] - C[None]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(labels, d2.argmin(axis=1))  # every point in its nearest cluster
    for j in range(6):  # every centre the mean of its members
        np.testing.assert_allclose(C[j], X[labels == j].mean(axis=0), atol=1e-12)
    assert inertia == pytest.approx(d2.min(axis=1).sum())
    again = kmeans(X, 6, 4, np.random.default_rng(11), init=init)
    np.testing.assert_array_equal(again[0], labels)
    np.testing.assert_array_equal(again[1], C)


def test_separated_blobs_are_found():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 5]], float)
    X = np.concatenate([c + 0.1 * rng.normal(size=(50, 3)) for c in centres])
    labels, C, _ = kmeans(X, 4, 10, rng)
    assert sorted(np.bincount(labels)) == [50, 50, 50, 50]
    assert np.abs(np.sort(C, axis=0) - np.sort(centres, axis=0)).max() < 0.1


def test_more_restarts_never_worse_and_bad_arguments():
    X = np.random.default_rng(1).uniform(size=(200, 2))
    one = kmeans(X, 8, 1, np.random.default_rng(5))[2]
    many = kmeans(X, 8, 10, np.random.default_rng(5))[2]  # restart 0 draws the same seeding as above
    assert many <= one + 1e-12
    with pytest.raises(ValueError, match="1 <= k <= n"):
        kmeans(X[:3], 4, 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="init"):
        kmeans(X, 2, 1, np.random.default_rng(0), init="forgy")


def test_index_bins_are_this_kmeans():
    from index.descriptors import fit_bins

    feats = np.random.default_rng(2).uniform(0, 0.1, (8000, 3))
    bins = fit_bins(feats, np.random.default_rng(7), Params(prefilter_bins=16), n_iter=15)
    rng = np.random.default_rng(7)
    train = feats[rng.choice(len(feats), 16 * 256, replace=False)]
    np.testing.assert_array_equal(bins, kmeans(train, 16, 1, rng, max_iter=15, init="random")[1])

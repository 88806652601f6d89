"""Clustering (paper §8): k-means on the 9-D rotation vectors of a pose's surviving transforms.

The number of clusters is chosen by the Krzanowski-Lai index, KL(k) = |DIFF(k) / DIFF(k+1)| with
DIFF(k) = (k−1)^{2/p} W_{k−1} − k^{2/p} W_k, p = 9 and W_k the within-cluster sum of squares, over
``params.cluster_k`` (so W_1..W_{kmax+1} are computed). Poses with ``params.cluster_min_alignments`` or fewer
alignments are not clustered: every alignment goes on as its own candidate. A cluster's representative is
the member nearest (Euclidean, 9-D) the cluster's mean (algorithm.md A13).
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: k-means runs on at most this many transforms (a seeded subsample); the rest are labelled by nearest centre
FIT_MAX = 500


@dataclass
class Clustering:
    """Result of clustering one pose's transforms.

    Attributes
    ----------
    labels : (n,) int, cluster of each transform (each its own when not clustered)
    representatives : (c,) int, index of each cluster's representative transform
    sizes : (c,) int, members per cluster
    k : number of clusters chosen by KL (0 when not clustered)
    kl : dict k -> KL(k) for the candidate k (empty when not clustered)
    clustered : whether k-means ran
    """

    labels: np.ndarray
    representatives: np.ndarray
    sizes: np.ndarray
    k: int
    kl: dict
    clustered: bool


def rotation_vectors(transforms: np.ndarray) -> np.ndarray:
    """(n, 9) flattened rotation parts of (n, 4, 4) or (n, 3, 3) transforms (translation ignored)."""
    transforms = np.asarray(transforms, np.float64)
    return np.ascontiguousarray(transforms[:, :3, :3].reshape(len(transforms), 9))


def _kmeans(X: np.ndarray, k: int, n_init: int, seed: int):
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    # one thread: sklearn's OpenMP threads spin-wait and slow down 50x when the 2 cores are busy elsewhere
    with warnings.catch_warnings(), threadpool_limits(1):
        # duplicate points make sklearn warn that it found fewer distinct clusters; W_k is still right
        warnings.simplefilter("ignore")
        km = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit(X)
    return km.labels_, km.cluster_centers_, float(km.inertia_)


def krzanowski_lai(W: dict, p: int, ks) -> dict:
    """KL(k) for each k in ``ks`` from within-cluster sums of squares ``W`` (k -> W_k, k from 1 to max+1).

    A zero DIFF(k+1) (no gain from one more cluster) gives ``inf`` unless DIFF(k) is zero too (then 0).
    """
    def diff(k):
        return (k - 1) ** (2.0 / p) * W[k - 1] - k ** (2.0 / p) * W[k]

    out = {}
    for k in ks:
        num, den = diff(k), diff(k + 1)
        if den == 0:
            out[k] = 0.0 if num == 0 else float("inf")
        else:
            out[k] = abs(num / den)
    return out


def cluster_transforms(transforms: np.ndarray, params, rng: np.random.Generator) -> Clustering:
    """Cluster one pose's transforms by rotation and pick representatives.

    Parameters
    ----------
    transforms : (n, 4, 4) rigid transforms (or wrist poses) of one pose
    params : Params (cluster_min_alignments, cluster_k, kmeans_n_init)
    rng : generator; one integer drawn from it seeds every k-means run

    Returns
    -------
    Clustering
    """
    n = len(transforms)
    if n <= params.cluster_min_alignments or n == 0:
        idx = np.arange(n)
        return Clustering(idx.copy(), idx, np.ones(n, np.int64), 0, {}, False)
    X = rotation_vectors(transforms)
    ks = sorted(int(k) for k in params.cluster_k)
    kmax = ks[-1]
    seed = int(rng.integers(2**31 - 1))
    # k-means and KL on a seeded subsample when there are many transforms (KL is a ratio of W's, which
    # scale with the sample size); every transform is then labelled by its nearest centre
    fit = X if n <= FIT_MAX else X[np.sort(rng.choice(n, size=FIT_MAX, replace=False))]
    W = {1: float(np.sum((fit - fit.mean(0)) ** 2))}
    fits = {}
    n_distinct = len(np.unique(np.round(fit, 9), axis=0))
    for k in range(2, kmax + 2):
        if k > n_distinct:  # more clusters than distinct rotations: every point its own centre
            W[k] = 0.0
            continue
        _, centres, inertia = _kmeans(fit, k, params.kmeans_n_init, seed)
        W[k] = inertia
        fits[k] = centres
    kl = krzanowski_lai(W, 9, [k for k in ks if k >= 2])
    valid = [k for k in kl if k in fits]
    if not valid:  # fewer distinct rotations than the smallest k: one cluster
        centres = X.mean(0, keepdims=True)
        k = 1
    else:
        k = max(valid, key=lambda kk: (kl[kk], -kk))
        centres = fits[k]
    labels = np.argmin(((X[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    # the mean of each cluster's members (equal to the k-means centre when every transform was fitted)
    counts = np.bincount(labels, minlength=k)
    means = np.zeros((k, 9))
    np.add.at(means, labels, X)
    nonempty = counts > 0
    means[nonempty] /= counts[nonempty, None]
    centres = means
    d = np.linalg.norm(X - centres[labels], axis=1)
    order = np.lexsort((d, labels))
    _, first = np.unique(labels[order], return_index=True)
    reps = order[first]
    log.debug("clustered %d transforms into k=%d (KL %s)", n, k, kl)
    return Clustering(labels.astype(np.int64), reps.astype(np.int64), counts[labels[reps]].astype(np.int64),
                      int(k), kl, True)

"""Retrieval distances E (Eq. 1) and E^w (Eq. 3), and matchCount (Eqs. 7-8), with k-d trees.

Features live in the scaled space ``(d, alpha*theta1, alpha*theta2)`` (metres), where the plain Euclidean
distance equals the paper's Dist (Eq. 2), so every nearest-neighbour and range search here is an ordinary
3-D k-d tree query (``scipy.spatial.cKDTree``; reference/building-blocks.md measured trees faster and exact
where every FAISS index was slower or inexact in 3-D).

Many poses are scored in one call: their features are concatenated into one ``(N, 3)`` array with
``offsets`` of shape ``(D + 1,)`` (pose ``i`` owns rows ``offsets[i]:offsets[i + 1]``), the NN distances of
all rows come from one tree query, and the per-pose sums from :func:`numpy.add.reduceat`.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

log = logging.getLogger(__name__)

#: threads of tree queries when a caller names none (-1: every core; a query passes Params.workers)
WORKERS = -1


#: points a leaf of :func:`feature_tree` holds
FEATURE_LEAFSIZE = 32


def feature_tree(feats: np.ndarray) -> cKDTree:
    """A k-d tree over ``(n, 3)`` features, built the fastest way (unbalanced, non-compact nodes).

    Measured: 90 ms for 500k features against 210 ms for scipy's default balanced build, with query times
    unchanged to within noise for the uniformly spread object features. Leaves of 32 points (scipy's
    default 16): 110 vs 127 ms to build and 58 vs 69 ms a 20k-point query for a YCB query's features, the
    same distances (tests/test_query_speed.py).
    """
    feats = np.ascontiguousarray(feats, dtype=np.float64)
    if feats.ndim != 2 or feats.shape[1] != 3 or len(feats) == 0:
        raise ValueError(f"features must be a non-empty (n, 3) array, got shape {feats.shape}")
    return cKDTree(feats, leafsize=FEATURE_LEAFSIZE, balanced_tree=False, compact_nodes=False)


def nn_distances(tree: cKDTree, feats: np.ndarray, workers: int | None = None,
                 upper: float = np.inf) -> np.ndarray:
    """Dist(b - NN(A, b)) for every row b of ``feats`` ``(n, 3)`` against the tree of A; ``(n,)`` metres.

    ``workers``: threads of the tree query (default :data:`WORKERS`; -1: every core). ``upper``: search only
    this far; a row with no feature of A within it gets ``inf`` (its distance is at least ``upper``), the
    others their exact distance (the same value as an unbounded search). A bounded search stops early for
    far rows: the pre-filter's bounds need no more (:mod:`grasplib.query.retrieval`).
    """
    if len(feats) == 0:
        return np.zeros(0)
    d, _ = tree.query(feats, k=1, workers=WORKERS if workers is None else int(workers),
                      distance_upper_bound=float(upper))
    return d


def segment_sums(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Sum of ``values[offsets[i]:offsets[i+1]]`` for every segment ``i``; ``(len(offsets) - 1,)``.

    Empty segments sum to 0 (``reduceat`` alone would return the next element for them).
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    n = len(offsets) - 1
    out = np.zeros(n, dtype=np.result_type(values.dtype, np.float64) if values.dtype.kind == "f"
                   else values.dtype)
    if n == 0 or len(values) == 0:
        return out
    lengths = np.diff(offsets)
    nonempty = lengths > 0
    out[nonempty] = np.add.reduceat(values, offsets[:-1][nonempty])
    return out


def rows_of(offsets: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Concatenated feature rows ``(sum of lengths,)`` int64 of the given poses, in the order given."""
    offsets = np.asarray(offsets, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.int64)
    starts = offsets[poses]
    lengths = offsets[poses + 1] - starts
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    shift = starts - np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return np.arange(total, dtype=np.int64) + np.repeat(shift, lengths)


def subset_offsets(offsets: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(len(poses) + 1,) offsets of the rows :func:`rows_of` returns for ``poses``."""
    offsets = np.asarray(offsets, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(offsets[poses + 1] - offsets[poses])])


def scores_from_distances(dist: np.ndarray, weights: np.ndarray, offsets: np.ndarray,
                          W: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """E (Eq. 1) and E^w (Eq. 3) of every pose from the NN distances of its features.

    Parameters
    ----------
    dist : (N,) float, Dist(P_ik - NN(Q, P_ik)) for the concatenated pose features
    weights : (N,) float, w_ik
    offsets : (D + 1,) int, pose ``i`` owns rows ``offsets[i]:offsets[i+1]``
    W : (D,) float or None, Σ_k w_ik (computed when None)

    Returns
    -------
    E, Ew : (D,) float, metres. A pose whose weights are all zero (W_i = 0: none of its features matched
    its own object) gets E^w = E, the uniform-weight limit, rather than 0/0.
    """
    counts = np.diff(np.asarray(offsets, dtype=np.int64))
    E = segment_sums(dist, offsets) / np.maximum(counts, 1)
    if W is None:
        W = segment_sums(weights, offsets)
    num = segment_sums(dist * weights, offsets)
    with np.errstate(invalid="ignore", divide="ignore"):
        Ew = np.where(W > 0, num / np.where(W > 0, W, 1.0), E)
    return E, Ew


def score_poses(tree: cKDTree, pose_feats: np.ndarray, weights: np.ndarray, offsets: np.ndarray,
                W: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """E and E^w of every pose against the query features in ``tree``; see :func:`scores_from_distances`.

    Parameters
    ----------
    tree : cKDTree over the query object's (n, 3) features
    pose_feats : (N, 3) float, concatenated pose features
    weights : (N,) float ; offsets : (D + 1,) int ; W : (D,) or None
    """
    return scores_from_distances(nn_distances(tree, pose_feats), weights, offsets, W)


def match_counts(tree: cKDTree, feats: np.ndarray, eps: np.ndarray | float) -> np.ndarray:
    """matchCount(A, b) (Eq. 7) for every row b of ``feats``: how many features of A lie at Dist < eps.

    Parameters
    ----------
    tree : cKDTree over A's (n, 3) features
    feats : (q, 3) float, the features b
    eps : float or (q,) float, the threshold of each row (strict: Dist == eps does not match, Eq. 8)

    Returns
    -------
    (q,) int64 counts
    """
    if len(feats) == 0:
        return np.zeros(0, dtype=np.int64)
    # query_ball_point counts Dist <= r; the largest float below eps makes it the paper's strict test
    r = np.nextafter(np.broadcast_to(np.asarray(eps, dtype=np.float64), (len(feats),)), 0.0)
    return np.asarray(tree.query_ball_point(feats, r, return_length=True, workers=WORKERS), dtype=np.int64)


def brute_force_scores(query_feats: np.ndarray, pose_feats: np.ndarray, weights: np.ndarray,
                       offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E and E^w by exhaustive distances (for tests and benchmark baselines; memory ~ N x n)."""
    dist = np.empty(len(pose_feats))
    chunk = max(1, 2_000_000 // max(len(query_feats), 1))
    for s in range(0, len(pose_feats), chunk):
        diff = pose_feats[s:s + chunk, None, :] - query_feats[None, :, :]
        dist[s:s + chunk] = np.sqrt(np.min(np.einsum("ijk,ijk->ij", diff, diff), axis=1))
    return scores_from_distances(dist, weights, offsets)

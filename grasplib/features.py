"""Pair features of oriented points (paper §2-3): ``(d, α·θ1, α·θ2)``.

For oriented points (p1, n1), (p2, n2):

- ``d = |p2 − p1|`` in metres;
- ``θ1 = ∠(n1, p2 − p1)`` and ``θ2 = ∠(n2, p1 − p2)``, both in [0, π] (register A2): each normal is measured
  against the direction *toward the other point*, so swapping the pair swaps θ1 and θ2;
- the angles are scaled by ``α`` (m/rad, ``Params.alpha``) so that plain Euclidean distance between features
  equals the paper's Dist (Eq. 2) and a k-d tree can search them.

Angles use ``arctan2(|n × v|, n · v)``, accurate over the whole range (``arccos`` loses precision near 0
and π). **Convention:** coincident points (``d == 0``) have no direction between them; both angles are then
π/2, the middle of the range, so such a degenerate feature is not systematically near either extreme.

Hand poses give every *ordered* pair of contacts (both orders, :func:`pose_features`); objects give random
ordered pairs of distinct samples (:func:`object_features`), so both sides are consistent and matching does
not depend on pair order.
"""
from __future__ import annotations

import numpy as np

__all__ = ["pair_features", "pose_features", "object_features", "features_of_pairs", "n_object_features",
           "all_ordered_pairs", "random_pairs"]


def _angle_to(n: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle in [0, π] between columns of ``n (3, k)`` and ``v (3, k)``, via arctan2(|n×v|, n·v)."""
    cx = n[1] * v[2] - n[2] * v[1]
    cy = n[2] * v[0] - n[0] * v[2]
    cz = n[0] * v[1] - n[1] * v[0]
    s = np.sqrt(cx * cx + cy * cy + cz * cz)
    c = n[0] * v[0] + n[1] * v[1] + n[2] * v[2]
    return np.arctan2(s, c)


def _features_soa(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray, alpha: float) -> np.ndarray:
    """Features from coordinate-major ``(3, k)`` arrays (contiguous rows make every ufunc a flat loop)."""
    v = p2 - p1
    out = np.empty((v.shape[1], 3), v.dtype)
    d = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    out[:, 0] = d
    # the angle to -v is π minus the angle to v: one arctan2 per side, no second difference array
    out[:, 1] = _angle_to(n1, v)
    out[:, 2] = np.pi - _angle_to(n2, v)
    coincident = d == 0
    if coincident.any():
        out[coincident, 1:] = np.pi / 2
    out[:, 1:] *= alpha
    return out


def pair_features(p1, n1, p2, n2, alpha: float, dtype=np.float64) -> np.ndarray:
    """Features of oriented point pairs.

    Parameters
    ----------
    p1 : (n, 3) array_like
        First points, metres.
    n1 : (n, 3) array_like
        Unit normals at the first points.
    p2 : (n, 3) array_like
        Second points, metres.
    n2 : (n, 3) array_like
        Unit normals at the second points.
    alpha : float
        m/rad, the weight of the angles (``Params.alpha``).
    dtype : numpy dtype
        float64 (default) or float32 (faster, ~1e-7 relative precision).

    Returns
    -------
    (n, 3) ndarray
        ``(d, α·θ1, α·θ2)``, metres; coincident points get θ1 = θ2 = π/2.
    """
    dtype = np.dtype(dtype)
    arrs = [np.asarray(a, dtype) for a in (p1, n1, p2, n2)]
    if len({a.shape for a in arrs}) != 1 or arrs[0].ndim != 2 or arrs[0].shape[1] != 3:
        raise ValueError(f"pair_features needs four (n, 3) arrays, got {[a.shape for a in arrs]}")
    p1, n1, p2, n2 = (np.ascontiguousarray(a.T) for a in arrs)
    return _features_soa(p1, n1, p2, n2, alpha)


def features_of_pairs(points, normals, pairs, alpha: float, dtype=np.float64) -> np.ndarray:
    """Features of index pairs into a set of oriented points.

    Parameters
    ----------
    points : (n, 3) array_like
        Positions, metres.
    normals : (n, 3) array_like
        Unit normals.
    pairs : (k, 2) integer array_like
        Indices (i, j) of each pair.
    alpha : float
        m/rad, the weight of the angles (``Params.alpha``).
    dtype : numpy dtype
        float64 (default) or float32 (faster, ~1e-7 relative precision).

    Returns
    -------
    (k, 3) ndarray
        ``(d, α·θ1, α·θ2)`` of each pair, metres.
    """
    pt = np.ascontiguousarray(np.asarray(points, dtype).T)
    nt = np.ascontiguousarray(np.asarray(normals, dtype).T)
    pairs = np.asarray(pairs, np.int64)
    i = np.ascontiguousarray(pairs[:, 0])
    j = np.ascontiguousarray(pairs[:, 1])
    k = len(pairs)
    if k <= _PAIR_BLOCK:
        # np.take along axis 1 of (3, n) gathers three times faster than fancy-indexing (n, 3) rows
        return _features_soa(np.take(pt, i, axis=1), np.take(nt, i, axis=1),
                             np.take(pt, j, axis=1), np.take(nt, j, axis=1), alpha)
    # blocks of pairs: every temporary stays in the cache (whole-array passes over a query's ~10^6 pairs
    # spent most of their time waiting for memory); elementwise, so the features are the same
    out = np.empty((k, 3), pt.dtype)
    for s in range(0, k, _PAIR_BLOCK):
        e = min(s + _PAIR_BLOCK, k)
        bi, bj = i[s:e], j[s:e]
        out[s:e] = _features_soa(np.take(pt, bi, axis=1), np.take(nt, bi, axis=1),
                                 np.take(pt, bj, axis=1), np.take(nt, bj, axis=1), alpha)
    return out


#: pairs per block of :func:`features_of_pairs` (a multiple of every SIMD width)
_PAIR_BLOCK = 1 << 15


def all_ordered_pairs(m: int) -> np.ndarray:
    """Every ordered pair (i, j), i ≠ j, sorted by i then j.

    Parameters
    ----------
    m : int
        Number of points.

    Returns
    -------
    (m(m−1), 2) int64
        The pairs.
    """
    i, j = np.nonzero(~np.eye(m, dtype=bool))
    return np.stack([i, j], axis=1).astype(np.int64)


def pose_features(points, normals, alpha: float, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Features of every ordered pair of a pose's contacts.

    Parameters
    ----------
    points : (m, 3) array_like
        Contact positions, metres.
    normals : (m, 3) array_like
        The object's outward unit normals there.
    alpha : float
        m/rad, the weight of the angles (``Params.alpha``).
    dtype : numpy dtype
        float64 (default) or float32 (faster, ~1e-7 relative precision).

    Returns
    -------
    feats : (m(m−1), 3) ndarray
        ``(d, α·θ1, α·θ2)``; the feature of (j, i) is that of (i, j) with θ1, θ2 swapped.
    pairs : (m(m−1), 2) int64
        Contact indices (i, j) of each feature.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"pose_features needs (m, 3) points and normals, got {points.shape}, {normals.shape}")
    pairs = all_ordered_pairs(len(points))
    return features_of_pairs(points, normals, pairs, alpha, dtype=dtype), pairs


def random_pairs(n_points: int, n_pairs: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform random ordered pairs of distinct indices, drawn with replacement.

    Parameters
    ----------
    n_points : int
        Indices are in ``[0, n_points)`` (at least 2).
    n_pairs : int
        Number of pairs.
    rng : numpy.random.Generator
        The source of randomness.

    Returns
    -------
    (n_pairs, 2) int64
        The pairs (i ≠ j in each).
    """
    if n_points < 2:
        raise ValueError(f"need at least 2 points to form pairs, got {n_points}")
    i = rng.integers(0, n_points, n_pairs)
    j = rng.integers(0, n_points - 1, n_pairs)
    j += j >= i  # skip i: j is uniform over the other n - 1 indices
    return np.stack([i, j], axis=1)


def object_features(points, normals, n_features: int, rng: np.random.Generator, alpha: float,
                    dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Features of random ordered pairs of distinct oriented samples (drawn with replacement, A3).

    Parameters
    ----------
    points : (n, 3) array_like
        Oriented samples of an object (or of a region of it), metres, n >= 2.
    normals : (n, 3) array_like
        Their unit outward normals.
    n_features : int
        Number of features, e.g. :func:`n_object_features`.
    rng : numpy.random.Generator
        The source of randomness.
    alpha : float
        m/rad, the weight of the angles (``Params.alpha``).
    dtype : numpy dtype
        float64 (default) or float32 (faster, ~1e-7 relative precision).

    Returns
    -------
    feats : (n_features, 3) ndarray
        ``(d, α·θ1, α·θ2)``, metres.
    pairs : (n_features, 2) int64
        Indices into ``points``.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"object_features needs (n, 3) points and normals, got {points.shape}, "
                         f"{normals.shape}")
    pairs = random_pairs(len(points), int(n_features), rng)
    return features_of_pairs(points, normals, pairs, alpha, dtype=dtype), pairs


def n_object_features(area: float, params) -> int:
    """Number of object features for an area: ``round(params.feature_density * area)``.

    Parameters
    ----------
    area : float
        Surface area, m².
    params : Params
        ``feature_density`` (features per m²).

    Returns
    -------
    int
        The feature count.
    """
    return int(round(params.feature_density * float(area)))

"""Feature sets of an index build: every pose's contact-pair features, every object region's samples.

- Pose ``i``: every ordered pair of its contacts (both orders, ``grasplib.features.pose_features``), from the
  recorded contact points and the object's outward normals there; ``m(m−1)`` features for ``m`` contacts.
- Object region: oriented points at ``params.point_density`` on the region's faces only, then
  ``round(params.feature_density × region area)`` random ordered pairs (``grasplib.indexdata.sample_region``),
  drawn from a generator seeded by ``params.index_seed``, the object id and the region name, so a region's
  samples never depend on which other grasps or objects the library holds.
"""
from __future__ import annotations

import numpy as np

from grasplib.features import all_ordered_pairs, pair_features
from grasplib.indexdata import QueryFeatures, region_rng, sample_region  # noqa: F401  (re-exported)


def pose_feature_sets(points: list, normals: list, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated features of many poses.

    Poses with the same number of contacts are computed together in one vectorised call.

    Parameters
    ----------
    points, normals : lists of D arrays (m_i, 3): contact points (m) and outward object normals per pose
    alpha : m/rad

    Returns
    -------
    feats : (N, 3) float64, N = Σ m_i(m_i − 1), pose i's rows ``offsets[i]:offsets[i+1]``, in the order of
        ``grasplib.features.pose_features``
    pairs : (N, 2) int32 contact indices of each feature
    offsets : (D + 1,) int64
    """
    m = np.array([len(p) for p in points], dtype=np.int64)
    counts = m * (m - 1)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    feats = np.zeros((offsets[-1], 3))
    pairs_out = np.zeros((offsets[-1], 2), dtype=np.int32)
    for mm in np.unique(m):
        if mm < 2:
            continue
        poses = np.flatnonzero(m == mm)
        P = np.stack([np.asarray(points[i], np.float64) for i in poses])  # (B, m, 3)
        Nn = np.stack([np.asarray(normals[i], np.float64) for i in poses])
        pairs = all_ordered_pairs(int(mm))
        k = len(pairs)
        f = pair_features(P[:, pairs[:, 0]].reshape(-1, 3), Nn[:, pairs[:, 0]].reshape(-1, 3),
                          P[:, pairs[:, 1]].reshape(-1, 3), Nn[:, pairs[:, 1]].reshape(-1, 3), alpha)
        rows = (offsets[poses][:, None] + np.arange(k)).ravel()
        feats[rows] = f
        pairs_out[rows] = np.tile(pairs, (len(poses), 1))
    return feats, pairs_out, offsets

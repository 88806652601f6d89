"""Contacts, contact patches and thumb opposition from the dense hand skin.

Definitions (docs/evaluate.md):

- **contact point**: an object surface grid point (:func:`~.surface.surface_grid_points`) whose signed
  distance to the hand skin is at most ``Params.contact_threshold`` (inside counts), with the outward normal
  of its face; it belongs to the segment of its nearest capsule. ``contacts_per_segment`` counts them per
  hand segment (× the grid's area per point ≈ contact area).
- **touching segment**: a segment with at least one contact point; ``n_contacts`` is their number.
- **patch**: a connected component of the contact points, two points being linked when they are within
  ``Params.eval_patch_link`` (4 mm, twice the grid's covering radius: a contiguous contact region is one
  component) of each other *and* on the same segment or on a parent/child pair (so a finger rolling from
  its middle to its distal phalanx is one patch, and two neighbouring fingers side by side are two: each can
  push on its own). The points are first binned per segment into cubes of ``Params.eval_patch_cell``
  (1.5 mm) in the hand's frame and the bins linked by their first points (a scan carries a grid point every
  ~1 mm²: binning divides the pairs several-fold; in the hand's frame it moves with the grasp).
- **thumb opposition**: the thumb touches, and some other patch pushes against it: the largest angle
  between the thumb's push direction (the mean of −normal over its contact points) and a non-thumb patch's
  mean push direction is at least ``Params.eval_thumb_opposition``.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["patch_representatives", "patches", "thumb_opposition", "thumb_segments"]


def thumb_segments(hand) -> np.ndarray:
    """(S,) bool: the segments of the thumb (named ``thumb_*``)."""
    return np.array([n.startswith("thumb") for n in hand.segment_names])


def _adjacent(hand) -> np.ndarray:
    """(S, S) bool: same segment or parent/child."""
    S = hand.n_segments
    adj = np.eye(S, dtype=bool)
    for g, p in enumerate(hand.segment_parent):
        if p >= 0:
            adj[g, p] = adj[p, g] = True
    return adj


def _row_key(key: np.ndarray) -> np.ndarray | None:
    """(m,) int64 keys ordered as the rows of the int array ``key`` (m, c) lexicographically, equal exactly
    for equal rows: a 1-D ``np.unique`` of them gives the first indices and inverse of ``np.unique(key,
    axis=0)`` (which sorts structured rows, several times slower). None when the rows' spans do not fit in
    62 bits."""
    lo = key.min(axis=0)
    span = key.max(axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
        return None
    out = np.zeros(len(key), np.int64)
    for j in range(key.shape[1]):
        out = out * span[j] + (key[:, j] - lo[j])
    return out


def patches(hand, points: np.ndarray, segments: np.ndarray, link: float, cell: float | None = None) -> np.ndarray:
    """(m,) int patch label of each contact point (0..n_patches-1, numbered by first point).

    Parameters
    ----------
    hand : HandModel (segment tree)
    points : (m, 3) contact points, metres, in the hand's frame (so that binning moves with the grasp)
    segments : (m,) segment of each point
    link : metres, linkage distance
    cell : metres or None. With a cell, the points are first binned per segment into cubes of this edge and
        the bins (their first point) linked at ``link``; every point takes its bin's label. Same patches for
        contiguous regions, a fraction of the pairs (scans carry a grid point every ~1 mm²).
    """
    m = len(points)
    if m == 0:
        return np.zeros(0, np.int64)
    if cell:
        key = np.column_stack([segments, np.floor(points / cell).astype(np.int64)])
        flat = _row_key(key)
        _, first, inverse = (np.unique(key, axis=0, return_index=True, return_inverse=True) if flat is None
                             else np.unique(flat, return_index=True, return_inverse=True))
        rep = patches(hand, points[first], segments[first], link)
        lab = rep[inverse.reshape(-1)]
        # renumber by first occurrence over all the points
        _, f2 = np.unique(lab, return_index=True)
        order = np.argsort(f2)
        remap = np.empty(len(order), np.int64)
        remap[order] = np.arange(len(order))
        return remap[lab]
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    if len(pairs):
        adj = _adjacent(hand)
        pairs = pairs[adj[segments[pairs[:, 0]], segments[pairs[:, 1]]]]
    g = csr_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, labels = connected_components(g, directed=True, connection="weak")
    # renumber by first occurrence so labels do not depend on scipy's internal order
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(order), np.int64)
    remap[order] = np.arange(len(order))
    return remap[labels]


def thumb_opposition(push: np.ndarray, labels: np.ndarray, on_thumb: np.ndarray) -> tuple[bool, float]:
    """Whether the thumb and some other patch both touch, and the largest angle (rad) between the thumb's
    push direction and a non-thumb patch's mean push direction (NaN when either is missing).

    Parameters
    ----------
    push : (m, 3) unit push directions (−outward normal) of the contact points
    labels : (m,) patch labels
    on_thumb : (m,) bool, the point is on a thumb segment
    """
    if not on_thumb.any() or on_thumb.all():
        return False, float("nan")
    u_t = push[on_thumb].sum(axis=0)
    nt = np.linalg.norm(u_t)
    best = float("nan")
    for p in np.unique(labels[~on_thumb]):
        v = push[(labels == p) & ~on_thumb].sum(axis=0)
        nv = np.linalg.norm(v)
        if nt > 0 and nv > 0:
            ang = float(np.arccos(np.clip(u_t @ v / (nt * nv), -1.0, 1.0)))
            best = ang if not ang <= best else best
    return True, best


def patch_representatives(points: np.ndarray, depth_key: np.ndarray, labels: np.ndarray, k: int,
                           total: int | None = None) -> np.ndarray:
    """Indices of at most ``k`` points per patch (and ``total`` in all): per patch the deepest (smallest
    ``depth_key``), then farthest-point picks, so a patch's extent (its torsional grip) is kept with few
    points; patches take turns, the largest first, when ``total`` is binding. Deterministic."""
    n_p = int(labels.max()) + 1 if len(labels) else 0
    per = []
    for p in range(n_p):
        idx = np.flatnonzero(labels == p)
        first = idx[np.argmin(depth_key[idx])]
        chosen = [first]
        d = np.linalg.norm(points[idx] - points[first], axis=1)
        while len(chosen) < min(k, len(idx)):
            j = int(np.argmax(d))
            if d[j] <= 0:
                break
            chosen.append(idx[j])
            d = np.minimum(d, np.linalg.norm(points[idx] - points[idx[j]], axis=1))
        per.append((len(idx), p, chosen))
    per.sort(key=lambda x: (-x[0], x[1]))
    keep = []
    cap = total if total is not None else sum(len(c) for _, _, c in per)
    for rank in range(max((len(c) for _, _, c in per), default=0)):
        for _, _, c in per:
            if rank < len(c) and len(keep) < cap:
                keep.append(c[rank])
    return np.array(sorted(keep), np.int64)

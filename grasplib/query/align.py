"""Alignment (paper §6): rigid transforms carrying a pose's alignment triangle onto triangles of the query.

How test triangles are made (differs from the paper's footnote 2, on purpose)
---------------------------------------------------------------------------
The paper makes one test triangle per object feature: the feature's two points plus a *uniformly random*
third point, accepting it when the edges are within ``eps_edge`` and the vertex-normal/triangle-normal angles
within ``eps_angle`` of the alignment triangle's. On this machine that accepts 0.16 % of triangles
(reference/building-blocks.md). We instead

1. take each of the 6 ordered vertex pairs (i, j) of the alignment triangle (k the remaining vertex: that is
   every vertex correspondence) and find the query's feature pairs whose feature (d, α·θ1, α·θ2) lies in the
   box ±(eps_edge, α·eps_angle, α·eps_angle) around the edge's feature (a Chebyshev ball query in the
   query's feature tree); the first two points of a test triangle are such a pair;
2. *predict* the third point: in the pose, vertex k has fixed coordinates in the frame made by the edge
   direction x and the mean of the two normals' components perpendicular to x; the same frame on the query
   pair puts it on a circle about the pair's axis at the angle the normals suggest. Because the query's
   normals may differ from the pose's by up to ``eps_angle``, the circle is sampled over ±eps_angle/|s|
   around that angle (the whole circle when the normals nearly lie along the axis), one sample per
   ``eps_edge`` of arc, and each sample's nearest query point within ``eps_edge`` is a candidate third point;
3. accept with the paper's test (edges within ``eps_edge``, normal angles within ``eps_angle``), keep for
   each first pair the best accepted third point (one test triangle per object feature, as in the paper),
   remove duplicate triangles, solve the transforms by batched Kabsch (det +1) and keep the
   ``max_alignments_per_pose`` with the smallest acceptance error, best first (a random subsample changed
   entirely with one accepted triangle more or less, and with it the winner: issue 11).

A budget (``max_pairs``) on the first pairs per pose keeps the time bounded on big objects; the pairs kept
are then those whose features are nearest the edge's (normalised by the box), which give the most
accurate transforms. Everything is vectorised per ordered edge (6 numpy batches per pose).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from itertools import permutations

import numpy as np

from ..geometry import angle_between, kabsch

log = logging.getLogger(__name__)

#: ways of finding the query point near a predicted third point: "grid" (the fast path: a sample from
#: :class:`grasplib.proximity.NearestSampleGrid`, its distance measured) or "tree" (the nearest, k-d tree)
THIRD_POINT_METHODS = ("grid", "tree")

_PERMS = np.array(list(permutations(range(3))), dtype=np.int64)  # (6, 3): (i, j, k)


@dataclass
class AlignmentResult:
    """Transforms of one pose onto the query and what each step found.

    Attributes
    ----------
    transforms : (n, 4, 4) float64, rigid, carrying the pose's object frame onto the query's
    triangles : (n, 3) int64, query point indices matched to alignment-triangle vertices 0, 1, 2
    stats : counts (``pairs_found``, ``pairs_tested``, ``triangles_tested``, ``accepted``, ``unique``,
        ``kept``)
    """

    transforms: np.ndarray
    triangles: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.transforms)


def triangle_descriptor(points: np.ndarray, normals: np.ndarray):
    """Edge lengths and vertex-normal angles of triangles, batched.

    Parameters
    ----------
    points, normals : (..., 3, 3) vertices and their unit normals

    Returns
    -------
    edges : (..., 3) lengths of edges (0,1), (1,2), (2,0), metres
    gammas : (..., 3) angle (rad) between each vertex normal and the triangle normal
        ``N = (p1 − p0) × (p2 − p0)`` (right-hand rule in the given vertex order)
    """
    p0, p1, p2 = points[..., 0, :], points[..., 1, :], points[..., 2, :]
    edges = np.stack([np.linalg.norm(p1 - p0, axis=-1), np.linalg.norm(p2 - p1, axis=-1),
                      np.linalg.norm(p0 - p2, axis=-1)], axis=-1)
    N = np.cross(p1 - p0, p2 - p0)
    gammas = angle_between(normals, N[..., None, :])
    return edges, gammas


def _edge_feature(p1, n1, p2, n2, alpha):
    """Pair feature (d, α·θ1, α·θ2) of one or many pairs (see grasplib.features.pair_features)."""
    d = p2 - p1
    return np.stack([np.linalg.norm(d, axis=-1), alpha * angle_between(n1, d), alpha * angle_between(n2, -d)],
                    axis=-1)


def _unit(v, eps=1e-12):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def _pair_frames(p1, n1, p2, n2, axes=None):
    """Frames (..., 3, 3) (rows x, y, z) of oriented pairs and the length |s| of the normals' mean.

    x runs from p1 to p2; y is the mean of the normals' parts perpendicular to x; when that mean vanishes
    (|s| < 1e-6: the normals along the pair's axis, e.g. across a cylinder or between opposite faces of a
    box), y is the perpendicular part of the row of ``axes`` (3, 3) least aligned with x. The query passes
    its samples' principal axes (:func:`grasplib.query.shape.sample_frame`), which move with the query, so
    such pairs predict the same third points after a rigid motion; without ``axes`` (the pose's triangle)
    the object frame's axes are used.
    """
    x, _ = _unit(p2 - p1)
    s = 0.5 * ((n1 - np.sum(n1 * x, -1, keepdims=True) * x) + (n2 - np.sum(n2 * x, -1, keepdims=True) * x))
    y, s_len = _unit(s)
    A = np.eye(3) if axes is None else np.asarray(axes, np.float64)
    ref = A[np.argmin(np.abs(x @ A.T), axis=-1)]
    y_alt, _ = _unit(ref - np.sum(ref * x, -1, keepdims=True) * x)
    y = np.where((s_len < 1e-6)[..., None], y_alt, y)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-2), s_len


def _smallest(key: np.ndarray, tie: np.ndarray, k: int) -> np.ndarray:
    """Sorted indices of the ``k`` smallest ``key``, ties broken by smallest ``tie``: the first ``k`` of
    ``np.lexsort((tie, key))``, found by partition (linear) instead of a full sort."""
    if k >= len(key):
        return np.arange(len(key))
    thr = np.partition(key, k - 1)[k - 1]
    below = np.flatnonzero(key < thr)
    at = np.flatnonzero(key == thr)
    at = at[np.argsort(tie[at], kind="stable")[: k - len(below)]]
    return np.sort(np.concatenate([below, at]))


#: slack on the cosines of :func:`_gamma_prefilter` (rounding of unit normals and of the cosine bounds)
_COS_SLACK = 1e-6


def _gamma_prefilter(pq: np.ndarray, nq: np.ndarray, gammas: np.ndarray, eps: float) -> np.ndarray:
    """(h,) bool, False only for triangles certainly failing ``|γ − gammas| <= eps`` at some vertex.

    ``pq, nq`` (h, 3, 3) vertices and unit normals; ``gammas`` (3,) the pose's angles (rad). The angle γ
    between a unit normal and the triangle normal N lies in ``[g − eps, g + eps]`` exactly when its cosine
    ``n·N/|N|`` lies in ``[cos(min(g + eps, π)), cos(max(g − eps, 0))]``; the bounds are widened by
    :data:`_COS_SLACK`, and a degenerate triangle (N = 0) passes, so that the exact test decides.
    """
    N = np.cross(pq[:, 1] - pq[:, 0], pq[:, 2] - pq[:, 0])  # (h, 3)
    nN = np.einsum("hvk,hk->hv", nq, N)
    lenN = np.sqrt(np.einsum("hk,hk->h", N, N))
    c_lo = np.cos(np.minimum(gammas + eps, np.pi)) - _COS_SLACK
    c_hi = np.cos(np.maximum(gammas - eps, 0.0)) + _COS_SLACK
    # compare n·N with the bounds scaled by |N| (no division: N = 0 passes since 0 is within the bounds
    # scaled by 0)
    ok = (nN >= c_lo * lenN[:, None]) & (nN <= c_hi * lenN[:, None])
    return ok.all(axis=1)


def align_pose(tri_points: np.ndarray, tri_normals: np.ndarray, shape, params, rng: np.random.Generator,
               max_pairs: int | None = None, method: str = "grid") -> AlignmentResult:
    """Transforms carrying one pose's alignment triangle onto the query (see the module docstring).

    Parameters
    ----------
    tri_points, tri_normals : (3, 3) the alignment triangle's contact points and outward object normals, in
        the frame of the pose's own object (metres)
    shape : :class:`grasplib.query.shape.QueryShape`
    params : :class:`grasplib.params.Params` (eps_edge, eps_angle, alpha, max_alignments_per_pose,
        align_max_pairs, align_grid_cell)
    rng : generator for the tie-breaks among first pairs of exactly equal deviation
    max_pairs : first pairs examined at most (default ``params.align_max_pairs``)
    method : how a predicted third point finds its query point (:data:`THIRD_POINT_METHODS`): "grid" takes
        the sample a voxel grid holds (built once per query, :meth:`QueryShape.sample_grid`) when it is within
        ``eps_edge``, "tree" the nearest sample within ``eps_edge`` (k-d tree, ~5x slower). Either way the
        paper's acceptance test decides; the grid finds a sample for ~95 % of the predictions the tree does

    Returns
    -------
    AlignmentResult
    """
    tri_points = np.asarray(tri_points, np.float64)
    tri_normals = np.asarray(tri_normals, np.float64)
    if tri_points.shape != (3, 3) or tri_normals.shape != (3, 3):
        raise ValueError(f"alignment triangle must be (3, 3) points and normals, got {tri_points.shape}, "
                         f"{tri_normals.shape}")
    if method not in THIRD_POINT_METHODS:
        raise ValueError(f"unknown third-point method {method!r} (expected one of {THIRD_POINT_METHODS})")
    max_pairs = int(params.align_max_pairs if max_pairs is None else max_pairs)
    eps_e, eps_a, alpha = params.eps_edge, params.eps_angle, params.alpha
    stats = {"pairs_found": 0, "pairs_tested": 0, "triangles_tested": 0, "accepted": 0, "unique": 0, "kept": 0}
    empty = AlignmentResult(np.zeros((0, 4, 4)), np.zeros((0, 3), np.int64), stats)
    if shape.n_points < 3 or len(shape.features) == 0:
        return empty

    # 1. first pairs: query features in the box around each ordered edge's feature
    centres = _edge_feature(tri_points[_PERMS[:, 0]], tri_normals[_PERMS[:, 0]],
                            tri_points[_PERMS[:, 1]], tri_normals[_PERMS[:, 1]], alpha)
    half = np.array([eps_e, alpha * eps_a, alpha * eps_a])
    # the query's features in the box around each edge's: the rows a k-d tree's Chebyshev ball query cut to the
    # box finds, from sorted slices (FeatureBoxes), in that sorted order: only exact ties of the deviation at
    # the cut below depend on the order, and there the tree's order is restored
    boxes = shape.feature_boxes(alpha)
    hits = [boxes.box(c, half) for c in centres]  # sorted positions in boxes
    perm_of = np.concatenate([np.full(len(h), p, np.int64) for p, h in enumerate(hits)])
    pos_of = np.concatenate(hits)
    stats["pairs_found"] = int(len(pos_of))
    if len(pos_of) == 0:
        return empty
    if len(pos_of) > max_pairs:
        # the closest matches first: a pair whose feature is nearer the edge's gives a more accurate
        # transform (random ties broken by the generator so equal features are not taken in index order)
        # the deviation from features recomputed in float64: the stored ones are float32-computed (retrieval's
        # speed), whose rounding (~1e-7 relative) differs after a rigid motion of the query and reordered the
        # pairs at the cut (seven predictions and one triangle of thousands on the paper17 mug)
        rel = boxes.f64_of(pos_of)  # (computed once a query: the poses share the query's pairs)
        rel -= centres[perm_of]
        rel /= half
        dev = np.einsum("ij,ij->i", rel, rel)  # squared: same order
        thr = np.partition(dev, max_pairs - 1)[max_pairs - 1]
        if np.count_nonzero(dev <= thr) > max_pairs:  # exact ties at the cut: the generator decides, in the
            # order of the k-d tree's answer (as ever: the same pairs as before this index)
            hits = [boxes.tree_order(h, shape.feature_tree) for h in hits]
            perm_of = np.concatenate([np.full(len(h), p, np.int64) for p, h in enumerate(hits)])
            pos_of = np.concatenate(hits)
            rel = boxes.f64_of(pos_of)
            rel -= centres[perm_of]
            rel /= half
            dev = np.einsum("ij,ij->i", rel, rel)
            pick = _smallest(dev, rng.random(len(dev)), max_pairs)
        else:
            pick = np.flatnonzero(dev <= thr)
        perm_of, pos_of = perm_of[pick], pos_of[pick]
    feat_of = boxes.order[pos_of]
    stats["pairs_tested"] = int(len(feat_of))

    # the alignment triangle's descriptor in each vertex order
    pose_edges, pose_gammas = triangle_descriptor(tri_points[_PERMS], tri_normals[_PERMS])  # (6, 3)
    pose_frames, pose_s = _pair_frames(tri_points[_PERMS[:, 0]], tri_normals[_PERMS[:, 0]],
                                       tri_points[_PERMS[:, 1]], tri_normals[_PERMS[:, 1]])
    local_k = np.einsum("pij,pj->pi", pose_frames, tri_points[_PERMS[:, 2]] - tri_points[_PERMS[:, 0]])

    P, Nq = shape.points, shape.normals
    found_tri, found_err = [], []
    for p in range(6):
        sel = perm_of == p
        if not sel.any():
            continue
        a_idx, b_idx = shape.pairs[feat_of[sel], 0], shape.pairs[feat_of[sel], 1]
        pa, pb, na, nb = P[a_idx], P[b_idx], Nq[a_idx], Nq[b_idx]
        frames, _ = _pair_frames(pa, na, pb, nb, shape.frame_axes)  # (B, 3, 3)
        ux, uy, uz = local_k[p]
        rho = float(np.hypot(uy, uz))
        phi0 = float(np.arctan2(uz, uy))
        # angular uncertainty of the predicted angle about the axis, from the normal tolerance
        half_phi = np.pi if pose_s[p] < 1e-6 else min(np.pi, eps_a / pose_s[p])
        n_phi = 1 if rho < eps_e else int(np.ceil(2 * half_phi * rho / eps_e)) + 1
        if half_phi >= np.pi:
            phis = phi0 + np.linspace(-np.pi, np.pi, n_phi, endpoint=False)
        else:
            phis = phi0 + np.linspace(-half_phi, half_phi, n_phi)
        local = np.stack([np.full(n_phi, ux), rho * np.cos(phis), rho * np.sin(phis)], axis=-1)  # (M, 3)
        pred = (pa[:, None, :] + local @ frames).reshape(-1, 3)  # (B·M, 3)
        if method == "grid":  # one gather a prediction instead of a k-d search near a dense surface
            dist, c_idx = shape.sample_grid(params.align_grid_cell, eps_e).near(pred, eps_e)
        else:  # (a bounded search fails fast in the air: filtering by distance bounds first was slower)
            dist, c_idx = shape.nearest_point(pred, upper=eps_e)
        hit = np.flatnonzero(np.isfinite(dist))  # only samples with a query point near the circle
        stats["triangles_tested"] += int(len(hit))
        first = hit // n_phi
        tq = np.stack([a_idx[first], b_idx[first], c_idx[hit]], axis=-1)  # (h, 3) for pose vertices (i, j, k)
        # the paper's test in two steps, the cheap edges first (the same verdicts as all at once)
        pq = P[tq]
        de = np.abs(np.linalg.norm(pq[:, [1, 2, 0]] - pq, axis=-1) - pose_edges[p])
        acc = np.all(de <= eps_e, -1) & (tq[:, 2] != tq[:, 0]) & (tq[:, 2] != tq[:, 1])
        tq, first, pq, de = tq[acc], first[acc], pq[acc], de[acc]
        nq = Nq[tq]
        # the angles' test on cosines first (no arctan2; cos is monotone on [0, π], a slack covers the
        # rounding), then the exact test on the few triangles that pass it: the same verdicts
        maybe = _gamma_prefilter(pq, nq, pose_gammas[p], eps_a)
        tq, first, pq, nq, de = tq[maybe], first[maybe], pq[maybe], nq[maybe], de[maybe]
        _, g_q = triangle_descriptor(pq, nq)
        dg = np.abs(g_q - pose_gammas[p])
        acc = np.all(dg <= eps_a, -1)
        if not acc.any():
            continue
        tq, first = tq[acc], first[acc]
        err = np.max(de[acc], -1) / eps_e + np.max(dg[acc], -1) / eps_a
        # the best accepted third point of each first pair: one test triangle per object feature
        order = np.lexsort((err, first))
        _, lead = np.unique(first[order], return_index=True)
        tq = tq[order[lead]]
        tri012 = np.empty_like(tq)
        tri012[:, _PERMS[p]] = tq  # columns back to pose vertices (0, 1, 2)
        found_tri.append(tri012)
        found_err.append(err[order[lead]])
    if not found_tri:
        return empty
    tri = np.concatenate(found_tri)
    err = np.concatenate(found_err)
    stats["accepted"] = int(len(tri))
    # distinct triangles, each with its smallest error, best fit first (ties by the triangle's points): the
    # cap keeps the best-fitting ones. A random subsample here made the survivors, and so the winner, change
    # when one near-threshold triangle more or less was accepted (a mesh saved in another format)
    tri, first = np.unique(tri[np.argsort(err, kind="stable")], axis=0, return_index=True)
    err = np.sort(err, kind="stable")[first]
    stats["unique"] = int(len(tri))
    cap = int(params.max_alignments_per_pose)
    # err rounded (1e-9 of its scale of ~1) so that the exact ties of a symmetric mesh's mirror-image triangles,
    # which rounding splits differently after a rigid motion, fall to the triangles' sample indices
    best = np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0], np.round(err, 9)))[:cap]
    tri = tri[best]
    stats["kept"] = int(len(tri))
    R, t = kabsch(np.broadcast_to(tri_points, (len(tri), 3, 3)), P[tri])
    T = np.zeros((len(tri), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return AlignmentResult(T, tri, stats)

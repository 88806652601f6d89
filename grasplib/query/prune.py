"""Pruning of poor transforms (paper §7), with a count of what each test removed.

Tests, in order (a transform removed by one test is not counted by the next):

1. ``contact_distance``: every contact of the pose, transformed, has a query oriented point within
   ``params.contact_dist`` (bounded k-d tree query on the oriented points of the *whole* query mesh: the
   region decides where the alignment triangle goes, not which part of the object a finger may touch);
2. ``contact_angle``: the transformed contact normal is within ``params.contact_angle`` of that point's
   normal;
3. ``penetration``: the deepest point of the hand's skin (in the captured posture) lies no more than
   ``params.penetration`` inside the *whole* query mesh (A11). The skin is the hand's collision capsules
   (``hand.capsules``; the skin samples lie on them): a capsule's depth is its radius minus the signed
   distance of its axis, sampled every ``params.prune_axis_spacing``, so ~130 points stand for the 652 skin samples.
   Signed distance: the fast approximate field (grasplib.proximity.PointField) for every point, then the
   exact mesh query (SurfaceQuery) for the deep points of the transforms whose verdict the field's error
   could change (within ``params.prune_field_tolerance`` of the limit).

Fast path (``method="bounds"``, the default): certain bounds on the distance to the surface from a voxel
grid (:class:`grasplib.proximity.DistanceBounds`, one array gather a point) decide the easy cases first,
and only the rest is measured as above. A transform with a contact certainly farther than
``contact_dist`` from the surface (hence from every oriented point) fails ``contact_distance`` without a
tree search; a capsule-axis point certainly outside and farther than ``radius − penetration`` cannot
penetrate too deep, one certainly inside and deeper than ``penetration − radius`` certainly does. So the
verdicts are those of the measurement (the bounds never err), except that a point more than
``params.field_reach`` deep counts as penetrating where the field alone would have
missed it. The signed bounds need a closed mesh (their side comes from a flood fill); on an open mesh only
the contact bound is used. The penetration bounds are taken first on every ``params.prune_bounds_stride``-th point: the
transforms those already put certainly too deep need no more (the verdicts are the same; such a transform's
depth is a smaller lower bound, still above the limit). The field then searches the open points of those
columns first: a transform one of them puts deeper than the limit + ``params.prune_field_tolerance`` is
removed without its other points searched (no exact re-measure could keep it: the same verdicts).
``method="field"`` measures everything (the reference the fast path is tested against).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

#: Pruning tests in the order they run (keys of PruneResult.removed).
TESTS = ("contact_distance", "contact_angle", "penetration")


#: pruning methods: "bounds" (certain voxel bounds decide the easy cases first) or "field" (measure all)
METHODS = ("bounds", "field")


@dataclass
class PruneResult:
    """Which transforms survive and why the others fell out.

    Attributes
    ----------
    keep : (n,) bool
    removed : dict test name -> number of transforms it removed (see :data:`TESTS`)
    failed : (n,) object array, the name of the test that removed each transform ("" if kept)
    max_penetration : (n,) float, deepest skin point (m, >= 0; NaN where not measured). With the fast path, a
        transform the bounds decided alone has a bound instead: a lower bound (> the limit) if removed, an
        upper bound (<= the limit) if kept
    skin : with ``skin_bounds`` (the bounds path, a closed mesh), ``(x, lo, hi)`` of the kept transforms in
        order: their moved skin points (s, k, 3) and the certain bounds ``lo <= sd <= hi`` (s, k) of each,
        as the penetration test computed them (None otherwise)
    """

    keep: np.ndarray
    removed: dict = field(default_factory=dict)
    failed: np.ndarray | None = None
    max_penetration: np.ndarray | None = None
    skin: tuple | None = None


def apply(transforms: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Points ``x`` (k, 3) under each of ``transforms`` (n, 4, 4): (n, k, 3)."""
    # one (k, 3) @ (3, 3n) product (BLAS) instead of a batched einsum: ~10x faster for n in the thousands
    return rotate(transforms, x) + transforms[:, None, :3, 3]


def rotate(transforms: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors ``v`` (k, 3) under the rotations of ``transforms`` (n, 4, 4): (n, k, 3)."""
    n, k = len(transforms), len(v)
    R = np.ascontiguousarray(transforms[:, :3, :3].transpose(2, 0, 1)).reshape(3, 3 * n)  # [j, (n, i)]
    return (np.asarray(v, np.float64) @ R).reshape(k, n, 3).transpose(1, 0, 2)


def capsule_samples(a: np.ndarray, b: np.ndarray, radius: np.ndarray, spacing: float):
    """Points along capsule axes and their radii: the hand's collision volume as (k, 3) points + (k,) offsets.

    ``spacing`` (metres, ``params.prune_axis_spacing``) is the largest gap between points along an axis.

    A capsule penetrates a surface by ``radius − sd(axis point)`` at its deepest axis point, so these few
    points stand for every skin point on the capsule (the skin samples lie on the capsules).
    """
    length = np.linalg.norm(b - a, axis=-1)
    # the tolerance keeps the count of a capsule whose length is a multiple of the spacing the same in every
    # posture (posed lengths differ by rounding; callers stack the samples of several postures)
    n = np.maximum(2, np.ceil(length / spacing - 1e-6).astype(np.int64) + 1)
    cap = np.repeat(np.arange(len(a)), n)
    t = np.concatenate([np.linspace(0.0, 1.0, k) for k in n])
    pts = a[cap] + t[:, None] * (b[cap] - a[cap])
    return pts, np.asarray(radius, np.float64)[cap]


def penetration_depth(shape, x: np.ndarray, params, offset: np.ndarray | None = None,
                      band: float | None = None, method: str = "bounds", intervals: dict | None = None) -> np.ndarray:
    """Deepest penetration (m, >= 0) of each set of points ``x`` (n, k, 3) into the whole query mesh.

    ``depth = max(0, offset − sd)`` with ``offset`` (k,) the radius of capsule-axis points (0 for skin
    points). The approximate field measures every point. Where its deepest value is within ``band``
    (default ``params.prune_field_tolerance``) of
    ``params.penetration`` (so the verdict could go either way), the points it puts deeper than
    ``penetration − band`` are measured again exactly and the exact values decide; elsewhere the field's
    answer stands (its error is about the sample spacing, ~1 mm at the default density).

    With ``method="bounds"`` (and a closed mesh) the certain bounds of :attr:`QueryShape.bounds` decide first
    (see the module docstring): only the points they leave open, of the transforms they leave open, are
    measured; the others get a bound as their depth. ``intervals`` (a dict, bounds path only): set to the
    bounds pass's ``rows`` (r,) (the rows of ``x`` it bounded in full: all but those the strided pass put too
    deep), their points ``x`` (r, k, 3) and ``lo``, ``hi`` (r, k) (:meth:`DistanceBounds.sd_interval`).
    """
    if method not in METHODS:
        raise ValueError(f"unknown pruning method {method!r} (expected one of {METHODS})")
    n, k, _ = x.shape
    if n == 0:
        return np.zeros(0)
    band = params.prune_field_tolerance if band is None else float(band)
    off = np.zeros(k) if offset is None else np.asarray(offset, np.float64)
    bounds = shape.bounds if method == "bounds" and shape.closed else None
    if bounds is None:
        return _measured_depth(shape, x, off, params, band)
    limit = params.penetration
    depth = np.empty(n)
    # early exit: every params.prune_bounds_stride-th point first; the transforms those certainly put too deep (most of
    # the pruned ones: a sunk capsule has several deep axis points) need no more bounds. Their depth is the
    # lower bound found (> limit), as for any transform the bounds remove
    sub_cols = np.arange(0, k, params.prune_bounds_stride)
    _, hi1 = bounds.sd_interval(x[:, sub_cols])
    lo1 = np.maximum(0.0, off[sub_cols] - hi1).max(axis=1)
    bad1 = lo1 > limit
    depth[bad1] = lo1[bad1]
    rest = np.flatnonzero(~bad1)
    x = x[rest]
    lo, hi = bounds.sd_interval(x)  # (r, k)
    if intervals is not None:
        intervals.update(rows=rest, x=x, lo=lo, hi=hi)
    depth_hi = np.maximum(0.0, off - lo)  # deepest each point can be
    depth_lo = np.maximum(0.0, off - hi)  # shallowest it can be
    bad = depth_lo.max(axis=1) > limit
    open_pt = (depth_hi > limit) & ~bad[:, None]
    depth_rest = np.where(bad, depth_lo.max(axis=1), depth_hi.max(axis=1))
    rows = np.flatnonzero(open_pt.any(axis=1))
    if len(rows):
        # measure only the open points; the others are certainly within the limit
        sub = open_pt[rows]
        # the open points on the strided columns first: a row one of them puts deeper than limit + band is
        # removed whatever its other points (no exact pass can save it: the same verdicts), and its other
        # points are not searched (its depth a lower bound above the limit, as where the bounds decide)
        strided = np.zeros(k, bool)
        strided[sub_cols] = True
        first_pass = sub & strided
        r1, c1 = np.nonzero(first_pass)
        d1 = np.maximum(0.0, off[c1] - shape.signed_distance(x[rows[r1], c1], exact=False))
        sure = np.zeros(len(rows), bool)
        sure[r1[d1 > limit + band]] = True
        second = sub & ~first_pass & ~sure[:, None]
        r2, c2 = np.nonzero(second)
        d2 = np.maximum(0.0, off[c2] - shape.signed_distance(x[rows[r2], c2], exact=False))
        sub = first_pass | second  # the points measured
        r_idx, c_idx, d_pt = np.r_[r1, r2], np.r_[c1, c2], np.r_[d1, d2]
        pts = x[rows[r_idx], c_idx]
        d_row = np.full(len(rows), -np.inf)
        np.maximum.at(d_row, r_idx, d_pt)
        unsure = np.abs(d_row - limit) <= band
        if unsure.any():  # the field could be wrong about these verdicts: their deep points exactly
            in_unsure = unsure[r_idx]
            redo = np.flatnonzero(in_unsure & (d_pt > limit - band))
            # one exact point deeper than the limit removes its transform (~40 µs a point): each row's
            # deepest by the field first, the others only for the rows it leaves in (the same verdicts; a
            # removed transform's depth is then a lower bound, as where the bounds decide)
            by_row = redo[np.lexsort((-d_pt[redo], r_idx[redo]))]
            lead = np.ones(len(by_row), bool)
            lead[1:] = r_idx[by_row[1:]] != r_idx[by_row[:-1]]
            first, later = by_row[lead], by_row[~lead]
            d_pt[first] = np.maximum(0.0, off[c_idx[first]] - shape.signed_distance(pts[first], exact=True))
            failed = np.zeros(len(rows), bool)
            failed[r_idx[first[d_pt[first] > limit]]] = True
            later = later[~failed[r_idx[later]]]
            d_pt[later] = np.maximum(0.0, off[c_idx[later]] - shape.signed_distance(pts[later], exact=True))
            done = np.r_[first, later]
            left = in_unsure & ~failed[r_idx]  # rows measured in full: their field points count too
            d_row[unsure] = -np.inf
            np.maximum.at(d_row, r_idx[left], d_pt[left])
            np.maximum.at(d_row, r_idx[done], d_pt[done])
        # measured points decide; the unmeasured ones are within the limit (report the larger value)
        closed_hi = np.where(sub, 0.0, depth_hi[rows]).max(axis=1)
        depth_rest[rows] = np.where(d_row > limit, d_row, np.maximum(closed_hi, d_row))
    depth[rest] = depth_rest
    return depth


def _measured_depth(shape, x, off, params, band):
    """The measured depth (field, exact near the limit) of every point: the reference path."""
    n, k, _ = x.shape
    sd = shape.signed_distance(x.reshape(-1, 3), exact=False).reshape(n, k)
    depth = np.maximum(0.0, off - sd).max(axis=1)
    unsure = np.flatnonzero(np.abs(depth - params.penetration) <= band)
    if len(unsure):
        sub = sd[unsure]
        deep = off - sub > params.penetration - band
        rows, cols = np.nonzero(deep)
        sub[rows, cols] = shape.signed_distance(x[unsure[rows], cols], exact=True)
        depth[unsure] = np.maximum(0.0, off - sub).max(axis=1)
    return depth


def prune_transforms(transforms: np.ndarray, contact_points: np.ndarray, contact_normals: np.ndarray,
                     skin_points: np.ndarray | None, shape, params, skin_offset: np.ndarray | None = None,
                     method: str = "bounds", skin_bounds: bool = False) -> PruneResult:
    """Run the pruning tests on one pose's transforms.

    Parameters
    ----------
    transforms : (n, 4, 4) from the pose's object frame to the query's
    contact_points, contact_normals : (m, 3) the pose's contacts and outward object normals (pose's frame)
    skin_points : (k, 3) the hand's skin in the captured posture, in the pose's object frame: skin samples, or
        capsule-axis points (:func:`capsule_samples`) with their radii as ``skin_offset``; None skips the
        penetration test
    skin_offset : optional (k,) depth offsets of ``skin_points`` (capsule radii; default 0)
    shape : QueryShape
    params : Params (contact_dist, contact_angle, penetration)
    method : "bounds" (default: certain voxel bounds first) or "field" (measure everything); same verdicts
        up to the field's reach (module docstring)
    skin_bounds : keep the kept transforms' skin points and their bounds (``PruneResult.skin``): the
        pipeline's fit measures the same points (their bounds are not computed twice)

    Returns
    -------
    PruneResult
    """
    n = len(transforms)
    skin = None
    failed = np.full(n, "", dtype=object)
    removed = dict.fromkeys(TESTS, 0)
    depth = np.full(n, np.nan)
    if n == 0:
        return PruneResult(np.zeros(0, bool), removed, failed, depth)
    if method not in METHODS:
        raise ValueError(f"unknown pruning method {method!r} (expected one of {METHODS})")
    m = len(contact_points)
    X = apply(transforms, contact_points)  # (n, m, 3)
    bounds = shape.bounds if method == "bounds" else None
    if bounds is not None:
        # a contact certainly farther than contact_dist from the surface is farther from every sample
        _, lower = bounds.bounds(X)
        maybe = np.flatnonzero((lower <= params.contact_dist).all(axis=1))
    else:
        maybe = np.arange(n)
    idx = np.zeros((n, m), np.int64)
    if method == "bounds":
        # one contact at a time, each only for the transforms every earlier contact passed (the searches
        # cost microseconds a point; most transforms fail on one contact). Callers put the contacts most
        # likely to fail first (the pipeline: those off the alignment triangle)
        for j in range(m):
            if not len(maybe):
                break
            dist, ix = shape.nearest_whole_point(X[maybe, j], upper=params.contact_dist)
            ok = np.isfinite(dist)
            idx[maybe[ok], j] = ix[ok]
            maybe = maybe[ok]
        near = np.zeros(n, bool)
        near[maybe] = True
    else:
        dist, ix = shape.nearest_whole_point(X.reshape(-1, 3), upper=params.contact_dist)
        near = np.isfinite(dist).reshape(n, m).all(axis=1)
        idx = ix.reshape(n, m)
    failed[~near] = "contact_distance"
    removed["contact_distance"] = int((~near).sum())

    alive = np.flatnonzero(near)
    if len(alive):
        nrm = rotate(transforms[alive], contact_normals)  # (a, m, 3)
        qn = shape.whole_normals[idx[alive]]
        cos = np.einsum("amk,amk->am", nrm, qn)
        ok = (cos >= np.cos(params.contact_angle)).all(axis=1)
        failed[alive[~ok]] = "contact_angle"
        removed["contact_angle"] = int((~ok).sum())
        alive = alive[ok]

    if len(alive) and skin_points is not None and len(skin_points):
        iv = {} if skin_bounds else None
        d = penetration_depth(shape, apply(transforms[alive], skin_points), params, offset=skin_offset,
                              method=method, intervals=iv)
        depth[alive] = d
        bad = d > params.penetration
        failed[alive[bad]] = "penetration"
        removed["penetration"] = int(bad.sum())
        alive = alive[~bad]
        if iv:  # every kept transform was bounded in full (the strided pass's are too deep)
            at = np.searchsorted(iv["rows"], np.flatnonzero(~bad))
            skin = (iv["x"][at], iv["lo"][at], iv["hi"][at])

    keep = np.zeros(n, bool)
    keep[alive] = True
    return PruneResult(keep, removed, failed, depth, skin)

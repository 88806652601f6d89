"""Match-count weights of pose features (paper §5, Eqs. 4-8; register A5, A6, A7).

For pose ``i`` with features ``P_ik`` (rows ``offsets[i]:offsets[i+1]`` of the concatenated ``(N, 3)`` array):

- ``ε_i = eps_fraction × max_{k,l} Dist(P_ik − P_il)`` (A5), used in numerator and denominator alike;
- numerator ``num_ik = matchCount(Q_i, P_ik)``: object features of pose ``i``'s own object *region* within
  ``ε_i`` (strictly). A7 (both points of a pair in the region) holds by construction: the region's features
  are drawn from points sampled on the region only;
- denominator ``den_ik = Σ_{j≠i} matchCount(P_j, P_ik)``, i.e. every pose feature of the library within
  ``ε_i`` minus those of pose ``i`` itself (its own count includes the feature itself);
- ``w_ik = num_ik / (den_ik + denominator_smoothing)`` (A6) and ``W_i = Σ_k w_ik`` (Eq. 4).

Counts are integers and exact (output-insensitive counting trees, :mod:`grasplib.counting`: whole k-d nodes
inside the ε-ball are added by their count, only nodes on the sphere are checked point by point), so an
incremental build that adds or removes poses changes existing denominators by exact integer deltas and
equals a full rebuild.

Memory: the numerators are counted one object region at a time (sampled, counted, released), the
denominators in blocks of rows against one counting tree of every pose feature, so a build holds the pose
features (~100 bytes each with their tree) and one region's samples, never all of them.
"""
from __future__ import annotations

import logging
import math

import numba
import numpy as np

from grasplib.counting import RangeCounter, counts, run_chunks, spatial_order
from grasplib.matching import rows_of, segment_sums

log = logging.getLogger(__name__)

#: denominator rows counted per block (one progress step; one Dask task of a distributed build)
DEN_BLOCK = 200_000


def pose_eps_and_own(feats: np.ndarray, offsets: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """ε of every pose and the within-pose match count of every feature.

    One compiled pass over each pose's feature pairs (O(Σ n_i²) time, no (n, n) matrices in memory).

    Parameters
    ----------
    feats : (N, 3) float64 concatenated pose features
    offsets : (D + 1,) int64
    fraction : params.eps_fraction

    Returns
    -------
    eps : (D,) float64, metres: fraction × the largest distance between two features of the pose
    own : (N,) int64, features of the same pose at Dist < ε_i, the feature itself included
    """
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    feats = np.ascontiguousarray(feats, dtype=np.float64).reshape(-1, 3)
    eps = np.zeros(len(offsets) - 1)
    own = np.zeros(len(feats), dtype=np.int64)
    if len(offsets) - 1 <= _FEW_POSES:  # an update's few poses: numpy, no compiled kernel to load
        for i in range(len(offsets) - 1):
            x = feats[offsets[i]:offsets[i + 1]]
            if len(x) == 0:
                continue
            d = x[:, None, :] - x[None, :, :]
            dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])
            eps[i] = fraction * dist.max()  # the same operations, in the same order, as _eps_and_own
            own[offsets[i]:offsets[i + 1]] = np.count_nonzero(dist < eps[i], axis=1)
    elif len(feats):
        run_chunks(lambda a, b: _eps_and_own(feats, offsets, float(fraction), eps, own, a, b), len(offsets) - 1, 64)
    return eps, own


#: up to this many poses ε is computed with numpy (loading the compiled kernel costs more)
_FEW_POSES = 32


@numba.njit(cache=True, nogil=True)
def _eps_and_own(feats, offsets, fraction, eps, own, p0, p1):
    for i in range(p0, p1):
        s, e = offsets[i], offsets[i + 1]
        m2 = 0.0
        for a in range(s, e):
            for b in range(s, e):
                dx = feats[a, 0] - feats[b, 0]
                dy = feats[a, 1] - feats[b, 1]
                dz = feats[a, 2] - feats[b, 2]
                m2 = max(m2, dx * dx + dy * dy + dz * dz)
        r = fraction * math.sqrt(m2)
        eps[i] = r
        for a in range(s, e):
            c = 0
            for b in range(s, e):
                dx = feats[a, 0] - feats[b, 0]
                dy = feats[a, 1] - feats[b, 1]
                dz = feats[a, 2] - feats[b, 2]
                c += math.sqrt(dx * dx + dy * dy + dz * dz) < r
            own[a] = c


def row_eps(eps: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N,) the ε of the pose owning each feature row."""
    return np.repeat(eps, np.diff(np.asarray(offsets, dtype=np.int64)))


def numerators(feats: np.ndarray, offsets: np.ndarray, eps: np.ndarray, pose_region: np.ndarray,
               region_feats, poses=None, on_region=None) -> np.ndarray:
    """matchCount(Q_region(i), P_ik) for the features of the given poses, one region at a time.

    Parameters
    ----------
    feats : (N, 3) ; offsets : (D + 1,) ; eps : (D,)
    pose_region : (D,) int, index of pose i's object region in ``region_feats``
    region_feats : sequence or mapping int -> (n_r, 3) float64 region feature sets (or a callable r -> array);
        a callable is called once per region and its result released before the next one
    poses : optional (p,) int, compute only these poses' rows (others are returned as 0)
    on_region : optional callable ``(r) -> None`` after each region (progress)

    Returns
    -------
    (N,) int64
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    num = np.zeros(len(feats), dtype=np.int64)
    poses = np.arange(len(offsets) - 1) if poses is None else np.asarray(poses, dtype=np.int64)
    pose_region = np.asarray(pose_region, dtype=np.int64)
    for r in np.unique(pose_region[poses]):
        sel = poses[pose_region[poses] == r]
        rows = rows_of(offsets, sel)
        q = region_feats(int(r)) if callable(region_feats) else region_feats[int(r)]
        if len(q) and len(rows):
            num[rows] = region_counts(q, feats[rows], np.repeat(eps[sel], np.diff(offsets)[sel]))
        del q
        if on_region is not None:
            on_region(int(r))
    return num


def region_counts(region: np.ndarray, feats: np.ndarray, eps_rows: np.ndarray) -> np.ndarray:
    """(n,) int64 region features strictly within each row's ε: one counting tree over the region, or a scan
    for an update's few rows (:func:`grasplib.counting.counts` chooses)."""
    return counts(region, feats, eps_rows)


def denominator_points(feats: np.ndarray, sample: float = 1.0, seed: int = 0) -> tuple[np.ndarray, float]:
    """(points, scale): the pose features the denominators count, and the factor making the count unbiased.

    ``sample`` 1 (the default, ``params.index_den_sample``): every feature, scale 1, exact counts. Below 1
    (opt-in, for libraries too large to count exactly): a Bernoulli sample keeping each feature with
    probability ``sample`` (seeded by ``seed``), scale ``1 / sample``: ``scale × count`` is an unbiased
    estimate of the full count (:func:`estimator_error` gives its standard error).
    """
    if sample >= 1:
        return feats, 1.0
    if sample <= 0:
        raise ValueError(f"index_den_sample must be in (0, 1], got {sample}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xDE5])
    return feats[rng.random(len(feats)) < sample], 1.0 / float(sample)


def denominators(feats: np.ndarray, offsets: np.ndarray, eps: np.ndarray, own: np.ndarray,
                 on_block=None, sample: float = 1.0, seed: int = 0) -> np.ndarray:
    """Σ_{j≠i} matchCount(P_j, P_ik) for every row: one counting tree over all pose features, minus own-pose
    counts; rows counted in blocks of :data:`DEN_BLOCK` consecutive rows of their Morton order
    (``on_block(n_rows)`` after each).

    Returns int64 exact counts, or (``sample < 1``, :func:`denominator_points`) float64 unbiased estimates
    ``max(count_sample / sample − own, 0)``.
    """
    if len(feats) == 0:
        return np.zeros(0, dtype=np.int64)
    pts, scale = denominator_points(feats, sample, seed)
    counter = RangeCounter(pts)
    order = spatial_order(feats)  # blocks of nearby rows: a block's batches of queries are tight
    q = feats[order]
    eps_rows = row_eps(eps, offsets)[order]
    total = np.empty(len(feats), dtype=np.int64)
    for s in range(0, len(feats), DEN_BLOCK):
        e = min(len(feats), s + DEN_BLOCK)
        total[order[s:e]] = counter.count(q[s:e], eps_rows[s:e])
        if on_block is not None:
            on_block(e - s)
    return finish_denominators(total, own, scale)


def finish_denominators(total: np.ndarray, own: np.ndarray, scale: float) -> np.ndarray:
    """Counts of the library minus the pose's own: exact ints (scale 1) or scaled float estimates."""
    if scale == 1.0:
        return non_negative(total - own)
    return np.maximum(total * scale - own, 0.0)


def estimator_error(den: np.ndarray, own: np.ndarray, sample: float) -> dict:
    """Relative standard error of estimated ``den + 1`` (the weights' denominators, A6) per row, summarised.

    With each feature kept with probability f, the sampled count of a row whose full count is n has variance
    n·f·(1 − f), so the estimate n̂ = count / f has standard error sqrt(n (1 − f) / f), evaluated at
    n̂ = den + own; relative to den + 1 it is the relative error of the weight w = num / (den + 1).
    """
    if sample >= 1 or len(den) == 0:
        return {}
    n = np.asarray(den, np.float64) + own
    rse = np.sqrt(n * (1 - sample) / sample) / (np.asarray(den, np.float64) + 1.0)
    return {"sample": float(sample), "rse_median": float(np.median(rse)), "rse_p95": float(np.quantile(rse, 0.95)),
            "rse_max": float(rse.max()), "unbiased": True}


def n_den_blocks(n_rows: int) -> int:
    """Progress steps of :func:`denominators` for ``n_rows`` rows."""
    return -(-int(n_rows) // DEN_BLOCK)


def counts_against(other_feats: np.ndarray, feats: np.ndarray, eps_rows: np.ndarray) -> np.ndarray:
    """(N,) int64: how many rows of ``other_feats`` lie within each row's ε (0 when there are none)."""
    return counts(other_feats, feats, eps_rows)


def near_rows(feats: np.ndarray, others: np.ndarray, reach: float) -> np.ndarray:
    """Rows of ``feats`` (N, 3) that may lie within ``reach`` of some row of ``others`` (M, 3).

    Exact as a filter: a row outside the bounding box of ``others`` grown by ``reach`` (per coordinate, with
    a relative margin for rounding) is farther than ``reach`` from all of them. Used by incremental builds:
    only these rows' denominators can change when ``others`` are added or removed.
    """
    if len(others) == 0 or len(feats) == 0:
        return np.zeros(0, dtype=np.int64)
    pad = reach * (1 + 1e-9) + 1e-15
    lo = others.min(axis=0) - pad
    hi = others.max(axis=0) + pad
    inside = np.ones(len(feats), dtype=bool)
    for d in range(3):
        inside &= (feats[:, d] > lo[d]) & (feats[:, d] < hi[d])
    return np.flatnonzero(inside)


def weights_from_counts(num: np.ndarray, den: np.ndarray, offsets: np.ndarray,
                        smoothing: float) -> tuple[np.ndarray, np.ndarray]:
    """w_ik = num / (den + smoothing) (Eq. 5 with A6) and W_i = Σ_k w_ik (Eq. 4).

    Returns
    -------
    w : (N,) float64 ; W : (D,) float64
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        w = num.astype(np.float64) / (den.astype(np.float64) + float(smoothing))
    # smoothing = 0 and den = 0 is 0/0 or x/0: such a feature is unique in the library; cap it rather than inf
    bad = ~np.isfinite(w)
    if bad.any():
        w[bad] = num[bad].astype(np.float64)
    return w, segment_sums(w, offsets)


def non_negative(den: np.ndarray) -> np.ndarray:
    """Denominator counts clamped at 0 (with a warning when any was negative)."""
    neg = den < 0
    if neg.any():  # only possible if a tree and a brute-force distance round differently right at ε
        log.warning("%d denominator counts rounded below zero; clamped to 0", int(neg.sum()))
        den = np.maximum(den, 0)
    return den

"""Exact, output-insensitive range counts: how many points lie strictly within ε of each query.

The match counts of the weights (Eqs. 7-8) are range counts with large answers: at the paper's densities one
pose feature matches 6k-96k region features, and in a library of near-repeated grasps one pose feature
matches tens of thousands of other poses' features. Enumerating every match (``cKDTree.query_ball_point``,
even with ``return_length=True``, walks down to every leaf inside the ball) costs time proportional to the
answer. Here a k-d tree stores, for every node, its tight bounding box and its point count:

- a node whose box lies entirely inside the ball adds its count without being opened;
- a node whose box lies entirely outside is skipped;
- only leaves that straddle the sphere are checked point by point, with the exact strict test
  ``sqrt(dx² + dy² + dz²) < ε`` that a brute-force distance matrix applies (as a comparison of squared
  distances with the largest square whose root is below ε, :func:`strict_thresholds`).

So the cost per query is proportional to the number of nodes the sphere's surface crosses, not to the
number of points inside it. The node tests are exact, not approximate: for a point in a box, every
per-coordinate distance to the query is at most the box's farthest and at least its nearest per-coordinate
distance, and rounded subtraction, squaring, and addition are monotone, so the computed point
distance lies between the computed box bounds. A box declared inside (outside) therefore holds only points
that the point test would accept (reject): counts equal brute force bit for bit.

The kernels are compiled with numba; the query loop runs on every core numba is allowed (:func:`set_threads`),
or on the calling thread only (``parallel=False``, for Dask worker threads).
"""
from __future__ import annotations

import numba
import numpy as np

#: points per leaf of a counting tree (leaves straddling a sphere are checked point by point)
LEAFSIZE = 64
#: DFS stack of a query; a median-split tree over n points is ~log2(n / LEAFSIZE) + 1 deep
_STACK = 128
#: trees of more points than this are queried in Morton order of the queries
_SORT_MIN = 8192
#: queries per parallel work item (consecutive in Morton order, so they share cache lines)
_CHUNK = 256


@numba.njit(cache=True, nogil=True)
def _select(P, idx, dim, lo, hi, k):
    """Reorder rows ``lo..hi`` of ``P`` (and ``idx`` with them) so that row k holds the k-th smallest
    ``P[:, dim]``, smaller (or equal) keys before it and larger (or equal) after it (quickselect,
    median-of-three pivots: O(n)). The points move, not only their indices, so every pass reads memory in order."""
    while hi > lo:
        mid = (lo + hi) // 2
        a, b, c = P[lo, dim], P[mid, dim], P[hi, dim]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while P[i, dim] < pivot:
                i += 1
            while P[j, dim] > pivot:
                j -= 1
            if i <= j:
                for d in range(P.shape[1]):
                    P[i, d], P[j, d] = P[j, d], P[i, d]
                idx[i], idx[j] = idx[j], idx[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return


@numba.njit(cache=True, nogil=True)
def _build(pts, leafsize):
    """Median-split k-d tree over (n, 3) points: (permutation, the permuted points, node boxes lo/hi, point
    ranges start/end, children left/right), split on the coordinate of largest span.

    Works on a copy of the points that is permuted with the index (leaf-contiguous at the end), so the box
    and selection passes stream through memory instead of gathering."""
    n, k_dims = pts.shape
    P = pts.copy()
    idx = np.arange(n)
    max_nodes = 2 * (n // max(leafsize // 2, 1) + 1) + 1
    lo = np.empty((max_nodes, 3))
    hi = np.empty((max_nodes, 3))
    blo = np.empty(k_dims)
    bhi = np.empty(k_dims)
    start = np.empty(max_nodes, np.int64)
    end = np.empty(max_nodes, np.int64)
    left = np.full(max_nodes, -1, np.int64)
    right = np.full(max_nodes, -1, np.int64)
    stack = np.empty(256, np.int64)
    start[0], end[0] = 0, n
    count = 1
    top = 0
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        s, e = start[node], end[node]
        for d in range(k_dims):
            blo[d] = np.inf
            bhi[d] = -np.inf
        for k in range(s, e):
            for d in range(k_dims):
                v = P[k, d]
                if v < blo[d]:
                    blo[d] = v
                if v > bhi[d]:
                    bhi[d] = v
        for d in range(3):
            lo[node, d] = blo[d]
            hi[node, d] = bhi[d]
        if e - s <= leafsize:
            continue
        dim = 0
        span = bhi[0] - blo[0]
        for d in range(1, k_dims):
            if bhi[d] - blo[d] > span:
                span = bhi[d] - blo[d]
                dim = d
        if span <= 0.0:  # every point identical: a leaf, however many
            continue
        mid = (s + e) // 2
        _select(P, idx, dim, s, e - 1, mid)
        a, b = count, count + 1
        count += 2
        start[a], end[a] = s, mid
        start[b], end[b] = mid, e
        left[node], right[node] = a, b
        stack[top] = a
        stack[top + 1] = b
        top += 2
    return idx, P, lo[:count].copy(), hi[:count].copy(), start[:count].copy(), end[:count].copy(), \
        left[:count].copy(), right[:count].copy()


@numba.njit(cache=True, nogil=True, inline="always")
def _box_bounds(q0, q1, q2, lo, hi, node):
    """(nearest, farthest) squared distance from a query to a node's box, summed like a point's."""
    near2 = 0.0
    far2 = 0.0
    for d in range(3):
        q = q0 if d == 0 else (q1 if d == 1 else q2)
        a = lo[node, d]
        b = hi[node, d]
        if q < a:
            dn = a - q
        elif q > b:
            dn = q - b
        else:
            dn = 0.0
        df = max(q - a, b - q)
        near2 += dn * dn
        far2 += df * df
    return near2, far2


@numba.njit(cache=True, nogil=True)
def _count_range(X, Y, Z, lo, hi, start, end, left, right, q, t, order, out, j0, j1):
    """Count the queries ``order[j0:j1]`` (one thread's share)."""
    stack = np.empty(_STACK, np.int64)
    for j in range(j0, j1):
        i = order[j]
        q0, q1, q2 = q[i, 0], q[i, 1], q[i, 2]
        ti = t[i]
        c = 0
        top = 1
        stack[0] = 0
        while top > 0:
            top -= 1
            node = stack[top]
            near2, far2 = _box_bounds(q0, q1, q2, lo, hi, node)
            if near2 > ti:
                continue
            if far2 <= ti:
                c += end[node] - start[node]
                continue
            if left[node] < 0:
                for k in range(start[node], end[node]):
                    dx = X[k] - q0
                    dy = Y[k] - q1
                    dz = Z[k] - q2
                    c += (dx * dx + dy * dy + dz * dz) <= ti
                continue
            stack[top] = left[node]
            stack[top + 1] = right[node]
            top += 2
        out[i] = c


@numba.njit(cache=True, parallel=True)
def _count_parallel(X, Y, Z, lo, hi, start, end, left, right, q, t, order, out, chunk):
    nq = q.shape[0]
    n_chunks = (nq + chunk - 1) // chunk
    for c in numba.prange(n_chunks):
        _count_range(X, Y, Z, lo, hi, start, end, left, right, q, t, order, out, c * chunk,
                     min(nq, (c + 1) * chunk))


def strict_thresholds(eps: np.ndarray) -> np.ndarray:
    """The largest squared distance ``t`` with ``sqrt(t) < eps``, per element (exact, float64).

    ``sqrt`` is correctly rounded and monotone, so ``sqrt(x) < eps`` holds exactly when ``x <= t``: the
    kernels compare squared distances with ``t`` and decide like a brute-force ``sqrt(...) < eps``.
    """
    eps = np.asarray(eps, dtype=np.float64)
    t = eps * eps
    for _ in range(8):
        down = np.sqrt(t) >= eps
        if not down.any():
            break
        t = np.where(down, np.nextafter(t, -np.inf), t)
    for _ in range(8):
        nxt = np.nextafter(t, np.inf)
        up = np.sqrt(nxt) < eps
        if not up.any():
            break
        t = np.where(up, nxt, t)
    return np.where(eps > 0, t, -1.0)  # eps <= 0 matches nothing, not even a distance of 0


def spatial_order(q: np.ndarray) -> np.ndarray:
    """A permutation visiting the (n, 3) points in Morton (Z-curve) order: neighbours run one after the
    other, so consecutive counting queries touch the same tree nodes (measured ~2x fewer cache misses)."""
    if len(q) < 2:
        return np.arange(len(q))
    lo, hi = q.min(axis=0), q.max(axis=0)
    cell = np.floor((q - lo) / np.maximum(hi - lo, 1e-300) * 1023.0).astype(np.uint64)
    code = np.zeros(len(q), np.uint64)
    for bit in range(10):
        for d in range(3):
            code |= ((cell[:, d] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + d)
    return np.argsort(code, kind="stable")


class RangeCounter:
    """A counting k-d tree over ``(n, 3)`` points (features, metres).

    Parameters
    ----------
    points : (n, 3) float64 (n may be 0)
    leafsize : points per leaf
    """

    def __init__(self, points: np.ndarray, leafsize: int = LEAFSIZE):
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (n, 3), got {pts.shape}")
        self.n = len(pts)
        if self.n == 0:
            return
        _, p, self.lo, self.hi, self.start, self.end, self.left, self.right = _build(pts, int(leafsize))
        # leaf-contiguous coordinate columns: the leaf scans read memory in order (and vectorise)
        self.X, self.Y, self.Z = (np.ascontiguousarray(p[:, d]) for d in range(3))
        self.nbytes = sum(a.nbytes for a in (self.X, self.Y, self.Z, self.lo, self.hi, self.start, self.end,
                                             self.left, self.right))

    def count(self, queries: np.ndarray, eps, parallel: bool = True) -> np.ndarray:
        """(q,) int64: points at distance strictly below ``eps`` (a float or one per query) of each query.

        ``parallel=False`` runs on the calling thread only (Dask tasks: numba's default threading layer must
        not be entered from several threads at once).
        """
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(q), dtype=np.int64)
        if self.n == 0 or len(q) == 0:
            return out
        t = strict_thresholds(np.broadcast_to(np.asarray(eps, dtype=np.float64), (len(q),)))
        # a small tree stays in cache whatever the order; a large one is read in Morton order of the queries
        order = spatial_order(q) if self.n > _SORT_MIN else np.arange(len(q))
        args = (self.X, self.Y, self.Z, self.lo, self.hi, self.start, self.end, self.left, self.right, q,
                np.ascontiguousarray(t), order, out)
        if parallel and len(q) > _CHUNK:
            _count_parallel(*args, _CHUNK)
        else:
            _count_range(*args, 0, len(q))
        return out


@numba.njit(cache=True, nogil=True, parallel=True)
def _brute(X, Y, Z, q, t, out):
    for i in numba.prange(q.shape[0]):
        q0, q1, q2, ti = q[i, 0], q[i, 1], q[i, 2], t[i]
        c = 0
        for k in range(len(X)):
            dx = X[k] - q0
            dy = Y[k] - q1
            dz = Z[k] - q2
            c += (dx * dx + dy * dy + dz * dz) <= ti
        out[i] = c


def brute_counts(points: np.ndarray, queries: np.ndarray, eps) -> np.ndarray:
    """(q,) int64 exact counts by scanning every point for every query (no tree to build).

    For a few queries against many points (an incremental build's added pose against the library), where
    building a tree over the points would cost more than the scan; the same strict test as the trees.
    """
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(q), dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or len(q) == 0:
        return out
    t = np.ascontiguousarray(strict_thresholds(np.broadcast_to(np.asarray(eps, dtype=np.float64), (len(q),))))
    _brute(*(np.ascontiguousarray(pts[:, d]) for d in range(3)), q, t, out)
    return out


#: below this many (query × point) pairs a scan is cheaper than building a tree over the points
_SCAN_PAIRS = 5e8


def counts(points: np.ndarray, queries: np.ndarray, eps) -> np.ndarray:
    """(q,) int64 exact counts of ``points`` strictly within ``eps`` of each query, by a scan for a few
    queries (:func:`brute_counts`) and by a counting tree otherwise (0 everywhere when there are no points)."""
    if len(points) == 0 or len(queries) == 0:
        return np.zeros(len(queries), dtype=np.int64)
    if len(queries) <= 4096 and len(queries) * len(points) < _SCAN_PAIRS:
        return brute_counts(points, queries, eps)
    return RangeCounter(points).count(queries, eps)


def range_counts(points: np.ndarray, queries: np.ndarray, eps, parallel: bool = True) -> np.ndarray:
    """(q,) int64 exact counts of ``points`` strictly within ``eps`` of each query (one-off tree)."""
    if len(points) == 0:
        return np.zeros(len(queries), dtype=np.int64)
    return RangeCounter(points).count(queries, eps, parallel=parallel)


def set_threads(n: int | None) -> None:
    """Threads the counting kernels use (None: every core numba sees)."""
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS if n is None else max(1, min(int(n),
                                                                                       numba.config.NUMBA_NUM_THREADS)))

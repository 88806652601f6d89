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

The kernels are serial numba functions (``cache=True``, ``nogil``) run on Python threads over chunks of the
queries (:func:`run_chunks`; every core, or :func:`set_threads`), or on the calling thread only
(``parallel=False``, for Dask worker threads). No kernel uses numba's ``parallel=True``: its compilation
took seconds per kernel on the first use after an install.
"""
from __future__ import annotations

import os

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


def _build(pts: np.ndarray, leafsize: int):
    """Median-split k-d tree over (n, 3) points, split on the coordinate of largest span.

    Returns (permutation, the permuted points, node boxes lo/hi (m, 3), point ranges start/end (m,),
    children left/right (m,), -1 at leaves); nodes are numbered level by level, children after their parent,
    and every node's points are the contiguous rows ``start:end`` of the permuted points.

    Plain numpy, level by level (boxes by ``reduceat`` over each level's ranges, medians by ``argpartition``
    per node): no compiled code, so nothing to compile on first use after an install. A numba version took
    2.5-5 s to compile under load and built 2x faster (0.07 against 0.14 CPU-s for a 294k-feature region;
    one sort per level of small nodes instead of the per-node loop was slower, 0.26 s).
    """
    n = len(pts)
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    P = pts.copy()
    idx = np.arange(n)
    starts, ends, los, his, lefts, rights = [], [], [], [], [], []
    level_s, level_e = np.array([0], np.int64), np.array([n], np.int64)
    n_nodes = 1
    while len(level_s):
        # boxes of this level's nodes: reduceat over [s0, e0, s1, e1, ...], the even results are the nodes
        bounds = np.stack([level_s, level_e], axis=1).ravel()
        cut = bounds[bounds < n]
        lo = np.minimum.reduceat(P, cut, axis=0)
        hi = np.maximum.reduceat(P, cut, axis=0)
        pos = np.searchsorted(cut, level_s, side="right") - 1  # a start equal to the previous end: its last copy
        lo, hi = lo[pos], hi[pos]
        span = hi - lo
        split = ((level_e - level_s) > leafsize) & (span.max(axis=1) > 0.0)  # identical points: a leaf
        left = np.full(len(level_s), -1, np.int64)
        right = np.full(len(level_s), -1, np.int64)
        k = np.flatnonzero(split)
        left[k] = n_nodes + 2 * np.arange(len(k))
        right[k] = left[k] + 1
        n_nodes += 2 * len(k)
        starts.append(level_s)
        ends.append(level_e)
        los.append(lo)
        his.append(hi)
        lefts.append(left)
        rights.append(right)
        dims = span[k].argmax(axis=1)
        mids = (level_s[k] + level_e[k]) // 2
        for s_, e_, m_, d_ in zip(level_s[k].tolist(), level_e[k].tolist(), mids.tolist(), dims.tolist()):
            part = np.argpartition(P[s_:e_, d_], m_ - s_)
            P[s_:e_] = P[s_:e_][part]  # the points move with their indices: every pass reads memory in order
            idx[s_:e_] = idx[s_:e_][part]
        level_s = np.stack([level_s[k], mids], axis=1).ravel()
        level_e = np.stack([mids, level_e[k]], axis=1).ravel()
    cat = np.concatenate
    return idx, P, cat(los), cat(his), cat(starts), cat(ends), cat(lefts), cat(rights)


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


def run_chunks(kernel, n: int, chunk: int, parallel: bool = True) -> None:
    """Call ``kernel(start, stop)`` over ``range(n)`` in chunks, on :func:`n_threads` threads when ``parallel``.

    The kernels are serial numba functions compiled ``nogil``, so Python threads run them on every core.
    (numba's ``parallel=True`` would do the same but costs seconds of compilation per kernel on first use
    after an install, and its threading layer must not be entered from several threads at once, as Dask
    worker threads would.)
    """
    if n == 0:
        return
    threads = n_threads() if parallel else 1
    if threads <= 1 or n <= chunk:
        kernel(0, n)
        return
    from concurrent.futures import ThreadPoolExecutor

    # a few chunks per thread: the work per query varies, and consecutive queries share cached nodes
    size = max(chunk, -(-n // (4 * threads)))
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="grasplib-count") as pool:
        for f in [pool.submit(kernel, a, min(n, a + size)) for a in range(0, n, size)]:
            f.result()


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

    def count(self, queries: np.ndarray, eps=None, parallel: bool = True, *, t=None) -> np.ndarray:
        """(q,) int64: points at distance strictly below ``eps`` (a float or one per query) of each query.

        ``t``: instead of ``eps``, its :func:`strict_thresholds` (q,), when the caller has them (computing them
        costs ~16 passes over the queries). ``parallel=False`` runs on the calling thread only (Dask tasks:
        numba's default threading layer must not be entered from several threads at once).
        """
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(q), dtype=np.int64)
        if self.n == 0 or len(q) == 0:
            return out
        t = _thresholds(eps, t, len(q))
        # a small tree stays in cache whatever the order; a large one is read in Morton order of the queries
        order = spatial_order(q) if self.n > _SORT_MIN else np.arange(len(q))
        args = (self.X, self.Y, self.Z, self.lo, self.hi, self.start, self.end, self.left, self.right, q,
                np.ascontiguousarray(t), order, out)
        run_chunks(lambda a, b: _count_range(*args, a, b), len(q), _CHUNK, parallel)
        return out


@numba.njit(cache=True, nogil=True)
def _brute(X, Y, Z, q, t, out, i0, i1):
    for i in range(i0, i1):
        q0, q1, q2, ti = q[i, 0], q[i, 1], q[i, 2], t[i]
        c = 0
        for k in range(len(X)):
            dx = X[k] - q0
            dy = Y[k] - q1
            dz = Z[k] - q2
            c += (dx * dx + dy * dy + dz * dz) <= ti
        out[i] = c


def _thresholds(eps, t, n: int) -> np.ndarray:
    if t is not None:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=np.float64), (n,)))
    return strict_thresholds(np.broadcast_to(np.asarray(eps, dtype=np.float64), (n,)))


def row_thresholds(eps: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N,) :func:`strict_thresholds` of per-pose radii ``eps`` (D,) repeated over each pose's rows
    ``offsets`` (D + 1,): computed once per pose, not once per row."""
    return np.repeat(strict_thresholds(eps), np.diff(np.asarray(offsets, np.int64)))


def brute_counts(points: np.ndarray, queries: np.ndarray, eps=None, *, t=None) -> np.ndarray:
    """(q,) int64 exact counts by scanning every point for every query (no tree to build).

    For a few queries against many points (an incremental build's added pose against the library), where
    building a tree over the points would cost more than the scan; the same strict test as the trees.
    """
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(q), dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or len(q) == 0:
        return out
    t = _thresholds(eps, t, len(q))
    cols = tuple(np.ascontiguousarray(pts[:, d]) for d in range(3))
    run_chunks(lambda a, b: _brute(*cols, q, t, out, a, b), len(q), 1)
    return out


#: below this many (query × point) pairs a scan is cheaper than building a tree over the points
_SCAN_PAIRS = 5e8


def counts(points: np.ndarray, queries: np.ndarray, eps=None, *, t=None) -> np.ndarray:
    """(q,) int64 exact counts of ``points`` strictly within ``eps`` of each query, by a scan for a few
    queries (:func:`brute_counts`) and by a counting tree otherwise (0 everywhere when there are no points).
    ``t``: the thresholds of ``eps`` instead (:func:`row_thresholds`)."""
    if len(points) == 0 or len(queries) == 0:
        return np.zeros(len(queries), dtype=np.int64)
    if len(queries) <= 4096 and len(queries) * len(points) < _SCAN_PAIRS:
        return brute_counts(points, queries, eps, t=t)
    return RangeCounter(points).count(queries, eps, t=t)


def range_counts(points: np.ndarray, queries: np.ndarray, eps, parallel: bool = True) -> np.ndarray:
    """(q,) int64 exact counts of ``points`` strictly within ``eps`` of each query (one-off tree)."""
    if len(points) == 0:
        return np.zeros(len(queries), dtype=np.int64)
    return RangeCounter(points).count(queries, eps, parallel=parallel)


_THREADS = [0]


def n_threads() -> int:
    """Threads the counting kernels use (:func:`set_threads`; default: every core of the machine)."""
    return _THREADS[0] if _THREADS[0] > 0 else (os.cpu_count() or 1)


def set_threads(n: int | None) -> None:
    """Threads the counting kernels use (None or 0: every core of the machine)."""
    _THREADS[0] = 0 if not n else max(1, int(n))

"""Exact, output-insensitive range counts: how many points lie strictly within ε of each query.

The match counts of the weights (Eqs. 7-8) are range counts with large answers: at the paper's densities one
pose feature matches 6k-96k region features, and in a library of near-repeated grasps one pose feature
matches tens of thousands of other poses' features. Enumerating every match (``cKDTree.query_ball_point``,
even with ``return_length=True``, walks down to every leaf inside the ball) costs time proportional to the
answer. Here a k-d tree stores, for every node, its bounding box (its rows, and so its point count, follow
from the implicit heap layout, :func:`_build`):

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
that the point test would accept (reject): counts equal brute force bit for bit. The boxes are stored in
float32 rounded outwards (a box containing the tight float64 one), which keeps that argument intact.

Queries are counted in batches of :data:`_BATCH` neighbours in Morton order sharing one traversal: a node
is skipped for the whole batch when its box-to-box nearest distance to the batch's query box exceeds the
largest threshold, counted for the whole batch when the farthest distance is within the smallest
threshold (the same monotonicity: every query of the batch lies in its box), and opened otherwise; a leaf
the batch does not decide is tested against each query with that query's own bounds (branch-free over the
batch) and scanned for the queries whose sphere it straddles. Each query's point checks are exactly those
of a traversal of its own; the node tests above the leaves are shared by the batch. Measured on the
1k-pose replica library's 177,660 pose features (every row, one thread): 25.7 µs a row before (one
traversal per query, 827 node visits and 8,093 point checks), 7.2 µs now; at 10k poses (1.78M features,
a 200k-row block): 191 µs against 46.5 µs.
"""
from __future__ import annotations

import os

import numba
import numpy as np

#: points per leaf of a counting tree (leaves straddling a sphere are checked point by point)
LEAFSIZE = 128
#: DFS stack of a traversal; an implicit median-split tree over n points is ~log2(n / LEAFSIZE) + 1 deep
_STACK = 128
#: queries per shared traversal (consecutive in Morton order: a small box of queries)
_BATCH = 64
#: batches per parallel work item
_CHUNK = 4
#: bits per coordinate of the Morton codes ordering the queries (3 × 16 of a uint64)
_MORTON_BITS = 16


def _build(pts: np.ndarray, leafsize: int):
    """Implicit median-split k-d tree over (n, 3) points, split on the coordinate of largest span.

    Nodes are numbered as a heap from 1: node ``i`` has children ``2i`` and ``2i + 1`` (siblings share a
    cache line), the root covers the rows ``0:n`` of the permuted points and a node covering ``s:e`` with
    more than ``leafsize`` rows splits them at ``(s + e) // 2`` (its left child takes ``s:mid``, the right
    ``mid:e``, the left's points lying at or below the right's on the split coordinate). So a node's rows,
    count and children follow from its number and its parent's rows: the tree stores only boxes.

    Returns (permutation, the permuted points, boxes (m, 8) float32: ``lo`` in columns 0-2, ``hi`` in 4-6).
    The boxes are the float64 bounding boxes of each node's points rounded outwards to float32 (lo down, hi
    up): they contain every point of the node exactly, which is all the exactness argument needs (module
    docstring), at a third of the memory of float64 boxes with row ranges and child links. Nodes that are
    never visited (below leaves) hold empty boxes.

    Plain numpy, level by level (boxes by ``reduceat`` over each level's ranges, medians by ``argpartition``
    per node): no compiled code, so nothing to compile on first use after an install.
    """
    n = len(pts)
    P = np.ascontiguousarray(pts, dtype=np.float64).copy()
    idx = np.arange(n)
    level_s, level_e = np.array([0], np.int64), np.array([n], np.int64)
    levels = []
    while True:
        size = level_e - level_s
        filled = size > 0
        lo = np.full((len(level_s), 3), np.inf)
        hi = np.full((len(level_s), 3), -np.inf)
        if filled.any():
            # reduceat over [s0, e0, s1, e1, ...] of the non-empty ranges: the segments starting at an s are
            # the nodes (a start equal to the previous end: its last copy)
            bounds = np.stack([level_s[filled], level_e[filled]], axis=1).ravel()
            cut = bounds[bounds < n]
            pos = np.searchsorted(cut, level_s[filled], side="right") - 1
            lo_f = np.minimum.reduceat(P, cut, axis=0)[pos]
            hi_f = np.maximum.reduceat(P, cut, axis=0)[pos]
            lo[filled], hi[filled] = lo_f, hi_f
        levels.append((lo, hi))
        split = size > leafsize
        if not split.any():
            break
        dims = (hi - lo).argmax(axis=1)
        mids = (level_s + level_e) // 2
        for s_, e_, m_, d_ in zip(level_s[split].tolist(), level_e[split].tolist(), mids[split].tolist(),
                                  dims[split].tolist()):
            part = np.argpartition(P[s_:e_, d_], m_ - s_)
            P[s_:e_] = P[s_:e_][part]  # the points move with their indices: every pass reads memory in order
            idx[s_:e_] = idx[s_:e_][part]
        # children of every node of the level; a leaf's children are empty (never visited)
        mid_or_end = np.where(split, mids, level_e)
        level_s = np.stack([np.where(split, level_s, level_e), mid_or_end], axis=1).ravel()
        level_e = np.stack([np.where(split, mids, level_e), np.where(split, level_e, level_e)], axis=1).ravel()
    box = np.zeros((2 ** len(levels), 8), np.float32)
    box[0, :3], box[0, 4:7] = np.inf, -np.inf  # heap slot 0 is unused
    first = 1
    for lo, hi in levels:
        box[first:first + len(lo), 0:3] = _round_out(lo, -np.inf)
        box[first:first + len(lo), 4:7] = _round_out(hi, np.inf)
        first += len(lo)
    return idx, P, box


def _round_out(x: np.ndarray, toward: float) -> np.ndarray:
    """float32 values at or beyond ``x`` in the direction ``toward`` (-inf: at most x, +inf: at least x)."""
    with np.errstate(over="ignore"):
        y = x.astype(np.float32)
    wrong = (y.astype(np.float64) > x) if toward < 0 else (y.astype(np.float64) < x)
    return np.where(wrong, np.nextafter(y, np.float32(toward)), y)


@numba.njit(cache=True, nogil=True, inline="always")
def _box_box(l0, l1, l2, h0, h1, h2, box, node):
    """(nearest, farthest) squared distance between the query box [l, h] and a node's box, summed like a
    point's; with l == h the bounds of a single query."""
    near2 = 0.0
    far2 = 0.0
    for d in range(3):
        ql = l0 if d == 0 else (l1 if d == 1 else l2)
        qh = h0 if d == 0 else (h1 if d == 1 else h2)
        a = np.float64(box[node, d])
        b = np.float64(box[node, 4 + d])
        dn = max(a - qh, ql - b, 0.0)
        df = max(qh - a, b - ql)
        near2 += dn * dn
        far2 += df * df
    return near2, far2


@numba.njit(cache=True, nogil=True, inline="always")
def _scan(Xs, Ys, Zs, q0, q1, q2, ti):
    """Points of the (sliced) columns strictly within the query's sphere: ``d² <= t``."""
    c = 0
    for k in range(Xs.shape[0]):  # over a slice: no negative-index checks, so the loop vectorises
        dx = Xs[k] - q0
        dy = Ys[k] - q1
        dz = Zs[k] - q2
        c += (dx * dx + dy * dy + dz * dz) <= ti
    return c


@numba.njit(cache=True, nogil=True)
def _count_batches(X, Y, Z, box, leafsize, q, t, bstart, out, b0, b1, stats):
    """Count the query batches ``b0:b1`` (rows ``bstart[b]:bstart[b + 1]`` of ``q``, ``t``), one shared
    traversal per batch.

    A node whose box lies beyond every query's sphere (nearest box-to-box distance above the batch's largest
    threshold) is skipped for all of them, one inside every sphere (farthest distance within the smallest
    threshold) counts for all of them; below that, a leaf is tested against each query on its own (inside,
    outside, or scanned point by point). ``stats`` (3,) int64 accumulates the node tests, per-query leaf
    tests and point checks.
    """
    n = X.shape[0]
    st_node = np.empty(_STACK, np.int64)
    st_s = np.empty(_STACK, np.int64)
    st_e = np.empty(_STACK, np.int64)
    m = 0
    for b in range(b0, b1):
        m = max(m, bstart[b + 1] - bstart[b])
    QX = np.empty(m)
    QY = np.empty(m)
    QZ = np.empty(m)
    QT = np.empty(m)
    CN = np.zeros(m, np.int64)
    ST = np.zeros(m, np.bool_)
    n_nodes = 0
    n_leaf_tests = 0
    n_points = 0
    for b in range(b0, b1):
        i0 = bstart[b]
        nb = bstart[b + 1] - i0
        if nb == 0:
            continue
        l0, l1, l2 = q[i0, 0], q[i0, 1], q[i0, 2]
        h0, h1, h2 = l0, l1, l2
        tmin = t[i0]
        tmax = t[i0]
        for ii in range(nb):
            i = i0 + ii
            QX[ii] = q[i, 0]
            QY[ii] = q[i, 1]
            QZ[ii] = q[i, 2]
            QT[ii] = t[i]
            CN[ii] = 0
            l0, l1, l2 = min(l0, q[i, 0]), min(l1, q[i, 1]), min(l2, q[i, 2])
            h0, h1, h2 = max(h0, q[i, 0]), max(h1, q[i, 1]), max(h2, q[i, 2])
            tmin = min(tmin, t[i])
            tmax = max(tmax, t[i])
        acc = 0  # counted for every query of the batch
        top = 0
        near2, far2 = _box_box(l0, l1, l2, h0, h1, h2, box, 1)
        if near2 > tmax:
            pass
        elif far2 <= tmin:
            acc = n
        elif n <= leafsize:  # the root is a leaf
            for ii in range(nb):
                CN[ii] = _scan(X, Y, Z, QX[ii], QY[ii], QZ[ii], QT[ii])
            n_points += n * nb
        else:
            st_node[0] = 1
            st_s[0] = 0
            st_e[0] = n
            top = 1
        while top > 0:
            top -= 1
            node = st_node[top]
            s = st_s[top]
            e = st_e[top]
            mid = (s + e) // 2
            for side in range(2):
                ch = 2 * node + side
                cs = s if side == 0 else mid
                ce = mid if side == 0 else e
                n_nodes += 1
                near2, far2 = _box_box(l0, l1, l2, h0, h1, h2, box, ch)
                if near2 > tmax:
                    continue
                if far2 <= tmin:
                    acc += ce - cs
                    continue
                if ce - cs > leafsize:
                    st_node[top] = ch
                    st_s[top] = cs
                    st_e[top] = ce
                    top += 1
                    continue
                # a leaf the batch does not decide: each query's own bounds, branch-free over the batch
                a0, a1, a2 = np.float64(box[ch, 0]), np.float64(box[ch, 1]), np.float64(box[ch, 2])
                c0, c1, c2 = np.float64(box[ch, 4]), np.float64(box[ch, 5]), np.float64(box[ch, 6])
                cnt = ce - cs
                n_strad = 0
                for ii in range(nb):
                    x, y, z, tt = QX[ii], QY[ii], QZ[ii], QT[ii]
                    dn0 = max(a0 - x, x - c0, 0.0)
                    dn1 = max(a1 - y, y - c1, 0.0)
                    dn2 = max(a2 - z, z - c2, 0.0)
                    df0 = max(x - a0, c0 - x)
                    df1 = max(y - a1, c1 - y)
                    df2 = max(z - a2, c2 - z)
                    n2 = dn0 * dn0 + dn1 * dn1 + dn2 * dn2
                    f2 = df0 * df0 + df1 * df1 + df2 * df2
                    CN[ii] += cnt if f2 <= tt else 0
                    strad = (n2 <= tt) & (f2 > tt)
                    ST[ii] = strad
                    n_strad += strad
                n_leaf_tests += nb
                if n_strad == 0:
                    continue
                Xs, Ys, Zs = X[cs:ce], Y[cs:ce], Z[cs:ce]
                for ii in range(nb):
                    if ST[ii]:
                        CN[ii] += _scan(Xs, Ys, Zs, QX[ii], QY[ii], QZ[ii], QT[ii])
                n_points += cnt * n_strad
        for ii in range(nb):
            out[i0 + ii] = CN[ii] + acc
    stats[0] += n_nodes
    stats[1] += n_leaf_tests
    stats[2] += n_points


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
    cell = np.floor((q - lo) / np.maximum(hi - lo, 1e-300) * float(2 ** _MORTON_BITS - 1)).astype(np.uint64)
    code = np.zeros(len(q), np.uint64)
    for bit in range(_MORTON_BITS):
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
        self.leafsize = max(1, int(leafsize))
        #: node tests, per-query leaf tests and point checks of every count() so far (measurements)
        self.stats = np.zeros(3, np.int64)
        if self.n == 0:
            return
        _, p, self.box = _build(pts, self.leafsize)
        # leaf-contiguous coordinate columns: the leaf scans read memory in order (and vectorise)
        self.X, self.Y, self.Z = (np.ascontiguousarray(p[:, d]) for d in range(3))
        self.nbytes = sum(a.nbytes for a in (self.X, self.Y, self.Z, self.box))

    def count(self, queries: np.ndarray, eps=None, parallel: bool = True, *, t=None) -> np.ndarray:
        """(q,) int64: points at distance strictly below ``eps`` (a float or one per query) of each query.

        ``t``: instead of ``eps``, its :func:`strict_thresholds` (q,), when the caller has them (computing them
        costs ~16 passes over the queries). ``parallel=False`` runs on the calling thread only (Dask tasks:
        numba's default threading layer must not be entered from several threads at once).

        The queries are counted in Morton order, :data:`_BATCH` at a time sharing one traversal of the tree.
        """
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(q), dtype=np.int64)
        if self.n == 0 or len(q) == 0:
            return out
        t = _thresholds(eps, t, len(q))
        order = spatial_order(q)
        qs = np.ascontiguousarray(q[order])
        ts = np.ascontiguousarray(t[order])
        bstart = np.r_[np.arange(0, len(q), _BATCH), len(q)].astype(np.int64)
        res = np.zeros(len(q), dtype=np.int64)
        stats = []

        def kernel(b0: int, b1: int) -> None:
            st = np.zeros(3, np.int64)
            _count_batches(self.X, self.Y, self.Z, self.box, self.leafsize, qs, ts, bstart, res, b0, b1, st)
            stats.append(st)

        run_chunks(kernel, len(bstart) - 1, _CHUNK, parallel)
        self.stats += np.sum(stats, axis=0)
        out[order] = res
        return out


@numba.njit(cache=True, nogil=True)
def _brute(X, Y, Z, q, t, out, i0, i1):
    for i in range(i0, i1):
        out[i] = _scan(X, Y, Z, q[i, 0], q[i, 1], q[i, 2], t[i])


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

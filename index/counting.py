"""Exact, output-insensitive range counts: how many points lie strictly within ε of each query.

The match counts of the weights (Eqs. 7-8) are range counts with large answers: at the paper's densities one
pose feature matches 6k-96k region features, and in a library of near-repeated grasps one pose feature
matches tens of thousands of other poses' features. Enumerating every match (``cKDTree.query_ball_point``,
even with ``return_length=True``, walks down to every leaf inside the ball) costs time proportional to the
answer. Here a k-d tree stores, for every node, its tight bounding box and its point count:

- a node whose box lies entirely inside the ball adds its count without being opened;
- a node whose box lies entirely outside is skipped;
- only leaves that straddle the sphere are checked point by point, with the exact strict test
  ``sqrt(dx² + dy² + dz²) < ε`` that a brute-force distance matrix applies.

So the cost per query is proportional to the number of nodes the sphere's surface crosses, not to the
number of points inside it. The node tests are exact, not approximate: for a point in a box, every
per-coordinate distance to the query is at most the box's farthest and at least its nearest per-coordinate
distance, and rounded subtraction, squaring, addition and square root are monotone, so the computed point
distance lies between the computed box bounds. A box declared inside (outside) therefore holds only points
that the point test would accept (reject): counts equal brute force bit for bit.

The kernels are compiled with numba (``parallel=True``: the query loop runs on every core numba is allowed,
see :func:`set_threads`).
"""
from __future__ import annotations

import math

import numba
import numpy as np

#: points per leaf of a counting tree (leaves straddling a sphere are checked point by point)
LEAFSIZE = 16
#: DFS stack of a query; a median-split tree over n points is ~log2(n / LEAFSIZE) + 1 deep
_STACK = 128


@numba.njit(cache=True)
def _build(pts, leafsize):
    n = pts.shape[0]
    idx = np.arange(n)
    max_nodes = 2 * (n // max(leafsize // 2, 1) + 1) + 1
    lo = np.empty((max_nodes, 3))
    hi = np.empty((max_nodes, 3))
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
        for d in range(3):
            lo[node, d] = np.inf
            hi[node, d] = -np.inf
        for k in range(s, e):
            p = idx[k]
            for d in range(3):
                v = pts[p, d]
                if v < lo[node, d]:
                    lo[node, d] = v
                if v > hi[node, d]:
                    hi[node, d] = v
        if e - s <= leafsize:
            continue
        dim = 0
        span = hi[node, 0] - lo[node, 0]
        for d in range(1, 3):
            if hi[node, d] - lo[node, d] > span:
                span = hi[node, d] - lo[node, d]
                dim = d
        if span <= 0.0:  # every point identical: a leaf, however many
            continue
        seg = idx[s:e].copy()
        order = np.argsort(pts[seg, dim], kind="mergesort")
        idx[s:e] = seg[order]
        mid = (s + e) // 2
        a, b = count, count + 1
        count += 2
        start[a], end[a] = s, mid
        start[b], end[b] = mid, e
        left[node], right[node] = a, b
        stack[top] = a
        stack[top + 1] = b
        top += 2
    return idx, lo[:count].copy(), hi[:count].copy(), start[:count].copy(), end[:count].copy(), \
        left[:count].copy(), right[:count].copy()


@numba.njit(cache=True, inline="always")
def _box_bounds(q0, q1, q2, lo, hi, node):
    """(nearest, farthest) distance from a query to a node's box, computed like the point distance."""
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
    return math.sqrt(near2), math.sqrt(far2)


@numba.njit(cache=True, parallel=True)
def _count(P, lo, hi, start, end, left, right, q, eps, out):
    nq = q.shape[0]
    for i in numba.prange(nq):
        stack = np.empty(_STACK, np.int64)
        q0, q1, q2 = q[i, 0], q[i, 1], q[i, 2]
        r = eps[i]
        c = 0
        top = 1
        stack[0] = 0
        while top > 0:
            top -= 1
            node = stack[top]
            near, far = _box_bounds(q0, q1, q2, lo, hi, node)
            if near >= r:
                continue
            if far < r:
                c += end[node] - start[node]
                continue
            if left[node] < 0:
                for k in range(start[node], end[node]):
                    dx = P[k, 0] - q0
                    dy = P[k, 1] - q1
                    dz = P[k, 2] - q2
                    if math.sqrt(dx * dx + dy * dy + dz * dz) < r:
                        c += 1
                continue
            stack[top] = left[node]
            stack[top + 1] = right[node]
            top += 2
        out[i] = c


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
        idx, self.lo, self.hi, self.start, self.end, self.left, self.right = _build(pts, int(leafsize))
        self.points = np.ascontiguousarray(pts[idx])  # leaf-contiguous copy: the leaf scans read memory in order
        self.nbytes = sum(a.nbytes for a in (self.points, self.lo, self.hi, self.start, self.end, self.left,
                                             self.right))

    def count(self, queries: np.ndarray, eps) -> np.ndarray:
        """(q,) int64: points at distance strictly below ``eps`` (a float or one per query) of each query."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(q), dtype=np.int64)
        if self.n == 0 or len(q) == 0:
            return out
        e = np.ascontiguousarray(np.broadcast_to(np.asarray(eps, dtype=np.float64), (len(q),)))
        _count(self.points, self.lo, self.hi, self.start, self.end, self.left, self.right, q, e, out)
        return out


def range_counts(points: np.ndarray, queries: np.ndarray, eps) -> np.ndarray:
    """(q,) int64 exact counts of ``points`` strictly within ``eps`` of each query (one-off tree)."""
    if len(points) == 0:
        return np.zeros(len(queries), dtype=np.int64)
    return RangeCounter(points).count(queries, eps)


def set_threads(n: int | None) -> None:
    """Threads the counting kernels use (None: every core numba sees)."""
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS if n is None else max(1, min(int(n),
                                                                                       numba.config.NUMBA_NUM_THREADS)))

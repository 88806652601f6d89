"""Output-insensitive range counts (grasplib.counting) equal brute force, including on the boundary."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.counting import RangeCounter, range_counts


def _brute(a, b, eps):
    d = np.sqrt(((b[:, None, :] - a[None, :, :]) ** 2).sum(-1))
    return (d < np.broadcast_to(eps, (len(b),))[:, None]).sum(1)


@pytest.mark.parametrize("leafsize", [1, 4, 16])
def test_counts_equal_brute_force(leafsize):
    rng = np.random.default_rng(0)
    a = rng.random((3000, 3))
    b = np.concatenate([rng.random((300, 3)), a[:50]])  # queries on data points too
    eps = rng.uniform(0.0, 0.6, len(b))
    np.testing.assert_array_equal(RangeCounter(a, leafsize).count(b, eps), _brute(a, b, eps))


def test_clustered_and_duplicate_points():
    """Near-repeated features (a library of replicas) and exact duplicates: whole nodes are counted."""
    rng = np.random.default_rng(1)
    centres = rng.random((20, 3))
    a = np.repeat(centres, 200, axis=0) + rng.normal(0, 1e-3, (4000, 3))
    a[:300] = a[0]  # 300 identical points: one leaf that cannot be split
    b = np.concatenate([centres, a[:10]])
    for eps in (1e-4, 2e-3, 0.05, 0.3):
        np.testing.assert_array_equal(range_counts(a, b, eps), _brute(a, b, eps))


def test_strict_boundary():
    """Dist == ε does not match (Eq. 8); the float just above it does."""
    a = np.array([[0.0, 0, 0], [0.25, 0, 0], [0, 0.5, 0], [0, 0, 0.75]])
    c = RangeCounter(a, leafsize=1)
    q = np.zeros((1, 3))
    assert c.count(q, 0.25)[0] == 1
    assert c.count(q, np.nextafter(0.25, 1))[0] == 2
    assert c.count(q, 0.75)[0] == 3
    assert c.count(q, np.nextafter(0.75, 1))[0] == 4
    # points exactly on a query's sphere from every side, many of them (a grid at integer distances)
    g = np.stack(np.meshgrid(*[np.arange(-3, 4.0)] * 3), -1).reshape(-1, 3)
    for r in (1.0, 2.0, np.sqrt(2.0), 3.0):
        np.testing.assert_array_equal(RangeCounter(g, 2).count(g[:40], r), _brute(g, g[:40], r))


def test_empty_inputs():
    assert RangeCounter(np.zeros((0, 3))).count(np.ones((3, 3)), 1.0).tolist() == [0, 0, 0]
    assert len(RangeCounter(np.ones((5, 3))).count(np.zeros((0, 3)), 1.0)) == 0


def test_scan_equals_tree():
    from grasplib.counting import brute_counts

    rng = np.random.default_rng(3)
    a = rng.random((5000, 3))
    b = rng.random((40, 3))
    eps = rng.uniform(0, 0.5, 40)
    np.testing.assert_array_equal(brute_counts(a, b, eps), _brute(a, b, eps))
    np.testing.assert_array_equal(brute_counts(a, b, eps), RangeCounter(a).count(b, eps))


def test_tree_invariants():
    """The numpy build: a permutation, leaf-contiguous points, tight boxes, children splitting their parent's
    rows at the median along its widest coordinate, leaves small or made of identical points."""
    from grasplib.counting import _build

    rng = np.random.default_rng(4)
    pts = rng.normal(size=(5000, 3)) * [1.0, 0.1, 0.01]
    pts[:700] = pts[0]
    idx, P, lo, hi, start, end, left, right = _build(pts, 16)
    assert np.array_equal(np.sort(idx), np.arange(len(pts))) and np.array_equal(P, pts[idx])
    for node in range(len(start)):
        seg = P[start[node]:end[node]]
        assert np.array_equal(seg.min(0), lo[node]) and np.array_equal(seg.max(0), hi[node])
        if left[node] < 0:
            assert len(seg) <= 16 or np.ptp(seg, axis=0).max() == 0
            continue
        a, b = left[node], right[node]
        assert a > node and b > node and start[a] == start[node] and end[a] == start[b] and end[b] == end[node]
        assert end[a] - start[a] == len(seg) // 2
        d = int(np.argmax(hi[node] - lo[node]))
        assert P[start[a]:end[a], d].max() <= P[start[b]:end[b], d].min()


def test_threads_equal_serial_and_thresholds_per_pose():
    from grasplib.counting import row_thresholds, set_threads, strict_thresholds

    rng = np.random.default_rng(5)
    a = rng.random((20000, 3))
    b = rng.random((3000, 3))
    eps_pose = rng.uniform(0.01, 0.2, 30)
    offsets = np.linspace(0, len(b), 31).astype(np.int64)
    t = row_thresholds(eps_pose, offsets)
    eps = np.repeat(eps_pose, np.diff(offsets))
    assert np.array_equal(t, strict_thresholds(eps))
    tree = RangeCounter(a)
    want = tree.count(b, eps, parallel=False)
    np.testing.assert_array_equal(tree.count(b, t=t), want)
    try:
        set_threads(3)  # more threads than chunks of work or cores: the same counts
        np.testing.assert_array_equal(tree.count(b, eps), want)
    finally:
        set_threads(None)
    np.testing.assert_array_equal(want, _brute(a, b, eps))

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
    """The numpy build: a permutation, leaf-contiguous points, boxes holding every point of their node (float32
    rounded outwards, within one float32 step of tight), children splitting their parent's rows at the
    median along its widest coordinate, leaves of at most leafsize points (identical points too)."""
    from grasplib.counting import _build

    rng = np.random.default_rng(4)
    pts = rng.normal(size=(5000, 3)) * [1.0, 0.1, 0.01] + [0.3, 0, 0]
    pts[:700] = pts[0]
    idx, P, box = _build(pts, 16)
    assert np.array_equal(np.sort(idx), np.arange(len(pts))) and np.array_equal(P, pts[idx])
    lo, hi = box[:, 0:3].astype(np.float64), box[:, 4:7].astype(np.float64)
    stack, leaves = [(1, 0, len(pts))], 0
    while stack:
        node, s, e = stack.pop()
        seg = P[s:e]
        assert (lo[node] <= seg.min(0)).all() and (hi[node] >= seg.max(0)).all()
        assert (np.nextafter(box[node, 0:3], np.float32(np.inf)) > seg.min(0)).all()
        assert (np.nextafter(box[node, 4:7], np.float32(-np.inf)) < seg.max(0)).all()
        if e - s <= 16:
            leaves += e - s
            continue
        mid = (s + e) // 2
        d = int(np.argmax(seg.max(0) - seg.min(0)))
        assert P[s:mid, d].max() <= P[mid:e, d].min()
        stack += [(2 * node, s, mid), (2 * node + 1, mid, e)]
    assert leaves == len(pts)


def test_stats_count_the_work():
    """The kernels' counters: every query's points checked are at most the tree's size, and whole nodes
    inside the sphere are not opened (far fewer checks than matches on a dense ball)."""
    rng = np.random.default_rng(8)
    a = rng.random((200000, 3))
    b = 0.3 + 0.4 * rng.random((200, 3))
    tree = RangeCounter(a)
    c = tree.count(b, 0.3)
    nodes, leaf_tests, points = tree.stats.tolist()
    assert nodes > 0 and leaf_tests > 0 and 0 < points / len(b) < len(a) / 4
    np.testing.assert_array_equal(c, _brute(a, b, np.full(len(b), 0.3)))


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

"""Pair features: analytic cases, the sphere law, symmetry and rigid invariance.

Sphere derivation: for p1, p2 on a sphere of radius R (centre 0) with outward normals n_i = p_i / R and
v = p2 - p1, n1 . v = (p1 . p2 - R^2) / R = -d^2 / (2R) because d^2 = 2R^2 - 2 p1 . p2. So
cos(theta1) = n1 . v / d = -d / (2R): theta1 = theta2 = arccos(-d / 2R) = pi - arccos(d / 2R), in [pi/2, pi]
(the normals point away from the chord). For p1, p2 uniform on the sphere, the cosine of the angle between
them is uniform on [-1, 1], so P(D <= d) = d^2 / (4R^2) and p(d) = d / (2R^2) on [0, 2R].
"""
import numpy as np
import pytest
import trimesh

from grasplib.features import (
    all_ordered_pairs,
    features_of_pairs,
    n_object_features,
    object_features,
    pair_features,
    pose_features,
)
from grasplib.geometry import random_rotation
from grasplib.params import Params
from grasplib.sampling import sample_oriented_points

ALPHA = 0.01


def test_pair_features_analytic():
    p1 = np.array([[0.0, 0, 0]])
    p2 = np.array([[0.1, 0, 0]])
    # n1 along the chord, n2 perpendicular to it
    f = pair_features(p1, np.array([[1.0, 0, 0]]), p2, np.array([[0.0, 1, 0]]), ALPHA)
    assert np.allclose(f, [[0.1, 0.0, ALPHA * np.pi / 2]])
    # both facing away from each other
    f = pair_features(p1, np.array([[-1.0, 0, 0]]), p2, np.array([[1.0, 0, 0]]), ALPHA)
    assert np.allclose(f, [[0.1, ALPHA * np.pi, ALPHA * np.pi]])
    # facing each other
    f = pair_features(p1, np.array([[1.0, 0, 0]]), p2, np.array([[-1.0, 0, 0]]), 1.0)
    assert np.allclose(f, [[0.1, 0, 0]])
    # 45 degrees, alpha = 1 gives radians
    n = np.array([[1.0, 1.0, 0]]) / np.sqrt(2)
    f = pair_features(p1, n, p2, n, 1.0)
    assert np.allclose(f, [[0.1, np.pi / 4, 3 * np.pi / 4]])


def test_coincident_points_convention():
    p = np.zeros((1, 3))
    f = pair_features(p, np.array([[0, 0, 1.0]]), p, np.array([[1.0, 0, 0]]), ALPHA)
    assert np.allclose(f, [[0, ALPHA * np.pi / 2, ALPHA * np.pi / 2]])


def test_small_angle_accuracy():
    e = 1e-9
    f = pair_features(np.zeros((1, 3)), np.array([[1.0, e, 0]]) / np.hypot(1, e), np.array([[1.0, 0, 0]]),
                      np.array([[-1.0, e, 0]]) / np.hypot(1, e), 1.0)
    assert np.allclose(f[0, 1:], [e, e], rtol=1e-5)


def test_float32_option(rng):
    p = rng.standard_normal((1000, 3)) * 0.05
    n = rng.standard_normal((1000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f64 = pair_features(p[:500], n[:500], p[500:], n[500:], ALPHA)
    f32 = pair_features(p[:500], n[:500], p[500:], n[500:], ALPHA, dtype=np.float32)
    assert f32.dtype == np.float32 and f64.dtype == np.float64
    assert np.allclose(f32, f64, atol=1e-5)


def test_pose_features_both_orders(rng):
    m = 6
    p = rng.standard_normal((m, 3)) * 0.05
    n = rng.standard_normal((m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    feats, pairs = pose_features(p, n, ALPHA)
    assert feats.shape == (m * (m - 1), 3) and pairs.shape == (m * (m - 1), 2)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    assert len({tuple(x) for x in pairs}) == m * (m - 1)
    lookup = {tuple(x): k for k, x in enumerate(pairs)}
    for k, (i, j) in enumerate(pairs):
        r = lookup[(j, i)]
        assert np.allclose(feats[r], feats[k][[0, 2, 1]])
    assert np.array_equal(all_ordered_pairs(3), [[0, 1], [0, 2], [1, 0], [1, 2], [2, 0], [2, 1]])


def test_object_features_pairs_distinct_and_uniform(rng):
    p = rng.standard_normal((5, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    feats, pairs = object_features(p, n, 200_000, rng, ALPHA)
    assert feats.shape == (200_000, 3)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    counts = np.bincount(pairs[:, 0] * 5 + pairs[:, 1], minlength=25).reshape(5, 5)
    off = counts[~np.eye(5, dtype=bool)]
    assert np.all(np.diag(counts) == 0)
    assert np.all(np.abs(off - 10_000) < 5 * 100)
    assert np.allclose(feats, features_of_pairs(p, n, pairs, ALPHA))
    with pytest.raises(ValueError):
        object_features(p[:1], n[:1], 10, rng, ALPHA)


def test_sphere_distance_law_and_angle_relation(rng):
    R = 0.05
    s = trimesh.creation.icosphere(subdivisions=5, radius=R)
    pts = sample_oriented_points(s, 2e6, rng)
    feats, _ = object_features(pts.points, pts.normals, 200_000, rng, ALPHA)
    d = feats[:, 0]
    # histogram of d against p(d) = d / (2 R^2) on [0, 2R]
    edges = np.linspace(0, 2 * R, 21)
    h, _ = np.histogram(d, edges)
    expected = len(d) * (edges[1:] ** 2 - edges[:-1] ** 2) / (4 * R ** 2)
    chi2 = ((h - expected) ** 2 / expected).sum()
    assert chi2 < 19 + 6 * np.sqrt(2 * 19)
    # theta1 = theta2 = arccos(-d / 2R)  (the mesh is a polyhedron: allow a small error)
    theta = np.arccos(np.clip(-d / (2 * R), -1, 1))
    far = d > 0.01 * R  # tiny chords are dominated by the faceting
    assert np.median(np.abs(feats[far, 1] / ALPHA - theta[far])) < 2e-3
    assert np.median(np.abs(feats[far, 2] / ALPHA - theta[far])) < 2e-3
    assert np.all(feats[far, 1:] / ALPHA > np.pi / 2 - 0.05)


def test_features_invariant_under_rigid_motion(rng):
    box = trimesh.creation.box(extents=(0.1, 0.07, 0.03))
    pts = sample_oriented_points(box, 1e5, rng)
    R = random_rotation(rng)
    t = rng.standard_normal(3)
    f1, pairs = object_features(pts.points, pts.normals, 5000, np.random.default_rng(1), ALPHA)
    f2, pairs2 = object_features(pts.points @ R.T + t, pts.normals @ R.T, 5000, np.random.default_rng(1), ALPHA)
    assert np.array_equal(pairs, pairs2)
    assert np.allclose(f1, f2, atol=1e-12)
    g1, _ = pose_features(pts.points[:8], pts.normals[:8], ALPHA)
    g2, _ = pose_features(pts.points[:8] @ R.T + t, pts.normals[:8] @ R.T, ALPHA)
    assert np.allclose(g1, g2, atol=1e-12)


def test_n_object_features():
    p = Params()
    assert n_object_features(0.0863, p) == round(p.feature_density * 0.0863)

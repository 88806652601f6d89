"""The authoring tool's fast distance helpers give exactly what the slow ones give (capsules, clipped exact)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasplib.author.chains import capsule_clearance
from grasplib.author.report import far_minimum, skin_distance
from grasplib.proximity import CompoundDistance


def _brute_capsules(x, a, b, r):
    # the closest point on each axis segment, one capsule at a time (the plain formula)
    d = np.full(len(x), np.inf)
    for j in range(len(a)):
        ab = b[j] - a[j]
        t = np.clip(((x - a[j]) @ ab) / (ab @ ab), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(x - (a[j] + t[:, None] * ab), axis=1) - r[j])
    return d


def test_capsule_clearance_matches_point_segment_distance():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(7, 3)) * 0.05, rng.normal(size=(7, 3)) * 0.05
    r = rng.uniform(0.005, 0.012, 7)
    x = rng.normal(size=(500, 3)) * 0.08
    got = capsule_clearance(x, a, b, r)
    np.testing.assert_allclose(got, _brute_capsules(x, a, b, r), atol=1e-15)
    # analytic: a point 3 cm beside the middle of a capsule of radius 1 cm, 1 cm past its end cap
    cap = (np.zeros((1, 3)), np.array([[0.1, 0, 0]]), np.array([0.01]))
    np.testing.assert_allclose(capsule_clearance(np.array([[0.05, 0.03, 0], [0.12, 0, 0]]), *cap), [0.02, 0.01])
    # batch shape kept; any batching gives the same values (each point on its own)
    xs = x.reshape(10, 50, 3)
    np.testing.assert_array_equal(capsule_clearance(xs, a, b, r).ravel(), got)
    np.testing.assert_array_equal(capsule_clearance(x[:17], a, b, r), got[:17])
    assert np.all(np.isinf(capsule_clearance(x, a[:0], b[:0], r[:0])))


@pytest.fixture(scope="module")
def mug_like():
    # a compound object: a cylinder and an overlapping box (two closed parts)
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=48)
    handle = trimesh.creation.box((0.03, 0.01, 0.06))
    handle.apply_translation((0.05, 0, 0))
    return CompoundDistance(trimesh.util.concatenate([body, handle]), 1.0e6, 0.015, 0.0015)


def test_clipped_skin_distance_is_exact_within_the_clip(mug_like):
    assert len(mug_like.parts) == 2
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.12, 0.12, (3000, 3))
    exact = mug_like.exact(x)
    got = skin_distance(mug_like, x, 0.015)
    near = np.abs(exact) < 0.015
    assert near.sum() > 200 and (~near).sum() > 200
    np.testing.assert_array_equal(got[near], exact[near])  # the same floats
    np.testing.assert_array_equal(got[~near], np.sign(exact[~near]) * 0.015)


def test_far_minimum_is_the_exact_minimum(mug_like):
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.2, 0.2, (4000, 3))
    exact = mug_like.exact(x)
    out = x[exact > 0.02]
    assert far_minimum(mug_like, out) == mug_like.exact(out).min()

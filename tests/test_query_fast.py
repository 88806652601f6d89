"""The query's fast paths against their reference (slow, exact or sklearn) paths on small cases."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasplib.geometry import random_rigid, random_rotation
from grasplib.params import Params
from grasplib.proximity import DistanceBounds, SurfaceQuery
from grasplib.query.align import _smallest
from grasplib.query.cluster import _kmeans, cluster_transforms
from grasplib.query.prune import apply, capsule_samples, penetration_depth, prune_transforms
from grasplib.query.refine import refine
from grasplib.query.score import capsule_depth
from tests.query_fakes import LinearHand, sampled_shape


def _shape(mesh, rng, density=100e4, feat_density=300e4):
    return sampled_shape(mesh, rng, density, feat_density)


@pytest.fixture(scope="module")
def capsule_mesh():
    # a closed, curved object of hand size (a capsule 12 cm long, 3.5 cm radius), and a box
    return trimesh.creation.capsule(height=0.12, radius=0.035, count=[24, 24])


# ---------------------------------------------------------------- distance bounds
@pytest.mark.parametrize("make", [lambda: trimesh.creation.box(extents=(0.1, 0.06, 0.04)),
                                  lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.05),
                                  lambda: trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.03)])
def test_distance_bounds_never_err(make, rng):
    # coarse meshes (one big triangle a box face) give weak bounds, but never wrong ones
    mesh = make()
    sq = SurfaceQuery(mesh)
    db = DistanceBounds(sq)
    x = mesh.vertices[rng.integers(0, len(mesh.vertices), 4000)] + rng.normal(scale=0.02, size=(4000, 3))
    x = np.vstack([x, rng.uniform(-0.2, 0.2, size=(1000, 3))])  # some off the grid
    sd = sq.signed_distance(x)
    side, lower = db.bounds(x)
    assert np.all(np.abs(sd) >= lower - 1e-12)
    assert np.all(sd[side > 0] >= lower[side > 0] - 1e-12)
    assert np.all(sd[side < 0] <= -lower[side < 0] + 1e-12)
    lo, hi = db.sd_interval(x)
    assert np.all((lo <= sd + 1e-12) & (sd <= hi + 1e-12))
    assert (side > 0).any()


def test_sd_interval_is_bounds_as_an_interval(rng):
    """sd_interval gathers per-voxel intervals: the very values of bounds() made an interval, on the grid,
    off it (the box distance) and for NaN points."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    db = DistanceBounds(SurfaceQuery(mesh))
    x = rng.normal(scale=0.05, size=(70000, 3))  # more than one block of points
    x[::7] *= 6.0  # off the grid on every side
    x[5] = np.nan
    side, lower = db.bounds(x)
    lo, hi = db.sd_interval(x)
    np.testing.assert_array_equal(lo, np.where(side > 0, lower, -np.inf))
    np.testing.assert_array_equal(hi, np.where(side < 0, -lower, np.inf))
    off = np.any(np.abs(x) > 0.1, axis=1)
    box = np.linalg.norm(np.maximum(np.abs(x[off]) - np.abs(mesh.vertices).max(axis=0), 0.0), axis=1)
    np.testing.assert_allclose(lower[off], box, rtol=1e-9, atol=1e-12)
    assert np.all(side[off] == 1) and np.isnan(lower[5]) and side[5] == 1
    assert (side == -1).any() and (side == 0).any() and np.isfinite(hi).any()


def test_distance_bounds_informative_on_a_fine_mesh(rng):
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20k faces, like a YCB scan
    sq = SurfaceQuery(mesh)
    side, lower = DistanceBounds(sq).bounds(np.array([[0.0, 0, 0], [0.0, 0, 0.02], [0.08, 0, 0], [0.0, 0, 0.049]]))
    np.testing.assert_array_equal(side[:3], [-1, -1, 1])
    assert lower[0] > 0.04 and lower[1] > 0.02 and lower[2] > 0.02 and lower[3] < 0.002


# ---------------------------------------------------------------- pruning
@pytest.mark.parametrize("top", [0.086, 0.078])  # the capsules' lowest point 9 / 17 mm into the object
def test_pruning_bounds_path_matches_field_path(capsule_mesh, rng, top):
    from grasplib.hand import load_hand

    hand = load_hand("default")
    shape = _shape(capsule_mesh, rng)
    a, b, r = hand.capsules(hand.zero_pose)
    axis, off = capsule_samples(a, b, r, Params().prune_axis_spacing)
    # contacts: three points on the object, in a random frame; transforms scattered around the truth
    contacts = shape.points[rng.choice(shape.n_points, 3, replace=False)]
    normals = shape.normals[[np.argmin(np.linalg.norm(shape.points - c, axis=1)) for c in contacts]]
    T = random_rigid(rng, 600, scale=0.004)
    T[:, :3, :3] = np.stack([random_rotation(rng) if i % 3 == 0 else _small_rotation(rng, 0.05)
                             for i in range(600)])
    # the hand's capsules sunk 9 mm into the object's top (z = 0.095): some penetrate, some do not
    axis = axis - [*axis.mean(0)[:2], np.min(axis[:, 2] - off) - top]
    p = Params()
    fast = prune_transforms(T, contacts, normals, axis, shape, p, skin_offset=off, method="bounds")
    ref = prune_transforms(T, contacts, normals, axis, shape, p, skin_offset=off, method="field")
    np.testing.assert_array_equal(fast.keep, ref.keep)
    assert fast.removed == ref.removed
    # the penetration verdicts alone, on every transform (not only contact survivors)
    x = np.einsum("nij,kj->nki", T[:, :3, :3], axis) + T[:, None, :3, 3]
    d_fast = penetration_depth(shape, x, p, off, method="bounds")
    d_ref = penetration_depth(shape, x, p, off, method="field")
    np.testing.assert_array_equal(d_fast > p.penetration, d_ref > p.penetration)
    assert 0 < np.sum(d_ref > p.penetration) < len(T)  # the case exercises both verdicts
    assert fast.keep.any() and fast.removed["penetration"] > 0
    # skin_bounds: the kept transforms' axis points and bounds, the numbers computed afresh
    kept = prune_transforms(T, contacts, normals, axis, shape, p, skin_offset=off, method="bounds",
                            skin_bounds=True)
    np.testing.assert_array_equal(kept.keep, fast.keep)
    xs, lo, hi = kept.skin
    np.testing.assert_array_equal(xs, apply(T[fast.keep], axis))
    lo2, hi2 = shape.bounds.sd_interval(xs)
    np.testing.assert_array_equal(lo, lo2)
    np.testing.assert_array_equal(hi, hi2)
    assert fast.skin is None and ref.skin is None


# ---------------------------------------------------------------- alignment
def test_smallest_equals_lexsort(rng):
    key = rng.integers(0, 50, 2000).astype(float)  # many ties
    tie = rng.random(2000)
    for k in (1, 7, 500, 1999, 2000, 3000):
        expect = np.sort(np.lexsort((tie, key))[:k])
        np.testing.assert_array_equal(_smallest(key, tie, k), expect)


# ---------------------------------------------------------------- clustering
def _small_rotation(rng, angle):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rng.normal(scale=angle, size=3)).as_matrix()


def test_numpy_kmeans_reaches_sklearn_inertia(rng):
    centres = rng.normal(size=(4, 9))
    X = np.concatenate([c + rng.normal(scale=0.2, size=(60, 9)) for c in centres])
    for k in (2, 3, 4, 5):
        lab, C, w = _kmeans(X, k, 10, 7, "numpy")
        _, _, w_ref = _kmeans(X, k, 10, 7, "sklearn")
        assert w <= w_ref * 1.01
        # the labels are the nearest centres and the inertia is theirs
        d = ((X[:, None] - C[None]) ** 2).sum(-1)
        np.testing.assert_array_equal(lab, d.argmin(1))
        assert w == pytest.approx(d.min(1).sum())


def test_cluster_backends_pick_the_same_k(rng):
    base = [random_rotation(rng) for _ in range(3)]
    T = np.tile(np.eye(4), (300, 1, 1))
    T[:, :3, :3] = np.stack([base[i % 3] @ _small_rotation(rng, 0.05) for i in range(300)])
    a = cluster_transforms(T, Params(), np.random.default_rng(0), backend="numpy")
    b = cluster_transforms(T, Params(), np.random.default_rng(0), backend="sklearn")
    assert a.k == b.k == 3
    assert sorted(a.sizes.tolist()) == sorted(b.sizes.tolist()) == [100, 100, 100]


# ---------------------------------------------------------------- refinement


def test_refine_stall_stops_early_near_the_full_result(rng):
    hand = LinearHand(rng)
    C = 3
    q0 = np.zeros((C, 21))
    targets = hand.sites(rng.uniform(-0.6, 0.6, size=(C, 21)))[0]  # out of the ±0.2 window: unreachable
    is_target = np.ones((C, hand.n_sites), bool)
    p = Params(ik_limit_window=0.2, ik_max_iter=200)
    full = refine(hand, q0, np.tile(np.eye(4), (C, 1, 1)), is_target, None, p, targets=(targets, is_target),
                  stall=False)
    fast = refine(hand, q0, np.tile(np.eye(4), (C, 1, 1)), is_target, None, p, targets=(targets, is_target))
    assert np.all(full.iterations == 200)
    assert np.all(fast.iterations < 100)
    r_full = np.nanmax(full.final_residual, axis=1)
    r_fast = np.nanmax(fast.final_residual, axis=1)
    assert np.all(np.abs(r_fast - r_full) < 0.001)  # stopped where the remaining gain was small


# ---------------------------------------------------------------- score
def test_capsule_depth_equals_exact(capsule_mesh, rng):
    shape = _shape(capsule_mesh, rng, feat_density=10e4)
    C, k = 40, 30
    axis = rng.normal(scale=0.05, size=(C, k, 3))
    axis[C // 2:] *= 0.2
    axis[C // 2:] += [0.07, 0.0, 0.0]  # half the capsules near the object's side, not in it
    radius = rng.uniform(0.005, 0.015, size=k)
    got = capsule_depth(shape, axis, radius)
    sd = shape.surface.signed_distance(axis.reshape(-1, 3)).reshape(C, k)
    np.testing.assert_allclose(got, np.maximum(0.0, radius - sd).max(axis=1))
    assert (got > 0).any() and (got == 0).any()

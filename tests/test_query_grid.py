"""The fast path's third-point lookup (grasplib.proximity.NearestSampleGrid) against the exact one (k-d tree):
brute-force guarantees, rigid-motion equivariance, and alignment results next to the tree path's."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasplib.geometry import random_rigid, rotation_angle
from grasplib.params import Params
from grasplib.proximity import NearestSampleGrid
from grasplib.query.align import _edge_feature, align_pose, triangle_descriptor
from grasplib.query.shape import QueryShape, sample_frame


def _surface_points(rng, n=3000):
    mesh = trimesh.creation.capsule(height=0.08, radius=0.03)
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 30)))
    return mesh, np.asarray(pts), mesh.face_normals[fi]


@pytest.mark.parametrize("cell", [0.001, 0.002, 0.004])
def test_grid_lookup_against_brute_force(rng, cell):
    _, pts, _ = _surface_points(rng)
    r = 0.005
    grid = NearestSampleGrid(pts, cell, r, axes=sample_frame(pts))
    x = pts[rng.integers(0, len(pts), 2000)] + rng.normal(scale=0.004, size=(2000, 3))
    d_true = np.min(np.linalg.norm(x[:, None] - pts[None], axis=-1), axis=1)
    dist, idx = grid.near(x, r)
    found = np.isfinite(dist)
    # what is found is exact and within the radius; nothing is found beyond it
    np.testing.assert_allclose(dist[found], np.linalg.norm(x[found] - pts[idx[found]], axis=1), rtol=1e-12)
    assert np.all(dist[found] <= r) and np.all(idx[~found] == len(pts))
    assert np.all(dist[found] >= d_true[found] - 1e-12)
    # the sample found is within two voxel diagonals of the nearest one (the grid's guarantee)
    raw = grid.lookup(x)
    near = d_true <= r
    assert np.all(raw[near] >= 0)
    d_raw = np.linalg.norm(x[near] - pts[raw[near]], axis=1)
    assert np.all(d_raw <= d_true[near] + 2 * np.sqrt(3) * cell + 1e-12)
    # points far from every sample find nothing
    far = pts.max(axis=0) + 0.05
    assert grid.lookup(far[None])[0] == -1


def test_grid_moves_with_the_points(rng):
    _, pts, _ = _surface_points(rng)
    x = pts[rng.integers(0, len(pts), 3000)] + rng.normal(scale=0.004, size=(3000, 3))
    T = random_rigid(rng, scale=0.3)
    move = lambda p: p @ T[:3, :3].T + T[:3, 3]  # noqa: E731
    a = NearestSampleGrid(pts, 0.002, 0.005, axes=sample_frame(pts)).lookup(x)
    b = NearestSampleGrid(move(pts), 0.002, 0.005, axes=sample_frame(move(pts))).lookup(move(x))
    assert np.mean(a == b) > 0.999  # equal up to points within rounding of a voxel face


def test_sample_frame_is_a_rotation_that_moves_with_the_points(rng):
    _, pts, _ = _surface_points(rng)
    A = sample_frame(pts)
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(A) == pytest.approx(1.0)
    R = random_rigid(rng)[:3, :3]
    np.testing.assert_allclose(sample_frame(pts @ R.T), A @ R.T, atol=1e-9)


def _shape(rng):
    mesh, pts, nrm = _surface_points(rng, 4000)
    pairs = rng.integers(0, len(pts), (200_000, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    feats = _edge_feature(pts[pairs[:, 0]], nrm[pairs[:, 0]], pts[pairs[:, 1]], nrm[pairs[:, 1]], 0.01)
    return QueryShape(pts, nrm, feats, pairs, mesh=mesh)


def test_alignment_grid_path_next_to_tree_path(rng):
    shape = _shape(rng)
    params = Params()
    pick = rng.choice(shape.n_points, 3, replace=False)
    tri_p, tri_n = shape.points[pick], shape.normals[pick]
    grid = align_pose(tri_p, tri_n, shape, params, np.random.default_rng(1), method="grid")
    tree = align_pose(tri_p, tri_n, shape, params, np.random.default_rng(1), method="tree")
    assert tree.n > 50
    # the same first pairs, and every accepted triangle passes the paper's test on both paths
    assert grid.stats["pairs_tested"] == tree.stats["pairs_tested"]
    pose_e, pose_g = triangle_descriptor(tri_p, tri_n)
    for res in (grid, tree):
        e, g = triangle_descriptor(shape.points[res.triangles], shape.normals[res.triangles])
        assert np.all(np.abs(e - pose_e) <= params.eps_edge + 1e-12)
        assert np.all(np.abs(g - pose_g) <= params.eps_angle + 1e-12)
    # the grid finds a query point for nearly every prediction the tree does, so nearly as many triangles
    assert grid.stats["triangles_tested"] >= 0.85 * tree.stats["triangles_tested"]
    assert grid.stats["accepted"] >= 0.85 * tree.stats["accepted"]
    # and both find transforms near the identity (the triangle onto itself, within the tolerances)
    for res in (grid, tree):
        dt = np.linalg.norm(res.transforms[:, :3, 3], axis=1)
        da = rotation_angle(res.transforms[:, :3, :3])
        assert np.any((dt < 0.01) & (da < np.radians(10)))


def test_alignment_unknown_method(rng):
    shape = _shape(rng)
    with pytest.raises(ValueError, match="third-point method"):
        align_pose(shape.points[:3], shape.normals[:3], shape, Params(), rng, method="nope")

"""The query's array stages on synthetic data: alignment, clustering, DLS refinement, pruning."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasplib.geometry import random_rigid, random_rotation, rotation_angle
from grasplib.params import Params
from grasplib.query.align import _edge_feature, align_pose, triangle_descriptor
from grasplib.query.cluster import cluster_transforms, krzanowski_lai
from grasplib.query.prune import prune_transforms
from grasplib.query.refine import dls_step, joint_window, refine
from grasplib.query.shape import QueryShape
from tests.query_fakes import LinearHand, sampled_shape


def _box_shape(rng, extents=(0.10, 0.06, 0.04), density=100e4, feat_density=1000e4):
    return sampled_shape(trimesh.creation.box(extents=extents), rng, density, feat_density)


def _inverse_apply(T, p, n):
    Ti = np.linalg.inv(T)
    return p @ Ti[:3, :3].T + Ti[:3, 3], n @ Ti[:3, :3].T


# ---------------------------------------------------------------- alignment
def test_triangle_descriptor_analytic():
    p = np.array([[0, 0, 0], [3, 0, 0], [0, 4, 0.0]])
    n = np.array([[0, 0, 1], [1, 0, 0], [0, 0, -1.0]])
    e, g = triangle_descriptor(p, n)
    np.testing.assert_allclose(e, [3, 5, 4])
    np.testing.assert_allclose(g, [0, np.pi / 2, np.pi])


def test_alignment_finds_known_transform(rng):
    shape = _box_shape(rng)
    # a triangle on three faces of the box, in a frame moved by a known rigid motion
    tri_q = np.array([[0.05, 0.0, 0.0], [-0.02, 0.03, 0.01], [0.0, -0.01, -0.02]])
    tri_n = np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1.0]])
    T0 = random_rigid(rng, scale=0.1)
    tp, tn = _inverse_apply(T0, tri_q, tri_n)
    params = Params()
    res = align_pose(tp, tn, shape, params, np.random.default_rng(1), max_pairs=20000)
    assert res.n > 0
    assert np.allclose(np.linalg.det(res.transforms[:, :3, :3]), 1.0)
    # every accepted triangle meets the paper's acceptance test
    pose_e, pose_g = triangle_descriptor(tp, tn)
    e, g = triangle_descriptor(shape.points[res.triangles], shape.normals[res.triangles])
    assert np.all(np.abs(e - pose_e) <= params.eps_edge + 1e-12)
    assert np.all(np.abs(g - pose_g) <= params.eps_angle + 1e-12)
    # and the known motion is among the transforms (within the triangle tolerances)
    dt = np.linalg.norm(res.transforms[:, :3, 3] - T0[:3, 3], axis=1)
    da = rotation_angle(res.transforms[:, :3, :3] @ T0[:3, :3].T)
    assert np.min(dt + 0.01 * da / np.radians(1)) < 0.1  # some transform within ~1 cm and ~5 degrees
    assert np.any((dt < 0.012) & (da < np.radians(12)))


def test_alignment_exact_triangle_recovers_transform_exactly(rng):
    # a query made of the triangle's own three oriented points: the only test triangle is exact
    tri_q = np.array([[0.0, 0.0, 0.0], [0.06, 0.0, 0.0], [0.01, 0.05, 0.0]])
    tri_n = np.array([[0, 0, 1.0], [0.6, 0, 0.8], [0, 0.6, 0.8]])
    pairs = np.array([[0, 1], [1, 0], [1, 2], [2, 0]])
    feats = _edge_feature(tri_q[pairs[:, 0]], tri_n[pairs[:, 0]], tri_q[pairs[:, 1]], tri_n[pairs[:, 1]], 0.01)
    shape = QueryShape(tri_q, tri_n, feats, pairs)
    T0 = random_rigid(rng, scale=0.2)
    tp, tn = _inverse_apply(T0, tri_q, tri_n)
    res = align_pose(tp, tn, shape, Params(), rng)
    assert res.n == 1
    np.testing.assert_allclose(res.transforms[0], T0, atol=1e-9)
    np.testing.assert_array_equal(res.triangles[0], [0, 1, 2])


def test_alignment_cap_is_seeded(rng):
    shape = _box_shape(rng)
    tri_q = np.array([[0.05, 0.0, 0.0], [-0.02, 0.03, 0.01], [0.0, -0.01, -0.02]])
    tri_n = np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1.0]])
    params = Params(max_alignments_per_pose=50)
    a = align_pose(tri_q, tri_n, shape, params, np.random.default_rng(7))
    b = align_pose(tri_q, tri_n, shape, params, np.random.default_rng(7))
    assert a.n == 50 and a.stats["unique"] > 50
    np.testing.assert_array_equal(a.triangles, b.triangles)


# ---------------------------------------------------------------- clustering
def _rotation_clusters(rng, centres, per, spread_deg=3.0):
    Rs = []
    for C in centres:
        axis = rng.normal(size=(per, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        ang = np.radians(spread_deg) * rng.random(per)
        from scipy.spatial.transform import Rotation
        Rs.append(Rotation.from_rotvec(axis * ang[:, None]).as_matrix() @ C)
    T = np.tile(np.eye(4), (len(centres) * per, 1, 1))
    T[:, :3, :3] = np.concatenate(Rs)
    T[:, :3, 3] = rng.normal(size=(len(T), 3))  # translation is ignored
    return T


@pytest.mark.parametrize("k_true", [2, 3, 4])
def test_kl_picks_number_of_separated_clusters(rng, k_true):
    centres = [np.eye(3), random_rotation(rng), random_rotation(rng), random_rotation(rng)][:k_true]
    # make sure the centres are far apart
    while k_true > 1 and min(rotation_angle(a @ b.T) for i, a in enumerate(centres) for b in centres[:i]) < 1.0:
        centres = [np.eye(3)] + [random_rotation(rng) for _ in range(k_true - 1)]
    T = _rotation_clusters(rng, centres, 40)
    c = cluster_transforms(T, Params(), rng)
    assert c.clustered and c.k == k_true
    # each true cluster is one found cluster
    truth = np.repeat(np.arange(k_true), 40)
    for j in range(k_true):
        assert len(np.unique(c.labels[truth == j])) == 1
    # representatives are members nearest their cluster mean
    X = T[:, :3, :3].reshape(len(T), 9)
    for _j, r in enumerate(c.representatives):
        members = np.flatnonzero(c.labels == c.labels[r])
        mean = X[members].mean(0)
        assert np.linalg.norm(X[r] - mean) <= np.linalg.norm(X[members] - mean, axis=1).min() + 1e-12
    assert c.sizes.sum() == len(T)


def test_few_alignments_are_not_clustered(rng):
    T = _rotation_clusters(rng, [np.eye(3)], 8)
    c = cluster_transforms(T, Params(), rng)
    assert not c.clustered and len(c.representatives) == 8


def test_krzanowski_lai_formula():
    W = {1: 100.0, 2: 40.0, 3: 10.0, 4: 9.0, 5: 8.5}
    kl = krzanowski_lai(W, 9, [2, 3, 4])
    diff = {k: (k - 1) ** (2 / 9) * W[k - 1] - k ** (2 / 9) * W[k] for k in (2, 3, 4, 5)}
    for k in (2, 3, 4):
        assert kl[k] == pytest.approx(abs(diff[k] / diff[k + 1]))


# ---------------------------------------------------------------- refinement (DLS core)


def test_dls_step_clamped():
    J = np.zeros((1, 1, 3, 2))
    J[0, 0, 0, 0] = 0.05
    dq = dls_step(J, np.array([[[1.0, 0, 0]]]), np.ones((1, 1), bool), 0.1, 0.01)
    np.testing.assert_allclose(dq, [[0.01, 0.0]])


def test_dls_reduces_residuals_and_respects_limits(rng):
    hand = LinearHand(rng)
    C = 4
    q0 = np.zeros((C, 21))
    q_goal = rng.uniform(-0.3, 0.3, size=(C, 21))
    targets = hand.sites(q_goal)[0]
    is_target = np.ones((C, hand.n_sites), bool)
    is_target[0, :3] = False
    params = Params(ik_limit_window=0.2)
    res = refine(hand, q0, np.tile(np.eye(4), (C, 1, 1)), is_target, None, params, targets=(targets, is_target))
    lo, hi = joint_window(hand.limits, q0, 0.2)
    assert np.all(res.q >= lo - 1e-12) and np.all(res.q <= hi + 1e-12)
    assert np.all(np.abs(res.q) <= 0.2 + 1e-12)
    r0 = np.nanmax(res.initial_residual, axis=1)
    rf = np.nanmax(res.final_residual, axis=1)
    assert np.all(rf < r0)
    # a reachable goal (inside the window) is reached to tolerance
    q_goal2 = rng.uniform(-0.1, 0.1, size=(1, 21))
    t2 = hand.sites(q_goal2)[0]
    res2 = refine(hand, np.zeros((1, 21)), np.eye(4)[None], np.ones((1, hand.n_sites), bool), None,
                  Params(ik_max_iter=400), targets=(t2, np.ones((1, hand.n_sites), bool)))
    assert np.nanmax(res2.final_residual) < Params().ik_tol
    assert np.all(np.isnan(res.final_residual[0, :3]))


def test_joint_window_keeps_captured_angle():
    limits = np.array([[0.0, 1.0]])
    lo, hi = joint_window(limits, np.array([[1.2]]), 0.3)
    assert lo[0, 0] == pytest.approx(0.9) and hi[0, 0] == pytest.approx(1.2)


# ---------------------------------------------------------------- pruning
class _SphereShape(QueryShape):
    """A QueryShape whose signed distance is that of an exact sphere (no proximity module needed)."""

    radius = 0.05

    def signed_distance(self, x, exact=False):
        return np.linalg.norm(np.asarray(x).reshape(-1, 3), axis=1) - self.radius


def test_pruning_counts_each_test(rng):
    r = 0.05
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    shape = _SphereShape(r * d, d, np.zeros((0, 3)), np.zeros((0, 2), np.int64))
    contacts = r * np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    normals = contacts / r
    skin = np.vstack([contacts * 1.05, [[0.0, 0.0, 0.2]]])
    T = np.tile(np.eye(4), (5, 1, 1))
    T[1, :3, 3] = [0.03, 0, 0]  # contacts far from the surface
    from scipy.spatial.transform import Rotation
    T[2, :3, :3] = Rotation.from_rotvec([0, 0, np.pi]).as_matrix()  # points on the sphere, normals agree
    # a rotation keeps the contacts on the sphere; flip the normals to fail the angle test instead
    res = prune_transforms(T, contacts, normals, skin, shape, Params())
    assert res.keep[[0, 2]].all() and not res.keep[1]
    res2 = prune_transforms(T, contacts, -normals, skin, shape, Params())
    assert res2.removed["contact_angle"] == 4 and res2.removed["contact_distance"] == 1
    # skin sinking 2 cm into the sphere fails the penetration test
    T[3, :3, 3] = 0.0
    deep = np.vstack([skin, [[0.0, 0.0, 0.0]]])  # the sphere's centre: 5 cm deep
    res3 = prune_transforms(T, contacts, normals, deep, shape, Params())
    assert res3.removed["penetration"] == int(res.keep.sum())
    assert not res3.keep.any()
    assert np.nanmax(res3.max_penetration) == pytest.approx(r)

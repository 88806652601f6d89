"""Q does not change when a grasp and its task move together by a rigid motion (the mission's invariance).

Two things feed the LP that could break it, and both are tested: the LP's own frame choices (the friction
pyramids' tangents, grasplib.quality._tangent_frames) and the contact normals the query hands it
(grasplib.proximity.SurfaceQuery.contact_normals). The second was the cause of bench_realism's one rigid-motion
miss, the YCB extra-large clamp: two contact sites' closest points lay on sharp edges of the scan, where the
two adjacent faces are equally close; which face the closest-point search reported was a rounding tie, the
motion swapped it (one normal turned by 78 deg) and the same grasp's Q went from 1.32 to 0.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from test_quality import box_hand, random_hand, spread_contacts

from grasplib.geometry import random_rigid
from grasplib.params import DEFAULT
from grasplib.proximity import SurfaceQuery
from grasplib.quality import grasp_quality
from grasplib.tasks import builtin_task

CLAMP = "052_extra_large_clamp"


def _moved(M, pts, nrm, J, task, com):
    R, t = M[:3, :3], M[:3, 3]
    return pts @ R.T + t, nrm @ R.T, np.einsum("ab,jbd->jad", R, J), task.transformed(R), R @ com + t


# ------------------------------------------------------------------------------------------- the LP

@pytest.mark.parametrize("task_name", ["hold", "pour", "any"])
def test_generic_grasp_and_task_moved_together_keep_q(rng, task_name):
    pts, nrm = spread_contacts(rng)
    J, ten = random_hand(rng, 6)
    com = np.array([0.002, -0.001, 0.004])
    task = builtin_task(task_name, 0.3)
    base = grasp_quality(pts, nrm, J, ten, task, com=com)
    assert base.Q > 0 and base.ok
    for M in random_rigid(np.random.default_rng(7), size=4, scale=0.5):
        p2, n2, J2, t2, c2 = _moved(M, pts, nrm, J, task, com)
        res = grasp_quality(p2, n2, J2, ten, t2, com=c2)
        assert res.ok
        assert res.Q == pytest.approx(base.Q, rel=1e-6)
        np.testing.assert_allclose(res.alphas, base.alphas, rtol=1e-6)


def test_pinch_through_the_centre_of_mass_keeps_q():
    """Two opposing contacts on a line through the centre of mass: the offsets from the centre of mass, from the
    centroid and to the other contact are all along the normals, so none defines a tangent. The pyramids'
    orientation about the normal then came from a fixed object axis, which does not move with the grasp, and
    for h = 4 that orientation changes α (here by up to √2). The contact's velocity ``J_j · 1`` does move."""
    pts = np.array([[0.04, 0.0, 0.0], [-0.04, 0.0, 0.0]])
    nrm = pts / 0.04
    J, ten = box_hand(2)
    com = np.zeros(3)
    task = builtin_task("hold", 0.3)
    base = grasp_quality(pts, nrm, J, ten, task, com=com)
    assert base.Q > 0
    for M in random_rigid(np.random.default_rng(3), size=6, scale=0.3):
        p2, n2, J2, t2, c2 = _moved(M, pts, nrm, J, task, com)
        assert grasp_quality(p2, n2, J2, ten, t2, com=c2).Q == pytest.approx(base.Q, rel=1e-9)


# ----------------------------------------------------------------------------------- contact normals

def _edge_points(mesh, min_dihedral_deg, offset, rng, n=None):
    """Points ``offset`` away from the midpoints of the mesh's sharp edges, along the two faces' bisector (so
    both faces are equally close: a tie), and the two face normals."""
    adj = mesh.face_adjacency
    ang = np.degrees(mesh.face_adjacency_angles)
    sel = np.flatnonzero(ang > min_dihedral_deg)
    if n is not None and len(sel) > n:
        sel = rng.choice(sel, n, replace=False)
    e = mesh.face_adjacency_edges[sel]
    mid = mesh.vertices[e].mean(axis=1)
    fn = mesh.face_normals[adj[sel]]  # (k, 2, 3)
    b = fn.sum(axis=1)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return mid + offset * b, fn


def _check_moved_normals(mesh, x, M):
    """(contact normals equivariant?, how many face normals changed) for points x under the motion M."""
    R = M[:3, :3]
    sq, sq2 = SurfaceQuery(mesh), SurfaceQuery(mesh.copy().apply_transform(M))
    x2 = x @ R.T + M[:3, 3]
    # only points whose closest point is on an edge or a vertex (not on the medial axis between two faces)
    _, _, _, _, feat = sq.closest_full(x)
    x, x2 = x[feat > 0], x2[feat > 0]
    assert len(x) >= 10
    sd, q, _, n_c = sq.signed_distance(x, return_closest=True, normals="contact")
    sd2, q2, _, n_c2 = sq2.signed_distance(x2, return_closest=True, normals="contact")
    _, _, _, n_f = sq.signed_distance(x, return_closest=True)
    _, _, _, n_f2 = sq2.signed_distance(x2, return_closest=True)
    np.testing.assert_allclose(sd2, sd, atol=1e-12)
    np.testing.assert_allclose(q2, q @ R.T + M[:3, 3], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n_c, axis=1), 1.0, atol=1e-12)
    swapped = int(np.sum(np.einsum("ij,ij->i", n_f @ R.T, n_f2) < 1 - 1e-6))
    return np.abs(n_c @ R.T - n_c2).max(), swapped, (sd, q, n_c)


def test_contact_normals_on_edges_and_vertices_move_with_the_mesh(rng):
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    x, fn = _edge_points(box, 45.0, 0.003, rng)
    corners = box.vertices * (1 + 0.05)  # near the vertices, outside
    pts = np.vstack([x, corners])
    worst, swaps = 0.0, 0
    for M in random_rigid(np.random.default_rng(1), size=8, scale=0.3):
        err, sw, (sd, q, n_c) = _check_moved_normals(box, pts, M)
        worst, swaps = max(worst, err), swaps + sw
    assert worst < 1e-9
    assert swaps > 0  # the face normals do swap under these motions: the test would catch the old normals
    # on an edge: the direction from the closest point, between the two faces' normals (here their bisector)
    n_e = n_c[: len(x)]
    np.testing.assert_allclose(n_e, (x - q[: len(x)]) / sd[: len(x), None], atol=1e-9)
    assert np.all(np.einsum("ij,ikj->ik", n_e, fn) > 0.5)


def test_contact_normals_inside_a_face_are_the_face_normals(rng):
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    sq = SurfaceQuery(box)
    x = np.array([[0.01, 0.005, 0.02], [0.01, 0.005, 0.01], [-0.045, 0.01, 0.0]])  # outside, inside, outside
    sd, _, face, n_c = sq.signed_distance(x, return_closest=True, normals="contact")
    np.testing.assert_array_equal(n_c, sq.face_normals[face])
    assert sd[1] < 0 < sd[0]
    # a point exactly on an edge: the normalised pseudo-normal (the bisector for a 90 deg edge)
    _, _, _, n_on = sq.signed_distance(np.array([[0.0, 0.025, 0.015]]), return_closest=True, normals="contact")
    np.testing.assert_allclose(n_on[0], [0.0, 1 / np.sqrt(2), 1 / np.sqrt(2)], atol=1e-12)


@pytest.fixture(scope="module")
def clamp(ycb_dir):
    from grasplib.mesh import load_mesh

    path = ycb_dir / CLAMP / "textured.obj"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return load_mesh(path, "m")[0]


def test_clamp_edge_normals_move_with_the_scan(clamp, rng):
    """The real case: points 1 mm off the clamp scan's sharp edges (> 60 deg), the benchmark's rigid motion."""
    x, _ = _edge_points(clamp, 60.0, 0.001, rng, n=400)
    M = random_rigid(np.random.default_rng(2026), scale=0.3)  # bench_realism's motion
    err, swaps, _ = _check_moved_normals(clamp, x, M)
    assert swaps > 0  # ties the motion breaks the other way: the old face normals jump there
    assert err < 1e-9


@pytest.mark.slow
def test_clamp_query_moved_with_up_keeps_candidates_and_q(lib17, clamp):
    """bench_realism's rigid-motion trial on the clamp, paper17 library: the same candidates, moved, with the
    same Q (before the contact normals it was 1.32 against 0 for the top-1, and the ranking changed)."""
    import index
    from grasplib.query import GraspQuery

    index.build(lib17, progress=False)
    M = random_rigid(np.random.default_rng(2026), scale=0.3)
    up = tuple(float(v) for v in M[:3, :3] @ np.asarray(DEFAULT.task_up, np.float64))
    a = GraspQuery(lib17, DEFAULT, task="hold", top=5).run(clamp, mass=0.202)
    b = GraspQuery(lib17, DEFAULT.replace(task_up=up), task="hold", top=5).run(clamp.copy().apply_transform(M),
                                                                                mass=0.202)
    assert a.candidates and any(c.Q > 0 for c in a.candidates)
    assert [c.grasp_id for c in b.candidates] == [c.grasp_id for c in a.candidates]
    for c1, c2 in zip(a.candidates, b.candidates):
        np.testing.assert_allclose(c2.wrist_pose, M @ c1.wrist_pose, atol=1e-6)
        assert c2.Q == pytest.approx(c1.Q, rel=1e-6, abs=1e-9)

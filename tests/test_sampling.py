"""Area-uniform oriented sampling."""
import numpy as np
import pytest
import trimesh

from grasplib.sampling import OrientedPoints, corner_normals, sample_oriented_points


def test_count_equals_density_times_area(rng):
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    pts = sample_oriented_points(box, 1e5, rng)
    assert len(pts) == round(1e5 * box.area)
    mask = box.face_normals[:, 2] > 0.5
    sub = sample_oriented_points(box, 1e5, rng, face_mask=mask)
    assert len(sub) == round(1e5 * box.area_faces[mask].sum())
    assert np.all(mask[sub.faces])
    assert np.allclose(sub.points[:, 2], 0.01)
    p, n, f = sub  # unpacks
    assert p.shape == n.shape == (len(sub), 3) and f.dtype == np.int64


def test_counts_per_face_proportional_to_area(rng):
    # faces of very different areas: a coarse cylinder with caps
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=12)
    n = 200_000
    pts = sample_oriented_points(mesh, n / mesh.area, rng, normals="face")
    counts = np.bincount(pts.faces, minlength=len(mesh.faces))
    expected = mesh.area_faces / mesh.area * len(pts)
    chi2 = ((counts - expected) ** 2 / expected).sum()
    dof = len(mesh.faces) - 1
    assert chi2 < dof + 6 * np.sqrt(2 * dof)


def test_uniform_within_a_triangle(rng):
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    pts = sample_oriented_points(tri, 40_000 / tri.area, rng).points
    assert np.all(pts[:, 0] >= 0) and np.all(pts[:, 1] >= 0) and np.all(pts.sum(1) <= 1 + 1e-12)
    # the four sub-triangles of the midpoint subdivision have equal area: equal counts
    x, y = pts[:, 0], pts[:, 1]
    cell = np.where(x > 0.5, 0, np.where(y > 0.5, 1, np.where(x + y < 0.5, 2, 3)))
    c = np.bincount(cell, minlength=4)
    assert np.all(np.abs(c - 10_000) < 5 * 87)  # sd ~ sqrt(n p (1-p)) = 87
    assert np.allclose(pts.mean(0), [1 / 3, 1 / 3, 0], atol=0.01)


@pytest.mark.parametrize("mode", ["face", "smooth", "auto"])
def test_sphere_normals_radial(rng, mode):
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    pts = sample_oriented_points(s, 2e5, rng, normals=mode)
    assert np.allclose(np.linalg.norm(pts.normals, axis=1), 1)
    radial = pts.points / np.linalg.norm(pts.points, axis=1, keepdims=True)
    err = np.degrees(np.arccos(np.clip((radial * pts.normals).sum(1), -1, 1)))
    if mode == "face":
        assert np.median(err) < 3
    else:
        assert np.median(err) < 0.2 and err.max() < 1.5


def test_smooth_normals_respect_sharp_edges(rng):
    # a capped cylinder: cap normals must stay axial, wall normals radial (raw vertex normals fail this)
    c = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64)
    pts = sample_oriented_points(c, 5e5, rng, normals="smooth")
    cap = np.abs(pts.points[:, 2]) > 0.05 - 1e-9
    assert np.allclose(np.abs(pts.normals[cap, 2]), 1, atol=1e-6)
    wall = ~cap
    radial = pts.points[wall, :2] / np.linalg.norm(pts.points[wall, :2], axis=1, keepdims=True)
    assert np.allclose(pts.normals[wall, :2], radial, atol=2e-3)
    assert np.allclose(pts.normals[wall, 2], 0, atol=1e-6)
    cn = corner_normals(c)
    assert cn.shape == (len(c.faces), 3, 3)
    assert corner_normals(c) is cn  # cached


def test_reproducible_and_empty(rng):
    box = trimesh.creation.box()
    a = sample_oriented_points(box, 100, np.random.default_rng(3))
    b = sample_oriented_points(box, 100, np.random.default_rng(3))
    assert np.array_equal(a.points, b.points)
    e = sample_oriented_points(box, 0.01, rng)
    assert isinstance(e, OrientedPoints) and len(e) == 0 and e.points.shape == (0, 3)
    with pytest.raises(ValueError):
        sample_oriented_points(box, 100, rng, normals="vertex")
    with pytest.raises(TypeError):
        sample_oriented_points(box, 100, 42)


def _meshes_with_every_patch_kind():
    """Curved walls with sharp rims, large planar facets, a lone face, a sliver, two separate parts."""
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    two = trimesh.util.concatenate([trimesh.creation.capsule(height=0.05, radius=0.01),
                                    trimesh.creation.box(extents=(0.02, 0.02, 0.02))])
    lone = trimesh.Trimesh(np.vstack([sphere.vertices, [[1.0, 1.0, 1.0], [1.01, 1.0, 1.0], [1.0, 1.01, 1.0]]]),
                           np.vstack([sphere.faces, [[len(sphere.vertices), len(sphere.vertices) + 1,
                                                      len(sphere.vertices) + 2]]]), process=False)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0.0], [0, 0, 1.0]]) * 0.05
    sliver = trimesh.Trimesh(v, [[0, 1, 2], [0, 1, 3], [0, 2, 4], [1, 2, 4], [0, 1, 4]], process=False)
    rng = np.random.default_rng(3)
    bumpy = trimesh.Trimesh(sphere.vertices * (1 + 0.2 * rng.random((len(sphere.vertices), 1))), sphere.faces,
                            process=False)
    return [cyl, sphere, box, two, lone, sliver, bumpy]


@pytest.mark.parametrize("k", range(7))
def test_corner_normals_equal_trimesh_smooth_shaded(k):
    # the array-built split mesh gives bit-identical normals to trimesh's own smooth_shaded mesh
    from grasplib.sampling import _smooth_shaded_corners

    mesh = _meshes_with_every_patch_kind()[k]
    ref = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=False)
    want = _smooth_shaded_corners(ref)
    fn = np.asarray(ref.face_normals)
    bad = np.linalg.norm(want, axis=2) < 0.5
    want[bad] = np.broadcast_to(fn[:, None, :], want.shape)[bad]
    got = corner_normals(mesh)
    assert got.shape == (len(mesh.faces), 3, 3)
    assert np.array_equal(got, want)

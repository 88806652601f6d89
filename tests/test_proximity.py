"""Exact closest points and signed distance (SurfaceQuery), approximate PointField."""
import numpy as np
import pytest
import trimesh

from grasplib.geometry import random_rotation
from grasplib.mesh import clean_mesh, load_mesh
from grasplib.proximity import PointField, SurfaceQuery, closest_point_on_triangles
from grasplib.sampling import sample_oriented_points


def _brute(mesh, x):
    """Brute force: the exact distance to every triangle, minimised."""
    T = mesh.triangles
    out = np.empty(len(x))
    for k, p in enumerate(x):
        q, _, _ = closest_point_on_triangles(np.broadcast_to(p, (len(T), 3)), T[:, 0], T[:, 1], T[:, 2])
        out[k] = np.linalg.norm(q - p, axis=1).min()
    return out


def test_point_triangle_regions():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    cases = [([0.2, 0.2, 1], [0.2, 0.2, 0], 0), ([-1, -1, 0], [0, 0, 0], 1), ([2, -0.5, 0], [1, 0, 0], 2),
             ([-0.1, 3, 0.5], [0, 1, 0], 3), ([0.5, -1, 0], [0.5, 0, 0], 4), ([1, 1, 0], [0.5, 0.5, 0], 5),
             ([-1, 0.5, 0], [0, 0.5, 0], 6)]
    for p, q_exp, feat in cases:
        q, bary, f = closest_point_on_triangles(np.array([p], float), a, b, c)
        assert np.allclose(q, [q_exp]) and f[0] == feat
        assert np.allclose(bary @ np.vstack([a, b, c]), q)


def test_closest_point_brute_force(rng):
    # an irregular mesh with very different face sizes
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=10)
    mesh = trimesh.Trimesh(mesh.vertices + rng.normal(size=mesh.vertices.shape) * 0.003, mesh.faces)
    sq = SurfaceQuery(mesh)
    x = rng.uniform(-0.15, 0.15, (300, 3))
    x[:100] = mesh.sample(100) + rng.normal(size=(100, 3)) * 0.002
    q, d, f, n = sq.closest(x)
    assert np.allclose(d, _brute(mesh, x), atol=1e-14)
    assert np.allclose(np.linalg.norm(q - x, axis=1), d)
    # the reported face holds the closest point
    T = mesh.triangles[f]
    q2, _, _ = closest_point_on_triangles(x, T[:, 0], T[:, 1], T[:, 2])
    assert np.allclose(q2, q)
    assert np.allclose(n, mesh.face_normals[f])


def test_signed_distance_closed_box(rng):
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    sq = SurfaceQuery(box)
    x = rng.uniform(-0.08, 0.08, (5000, 3))
    sd = sq.signed_distance(x)
    half = np.array([0.05, 0.03, 0.02])
    inside = np.all(np.abs(x) < half, axis=1)
    assert np.array_equal(sd < 0, inside)
    # analytic box distance
    qd = np.abs(x) - half
    exact = np.linalg.norm(np.maximum(qd, 0), axis=1) + np.minimum(qd.max(axis=1), 0)
    assert np.allclose(sd, exact, atol=1e-12)
    # points diagonally off corners and edges (vertex / edge pseudo-normals)
    corner = np.array([[0.06, 0.04, 0.03], [0.049, 0.029, 0.019], [0.06, 0.04, 0.0], [0.049, 0.029, 0.0]])
    s = sq.signed_distance(corner)
    assert s[0] > 0 and s[1] < 0 and s[2] > 0 and s[3] < 0


def test_signed_distance_open_cylinder_wall(rng):
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    walls = cyl.faces[np.abs(cyl.face_normals[:, 2]) < 0.5]
    mesh, rep = clean_mesh(cyl.vertices, walls)
    assert not rep.watertight
    sq = SurfaceQuery(mesh)
    ang = rng.uniform(0, 2 * np.pi, 2000)
    z = rng.uniform(-0.045, 0.045, 2000)
    r = rng.uniform(0.026, 0.034, 2000)
    x = np.stack([r * np.cos(ang), r * np.sin(ang), z], 1)
    sd = sq.signed_distance(x)
    ring = 0.03 * np.cos(np.pi / 48)  # the polygon's inradius: the wall lies between it and 0.03
    clear = (r < ring - 1e-4) | (r > 0.03 + 1e-4)
    assert np.array_equal((sd > 0)[clear], (r > 0.03)[clear])


def test_rigid_invariance_and_seams(rng):
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    R = random_rotation(rng)
    t = rng.standard_normal(3) * 0.1
    m2 = trimesh.Trimesh(m.vertices @ R.T + t, m.faces, process=False)
    x = rng.uniform(-0.06, 0.06, (2000, 3))
    sd1 = SurfaceQuery(m).signed_distance(x)
    sd2 = SurfaceQuery(m2).signed_distance(x @ R.T + t)
    assert np.allclose(sd1, sd2, atol=1e-12)
    # a fully unmerged copy (every face its own vertices) gives the same signs: topology is merged
    v = m.vertices[m.faces].reshape(-1, 3)
    split = trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)
    assert np.allclose(SurfaceQuery(split).signed_distance(x), sd1, atol=1e-12)
    inside_sure = np.linalg.norm(x, axis=1) < 0.035
    outside_sure = np.linalg.norm(x, axis=1) > 0.0401
    assert np.all(sd1[inside_sure] < 0) and np.all(sd1[outside_sure] > 0)


def test_return_closest_and_validation():
    box = trimesh.creation.box()
    sq = SurfaceQuery(box)
    sd, q, f, n = sq.signed_distance(np.array([[0.0, 0, 2.0]]), return_closest=True)
    assert np.isclose(sd[0], 1.5) and np.allclose(q, [[0, 0, 0.5]]) and np.allclose(n, [[0, 0, 1]])
    assert sq.signed_distance(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ValueError):
        sq.closest(np.zeros((3, 2)))


def test_point_field_approximates(rng):
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    pts = sample_oriented_points(s, 1e6, rng)
    pf = PointField(pts.points, pts.normals)
    x = rng.normal(size=(2000, 3))
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * rng.uniform(0.04, 0.06, (2000, 1))
    sd = pf.signed_distance(x)
    exact = SurfaceQuery(s).signed_distance(x)
    assert np.percentile(np.abs(sd - exact), 95) < 5e-4
    d, i = pf.nearest(x[:5])
    assert np.allclose(d, np.linalg.norm(pts.points[i] - x[:5], axis=1))
    d, i = pf.nearest(np.array([[1.0, 0, 0]]), distance_upper_bound=0.01)
    assert np.isinf(d[0]) and i[0] == len(pf)
    assert np.isinf(pf.signed_distance(np.array([[1.0, 0, 0]]), distance_upper_bound=0.01)[0])


def test_ycb_scan_brute_force(ycb_dir, rng):
    m, _ = load_mesh(ycb_dir / "011_banana" / "textured.obj")
    sq = SurfaceQuery(m)
    x = m.sample(40) + rng.normal(size=(40, 3)) * 0.005
    x = np.vstack([x, m.bounds[0] + rng.random((20, 3)) * (m.bounds[1] - m.bounds[0])])
    assert np.allclose(sq.closest(x)[1], _brute(m, x), atol=1e-14)
    if m.is_watertight:
        assert np.array_equal(sq.signed_distance(x) < 0, m.contains(x))


def test_voxel_field(rng):
    from grasplib.proximity import VoxelField

    R = 0.04
    s = trimesh.creation.icosphere(subdivisions=4, radius=R)
    pts = sample_oriented_points(s, 1e6, rng)
    vf = VoxelField(pts.points, pts.normals, cell=0.002, band=0.01)
    # in the band: close to the exact signed distance, sign right away from the surface
    x = rng.normal(size=(3000, 3))
    r = rng.uniform(R - 0.008, R + 0.008, (3000, 1))
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * r
    sd = vf.signed_distance(x)
    exact = SurfaceQuery(s).signed_distance(x)
    assert np.percentile(np.abs(sd - exact), 95) < 3e-4
    clear = np.abs(exact) > 0.002
    assert np.array_equal(sd[clear] < 0, exact[clear] < 0)
    # deep inside: -band; far outside and off the grid: +inf; shapes kept
    deep = vf.signed_distance(np.array([[0.0, 0, 0], [0.5, 0, 0]]))
    assert deep[0] == -0.01 and np.isinf(deep[1]) and deep[1] > 0
    assert vf.signed_distance(x.reshape(30, 100, 3)).shape == (30, 100)
    # an open hemisphere encloses nothing: its centre is "far outside"
    up = pts.points[:, 2] > 0
    vf_open = VoxelField(pts.points[up], pts.normals[up], cell=0.002, band=0.01)
    assert np.isinf(vf_open.signed_distance(np.array([[0.0, 0, 0.0]]))[0])
    with pytest.raises(ValueError):
        VoxelField(pts.points, pts.normals, cell=1e-5)


def test_point_field_sorted_batches_match_brute(rng):
    from scipy.spatial import cKDTree

    p = rng.uniform(-0.05, 0.05, (3000, 3))
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pf = PointField(p, n)
    x = rng.uniform(-0.07, 0.07, (25_000, 3))  # above Params.field_sort_above: takes the sorted path
    d, i = pf.nearest(x.reshape(5, 5000, 3), distance_upper_bound=0.004)
    d0, i0 = cKDTree(p).query(x, distance_upper_bound=0.004)
    assert d.shape == (5, 5000)
    assert np.array_equal(i.ravel(), i0) and np.allclose(d.ravel(), d0)
    ok = i0 < len(p)
    sd = pf.signed_distance(x, distance_upper_bound=0.004)
    assert np.allclose(sd[ok], np.einsum("ij,ij->i", x[ok] - p[i0[ok]], n[i0[ok]])) and np.all(np.isinf(sd[~ok]))


def test_signed_distance_clip_and_side(rng):
    # a finely triangulated closed box (small faces, so far points can be certified), and an open shell
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04)).subdivide_to_size(0.004)
    sq = SurfaceQuery(box)
    x = rng.uniform(-0.1, 0.1, (4000, 3))
    exact = sq.signed_distance(x)
    for clip in (0.003, 0.01):
        c = sq.signed_distance(x, clip=clip)
        assert np.allclose(c, np.clip(exact, -clip, clip), atol=1e-12)
    sd, q, f, n = sq.signed_distance(x, return_closest=True, clip=0.003)
    far = f < 0
    assert far.any() and np.all(np.isnan(q[far])) and np.all(np.abs(sd[far]) == 0.003)
    assert np.allclose(q[~far], sq.closest(x[~far])[0])
    side = sq.side(x)
    known = side != 0
    assert known.mean() > 0.5
    assert np.array_equal(side[known] < 0, exact[known] < 0)
    assert sq.side(np.array([[5.0, 0, 0]]))[0] == 1
    # an open shell encloses nothing: far points are all "outside"
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    walls = trimesh.Trimesh(cyl.vertices, cyl.faces[np.abs(cyl.face_normals[:, 2]) < 0.5]).subdivide_to_size(0.005)
    assert SurfaceQuery(walls).side(np.array([[0.0, 0, 0]]))[0] == 1
    assert SurfaceQuery(cyl.subdivide_to_size(0.005)).side(np.array([[0.0, 0, 0]]))[0] == -1


def test_row_ids_match_numpy_unique(rng):
    from grasplib.proximity import _row_ids

    for k in (1, 2, 3):
        a = rng.integers(-5, 5, size=(500, k))
        assert np.array_equal(_row_ids(a), np.unique(a, axis=0, return_inverse=True)[1].reshape(-1))
    assert len(_row_ids(np.zeros((0, 3), np.int64))) == 0


def _old_pseudo_normals(sq):
    """The np.unique(axis=0) path that SurfaceQuery._pseudo_normals replaced (reference for the test)."""
    _, vid = np.unique(np.round(sq.vertices / 1e-9).astype(np.int64), axis=0, return_inverse=True)
    fv = vid.reshape(-1)[sq.faces]
    ed = np.stack([fv[:, [0, 1]], fv[:, [1, 2]], fv[:, [2, 0]]], axis=1).reshape(-1, 2)
    ed.sort(axis=1)
    _, eid = np.unique(ed, axis=0, return_inverse=True)
    return fv, eid.reshape(-1, 3)


def test_pseudo_normal_topology_matches_unique_path(rng):
    # a textured-style mesh: duplicated seam vertices, shuffled faces
    mesh = trimesh.creation.icosphere(subdivisions=2)
    v = np.vstack([mesh.vertices, mesh.vertices[:20]])
    f = mesh.faces.copy()
    dup = np.isin(f, np.arange(20)) & (rng.random(f.shape) < 0.5)
    f[dup] += len(mesh.vertices)
    f = f[rng.permutation(len(f))]
    sq = SurfaceQuery(trimesh.Trimesh(v, f, process=False))
    fv, eid = _old_pseudo_normals(sq)
    assert np.array_equal(sq._face_vid, fv)
    assert np.array_equal(sq._face_eid, eid)


def test_signed_distance_near_matches_exact_within_reach(rng):
    # a closed torus-like mesh (capsule): inside, near and far points
    mesh = trimesh.creation.capsule(height=0.08, radius=0.02, count=[12, 12])
    sq = SurfaceQuery(mesh)
    x = rng.uniform(-0.12, 0.12, (600, 3))
    x[:200] = mesh.sample(200) + rng.normal(size=(200, 3)) * 0.004
    reach = 0.005
    for normals in ("face", "contact"):
        ref = sq.signed_distance(x, return_closest=True, normals=normals)
        got = sq.signed_distance_near(x, reach, return_closest=True, normals=normals)
        skipped = np.isinf(got[0])
        # only points outside and farther than reach are skipped, and many far ones are
        assert np.all(ref[0][skipped] > reach) and skipped.sum() > 200
        kept = ~skipped
        for r, g in zip(ref, got):
            assert np.array_equal(r[kept], g[kept])  # bit-identical where measured
        assert np.all(np.isnan(got[1][skipped])) and np.all(got[2][skipped] == -1)
        # every point inside or within reach is measured
        assert not np.any(skipped & (ref[0] <= reach))
    sd = sq.signed_distance_near(x, reach)
    assert np.array_equal(sd[np.isfinite(sd)], sq.signed_distance(x)[np.isfinite(sd)])

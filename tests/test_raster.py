"""The z-buffer rasteriser: equal to a brute-force per-pixel test, occlusion right, robust to odd input."""
from __future__ import annotations

import numpy as np
import trimesh

from grasplib.raster import orthographic, rasterize


def brute_force(xy, depth, width, height):
    yy, xx = np.mgrid[0:height, 0:width]
    cx, cy = xx + 0.5, yy + 0.5
    best = np.full((height, width), np.inf)
    tid = np.full((height, width), -1)
    for i, ((x0, y0), (x1, y1), (x2, y2)) in enumerate(xy):
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if abs(area) < 1e-12:
            continue
        w0 = ((x2 - x1) * (cy - y1) - (y2 - y1) * (cx - x1)) / area
        w1 = ((x0 - x2) * (cy - y2) - (y0 - y2) * (cx - x2)) / area
        w2 = 1 - w0 - w1
        z = w0 * depth[i, 0] + w1 * depth[i, 1] + w2 * depth[i, 2]
        m = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (z < best)
        best[m] = z[m]
        tid[m] = i
    return best, tid


def test_equals_brute_force(rng):
    xy = rng.uniform(-10, 70, (300, 3, 2))  # many triangles partly off-screen, both windings
    depth = rng.uniform(0, 1, (300, 3))
    z, tid = rasterize(xy, depth, 64, 48)
    z_ref, tid_ref = brute_force(xy, depth, 64, 48)
    assert np.array_equal(tid, tid_ref)
    hit = np.isfinite(z_ref)
    assert np.array_equal(np.isfinite(z), hit)
    np.testing.assert_allclose(z[hit], z_ref[hit], atol=1e-12)


def test_inner_box_is_hidden_by_outer_box():
    outer = trimesh.creation.box((0.1, 0.1, 0.1))
    inner = trimesh.creation.box((0.04, 0.04, 0.04))
    tris = np.concatenate([outer.vertices[outer.faces], inner.vertices[inner.faces]])
    xy, depth = orthographic(tris, np.array([0.3, -0.9, 0.3]) / np.linalg.norm([0.3, -0.9, 0.3]),
                             np.zeros(3), 0.12, 80)
    _, tid = rasterize(xy, depth, 80, 80)
    assert (tid >= 0).sum() > 0.2 * 80 * 80
    assert not np.any(tid >= len(outer.faces))  # no pixel shows the inner box


def test_degenerate_and_non_finite_triangles_are_skipped():
    xy = np.array([[[1, 1], [5, 5], [9, 9]],            # zero area
                   [[np.nan, 1], [5, 5], [1, 9]],       # NaN corner
                   [[1e300, 1], [-1e300, 5], [1, 9]],   # finite but absurd: clipped, no overflow
                   [[0, 0], [10, 0], [0, 10]]], float)
    depth = np.zeros((4, 3))
    z, tid = rasterize(xy, depth, 12, 12)
    assert set(np.unique(tid)) <= {-1, 2, 3}
    assert (tid == 3).sum() > 30

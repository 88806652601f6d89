"""A small z-buffer rasteriser in numpy: triangles in, depth and triangle-id images out.

Why not matplotlib's 3-D axes: they sort whole polygons by depth (wrong where a finger passes into an
object, the very thing a grasp picture must show) and took ~0.6 s a picture, most of a query's wall time.
Here every pixel keeps its nearest triangle, vectorised over all the pixels of the triangles' bounding
boxes at once, so a two-view grasp picture takes a fraction of a second.

Screen convention: pixel (x, y) has its centre at (x + 0.5, y + 0.5); y grows downward; smaller depth is
nearer the camera.
"""
from __future__ import annotations

import numpy as np

__all__ = ["rasterize", "orthographic"]

#: samples (bounding-box pixels of whole triangles) evaluated per vectorised chunk: bounds memory (~150 MB)
_CHUNK_SAMPLES = 2_000_000


def orthographic(points, eye, centre, half_extent: float, size: int):
    """Project points with an orthographic camera looking along ``-eye`` at ``centre``.

    Parameters
    ----------
    points : (..., 3) metres
    eye : (3,) unit vector from the scene toward the camera
    centre : (3,) metres, drawn at the middle of the image
    half_extent : metres from the centre to the image border
    size : image width and height in pixels

    Returns
    -------
    xy : (..., 2) pixel coordinates (x right, y down)
    depth : (...,) metres along the viewing direction (smaller is nearer)
    """
    eye = np.asarray(eye, np.float64)
    up_world = np.array([0.0, 0.0, 1.0])
    right = np.cross(up_world, eye)
    if np.linalg.norm(right) < 1e-6:  # looking straight down or up: any horizontal right vector
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(eye, right)
    d = np.asarray(points, np.float64) - np.asarray(centre, np.float64)
    scale = 0.5 * size / half_extent
    xy = np.stack([0.5 * size + (d @ right) * scale, 0.5 * size - (d @ up) * scale], axis=-1)
    return xy, -(d @ eye)


def rasterize(xy, depth, width: int, height: int):
    """Nearest-triangle images of screen-space triangles.

    Parameters
    ----------
    xy : (n, 3, 2) float, triangle corners in pixels
    depth : (n, 3) float, corner depths (smaller is nearer)
    width, height : image size in pixels

    Returns
    -------
    zbuf : (height, width) float, depth of the nearest triangle (``inf`` where none)
    tid : (height, width) int64, index of the nearest triangle (-1 where none)
    """
    xy = np.asarray(xy, np.float64)
    depth = np.asarray(depth, np.float64)
    zbuf = np.full(height * width, np.inf)
    tid = np.full(height * width, -1, np.int64)
    if len(xy) == 0:
        return zbuf.reshape(height, width), tid.reshape(height, width)
    finite = np.all(np.isfinite(xy), axis=(1, 2)) & np.all(np.isfinite(depth), axis=1)
    xy = np.where(finite[:, None, None], xy, 0.0)  # non-finite triangles are dropped below, quietly
    v0, v1, v2 = xy[:, 0], xy[:, 1], xy[:, 2]
    area = (v1[:, 0] - v0[:, 0]) * (v2[:, 1] - v0[:, 1]) - (v1[:, 1] - v0[:, 1]) * (v2[:, 0] - v0[:, 0])
    # clip before the integer cast so that far off-screen (but finite) corners cannot overflow it
    limit = [width + 1.0, height + 1.0]
    lo = np.maximum(np.floor(np.clip(xy.min(axis=1), -1.0, limit) - 0.5).astype(np.int64), 0)
    hi = np.minimum(np.ceil(np.clip(xy.max(axis=1), -1.0, limit) - 0.5).astype(np.int64), [width - 1, height - 1])
    ok = finite & (np.abs(area) > 1e-12) & np.all(hi >= lo, axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return zbuf.reshape(height, width), tid.reshape(height, width)
    # barycentric weights and depth are affine in the pixel centre: w = a x + b y + c, one FMA pair a sample
    inv = 1.0 / area[idx]
    p0, p1, p2 = v0[idx], v1[idx], v2[idx]
    a0, b0 = -(p2[:, 1] - p1[:, 1]) * inv, (p2[:, 0] - p1[:, 0]) * inv
    c0 = -(a0 * p1[:, 0] + b0 * p1[:, 1])
    a1, b1 = -(p0[:, 1] - p2[:, 1]) * inv, (p0[:, 0] - p2[:, 0]) * inv
    c1 = -(a1 * p2[:, 0] + b1 * p2[:, 1])
    z0, z1, z2 = depth[idx, 0] - depth[idx, 2], depth[idx, 1] - depth[idx, 2], depth[idx, 2]
    az, bz, cz = a0 * z0 + a1 * z1, b0 * z0 + b1 * z1, c0 * z0 + c1 * z1 + z2
    lox, loy = lo[idx, 0], lo[idx, 1]
    hix = hi[idx, 0]
    rows = hi[idx, 1] - loy + 1
    # scanlines: on the row through pixel centres y + 0.5 each weight is affine in x, so the inside pixels
    # form one span [x_left, x_right] per (triangle, row); only those pixels are generated
    r_tri = np.repeat(np.arange(len(idx)), rows)
    y = loy[r_tri] + (np.arange(len(r_tri)) - np.repeat(np.cumsum(rows) - rows, rows))
    cy = y + 0.5
    x_left = lox[r_tri].astype(np.float64)
    x_right = hix[r_tri].astype(np.float64)
    for a, b, c in ((a0, b0, c0), (a1, b1, c1), (-(a0 + a1), -(b0 + b1), 1.0 - c0 - c1)):
        aa = a[r_tri]
        rest = b[r_tri] * cy + (c[r_tri] if np.ndim(c) else c)  # weight = aa * x_centre + rest >= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -rest / aa - 0.5  # in pixel-index units (centre = index + 0.5)
        pos, neg = aa > 0, aa < 0
        x_left = np.where(pos, np.maximum(x_left, np.ceil(bound - 1e-9)), x_left)
        x_right = np.where(neg, np.minimum(x_right, np.floor(bound + 1e-9)), x_right)
        x_right = np.where((aa == 0) & (rest < 0), -1.0, x_right)  # parallel edge, row outside
    span = np.maximum(x_right - x_left + 1, 0).astype(np.int64)
    keep = span > 0
    r_tri, y, x_left, span = r_tri[keep], y[keep], x_left[keep].astype(np.int64), span[keep]
    ends = np.cumsum(span)
    starts = ends - span
    first = 0
    while first < len(span):
        # a chunk of whole spans holding about _CHUNK_SAMPLES pixels (at least one span)
        last = max(first + 1, int(np.searchsorted(ends, starts[first] + _CHUNK_SAMPLES, "right")))
        k_span = np.repeat(np.arange(first, last), span[first:last])
        px = x_left[k_span] + (np.arange(starts[first], ends[last - 1]) - starts[k_span])
        py = y[k_span]
        k_in = r_tri[k_span]
        z = az[k_in] * (px + 0.5) + bz[k_in] * (py + 0.5) + cz[k_in]
        pix = py * width + px
        t = idx[k_in]
        np.minimum.at(zbuf, pix, z)
        won = z <= zbuf[pix]  # the nearest sample at its pixel (a tie keeps any one of them)
        tid[pix[won]] = t[won]
        first = last
    return zbuf.reshape(height, width), tid.reshape(height, width)

"""What the validity checks need of an object, built once per surface and cached: the exact
:class:`~grasplib.proximity.SurfaceQuery`, its certain distance bounds, a dense deterministic grid of surface
points (for the object-inside-the-hand test), the centre of mass and the torque scale of the wrench space.
"""
from __future__ import annotations

import logging
import threading
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..proximity import DistanceBounds, SurfaceQuery

log = logging.getLogger(__name__)

__all__ = ["EvalSurface", "eval_surface", "surface_grid_points"]

_lock = threading.Lock()
_surfaces: weakref.WeakKeyDictionary[SurfaceQuery, dict] = weakref.WeakKeyDictionary()


def surface_grid_points(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic points covering a triangle mesh: every surface point is within about ``spacing`` of one.

    A face whose every point is within ``spacing`` of its centroid contributes its centroid (the scans'
    faces, 1-2 mm). A larger face gets a lattice of rows parallel to its longest edge, rows and points on a
    row ``spacing·√2`` apart at most, row ends on the edges (so points per face grow with area and perimeter,
    not with the square of its length: long thin faces stay cheap). Every vertex is added too (corners and
    rims are where a wall pokes into a hand). Depends only on the geometry, not on the frame.

    Returns
    -------
    points : (n, 3) metres
    face : (n,) int64 face of each point (-1 for the vertices)
    """
    tris = vertices[faces]
    centroids = tris.mean(axis=1)
    radius = np.linalg.norm(tris - centroids[:, None, :], axis=2).max(axis=1)
    tol = 1e-9  # relative: the same points for the same geometry in any frame (round-off of a rotation)
    small = radius <= spacing * (1 + tol)
    pts, owner = [centroids[small], vertices], [np.flatnonzero(small), np.full(len(vertices), -1)]
    step = spacing * np.sqrt(2.0)
    for f in np.flatnonzero(~small):
        t = tris[f]
        edge = np.linalg.norm(t[[1, 2, 0]] - t, axis=1)
        i = int(np.flatnonzero(edge >= edge.max() * (1 - tol))[0])  # first longest: ties stay ties
        A, B, C = t[i], t[(i + 1) % 3], t[(i + 2) % 3]
        L = edge[i]
        u = (B - A) / L
        cx = float((C - A) @ u)
        w = C - A - cx * u
        H = float(np.linalg.norm(w))
        if H <= 0:
            continue
        v = w / H
        K = max(1, int(np.ceil(H / step - tol)))
        y = H * np.arange(K + 1) / K
        x0 = y / H * cx
        x1 = L + y / H * (cx - L)
        n = np.ceil((x1 - x0) / step - tol).astype(np.int64) + 1
        row = np.repeat(np.arange(K + 1), n)
        k = np.concatenate([np.arange(m) for m in n])
        frac = np.where(n[row] > 1, k / np.maximum(n[row] - 1, 1), 0.5)
        x = x0[row] + frac * (x1 - x0)[row]
        pts.append(A + x[:, None] * u + y[row][:, None] * v)
        owner.append(np.full(len(x), f))
    return np.concatenate(pts), np.concatenate(owner).astype(np.int64)


@dataclass(frozen=True, eq=False)
class EvalSurface:
    """An object prepared for the checks (see :func:`eval_surface`)."""

    surface: SurfaceQuery
    bounds: DistanceBounds
    grid: np.ndarray  #: (n, 3) surface points, metres, every surface point within ``spacing`` of one
    grid_normal: np.ndarray  #: (n, 3) outward unit face normal of each grid point (NaN at the vertices)
    grid_tree: cKDTree
    spacing: float  #: m
    com: np.ndarray  #: (3,) centre of mass (volume centroid if closed, else area centroid), metres
    torque_scale: float  #: m, largest distance from the centre of mass to a vertex (wrench torque divisor)


def eval_surface(surface, spacing: float) -> EvalSurface:
    """The cached :class:`EvalSurface` of a SurfaceQuery (or a trimesh, wrapped in a new SurfaceQuery:
    pass the SurfaceQuery to reuse the cache across calls)."""
    from ..mesh import centre_of_mass

    if isinstance(surface, EvalSurface):
        return surface
    if not isinstance(surface, SurfaceQuery):
        surface = SurfaceQuery(surface)
    key = float(spacing)
    with _lock:
        per = _surfaces.get(surface)
        if per is not None and key in per:
            return per[key]
    bounds = DistanceBounds(surface)
    # the grid in the canonical face order (grasplib.query.shape.canonical_order): the checks pick contact
    # representatives by order among ties, so the same surface listed in another face order (the query checks
    # its canonically ordered copy, `grasplib evaluate` the file as loaded) must give the same grid
    from ..query.shape import canonical_order

    order = canonical_order(surface.vertices, surface.faces)
    grid, face = surface_grid_points(surface.vertices, surface.faces[order], key)
    face = np.where(face >= 0, order[np.maximum(face, 0)], -1)
    normal = np.full(grid.shape, np.nan)
    normal[face >= 0] = surface.face_normals[face[face >= 0]]
    com = np.asarray(centre_of_mass(surface.mesh), np.float64)
    scale = float(np.linalg.norm(surface.vertices - com, axis=1).max())
    es = EvalSurface(surface, bounds, grid, normal, cKDTree(grid), key, com, max(scale, 1e-6))
    log.debug("eval surface: %d grid points at %.1f mm", len(grid), key * 1e3)
    with _lock:
        _surfaces.setdefault(surface, {})[key] = es
    return es

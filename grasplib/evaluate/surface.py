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
    big = np.flatnonzero(~small)
    if len(big):
        p, f = _face_lattices(tris[big], step, tol)
        pts.append(p)
        owner.append(big[f])
    return np.concatenate(pts), np.concatenate(owner).astype(np.int64)


def _face_lattices(tris: np.ndarray, step: float, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The lattice points of :func:`surface_grid_points`'s large faces, all faces at once.

    ``tris`` (B, 3, 3); returns (points (n, 3), index (n,) into ``tris``), face by face, row by row, in the
    order a loop over the faces makes them and with the same floating-point operations (the two dot products
    per face are taken one face at a time, as the 1-D products the loop took, so that the points are the
    same to the bit).
    """
    B = len(tris)
    edge = np.linalg.norm(tris[:, [1, 2, 0]] - tris, axis=2)  # (B, 3)
    i = np.argmax(edge >= edge.max(axis=1, keepdims=True) * (1 - tol), axis=1)  # first longest: ties stay ties
    r = np.arange(B)
    A, Bv, C = tris[r, i], tris[r, (i + 1) % 3], tris[r, (i + 2) % 3]
    L = edge[r, i]
    u = (Bv - A) / L[:, None]
    CA = C - A
    cx = np.array([float(CA[j] @ u[j]) for j in range(B)])
    w = CA - cx[:, None] * u
    H = np.array([float(np.linalg.norm(w[j])) for j in range(B)])
    ok = H > 0
    if not ok.all():
        A, u, w, L, cx, H, r = A[ok], u[ok], w[ok], L[ok], cx[ok], H[ok], r[ok]
    v = w / H[:, None]
    K = np.maximum(1, np.ceil(H / step - tol).astype(np.int64))
    # rows j = 0..K of each face: y = H j / K, from x0 to x1 along u
    face_of_row = np.repeat(np.arange(len(K)), K + 1)
    j = np.arange(len(face_of_row)) - np.repeat(np.cumsum(K + 1) - (K + 1), K + 1)
    Hr, Kr, cxr, Lr = H[face_of_row], K[face_of_row], cx[face_of_row], L[face_of_row]
    y = Hr * j / Kr
    x0 = y / Hr * cxr
    x1 = Lr + y / Hr * (cxr - Lr)
    n = np.ceil((x1 - x0) / step - tol).astype(np.int64) + 1
    row = np.repeat(np.arange(len(n)), n)
    k = np.arange(len(row)) - np.repeat(np.cumsum(n) - n, n)
    nr = n[row]
    frac = np.where(nr > 1, k / np.maximum(nr - 1, 1), 0.5)
    x = x0[row] + frac * (x1 - x0)[row]
    fr = face_of_row[row]
    points = A[fr] + x[:, None] * u[fr] + y[row][:, None] * v[fr]
    return points, r[fr]


class GridCells:
    """The grid points binned into cubes, for :func:`~.penetration.grid_skin_distance` (built once per
    :class:`EvalSurface`): ``order`` lists the point indices cube by cube, cube ``f`` (flat C-order index into
    ``dims``) holding ``order[start[f]:start[f + 1]]``."""

    def __init__(self, grid: np.ndarray, spacing: float):
        lo, hi = grid.min(axis=0), grid.max(axis=0)
        # a few grid spacings a cube (the speed is flat there; any edge gives the same results), coarser only
        # to keep the dense table of cube starts at most ~2 M entries for a large object
        self.h = max(2.0 * spacing, float((hi - lo).max()) / 128.0, 1e-6)
        self.lo = lo
        c = np.floor((grid - lo) / self.h).astype(np.int64)
        self.dims = c.max(axis=0) + 1
        flat = (c[:, 0] * self.dims[1] + c[:, 1]) * self.dims[2] + c[:, 2]
        self.order = np.argsort(flat, kind="stable")
        self.start = np.r_[0, np.cumsum(np.bincount(flat, minlength=int(np.prod(self.dims))))]


@dataclass(frozen=True, eq=False)
class EvalSurface:
    """An object prepared for the checks (see :func:`eval_surface`)."""

    surface: SurfaceQuery
    bounds: DistanceBounds
    grid: np.ndarray  #: (n, 3) surface points, metres, every surface point within ``spacing`` of one
    grid_normal: np.ndarray  #: (n, 3) outward unit face normal of each grid point (NaN at the vertices)
    cells: GridCells  #: the grid points binned into cubes
    spacing: float  #: m
    com: np.ndarray  #: (3,) centre of mass (volume centroid if closed, else area centroid), metres
    torque_scale: float  #: m, largest distance from the centre of mass to a vertex (wrench torque divisor)


def eval_surface(surface, spacing: float) -> EvalSurface:
    """The cached :class:`EvalSurface` of an object: grid points, bounds and centre of mass.

    Parameters
    ----------
    surface : SurfaceQuery or trimesh.Trimesh or EvalSurface
        The object, metres (pass the SurfaceQuery to reuse the cache across calls; a trimesh is wrapped in a
        new one; an EvalSurface is returned as it is).
    spacing : float
        Covering radius of the surface grid points, metres (``Params.eval_surface_spacing``).

    Returns
    -------
    EvalSurface
        Shared between callers (cached per surface and spacing): do not modify it.
    """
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
    bounds = DistanceBounds.of(surface)  # the query's pruning built them already for its surface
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
    es = EvalSurface(surface, bounds, grid, normal, GridCells(grid, key), key, com, max(scale, 1e-6))
    log.debug("eval surface: %d grid points at %.1f mm", len(grid), key * 1e3)
    with _lock:
        _surfaces.setdefault(surface, {})[key] = es
    return es

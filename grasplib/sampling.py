"""Area-uniform oriented point samples on a mesh or a region of it (paper §1, Osada et al.).

Each point is drawn by choosing a face with probability proportional to its area, then a uniform point in
the face with the square-root trick ``(1-√r1)·A + √r1(1-r2)·B + √r1·r2·C``.

Normals (register A1), chosen by ``normals=``:

- ``"face"``: the normal of the face the point lies on (outward for a consistently wound mesh);
- ``"smooth"``: barycentric interpolation of the vertex normals of trimesh's ``smooth_shaded`` mesh, which
  splits the mesh along edges sharper than 20°: curved surfaces get smooth normals, sharp edges keep face
  normals on each side. (Raw vertex normals are badly wrong next to sharp edges; see building-blocks.md.)
- ``"auto"``: the same as ``"smooth"``.

Normals are unit length and point out of the object as the faces' winding says (``load_mesh`` flips a closed
mesh wound inside-out).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OrientedPoints", "sample_oriented_points", "corner_normals", "n_points"]

_CACHE_KEY = "grasplib_corner_normals"


@dataclass(frozen=True, eq=False)
class OrientedPoints:
    """Oriented surface samples; unpacks as ``points, normals, faces = pts``; ``len`` is the point count.

    Attributes
    ----------
    points : (n, 3) float64, metres
    normals : (n, 3) float64, unit, outward
    faces : (n,) int64, the face each point lies on
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray

    def __iter__(self):
        return iter((self.points, self.normals, self.faces))

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, idx) -> "OrientedPoints":
        return OrientedPoints(self.points[idx], self.normals[idx], self.faces[idx])


def n_points(area: float, density: float) -> int:
    """Number of samples for an area at a density: ``round(density * area)``.

    Parameters
    ----------
    area : float
        Surface area, m².
    density : float
        Samples per m².

    Returns
    -------
    int
        The sample count.
    """
    return int(round(float(density) * float(area)))


def corner_normals(mesh) -> np.ndarray:
    """Unit vertex normal at each corner of each face, as on trimesh's ``smooth_shaded`` mesh.

    ``smooth_shaded`` splits the mesh into patches (faces joined across edges flatter than 20°, large planar
    facets on their own) and takes angle-weighted vertex normals within each patch. Here the patches come
    from the same trimesh calls, and the split mesh is built with array operations instead of one submesh per
    patch (a scan has thousands of patches: ~5x faster); its vertex normals are computed by the same trimesh
    function on the same arrays, so the normals are bit-identical to ``smooth_shaded``'s (tested).

    Cached in the mesh's own cache, so it is recomputed only when the mesh changes.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh.

    Returns
    -------
    (f, 3, 3) float64
        Corner normals, ``[face, corner, xyz]``.
    """
    cache = getattr(mesh, "_cache", None)
    if cache is not None:
        try:
            hit = cache[_CACHE_KEY]
        except (KeyError, TypeError):
            hit = None
        if hit is not None:
            return hit
    comps = _smooth_patches(mesh)
    if comps is None:  # what smooth_shaded does in the corner cases (a plain copy, or nothing to split)
        out = _smooth_shaded_corners(mesh)
    else:
        out = _patch_corner_normals(mesh, comps)
    # a corner whose normal vanished (e.g. a needle vertex) falls back to its face's normal
    fn = np.asarray(mesh.face_normals, np.float64)
    bad = np.linalg.norm(out, axis=2) < 0.5
    if bad.any():
        out[bad] = np.broadcast_to(fn[:, None, :], out.shape)[bad]
    if cache is not None:
        try:
            cache[_CACHE_KEY] = out
        except TypeError:
            pass
    return out


def _smooth_shaded_corners(mesh) -> np.ndarray:
    """Corner normals through trimesh's ``smooth_shaded`` mesh itself (the reference of :func:`corner_normals`)."""
    smooth = mesh.smooth_shaded
    comps = smooth.metadata.get("original_components")
    vn = np.asarray(smooth.vertex_normals, np.float64)[np.asarray(smooth.faces)]
    out = np.empty_like(vn)
    if comps is None:  # smooth_shade returned a plain copy: faces in the original order
        out[:] = vn
    else:
        order = np.concatenate([np.asarray(c, np.int64).ravel() for c in comps])
        out[order] = vn
    return out


def _smooth_patches(mesh) -> list | None:
    """The face patches of ``trimesh.graph.smooth_shade(mesh)`` with its defaults (20°, facets over a tenth
    of the area), in its order; None where it would return a plain copy of the mesh."""
    from trimesh import graph

    if len(mesh.face_adjacency) == 0:
        return None
    adjacency = mesh.face_adjacency[mesh.face_adjacency_angles < np.radians(20)]
    areas = mesh.area_faces
    min_area = mesh.area / 10.0
    nodes = None
    facets = [f for f in mesh.facets if areas[f].sum() > min_area]
    if len(facets) > 0:
        mask = np.ones(len(mesh.faces), dtype=bool)
        mask[np.hstack(facets)] = False
        adjacency = adjacency[mask[adjacency].all(axis=1)]
        nodes = np.unique(adjacency)
    components = graph.connected_components(adjacency, min_len=2, nodes=nodes)
    if len(facets) > 0:
        components.extend(facets)
    if len(components) == 0:
        return None
    unique = np.unique(np.hstack(components))
    if len(unique) != len(mesh.faces):
        broke = np.setdiff1d(np.arange(len(mesh.faces)), unique)
        components.extend(broke.reshape((-1, 1)))
    return components


def _patch_corner_normals(mesh, components: list) -> np.ndarray:
    """Corner normals of the mesh split into ``components`` (the appended submesh ``smooth_shade`` builds:
    patches in order, each with its own copies of its vertices, numbered in sorted order), in the original
    face order."""
    from trimesh.geometry import weighted_vertex_normals

    comps = [np.asarray(c, np.int64).ravel() for c in components]
    order = np.concatenate(comps)
    patch = np.repeat(np.arange(len(comps), dtype=np.int64), [len(c) for c in comps])
    faces = np.asarray(mesh.faces, np.int64)[order]
    key = patch[:, None] * len(mesh.vertices) + faces
    uniq, inverse = np.unique(key.reshape(-1), return_inverse=True)
    split_faces = inverse.reshape(-1, 3)
    vn = weighted_vertex_normals(vertex_count=len(uniq), faces=split_faces,
                                 face_normals=np.asarray(mesh.face_normals, np.float64)[order],
                                 face_angles=np.asarray(mesh.face_angles, np.float64)[order])
    out = np.empty((len(order), 3, 3))
    out[order] = np.asarray(vn, np.float64)[split_faces]
    return out


def sample_oriented_points(mesh, density: float, rng: np.random.Generator, face_mask=None,
                           normals: str = "auto", n: int | None = None) -> OrientedPoints:
    """Area-uniform random oriented points on a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, metres
    density : points per m² (e.g. ``Params.point_density``)
    rng : numpy Generator
    face_mask : optional (f,) bool, sample only these faces (a region)
    normals : "face", "smooth" or "auto" (= "smooth"); see the module docstring
    n : optional exact number of points, overriding ``round(density * area)``

    Returns
    -------
    OrientedPoints with ``n = round(density * area of the selected faces)`` points (may be 0).
    """
    if normals not in ("face", "smooth", "auto"):
        raise ValueError(f"normals must be 'face', 'smooth' or 'auto', got {normals!r}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    tris = np.asarray(mesh.triangles, np.float64)
    areas = np.asarray(mesh.area_faces, np.float64)
    face_ids = np.arange(len(areas))
    if face_mask is not None:
        face_mask = np.asarray(face_mask, bool)
        if face_mask.shape != areas.shape:
            raise ValueError(f"face_mask has shape {face_mask.shape}, mesh has {len(areas)} faces")
        face_ids = face_ids[face_mask]
    sel_areas = areas[face_ids]
    total = float(sel_areas.sum())
    count = n_points(total, density) if n is None else int(n)
    if count <= 0 or total <= 0:
        return OrientedPoints(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))

    cum = np.cumsum(sel_areas)
    pick = np.searchsorted(cum, rng.random(count) * cum[-1], side="right")
    np.minimum(pick, len(cum) - 1, out=pick)  # guards the r == total round-off case
    faces = face_ids[pick]

    r = rng.random((count, 2))
    s1 = np.sqrt(r[:, 0])
    # barycentric weights (u, v, w) of corners A, B, C
    bary = np.empty((count, 3))
    bary[:, 0] = 1.0 - s1
    bary[:, 1] = s1 * (1.0 - r[:, 1])
    bary[:, 2] = s1 * r[:, 1]
    t = tris[faces]
    points = np.einsum("nk,nkj->nj", bary, t)

    if normals == "face":
        nrm = np.asarray(mesh.face_normals, np.float64)[faces]
    else:
        cn = corner_normals(mesh)[faces]
        nrm = np.einsum("nk,nkj->nj", bary, cn)
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        # opposite corner normals can cancel on a knife edge; use the face normal there
        weak = length[:, 0] < 1e-6
        if weak.any():
            nrm[weak] = np.asarray(mesh.face_normals, np.float64)[faces[weak]]
            length[weak] = 1.0
        nrm /= length
    return OrientedPoints(points, nrm, faces.astype(np.int64))

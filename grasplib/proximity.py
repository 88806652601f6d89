"""Closest points and signed distance on triangle meshes, exact (:class:`SurfaceQuery`) and fast
approximate (:class:`PointField`, and the even faster, coarser :class:`VoxelField`).

SurfaceQuery (exact)
--------------------
Closest point: each face is covered by "sites", the centroids of a uniform s×s subdivision of it, with s
chosen per face so that every point of a face lies within ``h`` (the median face radius) of one of its own
sites; a k-d tree holds the sites. For a query x, the exact distance ``u`` to the faces of its k nearest
sites is an upper bound; any other face is at least ``d_k − h`` away (``d_k``: the k-th site distance), so
the answer is certified when ``d_k − h >= u``. Otherwise every site within ``u + h`` is gathered by a ball
query: the faces they belong to include every face closer than ``u``. Point-triangle distances use
Ericson's Voronoi-region closest point, vectorised. The result is exact (equal to brute force).

Signed distance rule (works on open meshes): the sign of ``(x − q) · N`` where q is the closest point and N
the **angle-weighted pseudo-normal** of the closest *feature* (Bærentzen & Aanæs 2005): the face normal when q
is inside a face, the sum of the adjacent faces' normals when q is on an edge, the angle-weighted sum of the
incident faces' normals when q is at a vertex. For a closed, consistently wound mesh this is exactly the
inside/outside sign; on an open mesh it is the side of the nearest surface piece (e.g. inside vs outside an
open cylinder's wall). Topology is taken after merging coincident vertices, so texture seams do not matter.
Positive outside, negative inside; points exactly on the surface give 0.

PointField (approximate)
------------------------
A k-d tree over oriented samples (:mod:`grasplib.sampling`): nearest sample and ``(x − q) · n_q`` as a
signed distance. Error is of the order of the sample spacing (≈ 1/sqrt(density)) tangentially and much less
normally on smooth surfaces; use it in the query's hot loops, SurfaceQuery where exactness matters.
:class:`VoxelField` trades a little more accuracy (about a voxel, near thin walls) for one array gather per
point; see its docstring.
"""
from __future__ import annotations

import logging
import threading

import numpy as np
from scipy.spatial import cKDTree

from .params import DEFAULT

log = logging.getLogger(__name__)

#: guards :meth:`DistanceBounds.of` (the query builds bounds in a helper thread)
_bounds_lock = threading.Lock()
#: guards the lazy build of :meth:`SurfaceQuery.side`'s grid (threads of a query share the surface)
_side_lock = threading.Lock()

__all__ = ["SurfaceQuery", "PointField", "CompoundDistance", "closed_parts", "VoxelField", "DistanceBounds",
           "NearestSampleGrid", "closest_point_on_triangles"]

def _row_ids(a: np.ndarray) -> np.ndarray:
    """(n,) int64 id of each row of ``a`` (n, k) among its distinct rows, numbered in lexicographic order.

    Equal to ``np.unique(a, axis=0, return_inverse=True)[1]`` (a lexsort and one pass over neighbours, about
    twice as fast).
    """
    if len(a) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.empty(len(a), bool)
    new[0] = True
    np.any(s[1:] != s[:-1], axis=1, out=new[1:])
    ids = np.empty(len(a), np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def _dot(u, v):
    return np.einsum("ij,ij->i", u, v)


def closest_point_on_triangles(p, a, b, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact closest points on triangles (a, b, c) to points p, row by row.

    Parameters
    ----------
    p : (n, 3) ndarray
        Query points, metres.
    a : (n, 3) ndarray
        First corner of each point's triangle.
    b : (n, 3) ndarray
        Second corner.
    c : (n, 3) ndarray
        Third corner.

    Returns
    -------
    q : (n, 3) float64
        Closest points, metres.
    bary : (n, 3) float64
        Barycentric coordinates of q with respect to (a, b, c).
    feature : (n,) int8
        Where q lies: 0 face interior, 1/2/3 vertex a/b/c, 4/5/6 edge ab/bc/ca.
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    bp = p - b
    d3 = _dot(ab, bp)
    d4 = _dot(ac, bp)
    cp = p - c
    d5 = _dot(ab, cp)
    d6 = _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    n = len(p)
    feature = np.zeros(n, np.int8)
    v = np.zeros(n)  # weight of b
    w = np.zeros(n)  # weight of c
    todo = np.ones(n, bool)

    def take(cond, code):
        sel = todo & cond
        feature[sel] = code
        todo[sel] = False
        return sel

    with np.errstate(divide="ignore", invalid="ignore"):
        # Ericson's order of Voronoi-region tests: each assumes the earlier ones failed
        take((d1 <= 0) & (d2 <= 0), 1)
        s = take((d3 >= 0) & (d4 <= d3), 2)
        v[s] = 1.0
        s = take((vc <= 0) & (d1 >= 0) & (d3 <= 0), 4)
        v[s] = d1[s] / (d1[s] - d3[s])
        s = take((d6 >= 0) & (d5 <= d6), 3)
        w[s] = 1.0
        s = take((vb <= 0) & (d2 >= 0) & (d6 <= 0), 6)
        w[s] = d2[s] / (d2[s] - d6[s])
        s = take((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 5)
        t = (d4[s] - d3[s]) / ((d4[s] - d3[s]) + (d5[s] - d6[s]))
        v[s] = 1.0 - t
        w[s] = t
        s = todo
        denom = va[s] + vb[s] + vc[s]
        v[s] = vb[s] / denom
        w[s] = vc[s] / denom
    # degenerate triangles (zero denominators) only: fall back to the nearest corner
    bad = ~(np.isfinite(v) & np.isfinite(w))
    if bad.any():
        dd = np.stack([_dot(ap, ap), _dot(bp, bp), _dot(cp, cp)], 1)[bad]
        k = dd.argmin(1)
        v[bad] = k == 1
        w[bad] = k == 2
        feature[bad] = k + 1
    u = 1.0 - v - w
    q = a + v[:, None] * ab + w[:, None] * ac
    return q, np.stack([u, v, w], axis=1), feature


class SurfaceQuery:
    """Exact closest-point and signed-distance queries on a triangle mesh (closed or open).

    Parameters
    ----------
    mesh : trimesh.Trimesh (metres); only ``vertices`` and ``faces`` are used
    k : number of nearest sites tried first (a ball search follows where that does not certify)

    See the module docstring for the method and the sign rule.
    """

    def __init__(self, mesh, k: int = 16):
        v = np.asarray(mesh.vertices, np.float64)
        f = np.asarray(mesh.faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"SurfaceQuery needs a mesh with (n, 3) vertices and (f, 3) faces, "
                             f"got {v.shape}, {f.shape}")
        self.mesh = mesh
        self.vertices = v
        self.faces = f
        self.tris = v[f]  # (F, 3, 3)
        self._build_tree()
        self.k0 = max(1, min(int(k), len(self._site_face)))
        self._pseudo_normals()

    def _build_tree(self) -> None:
        """k-d tree over 'sites': centroids of a uniform s×s subdivision of each face, s chosen per face so
        that every point of a face is within ``h`` (the median face radius) of one of its own sites."""
        tris = self.tris
        centroids = tris.mean(axis=1)
        radius = np.linalg.norm(tris - centroids[:, None, :], axis=2).max(axis=1)
        h = float(np.median(radius))
        h = h if h > 0 else float(radius.max()) or 1.0
        s = np.maximum(1, np.ceil(radius / h - 1e-9)).astype(np.int64)
        # barycentric centroids of the s*s sub-triangles, grouped by s so it is vectorised per level
        sites, owner = [centroids[s == 1]], [np.nonzero(s == 1)[0]]
        for level in np.unique(s[s > 1]):
            ids = np.nonzero(s == level)[0]
            i, j = np.meshgrid(np.arange(level), np.arange(level), indexing="ij")
            keep = i + j <= level - 1
            up = np.stack([i[keep] + 1 / 3, j[keep] + 1 / 3], 1) / level  # upright sub-triangles
            keep2 = i + j <= level - 2
            down = np.stack([i[keep2] + 2 / 3, j[keep2] + 2 / 3], 1) / level  # inverted ones
            bc = np.concatenate([up, down])  # (s*s, 2) weights of corners b and c
            w = np.concatenate([1 - bc.sum(1, keepdims=True), bc], 1)  # (s*s, 3)
            sites.append(np.einsum("sk,fkj->fsj", w, tris[ids]).reshape(-1, 3))
            owner.append(np.repeat(ids, len(w)))
        self._sites = np.concatenate(sites)
        self._site_face = np.concatenate(owner)
        # a sub-triangle's radius is its face's radius / s
        rho = radius / s  # covering radius of each face by its sites
        self._site_rho = rho[self._site_face]
        self._h = float(rho.max())
        self._tree = cKDTree(self._sites)

    def _pseudo_normals(self) -> None:
        """Face, edge and vertex angle-weighted pseudo-normals over the merged topology."""
        tris = self.tris
        e0 = tris[:, 1] - tris[:, 0]
        e1 = tris[:, 2] - tris[:, 0]
        fn = np.cross(e0, e1)
        norm = np.linalg.norm(fn, axis=1, keepdims=True)
        fn = fn / np.where(norm > 0, norm, 1.0)
        self.face_normals = fn
        # topology on merged positions: seams in a textured mesh must not look like boundaries
        vid = _row_ids(np.round(self.vertices / 1e-9).astype(np.int64))
        fv = vid[self.faces]  # (F, 3) merged vertex ids
        nv = int(vid.max()) + 1
        # corner angles
        ang = np.empty((len(fv), 3))
        for k in range(3):
            u = tris[:, (k + 1) % 3] - tris[:, k]
            w = tris[:, (k + 2) % 3] - tris[:, k]
            ang[:, k] = np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), _dot(u, w))
        vn = np.zeros((nv, 3))
        for j in range(3):
            vn[:, j] = np.bincount(fv.ravel(), weights=(ang * fn[:, j:j + 1]).ravel(),
                                   minlength=nv)
        self._vertex_pn = vn  # unnormalised: only the sign of a dot product is used
        self._face_vid = fv
        # edges ab, bc, ca of each face -> unique edge ids
        ed = np.stack([fv[:, [0, 1]], fv[:, [1, 2]], fv[:, [2, 0]]], axis=1).reshape(-1, 2)
        ed.sort(axis=1)
        # ids < nv, so (a, b) -> a * nv + b is an order-preserving 1-D key: a 1-D unique (one sort) gives
        # the same ids as np.unique(axis=0), which sorts structured rows (~5x slower: ~28 against ~6 ms)
        _, eid = np.unique(ed[:, 0] * nv + ed[:, 1], return_inverse=True)
        eid = eid.reshape(-1)
        ne = int(eid.max()) + 1
        en = np.zeros((ne, 3))
        fn3 = np.repeat(fn, 3, axis=0)
        for j in range(3):
            en[:, j] = np.bincount(eid, weights=fn3[:, j], minlength=ne)
        self._edge_pn = en
        self._face_eid = eid.reshape(-1, 3)

    def _exact_min(self, x: np.ndarray, owner: np.ndarray, faces: np.ndarray, n: int):
        """Per query ``0..n-1``, the exact closest point over its candidate (``owner``, face) pairs.

        ``owner`` must be sorted (non-decreasing). Queries without a candidate get an infinite distance.
        """
        t = self.tris[faces]
        xo = x[owner]
        q, bary, feat = closest_point_on_triangles(xo, t[:, 0], t[:, 1], t[:, 2])
        r = xo - q
        d2 = np.einsum("ij,ij->i", r, r)
        # per-owner argmin; owner is sorted, so groups are runs: reduceat, no sort
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        grp = owner[starts]
        gid = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(owner)]))
        mins = np.minimum.reduceat(d2, starts)
        hit = np.flatnonzero(d2 == mins[gid])
        rows = hit[np.r_[True, gid[hit][1:] != gid[hit][:-1]]]  # first minimum of each group
        qq = np.zeros((n, 3))
        dd = np.full(n, np.inf)
        ff = np.zeros(n, np.int64)
        bb = np.zeros((n, 3))
        ft = np.zeros(n, np.int8)
        qq[grp], dd[grp], ff[grp], bb[grp], ft[grp] = q[rows], np.sqrt(d2[rows]), faces[rows], bary[rows], feat[rows]
        return qq, dd, ff, bb, ft

    def _query(self, x: np.ndarray, budget: int = 1 << 20):
        """Exact closest points: k nearest sites first, then a ball query for the uncertified ones."""
        n = len(x)
        q = np.empty((n, 3))
        dist = np.empty(n)
        face = np.empty(n, np.int64)
        bary = np.empty((n, 3))
        feat = np.empty(n, np.int8)
        out = (q, dist, face, bary, feat)
        k = self.k0
        n_sites = len(self._site_face)
        todo = []
        step = max(1, budget // k)
        for s0 in range(0, n, step):
            xs = x[s0:s0 + step]
            m = len(xs)
            dk, idx = self._tree.query(xs, k=k)
            dk = dk.reshape(m, -1)
            owner = np.repeat(np.arange(m), k)
            res = self._exact_min(xs, owner, self._site_face[idx.reshape(-1)], m)
            for o, r in zip(out, res):
                o[s0:s0 + m] = r
            # faces with no site among the k nearest are at least d_k - h away
            ok = (k >= n_sites) | (dk[:, -1] - self._h >= res[1])
            todo.append(s0 + np.nonzero(~ok)[0])
        todo = np.concatenate(todo) if todo else np.zeros(0, np.int64)
        if len(todo):
            log.debug("SurfaceQuery: %d of %d queries need a ball search", len(todo), n)
            # every face closer than u has a site within u + h: the ball holds all competitors
            slack = 1e-9 * (1.0 + dist[todo]) + 1e-12
            lists = self._tree.query_ball_point(x[todo], dist[todo] + self._h + slack)
            lengths = np.fromiter((len(li) for li in lists), np.int64, len(lists))
            start = 0
            while start < len(todo):
                # chunk so that the candidate arrays stay within the budget
                csum = np.cumsum(lengths[start:])
                stop = start + max(1, int(np.searchsorted(csum, budget, side="right")))
                sel = todo[start:stop]
                sites = np.concatenate([np.asarray(li, np.int64) for li in lists[start:stop]])
                owner = np.repeat(np.arange(len(sel)), lengths[start:stop])
                # a face can beat u only if one of its sites is within u + (its own covering radius)
                rel = x[sel][owner] - self._sites[sites]
                lower = np.sqrt(np.einsum("ij,ij->i", rel, rel)) - self._site_rho[sites]
                keep = lower < dist[sel][owner] + slack[start:stop][owner]
                fid = self._site_face[sites[keep]]
                key = np.unique(owner[keep] * len(self.faces) + fid)  # one evaluation per (query, face)
                res = self._exact_min(x[sel], key // len(self.faces), key % len(self.faces), len(sel))
                better = res[1] < dist[sel]
                for o, r in zip(out, res):
                    o[sel[better]] = r[better]
                start = stop
        return out

    @staticmethod
    def _check(x) -> np.ndarray:
        x = np.asarray(x, np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"query points must be (n, 3), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("query points contain NaN or infinite values")
        return x

    def closest(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closest surface points.

        Parameters
        ----------
        x : (n, 3) query points, metres

        Returns
        -------
        points : (n, 3) closest points on the surface
        distance : (n,) unsigned distance, metres
        face : (n,) int64 index of the face holding the closest point
        normal : (n, 3) unit outward normal of that face
        """
        x = self._check(x)
        if len(x) == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        q, dist, face, _, _ = self._query(x)
        return q, dist, face, self.face_normals[face]

    def closest_full(self, x):
        """Like :meth:`closest`, plus where on its triangle each closest point lies.

        Parameters
        ----------
        x : (n, 3) array_like
            Query points, metres.

        Returns
        -------
        points : (n, 3) float64
            Closest points on the surface, metres.
        distance : (n,) float64
            Unsigned distances, metres.
        face : (n,) int64
            Index of the face holding each closest point.
        bary : (n, 3) float64
            Barycentric coordinates on that face.
        feature : (n,) int8
            Codes of :func:`closest_point_on_triangles` (0 interior, 1-3 vertex, 4-6 edge).
        """
        x = self._check(x)
        return self._query(x)

    def _feature_normals(self, face, feat) -> np.ndarray:
        pn = self.face_normals[face].copy()
        isv = (feat >= 1) & (feat <= 3)
        if isv.any():
            pn[isv] = self._vertex_pn[self._face_vid[face[isv], feat[isv] - 1]]
        ise = feat >= 4
        if ise.any():
            pn[ise] = self._edge_pn[self._face_eid[face[ise], feat[ise] - 4]]
        return pn

    def contact_normals(self, x, q, face, feat, sd) -> np.ndarray:
        """Outward unit normals (n, 3) at closest points that do not depend on how ties were broken.

        Inside a face: the face normal. On an edge or at a vertex the face normal is ill-defined: the two or
        more faces meeting there are equally close, and which one :meth:`closest` reports depends on the
        rounding of the coordinates, so a rigid motion of the mesh can swap it (by the dihedral angle, e.g.
        78 deg on a sharp edge). There the normal is instead the direction from the closest point to ``x``
        (away from the surface: ``sign(sd) (x − q) / |x − q|``), which is the gradient of the distance field,
        lies in the feature's cone of face normals and is continuous across the feature's Voronoi region;
        when ``x`` is (within ``1e-6 h`` of) the feature itself, the normalised pseudo-normal.

        Parameters
        ----------
        x : (n, 3) float
            Query points, metres.
        q : (n, 3) float
            Closest points, as :meth:`closest_full` returns them.
        face : (n,) int
            Faces holding them.
        feat : (n,) int
            Feature codes of :func:`closest_point_on_triangles` (0 interior, 1-3 vertex, 4-6 edge).
        sd : (n,) float
            Signed distances of ``x``.

        Returns
        -------
        (n, 3) float64
            Unit outward normals, equivariant under any rigid motion of mesh and points together.
        """
        face = np.asarray(face, np.int64)
        feat = np.asarray(feat)
        out = self.face_normals[face].copy()
        on = feat > 0
        if on.any():
            d = (np.asarray(x, np.float64)[on] - np.asarray(q, np.float64)[on])
            d *= np.where(np.asarray(sd)[on] < 0, -1.0, 1.0)[:, None]
            nd = np.linalg.norm(d, axis=1)
            pn = self._feature_normals(face[on], feat[on])
            npn = np.linalg.norm(pn, axis=1)
            pn = np.where(npn[:, None] > 0, pn / np.where(npn > 0, npn, 1.0)[:, None], out[on])
            far = nd > 1e-6 * self._h
            out[on] = np.where(far[:, None], d / np.where(far, nd, 1.0)[:, None], pn)
        return out

    def signed_distance(self, x, return_closest: bool = False, clip: float | None = None,
                        normals: str = "face"):
        """Signed distance (n,) in metres: positive outside, negative inside (pseudo-normal rule).

        Parameters
        ----------
        x : (n, 3) query points, metres
        return_closest : also return ``(points, face, normal)`` as :meth:`closest` does
        clip : optional, metres. The result is then ``sign · min(|sd|, clip)``: exact below ``clip``, the sign
            always exact. Points certified farther than ``clip`` skip the costly exact search (their sign
            comes from a flood-filled voxel grid, see :meth:`side`; their closest point is NaN, face -1).
            Use it when only distances up to ``clip`` matter, e.g. penetration depths.
        normals : {"face", "contact"}
            With ``return_closest``: ``"face"`` returns the normal of the reported face (ambiguous on edges
            and vertices, see :meth:`contact_normals`); ``"contact"`` returns :meth:`contact_normals`, which
            move with the mesh under any rigid motion (use it where the normal is a contact normal, e.g. the
            quality LP's friction cones).

        Returns
        -------
        sd : (n,) or, with ``return_closest``, ``(sd, points (n, 3), face (n,), normal (n, 3))``
        """
        if normals not in ("face", "contact"):
            raise ValueError(f"normals must be 'face' or 'contact', got {normals!r}")
        x = self._check(x)
        n = len(x)
        if n == 0:
            sd = np.zeros(0)
            return (sd, np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3))) if return_closest else sd
        near = np.ones(n, bool)
        sd = np.empty(n)
        if clip is not None:
            if not clip > 0:
                raise ValueError(f"clip must be positive, got {clip}")
            # no site within clip + h: every face is farther than clip
            d1, _ = self._tree.query(x, k=1, distance_upper_bound=float(clip) + self._h)
            far = np.isinf(d1)
            if far.any():
                side = self.side(x[far])
                known = side != 0
                idx = np.flatnonzero(far)
                sd[idx[known]] = side[known] * float(clip)
                near[idx[known]] = False
        q = np.full((n, 3), np.nan)
        face = np.full(n, -1, np.int64)
        cn = np.zeros((0, 3))
        if near.any():
            xn = x[near]
            qn, dist, fn, _, feat = self._query(xn)
            pn = self._feature_normals(fn, feat)
            s = np.einsum("ij,ij->i", xn - qn, pn)
            sd[near] = np.where(s < 0, -dist, dist)
            q[near] = qn
            face[near] = fn
            if return_closest and normals == "contact":
                cn = self.contact_normals(xn, qn, fn, feat, sd[near])
        if clip is not None:
            np.clip(sd, -float(clip), float(clip), out=sd)
        if return_closest:
            normal = np.full((n, 3), np.nan)
            normal[near] = cn if normals == "contact" else self.face_normals[face[near]]
            return sd, q, face, normal
        return sd

    def signed_distance_near(self, x, reach: float, return_closest: bool = False, normals: str = "face"):
        """:meth:`signed_distance` of the points that are inside or within ``reach`` of the surface; the
        others (certainly outside and farther than ``reach``) skip the exact search.

        A point with no site within ``reach + h`` has every face farther than ``reach``; when :meth:`side`
        also puts it outside, it gets ``+inf`` (closest point NaN, face -1, normal NaN). Every other point
        gets exactly :meth:`signed_distance`'s values (each point's search is its own: the same numbers as
        in one call over all points). Far points are where the exact search costs most (a ball of sites as
        wide as the distance), and a hand's sites and capsule axes are mostly far. The side of far points
        is exact for a closed mesh only: on an open one the pseudo-normal sign of a far point may say
        inside while the flood fill says outside, so call this for closed meshes.

        Parameters
        ----------
        x : (n, 3) query points, metres
        reach : metres (>= 0): points certainly outside and farther than this are skipped
        return_closest : as :meth:`signed_distance`
        normals : as :meth:`signed_distance`

        Returns
        -------
        As :meth:`signed_distance` (``+inf`` / NaN / -1 at the skipped points).
        """
        x = self._check(x)
        n = len(x)
        # a site within reach + h of every point within reach of a face; the slack keeps a point exactly at
        # reach (or one rounding from it) measured
        ub = float(reach) * (1.0 + 1e-9) + self._h + 1e-12
        d1, _ = self._tree.query(x, k=1, distance_upper_bound=ub)
        skip = np.isinf(d1)
        if skip.any():
            idx = np.flatnonzero(skip)
            skip[idx[self.side(x[idx]) <= 0]] = False
        if not skip.any():
            return self.signed_distance(x, return_closest=return_closest, normals=normals)
        keep = ~skip
        sd = np.full(n, np.inf)
        if not return_closest:
            if keep.any():
                sd[keep] = self.signed_distance(x[keep])
            return sd
        q = np.full((n, 3), np.nan)
        face = np.full(n, -1, np.int64)
        normal = np.full((n, 3), np.nan)
        if keep.any():
            sd[keep], q[keep], face[keep], normal[keep] = self.signed_distance(x[keep], return_closest=True,
                                                                                normals=normals)
        return sd, q, face, normal

    def side(self, x) -> np.ndarray:
        """Side of points away from the surface: +1 outside, -1 inside, 0 unknown (too close).

        A voxel grid (cell ≈ the site covering radius, at most ~2M cells) marks every voxel within reach of
        a site, which covers every voxel the surface passes through; the unmarked voxels connected to the
        grid's border are outside, the enclosed ones inside. So the answer is exact for a closed mesh; an open
        mesh encloses nothing and every far point is outside. Points in marked voxels get 0; points off the
        grid are outside.

        Parameters
        ----------
        x : (n, 3) array_like
            Points, metres.

        Returns
        -------
        (n,) int8
            +1, -1 or 0 per point.
        """
        self._ensure_side_grid()
        x = np.asarray(x, np.float64).reshape(-1, 3)
        ijk = np.floor((x - self._side_origin) / self._side_cell).astype(np.int64)
        ingrid = np.all((ijk >= 0) & (ijk < self._side_dims), axis=1)
        out = np.ones(len(x), np.int8)
        flat = ijk[ingrid] @ self._side_strides
        out[ingrid] = self._side_grid.ravel()[flat]
        return out

    def _ensure_side_grid(self) -> None:
        """Build :meth:`side`'s grid once (under a lock: threads may ask at once; the grid is set last, so a
        thread that sees it sees every attribute that goes with it)."""
        if getattr(self, "_side_grid", None) is None:
            with _side_lock:
                if getattr(self, "_side_grid", None) is None:
                    self._build_side_grid()

    def _build_side_grid(self, max_cells: int = 1 << 21) -> None:
        from scipy import ndimage

        lo = self.vertices.min(axis=0)
        hi = self.vertices.max(axis=0)
        ext = hi - lo
        cell = max(self._h, float(np.cbrt(np.prod(ext + 4 * self._h) / max_cells)), 1e-9)
        margin = 2 * cell
        origin = lo - margin
        dims = np.ceil((hi + margin - origin) / cell).astype(np.int64) + 1
        marked = np.zeros(dims, bool)
        # every site's voxel; dilated so each voxel the surface touches (within h of a site) is marked
        ijk = np.floor((self._sites - origin) / cell).astype(np.int64)
        marked[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
        # also corners, so large faces' extremities are covered whatever the sites' spacing
        ijk = np.floor((self.vertices - origin) / cell).astype(np.int64)
        marked[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
        reach = int(np.ceil(self._h / cell)) + 1
        marked = ndimage.binary_dilation(marked, structure=np.ones((3, 3, 3), bool), iterations=reach)
        labels, _ = ndimage.label(~marked)
        border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                           labels[:, :, [0, -1]].ravel()]))
        grid = np.where(marked, 0, np.where(np.isin(labels, border), 1, -1)).astype(np.int8)
        self._side_origin = origin
        self._side_cell = cell
        self._side_dims = dims
        self._side_strides = np.array([dims[1] * dims[2], dims[2], 1], np.int64)
        self._side_grid = grid  # last: its presence means the grid is complete (_ensure_side_grid)

    def smooth_normals(self, face, bary, corner_normals) -> np.ndarray:
        """Unit normals interpolated from corner normals at barycentric coordinates.

        Parameters
        ----------
        face : (n,) int ndarray
            Face of each point.
        bary : (n, 3) ndarray
            Barycentric coordinates on that face.
        corner_normals : (F, 3, 3) ndarray
            Per-face corner normals (e.g. :func:`grasplib.sampling.corner_normals`).

        Returns
        -------
        (n, 3) float64
            Unit normals (the face normal where the interpolation cancels out).
        """
        nrm = np.einsum("nk,nkj->nj", bary, corner_normals[face])
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        weak = length[:, 0] < 1e-6
        nrm[weak] = self.face_normals[face[weak]]
        length[weak] = 1.0
        return nrm / length


#: PointField sorts query batches at least this large into grid cells of SORT_CELL metres before searching
SORT_QUERIES_ABOVE = DEFAULT.field_sort_above  # Params.field_sort_above (PointField(sort_above=))
SORT_CELL = DEFAULT.field_sort_cell  # Params.field_sort_cell (PointField(sort_cell=))


#: leaf size of the field's k-d tree: the query's millions of bounded nearest-sample searches (skin points,
#: contacts) ran ~20 % faster with 32 than with scipy's 16 on the YCB scans (benchmarks/bench_cli_query.py);
#: the nearest sample found is the same (a tree's shape changes only the order it searches in)
FIELD_LEAFSIZE = 32


def _grid_order(x: np.ndarray, cell: float) -> np.ndarray:
    """Permutation putting points ``(n, 3)`` of the same ``cell``-sized grid cell next to each other."""
    q = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    return np.argsort(q[:, 0] * (dims[1] * dims[2]) + q[:, 1] * dims[2] + q[:, 2], kind="stable")


class PointField:
    """Approximate nearest-surface queries from oriented samples (fast; for hot loops).

    Parameters
    ----------
    points : (n, 3) samples on the surface, metres
    normals : (n, 3) unit outward normals at the samples
    workers : threads for cKDTree queries (-1 = all cores)
    sort_above : query batches at least this large are sorted into grid cells first
        (``Params.field_sort_above``)
    sort_cell : m, edge of those cells (``Params.field_sort_cell``)
    """

    def __init__(self, points, normals, workers: int = 1, sort_above: int = DEFAULT.field_sort_above,
                 sort_cell: float = DEFAULT.field_sort_cell):
        self.sort_above, self.sort_cell = int(sort_above), float(sort_cell)
        p = np.asarray(points, np.float64)
        nn = np.asarray(normals, np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or nn.shape != p.shape or len(p) == 0:
            raise ValueError(f"PointField needs non-empty (n, 3) points and normals, got {p.shape}, {nn.shape}")
        self.points = p
        self.normals = nn
        self.workers = workers
        self.tree = cKDTree(p, leafsize=FIELD_LEAFSIZE, balanced_tree=False, compact_nodes=False)

    def __len__(self) -> int:
        return len(self.points)

    def nearest(self, x, distance_upper_bound: float | None = None,
                workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest sample of each query point.

        Parameters
        ----------
        x : (..., 3) query points, metres
        distance_upper_bound : optional: beyond it, dist is ``inf`` and idx is ``len(self)`` (cKDTree's rule);
            a bound makes the search much faster
        workers : threads of this search (None: :attr:`workers`); a per-call setting, so that threads sharing
            the field need not change it

        Returns
        -------
        dist : (...,) metres, idx : (...,) int64 sample indices
        """
        x = np.asarray(x, np.float64)
        ub = np.inf if distance_upper_bound is None else float(distance_upper_bound)
        workers = self.workers if workers is None else int(workers)
        shape = x.shape[:-1]
        flat = x.reshape(-1, 3)
        if len(flat) >= self.sort_above:
            # spatially sorted queries walk the tree cache-friendly: ~2x faster on scattered input
            order = _grid_order(flat, self.sort_cell)
            d = np.empty(len(flat))
            i = np.empty(len(flat), np.int64)
            d[order], i[order] = self.tree.query(flat[order], k=1, distance_upper_bound=ub, workers=workers)
        else:
            d, i = self.tree.query(flat, k=1, distance_upper_bound=ub, workers=workers)
        return d.reshape(shape), np.asarray(i, np.int64).reshape(shape)

    def signed_distance(self, x, distance_upper_bound: float | None = None,
                        workers: int | None = None) -> np.ndarray:
        """Approximate signed distance ``(x − q)·n_q`` to the nearest sample q, (...,) metres.

        Positive outside. With a bound, points with no sample within it get ``+inf`` (far, and assumed
        outside: callers looking for penetration should use a bound larger than the depths they care about).
        ``workers``: threads of this search (None: :attr:`workers`).
        """
        x = np.asarray(x, np.float64)
        d, i = self.nearest(x, distance_upper_bound, workers)
        found = i < len(self.points)
        ic = np.where(found, i, 0)
        sd = np.einsum("...j,...j->...", x - self.points[ic], self.normals[ic])
        return np.where(found, sd, np.inf)


def closed_parts(mesh) -> list:
    """The mesh's connected parts when it is several closed pieces (a compound object), else ``[mesh]``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The object, metres.

    Returns
    -------
    list of trimesh.Trimesh
        Every part when all are watertight and there are several; otherwise the mesh alone.
    """
    try:
        parts = mesh.split(only_watertight=False)
    except (ValueError, ImportError):  # split needs a graph backend; a single part is always valid
        return [mesh]
    if len(parts) > 1 and all(p.is_watertight for p in parts):
        return list(parts)
    return [mesh]


class CompoundDistance:
    """Signed distance (positive outside) to an object that may be several overlapping closed parts.

    A compound (a mug body and its handle concatenated, overlapping where they join) is the union of its
    parts: the distance is the minimum over the parts, so a point inside either part is inside. A single
    piece is its own only part. Two flavours: :meth:`fast` (a :class:`PointField` per part, for hot loops)
    and :meth:`exact` / :meth:`exact_normals` (a :class:`SurfaceQuery` per part).

    Parameters
    ----------
    mesh : trimesh.Trimesh, metres
    sample_density : oriented samples per m^2 of the fast field (face normals; a fixed seed, so the field
        never depends on a caller's randomness)
    bound : m, the fast field's search radius: points farther from every sample read ``+inf``
    cell : m, > 0: the fast field looks samples up in a :class:`VoxelField` of this cell (band ``bound``)
        instead of a k-d tree: several times faster per point, a little less exact
    """

    def __init__(self, mesh, sample_density: float = DEFAULT.author_sample_density,
                 bound: float = DEFAULT.author_field_bound, cell: float = 0.0):
        from grasplib.sampling import sample_oriented_points

        self.mesh = mesh
        self.parts = closed_parts(mesh)
        rng = np.random.default_rng(0)
        self.fields, self.voxels = [], []
        for p in self.parts:
            pts = sample_oriented_points(p, sample_density, rng, normals="face")
            self.fields.append(PointField(pts.points, pts.normals))
            if cell > 0:
                self.voxels.append(VoxelField(pts.points, pts.normals, cell=cell, band=bound))
        self.surfaces = [SurfaceQuery(p) for p in self.parts]
        self.spacing = 1.0 / np.sqrt(sample_density)
        self.cell = float(cell)
        self.bound = float(bound)

    def fast(self, x) -> np.ndarray:
        """(...,) approximate signed distance of points (..., 3); ``+inf`` beyond :attr:`bound`.

        From the nearest sample q (normal n) at distance r: inside (``(x − q)·n < −r/2``) the normal offset;
        outside ``max((x − q)·n, r − spacing/2)``, because beside a convex edge the normal offset is near 0
        however far the point is, while r over-estimates by at most the spacing. With ``cell > 0`` the sample
        is the one of the point's voxel (:class:`VoxelField`: up to about a cell from the nearest, one gather
        a point; r then over-estimates by up to a cell more), else the nearest (:class:`PointField`).
        """
        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, 3)
        sd = np.full(len(flat), np.inf)
        for k, f in enumerate(self.fields):
            if self.voxels:
                i = self._voxel_sample(self.voxels[k], flat)
                found = i >= 0
                ic = np.where(found, i, 0)
                off = flat - f.points[ic]
                r = np.sqrt(np.einsum("ij,ij->i", off, off))
                found &= r <= self.bound
                deep = i == -2
            else:
                r, i = f.nearest(flat, distance_upper_bound=self.bound)
                found = i < len(f)
                ic = np.where(found, i, 0)
                off = flat - f.points[ic]
                deep = np.zeros(len(flat), bool)
            dot = np.einsum("ij,ij->i", off, f.normals[ic])
            d = np.where(dot >= -0.5 * r, np.maximum(dot, r - 0.5 * self.spacing), dot)
            d = np.where(found, d, np.where(deep, -self.bound, np.inf))
            np.minimum(sd, d, out=sd)
        return sd.reshape(x.shape[:-1])

    @staticmethod
    def _voxel_sample(v, x: np.ndarray) -> np.ndarray:
        """(n,) the sample index of each point's voxel in :class:`VoxelField` ``v``; -1 far outside or off the
        grid, -2 deep inside."""
        ijk = np.floor((x - v.origin) / v.cell).astype(np.int64)
        ingrid = np.all((ijk >= 0) & (ijk < v.dims), axis=1)
        g = np.full(len(x), -1, np.int64)
        g[ingrid] = v._flat[ijk[ingrid] @ v._strides]
        return g

    def exact(self, x) -> np.ndarray:
        """(...,) exact signed distance of points (..., 3), the minimum over the parts."""
        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, 3)
        sd = np.full(len(flat), np.inf)
        for s in self.surfaces:
            np.minimum(sd, s.signed_distance(flat), out=sd)
        return sd.reshape(x.shape[:-1])

    def exact_normals(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance (n,) of points (n, 3) and the outward face normal (n, 3) of the nearest part."""
        x = np.asarray(x, np.float64).reshape(-1, 3)
        sd = np.full(len(x), np.inf)
        nrm = np.zeros((len(x), 3))
        for s in self.surfaces:
            d, _, _, n = s.signed_distance(x, return_closest=True)
            take = d < sd
            sd[take], nrm[take] = d[take], n[take]
        return sd, nrm


class VoxelField:
    """Very fast approximate signed distance from oriented samples: a narrow-band voxel lookup.

    Each voxel holding samples keeps the one nearest its centre; every voxel within ``band`` of those points
    (through scipy's exact Euclidean distance transform, so building needs no tree search) to the
    representative of its nearest occupied voxel. A query point takes its voxel's sample ``q`` and returns
    ``(x − q)·n_q``, as :class:`PointField` does but with a sample up to about one ``cell`` from the true
    nearest one: flat regions are exact, on a curved surface of radius ρ the extra error is about ``δ²/(2ρ)``
    for a tangential offset δ of a cell or two, and within about a cell of a thin wall or sharp edge the
    sign can be wrong. One gather per point: tens of nanoseconds a point.

    Voxels farther than ``band`` from every sample store only a side: the connected regions of far voxels
    touching the grid's border are outside (``+inf``), enclosed ones inside (``-band``, meaning "at least
    ``band`` deep"). Points outside the grid are ``+inf``. An open mesh has no enclosed region: all far
    voxels are outside.

    Parameters
    ----------
    points, normals : (n, 3) oriented samples (metres, unit outward normals)
    cell : voxel edge, metres (default 1.5 mm; build time grows as 1/cell³)
    band : half-width of the band of exact-sample voxels, metres (default 1.5 cm); choose it larger than
        the penetration depths you need to measure
    max_cells : refuse grids larger than this (memory: 4 bytes a cell)
    """

    def __init__(self, points, normals, cell: float = DEFAULT.author_field_cell,
                 band: float = DEFAULT.author_field_bound, max_cells: int = 1 << 26):
        from scipy import ndimage

        p = np.asarray(points, np.float64)
        nn = np.asarray(normals, np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or nn.shape != p.shape or len(p) == 0:
            raise ValueError(f"VoxelField needs non-empty (n, 3) points and normals, got {p.shape}, {nn.shape}")
        if not (cell > 0 and band > 0):
            raise ValueError(f"cell and band must be positive, got {cell}, {band}")
        self.points, self.normals, self.cell, self.band = p, nn, float(cell), float(band)
        margin = band + 2 * cell
        self.origin = p.min(axis=0) - margin
        dims = np.ceil((p.max(axis=0) + margin - self.origin) / cell).astype(np.int64) + 1
        if int(np.prod(dims)) > max_cells:
            raise ValueError(f"VoxelField grid {dims.tolist()} exceeds {max_cells} cells: use a larger cell")
        self.dims = dims
        ijk = np.floor((p - self.origin) / cell).astype(np.int64)
        occupied = np.zeros(dims, bool)
        occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
        # one representative sample per occupied voxel: the one nearest the voxel centre
        flat = np.ravel_multi_index(ijk.T, dims)
        off = p - (self.origin + (ijk + 0.5) * cell)
        order = np.lexsort((np.einsum("ij,ij->i", off, off), flat))
        first = np.r_[True, flat[order][1:] != flat[order][:-1]]
        rep = np.full(int(np.prod(dims)), -1, np.int64)
        rep[flat[order][first]] = order[first]
        # the exact Euclidean feature transform gives every voxel its nearest occupied voxel (no tree search)
        dist, nearest = ndimage.distance_transform_edt(~occupied, return_indices=True)
        inband = dist * cell <= band + cell * np.sqrt(3)  # + a diagonal, so no in-band point misses
        grid = np.full(dims, -1, np.int32)
        near_flat = np.ravel_multi_index(tuple(nearest[:, inband]), dims)
        grid[inband] = rep[near_flat]
        labels, _ = ndimage.label(~inband)
        border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                           labels[:, :, [0, -1]].ravel()]))
        enclosed = (~inband) & ~np.isin(labels, border)
        grid[enclosed] = -2
        self.grid = grid
        self._flat = grid.ravel()
        self._strides = np.array([dims[1] * dims[2], dims[2], 1], np.int64)

    def signed_distance(self, x) -> np.ndarray:
        """Approximate signed distance (...,) metres: ``(x − q)·n_q`` in the band, ``-band`` deep inside,
        ``+inf`` far outside."""
        x = np.asarray(x, np.float64)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        ijk = np.floor((x - self.origin) / self.cell).astype(np.int64)
        ingrid = np.all((ijk >= 0) & (ijk < self.dims), axis=1)
        g = np.full(len(x), -1, np.int32)
        g[ingrid] = self._flat[ijk[ingrid] @ self._strides]
        hit = g >= 0
        gi = np.where(hit, g, 0)
        sd = np.einsum("ij,ij->i", x - self.points[gi], self.normals[gi])
        sd = np.where(hit, sd, np.where(g == -2, -self.band, np.inf))
        return sd.reshape(shape)


class DistanceBounds:
    """Certain bounds on the signed distance, from a voxel grid: one gather a point, no search.

    Built on :meth:`SurfaceQuery.side`'s grid. Every surface point lies within ``h`` (the site covering
    radius) of a site; for a voxel ``v`` whose nearest voxel holding a site has its centre ``d`` voxels away
    (exact Euclidean distance transform), every point of ``v`` is at least ``(d − √3)·cell − h`` from the
    surface (each point is within half a diagonal of its voxel's centre, and the surface within ``h`` of a
    site). Off the grid, the distance to the
    mesh's bounding box is a bound. With the side of the voxels away from the surface (outside +1 /
    inside −1, exact for closed meshes, see :meth:`SurfaceQuery.side`) this gives an interval: ``sd >=
    lower`` outside, ``sd <= −lower`` inside, ``|sd| >= lower`` near the surface (side 0).

    It never errs (no approximation beyond the side rule of :meth:`SurfaceQuery.side`), so it can decide
    the easy cases of a threshold test before any exact or approximate measurement. Building costs about
    50 ms for a 16k-face scan (the side grid plus a distance transform).

    Parameters
    ----------
    surface : SurfaceQuery
    """

    def __init__(self, surface: "SurfaceQuery"):
        from scipy import ndimage

        surface._ensure_side_grid()
        self.surface = surface
        grid = surface._side_grid
        self.cell = float(surface._side_cell)
        self.origin = surface._side_origin
        self.dims = surface._side_dims
        self._strides = surface._side_strides
        has_site = np.ones(grid.shape, bool)
        ijk = np.floor((surface._sites - self.origin) / self.cell).astype(np.int64)
        has_site[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = False
        d = ndimage.distance_transform_edt(has_site)
        self._lower = np.maximum((d - np.sqrt(3.0)) * self.cell - surface._h, 0.0).ravel()
        self._side = grid.ravel()
        self._lo = surface.vertices.min(axis=0)
        self._hi = surface.vertices.max(axis=0)
        # per voxel, + a sentinel cell for the points off the grid (side +1, no upper bound): one gather a
        # point for bounds() and sd_interval() (float64: the values of the side and bound they replace)
        self._side_x = np.r_[self._side, np.int8(1)].astype(np.int8)
        self._lower_x = np.r_[self._lower, 0.0]
        self._lo_x = np.where(self._side_x > 0, self._lower_x, -np.inf)
        self._hi_x = np.where(self._side_x < 0, -self._lower_x, np.inf)

    @classmethod
    def of(cls, surface: "SurfaceQuery") -> "DistanceBounds":
        """The bounds of ``surface``, built once and kept on it (the query's pruning and the validity check
        of the same surface share them)."""
        with _bounds_lock:
            found = getattr(surface, "_distance_bounds", None)
            if found is None:
                found = surface._distance_bounds = cls(surface)
            return found

    def bounds(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Side and distance bound of points ``x`` (..., 3).

        Returns
        -------
        side : (...,) int8, +1 outside, −1 inside, 0 near the surface (unknown)
        lower : (...,) float64 metres, ``|sd| >= lower`` whatever the side
        """
        x = np.asarray(x, np.float64)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        side = np.empty(len(x), np.int8)
        lower = np.empty(len(x))
        for s, flat, off in self._cells(x):
            # off the grid: side +1 and the box distance (the sentinel cell's values overwritten)
            np.take(self._side_x, flat, out=side[s:s + len(flat)], mode="clip")
            np.take(self._lower_x, flat, out=lower[s:s + len(flat)], mode="clip")
            if off is not None:
                self._put_box_distance(lower[s:s + len(flat)], x[s:s + len(flat)], off)
        return side.reshape(shape), lower.reshape(shape)

    def sd_interval(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(...,) ``lo <= sd <= hi`` for points ``x`` (..., 3) (±inf where unbounded), metres.

        The values of :meth:`bounds` made an interval (``lo = lower`` outside, −inf elsewhere; ``hi = −lower``
        inside, +inf elsewhere), gathered from per-voxel intervals made once (float64: the same numbers).
        """
        x = np.asarray(x, np.float64)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        lo = np.empty(len(x))
        hi = np.empty(len(x))
        for s, flat, off in self._cells(x):
            np.take(self._lo_x, flat, out=lo[s:s + len(flat)], mode="clip")
            np.take(self._hi_x, flat, out=hi[s:s + len(flat)], mode="clip")  # +inf off the grid
            if off is not None:  # side +1 off the grid: lo is the box distance
                self._put_box_distance(lo[s:s + len(flat)], x[s:s + len(flat)], off)
        return lo.reshape(shape), hi.reshape(shape)

    def _cells(self, x):
        """Yield ``(start, flat, off)`` per block of ``x`` (n, 3): each point's flat voxel index (int64; the
        sentinel ``len(grid)`` off the grid, NaN included) and the block's off-grid points ((b,) bool; None if
        none)."""
        # in cache-sized blocks, the cell tests and flat indices on the floored floats (exact integers), as
        # in NearestSampleGrid.lookup: the same cells as an integer copy, without its memory traffic
        d = self.dims
        sx, sy = float(self._strides[0]), float(self._strides[1])
        for s in range(0, len(x), _LOOKUP_CHUNK):
            u = x[s:s + _LOOKUP_CHUNK] - self.origin
            u /= self.cell
            np.floor(u, out=u)
            c0, c1, c2 = u[:, 0], u[:, 1], u[:, 2]
            ingrid = (c0 >= 0) & (c0 < d[0]) & (c1 >= 0) & (c1 < d[1]) & (c2 >= 0) & (c2 < d[2])
            flat = c0 * sx
            flat += c1 * sy
            flat += c2
            off = None
            if not ingrid.all():
                off = ~ingrid
                flat[off] = len(self._side)
            yield s, flat.astype(np.int64), off

    def _put_box_distance(self, out: np.ndarray, xb: np.ndarray, off: np.ndarray) -> None:
        """``out[off]`` = the distance of the points ``xb[off]`` ((b, 3) block, ``off`` (b,) bool: its points
        off the grid) to the mesh's bounding box (0 inside it), metres, in place."""
        if 4 * np.count_nonzero(off) < len(xb):
            out[off] = self._box_distance(xb[off])
        else:  # much of the block (a hand away from the object): the whole block, no gathers (row by row the
            # same arithmetic)
            np.copyto(out, self._box_distance(xb), where=off)

    def _box_distance(self, x) -> np.ndarray:
        """(n,) distance of points ``x`` (n, 3) to the mesh's bounding box (0 inside it), metres."""
        gap = np.maximum(self._lo - x, x - self._hi)
        np.maximum(gap, 0.0, out=gap)
        return np.sqrt(np.einsum("ij,ij->i", gap, gap))


#: points per block of :meth:`NearestSampleGrid.lookup` (a block's temporaries fit in the cache)
_LOOKUP_CHUNK = 1 << 15


class NearestSampleGrid:
    """A sample near any point in O(1): a voxel grid holding, for every voxel within ``reach`` of the samples,
    the sample nearest the centre of its nearest occupied voxel.

    The answer is *a* sample close to the true nearest one (within about a voxel diagonal of it), not the
    nearest: callers that need a certain distance measure it on the returned sample (one gather) and apply
    their exact test to it. Building is an exact Euclidean feature transform of the occupancy (no tree
    search, ~30-60 ms for a 650 cm² region at 2 mm); a lookup is one gather, ~0.1 µs a point against ~0.5 µs
    for a bounded k-d search near a dense surface.

    Parameters
    ----------
    points : (n, 3) samples, metres
    cell : voxel edge, metres
    reach : voxels farther than ``reach`` (+ a voxel diagonal) from every occupied voxel hold no sample
    axes : optional (3, 3) rotation whose rows are the grid's axes (default: the coordinate axes). A frame
        that moves with the points (e.g. made from the samples themselves) makes the lookups equivariant:
        the same points moved rigidly give the same answers
    max_cells : refuse grids larger than this (memory: 4 bytes a cell, 12 more while building)
    """

    def __init__(self, points, cell: float, reach: float, axes=None, max_cells: int = 1 << 25):
        from scipy import ndimage

        p = np.asarray(points, np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"NearestSampleGrid needs non-empty (n, 3) points, got {p.shape}")
        if not (cell > 0 and reach >= 0):
            raise ValueError(f"cell must be positive and reach non-negative, got {cell}, {reach}")
        self.points, self.cell, self.reach = p, float(cell), float(reach)
        self.axes = np.eye(3) if axes is None else np.asarray(axes, np.float64).reshape(3, 3)
        # voxel coordinates u = x @ M − b: the grid's axes scaled by 1/cell, the origin a margin below the
        # samples' box in that frame, relative to a sample so that it moves with the points
        self._M = self.axes.T / cell
        local = (p - p[0]) @ self._M
        margin = reach / cell + 2
        self._b = (p[0] @ self._M) + local.min(axis=0) - margin
        dims = np.ceil(local.max(axis=0) - local.min(axis=0) + 2 * margin).astype(np.int64) + 1
        if int(np.prod(dims)) > max_cells:
            raise ValueError(f"NearestSampleGrid grid {dims.tolist()} exceeds {max_cells} cells: use a larger "
                             f"cell")
        self.dims = dims
        u = p @ self._M - self._b
        ijk = np.floor(u).astype(np.int64)
        flat = np.ravel_multi_index(ijk.T, dims)
        off = u - (ijk + 0.5)
        order = np.lexsort((np.einsum("ij,ij->i", off, off), flat))
        first = np.r_[True, flat[order][1:] != flat[order][:-1]]
        rep = np.full(int(np.prod(dims)), -1, np.int32)
        rep[flat[order][first]] = order[first]
        occupied = rep.reshape(dims) >= 0
        dist, nearest = ndimage.distance_transform_edt(~occupied, return_indices=True)
        inband = dist * cell <= reach + cell * np.sqrt(3)
        grid = np.full(dims, -1, np.int32)
        grid[inband] = rep[np.ravel_multi_index(tuple(nearest[:, inband]), dims)]
        self._flat = grid.ravel()
        self._strides = np.array([dims[1] * dims[2], dims[2], 1], np.int64)

    def lookup(self, x) -> np.ndarray:
        """(...,) int64 index of a sample near each point of ``x`` (..., 3), −1 where none within reach."""
        x = np.asarray(x, np.float64)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        if len(x) > _LOOKUP_CHUNK:
            # in chunks: the temporaries stay in the cache and are reused instead of faulted in afresh
            return np.concatenate([self.lookup(x[i:i + _LOOKUP_CHUNK])
                                   for i in range(0, len(x), _LOOKUP_CHUNK)]).reshape(shape)
        u = x @ self._M
        u -= self._b
        np.floor(u, out=u)
        # the cell tests and the flat index on the floored floats, column by column (an (n, 3) integer copy
        # and an all() over its rows cost most of a lookup): floor(u) >= 0 iff u >= 0, and the flat index
        # of a cell in the grid is an integer below 2^53, exact in float64; NaN fails every test
        d = self.dims
        c0, c1, c2 = u[:, 0], u[:, 1], u[:, 2]
        ingrid = (c0 >= 0) & (c0 < d[0]) & (c1 >= 0) & (c1 < d[1]) & (c2 >= 0) & (c2 < d[2])
        flat = c0 * float(self._strides[0])
        flat += c1 * float(self._strides[1])
        flat += c2
        flat[~ingrid] = 0.0
        out = np.where(ingrid, self._flat[flat.astype(np.int64)], -1)
        return out.astype(np.int64, copy=False).reshape(shape)

    def near(self, x, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """The looked-up sample of each point of ``x`` (n, 3) and its exact distance.

        Returns ``(dist (n,), index (n,))`` in cKDTree's convention: where no sample was found or the one
        found is farther than ``radius``, ``dist`` is ``inf`` and ``index`` is ``len(points)``.
        """
        x = np.asarray(x, np.float64).reshape(-1, 3)
        if len(x) > _LOOKUP_CHUNK:  # blocks, as in lookup (row by row the same arithmetic)
            parts = [self.near(x[i:i + _LOOKUP_CHUNK], radius) for i in range(0, len(x), _LOOKUP_CHUNK)]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        idx = self.lookup(x)
        found = idx >= 0
        d = x - self.points[np.where(found, idx, 0)]
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        ok = found & (dist <= radius)
        return np.where(ok, dist, np.inf), np.where(ok, idx, len(self.points))

"""The query object as the query stages see it: oriented points, pair features, trees, distance fields.

One :class:`QueryShape` is built per query (the expensive part, sampling and trees, happens once) and is
handed to every stage. The oriented points and the features cover the *query region* (the whole object or
the selected portion, the paper's "partial object"): retrieval and the alignment triangles use them, so a
grasp is found *on* the region. The contact tests, the signed distance, the refinement targets and the
contacts scored use the *whole* mesh: a finger resting on the rest of the object still touches it, and a
hand may not pass through the part of the object the user left out.
"""
from __future__ import annotations

import logging
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..params import DEFAULT, resolve_workers
from ..proximity import FIELD_LEAFSIZE

log = logging.getLogger(__name__)


@dataclass(eq=False)
class QueryShape:
    """Everything a query stage needs to know about the query object.

    Attributes
    ----------
    points, normals : (n, 3) float64, oriented points of the query region (object frame, metres; outward
        unit normals)
    features : (F, 3) float64, pair features (d, α·θ1, α·θ2) of the region
    pairs : (F, 2) int64, indices into ``points`` of each feature's two points
    mesh : trimesh.Trimesh or None, the whole query mesh (None only in synthetic tests)
    face_mask : (f,) bool or None, the query region's faces
    """

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray
    pairs: np.ndarray
    mesh: object = None
    face_mask: np.ndarray | None = None
    query_features: object = None  #: the grasplib.indexdata.QueryFeatures the shape was built from, if any
    whole_points: tuple | None = None  #: (points, normals) of the whole mesh when the region is a part
    field_reach: float = DEFAULT.field_reach  #: metres the approximate signed distance searches (Params)
    threads_above: int = DEFAULT.query_threads_above  #: k-d batches this large use threads (Params)
    workers: int = -1  #: threads of those batches (``resolve_workers(Params.workers)``; -1: every core)
    _point_tree: cKDTree | None = field(default=None, repr=False)
    _feature_tree: cKDTree | None = field(default=None, repr=False)
    _surface: object = field(default=None, repr=False)
    _field: object = field(default=None, repr=False)
    _bounds: object = field(default=None, repr=False)
    _closed: bool | None = field(default=None, repr=False)
    _grids: dict = field(default_factory=dict, repr=False)
    _lock: object = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, np.float64)
        self.normals = np.ascontiguousarray(self.normals, np.float64)
        self.features = np.ascontiguousarray(self.features, np.float64)
        self.pairs = np.ascontiguousarray(self.pairs, np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.normals.shape != self.points.shape:
            raise ValueError(f"points and normals must both be (n, 3), got {self.points.shape} "
                             f"and {self.normals.shape}")
        if self.features.ndim != 2 or self.features.shape[1] != 3 or self.pairs.shape != (len(self.features), 2):
            raise ValueError(f"features must be (F, 3) with pairs (F, 2), got {self.features.shape} "
                             f"and {self.pairs.shape}")

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def point_tree(self) -> cKDTree:
        """k-d tree over the region's oriented points (built on first use)."""
        if self._point_tree is None:
            self._point_tree = cKDTree(self.points, leafsize=FIELD_LEAFSIZE, balanced_tree=False,
                                       compact_nodes=False)
        return self._point_tree

    def sample_grid(self, cell: float, reach: float):
        """:class:`grasplib.proximity.NearestSampleGrid` over the region's oriented points (built on first
        use for each ``(cell, reach)``, then shared by every pose of the query), its axes those of
        :func:`sample_frame` so that a query moved rigidly finds the same third points."""
        key = (float(cell), float(reach))
        if key not in self._grids:
            from ..proximity import NearestSampleGrid

            self._grids[key] = NearestSampleGrid(self.points, cell, reach, axes=sample_frame(self.points))
        return self._grids[key]

    @property
    def frame_axes(self) -> np.ndarray:
        """(3, 3) the region's samples' principal axes (:func:`sample_frame`, rows), which move with the query
        (cached): alignment's fallback perpendicular for pairs whose normals lie along their axis."""
        if "frame_axes" not in self._grids:
            self._grids["frame_axes"] = sample_frame(self.points)
        return self._grids["frame_axes"]

    def feature_boxes(self, alpha: float) -> "FeatureBoxes":
        """:class:`FeatureBoxes` over the region's pair features, their float64 values for ``alpha`` (m/rad)
        (built on first use, under the lock: the poses' threads share it)."""
        key = ("feature_boxes", float(alpha))
        out = self._grids.get(key)
        if out is None:
            with self._lock:
                out = self._grids.get(key)
                if out is None:
                    out = FeatureBoxes(self.features, self.points, self.normals, self.pairs, alpha)
                    self._grids[key] = out
        return out

    @property
    def feature_tree(self) -> cKDTree:
        """k-d tree over the region's pair features (reused from the retrieval step when it built one)."""
        if self._feature_tree is None:
            tree = getattr(self.query_features, "tree", None)
            if isinstance(tree, cKDTree) and tree.n == len(self.features):
                self._feature_tree = tree
            else:
                self._feature_tree = cKDTree(self.features, balanced_tree=False, compact_nodes=False)
        return self._feature_tree

    @property
    def surface(self):
        """Exact :class:`grasplib.proximity.SurfaceQuery` on the whole mesh (built on first use)."""
        if self._surface is None:
            from ..proximity import SurfaceQuery

            if self.mesh is None:
                raise ValueError("this QueryShape has no mesh")
            self._surface = SurfaceQuery(self.mesh)
        return self._surface

    def adopt_surface(self, surface, bounds) -> None:
        """Use an exact surface query and its bounds built elsewhere for this shape's mesh (the pipeline builds
        them in a helper thread while the shape is sampled): what :attr:`surface` and :attr:`bounds` would
        build, so nothing changes but when."""
        if self.mesh is None or surface.mesh is not self.mesh:
            raise ValueError("adopt_surface: the surface query is not of this shape's mesh")
        self._surface, self._bounds = surface, bounds

    @property
    def field(self):
        """Fast approximate signed distance (:class:`grasplib.proximity.PointField`) on the whole mesh."""
        if self._field is None:
            from ..proximity import PointField

            pts, nrm = (self.points, self.normals) if self.whole_points is None else self.whole_points
            self._field = PointField(pts, nrm, workers=self.workers)
        return self._field

    @property
    def bounds(self):
        """Certain signed-distance bounds (:class:`grasplib.proximity.DistanceBounds`) on the whole mesh, or
        None without a mesh (built on first use, ~20 ms)."""
        if self._bounds is None and self.mesh is not None:
            from ..proximity import DistanceBounds

            self._bounds = DistanceBounds.of(self.surface)  # shared with the final check's
        return self._bounds

    @property
    def closed(self) -> bool:
        """Whether the whole mesh is closed (watertight), so that the bounds' inside/outside side is exact."""
        if self._closed is None:
            self._closed = bool(self.mesh is not None and self.mesh.is_watertight)
        return self._closed

    def prepare(self, params) -> None:
        """Build now the structures the fast path's alignment and pruning use (otherwise built on first use):
        the exact surface query, its certain bounds, the third points' sample grid, the pair features' box
        index (:class:`FeatureBoxes`, with their float64 values), the approximate field and the contact tests'
        point tree.

        The pipeline calls it in a second thread while the retrieval runs (the builds are numpy, scipy and
        tree code that mostly release the GIL: ~100 ms of a query overlap on the machine's 2 cores). Nothing
        else may touch this shape until it returns.
        """
        if self.mesh is not None:
            _ = self.bounds, self.closed
        if self.n_points:
            _ = self.frame_axes
            self.sample_grid(params.align_grid_cell, params.eps_edge)
            self.feature_boxes(params.alpha)
            _ = self.field
            if self.whole_points is None:  # the contact tests' tree (the field's otherwise)
                _ = self.point_tree

    @classmethod
    def from_mesh(cls, mesh, params, rng: np.random.Generator, face_mask=None) -> "QueryShape":
        """Sample a query mesh (or the region ``face_mask`` of it) as the index samples its objects.

        Raises :class:`~grasplib.errors.QueryError` when the region is too small to sample.
        """
        from ..indexdata import QueryFeatures

        qf = QueryFeatures(mesh, face_mask, params, rng)
        whole = None
        if face_mask is not None and not np.all(face_mask):
            from ..sampling import sample_oriented_points

            op = sample_oriented_points(mesh, params.point_density, rng, normals=params.smooth_normals)
            whole = (op.points, op.normals)
        return cls(qf.points, qf.normals, qf.feats, qf.pairs, mesh=mesh, face_mask=face_mask,
                   query_features=qf, whole_points=whole, field_reach=params.field_reach,
                   threads_above=params.query_threads_above, workers=resolve_workers(int(params.workers)))

    def signed_distance(self, x: np.ndarray, exact: bool = False) -> np.ndarray:
        """(n,) signed distance (m, positive outside) of points ``x`` (n, 3) to the whole mesh.

        The approximate field only searches within :attr:`field_reach` (``params.field_reach``); beyond it a
        point counts as far outside (``+inf``), which is safe for penetration tests since a hand's skin crosses the
        shallower
        depths first.
        """
        x = np.asarray(x, np.float64).reshape(-1, 3)
        if exact:
            return np.asarray(self.surface.signed_distance(x), np.float64)
        # threads only for big batches: the pruning's few thousand open points spent most of their time
        # starting and joining threads (a per-call setting: the field is shared by the query's threads)
        return np.asarray(self.field.signed_distance(x, distance_upper_bound=self.field_reach,
                                                     workers=self.threads(len(x))),
                          np.float64)

    @contextmanager
    def searching_alone(self, above: int | None):
        """Within the block, k-d searches of at least ``above`` points (``params.refine_threads_above``) use
        :attr:`workers` threads; None changes nothing.

        For a stage that runs in one thread while nothing else searches this shape (the refinement of one
        part): its searches of a few thousand points would leave the other cores idle. Every search's result
        is its own whatever its threads (cKDTree splits the points among them), so no value changes.
        """
        if above is None:
            yield
            return
        old = self.threads_above
        self.threads_above = min(old, int(above))
        try:
            yield
        finally:
            self.threads_above = old

    def threads(self, n: int) -> int:
        """Threads of a k-d search of ``n`` points: 1 below :attr:`threads_above`, else :attr:`workers`.

        Callers pass it per search (e.g. ``field.nearest(x, ub, shape.threads(len(x)))``) rather than setting
        the shared field's ``workers``: the query's poses run in threads that share this shape."""
        return _workers(n, self.threads_above, self.workers)

    @property
    def whole_normals(self) -> np.ndarray:
        """(N, 3) normals of the whole mesh's oriented points (the region's when the region is the whole)."""
        return self.normals if self.whole_points is None else self.whole_points[1]

    def nearest_whole_point(self, x: np.ndarray, upper: float = np.inf):
        """Like :meth:`nearest_point` over the *whole* mesh's oriented points (indices into
        :attr:`whole_normals`); the contact tests use it, since a hand may touch any part of the object."""
        if self.whole_points is None:
            return self.nearest_point(x, upper)
        x = np.asarray(x, np.float64).reshape(-1, 3)
        return self.field.tree.query(x, k=1, distance_upper_bound=upper,
                                     workers=self.threads(len(x)))

    def nearest_point(self, x: np.ndarray, upper: float = np.inf):
        """Nearest oriented point of the region to each of ``x`` (n, 3).

        Returns ``(dist (n,), index (n,))``; beyond ``upper`` the distance is ``inf`` and the index is
        ``n_points`` (scipy's convention), which callers must mask.
        """
        x = np.asarray(x, np.float64).reshape(-1, 3)
        return self.point_tree.query(x, k=1, distance_upper_bound=upper,
                                    workers=self.threads(len(x)))


#: largest quantised pair distance of :class:`FeatureBoxes` (16 bits: numpy's radix sort)
_QUANTA = 65535
#: rows of :class:`FeatureBoxes` whose float64 features are computed together (a multiple of every SIMD width)
_F64_BLOCK = 1 << 14


class FeatureBoxes:
    """Box queries on pair features, answered from one contiguous slice: the alignment's first pairs.

    The features are sorted by their first coordinate (the pair distance, quantised); a box is the slice of its
    distance range (binary search) whose rows are tested exactly. The rows found are exactly those a k-d tree's
    Chebyshev ball query cut to the box finds (the same test ``|f − c| <= half`` on the same values), listed in this
    sorted order; :meth:`tree_order` puts them in the order of the tree's unsorted answer where that matters.

    Parameters
    ----------
    features : (F, 3) float64, the features the box test reads (the query's stored ones)
    points, normals : (n, 3) the oriented points of the features' pairs
    pairs : (F, 2) int64, each feature's two points
    alpha : m/rad, the angles' weight of the float64 features (:meth:`f64_of`, in the sorted order)
    """

    def __init__(self, features: np.ndarray, points: np.ndarray, normals: np.ndarray, pairs: np.ndarray,
                 alpha: float):
        f = np.asarray(features, np.float64)
        # sorted by the distance quantised to 16 bits (a radix sort, ~10x faster than sorting the floats); the
        # quantisation is monotone, so a box's rows lie in the slice of its quantised range
        top = float(f[:, 0].max()) if len(f) else 0.0
        self._scale = _QUANTA / top if top > 0 else 0.0
        key = self._quantise(f[:, 0])
        order = np.argsort(key, kind="stable")
        self._key = key[order]
        self.order = order  #: (F,) row of the original features at each sorted position
        # column by column (np.take of a column gathers ~10x faster than fancy-indexing rows)
        self.cols = np.stack([np.take(f[:, j], order) for j in range(3)])  # (3, F): each test a flat loop
        self._pairs = np.asarray(pairs, np.int64)  # in the original order (gathered by block on demand)
        self._points, self._normals, self._alpha = points, normals, float(alpha)
        #: (F, 3) float64 features of the sorted rows, computed by blocks of rows on demand (:meth:`f64_of`)
        self.f64 = np.empty((len(order), 3))
        self._done = np.zeros(-(-len(order) // _F64_BLOCK), bool)
        self._lock = threading.Lock()
        self._tree_rank = None

    def f64_of(self, positions: np.ndarray) -> np.ndarray:
        """(len(positions), 3) float64 features of the sorted rows ``positions``, the blocks holding them
        computed first where not yet (under a lock: the poses' threads share them; elementwise, so the values
        of :func:`grasplib.features.features_of_pairs` of any subset)."""
        from ..features import features_of_pairs

        blocks = np.unique(np.asarray(positions, np.int64) // _F64_BLOCK)
        todo = blocks[~self._done[blocks]]
        if len(todo):
            with self._lock:
                for blk in todo:
                    if self._done[blk]:
                        continue
                    a, b = int(blk) * _F64_BLOCK, min((int(blk) + 1) * _F64_BLOCK, len(self.f64))
                    self.f64[a:b] = features_of_pairs(self._points, self._normals, self._pairs[self.order[a:b]],
                                                      self._alpha)
                    self._done[blk] = True  # after the values: a reader that sees it sees them
        return np.take(self.f64, positions, axis=0)

    def box(self, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
        """Sorted positions (ascending, int64) of the features with ``|f − centre| <= half`` in every
        coordinate; ``self.order[positions]`` are their rows."""
        c0, h0 = float(centre[0]), float(half[0])
        # a slack far above the rounding of |d − c| <= h: the slice only needs to hold every row of the box,
        # the exact test decides
        s0 = 1e-9 * (abs(c0) + h0) + 1e-12
        lo, hi = self._quantise(np.array([c0 - h0 - s0, c0 + h0 + s0]))
        a, b = int(np.searchsorted(self._key, lo, "left")), int(np.searchsorted(self._key, hi, "right"))
        if b <= a:
            return np.zeros(0, np.int64)
        x, y, z = self.cols[0, a:b], self.cols[1, a:b], self.cols[2, a:b]  # views: no copies
        ok = np.abs(x - centre[0]) <= half[0]
        ok &= np.abs(y - centre[1]) <= half[1]
        ok &= np.abs(z - centre[2]) <= half[2]
        return np.flatnonzero(ok) + a

    def _quantise(self, d: np.ndarray) -> np.ndarray:
        # floor(d · scale) clipped to [0, _QUANTA]: monotone in d
        q = np.floor(np.asarray(d, np.float64) * self._scale)
        return np.clip(q, 0, _QUANTA).astype(np.uint16)

    def tree_order(self, positions: np.ndarray, tree: cKDTree) -> np.ndarray:
        """``positions`` (of one box) re-ordered as ``tree.query_ball_point(..., return_sorted=False)`` lists
        the same rows: by their place in the tree's ``indices`` (its depth-first order of leaves)."""
        if self._tree_rank is None:
            rank = np.empty(tree.n, np.int64)
            rank[tree.indices] = np.arange(tree.n)
            self._tree_rank = rank[self.order]
        return positions[np.argsort(self._tree_rank[positions], kind="stable")]


def _workers(n: int, above: int = DEFAULT.query_threads_above, workers: int = -1) -> int:
    # k-d searches of fewer points than ``above`` (Params.query_threads_above) run in the calling thread:
    # starting threads costs more (measured: the pruning's per-contact searches of a few thousand points
    # spent most of their time in thread start-up); bigger ones use ``workers`` (Params.workers, resolved)
    return int(workers) if n >= above else 1


def sample_frame(points: np.ndarray) -> np.ndarray:
    """(3, 3) rotation (rows: axes) made from the samples themselves, so that it moves with them rigidly.

    The principal axes of the samples (the tightest box of the usual frames: a grid in it has the fewest
    cells), each signed to point toward the first sample, z = x × y. Moving the samples rigidly moves the
    axes with them: eigenvectors are determined to rounding unless two principal moments are *exactly*
    equal, and the first sample's projection is zero only by accident, which random samples never are.
    """
    p = np.asarray(points, np.float64)
    if len(p) < 4:
        return np.eye(3)
    c = p.mean(axis=0)
    d = p - c
    _, V = np.linalg.eigh(d.T @ d)
    axes = V[:, ::-1].T.copy()  # largest moment first
    s = np.sign(axes[:2] @ d[0])
    axes[:2] *= np.where(s == 0, 1.0, s)[:, None]
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def _canonical_order(v: np.ndarray, f: np.ndarray):
    """(order (f,) int64, area centroid (3,)) of :func:`canonical_mesh`."""
    # every figure from the face's corners in index order and the centroid summed in an order of the faces'
    # indices: the same mesh listed in any face order, or with its corners rotated (canonical_mesh's own
    # output), gets bit-identical keys, so the order is idempotent and the same for any listing
    fs = np.sort(f, axis=1)
    tri = v[fs]
    e = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.sqrt(np.einsum("ij,ij->i", e, e))
    cen = tri.mean(axis=1)
    by_index = np.lexsort((fs[:, 2], fs[:, 1], fs[:, 0]))
    c = (area[by_index, None] * cen[by_index]).sum(axis=0) / max(float(area[by_index].sum()), 1e-300)
    r = np.linalg.norm(cen - c, axis=1)
    # last keys, for exact ties of (r, area) only: the face's vertex indices, sorted. grasplib.mesh.load_mesh
    # puts vertices in an order of their positions, so the same surface from another file ties the same way
    return np.lexsort((fs[:, 2], fs[:, 1], fs[:, 0], area, r)), c


def canonical_order(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) int64, the canonical order of a mesh's faces (:func:`canonical_mesh`'s ``order``), without building
    the re-ordered mesh. Idempotent: a mesh already in this order gets the identity (up to exact ties)."""
    return _canonical_order(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))[0]


def canonical_mesh(mesh, face_mask=None):
    """The same surface with its faces in an order made from the geometry alone (issue 11, item 3).

    Sampling draws faces by position in the cumulative area and corners by position in the face, so a file
    that lists the same faces in another order (PLY against OBJ, a re-export) or a mesh moved rigidly with a
    re-ordered file would draw other points with the same seed. Here the faces are sorted by the distance of
    their centroid from the area-weighted centroid of the surface (invariant under rigid motion, and every
    face's own: a tiny perturbation of the vertices swaps only faces at nearly equal distances, which moves
    only the draws landing in those faces), ties by face area; each face's corners are rotated (winding kept)
    to start at the corner farthest from that centroid. Exact ties (faces of a perfectly symmetric mesh) go by
    the faces' sorted vertex indices, which :func:`grasplib.mesh.load_mesh` makes an order of the positions
    (so another file of the same surface ties the same way); such faces are symmetric copies of each other.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    face_mask : optional (f,) bool of ``mesh``'s faces

    Returns
    -------
    mesh : trimesh.Trimesh (``process=False``; the same vertices, faces re-ordered and rotated)
    face_mask : the mask in the new face order (None stays None)
    order : (f,) int64, new face i is old face ``order[i]``
    """
    import trimesh

    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    order, c = _canonical_order(v, f)
    f = f[order]
    far = np.argmax(np.linalg.norm(v[f] - c, axis=2), axis=1)  # (f,) corner farthest from the centroid
    f = f[np.arange(len(f))[:, None], (far[:, None] + np.arange(3)[None]) % 3]
    out = trimesh.Trimesh(v, f, process=False)
    mask = None if face_mask is None else np.asarray(face_mask, bool)[order]
    return out, mask, order

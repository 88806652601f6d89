"""Reading a stored index build: freshness, E/E^w scoring of every pose, the pose pre-filter.

An index build (written by ``index.build``) is the artefact :data:`INDEX_NAME` of a library snapshot. Object
region samples are not stored: they are re-created from their seed (:func:`region_rng`) when needed.
:func:`load_index` checks that the build matches the snapshot's grasps and the parameters (else
:class:`~grasplib.errors.StaleIndexError` says why) and returns a :class:`LibraryIndex`, whose
:meth:`LibraryIndex.score` ranks every pose by E^w (Eq. 3) against a query's features.

:class:`QueryFeatures` samples a query mesh (or a region of it) exactly as the index samples its objects.
"""
from __future__ import annotations

import functools
import logging
import shlex
import zlib
from collections.abc import Mapping
from datetime import datetime, timezone

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from .errors import QueryError, RecordError, StaleIndexError
from .features import n_object_features, object_features
from .matching import feature_tree, nn_distances, rows_of, scores_from_distances, subset_offsets
from .mesh import surface_area
from .params import DEFAULT, INDEX_FIELDS, Params
from .sampling import sample_oriented_points

log = logging.getLogger(__name__)

#: name of the main index artefact of a library
INDEX_NAME = "main"
#: version of the index artefact's layout (bumped when the arrays change meaning); 2: append-only segments
INDEX_FORMAT = 2
#: segment artefacts are named ``main.000001``, ``main.000002``, ... (listed by the root artefact ``main``)
SEGMENT_PREFIX = INDEX_NAME + "."
#: exhaustive scoring below this many poses; the pre-filter's bookkeeping is not worth it under it
PREFILTER_MIN_POSES = 2000
#: poses ranked by the FAISS descriptors and scored exactly before the bound is applied: max(this, 4·top)
PREFILTER_CANDIDATES = 64


def region_rng(params: Params, object_id: str, region: str) -> np.random.Generator:
    """The generator of an object region's samples: from the index seed, the object id and the region name.

    So every object's samples are reproducible and independent of the library's order and contents.
    """
    oid = int(object_id[:16], 16)
    seq = np.random.SeedSequence([int(params.index_seed) & 0xFFFFFFFF, oid >> 32, oid & 0xFFFFFFFF,
                                  zlib.crc32(region.encode())])
    return np.random.default_rng(seq)


def grasp_key(grasp_id: str) -> int:
    """A stable int64 for a 16-hex-digit grasp id (its 64 bits, two's complement)."""
    return int(np.array(int(grasp_id[:16], 16), dtype=np.uint64).view(np.int64))


class QueryFeatures:
    """Oriented points, pair features and their k-d tree for a query mesh or a region of it.

    Sampled exactly as the index samples its objects: ``params.point_density`` points per m² on the
    selected faces, ``round(params.feature_density × area)`` random ordered pairs of distinct points (features
    computed in float32, kept as float64).

    Parameters
    ----------
    mesh : trimesh.Trimesh, metres
    face_mask : (f,) bool or None (whole mesh)
    params : Params
    rng : numpy Generator

    Attributes
    ----------
    points, normals : (n, 3) float64 ; faces : (n,) int64 face of each point
    feats : (q, 3) float64 ``(d, α·θ1, α·θ2)`` ; pairs : (q, 2) int64 indices into ``points`` (or None)
    area : float, m² of the sampled faces
    tree : cKDTree over ``feats`` (built on first use)
    """

    def __init__(self, mesh, face_mask=None, params: Params = DEFAULT, rng: np.random.Generator | None = None):
        if rng is None:
            raise TypeError("QueryFeatures needs rng (a numpy Generator)")
        pts = sample_oriented_points(mesh, params.point_density, rng, face_mask=face_mask,
                                     normals=params.smooth_normals)
        area = surface_area(mesh, face_mask)
        if len(pts) < 2:
            raise QueryError(f"the query surface ({area * 1e4:.3g} cm²) is too small to sample: "
                             f"{len(pts)} point(s) at {params.point_density * 1e-4:g} per cm²")
        n_feat = max(n_object_features(area, params), 1)
        # computed in float32 (2.5x faster: 20 against 55 ms for 455k features; errors ~1e-9 m, five orders
        # below the distances that matter), stored and searched as float64
        feats, pairs = object_features(pts.points, pts.normals, n_feat, rng, params.alpha, dtype=np.float32)
        self._set(pts.points, pts.normals, pts.faces, feats.astype(np.float64), pairs, area)

    @classmethod
    def from_arrays(cls, points, normals, feats, *, faces=None, pairs=None, area=float("nan")) -> "QueryFeatures":
        """Wrap precomputed samples (e.g. a stored object region) without resampling."""
        self = cls.__new__(cls)
        points = np.asarray(points, np.float64)
        self._set(points, np.asarray(normals, np.float64),
                  np.full(len(points), -1, np.int64) if faces is None else np.asarray(faces, np.int64),
                  np.asarray(feats, np.float64), pairs, float(area))
        return self

    def _set(self, points, normals, faces, feats, pairs, area):
        if feats.ndim != 2 or feats.shape[1] != 3:
            raise ValueError(f"features must be (q, 3), got {feats.shape}")
        self.points, self.normals, self.faces = points, normals, faces
        self.feats, self.pairs, self.area = feats, pairs, area
        self._tree = None

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = feature_tree(self.feats)
        return self._tree

    def __len__(self) -> int:
        return len(self.feats)


def _as_tree(query) -> cKDTree:
    if isinstance(query, QueryFeatures):
        return query.tree
    if isinstance(query, cKDTree):
        return query
    feats = np.asarray(query, np.float64)
    return feature_tree(feats)


class LibraryIndex:
    """A loaded index build: every pose's features and weights, and the pre-filter.

    Parameters
    ----------
    arrays : mapping name -> array (see docs/index.md for every array)
    meta : the build's metadata
    region_loader : optional callable ``(object_id, region) -> QueryFeatures`` for the stored region samples

    Attributes
    ----------
    grasp_ids, object_ids, regions : lists of length D (pose order)
    offsets : (D + 1,) int64 ; feats : (N, 3) float64 ; pairs : (N, 2) int32 contact indices
    weights : (N,) float64 w_ik ; W : (D,) float64 ; eps : (D,) float64 (metres)
    numerator, denominator : (N,) int64 match counts
    """

    def __init__(self, arrays: Mapping, meta: dict, region_loader=None, workers: int | None = None):
        #: threads of the scoring tree queries (None: grasplib.matching.WORKERS; -1: every core)
        self.workers = workers
        self.meta = dict(meta)
        self.grasp_ids = list(meta["grasp_ids"])
        self.object_ids = list(meta["object_ids"])
        self.regions = list(meta["regions"])
        self.offsets = np.asarray(arrays["pose_offsets"], np.int64)
        self.feats = np.asarray(arrays["pose_feats"], np.float64)
        self.pairs = np.asarray(arrays["pose_pairs"])
        self.weights = np.asarray(arrays["weights"], np.float64)
        self.W = np.asarray(arrays["W"], np.float64)
        self.eps = np.asarray(arrays["eps"], np.float64)
        self.numerator = np.asarray(arrays["numerator"], np.int64)
        self.denominator = np.asarray(arrays["denominator"], np.int64)
        self._arrays = arrays
        self._region_loader = region_loader
        self._prefilter = None
        if len(self.offsets) != len(self.grasp_ids) + 1:
            raise StaleIndexError(f"index has {len(self.offsets) - 1} poses but names {len(self.grasp_ids)}")

    # --- shape of the library -------------------------------------------------------------------------
    @property
    def n_poses(self) -> int:
        return len(self.grasp_ids)

    def __len__(self) -> int:
        return self.n_poses

    def pose(self, key) -> int:
        """Row of a pose given its row number, its grasp id or a unique prefix of it."""
        if isinstance(key, (int, np.integer)):
            return int(key)
        hits = [i for i, g in enumerate(self.grasp_ids) if g.startswith(str(key))]
        if len(hits) != 1:
            raise QueryError(f"grasp id {key!r} matches {len(hits)} poses of the index")
        return hits[0]

    def pose_features(self, key) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(feats (k, 3), pairs (k, 2), weights (k,)) of one pose."""
        i = self.pose(key)
        s = slice(self.offsets[i], self.offsets[i + 1])
        return self.feats[s], self.pairs[s], self.weights[s]

    def region_features(self, object_id: str, region: str) -> QueryFeatures:
        """The stored samples of an object region (the index's own, the ones the numerators used)."""
        if self._region_loader is None:
            raise QueryError("this index was loaded without access to its region samples")
        return self._region_loader(object_id, region)

    # --- scoring ------------------------------------------------------------------------------------
    def score(self, query, top: int | None = None, *, prefilter: bool | None = None,
              poses=None) -> pd.DataFrame:
        """E (Eq. 1) and E^w (Eq. 3) of the library's poses against a query's features.

        Parameters
        ----------
        query : QueryFeatures, a cKDTree over the query's features, or their (q, 3) array
        top : keep the ``top`` best poses by E^w (None: all poses)
        prefilter : use the pre-filter (exact, see :mod:`index.descriptors`); default: when ``top`` is
            given and the library has at least :data:`PREFILTER_MIN_POSES` poses
        poses : optional row numbers to score (exhaustively) instead of the whole library

        Returns
        -------
        DataFrame sorted by ``Ew`` (ascending: best first) with columns ``pose`` (row), ``grasp_id``,
        ``object_id``, ``region``, ``E``, ``Ew`` (metres). ``df.attrs`` holds ``n_scored`` (poses scored
        exactly) and ``prefilter`` (bool).
        """
        tree = _as_tree(query)
        if poses is not None:
            idx = np.asarray(poses, np.int64)
            E, Ew = self._exact(tree, idx)
            return self._frame(idx, E, Ew, top, n_scored=len(idx), used=False)
        if prefilter is None:
            prefilter = top is not None and self.n_poses >= DEFAULT.prefilter_min_poses and self.has_prefilter
        if prefilter and top is not None and top < self.n_poses:
            idx, E, Ew = self._prefiltered(tree, int(top))
            return self._frame(idx, E, Ew, top, n_scored=len(idx), used=True)
        E, Ew = scores_from_distances(nn_distances(tree, self.feats, self.workers), self.weights, self.offsets,
                                      self.W)
        return self._frame(np.arange(self.n_poses), E, Ew, top, n_scored=self.n_poses, used=False)

    def _exact(self, tree, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = rows_of(self.offsets, idx)
        return scores_from_distances(nn_distances(tree, self.feats[rows], self.workers), self.weights[rows],
                                     subset_offsets(self.offsets, idx), self.W[idx])

    def _frame(self, idx, E, Ew, top, n_scored, used) -> pd.DataFrame:
        df = pd.DataFrame({
            "pose": idx.astype(np.int64),
            "grasp_id": [self.grasp_ids[i] for i in idx],
            "object_id": [self.object_ids[i] for i in idx],
            "region": [self.regions[i] for i in idx],
            "E": E, "Ew": Ew})
        df = df.sort_values(["Ew", "pose"], kind="mergesort").reset_index(drop=True)
        if top is not None:
            df = df.head(int(top)).reset_index(drop=True)
        df.attrs["n_scored"] = int(n_scored)
        df.attrs["prefilter"] = bool(used)
        return df

    # --- pre-filter ---------------------------------------------------------------------------------
    @property
    def has_prefilter(self) -> bool:
        return "cell_centres" in self._arrays and "faiss_index" in self._arrays

    def _load_prefilter(self):
        if self._prefilter is None:
            import faiss

            a = self._arrays
            self._prefilter = {
                "cell_centres": np.asarray(a["cell_centres"], np.float64),
                "feat_cell": np.asarray(a["feat_cell"], np.int64),
                "feat_cell_dist": np.asarray(a["feat_cell_dist"], np.float64),
                "bin_centres": np.asarray(a["bin_centres"], np.float64),
                "faiss": _faiss_index(faiss, a),
            }
        return self._prefilter

    def _cell_distances(self, tree) -> tuple[np.ndarray, np.ndarray]:
        """(lower bounds, cell approximations) of every feature's NN distance: ``max(0, D_c − r_k)``, ``D_c``."""
        pf = self._load_prefilter()
        dc = nn_distances(tree, pf["cell_centres"], self.workers)[pf["feat_cell"]]
        return np.maximum(dc - pf["feat_cell_dist"], 0.0), dc

    def lower_bounds(self, tree) -> np.ndarray:
        """(D,) lower bound of every pose's E^w (the triangle inequality through its features' cells)."""
        return scores_from_distances(self._cell_distances(tree)[0], self.weights, self.offsets, self.W)[1]

    def approximate_ranking(self, tree, k: int) -> np.ndarray:
        """Row numbers of the ``k`` poses with the smallest descriptor score ``h_i · D`` (FAISS)."""
        pf = self._load_prefilter()
        db = nn_distances(tree, pf["bin_centres"], self.workers)
        _, ids = pf["faiss"].search(np.ascontiguousarray(-db[None, :], dtype=np.float32), int(k))
        ids = ids[0]
        return ids[ids >= 0].astype(np.int64)

    def _prefiltered(self, tree, top: int):
        """Exact top poses by E^w, scoring only the poses the bound cannot rule out.

        Candidates first: the best ``max(PREFILTER_CANDIDATES, 4·top)`` by the FAISS descriptors and as many
        by the cell approximation. Then the remaining poses in increasing order of their lower bound, in
        batches, until the next bound reaches the current ``top``-th best exact score τ (every pose not
        scored then has a bound >= τ, so it cannot enter the top).
        """
        n_first = min(self.n_poses, max(PREFILTER_CANDIDATES, 4 * top))
        lbf, approx_f = self._cell_distances(tree)
        lb = scores_from_distances(lbf, self.weights, self.offsets, self.W)[1]
        approx = scores_from_distances(approx_f, self.weights, self.offsets, self.W)[1]
        first = np.union1d(self.approximate_ranking(tree, n_first),
                           np.argpartition(approx, n_first - 1)[:n_first])
        idx, E, Ew = [first], [], []
        e, ew = self._exact(tree, first)
        E.append(e)
        Ew.append(ew)
        best = np.sort(ew)[:top]
        scored = np.zeros(self.n_poses, bool)
        scored[first] = True
        rest = np.flatnonzero(~scored)
        rest = rest[np.argsort(lb[rest], kind="stable")]
        pos, batch = 0, max(PREFILTER_CANDIDATES, 2 * top)

        def threshold() -> float:
            # the margin keeps round-off in the bound from skipping a pose that ties the K-th score
            return best[top - 1] * (1 + 1e-9) + 1e-15 if len(best) >= top else np.inf

        while pos < len(rest) and lb[rest[pos]] < threshold():
            chunk = rest[pos:pos + batch]
            chunk = chunk[lb[chunk] < threshold()]
            e, ew = self._exact(tree, chunk)
            idx.append(chunk)
            E.append(e)
            Ew.append(ew)
            best = np.sort(np.concatenate([best, ew]))[:top]
            pos += batch
            batch *= 2
        idx = np.concatenate(idx)
        log.debug("pre-filter: scored %d of %d poses", len(idx), self.n_poses)
        return idx, np.concatenate(E), np.concatenate(Ew)


# --- staleness and loading -------------------------------------------------------------------------------
def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def staleness(snapshot, params: Params, meta: dict) -> str | None:
    """Why a build described by ``meta`` does not serve ``snapshot`` with ``params`` (None: it does)."""
    if meta.get("format") != INDEX_FORMAT:
        return f"index format {meta.get('format')!r} is not {INDEX_FORMAT} (rebuild it)"
    if meta.get("params_hash") != params.index_hash():
        stored = meta.get("params", {})
        current = params.to_dict()
        changed = [f"{k} {stored.get(k)!r} -> {current[k]!r}" for k in INDEX_FIELDS if stored.get(k) != current[k]]
        return "parameters changed: " + (", ".join(changed) if changed else "index hash differs")
    built = set(meta.get("grasp_ids", ()))
    now = set(snapshot.grasp_ids)
    added, removed = len(now - built), len(built - now)
    parts = []
    if added:
        parts.append(_plural(added, "grasp") + " added")
    if removed:
        parts.append(_plural(removed, "grasp") + " removed")
    if parts:
        return ", ".join(parts) + " since the index was built"
    return None


def _build_hint(snapshot) -> str:
    """The command that rebuilds this snapshot's library, with its real path (users copy it)."""
    path = getattr(snapshot, "path", None)
    return f"grasplib index build --library {shlex.quote(str(path)) if path is not None else 'DIR'}"


def index_status(snapshot, params: Params = DEFAULT) -> tuple[str, str]:
    """(state, reason): state is ``"fresh"``, ``"stale"`` or ``"missing"``; reason says why, for people."""
    state = read_state(snapshot)
    if state is None:
        n = len(snapshot.grasp_ids)
        return "missing", f"no index built ({_plural(n, 'grasp')}); run: {_build_hint(snapshot)}"
    why = staleness(snapshot, params, state.staleness_meta())
    if why is not None:
        return "stale", why
    built = state.meta.get("built_at", "")
    extra = f"; {_plural(state.n_segments, 'segment')}"
    est = state.meta.get("estimator") or {}
    if est:
        extra += (f"; denominators ESTIMATED from a {est['sample']:.3g} sample (unbiased; relative standard "
                  f"error of the weights' denominators: median {est['rse_median']:.2%}, 95th percentile "
                  f"{est['rse_p95']:.2%}, max {est['rse_max']:.2%})")
    pre = state.meta.get("prefilter") or {}
    if pre.get("kind"):
        extra += f"; pre-filter {pre['kind']}"
        if pre.get("recall_at_5") is not None:
            extra += f" (descriptor recall@5 {pre['recall_at_5']:.3f} against exhaustive)"
    return "fresh", f"{_plural(state.n_poses, 'pose')} indexed" + (f" at {built}" if built else "") + extra


def load_index(snapshot, params: Params = DEFAULT, workers: int | None = None) -> LibraryIndex:
    """The snapshot's index build (its segments merged), checked fresh for ``params``.

    ``workers``: threads its scoring uses (``LibraryIndex.workers``; None: grasplib.matching.WORKERS).

    Raises
    ------
    StaleIndexError
        naming why: no index; parameters changed (which fields); grasps added or removed (how many).
    """
    state = read_state(snapshot)
    if state is None:
        raise StaleIndexError(f"library has no index; run: {_build_hint(snapshot)}",
                              path=getattr(snapshot, "path", None))
    why = staleness(snapshot, params, state.staleness_meta())
    if why is not None:
        raise StaleIndexError(f"index is stale: {why}; run: {_build_hint(snapshot)}",
                              path=getattr(snapshot, "path", None))
    arrays, meta = state.merged(params)
    return LibraryIndex(arrays, meta, region_loader=_RegionLoader(snapshot, params), workers=workers)


# --- segments: reading ----------------------------------------------------------------------------------
#: arrays of one pose in a segment / of one feature row; concatenated over segments on read
_POSE_ARRAYS = ("grasp_ids", "object_ids", "regions", "eps")
_ROW_ARRAYS = ("pose_feats", "pose_pairs", "numerator", "denominator", "feat_bin", "feat_cell_dist")


class IndexState:
    """The stored index of a snapshot: its segments read and concatenated, their changes applied.

    Rows (pose features) and poses are numbered over every segment in order, including poses a later
    segment removed ("dead" until compaction).

    Attributes
    ----------
    meta : the root artefact's metadata ; names : segment artefact names, in order
    grasp_ids, object_ids, regions : (P,) str arrays over every stored pose ; alive : (P,) bool
    offsets : (P + 1,) int64 ; feats (R, 3) ; pairs (R, 2) ; eps (P,) ; numerator, denominator (R,) int64
    (as stored: :meth:`current_denominators` applies later segments) ; feat_bin (R,) ; cells:
    ``cell_centres`` (M, 3), ``feat_cell`` (R,) (global),
    ``feat_cell_dist`` (R,) ; bin_centres (B, 3)
    """

    def __init__(self, meta: dict, names: list, parts: list, root_arrays):
        self.meta, self.names = meta, list(names)
        self._parts = parts
        self._graph = None
        cat = lambda k, **kw: np.concatenate([np.asarray(p[k], **kw) for p in parts]) if parts else None  # noqa
        self.grasp_ids = cat("grasp_ids").astype(str) if parts else np.zeros(0, str)
        self.object_ids = cat("object_ids").astype(str) if parts else np.zeros(0, str)
        self.regions = cat("regions").astype(str) if parts else np.zeros(0, str)
        self.eps = cat("eps", dtype=np.float64) if parts else np.zeros(0)
        counts = [np.diff(np.asarray(p["pose_offsets"], np.int64)) for p in parts]
        self.offsets = np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int64) if parts \
            else np.zeros(1, np.int64)
        R = int(self.offsets[-1])
        self.feats = cat("pose_feats", dtype=np.float64).reshape(-1, 3) if parts else np.zeros((0, 3))
        #: segment number of every stored pose; segment that removed it (a large number while alive)
        self.segment_of = np.concatenate([np.full(len(p["eps"]), k, np.int64) for k, p in enumerate(parts)]) \
            if parts else np.zeros(0, np.int64)
        self.removed_in = np.full(len(self.grasp_ids), np.iinfo(np.int64).max, np.int64)
        for k, p in enumerate(parts):
            self.removed_in[np.asarray(p["removed"], np.int64)] = k  # global pose numbers
        self.alive = self.removed_in == np.iinfo(np.int64).max
        self._den_done = len(parts) <= 1
        self.bin_centres = np.asarray(root_arrays["bin_centres"], np.float64).reshape(-1, 3)
        assert len(self.feats) == R

    # the arrays an update does not need are read on first use
    def _cat(self, key, dtype, shape=(-1,)) -> np.ndarray:
        if not self._parts:
            return np.zeros((0,) + tuple(shape[1:]), dtype)
        return np.concatenate([np.asarray(p[key], dtype) for p in self._parts]).reshape(shape)

    @functools.cached_property
    def pairs(self) -> np.ndarray:
        return self._cat("pose_pairs", np.int32, (-1, 2))

    @functools.cached_property
    def numerator(self) -> np.ndarray:
        return self._cat("numerator", np.int64)

    @functools.cached_property
    def denominator(self) -> np.ndarray:
        # float64 estimates when the build sampled them (params.index_den_sample < 1), else int64 counts
        kinds = {np.asarray(p["denominator"]).dtype.kind for p in self._parts}
        return self._cat("denominator", np.float64 if "f" in kinds else np.int64)

    @functools.cached_property
    def feat_bin(self) -> np.ndarray:
        return self._cat("feat_bin", np.int64)

    @functools.cached_property
    def feat_cell_dist(self) -> np.ndarray:
        return self._cat("feat_cell_dist", np.float64)

    @functools.cached_property
    def _cells(self) -> tuple[np.ndarray, np.ndarray]:
        centres, cells, base = [], [], 0
        for p in self._parts:
            c = np.asarray(p["cell_centres"], np.float64).reshape(-1, 3)
            centres.append(c)
            cells.append(np.asarray(p["feat_cell"], np.int64) + base)
            base += len(c)
        if not centres:
            return np.zeros((0, 3)), np.zeros(0, np.int64)
        return np.concatenate(centres), np.concatenate(cells)

    @property
    def cell_centres(self) -> np.ndarray:
        return self._cells[0]

    @property
    def feat_cell(self) -> np.ndarray:
        return self._cells[1]

    @property
    def n_segments(self) -> int:
        return len(self.names)

    def current_denominators(self) -> np.ndarray:
        """(R,) int64 denominators as of now: each segment stores its rows' counts as of its own build; the
        changes made by later segments are counted here (lazily, so an update writes only what it adds).

        A row of segment s gains the features of poses in later segments that are still alive, and loses
        those of poses of segments up to s that a later segment removed (exact integer counts, the same
        kernels as a build). The cost is one tree query per stored row against the (few) changed features,
        per segment with later ones; compaction stores the result and makes it free.
        """
        if self._den_done:
            return self.denominator
        from .counting import counts  # compiled kernels: loaded only for a segmented index

        den = self.denominator.copy()
        pose_of_row = np.repeat(np.arange(len(self.grasp_ids)), np.diff(self.offsets))
        eps_rows = self.eps[pose_of_row]
        seg_row = self.segment_of[pose_of_row]
        alive_row = self.alive[pose_of_row]
        removed_row = self.removed_in[pose_of_row]
        for s in range(self.n_segments - 1):
            rows = np.flatnonzero((seg_row == s) & alive_row)
            if len(rows) == 0:
                continue
            later = np.flatnonzero((seg_row > s) & alive_row)
            gone = np.flatnonzero((seg_row <= s) & (removed_row > s) & ~alive_row)
            q, e = self.feats[rows], eps_rows[rows]
            den[rows] += counts(self.feats[later], q, e) - counts(self.feats[gone], q, e)
        self.__dict__["denominator"], self._den_done = den, True
        return den

    def graph(self):
        """The stored HNSW descriptor graph (serialised FAISS bytes), or None for a flat pre-filter."""
        return self._graph

    @property
    def live(self) -> np.ndarray:
        """(D,) global numbers of the live poses, in index order."""
        return np.flatnonzero(self.alive)

    @property
    def n_poses(self) -> int:
        return int(self.alive.sum())

    @property
    def n_features(self) -> int:
        live = self.live
        return int((self.offsets[live + 1] - self.offsets[live]).sum())

    @property
    def live_grasp_ids(self) -> list:
        return self.grasp_ids[self.alive].tolist()

    def staleness_meta(self) -> dict:
        """What :func:`staleness` compares: format, parameters and the live grasp ids."""
        return {"format": self.meta.get("format"), "params_hash": self.meta.get("params_hash"),
                "params": self.meta.get("params", {}), "grasp_ids": self.live_grasp_ids}

    def merged(self, params: Params) -> tuple[dict, dict]:
        """Arrays and meta of the live index, as a single build would have them (for :class:`LibraryIndex`).

        Weights are computed here from the merged counts (Eq. 5 with A6), and the pre-filter's descriptors
        from the stored bin of every row, so they always reflect every segment.
        """
        from .matching import segment_sums

        live = self.live
        every = len(live) == len(self.grasp_ids)  # nothing removed: the stored arrays are used as they are
        rows = slice(None) if every else rows_of(self.offsets, live)
        offsets = self.offsets if every else subset_offsets(self.offsets, live)
        num, den = self.numerator[rows], self.current_denominators()[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            w = num.astype(np.float64) / (den.astype(np.float64) + float(params.denominator_smoothing))
        bad = ~np.isfinite(w)
        if bad.any():  # the same cap as index.weights.weights_from_counts
            w[bad] = num[bad].astype(np.float64)
        W = segment_sums(w, offsets)
        arrays = {
            "grasp_keys": np.array([grasp_key(g) for g in self.grasp_ids[live]], dtype=np.int64),
            "pose_offsets": offsets, "pose_feats": self.feats[rows], "pose_pairs": self.pairs[rows],
            "eps": self.eps[live], "numerator": num, "denominator": den, "weights": w, "W": W,
        }
        if len(self.bin_centres):
            arrays.update(_prefilter(self, rows, offsets, w, W))
        meta = dict(self.meta)
        meta.update(grasp_ids=self.grasp_ids[live].tolist(), object_ids=self.object_ids[live].tolist(),
                    regions=self.regions[live].tolist(), n_poses=len(live), n_features=len(num))
        return arrays, meta


def _faiss_index(faiss, arrays):
    """The FAISS index of an index's arrays: the stored one, or (``faiss_index`` empty: see :func:`_prefilter`)
    the flat inner-product index of the descriptors."""
    stored = np.asarray(arrays["faiss_index"], np.uint8)
    if len(stored):
        return faiss.deserialize_index(stored)
    desc = np.ascontiguousarray(arrays["descriptors"], dtype=np.float32)
    index = faiss.IndexFlatIP(desc.shape[1])
    if len(desc):
        index.add(desc)
    return index


def _prefilter(state: IndexState, rows, offsets, w, W) -> dict:
    """Pre-filter arrays of the merged index: descriptors from the stored bins, cells of every segment.

    Without a stored HNSW graph the FAISS index is the flat inner-product index of the descriptors; it is
    left empty here (``faiss_index`` of length 0) and built from them on first use
    (:meth:`LibraryIndex._load_prefilter`): a library too small for the pre-filter never imports faiss.
    """
    B = len(state.bin_centres)
    counts = np.diff(offsets)
    D = len(counts)
    pose_of_row = np.repeat(np.arange(D), counts)
    zero = W <= 0  # scored with uniform weights (grasplib.matching): describe them that way
    ww = np.where(zero[pose_of_row], 1.0, w)
    norm = np.where(zero, counts, W).astype(np.float64)
    h = np.bincount(pose_of_row * B + state.feat_bin[rows], weights=ww, minlength=D * B).reshape(D, B)
    desc = (h / np.maximum(norm, 1e-300)[:, None]).astype(np.float32)
    graph = state.graph()
    if graph is not None:
        import faiss

        # the HNSW graph of the last full build or compaction: ids are global pose numbers then; now rows
        # of the merged index (-1: removed since). Poses appended since are not in it: the cell ranking and
        # the exact bound reach them (docs/index.md, "The pre-filter")
        index = faiss.deserialize_index(np.asarray(graph, np.uint8))
        ids = faiss.vector_to_array(index.id_map).astype(np.int64)
        merged_row = np.full(len(state.grasp_ids), -1, np.int64)
        merged_row[state.live] = np.arange(len(state.live))
        faiss.copy_array_to_vector(merged_row[ids], index.id_map)
        index.construct_rev_map()
    else:
        index = None  # the flat index of desc, built on first use
    if state.n_segments == 1 and isinstance(rows, slice):  # one segment, nothing removed: cells as stored
        centres, feat_cell = state.cell_centres, state.feat_cell
    else:  # drop the cells only removed poses used (duplicates across segments are harmless)
        used = np.unique(state.feat_cell[rows])
        remap = np.full(len(state.cell_centres), -1, np.int64)
        remap[used] = np.arange(len(used))
        centres, feat_cell = state.cell_centres[used], remap[state.feat_cell[rows]]
    return {"bin_centres": state.bin_centres, "descriptors": desc,
            "faiss_index": (np.zeros(0, np.uint8) if index is None
                            else np.asarray(faiss.serialize_index(index), dtype=np.uint8)),
            "cell_centres": centres, "feat_cell": feat_cell, "feat_cell_dist": state.feat_cell_dist[rows]}


def read_state(snapshot) -> IndexState | None:
    """The stored index of a snapshot (None when there is none, or only an index of an older format)."""
    root = snapshot.index(INDEX_NAME)
    if root is None:
        return None
    meta = root.meta
    if meta.get("format") != INDEX_FORMAT:
        return _OldFormat(meta)
    names = list(meta.get("segments", ()))
    parts = []
    for name in names + _graph_name(meta):
        art = snapshot.index(name)
        if art is None:
            raise StaleIndexError(f"index segment {name!r} listed by {INDEX_NAME!r} is missing (run: "
                                  f"{_build_hint(snapshot)} --force)", path=getattr(snapshot, "path", None))
        parts.append(art.arrays)
    graph = parts.pop()["faiss_index"] if _graph_name(meta) else None
    state = IndexState(meta, names, parts, root.arrays)
    state._graph = graph
    return state


def _graph_name(meta: dict) -> list:
    name = (meta.get("prefilter") or {}).get("artefact")
    return [name] if name else []


class _OldFormat:
    """A stored index of another format: stale (rebuilt in full), never read."""

    n_segments = 0
    n_poses = 0
    n_features = 0
    names: list = []

    def __init__(self, meta):
        self.meta = {"format": meta.get("format")}

    def staleness_meta(self) -> dict:
        return self.meta


class _RegionLoader:
    """Samples an object region (same seed, same result) once per loader, and caches it."""

    def __init__(self, snapshot, params: Params):
        self.snapshot, self.params = snapshot, params
        self._cache: dict = {}

    def __call__(self, object_id: str, region: str) -> QueryFeatures:
        key = (object_id, region)
        if key not in self._cache:
            self._cache[key] = sample_region(self.snapshot.objects[object_id], region, self.params)
        return self._cache[key]


def sample_region(obj, region: str, params: Params) -> QueryFeatures:
    """Sample an :class:`~grasplib.records.ObjectRecord`'s region with its own seed (:func:`region_rng`)."""
    from .mesh import mesh_from_record

    # snapshots do not re-validate records on read (too slow); a damaged segment shows up here first
    if not np.isfinite(obj.vertices).all():
        raise RecordError(f"object {obj.name!r} has NaN or infinite vertices: the library is damaged "
                          "(run: grasplib validate)", record=obj.id)
    mesh = mesh_from_record(obj)
    return QueryFeatures(mesh, obj.region_mask(region), params, region_rng(params, obj.id, region))


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def stored_params(snapshot) -> Params | None:
    """The :class:`Params` the snapshot's index was built with, or None when there is no usable index.

    Used where a caller gives no parameters (``grasplib.query``, the CLI without ``--params``), so that an
    index tuned from Python is served with the parameters it was built with instead of being refused as stale.
    """
    art = snapshot.index(INDEX_NAME)
    if art is None or "params" not in art.meta:
        return None
    try:
        return Params.from_dict(art.meta["params"])
    except (TypeError, ValueError) as e:  # written by another grasplib version: its fields differ from ours
        log.warning("parameters stored with the index are not readable by this version (%s); using defaults", e)
        return None

"""Reading a stored index build: its segments, freshness, merging them for retrieval.

An index build (written by ``index.build``) is the artefact :data:`INDEX_NAME` of a library snapshot and the
segments it lists. Object region samples are not stored: they are re-created from their seed
(:func:`region_rng`) when needed. :func:`load_index` checks that the build matches the snapshot's grasps and
the parameters (else :class:`~grasplib.errors.StaleIndexError` says why) and returns a
:class:`grasplib.query.retrieval.LibraryIndex`, whose ``score`` ranks every pose by E^w (Eq. 3) against a
query's features (the scoring is the query stage's: :mod:`grasplib.query.retrieval`).

:class:`QueryFeatures` samples a query mesh (or a region of it) exactly as the index samples its objects.
"""
from __future__ import annotations

import functools
import logging
import shlex
import zlib
from collections.abc import Mapping
from datetime import datetime, timezone
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .errors import QueryError, RecordError, StaleIndexError
from .features import n_object_features, object_features
from .matching import feature_tree, rows_of, subset_offsets
from .mesh import surface_area
from .params import DEFAULT, INDEX_FIELDS, Params
from .sampling import sample_oriented_points

if TYPE_CHECKING:
    from .query.retrieval import LibraryIndex

log = logging.getLogger(__name__)

#: name of the main index artefact of a library
INDEX_NAME = "main"
#: version of the index artefact's layout (bumped when the arrays change meaning); 2: append-only segments
INDEX_FORMAT = 2
#: segment artefacts are named ``main.000001``, ``main.000002``, ... (listed by the root artefact ``main``)
SEGMENT_PREFIX = INDEX_NAME + "."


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


def grasp_keys(grasp_ids) -> np.ndarray:
    """:func:`grasp_key` of many ids at once, vectorised (no Python loop over the poses).

    Parameters
    ----------
    grasp_ids : sequence of str
        Grasp ids (16 hex digits; other forms go through :func:`grasp_key` one by one).

    Returns
    -------
    (n,) int64
        The keys, in the order of the ids.
    """
    a = np.asarray(grasp_ids)
    if a.ndim != 1 or a.dtype.kind != "U" or a.dtype.itemsize != 64 or not len(a) \
            or (np.char.str_len(a) != 16).any():
        return np.array([grasp_key(str(g)) for g in a.tolist()], dtype=np.int64).reshape(len(a))
    c = np.ascontiguousarray(a).view(np.uint32).reshape(len(a), 16)
    low = c | 32  # ASCII letters to lower case (digits are unchanged by it)
    digit, letter = (c >= 48) & (c <= 57), (low >= 97) & (low <= 102)
    if not (digit | letter).all():
        raise ValueError("grasp ids must be hexadecimal")
    nib = np.where(digit, c - 48, low - 87).astype(np.uint64)
    key = np.zeros(len(a), np.uint64)
    for k in range(16):  # 16 digits, vectorised over the ids
        key = (key << np.uint64(4)) | nib[:, k]
    return key.view(np.int64)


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
    built_ids, now_ids = meta.get("grasp_ids", ()), snapshot.grasp_ids
    if isinstance(built_ids, list) and built_ids == now_ids:  # the usual case, in one list comparison
        return None
    built = set(built_ids)
    now = set(now_ids)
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


def load_index(snapshot, params: Params = DEFAULT, workers: int | None = None) -> "LibraryIndex":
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
    from .query.retrieval import LibraryIndex

    arrays, meta = state.merged(params)
    return LibraryIndex(arrays, meta, region_loader=_RegionLoader(snapshot, params), workers=workers,
                        params=params)


def __getattr__(name: str):
    # LibraryIndex moved to the query stage (grasplib.query.retrieval); the old name still works
    if name == "LibraryIndex":
        from .query.retrieval import LibraryIndex

        return LibraryIndex
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        self.grasp_ids = self._cat("grasp_ids", str)
        self.object_ids = self._cat("object_ids", str)
        self.regions = self._cat("regions", str)
        self.eps = self._cat("eps", np.float64)
        counts = [np.diff(np.asarray(p["pose_offsets"], np.int64)) for p in parts]
        self.offsets = np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int64) if parts \
            else np.zeros(1, np.int64)
        #: segment number of every stored pose; segment that removed it (a large number while alive)
        self.segment_of = np.concatenate([np.full(len(p["eps"]), k, np.int64) for k, p in enumerate(parts)]) \
            if parts else np.zeros(0, np.int64)
        self.removed_in = np.full(len(self.grasp_ids), np.iinfo(np.int64).max, np.int64)
        for k, p in enumerate(parts):
            self.removed_in[np.asarray(p["removed"], np.int64)] = k  # global pose numbers
        self.alive = self.removed_in == np.iinfo(np.int64).max
        self._den_done = len(parts) <= 1
        self.bin_centres = np.asarray(root_arrays["bin_centres"], np.float64).reshape(-1, 3)

    @functools.cached_property
    def feats(self) -> np.ndarray:
        """(R, 3) float64 pose features of every stored row."""
        feats = self._cat("pose_feats", np.float64, (-1, 3))
        assert len(feats) == int(self.offsets[-1])
        return feats

    # the arrays an update does not need are read on first use
    def _cat(self, key, dtype, shape=(-1,)) -> np.ndarray:
        if not self._parts:
            return np.zeros((0,) + tuple(shape[1:]), dtype)
        if len(self._parts) == 1:  # one segment: its array as read (no copy)
            return np.asarray(self._parts[0][key]).astype(dtype, copy=False).reshape(shape)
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
        """(R,) descriptor bin of every row, in its stored integer dtype (int16: no widened copy of R rows)."""
        kinds = {np.asarray(p["feat_bin"]).dtype for p in self._parts}
        return self._cat("feat_bin", kinds.pop() if len(kinds) == 1 else np.int64)

    @functools.cached_property
    def feat_cell_dist(self) -> np.ndarray:
        return self._cat("feat_cell_dist", np.float64)

    @functools.cached_property
    def _cells(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self._parts) == 1:  # one segment: its arrays as read (no copies of R rows)
            p = self._parts[0]
            return (np.asarray(p["cell_centres"], np.float64).reshape(-1, 3),
                    np.asarray(p["feat_cell"]).astype(np.int64, copy=False))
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
        den = self.denominator.copy()
        # segment s holds the contiguous rows seg_rows[s]:seg_rows[s + 1] (poses are stored in segment order)
        seg_poses = np.searchsorted(self.segment_of, np.arange(self.n_segments + 1))
        seg_rows = self.offsets[seg_poses]
        t_rows = None
        for s in range(self.n_segments - 1):
            r0, r1 = int(seg_rows[s]), int(seg_rows[s + 1])
            if r1 == r0:
                continue
            # gained: the live poses of later segments; lost: poses up to s that a later segment removed
            later = np.flatnonzero((self.segment_of > s) & self.alive)
            gone = np.flatnonzero((self.segment_of <= s) & (self.removed_in > s) & ~self.alive)
            if not len(later) and not len(gone):
                continue
            if t_rows is None:  # compiled kernels (numba, ~0.3 s to import): only when a count changes
                from .counting import counts, row_thresholds

                t_rows = row_thresholds(self.eps, self.offsets)
            q, t = self.feats[r0:r1], t_rows[r0:r1]  # views; rows of dead poses are counted and never used
            for poses, sign in ((later, 1), (gone, -1)):
                if len(poses):
                    den[r0:r1] += sign * counts(self.feats[rows_of(self.offsets, poses)], q, t=t)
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

    def stored_base(self) -> dict | None:
        """The weights, W and descriptors stored with the index, when they are the merged state's.

        A full build and a compaction store them in their one segment (:data:`BASE_ARRAYS`); they are the
        live index's as long as it is that one segment (a later segment changes the denominators, hence the
        weights). None otherwise, and for an index written before they were stored: they are computed then.
        """
        if len(self._parts) != 1 or not self.alive.all():
            return None
        p = self._parts[0]
        if not all(k in p for k in BASE_ARRAYS):
            return None
        return {k: p[k] for k in BASE_ARRAYS}

    def merged(self, params: Params) -> tuple[dict, dict]:
        """Arrays and meta of the live index, as a single build would have them (for :class:`LibraryIndex`).

        Weights are computed here from the merged counts (Eq. 5 with A6), and the pre-filter's descriptors
        from the stored bin of every row, so they always reflect every segment; an index of one segment
        stores both (:meth:`stored_base`: the same values, read instead of recomputed from the 17.8 M rows
        of a 100k-pose library).
        """
        live = self.live
        every = len(live) == len(self.grasp_ids)  # nothing removed: the stored arrays are used as they are
        rows = slice(None) if every else rows_of(self.offsets, live)
        offsets = self.offsets if every else subset_offsets(self.offsets, live)
        base = self.stored_base()
        if base is None:
            num, den = self.numerator[rows], self.current_denominators()[rows]
            w = live_weights(num, den, params)
            W = weight_sums(w, offsets)
            desc = None
        else:
            num, den = (lambda: self.numerator), (lambda: self.denominator)  # read only if used
            w = np.asarray(base["weights"]).astype(np.float64, copy=False)
            W = np.asarray(base["W"]).astype(np.float64, copy=False)
            desc = np.asarray(base["descriptors"]).astype(np.float32, copy=False)
        # what a pre-filtered query does not need (all features, the contact pairs, the keys) is made on use
        arrays = LazyMapping({
            "grasp_keys": lambda: grasp_keys(self.grasp_ids[live]),
            "pose_offsets": offsets, "pose_feats": lambda: self.feats[rows], "pose_pairs": lambda: self.pairs[rows],
            "eps": self.eps[live], "numerator": num, "denominator": den, "weights": w, "W": W,
        })
        if len(self.bin_centres):
            arrays.update(_prefilter(self, rows, offsets, w, W, desc))
        meta = dict(self.meta)
        meta.update(grasp_ids=self.grasp_ids[live].tolist(), object_ids=self.object_ids[live].tolist(),
                    regions=self.regions[live].tolist(), n_poses=len(live), n_features=len(w))
        return arrays, meta


#: arrays a full build or a compaction stores in its one segment: the live index's weights (R,) float64, W
#: (P,) float64 and descriptors (P, B) float32, exactly as :meth:`IndexState.merged` computes them
BASE_ARRAYS = ("weights", "W", "descriptors")


def live_weights(num: np.ndarray, den: np.ndarray, params: Params) -> np.ndarray:
    """w_ik = num / (den + smoothing) (Eq. 5 with A6), as every reader of an index computes it.

    Parameters
    ----------
    num, den : (R,) numerator and denominator counts (int64; den float64 when estimated)
    params : Params (``denominator_smoothing``)

    Returns
    -------
    (R,) float64 weights; a 0/0 or x/0 (smoothing 0) is capped at the numerator, as
    ``index.weights.weights_from_counts`` does
    """
    num = np.asarray(num)
    with np.errstate(divide="ignore", invalid="ignore"):
        # the same float64 values as num.astype(float64) / (den.astype(float64) + smoothing), without two
        # temporary copies of R rows (int64 counts < 2**53 convert exactly)
        w = np.true_divide(num, np.add(den, float(params.denominator_smoothing), dtype=np.float64),
                           dtype=np.float64)
    bad = ~np.isfinite(w)
    if bad.any():  # the same cap as index.weights.weights_from_counts
        w[bad] = num[bad].astype(np.float64)
    return w


def weight_sums(w: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(D,) W_i = Σ_k w_ik (Eq. 4) of the poses of ``offsets`` ((D + 1,) int64)."""
    from .matching import segment_sums

    return segment_sums(w, offsets)


def descriptors_of(feat_bin: np.ndarray, offsets: np.ndarray, w: np.ndarray, W: np.ndarray, n_bins: int) -> np.ndarray:
    """(D, B) float32 pre-filter descriptors ``h_ib`` of the poses of ``offsets`` from each row's bin.

    Parameters
    ----------
    feat_bin : (R,) integer descriptor bin of every row ; offsets : (D + 1,) int64
    w : (R,) float64 weights ; W : (D,) float64 their sums ; n_bins : B

    Returns
    -------
    (D, B) float32 weight histograms (rows sum to 1; uniform weights where W_i = 0)
    """
    counts = np.diff(offsets)
    D = len(counts)
    pose_of_row = np.repeat(np.arange(D), counts)
    zero = W <= 0  # scored with uniform weights (grasplib.matching): describe them that way
    ww = np.where(zero[pose_of_row], 1.0, w) if zero.any() else w
    norm = np.where(zero, counts, W).astype(np.float64)
    h = np.bincount(pose_of_row * n_bins + feat_bin, weights=ww, minlength=D * n_bins).reshape(D, n_bins)
    return (h / np.maximum(norm, 1e-300)[:, None]).astype(np.float32)


class LazyMapping(Mapping):
    """``name -> array`` where a value given as a zero-argument callable is computed on first access (cached)."""

    def __init__(self, values: dict):
        self._values = dict(values)

    def __getitem__(self, key):
        v = self._values[key]
        if callable(v):
            v = self._values[key] = v()
        return v

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __contains__(self, key) -> bool:  # without computing the value
        return key in self._values

    def update(self, other: dict) -> None:
        self._values.update(other)


def _prefilter(state: IndexState, rows, offsets, w, W, desc=None) -> dict:
    """Pre-filter arrays of the merged index: descriptors from the stored bins (or ``desc``, stored with the
    index: :meth:`IndexState.stored_base`), cells of every segment.

    Without a stored HNSW graph the FAISS index is the flat inner-product index of the descriptors; it is
    left empty here (``faiss_index`` of length 0) and built from them on first use
    (:meth:`grasplib.query.retrieval.LibraryIndex._load_prefilter`): a library too small for the pre-filter
    never imports faiss.
    """
    if desc is None:
        desc = descriptors_of(state.feat_bin[rows], offsets, w, W, len(state.bin_centres))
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
    # every segment's cells, duplicates included: a cell only removed poses used costs one tree point of the
    # query's cell search and bounds nothing (no unique over the rows: ~1 s at 2M rows)
    centres = state.cell_centres
    feat_cell = state.feat_cell if isinstance(rows, slice) else state.feat_cell[rows]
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

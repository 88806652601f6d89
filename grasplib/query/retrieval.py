"""Retrieval: E (Eq. 1) and E^w (Eq. 3) of every library pose against a query, with the exact pre-filter.

The query stage's first step (docs/query.md, docs/index.md "The pre-filter"). A :class:`LibraryIndex` is
what :func:`grasplib.indexdata.load_index` returns for a library snapshot (the stored index build, its
segments merged); :meth:`LibraryIndex.score` ranks the poses by E^w against a query's features
(:class:`grasplib.indexdata.QueryFeatures`, sampled exactly as the index samples its objects).

In a large library (``params.prefilter_min_poses``) only the poses an exact lower bound cannot rule out are
scored: the best ``max(params.prefilter_candidates, 4·top)`` by the descriptors first, then the next best by
them and the others in increasing order of their feature cells' bound, screened (a pose whose partial bound
reaches the ``top``-th best exact score is dropped), until the bound reaches that score. The result equals
exhaustive scoring, bit for bit (docs/index.md "The pre-filter").
"""
from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..errors import QueryError, StaleIndexError
from ..matching import feature_tree, nn_distances, rows_of, scores_from_distances, segment_sums, subset_offsets
from ..params import DEFAULT, Params

log = logging.getLogger(__name__)


def _as_tree(query) -> cKDTree:
    if isinstance(query, cKDTree):
        return query
    if hasattr(query, "tree") and hasattr(query, "feats"):  # a QueryFeatures
        return query.tree
    feats = np.asarray(query, np.float64)
    return feature_tree(feats)


#: the pre-filter's bounded searches look this many times the current K-th best score τ far: beyond it a
#: distance only needs to be known to be large. The cells' bound loses little as long as REACH·τ exceeds
#: τ plus a cell's half-diagonal (0.17 mm, ~1.6 τ on the families library), and there 4 saves ~30 % of the cell
#: search. Speed only: the result is exact whatever it is
REACH = 4.0
#: a screened pose's features are searched in rounds: first those whose weight times bound slack is at least
#: the first factor times the pose's mean, then the second, ..., then the rest, the poses whose bound reaches τ
#: dropped after each (families library, windex bottle: 1655 poses screened, 36k of their 334k features
#: searched, against 61k with the one round (2,) and all 334k unscreened; 10k replicas, power drill: 152k
#: against 282k). Speed only: the result is exact whatever they are
SCREEN_ROUNDS = (4.0, 2.0, 1.0, 0.5)
#: the best poses by the descriptors, this fraction of the library, are screened before the cells are searched
#: (to lower τ, which shortens the cells' search). Speed only: the result is exact whatever it is
PRESCREEN = 1 / 16
#: ... until a doubling batch of them lowers τ by less than this fraction: then the descriptors' order has run
#: dry and the cells take over (100k replica poses, 17 near-copies of each grasp: τ fell 1 % over 6,250
#: prescreened poses, whose 420k feature searches were a third of the retrieval; the rule stops them after a
#: few batches: rows searched windex / drill / banana 392k / 765k / 591k -> 217k / 432k / 257k, while on 17
#: jittered tiles of the families library, where τ keeps falling, it keeps the prescreen that shortens the cell
#: search). Speed only: the result is exact whatever it is
PRESCREEN_STALL = 0.01
#: the bound of every pose is summed over blocks of about this many feature rows (cache-sized temporaries,
#: instead of arrays of all 17.8 M rows at 100k poses). Speed only: the bounds are the same whatever it is
BOUND_BLOCK = 1 << 16


@dataclass
class Ranking:
    """The poses scored against a query, best first (what :meth:`LibraryIndex.rank` returns).

    Plain arrays, so that a query does not import pandas (:meth:`to_frame` does, for the DataFrame API).

    Attributes
    ----------
    pose : (k,) int64 rows ; E, Ew : (k,) float64 (metres), sorted by ``Ew`` then ``pose``
    grasp_id, object_id, region : lists of length k
    attrs : ``n_scored`` (poses scored exactly) and ``prefilter`` (bool)
    """

    pose: np.ndarray
    grasp_id: list
    object_id: list
    region: list
    E: np.ndarray
    Ew: np.ndarray
    attrs: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.pose)

    def to_frame(self):
        """The ranking as a DataFrame (columns ``pose``, ``grasp_id``, ``object_id``, ``region``, ``E``, ``Ew``)."""
        import pandas as pd

        df = pd.DataFrame({"pose": self.pose, "grasp_id": self.grasp_id, "object_id": self.object_id,
                           "region": self.region, "E": self.E, "Ew": self.Ew})
        df.attrs.update(self.attrs)
        return df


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

    def __init__(self, arrays: Mapping, meta: dict, region_loader=None, workers: int | None = None,
                 params: Params = DEFAULT):
        #: threads of the scoring tree queries (None: grasplib.matching.WORKERS; -1: every core)
        self.workers = workers
        #: the parameters it was loaded with (the pre-filter's thresholds are read from them)
        self.params = params
        self.meta = dict(meta)
        self.grasp_ids = list(meta["grasp_ids"])
        self.object_ids = list(meta["object_ids"])
        self.regions = list(meta["regions"])
        self.offsets = np.asarray(arrays["pose_offsets"], np.int64)
        self.weights = np.asarray(arrays["weights"], np.float64)
        self.W = np.asarray(arrays["W"], np.float64)
        self.eps = np.asarray(arrays["eps"], np.float64)
        self._arrays = arrays
        self._region_loader = region_loader
        self._prefilter = None
        if len(self.offsets) != len(self.grasp_ids) + 1:
            raise StaleIndexError(f"index has {len(self.offsets) - 1} poses but names {len(self.grasp_ids)}")

    # the arrays a pre-filtered query reads only in part are read on first use (``arrays`` may be lazy)
    @functools.cached_property
    def feats(self) -> np.ndarray:
        """(N, 3) float64 pose features, metres."""
        return np.asarray(self._arrays["pose_feats"], np.float64).reshape(-1, 3)

    @functools.cached_property
    def pairs(self) -> np.ndarray:
        """(N, 2) int32 contact indices of each pose feature."""
        return np.asarray(self._arrays["pose_pairs"]).reshape(-1, 2)

    @functools.cached_property
    def numerator(self) -> np.ndarray:
        """(N,) int64 numerator match counts."""
        return np.asarray(self._arrays["numerator"], np.int64)

    @functools.cached_property
    def denominator(self) -> np.ndarray:
        """(N,) denominator match counts: int64, or float64 estimates (``params.index_den_sample`` < 1)."""
        return np.asarray(self._arrays["denominator"])

    def _feature_rows(self, rows: np.ndarray) -> np.ndarray:
        """Pose features of the given rows (without reading the others when the arrays are lazy)."""
        if "feats" in self.__dict__:
            return self.feats[rows]
        rows_fn = getattr(self._arrays, "rows", None)
        if rows_fn is not None:
            return np.asarray(rows_fn("pose_feats", rows), np.float64).reshape(-1, 3)
        return self.feats[rows]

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

    def region_features(self, object_id: str, region: str):
        """The samples of an object region (a :class:`grasplib.indexdata.QueryFeatures`: the index's own, re-created
        from their seed, the ones the numerators used)."""
        if self._region_loader is None:
            raise QueryError("this index was loaded without access to its region samples")
        return self._region_loader(object_id, region)

    # --- scoring ------------------------------------------------------------------------------------
    def score(self, query, top: int | None = None, *, prefilter: bool | None = None, poses=None):
        """E (Eq. 1) and E^w (Eq. 3) of the library's poses against a query's features.

        Parameters
        ----------
        query : QueryFeatures, a cKDTree over the query's features, or their (q, 3) array
        top : keep the ``top`` best poses by E^w (None: all poses)
        prefilter : use the pre-filter (exact, see :mod:`index.descriptors`); default: when ``top`` is
            given and the library has at least ``params.prefilter_min_poses`` poses
        poses : optional row numbers to score (exhaustively) instead of the whole library

        Returns
        -------
        DataFrame sorted by ``Ew`` (ascending: best first) with columns ``pose`` (row), ``grasp_id``,
        ``object_id``, ``region``, ``E``, ``Ew`` (metres). ``df.attrs`` holds ``n_scored`` (poses scored
        exactly) and ``prefilter`` (bool). (:meth:`rank` gives the same without pandas.)
        """
        return self.rank(query, top, prefilter=prefilter, poses=poses).to_frame()

    def rank(self, query, top: int | None = None, *, prefilter: bool | None = None, poses=None) -> Ranking:
        """:meth:`score` as a :class:`Ranking` of plain arrays (the query's path: no pandas import).

        ``poses`` (row numbers) restricts the ranking to those poses: scored exhaustively (as :meth:`score`
        does), or with ``prefilter=True`` (and ``top``) the exact top ``top`` of them through the pre-filter
        (the query's near-copy leaders, ``params.collapse_copies``).
        """
        tree = _as_tree(query)
        n_allowed = self.n_poses if poses is None else len(poses)
        if prefilter is None:
            prefilter = (poses is None and top is not None and self.n_poses >= int(self.params.prefilter_min_poses)
                         and self.has_prefilter)
        if poses is not None and not (prefilter and top is not None and top < n_allowed):
            idx = np.asarray(poses, np.int64)
            E, Ew = self._exact(tree, idx)
            return self._frame(idx, E, Ew, top, n_scored=len(idx), used=False)
        if prefilter and top is not None and top < n_allowed:
            allowed = None
            if poses is not None:
                allowed = np.zeros(self.n_poses, bool)
                allowed[np.asarray(poses, np.int64)] = True
            idx, E, Ew = self._prefiltered(tree, int(top), allowed)
            return self._frame(idx, E, Ew, top, n_scored=len(idx), used=True)
        E, Ew = scores_from_distances(nn_distances(tree, self.feats, self.workers), self.weights, self.offsets,
                                      self.W)
        return self._frame(np.arange(self.n_poses), E, Ew, top, n_scored=self.n_poses, used=False)

    def _row_distances(self, tree, rows: np.ndarray, upper: float = np.inf) -> np.ndarray:
        """(len(rows),) NN distances of the given pose feature rows (:func:`grasplib.matching.nn_distances`).

        With the pre-filter loaded the rows are searched in the order of their feature cells (the cells are
        numbered in lexicographic order of their grid keys): neighbouring searches then share the tree's
        paths and cache lines, measured ~2x faster than pose order for 270k rows of a 600k-feature query. Each
        distance is the one a search in any order returns.
        """
        feats = self._feature_rows(rows)
        # a small batch runs in this thread (params.query_threads_above): starting threads costs more
        workers = self.workers if len(rows) >= int(self.params.query_threads_above) else 1
        if self._prefilter is None or len(rows) < 2:
            return nn_distances(tree, feats, workers, upper)
        order = np.argsort(self._prefilter["feat_cell"][rows], kind="stable")
        d = np.empty(len(rows))
        d[order] = nn_distances(tree, feats[order], workers, upper)
        return d

    def _exact(self, tree, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = rows_of(self.offsets, idx)
        return scores_from_distances(self._row_distances(tree, rows), self.weights[rows],
                                     subset_offsets(self.offsets, idx), self.W[idx])

    def _screened(self, tree, idx: np.ndarray, tau: float,
                  dc: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(poses, E, E^w): exact scores of the poses of ``idx`` that can score below the threshold ``tau``.

        Parameters
        ----------
        tree : cKDTree over the query's features
        idx : (n,) pose rows
        tau : the current threshold (the ``top``-th best exact score, with its margin)
        dc : (M,) the cells' distances (:meth:`_cell_distances`), or None (no bound yet: 0). They bound each
            feature's NN distance from below by ``max(0, D_c − r_k)`` (:meth:`_row_bounds`) and, when ``D_c``
            was not truncated, from above by ``D_c + r_k``, so a search can raise the bound by at most the
            slack ``D_c + r_k − bound_k``

        Returns
        -------
        The poses that can enter the top (the others are dropped, not returned) and their exact E, E^w.

        Notes
        -----
        A pose's E^w is at least its weighted mean of per-feature lower bounds, each the exact distance where
        searched, else ``bound``. The features that weigh most in the pose's slack (``w_k · slack_k`` at least
        :data:`SCREEN_ROUNDS` [0] times the pose's mean) are searched first, a pose whose bound then reaches
        ``tau`` dropped, then the next round's, ..., then the rest of the survivors'; every search looks only
        :data:`REACH`·τ
        far (a feature with nothing within it is at least that far, which is all a bound needs), and the
        survivors' unfound features are finally searched without limit, so every score returned is exact.
        """
        rows = rows_of(self.offsets, idx)
        cnt = np.diff(self.offsets)[idx]
        sub = np.concatenate([[0], np.cumsum(cnt)])
        w, W = self.weights[rows], self.W[idx]
        reach = REACH * tau
        done = np.zeros(len(rows), bool)
        alive = np.ones(len(idx), bool)
        if dc is None:  # no bound yet: 0, and the weights alone say which features to search first
            low, gain = np.zeros(len(rows)), w.copy()
        else:
            low = self._row_bounds(dc, rows)  # a lower bound of each row's distance, exact where ``done``
            pf = self._prefilter
            gain = w * (dc[pf["feat_cell"][rows]] + pf["feat_cell_dist"][rows] - low)
        mean_gain = segment_sums(gain, sub) / np.maximum(cnt, 1)
        rel = gain / np.maximum(np.repeat(mean_gain, cnt), 1e-300)
        for pick in [rel >= f for f in SCREEN_ROUNDS] + [None]:
            todo = np.repeat(alive, cnt) & ~done
            if pick is not None:
                todo &= pick
            if not todo.any():
                continue
            d = self._row_distances(tree, rows[todo], reach)
            found = np.isfinite(d)
            low[todo] = np.where(found, d, np.maximum(low[todo], reach))
            done[np.flatnonzero(todo)[found]] = True
            alive &= scores_from_distances(low, w, sub, W)[1] < tau
        keep_rows = np.repeat(alive, cnt)
        far = keep_rows & ~done
        if far.any():
            low[far] = self._row_distances(tree, rows[far])
        E, Ew = scores_from_distances(low[keep_rows], w[keep_rows], np.concatenate([[0], np.cumsum(cnt[alive])]),
                                      W[alive])
        return idx[alive], E, Ew

    def _frame(self, idx, E, Ew, top, n_scored, used) -> Ranking:
        idx = np.asarray(idx).astype(np.int64)
        E = np.asarray(E, np.float64)
        Ew = np.asarray(Ew, np.float64)
        # stable by (Ew, pose): NaN scores last, as pandas' sort_values(["Ew", "pose"]) put them
        order = np.lexsort((idx, Ew))
        if top is not None:
            order = order[: max(int(top), 0)]
        idx, E, Ew = idx[order], E[order], Ew[order]
        return Ranking(idx, [self.grasp_ids[i] for i in idx], [self.object_ids[i] for i in idx],
                       [self.regions[i] for i in idx], E, Ew, {"n_scored": int(n_scored), "prefilter": bool(used)})

    # --- pre-filter ---------------------------------------------------------------------------------
    @property
    def has_prefilter(self) -> bool:
        return "cell_centres" in self._arrays and "faiss_index" in self._arrays

    def _load_prefilter(self):
        if self._prefilter is None:
            a = self._arrays
            stored = np.asarray(a["faiss_index"], np.uint8)
            if len(stored):  # an HNSW graph (or an old build's serialised flat index)
                import faiss

                search = faiss.deserialize_index(stored)
            else:  # the exhaustive inner products: a matrix-vector product, no faiss import (~0.07 s)
                search = np.ascontiguousarray(a["descriptors"], dtype=np.float32)
            self._prefilter = {
                "cell_centres": np.asarray(a["cell_centres"], np.float64),
                "feat_cell": np.asarray(a["feat_cell"], np.int64),
                "feat_cell_dist": np.asarray(a["feat_cell_dist"], np.float64),
                "bin_centres": np.asarray(a["bin_centres"], np.float64),
                "search": search,
            }
        return self._prefilter

    def _cell_distances(self, tree, reach: float = np.inf) -> np.ndarray:
        """(M,) ``min(D_c, reach)``: distance from every cell centre to the nearest query feature, searched
        only ``reach`` far (a centre with nothing within it is at least ``reach`` away, which is all a lower
        bound uses of it: the search stops early)."""
        pf = self._load_prefilter()
        return np.minimum(nn_distances(tree, pf["cell_centres"], self.workers, reach), reach)

    def _row_bounds(self, dc: np.ndarray, rows=slice(None)) -> np.ndarray:
        """Lower bound ``max(0, dc[cell_k] − r_k)`` of the NN distance of the pose features ``rows`` (an index
        array or a slice; triangle inequality: ``Dist(P_k, NN) ≥ D_c − r_k``)."""
        pf = self._load_prefilter()
        out = dc[pf["feat_cell"][rows]]
        np.subtract(out, pf["feat_cell_dist"][rows], out=out)  # in place: N is 17.8 M at 100k poses
        return np.maximum(out, 0.0, out=out)

    def _cell_bounds(self, tree, reach: float = np.inf, dc: np.ndarray | None = None) -> np.ndarray:
        """(N,) lower bound of every pose feature's NN distance, ``max(0, min(D_c, reach) − r_k)``
        (triangle inequality: ``Dist(P_k, NN) ≥ D_c − r_k``; ``dc``: :meth:`_cell_distances`, if known)."""
        return self._row_bounds(self._cell_distances(tree, reach) if dc is None else dc)

    def _pose_bounds(self, bound=None, dc: np.ndarray | None = None) -> np.ndarray:
        """(D,) E^w of every pose with the (N,) per-feature distances ``bound`` (what
        :func:`grasplib.matching.scores_from_distances` gives as E^w, without computing E for every pose), or
        with the cells' bounds of distances ``dc`` (:meth:`_row_bounds`), computed in blocks of
        :data:`BOUND_BLOCK` rows: no (N,) array is made (at 100k poses each is 142 MB, and the blocks stay
        in cache)."""
        W, off = self.W, self.offsets
        if bound is not None:
            num = segment_sums(bound * self.weights, off)
        else:
            num = np.zeros(self.n_poses)
            starts = np.searchsorted(off, np.arange(0, int(off[-1]), BOUND_BLOCK)).clip(0, self.n_poses)
            edges = np.unique(np.concatenate([[0], starts, [self.n_poses]]))  # pose p0 owns rows from off[p0]
            for p0, p1 in zip(edges[:-1], edges[1:]):
                r0, r1 = int(off[p0]), int(off[p1])
                b = self._row_bounds(dc, slice(r0, r1))
                b *= self.weights[r0:r1]
                num[p0:p1] = segment_sums(b, off[p0:p1 + 1] - r0)
        lb = num / np.where(W > 0, W, 1.0)
        zero = np.flatnonzero(W <= 0)  # scored with uniform weights (E^w = E)
        if len(zero):
            rows = rows_of(off, zero)
            rb = bound[rows] if bound is not None else self._row_bounds(dc, rows)
            lb[zero] = scores_from_distances(rb, np.ones(len(rows)), subset_offsets(off, zero))[0]
        return lb

    def lower_bounds(self, tree) -> np.ndarray:
        """(D,) lower bound of every pose's E^w (the triangle inequality through its features' cells).

        Parameters
        ----------
        tree : cKDTree over the query's (q, 3) features

        Returns
        -------
        (D,) float64, metres: ``LB_i <= E^w_i`` for every pose
        """
        return self._pose_bounds(self._cell_bounds(tree))

    def approximate_ranking(self, tree, k: int, allowed: np.ndarray | None = None) -> np.ndarray:
        """Row numbers of (at most) the ``k`` poses with the smallest descriptor score ``h_i · D``.

        Parameters
        ----------
        tree : cKDTree over the query's (q, 3) features
        k : how many poses
        allowed : optional (D,) bool: only these poses are ranked

        Returns
        -------
        (<= k,) int64 pose rows, best first: exhaustive inner products (float32, numpy) for a flat index,
        the stored FAISS HNSW graph's search otherwise (which may return fewer)
        """
        pf = self._load_prefilter()
        db = nn_distances(tree, pf["bin_centres"], self.workers)
        search = pf["search"]
        k = min(int(k), self.n_poses if allowed is None else int(np.count_nonzero(allowed)))
        if isinstance(search, np.ndarray):
            if k <= 0:
                return np.zeros(0, np.int64)
            score = search @ db.astype(np.float32)
            if allowed is not None:
                score[~allowed] = np.inf
            best = np.argpartition(score, k - 1)[:k]
            return best[np.argsort(score[best], kind="stable")].astype(np.int64)
        _, ids = search.search(np.ascontiguousarray(-db[None, :], dtype=np.float32), k)
        ids = ids[0]
        ids = ids[ids >= 0].astype(np.int64)
        return ids if allowed is None else ids[allowed[ids]]  # the graph's search ranks every pose: filtered

    def _prefiltered(self, tree, top: int, allowed: np.ndarray | None = None):
        """Exact top poses by E^w (of the ``allowed`` (D,) bool poses, if given), scoring only the poses the
        bound cannot rule out.

        1. The best ``max(params.prefilter_candidates, 4·top)`` poses by the descriptors are scored exactly:
           τ = the ``top``-th best score (with a relative margin of 1e-9 that keeps round-off in a bound
           from dropping a pose that ties it). The next best by the descriptors, up to :data:`PRESCREEN` of
           the library, are screened against it in doubling batches (:meth:`_screened` with no bound yet:
           each pose's heaviest features first), lowering τ, until a batch lowers it by less than
           :data:`PRESCREEN_STALL`: the descriptors alone rank poorly (the true
           top 20 of a families query lie at descriptor ranks 24-4304), and a τ close to the final one makes
           the cells' bounded search of step 2 shorter.
        2. Every pose's lower bound through the feature cells, the cells searched only :data:`REACH`·τ far.
        3. The poses whose bound is below τ, in increasing order of it, in doubling batches (screened), τ
           updated after each, until the next bound reaches τ: every pose not scored then has a bound >= τ,
           so it cannot enter the top.
        """
        n_cand = int(self.params.prefilter_candidates)
        n_allowed = self.n_poses if allowed is None else int(np.count_nonzero(allowed))
        n_first = min(n_allowed, max(n_cand, 4 * top))
        # an HNSW graph's search widens with k (FAISS searches max(efSearch, k) nodes): no prescreen there
        flat = isinstance(self._load_prefilter()["search"], np.ndarray)
        ranked = self.approximate_ranking(tree, max(n_first, int(PRESCREEN * n_allowed)) if flat else n_first,
                                          allowed)
        first = np.unique(ranked[:n_first])
        e, ew = self._exact(tree, first)
        idx, E, Ew = [first], [e], [ew]
        best = np.sort(ew)[:top]
        # scored, ruled out by a bound that τ can only strengthen, or not to be ranked
        done = np.zeros(self.n_poses, bool) if allowed is None else ~allowed
        done[first] = True

        def threshold() -> float:
            # the margin keeps round-off in the bound from skipping a pose that ties the K-th score
            return best[top - 1] * (1 + 1e-9) + 1e-15 if len(best) >= top else np.inf

        def batches(order, lb=None, dc=None, stall=0.0):
            nonlocal best
            pos, batch = 0, max(n_cand, 2 * top)
            while pos < len(order) and (lb is None or lb[order[pos]] < threshold()):
                before = threshold()
                chunk = order[pos:pos + batch]
                chunk = chunk[~done[chunk]] if lb is None else chunk[lb[chunk] < threshold()]
                done[chunk] = True
                tau = threshold()
                if np.isfinite(tau):
                    chunk, e, ew = self._screened(tree, chunk, tau, dc)
                else:
                    e, ew = self._exact(tree, chunk)
                idx.append(chunk)
                E.append(e)
                Ew.append(ew)
                best = np.sort(np.concatenate([best, ew]))[:top]
                pos += batch
                batch *= 2
                if threshold() > (1.0 - stall) * before:  # τ no longer falls: the rest of this order is left
                    break

        batches(ranked[n_first:], stall=PRESCREEN_STALL)
        dc = self._cell_distances(tree, REACH * threshold())
        lb = self._pose_bounds(dc=dc)
        rest = np.flatnonzero(~done & (lb < threshold()))
        batches(rest[np.argsort(lb[rest], kind="stable")], lb, dc)
        idx = np.concatenate(idx)
        log.debug("pre-filter: scored %d of %d poses", len(idx), self.n_poses)
        return idx, np.concatenate(E), np.concatenate(Ew)

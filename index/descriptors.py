"""Library-level pose pre-filter: per-pose descriptors in FAISS and feature cells for exact lower bounds.

A query against a large library should not compute the nearest query feature of every pose feature. Two
structures, both built here and used by :meth:`grasplib.query.retrieval.LibraryIndex.score`:

**Descriptor bins (FAISS).** ``B`` bin centres ``c_b`` in feature space (k-means over the pose features).
Pose ``i``'s descriptor is its weight histogram ``h_ib = Σ_k w_ik [P_ik nearest to c_b] / W_i``. For a query
with ``D_b`` = distance from ``c_b`` to the nearest query feature, ``E^w_i ≈ Σ_b h_ib D_b``: an inner product,
so a FAISS ``IndexFlatIP`` over the ``h_i`` (searched with ``−D``) ranks the poses by approximate score.
The ranking only chooses which poses to score first; it need not be exact (FAISS computes in float32).

**Feature cells (exact bound).** A fixed grid of cubic cells of side ``cell_size`` in feature space; every
pose feature stores its cell and its distance ``r_k`` to the cell's centre ``c``. By the triangle inequality
``Dist(P_ik, NN(Q, P_ik)) ≥ Dist(c, NN(Q, c)) − r_k``, so one tree query over the occupied cell centres gives
a lower bound of every pose's E^w. Poses whose bound is at least the K-th best exact score cannot enter the
top K and are skipped: the pre-filter returns exactly what exhaustive scoring returns.

The grid does not depend on the library's contents (cell = floor(feature / cell_size)), so an incremental
build assigns the same cells as a full one. The bins are refit on a full build and kept on incremental ones.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from grasplib.kmeans import kmeans
from grasplib.params import DEFAULT, resolve_workers

log = logging.getLogger(__name__)

def fit_bins(feats: np.ndarray, rng: np.random.Generator, params=DEFAULT, n_iter: int = 15) -> np.ndarray:
    """(B, 3) float64 k-means centres of pose features, seeded from ``rng``.

    B = min(``params.prefilter_bins``, N // ``params.prefilter_min_per_bin``), at least 1. Lloyd iterations
    (:func:`grasplib.kmeans.kmeans`, random seeding) on a subsample of at most ``params.prefilter_train_per_bin``
    features per bin. (FAISS's own
    k-means was measured at 2.5 s here for 4k features on a loaded 2-core machine, from OpenMP thread
    contention; this takes milliseconds.) The bins only order candidates, so any reasonable centres do.
    """
    feats = np.ascontiguousarray(feats, dtype=np.float64)
    if len(feats) == 0:
        return np.zeros((1, 3))  # one bin keeps the descriptor dimension >= 1 for an empty library
    k = int(min(params.prefilter_bins, len(feats) // params.prefilter_min_per_bin))
    if k <= 1:
        return feats.mean(axis=0, keepdims=True)
    n_train = min(len(feats), k * params.prefilter_train_per_bin)
    train = feats[rng.choice(len(feats), n_train, replace=False)] if n_train < len(feats) else feats
    return kmeans(train, k, 1, rng, max_iter=n_iter, init="random")[1]


def assign_bins(feats: np.ndarray, centres: np.ndarray, workers: int = 1) -> np.ndarray:
    """(N,) int64 index of the nearest bin centre of every feature (exact, k-d tree).

    Parameters
    ----------
    feats : (N, 3) float64
        Pose features.
    centres : (B, 3) float64
        Bin centres (:func:`fit_bins`).
    workers : int
        Threads of the k-d tree query (:func:`grasplib.params.resolve_workers` of ``Params.workers``).

    Returns
    -------
    (N,) int64
        The nearest centre of every feature.
    """
    if len(feats) == 0:
        return np.zeros(0, dtype=np.int64)
    _, idx = cKDTree(centres).query(feats, workers=workers)
    return idx.astype(np.int64)


def pose_descriptors(feat_bin: np.ndarray, weights: np.ndarray, offsets: np.ndarray, W: np.ndarray,
                     n_bins: int) -> np.ndarray:
    """(D, B) float32 weight histograms ``h_ib`` (rows sum to 1; uniform weights where W_i = 0)."""
    offsets = np.asarray(offsets, dtype=np.int64)
    counts = np.diff(offsets)
    D = len(counts)
    pose_of_row = np.repeat(np.arange(D), counts)
    # a pose without weight is scored with uniform weights (grasplib.matching), so describe it that way
    zero = W <= 0
    w = np.where(zero[pose_of_row], 1.0, weights)
    norm = np.where(zero, counts, W).astype(np.float64)
    h = np.bincount(pose_of_row * n_bins + feat_bin, weights=w, minlength=D * n_bins).astype(np.float64)
    h = h.reshape(D, n_bins)
    h /= np.maximum(norm, 1e-300)[:, None]
    return h.astype(np.float32)


def faiss_ip_bytes(desc: np.ndarray) -> np.ndarray:
    """A FAISS IndexFlatIP over the (D, B) descriptors, serialised to a uint8 array for storage."""
    import faiss

    index = faiss.IndexFlatIP(desc.shape[1])
    if len(desc):
        index.add(np.ascontiguousarray(desc, dtype=np.float32))
    return np.asarray(faiss.serialize_index(index), dtype=np.uint8)


def feature_cells(feats: np.ndarray,
                  cell_size: float = DEFAULT.prefilter_cell) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid cells of the pose features.

    Returns
    -------
    centres : (M, 3) float64, centre of every occupied cell
    feat_cell : (N,) int64, cell of every feature
    feat_cell_dist : (N,) float64, distance of every feature to its cell's centre (<= cell_size·√3/2)
    """
    if len(feats) == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0)
    keys = np.floor(feats / cell_size).astype(np.int64)
    # one int64 per cell (row-major over the occupied box): a 1-D unique is ~10x faster than axis=0
    lo = keys.min(axis=0)
    span = keys.max(axis=0) - lo + 1
    k = keys - lo
    lin = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
    uniq, feat_cell = np.unique(lin, return_inverse=True)
    cell_keys = np.stack([uniq // (span[1] * span[2]), (uniq // span[2]) % span[1], uniq % span[2]], axis=1) + lo
    centres = (cell_keys + 0.5) * cell_size
    feat_cell = feat_cell.ravel().astype(np.int64)
    feat_cell_dist = np.linalg.norm(feats - centres[feat_cell], axis=1)
    return centres, feat_cell, feat_cell_dist


def prefilter_arrays(feats: np.ndarray, offsets: np.ndarray, weights: np.ndarray, W: np.ndarray, params,
                     bins: np.ndarray | None = None) -> dict:
    """Every pre-filter array of an index build (docs/index.md, "What is stored").

    ``bins``: reuse these descriptor bin centres (an incremental build); fitted from the features otherwise,
    with a generator seeded from ``params.index_seed``.
    """
    if bins is None:
        bins = fit_bins(feats, np.random.default_rng([int(params.index_seed) & 0xFFFFFFFF, 0xB1]), params)
    feat_bin = assign_bins(feats, bins, resolve_workers(params.workers))
    desc = pose_descriptors(feat_bin, weights, offsets, W, len(bins))
    cells, feat_cell, feat_cell_dist = feature_cells(feats, params.prefilter_cell)
    return {"bin_centres": bins, "descriptors": desc, "faiss_index": faiss_ip_bytes(desc),
            "cell_centres": cells, "feat_cell": feat_cell, "feat_cell_dist": feat_cell_dist}


# --- the descriptor index, chosen by library size -------------------------------------------------------
def descriptor_kind(n_poses: int, params) -> str:
    """"flat" (exhaustive inner products: exact ranking, O(D·B) a query) while the library has at most
    ``params.prefilter_flat_max_poses`` poses, "hnsw" (FAISS graph index, approximate, ~log D) beyond."""
    return "flat" if n_poses <= int(params.prefilter_flat_max_poses) else "hnsw"


def hnsw_index(desc: np.ndarray, rows: np.ndarray, params):
    """A FAISS HNSW inner-product index over the (D, B) descriptors, ids = ``rows``."""
    import faiss

    base = faiss.IndexHNSWFlat(desc.shape[1], int(params.prefilter_hnsw_m), faiss.METRIC_INNER_PRODUCT)
    base.hnsw.efConstruction = 2 * int(params.prefilter_hnsw_ef)
    base.hnsw.efSearch = int(params.prefilter_hnsw_ef)
    index = faiss.IndexIDMap2(base)
    index.add_with_ids(np.ascontiguousarray(desc, np.float32), np.asarray(rows, np.int64))
    return index


def query_vectors(feats: np.ndarray, offsets: np.ndarray, bins: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(len(poses), B) float32 search vectors ``−D`` that each pose's own features, as a query, would give."""
    out = np.zeros((len(poses), len(bins)), np.float32)
    for k, i in enumerate(poses):
        f = feats[offsets[i]:offsets[i + 1]]
        if len(f):
            out[k] = -cKDTree(f).query(bins)[0]
    return out


def recall_at(index, desc: np.ndarray, queries: np.ndarray, k: int = 5) -> float:
    """Mean fraction of the exhaustive top ``k`` (by inner product with the descriptors) that ``index`` finds."""
    import faiss

    flat = faiss.IndexFlatIP(desc.shape[1])
    flat.add(np.ascontiguousarray(desc, np.float32))
    k = min(k, len(desc))
    _, truth = flat.search(queries, k)
    _, got = index.search(queries, k)
    return float(np.mean([len(set(t) & set(g)) / k for t, g in zip(truth, got)]))

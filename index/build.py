"""Building (and incrementally updating) a library's index.

:func:`compute_index` is the array-level core: given every pose's contacts and a source of region samples
(and optionally the previous build) it returns the arrays of the ``"main"`` artefact. :func:`build` wraps it
for a :class:`grasplib.library.Library`: reads the snapshot, reuses the stored build where it can, and writes
the result with ``writer.put_index``.

Incremental rule (exact, equal to a full rebuild): with the previous build made with the same index
parameters, a pose kept from it keeps its ε, its numerator counts and its denominator counts plus the
matches of the added poses' features minus those of the removed poses' (integer deltas); only added poses
get their numerators computed (sampling their object region afresh: region samples are not stored, see
below) and their denominators counted against the whole library.

Region samples (an object region's oriented points and its 1000-per-cm² pair features) are *derived* data:
seeded by the index seed, the object id and the region name (:func:`grasplib.indexdata.region_rng`), they are
re-created identically whenever needed. Storing them made paper17's index 150 MB for 17 grasps; resampling a
region costs ~0.1-0.3 s and is needed only for regions of added poses. When more poses changed than were kept, a full build is
cheaper and is done instead.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from grasplib.indexdata import INDEX_FORMAT, INDEX_NAME, QueryFeatures, grasp_key, sample_region, staleness, utc_now
from grasplib.errors import RecordError
from grasplib.matching import rows_of, subset_offsets
from grasplib.params import DEFAULT, Params

from . import descriptors, weights
from .features import pose_feature_sets

log = logging.getLogger(__name__)



@dataclass
class BuildReport:
    """What :func:`build` did. ``mode`` is "full", "incremental" or "up-to-date"."""

    mode: str
    n_poses: int
    kept: int = 0
    added: int = 0
    removed: int = 0
    regions_sampled: int = 0
    n_features: int = 0
    timings: dict = field(default_factory=dict)
    #: region samples this build computed, (object_id, region) -> QueryFeatures (not stored)
    sampled: dict = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "sampled"}


class _Timer:
    def __init__(self):
        self.t = {}

    def __call__(self, name):
        timer = self

        class _Ctx:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer.t[name] = timer.t.get(name, 0.0) + time.perf_counter() - self.t0

        return _Ctx()


def compute_index(grasp_ids: list, object_ids: list, regions: list, points: list, normals: list,
                  region_source, params: Params = DEFAULT, old=None, progress: bool = False):
    """Arrays and metadata of an index build.

    Parameters
    ----------
    grasp_ids, object_ids, regions : per pose (length D): grasp id, its object's id, its region name
    points, normals : per pose (m_i, 3) contact points and outward object normals (metres, object frame)
    region_source : callable ``(object_id, region) -> QueryFeatures`` giving a region's samples
    params : Params
    old : optional previous build ``(arrays, meta)`` to update incrementally (ignored if its parameters
        differ)
    progress : tqdm bar over the region samples

    Returns
    -------
    arrays : dict name -> array (docs/index.md lists them)
    meta : dict (without snapshot_id)
    report : BuildReport
    """
    timer = _Timer()
    D = len(grasp_ids)
    with timer("pose_features"):
        feats, pairs, offsets = pose_feature_sets(points, normals, params.alpha)
    N = len(feats)
    region_keys = list(dict.fromkeys(zip(object_ids, regions)))
    key_index = {k: i for i, k in enumerate(region_keys)}
    pose_region = np.array([key_index[k] for k in zip(object_ids, regions)], dtype=np.int64)

    plan = _plan_incremental(grasp_ids, params, old)
    sampled: dict = {}
    bar = tqdm(total=0, desc="region samples", unit="region", disable=not progress, leave=False)

    def region_feats(r: int) -> np.ndarray:
        with timer("region_samples"):
            qf = region_source(*region_keys[r])
        sampled[region_keys[r]] = qf
        bar.total += 1
        bar.update(1)
        return qf.feats

    if plan is None:
        mode = "full"
        with timer("eps"):
            eps, own = weights.pose_eps_and_own(feats, offsets, params.eps_fraction)
        with timer("numerators"):
            num = weights.numerators(feats, offsets, eps, pose_region, region_feats)
        with timer("denominators"):
            den = weights.denominators(feats, offsets, eps, own)
        kept_n, added_n, removed_n = 0, D, 0
    else:
        mode = "incremental"
        o_arrays, kept, kept_old, added, removed_old = plan
        o_offsets = np.asarray(o_arrays["pose_offsets"], np.int64)
        rows_k = rows_of(offsets, kept)
        rows_k_old = rows_of(o_offsets, kept_old)
        rows_a = rows_of(offsets, added)
        eps = np.zeros(D)
        num = np.zeros(N, dtype=np.int64)
        den = np.zeros(N, dtype=np.int64)
        with timer("eps"):
            eps[kept] = np.asarray(o_arrays["eps"])[kept_old]
            eps_a, own_a = weights.pose_eps_and_own(feats[rows_a], subset_offsets(offsets, added),
                                                    params.eps_fraction)
            eps[added] = eps_a
        with timer("numerators"):
            num[rows_k] = np.asarray(o_arrays["numerator"])[rows_k_old]
            if len(added):
                num_new = weights.numerators(feats, offsets, eps, pose_region, region_feats, poses=added)
                num[rows_a] = num_new[rows_a]
        with timer("denominators"):
            eps_rows_k = weights.row_eps(eps[kept], subset_offsets(offsets, kept))
            removed_feats = np.asarray(o_arrays["pose_feats"])[rows_of(o_offsets, removed_old)]
            den[rows_k] = (np.asarray(o_arrays["denominator"])[rows_k_old]
                           + weights.counts_against(feats[rows_a], feats[rows_k], eps_rows_k)
                           - weights.counts_against(removed_feats, feats[rows_k], eps_rows_k))
            if len(added):
                eps_rows_a = weights.row_eps(eps_a, subset_offsets(offsets, added))
                den[rows_a] = weights.counts_against(feats, feats[rows_a], eps_rows_a) - own_a
            den = weights.non_negative(den)
        kept_n, added_n, removed_n = len(kept), len(added), len(removed_old)
    bar.close()
    # region sampling happened inside the numerator stage: report the two apart
    timer.t["numerators"] = timer.t.get("numerators", 0.0) - timer.t.get("region_samples", 0.0)

    with timer("weights"):
        w, W = weights.weights_from_counts(num, den, offsets, params.denominator_smoothing)
    zero = np.flatnonzero(W <= 0)
    if len(zero):
        log.warning("%d pose(s) match nothing on their own object region (W = 0), e.g. grasp %s: they are "
                    "scored with uniform weights", len(zero), grasp_ids[zero[0]])

    with timer("prefilter"):
        bins = None
        if plan is not None and "bin_centres" in plan[0]:
            bins = np.asarray(plan[0]["bin_centres"], np.float64)
        pre = descriptors.prefilter_arrays(feats, offsets, w, W, params, bins=bins)

    arrays = {
        "grasp_keys": np.array([grasp_key(g) for g in grasp_ids], dtype=np.int64),
        "pose_offsets": offsets, "pose_feats": feats, "pose_pairs": pairs,
        "pose_region": pose_region,
        "eps": eps, "numerator": num, "denominator": den, "weights": w, "W": W,
        **pre,
    }
    bins, cells = pre["bin_centres"], pre["cell_centres"]
    meta = {
        "format": INDEX_FORMAT,
        "params_hash": params.index_hash(),
        "params": params.to_dict(),
        "grasp_ids": list(grasp_ids),
        "object_ids": list(object_ids),
        "regions": list(regions),
        "region_keys": [list(k) for k in region_keys],
        "n_poses": D, "n_features": int(N),
        "n_bins": int(len(bins)), "cell_size": descriptors.CELL_SIZE, "n_cells": int(len(cells)),
        "built_at": utc_now(),
        "mode": mode,
        "timings": {k: round(v, 4) for k, v in timer.t.items()},
    }
    report = BuildReport(mode=mode, n_poses=D, kept=kept_n, added=added_n, removed=removed_n,
                         n_features=int(N), timings=meta["timings"], sampled=sampled)
    return arrays, meta, report


def _plan_incremental(grasp_ids, params: Params, old):
    """(old arrays, kept, kept_old, added, removed_old) or None when a full build is needed or cheaper."""
    if old is None:
        return None
    o_arrays, o_meta = old
    if o_meta.get("format") != INDEX_FORMAT or o_meta.get("params_hash") != params.index_hash():
        return None
    o_pos = {g: i for i, g in enumerate(o_meta["grasp_ids"])}
    new_set = set(grasp_ids)
    kept = np.array([i for i, g in enumerate(grasp_ids) if g in o_pos], dtype=np.int64)
    kept_old = np.array([o_pos[grasp_ids[i]] for i in kept], dtype=np.int64)
    added = np.array([i for i, g in enumerate(grasp_ids) if g not in o_pos], dtype=np.int64)
    removed_old = np.array([i for i, g in enumerate(o_meta["grasp_ids"]) if g not in new_set], dtype=np.int64)
    if len(kept) == 0 or len(added) + len(removed_old) > len(kept):
        return None
    return o_arrays, kept, kept_old, added, removed_old


def _check_finite(grasps) -> None:
    """Refuse grasps with non-finite contacts (a damaged segment: snapshots do not re-validate on read)."""
    if not grasps:
        return
    sizes = np.array([len(g.contact_points) for g in grasps])
    values = np.concatenate([np.hstack([g.contact_points, g.contact_normals]) for g in grasps])
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        owner = int(np.searchsorted(np.cumsum(sizes), int(np.argmax(bad)), side="right"))
        raise RecordError("contact points or normals are NaN or infinite: the library is damaged "
                          "(run: grasplib validate)", record=grasps[owner].id)


def build(lib, params: Params = DEFAULT, progress: bool = True, force: bool = False) -> BuildReport:
    """Build or update the index of a library and store it (artefact ``"main"`` + one per object region).

    Parameters
    ----------
    lib : grasplib.library.Library
    params : Params (its index fields decide the build; ``params.index_hash()`` is stored)
    progress : tqdm progress bars
    force : rebuild everything, reusing nothing

    Returns
    -------
    BuildReport; mode "up-to-date" when the stored index already serves the snapshot (nothing written).
    """
    t0 = time.perf_counter()
    snap = lib.snapshot()
    art = None if force else snap.index(INDEX_NAME)
    if art is not None and staleness(snap, params, art.meta) is None:
        return BuildReport(mode="up-to-date", n_poses=len(art.meta["grasp_ids"]),
                           n_features=int(art.meta.get("n_features", 0)))
    grasp_ids = list(snap.grasp_ids)
    grasps = [snap.grasps[g] for g in grasp_ids]
    _check_finite(grasps)

    def region_source(object_id: str, region: str) -> QueryFeatures:
        return sample_region(snap.objects[object_id], region, params)

    arrays, meta, report = compute_index(
        grasp_ids, [g.object_id for g in grasps], [g.region for g in grasps],
        [g.contact_points for g in grasps], [g.contact_normals for g in grasps],
        region_source, params, old=None if art is None else (art.arrays, art.meta), progress=progress)
    meta["snapshot_id"] = snap.id
    t_write = time.perf_counter()
    with lib.writer() as w:
        meta["timings"]["total_before_write"] = round(time.perf_counter() - t0, 4)
        w.put_index(INDEX_NAME, arrays, meta, expect_snapshot=snap.id)
    report.timings = dict(meta["timings"], write=round(time.perf_counter() - t_write, 4),
                          total=round(time.perf_counter() - t0, 4))
    report.regions_sampled = len(report.sampled)
    log.info("index %s: %d poses (%d kept, %d added, %d removed), %d features, %.2f s", report.mode,
             report.n_poses, report.kept, report.added, report.removed, report.n_features,
             report.timings["total"])
    return report

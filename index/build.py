"""Building (and incrementally updating) a library's index.

:func:`compute_index` is the array-level core: given every pose's contacts and a source of region samples
(and optionally the previous build) it returns the merged index arrays. :func:`build` wraps it for a
:class:`grasplib.library.Library` and stores the result as append-only segments (:mod:`index.segments`):
a full build writes one base segment; adding or removing grasps writes one small segment holding the
added poses and the exact integer changes of the kept poses' denominators; compaction merges them.

Incremental rule (exact, equal to a full rebuild): a pose kept from the previous build (same index
parameters) keeps its ε, its numerator counts and its denominator counts plus the matches of the added
poses' features minus those of the removed poses' (integer deltas, counted only for the rows that can be
within ε of a changed feature: :func:`index.weights.near_rows`); added poses get their numerators (their
object region sampled afresh: region samples are not stored) and their denominators counted against the
library.

Streaming: the numerators are counted one object region at a time (sampled, counted, released) and the
denominators in row blocks against one counting tree, so memory holds the pose features and one region's
samples at a time (docs/index.md, "Memory"). With an ``executor`` (:mod:`index.distributed`) the regions and
row blocks run as Dask tasks; the counts are integers, so the result is identical.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from grasplib.errors import GrasplibError, RecordError
from grasplib.indexdata import INDEX_FORMAT, QueryFeatures, grasp_key, read_state, sample_region, staleness, utc_now
from grasplib.matching import rows_of, subset_offsets
from grasplib.params import DEFAULT, Params
from grasplib.records import WHOLE

from . import descriptors, segments, weights
from .features import pose_feature_sets

log = logging.getLogger(__name__)


@dataclass
class BuildReport:
    """What :func:`build` did. ``mode`` is "full", "incremental", "compacted" or "up-to-date"."""

    mode: str
    n_poses: int
    kept: int = 0
    added: int = 0
    removed: int = 0
    regions_sampled: int = 0
    n_features: int = 0
    #: rows of kept poses whose denominators changed (array-level incremental builds only)
    delta_rows: int = 0
    #: bytes of index files this build wrote
    bytes_written: int = 0
    n_segments: int = 0
    timings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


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


def progress_bar(total: int, desc: str, progress: bool):
    """A tqdm bar with a true total, shown only when asked and stderr is a terminal."""
    return tqdm(total=total, desc=desc, unit="step", leave=False,
                disable=not (progress and sys.stderr.isatty()))


class _Counting:
    """The two counting stages of a build, run locally or on an executor, with one progress bar."""

    def __init__(self, timer: _Timer, region_source, region_keys, executor, bar):
        self.timer, self.region_source, self.region_keys = timer, region_source, region_keys
        self.executor, self.bar = executor, bar
        self.sampled = 0

    def _step(self, r=None):
        self.sampled += 1
        self.bar.update(1)

    def numerators(self, feats, offsets, eps, pose_region, poses=None) -> np.ndarray:
        if self.executor is not None:
            with self.timer("numerators"):
                return self.executor.numerators(feats, offsets, eps, pose_region, self.region_keys,
                                                self.region_source, poses=poses, on_region=self._step)

        def region_feats(r: int) -> np.ndarray:
            t0 = time.perf_counter()
            qf = self.region_source(*self.region_keys[r])
            self.timer.t["region_samples"] = self.timer.t.get("region_samples", 0.0) + time.perf_counter() - t0
            self._step()
            return qf.feats

        t_samples = self.timer.t.get("region_samples", 0.0)
        with self.timer("numerators"):
            # looked up on the module, so a benchmark may substitute the counting (bench_query.py does)
            num = weights.numerators(feats, offsets, eps, pose_region, region_feats, poses=poses)
        # region sampling happened inside the numerator stage: report the two apart
        self.timer.t["numerators"] -= self.timer.t.get("region_samples", 0.0) - t_samples
        return num

    def denominators(self, feats, offsets, eps, own, params: Params) -> np.ndarray:
        est = {"sample": float(params.index_den_sample), "seed": int(params.index_seed)}
        with self.timer("denominators"):
            if self.executor is not None:
                return self.executor.denominators(feats, offsets, eps, own, on_block=lambda n: self.bar.update(1),
                                                  **est)
            fn = weights.denominators
            if getattr(fn, "__module__", "") != weights.__name__:  # a benchmark's substitute: no progress hook
                out = fn(feats, offsets, eps, own)
                self.bar.update(weights.n_den_blocks(len(feats)))
                return out
            return fn(feats, offsets, eps, own, on_block=lambda n: self.bar.update(1), **est)


def compute_index(grasp_ids: list, object_ids: list, regions: list, points: list, normals: list,
                  region_source, params: Params = DEFAULT, old=None, progress: bool = False, executor=None):
    """Arrays and metadata of an index build (all poses merged, in the order given).

    Parameters
    ----------
    grasp_ids, object_ids, regions : per pose (length D): grasp id, its object's id, its region name
    points, normals : per pose (m_i, 3) contact points and outward object normals (metres, object frame)
    region_source : callable ``(object_id, region) -> QueryFeatures`` giving a region's samples
    params : Params
    old : optional previous build ``(arrays, meta)`` to update incrementally (ignored if its parameters
        differ)
    progress : tqdm bar (regions and denominator blocks: a true total)
    executor : optional :class:`index.distributed.DaskExecutor` running the counting stages as Dask tasks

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
    if plan is None:
        mode = "full"
        bar = progress_bar(len(region_keys) + weights.n_den_blocks(N), "index build", progress)
        counting = _Counting(timer, region_source, region_keys, executor, bar)
        with timer("eps"):
            eps, own = weights.pose_eps_and_own(feats, offsets, params.eps_fraction)
        num = counting.numerators(feats, offsets, eps, pose_region)
        den = counting.denominators(feats, offsets, eps, own, params)
        estimator = weights.estimator_error(den, own, params.index_den_sample)
        kept_n, added_n, removed_n, n_delta = 0, D, 0, 0
    else:
        mode = "incremental"
        o_arrays, kept, kept_old, added, removed_old = plan
        o_offsets = np.asarray(o_arrays["pose_offsets"], np.int64)
        bar = progress_bar(len(np.unique(pose_region[added])) + 1, "index update", progress)
        counting = _Counting(timer, region_source, region_keys, executor, bar)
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
        num[rows_k] = np.asarray(o_arrays["numerator"])[rows_k_old]
        if len(added):
            num_new = counting.numerators(feats, offsets, eps, pose_region, poses=added)
            num[rows_a] = num_new[rows_a]
        with timer("denominators"):
            removed_feats = np.asarray(o_arrays["pose_feats"])[rows_of(o_offsets, removed_old)]
            delta_rows, delta = weights_delta(feats[rows_k], weights.row_eps(eps[kept], subset_offsets(offsets, kept)),
                                              feats[rows_a], removed_feats)
            den[rows_k] = np.asarray(o_arrays["denominator"])[rows_k_old]
            den[rows_k[delta_rows]] += delta
            den[rows_a] = _added_denominators(feats[rows_k], feats[rows_a], eps_a,
                                             subset_offsets(offsets, added), own_a)
            den = weights.non_negative(den)
        bar.update(1)
        kept_n, added_n, removed_n, n_delta = len(kept), len(added), len(removed_old), len(delta_rows)
        estimator = dict(old[1].get("estimator") or {})
    bar.close()

    with timer("weights"):
        w, W = weights.weights_from_counts(num, den, offsets, params.denominator_smoothing)
    _warn_zero(W, grasp_ids)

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
    meta = _meta(grasp_ids, object_ids, regions, region_keys, N, pre, mode, timer)
    meta.update(params_hash=params.index_hash(), params=params.to_dict(), cell_size=params.prefilter_cell)
    if estimator:
        meta["estimator"] = estimator
    report = BuildReport(mode=mode, n_poses=D, kept=kept_n, added=added_n, removed=removed_n,
                         regions_sampled=counting.sampled, n_features=int(N), delta_rows=n_delta,
                         timings=meta["timings"])
    return arrays, meta, report


def _meta(grasp_ids, object_ids, regions, region_keys, N, pre, mode, timer) -> dict:
    return {
        "format": INDEX_FORMAT,
        "grasp_ids": list(grasp_ids),
        "object_ids": list(object_ids),
        "regions": list(regions),
        "region_keys": [list(k) for k in region_keys],
        "n_poses": len(grasp_ids), "n_features": int(N),
        "n_bins": int(len(pre["bin_centres"])),
        "n_cells": int(len(pre["cell_centres"])),
        "built_at": utc_now(),
        "mode": mode,
        "timings": {k: round(v, 4) for k, v in timer.t.items()},
    }


def _warn_zero(W, grasp_ids) -> None:
    zero = np.flatnonzero(W <= 0)
    if len(zero):
        log.warning("%d pose(s) match nothing on their own object region (W = 0), e.g. grasp %s: they are "
                    "scored with uniform weights", len(zero), grasp_ids[zero[0]])


def weights_delta(kept_feats: np.ndarray, kept_eps_rows: np.ndarray, added_feats: np.ndarray,
                  removed_feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact change of the kept rows' denominators: + added features within ε − removed features within ε.

    Only rows near the changed features are counted (:func:`index.weights.near_rows`); the others cannot
    change. Returns ``(rows, delta)``: positions into ``kept_feats`` and their non-zero int64 changes.
    """
    changed = np.concatenate([added_feats.reshape(-1, 3), removed_feats.reshape(-1, 3)])
    if len(changed) == 0 or len(kept_feats) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cand = weights.near_rows(kept_feats, changed, float(kept_eps_rows.max()))
    q, e = kept_feats[cand], kept_eps_rows[cand]
    delta = weights.counts_against(added_feats, q, e) - weights.counts_against(removed_feats, q, e)
    nz = delta != 0
    return cand[nz], delta[nz]


def _added_denominators(kept_feats: np.ndarray, added_feats: np.ndarray, eps_added: np.ndarray,
                       added_offsets: np.ndarray, own_added: np.ndarray) -> np.ndarray:
    """Denominators of added poses' rows: kept and added pose features within their ε, minus their own pose's."""
    if len(added_feats) == 0:
        return np.zeros(0, np.int64)
    eps_rows = weights.row_eps(eps_added, added_offsets)
    cand = weights.near_rows(kept_feats, added_feats, float(eps_rows.max()))
    pool = np.concatenate([kept_feats[cand], added_feats])
    return weights.counts_against(pool, added_feats, eps_rows) - own_added


def _plan_incremental(grasp_ids, params: Params, old):
    """(old arrays, kept, kept_old, added, removed_old) or None when a full build is needed or cheaper."""
    if old is None:
        return None
    o_arrays, o_meta = old
    if o_meta.get("params_hash") != params.index_hash():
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


@dataclass(frozen=True)
class GraspContacts:
    """What an index build reads of a grasp record: its ids, region and contacts (object frame, metres)."""

    id: str
    object_id: str
    region: str
    contact_points: np.ndarray
    contact_normals: np.ndarray


def grasp_contacts(snap, ids: list) -> list:
    """:class:`GraspContacts` of the given live grasp ids, read from the snapshot's columns (only the five
    columns the index needs; no record is built for the grasps not asked for)."""
    t = snap.table("grasps", ["ids", "object_ids", "regions", "contact_offsets", "contact_points",
                              "contact_normals"])
    row = {g: i for i, g in enumerate(t["ids"].tolist())}
    co = t["contact_offsets"]
    out = []
    for g in ids:
        i = row[g]
        s = slice(int(co[i]), int(co[i + 1]))
        out.append(GraspContacts(g, str(t["object_ids"][i]), str(t["regions"][i]) or WHOLE,
                                 t["contact_points"][s], t["contact_normals"][s]))
    return out


class RecordRegions:
    """``region_source`` over a snapshot's object records (picklable per object for Dask tasks)."""

    def __init__(self, objects: dict, params: Params):
        self.objects, self.params = objects, params

    def __call__(self, object_id: str, region: str) -> QueryFeatures:
        return sample_region(self.objects[object_id], region, self.params)

    def for_key(self, object_id: str, region: str) -> "RecordRegions":
        """The same source holding only the one object a task needs."""
        return RecordRegions({object_id: self.objects[object_id]}, self.params)


def build(lib, params: Params = DEFAULT, progress: bool = True, force: bool = False, executor=None,
          compact: bool = False) -> BuildReport:
    """Build or update the index of a library and store it as segments (:mod:`index.segments`).

    Parameters
    ----------
    lib : grasplib.library.Library
    params : Params (its index fields decide the build; ``params.index_hash()`` is stored)
    progress : tqdm progress bar (only on a terminal)
    force : rebuild everything, reusing nothing
    executor : optional :class:`index.distributed.DaskExecutor` for the counting stages
    compact : merge the stored segments into one (also done when there are more than
        ``params.index_max_segments``)

    Returns
    -------
    BuildReport; mode "up-to-date" when the stored index already serves the snapshot (nothing written).
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    snap = lib.snapshot()
    try:
        stored = read_state(snap)
        t_read = time.perf_counter() - t0
    except GrasplibError:
        if not force:
            raise
        stored = None  # a damaged index is what --force is for
    state = None if force else stored
    stored_ok = state is not None and state.meta.get("params_hash") == params.index_hash()
    why = staleness(snap, params, state.staleness_meta()) if state is not None else "missing"
    # compaction also rewrites one segment written before the weights and descriptors were stored with it
    if why is None and not (compact and (state.n_segments > 1 or (state.n_segments == 1
                                                                  and state.stored_base() is None))):
        return BuildReport(mode="up-to-date", n_poses=state.n_poses, n_features=state.n_features,
                           n_segments=state.n_segments)
    if stored_ok and why is None:  # compaction only
        return _store(lib, snap, segments.compacted(state, params), t0, c0)
    if stored_ok:
        live = set(snap.grasp_ids)
        have = set(state.live_grasp_ids)
        added_ids = [g for g in snap.grasp_ids if g not in have]
        removed = [g for g in state.live_grasp_ids if g not in live]
        if len(added_ids) + len(removed) <= state.n_poses - len(removed):
            grasps = grasp_contacts(snap, added_ids)
            _check_finite(grasps)
            t_grasps = time.perf_counter() - t0 - t_read
            seg, report = segments.delta_segment(state, grasps, removed, RecordRegions(snap.objects, params),
                                                 params, progress=progress, executor=executor)
            report.timings.update(read_index=round(t_read, 4), read_grasps=round(t_grasps, 4))
            result = segments.appended(state, seg, params, report)
            if compact or result.n_segments > params.index_max_segments:
                result = segments.compacted(result.apply(), params, report=report)
            return _store(lib, snap, result, t0, c0)
    grasp_ids = list(snap.grasp_ids)
    grasps = [snap.grasps[g] for g in grasp_ids]
    _check_finite(grasps)
    arrays, meta, report = compute_index(
        grasp_ids, [g.object_id for g in grasps], [g.region for g in grasps],
        [g.contact_points for g in grasps], [g.contact_normals for g in grasps],
        RecordRegions(snap.objects, params), params, progress=progress, executor=executor)
    return _store(lib, snap, segments.full(arrays, meta, params, report, old=stored), t0, c0)


def _store(lib, snap, result, t0, c0) -> BuildReport:
    """Write a :class:`index.segments.Plan` (new segments, root, artefacts to drop) in one commit."""
    t_write = time.perf_counter()
    report = result.report
    with lib.writer() as w:
        names = result.write(w, snap.id)
    after = lib.snapshot()  # the files this commit published (the manifest's few hundred bytes not counted)
    report.bytes_written = sum(os.path.getsize(after.index(n).path) for n in names if after.index(n) is not None)
    report.timings = dict(report.timings, write=round(time.perf_counter() - t_write, 4),
                          total=round(time.perf_counter() - t0, 4),
                          total_cpu=round(time.process_time() - c0, 4))  # every thread of the process
    report.n_segments = result.n_segments
    log.info("index %s: %d poses (%d kept, %d added, %d removed), %d features, %d segment(s), %d bytes "
             "written, %.2f s", report.mode, report.n_poses, report.kept, report.added, report.removed,
             report.n_features, report.n_segments, report.bytes_written, report.timings["total"])
    return report

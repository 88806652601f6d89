"""Index storage as append-only segments, like record storage: O(added) bytes per update, compaction merges.

Stored with the library's artefact API (``writer.put_index`` / ``writer.delete_index``):

- root artefact ``"main"``: arrays ``bin_centres`` (B, 3) and ``segments`` (names); meta: format, parameters,
  the segment list, counts, timings, the pre-filter kind (small: no per-pose lists, so a commit that adds a
  segment rewrites a few hundred bytes of manifest);
- segment artefacts ``"main.000001"``, ``"main.000002"``, ...: the poses a build added (ids, features, ε,
  numerators, denominators as counted then, each row's descriptor bin and feature cell) and the global
  numbers of the poses it removed. Nothing about the kept poses is written, although most of their
  denominators change (in a library of similar grasps one new pose's features lie within ε of ~70% of all
  rows: writing those changes was 21 MB per added grasp at 10k poses).

Reading (:func:`grasplib.indexdata.read_state`) concatenates the segments and drops removed poses; the
kept rows' denominator changes are counted on read (:meth:`~grasplib.indexdata.IndexState.current_denominators`:
one query per row against the few changed features), then the weights and the pre-filter's descriptors, so
the merged index equals a full rebuild (counts exactly, weights to the last bit). Compaction
(:func:`compacted`) writes the merged state as one base segment (no recounting) and drops the others; a
build compacts when there are more than ``params.index_max_segments`` segments, or on request.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from grasplib.counting import counts
from grasplib.indexdata import (
    INDEX_FORMAT,
    INDEX_NAME,
    SEGMENT_PREFIX,
    IndexState,
    descriptors_of,
    live_weights,
    utc_now,
    weight_sums,
)
from grasplib.matching import rows_of, subset_offsets
from grasplib.params import Params, resolve_workers

from . import descriptors, weights
from .features import pose_feature_sets

log = logging.getLogger(__name__)


def segment_name(k: int) -> str:
    return f"{SEGMENT_PREFIX}{k:06d}"


@dataclass
class Plan:
    """What a build stores: new segment artefacts, the new root, the artefacts it drops."""

    segments: dict  # name -> arrays
    root_arrays: dict
    root_meta: dict
    drop: list
    report: object
    state: IndexState | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n_segments(self) -> int:
        return len(self.root_meta["segments"])

    def write(self, w, snapshot_id: str) -> list:
        """Stage every artefact on writer ``w`` (published by its commit); returns the names written."""
        self.root_meta["snapshot_id"] = snapshot_id
        for name, arrays in self.segments.items():
            w.put_index(name, arrays, {"format": INDEX_FORMAT, "n_poses": len(arrays["eps"]),
                                       "n_features": len(arrays["pose_feats"])}, expect_snapshot=snapshot_id)
        for name, arrays in self.extra.items():  # the descriptor graph of a large library
            w.put_index(name, arrays, {"format": INDEX_FORMAT, "kind": "hnsw"}, expect_snapshot=snapshot_id)
        # the records may have moved on while the index was computed: the writer refuses a stale index
        w.put_index(INDEX_NAME, self.root_arrays, self.root_meta, expect_snapshot=snapshot_id)
        for name in self.drop:
            w.delete_index(name)
        return [*self.segments, *self.extra, INDEX_NAME]

    def apply(self) -> IndexState:
        """The state after this plan (in memory), e.g. to compact right after appending."""
        return _state_from(self.root_meta, self.root_arrays, self.state, self.segments)


def _root(params: Params, names: list, bins: np.ndarray, n_poses: int, n_features: int, mode: str,
          timings: dict, next_segment: int, prefilter: dict | None = None) -> tuple[dict, dict]:
    arrays = {"bin_centres": np.asarray(bins, np.float64), "segments": np.array(names, dtype=str)}
    meta = {"format": INDEX_FORMAT, "params_hash": params.index_hash(), "params": params.to_dict(),
            "segments": list(names), "next_segment": int(next_segment), "n_poses": int(n_poses),
            "n_features": int(n_features), "n_bins": int(len(bins)), "cell_size": params.prefilter_cell,
            "built_at": utc_now(), "mode": mode, "timings": {k: round(v, 4) for k, v in timings.items()},
            "prefilter": prefilter or {"kind": "flat"}}
    return arrays, meta


def _cells_and_bins(feats: np.ndarray, bins: np.ndarray, params: Params) -> dict:
    centres, feat_cell, feat_cell_dist = descriptors.feature_cells(feats, params.prefilter_cell)
    nb = (descriptors.assign_bins(feats, bins, resolve_workers(params.workers)) if len(feats)
          else np.zeros(0, np.int64))
    return {"feat_bin": nb.astype(np.int16), "cell_centres": centres, "feat_cell": feat_cell,
            "feat_cell_dist": feat_cell_dist}


def _text(values) -> np.ndarray:
    """(P,) names as fixed-width ASCII bytes when they all are ASCII (ids always are), else str.

    Readers take either (``astype(str)``); an HDF5 fixed-width array reads ~10x faster than variable-length
    text: 3 x 100k names 0.27 -> ~0.02 CPU-s at every open of a 100k-pose index.
    """
    a = np.array(list(values), dtype=str)
    try:
        return a.astype("S")
    except UnicodeEncodeError:
        return a


def _segment_arrays(grasp_ids, object_ids, regions, offsets, feats, pairs, eps, num, den, bins, params: Params,
                    removed=()) -> dict:
    return {
        "grasp_ids": _text(grasp_ids), "object_ids": _text(object_ids), "regions": _text(regions),
        "pose_offsets": np.asarray(offsets, np.int64), "pose_feats": np.asarray(feats, np.float64).reshape(-1, 3),
        "pose_pairs": np.asarray(pairs, np.int32).reshape(-1, 2), "eps": np.asarray(eps, np.float64),
        "numerator": np.asarray(num, np.int64),
        # int64 counts; float64 estimates when the denominators were sampled (params.index_den_sample < 1)
        "denominator": np.asarray(den, np.float64 if np.asarray(den).dtype.kind == "f" else np.int64),
        "removed": np.asarray(removed, dtype=np.int64),
        **_cells_and_bins(np.asarray(feats, np.float64).reshape(-1, 3), bins, params),
    }


def _with_base(seg: dict, bins: np.ndarray, params: Params) -> dict:
    """``seg`` (the one segment of a full build or a compaction) with the live index's weights, W and
    descriptors (:data:`grasplib.indexdata.BASE_ARRAYS`), computed by the functions every reader uses, so a
    reader of this one segment loads them instead of recomputing them (the same values, bit for bit)."""
    w = live_weights(seg["numerator"], seg["denominator"], params)
    W = weight_sums(w, seg["pose_offsets"])
    seg.update(weights=w, W=W, descriptors=descriptors_of(seg["feat_bin"], seg["pose_offsets"], w, W, len(bins)))
    return seg


def full(arrays: dict, meta: dict, params: Params, report, old: IndexState | None = None) -> Plan:
    """A full build (``compute_index`` output) as one base segment; every old segment is dropped."""
    bins = arrays["bin_centres"]
    seg = _segment_arrays(meta["grasp_ids"], meta["object_ids"], meta["regions"], arrays["pose_offsets"],
                          arrays["pose_feats"], arrays["pose_pairs"], arrays["eps"], arrays["numerator"],
                          arrays["denominator"], bins, params)
    _with_base(seg, bins, params)
    start = int(old.meta.get("next_segment", 1)) if old is not None and hasattr(old, "names") else 1
    name = segment_name(start)
    root_arrays, root_meta = _root(params, [name], bins, meta["n_poses"], meta["n_features"], "full",
                                   meta["timings"], start + 1)
    drop = [n for n in getattr(old, "names", []) if n != name] + _old_graph(old)
    if meta.get("estimator"):
        root_meta["estimator"] = meta["estimator"]
    plan = Plan({name: seg}, root_arrays, root_meta, drop, report)
    _choose_prefilter(plan, params, start, arrays["descriptors"], arrays["pose_feats"], arrays["pose_offsets"],
                      bins, np.arange(meta["n_poses"]))
    return plan


def delta_segment(state: IndexState, grasps: list, removed: list, region_source, params: Params,
                  progress: bool = False, executor=None):
    """The segment adding ``grasps`` and removing the grasp ids ``removed`` from ``state``.

    Returns
    -------
    (segment arrays, BuildReport)
    """
    from .build import BuildReport, _Counting, _Timer, _warn_zero, progress_bar

    timer = _Timer()
    with timer("pose_features"):
        fa, pa, oa = pose_feature_sets([g.contact_points for g in grasps], [g.contact_normals for g in grasps],
                                       params.alpha)
    live = state.live
    gid_index = {state.grasp_ids[i]: i for i in live}
    removed_poses = np.array(sorted(gid_index[g] for g in removed), dtype=np.int64)
    n_kept = len(live) - len(removed_poses)
    keys = list(dict.fromkeys((g.object_id, g.region) for g in grasps))
    key_index = {k: i for i, k in enumerate(keys)}
    pose_region = np.array([key_index[(g.object_id, g.region)] for g in grasps], dtype=np.int64)
    bar = progress_bar(len(keys) + 1, "index update", progress)
    counting = _Counting(timer, region_source, keys, executor, bar)
    with timer("eps"):
        eps_a, own_a = weights.pose_eps_and_own(fa, oa, params.eps_fraction)
    num_a = counting.numerators(fa, oa, eps_a, pose_region) if len(grasps) else np.zeros(0, np.int64)
    with timer("denominators"):
        # the kept rows' changes are not written: readers count them (IndexState.current_denominators)
        den_a = weights.non_negative(added_denominators(state, removed_poses, fa, eps_a, oa, own_a))
    bar.update(1)
    bar.close()
    with timer("weights"):
        _, W = weights.weights_from_counts(num_a, den_a, oa, params.denominator_smoothing)
    _warn_zero(W, [g.id for g in grasps])
    with timer("segment"):
        seg = _segment_arrays([g.id for g in grasps], [g.object_id for g in grasps], [g.region for g in grasps],
                              oa, fa, pa, eps_a, num_a, den_a, state.bin_centres, params,
                              removed=removed_poses)
    n_features = state.n_features - int(np.diff(state.offsets)[removed_poses].sum()) + len(fa)
    report = BuildReport(mode="incremental", n_poses=n_kept + len(grasps), kept=n_kept, added=len(grasps),
                         removed=len(removed), regions_sampled=counting.sampled, n_features=int(n_features),
                         timings={k: round(v, 4) for k, v in timer.t.items()})
    return seg, report


def added_denominators(state: IndexState, removed_poses: np.ndarray, feats: np.ndarray, eps: np.ndarray,
                       offsets: np.ndarray, own: np.ndarray) -> np.ndarray:
    """Denominators of the added poses' rows: the kept poses' and the added poses' features within their ε,
    minus their own pose's (exact counts).

    Counted against every stored row at once (a scan: no gather of the kept rows, no tree over the library),
    minus the rows of dead poses and of the poses this update removes (few).
    """
    if len(feats) == 0:
        return np.zeros(0, np.int64)
    eps_rows = weights.row_eps(eps, offsets)
    gone = np.union1d(np.flatnonzero(~state.alive), removed_poses)
    return (counts(state.feats, feats, eps_rows) - counts(state.feats[rows_of(state.offsets, gone)], feats, eps_rows)
            + counts(feats, feats, eps_rows) - own)


def appended(state: IndexState, seg: dict, params: Params, report) -> Plan:
    """The plan appending ``seg`` to the stored segments (nothing else is rewritten)."""
    k = int(state.meta.get("next_segment", len(state.names) + 1))
    name = segment_name(k)
    names = state.names + [name]
    root_arrays, root_meta = _root(params, names, state.bin_centres, report.n_poses, report.n_features,
                                   "incremental", report.timings, k + 1, state.meta.get("prefilter"))
    if state.meta.get("estimator"):
        root_meta["estimator"] = state.meta["estimator"]
    return Plan({name: seg}, root_arrays, root_meta, [], report, state=state)


def compacted(state: IndexState, params: Params, report=None) -> Plan:
    """The plan merging every segment of ``state`` into one (live poses only; no recounting)."""
    from .build import BuildReport

    live = state.live
    rows = rows_of(state.offsets, live)
    offsets = subset_offsets(state.offsets, live)
    seg = _segment_arrays(state.grasp_ids[live], state.object_ids[live], state.regions[live], offsets,
                          state.feats[rows], state.pairs[rows], state.eps[live], state.numerator[rows],
                          state.current_denominators()[rows], state.bin_centres, params)
    _with_base(seg, state.bin_centres, params)
    k = int(state.meta.get("next_segment", len(state.names) + 1))
    name = segment_name(k)
    if report is None:
        report = BuildReport(mode="compacted", n_poses=len(live), kept=len(live), n_features=len(rows))
    else:
        report.mode = report.mode + "+compacted"
    root_arrays, root_meta = _root(params, [name], state.bin_centres, len(live), len(rows), report.mode,
                                   report.timings, k + 1)
    if state.meta.get("estimator"):
        root_meta["estimator"] = state.meta["estimator"]
    plan = Plan({name: seg}, root_arrays, root_meta, [n for n in state.names if n != name] + _old_graph(state),
                report)
    if descriptors.descriptor_kind(len(live), params) != "flat":
        _choose_prefilter(plan, params, k, seg["descriptors"], seg["pose_feats"], seg["pose_offsets"],
                          state.bin_centres, np.arange(len(live)))
    return plan


def _old_graph(state) -> list:
    """The descriptor-graph artefact of a stored index (replaced by a full build or a compaction)."""
    meta = getattr(state, "meta", None) or {}
    name = (meta.get("prefilter") or {}).get("artefact")
    return [name] if name else []


def _choose_prefilter(plan: Plan, params: Params, k: int, desc, feats, offsets, bins, rows) -> None:
    """Flat descriptor search while the library is small; beyond, an HNSW graph (its own artefact, kept
    until the next full build or compaction) with its recall@5 against the flat search, measured now on
    queries made from a seeded sample of the library's own poses."""
    n = len(desc)
    kind = descriptors.descriptor_kind(n, params)
    if kind == "flat":
        plan.root_meta["prefilter"] = {"kind": "flat", "recall_at_5": 1.0, "exhaustive": True}
        return
    import faiss

    index = descriptors.hnsw_index(desc, rows, params)
    rng = np.random.default_rng([int(params.index_seed) & 0xFFFFFFFF, 0x5EC])
    sample = np.sort(rng.choice(n, min(n, int(params.prefilter_recall_queries)), replace=False))
    queries = descriptors.query_vectors(feats, offsets, bins, sample)
    recall = descriptors.recall_at(index, desc, queries, 5)
    name = f"{INDEX_NAME}.hnsw-{k:06d}"
    plan.extra[name] = {"faiss_index": np.asarray(faiss.serialize_index(index), dtype=np.uint8)}
    plan.root_meta["prefilter"] = {"kind": "hnsw", "artefact": name, "recall_at_5": recall,
                                   "recall_queries": len(sample), "n_poses": n, "m": int(params.prefilter_hnsw_m),
                                   "ef_search": int(params.prefilter_hnsw_ef)}
    log.info("pre-filter: HNSW over %d descriptors, recall@5 %.3f against exhaustive (%d queries)", n, recall,
             len(sample))


def _state_from(root_meta, root_arrays, old: IndexState, new_segments: dict) -> IndexState:
    """An in-memory IndexState of old's segments plus new ones (their arrays as staged)."""
    parts = list(old._parts) + [new_segments[n] for n in root_meta["segments"] if n in new_segments]
    return IndexState(root_meta, root_meta["segments"], parts, root_arrays)

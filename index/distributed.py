"""Distributed index builds on Dask (``dask[distributed]``): the counting stages as tasks.

A build's time is in its two counting stages (docs/index.md). Both split into independent tasks:

- **numerators, one task per object region**: the task receives the object record (mesh and region mask),
  samples the region on the worker (seeded: the same samples as anywhere else), counts the matches of the
  region's poses' features and returns their counts; the region's samples never leave the worker;
- **denominators, one task per block of pose-feature rows** (:data:`index.weights.DEN_BLOCK`): the pose
  features and their ε are scattered to every worker once; each worker builds one counting tree over them
  (cached per worker) and counts its blocks.

Counts are integers computed by the same kernels, so the result is identical to a local build. Worker memory
is bounded by one region's samples plus the pose features and their tree. Tasks run the kernels on the
worker's own thread (``parallel=False``): parallelism comes from the workers.

Use :func:`connect` (``grasplib index build --scheduler ADDRESS`` or ``--workers N``).
"""
from __future__ import annotations

import contextlib
import logging
import threading
import uuid

import numpy as np

from grasplib.counting import RangeCounter, spatial_order
from grasplib.matching import rows_of

from . import weights

log = logging.getLogger(__name__)

_TREES: dict = {}
_TREES_LOCK = threading.Lock()


def _numerator_task(source, key, feats: np.ndarray, eps_rows: np.ndarray) -> np.ndarray:
    q = source(*key).feats
    if len(q) == 0 or len(feats) == 0:
        return np.zeros(len(feats), np.int64)
    return RangeCounter(q).count(feats, eps_rows, parallel=False)


def _denominator_task(token: str, points: np.ndarray, feats: np.ndarray, eps_rows: np.ndarray, s: int,
                      e: int) -> np.ndarray:
    with _TREES_LOCK:  # one tree per worker process, built by the first task that needs it
        tree = _TREES.get(token)
        if tree is None:
            _TREES.clear()  # trees of earlier builds
            tree = _TREES[token] = RangeCounter(points)
    return tree.count(feats[s:e], eps_rows[s:e], parallel=False)


def _forget(token: str) -> None:
    with _TREES_LOCK:
        _TREES.pop(token, None)


class DaskExecutor:
    """Runs the counting stages of :func:`index.build.compute_index` on a ``distributed.Client``."""

    def __init__(self, client):
        self.client = client

    def numerators(self, feats, offsets, eps, pose_region, region_keys, region_source, poses=None,
                   on_region=None) -> np.ndarray:
        from distributed import as_completed

        offsets = np.asarray(offsets, np.int64)
        num = np.zeros(len(feats), dtype=np.int64)
        poses = np.arange(len(offsets) - 1) if poses is None else np.asarray(poses, np.int64)
        pose_region = np.asarray(pose_region, np.int64)
        futures = {}
        for r in np.unique(pose_region[poses]):
            sel = poses[pose_region[poses] == r]
            rows = rows_of(offsets, sel)
            key = tuple(region_keys[int(r)])
            source = region_source.for_key(*key) if hasattr(region_source, "for_key") else region_source
            eps_rows = np.repeat(eps[sel], np.diff(offsets)[sel])
            fut = self.client.submit(_numerator_task, source, key, feats[rows], eps_rows, pure=False)
            futures[fut] = (int(r), rows)
        for fut in as_completed(list(futures)):
            r, rows = futures[fut]
            num[rows] = fut.result()
            if on_region is not None:
                on_region(r)
        return num

    def denominators(self, feats, offsets, eps, own, on_block=None, sample: float = 1.0, seed: int = 0) -> np.ndarray:
        from distributed import as_completed

        if len(feats) == 0:
            return np.zeros(0, dtype=np.int64)
        order = spatial_order(feats)  # blocks of nearby rows, as the local build (index.weights.denominators)
        eps_rows = weights.row_eps(eps, offsets)[order]
        token = uuid.uuid4().hex
        pts, scale = weights.denominator_points(feats, sample, seed)
        f_pts, f_feats, f_eps = self.client.scatter([np.ascontiguousarray(pts), np.ascontiguousarray(feats[order]),
                                                     eps_rows], broadcast=True)
        total = np.zeros(len(feats), dtype=np.int64)
        futures = {}
        for s in range(0, len(feats), weights.DEN_BLOCK):
            e = min(len(feats), s + weights.DEN_BLOCK)
            futures[self.client.submit(_denominator_task, token, f_pts, f_feats, f_eps, s, e, pure=False)] = (s, e)
        for fut in as_completed(list(futures)):
            s, e = futures[fut]
            total[order[s:e]] = fut.result()
            if on_block is not None:
                on_block(e - s)
        self.client.run(_forget, token)
        return weights.finish_denominators(total, own, scale)


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None, processes: bool = True,
            memory_limit: str | None = None):
    """A :class:`DaskExecutor` on the scheduler at ``scheduler`` or on a local cluster of ``workers``.

    Parameters
    ----------
    scheduler : address of a running scheduler (``tcp://host:8786``); its workers need grasplib installed
    workers : start a ``LocalCluster`` of this many single-threaded workers instead
    processes : local workers as processes (True) or threads of this process
    memory_limit : per local worker (Dask syntax, e.g. ``"4GB"``); Dask pauses and restarts workers beyond it
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # an optional extra: one line for the user, not a traceback
        from grasplib.errors import GrasplibError

        raise GrasplibError("a Dask build (--scheduler / --workers) needs dask[distributed]: "
                            "pip install 'grasplib[dask]'") from None

    if scheduler is not None:
        client = Client(scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=int(workers or 2), threads_per_worker=1, processes=processes,
                               memory_limit=memory_limit or "auto", dashboard_address=None)
        client = Client(cluster)
    try:
        log.info("Dask: %s", client)
        yield DaskExecutor(client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()

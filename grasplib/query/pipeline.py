"""The query pipeline: sample → retrieve → align → prune → cluster → refine (IK, settle) → check → score → rank.

>>> q = GraspQuery("mylib", task="hold", mass=0.4)            # doctest: +SKIP
>>> res = q.run("bottle.obj", region={"box": {...}}, seed=0)  # doctest: +SKIP
>>> res.to_frame(); print(res.explain("mug")); res.save("out")  # doctest: +SKIP

Randomness and stability (issue 11): the query mesh's faces are put in an order of the geometry's own
(:func:`grasplib.query.shape.canonical_mesh`) and, with ``params.query_sampling = "geometry"`` (default),
sampled from a fixed stream (``params.index_seed``): the samples are a function of the geometry, whatever the
file, the pose of the mesh or the seed. The seed (``seed``: an int or a Generator, default ``params.seed``) is split
into streams for the sampling (``query_sampling = "random"``), the alignment (one per retrieved pose, keyed by its
grasp id: tie-breaks among exactly equal features) and the clustering (k-means only). Nothing after the
sampling picks by chance: alignment keeps its best fits, clustering orders by contact fit, ties go to the
earlier (E^w rank, alignment order, sample index). So a rigid motion of the query, with ``params.task_up``
moved with it, moves the candidates with it (tested). The fast path's threads change no result.
"""
from __future__ import annotations

import logging
import math
import time
import warnings
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .._threads import in_threads, one_blas_thread
from ..errors import QueryError
from ..params import DEFAULT, Params, resolve_workers
from .align import align_pose
from .cluster import (
    CLUSTER_METHODS,
    Clustering,
    cluster_by_fit,
    cluster_transforms,
    copy_groups,
    near_copy,
    pose_distance,
)
from .prune import TESTS, apply, capsule_samples, prune_transforms, rotate
from .refine import FieldDistances, refine, settle, skin_signed_distance
from .results import Candidate, PoseReport, QueryResult, breakdown_fields
from .score import score_candidates
from .shape import QueryShape, canonical_mesh

log = logging.getLogger(__name__)



def _open_snapshot(library):
    """A library snapshot from a Library, a Snapshot, or a path."""
    if hasattr(library, "grasp_ids") and hasattr(library, "index"):
        return library
    if hasattr(library, "snapshot"):
        return library.snapshot()
    from ..library import Library

    return Library.open(library).snapshot()


def _resolve_region(mesh, region):
    """(f,) bool face mask (or None for the whole mesh) and a printable description of ``region``."""
    if region is None:
        return None, "whole"
    if isinstance(region, np.ndarray) and region.dtype == bool:
        if region.shape != (len(mesh.faces),):
            raise QueryError(f"region mask has shape {region.shape}, the mesh has {len(mesh.faces)} faces")
        return region, f"face mask ({int(region.sum())} faces)"
    from ..regions import parse_selector_string, select_region

    if isinstance(region, str):
        text = region.strip()
        if text.startswith("{"):
            from ..inputs import loads_json

            selector = loads_json(text, "--region", "region selector")  # bounded: depth, duplicate keys
        else:
            selector = parse_selector_string(text)
    else:
        selector = region
    mask = select_region(mesh, selector)
    if not mask.any():
        raise QueryError(f"region {region!r} selects no face of the query mesh")
    return mask, selector


def _resolve_task(task, mass, params):
    """(Task, built_in): a Task object or task file is taken as given (its wrenches are in the object frame);
    a built-in name is built with ``params`` (its horizontal axes then follow each candidate's hand)."""
    from ..tasks import Task, builtin_task, load_task

    if isinstance(task, Task):
        return task, False
    mass = None if mass is None or (isinstance(mass, float) and math.isnan(mass)) else float(mass)
    if task is None:
        task = "hold"
    if isinstance(task, (str, Path)) and (str(task).endswith((".toml", ".json")) or Path(str(task)).is_file()):
        return load_task(task, mass=mass, params=params), False
    return builtin_task(str(task), mass=mass, params=params), True


def candidate_tasks(task, wrists: np.ndarray, params) -> list:
    """One task per candidate: a built-in task with its horizontal axes turned about up to the hand's.

    The built-in tasks put their side forces (hold's four tilted forces, pour's torques, any's ±x/±y) along
    the object's x and y (``grasplib.tasks.horizontal_axes``), which a rotation of the object about the
    vertical does not move: the same grasp on the same object, turned, scored another Q. Here each
    candidate's task is turned about ``params.task_up`` so that its first horizontal axis is the horizontal
    part of the hand's palm normal (+z of the hand; its distal +y when the palm faces straight up or down):
    the task is then fixed to the grasp, as the friction pyramids are (docs/quality.md, A15), and Q is
    invariant under any rigid motion of the query that moves up with it.

    Parameters
    ----------
    task : grasplib.tasks.Task, built in the object frame by ``builtin_task``
    wrists : (C, 4, 4) wrist poses in the object frame
    params : Params (``task_up``; ``task_frame``: "grasp" as above, "object" keeps the object's axes)

    Returns
    -------
    list of C Task
    """
    from ..geometry import axis_angle_matrix
    from ..tasks import horizontal_axes

    wrists = np.asarray(wrists, np.float64).reshape(-1, 4, 4)
    if params.task_frame == "object":
        return [task] * len(wrists)
    if params.task_frame != "grasp":
        raise QueryError(f"params.task_frame must be 'grasp' or 'object', got {params.task_frame!r}")
    up = np.asarray(params.task_up, np.float64)
    up = up / np.linalg.norm(up)
    h1, h2 = horizontal_axes(up)
    out = []
    for W in wrists:
        d = W[:3, 2] - (W[:3, 2] @ up) * up
        if np.linalg.norm(d) < 0.3:  # palm facing (nearly) straight up or down: its distal direction
            d = W[:3, 1] - (W[:3, 1] @ up) * up
        phi = math.atan2(float(d @ h2), float(d @ h1))
        out.append(task.transformed(axis_angle_matrix(up, phi)))
    return out


class GraspQuery:
    """A reusable query against one library snapshot.

    Parameters
    ----------
    library : Library, Snapshot or path of a library
    params : Params (default: the defaults)
    task : Task, a built-in task name ("hold", "lift", "pour", "any") or a task file path
    mass : kg of the query object for the task's magnitudes (NaN/None: unit forces, fine for ranking)
    top : keep at most this many candidates (None: all)
    index : an already loaded LibraryIndex (otherwise loaded, and checked fresh, from the snapshot)
    fast : the fast paths (default; docs/query.md "Speed"). False runs the reference implementation: third
        points by k-d tree in alignment, every transform's distances measured in pruning, sklearn k-means,
        refinement to ``ik_tol`` or ``ik_max_iter`` without the stall test (benchmarks, tests)

    Raises
    ------
    StaleIndexError
        when the library's index does not match its grasps or ``params`` (with the reason).
    """

    def __init__(self, library, params: Params = DEFAULT, task="hold", mass=None, top: int | None = None,
                 index=None, fast: bool = True):
        from ..indexdata import load_index

        self.params = params
        self.snapshot = _open_snapshot(library)
        self.index = (index if index is not None else
                      load_index(self.snapshot, params, workers=resolve_workers(params.workers)))
        self.task_spec, self.mass = task, mass
        self.top = top
        self.max_pairs = int(params.align_max_pairs)  # one source: Params (no keyword repeating a field)
        self.fast = bool(fast)
        self._hands: dict = {}
        self._leaders_cache: tuple | None = None  # (leaders, copies) of the near-copy groups, on first use
        # object names without reading every mesh (a snapshot reads a record's rows on demand)
        names = getattr(self.snapshot, "object_names", None)
        self._names = names() if names is not None else {oid: o.name for oid, o in self.snapshot.objects.items()}

    def hand(self, hand_id: str):
        """The HandModel of a library hand record (cached).

        Parameters
        ----------
        hand_id : str
            The hand record's id in the library snapshot.

        Returns
        -------
        HandModel
            The hand of that record.
        """
        if hand_id not in self._hands:
            from ..hand import HandModel

            rec = self.snapshot.hands[hand_id]
            self._hands[hand_id] = HandModel.from_definition(rec.definition, source=f"library hand {hand_id}")
        return self._hands[hand_id]

    # ------------------------------------------------------------------ run
    def run(self, mesh, region=None, *, seed: int | np.random.Generator | None = None,
            units: str | None = None, name: str | None = None, task=None, mass=None,
            rng: np.random.Generator | None = None) -> QueryResult:
        """Run the query on ``mesh`` (a trimesh in metres or a mesh file) or a region of it.

        Parameters
        ----------
        mesh : trimesh.Trimesh or str or Path
            The query object (metres), or a mesh file.
        region : None or dict or str or (f,) bool array_like
            The part to grasp: None (whole), a selector dict or string (:mod:`grasplib.regions`), or a face mask.
        seed : int or numpy.random.Generator, optional
            The randomness: a seed, or a Generator to draw from (default ``params.seed``). With the default
            ``params.query_sampling = "geometry"`` the samples do not depend on it (module docstring).
        units : str, optional
            Units of a mesh file ("m", "cm", "mm"; None: detect).
        name : str, optional
            Label of the query in the metadata (default the file name).
        task : str or Task, optional
            Overrides the query's task for this run.
        mass : float, optional
            Overrides the query object's mass for this run, kg.
        rng : numpy.random.Generator, optional
            Deprecated alias of ``seed`` (a DeprecationWarning; as before, it wins when both are given).

        Returns
        -------
        QueryResult
            Ranked candidates; none, with ``reason``, when nothing plausible was found.
        """
        seed = _seed_argument(seed, rng, "GraspQuery.run")
        with one_blas_thread():  # the query's own threads do the parallel work (grasplib._threads)
            return self._run(mesh, region, seed, units, name, task, mass)

    def _run(self, mesh, region, seed, units, name, task, mass) -> QueryResult:
        P = self.params
        timings = {}
        t0 = time.perf_counter()
        mesh_label = name or "<mesh>"
        if isinstance(mesh, (str, Path)):
            from ..mesh import load_mesh

            mesh_label = name or str(mesh)
            mesh, _report = load_mesh(mesh, units)
        if isinstance(seed, np.random.Generator):
            rng, seed = seed, None  # meta["seed"]: None, the draws came from the caller's Generator
        else:
            seed = P.seed if seed is None else int(seed)
            rng = np.random.default_rng(seed)
        r_sample, r_align, r_cluster = rng.spawn(3)
        if P.query_sampling == "geometry":
            # the samples a function of the geometry alone (the faces are put in a canonical order below):
            # the seed must not pick the winner (issue 11, item 3)
            r_sample = np.random.default_rng(int(P.index_seed))
        elif P.query_sampling != "random":
            raise QueryError(f"params.query_sampling must be 'geometry' or 'random', got {P.query_sampling!r}")
        align_key = int(r_align.integers(2**63 - 1))
        task_obj, built_in = _resolve_task(task if task is not None else self.task_spec,
                                           mass if mass is not None else self.mass, P)
        face_mask, region_desc = _resolve_region(mesh, region)
        # faces in an order of the geometry's own, so that the samples do not depend on the file (item 3)
        mesh, face_mask, _ = canonical_mesh(mesh, face_mask)
        meta = {"mesh": mesh_label, "region": region_desc, "task": task_obj.name,
                "task_description": getattr(task_obj, "description", ""), "seed": seed,
                "params_hash": P.hash(), "params": P.to_dict(), "library_snapshot": self.snapshot.id,
                "n_library_poses": self.index.n_poses, "timings": timings}

        def empty(reason, poses=(), shape=None):
            timings["total"] = time.perf_counter() - t0
            log.info("query %s: no candidates: %s", mesh_label, reason)
            return QueryResult([], [], list(poses), meta, reason, shape)

        # --- sample -------------------------------------------------------------------------------
        from ..evaluate import eval_surface
        from ..mesh import centre_of_mass, surface_area

        area = surface_area(mesh, face_mask)
        meta["area_m2"] = area
        n_feat = area * P.feature_density
        if n_feat > P.max_query_features:
            return empty(f"the query surface is {area:.3g} m² ({area * 1e4:.3g} cm²), far larger than a hand "
                         f"grasps: sampling it would need {n_feat:.3g} pair features (limit "
                         f"{P.max_query_features:.3g}); select the part to grasp with a region")
        t = time.perf_counter()
        com = centre_of_mass(mesh)  # first, in this thread: it fills the trimesh caches the helper below reads
        surfaces = None
        if self.fast:
            # the exact surface query, its bounds and the final check's surface grid depend on the mesh alone:
            # built in a helper thread while the samples are drawn (the same objects as built later)
            surfaces = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasplib-surface")
            built = surfaces.submit(_surface_and_bounds, mesh)
            ev_surface = surfaces.submit(lambda: eval_surface(built.result()[0], float(P.eval_surface_spacing)))
            surfaces.shutdown(wait=False)
        try:
            shape = QueryShape.from_mesh(mesh, P, r_sample, face_mask)
        except QueryError as e:
            return empty(f"cannot sample the query: {e.message}")
        if surfaces is not None:
            shape.adopt_surface(*built.result())  # re-raises an error of the builds
        timings["sample"] = time.perf_counter() - t

        # --- retrieve -----------------------------------------------------------------------------
        t = time.perf_counter()
        # the fast path builds the alignment's and pruning's structures in a second thread meanwhile (they
        # depend only on the shape, so the results are the same; their build time moves into "retrieve")
        prep = None
        if self.fast:
            prep = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasplib-prepare")
            prepared = prep.submit(shape.prepare, P)
        n_top = int(P.top_poses)
        try:
            # near-copies collapsed (params.collapse_copies): only each group's leader is ranked
            leaders, copies = self._leaders() if P.collapse_copies else (None, None)
            n_ranked = self.index.n_poses if leaders is None else len(leaders)
            # every pose scored (and reported) in a small library; the index's exact pre-filter in a big one
            exhaustive = n_ranked < P.prefilter_min_poses
            ranking = self.index.rank(shape.query_features,
                                       top=None if exhaustive else max(n_top, int(P.retrieve_max_poses)),
                                       prefilter=not exhaustive and self.index.has_prefilter, poses=leaders)
        finally:
            if prep is not None:
                prep.shutdown(wait=True)  # the shape is the main thread's again
        if prep is not None:
            prepared.result()  # re-raises an error of the builds
        timings["retrieve"] = time.perf_counter() - t
        if surfaces is None:
            # the final check's surface (grasplib.evaluate.eval_surface: a dense surface grid, ~0.1-0.7 s) is
            # built in the background while poses are aligned; it only reads the surface query, built by now
            ev_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasplib-check")
            ev_surface = ev_pool.submit(eval_surface, shape.surface, float(P.eval_surface_spacing))
            ev_pool.shutdown(wait=False)
        poses = []
        for r, (row, gid, oid, region, e, ew) in enumerate(zip(ranking.pose, ranking.grasp_id, ranking.object_id,
                                                                ranking.region, ranking.E, ranking.Ew)):
            poses.append(PoseReport(gid, oid, self._names.get(oid, oid), region, r + 1, float(e), float(ew), False,
                                    copies=0 if copies is None else int(copies[row])))
        meta["n_ranked_poses"] = n_ranked  # the library's poses less the near-copies collapsed
        if not poses:
            return empty("the library has no pose to retrieve", poses, shape)
        meta["stages"] = stages = {}  # what each stage passed on and dropped (reasons name the stage)
        timings.update(align=0.0, prune=0.0, cluster=0.0, refine=0.0, check=0.0, score=0.0)
        cands: list[Candidate] = []
        n_transforms = 0
        # adaptive retrieval (issue 11, item 4): poses in E^w order, batches of top_poses with at most
        # retrieve_per_object poses of one source object per batch, until retrieve_min_valid candidates pass
        # every check with Q > min_quality or retrieve_max_poses poses have been aligned
        pending = list(poses)
        n_aligned = 0
        seen = {}  # (object, hand) -> poses aligned so far (params.align_skip_copies)
        max_poses = min(len(poses), max(n_top, int(P.retrieve_max_poses)))
        while pending and n_aligned < max_poses:
            batch = _next_batch(pending, min(n_top, max_poses - n_aligned), int(P.retrieve_per_object))
            for p in batch:
                p.retrieved = True
            n_aligned += len(batch)
            new, n_tr = self._candidates_of(batch, shape, P, align_key, r_cluster, task_obj, built_in, com,
                                            timings, ev_surface, seen)
            n_transforms += n_tr
            cands.extend(new)
            good = sum(1 for c in cands if not c.dropped and c.Q_rank > P.min_quality)
            if good >= int(P.retrieve_min_valid):
                break
        kept = [p for p in poses if p.retrieved]
        meta["n_transforms"] = n_transforms
        meta["n_retrieved"] = len(kept)
        stages["retrieve"] = {"poses": len(kept)}
        stages["align"] = {"transforms": n_transforms,
                           "poses_without_alignment": sum(1 for p in kept if p.alignment.get("kept", 0) == 0)}
        stages["prune"] = {k: sum(p.pruned.get(k, 0) for p in kept) for k in TESTS}
        stages["cluster"] = {"candidates": len(cands)}
        if not cands:
            tot = stages["prune"]
            if n_transforms == 0:
                why = (f"alignment: no test triangle of the query matched the alignment triangle of any of the "
                       f"{len(kept)} retrieved poses (edges within {P.eps_edge * 100:g} cm, normal angles "
                       f"within {P.eps_angle:g} rad)")
            else:
                why = (f"pruning: {n_transforms} alignments of the {len(kept)} retrieved poses were found but "
                       f"none survived (" + ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in tot.items())
                       + ")")
            return empty(why, poses, shape)

        # --- rank -------------------------------------------------------------------------------------
        t = time.perf_counter()
        res = self._rank(cands, poses, meta, shape, task_obj, P, timings)
        timings["rank"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t0
        log.info("query %s: %d candidates (%d dropped) in %.3f s", mesh_label, len(res.candidates),
                 len(res.dropped), timings["total"])
        return res

    def _leaders(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The index rows the query ranks with ``params.collapse_copies`` and each row's near-copy count.

        Returns
        -------
        (leaders, copies): (r,) int64 rows of the near-copy group leaders (:func:`cluster.copy_groups`, in
        index row order; the source object, its region and the hand are the key) and (n,) int64, for a leader
        the poses its group has besides it (0 elsewhere); ``(None, None)`` when no pose is a near-copy (every pose is
        ranked: the ranking of ``collapse_copies=False``). Computed once per GraspQuery (~0.02 s at 10k poses,
        ~0.15 s at 100k: one read of the grasps' wrist and joint columns).
        """
        if self._leaders_cache is None:
            self._leaders_cache = self._copy_leaders()
        return self._leaders_cache

    def _copy_leaders(self):
        ids = np.asarray(self.index.grasp_ids)
        if len(ids) < 2:
            return None, None
        # one read of four grasp columns (the index has the object ids already), taken in the index's row order
        t = self.snapshot.table("grasps", ["ids", "hand_ids", "wrist_poses", "joint_offsets", "joint_angles"])
        snap_ids = t["ids"]
        offsets, joints = np.asarray(t["joint_offsets"], np.int64), np.asarray(t["joint_angles"], np.float64)
        if len(snap_ids) == len(ids) and np.array_equal(snap_ids, ids):  # the usual case: the same row order
            hand, wrists = t["hand_ids"], t["wrist_poses"]
        else:
            order = np.argsort(snap_ids, kind="stable")
            at = order[np.searchsorted(snap_ids[order], ids).clip(0, len(order) - 1)]
            if not np.array_equal(snap_ids[at], ids):
                raise QueryError("the index names grasps the library snapshot does not have: rebuild the "
                                 "index (grasplib index build)")
            hand, wrists = t["hand_ids"][at], t["wrist_poses"][at]
            dof = np.diff(offsets)[at]
            starts, offsets = offsets[at], np.concatenate([[0], np.cumsum(dof)])
            # pose i's joints from its own slice of the column: start + 0 .. dof_i - 1
            joints = joints[np.repeat(starts - offsets[:-1], dof) + np.arange(offsets[-1])]
        obj = np.asarray(self.index.object_ids)
        # (object, region, hand) as one integer: one frame, one joint vector, and the same part of the object
        # matched (a region's E^w is its own)
        hand_code = _codes(np.asarray(hand), self.snapshot.hand_ids)
        regions = np.asarray(self.index.regions)
        region_code = _codes(regions, set(self.index.regions))
        keys = ((_codes(obj, self._names) * (int(region_code.max()) + 1) + region_code)
                * (int(hand_code.max()) + 1) + hand_code)
        leader = copy_groups(keys, wrists, offsets, joints, self.params)
        rows = np.flatnonzero(leader == np.arange(len(leader)))
        if len(rows) == len(leader):
            return None, None
        copies = np.bincount(leader, minlength=len(leader))
        copies[rows] -= 1  # a leader's group less itself; 0 for every other row
        log.info("near-copies collapsed: %d of %d library poses ranked", len(rows), len(leader))
        return rows, copies

    # ------------------------------------------------------------------ stages
    def _skip_copies(self, batch, seen: dict, P) -> list:
        """The poses of ``batch`` that are no near-copy of a pose in ``seen`` or earlier in the batch (in
        order); the others get a note. ``seen`` gains the poses returned."""
        keep = []
        for p in batch:
            g = self.snapshot.grasps[p.grasp_id]
            wrists, joints, ids = seen.setdefault((g.object_id, g.hand_id), ([], [], []))
            i = near_copy(g.wrist_pose, g.joint_angles, np.asarray(wrists).reshape(-1, 4, 4), joints, P)
            if i >= 0:
                p.note = f"a near-copy of pose {ids[i]}: not aligned (params.align_skip_copies)"
                continue
            wrists.append(np.asarray(g.wrist_pose, np.float64))
            joints.append(np.asarray(g.joint_angles, np.float64))
            ids.append(p.grasp_id)
            keep.append(p)
        return keep

    def _candidates_of(self, batch, shape, P, align_key, r_cluster, task_obj, built_in, com, timings,
                       ev_surface, seen=None):
        """Align, prune, cluster, refine, settle, check and score the poses of one retrieval batch.

        With ``params.align_skip_copies``, ``seen`` (a dict (object, hand) -> poses aligned, updated) makes a
        near-copy of an earlier pose of the query skip alignment (:func:`near_copy`).
        Returns the batch's candidates (those failing a check carry ``dropped``) and its transform count.
        """
        if P.align_skip_copies and seen is not None:
            batch = self._skip_copies(batch, seen, P)
        hands = {p.grasp_id: self.hand(self.snapshot.grasps[p.grasp_id].hand_id) for p in batch}

        def align_of(p):
            g = self.snapshot.grasps[p.grasp_id]
            prng = np.random.default_rng([align_key, zlib.crc32(p.grasp_id.encode())])
            t = time.perf_counter()
            al = align_pose(g.contact_points[g.triangle], g.contact_normals[g.triangle], shape, P, prng,
                            max_pairs=self.max_pairs, method="grid" if self.fast else "tree")
            return g, al, time.perf_counter() - t

        def align_and_prune(p, aligned=None):
            # ``aligned``: the future of align_of(p) when the alignment ran as a task of its own
            g, al, t_al = align_of(p) if aligned is None else aligned.result()
            t = time.perf_counter()
            axis, radius = capsule_samples(*hands[p.grasp_id].capsules(g.joint_angles, g.wrist_pose),
                                           P.prune_axis_spacing)
            # contacts off the alignment triangle first: the triangle's lie on the query by construction,
            # so the others decide most transforms (the test is on all of them: the order changes no verdict)
            first = np.r_[np.setdiff1d(np.arange(len(g.contact_points)), g.triangle), g.triangle]
            pr = prune_transforms(al.transforms, g.contact_points[first], g.contact_normals[first], axis, shape, P,
                                  skin_offset=radius, method="bounds" if self.fast else "field",
                                  skin_bounds=self.fast)
            T_keep = al.transforms[pr.keep]
            t_cl = 0.0
            if self.fast:  # the fit's field and exact distances measured only where a cluster leader may be
                fit = None
                if len(T_keep):
                    # the kept transforms' axis points and bounds from the pruning (the same numbers)
                    if pr.skin is not None:
                        fd = FieldDistances(shape, pr.skin[0], radius, interval=pr.skin[1:])
                    else:  # an open mesh: no signed bounds
                        fd = FieldDistances(shape, apply(T_keep, axis), radius)
                    fit = _LazyFit(shape, *_fit_parts(T_keep, g.contact_points, g.contact_normals, shape, P), fd,
                                   radius, P.fit_depth_floor)
                    if P.cluster_method == "fit":  # here, in the pose's thread: it draws no random number
                        t_cl = time.perf_counter()
                        fit = cluster_by_fit(T_keep @ g.wrist_pose, None, P, lower=fit.lower, exact=fit.exact,
                                             tighten=fit.tighten)
                        t_cl = time.perf_counter() - t_cl
            else:
                fit = contact_fit(T_keep, g.contact_points, g.contact_normals, shape, P)
                if len(T_keep):  # + how deep the captured hand goes in: the contacts alone fit a flipped hand
                    # on a symmetric handle as well as the right one (the paper17 mug)
                    sd = skin_signed_distance(shape, apply(T_keep, axis), radius, exact=False)
                    fit = fit + _deepest(sd, radius, P.fit_depth_floor)
            return g, al, pr, t_al, time.perf_counter() - t - t_cl, fit, t_cl

        t = time.perf_counter()
        if self.fast and len(batch) > 1:
            # poses in 2 threads (numpy and the tree searches release the GIL): each pose has its own
            # generator and the shape is read-only once prepared, so the results are those of a loop; the
            # clustering (one shared generator) stays in pose order below. Every alignment is queued before
            # the prunings (each waits for its own pose's, long started by then): twice as many tasks as
            # poses share the threads more evenly than one task a pose (5 poses on 2 threads: 3 and 2)
            with ThreadPoolExecutor(max_workers=resolve_workers(P.workers), thread_name_prefix="grasplib-pose") as ex:
                aligned = [ex.submit(align_of, p) for p in batch]
                done = [f.result() for f in [ex.submit(align_and_prune, p, a) for p, a in zip(batch, aligned)]]
        else:
            done = [align_and_prune(p) for p in batch]
        wall = time.perf_counter() - t
        busy = sum(d[3] + d[4] + d[6] for d in done)
        scale = wall / busy if busy > 0 else 1.0  # overlapping stage times shared out in proportion: the
        timings["align"] += scale * sum(d[3] for d in done)  # stages still sum to the wall time
        timings["prune"] += scale * sum(d[4] for d in done)
        timings["cluster"] += scale * sum(d[6] for d in done)  # the fast path's, in the poses' threads
        reps = []  # (pose report, grasp record, transform, cluster, size, n_alignments)
        n_transforms = 0
        for p, (g, al, pr, _, _, fit, _) in zip(batch, done):
            p.alignment = al.stats
            n_transforms += al.n
            p.pruned = pr.removed
            T = al.transforms[pr.keep]
            p.survivors = len(T)
            if len(T) == 0:
                p.note = ("no test triangle matched the alignment triangle" if al.n == 0 else
                          "every alignment was pruned")
                continue
            t = time.perf_counter()
            if isinstance(fit, Clustering):  # clustered in the pose's thread (the fast path's lazy fit)
                cl = fit
            elif P.cluster_method == "fit":  # the reference path's fits, in full
                cl = cluster_by_fit(T @ g.wrist_pose, fit, P)
            elif P.cluster_method == "kmeans":
                cl = cluster_transforms(T, P, r_cluster, backend="numpy" if self.fast else "sklearn")
            else:
                raise QueryError(f"params.cluster_method must be one of {CLUSTER_METHODS}, got "
                                 f"{P.cluster_method!r}")
            timings["cluster"] += time.perf_counter() - t
            p.clustered, p.k, p.kl = cl.clustered, cl.k, cl.kl
            p.cluster_sizes = cl.sizes.tolist()
            for j, r in enumerate(cl.representatives):
                reps.append((p, g, T[r], j if cl.clustered else -1, int(cl.sizes[j]), len(T)))
        if not reps:
            return [], n_transforms

        # --- refine (batched per hand): contact IK, then the collision-aware settling ------------------
        t = time.perf_counter()
        C = len(reps)
        q0 = [g.joint_angles for _, g, *_ in reps]  # a list: hands of a library may differ in DOF count
        wrists = np.stack([T @ g.wrist_pose for _, g, T, *_ in reps])
        hand_ids = [g.hand_id for _, g, *_ in reps]
        refined_q = [None] * C
        iters = np.zeros(C, np.int64)
        r_start = np.full(C, np.nan)
        r_end = np.full(C, np.nan)
        wrist_shift = np.zeros(C)
        finger_state = np.full((C, 5), "", dtype=object)
        groups = {hid: np.array([i for i, h in enumerate(hand_ids) if h == hid]) for hid in dict.fromkeys(hand_ids)}
        workers = resolve_workers(P.workers)
        for hid, idx in groups.items():
            hand = self.hand(hid)
            mask = np.zeros((len(idx), hand.n_sites), bool)
            for row, i in enumerate(idx):
                mask[row, reps[i][1].contact_sites] = True
            q0_h, w_h = np.stack([q0[i] for i in idx]), wrists[idx]

            def refine_part(rows, hand=hand, mask=mask, q0_h=q0_h, w_h=w_h):
                ref = refine(hand, q0_h[rows], w_h[rows], mask[rows], shape, P, stall=self.fast)
                return ref, settle(hand, ref.q, w_h[rows], shape, P) if P.refine_settle else None

            # params.refine_parts (default 1: the whole group in one call): the IK and the settling decide on
            # batch-wide quantities (the Jacobian rows some candidate targets, the field's search radius), so a
            # split is an opt-in that may move answers by round-off
            parts = np.array_split(np.arange(len(idx)), max(1, min(int(P.refine_parts), len(idx))))
            # one part runs alone (the poses' threads are done): its field searches take every worker
            alone = int(P.refine_threads_above) if len(parts) == 1 and workers > 1 else None
            with shape.searching_alone(alone):
                done_parts = in_threads(lambda k, parts=parts: refine_part(parts[k]), len(parts), workers,
                                        "grasplib-refine")
            for rows, (ref, st) in zip(parts, done_parts):
                sub = idx[rows]
                iters[sub] = ref.iterations
                r_start[sub] = _max_targeted(ref.initial_residual, ref.is_target)
                r_end[sub] = _max_targeted(ref.final_residual, ref.is_target)
                q_done = ref.q
                if st is not None:
                    q_done = st.q
                    wrists[sub] = st.wrists
                    wrist_shift[sub] = st.wrist_shift
                    finger_state[sub] = st.finger_state
                for row, i in enumerate(sub):
                    refined_q[i] = q_done[row]
        timings["refine"] += time.perf_counter() - t

        # --- check: the whole-skin validity of grasplib.evaluate, the same as `grasplib evaluate` -------
        t = time.perf_counter()
        from ..evaluate import check_grasps

        ev_surface.result()  # cached for the surface query: check_grasps finds it (re-raises a build error)
        # the candidates are independent: checked (and scored below) in threads, results in candidate order
        checks = [None] * C
        for hid, idx in groups.items():
            q_h = np.stack([refined_q[i] for i in idx])
            for i, ch in zip(idx, check_grasps(self.hand(hid), q_h, wrists[idx], shape.surface, P,
                                               workers=workers)):
                checks[i] = ch
        timings["check"] += time.perf_counter() - t

        # --- score: the tendon LP of the candidates that passed ----------------------------------------
        t = time.perf_counter()
        scores = [None] * C
        for hid, idx in groups.items():
            idx = np.array([i for i in idx if checks[i].valid], np.int64)
            if not len(idx):
                continue
            tasks = candidate_tasks(task_obj, wrists[idx], P) if built_in else task_obj
            q_h = np.stack([refined_q[i] for i in idx])
            # the candidate's penetration is the check's (whole skin, exact): the score's own is not measured
            for i, sc in zip(idx, score_candidates(self.hand(hid), q_h, wrists[idx], shape, tasks, P, com,
                                                   depth=False, workers=workers)):
                scores[i] = sc
        timings["score"] += time.perf_counter() - t

        cands = []
        for i, (p, g, T, cl, size, n_al) in enumerate(reps):
            hand = self.hand(g.hand_id)
            ch = checks[i]
            sc = scores[i]
            names = list(hand.site_names)
            if sc is not None:
                touching = set(sc.sites.tolist())
                kw = dict(contact_sites=[names[k] for k in sc.sites], contact_points=sc.points,
                          contact_normals=sc.normals, Q=sc.Q, alphas=sc.alphas, binding=sc.binding,
                          notes=list(sc.notes), **breakdown_fields(sc.quality, hand, sc.sites))
            else:
                touching = set()
                kw = {"contact_sites": [], "contact_points": np.zeros((0, 3)), "contact_normals": np.zeros((0, 3)),
                      "Q": float("nan"), "alphas": np.full(task_obj.n, np.nan), "binding": -1, "notes": []}
            c = Candidate(
                rank=0, grasp_id=p.grasp_id, object_id=p.object_id, object_name=p.object_name,
                source_region=p.region, retrieval_rank=p.retrieval_rank, Ew=p.Ew, transform=T,
                wrist_pose=wrists[i], joint_angles=refined_q[i], captured_angles=q0[i], cluster=cl,
                cluster_size=size, n_alignments=n_al,
                pose_contacts_reached=[names[k] for k in g.contact_sites if k in touching],
                pose_contacts_missed=[names[k] for k in g.contact_sites if k not in touching],
                max_penetration=float(ch.max_penetration), ik_iterations=int(iters[i]),
                ik_residual_start=float(r_start[i]), ik_residual_end=float(r_end[i]), pruned=dict(p.pruned),
                wrist_shift=float(wrist_shift[i]), finger_state=[str(x) for x in finger_state[i]],
                check=_check_dict(ch), failed_check=ch.failed or "", **kw)
            c.underhand = bool(underhand(wrists[i], com, P))
            c._grasp_check = ch  # its epsilon (~40 ms, a 6-D hull) is computed in _rank where it is needed
            c.Q_unbounded, c.Q_rank = quality_rank(c.Q, c.alphas, P)
            if c.Q_unbounded:
                c.notes.append(f"the quality LP is unbounded along every task direction: contact forces that "
                               f"load no modelled joint can push along the task, so the tendon model bounds "
                               f"nothing; ranked as Q = params.quality_cap = {P.quality_cap:g}")
            if not ch.valid:
                c.dropped_at = "check"
                c.dropped = f"failed the {ch.failed!r} check: {_check_reason(ch, P)}"
            cands.append(c)
        return cands, n_transforms

    def _rank(self, cands, poses, meta, shape, task_obj, P, timings) -> QueryResult:
        """Rank, task-prune, de-duplicate and cut to ``top``; the reason names the stage when none is left.

        The key (stated in docs/query.md): candidates that passed every check first; among them those with
        ``Q_rank > params.min_quality`` by ``Q_rank`` (Q, capped at ``params.quality_cap`` where the LP is
        unbounded); then (``params.quality_policy == "rank"``) those at or below it, by Ferrari–Canny ε of the
        check's contacts (μ = ``params.eval_friction``); ties by E^w retrieval rank. ``"drop"`` drops those at
        or below ``min_quality`` as the paper's task-based pruning does.
        """
        valid = [c for c in cands if not c.dropped]
        low = [c for c in valid if not c.Q_rank > P.min_quality]
        high = [c for c in valid if c.Q_rank > P.min_quality]
        side = task_obj.name in {t.strip() for t in P.rank_side_tasks.split(",") if t.strip()}

        def tier(c) -> int:  # underhand candidates after the others under a side-grasp task
            return int(side and c.underhand)

        for c in valid:
            if tier(c):
                c.notes.append(f"held from below (palm up by more than {np.degrees(P.rank_underhand_angle):g} "
                               f"deg, wrist below the centre of mass): ranked after the side and top grasps "
                               f"for task {task_obj.name!r} (params.rank_side_tasks)")
        high.sort(key=lambda c: (tier(c), -c.Q_rank, c.retrieval_rank))
        dropped = [c for c in cands if c.dropped]
        if P.quality_policy == "drop":
            for c in low:
                c.dropped_at = "quality"
                c.dropped = (f"task-based pruning: Q = {c.Q:.4g} <= min_quality {P.min_quality:g}"
                             if np.isfinite(c.Q) else "task-based pruning: the quality LP failed")
            dropped = low + dropped
            low = []
        elif P.quality_policy != "rank":
            raise QueryError(f"params.quality_policy must be 'rank' or 'drop', got {P.quality_policy!r}")
        # de-duplicate: a candidate whose wrist is within dedup_distance and dedup_angle of a better one is
        # the same grasp (copies of a grasp in the library, neighbouring clusters)
        kept_c = []

        def twin_of(c):  # the first kept candidate that c is the same grasp as, or None
            return next((k for k in kept_c if pose_distance(c.wrist_pose, k.wrist_pose, P.dedup_distance,
                                                            P.dedup_angle)[0, 0] <= 1.0), None)

        def keep_distinct(c):
            twin = twin_of(c)
            if twin is not None:
                c.dropped_at = "duplicate"
                c.dropped = (f"the same grasp as a better candidate (source {twin.object_name!r}, grasp "
                             f"{twin.grasp_id[:8]}): wrists within {P.dedup_distance * 100:g} cm and "
                             f"{np.degrees(P.dedup_angle):g} deg")
                dropped.append(c)
            else:
                kept_c.append(c)

        for c in high:
            keep_distinct(c)
        # the returned candidates' epsilons (a 6-D hull each) are computed below; those of the candidates above
        # min_quality that are returned whatever comes after start now in a helper thread (_Hulls)
        hulls = _Hulls()
        for c in kept_c[: self.top]:
            if c.check.get("epsilon") is None:
                hulls.prefetch(_wrenches(c))
        if self.top is None or len(kept_c) < self.top:
            # the rest ranks by epsilon (a 6-D hull each): taken best first from upper bounds, so that only
            # the candidates that are returned, or whose bound could put them before one, are computed
            order, rest = _by_epsilon(low, tier, lambda: self.top is not None and len(kept_c) >= self.top,
                                      keep_distinct, hulls, lambda c: twin_of(c) is not None,
                                      lambda: self.top is not None and len(kept_c) >= self.top - 1)
            for c in order:
                c.notes.append(f"Q = {c.Q:.4g} <= min_quality {P.min_quality:g} for task {task_obj.name!r} (the "
                               f"tendon LP is conservative, docs/quality.md): ranked after every candidate "
                               f"above it, by Ferrari-Canny epsilon {_epsilon(c, hulls):.4g}")
            for c in rest:
                c.notes.append(f"Q = {c.Q:.4g} <= min_quality {P.min_quality:g} for task {task_obj.name!r}: ranked "
                               f"by Ferrari-Canny epsilon after the top {self.top} (its epsilon was not needed: "
                               f"at most the last returned one's, or a duplicate of a returned candidate)")
                keep_distinct(c)
            low = []
        else:
            low.sort(key=lambda c: (tier(c), c.retrieval_rank))
        for c in low:
            keep_distinct(c)
        if self.top is not None and len(kept_c) > self.top:
            for c in kept_c[self.top:]:
                c.dropped_at = "top"
                c.dropped = f"beyond the top {self.top}"
            dropped = kept_c[self.top:] + dropped
            kept_c = kept_c[: self.top]
        for c in kept_c[1:]:
            if c.check.get("epsilon") is None:
                hulls.prefetch(_wrenches(c))
        for r, c in enumerate(kept_c):
            c.rank = r + 1
        # the helper computes the prefetched hulls from the first; this thread takes them from the last (one not
        # started yet is computed here: _Hulls.get), so both cores work instead of this one waiting on each in
        # turn; every epsilon is the same whichever thread computes it
        for c in reversed(kept_c):
            _epsilon(c, hulls)
        hulls.close()
        for p in poses:
            mine = [c for c in cands if c.grasp_id == p.grasp_id]
            p.candidates = sum(1 for c in mine if not c.dropped)
            p.dropped = sum(1 for c in mine if c.dropped)
            p.valid = sum(1 for c in mine if c.dropped_at != "check")
            if mine:
                p.best_Q = max(float(np.nan_to_num(c.Q_rank, nan=-np.inf)) for c in mine)
        by_stage = {}
        for c in dropped:
            by_stage.setdefault(c.dropped_at, {}).setdefault(c.failed_check or c.dropped_at, 0)
            by_stage[c.dropped_at][c.failed_check or c.dropped_at] += 1
        meta["stages"]["dropped"] = by_stage
        meta["ranking"] = ("passed every check; " + ("within each group below, grasps from the side or above "
                                                       "before those holding the object from below (underhand); "
                                                       if side else "")
                           + "Q_rank > min_quality by Q_rank (Q, capped at quality_cap when "
                           "unbounded); then " + ("Q_rank <= min_quality by Ferrari-Canny epsilon"
                                                  if P.quality_policy == "rank" else "none (Q <= min_quality "
                                                                                      "dropped)")
                           + "; ties by retrieval rank; near-duplicate wrists dropped")
        reason = ""
        if not kept_c:
            checks = by_stage.get("check", {})
            if checks and len(checks) and sum(checks.values()) == len(cands):
                reason = ("check: all {} candidates failed the whole-skin validity check after refinement "
                          "({})".format(len(cands), ", ".join(f"{k}: {v}" for k, v in checks.items())))
            else:
                reason = (f"task-based pruning: every candidate that passed the checks has Q <= "
                          f"{P.min_quality:g} for task {task_obj.name!r} (params.quality_policy = 'drop'); "
                          + ", ".join(f"{k}: {v}" for st in by_stage.values() for k, v in st.items()))
        res = QueryResult(kept_c, dropped, poses, meta, reason, shape)
        res.hands = {c.grasp_id: self.hand(self.snapshot.grasps[c.grasp_id].hand_id) for c in cands}
        return res


def underhand(wrist: np.ndarray, com: np.ndarray, params) -> bool:
    """Whether a grasp holds the object from below: the palm normal (the hand's +z, toward the object) points
    up (``params.task_up``) by more than ``params.rank_underhand_angle`` above horizontal, and the wrist is
    below the centre of mass ``com`` (3,) along up. ``wrist`` (4, 4) in the object frame. Invariant under a
    rigid motion that moves up with the object."""
    up = np.asarray(params.task_up, np.float64)
    up = up / np.linalg.norm(up)
    W = np.asarray(wrist, np.float64)
    return bool(W[:3, 2] @ up > math.sin(float(params.rank_underhand_angle))
                and (W[:3, 3] - np.asarray(com, np.float64)) @ up < 0.0)


def _surface_and_bounds(mesh):
    """(SurfaceQuery, DistanceBounds) of a query mesh: what :meth:`QueryShape.surface` and ``.bounds`` build."""
    from ..proximity import DistanceBounds, SurfaceQuery

    surface = SurfaceQuery(mesh)
    return surface, DistanceBounds.of(surface)


def _codes(values: np.ndarray, known) -> np.ndarray:
    """(n,) int64 codes of string ``values``, equal exactly where the values are: positions in the sorted
    ``known`` ids when they hold every value (a search in a short list: ~10x faster than ``np.unique`` of 100k
    strings), else ``np.unique``'s inverse."""
    ref = np.array(sorted(known), dtype=values.dtype if len(known) else str)
    if len(ref):
        code = np.searchsorted(ref, values).clip(0, len(ref) - 1)
        if np.array_equal(ref[code], values):
            return code.astype(np.int64)
    return np.unique(values, return_inverse=True)[1].reshape(-1).astype(np.int64)


def _next_batch(pending: list, n: int, per_object: int) -> list:
    """Take up to ``n`` poses from ``pending`` (E^w order) with at most ``per_object`` of one source object;
    the poses skipped stay pending for the next batch (diversity across source objects, issue 11 item 4)."""
    batch, count = [], {}
    for p in list(pending):
        if len(batch) >= n:
            break
        if count.get(p.object_id, 0) >= per_object:
            continue
        count[p.object_id] = count.get(p.object_id, 0) + 1
        batch.append(p)
        pending.remove(p)
    if not batch:  # only poses of objects already at the limit are left: take them in order
        batch = pending[:n]
        del pending[:n]
    return batch


def quality_rank(Q: float, alphas, params) -> tuple[bool, float]:
    """(unbounded, ranking key) of a quality Q (issue 11, item 5).

    ``Q = inf`` means the LP was unbounded along every task direction (contact forces that load no modelled
    joint can push along the task: the tendon model bounds nothing). It is flagged and ranked as
    ``params.quality_cap``; a finite Q ranks as itself (capped too); NaN (the LP failed) stays NaN (ranks
    last). In candidates.json an unbounded Q is written as null beside ``Q_unbounded: true`` and ``Q_rank``.
    """
    Q = float(Q)
    if math.isinf(Q) and Q > 0:
        return True, float(params.quality_cap)
    if math.isnan(Q):
        return False, float("nan")
    return False, min(Q, float(params.quality_cap))


def _epsilon(c, hulls=None) -> float:
    """The Ferrari-Canny ε of a candidate's check, computed once and stored in ``c.check["epsilon"]``; with
    ``hulls`` (a :class:`_Hulls`) its hull is taken from there (the same value: :meth:`GraspCheck.epsilon`'s
    wrenches and hull)."""
    if c.check.get("epsilon") is None:
        if hulls is not None:
            w = _wrenches(c)
            c.check["epsilon"] = 0.0 if w is None else hulls.get(w)[0]
        else:
            ch = getattr(c, "_grasp_check", None)
            c.check["epsilon"] = float(ch.epsilon) if ch is not None else 0.0
    return float(c.check["epsilon"])


class _Hulls:
    """:func:`grasplib.evaluate.wrench.hull_epsilon` of wrench sets, some computed ahead in a helper thread
    (qhull runs without the GIL: two hulls at once on two cores). :meth:`prefetch` only starts a hull; a
    result is used when the ranking asks for it (:meth:`get`), so which candidates get an ε, and every value,
    are those of computing each when asked."""

    def __init__(self):
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasplib-hull")
        self._futures: dict = {}

    def prefetch(self, w) -> None:
        """Start the hull of wrenches ``w`` (k, 6) (nothing when None or already started)."""
        if w is not None and w.tobytes() not in self._futures:
            from ..evaluate.wrench import hull_epsilon

            self._futures[w.tobytes()] = self._pool.submit(hull_epsilon, w)

    def get(self, w) -> tuple:
        """``hull_epsilon(w)``: the prefetched result, or computed here (when not started yet)."""
        from ..evaluate.wrench import hull_epsilon

        f = self._futures.pop(w.tobytes(), None)
        if f is not None and not f.cancel():  # running or done: its result
            return f.result()
        return hull_epsilon(w)

    def close(self) -> None:
        """Drop the hulls not started (one running finishes in the background)."""
        self._pool.shutdown(wait=False, cancel_futures=True)


#: upper bounds on epsilon: unit directions u of the 6-D wrench space (ε <= max_i u·w_i for every unit u)
_EPS_DIRECTIONS = 64
#: facet normals of each computed hull (closest to the origin first) reused as directions for the others
_EPS_FACETS = 300
#: added to every upper bound, so that rounding (of the bound and of qhull's facet offsets) can never make a
#: bound fall below the computed ε
_EPS_SLACK = 1e-7
#: ray-shooting LPs (:func:`grasplib.evaluate.wrench.exit_normal`, ~1 ms each) tightening a candidate's bound
#: before its hull (~30 ms) is computed: each walks from the best direction so far towards a facet near the
#: origin (measured: the bound falls from ~4x ε to within 3 % of it at the median in 3 steps)
_EPS_RAY_STEPS = 3


def _wrenches(c):
    """The contact wrenches (k, 6) whose hull gives a candidate's ε, or None when ε is 0 by definition (no
    check, no force closure, no wrench frame, fewer than 2 contacts), as :meth:`GraspCheck.epsilon`; built
    once per candidate (kept on it: the rank asks for them up to three times)."""
    cached = getattr(c, "_wrench_set", False)
    if cached is not False:
        return cached
    ch = getattr(c, "_grasp_check", None)
    w = None
    if ch is not None and ch.force_closure and ch.wrench_frame is not None:
        pts = np.asarray(ch.contact_points, np.float64).reshape(-1, 3)
        if len(pts) >= 2:
            from ..evaluate.wrench import contact_wrenches

            com, scale, mu, edges = ch.wrench_frame
            w = contact_wrenches(pts, ch.contact_normals, com, mu, edges, scale)
    try:
        c._wrench_set = w
    except AttributeError:  # a candidate that takes no attributes: built again when asked again
        pass
    return w


def _hull_epsilon(c, w, hulls=None) -> np.ndarray:
    """Compute and store ``c.check["epsilon"]`` with :func:`grasplib.evaluate.wrench.hull_epsilon` (from
    ``hulls`` when given), as :func:`~grasplib.evaluate.wrench.ferrari_canny` does (the same wrenches and
    hull); returns the normals (n, 6) of its facets closest to the origin."""
    from ..evaluate.wrench import hull_epsilon

    eps, normals = 0.0, np.zeros((0, 6))
    if w is not None:
        eps, eq = hulls.get(w) if hulls is not None else hull_epsilon(w)
        normals = eq[np.argsort(-eq[:, -1], kind="stable")[:_EPS_FACETS], :6]
    c.check["epsilon"] = eps
    return normals


def _by_epsilon(low: list, tier, full, keep, hulls=None, has_twin=None, last=None) -> tuple[list, list]:
    """Take ``low`` in the order of ``sorted(low, key=(tier, -ε, retrieval_rank))`` (stable), calling ``keep``
    on each, until ``full()``; ε is computed lazily. Returns (the candidates taken, in order; the rest).

    Each candidate without ε has an upper bound ``b >= ε``: ``min_u max_i u·w_i`` over unit directions u (+
    ``_EPS_SLACK``): fixed ones, the facet normals of the hulls computed so far (a facet's normal u gives
    ``max_i u·w_i`` = that facet's distance; the ball of radius ε lies inside every supporting half-space) and
    its own ray-shooting normals (:func:`grasplib.evaluate.wrench.exit_normal`). The next candidate is the one
    with the smallest key ``(tier, -(ε or b), retrieval_rank, position)``: when its ε is known, no other can
    come before it (their exact keys are no smaller than their bounded ones); otherwise its bound is first
    tightened by ``_EPS_RAY_STEPS`` ray-shooting LPs (cheap), and when it is still first its ε is computed;
    the choice repeats. The order taken is therefore exactly the full sort's, whichever bounds are used. With
    ``hulls`` (a :class:`_Hulls`), while one hull is computed the runner-up's (the next by key without ε, its
    bound tightened) is started in the helper thread: the same hulls are asked for in the same order.

    ``has_twin(c)`` (optional) says that ``c`` is the same grasp as a candidate already kept: ``keep`` would drop
    it whenever it is taken (the kept ones only grow), so such a candidate, when its ε is not known yet, is
    moved to the rest without its hull: the candidates ``keep`` keeps, their order and their ε are unchanged;
    it is de-duplicated among the rest (against the same first twin) instead of in ε order. ``last()``
    (optional) says that one more kept candidate makes ``full()`` true: then no runner-up is started ahead (the
    candidate whose hull is computed is, with its tightened bound, almost always the one taken, and the
    runner-up's hull would not be asked for)."""
    from ..evaluate.wrench import exit_normal

    n = len(low)
    if n == 0:
        return [], []
    W = [None] * n
    eps = [None] * n
    bound = np.full(n, np.inf)
    best_dir = [None] * n
    shot = [False] * n
    for i, c in enumerate(low):
        e = (c.check or {}).get("epsilon")
        if e is not None:
            eps[i] = float(e)
        else:
            W[i] = _wrenches(c)
            if W[i] is None:
                _hull_epsilon(c, None)
                eps[i] = float(c.check["epsilon"])
    rng = np.random.default_rng(0)
    U = rng.normal(size=(_EPS_DIRECTIONS, 6))
    U /= np.linalg.norm(U, axis=1, keepdims=True)

    def tighten_one(j, dirs):
        vals = (W[j] @ dirs.T).max(axis=0)
        a = int(vals.argmin())
        b = max(float(vals[a]), 0.0) + _EPS_SLACK
        if b < bound[j]:
            bound[j], best_dir[j] = b, dirs[a]

    # the wrench sets without ε as one (m, kmax, 6) block, each padded with copies of its first row (the
    # maxima are unchanged), so that a new set of directions bounds all of them in one product
    open_ = [j for j in range(n) if eps[j] is None]
    kmax = max((len(W[j]) for j in open_), default=0)
    block = np.stack([np.concatenate([W[j], np.repeat(W[j][:1], kmax - len(W[j]), axis=0)]) for j in open_]) \
        if open_ else np.zeros((0, 0, 6))

    def tighten(dirs):
        if len(dirs) == 0 or not open_:
            return
        vals = (block @ dirs.T).max(axis=1)  # (m, d): the support of each set along each direction
        arg = vals.argmin(axis=1)
        b = np.maximum(vals[np.arange(len(open_)), arg], 0.0) + _EPS_SLACK
        for r, j in enumerate(open_):
            if eps[j] is None and b[r] < bound[j]:
                bound[j], best_dir[j] = float(b[r]), dirs[arg[r]]

    def shoot(j):  # walk j's bound down with ray-shooting LPs from its best direction so far
        shot[j] = True
        u = best_dir[j]
        for _ in range(_EPS_RAY_STEPS):
            if u is None:
                return
            u = exit_normal(W[j], u)
            if u is not None:
                tighten_one(j, u[None, :])

    tighten(U)
    remaining = list(range(n))
    taken, seen, skipped = [], {}, []

    def key(i):
        v = eps[i] if eps[i] is not None else bound[i]
        return (tier(low[i]), -v, low[i].retrieval_rank, i)

    while remaining and not full():
        i = min(remaining, key=key)
        if eps[i] is None:
            wkey = W[i].tobytes()
            if has_twin is not None and has_twin(low[i]):  # dropped as a duplicate whatever its ε
                remaining.remove(i)
                skipped.append(i)
                continue
            if wkey in seen:  # the same contacts as a candidate already computed (a grasp retrieved twice)
                low[i].check["epsilon"] = seen[wkey]
            elif not shot[i]:
                shoot(i)
                continue
            else:
                if hulls is not None and not (last is not None and last()):
                    passed = set()  # twins of kept candidates: skipped when reached, no hull
                    while True:  # the runner-up, with its bound tightened first, so that its hull is likely used
                        ahead = min((j for j in remaining if eps[j] is None and j != i and j not in passed
                                     and W[j].tobytes() not in seen and W[j].tobytes() != wkey), key=key,
                                    default=None)
                        if ahead is not None and has_twin is not None and has_twin(low[ahead]):
                            passed.add(ahead)
                            continue
                        if ahead is None or shot[ahead]:
                            break
                        shoot(ahead)
                    if ahead is not None:
                        hulls.prefetch(W[ahead])
                tighten(_hull_epsilon(low[i], W[i], hulls))
                seen[wkey] = low[i].check["epsilon"]
            eps[i] = float(low[i].check["epsilon"])
            continue
        remaining.remove(i)
        keep(low[i])
        taken.append(low[i])
    return taken, [low[i] for i in sorted(remaining + skipped, key=lambda i: (tier(low[i]), low[i].retrieval_rank, i))]


def _check_dict(ch) -> dict:
    """A GraspCheck as a dict without computing its ε (``epsilon`` None: filled in by :func:`_epsilon` for
    the candidates that are ranked by it or returned; a 6-D hull each)."""
    d = {k: getattr(ch, k) for k in ("max_penetration", "skin_penetration", "object_penetration", "n_contacts",
                                     "n_patches", "thumb_contact", "thumb_opposes", "force_closure", "valid",
                                     "failed")}
    d["thumb_angle"] = ch.thumb_angle if math.isfinite(ch.thumb_angle) else None
    d["contacts_per_segment"] = dict(ch.contacts_per_segment)
    d["epsilon"] = None if ch.force_closure else 0.0
    return d


def _check_reason(ch, P) -> str:
    """One line on why a candidate failed its check (the check's own numbers)."""
    f = ch.failed
    if f == "penetration":
        return (f"skin {ch.max_penetration * 1e3:.2f} mm inside the object (limit "
                f"{P.valid_penetration * 1e3:g} mm)")
    if f == "contacts":
        return f"{ch.n_contacts} hand segments touch (at least {P.valid_min_contacts})"
    if f == "patches":
        return f"{ch.n_patches} contact patches (at least {P.valid_min_patches})"
    if f == "thumb":
        if not ch.thumb_contact:
            return "the thumb does not touch"
        ang = "-" if not math.isfinite(ch.thumb_angle) else f"{np.degrees(ch.thumb_angle):.0f} deg"
        limit = np.degrees(P.eval_thumb_opposition)
        return f"the thumb touches but does not oppose the fingers ({ang} < {limit:g} deg)"
    if f == "force_closure":
        return f"the contacts are not in force closure at mu = {P.eval_friction:g}"
    return str(f)


def contact_fit(transforms: np.ndarray, contact_points: np.ndarray, contact_normals: np.ndarray, shape,
                params) -> np.ndarray:
    """(n,) how well a pose's contacts, moved by each transform, lie on the query: the RMS over the contacts
    of ``sqrt(d² + (α·θ)²)``, d the exact distance to the whole mesh and θ the angle between the moved contact
    normal and the normal of the nearest surface sample (α = ``params.alpha``, the paper's weighting of
    angles against distances, Eq. 2), metres; the clustering's order (best fit first)."""
    n = len(transforms)
    if n == 0:
        return np.zeros(0)
    X, ang2, clip = _fit_parts(transforms, contact_points, contact_normals, shape, params)
    sd = shape.surface.signed_distance(X, clip=clip)
    e2 = np.minimum(np.abs(sd), clip) ** 2 + ang2
    return np.sqrt(e2.reshape(n, -1).mean(axis=1))


def _fit_parts(transforms, contact_points, contact_normals, shape, params):
    """The moved contacts ``X`` (n·m, 3), the angle terms ``(α·θ)²`` (n·m,) of :func:`contact_fit` and its
    distance clip (m): everything of the fit but the exact distances."""
    X = apply(transforms, np.asarray(contact_points, np.float64)).reshape(-1, 3)
    N = rotate(transforms, np.asarray(contact_normals, np.float64)).reshape(-1, 3)
    clip = 2.0 * float(params.contact_dist)
    # the normal of the nearest surface sample (smoothly interpolated), not of the nearest face: at an edge
    # the nearest face flips with rounding and its normal jumps (a rigid motion changed a fit by 0.4 mm)
    _, idx = shape.nearest_whole_point(X, upper=clip)
    normals = shape.whole_normals
    found = idx < len(normals)
    cos = np.einsum("ij,ij->i", N, normals[np.where(found, idx, 0)])
    theta = np.where(found, np.arccos(np.clip(cos, -1.0, 1.0)), np.pi)
    return X, (float(params.alpha) * theta) ** 2, clip


def _deepest(sd: np.ndarray, radius: np.ndarray, floor: float) -> np.ndarray:
    """(n,) the deepest capsule-axis point of each of n alignments: ``max(0, radius − sd)`` over its k points,
    ``sd`` (n, k) their signed distances (m; NaN: not measured, counted as no depth), ``radius`` (k,) m;
    depths under ``floor`` (the field's error) count as none, so that whether the bounds certified a point
    (their grid is the object frame's) changes no fit."""
    depth = np.fmax(0.0, radius - sd)
    depth[depth < floor] = 0.0
    return depth.max(axis=1)


class _LazyFit:
    """The clustering fits of one pose's alignments (:func:`contact_fit` + the deepest capsule-axis point)
    in three levels, each a bound of the next (every operation is monotone, so in floating point too):
    ``lower`` (n,) the angle terms alone + the depth of the axis points the certain bounds settled (free),
    ``tighten(idx)`` + the deepest point by the field (searched for those alignments' points only), and
    ``exact(idx)`` the fits, with the exact distances. Each value is the one of the computation over all the
    alignments at once (the field's search radius is fixed from all of them: :class:`FieldDistances`)."""

    def __init__(self, shape, X, ang2, clip, field: FieldDistances, radius, floor):
        n = field.sd.size // len(radius)
        self.shape, self.clip, self.field = shape, clip, field
        self.radius, self.floor = radius, float(floor)
        m = len(X) // n
        self.X = X.reshape(n, m, 3)
        self.ang2 = ang2.reshape(n, m)
        self.angle = np.sqrt(self.ang2.mean(axis=1))
        self.deepest = np.full(n, np.nan)  # by the field (tighten)
        self.lower = self.angle + _deepest(field.sd.reshape(n, -1), radius, self.floor)

    def tighten(self, idx) -> np.ndarray:
        idx = np.asarray(idx, np.int64)
        new = idx[np.isnan(self.deepest[idx])]
        if len(new):
            k = len(self.radius)
            unknown = np.isnan(self.deepest)
            if 2 * (len(unknown) - unknown.sum() + len(new)) > len(unknown):  # most alignments are asked for
                # (the contacts fit far worse than the depth differs: the 10k replicas' windex): all the rest
                # in one search, large enough to be sorted
                new = np.flatnonzero(unknown)
            new = np.sort(new)
            self.field.measure((new[:, None] * k + np.arange(k)).reshape(-1))  # their points' indices
            self.deepest[new] = _deepest(self.field.sd.reshape(-1, k)[new], self.radius, self.floor)
        return self.angle[idx] + self.deepest[idx]

    def exact(self, idx) -> np.ndarray:
        idx = np.asarray(idx, np.int64)
        self.tighten(idx)  # the deepest points first (the bound's term, added last as in the full sum)
        sd = self.shape.surface.signed_distance(self.X[idx].reshape(-1, 3), clip=self.clip)
        e2 = np.minimum(np.abs(sd), self.clip) ** 2 + self.ang2[idx].reshape(-1)
        return np.sqrt(e2.reshape(len(idx), -1).mean(axis=1)) + self.deepest[idx]


def _max_targeted(r: np.ndarray, is_target: np.ndarray) -> np.ndarray:
    """(C,) largest residual over the targeted sites of each candidate (NaN when none was targeted)."""
    m = np.where(is_target, r, -np.inf).max(axis=1)
    return np.where(is_target.any(axis=1), m, np.nan)


def _seed_argument(seed, rng, where: str):
    """The one randomness argument: ``seed`` (int, Generator or None), or the deprecated ``rng`` alias."""
    if rng is None:
        return seed
    warnings.warn(f"{where}(rng=...) is deprecated: pass the Generator as seed=..."
                  + (" (seed= was ignored, rng= won)" if seed is not None else ""), DeprecationWarning,
                  stacklevel=3)
    return rng


def run_query(library, mesh, region=None, params: Params = DEFAULT, task="hold", mass=None, top=None,
              seed: int | np.random.Generator | None = None, rng: np.random.Generator | None = None,
              **kw) -> QueryResult:
    """One-shot :class:`GraspQuery` (``GraspQuery(library, params, task, mass, top).run(mesh, region)``);
    ``seed`` as in :meth:`GraspQuery.run`, ``rng`` its deprecated alias."""
    seed = _seed_argument(seed, rng, "run_query")
    return GraspQuery(library, params, task=task, mass=mass, top=top).run(mesh, region, seed=seed, **kw)

"""The query pipeline: sample → retrieve → align → prune → cluster → refine → score → rank.

>>> q = GraspQuery("mylib", task="hold", mass=0.4)            # doctest: +SKIP
>>> res = q.run("bottle.obj", region={"box": {...}}, seed=0)  # doctest: +SKIP
>>> res.to_frame(); print(res.explain("mug")); res.save("out")  # doctest: +SKIP

Randomness: one generator (from ``seed``, default ``params.seed``, or passed as ``rng``) is split into
independent streams for sampling, alignment and clustering, and each retrieved pose gets its own stream
keyed by its grasp id, so a pose's alignments do not depend on which other poses were retrieved. The same
mesh, moved rigidly, with the same seed, draws the same samples (moved), hence the same retrieval and the
same alignments, moved. The fast path's threads (the shape's structures built during retrieval, two poses
aligned and pruned at a time) change no result: the builds are deterministic and the per-pose streams do
not depend on the order poses are processed in; clustering, which shares one stream, runs in pose order.
"""
from __future__ import annotations

import logging
import math
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..errors import QueryError
from ..params import DEFAULT, Params
from .align import align_pose
from .cluster import CLUSTER_METHODS, cluster_by_fit, cluster_transforms
from .prune import TESTS, apply, capsule_samples, prune_transforms
from .refine import refine, settle
from .results import Candidate, PoseReport, QueryResult, breakdown_fields
from .score import score_candidates
from .shape import QueryShape, canonical_mesh

log = logging.getLogger(__name__)

#: threads aligning and pruning the retrieved poses on the fast path (the machine has 2 cores)
POSE_THREADS = 2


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
            import json

            try:
                selector = json.loads(text)
            except ValueError as e:
                raise QueryError(f"region {region!r} is not valid JSON: {e}") from None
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
    max_pairs : first feature pairs examined per pose in alignment (default ``params.align_max_pairs``;
        see :mod:`grasplib.query.align`)
    fast : the fast paths (default; docs/query.md "Speed"). False runs the reference implementation: third
        points by k-d tree in alignment, every transform's distances measured in pruning, sklearn k-means,
        refinement to ``ik_tol`` or ``ik_max_iter`` without the stall test (benchmarks, tests)

    Raises
    ------
    StaleIndexError
        when the library's index does not match its grasps or ``params`` (with the reason).
    """

    def __init__(self, library, params: Params = DEFAULT, task="hold", mass=None, top: int | None = None,
                 index=None, max_pairs: int | None = None, fast: bool = True):
        from ..indexdata import load_index

        self.params = params
        self.snapshot = _open_snapshot(library)
        self.index = index if index is not None else load_index(self.snapshot, params)
        self.task_spec, self.mass = task, mass
        self.top = top
        self.max_pairs = int(params.align_max_pairs if max_pairs is None else max_pairs)
        self.fast = bool(fast)
        self._hands: dict = {}
        self._names = {oid: o.name for oid, o in self.snapshot.objects.items()}

    def hand(self, hand_id: str):
        """The HandModel of a library hand record (cached)."""
        if hand_id not in self._hands:
            from ..hand import HandModel

            rec = self.snapshot.hands[hand_id]
            self._hands[hand_id] = HandModel.from_definition(rec.definition, source=f"library hand {hand_id}")
        return self._hands[hand_id]

    # ------------------------------------------------------------------ run
    def run(self, mesh, region=None, *, rng: np.random.Generator | None = None, seed: int | None = None,
            units: str | None = None, name: str | None = None, task=None, mass=None) -> QueryResult:
        """Run the query on ``mesh`` (a trimesh in metres or a mesh file) or a region of it.

        Parameters
        ----------
        mesh : trimesh.Trimesh or path
        region : None (whole), a selector dict or string (grasplib.regions), or an (f,) bool face mask
        rng, seed : the randomness (rng wins; default seed ``params.seed``)
        units : units of a mesh file (None: detect)
        name : label of the query in the metadata
        task, mass : override the query's task / mass for this run

        Returns
        -------
        QueryResult (no candidates, with ``reason``, when nothing plausible was found)
        """
        P = self.params
        timings = {}
        t0 = time.perf_counter()
        mesh_label = name or "<mesh>"
        if isinstance(mesh, (str, Path)):
            from ..mesh import load_mesh

            mesh_label = name or str(mesh)
            mesh, _report = load_mesh(mesh, units)
        if rng is None:
            seed = P.seed if seed is None else int(seed)
            rng = np.random.default_rng(seed)
        r_sample, r_align, r_cluster = rng.spawn(3)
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
        from ..mesh import centre_of_mass, surface_area

        area = surface_area(mesh, face_mask)
        meta["area_m2"] = area
        n_feat = area * P.feature_density
        if n_feat > P.max_query_features:
            return empty(f"the query surface is {area:.3g} m² ({area * 1e4:.3g} cm²), far larger than a hand "
                         f"grasps: sampling it would need {n_feat:.3g} pair features (limit "
                         f"{P.max_query_features:.3g}); select the part to grasp with a region")
        t = time.perf_counter()
        try:
            shape = QueryShape.from_mesh(mesh, P, r_sample, face_mask)
        except QueryError as e:
            return empty(f"cannot sample the query: {e.message}")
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
        # every pose scored (and reported) in a small library; the index's exact pre-filter in a big one
        exhaustive = self.index.n_poses < P.prefilter_min_poses
        try:
            ranking = self.index.score(shape.query_features, top=None if exhaustive else n_top,
                                       prefilter=not exhaustive and self.index.has_prefilter)
        finally:
            if prep is not None:
                prep.shutdown(wait=True)  # the shape is the main thread's again
        if prep is not None:
            prepared.result()  # re-raises an error of the builds
        timings["retrieve"] = time.perf_counter() - t
        poses = []
        for r, row in enumerate(ranking.itertuples(index=False)):
            poses.append(PoseReport(row.grasp_id, row.object_id, self._names.get(row.object_id, row.object_id),
                                    row.region, r + 1, float(row.E), float(row.Ew), r < n_top))
        kept = [p for p in poses if p.retrieved]
        if not kept:
            return empty("the library has no pose to retrieve", poses, shape)

        # --- align, prune, cluster per pose ------------------------------------------------------------
        timings.update(align=0.0, prune=0.0, cluster=0.0)
        reps = []  # (pose report, grasp record, transform, cluster, size, n_alignments)
        n_transforms = 0
        hands = {pid: self.hand(self.snapshot.grasps[pid].hand_id) for pid in (p.grasp_id for p in kept)}

        def align_and_prune(p):
            g = self.snapshot.grasps[p.grasp_id]
            prng = np.random.default_rng([align_key, zlib.crc32(p.grasp_id.encode())])
            t = time.perf_counter()
            al = align_pose(g.contact_points[g.triangle], g.contact_normals[g.triangle], shape, P, prng,
                            max_pairs=self.max_pairs, method="grid" if self.fast else "tree")
            t_al = time.perf_counter() - t
            t = time.perf_counter()
            axis, radius = capsule_samples(*hands[p.grasp_id].capsules(g.joint_angles, g.wrist_pose),
                                           P.prune_axis_spacing)
            # contacts off the alignment triangle first: the triangle's lie on the query by construction,
            # so the others decide most transforms (the test is on all of them: the order changes no verdict)
            first = np.r_[np.setdiff1d(np.arange(len(g.contact_points)), g.triangle), g.triangle]
            pr = prune_transforms(al.transforms, g.contact_points[first], g.contact_normals[first], axis, shape, P,
                                  skin_offset=radius, method="bounds" if self.fast else "field")
            fit = contact_fit(al.transforms[pr.keep], g.contact_points, shape, P)
            return g, al, pr, t_al, time.perf_counter() - t, fit

        t = time.perf_counter()
        if self.fast and len(kept) > 1:
            # poses in 2 threads (numpy and the tree searches release the GIL): each pose has its own
            # generator and the shape is read-only once prepared, so the results are those of a loop; the
            # clustering (one shared generator) stays in pose order below
            with ThreadPoolExecutor(max_workers=POSE_THREADS, thread_name_prefix="grasplib-pose") as ex:
                done = list(ex.map(align_and_prune, kept))
        else:
            done = [align_and_prune(p) for p in kept]
        wall = time.perf_counter() - t
        busy = sum(d[3] + d[4] for d in done)
        scale = wall / busy if busy > 0 else 1.0  # overlapping stage times shared out in proportion: the
        timings["align"] = scale * sum(d[3] for d in done)  # stages still sum to the wall time
        timings["prune"] = scale * sum(d[4] for d in done)
        for p, (g, al, pr, _, _, fit) in zip(kept, done):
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
            if P.cluster_method == "fit":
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
        meta["n_transforms"] = n_transforms
        if not reps:
            tot = {k: sum(p.pruned.get(k, 0) for p in kept) for k in TESTS}
            if n_transforms == 0:
                why = (f"no test triangle of the query matched the alignment triangle of any of the "
                       f"{len(kept)} retrieved poses (edges within {P.eps_edge * 100:g} cm, normal angles "
                       f"within {P.eps_angle:g} rad)")
            else:
                why = (f"{n_transforms} alignments of the {len(kept)} retrieved poses were found but none "
                       f"survived pruning (" + ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in tot.items())
                       + ")")
            return empty(why, poses, shape)

        # --- refine (batched per hand) -----------------------------------------------------------------
        t = time.perf_counter()
        C = len(reps)
        q0 = np.stack([g.joint_angles for _, g, *_ in reps])
        wrists = np.stack([T @ g.wrist_pose for _, g, T, *_ in reps])
        hand_ids = [g.hand_id for _, g, *_ in reps]
        refined_q = np.empty_like(q0)
        iters = np.zeros(C, np.int64)
        r_start = np.full(C, np.nan)
        r_end = np.full(C, np.nan)
        settled_pen = np.full(C, np.nan)
        wrist_shift = np.zeros(C)
        finger_state = np.full((C, 5), "", dtype=object)
        for hid in dict.fromkeys(hand_ids):
            idx = np.array([i for i, h in enumerate(hand_ids) if h == hid])
            hand = self.hand(hid)
            mask = np.zeros((len(idx), hand.n_sites), bool)
            for row, i in enumerate(idx):
                mask[row, reps[i][1].contact_sites] = True
            ref = refine(hand, q0[idx], wrists[idx], mask, shape, P,
                         stall=self.fast)
            iters[idx] = ref.iterations
            r_start[idx] = _max_targeted(ref.initial_residual, ref.is_target)
            r_end[idx] = _max_targeted(ref.final_residual, ref.is_target)
            st = settle(hand, ref.q, wrists[idx], shape, P)
            refined_q[idx] = st.q
            wrists[idx] = st.wrists
            settled_pen[idx] = st.penetration
            wrist_shift[idx] = st.wrist_shift
            finger_state[idx] = st.finger_state
        timings["refine"] = time.perf_counter() - t

        # --- score ------------------------------------------------------------------------------------
        meta["n_scored"] = C  # quality LPs solved: one per cluster representative
        t = time.perf_counter()
        com = centre_of_mass(mesh)
        scores = [None] * C
        for hid in dict.fromkeys(hand_ids):
            idx = np.array([i for i, h in enumerate(hand_ids) if h == hid])
            tasks = candidate_tasks(task_obj, wrists[idx], P) if built_in else task_obj
            for i, s in zip(idx, score_candidates(self.hand(hid), refined_q[idx], wrists[idx], shape, tasks,
                                                  P, com)):
                scores[i] = s
        timings["score"] = time.perf_counter() - t

        # --- rank -------------------------------------------------------------------------------------
        cands = []
        for i, (p, g, T, cl, size, n_al) in enumerate(reps):
            hand = self.hand(g.hand_id)
            s = scores[i]
            names = list(hand.site_names)
            touching = set(s.sites.tolist())
            reached = [names[k] for k in g.contact_sites if k in touching]
            missed = [names[k] for k in g.contact_sites if k not in touching]
            cands.append(Candidate(
                rank=0, grasp_id=p.grasp_id, object_id=p.object_id, object_name=p.object_name,
                source_region=p.region, retrieval_rank=p.retrieval_rank, Ew=p.Ew, transform=T,
                wrist_pose=wrists[i], joint_angles=refined_q[i], captured_angles=q0[i], cluster=cl,
                cluster_size=size, n_alignments=n_al, contact_sites=[names[k] for k in s.sites],
                contact_points=s.points, contact_normals=s.normals, pose_contacts_reached=reached,
                pose_contacts_missed=missed, max_penetration=float(settled_pen[i]), ik_iterations=int(iters[i]),
                ik_residual_start=float(r_start[i]), ik_residual_end=float(r_end[i]), Q=s.Q, alphas=s.alphas,
                binding=s.binding, pruned=dict(p.pruned), notes=list(s.notes),
                wrist_shift=float(wrist_shift[i]), finger_state=[str(x) for x in finger_state[i]],
                **breakdown_fields(s.quality, hand, s.sites)))
        order = sorted(range(C), key=lambda i: (-np.nan_to_num(cands[i].Q, nan=-np.inf), cands[i].retrieval_rank))
        kept_c, dropped = [], []
        for i in order:
            c = cands[i]
            if not (c.Q > P.min_quality):
                c.dropped = (f"Q = {c.Q:.4g} <= min_quality {P.min_quality:g}" if np.isfinite(c.Q)
                             else "the quality LP failed")
                dropped.append(c)
            else:
                kept_c.append(c)
        if self.top is not None and len(kept_c) > self.top:
            for c in kept_c[self.top:]:
                c.dropped = f"beyond the top {self.top}"
            dropped = kept_c[self.top:] + dropped
            kept_c = kept_c[: self.top]
        for r, c in enumerate(kept_c):
            c.rank = r + 1
        for p in poses:
            mine = [c for c in cands if c.grasp_id == p.grasp_id]
            p.candidates = sum(1 for c in mine if not c.dropped)
            p.dropped = sum(1 for c in mine if c.dropped)
            if mine:
                p.best_Q = max(float(np.nan_to_num(c.Q, nan=-np.inf)) for c in mine)
        timings["total"] = time.perf_counter() - t0
        reason = ""
        if not kept_c:
            reason = (f"all {C} candidates were dropped by task-based pruning (Q <= {P.min_quality:g} for task "
                      f"{task_obj.name!r}: the refined hands cannot push along every task direction)")
        res = QueryResult(kept_c, dropped, poses, meta, reason, shape)
        res.hands = {c.grasp_id: self.hand(self.snapshot.grasps[c.grasp_id].hand_id) for c in cands}
        log.info("query %s: %d candidates (%d dropped) in %.3f s", mesh_label, len(kept_c), len(dropped),
                 timings["total"])
        return res


def contact_fit(transforms: np.ndarray, contact_points: np.ndarray, shape, params) -> np.ndarray:
    """(n,) RMS distance (m) of a pose's contacts, moved by each transform, to the query's nearest surface
    samples (the whole mesh's oriented points); the clustering's order (best fit first)."""
    if len(transforms) == 0:
        return np.zeros(0)
    X = apply(transforms, np.asarray(contact_points, np.float64))
    d, _ = shape.nearest_whole_point(X.reshape(-1, 3), upper=2.0 * params.contact_dist)
    d = np.minimum(d, 2.0 * params.contact_dist).reshape(len(transforms), -1)
    return np.sqrt(np.mean(d ** 2, axis=1))


def _max_targeted(r: np.ndarray, is_target: np.ndarray) -> np.ndarray:
    """(C,) largest residual over the targeted sites of each candidate (NaN when none was targeted)."""
    m = np.where(is_target, r, -np.inf).max(axis=1)
    return np.where(is_target.any(axis=1), m, np.nan)


def run_query(library, mesh, region=None, params: Params = DEFAULT, task="hold", mass=None, top=None,
              rng: np.random.Generator | None = None, seed: int | None = None, **kw) -> QueryResult:
    """One-shot :class:`GraspQuery` (``GraspQuery(library, params, task, mass, top).run(mesh, region)``)."""
    return GraspQuery(library, params, task=task, mass=mass, top=top).run(mesh, region, rng=rng, seed=seed, **kw)

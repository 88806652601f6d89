"""Task-based scoring (paper §10): the tendon LP quality Q of each refined candidate.

A candidate's contacts, after refinement, are the hand's sites within ``params.contact_threshold`` of the
whole query mesh (or inside it), every one of the 38 sites and not only the pose's recorded contacts: a
refined finger that came to rest on the object pushes on it. Each contact's point is the nearest surface
point, its normal the outward face normal there (on an edge or vertex, the direction from that point to the
site: :meth:`grasplib.proximity.SurfaceQuery.contact_normals`), its Jacobian ``hand.site_jacobian`` in the object frame
(the candidate's wrist pose maps into it). :func:`grasplib.quality.grasp_quality` does the rest.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .._threads import in_threads
from .refine import exact_signed_distance

log = logging.getLogger(__name__)


@dataclass
class Score:
    """Quality of one candidate.

    Attributes
    ----------
    Q : float (0 when the grasp cannot push along some task direction; NaN if the LP failed)
    alphas : (t,) per-direction largest wrench magnitude
    binding : index of the direction attaining Q (-1 when there was no LP)
    sites : (c,) int, contact sites after refinement
    points, normals : (c, 3) contact points on the surface and outward normals there
    site_distance : (38,) float, signed distance of every site to the surface (m): exact inside the object
        and within ``params.contact_threshold`` of it; beyond, on a closed mesh, ``+inf`` (not measured)
    max_penetration : float, deepest skin point (m, >= 0; NaN when not measured: ``depth=False``)
    notes : list of str
    """

    Q: float
    alphas: np.ndarray
    binding: int
    sites: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    site_distance: np.ndarray
    max_penetration: float
    notes: list = field(default_factory=list)
    quality: object = None  #: the full grasplib.quality.QualityResult (None without an LP)


def capsule_depth(shape, axis: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(C,) exact deepest penetration (m, >= 0) of capsules sampled as axis points ``axis`` (C, k, 3) with
    radii ``radius`` (k,): ``max(0, radius − sd)``.

    Points the certain bounds (:attr:`QueryShape.bounds`, closed meshes) put outside and at least their
    radius away cannot penetrate: only the others are measured exactly (the costly query).
    """
    C, k, _ = axis.shape
    sd = np.full((C, k), np.inf)
    todo = np.ones((C, k), bool)
    if shape.bounds is not None and shape.closed:
        side, lower = shape.bounds.bounds(axis)
        todo = ~((side > 0) & (lower >= radius))
    if todo.any():
        # a point outside and farther than the largest radius adds no depth (+inf: not measured)
        sd[todo] = exact_signed_distance(shape, axis[todo], float(np.max(radius)))
    return np.maximum(0.0, radius - sd).max(axis=1)


def score_candidates(hand, q: np.ndarray, wrists: np.ndarray, shape, task, params, com,
                     depth: bool = True, workers: int = 1) -> list[Score]:
    """Score a batch of refined candidates.

    Parameters
    ----------
    hand : HandModel
    q : (C, 21) refined joint angles ; wrists : (C, 4, 4) wrist poses in the query's object frame
    shape : QueryShape (the whole mesh's exact SurfaceQuery is used)
    task : grasplib.tasks.Task, or a sequence of C tasks (one per candidate: the pipeline turns a built-in
        task's horizontal axes with each candidate's hand, see ``pipeline.candidate_tasks``)
    params : Params
    com : (3,) centre of mass of the query mesh
    depth : measure each candidate's deepest skin point (``Score.max_penetration``; exact distances of the
        capsule axes, the costly part of scoring). False: NaN (the query reports the final check's instead)
    workers : threads for the candidates' LPs (1: the calling thread); the candidates are independent, so
        each score is the one a single thread gives

    Returns
    -------
    list of :class:`Score`, one per candidate
    """
    from ..quality import QualityLPError, grasp_quality
    from .prune import capsule_samples

    q = np.atleast_2d(q)
    C = len(q)
    if C == 0:
        return []
    tasks = list(task) if isinstance(task, (list, tuple)) else [task] * C
    if len(tasks) != C:
        raise ValueError(f"{len(tasks)} tasks for {C} candidates")
    pos, _ = hand.sites(q, wrists)
    S = pos.shape[1]
    # contact normals, not the reported face's: on an edge or vertex that face is a rounding tie, and a rigid
    # motion of the query could swap it for its neighbour (the friction cones with it)
    # (sites certainly outside and farther than contact_threshold touch nothing: they skip the exact search)
    sd, closest, _, fnorm = exact_signed_distance(shape, pos.reshape(-1, 3), float(params.contact_threshold),
                                                  return_closest=True, normals="contact")
    sd = sd.reshape(C, S)
    closest = closest.reshape(C, S, 3)
    fnorm = fnorm.reshape(C, S, 3)
    # deepest skin point, exactly: capsule radius minus the signed distance of its axis (see prune.py)
    if depth:
        a, b, radius = hand.capsules(q, wrists)
        axis, off = zip(*(capsule_samples(a[c], b[c], radius, params.prune_axis_spacing) for c in range(C)))
        axis, off = np.stack(axis), off[0]
        depth = capsule_depth(shape, axis, off)
    else:
        depth = np.full(C, np.nan)
    is_palm = np.asarray(hand.site_is_palm, bool)

    def one(c):  # one LP per candidate: HiGHS dominates, the loop is not the cost
        task = tasks[c]
        sites = np.flatnonzero(sd[c] <= params.contact_threshold)
        notes = []
        if len(sites) == 0:
            notes.append("no site touches the object after refinement")
            return Score(0.0, np.zeros(task.n), -1, sites, np.zeros((0, 3)), np.zeros((0, 3)), sd[c],
                         float(depth[c]), notes)
        J = hand.site_jacobian(q[c], wrists[c], sites=sites)
        tendons = hand.tendons_at(q[c])  # moment arms at the refined posture (constant for Table III)
        try:
            res = grasp_quality(closest[c, sites], fnorm[c, sites], J, tendons, task, params, com=com,
                                is_palm=is_palm[sites], strict=False)
        except QualityLPError as e:  # one bad LP must not sink the query: the candidate gets Q = NaN
            log.warning("quality LP failed for a candidate: %s", e)
            notes.append(f"quality LP failed: {e}")
            return Score(float("nan"), np.full(task.n, np.nan), -1, sites, closest[c, sites], fnorm[c, sites],
                         sd[c], float(depth[c]), notes)
        notes.extend(res.notes)
        return Score(float(res.Q), np.asarray(res.alphas, np.float64), int(res.binding), sites,
                     closest[c, sites], fnorm[c, sites], sd[c], float(depth[c]), notes, res)

    if workers > 1:
        hand.tendons_at(q[0])  # the hand's lazily loaded tendon model, built here once rather than per thread
    return in_threads(one, C, workers, "grasplib-score")

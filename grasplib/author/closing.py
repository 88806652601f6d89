"""Authoring one grasp: place the hand on an object and close it, as GraspIt's autograsp does.

:func:`author_grasp` takes the hand, an object mesh, an approach (a target point on or in the object, the
direction the palm faces and the direction the fingers point) and a starting posture, and returns joint
angles, a wrist pose and a report:

1. **Place.** The hand, in the posture's preshape, is oriented so its palmar +z is the approach direction and
   its distal +y the finger direction; it slides along the approach line through the target point (its aim
   point, e.g. the palm centre, stays on that line) until its skin first comes within
   ``Params.author_palm_gap`` of the object, or (postures with ``reach``, the precision grasps) until the aim
   point reaches the target.
2. **Close.** Each finger closes along the posture's closing rates (:func:`grasplib.author.fingers.close_finger`).
   Obstacles are the object, the palm, and for the thumb the already-closed fingers.
2b. **Oppose the thumb** (postures with ``thumb="oppose"``): the thumb's CMC pre-rotation is searched over its
   whole range (:func:`grasplib.author.thumb.close_thumb`) so that its pad touches the object facing it and
   pushing toward the fingers' contacts. During placement the thumb's phalanges are ignored and its
   metacarpal (the thenar) is held at rest, so the palm stops where the thenar meets the object.
3. **Resolve.** Any skin point left deeper than ``Params.author_penetration_tol`` inside the object backs its
   finger off along the closing path; a palm that penetrates moves the wrist back along the approach.

Distances come from :class:`grasplib.proximity.CompoundDistance` (fast sampled field while closing, exact at
the end; the union of the closed parts of a compound mesh). Everything is deterministic.
"""
from __future__ import annotations

import logging

import numpy as np

from grasplib.errors import AuthorError
from grasplib.params import DEFAULT, Params
from grasplib.proximity import CompoundDistance

from .chains import HandChains, aim_point, hand_orientation, posture_vectors, skin_points
from .fingers import PATH_CHUNK, Obstacles, close_finger, open_clear
from .postures import FINGERS, POSTURES, Posture
from .report import AuthorReport, measure, skin_distance
from .thumb import THUMB_CURL, THUMB_DOFS, close_thumb

log = logging.getLogger(__name__)

__all__ = ["author_grasp", "place_hand", "resolve_penetration"]


def place_hand(ch: HandChains, dist: CompoundDistance, q0, R, point, params: Params, aim, ignore=None,
               reach: bool = False):
    """Wrist pose with the hand slid along the approach until its skin is ``palm_gap`` from the object.

    ``aim`` : (3,) hand-frame point kept on the approach line; ``ignore`` : (K,) bool, skin points that do
    not stop the approach (the thumb, opened afterwards); ``reach``: stop where the aim point reaches
    ``point`` if the skin has touched nothing before (a precision grasp's fingertips at the object).
    """
    hand = ch.dense
    z = R[:, 2]
    centre_h = aim
    skin_h = hand.skin(q0)[0]  # (K, 3) in the hand frame
    if ignore is not None:
        skin_h = skin_h[~ignore]
    skin_o = skin_h @ R.T  # rotated, not yet translated
    # start far enough back that no skin point can be near the object
    span = float(np.max(np.linalg.norm(skin_h - centre_h, axis=1)))
    start = float(np.max(dist.mesh.extents)) + span + params.author_approach_clearance
    base = np.asarray(point, np.float64) - R @ centre_h - start * z  # wrist position at travel 0
    travel = np.arange(0.0, 2 * start, params.author_approach_step)
    if reach:
        travel = np.append(travel[travel < start], start)
    hit = []
    for lo in range(0, len(travel), PATH_CHUNK):  # the first travel step within the gap (a batch at a time)
        pts = base + skin_o[None] + travel[lo:lo + PATH_CHUNK, None, None] * z  # (n, K, 3)
        near = dist.fast(pts).min(axis=1) <= params.author_palm_gap
        if near.any():
            hit = [lo + int(np.argmax(near))]
            break
    if len(hit) == 0:
        if reach:
            lo = start
        else:
            raise AuthorError(f"the hand never reaches the object along approach {np.round(z, 3).tolist()} "
                              f"through {np.round(point, 4).tolist()}")
    else:
        k = int(hit[0])
        if k == 0:
            raise AuthorError("the hand starts inside the object: move the target point or the approach")
        lo, hi = travel[k - 1], travel[k]
        for _ in range(12):  # bisection on the travel to ~1 um
            mid = 0.5 * (lo + hi)
            if dist.fast(base + skin_o + mid * z).min() <= params.author_palm_gap:
                hi = mid
            else:
                lo = mid
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = base + lo * z
    return T



def author_grasp(hand, mesh, palm_position, approach, finger, posture: str | Posture = "power_cylinder",
                 params: Params | None = None,
                 distance: CompoundDistance | None = None, aim="palm"):
    """Author a grasp: place the hand along an approach and close it onto the object.

    Parameters
    ----------
    hand : grasplib.hand.HandModel
    mesh : trimesh.Trimesh, metres, object frame
    palm_position : (3,) target point (m, object frame); the palm centre travels along the approach line
        through it, so a point inside the object (e.g. on its axis) aims the palm at that point
    approach : (3,) direction the palm faces, toward the object (the hand's +z); at the touch point the
        object's outward normal is about ``-approach``
    finger : (3,) direction the fingers point (the hand's +y), made orthogonal to ``approach``
    posture : a name in :data:`POSTURES` or a :class:`Posture`
    params : grasplib Params (``contact_threshold`` decides which sites count as contacts; the
        ``author_*`` fields tune the search)
    distance : a prebuilt :class:`CompoundDistance` of ``mesh`` (reuse it when authoring several grasps)
    aim : which point of the hand travels along the approach line: ``"palm"`` (centre), ``"knuckles"`` or a
        hand-frame point, see :func:`aim_point`

    Returns
    -------
    q : (21,) float64 joint angles, rad
    wrist : (4, 4) float64 hand frame in the object frame
    report : AuthorReport
    """
    params = params or DEFAULT
    if isinstance(posture, str):
        if posture not in POSTURES:
            raise AuthorError(f"unknown posture {posture!r} (known: {', '.join(POSTURES)})")
        posture = POSTURES[posture]
    point = np.asarray(palm_position, np.float64)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise AuthorError(f"palm position must be 3 finite numbers (m), got {palm_position}")
    R = hand_orientation(approach, finger)
    dist = distance or CompoundDistance(mesh, params.author_sample_density, params.author_field_bound,
                                           params.author_field_cell)
    ch = HandChains.of(hand, params.author_skin_spacing)
    lim = np.asarray(hand.limits, np.float64)
    q, rate = posture_vectors(hand, posture)
    moving = tuple(fg for fg in FINGERS if any(rate[hand.dof_index(f"{fg}_{j}")] for j in
                                                       ("mcp_flex", "pip_flex", "dip_flex")))
    aim_h = aim_point(hand, aim, q, moving)
    # the thumb's phalanges, often abducted out of the palm's plane, do not stop the approach: they open out of
    # the way; its metacarpal (the thenar eminence, part of the palm's surface) does
    thumb = "thumb" if "thumb" in ch.finger_names() else None
    ignore = None
    if thumb:
        phal = [g for g in ch.segments(thumb) if hand.segment_parent[g] != 0]
        ignore = np.isin(ch.skin_seg, phal)
    # the metacarpal is placed at its rest (the thenar at its flattest): the thumb search then keeps only
    # CMC rotations that do not push the thenar into the object
    q_place = q.copy()
    if thumb and posture.thumb == "oppose" and all(n in hand.dof_names for n in THUMB_DOFS):
        k = np.array([hand.dof_index(n) for n in ("thumb_cmc_flex", "thumb_cmc_add")])
        q_place[k] = np.clip(0.0, lim[k, 0], lim[k, 1])
    wrist = place_hand(ch, dist, q_place, R, point, params, aim_h, ignore=ignore, reach=posture.reach)
    wrist[:3, 3] -= posture.standoff * R[:, 2]
    if thumb:
        q_open = open_clear(ch, dist, q, rate, wrist, thumb, params, lim)
        if q_open is None:  # the thumb cannot clear: approach with it
            wrist = place_hand(ch, dist, q, R, point, params, aim_h, reach=posture.reach)
        else:
            q = q_open
    report = AuthorReport(posture=posture.name)

    order = [f for f in ch.finger_names() if f != "thumb"] + [f for f in ch.finger_names() if f == "thumb"]
    palm_seg = np.array([0])
    parent = np.asarray(hand.segment_parent)
    closed = []
    for fname in order:
        # fingers avoid the palm; the thumb avoids the middle and distal phalanges of the fingers closed before
        # it (not the palm or proximal phalanges, which the thenar eminence rests against in opposition)
        others = np.array(closed, np.int64) if fname == "thumb" else palm_seg
        found = searched = None
        if fname == "thumb" and posture.thumb == "oppose" and all(n in hand.dof_names for n in THUMB_DOFS):
            found = searched = close_thumb(ch, dist, q, wrist, others, params, lim, posture.thumb_axial)
            if found is None:
                log.info("%s: no thumb pre-rotation reaches the object; closing along the posture", posture.name)
        if found is None:
            obst = Obstacles(ch, dist, fname, q, wrist, others, params)
            found = close_finger(ch, obst, q, rate, params, lim)
        q, status = found
        if searched is not None:
            # the searched thumb closed along its curl: penetration is resolved by uncurling it, not by
            # undoing the posture's CMC rates
            rate = rate.copy()
            rate[ch.dofs("thumb")] = 0.0
            for n, r in THUMB_CURL.items():
                rate[hand.dof_index(n)] = r
        report.fingers[fname] = status
        closed.extend(int(g) for g in ch.segments(fname) if parent[g] != 0)

    q, wrist, sd_skin = resolve_penetration(ch, dist, q, rate, wrist, R[:, 2], params, lim, report)
    measure(hand, ch, dist, q, wrist, params, report, sd_skin)
    log.info("authored %s: %d contacts, max penetration %.2f mm, fingers %s", posture.name, report.n_contacts,
             1e3 * report.max_penetration, report.fingers)
    return q, wrist, report


def resolve_penetration(ch, dist, q, rate, wrist, z, params: Params, lim, report):
    """Back fingers off along their closing path, and the wrist along the approach, until clear.

    Returns (q, wrist, sd): ``sd`` is the dense skin's :func:`~grasplib.author.report.skin_distance` at the
    returned pose (clip ``author_field_bound``), or None when the last round still moved the hand."""
    seg_of_pt = ch.skin_seg
    clip = params.author_field_bound
    for _ in range(4):
        X = skin_points(ch, q[None], wrist)[0]
        sd = skin_distance(dist, X, clip)  # depths beyond the clip are measured exactly below
        if sd.min() <= -clip:
            sd = dist.exact(X)
        depth = np.maximum(0.0, -sd)
        if depth.max() <= params.author_penetration_tol:
            return q, wrist, sd
        palm_pts = seg_of_pt == 0
        if depth[palm_pts].max(initial=0.0) > params.author_penetration_tol:
            back = float(depth[palm_pts].max()) - 0.5 * params.author_penetration_tol
            wrist = wrist.copy()
            wrist[:3, 3] -= back * z
            report.wrist_retreat += back
            continue
        for fname in ch.finger_names():
            segs = ch.segments(fname)
            pts = np.isin(seg_of_pt, segs)
            if depth[pts].max(initial=0.0) <= params.author_penetration_tol:
                continue
            dofs = ch.seg_dof[segs].any(axis=0)
            r = np.where(dofs, rate * params.author_step, 0.0)
            if not np.any(r):
                continue
            # back off in quarter steps along the closing path, all candidates in one batch
            fr = np.arange(1, 161, dtype=np.float64) * 0.25
            Q = np.clip(q - fr[:, None] * r, lim[:, 0], lim[:, 1])
            P = skin_points(ch, Q, wrist, np.flatnonzero(pts))
            ok = np.flatnonzero(np.maximum(0.0, -dist.fast(P)).max(axis=1) <= 0.5 * params.author_penetration_tol)
            k = int(ok[0]) if len(ok) else len(fr) - 1
            report.backoff[fname] = report.backoff.get(fname, 0.0) + float(fr[k] * params.author_step)
            q = Q[k]
    return q, wrist, None


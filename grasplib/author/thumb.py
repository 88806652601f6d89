"""The thumb: chosen among CMC pre-rotations so that it opposes the fingers (:func:`close_thumb`)."""
from __future__ import annotations

import logging

import numpy as np

from grasplib.params import Params
from grasplib.proximity import CompoundDistance

from .chains import HandChains, capsule_clearance, skin_points
from .fingers import Obstacles, close_finger
from .postures import FINGERS

log = logging.getLogger(__name__)

__all__ = ["THUMB_CURL", "THUMB_DOFS", "close_thumb", "thumb_score"]


#: while searching, the thumb's phalanges curl at these relative rates (MCP, IP flexion) from a fixed CMC
#: pre-rotation: a person first swings the metacarpal into opposition, then curls the thumb onto the object
THUMB_CURL = {"thumb_mcp_flex": 1.0, "thumb_ip_flex": 0.8}
#: the thumb DOF the search needs (a hand without them closes its thumb along the posture)
THUMB_DOFS = ("thumb_cmc_flex", "thumb_cmc_add", "thumb_mcp_flex", "thumb_mcp_add", "thumb_ip_flex")


class ThumbSearch:
    """Batched thumb closing paths from many CMC pre-rotations (coarse skin, fast distances).

    The thumb's skin points (the model's own skin, :attr:`hand.skin` spacing) are posed from their segment
    frames for every candidate and step in one forward-kinematics call and tested against the object's fast
    distance field and the capsules of the fingers' closed middle and distal phalanges.
    """

    def __init__(self, ch: HandChains, dist: CompoundDistance, q, wrist, others: np.ndarray, dense: bool = False):
        hand = ch.dense if dense else ch.hand  # same kinematics; the dense one has the collision skin
        self.hand, self.dist, self.wrist = hand, dist, wrist
        segs = ch.segments("thumb")
        skin_seg = np.asarray(hand.skin_segment)
        idx = np.flatnonzero(np.isin(skin_seg, segs))
        self.pt_seg = skin_seg[idx]
        F0 = hand.segment_frames(hand.zero_pose)  # skin points back into their segment frames
        p0 = hand.skin(hand.zero_pose)[0][idx]
        self.local = np.einsum("kji,kj->ki", F0[self.pt_seg, :3, :3], p0 - F0[self.pt_seg, :3, 3])
        caps = np.flatnonzero(np.isin(ch.cap_seg, others))
        a, b, r = hand.capsules(q, wrist)
        self.cap = (a[caps], b[caps], r[caps]) if len(caps) else None
        # the metacarpal (thenar) rests against the palm and index in opposition: only phalanges meet fingers
        names = hand.segment_names
        self.phalanx = np.isin(self.pt_seg, [names.index(n) for n in ("thumb_proximal", "thumb_distal")
                                             if n in names])
        self.distal = self.pt_seg == (names.index("thumb_distal") if "thumb_distal" in names else -1)

    def clearance(self, Q, points=None, split: bool = False):
        """(..., P) distance of thumb skin points to the nearest obstacle (object or, for the phalanges, a
        closed finger), for poses Q (..., 21). ``points``: a (P_all,) bool mask of the skin points to test
        (default all, :attr:`phalanx` for the ones the curl moves); ``split``: the object's and the fingers'
        distances separately."""
        sel = np.ones(len(self.pt_seg), bool) if points is None else points
        seg = self.pt_seg[sel]
        F = self.hand.segment_frames(Q, self.wrist)[..., seg, :, :]
        P = np.einsum("...kij,kj->...ki", F[..., :3, :3], self.local[sel]) + F[..., :3, 3]
        d = self.dist.fast(P)
        dc = np.full(d.shape, np.inf)
        ph = self.phalanx[sel]
        if self.cap is not None and ph.any():  # only the phalanges meet the fingers
            a, b, r = self.cap
            dc[..., ph] = capsule_clearance(P[..., ph, :], a, b, r)
        return (d, dc) if split else np.minimum(d, dc)


def thumb_cmc_grid(hand, q, lim, n_grid: int) -> np.ndarray:
    """(C, 21) the thumb's CMC pre-rotations to search: both CMC DOF over their range, ``n_grid`` values
    each; the phalanges straight, the rest as in ``q``."""
    names = hand.dof_names
    k_f, k_a = names.index("thumb_cmc_flex"), names.index("thumb_cmc_add")
    F, A = np.meshgrid(np.linspace(lim[k_f, 0], lim[k_f, 1], n_grid),
                       np.linspace(lim[k_a, 0], lim[k_a, 1], n_grid), indexing="ij")
    Q = np.repeat(np.asarray(q, np.float64)[None], F.size, axis=0)
    Q[:, k_f], Q[:, k_a] = F.ravel(), A.ravel()
    for n in ("thumb_mcp_flex", "thumb_mcp_add", "thumb_ip_flex"):
        k = names.index(n)
        Q[:, k] = np.clip(0.0, lim[k, 0], lim[k, 1])
    return Q


def thumb_curls(hand, Qc, lim, n_curl: int) -> np.ndarray:
    """(C * n_curl^2 * 3, 21) each CMC pre-rotation of ``Qc`` with the phalanges curled: MCP and IP flexion
    (``n_curl`` values each, from straight) and three MCP ab/adductions."""
    names = hand.dof_names
    k_m, k_i, k_a = (names.index(n) for n in ("thumb_mcp_flex", "thumb_ip_flex", "thumb_mcp_add"))
    axes = (np.linspace(max(lim[k_m, 0], 0.0), lim[k_m, 1], n_curl), np.linspace(max(lim[k_i, 0], 0.0),
            lim[k_i, 1], n_curl), np.array([0.5 * lim[k_a, 0], 0.0, 0.5 * lim[k_a, 1]]))
    M, I, A = (x.ravel() for x in np.meshgrid(*axes, indexing="ij"))
    Q = np.repeat(Qc, len(M), axis=0)
    Q[:, k_m], Q[:, k_i], Q[:, k_a] = np.tile(M, len(Qc)), np.tile(I, len(Qc)), np.tile(A, len(Qc))
    return Q


def thumb_target(hand, q, wrist, dist: CompoundDistance, params: Params) -> np.ndarray:
    """(3,) where the thumb should push toward: the centroid of the fingers' contacts (the object's centre
    when fewer than two finger sites touch)."""
    pos, _ = hand.sites(q, wrist)
    sd = dist.exact(pos)
    finger = np.array([n.split("_")[0] in FINGERS for n in hand.site_names]) & ~np.asarray(hand.site_is_palm)
    touch = finger & (sd <= params.contact_threshold)
    if touch.sum() >= 2:
        return pos[touch].mean(axis=0)
    return np.asarray(dist.mesh.bounds, np.float64).mean(axis=0)


def thumb_score(hand, dist: CompoundDistance, q, wrist, target, params: Params, axial: float = 0.0
                 ) -> tuple[float, int]:
    """How well a thumb pose opposes the fingers: (score, number of thumb contacts); ``-inf`` without one.

    A thumb site counts when it is within ``contact_threshold`` of the surface with its pad facing it (site
    normal within 60 deg of the inward normal). The score is the mean cosine between those sites' push
    directions (their normals) and the direction to ``target``, plus 0.5 when the distal pad touches (a person
    presses with the pad, not the side of a phalanx) and 0.05 a contact, minus ``axial`` times the mean
    |push · hand x| (for a wrap, hand x is about the object's axis: a thumb pressing along it, e.g. on a can's
    lid, does not squeeze against the fingers).
    """
    th = np.array([i for i, n in enumerate(hand.site_names) if n.startswith(("thumb_proximal", "thumb_distal"))])
    pos, nrm = hand.sites(q, wrist)
    pos, nrm = pos[th], nrm[th]
    sd, obj_n = dist.exact_normals(pos)
    facing = -np.einsum("ij,ij->i", nrm, obj_n)
    touch = (sd <= params.contact_threshold) & (facing > 0.5)
    log.debug("thumb sites: sd %s mm, facing %s", np.round(1e3 * sd, 1).tolist(), np.round(facing, 2).tolist())
    if not touch.any():
        return -np.inf, 0
    to_t = target - pos[touch]
    to_t /= np.maximum(np.linalg.norm(to_t, axis=1, keepdims=True), 1e-12)
    opp = float(np.mean(np.einsum("ij,ij->i", nrm[touch], to_t)))
    distal = any(hand.site_names[i].startswith("thumb_distal") for i in th[touch])
    along = float(np.mean(np.abs(nrm[touch] @ np.asarray(wrist, np.float64)[:3, 0])))
    return opp + (0.5 if distal else 0.0) + 0.05 * int(touch.sum()) - axial * along, int(touch.sum())


def close_thumb(ch: HandChains, dist: CompoundDistance, q, wrist, others, params: Params, lim,
                axial: float = 0.0):
    """Place and close the thumb so that it opposes the fingers; returns (q, status), or None when no thumb
    pose puts a pad on the object.

    A person swings the thumb's metacarpal into opposition first and then curls the thumb onto the object; the
    search does the same over the whole range of the thumb rather than along one fixed closing direction
    (which left the thumb at its limits beside thin bottles, or beside a slab instead of on it):

    1. **CMC** (:func:`thumb_cmc_grid`): keep the pre-rotations whose metacarpal (the thenar) is at most
       ``penetration_tol`` inside the object.
    2. **Curl grid** (:func:`thumb_curls`, fast distances, one batch): keep the poses with a phalanx site
       within ``Params.author_thumb_reach`` of the object and the phalanges clear of the object and of
       the closed fingers' middle and distal phalanges.
    3. **Curl paths**: the ``Params.author_thumb_paths`` poses whose nearby sites point best at the
       fingers' contact centroid (:func:`thumb_target`) curl on (:data:`THUMB_CURL`, coarse steps); they
       must meet the object before any finger.
    4. **Exact close**: the best ``Params.author_thumb_refine`` distinct ones are closed with
       :func:`close_finger` (bisection, GraspIt's stopping rule) and scored with exact distances by
       :func:`thumb_score` (pads facing the surface, pushing toward the fingers, distal pad preferred); the
       best wins, a skin penetration beyond ``penetration_tol`` costing 1.
    """
    hand = ch.hand
    names = hand.dof_names
    search = ThumbSearch(ch, dist, q, wrist, others)
    # CMC first: the metacarpal (thenar) may rest on the object, not sink into it; tested on the dense skin,
    # because no later step (curling, backing off) can move it
    Qc = thumb_cmc_grid(hand, q, lim, params.author_thumb_grid)
    dense = ThumbSearch(ch, dist, q, wrist, others, dense=True)
    Qc = Qc[dense.clearance(Qc, ~dense.phalanx).min(axis=-1) >= -0.5 * params.author_penetration_tol]
    if not len(Qc):
        return None
    Q = thumb_curls(hand, Qc, lim, params.author_thumb_curl_grid)
    th = np.array([i for i, n in enumerate(hand.site_names) if n.startswith("thumb_")])
    phal = np.array([hand.site_names[i].startswith(("thumb_proximal", "thumb_distal")) for i in th])
    distal = np.array([hand.site_names[i].startswith("thumb_distal") for i in th])
    target = thumb_target(hand, q, wrist, dist, params)
    # sites next (cheap): poses with a phalanx site within reach of the object
    pos = hand.sites(Q, wrist)[0][:, th]
    near = (dist.fast(pos) <= params.author_thumb_reach) & phal
    cand = np.flatnonzero(near.any(axis=1))
    if not len(cand):
        return None
    # then the phalanges' skin, on those only: clear of the object and the fingers, to close from
    clear = np.ones(len(cand), bool)
    for lo in range(0, len(cand), 2048):  # bounded memory
        c = cand[lo:lo + 2048]
        clear[lo:lo + 2048] = search.clearance(Q[c], search.phalanx).min(axis=-1) > params.author_contact_gap
    log.debug("thumb search: %d CMC pre-rotations, %d poses, %d with a pad in reach, %d of them clear", len(Qc),
              len(Q), len(clear), clear.sum())
    cand = cand[clear]
    if not len(cand):
        return None
    if len(cand) > params.author_thumb_paths:
        # keep the poses whose nearby pads already point at the target: they need the least curl to oppose
        pos, nrm = hand.sites(Q[cand], wrist)
        pos, nrm = pos[:, th], nrm[:, th]
        to_t = target - pos
        to_t /= np.maximum(np.linalg.norm(to_t, axis=-1, keepdims=True), 1e-12)
        nc = near[cand]
        pre = (np.einsum("cij,cij->ci", nrm, to_t) * nc).sum(axis=1) / np.maximum(nc.sum(axis=1), 1)
        cand = cand[np.sort(np.argsort(-pre, kind="stable")[: params.author_thumb_paths])]
    # curl each candidate a little (coarse steps): it must meet the object before any closed finger
    rate = np.zeros(len(q))
    for n, r in THUMB_CURL.items():
        rate[names.index(n)] = r
    steps = np.arange(1, params.author_thumb_path + 1, dtype=np.float64)
    touch_q = np.empty((len(cand), len(q)))
    good = np.zeros(len(cand), bool)
    for lo in range(0, len(cand), 256):
        c = cand[lo:lo + 256]
        QP = np.clip(Q[c][:, None] + steps[None, :, None] * (rate * params.author_thumb_step), lim[:, 0], lim[:, 1])
        d_obj, d_fing = search.clearance(QP, search.phalanx, split=True)
        hit_o = (d_obj <= params.author_contact_gap).any(axis=-1)
        hit_f = (d_fing <= params.author_contact_gap).any(axis=-1)
        k_o = np.where(hit_o.any(axis=1), hit_o.argmax(axis=1), len(steps))
        k_f = np.where(hit_f.any(axis=1), hit_f.argmax(axis=1), len(steps))
        good[lo:lo + 256] = (k_o < len(steps)) & (k_o <= k_f)  # the object first (or with a finger)
        touch_q[lo:lo + 256] = QP[np.arange(len(c)), np.minimum(k_o, len(steps) - 1)]
    log.debug("thumb search: %d candidates meet the object first", good.sum())
    cand, touch_q = cand[good], touch_q[good]
    if not len(cand):
        return None
    pos, nrm = hand.sites(touch_q, wrist)
    pos, nrm = pos[:, th], nrm[:, th]
    nc = (dist.fast(pos) <= params.contact_threshold) & phal
    to_t = target - pos
    to_t /= np.maximum(np.linalg.norm(to_t, axis=-1, keepdims=True), 1e-12)
    cosv = np.einsum("cij,cij->ci", nrm, to_t)
    along = np.abs(nrm @ np.asarray(wrist, np.float64)[:3, 0])
    n_nc = np.maximum(nc.sum(axis=1), 1)
    score = np.where(nc.any(axis=1), ((cosv - axial * along) * nc).sum(axis=1) / n_nc, -2.0) \
        + 0.5 * (nc & distal).any(axis=1) + 0.05 * nc.sum(axis=1)
    order = cand[np.argsort(-score, kind="stable")]
    best, tried, picked = None, 0, []
    pre = ch.dofs("thumb")
    for c in order:
        if tried >= params.author_thumb_refine:
            break
        # skip near-duplicates of poses already closed (same basin of the grid)
        if any(np.abs(Q[c, pre] - Q[c0, pre]).max() < params.author_thumb_distinct for c0 in picked):
            continue
        picked.append(c)
        tried += 1
        start = Q[c]
        obst = Obstacles(ch, dist, "thumb", start, wrist, others, params)
        qc, status = close_finger(ch, obst, start, rate, params, lim)
        sc, n_th = thumb_score(hand, dist, qc, wrist, target, params, axial)
        depth = max(0.0, -float(dist.fast(skin_points(ch, qc[None], wrist, obst.pt_idx)).min()))
        if depth > params.author_penetration_tol:
            sc -= 1.0
        log.debug("thumb candidate %s deg: score %.3f, %d thumb contacts, %s, depth %.2f mm",
                  np.round(np.degrees(qc[:5]), 1).tolist(), sc, n_th, status, 1e3 * depth)
        if best is None or sc > best[0]:
            best = (sc, qc, status)
    if best is None or not np.isfinite(best[0]):
        return None
    return best[1], best[2]

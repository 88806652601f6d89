"""Closing one finger GraspIt-style, and moving a finger out of the object.

:func:`close_finger` closes a finger along its closing rates; every phase evaluates its path in batches of
:data:`PATH_CHUNK` poses (batched forward kinematics and one distance query each, on the skin points of the
segments that can still make a contact) up to the first contact, which it locates by bisection. A contact on
a segment stops the joints that move it (its own and the proximal ones) while the distal joints keep closing;
a joint also stops at its limit. Obstacles (:class:`Obstacles`) are the object and the capsules of other
segments.
"""
from __future__ import annotations

import numpy as np

from grasplib.params import Params
from grasplib.proximity import CompoundDistance

from .chains import HandChains, capsule_clearance, skin_points

__all__ = ["Obstacles", "close_finger", "open_clear"]


def open_clear(ch: HandChains, dist: CompoundDistance, q, rate, wrist, finger: str, p: Params, lim):
    """Move a finger out of the object after placement; None if it cannot.

    Tried in order: back along its closing path (opening); then toward its zero pose; then for the thumb
    toward full palmar abduction (out over the object). The first clear pose on those paths wins.
    """
    segs = ch.segments(finger)
    pts = np.isin(ch.skin_seg, segs)
    dofs = ch.seg_dof[segs].any(axis=0)
    r = np.where(dofs, rate * p.author_step, 0.0)
    fr = np.arange(0, 121, dtype=np.float64)
    paths = [np.clip(q - fr[:, None] * r, lim[:, 0], lim[:, 1])]
    t = np.linspace(0.0, 1.0, 41)[:, None]
    zero = np.where(dofs, 0.0, q)
    paths.append(q + t * (zero - q))
    if finger == "thumb" and "thumb_cmc_add" in ch.hand.dof_names:
        k = ch.hand.dof_index("thumb_cmc_add")
        wide = q.copy()
        wide[k] = lim[k, 0] if lim[k, 0] < 0 else lim[k, 1]
        paths.append(q + t * (wide - q))
    for Q in paths:
        md = dist.fast(skin_points(ch, Q, wrist, np.flatnonzero(pts))).min(axis=1)
        ok = np.flatnonzero(md > p.author_palm_gap)
        if len(ok):
            return Q[int(ok[0])]
    return None


class Obstacles:
    """Distance of a finger's skin points to everything it may not pass through, along a path of poses."""

    def __init__(self, ch: HandChains, dist: CompoundDistance, finger: str, q_start, wrist,
                 other_segments: np.ndarray, p: Params):
        self.ch, self.dist, self.p = ch, dist, p
        segs = ch.segments(finger)
        self.pt_idx = np.flatnonzero(np.isin(ch.skin_seg, segs))
        self.pt_seg = ch.skin_seg[self.pt_idx]
        self.segs = segs
        self.caps = np.flatnonzero(np.isin(ch.cap_seg, other_segments))
        self.wrist = wrist
        self.q_other = np.asarray(q_start, np.float64)  # the other segments' capsules stay where they are now
        if len(self.caps):
            a, b, r = ch.hand.capsules(self.q_other, wrist)
            self.cap_a, self.cap_b, self.cap_r = a[self.caps], b[self.caps], r[self.caps]
            d0 = self._self_distance(ch.dense.skin(q_start, wrist)[0][self.pt_idx][None])[0]
            self.self_ok = d0 > p.author_self_clearance  # points already against another segment never stop it
        else:
            self.self_ok = np.zeros(len(self.pt_idx), bool)

    def _self_distance(self, pts):
        return capsule_clearance(pts, self.cap_a, self.cap_b, self.cap_r)

    def watched(self, watch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P_w,) positions in :attr:`pt_idx` of the skin points on the segments ``self.segs[watch]``, and
        their segments."""
        w = np.flatnonzero(np.isin(self.pt_seg, self.segs[watch]))
        return w, self.pt_seg[w]

    def clearance(self, Q, w: np.ndarray) -> np.ndarray:
        """(n, P_w) obstacle distance (object, or another segment's capsule) of the skin points ``pt_idx[w]``
        at poses Q (n, 21). Each point's value depends only on its pose, so any batching of a path agrees."""
        pts = skin_points(self.ch, Q, self.wrist, self.pt_idx[w])
        d = self.dist.fast(pts)
        k = self.self_ok[w] if len(self.caps) else np.zeros(len(w), bool)
        if k.any():
            d[:, k] = np.minimum(d[:, k], self._self_distance(pts[:, k]))
        return d


#: poses of a closing path evaluated per batch: the path stops at its first contact, usually well before the
#: joints' limits, so the later poses are never posed or measured
PATH_CHUNK = 16


def close_finger(ch: HandChains, obst: Obstacles, q, rate, p: Params, lim):
    """Close one finger from q along ``rate``; returns (q, status)."""
    finger_dofs = np.flatnonzero(ch.seg_dof[obst.segs].any(axis=0))
    active = np.zeros(len(q), bool)
    active[finger_dofs] = rate[finger_dofs] != 0
    touched: set[int] = set()
    status = "clear"
    for _phase in range(8):
        if not active.any():
            break
        r = np.where(active, rate * p.author_step, 0.0)
        # steps until each active joint reaches its limit in its direction of motion
        room = np.where(r > 0, lim[:, 1] - q, np.where(r < 0, q - lim[:, 0], np.inf))
        n_j = np.where(active, np.ceil(room / np.maximum(np.abs(r), 1e-12)), 0)
        n = int(n_j[active].max()) if active.any() else 0
        if n <= 0:
            status = status if touched else "limit"
            break
        steps = np.arange(1, n + 1, dtype=np.float64)
        Q = np.clip(q + steps[:, None] * r, lim[:, 0], lim[:, 1])
        # only segments that still move and are not yet touching can make a new contact
        watch = np.array([(ch.seg_dof[g] & active).any() and int(g) not in touched for g in obst.segs])
        if not watch.any():
            q = Q[-1]
            break
        w, w_seg = obst.watched(watch)
        k = -1
        for lo in range(0, n, PATH_CHUNK):  # the first pose with a watched segment within the gap
            near = (obst.clearance(Q[lo:lo + PATH_CHUNK], w) <= p.author_contact_gap).any(axis=1)
            if near.any():
                k = lo + int(np.argmax(near))
                break
        if k < 0:
            q = Q[-1]
            if not touched:
                status = "limit"
            break
        prev = q if k == 0 else Q[k - 1]
        nxt = Q[k]
        lo, hi = 0.0, 1.0
        for _ in range(p.author_bisections):
            mid = 0.5 * (lo + hi)
            qm = prev + mid * (nxt - prev)
            if (obst.clearance(qm[None], w) <= p.author_contact_gap).any():
                hi = mid
            else:
                lo = mid
        q = prev + hi * (nxt - prev)
        near = obst.clearance(q[None], w)[0] <= p.author_contact_gap
        new = {int(g) for g in np.unique(w_seg[near])}
        touched |= new
        for g in new:
            active &= ~ch.seg_dof[g]
        # joints at their limits stop too
        at_lim = ((r > 0) & (q >= lim[:, 1] - 1e-9)) | ((r < 0) & (q <= lim[:, 0] + 1e-9))
        active &= ~at_lim
        status = "contact: " + ", ".join(sorted(ch.hand.segment_names[g].split("_", 1)[1] for g in touched))
    return q, status


"""The hand as the authoring tool sees it: fingers as kinematic chains, the hand's orientation and aim point.

:class:`HandChains` derives, from the hand model's public arrays, which DOF, segments, skin points and
capsules belong to each finger, and keeps a copy of the hand with a denser skin for collision tests.
"""
from __future__ import annotations

import numba
import numpy as np

from grasplib.errors import AuthorError

from ..units import DEG
from .postures import FINGERS, Posture

__all__ = ["HandChains", "SkinSubset", "aim_point", "capsule_clearance", "hand_orientation", "posture_vectors",
           "skin_points"]


# ---------------------------------------------------------------------------------------------------------
# hand structure, derived from the model's public arrays
# ---------------------------------------------------------------------------------------------------------

#: {(id(hand), skin spacing): (hand, HandChains)}: the hand is kept, so its id cannot be reused meanwhile
_CHAINS: dict = {}


class HandChains:
    """Fingers as subtrees of the palm: which DOF, segments, skin points and capsules belong to each."""

    def __init__(self, hand, skin_spacing: float):
        from grasplib.hand import HandModel

        d = hand.definition
        d["skin"] = dict(d.get("skin", {}), spacing=float(skin_spacing))
        self.hand = hand
        self.dense = HandModel.from_definition(d)  # same kinematics and sites, denser skin for collision
        parent = np.asarray(hand.segment_parent)
        S = len(parent)
        top = np.arange(S)
        for g in range(S):  # the palm's child each segment hangs from (palm itself: -1)
            h = g
            while h >= 0 and parent[h] != 0:
                h = parent[h]
            top[g] = h if g != 0 else -1
        anc = np.eye(S, dtype=bool)
        for g in range(S):
            h = parent[g]
            while h >= 0:
                anc[g, h] = True
                h = parent[h]
        self.ancestors = anc  # anc[g, h]: h is g or proximal to g
        self.seg_dof = anc[:, np.asarray(hand.dof_segment)]  # (S, 21): DOF j moves segment g
        names = hand.segment_names
        self.finger_of_segment = {g: names[top[g]].split("_")[0] for g in range(1, S)}
        self.fingers = []
        for root in sorted(set(top[1:].tolist())):
            fname = names[root].split("_")[0]
            segs = np.flatnonzero(top == root)
            self.fingers.append((fname, segs))
        self.skin_seg = np.asarray(self.dense.skin_segment)
        self.cap_seg = np.asarray(hand.capsule_segment)
        self._subsets: dict = {}

    @classmethod
    def of(cls, hand, skin_spacing: float) -> "HandChains":
        """The chains of ``hand`` at this skin spacing, built once per hand object and reused (building the
        dense skin takes ~50 ms, a sizeable part of authoring one grasp)."""
        key = (id(hand), float(skin_spacing))
        hit = _CHAINS.get(key)
        if hit is None or hit[0] is not hand:
            if len(_CHAINS) >= 8:
                _CHAINS.clear()
            hit = _CHAINS[key] = (hand, cls(hand, skin_spacing))
        return hit[1]

    def subset(self, idx) -> "SkinSubset":
        """The (cached) :class:`SkinSubset` of dense-skin points ``idx``."""
        key = np.asarray(idx, np.int64).tobytes()
        if key not in self._subsets:
            self._subsets[key] = SkinSubset(self.dense, idx)
        return self._subsets[key]

    def finger_names(self):
        return [f for f, _ in self.fingers]

    def segments(self, finger: str) -> np.ndarray:
        return dict(self.fingers)[finger]

    def dofs(self, finger: str) -> np.ndarray:
        return np.flatnonzero(self.seg_dof[self.segments(finger)].any(axis=0))


def hand_orientation(approach, finger) -> np.ndarray:
    """(3, 3) rotation of the hand frame in the object frame: +z along ``approach``, +y toward ``finger``.

    Raises
    ------
    AuthorError
        zero or parallel directions.
    """
    z = np.asarray(approach, np.float64)
    y = np.asarray(finger, np.float64)
    if z.shape != (3,) or y.shape != (3,) or not np.all(np.isfinite(z)) or not np.all(np.isfinite(y)):
        raise AuthorError(f"approach and finger directions must be 3 finite numbers, got {approach}, {finger}")
    nz = np.linalg.norm(z)
    if nz == 0:
        raise AuthorError("approach direction is zero")
    z = z / nz
    y = y - (y @ z) * z
    ny = np.linalg.norm(y)
    if ny < 1e-6:
        raise AuthorError(f"finger direction {list(finger)} is parallel to the approach {list(approach)}")
    y = y / ny
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)



def posture_vectors(hand, posture: Posture) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.zeros(hand.n_dof)
    rate = np.zeros(hand.n_dof)
    for k, v in posture.preshape.items():
        q0[hand.dof_index(k)] = float(v) * DEG
    for k, v in posture.closing.items():
        rate[hand.dof_index(k)] = float(v)
    return hand.clip(q0), rate


def aim_point(hand, aim="palm", q=None, fingers=FINGERS) -> np.ndarray:
    """(3,) the hand-frame point that :func:`~grasplib.author.closing.author_grasp` aims along the approach line.

    ``"palm"``: the mean of the palm sites (the palm centre); ``"knuckles"``: the mean of the fingers'
    ``<finger>_proximal_1`` sites (a cylinder held across the finger bases, as in a power grasp); ``"pads"``:
    the mean of the distal pads (``<finger>_distal_2``) of ``fingers`` and the thumb at the pose ``q`` (the
    preshape; a precision grasp's fingertips go to the target); a ``(3,)`` array: that point of the hand frame
    (m). ``"palm"`` and ``"knuckles"`` at the zero pose.
    """
    if isinstance(aim, str):
        pos = hand.sites(hand.zero_pose)[0]
        if aim == "palm":
            return pos[np.asarray(hand.site_is_palm)].mean(axis=0)
        if aim == "knuckles":
            idx = [hand.site_index(f"{f}_proximal_1") for f in FINGERS if f"{f}_proximal_1" in hand.site_names]
            return pos[idx].mean(axis=0)
        if aim == "pads":
            pos = hand.sites(hand.zero_pose if q is None else q)[0]
            idx = [hand.site_index(f"{f}_distal_2") for f in ("thumb", *fingers)
                   if f"{f}_distal_2" in hand.site_names]
            return pos[idx].mean(axis=0)
        raise AuthorError(f"unknown aim {aim!r} (use 'palm', 'knuckles', 'pads' or a hand-frame point)")
    a = np.asarray(aim, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise AuthorError(f"aim must be 'palm', 'knuckles', 'pads' or 3 finite numbers (m), got {aim!r}")
    return a


def capsule_clearance(x, a, b, r) -> np.ndarray:
    """(...,) distance of points x (..., 3) to the nearest of C capsules (axis a -> b (C, 3), radius r (C,)),
    negative inside one.

    The point-segment distance of ``grasplib.hand``, as a compiled loop over points × capsules (no (n, C)
    temporaries): it runs on every step of every closing path. Each point's value depends only on that point
    (not on how many are asked at once), so batching a path differently gives the same answer.
    """
    x = np.asarray(x, np.float64)
    shape = x.shape[:-1]
    p = np.ascontiguousarray(x.reshape(-1, 3))
    a = np.ascontiguousarray(a, np.float64)
    ab = np.ascontiguousarray(np.asarray(b, np.float64) - a)
    r = np.ascontiguousarray(r, np.float64)
    if len(a) == 0:
        return np.full(shape, np.inf)
    out = np.empty(len(p))
    _capsule_clearance(p, a, ab, np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), r, out)
    return out.reshape(shape)


@numba.njit(cache=True, nogil=True)
def _capsule_clearance(p, a, ab, ll, r, out):  # pragma: no cover - compiled
    for i in range(p.shape[0]):
        best = np.inf
        for j in range(a.shape[0]):
            d0, d1, d2 = p[i, 0] - a[j, 0], p[i, 1] - a[j, 1], p[i, 2] - a[j, 2]
            t = (d0 * ab[j, 0] + d1 * ab[j, 1] + d2 * ab[j, 2]) / ll[j]
            t = min(max(t, 0.0), 1.0)
            e0, e1, e2 = d0 - t * ab[j, 0], d1 - t * ab[j, 1], d2 - t * ab[j, 2]
            d = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - r[j]
            if d < best:
                best = d
        out[i] = best


def skin_points(ch, Q, wrist, idx=None):
    """(..., K, 3) the dense skin posed at poses Q (..., 21); only the points ``idx`` when given (posed from
    their segment frames: a finger's closing path needs its own points, not the whole hand's)."""
    if idx is None:
        return ch.dense.skin(Q, wrist)[0]
    return ch.subset(idx).pose(Q, wrist)


class SkinSubset:
    """Some of the dense skin's points, kept in their segments' frames, posed by forward kinematics."""

    def __init__(self, hand, idx):
        self.hand = hand
        self.idx = np.asarray(idx, np.int64)
        self.seg = np.asarray(hand.skin_segment)[self.idx]
        F0 = hand.segment_frames(hand.zero_pose)
        p0 = hand.skin(hand.zero_pose)[0][self.idx]
        self.local = np.einsum("kji,kj->ki", F0[self.seg, :3, :3], p0 - F0[self.seg, :3, 3])
        self.groups = [(int(g), np.flatnonzero(self.seg == g)) for g in np.unique(self.seg)]

    def pose(self, Q, wrist) -> np.ndarray:
        """(..., K, 3) the points at poses Q (..., 21), wrist (4, 4)."""
        F = self.hand.segment_frames(Q, wrist)
        shape = F.shape[:-3]
        F = F.reshape(-1, F.shape[-3], 4, 4)
        out = np.empty((len(F), len(self.idx), 3))
        for g, k in self.groups:
            out[:, k] = np.swapaxes(F[:, g, :3, :3] @ self.local[k].T, 1, 2) + F[:, g, None, :3, 3]
        return out.reshape(shape + (len(self.idx), 3))


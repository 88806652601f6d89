"""Authoring grasps: place the hand on an object and close it, as GraspIt's autograsp does.

:func:`author_grasp` takes the hand, an object mesh, an approach (a target point on or in the object, the
direction the palm faces and the direction the fingers point) and a starting posture, and returns joint
angles, a wrist pose and a report:

1. **Place.** The hand, in the posture's preshape, is oriented so its palmar +z is the approach direction and
   its distal +y the finger direction; it slides along the approach line through the target point (the palm
   centre, the mean of the palm sites, stays on that line) until its skin first comes within
   :attr:`AuthorSettings.palm_gap` of the object.
2. **Close.** Each finger closes along the posture's closing rates (coupled joint ratios) in steps of
   :attr:`AuthorSettings.step`; the first contact of a segment is located by bisection. As in GraspIt, a
   contact on a segment stops the joints that move that segment (its own and the proximal ones), while the
   more distal joints keep closing; a joint also stops at its limit. Obstacles are the object, the palm, and
   for the thumb the already-closed fingers.
2b. **Oppose the thumb** (postures with ``thumb="oppose"``, all built-in ones): instead of one fixed closing
   direction, the thumb's CMC pre-rotation is searched over its whole range, as a person swings the
   metacarpal into opposition before curling the thumb onto the object (:func:`_close_thumb`): the chosen
   thumb touches the object with a pad facing it and pushing toward the fingers' contacts (a cylinder's far
   side, a ball's opposite side, a slab's top face above fingers hooked beneath it, the top of a remote along
   its axis). It then closes like a finger. During placement the thumb's phalanges are ignored and its
   metacarpal (the thenar) is held at rest, so the palm stops where the thenar meets the object.
3. **Resolve.** Any skin point left deeper than :attr:`AuthorSettings.penetration_tol` inside the object
   backs its finger off along the closing path; a palm that penetrates moves the wrist back along the
   approach.

Contact tests are vectorised: every closing phase evaluates the whole path of a finger (all steps, all of
its skin points) in one batched forward-kinematics call and one k-d tree query against dense oriented
samples of the object (:class:`grasplib.proximity.PointField`, one field per closed part of a compound mesh,
the minimum taken so overlapping parts act as their union). The final contacts and penetration are measured
exactly with :class:`grasplib.proximity.SurfaceQuery`, per part likewise. Everything is deterministic.

:func:`write_authored_capture` writes the result as a ``grasplib-capture`` JSON (capture_system
``grasplib-author``).
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasplib.errors import CaptureError, GrasplibError
from grasplib.params import DEFAULT, Params

log = logging.getLogger(__name__)

__all__ = ["POSTURES", "Posture", "AuthorSettings", "AuthorReport", "ObjectDistance", "author_grasp",
           "hand_orientation", "aim_point", "write_authored_capture", "contact_summary"]

DEG = np.pi / 180.0
FINGERS = ("index", "middle", "ring", "little")


class AuthorError(GrasplibError):
    """An authoring request cannot be carried out (bad approach, unknown posture, hand misses the object)."""


# ---------------------------------------------------------------------------------------------------------
# postures
# ---------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Posture:
    """A starting posture and how it closes.

    Attributes
    ----------
    name : str
    preshape : {dof name: degrees}; unlisted DOF are 0
    closing : {dof name: relative rate}; a joint moves ``rate * step`` per step (sign = direction)
    description : str
    thumb : ``"oppose"``: the thumb's CMC pre-rotation is searched so that its pad opposes the fingers
        (:func:`_close_thumb`); ``"posture"``: it closes along ``closing`` from ``preshape``
    thumb_axial : weight against a thumb that pushes along the hand's radial-ulnar axis (:func:`_thumb_score`);
        1 for the cylinder wrap, whose axis that is, so the thumb wraps around the body rather than pressing
        on an end
    standoff : m, the palm stops this much farther from the object than :attr:`AuthorSettings.palm_gap` (a
        ball sits in a cupped hand, which a rigid palm model can only imitate by standing off)
    """

    name: str
    preshape: dict
    closing: dict
    description: str = ""
    thumb: str = "oppose"
    standoff: float = 0.0
    thumb_axial: float = 0.0


def _fingers(mcp: float, pip: float, dip: float) -> dict:
    return {f"{f}_{j}": r for f in FINGERS for j, r in (("mcp_flex", mcp), ("pip_flex", pip), ("dip_flex", dip))}


def _spread(index: float, middle: float, ring: float, little: float) -> dict:
    # positive = adduction (ulnar for the middle finger); a spread hand abducts index, ring and little
    return {"index_mcp_add": index, "middle_mcp_add": middle, "ring_mcp_add": ring, "little_mcp_add": little}


#: the thumb swings into opposition: palmar abduction and flexion at the CMC, then MCP and IP flexion
_THUMB_OPPOSE = {"thumb_cmc_add": -0.6, "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.5, "thumb_ip_flex": 0.6}

POSTURES: dict[str, Posture] = {
    "power_cylinder": Posture(
        "power_cylinder",
        preshape={**_spread(3, 0, -3, -6), "thumb_cmc_flex": -10, "thumb_cmc_add": -20, "thumb_mcp_flex": 5},
        closing={**_fingers(1.0, 1.0, 0.7), **_THUMB_OPPOSE},
        description="fingers wrap a cylinder side by side; the thumb opposes them around the body",
        thumb_axial=1.0),
    "power_sphere": Posture(
        "power_sphere",
        preshape={**_spread(-12, -2, 8, 14), "thumb_cmc_flex": -10, "thumb_cmc_add": -25, "thumb_mcp_flex": 5},
        closing={**_fingers(1.0, 1.0, 0.7), **_THUMB_OPPOSE},
        description="fingers spread over a ball; the thumb opposes them", standoff=0.01),
    "flat": Posture(
        "flat",
        preshape={**_spread(0, 0, 0, 0), "thumb_cmc_flex": -10, "thumb_cmc_add": -50},
        closing={**_fingers(1.0, 0.25, 0.15), "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.6,
                 "thumb_ip_flex": 0.4},
        description="flat fingers under a slab, the thumb pressing on its other face"),
    "lateral": Posture(
        "lateral",
        preshape={**_spread(2, 0, -2, -4), "thumb_cmc_flex": 0, "thumb_cmc_add": -45, "thumb_mcp_flex": 0},
        closing={**_fingers(1.0, 1.0, 0.7), "thumb_cmc_add": 1.0, "thumb_mcp_flex": 0.4, "thumb_ip_flex": 0.3},
        description="fingers wrap a slim object; the thumb lies along its main axis instead of opposing"),
    "cone": Posture(
        "cone",
        preshape={**_spread(-10, -1, 8, 14), "thumb_cmc_flex": -5, "thumb_cmc_add": -40, "thumb_mcp_flex": 10,
                  **{f"{f}_dip_flex": 15 for f in FINGERS}},
        closing={**_fingers(1.0, 0.8, 0.9), "thumb_cmc_flex": 1.0, "thumb_mcp_flex": 0.6, "thumb_ip_flex": 0.7},
        description="fingers converge over a tapering object (a bulb held by its globe)", standoff=0.01),
}


@dataclass(frozen=True)
class AuthorSettings:
    """Tunables of the authoring tool (not of the paper's algorithm, hence not in :class:`Params`).

    Lengths in metres, angles in radians.
    """

    step: float = 1.0 * DEG  #: joint step per closing increment (times the posture's rate)
    bisections: int = 6  #: halvings of a step to locate a first contact
    contact_gap: float = 0.0008  #: a segment touches when a skin point is this close to an obstacle
    palm_gap: float = 0.0015  #: the approach stops when the skin is this far from the object
    approach_step: float = 0.004  #: coarse step of the approach search
    penetration_tol: float = 0.001  #: skin deeper than this inside the object is backed off
    self_clearance: float = 0.002  #: skin closer than this to another segment's capsule at the start is ignored
    skin_spacing: float = 0.004  #: spacing of the dense skin used for collision
    sample_density: float = 1.0e6  #: oriented samples per m^2 on the object for the fast distance field
    thumb_grid: int = 13  #: values per CMC DOF in the thumb's pose search
    thumb_curl_grid: int = 7  #: values per MCP / IP flexion in the thumb's pose search (x 3 MCP ab/adductions)
    thumb_reach: float = 0.015  #: a searched thumb pose is closed when a pad site is this near the object (m)
    thumb_step: float = 2.0 * DEG  #: curl step of the batched thumb search
    thumb_path: int = 12  #: curl steps tried from each searched thumb pose
    thumb_paths: int = 400  #: at most this many searched thumb poses are curled
    thumb_distinct: float = 10.0 * DEG  #: refined thumb candidates start this far apart in some thumb DOF
    thumb_refine: int = 8  #: best distinct search candidates closed again exactly


@dataclass
class AuthorReport:
    """What authoring did.

    Attributes
    ----------
    posture : str
    contact_sites : list of site names within ``Params.contact_threshold`` of the surface (or inside)
    max_penetration : float, m, deepest skin point inside the object (exact distance)
    palm_distance : float, m, closest palm skin point to the object
    fingers : {finger: status}, e.g. "contact: distal", "limit", "clear"
    backoff : {finger: radians backed off} where penetration was resolved
    wrist_retreat : float, m, how far the wrist moved back to clear the palm
    fingertip_distance : {finger: m}, exact distance of each fingertip site to the object
    """

    posture: str
    contact_sites: list = field(default_factory=list)
    max_penetration: float = 0.0
    palm_distance: float = float("inf")
    fingers: dict = field(default_factory=dict)
    backoff: dict = field(default_factory=dict)
    wrist_retreat: float = 0.0
    fingertip_distance: dict = field(default_factory=dict)

    @property
    def n_contacts(self) -> int:
        return len(self.contact_sites)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["n_contacts"] = self.n_contacts
        return d


# ---------------------------------------------------------------------------------------------------------
# distance to the object
# ---------------------------------------------------------------------------------------------------------

def _closed_parts(mesh):
    """The mesh's connected parts when it is several closed pieces (a compound); else ``[mesh]``."""
    try:
        parts = mesh.split(only_watertight=False)
    except (ValueError, ImportError):  # split needs a graph backend; a single part is always valid
        return [mesh]
    if len(parts) > 1 and all(p.is_watertight for p in parts):
        return list(parts)
    return [mesh]


class ObjectDistance:
    """Signed distance to an object (positive outside), fast (sampled) and exact, union of closed parts.

    Parameters
    ----------
    mesh : trimesh.Trimesh, metres, object frame
    sample_density : oriented samples per m^2 for the fast field
    bound : m, the fast field's search radius: points farther from every sample read ``+inf`` (the closing
        loop moves skin by millimetres per step, so it never needs deeper penetration than this)
    """

    def __init__(self, mesh, sample_density: float = AuthorSettings.sample_density, bound: float = 0.015):
        from grasplib.proximity import PointField, SurfaceQuery
        from grasplib.sampling import sample_oriented_points

        self.mesh = mesh
        self.parts = _closed_parts(mesh)
        rng = np.random.default_rng(0)  # fixed: the field must not depend on the caller's randomness
        self._fields = []
        for p in self.parts:
            pts = sample_oriented_points(p, sample_density, rng, normals="face")
            self._fields.append(PointField(pts.points, pts.normals))
        self._exact = [SurfaceQuery(p) for p in self.parts]
        self.spacing = 1.0 / np.sqrt(sample_density)
        self.bound = bound  # beyond it a point is far (reported +inf): keeps the k-d tree searches short

    def fast(self, x: np.ndarray) -> np.ndarray:
        """(...,) approximate signed distance of points (..., 3); ``+inf`` beyond :attr:`bound`.

        From the nearest oriented sample q (normal n) at distance r: inside (``(x − q)·n < −r/2``) the
        normal offset ``(x − q)·n``; outside ``max((x − q)·n, r − spacing/2)``, because beside a convex edge
        the normal offset is near 0 however far the point is, while r over-estimates by at most the spacing.
        """
        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, 3)
        sd = np.full(len(flat), np.inf)
        for f in self._fields:
            r, i = f.nearest(flat, distance_upper_bound=self.bound)
            found = i < len(f)
            ic = np.where(found, i, 0)
            dot = np.einsum("ij,ij->i", flat - f.points[ic], f.normals[ic])
            outside = dot >= -0.5 * r
            d = np.where(outside, np.maximum(dot, r - 0.5 * self.spacing), dot)
            np.minimum(sd, np.where(found, d, np.inf), out=sd)
        return sd.reshape(x.shape[:-1])

    def exact_normals(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance (n,) of points (n, 3) and the outward face normal (n, 3) of the nearest part."""
        x = np.asarray(x, np.float64).reshape(-1, 3)
        sd = np.full(len(x), np.inf)
        nrm = np.zeros((len(x), 3))
        for q in self._exact:
            d, _, _, n = q.signed_distance(x, return_closest=True)
            take = d < sd
            sd[take], nrm[take] = d[take], n[take]
        return sd, nrm

    def exact(self, x: np.ndarray) -> np.ndarray:
        """(...,) exact signed distance of points (..., 3) (min over closed parts)."""
        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, 3)
        sd = np.full(len(flat), np.inf)
        for q in self._exact:
            np.minimum(sd, q.signed_distance(flat), out=sd)
        return sd.reshape(x.shape[:-1])


def _segment_distance(x, a, b) -> np.ndarray:
    """Distance from points x (..., 3) to segments [a, b] (broadcast)."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    s = np.clip(np.sum((x - a) * ab, axis=-1) / denom, 0.0, 1.0)
    return np.linalg.norm(x - (a + s[..., None] * ab), axis=-1)


# ---------------------------------------------------------------------------------------------------------
# hand structure, derived from the model's public arrays
# ---------------------------------------------------------------------------------------------------------

class _HandChains:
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


# ---------------------------------------------------------------------------------------------------------
# authoring
# ---------------------------------------------------------------------------------------------------------

def _posture_vectors(hand, posture: Posture) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.zeros(hand.n_dof)
    rate = np.zeros(hand.n_dof)
    for k, v in posture.preshape.items():
        q0[hand.dof_index(k)] = float(v) * DEG
    for k, v in posture.closing.items():
        rate[hand.dof_index(k)] = float(v)
    return hand.clip(q0), rate


def aim_point(hand, aim="palm") -> np.ndarray:
    """(3,) the hand-frame point that :func:`author_grasp` aims along the approach line.

    ``"palm"``: the mean of the palm sites (the palm centre); ``"knuckles"``: the mean of the fingers'
    ``<finger>_proximal_1`` sites (a cylinder held across the finger bases, as in a power grasp); a
    ``(3,)`` array: that point of the hand frame (m). At the zero pose.
    """
    if isinstance(aim, str):
        pos = hand.sites(hand.zero_pose)[0]
        if aim == "palm":
            return pos[np.asarray(hand.site_is_palm)].mean(axis=0)
        if aim == "knuckles":
            idx = [hand.site_index(f"{f}_proximal_1") for f in FINGERS if f"{f}_proximal_1" in hand.site_names]
            return pos[idx].mean(axis=0)
        raise AuthorError(f"unknown aim {aim!r} (use 'palm', 'knuckles' or a hand-frame point)")
    a = np.asarray(aim, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise AuthorError(f"aim must be 'palm', 'knuckles' or 3 finite numbers (m), got {aim!r}")
    return a


def _place(ch: _HandChains, dist: ObjectDistance, q0, R, point, s: AuthorSettings, aim, ignore=None):
    """Wrist pose with the hand slid along the approach until its skin is ``palm_gap`` from the object.

    ``aim`` : (3,) hand-frame point kept on the approach line; ``ignore`` : (K,) bool, skin points that do
    not stop the approach (the thumb, opened afterwards).
    """
    hand = ch.dense
    z = R[:, 2]
    centre_h = aim
    skin_h = hand.skin(q0)[0]  # (K, 3) in the hand frame
    if ignore is not None:
        skin_h = skin_h[~ignore]
    skin_o = skin_h @ R.T  # rotated, not yet translated
    # start far enough back that no skin point can be near the object
    reach = float(np.max(np.linalg.norm(skin_h - centre_h, axis=1)))
    start = float(np.max(dist.mesh.extents)) + reach + 0.02
    base = np.asarray(point, np.float64) - R @ centre_h - start * z  # wrist position at travel 0
    travel = np.arange(0.0, 2 * start, s.approach_step)
    pts = base + skin_o[None] + travel[:, None, None] * z  # (n, K, 3)
    md = dist.fast(pts).min(axis=1)
    hit = np.flatnonzero(md <= s.palm_gap)
    if len(hit) == 0:
        raise AuthorError(f"the hand never reaches the object along approach {np.round(z, 3).tolist()} through "
                          f"{np.round(point, 4).tolist()}")
    k = int(hit[0])
    if k == 0:
        raise AuthorError("the hand starts inside the object: move the target point or the approach")
    lo, hi = travel[k - 1], travel[k]
    for _ in range(12):  # bisection on the travel to ~1 um
        mid = 0.5 * (lo + hi)
        if dist.fast(base + skin_o + mid * z).min() <= s.palm_gap:
            hi = mid
        else:
            lo = mid
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = base + lo * z
    return T


def _open_clear(ch: _HandChains, dist: ObjectDistance, q, rate, wrist, finger: str, s: AuthorSettings, lim):
    """Move a finger out of the object after placement; None if it cannot.

    Tried in order: back along its closing path (opening); then toward its zero pose; then for the thumb
    toward full palmar abduction (out over the object). The first clear pose on those paths wins.
    """
    segs = ch.segments(finger)
    pts = np.isin(ch.skin_seg, segs)
    dofs = ch.seg_dof[segs].any(axis=0)
    r = np.where(dofs, rate * s.step, 0.0)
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
        md = dist.fast(ch.dense.skin(Q, wrist)[0][:, pts]).min(axis=1)
        ok = np.flatnonzero(md > s.palm_gap)
        if len(ok):
            return Q[int(ok[0])]
    return None


class _Obstacles:
    """Distance of a finger's skin points to everything it may not pass through, along a path of poses."""

    def __init__(self, ch: _HandChains, dist: ObjectDistance, finger: str, q_start, wrist,
                 other_segments: np.ndarray, s: AuthorSettings):
        self.ch, self.dist, self.s = ch, dist, s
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
            self.self_ok = d0 > s.self_clearance  # points already against another segment never stop it
        else:
            self.self_ok = np.zeros(len(self.pt_idx), bool)

    def _self_distance(self, pts):
        d = _segment_distance(pts[..., None, :], self.cap_a, self.cap_b) - self.cap_r
        return d.min(axis=-1)

    def _eval_points(self, pts):
        """Object distance (n, P) of skin points (n, P, 3) and the minimum obstacle distance per segment (n, S_f)."""
        sd = self.dist.fast(pts)
        obst = sd
        if len(self.caps) and self.self_ok.any():
            ds = self._self_distance(pts)
            obst = np.where(self.self_ok, np.minimum(sd, ds), sd)
        seg_min = np.stack([obst[:, self.pt_seg == g].min(axis=1) for g in self.segs], axis=1)
        return sd, seg_min


def _skin_pts(ch, Q, wrist):
    return ch.dense.skin(Q, wrist)[0]


def _close_finger(ch: _HandChains, obst: _Obstacles, q, rate, s: AuthorSettings, lim):
    """Close one finger from q along ``rate``; returns (q, status)."""
    finger_dofs = np.flatnonzero(ch.seg_dof[obst.segs].any(axis=0))
    active = np.zeros(len(q), bool)
    active[finger_dofs] = rate[finger_dofs] != 0
    touched: set[int] = set()
    status = "clear"
    for _phase in range(8):
        if not active.any():
            break
        r = np.where(active, rate * s.step, 0.0)
        # steps until each active joint reaches its limit in its direction of motion
        room = np.where(r > 0, lim[:, 1] - q, np.where(r < 0, q - lim[:, 0], np.inf))
        n_j = np.where(active, np.ceil(room / np.maximum(np.abs(r), 1e-12)), 0)
        n = int(n_j[active].max()) if active.any() else 0
        if n <= 0:
            status = status if touched else "limit"
            break
        steps = np.arange(1, n + 1, dtype=np.float64)
        Q = np.clip(q + steps[:, None] * r, lim[:, 0], lim[:, 1])
        pts = _skin_pts(ch, Q, obst.wrist)[:, obst.pt_idx]
        _, seg_min = obst._eval_points(pts)
        # only segments that still move and are not yet touching can make a new contact
        watch = np.array([(ch.seg_dof[g] & active).any() and int(g) not in touched for g in obst.segs])
        seg_min = seg_min[:, watch]
        if not watch.any():
            q = Q[-1]
            break
        hit = np.flatnonzero((seg_min <= s.contact_gap).any(axis=1))
        if len(hit) == 0:
            q = Q[-1]
            if not touched:
                status = "limit"
            break
        k = int(hit[0])
        prev = q if k == 0 else Q[k - 1]
        nxt = Q[k]
        lo, hi = 0.0, 1.0
        for _ in range(s.bisections):
            mid = 0.5 * (lo + hi)
            qm = prev + mid * (nxt - prev)
            _, sm = obst._eval_points(_skin_pts(ch, qm[None], obst.wrist)[:, obst.pt_idx])
            if (sm[:, watch] <= s.contact_gap).any():
                hi = mid
            else:
                lo = mid
        q = prev + hi * (nxt - prev)
        _, sm = obst._eval_points(_skin_pts(ch, q[None], obst.wrist)[:, obst.pt_idx])
        new = {int(g) for g in obst.segs[watch][sm[0, watch] <= s.contact_gap]}
        touched |= new
        for g in new:
            active &= ~ch.seg_dof[g]
        # joints at their limits stop too
        at_lim = ((r > 0) & (q >= lim[:, 1] - 1e-9)) | ((r < 0) & (q <= lim[:, 0] + 1e-9))
        active &= ~at_lim
        status = "contact: " + ", ".join(sorted(ch.hand.segment_names[g].split("_", 1)[1] for g in touched))
    return q, status


# ---------------------------------------------------------------------------------------------------------
# the thumb: chosen among CMC pre-rotations so that it opposes the fingers
# ---------------------------------------------------------------------------------------------------------

#: while searching, the thumb's phalanges curl at these relative rates (MCP, IP flexion) from a fixed CMC
#: pre-rotation: a person first swings the metacarpal into opposition, then curls the thumb onto the object
THUMB_CURL = {"thumb_mcp_flex": 1.0, "thumb_ip_flex": 0.8}
#: the thumb DOF the search needs (a hand without them closes its thumb along the posture)
THUMB_DOFS = ("thumb_cmc_flex", "thumb_cmc_add", "thumb_mcp_flex", "thumb_mcp_add", "thumb_ip_flex")


class _ThumbSearch:
    """Batched thumb closing paths from many CMC pre-rotations (coarse skin, fast distances).

    The thumb's skin points (the model's own skin, :attr:`hand.skin` spacing) are posed from their segment
    frames for every candidate and step in one forward-kinematics call and tested against the object's fast
    distance field and the capsules of the fingers' closed middle and distal phalanges.
    """

    def __init__(self, ch: _HandChains, dist: ObjectDistance, q, wrist, others: np.ndarray, dense: bool = False):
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
        if self.cap is not None:
            a, b, r = self.cap
            dc = np.where(self.phalanx[sel], (_segment_distance(P[..., None, :], a, b) - r).min(axis=-1), np.inf)
        return (d, dc) if split else np.minimum(d, dc)


def _thumb_cmc_grid(hand, q, lim, n_grid: int) -> np.ndarray:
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


def _thumb_curls(hand, Qc, lim, n_curl: int) -> np.ndarray:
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


def _thumb_target(hand, q, wrist, dist: ObjectDistance, params: Params) -> np.ndarray:
    """(3,) where the thumb should push toward: the centroid of the fingers' contacts (the object's centre
    when fewer than two finger sites touch)."""
    pos, _ = hand.sites(q, wrist)
    sd = dist.exact(pos)
    finger = np.array([n.split("_")[0] in FINGERS for n in hand.site_names]) & ~np.asarray(hand.site_is_palm)
    touch = finger & (sd <= params.contact_threshold)
    if touch.sum() >= 2:
        return pos[touch].mean(axis=0)
    return np.asarray(dist.mesh.bounds, np.float64).mean(axis=0)


def _thumb_score(hand, dist: ObjectDistance, q, wrist, target, params: Params, axial: float = 0.0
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


def _close_thumb(ch: _HandChains, dist: ObjectDistance, q, wrist, others, s: AuthorSettings, lim,
                 params: Params, axial: float = 0.0):
    """Place and close the thumb so that it opposes the fingers; returns (q, status), or None when no thumb
    pose puts a pad on the object.

    A person swings the thumb's metacarpal into opposition first and then curls the thumb onto the object; the
    search does the same over the whole range of the thumb rather than along one fixed closing direction
    (which left the thumb at its limits beside thin bottles, or beside a slab instead of on it):

    1. **CMC** (:func:`_thumb_cmc_grid`): keep the pre-rotations whose metacarpal (the thenar) is at most
       ``penetration_tol`` inside the object.
    2. **Curl grid** (:func:`_thumb_curls`, fast distances, one batch): keep the poses with a phalanx site
       within :attr:`AuthorSettings.thumb_reach` of the object and the phalanges clear of the object and of
       the closed fingers' middle and distal phalanges.
    3. **Curl paths**: the :attr:`AuthorSettings.thumb_paths` poses whose nearby sites point best at the
       fingers' contact centroid (:func:`_thumb_target`) curl on (:data:`THUMB_CURL`, coarse steps); they
       must meet the object before any finger.
    4. **Exact close**: the best :attr:`AuthorSettings.thumb_refine` distinct ones are closed with
       :func:`_close_finger` (bisection, GraspIt's stopping rule) and scored with exact distances by
       :func:`_thumb_score` (pads facing the surface, pushing toward the fingers, distal pad preferred); the
       best wins, a skin penetration beyond ``penetration_tol`` costing 1.
    """
    hand = ch.hand
    names = hand.dof_names
    search = _ThumbSearch(ch, dist, q, wrist, others)
    # CMC first: the metacarpal (thenar) may rest on the object, not sink into it; tested on the dense skin,
    # because no later step (curling, backing off) can move it
    Qc = _thumb_cmc_grid(hand, q, lim, s.thumb_grid)
    dense = _ThumbSearch(ch, dist, q, wrist, others, dense=True)
    Qc = Qc[dense.clearance(Qc, ~dense.phalanx).min(axis=-1) >= -0.5 * s.penetration_tol]
    if not len(Qc):
        return None
    Q = _thumb_curls(hand, Qc, lim, s.thumb_curl_grid)
    th = np.array([i for i, n in enumerate(hand.site_names) if n.startswith("thumb_")])
    phal = np.array([hand.site_names[i].startswith(("thumb_proximal", "thumb_distal")) for i in th])
    distal = np.array([hand.site_names[i].startswith("thumb_distal") for i in th])
    target = _thumb_target(hand, q, wrist, dist, params)
    # sites next (cheap): poses with a phalanx site within reach of the object
    pos = hand.sites(Q, wrist)[0][:, th]
    near = (dist.fast(pos) <= s.thumb_reach) & phal
    cand = np.flatnonzero(near.any(axis=1))
    if not len(cand):
        return None
    # then the phalanges' skin, on those only: clear of the object and the fingers, to close from
    clear = np.ones(len(cand), bool)
    for lo in range(0, len(cand), 2048):  # bounded memory
        c = cand[lo:lo + 2048]
        clear[lo:lo + 2048] = search.clearance(Q[c], search.phalanx).min(axis=-1) > s.contact_gap
    log.debug("thumb search: %d CMC pre-rotations, %d poses, %d with a pad in reach, %d of them clear", len(Qc),
              len(Q), len(clear), clear.sum())
    cand = cand[clear]
    if not len(cand):
        return None
    if len(cand) > s.thumb_paths:
        # keep the poses whose nearby pads already point at the target: they need the least curl to oppose
        pos, nrm = hand.sites(Q[cand], wrist)
        pos, nrm = pos[:, th], nrm[:, th]
        to_t = target - pos
        to_t /= np.maximum(np.linalg.norm(to_t, axis=-1, keepdims=True), 1e-12)
        nc = near[cand]
        pre = (np.einsum("cij,cij->ci", nrm, to_t) * nc).sum(axis=1) / np.maximum(nc.sum(axis=1), 1)
        cand = cand[np.sort(np.argsort(-pre, kind="stable")[: s.thumb_paths])]
    # curl each candidate a little (coarse steps): it must meet the object before any closed finger
    rate = np.zeros(len(q))
    for n, r in THUMB_CURL.items():
        rate[names.index(n)] = r
    steps = np.arange(1, s.thumb_path + 1, dtype=np.float64)
    touch_q = np.empty((len(cand), len(q)))
    good = np.zeros(len(cand), bool)
    for lo in range(0, len(cand), 256):
        c = cand[lo:lo + 256]
        QP = np.clip(Q[c][:, None] + steps[None, :, None] * (rate * s.thumb_step), lim[:, 0], lim[:, 1])
        d_obj, d_fing = search.clearance(QP, search.phalanx, split=True)
        hit_o = (d_obj <= s.contact_gap).any(axis=-1)
        hit_f = (d_fing <= s.contact_gap).any(axis=-1)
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
        if tried >= s.thumb_refine:
            break
        # skip near-duplicates of poses already closed (same basin of the grid)
        if any(np.abs(Q[c, pre] - Q[p, pre]).max() < s.thumb_distinct for p in picked):
            continue
        picked.append(c)
        tried += 1
        start = Q[c]
        obst = _Obstacles(ch, dist, "thumb", start, wrist, others, s)
        qc, status = _close_finger(ch, obst, start, rate, s, lim)
        sc, n_th = _thumb_score(hand, dist, qc, wrist, target, params, axial)
        depth = max(0.0, -float(dist.exact(_skin_pts(ch, qc[None], wrist)[0][obst.pt_idx]).min()))
        if depth > s.penetration_tol:
            sc -= 1.0
        log.debug("thumb candidate %s deg: score %.3f, %d thumb contacts, %s, depth %.2f mm",
                  np.round(np.degrees(qc[:5]), 1).tolist(), sc, n_th, status, 1e3 * depth)
        if best is None or sc > best[0]:
            best = (sc, qc, status)
    if best is None or not np.isfinite(best[0]):
        return None
    return best[1], best[2]

def author_grasp(hand, mesh, palm_position, approach, finger, posture: str | Posture = "power_cylinder",
                 params: Params | None = None, settings: AuthorSettings | None = None,
                 distance: ObjectDistance | None = None, aim="palm"):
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
    params : grasplib Params (``contact_threshold`` decides which sites count as contacts)
    settings : AuthorSettings
    distance : a prebuilt :class:`ObjectDistance` of ``mesh`` (reuse it when authoring several grasps)
    aim : which point of the hand travels along the approach line: ``"palm"`` (centre), ``"knuckles"`` or a
        hand-frame point, see :func:`aim_point`

    Returns
    -------
    q : (21,) float64 joint angles, rad
    wrist : (4, 4) float64 hand frame in the object frame
    report : AuthorReport
    """
    params = params or DEFAULT
    s = settings or AuthorSettings()
    if isinstance(posture, str):
        if posture not in POSTURES:
            raise AuthorError(f"unknown posture {posture!r} (known: {', '.join(POSTURES)})")
        posture = POSTURES[posture]
    point = np.asarray(palm_position, np.float64)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise AuthorError(f"palm position must be 3 finite numbers (m), got {palm_position}")
    R = hand_orientation(approach, finger)
    dist = distance or ObjectDistance(mesh, s.sample_density)
    ch = _HandChains(hand, s.skin_spacing)
    lim = np.asarray(hand.limits, np.float64)
    q, rate = _posture_vectors(hand, posture)
    aim_h = aim_point(hand, aim)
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
    wrist = _place(ch, dist, q_place, R, point, s, aim_h, ignore=ignore)
    wrist[:3, 3] -= posture.standoff * R[:, 2]
    if thumb:
        q_open = _open_clear(ch, dist, q, rate, wrist, thumb, s, lim)
        if q_open is None:  # the thumb cannot clear: approach with it
            wrist = _place(ch, dist, q, R, point, s, aim_h)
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
            found = searched = _close_thumb(ch, dist, q, wrist, others, s, lim, params, posture.thumb_axial)
            if found is None:
                log.info("%s: no thumb pre-rotation reaches the object; closing along the posture", posture.name)
        if found is None:
            obst = _Obstacles(ch, dist, fname, q, wrist, others, s)
            found = _close_finger(ch, obst, q, rate, s, lim)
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

    q, wrist = _resolve_penetration(ch, dist, q, rate, wrist, R[:, 2], s, lim, report)
    _measure(hand, ch, dist, q, wrist, params, report)
    log.info("authored %s: %d contacts, max penetration %.2f mm, fingers %s", posture.name, report.n_contacts,
             1e3 * report.max_penetration, report.fingers)
    return q, wrist, report


def _resolve_penetration(ch, dist, q, rate, wrist, z, s, lim, report):
    """Back fingers off along their closing path, and the wrist along the approach, until clear."""
    seg_of_pt = ch.skin_seg
    for _ in range(4):
        sd = dist.exact(_skin_pts(ch, q[None], wrist)[0])
        depth = np.maximum(0.0, -sd)
        if depth.max() <= s.penetration_tol:
            break
        palm_pts = seg_of_pt == 0
        if depth[palm_pts].max(initial=0.0) > s.penetration_tol:
            back = float(depth[palm_pts].max()) - 0.5 * s.penetration_tol
            wrist = wrist.copy()
            wrist[:3, 3] -= back * z
            report.wrist_retreat += back
            continue
        for fname in ch.finger_names():
            segs = ch.segments(fname)
            pts = np.isin(seg_of_pt, segs)
            if depth[pts].max(initial=0.0) <= s.penetration_tol:
                continue
            dofs = ch.seg_dof[segs].any(axis=0)
            r = np.where(dofs, rate * s.step, 0.0)
            if not np.any(r):
                continue
            # back off in quarter steps along the closing path, all candidates in one batch
            fr = np.arange(1, 161, dtype=np.float64) * 0.25
            Q = np.clip(q - fr[:, None] * r, lim[:, 0], lim[:, 1])
            P = _skin_pts(ch, Q, wrist)[:, pts]
            ok = np.flatnonzero(np.maximum(0.0, -dist.fast(P)).max(axis=1) <= 0.5 * s.penetration_tol)
            k = int(ok[0]) if len(ok) else len(fr) - 1
            report.backoff[fname] = report.backoff.get(fname, 0.0) + float(fr[k] * s.step)
            q = Q[k]
    return q, wrist


def _measure(hand, ch, dist, q, wrist, params, report):
    sd_skin = dist.exact(_skin_pts(ch, q[None], wrist)[0])
    report.max_penetration = float(max(0.0, -sd_skin.min()))
    palm = ch.skin_seg == 0
    report.palm_distance = float(sd_skin[palm].min()) if palm.any() else float("inf")
    pos, _ = hand.sites(q, wrist)
    sd_sites = dist.exact(pos)
    report.contact_sites = [hand.site_names[i] for i in np.flatnonzero(sd_sites <= params.contact_threshold)]
    for f in ch.finger_names():
        name = f"{f}_distal_2"
        if name in hand.site_names:
            report.fingertip_distance[f] = float(sd_sites[hand.site_index(name)])


def contact_summary(hand, dist: ObjectDistance, q, wrist, params: Params | None = None) -> dict:
    """Plausibility numbers of a grasp (exact distances): contacts, penetration, unused fingertips.

    Returns
    -------
    dict with ``n_contacts``, ``contact_sites`` (names), ``max_penetration`` (m, of the skin), ``palm_distance``,
    ``fingertip_distance`` ({finger: m}) and ``unused_fingertip_max`` (m, the farthest fingertip whose
    finger has no contact; 0 when every finger touches).
    """
    params = params or DEFAULT
    ch = _HandChains(hand, AuthorSettings.skin_spacing)
    report = AuthorReport(posture="")
    _measure(hand, ch, dist, np.asarray(q, np.float64), np.asarray(wrist, np.float64), params, report)
    touching = {n.split("_")[0] for n in report.contact_sites}
    unused = [d for f, d in report.fingertip_distance.items() if f not in touching]
    return {"n_contacts": report.n_contacts, "contact_sites": report.contact_sites,
            "max_penetration": report.max_penetration, "palm_distance": report.palm_distance,
            "fingertip_distance": report.fingertip_distance,
            "unused_fingertip_max": float(max(unused)) if unused else 0.0}


def write_authored_capture(path, hand, q, wrist, date: str = "", subject: str = "authored") -> Path:
    """Write an authored grasp as a ``grasplib-capture`` JSON (one frame; object at the origin).

    Parameters
    ----------
    path : output file
    hand : HandModel (its ``name`` and DOF order go into the file)
    q : (21,) rad ; wrist : (4, 4), hand frame in the object frame (= capture frame)
    date : ISO date; pass a fixed one for reproducible datasets
    """
    from .capture import write_capture_json

    q = np.asarray(q, np.float64)
    wrist = np.asarray(wrist, np.float64)
    if q.shape != (hand.n_dof,) or wrist.shape != (4, 4):
        raise CaptureError(f"authored grasp must be q ({hand.n_dof},) and wrist (4, 4), got {q.shape}, "
                           f"{wrist.shape}", path=str(path))
    # rounded so the file is stable across platforms (1e-6 deg), and kept a hair inside the limits so the
    # round trip through degrees never reads as out of range
    lim = np.asarray(hand.limits, np.float64)
    q = np.clip(np.round(q / DEG, 6) * DEG, lim[:, 0] + 1e-7, lim[:, 1] - 1e-7)
    return write_capture_json(path, q, hand.dof_names, wrist, angle_units="deg",
                              length_units="m", hand=hand.name, capture_system="grasplib-author",
                              subject=subject, date=date, object=np.eye(4))


# ---------------------------------------------------------------------------------------------------------
# datasets of authored grasps: captures + a manifest
# ---------------------------------------------------------------------------------------------------------

#: a grasp kept in a dataset needs this many contacts and at most this much skin penetration (m)
MIN_CONTACTS = 4
MAX_PENETRATION = 0.003


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        return repr(round(x, 6) + 0.0) if np.isfinite(x) else ("nan" if np.isnan(x) else "inf")
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def toml_tables(name: str, rows: list[dict]) -> str:
    """TOML text of an array of tables ``[[name]]`` (values: str, numbers, lists, inline tables)."""
    out = []
    for row in rows:
        out.append(f"[[{name}]]")
        out.extend(f"{k} = {_toml_value(v)}" for k, v in row.items() if v is not None)
        out.append("")
    return "\n".join(out)


@dataclass
class AuthoredGrasp:
    """One grasp of a dataset: the authoring inputs, the result and what goes into the manifest."""

    name: str
    object: str
    posture: str
    point: tuple
    approach: tuple
    finger: tuple
    aim: object = "palm"
    region: object = None  #: None (whole), a region name, or {"name": ..., <selector>: ...}
    labels: tuple = ()
    triangle: tuple | None = None
    q: np.ndarray | None = None
    wrist: np.ndarray | None = None
    report: AuthorReport | None = None

    @property
    def ok(self) -> bool:
        r = self.report
        return r is not None and r.n_contacts >= MIN_CONTACTS and r.max_penetration <= MAX_PENETRATION


def author_dataset(out_dir, *, name: str, mesh_root, mesh_files: dict, masses: dict, grasps: list,
                   regions: dict | None = None, hand=None, params: Params | None = None,
                   settings: AuthorSettings | None = None, date: str = "2026-01-01",
                   manifest_mesh_root: str | None = None, description: str = "", progress: bool = False):
    """Author every grasp of a dataset and write ``captures/<grasp>.json`` and ``manifest.toml``.

    Parameters
    ----------
    out_dir : dataset folder (the manifest goes there; captures in ``captures/``)
    name : dataset name
    mesh_root : folder the mesh files are read from now
    mesh_files : {object name: file relative to mesh_root}
    masses : {object name: kg}
    grasps : list of :class:`AuthoredGrasp` (filled in place with q, wrist, report)
    regions : {object name: {region name: selector}} written as ``[[regions]]``
    manifest_mesh_root : the manifest's ``mesh_root`` (default: ``mesh_root`` relative to ``out_dir``);
        ``""`` writes none, so ingest needs ``--mesh-root``
    date : the captures' date (fixed, so a rerun writes identical files)

    Returns
    -------
    list of the grasps kept (>= :data:`MIN_CONTACTS` contacts, <= :data:`MAX_PENETRATION` penetration);
    dropped ones are logged with the reason.
    """
    import os

    from grasplib.hand import load_hand
    from grasplib.mesh import load_mesh
    from tqdm import tqdm

    out_dir = Path(out_dir)
    mesh_root = Path(mesh_root)
    hand = hand or load_hand("default")
    regions = regions or {}
    meshes, fields = {}, {}
    kept = []
    for g in tqdm(grasps, desc=f"authoring {name}", disable=not progress):
        if g.object not in meshes:
            meshes[g.object] = load_mesh(mesh_root / mesh_files[g.object], units="m")[0]
            fields[g.object] = ObjectDistance(meshes[g.object], (settings or AuthorSettings()).sample_density)
        try:
            g.q, g.wrist, g.report = author_grasp(hand, meshes[g.object], g.point, g.approach, g.finger,
                                                  g.posture, params, settings, distance=fields[g.object],
                                                  aim=g.aim)
        except AuthorError as e:
            log.warning("%s: grasp %s dropped: %s", name, g.name, e)
            continue
        if not g.ok:
            log.warning("%s: grasp %s dropped: %d contacts, %.1f mm penetration", name, g.name,
                        g.report.n_contacts, 1e3 * g.report.max_penetration)
            continue
        write_authored_capture(out_dir / "captures" / f"{g.name}.json", hand, g.q, g.wrist, date=date)
        kept.append(g)

    if manifest_mesh_root is None:
        manifest_mesh_root = os.path.relpath(mesh_root, out_dir)
    used = sorted({g.object for g in kept}, key=list(mesh_files).index)
    head = [f"# {name}: authored grasps (grasplib author), regenerated by make_dataset.py; do not edit by hand",
            "[dataset]", f"name = {_toml_value(name)}"]
    if manifest_mesh_root:
        head.append(f"mesh_root = {_toml_value(manifest_mesh_root)}")
    if description:
        head.append(f"description = {_toml_value(description)}")
    head.append("")
    objects = [{"name": o, "file": str(mesh_files[o]), "units": "m", "mass": float(masses[o])} for o in used]
    region_rows = [{"object": o, "name": rn, "selector": sel} for o in used
                   for rn, sel in regions.get(o, {}).items()]
    grasp_rows = []
    for g in kept:
        row = {"name": g.name, "object": g.object, "capture": f"captures/{g.name}.json", "format": "json",
               "contacts": list(g.report.contact_sites)}
        if g.triangle:
            row["triangle"] = list(g.triangle)
        if g.region is not None:
            row["region"] = g.region
        row["subject"] = "authored"
        row["labels"] = ["authored", g.posture, *[x for x in g.labels if x not in ("authored", g.posture)]]
        grasp_rows.append(row)
    text = "\n".join(head) + "\n" + toml_tables("objects", objects) + "\n" + toml_tables("regions", region_rows) \
        + "\n" + toml_tables("grasps", grasp_rows)
    (out_dir / "manifest.toml").write_text(text.rstrip() + "\n", encoding="utf-8")
    return kept

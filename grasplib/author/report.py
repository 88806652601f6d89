"""What authoring did to one grasp (:class:`AuthorReport`), and plausibility numbers of any grasp."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from grasplib.params import DEFAULT, Params
from grasplib.proximity import CompoundDistance

from .chains import HandChains, skin_points

__all__ = ["AuthorReport", "contact_summary", "far_minimum", "measure", "skin_distance"]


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



def skin_distance(dist: CompoundDistance, x, clip: float) -> np.ndarray:
    """(n,) exact signed distance of points x (n, 3) where it is within ``clip`` of 0, else ``±clip`` (the sign
    exact): :meth:`grasplib.proximity.SurfaceQuery.signed_distance` with ``clip`` on each part. The values
    within ``clip`` are the same floats :meth:`CompoundDistance.exact` gives (each point is measured on its
    own, and the minimum over parts commutes with clipping); far points skip the costly exact search."""
    x = np.asarray(x, np.float64).reshape(-1, 3)
    sd = np.full(len(x), np.inf)
    for s in dist.surfaces:
        np.minimum(sd, s.signed_distance(x, clip=clip), out=sd)
    return sd


def measure(hand, ch, dist, q, wrist, params, report, sd_skin=None):
    """Fill ``report`` with exact distances of the grasp (q, wrist). ``sd_skin``: the dense skin's
    :func:`skin_distance` at this grasp with ``clip = params.author_field_bound``, when already known."""
    clip = params.author_field_bound
    if sd_skin is None:
        sd_skin = skin_distance(dist, skin_points(ch, q[None], wrist)[0], clip)
    if sd_skin.min() <= -clip:  # deeper than the clip: measure exactly
        sd_skin = dist.exact(skin_points(ch, q[None], wrist)[0])
    report.max_penetration = float(max(0.0, -sd_skin.min()))
    palm = ch.skin_seg == 0
    if palm.any():
        palm_min = float(sd_skin[palm].min())
        if palm_min >= clip:  # the whole palm is far: its exact distance
            palm_min = far_minimum(dist, skin_points(ch, q[None], wrist)[0][palm])
        report.palm_distance = palm_min
    else:
        report.palm_distance = float("inf")
    pos, _ = hand.sites(q, wrist)
    tips = [hand.site_index(f"{f}_distal_2") for f in ch.finger_names() if f"{f}_distal_2" in hand.site_names]
    # contacts need the distance only up to the threshold; the fingertips' distances are reported exactly
    sd_sites = skin_distance(dist, pos, max(clip, 2.0 * params.contact_threshold))
    sd_sites[tips] = dist.exact(pos[tips])
    report.contact_sites = [hand.site_names[i] for i in np.flatnonzero(sd_sites <= params.contact_threshold)]
    for f in ch.finger_names():
        name = f"{f}_distal_2"
        if name in hand.site_names:
            report.fingertip_distance[f] = float(sd_sites[hand.site_index(name)])


def far_minimum(dist: CompoundDistance, x) -> float:
    """The exact minimum of :meth:`CompoundDistance.exact` over points x (n, 3) that are all outside the
    object, measuring exactly only the points that can hold it: certain lower bounds
    (:class:`grasplib.proximity.DistanceBounds`) against the exact distance of the most promising point."""
    from grasplib.proximity import DistanceBounds

    x = np.asarray(x, np.float64).reshape(-1, 3)
    lower = np.full(len(x), np.inf)
    for s in dist.surfaces:
        b = _BOUNDS.get(id(s))
        if b is None or b[0] is not s:
            if len(_BOUNDS) >= 8:
                _BOUNDS.clear()
            b = _BOUNDS[id(s)] = (s, DistanceBounds(s))
        side, lo = b[1].bounds(x)
        lower = np.minimum(lower, np.where(side > 0, lo, -np.inf))  # not certainly outside: no bound
    upper = float(dist.exact(x[[int(np.argmin(lower))]])[0])
    cand = np.flatnonzero(lower <= upper)
    return float(min(upper, dist.exact(x[cand]).min()))


#: {id(SurfaceQuery): (surface, DistanceBounds)} of the last objects measured (the surface is kept, so its id
#: is not reused meanwhile)
_BOUNDS: dict = {}


def contact_summary(hand, dist: CompoundDistance, q, wrist, params: Params | None = None) -> dict:
    """Plausibility numbers of a grasp (exact distances): contacts, penetration, unused fingertips.

    Returns
    -------
    dict with ``n_contacts``, ``contact_sites`` (names), ``max_penetration`` (m, of the skin), ``palm_distance``,
    ``fingertip_distance`` ({finger: m}) and ``unused_fingertip_max`` (m, the farthest fingertip whose
    finger has no contact; 0 when every finger touches).
    """
    params = params or DEFAULT
    ch = HandChains(hand, params.author_skin_spacing)
    report = AuthorReport(posture="")
    measure(hand, ch, dist, np.asarray(q, np.float64), np.asarray(wrist, np.float64), params, report)
    touching = {n.split("_")[0] for n in report.contact_sites}
    unused = [d for f, d in report.fingertip_distance.items() if f not in touching]
    return {"n_contacts": report.n_contacts, "contact_sites": report.contact_sites,
            "max_penetration": report.max_penetration, "palm_distance": report.palm_distance,
            "fingertip_distance": report.fingertip_distance,
            "unused_fingertip_max": float(max(unused)) if unused else 0.0}


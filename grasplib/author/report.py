"""What authoring did to one grasp (:class:`AuthorReport`), and plausibility numbers of any grasp."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from grasplib.params import DEFAULT, Params
from grasplib.proximity import CompoundDistance

from .chains import HandChains, skin_points

__all__ = ["AuthorReport", "contact_summary", "measure"]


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



def measure(hand, ch, dist, q, wrist, params, report):
    sd_skin = dist.exact(skin_points(ch, q[None], wrist)[0])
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


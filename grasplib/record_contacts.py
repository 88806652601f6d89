"""Contacts of a posed hand on an object, and the grasp's alignment triangle.

What is stored
--------------
For each contact site: the site's index, the **closest point on the object's surface** to the posed site,
and the object's **outward** normal there (the face normal of the face holding that point). The paper pairs
the hand point with the surface normal; storing the surface point instead keeps each stored point exactly
on the surface its normal belongs to (so pose features are features of the object itself), and differs from
the site position by at most ``Params.contact_threshold`` for automatic contacts. The site's signed distance
is kept alongside (negative = the site is inside the object) for reports.
"""
from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np

from .errors import CaptureError, suggest
from .records import triangle_is_degenerate

log = logging.getLogger(__name__)

#: a grasp needs at least this many contacts (three for the alignment triangle)
MIN_CONTACTS = 3
#: the scale-free degeneracy ratio of grasplib.records.triangle_is_degenerate
_DEGENERATE_RATIO = 0.05


@dataclass(frozen=True)
class Contacts:
    """Contacts of one grasp, in the object frame.

    Attributes
    ----------
    sites : (m,) int32 site indices (ascending)
    names : the m site names
    points : (m, 3) float64 closest surface points, metres
    normals : (m, 3) float64 unit outward object normals at ``points``
    distances : (m,) float64 signed distance of each posed site (negative inside), metres
    """

    sites: np.ndarray
    names: tuple
    points: np.ndarray
    normals: np.ndarray
    distances: np.ndarray

    def __len__(self) -> int:
        return int(len(self.sites))


def site_surface(hand, q, wrist, surface):
    """Every site's signed distance, closest surface point and outward normal there.

    Parameters
    ----------
    hand : grasplib.hand.HandModel
    q : (n_dof,) radians
    wrist : (4, 4) hand frame in the object frame
    surface : grasplib.proximity.SurfaceQuery of the object (object frame)

    Returns
    -------
    sd (S,), points (S, 3), normals (S, 3), site positions (S, 3)
    """
    pos, _ = hand.sites(q, wrist)
    sd, pts, _, nrm = surface.signed_distance(pos, return_closest=True)
    return sd, pts, nrm, pos


def _make(hand, idx, sd, pts, nrm) -> Contacts:
    idx = np.sort(np.asarray(idx, np.int64))
    return Contacts(sites=idx.astype(np.int32), names=tuple(hand.site_names[i] for i in idx),
                    points=pts[idx].astype(np.float64), normals=nrm[idx].astype(np.float64),
                    distances=sd[idx].astype(np.float64))


def _reach() -> float:
    """``Params.hand_reach`` of the current input limits: no contact is farther than that from a hand."""
    from .inputs import limits

    return limits().hand_reach


def check_reach(c: Contacts, wrist, where: str = "", path=None) -> None:
    """Refuse contacts farther from the wrist than a hand reaches (``Params.hand_reach``): the stored contact
    is the closest surface point, so a hand inside an object scaled 1000x (a millimetre mesh declared as
    metres) would otherwise store contacts metres away."""
    reach = _reach()
    d = np.linalg.norm(c.points - np.asarray(wrist, np.float64)[:3, 3], axis=1)
    if len(d) and d.max() > reach:
        k = int(np.argmax(d))
        raise CaptureError(f"{where}contact {c.names[k]} is {d[k]:.3g} m from the wrist, farther than a hand "
                           f"reaches ({reach:g} m, Params.hand_reach): check the mesh's units and the "
                           f"capture's length_units", path=path)


def auto_contacts(hand, q, wrist, surface, threshold: float, where: str = "", path=None) -> Contacts:
    """Every site within ``threshold`` metres of the surface or inside the object.

    Raises
    ------
    CaptureError when fewer than :data:`MIN_CONTACTS` sites qualify (naming the nearest ones).
    """
    sd, pts, nrm, _ = site_surface(hand, q, wrist, surface)
    idx = np.flatnonzero(sd <= threshold)
    if len(idx) < MIN_CONTACTS:
        near = np.argsort(sd)[:MIN_CONTACTS + 2]
        desc = ", ".join(f"{hand.site_names[i]} {sd[i] * 1000:.1f} mm" for i in near)
        # a hand metres from the object is nearly always a units mistake (capture or mesh), not a bad grasp
        hint = ("; the hand is far from the object: check the capture's length_units and the mesh's units"
                if sd[near[0]] > _reach() else "")
        raise CaptureError(f"{where}only {len(idx)} contact(s) within {threshold * 1000:g} mm of the object "
                           f"(a grasp needs at least {MIN_CONTACTS}); nearest sites: {desc}{hint}", path=path)
    c = _make(hand, idx, sd, pts, nrm)
    check_reach(c, wrist, where, path)
    return c


def manual_contacts(hand, q, wrist, surface, names, where: str = "", path=None, far: float | None = None
                    ) -> Contacts:
    """The named sites as contacts (the paper's operator-chosen contacts).

    ``far``: sites farther than this from the surface are logged as a warning (they are kept: the operator
    chose them).

    Raises
    ------
    CaptureError for an unknown site name (with the closest valid name) or fewer than 3 names.
    """
    names = list(names)
    unknown = [n for n in names if n not in hand.site_names]
    if unknown:
        raise CaptureError(f"{where}unknown contact site {unknown[0]!r}{suggest(unknown[0], hand.site_names)}",
                           path=path)
    if len(names) < MIN_CONTACTS:
        raise CaptureError(f"{where}only {len(names)} contact(s) listed (a grasp needs at least "
                           f"{MIN_CONTACTS})", path=path)
    sd, pts, nrm, _ = site_surface(hand, q, wrist, surface)
    idx = [hand.site_names.index(n) for n in names]
    c = _make(hand, idx, sd, pts, nrm)
    check_reach(c, wrist, where, path)
    if far is not None:
        bad = [f"{n} {d * 1000:.1f} mm" for n, d in zip(c.names, c.distances) if d > far]
        if bad:
            log.warning("%s%s: listed contacts far from the surface: %s", where, path, ", ".join(bad))
    return c


def choose_triangle(contacts: Contacts, names=None, where: str = "", path=None) -> np.ndarray:
    """(3,) int32 indices into the contacts of the alignment triangle.

    Parameters
    ----------
    names : three site names (each must be a contact), or None = the non-degenerate contact triple of
        largest area

    Raises
    ------
    CaptureError when a named site is not a contact or the triangle is degenerate (near-collinear).
    """
    P = contacts.points
    if names is not None:
        idx = []
        for n in names:
            if n not in contacts.names:
                raise CaptureError(f"{where}triangle site {n!r} is not one of the grasp's contacts "
                                   f"({', '.join(contacts.names)}){suggest(n, contacts.names)}", path=path)
            idx.append(contacts.names.index(n))
        tri = np.array(idx, np.int32)
        if triangle_is_degenerate(*P[tri]):
            raise CaptureError(f"{where}the alignment triangle {', '.join(names)} is degenerate "
                               "(near-collinear contact points)", path=path)
        return tri
    m = len(P)
    combos = np.array(list(itertools.combinations(range(m), 3)), np.int64)
    a, b, c = P[combos[:, 0]], P[combos[:, 1]], P[combos[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                               np.linalg.norm(a - c, axis=1)]), axis=0)
    ok = twice_area >= _DEGENERATE_RATIO * np.maximum(longest, 1e-300) ** 2
    ok &= longest > 0
    if not ok.any():
        raise CaptureError(f"{where}every triple of the {m} contacts is degenerate (near-collinear): no "
                           "alignment triangle", path=path)
    best = combos[np.flatnonzero(ok)[np.argmax(twice_area[ok])]].astype(np.int32)
    if triangle_is_degenerate(*P[best]):  # the same test, kept in step with records.py
        raise CaptureError(f"{where}the largest contact triangle is degenerate", path=path)
    return best


__all__ = ["Contacts", "auto_contacts", "manual_contacts", "choose_triangle", "site_surface", "MIN_CONTACTS"]

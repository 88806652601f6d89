"""The fast validity check of one grasp (or a batch): whole-skin penetration, contacts, patches, thumb
opposition and force closure (Ferrari–Canny ε), in that order, with the first failing check named.

This is the check the query's final stage and the authoring tool call, and the first block of
``grasplib evaluate``. Contract (docs/architecture.md, "grasplib.evaluate")::

    check_grasp(hand, q (21,), wrist (4, 4) hand-in-object, surface, params=DEFAULT, *, mesh=None)
        -> GraspCheck
    check_grasps(hand, Q (n, 21), W (n, 4, 4), surface, params=DEFAULT) -> list[GraspCheck]

``surface``: a :class:`~grasplib.proximity.SurfaceQuery` of the object mesh in metres (a trimesh is accepted
and wrapped; pass the SurfaceQuery to reuse the per-surface structures, built once and cached).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .._threads import in_threads
from ..params import DEFAULT, Params
from .contacts import patch_representatives, patches, thumb_opposition, thumb_segments
from .penetration import axis_depth, grid_skin_distance
from .surface import eval_surface
from .wrench import contact_wrenches, ferrari_canny, force_closure_margin

__all__ = ["CHECKS", "GraspCheck", "check_grasp", "check_grasps"]

#: The checks, in the order they are applied; ``GraspCheck.failed`` names the first that fails.
CHECKS = ("penetration", "contacts", "patches", "thumb", "force_closure")


@dataclass(frozen=True, repr=False)
class GraspCheck:
    """The validity of one grasp (object frame, SI units).

    Attributes
    ----------
    max_penetration : m, the larger of the two measurements below (>= 0)
    skin_penetration : m, hand in object: ``radius − sd`` along the capsule axes
    object_penetration : m, object in hand: object surface grid points inside the capsules
    n_contacts : number of hand segments touching (an object grid point within ``contact_threshold`` of
        the segment's skin)
    contacts_per_segment : {segment name: number of object grid points touching it} (touching segments only;
        × the grid's area per point ≈ contact area)
    n_patches : distinct contact patches (docs/evaluate.md)
    thumb_contact : a thumb segment touches
    thumb_opposes : the thumb's push opposes the other patches' (angle >= ``eval_thumb_opposition``)
    thumb_angle : rad, that angle (NaN without thumb or other contacts)
    force_closure : the contacts' friction pyramids (μ = ``eval_friction``, ``eval_cone_edges`` edges) are
        in force closure (LP test, :func:`~.wrench.force_closure_margin`; the same as ``epsilon > 0``)
    epsilon : Ferrari–Canny ε (L1, same μ and edges), 0 = no force closure; computed on first access (a 6-D
        hull, tens of ms), so the check itself stays cheap
    valid : every check passes
    failed : name of the first failing check (:data:`CHECKS`) or None
    contact_points : (m, 3) surface points of the contacts used for ε (<= eval_patch_points per patch,
        <= eval_max_contacts in all)
    contact_normals : (m, 3) outward object normals there
    contact_segments : (m,) segment index of each
    contact_patch : (m,) patch label of each
    """

    max_penetration: float
    skin_penetration: float
    object_penetration: float
    n_contacts: int
    contacts_per_segment: dict
    n_patches: int
    thumb_contact: bool
    thumb_opposes: bool
    thumb_angle: float
    force_closure: bool
    valid: bool
    failed: str | None
    contact_points: np.ndarray = field(compare=False)
    contact_normals: np.ndarray = field(compare=False)
    contact_segments: np.ndarray = field(compare=False)
    contact_patch: np.ndarray = field(compare=False)
    #: (com (3,), torque scale m, mu, cone edges): the wrench-space protocol, for epsilon
    wrench_frame: tuple = field(compare=False, default=None)

    @cached_property
    def epsilon(self) -> float:
        """Ferrari–Canny ε of the contacts (L1 grasp wrench space; see :mod:`grasplib.evaluate.wrench`)."""
        if not self.force_closure or self.wrench_frame is None:
            return 0.0
        com, scale, mu, edges = self.wrench_frame
        return ferrari_canny(self.contact_points, self.contact_normals, com, mu, edges, scale)

    def __repr__(self) -> str:
        state = "valid" if self.valid else f"invalid ({self.failed})"
        return (f"GraspCheck({state}: penetration {self.max_penetration * 1e3:.2f} mm, {self.n_contacts} "
                f"segments, {self.n_patches} patches, thumb "
                f"{'opposing' if self.thumb_opposes else 'touching' if self.thumb_contact else 'off'}, "
                f"{'force closure' if self.force_closure else 'no force closure'})")

    def to_dict(self) -> dict:
        """JSON-ready scalars (no arrays except the contacts, as lists)."""
        d = {k: getattr(self, k) for k in ("max_penetration", "skin_penetration", "object_penetration",
                                            "n_contacts", "n_patches", "thumb_contact", "thumb_opposes",
                                            "force_closure", "epsilon", "valid", "failed")}
        d["thumb_angle"] = None if not math.isfinite(self.thumb_angle) else self.thumb_angle
        d["contacts_per_segment"] = dict(self.contacts_per_segment)
        return d


def _first_failure(params: Params, pen, n_contacts, n_patches, thumb_contact, thumb_opposes, fc):
    tests = (pen <= params.valid_penetration,
             n_contacts >= params.valid_min_contacts,
             n_patches >= params.valid_min_patches,
             thumb_contact and thumb_opposes,
             fc)
    for name, ok in zip(CHECKS, tests):
        if not ok:
            return name
    return None


def _one(hand, es, caps, wrist, params: Params, thumb_seg, seg_names) -> GraspCheck:
    reach = float(params.contact_threshold)
    a, b, r = caps
    idx, s, cap = grid_skin_distance(es, a, b, r, reach)
    obj_pen = float(max(0.0, -s.min())) if len(s) else 0.0
    skin_pen = float(axis_depth(es, a, b, r, float(params.eval_skin_spacing)).max())
    pen = max(skin_pen, obj_pen)

    # contacts: object grid points (not the bare vertices, which carry no face normal) within reach
    ok = np.isfinite(es.grid_normal[idx, 0])
    idx, s, cap = idx[ok], s[ok], cap[ok]
    pts, nrm = es.grid[idx], es.grid_normal[idx]
    seg = hand.capsule_segment[cap]
    counts = np.bincount(seg, minlength=hand.n_segments)
    per_segment = {seg_names[g]: int(counts[g]) for g in np.flatnonzero(counts)}
    n_contacts = len(per_segment)
    # binned in the hand's frame: the same grasp of the same object moved rigidly gives the same patches
    local = (pts - wrist[:3, 3]) @ wrist[:3, :3]
    labels = patches(hand, local, seg, float(params.eval_patch_link), cell=float(params.eval_patch_cell))
    n_patches = int(labels.max()) + 1 if len(labels) else 0
    on_thumb = thumb_seg[seg]
    thumb_contact = bool(on_thumb.any())
    has_both, angle = thumb_opposition(-nrm, labels, on_thumb)
    thumb_opposes = bool(has_both and math.isfinite(angle) and angle >= params.eval_thumb_opposition)

    keep = patch_representatives(pts, s, labels, int(params.eval_patch_points), int(params.eval_max_contacts))
    cp, cn = pts[keep], nrm[keep]
    frame = (es.com, es.torque_scale, float(params.eval_friction), int(params.eval_cone_edges))
    fc = len(keep) >= 2 and force_closure_margin(contact_wrenches(cp, cn, *frame[:1], frame[2], frame[3],
                                                                  frame[1])) > params.eval_force_closure_eps
    failed = _first_failure(params, pen, n_contacts, n_patches, thumb_contact, thumb_opposes, fc)
    return GraspCheck(max_penetration=pen, skin_penetration=skin_pen, object_penetration=obj_pen,
                      n_contacts=n_contacts, contacts_per_segment=per_segment, n_patches=n_patches,
                      thumb_contact=thumb_contact, thumb_opposes=thumb_opposes, thumb_angle=angle,
                      force_closure=bool(fc), valid=failed is None, failed=failed, contact_points=cp,
                      contact_normals=cn, contact_segments=seg[keep], contact_patch=labels[keep],
                      wrench_frame=frame)


def check_grasps(hand, Q, W, surface, params: Params = DEFAULT, workers: int = 1) -> list:
    """:func:`check_grasp` of ``n`` grasps of one object, forward kinematics batched.

    The grasps are independent: with ``workers`` > 1 they are checked in that many threads (the k-d
    searches, sorts and LPs release the GIL for part of their time), each result the one a single thread
    gives (every shared structure, the :class:`~.surface.EvalSurface` and the hand, is built before and only
    read by the threads).

    Parameters
    ----------
    hand : HandModel
    Q : (n, 21) joint angles, rad
    W : (n, 4, 4) wrist poses (hand frame in the object frame)
    surface : SurfaceQuery (metres) or trimesh
    params : Params (contact_threshold, valid_*, eval_*)
    workers : threads (1: the calling thread only; the query passes ``resolve_workers(params.workers)``)

    Returns
    -------
    list of GraspCheck, in input order
    """
    Q = np.asarray(Q, np.float64).reshape(-1, hand.n_dof)
    W = np.asarray(W, np.float64).reshape(-1, 4, 4)
    if len(Q) != len(W):
        raise ValueError(f"{len(Q)} joint-angle vectors for {len(W)} wrist poses")
    es = eval_surface(surface, float(params.eval_surface_spacing))
    a, b, r = hand.capsules(Q, W)
    thumb_seg = thumb_segments(hand)
    names = hand.segment_names

    def one(i):
        return _one(hand, es, (a[i], b[i], r), W[i], params, thumb_seg, names)

    return in_threads(one, len(Q), workers, "grasplib-check")


def check_grasp(hand, q, wrist, surface, params: Params = DEFAULT, *, mesh=None) -> GraspCheck:
    """Whether one grasp is valid, and why not (see :class:`GraspCheck`, docs/evaluate.md).

    Parameters
    ----------
    hand : HandModel
        The hand the grasp is for.
    q : (21,) array_like
        Joint angles, rad (``hand.n_dof`` of them).
    wrist : (4, 4) array_like
        Hand frame in the object frame (metres).
    surface : SurfaceQuery or trimesh.Trimesh or None
        The object (metres); None when ``mesh`` is given.
    params : Params
        Thresholds (``valid_penetration``, ``valid_min_contacts``, ``valid_min_patches``,
        ``eval_thumb_opposition``, ``eval_friction``, ``eval_cone_edges``, ``contact_threshold``, ...).
    mesh : trimesh.Trimesh, optional
        The object, used when ``surface`` is None.

    Returns
    -------
    GraspCheck
        ``.valid``, the first failed check in ``.failed``, and every measured value.
    """
    if surface is None:
        if mesh is None:
            raise ValueError("check_grasp needs a surface (SurfaceQuery) or mesh=")
        surface = mesh
    return check_grasps(hand, np.asarray(q)[None], np.asarray(wrist)[None], surface, params)[0]

"""Grasp records from point captures (markers, joint positions): fit, clamp to the surface, contacts.

One capture yields one record per grasp frame. For each grasp frame ``f``:

1. the hand is fitted over ``[f − W, f]`` (``W = Params.marker_window``), each frame warm-started from and
   smoothed toward the previous one; the fit at ``f`` is kept;
2. **soft objects**: the pose is re-solved in the object frame with a non-penetration term for every contact
   site (``Params.marker_penetration_sigma``), so that fingers that sank into the (rigid) mesh -- a squeezed
   pillow -- lie on its surface; the depth each site sank to before the clamp is reported. A site deeper
   than ``Params.soft_max_depth`` is refused (an object-pose or units mistake, not a soft object);
3. contacts (automatic within ``Params.contact_threshold``, or the listed sites), the alignment triangle and
   the region are made as for every other capture (:mod:`ingest.contacts`);
4. the record's provenance labels carry the per-marker residuals at ``f`` (``marker residual <name> <mm>
   mm``), the markers missing at ``f``, the hand scale and the clamp depths.

The hand of the record is the subject's: the base hand scaled by the calibrated scale (its own hand record,
named ``<hand>_x<scale>``), or the base hand itself at scale 1.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from grasplib.errors import CaptureError, GrasplibError
from grasplib.geometry import invert_rigid
from grasplib.hand import HandModel
from grasplib.records import GraspRecord, HandRecord, Provenance

from ..contacts import auto_contacts, choose_triangle, manual_contacts, site_surface
from .fit import PointFitter
from .markerset import scale_definition

log = logging.getLogger(__name__)

__all__ = ["BuiltGrasp", "scaled_hand", "grasp_from_fit", "fit_grasp_frame"]


@dataclass
class BuiltGrasp:
    """One grasp record made from a capture, with its hand, notes and (inline) region mask."""

    name: str
    record: GraspRecord
    hand: HandModel
    notes: list
    mask: np.ndarray | None = None


def scaled_hand(hand: HandModel, scale: float) -> HandModel:
    """The subject's hand: ``hand`` with every length times ``scale`` (``hand`` itself at scale 1)."""
    if scale == 1.0:
        return hand
    d = scale_definition(hand.definition, scale)
    d["name"] = f"{hand.name}_x{scale:.3f}"
    d["description"] = f"{hand.definition.get('description', hand.name)} -- scaled x{scale:.3f} for a subject"
    return HandModel.from_definition(d, source=f"{hand.name} scaled x{scale:.3f}")


def fit_grasp_frame(fitter: PointFitter, Y, seen, frame: int, window: int):
    """The fit (:class:`~ingest.markers.fit.FrameFit`) at ``frame`` after fitting ``window`` frames before it.

    Raises CaptureError when the palm markers are not seen at ``frame``.
    """
    fits = fitter.fit_sequence(Y, seen, range(max(0, frame - window), frame + 1))
    if not fits or fits[-1].frame != frame:
        missing = [n for n, s, p in zip(fitter.names, seen[frame], fitter.palm) if p and not s]
        raise CaptureError(f"frame {frame}: the wrist pose needs 3 palm markers; not seen: {', '.join(missing)}")
    return fits[-1]


def grasp_from_fit(fitter: PointFitter, fit, y, seen, T_obj, hand_s: HandModel, surface, object_id: str, g,
                   params, select_region, mesh, capture_system: str = "", date: str = "", notes=(),
                   where: str = "") -> BuiltGrasp:
    """Clamp the fit at one frame onto the object, then make the grasp record (module docstring, 2-4).

    Parameters
    ----------
    fitter, fit : the fitter and its :class:`FrameFit` at the grasp frame (points' frame = world)
    y, seen : (M, 3) the frame's observed positions (world), (M,) bool
    T_obj : (4, 4) the object (mesh) frame in the world
    hand_s : the subject's hand (``fitter``'s base hand at ``fitter.scale``)
    g : the manifest's :class:`~ingest.manifest.GraspEntry`
    """
    f = fit.frame
    path = str(g.capture)
    Ti = invert_rigid(T_obj)
    wrist0 = Ti @ fit.wrist
    y_obj = y @ Ti[:3, :3].T + Ti[:3, 3]
    sd0, _, _, _ = site_surface(hand_s, fit.q, wrist0, surface)
    deepest = int(np.argmin(sd0))
    if -sd0[deepest] > params.soft_max_depth:
        raise CaptureError(f"{where}frame {f}: site {hand_s.site_names[deepest]} is {-sd0[deepest] * 1000:.0f} mm "
                           f"inside the object (more than soft_max_depth {params.soft_max_depth * 1000:g} mm): "
                           "check the object's pose (the marker set's [object] to_mesh) and the units",
                           path=path)
    q, wrist, resid = fit.q, wrist0, fit.residuals
    clamped = np.flatnonzero(sd0 < 0)
    labels = list(notes)
    if len(clamped):
        R, t, q, resid, _, _ = fitter.fit_frame(y_obj, seen, wrist0[:3, :3], wrist0[:3, 3], fit.q, prev=True,
                                                 surface=(surface, np.eye(4)))
        wrist = np.eye(4)
        wrist[:3, :3], wrist[:3, 3] = R, t
        sd1 = site_surface(hand_s, q, wrist, surface)[0]
        labels.append(f"soft object: {len(clamped)} site(s) sank up to {-sd0.min() * 1000:.1f} mm into the mesh, "
                      f"clamped to {max(0.0, -sd1.min()) * 1000:.1f} mm")
        for i in clamped:
            labels.append(f"clamped {hand_s.site_names[i]} {-sd0[i] * 1000:.1f} mm")
    labels.append(f"hand scale {fitter.scale:.3f}")
    for name, r, s in zip(fitter.names, resid, seen):
        labels.append(f"marker residual {name} {r * 1000:.1f} mm" if s else f"marker missing {name}")
    worst = np.nanmax(resid) if np.isfinite(resid).any() else math.nan
    if worst > params.marker_residual_warning:
        i = int(np.nanargmax(resid))
        log.warning("%s: frame %d: marker %s is %.1f mm from the fitted hand", path, f, fitter.names[i],
                    worst * 1000)
    cwhere = f"{where}frame {f}: "
    if g.contacts == "auto":
        con = auto_contacts(hand_s, q, wrist, surface, params.contact_threshold, where=cwhere, path=path)
    else:
        con = manual_contacts(hand_s, q, wrist, surface, g.contacts, where=cwhere, path=path,
                              far=params.contact_dist)
    tri = choose_triangle(con, g.triangle, where=cwhere, path=path)
    mask = None
    if g.region_selector is not None:
        mask = select_region(mesh, g.region_selector, contacts=con.points)
    prov = Provenance(source_file=g.source, capture_system=capture_system, subject=g.subject or "", date=date,
                      frame=int(f), labels=tuple(g.labels) + tuple(labels))
    rec = GraspRecord(hand_id=HandRecord(hand_s.name, hand_s.definition).id, object_id=object_id,
                      joint_angles=np.asarray(q, np.float64), wrist_pose=np.asarray(wrist, np.float64),
                      contact_sites=con.sites, contact_points=con.points, contact_normals=con.normals,
                      triangle=tri, region=g.region, provenance=prov)
    rec.validate(n_dof=hand_s.n_dof, n_sites=hand_s.n_sites)
    return BuiltGrasp(name=f"{g.name}@{f}", record=rec, hand=hand_s, notes=labels, mask=mask)


def first_error(errors: list, what: str, path) -> GrasplibError:
    """The error to raise when no grasp of a capture could be made."""
    if len(errors) == 1:
        return errors[0]
    return CaptureError(f"none of the {len(errors)} {what} made a grasp record; the first: {errors[0].message}",
                        path=str(path))

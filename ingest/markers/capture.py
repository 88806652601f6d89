"""Marker captures (Qualisys TSV, C3D) of a manifest grasp entry -> grasp records (docs/ingest.md).

Steps: read the markers and the marker set (every marker of the file accounted for; a hand or object
marker seen in no frame is refused) -> the object's pose per frame from its three markers -> grasp-frame
detection (:mod:`.detect`), or the entry's ``frame`` / ``time`` -> calibration of the hand scale and palm
markers (:mod:`.calibrate`) -> per grasp frame: fit, clamp, contacts, record (:mod:`.grasps`).
Only the grasp frames and a short window before each are fitted, so a 6,000-frame recording takes seconds.
"""
from __future__ import annotations

import logging

import numpy as np

from grasplib.errors import CaptureError, GrasplibError
from grasplib.geometry import invert_rigid

from .calibration import calibrate, calibration_frames
from .detect import detect_grasps, fingertip_distances, hand_speed
from .fit import PointFitter
from .grasps import first_error, fit_grasp_frame, grasp_from_fit, scaled_hand
from .markerset import object_marker_frames, read_markerset
from .readers import read_markers

log = logging.getLogger(__name__)

__all__ = ["marker_capture_grasps", "MARKER_FORMATS"]

MARKER_FORMATS = ("qualisys", "c3d")

def _object_track(data, ms, g, manifest, path):
    """(F, 4, 4) the object's mesh frame in the world (NaN rows where its markers are missing)."""
    o = manifest.objects[g.object]
    if g.object_pose == "manifest" or not ms.object_markers:
        if g.object_pose == "capture":
            raise CaptureError(f"object_pose = \"capture\" but marker set {ms.name!r} has no [object] markers",
                               path=path)
        T = np.eye(4) if o.pose is None else o.pose
        return np.broadcast_to(T, (data.n_frames, 4, 4)).copy()
    P = [data.positions[:, data.index(n)] for n in ms.object_markers]
    T = object_marker_frames(*P) @ ms.to_mesh
    return T


def marker_capture_grasps(g, manifest, hand, mesh, surface, object_id, params, where, select_region) -> list:
    """Grasp records (a list of :class:`~ingest.markers.grasps.BuiltGrasp`) of one marker-capture entry."""
    path = str(g.capture)
    data = read_markers(g.capture, g.format, params.marker_resolution)
    ms = read_markerset(g.markerset, hand)
    ms.check_against(data.names, path)
    seen_all = data.seen()
    never = [n for n in ms.used if not seen_all[:, data.index(n)].any()]
    if never:
        raise CaptureError(f"marker(s) {', '.join(never)} are missing in every one of the {data.n_frames} frames",
                           path=path)
    ix = [data.index(n) for n in ms.hand_names]
    Y = data.positions[:, ix]
    seen = seen_all[:, ix]
    palm = np.array([hand.segment_index(m.segment) == 0 for m in ms.hand])
    _check_size(Y[:, palm], np.array([m.offset for m in ms.hand])[palm], params, path)
    T_obj = _object_track(data, ms, g, manifest, path)
    tracked = np.all(np.isfinite(T_obj.reshape(len(T_obj), -1)), axis=1)
    if not tracked.any():
        raise CaptureError(f"the object's markers {', '.join(ms.object_markers)} are never all seen in one frame",
                           path=path)
    Ti = np.full_like(T_obj, np.nan)
    Ti[tracked] = invert_rigid(T_obj[tracked])
    notes = [f"marker set {ms.name}"]
    if ms.object_markers:
        om = np.stack([data.positions[:, data.index(n)] for n in ms.object_markers], 1)
        f_med = int(np.flatnonzero(tracked)[len(np.flatnonzero(tracked)) // 2])
        loc = om[f_med] @ Ti[f_med, :3, :3].T + Ti[f_med, :3, 3]
        far = np.abs(surface.signed_distance(loc, clip=2 * params.marker_object_far))
        if far.max() > params.marker_object_far:
            msg = (f"the object's markers are {far.max() * 1000:.0f} mm from its mesh at frame {f_med}: check "
                   "the marker set's [object] to_mesh")
            log.warning("%s: %s", path, msg)
            notes.append(msg)
    tips = np.array([m.segment.endswith("_distal") for m in ms.hand])
    if g.frame is not None or g.time is not None:
        frames = [_frame_index(data, g, path)]
        detected = None
    else:
        speed = hand_speed(Y[:, palm], Ti, data.rate)
        still = np.nan_to_num(speed, nan=np.inf) <= params.grasp_still_speed
        sd = fingertip_distances(Y[:, tips], Ti, surface, frames=still, clip=2 * params.grasp_contact_band)
        detected = detect_grasps(sd, speed, data.rate, params)
        if not detected:
            raise CaptureError(_no_grasp_message(Y[:, tips], Ti, surface, speed, tracked, params), path=path)
        frames = [e.frame for e in detected]
        log.info("%s: %d grasp episode(s): %s", path, len(detected),
                 ", ".join(f"{e.start}-{e.stop - 1} @{e.frame}" for e in detected))
    fitter = PointFitter(hand, ms.hand, params, scale=1.0, rate=data.rate)
    if ms.calibrate:
        cal = calibrate(fitter, Y, seen, calibration_frames(seen, params.marker_calibration_frames), path=path)
        fitter = PointFitter(hand, cal.markers, params, scale=cal.scale, rate=data.rate)
        notes.append(f"calibrated on {len(cal.frames)} frames: rms " + ", ".join(
            f"{n} {r * 1000:.1f}" for n, r in zip(ms.hand_names, cal.rms)) + " mm")
    hand_s = scaled_hand(hand, fitter.scale)
    window = int(round(params.marker_window * data.rate))
    out, errors = [], []
    for k, f in enumerate(frames):
        ep = [] if detected is None else [f"grasp episode frames {detected[k].start}-{detected[k].stop - 1}"]
        try:
            if not tracked[f]:
                raise CaptureError(f"frame {f}: the object's markers are not all seen", path=path)
            fit = fit_grasp_frame(fitter, Y, seen, f, window)
            out.append(grasp_from_fit(fitter, fit, Y[f], seen[f], T_obj[f], hand_s, surface, object_id, g, params,
                                      select_region, mesh, capture_system=data.capture_system, date=data.date,
                                      notes=notes, lead=ep))
        except GrasplibError as e:
            if len(frames) == 1:
                raise
            log.warning("%s: grasp frame %d skipped: %s", path, f, e.message)
            errors.append(e)
    if not out:
        raise first_error(errors, "detected grasp frames", path)
    return out


def _check_size(palm_world, offsets, params, path) -> None:
    """Refuse a capture whose palm markers are spaced unlike the marker set's by more than the accepted hand
    scales (before any fitting: nearly always the file's length units)."""
    i, j = np.triu_indices(len(offsets), 1)
    model = np.linalg.norm(offsets[i] - offsets[j], axis=-1)
    seen = np.linalg.norm(palm_world[:, i] - palm_world[:, j], axis=-1)
    ratio = float(np.nanmedian(seen / model))
    if not params.marker_scale_min <= ratio <= params.marker_scale_max:
        raise CaptureError(f"the palm markers are {ratio:.3g} times as far apart as the marker set places them "
                           f"({params.marker_scale_min:g}...{params.marker_scale_max:g} accepted): check the "
                           "file's length units and the marker set's offsets (metres)", path=path)


def _frame_index(data, g, path) -> int:
    n = data.n_frames
    if g.time is not None:
        t = float(g.time)
        if t < data.times[0] - 0.5 / data.rate or t > data.times[-1] + 0.5 / data.rate:
            raise CaptureError(f"time {t} s is out of range: the capture spans {data.times[0]:g}..."
                               f"{data.times[-1]:g} s", path=path)
        return int(np.argmin(np.abs(data.times - t)))
    f = int(g.frame)
    if not -n <= f < n:
        raise CaptureError(f"frame {f} is out of range: the capture has {n} frame(s)", path=path)
    return f % n


def _no_grasp_message(tips, Ti, surface, speed, tracked, params) -> str:
    sd = fingertip_distances(tips, Ti, surface, frames=tracked, clip=0.5)
    k = params.grasp_min_fingers
    closest = np.sort(np.nan_to_num(sd, nan=np.inf), axis=1)[:, :k].mean(axis=1)
    f = int(np.argmin(closest))
    v = float(np.nan_to_num(speed[f], nan=np.inf))
    return (f"no grasp frame found: no frame has the hand still (< {params.grasp_still_speed:g} m/s) with "
            f"{k} fingertip markers within {params.grasp_contact_band * 1000:g} mm of the object; the "
            f"fingertips come nearest at frame {f} ({closest[f] * 1000:.0f} mm, hand at {v:.2f} m/s): "
            "check the object's pose and units, or give the grasp's frame")

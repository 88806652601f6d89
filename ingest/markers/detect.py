"""Grasp-frame detection from marker geometry alone (before any fitting).

A recording holds approach, grasp and release. A frame is a grasp candidate when

- the object is tracked and the palm markers are seen,
- the hand is **still** relative to the object: the palm markers' centroid, in the object frame, moves
  slower than ``Params.grasp_still_speed`` (central differences over ±2 frames),
- at least ``Params.grasp_min_fingers`` fingertip markers (markers on a distal segment) are within
  ``Params.grasp_contact_band`` of the object's surface or inside it (a nail marker sits a finger's
  thickness above the pad that touches).

Runs of candidate frames lasting ``Params.grasp_min_duration`` or longer are grasp episodes; each yields one
grasp frame: the one whose ``grasp_min_fingers`` nearest fingertip markers are nearest the surface on
average (the hand closed most firmly). Only those frames (and a short window before each) are fitted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Episode", "detect_grasps", "fingertip_distances", "hand_speed"]


@dataclass(frozen=True)
class Episode:
    """A grasp episode: frames ``start`` .. ``stop - 1``; ``frame`` is its grasp frame."""

    start: int
    stop: int
    frame: int
    n_near: int  # fingertip markers near the surface at the grasp frame
    speed: float  # m/s at the grasp frame


def fingertip_distances(tips_world, T_obj_inv, surface, frames=None, clip: float | None = None) -> np.ndarray:
    """(F, n) signed distances (m) of fingertip markers (F, n, 3) to the object; NaN where not seen or not
    asked for.

    frames : (F,) bool, the frames to measure (default all); clip : distances beyond it are only known to
        be beyond it (``SurfaceQuery.signed_distance(clip=)``: much faster far from the surface)
    """
    loc = np.einsum("fij,fnj->fni", T_obj_inv[:, :3, :3], tips_world) + T_obj_inv[:, None, :3, 3]
    ok = np.all(np.isfinite(loc), axis=-1)
    if frames is not None:
        ok &= np.asarray(frames, bool)[:, None]
    sd = np.full(ok.shape, np.nan)
    if ok.any():
        sd[ok] = surface.signed_distance(loc[ok], clip=clip)
    return sd


def hand_speed(palm_world, T_obj_inv, rate: float) -> np.ndarray:
    """(F,) speed (m/s) of the palm markers' centroid in the object frame (NaN where unknown)."""
    c = np.mean(palm_world, axis=1)  # NaN when any palm marker is missing
    loc = np.einsum("fij,fj->fi", T_obj_inv[:, :3, :3], c) + T_obj_inv[:, :3, 3]
    F = len(loc)
    v = np.full(F, np.nan)
    if F >= 5:
        v[2:-2] = np.linalg.norm(loc[4:] - loc[:-4], axis=1) * rate / 4.0
    return v


def detect_grasps(sd, speed, rate: float, params) -> list:
    """Grasp episodes from fingertip distances ``sd`` (F, n) and hand speed (F,).

    Returns a list of :class:`Episode` in time order (empty when the recording holds no grasp).
    """
    band = params.grasp_contact_band
    k = params.grasp_min_fingers
    near = np.sum(np.nan_to_num(sd, nan=np.inf) <= band, axis=1)
    cand = (near >= k) & (np.nan_to_num(speed, nan=np.inf) <= params.grasp_still_speed)
    min_len = max(1, int(round(params.grasp_min_duration * rate)))
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], cand.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_len:
            continue
        closest = np.sort(np.nan_to_num(sd[a:b], nan=np.inf), axis=1)[:, :k].mean(axis=1)
        f = a + int(np.argmin(closest))
        out.append(Episode(int(a), int(b), f, int(near[f]), float(speed[f])))
    return out

"""Joint-position captures: 21 hand joint centres per frame (ContactPose's layout), fitted to the hand.

Today's grasp datasets publish 3-D joint positions rather than angles (ContactPose: 21 joints in OpenPose
order, in the object's frame). This module reads them (``format = "joints"``, a ``grasplib-joints`` JSON file,
docs/ingest.md) and fits the hand by the same solver as marker captures (:class:`ingest.markers.PointFitter`):
each joint is a point of the hand -- the wrist at the palm frame's origin, CMC / MCP / PIP / DIP / IP at their
segment's origin (the joint centre), the tip at the distal segment's length along its bone.

Layouts: ``openpose21`` (ContactPose): 0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP, DIP, tip;
9-12 middle; 13-16 ring; 17-20 little. ``mano16``: MANO's joints without tips: 0 wrist; 1-3 index MCP, PIP,
DIP; 4-6 middle; 7-9 little; 10-12 ring; 13-15 thumb CMC, MCP, IP (no tip: the DIP and IP flexions then
rest on the posture prior). A joint may be ``null`` in a frame (not seen); the subject's scale is the median
ratio of measured to model bone lengths.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasplib.errors import CaptureError, GrasplibError
from grasplib.geometry import invert_rigid, matrix_to_quat
from grasplib.hand import DIGITS, HandModel
from grasplib.inputs import load_json

from .checks import LENGTH_UNITS, check_keys, frame_series, length_scale, parse_pose
from .markers.fit import PointFitter
from .markers.grasps import first_error, fit_grasp_frame, grasp_from_fit, scaled_hand
from .markers.markerset import HandMarker, marker_hand_definition

log = logging.getLogger(__name__)

__all__ = ["JointCapture", "OPENPOSE21", "MANO16", "LAYOUTS", "layout_markers", "joint_markers",
           "hand_joint_positions", "read_joints_json",
           "write_joints_json", "joint_scale", "joint_capture_grasps"]

FORMAT_NAME = "grasplib-joints"
FORMAT_VERSION = 1
_FINGERS = DIGITS
#: OpenPose hand joint names, in order
OPENPOSE21 = ("wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip") + tuple(
    f"{f}_{j}" for f in _FINGERS[1:] for j in ("mcp", "pip", "dip", "tip"))
#: MANO's 16 joints (no tips), in MANO's order: wrist, index, middle, little, ring, thumb (3 joints each)
MANO16 = ("wrist",) + tuple(f"{f}_{j}" for f in ("index", "middle", "little", "ring") for j in ("mcp", "pip", "dip")) \
    + ("thumb_cmc", "thumb_mcp", "thumb_ip")
LAYOUTS = {"openpose21": OPENPOSE21, "mano16": MANO16}
#: each joint's parent joint (the bones, for the subject's scale)
_PARENT = {"thumb_cmc": "wrist", "thumb_mcp": "thumb_cmc", "thumb_ip": "thumb_mcp", "thumb_tip": "thumb_ip"}
for _f in _FINGERS[1:]:
    _PARENT.update({f"{_f}_mcp": "wrist", f"{_f}_pip": f"{_f}_mcp", f"{_f}_dip": f"{_f}_pip", f"{_f}_tip": f"{_f}_dip"})
_TOP = ("format", "version", "layout", "length_units", "joints_frame", "hand", "capture_system", "subject",
        "date", "frames")
_FRAME = ("time", "joints", "object")


@dataclass(frozen=True)
class JointCapture:
    """path; times (F,) s; joints (F, J, 3) metres in the object frame (NaN = not seen); object (F, 4, 4) or
    None (the object in the capture's world, informational); layout names (J,)."""

    path: str
    times: np.ndarray
    joints: np.ndarray
    names: tuple
    object: np.ndarray | None = None
    layout: str = "openpose21"
    hand: str = "default"
    capture_system: str = ""
    subject: str = ""
    date: str = ""


def joint_markers(hand) -> tuple:
    """The layout's joints as :class:`~ingest.markers.HandMarker` points of ``hand`` (scale 1).

    Joints that do not move relative to the palm (wrist, thumb CMC, the four MCPs) are placed on the palm
    (so that they give the wrist pose directly), the others at their segment's origin, tips at the distal
    segment's length along +y.
    """
    d = hand.definition
    seg = {s["name"]: s for s in d["segments"]}
    root = hand.segment_names[0]
    out = [HandMarker("wrist", root, np.zeros(3))]
    chains = {"thumb": ("thumb_metacarpal", "thumb_proximal", "thumb_distal")}
    for f in _FINGERS[1:]:
        chains[f] = (f"{f}_proximal", f"{f}_middle", f"{f}_distal")
    for f in _FINGERS:
        names = OPENPOSE21[1 + 4 * _FINGERS.index(f):5 + 4 * _FINGERS.index(f)]
        first, second, distal = chains[f]
        out.append(HandMarker(names[0], root, np.asarray(seg[first]["origin"], np.float64)))
        out.append(HandMarker(names[1], second, np.zeros(3)))
        out.append(HandMarker(names[2], distal, np.zeros(3)))
        out.append(HandMarker(names[3], distal, np.array([0.0, float(seg[distal]["length"]), 0.0])))
    return tuple(out)


def layout_markers(hand, names=OPENPOSE21) -> tuple:
    """The markers (:func:`joint_markers`) of a layout's joint ``names``, in its order."""
    by_name = {m.name: m for m in joint_markers(hand)}
    return tuple(by_name[n] for n in names)


def hand_joint_positions(hand, q, wrist=None, layout: str = "openpose21") -> np.ndarray:
    """(..., J, 3) the layout's joint positions of ``hand`` posed by ``q`` (..., 21) and ``wrist``."""
    model = HandModel.from_definition(marker_hand_definition(hand, layout_markers(hand, LAYOUTS[layout])),
                                      source=f"{hand.name} joints")
    return model.sites(q, wrist)[0][..., hand.n_sites:, :]


def joint_scale(joints, hand, names=OPENPOSE21) -> float:
    """The subject's hand scale: median over frames and bones of measured / model bone length (1e-3 steps).

    joints : (F, J, 3) in the layout of joint ``names``
    """
    names = list(names)
    model = hand_joint_positions(hand, np.zeros(hand.n_dof))[[OPENPOSE21.index(n) for n in names]]
    a, b = np.array([(names.index(n), names.index(_PARENT[n])) for n in names if _PARENT.get(n) in names]).T
    L0 = np.linalg.norm(model[a] - model[b], axis=-1)
    L = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
    ratio = L / L0
    ratio = ratio[np.isfinite(ratio)]
    if ratio.size == 0:
        return 1.0
    return round(float(np.median(ratio)), 3)


def read_joints_json(path) -> JointCapture:
    """Read a ``grasplib-joints`` JSON file (docs/ingest.md)."""
    path = str(path)
    E = CaptureError
    doc = load_json(path, "capture file")  # bounded: regular file, depth, duplicate keys (grasplib.inputs)
    check_keys(doc, _TOP, "the capture", path, E, required=("format", "layout", "length_units", "frames"))
    if doc["format"] != FORMAT_NAME:
        raise E(f"format is {doc['format']!r}, expected {FORMAT_NAME!r}", path=path)
    if doc.get("version", FORMAT_VERSION) != FORMAT_VERSION:
        raise E(f"joints format version {doc.get('version')!r} is not supported (this reader: {FORMAT_VERSION})",
                path=path)
    layout = doc["layout"]
    if layout not in LAYOUTS:
        raise E(f"unknown joint layout {layout!r} (one of {', '.join(LAYOUTS)})", path=path)
    names = LAYOUTS[layout]
    lng = length_scale(doc["length_units"], "length_units", path, E)
    jframe = doc.get("joints_frame", "object")
    if jframe not in ("object", "world"):
        raise E(f"joints_frame must be \"object\" or \"world\", got {jframe!r}", path=path)
    frames = doc["frames"]
    if not isinstance(frames, list) or not frames:
        raise E("'frames' must be a non-empty list", path=path)
    J = np.full((len(frames), len(names), 3), np.nan)
    times, objects = [], []
    for i, fr in enumerate(frames):
        where = f"frames[{i}]"
        check_keys(fr, _FRAME, where, path, E, required=("joints",))
        t = fr.get("time", float(i))
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise E(f"{where}.time must be a number of seconds, got {t!r}", path=path)
        times.append(float(t))
        jl = fr["joints"]
        if not isinstance(jl, list) or len(jl) != len(names):
            raise E(f"{where}.joints must list {len(names)} joints ({layout}: {', '.join(names[:3])}, ...), got "
                    f"{len(jl) if isinstance(jl, list) else type(jl).__name__}", path=path)
        for k, p in enumerate(jl):
            if p is None:
                continue
            try:
                v = np.asarray(p, np.float64)
            except (TypeError, ValueError):
                v = None
            if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
                raise E(f"{where}.joints[{k}] ({names[k]}) must be 3 finite numbers or null, got {p!r}", path=path)
            J[i, k] = v * lng
        if "object" in fr:
            objects.append(parse_pose(fr["object"], f"{where}.object", path, E, scale=lng))
    times, obj = frame_series(times, objects, len(frames), path, E)
    if jframe == "world":
        if obj is None:
            raise E("joints_frame = \"world\" needs the object's pose in every frame", path=path)
        Ti = invert_rigid(obj)
        J = np.einsum("fij,fkj->fki", Ti[:, :3, :3], J) + Ti[:, None, :3, 3]
    never = [names[k] for k in range(len(names)) if np.isnan(J[:, k, 0]).all()]
    if len(never) == len(names):
        raise E("no joint is given in any frame", path=path)
    return JointCapture(path=path, times=times, joints=J, names=names, object=obj, layout=layout,
                        hand=str(doc.get("hand", "default")), capture_system=str(doc.get("capture_system", "")),
                        subject=str(doc.get("subject", "")), date=str(doc.get("date", "")))


def write_joints_json(path, joints, *, times=None, object=None, length_units: str = "m", hand: str = "default",
                      capture_system: str = "", subject: str = "", date: str = "", layout: str = "openpose21"
                      ) -> Path:
    """Write joint positions (F, J, 3) metres, object frame (NaN = null), in ``layout``, as ``grasplib-joints``
    JSON."""
    J = np.asarray(joints, np.float64)
    if J.ndim == 2:
        J = J[None]
    n = len(LAYOUTS[layout])
    if J.shape[1:] != (n, 3):
        raise CaptureError(f"joints must be (F, {n}, 3) for layout {layout}, got {J.shape}", path=str(path))
    u = LENGTH_UNITS[length_units]
    t = np.arange(len(J)) / 30.0 if times is None else np.asarray(times, np.float64)
    O = None if object is None else np.broadcast_to(np.asarray(object, np.float64), (len(J), 4, 4))
    frames = []
    for i in range(len(J)):
        fr = {"time": float(t[i]),
              "joints": [None if np.isnan(p).any() else [float(v) for v in p / u] for p in J[i]]}
        if O is not None:
            fr["object"] = {"position": [float(v) for v in O[i, :3, 3] / u],
                            "quaternion": [float(v) for v in matrix_to_quat(O[i, :3, :3])]}
        frames.append(fr)
    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "layout": layout, "length_units": length_units,
           "joints_frame": "object", "hand": hand, "capture_system": capture_system, "subject": subject,
           "date": date, "frames": frames}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc) + "\n", encoding="utf-8")
    return path


def joint_capture_grasps(g, manifest, hand, mesh, surface, object_id, params, where, select_region) -> list:
    """The grasp record of a joint-position capture entry (its ``frame`` / ``time``, default the last)."""
    cap = read_joints_json(g.capture)
    path = cap.path
    if cap.hand != hand.name:
        raise CaptureError(f"the capture is for hand {cap.hand!r}, the manifest uses hand {hand.name!r}", path=path)
    n = len(cap.times)
    if g.time is not None:
        frame = int(np.argmin(np.abs(cap.times - float(g.time))))
    elif g.frame is not None:
        if not -n <= g.frame < n:
            raise CaptureError(f"frame {g.frame} is out of range: the capture has {n} frame(s)", path=path)
        frame = g.frame % n
    else:
        frame = n - 1
    s = joint_scale(cap.joints, hand, cap.names)
    if not params.marker_scale_min < s < params.marker_scale_max:
        raise CaptureError(f"the joints describe a hand {s:.3g} times the model's size ({params.marker_scale_min:g}"
                           f"...{params.marker_scale_max:g} accepted): check length_units", path=path)
    rate = 1.0 / float(np.median(np.diff(cap.times))) if n > 1 else 30.0
    fitter = PointFitter(hand, layout_markers(hand, cap.names), params, scale=s, rate=rate)
    seen = np.isfinite(cap.joints[..., 0])
    window = int(round(params.marker_window * rate))
    errors = []
    try:
        fit = fit_grasp_frame(fitter, cap.joints, seen, frame, window)
        built = grasp_from_fit(fitter, fit, cap.joints[frame], seen[frame], np.eye(4), scaled_hand(hand, s),
                               surface, object_id, g, params, select_region, mesh,
                               capture_system=cap.capture_system or "joints", date=cap.date,
                               notes=[f"joint positions ({cap.layout}, {len(cap.names)} joints)"])
    except GrasplibError as e:
        errors.append(e)
        raise first_error(errors, "frames", path) from None
    return [built]

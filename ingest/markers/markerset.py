"""Marker-set files (TOML): which marker sits on which hand segment or on the object, and where.

Format (``docs/ingest.md``, "Marker captures")::

    [markerset]
    name = "qualisys_pillow"
    calibrate = true        # refine the hand scale and the palm markers' placement from the recording

    [markers.hand_top]      # one table per hand marker
    segment = "palm"        # a segment of the hand model
    offset = [-0.012, 0.07, -0.022]   # metres, in the segment's frame, for the hand at scale 1
    weight = 1.0            # optional (default 1)

    [object]                # the object's rigid marker frame
    markers = ["pillow_right", "pillow_top", "pillow_left"]   # A, B, C
    to_mesh = { position = [0, -0.02, 0.095], quaternion = [0.7071068, 0, 0, 0.7071068] }

    [ignore]
    markers = ["right_elbow"]   # markers in the file that are neither on the hand nor on the object

The object frame of markers A, B, C: x = normalise(B − A), z = normalise((B − A) × (C − A)), y = z × x,
origin (B + C) / 2 (the centre of the rectangle with corner A and sides AB, AC); the mesh frame is
``T_world_mesh = T_world_markers · to_mesh``.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasplib.errors import CaptureError
from grasplib.inputs import limits, load_toml

from ..checks import as_vector, check_keys, parse_pose, suggest

__all__ = ["MarkerSet", "HandMarker", "read_markerset", "markerset_from_dict", "object_marker_frames",
           "marker_hand_definition"]

_TOP = ("markerset", "markers", "object", "ignore")
_HEAD = ("name", "calibrate", "description")
_MARKER = ("segment", "offset", "weight")
_OBJECT = ("markers", "to_mesh")


@dataclass(frozen=True)
class HandMarker:
    """A marker on a hand segment: ``offset`` (3,) metres in the segment's frame at scale 1."""

    name: str
    segment: str
    offset: np.ndarray
    weight: float = 1.0


@dataclass(frozen=True)
class MarkerSet:
    """A parsed marker-set file.

    hand : the hand markers, in file order
    object_markers : (A, B, C) names of the object's frame markers, or () when the object is not tracked
    to_mesh : (4, 4) the mesh frame in the object's marker frame
    ignore : markers of the file used for nothing
    calibrate : refine the hand's scale and the palm markers' rigid placement from the recording
    """

    path: str
    name: str
    hand: tuple
    object_markers: tuple = ()
    to_mesh: np.ndarray | None = None
    ignore: tuple = ()
    calibrate: bool = True

    @property
    def hand_names(self) -> tuple:
        return tuple(m.name for m in self.hand)

    @property
    def used(self) -> tuple:
        return self.hand_names + tuple(self.object_markers)

    def check_against(self, names, path) -> None:
        """Refuse a marker file that lacks a marker of the set or has markers the set does not mention."""
        names = list(names)
        missing = [m for m in self.used if m not in names]
        if missing:
            raise CaptureError(f"marker(s) {', '.join(missing)} of marker set {Path(self.path).name} are not in "
                               f"the file{suggest(missing[0], names)}", path=str(path))
        known = set(self.used) | set(self.ignore)
        extra = [n for n in names if n not in known]
        if extra:
            raise CaptureError(f"marker(s) {', '.join(extra)} are in the file but not in marker set "
                               f"{Path(self.path).name} (put them under [markers.NAME], [object] or [ignore])",
                               path=str(path))


def read_markerset(path, hand) -> MarkerSet:
    """Read and check a marker-set TOML against a hand model (segment names)."""
    path = str(path)
    doc = load_toml(path, "marker-set file")  # bounded (grasplib.inputs)
    return markerset_from_dict(doc, hand, path)


def markerset_from_dict(doc: dict, hand, path: str = "<markerset>") -> MarkerSet:
    E = CaptureError
    check_keys(doc, _TOP, "the marker set", path, E, required=("markers",))
    head = doc.get("markerset", {})
    check_keys(head, _HEAD, "[markerset]", path, E)
    calibrate = head.get("calibrate", True)
    if not isinstance(calibrate, bool):
        raise E(f"[markerset] calibrate must be true or false, got {calibrate!r}", path=path)
    markers = doc["markers"]
    if not isinstance(markers, dict) or not markers:
        raise E("[markers] must hold one [markers.NAME] table per hand marker", path=path)
    hm = []
    for name, m in markers.items():
        where = f"[markers.{name}]"
        check_keys(m, _MARKER, where, path, E, required=("segment", "offset"))
        seg = m["segment"]
        if seg not in hand.segment_names:
            raise E(f"{where}: hand {hand.name!r} has no segment {seg!r}{suggest(seg, hand.segment_names)}",
                    path=path)
        off = as_vector(m["offset"], 3, f"{where} offset", path, E)
        reach = limits().hand_reach  # no marker sits farther from its segment than a hand reaches
        if np.linalg.norm(off) > reach:
            raise E(f"{where}: offset {off.tolist()} is more than {reach:g} m from its segment (Params.hand_reach): "
                    "offsets are in metres", path=path)
        w = m.get("weight", 1.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0:
            raise E(f"{where}: weight must be a positive number, got {w!r}", path=path)
        hm.append(HandMarker(str(name), seg, off, float(w)))
    palm = [m for m in hm if hand.segment_index(m.segment) == 0]
    if len(palm) < 3:
        raise E(f"the wrist pose needs at least 3 markers on the {hand.segment_names[0]!r} segment, the set has "
                f"{len(palm)}", path=path)
    obj_names, to_mesh = (), None
    if "object" in doc:
        o = doc["object"]
        check_keys(o, _OBJECT, "[object]", path, E, required=("markers",))
        om = o["markers"]
        if not isinstance(om, list) or len(om) != 3 or len(set(om)) != 3 or not all(isinstance(x, str) for x in om):
            raise E(f"[object] markers must be three distinct marker names (A, B, C), got {om!r}", path=path)
        clash = [x for x in om if x in markers]
        if clash:
            raise E(f"[object] marker(s) {', '.join(clash)} are also hand markers", path=path)
        obj_names = tuple(om)
        to_mesh = parse_pose(o["to_mesh"], "[object] to_mesh", path, E) if "to_mesh" in o else np.eye(4)
    ign = doc.get("ignore", {})
    check_keys(ign, ("markers",), "[ignore]", path, E)
    ignore = ign.get("markers", [])
    if not isinstance(ignore, list) or not all(isinstance(x, str) for x in ignore):
        raise E(f"[ignore] markers must be a list of names, got {ignore!r}", path=path)
    both = [x for x in ignore if x in markers or x in obj_names]
    if both:
        raise E(f"[ignore] lists marker(s) {', '.join(both)} that the set uses", path=path)
    return MarkerSet(path=str(path), name=str(head.get("name", Path(path).stem)), hand=tuple(hm),
                     object_markers=obj_names, to_mesh=to_mesh, ignore=tuple(ignore), calibrate=calibrate)


def object_marker_frames(A, B, C) -> np.ndarray:
    """(F, 4, 4) rigid frames of three markers (F, 3) each (NaN where a marker is missing).

    x = normalise(B − A), z = normalise((B − A) × (C − A)), y = z × x, origin (B + C) / 2.
    """
    A, B, C = (np.asarray(v, np.float64) for v in (A, B, C))
    ab = B - A
    x = ab / np.linalg.norm(ab, axis=-1, keepdims=True)
    z = np.cross(ab, C - A)
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    T = np.zeros(A.shape[:-1] + (4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = x, y, z
    T[..., :3, 3] = 0.5 * (B + C)
    T[..., 3, 3] = 1.0
    return T


def marker_hand_definition(hand, markers, scale: float = 1.0) -> dict:
    """The hand's definition with its lengths times ``scale`` and the markers appended as extra sites.

    Sites are how :class:`grasplib.hand.HandModel` poses points on segments (and gives their analytic
    Jacobians), so a marker becomes a site named ``marker:<name>`` with its offset; the contact sites keep
    their indices (the markers come after them).
    """
    d = scale_definition(hand.definition, scale)
    for m in markers:
        d["sites"].append({"name": f"marker:{m.name}", "segment": m.segment,
                           "position": [float(v) * scale for v in m.offset], "normal": [0.0, 0.0, -1.0]})
    return d


def scale_definition(definition: dict, scale: float) -> dict:
    """A hand definition with every length (segment origins and lengths, capsules, sites, skin spacing,
    ``hand_length``) multiplied by ``scale``; joint axes, limits and tendons are unchanged."""
    d = copy.deepcopy(definition)
    if scale == 1.0:
        return d
    s = float(scale)
    for seg in d["segments"]:
        if "origin" in seg:
            seg["origin"] = [v * s for v in seg["origin"]]
        if "length" in seg:
            seg["length"] = seg["length"] * s
    for c in d["capsules"]:
        c["a"] = [v * s for v in c["a"]]
        c["b"] = [v * s for v in c["b"]]
        c["radius"] = c["radius"] * s
    for site in d["sites"]:
        site["position"] = [v * s for v in site["position"]]
    if "skin" in d and "spacing" in d["skin"]:
        d["skin"]["spacing"] = d["skin"]["spacing"] * s
    if "hand_length" in d:
        d["hand_length"] = d["hand_length"] * s
    return d

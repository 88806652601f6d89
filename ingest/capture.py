"""Captures: the frames of one recorded (or authored) grasp, and the JSON / CSV formats that hold them.

A :class:`Capture` is what every reader returns (BVH goes through :mod:`ingest.mapping` first): per frame,
the hand's joint angles by DOF name (radians), the wrist pose and optionally the object's pose in the
capture's world frame (metres). Formats are documented in ``docs/ingest.md``; units are never guessed:
``angle_units`` (deg | rad) and ``length_units`` (m | cm | mm) are required.
"""
from __future__ import annotations

import csv
import io
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasplib.capture_json import FORMAT_NAME, FORMAT_VERSION, capture_to_dict, write_capture_json
from grasplib.errors import CaptureError
from grasplib.geometry import quat_to_matrix
from grasplib.inputs import load_json, read_text
from grasplib.library.manifest import atomic_write

from .checks import (
    ANGLE_UNITS,
    LENGTH_UNITS,
    angle_scale,
    check_keys,
    frame_series,
    length_scale,
    parse_pose,
    rigid,
    suggest,
)

log = logging.getLogger(__name__)

_TOP_KEYS = ("format", "version", "hand", "angle_units", "length_units", "capture_system", "subject", "date",
             "frames")
_FRAME_KEYS = ("time", "joints", "wrist", "object")
_POSE_COLS = ("px", "py", "pz", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class Capture:
    """Frames of a capture in SI units.

    Attributes
    ----------
    path : the source file
    times : (F,) float64 seconds
    joints : dict DOF name -> (F,) float64 radians
    wrist : (F, 4, 4) float64, the hand frame in the capture's world frame, metres
    object : (F, 4, 4) float64 or None, the object's frame in the world frame (a rigid-body track)
    hand : name of the hand model the angles are for
    capture_system, subject, date : provenance (free text; date ISO 8601)
    notes : warnings found while reading or mapping (kept with the record as labels)
    residuals : dict capture joint -> (F,) radians not explained by the hand's joint axes (BVH only)
    """

    path: str
    times: np.ndarray
    joints: dict
    wrist: np.ndarray
    object: np.ndarray | None = None
    hand: str = "default"
    capture_system: str = ""
    subject: str = ""
    date: str = ""
    notes: tuple = ()
    residuals: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(len(self.times))

    def frame_index(self, frame: int | None = None, time: float | None = None) -> int:
        """The frame to take the grasp from: by index (negative counts from the end), by time (nearest
        frame, within half a frame interval of the capture's span), or the last frame by default."""
        n = self.n_frames
        if frame is not None and time is not None:
            raise CaptureError("give a frame or a time, not both", path=self.path)
        if time is not None:
            t = float(time)
            dt = float(np.median(np.diff(self.times))) if n > 1 else 0.0
            if not math.isfinite(t) or t < self.times[0] - dt / 2 - 1e-9 or t > self.times[-1] + dt / 2 + 1e-9:
                raise CaptureError(f"time {time} s is out of range: the capture spans "
                                   f"{self.times[0]:g}..{self.times[-1]:g} s", path=self.path)
            return int(np.argmin(np.abs(self.times - t)))
        if frame is None:
            return n - 1
        f = int(frame)
        if not -n <= f < n:
            raise CaptureError(f"frame {frame} is out of range: the capture has {n} frame(s) "
                               f"(0..{n - 1}, or -1 for the last)", path=self.path)
        return f % n

    def joint_vector(self, dof_names, frame: int) -> np.ndarray:
        """(n_dof,) radians in ``dof_names`` order at ``frame``.

        Raises CaptureError naming DOFs the capture gives that the hand lacks, or DOFs it lacks.
        """
        dof_names = list(dof_names)
        unknown = [k for k in self.joints if k not in dof_names]
        if unknown:
            raise CaptureError(f"unknown DOF name(s) {', '.join(map(repr, unknown))} for hand {self.hand!r}"
                               f"{suggest(unknown[0], dof_names)}", path=self.path)
        missing = [k for k in dof_names if k not in self.joints]
        if missing:
            raise CaptureError(f"the capture lacks DOF(s) {', '.join(missing)}", path=self.path)
        return np.array([self.joints[k][frame] for k in dof_names], dtype=np.float64)


def _number(v, where: str, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CaptureError(f"{where} must be a number, got {v!r}", path=path)
    v = float(v)
    if not math.isfinite(v):
        raise CaptureError(f"{where} is NaN or infinite", path=path)
    return v


def read_capture_json(path) -> Capture:
    """Read a ``grasplib-capture`` JSON file (see docs/ingest.md)."""
    path = str(path)
    doc = load_json(path, "capture file")
    return capture_from_dict(doc, path)


def capture_from_dict(doc: dict, path: str = "<capture>") -> Capture:
    """A :class:`Capture` from the decoded JSON document."""
    check_keys(doc, _TOP_KEYS, "the capture", path, CaptureError,
               required=("format", "angle_units", "length_units", "frames"))
    if doc["format"] != FORMAT_NAME:
        raise CaptureError(f"format is {doc['format']!r}, expected {FORMAT_NAME!r}", path=path)
    version = doc.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise CaptureError(f"capture format version {version!r} is not supported (this reader: "
                           f"{FORMAT_VERSION})", path=path)
    ang = angle_scale(doc["angle_units"], "angle_units", path, CaptureError)
    lng = length_scale(doc["length_units"], "length_units", path, CaptureError)
    frames = doc["frames"]
    if not isinstance(frames, list) or not frames:
        raise CaptureError("'frames' must be a non-empty list", path=path)
    names: list | None = None
    times, wrists, objects, values = [], [], [], []
    for i, fr in enumerate(frames):
        where = f"frames[{i}]"
        check_keys(fr, _FRAME_KEYS, where, path, CaptureError, required=("joints", "wrist"))
        times.append(_number(fr.get("time", float(i)), f"{where}.time", path))
        joints = fr["joints"]
        if not isinstance(joints, dict) or not joints:
            raise CaptureError(f"{where}.joints must be a non-empty table of DOF name -> angle", path=path)
        if names is None:
            names = list(joints)
        elif set(joints) != set(names):
            diff = sorted(set(joints) ^ set(names))
            raise CaptureError(f"{where}.joints names differ from frames[0]: {', '.join(diff)}", path=path)
        values.append([_number(joints[k], f"{where}.joints.{k}", path) for k in names])
        wrists.append(parse_pose(fr["wrist"], f"{where}.wrist", path, CaptureError, scale=lng))
        if "object" in fr:
            objects.append(parse_pose(fr["object"], f"{where}.object", path, CaptureError, scale=lng))
    times, obj = frame_series(times, objects, len(frames), path, CaptureError)
    vals = np.array(values) * ang
    return Capture(path=path, times=times, joints={k: vals[:, j] for j, k in enumerate(names)},
                   wrist=np.stack(wrists), object=obj,
                   hand=str(doc.get("hand", "default")), capture_system=str(doc.get("capture_system", "")),
                   subject=str(doc.get("subject", "")), date=str(doc.get("date", "")))


def read_capture_csv(path, angle_units: str | None = None, length_units: str | None = None) -> Capture:
    """Read a capture CSV (see docs/ingest.md).

    Leading ``# key = value`` comment lines give ``angle_units``, ``length_units``, ``hand``,
    ``capture_system``, ``subject``, ``date``; explicit arguments (from a manifest) override them. Units
    are required from one place or the other.
    """
    path = str(path)
    text = read_text(path, "capture file")  # bounded; a UTF-8 BOM is dropped
    meta: dict = {}
    lines = text.splitlines()
    first = 0
    for first, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if not s.startswith("#"):
            break
        body = s.lstrip("#").strip()
        if "=" in body or ":" in body:
            key, _, value = body.partition("=") if "=" in body else body.partition(":")
            key = key.strip()
            check_keys({key: 0}, _TOP_KEYS[2:8], f"line {first + 1} (header comment)", path, CaptureError)
            meta[key] = value.strip().strip('"')
    else:
        first = len(lines)
    if angle_units is not None:
        meta["angle_units"] = angle_units
    if length_units is not None:
        meta["length_units"] = length_units
    ang = angle_scale(meta.get("angle_units"), "angle_units (a '# angle_units = deg' header line or the "
                      "manifest's angle_units)", path, CaptureError)
    lng = length_scale(meta.get("length_units"), "length_units (a '# length_units = m' header line or the "
                       "manifest's length_units)", path, CaptureError)
    rows = list(csv.reader(io.StringIO("\n".join(lines[first:]))))
    rows = [(first + i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if not rows:
        raise CaptureError("the CSV has no header row", path=path)
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    need = ["time"] + [f"wrist_{c}" for c in _POSE_COLS]
    missing = [c for c in need if c not in header]
    if missing:
        raise CaptureError(f"line {header_line}: missing column(s) {', '.join(missing)}", path=path)
    obj_cols = [f"object_{c}" for c in _POSE_COLS]
    has_obj = [c in header for c in obj_cols]
    if any(has_obj) and not all(has_obj):
        raise CaptureError(f"line {header_line}: object columns must be all of {', '.join(obj_cols)} or none",
                           path=path)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise CaptureError(f"line {header_line}: repeated column(s) {', '.join(dup)}", path=path)
    if len(rows) < 2:
        raise CaptureError("the CSV has no data rows", path=path)
    data = np.empty((len(rows) - 1, len(header)))
    for r, (ln, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise CaptureError(f"line {ln}: {len(row)} values for {len(header)} columns", path=path)
        for c, v in enumerate(row):
            try:
                x = float(v)
            except ValueError:
                raise CaptureError(f"line {ln}: non-numeric value {v.strip()!r} in column {header[c]!r}",
                                   path=path) from None
            if not math.isfinite(x):
                raise CaptureError(f"line {ln}: NaN or infinite value in column {header[c]!r}", path=path)
            data[r, c] = x
    col = {h: data[:, i] for i, h in enumerate(header)}

    def poses(prefix):
        p = np.stack([col[f"{prefix}_p{a}"] for a in "xyz"], 1) * lng
        q = np.stack([col[f"{prefix}_q{a}"] for a in "wxyz"], 1)
        norms = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(np.abs(norms - 1) > 1e-3)
        if len(bad):
            raise CaptureError(f"line {rows[1 + bad[0]][0]}: {prefix} quaternion [w, x, y, z] is not unit "
                               f"length (norm {norms[bad[0]]:.4g})", path=path)
        return rigid(quat_to_matrix(q), p)

    times = col["time"]
    if np.any(np.diff(times) <= 0):
        raise CaptureError("frame times (column 'time') must increase", path=path)
    dofs = [h for h in header if h not in need and h not in obj_cols]
    if not dofs:
        raise CaptureError(f"line {header_line}: no joint-angle columns", path=path)
    return Capture(path=path, times=times, joints={k: col[k] * ang for k in dofs}, wrist=poses("wrist"),
                   object=poses("object") if all(has_obj) else None, hand=meta.get("hand", "default"),
                   capture_system=meta.get("capture_system", ""), subject=meta.get("subject", ""),
                   date=meta.get("date", ""))


def write_capture_csv(path, joint_angles, dof_names, wrist, *, times=None, object=None,
                      angle_units: str = "deg", length_units: str = "m", hand: str = "default",
                      capture_system: str = "", subject: str = "", date: str = "") -> Path:
    """Write a capture CSV (the same arguments as :func:`capture_to_dict`), atomically: a temporary file in the
    same folder, fsynced, then renamed over ``path``, so an interrupted write leaves the old file intact."""
    doc = capture_to_dict(joint_angles, dof_names, wrist, times=times, object=object, angle_units=angle_units,
                          length_units=length_units, hand=hand, capture_system=capture_system,
                          subject=subject, date=date)
    header = ["time"] + [f"wrist_{c}" for c in _POSE_COLS]
    has_obj = "object" in doc["frames"][0]
    if has_obj:
        header += [f"object_{c}" for c in _POSE_COLS]
    header += list(dof_names)
    out = io.StringIO()
    for k in ("angle_units", "length_units", "hand", "capture_system", "subject", "date"):
        out.write(f"# {k} = {doc[k]}\n")
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for fr in doc["frames"]:
        row = [fr["time"]] + fr["wrist"]["position"] + fr["wrist"]["quaternion"]
        if has_obj:
            row += fr["object"]["position"] + fr["object"]["quaternion"]
        row += [fr["joints"][k] for k in dof_names]
        w.writerow([repr(float(v)) for v in row])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, out.getvalue().encode("utf-8"), error=CaptureError)
    return path


__all__ = ["Capture", "read_capture_json", "read_capture_csv", "write_capture_json", "write_capture_csv",
           "capture_to_dict", "capture_from_dict", "FORMAT_NAME", "ANGLE_UNITS", "LENGTH_UNITS"]

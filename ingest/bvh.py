"""Biovision Hierarchy (BVH) motion files: a strict reader, forward kinematics, and a writer.

A BVH file has a ``HIERARCHY`` (joints with an ``OFFSET`` from their parent, ``CHANNELS`` in any order of
``Xposition Yposition Zposition Xrotation Yrotation Zrotation``, ``End Site`` leaves) and a ``MOTION``
block (``Frames: n``, ``Frame Time: dt``, then one row of channel values per frame).

Conventions (as BVH means them)
-------------------------------
- Rotations are in **degrees**; a joint's local rotation is the product of its rotation channels *in the
  order they are listed*, i.e. intrinsic Euler angles: ``Zrotation Xrotation Yrotation`` means
  ``R = Rz(a) @ Rx(b) @ Ry(c)`` acting on column vectors.
- A joint's local transform is ``Trans(OFFSET + position channels) @ R`` relative to its parent;
  a joint's global transform is its parent's global transform times its local transform.
- In the rest pose (all channels zero) every joint frame is parallel to the root's: BVH offsets carry
  no rotation.
- Lengths are in whatever unit the file was written in (often cm, sometimes m or inches): BVH does not
  say, so the caller (the mapping file) must.

Errors raise :class:`~grasplib.errors.CaptureError` naming the file and line.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasplib.errors import CaptureError
from grasplib.inputs import check_depth, read_text

log = logging.getLogger(__name__)

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True)
class BvhJoint:
    """One joint of a BVH hierarchy.

    Attributes
    ----------
    name : joint name (End Sites are named ``<parent>_End``)
    parent : index of the parent joint, -1 for a root
    offset : (3,) float64, offset from the parent, file length units
    channels : channel names in file order (empty for End Sites)
    channel_start : column of the joint's first channel in the motion rows
    end_site : True for an ``End Site`` leaf
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple
    channel_start: int
    end_site: bool = False


@dataclass(frozen=True)
class Bvh:
    """A parsed BVH file.

    Attributes
    ----------
    path : the file it came from
    joints : list of :class:`BvhJoint` in file order (parents before children)
    frame_time : seconds per frame
    motion : (F, C) float64 channel values (degrees for rotations, file units for positions)
    """

    path: str
    joints: list
    frame_time: float
    motion: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def joint_names(self) -> list:
        return [j.name for j in self.joints]

    @property
    def times(self) -> np.ndarray:
        """(F,) frame times in seconds, starting at 0."""
        return np.arange(self.n_frames) * self.frame_time

    def joint_index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise CaptureError(f"no joint named {name!r} (joints: {', '.join(self.joint_names)})", path=self.path)

    def descendants(self, index: int) -> list:
        """Indices of every joint below ``index`` (not including it), in file order."""
        below = {index}
        out = []
        for i, j in enumerate(self.joints):
            if j.parent in below:
                below.add(i)
                out.append(i)
        return out

    def local_rotations(self, frames=None) -> np.ndarray:
        """(F, J, 3, 3) local rotation of every joint (identity for joints without rotation channels)."""
        motion = self.motion if frames is None else self.motion[np.atleast_1d(frames)]
        n = motion.shape[0]
        out = np.broadcast_to(np.eye(3), (n, len(self.joints), 3, 3)).copy()
        for ji, j in enumerate(self.joints):
            rot = [(c[0], j.channel_start + k) for k, c in enumerate(j.channels) if c.endswith("rotation")]
            if rot:
                R = np.broadcast_to(np.eye(3), (n, 3, 3))
                for axis, col in rot:
                    R = R @ axis_rotation(_AXIS[axis], np.deg2rad(motion[:, col]))
                out[:, ji] = R
        return out

    def local_translations(self, frames=None) -> np.ndarray:
        """(F, J, 3) local translation (offset + position channels), file length units."""
        motion = self.motion if frames is None else self.motion[np.atleast_1d(frames)]
        n = motion.shape[0]
        out = np.broadcast_to(np.stack([j.offset for j in self.joints]), (n, len(self.joints), 3)).copy()
        for ji, j in enumerate(self.joints):
            for k, c in enumerate(j.channels):
                if c.endswith("position"):
                    out[:, ji, _AXIS[c[0]]] += motion[:, j.channel_start + k]
        return out

    def global_transforms(self, frames=None) -> np.ndarray:
        """(F, J, 4, 4) every joint's frame in the capture's world frame (file length units)."""
        R = self.local_rotations(frames)
        t = self.local_translations(frames)
        n, J = R.shape[:2]
        local = np.broadcast_to(np.eye(4), (n, J, 4, 4)).copy()
        local[:, :, :3, :3] = R
        local[:, :, :3, 3] = t
        out = np.empty_like(local)
        # parents precede children in a BVH file, so one pass in file order suffices (loop over joints, not
        # frames: frames are vectorised)
        for ji, j in enumerate(self.joints):
            out[:, ji] = local[:, ji] if j.parent < 0 else out[:, j.parent] @ local[:, ji]
        return out


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by ``angle`` (n,) radians about coordinate axis 0, 1 or 2."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its 1-based line number."""

    def __init__(self, lines, path):
        self.items = []
        self.path = path
        for ln, line in enumerate(lines, start=1):
            for tok in line.split():
                self.items.append((tok, ln))
        self.pos = 0
        self.last_line = len(lines)

    def next(self, what: str):
        if self.pos >= len(self.items):
            raise CaptureError(f"line {self.last_line}: file ends early (truncated?) while reading {what}",
                               path=self.path)
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str, what: str):
        tok, ln = self.next(what)
        if tok != word:
            raise CaptureError(f"line {ln}: expected {word!r} in {what}, found {tok!r}", path=self.path)
        return ln

    def number(self, what: str, integer=False):
        tok, ln = self.next(what)
        try:
            v = int(tok) if integer else float(tok)
        except ValueError:
            raise CaptureError(f"line {ln}: non-numeric value {tok!r} in {what}", path=self.path) from None
        if not math.isfinite(v):
            raise CaptureError(f"line {ln}: non-finite value {tok!r} in {what}", path=self.path)
        return v, ln


def read_bvh(path) -> Bvh:
    """Read a BVH file.

    Raises
    ------
    CaptureError
        naming the file and line: missing file, truncated file, unknown keyword, bad channel name or count,
        non-numeric or non-finite values, wrong number of values in a motion row, missing frames.
    """
    path = Path(path)
    text = read_text(path, "capture file")  # bounded; regular files only
    return parse_bvh(text, str(path))


def parse_bvh(text: str, path: str = "<string>") -> Bvh:
    """Parse BVH text (see :func:`read_bvh`)."""
    lines = text.splitlines()
    motion_line = None
    for i, line in enumerate(lines):
        if line.strip() == "MOTION":
            motion_line = i
            break
    head = lines if motion_line is None else lines[:motion_line]
    check_depth("\n".join(head), "the BVH hierarchy", path, "{", "}")  # no RecursionError on deep nesting
    toks = _Tokens(head, path)
    if not toks.items:
        raise CaptureError("line 1: empty file, expected 'HIERARCHY'", path=path)
    toks.expect("HIERARCHY", "the file header")
    joints: list = []
    n_channels = 0
    while toks.pos < len(toks.items):
        tok, ln = toks.next("the hierarchy")
        if tok != "ROOT":
            raise CaptureError(f"line {ln}: unknown keyword {tok!r} in the hierarchy (expected ROOT or MOTION)",
                               path=path)
        n_channels = _parse_joint(toks, joints, -1, n_channels, path)
    if not joints:
        raise CaptureError("no ROOT joint in the hierarchy", path=path)
    if motion_line is None:
        raise CaptureError(f"line {len(lines)}: file ends early (truncated?): no MOTION section", path=path)
    names = [j.name for j in joints]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise CaptureError(f"duplicate joint name(s): {', '.join(dup)}", path=path)
    motion, frame_time = _parse_motion(lines, motion_line + 1, n_channels, path)
    log.debug("%s: %d joints, %d channels, %d frames", path, len(joints), n_channels, len(motion))
    return Bvh(path=path, joints=joints, frame_time=frame_time, motion=motion)


def _parse_joint(toks: _Tokens, joints: list, parent: int, n_channels: int, path: str) -> int:
    name, ln = toks.next("a joint name")
    if name == "{":
        raise CaptureError(f"line {ln}: joint without a name", path=path)
    toks.expect("{", f"joint {name!r}")
    offset = None
    channels: tuple = ()
    me = len(joints)
    joints.append(None)  # placeholder keeps file order: parent before children
    start = n_channels
    while True:
        tok, ln = toks.next(f"joint {name!r}")
        if tok == "OFFSET":
            offset = np.array([toks.number(f"the OFFSET of {name!r}")[0] for _ in range(3)])
        elif tok == "CHANNELS":
            if len(joints) > me + 1:
                raise CaptureError(f"line {ln}: CHANNELS of joint {name!r} come after its children", path=path)
            k, kln = toks.number(f"the CHANNELS of {name!r}", integer=True)
            if not 0 <= k <= 6:
                raise CaptureError(f"line {kln}: joint {name!r} declares {k} channels (0 to 6 allowed)",
                                   path=path)
            chans = []
            for _ in range(k):
                c, cln = toks.next(f"the CHANNELS of {name!r}")
                if c not in CHANNEL_NAMES:
                    raise CaptureError(f"line {cln}: unknown channel {c!r} of joint {name!r} "
                                       f"(expected one of {', '.join(CHANNEL_NAMES)})", path=path)
                if c in chans:
                    raise CaptureError(f"line {cln}: channel {c!r} repeated in joint {name!r}", path=path)
                chans.append(c)
            channels = tuple(chans)
            n_channels += k
        elif tok == "JOINT":
            if offset is None:
                raise CaptureError(f"line {ln}: joint {name!r} has no OFFSET before its children", path=path)
            joints[me] = BvhJoint(name, parent, offset, channels, start)
            n_channels = _parse_joint(toks, joints, me, n_channels, path)
        elif tok == "End":
            toks.expect("Site", f"the End Site of {name!r}")
            toks.expect("{", f"the End Site of {name!r}")
            toks.expect("OFFSET", f"the End Site of {name!r}")
            eoff = np.array([toks.number(f"the End Site OFFSET of {name!r}")[0] for _ in range(3)])
            toks.expect("}", f"the End Site of {name!r}")
            joints[me] = joints[me] or BvhJoint(name, parent, offset, channels, start)
            joints.append(BvhJoint(f"{name}_End", me, eoff, (), n_channels, end_site=True))
        elif tok == "}":
            if offset is None:
                raise CaptureError(f"line {ln}: joint {name!r} has no OFFSET", path=path)
            joints[me] = BvhJoint(name, parent, offset, channels, start)
            return n_channels
        else:
            raise CaptureError(f"line {ln}: unknown keyword {tok!r} in joint {name!r} "
                               "(expected OFFSET, CHANNELS, JOINT, End Site or '}')", path=path)


def _parse_motion(lines, first: int, n_channels: int, path: str):
    i = first

    def header(prefix: str):
        nonlocal i
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise CaptureError(f"line {i}: file ends early (truncated?): expected '{prefix}'", path=path)
        line = lines[i].strip()
        if not line.startswith(prefix):
            raise CaptureError(f"line {i + 1}: expected '{prefix}', found {line[:40]!r}", path=path)
        value = line[len(prefix):].strip()
        i += 1
        return value, i

    value, ln = header("Frames:")
    try:
        n_frames = int(value)
    except ValueError:
        raise CaptureError(f"line {ln}: non-numeric frame count {value!r}", path=path) from None
    if n_frames < 1:
        raise CaptureError(f"line {ln}: the file declares {n_frames} frames (need at least 1)", path=path)
    value, ln = header("Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        raise CaptureError(f"line {ln}: non-numeric frame time {value!r}", path=path) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise CaptureError(f"line {ln}: frame time must be positive, got {value!r}", path=path)
    rows = []
    for k in range(i, len(lines)):
        parts = lines[k].split()
        if not parts:
            continue
        if len(rows) == n_frames:
            raise CaptureError(f"line {k + 1}: more motion rows than the {n_frames} frames declared", path=path)
        if len(parts) != n_channels:
            raise CaptureError(f"line {k + 1}: motion row has {len(parts)} values, the hierarchy declares "
                               f"{n_channels} channels", path=path)
        try:
            row = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise CaptureError(f"line {k + 1}: non-numeric value {bad!r} in a motion row", path=path) from None
        if not all(math.isfinite(v) for v in row):
            raise CaptureError(f"line {k + 1}: NaN or infinite value in a motion row", path=path)
        rows.append(row)
    if len(rows) < n_frames:
        raise CaptureError(f"line {len(lines)}: file ends early (truncated?): {len(rows)} motion rows, "
                           f"{n_frames} frames declared", path=path)
    motion = np.array(rows, dtype=np.float64).reshape(n_frames, n_channels)
    return motion, frame_time


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def format_bvh(joints: list, motion: np.ndarray, frame_time: float = 1 / 30) -> str:
    """BVH text for a hierarchy and its motion (the inverse of :func:`parse_bvh`).

    Parameters
    ----------
    joints : list of :class:`BvhJoint` (End Sites included, ``end_site=True``), parents before children;
        ``channel_start`` is ignored and recomputed in file order
    motion : (F, C) channel values in the order the joints and their channels are written
    """
    motion = np.atleast_2d(np.asarray(motion, np.float64))
    children: dict = {}
    for i, j in enumerate(joints):
        children.setdefault(j.parent, []).append(i)
    out = ["HIERARCHY"]

    def emit(i: int, depth: int):
        j = joints[i]
        pad = "  " * depth
        off = " ".join(f"{v:.9g}" for v in j.offset)
        if j.end_site:
            out.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {off}", f"{pad}}}"])
            return
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET {off}")
        if j.channels or j.parent < 0:
            out.append(f"{pad}  CHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
        for c in children.get(i, []):
            emit(c, depth + 1)
        out.append(f"{pad}}}")

    for r in children.get(-1, []):
        emit(r, 0)
    out.append("MOTION")
    out.append(f"Frames: {len(motion)}")
    out.append(f"Frame Time: {frame_time:.9g}")
    out.extend(" ".join(f"{v:.10g}" for v in row) for row in motion)
    return "\n".join(out) + "\n"

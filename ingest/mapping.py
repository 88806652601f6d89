"""Mapping files: how a BVH skeleton's joints drive the hand model's DOFs.

A BVH joint rotates in 3-D; a hand joint has one or two DOFs about fixed axes. :func:`apply_mapping`
projects each mapped joint's local rotation onto its DOF axes and reports what the axes cannot explain (the
*residual* rotation angle per joint and frame). The format (TOML) is documented in ``docs/ingest.md``::

    [capture]
    length_units = "cm"          # required: BVH does not say
    wrist = "RightHand"          # the joint whose frame is the hand's
    object = "Prop"              # optional: a joint tracking the object's rigid body
    residual_warning = 10.0      # degrees; larger residuals are reported (default 10)

    [world]                      # optional: the capture's world frame in grasplib's (e.g. Y-up -> Z-up)
    quaternion = [0.7071068, 0.7071068, 0, 0]

    [wrist_offset]               # optional: grasplib's hand frame in the wrist joint's frame
    quaternion = [1, 0, 0, 0]
    position = [0, 0, 0]         # length_units

    [joints.RightHandIndex1]
    dofs = ["index_mcp_flex", "index_mcp_add"]   # outer (nearer the parent) first
    axes = [[1, 0, 0], [0, 0, 1]]                # in the joint's rest frame; default: the hand file's axes
    signs = [1, -1]                              # optional
    zero = [0, 0]                                # optional, degrees added after the sign

    [ignore]
    joints = ["RightHandIndex4"]                 # hand joints that drive nothing

Decomposition (per frame, vectorised)
-------------------------------------
- one DOF about ``a``: the swing-twist twist angle of the rotation about ``a``; residual = the swing angle.
- two DOFs ``R ~ R(a, alpha) R(b, beta)``: ``alpha`` turns ``b`` onto ``R b`` about ``a`` (the angle between
  their projections on the plane normal to ``a``), then ``beta`` is the twist of ``R(a, alpha)^T R`` about
  ``b``; residual = the angle of ``(R(a, alpha) R(b, beta))^T R``. Exact (residual 0) whenever the rotation
  is representable; the axes need not be orthogonal, only not parallel.

The capture's rest pose (all channels zero) is taken as the hand's zero pose; ``zero`` shifts a DOF when it
is not.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from grasplib.errors import CaptureError
from grasplib.geometry import axis_angle_matrix, matrix_to_quat, rotation_angle
from grasplib.inputs import load_toml
from grasplib.params import DEFAULT

from .bvh import Bvh
from .capture import Capture
from .checks import LENGTH_UNITS, as_vector, check_keys, length_scale, parse_pose, suggest

log = logging.getLogger(__name__)

#: default residual rotation (degrees) above which a joint's mapping is reported (Params.mapping_residual_warning)
RESIDUAL_WARNING_DEG = math.degrees(DEFAULT.mapping_residual_warning)

_TOP = ("capture", "world", "wrist_offset", "joints", "ignore", "defaults")
_CAPTURE = ("length_units", "wrist", "object", "residual_warning", "hand", "capture_system", "subject")
_JOINT = ("dofs", "axes", "signs", "zero")


@dataclass(frozen=True)
class JointMap:
    """How one capture joint drives 1 or 2 hand DOFs.

    axes : (k, 3) unit axes in the joint's rest frame, or None = take them from the hand model
    signs, zero : (k,) sign flips and offsets (radians) applied as ``sign * angle + zero``
    """

    joint: str
    dofs: tuple
    axes: np.ndarray | None
    signs: np.ndarray
    zero: np.ndarray


@dataclass(frozen=True)
class Mapping:
    """A parsed mapping file (lengths already as a scale to metres)."""

    path: str
    length_units: str
    wrist: str
    object: str | None
    world: np.ndarray  # (4, 4) capture world -> grasplib world, metres
    wrist_offset: np.ndarray  # (4, 4) hand frame in the wrist joint frame, metres
    joints: dict  # joint name -> JointMap
    ignore: tuple = ()
    defaults: dict = field(default_factory=dict)  # DOF name -> radians for DOFs no joint drives
    residual_warning: float = math.radians(RESIDUAL_WARNING_DEG)
    hand: str = "default"
    capture_system: str = "bvh"
    subject: str = ""

    @property
    def scale(self) -> float:
        return LENGTH_UNITS[self.length_units]


def read_mapping(path) -> Mapping:
    """Read and check a mapping file (TOML). Raises CaptureError naming the file and the key."""
    path = str(path)
    doc = load_toml(path, "mapping file")
    return mapping_from_dict(doc, path)


def mapping_from_dict(doc: dict, path: str = "<mapping>") -> Mapping:
    """A :class:`Mapping` from the decoded TOML document."""
    E = CaptureError
    check_keys(doc, _TOP, "the mapping file", path, E, required=("capture", "joints"))
    cap = doc["capture"]
    check_keys(cap, _CAPTURE, "[capture]", path, E, required=("length_units", "wrist"))
    scale = length_scale(cap["length_units"], "[capture] length_units", path, E)
    world = np.eye(4)
    if "world" in doc:
        world = parse_pose(doc["world"], "[world]", path, E, position_required=False)
    offset = np.eye(4)
    if "wrist_offset" in doc:
        offset = parse_pose(doc["wrist_offset"], "[wrist_offset]", path, E, scale=scale,
                            position_required=False)
    joints = {}
    if not isinstance(doc["joints"], dict) or not doc["joints"]:
        raise E("[joints] must map at least one capture joint", path=path)
    for name, spec in doc["joints"].items():
        where = f"[joints.{name}]"
        check_keys(spec, _JOINT, where, path, E, required=("dofs",))
        dofs = spec["dofs"]
        if isinstance(dofs, str):
            dofs = [dofs]
        if not isinstance(dofs, list) or not 1 <= len(dofs) <= 2 or not all(isinstance(d, str) for d in dofs):
            raise E(f"{where} dofs must be one or two DOF names, got {spec['dofs']!r}", path=path)
        k = len(dofs)
        axes = None
        if "axes" in spec:
            axes = np.stack([as_vector(a, 3, f"{where} axes[{i}]", path, E)
                             for i, a in enumerate(_list(spec["axes"], k, f"{where} axes", path))])
            norms = np.linalg.norm(axes, axis=1)
            if np.any(norms < 1e-9):
                raise E(f"{where} axes must be non-zero", path=path)
            axes = axes / norms[:, None]
            if k == 2 and abs(float(axes[0] @ axes[1])) > 0.99:
                raise E(f"{where} the two axes are (nearly) parallel", path=path)
        signs = np.ones(k)
        if "signs" in spec:
            signs = as_vector(_list(spec["signs"], k, f"{where} signs", path), k, f"{where} signs", path, E)
            if not np.all(np.isin(signs, (-1.0, 1.0))):
                raise E(f"{where} signs must be 1 or -1, got {spec['signs']!r}", path=path)
        zero = np.zeros(k)
        if "zero" in spec:
            zero = np.deg2rad(as_vector(_list(spec["zero"], k, f"{where} zero", path), k, f"{where} zero",
                                        path, E))
        joints[name] = JointMap(name, tuple(dofs), axes, signs, zero)
    seen: dict = {}
    for jm in joints.values():
        for d in jm.dofs:
            if d in seen:
                raise E(f"DOF {d!r} is driven by two joints: {seen[d]} and {jm.joint}", path=path)
            seen[d] = jm.joint
    ignore = ()
    if "ignore" in doc:
        check_keys(doc["ignore"], ("joints",), "[ignore]", path, E)
        ignore = tuple(doc["ignore"].get("joints", ()))
        both = sorted(set(ignore) & set(joints))
        if both:
            raise E(f"joint(s) both mapped and ignored: {', '.join(both)}", path=path)
    defaults = {}
    if "defaults" in doc:
        for d, v in doc["defaults"].items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise E(f"[defaults] {d} must be a number of degrees, got {v!r}", path=path)
            defaults[d] = math.radians(v)
    rw = cap.get("residual_warning", RESIDUAL_WARNING_DEG)
    if isinstance(rw, bool) or not isinstance(rw, (int, float)) or not rw > 0:
        raise E(f"[capture] residual_warning must be a positive number of degrees, got {rw!r}", path=path)
    return Mapping(path=path, length_units=cap["length_units"], wrist=cap["wrist"], object=cap.get("object"),
                   world=world, wrist_offset=offset, joints=joints, ignore=ignore, defaults=defaults,
                   residual_warning=math.radians(rw), hand=str(cap.get("hand", "default")),
                   capture_system=str(cap.get("capture_system", "bvh")), subject=str(cap.get("subject", "")))


def _list(v, k: int, where: str, path: str):
    if k == 1 and not isinstance(v, list):
        return [v]
    if k == 1 and isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v) \
            and "axes" in where:
        return [v]  # one axis may be written without the outer list
    if not isinstance(v, list) or len(v) != k:
        raise CaptureError(f"{where} must have one entry per DOF ({k}), got {v!r}", path=path)
    return v


# --- rotation decomposition -------------------------------------------------------------------------------

def twist_angle(R: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(n,) swing-twist twist angle in (-pi, pi] of rotations (n, 3, 3) about the unit ``axis``."""
    q = matrix_to_quat(R)  # w >= 0
    return (2 * np.arctan2(q[..., 1:] @ axis, q[..., 0]) + math.pi) % (2 * math.pi) - math.pi


def decompose(R: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project rotations onto one or two joint axes.

    Parameters
    ----------
    R : (n, 3, 3) rotations
    axes : (k, 3) unit axes, k = 1 or 2 (outer first: ``R ~ R(a0, t0) R(a1, t1)``)

    Returns
    -------
    angles : (n, k) radians
    residual : (n,) radians, the angle of the rotation the axes leave unexplained
    """
    R = np.asarray(R, np.float64)
    if len(axes) == 1:
        t = twist_angle(R, axes[0])
        res = rotation_angle(np.swapaxes(axis_angle_matrix(axes[0], t), -1, -2) @ R)
        return t[:, None], res
    a, b = axes
    Rb = R @ b
    bp = b - (b @ a) * a
    cp = Rb - (Rb @ a)[:, None] * a
    alpha = np.arctan2(np.cross(bp, cp) @ a, cp @ bp)
    R1 = axis_angle_matrix(a, alpha)
    M = np.swapaxes(R1, -1, -2) @ R
    beta = twist_angle(M, b)
    res = rotation_angle(np.swapaxes(R1 @ axis_angle_matrix(b, beta), -1, -2) @ R)
    return np.stack([alpha, beta], 1), res


def compose(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations ``R(a0, t0) R(a1, t1)`` of angles (n, k) about axes (k, 3): :func:`decompose`'s
    inverse for representable rotations."""
    angles = np.atleast_2d(np.asarray(angles, np.float64))
    R = np.broadcast_to(np.eye(3), (len(angles), 3, 3))
    for i, a in enumerate(axes):
        R = R @ axis_angle_matrix(a, angles[:, i])
    return R


# --- applying a mapping -----------------------------------------------------------------------------------

def apply_mapping(bvh: Bvh, mapping: Mapping, dof_names=None, hand_axes=None) -> Capture:
    """Turn a BVH capture into a :class:`Capture` of hand DOF angles and poses in grasplib's world frame.

    Parameters
    ----------
    bvh : the parsed file
    mapping : the parsed mapping
    dof_names : the hand's DOF names; when given, unknown DOF names are refused and DOFs no joint drives
        take ``[defaults]`` (else 0, with a note)
    hand_axes : mapping dof name -> (3,) unit axis in the joint's rest frame *in hand-frame coordinates*,
        used for joints whose ``axes`` the mapping omits (rotated into the capture by ``wrist_offset``)

    Raises
    ------
    CaptureError naming the mapping or BVH file: unknown joints (in the capture without a mapping, or in
    the mapping without a joint in the capture), unknown DOF names, missing axes.
    """
    mp = mapping.path
    names = bvh.joint_names
    for role, jn in (("wrist", mapping.wrist), ("object", mapping.object)):
        if jn is not None and jn not in names:
            raise CaptureError(f"[capture] {role} joint {jn!r} is not in {bvh.path}{suggest(jn, names)}",
                               path=mp)
    wi = bvh.joint_index(mapping.wrist)
    hand_joints = [i for i in bvh.descendants(wi) if not bvh.joints[i].end_site
                   and any(c.endswith("rotation") for c in bvh.joints[i].channels)]
    if mapping.object is not None:
        oi = bvh.joint_index(mapping.object)
        hand_joints = [i for i in hand_joints if i != oi and i not in bvh.descendants(oi)]
    unmapped = [names[i] for i in hand_joints if names[i] not in mapping.joints and names[i] not in mapping.ignore]
    missing = [j for j in mapping.joints if j not in names]
    also = (f"; mapped joint(s) not in the capture: {', '.join(missing)}{suggest(missing[0], names)}"
            if missing else "")
    if unmapped:
        raise CaptureError(f"capture joint(s) without a mapping: {', '.join(unmapped)} (map them under "
                           f"[joints.<name>] or list them in [ignore] joints){also}",
                           path=f"{mp} (capture {bvh.path})")
    if missing:
        raise CaptureError(f"mapped joint(s) {', '.join(missing)} not in the capture {bvh.path}"
                           f"{suggest(missing[0], names)}", path=mp)
    if dof_names is not None:
        dof_names = list(dof_names)
        for jm in mapping.joints.values():
            for d in jm.dofs:
                if d not in dof_names:
                    raise CaptureError(f"[joints.{jm.joint}] unknown DOF {d!r}{suggest(d, dof_names)}", path=mp)
        for d in mapping.defaults:
            if d not in dof_names:
                raise CaptureError(f"[defaults] unknown DOF {d!r}{suggest(d, dof_names)}", path=mp)

    R_local = bvh.local_rotations()  # (F, J, 3, 3)
    R_off = mapping.wrist_offset[:3, :3]
    joints: dict = {}
    residuals: dict = {}
    for jm in mapping.joints.values():
        axes = jm.axes
        if axes is None:
            if hand_axes is None:
                raise CaptureError(f"[joints.{jm.joint}] needs 'axes' (no hand model axes available)", path=mp)
            # hand-frame axes -> the capture joint's rest frame (parallel to the wrist joint's frame)
            axes = np.stack([R_off @ np.asarray(hand_axes[d], np.float64) for d in jm.dofs])
        ji = bvh.joint_index(jm.joint)
        ang, res = decompose(R_local[:, ji], axes)
        for k, d in enumerate(jm.dofs):
            joints[d] = jm.signs[k] * ang[:, k] + jm.zero[k]
        residuals[jm.joint] = res
    notes = []
    if dof_names is not None:
        undriven = [d for d in dof_names if d not in joints]
        for d in undriven:
            joints[d] = np.full(bvh.n_frames, mapping.defaults.get(d, 0.0))
        zeroed = [d for d in undriven if d not in mapping.defaults]
        if zeroed:
            notes.append(f"undriven DOFs set to 0: {', '.join(zeroed)}")
            log.info("%s: DOFs no joint drives, set to 0: %s", mp, ", ".join(zeroed))

    G = bvh.global_transforms()  # (F, J, 4, 4), file units
    G[..., :3, 3] *= mapping.scale
    wrist = mapping.world @ G[:, wi] @ mapping.wrist_offset
    obj = None if mapping.object is None else mapping.world @ G[:, bvh.joint_index(mapping.object)]
    return Capture(path=bvh.path, times=bvh.times, joints=joints, wrist=wrist, object=obj, hand=mapping.hand,
                   capture_system=mapping.capture_system, subject=mapping.subject, notes=tuple(notes),
                   residuals=residuals)


def hand_joint_axes(hand) -> dict:
    """DOF name -> (3,) unit axis in hand-frame coordinates at the hand's zero pose.

    The hand rotates a child segment by ``Rot(a_1, q_1) Rot(a_2, q_2)`` about axes fixed in the parent's
    frame; at the zero pose the parent's frame is ``R_parent`` in the hand frame, so a capture joint whose
    rest frame is parallel to the hand frame sees the axis ``R_parent a``.
    """
    frames = hand.segment_frames(hand.zero_pose)
    out = {}
    for seg in hand.definition["segments"]:
        parent = seg.get("parent")
        if parent is None:
            continue
        Rp = frames[hand.segment_index(parent), :3, :3]
        for jd in seg.get("dofs", []):
            a = np.asarray(jd["axis"], np.float64)
            out[jd["name"]] = Rp @ (a / np.linalg.norm(a))
    return out


def residual_notes(capture: Capture, frame: int, threshold: float) -> list:
    """Notes ``"mapping residual <joint> <deg> deg"`` for joints whose residual at ``frame`` exceeds
    ``threshold`` radians."""
    return [f"mapping residual {j} {math.degrees(r[frame]):.1f} deg" for j, r in capture.residuals.items()
            if r[frame] > threshold]


__all__ = ["Mapping", "JointMap", "read_mapping", "mapping_from_dict", "apply_mapping", "decompose", "compose",
           "twist_angle", "residual_notes", "hand_joint_axes", "RESIDUAL_WARNING_DEG"]

"""The three record kinds a library holds: hands, objects and grasps.

Records are plain frozen dataclasses of numpy arrays and strings, in SI units and in the object's frame.
They validate themselves (:meth:`validate` raises :class:`~grasplib.errors.RecordError` naming the record)
and carry a content-hash ``id``: adding the same content twice yields the same id, so a library never holds
duplicates. Storage (``grasplib.library``) only moves these objects to and from disk.

Conventions
-----------
- lengths in metres, angles in radians, masses in kilograms;
- ``wrist_pose`` is the 4x4 rigid transform of the hand's base frame expressed in the object frame;
- contact normals are the *object's outward* surface normals at the contacts (the paper's convention);
- a grasp's ``region`` names a face mask of its object; :data:`WHOLE` is the whole object.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from .errors import RecordError

#: Region name meaning "every face of the object".
WHOLE = "whole"


def content_id(*parts) -> str:
    """A 16-hex-digit SHA-256 content id of arrays, strings and JSON-able values."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(str(a.dtype).encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        elif isinstance(p, (bytes, bytearray)):
            h.update(p)
        else:
            h.update(json.dumps(p, sort_keys=True, separators=(",", ":")).encode())
        h.update(b"\x00")
    return h.hexdigest()[:16]


def _check_array(rid, name, a, shape, dtype_kind, finite=True):
    """Check shape (None = any length) and dtype kind ('f' float, 'i' integer, 'b' bool)."""
    if not isinstance(a, np.ndarray):
        raise RecordError(f"{name} must be a numpy array, got {type(a).__name__}", record=rid)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise RecordError(f"{name} has shape {a.shape}, expected {want}", record=rid)
    kinds = {"f": "f", "i": "iu", "b": "b"}[dtype_kind]
    if a.dtype.kind not in kinds:
        raise RecordError(f"{name} has dtype {a.dtype}, expected {dtype_kind!r}-kind", record=rid)
    if finite and dtype_kind == "f" and not np.all(np.isfinite(a)):
        raise RecordError(f"{name} contains NaN or infinite values", record=rid)


@dataclass(frozen=True, eq=False)
class HandRecord:
    """A hand model's full definition (the JSON of ``grasplib/data/hand_*.json``)."""

    name: str
    definition: dict

    @property
    def id(self) -> str:
        return content_id("hand", self.definition)

    def validate(self) -> None:
        if not self.name:
            raise RecordError("hand has an empty name", record=self.id)
        if not isinstance(self.definition, dict) or "dofs" not in self.definition:
            raise RecordError("hand definition lacks 'dofs'", record=self.id)


@dataclass(frozen=True, eq=False)
class ObjectRecord:
    """An object mesh, cleaned and in metres, with named regions.

    Attributes
    ----------
    vertices : (n, 3) float64, metres
    faces : (f, 3) int64
    mass : float, kg (NaN when unknown: tasks then use unit forces)
    regions : dict name -> (f,) bool face mask; :data:`WHOLE` is implicit
    units : the units of the source file ("m", "cm", "mm"); the arrays are always metres
    warnings : problems accepted at ingest (e.g. "not watertight")
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    mass: float = float("nan")
    source: str = ""
    units: str = "m"
    regions: dict = field(default_factory=dict)
    warnings: tuple = ()

    @property
    def id(self) -> str:
        # geometry only: re-ingesting the same mesh with another name or a new region is the same object
        return content_id("object", np.asarray(self.vertices, np.float64), np.asarray(self.faces, np.int64))

    def region_mask(self, name: str = WHOLE) -> np.ndarray:
        """(f,) bool face mask of a region; ``WHOLE`` selects every face."""
        if name in ("", WHOLE):
            return np.ones(len(self.faces), dtype=bool)
        try:
            return self.regions[name]
        except KeyError:
            raise RecordError(f"object {self.name!r} has no region {name!r} "
                              f"(has: {', '.join(sorted(self.regions)) or 'none'})", record=self.id) from None

    def validate(self) -> None:
        rid = self.id
        _check_array(rid, "vertices", self.vertices, (None, 3), "f")
        _check_array(rid, "faces", self.faces, (None, 3), "i")
        if len(self.vertices) == 0 or len(self.faces) == 0:
            raise RecordError("object mesh is empty", record=rid)
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise RecordError("faces index vertices out of range", record=rid)
        if not (np.isnan(self.mass) or self.mass > 0):
            raise RecordError(f"mass must be positive or NaN, got {self.mass}", record=rid)
        if self.units not in ("m", "cm", "mm"):
            raise RecordError(f"units must be m, cm or mm, got {self.units!r}", record=rid)
        for name, mask in self.regions.items():
            if name == WHOLE:
                raise RecordError(f"region name {WHOLE!r} is reserved", record=rid)
            _check_array(rid, f"region {name!r}", mask, (len(self.faces),), "b")
            if not mask.any():
                raise RecordError(f"region {name!r} selects no face", record=rid)


@dataclass(frozen=True, eq=False)
class Provenance:
    """Where a grasp came from. ``capture_system`` is e.g. "vicon", "bvh", or "grasplib-author"."""

    source_file: str = ""
    capture_system: str = ""
    subject: str = ""
    date: str = ""  # ISO 8601
    frame: int = -1  # frame of the capture the grasp was taken from
    labels: tuple = ()  # free-form, e.g. ("power", "authored")

    def to_dict(self) -> dict:
        return {"source_file": self.source_file, "capture_system": self.capture_system,
                "subject": self.subject, "date": self.date, "frame": int(self.frame),
                "labels": list(self.labels)}

    @classmethod
    def from_dict(cls, d: dict) -> "Provenance":
        d = dict(d)
        d["labels"] = tuple(d.get("labels", ()))
        return cls(**d)


@dataclass(frozen=True, eq=False)
class GraspRecord:
    """One captured (or authored) grasp of one object by one hand.

    Attributes
    ----------
    joint_angles : (n_dof,) float64, rad, in the hand's DOF order
    wrist_pose : (4, 4) float64, hand base frame in the object frame (rigid, det +1)
    contact_sites : (m,) int32, indices into the hand's candidate contact sites, m >= 3
    contact_points : (m, 3) float64, metres, object frame
    contact_normals : (m, 3) float64, unit, the object's outward normals at the contacts
    triangle : (3,) int32, indices into the contacts: the alignment triangle
    region : name of the object's region the grasp uses (``WHOLE`` for all of it)
    """

    hand_id: str
    object_id: str
    joint_angles: np.ndarray
    wrist_pose: np.ndarray
    contact_sites: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    triangle: np.ndarray
    region: str = WHOLE
    provenance: Provenance = field(default_factory=Provenance)

    @property
    def id(self) -> str:
        return content_id("grasp", self.hand_id, self.object_id,
                          np.asarray(self.joint_angles, np.float64), np.asarray(self.wrist_pose, np.float64),
                          np.asarray(self.contact_sites, np.int32), self.region)

    def validate(self, n_dof: int | None = None, n_sites: int | None = None) -> None:
        rid = self.id
        _check_array(rid, "joint_angles", self.joint_angles, (n_dof,), "f")
        _check_array(rid, "wrist_pose", self.wrist_pose, (4, 4), "f")
        R = self.wrist_pose[:3, :3]
        if (not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or abs(np.linalg.det(R) - 1) > 1e-6
                or not np.allclose(self.wrist_pose[3], [0, 0, 0, 1])):
            raise RecordError("wrist_pose is not a rigid transform", record=rid)
        m = len(self.contact_sites)
        _check_array(rid, "contact_sites", self.contact_sites, (None,), "i")
        if m < 3:
            raise RecordError(f"a grasp needs at least 3 contacts, got {m}", record=rid)
        if len(np.unique(self.contact_sites)) != m:
            raise RecordError("contact_sites has repeated sites", record=rid)
        if n_sites is not None and (self.contact_sites.min() < 0 or self.contact_sites.max() >= n_sites):
            raise RecordError(f"contact_sites out of range 0..{n_sites - 1}", record=rid)
        _check_array(rid, "contact_points", self.contact_points, (m, 3), "f")
        _check_array(rid, "contact_normals", self.contact_normals, (m, 3), "f")
        if not np.allclose(np.linalg.norm(self.contact_normals, axis=1), 1, atol=1e-6):
            raise RecordError("contact_normals are not unit vectors", record=rid)
        _check_array(rid, "triangle", self.triangle, (3,), "i")
        if self.triangle.min() < 0 or self.triangle.max() >= m or len(set(self.triangle.tolist())) != 3:
            raise RecordError("triangle must name three distinct contacts", record=rid)
        a, b, c = self.contact_points[self.triangle]
        if triangle_is_degenerate(a, b, c):
            raise RecordError("alignment triangle is degenerate (near-collinear)", record=rid)
        if not self.region:
            raise RecordError("region name is empty", record=rid)


def triangle_is_degenerate(a, b, c, min_ratio: float = 0.05) -> bool:
    """True when a triangle is near-collinear.

    The test is scale-free: twice the area over the longest edge squared (an equilateral triangle gives
    0.87, three collinear points 0). Below ``min_ratio`` (default 0.05, about a 3 degree apex) the
    triangle's normal is too unstable to align on.
    """
    a, b, c = (np.asarray(x, np.float64) for x in (a, b, c))
    longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
    if longest <= 0:
        return True
    return float(np.linalg.norm(np.cross(b - a, c - a))) / longest**2 < min_ratio

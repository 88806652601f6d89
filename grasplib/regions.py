"""Region selectors: small declarative descriptions of a part of a mesh, turned into face masks.

A selector is a one-key dict (the form a TOML manifest gives):

- ``{"sphere": {"center": [x, y, z], "radius": r}}``  faces inside the ball
- ``{"box": {"min": [x0, y0, z0], "max": [x1, y1, z1]}}``  faces inside the axis-aligned box (inclusive)
- ``{"halfspace": {"point": [x, y, z], "normal": [nx, ny, nz]}}``  faces on the side the normal points to
- ``{"faces": [i, j, ...]}``  those face indices
- ``{"near_contacts": {"radius": r}}``  faces within r of any contact point (needs ``contacts``)

Membership rule: **a face is in a region when its centroid is** (inside the sphere or box, on the positive
side of or on the half-space plane, within ``radius`` of a contact). Lengths are metres, in the object frame.
"""
from __future__ import annotations

import numpy as np

from .errors import RecordError

__all__ = ["select_region", "parse_selector_string", "SELECTOR_KINDS"]

#: the region selectors (``--region``, manifests' [[regions]] and inline regions): the one list of them
SELECTOR_KINDS = ("sphere", "box", "halfspace", "faces", "near_contacts")


def _bad(selector, msg: str) -> RecordError:
    return RecordError(f"region selector {selector!r}: {msg}")


def _vec(selector, d: dict, key: str, n: int = 3) -> np.ndarray:
    if key not in d:
        raise _bad(selector, f"missing {key!r}")
    if isinstance(d[key], bool) or (isinstance(d[key], (list, tuple)) and any(isinstance(v, bool) for v in d[key])):
        raise _bad(selector, f"{key!r} must be {n} numbers, got {d[key]!r}")
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise _bad(selector, f"{key!r} must be {n} numbers, got {d[key]!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise _bad(selector, f"{key!r} must be {n} finite numbers, got {d[key]!r}")
    return a


def _num(selector, d: dict, key: str, positive: bool = True) -> float:
    if key not in d:
        raise _bad(selector, f"missing {key!r}")
    if isinstance(d[key], bool):  # `radius = true` is not 1.0
        raise _bad(selector, f"{key!r} must be a number, got {d[key]!r}")
    try:
        x = float(d[key])
    except (TypeError, ValueError):
        raise _bad(selector, f"{key!r} must be a number, got {d[key]!r}") from None
    if not np.isfinite(x) or (positive and x <= 0):
        raise _bad(selector, f"{key!r} must be a positive finite number, got {d[key]!r}")
    return x


def _keys(selector, d, allowed: set) -> dict:
    if not isinstance(d, dict):
        raise _bad(selector, f"expected a table of {sorted(allowed)}, got {type(d).__name__}")
    extra = set(d) - allowed
    if extra:
        raise _bad(selector, f"unknown key(s) {sorted(extra)} (allowed: {sorted(allowed)})")
    return d


def select_region(mesh, selector: dict, contacts=None) -> np.ndarray:
    """The faces whose centroid satisfies ``selector``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The object, metres.
    selector : dict
        One-key dict, see the module docstring (:data:`SELECTOR_KINDS`).
    contacts : (m, 3) array_like, optional
        Contact points in metres, required by ``near_contacts``.

    Returns
    -------
    (f,) bool ndarray
        The region's face mask (never empty).

    Raises
    ------
    RecordError
        unknown selector kind or key, bad values, or a selection with no face (the selector is shown).
    """
    if not isinstance(selector, dict) or len(selector) != 1:
        raise _bad(selector, f"must be a table with exactly one of {', '.join(SELECTOR_KINDS)}")
    (kind, spec), = selector.items()
    centres = np.asarray(mesh.triangles_center, dtype=np.float64)
    n_faces = len(centres)
    if kind == "sphere":
        _keys(selector, spec, {"center", "radius"})
        c = _vec(selector, spec, "center")
        r = _num(selector, spec, "radius")
        mask = np.einsum("ij,ij->i", centres - c, centres - c) <= r * r
    elif kind == "box":
        _keys(selector, spec, {"min", "max"})
        lo = _vec(selector, spec, "min")
        hi = _vec(selector, spec, "max")
        if np.any(lo > hi):
            raise _bad(selector, "'min' must be <= 'max' on every axis")
        mask = np.all((centres >= lo) & (centres <= hi), axis=1)
    elif kind == "halfspace":
        _keys(selector, spec, {"point", "normal"})
        p = _vec(selector, spec, "point")
        n = _vec(selector, spec, "normal")
        if np.linalg.norm(n) == 0:
            raise _bad(selector, "'normal' must be non-zero")
        mask = (centres - p) @ n >= 0
    elif kind == "faces":
        idx = spec
        if isinstance(spec, dict):
            _keys(selector, spec, {"indices"})
            idx = spec.get("indices", [])
        try:
            idx = np.asarray(idx)
        except (TypeError, ValueError):
            raise _bad(selector, "faces must be a list of integers") from None
        if idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
            raise _bad(selector, "faces must be a list of integers")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n_faces):
            raise _bad(selector, f"face indices must be in 0..{n_faces - 1}")
        mask = np.zeros(n_faces, dtype=bool)
        mask[idx] = True
    elif kind == "near_contacts":
        _keys(selector, spec, {"radius"})
        r = _num(selector, spec, "radius")
        if contacts is None:
            raise _bad(selector, "near_contacts needs contact points (only valid inside a grasp entry)")
        pts = np.asarray(contacts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise _bad(selector, f"contacts must be (m, 3) with m >= 1, got {pts.shape}")
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pts).query(centres, k=1, distance_upper_bound=r * (1 + 1e-12))
        mask = d <= r
    else:
        raise _bad(selector, f"unknown selector {kind!r} (use one of {', '.join(SELECTOR_KINDS)})")
    if not mask.any():
        raise _bad(selector, f"selects no face of the mesh ({n_faces} faces, bounds "
                             f"{np.round(mesh.bounds, 4).tolist()})")
    return mask


def parse_selector_string(text: str) -> dict:
    """Parse a CLI selector string into a selector dict.

    Forms: ``"sphere:x,y,z,r"``, ``"box:x0,y0,z0,x1,y1,z1"``, ``"halfspace:px,py,pz,nx,ny,nz"``,
    ``"faces:1,2,3"``, ``"near_contacts:r"``. Numbers in metres.

    Parameters
    ----------
    text : str
        The selector string (``--region``).

    Returns
    -------
    dict
        The selector, as :func:`select_region` takes it.

    Raises
    ------
    RecordError
        unknown kind or wrong count of numbers (the text is shown).
    """
    if not isinstance(text, str) or ":" not in text:
        raise RecordError(f"region selector {text!r}: expected KIND:NUMBERS, e.g. 'sphere:0,0,0.05,0.03'")
    kind, _, rest = text.partition(":")
    kind = kind.strip().lower()
    parts = [p for p in rest.replace(" ", "").split(",") if p]
    try:
        if kind == "faces":
            nums = [int(p) for p in parts]
        else:
            nums = [float(p) for p in parts]
    except ValueError:
        raise RecordError(f"region selector {text!r}: could not parse the numbers") from None
    want = {"sphere": 4, "box": 6, "halfspace": 6, "near_contacts": 1}
    if kind == "faces":
        if not nums:
            raise RecordError(f"region selector {text!r}: faces needs at least one index")
        return {"faces": nums}
    if kind not in want:
        raise RecordError(f"region selector {text!r}: unknown kind {kind!r} "
                          f"(use one of {', '.join(SELECTOR_KINDS)})")
    if len(nums) != want[kind]:
        raise RecordError(f"region selector {text!r}: {kind} needs {want[kind]} numbers, got {len(nums)}")
    if kind == "sphere":
        return {"sphere": {"center": nums[:3], "radius": nums[3]}}
    if kind == "box":
        return {"box": {"min": nums[:3], "max": nums[3:]}}
    if kind == "halfspace":
        return {"halfspace": {"point": nums[:3], "normal": nums[3:]}}
    return {"near_contacts": {"radius": nums[0]}}

"""Small validators shared by the ingest readers: strict keys, explicit units, poses.

Every function raises the error class it is given (a :class:`~grasplib.errors.GrasplibError` subclass)
with the file and the place in it, so a reader reports one clear message.
"""
from __future__ import annotations

import difflib

import numpy as np

from grasplib.errors import suggest  # noqa: F401 - re-exported: one home in grasplib.errors
from grasplib.geometry import pose_matrix, quat_to_matrix
from grasplib.units import (  # noqa: F401 - re-exported: units and their checks live in grasplib.units
    ANGLE_UNITS,
    LENGTH_UNITS,
    angle_scale,
    length_scale,
)


def check_keys(d: dict, allowed, where: str, path, error, required=()) -> None:
    """Refuse unknown keys (suggesting the closest valid one) and missing required keys.

    Parameters
    ----------
    d : the table read from a file
    allowed : every valid key
    where : the table's name in messages, e.g. "[[grasps]] entry 3"
    path : the file, for the error
    error : the exception class to raise
    """
    if not isinstance(d, dict):
        raise error(f"{where} must be a table, got {type(d).__name__}", path=path)
    allowed = list(allowed)
    for key in d:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else f" (valid keys: {', '.join(allowed)})"
            raise error(f"unknown key {key!r} in {where}{hint}", path=path)
    missing = [k for k in required if k not in d]
    if missing:
        raise error(f"{where} lacks required key(s): {', '.join(missing)}", path=path)


def frame_series(times: list, objects: list, n_frames: int, path, error):
    """``(times (F,), objects (F, 4, 4) or None)`` of a capture's frames: times must increase, and the object's
    pose is given in every frame or in none."""
    if objects and len(objects) != n_frames:
        raise error("'object' must be given in every frame or in none", path=path)
    t = np.array(times, np.float64)
    if np.any(np.diff(t) <= 0):
        raise error("frame times must increase", path=path)
    return t, (np.stack(objects) if objects else None)


def as_vector(value, n: int, where: str, path, error) -> np.ndarray:
    """A finite float vector of length ``n``."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{where} must be {n} numbers, got {value!r}", path=path) from None
    if a.shape != (n,):
        raise error(f"{where} must be {n} numbers, got shape {a.shape}", path=path)
    if not np.all(np.isfinite(a)):
        raise error(f"{where} contains NaN or infinite values", path=path)
    return a


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms from rotations (..., 3, 3) and translations (..., 3)."""
    return pose_matrix(t, R)


def parse_pose(d, where: str, path, error, scale: float = 1.0, position_required: bool = True) -> np.ndarray:
    """A (4, 4) rigid transform from ``{position, quaternion}`` or ``{matrix}``; translation times ``scale``.

    The quaternion is [w, x, y, z] and must be within 1e-3 of unit length (a typo, not a rounding error,
    otherwise); a matrix must be rigid to 1e-5.
    """
    if not isinstance(d, dict):
        raise error(f"{where} must be a table with position + quaternion or matrix, got {d!r}", path=path)
    if "matrix" in d:
        check_keys(d, ("matrix",), where, path, error)
        try:
            T = np.asarray(d["matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise error(f"{where}.matrix must be 4x4 numbers", path=path) from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise error(f"{where}.matrix must be 4x4 finite numbers, got shape {T.shape}", path=path)
        R = T[:3, :3]
        if (not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or abs(np.linalg.det(R) - 1) > 1e-5
                or not np.allclose(T[3], [0, 0, 0, 1])):
            raise error(f"{where}.matrix is not a rigid transform", path=path)
        T = T.copy()
        T[:3, 3] *= scale
        return T
    check_keys(d, ("position", "quaternion"), where, path, error,
               required=("position", "quaternion") if position_required else ("quaternion",))
    p = as_vector(d.get("position", [0.0, 0.0, 0.0]), 3, f"{where}.position", path, error)
    q = as_vector(d["quaternion"], 4, f"{where}.quaternion", path, error)
    if abs(np.linalg.norm(q) - 1) > 1e-3:
        raise error(f"{where}.quaternion [w, x, y, z] is not unit length (norm {np.linalg.norm(q):.4g})",
                    path=path)
    return rigid(quat_to_matrix(q), p * scale)

"""Rotations, quaternions and rigid transforms, batched.

Conventions
-----------
- Quaternions are ``[w, x, y, z]`` (scalar first) everywhere in grasplib. This module is the only place that
  converts to and from scipy's ``[x, y, z, w]``.
- A rigid transform is a ``(..., 4, 4)`` float64 homogeneous matrix ``T`` acting on column vectors:
  ``x' = R @ x + t``. On row-stacked points ``(n, 3)`` that is ``x @ R.T + t``.
- Lengths in metres, angles in radians.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "quat_to_matrix", "matrix_to_quat", "quat_normalize", "pose_matrix", "pose_parts", "invert_rigid",
    "transform_points", "transform_vectors", "is_rigid", "random_rotation", "random_rigid", "kabsch",
    "angle_between", "rotation_angle", "skew", "axis_angle_matrix", "quat_multiply",
]


def _as_float(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def quat_normalize(q) -> np.ndarray:
    """Unit quaternions with a canonical sign (``w >= 0``).

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternions [w, x, y, z], any non-zero norm.

    Returns
    -------
    (..., 4) float64
        Unit quaternions with ``w >= 0``.

    Raises
    ------
    ValueError
        A last dimension other than 4, or a zero or non-finite norm.
    """
    q = _as_float(q)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion must have 4 components [w, x, y, z], got shape {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError("quaternion has zero or non-finite norm")
    q = q / n
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of quaternions (normalised first).

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternions [w, x, y, z].

    Returns
    -------
    (..., 3, 3) float64
        Rotation matrices.
    """
    q = quat_normalize(q)
    shape = q.shape[:-1]
    xyzw = np.concatenate([q[..., 1:], q[..., :1]], axis=-1).reshape(-1, 4)
    return Rotation.from_quat(xyzw).as_matrix().reshape(shape + (3, 3))


def matrix_to_quat(R) -> np.ndarray:
    """Quaternions of rotation matrices.

    Parameters
    ----------
    R : (..., 3, 3) array_like
        Rotation matrices.

    Returns
    -------
    (..., 4) float64
        Unit quaternions [w, x, y, z] with ``w >= 0``.
    """
    R = _as_float(R)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must be (..., 3, 3), got {R.shape}")
    shape = R.shape[:-2]
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    return quat_normalize(wxyz).reshape(shape + (4,))


def pose_matrix(position, rotation=None) -> np.ndarray:
    """A rigid transform from a position and a rotation.

    Parameters
    ----------
    position : (..., 3) array_like
        Translation, metres.
    rotation : (..., 4) or (..., 3, 3) array_like, optional
        Quaternion [w, x, y, z] or rotation matrix; None for the identity.

    Returns
    -------
    (..., 4, 4) float64
        Homogeneous transforms (batch shapes of the two arguments broadcast).
    """
    p = _as_float(position)
    if p.shape[-1] != 3:
        raise ValueError(f"position must be (..., 3), got {p.shape}")
    if rotation is None:
        R = np.broadcast_to(np.eye(3), p.shape[:-1] + (3, 3))
    else:
        r = _as_float(rotation)
        if r.shape[-1] == 4:
            R = quat_to_matrix(r)
        elif r.shape[-2:] == (3, 3):
            R = r
        else:
            raise ValueError(f"rotation must be (..., 4) quaternion or (..., 3, 3) matrix, got {r.shape}")
    shape = np.broadcast_shapes(p.shape[:-1], R.shape[:-2])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def pose_parts(T) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion of rigid transforms.

    Parameters
    ----------
    T : (..., 4, 4) array_like
        Rigid transforms.

    Returns
    -------
    position : (..., 3) float64
        Translation, metres.
    quaternion : (..., 4) float64
        Rotation [w, x, y, z], ``w >= 0``.
    """
    T = _as_float(T)
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])


def invert_rigid(T) -> np.ndarray:
    """Inverse of rigid transforms (with R^T: exact for rigid input).

    Parameters
    ----------
    T : (..., 4, 4) array_like
        Rigid transforms.

    Returns
    -------
    (..., 4, 4) float64
        ``T^-1``.
    """
    T = _as_float(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T, x) -> np.ndarray:
    """Apply rigid transforms to points (batch dimensions broadcast).

    Parameters
    ----------
    T : (..., 4, 4) array_like
        Rigid transforms.
    x : (..., n, 3) or (3,) array_like
        Points, metres.

    Returns
    -------
    (..., n, 3) float64
        ``x @ R.T + t``; a single point with a single ``T`` gives ``(3,)``.
    """
    T = _as_float(T)
    x = _as_float(x)
    if x.ndim == 1:
        return x @ T[:3, :3].T + T[:3, 3] if T.ndim == 2 else transform_points(T, x[None])[..., 0, :]
    R = T[..., :3, :3]
    t = T[..., None, :3, 3]
    return np.matmul(x, np.swapaxes(R, -1, -2)) + t


def transform_vectors(T, v) -> np.ndarray:
    """Rotate direction vectors by the rotation part of transforms (no translation).

    Parameters
    ----------
    T : (..., 4, 4) array_like
        Rigid transforms.
    v : (..., n, 3) or (3,) array_like
        Directions.

    Returns
    -------
    (..., n, 3) float64
        ``v @ R.T``.
    """
    T = _as_float(T)
    v = _as_float(v)
    R = T[..., :3, :3]
    if v.ndim == 1:
        return v @ np.swapaxes(R, -1, -2)
    return np.matmul(v, np.swapaxes(R, -1, -2))


def is_rigid(T, atol: float = 1e-6) -> bool | np.ndarray:
    """Whether transforms are proper rigid transforms (orthonormal R, det +1, last row 0 0 0 1, finite).

    Parameters
    ----------
    T : (..., 4, 4) array_like
        Candidate transforms.
    atol : float
        Absolute tolerance of every test.

    Returns
    -------
    bool or (...) bool ndarray
        One bool for a single matrix, an array for a batch (False for a wrong shape).
    """
    T = _as_float(T)
    if T.shape[-2:] != (4, 4):
        return False
    R = T[..., :3, :3]
    orth = np.all(np.abs(np.matmul(R, np.swapaxes(R, -1, -2)) - np.eye(3)) <= atol, axis=(-1, -2))
    det = np.abs(np.linalg.det(R) - 1.0) <= atol
    last = np.all(np.abs(T[..., 3, :] - [0, 0, 0, 1]) <= atol, axis=-1)
    finite = np.all(np.isfinite(T), axis=(-1, -2))
    out = orth & det & last & finite
    return bool(out) if out.ndim == 0 else out


def random_rotation(rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniformly random rotation matrices.

    The uniform unit quaternion (a normalised 4-D Gaussian) is Haar-distributed on SO(3).

    Parameters
    ----------
    rng : numpy.random.Generator
        The source of randomness.
    size : int, optional
        Number of rotations; None for a single one.

    Returns
    -------
    (3, 3) or (size, 3, 3) float64
        Rotation matrices.
    """
    n = 1 if size is None else int(size)
    q = rng.standard_normal((n, 4))
    R = quat_to_matrix(q)
    return R[0] if size is None else R


def random_rigid(rng: np.random.Generator, size: int | None = None, scale: float = 1.0) -> np.ndarray:
    """Random rigid transforms: uniform rotation, Gaussian translation.

    Parameters
    ----------
    rng : numpy.random.Generator
        The source of randomness.
    size : int, optional
        Number of transforms; None for a single one.
    scale : float
        Standard deviation of each translation component, metres.

    Returns
    -------
    (4, 4) or (size, 4, 4) float64
        Rigid transforms.
    """
    R = random_rotation(rng, size)
    t = rng.standard_normal(R.shape[:-2] + (3,)) * scale
    return pose_matrix(t, R)


def kabsch(A, B, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform carrying point sets ``A`` onto ``B``, batched.

    Parameters
    ----------
    A : (..., n, 3) array_like
        Source points, metres (n >= 3 for a unique answer).
    B : (..., n, 3) array_like
        Corresponding target points, metres.
    weights : (..., n) array_like, optional
        Non-negative weights of the correspondences (default: all equal).

    Returns
    -------
    R : (..., 3, 3) float64
        Proper rotation, det(R) = +1 (never a reflection).
    t : (..., 3) float64
        Translation, metres, such that ``B ≈ A @ R.T + t``.

    Notes
    -----
    Kabsch/Umeyama via numpy's batched SVD of the 3x3 covariance; the reflection case is fixed by flipping
    the sign of the smallest singular direction. Degenerate (collinear) inputs still give a proper rotation,
    just not a unique one.
    """
    A = _as_float(A)
    B = _as_float(B)
    if A.shape != B.shape or A.shape[-1] != 3 or A.ndim < 2:
        raise ValueError(f"kabsch needs A and B of the same shape (..., n, 3), got {A.shape} and {B.shape}")
    if weights is None:
        ca = A.mean(axis=-2)
        cb = B.mean(axis=-2)
        H = np.matmul(np.swapaxes(A - ca[..., None, :], -1, -2), B - cb[..., None, :])
    else:
        w = _as_float(weights)[..., None]
        ws = w.sum(axis=-2)
        ca = (w * A).sum(axis=-2) / ws
        cb = (w * B).sum(axis=-2) / ws
        H = np.matmul(np.swapaxes(w * (A - ca[..., None, :]), -1, -2), B - cb[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    # R = V diag(1, 1, s) U^T with s = sign(det(V U^T)) keeps det(R) = +1
    d = np.sign(np.linalg.det(np.matmul(U, Vt)))
    d = np.where(d == 0, 1.0, d)
    Vt = Vt.copy()
    Vt[..., 2, :] *= d[..., None]
    R = np.swapaxes(np.matmul(U, Vt), -1, -2)
    t = cb - np.einsum("...ij,...j->...i", R, ca)
    return R, t


def angle_between(u, v) -> np.ndarray:
    """Angle between vectors, by ``arctan2(|u × v|, u · v)`` (accurate near 0 and π).

    Parameters
    ----------
    u : (..., 3) array_like
        First vectors.
    v : (..., 3) array_like
        Second vectors (broadcast against ``u``).

    Returns
    -------
    (...) float64
        Angles in [0, π], radians; a zero vector gives π/2 (see :func:`grasplib.features.pair_features`).
    """
    u = _as_float(u)
    v = _as_float(v)
    c = np.linalg.norm(np.cross(u, v), axis=-1)
    d = np.einsum("...i,...i->...", u, v)
    ang = np.arctan2(c, d)
    zero = (c == 0) & (d == 0)
    return np.where(zero, np.pi / 2, ang)


def rotation_angle(R) -> np.ndarray:
    """Rotation angle of rotation matrices (the geodesic distance from the identity).

    Parameters
    ----------
    R : (..., 3, 3) array_like
        Rotation matrices.

    Returns
    -------
    (...) float64
        Angles in [0, π], radians (by arctan2: accurate near 0 and π).
    """
    R = _as_float(R)
    tr = np.trace(R, axis1=-2, axis2=-1)
    skew_part = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                          R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.arctan2(0.5 * np.linalg.norm(skew_part, axis=-1), 0.5 * (tr - 1.0))


def skew(v) -> np.ndarray:
    """Cross-product matrices: ``skew(a) @ b == a × b``.

    Parameters
    ----------
    v : (..., 3) array_like
        Vectors.

    Returns
    -------
    (..., 3, 3) float64
        Skew-symmetric matrices.
    """
    v = _as_float(v)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def segment_distance(x, a, b) -> np.ndarray:
    """Distance from points to line segments (all arguments broadcast together).

    Parameters
    ----------
    x : (..., 3) ndarray
        Points, metres.
    a : (..., 3) ndarray
        Segment starts, metres.
    b : (..., 3) ndarray
        Segment ends, metres.

    Returns
    -------
    (...) float64
        Distances, metres.
    """
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    s = np.clip(np.sum((x - a) * ab, axis=-1) / denom, 0.0, 1.0)
    return np.linalg.norm(x - (a + s[..., None] * ab), axis=-1)


def axis_angle_matrix(axis, angle) -> np.ndarray:
    """Rotation matrices of an angle about an axis (right-hand rule).

    Parameters
    ----------
    axis : (..., 3) array_like
        Rotation axes (normalised here; non-zero).
    angle : (...) array_like
        Angles, radians.

    Returns
    -------
    (..., 3, 3) float64
        Rotation matrices.
    """
    axis = _as_float(axis)
    angle = _as_float(angle)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("rotation axis must be non-zero")
    rotvec = axis / n * angle[..., None]
    shape = rotvec.shape[:-1]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(shape + (3, 3))


def quat_multiply(q1, q2) -> np.ndarray:
    """Hamilton product ``q1 ⊗ q2``: the rotation ``q2`` followed by ``q1``.

    ``quat_to_matrix(q1 ⊗ q2) == quat_to_matrix(q1) @ quat_to_matrix(q2)``.

    Parameters
    ----------
    q1 : (..., 4) array_like
        Quaternions [w, x, y, z] applied second.
    q2 : (..., 4) array_like
        Quaternions [w, x, y, z] applied first (broadcast against ``q1``).

    Returns
    -------
    (..., 4) float64
        The products (not normalised).
    """
    a = _as_float(q1)
    b = _as_float(q2)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)

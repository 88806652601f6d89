"""Ferrari–Canny ε: the radius of the largest origin-centred ball inside the L1 grasp wrench space.

Each contact j (point ``p_j``, push direction ``u_j`` = −outward object normal) contributes the ``E`` edges
of the pyramid inscribed in its Coulomb cone, with unit normal component::

    f_jk = u_j + μ (cos φ_k t1_j + sin φ_k t2_j),   φ_k = 2πk / E

(``t1, t2`` from :func:`grasplib.quality._tangent_frames`, so the pyramids rotate with the grasp) and the
wrenches ``w_jk = (f_jk, (p_j − c) × f_jk / L)`` with ``c`` the object's centre of mass and ``L`` the largest
distance from ``c`` to the object's surface (torques in N·m / m: GraspIt's convention). The L1 grasp wrench
space is ``conv{w_jk}`` (total normal force at most 1); ε is the smallest distance from the origin to a facet
of that hull, 0 when the origin is not strictly inside (no force closure), so ε is a dimensionless fraction
of a unit total normal force. ``scipy.spatial.ConvexHull`` (qhull) in 6-D; a hull that is flat in some
direction (e.g. every contact on one line) has no interior: ε = 0.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ..quality import _tangent_frames

__all__ = ["contact_wrenches", "ferrari_canny"]


def contact_wrenches(points, normals, com, mu: float, edges: int, torque_scale: float) -> np.ndarray:
    """(m·E, 6) primitive wrenches of frictional point contacts (see the module docstring).

    Parameters
    ----------
    points : (m, 3) contact points on the surface, metres
    normals : (m, 3) outward unit object normals
    com : (3,) centre of mass, metres
    mu : Coulomb friction coefficient
    edges : pyramid edges per cone
    torque_scale : metres, L
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    u = -np.asarray(normals, np.float64).reshape(-1, 3)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = p - np.asarray(com, np.float64)
    t1, t2 = _tangent_frames(u, r, p)
    phi = 2 * np.pi * np.arange(edges) / edges
    f = (u[:, None, :] + mu * (np.cos(phi)[None, :, None] * t1[:, None, :]
                               + np.sin(phi)[None, :, None] * t2[:, None, :]))  # (m, E, 3)
    tau = np.cross(r[:, None, :], f) / torque_scale
    return np.concatenate([f, tau], axis=2).reshape(-1, 6)


def ferrari_canny(points, normals, com, mu: float = 1.0, edges: int = 8, torque_scale: float = 1.0) -> float:
    """ε of the L1 grasp wrench space (dimensionless, >= 0; 0 = not in force closure)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) < 2:
        return 0.0
    w = contact_wrenches(p, normals, com, mu, edges, torque_scale)
    try:
        hull = ConvexHull(w)
    except (QhullError, ValueError):  # flat: the origin cannot be strictly inside
        return 0.0
    # facets: normal · x + offset <= 0 inside, unit normals; the origin's distance to facet i is −offset_i
    eps = float(-hull.equations[:, -1].max())
    return max(eps, 0.0)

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

:func:`force_closure_margin` decides force closure without the hull (the hull of a few hundred 6-D points
costs tens of ms; the LP ~2 ms): the origin is strictly inside ``conv{w_i}`` iff some convex combination
of *all* the w_i with every weight positive is zero, i.e. iff the optimum of::

    maximise t  s.t.  Σ λ_i w_i = 0,  Σ λ_i = 1,  λ_i >= t

is positive (HiGHS; scipy's linprog without highspy). ε > 0 exactly when that margin is > 0.

:func:`exit_normal` bounds ε from above without the hull (an LP, ~1 ms): the ray from the origin along a
unit ``u`` leaves the hull at ``t* u``, ``t* = max {t : t u ∈ conv{w_i}}``; the LP's dual is
``min_y max_i w_i·y`` subject to ``u·y = 1``, whose solution ``y`` is the normal of a supporting hyperplane
through that exit point, so ``ε <= max_i ŷ·w_i`` (``ŷ = y / |y|``: the ball of radius ε lies inside every
supporting half-space). Shooting again along ``ŷ`` walks towards a facet near the origin.

:func:`hull_epsilon` runs qhull with ``Qx Q5`` (scipy's default ``Qx`` for more than 4 dimensions, plus
``Q5``: skip the final pass that measures how far points lie above their facets, ``qh_check_maxout``, which
only reports outer planes and changes no facet; the facets are bit-identical, ~10 % less CPU).
"""
from __future__ import annotations

import threading

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .. import quality
from ..params import DEFAULT
from ..quality import _tangent_frames

#: qhull options of :func:`hull_epsilon` beyond scipy's defaults (module docstring: facets unchanged)
_QHULL_EXTRA = "Q5"

__all__ = ["contact_wrenches", "exit_normal", "ferrari_canny", "force_closure_margin", "hull_epsilon"]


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


def ferrari_canny(points, normals, com, mu: float = DEFAULT.eval_friction, edges: int = DEFAULT.eval_cone_edges,
                  torque_scale: float = 1.0) -> float:
    """Ferrari-Canny ε: the radius of the largest ball about the origin inside the L1 grasp wrench space.

    Parameters
    ----------
    points : (m, 3) array_like
        Contact points on the surface, metres.
    normals : (m, 3) array_like
        Outward unit object normals at the contacts.
    com : (3,) array_like
        Centre of mass (the torque origin), metres.
    mu : float
        Coulomb friction coefficient.
    edges : int
        Edges of the pyramid inscribed in each friction cone.
    torque_scale : float
        Length L, metres, dividing torques so that they are commensurate with forces.

    Returns
    -------
    float
        ε (dimensionless, >= 0; 0 when the grasp is not in force closure or has fewer than 2 contacts).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) < 2:
        return 0.0
    return hull_epsilon(contact_wrenches(p, normals, com, mu, edges, torque_scale))[0]


def hull_epsilon(wrenches: np.ndarray) -> tuple[float, np.ndarray]:
    """ε of a set of contact wrenches: the distance from the origin to the nearest facet of their hull.

    Parameters
    ----------
    wrenches : (k, 6) ndarray
        Contact wrenches (:func:`contact_wrenches`).

    Returns
    -------
    eps : float
        ε (>= 0; 0 when the hull is flat or the origin is not strictly inside).
    equations : (f, 7) ndarray
        The hull's facets, ``normal · x + offset <= 0`` inside with unit normals (none when flat).
    """
    w = np.asarray(wrenches, np.float64)
    try:
        # scipy's default options ("Qx" above 4-D) plus Q5: no outer-plane check (facets unchanged; module doc)
        hull = ConvexHull(w, qhull_options=("Qx " if w.ndim == 2 and w.shape[1] > 4 else "") + _QHULL_EXTRA)
    except (QhullError, ValueError):  # flat: the origin cannot be strictly inside
        return 0.0, np.zeros((0, 7))
    # the origin's distance to facet i is −offset_i
    return max(float(-hull.equations[:, -1].max()), 0.0), hull.equations


def force_closure_margin(wrenches: np.ndarray) -> float:
    """The LP margin ``t*`` of the module docstring for wrenches (n, 6): > 0 iff the origin is strictly
    inside their convex hull (force closure), else <= 0 (0 when no zero combination exists... or on it)."""
    w = np.asarray(wrenches, np.float64).reshape(-1, 6)
    n = len(w)
    if n < 7 or not np.all(np.isfinite(w)) or np.linalg.matrix_rank(w) < 6:
        return 0.0
    # rows: 6 wrench equalities, the weights' sum, then λ_i − t >= 0; built column-wise (CSC) directly:
    # column i < n holds w_i (rows 0-5), 1 (row 6) and 1 (row 7 + i); column n holds −1 in rows 7..7+n−1
    from scipy.sparse import csc_matrix

    data = np.concatenate([np.column_stack([w, np.ones(n), np.ones(n)]).ravel(), -np.ones(n)])
    rows = np.concatenate([np.column_stack([np.tile(np.arange(7), (n, 1)), 7 + np.arange(n)]).ravel(),
                           7 + np.arange(n)])
    indptr = np.r_[np.arange(n + 1) * 8, 8 * n + n]
    A = csc_matrix((data, rows, indptr), shape=(7 + n, n + 1))
    row_lo = np.r_[np.zeros(6), 1.0, np.zeros(n)]
    row_hi = np.r_[np.zeros(6), 1.0, np.full(n, np.inf)]
    from .. import quality

    if quality.highspy is not None:
        hp = quality.highspy
        lp = hp.HighsLp()
        lp.num_col_, lp.num_row_ = n + 1, 7 + n
        lp.col_cost_ = np.r_[np.zeros(n), 1.0]
        lp.col_lower_ = np.r_[np.zeros(n), -hp.kHighsInf]
        lp.col_upper_ = np.full(n + 1, hp.kHighsInf)
        lp.row_lower_ = row_lo
        lp.row_upper_ = np.where(np.isinf(row_hi), hp.kHighsInf, row_hi)
        lp.sense_ = hp.ObjSense.kMaximize
        lp.a_matrix_.format_ = hp.MatrixFormat.kColwise
        lp.a_matrix_.start_ = A.indptr.astype(np.int32)
        lp.a_matrix_.index_ = A.indices.astype(np.int32)
        lp.a_matrix_.value_ = A.data
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n + 1, 7 + n
        h = quality._new_highs()
        h.passModel(lp)
        h.run()
        if h.getModelStatus() != hp.HighsModelStatus.kOptimal:
            return 0.0
        return float(h.getInfo().objective_function_value)
    from scipy.optimize import linprog

    A = A.toarray()
    c = np.r_[np.zeros(n), -1.0]
    res = linprog(c, A_ub=-A[7:], b_ub=np.zeros(n), A_eq=A[:7], b_eq=row_lo[:7],
                  bounds=[(0, None)] * n + [(None, None)], method="highs")
    return float(-res.fun) if res.status == 0 else 0.0


_solvers = threading.local()


def exit_normal(wrenches: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """Unit normal of a supporting hyperplane of ``conv{w_i}`` where the ray along ``direction`` leaves it.

    Parameters
    ----------
    wrenches : (k, 6) ndarray
        Contact wrenches whose hull contains the origin (force closure).
    direction : (6,) ndarray
        The ray's direction (unit).

    Returns
    -------
    (6,) ndarray or None
        ``ŷ`` (unit) with ``ŷ·direction > 0`` from the dual of ``max t s.t. t·direction ∈ conv{w_i}`` (module
        docstring): ``max_i ŷ·w_i`` is an upper bound on ε. None when the LP does not solve.
    """
    w = np.asarray(wrenches, np.float64).reshape(-1, 6)
    u = np.asarray(direction, np.float64).reshape(6)
    k = len(w)
    # columns: λ_i (w_i in rows 0-5, 1 in row 6), then t (−u in rows 0-5); rows 0-5 = 0, row 6 = 1
    A = np.zeros((7, k + 1))
    A[:6, :k] = w.T
    A[6, :k] = 1.0
    A[:6, k] = -u
    rhs = np.r_[np.zeros(6), 1.0]
    if quality.highspy is not None:
        hp = quality.highspy
        lp = hp.HighsLp()
        lp.num_col_, lp.num_row_ = k + 1, 7
        lp.col_cost_ = np.r_[np.zeros(k), 1.0]
        lp.col_lower_ = np.r_[np.zeros(k), -hp.kHighsInf]
        lp.col_upper_ = np.full(k + 1, hp.kHighsInf)
        lp.row_lower_ = rhs
        lp.row_upper_ = rhs
        lp.sense_ = hp.ObjSense.kMaximize
        lp.a_matrix_.format_ = hp.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.arange(0, 7 * (k + 1) + 1, 7, dtype=np.int32)
        lp.a_matrix_.index_ = np.tile(np.arange(7, dtype=np.int32), k + 1)
        lp.a_matrix_.value_ = A.T.ravel()
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = k + 1, 7
        h = getattr(_solvers, "highs", None)
        if h is None:  # one solver per thread, reused: each call passes a whole new model
            h = _solvers.highs = quality._new_highs()
        h.passModel(lp)
        h.run()
        if h.getModelStatus() != hp.HighsModelStatus.kOptimal:
            return None
        y = np.asarray(h.getSolution().row_dual[:6], np.float64)
    else:
        from scipy.optimize import linprog

        res = linprog(np.r_[np.zeros(k), -1.0], A_eq=A, b_eq=rhs, bounds=[(0, None)] * k + [(None, None)],
                      method="highs")
        if res.status != 0:
            return None
        y = np.asarray(res.eqlin.marginals[:6], np.float64)
    n = float(np.linalg.norm(y))
    if not np.isfinite(n) or n == 0.0:
        return None
    y = y / n
    return -y if y @ u < 0 else y  # the dual's sign convention differs between solvers

"""Refinement (paper §9): damped-least-squares IK that brings a candidate's contacts onto the surface.

For each candidate (wrist fixed: only the 21 finger and thumb joints move, algorithm.md A14):

- every contact site of the pose that starts within ``params.ik_too_far`` of the surface gets as target its
  nearest surface point; contacts farther at the start are left alone (the paper's "too far");
- every other site that starts inside the object gets its nearest surface point as target (pushed out);
- targets are chosen once, at the start, and kept fixed (the paper found this looked more natural);
- each iteration takes the DLS step ``Δq = (JᵀJ + λ²I)⁻¹ Jᵀ e`` over the targeted sites, clamps it to
  ``params.ik_max_step`` per joint and the result to the joint limits = anatomical range ∩ captured angles
  ± ``params.ik_limit_window``; a candidate stops when every targeted residual is under ``params.ik_tol``
  or after ``params.ik_max_iter`` iterations.

λ is ``params.ik_damping`` in the units of the Jacobian, metres per radian; with finger Jacobians of a few
cm/rad the step is then a well-damped fraction of the Gauss-Newton step. All candidates are solved together
(batched 21×21 solves), each freezing when it converges or stalls: when its largest targeted residual
improved by less than ``params.ik_stall_tol`` over the last ``params.ik_stall_window`` iterations (a target
out of reach: measured on YCB queries, the residuals settle within ~10 iterations and the remaining ~90
of the budget moved them by tenths of a millimetre). The Jacobians are computed for the sites some
candidate targets only.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..hand import DIGITS

log = logging.getLogger(__name__)


@dataclass
class Refinement:
    """Refined joint angles and residuals of a batch of candidates.

    Attributes
    ----------
    q : (C, 21) refined joint angles, rad
    q0 : (C, 21) starting joint angles
    lower, upper : (C, 21) joint limits used
    targets : (C, S, 3) target of each site (NaN where the site had none), metres
    is_target : (C, S) bool, sites that had a target
    initial_residual, final_residual : (C, S) distances to target (NaN where no target), metres
    iterations : (C,) int, iterations taken
    """

    q: np.ndarray
    q0: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    targets: np.ndarray
    is_target: np.ndarray
    initial_residual: np.ndarray
    final_residual: np.ndarray
    iterations: np.ndarray


def joint_window(limits: np.ndarray, q0: np.ndarray, window: float):
    """Joint limits (C, 21) lower and upper: anatomical ``limits`` (21, 2) ∩ ``q0`` ± ``window``.

    A captured angle outside the anatomical range is kept reachable (the window is widened to include it).
    """
    lo = np.maximum(limits[:, 0], q0 - window)
    hi = np.minimum(limits[:, 1], q0 + window)
    return np.minimum(lo, q0), np.maximum(hi, q0)


def dls_step(J: np.ndarray, e: np.ndarray, active: np.ndarray, damping: float, max_step: float) -> np.ndarray:
    """One damped-least-squares step for a batch.

    Parameters
    ----------
    J : (C, S, 3, D) site Jacobians (d position / d q)
    e : (C, S, 3) target − position
    active : (C, S) bool, rows that count
    damping : λ, in the Jacobian's units
    max_step : largest change of any joint, rad

    Returns
    -------
    dq : (C, D), each component within ±max_step
    """
    C, S, _, D = J.shape
    w = active[..., None, None].astype(np.float64)
    Jm = (J * w).reshape(C, 3 * S, D)
    em = (e * active[..., None]).reshape(C, 3 * S)
    Jt = np.swapaxes(Jm, 1, 2)
    A = Jt @ Jm + (damping ** 2) * np.eye(D)
    b = Jt @ em[..., None]
    dq = np.linalg.solve(A, b)[..., 0]
    return np.clip(dq, -max_step, max_step)


def choose_targets(hand, q0: np.ndarray, wrists: np.ndarray, contact_mask: np.ndarray, shape, params):
    """Targets chosen once at the start.

    Parameters
    ----------
    hand : HandModel
    q0 : (C, 21) ; wrists : (C, 4, 4) in the query's object frame
    contact_mask : (C, S) bool, the pose's contact sites
    shape : QueryShape (its whole-mesh SurfaceQuery gives the nearest surface points)

    Returns
    -------
    targets (C, S, 3) (NaN where none), is_target (C, S) bool, start positions (C, S, 3)
    """
    pos, _ = hand.sites(q0, wrists)
    C, S, _ = pos.shape
    flat = pos.reshape(-1, 3)
    # sites certainly outside and farther than ik_too_far get no target: they skip the exact search
    sd, closest, _, _ = exact_signed_distance(shape, flat, float(params.ik_too_far), return_closest=True)
    closest = np.asarray(closest, np.float64).reshape(C, S, 3)
    sd = np.asarray(sd, np.float64).reshape(C, S)
    dist, inside = np.abs(sd), sd < 0
    is_target = (contact_mask & (dist <= params.ik_too_far)) | inside
    targets = np.where(is_target[..., None], closest, np.nan)
    return targets, is_target, pos


def far_side_exact(shape) -> bool:
    """Whether the side of far points (:meth:`grasplib.proximity.SurfaceQuery.side`, a flood fill) is the
    exact distance's sign: the whole query mesh is closed and consistently wound outward (a volume)."""
    mesh = getattr(shape, "mesh", None)
    return bool(mesh is not None and getattr(shape, "closed", False) and mesh.is_volume)


def exact_signed_distance(shape, x: np.ndarray, reach: float, return_closest: bool = False,
                          normals: str = "face"):
    """The exact signed distance to the whole query mesh (``shape.surface.signed_distance``) of every point of
    ``x`` (n, 3) that is inside the object or within ``reach`` (m) of it; on a closed mesh
    (:func:`far_side_exact`) the points certainly outside and farther get ``+inf`` (closest point NaN, face
    -1, normal NaN) without the costly search
    (:meth:`~grasplib.proximity.SurfaceQuery.signed_distance_near`). Callers use the values only within
    ``reach`` or inside, where both agree exactly.

    Returns
    -------
    sd (n,), or with ``return_closest`` ``(sd, points (n, 3), face (n,), normal (n, 3))``
    """
    if far_side_exact(shape):
        return shape.surface.signed_distance_near(x, reach, return_closest=return_closest, normals=normals)
    return shape.surface.signed_distance(x, return_closest=return_closest, normals=normals)


def refine(hand, q0: np.ndarray, wrists: np.ndarray, contact_mask: np.ndarray, shape, params,
           targets: tuple | None = None, stall: bool = True) -> Refinement:
    """Refine a batch of candidates by DLS IK (see the module docstring).

    Parameters
    ----------
    hand : HandModel (``sites``, ``site_jacobian``, ``limits``)
    q0 : (C, 21) captured joint angles, rad
    wrists : (C, 4, 4) candidate wrist poses in the query's object frame (kept fixed)
    contact_mask : (C, S) bool, the pose's contact sites
    shape : QueryShape
    params : Params
    targets : optional precomputed ``(targets, is_target)`` (testing; otherwise :func:`choose_targets`)
    stall : stop a candidate that stalled (``params.ik_stall_tol``, ``ik_stall_window``); False: run to
        ``ik_tol`` or ``ik_max_iter`` only (the reference path)

    Returns
    -------
    Refinement
    """
    q0 = np.atleast_2d(np.asarray(q0, np.float64))
    wrists = np.asarray(wrists, np.float64).reshape(-1, 4, 4)
    C = len(q0)
    lower, upper = joint_window(np.asarray(hand.limits, np.float64), q0, params.ik_limit_window)
    if targets is None:
        tgt, is_target, _ = choose_targets(hand, q0, wrists, contact_mask, shape, params)
    else:
        tgt, is_target = targets
    tgt0 = np.where(is_target[..., None], tgt, 0.0)
    q = np.clip(q0.copy(), lower, upper)
    iters = np.zeros(C, np.int64)
    running = is_target.any(axis=1)

    def residual(qq, ww, tt, act):
        pos, _ = hand.sites(qq, ww)
        e = (tt - pos) * act[..., None]
        return e, np.linalg.norm(e, axis=-1)

    e, r = residual(q, wrists, tgt0, is_target)
    r0 = np.where(is_target, r, np.nan)
    used = np.flatnonzero(is_target.any(axis=0))  # sites some candidate targets: the only Jacobian rows
    history = []
    window, stall_tol = int(params.ik_stall_window), float(params.ik_stall_tol)
    for it in range(int(params.ik_max_iter)):
        rmax = np.max(r, axis=1, initial=0.0)
        running &= rmax >= params.ik_tol
        if stall:
            history.append(rmax)
            if it >= window:
                running &= history[it - window] - rmax >= stall_tol
        if not running.any():
            break
        idx = np.flatnonzero(running)
        J = hand.site_jacobian(q[idx], wrists[idx], sites=used)
        dq = dls_step(J, e[idx][:, used], is_target[idx][:, used], params.ik_damping, params.ik_max_step)
        q[idx] = np.clip(q[idx] + dq, lower[idx], upper[idx])
        iters[idx] += 1
        e[idx], r[idx] = residual(q[idx], wrists[idx], tgt0[idx], is_target[idx])
    rf = np.where(is_target, r, np.nan)
    return Refinement(q, q0, lower, upper, tgt, is_target, r0, rf, iters)


# ----------------------------------------------------------------------------------------------------------
# Collision-aware settling (issue 11, item 2)
# ----------------------------------------------------------------------------------------------------------

#: finger chains of the hand, in DOF-name prefixes: each closes along its flexion DOFs
FINGERS = DIGITS

#: sweep steps measured at a time per finger (:func:`settle`): a finger's sweep usually stops within a few
#: steps of s = 0, and each block is one search of the field (fewer, larger blocks search points not read)
_SWEEP_BLOCK = 4


@dataclass
class Settling:
    """Joint angles and wrist poses after :func:`settle`, and what it did.

    Attributes
    ----------
    q : (C, 21) rad ; wrists : (C, 4, 4) in the query's object frame
    penetration : (C,) m, deepest skin point (``hand.skin``) after settling, exact below
        ``params.refine_reach``
    wrist_shift : (C,) m, how far the wrist moved in total
    finger_state : (C, 5) str per finger of :data:`FINGERS`: "touch" (closed onto the surface), "free" (no
        contact in the sweep: left as it was), "opened" (opened out of the object onto it), "stuck" (inside
        the object however far it opens, before any wrist correction could free it)
    rounds : (C,) int, rounds of wrist correction + finger sweep taken
    """

    q: np.ndarray
    wrists: np.ndarray
    penetration: np.ndarray
    wrist_shift: np.ndarray
    finger_state: np.ndarray
    rounds: np.ndarray


def _finger_groups(hand):
    """Per finger of :data:`FINGERS`: its flexion DOF indices and the indices of its capsules."""
    names = list(hand.dof_names)
    seg_names = list(hand.segment_names)
    cap_seg = np.asarray(hand.capsule_segment)
    flex, caps = [], []
    for f in FINGERS:
        flex.append(np.array([i for i, n in enumerate(names) if n.startswith(f + "_") and n.endswith("_flex")],
                             np.int64))
        caps.append(np.flatnonzero(np.isin(cap_seg, [i for i, n in enumerate(seg_names) if n.startswith(f + "_")])))
    return flex, caps


class CapsuleAxes:
    """Points along every collision capsule's axis, at most ``spacing`` apart (ends included), for batches.

    The skin's depth in the object is ``radius − sd(axis point)`` at the deepest axis point: with the
    points ~2 mm apart this is the hand-in-object depth :func:`grasplib.evaluate.check_grasp` measures
    (``eval_skin_spacing``), edges and corners of the object included (the distance from an axis point is
    to the nearest surface element). Capsule lengths do not change with the pose, so the parameters along
    each axis are fixed once.
    """

    def __init__(self, hand, spacing: float):
        a, b, r = hand.capsules(hand.zero_pose)
        L = np.linalg.norm(b - a, axis=1)
        n = np.maximum(2, np.ceil(L / spacing).astype(np.int64) + 1)
        self.capsule = np.repeat(np.arange(len(r)), n)  # (k,) capsule of each point
        self.t = np.concatenate([np.linspace(0.0, 1.0, m) for m in n])
        self.radius = np.asarray(r, np.float64)[self.capsule]
        self.hand = hand

    def points(self, q, wrists, sub=None) -> np.ndarray:
        """(n, k, 3) axis points of poses ``q`` (n, 21) with wrists (n, 4, 4); of the points ``sub`` (indices)
        only when given (the same values as ``points(q, wrists)[:, sub]``)."""
        a, b, _ = self.hand.capsules(q, wrists)
        cap, t = (self.capsule, self.t) if sub is None else (self.capsule[sub], self.t[sub])
        a, b = a[:, cap], b[:, cap]
        return a + t[None, :, None] * (b - a)

    def of(self, capsules) -> np.ndarray:
        """Indices of the axis points of the given capsules."""
        return np.flatnonzero(np.isin(self.capsule, capsules))


def skin_signed_distance(shape, x: np.ndarray, reach: float, return_normal: bool = False, exact: bool = True):
    """Signed distance (m, > 0 outside) of points ``x`` (..., 3) to the whole query mesh, good below
    ``reach`` (m, a scalar or one per point); farther points get a value beyond ±``reach``.

    ``exact``: :meth:`grasplib.proximity.SurfaceQuery.signed_distance` with ``clip=reach`` (~15 µs a point
    near a YCB scan). Otherwise the certain voxel bounds (:attr:`QueryShape.bounds`, ~0.4 µs a point) settle
    the points certainly farther than ``reach`` and the approximate field (:attr:`QueryShape.field`, nearest
    oriented sample: its distance, signed by its normal; errors up to about the sample spacing, ~1 mm at the
    default density) measures the rest: the settling's sweeps use it. With ``return_normal`` also an outward normal
    at each point's nearest surface point (NaN where none was measured).
    """
    x = np.asarray(x, np.float64)
    flat = x.reshape(-1, 3)
    if exact:
        clip = float(np.max(reach))
        if return_normal:
            sd, _, _, nrm = shape.surface.signed_distance(flat, return_closest=True, clip=clip)
            return sd.reshape(x.shape[:-1]), nrm.reshape(x.shape)
        return shape.surface.signed_distance(flat, clip=clip).reshape(x.shape[:-1])
    fd = FieldDistances(shape, x, reach)
    fd.measure()
    return (fd.sd.reshape(x.shape[:-1]), fd.normal.reshape(x.shape)) if return_normal else fd.sd.reshape(x.shape[:-1])


class FieldDistances:
    """:func:`skin_signed_distance` (``exact=False``) of points ``x`` (..., 3), measured in parts: the certain
    bounds settle every point at once, the approximate field's search runs on the points asked for
    (:meth:`measure`). Each value is the one a single call over all the points gives: a point's search is its
    own, and its radius (``min(field_reach, 1.5 × the largest reach of the unsettled points)``) is fixed here
    from all of them. The settling's sweep asks only for the poses its decisions read. ``interval``: the
    points' ``(lo, hi)`` of :meth:`grasplib.proximity.DistanceBounds.sd_interval` when already computed
    (the pruning's), used on a closed mesh instead of computing them again.

    Attributes
    ----------
    sd : (n,) signed distances, m (NaN where not measured yet)
    normal : (n, 3) outward normal at each point's nearest sample (NaN where none was measured)
    """

    def __init__(self, shape, x: np.ndarray, reach, interval: tuple | None = None):
        flat = np.asarray(x, np.float64).reshape(-1, 3)
        n = len(flat)
        self.shape, self.n = shape, n
        self.sd = np.full(n, np.nan)
        rest = np.ones(n, bool)
        reach = np.broadcast_to(np.asarray(reach, np.float64), np.asarray(x).shape[:-1]).reshape(-1)
        bounds = shape.bounds
        sd = self.sd
        if bounds is not None:
            if shape.closed:
                lo, hi = (bounds.sd_interval(flat) if interval is None else
                          (np.reshape(interval[0], -1), np.reshape(interval[1], -1)))
                far, deep = lo > reach, hi < -reach
                sd[far], sd[deep] = lo[far], hi[deep]
                rest = ~(far | deep)
            else:
                _, lower = bounds.bounds(flat)
                far = lower > reach
                sd[far] = lower[far]
                rest = ~far
        self.todo = rest  # points still to search
        # only the points left to search are kept (a copy: the caller's points can go; a measurement may
        # come long after, the pipeline's clustering asks for a few poses' rows of thousands)
        self._open = np.flatnonzero(rest)  # sorted
        self._xo = flat[self._open]
        self._nrm = None  # (len(_open), 3) normals of the searched points, made on the first search
        self.ub = min(float(shape.field_reach), 1.5 * float(reach[rest].max())) if rest.any() else 0.0

    @property
    def normal(self) -> np.ndarray:
        """(n, 3) outward normal at each point's nearest sample (NaN where none was measured)."""
        out = np.full((self.n, 3), np.nan)
        if self._nrm is not None:
            out[self._open] = self._nrm
        return out

    def measure(self, want: np.ndarray | None = None) -> None:
        """Search the field for the points ``want`` not measured yet: (n,) bool, or the points' indices ((p,)
        int, increasing: a few points of many cost only theirs); None: every point."""
        if want is not None and np.asarray(want).dtype.kind in "iu":
            want = np.asarray(want, np.int64)
            pick = want[self.todo[want]]
            self.todo[pick] = False
        else:
            sel = self.todo if want is None else self.todo & np.asarray(want, bool).reshape(-1)
            pick = np.flatnonzero(sel)
            self.todo = self.todo & ~sel
        if not len(pick):
            return
        field = self.shape.field
        at = np.searchsorted(self._open, pick)  # the picked points' rows of the kept ones
        xr = self._xo[at]
        # the thread count per search (the field is shared by the poses' threads)
        d, i = field.nearest(xr, self.ub, self.shape.threads(len(xr)))
        found = i < len(field.points)
        ic = np.where(found, i, 0)
        nr = field.normals[ic]
        # the distance to the nearest sample, signed by its normal: within ~the sample spacing of the true
        # distance near the surface, and much closer to it than the tangent-plane distance ``(x − q)·n`` a
        # centimetre away (capsule axes) near edges and corners
        side = np.einsum("ij,ij->i", xr - field.points[ic], nr)
        self.sd[pick] = np.where(found, np.where(side < 0, -d, d), np.inf)
        if self._nrm is None:
            self._nrm = np.full((len(self._open), 3), np.nan)
        self._nrm[at[found]] = nr[found]


def settle(hand, q: np.ndarray, wrists: np.ndarray, shape, params) -> Settling:
    """Bring each candidate's skin out of the object while its fingers stay on it (GraspIt-style).

    After the contact IK (:func:`refine`) the fingers reach their recorded contacts, but nothing keeps the
    rest of the skin out of the object: measured on the YCB scans, the top candidates went 7 mm deep (median)
    and up to 11 mm. The skin is the hand's collision capsules, measured along their axes every
    ``params.refine_axis_spacing`` (:class:`CapsuleAxes`: depth = radius − signed distance of the axis), as
    the final check measures it. Each round, batched over candidates:

    1. **wrist correction**: the axis points deeper than ``params.refine_penetration`` that finger motion
       cannot free (the palm's, and those of fingers found "stuck" in the previous sweep) push the wrist out
       along the depth-weighted mean of the surface normals at their nearest surface points, by the largest
       depth along it (of the points whose normal is within 60° of it) less the allowed penetration plus
       ``params.refine_clearance`` (at most ``params.refine_wrist_max`` in all);
    2. **finger sweep**: each finger moves along its flexion DOFs together (``q_f + s``, clipped to the
       anatomical range), s on a grid of ``params.refine_sweep_step`` within ±``params.refine_sweep``. The
       finger's deepest point ``m_f(s)`` decides: a finger within ``params.refine_penetration`` at s = 0
       closes while it stays within it (onto the surface: "touch"; if it meets nothing within
       ``params.contact_threshold`` it stays at s = 0: "free"); one deeper opens to the first s within it
       ("opened"), or, when no s is, takes its least deep s and counts as "stuck" (the next round's wrist
       correction frees it). The step where the limit is crossed is bisected (``params.refine_bisect``
       times) so the finger ends just within it.

    Rounds stop when no point is deeper than the limit, or after ``params.refine_rounds``. Distances come
    from the fast path of :func:`skin_signed_distance` (voxel bounds + nearest oriented sample); the final
    verdict is the caller's (the query runs :func:`grasplib.evaluate.check_grasps`).

    Parameters
    ----------
    hand : HandModel
    q : (C, 21) joint angles after the contact IK, rad
    wrists : (C, 4, 4) wrist poses in the query's object frame
    shape : QueryShape
    params : Params

    Returns
    -------
    Settling (``penetration``: the fast estimate of the deepest axis point after settling)
    """
    q = np.array(np.atleast_2d(q), np.float64)
    W = np.array(np.asarray(wrists, np.float64).reshape(-1, 4, 4))
    C = len(q)
    limit = float(params.refine_penetration)
    lo, hi = np.asarray(hand.limits, np.float64).T
    flex, caps = _finger_groups(hand)
    axes = CapsuleAxes(hand, float(params.refine_axis_spacing))
    finger_pts = [axes.of(c) for c in caps]
    palm_pts = np.setdiff1d(np.arange(len(axes.t)), np.concatenate(finger_pts))
    rad = axes.radius
    # distances beyond a point's capsule radius plus the contact band need not be exact
    reach = rad + 2.0 * max(float(params.contact_threshold), limit)
    fingers_all = np.concatenate(finger_pts)
    ends = np.cumsum([len(ix) for ix in finger_pts])
    local = [np.arange(e - len(ix), e) for e, ix in zip(ends, finger_pts)]  # each finger's within fingers_all
    F = len(FINGERS)
    sweep = float(params.refine_sweep)
    n_side = max(1, round(sweep / float(params.refine_sweep_step)))
    s_grid = np.linspace(-sweep, sweep, 2 * n_side + 1)  # (G,), s_grid[n_side] == 0
    G, i0 = len(s_grid), n_side
    shift = np.zeros(C)
    state = np.full((C, F), "free", dtype=object)
    stuck = np.zeros((C, F), bool)
    rounds = np.zeros(C, np.int64)
    todo = np.ones(C, bool)

    def clearance(qq, ww, normals=False, sub=None):
        """(n, k) signed clearance of the capsule surface at each axis point (m; < 0: inside the object),
        of the points ``sub`` only when given."""
        x = axes.points(qq, ww, sub)
        r, rc = (rad, reach) if sub is None else (rad[sub], reach[sub])
        if normals:
            sd, nrm = skin_signed_distance(shape, x, rc, return_normal=True, exact=False)
            return sd - r, nrm
        return skin_signed_distance(shape, x, rc, exact=False) - r

    col_finger = np.repeat(np.arange(F), [len(ix) for ix in local])  # finger of each of fingers_all's points
    # a spread fifth of each finger's points, measured first: a finger with one of them deeper than the limit
    # is too deep there whatever the others (most of the sweep's choices only ask whether it is)
    probe = np.zeros(len(fingers_all), bool)
    for ix in local:
        if len(ix):
            probe[ix[np.round(np.linspace(0, len(ix) - 1, max(1, len(ix) // 5))).astype(np.int64)]] = True

    def minima(fd, want, exact):
        """(p, F) each finger's smallest clearance over the points of ``fd`` (p poses × fingers_all), for the
        (pose, finger) pairs ``want`` (p, F) (NaN elsewhere); without ``exact`` a pair found deeper than the
        limit by its probe points is ``-inf`` (its other points not searched)."""
        cols = want[:, col_finger]
        shape2 = (len(want), len(fingers_all))
        deep = np.zeros(want.shape, bool)
        if not exact:
            fd.measure(cols & probe)
            cl = fd.sd.reshape(shape2) - rad[fingers_all]
            for j, ix in enumerate(local):
                deep[:, j] = (cl[:, ix[probe[ix]]] < -limit).any(axis=1)
            cols = cols & ~deep[:, col_finger]
        fd.measure(cols)
        cl = fd.sd.reshape(shape2) - rad[fingers_all]
        # a finger the hand model does not name (an imported hand) has no points: never in the way
        out = np.stack([cl[:, ix].min(axis=1, initial=np.inf) for ix in local], axis=1)
        return np.where(want, np.where(deep, -np.inf, out), np.nan)

    def finger_min(qq, ww, want=None):
        """(n, F) each finger's smallest clearance (the sweep moves fingers only: the palm is left out), with
        the values of a full call; with ``want`` ((n, F) bool) only those are measured (NaN elsewhere) and a
        finger found deeper than the limit by its probe points is ``-inf``."""
        x = axes.points(qq, ww, fingers_all)
        fd = FieldDistances(shape, x, reach[fingers_all])
        if want is None:
            return minima(fd, np.ones((len(x), F), bool), True)
        return minima(fd, want, False)

    def sweep_min(qs, ww):
        """(n, F, G) each finger's smallest clearance at each sweep step of poses ``qs`` (n, G, 21) with
        wrists ``ww`` (n, 4, 4), measured only where the sweep's choice below reads it (NaN elsewhere):
        upward from s = 0 to the first step too deep (all of them when none is), and for a finger too deep
        at s = 0 downward to the first admissible step (every step when none is: it takes its least deep).
        The steps go in blocks of ``_SWEEP_BLOCK``; a step found too deep by the finger's probe points is
        ``-inf`` (only whether it is too deep is read), except for the fingers stuck at every step, whose
        least deep step is taken (measured in full). The values read are those of a full sweep."""
        n = len(qs)
        x = axes.points(qs.reshape(-1, hand.n_dof), np.repeat(ww, G, axis=0), fingers_all)  # (n·G, k, 3)
        fd = FieldDistances(shape, x, reach[fingers_all])
        m = np.full((n, F, G), np.nan)
        done = np.zeros((n, F, G), bool)
        g = np.arange(G)

        def measure(need, exact=False):
            if not exact:
                need = need & ~done
            if not need.any():
                return
            mm = minima(fd, np.swapaxes(need, 1, 2).reshape(n * G, F), exact)
            m[need] = np.swapaxes(mm.reshape(n, G, F), 1, 2)[need]
            done[:] |= need

        nxt = np.full((n, F), i0)  # upward: the next step to measure
        up = np.ones((n, F), bool)
        while up.any():
            measure(up[..., None] & (g >= nxt[..., None]) & (g < nxt[..., None] + _SWEEP_BLOCK))
            nxt = np.minimum(nxt + _SWEEP_BLOCK, G)
            failed = (done & ~(m >= -limit))[:, :, i0:].any(axis=2)
            up &= ~failed & (nxt < G)
        deep0 = ~(m[:, :, i0] >= -limit)
        nxt = np.full((n, F), i0 - 1)  # downward from s = 0 for the fingers too deep there
        down = deep0.copy()
        while down.any():
            measure(down[..., None] & (g <= nxt[..., None]) & (g > nxt[..., None] - _SWEEP_BLOCK))
            nxt = nxt - _SWEEP_BLOCK
            found = (done & (m >= -limit))[:, :, :i0].any(axis=2)
            down &= ~found & (nxt >= 0)
        stuck_now = deep0 & ~(done & (m >= -limit))[:, :, :i0].any(axis=2)
        # their least deep step is taken: every step, every point
        measure(np.broadcast_to(stuck_now[..., None], (n, F, G)), exact=True)
        return m

    for rnd in range(int(params.refine_rounds)):
        idx = np.flatnonzero(todo)
        if not len(idx):
            break
        rounds[idx] += 1
        # 1. wrist correction from the points fingers cannot free
        x = axes.points(q[idx], W[idx])
        fixed = np.zeros(x.shape[:-1], bool)
        fixed[:, palm_pts] = True
        for j in range(F):
            fixed[:, finger_pts[j]] |= stuck[idx, j][:, None]
        # only the fixed points push the wrist: the others are not searched (NaN, read as no depth)
        fd = FieldDistances(shape, x, reach)
        fd.measure(fixed)
        cl, nrm = fd.sd.reshape(x.shape[:-1]) - rad, fd.normal.reshape(x.shape)
        depth = np.where(fixed & (cl < -limit) & np.isfinite(nrm[..., 0]), -cl, 0.0)
        nrm = np.nan_to_num(nrm)
        for r, c in enumerate(idx):
            if not depth[r].any():
                continue
            d = depth[r]
            u = (d[:, None] * nrm[r]).sum(axis=0)
            if np.linalg.norm(u) < 1e-12:
                continue
            u /= np.linalg.norm(u)
            # the depth along u of the points that moving along u frees (a point whose nearest surface faces
            # elsewhere, e.g. a side face near an edge, is freed by its neighbours' motion)
            along = nrm[r] @ u
            use = (d > 0) & (along >= 0.5)
            if not use.any():
                continue
            step = float(np.max(d[use] / along[use])) - limit + float(params.refine_clearance)
            step = min(step, float(params.refine_wrist_max) - shift[c])
            log.debug("settle round %d, candidate %d: wrist moved %.2f mm along %s", rnd, c, 1e3 * max(step, 0.0),
                      np.round(u, 3))
            if step > 0:
                W[c, :3, 3] += step * u
                shift[c] += step
        # 2. finger sweep: every finger at every s of the grid at once (fingers move independently)
        qs = np.repeat(q[idx][:, None, :], G, axis=1)  # (n, G, 21)
        for j in range(F):
            qs[:, :, flex[j]] += s_grid[None, :, None]
        qs = np.clip(qs, lo, hi)
        m = sweep_min(qs, W[idx])  # (n, F, G)
        ok = m >= -limit
        # closing from s = 0: the last grid step of the run of admissible steps starting at s = 0
        run = np.cumprod(ok[:, :, i0:], axis=2).astype(bool)
        up_last = i0 + run.sum(axis=2) - 1  # (n, F); i0 - 1 when s = 0 itself is too deep
        m_run = np.where(run, m[:, :, i0:], np.inf)
        touched = m_run.min(axis=2) <= params.contact_threshold
        # a finger that touches but never reaches the limit within the sweep closes to where it is nearest
        up_last = np.where(up_last == G - 1, i0 + np.argmin(m_run, axis=2), up_last)
        # opening from s = 0: the first admissible step below it
        below = ok[:, :, :i0][:, :, ::-1]  # nearest to 0 first
        has_below = below.any(axis=2)
        down_first = i0 - 1 - np.argmax(below, axis=2)
        start_ok = ok[:, :, i0]
        pick = np.where(start_ok, np.where(touched, up_last, i0),
                        np.where(has_below, down_first, np.argmax(m, axis=2)))
        st = np.where(start_ok, np.where(touched, "touch", "free"),
                      np.where(has_below, "opened", "stuck")).astype(object)
        # bisect between the chosen step (admissible) and the next one up (not: closing stopped there, or
        # opening found nothing admissible between it and s = 0) so the finger ends just within the limit
        a = s_grid[pick]
        b = s_grid[np.minimum(pick + 1, G - 1)]
        nxt = np.minimum(pick + 1, G - 1)
        m_next = np.take_along_axis(m, nxt[..., None], axis=2)[..., 0]
        bis = ((st == "touch") | (st == "opened")) & (pick < G - 1) & (m_next < -limit)
        for _ in range(int(params.refine_bisect)):
            if not bis.any():
                break
            mid = np.where(bis, 0.5 * (a + b), a)
            qm = q[idx].copy()
            for j in range(F):
                qm[:, flex[j]] += mid[:, j][:, None]
            mm = finger_min(np.clip(qm, lo, hi), W[idx], want=bis)  # only the bisected fingers are read
            good = mm >= -limit
            a = np.where(bis & good, mid, a)
            b = np.where(bis & ~good, mid, b)
        for j in range(F):
            q[idx[:, None], flex[j][None, :]] += a[:, j][:, None]
        q[idx] = np.clip(q[idx], lo, hi)
        state[idx] = st
        stuck[idx] = st == "stuck"
        deep = clearance(q[idx], W[idx]).min(axis=1) < -limit
        todo[idx] = deep & (shift[idx] < float(params.refine_wrist_max) - 1e-9)
    thumb_pts = finger_pts[0]
    # a spread fifth of the thumb's points, measured first in the thumb's search: a pose with one of them
    # deeper than the limit cannot be chosen, whatever the others (about half the poses turn into the object)
    probe = np.zeros(len(thumb_pts), bool)
    if len(thumb_pts):
        probe[np.round(np.linspace(0, len(thumb_pts) - 1, max(1, len(thumb_pts) // 5))).astype(np.int64)] = True

    def thumb_clearance(qq, ww):
        x = axes.points(qq, ww, thumb_pts)
        fd = FieldDistances(shape, x, reach[thumb_pts])
        fd.measure(np.broadcast_to(probe, x.shape[:-1]))
        r = rad[thumb_pts]
        too_deep = (fd.sd.reshape(x.shape[:-1])[:, probe] - r[probe] < -limit).any(axis=1)
        fd.measure(np.broadcast_to(~too_deep[:, None], x.shape[:-1]))
        return fd.sd.reshape(x.shape[:-1]) - r, fd.normal.reshape(x.shape), too_deep

    if params.refine_thumb_steps > 1:
        q, moved = _oppose_thumb(hand, q, W, axes, clearance, finger_pts, palm_pts, flex[0], s_grid, params,
                                 thumb_clearance if len(thumb_pts) else None)
        state[moved, 0] = "touch"
    pen = np.maximum(0.0, -clearance(q, W).min(axis=1))
    return Settling(q, W, pen, shift, state, rounds)


def _push_directions(cl, nrm, groups, reach):
    """(n, g, 3) push direction (−outward normal at the nearest surface point) of each group's closest axis
    point, and (n, g) whether the group touches (its smallest clearance within ``reach``)."""
    out = np.zeros(cl.shape[:1] + (len(groups), 3))
    touch = np.zeros((len(cl), len(groups)), bool)
    rows = np.arange(len(cl))
    for j, ix in enumerate(groups):
        if not len(ix):  # a finger an imported hand does not name: it pushes nowhere and touches nothing
            continue
        k = ix[np.argmin(cl[:, ix], axis=1)]
        out[:, j] = -np.nan_to_num(nrm[rows, k])
        touch[:, j] = (cl[rows, k] <= reach) & np.isfinite(nrm[rows, k, 0])
    return out, touch


def _opposition(push, touch):
    """(n,) largest angle (rad) between the thumb's push (group 0) and a touching other group's; 0 when the
    thumb or every other group is off."""
    cos = np.einsum("nj,ngj->ng", push[:, 0], push[:, 1:])
    cos = np.where(touch[:, 1:] & touch[:, :1], cos, 1.0)
    return np.arccos(np.clip(cos.min(axis=1), -1.0, 1.0))


def _oppose_thumb(hand, q, W, axes, clearance, finger_pts, palm_pts, thumb_flex, s_grid, params,
                  thumb_clearance=None):
    """Turn the thumb to oppose the other contacts where it does not (the check's "thumb" verdict).

    For candidates whose thumb push (−normal at the thumb's closest point) is less than
    ``params.eval_thumb_opposition`` + ``params.refine_thumb_margin`` from every touching finger's and the
    palm's, the thumb's CMC ab/adduction is offset over ``params.refine_thumb_steps`` values within
    ±``params.refine_thumb_abduction`` and, for each, the thumb's flexion swept as in :func:`settle`; among the
    thumb poses within ``params.refine_penetration`` that touch, the most opposing is taken if it opposes more
    than the thumb did (ties: the smaller change). The check decides as ever.

    ``thumb_clearance(qq, ww)``, when given, measures the thumb poses: ``(clearance (n, k), normals (n, k, 3),
    too_deep (n,) bool)``, a pose known deeper than the limit left partly measured (it cannot be chosen).

    Returns the new joint angles and the (C,) bool of candidates whose thumb moved.
    """
    limit = float(params.refine_penetration)
    band = float(params.contact_threshold)
    lo, hi = np.asarray(hand.limits, np.float64).T
    thumb_pts = finger_pts[0]
    moved = np.zeros(len(q), bool)
    if not len(thumb_pts) or "thumb_cmc_add" not in hand.dof_names:  # an imported hand without our thumb
        return q, moved
    groups = [thumb_pts] + [ix for ix in finger_pts[1:]] + [palm_pts]
    cl, nrm = clearance(q, W, normals=True)
    push, touch = _push_directions(cl, nrm, groups, band)
    ang = _opposition(push, touch)
    need = np.flatnonzero(ang < float(params.eval_thumb_opposition) + float(params.refine_thumb_margin))
    if not len(need):
        return q, moved
    add = hand.dof_index("thumb_cmc_add")
    offs = np.linspace(-1.0, 1.0, int(params.refine_thumb_steps)) * float(params.refine_thumb_abduction)
    s_thumb = s_grid[::2]  # a coarser flexion sweep: the choice is among poses, the check measures
    A, S = len(offs), len(s_thumb)
    n = len(need)
    qq = np.repeat(q[need][:, None, None, :], A, axis=1).repeat(S, axis=2)  # (n, A, S, 21)
    qq[..., add] += offs[None, :, None]
    qq[..., thumb_flex] += s_thumb[None, None, :, None]
    qq = np.clip(qq, lo, hi).reshape(-1, hand.n_dof)
    Wr = np.repeat(W[need], A * S, axis=0)
    # only the thumb moves: its points are measured, the others' push directions are those found above
    if thumb_clearance is None:
        clt, nrt = clearance(qq, Wr, normals=True, sub=thumb_pts)
        too_deep = np.zeros(len(qq), bool)
    else:
        clt, nrt, too_deep = thumb_clearance(qq, Wr)
    rows = np.arange(len(qq))
    k = np.argmin(np.where(too_deep[:, None], np.inf, clt), axis=1)
    ok = ~too_deep & (clt.min(axis=1) >= -limit)
    t_touch = (clt[rows, k] <= band) & np.isfinite(nrt[rows, k, 0])
    t_push = -np.nan_to_num(nrt[rows, k])  # (n·A·S, 3)
    others = np.repeat(push[need, 1:], A * S, axis=0)
    o_touch = np.repeat(touch[need, 1:], A * S, axis=0)
    cos = np.where(o_touch, np.einsum("mj,mgj->mg", t_push, others), 1.0).min(axis=1)
    a_new = np.where(ok & t_touch, np.arccos(np.clip(cos, -1.0, 1.0)), -1.0).reshape(n, A * S)
    change = (np.abs(offs)[:, None] + np.abs(s_thumb)[None, :]).reshape(-1)
    best = np.lexsort((np.broadcast_to(change, a_new.shape), -a_new), axis=1)[:, 0]
    gain = a_new[np.arange(n), best] > ang[need] + 1e-6
    qq = qq.reshape(n, A * S, hand.n_dof)
    q = q.copy()
    q[need[gain]] = qq[np.flatnonzero(gain), best[gain]]
    moved[need[gain]] = True
    log.debug("thumb opposition: %d of %d candidates below the threshold, %d turned", n, len(q), int(gain.sum()))
    return q, moved

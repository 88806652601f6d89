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
    sd, closest, _, _ = shape.surface.signed_distance(flat, return_closest=True)
    closest = np.asarray(closest, np.float64).reshape(C, S, 3)
    sd = np.asarray(sd, np.float64).reshape(C, S)
    dist, inside = np.abs(sd), sd < 0
    is_target = (contact_mask & (dist <= params.ik_too_far)) | inside
    targets = np.where(is_target[..., None], closest, np.nan)
    return targets, is_target, pos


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

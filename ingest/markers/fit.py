"""Fitting the hand model to 3-D points on it: wrist pose + joint angles per frame, bounded least squares.

The points are markers (optical capture: a marker sits on a segment at an offset) or joint centres
(joint-position captures); both are *sites* of a copy of the hand (``marker:<name>``), so positions and
their analytic Jacobians come from :class:`grasplib.hand.HandModel`. A subject's hand is the model scaled
by ``s`` about the wrist, so a site at hand-frame position ``p(q)`` on the unit hand is at ``s p(q)``.

Per frame the unknowns are ``x = (ω, t, q)``: the wrist rotation ``R = exp([ω]) R0`` (``R0`` the warm start),
its position ``t`` and the 21 joint angles, bounded by the hand's limits. Residuals (metres):

- markers: ``√w_m (R s p_m(q) + t − y_m)`` for every marker seen in the frame (missing ones drop out);
- smoothness: the change from the previous frame's solution, ``(t − t_prev) σ/σ_t``, ``ω σ/σ_r``,
  ``(q − q_prev) σ/σ_r``, where σ = ``Params.marker_fit_sigma`` and ``σ_t``, ``σ_r`` are the movement a
  frame allows (``marker_smooth_speed`` / rate, ``marker_smooth_angular_speed`` / rate);
- posture prior: ``q σ/σ_q`` (``marker_posture_sigma``), weak, so that DOF no marker constrains stay put;
- optionally non-penetration: ``min(sd(site), 0) σ/σ_p`` for every contact site against an object (the soft
  object clamp of :mod:`ingest.markers.grasps`).

The Jacobian is analytic: ``∂p/∂t = I``, ``∂p/∂ω = −[R s p]× J_l(ω)`` (``J_l`` the left Jacobian of SO(3),
exact for any ω), ``∂p/∂q = s R J_site``, ``∂p/∂s = R p``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from grasplib.geometry import kabsch, skew
from grasplib.hand import HandModel

from .markerset import marker_hand_definition

log = logging.getLogger(__name__)

__all__ = ["PointFitter", "FrameFit", "so3_exp", "so3_left_jacobian"]

N_POSE = 6


def so3_exp(w) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    w = np.asarray(w, np.float64)
    return Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(w.shape[:-1] + (3, 3))


def so3_left_jacobian(w) -> np.ndarray:
    """Left Jacobian (3, 3) of SO(3) at rotation vector ``w``: exp(w + δ) ≈ exp(J_l(w) δ) exp(w)."""
    w = np.asarray(w, np.float64)
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K))


@dataclass
class FrameFit:
    """The fit of one frame: ``q`` (21,) rad, ``wrist`` (4, 4) in the points' frame, per-marker residual
    (M,) metres (NaN = the marker was not seen), and whether the solver converged."""

    frame: int
    q: np.ndarray
    wrist: np.ndarray
    residuals: np.ndarray
    success: bool
    cost: float


class PointFitter:
    """Fits one hand, with named points on its segments, to observed 3-D positions of those points.

    Parameters
    ----------
    hand : the base hand model (scale 1)
    markers : sequence of :class:`~ingest.markers.markerset.HandMarker` (segment + offset at scale 1)
    params : :class:`grasplib.params.Params` (``marker_*`` fields)
    scale : the subject's scale ``s`` (lengths of the hand times ``s``)
    rate : frames per second of the capture (for the smoothness term)
    """

    def __init__(self, hand: HandModel, markers, params, scale: float = 1.0, rate: float = 100.0):
        self.hand = hand
        self.markers = tuple(markers)
        self.params = params
        self.scale = float(scale)
        self.rate = float(rate)
        self.model = HandModel.from_definition(marker_hand_definition(hand, self.markers, 1.0),
                                               source=f"{hand.name} + markers")
        self.idx = np.arange(hand.n_sites, hand.n_sites + len(self.markers))
        self.weights = np.array([m.weight for m in self.markers])
        self.names = tuple(m.name for m in self.markers)
        self.palm = np.array([hand.segment_index(m.segment) == 0 for m in self.markers])
        self.lo, self.hi = hand.limits[:, 0].copy(), hand.limits[:, 1].copy()

    # ------------------------------------------------------------------ model points
    def hand_points(self, q) -> np.ndarray:
        """(..., M, 3) marker positions in the hand frame at scale 1."""
        return self.model.sites(q)[0][..., self.idx, :]

    def _terms(self, q):
        p = self.model.sites(q)[0][self.idx]
        J = self.model.site_jacobian(q, sites=self.idx)
        return p, J

    def initial_wrist(self, y, seen) -> np.ndarray | None:
        """(4, 4) wrist from the palm markers seen (Kabsch), or None with fewer than 3."""
        use = self.palm & seen
        if use.sum() < 3:
            return None
        A = self.scale * self.hand_points(np.zeros(self.hand.n_dof))[use]
        R, t = kabsch(A, y[use])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T

    # ------------------------------------------------------------------ one frame
    def _weights(self):
        p = self.params
        sig = p.marker_fit_sigma
        step_t = p.marker_smooth_speed / self.rate
        step_r = p.marker_smooth_angular_speed / self.rate
        return sig, sig / step_t, sig / step_r, sig / p.marker_posture_sigma

    def fit_frame(self, y, seen, R0, t0, q0, prev=None, surface=None, max_nfev: int | None = None):
        """Fit one frame.

        Parameters
        ----------
        y : (M, 3) observed positions (NaN rows allowed where ``seen`` is False)
        seen : (M,) bool
        R0, t0, q0 : the warm start (also the smoothness reference when ``prev`` is True)
        prev : True to add the smoothness term toward (R0, t0, q0); None for none
        surface : optional (SurfaceQuery, T_points_object^-1 (4, 4)) adding non-penetration of the contact sites

        Returns
        -------
        (R (3, 3), t (3,), q (21,), residuals (M,), success, cost)
        """
        sig, wt, wr, wq = self._weights()
        s = self.scale
        sw = np.sqrt(self.weights[seen])[:, None]
        ys = y[seen]
        nq = self.hand.n_dof
        q0 = np.clip(q0, self.lo, self.hi)
        smooth = prev is not None
        pen = surface is not None
        if pen:
            sq, Tinv = surface
            wp = sig / self.params.marker_penetration_sigma
            site_ids = np.arange(self.hand.n_sites)

        def unpack(x):
            R = so3_exp(x[:3]) @ R0
            return R, x[3:6], x[6:]

        def fun_jac(x):
            R, t, q = unpack(x)
            p, J = self._terms(q)
            Rp = (s * p[seen]) @ R.T
            r = [(sw * (Rp + t - ys)).ravel()]
            Jl = so3_left_jacobian(x[:3])
            nm = int(seen.sum())
            Jm = np.zeros((nm, 3, N_POSE + nq))
            Jm[:, :, :3] = -skew(Rp) @ Jl
            Jm[:, :, 3:6] = np.eye(3)
            Jm[:, :, 6:] = s * np.einsum("ij,mjk->mik", R, J[seen])
            Js = [(sw[:, :, None] * Jm).reshape(-1, N_POSE + nq)]
            if smooth:
                r.append(np.concatenate([x[:3] * wr, (t - t0) * wt, (q - q0) * wr]))
                Js.append(np.diag(np.concatenate([np.full(3, wr), np.full(3, wt), np.full(nq, wr)])))
            r.append(q * wq)
            Jp = np.zeros((nq, N_POSE + nq))
            Jp[:, 6:] = np.eye(nq) * wq
            Js.append(Jp)
            if pen:
                ps, Jsite = self.model.sites(q)[0][site_ids], self.model.site_jacobian(q, sites=site_ids)
                Rps = (s * ps) @ R.T
                pw = Rps + t
                po = pw @ Tinv[:3, :3].T + Tinv[:3, 3]
                sd, _, _, nrm = sq.signed_distance(po, return_closest=True)
                inside = sd < 0
                r.append(np.minimum(sd, 0.0) * wp)
                n_w = nrm @ Tinv[:3, :3]  # the normal in the points' frame
                Jw = np.zeros((len(site_ids), 3, N_POSE + nq))
                Jw[:, :, :3] = -skew(Rps) @ Jl
                Jw[:, :, 3:6] = np.eye(3)
                Jw[:, :, 6:] = s * np.einsum("ij,mjk->mik", R, Jsite)
                Jpen = np.einsum("mi,mik->mk", n_w, Jw) * wp
                Jpen[~inside] = 0.0
                Js.append(Jpen)
            return np.concatenate(r), np.vstack(Js)

        cache = {}

        def fun(x):
            cache["x"] = x.copy()
            cache["rj"] = fun_jac(x)
            return cache["rj"][0]

        def jac(x):
            if "x" not in cache or not np.array_equal(cache["x"], x):
                fun(x)
            return cache["rj"][1]

        lb = np.concatenate([np.full(N_POSE, -np.inf), self.lo])
        ub = np.concatenate([np.full(N_POSE, np.inf), self.hi])
        x0 = np.concatenate([np.zeros(3), t0, q0])
        res = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                            ftol=1e-10, xtol=1e-10, gtol=1e-10,
                            max_nfev=max_nfev or self.params.marker_max_iterations)
        R, t, q = unpack(res.x)
        resid = np.full(len(self.markers), np.nan)
        p = self.hand_points(q)
        resid[seen] = np.linalg.norm((s * p[seen]) @ R.T + t - ys, axis=1)
        return R, t, q, resid, bool(res.success), float(res.cost)

    def start_frame(self, y, seen):
        """Fit a frame with no previous solution: the palm markers' Kabsch pose, then a few joint starts."""
        T = self.initial_wrist(y, seen)
        if T is None:
            return None
        best = None
        mid = 0.5 * (self.lo + self.hi)
        for q0 in (np.zeros(self.hand.n_dof), np.clip(0.35 * mid, self.lo, self.hi)):
            out = self.fit_frame(y, seen, T[:3, :3], T[:3, 3], q0)
            if best is None or out[5] < best[5]:
                best = out
        return best

    def fit_sequence(self, Y, seen, frames) -> list:
        """Fit consecutive frames in order, each warm-started from (and smoothed toward) the previous one.

        Parameters
        ----------
        Y : (F, M, 3) all frames' observed positions
        seen : (F, M) bool
        frames : increasing frame indices to fit

        Returns
        -------
        list of :class:`FrameFit` (frames whose palm markers are not seen restart at the next good one)
        """
        out = []
        prev = None
        for f in frames:
            f = int(f)
            if prev is None:
                r = self.start_frame(Y[f], seen[f])
            else:
                r = self.fit_frame(Y[f], seen[f], prev[0], prev[1], prev[2], prev=True)
            if r is None:
                prev = None
                continue
            R, t, q, resid, ok, cost = r
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t
            out.append(FrameFit(f, q, T, resid, ok, cost))
            prev = (R, t, q)
        return out

"""Per-subject calibration: the hand's scale and the palm markers' placement, from the recording itself.

A few frames spread over the recording (every hand marker seen) are fitted **jointly** with three shared
unknowns besides each frame's wrist pose and joint angles: the scale ``s`` of the subject's hand (every
length of the model times ``s``), and a rigid correction ``G = (exp(ω_G), t_G)`` of where the palm markers
sit on the back of the hand (a marker set's palm offsets are placed by eye; a few millimetres there tilt the
whole hand). Palm markers (scale 1 offsets ``o``) then sit at ``exp(ω_G) o + t_G``. Each finger marker's
offset on its segment is refined too (``o + δ``: where on the phalanx, how high above the bone). The finger
markers tie the palm to the fingers' kinematics, so the distances between markers across the hand fix ``s``
and ``G``. ``G`` and ``δ`` have priors (``marker_calibration_offset_sigma``,
``marker_calibration_rotation_sigma``, ``marker_calibration_finger_sigma``); ``s`` is
bounded by ``[marker_scale_min, marker_scale_max]``, and a scale at a bound is refused: a hand 1000× too big
is a units mistake, not a subject.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from grasplib.errors import CaptureError
from grasplib.geometry import skew
from grasplib.hand import HandModel

from .fit import N_POSE, PointFitter, so3_exp, so3_left_jacobian
from .markerset import marker_hand_definition

log = logging.getLogger(__name__)

__all__ = ["Calibration", "calibrate", "calibration_frames"]

#: m, step of the auxiliary points that give positions and Jacobians as linear functions of a marker's offset
EPS = 0.01


@dataclass(frozen=True)
class Calibration:
    """scale : the subject's hand scale (rounded to 1e-3, so that re-reading the same data gives the same hand)
    markers : the marker set's hand markers with the palm offsets corrected
    frames : the frames used
    rms : (M,) rms residual of each marker over those frames, metres
    """

    scale: float
    markers: tuple
    frames: tuple
    rms: np.ndarray


def calibration_frames(seen: np.ndarray, n: int, candidates=None) -> np.ndarray:
    """``n`` frame indices with every marker seen, evenly spread over the recording (``candidates`` first
    when given: e.g. the frames near the object, where the hand's posture varies most)."""
    full = np.flatnonzero(seen.all(axis=1))
    if candidates is not None and len(candidates):
        pool = np.intersect1d(full, np.asarray(candidates))
        if len(pool) >= n:
            full = pool
    if len(full) == 0:
        return full
    pick = np.unique(np.round(np.linspace(0, len(full) - 1, min(n, len(full)))).astype(int))
    return full[pick]


def calibrate(fitter: PointFitter, Y, seen, frames, path=None) -> Calibration:
    """Fit ``s``, the palm correction ``G`` and the finger markers' offsets jointly with each frame's pose
    (see the module docstring).

    Parameters
    ----------
    fitter : a :class:`PointFitter` at scale 1 with the marker set's offsets
    Y : (F, M, 3) observed positions, metres
    seen : (F, M) bool
    frames : the frames to use (each with every marker seen)
    """
    p = fitter.params
    frames = np.asarray(frames, int)
    K = len(frames)
    if K == 0:
        raise CaptureError("no frame shows every hand marker: cannot calibrate the hand scale (set "
                           "[markerset] calibrate = false to use the marker set as it is)", path=path)
    M = len(fitter.markers)
    nq = fitter.hand.n_dof
    nx = N_POSE + nq
    palm = fitter.palm
    fing = np.flatnonzero(~palm)
    nf = len(fing)
    n_sh = 7 + 3 * nf  # s, ω_G, t_G, finger offsets δ
    o = np.array([m.offset for m in fitter.markers])[palm]
    sw = np.sqrt(fitter.weights)
    sig, _, _, wq = fitter._weights()
    wgr = sig / p.marker_calibration_rotation_sigma
    wgt = sig / p.marker_calibration_offset_sigma
    wfd = sig / p.marker_calibration_finger_sigma
    # each marker and three points EPS beyond it along its segment's axes: positions and Jacobians are
    # linear in the offset, so these give them exactly at any offset (and the segment's axes, D)
    ext = [replace(m, name=f"{m.name}:{k}", offset=m.offset + EPS * e)
           for m in fitter.markers for k, e in enumerate(np.vstack([np.zeros(3), np.eye(3)]))]
    model = HandModel.from_definition(marker_hand_definition(fitter.hand, ext), source="calibration")
    ids = fitter.hand.n_sites + np.arange(4 * M)
    starts = [fitter.start_frame(Y[f], seen[f]) for f in frames]  # per-frame warm starts at scale 1
    R0 = np.array([r[0] for r in starts])
    z0 = np.concatenate([[1.0], np.zeros(n_sh - 1)] + [np.concatenate([np.zeros(3), r[1], r[2]]) for r in starts])
    y = Y[frames]
    keep = np.repeat(seen[frames].reshape(-1), 3)

    def model_points(q, dlt):
        """(K, M, 3) marker points in the hand frame, (K, M, 3, nq) their Jacobians, (K, M, 3, 3) ∂/∂δ."""
        P = model.sites(q)[0][:, ids].reshape(K, M, 4, 3)
        J = model.site_jacobian(q, sites=ids).reshape(K, M, 4, 3, nq)
        D = (P[:, :, 1:] - P[:, :, :1]) / EPS  # (K, M, 3 axes, 3): row a = the segment's axis a
        DJ = (J[:, :, 1:] - J[:, :, :1]) / EPS  # (K, M, 3 axes, 3, nq)
        d = np.zeros((M, 3))
        d[fing] = dlt
        ph = P[:, :, 0] + np.einsum("kmai,ma->kmi", D, d)
        Jq = J[:, :, 0] + np.einsum("kmaij,ma->kmij", DJ, d)
        return ph, Jq, np.swapaxes(D, -1, -2)

    def fun_jac(z):
        s, wG, tG = z[0], z[1:4], z[4:7]
        dlt = z[7:n_sh].reshape(nf, 3)
        X = z[n_sh:].reshape(K, nx)
        R = so3_exp(X[:, :3]) @ R0
        q = X[:, 6:]
        ph, J, dP = model_points(q, dlt)
        EG = so3_exp(wG)
        ph[:, palm] = o @ EG.T + tG
        Rp = np.einsum("kij,kmj->kmi", R, ph)  # (K, M, 3)
        pw = s * Rp + X[:, None, 3:6]
        res = (pw - y) * sw[None, :, None]
        Jk = np.zeros((K, M, 3, n_sh + K * nx))
        Jk[..., 0] = Rp
        dG = -skew(o @ EG.T) @ so3_left_jacobian(wG)  # (P, 3, 3)
        Jk[:, palm, :, 1:4] = s * np.einsum("kij,pjl->kpil", R, dG)
        Jk[:, palm, :, 4:7] = s * R[:, None]
        for i, m in enumerate(fing):
            Jk[:, m, :, 7 + 3 * i:10 + 3 * i] = s * np.einsum("kij,kjl->kil", R, dP[:, m])
        for k in range(K):
            c = n_sh + k * nx
            Jk[k, :, :, c:c + 3] = -skew(s * Rp[k]) @ so3_left_jacobian(X[k, :3])
            Jk[k, :, :, c + 3:c + 6] = np.eye(3)
            Jk[k, :, :, c + 6:c + nx] = s * np.einsum("ij,mjl->mil", R[k], J[k])
        Jk *= sw[None, :, None, None]
        Jz = Jk.reshape(K * M * 3, -1)
        r_list = [res.reshape(-1)[keep], wG * wgr, tG * wgt, dlt.reshape(-1) * wfd, (q * wq).reshape(-1)]
        Jp = np.zeros((n_sh - 1 + K * nq, n_sh + K * nx))
        Jp[0:3, 1:4] = np.eye(3) * wgr
        Jp[3:6, 4:7] = np.eye(3) * wgt
        Jp[6:n_sh - 1, 7:n_sh] = np.eye(3 * nf) * wfd
        for k in range(K):
            c = n_sh + k * nx + N_POSE
            Jp[n_sh - 1 + k * nq:n_sh - 1 + (k + 1) * nq, c:c + nq] = np.eye(nq) * wq
        return np.concatenate(r_list), sparse.csr_matrix(np.vstack([Jz[keep], Jp]))

    cache = {}

    def fun(z):
        cache["z"] = z.copy()
        cache["rj"] = fun_jac(z)
        return cache["rj"][0]

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        return cache["rj"][1]

    lo = np.concatenate([[p.marker_scale_min], np.full(n_sh - 1, -np.inf),
                         np.tile(np.concatenate([np.full(N_POSE, -np.inf), fitter.lo]), K)])
    hi = np.concatenate([[p.marker_scale_max], np.full(n_sh - 1, np.inf),
                         np.tile(np.concatenate([np.full(N_POSE, np.inf), fitter.hi]), K)])
    z0 = np.clip(z0, lo, hi)
    # sparse trust-region steps (lsmr): the Jacobian is block-diagonal but for the shared columns
    res = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        max_nfev=p.marker_calibration_iterations, tr_solver="lsmr", ftol=1e-8, xtol=1e-8, gtol=1e-8)
    log.debug("calibration: %d evaluations, %s", res.nfev, res.message)
    z = res.x
    s = float(z[0])
    span = p.marker_scale_max - p.marker_scale_min
    if s <= p.marker_scale_min + 1e-3 * span or s >= p.marker_scale_max - 1e-3 * span:
        raise CaptureError(f"the hand would be {s:.3g} times the model's size ({p.marker_scale_min:g}..."
                           f"{p.marker_scale_max:g} accepted): check the file's length units and the marker "
                           "set's offsets (metres)", path=path)
    EG, tG = so3_exp(z[1:4]), z[4:7]
    dlt = z[7:n_sh].reshape(nf, 3)
    markers = list(fitter.markers)
    # 0.1 mm steps: placements are not known better, and re-reading the same data (a TSV, its C3D in 32-bit
    # floats) must give the same hand and markers
    for i, m in enumerate(markers):
        if palm[i]:
            markers[i] = replace(m, offset=np.round(EG @ m.offset + tG, 4))
    for i, m in enumerate(fing):
        markers[m] = replace(markers[m], offset=np.round(markers[m].offset + dlt[i], 4))
    r = fun_jac(z)[0][:int(seen[frames].sum()) * 3].reshape(-1, 3)
    d = np.full((K, M), np.nan)
    d[seen[frames]] = np.linalg.norm(r, axis=1) / np.broadcast_to(sw, (K, M))[seen[frames]]
    rms = np.sqrt(np.nanmean(d**2, axis=0))
    log.info("calibration over %d frames: scale %.3f, palm markers moved by %.1f mm / %.1f deg, finger markers "
             "by %.1f mm at most, rms %s mm", K, s, 1000 * float(np.linalg.norm(tG)),
             np.degrees(np.linalg.norm(z[1:4])), 1000 * float(np.linalg.norm(dlt, axis=1).max(initial=0)),
             np.round(rms * 1000, 1).tolist())
    return Calibration(scale=round(s, 3), markers=tuple(markers), frames=tuple(int(f) for f in frames), rms=rms)

"""Tendon-driven grasp quality (algorithm.md §10, Eqs. 9-18; proposals A15-A19).

For each task direction ``s_i = t_i / |t_i|`` one linear programme::

    maximise  α_i
    s.t.      G f      = α_i s_i          (6 rows: the wrench the hand applies on the object)
              Jᵀ f     = M P a            (one row per modelled joint: muscles balance the contact torques)
              0 <= a <= 1                 (tendon activations)
              f_j in the friction pyramid of contact j

and ``Q = min_i α_i / |t_i|`` (Eq. 15). ``f`` is the force the **hand applies on the object** (A19), so
``Jᵀ f`` is the joint torque the muscles must supply, flexion and adduction positive as in Table III.

Formulation choices (docs/quality.md):

- **Pyramid as edges.** Each contact force is ``f_j = Σ_k λ_jk e_jk`` with ``λ >= 0`` along the ``h``
  (``params.pyramid_sides``) edges ``e_jk = ν_j + μ (cos φ_k t1 + sin φ_k t2)``, ``φ_k = 2πk/h + π/h``, of a
  pyramid inscribed in the Coulomb cone (its edges lie on the cone). For h = 4 this is exactly the face form
  ``(±t_a − (μ/√2) ν_j)ᵀ f_j <= 0`` of A15, with no inequality rows at all: the LP has only equality rows
  and variable bounds. ``ν_j`` = −(outward object normal) is the direction the hand pushes, and ``ν·e = 1``
  so ``Σ_k λ_jk`` is contact j's normal force.
- **Tangents that rotate with the grasp.** ``t1`` is the tangential part of the contact's offset from the
  centre of mass (falling back to its offset from the contacts' centroid, to the next contact, then to the
  contact's velocity ``J_j · 1``), each tested against a threshold relative to its own size, so rotating
  and translating the whole grasp and task together moves the pyramids with it and leaves Q unchanged.
- **All joints kept.** Every modelled joint with a non-zero row in ``Jᵀ E`` or ``M P`` is an equation.
  Joints distal to every contact have ``Jᵀ f = 0`` there, so their rows say the tendons crossing them must
  balance: a tendon that crosses several joints (FDP: MCP, PIP, DIP) cannot be used to push with a proximal
  phalanx unless the torque it makes at the unloaded distal joints is cancelled, otherwise the finger would
  curl. That is the paper's equation, and dropping the rows would overrate such grasps.
- **Palm (A18).** ``params.palm_contacts == "exclude"`` drops palm contacts from f (reported in notes);
  ``"cap"`` keeps them with no Jacobian row and a normal force ``<= params.palm_force_cap``.
- **One persistent HiGHS model per grasp** (:class:`QualityLP`): the constraint matrix is passed once and
  only the six coefficients of the α column change between directions, so HiGHS warm-starts from the
  previous basis. ``scipy.optimize.linprog(method="highs")`` is the fallback when highspy is missing.
- **Residuals are ours.** After every solve the constraint violations are recomputed from the returned
  ``f, a, α`` (not taken from the solver's status): wrench rows, joint rows, activation bounds, pyramid faces
  and palm caps, in N, N·m and (for a) activation units; :attr:`QualityResult.residual` is their maximum.
"""
from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import sys
import threading
from dataclasses import dataclass, field

import numpy as np

from .errors import QualityLPError
from .params import DEFAULT, Params
from .tasks import Task

log = logging.getLogger(__name__)

try:  # optional: the fast path
    import highspy
except ImportError:  # pragma: no cover - exercised only where highspy is absent
    highspy = None

# --------------------------------------------------------------------------------------------- solver glue

_banner_lock = threading.Lock()
_banner_done = False


def _new_highs():
    """A silent ``highspy.Highs``.

    HiGHS prints its copyright banner on stdout from C++ the first time an instance is built in a process,
    before any option can be set; that would corrupt machine-readable CLI output, so the first construction
    runs with file descriptor 1 pointed at /dev/null.
    """
    global _banner_done
    with _banner_lock:
        if _banner_done:
            h = highspy.Highs()
        else:
            h = _quietly(highspy.Highs)
            _banner_done = True
    h.setOptionValue("output_flag", False)
    # Small LPs re-solved after a column change: presolve costs more than it saves, and the dual simplex
    # warm-starts from the previous direction's basis (measured 2x faster than the default, bench_quality).
    h.setOptionValue("presolve", "off")
    h.setOptionValue("simplex_strategy", 1)
    h.setOptionValue("threads", 1)
    return h


def _quietly(fn):
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # pytest capture or no real stdout: nothing to protect
        return fn()
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        try:
            return fn()
        finally:
            with contextlib.suppress(OSError, AttributeError):
                ctypes.CDLL(None).fflush(None)  # flush C stdio while it still points at /dev/null
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


# ------------------------------------------------------------------------------------------------ geometry

def _tangent_frames(nu: np.ndarray, r: np.ndarray, points: np.ndarray,
                    jacobians: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents ``(t1, t2)`` (m, 3) per contact, defined by the grasp's own geometry.

    Candidates for t1, first usable wins per contact: the offset from the centre of mass, the offset from
    the contacts' centroid, the offset to the next contact, the contact's velocity when every joint moves at
    unit speed (``J_j · 1``: the finger's closing direction), and only then the object axis least aligned
    with ν. All but the last move with the grasp under any rigid motion (and are independent of the length
    unit), so Q is invariant whenever one of them is usable. A candidate is usable at a contact when its
    tangential part is longer than ``1e-6`` times the longest of that candidate over all contacts (a
    relative, rotation-invariant test: per-axis extents or an absolute floor in metres would not be).
    """
    m = nu.shape[0]
    cands = [r, points - points.mean(axis=0), np.roll(points, -1, axis=0) - points]
    if jacobians is not None and jacobians.shape[-1] > 0:
        cands.append(jacobians.sum(axis=2))
    t1 = np.zeros((m, 3))
    done = np.zeros(m, dtype=bool)
    for c in cands:
        tang = c - np.sum(c * nu, axis=1, keepdims=True) * nu
        norm = np.linalg.norm(tang, axis=1)
        scale = float(np.linalg.norm(c, axis=1).max(initial=0.0))
        ok = ~done & (norm > 1e-6 * scale) & (norm > 0)
        t1[ok] = tang[ok] / norm[ok, None]
        done |= ok
    if not done.all():  # isolated symmetric cases only: not rotation-equivariant
        axis = np.eye(3)[np.argmin(np.abs(nu), axis=1)]
        tang = axis - np.sum(axis * nu, axis=1, keepdims=True) * nu
        rest = ~done
        t1[rest] = tang[rest] / np.linalg.norm(tang[rest], axis=1, keepdims=True)
    t2 = np.cross(nu, t1)
    return t1, t2


# ----------------------------------------------------------------------------------------------- results

@dataclass
class QualityResult:
    """Outcome of :func:`grasp_quality` for one grasp and task.

    Attributes
    ----------
    Q : float
        ``min_i α_i / |t_i|`` (dimensionless safety factor; 0 when some direction cannot be pushed at all).
    alphas : (t,) float
        ``|w_i,max|``: the largest wrench magnitude the hand can apply along ``s_i`` (N / N·m mixed).
    binding : int
        Index of the direction attaining Q.
    forces : (t, m, 3) float
        Contact forces (N, object frame) applied by the hand, per direction; zero for unused contacts.
    activations : (t, T) float
        Tendon activations in [0, 1] per direction.
    residual : float
        Largest constraint violation recomputed from the solutions (see ``residuals`` for the parts).
    used_contacts : (m,) bool
        Contacts that entered the LP (palm contacts are dropped when ``palm_contacts == "exclude"``).
    notes : list of str
    status : list of str
        Per direction: ``"optimal"``, ``"trivial"`` (no usable contact), ``"unbounded"``, ``"failed"``.
    magnitudes : (t,) float
        ``|t_i|``.
    residuals : dict
        Max violation per constraint family over directions: ``wrench`` (N, N·m), ``joint`` (N·m),
        ``activation`` (1), ``pyramid`` (N), ``palm_cap`` (N).
    max_forces : (T,) float
        Tendon maximum forces P (N), for turning activations into forces.
    solver : str
        ``"highspy"`` or ``"linprog"``.
    push_directions : (m, 3) float
        ``ν_j``: the inward object normals, along which a contact's normal force is measured.
    """

    Q: float
    alphas: np.ndarray
    binding: int
    forces: np.ndarray
    activations: np.ndarray
    residual: float
    used_contacts: np.ndarray
    notes: list = field(default_factory=list)
    status: list = field(default_factory=list)
    magnitudes: np.ndarray | None = None
    residuals: dict = field(default_factory=dict)
    max_forces: np.ndarray | None = None
    solver: str = ""
    push_directions: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """True when every direction solved (optimal or trivially zero)."""
        return all(s in ("optimal", "trivial") for s in self.status)

    def breakdown(self, tendon_names=None, site_names=None, direction: int | None = None,
                  tol: float = DEFAULT.saturation_tol):
        """What limits the grasp in one direction (default: the binding one).

        Parameters
        ----------
        tendon_names : sequence of str, length T, optional
        site_names : sequence of str, length m, optional
            Names of the contacts in input order (for the hand: ``hand.site_names[idx]``).
        direction : int, optional
        tol : float
            A tendon with ``a >= 1 - tol`` is saturated; a contact with ``|f| > tol·max|f|`` carries force.

        Returns
        -------
        tendons : pandas.DataFrame
            Columns ``tendon, activation, force_N, max_force_N, saturated``, sorted by activation, descending.
        contacts : pandas.DataFrame
            Columns ``site, used, normal_N, tangential_N, force_N, share, carries``, sorted by force.
        """
        import pandas as pd

        i = self.binding if direction is None else int(direction)
        a = self.activations[i]
        T = a.shape[0]
        names = list(tendon_names) if tendon_names is not None else [f"tendon_{k}" for k in range(T)]
        if len(names) != T:
            raise QualityLPError(f"breakdown: {len(names)} tendon names for {T} tendons")
        P = self.max_forces if self.max_forces is not None else np.full(T, np.nan)
        tendons = pd.DataFrame({"tendon": names, "activation": a, "force_N": a * P, "max_force_N": P,
                                "saturated": a >= 1.0 - tol})
        tendons = tendons.sort_values("activation", ascending=False, kind="stable").reset_index(drop=True)

        f = self.forces[i]
        m = f.shape[0]
        sites = list(site_names) if site_names is not None else [f"contact_{j}" for j in range(m)]
        if len(sites) != m:
            raise QualityLPError(f"breakdown: {len(sites)} site names for {m} contacts")
        mag = np.linalg.norm(f, axis=1)
        nu = self.push_directions if self.push_directions is not None else np.full((m, 3), np.nan)
        fn = np.sum(f * nu, axis=1)
        ft = np.linalg.norm(f - fn[:, None] * nu, axis=1)
        total = mag.sum()
        contacts = pd.DataFrame({"site": sites, "used": self.used_contacts, "normal_N": fn,
                                 "tangential_N": ft, "force_N": mag,
                                 "share": mag / total if total > 0 else np.zeros(m),
                                 "carries": mag > tol * max(mag.max(initial=0.0), 1e-300)})
        contacts = contacts.sort_values("force_N", ascending=False, kind="stable").reset_index(drop=True)
        return tendons, contacts


@dataclass
class DirectionSolution:
    """One LP: the largest α along ``direction`` and the forces achieving it."""

    alpha: float
    forces: np.ndarray  # (m, 3), all input contacts
    activations: np.ndarray  # (T,)
    status: str
    residuals: dict


# ---------------------------------------------------------------------------------------------- the LP

class QualityLP:
    """The quality LP of one grasp, built once and solved for any number of directions.

    Parameters
    ----------
    points : (m, 3) float
        Contact points (m), object frame.
    normals : (m, 3) float
        The object's *outward* unit normals at the contacts (the hand pushes along ``-normals``).
    jacobians : (m, 3, n) float
        ``d contact position / d q`` (m/rad) in the object frame, n = number of modelled joints (21).
    tendons : TendonModel-like
        ``.M`` (n, T) moment arms in m (flexion/adduction positive), ``.P`` (T,) max forces in N.
    params : Params
        ``friction``, ``pyramid_sides``, ``palm_contacts``, ``palm_force_cap``.
    com : (3,) float, optional
        Centre of mass in the object frame; default the origin (A17: object frame at the centre of mass).
    is_palm : (m,) bool, optional
        Which contacts are on the palm (A18). Default: none.
    solver : {"auto", "highspy", "linprog"}
    """

    def __init__(self, points, normals, jacobians, tendons, params: Params = DEFAULT, com=None, is_palm=None,
                 solver: str = "auto"):
        points = np.ascontiguousarray(points, dtype=np.float64)
        normals = np.ascontiguousarray(normals, dtype=np.float64)
        jacobians = np.ascontiguousarray(jacobians, dtype=np.float64)
        M = np.ascontiguousarray(getattr(tendons, "M", None), dtype=np.float64)
        P = np.ascontiguousarray(getattr(tendons, "P", None), dtype=np.float64)
        if M.ndim != 2 or P.shape != (M.shape[1],):
            raise QualityLPError(f"tendons: need M (n, T) and P (T,), got M {M.shape} and P {P.shape}")
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(P)) and np.all(P >= 0)):
            raise QualityLPError("tendons: M and P must be finite and P >= 0")
        n_dof, T = M.shape
        m = points.shape[0] if points.ndim == 2 else -1
        if points.shape != (m, 3) or normals.shape != (m, 3):
            raise QualityLPError(f"points and normals must both be (m, 3), got {points.shape} and {normals.shape}")
        if jacobians.shape != (m, 3, n_dof):
            raise QualityLPError(f"jacobians must be ({m}, 3, {n_dof}) to match the contacts and M, "
                                 f"got {jacobians.shape}")
        for nm, arr in (("points", points), ("normals", normals), ("jacobians", jacobians)):
            if not np.all(np.isfinite(arr)):
                raise QualityLPError(f"{nm} contain non-finite values")
        nn = np.linalg.norm(normals, axis=1)
        if np.any(nn < 1e-9):
            raise QualityLPError(f"normals of contact(s) {np.flatnonzero(nn < 1e-9).tolist()} are zero")
        com = np.zeros(3) if com is None else np.asarray(com, dtype=np.float64)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise QualityLPError(f"com must be a finite 3-vector, got {com!r}")
        is_palm = np.zeros(m, dtype=bool) if is_palm is None else np.asarray(is_palm, dtype=bool)
        if is_palm.shape != (m,):
            raise QualityLPError(f"is_palm must be ({m},) bool, got {is_palm.shape}")
        if params.palm_contacts not in ("exclude", "cap"):
            raise QualityLPError(f"params.palm_contacts must be 'exclude' or 'cap', got {params.palm_contacts!r}")
        h = int(params.pyramid_sides)
        mu = float(params.friction)
        if h < 3 or not mu >= 0:
            raise QualityLPError(f"need pyramid_sides >= 3 and friction >= 0, got {h} and {mu}")
        if solver not in ("auto", "highspy", "linprog"):
            raise QualityLPError(f"solver must be 'auto', 'highspy' or 'linprog', got {solver!r}")
        if solver == "highspy" and highspy is None:
            raise QualityLPError("solver 'highspy' requested but highspy is not installed")
        self.solver = "linprog" if solver == "linprog" or highspy is None else "highspy"

        self.params = params
        self.m, self.n_dof, self.T, self.h, self.mu = m, n_dof, T, h, mu
        self.M, self.P = M, P
        self.notes: list[str] = []
        nu = -normals / nn[:, None]

        if params.palm_contacts == "exclude":
            used = ~is_palm
            if is_palm.any():
                self.notes.append(f"{int(is_palm.sum())} palm contact(s) excluded from the LP (A18)")
        else:
            used = np.ones(m, dtype=bool)
            if is_palm.any():
                self.notes.append(f"{int(is_palm.sum())} palm contact(s) capped at {params.palm_force_cap:g} N "
                                  "normal force, no Jacobian row (A18)")
        self.used = used
        self.is_palm = is_palm
        self._nu_all = nu
        idx = np.flatnonzero(used)
        self._idx = idx
        mu_ = idx.size
        self.mu_count = mu_

        p_u, nu_u = points[idx], nu[idx]
        r = p_u - com
        J_u = jacobians[idx].copy()
        J_u[is_palm[idx]] = 0.0  # capped palm contacts: grounded, no joint torque
        self._J = J_u
        self._r = r
        self._nu = nu_u
        if mu_:
            t1, t2 = _tangent_frames(nu_u, r, p_u, J_u)
        else:
            t1 = t2 = np.zeros((0, 3))
        phi = 2 * np.pi * np.arange(h) / h + np.pi / h
        # edges (mu_, h, 3) on the cone surface; faces between consecutive edges
        self._E = nu_u[:, None, :] + mu * (np.cos(phi)[None, :, None] * t1[:, None, :]
                                          + np.sin(phi)[None, :, None] * t2[:, None, :])
        psi = 2 * np.pi * np.arange(h) / h
        u = np.cos(psi)[None, :, None] * t1[:, None, :] + np.sin(psi)[None, :, None] * t2[:, None, :]
        self._faces = u - (mu * math.cos(math.pi / h)) * nu_u[:, None, :]  # n_jkᵀ f_j <= 0

        nl = mu_ * h
        E2 = self._E.reshape(nl, 3)
        GE = np.vstack([E2.T, np.cross(np.repeat(r, h, axis=0), E2).T])  # (6, nl)
        JE = np.einsum("jcd,jkc->djk", J_u, self._E).reshape(n_dof, nl)  # (n_dof, nl)
        MP = M * P[None, :]
        keep = np.any(JE != 0, axis=1) | np.any(MP != 0, axis=1)
        self._joint_rows = np.flatnonzero(keep)
        nj = self._joint_rows.size
        palm_u = np.flatnonzero(is_palm[idx]) if params.palm_contacts == "cap" else np.zeros(0, dtype=int)
        ncap = palm_u.size

        self.n_col = nl + T + 1
        self.n_row = 6 + nj + ncap
        self._ia = nl + T  # the α column
        A = np.zeros((self.n_row, self.n_col))
        A[:6, :nl] = GE
        A[:6, self._ia] = -1.0  # placeholder so the α column's six entries exist in the sparsity pattern
        A[6:6 + nj, :nl] = JE[keep]
        A[6:6 + nj, nl:nl + T] = -MP[keep]
        for c, j in enumerate(palm_u):
            A[6 + nj + c, j * h:(j + 1) * h] = 1.0  # ν·f_j = Σ_k λ_jk since ν·e = 1
        self._A = A
        self._row_lo = np.zeros(self.n_row)
        self._row_hi = np.zeros(self.n_row)
        if ncap:
            self._row_lo[6 + nj:] = -np.inf
            self._row_hi[6 + nj:] = params.palm_force_cap
        self._col_lo = np.zeros(self.n_col)
        self._col_hi = np.concatenate([np.full(nl, np.inf), np.ones(T), [np.inf]])
        self._cost = np.zeros(self.n_col)
        self._cost[self._ia] = 1.0
        self._highs = None
        self._alpha_col = np.full(6, -1.0)
        if self.solver == "highspy" and mu_:
            self._build_highs()

    # -- HiGHS -----------------------------------------------------------------------------------------
    def _build_highs(self):
        from scipy.sparse import csc_matrix

        A = csc_matrix(self._A)
        lp = highspy.HighsLp()
        lp.num_col_ = self.n_col
        lp.num_row_ = self.n_row
        lp.col_cost_ = self._cost
        lp.col_lower_ = self._col_lo
        lp.col_upper_ = np.where(np.isinf(self._col_hi), highspy.kHighsInf, self._col_hi)
        lp.row_lower_ = np.where(np.isinf(self._row_lo), -highspy.kHighsInf, self._row_lo)
        lp.row_upper_ = self._row_hi
        lp.sense_ = highspy.ObjSense.kMaximize
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = A.indptr.astype(np.int32)
        lp.a_matrix_.index_ = A.indices.astype(np.int32)
        lp.a_matrix_.value_ = A.data
        lp.a_matrix_.num_col_ = self.n_col
        lp.a_matrix_.num_row_ = self.n_row
        hs = _new_highs()
        status = hs.passModel(lp)
        # kWarning only says HiGHS dropped matrix entries below its small_matrix_value (1e-9): harmless here
        if status == highspy.HighsStatus.kError:
            raise QualityLPError(f"HiGHS rejected the quality LP model (status {status})")
        self._highs = hs

    def _solve_highs(self, s):
        hs = self._highs
        for r in range(6):
            if s[r] != -self._alpha_col[r]:
                hs.changeCoeff(r, self._ia, float(-s[r]))
        self._alpha_col = -s.copy()
        hs.run()
        st = hs.getModelStatus()
        if st == highspy.HighsModelStatus.kOptimal:
            x = np.asarray(hs.getSolution().col_value, dtype=np.float64)
            return "optimal", x
        if st in (highspy.HighsModelStatus.kUnbounded, highspy.HighsModelStatus.kUnboundedOrInfeasible):
            return "unbounded", None
        return f"failed ({hs.modelStatusToString(st)})", None

    # -- scipy fallback ------------------------------------------------------------------------------------
    def _solve_linprog(self, s):
        from scipy.optimize import linprog

        A = self._A.copy()
        A[:6, self._ia] = -s
        nj6 = 6 + self._joint_rows.size
        A_eq, b_eq = A[:nj6], np.zeros(nj6)
        A_ub = A[nj6:] if self.n_row > nj6 else None
        b_ub = self._row_hi[nj6:] if self.n_row > nj6 else None
        bounds = np.column_stack([self._col_lo, np.where(np.isinf(self._col_hi), np.nan, self._col_hi)])
        bounds = [(lo, None if np.isnan(hi) else hi) for lo, hi in bounds]
        res = linprog(-self._cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
        if res.status == 0:
            return "optimal", np.asarray(res.x, dtype=np.float64)
        if res.status == 3:
            return "unbounded", None
        return f"failed ({res.message})", None

    # -- public ----------------------------------------------------------------------------------------
    def _check_direction(self, direction) -> np.ndarray:
        s = np.asarray(direction, dtype=np.float64)
        ns = np.linalg.norm(s) if s.shape == (6,) else 0.0
        if s.shape != (6,) or not np.isfinite(ns) or ns == 0:
            raise QualityLPError(f"direction must be a non-zero finite 6-vector, got {direction!r}")
        return s / ns

    def _run(self, S: np.ndarray):
        """Solve unit directions S (t, 6); returns statuses and solutions X (t, n_col) (NaN rows if none)."""
        X = np.full((S.shape[0], self.n_col), np.nan)
        status = []
        for i, s in enumerate(S):
            if self.mu_count == 0:
                status.append("trivial")
                X[i] = 0.0
                continue
            st, x = self._solve_highs(s) if self.solver == "highspy" else self._solve_linprog(s)
            status.append(st)
            if x is not None:
                X[i] = x
        return status, X

    def _unpack(self, S, status, X):
        """Batched: α (t,), forces (t, m, 3), activations (t, T) and our residuals from solutions X."""
        t = S.shape[0]
        nl = self.mu_count * self.h
        solved = np.array([st in ("optimal", "trivial") for st in status])
        Xs = np.where(solved[:, None], X, 0.0)
        lam = Xs[:, :nl].reshape(t, self.mu_count, self.h)
        acts = Xs[:, nl:nl + self.T]
        alpha = np.maximum(Xs[:, self._ia], 0.0) + 0.0  # α >= 0 is a bound: no -0.0 / -1e-17 from the solver
        alpha[~solved] = [math.inf if st == "unbounded" else math.nan for st, ok in zip(status, solved) if not ok]
        f_u = np.einsum("ijk,jkc->ijc", lam, self._E)  # (t, mu, 3)
        forces = np.zeros((t, self.m, 3))
        forces[:, self._idx] = f_u
        res = self._residuals(f_u, acts, np.where(solved, alpha, 0.0), S)
        return alpha, forces, acts, res

    def _residuals(self, f_u, a, alpha, S) -> dict:
        """Max constraint violations over directions, recomputed from solutions (f on the used contacts)."""
        w = np.concatenate([f_u.sum(axis=1), np.cross(self._r[None], f_u).sum(axis=1)], axis=1)  # (t, 6)
        tau_c = np.einsum("jcd,ijc->id", self._J, f_u)
        tau_m = (a * self.P) @ self.M.T
        pyr = np.einsum("jkc,ijc->ijk", self._faces, f_u)
        cap = 0.0
        palm_u = self.is_palm[self._idx]
        if self.params.palm_contacts == "cap" and palm_u.any():
            fn = np.einsum("ijc,jc->ij", f_u[:, palm_u], self._nu[palm_u])
            cap = float(np.max(fn - self.params.palm_force_cap, initial=0.0))
        return {
            "wrench": float(np.abs(w - alpha[:, None] * S).max(initial=0.0)),
            "joint": float(np.abs(tau_c - tau_m).max(initial=0.0)),
            "activation": float(max(np.max(-a, initial=0.0), np.max(a - 1.0, initial=0.0))),
            "pyramid": float(np.max(pyr, initial=0.0)),
            "palm_cap": max(cap, 0.0),
        }

    # -- public ----------------------------------------------------------------------------------------
    def solve(self, direction) -> DirectionSolution:
        """Maximise α along one 6-D wrench direction (normalised here).

        Returns
        -------
        DirectionSolution
            ``alpha`` is ``inf`` for ``status == "unbounded"`` and ``nan`` for a failure.
        """
        S = self._check_direction(direction)[None]
        status, X = self._run(S)
        alpha, forces, acts, res = self._unpack(S, status, X)
        return DirectionSolution(float(alpha[0]), forces[0], acts[0], status[0], res)

    def solve_task(self, task: Task, strict: bool = True) -> QualityResult:
        """Solve every direction of ``task`` and combine them into Q (Eq. 15).

        Parameters
        ----------
        task : Task
        strict : bool
            Raise :class:`QualityLPError` if any LP is unbounded or fails; otherwise record it in
            ``status``/``notes`` (unbounded: α = inf; failed: α = nan and Q = nan).
        """
        if not isinstance(task, Task):
            raise QualityLPError(f"task must be a grasplib.tasks.Task, got {type(task).__name__}")
        mags = task.magnitudes
        S = task.directions
        status, X = self._run(S)
        alphas, forces, acts, res_parts = self._unpack(S, status, X)
        notes = list(self.notes)
        bad = [i for i, st in enumerate(status) if st not in ("optimal", "trivial")]
        if bad:
            msg = (f"task {task.name!r}: LP direction(s) {bad} not solved: "
                   + ", ".join(f"{i}: {status[i]}" for i in bad))
            if strict:
                raise QualityLPError(msg + " (an unbounded LP means contact forces that load no modelled joint "
                                     "can push along the task; check palm handling and contacts)")
            log.warning(msg)
            notes.append(msg)
        if self.mu_count == 0:
            notes.append("no usable contacts: Q = 0")
        q_i = alphas / mags
        if np.any(np.isnan(q_i)):
            Q, binding = math.nan, int(np.flatnonzero(np.isnan(q_i))[0])
        else:
            binding = int(np.argmin(q_i))
            Q = float(q_i[binding]) + 0.0
        return QualityResult(Q=Q, alphas=alphas, binding=binding, forces=forces, activations=acts,
                             residual=float(max(res_parts.values(), default=0.0)),
                             used_contacts=self.used.copy(), notes=notes, status=status, magnitudes=mags,
                             residuals=res_parts, max_forces=self.P.copy(), solver=self.solver,
                             push_directions=self._nu_all.copy())


def grasp_quality(points, normals, jacobians, tendons, task: Task, params: Params = DEFAULT, com=None,
                  is_palm=None, *, solver: str = "auto", strict: bool = True) -> QualityResult:
    """Tendon-driven quality Q of one grasp for one task (Eqs. 9-18).

    Parameters
    ----------
    points : (m, 3) float
        Contact points in the object frame (m).
    normals : (m, 3) float
        Outward object normals at the contacts.
    jacobians : (m, 3, 21) float
        Contact Jacobians in the object frame (m/rad), e.g. ``hand.site_jacobian(q, wrist, sites)``.
    tendons : TendonModel
        ``hand.tendons`` (``.M`` (21, T) m, ``.P`` (T,) N).
    task : Task
    params : Params
    com : (3,) float, optional
        Centre of mass, object frame (default origin).
    is_palm : (m,) bool, optional
        ``hand.site_is_palm[sites]``.
    solver : {"auto", "highspy", "linprog"}
    strict : bool
        See :meth:`QualityLP.solve_task`.

    Returns
    -------
    QualityResult
    """
    lp = QualityLP(points, normals, jacobians, tendons, params, com=com, is_palm=is_palm, solver=solver)
    return lp.solve_task(task, strict=strict)

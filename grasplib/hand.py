"""The hand model: a kinematic tree read from data, with forward kinematics, contact sites, a collision skin
and analytic site Jacobians, all vectorised over any leading batch of poses.

The hand is *data* (``grasplib/data/hand_<name>.json``, format ``grasplib-hand`` version 1); this module only
interprets it. Conventions (docs/architecture.md): right hand, origin at the wrist joint centre, +y distal,
+z palmar, +x radial; 21 DOF in the fixed order of :data:`DOF_NAMES`, positive = flexion / adduction (for the
middle finger positive = ulnar); quaternions ``[w, x, y, z]``; SI units.

Kinematics
----------
Every segment but the palm hangs from a parent segment at a joint with one or two revolute DOF. With the
joint's ``origin`` ``o`` and unit ``axis`` vectors ``a_1, a_2`` given in the parent segment's frame, and the
child's rest orientation ``R_rest`` (also in the parent frame), the child frame is::

    T_child = T_parent · [ Rot(a_1, q_1) · Rot(a_2, q_2) · R_rest | o ]

so the second axis is carried by the first rotation (DOF are chained in the order the joint lists them,
proximal first). At the zero pose every ``Rot`` is the identity. A site Jacobian column of DOF ``j`` is
``w_j × (p − o_j)`` (``w_j`` the DOF's axis and ``o_j`` its joint origin, both posed) for every DOF on the
path from the palm to the site's segment, and zero otherwise.
"""
from __future__ import annotations

import copy
import json
import logging
from functools import cached_property
from importlib import resources

import numpy as np

from .errors import HandError, RecordError
from .geometry import segment_distance, skew

log = logging.getLogger(__name__)

__all__ = ["HandModel", "load_hand", "DOF_NAMES", "FINGERS", "DIGITS", "available_hands"]

#: the four fingers, radial to ulnar (every module names them from here)
FINGERS = ("index", "middle", "ring", "little")
#: the thumb and the four fingers
DIGITS = ("thumb", *FINGERS)

#: The 21 DOF, in the order every joint-angle vector uses (docs/architecture.md).
DOF_NAMES = (("thumb_cmc_flex", "thumb_cmc_add", "thumb_mcp_flex", "thumb_mcp_add", "thumb_ip_flex")
             + tuple(f"{f}_{j}" for f in FINGERS for j in ("mcp_flex", "mcp_add", "pip_flex", "dip_flex")))

FORMAT = "grasplib-hand"
VERSION = 1


def available_hands() -> list[str]:
    """Names of the hand definitions shipped in ``grasplib/data`` (``hand_<name>.json``).

    Returns
    -------
    list of str
        Sorted names, each accepted by :func:`load_hand`.
    """
    files = resources.files("grasplib") / "data"
    return sorted(p.name[5:-5] for p in files.iterdir() if p.name.startswith("hand_") and p.name.endswith(".json"))


def load_hand(name: str = "default") -> "HandModel":
    """Load a hand by package name or from a ``grasplib-hand`` JSON file.

    Parameters
    ----------
    name : str
        A name of :func:`available_hands` (``"default"``: the paper's 21-DOF tendon hand) or a path ending in
        ``.json``.

    Returns
    -------
    HandModel
        The hand (lengths in metres, angles in radians).

    Raises
    ------
    HandError
        An unknown name, or a file that cannot be read or is not a valid hand definition.
    """
    if name.endswith(".json"):
        path = name
        from .inputs import load_json

        try:
            d = load_json(path, "hand definition")
        except (OSError, json.JSONDecodeError) as e:
            raise HandError(f"cannot read hand definition: {e}", path=path) from None
    else:
        res = resources.files("grasplib") / "data" / f"hand_{name}.json"
        if not res.is_file():
            raise HandError(f"no hand named {name!r} (available: {', '.join(available_hands())})")
        path = str(res)
        d = json.loads(res.read_text(encoding="utf-8"))
    return HandModel.from_definition(d, source=path)


def _rot_parts(axis: np.ndarray):
    """(K, K²) of the cross-product matrix of a unit axis: Rot(axis, θ) = I + sin θ K + (1 − cos θ) K²."""
    K = skew(axis)
    return K, K @ K


def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class HandModel:
    """A hand: kinematic tree, limits, 38 contact sites, capsule skin and tendons.

    Build with :func:`load_hand` or :meth:`from_definition`. Every pose method takes joint angles ``q`` of
    shape ``(..., 21)`` (radians, :data:`DOF_NAMES` order) and an optional ``wrist`` ``(..., 4, 4)`` (the hand
    frame in the output frame, e.g. the object frame; ``None`` = identity); the leading shapes broadcast.

    Parameters
    ----------
    definition : dict
        A ``grasplib-hand`` definition (copied).
    source : str
        Where it came from, named in errors.
    """

    def __init__(self, definition: dict, source: str = "<definition>"):
        self._source = source
        self._def = copy.deepcopy(definition)
        self._compile()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_definition(cls, d: dict, source: str = "<definition>") -> "HandModel":
        """A model from a definition dict (as in the JSON file, or :attr:`definition`).

        Parameters
        ----------
        d : dict
            A ``grasplib-hand`` definition (docs/architecture.md).
        source : str
            Where it came from, named in errors.

        Returns
        -------
        HandModel
            The hand.
        """
        if not isinstance(d, dict):
            raise HandError(f"hand definition must be a dict, got {type(d).__name__}", path=source)
        return cls(d, source=source)

    def _fail(self, msg: str):
        raise HandError(f"hand {self._def.get('name', '?')!r}: {msg}", path=self._source)

    def _compile(self) -> None:
        d = self._def
        if d.get("format") != FORMAT or d.get("version") != VERSION:
            self._fail(f"not a {FORMAT} v{VERSION} definition (format={d.get('format')!r}, "
                       f"version={d.get('version')!r})")
        for key in ("name", "dofs", "segments", "capsules", "sites"):
            if key not in d:
                self._fail(f"missing key {key!r}")
        self.name = str(d["name"])

        dofs = d["dofs"]
        self.dof_names = tuple(x["name"] for x in dofs)
        # an imported hand (grasplib.hands) names its own DOF: ``"dof_convention": "mjcf"``
        if self.dof_names != DOF_NAMES and d.get("dof_convention", "grasplib") == "grasplib":
            self._fail(f"DOF names/order differ from the grasplib convention: {self.dof_names}")
        if len(set(self.dof_names)) != len(self.dof_names):
            self._fail("DOF names are not unique")
        self.n_dof = len(self.dof_names)
        self._limits = np.array([x["limits"] for x in dofs], np.float64)
        if self._limits.shape != (self.n_dof, 2) or np.any(self._limits[:, 0] > self._limits[:, 1]):
            self._fail("every DOF needs limits [lo, hi] with lo <= hi (radians)")
        self._limits.setflags(write=False)
        dof_idx = {n: i for i, n in enumerate(self.dof_names)}

        segs = d["segments"]
        self.segment_names = tuple(s["name"] for s in segs)
        self.n_segments = len(segs)
        seg_idx = {n: i for i, n in enumerate(self.segment_names)}
        if len(seg_idx) != self.n_segments:
            self._fail("segment names are not unique")
        self.segment_parent = np.full(self.n_segments, -1, np.int64)
        self.segment_length = np.zeros(self.n_segments)
        self._origin = np.zeros((self.n_segments, 3))
        self._rest = np.tile(np.eye(3), (self.n_segments, 1, 1))
        # one entry per DOF: (segment it moves, rank in its joint's chain, K, K²)
        self._dof_segment = np.full(self.n_dof, -1, np.int64)
        self._axis_local = np.zeros((self.n_dof, 3))
        self._chains: list[list[int]] = []
        for i, s in enumerate(segs):
            parent = s.get("parent")
            chain: list[int] = []
            if parent is None:
                if i != 0:
                    self._fail(f"only the first segment may be the root, {s['name']!r} has no parent")
            else:
                if parent not in seg_idx or seg_idx[parent] >= i:
                    self._fail(f"segment {s['name']!r}: parent {parent!r} must be listed before it")
                self.segment_parent[i] = seg_idx[parent]
                self._origin[i] = s["origin"]
                self._rest[i] = _quat_matrix(s.get("rest_quaternion", [1, 0, 0, 0]))
                for jd in s.get("dofs", []):
                    if jd["name"] not in dof_idx:
                        self._fail(f"segment {s['name']!r}: unknown DOF {jd['name']!r}")
                    k = dof_idx[jd["name"]]
                    if self._dof_segment[k] >= 0:
                        self._fail(f"DOF {jd['name']!r} is used by two joints")
                    ax = np.asarray(jd["axis"], np.float64)
                    if ax.shape != (3,) or not np.isclose(np.linalg.norm(ax), 1.0, atol=1e-6):
                        self._fail(f"DOF {jd['name']!r}: axis must be a unit 3-vector")
                    self._dof_segment[k] = i
                    self._axis_local[k] = ax / np.linalg.norm(ax)
                    chain.append(k)
            self.segment_length[i] = float(s.get("length", 0.0))
            self._chains.append(chain)
        if np.any(self._dof_segment < 0):
            missing = [self.dof_names[k] for k in np.flatnonzero(self._dof_segment < 0)]
            self._fail(f"DOF not attached to any joint: {missing}")
        self._K = np.array([_rot_parts(a)[0] for a in self._axis_local])
        self._K2 = np.array([_rot_parts(a)[1] for a in self._axis_local])
        # ancestors[g, h]: segment h is g or on the path from the palm to g
        anc = np.eye(self.n_segments, dtype=bool)
        for g in range(self.n_segments):
            h = self.segment_parent[g]
            while h >= 0:
                anc[g, h] = True
                h = self.segment_parent[h]
        self._ancestors = anc
        # moves[g, j]: DOF j moves segment g
        self._seg_dof_mask = anc[:, self._dof_segment]

        caps = d["capsules"]
        self.capsule_names = tuple(c.get("name", f"capsule{i}") for i, c in enumerate(caps))
        self.capsule_segment = np.array([seg_idx[c["segment"]] for c in caps], np.int64)
        self._cap_a = np.array([c["a"] for c in caps], np.float64).reshape(-1, 3)
        self._cap_b = np.array([c["b"] for c in caps], np.float64).reshape(-1, 3)
        self.capsule_radius = np.array([c["radius"] for c in caps], np.float64)
        if np.any(self.capsule_radius <= 0):
            self._fail("capsule radii must be positive")
        self.capsule_radius.setflags(write=False)

        sites = d["sites"]
        self.site_names = tuple(s["name"] for s in sites)
        self.n_sites = len(sites)
        self._site_index = {n: i for i, n in enumerate(self.site_names)}
        if len(self._site_index) != self.n_sites:
            self._fail("site names are not unique")
        try:
            self.site_segment = np.array([seg_idx[s["segment"]] for s in sites], np.int64)
        except KeyError as e:
            self._fail(f"site on unknown segment {e}")
        self._site_pos = np.array([s["position"] for s in sites], np.float64)
        self._site_nrm = np.array([s["normal"] for s in sites], np.float64)
        if not np.allclose(np.linalg.norm(self._site_nrm, axis=1), 1.0, atol=1e-6):
            self._fail("site normals must be unit vectors")
        self.site_is_palm = np.array([bool(s.get("palm", False)) for s in sites])
        for a in (self.site_segment, self.site_is_palm, self._site_pos, self._site_nrm):
            a.setflags(write=False)
        self._site_dof_mask = self._seg_dof_mask[self.site_segment]  # (n_sites, n_dof)

        spacing = float(d.get("skin", {}).get("spacing", 0.01))
        self._skin_seg, self._skin_pos, self._skin_nrm = self._build_skin(spacing)
        self._skin_groups = [(g, np.flatnonzero(self._skin_seg == g)) for g in np.unique(self._skin_seg)]
        for a in (self._skin_seg, self._skin_pos, self._skin_nrm):
            a.setflags(write=False)

    def _build_skin(self, spacing: float):
        """Points on every capsule's surface, spaced about ``spacing`` m, minus those buried in another capsule
        of the same or a neighbouring segment at the zero pose (they would be inside the hand)."""
        seg_out, pos_out, nrm_out = [], [], []
        nb = self._ancestors | self._ancestors.T
        nb &= (self._ancestors.sum(1)[:, None] - self._ancestors.sum(1)[None, :]) ** 2 <= 1  # self, parent, child
        A, B, r = self._cap_a, self._cap_b, self.capsule_radius
        # capsule ends in the palm frame at the zero pose, to test burial across segments
        R0, t0 = self._fk_flat(np.zeros((1, self.n_dof)))[:2]
        Aw = np.einsum("cij,cj->ci", R0[0, self.capsule_segment], A) + t0[0, self.capsule_segment]
        Bw = np.einsum("cij,cj->ci", R0[0, self.capsule_segment], B) + t0[0, self.capsule_segment]
        for c in range(len(r)):
            p, n = _capsule_surface(A[c], B[c], r[c], spacing)
            g = self.capsule_segment[c]
            pw = p @ R0[0, g].T + t0[0, g]
            others = [o for o in range(len(r)) if o != c and nb[g, self.capsule_segment[o]]]
            if others:
                dist = segment_distance(pw[:, None, :], Aw[others][None], Bw[others][None]) - r[others][None]
                keep = np.all(dist > -1e-6, axis=1)  # points on a shared boundary stay
                p, n = p[keep], n[keep]
            seg_out.append(np.full(len(p), g, np.int64))
            pos_out.append(p)
            nrm_out.append(n)
        return np.concatenate(seg_out), np.concatenate(pos_out), np.concatenate(nrm_out)

    # ------------------------------------------------------------------ plain properties
    @property
    def definition(self) -> dict:
        """A deep copy of the definition dict; ``HandModel.from_definition(h.definition)`` rebuilds ``h``."""
        return copy.deepcopy(self._def)

    @property
    def limits(self) -> np.ndarray:
        """(21, 2) anatomical range of motion [lo, hi], radians."""
        return self._limits

    @property
    def zero_pose(self) -> np.ndarray:
        """(21,) the reference pose: flat hand, thumb adducted in the palm plane."""
        return np.zeros(self.n_dof)

    @property
    def n_capsules(self) -> int:
        return len(self.capsule_radius)

    @property
    def n_skin(self) -> int:
        """K, the number of skin sample points."""
        return len(self._skin_pos)

    @property
    def skin_segment(self) -> np.ndarray:
        """(K,) segment index of each skin point."""
        return self._skin_seg

    @property
    def site_positions_local(self) -> np.ndarray:
        """(38, 3) site positions in their segment frames (metres)."""
        return self._site_pos

    @property
    def site_normals_local(self) -> np.ndarray:
        """(38, 3) outward site normals in their segment frames."""
        return self._site_nrm

    def site_index(self, name: str) -> int:
        """Index of a contact site by name.

        Parameters
        ----------
        name : str
            A site name of :attr:`site_names`.

        Returns
        -------
        int
            The index (``RecordError`` listing close names when unknown).
        """
        try:
            return self._site_index[name]
        except KeyError:
            raise RecordError(f"hand {self.name!r} has no site {name!r}; sites: {', '.join(self.site_names)}") \
                from None

    def site_indices(self, names) -> np.ndarray:
        """Indices of several site names.

        Parameters
        ----------
        names : iterable of str
            Site names of :attr:`site_names`.

        Returns
        -------
        (n,) int64
            Their indices, in order.
        """
        return np.array([self.site_index(n) for n in names], np.int64)

    def dof_index(self, name: str) -> int:
        """Index of a DOF by name.

        Parameters
        ----------
        name : str
            A DOF name of :attr:`dof_names` (e.g. ``"index_mcp_flex"``).

        Returns
        -------
        int
            Its index in every joint-angle vector.
        """
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise RecordError(f"hand {self.name!r} has no DOF {name!r}; DOF: {', '.join(self.dof_names)}") \
                from None

    def segment_index(self, name: str) -> int:
        """Index of a segment by name.

        Parameters
        ----------
        name : str
            A segment name of :attr:`segment_names` (``"palm"`` is 0).

        Returns
        -------
        int
            Its index.
        """
        try:
            return self.segment_names.index(name)
        except ValueError:
            raise RecordError(f"hand {self.name!r} has no segment {name!r}") from None

    @property
    def dof_segment(self) -> np.ndarray:
        """(21,) index of the segment each DOF moves (the child of its joint)."""
        return self._dof_segment

    def clip(self, q) -> np.ndarray:
        """Joint angles clipped into :attr:`limits`.

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).

        Returns
        -------
        (..., n_dof) float64
            The clipped angles, rad.
        """
        q = np.asarray(q, np.float64)
        return np.clip(q, self._limits[:, 0], self._limits[:, 1])

    def within_limits(self, q, tol: float = 1e-9) -> np.ndarray:
        """Whether every angle is inside the limits.

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        tol : float
            Slack, rad.

        Returns
        -------
        (...) bool ndarray
            One flag per posture.
        """
        q = np.asarray(q, np.float64)
        return np.all((q >= self._limits[:, 0] - tol) & (q <= self._limits[:, 1] + tol), axis=-1)

    def pose_from_dict(self, angles: dict, degrees: bool = False) -> np.ndarray:
        """Joint angles from ``{dof_name: angle}`` (missing DOF = 0).

        Parameters
        ----------
        angles : dict
            DOF name -> angle (an unknown name raises ``RecordError``).
        degrees : bool
            The angles are in degrees (else radians).

        Returns
        -------
        (n_dof,) float64
            Joint angles, rad.
        """
        q = np.zeros(self.n_dof)
        for k, v in angles.items():
            q[self.dof_index(k)] = float(v)
        return np.deg2rad(q) if degrees else q

    @cached_property
    def tendons(self):
        """The hand's :class:`~grasplib.tendons.TendonModel` (Table III), loaded on first use."""
        from .tendons import load_tendons

        spec = self._def.get("tendons")
        if not spec:
            self._fail("definition has no 'tendons' entry")
        if spec.get("kind") == "mujoco":  # posture-dependent moment arms (imported hand): at the zero pose
            return self.tendons_at(self.zero_pose)
        return load_tendons(spec, self.dof_names)

    def tendons_at(self, q):
        """The tendon model at a posture.

        Table III moment arms are constant, so for such a hand this is :attr:`tendons`; an imported hand's
        (``tendons.kind = "mujoco"``) are computed by MuJoCo at ``q`` (:mod:`grasplib.hands.mujoco_tendons`).

        Parameters
        ----------
        q : (n_dof,) array_like
            Joint angles, rad.

        Returns
        -------
        TendonModel
            Moment arms (m) and maximum forces (N) of every tendon.
        """
        spec = self._def.get("tendons") or {}
        if spec.get("kind") != "mujoco":
            return self.tendons
        return self._mujoco_tendons.at(q)

    @cached_property
    def _mujoco_tendons(self):
        """The compiled MuJoCo tendon model of an imported hand (built on first use, shared per MJCF)."""
        from .hands.mujoco_tendons import compiled_tendons

        return compiled_tendons(self, self._def["tendons"])

    def __eq__(self, other) -> bool:
        return isinstance(other, HandModel) and self._def == other._def

    def __hash__(self) -> int:
        return hash(json.dumps(self._def, sort_keys=True))

    def __repr__(self) -> str:
        return (f"HandModel({self.name!r}: {self.n_dof} DOF, {self.n_segments} segments, {self.n_sites} sites, "
                f"{self.n_capsules} capsules, {self.n_skin} skin points)")

    # ------------------------------------------------------------------ kinematics core
    def _prepare(self, q, wrist):
        """Broadcast q (..., 21) and wrist (..., 4, 4) | None; return flat arrays and the batch shape."""
        q = np.asarray(q, np.float64)
        if q.ndim == 0 or q.shape[-1] != self.n_dof:
            raise ValueError(f"joint angles must have shape (..., {self.n_dof}), got {q.shape}")
        if wrist is None:
            batch = q.shape[:-1]
            return q.reshape(-1, self.n_dof), None, batch
        wrist = np.asarray(wrist, np.float64)
        if wrist.ndim < 2 or wrist.shape[-2:] != (4, 4):
            raise ValueError(f"wrist must have shape (..., 4, 4), got {wrist.shape}")
        batch = np.broadcast_shapes(q.shape[:-1], wrist.shape[:-2])
        qf = np.broadcast_to(q, batch + (self.n_dof,)).reshape(-1, self.n_dof)
        wf = np.broadcast_to(wrist, batch + (4, 4)).reshape(-1, 4, 4)
        return qf, wf, batch

    def _fk_flat(self, q: np.ndarray, wrist: np.ndarray | None = None):
        """Posed frames of every segment and every DOF axis.

        Returns R (N, S, 3, 3), t (N, S, 3), axes (N, 21, 3), origins (N, 21, 3) in the output frame.
        """
        N = q.shape[0]
        S = self.n_segments
        axes = np.empty((N, self.n_dof, 3))
        origins = np.empty((N, self.n_dof, 3))
        # contiguous per-segment arrays: batched matmul on strided slices of one big array is ~2x slower
        Rs: list[np.ndarray] = [np.broadcast_to(np.eye(3), (N, 3, 3)) if wrist is None
                                else np.ascontiguousarray(wrist[:, :3, :3])]
        ts: list[np.ndarray] = [np.zeros((N, 3)) if wrist is None else np.ascontiguousarray(wrist[:, :3, 3])]
        s_all = np.sin(q)
        c1_all = 1.0 - np.cos(q)
        for g in range(1, S):
            p = self.segment_parent[g]
            Rg = Rs[p]
            o = Rg @ self._origin[g] + ts[p]
            for k in self._chains[g]:
                axes[:, k] = Rg @ self._axis_local[k]
                origins[:, k] = o
                # Rg · Rot(a, q) = Rg + sin q (Rg K) + (1 − cos q) (Rg K²)
                Rg = (Rg + s_all[:, k, None, None] * (Rg @ self._K[k])
                      + c1_all[:, k, None, None] * (Rg @ self._K2[k]))
            Rs.append(Rg @ self._rest[g])
            ts.append(o)
        R = np.stack(Rs, axis=1)
        t = np.stack(ts, axis=1)
        return R, t, axes, origins

    # ------------------------------------------------------------------ public kinematics
    def segment_frames(self, q, wrist=None) -> np.ndarray:
        """Every segment's frame (palm first, definition order) posed.

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        wrist : (..., 4, 4) array_like, optional
            Hand frame in the output frame (e.g. the object frame); None: the output is the hand frame.

        Returns
        -------
        (..., S, 4, 4) float64
            Segment frames in the output frame, metres.
        """
        qf, wf, batch = self._prepare(q, wrist)
        R, t = self._fk_flat(qf, wf)[:2]
        T = np.zeros(R.shape[:2] + (4, 4))
        T[..., :3, :3] = R
        T[..., :3, 3] = t
        T[..., 3, 3] = 1.0
        return T.reshape(batch + (self.n_segments, 4, 4))

    def _points(self, R, t, seg, pos, nrm=None):
        """Segment-frame points (K, 3) (and normals) on segments ``seg`` (K,) posed by R (N, S, 3, 3), t."""
        if len(seg) <= 64:
            Rs = R[:, seg]
            p = np.einsum("nkij,kj->nki", Rs, pos) + t[:, seg]
            return p if nrm is None else (p, np.einsum("nkij,kj->nki", Rs, nrm))
        # many points: one (N, 3, 3) @ (3, K_g) product per segment instead of gathering (N, K, 3, 3)
        N = R.shape[0]
        p = np.empty((N, len(seg), 3))
        n = None if nrm is None else np.empty((N, len(seg), 3))
        if seg is self._skin_seg:
            groups = self._skin_groups
        else:
            groups = [(g, np.flatnonzero(seg == g)) for g in np.unique(seg)]
        for g, idx in groups:
            Rg = R[:, g]
            p[:, idx] = np.swapaxes(Rg @ pos[idx].T, 1, 2) + t[:, g, None, :]
            if n is not None:
                n[:, idx] = np.swapaxes(Rg @ nrm[idx].T, 1, 2)
        return p if n is None else (p, n)

    def sites(self, q, wrist=None):
        """Contact sites posed.

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        wrist : (..., 4, 4) array_like, optional
            Hand frame in the output frame (e.g. the object frame); None: the output is the hand frame.

        Returns
        -------
        pos : (..., n_sites, 3) float64
            Site positions, metres (38 sites on the default hand).
        normals : (..., n_sites, 3) float64
            Unit normals pointing out of the skin.
        """
        qf, wf, batch = self._prepare(q, wrist)
        R, t = self._fk_flat(qf, wf)[:2]
        p, n = self._points(R, t, self.site_segment, self._site_pos, self._site_nrm)
        return p.reshape(batch + (self.n_sites, 3)), n.reshape(batch + (self.n_sites, 3))

    def skin(self, q, wrist=None):
        """Dense skin samples posed (for collision tests).

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        wrist : (..., 4, 4) array_like, optional
            Hand frame in the output frame (e.g. the object frame); None: the output is the hand frame.

        Returns
        -------
        points : (..., K, 3) float64
            Skin points, metres, K = :attr:`n_skin`.
        normals : (..., K, 3) float64
            Unit outward normals.
        """
        qf, wf, batch = self._prepare(q, wrist)
        R, t = self._fk_flat(qf, wf)[:2]
        p, n = self._points(R, t, self._skin_seg, self._skin_pos, self._skin_nrm)
        return p.reshape(batch + (self.n_skin, 3)), n.reshape(batch + (self.n_skin, 3))

    def capsules(self, q, wrist=None):
        """Collision capsules posed.

        Parameters
        ----------
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        wrist : (..., 4, 4) array_like, optional
            Hand frame in the output frame (e.g. the object frame); None: the output is the hand frame.

        Returns
        -------
        a : (..., C, 3) float64
            One end of each capsule's axis, metres.
        b : (..., C, 3) float64
            The other end, metres.
        radius : (C,) float64
            Radii, metres.
        """
        qf, wf, batch = self._prepare(q, wrist)
        R, t = self._fk_flat(qf, wf)[:2]
        a = self._points(R, t, self.capsule_segment, self._cap_a)
        b = self._points(R, t, self.capsule_segment, self._cap_b)
        C = self.n_capsules
        return a.reshape(batch + (C, 3)), b.reshape(batch + (C, 3)), self.capsule_radius.copy()

    def skin_distance(self, x, q, wrist=None) -> np.ndarray:
        """Signed distance of points to the capsule skin of postures: < 0 inside.

        Parameters
        ----------
        x : (..., P, 3) array_like
            Points in the output frame, metres.
        q : (..., n_dof) array_like
            Joint angles, rad (batch dimensions allowed).
        wrist : (..., 4, 4) array_like, optional
            Hand frame in the output frame (e.g. the object frame); None: the output is the hand frame.

        Returns
        -------
        (..., P) float64
            Signed distances, metres.
        """
        a, b, r = self.capsules(q, wrist)
        x = np.asarray(x, np.float64)
        d = segment_distance(x[..., :, None, :], a[..., None, :, :], b[..., None, :, :]) - r
        return d.min(axis=-1)

    def site_jacobian(self, q, wrist=None, sites=None) -> np.ndarray:
        """Analytic Jacobian of site positions with respect to the joint angles.

        Parameters
        ----------
        q : (..., 21) rad
        wrist : (..., 4, 4) or None
        sites : None (all 38), or a sequence of site indices or names

        Returns
        -------
        J : (..., n, 3, 21) metres per radian, in the same frame as :meth:`sites` (the frame ``wrist`` maps
            into); column j is ``axis_j × (p − origin_j)`` when DOF j is proximal to the site, else 0.
        """
        if sites is None:
            idx = np.arange(self.n_sites)
        else:
            idx = np.array([self.site_index(s) if isinstance(s, str) else int(s) for s in sites], np.int64)
            if idx.size and (idx.min() < -self.n_sites or idx.max() >= self.n_sites):
                raise ValueError(f"site index out of range 0..{self.n_sites - 1}")
        qf, wf, batch = self._prepare(q, wrist)
        R, t, axes, origins = self._fk_flat(qf, wf)
        p = self._points(R, t, self.site_segment[idx], self._site_pos[idx])  # (N, n, 3)
        # w × (p − o) = −[p]× w − (w × o): one batched matmul instead of an (N, n, 21, 3) cross product
        A = np.swapaxes(axes, 1, 2)  # (N, 3, 21)
        Cwo = np.swapaxes(np.cross(axes, origins), 1, 2)  # (N, 3, 21)
        J = -(skew(p) @ A[:, None]) - Cwo[:, None]
        J *= self._site_dof_mask[idx][None, :, None, :]
        return J.reshape(batch + (len(idx), 3, self.n_dof))


def _capsule_surface(a, b, r, spacing):
    """Deterministic roughly even samples (P, 3) and outward normals on a capsule's surface."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    ax = b - a
    L = float(np.linalg.norm(ax))
    u = ax / L if L > 0 else np.array([0.0, 1.0, 0.0])
    # a perpendicular frame (e1, e2) with e2 as close to +z (palmar) as possible, so rings line up palm-side
    ref = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, u)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    n_around = max(6, int(np.ceil(2 * np.pi * r / spacing)))
    phi = (np.arange(n_around) + 0.5) * 2 * np.pi / n_around
    ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2  # (n_around, 3)
    pts, nrm = [], []
    n_len = max(1, int(np.ceil(L / spacing)))
    for s in (np.arange(n_len) + 0.5) / n_len:
        pts.append(a + s * ax + r * ring)
        nrm.append(ring)
    # hemispherical caps: latitude rings whose sample count shrinks toward the pole
    n_lat = max(1, int(np.ceil(0.5 * np.pi * r / spacing)))
    for end, sign in ((a, -1.0), (b, 1.0)):
        for i in range(n_lat):
            lat = (i + 0.5) / n_lat * 0.5 * np.pi  # 0 at the equator, pi/2 at the pole
            m = max(1, int(round(n_around * np.cos(lat))))
            ph = (np.arange(m) + 0.5 * (i % 2)) * 2 * np.pi / m
            dirs = (np.cos(lat) * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)
                    + sign * np.sin(lat) * u)
            pts.append(end + r * dirs)
            nrm.append(dirs)
    return np.concatenate(pts), np.concatenate(nrm)

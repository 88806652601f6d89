"""Retargeting: a grasp of one hand mapped onto another hand by contact-point IK with the target's sites.

1. **Site correspondence** from the hands' topology, so it works between hands that name nothing alike
   (the default hand and an imported MJCF): a *digit* is the chain of jointed segments from the first one
   below the palm to its tip; the **thumb** is the digit whose base lies farthest from the other digits'
   bases; the other digits are ordered by their base's distance to the thumb's (index first). A site on
   digit ``d``, segment ``k`` of it, at fraction ``s`` along it maps to the target's site on digit ``d``,
   segment ``k``, nearest in ``s``; a palm site maps to the target palm site whose nearest digit base is the
   same digit (nearest in distance to it). Two source contacts that land on one target site keep the first.
2. **IK**: the target's wrist (6 DOF) and joint angles (within limits) minimise ``Σ |p_site − c|²`` over the
   mapped contacts ``c`` (the source's contact points), plus ``w_n² Σ |(p_site − L n_site) − (c + L n_c)|²``
   (a point behind each site to a point above its contact: the site faces the surface, not away from it), plus ``w²
   |q − q_start|²`` so that DOF the contacts
   leave free stay at the carried-over posture, by damped Gauss-Newton (Levenberg-Marquardt with
   projection onto the limits), from the wrist that best fits (Kabsch) the sites at each starting posture:
   the source posture carried over (:func:`transfer_posture`: same-named DOF, else each digit segment's
   flexion), the zero pose, mid-range and ``Params.retarget_restarts`` seeded random postures; the lowest
   cost is kept.
3. **Clearance**: from the best fit, a second LM run adds the squared depths of the target skin inside the
   object (capsule-axis probes, depth ``radius − sd``, weight ``Params.retarget_penetration_weight``), so
   fingers that passed through the object are pushed out, trading some contact residual. It runs twice: from
   the fit, and from the fit with the joints that move no contact site (a finger beyond its last contact)
   at zero; the lower cost wins. A grasp whose skin stays deeper than ``Params.retarget_max_penetration``
   is refused (:class:`RetargetError` naming the depth).

   The LM is bound-constrained: a joint at a limit that the descent direction pushes further out is held
   there for the step, which is solved for the other variables; a run ends when no step lowers its cost at
   any damping up to ``Params.retarget_damping_max``, or a nearly undamped step gains less than
   ``Params.retarget_tol``. (Solving for every variable and clipping the step to the limits afterwards is
   not a descent step when a clipped joint is coupled to the others: the clearance phase was rejected at
   every damping it tried and ended where it started, and which local fit the contact phase kept flipped with
   the rounding of the BLAS kernel: 22 mm inside the softball on one CPU, 1.6 mm on another.)
4. **The record**: the target grasp's contacts are the object's closest surface points to the target sites,
   its normals the object's there; its triangle the mapped source triangle (or the largest-area triple when
   that is degenerate); its provenance the source's with ``capture_system = "grasplib-retarget"`` and labels
   ``retarget_of:<source id>``, ``retarget_rms_m:``, ``retarget_max_m:``, ``retarget_penetration_m:<value>``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..params import DEFAULT, Params
from .errors import RetargetError

log = logging.getLogger(__name__)

__all__ = ["RetargetResult", "hand_digits", "retarget_grasp", "site_correspondence", "transfer_posture"]


def hand_digits(hand) -> dict:
    """Topology of a hand: ``{"digits": [[segment, ...] thumb first, then the fingers from the thumb side],
    "site_role": {site: (digit, segment rank, place 0..1 along it) or ("palm", u, v)}}`` (palm coordinates:
    u across the finger bases, in units of their spread; v from the palm origin toward them, in units of
    that distance).
    """
    S = hand.n_segments
    parent = hand.segment_parent
    moves = np.zeros(S, bool)
    moves[np.asarray(hand.dof_segment)] = True
    fixed = np.zeros(S, bool)
    fixed[0] = True
    for g in range(1, S):
        fixed[g] = fixed[parent[g]] and not moves[g]
    children = [[] for _ in range(S)]
    for g in range(1, S):
        children[parent[g]].append(g)
    bases = [g for g in range(1, S) if moves[g] and fixed[parent[g]]]
    chains = []
    for b in bases:
        chain, g = [b], b
        while True:
            nxt = [c for c in children[g] if moves[c]] or children[g]
            if not nxt:
                break
            # follow the longest sub-chain (a digit has one)
            g = max(nxt, key=lambda c: _depth(children, c))
            chain.append(g)
        chains.append(chain)
    if len(chains) < 2:
        raise RetargetError(f"hand {hand.name!r} has {len(chains)} digit(s): retargeting needs a thumb and a "
                            f"finger")
    T0 = hand.segment_frames(hand.zero_pose)
    base_pos = np.array([T0[c[0], :3, 3] for c in chains])
    far = [np.linalg.norm(base_pos[i] - np.delete(base_pos, i, axis=0).mean(axis=0)) for i in range(len(chains))]
    thumb = int(np.argmax(far))
    rest = [i for i in range(len(chains)) if i != thumb]
    # the fingers in a row along their bases' principal axis, starting at the end nearer the thumb
    fb = base_pos[rest]
    centre = fb.mean(axis=0)
    if len(rest) > 1:
        e_u = np.linalg.svd(fb - centre)[2][0]
        if (base_pos[thumb] - centre) @ e_u < 0:
            e_u = -e_u
        rest.sort(key=lambda i: -float((base_pos[i] - centre) @ e_u))
        spread = float(np.ptp((fb - centre) @ e_u))
    else:
        e_u, spread = np.zeros(3), 1.0
    order = [thumb] + rest
    chains = [chains[i] for i in order]
    base_pos = base_pos[order]
    # palm coordinates: u across the finger bases (thumb side +), v from the palm origin toward them
    wrist_to_bases = centre - T0[0, :3, 3]
    reach = float(np.linalg.norm(wrist_to_bases))
    e_v = wrist_to_bases / max(reach, 1e-12)
    seg_role = {g: (d, k) for d, ch in enumerate(chains) for k, g in enumerate(ch)}
    sp, _ = hand.sites(hand.zero_pose)
    ca, cb, cr = hand.capsules(hand.zero_pose)
    role = {}
    for i in range(hand.n_sites):
        g = int(hand.site_segment[i])
        if g in seg_role:
            d, k = seg_role[g]
            a = T0[g, :3, 3]
            if k + 1 < len(chains[d]):  # the bone ends at the next joint
                v = T0[chains[d][k + 1], :3, 3] - a
            else:  # the tip: at the far end of its skin
                mine = np.flatnonzero(hand.capsule_segment == g)
                ends = np.concatenate([ca[mine], cb[mine]])
                far = int(np.argmax(np.linalg.norm(ends - a, axis=1)))
                v = ends[far] - a
                v = v * (1 + cr[mine][far % len(mine)] / max(np.linalg.norm(v), 1e-12))
            s = float((sp[i] - a) @ v / max(v @ v, 1e-18))
            role[i] = (d, k, s)
        else:
            x = sp[i] - centre
            role[i] = ("palm", float(x @ e_u) / max(spread, 1e-12),
                       float((sp[i] - T0[0, :3, 3]) @ e_v) / max(reach, 1e-12))
    # within a segment, a site's place is its rank by fraction (0 proximal .. 1 distal): hands place their
    # sites differently along a phalanx, but in the same order
    by_seg: dict = {}
    for i, r in role.items():
        if r[0] != "palm":
            by_seg.setdefault((r[0], r[1]), []).append(i)
    for members in by_seg.values():
        members.sort(key=lambda i: role[i][2])
        n = len(members)
        for rank, i in enumerate(members):
            d, k, _ = role[i]
            role[i] = (d, k, rank / (n - 1) if n > 1 else 0.5)
    # each digit segment's main DOF (the larger range: flexion) and the sign that makes it flex
    main = {}
    lim = hand.limits
    for d, ch in enumerate(chains):
        for k, g in enumerate(ch):
            dofs = np.flatnonzero(np.asarray(hand.dof_segment) == g)
            if len(dofs):
                j = int(dofs[np.argmax(lim[dofs, 1] - lim[dofs, 0])])
                main[(d, k)] = (j, 1.0 if lim[j, 1] >= -lim[j, 0] else -1.0)
    return {"digits": chains, "site_role": role, "main_dof": main}


def _depth(children, g) -> int:
    return 1 + max((_depth(children, c) for c in children[g]), default=0)


def transfer_posture(q_source, source, target) -> np.ndarray:
    """A starting posture for ``target`` from a ``source`` posture: DOF of the same name copy over; else each
    digit segment's flexion (its main DOF) is carried to the same segment of the target; the rest stay 0."""
    q = np.zeros(target.n_dof)
    q_source = np.asarray(q_source, np.float64)
    same = [n for n in target.dof_names if n in source.dof_names]
    if same:
        for n in same:
            q[target.dof_index(n)] = q_source[source.dof_index(n)]
    else:
        ms, mt = hand_digits(source)["main_dof"], hand_digits(target)["main_dof"]
        for key, (j, sign) in ms.items():
            if key in mt:
                jt, st = mt[key]
                q[jt] = q_source[j] * sign * st
    return target.clip(q)


def site_correspondence(source, target) -> dict:
    """``{source site index: target site index}`` for every source site that has a counterpart."""
    rs = hand_digits(source)["site_role"]
    rt = hand_digits(target)["site_role"]
    out = {}
    for i, r in rs.items():
        if r[0] == "palm":  # nearest in palm coordinates
            cands = [(np.hypot(t[1] - r[1], t[2] - r[2]), j) for j, t in rt.items() if t[0] == "palm"]
        else:
            cands = [(abs(t[2] - r[2]), j) for j, t in rt.items() if t[0] != "palm" and t[0] == r[0]
                     and t[1] == r[1]]
            if not cands:  # the target digit is shorter: its last segment
                same = [t for t in rt.values() if t[0] == r[0]]
                if same:
                    kmax = max(t[1] for t in same)
                    cands = [(abs(t[2] - r[2]), j) for j, t in rt.items() if t[0] == r[0] and t[1] == kmax]
        if cands:
            out[i] = min(cands)[1]
    return out


@dataclass
class RetargetResult:
    """A retargeted grasp with how well the target hand reaches the source's contacts.

    Attributes
    ----------
    record : GraspRecord of the target hand
    source_sites, target_sites : (m,) int, the contacts used, source and target indices
    residuals : (m,) m, distance from each target site to its source contact point after IK
    rms, max : m
    dropped : source contact sites with no (or a duplicate) counterpart on the target
    penetration : m, the target skin's deepest point inside the object (0 = clear)
    penetration_before : m, the same before the clearance phase (contacts only)
    """

    record: object
    source_sites: np.ndarray
    target_sites: np.ndarray
    residuals: np.ndarray
    rms: float
    max: float
    dropped: list
    penetration: float = 0.0
    penetration_before: float = 0.0


def _ik(hand, sites, targets, weights, q0, q_ref, params: Params, W0=None, clear=None):
    """LM over (wrist rotation vector, wrist translation, q), from posture ``q0``, of
    ``Σ weight² |p_site − c|² + w² |q − q_ref|²`` (w = ``Params.retarget_posture_weight``: DOF the contacts leave free
    stay at the reference posture), plus, with ``clear = (probes, radius, surface)``, the squared depths
    ``w_pen² Σ max(0, radius − sd(probe))²`` of the skin's capsule-axis probes inside the object. Starts from
    wrist ``W0`` (default: the Kabsch fit of the sites at ``q0``). Returns (q, W, residuals (m,) in m of each
    site, unweighted, cost)."""
    from ..geometry import axis_angle_matrix, kabsch, pose_matrix

    lo, hi = hand.limits[:, 0], hand.limits[:, 1]
    q_ref = np.clip(q_ref, lo, hi)
    q = np.clip(q0, lo, hi)
    if W0 is None:
        p0, _ = hand.sites(q)
        R, t = kabsch(p0[sites], targets, weights)
        W = pose_matrix(t, R)
    else:
        W = np.asarray(W0, np.float64).copy()
    lam = float(params.retarget_damping)
    w = float(params.retarget_posture_weight)
    n = hand.n_dof
    m = len(sites)

    w_pen = float(params.retarget_penetration_weight)

    def depth(q, W):
        """(k,) penetration depths of the probes and (k, 3) the object normals at their closest points."""
        probes, radius, surface = clear
        x, _ = probes.sites(q, W)
        sd, _, _, nrm = surface.signed_distance(x, return_closest=True)
        return np.maximum(0.0, radius - sd), nrm

    def resid(q, W):
        p, _ = hand.sites(q, W)
        parts = [((p[sites] - targets) * weights[:, None]).reshape(-1), w * (q - q_ref)]
        if clear is not None:
            parts.append(w_pen * depth(q, W)[0])
        return np.concatenate(parts)

    def point_jacobian(model, idx, q, W):
        """(k, 3, 6 + n): d position / d (wrist rotation, wrist translation, q) of sites ``idx``."""
        p, _ = model.sites(q, W)
        pw = p[idx] - W[:3, 3]
        J = np.zeros((len(idx), 3, 6 + n))
        # left perturbation of the wrist: dp = dθ × (p − t) + dt
        J[:, 0, 1], J[:, 0, 2] = pw[:, 2], -pw[:, 1]
        J[:, 1, 0], J[:, 1, 2] = -pw[:, 2], pw[:, 0]
        J[:, 2, 0], J[:, 2, 1] = pw[:, 1], -pw[:, 0]
        J[:, :, 3:6] = np.eye(3)
        J[:, :, 6:] = model.site_jacobian(q, W, sites=idx)
        return J

    r = resid(q, W)
    cost = float(r @ r)
    lam_max = float(params.retarget_damping_max)
    for _ in range(int(params.retarget_max_iter)):
        J = point_jacobian(hand, sites, q, W) * weights[:, None, None]
        rows = [J.reshape(-1, 6 + n), np.hstack([np.zeros((n, 6)), w * np.eye(n)])]
        if clear is not None:
            dep, nrm = depth(q, W)
            Jp = np.zeros((len(dep), 6 + n))
            on = np.flatnonzero(dep > 0)
            if len(on):  # d depth = −n · d x for a probe inside
                Jp[on] = -w_pen * np.einsum("kc,kcj->kj", nrm[on], point_jacobian(clear[0], on, q, W))
            rows.append(Jp)
        A = np.vstack(rows)
        H = A.T @ A
        g = -A.T @ r
        # bounds: a joint at a limit that the descent direction pushes further out is held there, and the step
        # is solved for the other variables. Solving for all and clipping afterwards (projection) is not a
        # descent step when such a joint is coupled to the others: it is rejected at every damping and the run
        # ends where it stands (what left the clearance phase stuck, 22 mm inside the softball)
        held = np.concatenate([np.zeros(6, bool), ((q <= lo) & (g[6:] < 0)) | ((q >= hi) & (g[6:] > 0))])
        free = np.flatnonzero(~held)
        Hf, gf = H[np.ix_(free, free)], g[free]
        Df = np.diag(np.maximum(np.diag(Hf), 1e-9))
        improved, gain = False, 0.0
        while lam <= lam_max:
            step = np.zeros(6 + n)
            step[free] = np.linalg.solve(Hf + lam * Df + 1e-12 * np.eye(len(free)), gf)
            th = step[:3]
            ang = float(np.linalg.norm(th))
            W1 = W.copy()
            W1[:3, :3] = (axis_angle_matrix(th / ang, ang) if ang > 0 else np.eye(3)) @ W[:3, :3]
            W1[:3, 3] = W[:3, 3] + step[3:6]
            q1 = np.clip(q + step[6:], lo, hi)
            r1 = resid(q1, W1)
            c1 = float(r1 @ r1)
            if c1 < cost:
                improved = True
                gain = np.sqrt(cost / m) - np.sqrt(c1 / m)
                q, W, r, cost = q1, W1, r1, c1
                lam = max(lam / 3, 1e-12)
                break
            lam *= 4
        # converged: no step lowers the cost at any damping up to lam_max, or a nearly undamped step gains little
        # (a heavily damped step gains little because it is short: not a reason to stop)
        if not improved or (gain < params.retarget_tol and lam < 1.0):
            break
    return q, W, np.linalg.norm(r[:3 * m].reshape(m, 3), axis=1) / weights, cost


def retarget_grasp(grasp, source, target, object_record, *, target_hand_id: str, params: Params = DEFAULT,
                   rng: np.random.Generator | None = None, surface=None) -> RetargetResult:
    """Map ``grasp`` (a GraspRecord of hand ``source``) onto hand ``target`` (see the module docstring).

    Parameters
    ----------
    grasp : GraspRecord
    source, target : HandModel
    object_record : the grasp's ObjectRecord (for the target contacts on its surface)
    target_hand_id : the library id of the target hand record (the new record's ``hand_id``)
    rng : starting postures (default: seeded from the grasp id, so a retarget is reproducible)
    surface : an optional prebuilt SurfaceQuery of the object

    Returns
    -------
    RetargetResult

    Raises
    ------
    RetargetError
        fewer than 3 of the grasp's contacts have a counterpart on ``target``, or the target's skin stays
        deeper than ``Params.retarget_max_penetration`` inside the object after the clearance phase.
    """
    from ..mesh import mesh_from_record
    from ..proximity import SurfaceQuery
    from ..records import GraspRecord, Provenance, triangle_is_degenerate

    corr = site_correspondence(source, target)
    src_sites = np.asarray(grasp.contact_sites, np.int64)
    used_src, used_tgt, targets, dropped = [], [], [], []
    for k, s in enumerate(src_sites):
        t = corr.get(int(s))
        if t is None or t in used_tgt:
            dropped.append(source.site_names[s])
            continue
        used_src.append(k)
        used_tgt.append(t)
        targets.append(grasp.contact_points[k])
    if len(used_tgt) < 3:
        raise RetargetError(f"grasp {grasp.id}: only {len(used_tgt)} of its contacts have a counterpart on hand "
                            f"{target.name!r} (need 3)", record=grasp.id)
    sites = np.array(used_tgt, np.int64)
    targets = np.asarray(targets, np.float64)
    # each contact also pulls a point L behind its site (inside the finger) to L above the contact (outside the
    # object): the site's normal turns against the object's, so the finger does not sit inside out
    L = float(params.retarget_normal_offset)
    aug = _offset_hand(target, L)
    m = len(sites)
    ik_sites = np.concatenate([sites, target.n_sites + sites])
    ik_targets = np.concatenate([targets, targets + L * np.asarray(grasp.contact_normals)[used_src]])
    ik_w = np.concatenate([np.ones(m), np.full(m, float(params.retarget_normal_weight))])
    if rng is None:
        rng = np.random.default_rng(int(grasp.id, 16) & 0xFFFFFFFF)
    lo, hi = target.limits[:, 0], target.limits[:, 1]
    q_ref = transfer_posture(grasp.joint_angles, source, target)
    starts = [q_ref, np.clip(np.zeros(target.n_dof), lo, hi), 0.5 * (lo + hi)]
    starts += list(rng.uniform(lo, hi, size=(int(params.retarget_restarts), target.n_dof)))
    best = None
    for q0 in starts:
        q, W, res, cost = _ik(aug, ik_sites, ik_targets, ik_w, q0, q_ref, params)
        if best is None or cost < best[3]:
            best = (q, W, res, cost)
    q, W, res, _ = best
    surface = surface or SurfaceQuery(mesh_from_record(object_record))
    probes, radius = _probe_hand(target, params.prune_axis_spacing)
    depth0 = float(np.max(radius - surface.signed_distance(probes.sites(q, W)[0]), initial=0.0))
    if params.retarget_penetration_weight > 0 and depth0 > 0:
        # second phase from the best fit: push the skin out of the object, trading contact residual for it
        clear = (probes, radius, surface)
        # also from the fit with the joints that move no contact (a finger beyond its last contact) opened
        Jc = target.site_jacobian(q, W, sites=sites)
        loose = np.all(np.abs(Jc) < 1e-12, axis=(0, 1))
        runs = [_ik(aug, ik_sites, ik_targets, ik_w, q, q_ref, params, W0=W, clear=clear)]
        if loose.any():
            q_open = q.copy()
            q_open[loose] = np.clip(0.0, lo, hi)[loose]
            runs.append(_ik(aug, ik_sites, ik_targets, ik_w, q_open, q_ref, params, W0=W, clear=clear))
        q, W, res, _ = min(runs, key=lambda x: x[3])
    depth = float(np.max(radius - surface.signed_distance(probes.sites(q, W)[0]), initial=0.0))
    res = res[:m]  # the contacts' own residuals
    rms = float(np.sqrt(np.mean(res ** 2)))
    if depth > params.retarget_max_penetration:
        raise RetargetError(f"hand {target.name!r} keeps its skin {1e3 * depth:.1f} mm inside the "
                            f"object after the clearance phase (limit retarget_max_penetration "
                            f"{1e3 * params.retarget_max_penetration:.1f} mm; contact RMS {1e3 * rms:.1f} mm): it "
                            f"cannot make this grasp without passing through the object", record=grasp.id)
    # the record's contacts: the object's surface at the target sites
    p, _ = target.sites(q, W)
    cp, _, _, cn = surface.closest(p[sites])
    cn = cn / np.linalg.norm(cn, axis=1, keepdims=True)
    tri_src = [used_src.index(i) for i in np.asarray(grasp.triangle) if i in used_src]
    tri = np.array(tri_src, np.int32) if len(tri_src) == 3 else None
    if tri is None or triangle_is_degenerate(*cp[tri]):
        from itertools import combinations

        area = [(np.linalg.norm(np.cross(cp[b] - cp[a], cp[c] - cp[a])), (a, b, c))
                for a, b, c in combinations(range(len(sites)), 3)]
        tri = np.array(max(area)[1], np.int32)
    pv = grasp.provenance
    prov = Provenance(source_file=pv.source_file, capture_system="grasplib-retarget", subject=pv.subject,
                      date=pv.date, frame=pv.frame,
                      labels=tuple(pv.labels) + (f"retarget_of:{grasp.id}", f"retarget_rms_m:{rms:.6g}",
                                                 f"retarget_max_m:{float(res.max()):.6g}",
                                                 f"retarget_penetration_m:{depth:.6g}"))
    rec = GraspRecord(hand_id=target_hand_id, object_id=grasp.object_id, joint_angles=q, wrist_pose=W,
                      contact_sites=sites.astype(np.int32), contact_points=cp, contact_normals=cn, triangle=tri,
                      region=grasp.region, provenance=prov)
    rec.validate(target.n_dof, target.n_sites)
    log.info("retargeted %s onto %s: %d contacts, RMS %.2g m, max %.2g m, dropped %s", grasp.id, target.name,
             len(sites), rms, float(res.max()), dropped)
    return RetargetResult(record=rec, source_sites=src_sites[used_src], target_sites=sites, residuals=res,
                          rms=rms, max=float(res.max()), dropped=dropped, penetration=depth,
                          penetration_before=depth0)


def _offset_hand(hand, L: float):
    """The hand with a second site ``L`` m behind each contact site (along −normal): site ``i``'s is
    ``n_sites + i``."""
    d = hand.definition
    d["sites"] = d["sites"] + [{**st, "name": f"{st['name']}#in",
                                "position": (np.asarray(st["position"]) - L * np.asarray(st["normal"])).tolist()}
                               for st in d["sites"]]
    return type(hand).from_definition(d, source=f"{hand.name} with offset sites")


def _probe_hand(hand, spacing: float):
    """(HandModel, radius (k,)): the hand with its capsules' axis samples as sites (spacing ``spacing`` m), so
    that the skin's deepest point inside an object is ``max(radius − sd(probe))`` (as the query prunes)."""
    d = hand.definition
    probes, radius = [], []
    for c in d["capsules"]:
        a, b = np.asarray(c["a"], np.float64), np.asarray(c["b"], np.float64)
        k = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing - 1e-6)) + 1)
        for j, s in enumerate(np.linspace(0.0, 1.0, k)):
            probes.append({"name": f"{c['name']}#{j}", "segment": c["segment"], "position": (a + s * (b - a)).tolist(),
                           "normal": [0.0, 0.0, 1.0]})
            radius.append(float(c["radius"]))
    d["sites"] = probes
    return type(hand).from_definition(d, source=f"{hand.name} skin probes"), np.array(radius)

"""``grasplib hand import model.xml``: a grasplib hand definition built from an MJCF (MuJoCo) model.

What is read, from the *compiled* model (so MJCF defaults, frames and ``childclass`` are already resolved):

- **the kinematic tree** below a root body (the palm): every descendant body is a segment; its hinge joints
  are its DOF, in the order MuJoCo applies them. The root is by default the lowest common ancestor of the
  distal-most jointed bodies (for MyoHand the capitate: the wrist and forearm joints above it are left to
  the wrist pose, as the grasplib convention asks). Joints above the root stay at ``qpos0``.
- **joint axes and limits**: a MuJoCo body frame is ``parent · (pos, quat) · Rot(a_1, q_1) · Rot(a_2, q_2)``
  with the axes in the body frame; grasplib's is ``parent · [Rot(a'_1, q_1) Rot(a'_2, q_2) R_rest | o]`` with
  the axes in the parent frame, so ``a' = quat · a`` and ``R_rest = quat`` (exact, no approximation). A
  grasplib angle is ``qpos − qpos0``; limits are ``range − qpos0`` (±π for an unlimited hinge).
  A joint anchor (``jnt_pos``) off the body origin becomes the segment origin: the segment frame is the body
  frame moved to the anchor (kept in ``mjcf.body_offset`` so a body's MuJoCo frame can be recovered).
- **collision geometry as skin**: every geom with a non-zero ``contype`` or ``conaffinity`` becomes a
  capsule; capsules and spheres exactly, other shapes by the capsule along their longest axis (each
  capsule's ``source`` says which). Planes and height fields are skipped.
- **contact sites on the palmar surfaces**: the palmar side of a jointed segment is where its bone's end
  moves under positive rotation of its main DOF (the one with the larger range; the sign is that of the
  larger side of its range, flexion for a finger); two sites on the palmar line of its longest capsule. A
  segment fixed to the palm (metacarpals, the palm itself) takes the mean palmar direction of its children,
  with one site per capsule, marked ``palm``.
- **tendons**: actuators that pull through a tendon (muscles) or drive a joint (motors, one pull-only tendon
  per direction); their moment arms are computed by MuJoCo at each posture asked for (see
  :mod:`grasplib.hands.mujoco_tendons`), from the model stored, without its visual meshes, in the definition.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ..params import DEFAULT, Params
from .errors import HandImportError, require_mujoco

log = logging.getLogger(__name__)

__all__ = ["HandImportError", "import_mjcf", "load_mjcf_model"]


def load_mjcf_model(path):
    """Compile an MJCF file (MjModel), or raise :class:`HandImportError` naming the file."""
    mujoco = require_mujoco()
    path = str(path)
    if not os.path.isfile(path):
        raise HandImportError("no such MJCF file", path=path)
    try:
        return mujoco.MjModel.from_xml_path(path)
    except ValueError as e:  # MuJoCo's compiler errors are ValueError with a multi-line message
        first = " ".join(str(e).split())
        raise HandImportError(f"MuJoCo cannot compile it: {first}", path=path) from None


def _name(mujoco, m, kind, i, fallback):
    n = mujoco.mj_id2name(m, kind, i)
    return n if n else fallback


def _quat_to_matrix(q) -> np.ndarray:
    from ..geometry import quat_to_matrix

    return quat_to_matrix(np.asarray(q, np.float64))


def _default_root(m, jointed: np.ndarray) -> int:
    """Lowest common ancestor of the distal-most jointed bodies (jointed bodies with no jointed descendant)."""
    parent = m.body_parentid
    has_jointed_desc = np.zeros(m.nbody, bool)
    for b in range(m.nbody - 1, 0, -1):  # children come after parents in MuJoCo's body order
        if jointed[b] or has_jointed_desc[b]:
            has_jointed_desc[parent[b]] = True
    tips = [b for b in range(1, m.nbody) if jointed[b] and not has_jointed_desc[b]]

    def path(b):
        out = [b]
        while b != 0:
            b = parent[b]
            out.append(b)
        return out[::-1]

    paths = [path(t) for t in tips]
    lca = 0
    for level in zip(*paths):
        if all(x == level[0] for x in level):
            lca = level[0]
        else:
            break
    # several digits branch at the LCA: it is the palm, even when it carries the wrist's joints; one chain
    # only (a single finger): the palm is the first body above its jointed bodies
    while len(tips) == 1 and lca != 0 and jointed[lca]:
        lca = parent[lca]
    return int(lca)


def _capsule_of_geom(mujoco, m, g):
    """(a, b, radius, how) of geom ``g`` in its body frame; None for a shape with no capsule."""
    T = mujoco.mjtGeom
    typ = int(m.geom_type[g])
    size = m.geom_size[g]
    c = m.geom_pos[g].astype(np.float64)
    R = _quat_to_matrix(m.geom_quat[g])
    if typ == T.mjGEOM_SPHERE:
        return c, c.copy(), float(size[0]), "exact"
    if typ == T.mjGEOM_CAPSULE:
        h = R[:, 2] * size[1]
        return c - h, c + h, float(size[0]), "exact"
    if typ == T.mjGEOM_CYLINDER:
        r, hl = float(size[0]), float(size[1])
        h = R[:, 2] * max(hl - r, 0.0)  # round caps inside the flat ends
        return c - h, c + h, r, "cylinder: capsule inside its length"
    if typ in (T.mjGEOM_ELLIPSOID, T.mjGEOM_BOX):
        k = int(np.argmax(size[:3]))
        others = [size[i] for i in range(3) if i != k]
        r = float(np.sqrt(others[0] * others[1]))
        h = R[:, k] * max(float(size[k]) - r, 0.0)
        kind = "ellipsoid" if typ == T.mjGEOM_ELLIPSOID else "box"
        return c - h, c + h, r, f"{kind}: capsule along its longest axis"
    if typ == T.mjGEOM_MESH:
        mid = int(m.geom_dataid[g])
        v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]].astype(np.float64)
        v = v @ R.T + c
        ctr = v.mean(axis=0)
        _, _, vt = np.linalg.svd(v - ctr, full_matrices=False)
        u = vt[0]
        s = (v - ctr) @ u
        perp = np.linalg.norm((v - ctr) - s[:, None] * u, axis=1)
        r = float(np.median(perp))
        lo, hi = float(s.min()) + r, float(s.max()) - r
        if hi < lo:
            lo = hi = 0.5 * (lo + hi)
        return ctr + lo * u, ctr + hi * u, r, "mesh: capsule along its principal axis, median radius"
    return None


def _unit(v, fallback=None):
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return None if fallback is None else np.asarray(fallback, np.float64)
    return np.asarray(v, np.float64) / n


def import_mjcf(path, *, root: str | None = None, name: str | None = None, params: Params = DEFAULT) -> dict:
    """A ``grasplib-hand`` definition dict from an MJCF file (see the module docstring for what is read).

    Parameters
    ----------
    path : MJCF (.xml) file; its meshes and includes are resolved by MuJoCo relative to it
    root : name of the palm body (default: the lowest common ancestor of the distal-most jointed bodies)
    name : the hand's name (default: the file's stem)
    params : ``hand_import_*`` fields (skin spacing, site placement)

    Returns
    -------
    dict, loadable with :meth:`grasplib.hand.HandModel.from_definition`; DOF are the MJCF's hinge joints
    below the root (``dof_convention = "mjcf"``), in MuJoCo's order.

    Raises
    ------
    HandImportError
        the file does not compile, has no hinge joint below the root, or uses joint types a grasplib hand
        cannot represent (ball, slide, free below the root; two anchors in one body).
    """
    mujoco = require_mujoco()
    path = str(path)
    m = load_mjcf_model(path)
    OB = mujoco.mjtObj
    JT = mujoco.mjtJoint
    jointed = m.body_jntnum > 0
    hinge_any = np.any(m.jnt_type == JT.mjJNT_HINGE) if m.njnt else False
    if not hinge_any:
        raise HandImportError("the model has no hinge joint, so no finger can move: not a hand", path=path)

    if root is None:
        r = _default_root(m, jointed)
    else:
        r = mujoco.mj_name2id(m, OB.mjOBJ_BODY, root)
        if r < 0:
            raise HandImportError(f"no body named {root!r} to use as the palm", path=path)
    # the root's subtree, in MuJoCo body order (parents before children)
    in_tree = np.zeros(m.nbody, bool)
    in_tree[r] = True
    for b in range(r + 1, m.nbody):
        in_tree[b] = in_tree[m.body_parentid[b]]
    bodies = [r] + [b for b in range(r + 1, m.nbody) if in_tree[b]]
    seg_of_body = {b: i for i, b in enumerate(bodies)}
    body_name = {b: _name(mujoco, m, OB.mjOBJ_BODY, b, f"body{b}") for b in bodies}
    if len(set(body_name.values())) != len(bodies):
        raise HandImportError("body names below the palm are not unique", path=path)

    # --- joints: hinges only below the root; one anchor per body ---
    dofs, anchors, chains = [], {}, {}
    for b in bodies[1:]:
        js = range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
        chain = []
        for j in js:
            jname = _name(mujoco, m, OB.mjOBJ_JOINT, j, f"{body_name[b]}_joint{j}")
            if m.jnt_type[j] != JT.mjJNT_HINGE:
                kind = {int(JT.mjJNT_SLIDE): "slide", int(JT.mjJNT_BALL): "ball",
                        int(JT.mjJNT_FREE): "free"}.get(int(m.jnt_type[j]), "?")
                raise HandImportError(f"joint {jname!r} on body {body_name[b]!r} is a {kind} joint; a grasplib "
                                      f"hand has hinge joints only below the palm", path=path)
            p = m.jnt_pos[j].astype(np.float64)
            if b in anchors and not np.allclose(anchors[b], p, atol=1e-12):
                raise HandImportError(f"body {body_name[b]!r} has joints at two anchors; a grasplib segment "
                                      f"rotates about one point", path=path)
            anchors[b] = p
            q0 = float(m.qpos0[m.jnt_qposadr[j]])
            if m.jnt_limited[j]:
                lo, hi = (float(x) - q0 for x in m.jnt_range[j])
            else:
                lo, hi = -np.pi - q0, np.pi - q0
            dofs.append({"name": jname, "limits": [lo, hi], "limits_deg": [float(np.rad2deg(lo)),
                                                                             float(np.rad2deg(hi))],
                         "mjcf_joint": jname, "qpos0": q0})
            chain.append((len(dofs) - 1, m.jnt_axis[j].astype(np.float64)))
        chains[b] = chain
    if not dofs:
        raise HandImportError(f"no joint below the palm body {body_name[r]!r}: nothing of the hand can move "
                              f"(give the palm with --root)", path=path)
    if len({d["name"] for d in dofs}) != len(dofs):
        raise HandImportError("joint names below the palm are not unique", path=path)

    # --- segments ---
    offset = {b: anchors.get(b, np.zeros(3)) for b in bodies}
    offset[r] = np.zeros(3)
    segments = []
    for b in bodies:
        seg = {"name": body_name[b], "parent": None if b == r else body_name[m.body_parentid[b]]}
        if b != r:
            Q = _quat_to_matrix(m.body_quat[b])
            pb = m.body_parentid[b]
            seg["origin"] = (m.body_pos[b] + Q @ offset[b] - offset[pb]).tolist()
            seg["rest_quaternion"] = [float(x) for x in m.body_quat[b] / np.linalg.norm(m.body_quat[b])]
            seg["joint"] = "+".join(dofs[k]["name"] for k, _ in chains[b]) or None
            seg["dofs"] = [{"name": dofs[k]["name"], "axis": (Q @ (a / np.linalg.norm(a))).tolist()}
                           for k, a in chains[b]]
        segments.append(seg)

    # --- collision geometry -> capsules (segment frames) ---
    capsules = []
    caps_of_seg: dict[int, list[int]] = {}
    skipped_geoms = []
    for b in bodies:
        for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue  # visual only
            gname = _name(mujoco, m, OB.mjOBJ_GEOM, g, f"{body_name[b]}_geom{g}")
            cap = _capsule_of_geom(mujoco, m, g)
            if cap is None or cap[2] <= 0:
                skipped_geoms.append(gname)
                continue
            a, bb, rad, how = cap
            caps_of_seg.setdefault(seg_of_body[b], []).append(len(capsules))
            capsules.append({"name": gname, "segment": body_name[b], "a": (a - offset[b]).tolist(),
                             "b": (bb - offset[b]).tolist(), "radius": rad, "source": f"mjcf geom: {how}"})
    if not capsules:
        raise HandImportError("no collision geometry (contype/conaffinity) below the palm: the hand would "
                              "have no skin", path=path)

    sites = _palmar_sites(segments, dofs, capsules, caps_of_seg, params)
    if len(sites) < 3:
        raise HandImportError(f"only {len(sites)} contact site(s) could be placed (segments without collision "
                              f"geometry get none): a grasp needs 3", path=path)

    tendons = _tendon_spec(mujoco, m, path, [d["mjcf_joint"] for d in dofs])
    stem = Path(path).stem
    definition = {
        "format": "grasplib-hand", "version": 1, "name": name or stem,
        "description": f"imported from MJCF {Path(path).name} (palm body {body_name[r]!r}): {len(dofs)} DOF, "
                       f"{len(segments)} segments, {len(capsules)} capsules, {len(sites)} sites",
        "dof_convention": "mjcf",
        "source": {"mjcf": os.path.abspath(path), "importer": "grasplib.hands.mjcf_import",
                   "skipped_geoms": skipped_geoms},
        "conventions": {"frame": f"the MJCF body frame of {body_name[r]!r} (not re-oriented); a segment frame is "
                                 f"its body frame moved to the joint anchor (mjcf.body_offset)",
                        "angles": "q = qpos - qpos0 of the MJCF joints, radians"},
        "mjcf": {"root_body": body_name[r],
                 "body_offset": {body_name[b]: offset[b].tolist() for b in bodies if np.any(offset[b])},
                 "root_qpos_fixed": "joints above the palm are held at qpos0"},
        "dofs": dofs, "segments": segments, "capsules": capsules, "sites": sites,
        "skin": {"spacing": float(params.hand_import_skin_spacing)},
    }
    if tendons is not None:
        definition["tendons"] = tendons
    log.info("imported %s: %d DOF, %d segments, %d capsules, %d sites, %s", path, len(dofs), len(segments),
             len(capsules), len(sites), f"{len(tendons['actuators'])} actuators" if tendons else "no actuators")
    return definition


def _palmar_sites(segments, dofs, capsules, caps_of_seg, params) -> list[dict]:
    """Contact sites on the palmar side of every segment with collision geometry (see the module docstring)."""
    S = len(segments)
    idx = {s["name"]: i for i, s in enumerate(segments)}
    parent = [-1 if s["parent"] is None else idx[s["parent"]] for s in segments]
    children = [[] for _ in range(S)]
    for i, p in enumerate(parent):
        if p >= 0:
            children[p].append(i)
    rest = [np.eye(3) if i == 0 else _quat_to_matrix(segments[i]["rest_quaternion"]) for i in range(S)]
    dof_idx = {d["name"]: k for k, d in enumerate(dofs)}
    moves = [bool(segments[i].get("dofs")) for i in range(S)]
    fixed_to_palm = np.zeros(S, bool)  # no DOF between the palm and the segment
    fixed_to_palm[0] = True
    for i in range(1, S):
        fixed_to_palm[i] = fixed_to_palm[parent[i]] and not moves[i]

    def bone(i):
        """Unit bone direction in the segment frame: toward its children's origins, else along its capsule."""
        ends = [np.asarray(segments[c]["origin"]) for c in children[i]]
        if ends:
            return _unit(np.mean(ends, axis=0))
        best = max(caps_of_seg.get(i, []), key=lambda c: _cap_len(capsules[c]), default=None)
        if best is None:
            return None
        a, b = np.asarray(capsules[best]["a"]), np.asarray(capsules[best]["b"])
        far = a if np.linalg.norm(a) > np.linalg.norm(b) else b
        return _unit(far)

    normal: list = [None] * S
    for i in range(1, S):
        if not moves[i]:
            continue
        ds = segments[i]["dofs"]
        lims = [dofs[dof_idx[d["name"]]]["limits"] for d in ds]
        k = int(np.argmax([hi - lo for lo, hi in lims]))
        lo, hi = lims[k]
        sign = 1.0 if hi >= -lo else -1.0
        # the axis is stored in the parent frame; in the segment frame it is R_rest^T a
        a = rest[i].T @ np.asarray(ds[k]["axis"])
        u = bone(i)
        if u is not None:
            normal[i] = _unit(sign * np.cross(a, u))
    # fixed segments: mean of their children's palmar normals (children's frames rotated into theirs)
    for i in range(S - 1, -1, -1):
        if normal[i] is None:
            got = [rest[c] @ normal[c] for c in children[i] if normal[c] is not None]
            if got:
                normal[i] = _unit(np.mean(got, axis=0))
    for i in range(1, S):  # still none (a leaf fixed body): its parent's
        if normal[i] is None and normal[parent[i]] is not None:
            normal[i] = rest[i].T @ normal[parent[i]]

    fr = [float(params.hand_import_site_proximal), float(params.hand_import_site_distal)]
    sites = []
    for i in range(S):
        if normal[i] is None or i not in caps_of_seg:
            continue
        seg = segments[i]["name"]
        chosen = caps_of_seg[i] if fixed_to_palm[i] else \
            [max(caps_of_seg[i], key=lambda c: _cap_len(capsules[c]))]
        for c in chosen:
            a, b, rad = np.asarray(capsules[c]["a"]), np.asarray(capsules[c]["b"]), capsules[c]["radius"]
            if np.linalg.norm(a) > np.linalg.norm(b):  # a is the proximal end
                a, b = b, a
            ax = _unit(b - a)
            n = normal[i] if ax is None else _unit(normal[i] - np.dot(normal[i], ax) * ax, fallback=normal[i])
            fracs = [0.5] if fixed_to_palm[i] else fr
            for j, s in enumerate(fracs, start=1):
                p = a + s * (b - a) + rad * n
                label = f"{capsules[c]['name']}" if fixed_to_palm[i] else f"{seg}_{j}"
                sites.append({"name": label, "segment": seg, "position": p.tolist(), "normal": n.tolist(),
                              "palm": bool(fixed_to_palm[i])})
    names = [s["name"] for s in sites]
    if len(set(names)) != len(names):  # capsule names clash with segment-derived names: make them unique
        for k, s in enumerate(sites):
            s["name"] = f"{s['name']}_{k}"
    return sites


def _cap_len(c) -> float:
    return float(np.linalg.norm(np.asarray(c["b"]) - np.asarray(c["a"]))) + 2 * c["radius"]


def _tendon_spec(mujoco, m, path, joint_names):
    """The ``tendons`` entry: the model without visuals (MJCF text) and its force-producing actuators."""
    TR = mujoco.mjtTrn
    G = mujoco.mjtGain
    OB = mujoco.mjtObj
    acts = []
    for u in range(m.nu):
        uname = _name(mujoco, m, OB.mjOBJ_ACTUATOR, u, f"actuator{u}")
        trn = int(m.actuator_trntype[u])
        gear = float(m.actuator_gear[u, 0])
        if trn == TR.mjTRN_TENDON and m.actuator_gaintype[u] == G.mjGAIN_MUSCLE:
            # muscle: pulls only; F0 (gainprm[2]) is resolved by the compiler when given as -1
            acts.append({"name": uname, "kind": "muscle", "tendon": _name(mujoco, m, OB.mjOBJ_TENDON,
                                                                          int(m.actuator_trnid[u, 0]), ""),
                         "gear": gear, "max_force": float(m.actuator_gainprm[u, 2])})
        elif trn in (TR.mjTRN_TENDON, TR.mjTRN_JOINT) and m.actuator_gaintype[u] == G.mjGAIN_FIXED:
            if m.actuator_forcelimited[u]:
                lo, hi = (float(x) for x in m.actuator_forcerange[u])
            else:
                gain = float(m.actuator_gainprm[u, 0])
                c = m.actuator_ctrlrange[u] if m.actuator_ctrllimited[u] else np.array([-1.0, 1.0])
                lo, hi = sorted((gain * float(c[0]), gain * float(c[1])))
            target = int(m.actuator_trnid[u, 0])
            tname = _name(mujoco, m, OB.mjOBJ_TENDON if trn == TR.mjTRN_TENDON else OB.mjOBJ_JOINT, target, "")
            kind = "tendon_motor" if trn == TR.mjTRN_TENDON else "joint_motor"
            # a motor pushes and pulls: two pull-only "tendons", one per sign (torque = gear * force)
            for sign, f in ((1.0, hi), (-1.0, -lo)):
                if f > 0:
                    acts.append({"name": f"{uname}{'+' if sign > 0 else '-'}", "kind": kind, "target": tname,
                                 "gear": gear * sign, "max_force": f})
        else:
            log.info("%s: actuator %s (transmission %d, gain %d) not used as a tendon", path, uname, trn,
                     int(m.actuator_gaintype[u]))
    if not acts:
        return None
    spec = mujoco.MjSpec.from_file(path)
    spec.discard_visual()  # meshes and visual-only geoms: not needed for tendon paths and moment arms
    try:
        xml = spec.to_xml()
        mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise HandImportError(f"cannot store the model's tendons (MuJoCo to_xml round trip failed: "
                              f"{' '.join(str(e).split())})", path=path) from None
    return {"kind": "mujoco", "mjcf_xml": xml, "joints": list(joint_names), "actuators": acts,
            "note": "moment arms: -gear * d(tendon length)/dq computed by MuJoCo (mj_kinematics, mj_comPos, "
                    "mj_tendon) at each posture; joints above the palm at qpos0; forces: muscle F0 or motor "
                    "force limit"}

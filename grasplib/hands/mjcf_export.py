"""``grasplib hand export --mjcf``: any grasplib hand as an MJCF model MuJoCo loads.

The mapping is exact for the kinematics (docs/hands.md): a segment is a body with ``pos = origin`` and
``quat = rest_quaternion``; its DOF are hinge joints at the body origin with axes ``R_rest^T · axis`` (the
definition gives them in the parent frame, MJCF in the body frame), ranges = the DOF limits. So MuJoCo's
``xpos``/``xmat`` at ``qpos = q`` are grasplib's :meth:`~grasplib.hand.HandModel.segment_frames` at ``q``
(``qpos0 = 0``), and each contact site is an MJCF site with its z axis along the site normal.

Skin: each capsule a ``capsule`` geom (``fromto``), a zero-length one a ``sphere``. Tendons: one fixed tendon
per grasplib tendon with ``coef = M[j, t]`` on each joint and a ``general`` actuator with gain ``P[t]`` and
``ctrlrange = [0, 1]``, so the generalised force is ``M (P a)``, the torque model of Eq. 10. For a hand whose
moment arms depend on the posture (an imported hand) the fixed tendons carry the moment arms at the zero pose.
Masses: a capsule geom's volume at :data:`DENSITY`; a segment without geometry gets a tiny inertial so MuJoCo
accepts it.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

__all__ = ["DENSITY", "hand_to_mjcf", "write_mjcf"]

#: kg/m^3, soft tissue, for the exported bodies' masses (simulation needs some; grasplib does not use them)
DENSITY = 1000.0


def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(x))


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name)


def hand_to_mjcf(hand, *, model_name: str | None = None, free: bool = False) -> str:
    """MJCF text of ``hand`` (a :class:`~grasplib.hand.HandModel`).

    Parameters
    ----------
    hand : HandModel
    model_name : the ``<mujoco model=...>`` name (default: the hand's name)
    free : give the palm a free joint (a floating hand) instead of fixing it to the world
    """
    from ..geometry import quat_to_matrix

    d = hand.definition
    root = ET.Element("mujoco", model=model_name or f"grasplib_{hand.name}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep="0.002")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="1", conaffinity="1", density=repr(DENSITY), rgba="0.85 0.7 0.6 1")
    ET.SubElement(default, "site", type="sphere", size="0.002", rgba="0.9 0.1 0.1 1")
    world = ET.SubElement(root, "worldbody")

    segs = d["segments"]
    caps_of = {}
    for c in d["capsules"]:
        caps_of.setdefault(c["segment"], []).append(c)
    sites_of = {}
    for s in d["sites"]:
        sites_of.setdefault(s["segment"], []).append(s)
    limits = {x["name"]: x["limits"] for x in d["dofs"]}
    elem = {}
    for s in segs:
        parent = world if s.get("parent") is None else elem[s["parent"]]
        if s.get("parent") is None:
            b = ET.SubElement(parent, "body", name=_safe(s["name"]), pos="0 0 0")
            if free:
                ET.SubElement(b, "freejoint", name="wrist")
        else:
            q = np.asarray(s.get("rest_quaternion", [1, 0, 0, 0]), np.float64)
            q = q / np.linalg.norm(q)
            b = ET.SubElement(parent, "body", name=_safe(s["name"]), pos=_f(s["origin"]), quat=_f(q))
            Rr = quat_to_matrix(q)
            for jd in s.get("dofs", []):
                ax = Rr.T @ np.asarray(jd["axis"], np.float64)
                ET.SubElement(b, "joint", name=_safe(jd["name"]), type="hinge", pos="0 0 0", axis=_f(ax),
                              range=_f(limits[jd["name"]]), limited="true")
        elem[s["name"]] = b
        for c in caps_of.get(s["name"], []):
            a, e = np.asarray(c["a"], np.float64), np.asarray(c["b"], np.float64)
            if np.linalg.norm(e - a) < 1e-12:
                ET.SubElement(b, "geom", name=_safe(c["name"]), type="sphere", pos=_f(a), size=_f(c["radius"]))
            else:
                ET.SubElement(b, "geom", name=_safe(c["name"]), type="capsule", fromto=_f(np.r_[a, e]),
                              size=_f(c["radius"]))
        if s.get("parent") is not None and not caps_of.get(s["name"]):
            ET.SubElement(b, "inertial", pos="0 0 0", mass="1e-4", diaginertia="1e-9 1e-9 1e-9")
        for st in sites_of.get(s["name"], []):
            ET.SubElement(b, "site", name=_safe(st["name"]), pos=_f(st["position"]), zaxis=_f(st["normal"]))

    tendons = None
    if d.get("tendons"):
        tendons = hand.tendons
    if tendons is not None and tendons.n_tendons:
        ten = ET.SubElement(root, "tendon")
        act = ET.SubElement(root, "actuator")
        for t, name in enumerate(tendons.names):
            fx = ET.SubElement(ten, "fixed", name=_safe(f"tendon_{name}"))
            for j in np.flatnonzero(tendons.M[:, t]):
                ET.SubElement(fx, "joint", joint=_safe(hand.dof_names[j]), coef=repr(float(tendons.M[j, t])))
            ET.SubElement(act, "general", name=_safe(name), tendon=_safe(f"tendon_{name}"), ctrlrange="0 1",
                          ctrllimited="true", gainprm=repr(float(tendons.P[t])), gear="1")
    ET.indent(root, space="  ")
    comment = (f"grasplib hand {hand.name!r} exported by grasplib.hands.mjcf_export: qpos = grasplib joint "
               f"angles (rad); body frames = HandModel.segment_frames")
    return f"<!-- {comment} -->\n" + ET.tostring(root, encoding="unicode") + "\n"


def write_mjcf(hand, path, **kw) -> str:
    """Write :func:`hand_to_mjcf` to ``path`` atomically; returns the path."""
    from .urdf_export import _write_atomic

    return _write_atomic(path, hand_to_mjcf(hand, **kw))

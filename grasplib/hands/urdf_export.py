"""``grasplib hand export --urdf``: any grasplib hand as a URDF robot.

URDF joints have one axis each and the child link's frame is the joint frame, so a grasplib segment becomes
a chain (exact, docs/hands.md)::

    parent --(revolute <dof1>: origin = segment origin, axis = a'_1)--> <segment>__<dof1>
           --(revolute <dof2>: origin = 0, axis = a'_2)--> <segment>__<dof2>
           --(fixed <segment>__rest: rpy = R_rest)--> <segment>

with the axes ``a'`` as the definition gives them (in the parent's orientation; a chained DOF's axis is
carried by the earlier rotations, exactly as in grasplib). A segment without DOF is one fixed joint. Limits
are the DOF limits (effort and velocity are placeholders a simulator may override). Contact sites, which URDF
lacks, are massless fixed child links ``site__<name>`` whose z axis is the site normal. A capsule, which URDF
also lacks, is a cylinder plus two spheres. A ``<mujoco>`` extension block keeps the static links unfused so
MuJoCo can load the file as is.
"""
from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from .mjcf_export import DENSITY, _f, _safe

__all__ = ["hand_to_urdf", "write_urdf"]


def _rpy(R) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z: R = Rz(y) Ry(p) Rx(r)) of a rotation matrix."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():
        # at pitch ±90° scipy sets roll to 0 and warns; the angles it returns still compose to R exactly,
        # which is all URDF needs (the FK test checks it)
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        return Rotation.from_matrix(np.asarray(R, np.float64)).as_euler("xyz")


def _z_to(n) -> np.ndarray:
    """A rotation whose z axis is the unit vector n."""
    n = np.asarray(n, np.float64) / np.linalg.norm(n)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, n)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(n, x), n])


def _inertial(link, mass=1e-4):
    i = ET.SubElement(link, "inertial")
    ET.SubElement(i, "mass", value=repr(float(mass)))
    ET.SubElement(i, "inertia", ixx="1e-9", iyy="1e-9", izz="1e-9", ixy="0", ixz="0", iyz="0")


def hand_to_urdf(hand, *, robot_name: str | None = None) -> str:
    """URDF text of ``hand`` (a :class:`~grasplib.hand.HandModel`)."""
    from ..geometry import quat_to_matrix

    d = hand.definition
    robot = ET.Element("robot", name=robot_name or f"grasplib_{hand.name}")
    mj = ET.SubElement(robot, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", discardvisual="false", balanceinertia="true")
    limits = {x["name"]: x["limits"] for x in d["dofs"]}
    caps_of, sites_of = {}, {}
    for c in d["capsules"]:
        caps_of.setdefault(c["segment"], []).append(c)
    for s in d["sites"]:
        sites_of.setdefault(s["segment"], []).append(s)

    def joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None, lim=None):
        j = ET.SubElement(robot, "joint", name=_safe(name), type=kind)
        ET.SubElement(j, "origin", xyz=_f(xyz), rpy=_f(rpy))
        ET.SubElement(j, "parent", link=_safe(parent))
        ET.SubElement(j, "child", link=_safe(child))
        if axis is not None:
            ET.SubElement(j, "axis", xyz=_f(axis))
            ET.SubElement(j, "limit", lower=repr(float(lim[0])), upper=repr(float(lim[1])), effort="10",
                          velocity="10")

    for s in d["segments"]:
        link = ET.SubElement(robot, "link", name=_safe(s["name"]))
        caps = caps_of.get(s["name"], [])
        mass = 0.0
        for c in caps:
            a, b, r = np.asarray(c["a"], np.float64), np.asarray(c["b"], np.float64), float(c["radius"])
            L = float(np.linalg.norm(b - a))
            mass += DENSITY * (np.pi * r * r * L + 4 / 3 * np.pi * r**3)
            parts = [(a, ("sphere", {"radius": repr(r)}), np.eye(3))]
            if L > 1e-12:
                parts.append((0.5 * (a + b), ("cylinder", {"radius": repr(r), "length": repr(L)}), _z_to(b - a)))
                parts.append((b, ("sphere", {"radius": repr(r)}), np.eye(3)))
            for k, (centre, (shape, attrs), R) in enumerate(parts):
                col = ET.SubElement(link, "collision", name=_safe(f"{c['name']}__{k}"))
                ET.SubElement(col, "origin", xyz=_f(centre), rpy=_f(_rpy(R)))
                geo = ET.SubElement(col, "geometry")
                ET.SubElement(geo, shape, **attrs)
        _inertial(link, mass if mass > 0 else 1e-4)
        if s.get("parent") is not None:
            prev = s["parent"]
            dofs = s.get("dofs", [])
            for k, jd in enumerate(dofs):
                mid = f"{s['name']}__{jd['name']}"
                _inertial(ET.SubElement(robot, "link", name=_safe(mid)))
                joint(jd["name"], "revolute", prev, mid, xyz=s["origin"] if k == 0 else (0, 0, 0),
                      axis=jd["axis"], lim=limits[jd["name"]])
                prev = mid
            Rr = quat_to_matrix(np.asarray(s.get("rest_quaternion", [1, 0, 0, 0]), np.float64))
            joint(f"{s['name']}__rest", "fixed", prev, s["name"], xyz=(0, 0, 0) if dofs else s["origin"],
                  rpy=_rpy(Rr))
        for st in sites_of.get(s["name"], []):
            site = f"site__{st['name']}"
            _inertial(ET.SubElement(robot, "link", name=_safe(site)), 1e-6)
            joint(f"{site}__fixed", "fixed", s["name"], site, xyz=st["position"], rpy=_rpy(_z_to(st["normal"])))
    ET.indent(robot, space="  ")
    return ('<?xml version="1.0"?>\n<!-- grasplib hand ' + repr(hand.name) + " exported by "
            "grasplib.hands.urdf_export: joint positions = grasplib joint angles (rad) -->\n"
            + ET.tostring(robot, encoding="unicode") + "\n")


def write_urdf(hand, path, **kw) -> str:
    """Write :func:`hand_to_urdf` to ``path`` atomically; returns the path."""
    return _write_atomic(path, hand_to_urdf(hand, **kw))


def _write_atomic(path, text: str) -> str:
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path

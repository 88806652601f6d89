"""Helpers for the ingest tests (imported by the other tests/test_ingest*.py files), and their own checks.

``posed_scene`` builds a grasp that touches by construction: it poses the hand, then builds a box whose
face passes through three chosen sites, on the side their normals point to. The box is written in its own
frame; the wrist pose that reproduces the contact is returned.
"""
from __future__ import annotations

import numpy as np
import trimesh

from grasplib.hand import load_hand

HAND = load_hand("default")

#: a power-ish pose: fingers flexed at MCP and PIP, thumb opposed (degrees)
CURL = {"index_mcp_flex": 40, "index_pip_flex": 45, "index_dip_flex": 20,
        "middle_mcp_flex": 40, "middle_pip_flex": 45, "middle_dip_flex": 20,
        "ring_mcp_flex": 40, "ring_pip_flex": 45, "ring_dip_flex": 20,
        "little_mcp_flex": 40, "little_pip_flex": 45, "little_dip_flex": 20,
        "thumb_cmc_flex": 20, "thumb_cmc_add": -30, "thumb_mcp_flex": 20, "thumb_ip_flex": 20}
TIPS = ("index_distal_2", "middle_distal_2", "ring_distal_2")


def pose(angles_deg: dict) -> np.ndarray:
    return HAND.pose_from_dict(angles_deg, degrees=True)


def posed_scene(q=None, touch=TIPS, thickness=0.02, margin=0.02):
    """(q (21,), box trimesh in its own frame, wrist (4, 4) hand frame in the box frame).

    The box face at local z = +thickness/2 contains the three ``touch`` sites; the box lies on the side the
    sites' normals point to (into the object).
    """
    q = pose(CURL) if q is None else q
    P, N = HAND.sites(q)
    idx = [HAND.site_index(s) for s in touch]
    a, b, c = P[idx]
    u = np.cross(b - a, c - a)
    u /= np.linalg.norm(u)
    if u @ N[idx].sum(0) > 0:  # outward normal of the face must oppose the sites' (into-object) normals
        u = -u
    e1 = (b - a) / np.linalg.norm(b - a)
    e2 = np.cross(u, e1)
    R = np.stack([e1, e2, u], 1)  # box frame axes in the hand frame
    local = (P[idx] - a) @ R  # the three points in (e1, e2, u) coordinates, z = 0
    lo, hi = local[:, :2].min(0) - margin, local[:, :2].max(0) + margin
    centre_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -thickness / 2])
    T_box = np.eye(4)  # box frame in the hand frame
    T_box[:3, :3] = R
    T_box[:3, 3] = a + R @ centre_local
    ext = np.array([hi[0] - lo[0], hi[1] - lo[1], thickness])
    box = trimesh.creation.box(extents=ext)
    wrist = np.linalg.inv(T_box)
    return q, box, wrist


def test_posed_scene_touches():
    from grasplib.proximity import SurfaceQuery

    q, box, wrist = posed_scene()
    P, _ = HAND.sites(q, wrist)
    sd = SurfaceQuery(box).signed_distance(P)
    for s in TIPS:
        assert abs(sd[HAND.site_index(s)]) < 1e-9
    assert box.is_watertight and box.volume > 0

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


# --- a third-party (Mixamo-like) BVH written from known hand angles ---------------------------------------

#: grasplib's hand frame in the BVH wrist joint's frame: Mixamo's right hand points along -X (distal), palm
#: down (-Y, palmar), thumb forward (+Z, radial)
MIXAMO_R_OFF = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
MIXAMO_T_OFF = np.array([-0.8, 0.3, 0.2])  # cm: the hand frame's origin in the wrist joint's frame
#: Y-up capture world -> grasplib's Z-up world: +90 degrees about x
YUP_TO_ZUP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
FINGER_JOINTS = {
    "Thumb": ("thumb", [["thumb_cmc_flex", "thumb_cmc_add"], ["thumb_mcp_flex", "thumb_mcp_add"],
                        ["thumb_ip_flex"]]),
    "Index": ("index", [["index_mcp_flex", "index_mcp_add"], ["index_pip_flex"], ["index_dip_flex"]]),
    "Middle": ("middle", [["middle_mcp_flex", "middle_mcp_add"], ["middle_pip_flex"], ["middle_dip_flex"]]),
    "Ring": ("ring", [["ring_mcp_flex", "ring_mcp_add"], ["ring_pip_flex"], ["ring_dip_flex"]]),
    "Pinky": ("little", [["little_mcp_flex", "little_mcp_add"], ["little_pip_flex"], ["little_dip_flex"]]),
}
MIXAMO_MAPPING = """\
# Mixamo-like right hand: Y-up world, centimetres, ZXY channel order
[capture]
length_units = "cm"
wrist = "RightHand"
object = "Prop"
capture_system = "mixamo-like"

[world]
quaternion = [0.7071067811865476, 0.7071067811865476, 0.0, 0.0]

[wrist_offset]
matrix = [[0.0, -1.0, 0.0, -0.8], [0.0, 0.0, -1.0, 0.3], [1.0, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0]]
"""


def mixamo_mapping_text(explicit_index_axes=None) -> str:
    """The mapping file for :func:`mixamo_bvh` (axes from the hand file, except optionally Index2's)."""
    out = [MIXAMO_MAPPING]
    for bvh_name, (_, joints) in FINGER_JOINTS.items():
        for k, dofs in enumerate(joints, start=1):
            out.append(f"[joints.RightHand{bvh_name}{k}]")
            out.append("dofs = [" + ", ".join(f'"{d}"' for d in dofs) + "]")
            if explicit_index_axes is not None and bvh_name == "Index" and k == 2:
                ax, sign = explicit_index_axes
                out.append(f"axes = [{', '.join(repr(float(v)) for v in ax)}]")
                out.append(f"signs = [{sign}]")
            out.append("")
    return "\n".join(out)


def mixamo_bvh(q, T_hand, T_obj, rng, twist_deg: float = 0.0, frames: int = 3) -> str:
    """BVH text of a Mixamo-like skeleton whose last frame has hand angles ``q`` (21,) rad, the hand frame at
    ``T_hand`` and the object ("Prop" joint) at ``T_obj`` in grasplib's world (metres). Earlier frames are
    random. ``twist_deg`` adds a rotation about the Index2 bone that the hand's axes cannot explain."""
    from scipy.spatial.transform import Rotation

    from ingest.bvh import BvhJoint, format_bvh
    from ingest.mapping import compose, hand_joint_axes

    axes = hand_joint_axes(HAND)
    frames_site = HAND.segment_frames(HAND.zero_pose)
    seg = {n: i for i, n in enumerate(HAND.segment_names)}
    ROT = ("Zrotation", "Xrotation", "Yrotation")
    joints = [BvhJoint("Hips", -1, np.zeros(3), ("Xposition", "Yposition", "Zposition") + ROT, 0)]
    chain = [("Spine", [0, 10, 0]), ("RightShoulder", [-5, 30, 0]), ("RightArm", [-10, 0, 0]),
             ("RightForeArm", [-28, 0, 0]), ("RightHand", [-25, 0, 0])]
    for name, off in chain:
        joints.append(BvhJoint(name, len(joints) - 1, np.array(off, float), ROT, 0))
    hand_i = len(joints) - 1
    finger_rows = []  # (joint index, dofs)
    to_bvh = MIXAMO_R_OFF  # hand-frame vectors -> BVH wrist-frame vectors
    for bvh_name, (finger, jl) in FINGER_JOINTS.items():
        segs = ([f"{finger}_metacarpal"] if finger == "thumb" else []) + \
               [f"{finger}_{p}" for p in (("proximal", "distal") if finger == "thumb" else
                                           ("proximal", "middle", "distal"))]
        parent, prev_pos = hand_i, np.zeros(3)
        for k, dofs in enumerate(jl, start=1):
            pos = frames_site[seg[segs[k - 1]], :3, 3] * 100
            pos_b = to_bvh @ pos + MIXAMO_T_OFF
            joints.append(BvhJoint(f"RightHand{bvh_name}{k}", parent, pos_b - prev_pos, ROT, 0))
            finger_rows.append((len(joints) - 1, dofs))
            parent, prev_pos = len(joints) - 1, pos_b
        joints.append(BvhJoint(f"RightHand{bvh_name}{len(jl)}_End", parent, to_bvh @ np.array([0, 2.0, 0]), (), 0,
                               end_site=True))
    joints.append(BvhJoint("Prop", 0, np.zeros(3), ("Xposition", "Yposition", "Zposition") + ROT, 0))
    prop_i = len(joints) - 1
    dof_index = {n: i for i, n in enumerate(HAND.dof_names)}

    def euler(R):
        return Rotation.from_matrix(R).as_euler("ZXY", degrees=True)

    rows = []
    for f in range(frames):
        last = f == frames - 1
        qf = q if last else HAND.clip(q + rng.normal(0, 0.2, q.shape))
        vals: dict = {}
        Rs = {i: Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix() for i in range(hand_i)}
        # BVH world pose of the wrist joint, in cm, from the grasplib world pose of the hand frame
        W = np.eye(4)
        W[:3, :3] = YUP_TO_ZUP
        O = np.eye(4)
        O[:3, :3] = MIXAMO_R_OFF
        O[:3, 3] = MIXAMO_T_OFF / 100
        Th = T_hand if last else T_hand @ _small(rng)
        G = np.linalg.inv(W) @ Th @ np.linalg.inv(O)
        G[:3, 3] *= 100
        # chain above the hand with the hips at 0, then shift the hips so the hand lands at G
        Rg, tg = np.eye(3), np.zeros(3)
        for i in range(hand_i):
            tg = tg + Rg @ joints[i].offset
            Rg = Rg @ Rs[i]
        R_hand_local = Rg.T @ G[:3, :3]
        hips_pos = G[:3, 3] - (tg + Rg @ joints[hand_i].offset)
        vals[0] = np.concatenate([hips_pos, euler(Rs[0])])
        for i in range(1, hand_i):
            vals[i] = euler(Rs[i])
        vals[hand_i] = euler(R_hand_local)
        for ji, dofs in finger_rows:
            ax = np.stack([to_bvh @ axes[d] for d in dofs])
            R = compose(np.array([[qf[dof_index[d]] for d in dofs]]), ax)[0]
            if twist_deg and joints[ji].name == "RightHandIndex2":
                a = axes["index_pip_flex"]  # twist about the bone direction made orthogonal to the axis
                bone = np.array([0.0, 1.0, 0.0]) - a[1] * a
                bone = to_bvh @ (bone / np.linalg.norm(bone))
                R = R @ compose(np.array([[np.deg2rad(twist_deg)]]), bone[None])[0]
            vals[ji] = euler(R)
        To = np.linalg.inv(W) @ T_obj
        To[:3, 3] *= 100  # cm, like the hips position
        Rh = Rs[0]  # Prop is a child of the hips: local = hips^-1 @ world
        Tp = np.eye(4)
        Tp[:3, :3] = Rh
        Tp[:3, 3] = hips_pos
        L = np.linalg.inv(Tp) @ To
        vals[prop_i] = np.concatenate([L[:3, 3], euler(L[:3, :3])])
        rows.append(np.concatenate([vals[i] for i, j in enumerate(joints) if not j.end_site]))
    return format_bvh(joints, np.array(rows), frame_time=1 / 30)


def _small(rng) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
    T[:3, 3] = rng.normal(0, 0.01, 3)
    return T

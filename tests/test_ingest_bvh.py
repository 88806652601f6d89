"""BVH reading, forward kinematics, mapping files and the third-party (Mixamo-like) round trip."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_ingest_util import HAND, mixamo_bvh, mixamo_mapping_text, posed_scene

from grasplib import _toml
from grasplib.errors import CaptureError
from ingest import apply_mapping, compose, decompose, mapping_from_dict, parse_bvh, read_mapping
from ingest.bvh import format_bvh
from ingest.mapping import hand_joint_axes

SIMPLE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Hand
  {
    OFFSET 0 10 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 90 0 0 0 0 0
0 0 0 0 0 0 30 45 60
"""


def test_parse_and_forward_kinematics():
    b = parse_bvh(SIMPLE, "simple.bvh")
    assert b.joint_names == ["Hips", "Hand", "Hand_End"]
    assert b.n_frames == 2 and b.frame_time == pytest.approx(0.04)
    G = b.global_transforms()
    # frame 0: hips at (1,2,3) turned 90 deg about z: the hand's +y offset maps to -x
    np.testing.assert_allclose(G[0, 1, :3, 3], [1 - 10, 2, 3], atol=1e-12)
    np.testing.assert_allclose(G[0, 2, :3, 3], [1 - 15, 2, 3], atol=1e-12)
    # frame 1: intrinsic YXZ, the order the channels are listed
    want = Rotation.from_euler("YXZ", [30, 45, 60], degrees=True).as_matrix()
    np.testing.assert_allclose(b.local_rotations()[1, 1], want, atol=1e-12)


def test_format_round_trip():
    b = parse_bvh(SIMPLE, "simple.bvh")
    b2 = parse_bvh(format_bvh(b.joints, b.motion, b.frame_time))
    assert b2.joint_names == b.joint_names
    np.testing.assert_allclose(b2.motion, b.motion)
    np.testing.assert_allclose(b2.global_transforms(), b.global_transforms(), atol=1e-9)


@pytest.mark.parametrize("text, words", [
    (SIMPLE.replace("0 0 0 0 0 0 30 45 60\n", ""), ["truncated", "1 motion rows"]),
    (SIMPLE[:120], ["truncated"]),
    (SIMPLE.replace("30 45 60", "30 45"), ["line 20", "8 values", "9 channels"]),
    (SIMPLE.replace("30 45 60", "30 abc 60"), ["line 20", "non-numeric", "abc"]),
    (SIMPLE.replace("30 45 60", "30 nan 60"), ["line 20", "NaN"]),
    (SIMPLE.replace("OFFSET 0 10 0", "OFSET 0 10 0"), ["line 8", "unknown keyword", "OFSET"]),
    (SIMPLE.replace("Yrotation Xrotation Zrotation", "Yrotation Xrotation Wrotation"), ["unknown channel"]),
    (SIMPLE.replace("CHANNELS 3", "CHANNELS 4"), ["unknown channel"]),
    (SIMPLE.replace("Frames: 2", "Frames: two"), ["line 17", "frame count"]),
])
def test_bvh_errors_name_file_and_line(text, words):
    with pytest.raises(CaptureError) as ei:
        parse_bvh(text, "bad.bvh")
    msg = str(ei.value)
    assert "bad.bvh" in msg
    for w in words:
        assert w in msg, msg


def test_decompose_exact_and_residual(rng):
    axes = hand_joint_axes(HAND)
    for dofs in (["thumb_cmc_flex", "thumb_cmc_add"], ["index_mcp_flex", "index_mcp_add"], ["ring_pip_flex"]):
        ax = np.stack([axes[d] for d in dofs])
        ang = rng.uniform(-1.2, 1.2, (200, len(dofs)))
        got, res = decompose(compose(ang, ax), ax)
        np.testing.assert_allclose(got, ang, atol=1e-9)
        assert res.max() < 1e-6
    # a rotation about the bone (y) is invisible to a flexion axis (x): all of it is residual
    ax = np.array([[1.0, 0, 0]])
    R = compose(np.array([[0.5, 0.3]]), np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    got, res = decompose(R, ax)
    assert got[0, 0] == pytest.approx(0.5, abs=0.05)
    assert res[0] == pytest.approx(0.3, abs=0.05)


def _scene_bvh(tmp_path, rng, twist=0.0, explicit=None):
    q, box, wrist = posed_scene()
    T_obj = np.eye(4)
    T_obj[:3, :3] = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    T_obj[:3, 3] = [0.3, -0.1, 0.8]
    T_hand = T_obj @ wrist
    (tmp_path / "grasp.bvh").write_text(mixamo_bvh(q, T_hand, T_obj, rng, twist_deg=twist))
    (tmp_path / "mixamo.toml").write_text(mixamo_mapping_text(explicit))
    box.export(tmp_path / "box.obj")
    return q, wrist, T_obj


def test_mixamo_mapping_recovers_angles_and_poses(tmp_path, rng):
    from ingest.bvh import read_bvh

    q, wrist, T_obj = _scene_bvh(tmp_path, rng)
    cap = apply_mapping(read_bvh(tmp_path / "grasp.bvh"), read_mapping(tmp_path / "mixamo.toml"),
                        HAND.dof_names, hand_joint_axes(HAND))
    f = cap.frame_index()
    np.testing.assert_allclose(cap.joint_vector(HAND.dof_names, f), q, atol=1e-7)
    np.testing.assert_allclose(cap.object[f], T_obj, atol=1e-7)
    np.testing.assert_allclose(cap.wrist[f], T_obj @ wrist, atol=1e-7)
    assert max(r[f] for r in cap.residuals.values()) < 1e-6


def test_mapping_explicit_axes_and_sign(tmp_path, rng):
    from test_ingest_util import MIXAMO_R_OFF

    from ingest.bvh import read_bvh

    ax = -(MIXAMO_R_OFF @ hand_joint_axes(HAND)["index_pip_flex"])  # reversed axis, flipped sign
    q, wrist, _ = _scene_bvh(tmp_path, rng, explicit=(ax, -1))
    cap = apply_mapping(read_bvh(tmp_path / "grasp.bvh"), read_mapping(tmp_path / "mixamo.toml"),
                        HAND.dof_names, hand_joint_axes(HAND))
    np.testing.assert_allclose(cap.joint_vector(HAND.dof_names, -1), q, atol=1e-7)


def test_bvh_ingest_end_to_end_with_residual(tmp_path, rng):
    from grasplib.cli import main
    from grasplib.library import Library, validate_library

    q, wrist, _ = _scene_bvh(tmp_path, rng, twist=15.0)
    (tmp_path / "m.toml").write_text("""
[[objects]]
name = "box"
file = "box.obj"
units = "m"
[[grasps]]
object = "box"
capture = "grasp.bvh"
mapping = "mixamo.toml"
""")
    assert main(["ingest", str(tmp_path / "m.toml"), "--library", str(tmp_path / "lib"), "--no-progress"]) == 0
    with Library.open(tmp_path / "lib").snapshot() as snap:
        (g,) = snap.grasps.values()
        np.testing.assert_allclose(g.wrist_pose, wrist, atol=1e-6)
        # the twist about the bone does not leak into the flexion angle
        np.testing.assert_allclose(g.joint_angles, q, atol=1e-6)
        assert any(lab.startswith("mapping residual RightHandIndex2 15.0") for lab in g.provenance.labels)
        assert g.provenance.capture_system == "mixamo-like"
    assert validate_library(tmp_path / "lib") == []


@pytest.mark.parametrize("patch, words", [
    ({"joints": {"RightHandIndex1": {"dofs": ["index_mcp_flex"], "axis": [1, 0, 0]}}}, ["axis", "'axes'"]),
    ({"capture": {"length_units": "inch", "wrist": "RightHand"}}, ["length unit", "inch"]),
    ({"capture": {"wrist": "RightHand"}}, ["length_units"]),
    ({"joints": {"RightHandIndex1": {"dofs": ["index_mcp_flex", "index_mcp_add", "index_pip_flex"]}}},
     ["one or two"]),
])
def test_mapping_file_errors(patch, words):
    doc = {"capture": {"length_units": "cm", "wrist": "RightHand"},
           "joints": {"RightHandIndex1": {"dofs": ["index_mcp_flex"]}}}
    doc.update(patch)
    with pytest.raises(CaptureError) as ei:
        mapping_from_dict(doc, "map.toml")
    for w in words:
        assert w in str(ei.value), str(ei.value)
    assert "map.toml" in str(ei.value)


def test_unmapped_and_unknown_joints(tmp_path, rng):
    from ingest.bvh import read_bvh

    _scene_bvh(tmp_path, rng)
    bvh = read_bvh(tmp_path / "grasp.bvh")
    text = mixamo_mapping_text()
    cut = text.index("[joints.RightHandPinky2]")
    m = mapping_from_dict(_toml.loads(text[:cut]), "cut.toml")
    with pytest.raises(CaptureError, match="without a mapping: RightHandPinky2, RightHandPinky3"):
        apply_mapping(bvh, m, HAND.dof_names, hand_joint_axes(HAND))
    m2 = mapping_from_dict(_toml.loads(text.replace("RightHandIndex1]", "RightHandIndx1]")),
                           "typo.toml")
    with pytest.raises(CaptureError, match="RightHandIndx1.*did you mean 'RightHandIndex1'"):
        apply_mapping(bvh, m2, HAND.dof_names, hand_joint_axes(HAND))
    m3 = mapping_from_dict(_toml.loads(text.replace('"index_pip_flex"', '"index_pip_flx"')),
                           "dof.toml")
    with pytest.raises(CaptureError, match="unknown DOF 'index_pip_flx'.*index_pip_flex"):
        apply_mapping(bvh, m3, HAND.dof_names, hand_joint_axes(HAND))

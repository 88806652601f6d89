"""Joint-position captures (ContactPose layout: 21 OpenPose joints in the object frame): round trips."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from test_ingest_util import HAND, TIPS, posed_scene

from grasplib.cli import main
from grasplib.errors import CaptureError
from grasplib.params import DEFAULT
from ingest.joints import (
    OPENPOSE21,
    hand_joint_positions,
    joint_markers,
    joint_scale,
    read_joints_json,
    write_joints_json,
)
from ingest.markers import PointFitter, scaled_hand


def test_layout_matches_the_kinematics():
    """Wrist at the palm origin, each joint at its segment's origin, tips a distal length beyond the DIP."""
    q = np.full(HAND.n_dof, 0.3)
    J = hand_joint_positions(HAND, q)
    T = HAND.segment_frames(q)
    assert J.shape == (21, 3) and np.allclose(J[0], 0)
    assert np.allclose(J[OPENPOSE21.index("index_pip")], T[HAND.segment_index("index_middle"), :3, 3])
    assert np.allclose(J[OPENPOSE21.index("thumb_mcp")], T[HAND.segment_index("thumb_proximal"), :3, 3])
    L = HAND.definition["segments"][HAND.segment_index("little_distal")]["length"]
    assert np.linalg.norm(J[20] - J[19]) == pytest.approx(L)
    assert len(joint_markers(HAND)) == 21


def test_fit_round_trip_within_2mm(rng):
    """Pose the hand, write its joints, fit: every joint back within 2 mm (also for a scaled subject)."""
    lo, hi = HAND.limits.T
    for scale in (1.0, 1.12):
        hand = scaled_hand(HAND, scale)
        q = lo + (hi - lo) * rng.uniform(0.1, 0.7, HAND.n_dof)
        W = np.eye(4)
        W[:3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        W[:3, 3] = rng.normal(0, 0.1, 3)
        J = hand_joint_positions(hand, q, W)
        s = joint_scale(J[None], HAND)
        assert s == pytest.approx(scale, abs=1e-3)
        fit = PointFitter(HAND, joint_markers(HAND), DEFAULT, scale=s).start_frame(J, np.ones(21, bool))
        R, t, q1, resid, ok, _ = fit
        W1 = np.eye(4)
        W1[:3, :3], W1[:3, 3] = R, t
        assert np.abs(hand_joint_positions(hand, q1, W1) - J).max() < 0.002


def test_joints_capture_ingests(tmp_path):
    """A joints JSON (mm, with an unseen joint) of a hand touching a box ingests to its grasp within 2 mm."""
    q, box, wrist = posed_scene()
    box.export(tmp_path / "box.stl")
    J = hand_joint_positions(HAND, np.repeat(q[None], 5, 0), np.repeat(wrist[None], 5, 0))
    J[2, 7] = np.nan
    write_joints_json(tmp_path / "grasp.json", J, length_units="mm", capture_system="contactpose-like")
    doc = json.loads((tmp_path / "grasp.json").read_text())
    assert doc["frames"][2]["joints"][7] is None and doc["length_units"] == "mm"
    (tmp_path / "m.toml").write_text(f"""[dataset]
name = "joints"

[[objects]]
name = "box"
file = "box.stl"
units = "m"

[[grasps]]
object = "box"
capture = "grasp.json"
format = "joints"
contacts = {list(TIPS)!r}
""".replace("'", '"'))
    lib = tmp_path / "lib"
    assert main(["ingest", str(tmp_path / "m.toml"), "--library", str(lib), "--no-progress"]) == 0
    from grasplib.hand import HandModel
    from grasplib.library import Library, validate_library

    assert not validate_library(lib)
    with Library.open(lib).snapshot() as snap:
        (gid,) = snap.grasp_ids
        g = snap.grasps[gid]
        hand = HandModel.from_definition(snap.hands[g.hand_id].definition)
        assert hand.name == "default"  # the joints' bone lengths are the model's: no scaled hand
        assert g.provenance.frame == 4 and g.provenance.capture_system == "contactpose-like"
        assert np.abs(hand_joint_positions(hand, g.joint_angles, g.wrist_pose) - J[4]).max() < 0.002
        assert [hand.site_names[i] for i in g.contact_sites] == sorted(TIPS, key=hand.site_names.index)


def test_bad_joint_files_are_refused(tmp_path):
    J = hand_joint_positions(HAND, np.zeros(HAND.n_dof))
    p = write_joints_json(tmp_path / "j.json", J)
    doc = json.loads(p.read_text())
    bad = dict(doc, frames=[{"joints": doc["frames"][0]["joints"][:20]}])
    (tmp_path / "short.json").write_text(json.dumps(bad))
    with pytest.raises(CaptureError, match="short.json: frames\\[0\\].joints must list 21 joints"):
        read_joints_json(tmp_path / "short.json")
    (tmp_path / "nounits.json").write_text(json.dumps({k: v for k, v in doc.items() if k != "length_units"}))
    with pytest.raises(CaptureError, match="length_units"):
        read_joints_json(tmp_path / "nounits.json")
    bad = json.loads(json.dumps(doc))
    bad["frames"][0]["joints"][3] = [0, "x", 0]
    (tmp_path / "nan.json").write_text(json.dumps(bad))
    with pytest.raises(CaptureError, match="joints\\[3\\] \\(thumb_ip\\)"):
        read_joints_json(tmp_path / "nan.json")


def test_mano16_layout_round_trip(tmp_path, rng):
    """MANO's 16 joints (no tips, MANO's finger order) read and fit within 2 mm."""
    from ingest.joints import MANO16

    lo, hi = HAND.limits.T
    q = lo + (hi - lo) * rng.uniform(0.1, 0.6, HAND.n_dof)
    J = hand_joint_positions(HAND, q, layout="mano16")
    assert J.shape == (16, 3)
    full = hand_joint_positions(HAND, q)
    assert np.allclose(J[MANO16.index("little_pip")], full[OPENPOSE21.index("little_pip")])
    cap = read_joints_json(write_joints_json(tmp_path / "m.json", J, layout="mano16"))
    assert cap.names == MANO16 and joint_scale(cap.joints, HAND, cap.names) == 1.0
    from ingest.joints import layout_markers

    R, t, q1, *_ = PointFitter(HAND, layout_markers(HAND, MANO16), DEFAULT).start_frame(cap.joints[0],
                                                                                        np.ones(16, bool))
    W = np.eye(4)
    W[:3, :3], W[:3, 3] = R, t
    assert np.abs(hand_joint_positions(HAND, q1, W, layout="mano16") - J).max() < 0.002

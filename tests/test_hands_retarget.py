"""Retargeting grasps between hands, and a library of an imported hand (MyoHand) that a query runs on."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from grasplib.hand import HandModel
from grasplib.library import Library
from grasplib.params import DEFAULT
from grasplib.records import HandRecord

ROOT = Path(__file__).resolve().parents[1]
FAST = DEFAULT.replace(retarget_restarts=1)


@pytest.fixture(scope="module")
def myohand(tmp_path_factory):
    pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'grasplib[hands]')")
    from grasplib.hands.mjcf_import import import_mjcf
    from tests.hands_fixtures import myohand_xml

    d = import_mjcf(myohand_xml(tmp_path_factory.mktemp("myohand")))
    return HandRecord(name=d["name"], definition=d), HandModel.from_definition(d)


def test_correspondence_of_a_hand_with_itself_is_the_identity(hand):
    from grasplib.hands.retarget import hand_digits, site_correspondence

    digits = hand_digits(hand)["digits"]
    assert [hand.segment_names[c[0]] for c in digits] == ["thumb_metacarpal", "index_proximal",
                                                          "middle_proximal", "ring_proximal", "little_proximal"]
    corr = site_correspondence(hand, hand)
    assert len(corr) == hand.n_sites and all(i == j for i, j in corr.items())


def test_retarget_onto_the_same_hand_reaches_the_contacts(hand, lib17):
    """Same hand: the IK fits the contact points at least as well as the captured posture did, near it."""
    from grasplib.hands.retarget import retarget_grasp

    snap = lib17.snapshot()
    hid = snap.hand_ids[0]
    for gid in snap.grasp_ids[:3]:
        g = snap.grasps[gid]
        r = retarget_grasp(g, hand, hand, snap.objects[g.object_id], target_hand_id=hid, params=FAST)
        p, _ = hand.sites(g.joint_angles, g.wrist_pose)
        own = np.sqrt(np.mean(np.sum((p[g.contact_sites] - g.contact_points) ** 2, axis=1)))
        assert r.rms <= own + 1e-9
        assert list(r.target_sites) == list(g.contact_sites) and not r.dropped
        # near it: the fit is not unique (a DIP and a PIP trade off along one fingertip path), and where it
        # lands moves with rounding-level changes of the object (the softball's float32-canonical mesh,
        # ~1e-8 m from the OBJ's text, moves its index DIP from 0.48 to 0.70 rad off the capture)
        assert np.abs(r.record.joint_angles - g.joint_angles).max() < 0.75


@pytest.mark.slow
def test_retarget_onto_myohand(hand, lib17, myohand):
    from grasplib.hands.retarget import retarget_grasp

    rec, myo = myohand
    snap = lib17.snapshot()
    for gid in snap.grasp_ids[2:5]:
        g = snap.grasps[gid]
        obj = snap.objects[g.object_id]
        r = retarget_grasp(g, hand, myo, obj, target_hand_id=rec.id, params=FAST)
        assert r.record.hand_id == rec.id and len(r.target_sites) >= 3
        assert r.rms < 0.006 and r.max < 0.012  # measured 1.8-3.6 mm RMS on paper17
        r.record.validate(myo.n_dof, myo.n_sites)
        assert myo.within_limits(r.record.joint_angles)
        labels = r.record.provenance.labels
        assert f"retarget_of:{gid}" in labels and any(lab.startswith("retarget_rms_m:") for lab in labels)
        # the record's contacts are on the object, at the target's sites, which face it
        p, n = myo.sites(r.record.joint_angles, r.record.wrist_pose)
        d = np.linalg.norm(p[r.target_sites] - r.record.contact_points, axis=1)
        np.testing.assert_allclose(d, r.residuals, atol=0.01)
        facing = -(n[r.target_sites] * r.record.contact_normals).sum(axis=1)
        assert np.median(facing) > np.cos(np.radians(60))
        # the clearance phase never makes the skin go deeper, and reaches a few mm at most (it used to stop
        # where it started when a joint sat at a limit); the depth is in the provenance
        assert r.penetration <= r.penetration_before + 1e-12
        assert r.penetration < 0.003
        assert f"retarget_penetration_m:{r.penetration:.6g}" in labels


@pytest.mark.slow
def test_retarget_onto_myohand_clears_the_softball(hand, lib17, myohand):
    """The softball grasp: the contact fit leaves MyoHand's index finger deep inside the ball; the clearance
    phase must take it out (it used to end 22 mm deep, 20 mm off the index contact, on this machine's BLAS
    kernel, and 1.6 mm deep on another: the bound-clipped LM steps were rejected at every damping tried)."""
    from grasplib.hands.retarget import retarget_grasp

    rec, myo = myohand
    snap = lib17.snapshot()
    gid = next(g for g in snap.grasp_ids if snap.objects[snap.grasps[g].object_id].name == "softball")
    g = snap.grasps[gid]
    r = retarget_grasp(g, hand, myo, snap.objects[g.object_id], target_hand_id=rec.id, params=FAST)
    assert r.penetration_before > 0.01  # the contacts alone put a finger through the ball ...
    assert r.penetration < 0.003 and r.rms < 0.003 and r.max < 0.005  # ... and the clearance takes it out


def test_retarget_refuses_skin_left_inside_the_object(hand, lib17):
    """A retarget whose skin stays deeper than Params.retarget_max_penetration is refused, naming the depth."""
    from grasplib.hands.errors import RetargetError
    from grasplib.hands.retarget import retarget_grasp

    snap = lib17.snapshot()
    g = snap.grasps[snap.grasp_ids[0]]
    obj = snap.objects[g.object_id]
    r = retarget_grasp(g, hand, hand, obj, target_hand_id="x", params=FAST)
    assert 0 < r.penetration <= FAST.retarget_max_penetration
    strict = FAST.replace(retarget_max_penetration=0.5 * r.penetration)
    with pytest.raises(RetargetError, match=r"mm inside the object after the clearance phase"):
        retarget_grasp(g, hand, hand, obj, target_hand_id="x", params=strict)


def test_retarget_needs_three_counterparts(hand, lib17):
    from grasplib.hands.errors import RetargetError
    from grasplib.hands.retarget import retarget_grasp

    d = hand.definition
    keep = {"thumb_distal_2", "index_distal_2"}  # a target hand with two contact sites only
    d["sites"] = [s for s in d["sites"] if s["name"] in keep]
    small = HandModel.from_definition(d)
    snap = lib17.snapshot()
    g = snap.grasps[snap.grasp_ids[0]]
    with pytest.raises(RetargetError, match="need 3"):
        retarget_grasp(g, hand, small, snap.objects[g.object_id], target_hand_id="x", params=FAST)


@pytest.mark.slow
def test_query_with_myohand_grasps_runs(hand, lib17, myohand, tmp_path, capsys):
    """A library of MyoHand grasps (retargeted with `grasplib hand retarget`), indexed and queried; its
    candidates are scored with MuJoCo's moment arms; Parquet and ACRONYM exports of it round-trip exactly."""
    import pandas as pd

    import index
    from grasplib.cli import main
    from grasplib.export.acronym import read_acronym, write_acronym_library
    from grasplib.export.table import read_library_parquet, write_library_parquet
    from grasplib.mesh import mesh_from_record
    from grasplib.query import GraspQuery

    rec, myo = myohand
    snap = lib17.snapshot()
    lib = Library.create(tmp_path / "lib")
    keep = [g for g in snap.grasp_ids if snap.objects[snap.grasps[g].object_id].name in
            ("softball", "mug", "coke_bottle", "phone", "small_ball")]
    with lib.writer() as w:
        w.add_hand(snap.hands[snap.hand_ids[0]])
        w.add_hand(rec)
        for gid in keep:
            w.add_object(snap.objects[snap.grasps[gid].object_id])
            w.add_grasp(snap.grasps[gid])
    assert main(["hand", "retarget", "--library", str(tmp_path / "lib"), "--to", "myohand", "--seed", "0",
                 "--no-progress", "--csv", str(tmp_path / "rt.csv")]) == 0
    out = capsys.readouterr().out
    assert f"{len(keep)} retargeted grasp(s)" in out
    lib = Library.open(tmp_path / "lib")
    mine = [g for g, x in lib.snapshot().grasps.items() if x.hand_id == rec.id]
    assert len(mine) == len(keep)
    # every retarget clears its object (a few mm of skin at most)
    rt = pd.read_csv(tmp_path / "rt.csv")
    assert len(rt) == len(keep) and rt["refused"].isna().all() and (rt["depth_mm"] < 3.0).all()
    index.build(lib, DEFAULT, progress=False)
    # an object none of the retargets was made from: the MyoHand softball grasp aligns on it (with its index
    # finger 22 mm inside the ball, as the retarget left it before its LM held joints at their limits, none did)
    query_obj = next(o for o in snap.objects.values() if o.name == "water_bottle")
    assert query_obj.id not in {snap.grasps[g].object_id for g in keep}
    res = GraspQuery(lib, DEFAULT, task="hold").run(mesh_from_record(query_obj), seed=0)
    assert any(p.grasp_id in mine for p in res.poses)  # MyoHand poses were retrieved ...
    assert any(p.grasp_id in mine and p.survivors > 0 for p in res.poses)  # ... and aligned
    scored = [c for c in res.candidates + res.dropped if c.grasp_id in mine]
    # each was scored by the LP or dropped by the whole-hand validity check, which names its reason
    assert scored and all(np.isfinite(c.Q) or c.failed_check for c in scored)
    assert all(len(c.joint_angles) == myo.n_dof for c in scored)
    # exports of a two-hand library round-trip exactly
    s2 = lib.snapshot()
    write_library_parquet(s2, tmp_path / "pq")
    hands, _, grasps = read_library_parquet(tmp_path / "pq")
    assert {h.id for h in hands} == set(s2.hand_ids) and [g.id for g in grasps] == s2.grasp_ids
    for p in write_acronym_library(s2, tmp_path / "acr"):
        _, _, gs = read_acronym(p)
        for g in gs:
            assert np.array_equal(g.joint_angles, s2.grasps[g.id].joint_angles)

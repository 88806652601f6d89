"""Hands from MJCF: MyoHand (from the installed myo-sim) and a synthetic hand, checked against MuJoCo itself."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.hand import HandModel
from tests.hands_fixtures import SYNTHETIC_HAND, myohand_xml
from grasplib.errors import EXIT_DATA  # data errors exit 5 (docs/architecture.md)

mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'grasplib[hands]')")


@pytest.fixture(scope="module")
def myo(tmp_path_factory):
    from grasplib.hands.mjcf_import import import_mjcf

    path = myohand_xml(tmp_path_factory.mktemp("myohand"))
    d = import_mjcf(path)
    return path, d, HandModel.from_definition(d)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    from grasplib.hands.mjcf_import import import_mjcf

    path = tmp_path_factory.mktemp("synthetic") / "twofinger.xml"
    path.write_text(SYNTHETIC_HAND)
    d = import_mjcf(path)
    return path, d, HandModel.from_definition(d)


def _fk_error(path, d, hand, n=100, seed=0):
    """Largest difference (m, and rotation-matrix entries) between grasplib's FK and MuJoCo's mj_kinematics
    over ``n`` random postures of *every* MJCF joint (those above the palm move the wrist)."""
    m = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    OB = mujoco.mjtObj
    bid = np.array([mujoco.mj_name2id(m, OB.mjOBJ_BODY, s) for s in hand.segment_names])
    jq = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, OB.mjOBJ_JOINT, j)] for j in hand.dof_names])
    off = np.array([d["mjcf"]["body_offset"].get(s, [0, 0, 0]) for s in hand.segment_names])
    on_hand = np.isin(m.site_bodyid, bid)
    site_seg = np.array([np.flatnonzero(bid == b)[0] for b in m.site_bodyid[on_hand]], np.int64)
    err = 0.0
    for _ in range(n):
        qpos = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
        data.qpos[:] = qpos
        mujoco.mj_kinematics(m, data)
        W = np.eye(4)
        W[:3, :3] = data.xmat[bid[0]].reshape(3, 3)
        W[:3, 3] = data.xpos[bid[0]]
        q = qpos[jq] - m.qpos0[jq]
        T = hand.segment_frames(q, W)
        xpos = T[:, :3, 3] - np.einsum("sij,sj->si", T[:, :3, :3], off)  # body origin = segment origin − offset
        err = max(err, np.abs(xpos - data.xpos[bid]).max(),
                  np.abs(T[:, :3, :3] - data.xmat[bid].reshape(-1, 3, 3)).max())
        if on_hand.any():  # the MJCF's own sites (MyoHand: tendon path points), posed by grasplib
            p = np.einsum("sij,sj->si", T[site_seg, :3, :3], m.site_pos[on_hand] - off[site_seg]) + T[site_seg, :3, 3]
            err = max(err, np.abs(p - data.site_xpos[on_hand]).max())
        # grasplib's contact sites, posed by MuJoCo's body frames
        ps, _ = hand.sites(q, W)
        b = bid[hand.site_segment]
        pm = np.einsum("sij,sj->si", data.xmat[b].reshape(-1, 3, 3),
                       hand.site_positions_local + off[hand.site_segment]) + data.xpos[b]
        err = max(err, np.abs(ps - pm).max())
    return err


def test_myohand_imports(myo):
    _, d, hand = myo
    assert d["dof_convention"] == "mjcf"
    assert d["mjcf"]["root_body"] == "capitate_r"  # the wrist and forearm joints are left to the wrist pose
    assert hand.n_dof == 20  # thumb CMC (2), MCP, IP; four fingers x (MCP flex, MCP abd, PIP, DIP)
    assert "pro_sup_r" not in hand.dof_names and "flexion_r" not in hand.dof_names
    assert hand.n_sites >= 30 and hand.site_is_palm.sum() >= 3
    assert hand.n_capsules >= 20 and hand.n_skin > 300
    # every phalanx has two sites, and its flexion moves them toward the side their normals face
    for seg in ("distph2_r", "midph3_r", "distal_thumb_r"):
        assert f"{seg}_1" in hand.site_names and f"{seg}_2" in hand.site_names


def test_myohand_fk_matches_mujoco(myo):
    path, d, hand = myo
    assert _fk_error(path, d, hand, n=100) < 1e-9


def test_synthetic_fk_matches_mujoco(synthetic):
    """Anchors off the body origin, ref offsets, two hinges in one body, an ellipsoid and a cylinder."""
    path, d, hand = synthetic
    assert hand.dof_names == ("f1_flex", "f1_abd", "f1_pip", "f2_flex", "f2_pip", "t_cmc", "t_ip")
    assert d["mjcf"]["root_body"] == "palm"
    assert set(d["mjcf"]["body_offset"]) == {"f1a", "f1b"}
    lo, hi = hand.limits[0]
    assert np.isclose(lo, -0.2 - 0.3) and np.isclose(hi, 1.5 - 0.3)  # q = qpos − ref
    assert _fk_error(path, d, hand, n=100) < 1e-9


def test_palmar_sites_face_the_flexion_side(synthetic):
    """Flexing a finger moves its tip toward where its sites' normals point (the palmar side)."""
    _, _, hand = synthetic
    k = hand.dof_index("f2_flex")
    i = hand.site_index("f2b_2")
    p0, n0 = hand.sites(hand.zero_pose)
    q = hand.zero_pose.copy()
    q[k] = 0.2
    p1, _ = hand.sites(q)
    assert (p1[i] - p0[i]) @ n0[i] > 0


def test_myohand_tendons_are_mujocos(myo):
    """M at a posture is −d(actuator length)/dq, by central differences of MuJoCo's own actuator lengths on the
    original file (independent of the Jacobian the model reads); P is each muscle's F0."""
    path, _, hand = myo
    m = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(m)
    OB = mujoco.mjtObj
    rng = np.random.default_rng(3)
    jq = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, OB.mjOBJ_JOINT, j)] for j in hand.dof_names])
    t0 = hand.tendons
    assert t0.n_tendons >= 25 and t0.M.shape == (hand.n_dof, t0.n_tendons)
    assert any("FDP" in n for n in t0.names) and not any(n.startswith("ECRL") for n in t0.names)
    act = np.array([mujoco.mj_name2id(m, OB.mjOBJ_ACTUATOR, n) for n in t0.names])
    np.testing.assert_array_equal(t0.P, m.actuator_gainprm[act, 2])

    def lengths(qpos):
        data.qpos[:] = qpos
        mujoco.mj_forward(m, data)
        return data.actuator_length[act].copy()

    h = 1e-6
    for _ in range(3):
        q = rng.uniform(hand.limits[:, 0], hand.limits[:, 1])
        M = hand.tendons_at(q).M
        base = m.qpos0.copy()
        base[jq] += q
        for j in range(hand.n_dof):
            up, dn = base.copy(), base.copy()
            up[jq[j]] += h
            dn[jq[j]] -= h
            np.testing.assert_allclose(M[j], -(lengths(up) - lengths(dn)) / (2 * h), atol=1e-8)
    # moment arms depend on the posture (a flexor's arm changes as its joint flexes)
    assert not np.allclose(hand.tendons_at(hand.limits[:, 1]).M, t0.M)


def test_joint_motor_becomes_two_pull_only_tendons(synthetic):
    _, _, hand = synthetic
    t = hand.tendons
    assert t.names == ("f1_motor+", "f1_motor-")
    k = hand.dof_index("f1_flex")
    assert t.M[k].tolist() == [2.0, -2.0] and t.P.tolist() == [1.0, 1.0]


def _cli(argv, capsys):
    from grasplib.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_mjcf_without_joints_one_line_library_unchanged(tmp_path, capsys):
    from grasplib.library import Library

    lib = Library.create(tmp_path / "lib")
    before = (lib.snapshot().id, lib.snapshot().commit)
    bad = tmp_path / "rigid.xml"
    bad.write_text('<mujoco><worldbody><body name="b"><geom type="sphere" size="0.01"/></body>'
                   '</worldbody></mujoco>')
    rc, out, err = _cli(["hand", "import", str(bad), "--library", str(tmp_path / "lib")], capsys)
    assert rc == EXIT_DATA
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "rigid.xml" in lines[0] and "no hinge joint" in lines[0]
    snap = Library.open(tmp_path / "lib").snapshot()
    assert (snap.id, snap.commit) == before and snap.counts["hands"] == 0


def test_unsupported_joints_and_files_are_one_line_errors(tmp_path, capsys):
    slide = tmp_path / "slide.xml"
    slide.write_text('<mujoco><worldbody><body name="palm"><geom type="sphere" size="0.01"/>'
                     '<body name="f"><joint name="s" type="slide"/><joint name="h" axis="1 0 0"/>'
                     '<geom type="sphere" size="0.01"/></body></body></worldbody></mujoco>')
    rc, _, err = _cli(["hand", "import", str(slide), "--out", str(tmp_path / "h.json")], capsys)
    assert rc == EXIT_DATA and "slide joint" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _cli(["hand", "import", str(tmp_path / "missing.xml"), "--out", str(tmp_path / "h.json")],
                      capsys)
    assert rc == EXIT_DATA and "no such MJCF file" in err
    assert not (tmp_path / "h.json").exists()


def test_cli_import_writes_a_loadable_hand_and_adds_it(synthetic, tmp_path, capsys):
    from grasplib.hand import load_hand
    from grasplib.library import Library

    path, d, hand = synthetic
    Library.create(tmp_path / "lib")
    rc, out, _ = _cli(["hand", "import", str(path), "--out", str(tmp_path / "h.json"), "--library",
                       str(tmp_path / "lib")], capsys)
    assert rc == 0, out
    assert load_hand(str(tmp_path / "h.json")) == hand
    snap = Library.open(tmp_path / "lib").snapshot()
    assert [h.definition for h in snap.hands.values()] == [d]

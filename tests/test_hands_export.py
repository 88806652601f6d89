"""Hands out as MJCF and URDF: MuJoCo loads them and its FK is grasplib's to 1e-9 m; tendons carry Eq. 10."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.hand import HandModel

mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'grasplib[hands]')")


def _ids(m, kind, names):
    return np.array([mujoco.mj_name2id(m, kind, n) for n in names])


def _fk_error(hand, m, site_bodies: bool, n=100, seed=1):
    OB = mujoco.mjtObj
    data = mujoco.MjData(m)
    jq = m.jnt_qposadr[_ids(m, OB.mjOBJ_JOINT, hand.dof_names)]
    bid = _ids(m, OB.mjOBJ_BODY, hand.segment_names)
    assert (bid >= 0).all()
    rng = np.random.default_rng(seed)
    err = 0.0
    for _ in range(n):
        q = rng.uniform(hand.limits[:, 0], hand.limits[:, 1])
        data.qpos[:] = 0
        data.qpos[jq] = q
        mujoco.mj_kinematics(m, data)
        T = hand.segment_frames(q)
        p, nrm = hand.sites(q)
        if site_bodies:
            sb = _ids(m, OB.mjOBJ_BODY, [f"site__{s}" for s in hand.site_names])
            sp, sz = data.xpos[sb], data.xmat[sb].reshape(-1, 3, 3)[:, :, 2]
        else:
            sid = _ids(m, OB.mjOBJ_SITE, hand.site_names)
            sp, sz = data.site_xpos[sid], data.site_xmat[sid].reshape(-1, 3, 3)[:, :, 2]
        err = max(err, np.abs(data.xpos[bid] - T[:, :3, 3]).max(),
                  np.abs(data.xmat[bid].reshape(-1, 3, 3) - T[:, :3, :3]).max(),
                  np.abs(sp - p).max(), np.abs(sz - nrm).max())
    return err


def test_default_hand_mjcf_loads_and_fk_matches(hand, tmp_path):
    from grasplib.hands.mjcf_export import write_mjcf

    path = write_mjcf(hand, tmp_path / "hand.xml")
    m = mujoco.MjModel.from_xml_path(path)
    assert m.nq == hand.n_dof and m.nsite == hand.n_sites and m.ngeom == hand.n_capsules
    assert _fk_error(hand, m, site_bodies=False) < 1e-9


def test_mjcf_tendons_give_eq10_torques(hand):
    """MuJoCo's actuator generalised force at controls a is grasplib's M (P a)."""
    from grasplib.hands.mjcf_export import hand_to_mjcf

    m = mujoco.MjModel.from_xml_string(hand_to_mjcf(hand))
    t = hand.tendons
    assert m.nu == t.n_tendons
    data = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    jv = m.jnt_dofadr[_ids(m, mujoco.mjtObj.mjOBJ_JOINT, hand.dof_names)]
    for _ in range(5):
        a = rng.uniform(0, 1, t.n_tendons)
        data.qpos[:] = rng.uniform(hand.limits[:, 0], hand.limits[:, 1])
        data.ctrl[:] = a
        mujoco.mj_forward(m, data)
        np.testing.assert_allclose(data.qfrc_actuator[jv], t.torques(a), rtol=1e-12, atol=1e-12)


def test_default_hand_urdf_loads_and_fk_matches(hand, tmp_path):
    from grasplib.hands.urdf_export import write_urdf

    path = write_urdf(hand, tmp_path / "hand.urdf")
    m = mujoco.MjModel.from_xml_path(path)
    assert m.nq == hand.n_dof
    assert _fk_error(hand, m, site_bodies=True) < 1e-9


def test_mjcf_round_trip_through_the_importer(hand, tmp_path):
    """Exporting the default hand and importing the MJCF gives back its kinematics exactly (and its
    skin capsules), with DOF named as the joints were."""
    from grasplib.hands.mjcf_export import write_mjcf
    from grasplib.hands.mjcf_import import import_mjcf

    d = import_mjcf(write_mjcf(hand, tmp_path / "hand.xml"), root="palm")
    back = HandModel.from_definition(d)
    assert back.dof_names == hand.dof_names and back.segment_names == hand.segment_names
    np.testing.assert_allclose(back.limits, hand.limits, atol=1e-15)
    q = np.random.default_rng(4).uniform(hand.limits[:, 0], hand.limits[:, 1], size=(50, hand.n_dof))
    np.testing.assert_allclose(back.segment_frames(q), hand.segment_frames(q), atol=1e-9)
    a0, b0, r0 = hand.capsules(q)
    a1, b1, r1 = back.capsules(q)
    order = [back.capsule_names.index(n) for n in hand.capsule_names]  # the importer lists them body by body
    a1, b1, r1 = a1[:, order], b1[:, order], r1[order]
    np.testing.assert_allclose(r1, r0)
    # capsule ends may come back swapped (MuJoCo's fromto is symmetric): compare as unordered pairs
    same = np.minimum(np.abs(a1 - a0).max(axis=(0, 2)) + np.abs(b1 - b0).max(axis=(0, 2)),
                      np.abs(a1 - b0).max(axis=(0, 2)) + np.abs(b1 - a0).max(axis=(0, 2)))
    assert same.max() < 1e-9
    # the exported fixed tendons come back as pull-only tendon motors with the same moment arms
    t0, t1 = hand.tendons, back.tendons
    assert t1.names == tuple(f"{n}+" for n in t0.names)
    np.testing.assert_allclose(t1.M, t0.M, atol=1e-15)
    np.testing.assert_allclose(t1.P, t0.P)


def test_cli_export(tmp_path, capsys):
    from grasplib.cli import main

    assert main(["hand", "export", "--mjcf", str(tmp_path / "h.xml"), "--urdf", str(tmp_path / "h.urdf")]) == 0
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "h.xml")).nq == 21
    assert mujoco.MjModel.from_xml_path(str(tmp_path / "h.urdf")).nq == 21

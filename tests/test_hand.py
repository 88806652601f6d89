"""The hand model: data file, forward kinematics, sites, skin, Jacobians, limits, round trips."""
from __future__ import annotations

import json

import numpy as np
import pytest

from grasplib.errors import GrasplibError, RecordError
from grasplib.geometry import quat_to_matrix, random_rigid
from grasplib.hand import DOF_NAMES, FINGERS, HandModel, load_hand


def random_q(hand, rng, n=None):
    lo, hi = hand.limits.T
    size = (hand.n_dof,) if n is None else (n, hand.n_dof)
    return lo + (hi - lo) * rng.random(size)


def expected_site_names():
    names = [f"{f}_{ph}_{k}" for f in FINGERS for ph in ("proximal", "middle", "distal") for k in (1, 2)]
    names += [f"thumb_{ph}_{k}" for ph in ("proximal", "distal") for k in (1, 2)]
    names += ["thumb_metacarpal"]
    names += [f"palm_{c}_{r}" for c in ("thenar", "central", "hypothenar") for r in ("proximal", "distal")]
    names += [f"index_{ph}_radial" for ph in ("proximal", "middle", "distal")]
    return names


def test_names_and_counts(hand):
    assert hand.n_dof == 21 and hand.dof_names == DOF_NAMES
    assert hand.n_sites == 38
    assert sorted(hand.site_names) == sorted(expected_site_names())
    assert hand.site_is_palm.sum() == 6
    assert all(hand.site_names[i].startswith("palm_") for i in np.flatnonzero(hand.site_is_palm))
    assert hand.site_index("index_distal_2") == hand.site_names.index("index_distal_2")
    with pytest.raises(RecordError):
        hand.site_index("index_distal_3")
    # ring and little CMC are fixed: nothing moves their rays, which are part of the palm
    assert not any("cmc" in n for n in DOF_NAMES if n.startswith(("ring", "little")))


def _compose_from_file(d):
    """Segment frames at the zero pose composed straight from the JSON (independent of HandModel)."""
    frames = {}
    for s in d["segments"]:
        T = np.eye(4)
        if s["parent"] is not None:
            L = np.eye(4)
            L[:3, :3] = quat_to_matrix(np.array(s.get("rest_quaternion", [1, 0, 0, 0]), float))
            L[:3, 3] = s["origin"]
            T = frames[s["parent"]] @ L
        frames[s["name"]] = T
    return frames


def test_zero_pose_reproduces_data_file(hand):
    d = hand.definition
    frames = _compose_from_file(d)
    T = hand.segment_frames(hand.zero_pose)
    for i, name in enumerate(hand.segment_names):
        np.testing.assert_allclose(T[i], frames[name], atol=1e-12)
    # palm children sit exactly at their origins
    for s in d["segments"]:
        if s["parent"] == "palm":
            np.testing.assert_allclose(T[hand.segment_index(s["name"]), :3, 3], s["origin"], atol=1e-15)
    pos, nrm = hand.sites(hand.zero_pose)
    for i, s in enumerate(d["sites"]):
        F = frames[s["segment"]]
        np.testing.assert_allclose(pos[i], F[:3, :3] @ s["position"] + F[:3, 3], atol=1e-12)
        np.testing.assert_allclose(nrm[i], F[:3, :3] @ s["normal"], atol=1e-12)


def _fingertip(hand, q, finger, wrist=None):
    T = hand.segment_frames(q, wrist)
    g = hand.segment_index(f"{finger}_distal")
    return T[..., g, :3, :3] @ np.array([0.0, hand.segment_length[g], 0.0]) + T[..., g, :3, 3]


@pytest.mark.parametrize("finger", FINGERS)
def test_mcp_flexion_90_points_finger_palmar(hand, finger):
    q = hand.zero_pose.copy()
    q[hand.dof_index(f"{finger}_mcp_flex")] = np.pi / 2
    mcp = hand.segment_frames(q)[hand.segment_index(f"{finger}_proximal"), :3, 3]
    length = sum(hand.segment_length[hand.segment_index(f"{finger}_{p}")] for p in ("proximal", "middle", "distal"))
    np.testing.assert_allclose(_fingertip(hand, q, finger), mcp + [0, 0, length], atol=1e-12)
    # at the zero pose the finger points distally (+y) from its MCP by the same length
    tip0 = _fingertip(hand, hand.zero_pose, finger)
    assert np.isclose(np.linalg.norm(tip0 - mcp), length)
    assert (tip0 - mcp)[1] > 0.95 * length


def test_signs_flexion_palmar_adduction_toward_middle(hand):
    q0 = hand.zero_pose
    dq = 0.05
    for finger in FINGERS:
        tip0 = _fingertip(hand, q0, finger)
        for joint in ("mcp", "pip", "dip"):
            q = q0.copy()
            q[hand.dof_index(f"{finger}_{joint}_flex")] = dq
            assert _fingertip(hand, q, finger)[2] > tip0[2] + 1e-4, (finger, joint)
        q = q0.copy()
        q[hand.dof_index(f"{finger}_mcp_add")] = dq
        dx = _fingertip(hand, q, finger)[0] - tip0[0]
        # toward the middle finger; the middle finger's positive direction is ulnar (-x), as in Table III DI III
        assert (dx < 0) if finger in ("index", "middle") else (dx > 0), finger
    # thumb: palmar abduction is negative adduction and lifts the thumb toward +z
    g = hand.segment_index("thumb_distal")
    z0 = hand.segment_frames(q0)[g, 2, 3]
    q = q0.copy()
    q[hand.dof_index("thumb_cmc_add")] = -0.5
    assert hand.segment_frames(q)[g, 2, 3] > z0 + 0.01
    # thumb flexion swings it ulnarly (toward -x)
    q = q0.copy()
    q[hand.dof_index("thumb_cmc_flex")] = 0.3
    assert hand.segment_frames(q)[g, 0, 3] < hand.segment_frames(q0)[g, 0, 3] - 0.005


def test_thumb_cmc_axes_non_orthogonal(hand):
    seg = hand.definition["segments"][hand.segment_index("thumb_metacarpal")]
    a1, a2 = (np.array(x["axis"]) for x in seg["dofs"])
    angle = np.degrees(np.arccos(abs(a1 @ a2)))
    assert 60 < angle < 89


def test_jacobian_matches_central_differences(hand, rng):
    for _ in range(4):
        q = random_q(hand, rng)
        wrist = random_rigid(rng, scale=0.3)
        J = hand.site_jacobian(q, wrist)
        assert J.shape == (38, 3, 21)
        h = 1e-6
        E = np.eye(21) * h
        plus = hand.sites(q + E, wrist)[0]   # (21, 38, 3): a batch of 21 perturbed poses
        minus = hand.sites(q - E, wrist)[0]
        fd = np.moveaxis((plus - minus) / (2 * h), 0, -1)  # (38, 3, 21)
        np.testing.assert_allclose(J, fd, atol=1e-8)


def test_jacobian_structure_and_subset(hand, rng):
    q = random_q(hand, rng, 3)
    J = hand.site_jacobian(q)
    # a site on the index distal phalanx depends only on the index DOF
    i = hand.site_index("index_distal_2")
    idx_dofs = [hand.dof_index(n) for n in DOF_NAMES if n.startswith("index")]
    other = np.setdiff1d(np.arange(21), idx_dofs)
    assert np.all(J[:, i][..., other] == 0)
    assert np.all(np.abs(J[:, i][..., idx_dofs]).sum(axis=1) > 0)
    # palm sites do not move with any finger joint
    assert np.all(J[:, hand.site_is_palm] == 0)
    names = ["thumb_distal_2", "little_middle_1"]
    Js = hand.site_jacobian(q, sites=names)
    np.testing.assert_array_equal(Js, J[:, hand.site_indices(names)])
    Ji = hand.site_jacobian(q, sites=[3, 7])
    np.testing.assert_array_equal(Ji, J[:, [3, 7]])


def test_batch_equals_per_pose(hand, rng):
    q = random_q(hand, rng, 6).reshape(2, 3, 21)
    wrist = random_rigid(rng, size=3)  # (3, 4, 4), broadcast against q's (2, 3)
    pos, nrm = hand.sites(q, wrist)
    sk, skn = hand.skin(q, wrist)
    J = hand.site_jacobian(q, wrist)
    T = hand.segment_frames(q, wrist)
    a, b, r = hand.capsules(q, wrist)
    assert pos.shape == (2, 3, 38, 3) and sk.shape == (2, 3, hand.n_skin, 3) and J.shape == (2, 3, 38, 3, 21)
    assert a.shape == (2, 3, hand.n_capsules, 3) and r.shape == (hand.n_capsules,)
    for i in range(2):
        for j in range(3):
            p1, n1 = hand.sites(q[i, j], wrist[j])
            np.testing.assert_allclose(pos[i, j], p1, atol=1e-14)
            np.testing.assert_allclose(nrm[i, j], n1, atol=1e-14)
            np.testing.assert_allclose(sk[i, j], hand.skin(q[i, j], wrist[j])[0], atol=1e-14)
            np.testing.assert_allclose(J[i, j], hand.site_jacobian(q[i, j], wrist[j]), atol=1e-14)
            np.testing.assert_allclose(T[i, j], hand.segment_frames(q[i, j], wrist[j]), atol=1e-14)
    # the wrist acts as a rigid transform on everything
    p_hand = hand.sites(q[0, 1])[0]
    np.testing.assert_allclose(pos[0, 1], p_hand @ wrist[1, :3, :3].T + wrist[1, :3, 3], atol=1e-14)


def test_sites_lie_on_skin(hand, rng):
    for q in (hand.zero_pose, *random_q(hand, rng, 3)):
        pos, nrm = hand.sites(q)
        a, b, r = hand.capsules(q)
        seg_cap = [np.flatnonzero(hand.capsule_segment == g) for g in hand.site_segment]
        own = np.array([min(np.linalg.norm(pos[i] - _closest(a[c], b[c], pos[i])) - r[c] for c in seg_cap[i])
                        for i in range(38)])
        np.testing.assert_allclose(own, 0, atol=1e-6)  # on its segment's capsule surface (JSON has 1 µm digits)
    # at the zero pose no site is buried inside another capsule
    d = hand.skin_distance(hand.sites(hand.zero_pose)[0], hand.zero_pose)
    np.testing.assert_allclose(d, 0, atol=1e-6)


def _closest(a, b, p):
    ab = b - a
    s = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
    return a + s * ab


def test_site_and_skin_normals_point_outward(hand):
    q = hand.zero_pose
    pos, nrm = hand.sites(q)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-6)
    a, b, r = hand.capsules(q)
    for i in range(38):
        caps = np.flatnonzero(hand.capsule_segment == hand.site_segment[i])
        c = caps[np.argmin([abs(np.linalg.norm(pos[i] - _closest(a[k], b[k], pos[i])) - r[k]) for k in caps])]
        radial = pos[i] - _closest(a[c], b[c], pos[i])
        np.testing.assert_allclose(radial / np.linalg.norm(radial), nrm[i], atol=1e-5)
    # palmar sites face +z, the index radial sites face +x
    finger_pads = [hand.site_index(f"{f}_proximal_1") for f in FINGERS] + [hand.site_index("palm_central_distal")]
    assert np.all(nrm[finger_pads, 2] > 0.99)
    radial = hand.site_indices([f"index_{p}_radial" for p in ("proximal", "middle", "distal")])
    assert np.all(nrm[radial, 0] > 0.99)
    sk, skn = hand.skin(q)
    assert 200 <= hand.n_skin <= 2000
    np.testing.assert_allclose(np.linalg.norm(skn, axis=1), 1, atol=1e-9)
    # every skin point is on its own segment's capsule union surface, with the normal pointing away from it
    for g in range(hand.n_segments):
        pts = sk[hand.skin_segment == g]
        caps = np.flatnonzero(hand.capsule_segment == g)
        dist = np.min([np.linalg.norm(pts - np.array([_closest(a[c], b[c], p) for p in pts]), axis=1) - r[c]
                       for c in caps], axis=0)
        np.testing.assert_allclose(dist, 0, atol=1e-9)
    assert np.all(hand.skin_distance(sk + 1e-3 * skn, q) > 0)


def test_clip_and_limits(hand, rng):
    lo, hi = hand.limits.T
    assert np.all(lo <= 0) and np.all(hi >= 0)  # the zero pose is admissible
    q = np.stack([lo - 0.3, hi + 0.3, 0.5 * (lo + hi)])
    c = hand.clip(q)
    np.testing.assert_array_equal(c[0], lo)
    np.testing.assert_array_equal(c[1], hi)
    np.testing.assert_array_equal(c[2], q[2])
    assert hand.within_limits(c).all() and not hand.within_limits(q[:2]).any()
    deg = np.rad2deg(hand.limits)
    np.testing.assert_allclose(deg[hand.dof_index("index_mcp_add")], [-20, 20])
    np.testing.assert_allclose(deg[hand.dof_index("ring_pip_flex")], [0, 110])
    np.testing.assert_allclose(deg[hand.dof_index("thumb_ip_flex")], [-15, 80])


def test_definition_round_trip(hand, tmp_path):
    h2 = HandModel.from_definition(hand.definition)
    assert h2 == hand and h2.definition == hand.definition
    path = tmp_path / "hand_copy.json"
    path.write_text(json.dumps(hand.definition))
    h3 = load_hand(str(path))
    assert h3 == hand
    q = np.full(21, 0.2)
    for other in (h2, h3):
        np.testing.assert_array_equal(other.sites(q)[0], hand.sites(q)[0])
        np.testing.assert_array_equal(other.skin(q)[0], hand.skin(q)[0])
    # the definition is a copy: editing it does not change the model
    d = hand.definition
    d["sites"][0]["position"] = [9, 9, 9]
    assert hand.definition["sites"][0]["position"] != [9, 9, 9]


def test_bad_inputs(hand):
    with pytest.raises(ValueError):
        hand.sites(np.zeros(20))
    with pytest.raises(ValueError):
        hand.sites(np.zeros(21), np.eye(3))
    d = hand.definition
    d["dofs"] = d["dofs"][::-1]
    with pytest.raises(GrasplibError, match="order"):
        HandModel.from_definition(d)
    d = hand.definition
    d["segments"][1]["dofs"][0]["axis"] = [1, 1, 0]
    with pytest.raises(GrasplibError, match="unit"):
        HandModel.from_definition(d)
    with pytest.raises(GrasplibError, match="no hand named"):
        load_hand("no-such-hand")


def test_hand_dimensions_plausible(hand):
    """A ~19 cm adult hand: middle fingertip 17-20 cm from the wrist, palm 7-10 cm wide."""
    tip = _fingertip(hand, hand.zero_pose, "middle")
    assert 0.17 < tip[1] < 0.20
    sk = hand.skin(hand.zero_pose)[0][hand.skin_segment == 0]
    assert 0.07 < np.ptp(sk[:, 0]) < 0.10

"""grasplib.evaluate: the validity check on analytic cases (penetration, contacts, force closure)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasplib.evaluate import check_grasp, check_grasps, ferrari_canny
from grasplib.evaluate.surface import surface_grid_points
from grasplib.evaluate.wrench import contact_wrenches, force_closure_margin
from grasplib.geometry import random_rigid
from grasplib.params import DEFAULT
from grasplib.proximity import SurfaceQuery

PALM_DOWN = np.diag([1.0, -1.0, -1.0])  # hand +z (palmar) along world -z


def _palm_down_on_box(hand, depth, top=0.05):
    """Flat hand (thumb abducted into the palm plane), palm down, the palm's most palmar skin point ``depth`` m
    below the top face of a large box; returns (q, wrist, the analytic penetration: the deepest capsule's
    palmar extent below the face)."""
    # thumb swung into the palm's plane (past its anatomical range, which the check does not look at)
    q = hand.pose_from_dict({"thumb_cmc_add": 40.0}, degrees=True)
    a, b, r = hand.capsules(q)
    ext = np.maximum(a[:, 2], b[:, 2]) + r  # palmar extent of each capsule, hand frame
    palm = hand.capsule_segment == hand.segment_index("palm")
    zref = float(ext[palm].max())
    W = np.eye(4)
    W[:3, :3] = PALM_DOWN
    W[:3, 3] = [0.0, 0.08, top - depth + zref]  # hand +y distal along world -y: keep it over the box
    return q, W, max(0.0, float(ext.max()) - zref + depth)


@pytest.fixture(scope="module")
def big_box():
    return SurfaceQuery(trimesh.creation.box(extents=(0.5, 0.5, 0.1)))


@pytest.mark.parametrize("depth", [0.0005, 0.003, 0.006])
def test_box_known_penetration(hand, big_box, depth):
    q, W, expected = _palm_down_on_box(hand, depth)
    chk = check_grasp(hand, q, W, big_box)
    # the flat face is exact for the axis test; the grid is at most 2 mm off the deepest point
    assert chk.max_penetration == pytest.approx(expected, abs=1e-6)
    assert chk.skin_penetration == pytest.approx(expected, abs=1e-6)
    assert chk.object_penetration == pytest.approx(expected, abs=3e-4)
    # one-sided: every contact pushes down, nothing pushes back
    assert chk.n_contacts >= 2 and not chk.force_closure and chk.epsilon == 0.0
    assert not chk.valid
    if expected > DEFAULT.valid_penetration:
        assert chk.failed == "penetration"
    else:
        assert chk.failed in ("contacts", "patches", "thumb")


def test_box_hovering_hand_has_no_contact(hand, big_box):
    q, W, expected = _palm_down_on_box(hand, -0.03)  # 3 cm above the face
    assert expected == 0.0
    chk = check_grasp(hand, q, W, big_box)
    assert chk.max_penetration == 0.0 and chk.n_contacts == 0 and chk.failed == "contacts"


def test_thin_wall_between_skin_samples_is_found(hand):
    """A 1 mm plate through the middle of a finger phalanx, across its axis (what capsule-axis samples every
    7 mm and a 1 cm skin can miss): the penetration is about the capsule's radius."""
    q = hand.zero_pose
    a, b, r = hand.capsules(q)
    c = hand.capsule_names.index("index_middle")
    mid = 0.5 * (a[c] + b[c])
    axis = (b[c] - a[c]) / np.linalg.norm(b[c] - a[c])
    plate = trimesh.creation.box(extents=(0.001, 0.06, 0.06))  # thin along x
    # turn the plate so its thin direction is the phalanx axis, centred on the capsule's middle
    from grasplib.geometry import kabsch

    R, _ = kabsch(np.eye(3), np.stack([axis, *np.linalg.svd(axis[None])[2][1:]]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mid
    plate.apply_transform(T)
    skin, _ = hand.skin(q)
    sd_skin = SurfaceQuery(plate).signed_distance(skin)
    assert sd_skin.min() > -0.5 * r[c]  # the hand's own 1 cm skin barely sees it
    chk = check_grasp(hand, q, None if False else np.eye(4), plate)
    assert r[c] - 3e-4 <= chk.max_penetration <= r[c] + 6e-4
    assert chk.failed == "penetration"


def _pad(center, normal, size=0.006):
    """Three contact points of a fingertip pad: a small triangle around ``center`` in the tangent plane."""
    n = normal / np.linalg.norm(normal)
    t1 = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(t1) < 1e-6:
        t1 = np.cross(n, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    ang = np.array([0.0, 2.0944, 4.1888])
    return center + size * (np.cos(ang)[:, None] * t1 + np.sin(ang)[:, None] * t2), np.tile(n, (3, 1))


def _cylinder_pads(R, opposite: bool):
    """Two pads on a vertical cylinder of radius R: on opposite sides, or side by side (60° apart)."""
    phis = (0.0, np.pi) if opposite else (0.0, np.pi / 3)
    pts, nrm = [], []
    for phi in phis:
        n = np.array([np.cos(phi), np.sin(phi), 0.0])
        p, nn = _pad(R * n, n)
        pts.append(p)
        nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)


@pytest.mark.parametrize("opposite", [True, False])
def test_cylinder_pads_force_closure(opposite):
    R = 0.03
    p, n = _cylinder_pads(R, opposite)
    com, L = np.zeros(3), np.hypot(R, 0.06)
    eps = ferrari_canny(p, n, com, mu=1.0, edges=8, torque_scale=L)
    margin = force_closure_margin(contact_wrenches(p, n, com, 1.0, 8, L))
    if opposite:
        assert eps > 0.01 and margin > 0
    else:
        assert eps == 0.0 and margin <= 1e-9
    # frictionless opposing pads cannot hold: no force closure at mu = 0
    assert ferrari_canny(p, n, com, mu=0.0, edges=8, torque_scale=L) == 0.0


def test_epsilon_invariant_under_rigid_motion_and_grows_with_friction(rng):
    p, n = _cylinder_pads(0.03, True)
    T = random_rigid(rng, scale=0.2)
    R, t = T[:3, :3], T[:3, 3]
    e0 = ferrari_canny(p, n, np.zeros(3), 1.0, 8, 0.07)
    e1 = ferrari_canny(p @ R.T + t, n @ R.T, t, 1.0, 8, 0.07)
    assert e1 == pytest.approx(e0, rel=1e-6)
    assert ferrari_canny(p, n, np.zeros(3), 0.5, 8, 0.07) < e0 < ferrari_canny(p, n, np.zeros(3), 1.5, 8, 0.07)


def test_single_contact_is_not_force_closure():
    p, n = _pad(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    assert ferrari_canny(p[:1], n[:1], np.zeros(3)) == 0.0
    assert force_closure_margin(contact_wrenches(p, n, np.array([0, 0, -0.02]), 1.0, 8, 0.05)) <= 1e-9


def test_grid_points_cover_the_surface_and_follow_the_geometry(rng):
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=16)  # long thin side faces
    pts, _ = surface_grid_points(mesh.vertices, mesh.faces, 0.002)
    probe = trimesh.sample.sample_surface(mesh, 3000, seed=1)[0]
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(probe)
    assert d.max() <= 0.002 * 1.05
    assert len(pts) < 4 * mesh.area / 0.002 ** 2  # grows with area, not with the square of edge lengths
    T = random_rigid(rng, scale=0.1)
    pts2, _ = surface_grid_points(mesh.vertices @ T[:3, :3].T + T[:3, 3], mesh.faces, 0.002)
    assert np.allclose(pts2, pts @ T[:3, :3].T + T[:3, 3], atol=1e-12)


def test_batch_equals_single_and_rigid_motion_invariant(hand, big_box, rng):
    q0, W0, _ = _palm_down_on_box(hand, 0.001)
    Q = np.stack([q0, q0 + 0.05, q0])
    W = np.stack([W0, W0, W0 @ np.diag([1, 1, 1, 1.0])])
    W[2, 2, 3] += 0.002
    batch = check_grasps(hand, Q, W, big_box)
    for i in range(3):
        single = check_grasp(hand, Q[i], W[i], big_box)
        assert single.max_penetration == batch[i].max_penetration
        assert single.contacts_per_segment == batch[i].contacts_per_segment
    # the whole scene moved rigidly: the same numbers
    T = random_rigid(rng, scale=0.3)
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.1))
    box.apply_transform(T)
    moved = check_grasp(hand, q0, T @ W0, SurfaceQuery(box))
    ref = batch[0]
    assert moved.max_penetration == pytest.approx(ref.max_penetration, abs=3e-4)
    assert moved.n_contacts == ref.n_contacts and moved.failed == ref.failed
    assert repr(ref).startswith("GraspCheck(invalid")


def test_patch_binning_key_matches_row_unique(rng):
    from grasplib.evaluate.contacts import _row_key

    key = np.column_stack([rng.integers(0, 16, 500), rng.integers(-40, 40, (500, 3))])
    key[250:] = key[rng.integers(0, 250, 250)]  # repeated rows
    ref = np.unique(key, axis=0, return_index=True, return_inverse=True)
    got = np.unique(_row_key(key), return_index=True, return_inverse=True)
    assert np.array_equal(ref[1], got[1]) and np.array_equal(ref[2].reshape(-1), got[2].reshape(-1))
    assert _row_key(np.array([[0, -2 ** 61], [3, 2 ** 61]])) is None  # spans too wide: the caller falls back


def test_grid_skin_distance_nearest_capsule_ties_go_to_the_first(hand, big_box):
    """Each grid point is reported once, with its smallest distance and, on a tie, the first capsule: the
    same as a brute-force minimum over every capsule."""
    from grasplib.evaluate.penetration import grid_skin_distance
    from grasplib.evaluate.surface import eval_surface
    from grasplib.geometry import segment_distance

    q, W, _ = _palm_down_on_box(hand, 0.003)
    a, b, r = hand.capsules(q, W)
    es = eval_surface(big_box, DEFAULT.eval_surface_spacing)
    # two copies of every capsule: every point ties between a capsule and its copy, the first must win
    a2, b2, r2 = np.r_[a, a], np.r_[b, b], np.r_[r, r]
    idx, s, cap = grid_skin_distance(es, a2, b2, r2, 0.004)
    assert len(idx) > 50 and np.all(np.diff(idx) > 0)
    d = segment_distance(es.grid[idx][:, None, :], a2[None], b2[None]) - r2[None]
    assert np.array_equal(s, d[np.arange(len(idx)), cap]) and np.all(s == d.min(axis=1))
    assert np.all(cap < len(r)) and np.array_equal(cap, np.argmin(d, axis=1))


@pytest.mark.parametrize("reach", [0.0, 0.004, 0.02])
def test_grid_skin_distance_finds_every_point_within_reach(hand, reach):
    """The cube-binned candidate search misses no grid point within ``reach`` of the skin and reports nothing
    farther: the same points, distances and capsules as a brute-force minimum over every point and capsule
    (a sphere the hand's fingers wrap through, several wrist poses, capsules partly outside the grid's box)."""
    from grasplib.evaluate.penetration import grid_skin_distance
    from grasplib.evaluate.surface import eval_surface
    from grasplib.geometry import segment_distance

    es = eval_surface(SurfaceQuery(trimesh.creation.icosphere(subdivisions=3, radius=0.04)),
                      DEFAULT.eval_surface_spacing)
    rng = np.random.default_rng(3)
    q = hand.pose_from_dict({"thumb_cmc_add": 20.0}, degrees=True)
    for _ in range(4):
        W = random_rigid(rng)
        W[:3, 3] = rng.uniform(-0.05, 0.05, 3)
        a, b, r = hand.capsules(q, W)
        idx, s, cap = grid_skin_distance(es, a, b, r, reach)
        d = segment_distance(es.grid[:, None, :], a[None], b[None]) - r[None]
        want = np.flatnonzero(d.min(axis=1) <= reach)
        assert np.array_equal(idx, want)
        assert np.array_equal(cap, np.argmin(d[want], axis=1)) and np.array_equal(s, d[want, cap])
    assert len(want) > 0  # the last pose touches

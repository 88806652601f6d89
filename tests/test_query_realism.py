"""Issue 11: queries that return valid grasps and stable answers.

- stability pieces on synthetic data: the canonical face order, the best-fit clustering, the task turned with
  the hand, the ranking key of an unbounded Q;
- the settling refinement on an analytic case (a hand pressed into a box);
- on a YCB scan (../shared, skipped when absent): every returned candidate passes
  ``grasplib.evaluate.check_grasp``, every dropped one names its stage and check; the same scan as OBJ, PLY,
  STL and GLB gives the same candidates; a rigid motion (general, or about gravity) with the task's up moved
  with it moves the candidates by that motion (1 mm, 1°), for another seed too (the default sampling is a
  function of the geometry alone).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from grasplib.geometry import axis_angle_matrix, random_rigid, rotation_angle
from grasplib.params import Params
from grasplib.query.cluster import cluster_by_fit, pose_distance
from grasplib.query.pipeline import candidate_tasks, quality_rank
from grasplib.query.shape import QueryShape, canonical_mesh

REPO = Path(__file__).resolve().parents[1]
PAPER17 = REPO / "datasets" / "paper17"


# ---------------------------------------------------------------- canonical face order
def _shuffled(mesh, rng):
    """The same surface with its faces listed in another order and each face's corners rotated."""
    f = np.asarray(mesh.faces)[rng.permutation(len(mesh.faces))]
    roll = rng.integers(3, size=len(f))
    f = f[np.arange(len(f))[:, None], (roll[:, None] + np.arange(3)) % 3]
    return trimesh.Trimesh(np.asarray(mesh.vertices), f, process=False)


def test_canonical_order_makes_samples_independent_of_the_file_order(rng):
    mesh = trimesh.creation.capsule(height=0.08, radius=0.03, count=[24, 24])
    mesh.vertices += rng.normal(scale=5e-4, size=mesh.vertices.shape)  # no exact ties (a scan has none)
    other = _shuffled(mesh, rng)
    P = Params()
    a = QueryShape.from_mesh(canonical_mesh(mesh)[0], P, np.random.default_rng(7))
    b = QueryShape.from_mesh(canonical_mesh(other)[0], P, np.random.default_rng(7))
    np.testing.assert_allclose(a.points, b.points, atol=1e-12)
    np.testing.assert_allclose(a.normals, b.normals, atol=1e-9)
    np.testing.assert_array_equal(a.pairs, b.pairs)
    # without the canonical order the same seed draws other points
    c = QueryShape.from_mesh(other, P, np.random.default_rng(7))
    assert not np.allclose(a.points, c.points)
    # and a rigid motion moves the canonical samples with the mesh
    M = random_rigid(rng, scale=0.2)
    moved = mesh.copy()
    moved.apply_transform(M)
    d = QueryShape.from_mesh(canonical_mesh(moved)[0], P, np.random.default_rng(7))
    np.testing.assert_allclose(d.points, a.points @ M[:3, :3].T + M[:3, 3], atol=1e-9)


def test_check_surface_grid_does_not_depend_on_the_face_order(rng):
    """The check's surface grid (grasplib.evaluate.eval_surface) comes in the canonical face order: the query
    checks its canonically ordered copy and `grasplib evaluate` the file as loaded, and the checks pick contact
    representatives by order among ties, so both must see the same grid (a force-closure verdict differed)."""
    from grasplib.evaluate import eval_surface
    from grasplib.proximity import SurfaceQuery
    from grasplib.query.shape import canonical_order

    mesh = trimesh.creation.capsule(height=0.08, radius=0.03, count=[24, 24])
    mesh.vertices += rng.normal(scale=5e-4, size=mesh.vertices.shape)
    other = _shuffled(mesh, rng)
    a = eval_surface(SurfaceQuery(mesh), 0.002)
    b = eval_surface(SurfaceQuery(other), 0.002)
    c = eval_surface(SurfaceQuery(canonical_mesh(mesh)[0]), 0.002)
    for es in (b, c):
        np.testing.assert_allclose(es.grid, a.grid, atol=1e-15)
        np.testing.assert_allclose(es.grid_normal, a.grid_normal, atol=1e-12)
    # the order is idempotent: a canonical mesh is in its own canonical order
    cm = canonical_mesh(other)[0]
    np.testing.assert_array_equal(canonical_order(cm.vertices, cm.faces), np.arange(len(cm.faces)))


def test_canonical_mesh_keeps_the_surface_and_maps_the_region(rng):
    mesh = trimesh.creation.box(extents=(0.1, 0.05, 0.03))
    mask = mesh.triangles_center[:, 0] > 0
    out, m2, order = canonical_mesh(mesh, mask)
    assert sorted(map(tuple, np.sort(out.faces, axis=1))) == sorted(map(tuple, np.sort(mesh.faces, axis=1)))
    np.testing.assert_allclose(out.face_normals, mesh.face_normals[order], atol=1e-12)  # winding kept
    np.testing.assert_array_equal(m2, mask[order])
    assert math.isclose(out.volume, mesh.volume, rel_tol=1e-12)


# ---------------------------------------------------------------- clustering by fit
def _wrists(rng, centres, n_each, spread_t=0.003, spread_a=0.05):
    out = []
    for c in centres:
        for _ in range(n_each):
            R = axis_angle_matrix(rng.normal(size=3), rng.normal(scale=spread_a)) @ c[:3, :3]
            W = np.eye(4)
            W[:3, :3] = R
            W[:3, 3] = c[:3, 3] + rng.normal(scale=spread_t, size=3)
            out.append(W)
    return np.array(out)


def test_cluster_by_fit_leads_with_the_best_fit_and_is_stable(rng):
    centres = [random_rigid(rng, scale=0.1) for _ in range(3)]
    W = _wrists(rng, centres, 20)
    fit = rng.random(len(W))
    P = Params()
    cl = cluster_by_fit(W, fit, P)
    assert cl.representatives[0] == int(np.argmin(fit))
    # every member lies within the neighbourhood of its representative, clusters are disjoint
    for j, r in enumerate(cl.representatives):
        members = np.flatnonzero(cl.labels == j)
        assert len(members) == cl.sizes[j]
        assert np.all(pose_distance(W[r], W[members], P.cluster_distance, P.cluster_angle) <= 1.0)
    assert cl.k == 3
    # removing an alignment that represents nothing changes no representative (k-means + KL would refit)
    drop = next(i for i in range(len(W)) if i not in set(cl.representatives.tolist()))
    keep = np.delete(np.arange(len(W)), drop)
    cl2 = cluster_by_fit(W[keep], fit[keep], P)
    np.testing.assert_array_equal(keep[cl2.representatives], cl.representatives)


# ---------------------------------------------------------------- the task turns with the hand
def test_candidate_tasks_turn_with_the_hand(rng):
    from grasplib.tasks import builtin_task

    P = Params()
    task = builtin_task("hold", mass=0.5, params=P)
    W = random_rigid(rng, size=4, scale=0.1)
    R = np.eye(4)
    R[:3, :3] = axis_angle_matrix([0, 0, 1], 0.9)  # about up: the hold task's up does not move
    a = candidate_tasks(task, W, P)
    b = candidate_tasks(task, R @ W, P)
    for ta, tb in zip(a, b):
        np.testing.assert_allclose(tb.wrenches[:, :3], ta.wrenches[:, :3] @ R[:3, :3].T, atol=1e-9)
        np.testing.assert_allclose(ta.wrenches[0], task.wrenches[0], atol=1e-12)  # straight up stays up
    obj = candidate_tasks(task, W, P.replace(task_frame="object"))
    assert all(t is task for t in obj)


# ---------------------------------------------------------------- Q = inf
def _wrist(palm_normal, position):
    """A wrist pose whose +z (the palm normal, toward the object) is ``palm_normal``."""
    z = np.asarray(palm_normal, np.float64)
    z /= np.linalg.norm(z)
    x = np.cross([0.3, 0.5, 0.8], z)
    x /= np.linalg.norm(x)
    W = np.eye(4)
    W[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    W[:3, 3] = position
    return W


def test_underhand_is_palm_up_below_the_centre_of_mass(rng):
    from grasplib.query.pipeline import underhand

    P = Params()
    com = np.array([0.0, 0.0, 0.05])
    assert underhand(_wrist((0, 0, 1), (0, 0, -0.02)), com, P)  # cupped from below
    assert not underhand(_wrist((0, 0, 1), (0, 0, 0.08)), com, P)  # palm up but above the centre of mass
    assert not underhand(_wrist((1, 0, 0), (-0.06, 0, 0.0)), com, P)  # from the side, below the centre
    assert not underhand(_wrist((0, 0, -1), (0, 0, 0.15)), com, P)  # from above
    s = np.sin(P.rank_underhand_angle)
    assert underhand(_wrist((np.sqrt(1 - (s + 0.01) ** 2), 0, s + 0.01), (0, 0, 0)), com, P)
    assert not underhand(_wrist((np.sqrt(1 - (s - 0.01) ** 2), 0, s - 0.01), (0, 0, 0)), com, P)
    # a rigid motion with up moved with it changes nothing
    M = random_rigid(rng, scale=0.3)
    up = tuple(float(x) for x in M[:3, :3] @ np.asarray(P.task_up))
    for n, x in (((0, 0, 1), (0, 0, -0.02)), ((1, 0, 0.2), (-0.06, 0, 0.0)), ((0, 0.2, 1), (0, 0, 0.08))):
        W = _wrist(n, x)
        assert underhand(W, com, P) == underhand(M @ W, M[:3, :3] @ com + M[:3, 3], P.replace(task_up=up))


def test_unbounded_quality_has_a_flag_and_a_finite_rank():
    P = Params()
    assert quality_rank(math.inf, [math.inf] * 5, P) == (True, P.quality_cap)
    assert quality_rank(2.5, [1.0] * 5, P) == (False, 2.5)
    u, r = quality_rank(math.nan, [math.nan] * 5, P)
    assert not u and math.isnan(r)


def test_unbounded_quality_is_not_a_silent_null():
    from grasplib.query.results import Candidate

    c = Candidate(rank=1, grasp_id="g", object_id="o", object_name="o", source_region="whole", retrieval_rank=1,
                  Ew=0.01, transform=np.eye(4), wrist_pose=np.eye(4), joint_angles=np.zeros(21),
                  captured_angles=np.zeros(21), cluster=0, cluster_size=1, n_alignments=1, contact_sites=[],
                  contact_points=np.zeros((0, 3)), contact_normals=np.zeros((0, 3)), pose_contacts_reached=[],
                  pose_contacts_missed=[], max_penetration=0.0, ik_iterations=0, ik_residual_start=0.0,
                  ik_residual_end=0.0, Q=math.inf, alphas=np.full(5, math.inf), binding=0, pruned={})
    c.Q_unbounded, c.Q_rank = quality_rank(c.Q, c.alphas, Params())
    d = json.loads(json.dumps(c.to_dict()))
    assert d["Q"] is None and d["Q_unbounded"] is True and d["Q_rank"] == Params().quality_cap


# ---------------------------------------------------------------- settling: an analytic case
def test_settling_lifts_a_hand_pressed_into_a_box(hand):
    """A flat hand whose palm is 6 mm inside the top face of a box under the palm: no finger motion can
    free the palm, so the wrist must move up by that depth (less the allowed penetration); afterwards the
    check measures the skin within the limit."""
    from grasplib.evaluate import check_grasp
    from grasplib.query.refine import CapsuleAxes, _finger_groups, settle

    P = Params()
    q = hand.zero_pose.copy()
    W = np.eye(4)
    W[:3, :3] = np.diag([1.0, -1.0, -1.0])  # palm down: +z of the hand (palmar) is -z of the object
    axes = CapsuleAxes(hand, P.refine_axis_spacing)
    x = axes.points(q[None], W[None])[0]
    palm = np.setdiff1d(np.arange(len(x)), np.concatenate([axes.of(c) for c in _finger_groups(hand)[1]]))
    centre = x[palm].mean(axis=0)
    # under the ulnar half of the palm only (clear of the thumb's metacarpal): top face at z = 0.05
    box = trimesh.creation.box(extents=(0.025, 0.05, 0.1))
    box.apply_translation([centre[0] - 0.015, centre[1], 0.0])
    shape = QueryShape.from_mesh(box, P, np.random.default_rng(0))
    W[2, 3] = 0.05 - 0.006 - float(np.min(x[palm, 2] - axes.radius[palm]))
    before = check_grasp(hand, q, W, shape.surface, P)
    assert before.max_penetration == pytest.approx(0.006, abs=5e-4)
    st = settle(hand, q[None], W[None], shape, P)
    after = check_grasp(hand, st.q[0], st.wrists[0], shape.surface, P)
    assert after.max_penetration <= P.refine_penetration + 5e-4
    assert after.max_penetration <= P.valid_penetration
    assert st.wrist_shift[0] == pytest.approx(0.006 - P.refine_penetration, abs=1.5e-3)
    np.testing.assert_allclose(st.wrists[0][:3, :3], W[:3, :3])  # a translation only ...
    np.testing.assert_allclose(st.wrists[0][:2, 3], W[:2, 3], atol=1e-3)  # ... along the face's normal
    assert st.wrists[0][2, 3] > W[2, 3]


def test_settling_opens_a_finger_that_penetrates(hand):
    """The index finger alone curled into a box face: the sweep opens it to the surface and leaves it there
    ("opened"), without moving the wrist."""
    from grasplib.query.refine import FINGERS, CapsuleAxes, settle

    P = Params()
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.1))
    shape = QueryShape.from_mesh(box, P, np.random.default_rng(0))
    q = hand.zero_pose.copy()
    W = np.eye(4)
    W[:3, :3] = np.diag([1.0, -1.0, -1.0])
    axes = CapsuleAxes(hand, P.refine_axis_spacing)
    x = axes.points(q[None], W[None])[0]
    W[2, 3] = 0.05 + 0.004 - float(np.min(x[:, 2] - axes.radius))  # the flat hand 4 mm above the face
    for name in ("index_mcp_flex", "index_pip_flex", "index_dip_flex"):
        q[hand.dof_index(name)] = np.radians(30)  # curls the index into the box
    st = settle(hand, q[None], W[None], shape, P)
    j = FINGERS.index("index")
    assert st.finger_state[0, j] == "opened"
    assert st.wrist_shift[0] == 0.0
    assert st.penetration[0] <= P.refine_penetration + 1e-9
    assert st.q[0, hand.dof_index("index_mcp_flex")] < np.radians(30)


def test_settling_sweep_measures_lazily_with_the_full_sweeps_answer(hand, monkeypatch):
    """The sweep measures a finger only where its choice reads it (upward to the first step too deep,
    downward for a finger too deep at s = 0): the answer is the one of measuring every step (a block as
    large as the grid), with fewer points searched, whatever the block size."""
    import grasplib.query.refine as rf

    P = Params()
    box = trimesh.creation.box(extents=(0.06, 0.3, 0.3))
    shape = QueryShape.from_mesh(box, P, np.random.default_rng(0))
    rng = np.random.default_rng(3)
    C = 6
    q = np.repeat(hand.zero_pose[None], C, axis=0)
    for name in ("index_mcp_flex", "index_pip_flex", "middle_mcp_flex", "ring_pip_flex", "thumb_mcp_flex"):
        q[:, hand.dof_index(name)] += rng.uniform(0.0, np.radians(60), C)  # some fingers curled into the box
    W = np.repeat(np.eye(4)[None], C, axis=0)
    W[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    axes = rf.CapsuleAxes(hand, P.refine_axis_spacing)
    x = axes.points(q[:1], W[:1])[0]
    W[:, 2, 3] = 0.03 + rng.uniform(-0.004, 0.006, C) - float(np.min(x[:, 2] - axes.radius))
    W[:, 0, 3] = rng.uniform(-0.02, 0.02, C)
    searched = []
    real = rf.FieldDistances.measure

    def counting(self, want=None):
        searched.append(int((self.todo if want is None else self.todo & np.asarray(want).reshape(-1)).sum()))
        return real(self, want)

    monkeypatch.setattr(rf.FieldDistances, "measure", counting)
    runs = {}
    for block in (1, 4, 1000):
        monkeypatch.setattr(rf, "_SWEEP_BLOCK", block)
        searched.clear()
        runs[block] = (rf.settle(hand, q, W, shape, P), sum(searched))
    full, n_full = runs[1000]
    states = set(full.finger_state.ravel())
    assert "touch" in states and states & {"opened", "stuck"}  # the case exercises both directions
    # the thumb's search without its probe (every point of every thumb pose measured)
    real_oppose = rf._oppose_thumb
    thumb_probed = []

    def unprobed(*args):
        thumb_probed.append(args[10] is not None)
        return real_oppose(*args[:10])

    monkeypatch.setattr(rf, "_oppose_thumb", unprobed)
    monkeypatch.setattr(rf, "_SWEEP_BLOCK", 4)
    searched.clear()
    runs["unprobed"] = (rf.settle(hand, q, W, shape, P), sum(searched))
    assert thumb_probed == [True]
    for block in (1, 4, "unprobed"):
        st, _ = runs[block]
        np.testing.assert_array_equal(st.q, full.q)
        np.testing.assert_array_equal(st.wrists, full.wrists)
        np.testing.assert_array_equal(st.finger_state, full.finger_state)
        np.testing.assert_array_equal(st.penetration, full.penetration)
    assert runs[1][1] < n_full and runs[4][1] < n_full  # the lazy sweep spared some finger points
    assert runs[4][1] < runs["unprobed"][1]  # the probe spared some thumb points


# ---------------------------------------------------------------- on a YCB scan
@pytest.fixture(scope="module")
def library(indexed17):
    """The bundled paper17 library, indexed (conftest)."""
    return indexed17


SCAN = "003_cracker_box"  # no grasp of it in datasets/ycb


@pytest.fixture(scope="module")
def scan(ycb_dir):
    from grasplib.mesh import load_mesh

    path = ycb_dir / SCAN / "textured.obj"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return path, load_mesh(path, "m")[0]


def _same(c1, c2, M=None):
    W2 = c2.wrist_pose if M is None else np.linalg.inv(M) @ c2.wrist_pose
    dt = np.linalg.norm(c1.wrist_pose[:3, 3] - W2[:3, 3])
    da = rotation_angle(c1.wrist_pose[:3, :3].T @ W2[:3, :3])
    return c1.grasp_id == c2.grasp_id and dt <= 1e-3 and da <= np.radians(1)


@pytest.mark.slow
def test_scan_candidates_pass_the_check_and_drops_name_their_stage(library, scan):
    from grasplib.evaluate import check_grasp
    from grasplib.query import GraspQuery

    _, mesh = scan
    res = GraspQuery(library, top=5).run(mesh, seed=0, mass=0.411)
    assert res.candidates, res.reason
    P = Params()
    for c in res.candidates:
        ch = check_grasp(res.hands[c.grasp_id], c.joint_angles, c.wrist_pose, mesh, P)
        assert ch.valid, ch
        assert ch.max_penetration <= P.valid_penetration
        assert c.max_penetration == pytest.approx(ch.max_penetration, abs=1e-9)
    keys = [(c.Q_rank > P.min_quality, c.Q_rank if c.Q_rank > P.min_quality else c.check["epsilon"])
            for c in res.candidates]
    assert keys == sorted(keys, reverse=True)
    for c in res.dropped:
        assert c.dropped and c.dropped_at in ("check", "quality", "duplicate", "top")
        if c.dropped_at == "check":
            assert c.failed_check and c.failed_check in c.dropped
    # no two returned candidates are the same grasp
    for i, a in enumerate(res.candidates):
        for b in res.candidates[i + 1:]:
            assert pose_distance(a.wrist_pose, b.wrist_pose, P.dedup_distance, P.dedup_angle)[0, 0] > 1.0


@pytest.mark.slow
def test_scan_answer_is_the_same_from_every_format(library, scan, tmp_path):
    """The scan written by trimesh as OBJ, PLY, STL and GLB: the same candidates, in the same order, with the
    same wrists (load_mesh's canonical form makes the arrays bit-identical, so nothing can differ)."""
    from grasplib.query import GraspQuery

    path, _ = scan
    raw = trimesh.load(path, process=False, skip_materials=True)
    gq = GraspQuery(library, top=5)
    a = gq.run(path, seed=0, mass=0.411, units="m")
    assert a.candidates, a.reason
    for ext in ("obj", "ply", "stl", "glb"):
        f = tmp_path / f"scan.{ext}"
        raw.export(f)
        b = gq.run(f, seed=0, mass=0.411, units="m")
        assert [c.grasp_id for c in b.candidates] == [c.grasp_id for c in a.candidates], ext
        for c1, c2 in zip(a.candidates, b.candidates):
            np.testing.assert_allclose(c2.wrist_pose, c1.wrist_pose, atol=1e-12, err_msg=ext)
            np.testing.assert_allclose(c2.joint_angles, c1.joint_angles, atol=1e-12, err_msg=ext)


@pytest.mark.slow
@pytest.mark.parametrize("motion, sampling, seed_a, seed_b", [("general", "geometry", 0, 1),
                                                              ("general", "random", 1, 1),
                                                              ("about_up", "geometry", 0, 2)])
def test_scan_answer_moves_with_the_scan(library, scan, motion, sampling, seed_a, seed_b):
    """A rigid motion of the query with the task's up moved with it: the same candidates, moved. "general": a
    random rigid motion, ``task_up`` turned with it; "about_up": a turn of 40 deg about gravity and a shift,
    gravity unchanged (the built-in task's side forces turn with each candidate's hand,
    :func:`candidate_tasks`). With the default geometric sampling also for another seed (the seed picks
    nothing); with seeded random sampling for the same seed."""
    from grasplib.query import GraspQuery

    _, mesh = scan
    if motion == "general":
        M = random_rigid(np.random.default_rng(11 + seed_b), scale=0.3)
    else:
        M = np.eye(4)
        M[:3, :3] = axis_angle_matrix(np.asarray(Params().task_up, np.float64), np.radians(40.0))
        M[:3, 3] = [0.1, -0.05, 0.02]
    moved = mesh.copy()
    moved.apply_transform(M)
    P = Params(query_sampling=sampling)
    up = tuple(float(x) for x in M[:3, :3] @ np.asarray(P.task_up))
    a = GraspQuery(library, P, top=5).run(mesh, seed=seed_a, mass=0.411)
    b = GraspQuery(library, P.replace(task_up=up), top=5).run(moved, seed=seed_b, mass=0.411)
    assert a.candidates and len(a.candidates) == len(b.candidates)
    # the same candidates in the same order, moved (Q itself can move more than rounding: a contact site at
    # the edge of the LP's 4 mm contact band is in or out)
    for c1, c2 in zip(a.candidates, b.candidates):
        assert _same(c1, c2, M), (c1.grasp_id, c2.grasp_id)

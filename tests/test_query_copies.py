"""Alignment's per-query helpers: near-copy skipping (params.align_skip_copies), the box index of the pair
features shared by the poses, and the pruning's exact re-measure that stops a transform at its first deep point."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import trimesh

from grasplib.features import features_of_pairs
from grasplib.geometry import pose_matrix, random_rigid
from grasplib.params import Params
from grasplib.query.cluster import copy_groups, near_copy
from grasplib.query.pipeline import GraspQuery
from grasplib.query.prune import penetration_depth
from grasplib.query.results import PoseReport
from tests.query_fakes import sampled_shape

DEG = np.pi / 180


def _turned(wrist, angle, shift=(0.0, 0.0, 0.0)):
    from scipy.spatial.transform import Rotation

    out = wrist.copy()
    out[:3, :3] = Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix() @ wrist[:3, :3]
    out[:3, 3] += shift
    return out


def test_near_copy_tolerances(rng):
    p = Params()
    w = random_rigid(rng, scale=0.05)
    q = rng.uniform(-0.5, 1.0, 20)
    seen_w = np.stack([_turned(w, 10 * DEG), _turned(w, 1.5 * DEG, (0.0015, 0.0, 0.0))])
    seen_q = [q.copy(), q + 0.5 * DEG]
    assert near_copy(w, q, seen_w, seen_q, p) == 1  # the first is turned too far
    assert near_copy(w, q + 2 * DEG, seen_w, seen_q, p) == -1  # a joint beyond align_copy_joint
    assert near_copy(_turned(w, 0.0, (-0.002, 0, 0)), q, seen_w, seen_q, p) == -1  # 3.5 mm from the second
    assert near_copy(w, q[:-1], seen_w, seen_q, p) == -1  # another hand's DOF count
    assert near_copy(w, q, np.zeros((0, 4, 4)), [], p) == -1


def test_skip_copies_keeps_the_first_of_each_object_and_hand(rng):
    p = Params(align_skip_copies=True)
    w = pose_matrix(np.array([0.0, 0.05, 0.1]), np.eye(3))
    q = np.zeros(20)
    grasps = {"a": SimpleNamespace(object_id="mug", hand_id="h", wrist_pose=w, joint_angles=q),
              "b": SimpleNamespace(object_id="mug", hand_id="h", wrist_pose=_turned(w, DEG, (0.001, 0, 0)),
                                   joint_angles=q + 0.1 * DEG),
              "c": SimpleNamespace(object_id="can", hand_id="h", wrist_pose=w, joint_angles=q),  # other object
              "d": SimpleNamespace(object_id="mug", hand_id="h2", wrist_pose=w, joint_angles=q),  # other hand
              "e": SimpleNamespace(object_id="mug", hand_id="h", wrist_pose=_turned(w, 20 * DEG), joint_angles=q)}
    me = SimpleNamespace(snapshot=SimpleNamespace(grasps=grasps))
    reports = {g: PoseReport(g, grasps[g].object_id, grasps[g].object_id, "whole", i + 1, 0.0, 0.0, True)
               for i, g in enumerate(grasps)}
    seen = {}
    kept = GraspQuery._skip_copies(me, [reports[g] for g in "abcd"], seen, p)
    assert [r.grasp_id for r in kept] == ["a", "c", "d"]
    assert "near-copy of pose a" in reports["b"].note
    # a later batch: copies of the poses aligned before are skipped too
    kept = GraspQuery._skip_copies(me, [reports["e"], PoseReport("b", "mug", "mug", "whole", 6, 0, 0, True)], seen, p)
    assert [r.grasp_id for r in kept] == ["e"]
    assert seen[("mug", "h")][2] == ["a", "e"]


def _sequential_leaders(keys, wrists, joints, p):
    """The reference of copy_groups: each pose in turn against the leaders of its key so far (near_copy)."""
    leader, seen = [], {}
    for i, k in enumerate(keys):
        rows = seen.setdefault(k, [])
        j = near_copy(wrists[i], joints[i], wrists[rows].reshape(-1, 4, 4), [joints[r] for r in rows], p)
        if j < 0:
            rows.append(i)
            leader.append(i)
        else:
            leader.append(rows[j])
    return np.array(leader)


def test_copy_groups_match_pose_by_pose_near_copy_tests(rng):
    # 6 distinct grasps on 2 objects with 2 hands (one of 16 DOF), each copied 1-8 times within the tolerances
    # (wrist 1.2 mm and 1.2 degrees, joints 0.4 degree), with a few copies moved just beyond them
    p = Params()
    base = [(obj, hand, random_rigid(rng, scale=0.05), rng.uniform(-0.5, 1.0, 16 if hand == "h16" else 20))
            for obj, hand in [("mug", "h"), ("mug", "h"), ("can", "h"), ("mug", "h16"), ("can", "h16"),
                              ("mug", "h")]]
    # a sixth grasp 2 degrees from the first: row order decides which of their copies lead
    base[5] = (*base[5][:2], _turned(base[0][2], 2 * DEG), base[0][3] + 0.3 * DEG)
    keys, wrists, joints = [], [], []
    for obj, hand, w, q in base:
        for _ in range(int(rng.integers(1, 9))):
            keys.append(f"{obj}/{hand}")
            if rng.random() < 0.2:  # beyond a tolerance: a grasp of its own
                wrists.append(_turned(w, 0.0, (0.0035, 0, 0)))
                joints.append(q.copy())
            else:
                wrists.append(_turned(w, rng.uniform(-1.2, 1.2) * DEG, rng.uniform(-0.0007, 0.0007, 3)))
                joints.append(q + rng.uniform(-0.4, 0.4, len(q)) * DEG)
    perm = rng.permutation(len(keys))
    keys = [keys[i] for i in perm]
    wrists = np.stack([wrists[i] for i in perm])
    joints = [joints[i] for i in perm]
    offsets = np.concatenate([[0], np.cumsum([len(q) for q in joints])])
    leader = copy_groups(np.array(keys), wrists, offsets, np.concatenate(joints), p)
    np.testing.assert_array_equal(leader, _sequential_leaders(keys, wrists, joints, p))
    assert np.all(leader <= np.arange(len(keys)))  # a leader comes first in row order
    assert np.all(leader[leader] == leader)  # leaders lead themselves
    # leaders of one key are never near-copies of each other
    for k in set(keys):
        rows = [i for i in np.flatnonzero(leader == np.arange(len(keys))) if keys[i] == k]
        for a in rows:
            others = [r for r in rows if r != a]
            assert near_copy(wrists[a], joints[a], wrists[others].reshape(-1, 4, 4), [joints[r] for r in others],
                             p) == -1
    # no copies: everyone leads
    lone = copy_groups(np.array(["a", "b"]), wrists[:2], offsets[:3], np.concatenate(joints[:2]), p)
    np.testing.assert_array_equal(lone, [0, 1])


def test_feature_boxes_answer_as_the_tree(rng):
    # the rows and (with tree_order) the order of the k-d tree's Chebyshev ball query cut to the box, and the
    # float64 features of any subset of the pairs
    shape = sampled_shape(trimesh.creation.capsule(height=0.12, radius=0.035, count=[16, 16]), rng, 30e4, 200e4)
    p = Params()
    boxes = shape.feature_boxes(p.alpha)
    assert shape.feature_boxes(p.alpha) is boxes  # built once a query
    tree = shape.feature_tree
    for half in (np.array([0.005, 0.005, 0.005]), np.array([0.004, 0.006, 0.003])):
        for c in shape.features[rng.choice(len(shape.features), 12, replace=False)] + rng.normal(0, 0.002, (12, 3)):
            found = boxes.box(c, half)
            assert np.all(np.diff(found) > 0)
            ref = np.asarray(tree.query_ball_point(c, r=half.max(), p=np.inf, return_sorted=False), np.int64)
            ref = ref[np.all(np.abs(shape.features[ref] - c) <= half, axis=1)]
            assert len(ref) > 0
            np.testing.assert_array_equal(boxes.order[boxes.tree_order(found, tree)], ref)
    idx = np.sort(rng.choice(len(boxes.order), 5000, replace=False))
    np.testing.assert_array_equal(boxes.f64_of(idx), features_of_pairs(shape.points, shape.normals,
                                                                    shape.pairs[boxes.order[idx]], p.alpha))


def test_alignment_cut_with_exact_ties_is_deterministic(rng, monkeypatch):
    # every feature listed twice: the deviations tie in pairs at the cut, where the generator decides in the
    # k-d tree's order; the same generator seed gives the same transforms
    from grasplib.query.align import align_pose
    from grasplib.query.shape import QueryShape

    base = sampled_shape(trimesh.creation.capsule(height=0.12, radius=0.035, count=[16, 16]), rng, 30e4, 200e4)
    shape = QueryShape(base.points, base.normals, np.vstack([base.features, base.features]),
                       np.vstack([base.pairs, base.pairs]), mesh=base.mesh)
    i = rng.choice(base.n_points, 3, replace=False)
    p = Params()
    from grasplib.query.shape import FeatureBoxes

    calls = []
    tree_order = FeatureBoxes.tree_order
    monkeypatch.setattr(FeatureBoxes, "tree_order", lambda self, *a: calls.append(1) or tree_order(self, *a))
    # an odd cut: the last pair taken has its twin just after it
    runs = [align_pose(base.points[i], base.normals[i], shape, p, np.random.default_rng(5), max_pairs=501)
            for _ in range(2)]
    assert runs[0].stats["pairs_found"] > 501 and runs[0].stats["pairs_tested"] == 501
    assert calls  # the tie path ran
    np.testing.assert_array_equal(runs[0].transforms, runs[1].transforms)
    assert runs[0].n > 0


def test_penetration_first_deep_point_decides(rng):
    # axis points scattered across the surface of a sphere, with radii that put many transforms within the
    # field's tolerance of the limit: the bounds path must give the field path's verdicts, and a removed
    # transform's depth is a lower bound above the limit
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    shape = sampled_shape(mesh, rng, 100e4, 30e4)
    p = Params()
    d = rng.normal(size=(400, 40, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    s_row = rng.uniform(-0.005, 0.001, size=(400, 1, 1))  # each transform's deepest point: sd of -5 to 1 mm
    s = s_row + rng.uniform(0.0, 0.01, size=(400, 40, 1))
    s[:, 0] = s_row[:, 0]
    x = d * (0.05 + s)
    off = np.full(40, 0.008)
    fast = penetration_depth(shape, x, p, off, method="bounds")
    ref = penetration_depth(shape, x, p, off, method="field")
    np.testing.assert_array_equal(fast > p.penetration, ref > p.penetration)
    bad = ref > p.penetration
    assert 0 < bad.sum() < len(bad)
    assert np.all(fast[bad] <= ref[bad] + 1e-12)
    assert np.sum(np.abs(ref - p.penetration) <= p.prune_field_tolerance) > 20  # the unsure rows were exercised


def test_query_ranks_one_pose_of_each_near_copy_group(lib17):
    """Three near-copies of the paper17 mug grasp (wrist 1 mm and 1 degree away), one 5 mm away and one copy
    that matches the whole mug instead of the grasp's region: the query ranks the mug grasp once, with 3
    copies, and the other two on their own; collapse_copies=False ranks all."""
    from dataclasses import replace

    import index
    from grasplib.mesh import mesh_from_record

    snap = lib17.snapshot()
    oid = next(o for o, rec in snap.objects.items() if rec.name == "mug")
    g = next(g for g in snap.grasps.values() if g.object_id == oid)
    near = [replace(g, wrist_pose=_turned(g.wrist_pose, k * 0.5 * DEG, (0.001 * k / 2, 0, 0))) for k in (1, 2, -2)]
    far = replace(g, wrist_pose=_turned(g.wrist_pose, 0.0, (0.005, 0, 0)))
    assert g.region != "whole"
    whole = replace(g, region="whole", wrist_pose=_turned(g.wrist_pose, 0.0, (0.001, 0, 0)))
    with lib17.writer() as w:
        ids = [w.add_grasp(r)[0] for r in [*near, far, whole]]
        w.commit()
    index.build(lib17, progress=False)
    mesh = mesh_from_record(snap.objects[oid])
    region = snap.objects[oid].region_mask(g.region)
    res = GraspQuery(lib17).run(mesh, region=region, seed=0, name="mug")
    ranked = {p.grasp_id: p for p in res.poses}
    assert res.meta["n_library_poses"] == 22 and res.meta["n_ranked_poses"] == 19 == len(res.poses)
    assert g.id in ranked and ranked[g.id].copies == 3 and not set(ids[:3]) & set(ranked)
    assert ids[3] in ranked and ranked[ids[3]].copies == 0
    assert ids[4] in ranked and ranked[ids[4]].copies == 0  # another region: its own group
    assert sum(p.copies for p in res.poses) == 3
    # a user reads it in the pose's explanation and the CLI's first line
    from grasplib.cli.query_cmd import summary

    assert "for itself and 3 near-copies" in res.explain(g.id)
    assert "22 poses in the library (19 once near-copies are collapsed)" in summary(res)
    every = GraspQuery(lib17, Params(collapse_copies=False)).run(mesh, region=region, seed=0, name="mug")
    assert len(every.poses) == 22 and every.meta["n_ranked_poses"] == 22
    assert all(p.copies == 0 for p in every.poses)

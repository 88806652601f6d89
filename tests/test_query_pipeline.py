"""The query pipeline end to end on the bundled paper17 library: own-pose recovery, rigid-motion
equivariance, implausible queries, outputs, explain and the CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from grasplib.geometry import random_rigid, rotation_angle
from grasplib.mesh import centre_of_mass, mesh_from_record
from grasplib.params import Params
from grasplib.query.pipeline import underhand

REPO = Path(__file__).resolve().parents[1]
PAPER17 = REPO / "datasets" / "paper17"


@pytest.fixture(scope="module")
def library(indexed17):
    """The bundled paper17 library, indexed (conftest)."""
    return indexed17


@pytest.fixture(scope="module")
def query(library):
    from grasplib.query import GraspQuery

    return GraspQuery(library)


def _object(snap, name):
    oid = next(o for o, rec in snap.objects.items() if rec.name == name)
    g = next(g for g in snap.grasps.values() if g.object_id == oid)
    return snap.objects[oid], g


@pytest.fixture(scope="module")
def mug_result(query):
    obj, g = _object(query.snapshot, "mug")
    mesh = mesh_from_record(obj)
    return mesh, obj, g, query.run(mesh, region=obj.region_mask(g.region), seed=0, name="mug")


def test_own_pose_recovered(mug_result):
    """The mug's own pose is retrieved, aligned back onto its own placement, and yields candidates.

    Which placements become candidates is the clustering's choice: by contact fit (issue 11, stable) the
    mug fits a hand turned 180° about its axis as well as the recorded one (1.4 mm RMS
    against 1.7-2.8 mm for the alignments near the recorded placement, which carry the sampling's error), so
    the recorded placement is not guaranteed among a pose's 4 representatives; it is among its alignments."""
    from grasplib.query.align import align_pose
    from grasplib.query.prune import capsule_samples, prune_transforms
    from grasplib.query.shape import QueryShape, canonical_mesh

    mesh, obj, g, res = mug_result
    retrieved = [p.grasp_id for p in res.poses if p.retrieved]
    assert g.id in retrieved
    assert next(p for p in res.poses if p.grasp_id == g.id).retrieval_rank <= Params().top_poses
    own = [c for c in res.candidates + res.dropped if c.grasp_id == g.id]
    assert own, "the mug's own pose produced no candidate"
    P = Params()
    m, mask, _ = canonical_mesh(mesh, obj.region_mask(g.region))
    shape = QueryShape.from_mesh(m, P, np.random.default_rng(P.index_seed), mask)
    al = align_pose(g.contact_points[g.triangle], g.contact_normals[g.triangle], shape, P, np.random.default_rng(0))
    hand = res.hands[g.id]
    axis, radius = capsule_samples(*hand.capsules(g.joint_angles, g.wrist_pose), P.prune_axis_spacing)
    pr = prune_transforms(al.transforms, g.contact_points, g.contact_normals, axis, shape, P, skin_offset=radius)
    T = al.transforms[pr.keep]
    dt = np.linalg.norm(T[:, :3, 3], axis=1)
    da = rotation_angle(T[:, :3, :3])
    assert np.any((dt < 0.02) & (da < np.radians(15))), (dt.min(), np.degrees(da.min()))


def test_candidates_are_consistent(mug_result):
    _, _, _, res = mug_result
    assert res.candidates, res.reason
    P = Params()
    # the ranking key (issue 11): Q_rank > min_quality first, by Q_rank; then the rest by epsilon; within each,
    # under "hold" (params.rank_side_tasks) grasps from below after the others
    high = [c for c in res.candidates if c.Q_rank > P.min_quality]
    assert res.candidates[: len(high)] == high
    assert [(c.underhand, -c.Q_rank) for c in high] == sorted((c.underhand, -c.Q_rank) for c in high)
    low = res.candidates[len(high):]
    assert ([(c.underhand, -c.check["epsilon"]) for c in low]
            == sorted((c.underhand, -c.check["epsilon"]) for c in low))
    com = centre_of_mass(res.shape.mesh)
    for c in res.candidates:
        assert c.underhand == underhand(c.wrist_pose, com, P)
    assert [c.rank for c in res.candidates] == list(range(1, len(res.candidates) + 1))
    for c in res.candidates:
        assert c.check["valid"] and not c.failed_check
        np.testing.assert_allclose(c.wrist_pose[:3, :3] @ c.wrist_pose[:3, :3].T, np.eye(3), atol=1e-9)
        # the contact IK keeps the captured angles +- ik_limit_window; the settling then moves fingers along
        # their flexion within the anatomical range (issue 11): the anatomical range holds for every joint
        lim = res.hands[c.grasp_id].limits
        lo = np.minimum(lim[:, 0], c.captured_angles)
        hi = np.maximum(lim[:, 1], c.captured_angles)
        assert np.all(c.joint_angles >= lo - 1e-9) and np.all(c.joint_angles <= hi + 1e-9)
        assert len(c.contact_sites) == len(c.contact_points)
    for c in res.dropped:
        assert c.dropped and c.dropped_at


def test_rigid_motion_moves_the_candidates(query, mug_result):
    """A rigid motion of the query (the task not moved: Q may differ) gives the same alignments and the
    same candidates, moved (issue 11: samples from the geometry alone, pair frames from the samples' axes)."""
    mesh, obj, g, res = mug_result
    M = random_rigid(np.random.default_rng(3), scale=0.2)
    moved = mesh.copy()
    moved.apply_transform(M)
    res2 = query.run(moved, region=obj.region_mask(g.region), seed=1, name="mug moved")
    assert [p.grasp_id for p in res2.poses if p.retrieved] == [p.grasp_id for p in res.poses if p.retrieved]
    for p1, p2 in zip(res.poses, res2.poses):
        assert p1.alignment == p2.alignment
        # the same counts, except that a pose whose alignments reach the cap (max_alignments_per_pose) keeps
        # the best-fitting ones, and a near-tie at the cut (errors equal to ~1e-9, which the motion's rounding
        # orders either way) can swap one transform in or out (the paper17 large_book grasp on the mug: one
        # of 2000, pruned either way)
        capped = p1.alignment.get("kept", 0) >= Params().max_alignments_per_pose
        for t in p1.pruned:
            assert abs(p1.pruned[t] - p2.pruned[t]) <= (1 if capped else 0), (p1.object_name, p1.pruned, p2.pruned)
    a = {(c.grasp_id, c.cluster): c for c in res.candidates + res.dropped}
    b = {(c.grasp_id, c.cluster): c for c in res2.candidates + res2.dropped}
    assert a and set(a) == set(b)
    for k, c in a.items():
        assert c.cluster_size == b[k].cluster_size
        np.testing.assert_allclose(M @ c.wrist_pose, b[k].wrist_pose, atol=1e-6)
    # the alignments themselves move with the mesh (k-means representatives may not: on a symmetric body
    # several partitions have equal inertia to rounding, so we compare one stage down)
    from grasplib.query.align import align_pose
    from grasplib.query.shape import QueryShape

    P = Params()
    s1 = QueryShape.from_mesh(mesh, P, np.random.default_rng(5), obj.region_mask(g.region))
    s2 = QueryShape.from_mesh(moved, P, np.random.default_rng(5), obj.region_mask(g.region))
    np.testing.assert_allclose(s2.points, s1.points @ M[:3, :3].T + M[:3, 3], atol=1e-9)
    tri = g.triangle
    a1 = align_pose(g.contact_points[tri], g.contact_normals[tri], s1, P, np.random.default_rng(9))
    a2 = align_pose(g.contact_points[tri], g.contact_normals[tri], s2, P, np.random.default_rng(9))
    assert a1.n > 0 and a1.stats == a2.stats
    np.testing.assert_array_equal(a1.triangles, a2.triangles)
    np.testing.assert_allclose(a2.transforms, M @ a1.transforms, atol=1e-8)


def test_implausible_queries_have_no_candidates_and_a_reason(query):
    needle = trimesh.creation.cylinder(radius=0.0005, height=0.001, sections=8)
    res = query.run(needle, seed=0, name="needle")
    assert res.candidates == [] and res.reason
    long_needle = trimesh.creation.cylinder(radius=0.0005, height=0.06, sections=8)
    res = query.run(long_needle, seed=0, name="long needle")
    assert res.candidates == [] and res.reason
    huge = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    res = query.run(huge, seed=0, name="sphere")
    assert res.candidates == [] and "region" in res.reason


def test_save_and_explain(mug_result, tmp_path):
    _, _, g, res = mug_result
    paths = res.save(tmp_path, render=True, n_render=1)
    doc = json.loads(paths["json"].read_text())
    assert doc["meta"]["params_hash"] == Params().hash()
    assert set(doc["meta"]["timings"]) >= {"sample", "retrieve", "align", "prune", "cluster", "refine",
                                          "score", "total"}
    c0 = doc["candidates"][0]
    for key in ("rank", "grasp_id", "object_name", "transform", "wrist_pose", "joint_angles", "contact_sites",
                "contact_points", "max_penetration", "Q", "alphas", "binding", "pruned"):
        assert key in c0
    assert np.asarray(c0["transform"]).shape == (4, 4)
    import pandas as pd

    assert len(pd.read_csv(paths["csv"])) == len(res.candidates)
    assert paths["png"] and all(p.stat().st_size > 0 for p in paths["png"])
    assert paths["glb"].stat().st_size > 0
    text = res.explain("mug")
    assert g.id in text and "retrieval" in text and "pruning" in text
    # a pose that was not retrieved says so
    last = res.poses[-1]
    assert "stops here" in res.explain(last.grasp_id[:10])


def test_cli_query_and_stale_index(library, tmp_path):
    from grasplib.cli import main

    out = tmp_path / "q"
    rc = main(["query", str(PAPER17 / "meshes" / "mug.obj"), "--library", str(library.path), "--units", "m",
               "--top", "3", "--no-render", "--explain", "mug", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "candidates.json").read_text())
    assert len(doc["candidates"]) <= 3
    # an index built with other parameters is stale: the query refuses with StaleIndexError's exit code
    from grasplib.errors import StaleIndexError
    from grasplib.query import GraspQuery

    with pytest.raises(StaleIndexError):
        GraspQuery(library, Params(point_density=50e4))


def test_quality_breakdown_is_reported(mug_result, tmp_path):
    """Issue 8: per candidate, which tendons saturate and which contacts carry force (binding direction)."""
    import pandas as pd

    _, _, _, res = mug_result
    scored = [c for c in res.candidates if c.Q > 0]
    assert scored, "the mug's own query should have a candidate that can hold it"
    for c in scored:
        tendons, contacts = c.breakdown()
        assert len(tendons) and len(contacts)
        assert set(contacts["site"]) <= set(c.contact_sites)  # force only through contacts that touch
        assert np.isclose(contacts["share"].sum(), 1.0, atol=1e-6)
        assert (tendons["activation"] <= 1 + 1e-6).all()
        assert (tendons.loc[tendons["saturated"], "activation"] > 0.99).all()
        assert np.all(np.diff(tendons["activation"].to_numpy()) <= 1e-12)  # most active first
    paths = res.save(tmp_path, render=False)
    saved = pd.read_csv(paths["tendons_csv"])
    assert set(saved["rank"]) == {c.rank for c in scored}
    text = res.explain(scored[0].grasp_id[:10])
    assert "saturated tendons" in text and "contacts carrying force" in text

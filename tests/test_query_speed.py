"""The speed rewrites of issue 7 give the answers of the code they replace (docs/query.md "Speed", round 4)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from grasplib.geometry import random_rigid, random_rotation
from grasplib.matching import feature_tree
from grasplib.params import Params
from grasplib.quality import QualityResult
from grasplib.query import prune as prune_mod
from grasplib.query.align import _gamma_prefilter, triangle_descriptor
from grasplib.query.prune import capsule_samples, penetration_depth
from grasplib.query.results import breakdown_fields
from grasplib.query.shape import QueryShape


# ---------------------------------------------------------------- feature tree (leaves of 32)
def test_feature_tree_leafsize_gives_the_default_trees_answers(rng):
    feats = rng.random((20_000, 3)) * [0.2, 0.03, 0.03]
    feats[:50] = feats[50:100]  # duplicates: ties
    ours, ref = feature_tree(feats), cKDTree(feats)
    q = rng.random((3000, 3)) * [0.2, 0.03, 0.03]
    d1, _ = ours.query(q, k=1)
    d2, _ = ref.query(q, k=1)
    np.testing.assert_array_equal(d1, d2)
    for h1, h2 in zip(ours.query_ball_point(q[:20], r=0.005, p=np.inf),
                      ref.query_ball_point(q[:20], r=0.005, p=np.inf)):
        assert sorted(h1) == sorted(h2)


# ---------------------------------------------------------------- alignment: the angles' pre-filter
def test_gamma_prefilter_keeps_every_triangle_the_exact_test_accepts(rng):
    h = 20_000
    pq = rng.normal(scale=0.03, size=(h, 3, 3))
    pq[:100, 2] = pq[:100, 0]  # degenerate triangles (N = 0): the exact test decides them
    nq = rng.normal(size=(h, 3, 3))
    nq /= np.linalg.norm(nq, axis=-1, keepdims=True)
    eps = 0.5
    for gammas in (np.array([0.3, 1.2, 2.9]), np.array([0.0, np.pi, np.pi / 2]), rng.random(3) * np.pi):
        _, g = triangle_descriptor(pq, nq)
        exact = np.all(np.abs(g - gammas) <= eps, -1)
        pre = _gamma_prefilter(pq, nq, gammas, eps)
        assert np.all(pre[exact])  # never drops a triangle the test accepts
        assert exact.sum() > 0 and (pre & ~exact).sum() <= 0.01 * h  # and rejects nearly all the others
        assert pre[:100].all()


# ---------------------------------------------------------------- pruning: the penetration early exit
def test_penetration_early_exit_keeps_verdicts_and_the_kept_depths(rng, monkeypatch):
    from grasplib.hand import load_hand

    mesh = trimesh.creation.capsule(height=0.12, radius=0.035, count=[24, 24])
    n = int(mesh.area * 100e4)
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=3)
    shape = QueryShape(pts, mesh.face_normals[fi], np.zeros((0, 3)), np.zeros((0, 2), np.int64), mesh=mesh)
    hand = load_hand("default")
    a, b, r = hand.capsules(hand.zero_pose)
    axis, off = capsule_samples(a, b, r, Params().prune_axis_spacing)
    axis = axis - [*axis.mean(0)[:2], np.min(axis[:, 2] - off) - 0.065]  # sunk 3 cm into the top
    T = random_rigid(rng, 400, scale=0.006)
    T[::4, :3, :3] = np.stack([random_rotation(rng) for _ in range(100)])
    x = prune_mod.apply(T, axis)
    p = Params()
    rows_bounded = []
    sd_interval = shape.bounds.sd_interval
    shape.bounds.sd_interval = lambda pts: rows_bounded.append(len(pts)) or sd_interval(pts)
    d = penetration_depth(shape, x, p, off, method="bounds")
    assert rows_bounded[0] == len(T) and 0 < rows_bounded[1] < len(T)  # the second pass on fewer transforms
    # the first pass on every point: the full bounds
    d_all = penetration_depth(shape, x, p.replace(prune_bounds_stride=1), off, method="bounds")
    d_ref = penetration_depth(shape, x, p, off, method="field")
    bad = d > p.penetration
    np.testing.assert_array_equal(bad, d_all > p.penetration)
    np.testing.assert_array_equal(bad, d_ref > p.penetration)
    assert 0 < bad.sum() < len(T)
    np.testing.assert_array_equal(d[~bad], d_all[~bad])  # kept transforms: the same bound
    assert np.all(d[bad] <= d_all[bad])  # the first pass's lower bound is at most the full one


# ---------------------------------------------------------------- rank: breakdown rows without pandas
def _breakdown_fields_pandas(quality, hand, sites):
    """The previous implementation (DataFrames), the reference."""
    tendons, contacts = quality.breakdown(hand.tendons.names, [hand.site_names[k] for k in sites])
    tendons = tendons[tendons["activation"] > 1e-6]
    contacts = contacts[contacts["force_N"] > 1e-6]
    keep = [c for c in ("site", "normal_N", "tangential_N", "force_N", "share") if c in contacts.columns]

    def rows(df):
        return [{k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()} for r in df.to_dict("records")]

    return {"tendons": rows(tendons), "contact_forces": rows(contacts[keep])}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_breakdown_fields_match_the_dataframe_rows(seed):
    rng = np.random.default_rng(seed)
    T, m, t = 12, 6, 4
    act = rng.random((t, T))
    act[:, :3] = 1.0  # saturated ties: the stable order decides
    act[:, 3:5] = 0.0
    act[:, 5] = 5e-7  # below the cut
    f = rng.normal(size=(t, m, 3))
    f[:, 0] = 0.0  # an unused contact
    f[:, 1] = f[:, 2]  # equal forces: ties
    nu = rng.normal(size=(m, 3))
    nu /= np.linalg.norm(nu, axis=1, keepdims=True)
    q = SimpleNamespace(Q=0.3, binding=int(rng.integers(t)), activations=act, forces=f,
                        max_forces=rng.random(T) * 50, push_directions=nu, used_contacts=np.ones(m, bool))
    q.breakdown = QualityResult.breakdown.__get__(q)
    hand = SimpleNamespace(tendons=SimpleNamespace(names=[f"t{k}" for k in range(T)]),
                           site_names=[f"s{k}" for k in range(10)])
    sites = np.array([9, 2, 4, 0, 7, 5])
    got, want = breakdown_fields(q, hand, sites), _breakdown_fields_pandas(q, hand, sites)
    assert got == want
    assert [type(v) for v in got["tendons"][0].values()] == [type(v) for v in want["tendons"][0].values()]
    assert len(got["tendons"]) == T - 3 and len(got["contact_forces"]) == m - 1
    q.Q = float("nan")
    assert breakdown_fields(q, hand, sites) == {"tendons": [], "contact_forces": []}

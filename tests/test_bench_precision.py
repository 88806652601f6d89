"""The retrieval-precision measures of benchmarks/bench_realism.py (issue 13): the seeded pose sample, the
random-k estimate and its standard error, and the claim every figure rests on, that a pose's outcome (valid or
not) is the same whether it is aligned in the scan's own query or in a query of chosen poses."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER17 = REPO / "datasets" / "paper17"


@pytest.fixture(scope="module")
def br():
    spec = importlib.util.spec_from_file_location("bench_realism", REPO / "benchmarks" / "bench_realism.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ids(n):
    return [f"{i:04d}abcdef" for i in range(n)]


def test_sample_is_seeded_without_replacement_and_nested(br):
    ids = _ids(500)
    a = br.sample_poses(ids, 60, seed=0)
    assert a == br.sample_poses(list(reversed(ids)), 60, seed=0)  # a function of the ids, not their order
    assert len(a) == len(set(a)) == 60 and set(a) <= set(ids)
    assert a != br.sample_poses(ids, 60, seed=1)
    assert sorted(br.sample_poses(ids[:40], 60)) == sorted(ids[:40])  # fewer than m: all of them
    # nested libraries share their draws: what the big library's sample drew from a subset is in the
    # subset's own sample
    sub = ids[:150]
    assert set(a) & set(sub) <= set(br.sample_poses(sub, 60, seed=0))


def test_sample_is_uniform(br):
    """Every pose is drawn with probability m / N (over seeds): 300 draws of 10 of 40, each id expected
    75 times; a bias of a third (e.g. to early ids) would show far outside the binomial spread."""
    ids = _ids(40)
    counts = dict.fromkeys(ids, 0)
    for seed in range(300):
        for g in br.sample_poses(ids, 10, seed=seed):
            counts[g] += 1
    c = np.array(list(counts.values()))
    sd = math.sqrt(300 * 0.25 * 0.75)
    assert abs(c.mean() - 75) < 1e-9
    assert np.all(np.abs(c - 75) < 5 * sd)
    assert abs(c[:20].mean() - c[20:].mean()) < 3 * sd / math.sqrt(20) * math.sqrt(2)


def test_random_k_estimate_is_unbiased_with_its_standard_error(br):
    rng = np.random.default_rng(0)
    N, m, k = 400, 60, 5
    valid = np.zeros(N, bool)
    valid[rng.choice(N, 120, replace=False)] = True  # 30 % valid: random-5 finds 1.5 on average
    est, ses = [], []
    for _ in range(3000):
        s = rng.choice(N, m, replace=False)
        e, se = br.random_k_estimate(int(valid[s].sum()), m, N, k)
        est.append(e)
        ses.append(se)
    est = np.array(est)
    assert abs(est.mean() - k * 0.3) < 4 * est.std() / math.sqrt(len(est))
    assert np.mean(ses) == pytest.approx(est.std(), rel=0.1)  # the stated error is the spread
    # the whole population: exact, no error
    assert br.random_k_estimate(120, N, N, k) == (pytest.approx(1.5), 0.0)
    assert all(math.isnan(x) for x in br.random_k_estimate(0, 0, N, k))


def test_precision_summary_means_and_ratio(br):
    rows = [{"ew_found": 3, "query_found": 2, "random_found": 1.0, "random_se": 0.3},
            {"ew_found": 1, "query_found": 2, "random_found": 1.0, "random_se": 0.4}]
    s = br.precision_summary(rows)
    assert s["scans"] == 2 and s["ew_found"] == 2.0 and s["ew_ratio"] == 2.0
    assert s["random_se"] == pytest.approx(0.25)  # sqrt(0.09 + 0.16) / 2
    assert br.precision_summary([])["scans"] == 0


@pytest.fixture(scope="module")
def library(indexed17):
    """The bundled paper17 library, indexed (conftest)."""
    return indexed17


def test_pose_outcome_is_the_same_in_any_query(br, library):
    """pose_validity (chosen poses, other batches, other batch sizes) reports each pose as the scan's own query
    does, valid ones and invalid ones, and retrieves exactly the poses it was given."""
    from grasplib.mesh import mesh_from_record
    from grasplib.params import Params
    from grasplib.query import GraspQuery

    snap = library.snapshot()
    obj = next(o for o in snap.objects.values() if o.name == "water_bottle")
    mesh = mesh_from_record(obj)
    P = Params().replace(retrieve_min_valid=10 ** 6, retrieve_max_poses=8)
    gq = GraspQuery(library, P, top=3)
    res = gq.run(mesh, name="water_bottle")
    own = {p.grasp_id: p.valid > 0 for p in res.poses if p.retrieved}
    assert len(own) == 8 and 0 < sum(own.values()) < 8  # both kinds, or the test shows nothing
    order = list(reversed(list(own)))  # another order, other batches
    got = br.pose_validity(snap, gq.index, mesh, None, "water_bottle", order, Params(), chunk=3)
    assert got == own
    sub = br.PoseSubsetIndex(gq.index, [0, 5])
    assert sub.n_poses == 2 and not sub.has_prefilter
    assert sorted(sub.rank(res.shape.query_features).pose.tolist()) == [0, 5]

"""GraspQuery.run's one randomness argument: ``seed`` (an int, a numpy Generator or None for params.seed);
``rng=`` is its deprecated alias (a DeprecationWarning; it wins over ``seed`` as it always did)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from grasplib.params import Params
from grasplib.query.pipeline import _seed_argument


def test_seed_argument_resolution():
    g = np.random.default_rng(5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning without rng=
        assert _seed_argument(3, None, "f") == 3
        assert _seed_argument(None, None, "f") is None
        assert _seed_argument(g, None, "f") is g
    with pytest.warns(DeprecationWarning, match=r"f\(rng=...\) is deprecated: pass the Generator as seed="):
        assert _seed_argument(None, g, "f") is g
    with pytest.warns(DeprecationWarning, match="seed= was ignored"):
        assert _seed_argument(3, g, "f") is g


@pytest.fixture(scope="module")
def indexed(lib17):
    import index

    index.build(lib17, progress=False)
    return lib17


@pytest.mark.slow
def test_run_takes_a_seed_or_a_generator_and_rng_is_a_deprecated_alias(indexed):
    """With random sampling the seed decides the samples: seed=7, seed=default_rng(7) and the old rng=default_rng(7)
    give the same candidates; meta["seed"] is the int, or None for a Generator; seed=8 differs. (Which of rng=
    and seed= wins is test_seed_argument_resolution's.)"""
    from grasplib.query import GraspQuery
    from grasplib.query.pipeline import run_query

    mesh = trimesh.creation.cylinder(radius=0.035, height=0.12, sections=48)
    q = GraspQuery(indexed, Params(query_sampling="random"), top=3)

    def key(res):
        return [(c.grasp_id, np.round(c.wrist_pose, 9).tobytes()) for c in res.candidates]

    a = q.run(mesh, seed=7)
    assert a.candidates and a.meta["seed"] == 7
    b = q.run(mesh, seed=np.random.default_rng(7))
    assert key(b) == key(a) and b.meta["seed"] is None
    with pytest.warns(DeprecationWarning, match=r"run_query\(rng="):  # through run_query to GraspQuery.run
        c = run_query(indexed, mesh, params=Params(query_sampling="random"), top=3, rng=np.random.default_rng(7))
    assert key(c) == key(a)
    assert key(q.run(mesh, seed=8)) != key(a)

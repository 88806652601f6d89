"""A Dask build (2-worker LocalCluster) equals the local build exactly."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("distributed")

from index import synthetic  # noqa: E402
from index.build import compute_index  # noqa: E402
from index.distributed import connect  # noqa: E402
from tests.test_index import FAST  # noqa: E402


def _inputs(n=60, seed=4):
    rng = np.random.default_rng(seed)
    lib = synthetic.synthetic_poses(n, synthetic.random_objects(5, rng), rng, contacts=(6, 12))
    src = synthetic.region_source_for(lib["objects"], FAST, seed=1)
    return [lib[k] for k in ("grasp_ids", "object_ids", "regions", "points", "normals")], src


@pytest.mark.slow
def test_dask_build_equals_local(monkeypatch):
    from index import weights

    monkeypatch.setattr(weights, "DEN_BLOCK", 1000)  # several denominator tasks
    args, src = _inputs()
    local, local_meta, _ = compute_index(*args, src, FAST)
    with connect(workers=2, processes=False) as ex:
        dist, dist_meta, rep = compute_index(*args, src, FAST, executor=ex)
    assert rep.regions_sampled == 5
    assert len(local["pose_feats"]) > 3 * 1000
    for k in ("numerator", "denominator", "eps", "weights", "W", "descriptors", "feat_cell"):
        np.testing.assert_array_equal(dist[k], local[k], err_msg=k)
    assert local["denominator"].sum() > 0 and local["numerator"].sum() > 0

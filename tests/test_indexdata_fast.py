"""Vectorised index metadata: the same keys as one by one."""
import numpy as np
import pytest

from grasplib.indexdata import grasp_key, grasp_keys


def test_grasp_keys_equal_grasp_key(rng):
    ids = ["%016x" % int(x) for x in rng.integers(0, 2**63, 500, dtype=np.int64)]
    ids += ["0000000000000001", "ffffffffffffffff", "8000000000000000", "FFFFFFFFFFFFFFFE", "7fffffffffffffff"]
    got = grasp_keys(np.array(ids))
    assert got.dtype == np.int64 and got.tolist() == [grasp_key(g) for g in ids]
    assert grasp_keys(ids).tolist() == got.tolist()  # a list too
    assert grasp_keys(np.array(["ab", "0000000000000002"])).tolist() == [0xAB, 2]  # other lengths: one by one
    assert grasp_keys(np.zeros(0, "U16")).shape == (0,)
    with pytest.raises(ValueError):
        grasp_keys(np.array(["000000000000000g"]))

"""The query's CSV tables without pandas (grasplib.query.tables) and the thread settings of QueryShape."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.query.tables import write_csv

pd = pytest.importorskip("pandas")

CASES = {
    "ints": [{"a": 1, "b": 2}, {"a": 3, "b": -4}],
    "ints with a missing value become floats": [{"a": 1}, {"a": None}, {"a": 7}],
    "ints mixed with floats": [{"a": 1}, {"a": 0.1}],
    "floats of every spelling": [{"x": 1e-7}, {"x": 1 / 3}, {"x": float("inf")}, {"x": -float("inf")},
                                 {"x": float("nan")}, {"x": 1e16}, {"x": -0.0}, {"x": 123456789.125}],
    "bools, with and without missing": [{"a": True, "b": False}, {"a": False, "b": None}],
    "strings needing quotes": [{"s": "a,b"}, {"s": 'say "hi"'}, {"s": "line\nbreak"}, {"s": ""}, {"s": None}],
    "numpy scalars": [{"i": np.int64(3), "f": np.float64(0.1), "b": np.bool_(True), "g": np.float32(0.5)},
                      {"i": np.int32(-2), "f": np.float64(np.nan), "b": np.bool_(False), "g": np.float32(2.0)}],
    "keys missing from some rows": [{"a": 1}, {"b": "x"}, {"a": 2, "c": 0.5}],
    "mixed object column": [{"m": "x"}, {"m": 1}, {"m": 0.25}, {"m": True}],
    "all missing": [{"a": None}, {"a": None}],
    "no rows": [],
}


@pytest.mark.parametrize("name", list(CASES))
def test_write_csv_matches_pandas(tmp_path, name):
    rows = CASES[name]
    ours, theirs = tmp_path / "ours.csv", tmp_path / "pandas.csv"
    write_csv(ours, rows)
    pd.DataFrame(rows).to_csv(theirs, index=False)
    assert ours.read_bytes() == theirs.read_bytes()


def test_write_csv_columns_order_and_empty(tmp_path):
    rows = [{"b": 1.5, "a": "x"}, {"a": "y"}]
    for cols in (["a", "b"], ["b", "a", "c"], ["rank"]):
        ours, theirs = tmp_path / "ours.csv", tmp_path / "pandas.csv"
        write_csv(ours, rows if cols != ["rank"] else [], cols)
        pd.DataFrame(rows if cols != ["rank"] else [], columns=cols).to_csv(theirs, index=False)
        assert ours.read_bytes() == theirs.read_bytes(), cols


def test_query_shape_threads_follow_params_and_leave_field_alone():
    from grasplib.params import Params
    from grasplib.query.shape import QueryShape

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3))
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    pts = 0.05 * nrm
    shape = QueryShape(pts, nrm, np.zeros((0, 3)), np.zeros((0, 2), np.int64), threads_above=10, workers=1)
    assert shape.field.workers == 1  # not every core when Params.workers asks for one thread
    x = rng.normal(size=(200, 3)) * 0.05
    d = shape.signed_distance(x)
    assert shape.field.workers == 1  # a per-call setting: the shared field is not changed
    two = QueryShape(pts, nrm, np.zeros((0, 3)), np.zeros((0, 2), np.int64), threads_above=10, workers=2)
    assert shape.threads(10) == 1 and two.threads(9) == 1 and two.threads(10) == 2
    # same numbers with any thread count (the field's plain search, all cores)
    assert np.array_equal(d, shape.field.signed_distance(x, shape.field_reach, workers=-1))
    # inside the sphere of samples the distance is negative, outside positive (beyond the field's reach: +inf)
    r = np.linalg.norm(x, axis=1)
    near = (np.abs(r - 0.05) > 0.01) & np.isfinite(d)
    assert near.any()
    assert np.all(d[near & (r < 0.05)] < 0) and np.all(d[near & (r > 0.05)] > 0)
    assert Params().workers == 0  # 0 = every core, resolved by from_mesh (resolve_workers)

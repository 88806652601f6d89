"""Params: validated at construction, read from TOML files by every computing command (--params)."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from grasplib.cli import main
from grasplib.cli._params import read_params
from grasplib.errors import GrasplibError
from grasplib.params import DEFAULT, INDEX_FIELDS, Params


@pytest.mark.parametrize("bad, message", [
    (dict(top_poses=1.5), "top_poses must be an integer"),
    (dict(alpha=True), "alpha must be a number"),
    (dict(alpha="1cm"), "alpha must be a number"),
    (dict(cluster_k=3), "cluster_k must be a list"),
    (dict(friction=float("nan")), "friction must not be NaN"),
    (dict(smooth_normals=1), "smooth_normals must be a string"),
])
def test_bad_values_are_refused(bad, message):
    with pytest.raises((TypeError, ValueError), match=message):
        Params(**bad)


def test_numpy_scalars_and_lists_are_accepted():
    p = Params(top_poses=np.int64(3), alpha=np.float32(0.02), cluster_k=[2, 5])
    assert p.top_poses == 3 and p.cluster_k == (2, 5)
    assert Params.from_dict(p.to_dict()) == p


def test_index_fields_exist():
    names = {f.name for f in dataclasses.fields(Params)}
    assert set(INDEX_FIELDS) <= names


def test_params_file_round_trip(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("index_seed = 3\ncluster_k = [2, 3]\npenetration = 0.008\n")
    p = read_params(f)
    assert p == DEFAULT.replace(index_seed=3, cluster_k=(2, 3), penetration=0.008)
    assert p.index_hash() != DEFAULT.index_hash()


@pytest.mark.parametrize("text, message", [
    ("top_pose = 3\n", "unknown parameter 'top_pose' (did you mean 'top_poses'?)"),
    ("top_poses = 2.5\n", "top_poses must be an integer"),
    ("top_poses = \n", "not a valid TOML file"),
    ("[query]\ntop_poses = 2\n", "unknown parameter 'query'"),
])
def test_params_file_errors_name_the_file(tmp_path, text, message):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(GrasplibError, match=re.escape(message)) as e:
        read_params(f)
    assert str(f) in str(e.value)


def test_cli_bad_params_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("alpha = 'wide'\n")
    code = main(["demo", "--out", str(tmp_path / "demo"), "--params", str(f)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and str(f) in err[0] and "alpha" in err[0]
    assert not (tmp_path / "demo" / "library").exists()


def test_every_field_is_documented_and_the_docs_table_is_current():
    import importlib.util
    from pathlib import Path

    from grasplib.params import describe

    undocumented = [r["name"] for r in describe() if not r["doc"]]
    assert undocumented == [], f"Params fields without a #: comment: {undocumented}"
    script = Path(__file__).resolve().parents[1] / "docs" / "make_params_table.py"
    spec = importlib.util.spec_from_file_location("make_params_table", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = mod.DOC.read_text(encoding="utf-8")
    assert mod.render(text) == text, "docs/architecture.md's Params table is stale: python docs/make_params_table.py"

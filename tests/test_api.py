"""The package-level API: the README's two-line example runs, names resolve lazily, stored params are used."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import grasplib

REPO = Path(__file__).resolve().parents[1]
PAPER17 = REPO / "datasets" / "paper17"


@pytest.fixture(scope="module")
def small_library(tmp_path_factory):
    """The paper17 library, indexed with a non-default index seed."""
    import index
    from ingest.pipeline import ingest_manifest

    path = tmp_path_factory.mktemp("api") / "lib"
    ingest_manifest(PAPER17 / "manifest.toml", path, progress=False)
    params = grasplib.Params(index_seed=7)
    index.build(grasplib.Library.open(path), params, progress=False)
    return path, params


def test_import_is_cheap_and_lazy():
    # a fresh interpreter: importing grasplib must not pull in the query stage, h5py or trimesh
    code = ("import sys, grasplib; heavy = [m for m in ('trimesh', 'h5py', 'grasplib.query', 'faiss') "
            "if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == ""


def test_lazy_names_resolve():
    from grasplib.hand import load_hand
    from grasplib.library import Library

    assert grasplib.Library is Library and grasplib.load_hand is load_hand
    assert set(grasplib.__all__) <= set(dir(grasplib))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        grasplib.nope  # noqa: B018


def test_readme_two_line_example(small_library, tmp_path):
    lib, params = small_library
    mesh = PAPER17 / "meshes" / "mug.obj"
    # the README's example, verbatim apart from the paths
    result = grasplib.query(mesh, library=lib, task="hold", mass=0.35, units="m")
    result.save(tmp_path / "results")
    assert (tmp_path / "results" / "candidates.json").is_file()
    # no params given: the ones stored with the index (index_seed=7) are used, so the index is not "stale"
    assert result.meta["params"]["index_seed"] == params.index_seed
    assert len(result.candidates) >= 1


def test_query_is_callable_after_the_subpackage_is_imported(small_library):
    import grasplib.query  # rebinds the package attribute `query` to the subpackage

    lib, _ = small_library
    result = grasplib.query(PAPER17 / "meshes" / "mug.obj", library=lib, task="hold", mass=0.35, units="m", top=1)
    assert len(result.candidates) <= 1


def test_cli_query_uses_stored_params_and_workers(small_library, tmp_path):
    import json

    from grasplib.cli import main

    lib, params = small_library
    out = tmp_path / "q"
    code = main(["query", str(PAPER17 / "meshes" / "mug.obj"), "--units", "m", "--library", str(lib),
                 "--top", "1", "--workers", "1", "--no-render", "--out", str(out)])
    assert code == 0
    meta = json.loads((out / "candidates.json").read_text())["meta"]
    # the index was built with index_seed=7 from Python: the CLI serves it instead of calling it stale
    assert meta["params"]["index_seed"] == params.index_seed
    assert meta["params"]["workers"] == 1

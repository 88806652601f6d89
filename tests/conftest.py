"""Shared fixtures. Data from ../shared (the YCB scans) is optional: tests needing it skip with a reason."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared"))
YCB = SHARED / "datasets" / "ycb"


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def ycb_dir() -> Path:
    """The YCB scans in ../shared/datasets/ycb; skips the test when they are absent."""
    if not (YCB / "objects.csv").is_file():
        pytest.skip(f"YCB scans not found at {YCB} (set GRASPLIB_SHARED to the folder holding datasets/ycb)")
    return YCB


@pytest.fixture(scope="session")
def hand():
    """The default hand model (read once per test session)."""
    from grasplib.hand import load_hand

    return load_hand("default")


@pytest.fixture(scope="module")
def lib17(tmp_path_factory):
    """The bundled paper17 grasps ingested into a fresh library, not indexed (one per test module: modules
    may index or otherwise change it)."""
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    path = tmp_path_factory.mktemp("lib") / "paper17"
    ingest_manifest(REPO / "datasets" / "paper17" / "manifest.toml", path, progress=False)
    return Library.open(path)


@pytest.fixture(scope="module")
def indexed17(tmp_path_factory):
    """The bundled paper17 grasps ingested into a fresh library and indexed (one per test module)."""
    manifest = REPO / "datasets" / "paper17" / "manifest.toml"
    if not manifest.is_file():
        pytest.skip(f"{manifest} not found")
    import index
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    path = tmp_path_factory.mktemp("p17i") / "lib"
    ingest_manifest(manifest, path, progress=False)
    lib = Library.open(path)
    index.build(lib, progress=False)
    return lib

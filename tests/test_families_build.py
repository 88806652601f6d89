"""The families dataset's one command (`datasets/families/build.py`) is deterministic from a clean cache.

Issue 13: "builds from a clean checkout with one documented command, deterministically (same ids, same bytes
of records for the same seed)". Two from-scratch builds of the first object of every family, with 1 and with
2 worker processes and separate caches, must write the same meshes, captures and manifest bytes, and ingest to
the same record ids, with a report whose counts match the library.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "datasets" / "families" / "build.py"


def _build(out: Path, workers: int) -> None:
    subprocess.run([sys.executable, str(BUILD), "--per-family", "1", "--workers", str(workers), "--out", str(out)],
                   check=True, cwd=ROOT, capture_output=True, timeout=900)


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_build_is_deterministic_whatever_the_workers(tmp_path):
    from grasplib.library import Library

    a, b = tmp_path / "w1", tmp_path / "w2"
    _build(a, 1)
    _build(b, 2)
    assert (a / "manifest.toml").read_bytes() == (b / "manifest.toml").read_bytes()
    for sub in ("meshes", "captures"):
        ta, tb = _tree(a / sub), _tree(b / sub)
        assert ta and ta == tb, sub
    ids = []
    for d in (a, b):
        with Library.open(d / "library").snapshot() as snap:
            ids.append((sorted(snap.grasp_ids), sorted(snap.object_ids)))
    assert ids[0] == ids[1]
    report = json.loads((a / "report.json").read_text())
    assert report["invalid_kept"] == 0
    assert report["kept"] == len(ids[0][0]) == len(_tree(a / "captures"))
    assert report["objects"] == len(ids[0][1])

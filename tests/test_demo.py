"""`grasplib demo` end to end (slow: builds, indexes and queries the whole paper17 dataset)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_writes_every_output(tmp_path, capsys):
    if not (REPO / "datasets" / "paper17" / "manifest.toml").is_file():
        pytest.skip("datasets/paper17 not found")
    from grasplib.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--top", "2"]) == 0
    printed = capsys.readouterr().out
    assert (out / "library").is_dir()
    assert (out / "analytics" / "heatmap_Ew.png").is_file()
    for name in ("mouthwash_whole", "spray_bottle_whole", "sander_part", "spray_bottle_part"):
        qdir = out / "queries" / name
        doc = json.loads((qdir / "candidates.json").read_text())
        assert (qdir / "candidates.csv").is_file() and (qdir / "poses.csv").is_file()
        for c in doc["candidates"]:
            pngs = list(qdir.glob(f"candidate_{c['rank']:02d}_*.png"))
            assert pngs and pngs[0].stat().st_size > 0
        if doc["candidates"]:
            assert (qdir / "candidates.glb").stat().st_size > 0
        else:
            assert doc["reason"]
        assert str(qdir) in printed

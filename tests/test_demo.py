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


def test_demo_finds_datasets_in_order(tmp_path, monkeypatch):
    from grasplib.cli.demo_cmd import DATASETS_ENV, datasets_dir
    from grasplib.errors import QueryError

    def make(d):
        (d / "paper17").mkdir(parents=True)
        (d / "paper17" / "manifest.toml").write_text("")
        return d

    explicit, env, cwd = make(tmp_path / "a"), make(tmp_path / "b"), tmp_path / "c"
    make(cwd / "datasets")
    monkeypatch.setenv(DATASETS_ENV, str(env))
    monkeypatch.chdir(cwd)
    assert datasets_dir(explicit) == explicit.resolve()
    assert datasets_dir() == env.resolve()
    monkeypatch.delenv(DATASETS_ENV)
    assert datasets_dir() == (cwd / "datasets").resolve()
    # an explicit folder without the dataset is an error naming it, not a silent fallback
    with pytest.raises(QueryError, match="--datasets"):
        datasets_dir(tmp_path / "nowhere")


def test_demo_error_lists_where_it_looked(tmp_path, monkeypatch):
    import grasplib.cli.demo_cmd as demo
    from grasplib.errors import QueryError

    monkeypatch.delenv(demo.DATASETS_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo, "dataset_candidates",
                        lambda explicit=None: [("./datasets", tmp_path / "datasets"),
                                               ("next to the package", tmp_path / "pkg" / "datasets")])
    with pytest.raises(QueryError) as e:
        demo.datasets_dir()
    msg = str(e.value)
    assert "./datasets" in msg and "next to the package" in msg and str(tmp_path / "pkg") in msg


@pytest.mark.slow
def test_wheel_ships_the_demo_dataset(tmp_path):
    """`grasplib demo` must work from an installed wheel: the build copies paper17 into the package."""
    import shutil
    import subprocess
    import sys
    import zipfile

    # build from a copy: setuptools builds in the source tree and would leave build/ in the checkout
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", "build", "*.egg-info", "__pycache__",
                                                            ".venv", "grasplib-demo"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                    "-w", str(tmp_path), str(src)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("grasplib-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {n.split("data/demo/paper17/", 1)[1] for n in names if "grasplib/data/demo/paper17/" in n}
    expected = {p.relative_to(REPO / "datasets" / "paper17").as_posix()
                for pattern in ("manifest.toml", "queries.toml", "captures/*.json", "meshes/*.obj")
                for p in (REPO / "datasets" / "paper17").glob(pattern)}
    assert shipped == expected

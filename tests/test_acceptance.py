"""Acceptance: the command line as a new user drives it (README's tour), and how it fails on bad input.

Each failure must be one line on stderr naming the file and the problem, a non-zero exit code, no traceback,
and an unchanged library. Uses the small box of tests/data/capture (no YCB scans needed).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from grasplib.cli import main

DATA = Path(__file__).parent / "data" / "capture"


def _state(root: Path) -> str:
    """Hash of every file of a library (names and bytes)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def box_mm(tmp_path_factory) -> Path:
    """The example box written as an STL in millimetres, as a user's CAD export would be."""
    mesh = trimesh.load(DATA / "box.obj", force="mesh")
    mesh.apply_scale(1000.0)
    path = tmp_path_factory.mktemp("meshes") / "box_mm.stl"
    mesh.export(path)
    return path


@pytest.fixture
def lib(tmp_path, capsys) -> Path:
    """A library holding the JSON example grasp (quick add), unindexed."""
    path = tmp_path / "lib"
    code, _, err = _run(capsys, "ingest", "--capture", DATA / "grasp.json", "--mesh", DATA / "box.obj",
                        "--units", "m", "--library", path, "--no-progress")
    assert code == 0, err
    return path


def test_mm_stl_quick_add_matches_the_metre_obj(tmp_path, capsys, box_mm):
    from grasplib.library import Library

    a, b = tmp_path / "a", tmp_path / "b"
    for path, mesh, units in ((a, DATA / "box.obj", "m"), (b, box_mm, "mm")):
        code, out, err = _run(capsys, "ingest", "--capture", DATA / "grasp.json", "--mesh", mesh, "--units",
                              units, "--library", path, "--no-progress")
        assert code == 0, err
    with Library.open(a).snapshot() as sa, Library.open(b).snapshot() as sb:
        (ga,), (gb,) = sa.grasps.values(), sb.grasps.values()
        (ob,) = sb.objects.values()
        assert ob.units == "mm"
        np.testing.assert_allclose(ob.vertices.max(axis=0) - ob.vertices.min(axis=0),
                                   np.ptp(next(iter(sa.objects.values())).vertices, axis=0), atol=1e-9)
        np.testing.assert_allclose(gb.wrist_pose, ga.wrist_pose, atol=1e-9)
        np.testing.assert_array_equal(gb.contact_sites, ga.contact_sites)


def test_mm_mesh_without_units_is_refused_with_the_option_to_use(tmp_path, capsys, lib, box_mm):
    before = _state(lib)
    code, _, err = _run(capsys, "ingest", "--capture", DATA / "grasp.json", "--mesh", box_mm,
                        "--library", lib, "--no-progress")
    line = _one_line_error(err)
    assert code != 0 and str(box_mm) in line and "--units mm" in line
    assert "<quick add>" not in line and "[[objects]]" not in line  # no manifest the user never wrote
    assert _state(lib) == before


def test_bvh_quick_add_without_mapping_names_the_option(tmp_path, capsys):
    code, _, err = _run(capsys, "ingest", "--capture", DATA / "mixamo_grasp.bvh", "--mesh", DATA / "box.obj",
                        "--units", "m", "--library", tmp_path / "new", "--no-progress")
    line = _one_line_error(err)
    assert code != 0 and "mixamo_grasp.bvh" in line and "--mapping" in line
    assert not (tmp_path / "new").exists()  # a library that did not exist is not created


def test_index_status_missing_fresh_stale_round_trip(tmp_path, capsys, lib):
    code, out, _ = _run(capsys, "index", "status", "--library", lib)
    assert code == 1 and "missing" in out and f"--library {lib}" in out  # a command the user can paste
    code, out, err = _run(capsys, "index", "build", "--library", lib, "--no-progress")
    assert code == 0, err
    code, out, _ = _run(capsys, "index", "status", "--library", lib, "--json")
    assert code == 0 and json.loads(out)["state"] == "fresh"
    code, _, err = _run(capsys, "ingest", "--capture", DATA / "grasp.csv", "--mesh", DATA / "box.obj",
                        "--units", "m", "--library", lib, "--no-progress")
    assert code == 0, err
    code, out, _ = _run(capsys, "index", "status", "--library", lib)
    assert code == 1 and "stale" in out and "1 grasp added" in out
    code, out, _ = _run(capsys, "info", "--library", lib, "--json")
    info = json.loads(out)
    assert info["grasps"] == 2 and info["index"]["state"] == "stale"


@pytest.mark.parametrize("command", [["info"], ["validate"], ["index", "status"], ["index", "build"]])
def test_library_path_that_is_a_file(tmp_path, capsys, command):
    f = tmp_path / "notalib"
    f.write_text("hello")
    code, _, err = _run(capsys, *command, "--library", f)
    line = _one_line_error(err)
    assert code != 0 and str(f) in line and "is a file" in line
    assert f.read_text() == "hello"


def test_out_that_is_a_file_fails_before_the_work(tmp_path, capsys, lib):
    out = tmp_path / "out"
    out.write_text("")
    code, _, err = _run(capsys, "analytics", "similarity", "--library", lib, "--out", out)
    line = _one_line_error(err)
    assert code != 0 and str(out) in line and "not a directory" in line


def test_keep_going_prints_one_line_per_refusal(tmp_path, capsys):
    m = tmp_path / "set.toml"
    m.write_text(f"""
[dataset]
name = "kg"
mesh_root = "{DATA}"
[[objects]]
name = "box"
file = "box.obj"
units = "m"
[[objects]]
name = "ghost"
file = "ghost.obj"
units = "m"
[[grasps]]
object = "box"
capture = "{DATA / 'grasp.json'}"
[[grasps]]
object = "ghost"
capture = "{DATA / 'grasp.json'}"
""")
    code, out, err = _run(capsys, "ingest", m, "--library", tmp_path / "lib", "--keep-going", "--no-progress",
                          "--allow-outside-paths")
    refused = [ln for ln in err.splitlines() if "refused" in ln]
    assert code == 1 and len(refused) == 2, err
    assert "ghost.obj" in refused[0] and "set.toml" in refused[0]


def test_damaged_segment_is_reported_not_a_traceback(tmp_path, capsys, lib):
    """NaN written into a segment's vertices (bit rot): index build refuses in one line; validate finds it."""
    (seg,) = sorted((lib / "segments").glob("seg-*.h5"))
    with h5py.File(seg, "r+") as f:
        v = f["objects/vertices"]
        v[0] = [np.nan, 0.0, 0.0]
    code, _, err = _run(capsys, "index", "build", "--library", lib, "--no-progress")
    line = _one_line_error(err)
    assert code != 0 and "damaged" in line and "grasplib validate" in line
    code, out, _ = _run(capsys, "validate", "--library", lib)
    assert code != 0 and seg.name in out


def test_analytics_of_an_empty_library_says_so(tmp_path, capsys):
    lib = tmp_path / "empty"
    assert _run(capsys, "init", "--library", lib)[0] == 0
    assert _run(capsys, "index", "build", "--library", lib, "--no-progress")[0] == 0
    code, _, err = _run(capsys, "analytics", "similarity", "--library", lib, "--out", tmp_path / "an")
    line = _one_line_error(err)
    assert code != 0 and "no grasps" in line and str(lib) in line
    assert not (tmp_path / "an").exists()


def test_csv_without_unit_header_takes_units_from_the_flags(tmp_path, capsys):
    from grasplib.library import Library

    bare = tmp_path / "bare.csv"
    bare.write_text("".join(ln for ln in (DATA / "grasp.csv").read_text().splitlines(keepends=True)
                            if not ln.startswith(("# angle_units", "# length_units"))))
    common = ("--mesh", DATA / "box.obj", "--units", "m", "--no-progress")
    code, _, err = _run(capsys, "ingest", "--capture", bare, "--library", tmp_path / "x", *common)
    assert code != 0 and "bare.csv" in _one_line_error(err)  # units are never guessed
    a, b = tmp_path / "a", tmp_path / "b"
    code, _, err = _run(capsys, "ingest", "--capture", DATA / "grasp.csv", "--library", a, *common)
    assert code == 0, err
    code, _, err = _run(capsys, "ingest", "--capture", bare, "--angle-units", "rad", "--length-units", "cm",
                        "--library", b, *common)
    assert code == 0, err
    with Library.open(a).snapshot() as sa, Library.open(b).snapshot() as sb:
        (ga,), (gb,) = sa.grasps.values(), sb.grasps.values()
        np.testing.assert_allclose(gb.wrist_pose, ga.wrist_pose, atol=1e-12)
        np.testing.assert_allclose(gb.joint_angles, ga.joint_angles, atol=1e-12)

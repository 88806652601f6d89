"""The bundled datasets: paper17 and ycb manifests ingest cleanly and validate; meshes are sane."""
from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER17 = REPO / "datasets" / "paper17"
YCB_DS = REPO / "datasets" / "ycb"


def _ingest():
    from ingest import ingest_manifest

    return ingest_manifest


def _validate(lib_path):
    from grasplib.cli import main

    return main(["validate", "--library", str(lib_path)])


def _shapes():
    spec = importlib.util.spec_from_file_location("paper17_shapes", PAPER17 / "shapes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_paper17_meshes_are_small_metric_and_z_up():
    from grasplib.mesh import load_mesh

    files = sorted((PAPER17 / "meshes").glob("*.obj"))
    assert len(files) == 20  # 17 database + 3 query objects
    assert sum(f.stat().st_size for f in files) < 5e6
    for f in files:
        mesh, report = load_mesh(f, units="m")
        assert 500 <= len(mesh.faces) <= 8000, f.name
        assert 0.03 < mesh.extents.max() < 0.35, f.name  # hand-held sizes, metres
        assert np.allclose(mesh.bounds.mean(axis=0), 0, atol=1e-3), f.name  # centred
    ball, _ = load_mesh(PAPER17 / "meshes" / "softball.obj", units="m")
    assert ball.extents == pytest.approx([0.097] * 3, abs=1e-3)
    jar, _ = load_mesh(PAPER17 / "meshes" / "coke_bottle.obj", units="m")
    assert jar.extents[2] > 2.5 * jar.extents[0]  # standing: its long axis is +z


def test_paper17_meshes_regenerate_identically(tmp_path):
    spec = importlib.util.spec_from_file_location("paper17_make", PAPER17 / "make_dataset.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.build_meshes(tmp_path)
    for name in ("mug", "drill", "light_bulb"):
        assert (tmp_path / f"{name}.obj").read_bytes() == (PAPER17 / "meshes" / f"{name}.obj").read_bytes()


def test_paper17_manifest_ingests_and_validates(tmp_path):
    ingest_manifest = _ingest()
    report = ingest_manifest(PAPER17 / "manifest.toml", tmp_path / "lib", progress=False)
    assert report.ok, report.entries
    from grasplib.library import Library

    snap = Library.open(tmp_path / "lib").snapshot()
    assert len(snap.grasps) >= 16 and len(snap.objects) >= 16
    for g in snap.grasps.values():
        assert g.provenance.capture_system == "grasplib-author"
        assert "authored" in g.provenance.labels
        assert len(g.contact_sites) >= 4
    regions = {o.name: set(o.regions) for o in snap.objects.values()}
    assert "handle" in regions["drill"] and "handle" in regions["milk_jar"]
    assert _validate(tmp_path / "lib") == 0


def test_plausibility_tables_agree_with_the_rule():
    for ds in (PAPER17, YCB_DS):
        path = ds / "plausibility.csv"
        if not path.is_file():
            pytest.skip(f"{path} not generated")
        rows = list(csv.DictReader(open(path, encoding="utf-8")))
        assert rows
        for r in rows:
            assert int(r["n_contacts"]) >= 4 and float(r["max_penetration_mm"]) <= 3.0, r
            assert r["plausible"] == "True"


def test_queries_file_lists_three_objects():
    from grasplib import _toml as tomllib

    doc = tomllib.loads((PAPER17 / "queries.toml").read_text())
    names = {q["name"] for q in doc["queries"]}
    assert names == {"mouthwash", "spray_bottle", "sander"}
    for q in doc["queries"]:
        assert (PAPER17 / q["file"]).is_file()


def test_ycb_manifest_ingests_with_mesh_root(tmp_path, ycb_dir):
    ingest_manifest = _ingest()
    report = ingest_manifest(YCB_DS / "manifest.toml", tmp_path / "lib", mesh_root=ycb_dir, progress=False)
    assert report.ok, report.entries
    from grasplib.library import Library

    snap = Library.open(tmp_path / "lib").snapshot()
    assert len(snap.objects) >= 15 and len(snap.grasps) >= 15
    masses = {o.name: o.mass for o in snap.objects.values()}
    assert masses["025_mug"] == pytest.approx(0.118)
    assert _validate(tmp_path / "lib") == 0

"""`grasplib evaluate`: outputs with their protocol, determinism, errors; the libraries' own authored grasps."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trimesh

from grasplib.cli import main

REPO = Path(__file__).resolve().parents[1]


def _grasp_file(tmp_path, hand, wrist) -> Path:
    from ingest.capture import write_capture_json

    q = hand.pose_from_dict({"thumb_cmc_add": 40.0}, degrees=True)
    return write_capture_json(tmp_path / "g.json", q[None], hand.dof_names, wrist[None], angle_units="rad")


def _palm_down(hand, depth, top=0.05):
    q = hand.pose_from_dict({"thumb_cmc_add": 40.0}, degrees=True)
    a, b, r = hand.capsules(q)
    ext = np.maximum(a[:, 2], b[:, 2]) + r
    zref = float(ext[hand.capsule_segment == hand.segment_index("palm")].max())
    W = np.eye(4)
    W[:3, :3] = np.diag([1.0, -1.0, -1.0])
    W[:3, 3] = [0.0, 0.08, top - depth + zref]
    return W, max(0.0, float(ext.max()) - zref + depth)


def test_grasp_file_outputs_protocol_and_is_deterministic(tmp_path, hand, capsys):
    mesh = trimesh.creation.box(extents=(0.5, 0.5, 0.1))
    mesh.export(tmp_path / "box.obj")
    W, expected = _palm_down(hand, 0.003)
    g = _grasp_file(tmp_path, hand, W)
    args = ["evaluate", "--grasp-file", str(g), "--mesh", str(tmp_path / "box.obj"), "--units", "m",
            "--no-physics"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "1 grasp(s), 0 valid" in out
    a = (tmp_path / "a" / "evaluation.csv").read_bytes()
    assert a == (tmp_path / "b" / "evaluation.csv").read_bytes()  # same numbers every run
    f = pd.read_parquet(tmp_path / "a" / "evaluation.parquet")
    assert f.loc[0, "max_penetration_mm"] == pytest.approx(expected * 1e3, abs=1e-3)
    assert f.loc[0, "failed"] == "penetration" and not f.loc[0, "valid"]
    assert f.loc[0, "intersection_volume_cm3"] > 0
    doc = json.loads((tmp_path / "a" / "evaluation.json").read_text())
    p = doc["protocol"]
    assert p["penetration"]["valid_max_mm"] == pytest.approx(2.0)
    assert p["force_closure"]["friction"] == 1.0 and p["force_closure"]["cone_edges"] == 8
    assert p["intersection_volume"]["pitch_mm"] == pytest.approx(1.0)
    assert "hold_test" not in p
    assert (tmp_path / "a" / "evaluation.png").stat().st_size > 1000


def test_errors_are_one_line(tmp_path, capsys):
    assert main(["evaluate", "--out", str(tmp_path)]) != 0
    assert main(["evaluate", str(tmp_path), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("grasplib evaluate: error:") for line in err)
    assert "candidates.json" in err[1]


def _build(tmp_path, manifests, mesh_root=None) -> Path:
    lib = tmp_path / "lib"
    assert main(["init", "--library", str(lib)]) == 0
    for m in manifests:
        extra = ["--mesh-root", str(mesh_root)] if m == "ycb" else []
        assert main(["ingest", str(REPO / "datasets" / m / "manifest.toml"), "--library", str(lib), *extra]) == 0
    return lib


@pytest.mark.slow
@pytest.mark.parametrize("dataset", ["paper17", "ycb"])
def test_authored_grasps_evaluate(tmp_path, dataset, request, monkeypatch):
    """`grasplib evaluate --library` on the bundled datasets' own (authored) grasps: they should all pass.

    paper17 (synthetic meshes) with the MuJoCo hold test; ycb (scans: their decompositions cost minutes on a
    cold cache) with the checks only."""
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path / "cache"))
    root = request.getfixturevalue("ycb_dir") if dataset == "ycb" else None
    physics = dataset == "paper17"
    if physics:
        pytest.importorskip("mujoco")
    lib = _build(tmp_path, [dataset], root)
    args = ["evaluate", "--library", str(lib), "--out", str(tmp_path / "ev")] + ([] if physics else ["--no-physics"])
    assert main(args) == 0
    f = pd.read_csv(tmp_path / "ev" / "evaluation.csv")
    doc = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert doc["summary"]["n_grasps"] == len(f) > 0
    assert ("hold_test" in doc["protocol"]) == physics
    bad = f.loc[~f["valid"], ["object", "label", "failed", "max_penetration_mm", "n_patches"]]
    assert bad.empty, f"authored grasps that fail evaluation:\n{bad.to_string()}"
    # and they are sound: shallow, in force closure with an opposing thumb
    assert (f["max_penetration_mm"] <= 2.0).all() and f["force_closure"].all() and f["thumb_opposes"].all()


@pytest.mark.slow
def test_evaluate_a_query_folder(tmp_path, ycb_dir, monkeypatch):
    """A query's --out folder evaluated: every returned candidate passes the query's own final check, and the
    evaluation measures it the same way (the same check, the same numbers)."""
    pytest.importorskip("mujoco")
    monkeypatch.setenv("GRASPLIB_CACHE", str(tmp_path / "cache"))
    lib = _build(tmp_path, ["paper17"])
    assert main(["index", "build", "--library", str(lib)]) == 0
    scan = ycb_dir / "025_mug" / "textured.obj"
    q = tmp_path / "q"
    assert main(["query", str(scan), "--units", "m", "--library", str(lib), "--mass", "0.118", "--top", "2",
                 "--no-render", "--out", str(q)]) == 0
    cands = json.loads((q / "candidates.json").read_text())["candidates"]
    assert main(["evaluate", str(q), "--library", str(lib), "--mesh", str(scan), "--units", "m", "--mass", "0.118",
                 "--out", str(tmp_path / "ev")]) == 0
    f = pd.read_csv(tmp_path / "ev" / "evaluation.csv")
    assert len(f) == len(cands) > 0
    assert f["checks_valid"].all()
    for c, (_, row) in zip(cands, f.iterrows()):
        assert row["max_penetration_mm"] == pytest.approx(c["max_penetration"] * 1e3, abs=1e-6)
    assert "hold_test" in json.loads((tmp_path / "ev" / "evaluation.json").read_text())["protocol"]

"""`--params FILE.toml` reaches the computation of every computing command; `--json` prints one strict JSON
document on stdout; the CLI's bad-input cases of issue 15 exit with their documented code and one line."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from grasplib.cli import build_parser, main
from grasplib.errors import EXIT_DATA, EXIT_USAGE

REPO = Path(__file__).resolve().parents[1]
CAPTURE = REPO / "datasets" / "paper17" / "captures" / "softball.json"
MESH = REPO / "datasets" / "paper17" / "meshes" / "softball.obj"


def _quick_add(lib, *extra):
    return ["ingest", "--capture", str(CAPTURE), "--mesh", str(MESH), "--units", "m", "--library", str(lib),
            "--no-progress", *extra]


def _toml(tmp_path, text, name="p.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def _json_out(capsys) -> dict:
    out = capsys.readouterr().out
    doc = json.loads(out)  # one document: json.loads refuses trailing text
    assert isinstance(doc, dict) and out.count("\n") == 1
    return doc


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _grasps(lib) -> list:
    from grasplib.library import Library

    snap = Library.open(lib).snapshot()
    return [snap.grasps[g] for g in snap.grasp_ids]


# ------------------------------------------------------------------ --params reaches the computation

def test_ingest_params_decide_the_contacts(tmp_path, capsys):
    assert main(_quick_add(tmp_path / "a", "--json")) == 0
    doc = _json_out(capsys)
    assert doc["ok"] and doc["counts"] == {"ingested": 3} and len(doc["entries"]) == 3
    wide = _toml(tmp_path, "contact_threshold = 0.008\n")
    assert main(_quick_add(tmp_path / "b", "--json", "--params", str(wide))) == 0
    _json_out(capsys)
    (a,), (b,) = _grasps(tmp_path / "a"), _grasps(tmp_path / "b")
    assert len(b.contact_sites) > len(a.contact_sites)  # 8 mm instead of 4 mm: more sites are contacts
    # a threshold no site meets: refused in one line that quotes the file's value
    tight = _toml(tmp_path, "contact_threshold = 1e-6\n", "t.toml")
    assert main(_quick_add(tmp_path / "c", "--params", str(tight))) == EXIT_DATA
    assert "within 0.001 mm" in _one_error_line(capsys)
    assert not (tmp_path / "c" / "manifest.json").exists()


def test_index_build_and_status_take_params_and_keep_the_stored_ones(tmp_path, capsys):
    lib = tmp_path / "lib"
    assert main(_quick_add(lib)) == 0
    capsys.readouterr()
    seeded = _toml(tmp_path, "index_seed = 3\n")
    assert main(["index", "build", "--library", str(lib), "--params", str(seeded), "--json"]) == 0
    assert _json_out(capsys)["n_poses"] == 1
    from grasplib.indexdata import stored_params
    from grasplib.library import Library

    assert stored_params(Library.open(lib).snapshot()).index_seed == 3
    # without --params: the index's own parameters (fresh); with the defaults it is stale
    assert main(["index", "status", "--library", str(lib), "--json"]) == 0
    assert _json_out(capsys)["state"] == "fresh"
    defaults = _toml(tmp_path, "", "d.toml")
    assert main(["index", "status", "--library", str(lib), "--json", "--params", str(defaults)]) == 1
    doc = _json_out(capsys)
    assert doc["state"] == "stale" and "index_seed 3 -> 0" in doc["reason"]
    # an update without --params keeps the tuning
    assert main(["index", "build", "--library", str(lib), "--force", "--no-progress"]) == 0
    capsys.readouterr()
    assert stored_params(Library.open(lib).snapshot()).index_seed == 3


def test_evaluate_params_set_the_validity_limits(tmp_path, hand, capsys):
    from tests.test_evaluate_cli import _grasp_file, _palm_down

    mesh = trimesh.creation.box(extents=(0.5, 0.5, 0.1))
    mesh.export(tmp_path / "box.obj")
    W, _ = _palm_down(hand, 0.003)  # 3 mm into the box: over the default 2 mm limit
    g = _grasp_file(tmp_path, hand, W)
    args = ["evaluate", "--grasp-file", str(g), "--mesh", str(tmp_path / "box.obj"), "--units", "m",
            "--no-physics", "--no-volume", "--no-png", "--json"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    a = _json_out(capsys)
    assert a["grasps"][0]["failed"] == "penetration" and a["summary"]["n_grasps"] == 1
    lax = _toml(tmp_path, "valid_penetration = 0.01\n")
    assert main(args + ["--out", str(tmp_path / "b"), "--params", str(lax)]) == 0
    b = _json_out(capsys)
    assert b["grasps"][0]["failed"] != "penetration"
    assert b["grasps"][0]["max_penetration_mm"] == pytest.approx(a["grasps"][0]["max_penetration_mm"])
    protocol = json.loads((tmp_path / "b" / "evaluation.json").read_text())["protocol"]
    assert protocol["penetration"]["valid_max_mm"] == pytest.approx(10.0)


@pytest.mark.slow
def test_author_params_decide_the_contacts(tmp_path, capsys):
    mesh = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3, radius=0.0485).export(mesh)
    args = ["author", "--mesh", str(mesh), "--units", "m", "--approach", "0,0,-1", "--finger", "0,1,0",
            "--posture", "power_sphere", "--date", "2026-01-01", "--json"]
    main(args + ["--out", str(tmp_path / "a.json")])
    a = _json_out(capsys)
    wide = _toml(tmp_path, "contact_threshold = 0.015\n")  # sites within 15 mm count as contacts
    main(args + ["--out", str(tmp_path / "b.json"), "--params", str(wide)])
    b = _json_out(capsys)
    assert set(b["contact_sites"]) > set(a["contact_sites"])
    assert set(a) >= {"out", "n_contacts", "contact_sites", "max_penetration_m", "valid", "fingers"}


@pytest.mark.parametrize("command", [
    ["ingest", "--capture", str(CAPTURE), "--mesh", str(MESH), "--units", "m"],
    ["index", "build"], ["index", "status"],
    ["author", "--mesh", str(MESH), "--units", "m", "--approach", "0,0,-1", "--finger", "0,1,0", "--out", "x.json"],
    ["evaluate", "--out", "eval"],
    ["query", str(MESH), "--out", "q"],
    ["analytics", "similarity", "--out", "an"],
])
def test_a_bad_params_file_is_one_line_and_changes_nothing(tmp_path, capsys, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    lib = tmp_path / "lib"
    assert main(["init", "--library", str(lib)]) == 0
    before = sorted((p.relative_to(lib), p.read_bytes()) for p in lib.rglob("*") if p.is_file())
    capsys.readouterr()
    bad = _toml(tmp_path, "alpha = 'wide'\n")
    args = command + ["--params", str(bad)]
    if command[0] != "author":
        args += ["--library", str(lib)]
    assert main(args) == EXIT_DATA
    line = _one_error_line(capsys)
    assert str(bad) in line and "alpha" in line
    assert sorted((p.relative_to(lib), p.read_bytes()) for p in lib.rglob("*") if p.is_file()) == before


# ------------------------------------------------------------------ --json


def test_query_json_is_one_strict_document(tmp_path, capsys, monkeypatch):
    from grasplib.cli import query_cmd
    from grasplib.query.results import QueryResult

    class FakeCandidate:  # the fields the summary reads; Q unbounded and a NaN epsilon must come out as null
        rank, grasp_id, object_name, source_region = 1, "ab" * 8, "softball", "whole"
        Q, Q_unbounded, Q_rank, max_penetration = float("inf"), True, 1000.0, np.float64(0.001)
        check = {"n_patches": np.int64(3), "epsilon": float("nan")}
        retrieval_rank, cluster_size = 2, 5

    res = QueryResult(candidates=[FakeCandidate()], dropped=[], poses=[],
                      meta={"mesh": "x.obj", "region": "whole", "task": "hold", "n_library_poses": 17,
                            "timings": {"total": 1.5}, "stages": {"dropped": {"check": {"thumb": 2}}}})
    doc = query_cmd.summary_doc(res, {"json": Path("out/candidates.json"), "png": [Path("a.png")]}, {"k": "text"})
    text = json.dumps(__import__("grasplib.cli._json", fromlist=["jsonable"]).jsonable(doc), allow_nan=False)
    back = json.loads(text)
    assert back["candidates"][0]["Q"] is None and back["candidates"][0]["Q_unbounded"] is True
    assert back["candidates"][0]["epsilon"] is None and back["candidates"][0]["n_patches"] == 3
    assert back["files"] == {"json": "out/candidates.json", "png": ["a.png"]}
    assert back["dropped_by_stage"] == {"check": {"thumb": 2}} and back["explain"] == {"k": "text"}


@pytest.mark.slow
def test_query_json_end_to_end(lib17, tmp_path, capsys):
    lib = lib17.path
    assert main(["index", "build", "--library", str(lib), "--no-progress"]) == 0
    capsys.readouterr()
    mesh = REPO / "datasets" / "paper17" / "meshes" / "mug.obj"
    assert main(["query", str(mesh), "--units", "m", "--library", str(lib), "--top", "2", "--no-render",
                 "--out", str(tmp_path / "q"), "--json", "--explain", "mug"]) == 0
    doc = _json_out(capsys)
    assert doc["mesh"] == str(mesh) and len(doc["candidates"]) <= 2 and "mug" in doc["explain"]
    assert Path(doc["files"]["json"]).is_file()


#: Commands that report and so take --json (a new reporting command must be added here, with --json).
REPORTING = {"ingest", "index", "query", "evaluate", "author", "analytics", "info", "validate", "hand info",
             "repair", "compact", "export", "hand retarget"}
#: Commands that print one status line (init, migrate), write a picture or a file where they are told
#: (hand render / import / export), or only group sub-commands (hand); demo prints a tour of its outputs.
NOT_REPORTING = {"demo", "init", "migrate", "hand", "hand render", "hand import", "hand export"}


def _subcommands():
    import argparse

    def walk(parser, prefix):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    full = f"{prefix} {name}".strip()
                    yield full, sub
                    yield from walk(sub, full)

    return dict(walk(build_parser(), ""))


def test_every_reporting_command_has_json():
    subs = _subcommands()
    assert set(subs) == REPORTING | NOT_REPORTING, "classify the new command in REPORTING or NOT_REPORTING"
    missing = [n for n in REPORTING if "--json" not in subs[n]._option_string_actions]
    assert missing == []


# ------------------------------------------------------------------ issue 15's bad-input cases

@pytest.mark.parametrize("args, words", [
    (["hand", "render", "--views", "nope", "--out", "h.png"], "unknown view"),
    (["query", "m.obj", "--library", "L", "--out", "o", "--seed", "-1"], "--seed"),
    (["query", "m.obj", "--library", "L", "--out", "o", "--top", "0"], "--top"),
    (["query", "m.obj", "--library", "L", "--out", "o", "--top", "-1"], "--top"),
    (["query", "m.obj", "--library", "L", "--out", "o", "--mass", "nan"], "--mass"),
    (["query", "m.obj", "--library", "L", "--out", "o", "--workers", "-2"], "--workers"),
    (["demo", "--top", "0"], "--top"),
    (["evaluate", "--out", "o", "--top", "0"], "--top"),
    (["evaluate", "--out", "o", "--mass", "-1"], "--mass"),
    (["analytics", "similarity", "--library", "L", "--out", "o", "--seed", "-1"], "--seed"),
    (["hand", "retarget", "--library", "L", "--to", "myohand", "--seed", "-1"], "--seed"),
    (["index", "build", "--library", "L", "--workers", "0"], "--workers"),
    (["author", "--mesh", "m.obj", "--approach", "nan,0,0", "--finger", "0,1,0", "--out", "x.json"], "--approach"),
    (["author", "--mesh", "m.obj", "--approach", "1,0", "--finger", "0,1,0", "--out", "x.json"], "--approach"),
    (["ingest", "--library", "L", "--time", "inf"], "--time"),
    (["info"], "--library"),
    (["frobnicate"], "invalid choice"),
])
def test_usage_errors_are_one_line_exit_2(tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    assert main(args) == EXIT_USAGE
    line = _one_error_line(capsys)
    assert words in line, line
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_housekeeping_and_export_json(tmp_path, capsys):
    lib = tmp_path / "lib"
    assert main(_quick_add(lib)) == 0
    capsys.readouterr()
    assert main(["compact", "--library", str(lib), "--json"]) == 0
    doc = _json_out(capsys)
    assert doc["segments_after"] == 1 and doc["grasps_dropped"] == 0 and doc["library"] == str(lib)
    assert main(["repair", "--library", str(lib), "--json"]) == 0
    assert _json_out(capsys) == {"library": str(lib), "repaired": []}
    assert main(["export", "--library", str(lib), "--parquet", str(tmp_path / "pq"), "--quality-task", "none",
                 "--json"]) == 0
    doc = _json_out(capsys)
    assert doc["grasps"] == 1 and doc["hands"] == 1 and all(Path(f).is_file() for f in doc["files"])


def test_info_validate_hand_json_are_strict_objects(tmp_path, capsys):
    lib = tmp_path / "lib"
    assert main(_quick_add(lib)) == 0
    capsys.readouterr()
    assert main(["validate", "--library", str(lib), "--json"]) == 0
    assert _json_out(capsys) == {"library": str(lib), "ok": True, "problems": []}
    assert main(["info", "--library", str(lib), "--json"]) == 0
    assert _json_out(capsys)["grasps"] == 1
    assert main(["hand", "info", "--json"]) == 0
    assert _json_out(capsys)["n_dof"] == 21


def test_progress_bars_only_on_a_terminal(monkeypatch):
    import io

    from grasplib.progress import bar_disabled

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stderr", io.StringIO())  # redirected to a file or pipe: no bar, no \r noise
    assert bar_disabled(True) and bar_disabled(False)
    monkeypatch.setattr("sys.stderr", Tty())
    assert not bar_disabled(True) and bar_disabled(False)


def test_hand_retarget_json(tmp_path, capsys, hand):
    lib = tmp_path / "lib"
    assert main(_quick_add(lib)) == 0
    capsys.readouterr()
    d = dict(hand.definition, name="copy")  # the same kinematics under another name: another hand record
    (tmp_path / "copy.json").write_text(json.dumps(d))
    assert main(["hand", "retarget", "--library", str(lib), "--to", str(tmp_path / "copy.json"), "--seed", "0",
                 "--json"]) == 0
    doc = _json_out(capsys)
    assert doc["hand"] == "copy" and doc["added"] == 1 and len(doc["grasps"]) == 1
    (g,) = [x for x in _grasps(lib) if x.hand_id != doc["hand_id"]]
    row = doc["grasps"][0]
    assert row["contacts"] == len(g.contact_sites) and row["dropped"] == "" and 0 <= row["rms_mm"] < 20

"""The bad-input corpus (tests/data/bad): every entry is refused with one clear message naming the file
and the problem, and the library is left byte-for-byte unchanged."""
from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from test_ingest_util import HAND, posed_scene

from grasplib.cli import main

BAD = Path(__file__).parent / "data" / "bad"

#: manifest case -> words the single error message must contain (the file at fault first)
CASES = {
    "truncated_bvh": ["truncated.bvh", "truncated"],
    "bvh_channel_count": ["bad_channel_count.bvh", "line 25", "11 values", "12 channels"],
    "bvh_non_numeric": ["non_numeric.bvh", "line 25", "non-numeric", "twenty"],
    "bvh_unknown_keyword": ["unknown_keyword.bvh", "line 12", "unknown keyword", "OFFSETT"],
    "unmapped_joint": ["simple_map.toml", "unmapped_joint.bvh", "without a mapping", "RightHandIndexTwo"],
    "bvh_no_mapping": ["m_bvh_no_mapping.toml", "needs a mapping"],
    "nan_angle": ["nan_angle.json", "index_pip_flex", "NaN"],
    "inf_angle": ["inf_angle.json", "ring_dip_flex", "infinite"],
    "beyond_limits": ["limits.json", "index_pip_flex", "170.0 deg", "limits"],
    "unknown_dof": ["unknown_dof.json", "index_mcp_abd", "did you mean 'index_mcp_add'"],
    "no_angle_units": ["no_angle_units.json", "angle_units"],
    "not_json": ["not_json.json", "not valid JSON"],
    "missing_capture": ["no_such_capture.json", "not found"],
    "mesh_mm_no_units": ["box_mm.obj", "millimetres"],
    "mesh_empty": ["empty.obj", "no triangle|is empty"],
    "mesh_nan": ["nan_vertex.obj", "NaN"],
    "mesh_missing": ["no_such_mesh.obj", "not found"],
    "mesh_bad_units": ["m_mesh_bad_units.toml", "units", "meters"],
    "few_contacts": ["far.json", "only 0 contact", "at least 3"],
    "collinear_triangle": ["straight.json", "degenerate", "index_middle_2"],
    "triangle_not_contact": ["zero.json", "thumb_distal_2", "not one of the grasp's contacts"],
    "unknown_site": ["zero.json", "index_tip", "did you mean"],
    "region_no_face": ["scene.obj", "nowhere", "selects no face"],
    "region_unknown": ["m_region_unknown.toml", "no region 'handel'", "did you mean 'handle'"],
    "typo_key": ["m_typo_key.toml", "unknown key 'captur'", "[[grasps]] entry 1", "did you mean 'capture'"],
    "bad_toml": ["m_bad_toml.toml", "not valid TOML", "line"],
    "unknown_format": ["m_unknown_format.toml", "unknown capture format 'fbx'"],
    "frame_out_of_range": ["zero.json", "frame 5", "out of range", "1 frame"],
    "unknown_object": ["m_unknown_object.toml", "unknown object 'bx'", "did you mean 'box'"],
    "negative_mass": ["m_negative_mass.toml", "mass"],
    "bad_quaternion": ["m_bad_quaternion.toml", "quaternion", "not unit length"],
    "near_contacts_outside_grasp": ["m_near_contacts_outside_grasp.toml", "near_contacts"],
}


def _generate(root: Path) -> None:
    """The corpus's generated part: grasps that touch by construction (they depend on the hand model)."""
    from ingest import write_capture_json

    gen = root / "gen"
    gen.mkdir(exist_ok=True)
    q, box, wrist = posed_scene()
    box.export(gen / "scene.obj")
    write_capture_json(gen / "scene.json", q, HAND.dof_names, wrist)
    q, box, wrist = posed_scene(HAND.zero_pose, touch=("index_proximal_2", "index_distal_2", "middle_distal_2"))
    box.export(gen / "straight.obj")
    write_capture_json(gen / "straight.json", q, HAND.dof_names, wrist)


def _digest(root: Path) -> dict:
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """A copy of the corpus with its generated files, and a library holding the good manifest's grasp."""
    root = tmp_path_factory.mktemp("bad")
    shutil.copytree(BAD, root / "bad")
    _generate(root / "bad")
    lib = root / "lib"
    assert main(["ingest", str(root / "bad" / "m_good.toml"), "--library", str(lib), "--no-progress"]) == 0
    return root


def test_corpus_is_complete():
    on_disk = {p.stem[2:] for p in BAD.glob("m_*.toml")} - {"good"}
    assert on_disk == set(CASES)
    assert len(CASES) >= 20
    small = [p for p in BAD.iterdir() if p.is_file()]
    assert all(p.stat().st_size < 4000 for p in small), "keep the corpus files tiny"


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_refused_cleanly(case, corpus, tmp_path, capsys):
    lib = tmp_path / "lib"
    shutil.copytree(corpus / "lib", lib)
    before = _digest(lib)
    manifest = corpus / "bad" / f"m_{case}.toml"
    rc = main(["ingest", str(manifest), "--library", str(lib), "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for word in CASES[case]:  # "a|b": either
        assert any(w in lines[0] for w in word.split("|")), f"{word!r} not in: {lines[0]}"
    assert _digest(lib) == before


@pytest.mark.parametrize("case", ["truncated_bvh", "mesh_mm_no_units", "typo_key"])
def test_bad_input_creates_no_library(case, corpus, tmp_path, capsys):
    lib = tmp_path / "new_lib"
    rc = main(["ingest", str(corpus / "bad" / f"m_{case}.toml"), "--library", str(lib), "--no-progress"])
    assert rc != 0 and not lib.exists()


def test_keep_going_writes_good_entries_and_lists_bad(corpus, tmp_path, capsys):
    """Good + bad entries in one manifest: with --keep-going the good one is written, the bad one listed."""
    bad = corpus / "bad"
    text = (bad / "m_good.toml").read_text() + (bad / "m_nan_angle.toml").read_text().replace(
        "# bad-input corpus: nan angle\n", "")
    (bad / "m_mixed.toml").write_text(text)
    lib = tmp_path / "lib"
    rc = main(["ingest", str(bad / "m_mixed.toml"), "--library", str(lib), "--no-progress", "--keep-going"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert "nan_angle.json" in err and "refused" in out and "ingested" in out
    from grasplib.library import Library

    with Library.open(lib).snapshot() as snap:
        assert len(snap.grasp_ids) == 1

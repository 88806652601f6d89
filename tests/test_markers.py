"""Marker captures (Qualisys TSV, C3D): readers, marker sets, calibration, fitting, grasp detection.

Everything here is synthetic (a known hand posed over a known trajectory, its markers written as a TSV);
the real pillow recording is in tests/test_markers_pillow.py.
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_ingest_util import HAND, TIPS, posed_scene

from grasplib.cli import main
from grasplib.errors import CaptureError
from grasplib.params import DEFAULT
from ingest.markers import (
    MarkerData,
    PointFitter,
    calibrate,
    calibration_frames,
    read_c3d,
    read_markerset,
    read_qualisys_tsv,
    scaled_hand,
    write_c3d,
)
from ingest.markers.fit import so3_exp, so3_left_jacobian
from ingest.markers.readers import write_qualisys_tsv

REPO = Path(__file__).resolve().parents[1]
MARKERSET = REPO / "datasets" / "qualisys_pillow" / "markers.toml"
SCALE = 1.05


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def synthetic_capture(tmp: Path, scale=SCALE, noise=0.0003, seed=0):
    """A subject's hand (the model x ``scale``, palm markers placed 6 mm / 4 deg off the marker set's guess)
    approaches a box, holds it still for 0.6 s, and leaves; markers written as a Qualisys TSV (world = box
    frame). Returns (tsv, mesh path, true markers, grasp frames range, q, wrist)."""
    rng = np.random.default_rng(seed)
    ms = read_markerset(MARKERSET, HAND)
    q_grasp, box, wrist = posed_scene()
    box = box.copy()
    box.apply_scale(scale)
    wrist = wrist.copy()
    wrist[:3, 3] *= scale
    mesh = tmp / "box.stl"
    box.export(mesh)
    # the truth: palm markers moved rigidly from the marker set's guess
    G = so3_exp(np.radians([3.0, -2.0, 2.0]))
    true = [replace(m, offset=G @ m.offset + np.array([0.004, -0.003, 0.003])) if m.segment == "palm" else m
            for m in ms.hand]
    fit = PointFitter(HAND, true, DEFAULT, scale=1.0)
    rate = 100.0
    n_in, n_hold, n_out = 100, 60, 80
    F = n_in + n_hold + n_out
    a = np.concatenate([np.linspace(0, 1, n_in), np.ones(n_hold), np.linspace(1, 0, n_out)])
    away = wrist[:3, :3] @ np.array([0.0, 0.0, -1.0])  # back of the hand: away from the palm
    poses = np.repeat(wrist[None], F, 0)
    poses[:, :3, 3] += (1 - a)[:, None] * 0.15 * away
    Q = a[:, None] * q_grasp[None]
    P = scale * fit.hand_points(Q)  # (F, M, 3) hand frame
    P = np.einsum("fij,fmj->fmi", poses[:, :3, :3], P) + poses[:, None, :3, 3]
    P += rng.normal(0, noise, P.shape)
    P[::7, ms.hand_names.index("thumb_tip")] = np.nan  # a marker the cameras lose now and then
    ignored = rng.normal(0, 0.01, (F, len(ms.ignore), 3)) + 1.0
    names = ms.hand_names + ms.ignore
    data = MarkerData(path="", names=names, times=np.arange(F) / rate,
                      positions=np.concatenate([P, ignored], 1), rate=rate, date="2026-12-16")
    tsv = write_qualisys_tsv(tmp / "capture.tsv", data)
    # a marker set without the object (the box is the world: its pose is the manifest's, identity)
    text = MARKERSET.read_text()
    text = text[:text.index("[object]")] + text[text.index("[ignore]"):]
    (tmp / "markers.toml").write_text(text)
    return tsv, mesh, true, (n_in, n_in + n_hold), q_grasp, wrist


def _manifest(tmp: Path, tsv: Path, mesh: Path, fmt="qualisys", extra="") -> Path:
    m = tmp / "m.toml"
    m.write_text(f"""[dataset]
name = "synthetic"
mesh_root = "."

[[objects]]
name = "box"
file = "{mesh.name}"
units = "m"

[[grasps]]
name = "box_grasp"
object = "box"
capture = "{tsv.name}"
format = "{fmt}"
markerset = "markers.toml"
{extra}
""")
    return m


def _relabel_units(src, dst, label):
    """Copy a C3D with its POINT:UNITS set to ``label`` (in a child process: ezc3d cannot write once faiss,
    also SWIG-wrapped, is loaded -- see ingest.markers.readers.write_c3d)."""
    code = ("import sys, ezc3d; c = ezc3d.c3d(sys.argv[1]); c['parameters']['POINT']['UNITS']['value'] = "
            "[sys.argv[3]]; c.write(sys.argv[2])")
    subprocess.run([sys.executable, "-c", code, str(src), str(dst), label], check=True)


# ----------------------------------------------------------------------------------------------- readers
def test_tsv_reader_units_missing_and_header(tmp_path):
    tsv, *_ = synthetic_capture(tmp_path)
    d = read_qualisys_tsv(tsv)
    assert d.rate == 100.0 and d.capture_system == "qualisys" and d.date == "2026-12-16"
    assert d.positions.shape == (240, 18, 3)
    thumb = d.names.index("thumb_tip")
    assert np.isnan(d.positions[::7, thumb]).all() and np.isfinite(d.positions[1::7, thumb]).all()
    # millimetres on disk, metres in memory
    line = tsv.read_text().splitlines()[12].split("\t")
    assert float(line[2]) / 1000 == pytest.approx(d.positions[0, 0, 0], abs=1e-9)


def test_tsv_reader_refuses_a_short_row(tmp_path):
    tsv, *_ = synthetic_capture(tmp_path)
    lines = tsv.read_text().splitlines()
    lines[20] = "\t".join(lines[20].split("\t")[:30] + ["abc"])
    bad = tmp_path / "bad.tsv"
    bad.write_text("\n".join(lines))
    with pytest.raises(CaptureError, match="line 21: non-numeric value 'abc'"):
        read_qualisys_tsv(bad)
    (tmp_path / "nohead.tsv").write_text("1\t2\t3\n")
    with pytest.raises(CaptureError, match="not a Qualisys TSV export"):
        read_qualisys_tsv(tmp_path / "nohead.tsv")


def test_c3d_round_trip_and_units(tmp_path):
    tsv, *_ = synthetic_capture(tmp_path)
    d = read_qualisys_tsv(tsv)
    for units in ("mm", "m"):
        c = read_c3d(write_c3d(tmp_path / f"x_{units}.c3d", d, units=units))
        assert c.names == d.names and c.rate == d.rate
        assert np.array_equal(np.isnan(c.positions), np.isnan(d.positions))
        assert np.nanmax(np.abs(c.positions - d.positions)) < 1e-6  # float32 storage
    _relabel_units(tmp_path / "x_mm.c3d", tmp_path / "inches.c3d", "in")
    with pytest.raises(CaptureError, match="inches.c3d: POINT:UNITS is 'in'"):
        read_c3d(tmp_path / "inches.c3d")


# ----------------------------------------------------------------------------------------------- marker sets
def test_markerset_is_strict(tmp_path):
    base = MARKERSET.read_text()
    cases = {
        "segment = \"index_distal\"": ("segment = \"index_distl\"", "no segment 'index_distl'"),
        "[markers.hand_top]\nsegment = \"palm\"": ("[markers.hand_top]\nsegment = \"index_proximal\"",
                                                   "at least 3 markers on the 'palm'"),
        "offset = [0.0, 0.011, -0.0136]": ("offset = [0.0, 11, -13.6]", "offsets are in metres"),
        "calibrate = true": ("calibrat = true", "did you mean 'calibrate'"),
    }
    for old, (new, msg) in cases.items():
        p = tmp_path / "ms.toml"
        p.write_text(base.replace(old, new, 1))
        with pytest.raises(CaptureError, match=msg):
            read_markerset(p, HAND)
    ms = read_markerset(MARKERSET, HAND)
    with pytest.raises(CaptureError, match="extra_marker are in the file but not in marker set"):
        ms.check_against(list(ms.used) + list(ms.ignore) + ["extra_marker"], "x.tsv")
    with pytest.raises(CaptureError, match="hand_top .* are not in the file"):
        ms.check_against([n for n in ms.used if n != "hand_top"], "x.tsv")


# ----------------------------------------------------------------------------------------------- solver
def test_left_jacobian_matches_finite_differences():
    w = np.array([0.4, -0.9, 0.3])
    v = np.array([0.1, 0.2, -0.05])
    num = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-7
        num[:, k] = (so3_exp(w + e) @ v - so3_exp(w - e) @ v) / 2e-7
    from grasplib.geometry import skew

    J = -skew(so3_exp(w) @ v) @ so3_left_jacobian(w)
    assert np.allclose(J, num, atol=1e-7)


def test_fit_recovers_a_known_pose(rng):
    """Exact markers of a posed hand: the fit puts every marker back within 1 mm."""
    ms = read_markerset(MARKERSET, HAND)
    fit = PointFitter(HAND, ms.hand, DEFAULT, scale=1.1)
    lo, hi = HAND.limits.T
    for _ in range(3):
        q = lo + (hi - lo) * rng.uniform(0.1, 0.6, HAND.n_dof)
        R = so3_exp(rng.normal(size=3))
        y = 1.1 * fit.hand_points(q) @ R.T + rng.normal(size=3)
        seen = np.ones(len(ms.hand), bool)
        R1, t1, q1, resid, ok, _ = fit.start_frame(y, seen)
        assert resid.max() < 1e-3, resid  # exact but for the weak posture prior
        assert np.all(q1 >= lo - 1e-12) and np.all(q1 <= hi + 1e-12)


@pytest.mark.slow
def test_calibration_recovers_scale_and_palm_markers(tmp_path):
    tsv, mesh, true, _, _, _ = synthetic_capture(tmp_path)
    ms = read_markerset(tmp_path / "markers.toml", HAND)
    d = read_qualisys_tsv(tsv)
    Y = d.positions[:, [d.names.index(n) for n in ms.hand_names]]
    seen = np.isfinite(Y[..., 0])
    cal = calibrate(PointFitter(HAND, ms.hand, DEFAULT, rate=d.rate), Y, seen, calibration_frames(seen, 12))
    assert cal.scale == pytest.approx(SCALE, abs=0.01)
    for m, t in zip(cal.markers, true):
        if m.segment == "palm":
            assert np.linalg.norm(m.offset - t.offset) < 0.004  # 6 mm / 4 deg off before calibration
    assert np.all(cal.rms < 0.002)


def test_scaled_hand_is_the_model_times_the_scale():
    h = scaled_hand(HAND, 1.2)
    q = np.full(HAND.n_dof, 0.2)
    assert np.allclose(h.sites(q)[0], 1.2 * HAND.sites(q)[0], atol=1e-12)
    assert h.name == "default_x1.200" and scaled_hand(HAND, 1.0) is HAND


# ----------------------------------------------------------------------------------------------- ingest
@pytest.mark.slow
def test_synthetic_capture_ingests_its_grasp(tmp_path):
    """Approach, hold, release: one grasp record from the still, touching part, with the subject's hand."""
    tsv, mesh, _, (a, b), q_true, wrist_true = synthetic_capture(tmp_path)
    lib = tmp_path / "lib"
    assert main(["ingest", str(_manifest(tmp_path, tsv, mesh)), "--library", str(lib), "--no-progress"]) == 0
    from grasplib.library import Library, validate_library

    assert not validate_library(lib)
    with Library.open(lib).snapshot() as snap:
        assert len(snap.grasp_ids) == 1
        g = snap.grasps[snap.grasp_ids[0]]
        hand = snap.hands[g.hand_id]
        assert hand.name.startswith("default_x1.0")
        assert a <= g.provenance.frame < b
        names = [hand.definition["sites"][i]["name"] for i in g.contact_sites]
        assert set(TIPS) <= set(names)  # posed_scene's touching sites
        res = {lab.split()[2]: float(lab.split()[3]) for lab in g.provenance.labels
               if lab.startswith("marker residual")}
        assert len(res) >= 12 and max(res.values()) < 3.0  # mm; 0.3 mm noise
        # the fitted hand is the true one: its contact sites within 5 mm (the wrist joint centre, which no marker
        # shows, within 1 cm)
        from grasplib.hand import HandModel

        fitted = HandModel.from_definition(hand.definition).sites(g.joint_angles, g.wrist_pose)[0]
        true = scaled_hand(HAND, SCALE).sites(q_true, wrist_true)[0]
        assert np.linalg.norm(fitted - true, axis=1).max() < 0.005
        assert np.linalg.norm(g.wrist_pose[:3, 3] - wrist_true[:3, 3]) < 0.01


@pytest.mark.slow
def test_hand_marker_missing_in_every_frame_is_refused(tmp_path, capsys):
    tsv, mesh, *_ = synthetic_capture(tmp_path)
    d = read_qualisys_tsv(tsv)
    P = d.positions.copy()
    P[:, d.names.index("ring_tip")] = np.nan
    bad = write_qualisys_tsv(tmp_path / "lost.tsv", replace(d, positions=P))
    lib = tmp_path / "lib"
    assert main(["ingest", str(_manifest(tmp_path, tsv, mesh)), "--library", str(lib), "--no-progress"]) == 0
    before = _digest(lib)
    capsys.readouterr()
    rc = main(["ingest", str(_manifest(tmp_path, bad, mesh)), "--library", str(lib), "--no-progress"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc != 0 and len(err) == 1
    assert "lost.tsv" in err[0] and "ring_tip" in err[0] and "missing in every one of the 240 frames" in err[0]
    assert _digest(lib) == before


def test_c3d_with_wrong_units_is_refused(tmp_path, capsys):
    """A C3D that says metres but holds millimetres: the hand would be 1000x the model: one line, no library."""
    tsv, mesh, *_ = synthetic_capture(tmp_path)
    d = read_qualisys_tsv(tsv)
    write_c3d(tmp_path / "mm_as_m.c3d", replace(d, positions=d.positions * 1000), units="m")
    lib = tmp_path / "lib"
    shutil.rmtree(lib, ignore_errors=True)
    rc = main(["ingest", str(_manifest(tmp_path, tmp_path / "mm_as_m.c3d", mesh, fmt="c3d")), "--library",
               str(lib), "--no-progress"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc != 0 and len(err) == 1 and "mm_as_m.c3d" in err[0] and "length units" in err[0], err
    assert not lib.exists()
    # a C3D in inches: refused by name of its POINT:UNITS, through the quick add
    _relabel_units(write_c3d(tmp_path / "x.c3d", d), tmp_path / "inches.c3d", "in")
    rc = main(["ingest", "--capture", str(tmp_path / "inches.c3d"), "--markerset", str(tmp_path / "markers.toml"),
               "--mesh", str(mesh), "--units", "m", "--library", str(lib), "--no-progress"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc != 0 and len(err) == 1 and "inches.c3d: POINT:UNITS is 'in'" in err[0], err
    assert not lib.exists()


def test_grasp_detection_needs_still_near_and_long_enough():
    from ingest.markers import detect_grasps

    rate = 100.0
    sd = np.full((300, 5), 0.1)
    sd[20:80, :3] = 0.01  # near for 0.6 s ...
    sd[50:53] = np.nan  # ... a fingertip lost for 30 ms: still one grasp
    sd[60, :3] = 0.0  # the firmest frame
    sd[150:160, :3] = 0.0  # 0.1 s: too short
    sd[200:280, :3] = 0.0  # near but moving
    speed = np.zeros(300)
    speed[200:280] = 0.3
    eps = detect_grasps(sd, speed, rate, DEFAULT)
    assert [(e.start, e.stop, e.frame) for e in eps] == [(20, 80, 60)]
    assert detect_grasps(sd, np.full(300, 0.3), rate, DEFAULT) == []

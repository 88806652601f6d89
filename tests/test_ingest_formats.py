"""Capture JSON/CSV readers and writers, manifests, contacts, and the pipeline's library behaviour."""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_ingest_util import CURL, HAND, pose, posed_scene

from grasplib.errors import CaptureError, ManifestError
from grasplib.params import DEFAULT
from ingest import (
    choose_triangle,
    ingest_capture,
    ingest_manifest,
    manifest_from_dict,
    read_capture_csv,
    read_capture_json,
    write_capture_csv,
    write_capture_json,
)
from ingest.contacts import Contacts


def _frames(rng, n=4):
    from grasplib.geometry import random_rigid

    q = HAND.clip(rng.normal(0.3, 0.3, (n, HAND.n_dof)))
    return q, random_rigid(rng, n, scale=0.5), random_rigid(rng, n, scale=0.5)


@pytest.mark.parametrize("angle_units, length_units", [("deg", "mm"), ("rad", "m"), ("deg", "cm")])
@pytest.mark.parametrize("fmt", ["json", "csv"])
def test_capture_round_trip(tmp_path, rng, fmt, angle_units, length_units):
    q, W, O = _frames(rng)
    t = np.arange(4) * 0.1
    kw = dict(times=t, object=O, angle_units=angle_units, length_units=length_units, subject="s1",
              date="2026-01-02")
    if fmt == "json":
        path = write_capture_json(tmp_path / "c.json", q, HAND.dof_names, W, **kw)
        cap = read_capture_json(path)
    else:
        path = write_capture_csv(tmp_path / "c.csv", q, HAND.dof_names, W, **kw)
        cap = read_capture_csv(path)
    assert cap.n_frames == 4 and cap.subject == "s1" and cap.date == "2026-01-02"
    for f in range(4):
        np.testing.assert_allclose(cap.joint_vector(HAND.dof_names, f), q[f], atol=1e-12)
    np.testing.assert_allclose(cap.wrist, W, atol=1e-12)
    np.testing.assert_allclose(cap.object, O, atol=1e-12)
    np.testing.assert_allclose(cap.times, t)


def test_frame_selection(tmp_path, rng):
    q, W, _ = _frames(rng)
    cap = read_capture_json(write_capture_json(tmp_path / "c.json", q, HAND.dof_names, W,
                                               times=[0.0, 0.5, 1.0, 1.5]))
    assert cap.frame_index() == 3 and cap.frame_index(frame=-4) == 0 and cap.frame_index(frame=1) == 1
    assert cap.frame_index(time=0.6) == 1 and cap.frame_index(time=1.7) == 3
    for kw in ({"frame": 4}, {"frame": -5}, {"time": 2.0}, {"time": -0.5}):
        with pytest.raises(CaptureError, match="out of range"):
            cap.frame_index(**kw)


def test_csv_units_required_and_manifest_override(tmp_path, rng):
    q, W, _ = _frames(rng, 1)
    path = write_capture_csv(tmp_path / "c.csv", q, HAND.dof_names, W, angle_units="deg")
    text = "\n".join(ln for ln in path.read_text().splitlines() if "angle_units" not in ln)
    path.write_text(text)
    with pytest.raises(CaptureError, match="angle_units"):
        read_capture_csv(path)
    cap = read_capture_csv(path, angle_units="deg")
    np.testing.assert_allclose(cap.joint_vector(HAND.dof_names, 0), q[0], atol=1e-12)
    with pytest.raises(CaptureError, match="unit"):
        read_capture_csv(path, angle_units="degrees")


def test_json_strict_keys(tmp_path, rng):
    import json

    q, W, _ = _frames(rng, 1)
    path = write_capture_json(tmp_path / "c.json", q, HAND.dof_names, W)
    doc = json.loads(path.read_text())
    doc["frames"][0]["wirst"] = doc["frames"][0].pop("wrist")
    path.write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match="'wirst'.*did you mean 'wrist'"):
        read_capture_json(path)


def test_triangle_is_largest_area():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 0], [3, 3, 0.0]])
    c = Contacts(np.arange(5, dtype=np.int32), tuple("abcde"), pts, np.tile([0, 0, 1.0], (5, 1)), np.zeros(5))
    tri = choose_triangle(c)
    a, b, cc = pts[tri]
    best = max(np.linalg.norm(np.cross(pts[j] - pts[i], pts[k] - pts[i]))
               for i in range(5) for j in range(i + 1, 5) for k in range(j + 1, 5))
    assert np.linalg.norm(np.cross(b - a, cc - a)) == pytest.approx(best)
    line = Contacts(np.arange(3, dtype=np.int32), tuple("abc"), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]),
                    np.tile([0, 0, 1.0], (3, 1)), np.zeros(3))
    with pytest.raises(CaptureError, match="degenerate"):
        choose_triangle(line)


def _scene(tmp_path, q=None):
    q, box, wrist = posed_scene(q)
    box.export(tmp_path / "box.obj")
    write_capture_json(tmp_path / "c.json", q, HAND.dof_names, wrist)
    return q, wrist


def test_auto_contacts_match_brute_force(tmp_path):
    import trimesh

    from grasplib.library import Library
    from grasplib.proximity import SurfaceQuery

    q, wrist = _scene(tmp_path)
    rep = ingest_capture(tmp_path / "c.json", tmp_path / "box.obj", tmp_path / "lib", units="m", mass=0.2)
    assert rep.ok and rep.count("ingested") == 3
    mesh = trimesh.load(tmp_path / "box.obj")
    P, _ = HAND.sites(q, wrist)
    sd = SurfaceQuery(mesh).signed_distance(P)
    want = np.flatnonzero(sd <= DEFAULT.contact_threshold)
    with Library.open(tmp_path / "lib").snapshot() as snap:
        (g,) = snap.grasps.values()
        np.testing.assert_array_equal(g.contact_sites, want)
        # box normals are axis-aligned and point away from the box centre
        n = g.contact_normals
        assert np.all(np.isclose(np.abs(n).max(1), 1.0))
        assert np.all(np.einsum("ij,ij->i", n, g.contact_points) > 0)


def test_dry_run_writes_nothing_and_rerun_adds_nothing(tmp_path):
    _scene(tmp_path)
    rep = ingest_capture(tmp_path / "c.json", tmp_path / "box.obj", tmp_path / "lib", units="m", dry_run=True)
    assert not (tmp_path / "lib").exists() and set(rep.entries.status) == {"would ingest"}
    ingest_capture(tmp_path / "c.json", tmp_path / "box.obj", tmp_path / "lib", units="m")
    rep = ingest_capture(tmp_path / "c.json", tmp_path / "box.obj", tmp_path / "lib", units="m")
    assert set(rep.entries.status) == {"present"}


def test_manual_contacts_and_object_pose_from_manifest(tmp_path):
    from grasplib.geometry import random_rigid
    from grasplib.library import Library

    q, wrist = _scene(tmp_path)
    T_obj = random_rigid(np.random.default_rng(3), scale=0.3)
    write_capture_json(tmp_path / "w.json", q, HAND.dof_names, T_obj @ wrist)  # wrist in the world frame
    from grasplib.geometry import pose_parts

    p, quat = pose_parts(T_obj)
    (tmp_path / "m.toml").write_text(f"""
[[objects]]
name = "box"
file = "box.obj"
units = "m"
pose = {{ position = {p.tolist()}, quaternion = {quat.tolist()} }}
[[grasps]]
name = "manual"
object = "box"
capture = "w.json"
contacts = ["index_distal_2", "middle_distal_2", "ring_distal_2"]
triangle = ["index_distal_2", "middle_distal_2", "ring_distal_2"]
subject = "alice"
""")
    rep = ingest_manifest(tmp_path / "m.toml", tmp_path / "lib", progress=False)
    assert rep.ok
    with Library.open(tmp_path / "lib").snapshot() as snap:
        (g,) = snap.grasps.values()
        np.testing.assert_allclose(g.wrist_pose, wrist, atol=1e-9)
        assert [HAND.site_names[i] for i in g.contact_sites] == ["index_distal_2", "middle_distal_2",
                                                                 "ring_distal_2"]
        assert g.provenance.subject == "alice" and g.provenance.source_file == "w.json"


def test_limits_tolerance_clips_small_excess(tmp_path):
    q = pose(CURL)
    q[HAND.dof_names.index("index_pip_flex")] = HAND.limits[HAND.dof_names.index("index_pip_flex"), 1] + \
        math.radians(5)
    from ingest import check_limits

    q2, notes = check_limits(q, HAND, math.radians(10), "x.json")
    assert q2[HAND.dof_names.index("index_pip_flex")] == HAND.limits[HAND.dof_names.index("index_pip_flex"), 1]
    assert notes and "index_pip_flex" in notes[0]
    with pytest.raises(CaptureError, match="index_pip_flex"):
        check_limits(q, HAND, math.radians(2), "x.json")


@pytest.mark.parametrize("doc, words", [
    ({"objects": [{"name": "a", "file": "a.obj", "unit": "m"}]}, ["'unit'", "did you mean 'units'", "[[objects]]"]),
    ({"dataset": {"mesh-root": "x"}}, ["'mesh-root'", "did you mean 'mesh_root'"]),
    ({"objects": [{"name": "a", "file": "a.obj"}], "grasps": [{"object": "a", "capture": "c.json", "frame": 1,
                                                              "time": 0.5}]}, ["frame or time"]),
    ({"objects": [{"name": "a", "file": "a.obj"}], "grasps": [{"object": "a", "capture": "c.xyz"}]},
     ["cannot tell the capture format"]),
    ({"objects": [{"name": "a", "file": "a.obj"}], "grasps": [{"object": "a", "capture": "c.json",
                                                              "mapping": "m.toml"}]}, ["BVH captures only"]),
    ({"objects": [{"name": "a", "file": "a.obj"}, {"name": "a", "file": "b.obj"}]}, ["defined twice"]),
    ({"objects": [{"name": "a", "file": "a.obj"}], "grasps": [
        {"object": "a", "capture": "c.json", "region": {"name": "g", "near_contacts": {"radius": 0.01}}},
        {"object": "a", "capture": "d.json", "region": {"name": "g", "near_contacts": {"radius": 0.01}}}]},
     ["inline region name 'g'"]),
])
def test_manifest_errors(doc, words):
    with pytest.raises(ManifestError) as ei:
        manifest_from_dict(doc, "data/set.toml")
    msg = str(ei.value)
    assert msg.startswith("data/set.toml")
    for w in words:
        assert w in msg, msg


def test_committed_examples_agree_across_formats(tmp_path):
    """tests/data/capture: the same grasp as JSON (mm, deg, object track), CSV (cm, rad) and a Mixamo-like
    BVH (Y-up, cm, ZXY, wrist offset, prop track) ingests to the same angles and wrist pose."""
    from pathlib import Path

    from grasplib.library import Library, validate_library

    manifest = Path(__file__).parent / "data" / "capture" / "manifest.toml"
    rep = ingest_manifest(manifest, tmp_path / "lib", progress=False)
    assert rep.ok and rep.count("ingested") == 6
    with Library.open(tmp_path / "lib").snapshot() as snap:
        gs = list(snap.grasps.values())
        assert len(gs) == 3
        for g in gs[1:]:
            np.testing.assert_allclose(g.joint_angles, gs[0].joint_angles, atol=1e-6)
            np.testing.assert_allclose(g.wrist_pose, gs[0].wrist_pose, atol=1e-6)
            np.testing.assert_array_equal(g.contact_sites, gs[0].contact_sites)
        (o,) = snap.objects.values()
        assert set(o.regions) == {"front", "grip"}
    assert validate_library(tmp_path / "lib") == []

"""A real YCB scan (seams, not watertight, metres) ingests with a hand posed on it."""
from __future__ import annotations

import csv

import numpy as np
import pytest
from test_ingest_util import CURL, HAND, pose

from grasplib.cli import main


def _place_hand(mesh, q, approach=np.array([1.0, 0.0, 0.0]), n_touch=5, gap=0.001):
    """Wrist pose (object frame) with the palm facing the object from ``approach`` and ``n_touch`` sites
    within ``gap`` of the surface."""
    from grasplib.proximity import SurfaceQuery

    sq = SurfaceQuery(mesh)
    c = mesh.bounds.mean(0)
    s = sq.closest((c + approach)[None])[0][0]  # the surface point facing the approach direction
    R = np.stack([np.cross([0.0, 1.0, 0.0], -approach), [0.0, 1.0, 0.0], -approach], 1)  # x, y, z columns
    W = np.eye(4)
    W[:3, :3] = R
    palm = HAND.site_index("palm_central_distal")
    for it in range(6):
        P, _ = HAND.sites(q, W)
        if it == 0:
            W[:3, 3] += s + approach * 0.02 - P[palm]
            continue
        sd = np.sort(sq.signed_distance(P))
        W[:3, 3] -= approach * (sd[n_touch - 1] - gap)
    return W


@pytest.mark.parametrize("name", ["006_mustard_bottle", "025_mug"])
def test_ycb_scan_ingests(ycb_dir, tmp_path, name, capsys):
    from grasplib.library import Library, validate_library
    from grasplib.mesh import load_mesh
    from ingest import write_capture_json

    path = ycb_dir / name / "textured.obj"
    mass = {r["id"]: float(r["mass_kg"]) for r in csv.DictReader(open(ycb_dir / "objects.csv"))}[name]
    mesh, report = load_mesh(path, units="m")
    q = pose(CURL)
    W = _place_hand(mesh, q)
    write_capture_json(tmp_path / "grasp.json", q, HAND.dof_names, W, subject="test")
    (tmp_path / "m.toml").write_text(f"""
[dataset]
name = "ycb-test"
mesh_root = "{ycb_dir}"

[[objects]]
name = "{name}"
file = "{name}/textured.obj"
units = "m"
mass = {mass}

[[grasps]]
object = "{name}"
capture = "grasp.json"
region = {{ name = "grip", near_contacts = {{ radius = 0.03 }} }}
labels = ["power"]
""")
    lib = tmp_path / "lib"
    assert main(["ingest", str(tmp_path / "m.toml"), "--library", str(lib), "--no-progress",
                 "--allow-outside-paths"]) == 0  # the scans live in ../shared
    with Library.open(lib).snapshot() as snap:
        (g,) = snap.grasps.values()
        (o,) = snap.objects.values()
        assert len(g.contact_sites) >= 3
        np.testing.assert_allclose(g.joint_angles, q, atol=1e-9)
        np.testing.assert_allclose(g.wrist_pose, W, atol=1e-6)
        assert o.mass == pytest.approx(mass) and "grip" in o.regions and g.region == "grip"
        assert len(o.faces) == len(mesh.faces)
        # stored points are on the scan, normals point out of it, toward the hand
        from grasplib.proximity import SurfaceQuery

        sd = SurfaceQuery(mesh).signed_distance(g.contact_points)
        assert np.abs(sd).max() < 1e-9
        P, _ = HAND.sites(g.joint_angles, g.wrist_pose)
        site_sd, closest, _, _ = SurfaceQuery(mesh).signed_distance(P[g.contact_sites], return_closest=True)
        assert np.all(site_sd <= 0.004 + 1e-9)  # within the threshold, or inside
        np.testing.assert_allclose(closest, g.contact_points, atol=1e-12)
    assert validate_library(lib) == []
    # idempotent: a second run adds nothing and leaves the library as it was
    before = sorted((p.name, p.stat().st_size) for p in lib.rglob("*") if p.is_file())
    assert main(["ingest", str(tmp_path / "m.toml"), "--library", str(lib), "--no-progress",
                 "--allow-outside-paths"]) == 0  # the scans live in ../shared
    assert "present" in capsys.readouterr().out
    assert sorted((p.name, p.stat().st_size) for p in lib.rglob("*") if p.is_file()) == before

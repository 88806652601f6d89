"""Rendering: PNG and GLB files are written and hold what was asked; the geometry helpers are exact."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.geometry import pose_matrix
from grasplib.render import capsule_polygons, export_glb, export_grasp_glb, hand_mesh, render_grasp_png, simplify_mesh


def _seg_dist(p, a, b):
    ab = b - a
    s = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def test_capsule_polygons_on_surface(rng):
    a = rng.normal(size=(3, 3))
    b = a + rng.normal(size=(3, 3))
    r = np.array([0.1, 0.2, 0.3])
    quads, nrm = capsule_polygons(a, b, r, n_around=10, n_cap=3, n_len=2)
    per = len(quads) // 3
    for c in range(3):
        corners = quads[c * per:(c + 1) * per].reshape(-1, 3)
        np.testing.assert_allclose(_seg_dist(corners, a[c], b[c]), r[c], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-12)
    centres = quads.mean(axis=1)
    owner = np.repeat(np.arange(3), per)
    outward = np.einsum("ij,ij->i", nrm, centres - (a[owner] + b[owner]) / 2)
    assert np.all(outward > 0)


def test_simplify_mesh_reduces_and_stays_inside():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces
    v, f = simplify_mesh(m.vertices, m.faces, max_faces=2000)
    assert 100 < len(f) <= 2000
    assert f.max() < len(v)
    assert np.all(np.linalg.norm(v, axis=1) <= 0.05 + 1e-12)
    assert np.all(np.linalg.norm(v, axis=1) > 0.04)
    v2, f2 = simplify_mesh(m.vertices, m.faces, max_faces=10**6)
    assert len(f2) == len(m.faces)


def test_render_png(hand, tmp_path):
    import matplotlib.image as mpimg
    import trimesh

    q = hand.pose_from_dict({"index_mcp_flex": 40, "middle_mcp_flex": 40, "thumb_cmc_add": -40}, degrees=True)
    wrist = pose_matrix([0.0, -0.1, 0.05])
    box = trimesh.creation.box(extents=[0.06, 0.06, 0.06])
    out = render_grasp_png(tmp_path / "g.png", hand, q, wrist, mesh=box,
                           contacts=["index_distal_2", "thumb_distal_2"], title="test", views=("front", "side"))
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[1] > 1.5 * img.shape[0]  # two views side by side
    # skin colour is present (the hand was drawn)
    rgb = img[..., :3]
    skin = (rgb[..., 0] > 0.6) & (rgb[..., 0] - rgb[..., 2] > 0.15)
    assert skin.mean() > 0.01
    with pytest.raises(ValueError, match="view"):
        render_grasp_png(tmp_path / "x.png", hand, q, views=("nope",))


def test_glb_round_trip(hand, tmp_path):
    import trimesh

    q = hand.zero_pose
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    cands = [(q, pose_matrix([0.1, 0, 0]), (0.2, 0.8, 0.2, 1.0)), (q, pose_matrix([0.2, 0, 0]), (0.2, 0.2, 0.8, 1.0))]
    path = export_grasp_glb(tmp_path / "g.glb", hand, q, None, mesh=box, contacts=["index_distal_2"],
                            candidates=cands)
    scene = trimesh.load(path)
    names = set(scene.geometry)
    assert {"object", "hand_0", "hand_1", "hand_2", "contacts"} <= names
    h1 = scene.geometry["hand_1"]
    # candidate 1 is the zero-pose hand shifted by 10 cm in x
    np.testing.assert_allclose(h1.bounds, scene.geometry["hand_0"].bounds + [0.1, 0, 0], atol=1e-6)
    p = export_glb(tmp_path / "o.glb", [("box", (box.vertices, box.faces), (1, 0, 0, 1))])
    assert p.stat().st_size > 100


def test_hand_mesh_matches_capsules(hand, rng):
    lo, hi = hand.limits.T
    q = lo + (hi - lo) * rng.random(21)
    m = hand_mesh(hand, q)
    a, b, r = hand.capsules(q)
    d = np.min([np.abs(_seg_dist(m.vertices, a[c], b[c]) - r[c]) for c in range(len(r))], axis=0)
    np.testing.assert_allclose(d, 0, atol=1e-9)  # every vertex lies on some capsule's surface


def test_cli_hand(tmp_path, capsys):
    from grasplib.cli import main

    assert main(["hand", "info"]) == 0
    out = capsys.readouterr().out
    assert "thumb_cmc_flex" in out and "index_FDP" in out and "palm_central_distal" in out
    png = tmp_path / "h.png"
    glb = tmp_path / "h.glb"
    assert main(["hand", "render", "--pose", '{"index_mcp_flex": 60}', "--out", str(png), "--glb", str(glb),
                 "--contacts", "index_distal_2", "--views", "top"]) == 0
    assert png.stat().st_size > 1000 and glb.stat().st_size > 1000
    assert main(["hand", "render", "--pose", "[1, 2]", "--out", str(png)]) != 0
    assert main(["hand", "render", "--out", str(png), "--contacts", "nosuch"]) != 0


def test_cli_unknown_view_is_a_usage_error(tmp_path, capsys):
    from grasplib.cli import main

    code = main(["hand", "render", "--views", "front,nope", "--out", str(tmp_path / "h.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "nope" in err[0] and "Traceback" not in "\n".join(err)
    assert not (tmp_path / "h.png").exists()

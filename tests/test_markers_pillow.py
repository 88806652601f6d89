"""The real Qualisys recording (../shared/captures/qualisys_pillow): one command -> grasp records on the
pillow; the same recording converted to C3D gives the same records. Skipped when the recording is absent."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import SHARED

from grasplib.cli import main
from grasplib.params import DEFAULT

PILLOW = SHARED / "captures" / "qualisys_pillow"
REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO / "datasets" / "qualisys_pillow" / "manifest.toml"
MARKERSET = REPO / "datasets" / "qualisys_pillow" / "markers.toml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pillow_dir() -> Path:
    if not (PILLOW / "recording.tsv").is_file():
        pytest.skip(f"the Qualisys pillow recording is not at {PILLOW} (set GRASPLIB_SHARED to the folder "
                    "holding captures/qualisys_pillow)")
    return PILLOW


@pytest.fixture(scope="module")
def pillow_lib(pillow_dir, tmp_path_factory):
    lib = tmp_path_factory.mktemp("pillow") / "lib"
    if MANIFEST.parent.joinpath(MANIFEST.read_text().split('mesh_root = "')[1].split('"')[0]).resolve() \
            != pillow_dir.resolve():  # the manifest points at ../shared from the repository
        args = ["ingest", "--capture", str(pillow_dir / "recording.tsv"), "--markerset", str(MARKERSET),
                "--mesh", str(pillow_dir / "pillow_small.stl"), "--units", "m"]
    else:
        # the manifest points outside its folder (at ../shared), which the path policy allows only when asked
        args = ["ingest", str(MANIFEST), "--allow-outside-paths"]
    assert main(args + ["--library", str(lib), "--no-progress"]) == 0
    return lib


def _grasps(lib):
    from grasplib.library import Library

    with Library.open(lib).snapshot() as snap:
        out = []
        for gid in snap.grasp_ids:
            g = snap.grasps[gid]
            out.append((g, snap.hands[g.hand_id].definition, snap.objects[g.object_id]))
        return sorted(out, key=lambda x: x[0].provenance.frame)


def test_pillow_yields_grasps_on_the_pillow(pillow_lib, tmp_path):
    from grasplib.hand import HandModel
    from grasplib.library import validate_library
    from grasplib.proximity import SurfaceQuery
    from grasplib.render import render_grasp_png

    assert not validate_library(pillow_lib)
    grasps = _grasps(pillow_lib)
    assert len(grasps) >= 1
    for g, hdef, obj in grasps:
        hand = HandModel.from_definition(hdef)
        labels = g.provenance.labels
        res = [lab for lab in labels if lab.startswith("marker residual")]
        assert len(res) + sum(lab.startswith("marker missing") for lab in labels) == 13  # every hand marker
        assert any(lab.startswith("hand scale") for lab in labels)
        # contacts on the pillow: the posed contact sites are within the contact threshold of its surface
        sq = SurfaceQuery(trimesh.Trimesh(obj.vertices, obj.faces, process=False))
        pos, _ = hand.sites(g.joint_angles, g.wrist_pose)
        sd = sq.signed_distance(pos[g.contact_sites])
        assert np.all(sd <= DEFAULT.contact_threshold + 1e-9)
        assert np.all(sd >= -DEFAULT.soft_max_depth)
        assert np.allclose(sq.signed_distance(g.contact_points), 0, atol=1e-6)
    g, hdef, obj = grasps[0]
    png = render_grasp_png(tmp_path / "pillow.png", HandModel.from_definition(hdef), g.joint_angles, g.wrist_pose,
                           mesh=obj, contacts=g.contact_sites, title=f"frame {g.provenance.frame}")
    assert png.stat().st_size > 10_000


def test_c3d_conversion_ingests_to_the_same_records(pillow_dir, pillow_lib, tmp_path):
    from ingest.markers import read_qualisys_tsv, write_c3d

    c3d = write_c3d(tmp_path / "recording.c3d", read_qualisys_tsv(pillow_dir / "recording.tsv"))
    lib = tmp_path / "lib_c3d"
    assert main(["ingest", "--capture", str(c3d), "--markerset", str(MARKERSET), "--mesh",
                 str(pillow_dir / "pillow_small.stl"), "--units", "m", "--library", str(lib),
                 "--no-progress"]) == 0
    a, b = _grasps(pillow_lib), _grasps(lib)
    assert [x[0].provenance.frame for x in a] == [x[0].provenance.frame for x in b]
    for (ga, ha, _), (gb, hb, _) in zip(a, b):
        assert ha == hb  # the same subject's hand (its scale is rounded to 1e-3)
        assert np.array_equal(ga.contact_sites, gb.contact_sites)
        assert np.allclose(ga.joint_angles, gb.joint_angles, atol=1e-6)
        assert np.allclose(ga.wrist_pose, gb.wrist_pose, atol=1e-6)
        assert np.allclose(ga.contact_points, gb.contact_points, atol=1e-6)

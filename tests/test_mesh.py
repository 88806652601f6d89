"""Mesh loading, cleaning, units, centre of mass, and region selectors."""
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from grasplib.errors import MeshError, RecordError
from grasplib.mesh import centre_of_mass, clean_mesh, load_mesh, mesh_from_arrays, mesh_from_record, surface_area
from grasplib.records import ObjectRecord
from grasplib.regions import parse_selector_string, select_region


def _box(extents=(0.1, 0.06, 0.04)):
    return trimesh.creation.box(extents=extents)


def test_load_formats_and_mm_refused(tmp_path):
    box = _box()
    for ext in ("obj", "stl", "ply", "off", "glb"):
        p = tmp_path / f"b.{ext}"
        box.export(p)
        m, rep = load_mesh(p)
        assert rep.units == "m" and rep.watertight
        assert np.isclose(m.area, box.area) and np.isclose(m.volume, box.volume)
        assert any("assumed metres" in w for w in rep.warnings)
    big = _box((100.0, 60.0, 40.0))  # the same box in millimetres
    p = tmp_path / "mm.stl"
    big.export(p)
    with pytest.raises(MeshError, match='units="mm"') as ei:
        load_mesh(p)
    assert "mm.stl" in str(ei.value)
    m, rep = load_mesh(p, units="mm")
    assert rep.units == "mm"
    assert np.allclose(m.extents, [0.1, 0.06, 0.04])
    m, rep = load_mesh(p, units="cm")
    assert np.allclose(m.extents, [1.0, 0.6, 0.4])


def test_glb_scene_node_transforms(tmp_path):
    a = _box((0.02, 0.02, 0.02))
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a", transform=trimesh.transformations.translation_matrix([0.1, 0, 0]))
    scene.add_geometry(a, node_name="b", transform=trimesh.transformations.translation_matrix([-0.1, 0, 0]))
    p = tmp_path / "s.glb"
    scene.export(p)
    m, rep = load_mesh(p)
    assert len(m.faces) == 24
    assert np.allclose(m.bounds, [[-0.11, -0.01, -0.01], [0.11, 0.01, 0.01]])


def test_seam_merge_and_degenerate_counts():
    box = _box()
    v = box.vertices[box.faces].reshape(-1, 3)  # every face has its own three vertices (all seams)
    f = np.arange(len(v)).reshape(-1, 3)
    f = np.vstack([f, [[0, 0, 1]], [[0, 1, 2]]])  # one repeated-vertex face, one duplicate face
    # a zero-area sliver: three collinear new vertices
    v = np.vstack([v, [[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]])
    n = len(v)
    f = np.vstack([f, [[n - 3, n - 2, n - 1]]])
    m, rep = clean_mesh(v, f)
    assert rep.n_merged == 36 - 8 + 0  # 36 corners -> 8 box corners (sliver vertices merged separately)
    assert rep.n_degenerate == 2
    assert rep.n_duplicate == 1
    assert rep.n_unreferenced == 3
    assert len(m.vertices) == 8 and len(m.faces) == 12
    assert rep.watertight


def test_refusals(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "nope.obj")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"this is not a ply file\x00\x01")
    with pytest.raises(MeshError) as ei:
        load_mesh(bad)
    assert "bad.ply" in str(ei.value)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="NaN"):
        load_mesh(nan, units="mm")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(MeshError) as ei:
        load_mesh(empty)
    assert "empty.obj" in str(ei.value)
    with pytest.raises(MeshError, match="units"):
        load_mesh(tmp_path / "x.obj", units="inch")
    with pytest.raises(MeshError, match="empty"):
        clean_mesh(np.zeros((0, 3)), np.zeros((0, 3), int))


def test_open_mesh_warned_and_inside_out_flipped():
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=24)
    walls = cyl.faces[np.abs(cyl.face_normals[:, 2]) < 0.5]
    m, rep = clean_mesh(cyl.vertices, walls)
    assert not rep.watertight and any("watertight" in w for w in rep.warnings)
    box = _box()
    m, rep = clean_mesh(box.vertices, box.faces[:, ::-1])
    assert m.volume > 0 and any("flipped" in w for w in rep.warnings)


def test_missing_mtl_ycb(ycb_dir):
    p = ycb_dir / "002_master_chef_can" / "textured.obj"
    m, rep = load_mesh(p)
    assert rep.units == "m" and rep.watertight  # closed: no vertex is left split at a texture seam
    assert 0.05 < m.extents.max() < 0.5
    assert len(m.faces) > 1000
    com = centre_of_mass(m)
    assert np.all((com > m.bounds[0]) & (com < m.bounds[1]))


FORMATS = ("obj", "ply", "stl", "glb")


def _write_formats(mesh, tmp_path, stem):
    """The same vertices and faces written by trimesh as OBJ, PLY, STL and GLB (paths by format)."""
    out = {}
    for ext in FORMATS:
        out[ext] = tmp_path / f"{stem}.{ext}"
        mesh.export(out[ext])
    return out


def test_scan_loads_to_the_same_arrays_from_every_format(ycb_dir, tmp_path):
    """A scan as OBJ (decimal text), PLY, STL and GLB (float32; STL also splits every vertex per face) loads
    to bit-identical vertices and the same faces: the canonical form the query sees does not know the file."""
    from grasplib.query.shape import canonical_mesh

    src = ycb_dir / "024_bowl" / "textured.obj"  # seams, degenerate and duplicate faces
    raw = trimesh.load(src, process=False, skip_materials=True)
    ref, rep = load_mesh(src, "m")
    assert rep.n_merged > 0 and rep.n_degenerate > 0
    ref_c = canonical_mesh(ref)[0]
    for ext, path in _write_formats(raw, tmp_path, "bowl").items():
        m, r = load_mesh(path, "m")
        np.testing.assert_array_equal(m.vertices, ref.vertices, err_msg=ext)
        assert sorted(map(tuple, np.sort(m.faces, axis=1))) == sorted(map(tuple, np.sort(ref.faces, axis=1))), ext
        c = canonical_mesh(m)[0]
        np.testing.assert_array_equal(c.faces, ref_c.faces, err_msg=ext)
    # the rounding is float32 in the file's units: a float32 file is unchanged, a float64 value moves < 1e-8 m
    d, _ = cKDTree(np.asarray(raw.vertices, np.float64)).query(ref.vertices)
    assert d.max() < 1e-8
    assert np.array_equal(ref.vertices, ref.vertices.astype(np.float32).astype(np.float64))


def test_float32_canonical_form_on_a_box_in_mm(tmp_path):
    """Off-grid float64 coordinates in millimetres: every format (OBJ with enough digits) loads to the same
    metres, rounded in the file's units."""
    box = _box((91.23456789, 57.6543219, 33.3333333))
    box.apply_transform(trimesh.transformations.translation_matrix([1.23456789, -2.3456789, 0.987654321]))
    loads = {}
    for ext, path in _write_formats(box, tmp_path, "mmbox").items():
        m, _ = load_mesh(path, "mm")
        loads[ext] = m
    for ext, m in loads.items():
        np.testing.assert_array_equal(m.vertices, loads["ply"].vertices, err_msg=ext)
    np.testing.assert_allclose(loads["obj"].vertices, np.unique(box.vertices, axis=0) * 1e-3, atol=1e-8)


def test_centre_of_mass():
    box = _box()
    T = trimesh.transformations.translation_matrix([0.1, 0.2, 0.3])
    box.apply_transform(T)
    assert np.allclose(centre_of_mass(box), [0.1, 0.2, 0.3])
    # a solid cone's centroid is at h/4 above the base; its surface centroid is not
    cone = trimesh.creation.cone(radius=0.05, height=0.12, sections=128)
    assert np.isclose(centre_of_mass(cone)[2], 0.03, atol=1e-4)
    # open (no base): area centroid of the lateral surface is at h/3
    open_cone = mesh_from_arrays(cone.vertices, cone.faces[cone.face_normals[:, 2] > -0.99])
    assert np.isclose(centre_of_mass(open_cone)[2], 0.04, atol=1e-3)


def test_mesh_from_record_cached_and_area():
    box = _box()
    rec = ObjectRecord(name="box", vertices=np.asarray(box.vertices, float), faces=np.asarray(box.faces))
    m1 = mesh_from_record(rec)
    assert mesh_from_record(rec) is m1
    assert np.isclose(surface_area(m1), box.area)
    mask = np.zeros(len(box.faces), bool)
    mask[:2] = True
    assert np.isclose(surface_area(m1, mask), box.area_faces[:2].sum())
    with pytest.raises(MeshError):
        mesh_from_arrays(np.zeros((3, 3)), np.array([[0, 1, 5]]))


# --- regions ---------------------------------------------------------------------------------------

def test_region_selectors_on_box():
    box = _box((0.1, 0.1, 0.1))  # centred, faces at +-0.05
    c = box.triangles_center
    top = c[:, 2] > 0.049
    m = select_region(box, {"halfspace": {"point": [0, 0, 0.04], "normal": [0, 0, 1]}})
    assert np.array_equal(m, top) and m.sum() == 2
    m = select_region(box, {"box": {"min": [-1, -1, 0.04], "max": [1, 1, 1]}})
    assert np.array_equal(m, top)
    m = select_region(box, {"sphere": {"center": [0.05, 0, 0], "radius": 0.04}})
    assert np.array_equal(m, np.linalg.norm(c - [0.05, 0, 0], axis=1) <= 0.04) and m.sum() == 2
    m = select_region(box, {"faces": [0, 3]})
    assert np.flatnonzero(m).tolist() == [0, 3]
    m = select_region(box, {"near_contacts": {"radius": 0.03}}, contacts=np.array([[0, 0, 0.06]]))
    assert np.array_equal(m, np.linalg.norm(c - [0, 0, 0.06], axis=1) <= 0.03)


@pytest.mark.parametrize("sel", [
    {"sphere": {"center": [1, 1, 1], "radius": 0.01}},             # selects nothing
    {"cube": {"size": 1}},                                         # unknown kind
    {"sphere": {"center": [0, 0], "radius": 0.01}},                # bad centre
    {"sphere": {"center": [0, 0, 0], "radius": -1}},               # bad radius
    {"sphere": {"center": [0, 0, 0], "radius": 1, "colour": 2}},   # unknown key
    {"box": {"min": [1, 1, 1], "max": [0, 0, 0]}},
    {"faces": [0, 999]},
    {"near_contacts": {"radius": 0.01}},                           # no contacts given
    {"sphere": {}, "box": {}},                                     # two kinds
])
def test_region_errors(sel):
    with pytest.raises(RecordError, match="region selector"):
        select_region(_box(), sel)


def test_parse_selector_string():
    assert parse_selector_string("sphere:0,0,0.05,0.03") == {"sphere": {"center": [0, 0, 0.05], "radius": 0.03}}
    assert parse_selector_string("box:0,0,0,1,1,1") == {"box": {"min": [0, 0, 0], "max": [1, 1, 1]}}
    assert parse_selector_string("halfspace:0,0,0,0,0,1") == {"halfspace": {"point": [0, 0, 0],
                                                                             "normal": [0, 0, 1]}}
    assert parse_selector_string("faces:1,2,3") == {"faces": [1, 2, 3]}
    assert parse_selector_string("near_contacts:0.02") == {"near_contacts": {"radius": 0.02}}
    for bad in ("sphere:1,2", "blob:1", "nocolon", "faces:a,b", "faces:"):
        with pytest.raises(RecordError):
            parse_selector_string(bad)


def test_fin_pair_dropped_closes_mesh():
    box = _box()
    v = np.vstack([box.vertices, [[0.0, 0.0, 0.05]]])  # an extra vertex off the surface
    fin = np.array([[0, 1, 8], [1, 0, 8]])  # the same triangle wound both ways: zero volume
    same = np.array([box.faces[0]])  # an exact duplicate (same winding): one copy kept
    m, rep = clean_mesh(v, np.vstack([box.faces, fin, same]))
    assert rep.n_duplicate == 3 and rep.n_unreferenced == 1
    assert len(m.faces) == 12 and rep.watertight and np.isclose(m.volume, box.volume)


def test_obj_with_missing_mtl(tmp_path):
    p = tmp_path / "tex.obj"
    p.write_text("mtllib missing.mtl\nusemtl skin\n"
                 "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\n"
                 "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
                 "f 1/1 3/3 2/2\nf 1/1 2/2 4/4\nf 1/2 4/4 3/3\nf 2/1 3/3 4/4\n")
    m, rep = load_mesh(p)
    assert len(m.faces) == 4 and len(m.vertices) == 4 and rep.watertight and m.volume > 0


# ---------------------------------------------------------------- the plain-OBJ reader against trimesh's
def _both_readers(path):
    """The cleaned mesh of ``path`` from the plain reader and from trimesh's (None when the plain one declines)."""
    import grasplib.mesh as gm

    plain = gm._read_plain_obj(path)
    if plain is None:
        return None
    tm = trimesh.load(str(path), file_type="obj", process=False, skip_materials=True)
    canon = [np.asarray(v, np.float64).astype(np.float32).astype(np.float64) for v in (plain[0], tm.vertices)]
    return clean_mesh(canon[0], plain[1])[0], clean_mesh(canon[1], tm.faces)[0]


def test_plain_obj_reader_gives_trimesh_meshes_on_every_ycb_scan_and_bundled_mesh(ycb_dir):
    from pathlib import Path

    bundled = sorted((Path(__file__).resolve().parents[1] / "datasets").rglob("*.obj"))
    paths = sorted(ycb_dir.glob("*/textured.obj")) + bundled
    assert len(paths) >= 37
    read = 0
    for p in paths:
        both = _both_readers(p)
        if both is None:
            continue
        read += 1
        a, b = both
        np.testing.assert_array_equal(a.vertices, b.vertices, err_msg=str(p))
        np.testing.assert_array_equal(a.faces, b.faces, err_msg=str(p))
    assert read >= 37  # every scan is a plain OBJ


@pytest.mark.parametrize("text, why", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 4 3\n", "a quad (trimesh triangulates it)"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n", "relative indices"),
    ("o part\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "an object statement"),
    ("v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n", "vertex colours"),
    ("v 0 0 0\nv 1 0 \\\n0\nv 0 1 0\nf 1 2 3\n", "a continued line"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n", "a line element"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "an index out of range"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3 4\nf 1 2\n", "a quad beside a short face: 6 corners"),
    ("v 0 0\nv 1 0 0 1\nv 0 1 0\nf 1 2 3\n", "a short vertex beside a long one: 9 numbers"),
])
def test_plain_obj_reader_leaves_other_files_to_trimesh(tmp_path, text, why):
    import grasplib.mesh as gm

    p = tmp_path / "x.obj"
    p.write_text(text)
    assert gm._read_plain_obj(p) is None, why


def test_plain_obj_reader_reads_slashed_corners_crlf_comments_and_materials(tmp_path):
    import grasplib.mesh as gm

    text = ("# scan\r\nmtllib x.mtl\r\nv 0 0 0\r\nv 0.1 0 0\r\nv 0 0.1 0\r\nv 0 0 0.1\r\nvt 0 0\r\nvn 0 0 1\r\n"
            "usemtl m\r\ns off\r\nf 1/1/1 3/1/1 2/1/1\r\nf 1//1 2//1 4//1\r\nf 1/1 4/1 3/1\r\nf 2 3 4\r\n")
    p = tmp_path / "tet.obj"
    p.write_text(text)
    v, f = gm._read_plain_obj(p)
    np.testing.assert_array_equal(f, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert v.shape == (4, 3) and v[1, 0] == 0.1
    mesh, report = load_mesh(p, "m")
    assert mesh.is_watertight and abs(mesh.volume - 0.1 ** 3 / 6) < 1e-6 * 0.1 ** 3 / 6  # float32 coordinates

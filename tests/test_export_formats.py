"""Formats out and back in: the Parquet grasp table and the ACRONYM layout round-trip every record exactly;
bad or edited files are refused with one line and leave the library as it was."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from grasplib.errors import EXIT_DATA, RecordError
from grasplib.library import Library

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def qualities(lib17):
    from grasplib.export.quality import grasp_qualities

    return grasp_qualities(lib17.snapshot())


def _same_grasp(a, b):
    assert a.id == b.id and a.hand_id == b.hand_id and a.object_id == b.object_id and a.region == b.region
    for k in ("joint_angles", "wrist_pose", "contact_points", "contact_normals"):
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype == np.float64 and np.array_equal(x, y), k
    for k in ("contact_sites", "triangle"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.provenance.to_dict() == b.provenance.to_dict()


def _same_object(a, b):
    assert a.id == b.id and a.name == b.name and a.source == b.source and a.units == b.units
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert (np.isnan(a.mass) and np.isnan(b.mass)) or a.mass == b.mass
    assert set(a.regions) == set(b.regions) and all(np.array_equal(a.regions[k], b.regions[k]) for k in a.regions)
    assert tuple(a.warnings) == tuple(b.warnings)


def test_parquet_round_trip_is_lossless(lib17, qualities, tmp_path):
    from grasplib.export.table import read_library_parquet, write_library_parquet

    snap = lib17.snapshot()
    write_library_parquet(snap, tmp_path, qualities)
    hands, objects, grasps = read_library_parquet(tmp_path)
    assert [h.id for h in hands] == snap.hand_ids and [h.definition for h in hands] == \
        [snap.hands[i].definition for i in snap.hand_ids]
    assert [o.id for o in objects] == snap.object_ids
    for o in objects:
        _same_object(o, snap.objects[o.id])
    assert [g.id for g in grasps] == snap.grasp_ids
    for g in grasps:
        _same_grasp(g, snap.grasps[g.id])


def test_parquet_catalogue_columns(lib17, qualities, tmp_path):
    from grasplib.export.table import write_library_parquet

    snap = lib17.snapshot()
    write_library_parquet(snap, tmp_path, qualities)
    df = pq.read_table(tmp_path / "grasps.parquet").to_pandas()
    assert len(df) == len(snap.grasp_ids)
    row = df.iloc[3]
    g = snap.grasps[row["grasp_id"]]
    assert np.array_equal(np.asarray(row["wrist_pose"]).reshape(4, 4), g.wrist_pose)
    assert np.array_equal(row["wrist_position"], g.wrist_pose[:3, 3])
    from grasplib.geometry import quat_to_matrix

    np.testing.assert_allclose(quat_to_matrix(np.asarray(row["wrist_quaternion"])), g.wrist_pose[:3, :3],
                               atol=1e-12)
    assert row["q_index_pip_flex"] == g.joint_angles[list(row["joint_names"]).index("index_pip_flex")]
    assert next(iter(row["contact_site_names"])).split("_")[0] in ("thumb", "index", "middle", "ring", "little",
                                                                 "palm")
    np.testing.assert_array_equal(df["quality_hold"].to_numpy(), [qualities[i] for i in df["grasp_id"]])
    assert (df["quality_hold"] > 0).any()
    # object extents: largest first, metres
    ext = np.stack(df["object_extents"].to_numpy())
    assert (np.diff(ext, axis=1) <= 0).all() and (ext[:, 0] > 0.02).all() and (ext[:, 0] < 0.5).all()


def test_acronym_layout_and_round_trip(lib17, qualities, tmp_path):
    from grasplib.export.acronym import read_acronym, write_acronym_library

    snap = lib17.snapshot()
    paths = write_acronym_library(snap, tmp_path, qualities)
    assert len(paths) == len({g.object_id for g in snap.grasps.values()})
    seen = []
    for p in paths:
        with h5py.File(p, "r") as f:
            T = f["grasps/transforms"][()]
            assert T.ndim == 3 and T.shape[1:] == (4, 4)
            assert f["object/file"][()].decode()
            assert f["object/scale"][()] == 1.0
            assert f["object/com"].shape == (3,) and f["object/inertia"].shape == (3, 3)
            Q = f["grasps/qualities/grasplib/Q_hold"][()]
            mass = f["object/mass"][()]
            inertia = f["object/inertia"][()]
        hands, obj, grasps = read_acronym(p)
        _same_object(obj, snap.objects[obj.id])
        for k, g in enumerate(grasps):
            _same_grasp(g, snap.grasps[g.id])
            assert np.array_equal(T[k], g.wrist_pose) and Q[k] == qualities[g.id]
        if np.isfinite(inertia).all():  # a closed mesh of known mass: a physical inertia tensor
            assert np.allclose(inertia, inertia.T) and (np.linalg.eigvalsh(inertia) > 0).all() and mass > 0
        seen += [g.id for g in grasps]
        assert [h.id for h in hands] == [snap.grasps[grasps[0].id].hand_id]
    assert sorted(seen) == sorted(snap.grasp_ids)


def _cli(argv, capsys):
    from grasplib.cli import main

    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_export_then_ingest_back(lib17, tmp_path, capsys):
    rc, out, err = _cli(["export", "--library", lib17.path, "--parquet", tmp_path / "pq", "--acronym",
                         tmp_path / "acr", "--quality-task", "none", "--no-progress"], capsys)
    assert rc == 0, err
    rc, out, err = _cli(["ingest", "--parquet", tmp_path / "pq", "--library", tmp_path / "back"], capsys)
    assert rc == 0, err
    back = Library.open(tmp_path / "back").snapshot()
    assert back.grasp_ids == lib17.snapshot().grasp_ids
    assert _cli(["validate", "--library", tmp_path / "back"], capsys)[0] == 0
    # the ACRONYM files hold the same records: nothing new
    files = sorted((tmp_path / "acr").glob("*.h5"))
    rc, out, err = _cli(["ingest", "--acronym", *files, "--library", tmp_path / "back"], capsys)
    assert rc == 0 and "0 of 17 grasps added" in out
    assert Library.open(tmp_path / "back").snapshot().commit == back.commit


def test_edited_parquet_is_refused_library_unchanged(lib17, tmp_path, capsys):
    import pyarrow as pa

    from grasplib.export.table import read_library_parquet, write_library_parquet

    write_library_parquet(lib17.snapshot(), tmp_path / "pq")
    t = pq.read_table(tmp_path / "pq" / "grasps.parquet")
    ja = t.column("joint_angles").to_pylist()
    ja[2][5] += 1e-3  # a silent edit of one angle
    t = t.set_column(t.schema.get_field_index("joint_angles"), "joint_angles", pa.array(ja, pa.list_(pa.float64())))
    pq.write_table(t, tmp_path / "pq" / "grasps.parquet")
    with pytest.raises(RecordError, match="does not give its id"):
        read_library_parquet(tmp_path / "pq")
    target = Library.create(tmp_path / "target")
    before = target.snapshot().commit
    rc, _, err = _cli(["ingest", "--parquet", tmp_path / "pq", "--library", tmp_path / "target"], capsys)
    assert rc == EXIT_DATA and len(err.strip().splitlines()) == 1 and "grasps.parquet" in err
    assert Library.open(tmp_path / "target").snapshot().commit == before


def test_gripper_only_acronym_file_is_refused(tmp_path):
    from grasplib.export.acronym import read_acronym
    from grasplib.export.table import ExportError

    with h5py.File(tmp_path / "g.h5", "w") as f:  # what ACRONYM itself ships: gripper poses only
        f.create_dataset("object/file", data="meshes/x.obj")
        f.create_dataset("grasps/transforms", data=np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(ExportError, match="gripper poses only"):
        read_acronym(tmp_path / "g.h5")
    (tmp_path / "n.h5").write_text("not hdf5")
    with pytest.raises(ExportError, match="not a readable HDF5"):
        read_acronym(tmp_path / "n.h5")


def test_labels_parse():
    from grasplib.export.labels import parse_labels

    assert parse_labels(["power", "type:tripod", "family:bottle", "size:0.065"]) == \
        {"grasp_type": "tripod", "object_family": "bottle", "object_size": 0.065}
    d = parse_labels(["authored", "size:big", "type:a", "type:b"])
    assert d["grasp_type"] == "a" and d["object_family"] == "" and np.isnan(d["object_size"])


def test_info_grasps_catalogue(lib17, tmp_path, capsys):
    """Labelled grasps show in the coverage view by type and family; the Parquet has a row per grasp."""
    from grasplib.records import Provenance

    snap = lib17.snapshot()
    lib = Library.create(tmp_path / "lib")
    with lib.writer() as w:
        for hid in snap.hand_ids:
            w.add_hand(snap.hands[hid])
        for k, gid in enumerate(snap.grasp_ids[:6]):
            g = snap.grasps[gid]
            w.add_object(snap.objects[g.object_id])
            labels = ("authored", f"type:{'tripod' if k % 2 else 'power_sphere'}", "family:test", "size:0.07")
            w.add_grasp(replace(g, provenance=Provenance(**{**g.provenance.to_dict(), "labels": labels})))
    rc, out, err = _cli(["info", "--library", tmp_path / "lib", "--grasps", "--parquet", tmp_path / "c.parquet"],
                        capsys)
    assert rc == 0, err
    assert "tripod" in out and "power_sphere" in out and "6 grasps" in out
    df = pq.read_table(tmp_path / "c.parquet").to_pandas()
    assert sorted(df["grasp_type"]) == ["power_sphere"] * 3 + ["tripod"] * 3
    assert (df["object_family"] == "test").all() and (df["object_size"] == 0.07).all()
    rc, out, _ = _cli(["info", "--library", tmp_path / "lib", "--grasps", "--json"], capsys)
    cov = json.loads(out)["coverage"]
    assert sum(r["grasps"] for r in cov) == 6 and {r["grasp_type"] for r in cov} == {"tripod", "power_sphere"}


@pytest.mark.slow
def test_query_result_parquet_round_trip(lib17, tmp_path, capsys):
    """A real query's candidates: Parquet holds exactly what candidates.json holds."""
    import index
    from grasplib.export.query_table import read_query_parquet, write_query_parquet
    from grasplib.mesh import mesh_from_record
    from grasplib.params import DEFAULT
    from grasplib.query import GraspQuery
    from grasplib.query.results import _json_default

    index.build(lib17, DEFAULT, progress=False)
    snap = lib17.snapshot()
    obj = next(o for o in snap.objects.values() if o.name == "mug")
    res = GraspQuery(lib17, DEFAULT, task="hold").run(mesh_from_record(obj), seed=0)
    assert len(res.candidates) > 0
    want = json.loads(json.dumps(res.to_dict(), default=_json_default))
    got = read_query_parquet(write_query_parquet(res, tmp_path / "q.parquet"))
    assert got["candidates"] == want["candidates"] and got["dropped"] == want["dropped"]
    assert got["meta"] == want["meta"] and got["reason"] == want["reason"]
    # the CLI converts a saved candidates.json to the same table
    res.save(tmp_path / "out", render=False)
    rc, _, err = _cli(["export", "--query", tmp_path / "out" / "candidates.json", "--out", tmp_path / "c.parquet"],
                      capsys)
    assert rc == 0, err
    assert read_query_parquet(tmp_path / "c.parquet")["candidates"] == want["candidates"]

"""grasplib.author: every grasp type the family plans use yields a valid grasp (grasplib.evaluate's checks) on a
shape of its family; the dataset report counts what was kept and rejected, and the library matches it."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from grasplib.author import author_grasp, check_authored
from grasplib.author.families import make_object, plan_grasps
from grasplib.author.postures import GRASP_TYPES
from grasplib.proximity import SurfaceQuery

# (grasp type, family, object index, plan) for seed 0; slow ones are marked (each authoring takes 1-3 s)
CASES = [
    ("medium_wrap", "bottle", 0, "wrap00", False),
    ("tripod", "bottle", 0, "cap_tripod", False),
    ("parallel_extension", "box", 0, "edge0", False),
    ("large_diameter", "mug", 0, "wrap0", True),
    ("small_diameter", "tool", 0, "down0", True),
    ("light_tool", "tool", 0, "tool1", True),
    ("adducted_thumb", "rod", 0, "thumb1", True),
    ("power_sphere", "ellipsoid", 0, "down0", True),
    ("precision_sphere", "ellipsoid", 0, "prec0", True),
    ("prismatic_2_finger", "bottle", 0, "pinch2", True),
]


@functools.lru_cache(maxsize=None)
def _object(family, index):
    obj = make_object(family, index, seed=0)
    return obj, SurfaceQuery(obj.mesh)


def _params(case):
    gtype, family, index, suffix, slow = case
    return pytest.param(gtype, family, index, suffix, id=gtype, marks=[pytest.mark.slow] if slow else [])


@pytest.mark.parametrize("gtype,family,index,suffix", [_params(c) for c in CASES])
def test_grasp_type_is_valid_on_its_family(hand, gtype, family, index, suffix):
    obj, surface = _object(family, index)
    plan = next(p for p in plan_grasps(obj) if p.suffix == suffix)
    assert plan.grasp_type == gtype and plan.posture == GRASP_TYPES[gtype].posture
    q, wrist, report = author_grasp(hand, obj.mesh, plan.point, plan.approach, plan.finger, plan.posture,
                                    aim=plan.aim)
    check = check_authored(hand, q, wrist, surface)
    assert check.valid, (gtype, check)
    assert check.thumb_opposes and check.n_patches >= 3
    assert hand.within_limits(q).all()


def test_every_planned_type_has_a_case():
    planned = {p.grasp_type for f in ("cylinder", "bottle", "box", "sphere", "ellipsoid", "tool", "mug", "disc",
                                       "rod", "ring") for i in range(6) for p in plan_grasps(make_object(f, i))}
    assert planned <= {c[0] for c in CASES}, planned - {c[0] for c in CASES}


@pytest.mark.slow
def test_dataset_report_counts_match_the_library(tmp_path, hand):
    """Two grasps kept out of four tried: one fails a check, one misses the object; the library holds two."""
    from grasplib.author import AuthoredGrasp, author_dataset
    from grasplib.author.shapes import write_obj
    from grasplib.library import Library
    from ingest import ingest_manifest

    obj, _ = _object("bottle", 0)
    write_obj(obj.mesh, tmp_path / "bottle.obj")
    plans = {p.suffix: p for p in plan_grasps(obj)}
    specs = [AuthoredGrasp(name=f"b_{s}", object="bottle", posture=plans[s].posture, point=plans[s].point,
                           approach=plans[s].approach, finger=plans[s].finger, aim=plans[s].aim,
                           labels=(f"type:{plans[s].grasp_type}", "family:bottle"))
             for s in ("wrap00", "cap_tripod")]
    # fails the checks (one finger's worth of contact: the fingertips just reach the cap) ...
    specs.append(AuthoredGrasp(name="b_top", object="bottle", posture="precision_disk",
                               point=(0.0, 0.0, float(obj.mesh.bounds[1, 2])), approach=(0, 0, -1),
                               finger=(1, 0, 0), aim="pads"))
    # ... and misses the object altogether
    specs.append(AuthoredGrasp(name="b_miss", object="bottle", posture="power_cylinder", point=(0.5, 0, 0),
                               approach=(0, 0, -1), finger=(1, 0, 0)))
    kept, report = author_dataset(tmp_path / "ds", name="t", mesh_root=tmp_path, mesh_files={"bottle": "bottle.obj"},
                                  masses={"bottle": obj.mass}, grasps=specs, cache=tmp_path / "cache")
    assert report.tried == 4 and report.kept == len(kept) == 2
    assert sum(report.rejected.values()) == 2 and report.rejected.get("authoring") == 1
    assert sorted(p.name for p in (tmp_path / "ds" / "captures").glob("*.json")) == ["b_cap_tripod.json",
                                                                                    "b_wrap00.json"]
    # the meshes sit beside the dataset folder, not inside it: the path policy allows that only when asked
    ingest_manifest(tmp_path / "ds" / "manifest.toml", tmp_path / "lib", progress=False, allow_outside=True)
    with Library.open(tmp_path / "lib").snapshot() as snap:
        assert len(snap.grasp_ids) == report.kept and len(snap.object_ids) == report.objects == 1
        labels = [set(g.provenance.labels) for g in snap.grasps.values()]
    assert all({"authored", "family:bottle"} <= lab for lab in labels)
    # the cached rerun gives the same grasps, bit for bit
    again, report2 = author_dataset(tmp_path / "ds2", name="t", mesh_root=tmp_path,
                                    mesh_files={"bottle": "bottle.obj"}, masses={"bottle": obj.mass},
                                    grasps=[AuthoredGrasp(**{k: getattr(g, k) for k in ("name", "object", "posture",
                                            "point", "approach", "finger", "aim", "labels")}) for g in specs],
                                    cache=tmp_path / "cache")
    assert report2.to_dict() == report.to_dict()
    for a, b in zip(kept, again):
        assert np.array_equal(a.q, b.q) and np.array_equal(a.wrist, b.wrist)
    assert (tmp_path / "ds" / "manifest.toml").read_bytes() == (tmp_path / "ds2" / "manifest.toml").read_bytes()
    # the check's outcome is cached beside each pose under the check's own key: read back when the key matches,
    # recomputed when it does not
    import json

    from grasplib.author.writer import _check_key
    from grasplib.params import DEFAULT

    cache_file = tmp_path / "cache" / "bottle.json"
    doc = json.loads(cache_file.read_text())
    entries = [e for e in doc.values() if "q" in e]
    assert entries and all(e["check"]["key"] == _check_key(DEFAULT) for e in entries)
    kept_entry = next(e for e in entries if e["check"]["failed"] == "")

    def rerun(out):
        gs = [AuthoredGrasp(**{k: getattr(g, k) for k in ("name", "object", "posture", "point", "approach", "finger",
                                                         "aim", "labels")}) for g in specs]
        return author_dataset(tmp_path / out, name="t", mesh_root=tmp_path, mesh_files={"bottle": "bottle.obj"},
                              masses={"bottle": obj.mass}, grasps=gs, cache=tmp_path / "cache")[1]

    kept_entry["check"] = {"key": "stale", "failed": "thumb"}
    cache_file.write_text(json.dumps(doc))
    assert rerun("ds3").kept == report.kept  # a stale key: checked again
    doc = json.loads(cache_file.read_text())
    kept_entry = next(e for e in doc.values() if "q" in e and e["check"]["failed"] == "")
    kept_entry["check"]["failed"] = "thumb"  # the current key: its outcome is believed
    cache_file.write_text(json.dumps(doc))
    assert rerun("ds4").kept == report.kept - 1

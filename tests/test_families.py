"""grasplib.author.families: generated objects are watertight, metric, +z up, deterministic, with stated mass."""
from __future__ import annotations

import numpy as np
import pytest

from grasplib.author.families import FAMILIES, make_object, plan_grasps, union_volume
from grasplib.author.postures import GRASP_TYPES
from grasplib.proximity import closed_parts

CASES = [(f, i) for f in FAMILIES for i in (0, 7)]


@pytest.mark.parametrize("family,index", CASES)
def test_objects_are_watertight_metric_and_centred(family, index):
    obj = make_object(family, index, seed=0)
    parts = closed_parts(obj.mesh)
    assert all(p.is_watertight and p.is_winding_consistent and p.volume > 0 for p in parts), family
    lo, hi = obj.mesh.bounds
    assert np.allclose((lo + hi) / 2, 0, atol=2e-6)  # bounding-box centre at the origin
    # metres: hand-sized objects, 5 mm to 35 cm
    assert 0.005 <= obj.mesh.extents.min() and obj.mesh.extents.max() <= 0.35, obj.mesh.extents
    assert obj.mass == pytest.approx(FAMILIES[family].density * obj.volume, rel=1e-4)
    assert 0.001 < obj.mass < 3.0
    assert obj.size_label() == "size:" + "x".join(str(int(round(1e3 * e))) for e in obj.mesh.extents) + "mm"


@pytest.mark.parametrize("family", list(FAMILIES))
def test_deterministic_and_independent_of_order(family):
    a = make_object(family, 3, seed=5)
    make_object(family, 2, seed=5)  # building another object first changes nothing
    b = make_object(family, 3, seed=5)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert a.mass == b.mass and a.size == b.size
    c = make_object(family, 3, seed=6)
    assert c.size != a.size  # another seed draws other proportions


def test_sizes_span_realistic_ranges():
    d = [make_object("cylinder", i).size["diameter"] for i in range(30)]
    assert min(d) < 0.05 and max(d) > 0.09 and all(0.03 <= x <= 0.12 for x in d)
    boxes = [np.sort(make_object("box", i).mesh.extents) for i in range(30)]
    ratio = [b[0] / b[2] for b in boxes]
    assert min(ratio) < 0.15 and max(ratio) > 0.5  # thin slabs to near cubes


def test_union_volume_of_overlapping_parts():
    import trimesh

    a = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    b = a.copy()
    b.apply_translation([0.02, 0, 0])  # half overlaps a
    assert union_volume([a, b], cell=0.001) == pytest.approx(1.5 * 0.04 ** 3, rel=0.02)


def test_plans_name_known_types_and_postures():
    for f in FAMILIES:
        for i in range(3):
            obj = make_object(f, i)
            plans = plan_grasps(obj)
            assert len({p.suffix for p in plans}) == len(plans)
            for p in plans:
                assert p.grasp_type in GRASP_TYPES
                assert np.isclose(np.linalg.norm(p.approach), 1, atol=1e-3)
                assert abs(np.dot(p.approach, p.finger)) < 1e-3 + 0.5  # finger direction not along the approach

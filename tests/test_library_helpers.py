"""Record factories shared by the tests/test_library*.py files (no tests here)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from grasplib.library.synthetic import N_DOF, N_SITES, make_grasp, make_hand, make_object, random_rotation
from grasplib.records import GraspRecord

__all__ = ["N_DOF", "N_SITES", "make_grasp", "make_hand", "make_object", "random_rotation",
           "tree_hash", "assert_grasps_equal"]


def tree_hash(root: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under root."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


def assert_grasps_equal(a: GraspRecord, b: GraspRecord) -> None:
    assert a.hand_id == b.hand_id and a.object_id == b.object_id and a.region == b.region
    for f in ("joint_angles", "wrist_pose", "contact_sites", "contact_points", "contact_normals", "triangle"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and np.array_equal(x, y), f
    assert a.provenance.to_dict() == b.provenance.to_dict()

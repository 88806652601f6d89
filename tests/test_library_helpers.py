"""Record factories shared by the tests/test_library*.py files (no tests here)."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from grasplib.records import GraspRecord, HandRecord, ObjectRecord, Provenance

HAND_JSON = Path(__file__).resolve().parents[1] / "grasplib" / "data" / "hand_default.json"
N_DOF, N_SITES = 21, 38


def make_hand(name: str = "default") -> HandRecord:
    """The packaged hand when present, else a minimal stand-in with 21 DOFs and 38 sites."""
    if HAND_JSON.is_file():
        d = json.loads(HAND_JSON.read_text())
    else:
        d = {"dofs": [{"name": f"q{i}"} for i in range(N_DOF)], "sites": [{"name": f"s{i}"} for i in range(N_SITES)]}
    return HandRecord(name=name, definition=d)


def make_object(rng: np.random.Generator, n_faces: int = 40, name: str = "thing",
                regions=("top",)) -> ObjectRecord:
    """A random triangle soup with one region per name (disjoint masks)."""
    verts = rng.normal(size=(n_faces + 2, 3)) * 0.05
    faces = np.stack([np.arange(n_faces), np.arange(n_faces) + 1, np.arange(n_faces) + 2], axis=1)
    regs = {}
    for k, r in enumerate(regions):
        mask = np.zeros(n_faces, bool)
        mask[k::len(regions) + 1] = True
        regs[r] = mask
    return ObjectRecord(name=name, vertices=verts, faces=faces.astype(np.int64), mass=0.25, source=f"{name}.obj",
                        units="cm", regions=regs, warnings=("not watertight",))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def make_grasp(rng: np.random.Generator, hand_id: str, object_id: str, m: int = 5, region: str = "whole",
               label: str = "power") -> GraspRecord:
    pose = np.eye(4)
    pose[:3, :3] = random_rotation(rng)
    pose[:3, 3] = rng.normal(size=3) * 0.1
    pts = rng.normal(size=(m, 3)) * 0.03
    pts[:3] = [[0, 0, 0], [0.03, 0, 0], [0, 0.03, 0]]
    n = rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return GraspRecord(hand_id=hand_id, object_id=object_id, joint_angles=rng.uniform(-0.5, 1.5, N_DOF),
                       wrist_pose=pose, contact_sites=rng.choice(N_SITES, m, replace=False).astype(np.int32),
                       contact_points=pts, contact_normals=n, triangle=np.array([0, 1, 2], np.int32),
                       region=region,
                       provenance=Provenance(source_file="cap/é.json", capture_system="grasplib-author",
                                             subject="s1", date="2026-12-13", frame=int(rng.integers(100)),
                                             labels=(label, "authored")))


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

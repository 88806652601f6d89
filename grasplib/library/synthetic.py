"""Random records of the right shapes, for tests and benchmarks (no geometry behind them).

The records pass the library's own checks (shapes, dtypes, id rules) but are not grasps of anything: use them
to exercise storage (write, read, crash, checksum), never to judge a query. Every draw comes from the
``numpy.random.Generator`` passed in, so the same seed gives the same records.
"""
from __future__ import annotations

import json
from importlib import resources

import numpy as np

from ..records import GraspRecord, HandRecord, ObjectRecord, Provenance

#: DOFs and contact sites of the packaged default hand (the records' array lengths)
N_DOF, N_SITES = 21, 38


def make_hand(name: str = "default") -> HandRecord:
    """The packaged default hand as a record (21 DOFs, 38 sites), named ``name``."""
    text = (resources.files("grasplib") / "data" / "hand_default.json").read_text(encoding="utf-8")
    return HandRecord(name=name, definition=json.loads(text))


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
    """(3, 3) float64 rotation drawn uniformly (QR of a Gaussian matrix, signs fixed, det +1)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def make_grasp(rng: np.random.Generator, hand_id: str, object_id: str, m: int = 5, region: str = "whole",
               label: str = "power") -> GraspRecord:
    """A grasp record with ``m`` random contacts (the first three an alignment triangle) and a random wrist."""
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

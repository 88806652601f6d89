"""Real-feature large libraries for the index benchmarks: replicas of the bundled captures, wrists perturbed.

Every grasp of ``datasets/paper17`` (17 authored captures on 17 objects, with their regions) is written
again ``ceil(n / 17)`` times with the wrist moved by a random 1.5 mm translation and a 1.5° rotation about a
random axis (both in the object frame), and the replicas are ingested like any capture: contacts are
re-derived by ingest from the perturbed hand (manual contact sites, ``params.contact_dist``), so every pose's
features, ε and weights are real ones, not synthetic weights. Replicas whose contacts ingest refuses are
reported and skipped (``keep_going``).

Run: ``python benchmarks/replica_library.py --poses 1000 --out /tmp/rep1k`` (or import
:func:`make_replica_library`). Uses only grasplib and ingest (no test helpers).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from grasplib import _toml  # noqa: E402
from grasplib.params import DEFAULT  # noqa: E402

SOURCE = REPO / "datasets" / "paper17" / "manifest.toml"
#: wrist perturbation of a replica: translation (m) and rotation (rad), each in a random direction
SHIFT = 1.5e-3
TURN = math.radians(1.5)


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def perturbed_capture(doc: dict, rng: np.random.Generator, shift: float = SHIFT, turn: float = TURN) -> dict:
    """A copy of a grasplib-capture JSON document with every frame's wrist moved and turned."""
    out = json.loads(json.dumps(doc))
    dt = shift * _random_unit(rng)
    dR = Rotation.from_rotvec(turn * _random_unit(rng))
    scale = {"m": 1.0, "cm": 0.01, "mm": 0.001}[out.get("length_units", "m")]
    for f in out["frames"]:
        w = f["wrist"]
        R = Rotation.from_quat(w["quaternion"], scalar_first=True)
        w["quaternion"] = (dR * R).as_quat(scalar_first=True).tolist()
        w["position"] = (np.asarray(w["position"], float) + dt / scale).tolist()
    return out


def write_replica_manifest(out_dir, n_poses: int, seed: int = 0, source=SOURCE) -> Path:
    """Write ``n_poses`` perturbed captures and a manifest naming them (objects/regions as in ``source``)."""
    import tomli_w

    out_dir = Path(out_dir)
    (out_dir / "captures").mkdir(parents=True, exist_ok=True)
    source = Path(source)
    doc = _toml.loads(source.read_text())
    grasps = doc["grasps"]
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n_poses):
        g = grasps[k % len(grasps)]
        rep = k // len(grasps)
        cap = json.loads((source.parent / g["capture"]).read_text())
        name = f"{g['name']}_r{rep:05d}"
        path = out_dir / "captures" / f"{name}.json"
        path.write_text(json.dumps(perturbed_capture(cap, rng)))
        row = dict(g, name=name, capture=str(path))
        row["labels"] = list(g.get("labels", [])) + ["replica"]
        rows.append(row)
    doc["dataset"]["mesh_root"] = str((source.parent / doc["dataset"].get("mesh_root", ".")).resolve())
    doc["grasps"] = rows
    manifest = out_dir / "manifest.toml"
    manifest.write_text(tomli_w.dumps(doc))  # floats written exactly (repr): the objects and regions are unchanged
    return manifest


def make_replica_library(out_dir, n_poses: int, seed: int = 0, progress: bool = False, params=DEFAULT):
    """Ingest ``n_poses`` replicas into the library ``out_dir/library``; returns (Library, seconds, refused)."""
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    t = time.perf_counter()
    manifest = write_replica_manifest(out_dir, n_poses, seed)
    report = ingest_manifest(manifest, Path(out_dir) / "library", params, keep_going=True, progress=progress,
                             allow_outside=True)  # the meshes stay in datasets/paper17
    refused = len(getattr(report, "errors", []) or [])
    return Library.open(Path(out_dir) / "library"), time.perf_counter() - t, refused


def source_library(out_dir, params=DEFAULT):
    """The bundled captures themselves (``datasets/paper17``) ingested once into ``out_dir/library``."""
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    path = Path(out_dir) / "library"
    if not path.is_dir():
        ingest_manifest(SOURCE, path, params, progress=False)
    return Library.open(path)


def replica_contacts(snapshot, n_poses: int, seed: int = 0, shift: float = SHIFT, turn: float = TURN):
    """Contacts of ``n_poses`` replicas of a snapshot's grasps, derived as ingest derives them, not stored.

    Replica k of grasp ``k % G`` has its wrist moved by ``shift`` in a random direction and turned by
    ``turn`` about a random axis (object frame, as :func:`perturbed_capture`); its contacts are the closest
    object surface points (and outward normals) of the grasp's own contact sites posed with the grasp's
    joint angles: ingest's manual-contact rule (``ingest.contacts.manual_contacts``). For libraries too
    large to ingest in a session (100k poses: ~12 CPU-ms a replica through ingest, mostly storage and
    validation); the features are real ones.

    Returns
    -------
    object_ids, regions : lists (n_poses,) ; points, normals : lists of (m_i, 3) arrays (metres, object frame)
    """
    from grasplib.hand import load_hand
    from grasplib.mesh import mesh_from_record
    from grasplib.proximity import SurfaceQuery
    from ingest.contacts import manual_contacts

    grasps = [snapshot.grasps[g] for g in snapshot.grasp_ids]
    hands = {h: load_hand(snapshot.hands[h].name) for h in {g.hand_id for g in grasps}}
    surfaces = {o: SurfaceQuery(mesh_from_record(snapshot.objects[o])) for o in {g.object_id for g in grasps}}
    rng = np.random.default_rng(seed)
    oids, regions, points, normals = [], [], [], []
    for k in range(n_poses):
        g = grasps[k % len(grasps)]
        hand = hands[g.hand_id]
        wrist = np.array(g.wrist_pose, np.float64)
        dt = shift * _random_unit(rng)
        dR = Rotation.from_rotvec(turn * _random_unit(rng)).as_matrix()
        wrist[:3, :3] = dR @ wrist[:3, :3]
        wrist[:3, 3] += dt
        c = manual_contacts(hand, g.joint_angles, wrist, surfaces[g.object_id],
                            [hand.site_names[i] for i in g.contact_sites])
        oids.append(g.object_id)
        regions.append(g.region)
        points.append(c.points)
        normals.append(c.normals)
    return oids, regions, points, normals


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--out", required=True, help="directory (created): captures/, manifest.toml, library/")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lib, secs, refused = make_replica_library(args.out, args.poses, args.seed, progress=True)
    print(f"{len(lib.snapshot().grasp_ids)} grasps in {lib.path} ({refused} replica(s) refused), {secs:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

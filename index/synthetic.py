"""Synthetic pose libraries on primitive shapes, for tests and benchmarks (no captures needed).

A synthetic pose is ``m`` contacts drawn on the surface of a primitive (sphere, cylinder, box) with the
surface's outward normals, i.e. what a grasp record stores; its object region is the whole primitive.
"""
from __future__ import annotations

import numpy as np
import trimesh

from grasplib.indexdata import QueryFeatures
from grasplib.params import DEFAULT, Params
from grasplib.sampling import sample_oriented_points

KINDS = ("sphere", "cylinder", "box")


def primitive(kind: str, size: float) -> trimesh.Trimesh:
    """A closed primitive of characteristic size ``size`` (metres): sphere radius, cylinder radius, box half-side."""
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=size)
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=size, height=3 * size, sections=48)
    if kind == "box":
        return trimesh.creation.box(extents=(2 * size, 2.5 * size, 3 * size))
    raise ValueError(f"unknown primitive {kind!r} (one of {KINDS})")


def random_objects(n: int, rng: np.random.Generator, sizes=(0.02, 0.06)) -> list:
    """``n`` primitives ``(name, mesh)`` of random kind and size."""
    out = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        size = float(rng.uniform(*sizes))
        out.append((f"{kind}{i}_{size * 100:.1f}cm", primitive(kind, size)))
    return out


def contacts_on(mesh, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3) points and outward normals drawn uniformly on a mesh (face normals)."""
    pts = sample_oriented_points(mesh, 1.0, rng, n=m, normals="face")
    return pts.points, pts.normals


def synthetic_poses(n_poses: int, objects: list, rng: np.random.Generator, contacts=(6, 16)):
    """Pose inputs of :func:`index.build.compute_index` for poses spread over ``objects``.

    Returns
    -------
    dict with lists ``grasp_ids``, ``object_ids``, ``regions``, ``points``, ``normals`` (length n_poses) and
    ``objects``: {object_id: mesh}. Pose i grasps object ``i % len(objects)``.
    """
    ids = [f"{int(x):016x}" for x in rng.integers(0, 2**63 - 1, size=n_poses, dtype=np.int64)]
    obj_ids = [f"{int(x):016x}" for x in rng.integers(0, 2**63 - 1, size=len(objects), dtype=np.int64)]
    out = {"grasp_ids": ids, "object_ids": [], "regions": [], "points": [], "normals": [],
           "objects": {oid: mesh for oid, (_, mesh) in zip(obj_ids, objects)},
           "names": {oid: name for oid, (name, _) in zip(obj_ids, objects)}}
    for i in range(n_poses):
        j = i % len(objects)
        p, n = contacts_on(objects[j][1], int(rng.integers(contacts[0], contacts[1] + 1)), rng)
        out["object_ids"].append(obj_ids[j])
        out["regions"].append("whole")
        out["points"].append(p)
        out["normals"].append(n)
    return out


def region_source_for(meshes: dict, params: Params = DEFAULT, seed: int = 0):
    """A ``region_source`` for :func:`index.build.compute_index` sampling whole meshes, cached."""
    cache: dict = {}

    def source(object_id: str, region: str) -> QueryFeatures:
        key = (object_id, region)
        if key not in cache:
            rng = np.random.default_rng([seed, int(object_id[:8], 16)])
            cache[key] = QueryFeatures(meshes[object_id], None, params, rng)
        return cache[key]

    return source

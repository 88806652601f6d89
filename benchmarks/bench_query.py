"""Query speed, stage by stage: a YCB scan against the paper17 library, and a 10,000-pose library.

    python benchmarks/bench_query.py [--runs 3] [--ycb 006_mustard_bottle] [--poses 10000]

Prints the median time of every stage over ``--runs`` warm runs, candidate transforms per second in
alignment and pruning, and the ratio of each end-to-end time to its target (paper17 < 1 s, 10k < 5 s)
and to a baseline measured in the same run (one batched Kabsch of 4e5 triangles, numpy).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def baseline() -> float:
    from grasplib.geometry import kabsch

    rng = np.random.default_rng(0)
    A = rng.normal(size=(400_000, 3, 3))
    t = time.perf_counter()
    kabsch(A, A + 0.01)
    return time.perf_counter() - t


def build_paper17(tmp: Path):
    import index
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    ingest_manifest(REPO / "datasets" / "paper17" / "manifest.toml", tmp / "lib", progress=False)
    lib = Library.open(tmp / "lib")
    index.build(lib, progress=False)
    return lib


def run_many(gq, mesh, runs: int, **kw):
    gq.run(mesh, seed=0, **kw)  # warm-up: imports, trees, caches
    results = [gq.run(mesh, seed=s, **kw) for s in range(runs)]
    stages = results[0].meta["timings"].keys()
    med = {k: statistics.median(r.meta["timings"][k] for r in results) for k in stages}
    n_tr = statistics.median(r.meta.get("n_transforms", 0) for r in results)
    return med, n_tr, results[-1]


def report(label, med, n_tr, target, base):
    print(f"\n{label}")
    for k, v in med.items():
        print(f"  {k:<9} {v * 1e3:8.1f} ms")
    if med.get("align"):
        print(f"  alignment: {n_tr / med['align']:.3g} candidate transforms/s ({n_tr:.0f} transforms)")
    if med.get("prune"):
        print(f"  pruning:   {n_tr / med['prune']:.3g} candidate transforms/s")
    print(f"  total / target ({target:g} s): {med['total'] / target:.2f};  total / baseline: "
          f"{med['total'] / base:.1f}")


class _BigSnapshot:
    """A snapshot-like view: the paper17 records plus synthetic grasps (jittered copies) for a big index."""

    def __init__(self, snap, grasps):
        self.id = snap.id + "-big"
        self.hands, self.objects = snap.hands, snap.objects
        self.grasps = grasps
        self.grasp_ids = list(grasps)

    def index(self, name):
        return None


def big_library(snap, n: int, params):
    """A LibraryIndex of ``n`` poses: the paper17 grasps with contacts jittered by 1.5 mm."""
    import dataclasses

    from grasplib.indexdata import LibraryIndex, load_region_features
    from index.build import compute_index

    rng = np.random.default_rng(0)
    base = [snap.grasps[g] for g in snap.grasp_ids]
    grasps = {}
    for i in range(n):
        g = base[i % len(base)]
        pts = g.contact_points + rng.normal(scale=0.0015, size=g.contact_points.shape)
        grasps[f"{i:016x}"] = dataclasses.replace(g, contact_points=pts)
    ids = list(grasps)
    arrays, meta = compute_index(ids, [grasps[i].object_id for i in ids], [grasps[i].region for i in ids],
                                 [grasps[i].contact_points for i in ids], [grasps[i].contact_normals for i in ids],
                                 lambda o, r: load_region_features(snap, params, o, r), params)
    return _BigSnapshot(snap, grasps), LibraryIndex(arrays, meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ycb", default="006_mustard_bottle")
    ap.add_argument("--poses", type=int, default=10_000)
    args = ap.parse_args(argv)

    from grasplib.mesh import load_mesh, surface_area
    from grasplib.params import DEFAULT
    from grasplib.query import GraspQuery

    base = baseline()
    print(f"baseline (batched Kabsch, 4e5 triangles): {base * 1e3:.1f} ms")
    ycb = REPO.parent / "shared" / "datasets" / "ycb" / args.ycb / "textured.obj"
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        lib = build_paper17(Path(tmp))
        print(f"paper17 library built and indexed in {time.perf_counter() - t:.1f} s")
        if ycb.is_file():
            mesh, _ = load_mesh(ycb, "m")
            label = f"{args.ycb} ({surface_area(mesh) * 1e4:.0f} cm²)"
        else:
            mesh, _ = load_mesh(REPO / "datasets" / "paper17" / "meshes" / "mouthwash.obj", "m")
            label = "mouthwash (YCB scans not found)"
        gq = GraspQuery(lib, DEFAULT, task="hold")
        med, n_tr, res = run_many(gq, mesh, args.runs, name=label)
        report(f"{label} vs paper17 ({gq.index.n_poses} poses): {len(res.candidates)} candidates", med, n_tr,
               1.0, base)

        t = time.perf_counter()
        snap, idx = big_library(lib.snapshot(), args.poses, DEFAULT)
        print(f"\n{args.poses}-pose index computed in {time.perf_counter() - t:.1f} s")
        gq = GraspQuery(snap, DEFAULT, task="hold", index=idx)
        med, n_tr, res = run_many(gq, mesh, args.runs, name=label)
        report(f"{label} vs {args.poses} poses: {len(res.candidates)} candidates", med, n_tr, 5.0, base)
    return 0


if __name__ == "__main__":
    sys.exit(main())

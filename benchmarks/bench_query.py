"""Query speed, stage by stage: YCB scans against the paper17 library, and a 10,000-pose library.

    python benchmarks/bench_query.py [--runs 3] [--ycb 021_bleach_cleanser,006_mustard_bottle]
                                     [--poses 10000] [--index-timeout 150]

For every query it prints the median time of each stage over ``--runs`` warm runs, for the fast path (the
default) and for the reference path measured in the same run (``GraspQuery(fast=False)``: every distance
measured in pruning, no distance-bound filter in alignment, sklearn k-means, refinement without the stall
test), the candidate transforms per second in alignment and pruning, the number of quality LPs solved, and
the ratios total / target (paper17 < 1 s, 10k < 5 s) and reference / fast. The row ``cpu`` is the
process's CPU time per query: other engineers' jobs on the 2 cores inflate the wall times, not it.

The 10k-pose index (jittered copies of the paper17 grasps, built with ``index.build.compute_index``) is
built in a child process killed after ``--index-timeout`` seconds, so the benchmark always finishes; when it
times out or fails, the 10k case is skipped with the reason (the stages after retrieval see only
``params.top_poses`` poses whatever the library's size, so only retrieval depends on it). SHORTCUT
("SYNTHETIC WEIGHTS", printed as such): its numerator and denominator match counts are seeded random integers
(:func:`_synthetic_numerators`, :func:`_synthetic_denominators`; the exact counts are quadratic in the library
and take far longer than minutes at 10,000 poses); the pose features, ε, the weights and W derived from those
counts, the pre-filter (bins, FAISS descriptors, feature cells) and the query path are those of a real build.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

YCB = REPO.parent / "shared" / "datasets" / "ycb"


def build_paper17(tmp: Path):
    """A fresh paper17 library, ingested and indexed (datasets may be regenerated: never cached)."""
    import index
    from grasplib.library import Library
    from ingest.pipeline import ingest_manifest

    ingest_manifest(REPO / "datasets" / "paper17" / "manifest.toml", tmp / "lib", progress=False)
    lib = Library.open(tmp / "lib")
    index.build(lib, progress=False)
    return lib


def _summarise(results):
    stages = results[0].meta["timings"].keys()
    med = {k: statistics.median(r.meta["timings"].get(k, 0.0) for r in results) for k in stages}
    counts = {k: statistics.median(r.meta.get(k, 0) for r in results) for k in ("n_transforms", "n_scored")}
    return med, counts, results[-1]


def run_pair(fast, ref, mesh, runs: int, **kw):
    """Median stage timings of the fast and the reference query over ``runs`` seeds, after a warm-up run
    of each; the two alternate run by run, so a change of the machine's load hits both alike."""
    fast.run(mesh, seed=0, **kw)  # warm-up: imports, trees, caches
    ref.run(mesh, seed=0, **kw)
    rf, rr = [], []
    for s in range(runs):
        for gq, out in ((fast, rf), (ref, rr)):
            c = time.process_time()
            res = gq.run(mesh, seed=s, **kw)
            # CPU time of this process (both threads): a load-independent view of the wall time
            res.meta["timings"]["cpu"] = time.process_time() - c
            out.append(res)
    return _summarise(rf), _summarise(rr)


def report(label, fast, ref, target):
    (med, counts, res), (rmed, rcounts, rres) = fast, ref
    print(f"\n{label}: {len(res.candidates)} candidates ({len(rres.candidates)} on the reference path)")
    print(f"  {'stage':<9} {'fast ms':>9} {'reference ms':>13} {'ratio':>6}")
    for k in med:
        r = rmed.get(k, float("nan"))
        print(f"  {k:<9} {med[k] * 1e3:9.1f} {r * 1e3:13.1f} {r / med[k] if med[k] else float('nan'):6.1f}")
    n_tr = counts["n_transforms"]
    for stage in ("align", "prune"):
        if med.get(stage):
            print(f"  {stage}: {n_tr / med[stage]:.3g} candidate transforms/s (reference "
                  f"{rcounts['n_transforms'] / rmed[stage]:.3g}/s; {n_tr:.0f} transforms)")
    print(f"  quality LPs solved: {counts['n_scored']:.0f}")
    print(f"  total / target ({target:g} s): {med['total'] / target:.2f};  reference / fast: "
          f"{rmed['total'] / med['total']:.1f}")


class _BigSnapshot:
    """A snapshot-like view: the paper17 records plus synthetic grasps (jittered copies) for a big index."""

    def __init__(self, snap, grasps):
        self.id = snap.id + "-big"
        self.hands, self.objects = snap.hands, snap.objects
        self.grasps = grasps
        self.grasp_ids = list(grasps)

    def index(self, name):
        return None


def jittered_grasps(snap, n: int) -> dict:
    """``n`` grasps: the paper17 grasps with contacts jittered by 1.5 mm (seeded)."""
    import dataclasses

    rng = np.random.default_rng(0)
    base = [snap.grasps[g] for g in snap.grasp_ids]
    grasps = {}
    for i in range(n):
        g = base[i % len(base)]
        pts = g.contact_points + rng.normal(scale=0.0015, size=g.contact_points.shape)
        grasps[f"{i:016x}"] = dataclasses.replace(g, contact_points=pts)
    return grasps


#: seed of the synthetic match counts of the big library
SYNTHETIC_SEED = 0


def _synthetic_numerators(feats, offsets, eps, pose_region, region_feats, poses=None):
    """SHORTCUT for the benchmark only (SYNTHETIC WEIGHTS): seeded random numerator counts in [1, 20]
    instead of range counts against the object regions (no region is sampled)."""
    return np.random.default_rng(SYNTHETIC_SEED).integers(1, 21, size=len(feats)).astype(np.int64)


def _synthetic_denominators(feats, offsets, eps, own):
    """SHORTCUT for the benchmark only (SYNTHETIC WEIGHTS): seeded random denominator counts in [0, 200]
    instead of the library-wide range counts (quadratic in the library: they do not finish in minutes at
    10,000 poses). Every array keeps its layout and the weights follow from these counts as in a real
    build (``weights_from_counts``), so the query path is the one a real index takes."""
    return np.random.default_rng(SYNTHETIC_SEED + 1).integers(0, 201, size=len(feats)).astype(np.int64)


def _big_index_worker(lib_path: str, n: int, conn) -> None:
    try:
        from grasplib.library import Library
        from grasplib.params import DEFAULT
        from index import weights as index_weights
        from index.build import compute_index

        # a forked child: the shortcut stays in this process; ε, pose features, W and the pre-filter
        # (bins, FAISS descriptors, feature cells) are computed by the real build
        index_weights.numerators = _synthetic_numerators
        index_weights.denominators = _synthetic_denominators
        snap = Library.open(lib_path).snapshot()
        grasps = jittered_grasps(snap, n)
        ids = list(grasps)

        def no_regions(o, r):
            raise RuntimeError("the synthetic build samples no region")

        out = compute_index(ids, [grasps[i].object_id for i in ids], [grasps[i].region for i in ids],
                            [grasps[i].contact_points for i in ids], [grasps[i].contact_normals for i in ids],
                            no_regions, DEFAULT)
        conn.send(("ok", dict(out[0]), out[1]))
    except Exception as e:  # reported to the parent, which skips the 10k case with this reason
        conn.send(("error", f"{type(e).__name__}: {e}", None))


def big_library(lib, n: int, timeout: float):
    """(snapshot, LibraryIndex) of ``n`` poses, or (None, reason) when the build fails or times out."""
    from grasplib.query.retrieval import LibraryIndex

    parent, child = mp.Pipe(duplex=False)
    proc = mp.get_context("fork").Process(target=_big_index_worker, args=(str(lib.path), n, child), daemon=True)
    proc.start()
    child.close()
    if not parent.poll(timeout):
        proc.kill()
        proc.join()
        return None, f"the {n}-pose index build did not finish within {timeout:g} s"
    try:
        status, arrays, meta = parent.recv()
    except EOFError:
        status, arrays = "error", "the index build process died"
    proc.join()
    if status != "ok":
        return None, arrays
    return _BigSnapshot(lib.snapshot(), jittered_grasps(lib.snapshot(), n)), LibraryIndex(arrays, meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ycb", default="021_bleach_cleanser,006_mustard_bottle", help="comma-separated scan ids")
    ap.add_argument("--poses", type=int, default=10_000, help="poses of the big library (0: skip)")
    ap.add_argument("--index-timeout", type=float, default=150.0, help="seconds for the big index build")
    args = ap.parse_args(argv)

    import os

    from grasplib.mesh import load_mesh, surface_area
    from grasplib.params import DEFAULT
    from grasplib.query import GraspQuery

    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (other work slows both paths)")
    meshes = []
    for sid in [s for s in args.ycb.split(",") if s]:
        path = YCB / sid / "textured.obj"
        if path.is_file():
            mesh, _ = load_mesh(path, "m")
            meshes.append((f"{sid} ({surface_area(mesh) * 1e4:.0f} cm²)", mesh))
    if not meshes:
        mesh, _ = load_mesh(REPO / "datasets" / "paper17" / "meshes" / "mouthwash.obj", "m")
        meshes.append(("mouthwash (YCB scans not found)", mesh))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        lib = build_paper17(Path(tmp))
        print(f"paper17 library built and indexed in {time.perf_counter() - t:.1f} s")
        fast = GraspQuery(lib, DEFAULT, task="hold")
        ref = GraspQuery(lib, DEFAULT, task="hold", index=fast.index, fast=False)
        for label, mesh in meshes:
            report(f"{label} vs paper17 ({fast.index.n_poses} poses)",
                   *run_pair(fast, ref, mesh, args.runs, name=label), 1.0)
        if args.poses > 0:
            t = time.perf_counter()
            snap, idx = big_library(lib, args.poses, args.index_timeout)
            if snap is None:
                print(f"\n{args.poses}-pose case skipped: {idx}")
                return 0
            print(f"\n{args.poses}-pose index computed in {time.perf_counter() - t:.1f} s "
                  f"(pre-filter: {idx.has_prefilter}). SYNTHETIC WEIGHTS: numerator and denominator "
                  f"counts are seeded random integers (the exact counts are quadratic in the library); "
                  f"features, ε, pre-filter and the query path are those of a real build")
            print(f"  build stages (s): {idx.meta.get('timings', {})}")
            fast = GraspQuery(snap, DEFAULT, task="hold", index=idx)
            ref = GraspQuery(snap, DEFAULT, task="hold", index=idx, fast=False)
            label, mesh = meshes[0]
            report(f"{label} vs {args.poses} poses", *run_pair(fast, ref, mesh, args.runs, name=label), 5.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

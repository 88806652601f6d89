"""Benchmark of the index stage: query features + E^w, index builds (full vs incremental), the pre-filter.

Run: ``/work/venv/bin/python benchmarks/bench_index.py [--repeats 5] [--sections abcd]``

Sections (each prints times and the ratio against a baseline measured in the same run):

A. a YCB scan as the query (default 006_mustard_bottle) against the paper17 library (ingested into a
   temporary library from datasets/paper17; a synthetic 17-pose library when that is absent): sampling +
   features, the feature tree, E^w over every pose; baseline: E^w by brute-force NN.
B. the paper17 index build (full), then the incremental build after adding one grasp; baseline: full.
C. a 1000-pose replica library (benchmarks/replica_library.py: the paper17 captures with wrists perturbed
   by 1.5 mm / 1.5°, contacts re-derived by ingest; real features and weights, default parameters): full
   build vs adding one grasp (incremental: one new index segment).
D. a 10,000-pose replica library: E^w top-5 with the pre-filter vs exhaustive scoring (paper17 meshes as
   queries).

``--workdir DIR`` keeps the replica libraries (and their indexes) between runs. Nothing here imports tests/.
"""
from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from grasplib.indexdata import QueryFeatures, load_index  # noqa: E402
from grasplib.library import Library  # noqa: E402
from grasplib.matching import brute_force_scores  # noqa: E402
from grasplib.mesh import load_mesh  # noqa: E402
from grasplib.params import DEFAULT  # noqa: E402
from index import build  # noqa: E402

YCB = REPO.parent / "shared" / "datasets" / "ycb"


def timed(fn, repeats=1):
    """(median seconds, last result)."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def paper17_library(tmp: Path):
    manifest = REPO / "datasets" / "paper17" / "manifest.toml"
    if not manifest.is_file():
        return None
    from ingest.pipeline import ingest_manifest

    ingest_manifest(manifest, tmp / "paper17", DEFAULT, progress=False)
    return Library.open(tmp / "paper17")


def section_a_b(args, tmp: Path):
    print("== A. query features + E^w against the paper17 library ==")
    lib = paper17_library(tmp)
    if lib is None:
        print("datasets/paper17 not found: skipping A and B")
        return None
    t_build, rep = timed(lambda: build(lib, DEFAULT, progress=False, force=True))
    index = load_index(lib.snapshot(), DEFAULT)
    mesh_path = YCB / args.ycb / "textured.obj"
    if not mesh_path.is_file():
        print(f"{mesh_path} not found; skipping A")
        return t_build, rep, lib
    mesh, _ = load_mesh(mesh_path)
    rng = np.random.default_rng(0)
    QueryFeatures(mesh, None, DEFAULT, rng)  # warm the mesh's normal cache (the query does it once too)
    t_feat, qf = timed(lambda: QueryFeatures(mesh, None, DEFAULT, rng), args.repeats)

    def tree():
        qf._tree = None
        return qf.tree

    t_tree, _ = timed(tree, args.repeats)
    t_score, df = timed(lambda: index.score(qf), args.repeats)
    # brute force on the first poses holding >= 300 features, extrapolated by feature count (the full run
    # takes minutes)
    k = int(np.searchsorted(index.offsets, 300)) if index.offsets[-1] > 300 else index.n_poses
    k = max(1, min(k, index.n_poses))
    n_sub = int(index.offsets[k])
    t_sub, (E_b, Ew_b) = timed(lambda: brute_force_scores(qf.feats, index.feats[:n_sub], index.weights[:n_sub],
                                                          index.offsets[:k + 1]))
    t_brute = t_sub * len(index.feats) / n_sub
    ok = np.allclose(df.sort_values("pose").Ew.to_numpy()[:k], Ew_b, rtol=1e-12)
    total = t_feat + t_tree + t_score
    print(f"query {args.ycb}: {mesh.area * 1e4:.0f} cm², {len(qf.points)} points, {len(qf.feats)} features; "
          f"library {index.n_poses} poses, {len(index.feats)} pose features")
    print(f"  sampling + features {t_feat * 1e3:8.1f} ms")
    print(f"  feature tree        {t_tree * 1e3:8.1f} ms")
    print(f"  E^w, all poses      {t_score * 1e3:8.1f} ms   (brute force {t_brute * 1e3:.0f} ms, from "
          f"{k} poses: {t_brute / t_score:.0f}x; same scores: {ok})")
    print(f"  total               {total * 1e3:8.1f} ms   (target < 250 ms)")
    print(f"  best poses: {', '.join(df.grasp_id.str[:8].head(3))}")

    print("== B. paper17 index build ==")
    print(f"  full build {t_build:.2f} s (target < 10 s); stages: {rep.timings}")
    snap = lib.snapshot()
    gid = snap.grasp_ids[-1]
    rec = snap.grasps[gid]
    with lib.writer() as w:
        w.delete_grasp(gid)
    build(lib, DEFAULT, progress=False)
    with lib.writer() as w:
        w.add_grasp(rec)
    t_inc, rep_inc = timed(lambda: build(lib, DEFAULT, progress=False))
    print(f"  add one grasp: incremental build {t_inc:.2f} s ({rep_inc.mode}; {t_build / t_inc:.1f}x faster "
          f"than full); stages: {rep_inc.timings}")
    return t_build, rep, lib


def replicas(args, tmp: Path, n: int):
    """The n-pose replica library (real features: benchmarks/replica_library.py), made once under --workdir."""
    from replica_library import make_replica_library

    root = Path(args.workdir) if args.workdir else tmp
    path = root / f"rep{n}" / "library"
    if path.is_dir():
        return Library.open(path)
    lib, secs, refused = make_replica_library(root / f"rep{n}", n)
    print(f"  made the {n}-pose replica library in {secs:.0f} s ({refused} refused)")
    return lib


def section_c(args, tmp: Path):
    n = args.n_c
    print(f"== C. {n}-pose replica library (paper17 captures, wrists perturbed 1.5 mm / 1.5°): full build vs "
          f"add one grasp ==")
    from replica_library import write_replica_manifest

    from ingest.pipeline import ingest_manifest

    lib = replicas(args, tmp, n)
    t_full, rep = timed(lambda: build(lib, DEFAULT, progress=False, force=True))
    print(f"  full build      {t_full:7.2f} s  ({rep.n_features} pose features; stages {rep.timings})")
    before = set(lib.snapshot().grasp_ids)
    ingest_manifest(write_replica_manifest(tmp / "add-c", 1, seed=12345), lib.path, progress=False)
    t_inc, rep_inc = timed(lambda: build(lib, DEFAULT, progress=False))
    print(f"  add one grasp   {t_inc:7.2f} s  ({rep_inc.mode}: {t_full / t_inc:.1f}x faster; "
          f"{rep_inc.bytes_written / 1e3:.1f} kB written; stages "
          f"{rep_inc.timings})")
    with lib.writer() as w:  # leave the library as it was (a kept --workdir is reused)
        for g in set(lib.snapshot().grasp_ids) - before:
            w.delete_grasp(g)
    build(lib, DEFAULT, progress=False)


def section_d(args, tmp: Path):
    n = args.n_d
    print(f"== D. {n}-pose replica library: top-5 by E^w, pre-filter vs exhaustive ==")
    lib = replicas(args, tmp, n)
    t_b, rep = timed(lambda: build(lib, DEFAULT, progress=False))
    print(f"  index build {t_b:.1f} s ({rep.mode})")
    t_load, index = timed(lambda: load_index(lib.snapshot(), DEFAULT))
    print(f"  {index.n_poses} poses, {len(index.feats)} pose features (real weights); loaded in {t_load:.2f} s")
    qrng = np.random.default_rng(5)
    meshes = sorted((REPO / "datasets" / "paper17" / "meshes").glob("*.obj"))[:3]
    for path in meshes:
        mesh, _ = load_mesh(path)
        qf = QueryFeatures(mesh, None, DEFAULT, qrng)
        tree = qf.tree
        t_ex, full = timed(lambda: index.score(tree, top=5, prefilter=False), args.repeats)
        t_pf, pre = timed(lambda: index.score(tree, top=5, prefilter=True), args.repeats)
        same = pre.pose.tolist() == full.pose.tolist()
        print(f"  query {path.stem:18s} ({len(qf.feats)} features): exhaustive {t_ex:.3f} s, pre-filter "
              f"{t_pf:.3f} s ({t_ex / t_pf:.1f}x), scored {pre.attrs['n_scored']} of {index.n_poses} poses, "
              f"same top 5: {same}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ycb", default="006_mustard_bottle")
    ap.add_argument("--sections", default="abcd", help="which sections to run, e.g. 'ab' or 'd'")
    ap.add_argument("--n-c", type=int, default=1000, help="poses of section C")
    ap.add_argument("--n-d", type=int, default=10000, help="poses of section D")
    ap.add_argument("--workdir", default=None, help="keep the replica libraries of C and D here (reused)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "a" in args.sections or "b" in args.sections:
            section_a_b(args, tmp)
        if "c" in args.sections:
            section_c(args, tmp)
        if "d" in args.sections:
            section_d(args, tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())

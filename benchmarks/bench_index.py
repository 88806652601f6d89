"""Benchmark of the index stage: query features + E^w, index builds (full vs incremental), the pre-filter.

Run: ``/work/venv/bin/python benchmarks/bench_index.py [--repeats 5] [--sections abcd]``

Sections (each prints times and the ratio against a baseline measured in the same run):

A. a YCB scan as the query (default 006_mustard_bottle) against the paper17 library (ingested into a
   temporary library from datasets/paper17; a synthetic 17-pose library when that is absent): sampling +
   features, the feature tree, E^w over every pose; baseline: E^w by brute-force NN.
B. the paper17 index build (full), then the incremental build after adding one grasp; baseline: full.
C. a 1000-pose synthetic library on disk: full build vs adding one grasp (incremental).
D. a 10,000-pose synthetic library: E^w top-5 with the pre-filter vs exhaustive scoring.

Section C uses coarser sampling and a smaller ε than the defaults (stated in its output) and section D
random weights, so that they finish in minutes: the denominator counts of a full build grow with the
square of the library size (see docs/index.md). What they measure (incremental cost, query-time
pre-filter) does not depend on those choices.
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

from grasplib.indexdata import LibraryIndex, QueryFeatures, load_index  # noqa: E402
from grasplib.library import Library  # noqa: E402
from grasplib.matching import brute_force_scores  # noqa: E402
from grasplib.mesh import load_mesh  # noqa: E402
from grasplib.params import DEFAULT  # noqa: E402
from index import build, synthetic  # noqa: E402
from grasplib.matching import segment_sums  # noqa: E402
from index import descriptors  # noqa: E402
from index.features import pose_feature_sets  # noqa: E402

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


def synthetic_library(path: Path, n: int, params, seed=0, n_objects=17):
    """A Library on disk with n synthetic grasps on n_objects primitives (tests' record helpers)."""
    sys.path.insert(0, str(REPO / "tests"))
    from test_index_library import HAND, make_grasp  # noqa: E402
    from grasplib.records import ObjectRecord

    rng = np.random.default_rng(seed)
    lib = Library.create(path)
    objs = synthetic.random_objects(n_objects, rng)
    with lib.writer() as w:
        w.add_hand(HAND)
        oids = [w.add_object(ObjectRecord(name=name, vertices=np.asarray(m.vertices, np.float64),
                                          faces=np.asarray(m.faces, np.int64)))[0] for name, m in objs]
        for k in range(n):
            j = k % len(objs)
            w.add_grasp(make_grasp(oids[j], objs[j][1], rng, m=int(rng.integers(8, 17))))
    return lib, oids, objs, rng, make_grasp


def section_a_b(args, tmp: Path):
    print("== A. query features + E^w against the paper17 library ==")
    lib = paper17_library(tmp)
    if lib is None:
        print("datasets/paper17 not found: using a synthetic 17-pose library")
        lib = synthetic_library(tmp / "syn17", 17, DEFAULT)[0]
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


def section_c(args, tmp: Path):
    n = args.n_c
    params = DEFAULT.replace(point_density=3e5, feature_density=1e6, eps_fraction=0.05)
    print(f"== C. {n}-pose synthetic library: full build vs add one (30 points, 100 features per cm², "
          f"eps_fraction 0.05) ==")
    lib, oids, objs, rng, make_grasp = synthetic_library(tmp / "syn1000", n, params, seed=1)
    t_full, rep = timed(lambda: build(lib, params, progress=False, force=True))
    print(f"  full build      {t_full:7.2f} s  ({rep.n_features} pose features; stages {rep.timings})")
    with lib.writer() as w:
        w.add_grasp(make_grasp(oids[3], objs[3][1], rng, m=12))
    t_inc, rep_inc = timed(lambda: build(lib, params, progress=False))
    print(f"  add one grasp   {t_inc:7.2f} s  ({rep_inc.mode}: {t_full / t_inc:.1f}x faster; stages "
          f"{rep_inc.timings})")


def section_d(args):
    n = args.n_d
    print(f"== D. {n}-pose synthetic library: top-5 by E^w, pre-filter vs exhaustive ==")
    rng = np.random.default_rng(0)
    objs = synthetic.random_objects(40, rng)
    lib = synthetic.synthetic_poses(n, objs, rng, contacts=(8, 20))
    # a full build of 10k poses takes ~12 min here (the denominators grow with the square of the library),
    # and the query-time pre-filter does not depend on how the weights came about: random weights stand in
    feats, pairs, offsets = pose_feature_sets(lib["points"], lib["normals"], DEFAULT.alpha)
    w = rng.random(len(feats)) ** 2
    W = segment_sums(w, offsets)
    t_pre, pre_arrays = timed(lambda: descriptors.prefilter_arrays(feats, offsets, w, W, DEFAULT))
    zeros = np.zeros(len(feats), np.int64)
    arrays = dict(pose_offsets=offsets, pose_feats=feats, pose_pairs=pairs, weights=w, W=W,
                  eps=np.zeros(n), numerator=zeros, denominator=zeros, **pre_arrays)
    meta = {"grasp_ids": lib["grasp_ids"], "object_ids": lib["object_ids"], "regions": lib["regions"]}
    index = LibraryIndex(arrays, meta)
    print(f"  {len(index.feats)} pose features (random weights); pre-filter structures built in {t_pre:.1f} s: "
          f"{len(pre_arrays['cell_centres'])} cells, {len(pre_arrays['bin_centres'])} bins")
    qrng = np.random.default_rng(5)
    for name, mesh in synthetic.random_objects(3, qrng, sizes=(0.03, 0.05)):
        qf = QueryFeatures(mesh, None, DEFAULT, qrng)
        tree = qf.tree
        t_ex, full = timed(lambda: index.score(tree, top=5, prefilter=False), args.repeats)
        t_pf, pre = timed(lambda: index.score(tree, top=5, prefilter=True), args.repeats)
        same = pre.pose.tolist() == full.pose.tolist()
        print(f"  query {name:18s} ({len(qf.feats)} features): exhaustive {t_ex:.3f} s, pre-filter "
              f"{t_pf:.3f} s ({t_ex / t_pf:.1f}x), scored {pre.attrs['n_scored']} of {index.n_poses} poses, "
              f"same top 5: {same}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ycb", default="006_mustard_bottle")
    ap.add_argument("--sections", default="abcd", help="which sections to run, e.g. 'ab' or 'd'")
    ap.add_argument("--n-c", type=int, default=1000, help="poses of section C")
    ap.add_argument("--n-d", type=int, default=10000, help="poses of section D")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "a" in args.sections or "b" in args.sections:
            section_a_b(args, tmp)
        if "c" in args.sections:
            section_c(args, tmp)
    if "d" in args.sections:
        section_d(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())

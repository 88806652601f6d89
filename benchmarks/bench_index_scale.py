"""Index builds that scale: full build, +1 grasp, query process wall, Dask vs local, on real-feature libraries.

Run: ``python benchmarks/bench_index_scale.py --sizes 1000,10000 --workdir /tmp/scale``

The libraries are replicas of the bundled paper17 captures with perturbed wrists (1.5 mm / 1.5°), contacts
re-derived by ingest (``benchmarks/replica_library.py``; made once per size under ``--workdir`` and reused).
Every number is a separate process, as a user runs it: ``grasplib index build --force`` (wall time and peak
RSS of that process, from ``os.wait4``), adding one replica and ``grasplib index build`` (its build time and
the index bytes it wrote), ``grasplib query`` (process wall). ``--dask`` compares the counting of the
smallest size on a 2-worker ``LocalCluster`` with the local build in this process (identical arrays
required). ``--count-at N`` measures the counting stage of an N-pose library on a random sample of its rows
(``--count-sample``) and extrapolates it to all rows, stated as such. The machine's load average is printed
beside every measurement: the 2 cores are shared.

Baseline: the growth exponent of the full build between the smallest and the largest size is printed
(``log(t_large / t_small) / log(n_large / n_small)``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from replica_library import make_replica_library, write_replica_manifest  # noqa: E402

QUERY_MESH = REPO / "datasets" / "paper17" / "meshes" / "mug.obj"


def load() -> str:
    return "load %.1f" % os.getloadavg()[0]


def run_process(args: list) -> tuple[float, float, str]:
    """(wall seconds, peak RSS GB, stdout) of one grasplib process; its CPU seconds in ``LAST_CPU[0]``."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out:
        p = subprocess.Popen([sys.executable, "-m", "grasplib", *args], stdout=out, stderr=subprocess.DEVNULL,
                             env=env, cwd=str(REPO))
        _, status, usage = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        text = out.read()
    if p.returncode != 0:
        raise RuntimeError(f"grasplib {' '.join(args)} exited {p.returncode}: {text[-500:]}")
    LAST_CPU[0] = usage.ru_utime + usage.ru_stime  # load-independent: what the process itself computed
    return wall, usage.ru_maxrss / 1e6, text  # ru_maxrss is in kB on Linux


LAST_CPU = [0.0]


def library(workdir: Path, n: int):
    from grasplib.library import Library

    path = workdir / f"rep{n}" / "library"
    if path.is_dir():
        return Library.open(path)
    lib, secs, refused = make_replica_library(workdir / f"rep{n}", n)
    print(f"  made {n}-pose replica library in {secs:.0f} s ({refused} refused)")
    return lib


def index_bytes(lib) -> int:
    snap = lib.snapshot()
    return sum(os.path.getsize(snap.index(n).path) for n in snap.index_names)


def add_one(lib, workdir: Path, seed: int) -> str:
    """Ingest one more perturbed replica (seeded) into ``lib``; returns its grasp id."""
    from ingest.pipeline import ingest_manifest

    before = set(lib.snapshot().grasp_ids)
    d = workdir / f"add-{seed}"
    manifest = write_replica_manifest(d, 1, seed=seed)
    ingest_manifest(manifest, lib.path, progress=False, allow_outside=True)
    new = [g for g in lib.snapshot().grasp_ids if g not in before]
    if len(new) != 1:
        raise RuntimeError(f"adding one replica added {len(new)} grasps")
    return new[0]


def section_size(n: int, args, workdir: Path) -> dict:
    print(f"== {n} poses ==")
    lib = library(workdir, n)
    lp = str(lib.path)
    row = {"poses": n}
    if not args.skip_full:  # else: +1 grasp and query on the stored index
        ld = load()
        wall, rss, out = run_process(["index", "build", "--library", lp, "--force", "--json"])
        rep = json.loads(out)
        size = index_bytes(lib)
        print(f"  full build: process wall {wall:.1f} s (CPU {LAST_CPU[0]:.0f} s), build {rep['timings']['total']:.1f} s, "
              f"peak RSS {rss:.2f} GB, "
              f"index {size / 1e6:.1f} MB ({rep['n_features']} pose features; {ld})")
        print("    stages: " + ", ".join(f"{k} {v:.1f}" for k, v in rep["timings"].items()))
        row.update({"full_wall": wall, "full_build": rep["timings"]["total"], "rss_gb": rss, "full_cpu": LAST_CPU[0],
               "index_mb": size / 1e6, "load_full": ld})
    # add one grasp, then remove it again (both incremental)
    gid = add_one(lib, workdir, seed=10_000 + n + int(time.time()) % 1_000_000)  # a replica not seen before
    ld = load()
    wall_a, _, out = run_process(["index", "build", "--library", lp, "--json"])
    rep_a = json.loads(out)
    print(f"  +1 grasp: build {rep_a['timings']['total']:.2f} s (its CPU {rep_a['timings'].get('total_cpu', 0):.2f} s; "
          f"process wall {wall_a:.1f} s, CPU {LAST_CPU[0]:.1f} s), "
          f"{rep_a['bytes_written'] / 1e3:.1f} kB written, {rep_a['mode']}, {rep_a['n_segments']} segments; {ld}")
    row.update(add_build=rep_a["timings"]["total"], add_cpu=rep_a["timings"].get("total_cpu"), add_wall=wall_a, add_kb=rep_a["bytes_written"] / 1e3,
               load_add=ld)
    if QUERY_MESH.is_file() and not args.no_query:
        with tempfile.TemporaryDirectory() as out_dir:
            ld = load()
            wall_q, rss_q, _ = run_process(["query", str(QUERY_MESH), "--library", lp, "--top", "5",
                                            "--no-render", "--out", out_dir])
        print(f"  query {QUERY_MESH.stem}: process wall {wall_q:.1f} s (CPU {LAST_CPU[0]:.1f} s), peak RSS "
              f"{rss_q:.2f} GB; {ld}")
        row.update(query_wall=wall_q, load_query=ld)
    with lib.writer() as w:
        w.delete_grasp(gid)
    wall_r, _, out = run_process(["index", "build", "--library", lp, "--json"])
    print(f"  -1 grasp: build {json.loads(out)['timings']['total']:.2f} s")
    return row


def section_recall(n: int, workdir: Path, meshes: list, k: int = 5) -> None:
    """Pre-filtered retrieval against exhaustive scoring of every pose, in this process: recall@k of the
    pre-filter (it claims exactness: 1.0 expected), poses it scored, and both times (the ratio is the
    pre-filter's speed-up)."""
    from grasplib.indexdata import QueryFeatures, load_index
    from grasplib.mesh import load_mesh
    from grasplib.params import DEFAULT

    lib = library(workdir, n)
    t = time.perf_counter()
    index = load_index(lib.snapshot(), DEFAULT)
    print(f"== pre-filter recall@{k} at {n} poses (index loaded in {time.perf_counter() - t:.1f} s; {load()}) ==")
    for path in meshes:
        loaded = load_mesh(path)
        mesh = getattr(loaded, "mesh", loaded[0] if isinstance(loaded, tuple) else loaded)
        qf = QueryFeatures(mesh, None, DEFAULT, np.random.default_rng(0))
        _ = qf.tree  # built before the timing: the query pipeline builds it once for both
        t = time.perf_counter()
        fast = index.score(qf, top=k, prefilter=True)
        t_fast = time.perf_counter() - t
        t = time.perf_counter()
        full = index.score(qf, top=k, prefilter=False)
        t_full = time.perf_counter() - t
        recall = len(set(fast["pose"]) & set(full["pose"])) / k
        same = np.array_equal(fast["pose"].to_numpy(), full["pose"].to_numpy()) and np.allclose(fast["Ew"], full["Ew"])
        print(f"  {Path(path).stem}: recall@{k} {recall:.2f} (same ranking and scores: {same}), pre-filter "
              f"{t_fast:.2f} s scoring {fast.attrs['n_scored']} poses, exhaustive {t_full:.2f} s "
              f"({t_full / t_fast:.1f}x); {load()}")


def section_dask(n: int, workdir: Path) -> None:
    from grasplib.params import DEFAULT
    from index.build import RecordRegions, compute_index
    from index.distributed import connect

    lib = library(workdir, n)
    snap = lib.snapshot()
    grasps = [snap.grasps[g] for g in snap.grasp_ids]
    inputs = (list(snap.grasp_ids), [g.object_id for g in grasps], [g.region for g in grasps],
              [g.contact_points for g in grasps], [g.contact_normals for g in grasps],
              RecordRegions(snap.objects, DEFAULT), DEFAULT)
    print(f"== Dask: {n} poses, 2-worker LocalCluster vs local ==")
    ld = load()
    t = time.perf_counter()
    local, _, _ = compute_index(*inputs)
    t_local = time.perf_counter() - t
    with connect(workers=2, processes=True) as ex:
        t = time.perf_counter()
        dist, _, _ = compute_index(*inputs, executor=ex)
        t_dask = time.perf_counter() - t
    same = all(np.array_equal(local[k], dist[k]) for k in ("eps", "numerator", "denominator", "weights", "W"))
    err = float(np.max(np.abs(local["weights"] - dist["weights"]))) if len(local["weights"]) else 0.0
    print(f"  local {t_local:.1f} s, Dask {t_dask:.1f} s ({t_local / t_dask:.2f}x); identical: {same} "
          f"(max weight difference {err:.1e}); {ld}")


#: rows per run of a sampled counting stage (16 of the kernels' batches of 64 queries)
RUN = 1024


def sample_runs(order: np.ndarray, sample: int, rng) -> np.ndarray:
    """About ``sample`` rows: runs of :data:`RUN` consecutive entries of ``order`` starting at random
    multiples of RUN (without repeats), sorted."""
    n_runs = max(1, -(-len(order) // RUN))
    pick = rng.choice(n_runs, min(n_runs, max(1, sample // RUN)), replace=False)
    return np.sort(np.concatenate([order[p * RUN:(p + 1) * RUN] for p in pick]))


def section_count(n: int, sample: int, workdir: Path) -> None:
    """The counting stage of an n-pose library, on a random sample of rows, extrapolated to every row.

    Uses the n-pose replica library under ``workdir`` when it exists; otherwise the replicas' contacts are
    derived as ingest derives them without storing records (``replica_library.replica_contacts``: ingesting
    100k replicas takes longer than the counting), from the bundled captures ingested once.
    """
    from replica_library import replica_contacts, source_library

    from grasplib.counting import RangeCounter, row_thresholds, spatial_order
    from grasplib.indexdata import sample_region
    from grasplib.params import DEFAULT
    from index import weights
    from index.features import pose_feature_sets

    ld = load()
    t = time.perf_counter()
    if (workdir / f"rep{n}" / "library").is_dir():
        snap = library(workdir, n).snapshot()
        grasps = [snap.grasps[g] for g in snap.grasp_ids]
        keys_of = [(g.object_id, g.region) for g in grasps]
        points, normals = [g.contact_points for g in grasps], [g.contact_normals for g in grasps]
        how = "replica library"
    else:
        snap = source_library(workdir / "paper17").snapshot()
        cache = workdir / f"contacts{n}.npz"  # derived once per size and reused (they are seeded)
        if cache.is_file():
            z = np.load(cache)
            oids, regions = z["oids"].tolist(), z["regions"].tolist()
            points, normals = np.split(z["points"], z["offsets"][1:-1]), np.split(z["normals"], z["offsets"][1:-1])
            how = f"replica contacts derived as ingest does, not stored (cached in {cache.name})"
        else:
            oids, regions, points, normals = replica_contacts(snap, n, seed=n)
            np.savez(cache, oids=np.array(oids), regions=np.array(regions), points=np.concatenate(points),
                     normals=np.concatenate(normals), offsets=np.cumsum([0] + [len(p) for p in points]))
            how = "replica contacts derived as ingest does, not stored"
        keys_of = list(zip(oids, regions))
    t_make = time.perf_counter() - t
    feats, _, offsets = pose_feature_sets(points, normals, DEFAULT.alpha)
    del points, normals
    N = len(feats)
    print(f"== counting stage at {n} poses ({N} pose features; {how}, {t_make:.0f} s), {sample} sampled rows ==")
    c0, t = time.process_time(), time.perf_counter()
    eps, _ = weights.pose_eps_and_own(feats, offsets, DEFAULT.eps_fraction)
    t_eps, c_eps = time.perf_counter() - t, time.process_time() - c0
    # the build counts its rows in Morton order, 64 neighbouring rows sharing a traversal: the sample is runs
    # of RUN consecutive rows of that order at random places (a random scatter of rows would share nothing)
    rows = sample_runs(spatial_order(feats), sample, np.random.default_rng(0))
    thr = row_thresholds(eps, offsets)
    c0, t = time.process_time(), time.perf_counter()
    tree = RangeCounter(feats)
    t_tree, c_tree = time.perf_counter() - t, time.process_time() - c0
    tree.count(feats[rows[:64]], t=thr[rows[:64]])  # loads (or compiles) the kernel outside the timing
    c0, t = time.process_time(), time.perf_counter()
    c = tree.count(feats[rows], t=thr[rows])
    t_rows, c_rows = time.perf_counter() - t, time.process_time() - c0
    scale = N / len(rows)
    del tree
    # numerators: every region's tree, the sampled rows of its poses, extrapolated the same way
    # (the build counts all rows of one region together, in their Morton order: runs of that order per region)
    pose_of = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    key_id = {k: i for i, k in enumerate(dict.fromkeys(keys_of))}
    row_key = np.array([key_id[k] for k in keys_of])[pose_of]
    keys: dict = {}
    rng = np.random.default_rng(1)
    for k, i in key_id.items():
        rk = np.flatnonzero(row_key == i)
        keys[k] = rk[sample_runs(spatial_order(feats[rk]), max(RUN, int(round(sample * len(rk) / N))), rng)]
    t_num = c_num = t_samp = c_samp = 0.0
    for (oid, reg), rr in keys.items():
        c0, t = time.process_time(), time.perf_counter()
        region_tree = RangeCounter(sample_region(snap.objects[oid], reg, DEFAULT).feats)  # once per region
        t_samp += time.perf_counter() - t
        c_samp += time.process_time() - c0
        c0, t = time.process_time(), time.perf_counter()
        region_tree.count(feats[rr], t=thr[rr])
        t_num += time.perf_counter() - t
        c_num += time.process_time() - c0
    c_num_all = c_num * N / sum(len(r) for r in keys.values())
    total_cpu = c_eps + c_tree + c_samp + c_rows * scale + c_num_all
    print(f"  eps {t_eps:.1f} s (CPU {c_eps:.1f} s, all rows); denominator tree {t_tree:.1f} s (CPU {c_tree:.1f} s); "
          f"denominators: {len(rows)} rows in {t_rows:.1f} s (CPU {c_rows:.1f} s; mean count {c.mean():.0f}) -> all "
          f"{N} rows ~{c_rows * scale:.0f} CPU-s (extrapolated); numerators: {len(rows)} rows in {t_num:.1f} s "
          f"(CPU {c_num:.1f} s) + region samples and trees {t_samp:.1f} s (CPU {c_samp:.1f} s, once) -> all rows ~{c_num_all:.0f} CPU-s "
          f"(extrapolated); counting stage ~{total_cpu:.0f} CPU-s = {total_cpu / 3600:.2f} CPU-h, ~{total_cpu / 7200:.2f} h "
          f"on 2 idle cores (extrapolated); {ld}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1000", help="comma-separated library sizes (poses)")
    ap.add_argument("--workdir", default=None, help="where the replica libraries are kept (default: a temp dir)")
    ap.add_argument("--dask", action="store_true", help="Dask vs local on the smallest size")
    ap.add_argument("--count-at", type=int, default=0, help="counting stage at this many poses (sampled rows)")
    ap.add_argument("--count-sample", type=int, default=20000)
    ap.add_argument("--no-query", action="store_true")
    ap.add_argument("--recall", default="", help="comma-separated paper17 mesh names: pre-filter recall@5 against "
                    "exhaustive scoring at the largest size")
    ap.add_argument("--skip-full", action="store_true", help="measure +1 grasp and query on the stored index only")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",") if s]
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(args.workdir) if args.workdir else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        rows = [section_size(n, args, workdir) for n in sizes]
        if len(rows) > 1 and not args.skip_full:
            a, b = rows[0], rows[-1]
            k = math.log(b["full_build"] / a["full_build"]) / math.log(b["poses"] / a["poses"])
            kw = math.log(b["full_wall"] / a["full_wall"]) / math.log(b["poses"] / a["poses"])
            kc = math.log(b["full_cpu"] / a["full_cpu"]) / math.log(b["poses"] / a["poses"])
            print(f"growth exponent of the full build {a['poses']}-{b['poses']}: {k:.2f} (build), {kw:.2f} "
                  f"(process wall), {kc:.2f} (process CPU time)")
        if args.recall and sizes:
            section_recall(max(sizes), workdir, [REPO / "datasets" / "paper17" / "meshes" / f"{m}.obj"
                                                 for m in args.recall.split(",")])
        if args.dask and sizes:
            section_dask(min(sizes), workdir)
        if args.count_at:
            section_count(args.count_at, args.count_sample, workdir)
    return 0


if __name__ == "__main__":
    sys.exit(main())

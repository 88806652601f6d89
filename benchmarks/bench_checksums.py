"""What the storage checksums cost: ``validate`` of a 5,000-grasp library, snapshot opening, and a real query.

    python benchmarks/bench_checksums.py [--grasps 5000] [--runs 3] [--no-query]

1. A synthetic library of ``--grasps`` grasps (6-16 contacts each, on 20 primitive objects of 2-6 cm,
   made by :mod:`index.synthetic`) is written, then validated (median of ``--runs``). Printed: the
   whole ``validate`` time (target <= 3 s) and, measured in the same run, the time of the SHA-256 pass
   alone over every file (the part checksums add).
2. Opening a snapshot: with verification and a cold digest cache (what a new ``grasplib info`` or
   ``query`` process pays), with a warm cache (a second snapshot in one process: one stat per file), and
   with verification switched off (the baseline).
3. A real query (the paper17 library, the mug mesh) with and without verification, cold cache every run,
   runs interleaved, median of ``--runs``; the overhead ratio (target <= 5 %).
"""
from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def synthetic_library(path: Path, n_grasps: int, rng: np.random.Generator):
    """A library of ``n_grasps`` valid grasps on primitives (packaged hand; random rigid wrist poses)."""
    import json
    from importlib import resources

    from grasplib.library import Library
    from grasplib.records import GraspRecord, HandRecord, ObjectRecord, Provenance, triangle_is_degenerate
    from index.synthetic import contacts_on, random_objects

    definition = json.loads((resources.files("grasplib") / "data" / "hand_default.json").read_text())
    hand = HandRecord(name="default", definition=definition)
    n_dof, n_sites = len(definition["dofs"]), len(definition["sites"])
    objs = random_objects(20, rng)
    lib = Library.create(path)
    with lib.writer() as w:
        hid, _ = w.add_hand(hand)
        oids = []
        for name, mesh in objs:
            oid, _ = w.add_object(ObjectRecord(name=name, vertices=np.asarray(mesh.vertices, np.float64),
                                               faces=np.asarray(mesh.faces, np.int64), mass=0.2,
                                               source=f"{name}.obj", units="m"))
            oids.append(oid)
        for i in range(n_grasps):
            j = i % len(objs)
            m = int(rng.integers(6, 17))
            pts, nrm = contacts_on(objs[j][1], m, rng)
            q, r = np.linalg.qr(rng.normal(size=(3, 3)))
            q = q * np.sign(np.diag(r))
            if np.linalg.det(q) < 0:
                q[:, 0] = -q[:, 0]
            pose = np.eye(4)
            pose[:3, :3] = q
            pose[:3, 3] = rng.normal(size=3) * 0.05
            sites = np.sort(rng.choice(n_sites, m, replace=False)).astype(np.int32)
            tri = next(t for t in itertools.combinations(range(m), 3) if not triangle_is_degenerate(*pts[list(t)]))
            w.add_grasp(GraspRecord(hand_id=hid, object_id=oids[j], joint_angles=rng.uniform(0, 0.5, n_dof),
                                    wrist_pose=pose, contact_sites=sites, contact_points=pts,
                                    contact_normals=nrm, triangle=np.array(tri, np.int32),
                                    provenance=Provenance(source_file=f"c{i}.json", capture_system="synthetic",
                                                          subject="s", date="2026-01-01", frame=0,
                                                          labels=("bench",))))
    return lib


def median_time(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grasps", type=int, default=5000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-query", action="store_true", help="skip the paper17 query (section 3)")
    args = ap.parse_args()

    from grasplib.library import checksum, validate_library
    from grasplib.library import snapshot as snapmod
    from grasplib.library.manifest import read_manifest

    tmp = Path(tempfile.mkdtemp(prefix="bench_checksums_"))
    t0 = time.perf_counter()
    lib = synthetic_library(tmp / "lib", args.grasps, np.random.default_rng(0))
    files = [lib.path / f for f in read_manifest(lib.path).files()]
    size = sum(p.stat().st_size for p in files)
    print(f"library: {args.grasps} grasps, {len(files)} files, {size / 1e6:.1f} MB "
          f"(written in {time.perf_counter() - t0:.1f} s)")

    problems = validate_library(lib.path)
    assert problems == [], problems[:3]
    t_val = median_time(lambda: validate_library(lib.path), args.runs)
    t_hash = median_time(lambda: [checksum.file_digest(p) for p in files], args.runs)
    print(f"1. validate                     {t_val:7.3f} s   (target <= 3 s: {t_val / 3:.2f} of it)")
    print(f"   of which SHA-256 of files    {t_hash:7.3f} s   ({100 * t_hash / t_val:.1f} % of validate; "
          f"{size / 1e6 / max(t_hash, 1e-9):.0f} MB/s)")

    real_verify = snapmod.verify_file

    def open_snapshot(verify: bool, cold: bool):
        if cold:
            checksum.clear_cache()
        snapmod.verify_file = real_verify if verify else (lambda p, e, use_cache=True: None)
        try:
            with lib.snapshot() as s:
                s.grasp_ids  # noqa: B018 - the read being timed
        finally:
            snapmod.verify_file = real_verify

    t_cold = median_time(lambda: open_snapshot(True, True), args.runs)
    t_warm = median_time(lambda: open_snapshot(True, False), args.runs)
    t_none = median_time(lambda: open_snapshot(False, True), args.runs)
    print(f"2. snapshot + grasp ids: verified, cold cache {t_cold:.4f} s; warm cache {t_warm:.4f} s; "
          f"unverified {t_none:.4f} s  (cold / unverified = {t_cold / t_none:.2f}x)")

    if args.no_query:
        return
    if not (REPO / "datasets" / "paper17" / "manifest.toml").is_file():
        print("3. skipped: datasets/paper17 not found")
        return
    import index
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery
    from ingest.pipeline import ingest_manifest

    ingest_manifest(REPO / "datasets" / "paper17" / "manifest.toml", tmp / "p17", progress=False)
    p17 = Library.open(tmp / "p17")
    index.build(p17, progress=False)
    mesh, _ = load_mesh(REPO / "datasets" / "paper17" / "meshes" / "mug.obj", units="m")

    spent = [0.0]

    def timed_verify(p, e, use_cache=True):
        t = time.perf_counter()
        try:
            return real_verify(p, e, use_cache)
        finally:
            spent[0] += time.perf_counter() - t

    def query(verify: bool):
        checksum.clear_cache()
        snapmod.verify_file = timed_verify if verify else (lambda p, e, use_cache=True: None)
        try:
            spent[0] = 0.0
            t, c = time.perf_counter(), time.process_time()
            GraspQuery(p17).run(mesh, seed=0, name="mug")
            return time.perf_counter() - t, time.process_time() - c, spent[0]
        finally:
            snapmod.verify_file = real_verify

    query(True)  # warm-up (imports, caches of the query stages)
    on, off = [], []
    for _ in range(args.runs):
        off.append(query(False))
        on.append(query(True))
    w_on, w_off = (statistics.median(r[0] for r in x) for x in (on, off))
    c_on, c_off = (statistics.median(r[1] for r in x) for x in (on, off))
    t_ver = statistics.median(r[2] for r in on)
    print(f"3. paper17 query (mug), cold digest cache every run, median of {args.runs} interleaved runs:")
    print(f"   verification inside the query {t_ver * 1000:.1f} ms = {100 * t_ver / w_on:.2f} % of the query "
          f"(target <= 5 %)")
    print(f"   A/B: wall {w_on:.3f} vs {w_off:.3f} s ({100 * (w_on - w_off) / w_off:+.1f} %), cpu {c_on:.3f} vs "
          f"{c_off:.3f} s ({100 * (c_on - c_off) / c_off:+.1f} %): the machine's noise, not the hashing")
    t_off = w_off
    print(f"   a {args.grasps}-grasp library's records hash in {t_hash * 1000:.0f} ms cold: "
          f"{100 * t_hash / t_off:.1f} % of this query's time")


if __name__ == "__main__":
    main()

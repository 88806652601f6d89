"""Write and read 10k grasps through grasplib.library, against a naive one-HDF5-group-per-record baseline
measured in the same run. Prints times and ratios (baseline / library).

    /work/venv/bin/python benchmarks/bench_library.py [--grasps 10000]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplib.library import Library  # noqa: E402
from grasplib.library.synthetic import make_grasp, make_hand, make_object  # noqa: E402
from grasplib.records import GraspRecord, Provenance  # noqa: E402


def naive_write(path, grasps):
    with h5py.File(path, "w") as f:
        for g in grasps:
            grp = f.create_group(g.id)
            for name in ("joint_angles", "wrist_pose", "contact_sites", "contact_points", "contact_normals",
                         "triangle"):
                grp[name] = getattr(g, name)
            for name in ("hand_id", "object_id", "region"):
                grp[name] = getattr(g, name)
            for k, v in g.provenance.to_dict().items():
                grp[f"prov_{k}"] = v if k != "labels" else ",".join(v)


def naive_read(path):
    out = {}
    with h5py.File(path, "r") as f:
        for gid, grp in f.items():
            s = {k: grp[k][()] for k in grp}
            dec = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in s.items()}
            prov = Provenance(source_file=dec["prov_source_file"], capture_system=dec["prov_capture_system"],
                              subject=dec["prov_subject"], date=dec["prov_date"], frame=int(dec["prov_frame"]),
                              labels=tuple(dec["prov_labels"].split(",")))
            out[gid] = GraspRecord(dec["hand_id"], dec["object_id"], s["joint_angles"], s["wrist_pose"],
                                   s["contact_sites"], s["contact_points"], s["contact_normals"], s["triangle"],
                                   dec["region"], prov)
    return out


def best(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--grasps", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    tmp = Path(tempfile.mkdtemp(prefix="bench_library_"))
    hand, obj = make_hand(), make_object(rng, n_faces=16000)
    hid, oid = hand.id, obj.id
    grasps = [make_grasp(rng, hid, oid, m=int(rng.integers(3, 20))) for _ in range(args.grasps)]
    n = len(grasps)

    def lib_write():
        path = tmp / f"lib-{time.perf_counter_ns()}"
        lib = Library.create(path)
        with lib.writer() as w:
            w.add_hand(hand)
            w.add_object(obj)
            for g in grasps:
                w.add_grasp(g)
        return lib

    t_lib_w, lib = best(lib_write, args.repeats)
    # the library's own work without the per-record validation of records.py (commit only)
    lib2 = Library.create(tmp / "commit-only")
    with lib2.writer() as w:
        w.add_hand(hand)
        w.add_object(obj)
        for g in grasps:
            w.add_grasp(g)
        t0 = time.perf_counter()
    t_commit = time.perf_counter() - t0

    def lib_read():
        with lib.snapshot() as s:
            return s.grasps

    t_lib_r, got = best(lib_read, args.repeats)
    assert len(got) == n

    def lib_ids():
        with lib.snapshot() as s:
            return s.grasp_ids

    t_lib_ids, _ = best(lib_ids, args.repeats)

    def lib_cols():
        with lib.snapshot() as s:
            return s.grasp_columns()

    t_lib_c, _ = best(lib_cols, args.repeats)

    def lib_random():
        with lib.snapshot() as s:
            ids = s.grasp_ids
            pick = rng.choice(len(ids), 100, replace=False)
            g = s.grasps
            return [g[ids[i]] for i in pick]

    t_lib_rand, _ = best(lib_random, args.repeats)

    naive_path = tmp / "naive.h5"
    t_naive_w, _ = best(lambda: naive_write(naive_path, grasps), 1)
    t_naive_r, back = best(lambda: naive_read(naive_path), 1)
    assert len(back) == n
    size_lib = sum(p.stat().st_size for p in (lib.path / "segments").iterdir())
    size_naive = naive_path.stat().st_size

    print(f"{n} grasps ({sum(len(g.contact_sites) for g in grasps)} contacts), one 16k-face object")
    print(f"{'':34s}{'library':>10s}{'naive':>10s}{'ratio':>8s}")
    print(f"{'write (incl. validation) s':34s}{t_lib_w:10.3f}{t_naive_w:10.3f}{t_naive_w / t_lib_w:8.1f}x")
    print(f"{'  of which commit (HDF5 + fsync) s':34s}{t_commit:10.3f}{t_naive_w:10.3f}{t_naive_w / t_commit:8.1f}x")
    print(f"{'read all records s':34s}{t_lib_r:10.3f}{t_naive_r:10.3f}{t_naive_r / t_lib_r:8.1f}x")
    print(f"{'read columns only s':34s}{t_lib_c:10.3f}{t_naive_r:10.3f}{t_naive_r / t_lib_c:8.1f}x")
    print(f"{'snapshot + grasp_ids s':34s}{t_lib_ids:10.4f}")
    print(f"{'snapshot + 100 random records s':34s}{t_lib_rand:10.3f}")
    print(f"{'size MB':34s}{size_lib / 1e6:10.1f}{size_naive / 1e6:10.1f}{size_naive / size_lib:8.1f}x")


if __name__ == "__main__":
    main()

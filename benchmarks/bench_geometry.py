"""Speed of the geometry foundations, each against a baseline measured in the same run.

Run: ``/work/venv/bin/python benchmarks/bench_geometry.py [--ycb PATH_TO_OBJ]``. Prints medians of repeats and
ratios; nothing is asserted (times depend on the machine and its load).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh

from grasplib.features import object_features, pair_features
from grasplib.geometry import kabsch, random_rotation
from grasplib.mesh import load_mesh
from grasplib.proximity import PointField, SurfaceQuery, VoxelField
from grasplib.sampling import sample_oriented_points

YCB = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ycb" / "025_mug" / "textured.obj"


def timeit(fn, repeat=5):
    fn()  # warm up (allocator, caches)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def probe():
    a = np.random.default_rng(0).random((600, 600))
    return timeit(lambda: a @ a, 3)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ycb", type=Path, default=YCB)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"probe (600x600 matmul): {probe() * 1e3:.1f} ms")

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.0829)  # 863 cm^2 as in building-blocks.md
    density = 100 / 1e-4
    for mode in ("face", "smooth"):
        t = timeit(lambda: sample_oriented_points(sphere, density, rng, normals=mode))
        t_tm = timeit(lambda: sphere.sample(round(density * sphere.area)))
        print(f"sample {round(density * sphere.area)} points, normals={mode}: {t * 1e3:.1f} ms "
              f"(trimesh.sample.sample_surface, no normals: {t_tm * 1e3:.1f} ms)")
    pts = sample_oriented_points(sphere, density, rng)
    base = timeit(lambda: np.linalg.norm(pts.points[rng.integers(0, len(pts), 1_000_000)], axis=1))
    for dt in (np.float64, np.float32):
        t = timeit(lambda: object_features(pts.points, pts.normals, 1_000_000, rng, 0.01, dtype=dt))
        print(f"1M object features {np.dtype(dt).name}: {t * 1e3:.1f} ms  ({t / base:.1f}x a 1M gather+norm)")
    i, j = rng.integers(0, len(pts), (2, 200_000))
    p1, n1, p2, n2 = pts.points[i], pts.normals[i], pts.points[j], pts.normals[j]

    def naive():  # arccos of normalised dot products: less accurate near 0 and pi
        v = p2 - p1
        d = np.maximum(np.linalg.norm(v, axis=1), 1e-300)
        return np.arccos(np.clip((n1 * v).sum(1) / d, -1, 1)), np.arccos(np.clip((-n2 * v).sum(1) / d, -1, 1))

    t = timeit(lambda: pair_features(p1, n1, p2, n2, 0.01))
    print(f"pair_features 200k: {t * 1e3:.1f} ms (naive arccos: {timeit(naive) * 1e3:.1f} ms)")

    R = random_rotation(rng, 100_000)
    A = rng.standard_normal((100_000, 3, 3))
    B = np.matmul(A, np.swapaxes(R, 1, 2))
    t = timeit(lambda: kabsch(A, B), 3)
    print(f"kabsch: {1e5 / t:.3g} transforms/s")

    if args.ycb.is_file():
        mesh, _ = load_mesh(args.ycb)
        print(f"mesh {args.ycb.parent.name}: {len(mesh.faces)} faces, watertight={mesh.is_watertight}")
        t_build = timeit(lambda: SurfaceQuery(mesh), 3)
        sq = SurfaceQuery(mesh)
        near = mesh.sample(5000) + rng.normal(size=(5000, 3)) * 0.005
        lo, hi = mesh.bounds
        box = lo - 0.2 * (hi - lo) + rng.random((5000, 3)) * 1.4 * (hi - lo)
        print(f"SurfaceQuery build: {t_build * 1e3:.0f} ms")
        for name, x in (("near (5 mm noise)", near), ("bbox x1.4", box)):
            t_sq = timeit(lambda: sq.closest(x), 3)
            t_tm = timeit(lambda: trimesh.proximity.closest_point(mesh, x[:1000]), 1) * len(x) / 1000
            t_sd = timeit(lambda: sq.signed_distance(x), 3)
            t_ct = timeit(lambda: mesh.contains(x[:1000]), 1) * len(x) / 1000
            t_cl = timeit(lambda: sq.signed_distance(x, clip=0.01), 3)
            print(f"  closest {name}: {len(x) / t_sq:,.0f} pts/s vs trimesh.proximity {len(x) / t_tm:,.0f} "
                  f"({t_tm / t_sq:.1f}x); signed_distance {len(x) / t_sd:,.0f} pts/s "
                  f"(clip=1 cm: {len(x) / t_cl:,.0f}) vs trimesh.contains (sign only) {len(x) / t_ct:,.0f}")
        op = sample_oriented_points(mesh, density, rng)
        pf = PointField(op.points, op.normals)
        x = np.concatenate([near] * 200)
        t_pf = timeit(lambda: pf.signed_distance(x, distance_upper_bound=0.01), 3)
        t_pf2 = timeit(lambda: pf.signed_distance(x), 3)
        print(f"PointField signed_distance 1M: {t_pf * 1e3:.0f} ms with a 1 cm bound, {t_pf2 * 1e3:.0f} ms without")
        t_vb = timeit(lambda: VoxelField(op.points, op.normals), 3)
        vf = VoxelField(op.points, op.normals)
        t_vf = timeit(lambda: vf.signed_distance(x), 3)
        exact = sq.signed_distance(near)
        err_pf = np.abs(pf.signed_distance(near) - exact)
        err_vf = np.abs(vf.signed_distance(near) - exact)
        print(f"VoxelField (1.5 mm): build {t_vb * 1e3:.0f} ms, 1M queries {t_vf * 1e3:.0f} ms "
              f"({t_pf / t_vf:.0f}x faster than PointField with bound)")
        print(f"  |error| vs exact, p50/p95 mm: PointField {np.percentile(err_pf, 50) * 1e3:.3f}/"
              f"{np.percentile(err_pf, 95) * 1e3:.3f}, VoxelField {np.percentile(err_vf, 50) * 1e3:.3f}/"
              f"{np.percentile(err_vf, 95) * 1e3:.3f}")
    else:
        print(f"(no YCB mesh at {args.ycb}: proximity benchmarks skipped)")


if __name__ == "__main__":
    main()

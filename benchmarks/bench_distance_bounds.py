"""Per-point cost of the pruning's certain distance bounds (grasplib.proximity.DistanceBounds) on a YCB scan.

    python benchmarks/bench_distance_bounds.py [--scan 048_hammer] [--points 2000000] [--repeats 5]

Points like the pruning's capsule-axis points: the scan's vertices moved up to 4 cm in random directions, a
fraction of them (``--off``: 10 % and 60 %; the grid's margin is 2 voxels, so a hand's points away from the
object are off it) moved off the voxel grid. Times ``sd_interval`` and ``bounds`` (best of ``--repeats``, CPU seconds of
this thread) against a baseline run in the same process: the session-5 composition (the side and bound
gathered on the in-grid points only, then ``sd_interval`` made of them by two ``np.where`` passes), and checks
that both give the same numbers (bit for bit). Prints ns a point and the ratios.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
YCB = REPO.parent / "shared" / "datasets" / "ycb"


def session5_bounds(db, x):
    """The session-5 ``bounds`` + ``sd_interval`` (the baseline; the same values as the current code)."""
    from grasplib.proximity import _LOOKUP_CHUNK

    side = np.ones(len(x), np.int8)
    lower = np.empty(len(x))
    d = db.dims
    sx, sy = float(db._strides[0]), float(db._strides[1])
    for s in range(0, len(x), _LOOKUP_CHUNK):
        xb = x[s:s + _LOOKUP_CHUNK]
        u = xb - db.origin
        u /= db.cell
        np.floor(u, out=u)
        c0, c1, c2 = u[:, 0], u[:, 1], u[:, 2]
        ingrid = (c0 >= 0) & (c0 < d[0]) & (c1 >= 0) & (c1 < d[1]) & (c2 >= 0) & (c2 < d[2])
        flat = (c0[ingrid] * sx + c1[ingrid] * sy + c2[ingrid]).astype(np.int64)
        sb, lb = side[s:s + _LOOKUP_CHUNK], lower[s:s + _LOOKUP_CHUNK]
        sb[ingrid] = db._side[flat]
        lb[ingrid] = db._lower[flat]
        off = ~ingrid
        if off.any():
            gap = np.maximum(np.maximum(db._lo - xb[off], xb[off] - db._hi), 0.0)
            lb[off] = np.sqrt(np.einsum("ij,ij->i", gap, gap))
    return side, lower


def session5_interval(db, x):
    side, lower = session5_bounds(db, x)
    return np.where(side > 0, lower, -np.inf), np.where(side < 0, -lower, np.inf)


def best_cpu(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t = time.thread_time()
        out = fn()
        best = min(best, time.thread_time() - t)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scan", default="048_hammer")
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--off", default="0.1,0.6", help="fractions of the points off the voxel grid (one run each)")
    a = ap.parse_args(argv)
    from grasplib.mesh import load_mesh
    from grasplib.proximity import DistanceBounds, SurfaceQuery

    mesh, _ = load_mesh(YCB / a.scan / "textured.obj", units="m")
    db = DistanceBounds(SurfaceQuery(mesh))
    rows = []
    for frac in (float(f) for f in a.off.split(",")):
        rng = np.random.default_rng(0)
        v = np.asarray(mesh.vertices)
        x = v[rng.integers(0, len(v), a.points)]
        step = rng.normal(size=x.shape)
        step *= rng.uniform(0, 0.04, (len(x), 1)) / np.linalg.norm(step, axis=1, keepdims=True)
        x += step
        far = rng.random(len(x)) < frac
        x[far] += rng.choice([-1.0, 1.0], (int(far.sum()), 3)) * 0.5  # off the grid
        print(f"{a.scan}: {len(x):,} points ({frac:.0%} off the grid), grid {db.dims.tolist()} "
              f"({len(db._side):,} cells), load {os.getloadavg()[0]:.2f}")
        for name, new, old in (("sd_interval", lambda: db.sd_interval(x), lambda: session5_interval(db, x)),
                               ("bounds", lambda: db.bounds(x), lambda: session5_bounds(db, x))):
            t_old = t_new = np.inf  # interleaved, best of each: other jobs' load falls on both alike
            for _ in range(a.repeats):
                t, r_old = best_cpu(old, 1)
                t_old = min(t_old, t)
                t, r_new = best_cpu(new, 1)
                t_new = min(t_new, t)
            same = all(np.array_equal(p, q, equal_nan=True) for p, q in zip(r_old, r_new))
            rows.append((name, t_old, t_new, same))
            print(f"  {name:12s} session 5 {1e9 * t_old / len(x):6.1f} ns/pt   now {1e9 * t_new / len(x):6.1f} "
                  f"ns/pt   now / session 5 {t_new / t_old:.2f}   same values: {same}")
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())

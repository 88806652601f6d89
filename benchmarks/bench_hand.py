"""Speed of the hand model: batched FK / sites / skin / Jacobians against a per-pose Python loop.

Run: python benchmarks/bench_hand.py [--n 10000]. Prints seconds and the speed-up over the loop baseline
measured in the same run (the loop is timed on a subset and scaled to n).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from grasplib.geometry import random_rigid
from grasplib.hand import load_hand


def best(fn, repeat=3):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--loop", type=int, default=300, help="poses timed in the per-pose loop baseline")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    hand = load_hand()
    lo, hi = hand.limits.T
    q = lo + (hi - lo) * rng.random((args.n, hand.n_dof))
    wrist = random_rigid(rng, size=args.n)
    m = min(args.loop, args.n)

    cases = {
        "segment_frames": lambda x, w: hand.segment_frames(x, w),
        "sites": lambda x, w: hand.sites(x, w),
        "skin": lambda x, w: hand.skin(x, w),
        "site_jacobian": lambda x, w: hand.site_jacobian(x, w),
    }
    print(f"hand: {hand}")
    print(f"{'operation':<16s} {'batched n=' + str(args.n):>16s} {'loop (scaled)':>14s} {'speed-up':>9s} "
          f"{'per pose':>10s}")
    for name, fn in cases.items():
        tb = best(lambda: fn(q, wrist))
        tl = best(lambda: [fn(q[i], wrist[i]) for i in range(m)], repeat=1) * args.n / m
        print(f"{name:<16s} {tb:14.3f} s {tl:12.3f} s {tl / tb:8.1f}x {1e6 * tb / args.n:8.2f} us")


if __name__ == "__main__":
    main()

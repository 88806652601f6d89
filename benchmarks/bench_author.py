"""Authoring speed: CPU seconds per authored grasp (and how many pass the validity check), default Params
against a baseline run in the same process (the k-d tree fast field and the finer thumb search of before).

    python benchmarks/bench_author.py [--objects 2] [--families bottle,ellipsoid,tool]

Authors every planned grasp on the first ``--objects`` generated objects of each family
(:mod:`grasplib.author.families`, seed 0), once with each setting, and prints CPU s / grasp (process time,
one thread: the machine is shared, wall time is not a measure here), valid counts and the ratio.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run(params, objects, hand) -> tuple[float, int, int]:
    from grasplib.author import author_grasp, check_authored
    from grasplib.author.families import plan_grasps
    from grasplib.errors import AuthorError
    from grasplib.proximity import CompoundDistance, SurfaceQuery

    cpu, n, valid = 0.0, 0, 0
    for obj in objects:
        t = time.process_time()
        dist = CompoundDistance(obj.mesh, params.author_sample_density, params.author_field_bound,
                                params.author_field_cell)
        surface = SurfaceQuery(obj.mesh)
        for p in plan_grasps(obj):
            try:
                q, w, _ = author_grasp(hand, obj.mesh, p.point, p.approach, p.finger, p.posture, params,
                                       distance=dist, aim=p.aim)
                valid += check_authored(hand, q, w, surface, params).valid
            except AuthorError:
                pass
            n += 1
        cpu += time.process_time() - t
    return cpu, n, valid


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=2, help="objects per family (default 2)")
    ap.add_argument("--families", default="bottle,ellipsoid,tool,box", help="comma-separated families")
    args = ap.parse_args(argv)
    from grasplib.author.families import make_object
    from grasplib.hand import load_hand
    from grasplib.params import DEFAULT

    hand = load_hand()
    objects = [make_object(f, i) for f in args.families.split(",") for i in range(args.objects)]
    baseline = DEFAULT.replace(author_field_cell=0.0, author_thumb_grid=13, author_thumb_curl_grid=7,
                               author_thumb_refine=8)
    rows = []
    for name, p in (("baseline (k-d tree field, thumb grid 13/7/8)", baseline), ("default", DEFAULT)):
        cpu, n, valid = run(p, objects, hand)
        rows.append((name, cpu / max(n, 1), n, valid))
        print(f"{name:<46} {cpu / max(n, 1):6.2f} CPU s/grasp  {valid}/{n} valid", flush=True)
    print(f"speed-up x{rows[0][1] / rows[1][1]:.2f} (same grasps, same process)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

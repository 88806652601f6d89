"""The rank stage's Ferrari-Canny epsilons: hulls computed, CPU and wall, against main's way in the same process.

    python benchmarks/bench_rank_epsilon.py [--library DIR] [--scans all|ID,ID] [--repeats 2]

Runs each query once (the unseen YCB scans of ``bench_realism``, task hold, top 5) up to the rank stage, keeps a
copy of what the rank stage is given, and re-runs only the rank stage on fresh copies under these variants:

- ``main``: no ray-shooting bounds (``pipeline._EPS_RAY_STEPS = 0``), qhull with scipy's default options
  (``wrench._QHULL_EXTRA = ""``), twins of kept candidates not skipped, the runner-up's hull prefetched in
  the helper thread (session 5's rank);
- ``Q5``: main plus qhull's ``Q5`` (no outer-plane check: bit-identical facets);
- ``rays``: Q5 plus the ray-shooting LP bounds;
- ``rays+twins``: rays plus skipping the hulls of twins of kept candidates, and no runner-up started ahead
  when one slot of the top is left (the default now);
- ``.. no prefetch``: the default with :meth:`_Hulls.prefetch` doing nothing (every hull computed when asked).

Per variant: hulls computed (and those computed in the helper thread but never asked for), the rank's CPU
seconds (process CPU: both threads) and wall, summed over the scans, with ratios to ``main``; and whether the
returned candidates (source grasp, order, wrist pose, epsilon bit for bit) and the labels of the dropped ones
(``dropped_at``, as a set) are those of ``main``. Quote the load (printed) beside the figures: the wall depends on it, the CPU much less.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_realism as br  # noqa: E402

from grasplib.evaluate import wrench  # noqa: E402
from grasplib.library import Library  # noqa: E402
from grasplib.mesh import load_mesh  # noqa: E402
from grasplib.params import DEFAULT  # noqa: E402
from grasplib.query import GraspQuery, pipeline  # noqa: E402

FAMILIES = Path.home() / ".cache" / "grasplib" / "families-v1-seed0" / "library"


def _variants():
    steps = pipeline._EPS_RAY_STEPS
    return [("main", dict(steps=0, extra="", twins=False, prefetch=True)),
            ("Q5", dict(steps=0, extra="Q5", twins=False, prefetch=True)),
            ("rays", dict(steps=steps, extra="Q5", twins=False, prefetch=True)),
            ("rays+twins", dict(steps=steps, extra="Q5", twins=True, prefetch=True)),
            (".. no prefetch", dict(steps=steps, extra="Q5", twins=True, prefetch=False))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", default=str(FAMILIES))
    ap.add_argument("--scans", default="all", help="comma-separated scan ids, or all (the unseen scans)")
    ap.add_argument("--repeats", type=int, default=2, help="rank runs per variant and scan (the fastest counts)")
    a = ap.parse_args(argv)
    lib = Library.open(a.library)
    seen = br.seen_scans()
    items = [s for s in br.scans() if s["id"] not in seen]
    if a.scans != "all":
        want = set(a.scans.split(","))
        items = [s for s in items if s["id"] in want]
    gq = GraspQuery(lib, DEFAULT, task="hold", top=5)
    captured = []
    orig_rank = pipeline.GraspQuery._rank

    def capture(self, cands, poses, meta, shape, task_obj, P, timings):
        captured.append((self, copy.deepcopy((cands, poses, meta, timings)), (shape, task_obj, P)))
        return orig_rank(self, cands, poses, meta, shape, task_obj, P, timings)

    pipeline.GraspQuery._rank = capture
    for s in items:
        mesh, _ = load_mesh(s["path"], units="m")
        gq.run(mesh, mass=s["mass"], name=s["id"])
    pipeline.GraspQuery._rank = orig_rank

    computed, asked = [], []
    orig_hull, orig_get, orig_prefetch = wrench.hull_epsilon, pipeline._Hulls.get, pipeline._Hulls.prefetch
    orig_by = pipeline._by_epsilon

    def without_twins(low, tier, full, keep, hulls=None, has_twin=None, last=None):
        return orig_by(low, tier, full, keep, hulls)

    def counted_hull(w):
        computed.append(w.tobytes())
        return orig_hull(w)

    def counted_get(self, w):
        asked.append(w.tobytes())
        return orig_get(self, w)

    wrench.hull_epsilon = counted_hull
    pipeline._Hulls.get = counted_get
    print(f"{len(captured)} queries ({Path(a.library).name}), load {os.getloadavg()[0]:.2f}", flush=True)
    rows, answers = [], {}
    for name, v in _variants():
        pipeline._EPS_RAY_STEPS = v["steps"]
        wrench._QHULL_EXTRA = v["extra"]
        pipeline._Hulls.prefetch = orig_prefetch if v["prefetch"] else (lambda self, w: None)
        pipeline._by_epsilon = orig_by if v["twins"] else without_twins
        cpu = wall = 0.0
        n_hulls = n_wasted = 0
        out = []
        for self, mutable, fixed in captured:
            best = None
            for _ in range(a.repeats):
                cands, poses, meta, timings = copy.deepcopy(mutable)
                computed.clear()
                asked.clear()
                c0, t0 = time.process_time(), time.perf_counter()
                res = orig_rank(self, cands, poses, meta, *fixed, timings)
                c1, t1 = time.process_time() - c0, time.perf_counter() - t0
                time.sleep(0.2)  # a hull left running in the helper thread finishes (counted, not timed)
                if best is None or c1 < best[0]:
                    best = (c1, t1, len(computed), len(set(computed) - set(asked)))
            cpu, wall = cpu + best[0], wall + best[1]
            n_hulls, n_wasted = n_hulls + best[2], n_wasted + best[3]
            out.append(([(c.grasp_id, c.rank, c.wrist_pose.tobytes(), c.check["epsilon"]) for c in res.candidates],
                        sorted((c.grasp_id, c.retrieval_rank, c.dropped_at) for c in res.dropped)))
        answers[name] = out
        rows.append((name, n_hulls, n_wasted, cpu, wall))
        print(f"  {name:18s} hulls {n_hulls:4d} (never asked for {n_wasted:3d})  rank CPU {cpu:6.2f} s  "
              f"wall {wall:6.2f} s  load {os.getloadavg()[0]:.2f}", flush=True)
    base = rows[0]
    print("ratios to main (hulls, CPU, wall); same answers as main:")
    for name, n, _, cpu, wall in rows:
        same_top = all(x[0] == y[0] for x, y in zip(answers[name], answers["main"]))
        same_drop = all(x[1] == y[1] for x, y in zip(answers[name], answers["main"]))
        print(f"  {name:18s} {n / base[1]:.3f}  {cpu / base[3]:.3f}  {wall / base[4]:.3f}   returned: {same_top}  "
              f"dropped ones' labels: {same_drop}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

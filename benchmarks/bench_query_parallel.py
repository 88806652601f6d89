"""The query's final check and score in threads against one thread, on the candidates of real queries.

    python benchmarks/bench_query_parallel.py [--library DIR] [--scans 022_windex_bottle,...] [--runs 3]
                                              [--workers 2]

For each YCB scan (``../shared/datasets/ycb``) it runs the query once (``top 5``, task hold, the scan's
mass), takes every candidate it refined (returned and dropped: those are what the check and the score see),
and then times, alternating ``--runs`` times, :func:`grasplib.evaluate.check_grasps` and
:func:`grasplib.query.score.score_candidates` over them with one thread and with ``--workers``; it prints the
median wall and the process CPU (user + system: the second thread's included) of each, the ratio threaded /
serial, and the load average. The results must be identical (checked: every verdict and measured value of the
check, every Q, alpha and contact of the score); the script fails otherwise.

``refine``: the contact IK and the settling of the same candidates (from their captured angles and aligned
wrists) in one call against ``--workers`` parts in as many threads (``params.refine_parts``, an opt-in: the
parts' values may differ from the whole batch's by round-off; the largest difference is printed, not
required to be 0). All the candidates of a query are refined at once here, the query refines them batch by
batch.

The library defaults to the families library (``~/.cache/grasplib/families-v1-seed0/library``).
"""
from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
YCB = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared")) / "datasets" / "ycb"
FAMILIES = Path.home() / ".cache" / "grasplib" / "families-v1-seed0" / "library"
DEFAULT_SCANS = "022_windex_bottle,035_power_drill,011_banana"


def _timed(fn):
    """(result, wall s, process CPU s) of ``fn()``."""
    c, t = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def _same_checks(a, b) -> bool:
    return all(x.to_dict() == y.to_dict() and np.array_equal(x.contact_points, y.contact_points)
               and np.array_equal(x.contact_patch, y.contact_patch) for x, y in zip(a, b)) and len(a) == len(b)


def _same_scores(a, b) -> bool:
    return len(a) == len(b) and all(
        (x.Q == y.Q or (np.isnan(x.Q) and np.isnan(y.Q))) and np.array_equal(x.alphas, y.alphas)
        and np.array_equal(x.sites, y.sites) and np.array_equal(x.points, y.points) for x, y in zip(a, b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--library", default=str(FAMILIES))
    ap.add_argument("--scans", default=DEFAULT_SCANS)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    from grasplib._threads import in_threads
    from grasplib.evaluate import check_grasps
    from grasplib.library import Library
    from grasplib.mesh import centre_of_mass, load_mesh
    from grasplib.params import DEFAULT
    from grasplib.query import GraspQuery
    from grasplib.query.pipeline import candidate_tasks
    from grasplib.query.refine import refine, settle
    from grasplib.query.score import score_candidates
    from grasplib.tasks import builtin_task

    masses = {r["id"]: float(r["mass_kg"]) for r in csv.DictReader(open(YCB / "objects.csv", newline=""))}
    lib = Library.open(args.library)
    snap = lib.snapshot()
    gq = GraspQuery(lib, DEFAULT, task="hold", top=5)
    P = DEFAULT
    ok = True
    diff = {}
    print(f"library {args.library}; {args.workers} workers against 1; {args.runs} alternating runs, medians")
    for sid in args.scans.split(","):
        mesh, _ = load_mesh(YCB / sid / "textured.obj", units="m")
        res = gq.run(mesh, mass=masses[sid], name=sid)
        cands = list(res.candidates) + list(res.dropped)
        if not cands:
            print(f"{sid}: no candidates ({res.reason})")
            continue
        hand = res.hands[cands[0].grasp_id]
        cands = [c for c in cands if res.hands[c.grasp_id] is hand]
        Q = np.stack([c.joint_angles for c in cands])
        W = np.stack([c.wrist_pose for c in cands])
        shape = res.shape
        task = builtin_task("hold", mass=masses[sid], params=P)
        tasks = candidate_tasks(task, W, P)
        com = centre_of_mass(mesh)
        recs = [snap.grasps[c.grasp_id] for c in cands]
        Q0 = np.stack([c.captured_angles for c in cands])
        W0 = np.stack([c.transform @ g.wrist_pose for c, g in zip(cands, recs)])
        mask = np.zeros((len(cands), hand.n_sites), bool)
        for row, g in enumerate(recs):
            mask[row, g.contact_sites] = True

        def refine_in(w):
            def part(k, rows=np.array_split(np.arange(len(cands)), w)):
                rows = rows[k]
                ref = refine(hand, Q0[rows], W0[rows], mask[rows], shape, P, stall=True)
                return settle(hand, ref.q, W0[rows], shape, P)
            parts = in_threads(part, w, w, "bench-refine")
            return np.concatenate([p.q for p in parts]), np.concatenate([p.wrists for p in parts])

        def bitwise(a, b):
            return all(np.array_equal(x, y) for x, y in zip(a, b))

        rows = {}
        for stage, run, same in (
                ("refine", refine_in, bitwise),
                ("check", lambda w: check_grasps(hand, Q, W, shape.surface, P, workers=w), _same_checks),
                ("score", lambda w: score_candidates(hand, Q, W, shape, tasks, P, com, depth=False, workers=w),
                 _same_scores)):
            walls = {1: [], args.workers: []}
            cpus = {1: [], args.workers: []}
            first = {}
            for _ in range(args.runs):
                for w in (1, args.workers):
                    out, wall, cpu = _timed(lambda: run(w))
                    walls[w].append(wall)
                    cpus[w].append(cpu)
                    first.setdefault(w, out)
            identical = same(first[1], first[args.workers])
            if stage == "refine":
                diff[sid] = max(float(np.abs(x - y).max()) for x, y in zip(first[1], first[args.workers]))
            ok &= identical or stage == "refine"  # the parts' round-off is allowed (printed)
            rows[stage] = (statistics.median(walls[1]), statistics.median(cpus[1]),
                           statistics.median(walls[args.workers]), statistics.median(cpus[args.workers]), identical)
        load = os.getloadavg()[0]
        for stage, (w1, c1, wn, cn, identical) in rows.items():
            print(f"{sid:20s} {stage}: {len(cands):3d} candidates  1 thread {w1:.3f} s wall ({c1:.3f} CPU-s)  "
                  f"{args.workers} threads {wn:.3f} s ({cn:.3f})  wall ratio {wn / w1:.2f}  CPU ratio {cn / c1:.2f}  "
                  f"{'identical' if identical else 'DIFFERENT'}  load {load:.2f}"
                  + (f"  (largest difference of q / wrist {diff[sid]:.1e})" if stage == "refine" else ""))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

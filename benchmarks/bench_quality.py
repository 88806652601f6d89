"""Speed of the tendon quality LP: persistent highspy model vs a fresh scipy linprog per direction.

Candidates are real-hand grasps (grasplib.hand + Table III) at random poses with 12 contact sites, scored
for the built-in 5-direction "hold" task; both solvers run on the same candidates in the same run and the
script prints ms per LP, ms per candidate and their ratio (target: < 5 ms per candidate).

    /work/venv/bin/python benchmarks/bench_quality.py [--candidates 40]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from grasplib.hand import FINGERS
from grasplib.params import DEFAULT
from grasplib.quality import QualityLP
from grasplib.tasks import builtin_task


def make_candidates(n, rng):
    from grasplib.hand import load_hand

    hand = load_hand()
    names = [f"{f}_{p}_2" for f in FINGERS for p in ("proximal", "middle", "distal")]
    names += ["thumb_distal_2", "thumb_proximal_2", "palm_central_distal"]
    idx = hand.site_indices(names)
    lim = hand.limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, hand.n_dof))
    pos, nrm = hand.sites(q)
    J = hand.site_jacobian(q, None, idx)
    cands = [(pos[i, idx], -nrm[i, idx], J[i], hand.site_is_palm[idx]) for i in range(n)]
    return cands, hand.tendons


def run(cands, tendons, task, solver):
    """Wall and CPU seconds to score every candidate (CPU time is robust to other jobs on the machine)."""
    t0, c0 = time.perf_counter(), time.process_time()
    qs = []
    for pts, nrm, J, palm in cands:
        lp = QualityLP(pts, nrm, J, tendons, DEFAULT, com=pts.mean(axis=0), is_palm=palm, solver=solver)
        qs.append(lp.solve_task(task, strict=False).Q)
    return time.perf_counter() - t0, time.process_time() - c0, np.array(qs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    cands, tendons = make_candidates(args.candidates, rng)
    task = builtin_task("hold", 0.3)
    n, t = len(cands), task.n
    run(cands[:3], tendons, task, "highspy")  # warm-up: imports, HiGHS banner suppression
    run(cands[:3], tendons, task, "linprog")

    # build-only cost of the persistent model (matrix assembly + passModel), to split build vs solve
    t0 = time.perf_counter()
    lps = [QualityLP(p, nr, J, tendons, DEFAULT, com=p.mean(axis=0), is_palm=pa) for p, nr, J, pa in cands]
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    for lp in lps:
        for s in task.directions:
            lp.solve(s)
    t_solve = time.perf_counter() - t0

    t_h, c_h, q_h = run(cands, tendons, task, "highspy")
    t_l, c_l, q_l = run(cands, tendons, task, "linprog")
    m = cands[0][0].shape[0]
    print(f"{n} candidates, {m} contacts (palm excluded), {tendons.M.shape[1]} tendons, {t} directions")
    print(f"highspy persistent : {1e3 * t_h / n:7.2f} ms/candidate  "
          f"(build {1e3 * t_build / n:.2f} ms + {1e3 * t_solve / (n * t):.3f} ms/LP)")
    print(f"linprog fresh      : {1e3 * t_l / n:7.2f} ms/candidate  ({1e3 * t_l / (n * t):.3f} ms/LP)")
    print(f"CPU time           : highspy {1e3 * c_h / n:7.2f} ms/candidate, linprog {1e3 * c_l / n:7.2f} ms/candidate")
    print(f"ratio linprog / highspy per candidate: {t_l / t_h:.2f}x wall, {c_l / c_h:.2f}x CPU")
    ok = np.isfinite(q_h) & np.isfinite(q_l)
    print(f"max |Q_highspy - Q_linprog| = {np.max(np.abs(q_h[ok] - q_l[ok]), initial=0.0):.2e}; "
          f"candidates with Q > 0: {int(np.sum(q_h > 0))}/{n}")
    print(f"target < 5 ms per candidate (CPU): {'met' if 1e3 * c_h / n < 5 else 'NOT met'}")


if __name__ == "__main__":
    main()

"""Speed of an imported hand (MyoHand) against the default hand, measured in the same run.

Run: python benchmarks/bench_hands.py [--n 2000]. Needs mujoco and myo-sim (pip install 'grasplib[hands]').
Prints, for MyoHand / default hand: batched sites() per pose, site Jacobians per pose, and the tendon model
per posture (MuJoCo moment arms vs Table III's constant ones) against one quality LP (the cost it adds to
scoring a candidate).
"""
from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from bench_hand import best  # noqa: E402 - the same timing helper (benchmarks/ is on sys.path when run)

from grasplib.hand import HandModel, load_hand


def myohand(folder: Path) -> HandModel:
    import os

    import myo_sim
    from myo_sim.build.compose import write_spec_xml

    from grasplib.hands.mjcf_import import import_mjcf

    path = folder / "myohand.xml"
    cwd = os.getcwd()
    os.chdir(folder)  # MuJoCo writes its log to the working directory
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            write_spec_xml(myo_sim.load_spec("myohand"), path)
    finally:
        os.chdir(cwd)
    t0 = time.perf_counter()
    d = import_mjcf(path)
    print(f"import_mjcf(MyoHand): {time.perf_counter() - t0:.2f} s")
    return HandModel.from_definition(d)


def measure(name, h, rng, n_poses):
    """(name, s per pose of sites(), of site_jacobian(), s per tendons_at(), s per quality LP)."""
    from grasplib.params import DEFAULT
    from grasplib.quality import grasp_quality
    from grasplib.tasks import builtin_task

    lo, hi = h.limits.T
    q = lo + (hi - lo) * rng.random((n_poses, h.n_dof))
    t_sites = best(lambda: h.sites(q)) / n_poses
    t_jac = best(lambda: h.site_jacobian(q)) / n_poses
    k = 200
    t_ten = best(lambda: [h.tendons_at(x) for x in q[:k]]) / k
    # one quality LP of the hand's first six sites at mid-range (the cost tendons_at adds to a candidate)
    qm = 0.5 * (lo + hi)
    sites = np.arange(min(6, h.n_sites))
    p, nrm = h.sites(qm)
    J = h.site_jacobian(qm, sites=sites)
    task = builtin_task("hold", 0.2, DEFAULT)
    t_lp = best(lambda: grasp_quality(p[sites], -nrm[sites], J, h.tendons_at(qm), task, DEFAULT,
                                      com=p[sites].mean(axis=0), strict=False))
    print(f"{name:8s} sites {1e6 * t_sites:7.2f} us/pose  jacobian {1e6 * t_jac:7.2f} us/pose  "
          f"tendons_at {1e6 * t_ten:8.2f} us  quality LP {1e3 * t_lp:6.2f} ms")
    return name, t_sites, t_jac, t_ten, t_lp


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    base = load_hand()
    with tempfile.TemporaryDirectory() as tmp:
        myo = myohand(Path(tmp))
    rows = [measure(name, h, rng, args.n) for name, h in (("default", base), ("myohand", myo))]
    (_, s0, j0, t0, l0), (_, s1, j1, t1, l1) = rows
    print(f"MyoHand / default: sites x{s1 / s0:.2f}, jacobian x{j1 / j0:.2f}; MuJoCo moment arms cost "
          f"{t1 / l1:.1%} of one quality LP (Table III: {t0 / l0:.2%})")


if __name__ == "__main__":
    main()

"""The check's grid-to-skin search (``evaluate.penetration.grid_skin_distance``) on YCB scans, CPU per call.

    python benchmarks/bench_grid_skin_distance.py [--scans 011_banana,019_pitcher_base,058_golf_ball,048_hammer]
                                                  [--poses 200] [--reference-tree DIR]

For each scan (``../shared/datasets/ycb``, centred at its bounding box) and ``--poses`` seeded random wrist
poses of the default hand within 6 cm of the centre, it times the search at reach 0 (the settling's depth)
and at ``params.contact_threshold`` (the check's contacts). With ``--reference-tree DIR`` (another checkout,
e.g. an export of ``main``) that tree's function runs on the same inputs, alternating, and the ratio of process
CPU times and whether every output is identical are printed: the baseline runs in the same process.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import types
from dataclasses import fields
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from grasplib.evaluate import penetration
from grasplib.evaluate.surface import eval_surface
from grasplib.geometry import random_rigid
from grasplib.hand import load_hand
from grasplib.params import DEFAULT
from grasplib.proximity import SurfaceQuery

REPO = Path(__file__).resolve().parents[1]
YCB = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared")) / "datasets" / "ycb"


def _reference(tree: Path) -> types.ModuleType:
    """``grasplib/evaluate/penetration.py`` of another tree, run against this tree's package."""
    mod = types.ModuleType("grasplib.evaluate._penetration_reference")
    mod.__package__ = "grasplib.evaluate"
    path = tree / "grasplib" / "evaluate" / "penetration.py"
    exec(compile(path.read_text(), str(path), "exec"), mod.__dict__)
    return mod


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", default="011_banana,019_pitcher_base,058_golf_ball,048_hammer")
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--reference-tree", type=Path)
    args = ap.parse_args()
    if not YCB.is_dir():
        print(f"the YCB scans are not at {YCB} (set GRASPLIB_SHARED): nothing to measure", file=sys.stderr)
        return 1
    ref = _reference(args.reference_tree) if args.reference_tree else None
    hand = load_hand("default")
    q = hand.pose_from_dict({"thumb_cmc_add": 20.0}, degrees=True)
    for scan in args.scans.split(","):
        mesh = trimesh.load(YCB / scan / "textured.obj", force="mesh")
        mesh.apply_translation(-mesh.bounding_box.centroid)
        es = eval_surface(SurfaceQuery(mesh), DEFAULT.eval_surface_spacing)
        rng = np.random.default_rng(0)
        caps = []
        for _ in range(args.poses):
            W = random_rigid(rng)
            W[:3, 3] = rng.uniform(-0.06, 0.06, 3)
            caps.append(hand.capsules(q, W))
        # a reference from before the cube table searched a k-d tree of the grid points (built here, untimed)
        ref_es = types.SimpleNamespace(**{f.name: getattr(es, f.name) for f in fields(es)},
                                       grid_tree=cKDTree(es.grid))
        for reach in (0.0, float(DEFAULT.contact_threshold)):
            times = {"this": [], "reference": []}
            outs = {}
            for _ in range(3):
                for name, mod, surf in (("this", penetration, es), ("reference", ref, ref_es)):
                    if mod is None:
                        continue
                    t = time.process_time()
                    outs[name] = [mod.grid_skin_distance(surf, a, b, r, reach) for a, b, r in caps]
                    times[name].append(time.process_time() - t)
            line = f"{scan:22s} reach {reach * 1e3:4.1f} mm: this {min(times['this']) / args.poses * 1e3:6.2f} ms a call"
            if ref is not None:
                same = all(all(np.array_equal(x, y) for x, y in zip(u, v))
                           for u, v in zip(outs["this"], outs["reference"]))
                line += (f", reference {min(times['reference']) / args.poses * 1e3:6.2f} ms, CPU ratio "
                         f"{min(times['this']) / min(times['reference']):.2f}, identical: {same}")
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

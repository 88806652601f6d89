"""Regenerate the ycb dataset: authored grasps on the real YCB scans (the scans are NOT in the repository).

Usage::

    python datasets/ycb/make_dataset.py --mesh-root ../shared/datasets/ycb
    grasplib ingest datasets/ycb/manifest.toml --library LIB --mesh-root ../shared/datasets/ycb

Writes ``captures/*.json`` and ``manifest.toml`` (no ``mesh_root``: ingest needs ``--mesh-root``; mesh files
are named like ``025_mug/textured.obj``). Masses come from the scans' ``objects.csv``. Targets are given as
fractions of each scan's bounding box, so they follow the scans' own origins. Deterministic.
"""
from __future__ import annotations

import argparse
import csv
import logging
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

UP = np.array([0.0, 0.0, 1.0])
TILT = np.radians(20)


def side(approach, tilt: float = TILT) -> dict:
    """A thumb-up power grasp from the side: fingers horizontal around the object, tilted up by ``tilt``."""
    a = np.asarray(approach, np.float64)
    a /= np.linalg.norm(a)
    y = np.cross(a, UP)
    y = np.cos(tilt) * y + np.sin(tilt) * UP
    return dict(posture="power_cylinder", approach=tuple(np.round(a, 4)), finger=tuple(np.round(y, 4)),
                aim="knuckles")


TOP = dict(posture="power_sphere", approach=(0, 0, -1), finger=(0, 1, 0))
TOP_SMALL = dict(TOP, aim="knuckles")

# object id -> list of (grasp suffix, point as bbox fractions, approach spec, region selector kind)
# region "grip": faces within 3 cm of the contacts (near_contacts), the part of the scan the hand touches.
GRASPS = {
    "002_master_chef_can": [("side", (0.5, 0.5, 0.45), side((-1, 0, 0))), ("side2", (0.5, 0.5, 0.45), side((0, 1, 0)))],
    "003_cracker_box": [("side", (0.5, 0.5, 0.4), side((-1, 0, 0)))],
    "004_sugar_box": [("side", (0.5, 0.5, 0.45), side((-1, 0, 0))), ("side2", (0.5, 0.5, 0.45), side((1, 0, 0)))],
    "005_tomato_soup_can": [("side", (0.5, 0.5, 0.5), side((-1, 0, 0))), ("top", (0.5, 0.5, 0.5), TOP_SMALL)],
    "006_mustard_bottle": [("side", (0.5, 0.5, 0.4), side((-1, 0, 0))), ("side2", (0.5, 0.5, 0.4), side((0, -1, 0)))],
    "010_potted_meat_can": [("side", (0.5, 0.5, 0.5), side((0, 1, 0)))],
    "013_apple": [("top", (0.5, 0.5, 0.5), TOP_SMALL)],
    "017_orange": [("top", (0.5, 0.5, 0.5), TOP_SMALL)],
    "021_bleach_cleanser": [("side", (0.5, 0.5, 0.4), side((-1, 0, 0))), ("side2", (0.5, 0.5, 0.4), side((0, 1, 0)))],
    "025_mug": [("body", (0.5, 0.5, 0.5), side((1, 0, 0))), ("body2", (0.5, 0.5, 0.5), side((0, -1, 0)))],
    # a ball wider than the hand (12.8 cm): the knuckles aimed at its centre, so that the fingers reach past
    # its equator and the thumb opposes them (with the palm centre aimed there the hand sits on top as a claw,
    # the thumb at 88 deg from every other patch, and the ball drops)
    "053_mini_soccer_ball": [("top", (0.5, 0.5, 0.5), TOP_SMALL),
                             ("side", (0.5, 0.5, 0.5), dict(TOP_SMALL, approach=(-1, 0, 0), finger=(0, 0, 1)))],
    "054_softball": [("top", (0.5, 0.5, 0.5), TOP), ("side", (0.5, 0.5, 0.5),
                                                   dict(TOP, approach=(0, 1, 0), finger=(0, 0, 1)))],
    "055_baseball": [("top", (0.5, 0.5, 0.5), TOP)],
    "056_tennis_ball": [("top", (0.5, 0.5, 0.5), TOP_SMALL)],
    "057_racquetball": [("top", (0.5, 0.5, 0.5), TOP_SMALL)],
    "065-a_cups": [("side", (0.5, 0.5, 0.5), side((-1, 0, 0)))],
    "077_rubiks_cube": [("top", (0.5, 0.5, 0.5), TOP_SMALL), ("side", (0.5, 0.5, 0.5), side((-1, 0, 0)))],
}


def read_objects(root: Path) -> dict:
    with open(root / "objects.csv", newline="", encoding="utf-8") as fh:
        return {r["id"]: r for r in csv.DictReader(fh)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh-root", default=str(HERE.parents[2] / "shared" / "datasets" / "ycb"),
                    help="folder of the YCB scans (with objects.csv)")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from grasplib.author import AuthoredGrasp, author_dataset
    from grasplib.mesh import load_mesh

    root = Path(args.mesh_root)
    table = read_objects(root)
    specs, files, masses = [], {}, {}
    for oid, grasps in GRASPS.items():
        files[oid] = table[oid]["faces_file"]
        masses[oid] = float(table[oid]["mass_kg"])
        lo, hi = load_mesh(root / files[oid], units="m")[0].bounds
        for suffix, frac, spec in grasps:
            point = tuple(np.round(lo + np.asarray(frac) * (hi - lo), 5))
            name = f"{oid.split('_', 1)[1]}_{suffix}"
            specs.append(AuthoredGrasp(name=name, object=oid, point=point, labels=("power", "ycb"),
                                       region={"name": f"{suffix}_grip", "near_contacts": {"radius": 0.03}},
                                       **spec))
    kept, report = author_dataset(HERE, name="ycb", mesh_root=root, manifest_mesh_root="", mesh_files=files,
                          masses=masses, grasps=specs, progress=args.verbose,
                          description="authored grasps on the YCB scans (Calli et al. 2015, CC BY 4.0); "
                                      "ingest with --mesh-root pointing at the scans")
    for g in specs:
        r = g.report
        status = "kept" if g in kept else "DROPPED"
        print(f"{g.name:28s} {status:8s} contacts={r.n_contacts if r else 0:2d} "
              f"penetration={1e3 * r.max_penetration if r else float('nan'):.2f} mm")
    print(report.to_dict())
    print(f"{len(kept)} grasps on {len({g.object for g in kept})} objects")
    return 0


if __name__ == "__main__":
    sys.exit(main())

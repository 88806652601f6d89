"""Regenerate the paper17 dataset: 17 database objects + 3 query objects, one authored grasp per database object.

Usage::

    python datasets/paper17/make_dataset.py            # meshes, captures, manifest.toml, queries.toml
    python datasets/paper17/make_dataset.py --meshes   # meshes only

Deterministic: the same code gives byte-identical files. Meshes come from :mod:`shapes` (real-world
dimensions, metres, +z up, bounding-box centre at the origin); grasps from :func:`ingest.author.author_grasp`
with the approaches in :data:`GRASPS`, chosen in the spirit of the paper's database (power grasps; thumb
along the axis for phone and remote; flat grasps for book and CD; a cone grasp for the bulb).
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1]))

import shapes  # noqa: E402

log = logging.getLogger("paper17")
CM = 0.01


def write_obj(mesh, path: Path, comment: str = "") -> None:
    """Write a mesh as OBJ text with fixed formatting (micrometre precision) so reruns are byte-identical."""
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64) + 1
    lines = [f"# {comment}", "# units: m, +z up"] if comment else ["# units: m, +z up"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.round(v, 6) + 0.0]
    lines += [f"f {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


# Each database object's grasp: the authoring inputs, its region (Fig. 16's highlighted part) and labels.
#   point: palm target on the object (m, object frame); approach: direction the palm faces (toward the
#   object); finger: the fingers' direction (hand +y); posture: starting posture; region: a selector dict
#   or "near_contacts" radius; triangle: None = largest-area default.
GRASPS: dict[str, dict] = {
    "softball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0),
                     region=None),
    "baseball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0),
                     region=None),
    "small_ball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0),
                       region=None),
    "sauce_jar": dict(posture="power_cylinder", point=(0, 0, -0.01), approach=(-1, 0, 0), finger=(0, 1, 0),
                      region={"box": {"min": [-0.05, -0.05, -0.07], "max": [0.05, 0.05, 0.035]}}),
    "mug": dict(posture="power_cylinder", point=(0, 0, 0), approach=(-1, 0, 0), finger=(0, 1, 0),
                region={"box": {"min": [-0.05, -0.05, -0.05], "max": [0.045, 0.05, 0.05]}}),
    "jelly_jar": dict(posture="power_cylinder", point=(0, 0, -0.005), approach=(-1, 0, 0), finger=(0, 1, 0),
                      region={"box": {"min": [-0.04, -0.04, -0.06], "max": [0.04, 0.04, 0.026]}}),
    "milk_jar": dict(posture="power_cylinder", point=(0.07, 0, 0.03), approach=(-1, 0, 0), finger=(0, 1, 0),
                     region={"box": {"min": [0.045, -0.02, -0.03], "max": [0.08, 0.02, 0.09]}}),
    "large_book": dict(posture="flat", point=(0, -0.02, -0.015), approach=(0, 0, 1), finger=(1, 0, 0),
                       region=None),
    "cd_case": dict(posture="flat", point=(0, 0, -0.005), approach=(0, 0, 1), finger=(1, 0, 0), region=None),
    "coke_bottle": dict(posture="power_cylinder", point=(0, 0, -0.03), approach=(-1, 0, 0), finger=(0, 1, 0),
                        region={"box": {"min": [-0.04, -0.04, -0.11], "max": [0.04, 0.04, 0.03]}}),
    "light_bulb": dict(posture="cone", point=(0, 0, 0.03), approach=(0, 0, -1), finger=(0, 1, 0),
                       region={"halfspace": {"point": [0, 0, 0.0], "normal": [0, 0, 1]}}),
    "water_bottle": dict(posture="power_cylinder", point=(0, 0, -0.02), approach=(-1, 0, 0), finger=(0, 1, 0),
                         region={"box": {"min": [-0.04, -0.04, -0.11], "max": [0.04, 0.04, 0.05]}}),
    "drill": dict(posture="power_cylinder", point=(0, 0, -0.01), approach=(1, 0, 0), finger=(0, 1, 0),
                  region=None),
    "bubble_gun": dict(posture="power_cylinder", point=(0, 0, -0.01), approach=(1, 0, 0), finger=(0, 1, 0),
                       region=None),
    "phone": dict(posture="lateral", point=(0, 0, -0.013), approach=(0, 0, 1), finger=(1, 0, 0),
                  region=None),
    "remote_control": dict(posture="lateral", point=(0, 0, -0.012), approach=(0, 0, 1), finger=(1, 0, 0),
                           region=None),
    "mouse": dict(posture="power_sphere", point=(0, 0, 0.019), approach=(0, 0, -1), finger=(1, 0, 0),
                  region={"halfspace": {"point": [0, 0, -0.017], "normal": [0, 0, 1]}}),
}


def build_meshes(out: Path) -> dict:
    """Write every mesh; returns name -> trimesh."""
    out.mkdir(parents=True, exist_ok=True)
    meshes = {}
    for name, (builder, mass, role) in shapes.OBJECTS.items():
        mesh = builder()
        write_obj(mesh, out / f"{name}.obj", comment=f"paper17 stand-in: {name} ({role}), generated by "
                                                     f"datasets/paper17/make_dataset.py")
        meshes[name] = mesh
        log.info("%s: %d faces, extents %s cm", name, len(mesh.faces), np.round(mesh.extents * 100, 1))
    return meshes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", action="store_true", help="write the meshes only")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    build_meshes(HERE / "meshes")
    if args.meshes:
        return 0
    from dataset_tools import author_dataset  # noqa: E402  (shared with datasets/ycb)

    author_dataset(HERE, name="paper17", mesh_root="meshes",
                   objects={n: dict(file=f"{n}.obj", mass=m) for n, (_, m, role) in shapes.OBJECTS.items()
                            if role == "database"},
                   grasps={n: [g] for n, g in GRASPS.items()},
                   queries={n: dict(file=f"{n}.obj", mass=m) for n, (_, m, role) in shapes.OBJECTS.items()
                            if role == "query"})
    return 0


if __name__ == "__main__":
    sys.exit(main())

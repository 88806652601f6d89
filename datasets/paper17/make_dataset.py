"""Regenerate the paper17 dataset: 17 database objects + 3 query objects, one authored grasp per database object.

Usage::

    python datasets/paper17/make_dataset.py            # meshes, captures, manifest.toml, queries.toml
    python datasets/paper17/make_dataset.py --meshes   # meshes only

Deterministic: the same code gives byte-identical files. Meshes come from :mod:`shapes` (real-world
dimensions, metres, +z up, bounding-box centre at the origin); grasps from :func:`grasplib.author.author_grasp`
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

from grasplib.author.shapes import write_obj  # noqa: E402

log = logging.getLogger("paper17")
CM = 0.01


C20, S20 = float(np.cos(np.radians(20))), float(np.sin(np.radians(20)))


def _grip(builder):
    """Approach, finger direction and target for a power grasp of a pistol grip from behind."""
    centre, axis = shapes.grip_axis(builder)
    approach = np.array([axis[2], 0.0, -axis[0]])  # perpendicular to the grip, toward its front (+x)
    return dict(point=tuple(np.round(centre, 4)), approach=tuple(np.round(approach, 4)), finger=(0, -1, 0))


# Each database object's grasp (the paper's Sec. VI database): authoring inputs, region (Fig. 16's highlighted
# part) and labels. point: target on the object (m); approach: the direction the palm faces; finger: the
# fingers' direction; aim: the hand point kept on the approach line ("palm" centre or "knuckles").
# Bottles and jars are held thumb-up from the side, the fingers tilted 20 degrees so the object runs obliquely
# across the palm (from the hypothenar to the index knuckle), as in a human power grasp.
_SIDE = dict(posture="power_cylinder", approach=(-1, 0, 0), finger=(0, C20, S20), aim="knuckles")
GRASPS: dict[str, dict] = {
    "softball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0)),
    "baseball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0)),
    "small_ball": dict(posture="power_sphere", point=(0, 0, 0), approach=(0, 0, -1), finger=(0, 1, 0),
                       aim="knuckles"),
    "sauce_jar": dict(_SIDE, point=(0, 0, -0.015),
                      region=("body", {"box": {"min": [-0.05, -0.05, -0.07], "max": [0.05, 0.05, 0.035]}})),
    # the mug's body is nearly symmetric about its axis: the alignment triangle spans the whole wrap (thumb tip,
    # index knuckle, little fingertip) rather than ingest's largest-area default, which leaves its own pose
    # ambiguous for retrieval (tests/test_query_pipeline.py::test_own_pose_recovered)
    "mug": dict(_SIDE, point=(-0.0174, 0, 0.0), approach=(1, 0, 0), finger=(0, -C20, S20),
                triangle=("index_proximal_1", "little_distal_2", "thumb_distal_2"),
                region=("body", {"box": {"min": [-0.07, -0.05, -0.05], "max": [0.022, 0.05, 0.05]}})),
    "jelly_jar": dict(_SIDE, point=(0, 0, -0.01),
                      region=("body", {"box": {"min": [-0.04, -0.04, -0.05], "max": [0.04, 0.04, 0.025]}})),
    "milk_jar": dict(_SIDE, point=(0.066, 0, 0.02), approach=(-1, 0, 0),
                     region=("handle", {"box": {"min": [0.035, -0.03, -0.04], "max": [0.08, 0.03, 0.08]}})),
    # flat objects are held at an edge: the palm against the edge, the fingers hooked under the bottom face and
    # the thumb pressing on the top face. The CD case off the edge's centre: at its centre the thumb lands on
    # the 1 cm edge face, pushing at 89 deg to the fingers (no opposition). The 1.3 kg book, 28 cm long,
    # pinched at one end turns out of the hand (56 deg in the hold test): it is carried on the palm at its long
    # edge, the fingers along the edge under it and the thumb over the top face
    "large_book": dict(posture="flat", point=(-0.115, 0, 0), approach=(0, 0, 1), finger=(0, -1, 0)),
    "cd_case": dict(posture="flat", point=(0.03, -0.062, -0.01), approach=(0, 1, 0), finger=(0, 0, -1),
                    aim="knuckles"),
    "coke_bottle": dict(_SIDE, point=(0, 0, -0.03),
                        region=("body", {"box": {"min": [-0.04, -0.04, -0.11], "max": [0.04, 0.04, 0.03]}})),
    "light_bulb": dict(posture="cone", point=(0, 0, 0.03), approach=(0, 0, -1), finger=(0, 1, 0),
                       region=("globe", {"halfspace": {"point": [0, 0, -0.005], "normal": [0, 0, 1]}})),
    "water_bottle": dict(_SIDE, point=(0, 0, -0.02),
                         region=("body", {"box": {"min": [-0.04, -0.04, -0.11], "max": [0.04, 0.04, 0.05]}})),
    "drill": dict(posture="power_cylinder", aim="knuckles", **_grip(shapes.drill),
                  region=("handle", {"sphere": {"center": [-0.029, 0.0, -0.024], "radius": 0.06}})),
    "bubble_gun": dict(posture="power_cylinder", aim="knuckles", **_grip(shapes.bubble_gun),
                       region=("handle", {"sphere": {"center": [-0.015, 0.0, -0.026], "radius": 0.05}})),
    # slim objects lie diagonally in the palm (as a remote is held), the fingers wrapping their sides at 45 deg
    # and the thumb lying on top along the long axis (the paper's phone and remote grasps)
    "phone": dict(posture="lateral", point=(0, 0, -0.013), approach=(0, 0, 1), finger=(1, -1, 0)),
    "remote_control": dict(posture="lateral", point=(0, 0, -0.012), approach=(0, 0, 1), finger=(1, -1, 0)),
    "mouse": dict(posture="power_sphere", point=(-0.01, 0, 0.019), approach=(0, 0, -1), finger=(1, 0, 0),
                  region=("top", {"halfspace": {"point": [0, 0, -0.012], "normal": [0, 0, 1]}})),
}


def grasp_specs():
    """The :class:`grasplib.author.AuthoredGrasp` list and the named regions of every object."""
    from grasplib.author import AuthoredGrasp

    specs, regions = [], {}
    for obj, g in GRASPS.items():
        g = dict(g)
        region = g.pop("region", None)
        if region is not None:
            regions.setdefault(obj, {})[region[0]] = region[1]
            region = region[0]
        specs.append(AuthoredGrasp(name=obj, object=obj, region=region, labels=("power",), **g))
    return specs, regions


def build_meshes(out: Path) -> dict:
    """Write every mesh; returns name -> trimesh."""
    out.mkdir(parents=True, exist_ok=True)
    meshes = {}
    for name, (builder, _mass, role) in shapes.OBJECTS.items():
        mesh = builder()
        write_obj(mesh, out / f"{name}.obj", comment=f"paper17 stand-in: {name} ({role}), generated by "
                                                     f"datasets/paper17/make_dataset.py")
        meshes[name] = mesh
        log.info("%s: %d faces, extents %s cm", name, len(mesh.faces), np.round(mesh.extents * 100, 1))
    return meshes


def write_queries(path: Path) -> None:
    """The three query objects (not in the database) and the partial regions the paper queries (Fig. 16)."""
    from grasplib.author import toml_text

    rows = []
    partial = {"spray_bottle": {"box": {"min": [-0.07, -0.05, -0.12], "max": [0.07, 0.05, 0.045]}},
               "sander": {"halfspace": {"point": [0, 0, 0.02], "normal": [0, 0, 1]}},
               "mouthwash": {"box": {"min": [-0.05, -0.04, -0.12], "max": [0.05, 0.04, 0.06]}}}
    for n, (_, m, role) in shapes.OBJECTS.items():
        if role == "query":
            rows.append({"name": n, "file": f"meshes/{n}.obj", "units": "m", "mass": m, "partial": partial[n]})
    head = ("paper17 query objects (Sec. VI: mouthwash, spray bottle, sander): whole, or the `partial`\n"
            "region (a grasplib.regions selector, object frame, metres). Regenerated by make_dataset.py.")
    path.write_text(toml_text({"queries": rows}, head), encoding="utf-8")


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
    from grasplib.author import author_dataset

    specs, regions = grasp_specs()
    db = {n: m for n, (_, m, role) in shapes.OBJECTS.items() if role == "database"}
    kept, report = author_dataset(HERE, name="paper17", mesh_root=HERE / "meshes", manifest_mesh_root="meshes",
                          mesh_files={n: f"{n}.obj" for n in db}, masses=db, grasps=specs, regions=regions,
                          description="stand-ins for the 17 database objects of Li, Fu & Pollard 2007, one "
                                      "authored power grasp each", progress=args.verbose)
    for g in specs:
        r = g.report
        status = "kept" if g in kept else "DROPPED"
        print(f"{g.name:15s} {status:8s} contacts={r.n_contacts if r else 0:2d} "
              f"penetration={1e3 * r.max_penetration if r else float('nan'):.2f} mm  {r.fingers if r else ''}")
    print(report.to_dict())
    write_queries(HERE / "queries.toml")
    return 0


if __name__ == "__main__":
    sys.exit(main())

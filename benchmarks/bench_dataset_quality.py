"""Grasp quality of the bundled datasets as ingested: Q for the built-in "hold" task on each grasp's own object.

For every grasp of ``datasets/paper17`` and ``datasets/ycb`` (ingested into a temporary library exactly as a
user would), the contacts are the record's contacts (points and outward normals), the Jacobians come from
``hand.site_jacobian`` at the record's joint angles and wrist pose (object frame), the centre of mass from
``grasplib.mesh.centre_of_mass`` and palm contacts from ``hand.site_is_palm``. Prints one row a grasp: number of
contacts, how many thumb sites touch, the angle between the thumb's mean push direction and the fingers' mean
push direction (> 90 deg = opposed; NaN without a thumb or finger contact), Q, the binding direction and the
time of the LP. This is a measurement of the data, not a speed benchmark (bench_quality.py times the LP).

    /work/venv/bin/python benchmarks/bench_dataset_quality.py [--dataset paper17|ycb|both] [--csv OUT]
"""
from __future__ import annotations

import argparse
import csv
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

YCB_ROOT = ROOT.parent / "shared" / "datasets" / "ycb"
DIRECTIONS = ("up", "tilt+a", "tilt-a", "tilt+b", "tilt-b")


def _opposition_deg(names, normals) -> float:
    """Angle (deg) between the thumb's and the fingers' mean push directions (−outward normal); NaN if absent."""
    from grasplib.hand import FINGERS

    names = np.asarray(names)
    thumb = np.char.startswith(names, "thumb")
    fingers = np.array([n.split("_")[0] in FINGERS for n in names])
    if not thumb.any() or not fingers.any():
        return float("nan")
    a = -normals[thumb].mean(axis=0)
    b = -normals[fingers].mean(axis=0)
    c = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def dataset_quality(manifest, mesh_root=None, params=None) -> list[dict]:
    """One dict per grasp of a manifest: name, object, n_contacts, thumb, opposition_deg, Q, binding, alpha, t_ms."""
    import trimesh

    from grasplib.hand import load_hand
    from grasplib.library import Library
    from grasplib.mesh import centre_of_mass
    from grasplib.params import DEFAULT
    from grasplib.quality import grasp_quality
    from grasplib.tasks import builtin_task
    from ingest.pipeline import ingest_manifest

    params = params or DEFAULT
    hand = load_hand("default")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        lib_path = Path(tmp) / "lib"
        ingest_manifest(manifest, lib_path, params, mesh_root=mesh_root, progress=False)
        snap = Library.open(lib_path).snapshot()
        coms = {}
        for gid in snap.grasp_ids:
            g = snap.grasps[gid]
            obj = snap.objects[g.object_id]
            if g.object_id not in coms:
                coms[g.object_id] = centre_of_mass(trimesh.Trimesh(obj.vertices, obj.faces, process=False))
            sites = np.asarray(g.contact_sites)
            names = [hand.site_names[i] for i in sites]
            J = hand.site_jacobian(g.joint_angles, g.wrist_pose, sites)
            task = builtin_task("hold", None if not np.isfinite(obj.mass) else obj.mass, params)
            t0 = time.perf_counter()
            res = grasp_quality(  # strict=False: an unbounded/failed LP shows in the table
                g.contact_points, g.contact_normals, J, hand.tendons, task, params,
                                com=coms[g.object_id], is_palm=np.asarray(hand.site_is_palm)[sites], strict=False)
            dt = time.perf_counter() - t0
            thumb = [n for n in names if n.startswith("thumb")]
            rows.append({"grasp": Path(g.provenance.source_file).stem or gid[:10],
                         "object": obj.name, "n_contacts": len(sites), "thumb": len(thumb),
                         "opposition_deg": round(_opposition_deg(names, g.contact_normals), 1),
                         "Q": float(res.Q), "binding": DIRECTIONS[res.binding] if res.binding < len(DIRECTIONS)
                         else str(res.binding), "alpha_min_N": float(np.min(res.alphas)),
                         "t_ms": 1e3 * dt})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=("paper17", "ycb", "both"), default="both")
    ap.add_argument("--ycb-root", default=str(YCB_ROOT))
    ap.add_argument("--csv", help="also write the table as CSV")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    jobs = []
    if args.dataset in ("paper17", "both"):
        jobs.append(("paper17", ROOT / "datasets" / "paper17" / "manifest.toml", None))
    if args.dataset in ("ycb", "both"):
        if Path(args.ycb_root).is_dir():
            jobs.append(("ycb", ROOT / "datasets" / "ycb" / "manifest.toml", args.ycb_root))
        else:
            print(f"ycb scans not found at {args.ycb_root}: skipped")
    all_rows = []
    for name, manifest, root in jobs:
        rows = dataset_quality(manifest, root)
        print(f"\n{name}: {len(rows)} grasps, hold task (m g up + 4 tilted), Q = min alpha_i / |t_i|")
        print(f"{'grasp':28s} {'n':>3s} {'thumb':>5s} {'opp_deg':>7s} {'Q':>8s} {'binding':>8s} {'ms':>6s}")
        for r in rows:
            print(f"{r['grasp']:28s} {r['n_contacts']:3d} {r['thumb']:5d} {r['opposition_deg']:7.1f} "
                  f"{r['Q']:8.3f} {r['binding']:>8s} {r['t_ms']:6.1f}")
        q = np.array([r["Q"] for r in rows])
        thumb = np.array([r["thumb"] > 0 for r in rows])
        print(f"{name}: Q > 0 in {int((q > 0).sum())}/{len(q)}, thumb in contact in {int(thumb.sum())}/{len(q)}, "
              f"median Q {np.median(q):.3f}")
        for r in rows:
            r["dataset"] = name
        all_rows += rows
    if args.csv and all_rows:
        with open(args.csv, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=["dataset", *[k for k in all_rows[0] if k != "dataset"]])
            w.writeheader()
            w.writerows(all_rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())

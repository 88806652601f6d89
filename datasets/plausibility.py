"""Plausibility table of a dataset's grasps: contacts, skin penetration, unused fingertips.

Usage::

    python datasets/plausibility.py datasets/paper17/manifest.toml
    python datasets/plausibility.py datasets/ycb/manifest.toml --mesh-root ../shared/datasets/ycb

Writes ``plausibility.csv`` beside the manifest, one row per grasp: ``grasp, object, posture, n_contacts,
max_penetration_mm`` (deepest point of the dense hand skin inside the object, exact distance),
``palm_distance_mm``, ``unused_fingertip_max_mm`` (the farthest fingertip of a finger with no contact; 0 when
every finger touches), the fingertip distances, and ``plausible`` (>= 4 contacts and <= 3 mm penetration, the
rule the dataset scripts apply before keeping an authored grasp). Exit code 1 when a grasp is implausible.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplib.author import contact_summary  # noqa: E402
from grasplib.hand import DIGITS, load_hand  # noqa: E402
from grasplib.mesh import load_mesh  # noqa: E402
from grasplib.proximity import CompoundDistance  # noqa: E402
from ingest.capture import read_capture_json  # noqa: E402
from ingest.manifest import read_manifest  # noqa: E402

FINGERS = DIGITS
#: the table's plausibility rule (descriptive; datasets keep a grasp when grasplib.evaluate.check_grasp passes it)
MIN_CONTACTS, MAX_PENETRATION = 4, 0.003
COLUMNS = ("grasp", "object", "posture", "n_contacts", "max_penetration_mm", "palm_distance_mm",
           "unused_fingertip_max_mm", *[f"{f}_tip_mm" for f in FINGERS], "plausible")


def plausibility_rows(manifest_path, mesh_root=None) -> list[dict]:
    """One dict per grasp of a manifest (JSON captures only), columns :data:`COLUMNS`."""
    man = read_manifest(manifest_path, mesh_root=mesh_root)
    hand = load_hand(man.hand or "default")
    fields = {}
    rows = []
    for g in man.grasps:
        if g.format != "json":
            continue
        if g.object not in fields:
            entry = man.objects[g.object]
            fields[g.object] = CompoundDistance(load_mesh(entry.file, units=entry.units or "m")[0])
        cap = read_capture_json(g.capture)
        frame = cap.frame_index(g.frame, g.time)
        q = cap.joint_vector(hand.dof_names, frame)
        wrist = cap.wrist[frame]
        if cap.object is not None:  # the wrist in the object frame, as ingest stores it
            wrist = np.linalg.inv(cap.object[frame]) @ wrist
        s = contact_summary(hand, fields[g.object], q, wrist)
        pen = s["max_penetration"]
        row = {"grasp": g.name, "object": g.object,
               "posture": next((x for x in g.labels if x not in ("authored", "power")), ""),
               "n_contacts": s["n_contacts"], "max_penetration_mm": round(1e3 * pen, 3),
               "palm_distance_mm": round(1e3 * s["palm_distance"], 3),
               "unused_fingertip_max_mm": round(1e3 * s["unused_fingertip_max"], 3)}
        for f in FINGERS:
            row[f"{f}_tip_mm"] = round(1e3 * s["fingertip_distance"].get(f, float("nan")), 3)
        row["plausible"] = bool(s["n_contacts"] >= MIN_CONTACTS and pen <= MAX_PENETRATION)
        rows.append(row)
    return rows


def write_table(rows: list[dict], path) -> Path:
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("manifest")
    ap.add_argument("--mesh-root", help="folder of the meshes (overrides the manifest's mesh_root)")
    ap.add_argument("--out", help="CSV path (default: plausibility.csv beside the manifest)")
    args = ap.parse_args(argv)
    rows = plausibility_rows(args.manifest, args.mesh_root)
    out = write_table(rows, args.out or Path(args.manifest).parent / "plausibility.csv")
    bad = [r["grasp"] for r in rows if not r["plausible"]]
    print(f"{len(rows)} grasps, {len(bad)} implausible{': ' + ', '.join(bad) if bad else ''} -> {out}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

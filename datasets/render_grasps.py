"""Render every grasp of a dataset manifest to PNG, for looking at them.

Usage::

    python datasets/render_grasps.py datasets/paper17/manifest.toml --out /tmp/paper17_png
    python datasets/render_grasps.py datasets/ycb/manifest.toml --mesh-root ../shared/datasets/ycb --out DIR

One PNG per grasp, three views: from the back of the hand (the object seen through the palm's side), from the
thumb's side (radial, hand +x) and from the fingertips (hand +y), each derived from the grasp's own wrist pose
so every picture shows the thumb-finger opposition the same way. Contacts are red.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplib.hand import load_hand  # noqa: E402
from grasplib.mesh import load_mesh  # noqa: E402
from ingest.capture import read_capture_json  # noqa: E402
from ingest.manifest import read_manifest  # noqa: E402


def view_from(direction) -> tuple[float, float]:
    """(elevation, azimuth) in degrees of a camera placed along ``direction`` (object frame)."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    return float(np.degrees(np.arcsin(np.clip(d[2], -1, 1)))), float(np.degrees(np.arctan2(d[1], d[0])))


def grasp_views(wrist) -> list[tuple[float, float]]:
    """Views from the back of the hand (−z), the thumb side (+x) and the fingertips (+y), tilted a little."""
    R = np.asarray(wrist)[:3, :3]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    return [view_from(-z + 0.35 * x), view_from(x + 0.3 * y - 0.2 * z), view_from(y + 0.3 * x - 0.3 * z)]


def render_manifest(manifest, out, mesh_root=None, only=None) -> list[Path]:
    from grasplib.render import render_grasp_png

    man = read_manifest(manifest, mesh_root=mesh_root)
    hand = load_hand(man.hand or "default")
    meshes, written = {}, []
    out = Path(out)
    for g in man.grasps:
        if g.format != "json" or (only and g.name not in only):
            continue
        if g.object not in meshes:
            entry = man.objects[g.object]
            meshes[g.object] = load_mesh(entry.file, units=entry.units or "m")[0]
        cap = read_capture_json(g.capture)
        frame = cap.frame_index(g.frame, g.time)
        q = cap.joint_vector(hand.dof_names, frame)
        wrist = cap.wrist[frame]
        if cap.object is not None:
            wrist = np.linalg.inv(cap.object[frame]) @ wrist
        contacts = g.contacts if isinstance(g.contacts, (list, tuple)) else None
        written.append(render_grasp_png(out / f"{g.name}.png", hand, q, wrist, mesh=meshes[g.object],
                                        contacts=contacts, views=grasp_views(wrist), title=g.name))
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("manifest")
    ap.add_argument("--mesh-root")
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", nargs="*", help="grasp names")
    args = ap.parse_args(argv)
    paths = render_manifest(args.manifest, args.out, args.mesh_root, args.only)
    print(f"wrote {len(paths)} PNGs to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Grasp pictures: the z-buffer renderer (grasplib.render) against matplotlib's 3-D axes, same scene.

Prints the time of one two-view PNG of a posed hand on a mesh for both, and their ratio. The baseline is
the approach grasplib used before (one Poly3DCollection per view, painter's sort by polygon), drawn here
with the same triangles so that only the drawing differs. Run: ``python benchmarks/bench_render.py [MESH]``
(default: a YCB scan from ../shared if present, else an icosphere).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from grasplib.hand import load_hand
from grasplib.render import VIEWS, capsule_polygons, render_grasp_png, simplify_mesh

REPO = Path(__file__).resolve().parents[1]


def matplotlib_baseline(path, hand, q, wrist, mesh, views=("front", "side"), dpi=110):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    a, b, r = hand.capsules(q, wrist)
    quads, _ = capsule_polygons(a, b, r)
    v, f = simplify_mesh(mesh.vertices, mesh.faces, max_faces=3000)
    fig = plt.figure(figsize=(4.6 * len(views), 4.8), dpi=dpi)
    for i, name in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        polys = list(quads) + list(v[f])
        colours = [(0.93, 0.75, 0.62, 1.0)] * len(quads) + [(0.55, 0.65, 0.8, 0.55)] * len(f)
        ax.add_collection3d(Poly3DCollection(polys, facecolors=colours, edgecolors="none"))
        lo, hi = v.min(0), v.max(0)
        for set_lim, l, h in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lo, hi):
            set_lim(l, h)
        ax.view_init(*VIEWS[name])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main():
    default = REPO.parent / "shared" / "datasets" / "ycb" / "006_mustard_bottle" / "textured.obj"
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else default
    mesh = trimesh.load(src, force="mesh") if src.is_file() else trimesh.creation.icosphere(4, 0.04)
    hand = load_hand("default")
    wrist = np.eye(4)
    wrist[:3, 3] = [0.0, -0.08, 0.1]
    q = hand.zero_pose
    with tempfile.TemporaryDirectory() as tmp:
        # warm both (imports, font caches) before timing
        render_grasp_png(Path(tmp) / "w.png", hand, q, wrist, mesh=mesh)
        matplotlib_baseline(Path(tmp) / "w2.png", hand, q, wrist, mesh)
        times = {"z-buffer (grasplib)": [], "matplotlib 3-D (baseline)": []}
        for _ in range(3):
            t = time.perf_counter()
            render_grasp_png(Path(tmp) / "a.png", hand, q, wrist, mesh=mesh)
            times["z-buffer (grasplib)"].append(time.perf_counter() - t)
            t = time.perf_counter()
            matplotlib_baseline(Path(tmp) / "b.png", hand, q, wrist, mesh)
            times["matplotlib 3-D (baseline)"].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"mesh: {src if src.is_file() else 'icosphere'} ({len(mesh.faces)} faces), two views, median of 3")
    for k, v in med.items():
        print(f"  {k:<28} {v * 1e3:7.0f} ms")
    print(f"  ratio baseline / grasplib: {med['matplotlib 3-D (baseline)'] / med['z-buffer (grasplib)']:.1f}x "
          "(the baseline draws a 3000-face simplification; grasplib up to 20000 faces)")


if __name__ == "__main__":
    main()

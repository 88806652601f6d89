"""What a query process spends outside retrieval and the per-candidate stages, against the way it was done before.

    python benchmarks/bench_startup.py [--library DIR ...] [--scan 022_windex_bottle] [--lookups 25] [--repeat 3]

For each library (default: the families library and the 10k replica library when they exist, else a small
synthetic one), in this one process, best of ``--repeat`` runs, wall and CPU seconds (``time.process_time``:
other jobs on the shared machine inflate the wall much more than the CPU):

- grasp records: ``--lookups`` grasps by id through ``Snapshot.grasps`` (a record's rows only) against the
  whole-table read every lookup used to cost (``columns.grasps_from_table(snap.table("grasps"))``);
- object names: ``Snapshot.object_names()`` against every object record (meshes included) built to read them;
- text columns: ``segment.decode_text`` (one join and decode) against h5py's ``asstr()`` on the largest text
  column;
- ``load_index`` (the index segments merged, staleness checked): its own time, no baseline;

and for the YCB scan (``../shared/datasets/ycb``; skipped when absent): ``sampling.corner_normals`` (array-built
split mesh) against ``smooth_shaded`` (trimesh's submesh per patch), after checking they are bit-identical.
Ratios below 1 mean the new way is faster.

``--reference-tree DIR`` (e.g. an export of main): also the phases of a query process outside retrieval and
the per-candidate stages (imports, snapshot, stored parameters, ``GraspQuery.__init__``, grasp lookups,
load_mesh, sampling), each in fresh processes of this tree and DIR alternating (``startup_phases.py``),
median of ``--repeat``, CPU and wall seconds.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from grasplib.library import Library  # noqa: E402
from grasplib.library import columns as C  # noqa: E402
from grasplib.library.segment import decode_text  # noqa: E402

YCB = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared")) / "datasets" / "ycb"
DEFAULT_LIBRARIES = (Path.home() / ".cache/grasplib/families-v1-seed0/library", Path("/tmp/qs/rep10000/library"))


def best(fn, repeat: int) -> tuple[float, float]:
    """(wall s, CPU s) of the fastest of ``repeat`` calls of ``fn()`` (fastest by CPU)."""
    runs = []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        runs.append((time.perf_counter() - t, time.process_time() - c))
    return min(runs, key=lambda r: r[1])


def line(label: str, new: tuple[float, float], old: tuple[float, float] | None = None) -> None:
    text = f"  {label:<44} wall {new[0]:7.4f} s  CPU {new[1]:7.4f} s"
    if old is not None:
        text += f"   before: wall {old[0]:7.4f} s  CPU {old[1]:7.4f} s   CPU ratio {new[1] / max(old[1], 1e-9):5.3f}"
    print(text)


def synthetic_library(root: Path, n_grasps: int = 1000) -> Path:
    """A library of ``n_grasps`` synthetic grasps on 20 objects (no index), written in one commit."""
    from grasplib.library.synthetic import make_grasp, make_hand, make_object

    rng = np.random.default_rng(0)
    lib = Library.create(root / "lib")
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oids = [w.add_object(make_object(rng, name=f"o{k}", regions=()))[0] for k in range(20)]
        for k in range(n_grasps):
            w.add_grasp(make_grasp(rng, hid, oids[k % len(oids)], m=5))
    return lib.path


def bench_library(path: Path, lookups: int, repeat: int) -> None:
    from grasplib import indexdata

    lib = Library.open(path)
    snap = lib.snapshot()
    ids = snap.grasp_ids
    pick = ids[:: max(1, len(ids) // lookups)][:lookups]
    print(f"\n{path}: {len(ids)} grasps, {len(snap.object_ids)} objects, {len(snap._segments)} segment(s)")

    def one_by_one():
        s = lib.snapshot()
        for g in pick:
            s.grasps[g]

    def whole_table():
        C.grasps_from_table(lib.snapshot().table("grasps"))

    line(f"{len(pick)} grasp records by id", best(one_by_one, repeat), best(whole_table, repeat))
    def names_from_records():
        s = lib.snapshot()
        return {o: r.name for o, r in C.objects_from_table(s.table("objects"), s.regions).items()}

    line("object names", best(lambda: lib.snapshot().object_names(), repeat), best(names_from_records, repeat))
    seg = snap._segments[0]
    name = max(("labels", "source_files", "regions"), key=lambda n: seg._f[f"grasps/{n}"].shape[0])
    ds = seg._f[f"grasps/{name}"]
    line(f"text column grasps/{name} ({ds.shape[0]} values)", best(lambda: decode_text(ds[()]), repeat),
         best(lambda: np.asarray(ds.asstr()[()], dtype=object), repeat))
    assert decode_text(ds[()]).tolist() == list(ds.asstr()[()])
    params = indexdata.stored_params(snap)
    if params is not None:
        line("load_index (segments merged, staleness)",
             best(lambda: indexdata.load_index(lib.snapshot(), params), repeat))


def bench_corner_normals(scan: str, repeat: int) -> None:
    import trimesh

    from grasplib.mesh import load_mesh
    from grasplib.query.shape import canonical_mesh
    from grasplib.sampling import _smooth_shaded_corners, corner_normals

    path = YCB / scan / "textured.obj"
    if not path.is_file():
        print(f"\nno YCB scan {scan} at {YCB}: corner normals not measured")
        return
    mesh, _ = canonical_mesh(load_mesh(path, units="m")[0])[:2]
    print(f"\n{scan}: {len(mesh.faces)} faces")

    def fresh():
        return trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=False)

    new, ref = corner_normals(fresh()), _smooth_shaded_corners(fresh())
    bad = np.linalg.norm(ref, axis=2) < 0.5
    ref[bad] = np.broadcast_to(np.asarray(mesh.face_normals)[:, None, :], ref.shape)[bad]
    print(f"  corner normals bit-identical to smooth_shaded's: {np.array_equal(new, ref)}")
    line("corner_normals", best(lambda: corner_normals(fresh()), repeat),
         best(lambda: _smooth_shaded_corners(fresh()), repeat))


def bench_phases(libs: list[Path], scan: str, reference: Path, lookups: int, repeat: int) -> None:
    import json
    import statistics
    import subprocess

    trees = {"this tree": REPO, "reference": reference.resolve()}
    obj = YCB / scan / "textured.obj"
    if not obj.is_file():
        print(f"\nno YCB scan {scan} at {YCB}: phases not measured")
        return
    for lib in libs:
        runs = {k: [] for k in trees}
        for _ in range(repeat):
            for name, tree in trees.items():
                env = dict(os.environ, PYTHONPATH=str(tree))
                out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "startup_phases.py"), str(lib),
                                      str(obj), str(lookups)], env=env, cwd=tree, capture_output=True, text=True,
                                     check=True).stdout
                runs[name].append(json.loads(out.strip().splitlines()[-1]))
        la = os.getloadavg()[0]
        print(f"\nphases, {lib} / {scan}: median of {repeat} fresh processes, CPU s (wall s); load {la:.1f}")
        print(f"  {'phase':<28} " + " ".join(f"{k:>18}" for k in trees))
        total = dict.fromkeys(trees, 0.0)
        for key in runs["this tree"][0]:
            cells = []
            for name in trees:
                cpu = statistics.median(r[key][1] for r in runs[name])
                wall = statistics.median(r[key][0] for r in runs[name])
                total[name] += cpu
                cells.append(f"{cpu:8.3f} ({wall:7.3f})")
            print(f"  {key:<28} " + " ".join(f"{c:>18}" for c in cells))
        print(f"  {'sum of CPU':<28} " + " ".join(f"{total[n]:8.3f}".rjust(18) for n in trees)
              + f"   this tree / reference {total['this tree'] / max(total['reference'], 1e-9):.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", action="append", default=None,
                    help="an indexed library (repeatable; default the families and 10k replica libraries)")
    ap.add_argument("--scan", default="022_windex_bottle")
    ap.add_argument("--lookups", type=int, default=25, help="grasps a query looks up (~5 per retrieval batch)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--reference-tree", default=None, metavar="DIR",
                    help="another checkout: the query process's phases, this tree against it")
    ap.add_argument("--synthetic", type=int, default=0, metavar="N",
                    help="also a synthetic library of N grasps (e.g. 100000: the lookups at that size)")
    args = ap.parse_args(argv)
    la = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores; load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} at start")
    libs = [p for p in (map(Path, args.library) if args.library else DEFAULT_LIBRARIES) if p.is_dir()]
    with tempfile.TemporaryDirectory() as tmp:
        if args.synthetic or not libs:
            t = time.perf_counter()
            libs.append(synthetic_library(Path(tmp), args.synthetic or 1000))
            print(f"(synthetic library written in {time.perf_counter() - t:.1f} s)")
        for path in libs:
            bench_library(path, args.lookups, args.repeat)
    bench_corner_normals(args.scan, args.repeat)
    if args.reference_tree and libs:
        bench_phases([p for p in libs if (p / "index").is_dir()], args.scan, Path(args.reference_tree),
                     args.lookups, args.repeat)
    la = os.getloadavg()
    print(f"\nload average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())

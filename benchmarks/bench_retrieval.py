"""The query's retrieve stage alone (``LibraryIndex.rank(query, top=20, prefilter=True)``): time and exactness.

    python benchmarks/bench_retrieval.py [--libraries L1,L2] [--tiles 17] [--scans 022_windex_bottle,...]
                                         [--runs 3] [--reference-tree DIR] [--no-exhaustive]

For every library and YCB scan (sampled as the query samples it: ``params.query_sampling = "geometry"``) it
prints the median wall and CPU seconds of one pre-filtered ranking of the top 20 (the query tree built
beforehand, as the query's sample stage leaves it), how many poses were scored exactly, and checks the
result against exhaustive scoring of every pose (the same 20 poses in the same order, E and E^w bit for bit
equal). Baseline, in the same process: the ``LibraryIndex`` of ``--reference-tree`` (an export of main, e.g.
``git -C /work/main archive main | tar -x -C /tmp/ref``), imported as a separate package and run on the same
arrays; the ratio baseline / this tree is printed.

Libraries: ``--libraries`` (default: the families library and the 10k replica library when they exist),
plus a TILED library (``--tiles`` copies of the first one, 0 for none): SYNTHETIC, stated as such. Tile t > 0
is every pose of the source with its features moved by seeded Gaussian noise of ``--jitter`` metres (a
stand-in for replicas with perturbed wrists); weights, W and ε are the source's; the pre-filter arrays (cells,
descriptors over the source's bins) are computed by the build's own ``index.descriptors.prefilter_arrays``.
The machine's load average is printed beside every figure: the 2 cores are shared.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

YCB = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared")) / "datasets" / "ycb"
DEFAULT_LIBRARIES = [Path.home() / ".cache/grasplib/families-v1-seed0/library", Path("/tmp/qs/rep10000/library")]
DEFAULT_SCANS = "022_windex_bottle,035_power_drill,011_banana"


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def load() -> str:
    return "load %.1f" % os.getloadavg()[0]


def reference_index_class(tree: Path):
    """``LibraryIndex`` of another checkout's ``grasplib``, imported as the package ``_ref_grasplib``."""
    name = "_ref_grasplib"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, tree / "grasplib" / "__init__.py",
                                                      submodule_search_locations=[str(tree / "grasplib")])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return importlib.import_module(name + ".query.retrieval").LibraryIndex


def query_features(scan: str, params):
    """The scan's QueryFeatures as ``GraspQuery.query`` samples them (geometry sampling, canonical faces)."""
    from grasplib.indexdata import QueryFeatures
    from grasplib.mesh import load_mesh
    from grasplib.query.shape import canonical_mesh

    mesh, _ = load_mesh(str(YCB / scan / "textured.obj"), "m")
    mesh, face_mask, _ = canonical_mesh(mesh, None)
    return QueryFeatures(mesh, face_mask, params, np.random.default_rng(int(params.index_seed)))


def library_arrays(path: Path, params) -> tuple[dict, dict]:
    """(arrays, meta) of a stored library's merged index, every array read into memory."""
    from grasplib.indexdata import read_state
    from grasplib.library import Library

    state = read_state(Library.open(path).snapshot())
    arrays, meta = state.merged(params)
    return {k: np.asarray(arrays[k]) for k in arrays}, meta


def tiled_arrays(arrays: dict, meta: dict, tiles: int, jitter: float, params) -> tuple[dict, dict]:
    """SYNTHETIC: ``tiles`` copies of an index, copies after the first with features moved by N(0, jitter²)."""
    from index.descriptors import prefilter_arrays

    rng = np.random.default_rng(12)
    F = np.asarray(arrays["pose_feats"], np.float64).reshape(-1, 3)
    off = np.asarray(arrays["pose_offsets"], np.int64)
    feats = np.concatenate([F] + [F + rng.normal(0.0, jitter, F.shape) for _ in range(tiles - 1)])
    offsets = np.concatenate([off[:1]] + [off[1:] + t * off[-1] for t in range(tiles)])
    out = {"pose_feats": feats, "pose_offsets": offsets}
    for key in ("weights", "numerator", "denominator", "W", "eps"):
        out[key] = np.tile(np.asarray(arrays[key]), tiles)
    out["pose_pairs"] = np.tile(np.asarray(arrays["pose_pairs"]).reshape(-1, 2), (tiles, 1))
    pf = prefilter_arrays(feats, offsets, out["weights"], out["W"], params, bins=np.asarray(arrays["bin_centres"]))
    pf["faiss_index"] = np.zeros(0, np.uint8)  # a merged load's flat search (built from the descriptors)
    out.update(pf)
    m = dict(meta)
    for key in ("grasp_ids", "object_ids", "regions"):
        m[key] = [f"{v}~{t}" if key == "grasp_ids" and t else v for t in range(tiles) for v in meta[key]]
    return out, m


def timed(fn, runs: int):
    """(result, median wall, median CPU) of ``runs`` calls."""
    walls, cpus = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), cpu()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(cpu() - c)
    return out, statistics.median(walls), statistics.median(cpus)


def same(a, b) -> bool:
    return np.array_equal(a.pose, b.pose) and np.array_equal(a.E, b.E) and np.array_equal(a.Ew, b.Ew)


def bench(label: str, arrays: dict, meta: dict, queries: dict, args, params) -> list:
    from grasplib.query.retrieval import LibraryIndex

    new = LibraryIndex(arrays, meta, workers=args.workers, params=params)
    ref = (reference_index_class(Path(args.reference_tree))(arrays, meta, workers=args.workers, params=params)
           if args.reference_tree else None)
    n_feat = len(new.feats)
    cells = len(arrays["cell_centres"])
    print(f"\n{label}: {new.n_poses} poses, {n_feat} pose features, {cells} cells ({load()})")
    rows = []
    for scan, qf in queries.items():
        tree = qf.tree
        new.rank(tree, top=args.top, prefilter=True)  # first use loads the pre-filter arrays
        r, w, c = timed(lambda: new.rank(tree, top=args.top, prefilter=True), args.runs)
        line = f"  {scan:<20} this tree {w:6.3f} s wall {c:6.3f} s CPU  scored {r.attrs['n_scored']:6d}"
        if ref is not None:
            ref.rank(tree, top=args.top, prefilter=True)
            rb, wb, cb = timed(lambda: ref.rank(tree, top=args.top, prefilter=True), args.runs)
            line += (f" | reference {wb:6.3f} wall {cb:6.3f} CPU  scored {rb.attrs['n_scored']:6d}"
                     f" | ratio wall {wb / w:5.2f} CPU {cb / c:5.2f} | same as reference {same(r, rb)}")
        if not args.no_exhaustive:
            full = new.rank(tree, top=args.top, prefilter=False)
            line += f" | exact (= exhaustive) {same(r, full)}"
        print(line + f" ({load()})", flush=True)
        rows.append((label, scan, w, c, same(r, full) if not args.no_exhaustive else None))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--libraries", default=",".join(str(p) for p in DEFAULT_LIBRARIES if p.is_dir()))
    ap.add_argument("--tiles", type=int, default=17, help="copies of the first library in the tiled one (0: none)")
    ap.add_argument("--jitter", type=float, default=2e-4, help="feature noise (m) of the tiled copies")
    ap.add_argument("--scans", default=DEFAULT_SCANS)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--workers", type=int, default=None, help="threads of the tree searches (default: every core)")
    ap.add_argument("--reference-tree", default="/tmp/ref-retrieve" if Path("/tmp/ref-retrieve").is_dir() else None)
    ap.add_argument("--no-exhaustive", action="store_true", help="skip the exhaustive check")
    args = ap.parse_args(argv)
    from grasplib.params import DEFAULT

    scans = [s for s in args.scans.split(",") if s and (YCB / s / "textured.obj").is_file()]
    if not scans:
        print(f"no YCB scans at {YCB}: nothing to measure")
        return 0
    queries = {s: query_features(s, DEFAULT) for s in scans}
    for s, qf in queries.items():
        t, c = time.perf_counter(), cpu()
        _ = qf.tree
        print(f"query {s}: {len(qf.feats)} features, tree {time.perf_counter() - t:.3f} s wall "
              f"{cpu() - c:.3f} s CPU (not in the figures below)")
    libs = [Path(p) for p in args.libraries.split(",") if p]
    rows, first = [], None
    for path in libs:
        arrays, meta = library_arrays(path, DEFAULT)
        first = first or (arrays, meta, path)
        rows += bench(str(path), arrays, meta, queries, args, DEFAULT)
    if args.tiles > 1 and first is not None:
        t, c = time.perf_counter(), cpu()
        arrays, meta = tiled_arrays(first[0], first[1], args.tiles, args.jitter, DEFAULT)
        print(f"\n(tiled library built in {time.perf_counter() - t:.1f} s wall {cpu() - c:.1f} s CPU)")
        rows += bench(f"SYNTHETIC {args.tiles} tiles of {first[2]} (jitter {args.jitter:g} m)", arrays, meta,
                      queries, args, DEFAULT)
    bad = [r for r in rows if r[4] is False]
    print("\nexact against exhaustive scoring: " + ("every case" if not bad else f"FAILED in {len(bad)} cases"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

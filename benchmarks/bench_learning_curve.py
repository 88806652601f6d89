"""The learning curve (issue 13, item 4): does more authored data give better grasps on unseen objects?

    python benchmarks/bench_learning_curve.py --families DIR [--sizes 42,500,2000,all] [--quick | --scans a,b]
                                              [--precision-sizes 42,500] [--precision-scans N]
                                              [--precision-sample 100] [--no-physics] [--k 5] [--out DIR] [--merge]
                                              [--library-all DIR/library] [--keep-libraries DIR]

``DIR`` is a built families dataset (``python datasets/families/build.py``: its ``manifest.toml``, captures and
meshes). Libraries are built as a user would (``grasplib init / ingest / index build``): the bundled 42 grasps
(paper17 + ycb) for the size ``42``, else the bundled ones plus the first ``size - 42`` grasps of the families
manifest (its objects come index-major, object 0 of every family first, so every prefix spans every family,
and the prefix of a smaller build, ``build.py --per-family N``, is the same grasps), for each ``--sizes`` entry
(``all``: the whole manifest). On each, with ``benchmarks/bench_realism.py``'s own
measures (nothing re-implemented, nothing tuned: default Params):

- **valid top-1** on the shared YCB scans that have no grasp in any bundled library (``check_grasp`` and,
  unless ``--no-physics``, the MuJoCo hold test), ``bench_realism.run_table``;
- **precision@k** against random-k at every size (``bench_realism.run_precision_sampled``): the k poses E^w
  ranks first (and the query's own first batch, E^w order with at most ``retrieve_per_object`` poses of one
  source object) run through the query's stages and counted valid (at least one candidate passes the query's
  check_grasp); random-k's expectation k·f estimated from a seeded uniform sample of ``--precision-sample``
  library poses (f the fraction valid in it), with its standard error. A pose's outcome does not depend on
  the library, so the outcomes are cached per (scan, grasp) across sizes (``learning_curve_validity.json``
  in ``--out``, kept by ``--merge``) and nested libraries share their draws.

Prints the table; ``--out`` writes ``learning_curve.csv``, ``learning_curve.md``, ``learning_curve.png`` and
``learning_curve_scans.csv`` (per size and scan: candidates, the top-1's source object, which check or the
hold test it failed). ``--merge`` keeps the rows of other sizes already in ``--out`` (sizes
measured in separate runs, e.g. the small ones while the large library is still building).
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bench_realism as br  # noqa: E402


def subset_manifest(families: Path, n: int | None, path: Path) -> int:
    """Write a manifest of the first ``n`` grasps (all when None) of the families manifest, with absolute
    paths; returns the number of grasps."""
    from grasplib import _toml
    from grasplib.author import toml_text

    doc = _toml.loads((families / "manifest.toml").read_text(encoding="utf-8"))
    grasps = doc["grasps"][: n if n is not None else None]
    used = {g["object"] for g in grasps}
    ds = dict(doc["dataset"])
    ds["mesh_root"] = str((families / doc["dataset"].get("mesh_root", "meshes")).resolve())
    ds["name"] = f"{ds.get('name', 'families')}-{len(grasps)}"
    objects = [o for o in doc["objects"] if o["name"] in used]
    for g in grasps:
        g["capture"] = str((families / g["capture"]).resolve())
    out = {"dataset": ds, "objects": objects, "grasps": grasps}
    if doc.get("regions"):
        out["regions"] = [r for r in doc["regions"] if r["object"] in used]
    path.write_text(toml_text(out), encoding="utf-8")
    return len(grasps)


def build_library(tmp: Path, label: str, families_manifest: Path | None, start: Path | None = None) -> Path:
    """A library of the bundled grasps plus those of ``families_manifest`` (none: the bundled 42 alone).

    ``start``: an indexed library of exactly that manifest's grasps (e.g. the families build's ``library/``),
    copied, the bundled grasps ingested into the copy and its index updated (an incremental build: it equals a
    full rebuild, docs/index.md) instead of ingesting and indexing everything again."""
    import shutil

    d = tmp / f"lib_{label}"
    t = time.perf_counter()
    if d.with_name(d.name + ".built").is_file():  # a kept library of an earlier run (--keep-libraries)
        print(f"library {label}: reused {d}", flush=True)
        return d
    if d.exists():  # an unfinished one
        shutil.rmtree(d)
    if start is not None:
        shutil.copytree(start, d)
        br._cli("ingest", br.REPO / "datasets" / "paper17" / "manifest.toml", "--library", d)
        br._cli("ingest", br.REPO / "datasets" / "ycb" / "manifest.toml", "--library", d, "--mesh-root", br.YCB)
        br._cli("index", "build", "--library", d)
        print(f"library {label}: {start} + the bundled grasps, built in {time.perf_counter() - t:.0f} s", flush=True)
        d.with_name(d.name + ".built").write_text(str(start), encoding="utf-8")
        return d
    br._cli("init", "--library", d)
    br._cli("ingest", br.REPO / "datasets" / "paper17" / "manifest.toml", "--library", d)
    br._cli("ingest", br.REPO / "datasets" / "ycb" / "manifest.toml", "--library", d, "--mesh-root", br.YCB)
    if families_manifest is not None:
        # the subset manifest names the families' meshes and captures by absolute paths, outside its folder
        br._cli("ingest", families_manifest, "--library", d, "--allow-outside-paths")
    br._cli("index", "build", "--library", d)
    print(f"library {label}: built in {time.perf_counter() - t:.0f} s", flush=True)
    d.with_name(d.name + ".built").write_text(str(families_manifest), encoding="utf-8")
    return d


def plot(rows: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    n = [r["grasps"] for r in rows]
    axes[0].plot(n, [100 * r["valid_top1"] for r in rows], "o-", label="valid top-1")
    axes[0].plot(n, [100 * r["checks_top1"] for r in rows], "s--", label="top-1 passes check_grasp")
    axes[0].set(xscale="log", xlabel="library size (grasps)", ylabel="% of unseen scans", ylim=(0, 105),
                title="valid top-1 on unseen YCB scans")
    axes[0].legend()
    pr = [r for r in rows if r.get("ew_found") not in (None, "")]
    if pr:
        x = [r["grasps"] for r in pr]
        axes[1].plot(x, [r["ew_found"] for r in pr], "o-", label="E^w top-k")
        if all(r.get("query_found") not in (None, "") for r in pr):
            axes[1].plot(x, [r["query_found"] for r in pr], "^-", label="query's first k (per-object cap)")
        axes[1].errorbar(x, [r["random_found"] for r in pr],
                         yerr=[2 * float(r.get("random_se") or 0.0) for r in pr], fmt="s--", capsize=3,
                         label="random-k (± 2 s.e.)")
        axes[1].set(xscale="log", xlabel="library size (grasps)", ylabel="valid poses among k (mean per scan)",
                    ylim=(0, None),
                    title="retrieval: E^w top-k vs random-k")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _scan_row(r: dict) -> dict:
    """One scan's outcome: candidates, the top-1's source object (a families object names its family), its
    checks and hold test."""
    return {k: r.get(k, "") for k in ("scan", "n_candidates", "reason", "top1_source", "top1_type", "top1_checks_valid",
                                     "top1_failed", "top1_held", "top1_hold_mm", "top1_valid", "top1_Q",
                                     "query_s")}


def _merged(path: Path, rows: list, key: str) -> list:
    """Rows of ``path`` (a CSV written by an earlier run) whose ``key`` is not among ``rows``', then ``rows``,
    sorted by ``key``."""
    with open(path, newline="", encoding="utf-8") as fh:
        old = list(csv.DictReader(fh))
    mine = {str(r[key]) for r in rows}
    keep = []
    for r in old:
        if r[key] in mine:
            continue
        for k, v in r.items():  # back to numbers where they were numbers
            if v in ("", "None"):  # csv writes None as ""
                r[k] = None
                continue
            try:
                r[k] = int(v)
            except ValueError:
                try:
                    r[k] = float(v)
                except ValueError:
                    r[k] = {"True": True, "False": False}.get(v, v)
        keep.append(r)
    return sorted(keep + rows, key=lambda r: int(r[key]))


def write_outputs(rows: list, scan_rows: list, args, physics: bool, t0: float, final: bool = False) -> None:
    """The table (printed when ``final``) and, with ``--out``, the CSVs, markdown and plot (after every size,
    so an interrupted run keeps what it measured)."""
    if args.merge and args.out and (Path(args.out) / "learning_curve.csv").is_file():
        rows = _merged(Path(args.out) / "learning_curve.csv", rows, "grasps")
        scan_rows = _merged(Path(args.out) / "learning_curve_scans.csv", scan_rows, "grasps")
    md = ["| library (grasps) | unseen scans | >= 1 candidate | top-1 passes check_grasp | valid top-1"
          f"{' (+ hold test)' if physics else ''} | E^w top-{args.k}: valid poses | query's first {args.k} | "
          f"random-{args.k} (± s.e.) | E^w / random | precision scans | query s |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]

    def num(v, fmt="{:.2f}"):
        return "-" if v in (None, "") or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    for r in rows:
        rd = "-" if r.get("random_found") in (None, "") else f"{num(r['random_found'])} ± {num(r.get('random_se'))}"
        ratio = (r["ew_found"] / r["random_found"] if r.get("ew_found") not in (None, "")
                 and r.get("random_found") not in (None, "") and r["random_found"] else None)
        md.append(f"| {r['grasps']} | {r['scans']} | {r['with_candidate']:.0%} | {r['checks_top1']:.0%} | "
                  f"{r['valid_top1']:.0%} ({round(r['valid_top1'] * r['scans'])} / {r['scans']}) | "
                  f"{num(r.get('ew_found'))} | {num(r.get('query_found'))} | {rd} | {num(ratio, '{:.2f}×')} | "
                  f"{num(r.get('precision_n_scans'), '{:d}')} | {r['median_query_s']:.1f} |")
    text = "\n".join(md) + f"\n\nbench_learning_curve: {time.perf_counter() - t0:.0f} s on this machine.\n"
    if final:
        print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "learning_curve.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(c for r in rows for c in r)), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
        if scan_rows:
            cols = list(dict.fromkeys(c for r in scan_rows for c in r))
            with open(out / "learning_curve_scans.csv", "w", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=cols, lineterminator="\n")
                w.writeheader()
                w.writerows(scan_rows)
        (out / "learning_curve.md").write_text(text, encoding="utf-8")
        plot(rows, out / "learning_curve.png")
        if final:
            print(f"wrote {out}/learning_curve.csv, .md, .png, learning_curve_scans.csv")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", required=True, help="a built families dataset folder (with manifest.toml)")
    ap.add_argument("--sizes", default="42,500,2000,all",
                    help="library sizes in grasps (42: the bundled libraries alone; all: the whole families manifest)")
    ap.add_argument("--quick", action="store_true", help=f"only the unseen ones of {', '.join(br.QUICK)}")
    ap.add_argument("--scans", default=None, help="comma-separated scan ids")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--no-physics", action="store_true", help="valid = check_grasp only (no MuJoCo hold test)")
    ap.add_argument("--precision-sizes", default=None,
                    help="sizes at which to measure precision@k (default: every size; '' for none)")
    ap.add_argument("--precision-scans", type=int, default=None, metavar="N",
                    help="precision on the first N unseen scans only (default: all)")
    ap.add_argument("--precision-sample", type=int, default=100, metavar="M",
                    help="library poses sampled (seeded) per scan to estimate random-k (default 100)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--library-all", default=None, metavar="LIB",
                    help="for the size 'all': start from a copy of this indexed library of the whole families "
                         "manifest (e.g. DIR/library) and add the bundled grasps (an incremental index build)")
    ap.add_argument("--keep-libraries", default=None, metavar="DIR",
                    help="build the libraries in DIR and keep them (default: a temporary folder)")
    ap.add_argument("--merge", action="store_true", help="keep the other sizes' rows already in --out")
    args = ap.parse_args(argv)
    if not (br.YCB / "objects.csv").is_file():
        print(f"the YCB scans are not at {br.YCB} (set GRASPLIB_SHARED): nothing to measure")
        return 1
    from grasplib.library import Library
    from grasplib.params import DEFAULT

    families = Path(args.families).expanduser()
    items = br.scans()
    if args.scans:
        items = [s for s in items if s["id"] in set(args.scans.split(","))]
    elif args.quick:
        items = [s for s in items if s["id"] in br.QUICK]
    seen = br.seen_scans()
    unseen = [s for s in items if s["id"] not in seen]
    physics = not args.no_physics
    prec_sizes = (None if args.precision_sizes is None else
                  set(args.precision_sizes.split(",")) if args.precision_sizes else set())
    cache_path = Path(args.out) / "learning_curve_validity.json" if args.out else None
    cache = {}
    if cache_path is not None and args.merge and cache_path.is_file():
        cache = json.loads(cache_path.read_text(encoding="utf-8"))
    rows, scan_rows = [], []
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if args.keep_libraries:
            tmp = Path(args.keep_libraries).expanduser()
            tmp.mkdir(parents=True, exist_ok=True)
        else:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench_lc_")))
        sizes = [(s, None if s == "all" else max(0, int(s) - 42)) for s in args.sizes.split(",")]
        done_n = set()
        for label, n_fam in sizes:
            man = None
            n = 42
            if label not in ("42", "0"):
                man = tmp / f"families_{label}.toml"
                n = 42 + subset_manifest(families, n_fam, man)
                if n in done_n:  # the families dataset is smaller than this size: the same library again
                    continue
            done_n.add(n)
            start = Path(args.library_all).expanduser() if label == "all" and args.library_all else None
            lib = build_library(tmp, label, man, start)
            n_lib = len(Library.open(lib).snapshot().grasp_ids)
            if n_lib != n:
                raise SystemExit(f"library {label} holds {n_lib} grasps, not the {n} of its manifests")
            results: dict = {}
            table, _ = br.run_table({label: lib}, unseen, seen, DEFAULT, args.k, physics, results)
            scan_rows += [dict(_scan_row(r), grasps=n) for r in table]
            row = {"size": label, "grasps": n, "scans": len(unseen),
                   "with_candidate": sum(r["n_candidates"] > 0 for r in table) / max(len(table), 1),
                   "valid_top1": sum(bool(r.get("top1_valid")) for r in table) / max(len(table), 1),
                   "checks_top1": sum(bool(r.get("top1_checks_valid")) for r in table) / max(len(table), 1),
                   "median_query_s": statistics.median(r["query_s"] for r in table) if table else math.nan,
                   "ew_found": None, "query_found": None, "random_found": None, "random_se": None,
                   "precision_n_scans": None, "precision_sample": None, "precision_scans": ""}
            rows.append(row)
            write_outputs(rows, scan_rows, args, physics, t0)  # the table row first: precision takes long
            if prec_sizes is None or label in prec_sizes or str(n) in prec_sizes:
                print(f"precision@{args.k}: {len(unseen[: args.precision_scans])} scans, {args.precision_sample} "
                      f"sampled poses each", flush=True)
                prec = br.run_precision_sampled(label, lib, unseen[: args.precision_scans], DEFAULT, args.k,
                                                args.precision_sample, seed=0, results=results, cache=cache)
                summ = br.precision_summary(prec)
                row.update(ew_found=summ["ew_found"], query_found=summ["query_found"],
                           random_found=summ["random_found"], random_se=summ["random_se"],
                           precision_n_scans=summ["scans"], precision_sample=args.precision_sample,
                           precision_scans=",".join(r["scan"] for r in prec))
                by_scan = {r["scan"]: r for r in prec}
                for sr in scan_rows:
                    p = by_scan.get(sr["scan"]) if sr["grasps"] == n else None
                    if p:
                        sr.update(ew_valid=p["ew_found"], query_valid=p["query_found"],
                                  random_valid=p["random_found"], sample_valid=p["sample_valid"],
                                  sample=p["sample"])
                if cache_path is not None:
                    cache_path.parent.mkdir(parents=True, exist_ok=True)
                    cache_path.write_text(json.dumps(cache, sort_keys=True), encoding="utf-8")
                write_outputs(rows, scan_rows, args, physics, t0)
            print(f"size {n}: valid top-1 {row['valid_top1']:.0%} of {len(unseen)} unseen scans "
                  f"(check only {row['checks_top1']:.0%}); E^w {row['ew_found']} vs random {row['random_found']}",
                  flush=True)
    write_outputs(rows, scan_rows, args, physics, t0, final=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

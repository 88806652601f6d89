"""The learning curve (issue 13, item 4): does more authored data give better grasps on unseen objects?

    python benchmarks/bench_learning_curve.py --families DIR [--sizes 42,500,2000,all] [--quick | --scans a,b]
                                              [--precision-sizes 42,500] [--precision-scans 4] [--no-physics]
                                              [--k 5] [--out DIR] [--merge]

``DIR`` is a built families dataset (``python datasets/families/build.py``: its ``manifest.toml``, captures and
meshes). Libraries are built as a user would (``grasplib init / ingest / index build``): the bundled 42 grasps
(paper17 + ycb) for the size ``42``, else the bundled ones plus the first ``size - 42`` grasps of the families
manifest (its objects come index-major, object 0 of every family first, so every prefix spans every family,
and the prefix of a smaller build, ``build.py --per-family N``, is the same grasps), for each ``--sizes`` entry
(``all``: the whole manifest). On each, with ``benchmarks/bench_realism.py``'s own
measures (nothing re-implemented, nothing tuned: default Params):

- **valid top-1** on the shared YCB scans that have no grasp in any bundled library (``check_grasp`` and,
  unless ``--no-physics``, the MuJoCo hold test), ``bench_realism.run_table``;
- **precision@k** against random-k (``bench_realism.run_precision``: exhaustive alignment of every library
  pose, so it costs a query per pose: only for ``--precision-sizes`` and the first ``--precision-scans``).

Prints the table; ``--out`` writes ``learning_curve.csv``, ``learning_curve.md``, ``learning_curve.png`` and
``learning_curve_scans.csv`` (per size and scan: candidates, the top-1's source object, which check or the
hold test it failed). ``--merge`` keeps the rows of other sizes already in ``--out`` (sizes
measured in separate runs, e.g. the small ones while the large library is still building).
"""
from __future__ import annotations

import argparse
import csv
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


def build_library(tmp: Path, label: str, families_manifest: Path | None) -> Path:
    d = tmp / f"lib_{label}"
    t = time.perf_counter()
    br._cli("init", "--library", d)
    br._cli("ingest", br.REPO / "datasets" / "paper17" / "manifest.toml", "--library", d)
    br._cli("ingest", br.REPO / "datasets" / "ycb" / "manifest.toml", "--library", d, "--mesh-root", br.YCB)
    if families_manifest is not None:
        # the subset manifest names the families' meshes and captures by absolute paths, outside its folder
        br._cli("ingest", families_manifest, "--library", d, "--allow-outside-paths")
    br._cli("index", "build", "--library", d)
    print(f"library {label}: built in {time.perf_counter() - t:.0f} s", flush=True)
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
    pr = [r for r in rows if r.get("ew_found") is not None]
    if pr:
        axes[1].plot([r["grasps"] for r in pr], [r["ew_found"] for r in pr], "o-", label="E^w top-k")
        axes[1].plot([r["grasps"] for r in pr], [r["random_found"] for r in pr], "s--", label="random-k")
        axes[1].set(xscale="log", xlabel="library size (grasps)", ylabel="valid poses found (mean per scan)",
                    title="retrieval: E^w top-k vs random-k")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _scan_row(r: dict) -> dict:
    """One scan's outcome: candidates, the top-1's source object (a families object names its family), its
    checks and hold test."""
    return {k: r.get(k, "") for k in ("scan", "n_candidates", "reason", "top1_source", "top1_checks_valid",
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
          f"{' (+ hold test)' if physics else ''} | E^w top-{args.k} valid found | random-{args.k} | query s |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ew = "-" if r["ew_found"] is None else f"{r['ew_found']:.2f}"
        rd = "-" if r["random_found"] is None else f"{r['random_found']:.2f}"
        md.append(f"| {r['grasps']} | {r['scans']} | {r['with_candidate']:.0%} | {r['checks_top1']:.0%} | "
                  f"{r['valid_top1']:.0%} | {ew} | {rd} | {r['median_query_s']:.1f} |")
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
    ap.add_argument("--precision-sizes", default="42,500", help="sizes at which to measure precision@k")
    ap.add_argument("--precision-scans", type=int, default=4, metavar="N")
    ap.add_argument("--out", default=None)
    ap.add_argument("--merge", action="store_true", help="keep the other sizes' rows already in --out")
    args = ap.parse_args(argv)
    if not (br.YCB / "objects.csv").is_file():
        print(f"the YCB scans are not at {br.YCB} (set GRASPLIB_SHARED): nothing to measure")
        return 1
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
    prec_sizes = set(args.precision_sizes.split(",")) if args.precision_sizes else set()
    rows, scan_rows = [], []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_lc_") as tmpd:
        tmp = Path(tmpd)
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
            lib = build_library(tmp, label, man)
            table, _ = br.run_table({label: lib}, unseen, seen, DEFAULT, args.k, physics)
            scan_rows += [dict(_scan_row(r), grasps=n) for r in table]
            row = {"size": label, "grasps": n, "scans": len(unseen),
                   "with_candidate": sum(r["n_candidates"] > 0 for r in table) / max(len(table), 1),
                   "valid_top1": sum(bool(r.get("top1_valid")) for r in table) / max(len(table), 1),
                   "checks_top1": sum(bool(r.get("top1_checks_valid")) for r in table) / max(len(table), 1),
                   "median_query_s": statistics.median(r["query_s"] for r in table) if table else math.nan,
                   "ew_found": None, "random_found": None, "precision_scans": ""}
            rows.append(row)
            write_outputs(rows, scan_rows, args, physics, t0)  # the table row first: precision takes long
            if label in prec_sizes or str(n) in prec_sizes:
                prec = br.run_precision({label: lib}, unseen[: args.precision_scans], DEFAULT, args.k)
                row["ew_found"] = statistics.mean(r["ew_found"] for r in prec) if prec else math.nan
                row["random_found"] = statistics.mean(r["random_found"] for r in prec) if prec else math.nan
                row["precision_scans"] = ",".join(r["scan"] for r in prec)
                write_outputs(rows, scan_rows, args, physics, t0)
            print(f"size {n}: valid top-1 {row['valid_top1']:.0%} of {len(unseen)} unseen scans "
                  f"(check only {row['checks_top1']:.0%}); E^w {row['ew_found']} vs random {row['random_found']}",
                  flush=True)
    write_outputs(rows, scan_rows, args, physics, t0, final=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What the query's budget buys: validity of the top-1 on unseen scans against the work a query does.

    python benchmarks/bench_query_budget.py --library DIR [--configs default,retrieve_max_poses=10,...]
                                            [--scans a,b | --quick] [--no-physics] [--out FILE.csv]

A query aligns poses in E^w order, batches of ``top_poses``, until a candidate passes every check with
Q > ``min_quality`` or ``retrieve_max_poses`` poses were aligned; each pose keeps at most
``max_alignments_per_pose`` transforms (the best-matching first) out of its first ``align_max_pairs`` feature
pairs. These caps bound the time of a query; this script measures what each setting costs in answers, so
that a default is chosen on evidence rather than on speed alone.

For each configuration (``default``, or ``field=value[+field=value...]`` overriding the defaults of
``grasplib.params``) and each shared YCB scan that has no grasp in ``datasets/ycb`` (the scans nobody tuned
to; ``--quick``: four of them), it runs the query in this process on ``--library`` (task hold, the scan's
mass, top 5) and measures the top-1 as ``benchmarks/bench_realism.py`` does (``check_grasp``, and unless
``--no-physics`` the MuJoCo hold test). It prints per configuration: scans with a candidate, valid top-1,
top-1 with Q > 0, the median and total of the queries' CPU time and their in-process wall, poses aligned,
transforms, and how many top-1s are the default's (same source grasp, wrist within 1 mm / 1°), with the
CPU ratio against ``default`` run in the same process. Configurations run one after the other, scans in
the same order, so the ratio is load-independent enough; the CPU time is the process's (every thread).
"""
from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bench_realism as br  # noqa: E402


def parse_config(text: str) -> dict:
    """``"default"`` -> {}; ``"a=1+b=2.5"`` -> {"a": 1, "b": 2.5} (ints, floats, true/false, else strings)."""
    if text == "default":
        return {}
    out = {}
    for part in text.split("+"):
        k, _, v = part.partition("=")
        if not _:
            raise SystemExit(f"bad configuration {text!r}: expected field=value[+field=value...]")
        for conv in (int, float):
            try:
                out[k] = conv(v)
                break
            except ValueError:
                pass
        else:
            out[k] = {"true": True, "false": False}.get(v.lower(), v)
    return out


def run_config(gq, items, physics: bool) -> list:
    """One row per scan: the top-1's measures and the query's cost."""
    from grasplib.mesh import load_mesh
    from grasplib.proximity import SurfaceQuery

    rows = []
    for s in items:
        mesh, _ = load_mesh(s["path"], units="m")
        c0, t0 = time.process_time(), time.perf_counter()
        res = gq.run(mesh, mass=s["mass"], name=s["id"])
        row = {"scan": s["id"], "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0,
               "n_candidates": len(res.candidates), "poses": res.meta.get("n_retrieved", 0),
               "transforms": res.meta.get("n_transforms", 0), "top1_valid": False, "top1_Q": float("nan")}
        if res.candidates:
            c = res.candidates[0]
            row.update(br.evaluate_top1(c, res.hands[c.grasp_id], mesh, SurfaceQuery(mesh), s["mass"],
                                        gq.params, physics))
            row["top1_grasp"] = c.grasp_id
            row["top1_wrist"] = c.wrist_pose
        rows.append(row)
    return rows


def summary(label: str, rows: list, base: list | None) -> dict:
    """The configuration's line of the table."""
    n = len(rows)
    same = None
    if base is not None:
        same = 0
        for r, b in zip(rows, base):
            if r.get("top1_grasp") is None and b.get("top1_grasp") is None:
                same += 1
            elif r.get("top1_grasp") == b.get("top1_grasp"):
                mm, deg = br.same_wrist(r["top1_wrist"], b["top1_wrist"])
                same += mm <= 1.0 and deg <= 1.0
    return {"config": label, "scans": n, "with_candidate": sum(r["n_candidates"] > 0 for r in rows),
            "valid_top1": sum(bool(r["top1_valid"]) for r in rows),
            "checks_valid_top1": sum(bool(r.get("top1_checks_valid")) for r in rows),
            "top1_Q_positive": sum(r["top1_Q"] > 0 for r in rows),
            "cpu_median_s": statistics.median(r["cpu_s"] for r in rows), "cpu_total_s": sum(r["cpu_s"] for r in rows),
            "wall_median_s": statistics.median(r["wall_s"] for r in rows),
            "poses_median": statistics.median(r["poses"] for r in rows),
            "transforms_median": statistics.median(r["transforms"] for r in rows), "same_top1": same}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--library", required=True, help="an indexed library folder")
    ap.add_argument("--configs", default="default,retrieve_max_poses=10,max_alignments_per_pose=1000",
                    help="comma-separated: default, or field=value[+field=value...] (default: %(default)s)")
    ap.add_argument("--scans", default=None, help="comma-separated scan ids (default: every unseen scan)")
    ap.add_argument("--quick", action="store_true", help=f"only the unseen ones of {', '.join(br.QUICK)}")
    ap.add_argument("--no-physics", action="store_true", help="valid = check_grasp only (no MuJoCo hold test)")
    ap.add_argument("--out", default=None, help="write every (configuration, scan) row to this CSV")
    args = ap.parse_args(argv)

    from grasplib.library import Library
    from grasplib.params import DEFAULT
    from grasplib.query import GraspQuery

    seen = br.seen_scans()
    items = [s for s in br.scans() if s["id"] not in seen]
    if args.scans:
        items = [s for s in items if s["id"] in set(args.scans.split(","))]
    elif args.quick:
        items = [s for s in items if s["id"] in br.QUICK]
    labels = args.configs.split(",")
    if labels[0] != "default":
        labels.insert(0, "default")  # the baseline every ratio and "same top-1" refers to
    lib = Library.open(args.library)
    print(f"library {args.library}: {len(items)} unseen scans, physics {'off' if args.no_physics else 'on'}",
          flush=True)
    results, lines = {}, []
    for label in labels:
        params = DEFAULT.replace(**parse_config(label))
        gq = GraspQuery(lib, params, task="hold", top=5)
        rows = run_config(gq, items, not args.no_physics)
        results[label] = rows
        lines.append(summary(label, rows, results.get("default") if label != "default" else None))
        s = lines[-1]
        print(f"  {label:<48} valid top-1 {s['valid_top1']:>2}/{s['scans']}  Q>0 {s['top1_Q_positive']:>2}  "
              f"CPU median {s['cpu_median_s']:.2f} s total {s['cpu_total_s']:.1f} s  poses {s['poses_median']:g}",
              flush=True)
    base = lines[0]
    print()
    print("| configuration | with a candidate | valid top-1 | top-1 passes the checks | top-1 Q > 0 | same top-1 as "
          "default | CPU median (s) | CPU total (s) | CPU / default | wall median (s) | poses (median) | "
          "transforms (median) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for s in lines:
        print(f"| {s['config']} | {s['with_candidate']}/{s['scans']} | {s['valid_top1']}/{s['scans']} | "
              f"{s['checks_valid_top1']}/{s['scans']} | {s['top1_Q_positive']}/{s['scans']} | "
              f"{'-' if s['same_top1'] is None else str(s['same_top1']) + '/' + str(s['scans'])} | "
              f"{s['cpu_median_s']:.2f} | {s['cpu_total_s']:.1f} | {s['cpu_total_s'] / base['cpu_total_s']:.2f} | "
              f"{s['wall_median_s']:.2f} | {s['poses_median']:g} | {s['transforms_median']:g} |")
    if args.out:
        keys = ["config", "scan", "n_candidates", "top1_valid", "top1_checks_valid", "top1_failed", "top1_held",
                "top1_Q", "top1_source", "top1_grasp", "top1_pen_mm", "cpu_s", "wall_s", "poses", "transforms"]
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, keys, extrasaction="ignore")
            w.writeheader()
            for label, rows in results.items():
                for r in rows:
                    w.writerow({"config": label, **r})
        print(f"rows: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

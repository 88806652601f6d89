"""``grasplib query MESH --library DIR --out DIR``: ranked grasps of a new object (docs/query.md)."""
from __future__ import annotations

import math
import sys

from . import _args
from ._json import add_json_argument, print_json
from ._params import add_params_argument, params_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "query", help="find grasps of a new object in a library (retrieve, align, prune, refine, score)",
        description="Rank the library's grasps for a query mesh (whole or a region): E^w retrieval, triangle "
                    "alignment, pruning, clustering, IK refinement and the tendon quality LP. Writes "
                    "candidates.json, candidates.csv, poses.csv, a PNG per candidate and a GLB scene.")
    p.add_argument("mesh", help="query mesh file (OBJ, PLY, STL, ...)")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory (indexed)")
    p.add_argument("--units", choices=("m", "cm", "mm"), default=None, help="mesh units (default: detect)")
    p.add_argument("--region", default=None, metavar="SELECTOR",
                   help="part of the mesh to grasp (metres): box:x0,y0,z0,x1,y1,z1 | sphere:x,y,z,r | "
                        "halfspace:px,py,pz,nx,ny,nz | faces:i,j,... | a JSON selector like "
                        "'{\"box\": {\"min\": [..], \"max\": [..]}}' (default: the whole mesh)")
    p.add_argument("--task", default="hold", metavar="NAME|FILE",
                   help="built-in task (hold, lift, pour, any) or a task file (.toml/.json); default hold")
    p.add_argument("--mass", type=_args.finite_positive_float, default=math.nan, metavar="KG",
                   help="query object mass for the task forces (default: unit forces, ranking only)")
    p.add_argument("--top", type=_args.positive_int, default=10, metavar="K",
                   help="candidates to keep and draw (default 10)")
    p.add_argument("--seed", type=_args.seed, default=None, metavar="S", help="random seed (default params.seed)")
    p.add_argument("--explain", action="append", default=[], metavar="POSE",
                   help="say where and why a pose (grasp id prefix or object name) fell out; repeatable")
    p.add_argument("--rebuild-index", action="store_true", help="rebuild a stale or missing index first")
    p.add_argument("--no-render", action="store_true", help="skip the PNG and GLB pictures")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--workers", type=_args.non_negative_int, default=None, metavar="N",
                   help="threads (default: Params.workers, 0 = every core); no result depends on it")
    p.add_argument("--any-size", action="store_true",
                   help="accept a mesh of any size (default: 5 mm to 2 m, the sizes of hand-held objects)")
    add_params_argument(p)
    add_json_argument(p, "the summary (candidates, drops by stage, timings, files written, --explain texts)")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    from grasplib.errors import StaleIndexError
    from grasplib.inputs import use_limits
    from grasplib.library import Library
    from grasplib.query import GraspQuery

    lib = Library.open(args.library)
    snap = lib.snapshot()  # one snapshot for the parameters and the query (its files opened and verified once)
    # --params FILE, else the parameters the index was built with (and --seed, --any-size, --workers)
    params = _args.size_params(args, params_from_args(args, snap))
    if args.workers is not None:
        params = params.replace(workers=args.workers)
    try:
        gq = GraspQuery(snap, params, task=args.task, mass=args.mass, top=args.top)
    except StaleIndexError as e:
        if not args.rebuild_index:
            raise StaleIndexError(f"{e.message} (or pass --rebuild-index)", path=args.library) from None
        import index

        print(f"rebuilding the index: {e.message}", file=sys.stderr if args.json else sys.stdout)
        index.build(lib, params, progress=True)
        gq = GraspQuery(lib, params, task=args.task, mass=args.mass, top=args.top)
    with use_limits(params):  # the mesh size check honours --any-size / --params
        res = gq.run(args.mesh, region=args.region, seed=args.seed, units=args.units, name=args.mesh)
    paths = res.save(Path(args.out), render=not args.no_render)
    if args.json:
        print_json(summary_doc(res, paths, {key: res.explain(key) for key in args.explain}))
        return 0
    print(summary(res, paths))
    for key in args.explain:
        print()
        print(res.explain(key))
    return 0


def summary_doc(res, paths: dict | None = None, explain: dict | None = None) -> dict:
    """What :func:`summary` prints, as a JSON-ready dict (``--json``); the full result is candidates.json."""
    m = res.meta
    cands = [{"rank": c.rank, "grasp_id": c.grasp_id, "object": c.object_name, "region": c.source_region,
              "Q": None if c.Q_unbounded else c.Q, "Q_unbounded": bool(c.Q_unbounded), "Q_rank": c.Q_rank,
              "max_penetration_m": c.max_penetration, "n_patches": (c.check or {}).get("n_patches"),
              "epsilon": (c.check or {}).get("epsilon"), "retrieval_rank": c.retrieval_rank,
              "cluster_size": c.cluster_size} for c in res.candidates]
    return {"mesh": m.get("mesh"), "region": m.get("region") if isinstance(m.get("region"), str) else "region",
            "task": m.get("task"), "n_library_poses": m.get("n_library_poses"),
            "n_ranked_poses": m.get("n_ranked_poses"), "reason": res.reason,
            "candidates": cands, "n_dropped": len(res.dropped),
            "dropped_by_stage": m.get("stages", {}).get("dropped", {}), "timings_s": m.get("timings", {}),
            "params_hash": m.get("params_hash"), "files": paths or {}, "explain": explain or {}}


def summary(res, paths: dict | None = None, label: str | None = None) -> str:
    """A few lines: the top candidates, the stage timings and the files written."""
    m = res.meta
    head = label or f"{m['mesh']} ({m['region'] if isinstance(m['region'], str) else 'region'})"
    n_lib, n_ranked = m["n_library_poses"], m.get("n_ranked_poses", m["n_library_poses"])
    distinct = f" ({n_ranked} once near-copies are collapsed)" if n_ranked != n_lib else ""
    lines = [f"{head}: {len(res.candidates)} candidate(s), {len(res.dropped)} dropped, "
             f"{n_lib} poses in the library{distinct}, task {m['task']!r}"]
    if res.reason:
        lines.append(f"  no candidates: {res.reason}")
    for c in res.candidates[:5]:
        q = "unbounded" if c.Q_unbounded else f"{c.Q:.4g}"
        lines.append(f"  #{c.rank}  {c.object_name:<16} Q = {q:<8} penetration {c.max_penetration * 1e3:.1f} mm  "
                     f"{c.check.get('n_patches', 0)} patches  eps {float(c.check.get('epsilon') or 0):.3g}  "
                     f"(E^w rank {c.retrieval_rank}, cluster of {c.cluster_size})")
    stages = m.get("stages", {}).get("dropped", {})
    if stages:
        lines.append("  dropped by stage: " + "; ".join(
            f"{st}: " + ", ".join(f"{k} {v}" for k, v in d.items()) for st, d in stages.items()))
    if len(res.candidates) > 5:
        lines.append(f"  ... {len(res.candidates) - 5} more")
    t = m.get("timings", {})
    after = ("write", "pictures")  # QueryResult.save's, not part of the query's total
    stages = ", ".join(f"{k} {v:.2f}" for k, v in t.items() if k != "total" and k not in after)
    saved = "".join(f"; {k} {t[k]:.2f} s" for k in after if k in t)
    lines.append(f"  time {t.get('total', 0):.2f} s ({stages}){saved}")
    if paths:
        for kind, p in paths.items():
            if isinstance(p, list):
                for q in p:
                    lines.append(f"  {kind}: {q}")
            else:
                lines.append(f"  {kind}: {p}")
    return "\n".join(lines)

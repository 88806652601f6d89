"""``grasplib index build|status --library DIR [--force] [--compact] [--scheduler ADDR | --workers N] [--json]``."""
from __future__ import annotations

from . import _args
from ._json import print_json
from ._params import add_params_argument, params_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("index", help="build or check the library's index (features, weights, pre-filter)",
                              description="Build the index a query needs (pose features, match-count weights, "
                                          "pose pre-filter), or say whether it is fresh. Updates append a "
                                          "segment; --compact merges the segments.")
    p.add_argument("action", choices=("build", "status"), help="build (incremental when possible) or status")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--force", action="store_true", help="rebuild everything, reusing nothing")
    p.add_argument("--compact", action="store_true", help="merge the index segments into one")
    dist = p.add_mutually_exclusive_group()
    dist.add_argument("--scheduler", metavar="ADDRESS",
                      help="run the counting on a Dask cluster (e.g. tcp://head:8786; workers need grasplib)")
    dist.add_argument("--workers", type=_args.positive_int, metavar="N",
                      help="run the counting on a local Dask cluster of N worker processes")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_params_argument(p, default="those the library's index was built with (an update keeps its tuning), "
                                   "else the built-in defaults")
    p.set_defaults(run=run)


def run(args) -> int:
    import contextlib

    import index
    from grasplib.library import Library
    lib = Library.open(args.library)
    # --params FILE, else the parameters the stored index was built with: an update (or --force) keeps a
    # tuning made from Python instead of silently returning to the defaults
    params = params_from_args(args, lib.snapshot())
    if args.action == "status":
        state, reason = index.status(lib, params)
        if args.json:
            print_json({"state": state, "reason": reason})
        else:
            print(f"index: {state}: {reason}")
        return 0 if state == "fresh" else 1
    if args.scheduler or args.workers:
        from index.distributed import connect

        ctx = connect(scheduler=args.scheduler, workers=args.workers)
    else:
        ctx = contextlib.nullcontext(None)
    with ctx as executor:
        report = index.build(lib, params, progress=not (args.no_progress or args.json), force=args.force,
                             executor=executor, compact=args.compact)
    if args.json:
        print_json(report.to_dict())
    elif report.mode == "up-to-date":
        print(f"index is up to date ({report.n_poses} poses)")
    else:
        t = report.timings
        print(f"index built ({report.mode}): {report.n_poses} poses, {report.n_features} pose features; "
              f"kept {report.kept}, added {report.added}, removed {report.removed}; {report.regions_sampled} region(s) "
              f"sampled; {report.n_segments} segment(s), {report.bytes_written / 1e6:.2f} MB written; "
              f"{t.get('total', 0):.2f} s")
    return 0

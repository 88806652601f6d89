"""``grasplib index build|status --library DIR [--force] [--json]``: build or check a library's index."""
from __future__ import annotations

import json


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("index", help="build or check the library's index (features, weights, pre-filter)",
                              description="Build the index a query needs (pose features, match-count weights, "
                                          "region samples, pose pre-filter), or say whether it is fresh.")
    p.add_argument("action", choices=("build", "status"), help="build (incremental when possible) or status")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--force", action="store_true", help="rebuild everything, reusing nothing")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(run=run)


def run(args) -> int:
    from grasplib.library import Library
    from grasplib.params import DEFAULT

    import index

    lib = Library.open(args.library)
    if args.action == "status":
        state, reason = index.status(lib, DEFAULT)
        if args.json:
            print(json.dumps({"state": state, "reason": reason}))
        else:
            print(f"index: {state}: {reason}")
        return 0 if state == "fresh" else 1
    report = index.build(lib, DEFAULT, progress=not (args.no_progress or args.json), force=args.force)
    if args.json:
        print(json.dumps(report.to_dict(), sort_keys=True))
    elif report.mode == "up-to-date":
        print(f"index is up to date ({report.n_poses} poses)")
    else:
        t = report.timings
        print(f"index built ({report.mode}): {report.n_poses} poses, {report.n_features} pose features; "
              f"kept {report.kept}, added {report.added}, removed {report.removed}; {report.regions_sampled} region(s) "
              f"sampled; {t.get('total', 0):.2f} s")
    return 0

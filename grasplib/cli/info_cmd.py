"""Library housekeeping commands: ``grasplib init | info | validate | migrate | compact --library DIR``."""
from __future__ import annotations

import sys

from . import _args
from ._json import add_json_argument, print_json


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("init", help="create an empty library",
                              description="Create an empty grasp library in a new (or empty) directory.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory to create")
    p.set_defaults(run=run_init)

    p = subparsers.add_parser("info", help="summarise a library (counts, size, schema, index status)",
                              description="Counts of hands, objects, grasps, segments and deleted grasps, the "
                                          "schema version, disk size and whether the index is fresh.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--grasps", action="store_true",
                   help="the grasp catalogue: coverage by hand, grasp type, object family and size")
    p.add_argument("--parquet", metavar="FILE", help="with --grasps: write one row per grasp here (Parquet)")
    p.add_argument("--quality", action="store_true", help="with --grasps: also compute Q (hold) per grasp")
    p.set_defaults(run=run_info)

    p = subparsers.add_parser("validate", help="check every record and reference of a library",
                              description="Check every file against the schema (docs/schema.md in the "
                                          "repository) and every reference between records; print each problem "
                                          "with its record id. Exit 0 only when there is none.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--json", action="store_true", help="print the problems as JSON")
    p.add_argument("--deep", action="store_true",
                   help="also read every index array and check derived data (an index claiming the current "
                        "records indexes exactly the live grasps)")
    p.set_defaults(run=run_validate)

    p = subparsers.add_parser("repair", help="fix what a crash or a hand edit can leave (never live records)",
                              description="Finish an interrupted init, delete debris of interrupted commits, "
                                          "raise manifest counters that could make a commit overwrite live "
                                          "data, drop damaged or missing index artefacts (rebuild them with "
                                          "`grasplib index build`). A damaged segment is named, not touched.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    add_json_argument(p, "what was repaired")
    p.set_defaults(run=run_repair)

    p = subparsers.add_parser("migrate", help="upgrade a library written by an older schema",
                              description="Upgrade a library in place to this grasplib's schema version.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--timeout", type=_args.non_negative_float, default=0.0,
                   help="seconds to wait for another writer")
    p.set_defaults(run=run_migrate)

    p = subparsers.add_parser("compact", help="rewrite a library into one segment, purging deleted grasps",
                              description="Rewrite the live records into one segment so deleted grasps leave "
                                          "no bytes on disk; stale index artefacts are dropped too.")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory")
    p.add_argument("--timeout", type=_args.non_negative_float, default=0.0,
                   help="seconds to wait for another writer")
    p.add_argument("--keep-stale-indices", action="store_true", help="keep index artefacts of older records")
    add_json_argument(p, "the segments, grasps and bytes before and after")
    p.set_defaults(run=run_compact)


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return str(n)


def run_init(args) -> int:
    from grasplib.library import Library

    lib = Library.create(args.library)
    print(f"created empty library {lib.path}")
    return 0


def library_info(lib) -> dict:
    """The facts `grasplib info` prints, as a dict."""
    from grasplib.library import SCHEMA_VERSION

    with lib.snapshot() as snap:
        counts = snap.counts
        try:
            from grasplib.indexdata import index_status
            from grasplib.params import DEFAULT
        except ImportError:
            state, reason = "unknown", "grasplib.indexdata is not available"
        else:
            state, reason = index_status(snap, DEFAULT)
        return {"library": str(lib.path), "schema_version": snap.schema_version,
                "grasplib_schema_version": SCHEMA_VERSION, "commit": snap.commit, "snapshot_id": snap.id,
                "hands": counts["hands"], "objects": counts["objects"], "regions": counts["regions"],
                "grasps": counts["grasps"], "deleted": counts["deleted"], "segments": len(snap.segment_files),
                "index_artifacts": len(snap.index_names), "disk_bytes": lib.disk_size(),
                "index": {"state": state, "reason": reason}}


def run_info(args) -> int:
    from grasplib.library import Library

    if args.grasps:
        return run_info_grasps(args)
    info = library_info(Library.open(args.library))
    if args.json:
        print_json(info)
        return 0
    print(f"library   {info['library']}")
    print(f"schema    {info['schema_version']}   commit {info['commit']}   snapshot {info['snapshot_id']}")
    print(f"records   {info['hands']} hands, {info['objects']} objects ({info['regions']} regions), "
          f"{info['grasps']} grasps" + (f" ({info['deleted']} deleted, still on disk until `grasplib compact`)"
                                        if info["deleted"] else ""))
    print(f"storage   {info['segments']} segments, {info['index_artifacts']} index artefacts, "
          f"{_size(info['disk_bytes'])}")
    print(f"index     {info['index']['state']}: {info['index']['reason']}")
    return 0


def run_info_grasps(args) -> int:
    """``grasplib info --grasps``: the catalogue view (grasplib.export.catalogue)."""
    from grasplib.export.catalogue import catalogue_frame, coverage
    from grasplib.library import Library

    snap = Library.open(args.library).snapshot()
    q = None
    if args.quality:
        from grasplib.export.quality import grasp_qualities

        q = grasp_qualities(snap, progress=not args.json)
    df = catalogue_frame(snap, q)
    cov = coverage(df)
    if args.parquet:
        from pathlib import Path

        from grasplib.export.table import _write_parquet_atomic, grasp_catalogue

        _write_parquet_atomic(grasp_catalogue(snap, q), Path(args.parquet))
    if args.json:
        print_json({"grasps": len(df), "coverage": cov.to_dict(orient="records")})
        return 0
    print(f"{len(df)} grasps on {df['object_id'].nunique() if len(df) else 0} objects, "
          f"{df['hand_id'].nunique() if len(df) else 0} hand(s)")
    print(cov.to_string(index=False, float_format=lambda v: f"{v:.3f}") if len(cov) else "(no grasps)")
    if args.parquet:
        print(f"wrote {args.parquet}")
    return 0


def run_validate(args) -> int:
    from pathlib import Path

    from grasplib.errors import LibraryError
    from grasplib.library import validate_library

    root = Path(args.library)
    if root.exists() and not root.is_dir():
        raise LibraryError("not a library directory (it is a file)", path=str(root))
    if not (root / "manifest.json").is_file():  # not a library at all: one clear error, exit code 5
        raise LibraryError("not a grasplib library (no manifest.json)" + (
            "; an interrupted `grasplib init` left it: run `grasplib repair`" if root.is_dir() else ""),
            path=str(root))
    problems = validate_library(args.library, deep=args.deep)
    if args.json:
        print_json({"library": str(args.library), "ok": not problems,
                    "problems": [{"path": p.path, "record": p.record, "message": p.message} for p in problems]})
    else:
        for p in problems:
            print(str(p))
        if problems:
            print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''} found", file=sys.stderr)
        else:
            print(f"{args.library}: ok")
    return 1 if problems else 0


def run_repair(args) -> int:
    from grasplib.library.repair import repair_library

    done = repair_library(args.library)
    if args.json:
        print_json({"library": str(args.library), "repaired": list(done)})
        return 0
    for line in done:
        print(line)
    print(f"{args.library}: " + ("repaired" if done else "nothing to repair"))
    return 0


def run_migrate(args) -> int:
    from grasplib.library import Library

    Library.migrate(args.library, timeout=args.timeout)
    print(f"{args.library}: schema is current")
    return 0


def run_compact(args) -> int:
    from grasplib.library import Library

    stats = Library.open(args.library).compact(timeout=args.timeout,
                                               drop_stale_indices=not args.keep_stale_indices)
    if args.json:
        print_json({"library": str(args.library), **stats})
        return 0
    print(f"compacted: {stats['segments_before']} -> {stats['segments_after']} segments, "
          f"{stats['grasps_dropped']} deleted grasps purged, {_size(stats['bytes_before'])} -> "
          f"{_size(stats['bytes_after'])}" + (f", dropped stale indices {', '.join(stats['indices_dropped'])}"
                                              if stats["indices_dropped"] else ""))
    return 0

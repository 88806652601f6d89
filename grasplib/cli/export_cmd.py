"""``grasplib export``: a library's grasps as Parquet or ACRONYM-layout HDF5; a query result as Parquet.

    grasplib export --library DIR --parquet OUT_DIR [--quality-task hold|lift|pour|any|none]
    grasplib export --library DIR --acronym OUT_DIR [--quality-task ...]
    grasplib export --query RESULTS/candidates.json --out results.parquet

Read back with ``grasplib ingest --parquet OUT_DIR`` / ``--acronym FILE.h5 ...`` (docs/formats.md).
"""
from __future__ import annotations

from ._json import add_json_argument, print_json


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="grasps as Parquet / ACRONYM HDF5; a query result as Parquet",
        description="Write a library's grasp table as Parquet (grasps, objects, hands: lossless, plus catalogue "
                    "columns), one ACRONYM-layout HDF5 per object, or a query result (candidates.json) as "
                    "Parquet. Formats: docs/formats.md in the grasplib repository. Read back with grasplib ingest "
                    "--parquet / --acronym.")
    p.add_argument("--library", metavar="DIR", help="library to export")
    p.add_argument("--parquet", metavar="OUT_DIR", help="write grasps/objects/hands.parquet here")
    p.add_argument("--acronym", metavar="OUT_DIR", help="write one ACRONYM-layout .h5 per object here")
    p.add_argument("--quality-task", default="hold", choices=("hold", "lift", "pour", "any", "none"),
                   help="task whose quality Q fills the quality column (default hold; none: NaN, faster)")
    p.add_argument("--query", metavar="JSON", help="a query's candidates.json to convert (with --out)")
    p.add_argument("--out", metavar="FILE", help="output Parquet file of --query")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_argument(p, "the files written and the counts")
    p.set_defaults(run=run, _parser=p)


def run(args) -> int:
    if args.query:
        if args.library or args.parquet or args.acronym or not args.out:
            args._parser.error("--query converts one candidates.json: give --out FILE and nothing else")
        import json

        from ..errors import GrasplibError
        from ..export.query_table import write_query_parquet

        try:
            with open(args.query, encoding="utf-8") as fh:
                d = json.load(fh)
        except (OSError, json.JSONDecodeError) as e:
            raise GrasplibError(f"cannot read query result: {e}", path=args.query) from None
        out = write_query_parquet(d, args.out)
        if args.json:
            print_json({"files": [out]})
        else:
            print(f"wrote {out}")
        return 0
    if not args.library or not (args.parquet or args.acronym):
        args._parser.error("give --library DIR with --parquet OUT_DIR and/or --acronym OUT_DIR (or --query)")
    from ..export.acronym import write_acronym_library
    from ..export.quality import grasp_qualities
    from ..export.table import write_library_parquet
    from ..library import Library

    snap = Library.open(args.library).snapshot()
    task = args.quality_task
    q = None if task == "none" else grasp_qualities(snap, task=task, progress=not (args.no_progress or args.json))
    task = "hold" if task == "none" else task
    files = []
    if args.parquet:
        for path in write_library_parquet(snap, args.parquet, q, task):
            files.append(path)
            if not args.json:
                print(f"wrote {path}")
    if args.acronym:
        paths = write_acronym_library(snap, args.acronym, q, task)
        files.extend(paths)
        if not args.json:
            print(f"wrote {len(paths)} ACRONYM-layout file(s) to {args.acronym}")
    counts = {"grasps": len(snap.grasp_ids), "objects": len(snap.objects), "hands": len(snap.hands)}
    if args.json:
        print_json({"files": files, **counts})
        return 0
    print(f"{counts['grasps']} grasps, {counts['objects']} objects, {counts['hands']} hands")
    return 0

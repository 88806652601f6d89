"""``grasplib analytics similarity --library DIR [--objects MESH ...] --out DIR``: pose × object matrices."""
from __future__ import annotations

from . import _args
from ._json import add_json_argument, print_json
from ._params import add_params_argument, params_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "analytics", help="similarity matrices of poses against objects (E and E^w), discrimination figures",
        description="Score every library pose against the library's own object regions and any given query "
                    "meshes; write CSV/Parquet tables and heatmaps (poses on x, objects on y, darker = closer) "
                    "and print discrimination figures (own-pose rank, top-1/top-3 accuracy, MRR) and groups.")
    p.add_argument("what", choices=("similarity",), help="the analysis to run")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory (with a fresh index)")
    p.add_argument("--objects", nargs="*", default=[], metavar="MESH", help="query meshes to add as rows")
    p.add_argument("--units", default=None, choices=("m", "cm", "mm"), help="units of the query meshes")
    p.add_argument("--region", default=None, metavar="SELECTOR",
                   help="restrict the query meshes to a region, e.g. 'box:x0,y0,z0,x1,y1,z1' (metres)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--weighted", dest="weighted", action="store_const", const=True, default=None,
                   help="heatmap of E^w only (tables hold both)")
    g.add_argument("--unweighted", dest="weighted", action="store_const", const=False,
                   help="heatmap of E only (tables hold both)")
    p.add_argument("--own-by", choices=("region", "object"), default="region",
                   help="a row's own poses: those of its object region (default) or of its object")
    p.add_argument("--no-library-rows", action="store_true", help="only the query meshes as rows")
    p.add_argument("--seed", type=_args.seed, default=None, help="seed of the query meshes' sampling")
    p.add_argument("--rebuild-index", action="store_true", help="build the index first if it is stale")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_params_argument(p)
    add_json_argument(p, "the discrimination figures, groups and files written")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from grasplib.analytics import format_summary, query_features_from_files, similarity
    from grasplib.errors import GrasplibError, StaleIndexError
    from grasplib.indexdata import index_status
    from grasplib.library import Library

    if Path(args.out).exists() and not Path(args.out).is_dir():  # fail before minutes of work, not after
        raise GrasplibError("--out exists and is not a directory", path=args.out)
    lib = Library.open(args.library)
    params = params_from_args(args, lib.snapshot())
    if args.rebuild_index and index_status(lib.snapshot(), params)[0] != "fresh":
        import index

        index.build(lib, params, progress=not args.json)
    snap = lib.snapshot()
    queries = query_features_from_files(args.objects, params, units=args.units, region=args.region,
                                        rng=np.random.default_rng(params.seed))
    try:
        result = similarity(snap, params, queries, library_rows=not args.no_library_rows, own_by=args.own_by)
    except StaleIndexError as e:
        raise StaleIndexError(f"{e.message} (or pass --rebuild-index)", path=args.library) from None
    paths = result.save(args.out, weighted=args.weighted)
    if args.json:
        print_json({"summary": result.summary(), "discrimination": result.discrimination().to_dict(orient="records"),
                    "files": paths})
        return 0
    print(format_summary(result))
    print()
    for k, v in paths.items():
        print(f"{k}: {v}")
    return 0

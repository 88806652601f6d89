"""``grasplib ingest``: captures + meshes (a manifest, or one capture and one mesh) into a library.

    grasplib ingest MANIFEST --library DIR [--mesh-root DIR] [--keep-going] [--dry-run]
    grasplib ingest --capture FILE --mesh FILE --units m [--mass KG] [--format json|csv|bvh|qualisys|c3d|joints]
                    [--mapping FILE] [--markerset FILE] [--frame N | --time S] --library DIR

All records are built and validated before one library commit; a refused entry leaves the library
unchanged (with ``--keep-going`` the good entries are written, the bad listed, and the exit code is 1).
"""
from __future__ import annotations

import sys

from . import _args
from ._json import add_json_argument, print_json
from ._params import add_params_argument, params_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "ingest", help="captures + meshes -> validated records in a library",
        description="Ingest a dataset manifest (TOML), or one capture of one mesh, into a library "
                    "(created if missing). Everything is validated before one commit: a refused entry leaves "
                    "the library unchanged. Formats: docs/ingest.md in the grasplib repository.")
    p.add_argument("manifest", nargs="?", metavar="MANIFEST", help="dataset manifest (TOML)")
    p.add_argument("--library", required=True, metavar="DIR", help="library directory (created if missing)")
    p.add_argument("--mesh-root", metavar="DIR", help="folder of the meshes (overrides the manifest's mesh_root)")
    p.add_argument("--keep-going", action="store_true",
                   help="write the good entries, list the bad ones (exit code 1 if any was refused)")
    p.add_argument("--dry-run", action="store_true", help="build and validate everything, write nothing")
    p.add_argument("--allow-outside-paths", action="store_true",
                   help="let the manifest name files outside its folder (../, absolute paths)")
    p.add_argument("--any-size", action="store_true",
                   help="accept meshes of any size (default: 5 mm to 2 m, the sizes of hand-held objects)")
    q = p.add_argument_group("quick add (instead of MANIFEST)")
    q.add_argument("--capture", metavar="FILE", help="capture file (JSON, CSV or BVH)")
    q.add_argument("--mesh", metavar="FILE", help="object mesh (OBJ, PLY, STL, OFF, GLB)")
    q.add_argument("--units", choices=("m", "cm", "mm"), help="length units of the mesh")
    q.add_argument("--mass", type=_args.finite_positive_float, metavar="KG", help="object mass in kg")
    q.add_argument("--format", choices=("json", "csv", "bvh", "qualisys", "c3d", "joints"),
                   help="capture format (default: from the extension; .tsv = qualisys, .c3d = c3d)")
    q.add_argument("--markerset", metavar="FILE", help="marker set (TOML) of a marker capture (qualisys, c3d)")
    q.add_argument("--mapping", metavar="FILE", help="BVH mapping file (TOML)")
    q.add_argument("--angle-units", choices=("deg", "rad"),
                   help="angle units of a CSV capture whose header does not say")
    q.add_argument("--length-units", choices=("m", "cm", "mm"),
                   help="length units of a CSV capture whose header does not say")
    g = q.add_mutually_exclusive_group()
    g.add_argument("--frame", type=int, metavar="N", help="grasp frame (negative counts from the end; default -1)")
    g.add_argument("--time", type=_args.finite_float, metavar="S", help="grasp time in seconds (nearest frame)")
    q.add_argument("--contacts", metavar="SITES",
                   help="comma-separated contact site names (default: automatic)")
    q.add_argument("--triangle", metavar="A,B,C", help="three contact site names for the alignment triangle")
    q.add_argument("--label", action="append", default=[], metavar="LABEL", help="a label (repeatable)")
    x = p.add_argument_group("exported grasps back in (instead of MANIFEST; the repository's docs/formats.md)")
    x.add_argument("--parquet", metavar="DIR", help="a `grasplib export --parquet` folder")
    x.add_argument("--acronym", nargs="+", default=[], metavar="FILE", help="ACRONYM-layout .h5 files of grasplib")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_params_argument(p, default="the built-in defaults")
    add_json_argument(p, "the report (one row per entry, counts by status)")
    p.set_defaults(run=run, _parser=p)


def _run_exported(args) -> int:
    from grasplib.export.reingest import ingest_exported

    if args.manifest is not None or args.capture is not None:
        args._parser.error("--parquet/--acronym replace MANIFEST and --capture")
    counts = ingest_exported(args.library, parquet=args.parquet, acronym=args.acronym, dry_run=args.dry_run)
    if args.json:
        print_json({"library": str(args.library), "dry_run": bool(args.dry_run), "ok": True,
                    "added": {k: {"added": a, "of": n} for k, (a, n) in counts.items()}})
        return 0
    print(("dry run: " if args.dry_run else "") + ", ".join(f"{a} of {n} {k} added" for k, (a, n) in counts.items())
          + f" -> {args.library}")
    return 0


def run(args) -> int:
    from ingest import ingest_capture, ingest_manifest

    params = _args.size_params(args, params_from_args(args))  # --params FILE (ingest: contact_threshold, ...)
    if args.parquet or args.acronym:
        return _run_exported(args)  # exported records come back as they were: no parameter applies
    if (args.manifest is None) == (args.capture is None):
        args._parser.error("give a MANIFEST or --capture with --mesh (not both)")
    if args.manifest is not None:
        stray = [f"--{k.replace('_', '-')}" for k in ("mesh", "units", "mass", "format", "mapping", "frame", "time",
                                                     "contacts",
                                     "triangle", "angle_units", "length_units", "markerset")
                 if getattr(args, k) is not None]
        if stray:
            args._parser.error(f"{', '.join(stray)} only apply to the quick add (--capture)")
        report = ingest_manifest(args.manifest, args.library, params, mesh_root=args.mesh_root,
                                 allow_outside=args.allow_outside_paths,
                                 keep_going=args.keep_going, dry_run=args.dry_run,
                                 progress=not (args.no_progress or args.json))
    else:
        if args.mesh is None:
            args._parser.error("--capture needs --mesh")
        contacts = "auto" if args.contacts is None else [s.strip() for s in args.contacts.split(",") if s.strip()]
        triangle = None if args.triangle is None else [s.strip() for s in args.triangle.split(",")]
        report = ingest_capture(args.capture, args.mesh, args.library, params,
                                units=args.units, mass=args.mass,
                                format=args.format, mapping=args.mapping, frame=args.frame, time=args.time,
                                contacts=contacts, triangle=triangle, labels=args.label,
                                angle_units=args.angle_units, length_units=args.length_units,
                                dry_run=args.dry_run, progress=not (args.no_progress or args.json),
                                markerset=args.markerset)
    for err in report.errors:
        print(f"grasplib ingest: refused: {err}", file=sys.stderr)
    counts = report.entries.groupby("status").size().to_dict()
    if args.json:
        print_json({"library": report.library, "dry_run": report.dry_run, "ok": report.ok,
                    "snapshot_id": report.snapshot_id, "counts": counts,
                    "entries": report.entries.to_dict(orient="records"),
                    "errors": [str(e) for e in report.errors]})
        return 0 if report.ok else 1
    print(report.table())
    print(("dry run: " if report.dry_run else "") + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
          + f" -> {report.library}")
    return 0 if report.ok else 1

"""``grasplib author``: place the hand on an object and close it (GraspIt-style autograsp) into a capture.

    grasplib author --mesh FILE --units m --approach X,Y,Z --finger X,Y,Z --posture NAME --out CAPTURE.json
                    [--point X,Y,Z] [--aim palm|knuckles] [--png FILE] [--date YYYY-MM-DD]

The approach is the direction the palm faces (toward the object; the object's outward normal where the palm
lands is about ``-approach``), the finger direction where the fingers point; ``--point`` (default the
mesh's bounding-box centre) is the target the palm travels toward. Ingest the capture with ``grasplib ingest
--capture CAPTURE.json --mesh FILE --units m --label authored``.
"""
from __future__ import annotations

import sys

from ._args import finite_float
from ._json import add_json_argument, print_json
from ._params import add_params_argument, params_from_args


def _vec3(text: str):
    """``X,Y,Z``: three finite numbers (anything else is a usage error, exit 2)."""
    import argparse

    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    return tuple(finite_float(p) for p in parts)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "author", help="author a grasp on a mesh (place the hand, close the fingers) -> capture JSON",
        description="Place the hand along an approach and close it onto the object as GraspIt's autograsp "
                    "does; write the grasp as a grasplib-capture JSON (capture_system grasplib-author).")
    p.add_argument("--mesh", required=True, metavar="FILE", help="object mesh (OBJ, PLY, STL, OFF, GLB)")
    p.add_argument("--units", choices=("m", "cm", "mm"), help="length units of the mesh (default: metres, "
                                                                "refused when the extents look like mm)")
    p.add_argument("--approach", required=True, type=_vec3, metavar="X,Y,Z",
                   help="direction the palm faces, toward the object (object frame)")
    p.add_argument("--finger", required=True, type=_vec3, metavar="X,Y,Z",
                   help="direction the fingers point (made orthogonal to the approach)")
    p.add_argument("--point", type=_vec3, metavar="X,Y,Z",
                   help="target point in metres, object frame (default: bounding-box centre)")
    p.add_argument("--posture", default="power_cylinder", metavar="NAME",
                   help="starting posture (grasplib.author.POSTURES): power_cylinder, power_sphere, flat, lateral, "
                        "cone, precision_sphere, precision_disk, tripod, prismatic_2_finger, palmar_pinch, hook")
    p.add_argument("--aim", default="palm", choices=("palm", "knuckles", "pads"),
                   help="hand point kept on the approach line through --point")
    p.add_argument("--hand", default="default", help="hand model name or JSON file")
    p.add_argument("--out", required=True, metavar="CAPTURE.json", help="output capture file")
    p.add_argument("--png", metavar="FILE", help="also render the grasp to this PNG")
    p.add_argument("--date", default="", help="ISO date written into the capture (default: today)")
    add_params_argument(p, default="the built-in defaults (the author_* fields tune the search)")
    add_json_argument(p, "the authoring report and the validity check")
    p.set_defaults(run=run, _parser=p)


def run(args) -> int:
    import datetime

    import numpy as np

    from grasplib.author import POSTURES, author_grasp, check_authored, write_authored_capture
    from grasplib.errors import AuthorError
    from grasplib.hand import load_hand
    from grasplib.inputs import use_limits
    from grasplib.mesh import load_mesh
    from grasplib.proximity import SurfaceQuery

    params = params_from_args(args)
    if args.posture not in POSTURES:
        raise AuthorError(f"unknown posture {args.posture!r} (known: {', '.join(POSTURES)})")
    hand = load_hand(args.hand)
    with use_limits(params):  # the input and mesh size limits of --params
        mesh, _ = load_mesh(args.mesh, units=args.units)
    point = args.point if args.point is not None else tuple(np.asarray(mesh.bounds).mean(axis=0))
    q, wrist, report = author_grasp(hand, mesh, point, args.approach, args.finger, args.posture, params=params,
                                     aim=args.aim)
    date = args.date or datetime.date.today().isoformat()
    out = write_authored_capture(args.out, hand, q, wrist, date=date)
    if not args.json:
        print(f"wrote {out}: {report.n_contacts} contacts ({', '.join(report.contact_sites)}), "
              f"max penetration {1e3 * report.max_penetration:.2f} mm, palm {1e3 * report.palm_distance:.1f} mm")
        for f, status in report.fingers.items():
            print(f"  {f:7s} {status}")
    if args.png:
        from grasplib.render import render_grasp_png

        render_grasp_png(args.png, hand, q, wrist, mesh=mesh, contacts=report.contact_sites,
                         title=f"{args.posture} on {args.mesh}")
        if not args.json:
            print(f"rendered {args.png}")
    check = check_authored(hand, q, wrist, SurfaceQuery(mesh), params)
    if args.json:
        print_json({"out": out, "png": args.png, "posture": report.posture, "n_contacts": report.n_contacts,
                    "contact_sites": report.contact_sites, "max_penetration_m": report.max_penetration,
                    "palm_distance_m": report.palm_distance, "fingers": report.fingers,
                    "valid": bool(check.valid), "failed": check.failed or None})
    if not check.valid:
        print(f"grasplib author: warning: the grasp fails grasplib evaluate's validity checks ({check.failed}): "
              f"try another approach or posture", file=sys.stderr)
        return 1
    return 0

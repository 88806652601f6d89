"""``grasplib hand``: inspect the hand model (``info``), draw a pose (``render``), import a hand from MJCF
(``import``), write one as MJCF or URDF (``export``) and map grasps onto another hand (``retarget``)."""
from __future__ import annotations

from . import _args
from ._json import add_json_argument, print_json


def _views(text: str) -> list[str]:
    """``--views``: known view names, comma-separated (an unknown one is a usage error, exit 2)."""
    import argparse

    from ..render import VIEWS

    views = [v.strip() for v in text.split(",") if v.strip()]
    unknown = [v for v in views if v not in VIEWS]
    if unknown or not views:
        raise argparse.ArgumentTypeError(f"unknown view(s) {', '.join(unknown) or '(none given)'}; "
                                         f"views: {', '.join(VIEWS)}")
    return views


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("hand", help="show the hand model; render a hand pose",
                              description="Inspect the hand model (DOF, limits, sites, tendons) or render a pose.")
    p.set_defaults(run=lambda args: (p.print_help(), 0)[1])
    sub = p.add_subparsers(dest="hand_command", metavar="ACTION")

    info = sub.add_parser("info", help="DOF, limits, sites and tendons of a hand")
    info.add_argument("--hand", default="default", help="hand name or path to a grasplib-hand JSON (default: default)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(run=run_info)

    r = sub.add_parser("render", help="draw a hand pose to PNG (and optionally GLB)")
    r.add_argument("--hand", default="default", help="hand name or path to a grasplib-hand JSON")
    r.add_argument("--pose", default=None,
                   help='joint angles in degrees: a JSON object {"index_mcp_flex": 40, ...} (missing DOF = 0), '
                        "a JSON list of 21 numbers, or a path to a .json file holding either")
    r.add_argument("--out", required=True, help="output PNG")
    r.add_argument("--glb", default=None, help="also write a GLB scene here")
    r.add_argument("--mesh", default=None, help="an object mesh to draw (in the hand frame unless --wrist)")
    r.add_argument("--units", choices=("m", "cm", "mm"), default=None,
                   help="length units of --mesh (default: metres, refused when the extents look like mm)")
    r.add_argument("--wrist", default=None,
                   help='wrist pose in the mesh frame: JSON {"position": [..], "quaternion": [w, x, y, z]}')
    r.add_argument("--contacts", default="", help="comma-separated site names to highlight")
    r.add_argument("--views", default="front,side", type=_views,
                   help="comma-separated views (front, side, top, iso, back)")
    r.add_argument("--title", default=None)
    r.set_defaults(run=run_render)

    # --- other hands: MJCF import, MJCF/URDF export, retargeting (grasplib.hands; docs/hands.md) ---
    im = sub.add_parser("import", help="build a hand from an MJCF (MuJoCo) model",
                        description="Kinematic tree, joint axes and limits, collision geometry as skin, palmar "
                                    "contact sites and MuJoCo-computed tendon moment arms, from an MJCF file.")
    im.add_argument("mjcf", metavar="MODEL.xml", help="MJCF file (its meshes/includes resolved relative to it)")
    im.add_argument("--root", default=None, metavar="BODY", help="palm body (default: found from the tree)")
    im.add_argument("--name", default=None, help="hand name (default: the file's stem)")
    im.add_argument("--out", default=None, metavar="HAND.json", help="write the grasplib-hand definition here")
    im.add_argument("--library", default=None, metavar="DIR", help="add the hand to this library")
    im.set_defaults(run=run_import, _parser=im)

    ex = sub.add_parser("export", help="write a hand as MJCF or URDF (for a simulator)",
                        description="Exact kinematics (body frames = grasplib segment frames), capsule skin, "
                                    "contact sites; MJCF also carries the tendons as fixed tendons + actuators.")
    ex.add_argument("--hand", default="default", help="hand name, path to a grasplib-hand JSON, or (with "
                                                      "--library) a hand id prefix or name in the library")
    ex.add_argument("--library", default=None, metavar="DIR", help="take the hand from this library")
    ex.add_argument("--mjcf", default=None, metavar="OUT.xml", help="write MJCF here")
    ex.add_argument("--urdf", default=None, metavar="OUT.urdf", help="write URDF here")
    ex.add_argument("--free", action="store_true", help="MJCF: give the palm a free joint (floating hand)")
    ex.set_defaults(run=run_export, _parser=ex)

    rt = sub.add_parser("retarget", help="map a library's grasps onto another hand (contact-point IK)",
                        description="Each grasp of another hand is mapped onto --to by inverse kinematics of "
                                    "the target's contact sites onto the grasp's contacts; the new grasps and "
                                    "the hand are added in one commit, with the residual per grasp reported.")
    rt.add_argument("--library", required=True, metavar="DIR")
    rt.add_argument("--to", required=True, metavar="HAND",
                    help="target hand: package name, grasplib-hand JSON, or a hand id prefix / name in the library")
    rt.add_argument("--grasps", default=None, metavar="IDS", help="comma-separated grasp id prefixes (default all)")
    rt.add_argument("--csv", default=None, metavar="FILE", help="write the residual report here")
    rt.add_argument("--png", default=None, metavar="DIR", help="draw each retargeted grasp on its object here")
    rt.add_argument("--seed", type=_args.seed, default=None,
                    help="seed of the IK's starting postures (default: per grasp)")
    rt.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_argument(rt, "the residual report (one row per grasp) and the count added")
    rt.set_defaults(run=run_retarget, _parser=rt)


def _load_json_arg(text: str):
    import json
    from pathlib import Path

    from ..errors import GrasplibError
    from ..inputs import load_json, loads_json

    try:
        if text.strip().startswith(("{", "[")):
            return loads_json(text, "argument", "JSON argument")
        return load_json(Path(text), "JSON file")
    except (OSError, json.JSONDecodeError) as e:
        raise GrasplibError(f"cannot read JSON argument {text!r}: {e}") from None


def _pose(hand, text):
    import numpy as np

    from ..errors import GrasplibError

    if text is None:
        return hand.zero_pose
    value = _load_json_arg(text)
    if isinstance(value, dict):
        value = value.get("joints", value)
        return hand.pose_from_dict(value, degrees=True)
    q = np.deg2rad(np.asarray(value, np.float64))
    if q.shape != (hand.n_dof,):
        raise GrasplibError(f"--pose list must have {hand.n_dof} angles, got shape {q.shape}")
    return q


def run_info(args) -> int:
    import numpy as np

    from ..hand import load_hand

    hand = load_hand(args.hand)
    t = hand.tendons
    if args.json:
        print_json({
            "name": hand.name, "n_dof": hand.n_dof,
            "dofs": [{"name": n, "limits_deg": np.rad2deg(hand.limits[i]).round(3).tolist()}
                     for i, n in enumerate(hand.dof_names)],
            "sites": [{"name": n, "segment": hand.segment_names[hand.site_segment[i]],
                       "palm": bool(hand.site_is_palm[i])} for i, n in enumerate(hand.site_names)],
            "tendons": [{"name": n, "max_force_N": round(float(t.P[i]), 3)} for i, n in enumerate(t.names)],
            "skipped_rows": len(t.skipped)})
        return 0
    print(f"hand {hand.name!r}: {hand.n_dof} DOF, {hand.n_segments} segments, {hand.n_sites} sites, "
          f"{hand.n_capsules} capsules, {hand.n_skin} skin points")
    print("\nDOF (limits, degrees):")
    for i, n in enumerate(hand.dof_names):
        lo, hi = np.rad2deg(hand.limits[i])
        print(f"  {i:2d} {n:<18s} {lo:7.1f} .. {hi:6.1f}")
    print("\nsites:")
    for i, n in enumerate(hand.site_names):
        seg = hand.segment_names[hand.site_segment[i]]
        print(f"  {i:2d} {n:<26s} on {seg}{'  (palm)' if hand.site_is_palm[i] else ''}")
    print(f"\ntendons ({t.n_tendons}; maximum force N; DOF moved):")
    for i, n in enumerate(t.names):
        dofs = [hand.dof_names[j] for j in np.flatnonzero(t.M[:, i])]
        print(f"  {n:<13s} {t.P[i]:7.2f}  {', '.join(dofs)}")
    print(f"\nrows not used ({len(t.skipped)}):")
    for s in t.skipped:
        print(f"  {s.get('tendon', '?'):<13s} {s['reason']}")
    return 0


def run_render(args) -> int:
    import numpy as np

    from ..geometry import pose_matrix, quat_to_matrix
    from ..hand import load_hand
    from ..render import export_grasp_glb, render_grasp_png

    hand = load_hand(args.hand)
    q = hand.clip(_pose(hand, args.pose))
    wrist = None
    if args.wrist:
        w = _load_json_arg(args.wrist)
        wrist = pose_matrix(np.asarray(w.get("position", [0, 0, 0]), np.float64),
                            quat_to_matrix(np.asarray(w.get("quaternion", [1, 0, 0, 0]), np.float64)))
    mesh = None
    if args.mesh:
        from ..mesh import load_mesh

        mesh, _ = load_mesh(args.mesh, units=args.units)
    contacts = [c.strip() for c in args.contacts.split(",") if c.strip()]
    for c in contacts:
        hand.site_index(c)  # fail early on a misspelt site
    out = render_grasp_png(args.out, hand, q, wrist, mesh=mesh, contacts=contacts or None, views=args.views,
                           title=args.title)
    print(f"wrote {out}")
    if args.glb:
        print(f"wrote {export_grasp_glb(args.glb, hand, q, wrist, mesh=mesh, contacts=contacts or None)}")
    return 0


def _resolve_hand(key: str, snap=None):
    """(HandRecord, HandModel) by a library hand's id prefix or name (when ``snap`` is given and holds it),
    else by package name or grasplib-hand JSON path (HandError when ambiguous or unknown)."""
    from ..errors import HandError
    from ..hand import HandModel, load_hand
    from ..records import HandRecord

    if snap is not None:
        hits = [(hid, h) for hid, h in snap.hands.items() if hid.startswith(key) or h.name == key]
        if len(hits) > 1:
            raise HandError(f"more than one library hand matches {key!r}: "
                            f"{', '.join(f'{h.name} ({hid[:8]})' for hid, h in hits)}")
        if hits:
            hid, rec = hits[0]
            return rec, HandModel.from_definition(rec.definition, source=f"library hand {hid}")
    model = load_hand(key)
    return HandRecord(name=model.name, definition=model.definition), model


def run_import(args) -> int:
    import json

    from ..hand import HandModel
    from ..hands.mjcf_import import import_mjcf
    from ..hands.urdf_export import _write_atomic
    from ..records import HandRecord

    if not args.out and not args.library:
        args._parser.error("give --out HAND.json and/or --library DIR")
    d = import_mjcf(args.mjcf, root=args.root, name=args.name)  # fails before anything is written
    hand = HandModel.from_definition(d, source=args.mjcf)
    t = hand.tendons if d.get("tendons") else None
    print(f"{hand!r}; {t.n_tendons if t else 0} tendons (MuJoCo moment arms)")
    if args.out:
        print(f"wrote {_write_atomic(args.out, json.dumps(d, indent=1) + chr(10))}")
    if args.library:
        from ..library import Library

        rec = HandRecord(name=hand.name, definition=d)
        with Library.open(args.library).writer() as w:
            hid, added = w.add_hand(rec)
        print(f"hand {hid} {'added to' if added else 'already in'} {args.library}")
    return 0


def run_export(args) -> int:
    from ..hands.mjcf_export import write_mjcf
    from ..hands.urdf_export import write_urdf

    if not args.mjcf and not args.urdf:
        args._parser.error("give --mjcf OUT.xml and/or --urdf OUT.urdf")
    snap = None
    if args.library:
        from ..library import Library

        snap = Library.open(args.library).snapshot()
    _, hand = _resolve_hand(args.hand, snap)
    if args.mjcf:
        print(f"wrote {write_mjcf(hand, args.mjcf, free=args.free)}")
    if args.urdf:
        print(f"wrote {write_urdf(hand, args.urdf)}")
    return 0


def run_retarget(args) -> int:
    import numpy as np
    import pandas as pd
    from tqdm import tqdm

    from ..errors import GrasplibError
    from ..hand import HandModel
    from ..hands.errors import RetargetError
    from ..hands.retarget import retarget_grasp
    from ..library import Library
    from ..progress import bar_disabled

    lib = Library.open(args.library)
    snap = lib.snapshot()
    rec, target = _resolve_hand(args.to, snap)
    ids = snap.grasp_ids
    if args.grasps:
        keys = [k.strip() for k in args.grasps.split(",") if k.strip()]
        ids = [g for g in ids if any(g.startswith(k) for k in keys)]
        if not ids:
            raise GrasplibError(f"no grasp matches {args.grasps!r}")
    ids = [g for g in ids if snap.grasps[g].hand_id != rec.id]
    models, rows, records, refused = {}, [], [], []
    bar = dict(desc=f"retarget -> {target.name}", disable=bar_disabled(not (args.no_progress or args.json)))
    for gid in tqdm(ids, **bar):
        g = snap.grasps[gid]
        if g.hand_id not in models:
            models[g.hand_id] = HandModel.from_definition(snap.hands[g.hand_id].definition)
        rng = None if args.seed is None else np.random.default_rng([args.seed, int(gid, 16) & 0xFFFFFFFF])
        try:
            r = retarget_grasp(g, models[g.hand_id], target, snap.objects[g.object_id], target_hand_id=rec.id,
                               rng=rng)
        except RetargetError as e:  # this grasp only (too few counterparts, skin left inside the object)
            refused.append(e)
            rows.append({"source": gid, "target": "", "object": snap.objects[g.object_id].name, "contacts": 0,
                         "rms_mm": np.nan, "max_mm": np.nan, "depth_mm": np.nan, "dropped": "",
                         "refused": str(e)})
            continue
        records.append(r.record)
        if args.png:
            from pathlib import Path

            from ..render import render_grasp_png

            obj = snap.objects[g.object_id]
            render_grasp_png(Path(args.png) / f"{obj.name}_{gid[:8]}_{target.name}.png", target,
                             r.record.joint_angles, r.record.wrist_pose, mesh=obj, contacts=list(r.target_sites),
                             title=f"{obj.name}: {models[g.hand_id].name} -> {target.name} (RMS "
                                   f"{1e3 * r.rms:.1f} mm, skin depth {1e3 * r.penetration:.1f} mm)")
        rows.append({"source": gid, "target": r.record.id, "object": snap.objects[g.object_id].name,
                     "contacts": len(r.target_sites), "rms_mm": 1e3 * r.rms, "max_mm": 1e3 * r.max,
                     "depth_mm": 1e3 * r.penetration, "dropped": " ".join(r.dropped), "refused": ""})
    if refused and not records:  # nothing to add: the library stays as it was
        raise refused[0]
    with lib.writer() as w:
        w.add_hand(rec)
        added = sum(int(w.add_grasp(x)[1]) for x in records)
    df = pd.DataFrame(rows, columns=["source", "target", "object", "contacts", "rms_mm", "max_mm", "depth_mm",
                                     "dropped", "refused"])
    if args.csv:
        df.to_csv(args.csv, index=False)
    if args.json:
        print_json({"hand": target.name, "hand_id": rec.id, "library": str(args.library), "added": added,
                    "grasps": df.to_dict(orient="records"), "csv": args.csv})
        return 0
    print(df.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    if args.csv:
        print(f"wrote {args.csv}")
    print(f"{added} retargeted grasp(s) of hand {target.name!r} added to {args.library}")
    return 0

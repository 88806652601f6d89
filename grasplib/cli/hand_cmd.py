"""``grasplib hand``: inspect the hand model (``info``) and draw a pose (``render``)."""
from __future__ import annotations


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
    r.add_argument("--views", default="front,side", help="comma-separated views (front, side, top, iso, back)")
    r.add_argument("--title", default=None)
    r.set_defaults(run=run_render)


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
    import json

    import numpy as np

    from ..hand import load_hand

    hand = load_hand(args.hand)
    t = hand.tendons
    if args.json:
        print(json.dumps({
            "name": hand.name, "n_dof": hand.n_dof,
            "dofs": [{"name": n, "limits_deg": np.rad2deg(hand.limits[i]).round(3).tolist()}
                     for i, n in enumerate(hand.dof_names)],
            "sites": [{"name": n, "segment": hand.segment_names[hand.site_segment[i]],
                       "palm": bool(hand.site_is_palm[i])} for i, n in enumerate(hand.site_names)],
            "tendons": [{"name": n, "max_force_N": round(float(t.P[i]), 3)} for i, n in enumerate(t.names)],
            "skipped_rows": len(t.skipped)}, indent=1))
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
    views = [v.strip() for v in args.views.split(",") if v.strip()]
    out = render_grasp_png(args.out, hand, q, wrist, mesh=mesh, contacts=contacts or None, views=views,
                           title=args.title)
    print(f"wrote {out}")
    if args.glb:
        print(f"wrote {export_grasp_glb(args.glb, hand, q, wrist, mesh=mesh, contacts=contacts or None)}")
    return 0

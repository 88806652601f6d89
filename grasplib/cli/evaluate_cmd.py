"""``grasplib evaluate``: every grasp metric with its protocol, for a query's output, a library's own grasps,
or a grasp file + mesh (docs/evaluate.md). Writes evaluation.csv / .parquet / .json and evaluation.png."""
from __future__ import annotations

import math

from . import _args
from ._json import add_json_argument, print_json
from ._params import add_params_argument, params_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help="measure grasps: penetration, contacts, force closure, tendon Q, MuJoCo hold test",
        description="Evaluate grasps with the metrics grasp-synthesis work reports, each with its protocol in "
                    "the output: whole-skin penetration (mm) and solid intersection volume (cm^3), contacts per "
                    "segment and patches, thumb opposition, Ferrari-Canny epsilon beside the tendon Q, and a "
                    "MuJoCo hold test (gravity along each task direction). Sources: a query's --out folder "
                    "(candidates.json), a library's own grasps (--library without a folder), or --grasp-file "
                    "with --mesh.")
    p.add_argument("source", nargs="?", default=None, metavar="QUERY_DIR",
                   help="a `grasplib query --out` folder (holds candidates.json)")
    p.add_argument("--library", default=None, metavar="DIR",
                   help="with QUERY_DIR: the library the query ran on (its hand models); alone: evaluate the "
                        "library's own grasps")
    p.add_argument("--grasp", action="append", default=[], metavar="ID",
                   help="only these grasps of --library (id prefix or object name); repeatable")
    p.add_argument("--grasp-file", default=None, metavar="FILE",
                   help="a grasplib-capture JSON (its last frame; wrist in the object frame) to evaluate on --mesh")
    p.add_argument("--mesh", default=None, metavar="FILE", help="the object mesh (overrides the query's)")
    p.add_argument("--units", choices=("m", "cm", "mm"), default=None, help="mesh units (default: detect)")
    p.add_argument("--mass", type=_args.finite_positive_float, default=math.nan, metavar="KG",
                   help="object mass for the hold test and the task forces (default: the library's or the "
                        "query's; without one the hold test is skipped)")
    p.add_argument("--task", default=None, metavar="NAME",
                   help="built-in task (hold, lift, pour, any): the hold test's directions and the tendon Q "
                        "(default: the query's task, else hold)")
    p.add_argument("--top", type=_args.positive_int, default=None, metavar="K",
                   help="only the first K query candidates")
    p.add_argument("--no-physics", action="store_true", help="skip the MuJoCo hold test")
    p.add_argument("--no-volume", action="store_true", help="skip the voxel intersection volume")
    p.add_argument("--no-png", action="store_true", help="skip the summary picture")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_params_argument(p, default="the built-in defaults (the valid_* and eval_* fields)")
    add_json_argument(p, "the summary, one row per grasp and the files written")
    p.set_defaults(run=run)


def _query_inputs(args, params):
    import json
    from pathlib import Path

    import numpy as np

    from grasplib.evaluate.report import EvalObject, EvaluationError, GraspInput
    from grasplib.hand import load_hand
    from grasplib.mesh import load_mesh

    folder = Path(args.source)
    path = folder / "candidates.json" if folder.is_dir() else folder
    if not path.is_file():
        raise EvaluationError("no candidates.json here: give a `grasplib query --out` folder", path=args.source)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise EvaluationError(f"cannot read the query result: {e}", path=path) from None
    if doc.get("format") != "grasplib-query":
        raise EvaluationError(f"not a grasplib query result (format {doc.get('format')!r})", path=path)
    meta = doc.get("meta", {})
    mesh_path = args.mesh or meta.get("mesh")
    if not mesh_path:
        raise EvaluationError("the query result names no mesh: pass --mesh", path=path)
    if not Path(mesh_path).is_file():
        if not (folder / mesh_path).is_file():
            raise EvaluationError(f"the query's mesh {mesh_path!r} is not found from here (a relative path is "
                                  f"relative to where the query ran): pass --mesh", path=path)
        mesh_path = str(folder / mesh_path)
    mesh, _ = load_mesh(mesh_path, units=args.units or meta.get("units"))
    mass = args.mass if np.isfinite(args.mass) else float(meta.get("mass") or math.nan)
    obj = EvalObject(Path(mesh_path).stem if Path(mesh_path).stem != "textured" else Path(mesh_path).parent.name,
                     mesh, mass)
    hands = {}
    snap = None
    if args.library:
        from grasplib.hand import HandModel
        from grasplib.library import Library

        snap = Library.open(args.library).snapshot()
    default = load_hand("default")
    items = []
    cands = doc.get("candidates", [])[: args.top]
    for c in cands:
        hand = default
        if snap is not None and c.get("grasp_id") in snap.grasps:
            hid = snap.grasps[c["grasp_id"]].hand_id
            hand = hands.get(hid) or hands.setdefault(hid, HandModel.from_definition(snap.hands[hid].definition))
        Q = c.get("Q")
        items.append(GraspInput(
            label=f"#{c.get('rank')} {c.get('object_name', '')}", hand=hand,
            q=np.asarray(c["joint_angles"], np.float64), wrist=np.asarray(c["wrist_pose"], np.float64),
            object_key="query", Q=float(Q) if Q is not None else (math.inf if c.get("Q_unbounded") else None),
            extra={"rank": c.get("rank"), "grasp_id": c.get("grasp_id"), "source_object": c.get("object_name"),
                   "retrieval_rank": c.get("retrieval_rank")}))
    return items, {"query": obj}, args.task or meta.get("task") or "hold", f"query {path}"


def _library_inputs(args, params):
    import numpy as np

    from grasplib.evaluate.report import EvalObject, EvaluationError, GraspInput
    from grasplib.hand import HandModel
    from grasplib.library import Library
    from grasplib.mesh import mesh_from_record

    snap = Library.open(args.library).snapshot()
    hands, objects, items = {}, {}, []
    for gid in snap.grasp_ids:
        g = snap.grasps[gid]
        o = snap.objects[g.object_id]
        if args.grasp and not any(gid.startswith(k) or o.name == k for k in args.grasp):
            continue
        if g.object_id not in objects:
            mass = args.mass if np.isfinite(args.mass) else float(o.mass)
            objects[g.object_id] = EvalObject(o.name, mesh_from_record(o), mass)
        hand = hands.get(g.hand_id) or hands.setdefault(g.hand_id,
                                                        HandModel.from_definition(snap.hands[g.hand_id].definition))
        items.append(GraspInput(label=f"{o.name} {gid[:8]}", hand=hand, q=g.joint_angles, wrist=g.wrist_pose,
                                object_key=g.object_id, extra={"grasp_id": gid, "region": g.region}))
    if not items:
        raise EvaluationError("no grasp of the library matches --grasp " + " ".join(args.grasp)
                              if args.grasp else "the library holds no grasp", path=args.library)
    return items, objects, args.task or "hold", f"library {args.library}"


def _file_inputs(args, params):
    from pathlib import Path

    import numpy as np

    from grasplib.evaluate.report import EvalObject, EvaluationError, GraspInput
    from grasplib.geometry import invert_rigid
    from grasplib.hand import load_hand
    from grasplib.mesh import load_mesh
    from ingest.capture import read_capture_json

    if not args.mesh:
        raise EvaluationError("--grasp-file needs --mesh (the object the grasp holds)", path=args.grasp_file)
    cap = read_capture_json(args.grasp_file)
    hand = load_hand(cap.hand)
    q = hand.pose_from_dict({k: float(v[-1]) for k, v in cap.joints.items()})
    wrist = cap.wrist[-1] if cap.object is None else invert_rigid(cap.object[-1]) @ cap.wrist[-1]
    mesh, _ = load_mesh(args.mesh, units=args.units)
    obj = EvalObject(Path(args.mesh).stem, mesh, args.mass)
    items = [GraspInput(label=Path(args.grasp_file).stem, hand=hand, q=q, wrist=np.asarray(wrist), object_key="m")]
    return items, {"m": obj}, args.task or "hold", f"grasp file {args.grasp_file}"


def run(args) -> int:
    from grasplib.evaluate.report import EvaluationError, evaluate_grasps
    from grasplib.inputs import use_limits

    params = params_from_args(args)
    if not (args.source or args.grasp_file or args.library):
        raise EvaluationError("nothing to evaluate: give a query folder, --library DIR, or --grasp-file with --mesh")
    with use_limits(params):  # the input and mesh size limits of --params
        if args.source:
            items, objects, task, what = _query_inputs(args, params)
        elif args.grasp_file:
            items, objects, task, what = _file_inputs(args, params)
        else:
            items, objects, task, what = _library_inputs(args, params)
    physics = not args.no_physics
    if physics:
        from grasplib.evaluate.physics import _require_sim

        _require_sim()
    ev = evaluate_grasps(items, objects, params, task, physics=physics, volume=not args.no_volume,
                         progress=not args.json)
    paths = ev.save(args.out, png=not args.no_png)
    if args.json:
        print_json({"source": what, "task": task, "summary": ev.summary,
                    "grasps": ev.frame.to_dict(orient="records"), "files": paths})
        return 0
    print(summary_text(ev, what, paths))
    return 0


def summary_text(ev, what: str, paths: dict | None = None) -> str:
    s = ev.summary
    lines = [f"{what}: {s['n_grasps']} grasp(s), {s['n_valid']} valid"
             + (f" ({s['n_checks_valid']} pass the checks, {s['n_held']}/{s['n_hold_tested']} held in MuJoCo)"
                if "n_held" in s else f" ({s['n_checks_valid']} pass the checks)")]
    if s["n_grasps"]:
        lines.append(f"  penetration median {s['median_max_penetration_mm']:.2f} mm (max "
                     f"{s['max_max_penetration_mm']:.2f}); force closure {100 * s['force_closure_rate']:.0f} %; "
                     f"median eps {s['median_epsilon'] or 0:.3g}")
        if s.get("failed"):
            lines.append("  first failing check: " + ", ".join(f"{k} {v}" for k, v in s["failed"].items()))
        f = ev.frame
        for _, r in f.head(10).iterrows():
            hold = ""
            if "hold_max_translation_mm" in f and r.get("hold_success") is not None:
                moved = min(r["hold_max_translation_mm"], 9999)
                hold = f"  hold {'ok' if r['hold_success'] else 'DROP'} {moved:.1f} mm"
            lines.append(f"  {str(r['label'])[:30]:<30} pen {r['max_penetration_mm']:5.2f} mm  patches "
                         f"{r['n_patches']:>2}  eps {r['epsilon']:.3g}  Q {r['tendon_Q']:.3g}{hold}  "
                         f"{'valid' if r['valid'] else 'invalid: ' + (r['failed'] or '?')}")
        if len(f) > 10:
            lines.append(f"  ... {len(f) - 10} more")
    for kind, p in (paths or {}).items():
        lines.append(f"  {kind}: {p}")
    return "\n".join(lines)

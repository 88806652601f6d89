"""Realism of query answers on unseen objects (issue 11): every shared YCB scan against both bundled libraries.

    python benchmarks/bench_realism.py [--quick] [--out DIR] [--parts table,precision,invariance,wall]
                                       [--scans 003_cracker_box,024_bowl] [--k 5] [--no-physics]

Builds two libraries in a temporary folder exactly as a user would (``grasplib init``, ``grasplib ingest``,
``grasplib index build``): **paper17** (datasets/paper17) and **paper17+ycb** (plus datasets/ycb, meshes from
the shared scans). Then, per library and scan (``hold``, the scan's mass from objects.csv, ``--top 5``):

- **table** (issue 11's table): scans with >= 1 candidate (and the reason when none, for all 37), top-1
  valid (all of: >= 3 patches incl. an opposing thumb, whole-skin penetration <= 2 mm, force closure at
  mu = 1 - :func:`grasplib.evaluate.check_grasp` - and the MuJoCo hold test), the median whole-skin
  penetration of the top-1 (and the query's own figure), force closure of the top-1 at mu = 0.5; on the scans
  that have no grasp in datasets/ycb (the library cannot have seen them).
- **precision**: exhaustive alignment (every library pose aligned, pruned, refined, checked: retrieval
  batches as large as the library) gives the set V of poses that yield a check-valid candidate; E^w's top-k
  found |top-k ∩ V| of them, k random poses find k·|V|/N on average (exact expectation, no sampling):
  precision@k and recall@k of both, and E^w / random.
- **invariance**: the scan turned 40° about the vertical and moved (the task's up is unchanged), moved by a
  general rigid motion (``task_up`` moved with it), and the same mesh written by trimesh as PLY (``--formats``:
  also STL, GLB): is the top-1 wrist the same (moved by the motion) within 1 mm / 1° and within 1 cm / 10°?
- **wall**: process wall time of one ``grasplib query`` CLI run (import included), with and without its
  pictures, beside the in-process total.

Per-stage times are the queries' own ``meta["timings"]`` (medians over the table's queries). ``--quick``:
four scans. ``--out DIR``: CSV per part and ``realism.md`` (the markdown tables, also printed). Needs the
scans in ``../shared/datasets/ycb`` (or ``$GRASPLIB_SHARED/datasets/ycb``). Nothing here is tuned: the
defaults of ``grasplib.params`` throughout.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared"))
YCB = SHARED / "datasets" / "ycb"
QUICK = ("003_cracker_box", "024_bowl", "048_hammer", "006_mustard_bottle")


# --------------------------------------------------------------------------------------------- set-up

def _cli(*argv) -> None:
    """Run a grasplib command in this process, its chatter swallowed; raise on a non-zero exit."""
    from grasplib.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        code = main([str(a) for a in argv])
    if code:
        raise RuntimeError(f"grasplib {' '.join(map(str, argv))} failed ({code}): {buf.getvalue()[-2000:]}")


def build_libraries(tmp: Path) -> dict:
    """{"paper17": dir, "paper17+ycb": dir}, each built with init / ingest / index build."""
    libs = {}
    for name, manifests in (("paper17", ["paper17"]), ("paper17+ycb", ["paper17", "ycb"])):
        d = tmp / name.replace("+", "_")
        t = time.perf_counter()
        _cli("init", "--library", d)
        for m in manifests:
            extra = ["--mesh-root", YCB] if m == "ycb" else []
            _cli("ingest", REPO / "datasets" / m / "manifest.toml", "--library", d, *extra)
        _cli("index", "build", "--library", d)
        print(f"library {name}: built in {time.perf_counter() - t:.1f} s -> {d}", flush=True)
        libs[name] = d
    return libs


def scans() -> list[dict]:
    """Every scan of objects.csv: id, mesh path, mass (kg)."""
    with open(YCB / "objects.csv", newline="") as f:
        return [{"id": r["id"], "path": YCB / r["faces_file"], "mass": float(r["mass_kg"])}
                for r in csv.DictReader(f)]


def seen_scans() -> set:
    """Scans that have grasps in datasets/ycb (their manifest's objects)."""
    from grasplib import _toml

    with open(REPO / "datasets" / "ycb" / "manifest.toml", "rb") as f:
        man = _toml.load(f)
    return {g["object"] for g in man.get("grasps", [])}


def _replace(params, **kw):
    """params with the fields that exist in this version changed (the benchmark outlives field renames)."""
    names = {f.name for f in dataclasses.fields(params)}
    return params.replace(**{k: v for k, v in kw.items() if k in names})


# --------------------------------------------------------------------------------------------- measures

def _rot_deg(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def same_wrist(W1, W2) -> tuple[float, float]:
    """(position difference mm, rotation difference deg) of two wrist poses."""
    return float(np.linalg.norm(W1[:3, 3] - W2[:3, 3]) * 1e3), _rot_deg(W1[:3, :3].T @ W2[:3, :3])


def evaluate_top1(c, hand, mesh, sq, mass, params, physics: bool) -> dict:
    """The top-1's validity: the check at mu = 1 and 0.5 and (optionally) the hold test."""
    from grasplib.evaluate import check_grasp

    q, W = np.asarray(c.joint_angles), np.asarray(c.wrist_pose)
    chk = check_grasp(hand, q, W, sq, params)
    chk05 = check_grasp(hand, q, W, sq, params.replace(eval_friction=0.5))
    row = {"top1_checks_valid": chk.valid, "top1_failed": chk.failed or "", "top1_pen_mm": chk.max_penetration * 1e3,
           "top1_query_pen_mm": float(c.max_penetration) * 1e3, "top1_patches": chk.n_patches,
           "top1_fc_mu1": chk.force_closure, "top1_fc_mu05": chk05.force_closure, "top1_Q": float(c.Q),
           "top1_source": c.object_name, "top1_underhand": bool(getattr(c, "underhand", False))}
    if physics:
        from grasplib.evaluate.physics import hold_test

        t = time.perf_counter()
        hold = hold_test(hand, q, W, mesh, mass, "hold", params)
        row.update(top1_held=hold.success, top1_hold_mm=float(hold.translation_mm.max()),
                   hold_s=time.perf_counter() - t)
        row["top1_valid"] = bool(chk.valid and hold.success)
    else:
        row["top1_valid"] = chk.valid
    return row


def run_table(libs, items, seen, params, k, physics, results=None) -> tuple[list, list]:
    """The table's rows and the queries' timings; ``results`` (a dict) collects {(library, scan): QueryResult}."""
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.proximity import SurfaceQuery
    from grasplib.query import GraspQuery

    rows, timings = [], []
    for lname, ldir in libs.items():
        gq = GraspQuery(Library.open(ldir), params, task="hold", top=k)
        for s in items:
            mesh, _ = load_mesh(s["path"], units="m")
            t = time.perf_counter()
            res = gq.run(mesh, mass=s["mass"], name=s["id"])
            wall = time.perf_counter() - t
            if results is not None:
                results[(lname, s["id"])] = res
            timings.append(res.meta.get("timings", {}))
            row = {"library": lname, "scan": s["id"], "seen": s["id"] in seen, "n_candidates": len(res.candidates),
                   "reason": res.reason, "query_s": wall}
            row.update({f"t_{kk}": float(v) for kk, v in res.meta.get("timings", {}).items()})
            if res.candidates:
                c = res.candidates[0]
                row.update(evaluate_top1(c, res.hands[c.grasp_id], mesh, SurfaceQuery(mesh), s["mass"], params,
                                         physics))
                labels = gq.snapshot.grasps[c.grasp_id].provenance.labels
                row["top1_type"] = next((x[5:] for x in labels if x.startswith("type:")), "")
            rows.append(row)
            print(f"  {lname:<12} {s['id']:<24} {len(res.candidates)} cand  "
                  + (f"top-1 {'VALID' if row.get('top1_valid') else 'invalid':<7} pen {row['top1_pen_mm']:.2f} mm "
                     f"({row['top1_failed'] or ('hold' if not row.get('top1_valid') else 'ok')})"
                     if res.candidates else f"none: {res.reason[:70]}") + f"  {wall:.1f} s", flush=True)
    return rows, timings


def run_precision(libs, items, params, k) -> list:
    """E^w top-k vs random-k vs exhaustive alignment (valid = passes check_grasp after the query's refine)."""
    from grasplib.evaluate import check_grasp
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.proximity import SurfaceQuery
    from grasplib.query import GraspQuery

    rows = []
    for lname, ldir in libs.items():
        lib = Library.open(ldir)
        n = len(lib.snapshot().grasp_ids)
        # every pose aligned: batches as large as the library, no early stop, no diversity cap
        P = _replace(params, top_poses=n, retrieve_max_poses=n, retrieve_min_valid=10 ** 6, retrieve_per_object=n)
        gq = GraspQuery(lib, P, task="hold", top=10 ** 6)
        for s in items:
            mesh, _ = load_mesh(s["path"], units="m")
            sq = SurfaceQuery(mesh)
            t = time.perf_counter()
            res = gq.run(mesh, mass=s["mass"], name=s["id"])
            valid = set()
            for c in list(res.candidates) + list(res.dropped):
                if c.grasp_id in valid:
                    continue
                if check_grasp(res.hands[c.grasp_id], c.joint_angles, c.wrist_pose, sq, params).valid:
                    valid.add(c.grasp_id)
            order = [p.grasp_id for p in sorted(res.poses, key=lambda p: p.retrieval_rank or 10 ** 9)]
            top = set(order[:k])
            found = len(top & valid)
            rand = k * len(valid) / n
            rows.append({"library": lname, "scan": s["id"], "n_poses": n, "n_valid_poses": len(valid),
                         "ew_found": found, "random_found": rand,
                         "ew_precision": found / k, "ew_recall": found / len(valid) if valid else math.nan,
                         "random_precision": len(valid) / n, "random_recall": k / n if valid else math.nan,
                         "s": time.perf_counter() - t})
            print(f"  {lname:<12} {s['id']:<24} valid poses {len(valid):>2}/{n}  E^w top-{k} finds {found}, "
                  f"random {rand:.2f}", flush=True)
    return rows


# --------------------------------------------------------------------------------------------- sampled precision

class PoseSubsetIndex:
    """A loaded :class:`grasplib.query.retrieval.LibraryIndex` that retrieves exactly the poses ``rows``
    (scored exhaustively, every one passed on): run by :class:`grasplib.query.GraspQuery` with
    :func:`all_poses_params`, the query's own stages (align, prune, cluster, refine, check, score) on chosen
    library poses. Everything else is the wrapped index's."""

    has_prefilter = False

    def __init__(self, base, rows):
        self._base = base
        self.rows = np.asarray(rows, np.int64)

    @property
    def n_poses(self) -> int:
        return len(self.rows)

    def rank(self, query, top=None, *, prefilter=None, poses=None):
        return self._base.rank(query, None, poses=self.rows)

    def __getattr__(self, name):
        return getattr(self._base, name)


def all_poses_params(params, n: int):
    """``params`` with retrieval turned into "align every one of the ``n`` retrieved poses": one batch of
    ``n``, no early stop, no per-object cap. None of these fields changes what happens to a pose once it is
    aligned (its alignment stream is keyed by its grasp id, its clustering is its own, refinement and the
    check are per candidate), so a pose's outcome is the one it has in any query."""
    return _replace(params, top_poses=n, retrieve_max_poses=n, retrieve_min_valid=10 ** 6, retrieve_per_object=n)


def pose_validity(snapshot, index, mesh, mass, name, grasp_ids, params, chunk: int = 24) -> dict:
    """{grasp id: valid} for library poses against one scan: a pose is **valid** when at least one of its
    candidates (its alignments that survive pruning, one per cluster, refined and settled) passes the query's
    whole-skin check, :func:`grasplib.evaluate.check_grasps` (>= 3 patches incl. an opposing thumb, whole-skin
    penetration <= ``valid_penetration``, force closure at ``eval_friction``), i.e. ``PoseReport.valid > 0``.
    The same pose reports ``valid`` the same in the scan's own query (tests/test_bench_precision.py).

    ``index``: the library's loaded index (its rows name the poses); ``chunk`` poses per query (memory)."""
    from grasplib.query import GraspQuery

    row = {g: i for i, g in enumerate(index.grasp_ids)}
    ids = list(dict.fromkeys(grasp_ids))
    out = {}
    for s in range(0, len(ids), chunk):
        part = ids[s:s + chunk]
        gq = GraspQuery(snapshot, all_poses_params(params, len(part)), task="hold", top=None,
                        index=PoseSubsetIndex(index, [row[g] for g in part]))
        res = gq.run(mesh, mass=mass, name=name)
        for p in res.poses:
            out[p.grasp_id] = p.valid > 0
    return out


def sample_poses(grasp_ids, m: int, seed: int = 0) -> list:
    """A seeded uniform sample without replacement of ``m`` grasp ids (all when there are at most ``m``): the
    ``m`` with the smallest ``sha256(seed:id)``, a random order that depends on the ids alone (the same pose
    is drawn whatever library it is in, so nested libraries share their draws)."""
    import hashlib

    key = {g: hashlib.sha256(f"{seed}:{g}".encode()).hexdigest() for g in dict.fromkeys(grasp_ids)}
    return sorted(key, key=key.get)[:m]


def random_k_estimate(n_valid: int, m: int, N: int, k: int) -> tuple[float, float]:
    """(expected valid poses among k drawn at random from N, its standard error) from a uniform sample of
    ``m`` of the N poses of which ``n_valid`` are valid: ``k·f`` with ``f = n_valid / m`` (unbiased), standard
    error ``k·sqrt(f(1 - f)/(m - 1)·(1 - m/N))`` (without replacement; 0 when the sample is the population)."""
    if m <= 0:
        return math.nan, math.nan
    f = n_valid / m
    if m >= N:
        return k * f, 0.0
    se = math.sqrt(max(f * (1 - f), 0.0) / max(m - 1, 1) * (1 - m / N))
    return k * f, k * se


def retrieval_orders(res, k: int, params) -> dict:
    """The first ``k`` poses of a query result by pure E^w rank (``ew``) and as the query aligns them
    (``query``: E^w order, at most ``retrieve_per_object`` of one source object a batch)."""
    from grasplib.query.pipeline import _next_batch

    order = sorted(res.poses, key=lambda p: p.retrieval_rank or 10 ** 9)
    first = _next_batch(list(order), k, int(params.retrieve_per_object))
    return {"ew": [p.grasp_id for p in order[:k]], "query": [p.grasp_id for p in first]}


def run_precision_sampled(lname, ldir, items, params, k, m, seed=0, results=None, cache=None) -> list:
    """Precision@k of the retrieval against random-k, at the cost of about ``m + k`` alignments a scan.

    Per scan: the k poses E^w ranks first (``ew``; and ``query``: the query's own first batch, with its
    per-object cap) are run through the query's stages and counted valid (:func:`pose_validity`); random-k's
    expectation is estimated from a seeded uniform sample of ``m`` library poses (:func:`sample_poses`,
    :func:`random_k_estimate`, with its standard error). ``results``: {(library, scan): QueryResult} of the
    default query (the table's; its retrieved poses' outcomes are reused, run when absent). ``cache``: a dict
    {"scan|grasp id": valid} shared across libraries (a pose's outcome does not depend on the library)."""
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery

    cache = {} if cache is None else cache
    snap = Library.open(ldir).snapshot()
    gq = GraspQuery(snap, params, task="hold", top=k)
    index = gq.index
    N = index.n_poses
    rows = []
    for s in items:
        t = time.perf_counter()
        mesh, _ = load_mesh(s["path"], units="m")
        res = (results or {}).get((lname, s["id"])) or gq.run(mesh, mass=s["mass"], name=s["id"])
        for p in res.poses:  # the query's own aligned poses
            if p.retrieved:
                cache.setdefault(f"{s['id']}|{p.grasp_id}", p.valid > 0)
        orders = retrieval_orders(res, k, params)
        sample = sample_poses(index.grasp_ids, m, seed)
        want = [g for g in dict.fromkeys(sample + orders["ew"] + orders["query"]) if f"{s['id']}|{g}" not in cache]
        n_new = len(want)
        for g, v in pose_validity(snap, index, mesh, s["mass"], s["id"], want, params).items():
            cache[f"{s['id']}|{g}"] = v

        def valid(g):
            return bool(cache[f"{s['id']}|{g}"])

        n_valid = sum(valid(g) for g in sample)
        rnd, se = random_k_estimate(n_valid, len(sample), N, k)
        row = {"library": lname, "scan": s["id"], "n_poses": N, "sample": len(sample), "sample_valid": n_valid,
               "ew_found": sum(valid(g) for g in orders["ew"]),
               "query_found": sum(valid(g) for g in orders["query"]),
               "random_found": rnd, "random_se": se, "aligned_new": n_new, "s": time.perf_counter() - t}
        rows.append(row)
        print(f"  {lname:<12} {s['id']:<24} E^w top-{k} {row['ew_found']} (query order {row['query_found']}), "
              f"random-{k} {rnd:.2f} ± {se:.2f} ({n_valid}/{len(sample)} sampled poses valid, N {N}; "
              f"{n_new} poses aligned, {row['s']:.0f} s)", flush=True)
    return rows


def precision_summary(rows) -> dict:
    """Means over scans of a library's :func:`run_precision_sampled` rows: ``ew_found``, ``query_found``,
    ``random_found`` and its standard error (independent scans), the ratios, the scans counted."""
    n = len(rows)
    if not n:
        return {"scans": 0, "ew_found": math.nan, "query_found": math.nan, "random_found": math.nan,
                "random_se": math.nan, "ew_ratio": math.nan, "query_ratio": math.nan}
    ew = statistics.mean(r["ew_found"] for r in rows)
    qo = statistics.mean(r["query_found"] for r in rows)
    rnd = statistics.mean(r["random_found"] for r in rows)
    se = math.sqrt(sum(r["random_se"] ** 2 for r in rows)) / n
    return {"scans": n, "ew_found": ew, "query_found": qo, "random_found": rnd, "random_se": se,
            "ew_ratio": ew / rnd if rnd else math.inf, "query_ratio": qo / rnd if rnd else math.inf}


def run_invariance(libs, items, params, k, tmp: Path, formats=("ply",), bases=None) -> list:
    """The same scan turned about gravity (up unchanged), moved by a general rigid motion (``task_up`` moved
    with it), and written by trimesh in ``formats``: is the top-1 wrist the same, moved by the motion?
    ``bases``: {(library, scan): QueryResult} of the unmoved scan already run (the table's), reused.

    The default is PLY only: load_mesh's canonical form makes OBJ, PLY, STL and GLB of the same surface load
    to bit-identical arrays (tests/test_mesh.py), so the other formats repeat the PLY trial exactly
    (``--formats ply,stl,glb`` runs them all)."""
    from grasplib.geometry import random_rigid
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery

    th = np.radians(40.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]]
    T[:3, 3] = [0.1, -0.05, 0.02]
    M = random_rigid(np.random.default_rng(2026), scale=0.3)  # one fixed general motion, stated by its seed
    up_M = tuple(float(x) for x in M[:3, :3] @ np.asarray(params.task_up, np.float64))
    rows = []
    for lname, ldir in libs.items():
        lib = Library.open(ldir)
        gq = GraspQuery(lib, params, task="hold", top=k)
        gq_up = GraspQuery(lib, _replace(params, task_up=up_M), task="hold", top=k, index=gq.index)
        for s in items:
            mesh, _ = load_mesh(s["path"], units="m")
            base = (bases or {}).get((lname, s["id"])) or gq.run(mesh, mass=s["mass"], name=s["id"])
            if not base.candidates:
                continue
            W0 = np.asarray(base.candidates[0].wrist_pose)
            turned = mesh.copy()
            turned.apply_transform(T)
            moved = mesh.copy()
            moved.apply_transform(M)
            trials = [("rotate_40deg_about_up", gq, turned, T @ W0), ("rigid_motion_up_moved", gq_up, moved, M @ W0)]
            for ext in formats:
                f = tmp / f"{s['id']}.{ext}"
                mesh.export(f)
                trials.append((f"{ext}_file", gq, f, W0))
            for kind, q, m, expect in trials:
                r = q.run(m, mass=s["mass"], name=f"{s['id']} {kind}", units="m")
                if r.candidates:
                    dp, dr = same_wrist(expect, np.asarray(r.candidates[0].wrist_pose))
                else:
                    dp, dr = math.inf, math.inf
                rows.append({"library": lname, "scan": s["id"], "trial": kind, "d_pos_mm": dp, "d_rot_deg": dr,
                             "same_1mm_1deg": dp <= 1.0 and dr <= 1.0, "same_1cm_10deg": dp <= 10.0 and dr <= 10.0})
                print(f"  {lname:<12} {s['id']:<24} {kind:<22} top-1 moved {dp:.2f} mm {dr:.2f} deg", flush=True)
    return rows


def run_wall(libs, items, tmp: Path) -> list:
    """Process wall time of `grasplib query` (imports included) with and without pictures."""
    rows = []
    lname, ldir = next(iter(libs.items()))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for s in items[:2]:
        for pictures in (False, True):
            out = tmp / f"wall_{s['id']}_{int(pictures)}"
            cmd = [sys.executable, "-m", "grasplib", "query", str(s["path"]), "--units", "m", "--library", str(ldir),
                   "--task", "hold", "--mass", str(s["mass"]), "--top", "5", "--out", str(out)]
            if not pictures:
                cmd.append("--no-render")
            t = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(REPO), check=False)
            wall = time.perf_counter() - t
            inproc = math.nan
            for line in p.stdout.splitlines():
                if line.strip().startswith("time ") and " s (" in line:
                    inproc = float(line.split()[1])
            rows.append({"library": lname, "scan": s["id"], "pictures": pictures, "process_wall_s": wall,
                         "in_process_s": inproc, "exit": p.returncode})
            print(f"  {s['id']:<24} pictures={pictures!s:<5} process wall {wall:.2f} s (in-process {inproc:.2f} s)",
                  flush=True)
    return rows


# --------------------------------------------------------------------------------------------- report

def _frac(xs) -> str:
    xs = list(xs)
    return f"{sum(bool(x) for x in xs)} / {len(xs)}" if xs else "-"


def markdown(table, timings, prec, inv, wall, k, physics) -> str:
    libs = list(dict.fromkeys(r["library"] for r in table)) if table else []
    out = []
    if table:
        unseen = [r for r in table if not r["seen"]]
        out.append(f"Scans with no grasp in datasets/ycb ({len({r['scan'] for r in unseen})}); task hold, scan mass, "
                   f"--top {k}; valid = check_grasp (>= 3 patches, opposing thumb, whole-skin penetration <= 2 mm, "
                   f"force closure mu = 1)" + (" and the MuJoCo hold test" if physics else "") + ".\n")
        out.append("| | " + " | ".join(libs) + " |")
        out.append("|---|" + "---|" * len(libs))

        def line(label, fn):
            out.append(f"| {label} | " + " | ".join(fn([r for r in unseen if r["library"] == lib]) for lib in libs)
                       + " |")

        line("scans with >= 1 candidate", lambda rs: _frac(r["n_candidates"] > 0 for r in rs))
        line("top-1 valid", lambda rs: _frac(r.get("top1_valid", False) for r in rs))
        line("top-1 passes the checks (no physics)", lambda rs: _frac(r.get("top1_checks_valid", False) for r in rs))
        if physics:
            line("top-1 held in MuJoCo", lambda rs: _frac(r.get("top1_held", False) for r in rs))

        def med(col):
            def f(rs):
                v = [r[col] for r in rs if col in r]
                return f"{statistics.median(v):.2f} mm" if v else "-"
            return f

        line("median top-1 whole-skin penetration", med("top1_pen_mm"))
        line("median top-1 penetration, the query's own figure", med("top1_query_pen_mm"))
        line("top-1 held from below (underhand)", lambda rs: _frac(r.get("top1_underhand", False)
                                                                    for r in rs if r["n_candidates"]))
        line("top-1 force closure mu = 1", lambda rs: _frac(r.get("top1_fc_mu1", False) for r in rs if r["n_candidates"]))
        line("top-1 force closure mu = 0.5", lambda rs: _frac(r.get("top1_fc_mu05", False) for r in rs if r["n_candidates"]))
        line("all 37: >= 1 candidate or a reason", lambda rs: "-")
        out[-1] = ("| all scans: >= 1 candidate or a reason naming the stage | "
                   + " | ".join(_frac(r["n_candidates"] > 0 or bool(r["reason"]) for r in table if r["library"] == lib)
                                for lib in libs) + " |")
        fails = {}
        for r in unseen:
            if r["n_candidates"] and not r.get("top1_valid"):
                key = r.get("top1_failed") or "hold"
                fails.setdefault(r["library"], {}).setdefault(key, 0)
                fails[r["library"]][key] += 1
        out.append("| top-1 first failing check | " + " | ".join(
            ", ".join(f"{a} {b}" for a, b in sorted(fails.get(lib, {}).items())) or "-" for lib in libs) + " |")
        if timings:
            keys = list(dict.fromkeys(kk for t in timings for kk in t))
            out.append("\nPer-stage time (median over the table's queries, in-process, s): "
                       + ", ".join(f"{kk} {statistics.median(t.get(kk, 0.0) for t in timings):.2f}" for kk in keys))
    if prec:
        out.append("\nRetrieval against exhaustive alignment (valid = passes check_grasp after the query's refine; "
                   "random-k is the exact expectation k·|V|/N):\n")
        out.append(f"| library | scans | valid poses (mean) | E^w top-{k} finds (mean) | random-{k} finds | "
                   f"E^w / random | best possible top-{k} (/ random) | precision@{k} E^w / random | "
                   f"recall@{k} E^w / random |")
        out.append("|---|---|---|---|---|---|---|---|---|")
        for lib in dict.fromkeys(r["library"] for r in prec):
            rs = [r for r in prec if r["library"] == lib]
            ew = np.mean([r["ew_found"] for r in rs])
            rnd = np.mean([r["random_found"] for r in rs])
            rec_e = np.nanmean([r["ew_recall"] for r in rs]) if any(r["n_valid_poses"] for r in rs) else math.nan
            rec_r = np.nanmean([r["random_recall"] for r in rs]) if any(r["n_valid_poses"] for r in rs) else math.nan
            # an oracle ranking puts every valid pose first: min(k, |V|) a scan, the ceiling of any ranking
            best = np.mean([min(k, r["n_valid_poses"]) for r in rs])
            out.append(f"| {lib} | {len(rs)} | {np.mean([r['n_valid_poses'] for r in rs]):.2f} | {ew:.2f} | "
                       f"{rnd:.2f} | {ew / rnd if rnd else math.nan:.2f} | "
                       f"{best:.2f} ({best / rnd if rnd else math.nan:.2f}×) | "
                       f"{np.mean([r['ew_precision'] for r in rs]):.2f} / "
                       f"{np.mean([r['random_precision'] for r in rs]):.2f} | {rec_e:.2f} / {rec_r:.2f} |")
    if inv:
        out.append("\nSame top-1 wrist (moved by the motion):\n")
        out.append("| library | trial | trials | within 1 mm / 1° | within 1 cm / 10° |")
        out.append("|---|---|---|---|---|")
        for lib in dict.fromkeys(r["library"] for r in inv):
            for trial in dict.fromkeys(r["trial"] for r in inv):
                rs = [r for r in inv if r["library"] == lib and r["trial"] == trial]
                out.append(f"| {lib} | {trial} | {len(rs)} | {_frac(r['same_1mm_1deg'] for r in rs)} | "
                           f"{_frac(r['same_1cm_10deg'] for r in rs)} |")
    if wall:
        out.append("\nOne `grasplib query` process (imports included) on this machine:\n")
        out.append("| scan | pictures | process wall (s) | in-process total (s) |")
        out.append("|---|---|---|---|")
        for r in wall:
            out.append(f"| {r['scan']} | {'yes' if r['pictures'] else 'no'} | {r['process_wall_s']:.2f} | "
                       f"{r['in_process_s']:.2f} |")
    return "\n".join(out)


def _read_csv(path: Path) -> list:
    """Rows of a CSV this script wrote, values typed back (bool, int, float, str)."""
    def typed(v: str):
        if v in ("True", "False"):
            return v == "True"
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v

    if not path.is_file():
        return []
    with open(path, newline="") as f:
        # an empty cell is a column the row did not have (no candidate: no top-1 figures), except text ones
        return [{kk: typed(v) for kk, v in r.items() if v != "" or kk in ("reason", "top1_failed")}
                for r in csv.DictReader(f)]


def merge(dirs: list, k: int, physics: bool) -> str:
    """The markdown of several runs' CSVs (``--out`` folders of runs on parts or subsets of the scans)."""
    parts = {name: [r for d in dirs for r in _read_csv(Path(d) / f"realism_{name}.csv")]
             for name in ("scans", "precision", "invariance", "wall")}
    timings = [{c[2:]: r[c] for c in r if c.startswith("t_")} for r in parts["scans"]]
    return markdown(parts["scans"], [t for t in timings if t], parts["precision"], parts["invariance"],
                    parts["wall"], k, physics)


def _write_csv(path: Path, rows: list) -> None:
    if not rows:
        return
    cols = list(dict.fromkeys(c for r in rows for c in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"only {len(QUICK)} scans ({', '.join(QUICK)})")
    ap.add_argument("--scans", default=None, help="comma-separated scan ids (default: all 37)")
    ap.add_argument("--parts", default="table,precision,invariance,wall",
                    help="which parts to run (table, precision, invariance, wall)")
    ap.add_argument("--k", type=int, default=5, help="candidates kept (--top) and retrieval's k (default 5)")
    ap.add_argument("--no-physics", action="store_true", help="skip the MuJoCo hold test of the top-1")
    ap.add_argument("--precision-scans", type=int, default=None, metavar="N",
                    help="exhaustive alignment on the first N unseen scans only (it costs a query per pose)")
    ap.add_argument("--out", default=None, help="folder for the CSVs and realism.md")
    ap.add_argument("--formats", default="ply", help="invariance: file formats written and queried (default ply; "
                                                        "ply,stl,glb for all)")
    ap.add_argument("--merge", default=None, metavar="DIR,DIR,...",
                    help="print the tables of earlier runs' --out folders together (runs on subsets in parallel)")
    args = ap.parse_args(argv)
    if args.merge:
        md = merge(args.merge.split(","), args.k, not args.no_physics)
        print(md)
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            (Path(args.out) / "realism.md").write_text(md)
        return 0
    if not (YCB / "objects.csv").is_file():
        print(f"the YCB scans are not at {YCB} (set GRASPLIB_SHARED): nothing to measure")
        return 1
    from grasplib.params import DEFAULT

    parts = set(args.parts.split(","))
    items = scans()
    if args.scans:
        want = set(args.scans.split(","))
        items = [s for s in items if s["id"] in want]
    elif args.quick:
        items = [s for s in items if s["id"] in QUICK]
    seen = seen_scans()
    unseen = [s for s in items if s["id"] not in seen]
    physics = not args.no_physics
    t0 = time.perf_counter()
    table = timings = prec = inv = wall = []
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_realism_") as tmpd:
        tmp = Path(tmpd)
        libs = build_libraries(tmp)
        if "table" in parts:
            print(f"table: {len(items)} scans x {len(libs)} libraries", flush=True)
            table, timings = run_table(libs, items, seen, DEFAULT, args.k, physics, results)
        if "precision" in parts:
            print(f"precision: {len(unseen[: args.precision_scans])} unseen scans x {len(libs)} libraries, exhaustive "
                  f"alignment", flush=True)
            prec = run_precision(libs, unseen[: args.precision_scans], DEFAULT, args.k)
        if "invariance" in parts:
            print(f"invariance: {len(unseen)} unseen scans x {len(libs)} libraries", flush=True)
            inv = run_invariance(libs, unseen, DEFAULT, args.k, tmp, tuple(args.formats.split(",")), results)
        if "wall" in parts:
            print("wall: CLI process time", flush=True)
            wall = run_wall(libs, items, tmp)
    md = markdown(table, timings, prec, inv, wall, args.k, physics)
    md += f"\n\nbench_realism: {time.perf_counter() - t0:.0f} s on this machine.\n"
    print()
    print(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, rows in (("scans", table), ("precision", prec), ("invariance", inv), ("wall", wall)):
            _write_csv(out / f"realism_{name}.csv", rows)
        (out / "realism.md").write_text(md)
        print(f"wrote {out}/realism_*.csv and realism.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())

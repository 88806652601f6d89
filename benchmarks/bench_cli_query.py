"""The process wall of one CLI query, as a user waits for it: a fresh interpreter, imports included.

    python benchmarks/bench_cli_query.py [--scans 022_windex_bottle,035_power_drill,011_banana] [--runs 3]
                                         [--library DIR] [--top 5] [--reference-tree DIR] [--no-pictures]

For each YCB scan (``../shared/datasets/ycb``; default: three scans that have no grasp in ``datasets/ycb``
and that no speed work was tuned on) it runs ``python -m grasplib query SCAN --units m --library L --top 5
--task hold --mass M --out TMP`` in a subprocess, ``--runs`` times without pictures (``--no-render``) and
with them, alternating, and prints per query

- the process wall (median, seconds) and the process's CPU time (user + system, from ``wait4``: other jobs
  on the machine inflate the wall, much less the CPU);
- a breakdown: interpreter start (``python -c pass``), imports (``-X importtime`` of one extra run: the sum
  of the top-level imports of the whole run, lazy ones included), the query's own stages (the CLI's
  ``time`` line: sample, retrieve, align, prune, cluster, refine, check, score, rank), writing the tables,
  the pictures, and the rest (argument parsing, opening the library and its index, exit);
- ratios against baselines run in the same process: ``python -c pass``, ``python -c "import numpy"`` and
  ``python -m grasplib --version`` (the CLI's start-up), and against the targets (3 s without pictures, 4 s
  with them, issue 11; without pictures 2 s up to 10,000 library poses and 3 s up to 100,000, issue 12: the
  target applied is the one of the library's size, printed with it);
- the load average beside every query (the 2 cores are shared: above 2, other jobs inflate the wall).

``--library DIR`` queries another indexed library, e.g. a 10,000-pose replica library
(``benchmarks/replica_library.py``; read only: nothing is written to it); ``--no-pictures`` skips the variant
with pictures (half the runs).

The library is the bundled paper17 (``datasets/paper17``), ingested and indexed into a temporary folder
unless ``--library`` names one. The package's bytecode is compiled first (``compileall``, as ``pip install``
does), so that no run pays for compiling grasplib's modules (this machine sets PYTHONDONTWRITEBYTECODE).

Index verification: the first process that opens a library version hashes its files and leaves verified
stamps (``$GRASPLIB_CACHE/verified``, docs/architecture.md, Integrity); every later run here reuses them, as a
user's second query does (a reference tree without stamps hashes the index in each run, ~0.2 s at 6k poses).
Set ``GRASPLIB_VERIFY_STAMPS=0`` to measure the hashing every time.

``--reference-tree DIR``: also run each query with ``PYTHONPATH=DIR`` (another checkout, e.g. an export of
``main``), ``--runs`` times, each run right after this tree's (this machine's speed drifts by ±15 % within
minutes: only runs in the same minutes compare), and compare the top candidates (source grasp, wrist pose
within 1e-9 m, joint angles, Q) with this tree's: the speed work must not change them; the reference's
median wall and CPU and this tree's ratios to them are printed beside.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
YCB = Path(os.environ.get("GRASPLIB_SHARED", REPO.parent / "shared")) / "datasets" / "ycb"

#: scans with no grasp in datasets/ycb, not used while the query was tuned for speed
DEFAULT_SCANS = "022_windex_bottle,035_power_drill,011_banana"

#: issue 11: process wall of one query, without / with its pictures (seconds)
TARGETS = {"no pictures": 3.0, "pictures": 4.0}
#: issue 12: process wall of one query without pictures by library size: (at most this many poses, seconds)
SIZE_TARGETS = ((10_000, 2.0), (100_000, 3.0))


def target(variant: str, n_poses: int | None) -> float:
    """The wall target (s) of a variant for a library of ``n_poses`` (issue 12 without pictures when the
    size is known, else issue 11)."""
    if variant == "no pictures" and n_poses is not None:
        for limit, secs in SIZE_TARGETS:
            if n_poses <= limit:
                return min(secs, TARGETS[variant])
    return TARGETS[variant]


def library_poses(lib: Path) -> int | None:
    """Grasps (poses) of a library (None when it cannot be read)."""
    try:
        manifest = json.loads((lib / "manifest.json").read_text())
        dead = len(manifest.get("tombstones", []))
        return sum(int(s.get("grasps", 0)) for s in manifest.get("segments", [])) - dead
    except (OSError, ValueError, TypeError):
        return None

#: the query's stages as the CLI's time line names them (grasplib/cli/query_cmd.py)
STAGES = ("sample", "retrieve", "align", "prune", "cluster", "refine", "check", "score", "rank")


def _reference_out(out: Path) -> Path:
    return out.with_name(out.name + "-reference")


def _reference_cmd(cmd: list[str], out: Path) -> list[str]:
    """The same query writing to the reference tree's own output folder."""
    rcmd = list(cmd)
    rcmd[rcmd.index("--out") + 1] = str(_reference_out(out))
    return rcmd


def _env(tree: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def timed(cmd: list[str], env: dict, check: bool = True, cwd: Path = REPO) -> tuple[float, float, str, str]:
    """(wall s, CPU s of the child: user + system, stdout, stderr) of one subprocess run in ``cwd`` (``python -m``
    puts the working directory first on sys.path: it decides which tree's grasplib runs)."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - t
    # the child's own rusage: communicate() has reaped it, so read it from the children's totals
    if check and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {err.strip()[-500:]}")
    return wall, _child_cpu_delta(), out, err


_last_children = [0.0]


def _child_cpu_delta() -> float:
    """CPU seconds (user + system) of the children reaped since the last call."""
    ru = os.times()
    total = ru.children_user + ru.children_system
    delta, _last_children[0] = total - _last_children[0], total
    return delta


def parse_times(stdout: str) -> dict:
    """The CLI's ``time T s (stage v, ...); write v s; pictures v s`` line as {name: seconds}."""
    m = re.search(r"^\s*time ([\d.]+) s \(([^)]*)\)(.*)$", stdout, re.M)
    if not m:
        return {}
    out = {"query": float(m.group(1))}
    for part in m.group(2).split(","):
        k, _, v = part.strip().rpartition(" ")
        if k:
            out[k] = float(v)
    for k, v in re.findall(r";\s*(\w+) ([\d.]+) s", m.group(3)):
        out[k] = float(v)
    return out


def import_seconds(stderr: str) -> float:
    """Sum of the top-level cumulative import times of a ``-X importtime`` run (seconds)."""
    total = 0
    for line in stderr.splitlines():
        m = re.match(r"import time:\s+\d+ \|\s+(\d+) \| (\S.*)$", line)
        if m and not m.group(2).startswith(" "):
            total += int(m.group(1))
    return total * 1e-6


def masses() -> dict:
    path = YCB / "objects.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        return {row["id"]: float(row["mass_kg"]) for row in csv.DictReader(f)}


def build_library(tmp: Path, env: dict) -> Path:
    lib = tmp / "paper17"
    py = sys.executable
    for cmd in ([py, "-m", "grasplib", "ingest", str(REPO / "datasets" / "paper17" / "manifest.toml"),
                 "--library", str(lib)],
                [py, "-m", "grasplib", "index", "build", "--library", str(lib)]):
        subprocess.run(cmd, env=env, cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    return lib


def top_candidates(out_dir: Path) -> list[dict]:
    return json.loads((out_dir / "candidates.json").read_text()).get("candidates", [])


def same_candidates(a: list[dict], b: list[dict]) -> str:
    """'' when the two top lists agree (grasp, wrist within 1e-9 m / 1e-9, joints within 1e-9 rad, Q within
    1e-9 relative), else what differs first."""
    import numpy as np

    if len(a) != len(b):
        return f"{len(a)} vs {len(b)} candidates"
    for i, (x, y) in enumerate(zip(a, b)):
        if x["grasp_id"] != y["grasp_id"]:
            return f"#{i + 1}: grasp {x['grasp_id'][:8]} vs {y['grasp_id'][:8]}"
        for key in ("wrist_pose", "joint_angles"):
            d = float(np.max(np.abs(np.asarray(x[key], float) - np.asarray(y[key], float))))
            if d > 1e-9:
                return f"#{i + 1}: {key} differs by {d:.3g}"
        qx, qy = x.get("Q"), y.get("Q")
        if (qx is None) != (qy is None) or (qx is not None and abs(qx - qy) > 1e-9 * max(1.0, abs(qx))):
            return f"#{i + 1}: Q {qx} vs {qy}"
    return ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", default=DEFAULT_SCANS, help="comma-separated YCB scan ids")
    ap.add_argument("--runs", type=int, default=3, help="runs of each query per variant (median reported)")
    ap.add_argument("--library", default=None, help="an indexed library (default: paper17, built here)")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--no-pictures", action="store_true", help="only the variant without pictures")
    ap.add_argument("--reference-tree", default=None, metavar="DIR",
                    help="another checkout to compare the top candidates with (e.g. an export of main)")
    args = ap.parse_args(argv)
    if not YCB.is_dir():
        print(f"no YCB scans at {YCB}: nothing to measure")
        return 0
    env = _env(REPO)
    py = sys.executable
    # compiled bytecode, as an installed package has (quiet; a read-only tree just pays the compile)
    trees = [REPO] + ([Path(args.reference_tree).resolve()] if args.reference_tree else [])
    for tree in trees:
        subprocess.run([py, "-m", "compileall", "-q", "-j", "0", str(tree / "grasplib"), str(tree / "index"),
                        str(tree / "ingest")], env={**env, "PYTHONDONTWRITEBYTECODE": ""}, check=False,
                       stdout=subprocess.DEVNULL)
    mass = masses()
    scans = [s for s in args.scans.split(",") if s and (YCB / s / "textured.obj").is_file()]
    load0 = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores; load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        lib = Path(args.library) if args.library else build_library(tmp, env)
        n_poses = library_poses(lib)
        print(f"library: {lib} ({n_poses if n_poses is not None else '?'} poses)")
        _child_cpu_delta()
        base = {}
        for label, cmd in (("python -c pass", [py, "-c", "pass"]),
                           ("python -c 'import numpy'", [py, "-c", "import numpy"]),
                           ("grasplib --version", [py, "-m", "grasplib", "--version"])):
            runs = [timed(cmd, env)[:2] for _ in range(max(3, args.runs))]
            base[label] = (statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs))
        print("\nbaselines (median wall s / CPU s):")
        for k, (w, c) in base.items():
            print(f"  {k:<26} {w:6.3f} / {c:6.3f}")
        start = base["python -c pass"][0]
        numpy_wall = base["python -c 'import numpy'"][0]
        rows = []
        for sid in scans:
            path = YCB / sid / "textured.obj"
            cmd_of = {}
            variants = (("no pictures", ["--no-render"]),) + (() if args.no_pictures else (("pictures", []),))
            for variant, extra in variants:
                out = tmp / f"{sid}-{variant.replace(' ', '_')}"
                cmd_of[variant] = (out, [py, "-m", "grasplib", "query", str(path), "--units", "m", "--library",
                                         str(lib), "--top", str(args.top), "--task", "hold",
                                         *(["--mass", str(mass[sid])] if sid in mass else []), "--out",
                                         str(out), *extra])
            res = {v: [] for v in cmd_of}
            ref_res = {v: [] for v in cmd_of}
            ref_tree = Path(args.reference_tree).resolve() if args.reference_tree else None
            for _ in range(args.runs):
                for variant, (out, cmd) in cmd_of.items():
                    la = os.getloadavg()[0]
                    wall, cpu, stdout, _ = timed(cmd, env)
                    res[variant].append((wall, cpu, parse_times(stdout), la))
                    if ref_tree is not None:  # interleaved: both trees in the same minutes
                        ref_res[variant].append(timed(_reference_cmd(cmd, out), _env(ref_tree), cwd=ref_tree)[:2])
            for variant, (out, cmd) in cmd_of.items():
                _, _, _, err = timed([py, "-X", "importtime", *cmd[1:]], env)
                runs = res[variant]
                wall = statistics.median(r[0] for r in runs)
                cpu = statistics.median(r[1] for r in runs)
                st = {k: statistics.median(r[2].get(k, 0.0) for r in runs) for k in
                      ("query", *STAGES, "write", "pictures")}
                imports = import_seconds(err)
                other = wall - start - imports - st["query"] - st["write"] - st["pictures"]
                ref = ""
                if ref_tree is not None:
                    ref = same_candidates(top_candidates(out), top_candidates(_reference_out(out))) or "identical"
                    r_wall = statistics.median(r[0] for r in ref_res[variant])
                    r_cpu = statistics.median(r[1] for r in ref_res[variant])
                    ref = (f"{ref}; reference tree (median of {args.runs}, interleaved) wall {r_wall:.2f} s, CPU "
                           f"{r_cpu:.2f} s: this tree's wall / reference {wall / r_wall:.2f}, CPU "
                           f"{cpu / r_cpu:.2f}" if r_cpu > 0 and r_wall > 0 else ref)
                la = statistics.median(r[3] for r in runs)
                rows.append((sid, variant, wall, cpu, imports, st, other, ref, len(top_candidates(out)), la))
    load1 = os.getloadavg()
    print(f"\nper query (median of {args.runs} runs; imports from one -X importtime run; seconds)")
    head = (f"  {'scan':<20} {'variant':<12} {'wall':>6} {'CPU':>6} {'start':>6} {'import':>6} {'query':>6} "
            f"{'write':>6} {'pics':>6} {'other':>6}  {'wall/target':>11} {'/numpy':>7} {'/pass':>6} {'load':>5}")
    print(head)
    for sid, variant, wall, cpu, imports, st, other, _ref, _n, la in rows:
        print(f"  {sid:<20} {variant:<12} {wall:6.2f} {cpu:6.2f} {start:6.2f} {imports:6.2f} {st['query']:6.2f} "
              f"{st['write']:6.2f} {st['pictures']:6.2f} {other:6.2f}  {wall / target(variant, n_poses):11.2f} "
              f"{wall / numpy_wall:7.1f} {wall / start:6.1f} {la:5.1f}")
    print("\nthe query's stages (in-process, median s):")
    print("  " + f"{'scan':<20} {'variant':<12} " + " ".join(f"{k[:7]:>7}" for k in STAGES))
    for sid, variant, *_, st, _other, _ref, _n, _la in rows:
        print("  " + f"{sid:<20} {variant:<12} " + " ".join(f"{st[k]:7.2f}" for k in STAGES))
    if args.reference_tree:
        print(f"\ntop candidates against {args.reference_tree}:")
        for sid, variant, *_, ref, n, _la in rows:
            if variant == "no pictures":
                print(f"  {sid:<20} {n} candidates: {ref}")
    for variant in TARGETS:
        walls = [r[2] for r in rows if r[1] == variant]
        cpus = [r[3] for r in rows if r[1] == variant]
        if walls:
            tg = target(variant, n_poses)
            print(f"{variant}, {n_poses if n_poses is not None else '?'} library poses: wall {min(walls):.2f}-"
                  f"{max(walls):.2f} s (CPU {min(cpus):.2f}-{max(cpus):.2f} s) against the target {tg:g} s "
                  f"(worst / target {max(walls) / tg:.2f}); in-process query "
                  f"{min(r[5]['query'] for r in rows if r[1] == variant):.2f}-"
                  f"{max(r[5]['query'] for r in rows if r[1] == variant):.2f} s")
    print(f"load average {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} at the end (2 cores: above 2, other jobs "
          f"take CPU from these runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

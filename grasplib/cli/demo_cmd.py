"""``grasplib demo [--out DIR]``: the whole flow on the bundled paper17 dataset, in about a minute.

Builds a library from ``datasets/paper17/manifest.toml``, indexes it, runs the pose × object similarity
analytics (with the three query objects as extra rows), and runs the paper's four queries (Fig. 16): the
whole mouthwash bottle, the whole spray bottle, part of the sander and part of the spray bottle. The parts
are the ``partial`` selectors of ``datasets/paper17/queries.toml`` (the spray bottle's body below the
trigger head, the sander's top half above z = 2 cm: its handle). Prints where every picture and table went.
"""
from __future__ import annotations

from . import _args
from ._params import add_params_argument, params_from_args

#: the paper's four queries (Fig. 16): (query name in queries.toml, whole or partial)
DEMO_QUERIES = (("mouthwash", False), ("spray_bottle", False), ("sander", True), ("spray_bottle", True))


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="build, index, analyse and query the bundled paper17 dataset (start here)",
        description="Run every stage on the bundled dataset: ingest datasets/paper17 into a fresh library, "
                    "index it, compute the similarity matrices, and run the paper's four queries (whole "
                    "mouthwash, whole spray bottle, part of the sander, part of the spray bottle).")
    p.add_argument("--out", default="grasplib-demo", metavar="DIR",
                   help="output directory (default ./grasplib-demo); its library/ is rebuilt")
    p.add_argument("--top", type=_args.positive_int, default=5, metavar="K", help="candidates kept and drawn per query")
    p.add_argument("--no-render", action="store_true", help="skip the pictures (faster)")
    p.add_argument("--datasets", metavar="DIR", default=None,
                   help="folder holding paper17/ (default: $GRASPLIB_DATASETS, then ./datasets, then the "
                        "checkout grasplib runs from)")
    add_params_argument(p)
    p.set_defaults(run=run)


#: environment variable naming the folder that holds paper17/ (when neither --datasets nor ./datasets is used)
DATASETS_ENV = "GRASPLIB_DATASETS"


def dataset_candidates(explicit=None) -> list:
    """Where the demo looks for ``datasets/``, in order: ``--datasets DIR``, ``$GRASPLIB_DATASETS``,
    ``./datasets`` (the current directory, e.g. a clone installed with ``pip install .``), next to the
    package source (an editable install), and the copy of paper17 an installed wheel ships (setup.py)."""
    import os
    from pathlib import Path

    import grasplib

    out = []
    if explicit:
        out.append(("--datasets", Path(explicit)))
    if os.environ.get(DATASETS_ENV):
        out.append((f"${DATASETS_ENV}", Path(os.environ[DATASETS_ENV])))
    out.append(("./datasets", Path.cwd() / "datasets"))
    here = Path(grasplib.__file__).resolve().parent
    out.append(("next to the package", here.parent / "datasets"))
    out.append(("shipped with the package", here / "data" / "demo"))
    return out


def datasets_dir(explicit=None):
    """The first of :func:`dataset_candidates` holding ``paper17/manifest.toml``.

    An explicit ``--datasets`` that lacks it is an error at once (no silent fallback); otherwise a
    :class:`~grasplib.errors.QueryError` lists every place looked in.
    """
    from grasplib.errors import QueryError

    tried = []
    for how, d in dataset_candidates(explicit):
        manifest = d / "paper17" / "manifest.toml"
        if manifest.is_file():
            return d.resolve()
        tried.append(f"{how}: {manifest}")
        if how == "--datasets":
            break
    raise QueryError("the demo dataset (paper17/manifest.toml) was not found; looked in:\n  " + "\n  ".join(tried)
                     + f"\nreinstall grasplib, run from a clone of the repository, or pass --datasets DIR or "
                       f"set {DATASETS_ENV} to its datasets/ folder", path=tried[0].split(": ", 1)[1])


def run(args) -> int:
    import shutil
    import time
    from pathlib import Path

    import numpy as np

    import index
    from grasplib.analytics import format_summary, similarity
    from grasplib.indexdata import QueryFeatures
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery
    from ingest.pipeline import ingest_manifest

    from .. import _toml as tomllib
    from .query_cmd import summary

    t0 = time.perf_counter()
    data = datasets_dir(getattr(args, "datasets", None)) / "paper17"
    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)
    lib_dir = out / "library"
    if lib_dir.exists():
        shutil.rmtree(lib_dir)
    params = params_from_args(args)

    print(f"1/4 ingest {data / 'manifest.toml'} -> {lib_dir}")
    rep = ingest_manifest(data / "manifest.toml", lib_dir, params, progress=False)
    lib = Library.open(lib_dir)
    counts = lib.snapshot().counts
    print(f"    {counts.get('grasps', '?')} grasps of {counts.get('objects', '?')} objects "
          f"({time.perf_counter() - t0:.1f} s)" + (f"; {len(rep.rows)} manifest rows" if hasattr(rep, "rows") else ""))

    t = time.perf_counter()
    print("2/4 index")
    b = index.build(lib, params, progress=False)
    print(f"    {b.n_poses} poses, {b.n_features} pose features ({time.perf_counter() - t:.1f} s)")

    queries = {q["name"]: q for q in tomllib.loads((data / "queries.toml").read_text())["queries"]}
    meshes = {name: load_mesh(data / q["file"], q.get("units"))[0] for name, q in queries.items()}

    t = time.perf_counter()
    print("3/4 similarity analytics")
    rng = np.random.default_rng(params.seed)
    rows = [(name, QueryFeatures(meshes[name], None, params, rng)) for name in queries]
    sim = similarity(lib.snapshot(), params, rows)
    sim_paths = sim.save(out / "analytics")
    print("    " + format_summary(sim).replace("\n", "\n    "))
    print(f"    ({time.perf_counter() - t:.1f} s)")

    print("4/4 queries (task 'hold')")
    gq = GraspQuery(lib, params, task="hold", top=args.top)
    all_paths = {"analytics": sim_paths}
    for name, partial in DEMO_QUERIES:
        q = queries[name]
        label = f"{name} ({'part' if partial else 'whole'})"
        res = gq.run(meshes[name], region=q["partial"] if partial else None, seed=params.seed, name=label,
                     mass=q.get("mass"))
        qdir = out / "queries" / f"{name}_{'part' if partial else 'whole'}"
        paths = res.save(qdir, render=not args.no_render)
        all_paths[label] = paths
        print("    " + summary(res, paths, label=label).replace("\n", "\n    "))

    print()
    print(f"demo done in {time.perf_counter() - t0:.1f} s; everything is under {out}")
    print("pictures and tables:")
    for label, paths in all_paths.items():
        for kind, p in paths.items():
            for one in (p if isinstance(p, list) else [p]):
                print(f"  {label:<24} {kind:<10} {one}")
    return 0

"""Child of ``bench_startup.py --reference-tree``: CPU and wall seconds of a query process's phases outside
retrieval and the per-candidate stages, for whichever grasplib is first on ``PYTHONPATH`` (one JSON line).

    PYTHONPATH=TREE python benchmarks/startup_phases.py LIBRARY SCAN_OBJ LOOKUPS
"""
import json
import sys
import time


def main(argv) -> int:
    if len(argv) != 3 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    lib_path, scan, n_lookups = argv[0], argv[1], int(argv[2])
    out = {}

    def phase(name, fn):
        t, c = time.perf_counter(), time.process_time()
        r = fn()
        out[name] = (time.perf_counter() - t, time.process_time() - c)
        return r

    def imports():
        import faiss  # noqa: F401 - a pre-filtered query imports it
        import highspy  # noqa: F401 - the quality LP

        import grasplib.cli  # noqa: F401
        import grasplib.evaluate  # noqa: F401
        import grasplib.indexdata  # noqa: F401
        import grasplib.library  # noqa: F401
        import grasplib.quality  # noqa: F401
        import grasplib.query  # noqa: F401

    phase("imports", imports)
    import numpy as np

    from grasplib.indexdata import stored_params
    from grasplib.library import Library
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery
    from grasplib.query.shape import QueryShape, canonical_mesh

    lib = phase("open", lambda: Library.open(lib_path))
    snap = phase("snapshot", lib.snapshot)
    params = phase("stored parameters", lambda: stored_params(snap))
    gq = phase("GraspQuery.__init__", lambda: GraspQuery(snap, params, task="hold", top=5))
    ids = snap.grasp_ids[:: max(1, len(snap.grasp_ids) // n_lookups)][:n_lookups]
    phase(f"{n_lookups} grasp lookups", lambda: [gq.snapshot.grasps[g].hand_id for g in ids])
    mesh = phase("load_mesh", lambda: load_mesh(scan, units="m")[0])
    phase("sampling", lambda: QueryShape.from_mesh(canonical_mesh(mesh)[0], params, np.random.default_rng(0)))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The query's check and score in threads (``Params.workers``): the same values as one thread, in order."""
from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from grasplib._threads import in_threads, one_blas_thread
from grasplib.params import Params

SCAN = "006_mustard_bottle"  # candidates with Q > 0, Q = 0 and failing checks on the paper17 library
MASS = 0.603  # kg (objects.csv)


# ---------------------------------------------------------------- BLAS kept to one thread
def test_one_blas_thread_limits_blas_inside_and_restores_after():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import scipy.linalg  # noqa: F401  (scipy's own OpenBLAS loaded too, as in a query)

    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: BLAS cannot be given the 2 threads this test restores")

    def blas_threads():
        return {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()
                if i["user_api"] == "blas"}

    before = blas_threads()
    if not before:
        pytest.skip("no BLAS library that threadpoolctl can control is loaded")
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):  # a known state to restore
        with one_blas_thread():
            assert set(blas_threads().values()) == {1}
        assert set(blas_threads().values()) == {2}
    assert blas_threads() == before


def test_a_query_runs_with_blas_at_one_thread(indexed17, monkeypatch):
    """GraspQuery.run holds the limit while it works (seen from inside its sampling), and lifts it after."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import trimesh

    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: BLAS cannot be given the 2 threads this test restores")

    from grasplib.query import GraspQuery
    from grasplib.query import shape as shape_module

    seen = []
    real = shape_module.QueryShape.from_mesh.__func__

    def spy(cls, *args, **kwargs):
        seen.append({i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"})
        return real(cls, *args, **kwargs)

    monkeypatch.setattr(shape_module.QueryShape, "from_mesh", classmethod(spy))
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        GraspQuery(indexed17, top=1).run(trimesh.creation.cylinder(radius=0.03, height=0.12), seed=0)
        after = {i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"}
    if not seen or not seen[0]:
        pytest.skip("no BLAS library that threadpoolctl can control is loaded")
    assert seen == [{1}] and after == {2}


# ---------------------------------------------------------------- the loop helper
def test_in_threads_keeps_item_order_and_uses_the_threads():
    names = {}
    barrier = threading.Barrier(2, timeout=10)

    def fn(i):
        if i < 2:  # the first two items meet: they run at once, in two threads
            barrier.wait()
        names[i] = threading.current_thread().name
        return i * i

    assert in_threads(fn, 7, 2, "grasplib-test") == [i * i for i in range(7)]
    assert names[0] != names[1]
    assert all(n.startswith("grasplib-test") for n in names.values())


def test_in_threads_one_worker_runs_in_the_caller_and_raises_the_first_error():
    caller = threading.current_thread().name
    assert in_threads(lambda i: threading.current_thread().name, 3, 1) == [caller] * 3
    assert in_threads(lambda i: i, 0, 4) == []

    def bad(i):
        if i == 3:
            raise ValueError("item 3")
        return i

    with pytest.raises(ValueError, match="item 3"):
        in_threads(bad, 6, 2)


# ---------------------------------------------------------------- a real scan, serial against threaded
@pytest.fixture(scope="module")
def scan_runs(indexed17, ycb_dir):
    """The same query run with one worker and with two (a fresh GraspQuery each: nothing cached between)."""
    from grasplib.mesh import load_mesh
    from grasplib.query import GraspQuery

    path = ycb_dir / SCAN / "textured.obj"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    mesh = load_mesh(path, "m")[0]
    out = {"mesh": mesh}
    for w in (1, 2):
        out[w] = GraspQuery(indexed17, Params(workers=w), top=5).run(mesh, seed=0, mass=MASS)
    return out


def _every(res):
    return list(res.candidates) + list(res.dropped)


def test_threaded_query_gives_the_serial_candidates_in_values(scan_runs):
    serial, threaded = scan_runs[1], scan_runs[2]
    a, b = _every(serial), _every(threaded)
    assert len(a) >= 4 and len(a) == len(b)  # several candidates: the pools had work to share
    assert any(c.dropped_at == "check" for c in a) and serial.candidates  # both verdicts occur
    for c1, c2 in zip(a, b):
        assert (c1.grasp_id, c1.rank, c1.dropped_at, c1.failed_check) == (c2.grasp_id, c2.rank, c2.dropped_at,
                                                                            c2.failed_check)
        np.testing.assert_array_equal(c1.wrist_pose, c2.wrist_pose)
        np.testing.assert_array_equal(c1.joint_angles, c2.joint_angles)
        np.testing.assert_array_equal(c1.alphas, c2.alphas)
        np.testing.assert_array_equal(c1.contact_points, c2.contact_points)
        assert c1.contact_sites == c2.contact_sites
        assert c1.Q == c2.Q or (np.isnan(c1.Q) and np.isnan(c2.Q))
        assert c1.max_penetration == c2.max_penetration
        assert c1.check == c2.check  # every measured value of the final check (epsilon included)


def test_refinement_searching_alone_in_threads_changes_no_value(scan_runs, indexed17, monkeypatch):
    """params.refine_threads_above: the refinement (one part, nothing else searching the shape) runs its field
    searches of >= that many points in every worker; the candidates are those of searches in one thread."""
    from grasplib.query import GraspQuery
    from grasplib.query import shape as shape_module

    entered = []
    real = shape_module.QueryShape.searching_alone

    def spy(self, above):
        entered.append(above)
        return real(self, above)

    monkeypatch.setattr(shape_module.QueryShape, "searching_alone", spy)
    never = GraspQuery(indexed17, Params(workers=2, refine_threads_above=10**9), top=5).run(
        scan_runs["mesh"], seed=0, mass=MASS)
    assert entered and set(entered) == {10**9}
    entered.clear()
    always = GraspQuery(indexed17, Params(workers=2, refine_threads_above=1), top=5).run(
        scan_runs["mesh"], seed=0, mass=MASS)
    assert entered and set(entered) == {1}
    for c1, c2 in zip(_every(never), _every(always), strict=True):
        np.testing.assert_array_equal(c1.wrist_pose, c2.wrist_pose)
        np.testing.assert_array_equal(c1.joint_angles, c2.joint_angles)
        assert c1.check == c2.check and (c1.Q == c2.Q or (np.isnan(c1.Q) and np.isnan(c2.Q)))


def test_searching_alone_lowers_the_threshold_inside_and_restores_it():
    from grasplib.query.shape import QueryShape

    z = np.zeros((2, 3))
    shape = QueryShape(points=z, normals=z + [0, 0, 1], features=np.zeros((1, 3)), pairs=np.zeros((1, 2), int),
                       threads_above=50_000, workers=2)
    assert shape.threads(5_000) == 1
    with shape.searching_alone(1_000):
        assert shape.threads(5_000) == 2 and shape.threads(999) == 1
    assert shape.threads(5_000) == 1 and shape.threads_above == 50_000
    with shape.searching_alone(None):
        assert shape.threads_above == 50_000
    with pytest.raises(RuntimeError), shape.searching_alone(10):
        raise RuntimeError("restored even so")
    assert shape.threads_above == 50_000


@pytest.mark.slow
def test_refine_in_parts_moves_the_answers_by_round_off_at_most(scan_runs, indexed17):
    """params.refine_parts = 2: each half of a batch refined and settled by itself, in two threads. The IK's
    normal equations then sum over the sites the half's candidates target: the same candidates, with joint
    angles and wrists equal to ~1e-16, not necessarily to the bit (hence an opt-in, default 1)."""
    from grasplib.query import GraspQuery

    parts = GraspQuery(indexed17, Params(workers=2, refine_parts=2), top=5).run(scan_runs["mesh"], seed=0,
                                                                                mass=MASS)
    a, b = _every(scan_runs[1]), _every(parts)
    assert [(c.grasp_id, c.dropped_at, c.failed_check) for c in a] == [(c.grasp_id, c.dropped_at, c.failed_check)
                                                                         for c in b]
    for c1, c2 in zip(a, b):
        np.testing.assert_allclose(c1.wrist_pose, c2.wrist_pose, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c1.joint_angles, c2.joint_angles, rtol=0, atol=1e-9)
        assert c1.Q == pytest.approx(c2.Q, rel=1e-9, abs=1e-12, nan_ok=True)
        assert c1.finger_state == c2.finger_state and c1.ik_iterations == c2.ik_iterations


def test_check_and_score_in_threads_equal_one_thread(scan_runs, hand):
    """check_grasps and score_candidates on the query's refined candidates, 1 against 3 threads."""
    from grasplib.evaluate import check_grasps
    from grasplib.query.score import score_candidates

    res = scan_runs[1]
    cands = _every(res)
    Q = np.stack([c.joint_angles for c in cands])
    W = np.stack([c.wrist_pose for c in cands])
    shape = res.shape
    P = Params()
    one = check_grasps(hand, Q, W, shape.surface, P)
    three = check_grasps(hand, Q, W, shape.surface, P, workers=3)
    assert len(one) == len(three) == len(cands)
    assert len({ch.failed for ch in one}) >= 2  # not all alike: an order mix-up would show
    for x, y in zip(one, three):
        assert x.to_dict() == y.to_dict()  # every scalar verdict and measurement (NaN angles as None)
        np.testing.assert_array_equal(x.contact_points, y.contact_points)
        np.testing.assert_array_equal(x.contact_patch, y.contact_patch)
        np.testing.assert_array_equal(x.contact_segments, y.contact_segments)
    from grasplib.mesh import centre_of_mass
    from grasplib.tasks import builtin_task

    task = builtin_task("hold", mass=MASS, params=P)
    com = centre_of_mass(shape.mesh)
    s1 = score_candidates(hand, Q, W, shape, task, P, com, depth=True)
    s3 = score_candidates(hand, Q, W, shape, task, P, com, depth=True, workers=3)
    assert len(s1) == len(s3) == len(cands) and len({round(s.Q, 9) for s in s1}) >= 2
    for x, y in zip(s1, s3):
        assert x.Q == y.Q or (np.isnan(x.Q) and np.isnan(y.Q))
        np.testing.assert_array_equal(x.alphas, y.alphas)
        np.testing.assert_array_equal(x.sites, y.sites)
        np.testing.assert_array_equal(x.points, y.points)
        assert x.max_penetration == y.max_penetration and x.binding == y.binding and x.notes == y.notes

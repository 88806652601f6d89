"""Crash safety: a writer SIGKILLed anywhere in a commit leaves exactly the old or the new commit.

A forked child runs a commit (new records, a deletion, an index replacement; then, separately, a
compaction) and is killed either at the N-th named step of the commit (``store._fault_hook``: before,
during and after the segment, index and manifest writes and the clean-up), for every N, or after a random
delay. After each kill the library must open, validate, and hold one of the two states; the next writer
must then clean up every file the dead one left.
"""
from __future__ import annotations

import multiprocessing as mp
import shutil
import signal
import time

import numpy as np
import pytest
from test_library_helpers import crash_child, kill_if_alive, make_grasp, make_hand, make_object

from grasplib.library import Library, validate_library
from grasplib.library import writer as store

CTX = mp.get_context("fork")


def _state(path):
    """Everything a reader can see, as a comparable value."""
    lib = Library.open(path)
    with lib.snapshot() as s:
        grasps = s.grasps
        sig = (s.id, tuple(s.grasp_ids), tuple(s.object_ids), tuple(sorted(s.tombstones)),
               tuple(sorted(s.index_names)))
        art = s.index("main")
        idx = None if art is None else (repr(sorted(art.meta.items())), art.arrays["x"].tobytes())
        # every record reads back whole
        assert all(len(g.contact_sites) >= 3 for g in grasps.values())
        assert all(len(o.faces) for o in s.objects.values())
    return sig + (idx,)


def _unreferenced(path):
    m = Library.open(path).snapshot().manifest
    live = {s["file"] for s in m["segments"]} | {e["file"] for e in m["indices"].values()}
    files = {str(p.relative_to(path)) for p in path.rglob("*") if p.is_file()}
    return files - live - {"manifest.json", "lock"}


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    rng = np.random.default_rng(7)
    base = tmp_path_factory.mktemp("crash") / "base"
    lib = Library.create(base)
    with lib.writer() as w:
        hid, _ = w.add_hand(make_hand())
        oid, _ = w.add_object(make_object(rng, n_faces=200))
        old = [make_grasp(rng, hid, oid) for _ in range(40)]
        for g in old:
            w.add_grasp(g)
        w.put_index("main", {"x": np.arange(10)}, {"v": 1})
    with lib.writer() as w:  # a second segment, so compaction has something to merge
        for _ in range(20):
            w.add_grasp(make_grasp(rng, hid, oid))
    new_obj = make_object(rng, n_faces=1500, name="big")
    new = [make_grasp(rng, hid, oid, m=8) for _ in range(80)]

    def workload(path):
        with Library.open(path).writer() as w:
            o2, _ = w.add_object(new_obj)
            for g in new:
                w.add_grasp(g)
            w.delete_grasp(old[0].id)
            w.delete_grasp(old[1].id)
            w.put_index("main", {"x": np.arange(10) * 2}, {"v": 2})
            _started.set()

    def compaction(path):
        _started.set()
        Library.open(path).compact()

    return base, workload, compaction


_started = CTX.Event()


def _reference(base, fn, tmp):
    """Run fn uninterrupted on a copy: (state before, state after, checkpoint names)."""
    path = tmp / "ref"
    shutil.copytree(base, path)
    before = _state(path)
    names, times = [], []

    def hook(name):
        names.append(name)
        times.append(time.monotonic())
    store._fault_hook = hook
    try:
        fn(path)
    finally:
        store._fault_hook = None
    return before, _state(path), names, times[-1] - times[0]


def _trial(base, fn, path, kill_at=None, delay=None):
    shutil.copytree(base, path)
    _started.clear()
    p = CTX.Process(target=crash_child, args=(fn, (path,), kill_at))
    p.start()
    if delay is not None:
        _started.wait(10)
        p.join(delay)
        kill_if_alive(p)
    p.join(20)
    return p.exitcode


@pytest.mark.parametrize("which", ["commit", "compact"])
def test_kill_anywhere_leaves_old_or_new_commit(scenario, tmp_path, which):
    base, workload, compaction = scenario
    fn = workload if which == "commit" else compaction
    before, after, names, duration = _reference(base, fn, tmp_path)
    assert before != after or which == "compact"
    # named points: before the segment, after it is written and published, the index, each step of the
    # manifest replacement, the deletion of replaced files, and the end
    for required in ("commit:start", "segment:written", "segment:published", "manifest:tmp-written",
                     "manifest:replaced", "manifest:published", "cleanup:deleted", "commit:done"):
        assert required in names
    outcomes = []
    points = [(n, None) for n in range(1, len(names) + 1)]
    rng = np.random.default_rng(0)
    # and kills at random times spread over the commit (landing inside the HDF5 writes, the fsyncs...)
    points += [(None, float(d)) for d in rng.uniform(0.0, 1.5 * duration, 6 if which == "commit" else 3)]
    for k, (kill_at, delay) in enumerate(points):
        path = tmp_path / f"t{k}"
        code = _trial(base, fn, path, kill_at, delay)
        assert code in (0, -signal.SIGKILL)
        assert validate_library(path) == [], (kill_at, delay)
        got = _state(path)
        assert got in (before, after), (kill_at, delay, names[kill_at - 1] if kill_at else "")
        outcomes.append(got == after)
        with Library.open(path).writer():  # the next writer removes the dead one's leftovers
            pass
        assert _unreferenced(path) == set()
        assert _state(path) == got
        shutil.rmtree(path)
    # killed before the manifest was replaced -> old; after -> new
    replaced = names.index("manifest:replaced") + 1
    for (kill_at, _), new in zip(points, outcomes):
        if kill_at is not None and before != after:
            assert new == (kill_at >= replaced), (kill_at, names[kill_at - 1])
    assert len(points) >= 10


def _steps(path):
    for i in range(5):
        store._checkpoint(f"step{i}")
        (path / f"s{i}").write_text("")


@pytest.mark.parametrize("kill_at, exitcode, done", [(3, -signal.SIGKILL, 2), (None, 0, 5)])
def test_crash_child_dies_at_the_named_step(tmp_path, kill_at, exitcode, done):
    """The shared child (test_library_helpers.crash_child) really is killed at the N-th writer step: else every
    trial above would only see finished commits."""
    p = CTX.Process(target=crash_child, args=(_steps, (tmp_path,), kill_at))
    p.start()
    p.join(20)
    assert p.exitcode == exitcode
    assert sorted(f.name for f in tmp_path.iterdir()) == [f"s{i}" for i in range(done)]

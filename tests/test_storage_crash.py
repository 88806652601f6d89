"""Issue 16: SIGKILL anywhere in every writing command leaves 0 corrupt, 0 lost, 0 stuck libraries.

Each trial copies a prepared library, runs one real ``grasplib`` command in a forked child and kills it
either at the N-th named step of the commit (``writer._fault_hook``) or after a random delay spread over
the command's run time. After every kill: the library validates, shows exactly the state before or the
state after the command, the next writer opens (no stuck lock) and removes every leftover file, and the
command run again succeeds. ``init`` is held to the same: either no library or a complete one, and
``init`` again works. The default run does a few trials per command; ``-m slow`` does 100 per command.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from test_ingest_bad import BAD, _generate
from test_library_helpers import crash_child, kill_if_alive

from grasplib.cli import main
from grasplib.errors import LibraryError
from grasplib.library import Library, validate_library
from grasplib.library import writer as store
from grasplib.library.manifest import read_manifest

# forkserver, not fork: a test process that already ran an index build has started OpenMP (FAISS), and a
# fork of it dies with SIGTERM ("fork() called from a process already using GNU OpenMP"). The fork server
# is a fresh process with the heavy modules preloaded, so each trial still starts in milliseconds.
CTX = mp.get_context("forkserver")
CTX.set_forkserver_preload(["grasplib.cli", "grasplib.library", "index", "ingest", "test_storage_crash",
                           "test_library_helpers"])


def _run(argv, kill_at=None, delay=None) -> tuple[int | None, float]:
    t0 = time.monotonic()
    p = CTX.Process(target=crash_child, args=(main, (argv,), kill_at, True))
    p.start()
    if delay is not None:
        p.join(delay)
        kill_if_alive(p)
    p.join(60)
    assert not p.is_alive(), "command hung"
    return p.exitcode, time.monotonic() - t0


def _state(path: Path):
    """Everything a reader sees (None: no library)."""
    if not (path / "manifest.json").exists():
        return None
    m = read_manifest(path, allow_older=True)
    if m.schema_version < 2:
        return ("v1", (path / "manifest.json").read_bytes())
    with Library.open(path).snapshot() as s:
        idx = tuple((n, s.index(n).meta.get("snapshot_id")) for n in s.index_names)
        return (s.id, tuple(s.grasp_ids), tuple(s.object_ids), tuple(sorted(s.tombstones)), idx)


def _leftovers(path: Path) -> set:
    live = set(read_manifest(path, allow_older=True).files()) | {"manifest.json", "lock"}
    return {str(p.relative_to(path)) for p in path.rglob("*") if p.is_file()} - live


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory):
    """command -> (prepared library, argv with {LIB}); the command changes the library when uninterrupted."""
    import index

    root = tmp_path_factory.mktemp("crash")
    data = root / "data"
    shutil.copytree(BAD, data)
    _generate(data)
    out = {}
    empty = root / "empty"
    Library.create(empty)
    out["ingest"] = (empty, ["ingest", str(data / "m_good.toml"), "--library", "{LIB}", "--no-progress"])
    one = root / "one"
    assert main(["ingest", str(data / "m_good.toml"), "--library", str(one), "--no-progress"]) == 0
    out["index build"] = (one, ["index", "build", "--library", "{LIB}", "--no-progress"])
    two = root / "two"
    shutil.copytree(one, two)
    index.build(Library.open(two), progress=False)
    with Library.open(two).writer() as w:  # a tombstone and a second segment for compaction to purge
        snap = w.snapshot
        rec = snap.grasps[snap.grasp_ids[0]]
        w.delete_grasp(snap.grasp_ids[0])
    with Library.open(two).writer() as w:
        w.add_grasp(rec)
        w.delete_grasp(rec.id)
    out["compact"] = (two, ["compact", "--library", "{LIB}"])
    v1 = root / "v1"
    shutil.copytree(one, v1)
    d = json.loads((v1 / "manifest.json").read_text())
    for e in d["segments"] + list(d["indices"].values()):
        del e["sha256"], e["bytes"]
    d["schema_version"] = 1
    (v1 / "manifest.json").write_text(json.dumps(d))
    out["migrate"] = (v1, ["migrate", "--library", "{LIB}"])
    broken = root / "broken"
    shutil.copytree(one, broken)
    d = json.loads((broken / "manifest.json").read_text())
    d["next_segment"] = 1
    (broken / "manifest.json").write_text(json.dumps(d))
    (broken / "segments" / ".tmp-seg-000007.h5-99").write_bytes(b"debris")
    out["repair"] = (broken, ["repair", "--library", "{LIB}"])
    out["init"] = (None, ["init", "--library", "{LIB}"])
    return out


def _trials(scenarios, command, tmp_path, n_trials, seed):
    base, argv0 = scenarios[command]
    ref = tmp_path / "ref"
    if base is not None:
        shutil.copytree(base, ref)
    argv = [a.replace("{LIB}", str(ref)) for a in argv0]
    before = None if base is None or command == "repair" else _state(ref)
    before_bytes = None if base is None else (ref / "manifest.json").read_bytes()
    names = []
    store._fault_hook = names.append
    try:
        t0 = time.monotonic()
        assert main(argv) == 0
        duration = time.monotonic() - t0
    finally:
        store._fault_hook = None
    after = _state(ref)
    assert after != before
    # the random kills spread over a child's whole run (fork-server start-up included), measured so
    timing = tmp_path / "timing"
    if base is not None:
        shutil.copytree(base, timing)
    code, duration = _run([a.replace("{LIB}", str(timing)) for a in argv0])
    assert code == 0
    rng = np.random.default_rng(seed)
    points = [(k, None) for k in range(1, len(names) + 1)][: max(1, n_trials // 2)]
    points += [(None, float(x)) for x in rng.uniform(0, 1.1 * duration, n_trials - len(points))]
    outcomes = {"old": 0, "new": 0}
    for k, (kill_at, delay) in enumerate(points):
        path = tmp_path / f"t{k}"
        if base is not None:
            shutil.copytree(base, path)
        argv = [a.replace("{LIB}", str(path)) for a in argv0]
        code, _ = _run(argv, kill_at, delay)
        assert code in (0, -signal.SIGKILL), (command, kill_at, delay, code)
        where = (command, kill_at, names[kill_at - 1] if kill_at else delay)
        try:
            got = _state(path)
        except LibraryError:  # repair's input: a manifest with a bad counter
            got = "malformed"
        if command == "init":
            assert got in (None, after), where
            assert main(["init", "--library", str(path)]) in (0, 5)
            assert validate_library(path) == [] and _state(path) == after
        elif command == "repair" and got != after:
            # killed before repair's manifest commit: the manifest is the old one, byte for byte
            assert (path / "manifest.json").read_bytes() == before_bytes, where
        else:
            assert got in (before, after), where
        if got == after:
            outcomes["new"] += 1
        else:
            outcomes["old"] += 1
        # not stuck: the command runs again to completion and leaves nothing behind
        if command != "init":
            assert main(argv) == 0, where
            assert validate_library(path) == [], where
            assert _state(path) == after, where
            with Library.open(path).writer():
                pass
            assert _leftovers(path) == set(), where
        shutil.rmtree(path, ignore_errors=True)
    if command == "init":
        from grasplib.library.store import remove_dead_init_dirs

        remove_dead_init_dirs(tmp_path / "t0")
        assert not [p for p in tmp_path.iterdir() if ".tmp-init-" in p.name]
    return len(points), outcomes


COMMANDS = ["init", "ingest", "index build", "compact", "migrate", "repair"]


@pytest.mark.parametrize("command", COMMANDS)
def test_sigkill_in_every_writing_command(scenarios, command, tmp_path):
    n, outcomes = _trials(scenarios, command, tmp_path, 3, seed=COMMANDS.index(command))
    assert n == 3


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_sigkill_in_every_writing_command_100(scenarios, command, tmp_path):
    n, outcomes = _trials(scenarios, command, tmp_path, 100, seed=100 + COMMANDS.index(command))
    assert n == 100
    print(command, outcomes)


# ------------------------------------------------------------------------------------------- captures

def _write_capture(kind, path, value):
    from ingest.capture import write_capture_csv, write_capture_json

    dofs = [f"j{i}" for i in range(21)]
    q = np.full((50, 21), float(value))  # 50 frames: a file of several kB
    wrist = np.broadcast_to(np.eye(4), (50, 4, 4))
    if kind == "csv":
        return write_capture_csv(path, np.degrees(q), dofs, wrist)
    return write_capture_json(path, q, dofs, wrist, angle_units="rad")


def _killed_capture_write(kind, path):
    """Child: write a capture over ``path`` and SIGKILL itself while the new bytes are half on disk (at the
    fsync, after a partial write), as a crash or a power cut would."""
    orig = os.fsync

    def die(fd):
        os.kill(os.getpid(), signal.SIGKILL)
        orig(fd)
    os.fsync = die
    _write_capture(kind, path, 2.0)
    os._exit(0)


@pytest.mark.parametrize("kind", ["csv", "json"])
def test_killed_capture_write_leaves_the_old_file(tmp_path, kind):
    """ingest.capture's writers (CSV, and the JSON one it re-exports) write a temporary file in the same folder,
    fsync it and rename it over the old one (grasplib.library.manifest.atomic_write): SIGKILLed mid-write, the
    old capture is intact, byte for byte, and still reads back."""
    from ingest.capture import read_capture_csv, read_capture_json

    path = tmp_path / f"grasp.{kind}"
    _write_capture(kind, path, 1.0)
    old = path.read_bytes()
    p = CTX.Process(target=_killed_capture_write, args=(kind, path))
    p.start()
    p.join(60)
    assert p.exitcode == -signal.SIGKILL
    assert path.read_bytes() == old
    cap = (read_capture_csv if kind == "csv" else read_capture_json)(path)
    assert cap.n_frames == 50
    assert [f.name for f in tmp_path.iterdir() if f.name.startswith(".tmp-")]  # the dead write's temporary file
    _write_capture(kind, path, 2.0)  # the next write replaces the file whole
    assert path.read_bytes() != old


@pytest.mark.parametrize("kind", ["csv", "json"])
@pytest.mark.parametrize("fault", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_failed_capture_write_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch, kind, fault):
    from grasplib.errors import CaptureError

    path = tmp_path / f"grasp.{kind}"
    _write_capture(kind, path, 1.0)
    old = path.read_bytes()

    def fail(fd):
        raise fault
    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(CaptureError if isinstance(fault, OSError) else KeyboardInterrupt) as e:
        _write_capture(kind, path, 2.0)
    if isinstance(fault, OSError):
        assert e.value.path == str(path) and "No space left" in str(e.value)
    monkeypatch.undo()
    assert path.read_bytes() == old
    assert sorted(f.name for f in tmp_path.iterdir()) == [path.name]

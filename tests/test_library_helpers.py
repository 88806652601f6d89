"""Record factories and the crash trials' child process, shared by the tests/test_library*.py and
tests/test_storage_crash.py files (no tests here)."""
from __future__ import annotations

import hashlib
import logging
import os
import signal
from pathlib import Path

import numpy as np

from grasplib.library.synthetic import N_DOF, N_SITES, make_grasp, make_hand, make_object, random_rotation
from grasplib.records import GraspRecord

__all__ = ["N_DOF", "N_SITES", "make_grasp", "make_hand", "make_object", "random_rotation",
           "tree_hash", "assert_grasps_equal", "crash_child", "kill_if_alive"]


def crash_child(target, args=(), kill_at: int | None = None, quiet: bool = False) -> None:
    """The body of a crash trial's child process: ``target(*args)``, SIGKILLed at a named step.

    Run it as a ``multiprocessing`` process target (fork or forkserver). With ``kill_at = N`` the process
    kills itself with SIGKILL at the N-th step the library writer names (``grasplib.library.writer``'s
    ``_fault_hook``, called at every ``_checkpoint``), so no ``finally`` or ``atexit`` runs, as in a real
    crash; ``None`` lets it run (a parent may still kill it after a delay). ``quiet`` silences logging and
    file descriptors 1 and 2 (a CLI command's output). The process exits with ``target``'s return value when
    that is an int (a CLI exit code), else 0, through ``os._exit``.
    """
    from grasplib.library import writer

    if kill_at is not None:
        seen = [0]

        def hook(name):
            seen[0] += 1
            if seen[0] == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
        writer._fault_hook = hook
    if quiet:
        logging.disable(logging.CRITICAL)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
    rc = target(*args)
    os._exit(rc if isinstance(rc, int) and not isinstance(rc, bool) else 0)


def kill_if_alive(process) -> None:
    """SIGKILL a crash trial's process (a ``multiprocessing.Process``) unless it has already ended.

    The trial may finish between ``is_alive()`` and the kill, and a fork server's child is reaped by the
    server, not by us, so its pid can be gone by then (``ProcessLookupError``): that trial simply ran to
    its end, which the caller's exit-code check accepts.
    """
    if process.is_alive():
        try:
            os.kill(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def tree_hash(root: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under root."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


def assert_grasps_equal(a: GraspRecord, b: GraspRecord) -> None:
    assert a.hand_id == b.hand_id and a.object_id == b.object_id and a.region == b.region
    for f in ("joint_angles", "wrist_pose", "contact_sites", "contact_points", "contact_normals", "triangle"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and np.array_equal(x, y), f
    assert a.provenance.to_dict() == b.provenance.to_dict()

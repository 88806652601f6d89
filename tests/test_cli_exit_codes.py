"""The CLI's error contract (docs/architecture.md "Exit codes"): one line, a documented code, no traceback."""
from __future__ import annotations

import errno

import pytest

import grasplib
from grasplib.cli import info_cmd, main
from grasplib.errors import (
    EXIT_DATA,
    EXIT_INTERNAL,
    EXIT_LOCKED,
    EXIT_STALE,
    EXIT_SYSTEM,
    EXIT_USAGE,
    LibraryLockedError,
    StaleIndexError,
    UsageError,
)


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        from grasplib.cli import build_parser

        build_parser().parse_args(["--version"])
    assert e.value.code == 0
    assert main(["--version"]) == 0
    assert grasplib.__version__ in capsys.readouterr().out


def test_verbose_anywhere(tmp_path, capsys):
    lib = str(tmp_path / "lib")
    assert main(["init", "--library", lib]) == 0
    assert main(["info", "--library", lib, "-v"]) == 0
    assert main(["-vv", "info", "--library", lib]) == 0
    assert main(["info", "-v", "--library", lib, "--json"]) == 0


@pytest.mark.parametrize("exc, code, words", [
    (ValueError("boom"), EXIT_INTERNAL, "internal error: ValueError: boom"),
    (RecursionError("deep"), EXIT_DATA, "nested too deeply"),
    (OSError(errno.ENOSPC, "No space left on device", "/x/y"), EXIT_SYSTEM, "/x/y: No space left"),
    (MemoryError(), EXIT_SYSTEM, "out of memory"),
    (LibraryLockedError("locked by pid 7", path="L"), EXIT_LOCKED, "locked by pid 7"),
    (StaleIndexError("index is stale", path="L"), EXIT_STALE, "stale"),
    (UsageError("--views must be a list"), EXIT_USAGE, "--views"),
    (grasplib.errors.MeshError("bad\nmesh", path="m.obj"), EXIT_DATA, "m.obj: bad mesh"),
])
def test_every_exception_is_one_line_with_its_code(monkeypatch, capsys, exc, code, words):
    def run(args):
        raise exc
    monkeypatch.setattr(info_cmd, "run_info", run)
    assert main(["info", "--library", "x"]) == code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in err, err


def test_codes_are_distinct():
    codes = [EXIT_USAGE, EXIT_LOCKED, EXIT_STALE, EXIT_DATA, EXIT_SYSTEM, EXIT_INTERNAL]
    assert len(set(codes)) == len(codes) and 0 not in codes and 1 not in codes

"""The ``grasplib`` command line: one sub-command per module in this package.

Each command module defines ``add_parser(subparsers)`` (cheap: no heavy imports at module level) and
``run(args) -> int``. This is the one place that composes the stages (ingest, index, query, analytics).
A :class:`~grasplib.errors.GrasplibError` becomes one line on stderr and its exit code; every other
exception too (never a traceback unless ``-vv``). Exit codes: :mod:`grasplib.errors`.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from .. import __version__
from ..errors import EXIT_DATA, EXIT_INTERNAL, EXIT_SYSTEM, EXIT_USAGE, GrasplibError

#: Command modules, in the order ``grasplib --help`` lists them (the flow: ingest -> index -> query).
COMMANDS = (
    "demo_cmd",
    "info_cmd",
    "ingest_cmd",
    "author_cmd",
    "index_cmd",
    "query_cmd",
    "evaluate_cmd",
    "analytics_cmd",
    "hand_cmd",
    "export_cmd",
)


#: Global flags accepted anywhere on the command line (before a ``--``), e.g. ``grasplib query x.obj -v``.
VERBOSE_FLAGS = {"-v": 1, "-vv": 2, "-vvv": 3, "--verbose": 1}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (exit code 2) naming the command and its --help."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="grasplib",
        description="Libraries of human grasps: ingest, index, query, analytics.",
        epilog="Exit codes: 0 ok, 1 a check said no (validate, index status), 2 usage, 3 library locked, "
               "4 index stale, 5 input or library refused, 6 system (disk full, permission), 70 internal "
               "error. -v/-vv may appear anywhere on the line.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--version", action="version", version=f"grasplib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:  # a command still being written; never in a release
            if e.name != f"{__name__}.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def _split_verbose(argv: list[str]) -> tuple[list[str], int]:
    """Take the global -v flags out of ``argv`` wherever they are (up to a ``--``)."""
    out, n, literal = [], 0, False
    for tok in argv:
        if not literal and tok in VERBOSE_FLAGS:
            n += VERBOSE_FLAGS[tok]
            continue
        literal = literal or tok == "--"
        out.append(tok)
    return out, n


#: Commands whose process ends without the interpreter's teardown when they are the process's entry point
#: (``main()`` without ``argv``: the console script, ``python -m grasplib``): they only read the library, and
#: every file they write is closed when they return, so freeing every module and array one by one (~0.2-0.4 s
#: of CPU after a query) does nothing but delay the shell prompt. Not after ``query --rebuild-index``, which
#: wrote the library: that process ends the ordinary way.
FAST_EXIT_COMMANDS = frozenset({"query"})


def _fast_exit(code: int) -> None:
    """Flush what the process wrote and end it now (``os._exit``: no atexit handlers, no module teardown)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say to it
            pass
    logging.shutdown()
    os._exit(code)


def main(argv: list[str] | None = None) -> int:
    entry = argv is None  # the process's entry point (console script, python -m grasplib)
    if entry:  # a process of our own: SciPy imported without its docstring rewriting (cli/_startup.py)
        from ._startup import skip_scipy_doc_notes

        skip_scipy_doc_notes()
    argv, verbose = _split_verbose(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors: argparse already printed its line
        return int(e.code or 0) if isinstance(e.code, int) else EXIT_USAGE
    args.verbose += verbose
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "run", None):
        parser.print_help()
        return 0 if args.command is None else EXIT_USAGE
    name = f"grasplib {args.command}"
    try:
        code = int(args.run(args) or 0)
        if entry and args.command in FAST_EXIT_COMMANDS and not getattr(args, "rebuild_index", False):
            _fast_exit(code)
        return code
    except SystemExit as e:  # a command's own parser.error(): already one line
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    except GrasplibError as e:
        print(f"{name}: error: {_one_line(str(e))}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        # writers commit only on a clean exit, so an abort never leaves a half-written library
        print(f"{name}: interrupted (nothing was committed by the interrupted step)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `grasplib ... | head`: the reader left; not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keep interpreter shutdown from flushing again
        except OSError:
            pass
        return 0
    except OSError as e:
        # a path the user gave (an --out that is a file, a read-only folder, a full disk): one line, no
        # traceback; -vv keeps the traceback for debugging
        if args.verbose >= 2:
            raise
        where = f"{e.filename}: " if e.filename else ""
        print(f"{name}: error: {where}{_one_line(e.strerror or str(e))}", file=sys.stderr)
        return EXIT_SYSTEM
    except MemoryError:
        print(f"{name}: error: out of memory (an input too large for this machine?)", file=sys.stderr)
        return EXIT_SYSTEM
    except RecursionError:
        # every reader bounds nesting depth (grasplib.inputs); reaching this is a missed bound, but it is
        # still the input's fault
        if args.verbose >= 2:
            raise
        print(f"{name}: error: input nested too deeply to process", file=sys.stderr)
        return EXIT_DATA
    except Exception as e:  # noqa: BLE001 - the last line of defence: a bug, reported in one line
        if args.verbose >= 2:
            raise
        print(f"{name}: internal error: {type(e).__name__}: {_one_line(str(e))} (a bug in grasplib; "
              f"run again with -vv for the traceback and report it)", file=sys.stderr)
        return EXIT_INTERNAL


def _one_line(text: str, limit: int = 2000) -> str:
    """Messages can quote user text (a name with a newline): keep the error on one line, bounded."""
    text = " ".join(text.split("\n"))
    text = text.replace("\r", " ")
    return text if len(text) <= limit else text[:limit] + "..."


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

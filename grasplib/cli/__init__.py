"""The ``grasplib`` command line: one sub-command per module in this package.

Each command module defines ``add_parser(subparsers)`` (cheap: no heavy imports at module level) and
``run(args) -> int``. This is the one place that composes the stages (ingest, index, query, analytics).
A :class:`~grasplib.errors.GrasplibError` becomes one line on stderr and its exit code.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from ..errors import GrasplibError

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
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="grasplib",
        description="Libraries of human grasps: ingest, index, query, analytics.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "run", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.run(args) or 0)
    except GrasplibError as e:
        print(f"grasplib {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        # writers commit only on a clean exit, so an abort never leaves a half-written library
        print(f"grasplib {args.command}: interrupted (nothing was committed by the interrupted step)",
              file=sys.stderr)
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
        print(f"grasplib {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

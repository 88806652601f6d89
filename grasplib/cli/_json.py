"""``--json``: one JSON document on stdout for every command that reports.

With ``--json`` a command prints exactly one JSON document (an object) on stdout and nothing else there:
progress bars and warnings go to stderr, as always. The document is strict JSON (RFC 8259): numpy values
become numbers or lists, and non-finite floats (NaN, an unbounded Q) become ``null``, so any JSON reader
takes it (``json.dumps`` alone would write ``NaN``, which is not JSON).
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path


def add_json_argument(parser, what: str = "the report") -> None:
    """Add ``--json`` to an argparse (sub)parser."""
    parser.add_argument("--json", action="store_true",
                        help=f"print {what} as one JSON document on stdout (non-finite numbers: null)")


def jsonable(x):
    """``x`` with numpy values, paths and tuples made JSON types and non-finite floats made None."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, str):
        return x
    return str(x)


def print_json(doc: dict, file=None) -> None:
    """Print ``doc`` as one strict JSON document (sorted keys) and a newline."""
    print(json.dumps(jsonable(doc), sort_keys=True, allow_nan=False), file=file or sys.stdout)

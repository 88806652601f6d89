"""argparse ``type=`` validators shared by the commands: a bad value is a usage error (exit code 2, one
line naming the option), never an exception later in the run.

>>> p.add_argument("--top", type=positive_int)               # doctest: +SKIP
"""
from __future__ import annotations

import argparse
import math

#: Largest accepted seed: numpy's generators take any non-negative int; this keeps seeds printable and
#: storable as int64.
MAX_SEED = 2**63 - 1
#: Longest number literal accepted on the command line (a 5000-digit "integer" is a mistake, not a value).
MAX_DIGITS = 40


def _text(s: str) -> str:
    s = s.strip()
    if len(s) > MAX_DIGITS:
        raise argparse.ArgumentTypeError(f"{s[:20]}... is not a plausible number ({len(s)} characters)")
    return s


def _int(s: str) -> int:
    s = _text(s)
    try:
        return int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None


def positive_int(s: str) -> int:
    """An integer >= 1 (``--top 0`` or ``-1`` are refused)."""
    v = _int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def non_negative_int(s: str) -> int:
    """An integer >= 0."""
    v = _int(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def seed(s: str) -> int:
    """A random seed: an integer in [0, 2**63 - 1]."""
    v = non_negative_int(s)
    if v > MAX_SEED:
        raise argparse.ArgumentTypeError(f"seed must be at most 2**63 - 1, got {v}")
    return v


def finite_float(s: str) -> float:
    """A finite real number (no nan, inf)."""
    s = _text(s)
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {s}")
    return v


def finite_positive_float(s: str) -> float:
    """A finite number > 0 (a mass in kg, a length in m...)."""
    v = finite_float(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {v:g}")
    return v


def non_negative_float(s: str) -> float:
    """A finite number >= 0 (a timeout in s)."""
    v = finite_float(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v:g}")
    return v


def size_params(args, params=None):
    """``params`` (default: the defaults) with the mesh size check lifted when ``args.any_size``."""
    from grasplib.params import DEFAULT

    params = DEFAULT if params is None else params
    if getattr(args, "any_size", False):
        params = params.replace(mesh_min_size=0.0, mesh_max_size=1e12)
    return params

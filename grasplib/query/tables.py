"""CSV tables of a query's results without pandas (the query's path does not import it; issue 11 speed).

:func:`write_csv` writes rows (dicts) exactly as ``pandas.DataFrame(rows, columns=...).to_csv(path,
index=False)`` does, byte for byte, for the value types the query's tables hold (str, bool, int, float, None,
and their numpy scalars): per column, pandas' type inference decides how a value is spelled:

- a column of ints only is written as ints; ints mixed with floats or missing values become floats (``3.0``);
- floats are written in their shortest round-trip form (``repr``), ``inf`` / ``-inf`` as such;
- missing values (None, NaN, a key a row lacks) are empty fields;
- bools are ``True`` / ``False``; strings as they are, quoted only where CSV needs it.
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

_MISSING = object()


def _normal(v):
    """A value as a plain Python scalar (numpy scalars unwrapped); None and NaN as ``_MISSING``."""
    if v is None:
        return _MISSING
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and math.isnan(v):
        return _MISSING
    return v


def _column_kind(values: list) -> str:
    """``"float"`` when pandas would make the column float64 (numbers, not all ints, no bools), else ``"as is"``."""
    present = [v for v in values if v is not _MISSING]
    if not present:
        return "as is"
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in present):
        return "as is"
    if len(present) == len(values) and all(isinstance(v, int) for v in present):
        return "as is"  # int64
    return "float"


def _spell(v, kind: str) -> str:
    if v is _MISSING:
        return ""
    if kind == "float":
        return repr(float(v))
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(path: str | Path, rows: Sequence[dict], columns: Iterable[str] | None = None) -> Path:
    """Write ``rows`` as a CSV table (as pandas' ``DataFrame(rows, columns).to_csv(index=False)`` would).

    Parameters
    ----------
    path : file to write
    rows : one dict per row (column name -> value); a key a row lacks is a missing value
    columns : the columns in order (default: every key of the rows, in order of first appearance)

    Returns
    -------
    Path of the file written.
    """
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    else:
        columns = list(columns)
    cols = {c: [_normal(r.get(c, _MISSING)) for r in rows] for c in columns}
    kinds = {c: _column_kind(v) for c, v in cols.items()}
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for i in range(len(rows)):
            w.writerow([_spell(cols[c][i], kinds[c]) for c in columns])
    return path

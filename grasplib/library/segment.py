"""HDF5 segment files: write a set of column tables once, read them back column by column.

A segment is immutable once published. Its root attributes say ``format`` (``"grasplib-segment"``),
``schema_version`` and the row count of each table; every table is a group of datasets laid out as
:data:`grasplib.library.schema.TABLES` says. Ids are fixed-length ASCII byte strings, text columns
variable-length UTF-8.
"""
from __future__ import annotations

import logging
import os

import h5py
import numpy as np

from ..errors import LibraryError, SchemaError
from .columns import n_rows
from .manifest import fsync_path
from .schema import SCHEMA_VERSION, SEGMENT_FORMAT, TABLES

log = logging.getLogger(__name__)

_STR = h5py.string_dtype("utf-8")
_COLUMNS = {(kind, c.name): c for kind, cols in TABLES.items() for c in cols}
_NP_DTYPES = {c.dtype: np.dtype(c.dtype) for cols in TABLES.values() for c in cols if c.dtype not in ("id", "str")}


def _to_h5(col, a):
    if col.dtype == "id":
        a = np.asarray(a)
        return a.astype("S16") if a.size == 0 else a.astype(np.bytes_)
    if col.dtype == "str":
        return np.asarray(a, dtype=object), _STR
    return np.ascontiguousarray(a, dtype=np.dtype(col.dtype))


def write_tables(path, tables: dict[str, dict], fmt: str = SEGMENT_FORMAT) -> None:
    """Write column tables to a new HDF5 file at ``path`` (overwritten) and fsync it.

    Parameters
    ----------
    path : file to write (normally a temporary name published later by ``os.replace``)
    tables : ``{kind: {column: array}}`` for every kind of :data:`TABLES` (missing kinds are written empty)
    """
    from .columns import empty_table

    with h5py.File(path, "w") as f:
        f.attrs["format"] = fmt
        f.attrs["schema_version"] = SCHEMA_VERSION
        for kind, cols in TABLES.items():
            table = tables.get(kind) or empty_table(kind)
            g = f.create_group(kind)
            f.attrs[f"n_{kind}"] = n_rows(kind, table)
            for col in cols:
                data = _to_h5(col, table[col.name])
                if isinstance(data, tuple):
                    g.create_dataset(col.name, data=data[0], dtype=data[1])
                else:
                    g.create_dataset(col.name, data=data)
    fsync_path(path)


class SegmentFile:
    """A segment opened read-only. Columns are read whole, on request, and checked against the schema.

    Parameters
    ----------
    path : the segment file

    Raises
    ------
    LibraryError
        the file is missing, truncated, not HDF5, or not a grasplib segment of a readable schema.
    """

    def __init__(self, path):
        self.path = str(path)
        self._datasets: dict = {}
        if not os.path.isfile(self.path):
            raise FileNotFoundError(self.path)
        try:
            self._f = h5py.File(self.path, "r", locking=False)
        except OSError as e:
            raise LibraryError(f"not a readable HDF5 file (truncated or foreign): {e}", path=self.path) from None
        try:
            fmt = self._f.attrs.get("format")
            if isinstance(fmt, bytes):
                fmt = fmt.decode()
            if fmt != SEGMENT_FORMAT:
                raise LibraryError(f"not a grasplib segment (format attribute {fmt!r})", path=self.path)
            version = int(self._f.attrs.get("schema_version", -1))
            if not 0 <= version <= SCHEMA_VERSION:
                raise SchemaError(f"segment has schema version {version}, this grasplib reads "
                                   f"up to {SCHEMA_VERSION}", path=self.path)
            self.counts = {}
            for kind in TABLES:
                if kind not in self._f:
                    raise LibraryError(f"segment lacks table {kind!r}", path=self.path)
                first = TABLES[kind][0].name
                if first not in self._f[kind]:
                    raise LibraryError(f"segment table {kind!r} lacks dataset {first!r}", path=self.path)
                self.counts[kind] = int(self._f[kind][first].shape[0])
        except LibraryError:
            self._f.close()
            raise
        except (OSError, KeyError, ValueError, TypeError) as e:
            self._f.close()
            raise LibraryError(f"damaged segment: {e}", path=self.path) from None

    def close(self) -> None:
        try:
            self._f.close()
        except Exception:  # noqa: BLE001 - closing an already-closed or damaged file is harmless
            pass

    def _dataset(self, kind: str, name: str, rows: int | None):
        """The dataset of a column, its shape and dtype checked against the schema (and its row count when
        ``rows`` is given); checked once per segment (the file is immutable), then served from a cache."""
        key = (kind, name, rows)
        hit = self._datasets.get(key)
        if hit is not None:
            return hit
        col = _COLUMNS[kind, name]
        where = f"dataset /{kind}/{name}"
        try:
            ds = self._f[f"{kind}/{name}"]
        except KeyError:
            raise LibraryError(f"missing {where}", path=self.path) from None
        shape, dtype = ds.shape, ds.dtype
        if len(shape) != 1 + len(col.shape) or tuple(shape[1:]) != col.shape:
            want = f"(n, {', '.join(map(str, col.shape))})" if col.shape else "(n,)"
            raise LibraryError(f"{where} has shape {shape}, expected {want}", path=self.path)
        if rows is not None and shape[0] != rows:
            raise LibraryError(f"{where} has {shape[0]} rows, expected {rows}", path=self.path)
        if col.dtype == "id":
            if dtype.kind != "S":
                raise LibraryError(f"{where} has dtype {dtype}, expected fixed-length bytes", path=self.path)
        elif col.dtype == "str":
            if h5py.check_string_dtype(dtype) is None:
                raise LibraryError(f"{where} has dtype {dtype}, expected UTF-8 strings", path=self.path)
        elif dtype != _NP_DTYPES[col.dtype]:
            raise LibraryError(f"{where} has dtype {dtype}, expected {np.dtype(col.dtype)}", path=self.path)
        self._datasets[key] = col, ds, where
        return col, ds, where

    def _expected_rows(self, kind: str, name: str, offsets: np.ndarray | None) -> int | None:
        rows = {"record": self.counts[kind], "offsets": self.counts[kind] + 1}.get(_COLUMNS[kind, name].rows)
        if rows is None and offsets is not None:
            rows = int(offsets[-1])
        return rows

    def read_column(self, kind: str, name: str, offsets: np.ndarray | None = None) -> np.ndarray:
        """One column, whole, checked against the schema.

        Parameters
        ----------
        kind, name : table and column
        offsets : for a ragged column, its offsets column (already read), to check the length

        Returns
        -------
        ndarray: ids as a unicode array, text as an object array of str, numbers in the schema dtype.
        """
        col, ds, where = self._dataset(kind, name, self._expected_rows(kind, name, offsets))
        try:
            if col.dtype == "str" and ds.shape[0] == 0:
                return np.zeros(ds.shape, dtype=object)
            a = _convert(col, ds[()])
        except (OSError, ValueError) as e:
            raise LibraryError(f"cannot read {where}: {e}", path=self.path) from None
        if col.rows == "offsets" and (a[0] != 0 or np.any(np.diff(a) < 0)):
            raise LibraryError(f"{where} is not a non-decreasing offsets array starting at 0", path=self.path)
        return a

    def read_rows(self, kind: str, name: str, start: int, stop: int, offsets: np.ndarray | None = None) -> np.ndarray:
        """Rows ``start:stop`` of a column (a record's slice of a ragged column), checked as
        :meth:`read_column` checks the whole column; reads only those rows from the file.

        Parameters
        ----------
        kind, name : table and column (not an offsets column: read those whole)
        start, stop : int
            Row range of the column's own rows (for a ragged column: the record's range in its offsets).
        offsets : for a ragged column, its offsets column (already read), to check the length

        Returns
        -------
        ndarray
            ``stop - start`` rows as :meth:`read_column` returns them.
        """
        col, ds, where = self._dataset(kind, name, self._expected_rows(kind, name, offsets))
        if col.rows == "offsets" or not 0 <= start <= stop <= ds.shape[0]:
            raise LibraryError(f"cannot read rows {start}:{stop} of {where}", path=self.path)
        try:
            if stop == start:
                return _convert(col, np.zeros((0,) + ds.shape[1:], object if col.dtype == "str" else ds.dtype))
            return _convert(col, ds[start:stop])
        except (OSError, ValueError) as e:
            raise LibraryError(f"cannot read {where}: {e}", path=self.path) from None


def _convert(col, a: np.ndarray) -> np.ndarray:
    """Stored values of a column as they are used: ids as unicode, text as str (one decode), numbers as read."""
    if col.dtype == "id":
        return a.astype("U")
    if col.dtype == "str":
        return decode_text(a)
    return a


def decode_text(raw: np.ndarray) -> np.ndarray:
    """An object array of str from h5py's read of variable-length UTF-8 text (an object array of bytes).

    One join and one decode for the whole array (h5py's ``asstr()`` decodes value by value, ~2x slower); a
    value holding a NUL (never written by grasplib: text inputs refuse it) falls back to decoding one by one.

    Parameters
    ----------
    raw : ndarray of bytes (object dtype), any shape

    Returns
    -------
    ndarray of str (object dtype), the same shape

    Raises
    ------
    UnicodeDecodeError
        a value that is not UTF-8.
    """
    raw = np.asarray(raw, dtype=object)
    flat = raw.reshape(-1).tolist()
    out = np.empty(len(flat), dtype=object)
    if flat:
        try:
            parts = b"\x00".join(flat).decode("utf-8").split("\x00")
        except TypeError:  # already str (an h5py that decodes): nothing to join
            parts = []
        if len(parts) != len(flat):
            parts = [b if isinstance(b, str) else b.decode("utf-8") for b in flat]
        out[:] = parts
    return out.reshape(raw.shape)

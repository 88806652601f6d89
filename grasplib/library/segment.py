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
        col = _COLUMNS[kind, name]
        n = self.counts[kind]
        where = f"dataset /{kind}/{name}"
        try:
            ds = self._f[f"{kind}/{name}"]
        except KeyError:
            raise LibraryError(f"missing {where}", path=self.path) from None
        shape, dtype = ds.shape, ds.dtype
        if len(shape) != 1 + len(col.shape) or tuple(shape[1:]) != col.shape:
            want = f"(n, {', '.join(map(str, col.shape))})" if col.shape else "(n,)"
            raise LibraryError(f"{where} has shape {shape}, expected {want}", path=self.path)
        expect = {"record": n, "offsets": n + 1}.get(col.rows)
        if expect is None:
            expect = None if offsets is None else int(offsets[-1])
        if expect is not None and shape[0] != expect:
            raise LibraryError(f"{where} has {shape[0]} rows, expected {expect}", path=self.path)
        try:
            if col.dtype == "id":
                if dtype.kind != "S":
                    raise LibraryError(f"{where} has dtype {dtype}, expected fixed-length bytes", path=self.path)
                return ds[()].astype("U")
            if col.dtype == "str":
                if h5py.check_string_dtype(dtype) is None:
                    raise LibraryError(f"{where} has dtype {dtype}, expected UTF-8 strings", path=self.path)
                if shape[0] == 0:
                    return np.zeros(shape, dtype=object)
                return np.asarray(ds.asstr()[()], dtype=object).reshape(shape)
            if dtype != _NP_DTYPES[col.dtype]:
                raise LibraryError(f"{where} has dtype {dtype}, expected {np.dtype(col.dtype)}", path=self.path)
            a = ds[()]
        except (OSError, ValueError) as e:
            raise LibraryError(f"cannot read {where}: {e}", path=self.path) from None
        if col.rows == "offsets" and (a[0] != 0 or np.any(np.diff(a) < 0)):
            raise LibraryError(f"{where} is not a non-decreasing offsets array starting at 0", path=self.path)
        return a

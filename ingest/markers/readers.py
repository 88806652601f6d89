"""Marker trajectories from optical motion capture: Qualisys TSV and C3D readers (and a C3D writer).

Both readers return a :class:`MarkerData`: every labelled marker's 3-D position per frame, in **metres**, in
the capture's lab frame, with NaN where the marker was not seen. Units are taken from the file, never
guessed: a Qualisys TSV export is in millimetres (the format's definition), a C3D states them in
``POINT:UNITS`` (m, cm, mm accepted; anything else is refused).
"""
from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasplib.errors import CaptureError
from grasplib.inputs import check_regular_file, read_text

from ..checks import LENGTH_UNITS

log = logging.getLogger(__name__)

__all__ = ["MarkerData", "read_qualisys_tsv", "write_qualisys_tsv", "read_c3d", "write_c3d", "read_markers"]

#: header keys a Qualisys TSV export must have before its data rows
_TSV_REQUIRED = ("NO_OF_FRAMES", "NO_OF_MARKERS", "FREQUENCY", "MARKER_NAMES")


@dataclass(frozen=True)
class MarkerData:
    """Marker trajectories.

    Attributes
    ----------
    path : the source file
    names : (M,) marker labels
    times : (F,) seconds, increasing
    positions : (F, M, 3) float64 metres, lab frame; NaN = not seen in that frame
    rate : frames per second
    capture_system : e.g. "qualisys", "c3d"
    date : ISO 8601 date of the recording when the file states it, else ""
    """

    path: str
    names: tuple
    times: np.ndarray
    positions: np.ndarray
    rate: float
    capture_system: str = ""
    date: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    def index(self, name: str) -> int:
        return self.names.index(name)

    def seen(self) -> np.ndarray:
        """(F, M) bool: the marker has a position in the frame."""
        return np.all(np.isfinite(self.positions), axis=-1)


def _fail(path, msg):
    raise CaptureError(msg, path=str(path))


def read_qualisys_tsv(path, resolution: float | None = None) -> MarkerData:
    """Read a Qualisys Track Manager 3-D TSV export.

    The file is a header block of ``KEY<TAB>value...`` lines (``NO_OF_FRAMES``, ``NO_OF_MARKERS``,
    ``FREQUENCY``, ``MARKER_NAMES``, optionally ``TIME_STAMP``, ``TRAJECTORY_TYPES`` and others), an
    optional column-name row (``Frame Time name X name Y ...``), then one row a frame: optionally the frame
    number and time, then X Y Z per marker in millimetres. An empty cell is a marker not seen.

    ``resolution`` (m): positions are rounded to multiples of it (:func:`quantise`), e.g.
    ``Params.marker_resolution``; None keeps them as read.

    Raises
    ------
    CaptureError naming the file and line: missing header keys, a row of the wrong length, a non-numeric
    value, a frame count that differs from ``NO_OF_FRAMES``.
    """
    path = str(path)
    lines = read_text(path, "marker file").splitlines()  # bounded, regular files only, BOM dropped
    header: dict = {}
    first = None
    for i, line in enumerate(lines):
        cells = line.rstrip("\r").split("\t")
        key = cells[0].strip()
        if not key:
            continue
        if key.isupper() and not _is_number(key):
            header[key] = [c.strip() for c in cells[1:]]
            continue
        first = i
        break
    missing = [k for k in _TSV_REQUIRED if k not in header]
    if missing:
        _fail(path, f"not a Qualisys TSV export: the header lacks {', '.join(missing)}")
    names = tuple(n for n in header["MARKER_NAMES"] if n)
    try:
        n_frames = int(header["NO_OF_FRAMES"][0])
        n_markers = int(header["NO_OF_MARKERS"][0])
        rate = float(header["FREQUENCY"][0])
    except (IndexError, ValueError):
        _fail(path, "NO_OF_FRAMES, NO_OF_MARKERS and FREQUENCY must be numbers")
    if not (math.isfinite(rate) and rate > 0):
        _fail(path, f"FREQUENCY must be positive, got {rate}")
    if len(names) != n_markers:
        _fail(path, f"MARKER_NAMES lists {len(names)} names, NO_OF_MARKERS says {n_markers}")
    if len(set(names)) != len(names):
        _fail(path, f"MARKER_NAMES repeats a name: {sorted({n for n in names if names.count(n) > 1})}")
    if first is None:
        _fail(path, "no data rows after the header")
    lead = 0
    if lines[first].split("\t")[0].strip() == "Frame":  # the column-name row of newer exports
        cols = [c.strip() for c in lines[first].split("\t")]
        lead = 2 if len(cols) > 1 and cols[1] == "Time" else 1
        first += 1
    rows = []
    for ln in range(first, len(lines)):
        line = lines[ln].rstrip("\r")
        if not line.strip():
            continue
        cells = line.split("\t")
        while cells and cells[-1].strip() == "" and len(cells) > lead + 3 * n_markers:
            cells.pop()  # the trailing tab of every row
        if len(cells) == 3 * n_markers and lead and not rows:
            lead = 0
        if len(cells) < lead + 3 * n_markers:  # trailing empty cells of unseen markers may be cut
            cells += [""] * (lead + 3 * n_markers - len(cells))
        if len(cells) != lead + 3 * n_markers:
            _fail(path, f"line {ln + 1}: {len(cells)} cells, expected {lead + 3 * n_markers} "
                        f"({'frame, time, ' if lead == 2 else ''}X Y Z of {n_markers} markers)")
        try:
            rows.append([float(c) if c.strip() else math.nan for c in cells])
        except ValueError:
            bad = next(c for c in cells if c.strip() and not _is_number(c))
            _fail(path, f"line {ln + 1}: non-numeric value {bad.strip()!r}")
    if not rows:
        _fail(path, "no data rows after the header")
    data = np.asarray(rows, np.float64)
    if len(data) != n_frames:
        _fail(path, f"{len(data)} data rows, NO_OF_FRAMES says {n_frames} (truncated export?)")
    xyz = data[:, lead:].reshape(len(data), n_markers, 3)
    if np.any(np.isinf(xyz)):
        _fail(path, "infinite marker coordinate")
    partial = np.isnan(xyz).any(-1) & ~np.isnan(xyz).all(-1)
    if partial.any():
        f, m = np.argwhere(partial)[0]
        _fail(path, f"line {first + 1 + f}: marker {names[m]!r} has some coordinates empty and others not")
    times = data[:, 1] if lead == 2 else np.arange(len(data)) / rate
    if np.any(np.diff(times) <= 0):
        _fail(path, "frame times must increase")
    date = ""
    if "TIME_STAMP" in header and header["TIME_STAMP"]:
        date = header["TIME_STAMP"][0].split(",")[0].strip()
    return MarkerData(path=path, names=names, times=times, positions=quantise(xyz * LENGTH_UNITS["mm"], resolution),
                      rate=rate,
                      capture_system="qualisys", date=date,
                      meta={"trajectory_types": tuple(header.get("TRAJECTORY_TYPES", ()))})


def write_qualisys_tsv(path, data: MarkerData) -> Path:
    """Write marker trajectories as a Qualisys 3-D TSV export (millimetres, 3 decimals, empty = not seen)."""
    F, M = data.positions.shape[:2]
    head = [("NO_OF_FRAMES", F), ("NO_OF_CAMERAS", 0), ("NO_OF_MARKERS", M), ("FREQUENCY", f"{data.rate:g}"),
            ("NO_OF_ANALOG", 0), ("ANALOG_FREQUENCY", 0), ("DESCRIPTION", "--"),
            ("TIME_STAMP", f"{data.date or '1970-01-01'}, 00:00:00.000\t0.0"), ("DATA_INCLUDED", "3D"),
            ("MARKER_NAMES", "\t".join(data.names)), ("TRAJECTORY_TYPES", "\t".join(["Measured"] * M))]
    lines = [f"{k}\t{v}" for k, v in head]
    lines.append("\t".join(["Frame", "Time"] + [f"{n} {a}" for n in data.names for a in "XYZ"]) + "\t")
    mm = data.positions / LENGTH_UNITS["mm"]
    for f in range(F):
        cells = ["" if not np.isfinite(v) else f"{v:.3f}" for v in mm[f].reshape(-1)]
        lines.append("\t".join([str(f + 1), f"{data.times[f]:.5f}"] + cells))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def quantise(x: np.ndarray, resolution: float | None) -> np.ndarray:
    """``x`` rounded to multiples of ``resolution`` (NaN stays NaN).

    Why: a Qualisys export has 1 µm resolution and a C3D holds 32-bit floats (about 0.03 µm error at half a
    metre). Rounding both to 1 µm -- far below any optical system's accuracy -- makes a recording and its C3D
    conversion the same numbers, so that they ingest to the same records (the fit of weakly constrained DOFs
    would otherwise amplify float32 noise to ~1e-6 rad).
    """
    if resolution is None:
        return x
    return np.round(x / resolution) * resolution


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _ezc3d():
    try:
        import ezc3d
    except ImportError:  # an optional extra: fail only when a C3D is used
        raise CaptureError("reading C3D needs the 'ezc3d' package: pip install 'grasplib[c3d]'") from None
    return ezc3d


def read_c3d(path, resolution: float | None = None) -> MarkerData:
    """Read the labelled 3-D points of a C3D file (via ``ezc3d``).

    Units come from ``POINT:UNITS`` (m, cm or mm; anything else is refused). Points ezc3d marks invalid
    (negative residual) are NaN. Labels are stripped of surrounding blanks. ``resolution``: as
    :func:`read_qualisys_tsv`.
    """
    path = str(path)
    if not Path(path).exists():
        _fail(path, "marker file not found")
    check_regular_file(path, "marker file")  # no FIFO, device or oversized file reaches ezc3d
    ezc3d = _ezc3d()
    try:
        c = ezc3d.c3d(path)
    except (RuntimeError, ValueError, OSError, IndexError) as e:
        _fail(path, f"not a readable C3D file: {e}")
    params = c["parameters"]
    point = params.get("POINT", {})
    units_raw = point.get("UNITS", {}).get("value", [])
    units = (units_raw[0] if len(units_raw) else "").strip()
    if units not in LENGTH_UNITS:
        _fail(path, f"POINT:UNITS is {units!r}; this reader accepts {', '.join(LENGTH_UNITS)} "
                    "(convert the file, or fix its POINT:UNITS parameter)")
    names = tuple(str(n).strip() for n in point.get("LABELS", {}).get("value", []))
    pts = np.asarray(c["data"]["points"], np.float64)  # (4, M, F)
    if pts.ndim != 3 or pts.shape[1] == 0:
        _fail(path, "the C3D holds no 3-D points")
    if len(names) != pts.shape[1]:
        _fail(path, f"POINT:LABELS has {len(names)} labels for {pts.shape[1]} points")
    if len(set(names)) != len(names):
        _fail(path, f"POINT:LABELS repeats a label: {sorted({n for n in names if names.count(n) > 1})}")
    rate = float(c["header"]["points"]["frame_rate"])
    if not (math.isfinite(rate) and rate > 0):
        _fail(path, f"the point frame rate must be positive, got {rate}")
    xyz = np.moveaxis(pts[:3], 0, -1).transpose(1, 0, 2) * LENGTH_UNITS[units]  # (F, M, 3)
    first = int(c["header"]["points"]["first_frame"])
    times = (first + np.arange(xyz.shape[0])) / rate
    return MarkerData(path=path, names=names, times=times, positions=quantise(np.ascontiguousarray(xyz), resolution),
                      rate=rate,
                      capture_system="c3d", meta={"units": units})


def write_c3d(path, data: MarkerData, units: str = "mm") -> Path:
    """Write marker trajectories as a C3D file (float points, NaN = not seen), in ``units``.

    Used to convert a Qualisys TSV to C3D (``write_c3d(out, read_qualisys_tsv(tsv))``). C3D stores 32-bit
    floats: positions come back to within ~1e-7 of their magnitude.

    The file is written by ``ezc3d`` in a child process: once ``faiss`` (also SWIG-wrapped) is loaded, ezc3d's
    writer cannot convert its parameters' dimensions any more ("Wrong number or type of arguments for
    overloaded function 'Parameter_set'"), and grasplib loads faiss for every index or query.
    """
    if units not in LENGTH_UNITS:
        raise CaptureError(f"unknown length unit {units!r} (one of {', '.join(LENGTH_UNITS)})", path=str(path))
    _ezc3d()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "points.npz"
        np.savez(npz, positions=data.positions / LENGTH_UNITS[units], rate=float(data.rate),
                 names=np.array(data.names, dtype=str), units=units)
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
        code = "import sys; from ingest.markers.readers import _write_c3d_file as w; w(sys.argv[1], sys.argv[2])"
        run = subprocess.run([sys.executable, "-c", code, str(npz), str(path)], env=env, capture_output=True,
                             text=True)
        if run.returncode != 0:
            last = (run.stderr.strip().splitlines() or ["?"])[-1]
            raise CaptureError(f"cannot write the C3D file: {last}", path=str(path))
    return path


def _write_c3d_file(npz: str, out: str) -> None:
    """Write the C3D (the child process of :func:`write_c3d`)."""
    ezc3d = _ezc3d()
    d = np.load(npz)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(d["rate"])]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(str(n) for n in d["names"])
    c["parameters"]["POINT"]["UNITS"]["value"] = [str(d["units"])]
    P = d["positions"]
    F, M = P.shape[:2]
    pts = np.ones((4, M, F))
    pts[:3] = np.moveaxis(P, -1, 0).transpose(0, 2, 1)
    c["data"]["points"] = pts
    c.write(out)


def read_markers(path, format: str, resolution: float | None = None) -> MarkerData:
    """Read a marker file in ``format`` ("qualisys" or "c3d"), positions rounded to ``resolution`` (m)."""
    if format == "qualisys":
        return read_qualisys_tsv(path, resolution)
    if format == "c3d":
        return read_c3d(path, resolution)
    raise CaptureError(f"unknown marker format {format!r} (qualisys or c3d)", path=str(path))

"""Loading and cleaning object meshes: any common format in, a clean ``trimesh.Trimesh`` in metres out.

:func:`load_mesh` reads OBJ, STL, PLY, OFF and GLB/GLTF (a scene is flattened with its node transforms),
rounds the coordinates to float32 (:data:`CANONICAL_DTYPE`), converts to metres, merges vertices split at
texture seams (UVs and normals are ignored when merging; the merged vertices come out sorted by position),
drops degenerate and duplicate faces and unreferenced vertices, and reports what it did in a
:class:`MeshReport`. The result is a canonical form of the surface: the same geometry written as OBJ, PLY,
STL or GLB loads to bit-identical vertices and the same faces (tested), so a query cannot tell the formats
apart. (Face order can still differ between files; the query puts faces in an order of the geometry's own,
:func:`grasplib.query.shape.canonical_mesh`.)
A mesh that is not watertight is accepted with a warning (scans often are not); everything downstream
(:mod:`grasplib.proximity`, :mod:`grasplib.sampling`) works on open meshes.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .errors import MeshError
from .params import DEFAULT
from .units import LENGTH_UNITS

log = logging.getLogger(__name__)

__all__ = ["MeshReport", "load_mesh", "mesh_from_arrays", "clean_mesh", "mesh_from_record", "surface_area",
           "face_areas", "region_area", "centre_of_mass", "UNIT_SCALE", "MM_SUSPECT_EXTENT",
           "CANONICAL_DTYPE"]

#: metres per unit (:data:`grasplib.units.LENGTH_UNITS`)
UNIT_SCALE = LENGTH_UNITS

#: A largest extent above this many "metres" is taken to mean the file is in millimetres (or centimetres):
#: no hand-graspable object is 2 m across.
MM_SUSPECT_EXTENT = DEFAULT.mesh_max_size  # Params.mesh_max_size (check_size reads the limits in force)

#: Vertices closer than this (metres, after unit scaling) are merged. 1e-8 m is far below scan resolution
#: and far above float round-off of coordinates of order 0.1 m.
MERGE_TOLERANCE = 1e-8

#: Vertex coordinates are rounded to this precision, in the file's own units, as they are read (issue 11:
#: the same surface from any format gives the same arrays). STL, GLB/GLTF and the PLY trimesh writes store
#: float32; an OBJ holds decimal text that parses to float64 ~1e-8 m away. Rounding every file to float32
#: (idempotent for a float32 file, and the nearest float32 of an OBJ's value is the float32 a binary export of
#: it holds) makes the loads bit-identical, so nothing downstream sees a difference to flip a threshold on.
#: float32 keeps ~1e-8 m at 0.1 m, far below scan resolution.
CANONICAL_DTYPE = np.float32

_FORMATS = {".obj": "obj", ".stl": "stl", ".ply": "ply", ".off": "off", ".glb": "glb", ".gltf": "gltf"}


@dataclass
class MeshReport:
    """What :func:`load_mesh` found and did.

    Attributes
    ----------
    units : units of the source file ("m", "cm", "mm")
    n_merged : vertices removed by merging coincident vertices (texture seams: a reader that splits a vertex
        per texture coordinate, as trimesh's does, leaves copies; a plain OBJ's shared positions have none)
    n_degenerate : zero-area or repeated-vertex faces dropped
    n_duplicate : duplicate faces (same three vertices) dropped; a pair wound both ways (a zero-volume
        fin) is dropped entirely
    n_unreferenced : vertices dropped because no face used them
    watertight : whether the cleaned mesh is closed and consistently wound
    warnings : human-readable problems that were accepted
    """

    units: str = "m"
    n_merged: int = 0
    n_degenerate: int = 0
    n_duplicate: int = 0
    n_unreferenced: int = 0
    watertight: bool = False
    n_vertices: int = 0
    n_faces: int = 0
    extents: tuple = ()
    source: str = ""
    warnings: list = field(default_factory=list)


_UNIT_WORDS = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}

#: Without declared units, another unit that would make the mesh at least this large (m) makes the file
#: ambiguous: ``Params.mesh_ambiguous_size``.
AMBIGUOUS_MIN_SIZE = DEFAULT.mesh_ambiguous_size


def _check_stl(path: Path) -> None:
    """Refuse a binary STL whose triangle count disagrees with its size (trimesh would guess ASCII and
    fail obscurely) and an ASCII STL that is not text."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(84)
    if size < 84 and not head.lstrip().startswith(b"solid"):
        raise MeshError(f"STL file is {size} bytes: too short for a binary STL header (84 bytes)", path=str(path))
    if len(head) == 84:
        n = int(np.frombuffer(head[80:84], "<u4")[0])
        if size == 84 + 50 * n:
            return  # a well-formed binary STL (even if its header starts with "solid")
        if not head.lstrip().startswith(b"solid"):
            raise MeshError(f"binary STL header says {n} triangles ({84 + 50 * n} bytes) but the file has "
                            f"{size} bytes: truncated or corrupt", path=str(path))
    with open(path, "rb") as f:
        sample = f.read(1 << 16)
    try:
        sample.decode("ascii")
    except UnicodeDecodeError:
        raise MeshError("STL file starts with 'solid' but is neither ASCII STL nor a binary STL of "
                        "consistent size: truncated or corrupt", path=str(path)) from None


def _read_any(path: Path) -> trimesh.Trimesh:
    """Read a file into one Trimesh (scenes concatenated with node transforms), geometry only."""
    ext = path.suffix.lower()
    if ext not in _FORMATS:
        raise MeshError(f"unsupported mesh format {ext!r} (use one of {', '.join(sorted(_FORMATS))})",
                        path=str(path))
    if ext == ".stl":
        _check_stl(path)
    if ext == ".obj":
        plain = _read_plain_obj(path)
        if plain is not None:
            return trimesh.Trimesh(*plain, process=False)
    # process=False: we clean ourselves and count what we change. Materials are never needed, and skipping
    # them means a missing .mtl (the YCB scans) cannot fail the load.
    kwargs = {"skip_materials": True} if ext == ".obj" else {}
    try:
        loaded = trimesh.load(str(path), file_type=_FORMATS[ext], process=False, **kwargs)
    except Exception as exc:  # trimesh raises many unrelated types on corrupt input
        raise MeshError(f"cannot read mesh: {type(exc).__name__}: {exc}", path=str(path)) from exc
    if isinstance(loaded, trimesh.Scene):
        # dump() applies each node's transform; geometry without faces (points, paths) is skipped
        parts = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not parts:
            raise MeshError("file holds no triangle geometry", path=str(path))
        vs, fs, off = [], [], 0
        for g in parts:
            vs.append(np.asarray(g.vertices, np.float64))
            fs.append(np.asarray(g.faces, np.int64) + off)
            off += len(g.vertices)
        return trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), process=False)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"file holds no triangle mesh (got {type(loaded).__name__})", path=str(path))
    return trimesh.Trimesh(np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64),
                           process=False)


#: OBJ statements :func:`_read_plain_obj` skips besides comments: they hold no geometry of the mesh
_OBJ_SKIPPED = frozenset({b"vt", b"vn", b"vp", b"mtllib", b"usemtl", b"s"})


def _read_plain_obj(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (n, 3) and triangles (f, 3) of a plain triangle OBJ, or None for trimesh to read it.

    Plain: one mesh of ``v x y z`` and ``f`` lines of exactly three positive indices (``i``, ``i/t``,
    ``i//n``, ``i/t/n``), besides comments, texture coordinates, normals, smoothing groups and material
    statements (at most one ``usemtl``). Anything else (objects or groups, polygons, relative indices,
    vertex colours or weights, continued lines, points or lines) is left to trimesh, which splits or
    triangulates it. A scan's OBJ is plain; reading it here is ~2x faster than trimesh's general reader
    (0.07-0.09 -> ~0.04 s for a YCB scan, on every query and ingest), and the cleaned mesh is the same
    (tests/test_mesh.py compares both readers on every YCB scan and bundled mesh).
    """
    data = path.read_bytes()
    if b"\\" in data or data.count(b"usemtl") > 1:
        return None
    v_lines, f_lines = [], []
    for line in data.splitlines():
        head = line[:2]
        if head == b"v ":
            v_lines.append(line[2:])
        elif head == b"f ":
            f_lines.append(line[2:])
        else:
            words = line.split(None, 1)
            if words and not (words[0].startswith(b"#") or words[0] in _OBJ_SKIPPED):
                return None  # o, g, l, p, a free-form statement, or anything unknown
    if not v_lines or not f_lines:
        return None
    coords, corners = _three_per_line(v_lines), _three_per_line(f_lines)
    if coords is None or corners is None:
        return None  # colours or weights after a position; a polygon (trimesh triangulates it)
    try:
        v = np.array(coords).astype(np.float64).reshape(-1, 3)
        f = np.array([c.partition(b"/")[0] for c in corners]).astype(np.int64).reshape(-1, 3) - 1
    except ValueError:
        return None
    if f.min() < 0 or f.max() >= len(v):
        return None  # relative indices, or out of range: trimesh's reader decides
    return v, f


def _three_per_line(lines: list) -> list | None:
    """The words of ``lines`` (bytes), three per line in order, or None when a line has another count.

    One join and one split for all the lines (a split per line costs ~3x more): the lines are joined with a
    ``;`` word between them, which must then be every fourth word and nowhere else.
    """
    words = b" ; ".join(lines).split()
    n = len(lines)
    if len(words) != 4 * n - 1 or words.count(b";") != n - 1 or words[3::4].count(b";") != n - 1:
        return None
    del words[3::4]
    return words


def _merge_vertices(v: np.ndarray, f: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices on a grid of pitch ``tol`` (positions only); returns new vertices and faces.

    Seam duplicates are exact copies, so rounding to a grid merges them; two distinct vertices closer than
    ``tol`` but on either side of a grid boundary stay apart, which is harmless.
    """
    key = np.round(v / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    return v[first], inverse[f]


def _unique_faces(f: np.ndarray) -> np.ndarray:
    """Sorted indices of the faces to keep among faces sharing the same three vertices.

    A group whose windings cancel (a zero-volume "fin": the same triangle once each way, as some scans have)
    is dropped entirely, which closes the surface again; otherwise one face of the majority winding is kept.
    """
    key = np.sort(f, axis=1)
    # winding parity: +1 when the cyclic order is (lo, mid, hi), -1 when (lo, hi, mid)
    rot = np.argmin(f, axis=1)
    nxt = f[np.arange(len(f)), (rot + 1) % 3]
    parity = np.where(nxt == key[:, 1], 1, -1)
    _, first, inv, counts = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if np.all(counts == 1):
        return np.arange(len(f))
    net = np.bincount(inv, weights=parity, minlength=len(counts))
    keep = np.zeros(len(f), bool)
    keep[first[counts == 1]] = True
    # in a duplicated group keep the first face whose winding agrees with the group's net winding
    dup = counts[inv] > 1
    agree = dup & (parity == np.sign(net[inv])) & (net[inv] != 0)
    rows = np.flatnonzero(agree)
    _, pick = np.unique(inv[rows], return_index=True)
    keep[rows[pick]] = True
    return np.flatnonzero(keep)


def clean_mesh(vertices, faces, source: str = "<arrays>", units: str = "m",
               report: MeshReport | None = None) -> tuple[trimesh.Trimesh, MeshReport]:
    """Validate and clean vertex/face arrays already in metres.

    Steps (each counted in the report): merge coincident vertices, drop faces with a repeated vertex or
    zero area, drop duplicate faces (same vertex set; a pair wound both ways is dropped entirely), drop
    unreferenced vertices; a closed mesh wound inside-out is flipped.

    Parameters
    ----------
    vertices : (n, 3) array_like
        Vertex positions, metres.
    faces : (f, 3) integer array_like
        Vertex indices of each triangle.
    source : str
        Where the arrays came from, named in errors and the report.
    units : str
        Units the source file was in ("m", "cm", "mm"), recorded in the report.
    report : MeshReport, optional
        A report to fill in (default: a new one).

    Returns
    -------
    mesh : trimesh.Trimesh
        The cleaned mesh, vertices (n', 3) float64 metres, faces (f', 3) int64.
    report : MeshReport
        What was merged, dropped and flipped.

    Raises
    ------
    MeshError
        empty mesh, wrong shapes, out-of-range indices, or non-finite vertices (naming ``source``).
    """
    report = report or MeshReport(units=units, source=source)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"vertices must be (n, 3) and faces (f, 3), got {v.shape} and {f.shape}", path=source)
    if len(v) == 0 or len(f) == 0:
        raise MeshError(f"mesh is empty ({len(v)} vertices, {len(f)} faces)", path=source)
    if f.dtype.kind not in "iu":
        raise MeshError(f"faces must be integers, got {f.dtype}", path=source)
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"faces index vertices out of range 0..{len(v) - 1}", path=source)
    if not np.all(np.isfinite(v)):
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise MeshError(f"{bad} vertices are NaN or infinite", path=source)

    n0 = len(v)
    v, f = _merge_vertices(v, f, MERGE_TOLERANCE)
    report.n_merged = n0 - len(v)

    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    # relative zero: twice the area below (tolerance * longest edge), i.e. a sliver of sub-tolerance height
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    degenerate = repeated | (area2 <= MERGE_TOLERANCE * longest)
    report.n_degenerate = int(degenerate.sum())
    f = f[~degenerate]
    if len(f):
        keep = _unique_faces(f)
        report.n_duplicate = len(f) - len(keep)
        f = f[keep]
    if len(f) == 0:
        raise MeshError("mesh has no non-degenerate faces", path=source)

    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    report.n_unreferenced = int((~used).sum())
    if report.n_unreferenced:
        remap = np.cumsum(used) - 1
        v = v[used]
        f = remap[f]

    mesh = trimesh.Trimesh(v, f, process=False)
    report.watertight = bool(mesh.is_watertight)
    if report.watertight and mesh.volume < 0:
        # closed but wound inside-out: flip so face normals point out of the object
        f = f[:, ::-1].copy()
        mesh = trimesh.Trimesh(v, f, process=False)
        report.warnings.append("faces were wound inside-out: flipped")
    report.n_vertices = len(v)
    report.n_faces = len(f)
    report.extents = tuple(float(e) for e in mesh.extents)
    if not report.watertight:
        report.warnings.append("not watertight: signed distance uses pseudo-normals, "
                               "centre of mass uses the area centroid")
    for what, n in (("degenerate", report.n_degenerate), ("duplicate", report.n_duplicate)):
        if n:
            report.warnings.append(f"dropped {n} {what} face(s)")
    return mesh, report


def _likely_units(largest: float, lo: float, hi: float) -> list[str]:
    """Units (best first) in which a raw largest extent is a plausible hand-held size."""
    ok = [u for u, s in UNIT_SCALE.items() if lo <= largest * s <= hi]
    return sorted(ok, key=lambda u: abs(np.log10(max(largest * UNIT_SCALE[u], 1e-300) / 0.1)))


def check_size(largest: float, units: str | None, path) -> str:
    """The units to use for a mesh whose raw largest extent is ``largest`` (file units), or MeshError.

    Plausible hand-held sizes are ``[Params.mesh_min_size, Params.mesh_max_size]`` (5 mm - 2 m by default,
    set through :func:`grasplib.inputs.use_limits`; ``--any-size`` widens them). Declared units giving a
    size outside are refused, naming the size and the likely unit. Without declared units the file must be
    metres and unambiguous: no other unit may give a size of at least :data:`AMBIGUOUS_MIN_SIZE`.
    """
    from .inputs import limits

    lim = limits()
    lo, hi = lim.mesh_min_size, lim.mesh_max_size
    likely = _likely_units(largest, lo, hi)

    def hint(exclude):
        cand = [u for u in likely if u != exclude]
        if not cand:
            return "no unit makes it a hand-held size"
        u = cand[0]
        return (f"the file looks like {_UNIT_WORDS[u]} ({largest * UNIT_SCALE[u]:.4g} m): give its units: "
                f"units=\"{u}\" (on the command line --units {u})")

    where = f"plausible hand-held sizes are {lo:g}-{hi:g} m (Params.mesh_min_size/mesh_max_size; --any-size)"
    if units is not None:
        size = largest * UNIT_SCALE[units]
        if not lo <= size <= hi:
            raise MeshError(f"largest extent {largest:.4g} {units} = {size:.4g} m is implausible for a hand-held "
                            f"object ({where}); {hint(units)}", path=str(path))
        return units
    if "m" not in likely:
        raise MeshError(f"extents are implausible in metres (largest {largest:.4g}; {where}); {hint('m')}",
                        path=str(path))
    rivals = [u for u in UNIT_SCALE if u != "m" and AMBIGUOUS_MIN_SIZE <= largest * UNIT_SCALE[u] <= hi]
    if rivals:
        u = rivals[0]
        raise MeshError(f"units not given and ambiguous: largest extent {largest:.4g} is {largest:.4g} m or "
                        f"{largest * UNIT_SCALE[u]:.4g} m in {_UNIT_WORDS[u]}; give its units: units = \"m\" "
                        f"or \"{u}\" (on the command line --units)", path=str(path))
    return "m"


def load_mesh(path, units: str | None = None) -> tuple[trimesh.Trimesh, MeshReport]:
    """Load, convert to metres and clean a mesh file.

    Parameters
    ----------
    path : OBJ, STL, PLY, OFF, GLB or GLTF file. A missing OBJ material (.mtl) is harmless.
    units : "m", "cm" or "mm"; None = metres when unambiguous (see :func:`check_size`; the report says
        so). Either way a size implausible for a hand-held object is refused with the likely unit.

    Returns
    -------
    mesh : trimesh.Trimesh, vertices (n, 3) float64 metres, faces (f, 3) int64
    report : MeshReport

    Raises
    ------
    MeshError
        missing or unreadable file, empty mesh, non-finite vertices, ambiguous units, implausible size.
    InputError
        a directory, FIFO or device (also behind a symlink), or a file over ``Params.input_max_bytes``.
    """
    from .inputs import check_regular_file

    path = Path(path)
    if units is not None and units not in UNIT_SCALE:
        raise MeshError(f"units must be one of m, cm, mm, got {units!r}", path=str(path))
    if not path.exists() and not path.is_symlink():
        raise MeshError("mesh file not found", path=str(path))
    check_regular_file(path, "mesh file")
    raw = _read_any(path)
    v = np.asarray(raw.vertices, np.float64)
    if len(v) == 0 or len(raw.faces) == 0:
        raise MeshError(f"mesh is empty ({len(v)} vertices, {len(raw.faces)} faces)", path=str(path))
    if not np.all(np.isfinite(v)):
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise MeshError(f"{bad} vertices are NaN or infinite", path=str(path))
    report = MeshReport(source=str(path))
    largest = float((v.max(axis=0) - v.min(axis=0)).max())
    declared = units
    units = check_size(largest, units, path)
    if declared is None:
        report.warnings.append(f"units not given: assumed metres (largest extent {largest:.4g} m)")
    report.units = units
    # the canonical precision (CANONICAL_DTYPE), in the file's units so that a float32 file is unchanged (a
    # plausible size, checked above, is far inside float32's range)
    v = v.astype(CANONICAL_DTYPE).astype(np.float64) * UNIT_SCALE[units]
    mesh, report = clean_mesh(v, raw.faces, source=str(path), units=units, report=report)
    log.info("loaded %s: %d vertices, %d faces, merged %d, dropped %d degenerate, %d duplicate, watertight=%s",
             path, report.n_vertices, report.n_faces, report.n_merged, report.n_degenerate,
             report.n_duplicate, report.watertight)
    return mesh, report


def mesh_from_arrays(vertices, faces) -> trimesh.Trimesh:
    """A Trimesh from arrays as they are (no cleaning, ``process=False``), validated for shape and range.

    Parameters
    ----------
    vertices : (n, 3) array_like
        Vertex positions, metres.
    faces : (f, 3) integer array_like
        Vertex indices of each triangle.

    Returns
    -------
    trimesh.Trimesh
        The mesh (vertices float64).

    Raises
    ------
    MeshError
        Wrong shapes or dtypes, or indices out of range.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise MeshError(f"vertices must be (n, 3) float and faces (f, 3) int, got {v.shape} {v.dtype} and "
                        f"{f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise MeshError(f"faces index vertices out of range 0..{len(v) - 1}")
    return trimesh.Trimesh(v, f.astype(np.int64), process=False)


_record_cache: dict = {}


def mesh_from_record(record) -> trimesh.Trimesh:
    """The Trimesh of an :class:`~grasplib.records.ObjectRecord` (``process=False``, cached by record id).

    The returned mesh is shared between callers: do not modify it in place (copy it first).

    Parameters
    ----------
    record : grasplib.records.ObjectRecord
        A stored object (vertices in metres).

    Returns
    -------
    trimesh.Trimesh
        The object's mesh.
    """
    rid = record.id
    mesh = _record_cache.get(rid)
    if mesh is None:
        mesh = mesh_from_arrays(record.vertices, record.faces)
        if len(_record_cache) >= 64:  # bounded: drop the oldest entry
            _record_cache.pop(next(iter(_record_cache)))
        _record_cache[rid] = mesh
    return mesh


def face_areas(mesh: trimesh.Trimesh) -> np.ndarray:
    """Areas of the faces.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh, metres.

    Returns
    -------
    (f,) float64
        Face areas, m².
    """
    return np.asarray(mesh.area_faces, dtype=np.float64)


def surface_area(mesh: trimesh.Trimesh, face_mask=None) -> float:
    """Surface area of the whole mesh or of a region of it.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh, metres.
    face_mask : (f,) bool array_like, optional
        The region's faces (default: every face).

    Returns
    -------
    float
        Area, m².
    """
    a = face_areas(mesh)
    return float(a.sum() if face_mask is None else a[np.asarray(face_mask, bool)].sum())


region_area = surface_area


def centre_of_mass(mesh: trimesh.Trimesh) -> np.ndarray:
    """Centre of mass, assuming uniform density.

    Volume centroid when the mesh (after merging coincident vertices) is watertight with non-zero volume;
    otherwise the area-weighted centroid of the surface, which is what an open scan allows.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The object, metres.

    Returns
    -------
    (3,) float64
        The centre of mass, metres, in the mesh's frame.
    """
    m = mesh
    if not m.is_watertight:
        v, f = _merge_vertices(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64),
                               MERGE_TOLERANCE)
        m = trimesh.Trimesh(v, f, process=False)
    if m.is_watertight:
        tri = m.triangles
        # signed tetrahedra against the origin: exact for a closed surface whatever the winding sign
        vol6 = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))
        total = vol6.sum()
        if abs(total) > 1e-18:
            return (vol6[:, None] * tri.sum(axis=1)).sum(axis=0) / (4.0 * total)
    a = np.asarray(mesh.area_faces)
    return (a[:, None] * mesh.triangles_center).sum(axis=0) / a.sum()

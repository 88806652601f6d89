"""Dataset manifests (TOML): which meshes, regions and captures make a library.

The format is in ``docs/architecture.md`` and, with this module's extensions, ``docs/ingest.md``. Parsing is
strict: an unknown key is refused naming the key, the table and the file, with the closest valid key
suggested; every reference (object of a region or grasp, region of a grasp) is checked before anything is
loaded. Paths are resolved here: captures and mappings relative to the manifest, meshes relative to
``mesh_root`` (itself relative to the manifest, or given by the caller).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasplib.errors import ManifestError
from grasplib.inputs import clean_text, load_toml
from grasplib.records import WHOLE
from grasplib.regions import SELECTOR_KINDS

from .checks import ANGLE_UNITS, LENGTH_UNITS, check_keys, parse_pose, suggest

FORMATS = ("json", "csv", "bvh", "qualisys", "c3d", "joints")
_EXT_FORMAT = {".json": "json", ".csv": "csv", ".bvh": "bvh",
               ".tsv": "qualisys", ".c3d": "c3d"}
#: formats fitted from 3-D points (ingest.markers, ingest.joints); qualisys and c3d need a marker set
POINT_FORMATS = ("qualisys", "c3d", "joints")
SELECTORS = SELECTOR_KINDS  # the selector kinds grasplib.regions applies (one list)

_TOP = ("dataset", "objects", "regions", "grasps")
_DATASET = ("name", "mesh_root", "hand", "description")
_OBJECT = ("name", "file", "units", "mass", "pose")
_REGION = ("object", "name", "selector")
_GRASP = ("name", "object", "capture", "format", "frame", "time", "mapping", "contacts", "triangle", "region",
          "subject", "labels", "angle_units", "length_units", "object_pose", "markerset")


@dataclass(frozen=True)
class ObjectEntry:
    """An ``[[objects]]`` entry: ``file`` resolved; ``pose`` (4, 4) in the capture frame or None."""

    index: int
    name: str
    file: Path
    units: str | None
    mass: float
    pose: np.ndarray | None
    source: str = ""  # the file as the manifest names it (stored in the record, relocatable)


@dataclass(frozen=True)
class RegionEntry:
    """A ``[[regions]]`` entry: a named selector on one object."""

    index: int
    object: str
    name: str
    selector: dict


@dataclass(frozen=True)
class GraspEntry:
    """A ``[[grasps]]`` entry with paths resolved.

    contacts : "auto" or a tuple of site names
    region : a region name (WHOLE when absent) and, for an inline region, its selector
    object_pose : "auto" (the capture's track, else the manifest's pose, else identity), "capture", "manifest"
    """

    index: int
    name: str
    object: str
    capture: Path
    format: str
    frame: int | None = None
    time: float | None = None
    mapping: Path | None = None
    contacts: object = "auto"
    triangle: tuple | None = None
    region: str = WHOLE
    region_selector: dict | None = None
    subject: str | None = None
    labels: tuple = ()
    angle_units: str | None = None
    length_units: str | None = None
    object_pose: str = "auto"
    source: str = ""  # the capture as the manifest names it
    markerset: Path | None = None  # qualisys / c3d: the marker-set TOML


@dataclass(frozen=True)
class Manifest:
    path: Path
    name: str
    mesh_root: Path
    hand: str
    objects: dict  # name -> ObjectEntry
    regions: list  # RegionEntry
    grasps: list  # GraspEntry
    description: str = ""
    extra: dict = field(default_factory=dict)


def read_manifest(path, mesh_root=None, allow_outside: bool = False) -> Manifest:
    """Read and check a manifest.

    Parameters
    ----------
    path : the TOML file
    mesh_root : overrides ``[dataset] mesh_root`` (relative to the working directory); meshes may then
        live under it
    allow_outside : let mesh, capture, mapping and hand paths point outside the manifest's folder (by
        default a path that resolves elsewhere, e.g. ``../../x`` or ``/etc/x``, is refused)

    Raises
    ------
    ManifestError naming the file and the entry: bad TOML (with line), unknown or missing keys, wrong
    types, unknown formats, references to undefined objects or regions.
    """
    path = Path(path)
    doc = load_toml(path, "manifest file")
    return manifest_from_dict(doc, path, mesh_root, allow_outside=allow_outside)


def _str(v, where, path, allow_empty=False) -> str:
    if not isinstance(v, str) or (not allow_empty and not v):
        raise ManifestError(f"{where} must be a non-empty string, got {v!r}", path=path)
    return clean_text(v, where, path)


def _entries(doc, key, path) -> list:
    v = doc.get(key, [])
    if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
        raise ManifestError(f"'{key}' must be an array of tables ([[{key}]])", path=path)
    return v


def _inside(p: Path, folders: list[Path]) -> bool:
    r = p.resolve()
    return any(r == f or f in r.parents for f in folders)


def manifest_from_dict(doc: dict, path, mesh_root=None, allow_outside: bool = False) -> Manifest:
    """A :class:`Manifest` from a decoded TOML document (see :func:`read_manifest`).

    Relative paths (meshes, captures, mappings, ``hand = "x.json"``) resolve from the manifest's folder.
    """
    path = Path(path)
    P = str(path)
    E = ManifestError
    base = path.absolute().parent
    check_keys(doc, _TOP, "the manifest", P, E)
    ds = doc.get("dataset", {})
    check_keys(ds, _DATASET, "[dataset]", P, E)
    if mesh_root is not None:
        root = Path(mesh_root).absolute()
    else:
        root = base / _str(ds.get("mesh_root", "."), "[dataset] mesh_root", P)
    allowed = [base.resolve()] + ([root.resolve()] if mesh_root is not None else [])

    def policy(p: Path, where: str) -> Path:
        if not allow_outside and not _inside(p, allowed):
            raise E(f"{where}: path {str(p)!r} is outside the manifest's folder {str(base)!r} (pass "
                    f"--allow-outside-paths to allow it)", path=P)
        return p

    hand = _str(ds.get("hand", "default"), "[dataset] hand", P)
    if hand.endswith(".json"):
        hand = str(policy(base / hand, "[dataset] hand"))
    mesh_files: dict = {}

    objects: dict = {}
    for i, o in enumerate(_entries(doc, "objects", P), start=1):
        where = f"[[objects]] entry {i}"
        check_keys(o, _OBJECT, where, P, E, required=("name", "file"))
        name = _str(o["name"], f"{where} name", P)
        where = f"[[objects]] entry {i} ({name!r})"
        if name in objects:
            raise E(f"{where}: object name {name!r} is defined twice", path=P)
        units = o.get("units")
        if units is not None and units not in LENGTH_UNITS:
            raise E(f"{where}: units must be one of {', '.join(LENGTH_UNITS)}, got {units!r}", path=P)
        mass = o.get("mass", math.nan)
        if isinstance(mass, bool) or not isinstance(mass, (int, float)) or not (math.isnan(mass) or mass > 0):
            raise E(f"{where}: mass must be a positive number of kilograms, got {mass!r}", path=P)
        pose = None
        if "pose" in o:
            pose = parse_pose(o["pose"], f"{where} pose", P, E)
        file = _str(o["file"], f"{where} file", P)
        mesh_path = policy(root / file, f"{where} file")
        same = mesh_files.setdefault(mesh_path.resolve(), name)
        if same != name:
            raise E(f"{where}: objects {same!r} and {name!r} use the same mesh file {file!r}; the library "
                    f"stores one object per geometry, so one name would be lost", path=P)
        objects[name] = ObjectEntry(i, name, mesh_path, units, float(mass), pose, source=file)

    regions: list = []
    names_by_object: dict = {n: set() for n in objects}
    for i, r in enumerate(_entries(doc, "regions", P), start=1):
        where = f"[[regions]] entry {i}"
        check_keys(r, _REGION, where, P, E, required=("object", "name", "selector"))
        obj = _object_ref(r["object"], objects, where, P)
        name = _str(r["name"], f"{where} name", P)
        if name == WHOLE:
            raise E(f"{where}: region name {WHOLE!r} is reserved (it means the whole object)", path=P)
        if name in names_by_object[obj]:
            raise E(f"{where}: object {obj!r} already has a region {name!r}", path=P)
        sel = _selector(r["selector"], f"{where} selector", P, allow_contacts=False)
        names_by_object[obj].add(name)
        regions.append(RegionEntry(i, obj, name, sel))

    grasps: list = []
    for i, g in enumerate(_entries(doc, "grasps", P), start=1):
        where = f"[[grasps]] entry {i}"
        check_keys(g, _GRASP, where, P, E, required=("object", "capture"))
        gname = _str(g.get("name", f"grasp{i}"), f"{where} name", P)
        where = f"[[grasps]] entry {i} ({gname!r})"
        obj = _object_ref(g["object"], objects, where, P)
        capture_src = _str(g["capture"], f"{where} capture", P)
        capture = policy(base / capture_src, f"{where} capture")
        fmt = g.get("format")
        if fmt is None:
            fmt = _EXT_FORMAT.get(capture.suffix.lower())
            if fmt is None:
                raise E(f"{where}: cannot tell the capture format from {capture.name!r}; give format = "
                        f"one of {', '.join(FORMATS)}", path=P)
        if fmt not in FORMATS:
            raise E(f"{where}: unknown capture format {fmt!r} (one of {', '.join(FORMATS)})"
                    f"{suggest(fmt, FORMATS)}", path=P)
        frame = g.get("frame")
        time = g.get("time")
        if frame is not None and time is not None:
            raise E(f"{where}: give frame or time, not both", path=P)
        if frame is not None and (isinstance(frame, bool) or not isinstance(frame, int)):
            raise E(f"{where}: frame must be an integer (negative counts from the end), got {frame!r}", path=P)
        if time is not None and (isinstance(time, bool) or not isinstance(time, (int, float))
                                 or not math.isfinite(time)):
            raise E(f"{where}: time must be a number of seconds, got {time!r}", path=P)
        mapping = None
        if "mapping" in g:
            if fmt != "bvh":
                raise E(f"{where}: a mapping file is for BVH captures only (format is {fmt!r})", path=P)
            mapping = policy(base / _str(g["mapping"], f"{where} mapping", P), f"{where} mapping")
        elif fmt == "bvh":
            raise E(f"{where}: a BVH capture needs a mapping file (mapping = \"...toml\")", path=P)
        markerset = None
        if "markerset" in g:
            if fmt not in ("qualisys", "c3d"):
                raise E(f"{where}: a marker set is for marker captures (qualisys, c3d), format is {fmt!r}", path=P)
            markerset = policy(base / _str(g["markerset"], f"{where} markerset", P), f"{where} markerset")
        elif fmt in ("qualisys", "c3d"):
            raise E(f"{where}: a {fmt} capture needs a marker set (markerset = \"...toml\")", path=P)
        contacts = g.get("contacts", "auto")
        if contacts != "auto":
            if (not isinstance(contacts, list) or not all(isinstance(c, str) and c for c in contacts)):
                raise E(f"{where}: contacts must be \"auto\" or a list of site names, got {contacts!r}", path=P)
            if len(set(contacts)) != len(contacts):
                raise E(f"{where}: contacts lists a site twice", path=P)
            contacts = tuple(contacts)
        triangle = g.get("triangle")
        if triangle is not None:
            if (not isinstance(triangle, list) or len(triangle) != 3
                    or not all(isinstance(c, str) for c in triangle) or len(set(triangle)) != 3):
                raise E(f"{where}: triangle must be three distinct site names, got {triangle!r}", path=P)
            triangle = tuple(triangle)
        region, region_sel = WHOLE, None
        if "region" in g:
            reg = g["region"]
            if isinstance(reg, str):
                if reg != WHOLE and reg not in names_by_object[obj]:
                    have = sorted(names_by_object[obj])
                    raise E(f"{where}: object {obj!r} has no region {reg!r} (has: {', '.join(have) or 'none'})"
                            f"{suggest(reg, have)}", path=P)
                region = reg
            elif isinstance(reg, dict):
                reg = dict(reg)
                if "name" not in reg:
                    raise E(f"{where}: an inline region needs a name, e.g. region = {{ name = \"grip\", "
                            "near_contacts = { radius = 0.03 } }", path=P)
                region = _str(reg.pop("name"), f"{where} region name", P)
                if region == WHOLE or region in names_by_object[obj]:
                    raise E(f"{where}: inline region name {region!r} is reserved or already a region of "
                            f"{obj!r}", path=P)
                region_sel = _selector(reg, f"{where} region", P, allow_contacts=True)
                names_by_object[obj].add(region)
            else:
                raise E(f"{where}: region must be a region name or an inline table, got {reg!r}", path=P)
        labels = g.get("labels", [])
        if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
            raise E(f"{where}: labels must be a list of strings, got {labels!r}", path=P)
        subject = g.get("subject")
        if subject is not None:
            subject = _str(subject, f"{where} subject", P, allow_empty=True)
        units = {}
        for key, valid in (("angle_units", ANGLE_UNITS), ("length_units", LENGTH_UNITS)):
            u = g.get(key)
            if u is not None and u not in valid:
                raise E(f"{where}: {key} must be one of {', '.join(valid)}, got {u!r}", path=P)
            if u is not None and fmt != "csv":
                raise E(f"{where}: {key} is for CSV captures (JSON states its units; BVH's are in the "
                        "mapping file)", path=P)
            units[key] = u
        object_pose = g.get("object_pose", "auto")
        if object_pose not in ("auto", "capture", "manifest"):
            raise E(f"{where}: object_pose must be auto, capture or manifest, got {object_pose!r}", path=P)
        if object_pose == "manifest" and objects[obj].pose is None:
            raise E(f"{where}: object_pose = \"manifest\" but object {obj!r} has no pose", path=P)
        grasps.append(GraspEntry(i, gname, obj, capture, fmt, frame, None if time is None else float(time),
                                 mapping, contacts, triangle, region, region_sel, subject, tuple(labels),
                                 units["angle_units"], units["length_units"], object_pose, capture_src,
                                 markerset=markerset))
    if not objects and not grasps:
        raise E("the manifest defines no [[objects]] and no [[grasps]]: nothing to ingest", path=P)
    dup = sorted(n for n, k in Counter(g.name for g in grasps).items() if k > 1)  # O(n): 100k-grasp manifests
    if dup:
        raise E(f"[[grasps]] name(s) used twice: {', '.join(dup)}", path=P)
    return Manifest(path=path, name=str(ds.get("name", path.stem)), mesh_root=root, hand=hand, objects=objects,
                    regions=regions, grasps=grasps, description=str(ds.get("description", "")))


def _object_ref(name, objects: dict, where: str, path: str) -> str:
    if not isinstance(name, str) or name not in objects:
        raise ManifestError(f"{where}: unknown object {name!r} (objects: {', '.join(objects) or 'none'})"
                            f"{suggest(name, objects)}", path=path)
    return name


def _selector(sel, where: str, path: str, allow_contacts: bool) -> dict:
    """Check a selector's form (its values are checked by grasplib.regions when applied)."""
    if not isinstance(sel, dict) or len(sel) != 1:
        raise ManifestError(f"{where} must be a table with exactly one of {', '.join(SELECTORS)}, got {sel!r}",
                            path=path)
    (kind, _), = sel.items()
    if kind not in SELECTORS:
        raise ManifestError(f"{where}: unknown selector {kind!r} (one of {', '.join(SELECTORS)})"
                            f"{suggest(kind, SELECTORS)}", path=path)
    if kind == "near_contacts" and not allow_contacts:
        raise ManifestError(f"{where}: near_contacts depends on a grasp's contacts: use it as an inline region "
                            "of a [[grasps]] entry", path=path)
    return sel


__all__ = ["Manifest", "ObjectEntry", "RegionEntry", "GraspEntry", "read_manifest", "manifest_from_dict",
           "FORMATS"]

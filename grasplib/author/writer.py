"""Writing authored grasps: one capture JSON, or a whole dataset (captures + a TOML manifest + a report).

:func:`author_dataset` authors every :class:`AuthoredGrasp` of a dataset (in worker processes when asked,
one object per task, results in input order so the output never depends on the number of workers), keeps
the ones that pass :func:`grasplib.evaluate.check_grasp` (the same validity checks ``grasplib evaluate``
applies: contacts, whole-skin penetration, force closure), counts the rejected ones by reason, and writes
``captures/<grasp>.json`` and ``manifest.toml`` (TOML through ``tomli-w``, so any name is written validly).

Captures are written with :func:`grasplib.capture_json.write_capture_json`, the capture format's writer that
ingest re-exports (the authoring tool's output is an ingest input).
"""
from __future__ import annotations

import logging
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasplib.errors import AuthorError, CaptureError
from grasplib.params import DEFAULT, Params

from ..capture_json import write_capture_json
from ..units import DEG
from .report import AuthorReport

log = logging.getLogger(__name__)

__all__ = [
    "AuthoredGrasp",
    "DatasetReport",
    "author_dataset",
    "check_authored",
    "ingest_problem",
    "toml_text",
    "write_authored_capture",
    "write_manifest",
]


def write_authored_capture(path, hand, q, wrist, date: str = "", subject: str = "authored") -> Path:
    """Write an authored grasp as a ``grasplib-capture`` JSON (one frame; object at the origin).

    Parameters
    ----------
    path : output file
    hand : HandModel (its ``name`` and DOF order go into the file)
    q : (21,) rad ; wrist : (4, 4), hand frame in the object frame (= capture frame)
    date : ISO date; pass a fixed one for reproducible datasets
    """
    q = np.asarray(q, np.float64)
    wrist = np.asarray(wrist, np.float64)
    if q.shape != (hand.n_dof,) or wrist.shape != (4, 4):
        raise CaptureError(f"authored grasp must be q ({hand.n_dof},) and wrist (4, 4), got {q.shape}, "
                           f"{wrist.shape}", path=str(path))
    q, wrist = _rounded(hand, q, wrist)
    return write_capture_json(path, q, hand.dof_names, wrist, angle_units="deg",
                              length_units="m", hand=hand.name, capture_system="grasplib-author",
                              subject=subject, date=date, object=np.eye(4))


def _rounded(hand, q, wrist):
    """The grasp as it reads back from its capture: angles rounded to 1e-6 deg (stable across platforms) and
    kept a hair inside the limits (the round trip through degrees never reads as out of range)."""
    lim = np.asarray(hand.limits, np.float64)
    return np.clip(np.round(q / DEG, 6) * DEG, lim[:, 0] + 1e-7, lim[:, 1] - 1e-7), wrist


def record_problem(hand, q, wrist, report) -> str:
    """Why the grasp cannot become a library record ("" when it can): a record needs at least 3 contact sites
    with a non-degenerate alignment triangle among them (``grasplib.records``), which the validity check,
    counting contact patches of the whole skin, does not ask for."""
    import itertools

    sites = list(report.contact_sites)
    if len(sites) < 3:
        return "sites"
    P = hand.sites(np.asarray(q, np.float64), np.asarray(wrist, np.float64))[0][hand.site_indices(sites)]
    combos = np.array(list(itertools.combinations(range(len(P)), 3)), np.int64)
    a, b, c = P[combos[:, 0]], P[combos[:, 1]], P[combos[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                               np.linalg.norm(a - c, axis=1)]), axis=0)
    ratio = twice_area / np.maximum(longest, 1e-12) ** 2
    return "" if np.any(ratio >= 0.05) else "triangle"  # triangle_is_degenerate's threshold, vectorised


def ingest_problem(hand, q, wrist, report, surface) -> str:
    """Why ingest would refuse the grasp ("" when it takes it): ingest's own contact and triangle rules
    (:func:`grasplib.record_contacts.manual_contacts`, :func:`~grasplib.record_contacts.choose_triangle`) on
    the grasp's contact sites, whose alignment triangle is measured on their closest *surface* points (three
    sites off a line can project onto one). ``q``, ``wrist`` as the capture reads back (:func:`_rounded`)."""
    from ..record_contacts import choose_triangle, manual_contacts

    try:
        choose_triangle(manual_contacts(hand, q, wrist, surface, list(report.contact_sites)))
    except CaptureError as e:
        return "triangle" if "degenerate" in e.message else "sites"
    return ""


def _ingest_key() -> str:
    """Names :func:`ingest_problem`'s rules: its source and grasplib/record_contacts.py's."""
    import hashlib
    import inspect

    from .. import record_contacts as contacts

    h = hashlib.sha256(inspect.getsource(ingest_problem).encode())
    h.update(Path(contacts.__file__).read_bytes())
    return h.hexdigest()[:20]


def check_authored(hand, q, wrist, surface, params: Params = DEFAULT):
    """``grasplib.evaluate.check_grasp`` of an authored grasp as it will be read back from its capture.

    Returns the :class:`grasplib.evaluate.GraspCheck` (``.valid``, ``.failed``).
    """
    from grasplib.evaluate import check_grasp

    q, wrist = _rounded(hand, np.asarray(q, np.float64), np.asarray(wrist, np.float64))
    return check_grasp(hand, q, wrist, surface, params)


@dataclass
class AuthoredGrasp:
    """One grasp of a dataset: the authoring inputs, the result and what goes into the manifest.

    ``labels`` go into the manifest after ``"authored"`` and the posture (e.g. ``type:tripod``,
    ``family:bottle``); ``failed`` is the validity check that rejected it (empty when kept).
    """

    name: str
    object: str
    posture: str
    point: tuple
    approach: tuple
    finger: tuple
    aim: object = "palm"
    region: object = None  #: None (whole), a region name, or {"name": ..., <selector>: ...}
    labels: tuple = ()
    triangle: tuple | None = None
    q: np.ndarray | None = None
    wrist: np.ndarray | None = None
    report: AuthorReport | None = None
    failed: str = ""

    @property
    def ok(self) -> bool:
        return self.report is not None and not self.failed


@dataclass
class DatasetReport:
    """What :func:`author_dataset` did: grasps tried, kept, and rejected by reason."""

    tried: int = 0
    kept: int = 0
    rejected: dict = field(default_factory=dict)  #: reason -> count
    objects: int = 0  #: objects with at least one kept grasp

    def to_dict(self) -> dict:
        return {"tried": self.tried, "kept": self.kept, "invalid_kept": 0,
                "rejected": dict(sorted(self.rejected.items())), "rejected_total": sum(self.rejected.values()),
                "objects": self.objects}


def _grasp_key(g: "AuthoredGrasp") -> list:
    from .postures import POSTURES

    posture = repr(POSTURES.get(g.posture, g.posture))  # its definition: a changed posture is authored again
    return [g.name, posture, list(map(float, g.point)), list(map(float, g.approach)), list(map(float, g.finger)),
            g.aim if isinstance(g.aim, str) else list(map(float, g.aim))]


def _author_params(params: Params) -> dict:
    """The Params an authored pose depends on (the ``author_*`` fields and ``contact_threshold``); the validity
    check's own thresholds are not among them: it runs again on every build."""
    d = params.to_dict()
    return {k: v for k, v in d.items() if k.startswith("author_") or k == "contact_threshold"}


def _cache_key(g: "AuthoredGrasp", params: Params, mesh_id: str) -> str:
    import hashlib
    import json

    blob = json.dumps([mesh_id, _author_params(params), _grasp_key(g)], sort_keys=True, default=float)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _result_to_json(res) -> dict:
    q, wrist, report, failed = res
    if q is None:
        return {"failed": failed}
    return {"q": [float(x) for x in q], "wrist": [[float(x) for x in row] for row in wrist],
            "report": {k: v for k, v in report.to_dict().items() if k != "n_contacts"}, "failed": failed}


def _result_from_json(d: dict):
    """(q, wrist, report, failed) of a cache entry; ``failed`` is the authoring failure (the check's outcome,
    kept beside it under ``"check"``, is read by :func:`_author_object`)."""
    if "q" not in d:
        return None, None, None, d["failed"]
    return (np.asarray(d["q"], np.float64), np.asarray(d["wrist"], np.float64), AuthorReport(**d["report"]),
            d["failed"])


def check_version() -> str:
    """A key naming the validity check as this installation runs it: a SHA-256 over grasplib's sources outside
    ``grasplib/author`` (the check and everything it uses: hand, proximity, evaluate, quality...), this module's
    rounding and record rules, and the numpy, scipy and trimesh versions. Cached check outcomes are reused only
    under the same key, so any change to the check's code (or a library under it) checks every grasp again."""
    global _CHECK_VERSION
    if _CHECK_VERSION is None:
        import hashlib
        import inspect

        import scipy
        import trimesh

        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            rel = f.relative_to(root).as_posix()
            if rel.startswith("author/"):
                continue
            h.update(rel.encode() + b"\0" + f.read_bytes() + b"\0")
        for fn in (_rounded, record_problem, check_authored):
            h.update(inspect.getsource(fn).encode())
        h.update(f"numpy {np.__version__} scipy {scipy.__version__} trimesh {trimesh.__version__}".encode())
        _CHECK_VERSION = h.hexdigest()[:20]
    return _CHECK_VERSION


_CHECK_VERSION: str | None = None


def _check_key(params: Params) -> str:
    import hashlib
    import json

    blob = json.dumps([check_version(), params.to_dict()], sort_keys=True, default=float)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _author_object(task):
    """Author the grasps of one object (a worker task): [(q, wrist, report, failed)] in order.

    With a cache folder, poses already authored for the same mesh, grasp (inputs and posture definition) and
    authoring Params are read back from ``<cache>/<object>.json`` (JSON floats round-trip exactly) and new
    ones are added there, so an interrupted or re-planned build resumes. Each entry also keeps the outcome of
    its validity check under :func:`check_version` and the whole Params: the check runs again whenever its code,
    a library under it or any Params field changed, and is read back otherwise (a resumed or smaller build of
    cached objects then costs no authoring and no checking).
    """
    import json

    from grasplib.hand import load_hand
    from grasplib.proximity import CompoundDistance, SurfaceQuery

    from .closing import author_grasp

    hand_name, obj, mesh_source, grasps, params, cache = task
    mesh_id = getattr(mesh_source, "cache_id", None)
    if mesh_id is None:  # a file: its bytes name it (a regenerated mesh is authored again)
        import hashlib

        mesh_id = hashlib.sha256(Path(mesh_source).read_bytes()).hexdigest()[:20]
    keys = [_cache_key(g, params, mesh_id) for g in grasps]
    done: dict = {}
    path = None if cache is None else Path(cache) / f"{obj}.json"
    if path is not None and path.is_file():
        try:
            done = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            done = {}
    ck, ik = _check_key(params), _ingest_key()

    def needs_check(d):
        if d.get("check", {}).get("key") != ck:
            return True
        return d["check"]["failed"] == "" and d.get("ingest", {}).get("key") != ik

    todo = [i for i, k in enumerate(keys) if k not in done]
    unchecked = [k for k in keys if k in done and "q" in done[k] and needs_check(done[k])]
    hand = mesh = None
    if todo or unchecked:  # else everything is read back: no hand, mesh or surface to build
        hand = load_hand(hand_name) if isinstance(hand_name, str) else hand_name
        mesh = mesh_source() if callable(mesh_source) else _load(mesh_source)
    if todo:
        dist = CompoundDistance(mesh, params.author_sample_density, params.author_field_bound,
                                params.author_field_cell)
    for i in todo:
        g = grasps[i]
        try:
            q, wrist, report = author_grasp(hand, mesh, g.point, g.approach, g.finger, g.posture, params,
                                            distance=dist, aim=g.aim)
            res = (q, wrist, report, "")
        except AuthorError as e:
            res = (None, None, None, f"authoring: {e.message}")
        done[keys[i]] = _result_to_json(res)
    surface = SurfaceQuery(mesh) if mesh is not None else None
    out = []
    checked = False
    for k in keys:
        q, wrist, report, failed = _result_from_json(done[k])
        if q is not None:
            entry = done[k].get("check", {})
            if entry.get("key") == ck:
                failed = entry["failed"]
            else:
                chk = check_authored(hand, q, wrist, surface, params)
                failed = str(chk.failed) if not chk.valid else record_problem(hand, *_rounded(hand, q, wrist),
                                                                              report)
                done[k]["check"] = {"key": ck, "failed": failed}
                checked = True
            if not failed:  # and ingest must take it
                entry = done[k].get("ingest", {})
                if entry.get("key") != ik:
                    entry = done[k]["ingest"] = {"key": ik, "failed": ingest_problem(
                        hand, *_rounded(hand, q, wrist), report, surface)}
                    checked = True
                failed = entry["failed"]
        out.append((q, wrist, report, failed))
    if path is not None and (todo or checked):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({k: done[k] for k in keys}), encoding="utf-8")
        os.replace(tmp, path)
    return out


def _load(path):
    from grasplib.mesh import load_mesh

    return load_mesh(path, units="m")[0]


def author_dataset(out_dir, *, name: str, mesh_root, mesh_files: dict, masses: dict, grasps: list,
                   regions: dict | None = None, hand=None, params: Params | None = None, date: str = "2026-01-01",
                   manifest_mesh_root: str | None = None, description: str = "", progress: bool = False,
                   workers: int = 1, meshes: dict | None = None, cache=None):
    """Author every grasp of a dataset and write ``captures/<grasp>.json`` and ``manifest.toml``.

    Parameters
    ----------
    out_dir : dataset folder (the manifest goes there; captures in ``captures/``)
    name : dataset name
    mesh_root : folder the mesh files are read from now
    mesh_files : {object name: file relative to mesh_root}
    masses : {object name: kg}
    grasps : list of :class:`AuthoredGrasp` (filled in place with q, wrist, report, failed)
    regions : {object name: {region name: selector}} written as ``[[regions]]``
    manifest_mesh_root : the manifest's ``mesh_root`` (default: ``mesh_root`` relative to ``out_dir``);
        ``""`` writes none, so ingest needs ``--mesh-root``
    date : the captures' date (fixed, so a rerun writes identical files)
    workers : processes authoring objects in parallel (1: in this process); the result does not depend on it
    meshes : {object name: picklable callable returning the mesh} to build meshes in the workers instead of
        reading ``mesh_root / mesh_files[name]`` (a ``cache_id`` attribute names it in cache keys)
    cache : folder of per-object results (reused when the object, its grasps and ``params`` are unchanged)

    Returns
    -------
    (kept, report) : the grasps that passed the validity check, in input order, and a :class:`DatasetReport`
    """
    from tqdm import tqdm

    from ..progress import bar_disabled

    out_dir = Path(out_dir)
    mesh_root = Path(mesh_root)
    params = params or DEFAULT
    hand_ref = "default" if hand is None else (hand.name if workers > 1 else hand)
    by_object: dict = {}
    for g in grasps:
        by_object.setdefault(g.object, []).append(g)
    tasks = [(hand_ref, o, (meshes or {}).get(o) or mesh_root / mesh_files[o], gs, params, cache)
             for o, gs in by_object.items()]
    bar = dict(desc=f"authoring {name}", unit="object", total=len(tasks), disable=bar_disabled(progress))
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as ex:
            results = list(tqdm(ex.map(_author_object, tasks, chunksize=1), **bar))
    else:
        results = [_author_object(t) for t in tqdm(tasks, **bar)]
    from grasplib.hand import load_hand

    hand = hand if hand is not None else load_hand("default")
    report = DatasetReport(tried=len(grasps))
    reasons: Counter = Counter()
    for task, res in zip(tasks, results):
        for g, (q, wrist, rep, failed) in zip(task[3], res):
            g.q, g.wrist, g.report, g.failed = q, wrist, rep, failed
    kept = []
    for g in grasps:
        if g.failed:
            reasons[g.failed.split(":")[0]] += 1
            log.info("%s: grasp %s dropped: %s", name, g.name, g.failed)
            continue
        write_authored_capture(out_dir / "captures" / f"{g.name}.json", hand, g.q, g.wrist, date=date)
        kept.append(g)
    report.kept = len(kept)
    report.rejected = dict(reasons)
    report.objects = len({g.object for g in kept})
    if manifest_mesh_root is None:
        manifest_mesh_root = os.path.relpath(mesh_root, out_dir)
    write_manifest(out_dir / "manifest.toml", name=name, kept=kept, mesh_files=mesh_files, masses=masses,
                   regions=regions or {}, manifest_mesh_root=manifest_mesh_root, description=description)
    return kept, report


def _clean(v):
    """A value TOML can hold: numpy scalars and arrays to Python, floats rounded to 1e-6, None dropped."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return round(float(v), 6) + 0.0
    return v


def toml_text(doc: dict, comment: str = "") -> str:
    """TOML text of ``doc`` (tomli-w), with an optional ``#`` comment line first."""
    import tomli_w

    text = tomli_w.dumps(_clean(doc))
    if comment:
        text = "".join(f"# {line}\n" for line in comment.splitlines()) + "\n" + text
    return text


def write_manifest(path, *, name: str, kept: list, mesh_files: dict, masses: dict, regions: dict,
                   manifest_mesh_root: str, description: str = "") -> Path:
    """Write the ingest manifest of a dataset's kept grasps (objects in ``mesh_files`` order)."""
    order = {o: i for i, o in enumerate(mesh_files)}
    used = sorted({g.object for g in kept}, key=order.__getitem__)
    dataset = {"name": name}
    if manifest_mesh_root:
        dataset["mesh_root"] = manifest_mesh_root
    if description:
        dataset["description"] = description
    objects = [{"name": o, "file": str(mesh_files[o]), "units": "m", "mass": float(masses[o])} for o in used]
    region_rows = [{"object": o, "name": rn, "selector": sel} for o in used
                   for rn, sel in regions.get(o, {}).items()]
    grasp_rows = []
    for g in kept:
        row = {"name": g.name, "object": g.object, "capture": f"captures/{g.name}.json", "format": "json",
               "contacts": list(g.report.contact_sites)}
        if g.triangle:
            row["triangle"] = list(g.triangle)
        if g.region is not None:
            row["region"] = g.region
        row["subject"] = "authored"
        row["labels"] = ["authored", g.posture, *[x for x in g.labels if x not in ("authored", g.posture)]]
        grasp_rows.append(row)
    doc = {"dataset": dataset, "objects": objects}
    if region_rows:
        doc["regions"] = region_rows
    doc["grasps"] = grasp_rows
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(toml_text(doc, f"{name}: authored grasps (grasplib author); generated, do not edit by hand"),
                    encoding="utf-8")
    return path


"""What a query returns: ranked :class:`Candidate` grasps, a report per retrieved pose, and the outputs
(candidates.json / candidates.csv / PNG / GLB) and ``explain``.

Every pose the retrieval scored keeps a :class:`PoseReport`: its E^w rank and score, what alignment found,
what each pruning test removed, the clusters, and the candidates it produced (with their refinement and
Q, including those the task-based pruning dropped), so ``explain`` can say where and why a pose fell out.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import QualityLPError
from ..hand import DIGITS
from .tables import write_csv

log = logging.getLogger(__name__)


@dataclass
class Candidate:
    """One grasp of the query object.

    Frames: everything is in the query mesh's frame (metres, radians). ``transform`` carries the source
    pose's object frame onto the query's; ``wrist_pose = transform @ source wrist pose``.
    """

    rank: int  #: 1-based rank by Q among the kept candidates (0 for dropped ones)
    grasp_id: str
    object_id: str
    object_name: str
    source_region: str
    retrieval_rank: int  #: 1-based rank of the source pose by E^w
    Ew: float
    transform: np.ndarray  #: (4, 4)
    wrist_pose: np.ndarray  #: (4, 4)
    joint_angles: np.ndarray  #: (21,) refined, rad
    captured_angles: np.ndarray  #: (21,) the source pose's, rad
    cluster: int  #: cluster index within the pose (-1 when the pose was not clustered)
    cluster_size: int
    n_alignments: int  #: surviving alignments of the source pose
    contact_sites: list  #: site names touching the object after refinement
    contact_points: np.ndarray  #: (c, 3) on the surface
    contact_normals: np.ndarray  #: (c, 3) outward
    pose_contacts_reached: list  #: of the source pose's recorded contact sites, those reached
    pose_contacts_missed: list
    max_penetration: float  #: m, deepest skin point after refinement (whole skin, exact)
    ik_iterations: int
    ik_residual_start: float  #: m, largest targeted residual before refinement (NaN: nothing targeted)
    ik_residual_end: float
    Q: float
    alphas: np.ndarray  #: (t,) per task direction
    binding: int  #: task direction attaining Q (-1: no LP)
    pruned: dict  #: what pruning removed for the source pose (test -> count)
    dropped: str = ""  #: why it was dropped ("" when kept)
    #: the stage that dropped it: "check" (a validity check failed), "quality" (task-based pruning),
    #: "duplicate" (the same grasp as a better candidate), "top" (beyond --top); "" when kept
    dropped_at: str = ""
    failed_check: str = ""  #: the first failing check of grasplib.evaluate.check_grasp ("" when it passed)
    check: dict = field(default_factory=dict)  #: the GraspCheck of the final validity check, as a dict
    wrist_shift: float = 0.0  #: m, wrist translation applied by the settling refinement
    finger_state: list = field(default_factory=list)  #: per finger (thumb..little): touch/free/opened/stuck
    Q_unbounded: bool = False  #: True when the LP was unbounded along every task direction (see Q_rank)
    Q_rank: float = float("nan")  #: the finite ranking key of Q (Q capped at params.quality_cap)
    #: held from below: the palm faces up by more than params.rank_underhand_angle and the wrist is below the
    #: centre of mass; ranked after the others under params.rank_side_tasks (docs/query.md "Ranking")
    underhand: bool = False
    notes: list = field(default_factory=list)
    #: binding direction's tendons, most active first: dicts tendon, activation, force_N, max_force_N, saturated
    tendons: list = field(default_factory=list)
    #: binding direction's contact forces, largest first: dicts site, normal_N, tangential_N, force_N, share
    contact_forces: list = field(default_factory=list)

    def __repr__(self) -> str:  # the dataclass repr prints every array (kilobytes)
        q = "unbounded" if self.Q_unbounded else f"{self.Q:.3g}"
        state = f"#{self.rank}" if not self.dropped else f"dropped at {self.dropped_at or '?'}: {self.dropped}"
        return (f"Candidate({state} {self.object_name} {self.grasp_id[:8]}, Q {q}, penetration "
                f"{self.max_penetration * 1e3:.1f} mm, {len(self.contact_sites)} contacts)")

    def breakdown(self):
        """What limits this grasp in its binding task direction (issue 8): two DataFrames.

        Returns
        -------
        tendons : DataFrame (tendon, activation, force_N, max_force_N, saturated), most active first
        contacts : DataFrame (site, normal_N, tangential_N, force_N, share), largest force first
        """
        import pandas as pd

        return pd.DataFrame(self.tendons), pd.DataFrame(self.contact_forces)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, np.ndarray):
                d[k] = v.tolist()
        for k in ("Ew", "max_penetration", "ik_residual_start", "ik_residual_end", "Q", "Q_rank"):
            d[k] = _finite_or_none(d[k])  # Q = inf is null here beside Q_unbounded = true and a finite Q_rank
        d["alphas"] = [_finite_or_none(a) for a in d["alphas"]]
        return d


def breakdown_fields(quality, hand, sites) -> dict:
    """``tendons`` and ``contact_forces`` of a :class:`Candidate` from its QualityResult (empty without an LP).

    The rows of :meth:`grasplib.quality.QualityResult.breakdown` (its columns, its order: descending and
    stable), those carrying activation or force above 1e-6, built with numpy: the DataFrames cost ~6 ms a
    candidate, a tenth of the whole query (tests/test_query_speed.py checks the rows are the same).

    Parameters
    ----------
    quality : grasplib.quality.QualityResult or None
    hand : HandModel (names of tendons and sites)
    sites : (c,) int, the contact sites given to the LP, in its order
    """
    from ..params import DEFAULT

    if quality is None or quality.binding < 0 or not np.isfinite(quality.Q):
        return {"tendons": [], "contact_forces": []}
    i = int(quality.binding)
    names = list(hand.tendons.names)
    a = np.asarray(quality.activations[i], np.float64)
    P = (np.asarray(quality.max_forces, np.float64) if quality.max_forces is not None
         else np.full(len(a), np.nan))
    if len(names) != len(a):
        raise QualityLPError(f"breakdown: {len(names)} tendon names for {len(a)} tendons")
    on = np.flatnonzero(a > 1e-6)
    on = on[np.argsort(-a[on], kind="stable")]
    tendons = [{"tendon": names[k], "activation": float(a[k]), "force_N": float(a[k] * P[k]),
                "max_force_N": float(P[k]), "saturated": bool(a[k] >= 1.0 - DEFAULT.saturation_tol)} for k in on]

    f = np.asarray(quality.forces[i], np.float64)
    site_names = [hand.site_names[k] for k in sites]
    if len(site_names) != len(f):
        raise QualityLPError(f"breakdown: {len(site_names)} site names for {len(f)} contacts")
    mag = np.linalg.norm(f, axis=1)
    nu = (quality.push_directions if quality.push_directions is not None else np.full((len(f), 3), np.nan))
    fn = np.sum(f * nu, axis=1)
    ft = np.linalg.norm(f - fn[:, None] * nu, axis=1)
    total = mag.sum()
    share = mag / total if total > 0 else np.zeros(len(f))
    on = np.flatnonzero(mag > 1e-6)
    on = on[np.argsort(-mag[on], kind="stable")]
    contacts = [{"site": site_names[k], "normal_N": float(fn[k]), "tangential_N": float(ft[k]),
                 "force_N": float(mag[k]), "share": float(share[k])} for k in on]
    return {"tendons": tendons, "contact_forces": contacts}


@dataclass
class PoseReport:
    """What happened to one library pose in a query."""

    grasp_id: str
    object_id: str
    object_name: str
    region: str
    retrieval_rank: int  #: 1-based by E^w (0 if it was not scored exactly: pre-filter)
    E: float
    Ew: float
    retrieved: bool  #: among the top params.top_poses passed to alignment
    alignment: dict = field(default_factory=dict)  #: align stats (pairs found/tested, triangles, ...)
    pruned: dict = field(default_factory=dict)  #: test -> transforms removed
    survivors: int = 0
    clustered: bool = False
    k: int = 0
    kl: dict = field(default_factory=dict)
    cluster_sizes: list = field(default_factory=list)
    candidates: int = 0
    dropped: int = 0
    valid: int = 0  #: of its candidates, those that passed the check after refinement (before ranking cuts)
    best_Q: float = float("nan")
    note: str = ""
    copies: int = 0  #: library poses that are near-copies of this one, not ranked (params.collapse_copies)

    def __repr__(self) -> str:
        return (f"PoseReport(#{self.retrieval_rank} {self.object_name} {self.grasp_id[:8]}, E^w "
                f"{self.Ew * 100:.3g} cm, {self.survivors} alignments kept, {self.candidates} candidates)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["E"], d["Ew"], d["best_Q"] = (_finite_or_none(d["E"]), _finite_or_none(d["Ew"]),
                                        _finite_or_none(d["best_Q"]))
        d["kl"] = {str(k): _finite_or_none(v) for k, v in d["kl"].items()}
        return d


def _breakdown_lines(c: "Candidate", n: int = 5) -> list:
    """Explain lines: which tendons saturate and which contacts carry force in the binding direction."""
    if not c.tendons and not c.contact_forces:
        return []
    sat = [t["tendon"] for t in c.tendons if t.get("saturated")]
    active = ", ".join(f"{t['tendon']} {t['activation']:.2f}" for t in c.tendons[:n])
    forces = ", ".join(f"{f['site']} {f['force_N']:.3g} N" for f in c.contact_forces[:n])
    return [f"    binding direction {c.binding}: saturated tendons: {', '.join(sat) or 'none'}; "
            f"most active: {active or 'none'}",
            f"    contacts carrying force: {forces or 'none'}"
            + (f" (+{len(c.contact_forces) - n} more)" if len(c.contact_forces) > n else "")]


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class QueryResult:
    """The outcome of one query.

    Attributes
    ----------
    candidates : list of Candidate, best Q first (only those kept by task-based pruning)
    dropped : list of Candidate with Q <= params.min_quality (kept for ``explain``)
    poses : list of PoseReport, in retrieval order (every pose scored)
    meta : query metadata: mesh, region, task, params hash and params, seed, timings (s) per stage
    reason : why there are no candidates ("" when there are)
    """

    candidates: list
    dropped: list
    poses: list
    meta: dict
    reason: str = ""
    shape: object = field(default=None, repr=False)  #: the QueryShape (mesh) for rendering
    hands: dict = field(default_factory=dict, repr=False)  #: grasp id -> HandModel of its source pose

    def __len__(self) -> int:
        return len(self.candidates)

    def __repr__(self) -> str:  # e.g. QueryResult(spray.obj: 5 candidates, best Q 1.76 softball, 8 dropped)
        mesh = Path(str(self.meta.get("mesh", "<mesh>"))).name
        if not self.candidates:
            return f"QueryResult({mesh}: no candidates, {len(self.dropped)} dropped: {self.reason or '?'})"
        best = self.candidates[0]
        q = "unbounded" if best.Q_unbounded else f"{best.Q:.3g}"
        return (f"QueryResult({mesh}: {len(self.candidates)} candidate{'s' if len(self.candidates) != 1 else ''}, "
                f"best Q {q} {best.object_name}, {len(self.dropped)} dropped)")

    # ------------------------------------------------------------------ tables
    def to_frame(self):
        """One row per kept candidate: rank, source, Q, contacts, penetration, wrist position."""
        import pandas as pd

        return pd.DataFrame(self._candidate_rows(), columns=_CANDIDATE_COLUMNS)

    def _candidate_rows(self) -> list[dict]:
        rows = []
        for c in self.candidates:
            rows.append({
                "rank": c.rank, "grasp_id": c.grasp_id, "object": c.object_name, "region": c.source_region,
                "retrieval_rank": c.retrieval_rank, "Ew": c.Ew, "Q": c.Q, "Q_unbounded": c.Q_unbounded,
                "Q_rank": c.Q_rank, "epsilon": (c.check or {}).get("epsilon"),
                "n_patches": (c.check or {}).get("n_patches"), "wrist_shift": c.wrist_shift, "binding": c.binding,
                "cluster": c.cluster, "cluster_size": c.cluster_size, "n_alignments": c.n_alignments,
                "n_contacts": len(c.contact_sites), "pose_contacts_reached": len(c.pose_contacts_reached),
                "pose_contacts_missed": len(c.pose_contacts_missed), "max_penetration": c.max_penetration,
                "ik_iterations": c.ik_iterations, "ik_residual_end": c.ik_residual_end,
                "wrist_x": c.wrist_pose[0, 3], "wrist_y": c.wrist_pose[1, 3], "wrist_z": c.wrist_pose[2, 3],
                "saturated_tendons": " ".join(t["tendon"] for t in c.tendons if t.get("saturated")),
            })
        return rows

    def poses_frame(self):
        """One row per scored pose (the retrieval ranking with what each later stage did)."""
        import pandas as pd

        return pd.DataFrame(self._pose_rows())

    def _pose_rows(self) -> list[dict]:
        rows = []
        for p in self.poses:
            rows.append({"retrieval_rank": p.retrieval_rank, "grasp_id": p.grasp_id, "object": p.object_name,
                         "E": p.E, "Ew": p.Ew, "retrieved": p.retrieved,
                         "triangles": p.alignment.get("kept", 0), **{f"pruned_{k}": v for k, v in p.pruned.items()},
                         "survivors": p.survivors, "k": p.k, "candidates": p.candidates, "dropped": p.dropped,
                         "valid": p.valid,
                         "best_Q": p.best_Q})
        return rows

    def to_dict(self) -> dict:
        """The result as the JSON document ``candidates.json`` holds (format ``grasplib-query``).

        Returns
        -------
        dict
            ``format``, ``version``, ``meta``, ``reason``, ``candidates``, ``dropped``, ``poses`` (arrays as lists).
        """
        return {"format": "grasplib-query", "version": 1, "meta": self.meta, "reason": self.reason,
                "candidates": [c.to_dict() for c in self.candidates],
                "dropped": [c.to_dict() for c in self.dropped],
                "poses": [p.to_dict() for p in self.poses]}

    # ------------------------------------------------------------------ explain
    def find_pose(self, key: str) -> PoseReport:
        """The report of a pose by grasp id prefix or source object name.

        Parameters
        ----------
        key : str
            A grasp id prefix, or an object name (exact, then as a substring; case-insensitive).

        Returns
        -------
        PoseReport
            The one matching pose (``QueryError`` when none or several match).
        """
        from ..errors import QueryError

        key = str(key)
        hits = [p for p in self.poses if p.grasp_id.startswith(key)]
        if not hits:
            hits = [p for p in self.poses if p.object_name.lower() == key.lower()]
        if not hits:
            hits = [p for p in self.poses if key.lower() in p.object_name.lower()]
        if len(hits) != 1:
            names = ", ".join(f"{p.object_name} ({p.grasp_id[:8]})" for p in (hits or self.poses)[:20])
            raise QueryError(f"pose {key!r} matches {len(hits)} poses of this query; "
                             f"{'candidates' if hits else 'poses'}: {names}")
        return hits[0]

    def explain(self, key: str) -> str:
        """Where and why a pose fell out (or how it fared): retrieval, alignment, pruning, clusters,
        refinement, Q.

        Parameters
        ----------
        key : str
            A grasp id prefix or an object name (see :meth:`find_pose`).

        Returns
        -------
        str
            Several lines of text, one per stage.
        """
        p = self.find_pose(key)
        n_poses = len(self.poses)
        top = self.meta.get("params", {}).get("top_poses", "?")
        lines = [f"pose {p.grasp_id} (grasp of {p.object_name!r}, region {p.region!r})"]
        rank = f"#{p.retrieval_rank} of {n_poses}" if p.retrieval_rank else "not scored exactly (pre-filter)"
        n_ret = self.meta.get("n_retrieved", top)
        copies = f" (for itself and {p.copies} near-copies)" if p.copies else ""
        lines.append(f"  retrieval: E^w = {p.Ew * 100:.4g} cm (E = {p.E * 100:.4g} cm), rank {rank}{copies}; "
                     + ("passed to alignment" if p.retrieved else
                        f"not retrieved (the adaptive retrieval stopped after {n_ret} poses, batches of "
                        f"{top}): stops here"))
        if p.retrieved:
            a = p.alignment
            lines.append(f"  alignment: {a.get('pairs_found', 0)} feature pairs match an edge of the alignment "
                         f"triangle, {a.get('pairs_tested', 0)} tested, {a.get('triangles_tested', 0)} test "
                         f"triangles, {a.get('accepted', 0)} accepted ({a.get('unique', 0)} distinct), "
                         f"{a.get('kept', 0)} kept")
            pr = ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in p.pruned.items())
            lines.append(f"  pruning: removed {pr}; {p.survivors} survive")
            if p.survivors == 0:
                lines.append("  -> no transform survived pruning: the pose yields no candidate")
            elif p.clustered:
                kl = ", ".join(f"KL({k})={v:.3g}" for k, v in p.kl.items())
                lines.append(f"  clustering: k = {p.k} ({kl}); cluster sizes {p.cluster_sizes}")
            else:
                lines.append(f"  clustering: {p.survivors} alignment(s), not clustered (<= "
                             f"{self.meta.get('params', {}).get('cluster_min_alignments', '?')}): each goes on")
            for c in self.candidates + self.dropped:
                if c.grasp_id != p.grasp_id:
                    continue
                state = f"rank {c.rank}" if not c.dropped else f"dropped: {c.dropped}"
                q = f"unbounded (ranked as {c.Q_rank:g})" if c.Q_unbounded else f"{c.Q:.4g}"
                fingers = ", ".join(f"{f} {s}" for f, s in zip(DIGITS,
                                                               c.finger_state))
                ch = c.check or {}
                lines.append(
                    f"  candidate (cluster {c.cluster}, {c.cluster_size} members): IK {c.ik_iterations} it, "
                    f"residual {_cm(c.ik_residual_start)} -> {_cm(c.ik_residual_end)} cm; settling: wrist "
                    f"moved {c.wrist_shift * 1e3:.1f} mm, fingers {fingers or '-'}; check: penetration "
                    f"{c.max_penetration * 1e3:.2f} mm, {ch.get('n_contacts', '-')} segments, "
                    f"{ch.get('n_patches', '-')} patches, thumb "
                    f"{'opposing' if ch.get('thumb_opposes') else 'touching' if ch.get('thumb_contact') else 'off'}"
                    f", {'force closure' if ch.get('force_closure') else 'no force closure'}; Q = {q}; {state}")
                lines.extend(_breakdown_lines(c))
        if p.note:
            lines.append(f"  note: {p.note}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ files
    def save(self, out_dir, render: bool = True, n_render: int | None = None) -> dict:
        """Write candidates.json, candidates.csv, poses.csv and (``render``) a PNG per candidate and a GLB
        into ``out_dir``.

        Parameters
        ----------
        out_dir : str or Path
            The output folder (created).
        render : bool
            Also draw the pictures and the GLB scene.
        n_render : int, optional
            Candidates drawn at most (default every candidate).

        Returns
        -------
        dict
            Kind -> path of every file written.

        Returns a dict of kind -> path (``"png"`` -> list of paths). The seconds spent are added to
        ``meta["timings"]`` as ``write`` (the tables) and ``pictures`` (PNGs and GLB), after ``total`` (the
        query's own time, which they are not part of).
        """
        t0 = time.perf_counter()
        timings = self.meta.setdefault("timings", {})
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {}
        p = out / "candidates.json"
        p.write_text(json.dumps(self.to_dict(), indent=1, default=_json_default))
        paths["json"] = p
        p = out / "candidates.csv"
        # the tables with the csv module, spelled as pandas' to_csv spells them (pandas is not imported here)
        paths["csv"] = write_csv(p, self._candidate_rows(), _CANDIDATE_COLUMNS)
        paths["poses_csv"] = write_csv(out / "poses.csv", self._pose_rows())
        # the quality breakdown of every kept candidate, in its binding direction (long format)
        for kind, attr in (("tendons_csv", "tendons"), ("contact_forces_csv", "contact_forces")):
            rows = [{**row, "rank": c.rank} for c in self.candidates for row in getattr(c, attr)]
            cols = [*dict.fromkeys(k for r in rows for k in r if k != "rank"), "rank"]
            paths[kind] = write_csv(out / f"{attr}.csv", rows, cols)
        timings["write"] = time.perf_counter() - t0
        if render and self.candidates and self.shape is not None and self.shape.mesh is not None:
            t0 = time.perf_counter()
            paths.update(self._render(out, n_render))
            timings["pictures"] = time.perf_counter() - t0
        return paths

    def _render(self, out: Path, n_render: int | None) -> dict:
        try:
            from .. import render
        except ImportError as e:  # render is optional at run time: the tables are the result
            log.warning("no pictures: grasplib.render unavailable (%s)", e)
            return {}
        from concurrent.futures import ThreadPoolExecutor

        from ..hand import HandModel
        from ..params import resolve_workers

        hands = self.hands
        cands = self.candidates[: n_render or len(self.candidates)]
        mesh = self.shape.mesh
        jobs = [(c, hands.get(c.grasp_id)) for c in cands]
        jobs = [(c, h) for c, h in jobs if isinstance(h, HandModel)]
        # the pictures in threads (the z-buffer's numpy passes and Pillow's resize and PNG encoding release the
        # GIL): each picture depends on its candidate alone, so the files are those of a loop
        workers = resolve_workers(int(self.meta.get("params", {}).get("workers", 0)))
        with ThreadPoolExecutor(max_workers=max(1, min(workers, len(jobs) + 1)),
                                thread_name_prefix="grasplib-render") as ex:
            futures = [ex.submit(render.render_grasp_png, out / f"candidate_{c.rank:02d}_{_slug(c.object_name)}.png",
                                 h, c.joint_angles, c.wrist_pose, mesh=mesh, contacts=c.contact_sites,
                                 title=f"#{c.rank}: {c.object_name} grasp, Q = {c.Q:.3g}") for c, h in jobs]
            glb = None
            if cands and isinstance(hands.get(cands[0].grasp_id), HandModel):
                best = cands[0]
                others = [(c.joint_angles, c.wrist_pose, (0.55, 0.65, 0.9, 0.35)) for c in cands[1:]
                          if hands.get(c.grasp_id) is hands.get(best.grasp_id)]
                glb = ex.submit(render.export_grasp_glb, out / "candidates.glb", hands[best.grasp_id],
                                best.joint_angles, best.wrist_pose, mesh=mesh, contacts=best.contact_sites,
                                candidates=others)
            paths = {"png": [f.result() for f in futures]}
            if glb is not None:
                paths["glb"] = glb.result()
        return paths


#: the columns of candidates.csv (QueryResult.to_frame), in order
_CANDIDATE_COLUMNS = ["rank", "grasp_id", "object", "region", "retrieval_rank", "Ew", "Q", "Q_unbounded", "Q_rank",
                      "epsilon", "n_patches", "wrist_shift", "binding", "cluster",
                      "cluster_size", "n_alignments", "n_contacts", "pose_contacts_reached", "pose_contacts_missed",
                      "max_penetration", "ik_iterations", "ik_residual_end", "wrist_x", "wrist_y", "wrist_z",
                      "saturated_tendons"]

def _cm(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x * 100:.2g}"


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in s)[:40] or "pose"


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return _finite_or_none(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

"""Every metric of a set of grasps, with its protocol: the table, the JSON summary and the picture that
``grasplib evaluate`` writes.

:func:`evaluate_grasps` takes :class:`GraspInput` rows (a hand, joint angles, a wrist pose, an object) and
returns an :class:`Evaluation`: one row per grasp (penetration both ways, solid intersection volume,
contacts per segment, patches, thumb opposition, Ferrari–Canny ε, the tendon Q, the MuJoCo hold test,
``valid`` and the first failing check) plus the protocol (units, thresholds, friction, pitch, steps) and a
summary (counts, medians, rates). The numbers are deterministic: the same grasps give the same table.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GrasplibError
from ..params import DEFAULT, Params
from .check import CHECKS, check_grasp
from .penetration import solid_intersection_volume

log = logging.getLogger(__name__)

__all__ = [
    "EvalObject",
    "Evaluation",
    "EvaluationError",
    "GraspInput",
    "evaluate_grasps",
    "metric_protocol",
    "tendon_quality",
]


class EvaluationError(GrasplibError):
    """Grasps cannot be evaluated as asked (missing input, unreadable query result...)."""


@dataclass
class GraspInput:
    """One grasp to evaluate (object frame, SI units).

    Attributes
    ----------
    label : a name for the row (e.g. "rank 1: mug" or a grasp id)
    hand : HandModel
    q : (21,) rad
    wrist : (4, 4) hand frame in the object frame
    object_key : key into the ``objects`` mapping of :func:`evaluate_grasps`
    Q : the tendon quality already known (e.g. from the query), or None to compute it here
    extra : more columns for the table (rank, grasp id, source object, ...)
    """

    label: str
    hand: object
    q: np.ndarray
    wrist: np.ndarray
    object_key: str
    Q: float | None = None
    extra: dict = field(default_factory=dict)


@dataclass
class EvalObject:
    """An object: its mesh (metres), mass (kg, NaN unknown) and name; the SurfaceQuery is built on demand."""

    name: str
    mesh: object
    mass: float = float("nan")
    _surface: object = None

    @property
    def surface(self):
        from ..proximity import SurfaceQuery

        if self._surface is None:
            self._surface = SurfaceQuery(self.mesh)
        return self._surface


def metric_protocol(params: Params, task: str, physics: bool, volume: bool) -> dict:
    """The protocol of every metric, as written into the summary JSON."""
    from .physics import protocol as sim_protocol

    p = {
        "units": {"length": "mm in the table (m in the API)", "volume": "cm^3", "angles": "degrees",
                  "epsilon": "fraction of a unit total normal force (L1 grasp wrench space)"},
        "frame": "object frame of the mesh as loaded (metres)",
        "penetration": {"definition": "max of (a) object surface grid points inside hand capsules, depth = "
                                      "radius - distance to the capsule axis, grid covering radius "
                                      f"{params.eval_surface_spacing * 1e3:g} mm + every vertex; (b) capsule "
                                      "axis points inside the object, depth = radius - signed distance, "
                                      f"every {params.eval_skin_spacing * 1e3:g} mm",
                        "valid_max_mm": params.valid_penetration * 1e3},
        "contacts": {"definition": f"object grid points within {params.contact_threshold * 1e3:g} mm of the "
                                   "hand skin, per hand segment (count of grid points)",
                     "patches": f"connected components, link {params.eval_patch_link * 1e3:g} mm, same or "
                                "parent/child segment only",
                     "thumb_opposition_deg": math.degrees(params.eval_thumb_opposition),
                     "valid_min_segments": params.valid_min_contacts,
                     "valid_min_patches": params.valid_min_patches},
        "force_closure": {"friction": params.eval_friction, "cone_edges": params.eval_cone_edges,
                          "contacts": f"<= {params.eval_patch_points} per patch, <= {params.eval_max_contacts} "
                                      "in all (deepest, then farthest-point)",
                          "torque_scale": "max distance from the centre of mass to a vertex",
                          "test": "LP: the origin strictly inside the primitive wrenches' hull"},
        "tendon_Q": {"definition": "grasplib.quality LP (paper Eqs. 9-18), sites within contact_threshold",
                     "task": task, "friction": params.friction, "pyramid_sides": params.pyramid_sides,
                     "source": "the query's Q for query candidates, else computed in the object frame"},
        "valid": "all of: " + ", ".join(CHECKS) + (" and the hold test" if physics else ""),
        "checks_order": list(CHECKS),
    }
    if volume:
        p["intersection_volume"] = {"definition": "voxel centres inside a hand capsule and inside the solid "
                                                  "object (exact signed distance), count x pitch^3",
                                    "pitch_mm": params.eval_voxel_pitch * 1e3}
    if physics:
        p["hold_test"] = sim_protocol(params) | {"directions": f"the force directions of task {task!r}"}
    return p


def tendon_quality(hand, q, wrist, obj: EvalObject, task, params: Params) -> float:
    """The tendon Q (grasplib.quality) of a grasp with the sites within ``contact_threshold`` as contacts.

    ``task``: a :class:`~grasplib.tasks.Task` in the object frame. NaN when the LP fails, 0 without contacts.
    """
    from ..errors import QualityLPError
    from ..mesh import centre_of_mass
    from ..quality import grasp_quality

    pos, _ = hand.sites(q, wrist)
    sd, closest, _, nrm = obj.surface.signed_distance(pos, return_closest=True, normals="contact")
    sites = np.flatnonzero(sd <= params.contact_threshold)
    if len(sites) == 0:
        return 0.0
    J = hand.site_jacobian(q, wrist, sites=sites)
    try:
        res = grasp_quality(closest[sites], nrm[sites], J, hand.tendons, task, params,
                            com=centre_of_mass(obj.mesh), is_palm=np.asarray(hand.site_is_palm)[sites],
                            strict=False)
    except QualityLPError as e:
        log.warning("tendon Q failed: %s", e)
        return float("nan")
    return float(res.Q)


@dataclass
class Evaluation:
    """The evaluation of a set of grasps (:func:`evaluate_grasps`).

    Attributes
    ----------
    frame : pandas.DataFrame
        One row per grasp: every metric (mm, cm³, dimensionless ε and Q) and the validity verdict.
    protocol : dict
        How each metric was measured (thresholds, spacings, simulator settings).
    summary : dict
        Counts and medians over the grasps.
    checks : list of GraspCheck
        The validity check of each row.
    holds : list of HoldResult or None
        The MuJoCo hold test of each row (None when not run).
    """

    frame: object
    protocol: dict
    summary: dict
    checks: list = field(default_factory=list, repr=False)  #: GraspCheck per row
    holds: list = field(default_factory=list, repr=False)  #: HoldResult (or None) per row

    def __repr__(self) -> str:  # the dataclass repr prints the whole frame
        s = self.summary
        return f"Evaluation({s.get('n_grasps', len(self.frame))} grasps, {s.get('n_valid', '?')} valid)"

    def save(self, out_dir, png: bool = True, stem: str = "evaluation") -> dict:
        """Write ``<stem>.csv``, ``<stem>.parquet``, ``<stem>.json`` (protocol + summary + per-grasp hold
        details) and ``<stem>.png``.

        Parameters
        ----------
        out_dir : str or Path
            The output folder (created).
        png : bool
            Also draw the summary picture.
        stem : str
            File name stem.

        Returns
        -------
        dict
            Kind -> path of every file written.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {}
        p = out / f"{stem}.csv"
        self.frame.to_csv(p, index=False)
        paths["csv"] = p
        p = out / f"{stem}.parquet"
        try:
            self.frame.to_parquet(p, index=False)
            paths["parquet"] = p
        except (ImportError, ValueError) as e:  # pyarrow is a dependency; say so rather than fail the run
            log.warning("no parquet written: %s", e)
        holds = [None if h is None else {"directions": h.directions.tolist(),
                                         "translation_mm": h.translation_mm.tolist(),
                                         "rotation_deg": h.rotation_deg.tolist(), "held": h.held.tolist(),
                                         "squeezed_capsules": h.squeezed} for h in self.holds]
        doc = {"format": "grasplib-evaluation", "version": 1, "protocol": self.protocol, "summary": self.summary,
               "grasps": [{"label": lab, "hold": h} for lab, h in zip(self.frame["label"], holds)]}
        p = out / f"{stem}.json"
        p.write_text(json.dumps(doc, indent=1, default=_json_default))
        paths["json"] = p
        if png and len(self.frame):
            paths["png"] = self.plot(out / f"{stem}.png")
        return paths

    def plot(self, path) -> Path:
        """One row per grasp, four panels: penetration (mm, limit marked), contact patches (limit marked),
        Ferrari–Canny ε and the hold test's largest displacement (mm, limit marked); red = fails.

        Parameters
        ----------
        path : str or Path
            The PNG to write.

        Returns
        -------
        Path
            ``path``.
        """
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        f = self.frame
        n = len(f)
        y = np.arange(n)
        labels = [str(x)[:28] for x in f["label"]]
        cols = [("max_penetration_mm", "penetration (mm)", self.protocol["penetration"]["valid_max_mm"], "max"),
                ("n_patches", "contact patches", self.protocol["contacts"]["valid_min_patches"], "min"),
                ("epsilon", "Ferrari-Canny eps", None, None)]
        if "hold_max_translation_mm" in f:
            cols.append(("hold_max_translation_mm", "hold: displacement (mm)",
                         self.protocol["hold_test"]["max_translation_mm"], "max"))
        fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols) + 2.0, 0.32 * n + 1.6), sharey=True,
                                 squeeze=False)
        for ax, (col, title, limit, kind) in zip(axes[0], cols):
            v = np.asarray(f[col], np.float64)
            if kind == "max":
                bad = ~(v <= limit)
            elif kind == "min":
                bad = ~(v >= limit)
            else:
                bad = ~(v > 0)
            shown = np.where(np.isfinite(v), v, 0.0)
            if col == "hold_max_translation_mm":
                shown = np.minimum(shown, 5 * limit)  # a dropped object flies metres: clip the bar
            ax.barh(y, shown, color=np.where(bad, "#d62728", "#2ca02c"))
            if limit is not None:
                ax.axvline(limit, color="k", lw=0.8, ls="--")
            ax.set_title(title, fontsize=9)
            ax.tick_params(labelsize=7)
        axes[0, 0].set_yticks(y)
        axes[0, 0].set_yticklabels(labels)
        axes[0, 0].invert_yaxis()
        s = self.summary
        fig.suptitle(f"{s['n_grasps']} grasps: {s['n_valid']} valid (checks{' + hold' if 'n_held' in s else ''})",
                     fontsize=10)
        fig.tight_layout()
        path = Path(path)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def evaluate_grasps(grasps, objects: dict, params: Params = DEFAULT, task: str = "hold", *,
                    physics: bool = True, volume: bool = True, progress: bool = False) -> Evaluation:
    """Every metric of every grasp (see the module docstring; protocol in :func:`metric_protocol`).

    Parameters
    ----------
    grasps : iterable of :class:`GraspInput`
    objects : {object_key: EvalObject}
    params : Params (thresholds ``valid_*``, ``eval_*``, ``contact_threshold``, ``friction``...)
    task : built-in task name (tendon Q and the hold test's directions)
    physics : run the MuJoCo hold test (needs the object's mass; ``SimulationError`` without mujoco)
    volume : measure the solid intersection volume (``eval_voxel_pitch``)
    progress : a tqdm bar

    Returns
    -------
    Evaluation
    """
    import pandas as pd
    from tqdm import tqdm

    from ..progress import bar_disabled
    from ..tasks import builtin_task
    from .physics import hold_test

    grasps = list(grasps)
    rows, checks, holds = [], [], []
    for g in tqdm(grasps, desc="evaluate", unit="grasp", disable=bar_disabled(progress)):
        obj = objects[g.object_key]
        q = np.asarray(g.q, np.float64)
        W = np.asarray(g.wrist, np.float64)
        chk = check_grasp(g.hand, q, W, obj.surface, params)
        row = {"label": g.label, **g.extra, "object": obj.name,
               "max_penetration_mm": chk.max_penetration * 1e3,
               "object_in_hand_mm": chk.object_penetration * 1e3, "hand_in_object_mm": chk.skin_penetration * 1e3}
        if volume:
            row["intersection_volume_cm3"] = solid_intersection_volume(
                g.hand, q, W, obj.surface, float(params.eval_voxel_pitch)) * 1e6
        row.update({"n_contacts": chk.n_contacts, "n_patches": chk.n_patches, "thumb_contact": chk.thumb_contact,
                    "thumb_opposes": chk.thumb_opposes,
                    "thumb_angle_deg": math.degrees(chk.thumb_angle) if math.isfinite(chk.thumb_angle) else np.nan,
                    "force_closure": chk.force_closure, "epsilon": chk.epsilon})
        mass = obj.mass if np.isfinite(obj.mass) else None
        t = builtin_task(task, mass, params)
        row["tendon_Q"] = float(g.Q) if g.Q is not None else tendon_quality(g.hand, q, W, obj, t, params)
        row["checks_valid"] = chk.valid
        row["failed"] = chk.failed or ""
        hold = None
        if physics:
            if mass is None:
                row["hold_success"] = None
                log.warning("%s: no mass for %s: hold test skipped", g.label, obj.name)
            else:
                hold = hold_test(g.hand, q, W, obj.mesh, mass, t, params)
                row["hold_success"] = hold.success
                row["hold_max_translation_mm"] = float(np.max(hold.translation_mm))
                row["hold_max_rotation_deg"] = float(np.max(hold.rotation_deg))
                if chk.valid and not hold.success:
                    row["failed"] = "hold"
        row["valid"] = bool(chk.valid and (not physics or bool(row.get("hold_success"))))
        for seg in g.hand.segment_names:
            row[f"contacts_{seg}"] = int(chk.contacts_per_segment.get(seg, 0))
        rows.append(row)
        checks.append(chk)
        holds.append(hold)
    frame = pd.DataFrame(rows)
    prot = metric_protocol(params, task, physics, volume)
    return Evaluation(frame, prot, _summary(frame, physics), checks, holds)


def _summary(f, physics: bool) -> dict:
    n = len(f)
    if n == 0:
        return {"n_grasps": 0, "n_valid": 0}

    def med(col):
        v = np.asarray(f[col], np.float64)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else None

    s = {"n_grasps": n, "n_valid": int(f["valid"].sum()), "n_checks_valid": int(f["checks_valid"].sum()),
         "median_max_penetration_mm": med("max_penetration_mm"),
         "max_max_penetration_mm": float(np.max(f["max_penetration_mm"])),
         "force_closure_rate": float(np.mean(f["force_closure"])), "median_epsilon": med("epsilon"),
         "median_tendon_Q": med("tendon_Q"),
         "failed": {k: int(v) for k, v in f["failed"].value_counts().items() if k}}
    if "intersection_volume_cm3" in f:
        s["median_intersection_volume_cm3"] = med("intersection_volume_cm3")
    if physics and "hold_success" in f:
        done = f["hold_success"].dropna()
        s["n_held"] = int(done.astype(bool).sum())
        s["n_hold_tested"] = len(done)
    return s

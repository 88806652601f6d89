"""Similarity analytics: the pose × object matrices of E (Eq. 1) and E^w (Eq. 3) (paper §13.1, Figs. 17-20).

Rows are objects: the library's own objects, each restricted to the region its grasps use (one row per
distinct object region), then any query meshes (whole or a selected part). Columns are the library's poses
in library order. ``E[row, pose]`` is the distance of the pose's features to the row's features, in metres.

Discrimination (library rows only): within a row, poses are ranked by distance (1 = closest); the row's
*own* poses are those captured on that object region (``own_by="region"``, the paper's one-grasp-per-object
case) or on that object in any region (``own_by="object"``, for libraries with several grasps per object).
Reported per row: the rank of its best own pose, top-1 and top-3 hits; overall: top-1 / top-3 accuracy and
the mean reciprocal rank, for E and E^w side by side.

Groups: objects the matrix confuses. The confusion distance of rows a and b is the mean over the two
directions of ``M[a, own(b)] / M[a, own(a)] − 1`` (how much farther the other's pose is than one's own),
floored at 0; average-linkage clustering cut at ``threshold`` (default 0.25: within 25 %) gives the groups.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from .errors import QueryError
from .indexdata import QueryFeatures, load_index
from .params import DEFAULT, Params

if TYPE_CHECKING:
    from .query.retrieval import LibraryIndex

log = logging.getLogger(__name__)


@dataclass
class SimilarityResult:
    """The matrices and labels; rows = objects (y), columns = poses (x).

    Attributes
    ----------
    E, Ew : DataFrame (rows × poses), metres; index = row labels, columns = pose labels
    rows : DataFrame per row: ``label``, ``kind`` ("library" or "query"), ``object_id``, ``region``, ``source``
    poses : DataFrame per pose: ``label``, ``grasp_id``, ``object_id``, ``region``, ``object_name``
    """

    E: pd.DataFrame
    Ew: pd.DataFrame
    rows: pd.DataFrame
    poses: pd.DataFrame
    timings: dict = field(default_factory=dict)
    #: a row's own poses: those of its object region ("region") or of its object, any region ("object")
    own_by: str = "region"
    #: the parameters the matrices were computed with (``similarity_group_threshold`` cuts the groups)
    params: Params = DEFAULT

    # --- discrimination ------------------------------------------------------------------------------
    def _own(self) -> list[np.ndarray]:
        if self.own_by not in ("region", "object"):
            raise ValueError(f"own_by must be 'region' or 'object', got {self.own_by!r}")
        by_object = self.own_by == "object"
        keys = list(zip(self.poses.object_id, self.poses.region))
        return [np.flatnonzero([k[0] == r.object_id and (by_object or k[1] == r.region) for k in keys])
                if r.kind == "library" else np.zeros(0, np.int64) for r in self.rows.itertuples()]

    def discrimination(self) -> pd.DataFrame:
        """Per library row: rank of its best own pose by E and E^w (1 = best), top-1/top-3 hits."""
        own = self._own()
        out = []
        for i, r in enumerate(self.rows.itertuples()):
            if r.kind != "library" or len(own[i]) == 0:
                continue
            rec = {"object": r.label}
            for name, M in (("E", self.E), ("Ew", self.Ew)):
                row = M.to_numpy()[i]
                best_own = row[own[i]].min()
                rank = int(np.count_nonzero(row < best_own)) + 1
                rec[f"rank_{name}"] = rank
                rec[f"top1_{name}"] = rank == 1
                rec[f"top3_{name}"] = rank <= 3
                rec[f"own_{name}"] = float(best_own)
                rec[f"best_pose_{name}"] = self.poses.label.iloc[int(np.argmin(row))]
            out.append(rec)
        return pd.DataFrame(out)

    def summary(self) -> dict:
        """Top-1 / top-3 accuracy and mean reciprocal rank for E and E^w, plus the groups."""
        d = self.discrimination()
        s = {"n_objects": int(len(d)), "n_poses": int(len(self.poses))}
        for name in ("E", "Ew"):
            if len(d):
                s[f"top1_{name}"] = float(d[f"top1_{name}"].mean())
                s[f"top3_{name}"] = float(d[f"top3_{name}"].mean())
                s[f"mrr_{name}"] = float((1.0 / d[f"rank_{name}"]).mean())
            s[f"groups_{name}"] = self.groups(weighted=name == "Ew")
        return s

    def groups(self, weighted: bool = True, threshold: float | None = None) -> list[list[str]]:
        """Groups of library rows the matrix confuses (size >= 2), by average linkage (module docstring)."""
        from scipy.cluster.hierarchy import fcluster, linkage
        from scipy.spatial.distance import squareform

        M = (self.Ew if weighted else self.E).to_numpy()
        own = self._own()
        lib = [i for i, r in enumerate(self.rows.itertuples()) if r.kind == "library" and len(own[i])]
        if len(lib) < 2:
            return []
        own_score = np.array([M[i, own[i]].min() for i in lib])
        # C[a, b]: M[a, own(b)] / M[a, own(a)] - 1
        C = np.array([[M[a, own[b]].min() for b in lib] for a in lib]) / np.maximum(own_score[:, None], 1e-12) - 1
        dist = np.maximum((C + C.T) / 2, 0.0)
        np.fill_diagonal(dist, 0.0)
        Z = linkage(squareform(dist, checks=False), method="average")
        threshold = self.params.similarity_group_threshold if threshold is None else threshold
        labels = fcluster(Z, t=threshold, criterion="distance")
        names = [self.rows.label.iloc[i] for i in lib]
        groups = [[n for n, c in zip(names, labels) if c == k] for k in np.unique(labels)]
        return sorted([g for g in groups if len(g) > 1], key=lambda g: names.index(g[0]))

    # --- output --------------------------------------------------------------------------------------
    def save(self, out_dir, weighted: bool | None = None) -> dict:
        """Write CSV and Parquet tables and heatmap PNGs; returns {what: path}.

        ``weighted``: None writes both heatmaps, True only E^w, False only E (tables always hold both).
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, M in (("E", self.E), ("Ew", self.Ew)):
            cm = M * 100.0  # tables in cm: the paper's unit, easier to read
            paths[f"{name}_csv"] = out / f"similarity_{name}_cm.csv"
            cm.to_csv(paths[f"{name}_csv"], float_format="%.6g")
            paths[f"{name}_parquet"] = out / f"similarity_{name}.parquet"
            long = M.stack().rename("distance_m").reset_index()
            long.columns = ["object", "pose", "distance_m"]
            long.to_parquet(paths[f"{name}_parquet"], index=False)
            if weighted is None or weighted == (name == "Ew"):
                paths[f"{name}_png"] = out / f"heatmap_{name}.png"
                self.heatmap(name, paths[f"{name}_png"])
        d = self.discrimination()
        paths["discrimination_csv"] = out / "discrimination.csv"
        d.to_csv(paths["discrimination_csv"], index=False)
        self.rows.to_csv(out / "rows.csv", index=False)
        self.poses.to_csv(out / "poses.csv", index=False)
        paths["summary_json"] = out / "summary.json"
        paths["summary_json"].write_text(json.dumps(dict(self.summary(), timings=self.timings), indent=2))
        return {k: str(v) for k, v in paths.items()}

    def heatmap(self, which: str, path) -> None:
        """Heatmap in the paper's layout: poses on x, objects on y, darker = closer, names as labels."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.colors import LogNorm

        M = (self.Ew if which == "Ew" else self.E) * 100.0
        n_r, n_c = M.shape
        fig, ax = plt.subplots(figsize=(3.5 + 0.32 * n_c, 2.2 + 0.3 * n_r))
        vals = M.to_numpy()
        pos = vals[np.isfinite(vals) & (vals > 0)]
        # distances span orders of magnitude (own pose ~0.05 cm, others up to several cm): a log scale keeps
        # the near-diagonal structure visible; limits at the 2nd/98th percentiles so that one degenerate
        # cell (e.g. coplanar contacts on a flat object, ~1e-4 cm) does not wash out the rest
        lo, hi = (np.percentile(pos, [2, 98]) if len(pos) else (0, 0))
        norm = LogNorm(vmin=lo, vmax=hi, clip=True) if hi > lo > 0 else None
        im = ax.imshow(vals, cmap="gray", norm=norm, aspect="auto", interpolation="nearest")
        ax.set_xticks(range(n_c))
        ax.set_xticklabels(M.columns, rotation=70, ha="right", fontsize=7)
        ax.set_yticks(range(n_r))
        ax.set_yticklabels(M.index, fontsize=7)
        ax.set_xlabel("library pose")
        ax.set_ylabel("object")
        n_lib = int((self.rows.kind == "library").sum())
        if 0 < n_lib < n_r:  # separate the query rows from the library's own objects
            ax.axhline(n_lib - 0.5, color="tab:red", lw=1.2)
        own = self._own()
        for i, cols in enumerate(own):
            for c in cols:
                ax.add_patch(plt.Rectangle((c - 0.5, i - 0.5), 1, 1, fill=False, ec="tab:orange", lw=1.0))
        title = "E^w (Eq. 3, weighted)" if which == "Ew" else "E (Eq. 1, unweighted)"
        ax.set_title(f"{title}\ndarker = closer, orange = own pose", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, label="cm (log scale)")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)


def _pose_labels(index: LibraryIndex, names: dict) -> list[str]:
    labels, seen = [], {}
    for i, oid in enumerate(index.object_ids):
        base = f"{i + 1}-{names.get(oid, oid[:8])}"
        seen[base] = seen.get(base, 0) + 1
        labels.append(base if seen[base] == 1 else f"{base}#{seen[base]}")
    return labels


def similarity(snapshot, params: Params = DEFAULT, queries=None, *, library_rows: bool = True,
               index: LibraryIndex | None = None, own_by: str = "region") -> SimilarityResult:
    """The E and E^w matrices of every library pose against the library's object regions and query meshes.

    Parameters
    ----------
    snapshot : grasplib.library.Snapshot with a fresh index (else StaleIndexError)
    params : Params
    queries : optional list of ``(label, QueryFeatures)`` (query meshes, whole or partial)
    library_rows : include the library's own object regions as rows
    index : an already loaded LibraryIndex (default: ``load_index(snapshot, params)``)
    own_by : which poses count as a row's own in the discrimination figures: those captured on the row's
        object region ("region") or on its object, whatever the region ("object")

    Returns
    -------
    SimilarityResult
    """
    import time

    t0 = time.perf_counter()
    index = load_index(snapshot, params) if index is None else index
    if len(index.grasp_ids) == 0:  # no columns: an empty matrix and blank heatmaps would only confuse
        raise QueryError("the library has no grasps to compare: ingest some first",
                         path=getattr(snapshot, "path", None))
    objects = snapshot.objects
    names = {oid: objects[oid].name for oid in set(index.object_ids) if oid in objects}
    pose_labels = _pose_labels(index, names)
    poses = pd.DataFrame({"label": pose_labels, "grasp_id": index.grasp_ids, "object_id": index.object_ids,
                          "region": index.regions, "object_name": [names.get(o, "") for o in index.object_ids]})
    rows, E, Ew = [], [], []
    if library_rows:
        keys = list(dict.fromkeys(zip(index.object_ids, index.regions)))
        multi = {o for o, _ in keys if sum(1 for k in keys if k[0] == o) > 1}
        for oid, region in keys:
            label = names.get(oid, oid[:8]) + (f":{region}" if oid in multi else "")
            df = index.score(index.region_features(oid, region)).sort_values("pose")
            rows.append({"label": label, "kind": "library", "object_id": oid, "region": region,
                         "source": "library"})
            E.append(df.E.to_numpy())
            Ew.append(df.Ew.to_numpy())
    for label, qf in queries or ():
        df = index.score(qf).sort_values("pose")
        rows.append({"label": label, "kind": "query", "object_id": "", "region": "", "source": label})
        E.append(df.E.to_numpy())
        Ew.append(df.Ew.to_numpy())
    rows = pd.DataFrame(rows, columns=["label", "kind", "object_id", "region", "source"])
    shape = (len(rows), len(pose_labels))
    mk = lambda v: pd.DataFrame(np.array(v).reshape(shape), index=rows.label.tolist(),  # noqa: E731
                                columns=pose_labels)
    return SimilarityResult(E=mk(E), Ew=mk(Ew), rows=rows, poses=poses, own_by=own_by, params=params,
                            timings={"total_s": round(time.perf_counter() - t0, 3)})


def query_features_from_files(paths, params: Params = DEFAULT, units: str | None = None, region: str | None = None,
                              rng: np.random.Generator | None = None) -> list:
    """``(label, QueryFeatures)`` for mesh files, optionally restricted by a CLI region selector string."""
    from .mesh import load_mesh
    from .regions import parse_selector_string, select_region

    rng = np.random.default_rng(params.seed) if rng is None else rng
    out = []
    for p in paths:
        mesh, _ = load_mesh(p, units=units)
        mask = None
        label = Path(p).stem if Path(p).stem != "textured" else Path(p).parent.name
        if region:
            mask = select_region(mesh, parse_selector_string(region))
            label += " (part)"
        out.append((label, QueryFeatures(mesh, mask, params, rng)))
    return out


def format_summary(result: SimilarityResult) -> str:
    """Human-readable discrimination figures, weighted and unweighted side by side."""
    d = result.discrimination()
    lines = []
    if len(d):
        w = max(8, max(len(s) for s in d.object))
        lines.append(f"{'object':<{w}}  rank E  rank E^w   best pose (E^w)")
        for r in d.itertuples():
            lines.append(f"{r.object:<{w}}  {r.rank_E:>6}  {r.rank_Ew:>8}   {r.best_pose_Ew}")
        s = result.summary()
        lines.append("")
        lines.append(f"{'':<{w}}  {'E':>6}  {'E^w':>8}")
        for k, name in (("top1", "top-1 accuracy"), ("top3", "top-3 accuracy"), ("mrr", "mean recip. rank")):
            lines.append(f"{name:<{w}}  {s[k + '_E']:>6.2f}  {s[k + '_Ew']:>8.2f}")
        for name in ("E", "Ew"):
            g = s[f"groups_{name}"]
            lines.append(f"groups ({'E^w' if name == 'Ew' else 'E'}): " +
                         ("; ".join("{" + ", ".join(x) + "}" for x in g) if g else "none"))
    q = result.rows[result.rows.kind == "query"]
    for i in q.index:
        row = result.Ew.iloc[i].sort_values()
        lines.append(f"query {result.rows.label[i]}: best poses by E^w: " +
                     ", ".join(f"{c} ({v * 100:.3f} cm)" for c, v in row.head(5).items()))
    return "\n".join(lines)

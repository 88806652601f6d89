"""``grasplib info --grasps``: what a library covers, by grasp type, object family and size.

The per-grasp rows are :func:`grasplib.export.table.grasp_catalogue` (the ``grasps.parquet`` content); the
coverage view groups them by hand, grasp type and object family with the object sizes each group spans. An
object's size is its ``size:`` label when the authoring tool wrote one, else its bounding box's largest extent.
"""
from __future__ import annotations

import numpy as np

__all__ = ["catalogue_frame", "coverage"]


def catalogue_frame(snapshot, qualities: dict | None = None, task: str = "hold"):
    """pandas DataFrame, one row per grasp (the columns of ``grasps.parquet``, docs/formats.md)."""
    from .table import grasp_catalogue

    return grasp_catalogue(snapshot, qualities, task).to_pandas()


def coverage(df):
    """Coverage table: one row per (hand, grasp type, object family) with grasp and object counts, the size
    range (m) and, when computed, the median quality; ``"-"`` marks an unlabelled type or family."""
    import pandas as pd

    cols = ["hand", "grasp_type", "object_family", "grasps", "objects", "size_min_m", "size_max_m"]
    if df.empty:
        return pd.DataFrame(columns=cols)
    size = df["object_size"].to_numpy(np.float64).copy()
    extent = np.array([e[0] if len(e) else np.nan for e in df["object_extents"]], np.float64)
    size[~np.isfinite(size)] = extent[~np.isfinite(size)]
    d = pd.DataFrame({"hand": df["hand_name"], "grasp_type": df["grasp_type"].replace("", "-"),
                      "object_family": df["object_family"].replace("", "-"), "object_id": df["object_id"],
                      "size": size})
    qcol = [c for c in df.columns if c.startswith("quality_")]
    if qcol and np.isfinite(df[qcol[0]].to_numpy(np.float64)).any():
        d["q"] = df[qcol[0]]
    g = d.groupby(["hand", "grasp_type", "object_family"], sort=True)
    out = g.agg(grasps=("object_id", "size"), objects=("object_id", "nunique"), size_min_m=("size", "min"),
                size_max_m=("size", "max"))
    if "q" in d:
        out[f"median_{qcol[0]}"] = g["q"].median()
    return out.reset_index()

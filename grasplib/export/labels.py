"""Structured labels of a grasp's provenance: ``type:<name>``, ``family:<name>``, ``size:<metres>``.

The authoring tool records a grasp's type (the Feix et al. 2016 GRASP taxonomy name) and its object's
generator family as labels; the catalogue splits them into columns. Anything else stays a free label.
"""
from __future__ import annotations

import math

__all__ = ["LABEL_KEYS", "parse_labels"]

#: label prefix -> catalogue column
LABEL_KEYS = {"type": "grasp_type", "family": "object_family", "size": "object_size"}


def parse_labels(labels) -> dict:
    """The catalogue fields of a grasp's labels (``type:...``, ``family:...``, ``size:...``).

    Missing keys give ``""`` (and NaN for the size); a size that is not a number is kept as NaN; the first
    label of each key wins.

    Parameters
    ----------
    labels : iterable of str
        The grasp's labels, ``key:value`` each.

    Returns
    -------
    dict
        ``{"grasp_type": str, "object_family": str, "object_size": float}`` (size in metres).
    """
    out = {"grasp_type": "", "object_family": "", "object_size": float("nan")}
    seen = set()
    for lab in labels:
        key, sep, value = str(lab).partition(":")
        key = key.strip().lower()
        if not sep or key not in LABEL_KEYS or key in seen:
            continue
        seen.add(key)
        value = value.strip()
        if key == "size":
            try:
                v = float(value.removesuffix("m")) if value.endswith("m") and not value.endswith("mm") \
                    else float(value)
            except ValueError:
                v = float("nan")
            out["object_size"] = v if math.isfinite(v) else float("nan")
        else:
            out[LABEL_KEYS[key]] = value
    return out

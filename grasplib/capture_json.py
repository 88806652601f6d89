"""The ``grasplib-capture`` JSON format's writer: one home for the ingest readers and the authoring tool.

The format (docs/ingest.md) belongs to ingest, which reads it (:func:`ingest.capture.read_capture_json`); the
writer lives here, in ``grasplib``, so that the authoring tool (:mod:`grasplib.author`) can write its grasps
as ingest inputs without ``grasplib`` importing ``ingest``. ``ingest.capture`` re-exports everything here.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import CaptureError
from .geometry import matrix_to_quat
from .units import angle_scale, length_scale

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "capture_to_dict", "write_capture_json"]

FORMAT_NAME = "grasplib-capture"
FORMAT_VERSION = 1


def capture_to_dict(joint_angles, dof_names, wrist, *, times=None, object=None, angle_units: str = "deg",
                    length_units: str = "m", hand: str = "default", capture_system: str = "grasplib-author",
                    subject: str = "", date: str = "") -> dict:
    """The JSON document of a capture, converting from SI to the stated units.

    Parameters
    ----------
    joint_angles : (F, n_dof) or (n_dof,) array_like
        Joint angles, radians, in ``dof_names`` order.
    dof_names : sequence of str
        The hand's DOF names.
    wrist : (F, 4, 4) or (4, 4) array_like
        Hand frame in the world frame, metres.
    times : (F,) array_like, optional
        Seconds; default 0, 1/30, 2/30, ...
    object : (F, 4, 4) or (4, 4) array_like, optional
        The object's frame in the world frame, metres.
    angle_units : str
        Angle units of the file ("deg" or "rad").
    length_units : str
        Length units of the file ("m", "cm" or "mm").
    hand : str
        The hand's name (``load_hand`` name or file).
    capture_system : str
        What recorded or authored the grasp.
    subject : str
        Whose hand it was.
    date : str
        ISO date of the capture.

    Returns
    -------
    dict
        The ``grasplib-capture`` document (docs/ingest.md).
    """
    q = np.atleast_2d(np.asarray(joint_angles, np.float64))
    dof_names = list(dof_names)
    if q.shape[1] != len(dof_names):
        raise CaptureError(f"joint_angles has {q.shape[1]} columns for {len(dof_names)} DOF names")
    n = len(q)
    W = np.broadcast_to(np.asarray(wrist, np.float64), (n, 4, 4))
    O = None if object is None else np.broadcast_to(np.asarray(object, np.float64), (n, 4, 4))
    t = np.arange(n) / 30.0 if times is None else np.asarray(times, np.float64).reshape(n)
    ang = angle_scale(angle_units, "angle_units", None, CaptureError)
    lng = length_scale(length_units, "length_units", None, CaptureError)

    def pose(T):
        return {"position": [float(v) for v in T[:3, 3] / lng],
                "quaternion": [float(v) for v in matrix_to_quat(T[:3, :3])]}

    frames = []
    for i in range(n):
        fr = {"time": float(t[i]), "joints": {k: float(q[i, j] / ang) for j, k in enumerate(dof_names)},
              "wrist": pose(W[i])}
        if O is not None:
            fr["object"] = pose(O[i])
        frames.append(fr)
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "hand": hand, "angle_units": angle_units,
            "length_units": length_units, "capture_system": capture_system, "subject": subject, "date": date,
            "frames": frames}


def write_capture_json(path, joint_angles, dof_names, wrist, **kwargs) -> Path:
    """Write a capture JSON file, atomically (an interrupted write leaves the old file, if any, intact).

    Parameters
    ----------
    path : str or Path
        The output file (its folder is created).
    joint_angles : (F, n_dof) or (n_dof,) array_like
        Joint angles, radians, in ``dof_names`` order.
    dof_names : sequence of str
        The hand's DOF names.
    wrist : (F, 4, 4) or (4, 4) array_like
        Hand frame in the world frame, metres.
    **kwargs
        The other arguments of :func:`capture_to_dict`.

    Returns
    -------
    Path
        ``path``.
    """
    from .library.manifest import atomic_write

    path = Path(path)
    doc = capture_to_dict(joint_angles, dof_names, wrist, **kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(doc, indent=1) + "\n").encode("utf-8"), error=CaptureError)
    return path

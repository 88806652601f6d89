"""Marker captures (Qualisys TSV, C3D): readers, marker sets, hand fitting, grasp-frame detection.

>>> from ingest.markers import read_qualisys_tsv, write_c3d        # doctest: +SKIP
>>> write_c3d("recording.c3d", read_qualisys_tsv("recording.tsv"))  # doctest: +SKIP

Formats and the method: docs/ingest.md ("Marker captures").
"""
from .calibration import Calibration, calibrate, calibration_frames
from .capture import MARKER_FORMATS, marker_capture_grasps
from .detect import Episode, detect_grasps, fingertip_distances, hand_speed
from .fit import FrameFit, PointFitter
from .grasps import BuiltGrasp, scaled_hand
from .markerset import HandMarker, MarkerSet, markerset_from_dict, object_marker_frames, read_markerset
from .readers import MarkerData, read_c3d, read_markers, read_qualisys_tsv, write_c3d

__all__ = [
    "MarkerData", "read_qualisys_tsv", "read_c3d", "write_c3d", "read_markers",
    "MarkerSet", "HandMarker", "read_markerset", "markerset_from_dict", "object_marker_frames",
    "PointFitter", "FrameFit", "Calibration", "calibrate", "calibration_frames",
    "Episode", "detect_grasps", "fingertip_distances", "hand_speed",
    "BuiltGrasp", "scaled_hand", "marker_capture_grasps", "MARKER_FORMATS",
]

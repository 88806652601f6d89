"""Ingest: captures (JSON, CSV, BVH + mapping) and meshes become validated records in a grasp library.

>>> from ingest import ingest_manifest                                  # doctest: +SKIP
>>> report = ingest_manifest("datasets/ycb/manifest.toml", "mylib")     # doctest: +SKIP
>>> report.entries                                                      # doctest: +SKIP

Formats (capture JSON/CSV, mapping files, manifests): docs/ingest.md.
"""
from .bvh import Bvh, BvhJoint, format_bvh, parse_bvh, read_bvh
from .capture import (
                      Capture,
                      capture_from_dict,
                      capture_to_dict,
                      read_capture_csv,
                      read_capture_json,
                      write_capture_csv,
                      write_capture_json,
)
from .contacts import Contacts, auto_contacts, choose_triangle, manual_contacts
from .manifest import Manifest, manifest_from_dict, read_manifest
from .mapping import Mapping, apply_mapping, compose, decompose, hand_joint_axes, mapping_from_dict, read_mapping
from .pipeline import IngestReport, check_limits, ingest_capture, ingest_manifest, load_capture

__all__ = [
    "ingest_manifest", "ingest_capture", "IngestReport", "load_capture", "check_limits",
    "read_bvh", "parse_bvh", "format_bvh", "Bvh", "BvhJoint",
    "Capture", "read_capture_json", "read_capture_csv", "write_capture_json", "write_capture_csv",
    "capture_to_dict", "capture_from_dict",
    "Mapping", "read_mapping", "mapping_from_dict", "apply_mapping", "decompose", "compose", "hand_joint_axes",
    "Manifest", "read_manifest", "manifest_from_dict",
    "Contacts", "auto_contacts", "manual_contacts", "choose_triangle",
]

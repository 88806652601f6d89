"""The authoring tool: pose a hand on an object mesh and close it (GraspIt-style autograsp) into a grasp.

>>> from grasplib.author import author_grasp                                         # doctest: +SKIP
>>> q, wrist, report = author_grasp(hand, mesh, (0, 0, 0), (-1, 0, 0), (0, 1, 0), "power_cylinder")

Modules: :mod:`~grasplib.author.postures` (postures and the GRASP-taxonomy grasp types),
:mod:`~grasplib.author.chains` (the hand as chains of segments), :mod:`~grasplib.author.fingers` (closing a
finger), :mod:`~grasplib.author.thumb` (the opposing thumb search), :mod:`~grasplib.author.closing`
(:func:`author_grasp`), :mod:`~grasplib.author.report` (what it did), :mod:`~grasplib.author.writer`
(captures, datasets, manifests), :mod:`~grasplib.author.families` (generated object families and the grasps
planned on them).
"""
from grasplib.errors import AuthorError

from .chains import aim_point, hand_orientation
from .closing import author_grasp
from .postures import GRASP_TYPES, POSTURES, GraspType, Posture, wrap_type
from .report import AuthorReport, contact_summary
from .writer import AuthoredGrasp, DatasetReport, author_dataset, check_authored, toml_text, write_authored_capture

__all__ = [
           "GRASP_TYPES",
           "POSTURES",
           "AuthorError",
           "AuthorReport",
           "AuthoredGrasp",
           "DatasetReport",
           "GraspType",
           "Posture",
           "aim_point",
           "author_dataset",
           "author_grasp",
           "check_authored",
           "contact_summary",
           "hand_orientation",
           "toml_text",
           "wrap_type",
           "write_authored_capture",
]

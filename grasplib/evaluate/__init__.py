"""Grasp evaluation: the validity checks every stage shares, and the metrics ``grasplib evaluate`` reports.

- :func:`check_grasp` / :func:`check_grasps` (:mod:`.check`): whole-skin penetration (both ways), contacts
  per segment, patches, thumb opposition, Ferrari–Canny ε; ``valid`` and the first failing check. Cheap.
- :mod:`.penetration`, :mod:`.contacts`, :mod:`.wrench`: the measurements themselves.
- :mod:`.physics`: the MuJoCo hold test (optional extra ``sim``), imported on use.
- :mod:`.report`: :func:`evaluate_grasps`, every metric of many grasps with the protocol (``grasplib evaluate``).

Definitions and protocol: docs/evaluate.md.
"""
from .check import CHECKS, GraspCheck, check_grasp, check_grasps
from .penetration import solid_intersection_volume
from .report import EvalObject, Evaluation, EvaluationError, GraspInput, evaluate_grasps
from .surface import eval_surface
from .wrench import ferrari_canny

__all__ = [
           "CHECKS",
           "EvalObject",
           "Evaluation",
           "EvaluationError",
           "GraspCheck",
           "GraspInput",
           "check_grasp",
           "check_grasps",
           "eval_surface",
           "evaluate_grasps",
           "ferrari_canny",
           "solid_intersection_volume",
]

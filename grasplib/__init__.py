"""grasplib: libraries of human grasps, searchable by shape and task.

The flow is ingest -> index -> query -> analytics; see docs/architecture.md.
"""
from .params import DEFAULT, Params

__version__ = "0.1.0"

__all__ = ["Params", "DEFAULT", "__version__"]

"""Other hands: import from MJCF, export to MJCF / URDF, and retargeting grasps between hands.

Everything here needs ``mujoco`` only when it runs (the optional ``hands`` extra); importing the package is
cheap.
"""
from __future__ import annotations

from .errors import HandImportError

__all__ = ["HandImportError"]

"""Errors of the other-hands package (each names the file and the problem)."""
from __future__ import annotations

from ..errors import HandError


class HandImportError(HandError):
    """An MJCF cannot be turned into a hand (no joints, unsupported joint types, unreadable file...)."""


class RetargetError(HandError):
    """A grasp cannot be mapped onto another hand as asked."""


def require_mujoco():
    """Import and return ``mujoco``, or fail with one line saying how to install it."""
    try:
        import mujoco
    except ImportError:
        raise HandImportError("this needs MuJoCo: pip install 'grasplib[hands]' (or pip install mujoco)") \
            from None
    return mujoco

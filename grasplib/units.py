"""Units: the one home of unit factors (everything inside grasplib is SI: metres, radians, newtons, kg).

>>> 5 * CM, 30 * DEG, LENGTH_UNITS["mm"]                       # doctest: +SKIP
"""
from __future__ import annotations

import math

MM = 1e-3  #: metres per millimetre
CM = 0.01  #: metres per centimetre
CM2 = 1e-4  #: square metres per square centimetre
DEG = math.pi / 180.0  #: radians per degree

#: metres per length unit, for the ``units`` / ``length_units`` of meshes, captures and manifests
LENGTH_UNITS = {"m": 1.0, "cm": CM, "mm": MM}
#: radians per angle unit, for the ``angle_units`` of captures
ANGLE_UNITS = {"rad": 1.0, "deg": DEG}

__all__ = ["MM", "CM", "CM2", "DEG", "LENGTH_UNITS", "ANGLE_UNITS", "length_scale", "angle_scale"]


def length_scale(units, where: str, path, error) -> float:
    """Metres per unit of an explicitly given length unit (no default: a missing unit is an error).

    Parameters
    ----------
    units : str or None
        "m", "cm" or "mm".
    where : str
        What names the units (for the error message).
    path : str or Path or None
        The file the units come from (for the error message).
    error : type
        The :class:`~grasplib.errors.GrasplibError` subclass to raise.

    Returns
    -------
    float
        Metres per unit.
    """
    return _scale(LENGTH_UNITS, "length", units, where, path, error)


def angle_scale(units, where: str, path, error) -> float:
    """Radians per unit of an explicitly given angle unit (no default: a missing unit is an error).

    Parameters
    ----------
    units : str or None
        "rad" or "deg".
    where : str
        What names the units (for the error message).
    path : str or Path or None
        The file the units come from (for the error message).
    error : type
        The :class:`~grasplib.errors.GrasplibError` subclass to raise.

    Returns
    -------
    float
        Radians per unit.
    """
    return _scale(ANGLE_UNITS, "angle", units, where, path, error)


def _scale(table: dict, kind: str, units, where: str, path, error) -> float:
    if units is None or units == "":
        raise error(f"{where}: {kind} units are required (one of {', '.join(table)})", path=path)
    if units not in table:
        raise error(f"{where}: unknown {kind} unit {units!r} (one of {', '.join(table)})", path=path)
    return table[units]

"""Tasks: the sets of wrenches a grasp must be able to apply (algorithm.md §10, A16-A17).

A task is the set {t_1 ... t_t} of extreme points of the convex hull bounding the wrenches the task needs.
Each wrench is ``[force (N); torque (N·m)]`` in the **object frame about the centre of mass**, and is the
wrench the *hand applies on the object* (A19), so "hold against gravity" asks for ``+m·g`` along up.

Built-in tasks (:func:`builtin_task`), with ``W = m·g`` (or 1 N when the mass is unknown, A17):

``"hold"``
    The paper's task (Fig. 10, A16): ``W`` straight up plus four forces of the same magnitude tilted by
    ``params.task_tilt`` (20°) about two orthogonal horizontal axes, i.e. "vertical and near vertical".
``"lift"``
    ``W`` straight up only.
``"pour"``
    The ``"hold"`` forces plus two wrenches ``[W·up; ±W·lever·h1]``: holding the object while its weight acts
    ``lever`` metres off the grasp, as when a container tips about the horizontal axis ``h1``.
``"any"``
    ``±W`` along each object axis (six pure forces): resist a disturbance from any direction.

Task files (:func:`load_task`) are TOML or JSON::

    name = "press"
    description = "push a button down while holding"
    frame = "object frame, about the centre of mass"   # a note; wrenches must be in this frame
    force_units = "N"        # "N" or "weight" (multiples of m·g; needs the mass)
    torque_units = "N*m"     # "N*m", "N*mm" or "weight*m" (multiples of m·g·metre)
    [[wrenches]]
    force = [0.0, 0.0, 9.81]
    torque = [0.0, 0.0, 0.0]  # optional
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import TaskError
from .params import DEFAULT, Params

log = logging.getLogger(__name__)

#: Names :func:`builtin_task` accepts.
BUILTIN_TASKS = ("hold", "lift", "pour", "any")

_FORCE_UNITS = {"N": 1.0, "newton": 1.0, "weight": None}
_TORQUE_UNITS = {"N*m": 1.0, "N·m": 1.0, "Nm": 1.0, "N*mm": 1e-3, "N·mm": 1e-3, "Nmm": 1e-3, "weight*m": None}


@dataclass(frozen=True, eq=False)
class Task:
    """A set of task wrenches.

    Parameters
    ----------
    name : str
    wrenches : (t, 6) float64
        ``[fx, fy, fz, tx, ty, tz]`` in N and N·m, object frame, about the centre of mass; the wrench the hand
        applies on the object. Every row must be non-zero.
    description : str
    """

    name: str
    wrenches: np.ndarray
    description: str = ""

    def __post_init__(self):
        w = np.array(self.wrenches, dtype=np.float64, copy=True)
        if w.ndim == 1 and w.shape[0] == 6:
            w = w[None, :]
        if w.ndim != 2 or w.shape[1] != 6 or w.shape[0] == 0:
            raise TaskError(f"task {self.name!r}: wrenches must have shape (t, 6) with t >= 1, got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise TaskError(f"task {self.name!r}: wrenches contain non-finite values")
        norms = np.linalg.norm(w, axis=1)
        if np.any(norms <= 0):
            bad = np.flatnonzero(norms <= 0).tolist()
            raise TaskError(f"task {self.name!r}: wrench(es) {bad} are zero; a direction needs a magnitude")
        w.setflags(write=False)
        object.__setattr__(self, "wrenches", w)

    @property
    def n(self) -> int:
        """Number of task wrenches t."""
        return self.wrenches.shape[0]

    @property
    def magnitudes(self) -> np.ndarray:
        """(t,) ``|t_i|`` (N and N·m mixed, as in the paper's Eq. 15)."""
        return np.linalg.norm(self.wrenches, axis=1)

    @property
    def directions(self) -> np.ndarray:
        """(t, 6) unit directions ``s_i = t_i / |t_i|``."""
        return self.wrenches / self.magnitudes[:, None]

    def scaled(self, factor: float) -> "Task":
        """The same task with every wrench multiplied by ``factor`` (> 0)."""
        if not factor > 0:
            raise TaskError(f"task {self.name!r}: scale factor must be > 0, got {factor}")
        return Task(self.name, self.wrenches * factor, self.description)

    def transformed(self, R: np.ndarray) -> "Task":
        """The task expressed in a frame rotated by ``R`` (3, 3): forces and torques both rotate."""
        R = np.asarray(R, dtype=np.float64)
        if R.shape != (3, 3):
            raise TaskError(f"task {self.name!r}: rotation must be (3, 3), got {R.shape}")
        w = self.wrenches
        return Task(self.name, np.hstack([w[:, :3] @ R.T, w[:, 3:] @ R.T]), self.description)

    def to_dict(self) -> dict:
        """A JSON-able form that :func:`load_task` reads back (N, N·m)."""
        return {
            "name": self.name,
            "description": self.description,
            "frame": "object frame, about the centre of mass",
            "force_units": "N",
            "torque_units": "N*m",
            "wrenches": [{"force": r[:3].tolist(), "torque": r[3:].tolist()} for r in self.wrenches],
        }

    def __repr__(self) -> str:
        return f"Task({self.name!r}, t={self.n}, |t| max={self.magnitudes.max():.4g})"


def _weight(mass, gravity: float, what: str) -> float:
    """``m·g`` in N, or 1 N (logged) when the mass is unknown (A17)."""
    if mass is None or not np.isfinite(float(mass)):
        log.info("%s: object mass unknown; task magnitudes set to 1 N (a ranking, not absolute Q)", what)
        return 1.0
    mass = float(mass)
    if mass <= 0:
        raise TaskError(f"{what}: mass must be > 0 kg, got {mass}")
    return mass * gravity


def horizontal_axes(up) -> tuple[np.ndarray, np.ndarray]:
    """Two unit horizontal axes ``(h1, h2)`` with ``(h1, h2, up)`` right-handed.

    ``h1`` is the object axis (x, then y) least aligned with ``up``, made orthogonal to it, so for
    ``up = +z`` the axes are ``+x`` and ``+y``.

    Parameters
    ----------
    up : (3,) array_like
        The task's up direction in the object frame (non-zero; normalised here).

    Returns
    -------
    h1 : (3,) float64
        First horizontal unit axis.
    h2 : (3,) float64
        ``up × h1``.
    """
    up = np.asarray(up, dtype=np.float64)
    n = np.linalg.norm(up)
    if up.shape != (3,) or not np.isfinite(n) or n == 0:
        raise TaskError(f"task_up must be a non-zero 3-vector, got {up!r}")
    up = up / n
    ref = np.eye(3)[0] if abs(up[0]) < 0.9 else np.eye(3)[1]
    h1 = ref - (ref @ up) * up
    h1 /= np.linalg.norm(h1)
    return h1, np.cross(up, h1)


def _tilted(up: np.ndarray, tilt: float) -> np.ndarray:
    """(5, 3) unit forces: up, then up tilted by ±tilt about h1 and about h2 (Rodrigues)."""
    h1, h2 = horizontal_axes(up)
    up = up / np.linalg.norm(up)
    c, s = math.cos(tilt), math.sin(tilt)
    # rotating up about a horizontal axis k (k ⟂ up) by ±tilt gives c·up ± s·(k × up)
    return np.stack([up, c * up + s * np.cross(h1, up), c * up - s * np.cross(h1, up),
                     c * up + s * np.cross(h2, up), c * up - s * np.cross(h2, up)])


def builtin_task(name: str, mass: float | None = None, params: Params = DEFAULT, *,
                 lever: float | None = None) -> Task:
    """A built-in task for an object of ``mass`` kg (see the module docstring for the definitions).

    Parameters
    ----------
    name : {"hold", "lift", "pour", "any"}
    mass : float or None
        Object mass in kg; ``None``/NaN gives 1 N magnitudes (logged), fine for ranking (A17).
    params : Params
        ``task_up``, ``task_tilt`` and ``gravity`` are used.
    lever : float, optional
        Metres; the torque lever of ``"pour"`` (default ``params.pour_lever``).

    Returns
    -------
    Task
    """
    if name not in BUILTIN_TASKS:
        raise TaskError(f"unknown built-in task {name!r}; choose one of {', '.join(BUILTIN_TASKS)}")
    W = _weight(mass, params.gravity, f"task {name!r}")
    up = np.asarray(params.task_up, dtype=np.float64)
    h1, _ = horizontal_axes(up)
    up = up / np.linalg.norm(up)
    if name == "lift":
        forces = up[None, :] * W
        w = np.hstack([forces, np.zeros_like(forces)])
        desc = f"lift: {W:.4g} N straight up"
    elif name == "hold":
        forces = _tilted(up, params.task_tilt) * W
        w = np.hstack([forces, np.zeros_like(forces)])
        desc = (f"hold against gravity, vertical and near vertical: {W:.4g} N up and tilted "
                f"{math.degrees(params.task_tilt):.4g} deg about two horizontal axes")
    elif name == "pour":
        lever = params.pour_lever if lever is None else lever
        if not lever > 0:
            raise TaskError(f"task 'pour': lever must be > 0 m, got {lever}")
        forces = _tilted(up, params.task_tilt) * W
        w = np.vstack([np.hstack([forces, np.zeros_like(forces)]),
                       np.concatenate([up * W, h1 * W * lever]),
                       np.concatenate([up * W, -h1 * W * lever])])
        desc = (f"pour: the hold forces plus {W:.4g} N up with ±{W * lever:.4g} N·m about a horizontal axis "
                f"(weight {lever:.4g} m off the grasp)")
    else:  # "any"
        forces = np.vstack([np.eye(3), -np.eye(3)]) * W
        w = np.hstack([forces, np.zeros_like(forces)])
        desc = f"any: ±{W:.4g} N along each object axis"
    return Task(name, w, desc)


def _fail(path, msg):
    raise TaskError(msg, path=str(path))


def load_task(path, mass: float | None = None, params: Params = DEFAULT) -> Task:
    """Read a task file (``.toml`` or ``.json``; format in the module docstring).

    Parameters
    ----------
    path : str or Path
        The task file.
    mass : float or None
        kg; needed when the file uses ``"weight"`` units (else 1 N per unit, logged).
    params : Params
        ``gravity`` converts weights.

    Returns
    -------
    Task
        The task's wrench directions and magnitudes (N, N·m).

    Raises
    ------
    TaskError
        Naming the file and the problem.
    """
    path = Path(path)
    from .errors import InputError
    from .inputs import loads_json, loads_toml, read_text

    try:
        raw = read_text(path, "task file")  # bounded, regular files only
    except InputError as exc:
        _fail(path, f"cannot read task file: {exc.message}")
    try:
        if path.suffix.lower() == ".json":
            d = loads_json(raw, path, "task file")
        elif path.suffix.lower() == ".toml":
            d = loads_toml(raw, path, "task file")
        else:
            _fail(path, f"task file must end in .toml or .json, not {path.suffix!r}")
    except InputError as exc:
        _fail(path, f"task file {exc.message}")
    except (ValueError, UnicodeDecodeError) as exc:
        _fail(path, f"task file is not valid {path.suffix[1:].upper()}: {exc}")
    if not isinstance(d, dict):
        _fail(path, "task file must hold a table/object at the top level")
    known = {"name", "description", "frame", "force_units", "torque_units", "wrenches"}
    unknown = set(d) - known
    if unknown:
        _fail(path, f"unknown key(s) {', '.join(sorted(unknown))}; expected {', '.join(sorted(known))}")
    name = d.get("name", path.stem)
    if not isinstance(name, str) or not name:
        _fail(path, "'name' must be a non-empty string")
    fu = d.get("force_units", "N")
    tu = d.get("torque_units", "N*m")
    if fu not in _FORCE_UNITS:
        _fail(path, f"force_units {fu!r} not understood; use one of {', '.join(_FORCE_UNITS)}")
    if tu not in _TORQUE_UNITS:
        _fail(path, f"torque_units {tu!r} not understood; use one of {', '.join(_TORQUE_UNITS)}")
    weight = None
    if fu == "weight" or tu == "weight*m":
        try:
            weight = _weight(mass, params.gravity, str(path))
        except TaskError as exc:
            _fail(path, exc.message)
    fscale = weight if fu == "weight" else _FORCE_UNITS[fu]
    tscale = weight if tu == "weight*m" else _TORQUE_UNITS[tu]
    items = d.get("wrenches")
    if not isinstance(items, list) or not items:
        _fail(path, "'wrenches' must be a non-empty list of {force = [..], torque = [..]} entries")
    rows = []
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            _fail(path, f"wrenches[{i}] must be a table with 'force' and optional 'torque'")
        extra = set(it) - {"force", "torque"}
        if extra:
            _fail(path, f"wrenches[{i}]: unknown key(s) {', '.join(sorted(extra))}")
        parts = []
        for key, scale, required in (("force", fscale, True), ("torque", tscale, False)):
            v = it.get(key)
            if v is None:
                if required:
                    _fail(path, f"wrenches[{i}]: missing '{key}' (3 numbers, {fu})")
                v = [0.0, 0.0, 0.0]
            try:
                a = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                _fail(path, f"wrenches[{i}].{key} must be 3 numbers, got {v!r}")
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                _fail(path, f"wrenches[{i}].{key} must be 3 finite numbers, got {v!r}")
            parts.append(a * scale)
        w = np.concatenate(parts)
        if not np.any(w):
            _fail(path, f"wrenches[{i}] is zero; every task wrench needs a magnitude")
        rows.append(w)
    desc = d.get("description", "")
    frame = d.get("frame")
    if frame:
        desc = f"{desc} [frame: {frame}]".strip()
    try:
        return Task(name, np.array(rows), str(desc))
    except TaskError as exc:
        _fail(path, exc.message)

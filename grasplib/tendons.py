"""Table III of Li, Fu & Pollard (2007) as data: tendon moment arms and maximum forces.

``grasplib/data/tendons_table3.csv`` is the transcription of Table III with every correction recorded in its
``decision`` column (register entries A22-A27 of reference/algorithm.md). This module turns it into

- ``M`` (21 DOF x T tendons), signed moment arms in metres: flexors and adductors positive, extensors and
  abductors negative (the table's footnote), on the hand's DOF order;
- ``P`` (T,), maximum tendon forces in newtons by the Appendix rule ``p = F_ref x RT / RT_ref`` (index FDP:
  PCSA 4.1 cm^2 x 35 N/cm^2 = 143.5 N, RT 2.7); the two reference numbers come from the hand definition.

so that the joint torques of activations ``a`` in [0, 1]^T are ``tau = M @ (P * a)`` (Eq. 10).

Rows act on (finger, joint, dof) with dof one of flex/ext (-> ``<finger>_<joint>_flex``) or add/abd
(-> ``<finger>_<joint>_add``). Rows on DOF the model does not have (the little-finger CMC "opp" rows: the
model fixes the ring and little CMC) are kept in the CSV and listed in :attr:`TendonModel.skipped` with the
reason; a tendon with no usable row is left out of ``M`` and listed there as well.
"""
from __future__ import annotations

import csv
import logging
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import GrasplibError
from .units import MM

log = logging.getLogger(__name__)

__all__ = ["TendonModel", "load_tendons", "read_table", "TendonError"]


_DOF_KIND = {"flex": "flex", "ext": "flex", "add": "add", "abd": "add"}
_SIGN = {"flex": 1.0, "add": 1.0, "ext": -1.0, "abd": -1.0}  # footnote of Table III


class TendonError(GrasplibError):
    """The tendon table is malformed or inconsistent with the hand."""


@dataclass(frozen=True, eq=False)
class TendonModel:
    """Tendons of a hand.

    Attributes
    ----------
    names : (T,) tendon ids, ``<finger>_<muscle abbreviation>`` (e.g. ``index_FDP``)
    muscles : (T,) full muscle names as printed in Table III
    fingers : (T,) finger of each tendon
    relative_tension : (T,) Brand & Hollister relative tensions
    M : (n_dof, T) float64, moment arms in metres (signed)
    P : (T,) float64, maximum forces in newtons
    dof_names : the DOF order of ``M``'s rows
    skipped : list of dicts, each a CSV row that is not in ``M`` plus ``reason``
    """

    names: tuple
    muscles: tuple
    fingers: tuple
    relative_tension: np.ndarray
    M: np.ndarray
    P: np.ndarray
    dof_names: tuple
    skipped: list = field(default_factory=list)
    source: str = ""

    @property
    def n_tendons(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise TendonError(f"no tendon {name!r}; tendons: {', '.join(self.names)}", path=self.source) from None

    def torques(self, activations) -> np.ndarray:
        """Joint torques (..., n_dof) N·m of activations (..., T) in [0, 1] (Eq. 10)."""
        a = np.asarray(activations, np.float64)
        return (a * self.P) @ self.M.T

    def max_torques(self) -> np.ndarray:
        """(n_dof, 2) the least and greatest torque each joint can reach alone (N·m)."""
        MP = self.M * self.P
        return np.stack([np.minimum(MP, 0).sum(1), np.maximum(MP, 0).sum(1)], axis=1)


def read_table(path) -> list[dict]:
    """The CSV rows as dicts (strings), with ``path`` named in any error."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as e:
        raise TendonError(f"cannot read tendon table: {e}", path=str(path)) from None
    need = {"finger", "muscle", "tendon", "relative_tension", "joint", "dof", "moment_arm_mm"}
    if not rows or not need <= set(rows[0]):
        raise TendonError(f"tendon table needs columns {sorted(need)}", path=str(path))
    return rows


def _resolve(table: str) -> str:
    p = Path(table)
    if p.is_file():
        return str(p)
    res = resources.files("grasplib") / "data" / table
    if not res.is_file():
        raise TendonError(f"tendon table {table!r} not found (neither a path nor grasplib/data/{table})")
    return str(res)


def load_tendons(spec: dict, dof_names) -> TendonModel:
    """Build a :class:`TendonModel` from a hand definition's ``tendons`` entry.

    Parameters
    ----------
    spec : {"table": file name in grasplib/data or a path, "reference_force": N, "reference_relative_tension": RT}
    dof_names : the hand's DOF names (rows of ``M``)
    """
    path = _resolve(spec["table"])
    f_ref = float(spec["reference_force"])
    rt_ref = float(spec["reference_relative_tension"])
    rows = read_table(path)
    dof_index = {n: i for i, n in enumerate(dof_names)}

    order: list[str] = []
    info: dict[str, tuple] = {}
    entries: list[tuple[str, int, float]] = []
    skipped: list[dict] = []
    for line, r in enumerate(rows, start=2):
        t = r["tendon"]
        try:
            rt = float(r["relative_tension"])
        except ValueError:
            raise TendonError(f"line {line}: relative tension {r['relative_tension']!r} is not a number",
                              path=path) from None
        if t not in info:
            order.append(t)
            info[t] = (r["muscle"], r["finger"], rt)
        elif info[t][2] != rt:
            raise TendonError(f"line {line}: tendon {t} has two relative tensions", path=path)
        kind = _DOF_KIND.get(r["dof"])
        dof = f"{r['finger']}_{r['joint'].lower()}_{kind}" if kind else None
        if dof not in dof_index:
            reason = (f"{r['finger']} {r['joint']} {r['dof']}: no such DOF in the hand "
                      f"({'the model fixes the ring and little CMC' if r['joint'] == 'CMC' else 'unmodelled'})")
            skipped.append({**r, "reason": reason})
            continue
        try:
            arm = float(r["moment_arm_mm"])
        except ValueError:
            skipped.append({**r, "reason": "moment arm missing"})
            continue
        if arm != 0 and np.sign(arm) != _SIGN[r["dof"]]:
            raise TendonError(f"line {line}: {t} {r['joint']} {r['dof']} moment arm {arm} contradicts the "
                              f"footnote's sign convention", path=path)
        entries.append((t, dof_index[dof], arm * MM))

    used = {t for t, _, _ in entries}
    for t in order:
        if t not in used:
            skipped.append({"tendon": t, "muscle": info[t][0], "finger": info[t][1],
                            "reason": "tendon acts only on DOF the model fixes; left out of M"})
    names = tuple(t for t in order if t in used)
    col = {t: i for i, t in enumerate(names)}
    M = np.zeros((len(dof_names), len(names)))
    for t, j, arm in entries:
        if M[j, col[t]] != 0:
            raise TendonError(f"tendon {t} has two rows on DOF {dof_names[j]}", path=path)
        M[j, col[t]] = arm
    rt = np.array([info[t][2] for t in names])
    P = f_ref * rt / rt_ref
    for a in (M, P, rt):
        a.setflags(write=False)
    log.debug("tendons: %d used, %d rows skipped from %s", len(names), len(skipped), path)
    return TendonModel(names=names, muscles=tuple(info[t][0] for t in names),
                       fingers=tuple(info[t][1] for t in names), relative_tension=rt, M=M, P=P,
                       dof_names=tuple(dof_names), skipped=skipped, source=path)

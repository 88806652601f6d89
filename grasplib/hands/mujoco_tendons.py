"""Posture-dependent tendon moment arms of an imported hand, computed by MuJoCo.

An imported hand's definition stores its MJCF (without visual meshes) under ``tendons.mjcf_xml`` and the
force-producing actuators under ``tendons.actuators`` (see :mod:`grasplib.hands.mjcf_import`). At a posture
``q`` the hand's joints are set to ``qpos0 + q`` (joints above the palm stay at ``qpos0``), MuJoCo runs
``mj_kinematics``, ``mj_comPos`` and ``mj_tendon``, and the tendon Jacobian ``J = d length / d qvel`` gives

- a muscle: ``M[:, t] = −gear · J[tendon, hand DOF]`` (a muscle pulls: its force is negative in MuJoCo);
- a tendon motor direction: ``M[:, t] = ±gear · J[tendon, hand DOF]``;
- a joint motor direction: ``M[:, t] = ±gear`` on its joint,

with ``P[t]`` the muscle's peak isometric force F0 or the motor's force limit, so that ``τ = M (P a)`` with
``a ∈ [0, 1]`` as for Table III (:class:`grasplib.tendons.TendonModel`). Actuators that move no hand DOF at
the zero posture (wrist and forearm muscles) are left out and listed in ``skipped``.
"""
from __future__ import annotations

import hashlib
import threading
from functools import lru_cache

import numpy as np

from ..tendons import TendonModel
from .errors import HandImportError, require_mujoco

__all__ = ["MujocoTendons", "tendon_model_at"]


class MujocoTendons:
    """A compiled tendon model of one imported hand (one per distinct stored MJCF, cached)."""

    def __init__(self, xml: str, joints, actuators, dof_names, source: str):
        mujoco = require_mujoco()
        self._mj = mujoco
        try:
            self.model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as e:
            raise HandImportError(f"stored hand MJCF does not compile: {' '.join(str(e).split())}",
                                  path=source) from None
        m = self.model
        OB = mujoco.mjtObj
        self.source = source
        self.dof_names = tuple(dof_names)
        jid = [mujoco.mj_name2id(m, OB.mjOBJ_JOINT, j) for j in joints]
        if min(jid, default=0) < 0:
            raise HandImportError(f"stored hand MJCF lacks joint(s) "
                                  f"{[j for j, i in zip(joints, jid) if i < 0]}", path=source)
        self.qadr = np.array([m.jnt_qposadr[j] for j in jid], np.int64)
        self.vadr = np.array([m.jnt_dofadr[j] for j in jid], np.int64)
        # the columns: (kind, tendon or joint index, gear)
        cols, names, P = [], [], []
        for a in actuators:
            if a["kind"] in ("muscle", "tendon_motor"):
                t = mujoco.mj_name2id(m, OB.mjOBJ_TENDON, a.get("tendon") or a.get("target"))
                if t < 0:
                    raise HandImportError(f"actuator {a['name']!r}: no tendon in the stored MJCF", path=source)
                cols.append((a["kind"], t, float(a["gear"])))
            else:
                j = mujoco.mj_name2id(m, OB.mjOBJ_JOINT, a["target"])
                cols.append(("joint_motor", int(m.jnt_dofadr[j]) if j >= 0 else -1, float(a["gear"])))
            names.append(a["name"])
            P.append(float(a["max_force"]))
        self._local = threading.local()
        self._all_cols, self._all_names, self._all_P = cols, names, np.array(P)
        M0 = self._moments(np.zeros(len(self.qadr)), cols)
        used = np.any(np.abs(M0) > 0, axis=0) & (self._all_P > 0)
        self.skipped = [{"tendon": n, "reason": "moves no DOF of the hand (acts above the palm)" if P_ > 0
                         else "no force"} for n, P_, u in zip(names, self._all_P, used) if not u]
        self.cols = [c for c, u in zip(cols, used) if u]
        self.names = tuple(n for n, u in zip(names, used) if u)
        self.P = self._all_P[used].copy()
        self.P.setflags(write=False)

    def _data(self):
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = self._mj.MjData(self.model)
        return d

    def _moments(self, q, cols) -> np.ndarray:
        mj, m = self._mj, self.model
        d = self._data()
        d.qpos[:] = m.qpos0
        d.qpos[self.qadr] += np.asarray(q, np.float64)
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        mj.mj_tendon(m, d)
        J = np.zeros((m.ntendon, m.nv))
        if m.ntendon:
            nnz = m.ten_J_rownnz
            rows = np.repeat(np.arange(m.ntendon), nnz)
            idx = np.concatenate([np.arange(a, a + n) for a, n in zip(m.ten_J_rowadr, nnz)]) if nnz.sum() else \
                np.zeros(0, np.int64)
            J[rows, m.ten_J_colind[idx]] = d.ten_J[idx]
        M = np.zeros((len(self.vadr), len(cols)))
        for c, (kind, target, gear) in enumerate(cols):
            if kind == "muscle":
                M[:, c] = -gear * J[target, self.vadr]
            elif kind == "tendon_motor":
                M[:, c] = gear * J[target, self.vadr]
            else:
                M[:, c] = gear * (self.vadr == target)
        return M

    def at(self, q) -> TendonModel:
        """The :class:`TendonModel` at posture ``q`` (n_dof,) rad."""
        q = np.asarray(q, np.float64)
        if q.shape != (len(self.qadr),):
            raise ValueError(f"posture must have shape ({len(self.qadr)},), got {q.shape}")
        M = self._moments(q, self.cols)
        M.setflags(write=False)
        rt = self.P / max(float(self.P.max(initial=0.0)), 1e-300)
        return TendonModel(names=self.names, muscles=self.names, fingers=("",) * len(self.names),
                           relative_tension=rt, M=M, P=self.P, dof_names=self.dof_names,
                           skipped=list(self.skipped), source=self.source)


@lru_cache(maxsize=8)
def _compiled(key: str, xml: str, joints: tuple, actuators_json: str, dof_names: tuple, source: str):
    import json

    return MujocoTendons(xml, list(joints), json.loads(actuators_json), dof_names, source)


def tendon_model_at(hand, spec: dict, q) -> TendonModel:
    """The TendonModel of ``hand`` (definition ``tendons`` entry ``spec``) at posture ``q`` (n_dof,)."""
    import json

    xml = spec["mjcf_xml"]
    acts = json.dumps(spec["actuators"], sort_keys=True)
    key = hashlib.sha256((xml + acts).encode()).hexdigest()
    return _compiled(key, xml, tuple(spec["joints"]), acts, tuple(hand.dof_names),
                     f"hand {hand.name!r} (MuJoCo tendons)").at(q)

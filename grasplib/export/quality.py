"""Q of stored grasps under a task: the quality column of the exported tables.

A stored grasp's contacts, their normals, its hand's site Jacobians and the tendons at its posture go into
the quality LP (:func:`grasplib.quality.grasp_quality`) exactly as the query scores a candidate, with the
object's mass and centre of mass.
"""
from __future__ import annotations

import logging

import numpy as np

from ..params import DEFAULT, Params

log = logging.getLogger(__name__)

__all__ = ["grasp_qualities"]


def grasp_qualities(snapshot, grasp_ids=None, task: str = "hold", params: Params = DEFAULT,
                    progress: bool = False) -> dict:
    """``{grasp id: Q}`` (NaN where the LP failed) for ``grasp_ids`` (default: every live grasp).

    Parameters
    ----------
    snapshot : a library snapshot
    task : built-in task name (``"hold"``, ``"lift"``, ``"pour"``, ``"any"``), scaled by each object's mass
    """
    from tqdm import tqdm

    from ..errors import QualityLPError
    from ..hand import HandModel
    from ..mesh import centre_of_mass, mesh_from_record
    from ..progress import bar_disabled
    from ..quality import grasp_quality
    from ..tasks import builtin_task

    ids = list(snapshot.grasp_ids if grasp_ids is None else grasp_ids)
    hands, coms, tasks, out = {}, {}, {}, {}
    for gid in tqdm(ids, desc=f"quality ({task})", disable=bar_disabled(progress)):
        g = snapshot.grasps[gid]
        if g.hand_id not in hands:
            rec = snapshot.hands[g.hand_id]
            hands[g.hand_id] = HandModel.from_definition(rec.definition, source=f"library hand {g.hand_id}")
        hand = hands[g.hand_id]
        if g.object_id not in coms:
            obj = snapshot.objects[g.object_id]
            coms[g.object_id] = centre_of_mass(mesh_from_record(obj))
            tasks[g.object_id] = builtin_task(task, obj.mass if np.isfinite(obj.mass) else None, params)
        sites = np.asarray(g.contact_sites, np.int64)
        J = hand.site_jacobian(g.joint_angles, g.wrist_pose, sites)
        try:
            res = grasp_quality(g.contact_points, g.contact_normals, J, hand.tendons_at(g.joint_angles),
                                tasks[g.object_id], params, com=coms[g.object_id],
                                is_palm=np.asarray(hand.site_is_palm)[sites], strict=False)
            out[gid] = float(res.Q)
        except QualityLPError as e:
            log.warning("grasp %s: quality LP failed: %s", gid, e)
            out[gid] = float("nan")
    return out

"""grasplib.quality with the real hand (grasplib.hand + Table III tendons): Figs. 26-27 analogues, invariance,
constraint residuals and an independent face-form LP as a brute-force cross-check.

Contacts are "ideal": a set of hand sites at a pose, each with the object's outward normal equal to minus
the site's skin normal (a perfect contact there), so no mesh is needed.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from grasplib import hand as hand_mod
from grasplib.hand import FINGERS
from grasplib.params import DEFAULT
from grasplib.quality import QualityLP, grasp_quality
from grasplib.tasks import builtin_task

PADS = [f"{f}_{p}_2" for f in FINGERS for p in ("middle", "distal")]


@pytest.fixture(scope="module")
def hand():
    return hand_mod.load_hand("default")


def tray_pose(hand):
    """Fingers slightly flexed, pads facing palmar (+z): an object can rest on them (a tray grasp)."""
    d = {}
    for f in FINGERS:
        d.update({f"{f}_mcp_flex": 10, f"{f}_pip_flex": 15, f"{f}_dip_flex": 10})
    return hand.pose_from_dict(d, degrees=True)


def ideal_contacts(hand, q, names, wrist=None):
    idx = hand.site_indices(names)
    pos, nrm = hand.sites(q, wrist)
    J = hand.site_jacobian(q, wrist, idx)
    return pos[idx], -nrm[idx], J, hand.site_is_palm[idx]


def wrist_pose(R, t=np.zeros(3)):
    W = np.eye(4)
    W[:3, :3] = R
    W[:3, 3] = t
    return W


PALM_UP = np.eye(3)
PALM_DOWN = np.diag([-1.0, 1.0, -1.0])  # 180° about the hand's distal axis: the palm faces the floor


def test_palm_up_lift_beats_palm_down(hand):
    """Fig. 27: the same contacts lift better with the palm up (flexors push the object) than palm down."""
    q = tray_pose(hand)
    task = builtin_task("lift", mass=0.3)
    qs = {}
    for label, R in (("up", PALM_UP), ("down", PALM_DOWN)):
        W = wrist_pose(R, np.array([0.0, -0.14, -0.03]))
        pts, nrm, J, palm = ideal_contacts(hand, q, PADS, W)
        res = grasp_quality(pts, nrm, J, hand.tendons, task, com=pts.mean(axis=0), is_palm=palm)
        assert res.residual < 1e-6
        qs[label] = res.Q
    assert qs["up"] > 1.0  # a 0.3 kg object with a safety factor
    assert qs["up"] > qs["down"]


def test_contacts_on_one_side_cannot_hold_sideways(hand):
    """Fig. 26: all contacts on one side of the object, gravity along the contact plane: Q = 0."""
    q = tray_pose(hand)
    pts, nrm, J, palm = ideal_contacts(hand, q, PADS)
    for up in ((1.0, 0, 0), (-1.0, 0, 0), (0, 1.0, 0)):
        task = builtin_task("hold", 0.3, DEFAULT.replace(task_up=up))
        assert grasp_quality(pts, nrm, J, hand.tendons, task, com=pts.mean(axis=0)).Q == 0.0


def test_real_hand_invariance_and_solvers_agree(hand, rng):
    """Rotating the wrist (hence contacts, normals, Jacobians) with the task leaves Q unchanged;
    highspy and linprog agree; residuals are tiny."""
    q = tray_pose(hand)
    task = builtin_task("hold", 0.3)
    pts, nrm, J, palm = ideal_contacts(hand, q, PADS)
    base = grasp_quality(pts, nrm, J, hand.tendons, task, com=pts.mean(axis=0))
    assert base.Q > 0
    lin = grasp_quality(pts, nrm, J, hand.tendons, task, com=pts.mean(axis=0), solver="linprog")
    np.testing.assert_allclose(lin.alphas, base.alphas, rtol=1e-7)
    A = rng.normal(size=(3, 3))
    R, _ = np.linalg.qr(A)
    R *= np.sign(np.linalg.det(R))
    W = wrist_pose(R, rng.normal(scale=0.2, size=3))
    p2, n2, J2, _ = ideal_contacts(hand, q, PADS, W)
    rot = grasp_quality(p2, n2, J2, hand.tendons, task.transformed(R), com=p2.mean(axis=0))
    np.testing.assert_allclose(rot.alphas, base.alphas, rtol=1e-6)
    assert max(base.residual, rot.residual, lin.residual) < 1e-6


def test_palm_cap_adds_support(hand):
    q = tray_pose(hand)
    names = PADS + ["palm_central_distal", "palm_thenar_distal"]
    pts, nrm, J, palm = ideal_contacts(hand, q, names)
    assert palm[-2:].all() and not palm[:-2].any()
    task = builtin_task("lift", 0.3)
    ex = grasp_quality(pts, nrm, J, hand.tendons, task, com=pts.mean(axis=0), is_palm=palm)
    cap = grasp_quality(pts, nrm, J, hand.tendons, task, DEFAULT.replace(palm_contacts="cap"),
                        com=pts.mean(axis=0), is_palm=palm)
    assert not ex.used_contacts[-2:].any() and cap.used_contacts.all()
    assert cap.Q >= ex.Q - 1e-9
    assert cap.residuals["palm_cap"] < 1e-6
    tendons, contacts = cap.breakdown(hand.tendons.names, names)
    assert set(contacts["site"]) == set(names)
    assert tendons["activation"].between(-1e-9, 1 + 1e-9).all()


def _face_form_alpha(pts, nu, J, tendons, s, com, mu):
    """The paper's formulation, written independently: free f (3m), face inequalities
    (±t_a − (μ/√2)ν)ᵀ f <= 0 with the same tangent rule as the library (tangential part of p − com)."""
    m = len(pts)
    T = tendons.M.shape[1]
    r = pts - com
    t1 = r - np.sum(r * nu, axis=1, keepdims=True) * nu
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(nu, t1)
    nv = 3 * m + T + 1
    A_eq = np.zeros((6 + J.shape[2], nv))
    A_ub = []
    for j in range(m):
        A_eq[0:3, 3 * j:3 * j + 3] = np.eye(3)
        rx, ry, rz = r[j]
        A_eq[3:6, 3 * j:3 * j + 3] = [[0, -rz, ry], [rz, 0, -rx], [-ry, rx, 0]]
        A_eq[6:, 3 * j:3 * j + 3] = J[j].T
        for ta in (t1[j], -t1[j], t2[j], -t2[j]):
            row = np.zeros(nv)
            row[3 * j:3 * j + 3] = ta - mu / np.sqrt(2) * nu[j]
            A_ub.append(row)
    A_eq[6:, 3 * m:3 * m + T] = -tendons.M * tendons.P
    A_eq[:6, -1] = -s
    c = np.zeros(nv)
    c[-1] = -1
    bounds = [(None, None)] * (3 * m) + [(0, 1)] * T + [(0, None)]
    res = linprog(c, A_ub=np.array(A_ub), b_ub=np.zeros(len(A_ub)), A_eq=A_eq, b_eq=np.zeros(len(A_eq)),
                  bounds=bounds, method="highs")
    assert res.status == 0
    return res.x[-1]


def test_matches_independent_face_form_lp(hand):
    """Edge form (library) vs face form (paper's Eq. 18) on random poses and directions."""
    rng = np.random.default_rng(0)
    lim = hand.limits
    names = ["index_distal_2", "middle_distal_2", "ring_distal_2", "index_middle_2", "middle_middle_2",
             "thumb_distal_2"]
    checked = 0
    for _ in range(5):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        pts, nrm, J, _ = ideal_contacts(hand, q, names)
        com = pts.mean(axis=0)
        lp = QualityLP(pts, nrm, J, hand.tendons, DEFAULT, com=com)
        for s in rng.normal(size=(3, 6)) * [1, 1, 1, 0.02, 0.02, 0.02]:
            s /= np.linalg.norm(s)
            ours = lp.solve(s).alpha
            ref = _face_form_alpha(pts, -nrm, J, hand.tendons, s, com, DEFAULT.friction)
            assert ours == pytest.approx(ref, rel=1e-6, abs=1e-7)
            checked += ours > 0
        s = np.r_[0, -1.0, 0, 0, 0, 0]  # pulling toward the wrist: the direction this hand is strongest in
        ours = lp.solve(s).alpha
        assert ours == pytest.approx(_face_form_alpha(pts, -nrm, J, hand.tendons, s, com, DEFAULT.friction),
                                     rel=1e-6, abs=1e-7)
        checked += ours > 0
    assert checked >= 2  # the comparison covered non-trivial optima, not only α = 0

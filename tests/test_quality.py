"""grasplib.quality: the tendon LP (Eqs. 9-18) on synthetic hands with analytic answers.

The "box" hand gives every contact three private joints with ``J_j = L·I`` and an antagonistic tendon pair
of moment arm ±r on each joint, so each force component is limited to ``|f| <= r·P/L``: optima can be worked
out by hand. The "random" hand has full-rank random Jacobians and multi-joint tendons, for cross-checks.
Tests with the real hand (Figs. 26-27) are in test_quality_hand.py.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from grasplib.params import DEFAULT
from grasplib.quality import QualityLP, QualityLPError, grasp_quality, highspy
from grasplib.tasks import Task, builtin_task

L, RARM, PMAX = 0.05, 0.01, 100.0
F = RARM * PMAX / L  # per-component force limit of the box hand (N)
UP = Task("up", np.array([[0, 0, 1.0, 0, 0, 0]]))


def box_hand(m, L=L, r=RARM, P=PMAX):
    n = 3 * m
    J = np.zeros((m, 3, n))
    for j in range(m):
        J[j, :, 3 * j:3 * j + 3] = L * np.eye(3)
    M = np.zeros((n, 2 * n))
    M[np.arange(n), 2 * np.arange(n)] = r
    M[np.arange(n), 2 * np.arange(n) + 1] = -r
    return J, SimpleNamespace(M=M, P=np.full(2 * n, float(P)), names=[f"t{i}" for i in range(2 * n)])


def random_hand(rng, m, n_dof=21, n_multi=10):
    """Random full-rank Jacobians (m <= 7) and antagonist pairs plus multi-joint flexors."""
    J = rng.normal(scale=0.03, size=(m, 3, n_dof))
    M = np.zeros((n_dof, 2 * n_dof + n_multi))
    M[np.arange(n_dof), 2 * np.arange(n_dof)] = rng.uniform(0.005, 0.015, n_dof)
    M[np.arange(n_dof), 2 * np.arange(n_dof) + 1] = -rng.uniform(0.003, 0.01, n_dof)
    for k in range(n_multi):
        joints = rng.choice(n_dof, size=3, replace=False)
        M[joints, 2 * n_dof + k] = rng.uniform(0.005, 0.012, 3)
    P = rng.uniform(20, 180, M.shape[1])
    return J, SimpleNamespace(M=M, P=P, names=[f"t{i}" for i in range(M.shape[1])])


def sphere_contacts(rng, m, radius=0.04, side=None):
    d = rng.normal(size=(m, 3))
    if side is not None:
        d[:, 0] = np.abs(d[:, 0]) + 2.0  # all well inside the +x hemisphere
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return radius * d, d


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def check_solution(res, points, normals, J, tendons, task, mu, com=np.zeros(3), tol=1e-6):
    """Independent check of every constraint from the returned f, a, α (Coulomb cone ⊇ inscribed pyramid)."""
    nu = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
    for i in range(task.n):
        f = res.forces[i]
        a = res.activations[i]
        s = task.directions[i]
        w = np.concatenate([f.sum(0), np.cross(points - com, f).sum(0)])
        assert np.abs(w - res.alphas[i] * s).max() < tol
        assert np.abs(np.einsum("jcd,jc->d", J, f) - tendons.M @ (tendons.P * a)).max() < tol
        assert a.min() > -tol and a.max() < 1 + tol
        fn = np.sum(f * nu, axis=1)
        ft = np.linalg.norm(f - fn[:, None] * nu, axis=1)
        assert np.all(ft <= mu * fn + tol)
    assert res.residual < tol


# ------------------------------------------------------------------------------------------ analytic

@pytest.mark.parametrize("mu", [1.0, 0.5])
def test_opposing_pair_analytic(mu):
    """Two contacts squeezing along x, task +z: α = 2·(μ/√2)·F (the pyramid face binds, normal at F).

    The centre of mass sits 1 cm above the contacts' line so that the pyramids' first tangent (the
    tangential part of the offset from it) is ∓z and their faces, not their edges, face up."""
    pts = np.array([[0.04, 0, 0], [-0.04, 0, 0.0]])
    com = np.array([0.0, 0.0, 0.01])
    J, ten = box_hand(2)
    res = grasp_quality(pts, pts / 0.04, J, ten, UP, DEFAULT.replace(friction=mu), com=com)
    assert res.Q == pytest.approx(2 * mu / math.sqrt(2) * F, rel=1e-9)
    assert res.status == ["optimal"]
    check_solution(res, pts, pts / 0.04, J, ten, UP, mu, com=com)
    np.testing.assert_allclose(res.forces[0, :, 2], res.Q / 2, rtol=1e-9)  # shared equally


def test_contacts_on_one_side_score_zero_and_an_opposing_contact_fixes_it(rng):
    """Fig. 26: contacts all on one side cannot hold the object; an opposing 'thumb' can."""
    pts, nrm = sphere_contacts(rng, 3, side="+x")
    J, ten = box_hand(3)
    task = builtin_task("hold", 0.2)
    res = grasp_quality(pts, nrm, J, ten, task, DEFAULT)
    assert res.Q == 0.0
    np.testing.assert_allclose(res.alphas, 0.0, atol=1e-9)
    thumb = np.array([[-0.04, 0.0, 0.0]])
    pts4, nrm4 = np.vstack([pts, thumb]), np.vstack([nrm, thumb / 0.04])
    J4, ten4 = box_hand(4)
    res4 = grasp_quality(pts4, nrm4, J4, ten4, task, DEFAULT)
    assert res4.Q > 1.0
    check_solution(res4, pts4, nrm4, J4, ten4, task, DEFAULT.friction)


def test_no_contacts_scores_zero():
    J, ten = box_hand(1)
    res = grasp_quality(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)), ten, UP)
    assert res.Q == 0.0 and res.status == ["trivial"]
    assert res.forces.shape == (1, 0, 3) and res.activations.shape == (1, 6)


# -------------------------------------------------------------------------------------- invariances

def spread_contacts(rng, radius=0.04):
    """Six contacts near ±x, ±y, ±z of a sphere, perturbed: a force-closure grasp with generic geometry."""
    d = np.vstack([np.eye(3), -np.eye(3)]) + rng.normal(scale=0.2, size=(6, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return radius * d, d


@pytest.fixture
def random_grasp(rng):
    pts, nrm = spread_contacts(rng)
    J, ten = random_hand(rng, 6)
    return pts, nrm, J, ten


def test_doubling_the_task_halves_q(random_grasp):
    pts, nrm, J, ten = random_grasp
    task = builtin_task("hold", 0.5)
    q1 = grasp_quality(pts, nrm, J, ten, task).Q
    q2 = grasp_quality(pts, nrm, J, ten, task.scaled(2.0)).Q
    assert q1 > 0
    assert q2 == pytest.approx(q1 / 2, rel=1e-7)


def test_scaling_tendon_forces_scales_q(random_grasp):
    pts, nrm, J, ten = random_grasp
    task = builtin_task("hold", 0.5)
    q1 = grasp_quality(pts, nrm, J, ten, task).Q
    strong = SimpleNamespace(M=ten.M, P=3.0 * ten.P, names=ten.names)
    assert grasp_quality(pts, nrm, J, strong, task).Q == pytest.approx(3.0 * q1, rel=1e-7)


def test_rotating_grasp_and_task_together_leaves_q_unchanged(rng, random_grasp):
    pts, nrm, J, ten = random_grasp
    task = builtin_task("hold", 0.5)
    com = np.array([0.001, -0.002, 0.003])
    base = grasp_quality(pts, nrm, J, ten, task, com=com)
    for _ in range(3):
        R = random_rotation(rng)
        t = rng.normal(scale=0.1, size=3)  # translation too: everything is relative to the com
        rot = grasp_quality(pts @ R.T + t, nrm @ R.T, np.einsum("ab,jbd->jad", R, J), ten,
                            task.transformed(R), com=com @ R.T + t)
        np.testing.assert_allclose(rot.alphas, base.alphas, rtol=1e-7)
        np.testing.assert_allclose(rot.forces, base.forces @ R.T, atol=1e-6 * np.abs(base.forces).max())


def test_every_solution_satisfies_its_constraints(rng):
    task = builtin_task("pour", 0.4)
    positive = 0
    for trial in range(6):
        if trial % 2:
            pts, nrm = spread_contacts(rng)
        else:
            pts, nrm = sphere_contacts(rng, int(rng.integers(2, 8)))
        m = pts.shape[0]
        J, ten = random_hand(rng, m)
        mu = [1.0, 0.5][trial % 2]
        com = rng.normal(scale=0.005, size=3)
        res = grasp_quality(pts, nrm, J, ten, task, DEFAULT.replace(friction=mu), com=com)
        assert res.ok
        check_solution(res, pts, nrm, J, ten, task, mu, com=com)
        assert set(res.residuals) >= {"wrench", "joint", "activation", "pyramid"}
        positive += res.Q > 0
    assert positive >= 3  # the checks ran on non-trivial optima


@pytest.mark.skipif(highspy is None, reason="highspy not installed")
def test_highspy_and_linprog_agree(rng):
    task = builtin_task("hold", 0.3)
    for trial in range(4):
        pts, nrm = spread_contacts(rng) if trial % 2 else sphere_contacts(rng, 5)
        J, ten = random_hand(rng, pts.shape[0])
        a = grasp_quality(pts, nrm, J, ten, task, solver="highspy")
        b = grasp_quality(pts, nrm, J, ten, task, solver="linprog")
        assert a.solver == "highspy" and b.solver == "linprog"
        np.testing.assert_allclose(a.alphas, b.alphas, rtol=1e-7, atol=1e-9)
        assert a.Q == pytest.approx(b.Q, rel=1e-7)


def test_persistent_model_is_order_independent(random_grasp):
    pts, nrm, J, ten = random_grasp
    task = builtin_task("any", 1.0)
    lp = QualityLP(pts, nrm, J, ten, DEFAULT)
    fwd = [lp.solve(s).alpha for s in task.directions]
    back = [lp.solve(s).alpha for s in task.directions[::-1]][::-1]
    again = lp.solve_task(task).alphas
    np.testing.assert_allclose(fwd, back, rtol=1e-9)
    np.testing.assert_allclose(fwd, again, rtol=1e-9)
    fresh = [QualityLP(pts, nrm, J, ten, DEFAULT).solve(s).alpha for s in task.directions]
    np.testing.assert_allclose(fwd, fresh, rtol=1e-9)


def test_pyramid_sides_and_friction_monotone(random_grasp):
    """A wider cone can only help; more pyramid sides (inscribed) approach the cone from inside."""
    pts, nrm, J, ten = random_grasp
    task = builtin_task("hold", 0.3)
    q = {mu: grasp_quality(pts, nrm, J, ten, task, DEFAULT.replace(friction=mu)).Q for mu in (0.3, 0.6, 1.0)}
    assert q[0.3] <= q[0.6] + 1e-9 <= q[1.0] + 2e-9
    q4 = grasp_quality(pts, nrm, J, ten, task, DEFAULT.replace(pyramid_sides=4)).Q
    q8 = grasp_quality(pts, nrm, J, ten, task, DEFAULT.replace(pyramid_sides=8)).Q
    assert q8 >= q4 - 1e-9  # the 8-gon inscribed in the cone contains the 4-gon


# --------------------------------------------------------------------------------------------- palm

def test_palm_exclude_and_cap():
    pts = np.array([[0.04, 0, 0], [-0.04, 0, 0.0]])
    nrm = pts / 0.04
    J, ten = box_hand(2)
    J[1] = 0.0  # the second contact is on the palm: no joint moves it
    is_palm = np.array([False, True])
    ex = grasp_quality(pts, nrm, J, ten, UP, DEFAULT, is_palm=is_palm)
    assert ex.Q == 0.0  # one finger contact alone cannot hold
    assert list(ex.used_contacts) == [True, False]
    assert any("excluded" in n for n in ex.notes)
    np.testing.assert_allclose(ex.forces[:, 1], 0.0)
    cap = 30.0
    capped = grasp_quality(pts, nrm, J, ten, UP, DEFAULT.replace(palm_contacts="cap", palm_force_cap=cap),
                           is_palm=is_palm)
    # finger normal ≤ F, palm normal ≤ cap, equal normals by x balance: α = 2·(1/√2)·min(F, cap)
    assert capped.Q == pytest.approx(math.sqrt(2) * min(F, cap), rel=1e-9)
    assert -capped.forces[0, 1, 0] <= cap + 1e-9
    assert capped.residuals["palm_cap"] < 1e-9


def test_unbounded_lp_is_flagged_or_raised():
    """A non-palm contact no joint can feel would push for free: the LP is unbounded, never silently."""
    pts = np.array([[0.04, 0, 0], [-0.04, 0, 0.0]])
    J, ten = box_hand(2)
    J[:] = 0.0
    for solver in (["highspy", "linprog"] if highspy is not None else ["linprog"]):
        with pytest.raises(QualityLPError, match="unbounded"):
            grasp_quality(pts, pts / 0.04, J, ten, UP, solver=solver)
        res = grasp_quality(pts, pts / 0.04, J, ten, UP, solver=solver, strict=False)
        assert res.status == ["unbounded"] and not res.ok and math.isinf(res.alphas[0])


# ------------------------------------------------------------------------------------- breakdown, API

def test_breakdown_names_saturated_tendons_and_loaded_contacts():
    pts = np.array([[0.04, 0, 0], [-0.04, 0, 0.0], [0.0, 0.04, 0.0]])
    J, ten = box_hand(3)
    res = grasp_quality(pts, pts / 0.04, J, ten, UP)
    tendons, contacts = res.breakdown(ten.names, ["index", "thumb", "middle"])
    assert list(tendons.columns) == ["tendon", "activation", "force_N", "max_force_N", "saturated"]
    assert tendons["saturated"].any()
    sat = tendons[tendons["saturated"]]
    np.testing.assert_allclose(sat["force_N"], sat["max_force_N"], rtol=1e-6)
    assert contacts["share"].sum() == pytest.approx(1.0)
    assert (contacts["normal_N"] >= -1e-9).all()
    carrying = set(contacts.loc[contacts["carries"], "site"])
    assert {"index", "thumb"} <= carrying
    with pytest.raises(QualityLPError, match="tendon names"):
        res.breakdown(["a"], None)


def test_input_validation():
    J, ten = box_hand(2)
    pts = np.zeros((2, 3))
    nrm = np.tile([1.0, 0, 0], (2, 1))
    with pytest.raises(QualityLPError, match="jacobians"):
        grasp_quality(pts, nrm, J[:, :, :5], ten, UP)
    with pytest.raises(QualityLPError, match="normals"):
        grasp_quality(pts, np.zeros((2, 3)), J, ten, UP)
    with pytest.raises(QualityLPError, match="palm_contacts"):
        grasp_quality(pts, nrm, J, ten, UP, DEFAULT.replace(palm_contacts="ground"))
    with pytest.raises(QualityLPError, match="is_palm"):
        grasp_quality(pts, nrm, J, ten, UP, is_palm=[True])
    with pytest.raises(QualityLPError, match="Task"):
        grasp_quality(pts, nrm, J, ten, np.ones((1, 6)))

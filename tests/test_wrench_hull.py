"""hull_epsilon's qhull options and exit_normal's upper bounds on Ferrari-Canny epsilon."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from grasplib import quality
from grasplib.evaluate.wrench import contact_wrenches, exit_normal, hull_epsilon
from tests.query_fakes import jittered_sphere_contacts


def _wrench_sets(seed, count):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        pts, nrm = jittered_sphere_contacts(rng, int(rng.integers(3, 13)), 0.004)
        out.append(contact_wrenches(pts, nrm, np.zeros(3), 0.5, 8, 0.05))
    return out


def test_q5_hull_has_the_default_hulls_facets_bit_for_bit():
    """Q5 only skips qhull's outer-plane check: the facets (hence ε and the bounds' normals) are scipy's
    default hull's, bit for bit."""
    sets = _wrench_sets(0, 25)
    for w in sets:
        eps, eq = hull_epsilon(w)
        ref = ConvexHull(w.copy())  # scipy's default options ("Qx" in 6-D)
        assert np.array_equal(eq, ref.equations)
        assert eps == max(float(-ref.equations[:, -1].max()), 0.0)
    assert any(hull_epsilon(w)[0] > 0 for w in sets)


def test_hull_epsilon_leaves_its_input_alone():
    w = _wrench_sets(1, 1)[0]
    before = w.copy()
    hull_epsilon(w)
    assert np.array_equal(w, before)


@pytest.mark.parametrize("solver", ["highspy", "linprog"])
def test_exit_normal_bounds_epsilon_and_walks_towards_it(solver, monkeypatch):
    if solver == "linprog":
        monkeypatch.setattr(quality, "highspy", None)
    elif quality.highspy is None:
        pytest.skip("highspy not installed")
    rng = np.random.default_rng(2)
    ratios_first, ratios_walk = [], []
    for w in _wrench_sets(3, 20):
        eps = hull_epsilon(w)[0]
        if eps <= 0:
            continue
        u = rng.normal(size=6)
        u /= np.linalg.norm(u)
        y = exit_normal(w, u)
        assert y is not None and abs(np.linalg.norm(y) - 1) < 1e-12 and y @ u > 0
        b = float((w @ y).max())
        assert b >= eps - 1e-12  # a supporting half-space holds the ball of radius ε
        ratios_first.append(min(b, float((w @ u).max())) / eps)
        for _ in range(3):
            y = exit_normal(w, y)
            b = min(b, float((w @ y).max()))
            assert b >= eps - 1e-12
        ratios_walk.append(b / eps)
    assert len(ratios_walk) >= 10
    # walking from the hit face's normal gets close to the nearest facet: far tighter than a random direction
    assert np.median(ratios_walk) < 1.1 < np.median(ratios_first)

